"""Runtime: the Python passive-force callback that drives the membranes of installed models.

The Python backend of :func:`msmtn_mj.runtime.install.install`: :class:`MembraneForces` (a context manager)
calls, per step, each membrane's
:meth:`~msmtn_mj.runtime.membrane.Membrane.step` (:func:`~msmtn_mj.runtime.membrane.membrane_step`: the handles
and the forces of one membrane live in :mod:`msmtn_mj.runtime.membrane`).

The callback chains whatever passive callback was installed before, ignores models it was not given (keyed
by the ``mjModel`` address), and is removed, restoring the previous one, on leaving the context, also on
error.

**No silent failure.** With ``guard=True`` every membrane (MuJoCo's own ``"mujoco-flex"`` ones too) is checked
on every call (:class:`~msmtn_mj.runtime.divergence.DivergenceGuard`), MuJoCo's automatic reset is switched off on the
model while installed (``mjDSBL_AUTORESET``; it would put a blown-up state back to ``qpos0`` at time 0 and
hide it), and MuJoCo's warnings of a bad state are watched (:class:`~msmtn_mj.runtime.divergence.StateWatch`): each
is a :class:`~msmtn_mj.runtime.divergence.DivergenceError` naming the membrane, time, triangle, vertex and the likely
cause (:func:`likely_cause`). An exception raised in a thread other than the one that entered the context
(``mujoco.rollout``'s pool: there it would end the process) is recorded instead, that data's membranes stop
acting, and it is raised in the entering thread at the next opportunity: its next call, :meth:`MembraneForces.check`
or leaving the context.
"""

from __future__ import annotations

import ctypes
import math
import sys
import threading

import mujoco
import numpy as np

from msmtn_mj import validation
from msmtn_mj.runtime import cause as causes
from msmtn_mj.runtime import host_settings as host
from msmtn_mj.runtime import policy
from msmtn_mj.runtime.contact_coupling import check_contact_coupling
from msmtn_mj.runtime.membrane import Membrane, _as_list
from msmtn_mj.runtime.python.host_forces import HostForces

__all__ = ["CAUSE_PRESSURE", "CAUSE_STRAIN", "MembraneForces", "likely_cause"]

_ACTIVE: set[int] = set()  # addresses of models with an installed MembraneForces

#: The policy's criteria of the likely cause (:func:`msmtn_mj.runtime.cause.likely_cause`).
CAUSE_STRAIN, CAUSE_PRESSURE = causes.CAUSE_STRAIN, causes.CAUSE_PRESSURE


def likely_cause(
    model: mujoco.MjModel,
    membrane: Membrane,
    x: np.ndarray | None = None,
    data: mujoco.MjData | None = None,
    *,
    implicit: bool = False,
) -> str:
    """The likely cause of a divergence of ``membrane``, in words: :func:`msmtn_mj.runtime.cause.likely_cause`."""
    return causes.likely_cause(model, membrane, x, data, implicit=implicit)


def _installed_callback_chain_unlink(context: "MembraneForces") -> None:
    """Take ``context`` out of the chain of passive callbacks, wherever it sits in it (out-of-order exits)."""
    current = mujoco.get_mjcb_passive()
    if current is context:
        mujoco.set_mjcb_passive(context._previous)
        return
    node = current
    while isinstance(node, MembraneForces):
        if node._previous is context:
            node._previous = context._previous  # a later context now chains what this one chained
            return
        node = node._previous
    raise host.CallbackReplacedError(
        f"cannot restore the passive callback: {current!r} replaced it after these membrane forces were "
        "installed and does not chain them; leave contexts in the reverse order of entering them, and install "
        "other libraries' callbacks before entering (these membranes no longer act)"
    )


