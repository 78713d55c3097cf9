"""Triangle meshes of membranes: construction, generators, loading and validation.

A :class:`Mesh` is checked once, when it is built, so that the kernels downstream can assume clean input:
finite vertices (and finite edge lengths and areas: no overflow), integer in-range indices, every vertex
used, no duplicate or degenerate triangles, every
edge shared by at most two triangles, and a consistent orientation (two triangles sharing an edge traverse
it in opposite directions). Triangles that meet at a single vertex only (a "bow tie") are allowed.
Triangle quality is measured by the smallest corner angle, see :meth:`Mesh.min_angles`; below
:data:`MIN_ANGLE_LIMIT_DEG` a triangle counts as degenerate.

Generators: :meth:`Mesh.grid` (structured, MuJoCo flexcomp numbering), :meth:`Mesh.disk` and
:meth:`Mesh.polygon` (unstructured, Delaunay); files through trimesh: :meth:`Mesh.load`.
"""

from __future__ import annotations

import math
import os

import numpy as np

from msmtn_mj.mesh import geometry
from msmtn_mj.mesh.checks import (  # noqa: F401  (MIN_ANGLE_LIMIT_DEG, MAX_GENERATED_VERTICES are re-exported)
    MAX_GENERATED_VERTICES,
    MIN_ANGLE_LIMIT_DEG,
    _as_length,
    _as_triangles,
    _as_vertices,
    _check_degenerate,
    _check_derived,
    _check_duplicates,
    _check_finite,
    _check_manifold,
    _check_orientation,
    _check_repeated_corners,
    _check_unused,
    _check_vertex_count,
    _corner_angles,
    _directed_edges,
    _edge_keys,
)
from msmtn_mj.mesh.meshing import (
    _COUNT_RTOL,
    _INTERIOR_OFFSET,
    _as_polygon,
    _delaunay_ccw,
    _hex_lattice,
    _inside,
    _merge_coincident,
    _polygon_point_count,
    _segment_distance,
    _smoothed_interior,
    _subdivide,
    _triangulate_polygon,
)

#: Diagonal patterns of :meth:`Mesh.grid`.
GRID_DIAGONALS = ("flexcomp", "alternate", "unionjack")

#: Smallest angle (degrees) that :meth:`Mesh.disk` and :meth:`Mesh.polygon` reach for h well below the
#: domain size and polygons without corners sharper than this; Delaunay meshes of near-uniform points
#: usually give 30 deg or more, 20 deg is the common "good mesh" bar.
MESHER_MIN_ANGLE_DEG = 20.0

#: Absolute tolerance on ``R R^T = I`` in :meth:`Mesh.transformed`; admits rotations stored in float32.
_ROTATION_ATOL = 1e-6


#: Rounds of boundary-segment splitting :meth:`Mesh.polygon` tries before giving up (each halves a segment).
_MAX_SPLITS = 30

#: Laplacian smoothing passes over the interior points of :meth:`Mesh.polygon`; they close the gaps that the
#: unaligned lattice leaves at the boundary (random polygons: worst angle 20.6 -> 23.1, median 26 -> 30 deg).
_SMOOTHING_PASSES = 3


def _cell_count(name: str, value) -> int:
    """A whole number of cells >= 1, or a ValueError naming the argument."""
    try:
        count = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a whole number of cells >= 1, got {value!r}") from None
    if isinstance(value, bool) or not count.is_integer() or count < 1:
        raise ValueError(f"{name} must be a whole number of cells >= 1, got {value!r}")
    return int(count)


