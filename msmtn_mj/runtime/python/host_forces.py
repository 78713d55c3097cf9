"""The host's forces that are known at the passive stage: what the implicit step takes at the current step.

MuJoCo calls the passive callback inside ``mj_fwdVelocity``, after the positions, velocities and its own passive
forces are computed and before ``qfrc_bias`` (``mj_rne``, after the callback), the actuator forces and the
constraint solve. Of the forces that will then act on the vertices, these are fixed by the state already and are
computed here from it, as MuJoCo will compute them:

- gravity and the velocity-product (bias) forces: ``-mj_rne(flg_acc=0)``;
- ``qfrc_applied`` and ``xfrc_applied`` (each body's wrench at its centre of mass, ``mj_applyFT``);
- MuJoCo's passive forces except damping, ``qfrc_passive - qfrc_damper`` (springs, gravity compensation, fluid
  forces, a callback chained before this package's); damping is velocity-implicit in MuJoCo's integrators and stays
  in the lagged estimate (:mod:`msmtn_mj.runtime.python.implicit`).

What still lags (measured from the previous step's velocity change): actuator and tendon forces, the parent's
acceleration (the vertices are its children), damping, and constraint rows the step does not hold.
:func:`msmtn_mj.runtime.native.callback` computes the same natively (``tests/test_host_forces.py`` ties them).
"""

from __future__ import annotations

import mujoco
import numpy as np


def applied_forces(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """``(nv,) float`` gravity and bias forces, ``qfrc_applied`` and ``xfrc_applied`` as MuJoCo will apply them.

    :func:`known_forces` less the passive forces; valid inside the passive callback and after a step.
    """
    out = np.zeros(m.nv)
    mujoco.mj_rne(m, d, 0, out)
    out *= -1.0
    out += d.qfrc_applied
    for body in np.flatnonzero(np.any(d.xfrc_applied != 0.0, axis=1)):
        wrench = d.xfrc_applied[body]
        mujoco.mj_applyFT(m, d, wrench[:3].copy(), wrench[3:].copy(), d.xipos[body].copy(), int(body), out)
    return out


def known_forces(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """``(nv,) float`` the generalised forces the host has fixed by the passive stage (module docstring).

    Call it inside the passive callback before this package adds its own forces to ``qfrc_passive``.
    """
    return HostForces(m, d).known


class HostForces:
    """The host's forces at the passive stage of one callback call, evaluated once for all its membranes.

    ``mj_rne`` is the costly part (:func:`applied_forces`): it runs on first use only, at most once per call however
    many membranes read it. Build it before this package adds its forces to ``qfrc_passive``.
    """

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData):
        self._m, self._d = m, d
        self._passive = d.qfrc_passive - d.qfrc_damper  # MuJoCo's passive forces less damping, ours not yet in
        self._applied = None

    @property
    def applied(self) -> np.ndarray:
        """``(nv,) float`` :func:`applied_forces` (read only)."""
        if self._applied is None:
            self._applied = applied_forces(self._m, self._d)
            self._applied.flags.writeable = False
        return self._applied

    @property
    def known(self) -> np.ndarray:
        """``(nv,) float`` :func:`known_forces` as they were when this object was built."""
        return self.applied + self._passive
