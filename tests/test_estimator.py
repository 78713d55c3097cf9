"""Tests for advice/estimator.py and advice/grading.py: the ZZ estimate against the FEM's true error.

The truth of the point-loaded square is Richardson's extrapolation of the StVK FEM on uniform grids of 10, 20 and 40
cells (:func:`msmtn_mj.truth.richardson`, its own observed order), independent of the estimator.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from msmtn_mj import Material, Mesh
from msmtn_mj import truth as tr
from msmtn_mj.advice import error as err
from msmtn_mj.advice import estimator as est
from msmtn_mj.advice import grading

MATERIAL = Material(young=80000.0, poisson=0.4, thickness=0.001, density=10.0)
FORCE = 0.1
#: The ZZ deflection estimate tracks the true error within this factor either way (the relation is exact for a
#: linear problem; the membrane is geometrically nonlinear).
_TRACK_FACTOR = 2.0
#: Round-off of a recovered constant stress.
_CONSTANT_ATOL = 1e-12


def _point_square(cells: int):
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    centre = mesh.vertex_nearest((0.0, 0.0))
    load = err.Load(np.zeros((mesh.n_vertices, 3)), {centre: np.array([0.0, 0.0, -FORCE])}, 0.0, "point", [])
    return mesh, mesh.boundary_vertices(), load


@functools.lru_cache(maxsize=None)
def _uniform(cells: int):
    mesh, fixed, load = _point_square(cells)
    u = err.static_displacements(mesh, MATERIAL, fixed, load)
    return mesh, u, float(np.linalg.norm(u, axis=1).max())


@functools.lru_cache(maxsize=None)
def _truth() -> float:
    return tr.richardson([_uniform(n)[2] for n in (10, 20, 40)], ratio=2.0)["value"]


def test_uniform_strain_has_no_error():
    """A homogeneous stretch: every triangle's stress is the same, so the recovery is exact and eta is zero."""
    mesh = Mesh.disk(0.5, 0.1)
    u = mesh.vertices @ np.diag([0.01, -0.003, 0.0])
    e = est.estimate(mesh, MATERIAL, u)
    assert e.relative < _CONSTANT_ATOL and e.energy > 0


