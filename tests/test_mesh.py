"""Tests for mesh.py."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from msmtn_mj.mesh import GRID_DIAGONALS, MESHER_MIN_ANGLE_DEG, MIN_ANGLE_LIMIT_DEG, Mesh

_ROUND_OFF = 1e-12  # sums of a few thousand float64 areas / coordinates of O(1)
_FILE_ATOL = 1e-6  # STL and trimesh's PLY store float32 coordinates (~6e-8 relative)

_TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


def _canonical(mesh: Mesh, index_map=None) -> np.ndarray:
    """Triangles as sorted rows, each rolled to start at its smallest index (orientation kept)."""
    t = np.asarray(mesh.triangles if index_map is None else index_map[mesh.triangles])
    t = np.stack([np.roll(row, -int(np.argmin(row))) for row in t])
    return t[np.lexsort(t.T[::-1])]


def _euler(mesh: Mesh) -> int:
    return mesh.n_vertices - len(mesh.edges()) + mesh.n_triangles


def _normals_z(mesh: Mesh) -> np.ndarray:
    p = mesh.vertices[mesh.triangles]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2]


# --- validation: one test per invalid input -------------------------------------------------------------


@pytest.mark.parametrize("scale, match", [(1e160, "too large"), (1e100, "too large"), (1e-100, "too small")])
def test_coordinates_whose_areas_overflow_or_underflow_are_refused(scale, match):
    """Finite coordinates whose squared lengths or areas are not finite (or vanish) in float64 are refused."""
    with np.errstate(all="raise"):  # the check itself raises no floating-point warning
        with pytest.raises(ValueError, match=match):
            Mesh(scale * _SQUARE, [[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("scale", [1e70, 1e-70])
def test_large_and_small_but_representable_meshes_have_finite_areas(scale):
    """Just inside the limits the mesh is accepted and its areas are the scaled ones."""
    mesh = Mesh(scale * _SQUARE, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(mesh.areas(), 0.5 * scale**2 * np.ones(2), rtol=_ROUND_OFF)


def test_valid_single_triangle():
    """A single counter-clockwise triangle is a valid mesh."""
    mesh = Mesh(_TRIANGLE, [[0, 1, 2]])
    assert mesh.n_vertices == 3 and mesh.n_triangles == 1
    np.testing.assert_allclose(mesh.areas(), [0.5], rtol=_ROUND_OFF)


def test_2d_vertices_get_zero_z():
    """(n, 2) vertices are placed at z = 0."""
    mesh = Mesh(_TRIANGLE[:, :2], [[0, 1, 2]])
    np.testing.assert_array_equal(mesh.vertices, _TRIANGLE)


def test_integral_float_triangles_accepted():
    """Float triangle arrays holding whole numbers are accepted and stored as int64."""
    mesh = Mesh(_TRIANGLE, np.array([[0.0, 1.0, 2.0]]))
    assert mesh.triangles.dtype == np.int64


def test_vertices_wrong_shape():
    """Vertices that are not (n, 3) or (n, 2) are refused, quoting the shape."""
    with pytest.raises(ValueError, match=r"vertices must have shape \(n, 3\) or \(n, 2\), got \(3, 4\)"):
        Mesh(np.zeros((3, 4)), [[0, 1, 2]])


def test_vertices_wrong_dtype():
    """Non-numeric vertices are refused."""
    with pytest.raises(ValueError, match=r"vertices must be a real numeric array"):
        Mesh([["a", "b", "c"]] * 3, [[0, 1, 2]])


def test_triangles_wrong_shape():
    """Triangles that are not (m, 3) are refused, quoting the shape."""
    with pytest.raises(ValueError, match=r"triangles must have shape \(m, 3\), got \(1, 4\)"):
        Mesh(_SQUARE, [[0, 1, 2, 3]])


def test_triangles_non_integer():
    """Fractional triangle indices are refused, quoting the entry."""
    with pytest.raises(ValueError, match=r"integer vertex indices; got triangles\[0, 2\] = 2\.5"):
        Mesh(_TRIANGLE, [[0.0, 1.0, 2.5]])


def test_triangles_wrong_dtype():
    """Non-numeric triangle indices are refused."""
    with pytest.raises(ValueError, match=r"triangles must be an integer array.*dtype"):
        Mesh(_TRIANGLE, [["0", "1", "2"]])


@pytest.mark.parametrize("vertices", [np.zeros((0, 3)), []])
def test_empty_mesh(vertices):
    """A mesh with no vertices and no triangles is refused."""
    with pytest.raises(ValueError, match=r"empty mesh"):
        Mesh(vertices, np.zeros((0, 3), dtype=int))


def test_empty_triangles_with_vertices():
    """Vertices without triangles are refused as an empty mesh."""
    with pytest.raises(ValueError, match=r"empty mesh: triangles has no rows \(3 vertices given\)"):
        Mesh(_TRIANGLE, [])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_vertices_not_finite(bad):
    """NaN or inf coordinates are refused, quoting the vertex."""
    v = _TRIANGLE.copy()
    v[1, 2] = bad
    with pytest.raises(ValueError, match=r"vertices must be finite; NaN or inf at vertices\[1\]"):
        Mesh(v, [[0, 1, 2]])


@pytest.mark.parametrize(("index", "quoted"), [(3, r"\[0, 2\] = 3"), (-1, r"\[0, 2\] = -1")])
def test_index_out_of_range(index, quoted):
    """Indices outside [0, n) are refused, quoting the entry."""
    with pytest.raises(ValueError, match=r"out of range \[0, 3\): triangles" + quoted):
        Mesh(_TRIANGLE, [[0, 1, index]])


def test_repeated_vertex_in_triangle():
    """A triangle using one vertex twice is refused, quoting it."""
    with pytest.raises(ValueError, match=r"repeated vertex: triangles\[1\] = \[0, 2, 2\]"):
        Mesh(_SQUARE, [[0, 1, 2], [0, 2, 2], [0, 2, 3]])


def test_unused_vertices():
    """Vertices referenced by no triangle are refused, listing them."""
    v = np.vstack([_TRIANGLE, [[5.0, 5.0, 0.0], [6.0, 5.0, 0.0]]])
    with pytest.raises(ValueError, match=r"unused vertices \(referenced by no triangle\): 3, 4"):
        Mesh(v, [[0, 1, 2]])


def test_zero_area_triangle():
    """A triangle of collinear vertices is refused as degenerate."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"degenerate.*triangles\[0\] = \[0, 1, 2\] \(min angle 0 deg\)"):
        Mesh(v, [[0, 1, 2]])


