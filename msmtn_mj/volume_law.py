r"""Volume laws for MuJoCo runs: the pressure of an enclosed gas, or of a prescribed volume, from the current state.

A membrane given a volume law (``membrane.volume_control = law``) has its follower pressure set, on every call of
either callback (:mod:`msmtn_mj.runtime.python.callback`, :mod:`msmtn_mj.runtime.native.callback`), from its enclosed
volume

.. math:: V(x) = V_c + \tfrac16 \sum_e x_i \cdot (x_j \times x_k)

at the current state, in the membrane frame (``V_c`` a rigid cavity's volume, ``cavity``); the pressure's nodal
forces are then ``p dV/dx`` (:mod:`msmtn_mj.loads`). Two laws:

- :class:`GasLaw`: an enclosed gas, :math:`p + p_a = (p_{ref} + p_a) (V_{ref} / V)^\gamma` in gauge pressures
  (the polytropic law holds for the absolute pressure; ``p_a`` the ambient one, ``ambient=``; isothermal
  ``gamma = 1``, adiabatic 1.4); ``v_ref=None`` closes the gas in at the first evaluation (the volume then, at
  ``p_ref``). The default ``ambient=0`` is a gas with vacuum outside (``p_ref`` absolute); air at sea level is
  ``ambient=101325``, a gas about ``(p_ref + p_a) / p_ref`` times stiffer.
- :class:`VolumeTarget`: a prescribed volume ``V*``, held by the stiff penalty :math:`p = K (V^* - V) / V^*` (the
  pressure as its multiplier; at rest the state is an equilibrium at the pressure and volume it reports).

Both report the last evaluation (``law.volume``, ``law.pressure``), so a run can log its pressure-volume curve.
Their numbers live in one float64 array (:data:`LAW`) that the native callback reads and writes on every call:
parameters changed while running (``law.target = ...``) reach it at its next call. With several ``mjData`` stepped
at once (``mujoco.rollout``), the reported pair is the last one written, and a gas with ``v_ref=None`` is closed in
once, by the first evaluation on any of them (give ``v_ref`` for runs that must not depend on each other).

**Stability** (docs/rubber.md, "Volume control in MuJoCo"). The law's stiffness :math:`-dp/dV\, g g^T`
(:math:`g = dV/dx`) is integrated explicitly in both callbacks, the implicit step included (the pressure is an
explicit load there, lagged into its prediction). Its one mode has :math:`\omega^2 = k_V \sum_i |g_i|^2 / m_i`,
:math:`k_V = \gamma (p + p_a) / V` for the gas (a warning when :math:`h^2 \omega^2 > 4` at install, at rest) and
:math:`K / V^*` for the target: ``stiffness=None`` takes :math:`h^2 \omega^2 =` :data:`PENALTY_H2W2` at the
target, a given one above :data:`MAX_H2W2` is refused. The implicit step refuses :class:`VolumeTarget`: its exact
multiplier (a bordered Newton solve) is not built.
"""

from __future__ import annotations

import math
import warnings
from collections import namedtuple

import numpy as np

from msmtn_mj import validation

__all__ = ["LAW", "VOLUME_CELLS", "GasLaw", "VolumeTarget", "check_mesh", "enclosed_volume"]

#: Per-membrane list of one-element int64 arrays (the law-cell addresses native callbacks read) that a handle's
#: ``volume_control`` setter writes, as ``pressure_cells`` for its pressure.
VOLUME_CELLS = "volume_cells"

#: The law's float64 cells: kind (:data:`KIND_GAS`, :data:`KIND_TARGET`), the gas' ``p_ref``, ``v_ref`` (0: close
#: it in at the first evaluation), ``gamma``; the target volume and the penalty stiffness; the cavity volume; the last
#: evaluation's volume and pressure.
LAW = namedtuple("Law", "kind p_ref v_ref gamma target stiffness cavity volume pressure ambient size")(*range(11))
KIND_GAS, KIND_TARGET = 1.0, 2.0
#: ``stiffness=None``: the penalty mode's :math:`h^2 \omega^2` at the target volume (its explicit limit is 4).
PENALTY_H2W2 = 1.0
#: A given stiffness whose mode has :math:`h^2 \omega^2` above this at the target is refused (the limit 4, less
#: 10 % in the timestep for the growth of the membrane's own stiffness along the mode).
MAX_H2W2 = 4.0 * 0.9**2
#: An open mesh's held boundary must lie in a plane through the membrane frame's origin within this share of the
#: mesh's size (its swept volume is then the one between membrane and that plane).
PLANE_RTOL = 1e-9


