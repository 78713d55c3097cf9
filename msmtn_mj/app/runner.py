r"""Run an MJCF scene with membranes: :func:`run_scene`, the ``msmtn-mj run`` command.

It loads the scene with :func:`msmtn_mj.runtime.loading.load`, applies its run directives
(:mod:`msmtn_mj.scene.directives`: forces, pressure and control schedules, a sampled table), steps it under the membrane
forces (:class:`msmtn_mj.runtime.simulation.Simulation`: the native callback where available, else the Python one),
optionally in MuJoCo's viewer or into a video (:mod:`msmtn_mj.app.video`), and returns a summary.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time

import mujoco
import numpy as np

from msmtn_mj.app.video import (
    RenderingUnavailable,
    VideoWriter,
    check_video_path,
    display_available,
    offscreen_renderer,
)
from msmtn_mj.runtime.simulation import Simulation, open_viewer
from msmtn_mj.scene.directives import RUN_TEXT, RunError, Schedule, read_directives

__all__ = [
    "RUN_TEXT",
    "RunError",
    "Schedule",
    "Simulation",
    "format_summary",
    "open_viewer",
    "read_directives",
    "run_scene",
]

#: Steps run when neither the caller nor the scene says.
DEFAULT_STEPS = 1000
#: Seconds between progress-bar updates.
_PROGRESS_EVERY = 0.2
#: Video frame size and rate.
VIDEO_SIZE = (640, 480)
VIDEO_FPS = 30.0


def native_callback_ready() -> bool:
    """Whether this process has its native callback already (else entering a native run builds or loads it)."""
    from msmtn_mj.runtime.native.callback import make_callback

    return make_callback.cache_info().currsize > 0


class _Progress:
    """A tqdm bar over the steps, with simulated time and real-time factor refreshed every :data:`_PROGRESS_EVERY`."""

    def __init__(self, total: int, stream, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(
            total=total, file=stream, disable=not enabled, mininterval=_PROGRESS_EVERY, dynamic_ncols=True,
            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} steps [{elapsed}<{remaining}]{postfix}", ascii=True,
        )  # fmt: skip
        self.start = self.last = time.perf_counter()
        self.done = 0

    def update(self, done: int, sim_time: float) -> None:
        if self.done == 0 and done >= 1:  # the first step pays for first-call work: no estimate from it
            self.bar.reset(total=self.bar.total)
            self.start = time.perf_counter()
        now = time.perf_counter()
        if now - self.last >= _PROGRESS_EVERY:  # the postfix costs a string per call: only when drawn
            self.last = now
            rtf = sim_time / max(now - self.start, 1e-9)
            self.bar.set_postfix_str(f"t={sim_time:.3f} s, RTF {rtf:.2f}", refresh=False)
        self.bar.update(done - self.done)
        self.done = done

    def close(self, done: int, sim_time: float) -> None:
        self.last = -math.inf
        self.update(done, sim_time)
        self.bar.close()


class _CtrlC:
    """While entered (main thread only), Ctrl-C sets :attr:`pressed` instead of raising inside a step.

    A ``KeyboardInterrupt`` raised inside MuJoCo's passive callback would surface as an engine error; the flag is
    read between steps instead. A second Ctrl-C raises at once, as usual.
    """

    def __init__(self):
        self.pressed = False
        self._previous = None

    def _handler(self, signum, frame):
        if self.pressed:
            raise KeyboardInterrupt
        self.pressed = True

    def __enter__(self):
        self._installed = threading.current_thread() is threading.main_thread()
        if self._installed:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._installed:  # None: a handler set outside Python; the default is then the best restore
            signal.signal(signal.SIGINT, signal.SIG_DFL if self._previous is None else self._previous)
        return False


def run_scene(
    path,
    *,
    steps: int | None = None,
    viewer: bool = False,
    video=None,
    model: str | None = None,
    progress: bool = True,
    callback: str = "auto",
    implicit: bool = False,
    stream=None,
    timestep: float | None = None,
    contact_off=(),
    force: bool = False,
) -> dict:
    """Load ``path`` with :func:`msmtn_mj.runtime.loading.load`, apply its directives, run it, return a summary.

    Args:
        path: the MJCF scene.
        steps: steps to run; default the scene's ``steps=`` directive, else :data:`DEFAULT_STEPS`.
        viewer: show MuJoCo's passive viewer (needs a display), paced to real time at most.
        video: write a video there (``.png``: animated PNG, ``.mp4``: H.264; the ``video`` extra).
        model: override every membrane's elastic model (e.g. ``"mujoco-flex"``).
        progress: draw a progress bar on ``stream``.
        callback: ``"auto"``, ``"python"`` or ``"native"`` (:class:`Simulation`).
        implicit: backward Euler of the membranes inside the callback (:class:`Simulation`).
        stream: where the progress bar goes (default ``sys.stderr``).
        timestep: override the scene's timestep, s (under Euler, as ``run --advise`` sets it); without ``steps``
            the run keeps the scene's simulated duration (its ``steps=`` at its own timestep).
        contact_off: membrane names whose flex contact is switched off.
        force: overwrite an existing ``video`` file (else it is refused before the run).

    Returns:
        the summary: ``scene, steps, timestep, sim_time, wall_time, realtime_factor, callback, implicit, warnings,
        membranes`` (per membrane ``model, vertices, triangles, deflection, peak_deflection, energy`` and,
        where they apply, ``pressure``, ``contact_force``), ``table`` (rows, see :meth:`Simulation.row`) and
        ``video`` / ``frames`` when a video was written; ``interrupted: True`` when Ctrl-C ended the run early
        (the summary is of the steps done).

    Raises:
        RunError: no display for ``viewer``, no offscreen renderer for ``video``, bad directives.
        OutputError: a ``video`` path that cannot be written (checked before the scene is loaded).
    """
    stream = sys.stderr if stream is None else stream
    if video is not None:
        video = check_video_path(video, force=force)
    if viewer and not display_available():
        raise RunError("the viewer needs a display (DISPLAY / WAYLAND_DISPLAY is not set); use --video out.png")
    sim = Simulation(path, model=model, callback=callback, implicit=implicit)
    m, d = sim.model, sim.data
    if timestep is not None:
        if not (math.isfinite(timestep) and timestep > 0):
            raise RunError(f"timestep must be a finite number > 0, got {timestep!r}")
        if steps is None and sim.directives.steps:  # the scene's simulated duration, not its step count
            steps = max(1, round(sim.directives.steps * float(m.opt.timestep) / timestep))
        m.opt.timestep = timestep
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    sim.switch_off_contact(contact_off)
    limits = {} if implicit else _timestep_limits(sim)  # implicit: the explicit limit does not bind
    steps = int(steps if steps is not None else sim.directives.steps or DEFAULT_STEPS)
    if steps < 0:
        raise RunError(f"steps must be >= 0, got {steps}")
    renderer = writer = handle = None
    table_at = set(np.linspace(0, steps, sim.directives.table).round().astype(int)) if sim.directives.table else set()
    rows, peak = [], dict.fromkeys(sim.membranes, 0.0)
    peak_every = max(1, steps // 500)
    frame_every = max(1, round(1.0 / (VIDEO_FPS * m.opt.timestep)))
    bar, interrupted = None, False
    try:
        if video is not None:
            try:
                renderer = offscreen_renderer(m, *VIDEO_SIZE)
                writer = VideoWriter(video, *VIDEO_SIZE, fps=VIDEO_FPS)
            except (RenderingUnavailable, ValueError, ImportError) as exc:
                raise RunError(str(exc)) from None
        if viewer:
            handle = open_viewer(m, d)
        announce = progress and sim.callback == "native" and not native_callback_ready()
        if announce:  # numba compiles it once per environment (about a minute), then loads it from its cache
            print("msmtn-mj: preparing the native callback (compiled on an environment's first run, about a "
                  "minute; loaded from numba's cache after) ...", file=stream, flush=True)  # fmt: skip
        t_enter = time.perf_counter()
        with sim:
            if announce:
                print(f"msmtn-mj: native callback ready in {time.perf_counter() - t_enter:.0f} s", file=stream)
            bar = _Progress(steps, stream, progress)  # after the video and viewer set-up, which may refuse
            start = time.perf_counter()
            k = 0
            with _CtrlC() as ctrl_c, contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C: stop at once
                for k in range(steps + 1):
                    if k in table_at:
                        sim.apply_schedules()  # the values the next step uses, at the current time
                        mujoco.mj_forward(m, d)  # contact forces of the current state
                        rows.append(sim.row())
                    if k % peak_every == 0 or k == steps:
                        for name in peak:
                            peak[name] = max(peak[name], sim.deflection(name))
                    if writer is not None and k % frame_every == 0:
                        renderer.update_scene(d)
                        writer.write(renderer.render())
                    if handle is not None:
                        if not handle.is_running():
                            break
                        handle.sync()
                        ahead = d.time - (time.perf_counter() - start)
                        if ahead > 0:
                            time.sleep(ahead)
                    if k == steps:
                        break
                    if ctrl_c.pressed:  # Ctrl-C: the summary of the k steps done, then exit status 130
                        break
                    sim.step()
                    bar.update(k + 1, d.time)
            interrupted = ctrl_c.pressed
            wall = time.perf_counter() - start
            done = k
            bar.close(done, d.time)
            mujoco.mj_forward(m, d)
            membranes = {}
            for name, mem in sim.membranes.items():
                entry = {
                    "model": mem.record.model,
                    "vertices": mem.mesh.n_vertices,
                    "triangles": mem.mesh.n_triangles,
                    "deflection": sim.deflection(name),
                    "peak_deflection": max(peak[name], sim.deflection(name)),
                    "energy": float(mem.energy(d)),
                    "stable_dt": limits.get(name),
                }
                if name in sim.directives.pressure or mem.pressure:
                    entry["pressure"] = mem.pressure
                if sim.collides(name):
                    report = sim.contacts(name)
                    entry["contact_force"] = float(np.linalg.norm(report.total))
                    entry["contacts"] = report.count
                if name in sim._indent:
                    entry["indentation"] = sim.indentation(name)
                membranes[name] = entry
    finally:
        if bar is not None:
            bar.bar.close()  # a no-op after close(); on an error it ends the bar's line
        if handle is not None:
            handle.close()
        if writer is not None:
            writer.close()
        if renderer is not None:
            renderer.close()
    summary = {
        "scene": sim.path,
        "steps": done,
        "timestep": float(m.opt.timestep),
        "sim_time": float(d.time),
        "wall_time": wall,
        "realtime_factor": float(d.time) / wall if wall > 0 else math.inf,
        "callback": sim.callback,
        "callback_note": sim.callback_note,
        "implicit": sim.implicit,
        "warnings": sim.warnings(),
        "membranes": membranes,
        "table": rows,
    }
    if writer is not None:
        summary.update(video=str(video), frames=writer.frames)
    if interrupted:
        summary.update(interrupted=True, steps_asked=steps)
    return summary


def _timestep_limits(sim) -> dict:
    """``{membrane: largest stable timestep}`` for the scene's integrator (warns once where it is exceeded)."""
    from msmtn_mj.runtime.stability import check_timestep, stable_timestep_for_model

    check_timestep(sim.model, sim.membranes)
    try:
        estimates = stable_timestep_for_model(sim.model, sim.membranes)
    except (ValueError, NotImplementedError):  # a model without a tangent: nothing to estimate from
        return {}
    return {name: float(est.dt_limit) for name, est in estimates.items() if math.isfinite(est.dt_limit)}


