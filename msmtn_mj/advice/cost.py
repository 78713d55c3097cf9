r"""What a configuration of a scene costs: wall seconds per simulated second, measured, then scaled.

:func:`time_config` runs the scene with one membrane model (all membranes), explicit Euler or the native
backward Euler, at one timestep, from its initial state with its run directives, over the scene's simulated
duration (its ``steps=`` at its own timestep) or as much of it as :data:`TIME_BUDGET` wall seconds allow, after
:data:`WARM_STEPS` untimed ones (the first call compiles), and returns the mean µs per step over it (every
phase of the run: free flight, contact, rest), or why it could not run (a divergence). Time is this process's
CPU time (MuJoCo steps on one thread, so on a quiet machine it is the wall time; on a shared one it is not
inflated by the other jobs).

:func:`two_level_cost` carries costs measured on the scene's mesh and on its subdivision to ``k`` midpoint
subdivisions (``4^k`` times the triangles): a fixed part plus the membrane's, growing as ``4^(k q)`` with ``q``
the calibrated exponent; an explicit timestep halves with each (the stable timestep scales with the edge
length). :func:`scaled_cost` is the same from one measurement (no fixed part), where the scene cannot be
refined.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import mujoco

from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.simulation import Simulation
from msmtn_mj.runtime.stability import stable_timestep_for_model

#: Untimed steps before timing.
WARM_STEPS = 20
#: Steps between budget checks.
BATCH_STEPS = 20
#: Simulated duration of a scene without ``steps=``, s.
DEFAULT_DURATION = 1.0
#: Longest timing, wall s.
TIME_BUDGET = 5.0


@dataclass(frozen=True)
class Timing:
    """A measured configuration.

    Attributes:
        us_per_step: wall µs per step (``None`` if it diverged).
        timestep: s.
        steps: timed steps.
        failure: why it did not run, else ``None``.
    """

    us_per_step: float | None
    timestep: float
    steps: int
    failure: str | None = None

    @property
    def cost_per_simulated_s(self) -> float | None:
        """Wall s per simulated s."""
        return None if self.us_per_step is None else 1e-6 * self.us_per_step / self.timestep


def time_config(path, model: str, implicit: bool, timestep: float | None, *, duration: float | None = None,
                contact_off=(), budget: float = TIME_BUDGET, state=None, safety: float = 0.9) -> Timing:  # fmt: skip
    """µs per step of scene ``path`` with every membrane ``model``, Euler or implicit, at ``timestep``.

    Args:
        path: the scene.
        model: elastic model of every membrane.
        implicit: the native backward Euler step.
        timestep: s; ``None``: ``safety`` times the Euler limit of the membranes (:func:`explicit_timestep`).
        duration: simulated s to time (default: the scene's ``steps=`` times its timestep).
        contact_off: membrane names whose flex contact is switched off.
        budget: stop timing after this many wall s.
        state: an ``mjSTATE_FULLPHYSICS`` state whose limit also bounds ``timestep=None`` (e.g. a peak).
        safety: the fraction of the limit.
    """
    try:
        sim = Simulation(path, model=model, implicit=implicit)
    except (ValueError, RuntimeError) as exc:
        return Timing(None, timestep, 0, f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
    m = sim.model
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    if timestep is None:
        try:
            timestep = safety * explicit_timestep(sim, state)
        except (ValueError, NotImplementedError) as exc:
            return Timing(None, math.nan, 0, f"no stable-timestep estimate: {str(exc).splitlines()[0]}")
    if duration is None:
        duration = sim.directives.steps * float(m.opt.timestep) if sim.directives.steps else DEFAULT_DURATION
    steps = max(BATCH_STEPS, math.ceil(duration / timestep))
    m.opt.timestep = timestep
    sim.switch_off_contact(contact_off)
    done = 0
    try:
        with sim:
            sim.step(WARM_STEPS)
            start = time.process_time()
            while done < steps and time.process_time() - start < budget:
                sim.step(BATCH_STEPS)
                done += BATCH_STEPS
            wall = time.process_time() - start
    except DivergenceError as exc:
        return Timing(None, timestep, done, f"diverged: {str(exc).splitlines()[0]}")
    return Timing(1e6 * wall / done, timestep, done)


def explicit_timestep(sim, state=None) -> float:
    """The Euler limit of every membrane of ``sim``, the least at rest and at ``state`` (s).

    Raises:
        ValueError: no finite estimate (no free vertex, or a model without a tangent).
    """
    m = sim.model
    limits = [est.dt_limit for est in stable_timestep_for_model(m, sim.membranes).values()]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    if state is not None and len(state) == mujoco.mj_stateSize(m, spec):
        data = mujoco.MjData(m)
        mujoco.mj_setState(m, data, state, spec)
        mujoco.mj_forward(m, data)
        limits += [est.dt_limit for est in stable_timestep_for_model(m, sim.membranes, data=data).values()]
    finite = [x for x in limits if math.isfinite(x)]
    if not finite:
        raise ValueError("no finite stable-timestep estimate for these membranes")
    return min(finite)


def two_level_cost(coarse: Timing, fine: Timing, refinements: int, exponent: float,
                   implicit: bool) -> tuple[float, float]:  # fmt: skip
    """``(timestep, cost per simulated s)`` after ``refinements`` subdivisions, from two measured meshes.

    ``coarse`` on the scene's mesh, ``fine`` on its subdivision. A step costs a fixed part (MuJoCo's own, the
    rest of the scene) plus the membrane's, which grows as ``4^(k q)`` (``q = exponent``):
    ``us(k) = F + B 4^(k q)``, through both measurements (``B >= 0``, ``F >= 0``); an explicit timestep is the
    subdivision's, halved for each further one.
    """
    if refinements == 0:
        return coarse.timestep, coarse.cost_per_simulated_s
    if coarse.us_per_step is None or fine.us_per_step is None:
        raise ValueError("two_level_cost needs two timings that ran")
    grow = 4.0**exponent
    b = max(fine.us_per_step - coarse.us_per_step, 0.0) / (grow - 1.0)
    f = max(fine.us_per_step - b * grow, 0.0)
    us = f + b * grow**refinements
    dt = coarse.timestep if implicit else fine.timestep * 2.0 ** -(refinements - 1)
    return dt, 1e-6 * us / dt


def scaled_cost(timing: Timing, refinements: int, exponent: float, implicit: bool) -> tuple[float, float]:
    """``(timestep, cost per simulated s)`` after ``refinements`` subdivisions (module docstring)."""
    if timing.us_per_step is None:
        raise ValueError("scaled_cost needs a timing that ran")
    dt = timing.timestep if implicit else timing.timestep * 2.0**-refinements
    us = timing.us_per_step * 4.0 ** (refinements * exponent)
    return dt, 1e-6 * us / dt
