"""Tests for rubber/axisymmetric.py: the shooting solution of the inflated clamped disk, checked independently.

Three checks that do not share its code: the strain-energy derivatives against finite differences of the law's
energy, the solution against the shooting solve of tests/test_volume_control.py (hand-derived derivatives), and the
small-pressure limit against Hencky's closed form (:func:`msmtn_mj.truth.hencky_deflection`, nu = 1/2).
"""

import math

import numpy as np
import pytest
from test_volume_control import _axisymmetric, _mooney_rivlin, _neo_hookean

from msmtn_mj import rubber, truth
from msmtn_mj.rubber import axisymmetric as ax

LAWS = {
    "neo-hookean": rubber.NeoHookean(0.4),
    "mooney-rivlin": rubber.MooneyRivlin(0.3, 0.05),
    "gent": rubber.Gent(0.4, 97.2),
    "ogden": rubber.Ogden((0.618, 0.00118, -0.00981), (1.3, 5.0, -2.0)),
}
#: Central differences of the energy with step 1e-5: truncation ~1e-10, round-off ~eps / 1e-5 relative.
_FD_STEP, _FD_RTOL = 1e-5, 1e-8
#: Two shooting solves of the same ODEs at rtol 1e-11, the root found to 1e-13: they agree to ~1e-10.
_SHOOT_RTOL = 1e-8
#: Hencky's Föppl membrane against the exact axisymmetric membrane: they differ at O((w/a)^2) (the rotations
#: Föppl drops); the observed slope of log(difference) over log(w/a) lies within this of 2.
_FOPPL_ORDER_SLACK = 0.2
#: Poisson's ratio of the incompressible sheet for Hencky's series (which wants nu < 1/2; the series is smooth there).
_NU_HALF = 0.5 - 1e-12


def _energy(law, l1, l2):
    return float(law.derivatives(np.array([l1 * l1 + l2 * l2]), np.array([(l1 * l2) ** 2]))[0][0])


@pytest.mark.parametrize("law", list(LAWS))
def test_stretch_derivatives_match_finite_differences(law):
    """W_1, W_2 are the derivatives of W(l1, l2), W_11 and W_12 those of W_1 (three states, unequal stretches)."""
    h = _FD_STEP
    for l1, l2 in ((1.3, 0.9), (2.0, 1.4), (1.05, 1.05)):
        w1, w2, w11, w12 = (float(v[0]) for v in ax.stretch_derivatives(LAWS[law], l1, l2))
        fd1 = (_energy(LAWS[law], l1 + h, l2) - _energy(LAWS[law], l1 - h, l2)) / (2 * h)
        fd2 = (_energy(LAWS[law], l1, l2 + h) - _energy(LAWS[law], l1, l2 - h)) / (2 * h)
        d = lambda a, b: float(ax.stretch_derivatives(LAWS[law], a, b)[0][0])  # noqa: E731
        fd11, fd12 = (d(l1 + h, l2) - d(l1 - h, l2)) / (2 * h), (d(l1, l2 + h) - d(l1, l2 - h)) / (2 * h)
        for got, want in ((w1, fd1), (w2, fd2), (w11, fd11), (w12, fd12)):
            assert got == pytest.approx(want, rel=_FD_RTOL, abs=_FD_RTOL * abs(w11))


@pytest.mark.slow
@pytest.mark.parametrize(("law", "hand"), [(rubber.NeoHookean(1.0), _neo_hookean(1.0)),
                                           (rubber.MooneyRivlin(0.49, 0.0098), _mooney_rivlin(0.49, 0.0098))],
                         ids=["neo-hookean", "mooney-rivlin"])  # fmt: skip
def test_pressure_at_stretch_equals_the_tests_own_shooting_solve(law, hand):
    """Before, near and past the pressure maximum the package's solution is the test's (hand-derived W)."""
    for lam0 in (1.3, 2.2, 3.0):
        got = ax.pressure_at_stretch(law, lam0)
        p, height, volume = _axisymmetric(hand, lam0, got.pressure)
        assert got.pressure == pytest.approx(p, rel=_SHOOT_RTOL)
        assert got.pole_height == pytest.approx(height, rel=_SHOOT_RTOL)
        assert got.volume == pytest.approx(volume, rel=_SHOOT_RTOL)


