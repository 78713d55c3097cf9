"""The :class:`NativeForces` context: it installs the native passive callback for a set of membrane bindings.

It packs their records (:mod:`msmtn_mj.runtime.native.packing`), registers them with the process's one cfunc
(:mod:`msmtn_mj.runtime.native.registry`) and reports what the guard recorded (:mod:`msmtn_mj.runtime.native.report`).
"""

from __future__ import annotations

import ctypes
import time

import mujoco
import numpy as np

from msmtn_mj import validation
from msmtn_mj.runtime import host_settings
from msmtn_mj.runtime.contact_coupling import check_contact_coupling
from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import volume as nvol
from msmtn_mj.runtime.native.abi import free_blocks
from msmtn_mj.runtime.native.binding import Binding, _finite
from msmtn_mj.runtime.native.layout import CTX, FAIL, FAILF, OPT, REG
from msmtn_mj.runtime.native.packing import ContextPacking
from msmtn_mj.runtime.native.passive import _IMPLICIT_INTEGRATORS
from msmtn_mj.runtime.native.registry import (
    _REGISTRY,
    _STATE,
    _sync_registry,
    make_callback,
)
from msmtn_mj.runtime.native.report import FailureReports

#: Relative slave residual above which the callback re-solves a slave after its Newton steps. One step from
#: the previous call's solution leaves about (strain change per call)^2.
CALLBACK_TOL = 1e-9
#: Most MjData with their own warm start and implicit history per installed callback (more run cold: correct but
#: slower, and an implicit step then loses the history that corrects its lagged forces, which check() warns of).
#: A slot costs 3 words until its MjData first calls (its block is allocated then).
MAX_DATA = 1024
#: Attribute of a :class:`msmtn_mj.runtime.membrane.Membrane` handle while native contexts run it: a list of ``(1,)``
#: float64 arrays (one per context, the cell its callback reads) that the handle's ``pressure`` setter writes,
#: ``for cell in getattr(self, PRESSURE_CELLS, ()): cell[0] = value``, as :class:`msmtn_mj.runtime.membrane.Membrane`
#: does; a handle whose setter does not is refused at install (its pressure changes would not reach the cfunc).
PRESSURE_CELLS = "pressure_cells"


def _setter_writes_cells(mem) -> bool:
    """Whether ``mem.pressure = value`` writes :data:`PRESSURE_CELLS` (probed by writing its own value)."""
    probe = np.full(1, np.nan)
    cells = mem.__dict__.setdefault(PRESSURE_CELLS, [])
    cells.append(probe)
    try:
        mem.pressure = mem.pressure
    finally:
        cells[:] = [c for c in cells if c is not probe]
    return probe[0] == mem.pressure


