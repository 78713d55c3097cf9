"""Tests for the drum cases of bench_truth_cases.py, bench_truth_patch.py (patch loads), bench_truth_ring.py."""

import math

import numpy as np
import pytest

from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import truth as bt
from msmtn_mj.bench import truth_cases as btc
from msmtn_mj.bench.truth_patch import patch_loads, wedge_moments
from msmtn_mj.bench.truth_ring import crossing_frequency
from msmtn_mj.mesh import Mesh
from msmtn_mj.statics import solve_static

#: Tiny effort: two timing batches, a loose steady state (the values compared below are far coarser).
_TINY = bt.Settings(repeats=2, min_seconds=0.005, settle_rtol=1e-8, max_time=3.0, wall_budget=60.0,
                    implicit_dts=(2e-3, 2e-2))  # fmt: skip
#: The drum of the cases, restated here: radius, tension sigma t (N/m), mass per area, patch radius, load (Pa).
_R, _T, _RHO_T, _A, _P = 0.5, 800.0 * 1e-3, 10.0 * 1e-3, 0.125, 0.005
#: First zero of J0 (Abramowitz & Stegun, table 9.5).
_J01 = 2.404825557695773
#: Exact patch integrals summed over triangles: round-off of a few hundred terms.
_SUM_RTOL = 1e-12
#: Brute-force quadrature of the cut triangles (400^2 sub-triangles each): O(1/400) at the patch edge, 3e-5 seen.
_QUADRATURE_RTOL = 5e-4
#: The issue's bound for the frequency on the finest mesh of the test.
_FREQUENCY_RTOL = 0.01
#: A settled MuJoCo state against Newton's static solution of the same model (settle tolerance 1e-8 per chunk).
_SETTLED_RTOL = 1e-5
#: Observed order of the FEM on Mesh.disk for the patch load, fitted over 150 to 9,600 triangles: 2 asymptotically,
#: pre-asymptotic here (1.6; a P1 Laplace solve on the same meshes gives the same, as does the uniform load).
_PATCH_ORDER = (1.2, 2.5)


def _mean_edge(mesh: Mesh) -> float:
    e = mesh.edges()
    return float(np.mean(np.linalg.norm(mesh.vertices[e[:, 1]] - mesh.vertices[e[:, 0]], axis=1)))


def test_patch_loads_sum_to_the_patch_force_with_no_moment():
    """The nodal loads add to p pi a^2, and their moment about the centre vanishes (a centred disk), on every mesh."""
    for rings in (3, 5, 10):
        mesh = Mesh.disk(_R, _R / rings)
        f = patch_loads(mesh, _A, _P)
        assert f.sum() == pytest.approx(_P * math.pi * _A**2, rel=_SUM_RTOL)
        assert np.abs(f @ mesh.vertices[:, :2]).max() < _SUM_RTOL * _P * math.pi * _A**3
        assert np.all(f >= -_SUM_RTOL * f.max())  # none pulls the other way (outside: zero to round-off)


def test_patch_loads_inside_the_patch_are_the_lumped_thirds():
    """A patch covering the whole mesh loads every triangle's corners with p A / 3."""
    mesh = Mesh.disk(_R, _R / 4)
    f = patch_loads(mesh, 2.0 * _R, _P)
    lumped = np.zeros(mesh.n_vertices)
    np.add.at(lumped, mesh.triangles, np.repeat(_P * mesh.areas()[:, None] / 3.0, 3, axis=1))
    np.testing.assert_allclose(f, lumped, rtol=_SUM_RTOL)


def test_patch_loads_match_brute_force_quadrature():
    """On a mesh whose triangles the patch edge cuts, the loads equal sum N_i p [r < a] on a fine grid per triangle."""
    mesh = Mesh.disk(_R, _R / 3)
    n = 400
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = i + j < n
    b1, b2 = (i[keep] + 1 / 3) / n, (j[keep] + 1 / 3) / n  # centroids of the lower sub-triangles
    b1, b2 = np.concatenate([b1, (i[i + j < n - 1] + 2 / 3) / n]), np.concatenate([b2, (j[i + j < n - 1] + 2 / 3) / n])
    bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)  # (k, 3): the shape functions at the points
    want = np.zeros(mesh.n_vertices)
    for tri, area in zip(mesh.triangles, mesh.areas()):
        pts = bary @ mesh.vertices[tri, :2]
        inside = np.linalg.norm(pts, axis=1) < _A
        np.add.at(want, tri, _P * area * (bary[inside].sum(axis=0)) / len(bary))
    got = patch_loads(mesh, _A, _P)
    assert np.abs(got - want).max() < _QUADRATURE_RTOL * want.max()


