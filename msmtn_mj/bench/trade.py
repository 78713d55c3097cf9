r"""The speed–accuracy trade of every membrane model in MuJoCo (``msmtn-mj bench``), and how MSMTN scales.

For each case and variant of :mod:`msmtn_mj.bench.cases`:

- ``stable_dt``: the largest stable timestep, bracketed to :attr:`Settings.rtol` by
  :func:`~msmtn_mj.runtime.stability.bracket_stable_timestep`
  over runs of :attr:`Settings.probe_steps` steps from the rest state with seeded random displacements of
  :data:`PERTURBATION` mean edge lengths, damping on, gravity off; a run is unstable when the mass-weighted
  displacement norm grows past :data:`GROWTH` times its start (a linear, stable, undamped run never exceeds
  1) or a model cannot evaluate the state. Variants stable at :data:`DT_CAP` (a tenth of the lowest period
  of the loaded square) report that cap (``stable_dt_capped``).
- ``rel_error``: the damped steady state of a run from flat under the load, at :data:`SAFETY` times
  ``stable_dt`` (and at :data:`~msmtn_mj.bench.cases.DEFAULT_DT` for the unconditionally stable variants),
  against the converged StVK FEM static solution on the same mesh:
  :math:`\|u - u_{FEM}\| / \|u_{FEM}\|` over all vertices (``centre_error``: the same at the centre).
- ``us_per_step``: µs per ``mj_step`` during the drop, from a saved state :data:`WARM_TIME` s into it, median
  (and min, max) of :attr:`Settings.repeats` batches, every variant of the case timed in each round.
- ``cost_per_simulated_s``: ``us_per_step * 1e-6 / dt``, ``dt`` the stable limit (or 2 ms), i.e. seconds of
  wall time per simulated second.
- ``settle_cost_per_simulated_s``: the same from the wall time per step of the whole steady-state run, from
  flat to rest (one run, not interleaved), over the same ``dt``: an implicit step's cost varies along the run,
  from the drop's large first corrections to a steady state that costs two force evaluations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from msmtn_mj.bench import cases as bc
from msmtn_mj.bench.memory import solver_fields
from msmtn_mj.bench.settings import Quiet, Settings, machine
from msmtn_mj.runtime.stability import bracket_stable_timestep, stable_timestep

#: Start displacements of the stability probes, in mean edge lengths (small strain: the linear regime).
PERTURBATION = 1e-4
#: A probe is unstable when its mass-weighted displacement norm grows past this factor.
GROWTH = 10.0
#: Largest timestep tried, s: about a tenth of the lowest period of the loaded square (2 pi / 36 rad/s).
DT_CAP = 0.02
#: Smallest timestep tried, s: a variant unstable even there has ``stable_dt = 0``.
DT_FLOOR = 1e-8
#: Steady-state runs use this fraction of the stable limit (the drop strains the membrane beyond the probes').
SAFETY = 0.8
#: The drop is timed from its state this far in (s); at least one step.
WARM_TIME = 0.02
#: Steady state: the displacement field changes by less than ``settle_rtol`` of its norm over two consecutive
#: chunks of this length (s, at least :data:`_CHUNK_STEPS` steps).
CHUNK_TIME = 0.02
_CHUNK_STEPS = 10
#: Steps of a timing batch at least: an implicit step's cost varies from step to step (refactorisations).
MIN_BATCH_STEPS = 10
#: Probes check their growth every this many steps.
_CHECK_EVERY = 10


def probe(sc: bc.Scene, dt: float, steps: int) -> bool:
    """Whether ``steps`` steps of ``dt`` from the perturbed rest state stay bounded (module docstring)."""
    m, d = sc.model, sc.data
    gravity = m.opt.gravity.copy()
    m.opt.timestep, m.opt.gravity[:] = dt, 0.0
    edges = sc.case.mesh.vertices[sc.case.mesh.edges()]
    scale = PERTURBATION * float(np.mean(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)))
    q0 = scale * np.random.default_rng(0).standard_normal(sc.qadr.shape)
    w = np.sqrt(sc.dof_mass)
    start = float(np.linalg.norm(w * q0))
    mujoco.mj_resetData(m, d)
    d.qpos[sc.qadr] = q0
    try:
        with sc.forces(), Quiet(), np.errstate(all="ignore"):
            for i in range(steps):
                mujoco.mj_step(m, d)
                if (i + 1) % _CHECK_EVERY == 0 or i + 1 == steps:
                    if not np.linalg.norm(w * d.qpos[sc.qadr]) <= GROWTH * start:
                        return False
    except Exception:  # noqa: BLE001 -- a model that cannot evaluate a wrecked state (slave placement)
        return False
    finally:
        m.opt.gravity[:] = gravity
    return True


@dataclass
class Settled:
    """A steady-state run (:func:`settle`): the final measured value, steps, whether it converged, the timing state.

    ``value``: the final ``measure()`` (the displacements ``(n_free, 3)`` by default); ``wall_s``: wall time of the
    run; ``stats``: the implicit step's counters summed over the run (empty for the other variants).
    """

    value: np.ndarray | float
    steps: int
    converged: bool
    snapshot: np.ndarray
    wall_s: float
    stats: dict = field(default_factory=dict)

    @property
    def wall_per_step(self) -> float:
        """Wall seconds per step of the run."""
        return self.wall_s / max(self.steps, 1)


def settle(sc: bc.Scene, dt: float, settings: Settings, *, measure=None, load=None, ramp_time: float = 0.0,
           snapshot_time: float = WARM_TIME) -> Settled:  # fmt: skip
    """Run ``sc`` from rest under its load at ``dt`` until steady, ``settings.max_time`` or ``settings.wall_budget``.

    Steady: ``measure()`` changes by at most ``settings.settle_rtol`` of its norm over two consecutive chunks of
    :data:`CHUNK_TIME` (at least :data:`_CHUNK_STEPS` steps). Every bench's settling run (``bench``, ``--truth``).

    Args:
        sc: the scene.
        dt: timestep, s.
        settings: tolerance and budgets.
        measure: ``() -> value`` (an array or a float); default the displacements.
        load: ``fraction -> None`` applies that fraction of the load; default the case's gravity.
        ramp_time: the load rises linearly from zero over this time, s (``0``: all of it from the start).
        snapshot_time: the timing snapshot is the state this far in, s (at least one step).
    """
    m, d = sc.model, sc.data
    measure = measure or sc.displacements

    def gravity(fraction):
        m.opt.gravity[:] = (0.0, 0.0, -fraction * sc.case.gravity)

    load = load or gravity
    m.opt.timestep = dt
    mujoco.mj_resetData(m, d)
    ramp = max(1, round(ramp_time / dt)) if ramp_time > 0.0 else 0
    load(0.0 if ramp else 1.0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    snapshot = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, snapshot, spec)
    chunk, warm = max(_CHUNK_STEPS, math.ceil(CHUNK_TIME / dt)), max(1, round(snapshot_time / dt))
    prev, steps, calm, converged = None, 0, 0, False
    with sc.forces(), Quiet(), np.errstate(all="ignore"):
        t0 = time.perf_counter()  # the install (a first compile) is not the run's
        while steps * dt < settings.max_time and time.perf_counter() - t0 < settings.wall_budget and not converged:
            for _ in range(chunk):
                if steps < ramp:
                    load((steps + 1) / ramp)
                mujoco.mj_step(m, d)
                steps += 1
                if steps == warm:
                    mujoco.mj_getState(m, d, snapshot, spec)
            value = measure()
            if not np.all(np.isfinite(value)):
                break
            steady = prev is not None and np.linalg.norm(value - prev) <= settings.settle_rtol * np.linalg.norm(value)
            calm, prev = calm + 1 if steady else 0, value
            converged = calm >= 2
        wall, stats = time.perf_counter() - t0, _implicit_stats(sc)
    return Settled(measure(), steps, converged, snapshot, wall, stats)


def _batch(sc: bc.Scene, snapshot: np.ndarray, dt: float, calls: int) -> tuple[float, float]:
    """Seconds per step of ``calls`` steps from ``snapshot`` (after one untimed step: cold native slots).

    Also returns the implicit step's Newton iterations per step (0 for the other variants).
    """
    m, d = sc.model, sc.data
    m.opt.timestep = dt
    mujoco.mj_setState(m, d, snapshot, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    with sc.forces(), Quiet(), np.errstate(all="ignore"):
        mujoco.mj_step(m, d)
        before = _implicit_stats(sc)
        t0 = time.perf_counter()
        for _ in range(calls):
            mujoco.mj_step(m, d)
        seconds = (time.perf_counter() - t0) / calls
        after = _implicit_stats(sc)
    return seconds, {k: (after[k] - before[k]) / calls for k in after if isinstance(after[k], int)}


def _implicit_stats(sc: bc.Scene) -> dict[str, int]:
    """The implicit step's counters of the installed native callback (empty for the other variants)."""
    return sc.installed.implicit_stats() if sc.variant.implicit else {}


