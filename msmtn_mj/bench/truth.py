r"""The speed–accuracy trade against the truth (``msmtn-mj bench --truth``), as a user makes it.

``msmtn-mj bench`` measures each model against the StVK FEM *on the same mesh*; here every configuration is
measured against a reference that is not a same-mesh discretisation (:mod:`msmtn_mj.truth`), so mesh
resolution, model and integrator trade against the physical answer.

The cases (:class:`~msmtn_mj.bench.truth_cases.TruthCase`, :data:`~msmtn_mj.bench.truth_cases.CASES`)
are in :mod:`msmtn_mj.bench.truth_cases`.

For every case, level and :data:`VARIANTS` entry (:func:`case_records`), from flat under the load:

* the explicit variants run MuJoCo's Euler at :data:`SAFETY` times ``stable_dt``, the estimate of
  :func:`msmtn_mj.runtime.stability.stable_timestep` for that model at the loaded state (the FEM static solution
  on the same mesh; a pre-tensioned case's model carries its pre-stress), with the case's mass-proportional
  damping as joint damping; the implicit ones (native backward Euler ``msmtn-implicit``, MuJoCo's ``discrete``
  flex) at each of :data:`IMPLICIT_DTS` (``--quick``: :data:`QUICK_IMPLICIT_DTS`);
* ``value``: the quantity at the damped steady state of that run (``value_from = "mujoco"``); a run that does
  not settle within its wall budget takes the value of :func:`~msmtn_mj.statics.solve_static` of the same model
  (``value_from = "solve_static"``: it is the same equilibrium) and says so; a dynamic case (``drum-frequency``)
  measures its quantity from its own run (:attr:`~msmtn_mj.bench.truth_cases.TruthCase.run`);
* ``us_per_step``: µs per ``mj_step``, the fastest of timed batches from the state at the end of the load ramp
  (the least disturbed on a shared machine; ``us_per_step_median`` too);
  ``cost_per_simulated_s = us_per_step * 1e-6 / timestep``: wall seconds per simulated second;
* ``rel_error_vs_truth = |value - truth| / |truth|``, ``rel_error_vs_same_mesh_fem`` the same against the StVK FEM
  static solution on the same mesh (``fem``: that solution itself, with no MuJoCo cost: in MuJoCo it is
  ``mujoco-flex``; for the frequency, the lowest eigenfrequency of the same-mesh FEM);
* ``family`` (``smooth``, ``point``, ``patch``, ``dynamic``), ``h_over_length`` (mean edge length / the case's
  length scale: disk radius, square side) and, for a patch load, ``h_over_patch`` (mean edge / patch radius):
  what an error model per family is fitted on; ``prestress`` the case's pre-tension (Pa) or ``None``; ``mesh``
  ``"uniform"`` or ``"graded"`` (and ``"graded, min edge H"``: ``point-square``'s graded levels,
  :mod:`msmtn_mj.bench.truth_graded`).

:func:`msmtn_mj.bench.truth_report.pareto_front` keeps, per case, the cheapest configuration at each error
level; the tables and the plot are drawn there too.
"""

from __future__ import annotations

import math
import time
import warnings

import mujoco
import numpy as np

from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import trade as bench
from msmtn_mj.bench.settings import IMPLICIT_DTS, QUICK_IMPLICIT_DTS, Quiet, Settings, machine  # noqa: F401
from msmtn_mj.bench.truth_cases import (
    CASES,
    Level,
    Truth,
    TruthCase,
    centre_deflection,
    clear_static,
    lowest_omega,
    static_solution,
)
from msmtn_mj.bench.truth_ring import Run
from msmtn_mj.bench.truth_rubber import RUBBER_VARIANTS
from msmtn_mj.prestress import Prestress, build_model
from msmtn_mj.runtime.stability import stable_timestep

#: Explicit runs use this fraction of the stable-timestep estimate (the drop strains beyond the loaded state).
SAFETY = 0.9
#: The load rises linearly from zero over this time, s: a point load on a flat membrane, which has no transverse
#: stiffness, would otherwise punch its vertex through (on 48 x 48 cells ``msmtn-linear`` then failed at 70x
#: stretch within 1.4 ms); a user ramps such a load too.
RAMP_TIME = 0.05
#: Halvings of an explicit timestep whose run diverged before the variant is given up.
MAX_HALVINGS = 2
#: Variants: the spring models (native, Euler), native backward Euler MSMTN, MuJoCo's flex (Euler, discrete).
VARIANTS = (bc.Variant("msmtn"), bc.Variant("msmtn-linear"), bc.Variant("vangelder"), bc.Variant("lloyd"),
            bc.Variant("msmtn-implicit"), bc.Variant("mujoco-flex"), bc.Variant("mujoco-flex", "discrete"))  # fmt: skip


