"""MJCF that MuJoCo takes but that would run wrong or fail obscurely, caught where a scene is loaded.

Each check names the cause and the fix:

- :func:`misspelt_declaration`, :func:`near_miss`: a custom text one or two edits from a reserved name
  (``msmnt:drum`` for ``msmtn:drum``, ``msmtn_run`` for ``msmtn-run``), which MuJoCo keeps as an ordinary text,
  so the membrane or the run directives would silently be missing;
- :func:`flexcomp_quats`, :func:`normalise_flexcomp_quats`: a flexcomp ``quat`` that is not unit, with which
  MuJoCo places the points through a map that is no rotation (the rest mesh, its area and mass distorted);
- :func:`check_welded`: a flex whose points repeat instead of being shared (a triangle soup);
- :func:`check_mjcf_file`: a file MuJoCo would not read as MJCF ("could not find decoder for resource");
- :func:`compile_failure`: MuJoCo's compile errors that a membrane causes (vertex bodies below ``mjMINVAL``,
  an arena too large to allocate), with the membrane and the setting that fixes them.
"""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np

from msmtn_mj.mesh import Mesh
from msmtn_mj.scene import spec as scene

#: Edits (a swap of neighbours counts one) within which a name is taken for a misspelling of a reserved one.
NEAR_MISS_EDITS = 2


def edits(a: str, b: str) -> int:
    """Edits from ``a`` to ``b``: insertions, deletions, substitutions and swaps of neighbours (each counts one).

    The optimal-string-alignment distance, case ignored; ``"msmnt"`` is one swap from ``"msmtn"``.
    """
    a, b = a.lower(), b.lower()
    d = np.zeros((len(a) + 1, len(b) + 1), dtype=np.int64)
    d[:, 0], d[0, :] = np.arange(len(a) + 1), np.arange(len(b) + 1)
    for i in range(1, len(a) + 1):  # strings of a few characters: a loop over them is clearest
        for j in range(1, len(b) + 1):
            d[i, j] = min(d[i - 1, j] + 1, d[i, j - 1] + 1, d[i - 1, j - 1] + (a[i - 1] != b[j - 1]))
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                d[i, j] = min(d[i, j], d[i - 2, j - 2] + 1)
    return int(d[-1, -1])


def near_miss(name: str, right: str) -> bool:
    """Whether ``name`` looks like a misspelling of the reserved ``right``: not it, within :data:`NEAR_MISS_EDITS`."""
    return name != right and edits(name, right) <= NEAR_MISS_EDITS


def misspelt_declaration(name: str, flexes, prefix: str) -> str | None:
    """The right spelling of a custom text ``name`` that looks like a misspelt ``msmtn:FLEX``, else ``None``.

    Caught: a prefix within :data:`NEAR_MISS_EDITS` of ``msmtn`` before the ``:`` (``msmnt:drum``, ``MSMTN:drum``,
    ``msmtn :drum``; after an ``<attach>`` prefix too: ``p_msmnt:drum``), and ``msmtn`` with another separator
    before the name of an existing flex (``msmtn-drum``, ``msmtn_drum``).

    Args:
        name: the text's name.
        flexes: the names of the spec's flexes.
        prefix: the declaration prefix (:data:`msmtn_mj.scene.declaration.DECLARATION_PREFIX`).
    """
    word = prefix[:-1]
    head, sep, rest = name.partition(":")
    if sep and rest and prefix not in name:
        for width in range(len(word) - 1, len(word) + NEAR_MISS_EDITS + 1):  # 4 characters at least
            if width > len(head):
                break
            tail = head[-width:]
            whole = width == len(head) or not head[-width - 1].isalnum()  # the tail starts a word
            if whole and near_miss(tail, word):
                return head[:-width] + prefix + rest.strip()
    match = re.fullmatch(rf"(?i)({word})[-_. ]+(.+)", name)
    if match and match.group(2) in set(flexes) and not name.startswith(scene.TEXT_PREFIX):
        return prefix + match.group(2)
    return None


#: Points closer than this, relative to the mesh's extent, are one point (a weld tolerance well above the
#: single precision mesh files are read in, 6e-8, and far below any element size).
_WELD_RTOL = 1e-6


