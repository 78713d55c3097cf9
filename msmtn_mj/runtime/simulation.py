"""A loaded scene with its run directives applied, stepped under the membrane forces: :class:`Simulation`.

No step of a run that diverged is reported as if it had run: after every step the context's ``check(data)``
raises what its callback recorded, and MuJoCo's warnings of a bad state (the ones its automatic reset hides)
are watched in both callbacks (:class:`~msmtn_mj.runtime.divergence.StateWatch`), each a
:class:`~msmtn_mj.runtime.divergence.DivergenceError`.

Deflection is the largest vertex displacement from the rest mesh (membrane frame); contact force is the sum
of the normal forces of the contacts on the membrane's flex; indentation is the depth of an ``indent:``
sphere below the membrane's rest plane.
"""

from __future__ import annotations

import functools
import os
import sys
import time

import mujoco
import numpy as np

from msmtn_mj.runtime.install import choose_backend, install
from msmtn_mj.runtime.loading import load
from msmtn_mj.scene.directives import RUN_TEXT, RunError, read_directives
from msmtn_mj.scene.mjcf import describe

#: With a native callback that has no ``check`` of its own, the divergence guard (non-finite or collapsed
#: states) runs every this many steps.
NATIVE_GUARD_EVERY = 10


def _installer(kind: str, model: mujoco.MjModel, membranes: dict, implicit: bool = False) -> tuple:
    """``(install function, label, note)``: ``"auto"`` takes the native callback where it can run the scene.

    The backend's choice is :func:`msmtn_mj.runtime.install.choose_backend`'s (one rule with ``mm.install``); the
    native one's membranes are packed there once.
    """
    if kind not in ("auto", "python", "native"):
        raise ValueError(f"callback must be 'auto', 'python' or 'native', got {kind!r}")
    try:
        chosen, bindings, refusal = choose_backend(model, membranes, kind, implicit)
    except ValueError as exc:  # kind == "native"
        raise RunError(f"the native callback cannot run this scene: {exc}") from exc
    if chosen == "python":
        note = f"native refused: {refusal}" if refusal else ""
        return functools.partial(install, backend="python", implicit=implicit), "python", note

    def native(m: mujoco.MjModel, _membranes: dict):  # the bindings packed for these membranes
        return install(m, bindings, backend="native", implicit=implicit)

    return native, "native", ""


