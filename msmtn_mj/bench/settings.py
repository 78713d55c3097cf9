"""What a benchmark run is set to (:class:`Settings`) and the machine it runs on (:func:`machine`).

One settings class for every bench: ``msmtn-mj bench`` (:mod:`msmtn_mj.bench.trade`, :mod:`msmtn_mj.bench.scale`,
:mod:`msmtn_mj.bench.rows`) and ``msmtn-mj bench --truth`` (:mod:`msmtn_mj.bench.truth`,
:meth:`Settings.truth`).
"""

from __future__ import annotations

import math
import os
import platform
from dataclasses import dataclass

import mujoco
import numba
import numpy as np

#: Timesteps of the unconditionally stable variants of ``bench --truth``, s (MuJoCo's default first), and those of
#: its ``--quick`` (which keeps under ~5 minutes on 2 shared cores by leaving out the larger ones).
IMPLICIT_DTS, QUICK_IMPLICIT_DTS = (2e-3, 1e-2, 2e-2), (2e-3,)


@dataclass(frozen=True)
class Settings:
    """Effort of a bench run; ``Settings()`` and :meth:`quick` are ``msmtn-mj bench``'s, :meth:`truth` ``--truth``'s.

    Attributes:
        repeats: timing batches per variant (interleaved; ``--truth``: timing rounds over every configuration of
            a mesh).
        min_seconds: wall time of one timing batch.
        probe_steps: steps of a stability probe.
        rtol: relative width of the stable-timestep bracket.
        settle_rtol: steady-state tolerance (:func:`msmtn_mj.bench.trade.settle`).
        max_time: longest steady-state run, simulated s.
        wall_budget: longest steady-state run, wall s (``--truth``: then the value comes from ``solve_static``).
        implicit_dts: timesteps of the unconditionally stable variants, s (``--truth``).
    """

    repeats: int = 7
    min_seconds: float = 0.2
    probe_steps: int = 300
    rtol: float = 0.02
    settle_rtol: float = 1e-9
    max_time: float = 3.0
    wall_budget: float = math.inf
    implicit_dts: tuple = IMPLICIT_DTS

    @classmethod
    def quick(cls) -> "Settings":
        """The ``--quick`` effort."""
        return cls(repeats=5, min_seconds=0.05, rtol=0.03)

    @classmethod
    def truth(cls, *, quick: bool = False) -> "Settings":
        """The effort of ``bench --truth``: a looser settle tolerance, a wall budget per settling run.

        ``quick``: three timing rounds, 15 s settling budget, the implicit variants at 2 ms only.
        """
        if quick:
            return cls(repeats=3, min_seconds=0.03, settle_rtol=1e-7, wall_budget=15.0, implicit_dts=QUICK_IMPLICIT_DTS)
        return cls(min_seconds=0.1, settle_rtol=1e-7, wall_budget=120.0)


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
    """Context in which MuJoCo's warnings (a diverging run or probe) are collected in :attr:`messages`, not printed.

    The one quiet-MuJoCo context of the benches and tables; the handler installed before is restored on leaving.
    """

    def __enter__(self) -> "Quiet":
        self.previous, self.messages = mujoco.get_mju_user_warning(), []
        mujoco.set_mju_user_warning(self.messages.append)
        return self

    def __exit__(self, *exc):
        mujoco.set_mju_user_warning(self.previous)
