"""A native MuJoCo passive callback (numba ``cfunc``) that adds membrane forces without Python per step.

:func:`install_native` binds the membranes and returns the :class:`~msmtn_mj.runtime.native.forces.NativeForces`
context. The parts: the cfunc's body (:mod:`msmtn_mj.runtime.native.passive`), the one cfunc and its registry of
installed contexts (:mod:`msmtn_mj.runtime.native.registry`), the context (:mod:`msmtn_mj.runtime.native.forces`), the
records it packs (:mod:`msmtn_mj.runtime.native.packing`) and what it reports (:mod:`msmtn_mj.runtime.native.report`);
the guard's checks are in :mod:`msmtn_mj.runtime.native.guard`, the LLVM intrinsics in
:mod:`msmtn_mj.runtime.native.intrinsics`, the membrane bindings in :mod:`msmtn_mj.runtime.native.binding`. The names
below are importable from here as before.
"""

from __future__ import annotations

import mujoco

from msmtn_mj.runtime.native.abi import mjdata_offsets
from msmtn_mj.runtime.native.binding import Binding, binding_from_membrane
from msmtn_mj.runtime.native.forces import CALLBACK_TOL, MAX_DATA, PRESSURE_CELLS, NativeForces
from msmtn_mj.runtime.native.guard import EXPLODE_DIAMETERS, REASONS
from msmtn_mj.runtime.native.passive import STATS, dispatch, passive
from msmtn_mj.runtime.native.registry import SYMBOL, installed_contexts, make_callback

__all__ = [
    "CALLBACK_TOL", "EXPLODE_DIAMETERS", "MAX_DATA", "PRESSURE_CELLS", "REASONS", "STATS", "SYMBOL", "Binding",
    "NativeForces", "binding_from_membrane", "dispatch", "install_native", "installed_contexts", "make_callback",
    "mjdata_offsets", "passive", "set_pressure",
]  # fmt: skip


def set_pressure(forces: NativeForces, name: str, pressure: float) -> None:
    """:meth:`NativeForces.set_pressure`: membrane ``name``'s pressure, read by the callback on every call."""
    forces.set_pressure(name, pressure)


def install_native(model: mujoco.MjModel, membranes, *, implicit: bool = False, implicit_options=None,
                   **options) -> NativeForces:  # fmt: skip
    """The :class:`NativeForces` context adding the membranes' forces natively while it is entered.

    Args:
        model: the compiled model.
        membranes: :class:`msmtn_mj.runtime.membrane.Membrane` handles (one, a list, or the dict of
            :func:`msmtn_mj.runtime.membrane.membranes_from_model`) or :class:`Binding` s. ``"mujoco-flex"``
            membranes get their pressure and explicit damping; MuJoCo computes their elasticity.
        implicit: backward Euler of the spring models' elastic forces and mass damping
            (:mod:`msmtn_mj.runtime.native.implicit`), so stiff membranes run at large timesteps; Euler or implicitfast
            only. Other forces (pressure, gravity, contact) stay explicit; Kelvin–Voigt damping is refused.
        implicit_options: ``{"alpha": ..., "rtol": ..., "max_newton": ..., "solver": ..., "max_rows": ...,
            "cg_max": ...}`` of :class:`~msmtn_mj.runtime.native.implicit.NativeImplicitStep` (``alpha`` defaults to
            the membrane's mass damping).
        **options: ``steps``, ``tol``, ``max_iter``, ``max_data``, ``guard`` (or ``checks``), ``check_timestep`` of
            :class:`NativeForces` (its guard, the autoreset it disables and the timestep warning).

    Raises:
        ValueError: membranes built for another ``MjModel``, a membrane given twice, or (on entering) membranes
            another entered context runs already.
    """
    if isinstance(membranes, dict):
        membranes = list(membranes.values())
    elif not isinstance(membranes, (list, tuple)):
        membranes = [membranes]
    extra = dict(implicit_options or {}) if implicit else {}
    bindings = [m if isinstance(m, Binding) else binding_from_membrane(model, m, implicit=implicit, **extra)
                for m in membranes]  # fmt: skip
    return NativeForces(model, bindings, **options)