def test_coincident_vertices_triangle():
    """A triangle with two coincident (distinct-index) vertices is refused."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"degenerate triangles.*triangles\[0\]"):
        Mesh(v, [[0, 1, 2]])


def test_near_degenerate_triangle():
    """A sliver just below the hard limit is refused, one just above it is accepted."""

    def sliver(angle_deg):
        return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.5 * np.tan(np.radians(angle_deg)), 0.0]])

    with pytest.raises(ValueError, match=r"degenerate triangles \(zero area or min angle below MIN_ANGLE"):
        Mesh(sliver(0.5 * MIN_ANGLE_LIMIT_DEG), [[0, 1, 2]])
    mesh = Mesh(sliver(2.0 * MIN_ANGLE_LIMIT_DEG), [[0, 1, 2]])
    np.testing.assert_allclose(mesh.min_angles(), [2.0 * MIN_ANGLE_LIMIT_DEG], rtol=1e-9)


@pytest.mark.parametrize("second", [[0, 1, 2], [1, 2, 0], [0, 2, 1]])
def test_duplicate_triangles(second):
    """Two triangles on the same vertex set, in any order, are refused."""
    pattern = r"duplicate triangles: triangles \[0, 2\] all use vertices \[0, 1, 2\]"
    with pytest.raises(ValueError, match=pattern):
        Mesh(_SQUARE, [[0, 1, 2], [0, 2, 3], second])


def test_non_manifold_edge():
    """An edge shared by three triangles is refused, naming the edge and triangles."""
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    with pytest.raises(ValueError, match=r"non-manifold edges.*: edge \(0, 1\) in triangles \[0, 1, 2\]"):
        Mesh(v, [[0, 1, 2], [1, 0, 3], [1, 0, 4]])


def test_inconsistent_orientation():
    """Two triangles traversing a shared edge the same way are refused."""
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0]])
    with pytest.raises(ValueError, match=r"inconsistent orientation.*: edge 0 -> 1 in triangles \[0, 1\]"):
        Mesh(v, [[0, 1, 2], [0, 1, 3]])


def test_error_lists_are_truncated():
    """Long lists of offenders are cut after ten entries, saying how many more there are."""
    v = np.vstack([_TRIANGLE, np.zeros((15, 3))])
    with pytest.raises(ValueError, match=r"3, 4, 5, 6, 7, 8, 9, 10, 11, 12 \(and 5 more\)"):
        Mesh(v, [[0, 1, 2]])


def test_arrays_are_read_only():
    """The mesh arrays cannot be modified in place."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    with pytest.raises(ValueError):
        mesh.vertices[0, 0] = 1.0


