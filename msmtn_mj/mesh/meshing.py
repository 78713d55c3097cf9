"""Unstructured meshing helpers behind :meth:`Mesh.disk` and :meth:`Mesh.polygon`.

Delaunay with far corners, polygon boundary recovery, lattice points and smoothing.
"""

from __future__ import annotations

import numpy as np

from msmtn_mj.mesh import geometry
from msmtn_mj.mesh.checks import _MAX_REPORTED, MIN_ANGLE_LIMIT_DEG, _edge_keys, _quote

#: Interior points of :meth:`Mesh.polygon` keep this many ``h`` from the boundary, so no boundary segment
#: (length <= h) has an interior point inside its diametral circle and Delaunay keeps the segment.
_INTERIOR_OFFSET = 0.5

#: Distance, in domain sizes, of the auxiliary corners that keep Delaunay input points off the convex hull.
_FAR_CORNERS = 10.0

#: Relative slack when a length ratio is rounded up to a count: a ratio that is an integer up to round-off
#: (``1.0 / 0.1``) gives that integer, not one more.
_COUNT_RTOL = 1e-9


def _delaunay_ccw(points: np.ndarray) -> np.ndarray:
    """``(m, 3) int`` Delaunay triangles of ``points (n, 2) float``, counter-clockwise.

    Qhull returns zero-area triangles along collinear points of the convex hull (a polygon's straight
    edges), so four far corners are added to make every input point interior, and their triangles dropped.
    """
    from scipy.spatial import Delaunay

    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, size = 0.5 * (lo + hi), np.max(hi - lo)
    far = centre + _FAR_CORNERS * size * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    tri = Delaunay(np.vstack([points, far])).simplices.astype(np.int64)
    tri = tri[np.all(tri < len(points), axis=1)]
    p = points[tri]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    clockwise = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    return np.where(clockwise[:, None], tri[:, [0, 2, 1]], tri)


def _merge_coincident(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly equal rows of ``v (n, 3)``, keeping first occurrences in order; remap ``f (m, 3)``."""
    f = np.asarray(f)
    if not (f.dtype.kind in "iu" and f.size and f.min() >= 0 and f.max() < len(v)):
        return v, f  # leave invalid indices for Mesh to report against the file's numbering
    _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(v):
        return v, f
    order = np.argsort(first)
    rank = np.zeros(len(first), dtype=np.int64)
    rank[order] = np.arange(len(first))
    return v[first[order]], rank[inverse.reshape(-1)][f]


def _as_polygon(points) -> np.ndarray:
    """``(k, 2) float`` counter-clockwise corners of a simple polygon, checked."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"points must have shape (k, 2) with k >= 3, got {p.shape}")
    if not np.all(np.isfinite(p)):
        bad = np.flatnonzero(~np.isfinite(p).all(axis=1))
        raise ValueError(f"points must be finite; NaN or inf at rows {bad.tolist()}")
    if np.array_equal(p[0], p[-1]):
        p = p[:-1]
    q = np.roll(p, -1, axis=0)
    length = np.linalg.norm(q - p, axis=1)
    if np.any(length == 0):
        bad = np.flatnonzero(length == 0)
        raise ValueError(f"points: repeated consecutive corners at rows {bad.tolist()}")
    back, ahead = np.roll(p, 1, axis=0) - p, q - p
    cross = back[:, 0] * ahead[:, 1] - back[:, 1] * ahead[:, 0]
    corner = np.degrees(np.arctan2(np.abs(cross), np.sum(back * ahead, axis=1)))  # 0 at a fold
    sharp = np.flatnonzero(corner < MIN_ANGLE_LIMIT_DEG)
    if len(sharp):
        quoted = [f"corner {i} ({corner[i]:.3g} deg)" for i in sharp[:_MAX_REPORTED]]
        raise ValueError(
            f"points: corners sharper than MIN_ANGLE_LIMIT_DEG = {MIN_ANGLE_LIMIT_DEG} deg cannot be meshed: "
            + _quote(quoted, len(sharp))
        )
    pairs = np.argwhere(np.triu(_segments_touch(p), 1))
    if len(pairs):
        quoted = [f"edges {i} and {j}" for i, j in pairs[:_MAX_REPORTED]]
        raise ValueError(f"points: the polygon is not simple, {_quote(quoted, len(pairs))} intersect")
    area = 0.5 * np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])
    if abs(area) <= geometry.DEGENERATE_AREA_RATIO * length.sum() ** 2:
        raise ValueError(f"points: the polygon has (near) zero area {float(area)!r}")
    return p if area > 0 else np.roll(p[::-1], 1, axis=0)  # reversed, still starting at p[0]


def _segments_touch(p: np.ndarray) -> np.ndarray:
    """``(k, k) bool``: non-adjacent polygon edges ``i`` (``p[i]`` to ``p[i+1]``) and ``j`` that meet."""
    a, b = p, np.roll(p, -1, axis=0)

    def orient(o, s, x):  # (.., 2) arrays; sign of (s - o) x (x - o)
        u, w = s - o, x - o
        return np.sign(u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0])

    def on_box(o, s, x):  # x within the bounding box of segment o-s
        return np.all((np.minimum(o, s) <= x) & (x <= np.maximum(o, s)), axis=-1)

    ai, bi, aj, bj = a[:, None], b[:, None], a[None, :], b[None, :]
    d1, d2, d3, d4 = orient(aj, bj, ai), orient(aj, bj, bi), orient(ai, bi, aj), orient(ai, bi, bj)
    touch = (d1 * d2 < 0) & (d3 * d4 < 0)
    touch |= ((d1 == 0) & on_box(aj, bj, ai)) | ((d2 == 0) & on_box(aj, bj, bi))
    touch |= ((d3 == 0) & on_box(ai, bi, aj)) | ((d4 == 0) & on_box(ai, bi, bj))
    idx = np.arange(len(p))
    gap = np.abs(idx[:, None] - idx[None, :])
    adjacent = (gap <= 1) | (gap == len(p) - 1)  # these share a corner; folds there are 0-degree corners
    return touch & ~adjacent


