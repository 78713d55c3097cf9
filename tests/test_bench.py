"""Tests for bench.py, bench_cases.py and bench_scale.py (a tiny run of the machinery, not the benchmark)."""

import math
import sys

import mujoco
import numpy as np

from msmtn_mj.app import bench
from msmtn_mj.app import bench_cases as bc
from msmtn_mj.app.bench_scale import scale_records
from msmtn_mj.app.cli import build_parser
from msmtn_mj.elastic.forces import SpringModel
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.spec import lumped_masses
from msmtn_mj.statics import solve_static

#: Symplectic Euler near its limit keeps the amplitude bounded by 1 / sqrt(1 - (h omega / 2)^2); the probe calls
#: a growth past bench.GROWTH unstable, which puts the bracket up to 1 - sqrt(1 - 1 / GROWTH^2) = 0.5 % low.
_GROWTH_SLACK = 1.0 - math.sqrt(1.0 - 1.0 / bench.GROWTH**2) + 1e-9
#: The MuJoCo probe runs the native callback (one Newton step per call for the slaves) from displacements of
#: 1e-4 edge lengths: geometric nonlinearity and slave tracking shift the limit far less than this.
_MUJOCO_LIMIT_RTOL = 0.02
#: The implicit step in MuJoCo settles on the static msmtn solution to the steady-state tolerance used below.
_IMPLICIT_RTOL = 1e-5
#: Keys every trade record carries.
_KEYS = {"model", "integrator", "case", "triangles", "us_per_step", "rel_error", "stable_dt", "cost_per_simulated_s",
         "us_per_step_min", "us_per_step_max", "machine", "dt", "dt_choice"}  # fmt: skip
_TINY = bench.Settings(repeats=2, min_seconds=0.005, probe_steps=100, rtol=0.05,
                       settle_rtol=1e-7, max_time=2.0)  # fmt: skip


def _tiny_case() -> bc.Case:
    return bc.square_case(32)  # 4 x 4 cells, 9 free vertices


def test_bracket_holds_the_euler_limit_of_one_spring():
    """The bisection brackets 2 / omega, the symplectic-Euler limit of a single spring and mass."""
    omega = 50.0

    def is_stable(h, steps=300):
        x, v = 1.0, 0.0
        for _ in range(steps):
            v -= h * omega**2 * x
            x += h * v
            if not abs(x) <= bench.GROWTH:
                return False
        return True

    limit = 2.0 / omega
    lo, hi = bench.bracket_stable_dt(is_stable, 0.3 * limit, cap=1.0, rtol=0.01)
    assert lo <= limit and hi >= limit * (1.0 - _GROWTH_SLACK)
    assert hi / lo <= 1.01 + 1e-12


def test_probe_in_mujoco_brackets_two_over_omega_max():
    """Undamped native msmtn in MuJoCo: the bracket holds 2 / omega_max of a dense eigen solve at rest."""
    case = _tiny_case()
    (sc,) = bc.build_scenes(case, [bc.Variant("msmtn")], damping=0.0)
    free = sc.free
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = SpringModel(case.mesh, bc.MATERIAL, "msmtn").tangent(case.mesh.vertices).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(lumped_masses(case.mesh, bc.MATERIAL)[free], 3)
    limit = 2.0 / math.sqrt(np.linalg.eigvalsh(k / np.sqrt(np.outer(m, m))).max())
    lo, hi = bench.bracket_stable_dt(lambda dt: bench.probe(sc, dt, 300), 0.7 * limit, cap=bench.DT_CAP, rtol=0.01)
    assert lo <= limit * (1.0 + _MUJOCO_LIMIT_RTOL) and hi >= limit * (1.0 - _MUJOCO_LIMIT_RTOL)
    assert mujoco.get_mjcb_passive() is None


def test_smoke_records_have_the_keys_and_msmtn_beats_vangelder():
    """Two models on a tiny square: every key is there, cost is us / stable_dt, msmtn is closer to the FEM."""
    records = bench.trade_records([_tiny_case()], [bc.Variant("vangelder"), bc.Variant("msmtn")], _TINY)
    assert [r["model"] for r in records] == ["vangelder", "msmtn"]
    for r in records:
        assert _KEYS <= set(r) and r["section"] == "trade" and "square" in r["case"] and r["settled"]
        assert r["us_per_step"] > 0 and 0 < r["stable_dt"] < bench.DT_CAP
        assert math.isclose(r["cost_per_simulated_s"], r["us_per_step"] * 1e-6 / r["stable_dt"])
    vangelder, msmtn = records
    assert msmtn["rel_error"] < vangelder["rel_error"]
    assert mujoco.get_mjcb_passive() is None


def test_implicit_variant_is_stable_at_two_ms_and_settles_on_the_msmtn_statics():
    """msmtn-implicit (native callback) is stable at MuJoCo's 2 ms and its steady state is msmtn's static one."""
    case = _tiny_case()
    (sc,) = bc.build_scenes(case, [bc.Variant("msmtn-implicit")])
    assert bench.probe(sc, bc.DEFAULT_DT, 30)
    settled = bench.settle(sc, bc.DEFAULT_DT, _TINY)
    ref = solve_static(case.mesh, bc.MATERIAL, fixed=case.fixed, loads=case.loads(), model="msmtn")
    assert settled.converged
    assert np.linalg.norm(settled.u - ref) <= _IMPLICIT_RTOL * np.linalg.norm(ref)
    assert mujoco.get_mjcb_passive() is None


def test_scale_section_on_a_small_grid():
    """The scale section's records: per-triangle cost, memory, a finite 1- vs 2-thread rollout."""
    (r,) = scale_records((200,), (200,), bench.Settings(repeats=1, min_seconds=0.01))
    assert r["section"] == "scale" and r["triangles"] == 200 and r["ns_per_triangle"] > 0
    assert r["rollout_finite"] and r["rollout_failed_slaves"] == 0 and r["rollout_ratio_2_vs_1"] > 0
    assert mujoco.get_mjcb_passive() is None


def test_disk_case_is_the_pressure_nodal_load():
    """The disk's gravity is its pressure's rest-mesh nodal load: sum of loads = -p * area."""
    case = bc.disk_case(0.2)
    area = float(np.abs(case.mesh.areas()).sum())
    assert math.isclose(case.loads()[:, 2].sum(), -bc.DISK_PRESSURE * area, rel_tol=1e-12)
    assert isinstance(case.mesh, Mesh) and "disk" in case.name


def test_cli_bench_arguments(tmp_path):
    """``msmtn-mj bench`` parses its options."""
    args = build_parser().parse_args(["bench", "--quick", "--json", "--out", str(tmp_path), "--plot", "x.png"])
    assert args.quick and args.json and args.out == str(tmp_path) and args.plot == "x.png" and not args.scale


def test_plot_without_matplotlib_says_so(monkeypatch, tmp_path):
    """Without matplotlib the plot is skipped with a message naming it."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    message = bench.plot([], tmp_path / "p.png")
    assert "matplotlib" in message and not (tmp_path / "p.png").exists()