def test_small_pressure_limit_is_henckys_membrane():
    """At small pressure the pole height tends to Hencky's, the difference falling as (w/a)^2 (nu = 1/2, E = 3 mu)."""
    law, a, t = rubber.NeoHookean(2.0), 0.5, 0.01
    ratios, diffs = [], []
    for p in (2e-5, 2e-4, 2e-3):
        got = ax.inflate(law, p, radius=a, thickness=t)
        w = truth.hencky_deflection(0.0, radius=a, thickness=t, young=3.0 * law.mu, poisson=_NU_HALF, load=p)
        ratios.append(w / a)
        diffs.append(abs(got.pole_height / w - 1.0))
    order = np.polyfit(np.log(ratios), np.log(diffs), 1)[0]
    assert abs(order - 2.0) < _FOPPL_ORDER_SLACK, (order, diffs)
    assert all(d < 2.0 * r**2 for d, r in zip(diffs, ratios)), (diffs, ratios)  # about 1.0 (w/a)^2 seen


@pytest.mark.slow
def test_inflate_inverts_pressure_at_stretch_on_the_rising_branch_only():
    """inflate(p(l)) returns l below the maximum; past it the same pressure gives the rising branch's stretch."""
    law = rubber.NeoHookean(1.0)
    rising, falling = ax.pressure_at_stretch(law, 1.6), ax.pressure_at_stretch(law, 3.2)
    assert falling.pressure < 1.879 and rising.pressure < falling.pressure  # neo-Hookean's maximum: 1.879 at 2.2
    assert ax.inflate(law, rising.pressure).pole_stretch == pytest.approx(1.6, abs=1e-9)
    assert ax.inflate(law, falling.pressure).pole_stretch < 2.0
    with pytest.raises(ValueError, match="above the pressure maximum"):
        ax.inflate(law, 1.9)


def test_profile_reaches_the_rim_and_encloses_the_volume():
    """The profile rises from the clamped rim (r = a, z = 0) to the pole height; its volume is the solution's."""
    law, a = rubber.MooneyRivlin(0.3, 0.05), 0.5
    disk = ax.pressure_at_stretch(law, 1.8, radius=a, thickness=0.002)
    rest = np.linspace(0.0, a, 2001)
    r, z = ax.profile(law, disk, rest, radius=a, thickness=0.002)
    assert r[-1] == pytest.approx(a, rel=1e-9) and abs(z[-1]) < 1e-9 * a and z[0] == pytest.approx(disk.pole_height)
    assert np.all(np.diff(z) < 0)  # r is not monotone: at this stretch the bubble bulges past its rim
    volume = np.trapezoid(np.pi * r**2 * -np.gradient(z, rest), rest)  # sum of pi r^2 dz
    assert volume == pytest.approx(disk.volume, rel=1e-4)
    assert math.isclose(disk.thickness_stretch, 1.8**-2)


def test_bad_input_is_refused_by_name():
    """A stretch not above 1, a non-positive pressure, radius or thickness, a non-law, bad radii: named errors."""
    law = rubber.NeoHookean(1.0)
    with pytest.raises(ValueError, match="pole_stretch"):
        ax.pressure_at_stretch(law, 1.0)
    with pytest.raises(ValueError, match="pressure"):
        ax.inflate(law, -1.0)
    with pytest.raises(ValueError, match="radius"):
        ax.inflate(law, 1.0, radius=0.0)
    with pytest.raises(ValueError, match="thickness"):
        ax.pressure_at_stretch(law, 1.5, thickness=np.nan)
    with pytest.raises(TypeError, match="law"):
        ax.inflate("neo-hookean", 1.0)
    with pytest.raises(ValueError, match="rest_radii"):
        ax.profile(law, ax.pressure_at_stretch(law, 1.2), [0.5, 1.5])