def test_stress_is_d_times_green_strain():
    """Stress of a uniaxial stretch lambda along x: D (E_xx, 0, 0), E_xx = (lambda^2 - 1) / 2."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    lam = 1.02
    u = mesh.vertices @ np.diag([lam - 1.0, 0.0, 0.0])
    s = est.triangle_stress(mesh, MATERIAL, u)
    exx = 0.5 * (lam**2 - 1.0)
    expected = MATERIAL.D @ np.array([exx, 0.0, 0.0])
    np.testing.assert_allclose(np.abs(s), np.abs(np.broadcast_to(expected, s.shape)), rtol=1e-12, atol=1e-9)


def test_indicator_concentrates_at_the_point_load():
    """The largest indicators sit on the triangles around the loaded centre vertex."""
    mesh, u, _ = _uniform(10)
    e = est.estimate(mesh, MATERIAL, u)
    centre = mesh.vertex_nearest((0.0, 0.0))
    top = np.argsort(e.indicators)[-4:]
    assert all(centre in mesh.triangles[t] for t in top)


@pytest.mark.slow
def test_estimate_tracks_the_true_error():
    """On uniform grids of 10, 20, 40 cells the ZZ deflection estimate is within a factor 2 of the true error."""
    truth = _truth()
    for cells in (10, 20, 40):
        mesh, u, w = _uniform(cells)
        true = abs(w - truth) / truth
        estimate = est.estimate(mesh, MATERIAL, u).deflection_error
        assert 1 / _TRACK_FACTOR < estimate / true < _TRACK_FACTOR, (cells, estimate, true)


@pytest.mark.slow
def test_graded_meshes_converge_faster_than_uniform():
    """Graded meshes: a slope of error against triangles at least 1.5x the uniform one's, less error at 800.

    At about 800 triangles the graded error is below 0.6 of the uniform one's (measured: about half).
    """
    truth = _truth()
    uniform = [(_uniform(n)[0].n_triangles, abs(_uniform(n)[2] - truth) / truth) for n in (10, 20, 40)]
    mesh, fixed, load = _point_square(10)
    graded = []
    for count in (250, 500, 1000):
        g = grading.adapt(mesh, MATERIAL, fixed, load, count)
        graded.append((g.triangles, abs(float(np.linalg.norm(g.u, axis=1).max()) - truth) / truth))
    slope = lambda rows: -np.polyfit(np.log([r[0] for r in rows]), np.log([r[1] for r in rows]), 1)[0]  # noqa: E731
    assert slope(graded) > 1.5 * slope(uniform), (graded, uniform)
    at_800 = float(np.interp(math.log(800), np.log([r[0] for r in graded]), [r[1] for r in graded]))
    assert at_800 < 0.6 * uniform[1][1], (graded, uniform)


def test_size_field_hits_the_count_and_equidistributes():
    """count=N: sum (h / h')^2 is N; the new indicators eta_T (h'/h)^2 are equal where the change is not clipped."""
    mesh, u, _ = _uniform(10)
    e = est.estimate(mesh, MATERIAL, u)
    h = est.edge_lengths(mesh)
    new = est.size_field(mesh, e, count=500, max_change=1e9)
    assert math.isclose(np.sum((h / new) ** 2), 500, rel_tol=1e-9)
    predicted = e.indicators * (new / h) ** est.ORDER
    np.testing.assert_allclose(predicted, predicted[0], rtol=1e-9)


def test_min_size_is_a_floor():
    """``min_size``: no edge length below it; where it does not bind the field is the free one."""
    mesh, u, _ = _uniform(10)
    e = est.estimate(mesh, MATERIAL, u)
    free = est.size_field(mesh, e, count=500)
    floor = 0.5 * (free.min() + np.median(free))
    held = est.size_field(mesh, e, count=500, min_size=floor)
    assert held.min() == floor
    np.testing.assert_array_equal(held[free > floor], free[free > floor])
    with pytest.raises(ValueError, match="min_size"):
        est.size_field(mesh, e, count=500, min_size=-1.0)


def test_load_follows_the_graded_mesh():
    """The point load moves to the graded mesh's vertex at the same position; a linear pressure field stays linear."""
    mesh, fixed, load = _point_square(4)
    load = err.Load(np.stack([np.zeros(25), np.zeros(25), 1.0 + mesh.vertices[:, 0]], axis=1), load.point, 0.0,
                    "point", [])  # fmt: skip
    g = grading.regrade(grading.Graded(mesh, fixed, load), MATERIAL, np.full(mesh.n_triangles, 0.1))
    ((v, f),) = g.load.point.items()
    np.testing.assert_allclose(g.mesh.vertices[v], 0.0, atol=1e-15)
    np.testing.assert_allclose(f, [0.0, 0.0, -FORCE])
    np.testing.assert_allclose(g.load.pressure_field[:, 2], 1.0 + g.mesh.vertices[:, 0], rtol=1e-12)


def test_bad_input_is_refused():
    """Targets that are not positive, both or neither target, wrong shapes: ValueError naming them."""
    mesh, u, _ = _uniform(10)
    e = est.estimate(mesh, MATERIAL, u)
    for kw, match in (({"count": 0}, "count"), ({"relative": -0.1}, "relative"), ({}, "exactly one"),
                      ({"count": 10, "relative": 0.1}, "exactly one")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            est.size_field(mesh, e, **kw)
    with pytest.raises(ValueError, match="u must be"):
        est.estimate(mesh, MATERIAL, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="zero everywhere"):
        est.size_field(mesh, est.estimate(mesh, MATERIAL, np.zeros_like(u)), count=10)
    with pytest.raises(ValueError, match="count"):
        grading.adapt(mesh, MATERIAL, mesh.boundary_vertices(), _point_square(10)[2], -5)