def _errors(u: np.ndarray, ref: np.ndarray, centre: int) -> tuple[float, float]:
    if not np.all(np.isfinite(u)):
        return math.nan, math.nan
    rel = float(np.linalg.norm(u - ref) / np.linalg.norm(ref))
    return rel, float(abs(u[centre, 2] - ref[centre, 2]) / abs(ref[centre, 2]))


def case_records(case: bc.Case, variants=bc.VARIANTS, settings: Settings = Settings(), log=None) -> list[dict]:
    """The records of one case: every variant at its stable limit, the unconditional ones at 2 ms too."""
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    ref = bc.fem_reference(case)
    log(f"{case.name}: FEM reference {time.perf_counter() - t0:.1f} s")
    runs = []  # (scene, record, settled)
    for sc in bc.build_scenes(case, variants):
        v, t1 = sc.variant, time.perf_counter()
        model = "msmtn" if v.model == "msmtn-implicit" else v.model
        est = stable_timestep(case.mesh, bc.MATERIAL, model=model, integrator=v.integrator, fixed=case.fixed,
                              damping=bc.DAMPING).dt_limit  # fmt: skip
        steps = settings.probe_steps
        guess = 0.9 * est if math.isfinite(est) else bc.DEFAULT_DT  # below the estimate: bisect from both sides
        lo, hi = bracket_stable_timestep(lambda dt: probe(sc, dt, steps), guess, rtol=settings.rtol, floor=DT_FLOOR,
                                         cap=DT_CAP)  # fmt: skip
        base = {"model": v.model, "integrator": v.integrator, "case": case.name, "triangles": case.triangles,
                "vertices": case.mesh.n_vertices, "callback": v.callback, "stable_dt": lo,
                "stable_dt_unstable_at": hi if math.isfinite(hi) else None, "stable_dt_capped": math.isinf(hi),
                "stable_dt_estimate": est if math.isfinite(est) else None, "probe_steps": steps}  # fmt: skip
        choices = [("stable", SAFETY * lo if math.isfinite(hi) else lo)]
        if v.unconditional:
            choices.append(("default", bc.DEFAULT_DT))
        for choice, dt in choices:
            rec = base | {"dt_choice": choice, "dt": dt}
            if dt <= 0.0 or (choice == "default" and dt > lo):
                runs.append((sc, rec | {"note": "unstable at this timestep"}, None))
                continue
            s = settle(sc, dt, settings)
            rel, centre = _errors(s.value, ref, case.centre)
            rec |= {"rel_error": rel, "centre_error": centre, "settle_steps": s.steps, "settled": s.converged}
            runs.append((sc, rec, s))
        log(
            f"{case.name}: {v.label}: stable_dt {lo:.4g} s (2/omega estimate {est:.4g}), "
            f"{time.perf_counter() - t1:.1f} s"
        )
    return time_records(runs, settings)