def format_summary(summary: dict) -> str:
    """The summary as the short text ``msmtn-mj run`` prints."""
    s = summary
    lines = [
        f"scene            {s['scene']}",
        f"steps            {s['steps']} x {s['timestep']:g} s = {s['sim_time']:.4g} s simulated",
        f"wall time        {s['wall_time']:.3f} s, real-time factor {s['realtime_factor']:.3g} "
        f"({s['callback']} callback{', implicit' if s.get('implicit') else ''}"
        f"{'; ' + s['callback_note'] if s.get('callback_note') else ''})",
    ]  # fmt: skip
    for name, mem in s["membranes"].items():
        extra = "".join(
            f", {label} {mem[key]:.4g}{unit}"
            for key, label, unit in (
                ("pressure", "pressure", " Pa"),
                ("contact_force", "contact force", " N"),
                ("indentation", "indentation", " m"),
            )  # fmt: skip
            if key in mem
        )
        if "contacts" in mem:
            extra += f" ({mem['contacts']} contacts)"
        if mem.get("stable_dt") is not None:
            used = s["timestep"] / mem["stable_dt"]
            extra += f"; stable timestep <= {mem['stable_dt']:.3g} s ({used:.2f} of it used)"
        lines.append(
            f"membrane {name:<8}{mem['model']}, {mem['vertices']} vertices, {mem['triangles']} triangles: "
            f"deflection {mem['deflection']:.4g} m (peak {mem['peak_deflection']:.4g} m), "
            f"elastic energy {mem['energy']:.4g} J{extra}"
        )
    lines.append("MuJoCo warnings  " + (", ".join(f"{k} x{v}" for k, v in s["warnings"].items()) or "none"))
    if "video" in s:
        lines.append(f"video            {s['video']} ({s['frames']} frames)")
    if s.get("interrupted"):
        lines.append(f"interrupted      by Ctrl-C after {s['steps']} of {s['steps_asked']} steps (the figures above)")
    if s["table"]:
        from msmtn_mj.bench.tables import format_table

        lines += ["", format_table(s["table"], list(s["table"][0]))]
    return "\n".join(lines)