# --- grid ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("diagonal", GRID_DIAGONALS)
@pytest.mark.parametrize(("nx", "ny"), [(1, 1), (3, 2), (10, 10), (7, 4)])
def test_grid_counts_and_area(diagonal, nx, ny):
    """Counts, total area width x height, all triangles counter-clockwise seen from +z."""
    width, height = 1.5, 0.8
    mesh = Mesh.grid(width, height, nx, ny, diagonal=diagonal)
    assert mesh.n_vertices == (nx + 1) * (ny + 1)
    assert mesh.n_triangles == 2 * nx * ny
    assert abs(mesh.areas().sum() - width * height) <= _ROUND_OFF
    assert np.all(_normals_z(mesh) > 0)
    assert _euler(mesh) == 1


def test_grid_flexcomp_convention():
    """Vertex (ix, iy) is ix (ny + 1) + iy; every cell is split along (ix, iy)-(ix+1, iy+1)."""
    nx, ny, width, height = 4, 3, 2.0, 1.0
    mesh = Mesh.grid(width, height, nx, ny)
    ix, iy = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    index = ix * (ny + 1) + iy
    x = mesh.vertices[index.ravel()]
    np.testing.assert_allclose(x[:, 0], (-0.5 + ix.ravel() / nx) * width, atol=_ROUND_OFF)
    np.testing.assert_allclose(x[:, 1], (-0.5 + iy.ravel() / ny) * height, atol=_ROUND_OFF)
    cells = mesh.triangles.reshape(nx * ny, 2, 3)
    cx, cy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    v00, v10 = index[cx, cy].ravel(), index[cx + 1, cy].ravel()
    v01, v11 = index[cx, cy + 1].ravel(), index[cx + 1, cy + 1].ravel()
    np.testing.assert_array_equal(cells[:, 0], np.stack([v00, v10, v11], axis=1))
    np.testing.assert_array_equal(cells[:, 1], np.stack([v00, v11, v01], axis=1))


def test_grid_unionjack_centre_has_eight_neighbours():
    """The centre of a 10 x 10 union-jack grid has 8 neighbours, flexcomp's 6."""
    mesh = Mesh.grid(1.0, 1.0, 10, 10, diagonal="unionjack")
    centre = mesh.vertex_nearest((0.0, 0.0))
    assert centre == 5 * 11 + 5
    edges = mesh.edges()
    assert np.count_nonzero((edges == centre).any(axis=1)) == 8
    flex = Mesh.grid(1.0, 1.0, 10, 10).edges()
    assert np.count_nonzero((flex == centre).any(axis=1)) == 6


def test_grid_boundary_is_perimeter():
    """A grid's boundary is its perimeter, oriented counter-clockwise."""
    nx, ny = 5, 3
    mesh = Mesh.grid(2.0, 1.0, nx, ny, diagonal="alternate")
    ix, iy = np.divmod(np.arange(mesh.n_vertices), ny + 1)
    perimeter = np.flatnonzero((ix == 0) | (ix == nx) | (iy == 0) | (iy == ny))
    np.testing.assert_array_equal(mesh.boundary_vertices(), perimeter)
    b = mesh.boundary_edges()
    assert len(b) == 2 * (nx + ny)
    x = mesh.vertices
    loop_area = 0.5 * np.sum(x[b[:, 0], 0] * x[b[:, 1], 1] - x[b[:, 1], 0] * x[b[:, 0], 1])
    assert abs(loop_area - 2.0) <= _ROUND_OFF  # oriented as the triangles: counter-clockwise


def test_edges_sorted_unique():
    """edges() rows are unique, (a < b) and sorted."""
    edges = Mesh.grid(1.0, 1.0, 3, 3, diagonal="unionjack").edges()
    assert np.all(edges[:, 0] < edges[:, 1])
    assert len(np.unique(edges, axis=0)) == len(edges)
    np.testing.assert_array_equal(edges, edges[np.lexsort(edges.T[::-1])])


def test_grid_rejects_bad_size():
    """A non-positive grid size is refused."""
    with pytest.raises(ValueError, match=r"width must be a finite length > 0, got -1\.0"):
        Mesh.grid(-1.0, 1.0, 2, 2)


# --- disk ---------------------------------------------------------------------------------------------------