def _pieces(triangles: np.ndarray, n: int) -> int:
    """Number of edge-connected pieces of a triangle mesh on ``n`` vertices."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a, b = triangles.ravel(), np.roll(triangles, 1, axis=1).ravel()
    graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n, n))
    return int(connected_components(graph, directed=False)[0])


def check_welded(mesh: Mesh, name: str, where: str) -> None:
    """Refuse a flex whose pieces meet only at coincident but distinct points: a triangle soup, not one sheet."""
    v = mesh.vertices
    scale = float(np.ptp(v, axis=0).max()) or 1.0
    _, welded = np.unique(np.round(v / (_WELD_RTOL * scale)), axis=0, return_inverse=True)
    n_welded = int(welded.max()) + 1
    if n_welded == mesh.n_vertices:
        return
    pieces = _pieces(mesh.triangles, mesh.n_vertices)
    if _pieces(welded.ravel()[mesh.triangles], n_welded) == pieces:
        return  # coincident points on either side of a slit: the sheet is connected anyway
    raise ValueError(
        f"{where}: flex {name!r} is a triangle soup: {mesh.n_vertices - n_welded} of its {mesh.n_vertices} points "
        f"repeat another point instead of being one shared vertex, so its {mesh.n_triangles} triangles fall into "
        f"{pieces} unconnected pieces (each would move alone; fixed=boundary would fix every vertex); weld it: list "
        "each point once and index it from every triangle that has it (MuJoCo welds mesh files itself, not the "
        "points of a <flexcomp type='direct'> or a <flex>)"
    )


#: A flexcomp ``quat`` farther than this from unit length is normalised (:func:`normalise_flexcomp_quats`).
_UNIT_QUAT_TOL = 1e-10
#: A non-unit quat whose matrix has a condition number above this collapsed the points: refused.
_SINGULAR_COND = 1e8


def flexcomp_quats(xml: str, folder: Path | None = None, _seen: frozenset = frozenset()) -> dict[str, tuple]:
    """``{flexcomp name: (pos, quat)}``, each ``(3,)`` and ``(4,) float``, of the flexcomps with a non-unit ``quat``.

    Args:
        xml: the MJCF text; the flexcomps of the files it includes are read too.
        folder: where ``<include file=>`` paths start (``None``: includes are not followed).
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(xml)
    except ET.ParseError:
        return {}  # MuJoCo's parser says what is wrong
    out = {}
    for element in root.iter("flexcomp"):
        try:
            quat = np.array((element.get("quat") or "1 0 0 0").split(), dtype=np.float64)
            pos = np.array((element.get("pos") or "0 0 0").split(), dtype=np.float64)
        except ValueError:
            continue  # MuJoCo's parser refuses it
        if quat.size == 4 and np.all(np.isfinite(quat)) and abs(np.linalg.norm(quat) - 1.0) > _UNIT_QUAT_TOL:
            out[element.get("name")] = (pos, quat)
    for element in root.iter("include") if folder is not None else ():
        path = (folder / element.get("file", "")).resolve()
        if path.is_file() and path not in _seen:
            out.update(flexcomp_quats(path.read_text(errors="replace"), path.parent, _seen | {path}))
    return out


def _rotation_of(quat: np.ndarray) -> np.ndarray:
    """``(3, 3) float`` the map ``mju_rotVecQuat`` applies with ``quat`` as given (no rotation unless unit).

    For ``q = (w, u)`` it is ``I + 2 w [u]x + 2 [u]x^2``, the map MuJoCo's flexcomp placed its points with
    (``quat="0 0 0 2"`` scales x and y by -7, ``"2 0 0 0"`` leaves them).
    """
    out = np.zeros((3, 3))
    for k in range(3):
        column = np.zeros(3)
        mujoco.mju_rotVecQuat(column, np.eye(3)[k], quat)
        out[:, k] = column
    return out


