r"""Incompressible hyperelastic laws for rubber membranes, their homogeneous tests and their fit to test data.

A membrane of an incompressible isotropic material is described by its in-plane right Cauchy-Green tensor
``C (2, 2)`` alone: incompressibility gives the thickness stretch in closed form, :math:`\lambda_3^2 = 1 / \det C`,
and plane stress (:math:`S_{33} = 0`) is what fixes the hydrostatic pressure, so no per-triangle iteration is needed.
Every law here is therefore a function of the two in-plane invariants

.. math:: T = \operatorname{tr} C = \lambda_1^2 + \lambda_2^2,\qquad D = \det C = \lambda_1^2 \lambda_2^2,

and supplies :math:`w(T, D)` with its first and second partial derivatives (:meth:`Law.derivatives`); the 3D
invariants are :math:`I_1 = T + 1/D` and :math:`I_2 = D + T/D`. The second Piola-Kirchhoff stress and its tangent
follow for all laws alike (:mod:`msmtn_mj.elastic.hyperelastic`). The laws:

- :class:`NeoHookean`: :math:`w = \tfrac{\mu}{2} (I_1 - 3)`;
- :class:`MooneyRivlin`: :math:`w = c_1 (I_1 - 3) + c_2 (I_2 - 3)`, shear modulus :math:`2 (c_1 + c_2)`;
- :class:`Ogden`: :math:`w = \sum_p \tfrac{\mu_p}{\alpha_p} (\lambda_1^{\alpha_p} + \lambda_2^{\alpha_p}
  + \lambda_3^{\alpha_p} - 3)`, shear modulus :math:`\tfrac12 \sum_p \mu_p \alpha_p` (Ogden 1972);
- :class:`Gent`: :math:`w = -\tfrac{\mu J_m}{2} \ln(1 - (I_1 - 3)/J_m)` (Gent 1996), limiting chain extensibility.

:func:`nominal_stress` gives the homogeneous tests (uniaxial, equibiaxial, pure shear);
:mod:`msmtn_mj.rubber.fitting` fits a law to such data (``Material.fit``). Derivation, validation: ``docs/rubber.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The homogeneous tests of an incompressible sheet: in-plane stretches ``(lambda_1, lambda_2)`` at stretch ``l``.
TESTS = ("uniaxial", "equibiaxial", "pure_shear")

#: Below this ``r / m`` (half the difference of the two eigenvalues of ``C`` over their mean) the Ogden power sums
#: are summed as their Taylor series in ``q = r^2`` (the closed-form divided differences lose ``eps / (r/m)^2`` to
#: cancellation: 4e-14 here); with :data:`_SERIES_TERMS` terms the series is exact to ``(r/m)^12 ~ 1e-16``.
_SERIES_RATIO = 0.05
_SERIES_TERMS = 7


class Law:
    """An incompressible isotropic membrane law ``w(T, D)`` (strain energy per rest volume)."""

    @property
    def shear_modulus(self) -> float:
        """Initial (small-strain) shear modulus ``mu_0``; Young's modulus is ``3 mu_0``."""
        raise NotImplementedError

    def derivatives(self, T: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(w, w_T, w_D, w_TT, w_TD, w_DD)``, each ``(m,) float``, at ``T (m,)``, ``D (m,) > 0``."""
        raise NotImplementedError


def _i1_terms(T, D, w1, w11):
    """Chain rule from ``w(I_1)``'s ``w1 = dw/dI1``, ``w11`` to ``(w_T, w_D, w_TT, w_TD, w_DD)``."""
    d2 = D * D
    return w1, -w1 / d2, w11, -w11 / d2, w11 / (d2 * d2) + 2.0 * w1 / (d2 * D)


@dataclass(frozen=True)
class NeoHookean(Law):
    r"""Incompressible neo-Hookean law :math:`w = \tfrac{\mu}{2} (I_1 - 3)`.

    Args:
        mu: shear modulus (> 0).
    """

    mu: float

    def __post_init__(self):
        _require(self.mu > 0.0, f"NeoHookean: mu must be > 0, got {self.mu!r}")

    @property
    def shear_modulus(self) -> float:  # noqa: D102 (documented on Law)
        return float(self.mu)

    def derivatives(self, T, D):  # noqa: D102 (documented on Law)
        i1 = T + 1.0 / D
        w = 0.5 * self.mu * (i1 - 3.0)
        return (w, *_i1_terms(T, D, np.full_like(T, 0.5 * self.mu), np.zeros_like(T)))


@dataclass(frozen=True)
class MooneyRivlin(Law):
    r"""Mooney-Rivlin law :math:`w = c_1 (I_1 - 3) + c_2 (I_2 - 3)`, :math:`I_2 = D + T / D`.

    Args:
        c1, c2: constants with ``c1 + c2 > 0`` (the shear modulus is ``2 (c1 + c2)``).
    """

    c1: float
    c2: float

    def __post_init__(self):
        _require(self.c1 + self.c2 > 0.0, f"MooneyRivlin: c1 + c2 must be > 0, got {self.c1!r} + {self.c2!r}")

    @property
    def shear_modulus(self) -> float:  # noqa: D102 (documented on Law)
        return 2.0 * (self.c1 + self.c2)

    def derivatives(self, T, D):  # noqa: D102 (documented on Law)
        c1, c2 = self.c1, self.c2
        d2 = D * D
        w = c1 * (T + 1.0 / D - 3.0) + c2 * (D + T / D - 3.0)
        w_t = c1 + c2 / D
        w_d = -c1 / d2 + c2 * (1.0 - T / d2)
        return w, w_t, w_d, np.zeros_like(T), -c2 / d2, (2.0 * c1 + 2.0 * c2 * T) / (d2 * D)


@dataclass(frozen=True)
class Gent(Law):
    r"""Gent law :math:`w = -\tfrac{\mu J_m}{2} \ln\big(1 - (I_1 - 3) / J_m\big)`.

    It stiffens without bound as :math:`I_1 - 3 \to J_m` (limiting chain extensibility); energy ``inf`` beyond.

    Args:
        mu: shear modulus (> 0).
        jm: limit of ``I_1 - 3`` (> 0).
    """

    mu: float
    jm: float

    def __post_init__(self):
        _require(self.mu > 0.0 and self.jm > 0.0, f"Gent: mu and jm must be > 0, got {self.mu!r}, {self.jm!r}")

    @property
    def shear_modulus(self) -> float:  # noqa: D102 (documented on Law)
        return float(self.mu)

    def derivatives(self, T, D):  # noqa: D102 (documented on Law)
        u = T + 1.0 / D - 3.0
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(u < self.jm, 1.0 - u / self.jm, np.nan)
            w = -0.5 * self.mu * self.jm * np.log(g)
        w1 = 0.5 * self.mu / g
        return (w, *_i1_terms(T, D, w1, w1 / (self.jm * g)))


@dataclass(frozen=True)
class Ogden(Law):
    r"""Ogden law: a sum of power terms in the principal stretches.

    .. math:: w = \sum_p \tfrac{\mu_p}{\alpha_p}(\lambda_1^{\alpha_p} + \lambda_2^{\alpha_p} + \lambda_3^{\alpha_p}
        - 3),\qquad \lambda_3 = 1 / (\lambda_1 \lambda_2).

    With :math:`c_{1,2} = m \pm r` the eigenvalues of ``C`` (:math:`m = T/2`, :math:`q = r^2 = T^2/4 - D`), the
    in-plane part is the power sum :math:`c_1^\beta + c_2^\beta` (:math:`\beta = \alpha/2`), a smooth function of
    ``(m, q)`` whose derivatives are divided differences; near equal stretches (:data:`_SERIES_RATIO`) they are
    summed as the Taylor series :math:`2 \sum_k g^{(2k)}(m)\, q^k / (2k)!`.

    Args:
        mu: ``(N,)`` moduli :math:`\mu_p`.
        alpha: ``(N,)`` exponents :math:`\alpha_p` (non-zero), with :math:`\sum_p \mu_p \alpha_p > 0`.
    """

    mu: tuple
    alpha: tuple

    def __post_init__(self):
        mu = tuple(float(v) for v in np.atleast_1d(self.mu))
        alpha = tuple(float(v) for v in np.atleast_1d(self.alpha))
        _require(len(mu) == len(alpha) and mu, f"Ogden: mu and alpha need the same non-zero length, got {mu}, {alpha}")
        _require(all(a != 0.0 and math.isfinite(a) for a in alpha), f"Ogden: alpha must be finite, non-zero: {alpha}")
        _require(all(math.isfinite(v) for v in mu), f"Ogden: mu must be finite: {mu}")
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "alpha", alpha)
        _require(self.shear_modulus > 0.0, f"Ogden: sum(mu_p alpha_p) / 2 must be > 0, got {self.shear_modulus!r}")

    @property
    def shear_modulus(self) -> float:  # noqa: D102 (documented on Law)
        return 0.5 * sum(m * a for m, a in zip(self.mu, self.alpha))

    def derivatives(self, T, D):  # noqa: D102 (documented on Law)
        out = [np.zeros_like(T) for _ in range(6)]
        for mu, alpha in zip(self.mu, self.alpha):
            k = mu / alpha
            f = power_sum(T, D, 0.5 * alpha)
            h = D ** (-0.5 * alpha)  # lambda_3^alpha
            dh = -0.5 * alpha * h / D
            ddh = -0.5 * alpha * (-0.5 * alpha - 1.0) * h / (D * D)
            terms = (f[0] + h - 3.0, f[1], f[2] + dh, f[3], f[4], f[5] + ddh)
            for i in range(6):
                out[i] += k * terms[i]
        return tuple(out)


