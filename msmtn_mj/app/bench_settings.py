"""What a benchmark run is set to (:class:`Settings`) and the machine it runs on (:func:`machine`).

Shared by :mod:`msmtn_mj.app.bench` and :mod:`msmtn_mj.app.bench_scale`.
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass

import mujoco
import numba
import numpy as np


@dataclass(frozen=True)
class Settings:
    """Effort of a bench run.

    Attributes:
        repeats: timing batches per variant (interleaved).
        min_seconds: wall time of one timing batch.
        probe_steps: steps of a stability probe.
        rtol: relative width of the stable-timestep bracket.
        settle_rtol: steady-state tolerance (module docstring).
        max_time: longest steady-state run, simulated s.
    """

    repeats: int = 7
    min_seconds: float = 0.2
    probe_steps: int = 300
    rtol: float = 0.02
    settle_rtol: float = 1e-9
    max_time: float = 3.0

    @classmethod
    def quick(cls) -> "Settings":
        """The ``--quick`` effort."""
        return cls(repeats=5, min_seconds=0.05, rtol=0.03)


def machine() -> dict:
    """CPU, cores, load and versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None
    return {"cpu": cpu, "cores": os.cpu_count(), "load": load, "mujoco": mujoco.__version__,
            "numba": numba.__version__, "numpy": np.__version__, "python": platform.python_version()}  # fmt: skip


class Quiet:
    """Context in which MuJoCo's warnings (a diverging run or probe) are dropped instead of printed."""

    def __enter__(self):
        self.previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(lambda msg: None)

    def __exit__(self, *exc):
        mujoco.set_mju_user_warning(self.previous)