def case_variants(tc: TruthCase) -> tuple:
    """The variants a case runs: its own (``TruthCase.variants``) or :data:`VARIANTS`.

    The rubber cases run :data:`~msmtn_mj.bench.truth_rubber.RUBBER_VARIANTS`.
    """
    return VARIANTS if tc.variants is None else tc.variants


#: Note of the ``fem`` records.
FEM_NOTE = "StVK FEM static solve: in MuJoCo this model is mujoco-flex"
#: Record fields every record carries (the issue's list, then this module's own).
FIELDS = ("case", "model", "integrator", "timestep", "triangles", "value", "truth", "truth_source",
          "rel_error_vs_truth", "rel_error_vs_same_mesh_fem", "us_per_step", "cost_per_simulated_s", "stable_dt",
          "value_from", "settled", "dt_choice", "quantity", "vertices", "damping", "note", "family", "h_over_length",
          "h_over_patch", "prestress", "mesh")  # fmt: skip


# ---------------------------------------------------------------------------------------------- MuJoCo runs


def _apply_load(sc: bc.Scene, level: Level, fraction: float) -> None:
    """``fraction`` of the load: gravity, the dead loads on the slide joints (membrane frame = world), the pressure.

    The pressure goes through the membrane's handle, which the native callback reads (also when installed anew).
    """
    sc.model.opt.gravity[:] = (0.0, 0.0, -fraction * level.case.gravity)
    sc.data.qfrc_applied[sc.dof.ravel()] = fraction * level.point_loads[sc.free].ravel()
    if level.case.pressure:
        if sc.binding is None:
            raise ValueError(f"case {level.case.name!r}: a pressure needs a native variant, not {sc.variant.label}")
        sc.binding.membrane.pressure = fraction * level.case.pressure


def _steady_run(sc: bc.Scene, level: Level, dt: float, settings: Settings, measure=centre_deflection) -> Run:
    """Run ``sc`` from flat, the load ramped over :data:`RAMP_TIME`, until the quantity is steady (``bench.settle``).

    The timing snapshot is the state at the end of the ramp: full load, in motion.
    """
    s = bench.settle(sc, dt, settings, measure=lambda: measure(level, sc.displacements()),
                     load=lambda fraction: _apply_load(sc, level, fraction), ramp_time=RAMP_TIME,
                     snapshot_time=RAMP_TIME)  # fmt: skip
    return Run(s.value, s.converged, s.steps, s.wall_s, s.snapshot)


