r"""The ring-down of ``drum-frequency`` (:mod:`msmtn_mj.bench.truth_cases`): a frequency from a MuJoCo run.

Every model starts from the continuum fundamental mode of a clamped disk, ``A R J0(j01 r / R)``, at rest and
undamped; the centre's zero crossings over :data:`RING_PERIODS` periods give the frequency
(:func:`crossing_frequency`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.special import j0, jn_zeros

from msmtn_mj.bench import cases as bc
from msmtn_mj.bench.settings import Quiet

#: The ring-down: initial amplitude / radius (its own stretching shifts the frequency by ~E (A / R)^2 / sigma,
#: 1e-6), and the periods its zero crossings span.
RING_AMPLITUDE, RING_PERIODS = 1e-4, 3
#: Longest ring-down, in closed-form periods (a run that found too few crossings by then has no value).
RING_MAX_PERIODS = 3 * (RING_PERIODS + 1)


@dataclass
class Run:
    """A MuJoCo run of one configuration: the measured value, whether it settled, the timing snapshot.

    ``note``: why a run that did not diverge ended without its full measurement (e.g. a ring-down cut at its wall
    budget), else ``None``.
    """

    value: float
    settled: bool
    steps: int
    wall_s: float
    snapshot: np.ndarray = field(repr=False)
    note: str | None = None


def crossing_frequency(t: np.ndarray, z: np.ndarray) -> tuple[float, int]:
    """Frequency (Hz) from the zero crossings of ``z (k,)`` at times ``t (k,)``, and the number of crossings.

    Crossings are interpolated linearly between samples; the half period is the least-squares slope of the
    crossing times against their index. ``nan`` with fewer than three crossings.
    """
    k = np.flatnonzero(np.sign(z[1:]) * np.sign(z[:-1]) < 0)
    times = t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])
    if len(times) < 3:
        return math.nan, len(times)
    half = np.polyfit(np.arange(len(times)), times, 1)[0]
    return 0.5 / half, len(times)


def ring_down(sc: bc.Scene, level, dt: float, settings, *, radius: float, frequency: float) -> object:
    """A :class:`Run` of a disk drum's ring-down: released from its mode shape, the centre's zero crossings.

    The free vertices start at ``A R J0(j01 r / R)`` (:data:`RING_AMPLITUDE`, ``R = radius``, the disk centred at
    the origin), at rest, no load (``level``: a :class:`~msmtn_mj.bench.truth_cases.Level`); the run stops
    after ``2 RING_PERIODS + 1`` zero crossings of the centre (``RING_PERIODS`` periods), after
    :data:`RING_MAX_PERIODS` periods of the expected ``frequency`` (Hz), or at ``settings.wall_budget`` s of wall
    time (then the value is that of the crossings found, if at least three, ``settled`` is false and ``note``
    says so); the timing snapshot is the state at the first crossing.
    """
    m, d = sc.model, sc.data
    m.opt.timestep = dt
    m.opt.gravity[:] = 0.0
    mujoco.mj_resetData(m, d)
    x = level.case.mesh.vertices[sc.free]
    d.qpos[sc.qadr[:, 2]] = RING_AMPLITUDE * radius * j0(jn_zeros(0, 1)[0] * np.linalg.norm(x[:, :2], axis=1) / radius)
    adr = int(sc.qadr[int(np.flatnonzero(sc.free == level.case.centre)[0]), 2])
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    snapshot = np.zeros(mujoco.mj_stateSize(m, spec))
    steps = math.ceil(RING_MAX_PERIODS / frequency / dt)
    z, want, found = np.zeros(steps + 1), 2 * RING_PERIODS + 1, 0
    z[0] = d.qpos[adr]
    with sc.forces(), Quiet(), np.errstate(all="ignore"):
        t0 = time.perf_counter()
        for i in range(1, steps + 1):
            mujoco.mj_step(m, d)
            z[i] = d.qpos[adr]
            if not math.isfinite(z[i]):
                break
            if z[i] * z[i - 1] < 0.0:
                found += 1
                if found == 1:
                    mujoco.mj_getState(m, d, snapshot, spec)
                if found == want:
                    break
            if time.perf_counter() - t0 > settings.wall_budget:
                break
        wall = time.perf_counter() - t0
    z = z[: i + 1]
    if not np.all(np.isfinite(z)):
        return Run(math.nan, False, i, wall, snapshot)
    value, note = crossing_frequency(dt * np.arange(len(z)), z)[0], None
    if found < want:
        note = (f"ring-down cut after {found} zero crossings ({wall:.0f} s wall, {i * dt:.3g} s simulated): "
                + ("frequency from those" if found >= 3 else "no frequency"))  # fmt: skip
    return Run(value, found == want, i, wall, snapshot, note)
