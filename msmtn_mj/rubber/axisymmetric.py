r"""The inflated clamped circular membrane of a rubber law, axisymmetric: a shooting solve of its equilibrium ODEs.

A flat disk of rest radius ``a`` and thickness ``t``, clamped at its rim, inflated by a follower pressure ``p``.
With the rest radius ``R`` as the coordinate, the meridional and hoop stretches ``l1, l2`` (``r = l2 R``) and the
slope angle ``theta`` of the meridian, the strain energy per rest volume ``W(l1, l2)`` of the law (its
``w(T, D)`` at ``T = l1^2 + l2^2``, ``D = l1^2 l2^2``: :func:`stretch_derivatives`) gives the nominal tensions
per unit rest thickness ``W_1, W_2`` and the true ones ``t1 = W_1 / l2``, ``t2 = W_2 / l1``. Equilibrium along the
meridian and normal to it (Adkins & Rivlin 1952; Hart-Smith & Crisp 1967), with :math:`\hat p = p a / t` on the
unit disk:

.. math::
    (R\,W_1)' = W_2 \cos\theta,\qquad t_1 \kappa_1 + t_2 \kappa_2 = \hat p,\qquad
    \kappa_1 = \theta' / l_1,\ \kappa_2 = \sin\theta / r,\qquad r' = l_1 \cos\theta,

so :math:`l_2' = (l_1 \cos\theta - l_2) / R`, :math:`l_1' = (W_2 \cos\theta - W_1 - R W_{12} l_2') / (R W_{11})`,
:math:`\theta' = (\hat p\, l_1 l_2 - W_2 \sin\theta / R) / W_1`. From the pole (equal stretches ``lambda_0``, a
spherical cap: :math:`\theta \approx \hat p \lambda_0^2 R / (2 W_1)`) the ODEs are integrated to ``R = 1``; the
clamped rim needs :math:`l_2(1) = 1`. :func:`pressure_at_stretch` finds the pressure of a pole stretch (on every
branch, through the pressure maximum), :func:`inflate` the pole stretch of a pressure on the rising branch.

Nothing here uses a mesh: it is the reference of ``bench --truth``'s ``rubber-disk`` cases and of the FE inflation
tests (``docs/rubber.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from msmtn_mj.rubber.laws import Law

#: Integration tolerance of the shooting: halving it changes the pressure and the pole height by ~1e-12 relative
#: (1e-9 instead: 1.5e-10), far below the FE errors the solution is compared with.
ODE_RTOL = 1e-11
#: The integration starts this far (rest radius, unit disk) from the pole, where the ODEs are 0/0.
POLE_OFFSET = 1e-6
#: Root tolerance of the rim condition ``l2(1) = 1`` (in the pressure, relative; in the pole stretch, absolute).
ROOT_TOL = 1e-13
#: :func:`inflate` scans pole stretches ``1 + s`` from this ``s`` by the factor :data:`SCAN_FACTOR` to bracket its
#: root, and gives up at :data:`MAX_POLE_STRETCH` (far past the pressure maximum of every law here).
SCAN_START, SCAN_FACTOR, MAX_POLE_STRETCH = 1e-7, 1.25, 6.0


@dataclass(frozen=True)
class InflatedDisk:
    """The axisymmetric equilibrium of a clamped disk at one pressure.

    Attributes:
        pressure: the follower pressure ``p``.
        pole_stretch: the stretch ``lambda_0`` at the pole (equal in both directions there).
        pole_height: the pole's rise above the rim plane.
        volume: the volume enclosed between the membrane and the rim plane.
    """

    pressure: float
    pole_stretch: float
    pole_height: float
    volume: float

    @property
    def thickness_stretch(self) -> float:
        """The thickness stretch at the pole, ``lambda_0^-2`` (incompressible)."""
        return self.pole_stretch**-2


def stretch_derivatives(law: Law, l1, l2) -> tuple:
    r"""``(W_1, W_2, W_11, W_12)``, ``(k,) float`` each: the derivatives of :math:`W(\lambda_1, \lambda_2)`.

    :math:`W = w(T, D)` at :math:`T = \lambda_1^2 + \lambda_2^2`, :math:`D = \lambda_1^2 \lambda_2^2`:

    .. math::
        W_1 = 2\lambda_1 (w_T + \lambda_2^2 w_D),\qquad
        W_{11} = 2 (w_T + \lambda_2^2 w_D) + 4 \lambda_1^2 (w_{TT} + 2 \lambda_2^2 w_{TD} + \lambda_2^4 w_{DD}),

        W_{12} = 4 \lambda_1 \lambda_2 (w_{TT} + T w_{TD} + w_D + D\, w_{DD}),

    and ``W_2`` with the stretches swapped (the law's :meth:`~msmtn_mj.rubber.Law.derivatives`). ``l1, l2``:
    ``(k,) float`` stretches (or scalars).
    """
    l1, l2 = np.atleast_1d(np.asarray(l1, dtype=np.float64)), np.atleast_1d(np.asarray(l2, dtype=np.float64))
    a, b = l1 * l1, l2 * l2
    _, w_t, w_d, w_tt, w_td, w_dd = law.derivatives(a + b, a * b)
    w1 = 2.0 * l1 * (w_t + b * w_d)
    w2 = 2.0 * l2 * (w_t + a * w_d)
    w11 = 2.0 * (w_t + b * w_d) + 4.0 * a * (w_tt + 2.0 * b * w_td + b * b * w_dd)
    w12 = 4.0 * l1 * l2 * (w_tt + (a + b) * w_td + w_d + a * b * w_dd)
    return w1, w2, w11, w12


def _integrate(law: Law, lam0: float, p: float, dense: bool = False):
    """The ``solve_ivp`` solution of the unit disk from the pole at ``lam0`` under ``p`` (``p a / t``).

    ``y = (l1, l2, theta, drop below the pole, volume)``; a profile that closes on itself or folds over (too high a
    pressure for this pole stretch) ends early (``status`` 1).
    """

    def rhs(rr, y):
        l1, l2, th = y[0], y[1], y[2]
        w1, w2, w11, w12 = (float(v[0]) for v in stretch_derivatives(law, l1, l2))
        c, s = math.cos(th), math.sin(th)
        dl2 = (l1 * c - l2) / rr
        dl1 = (w2 * c - w1 - rr * w12 * dl2) / (rr * w11)
        dth = (p * l1 * l2 - w2 * s / rr) / w1
        return [dl1, dl2, dth, l1 * s, math.pi * (l2 * rr) ** 2 * l1 * s]

    def runaway(rr, y):
        return min(y[1] - 0.05, math.pi - y[2])

    runaway.terminal = True
    r0 = POLE_OFFSET
    slope = p * lam0 * lam0 / (2.0 * float(stretch_derivatives(law, lam0, lam0)[0][0]))
    return solve_ivp(rhs, (r0, 1.0), [lam0, lam0, slope * r0, 0.0, 0.0], method="DOP853", rtol=ODE_RTOL,
                     atol=1e-14, events=runaway, dense_output=dense)  # fmt: skip


def _shoot(law: Law, lam0: float, p: float):
    """``(l2(1) - 1, y(1))`` of :func:`_integrate`; ``(-1, None)`` for a profile that ran away."""
    sol = _integrate(law, lam0, p)
    if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
        return -1.0, None
    return float(sol.y[1, -1] - 1.0), sol.y[:, -1]


def _result(law, lam0, p_hat, radius, thickness) -> InflatedDisk:
    y = _shoot(law, lam0, p_hat)[1]
    return InflatedDisk(p_hat * thickness / radius, float(lam0), float(y[3]) * radius, float(y[4]) * radius**3)


def _check(law, radius, thickness):
    if not isinstance(law, Law):
        raise TypeError(f"law must be a msmtn_mj.rubber law, got {law!r}")
    for name, v in (("radius", radius), ("thickness", thickness)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
            raise ValueError(f"{name} must be a positive finite number, got {v!r}")


def pressure_at_stretch(law: Law, pole_stretch: float, *, radius: float = 1.0, thickness: float = 1.0) -> InflatedDisk:
    """The equilibrium whose pole stretch is ``pole_stretch`` (> 1), on any branch (through the pressure maximum).

    Raises:
        ValueError: a pole stretch not above 1, a bad radius or thickness.
    """
    _check(law, radius, thickness)
    if not (math.isfinite(pole_stretch) and pole_stretch > 1.0):
        raise ValueError(f"pole_stretch must be a finite number > 1, got {pole_stretch!r}")
    mu = law.shear_modulus
    # a guess bracketed outward: a shallow cap of the pole's stretch spanning the disk, p ~ mu (l - 1)^(1/2)
    guess = 4.0 * mu * math.sqrt(max(pole_stretch - 1.0, 1e-12)) * 2.0**0.5
    lo, hi = 0.5 * guess, 2.0 * guess
    while _shoot(law, pole_stretch, lo)[0] <= 0.0:
        lo *= 0.5
    while _shoot(law, pole_stretch, hi)[0] > 0.0:
        hi *= 2.0
    p = brentq(lambda q: _shoot(law, pole_stretch, q)[0], lo, hi, xtol=1e-300, rtol=ROOT_TOL)
    return _result(law, pole_stretch, p, radius, thickness)


def _cap_guess(law: Law, p_hat: float) -> float:
    r"""A first pole stretch for :func:`inflate`: the spherical cap of uniform stretch spanning the unit disk.

    A cap of half-angle :math:`\varphi` has the stretch :math:`\lambda = \varphi / \sin\varphi` and carries
    :math:`\hat p = 2 \sin\varphi\, W_1(\lambda, \lambda) / \lambda`; the least :math:`\lambda` with this
    pressure, or the cap's own maximum when it has none.
    """
    phi = np.linspace(1e-4, 0.999 * math.pi, 4000)
    lam = phi / np.sin(phi)
    p_cap = 2.0 * np.sin(phi) * stretch_derivatives(law, lam, lam)[0] / lam
    above = np.flatnonzero(p_cap >= p_hat)
    return float(lam[above[0]] if above.size else lam[int(np.argmax(p_cap))])


def inflate(law: Law, pressure: float, *, radius: float = 1.0, thickness: float = 1.0) -> InflatedDisk:
    """The equilibrium at ``pressure`` (> 0) on the rising branch: the least pole stretch that carries it.

    The root of the rim condition in the pole stretch is bracketed from :func:`_cap_guess` by steps of
    :data:`SCAN_FACTOR` in ``lambda_0 - 1``.

    Raises:
        ValueError: a pressure not above 0, or above the law's pressure maximum (no equilibrium found below
            :data:`MAX_POLE_STRETCH`), a bad radius or thickness.
    """
    _check(law, radius, thickness)
    if not (math.isfinite(pressure) and pressure > 0.0):
        raise ValueError(f"pressure must be a finite number > 0, got {pressure!r}")
    p_hat = pressure * radius / thickness
    gap = lambda lam0: _shoot(law, lam0, p_hat)[0]  # noqa: E731  (< 0 below the root: the profile over-curves)
    s = _cap_guess(law, p_hat) - 1.0
    lo = hi = None
    if gap(1.0 + s) > 0.0:
        hi = s
        while lo is None and s > SCAN_START:
            s /= SCAN_FACTOR
            lo, hi = (s, hi) if gap(1.0 + s) <= 0.0 else (None, s)
    else:
        lo = s
        while hi is None and 1.0 + s < MAX_POLE_STRETCH:
            s *= SCAN_FACTOR
            lo, hi = (lo, s) if gap(1.0 + s) > 0.0 else (s, None)
    if hi is None:
        raise ValueError(f"pressure {pressure!r} is above the pressure maximum of {law!r} for radius {radius!r}, "
                         f"thickness {thickness!r}: no equilibrium below pole stretch {MAX_POLE_STRETCH}")  # fmt: skip
    if lo is None:
        raise ValueError(f"pressure {pressure!r} is too small to resolve: pole stretch below 1 + {SCAN_START:g}")
    lam0 = brentq(gap, 1.0 + lo, 1.0 + hi, xtol=ROOT_TOL, rtol=4 * np.finfo(float).eps)
    return _result(law, lam0, p_hat, radius, thickness)


def profile(law: Law, disk: InflatedDisk, rest_radii, *, radius: float = 1.0, thickness: float = 1.0):
    """``(r, z)``, each ``(k,) float``: where the points at ``rest_radii (k,)`` (0 to ``radius``) of ``disk`` lie.

    ``r`` the distance from the axis, ``z`` the height above the rim plane (``disk`` from :func:`inflate` or
    :func:`pressure_at_stretch` of the same law, radius and thickness).
    """
    _check(law, radius, thickness)
    rr = np.asarray(rest_radii, dtype=np.float64) / radius
    if rr.ndim != 1 or not np.all((rr >= 0.0) & (rr <= 1.0 + 1e-12)):
        raise ValueError(f"rest_radii must be a 1D array within [0, radius = {radius!r}]")
    sol = _integrate(law, disk.pole_stretch, disk.pressure * radius / thickness, dense=True)
    at = np.clip(rr, POLE_OFFSET, 1.0)
    y = sol.sol(at)
    r = np.where(rr > POLE_OFFSET, y[1] * at, disk.pole_stretch * rr)
    z = np.where(rr > POLE_OFFSET, sol.y[3, -1] - y[3], sol.y[3, -1])
    return r * radius, z * radius