class Mesh:
    """A triangle mesh: ``vertices (n, 3) float`` and ``triangles (m, 3) int``.

    Args:
        vertices: ``(n, 3)`` (or ``(n, 2)``, then z = 0) positions.
        triangles: ``(m, 3)`` vertex indices, counter-clockwise seen from the membrane's front side.
            An integer array, or floats holding integral values.

    Raises:
        ValueError: if the mesh is empty or invalid (see the module docstring); the message names the
            problem and the offending indices.
    """

    def __init__(self, vertices, triangles):
        v = _as_vertices(vertices)
        t = _as_triangles(triangles, len(v))
        if len(t) == 0:
            raise ValueError(f"empty mesh: triangles has no rows ({len(v)} vertices given)")
        _check_finite(v)
        _check_repeated_corners(t)
        _check_unused(t, len(v))
        _check_duplicates(t)
        _check_derived(v, t)
        _check_degenerate(v, t)
        _check_manifold(t, len(v))
        _check_orientation(t, len(v))
        self.vertices = np.ascontiguousarray(v)
        self.triangles = np.ascontiguousarray(t)
        self.vertices.setflags(write=False)
        self.triangles.setflags(write=False)

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``n``."""
        return len(self.vertices)

    @property
    def n_triangles(self) -> int:
        """Number of triangles ``m``."""
        return len(self.triangles)

    def rest_coordinates(self) -> np.ndarray:
        """``(m, 3, 2) float`` corner coordinates of each triangle in its own rest plane."""
        return geometry.rest_coordinates(self.vertices, self.triangles)

    def areas(self) -> np.ndarray:
        """``(m,) float`` rest areas."""
        return geometry.areas(self.rest_coordinates())

    def min_angles(self) -> np.ndarray:
        """``(m,) float`` smallest corner angle of each triangle, in degrees (60 for an equilateral one)."""
        return _corner_angles(self.vertices[self.triangles]).min(axis=1)

    def edges(self) -> np.ndarray:
        """``(e, 2) int`` unique undirected edges, each row ``(a, b)`` with ``a < b``, rows sorted."""
        keys = np.unique(_edge_keys(self.triangles, self.n_vertices, directed=False))
        return np.stack([keys // self.n_vertices, keys % self.n_vertices], axis=1)

    def boundary_edges(self) -> np.ndarray:
        """``(b, 2) int`` edges used by one triangle only, oriented as in that triangle.

        Rows are sorted by their undirected edge; empty ``(0, 2)`` for a closed surface.
        """
        directed = _directed_edges(self.triangles)
        keys = _edge_keys(self.triangles, self.n_vertices, directed=False)
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        once = np.flatnonzero(counts[inverse] == 1)
        return directed[once[np.argsort(keys[once])]]

    def boundary_vertices(self) -> np.ndarray:
        """``(nb,) int`` sorted indices of the vertices on the boundary."""
        return np.unique(self.boundary_edges())

    def transformed(self, rotation=None, translation=None) -> "Mesh":
        """The mesh placed rigidly: ``x' = R x + t``, same triangles.

        Args:
            rotation: ``(3, 3) float`` proper rotation ``R`` (orthonormal, det +1); identity if None.
            translation: ``(3,) float`` translation ``t``; zero if None.

        Returns:
            A new :class:`Mesh`.
        """
        r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        t = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"rotation must be a finite (3, 3) array, got shape {r.shape}: {r.tolist()}")
        dev = float(np.abs(r @ r.T - np.eye(3)).max())
        if dev > _ROTATION_ATOL or np.linalg.det(r) < 0:
            raise ValueError(
                f"rotation must be a proper rotation (R R^T = I within {_ROTATION_ATOL}, det R = +1); "
                f"got max|R R^T - I| = {dev:.3g}, det R = {np.linalg.det(r):.6g}"
            )
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"translation must be a finite (3,) array, got shape {t.shape}: {t.tolist()}")
        return Mesh(self.vertices @ r.T + t, self.triangles)

    def vertex_nearest(self, point) -> int:
        """Index of the vertex nearest to ``point`` (``(3,)`` or ``(2,)``)."""
        p = np.zeros(3)
        p[: len(point)] = point
        return int(np.argmin(np.linalg.norm(self.vertices - p, axis=1)))

    @classmethod
    def grid(cls, width: float, height: float, nx: int, ny: int, *, diagonal: str = "flexcomp") -> "Mesh":
        """A ``width x height`` rectangle in the xy plane, centred at the origin, of ``nx x ny`` cells.

        Vertex ``(ix, iy)`` has index ``ix * (ny + 1) + iy``, as in MuJoCo's ``flexcomp type="grid"``.

        Args:
            width: extent along x.
            height: extent along y.
            nx: cells along x.
            ny: cells along y.
            diagonal: ``"flexcomp"``: every cell split along ``(ix, iy)-(ix+1, iy+1)`` (MuJoCo's choice);
                ``"alternate"``: the diagonal flips from one row of cells to the next;
                ``"unionjack"``: it flips from cell to cell in a checkerboard, so diagonals meet at
                every other vertex (the centre vertex when nx and ny are even), the "union jack" pattern.
        """
        if diagonal not in GRID_DIAGONALS:
            raise ValueError(f"diagonal must be one of {GRID_DIAGONALS}, got {diagonal!r}")
        nx, ny = _cell_count("nx", nx), _cell_count("ny", ny)
        _as_length(width, "width")
        _as_length(height, "height")
        _check_vertex_count((nx + 1) * (ny + 1), f"Mesh.grid(nx={nx}, ny={ny})")
        xs = np.linspace(-0.5 * width, 0.5 * width, nx + 1)
        ys = np.linspace(-0.5 * height, 0.5 * height, ny + 1)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        vertices = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        ix, iy = ix.ravel(), iy.ravel()
        v00 = ix * (ny + 1) + iy
        v10, v01, v11 = v00 + ny + 1, v00 + 1, v00 + ny + 2
        if diagonal == "flexcomp":
            main = np.ones(ix.size, dtype=bool)
        elif diagonal == "alternate":
            main = iy % 2 == 0
        else:
            main = (ix + iy + nx // 2 + ny // 2) % 2 == 0
        tri_main = np.stack([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)], 1)
        tri_anti = np.stack([np.stack([v00, v10, v01], 1), np.stack([v10, v11, v01], 1)], 1)
        tris = np.where(main[:, None, None], tri_main, tri_anti).reshape(-1, 3)
        return cls(vertices, tris)

    @classmethod
    def disk(cls, radius: float, h: float) -> "Mesh":
        """An unstructured disk of ``radius`` in the xy plane, centred at the origin, edge length about ``h``.

        Points lie on ``K = ceil(radius / h)`` concentric rings, ring ``k`` at radius ``k radius / K`` with
        ``6 k`` equally spaced points (a hexagonal lattice bent onto circles), and are joined by a Delaunay
        triangulation. Vertex 0 is exactly the centre (for point loads); the last ``6 K`` vertices lie on the
        circle. Triangles are counter-clockwise seen from +z, with smallest angles well above
        :data:`MESHER_MIN_ANGLE_DEG`. The area is that of the inscribed ``6 K``-gon, so it converges to
        ``pi radius^2`` as ``O(h^2)``.

        Args:
            radius: disk radius, > 0.
            h: target edge length, > 0 (radial spacing ``radius / K <= h``, tangential about ``1.05`` that).
        """
        radius = _as_length(radius, "radius")
        h = _as_length(h, "h")
        rings = math.ceil(radius / h * (1.0 - _COUNT_RTOL)) if math.isfinite(radius / h) else math.inf
        _check_vertex_count(1 + 3 * rings * (rings + 1), f"Mesh.disk(radius={radius!r}, h={h!r})")
        n_rings = max(1, int(rings))
        ring = np.repeat(np.arange(1, n_rings + 1), 6 * np.arange(1, n_rings + 1))
        slot = np.arange(ring.size) - 3 * ring * (ring - 1)  # ring k starts after 3 k (k - 1) points
        theta = 2.0 * np.pi * slot / (6 * ring)
        r = radius * ring / n_rings
        points = np.vstack([np.zeros((1, 2)), np.column_stack([r * np.cos(theta), r * np.sin(theta)])])
        return cls(points, _delaunay_ccw(points))

    @classmethod
    def polygon(cls, points, h: float) -> "Mesh":
        """An unstructured mesh of a simple polygon (convex or not, no holes) in the xy plane.

        The edges are split into segments of length at most ``h``; interior points of a hexagonal lattice of
        spacing ``h`` that lie inside and at least ``h / 2`` from the boundary are added; a Delaunay
        triangulation of all points is kept where triangle centroids fall inside. A boundary segment that
        Delaunay misses (a thin part of the polygon) is halved until it appears, so the mesh covers the
        polygon exactly; then a few Laplacian passes smooth the interior points. Vertices start with the
        boundary, counter-clockwise from ``points[0]``. The mesh is uniform, so corners sharper than
        :data:`MESHER_MIN_ANGLE_DEG` and edges much shorter than ``h`` bound the quality near them.

        Point-in-polygon tests cost ``(lattice points) x k`` memory, so keep ``k`` to a few hundred corners.

        Args:
            points: ``(k, 2) float`` corners in order (either sense; a repeated closing corner is dropped).
            h: target edge length, > 0.

        Raises:
            ValueError: if the polygon is self-intersecting, of (near) zero area, has a corner sharper than
                :data:`MIN_ANGLE_LIMIT_DEG`, or cannot be meshed at this ``h``.
        """
        poly = _as_polygon(points)
        h = _as_length(h, "h")
        _check_vertex_count(_polygon_point_count(poly, h), f"Mesh.polygon({len(poly)} corners, h={h!r})")
        boundary = _subdivide(poly, h)
        lattice = _hex_lattice(poly.min(axis=0), poly.max(axis=0), h)
        clear = _segment_distance(lattice, poly) >= _INTERIOR_OFFSET * h
        interior = lattice[_inside(lattice, poly) & clear]
        for _ in range(_MAX_SPLITS):
            tris, missing = _triangulate_polygon(boundary, interior, poly)
            if missing.size == 0:
                break
            mids = 0.5 * (boundary[missing] + boundary[(missing + 1) % len(boundary)])
            boundary = np.insert(boundary, missing + 1, mids, axis=0)
        else:
            raise ValueError(
                f"polygon: boundary not recovered after {_MAX_SPLITS} segment splits at h={h}; "
                "the polygon is too thin for this h"
            )
        for _ in range(_SMOOTHING_PASSES):
            moved = _smoothed_interior(boundary, interior, tris, poly, h)
            moved_tris, missing = _triangulate_polygon(boundary, moved, poly)
            if missing.size:
                break  # keep the last mesh that conforms to the boundary
            interior, tris = moved, moved_tris
        return cls(np.vstack([boundary, interior]), tris)

    @classmethod
    def from_trimesh(cls, tm, *, merge_vertices: bool = True) -> "Mesh":
        """A mesh from a ``trimesh.Trimesh`` (its ``vertices`` and ``faces``).

        Args:
            tm: the trimesh.
            merge_vertices: merge vertices with exactly equal coordinates (as STL's per-facet copies), keeping
                the first copy and the order of first occurrence; nothing changes when there are none. Nearly
                coincident vertices are never merged.
        """
        if not (hasattr(tm, "vertices") and hasattr(tm, "faces")):
            raise ValueError(f"tm must be a trimesh.Trimesh with vertices and faces, got {type(tm).__name__}")
        v = np.asarray(tm.vertices, dtype=np.float64)
        f = np.asarray(tm.faces)
        if merge_vertices and v.ndim == 2 and np.all(np.isfinite(v)) and len(v) > 0:
            v, f = _merge_coincident(v, f)
        return cls(v, f)

    @classmethod
    def load(cls, path, *, merge_vertices: bool = True) -> "Mesh":
        """A mesh from any file trimesh reads (``.obj``, ``.stl``, ``.ply``, ...), read without processing.

        Uses ``trimesh.load(path, force="mesh", process=False)`` (several bodies are concatenated) and then
        :meth:`from_trimesh`, which merges exactly coincident vertices if ``merge_vertices``.

        Args:
            path: a file name (``str`` or path-like).
            merge_vertices: see :meth:`from_trimesh`.

        Raises:
            TypeError: if ``path`` is not a ``str`` or path-like.
            FileNotFoundError: if ``path`` does not exist.
            ValueError: naming the file, if trimesh cannot read it (a garbled file, an unknown format, a format
                that needs an optional package trimesh does not have) or it holds no valid membrane mesh.
        """
        import trimesh

        if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"path must be a file name (str or path-like), got {type(path).__name__}")
        name = os.fspath(path)
        if not os.path.exists(name):
            raise FileNotFoundError(f"path: no such mesh file {name!r}")
        if not os.path.isfile(name):
            raise ValueError(f"path: {name!r} is not a file")
        try:
            tm = trimesh.load(name, force="mesh", process=False)
        except ImportError as err:
            raise ValueError(
                f"path: cannot read {name!r}: trimesh needs an optional package for this format ({err})"
            ) from err
        except Exception as err:  # trimesh's loaders raise anything on garbage: IndexError, KeyError, ...
            raise ValueError(f"path: cannot read a mesh from {name!r} ({type(err).__name__}: {err})") from err
        try:
            return cls.from_trimesh(tm, merge_vertices=merge_vertices)
        except ValueError as err:
            raise ValueError(f"path: {name!r} holds no valid membrane mesh: {err}") from err

    def to_trimesh(self):
        """The mesh as a ``trimesh.Trimesh`` (copies, unprocessed, same numbering)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices.copy(), faces=self.triangles.copy(), process=False)
