"""Fitting an incompressible law to homogeneous test data (uniaxial, equibiaxial, pure shear): ``Material.fit``.

The fit minimises the relative stress errors of all points together. For the Ogden law the moduli enter the stresses
linearly, so for given exponents they are solved by linear least squares and only the exponents are searched
(variable projection); the other laws are searched directly (Levenberg-Marquardt).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from msmtn_mj.rubber.laws import (
    TESTS,
    Gent,
    Law,
    MooneyRivlin,
    NeoHookean,
    Ogden,
    homogeneous_stretches,
    nominal_stress,
)

#: Law names :func:`fit` takes.
LAW_NAMES = ("neo-hookean", "mooney-rivlin", "ogden", "gent")


@dataclass(frozen=True)
class FitReport:
    """How well a fitted law reproduces each test: relative stress errors over the points with nonzero stress.

    Attributes:
        law: the fitted :class:`Law`.
        rms: ``{test: root-mean-square relative error}``.
        max: ``{test: largest relative error}``.
        points: ``{test: number of points used}``.
    """

    law: Law
    rms: dict
    max: dict
    points: dict

    def table(self) -> str:
        """Plain-text table of the errors per test."""
        rows = [f"{'test':<12} {'points':>6} {'rms rel. error':>15} {'max rel. error':>15}"]
        for test in self.rms:
            rows.append(f"{test:<12} {self.points[test]:>6d} {self.rms[test]:>15.2%} {self.max[test]:>15.2%}")
        return "\n".join(rows)


def fit_errors(law: Law, data: dict) -> FitReport:
    """The :class:`FitReport` of ``law`` on ``data`` (``{test: (stretch (k,), nominal stress (k,))}``)."""
    data = _clean_data(data)
    rms, mx, pts = {}, {}, {}
    for test, (lam, p) in data.items():
        rel = nominal_stress(law, test, lam) / p - 1.0
        rms[test], mx[test], pts[test] = float(np.sqrt(np.mean(rel**2))), float(np.abs(rel).max()), int(lam.size)
    return FitReport(law, rms, mx, pts)


#: Initial exponents of the Ogden fit by number of terms (Ogden 1972's pattern: a soft term, a stiff one at large
#: stretch, a negative one for the biaxial response); the moduli are solved linearly for given exponents.
_OGDEN_START = {1: (2.0,), 2: (1.3, 5.0), 3: (1.3, 5.0, -2.0)}


def fit(law: str, data: dict, *, terms: int = 3) -> FitReport:
    """Least-squares fit of a law to homogeneous test data, minimising the relative stress errors.

    Args:
        law: one of :data:`LAW_NAMES`.
        data: ``{test: (stretch, nominal_stress)}`` with ``test`` in :data:`TESTS`; each a ``(k,)`` array, stretches
            > 1 and stresses > 0 (points at zero stress, e.g. the unstretched state, are dropped).
        terms: number of Ogden terms (1 to 3); only with ``law="ogden"``.

    Returns:
        the :class:`FitReport` of the fitted law.
    """
    data = _clean_data(data)
    if law not in LAW_NAMES:
        raise ValueError(f"law must be one of {LAW_NAMES}, got {law!r}")
    if law == "ogden":
        if terms not in _OGDEN_START:
            raise ValueError(f"terms must be 1, 2 or 3 for the Ogden fit, got {terms!r}")
        best = _fit_ogden(data, terms)
    else:
        make = {
            "neo-hookean": lambda v: NeoHookean(abs(v[0])),
            "mooney-rivlin": lambda v: MooneyRivlin(v[0], v[1]),
            "gent": lambda v: Gent(abs(v[0]), abs(v[1])),
        }[law]
        scale = _stress_scale(data)
        x0 = {"neo-hookean": [scale], "mooney-rivlin": [0.4 * scale, 0.1 * scale], "gent": [scale, 100.0]}[law]
        best = make(least_squares(lambda v: _residuals(_safe(make, v), data), x0, method="lm").x)
    return fit_errors(best, data)


def _fit_ogden(data, terms):
    def moduli(alpha):
        cols = [np.concatenate([_ogden_term(a, t, lam) / p for t, (lam, p) in data.items()]) for a in alpha]
        rhs = np.concatenate([np.ones_like(p) for _, p in data.values()])
        return np.linalg.lstsq(np.stack(cols, axis=1), rhs, rcond=None)[0]

    def residuals(alpha):
        mu = moduli(alpha)
        return np.concatenate(
            [sum(m * _ogden_term(a, t, lam) for m, a in zip(mu, alpha)) / p - 1.0 for t, (lam, p) in data.items()]
        )

    alpha = least_squares(residuals, _OGDEN_START[terms], method="lm").x
    return Ogden(tuple(moduli(alpha)), tuple(alpha))


def _ogden_term(alpha, test, lam):
    """Nominal stress of one Ogden term with unit modulus, ``d/dl1 [(l1^a + l2^a + l3^a - 3) / a]``."""
    l1, l2 = homogeneous_stretches(test, lam)
    return l1 ** (alpha - 1.0) - (l1 * l2) ** (-alpha) / l1


def _safe(make, v):
    try:
        return make(v)
    except ValueError:
        return None


def _residuals(law, data):
    n = sum(lam.size for lam, _ in data.values())
    if law is None:
        return np.full(n, 1e3)
    res = np.concatenate([nominal_stress(law, t, lam) / p - 1.0 for t, (lam, p) in data.items()])
    return np.where(np.isfinite(res), res, 1e3)


def _stress_scale(data):
    """A shear-modulus guess: the mean of ``P / (l - l^-2)``, the neo-Hookean uniaxial ratio, over the points."""
    vals = [p / (lam - lam**-2) for lam, p in data.values()]
    return float(np.mean(np.concatenate(vals)))


def _clean_data(data) -> dict:
    if not isinstance(data, dict) or not data:
        raise ValueError(f"data must be a non-empty dict {{test: (stretch, stress)}} with tests in {TESTS}")
    out = {}
    for test, pair in data.items():
        if test not in TESTS:
            raise ValueError(f"data: unknown test {test!r}, have {TESTS}")
        try:
            lam, p = (np.asarray(a, dtype=np.float64).ravel() for a in pair)
        except (TypeError, ValueError):
            raise ValueError(f"data[{test!r}] must be a pair (stretch, nominal stress) of arrays") from None
        if lam.shape != p.shape:
            raise ValueError(f"data[{test!r}]: {lam.size} stretches but {p.size} stresses")
        if not (np.all(np.isfinite(lam)) and np.all(np.isfinite(p))):
            raise ValueError(f"data[{test!r}] contains NaN or inf")
        keep = p != 0.0
        lam, p = lam[keep], p[keep]
        bad = np.flatnonzero((lam <= 1.0) | (p < 0.0))
        if bad.size:
            raise ValueError(
                f"data[{test!r}]: point {int(bad[0])} has stretch {lam[bad[0]]!r} and stress {p[bad[0]]!r}; the fit "
                "takes tension tests (stretch > 1, stress > 0)"
            )
        if lam.size == 0:
            raise ValueError(f"data[{test!r}] has no point with nonzero stress")
        out[test] = (lam, p)
    return out
