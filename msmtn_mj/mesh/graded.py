r"""Graded meshes of a flat membrane's domain: Shewchuk's Triangle under a target size field.

:func:`graded_mesh` meshes the planar domain of a flat :class:`~msmtn_mj.mesh.Mesh` (its boundary loops, holes
included, in the mesh's own plane) again, with edge lengths following a size field ``h(x)``, through the
``triangle`` package (Shewchuk's Triangle: quality constrained Delaunay refinement with per-triangle area
constraints). It keeps

* every held vertex at its position (a clamped rim vertex, a pin inside),
* every boundary segment; a vertex Triangle adds on a segment whose two ends are held is held too (a clamped
  edge stays clamped), one on any other boundary segment is free,
* a vertex at each point of ``keep`` (point loads): :func:`graded_mesh` returns their indices.

The size field is met by refining: a first quality mesh of the segments alone, then passes of Triangle's
``r`` (refine) with each triangle's area bound :math:`\sqrt{3} h(c)^2 / 4` (an equilateral triangle of edge
``h``) at its centroid ``c``, until no triangle is above its bound (at most :data:`MAX_PASSES`). Triangle keeps
the smallest angle above ``min_angle`` (default :data:`MIN_ANGLE_DEG`) except near input angles smaller than it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from msmtn_mj.mesh.mesh import Mesh

#: Smallest angle Triangle is asked to keep, degrees (``q``; it terminates for any value up to about 33).
MIN_ANGLE_DEG = 28.0
#: Refinement passes of :func:`graded_mesh` before it stops (each at least halves an area above its bound).
MAX_PASSES = 30
#: A mesh is flat when no vertex is further than this fraction of its diameter from its mean plane.
FLAT_RTOL = 1e-9
#: Points of ``keep`` closer than this fraction of the diameter to a vertex of the domain are that vertex.
MERGE_RTOL = 1e-9
#: Area bound of an equilateral triangle of edge ``h``, over ``h^2``.
EQUILATERAL = np.sqrt(3.0) / 4.0

_HELD, _FREE = 2, 3  # segment markers: both ends held (a clamped edge), else
_KEPT = 4  # vertex marker of every input vertex


def plane_frame(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(origin (3,), basis (2, 3))`` of a flat mesh's plane, the basis right-handed about its triangles' normal.

    The first axis is the membrane frame's x projected on the plane (its y where x is nearly normal to it): for a
    mesh in the xy plane wound counter-clockwise the basis is x, y, the material axes of an anisotropic ``D``.

    Raises:
        ValueError: the mesh is not flat (:data:`FLAT_RTOL`).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    origin = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - origin, full_matrices=True)
    normal = vt[2]
    diameter = float(np.ptp(v, axis=0).max())
    off = np.abs((v - origin) @ normal)
    if off.max() > FLAT_RTOL * diameter:
        raise ValueError(f"mesh is not flat: vertex {int(off.argmax())} is {off.max():.3g} from its mean plane "
                         f"(diameter {diameter:.3g}); a graded mesh needs a planar domain")  # fmt: skip
    tri = v[mesh.triangles]
    if np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).sum(axis=0) @ normal < 0:
        normal = -normal
    axis = np.eye(3)[0] if abs(normal[0]) < 0.9 else np.eye(3)[1]  # the membrane's x (else y), in the plane
    e1 = axis - (axis @ normal) * normal
    e1 /= np.linalg.norm(e1)
    return origin, np.stack([e1, np.cross(normal, e1)])


def _size_values(size, points3: np.ndarray, where: str) -> np.ndarray:
    """``(k,) float`` the size field at ``(k, 3)`` points, checked positive and finite."""
    h = np.broadcast_to(np.asarray(size(points3) if callable(size) else size, dtype=np.float64), (len(points3),))
    bad = np.flatnonzero(~(np.isfinite(h) & (h > 0)))
    if len(bad):
        raise ValueError(f"size must be positive and finite: {h[bad[0]]!r} at {where} point "
                         f"{np.round(points3[bad[0]], 12).tolist()}")  # fmt: skip
    return np.array(h)


def linear_field(mesh: Mesh, values) -> Callable[[np.ndarray], np.ndarray]:
    """``(n, ...) float`` vertex values of flat ``mesh`` as a callable on ``(k, 3)`` points, linear between vertices.

    Linear on the Delaunay triangles of the vertices (the mesh's own on a convex domain); points outside them
    take the nearest vertex's value.
    """
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    values = np.asarray(values, dtype=np.float64)
    origin, basis = plane_frame(mesh)
    uv = (mesh.vertices - origin) @ basis.T
    lin, near = LinearNDInterpolator(uv, values), NearestNDInterpolator(uv, values)

    def field(points3: np.ndarray) -> np.ndarray:
        q = (np.asarray(points3, dtype=np.float64) - origin) @ basis.T
        out = lin(q)
        miss = ~np.isfinite(out.reshape(len(q), -1)).all(axis=1)
        if miss.any():
            out[miss] = near(q[miss])
        return out

    return field


def background_size(mesh: Mesh, h_vertex) -> Callable[[np.ndarray], np.ndarray]:
    """The size field from ``(n,) float`` vertex values of ``mesh`` (:func:`linear_field`), as a callable.

    Raises ValueError on a value that is not positive and finite.
    """
    h = np.asarray(h_vertex, dtype=np.float64).reshape(-1)
    if h.shape != (mesh.n_vertices,):
        raise ValueError(f"h_vertex must have one value per vertex ({mesh.n_vertices}), got shape {h.shape}")
    bad = np.flatnonzero(~(np.isfinite(h) & (h > 0)))
    if len(bad):
        raise ValueError(f"size must be positive and finite: {h[bad[0]]!r} at vertex {int(bad[0])}")
    return linear_field(mesh, h)


def _pslg(mesh: Mesh, fixed: np.ndarray, keep3: np.ndarray, origin, basis) -> tuple[dict, np.ndarray, np.ndarray]:
    """Triangle's input (vertices, segments, markers, holes), the held inputs' indices, the kept points' indices."""
    edges = mesh.boundary_edges()
    if len(edges) == 0:
        raise ValueError("mesh has no boundary (a closed surface): there is no planar domain to mesh")
    held = np.zeros(mesh.n_vertices, dtype=bool)
    held[fixed] = True
    inputs = np.union1d(np.unique(edges), fixed)  # boundary vertices, then the held ones inside (pins)
    index = np.full(mesh.n_vertices, -1, dtype=np.int64)
    index[inputs] = np.arange(len(inputs))
    uv = (mesh.vertices[inputs] - origin) @ basis.T
    diameter = float(np.ptp(mesh.vertices, axis=0).max())
    kept = []
    for p in (keep3 - origin) @ basis.T:
        d = np.linalg.norm(uv - p, axis=1)
        if len(d) and d.min() <= MERGE_RTOL * diameter:
            kept.append(int(d.argmin()))
        else:
            uv = np.vstack([uv, p])
            kept.append(len(uv) - 1)
    markers = np.where(held[edges[:, 0]] & held[edges[:, 1]], _HELD, _FREE)
    a, b = uv[index[edges[:, 0]]], uv[index[edges[:, 1]]]
    t = b - a
    # a boundary edge runs with the domain on its left (triangles counter-clockwise in the plane): a hole lies
    # just to the right of an edge of an inner loop; Triangle eats outward from the point until it meets a segment
    probes = 0.5 * (a + b) + 1e-3 * np.stack([t[:, 1], -t[:, 0]], axis=1)
    pslg = {"vertices": uv, "vertex_markers": np.full(len(uv), _KEPT, dtype=np.int32),
            "segments": index[edges].astype(np.int32), "segment_markers": markers.astype(np.int32)}  # fmt: skip
    holes = _inner_loop_edges(mesh, edges, origin, basis)
    if len(holes):
        pslg["holes"] = np.ascontiguousarray(probes[holes])
    return pslg, index[fixed], np.asarray(kept, dtype=np.int64)


def _inner_loop_edges(mesh: Mesh, edges: np.ndarray, origin, basis) -> np.ndarray:
    """Indices of one boundary edge of each loop that winds clockwise in the plane (an inner loop: a hole)."""
    uv = (mesh.vertices - origin) @ basis.T
    nxt = {int(a): (int(b), k) for k, (a, b) in enumerate(edges)}
    seen, out = set(), []
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v][0]
        p = uv[loop]
        if np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) < 0:
            out.append(nxt[start][1])
    return np.asarray(out, dtype=np.int64)