def _falling(beta: float, n: int) -> float:
    """``beta (beta - 1) ... (beta - n + 1)``: the ``n``-th derivative of ``c^beta`` is this times ``c^(beta-n)``."""
    out = 1.0
    for i in range(n):
        out *= beta - i
    return out


def power_sum(T: np.ndarray, D: np.ndarray, beta: float) -> tuple[np.ndarray, ...]:
    r"""``F = c_1^beta + c_2^beta`` of the eigenvalues of ``C`` and ``(F_T, F_D, F_TT, F_TD, F_DD)``.

    Args:
        T: ``(m,) float`` trace of ``C``.
        D: ``(m,) float`` determinant of ``C`` (> 0).
        beta: the exponent.

    Returns:
        six ``(m,) float`` arrays.
    """
    T = np.asarray(T, dtype=np.float64)
    m = 0.5 * T
    q = m * m - D  # below zero only by round-off, or in a finite difference: the series continues analytically
    r = np.sqrt(np.maximum(q, 0.0))
    near = r < _SERIES_RATIO * m

    def g(c, n):
        return _falling(beta, n) * c ** (beta - n)

    with np.errstate(divide="ignore", invalid="ignore"):
        c1, c2 = m + r, m - r
        rr = np.where(near, 1.0, r)
        F = g(c1, 0) + g(c2, 0)
        Fm = g(c1, 1) + g(c2, 1)
        Fmm = g(c1, 2) + g(c2, 2)
        Fq = (g(c1, 1) - g(c2, 1)) / (2.0 * rr)
        Fmq = (g(c1, 2) - g(c2, 2)) / (2.0 * rr)
        Fqq = (rr * (g(c1, 2) + g(c2, 2)) - (g(c1, 1) - g(c2, 1))) / (4.0 * rr**3)
    if near.any():  # Taylor series in q about c_1 = c_2 = m
        mn, qn = m[near], q[near]
        s = [np.zeros_like(mn) for _ in range(6)]  # F, Fm, Fmm, Fq, Fmq, Fqq
        for k in range(_SERIES_TERMS):
            w = 2.0 / math.factorial(2 * k)
            qk = qn**k
            s[0] += w * g(mn, 2 * k) * qk
            s[1] += w * g(mn, 2 * k + 1) * qk
            s[2] += w * g(mn, 2 * k + 2) * qk
            if k >= 1:
                qk1 = qn ** (k - 1)
                s[3] += w * k * g(mn, 2 * k) * qk1
                s[4] += w * k * g(mn, 2 * k + 1) * qk1
            if k >= 2:
                s[5] += w * k * (k - 1) * g(mn, 2 * k) * qn ** (k - 2)
        F, Fm, Fmm, Fq, Fmq, Fqq = (np.where(near, 0.0, a) for a in (F, Fm, Fmm, Fq, Fmq, Fqq))
        for a, v in zip((F, Fm, Fmm, Fq, Fmq, Fqq), s):
            a[near] = v
    # chain rule to (T, D): m = T / 2, q = T^2 / 4 - D
    F_t = 0.5 * Fm + m * Fq
    F_d = -Fq
    F_tt = 0.25 * Fmm + m * Fmq + m * m * Fqq + 0.5 * Fq
    F_td = -0.5 * Fmq - m * Fqq
    return F, F_t, F_d, F_tt, F_td, Fqq