def test_disk_area_converges():
    """Area error decreases under refinement at the rate O(h^2) of an inscribed polygon."""
    radius = 0.7
    hs = radius / np.array([2, 4, 8, 16])
    errors = np.array([abs(Mesh.disk(radius, h).areas().sum() - np.pi * radius**2) for h in hs])
    assert np.all(np.diff(errors) < 0)
    slope = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    assert 1.8 < slope < 2.2


@pytest.mark.parametrize("h", [1.0, 0.45, 0.2, 0.07, 0.031])
def test_disk_structure_and_quality(h):
    """Centre vertex, boundary on the circle, counter-clockwise, no slivers, disk topology."""
    radius = 1.3
    mesh = Mesh.disk(radius, h)
    np.testing.assert_array_equal(mesh.vertices[0], [0.0, 0.0, 0.0])
    assert mesh.vertex_nearest((0.0, 0.0)) == 0
    boundary = mesh.boundary_vertices()
    np.testing.assert_allclose(np.linalg.norm(mesh.vertices[boundary], axis=1), radius, rtol=_ROUND_OFF)
    inner = np.setdiff1d(np.arange(mesh.n_vertices), boundary)
    assert np.all(np.linalg.norm(mesh.vertices[inner], axis=1) < radius * (1 - _ROUND_OFF))
    assert np.all(_normals_z(mesh) > 0)
    assert mesh.min_angles().min() >= MESHER_MIN_ANGLE_DEG
    assert _euler(mesh) == 1
    n_rings = int(np.ceil(radius / h))
    assert len(boundary) == 6 * n_rings
    np.testing.assert_array_equal(boundary, np.arange(mesh.n_vertices - 6 * n_rings, mesh.n_vertices))
    inscribed = 0.5 * len(boundary) * radius**2 * np.sin(2 * np.pi / len(boundary))
    assert abs(mesh.areas().sum() - inscribed) <= _ROUND_OFF * mesh.n_triangles  # covers the whole polygon
    lengths = np.linalg.norm(np.diff(mesh.vertices[mesh.edges()], axis=1)[:, 0], axis=1)
    assert lengths.max() <= 1.5 * h


def test_disk_rejects_bad_arguments():
    """Non-positive or NaN disk sizes are refused."""
    with pytest.raises(ValueError, match=r"radius must be a finite length > 0, got 0"):
        Mesh.disk(0, 0.1)
    with pytest.raises(ValueError, match=r"h must be a finite length > 0, got nan"):
        Mesh.disk(1.0, float("nan"))


# --- polygon ------------------------------------------------------------------------------------------------

_POLYGONS = {
    "square": [(0, 0), (1, 0), (1, 1), (0, 1)],
    "clockwise": [(0, 0), (0, 1), (1, 1), (1, 0)],
    "triangle": [(0, 0), (1, 0), (0.5, 0.9)],
    "L": [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)],
    "slot": [(0, 0), (3, 0), (3, 1), (2.1, 1), (2.1, 0.2), (1.9, 0.2), (1.9, 1), (0, 1)],
}


_STAR = [
    [0.826, 0.016], [0.228, 0.067], [0.337, 0.314], [-0.325, 0.566], [-0.113, 0.055], [-0.806, 0.277],
    [-0.329, -0.343], [-0.141, -0.289], [-0.043, -0.297], [0.635, -0.26], [0.134, -0.051], [0.3, -0.11],
]  # fmt: skip


def _shoelace(p):
    q = np.roll(p, -1, axis=0)
    return 0.5 * np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])


@pytest.mark.parametrize("name", sorted(_POLYGONS))
@pytest.mark.parametrize("h", [0.25, 0.06])
def test_polygon(name, h):
    """Exact area, counter-clockwise, good quality, boundary vertices on the polygon, starts at points[0]."""
    points = np.array(_POLYGONS[name], dtype=float)
    mesh = Mesh.polygon(points, h)
    assert abs(mesh.areas().sum() - abs(_shoelace(points))) <= _ROUND_OFF * mesh.n_triangles
    assert np.all(_normals_z(mesh) > 0)
    assert mesh.min_angles().min() >= MESHER_MIN_ANGLE_DEG
    assert _euler(mesh) == 1
    np.testing.assert_array_equal(mesh.vertices[0, :2], points[0])
    a, d = points, np.roll(points, -1, axis=0) - points
    x = mesh.vertices[mesh.boundary_vertices(), :2]
    s = np.clip(np.sum((x[:, None] - a) * d, axis=2) / np.sum(d * d, axis=1), 0, 1)
    dist = np.linalg.norm(x[:, None] - a - s[..., None] * d, axis=2).min(axis=1)
    assert dist.max() <= _ROUND_OFF


