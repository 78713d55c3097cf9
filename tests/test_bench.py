"""Tests for bench/trade.py and its helpers cases, scale, rows, memory (tiny runs, no timing)."""

import json
import math
import re
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from msmtn_mj.app.cli import build_parser, main
from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import rows as bsel
from msmtn_mj.bench import trade as bench
from msmtn_mj.bench.scale import scale_records
from msmtn_mj.elastic.forces import SpringModel
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.native import install_native
from msmtn_mj.runtime.native.layout import CTX
from msmtn_mj.runtime.stability import bracket_stable_timestep
from msmtn_mj.scene.spec import lumped_masses
from msmtn_mj.statics import solve_static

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


def test_probe_in_mujoco_brackets_two_over_omega_max():
    """Undamped native msmtn in MuJoCo: the bracket holds 2 / omega_max of a dense eigen solve at rest."""
    case = _tiny_case()
    (sc,) = bc.build_scenes(case, [bc.Variant("msmtn")], damping=0.0)
    free = sc.free
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = SpringModel(case.mesh, bc.MATERIAL, "msmtn").tangent(case.mesh.vertices).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(lumped_masses(case.mesh, bc.MATERIAL)[free], 3)
    limit = 2.0 / math.sqrt(np.linalg.eigvalsh(k / np.sqrt(np.outer(m, m))).max())
    lo, hi = bracket_stable_timestep(lambda dt: bench.probe(sc, dt, 300), 0.7 * limit, rtol=0.01,
                                     floor=bench.DT_FLOOR, cap=bench.DT_CAP)  # fmt: skip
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
    assert np.linalg.norm(settled.value - ref) <= _IMPLICIT_RTOL * np.linalg.norm(ref)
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


#: Keys every record of a selective run carries (today's trade keys, the selection's and the solver's).
_SELECT_KEYS = _KEYS - {"stable_dt"} | {
    "variant", "triangles_requested", "vertices", "settle_cost_per_simulated_s", "settled", "settle_steps", "solver",
    "memory_mb", "newton_iterations_per_step", "cg_iterations_per_step", "factorisations_per_step", "centre_error",
}  # fmt: skip


def _slot_doubles(sc: bc.Scene) -> int:
    """Doubles of the native callback's per-``mjData`` slot for ``sc`` (the installed context's block size)."""
    sc.model.opt.timestep = 1e-5  # the explicit one below its stable limit: no warning
    with install_native(sc.model, [sc.binding]) as forces:
        return int(forces._ctx[CTX.block])


def _implicit_slot_bytes(triangles: int) -> int:
    """Bytes an implicit membrane adds to the callback's slot: implicit less explicit msmtn on the same mesh."""
    case = bc.square_case(triangles)
    implicit, explicit = bc.build_scenes(case, [bc.Variant("msmtn-implicit"), bc.Variant("msmtn")])
    return 8 * (_slot_doubles(implicit) - _slot_doubles(explicit))


def test_memory_bytes_is_the_callback_slot_of_the_implicit_step():
    """The slot grows by NativeImplicitStep.memory_bytes plus the host's known forces (``nv`` floats, per slot)."""
    case = bc.square_case(50)
    (sc,) = bc.build_scenes(case, [bc.Variant("msmtn-implicit")])
    step = sc.binding.implicit
    assert step.memory_bytes() + 8 * sc.model.nv == _implicit_slot_bytes(50) > step.envelope.nbytes


@pytest.mark.slow
def test_selective_cli_run_from_another_folder(tmp_path):
    """``msmtn-mj bench --case ... --json`` from another folder: the selected rows only, every field, as asked."""
    requested, dts = 60, (0.002, 0.004)
    cmd = [sys.executable, "-m", "msmtn_mj.app.cli", "bench", "--case", "square", "--triangles", str(requested),
           "--variants", "msmtn-implicit,mujoco-flex:discrete", "--timestep", ",".join(map(str, dts)), "--json",
           "--quick", "--out", str(tmp_path / "out")]  # fmt: skip
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    records = json.loads(done.stdout)
    assert (tmp_path / "out" / "bench_select.json").exists()
    cells = round(math.sqrt(requested / 2))  # the grid of about 60 triangles: 5 x 5 cells, 2 triangles each
    expected = {(m, i, dt) for m, i in (("msmtn-implicit", "euler"), ("mujoco-flex", "discrete")) for dt in dts}
    assert {(r["model"], r["integrator"], r["dt"]) for r in records} == expected and len(records) == len(expected)
    implicit_bytes = _implicit_slot_bytes(requested)
    for r in records:
        assert _SELECT_KEYS <= set(r), _SELECT_KEYS - set(r)
        assert r["triangles"] == 2 * cells**2 and r["triangles_requested"] == requested
        assert r["dt_choice"] == "selected" and r["case"] == f"square-{2 * cells**2}" and r["settled"]
        assert r["us_per_step"] > 0 and math.isclose(r["cost_per_simulated_s"], r["us_per_step"] * 1e-6 / r["dt"])
        assert r["settle_cost_per_simulated_s"] > 0 and r["memory_mb"] > 0
        assert r["rel_error"] < _IMPLICIT_RTOL  # both are the StVK CST: they settle on the FEM statics
        if r["model"] == "msmtn-implicit":
            assert r["solver"] == "envelope" and r["cg_iterations_per_step"] == 0
            assert r["memory_mb"] == implicit_bytes / 2**20
            assert r["newton_iterations_per_step"] > 0 and r["settle_newton_iterations_per_step"] > 0
        else:
            assert r["solver"] == "mujoco" and r["newton_iterations_per_step"] is None and "memory_note" in r


