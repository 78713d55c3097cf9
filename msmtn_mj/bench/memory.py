"""What an implicit step costs besides time in ``msmtn-mj bench``: its solver, memory and iterations per step.

- ``msmtn-implicit``: ``memory_mb`` is the native callback's slot for the step per ``mjData``
  (:meth:`msmtn_mj.runtime.native.implicit.NativeImplicitStep.memory_bytes`: history, options, vectors, scratch, the
  factor's values, the constraint rows); ``solver`` the step's ``solver`` (``"envelope"`` where it names none);
  Newton, CG and factorisation counts per step from :meth:`~msmtn_mj.runtime.native.NativeForces.implicit_stats`.
- ``mujoco-flex`` under ``discrete``: ``memory_mb`` is what :data:`MEMORY_STEPS` steps from the timing state
  leave allocated in the arena (``mjData.parena``: ``discrete`` keeps its solve's arrays there) plus their stack
  peak (``maxuse_stack``), less the same under Euler on the same model: what MuJoCo's implicit flex solve
  allocates per ``mjData`` (``None`` with a note where that is not positive; MuJoCo reports no iteration counts).
- The explicit variants have no implicit solve: ``memory_mb`` is ``None`` with a ``memory_note``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from msmtn_mj.bench import cases as bc

#: Steps of each arena measurement of MuJoCo's ``discrete`` (its allocations have the same size every step).
MEMORY_STEPS = 3
#: The solver an implicit step reports when it names none (the envelope ``L D L^T``).
DEFAULT_SOLVER = "envelope"
_MB = 2**20


def _quiet_steps(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> None:
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None)
    try:
        with bc.passive_callback(None), np.errstate(all="ignore"):
            for _ in range(steps):
                mujoco.mj_step(model, data)
    finally:
        mujoco.set_mju_user_warning(previous)


def flex_arena_mb(sc: bc.Scene, snapshot: np.ndarray, dt: float) -> float:
    """MiB of arena ``discrete`` takes beyond Euler per ``mjData`` on ``sc``'s flex (module docstring).

    What a step leaves allocated in the arena (``mjData.parena``: ``discrete`` keeps its solve's arrays there)
    plus its stack peak (``maxuse_stack``), each less Euler's on the same model and state.

    Args:
        sc: a ``mujoco-flex`` scene.
        snapshot: ``(mj_stateSize,) float`` full physics state to step from.
        dt: the timestep, s.
    """
    m = sc.model
    integrator, timestep = m.opt.integrator, m.opt.timestep
    use = {}
    try:
        m.opt.timestep = dt
        for name in ("DISCRETE", "EULER"):
            m.opt.integrator = int(getattr(mujoco.mjtIntegrator, f"mjINT_{name}"))
            d = mujoco.MjData(m)  # fresh: maxuse_stack counts this measurement only
            mujoco.mj_setState(m, d, snapshot, mujoco.mjtState.mjSTATE_FULLPHYSICS)
            _quiet_steps(m, d, MEMORY_STEPS)
            use[name] = (int(d.parena), int(d.maxuse_stack))
    finally:
        m.opt.integrator, m.opt.timestep = integrator, timestep
    (arena, stack), (arena0, stack0) = use["DISCRETE"], use["EULER"]
    return (arena - arena0 + max(0, stack - stack0)) / _MB


def solver_fields(sc: bc.Scene, per_step: list[dict], whole_run: dict, steps: int,
                  snapshot: np.ndarray, dt: float) -> dict:  # fmt: skip
    """The solver, memory and iteration fields of one timed record (module docstring).

    Args:
        sc: the scene.
        per_step: the implicit counters per step of each timing batch (empty dicts for the other variants).
        whole_run: the implicit counters summed over the whole steady-state run (empty for the others).
        steps: steps of that run.
        snapshot: the timing state (:class:`~msmtn_mj.bench.trade.Settled`).
        dt: the timestep, s.
    """
    v = sc.variant
    if v.implicit:
        step = sc.binding.implicit

        def mean(key):
            return float(np.mean([its.get(key, 0) for its in per_step])) if per_step else None

        def run(key):
            return whole_run.get(key, 0) / max(steps, 1)

        slot = step.memory_bytes() + 8 * sc.model.nv  # and the context's host forces (nv floats, once per slot)
        return {"solver": getattr(step, "solver", DEFAULT_SOLVER), "memory_mb": slot / _MB,
                "factor_mb": step.envelope.nbytes / _MB, "newton_iterations_per_step": mean("iterations"),
                "cg_iterations_per_step": mean("cg_iterations"), "factorisations_per_step": mean("factorisations"),
                "settle_newton_iterations_per_step": run("iterations"),
                "settle_cg_iterations_per_step": run("cg_iterations"),
                "settle_factorisations_per_step": run("factorisations")}  # fmt: skip
    if v.model == "mujoco-flex" and v.integrator == "discrete":
        mb = flex_arena_mb(sc, snapshot, dt)
        note = "arena and stack of discrete beyond Euler's; MuJoCo reports no iteration counts"
        return {"solver": "mujoco", "memory_mb": mb if mb > 0 else None,
                "memory_note": note if mb > 0 else f"not measurable: discrete used no more arena than Euler; {note}",
                "newton_iterations_per_step": None, "cg_iterations_per_step": None,
                "factorisations_per_step": None}  # fmt: skip
    return {"solver": None, "memory_mb": None, "memory_note": "explicit step: no implicit solve"}