def test_polygon_rejects_self_intersection():
    """A bow-tie polygon is refused, naming the crossing edges."""
    with pytest.raises(ValueError, match=r"not simple, edges 0 and 2 intersect"):
        Mesh.polygon([(0, 0), (1, 1), (1, 0), (0, 1)], 0.1)


def test_polygon_rejects_zero_area():
    """A polygon of (near) zero area is refused."""
    with pytest.raises(ValueError, match=r"zero area"):
        Mesh.polygon([(0, 0), (1, 0), (1, 1e-13), (0, 1e-13)], 0.1)


@pytest.mark.parametrize(
    "points",
    [[(0, 0), (1, 0), (2, 0)], [(0, 0), (1, 0), (1, 1), (0.5, 1), (0.5, 1e-4), (0.49999, 1), (0, 1)]],
    ids=["fold back", "needle slit"],
)
def test_polygon_rejects_sharp_corner(points):
    """Corners below the hard angle limit (a fold or a needle slit) are refused, naming the corner."""
    with pytest.raises(ValueError, match=r"corners sharper than MIN_ANGLE_LIMIT_DEG.*corner [24] \("):
        Mesh.polygon(points, 0.1)


def test_polygon_splits_encroached_segments():
    """A spiky star needs boundary splits; the mesh still conforms to the polygon exactly."""
    points = np.array(_STAR)
    h = 0.14
    mesh = Mesh.polygon(points, h)
    lengths = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    assert len(mesh.boundary_vertices()) > np.ceil(lengths / h).sum()
    assert abs(mesh.areas().sum() - _shoelace(points)) <= _ROUND_OFF * mesh.n_triangles
    assert _euler(mesh) == 1


def test_polygon_rejects_bad_shape():
    """Fewer than three corners are refused."""
    with pytest.raises(ValueError, match=r"points must have shape \(k, 2\) with k >= 3, got \(2, 2\)"):
        Mesh.polygon([(0, 0), (1, 0)], 0.1)


# --- rigid placement ----------------------------------------------------------------------------------------


def test_transformed_is_rigid():
    """Areas, angles and topology are unchanged; vertices move as R x + t."""
    rng = np.random.default_rng(0)
    mesh = Mesh.disk(1.0, 0.25)
    rotation = Rotation.random(random_state=rng).as_matrix()
    translation = rng.normal(size=3)
    moved = mesh.transformed(rotation, translation)
    np.testing.assert_allclose(moved.vertices, mesh.vertices @ rotation.T + translation, atol=_ROUND_OFF)
    np.testing.assert_array_equal(moved.triangles, mesh.triangles)
    np.testing.assert_allclose(moved.areas(), mesh.areas(), rtol=1e-9)
    np.testing.assert_allclose(moved.min_angles(), mesh.min_angles(), rtol=1e-9)
    np.testing.assert_array_equal(mesh.transformed().vertices, mesh.vertices)


def test_transformed_rejects_reflection_and_bad_shapes():
    """Reflections, scalings and wrong shapes are refused."""
    mesh = Mesh.grid(1.0, 1.0, 1, 1)
    with pytest.raises(ValueError, match=r"rotation must be a proper rotation.*det R = -1"):
        mesh.transformed(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match=r"rotation must be a proper rotation.*max\|R R\^T - I\| = 3"):
        mesh.transformed(2 * np.eye(3))
    with pytest.raises(ValueError, match=r"rotation must be a finite \(3, 3\) array, got shape \(2, 2\)"):
        mesh.transformed(np.eye(2))
    with pytest.raises(ValueError, match=r"translation must be a finite \(3,\) array, got shape \(2,\)"):
        mesh.transformed(translation=[1.0, 2.0])


# --- trimesh and files --------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["obj", "stl", "ply"])
def test_load_round_trip(tmp_path, ext):
    """A mesh written by trimesh loads back with the same vertices and oriented triangles."""
    mesh = Mesh.disk(1.0, 0.3)
    path = tmp_path / f"disk.{ext}"
    mesh.to_trimesh().export(path)
    loaded = Mesh.load(path)
    assert (loaded.n_vertices, loaded.n_triangles) == (mesh.n_vertices, mesh.n_triangles)
    # STL has no shared vertices, so its numbering is first occurrence; map by position
    dist = np.linalg.norm(loaded.vertices[:, None] - mesh.vertices[None], axis=2)
    index_map = np.argmin(dist, axis=1)
    assert dist.min(axis=1).max() <= _FILE_ATOL
    np.testing.assert_array_equal(_canonical(loaded, index_map), _canonical(mesh))
    if ext != "stl":
        np.testing.assert_array_equal(index_map, np.arange(mesh.n_vertices))