class Simulation:
    """A loaded scene with its directives applied: step it inside ``with`` (the membrane forces act there).

    Args:
        path: the scene, as :func:`msmtn_mj.runtime.loading.load` takes it: a file, an MJCF string, an MjSpec or an
            MjModel.
        model: override every membrane's elastic model.
        callback: ``"auto"`` (:mod:`msmtn_mj.runtime.native`'s callback where it can run every membrane of the scene,
            else the Python one), ``"python"`` or ``"native"``.
        implicit: integrate the membranes by backward Euler inside the callback
            (:mod:`msmtn_mj.runtime.native.implicit`, or :mod:`msmtn_mj.runtime.python.implicit` in the Python one), for
            timesteps beyond the explicit limit.

    Attributes:
        model: the ``MjModel``.
        data: its ``MjData``.
        membranes: ``{name: Membrane}``.
        directives: the scene's :class:`Directives`.
        callback: which callback runs (``"python"`` or ``"native"``).
        callback_note: why ``"auto"`` did not take the native callback (empty otherwise).
    """

    def __init__(self, path, *, model: str | None = None, callback: str = "auto", implicit: bool = False):
        self.path, self.implicit = describe(path), bool(implicit)
        self.model, self.membranes = load(path, model=model)
        dt = float(self.model.opt.timestep)
        if not (np.isfinite(dt) and dt > 0.0):
            raise RunError(f'the scene\'s timestep must be a finite number > 0, got <option timestep="{dt:g}"/>')
        self.data = mujoco.MjData(self.model)
        self.directives = read_directives(self.model)
        self._install, self.callback, self.callback_note = _installer(
            callback, self.model, self.membranes, self.implicit
        )
        self._context = None
        self._viewer = None
        self._actuators = {}
        for name in self.directives.ctrl:
            aid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if aid < 0:
                raise RunError(f"{RUN_TEXT}: no actuator {name!r} for ctrl:{name}")
            self._actuators[name] = aid
        for name in self.directives.pressure:
            if name not in self.membranes:
                raise RunError(f"{RUN_TEXT}: no membrane {name!r} for pressure:{name}")
        for name, wrench in self.directives.xfrc.items():
            bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
            if bid < 0:
                raise RunError(f"{RUN_TEXT}: no body {name!r} for xfrc:{name}")
            self.data.xfrc_applied[bid] = wrench
        mujoco.mj_forward(self.model, self.data)  # poses, flex vertices and contacts of the initial state
        self._indent = {}
        for name, geom in self.directives.indent.items():
            gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom)
            if name not in self.membranes or gid < 0:
                raise RunError(f"{RUN_TEXT}: indent:{name}={geom} needs a membrane {name!r} and a geom {geom!r}")
            if self.model.geom_type[gid] != mujoco.mjtGeom.mjGEOM_SPHERE:
                raise RunError(f"{RUN_TEXT}: indent:{name}={geom}: geom {geom!r} is not a sphere")
            self._indent[name] = gid
        self._flex = {
            name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_FLEX, mem.record.flex)
            for name, mem in self.membranes.items()
            if mem.record.flex and mem.record.contact
        }
        self.apply_schedules()

    def __enter__(self) -> "Simulation":
        from msmtn_mj.runtime.divergence import DivergenceGuard, StateWatch

        context = self._install(self.model, self.membranes)
        context.__enter__()
        self._context = context
        self._check = getattr(context, "check", None)
        # a callback without check() of its own (an older native one) is guarded from here
        self._guards = {}
        if self._check is None:
            self._guards = {n: DivergenceGuard(n, m.mesh, material=m.material) for n, m in self.membranes.items()}
        self._watch = StateWatch(self.data)
        self._steps = 0
        return self

    def __exit__(self, *exc) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self._context.__exit__(*exc)
        self._context = None

    def apply_schedules(self) -> None:
        """Set scheduled pressures and controls for the current time."""
        t = self.data.time
        for name, sched in self.directives.pressure.items():
            self.membranes[name].pressure = sched(t)
        for name, sched in self.directives.ctrl.items():
            self.data.ctrl[self._actuators[name]] = sched(t)

    def step(self, n: int = 1) -> None:
        """``n`` steps, schedules applied before each (must be inside ``with``)."""
        if self._context is None:
            raise RunError("step inside `with Simulation(...) as sim:` (the membrane forces act there)")
        for _ in range(int(n)):
            self.apply_schedules()
            mujoco.mj_step(self.model, self.data)
            self._steps += 1
            self.check()

    def check(self) -> None:
        """Raise :class:`~msmtn_mj.DivergenceError` if the run has diverged (called after every step).

        The callback's own ``check(data)`` where it has one, else the guard every :data:`NATIVE_GUARD_EVERY`
        steps; and MuJoCo's warnings of a bad state, also where the callback did not see them.
        """
        from msmtn_mj.runtime.divergence import warning_error

        if self._check is not None:
            self._check(self.data)
        elif self._steps % NATIVE_GUARD_EVERY == 0:
            for name, guard in self._guards.items():
                guard.check(self.membranes[name].positions(self.data, frame="membrane"), None, self.data.time)
        event = self._watch.check(self.data)
        if event is not None:
            from msmtn_mj.runtime.python.callback import likely_cause

            explain = lambda mem, x: likely_cause(self.model, mem, x, self.data, implicit=self.implicit)  # noqa: E731
            raise warning_error(self.model, list(self.membranes.values()), event, explain=explain)

    def run(self, steps: int, *, viewer: bool = False) -> None:
        """``steps`` steps (inside ``with``); with ``viewer``, shown in MuJoCo's passive viewer at real time at most.

        The viewer opens on the first such call and stays open until the ``with`` block ends; closing its
        window ends the run early.
        """
        if viewer and self._viewer is None:
            self._viewer = open_viewer(self.model, self.data)
            self._clock = (time.perf_counter(), self.data.time)
        if self._viewer is None:
            self.step(steps)
            return
        start, t0 = self._clock
        for _ in range(int(steps)):
            if not self._viewer.is_running():
                break
            self.step()
            self._viewer.sync()
            ahead = (self.data.time - t0) - (time.perf_counter() - start)
            if ahead > 0:
                time.sleep(ahead)

    def vertex_force(self, name: str) -> tuple[int, np.ndarray]:
        """``(vertex, (3,) force in the membrane frame)`` of the ``xfrc:`` directive on a vertex of ``name``."""
        mem = self.membranes[name]
        hits = [(body, w) for body, w in self.directives.xfrc.items() if body in mem.record.bodies]
        if len(hits) != 1:
            raise RunError(f"membrane {name!r}: expected one xfrc: directive on a vertex body, got {len(hits)}")
        body, wrench = hits[0]
        _, rot = mem.frame(self.data)
        return int(mem.record.free[mem.record.bodies.index(body)]), rot.T @ wrench[:3]

    def deflection(self, name: str) -> float:
        """Largest vertex displacement of membrane ``name`` from its rest mesh."""
        return float(np.linalg.norm(self.membranes[name].displacements(self.data), axis=1).max())

    def collides(self, name: str) -> bool:
        """Whether membrane ``name``'s flex collides (declared with contact and not switched off)."""
        return name in self._flex

    def switch_off_contact(self, names) -> list[str]:
        """Make the flexes of membranes ``names`` collide with nothing; returns the names switched.

        What ``msmtn-mj run --advise`` applies where nothing touched a membrane (:mod:`msmtn_mj.advice`).
        """
        out = []
        for name in names:
            fid = self._flex.pop(name, None)
            if fid is None:
                continue
            self.model.flex_contype[fid] = 0
            self.model.flex_conaffinity[fid] = 0
            out.append(name)
        return out

    def contact_force(self, name: str) -> float:
        """Magnitude of the total contact force on membrane ``name`` (N; 0 without contact), see :meth:`contacts`."""
        return float(np.linalg.norm(self.contacts(name).total))

    def contacts(self, name: str):
        """The contact report of membrane ``name``: per-vertex and total forces, count.

        A :class:`~msmtn_mj.scene.contact.ContactReport`.
        """
        return self.membranes[name].contact_force(self.model, self.data)

    def indentation(self, name: str) -> float:
        """Depth of the ``indent:`` sphere below membrane ``name``'s rest plane (negative: above it)."""
        gid = self._indent[name]
        origin, rot = self.membranes[name].frame(self.data)
        rest_z = float(self.membranes[name].plan.rest[:, 2].mean())
        z = float((self.data.geom_xpos[gid] - origin) @ rot[:, 2])
        return rest_z - (z - float(self.model.geom_size[gid, 0]))

    def warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters that are not zero, by warning name."""
        return {
            mujoco.mjtWarning(i).name: int(self.data.warning[i].number)
            for i in range(len(self.data.warning))
            if self.data.warning[i].number
        }

    def row(self) -> dict:
        """One table row: time, scheduled values, actuator forces, per membrane deflection and force.

        With a tension field, also each membrane's number of wrinkled or slack triangles (``wrinkled:NAME``).
        """
        d = self.data
        out = {"t": round(float(d.time), 6)}
        for name in self.directives.pressure:
            out[f"p:{name}"] = self.membranes[name].pressure
        for name, aid in self._actuators.items():
            out[f"ctrl:{name}"] = float(d.ctrl[aid])
            out[f"force:{name}"] = float(d.actuator_force[aid])
        for name, mem in self.membranes.items():
            out[f"deflection:{name}"] = self.deflection(name)
            if mem.record.material.tension_field:
                out[f"wrinkled:{name}"] = int(np.count_nonzero(mem.tension_state(d)))
            if name in self._flex:
                out[f"contact:{name}"] = self.contact_force(name)
            if name in self._indent:
                out[f"indent:{name}"] = self.indentation(name)
        return out


def display_available() -> bool:
    """Whether a window can open: on Linux, ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set; elsewhere, assumed."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def open_viewer(model: mujoco.MjModel, data: mujoco.MjData):
    """MuJoCo's passive viewer on ``model``/``data``; :class:`RunError` with the reason when there is none."""
    if not display_available():
        raise RunError("the viewer needs a display (DISPLAY / WAYLAND_DISPLAY is not set); use --video out.png")
    from mujoco import viewer as mj_viewer

    try:
        return mj_viewer.launch_passive(model, data)
    except Exception as exc:  # no GLFW window, or macOS without mjpython
        raise RunError(f"cannot open MuJoCo's viewer: {type(exc).__name__}: {exc}") from None
