"""Tests for bench_truth.py, bench_truth_cases.py, bench_truth_report.py: records, front, truths, CLI (tiny runs)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from msmtn_mj import truth
from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import truth as bt
from msmtn_mj.bench import truth_cases as btc
from msmtn_mj.bench import truth_report as btr
from msmtn_mj.mesh import Mesh
from msmtn_mj.statics import solve_static

#: Tiny effort: two timing batches, a loose steady state (the values compared below are far coarser).
_TINY = bt.Settings(repeats=2, min_seconds=0.005, settle_rtol=1e-8, max_time=3.0, wall_budget=60.0,
                    implicit_dts=(2e-3,))  # fmt: skip
#: Variants of the record tests: one explicit native model, the native implicit step, MuJoCo's flex.
_VARIANTS = (bc.Variant("msmtn"), bc.Variant("msmtn-implicit"), bc.Variant("mujoco-flex"))
#: Round-off of recomputing a relative error from the recorded value and truth.
_REL_RTOL = 1e-12
#: A damped steady state in MuJoCo against the Newton static solution of the same model: the settle tolerance
#: on the quantity (1e-8 per chunk) leaves the state within about 1e-6 of its limit.
_SETTLED_RTOL = 1e-5
#: "Within a few %": the finest Hencky mesh of the test (2,400 triangles) is 0.06 % from the closed form.
_FINEST_RTOL = 0.01
#: Observed order of the point-loaded square: a point load on a membrane is singular (measured 0.7 on 10 to 80
#: cells); anything outside this band means the sequence is not converging as a singular solution does.
_SINGULAR_ORDER = (0.3, 1.5)


def _hand_records():
    return [
        {"id": "a", "cost_per_simulated_s": 1.0, "rel_error_vs_truth": 0.1},
        {"id": "b", "cost_per_simulated_s": 2.0, "rel_error_vs_truth": 0.2},  # dearer and worse: dominated
        {"id": "c", "cost_per_simulated_s": 3.0, "rel_error_vs_truth": 0.05},
        {"id": "d", "cost_per_simulated_s": 0.5, "rel_error_vs_truth": 0.3},
        {"id": "e", "cost_per_simulated_s": 3.0, "rel_error_vs_truth": 0.01},  # same cost as c, better: c goes
        {"id": "f", "cost_per_simulated_s": None, "rel_error_vs_truth": 0.001},  # no cost: left out
        {"id": "g", "cost_per_simulated_s": 9.0, "rel_error_vs_truth": 0.01},  # not better than e
        {"id": "h", "cost_per_simulated_s": 0.1, "rel_error_vs_truth": float("nan")},
    ]


def test_pareto_front_of_a_hand_made_list():
    """The front is the records cheaper than every record with a lower error, cheapest first."""
    front = btr.pareto_front(_hand_records())
    assert [r["id"] for r in front] == ["d", "a", "e"]


def test_pareto_front_treats_errors_within_its_tolerance_as_one_level():
    """A dearer record whose error is lower by less than FRONT_RTOL does not join the front; rtol=0 lets it in."""
    recs = _hand_records()[:1] + [{"id": "a2", "cost_per_simulated_s": 1.5, "rel_error_vs_truth": 0.1 * (1 - 1e-3)}]
    assert [r["id"] for r in btr.pareto_front(recs)] == ["a"]
    assert [r["id"] for r in btr.pareto_front(recs, rtol=0.0)] == ["a", "a2"]


@pytest.fixture(scope="module")
def disk_records():
    """Records of the coarsest Hencky disk (54 triangles) for three variants."""
    return bt.case_records(btc.hencky_disk(), quick=True, settings=_TINY, levels=1, variants=_VARIANTS)


def test_records_have_every_field(disk_records):
    """Every record carries the issue's fields; the static fem record plus one per variant."""
    assert len(disk_records) == 1 + len(_VARIANTS)
    edges = Mesh.disk(0.5, 0.5 / 3).edges()
    h = np.mean(np.linalg.norm(np.diff(Mesh.disk(0.5, 0.5 / 3).vertices[edges], axis=1)[:, 0], axis=1))
    for rec in disk_records:
        assert set(bt.FIELDS) <= set(rec), set(bt.FIELDS) - set(rec)
        assert rec["family"] == "smooth" and rec["h_over_patch"] is None and rec["prestress"] is None
        assert rec["h_over_length"] == pytest.approx(h / 0.5, rel=_REL_RTOL)
    assert {(r["model"], r["integrator"]) for r in disk_records} == {
        ("fem", "static"), ("msmtn", "euler"), ("msmtn", "native-implicit"), ("mujoco-flex", "euler")}  # fmt: skip


def test_relative_errors_recomputed_from_value_and_truth(disk_records):
    """rel_error_vs_truth and rel_error_vs_same_mesh_fem equal |value - ref| / |ref|, the truth Hencky's."""
    m = bc.MATERIAL
    w = truth.hencky_deflection(0.0, radius=0.5, thickness=m.thickness, young=m.young, poisson=m.poisson, load=0.2)
    (fem,) = [r for r in disk_records if r["model"] == "fem"]
    for rec in disk_records:
        assert rec["truth"] == pytest.approx(w, rel=_REL_RTOL)
        assert rec["rel_error_vs_truth"] == pytest.approx(abs(rec["value"] - w) / w, rel=_REL_RTOL)
        expected = abs(rec["value"] - fem["value"]) / fem["value"]
        assert rec["rel_error_vs_same_mesh_fem"] == pytest.approx(expected, rel=_REL_RTOL, abs=1e-300)
        if rec["model"] != "fem":
            assert rec["value_from"] == "mujoco" and rec["settled"]
            assert rec["cost_per_simulated_s"] == pytest.approx(rec["us_per_step"] * 1e-6 / rec["timestep"])