def time_records(runs: list, settings: Settings) -> list[dict]:
    """Time every settled run of ``runs`` (interleaved repeats) and complete its record; return the records.

    Args:
        runs: ``(scene, record, settled)`` per record; ``settled`` ``None`` (not run) or a run that diverged is
            not timed. A record's cost is per its ``stable_dt`` when ``dt_choice`` is ``"stable"``, else per ``dt``.
        settings: repeats and batch length.
    """
    timed = [(sc, rec, s, max(MIN_BATCH_STEPS, round(settings.min_seconds / max(s.wall_per_step, 1e-9))))
             for sc, rec, s in runs if s is not None and np.all(np.isfinite(s.value))]  # fmt: skip
    times, iterations = [[] for _ in timed], [[] for _ in timed]
    for _ in range(settings.repeats):  # interleaved: every round times every variant
        for k, (sc, rec, s, calls) in enumerate(timed):
            seconds, its = _batch(sc, s.snapshot, rec["dt"], calls)
            times[k].append(1e6 * seconds)
            iterations[k].append(its)
    for (sc, rec, s, calls), ts, its in zip(timed, times, iterations):
        us = float(np.median(ts))
        per_s = rec["stable_dt"] if rec["dt_choice"] == "stable" else rec["dt"]
        rec |= {"us_per_step": us, "us_per_step_min": min(ts), "us_per_step_max": max(ts), "repeats": len(ts),
                "steps_per_batch": calls, "cost_per_simulated_s": us * 1e-6 / per_s,
                "settle_cost_per_simulated_s": s.wall_per_step / per_s}  # fmt: skip
        rec |= solver_fields(sc, its, s.stats, s.steps, s.snapshot, rec["dt"])
    out = []
    for sc, rec, s in runs:
        if s is not None and not np.all(np.isfinite(s.value)):
            rec.setdefault("note", "diverged at this timestep")
        for key in ("us_per_step", "rel_error", "cost_per_simulated_s"):
            rec.setdefault(key, None)
        out.append(rec)
    return out