class MembraneForces:
    """Context manager installing the passive callback that applies ``membranes`` on ``model``.

    Contexts for different models nest (each chains the previous callback); leave them in reverse order. One
    left out of order is taken out of the chain where it sits, so every other context keeps acting.

    Args:
        model: the compiled model the membranes belong to.
        membranes: a :class:`Membrane`, a list of them, or the dict of :func:`membranes_from_model`.
        implicit: backward Euler of each membrane's stiffness and mass damping inside the callback
            (:class:`msmtn_mj.runtime.python.implicit.ImplicitStep`); Euler or implicitfast only.
        guard: divergence checks (module docstring); also switches MuJoCo's automatic reset off while installed.
        check_timestep: warn once per membrane whose stable timestep the model's exceeds
            (:func:`msmtn_mj.runtime.stability.check_timestep`); the model is never changed.
    """

    #: Which backend of :func:`msmtn_mj.install` this is.
    backend, backend_reason = "python", "MembraneForces"

    def __init__(
        self,
        model: mujoco.MjModel,
        membranes,
        *,
        implicit: bool = False,
        guard: bool = True,
        check_timestep: bool = True,
    ):
        validation.instance_of("model", model, mujoco.MjModel, "compiled mujoco.MjModel")
        self.model = model
        self.membranes = _as_list(membranes)
        self.implicit, self.guard, self.check_timestep = bool(implicit), bool(guard), bool(check_timestep)
        for mem in self.membranes:
            if not isinstance(mem, Membrane):
                raise ValueError(f"membranes must be Membrane handles, got {type(mem).__name__}")
            if mem.model_address != model._address:
                raise ValueError(f"membrane {mem.name!r} was built for another MjModel")
            mem.elastic  # build the elastic models now, not inside the first step
        self._address = model._address
        self._previous = None
        self._installed = False
        self._thread = None  # the thread that entered: the only one where an exception may leave the callback
        self._failure = None  # the first exception raised in another thread (mujoco.rollout's)
        self._failed = set()  # addresses of the MjData whose membranes failed there (they stop acting)
        self._watches = {}  # MjData address -> StateWatch
        self._starts = {}  # MjData address -> [start time, policy.start_hash of its qpos, last time]
        self._host_seen = None  # (disableflags, integrator) at the last host check
        self._asleep = {}  # tree id -> sleep policy before entering (host.keep_awake)

    def __enter__(self) -> "MembraneForces":
        if self._installed or self._address in _ACTIVE:
            raise ValueError("membrane forces are already installed for this model")
        _refuse_natively_installed(self.model, self.membranes)
        host.refuse(self.model, **self._host_kinds(), damped=[m.name for m in self.membranes if _damped(m)],
                    elastic=[m.name for m in self.membranes if not m.mujoco_flex])  # fmt: skip
        dt = float(self.model.opt.timestep)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"the model's timestep must be a finite number > 0, got {dt!r}")
        self._attach()
        self._previous = mujoco.get_mjcb_passive()
        self._failure, self._failed, self._watches = None, set(), {}
        self._thread = threading.get_ident()
        if self.guard:  # MuJoCo's automatic reset would hide a blow-up: off while guarded (one hold per model)
            host.hold_autoreset_off(self.model)
        self._host_seen = None
        self._asleep = host.keep_awake(self.model, np.concatenate([m.plan.body for m in self.membranes] or [[]]))
        mujoco.set_mjcb_passive(self)
        _ACTIVE.add(self._address)
        self._installed = True
        return self

    def _host_kinds(self) -> dict:
        """What :mod:`msmtn_mj.runtime.host_settings` checks of these membranes."""
        damped = [m.name for m in self.membranes
                  if self.implicit and not m.mujoco_flex and m.plan.explicit_mass_damping > 0]  # fmt: skip
        return {"flex": [m.name for m in self.membranes if m.mujoco_flex], "implicit_damped": damped,
                "implicit": self.implicit}  # fmt: skip

    def _check_host(self) -> None:
        """Raise what a MuJoCo setting or callback changed since install broke (module host_settings)."""
        if not host.chain_holds(mujoco.get_mjcb_passive(), lambda node: node is self):
            raise host.CallbackReplacedError(host.replaced_message(mujoco.get_mjcb_passive(), "membrane forces"))
        seen = (int(self.model.opt.disableflags), int(self.model.opt.integrator))
        if seen != self._host_seen:  # the settings changed since the last look (check() runs after every step)
            host.check(self.model, **self._host_kinds(), autoreset_off=self.guard)
            self._host_seen = seen

    def _attach(self) -> None:
        """Give every membrane its guard and implicit step; check the timestep (warns, never changes it)."""
        from msmtn_mj.runtime.divergence import DivergenceGuard
        from msmtn_mj.runtime.python.implicit import ImplicitStep, refuse_unsupported

        if self.implicit:
            bad = mujoco.mjtIntegrator(self.model.opt.integrator).name
            allowed = (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
            if self.model.opt.integrator not in allowed:
                raise ValueError(f"implicit membranes need the Euler or implicitfast integrator, model uses {bad}")
            for mem in self.membranes:
                refuse_unsupported(self.model, mem)
        for mem in self.membranes:
            mem.guard = None
            if self.guard:
                stretch = policy.max_edge_stretch(mem.record.model in policy.FINITE_STRAIN_MODELS)
                mem.guard = DivergenceGuard(mem.name, mem.mesh, material=mem.material, max_stretch=stretch)
                mem.guard.explain = self._explainer(mem)
            mem._calls, mem._dt_limit = 0, None
            mem.attach_volume_control(self.model.opt.timestep, self.implicit and not mem.mujoco_flex)
            mem.implicit = None
            if self.implicit and not mem.mujoco_flex:
                masses = np.zeros(mem.mesh.n_vertices)
                masses[mem.plan.free] = mem.plan.mass
                alpha = mem.plan.explicit_mass_damping
                mem.implicit = ImplicitStep(mem.elastic, masses, mem.plan.free, alpha=alpha)
                key = (id(mem.elastic), float(alpha))
                if getattr(mem, "_implicit_key", None) != key:  # the same step: each MjData keeps its history
                    mem._implicit_steps, mem._implicit_key = {}, key  # across re-entry (a Gym env's step)
        if self.check_timestep:
            check_contact_coupling(self.model, self.membranes, implicit=self.implicit)
        if self.check_timestep and not self.implicit:
            from msmtn_mj.runtime.stability import check_timestep

            for name, est in check_timestep(self.model, self.membranes).items():
                for mem in self.membranes:
                    if mem.name == name:
                        mem._dt_limit = float(est.dt_limit)

    def _explainer(self, mem: Membrane):
        return lambda x: likely_cause(self.model, mem, x, self._data, implicit=self.implicit)

    _data = None  # the MjData of the current call (for the contacts a cause names)

    def __exit__(self, exc_type=None, exc=None, tb=None) -> None:
        if not self._installed:
            raise RuntimeError("these membrane forces are not installed: the context was left twice or never entered")
        late = None  # what a change of settings since install broke (raised when nothing else is)
        try:
            host.check(self.model, **self._host_kinds(), autoreset_off=self.guard)
        except host.HostSettingError as err:
            late = err
        for mem in self.membranes:
            mem.guard, mem.implicit = None, None
            mem.attach_volume_control(None, False)
        self._installed = False
        _ACTIVE.discard(self._address)
        if self.guard:
            host.release_autoreset(self.model)
        host.restore_sleep(self.model, self._asleep)
        failure, self._failure, self._failed, self._watches, self._data = self._failure, None, set(), {}, None
        self._starts = {}
        try:
            _installed_callback_chain_unlink(self)
        finally:
            self._previous = None
        if failure is not None and exc_type is None:
            raise failure
        if failure is not None and isinstance(exc, mujoco.FatalError):  # MuJoCo failed after the divergence
            raise failure from exc
        if failure is not None and exc is not None and hasattr(exc, "add_note"):
            exc.add_note(f"the membranes had diverged before: {failure}")
        if late is not None and exc_type is None:
            raise late

    def check(self, data: mujoco.MjData | None = None, *, initial_state: np.ndarray | None = None) -> None:
        """Raise what went wrong since the last look, in the calling thread.

        The first exception recorded in another thread (a ``mujoco.rollout``), and, given ``data``, MuJoCo's
        warnings of a bad state in it (:class:`~msmtn_mj.runtime.divergence.StateWatch`) as a
        :class:`~msmtn_mj.runtime.divergence.DivergenceError`; while installed, what a change of MuJoCo's
        settings or passive callback broke (:mod:`msmtn_mj.runtime.host_settings`). ``Simulation`` calls it after
        every step.

        Args:
            data: the ``mjData`` whose warnings to check.
            initial_state: ``(nbatch, nstate) float`` the ``initial_state`` given to ``mujoco.rollout``
                (``mjSTATE_FULLPHYSICS``): the error then names the batch member (``err.batch``).
        """
        failure, self._failure = self._failure, None
        if failure is not None:
            self._failed = set()  # raised: the failed MjData's membranes act again (a reset, the next rollout)
            start = getattr(failure, "_msmtn_start", None)
            if start is not None and hasattr(failure, "batch"):
                member = None if initial_state is None else policy.rollout_member(self.model, initial_state, *start)
                failure.batch = member
                where = (f"rollout batch member {member}" if member is not None else "an mjData") + (
                    f" that started at t = {start[0]:.6g} s")  # fmt: skip
                hint = "" if initial_state is not None else " (pass check(initial_state=...) to name the member)"
                failure.args = (f"{failure.args[0]} [in {where}{hint}]", *failure.args[1:])
            raise failure
        if self._installed:
            self._check_host()
        if data is not None and self._installed and self.guard:
            self._watch(self.model, data)

    def _watch(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        from msmtn_mj.runtime.divergence import warning_error, watch_of

        watch, new = watch_of(self._watches, d)
        if new:
            return
        event = watch.check(d)
        if event is not None:
            self._data = d
            explain = lambda mem, x: likely_cause(m, mem, x, d, implicit=self.implicit)  # noqa: E731
            raise warning_error(m, self.membranes, event, explain=explain)

    def __call__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        """The passive callback: chain the previous one, then add the membranes if ``m`` is ours."""
        if threading.get_ident() == self._thread:
            self._apply(m, d)
            return
        try:  # another thread (mujoco.rollout's pool): an exception leaving here would end the process
            self._apply(m, d)
        except BaseException as exc:  # noqa: BLE001 (recorded, raised in the entering thread)
            if hasattr(exc, "add_note"):  # Python >= 3.11
                exc.add_note("raised in another thread (e.g. mujoco.rollout's) and re-raised here")
            if self._failure is None:
                start = self._starts.get(d._address)
                if start is not None:
                    exc._msmtn_start = (start[0], start[1])
                self._failure = exc
            self._failed.add(d._address)

    def _apply(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        prev = self._previous
        if prev is not None:
            if isinstance(prev, ctypes._CFuncPtr):  # a native callback: it takes the raw pointers
                prev(m._address, d._address)
            else:
                prev(m, d)
        if not self._installed or m._address != self._address or d._address in self._failed:
            return
        if threading.get_ident() == self._thread:
            self.check()  # a failure recorded in another thread: raise it here, now
        if self.implicit and int(m.opt.integrator) not in host.IMPLICIT_INTEGRATORS:  # changed after install
            host.check(m, flex=[], implicit_damped=[], implicit=True)
        if self.guard:
            self._data = d
            start = self._starts.get(d._address)
            if start is None or d.time < start[2]:  # a new or reset mjData: where it starts (names a rollout member)
                self._starts[d._address] = start = [d.time, policy.start_hash(d.qpos), d.time]
            start[2] = d.time
        qfrc = d.qfrc_passive
        forces = HostForces(m, d)  # once per call: one mj_rne for every membrane that needs it
        for mem in self.membranes:  # their guards first: a bad state is named where it is (as the native guard)
            mem.step(m, d, qfrc, forces)
        if self.guard:
            self._watch(m, d)


def _damped(mem: Membrane) -> bool:
    """Whether the callback adds damping to ``mem`` (Kelvin--Voigt, or the explicit mass damping with a flex)."""
    return (not mem.mujoco_flex and mem.damping.strain > 0.0) or mem.damping.mass > 0.0


def _refuse_natively_installed(model: mujoco.MjModel, membranes: list) -> None:
    """Refuse membranes that an entered native context already runs on ``model`` (their forces would double)."""
    native = sys.modules.get("msmtn_mj.runtime.native.callback")  # not imported: no native context can be installed
    if native is None:
        return
    names = {mem.name for mem in membranes}
    for ctx in native.installed_contexts():
        both = sorted(names & {b.name for b in ctx.bindings})
        if ctx.model._address == model._address and both:
            raise ValueError(
                f"membrane {both[0]!r} is already installed by the native callback (install_native) on this model; "
                "installing the Python callback too would add its forces twice"
            )
