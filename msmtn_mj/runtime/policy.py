r"""The divergence policy: the limits both guards apply and the words of the likely cause both quote.

The Python guard (:class:`msmtn_mj.runtime.divergence.DivergenceGuard`) and the native one
(:mod:`msmtn_mj.runtime.native.guard`) read their limits from here, so a state gets one verdict and one element index
in both paths (``tests/test_guard_parity.py``):

- a coordinate that is not finite (the vertex);
- a vertex *deformed* by more than :data:`EXPLODED_DIAMETERS` mesh diameters: its offset from the membrane's
  current centroid differs from its rest offset from the rest centroid by that much,

  .. math:: |(x_i - \bar x) - (X_i - \bar X)| > k\,D,

  so a free sheet that falls or drifts any distance is fine, a blow-up is not (the vertex);
- a triangle collapsed below :data:`COLLAPSED_AREA_RATIO` of its rest area (the most collapsed one);
- an edge at :func:`max_edge_stretch` times its rest length or more (the most stretched triangle): twice the
  strain range the model is made for, a state its forces no longer describe.

The Python guard adds the checks it can afford with the elastic model at hand (energy jumps, forces that
would throw a vertex away in one step, :mod:`msmtn_mj.runtime.divergence`).
"""

from __future__ import annotations

import numpy as np

#: A triangle whose area falls below this fraction of its rest area has collapsed: the exact MSMTN slave lies
#: in the triangle's plane, which a zero-area triangle no longer defines.
COLLAPSED_AREA_RATIO = 1e-6
#: A vertex deformed by more than this many mesh diameters (formula in the module docstring) has exploded: no
#: membrane deforms by ten times its size; a blow-up gets there within a few steps.
EXPLODED_DIAMETERS = 10.0
#: An edge at this many times its rest length (200 % strain) or more: twice the 100 % strain the finite-strain
#: ``msmtn`` model is made for.
MAX_EDGE_STRETCH = 3.0
#: The same for the other models (100 % strain): far outside the small strains they are identified for.
MAX_EDGE_STRETCH_SMALL_STRAIN = 2.0
#: The model names made for finite strain (:data:`MAX_EDGE_STRETCH`): ``msmtn`` and the finite-strain CST models;
#: the native guard gives its finite-strain kinds (``msmtn``'s, ``fem-rubber``'s) the same limit.
FINITE_STRAIN_MODELS = ("msmtn", "fem", "fem-neohookean", "fem-rubber")
#: Relative slack on the stretch limit, so that an edge at the limit exactly counts whatever its rounding.
STRETCH_SLACK = 1e-9


def max_edge_stretch(finite_strain: bool) -> float:
    """The stretch of an edge (current over rest length) at which the guard stops a membrane.

    Args:
        finite_strain: the model is one of :data:`FINITE_STRAIN_MODELS`.
    """
    return MAX_EDGE_STRETCH if finite_strain else MAX_EDGE_STRETCH_SMALL_STRAIN


def timestep_cause(h: float, limit: float, *, implicit: bool) -> str:
    """The likely cause's words on the timestep ``h`` against the stable estimate ``limit`` (NaN: none)."""
    if limit != limit:  # NaN: no estimate
        return f"the timestep {h:.3g} s (no stable estimate for this membrane)"
    if implicit:
        return (f"the implicit step at timestep {h:.3g} s, {h / limit:.3g} x the explicit stable estimate "
                f"{limit:.3g} s (backward Euler of MSMTN's non-convex energy holds to ~10 x)")  # fmt: skip
    if h > limit:
        return (f"the timestep {h:.3g} s exceeds the stable estimate {limit:.3g} s ({h / limit:.3g} x, "
                "msmtn_mj.runtime.stability.stable_timestep_for_model): reduce it")  # fmt: skip
    return f"not the timestep ({h:.3g} s is within the stable estimate {limit:.3g} s)"


def contact_cause(ncon: int, time: float) -> str:
    """The likely cause's words on ``ncon`` contacts at ``time``."""
    return f"{ncon} contacts on the membrane at t = {time:.6g} s (contact too stiff for the timestep: solref, margin)"


def stretch_detail(value: float, limit: float) -> str:
    """What a stretched triangle's error says about its largest edge stretch ``value``."""
    return (f"an edge is at {value:.4g} x its rest length, at or over the model's limit {limit:g} x (twice the "
            "strain range it is made for)")  # fmt: skip


def start_hash(qpos) -> float:
    """The fingerprint of a start state, ``sum_i (i + 1) qpos[i]`` summed in order (the native callback's too).

    Args:
        qpos: ``(nq,) float`` the positions an ``mjData`` (re)started from.
    """
    total = 0.0
    for i, q in enumerate(np.asarray(qpos, dtype=np.float64).tolist()):
        total += (i + 1) * q
    return total


def rollout_member(model, initial_state, start_time: float, start: float) -> int | None:
    """The row of ``initial_state`` a failed ``mjData`` started from: its time and :func:`start_hash` equal.

    Args:
        model: the ``mujoco.MjModel``.
        initial_state: ``(nbatch, nstate) float`` the ``initial_state`` given to ``mujoco.rollout``
            (``mjSTATE_FULLPHYSICS``, its default).
        start_time: the failed ``mjData``'s start time, s.
        start: its :func:`start_hash`.

    Returns:
        The batch index, ``None`` if no row matches.

    Raises:
        ValueError: ``initial_state`` of the wrong shape.
    """
    import mujoco

    states = np.atleast_2d(np.asarray(initial_state, dtype=np.float64))
    spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    size = mujoco.mj_stateSize(model, spec)
    if states.ndim != 2 or states.shape[1] != size:
        raise ValueError(f"initial_state must have shape (nbatch, {size}) (mjSTATE_FULLPHYSICS), got {states.shape}")
    scratch = mujoco.MjData(model)
    for i, row in enumerate(states):
        mujoco.mj_setState(model, scratch, row, spec)
        if scratch.time == start_time and start_hash(scratch.qpos) == start:
            return i
    return None