def trade_records(cases=None, variants=bc.VARIANTS, settings: Settings = Settings(), log=None, *,
                  quick: bool = False) -> list[dict]:  # fmt: skip
    """Records of every case (default :func:`~msmtn_mj.bench.cases.cases`), each with ``machine`` info."""
    info = machine()
    out = []
    for case in cases if cases is not None else bc.cases(quick):
        out += [r | {"section": "trade", "machine": info} for r in case_records(case, variants, settings, log)]
    return out


#: Columns of the printed tables.
TRADE_COLUMNS = ["case", "model", "integrator", "dt_choice", "dt", "stable_dt", "rel_error", "centre_error",
                 "us_per_step", "us_per_step_min", "us_per_step_max", "cost_per_simulated_s",
                 "settle_cost_per_simulated_s", "solver", "memory_mb", "newton_iterations_per_step",
                 "cg_iterations_per_step", "factorisations_per_step", "note"]  # fmt: skip
SCALE_COLUMNS = ["triangles", "us_per_step", "us_per_step_bare", "ns_per_triangle", "ns_per_triangle_membrane",
                 "kernel_ns_per_triangle", "model_mb", "data_mb", "arena_peak_mb", "native_mb", "python_peak_mb",
                 "build_s", "rollout_steps_per_s_1", "rollout_steps_per_s_2", "rollout_ratio_2_vs_1",
                 "note"]  # fmt: skip