def test_wedge_moments_of_a_whole_circle_are_the_disk_and_its_zero_moment():
    """Wedges around a hexagon enclosing the circle add up to pi a^2, moment zero; one wholly inside is a triangle."""
    angles = np.linspace(0.0, 2 * np.pi, 7)
    ring = 2.0 * np.c_[np.cos(angles), np.sin(angles)]
    area, moment = wedge_moments(ring[:-1], ring[1:], 1.0)
    assert area.sum() == pytest.approx(math.pi, rel=_SUM_RTOL)
    assert np.abs(moment.sum(axis=0)).max() < _SUM_RTOL
    a, m = wedge_moments(np.array([[0.1, 0.0]]), np.array([[0.0, 0.2]]), 1.0)
    assert a[0] == pytest.approx(0.01, rel=_SUM_RTOL)
    np.testing.assert_allclose(m[0], 0.01 * np.array([0.1, 0.2]) / 3.0, rtol=_SUM_RTOL)


def test_fem_converges_to_the_patch_closed_form():
    """The pre-tensioned StVK FEM's centre deflection approaches p a^2 (1 + 2 ln(R / a)) / 4T at its observed order."""
    exact = _P * _A**2 * (1.0 + 2.0 * math.log(_R / _A)) / (4.0 * _T)
    rings = (5, 10, 20, 40)
    errors = np.array([abs(btc.fem_value(btc.drum_level(k)) / exact - 1.0) for k in rings])
    btc.clear_static()
    order = np.polyfit(np.log(1.0 / np.array(rings)), np.log(errors), 1)[0]  # slope of log error vs log h
    print(f"drum-patch FEM errors {errors}, observed order {order:.2f}")  # noqa: T201 -- the order, reported
    assert np.all(np.diff(errors) < 0.0), errors
    assert _PATCH_ORDER[0] < order < _PATCH_ORDER[1], order
    assert errors[-1] < 5e-4, errors
    assert btc.drum_patch().truth(True).value == pytest.approx(exact, rel=1e-12)


def test_the_patch_load_is_in_the_linear_range():
    """The nonlinearity at the case's load is about E t (w / R)^2 / T and far below the finest mesh's error (1e-4)."""
    c = btc.patch_nonlinearity()
    btc.clear_static()
    w = _P * _A**2 * (1.0 + 2.0 * math.log(_R / _A)) / (4.0 * _T)
    estimate = bc.MATERIAL.young * bc.MATERIAL.thickness * (w / _R) ** 2 / _T
    assert 0.2 < c / estimate < 5.0, (c, estimate)
    assert 0.0 < c < 1e-5


@pytest.fixture(scope="module")
def patch_records():
    """Records of the coarsest drum (54 triangles): MSMTN under Euler, MuJoCo's flex under Euler and discrete."""
    variants = (bc.Variant("msmtn"), bc.Variant("mujoco-flex"), bc.Variant("mujoco-flex", "discrete"))
    return bt.case_records(btc.drum_patch(), quick=True, settings=_TINY, levels=1, variants=variants)


def test_patch_records_carry_the_new_fields(patch_records):
    """family, h_over_length = mean edge / R, h_over_patch = mean edge / a, the pre-stress, on every record."""
    h = _mean_edge(Mesh.disk(_R, _R / 3))
    assert len(patch_records) == 1 + 2 + 2  # fem, msmtn, flex euler, flex discrete at 2 and 20 ms
    for rec in patch_records:
        assert set(bt.FIELDS) <= set(rec), set(bt.FIELDS) - set(rec)
        assert rec["family"] == "patch" and rec["prestress"] == 800.0
        assert rec["h_over_length"] == pytest.approx(h / _R, rel=1e-12)
        assert rec["h_over_patch"] == pytest.approx(h / _A, rel=1e-12)
    assert sorted(r["timestep"] for r in patch_records if r["dt_choice"] == "implicit") == [2e-3, 2e-2]