def _triangulate_polygon(boundary: np.ndarray, interior: np.ndarray, poly: np.ndarray):
    """Delaunay triangles of ``boundary (nb, 2)`` then ``interior (ni, 2)`` points inside ``poly (k, 2)``.

    Returns:
        ``(triangles (m, 3) int, missing (s,) int)``: ``missing`` lists the boundary segments
        ``boundary[i]-boundary[i+1]`` that are not triangle edges (then the centroid test is not exact).
    """
    pts = np.vstack([boundary, interior])
    tris = _delaunay_ccw(pts)
    tris = tris[_inside(pts[tris].mean(axis=1), poly)]
    seg = np.arange(len(boundary))
    nxt = (seg + 1) % len(boundary)
    seg_keys = np.minimum(seg, nxt) * len(pts) + np.maximum(seg, nxt)
    return tris, seg[~np.isin(seg_keys, _edge_keys(tris, len(pts), directed=False))]


def _smoothed_interior(boundary, interior, tris, poly, h) -> np.ndarray:
    """``(ni, 2) float`` interior points moved to the mean of their neighbours (one Laplacian pass).

    A point whose new place is outside ``poly`` or nearer than :data:`_INTERIOR_OFFSET` ``h`` to its boundary
    stays where it is, so no boundary segment gets encroached.
    """
    pts = np.vstack([boundary, interior])
    keys = np.unique(_edge_keys(tris, len(pts), directed=False))
    a, b = keys // len(pts), keys % len(pts)
    degree = np.bincount(np.concatenate([a, b]), minlength=len(pts))[len(boundary) :]
    total = np.zeros((len(pts), 2))
    for c in range(2):
        total[:, c] = np.bincount(a, pts[b, c], len(pts)) + np.bincount(b, pts[a, c], len(pts))
    moved = total[len(boundary) :] / np.maximum(degree, 1)[:, None]
    ok = _inside(moved, poly) & (_segment_distance(moved, poly) >= _INTERIOR_OFFSET * h) & (degree > 0)
    return np.where(ok[:, None], moved, interior)


def _subdivide(poly: np.ndarray, h: float) -> np.ndarray:
    """``(nb, 2) float`` points along the closed polygon ``poly (k, 2)``, segments of length at most ``h``."""
    d = np.roll(poly, -1, axis=0) - poly
    count = np.maximum(1, np.ceil(np.linalg.norm(d, axis=1) / h * (1.0 - _COUNT_RTOL)).astype(np.int64))
    edge = np.repeat(np.arange(len(poly)), count)
    step = np.arange(edge.size) - np.repeat(np.cumsum(count) - count, count)
    return poly[edge] + (step / count[edge])[:, None] * d[edge]


def _polygon_point_count(poly: np.ndarray, h: float) -> float:
    """Points :func:`_subdivide` and :func:`_hex_lattice` would make for ``poly (k, 2)`` at ``h``, counted first."""
    size = poly.max(axis=0) - poly.min(axis=0)
    lattice = (size[0] / h + 2.0) * (size[1] / (h * np.sqrt(3.0) / 2.0) + 2.0)
    boundary = np.sum(np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1) / h + 1.0)
    return float(lattice + boundary)


def _hex_lattice(lo: np.ndarray, hi: np.ndarray, h: float) -> np.ndarray:
    """``(p, 2) float`` hexagonal lattice of spacing ``h`` covering the box ``lo (2,)`` to ``hi (2,)``."""
    dy = h * np.sqrt(3.0) / 2.0
    cols, rows = int((hi[0] - lo[0]) / h) + 2, int((hi[1] - lo[1]) / dy) + 2
    ix, iy = np.meshgrid(np.arange(cols), np.arange(rows))
    x = lo[0] + h * (ix + 0.5 * (iy % 2))
    return np.column_stack([x.ravel(), lo[1] + dy * iy.ravel()])


def _inside(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``(p,) bool``: points ``q (p, 2)`` strictly inside ``poly (k, 2)`` (even-odd ray casting along +x)."""
    a, b = poly[None], np.roll(poly, -1, axis=0)[None]
    qx, qy = q[:, None, 0], q[:, None, 1]
    spans = (a[..., 1] > qy) != (b[..., 1] > qy)
    dy = np.where(spans, b[..., 1] - a[..., 1], 1.0)
    x_cross = a[..., 0] + (qy - a[..., 1]) * (b[..., 0] - a[..., 0]) / dy
    return np.count_nonzero(spans & (qx < x_cross), axis=1) % 2 == 1


def _segment_distance(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``(p,) float`` distance from points ``q (p, 2)`` to the boundary of ``poly (k, 2)``."""
    a = poly[None]
    d = np.roll(poly, -1, axis=0)[None] - a
    s = np.clip(np.sum((q[:, None] - a) * d, axis=2) / np.sum(d * d, axis=2), 0.0, 1.0)
    return np.linalg.norm(q[:, None] - a - s[..., None] * d, axis=2).min(axis=1)