@pytest.mark.filterwarnings("ignore::msmtn_mj.runtime.stability.UnstableTimestepWarning")
def test_selection_past_the_stable_limit_is_recorded_not_timed():
    """An explicit variant selected beyond its limit diverges: its record says so and carries no timing."""
    records = bsel.selected_records("square", [32], bsel.parse_variants("msmtn,mujoco-flex"), [0.02], _TINY)
    assert [r["model"] for r in records] == ["msmtn", "mujoco-flex"]
    for r in records:
        assert "diverged" in r["note"] and r["us_per_step"] is None and r["rel_error"] is None
    assert mujoco.get_mjcb_passive() is None


def test_selection_parsers_take_comma_lists():
    """Several sizes, timesteps and variants, in the order given (a repeated variant once)."""
    assert bsel.parse_sizes("2048, 20000") == [2048, 20000]
    assert bsel.parse_timesteps("0.002,0.02") == [0.002, 0.02]
    variants = bsel.parse_variants("mujoco-flex:discrete,msmtn-implicit,mujoco-flex:discrete")
    assert variants == [bc.Variant("mujoco-flex", "discrete"), bc.Variant("msmtn-implicit")]
    assert bsel.selected_case("disk", 600).triangles == bc.disk_case(0.05).triangles


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--case", "circle"], "--case"),
        (["--variants", "msmtn-implicit,mujoco-flex:rk4"], "--variants"),
        (["--variants", "msmtn-implicit,,msmtn"], "--variants"),
        (["--timestep", "0"], "--timestep"),
        (["--timestep", "-0.002"], "--timestep"),
        (["--timestep", "nan"], "--timestep"),
        (["--timestep", "2ms"], "--timestep"),
        (["--triangles", "4"], "--triangles"),
        (["--triangles", "2048,x"], "--triangles"),
        (["--triangles", "200000"], "--triangles"),
        (["--triangles", "200", "--scale"], "--scale"),
    ],
)
def test_bad_selection_is_a_one_line_error(argv, named, capsys, tmp_path):
    """A bad selection ends with status 2 and one line naming the argument, before anything runs."""
    assert main(["bench", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("msmtn-mj bench: error:") and named in err and "\n" not in err
    assert not (tmp_path / "bench_select.json").exists()


def test_the_implicit_step_is_selectable_with_each_linear_solver():
    """``msmtn-implicit:envelope`` and ``msmtn-implicit:sparse-ldl`` parse to the implicit step with that solver."""
    from msmtn_mj.bench import rows as bsel
    from msmtn_mj.runtime.native.linear import SOLVERS

    got = bsel.parse_variants(",".join(f"msmtn-implicit:{s}" for s in SOLVERS) + ",msmtn-implicit")
    assert [(v.model, v.solver) for v in got] == [("msmtn-implicit", s) for s in SOLVERS] + [("msmtn-implicit", "auto")]
    assert all(v.implicit for v in got)
    with pytest.raises(ValueError, match="unknown variant"):
        bsel.parse_variants("msmtn-implicit:cholmod")


@pytest.mark.parametrize(
    ("argv", "match"),
    [(["--quick"], "is a file, not a folder"), (["--truth", "--quick"], "is a file, not a folder"),
     (["--quick", "--plot", "{tmp}/p.txt"], "--plot .* has suffix '.txt'")],
)  # fmt: skip
def test_bench_out_onto_a_file_fails_before_the_run(argv, match, monkeypatch, capsys, tmp_path):
    """--out onto an existing file (or a bad --plot): exit status 2 at once with one line, nothing runs."""
    import msmtn_mj.bench.truth as bench_truth

    (tmp_path / "records").write_text("keep")
    monkeypatch.setattr(bench, "run", lambda **k: pytest.fail("the bench ran"))
    monkeypatch.setattr(bench_truth, "run", lambda *a, **k: pytest.fail("the bench ran"), raising=False)
    monkeypatch.setattr(bench_truth, "main", lambda args: pytest.fail("the bench ran"))
    argv = [a.format(tmp=tmp_path) for a in argv]
    out = "records" if "--plot" not in argv else "fresh"
    assert main(["bench", *argv, "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and err.count("\n") == 1, err
    assert (tmp_path / "records").read_text() == "keep"


def test_bench_records_are_not_overwritten_without_force(monkeypatch, capsys, tmp_path):
    """A folder that already holds this bench's records is refused before the run; --force writes over them."""
    (tmp_path / "bench_quick.json").write_text("old")
    monkeypatch.setattr(bench, "run", lambda **k: [])
    monkeypatch.setattr(bench, "format_report", lambda records: "table")
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 2
    assert "already holds bench_quick.json" in capsys.readouterr().err
    assert (tmp_path / "bench_quick.json").read_text() == "old"
    assert main(["bench", "--quick", "--out", str(tmp_path), "--force"]) == 0
    assert json.loads((tmp_path / "bench_quick.json").read_text()) == []
