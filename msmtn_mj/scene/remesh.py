r"""Refine a membrane: midpoint subdivision of a mesh, and a copy of an MJCF scene with a finer membrane.

:func:`subdivide` splits every triangle into four at its edge midpoints (``h -> h / 2``, four times the
triangles); a midpoint is held where both ends of a boundary edge are. On MuJoCo's ``flexcomp type="grid"``
(each cell cut along ``(ix, iy)-(ix+1, iy+1)``) it gives the grid of twice the cells, up to vertex order.

:func:`refined_scene` writes a copy of a scene whose membrane is refined ``levels`` times: a grid
``flexcomp``'s ``count`` becomes ``(c - 1) 2^k + 1`` at ``spacing / 2^k`` (its ``<pin gridrange>`` scaled),
a mesh ``flexcomp``'s file is replaced by the subdivided mesh, written in the parent body's frame (the
``flexcomp``'s own ``pos``, orientation and ``scale`` are removed: the membrane's rest mesh already holds
them); a ``fixed=`` list of vertex indices in the membrane's declaration becomes the refined mesh's held
vertices (:func:`subdivide`'s; an index of the old mesh names another vertex in the new one); ``xfrc:`` run
directives on one of its vertex bodies move to the vertex at the same rest position. The
scene's folder is copied, so ``<include>`` files and assets resolve as before. Used by :mod:`msmtn_mj.advice`
to measure what a finer mesh costs.
"""

from __future__ import annotations

import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.directives import RUN_TEXT


def subdivide(mesh: Mesh, fixed=()) -> tuple[Mesh, np.ndarray]:
    """Midpoint subdivision of ``mesh`` (module docstring), its vertices first, then one per edge.

    Args:
        mesh: the mesh, ``n`` vertices, ``m`` triangles.
        fixed: ``(k,) int`` held vertices.

    Returns:
        ``(Mesh of n + e vertices and 4 m triangles, (k',) int held vertices)``.
    """
    n, tri = mesh.n_vertices, mesh.triangles
    ends = mesh.edges()  # (e, 2), a < b, sorted: midpoint n + j sits on edge j (refine_load relies on this order)
    unique = ends[:, 0] * n + ends[:, 1]
    corners = np.sort(np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1), axis=2)  # (m, 3, 2)
    index = np.searchsorted(unique, corners[..., 0] * n + corners[..., 1]) + n  # midpoint of each triangle edge
    vertices = np.vstack([mesh.vertices, 0.5 * (mesh.vertices[ends[:, 0]] + mesh.vertices[ends[:, 1]])])
    a, b, c = tri.T
    mab, mbc, mca = index.T
    children = np.concatenate([np.stack(t, 1) for t in ((a, mab, mca), (mab, b, mbc), (mca, mbc, c), (mab, mbc, mca))])
    held = np.zeros(n, dtype=bool)
    held[np.asarray(fixed, dtype=np.int64)] = True
    boundary = np.sort(mesh.boundary_edges(), axis=1)
    on_boundary = np.isin(unique, boundary[:, 0] * n + boundary[:, 1])
    mid_held = on_boundary & held[ends[:, 0]] & held[ends[:, 1]]
    new_fixed = np.concatenate([np.flatnonzero(held), n + np.flatnonzero(mid_held)])
    return Mesh(vertices, children), np.sort(new_fixed)


def subdivided(mesh: Mesh, fixed, levels: int) -> tuple[Mesh, np.ndarray]:
    """:func:`subdivide` applied ``levels`` times (``levels >= 0``)."""
    if int(levels) != levels or levels < 0:
        raise ValueError(f"levels must be a whole number >= 0, got {levels!r}")
    fixed = np.asarray(fixed, dtype=np.int64)
    for _ in range(int(levels)):
        mesh, fixed = subdivide(mesh, fixed)
    return mesh, fixed


class RemeshError(ValueError):
    """A scene whose membrane :func:`refined_scene` cannot refine (the message says why)."""


def _xml_files(root: Path) -> list[Path]:
    """The scene file and every file it includes, recursively (paths relative to the including file)."""
    out, todo = [], [root]
    while todo:
        path = todo.pop()
        out.append(path)
        for inc in ET.parse(path).getroot().iter("include"):
            todo.append(path.parent / inc.get("file"))
    return out


#: The attributes of a ``flexcomp`` that place its points (dropped where the refined mesh is written in the parent
#: frame).
_PLACEMENT = ("pos", "quat", "axisangle", "xyaxes", "zaxis", "euler", "scale")