def normalise_flexcomp_quats(spec: mujoco.MjSpec, frames: dict[str, tuple], prefix: str) -> None:
    """Give the declared flexcomps of ``frames`` the points a unit quat gives, as MuJoCo does for a body's quat.

    MuJoCo places a flexcomp's points with the matrix of its ``quat`` as written, which for a non-unit quat is no
    rotation (``quat="1 1 0 0"`` stretches the mesh by sqrt(5)): the rest mesh, its area and its mass would be
    wrong. Each point ``p = pos + R(q) x`` (vertex body positions, pinned points) becomes ``pos + R(q/|q|) x``.
    Only flexes declared as membranes (``msmtn:NAME``) are changed.

    Args:
        spec: the parsed spec, before :func:`prepare`.
        frames: :func:`flexcomp_quats` of its MJCF.
        prefix: the declaration prefix (:data:`msmtn_mj.scene.declaration.DECLARATION_PREFIX`).

    Raises:
        ValueError: a quat whose matrix is singular (MuJoCo collapsed the points): give a unit quat.
    """
    declared = {t.name.partition(prefix)[2] for t in spec.texts if prefix in t.name}
    for name, (pos, quat) in frames.items():
        flex = spec.flex(name) if name in declared else None
        if flex is None:
            continue
        given, unit = _rotation_of(quat), _rotation_of(quat / np.linalg.norm(quat))
        if not np.linalg.cond(given) < _SINGULAR_COND:
            raise ValueError(
                f"flexcomp {name!r}: quat {quat.tolist()} is not unit and its matrix is singular, so MuJoCo collapsed "
                f"the points; give a unit quat, e.g. {(quat / np.linalg.norm(quat)).round(6).tolist()}"
            )
        fix = unit @ np.linalg.inv(given)
        vert = np.array(flex.vert, dtype=np.float64).reshape(-1, 3)
        moved = False
        for i, owner in enumerate(flex.vertbody):
            if owner == f"{name}_{i}":  # flexcomp's vertex body i, at its point (its offset in vert is zero)
                body = spec.body(owner)
                body.pos = pos + fix @ (np.asarray(body.pos, dtype=np.float64) - pos)
            else:  # a pinned point, in the parent body's frame
                vert[i] = pos + fix @ (vert[i] - pos)
                moved = True
        if moved:
            flex.vert = vert.ravel()


def compile_failure(spec: mujoco.MjSpec, records: dict, exc: ValueError) -> ValueError:
    """MuJoCo's compile error ``exc``, with the membrane and the fix where it is one a membrane causes."""
    text = " ".join(str(exc).split())
    if "mjMINVAL" in text:
        body = text.partition("Element name '")[2].partition("'")[0]
        for rec in records.values():
            if body in rec.bodies:
                try:
                    scene.check_vertex_bodies(rec)
                except ValueError as ours:
                    return ValueError(f"{ours} (MuJoCo: {text})")
                return ValueError(f"membrane {rec.name!r}: vertex body {body!r} is too light for MuJoCo ({text})")
    if "Could not allocate memory" in text:
        vertices = sum(len(rec.free) for rec in records.values())
        if spec.memory == -1:
            return ValueError(
                f"MuJoCo could not allocate mjData's arena while compiling ({len(spec.bodies)} bodies, {vertices} of "
                'them membrane vertices): left unset (spec.memory = -1, <size memory="-1"/>) its guess grows '
                "faster than the body count (about 1 GB at 1,500 vertex bodies); set it, e.g. spec.memory = 2**29 "
                'or <size memory="512M"/> in the MJCF (more where the scene makes many contacts)'
            )
        return ValueError(
            f"MuJoCo could not allocate the arena this scene asks for (spec.memory = {spec.memory} bytes, "
            "<size memory>): lower it"
        )
    return exc


def check_mjcf_file(path: Path) -> None:
    """Refuse a file MuJoCo would not read as MJCF ("could not find decoder"), saying what it is instead."""
    if path.suffix == ".xml":  # MuJoCo picks its decoder by this suffix, lower case
        return
    with open(path, "rb") as f:
        head = f.read(4096)
    looks_xml = head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"<")
    what = f"a {path.suffix} file" if path.suffix else "a file without suffix"
    if looks_xml:
        raise ValueError(
            f"{str(path)!r} is {what}: MuJoCo reads MJCF (XML) scenes only from files named *.xml; "
            f"rename it to {path.with_suffix('.xml').name!r}"
        )
    raise ValueError(f"{str(path)!r} is not an MJCF/XML scene ({what} that is not XML): give the scene's .xml file")
