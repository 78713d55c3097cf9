"""The likely cause of a divergence, in the words both guards' errors quote.

Composed from the policy's phrases (:mod:`msmtn_mj.runtime.policy`) and the membrane's state; the Python callback
(:func:`msmtn_mj.runtime.python.callback.likely_cause`) and the native one
(:meth:`msmtn_mj.runtime.native.NativeForces.check`) both call :func:`likely_cause`.
"""

from __future__ import annotations

import math

import numpy as np

from msmtn_mj.runtime.divergence import triangle_strain
from msmtn_mj.runtime.policy import contact_cause, timestep_cause

#: The likely cause names strain from this largest principal Green strain on (50 %: no membrane load of a stable
#: run goes there; a 100 % pre-stretch, a vertex pushed through or a crushed triangle, 0.5, do).
CAUSE_STRAIN = 0.5
#: ... and pressure above this multiple of ``lambda_max(D) t / sqrt(A)`` (the pressure that strains the whole
#: membrane by order one).
CAUSE_PRESSURE = 1.0


def likely_cause(model, membrane, x=None, data=None, *, implicit: bool = False) -> str:
    """The likely cause of a divergence of ``membrane``, in words: what both guards' errors quote.

    Names, where they apply: the timestep against the membrane's stable estimate
    (:func:`msmtn_mj.runtime.stability.stable_timestep_for_model`; for an implicit step, how far past it), a
    largest Green strain above :data:`CAUSE_STRAIN` in ``x`` (a stretched or crushed start, a large load, a vertex
    pushed through), a pressure above :data:`CAUSE_PRESSURE` times the membrane's stiffness scale, and contacts on
    its flex in ``data``; else the timestep is said not to be it.

    Args:
        model: the compiled ``mujoco.MjModel``.
        membrane: its runtime handle (:class:`msmtn_mj.runtime.membrane.Membrane`: ``name``, ``mesh``, ``material``,
            ``pressure``, ``record.flex``; the estimate is cached on it).
        x: ``(n, 3) float`` positions in the membrane frame (the last healthy ones), or ``None``.
        data: the ``mujoco.MjData`` (for contacts), or ``None``.
        implicit: the membrane runs an implicit step (the explicit limit does not bind).
    """
    import mujoco

    parts = []
    dt = float(model.opt.timestep)
    limit = getattr(membrane, "_dt_limit", None)
    if limit is None:
        from msmtn_mj.runtime.stability import stable_timestep_for_model

        try:
            limit = float(stable_timestep_for_model(model, [membrane])[membrane.name].dt_limit)
        except (ValueError, NotImplementedError, RuntimeError, ArithmeticError, KeyError, np.linalg.LinAlgError):
            limit = math.nan  # no tangent, or no estimate: nothing to compare with
        membrane._dt_limit = limit
    if implicit or (math.isfinite(limit) and dt > limit):
        parts.append(timestep_cause(dt, limit, implicit=implicit))
    if x is not None and np.all(np.isfinite(x)):
        strain = triangle_strain(membrane.mesh, x)
        worst = int(np.argmax(strain))
        if strain[worst] >= CAUSE_STRAIN:
            parts.append(f"a Green strain of {strain[worst]:.3g} at triangle {worst} (a stretched or crushed start, a "
                         "large load or a vertex pushed through)")  # fmt: skip
    if membrane.pressure != 0.0:
        area = float(np.abs(membrane.mesh.areas()).sum())
        stiffness = float(np.linalg.eigvalsh(membrane.material.D)[-1]) * membrane.material.thickness
        load = abs(membrane.pressure) * math.sqrt(area) / stiffness
        if load > CAUSE_PRESSURE:
            parts.append(f"the pressure {membrane.pressure:.3g} Pa, {load:.3g} x the membrane's stiffness scale")
    flex = getattr(getattr(membrane, "record", None), "flex", None)
    if data is not None and flex:
        fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, flex)
        ncon = int(np.sum(np.any(data.contact.flex[: data.ncon] == fid, axis=1))) if fid >= 0 else 0
        if ncon:
            parts.append(contact_cause(ncon, float(data.time)))
    if not parts:
        parts.append(timestep_cause(dt, limit, implicit=False))
    return "; ".join(parts)