def test_timing_that_diverges_falls_back_on_the_settling_run(monkeypatch):
    """A configuration whose timed batch raises takes the settling run's wall time per step, and says so."""

    def fail(*args):
        raise RuntimeError("membrane 'm' diverged")

    monkeypatch.setattr(bt, "time_batch", fail)
    rec = {"timestep": 2e-3, "settle_wall_s": 3.0, "settle_steps": 1500, "note": None}
    bt.time_interleaved([(rec, None, None)], _TINY)
    assert rec["us_per_step"] == pytest.approx(1e6 * 3.0 / 1500, rel=_REL_RTOL)
    assert rec["cost_per_simulated_s"] == pytest.approx(3.0 / 1500 / 2e-3, rel=_REL_RTOL)
    assert "diverged while timed" in rec["note"] and "settling run" in rec["note"]


def test_settled_point_load_equals_the_static_solution():
    """The point load reaches MuJoCo (qfrc_applied): msmtn settles on solve_static's msmtn equilibrium."""
    level = btc.square_level(6)
    rec = [r for r in bt.level_records(btc.point_square(), level, btc.Truth(1.0, "unit"), 60.0, _TINY,
                                       variants=(bc.Variant("msmtn"),)) if r["model"] == "msmtn"][0]  # fmt: skip
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    f = np.zeros((mesh.n_vertices, 3))
    f[mesh.vertex_nearest((0.0, 0.0)), 2] = -0.1
    u = solve_static(mesh, bc.MATERIAL, fixed=mesh.boundary_vertices(), loads=f, model="msmtn")
    assert rec["settled"] and rec["value_from"] == "mujoco"
    assert rec["value"] == pytest.approx(-u[mesh.vertex_nearest((0.0, 0.0)), 2], rel=_SETTLED_RTOL)


def test_fem_converges_to_hencky_on_the_bench_disk():
    """The FEM centre deflection on the bench's disks approaches Hencky's closed form under refinement."""
    tc = btc.hencky_disk()
    exact = tc.truth(True).value
    errors = [abs(btc.fem_value(level) / exact - 1.0) for level in tc.levels(quick=True)]
    assert np.all(np.diff(errors) < 0), errors
    assert errors[-1] < _FINEST_RTOL, errors


@pytest.mark.slow
def test_point_square_richardson_order_is_that_of_a_singular_load():
    """Richardson on 4 to 32 cells: observed order in the singular band, the value beyond the finest mesh."""
    cells = (4, 8, 16, 32)
    ref = btc.square_truth(cells)
    finest = btc.fem_value(btc.square_level(cells[-1]))
    assert _SINGULAR_ORDER[0] < ref.order < _SINGULAR_ORDER[1], ref
    assert ref.value > finest  # the deflection grows under refinement: the extrapolation continues it
    assert 0.0 < ref.error < 0.1 * ref.value
    assert f"{ref.order:.3f}" in ref.source and "Richardson" in ref.source


def test_plot_writes_a_png(tmp_path):
    """The plot is drawn from hand-made records (matplotlib: the plot extra)."""
    pytest.importorskip("matplotlib")
    recs = [r | {"case": "c", "quantity": "q", "model": "m", "integrator": "euler", "timestep": 1e-3,
                 "dt_choice": "stable", "triangles": 10 * (i + 1)} for i, r in enumerate(_hand_records())]  # fmt: skip
    path = tmp_path / "p.png"
    assert "written" in btr.plot(recs, path)
    assert path.stat().st_size > 1000


def test_plot_without_matplotlib_says_so(monkeypatch, tmp_path):
    """Without matplotlib the plot is skipped with a message naming it."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    message = btr.plot([], tmp_path / "p.png")
    assert "matplotlib" in message and not (tmp_path / "p.png").exists()


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "msmtn_mj", "bench", "--truth", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)  # fmt: skip


@pytest.mark.slow
def test_cli_truth_quick_json_from_another_folder(tmp_path):
    """``bench --truth --quick --json`` on one mesh and one model prints the records and writes them to --out."""
    result = _cli("--quick", "--json", "--cases", "hencky-disk", "--levels", "1", "--models", "msmtn",
                  "--out", "out", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    records = json.loads(result.stdout)
    assert {(r["model"], r["integrator"]) for r in records} == {("fem", "static"), ("msmtn", "euler"),
                                                                ("msmtn", "native-implicit")}  # fmt: skip
    assert all(r["case"] == "hencky-disk" and r["triangles"] == 54 for r in records)
    assert all(math.isfinite(r["rel_error_vs_truth"]) for r in records)
    assert json.loads((tmp_path / "out" / "bench_truth_quick.json").read_text()) == records


@pytest.mark.parametrize(("option", "value"), [("--cases", "nope"), ("--models", "nope"), ("--levels", "0")])
def test_cli_bad_options_end_with_one_line(tmp_path, cli, option, value):
    """A bad case, model or level count ends with status 2 and one line naming it, before any run (in process)."""
    result = cli("bench", "--truth", option, value, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and option.strip("-") in lines[0], result.stderr
