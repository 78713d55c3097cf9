r"""Native (numba) rubber laws of :mod:`msmtn_mj.rubber`: ``w(T, D)`` and its derivatives, one triangle at a time.

The scalar twins of :meth:`msmtn_mj.rubber.Law.derivatives` (``T = tr C``, ``D = det C`` of the in-plane right
Cauchy-Green tensor, the thickness stretch :math:`\lambda_3 = D^{-1/2}` in closed form), for the kernel kind
``KIND_RUBBER`` of :mod:`msmtn_mj.runtime.native.kernels` and the implicit step's tangent
(:func:`msmtn_mj.runtime.native.tangent.add_rubber_tangent`). A membrane's law is packed into :data:`LAW_ROWS` rows of
the per-triangle constant table by :func:`law_row`: a code (:data:`LAW_CODES`) and up to :data:`LAW_PARAMS` constants.
Ogden's power sums use the same divided differences and, near equal stretches, the same Taylor series as
:func:`msmtn_mj.rubber.laws.power_sum` (:data:`~msmtn_mj.rubber.laws._SERIES_RATIO`, ``_SERIES_TERMS``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from msmtn_mj.rubber import laws

#: Options of every kernel here (as :data:`msmtn_mj.runtime.native.kernels.NJIT_OPTIONS`, which imports this module).
_NJIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
#: Law codes in the constant table.
LAW_NEO_HOOKEAN, LAW_MOONEY_RIVLIN, LAW_GENT, LAW_OGDEN = 1, 2, 3, 4
LAW_CODES = {
    laws.NeoHookean: LAW_NEO_HOOKEAN, laws.MooneyRivlin: LAW_MOONEY_RIVLIN, laws.Gent: LAW_GENT, laws.Ogden: LAW_OGDEN,
}  # fmt: skip
#: Ogden terms the native kernel takes (``Material.fit`` fits 1 to 3).
OGDEN_MAX_TERMS = 3
#: Constants after the code: ``mu`` (neo-Hookean); ``c1, c2`` (Mooney-Rivlin); ``mu, jm`` (Gent);
#: ``mu_1..3, alpha_1..3`` (Ogden; an absent term has ``mu = 0``, ``alpha = 1``).
LAW_PARAMS = 2 * OGDEN_MAX_TERMS
LAW_ROWS = 1 + LAW_PARAMS
_RATIO, _TERMS = laws._SERIES_RATIO, laws._SERIES_TERMS


def law_row(law: laws.Law) -> np.ndarray:
    """``(LAW_ROWS,) float``: the code and constants of ``law``.

    Raises:
        ValueError: a law the native kernel does not know, or an Ogden law of more than :data:`OGDEN_MAX_TERMS`.
    """
    code = LAW_CODES.get(type(law))
    if code is None:
        raise ValueError(f"law: {type(law).__name__} has no native kernel, have {[c.__name__ for c in LAW_CODES]}")
    out = np.zeros(LAW_ROWS)
    out[0] = code
    if code == LAW_NEO_HOOKEAN:
        out[1] = law.mu
    elif code == LAW_MOONEY_RIVLIN:
        out[1:3] = law.c1, law.c2
    elif code == LAW_GENT:
        out[1:3] = law.mu, law.jm
    else:
        if len(law.mu) > OGDEN_MAX_TERMS:
            raise ValueError(f"law: the native kernel takes Ogden laws of at most {OGDEN_MAX_TERMS} terms, got {law}")
        out[1 + OGDEN_MAX_TERMS : 1 + LAW_PARAMS] = 1.0
        out[1 : 1 + len(law.mu)] = law.mu
        out[1 + OGDEN_MAX_TERMS : 1 + OGDEN_MAX_TERMS + len(law.alpha)] = law.alpha
    return out


@njit(inline="always", **_NJIT)
def _i1_terms(w, d, w1, w11):
    """As :func:`msmtn_mj.rubber.laws._i1_terms`: from ``w(I_1)``'s ``w1``, ``w11`` to ``w(T, D)``'s."""
    d2 = d * d
    return w, w1, -w1 / d2, w11, -w11 / d2, w11 / (d2 * d2) + 2.0 * w1 / (d2 * d)


@njit(**_NJIT)
def power_sum(t, d, beta):
    """``c_1^beta + c_2^beta`` of the eigenvalues of ``C`` and its five derivatives in ``(T, D)``.

    The derivatives of ``c^beta`` are built by recurrence from one power per eigenvalue (``pow`` is most of the cost).
    """
    m = 0.5 * t
    q = m * m - d
    r = math.sqrt(max(q, 0.0))
    if r < _RATIO * m:  # Taylor series in q about c_1 = c_2 = m: 2 sum_k g^(2k)(m) q^k / (2k)!
        f = fm = fmm = fq = fmq = fqq = 0.0
        inv = 1.0 / m
        g0 = m**beta  # g^(2k)(m), then g^(2k+1), g^(2k+2) from it
        fact, qk, qk1, qk2 = 1.0, 1.0, 0.0, 0.0  # (2k)!, q^k, q^(k-1), q^(k-2)
        for k in range(_TERMS):
            g1 = g0 * (beta - 2 * k) * inv
            g2 = g1 * (beta - 2 * k - 1) * inv
            w = 2.0 / fact
            f += w * g0 * qk
            fm += w * g1 * qk
            fmm += w * g2 * qk
            fq += w * k * g0 * qk1
            fmq += w * k * g1 * qk1
            fqq += w * k * (k - 1) * g0 * qk2
            g0 = g2
            fact *= (2 * k + 1) * (2 * k + 2)
            qk2, qk1, qk = qk1, qk, qk * q
    else:
        c1, c2 = m + r, m - r
        a0, b0 = c1**beta, c2**beta
        a1, b1 = beta * a0 / c1, beta * b0 / c2
        a2, b2 = (beta - 1.0) * a1 / c1, (beta - 1.0) * b1 / c2
        f, fm, fmm = a0 + b0, a1 + b1, a2 + b2
        fq = (a1 - b1) / (2.0 * r)
        fmq = (a2 - b2) / (2.0 * r)
        fqq = (r * (a2 + b2) - (a1 - b1)) / (4.0 * r**3)
    f_t = 0.5 * fm + m * fq
    f_tt = 0.25 * fmm + m * fmq + m * m * fqq + 0.5 * fq
    return f, f_t, -fq, f_tt, -0.5 * fmq - m * fqq, fqq


@njit(inline="always", **_NJIT)
def derivatives(k, i, row, t, d):
    """``(w, w_T, w_D, w_TT, w_TD, w_DD)`` of the law in rows ``row:row + LAW_ROWS`` of column ``i`` of ``k``.

    ``d <= 0`` (a collapsed or inverted triangle) or a Gent state past the chain limit gives NaN everywhere.
    """
    nan = math.nan
    if not d > 0.0:
        return nan, nan, nan, nan, nan, nan
    code = k[row, i]
    p0, p1 = k[row + 1, i], k[row + 2, i]
    if code == LAW_NEO_HOOKEAN:
        return _i1_terms(0.5 * p0 * (t + 1.0 / d - 3.0), d, 0.5 * p0, 0.0)
    if code == LAW_MOONEY_RIVLIN:
        d2 = d * d
        w = p0 * (t + 1.0 / d - 3.0) + p1 * (d + t / d - 3.0)
        return w, p0 + p1 / d, -p0 / d2 + p1 * (1.0 - t / d2), 0.0, -p1 / d2, (2.0 * p0 + 2.0 * p1 * t) / (d2 * d)
    if code == LAW_GENT:
        g = 1.0 - (t + 1.0 / d - 3.0) / p1
        if not g > 0.0:
            return nan, nan, nan, nan, nan, nan
        w1 = 0.5 * p0 / g
        return _i1_terms(-0.5 * p0 * p1 * math.log(g), d, w1, w1 / (p1 * g))
    if code == LAW_OGDEN:
        w = w_t = w_d = w_tt = w_td = w_dd = 0.0
        for p in range(OGDEN_MAX_TERMS):
            mu, alpha = k[row + 1 + p, i], k[row + 1 + OGDEN_MAX_TERMS + p, i]
            if mu == 0.0:
                continue
            c = mu / alpha
            f, f_t, f_d, f_tt, f_td, f_dd = power_sum(t, d, 0.5 * alpha)
            h = d ** (-0.5 * alpha)  # lambda_3^alpha
            w += c * (f + h - 3.0)
            w_t += c * f_t
            w_d += c * (f_d - 0.5 * alpha * h / d)
            w_tt += c * f_tt
            w_td += c * f_td
            w_dd += c * (f_dd - 0.5 * alpha * (-0.5 * alpha - 1.0) * h / (d * d))
        return w, w_t, w_d, w_tt, w_td, w_dd
    return nan, nan, nan, nan, nan, nan