def graded_mesh(mesh: Mesh, size, *, fixed=(), keep=(), min_angle: float = MIN_ANGLE_DEG,
                max_triangles: int = 2_000_000) -> tuple[Mesh, np.ndarray, np.ndarray]:  # fmt: skip
    """The domain of flat ``mesh`` meshed again to the size field ``size`` (module docstring).

    Args:
        mesh: a flat mesh; its boundary loops are the domain.
        size: target edge length, m: a number, or a callable ``(k, 3) float -> (k,) float`` of points in the
            mesh's frame (e.g. :func:`background_size`).
        fixed: ``(k,) int`` held vertices of ``mesh``: kept at their positions, with held segments between them.
        keep: ``(p, 3) float`` points that must be vertices (point loads).
        min_angle: smallest angle, degrees, in (0, 34].
        max_triangles: refuse a size field that asks for more triangles than this.

    Returns:
        ``(the graded Mesh, (k',) int its held vertices, (p,) int the vertices at keep)``.

    Raises:
        ValueError: a size that is not positive, a mesh that is not flat or has no boundary, a min_angle out of
            range, a domain Triangle cannot mesh.
    """
    import triangle

    if not (0.0 < float(min_angle) <= 34.0):
        raise ValueError(f"min_angle must be in (0, 34] degrees (Triangle may not terminate above), got {min_angle!r}")
    fixed = np.unique(np.asarray(fixed, dtype=np.int64).reshape(-1))
    if len(fixed) and (fixed.min() < 0 or fixed.max() >= mesh.n_vertices):
        raise ValueError(f"fixed: index out of range for {mesh.n_vertices} vertices: {fixed.tolist()[:8]}")
    keep3 = np.asarray(keep, dtype=np.float64).reshape(-1, 3)
    origin, basis = plane_frame(mesh)
    pslg, held_in, kept = _pslg(mesh, fixed, keep3, origin, basis)
    lift = lambda uv: origin + uv @ basis  # noqa: E731
    _size_values(size, lift(pslg["vertices"]), "input")
    opts = f"pq{float(min_angle):g}"
    out = triangle.triangulate(pslg, opts)
    for _ in range(MAX_PASSES):
        if "triangles" not in out or len(out["triangles"]) == 0:
            raise ValueError(f"Triangle could not mesh the domain of a mesh of {mesh.n_triangles} triangles "
                             "(no triangles left: segments that do not enclose an area?)")  # fmt: skip
        uv, tri = out["vertices"], out["triangles"]
        centroids = lift(uv[tri].mean(axis=1))
        bound = EQUILATERAL * _size_values(size, centroids, "centroid") ** 2
        p = uv[tri]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        if np.all(area <= bound):
            break
        if np.sum(area / bound) > 2 * max_triangles:
            raise ValueError(f"size asks for about {int(np.sum(area / bound))} triangles, more than max_triangles "
                             f"{max_triangles}")  # fmt: skip
        again = dict(out, triangle_max_area=np.minimum(bound, area)[:, None])
        if "holes" in pslg:
            again["holes"] = pslg["holes"]
        out = triangle.triangulate(again, "r" + opts + "a")
    uv, tri = out["vertices"], out["triangles"].astype(np.int64)
    n_in = len(pslg["vertices"])
    if not np.allclose(uv[:n_in], pslg["vertices"], rtol=0.0, atol=1e-12 * max(1.0, float(np.ptp(uv)))):
        raise ValueError("Triangle moved or dropped an input vertex (duplicate or crossing boundary vertices?)")
    markers = out["vertex_markers"].reshape(-1)
    new_held = np.concatenate([held_in, n_in + np.flatnonzero(markers[n_in:] == _HELD)])
    return Mesh(lift(uv), tri), np.sort(new_held), kept
