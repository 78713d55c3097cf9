"""Native spring-model forces: numba kernels (:class:`NativeModel`) and a native MuJoCo passive callback.

:class:`NativeModel` packs a :class:`~msmtn_mj.elastic.forces.SpringModel` into per-triangle arrays for the kernels
of :mod:`msmtn_mj.runtime.native.kernels`; with the defaults (``steps=0``, the reference tolerance) its forces and
energy are those of the reference. :func:`install_native` installs :mod:`msmtn_mj.runtime.native.registry`'s
cfunc, which computes the membranes' forces inside ``mj_step`` with no Python and no GIL, also from the
threads of ``mujoco.rollout``: the elastic forces, the follower pressure (settable while running,
:func:`set_pressure`), Kelvin–Voigt strain damping and the explicit mass damping of membranes with a flex.
In the callback each slave takes ``steps`` Newton steps per call from its warm start (per ``mjData``);
slaves whose residual is then above ``tol`` are solved to ``tol``. The callback guards every membrane on every
call (non-finite or exploding positions, collapsed or over-stretched triangles, non-finite forces, failed slave
placements, failed implicit steps) and records the first offence; :meth:`NativeForces.check` raises it as a
:class:`~msmtn_mj.runtime.divergence.DivergenceError`, as does leaving the context. While installed, MuJoCo's automatic
reset is off on the model, so that a blow-up cannot be hidden by a reset to ``qpos0``.

Nothing compiles at import: kernels compile (or load from numba's cache) on first use, the callback when
installed; :func:`compile_seconds` reports the time spent.
"""

from __future__ import annotations

from msmtn_mj.runtime.native.callback import (
    CALLBACK_TOL,
    PRESSURE_CELLS,
    Binding,
    NativeForces,
    binding_from_membrane,
    install_native,
    mjdata_offsets,
    set_pressure,
)
from msmtn_mj.runtime.native.model import NativeModel, _compile_kernels, compile_seconds  # noqa: F401

__all__ = [
    "CALLBACK_TOL", "PRESSURE_CELLS", "Binding", "NativeForces", "NativeModel", "binding_from_membrane",
    "compile_seconds", "install_native", "mjdata_offsets", "set_pressure",
]  # fmt: skip
