r"""A copy of an MJCF scene whose membrane has another mesh (a graded one): :func:`graded_scene`.

The membrane's ``flexcomp`` (``grid`` or ``mesh``) becomes a ``mesh`` ``flexcomp`` reading an OBJ of the new
mesh, written in the parent body's frame (its own ``pos``, orientation and ``scale`` are removed, as
:func:`msmtn_mj.scene.remesh.refined_scene` does for a subdivided mesh). Its held vertices carry over: the
``<pin>`` elements go, and the declaration's ``fixed=`` lists the new mesh's held vertices (``fixed=boundary``
stays where the held vertices are the new mesh's boundary). ``xfrc:`` run directives on a vertex body move to the
vertex at the same rest position, which the new mesh must have (:func:`msmtn_mj.mesh.graded.graded_mesh` keeps a
vertex at each point load). The scene's folder is copied, so includes and assets resolve as before.
"""

from __future__ import annotations

import shutil
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.remesh import _PLACEMENT, RemeshError, _move_vertex_directives, _records, _xml_files

#: Attributes of a grid ``flexcomp`` a mesh ``flexcomp`` does not take.
_GRID_ONLY = ("count", "spacing")


def _write_obj(path: Path, mesh: Mesh, rec) -> None:
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(rec.quat, dtype=np.float64))
    points = np.asarray(rec.pos, dtype=np.float64) + mesh.vertices @ rot.reshape(3, 3).T  # the parent frame
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in points]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.triangles]
    path.write_text("\n".join(lines) + "\n")


def regradable(path, rec) -> bool:
    """Whether :func:`graded_scene` can write scene ``path``'s membrane of record ``rec`` (a grid or mesh flexcomp)."""
    try:
        files = _xml_files(Path(path).resolve())
        return any(node.get("name") == rec.flex and node.get("type") in ("grid", "mesh")
                   for xml in files for node in ET.parse(xml).getroot().iter("flexcomp"))  # fmt: skip
    except (OSError, ET.ParseError, TypeError):
        return False


def graded_scene(path, membrane: str, mesh: Mesh, fixed, *, folder=None, record=None, tag: str = "graded") -> Path:
    """A copy of scene ``path`` with membrane ``membrane`` on ``mesh`` (module docstring).

    Args:
        path: the scene file.
        membrane: the membrane's name.
        mesh: its new mesh, in the membrane frame of the scene's (as :func:`~msmtn_mj.mesh.graded.graded_mesh`
            gives it).
        fixed: ``(k,) int`` held vertices of ``mesh``.
        folder: where the copy goes (default: a new temporary folder, left for the caller).
        record: the membrane's :class:`~msmtn_mj.scene.spec.MembraneSpec` in ``path`` where the caller has it.
        tag: part of the OBJ file's name.

    Returns:
        the copied scene file.

    Raises:
        RemeshError: no such membrane, not a ``flexcomp``, or a vertex force whose vertex the new mesh lacks.
    """
    from msmtn_mj.scene.declaration import DECLARATION_PREFIX

    src = Path(path).resolve()
    if record is None:
        records = _records(src)
        if membrane not in records:
            raise RemeshError(f"scene {src}: no membrane {membrane!r} (has {', '.join(records) or 'none'})")
        record = records[membrane]
    rec = record
    fixed = np.unique(np.asarray(fixed, dtype=np.int64))
    folder = Path(tempfile.mkdtemp(prefix="msmtn_graded_")) if folder is None else Path(folder)
    dest = folder / src.parent.name
    shutil.copytree(src.parent, dest, dirs_exist_ok=True)
    boundary = set(mesh.boundary_vertices().tolist()) == set(fixed.tolist())
    found = False
    for xml in _xml_files(dest / src.name):
        tree = ET.parse(xml)
        changed = False
        for node in tree.getroot().iter("flexcomp"):
            if node.get("name") != rec.flex:
                continue
            if node.get("type") not in ("grid", "mesh"):
                raise RemeshError(f"flexcomp {rec.flex!r}: type {node.get('type')!r} cannot take a graded mesh")
            found = changed = True
            for key in _PLACEMENT + _GRID_ONLY:
                node.attrib.pop(key, None)
            for pin in list(node.iter("pin")):
                node.remove(pin)
            obj = xml.parent / f"_{tag}_{rec.flex}_{mesh.n_triangles}.obj"
            _write_obj(obj, mesh, rec)
            node.set("type", "mesh")
            node.set("file", str(obj))
        for text in tree.getroot().iter("text"):
            if text.get("name") == DECLARATION_PREFIX + rec.name:
                changed = True
                fields = [f for f in text.get("data").split() if not f.startswith("fixed=")]
                text.set("data", " ".join(fields + ["fixed=boundary" if boundary else "fixed=PENDING"]))
        if changed:
            tree.write(xml)
    if not found:
        raise RemeshError(f"scene {src}: membrane {membrane!r} is not a flexcomp; use the mesh in add_membrane")
    if not boundary:
        _fixed_indices(dest / src.name, rec, mesh, fixed)
    _move_vertex_directives(dest / src.name, rec)
    return dest / src.name


def _fixed_indices(path: Path, rec, mesh: Mesh, fixed: np.ndarray) -> None:
    """Replace ``fixed=PENDING`` with the loaded mesh's indices of the held vertices (MuJoCo may reorder them)."""
    from msmtn_mj.scene.declaration import DECLARATION_PREFIX

    # MuJoCo keeps an OBJ's vertex order for a mesh flexcomp: the indices are the mesh's own (tests/test_regrade.py)
    for xml in _xml_files(path):
        tree = ET.parse(xml)
        for text in tree.getroot().iter("text"):
            if text.get("name") == DECLARATION_PREFIX + rec.name and "fixed=PENDING" in text.get("data"):
                text.set("data", text.get("data").replace("fixed=PENDING", "fixed=" + ",".join(map(str, fixed))))
                tree.write(xml)
                return
