"""What a :class:`~msmtn_mj.runtime.native.forces.NativeForces` reports: the guard's first offence, MuJoCo's warnings.

The offence the cfunc recorded (:mod:`msmtn_mj.runtime.native.guard`) is raised as a
:class:`~msmtn_mj.runtime.divergence.DivergenceError` naming the membrane, the time, the element, the rollout member
and the likely cause (:mod:`msmtn_mj.runtime.cause`); MuJoCo's warnings of a bad state are raised as the Python
callback raises them.
"""

from __future__ import annotations

import ctypes
import math
import warnings

import mujoco
import numpy as np

from msmtn_mj.runtime import cause as causes
from msmtn_mj.runtime import host_settings, policy
from msmtn_mj.runtime.divergence import DivergenceError, warning_error, watch_of
from msmtn_mj.runtime.native.binding import Binding
from msmtn_mj.runtime.native.guard import R_INTEGRATOR, REASONS
from msmtn_mj.runtime.native.layout import DEAD, FAIL, FAILF, MEM, STAT
from msmtn_mj.runtime.native.passive import STATS


class FailureReports:
    """The reporting half of :class:`~msmtn_mj.runtime.native.forces.NativeForces` (a mixin)."""

    def failure(self) -> dict | None:
        """The first offence the callback recorded, ``None`` if none.

        Returns:
            ``{"reason", "membrane", "triangle", "vertex", "time", "value", "count"}``: the
            :class:`~msmtn_mj.runtime.divergence.DivergenceError` reason, the membrane's name, the triangle (for a
            vertex offence, the first one holding the vertex) and the vertex (``None`` for a triangle offence),
            ``d.time``, the value :data:`REASONS` describes, and the number of offences recorded so far (all membranes,
            all ``mjData``).
        """
        if self._fail[FAIL.state] != 2:
            return None
        reason, is_vertex, _ = REASONS[int(self._fail[FAIL.reason])]
        b = self.bindings[int(self._fail[FAIL.membrane])]
        element = int(self._fail[FAIL.element])
        vertex, triangle = (element, None) if is_vertex else (None, element)
        if is_vertex and element >= 0:
            holding = np.flatnonzero((b.triangles == element).any(axis=0))
            triangle = int(holding[0]) if holding.size else None
        return {"reason": reason, "membrane": b.name, "triangle": triangle, "vertex": vertex,
                "time": float(self._failf[FAILF.time]), "value": float(self._failf[FAILF.value]),
                "count": int(self._fail[FAIL.count]), "data": int(self._fail[FAIL.data]),
                "start_time": float(self._failf[FAILF.start_time])}  # fmt: skip

    def clear_failure(self) -> None:
        """Forget the recorded offence (after handling it, e.g. resetting the data); the next one is recorded.

        The membranes that stopped on an offence act again on every ``mjData`` (call it while no step runs).
        """
        self._fail[:], self._failf[:] = 0, 0.0
        for block in self._slotmem:
            for row in self._mems:
                if block:
                    ctypes.memset(int(block) + 8 * int(row[MEM.dead]), 0, 8 * DEAD.size)

    def check(self, data: mujoco.MjData | None = None, *, initial_state: np.ndarray | None = None) -> None:
        """Raise the first offence the callback recorded, if any; call it as often as wanted (it is cheap).

        Also after ``mujoco.rollout``: its threads record, this raises in the calling thread. Once raised, the
        offence is forgotten when the ``mjData`` it happened on restarts (``mj_resetData`` or ``d.time`` set back,
        the next rollout: its membranes act again there), or by :meth:`clear_failure`; until then it is raised
        again. While installed it also raises what a change of MuJoCo's settings or passive
        callback since entering broke (:mod:`msmtn_mj.runtime.host_settings`).

        Args:
            data: also report MuJoCo's instability warnings on it (``mjWARN_BADQACC``, ``mjWARN_BADQVEL``,
                ``mjWARN_BADQPOS``: non-finite or huge accelerations, velocities, positions) as divergence.
            initial_state: ``(nbatch, nstate) float`` the ``initial_state`` given to ``mujoco.rollout``
                (``mjSTATE_FULLPHYSICS``, or the ``control_spec`` ... of the call: any spec holding ``time`` and
                ``qpos``, named by ``state_spec``); the error then names the batch member that diverged.

        Raises:
            msmtn_mj.runtime.divergence.DivergenceError: naming the membrane, the time, the triangle or vertex, the
                value, the ``mjData`` (the rollout member) and the likely cause (timestep, loads, contact).
            msmtn_mj.runtime.host_settings.HostSettingError: a setting changed while installed.
            msmtn_mj.runtime.host_settings.CallbackReplacedError: another passive callback replaced this one.
        """
        rec = self.failure()
        if rec is not None and int(self._fail[FAIL.reason]) == R_INTEGRATOR:  # a setting, not a divergence
            self._fail[FAIL.reported] = 1
            raise host_settings.HostSettingError(
                f"while the membranes were installed (t = {rec['time']:.6g} s): the integrator is "
                f"{mujoco.mjtIntegrator(int(rec['value'])).name}, changed after install: implicit membranes need Euler "
                "or implicitfast (RK4 calls the callback four times per step); set model.opt.integrator back, or "
                "install without implicit (the implicit membranes stopped adding forces)"
            )
        if rec is not None:
            b = self.bindings[int(self._fail[FAIL.membrane])]
            what = f"vertex {rec['vertex']} (triangle {rec['triangle']})" if rec["vertex"] is not None else (
                f"triangle {rec['triangle']}")  # fmt: skip
            detail = REASONS[int(self._fail[FAIL.reason])][2].format(value=rec["value"])
            cause = self._cause(b, data)
            where = self._where(rec, initial_state)
            message = (f"membrane {b.name!r} diverged at t = {rec['time']:.6g} s{where}: {rec['reason']} at {what}: "
                       f"{detail} ({rec['count']} offence(s) recorded by the native callback, which stopped adding "
                       f"this membrane's forces there: the state after that time is not the membrane's, finite as it "
                       f"may look). Likely cause: {cause}")  # fmt: skip
            err = DivergenceError(message, membrane=b.name, element=rec["triangle"], time=rec["time"],
                                  reason=rec["reason"], vertex=rec["vertex"], cause=cause)  # fmt: skip
            err.batch = self._member(rec, initial_state)
            self._fail[FAIL.reported] = 1  # the next restart of that mjData forgets it (guard._forget)
            raise err
        if self._installed:
            self._warn_no_slot()
            if self._replaced():
                raise host_settings.CallbackReplacedError(
                    host_settings.replaced_message(mujoco.get_mjcb_passive(), "native membranes")
                )
            seen = (int(self.model.opt.disableflags), int(self.model.opt.integrator))
            if seen != self._host_seen:  # the settings changed since the last look (check() runs after every step)
                host_settings.check(self.model, **self._host_kinds(), autoreset_off=self._holds_autoreset)
                self._host_seen = seen
        if data is not None:
            self._check_warnings(data)

    def _warn_no_slot(self) -> None:
        """Warn once when implicit membranes ran without their history (more ``mjData`` than ``max_data``)."""
        if (
            self._stats[STAT.no_slot]
            and not self._warned_no_slot
            and any(b.implicit is not None for b in self.bindings)
        ):
            self._warned_no_slot = True
            warnings.warn(
                f"{int(self._stats[STAT.no_slot])} call(s) ran on more mjData than max_data={self.max_data} slots: "
                "their implicit steps ran without their history (the lagged forces it corrects are then missed); "
                "install with a larger max_data",
                RuntimeWarning,
                stacklevel=3,
            )

    def _member(self, rec: dict, initial_state) -> int | None:
        """The row of ``initial_state`` the failed ``mjData`` started from (``None``: not given, or none)."""
        if initial_state is None:
            return None
        return policy.rollout_member(self.model, initial_state, rec["start_time"], float(self._failf[FAILF.start_hash]))

    def _where(self, rec: dict, initial_state) -> str:
        """Where the offence happened: the batch member (with ``initial_state``) or the ``mjData``, and its start."""
        start = f"it started at t = {rec['start_time']:.6g} s"
        if rec["data"] == 0:
            return ""
        member = self._member(rec, initial_state)
        if member is not None:
            return f" in rollout batch member {member} ({start})"
        hint = "" if initial_state is not None else "; pass check(initial_state=...) after mujoco.rollout to name it"
        return f" on the mjData at {rec['data']:#x} ({start}{hint})"

    def _check_warnings(self, data: mujoco.MjData) -> None:
        """MuJoCo's warnings of a bad state on ``data`` since the last look (the first look: since it was made).

        Raised as the Python callback raises them (:func:`msmtn_mj.runtime.divergence.warning_error`: the same
        reason, vertex and triangle) when every binding has its handle; bare bindings get a shorter error.
        """
        watch, new = watch_of(self._watches, data)
        if new:
            watch.counts = np.zeros_like(watch.counts)  # warnings from before the first look count too
        event = watch.check(data)
        if event is None:
            return
        handles = [b.membrane for b in self.bindings if b.membrane is not None]
        if not handles or len(handles) != len(self.bindings):
            self._bare_warnings(data)
            return
        name, info, _, _ = event  # autoreset is off while installed: the state was not reset
        implicit = {id(b.membrane) for b in self.bindings if b.implicit is not None}

        def explain(mem, x):
            return causes.likely_cause(self.model, mem, x, data, implicit=id(mem) in implicit)

        raise warning_error(self.model, handles, (name, info, float(data.time), False), explain=explain)

    def _bare_warnings(self, data: mujoco.MjData) -> None:
        for kind in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL,
                     mujoco.mjtWarning.mjWARN_BADQPOS):  # fmt: skip
            warning = data.warning[kind]
            if warning.number <= 0:
                continue
            dof = int(warning.lastinfo)  # MuJoCo's index of the bad dof (the qpos entry for BADQPOS)
            b, vertex = self.bindings[0] if self.bindings else None, None
            for cand in self.bindings:
                adr = cand.qadr if kind == mujoco.mjtWarning.mjWARN_BADQPOS else cand.dofadr
                hit = np.flatnonzero((adr >= 0) & (adr <= dof) & (dof < adr + 3))
                if hit.size:
                    b, vertex = cand, int(hit[0])
                    break
            name = b.name if b is not None else ""
            where = f"vertex {vertex} of membrane {name!r}" if vertex is not None else f"index {dof} (not a membrane's)"
            cause = self._cause(b, data) if b is not None else "not a membrane"
            raise DivergenceError(
                f"MuJoCo reported {mujoco.mjtWarning(kind).name} {warning.number} time(s) (last at {where}) by "
                f"t = {data.time:.6g} s: the simulation diverged. Likely cause: {cause}",
                membrane=name, element=None, time=float(data.time), reason="mujoco warning", vertex=vertex,
                cause=cause,
            )  # fmt: skip

    def _cause(self, b: Binding, data) -> str:
        """The likely cause of binding ``b``'s divergence (:func:`msmtn_mj.runtime.cause.likely_cause`)."""
        implicit = b.implicit is not None
        mem = b.membrane
        if mem is None:  # a bare binding: only the timestep is known
            return policy.timestep_cause(float(self.model.opt.timestep), math.nan, implicit=implicit)
        x = None
        if data is not None:
            try:
                x = mem.positions(data, frame="membrane")
            except (ValueError, AttributeError):
                x = None
        return causes.likely_cause(self.model, mem, x, data, implicit=implicit)

    def stats(self) -> dict[str, int]:
        """Counters since install (see :data:`STATS`).

        ``calls`` on the model, ``repaired`` (triangles whose slaves were re-solved), ``failed`` (slaves left
        above ``tol``), ``cold_starts``, ``no_slot`` (calls run cold because all ``max_data`` slots were taken).
        """
        return dict(zip(STATS, (int(v) for v in self._stats)))