def test_the_prestress_reaches_mujoco(patch_records):
    """MSMTN and MuJoCo's flex settle on the static solutions of the pre-tensioned models (unstressed they sag 75x)."""
    mesh = Mesh.disk(_R, _R / 3)
    loads = np.zeros((mesh.n_vertices, 3))
    loads[:, 2] = -patch_loads(mesh, _A, _P)
    for model, static in (("msmtn", "msmtn"), ("mujoco-flex", "fem")):
        u = solve_static(mesh, bc.MATERIAL, fixed=mesh.boundary_vertices(), loads=loads, model=static, prestress=800.0)
        (rec,) = [r for r in patch_records if r["model"] == model and r["integrator"] == "euler"]
        assert rec["value_from"] == "mujoco" and rec["settled"]
        assert rec["value"] == pytest.approx(-u[0, 2], rel=_SETTLED_RTOL)


def test_the_frequency_case_is_within_one_percent_on_the_finest_mesh():
    """MuJoCo's flex (the FEM model in MuJoCo) and MSMTN ring at j01 c / (2 pi R) within 1 % on 600 triangles."""
    want = _J01 * math.sqrt(_T / _RHO_T) / (2.0 * math.pi * _R)
    variants = (bc.Variant("mujoco-flex"), bc.Variant("msmtn"))
    records = bt.case_records(btc.drum_frequency(), quick=True, settings=_TINY, levels=3, variants=variants)
    finest = [r for r in records if r["triangles"] == 600]
    assert {r["model"] for r in finest} == {"fem", "mujoco-flex", "msmtn"}
    for rec in finest:
        assert rec["truth"] == pytest.approx(want, rel=1e-12)
        assert rec["value"] == pytest.approx(want, rel=_FREQUENCY_RTOL), rec
        assert rec["family"] == "dynamic" and rec["h_over_patch"] is None
    (fem,) = [r for r in finest if r["model"] == "fem"]
    for rec in finest:  # the ring-down against the same-mesh eigenfrequency: Euler's phase error (w dt)^2 / 24
        assert rec["rel_error_vs_same_mesh_fem"] < 1e-4, rec
        assert rec["model"] == "fem" or rec["cost_per_simulated_s"] > 0.0
    errors = [r["rel_error_vs_truth"] for r in records if r["model"] == "fem"]
    assert np.all(np.diff(errors) < 0.0), errors


def test_crossing_frequency_of_a_sampled_cosine():
    """Zero crossings of cos(2 pi f t), sampled coarsely, give f; too short a signal gives nan."""
    t = np.linspace(0.0, 2.0, 801)
    f, n = crossing_frequency(t, np.cos(2 * np.pi * 3.3 * t + 0.2))
    assert n == 13 and f == pytest.approx(3.3, rel=1e-4)
    assert math.isnan(crossing_frequency(t[:100], np.cos(t[:100]))[0])


def test_case_families_and_bad_names():
    """Every case names its family; an unknown case name is refused with the known ones listed."""
    families = {"hencky-disk": "smooth", "point-square": "point", "drum-patch": "patch", "drum-frequency": "dynamic",
                "rubber-disk-nh": "smooth", "rubber-disk-mr": "smooth"}  # fmt: skip
    assert {name: make().family for name, make in btc.CASES.items()} == families
    with pytest.raises(ValueError, match="cases must be among.*drum-patch") as info:
        bt.run(cases=["drum-patch", "drum"])
    assert "'drum'" in str(info.value)
    assert max(bt.IMPLICIT_DTS) >= 0.02 and bt.Settings.truth().implicit_dts == bt.IMPLICIT_DTS
    assert bt.Settings.truth(quick=True).implicit_dts == bt.QUICK_IMPLICIT_DTS and 2e-3 in bt.QUICK_IMPLICIT_DTS


def test_a_ring_down_cut_at_its_wall_budget_says_so():
    """No wall time for the ring-down: no frequency, no halving, and the note says why (not 'diverged')."""
    settings = bt.Settings(repeats=1, min_seconds=0.001, wall_budget=0.0, implicit_dts=(2e-3,))
    records = bt.case_records(btc.drum_frequency(), quick=True, settings=settings, levels=1,
                              variants=(bc.Variant("msmtn"),))  # fmt: skip
    (rec,) = [r for r in records if r["model"] == "msmtn"]
    assert rec["value"] is None and not rec["settled"]
    assert "ring-down cut" in rec["note"] and "diverged" not in rec["note"]
    assert rec["timestep"] == pytest.approx(bt.SAFETY * rec["stable_dt"])  # not halved
