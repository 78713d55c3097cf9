"""The runtime's one entry: :func:`install` puts membrane forces into ``qfrc_passive`` through one of two backends.

- ``"native"``: :class:`msmtn_mj.runtime.native.callback.NativeForces`, the forces compiled with numba and called from
  MuJoCo's C loop (no Python per step): the spring models (``msmtn`` and the others of
  :data:`msmtn_mj.runtime.native.kernels.KINDS`), ``fem-rubber`` and MuJoCo's own ``"mujoco-flex"`` (its pressure and
  damping).
- ``"python"``: :class:`msmtn_mj.runtime.python.callback.MembraneForces`, the reference the native backend is tested
  against; every model, the FEM ones and registered custom models included.
- ``"auto"`` (the default): native where every membrane has a native kernel, Python otherwise.

Both backends read one policy (:mod:`msmtn_mj.runtime.policy`: the guard's limits, the likely cause, MuJoCo's
warnings, autoreset), refuse the same host settings (:mod:`msmtn_mj.runtime.host_settings`) and raise the same
errors; ``forces.backend`` says which one runs and ``forces.backend_reason`` why.
"""

from __future__ import annotations

import mujoco

from msmtn_mj import validation
from msmtn_mj.runtime.membrane import Membrane, _as_list
from msmtn_mj.runtime.python.callback import MembraneForces

#: The values of ``install(..., backend=)``.
BACKENDS = ("auto", "native", "python")


def choose_backend(model: mujoco.MjModel, membranes, backend: str = "auto", implicit: bool = False,
                   implicit_options: dict | None = None) -> tuple[str, list | None, str | None]:  # fmt: skip
    """``(backend, bindings, why)``: the backend that runs ``membranes``, packed once for the native one.

    ``"auto"`` takes the native backend where every membrane packs
    (:func:`msmtn_mj.runtime.native.binding_from_membrane` refuses what the native callback lacks: elastic models
    without a native kernel, slide joints off the membrane axes, and with ``implicit`` the implicit step's own refusals)
    and no Python passive callback is installed (only the Python backend can chain one); else the Python one, ``why``
    saying why. ``"native"`` raises the packing's ``ValueError``. ``bindings`` is ``None`` where the native backend
    packs them itself (or none run).
    """
    mems = _as_list(membranes)
    if backend == "python":
        return "python", None, None
    if not all(isinstance(m, Membrane) for m in mems):  # bindings packed already: the native backend's
        return "native", None, None
    if backend == "auto" and _python_callback_installed():
        return "python", None, "a Python passive callback is installed, which only the Python backend can chain"
    # numba: loaded only where the native backend is considered
    from msmtn_mj.runtime.native import binding_from_membrane

    options = dict(implicit_options or {}) if implicit else {}
    try:
        return "native", [binding_from_membrane(model, m, implicit=implicit, **options) for m in mems], None
    except ValueError as exc:
        if backend == "native":
            raise
        return "python", None, str(exc)


def _python_callback_installed() -> bool:
    """Whether MuJoCo's passive callback is a Python callable (the native one cannot call it without the GIL)."""
    import ctypes

    current = mujoco.get_mjcb_passive()
    return current is not None and not isinstance(current, ctypes._CFuncPtr)


def install(
    model: mujoco.MjModel,
    membranes,
    *,
    backend: str = "auto",
    implicit: bool = False,
    guard: bool = True,
    check_timestep: bool = True,
    implicit_options: dict | None = None,
    **native_options,
):
    """The context manager adding ``membranes``' forces to ``model``'s steps while it is entered.

    Args:
        model: the compiled model.
        membranes: a :class:`~msmtn_mj.runtime.membrane.Membrane`, a list of them, or the dict of
            :func:`~msmtn_mj.runtime.membrane.membranes_from_model`.
        backend: ``"auto"``, ``"native"`` or ``"python"`` (module docstring).
        implicit: integrate each membrane's stiffness and mass damping by backward Euler inside the callback, so
            stiff membranes run at the robot's timestep; Euler or implicitfast only. Other forces stay explicit.
        guard: check every call for divergence (non-finite or exploded states, collapsed or over-stretched
            triangles, MuJoCo's warnings of a bad state) and switch MuJoCo's automatic reset off while entered,
            which would otherwise hide a blow-up; a divergence raises
            :class:`~msmtn_mj.runtime.divergence.DivergenceError` from ``check()`` or on leaving.
        check_timestep: warn once per explicit membrane whose stable timestep the model's exceeds.
        implicit_options: the native implicit step's ``alpha``, ``rtol``, ``max_newton``, ``solver``, ``max_rows``.
        **native_options: the native backend's ``steps``, ``tol``, ``max_iter``, ``max_data``
            (:class:`~msmtn_mj.runtime.native.callback.NativeForces`).

    Returns:
        :class:`~msmtn_mj.runtime.python.callback.MembraneForces` or
        :class:`~msmtn_mj.runtime.native.callback.NativeForces`.

    Raises:
        TypeError: ``model`` not a compiled ``MjModel``, or options the chosen backend does not take.
        ValueError: an unknown ``backend``; with ``"native"``, a membrane the native backend cannot run (the
            reason named: :func:`choose_backend`).
    """
    validation.instance_of("model", model, mujoco.MjModel, "compiled mujoco.MjModel")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    mems = _as_list(membranes)
    chosen, bindings, refusal = choose_backend(model, mems, backend, implicit, implicit_options)
    if chosen == "python":
        extra = sorted(native_options) + (["implicit_options"] if implicit_options else [])
        if extra:
            raise TypeError(f"options {extra} are the native backend's; the Python backend runs "
                            f"({refusal or 'backend=python'})")  # fmt: skip
        forces = MembraneForces(model, mems, implicit=implicit, guard=guard, check_timestep=check_timestep)
    else:
        from msmtn_mj.runtime.native.callback import install_native

        forces = install_native(model, bindings or mems, implicit=implicit, implicit_options=implicit_options,
                                guard=guard, check_timestep=check_timestep, **native_options)  # fmt: skip
    forces.backend = chosen
    forces.backend_reason = (
        (refusal or "the native backend runs every membrane") if backend == "auto" else (f"backend={backend!r}")
    )
    return forces