class NativeForces(ContextPacking, FailureReports):
    """Context manager installing the native passive callback for ``bindings`` on ``model``.

    Contexts (for one model or several) can be nested; each one's membranes are added on its model. Enter
    and leave them from one thread, while no step is running. They may be left in any order: each one leaving
    takes only its own membranes out, and the last one out restores the callback installed before the first.
    Entering the same membranes twice (the same handles, or membranes sharing vertex joints or a name on one
    model), entering an entered context again or leaving one that is not entered raises ``ValueError``.

    **Guard.** With ``guard`` (the default; ``checks`` is its older name) the callback checks every membrane on
    every call (cost: see
    ``benchmarks/native_speed.py --checks``), with the policy's limits (:mod:`msmtn_mj.runtime.policy`):
    non-finite coordinates or a vertex deformed by more than :data:`EXPLODE_DIAMETERS` mesh diameters about the
    membrane's centroid, collapsed triangles (area below
    :data:`msmtn_mj.runtime.divergence.COLLAPSED_AREA_RATIO` of the rest area), edges stretched to the model's
    :func:`~msmtn_mj.runtime.policy.max_edge_stretch` times their rest length, non-finite forces, slaves that
    cannot be placed (the
    kernel's failed count, residual above ``SLAVE_ACCEPT_TOL``) and implicit steps that start where the potential
    cannot be evaluated. The first offence is recorded (first wins, also across ``mujoco.rollout`` threads); the
    membrane then adds nothing on that ``mjData`` (what it added in that call is undone) until it restarts cold
    (a new ``mjData`` or ``d.time`` going backwards). :meth:`check` raises it as a
    :class:`~msmtn_mj.runtime.divergence.DivergenceError`, and so does leaving the ``with`` block without another
    exception.

    **Autoreset.** While a guarded context is entered, MuJoCo's automatic reset is disabled on its model
    (``mjDSBL_AUTORESET`` set in ``model.opt.disableflags``; restored when the last context on that model
    leaves), so that a blow-up leaves non-finite positions for the guard to see instead of a silent reset to
    ``qpos0``; without the guard the user's setting stands (the rule of :mod:`msmtn_mj.runtime.policy`, the
    Python backend's too). :meth:`check` with ``data`` also reports MuJoCo's own instability warnings.

    The pressures are read by the callback on every call, from an array this object owns: set them with
    :meth:`set_pressure`, or on a bound handle (``membrane.pressure = p``), while running.

    Args:
        model: the compiled model (the callback ignores other models).
        bindings: :class:`Binding` s of its membranes.
        steps: Newton steps per slave and call from the warm start.
        tol: relative residual above which a slave is then solved to ``tol``.
        max_iter: step limit of that solve.
        max_data: slots for per-``mjData`` warm starts.
        guard: run the guard's checks and hold autoreset off (off: to measure what the checks cost, or where
            MuJoCo's reset is wanted).
        checks: ``guard``'s older name; giving both with different values is a ``TypeError``.
        check_timestep: on entering, warn about explicit membranes whose stable timestep the model's exceeds,
            as the Python backend does (:func:`msmtn_mj.runtime.stability.check_timestep`).
    """

    #: Which backend of :func:`msmtn_mj.install` this is.
    backend, backend_reason = "native", "install_native"

    def __init__(self, model, bindings, *, steps=1, tol=CALLBACK_TOL, max_iter=50, max_data=MAX_DATA, guard=None,
                 checks=None, check_timestep=True):  # fmt: skip
        validation.instance_of("model", model, mujoco.MjModel, "compiled mujoco.MjModel")
        if guard is not None and checks is not None and bool(guard) != bool(checks):
            raise TypeError(f"guard= and checks= are one switch (checks is its older name), got {guard} and {checks}")
        self.model, self.bindings = model, list(bindings)
        self.checks = bool(next((v for v in (guard, checks) if v is not None), True))
        self.check_timestep = bool(check_timestep)
        self._holds_autoreset = False  # set on entering
        for i, b in enumerate(self.bindings):
            if not isinstance(b, Binding):
                raise ValueError(f"bindings must be Binding objects, got {type(b).__name__}")
            if b.model_address is not None and b.model_address != model._address:
                raise ValueError(f"binding {b.name!r} was made for another MjModel, not the model given")
            for other in self.bindings[:i]:
                if _overlap(b, other):
                    raise ValueError(f"membrane {b.name!r} is given twice (or shares vertex joints with "
                                     f"{other.name!r})")  # fmt: skip
            used = np.concatenate([b.qadr[b.qadr >= 0] + c for c in range(3)])
            dofs = np.concatenate([b.dofadr[b.dofadr >= 0] + c for c in range(3)])
            if used.size and (used.max() >= model.nq or dofs.max() >= model.nv):
                raise ValueError(f"binding addresses out of range for nq={model.nq}, nv={model.nv}")
            if b.implicit is not None and model.opt.integrator not in _IMPLICIT_INTEGRATORS:
                bad = mujoco.mjtIntegrator(model.opt.integrator).name
                raise ValueError(f"binding {b.name!r}: implicit membranes need the Euler or implicitfast integrator, "
                                 f"model uses {bad}")  # fmt: skip
            if b.parent >= model.nbody:
                raise ValueError(f"binding {b.name!r}: parent body {b.parent} out of range for nbody={model.nbody}")
        if int(steps) < 0 or int(max_iter) < 1 or not float(tol) >= 0.0 or int(max_data) < 0:
            raise ValueError(
                f"need steps >= 0, max_iter >= 1, tol >= 0, max_data >= 0; got {steps}, {max_iter}, {tol}, {max_data}"
            )
        self.steps, self.tol, self.max_iter, self.max_data = int(steps), float(tol), int(max_iter), int(max_data)
        self._pressure = np.array([b.pressure for b in self.bindings], dtype=np.float64)
        self._laws = np.zeros(len(self.bindings), dtype=np.int64)  # volume-law cell addresses (runtime.native.volume)
        self._fail = np.zeros(FAIL.size, dtype=np.int64)
        self._failf = np.zeros(FAILF.size)
        self._installed = False
        self._asleep = {}  # tree id -> sleep policy before entering (host_settings.keep_awake)
        self._warned_no_slot = False
        self._watches = {}  # MjData address -> StateWatch of check(data)

    def _host_kinds(self) -> dict:
        """What :mod:`msmtn_mj.runtime.host_settings` checks of these membranes."""
        imp = [b for b in self.bindings if b.implicit is not None]
        return {"flex": [b.name for b in self.bindings if b.kind == nk.KIND_NONE],
                "implicit_damped": [b.name for b in imp if float(b.implicit.opts[OPT.alpha]) > 0.0],
                "implicit": bool(imp)}  # fmt: skip

    def _replaced(self) -> bool:
        """Whether the passive callback was replaced by one that does not chain this context's cfunc."""
        ours = make_callback().ctypes
        return not host_settings.chain_holds(mujoco.get_mjcb_passive(), lambda node: node is ours)

    def set_pressure(self, name: str, pressure: float) -> None:
        """Set membrane ``name``'s follower pressure, read by the callback from its next call on.

        A bound handle's ``pressure`` is set too, so both stay equal.

        Raises:
            ValueError: no bound membrane ``name`` (or several), or ``pressure`` not finite.
        """
        index = [i for i, b in enumerate(self.bindings) if b.name == name]
        if len(index) != 1:
            raise ValueError(f"need one bound membrane {name!r}, have {[b.name for b in self.bindings]}")
        value, mem = _finite("pressure", pressure), self.bindings[index[0]].membrane
        if mem is not None:
            mem.pressure = value
        self._pressure[index[0]] = value

    def pressures(self) -> dict[str, float]:
        """``{name: pressure}`` the callback reads now."""
        return {b.name: float(p) for b, p in zip(self.bindings, self._pressure)}

    def _refuse_unwired(self) -> None:
        """Refuse a handle whose ``pressure`` setter does not write :data:`PRESSURE_CELLS` (``ValueError``)."""
        for b in self.bindings:
            mem = b.membrane
            if mem is not None and isinstance(getattr(type(mem), "pressure", None), property):
                if not _setter_writes_cells(mem):
                    raise ValueError(
                        f"membrane {b.name!r}: the pressure setter of its handle class {type(mem).__name__} does not "
                        f"write {PRESSURE_CELLS!r}, so pressure changes would not reach the native callback; keep "
                        "msmtn_mj.runtime.membrane.Membrane's setter (call it from an override)"
                    )

    def _attach(self) -> None:
        """Take the bound handles' pressures and give their setters this context's cells to write."""
        for i, b in enumerate(self.bindings):
            mem = b.membrane
            if mem is None:
                continue
            self._pressure[i] = mem.pressure
            mem._dt_limit = None  # the likely cause's estimate, for this model's settings now
            mem.__dict__.setdefault(PRESSURE_CELLS, []).append(self._pressure[i : i + 1])
            nvol.attach(self._laws, i, mem)

    def _detach(self) -> None:
        for b in self.bindings:
            cells = b.membrane.__dict__.get(PRESSURE_CELLS, []) if b.membrane is not None else []
            cells[:] = [c for c in cells if c.base is not self._pressure]
            nvol.detach(self._laws, b.membrane)

    def __enter__(self) -> "NativeForces":
        if self._installed:
            raise ValueError("this NativeForces is already installed")
        host_settings.refuse(self.model, **self._host_kinds(),
                    damped=[b.name for b in self.bindings if _damped(b)],
                    elastic=[b.name for b in self.bindings if b.kind != nk.KIND_NONE])  # fmt: skip
        if len(_STATE["contexts"]) >= REG.size - REG.ctx:
            raise ValueError(f"at most {REG.size - REG.ctx} native contexts can be installed at once")
        self._refuse_installed()
        if self.check_timestep:
            for b in self.bindings:
                if b.membrane is not None:
                    check_contact_coupling(self.model, [b.membrane], implicit=b.implicit is not None)
            handles = [b.membrane for b in self.bindings if b.membrane is not None and b.implicit is None]
            if handles:
                from msmtn_mj.runtime.stability import check_timestep

                check_timestep(self.model, handles)
        self._refuse_unwired()
        nvol.check(self.bindings, self.model.opt.timestep)  # the volume laws, before anything is installed
        self._context()
        self._warned_no_slot, self._watches, self._host_seen = False, {}, None
        t0 = time.perf_counter()
        callback = make_callback()
        nk.COMPILE_SECONDS.setdefault("callback", time.perf_counter() - t0)
        current = mujoco.get_mjcb_passive()
        if current is not callback.ctypes:
            if current is not None and not isinstance(current, ctypes._CFuncPtr):
                raise ValueError(
                    "a Python passive callback is installed: a native callback cannot call it without the GIL; "
                    "install the native one first (a Python callback can chain a native one)"
                )
            if _STATE["contexts"]:
                raise ValueError("the passive callback was replaced while native membranes are installed")
            _STATE["previous"] = current
            _REGISTRY[REG.prev] = 0 if current is None else ctypes.cast(current, ctypes.c_void_p).value
        self._attach()
        self._holds_autoreset = self.checks  # only a guarded context holds it off, as in the Python backend
        if self._holds_autoreset:
            host_settings.hold_autoreset_off(self.model)
        bodies = [self.model.dof_bodyid[b.dofadr[b.dofadr >= 0]] for b in self.bindings]
        self._asleep = host_settings.keep_awake(self.model, np.concatenate(bodies or [np.zeros(0, dtype=int)]))
        _STATE["contexts"].append(self)
        _sync_registry()
        if current is not callback.ctypes:
            mujoco.set_mjcb_passive(callback.ctypes)
        self._installed = True
        return self

    def _refuse_installed(self) -> None:
        """Refuse membranes an installed context already runs on this model (their forces would count twice)."""
        for ctx in _STATE["contexts"]:
            if ctx.model._address != self.model._address:
                continue
            for b in self.bindings:
                for other in ctx.bindings:
                    if _overlap(b, other):
                        raise ValueError(
                            f"membrane {b.name!r} is already installed on this model by another NativeForces "
                            f"(as {other.name!r}): its forces would be added twice; leave that context first"
                        )

    def __exit__(self, exc_type=None, exc=None, tb=None) -> None:
        """Remove this context, in any order; the last one out restores the callback installed before the first.

        Then, when the block ended without an exception, raise the guard's first offence (:meth:`check`).

        Raises:
            ValueError: the context is not entered (left twice, or never entered).
            msmtn_mj.runtime.divergence.DivergenceError: the callback recorded an offence.
        """
        if not self._installed or self not in _STATE["contexts"]:
            raise ValueError("this NativeForces is not installed: it was left already (or never entered)")
        self._warn_no_slot()
        late = None  # what a change of MuJoCo's settings or callback since entering broke
        if self._replaced():
            late = host_settings.CallbackReplacedError(
                host_settings.replaced_message(mujoco.get_mjcb_passive(), "native membranes")
            )
        else:
            try:
                host_settings.check(self.model, **self._host_kinds(), autoreset_off=self._holds_autoreset)
            except host_settings.HostSettingError as err:
                late = err
        self._ctx[CTX.enabled] = 0
        _STATE["contexts"].remove(self)
        _sync_registry()
        self._detach()
        free_blocks(self._slotmem)
        self._slotmem[:] = 0
        self._installed = False
        if self._holds_autoreset:
            host_settings.release_autoreset(self.model)
        host_settings.restore_sleep(self.model, self._asleep)
        if not _STATE["contexts"] and mujoco.get_mjcb_passive() is make_callback().ctypes:
            mujoco.set_mjcb_passive(_STATE["previous"])
            _STATE["previous"] = None
            _REGISTRY[REG.prev] = 0
        elif not _STATE["contexts"] and isinstance(late, host_settings.CallbackReplacedError):  # the other one stays
            _STATE["previous"] = None
            _REGISTRY[REG.prev] = 0
        # Else a callback installed over ours may still chain it: it stays valid, chaining the previous one.
        if exc_type is None:
            self.check()
            if late is not None:
                raise late
        elif isinstance(exc, mujoco.FatalError) and self.failure() is not None:  # MuJoCo failed after divergence
            try:
                self.check()
            except DivergenceError as err:
                raise err from exc


def _damped(b: Binding) -> bool:
    """Whether ``b``'s membrane is damped (Kelvin--Voigt, or mass damping: the callback's or MuJoCo's joints')."""
    mem = b.membrane
    return b.beta > 0.0 or b.mass_damping is not None or (mem is not None and mem.damping.mass > 0.0)


def _overlap(a: Binding, b: Binding) -> bool:
    """Whether two bindings (on one model) are the same membrane: the same handle, name or a shared vertex joint."""
    if a is b or (a.membrane is not None and a.membrane is b.membrane) or (a.name and a.name == b.name):
        return True
    return bool(np.intersect1d(a.qadr[a.qadr >= 0], b.qadr[b.qadr >= 0]).size)
