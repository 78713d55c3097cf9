"""Tests for mesh/graded.py: Triangle's graded meshes keep the domain, held vertices, segments and load points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msmtn_mj.mesh import Mesh
from msmtn_mj.mesh.graded import EQUILATERAL, MIN_ANGLE_DEG, background_size, graded_mesh, plane_frame

#: Areas of two meshes of one domain agree to round-off.
_AREA_RTOL = 1e-12
#: Triangle keeps the asked smallest angle; a degree of slack for its floating-point predicates.
_ANGLE_SLACK_DEG = 0.5


def _square(cells=10):
    return Mesh.grid(1.0, 1.0, cells, cells)


def test_square_keeps_area_rim_load_point_and_quality():
    """The unit square graded toward its centre: area 1, the rim held, a vertex at the load, angles >= 28 deg."""
    mesh = _square()
    size = lambda p: 0.01 + 0.3 * np.linalg.norm(p, axis=1)  # noqa: E731
    g, held, kept = graded_mesh(mesh, size, fixed=mesh.boundary_vertices(), keep=[[0.0, 0.0, 0.0]])
    assert math.isclose(np.abs(g.areas()).sum(), 1.0, rel_tol=_AREA_RTOL)
    np.testing.assert_array_equal(held, g.boundary_vertices())  # new rim vertices are held too
    np.testing.assert_allclose(g.vertices[kept[0]], 0.0, atol=1e-15)
    assert g.min_angles().min() >= MIN_ANGLE_DEG - _ANGLE_SLACK_DEG
    for p in mesh.vertices[mesh.boundary_vertices()]:  # every held vertex at its position
        assert np.linalg.norm(g.vertices - p, axis=1).min() < 1e-15
    # graded: the triangles at the centre are smaller than those at the rim, as the field asks
    c = g.vertices[g.triangles].mean(axis=1)
    r = np.linalg.norm(c, axis=1)
    assert np.abs(g.areas())[r < 0.05].max() < 0.1 * np.abs(g.areas())[r > 0.4].mean()
    # the triangles keep the orientation of the input (normal +z)
    assert np.all(np.cross(g.vertices[g.triangles[:, 1]] - g.vertices[g.triangles[:, 0]],
                           g.vertices[g.triangles[:, 2]] - g.vertices[g.triangles[:, 0]])[:, 2] > 0)  # fmt: skip


@pytest.mark.parametrize("h", [0.05, 0.025])
def test_uniform_size_gives_the_count_of_its_area_bound(h):
    """A constant size h: every triangle within the bound sqrt(3)/4 h^2, the count between 1 and 3 times 1 / bound."""
    g, _, _ = graded_mesh(_square(4), h, fixed=_square(4).boundary_vertices())
    bound = EQUILATERAL * h**2
    assert np.abs(g.areas()).max() <= bound * (1 + 1e-12)
    assert 1.0 / bound <= g.n_triangles <= 3.0 / bound


def test_partly_clamped_edge_holds_only_its_new_vertices():
    """Held: the left edge's vertices (old and new); the other edges' new vertices are free."""
    mesh = _square(4)
    left = np.flatnonzero(np.isclose(mesh.vertices[:, 0], -0.5))
    g, held, _ = graded_mesh(mesh, 0.05, fixed=left)
    on_left = np.flatnonzero(np.isclose(g.vertices[:, 0], -0.5, atol=1e-12))
    np.testing.assert_array_equal(held, on_left)
    assert len(on_left) > len(left)


def test_pin_inside_is_kept_and_held():
    """An interior held vertex (a pin) stays a held vertex at its position."""
    mesh = _square(4)
    pin = mesh.vertex_nearest((0.25, 0.0))
    g, held, _ = graded_mesh(mesh, 0.1, fixed=np.append(mesh.boundary_vertices(), pin))
    j = int(np.linalg.norm(g.vertices - mesh.vertices[pin], axis=1).argmin())
    np.testing.assert_allclose(g.vertices[j], mesh.vertices[pin], atol=1e-15)
    assert j in held and j not in g.boundary_vertices()


def test_hole_is_kept():
    """An annulus: the area of the input mesh, no triangle in the hole, both rims held where held."""
    disk = Mesh.disk(0.5, 0.05)
    c = disk.vertices[disk.triangles].mean(axis=1)
    keep = np.linalg.norm(c[:, :2], axis=1) > 0.2
    used = np.unique(disk.triangles[keep])
    index = np.full(disk.n_vertices, -1)
    index[used] = np.arange(len(used))
    ring = Mesh(disk.vertices[used], index[disk.triangles[keep]])
    g, held, _ = graded_mesh(ring, 0.04, fixed=ring.boundary_vertices())
    assert math.isclose(np.abs(g.areas()).sum(), np.abs(ring.areas()).sum(), rel_tol=_AREA_RTOL)
    inner = np.linalg.norm(ring.vertices[ring.boundary_vertices(), :2], axis=1).min()
    assert np.linalg.norm(g.vertices[g.triangles].mean(axis=1)[:, :2], axis=1).min() > inner - 0.04
    np.testing.assert_array_equal(held, g.boundary_vertices())


def test_tilted_plane_keeps_its_plane():
    """A square rotated out of the xy plane is meshed in its own plane."""
    angle = 0.3
    rot = np.array([[1, 0, 0], [0, math.cos(angle), -math.sin(angle)], [0, math.sin(angle), math.cos(angle)]])
    mesh = _square(4).transformed(rot, [0.1, 0.2, 0.3])
    g, _, _ = graded_mesh(mesh, 0.1, fixed=mesh.boundary_vertices())
    origin, basis = plane_frame(mesh)
    normal = np.cross(basis[0], basis[1])
    assert np.abs((g.vertices - origin) @ normal).max() < 1e-12
    assert math.isclose(np.abs(g.areas()).sum(), 1.0, rel_tol=_AREA_RTOL)


def test_background_size_interpolates_linearly():
    """Vertex values linear in x are reproduced exactly at any point inside."""
    mesh = _square(4)
    field = background_size(mesh, 1.0 + mesh.vertices[:, 0])
    p = np.array([[0.1, -0.2, 0.0], [0.33, 0.4, 0.0]])
    np.testing.assert_allclose(field(p), 1.0 + p[:, 0], rtol=1e-12)


@pytest.mark.parametrize(
    "size, match",
    [(0.0, "size must be positive"), (-1.0, "size must be positive"), (lambda p: -p[:, 0], "size must be positive"),
     (math.nan, "size must be positive")],
)  # fmt: skip
def test_bad_size_is_refused(size, match):
    """A size field that is not positive and finite names the problem."""
    with pytest.raises(ValueError, match=match):
        graded_mesh(_square(4), size)


def test_bad_domains_and_options_are_refused():
    """Not flat, closed, a smallest angle Triangle may not reach, a held index out of range: ValueError."""
    bent = _square(4)
    v = bent.vertices.copy()
    v[12, 2] = 0.05
    with pytest.raises(ValueError, match="not flat"):
        graded_mesh(Mesh(v, bent.triangles), 0.1)
    tet = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    with pytest.raises(ValueError, match="no boundary|not flat"):
        graded_mesh(tet, 0.1)
    with pytest.raises(ValueError, match="min_angle"):
        graded_mesh(_square(4), 0.1, min_angle=40.0)
    with pytest.raises(ValueError, match="fixed"):
        graded_mesh(_square(4), 0.1, fixed=[99])
    with pytest.raises(ValueError, match="background|vertex"):
        background_size(_square(4), np.zeros(25))