def format_report(records: list[dict]) -> str:
    """The tables of a run: the trade (per case and variant) and the scale section, machine named."""
    from msmtn_mj.bench.tables import format_table

    parts = []
    if records:
        m = records[0]["machine"]
        parts.append(f"Machine: {m['cpu']}, {m['cores']} cores, load {m['load']}; mujoco {m['mujoco']}, "
                     f"numba {m['numba']}, numpy {m['numpy']}")  # fmt: skip
    trade = [r for r in records if r["section"] == "trade"]
    if trade:
        parts.append("Speed-accuracy trade: rel_error = |u - u_FEM| / |u_FEM| of the damped steady state (StVK FEM "
                     "static solution on the same mesh); us per mj_step, median (min, max) of interleaved repeats; "
                     "cost = wall seconds per simulated second at dt_choice's timestep (stable: the stable limit; "
                     f"default: MuJoCo's 2 ms; selected: the selection's); stable_dt capped at {DT_CAP} s.\n\n"
                     + format_table(trade, TRADE_COLUMNS))  # fmt: skip
    scale = [r for r in records if r["section"] == "scale"]
    if scale:
        parts.append("Scale: native MSMTN, Euler, square grid sagging under gravity; bare = the same model and state "
                     "without the callback; rollout: mujoco.rollout with the native callback, steps per second on 1 "
                     "and 2 threads.\n\n" + format_table(scale, SCALE_COLUMNS))  # fmt: skip
    return "\n\n".join(parts)


#: What a plot says where matplotlib (the optional ``plot`` extra) is missing.
NO_MATPLOTLIB = "no plot: matplotlib is not installed (pip install 'msmtn_mj[plot]' or pip install matplotlib)"


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend, or ``None`` where matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def saved(plt, fig, path) -> str:
    """Lay out ``fig``, write it to ``path`` (PNG, 120 dpi), close it; the one-line message of a plot."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return f"plot written to {path}"


def plot(records: list[dict], path) -> str:
    """Draw rel_error against cost per simulated second (log-log, one marker per model) into ``path`` (PNG).

    Returns:
        a one-line message: where the plot went, or why there is none (matplotlib missing).
    """
    plt = pyplot()
    if plt is None:
        return NO_MATPLOTLIB
    trade = [r for r in records if r["section"] == "trade" and r.get("rel_error") and r.get("cost_per_simulated_s")]
    fig, ax = plt.subplots(figsize=(7, 5))
    markers = "osD^v<>ph*"
    labels = sorted({(r["model"], r["integrator"], r["dt_choice"], r["stable_dt_capped"]) for r in trade})
    for k, key in enumerate(labels):
        pts = [r for r in trade if (r["model"], r["integrator"], r["dt_choice"], r["stable_dt_capped"]) == key]
        dt = {"default": ", 2 ms"}.get(key[2], f", {1e3 * DT_CAP:g} ms cap" if key[3] else "")
        name = f"{key[0]} ({key[1]}{dt})"
        ax.scatter([r["cost_per_simulated_s"] for r in pts], [max(r["rel_error"], 1e-12) for r in pts],
                   marker=markers[k % len(markers)], label=name)  # fmt: skip
        for r in pts:
            ax.annotate(r["case"], (r["cost_per_simulated_s"], max(r["rel_error"], 1e-12)), fontsize=6, alpha=0.6)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall seconds per simulated second")
    ax.set_ylabel("relative error of the steady state vs StVK FEM")
    ax.set_title("MuJoCo's flex is StVK, the reference itself: its error is the run's convergence", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return saved(plt, fig, path)


def run(*, quick: bool = False, scale_only: bool = False, log=None) -> list[dict]:
    """All records of ``msmtn-mj bench``: the trade (unless ``scale_only``), then the scale section.

    Non-finite numbers (a diverged run) become ``None``, so the records are strict JSON.

    ``quick``: :data:`~msmtn_mj.bench.cases.QUICK_SQUARES` and the small disk, :meth:`Settings.quick`, scale up to
    20,000 triangles; else the full sizes and scale up to 200,000 triangles.
    """
    from msmtn_mj.bench import scale as bs

    settings = Settings.quick() if quick else Settings()
    records = [] if scale_only else trade_records(settings=settings, log=log, quick=quick)
    sizes, rollouts = (bs.QUICK_SCALE, bs.QUICK_ROLLOUT) if quick else (bs.FULL_SCALE, bs.FULL_ROLLOUT)
    records += bs.scale_records(sizes, rollouts, settings, log)
    return strict(records)


def strict(records: list[dict]) -> list[dict]:
    """The records with non-finite floats (a diverged run) as ``None``: strict JSON."""
    return [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in r.items()} for r in records]