def test_load_stl_without_merging_gives_triangle_soup(tmp_path):
    """Without merging, an STL loads as disconnected triangles."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    path = tmp_path / "grid.stl"
    mesh.to_trimesh().export(path)
    soup = Mesh.load(path, merge_vertices=False)
    assert soup.n_vertices == 3 * mesh.n_triangles
    assert len(soup.boundary_edges()) == 3 * mesh.n_triangles


def test_load_missing_file(tmp_path):
    """A missing file raises FileNotFoundError."""
    with pytest.raises(FileNotFoundError, match=r"no such mesh file"):
        Mesh.load(tmp_path / "missing.obj")


#: Garbage files and what trimesh does with them: raw IndexError, KeyError, NotImplementedError, a missing
#: optional package (ModuleNotFoundError), or an empty mesh.
_GARBAGE = {
    "bad_index.obj": "v 0 0 0\nv 1 0 0\nf 1 2 5\n",
    "short.off": "OFF\n3 1 0\n0 0 0\n",
    "columns.ply": "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n",
    "noise.ply": "garbage",
    "noise.3mf": "garbage",
    "noise.xaml": "garbage",
    "noise.dae": "garbage",
    "noise.glb": "garbage",
    "noise.txt": "garbage",
    "no_extension": "garbage",
    "empty.stl": "solid\n",
    "binary.obj": "\x89PNG\r\n\x1a\n" + "x" * 100,
}


@pytest.mark.parametrize("name", list(_GARBAGE))
def test_load_garbage_raises_a_value_error_naming_the_file(tmp_path, name):
    """Whatever trimesh's loader raises on a garbage file, Mesh.load raises ValueError naming the file."""
    path = tmp_path / name
    path.write_text(_GARBAGE[name])
    with pytest.raises(ValueError) as info:
        Mesh.load(path)
    assert str(path) in str(info.value) and str(info.value).startswith("path:")


def test_load_refuses_a_folder_and_a_non_path(tmp_path):
    """A folder is not a mesh file; a number is not a file name."""
    with pytest.raises(ValueError, match="not a file"):
        Mesh.load(tmp_path)
    with pytest.raises(TypeError, match="path"):
        Mesh.load(3)


def test_from_trimesh_rejects_other_objects():
    """Objects without vertices and faces are refused."""
    with pytest.raises(ValueError, match=r"tm must be a trimesh.Trimesh.*got Scene"):
        Mesh.from_trimesh(trimesh.Scene())


def test_to_trimesh_keeps_numbering():
    """to_trimesh keeps vertices, faces and their numbering."""
    mesh = Mesh.grid(1.0, 2.0, 3, 2, diagonal="unionjack")
    tm = mesh.to_trimesh()
    np.testing.assert_array_equal(tm.vertices, mesh.vertices)
    np.testing.assert_array_equal(tm.faces, mesh.triangles)
    assert abs(tm.area - 2.0) <= _ROUND_OFF


def test_closed_icosphere_validates():
    """A closed, outward-oriented sphere is valid, has no boundary and Euler characteristic 2."""
    mesh = Mesh.from_trimesh(trimesh.creation.icosphere(subdivisions=2))
    assert len(mesh.boundary_edges()) == 0 and len(mesh.boundary_vertices()) == 0
    assert _euler(mesh) == 2


def test_hemisphere_file_loads_and_validates(tmp_path):
    """A curved open membrane (upper half of an icosphere) loads from .ply and keeps its orientation."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    sphere.update_faces(sphere.triangles_center[:, 2] > 0)
    sphere.remove_unreferenced_vertices()
    path = tmp_path / "hemisphere.ply"
    sphere.export(path)
    mesh = Mesh.load(path)
    assert mesh.n_triangles == len(sphere.faces)
    assert _euler(mesh) == 1
    p = mesh.vertices[mesh.triangles]
    normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert np.all(np.sum(normals * p.mean(axis=1), axis=1) > 0)  # outward
    np.testing.assert_allclose(mesh.areas().sum(), sphere.area, rtol=_FILE_ATOL)
    assert np.all(mesh.vertices[mesh.boundary_vertices(), 2] < 0.5)