def homogeneous_stretches(test: str, stretch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane principal stretches ``(lambda_1, lambda_2)``, ``(k,) float`` each, of a homogeneous test.

    ``uniaxial``: ``(l, l^-1/2)`` (the free width contracts like the thickness); ``equibiaxial``: ``(l, l)``;
    ``pure_shear``: ``(l, 1)`` (the width held).
    """
    stretch = np.asarray(stretch, dtype=np.float64)
    if test == "uniaxial":
        return stretch, stretch**-0.5
    if test == "equibiaxial":
        return stretch, stretch.copy()
    if test == "pure_shear":
        return stretch, np.ones_like(stretch)
    raise ValueError(f"test must be one of {TESTS}, got {test!r}")


def nominal_stress(law: Law, test: str, stretch) -> np.ndarray:
    r"""``(k,) float`` nominal (first Piola-Kirchhoff) stress along ``lambda_1`` of a homogeneous test.

    .. math:: P_1 = \frac{\partial w}{\partial \lambda_1} = 2 \lambda_1 (w_T + \lambda_2^2 w_D)

    with ``w(T, D)`` at ``T = l1^2 + l2^2``, ``D = l1^2 l2^2`` (the thickness carries no stress).

    Args:
        law: a :class:`Law`.
        test: one of :data:`TESTS`.
        stretch: ``(k,) float`` stretches ``lambda_1 > 0``.
    """
    l1, l2 = homogeneous_stretches(test, stretch)
    _, w_t, w_d, *_ = law.derivatives(l1 * l1 + l2 * l2, (l1 * l2) ** 2)
    return 2.0 * l1 * (w_t + l2 * l2 * w_d)


_LAW_TYPES = {"NeoHookean": NeoHookean, "MooneyRivlin": MooneyRivlin, "Gent": Gent, "Ogden": Ogden}


def law_to_dict(law: Law | None) -> dict | None:
    """JSON-ready ``{"type": name, constant: value, ...}`` of ``law`` (``None`` stays ``None``): scene metadata."""
    if law is None:
        return None
    fields = {k: (list(v) if isinstance(v, tuple) else float(v)) for k, v in vars(law).items()}
    return {"type": type(law).__name__, **fields}


def law_from_dict(data: dict) -> Law:
    """The law of :func:`law_to_dict`'s dictionary.

    Raises:
        ValueError: an unknown ``type``, or constants the law refuses.
    """
    data = dict(data)
    cls = _LAW_TYPES.get(data.pop("type", None))
    if cls is None:
        raise ValueError(f"law: unknown type in {data!r}, have {sorted(_LAW_TYPES)}")
    return cls(**data)


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)