def enclosed_volume(x: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume ``sum x_i . (x_j x x_k) / 6`` swept from the origin by ``triangles (m, 3)`` at ``x (n, 3)``."""
    p = np.asarray(x, dtype=np.float64)[triangles]
    return float(np.einsum("mi,mi->", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0)


def check_mesh(mesh, free: np.ndarray, name: str = "membrane") -> None:
    """Refuse a mesh whose enclosed volume a volume law cannot use (``ValueError`` naming the membrane).

    Closed meshes pass; an open one only with every boundary vertex fixed (not in ``free (f,) int``) and the boundary
    in a plane through the membrane frame's origin (a membrane on a rigid cavity: give its volume as ``cavity``).
    """
    boundary = mesh.boundary_vertices()
    if len(boundary) == 0:
        return
    loose = np.intersect1d(boundary, free)
    if len(loose):
        raise ValueError(
            f"{name}: volume control needs a closed mesh or a membrane whose whole boundary is fixed (on a rigid "
            f"cavity); boundary vertex {int(loose[0])} is free ({len(loose)} of {len(boundary)} are)"
        )
    pts = mesh.vertices[boundary]
    size = float(np.ptp(mesh.vertices, axis=0).max())
    normal = np.linalg.svd(pts, full_matrices=False)[2][-1]  # the best plane through the origin
    off = float(np.abs(pts @ normal).max())
    if off > PLANE_RTOL * size:
        raise ValueError(
            f"{name}: volume control on an open mesh needs its fixed boundary in a plane through the membrane "
            f"frame's origin (the cavity's lid); the boundary is {off:.3g} off the best such plane"
        )


class _Law:
    """What both laws share: the cells, the readout, the evaluation and the stability check."""

    kind = 0.0

    def __init__(self, cavity: float):
        self.cells = np.zeros(LAW.size)
        self.cells[LAW.kind] = self.kind
        self.cells[LAW.cavity] = validation.finite_number("cavity", cavity, minimum=0.0)
        self.cells[LAW.volume] = self.cells[LAW.pressure] = math.nan

    @property
    def volume(self) -> float:
        """The enclosed volume at the last evaluation (``nan`` before the first)."""
        return float(self.cells[LAW.volume])

    @property
    def pressure(self) -> float:
        """The pressure at the last evaluation (``nan`` before the first)."""
        return float(self.cells[LAW.pressure])

    def pressure_at(self, volume: float) -> float:
        """The law's pressure at enclosed volume ``volume`` (cavity included); no state is changed."""
        raise NotImplementedError

    def evaluate(self, x: np.ndarray, triangles: np.ndarray) -> float:
        """The pressure at positions ``x (n, 3)`` (membrane frame), recorded as the last evaluation.

        Raises:
            RuntimeError: a gas whose enclosed volume is not positive (a collapsed or inverted membrane).
        """
        volume = self.cells[LAW.cavity] + enclosed_volume(x, triangles)
        if self.kind == KIND_GAS and not volume > 0.0:
            raise RuntimeError(f"the gas' enclosed volume is {volume:.6g}, not > 0: the membrane has collapsed")
        if self.kind == KIND_GAS and self.cells[LAW.v_ref] <= 0.0:
            self.cells[LAW.v_ref] = volume  # closed in now
        p = self.pressure_at(volume)
        self.cells[LAW.volume], self.cells[LAW.pressure] = volume, p
        return p

    def attach(self, mesh, plan, timestep: float, *, implicit: bool, name: str = "membrane") -> None:
        """Check the law on a membrane stepped at ``timestep``: its mesh, the implicit step, its mode's stability.

        ``plan``: the membrane's :class:`~msmtn_mj.runtime.membrane.Plan` (rest positions, free vertices, masses).
        """
        check_mesh(mesh, plan.free, name)
        rest = self.cells[LAW.cavity] + enclosed_volume(plan.rest, mesh.triangles)
        if not rest > 0.0:
            raise ValueError(
                f"{name}: the enclosed volume at rest is {rest:.6g}, not > 0 (triangles ordered inward, or a flat "
                "membrane on no cavity: give the cavity's volume)"
            )
        g = _gradient(plan.rest, mesh.triangles)[plan.free]
        share = float(np.sum(np.sum(g * g, axis=1) / plan.mass))  # sum |g_i|^2 / m_i at rest
        self._check_mode(share, rest, float(timestep), implicit, name)

    def _check_mode(self, share, rest, h, implicit, name) -> None:
        raise NotImplementedError


def _gradient(x, triangles) -> np.ndarray:
    """``(n, 3)`` gradient of :func:`enclosed_volume`: corner ``a`` gets ``x_b x x_c / 6``."""
    p = np.asarray(x, dtype=np.float64)[triangles]
    ge = np.cross(np.roll(p, -1, axis=1), np.roll(p, -2, axis=1)) / 6.0
    out = np.zeros((len(x), 3))
    for a in range(3):
        np.add.at(out, triangles[:, a], ge[:, a])
    return out


class GasLaw(_Law):
    r"""An enclosed gas: :math:`p + p_a = (p_{ref} + p_a) (V_{ref} / V)^\gamma` (module docstring).

    Args:
        p_ref: the pressure at ``v_ref`` (Pa, gauge: the load on the membrane).
        ambient: the ambient pressure ``p_a`` outside (Pa, ``>= 0``): 0, the default, is vacuum (``p_ref`` then
            absolute); 101325 is air at sea level.
        v_ref: the volume at ``p_ref`` (m^3, cavity included); ``None``: the volume at the first evaluation.
        gamma: the polytropic exponent (1 isothermal, 1.4 adiabatic air), ``> 0``.
        cavity: a rigid cavity's volume added to the membrane's swept volume (m^3, ``>= 0``).

    Raises:
        ValueError: ``p_ref`` not finite, ``v_ref <= 0``, ``gamma <= 0``, ``ambient < 0``, ``p_ref + ambient <= 0``
            or ``cavity < 0`` (named).
    """

    kind = KIND_GAS

    def __init__(self, p_ref: float, *, v_ref: float | None = None, gamma: float = 1.0, cavity: float = 0.0,
                 ambient: float = 0.0):  # fmt: skip
        super().__init__(cavity)
        self.cells[LAW.p_ref] = validation.finite_number("p_ref", p_ref)
        ambient = validation.finite_number("ambient", ambient)
        if not ambient >= 0.0:
            raise ValueError(f"ambient must be a pressure >= 0 (Pa; 101325: air at sea level), got {ambient!r}")
        if ambient > 0.0 and not p_ref + ambient > 0.0:
            raise ValueError(f"p_ref + ambient must be > 0 (an absolute gas pressure), got {p_ref!r} + {ambient!r}")
        self.cells[LAW.ambient] = ambient
        if v_ref is not None:
            v_ref = validation.finite_number("v_ref", v_ref)
            if not v_ref > 0.0:
                raise ValueError(f"v_ref must be a volume > 0 (or None: the first evaluation's), got {v_ref!r}")
            self.cells[LAW.v_ref] = v_ref
        gamma = validation.finite_number("gamma", gamma)
        if not gamma > 0.0:
            raise ValueError(f"gamma must be > 0 (1 isothermal, 1.4 adiabatic), got {gamma!r}")
        self.cells[LAW.gamma] = gamma

    @property
    def v_ref(self) -> float | None:
        """The volume at ``p_ref`` (``None`` until the gas is closed in)."""
        v = float(self.cells[LAW.v_ref])
        return v if v > 0.0 else None

    def pressure_at(self, volume: float) -> float:
        r""":math:`(p_{ref} + p_a) (V_{ref} / V)^\gamma - p_a`."""
        v_ref = self.cells[LAW.v_ref] if self.cells[LAW.v_ref] > 0.0 else volume
        pa = self.cells[LAW.ambient]
        return float((self.cells[LAW.p_ref] + pa) * (v_ref / volume) ** self.cells[LAW.gamma] - pa)

    def _check_mode(self, share, rest, h, implicit, name) -> None:
        v_ref = self.v_ref or rest
        pa = self.cells[LAW.ambient]  # the stiffness is the absolute pressure's
        p = (abs(self.cells[LAW.p_ref]) + pa) * max(1.0, (v_ref / rest) ** self.cells[LAW.gamma])
        h2w2 = h * h * self.cells[LAW.gamma] * p / rest * share
        if h2w2 > 4.0:
            warnings.warn(
                f"{name}: the gas law's stiffness is explicit and its mode needs h^2 w^2 < 4, has {h2w2:.3g} at "
                f"rest at timestep {h:g} s; lower the timestep",
                stacklevel=3,
            )


class VolumeTarget(_Law):
    r"""A prescribed enclosed volume ``V*``, the pressure :math:`p = K (V^* - V) / V^*` its multiplier.

    Args:
        volume: the target ``V*`` (m^3, cavity included, ``> 0``); settable while running (:attr:`target`).
        stiffness: ``K`` (Pa per unit volume strain); ``None``: as stiff as the timestep allows
            (:data:`PENALTY_H2W2`, module docstring), set when the membrane is installed.
        cavity: a rigid cavity's volume added to the membrane's swept volume (m^3, ``>= 0``).

    Raises:
        ValueError: ``volume <= 0``, ``stiffness <= 0`` or ``cavity < 0`` (named).
    """

    kind = KIND_TARGET

    def __init__(self, volume: float, *, stiffness: float | None = None, cavity: float = 0.0):
        super().__init__(cavity)
        self.target = volume
        self._given = None
        if stiffness is not None:
            stiffness = validation.finite_number("stiffness", stiffness)
            if not stiffness > 0.0:
                raise ValueError(f"stiffness must be > 0 (or None: as stiff as the timestep allows), got {stiffness!r}")
            self._given = self.cells[LAW.stiffness] = stiffness

    @property
    def target(self) -> float:
        """The prescribed volume ``V*`` (read by the callbacks on every call)."""
        return float(self.cells[LAW.target])

    @target.setter
    def target(self, value: float) -> None:
        value = validation.finite_number("volume", value)
        if not value > 0.0:
            raise ValueError(f"the target volume must be > 0, got {value!r}")
        self.cells[LAW.target] = value

    @property
    def stiffness(self) -> float:
        """``K`` (0 until set by the install when not given)."""
        return float(self.cells[LAW.stiffness])

    def pressure_at(self, volume: float) -> float:
        """:math:`K (V^* - V) / V^*`."""
        target = self.cells[LAW.target]
        return float(self.cells[LAW.stiffness] * (target - volume) / target)

    def _check_mode(self, share, rest, h, implicit, name) -> None:
        if implicit:
            raise ValueError(
                f"{name}: a VolumeTarget is not available with the implicit step (its multiplier would need a "
                "bordered Newton solve, not built); use the explicit callback, or a GasLaw"
            )
        target = self.cells[LAW.target]
        share *= (target / rest) ** (4.0 / 3.0)  # |g|^2 grows as the area squared: V^(4/3) on a similar shape
        per_k = h * h * share / target  # h^2 w^2 per unit K
        if self._given is None:
            self.cells[LAW.stiffness] = PENALTY_H2W2 / per_k
        elif self._given * per_k > MAX_H2W2:
            raise ValueError(
                f"{name}: VolumeTarget stiffness {self._given:.6g} is above what the explicit step holds at timestep "
                f"{h:g} s (h^2 w^2 = {self._given * per_k:.3g} > {MAX_H2W2:g}); at most {MAX_H2W2 / per_k:.6g}, "
                "or stiffness=None"
            )
