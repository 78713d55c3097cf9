"""Tests for bench_truth_rubber.py and the rubber cases of bench_truth_cases.py: records, errors, statics (tiny)."""

import numpy as np
import pytest

from msmtn_mj import Material, rubber
from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import truth as bt
from msmtn_mj.bench import truth_cases as btc
from msmtn_mj.bench import truth_rubber as btr
from msmtn_mj.mesh import Mesh
from msmtn_mj.rubber import axisymmetric as ax
from msmtn_mj.statics import solve_static

#: Tiny effort: two timing batches, a loose steady state (the values compared below are far coarser).
_TINY = bt.Settings(repeats=2, min_seconds=0.005, settle_rtol=1e-8, max_time=3.0, wall_budget=60.0,
                    implicit_dts=(2e-3,))  # fmt: skip
#: The cases' rubber, restated: E = 3 mu = 80 kPa, 1 mm thick, radius 0.5, inflated to pole stretch 1.5.
_MU, _T, _R, _STRETCH = 80000.0 / 3.0, 1e-3, 0.5, 1.5
#: Round-off of recomputing a relative error from the recorded value and truth.
_REL_RTOL = 1e-12
#: A damped steady state in MuJoCo against the Newton static solution of the same model (settle tolerance 1e-8 per
#: chunk; the implicit step at 2 ms is the slowest to creep in: 6e-7 seen).
_SETTLED_RTOL = 1e-5
#: Newton from the profile and solve_static from flat converge on the same equilibrium to their residual tolerance.
_SAME_EQUILIBRIUM_RTOL = 1e-7
#: "fem-rubber far closer than msmtn": on 150 triangles fem-rubber is 2 % off, the StVK msmtn 36 %.
_RUBBER_MAX, _STVK_MIN = 0.03, 0.25
#: The CST's pole height converges at about second order (1.7 then 1.9 over 54, 150, 600 triangles).
_ORDER_BAND = (1.4, 2.4)


@pytest.fixture(scope="module")
def records():
    """Records of the neo-Hookean disk's two quick meshes (54, 150 triangles) for its three variants."""
    return bt.case_records(btc.rubber_disk("rubber-disk-nh"), quick=True, settings=_TINY)


def _truth(law):
    return ax.pressure_at_stretch(law, _STRETCH, radius=_R, thickness=_T)


def test_records_have_every_field(records):
    """Every record carries the bench's fields: the static fem-rubber, fem-rubber explicit and implicit, msmtn."""
    assert len(records) == 2 * 4
    for rec in records:
        assert set(bt.FIELDS) <= set(rec), set(bt.FIELDS) - set(rec)
        assert rec["case"] == "rubber-disk-nh" and rec["family"] == "smooth" and rec["quantity"] == "pole height"
    assert {(r["model"], r["integrator"]) for r in records} == {
        ("fem-rubber", "static"),
        ("fem-rubber", "euler"),
        ("fem-rubber", "native-implicit"),
        ("msmtn", "euler"),
    }
    assert sorted({r["triangles"] for r in records}) == [54, 150]


def test_errors_are_measured_against_the_axisymmetric_solution(records):
    """The truth is the shooting solution's pole height; each error is |value - truth| / truth."""
    ref = _truth(rubber.NeoHookean(_MU))
    for rec in records:
        assert rec["truth"] == pytest.approx(ref.pole_height, rel=_REL_RTOL)
        assert rec["rel_error_vs_truth"] == pytest.approx(abs(rec["value"] / ref.pole_height - 1.0), rel=_REL_RTOL)
        if rec["model"] != "fem-rubber" or rec["integrator"] != "static":
            assert rec["value_from"] == "mujoco" and rec["settled"], rec
            assert rec["cost_per_simulated_s"] == pytest.approx(rec["us_per_step"] * 1e-6 / rec["timestep"])