def time_batch(sc: bc.Scene, snapshot: np.ndarray, dt: float, calls: int | None, seconds: float) -> tuple[float, int]:
    """µs per ``mj_step`` of one batch of ``calls`` steps from ``snapshot`` (after one untimed step), and ``calls``.

    ``calls=None`` sizes the batch to about ``seconds`` of wall time from one timed step.
    """
    m, d = sc.model, sc.data
    m.opt.timestep = dt
    with sc.forces(), Quiet(), np.errstate(all="ignore"):
        mujoco.mj_setState(m, d, snapshot, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_step(m, d)
        if calls is None:
            t0 = time.perf_counter()
            mujoco.mj_step(m, d)
            calls = max(10, round(seconds / max(time.perf_counter() - t0, 1e-7)))
        t0 = time.perf_counter()
        for _ in range(calls):
            mujoco.mj_step(m, d)
        return 1e6 * (time.perf_counter() - t0) / calls, calls


def time_interleaved(pending: list, settings: Settings) -> None:
    """Time every ``(record, scene, snapshot)`` in rounds (each round one batch of each); fill the cost fields.

    ``us_per_step`` is the fastest batch (on a shared machine, the one least disturbed by other work),
    ``us_per_step_median`` the median; interleaving spreads a burst of load over all configurations alike. A
    configuration whose timed run diverges (seen for the native implicit step at 13 to 28 times the explicit limit,
    restarted from the moving snapshot with a fresh callback and no step history, where the run it came from
    did not) takes the settling run's wall time per step, and says so.
    """
    runs, calls = [[] for _ in pending], [None] * len(pending)
    for _ in range(settings.repeats):
        for k, (rec, sc, snapshot) in enumerate(pending):
            if calls[k] == 0:
                continue
            try:
                us, calls[k] = time_batch(sc, snapshot, rec["timestep"], calls[k], settings.min_seconds)
            except RuntimeError as exc:  # the native guard: the timed run left what the model can carry
                calls[k], rec["note"] = 0, "diverged while timed: " + " ".join(str(exc).split())[:160]
                continue
            runs[k].append(us)
    for (rec, _, _), us in zip(pending, runs):
        if not us:  # the settling run's own wall time per step instead (one run, not interleaved)
            us = 1e6 * rec["settle_wall_s"] / max(rec["settle_steps"], 1)
            rec |= {"us_per_step": us, "cost_per_simulated_s": us * 1e-6 / rec["timestep"], "timing_batches": 0}
            rec["note"] = f"{rec['note'] or 'not timed'}; cost from the settling run's wall time per step"
            continue
        rec |= {"us_per_step": min(us), "us_per_step_median": float(np.median(us)), "timing_batches": len(us),
                "cost_per_simulated_s": min(us) * 1e-6 / rec["timestep"]}  # fmt: skip


def _static_model(v: bc.Variant) -> str:
    """The elastic model whose static solution a variant's steady state is."""
    return "fem" if v.model == "mujoco-flex" else v.elastic


def _label(v: bc.Variant) -> tuple[str, str]:
    """``(model, integrator)`` of a record."""
    return (v.elastic, "native-implicit") if v.implicit else (v.model, v.integrator)


def _rel(value, ref) -> float | None:
    if value is None or ref is None or not math.isfinite(value):
        return None
    return abs(value - ref) / abs(ref)


def level_records(tc: TruthCase, level: Level, reference: Truth, damping: float, settings: Settings,
                  variants=VARIANTS, log=None) -> list[dict]:  # fmt: skip
    """Records of every variant on one mesh of a case (module docstring), plus the static ``fem`` record."""
    log = log or (lambda msg: None)
    c = level.case
    u_fem = static_solution(level, tc.fem_model)
    fem = tc.measure(level, u_fem) if tc.same_mesh is None else tc.same_mesh(level)
    h = level.mean_edge
    base = {"case": tc.name, "quantity": tc.quantity, "triangles": c.triangles, "vertices": c.mesh.n_vertices,
            "truth": reference.value, "truth_source": reference.source, "damping": damping, "family": tc.family,
            "h_over_length": h / tc.length, "h_over_patch": None if tc.patch_radius is None else h / tc.patch_radius,
            "prestress": tc.prestress, "mesh": level.kind}  # fmt: skip
    out = [base | {"model": tc.fem_model, "integrator": "static", "timestep": None, "dt_choice": None, "value": fem,
                   "value_from": "solve_static", "settled": None, "us_per_step": None, "cost_per_simulated_s": None,
                   "stable_dt": None, "note": tc.fem_note or FEM_NOTE}]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the native callback's timestep warnings: the limit is ours to probe
        pending = []  # (record, scene, snapshot) to time
        for sc in bc.build_scenes(c, variants, damping=damping):
            out += _variant_records(tc, level, sc, base, u_fem, damping, settings, log, pending)
        time_interleaved(pending, settings)
    for rec in out:
        rec["rel_error_vs_truth"] = _rel(rec["value"], reference.value)
        rec["rel_error_vs_same_mesh_fem"] = _rel(rec["value"], fem)
    return out


def _variant_records(tc, level, sc, base, u_fem, damping, settings, log, pending) -> list[dict]:
    """The records of one variant on one mesh: its stable timestep (explicit) or :data:`IMPLICIT_DTS`.

    Runs that give a value go into ``pending`` for :func:`time_interleaved`.
    """
    c, v, out = level.case, sc.variant, []
    run = tc.run or (lambda sc, lv, dt, st: _steady_run(sc, lv, dt, st, tc.measure))
    model, integrator = _label(v)
    if v.unconditional:
        choices, stable = [("implicit", dt) for dt in settings.implicit_dts], None
    else:
        elastic = v.model if c.prestress is None else build_model(_static_model(v), c.mesh, c.material,
                                                                  Prestress.coerce(c.prestress))  # fmt: skip
        est = min(
            stable_timestep(
                c.mesh, c.material, model=elastic, integrator="euler", fixed=c.fixed, x=x, damping=damping
            ).dt_limit
            for x in (None, c.mesh.vertices + u_fem)
        )
        choices, stable = [("stable", SAFETY * est)], est
    for choice, dt in choices:
        t0, note = time.perf_counter(), None
        for _ in range(MAX_HALVINGS + 1):
            try:
                r = run(sc, level, dt, settings)
            except RuntimeError as exc:  # the native guard's DivergenceError: a state the model cannot carry
                r, note = Run(math.nan, False, 0, time.perf_counter() - t0, None), " ".join(str(exc).split())[:160]
                break
            if math.isfinite(r.value) or choice != "stable" or r.note:
                break
            dt, note = 0.5 * dt, "diverged at the first timestep: halved"
        rec = base | {"model": model, "integrator": integrator, "timestep": dt, "dt_choice": choice,
                      "stable_dt": stable, "settled": r.settled, "settle_steps": r.steps,
                      "settle_wall_s": r.wall_s, "note": r.note or note}  # fmt: skip
        if not math.isfinite(r.value):
            rec |= {"value": None, "value_from": None, "us_per_step": None, "cost_per_simulated_s": None,
                    "note": r.note or (f"diverged: {note}" if note else "diverged")}  # fmt: skip
        else:
            value, source = r.value, "mujoco"
            if not r.settled and tc.run is None:
                value, source = tc.measure(level, static_solution(level, _static_model(v))), "solve_static"
                rec["note"] = f"not settled in {r.wall_s:.0f} s wall: value from solve_static, cost from the run"
            rec |= {"value": value, "value_from": source}
            pending.append((rec, sc, r.snapshot))
        out.append(rec)
        log(f"{tc.name} {c.triangles}: {model}/{integrator} dt {dt:.3g} s: value {rec['value']}, "
            f"{r.steps} steps in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    return out


def case_records(tc: TruthCase, *, quick: bool = False, settings: Settings | None = None, levels=None,
                 variants=None, log=None) -> list[dict]:  # fmt: skip
    """Records of one case over its meshes (``levels``: use only the first ``levels`` of them).

    ``variants``: default the case's own (:attr:`TruthCase.variants`) or :data:`VARIANTS`.
    """
    variants = case_variants(tc) if variants is None else variants
    settings = settings or Settings.truth(quick=quick)
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    reference = tc.truth(quick)
    log(f"{tc.name}: truth {reference.value:.6g} ({reference.source}), {time.perf_counter() - t0:.1f} s")
    meshes = tc.levels(quick)[: levels or None]
    damping = tc.damping
    if damping is None:  # about critical for the slowest mode: settles fastest
        probe = next((lv for lv in meshes if lv.case.triangles >= 200), meshes[-1])
        damping = 2.0 * lowest_omega(probe, tc.fem_model)
    out = []
    for level in meshes:
        out += level_records(tc, level, reference, damping, settings, variants, log)
    clear_static()
    return out


def run(
    *, quick: bool = False, cases=None, levels=None, models=None, settings: Settings | None = None, log=None
) -> list[dict]:
    """All records of ``msmtn-mj bench --truth``: ``cases`` (names, default all of :data:`CASES`).

    ``models``: keep only variants whose record model is listed (``fem`` is always recorded). Non-finite numbers
    become ``None``, so the records are strict JSON; each record names the machine.
    """
    names = list(CASES) if cases is None else list(cases)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        raise ValueError(f"cases must be among {sorted(CASES)}, got {unknown}")
    every = VARIANTS + RUBBER_VARIANTS
    known = {"fem", "fem-rubber"} | {_label(v)[0] for v in every} | {v.model for v in every}
    if models is not None and not set(models) <= known:
        raise ValueError(f"models must be among {sorted(known)}, got {sorted(set(models) - known)}")
    info, out = machine(), []
    for name in names:
        tc = CASES[name]()
        variants = tuple(v for v in case_variants(tc) if models is None or _label(v)[0] in models
                         or v.model in models)  # fmt: skip
        out += [r | {"machine": info} for r in case_records(tc, quick=quick, settings=settings, levels=levels,
                                                               variants=variants, log=log)]  # fmt: skip
    return [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in r.items()} for r in out]


def main(args) -> int:
    """``msmtn-mj bench --truth``: run, write ``bench_truth[_quick].json``/``.txt`` into ``args.out``, print.

    Args:
        args: the ``bench`` subcommand's namespace (``quick``, ``json``, ``out``, ``plot``, ``cases``,
            ``models``, ``levels``).
    """
    import json
    import sys
    from pathlib import Path

    from msmtn_mj.bench.truth_report import format_report, plot

    split = lambda text: None if text is None else [s.strip() for s in text.split(",") if s.strip()]  # noqa: E731
    if args.levels is not None and args.levels < 1:
        raise ValueError(f"levels must be a positive integer, got {args.levels}")
    t0 = time.perf_counter()
    records = run(quick=args.quick, cases=split(args.cases), levels=args.levels, models=split(args.models),
                  log=lambda msg: sys.stderr.write(f"bench --truth: {msg}\n"))  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "bench_truth_quick" if args.quick else "bench_truth"
    text = format_report(records) + f"\n\nTotal {time.perf_counter() - t0:.0f} s.\n"
    (out / f"{stem}.json").write_text(json.dumps(records, indent=1) + "\n")
    (out / f"{stem}.txt").write_text(text)
    sys.stdout.write(json.dumps(records, indent=1) + "\n" if args.json else text)
    sys.stderr.write(f"bench --truth: records written to {out / (stem + '.json')}\n")
    if args.plot:
        sys.stderr.write(f"bench --truth: {plot(records, args.plot)}\n")
    return 0