def _refine_flexcomp(node: ET.Element, folder: Path, levels: int, rec) -> None:
    """Edit one ``flexcomp`` element in place (module docstring); ``rec``: the membrane's record."""
    mesh, fixed = rec.mesh, rec.fixed
    scale = 2**levels
    kind = node.get("type")
    if kind == "grid":
        count = [int(v) for v in node.get("count").split()]
        spacing = [float(v) for v in node.get("spacing").split()]
        node.set("count", " ".join(str((c - 1) * scale + 1) if c > 1 else str(c) for c in count))
        node.set("spacing", " ".join(f"{s / scale if c > 1 else s:.17g}" for s, c in zip(spacing, count)))
        for pin in node.iter("pin"):
            if pin.get("id") is not None:
                raise RemeshError(f"flexcomp {node.get('name')!r}: <pin id=...> cannot follow a refinement")
            if pin.get("gridrange") is not None:
                pin.set("gridrange", " ".join(str(int(v) * scale) for v in pin.get("gridrange").split()))
    elif kind == "mesh":
        if any(pin.get("id") is not None for pin in node.iter("pin")):
            raise RemeshError(f"flexcomp {node.get('name')!r}: <pin id=...> cannot follow a refinement")
        fine, _ = subdivided(mesh, fixed, levels)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(rec.quat, dtype=np.float64))
        points = np.asarray(rec.pos, dtype=np.float64) + fine.vertices @ rot.reshape(3, 3).T  # the parent frame
        for key in _PLACEMENT:
            node.attrib.pop(key, None)
        path = folder / f"_refined_{node.get('name')}_{levels}.obj"
        lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in points]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in fine.triangles]
        path.write_text("\n".join(lines) + "\n")
        node.set("file", str(path))
    else:
        raise RemeshError(f"flexcomp {node.get('name')!r}: type {kind!r} cannot be refined (grid and mesh can)")


def refined_scene(path, membrane: str, levels: int, *, folder=None, record=None) -> Path:
    """A copy of scene ``path`` with the ``flexcomp`` of ``membrane`` refined ``levels`` times (module docstring).

    Args:
        path: the scene file.
        membrane: the membrane's name (its ``flexcomp``'s name).
        levels: subdivisions, each halving the edge length.
        folder: where the copy goes (default: a new temporary folder, left for the caller).
        record: the membrane's :class:`~msmtn_mj.scene.spec.MembraneSpec` in ``path`` when the caller has it
            (else the scene is loaded for it).

    Returns:
        the copied scene file.

    Raises:
        RemeshError: no ``flexcomp`` of that name, or one that cannot be refined.
    """
    src = Path(path).resolve()
    folder = Path(tempfile.mkdtemp(prefix="msmtn_refined_")) if folder is None else Path(folder)
    dest = folder / src.parent.name
    shutil.copytree(src.parent, dest, dirs_exist_ok=True)
    if record is None:
        records = _records(src)
        if membrane not in records:
            raise RemeshError(f"scene {src}: no membrane {membrane!r} (has {', '.join(records) or 'none'})")
        record = records[membrane]
    rec = record
    found = False
    for xml in _xml_files(dest / src.name):
        tree = ET.parse(xml)
        for node in tree.getroot().iter("flexcomp"):
            if node.get("name") == rec.flex:
                found = True
                _refine_flexcomp(node, xml.parent, int(levels), rec)
        if found:
            tree.write(xml)
            break
    if not found:
        raise RemeshError(f"scene {src}: membrane {membrane!r} is not a flexcomp; refine its mesh with subdivide()")
    _rewrite_fixed(dest / src.name, rec, int(levels))
    _move_vertex_directives(dest / src.name, rec)
    return dest / src.name


def _records(path: Path) -> dict:
    """``{name: MembraneSpec}`` of the scene file at ``path``, read back from its compiled model."""
    from msmtn_mj.scene.mjcf import load_model
    from msmtn_mj.scene.spec import read_membranes

    return read_membranes(load_model(str(path)))


def _rewrite_fixed(path: Path, old, levels: int) -> None:
    """Give the declaration's ``fixed=`` indices the refined mesh's held vertices (``fixed=boundary`` stays)."""
    from msmtn_mj.scene.declaration import DECLARATION_PREFIX

    for xml in _xml_files(path):
        tree = ET.parse(xml)
        for text in tree.getroot().iter("text"):
            if text.get("name") != DECLARATION_PREFIX + old.name:
                continue
            fields = text.get("data").split()
            at = [i for i, f in enumerate(fields) if f.startswith("fixed=")]
            if not at or fields[at[0]] == "fixed=boundary":
                return
            new = _records(path)[old.name]  # the refined mesh's vertex order
            fine, held = subdivided(old.mesh, old.fixed, levels)
            fields[at[0]] = "fixed=" + ",".join(
                str(j) for j in sorted({new.mesh.vertex_nearest(p) for p in fine.vertices[held]})
            )
            text.set("data", " ".join(fields))
            tree.write(xml)
            return


def _move_vertex_directives(path: Path, old) -> None:
    """Point ``xfrc:NAME_k`` directives at the refined mesh's vertex at the rest position of old vertex ``k``."""
    tree = ET.parse(path)
    texts = [t for t in tree.getroot().iter("text") if t.get("name") == RUN_TEXT]
    if not any(body in old.bodies for t in texts for body in re.findall(r"xfrc:(\S+?)=", t.get("data"))):
        return
    new = _records(path)[old.name]
    for text in texts:
        data = text.get("data")
        for body in re.findall(r"xfrc:(\S+?)=", data):
            if body in old.bodies:
                k = int(old.free[old.bodies.index(body)])
                j = new.mesh.vertex_nearest(old.mesh.vertices[k])
                if j not in new.free:
                    raise RemeshError(f"xfrc:{body}: its vertex is held in the refined mesh")
                data = data.replace(f"xfrc:{body}=", f"xfrc:{new.bodies[list(new.free).index(j)]}=")
        text.set("data", data)
    tree.write(path)
