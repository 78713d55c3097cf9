r"""Run directives of a scene: the custom text :data:`RUN_TEXT` read by :func:`read_directives`.

A scene may carry run directives in a custom text named :data:`RUN_TEXT`, whitespace-separated fields in the
format of :mod:`msmtn_mj.scene.declaration`:

=========================  ==========================================================================
``steps=N``                steps when the caller gives none (default :data:`msmtn_mj.app.runner.DEFAULT_STEPS`)
``xfrc:BODY=fx,fy,fz``     constant world-frame force (and optional torque ``,tx,ty,tz``) on a body,
                           e.g. a membrane vertex body ``square_60`` (``xfrc_applied``)
``pressure:NAME=SCHED``    follower pressure schedule of membrane ``NAME`` (Pa)
``ctrl:ACTUATOR=SCHED``    control schedule of an actuator
``indent:NAME=GEOM``       report how deep the sphere geom ``GEOM`` is below membrane ``NAME``'s rest
                           plane (the ``z = mean`` plane of its rest mesh in the membrane frame;
                           negative: above it), e.g. a fingertip pressing a drum
``table=N``                print ``N`` rows sampled evenly over the run: time, scheduled values,
                           actuator forces, and per membrane its deflection, contact force and
                           indentation
=========================  ==========================================================================

A schedule ``SCHED`` of time ``t`` (s) is a number (constant), ``ramp(v0,v1,t0,t1)`` (``v0`` until ``t0``,
linear to ``v1`` at ``t1``, then held) or ``sine(offset,amplitude,frequency[,t0])`` (``offset`` until ``t0``,
then ``offset + amplitude sin(2 pi frequency (t - t0))``). Schedules are applied before every step.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import mujoco
import numpy as np

from msmtn_mj.scene.declaration import parse_fields, parse_floats
from msmtn_mj.scene.mjcf_checks import near_miss

#: Name of the custom text holding run directives.
RUN_TEXT = "msmtn-run"


class RunError(RuntimeError):
    """A scene cannot be run as asked (no display for the viewer, no renderer for a video, bad directive)."""


@dataclass(frozen=True)
class Schedule:
    """A value over time: ``kind`` is ``"constant"``, ``"ramp"`` or ``"sine"`` (module docstring)."""

    kind: str
    args: tuple[float, ...]

    def __call__(self, t: float) -> float:
        """The value at time ``t``."""
        a = self.args
        if self.kind == "constant":
            return a[0]
        if self.kind == "ramp":
            v0, v1, t0, t1 = a
            s = 1.0 if t >= t1 else 0.0 if t <= t0 else (t - t0) / (t1 - t0)
            return v0 + s * (v1 - v0)
        offset, amplitude, frequency, t0 = a
        return offset if t < t0 else offset + amplitude * math.sin(2.0 * math.pi * frequency * (t - t0))

    @classmethod
    def parse(cls, text: str, *, where: str) -> "Schedule":
        """A schedule from ``N``, ``ramp(v0,v1,t0,t1)`` or ``sine(offset,amplitude,frequency[,t0])``."""
        match = re.fullmatch(r"(ramp|sine)\((.*)\)", text)
        if match is None:
            return cls("constant", tuple(parse_floats(text, key=where, where=where, size=1)))
        kind, args = match.group(1), parse_floats(match.group(2), key=where, where=where)
        if kind == "ramp" and (args.size != 4 or not args[3] > args[2]):
            raise RunError(f"{where}: ramp takes v0,v1,t0,t1 with t1 > t0, got {text!r}")
        if kind == "sine":
            if args.size not in (3, 4):
                raise RunError(f"{where}: sine takes offset,amplitude,frequency[,t0], got {text!r}")
            args = np.append(args, 0.0) if args.size == 3 else args
        return cls(kind, tuple(float(v) for v in args))


@dataclass
class Directives:
    """Run directives of a scene (module docstring)."""

    steps: int | None = None
    xfrc: dict[str, np.ndarray] = field(default_factory=dict)
    pressure: dict[str, Schedule] = field(default_factory=dict)
    ctrl: dict[str, Schedule] = field(default_factory=dict)
    indent: dict[str, str] = field(default_factory=dict)
    table: int = 0


def read_directives(model: mujoco.MjModel) -> Directives:
    """The :data:`RUN_TEXT` directives of a compiled model (empty ones when it has none)."""
    out = Directives()
    tid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, RUN_TEXT)
    if tid < 0:
        for i in range(model.ntext):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TEXT, i) or ""
            if near_miss(name, RUN_TEXT):
                raise RunError(
                    f"custom text {name!r} is not read: the run directives text is named {RUN_TEXT!r} "
                    f"(rename it; as written its loads and schedules would be ignored)"
                )
        return out
    adr, size = int(model.text_adr[tid]), int(model.text_size[tid])
    data = bytes(model.text_data[adr : adr + size]).split(b"\x00", 1)[0].decode("utf-8")
    where = f"custom text {RUN_TEXT!r}"
    try:
        for key, value in parse_fields(data, where=where).items():
            kind, _, target = key.partition(":")
            here = f"{where}, {key}"
            if kind in ("steps", "table") and not target:
                if not re.fullmatch(r"\d+", value):
                    raise RunError(f"{here}: expected a whole number, got {value!r}")
                setattr(out, kind, int(value))
            elif kind == "xfrc" and target:
                wrench = parse_floats(value, key=key, where=where)
                if wrench.size not in (3, 6):
                    raise RunError(f"{here}: expected fx,fy,fz[,tx,ty,tz], got {value!r}")
                out.xfrc[target] = np.concatenate([wrench, np.zeros(6 - wrench.size)])
            elif kind in ("pressure", "ctrl") and target:
                getattr(out, kind)[target] = Schedule.parse(value, where=here)
            elif kind == "indent" and target:
                out.indent[target] = value
            else:
                raise RunError(f"{where}: unknown directive {key!r} (steps, table, xfrc:, pressure:, ctrl:, indent:)")
    except ValueError as exc:
        raise RunError(str(exc)) from None
    return out