def test_fem_rubber_is_far_closer_than_the_stvk_membrane(records):
    """At 50 % pole stretch fem-rubber (both integrators) is within 3 %; msmtn, StVK on the same rubber, is not."""
    fine = [r for r in records if r["triangles"] == 150]
    for rec in fine:
        if rec["model"] == "fem-rubber":
            assert rec["rel_error_vs_truth"] < _RUBBER_MAX, rec
            assert rec["rel_error_vs_same_mesh_fem"] < _SETTLED_RTOL, rec
        else:
            assert rec["rel_error_vs_truth"] > _STVK_MIN, rec
            assert rec["value"] < rec["truth"]  # StVK stiffens with stretch: it rises less


@pytest.mark.slow
def test_static_from_the_profile_is_the_static_from_flat():
    """Newton started from the truth's profile lands on solve_static's equilibrium (from flat, load increments)."""
    case = btr.disk_case(rubber.NeoHookean(_MU), 3)
    u = btr.static_solution(case, "fem-rubber")
    mat = Material.rubber(rubber.NeoHookean(_MU), thickness=_T, density=1100.0)
    mesh = Mesh.disk(_R, _R / 3)
    flat = solve_static(mesh, mat, fixed=mesh.boundary_vertices(), pressure=_truth(mat.law).pressure,
                        model="fem-rubber")  # fmt: skip
    assert np.abs(u - flat).max() < _SAME_EQUILIBRIUM_RTOL * np.abs(flat).max()


def test_mooney_rivlin_fem_converges_on_its_truth_at_second_order():
    """The Mooney-Rivlin case: fem-rubber's pole height on 54, 150, 600 triangles approaches the truth at order ~2."""
    tc = btc.rubber_disk("rubber-disk-mr")
    ref = tc.truth(False).value
    assert ref == pytest.approx(_truth(btr.LAWS["rubber-disk-mr"]).pole_height, rel=_REL_RTOL)
    levels = [btc._rubber_level(btr.LAWS["rubber-disk-mr"], k) for k in (3, 5, 10)]
    errors = [abs(tc.measure(lv, btc.static_solution(lv, "fem-rubber")) / ref - 1.0) for lv in levels]
    btc.clear_static()
    h = [lv.mean_edge for lv in levels]
    order = np.polyfit(np.log(h), np.log(errors), 1)[0]
    assert _ORDER_BAND[0] < order < _ORDER_BAND[1], (order, errors)
    assert errors[-1] < 0.01


def test_the_laws_share_the_bench_materials_small_strain_stiffness():
    """Both laws have mu_0 = E / 3 of the bench material; the Mooney-Rivlin pair is c2 = 0.1 c1."""
    for law in btr.LAWS.values():
        assert 3.0 * law.shear_modulus == pytest.approx(bc.MATERIAL.young, rel=_REL_RTOL)
    mr = btr.LAWS["rubber-disk-mr"]
    assert mr.c2 == pytest.approx(0.1 * mr.c1, rel=_REL_RTOL)


def test_run_knows_the_rubber_cases_and_models():
    """The rubber cases are in CASES; --models accepts fem-rubber; a pressure with MuJoCo's flex is refused."""
    assert {"rubber-disk-nh", "rubber-disk-mr"} <= set(btc.CASES)
    with pytest.raises(ValueError, match="models must be among"):
        bt.run(cases=["rubber-disk-nh"], models=["nope"])
    mesh = Mesh.disk(_R, _R / 3)  # MuJoCo's flex refuses the rubber's nu = 1/2: the bench material under a pressure
    level = btc.Level(bc.Case("p", mesh, mesh.boundary_vertices(), 0.0, 0, None, bc.MATERIAL, 1.0),
                      np.zeros((mesh.n_vertices, 3)))  # fmt: skip
    (sc,) = bc.build_scenes(level.case, (bc.Variant("mujoco-flex"),))
    with pytest.raises(ValueError, match="pressure needs a native variant"):
        bt._apply_load(sc, level, 1.0)
