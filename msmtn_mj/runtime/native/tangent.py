r"""Native (numba) Newton matrices of the implicit step: tangents assembled into an envelope.

:func:`add_spring_tangent` is the spring model's exact tangent (edge springs; ``msmtn``'s slaves condensed
by the Schur complement of their in-plane coordinates), as :meth:`msmtn_mj.elastic.forces.SpringModel.tangent`;
:func:`add_cst_tangent` the Saint Venant–Kirchhoff CST tangent of :class:`msmtn_mj.elastic.fem.StVKFem` with the
compressive part of each element's stress dropped from its geometric term (positive semidefinite at any
state); :func:`assemble` puts either, plus a mass diagonal, into the envelope of
:class:`msmtn_mj.runtime.native.solve.Envelope` through its ``pos`` map. Scalar loops over triangles, one 9x9 element
matrix at a time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from msmtn_mj.runtime.native import kernels as nk


@njit(**nk.NJIT_OPTIONS)
def add_cst_tangent(x, tri, kv, dmat, pos, values, clamp=True):
    r"""Add every triangle's CST tangent, compressive geometric stress dropped, into ``values`` through ``pos``.

    .. math:: K_{ab} = A t\,\big(B_a^T D B_b + (g_a^T S_+ g_b)\, I_3\big),

    with :math:`B_a` the strain-displacement matrix of the current :math:`F = \sum_a x_a g_a^T` and
    :math:`S_+` the positive part of the second Piola–Kirchhoff stress :math:`S = D E` (eigenvalues clamped
    at zero).

    Args:
        x: ``(n, 3) float`` positions.
        tri: ``(3, m) int32`` corners.
        kv: ``(kernels.KV_ROWS, m) float`` rest shape gradients and ``A t``.
        dmat: ``(9,) float`` plane-stress matrix, row-major (Voigt, engineering shear).
        pos: ``(m, 9, 9) int64`` index in ``values`` of each element entry, ``< 0``: not stored.
        values: ``(size,) float`` accumulator.
        clamp: drop the compressive stress (else :math:`S` whole: the exact StVK tangent, indefinite in
            compression).
    """
    g = np.empty((3, 2))
    f = np.empty((3, 2))
    b = np.empty((3, 3, 3))  # corner, strain row, displacement component
    db = np.empty((3, 3, 3))  # D B of each corner
    dm = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            dm[r, c] = dmat[3 * r + c]
    for e in range(tri.shape[1]):
        at = kv[nk.KV_AT, e]
        for a in range(3):
            g[a, 0], g[a, 1] = kv[nk.KV_G + 2 * a, e], kv[nk.KV_G + 2 * a + 1, e]
        for c in range(3):
            f[c, 0] = x[tri[0, e], c] * g[0, 0] + x[tri[1, e], c] * g[1, 0] + x[tri[2, e], c] * g[2, 0]
            f[c, 1] = x[tri[0, e], c] * g[0, 1] + x[tri[1, e], c] * g[1, 1] + x[tri[2, e], c] * g[2, 1]
        e0 = 0.5 * (f[0, 0] ** 2 + f[1, 0] ** 2 + f[2, 0] ** 2 - 1.0)
        e1 = 0.5 * (f[0, 1] ** 2 + f[1, 1] ** 2 + f[2, 1] ** 2 - 1.0)
        e2 = f[0, 0] * f[0, 1] + f[1, 0] * f[1, 1] + f[2, 0] * f[2, 1]
        s0 = dmat[0] * e0 + dmat[1] * e1 + dmat[2] * e2
        s1 = dmat[3] * e0 + dmat[4] * e1 + dmat[5] * e2
        s2 = dmat[6] * e0 + dmat[7] * e1 + dmat[8] * e2
        if clamp:
            s0, s1, s2 = _positive_part(s0, s1, s2)
        _add_element(e, g, f, dm, s0, s1, s2, at, pos, values, b, db)


@njit(**nk.NJIT_OPTIONS)
def _add_element(e, g, f, dm, s0, s1, s2, at, pos, values, b, db):
    r"""Add triangle ``e``'s :math:`A t\,(B_a^T D B_b + (g_a^T S g_b) I_3)` into ``values`` through ``pos``.

    ``g (3, 2)`` rest shape gradients, ``f (3, 2)`` the deformation gradient, ``dm (3, 3)`` the material tangent
    (Voigt, engineering shear), ``s0, s1, s2`` the stress ``S`` (xx, yy, xy) of the geometric term, ``at`` the rest
    area times thickness; ``b``, ``db`` ``(3, 3, 3)`` scratch. Shared by the CST and the rubber tangents.
    """
    for a in range(3):
        for c in range(3):
            b[a, 0, c] = g[a, 0] * f[c, 0]
            b[a, 1, c] = g[a, 1] * f[c, 1]
            b[a, 2, c] = g[a, 1] * f[c, 0] + g[a, 0] * f[c, 1]
        for r in range(3):
            for c in range(3):
                db[a, r, c] = dm[r, 0] * b[a, 0, c] + dm[r, 1] * b[a, 1, c] + dm[r, 2] * b[a, 2, c]
    for a in range(3):
        for bb in range(3):
            geo = g[a, 0] * (s0 * g[bb, 0] + s2 * g[bb, 1]) + g[a, 1] * (s2 * g[bb, 0] + s1 * g[bb, 1])
            for c in range(3):
                for d in range(3):
                    p = pos[e, 3 * a + c, 3 * bb + d]
                    if p >= 0:
                        kab = b[a, 0, c] * db[bb, 0, d] + b[a, 1, c] * db[bb, 1, d] + b[a, 2, c] * db[bb, 2, d]
                        values[p] += at * (kab + (geo if c == d else 0.0))


@njit(**nk.NJIT_OPTIONS)
def rubber_material_tangent(cinv00, cinv01, cinv11, d, derivs, out):
    r"""``out (3, 3)`` := the Voigt tangent ``dS/dE`` of ``fem-rubber`` (engineering shear).

    As :meth:`msmtn_mj.elastic.hyperelastic.HyperelasticFem.material_tangent`:

    .. math:: \mathbb{C} = 4\big[w_{TT}\, I \otimes I + w_{TD} D (I \otimes C^{-1} + C^{-1} \otimes I)
        + (w_{DD} D^2 + w_D D)\, C^{-1} \otimes C^{-1}\big] - 2 w_D D\,(C^{-1}_{ik} C^{-1}_{jl}
        + C^{-1}_{il} C^{-1}_{jk})
    """
    w_d, w_tt, w_td, w_dd = derivs[2], derivs[3], derivs[4], derivs[5]
    ca, cb, cc, ce = 4.0 * w_tt, 4.0 * w_td * d, 4.0 * (w_dd * d * d + w_d * d), -2.0 * w_d * d
    ci = ((cinv00, cinv01), (cinv01, cinv11))
    for p in range(3):
        i, j = (0, 0) if p == 0 else ((1, 1) if p == 1 else (0, 1))
        for q in range(3):
            k, n = (0, 0) if q == 0 else ((1, 1) if q == 1 else (0, 1))
            eij, ekn = (1.0 if i == j else 0.0), (1.0 if k == n else 0.0)
            out[p, q] = (
                ca * eij * ekn + cb * (eij * ci[k][n] + ci[i][j] * ekn) + cc * ci[i][j] * ci[k][n]
                + ce * (ci[i][k] * ci[j][n] + ci[i][n] * ci[j][k])
            )  # fmt: skip


@njit(**nk.NJIT_OPTIONS)
def add_rubber_tangent(x, tri, k, pos, values, clamp):
    r"""Add every triangle's ``fem-rubber`` tangent into ``values`` through ``pos`` (``KIND_RUBBER`` constants ``k``).

    .. math:: K_{ab} = A t\,\big(B_a^T \mathbb{C} B_b + (g_a^T S g_b)\, I_3\big)

    as :meth:`msmtn_mj.elastic.hyperelastic.HyperelasticFem.tangent` (:func:`rubber_material_tangent`,
    ``S`` from :func:`msmtn_mj.runtime.native.kernels.rubber_stress`); ``clamp`` drops the compressive part of ``S``
    from the geometric term (the implicit step's fallback when the exact matrix does not factor). A triangle outside
    its law's domain adds NaN.
    """
    g = np.empty((3, 2))
    f = np.empty((3, 2))
    b = np.empty((3, 3, 3))  # corner, strain row, displacement component
    db = np.empty((3, 3, 3))
    dm = np.empty((3, 3))
    for e in range(tri.shape[1]):
        a00, a01, a10, a11 = k[nk.ROW_RA, e], k[nk.ROW_RA + 1, e], k[nk.ROW_RA + 2, e], k[nk.ROW_RA + 3, e]
        at = k[nk.ROW_RAT, e]
        g[0, 0], g[0, 1], g[1, 0], g[1, 1], g[2, 0], g[2, 1] = -a00 - a10, -a01 - a11, a00, a01, a10, a11
        g11 = g12 = g22 = 0.0
        for c in range(3):
            e1, e2 = x[tri[1, e], c] - x[tri[0, e], c], x[tri[2, e], c] - x[tri[0, e], c]
            f[c, 0], f[c, 1] = e1 * a00 + e2 * a10, e1 * a01 + e2 * a11
            g11 += e1 * e1
            g12 += e1 * e2
            g22 += e2 * e2
        _, c00, c01, c11, s0, s2, s1, derivs = nk.rubber_stress(k, e, g11, g12, g22)
        d = c00 * c11 - c01 * c01
        rubber_material_tangent(c11 / d, -c01 / d, c00 / d, d, derivs, dm)
        if clamp:
            s0, s1, s2 = _positive_part(s0, s1, s2)
        _add_element(e, g, f, dm, s0, s1, s2, at, pos, values, b, db)


@njit(**nk.NJIT_OPTIONS)
def _spring_hessian(kk, v, rest, out):
    """``out (3, 3)`` := ``kk`` times the Hessian of ``(|v| - rest)^2 / 2``.

    As :func:`msmtn_mj.elastic.forces.spring_hessian`.
    """
    length = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    ratio = rest / length
    for i in range(3):
        for j in range(3):
            nn = v[i] * v[j] / (length * length)
            out[i, j] = kk * (nn + (1.0 - ratio) * ((1.0 if i == j else 0.0) - nn))


@njit(**nk.NJIT_OPTIONS)
def add_spring_tangent(x, tri, k, st, kind, pos, values):
    r"""Add the spring model's exact tangent (edge springs; ``msmtn``'s condensed slaves) through ``pos``.

    As :meth:`msmtn_mj.elastic.forces.SpringModel.tangent`: a slave at barycentric :math:`\lambda` with springs to the
    corners contributes :math:`H_{xx} - H_{x\lambda} H_{\lambda\lambda}^{-1} H_{\lambda x}`, the Schur complement
    of its in-plane coordinates, with the slaves where ``st`` has them (the last force evaluation).
    ``KIND_LINEAR`` is not covered (the caller uses the CST tangent for it).
    """
    hb = np.empty((3, 3, 3))
    ke = np.empty((9, 9))
    hxl = np.empty((9, 2))
    xc = np.empty((3, 3))  # corner a, component
    tm = np.empty((3, 2))  # T = [x_1 - x_0, x_2 - x_0]
    v = np.empty(3)
    q = np.empty(3)
    cm = np.empty((3, 3))  # lambda_corner - delta(corner, b)
    for e in range(tri.shape[1]):
        ke[:, :] = 0.0
        for a in range(3):
            for c in range(3):
                xc[a, c] = x[tri[a, e], c]
        for c in range(3):
            tm[c, 0], tm[c, 1] = xc[1, c] - xc[0, c], xc[2, c] - xc[0, c]
        for a in range(3):  # edge springs ij, jk, ki
            b = (a + 1) % 3
            for c in range(3):
                v[c] = xc[b, c] - xc[a, c]
            _spring_hessian(k[nk.ROW_EDGE_K + a, e], v, k[nk.ROW_EDGE_L + a, e], hb[0])
            for i in range(3):
                for j in range(3):
                    ke[3 * a + i, 3 * a + j] += hb[0, i, j]
                    ke[3 * b + i, 3 * b + j] += hb[0, i, j]
                    ke[3 * a + i, 3 * b + j] -= hb[0, i, j]
                    ke[3 * b + i, 3 * a + j] -= hb[0, i, j]
        if kind == nk.KIND_CLASSIC:
            lo = (e // nk.CHUNK) * nk.CHUNK
            for sl in range(3):
                kc = k[nk.ROW_KC + sl, e]
                if kc == 0.0:
                    continue
                s = st[nk.ST_ROWS * lo + (2 * sl) * nk.CHUNK + e - lo]
                t = st[nk.ST_ROWS * lo + (2 * sl + 1) * nk.CHUNK + e - lo]
                for a in range(3):
                    lam = 1.0 - s - t if a == 0 else (s if a == 1 else t)
                    for b in range(3):
                        cm[a, b] = lam - (1.0 if a == b else 0.0)
                q[:] = 0.0
                for b in range(3):  # spring from corner b to the slave y = sum_a lambda_a x_a
                    for c in range(3):
                        v[c] = cm[0, b] * xc[0, c] + cm[1, b] * xc[1, c] + cm[2, b] * xc[2, c]  # y - x_b
                    rest = k[nk.ROW_SLAVE_L + 3 * sl + b, e]
                    _spring_hessian(kc, v, rest, hb[b])
                    length = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                    for c in range(3):
                        q[c] += kc * (length - rest) * v[c] / length
                _add_slave(cm, hb, q, tm, hxl, ke)
        for r in range(9):
            for c in range(9):
                p = pos[e, r, c]
                if p >= 0:
                    values[p] += ke[r, c]


@njit(**nk.NJIT_OPTIONS)
def _add_slave(cm, hb, q, tm, hxl, ke):
    """Add one slave's condensed 9x9 tangent to ``ke``.

    ``hb (3, 3, 3)`` the springs' Hessians, ``q = dE/dy``, ``cm (3, 3)`` the corner weights of each spring,
    ``tm (3, 2)`` the edge vectors (``y = x_0 + T (s, t)``).
    """
    hxl[:, :] = 0.0
    hll00 = hll01 = hll11 = 0.0
    for b in range(3):
        for c in range(3):
            for d in range(3):
                w = cm[c, b] * cm[d, b]
                for i in range(3):
                    for j in range(3):
                        ke[3 * c + i, 3 * d + j] += w * hb[b, i, j]
        for i in range(3):
            h0 = hb[b, i, 0] * tm[0, 0] + hb[b, i, 1] * tm[1, 0] + hb[b, i, 2] * tm[2, 0]  # (H_b T)[i, :]
            h1 = hb[b, i, 0] * tm[0, 1] + hb[b, i, 1] * tm[1, 1] + hb[b, i, 2] * tm[2, 1]
            for c in range(3):
                hxl[3 * c + i, 0] += cm[c, b] * h0
                hxl[3 * c + i, 1] += cm[c, b] * h1
            hll00 += tm[i, 0] * h0
            hll01 += tm[i, 0] * h1
            hll11 += tm[i, 1] * h1
    for i in range(3):  # the slave's position depends on (s, t) through T: d^2 E / dx d(s, t) gets q
        hxl[3 + i, 0] += q[i]
        hxl[i, 0] -= q[i]
        hxl[6 + i, 1] += q[i]
        hxl[i, 1] -= q[i]
    det = hll00 * hll11 - hll01 * hll01
    i00, i01, i11 = hll11 / det, -hll01 / det, hll00 / det
    for r in range(9):
        a0 = i00 * hxl[r, 0] + i01 * hxl[r, 1]
        a1 = i01 * hxl[r, 0] + i11 * hxl[r, 1]
        for c in range(9):
            ke[r, c] -= a0 * hxl[c, 0] + a1 * hxl[c, 1]


@njit(**nk.NJIT_OPTIONS)
def _positive_part(s0, s1, s2):
    """The symmetric 2x2 stress ``[[s0, s2], [s2, s1]]`` with its negative eigenvalues set to zero."""
    mean = 0.5 * (s0 + s1)
    rad = math.sqrt(0.25 * (s0 - s1) ** 2 + s2 * s2)
    hi, lo = mean + rad, mean - rad
    if lo >= 0.0:
        return s0, s1, s2
    if hi <= 0.0:
        return 0.0, 0.0, 0.0
    w = hi / (hi - lo)  # hi times the projector (S - lo I) / (hi - lo) onto hi's eigenvector
    return w * (s0 - lo), w * (s1 - lo), w * s2


@njit(**nk.NJIT_OPTIONS)
def assemble(x, tri, k, st, kind, kv, dmat, pos, diag, mdiag, values, cst):
    """``values`` := the envelope of ``diag(mdiag) + K(x)`` (``diag``: index of each dof's diagonal).

    ``K`` is the CST tangent if ``cst`` (``kv``, ``dmat``), else the spring model's (``k``, ``st``, ``kind``;
    for ``msmtn``, whose energy is the CST's, the CST tangent with the compressive stress kept). ``msmtn-linear``
    and ``msmtn`` with a tension field have no exact native tangent: they get the CST one without compression.
    """
    values[:] = 0.0
    for i in range(mdiag.shape[0]):
        values[diag[i]] += mdiag[i]
    if kind == nk.KIND_RUBBER:  # its own tangent; the fallback (cst) drops the compressive geometric stress
        add_rubber_tangent(x, tri, k, pos, values, cst)
    elif cst or kind == nk.KIND_LINEAR or kind == nk.KIND_GREEN_TF:  # no exact native tangent: the CST one
        add_cst_tangent(x, tri, kv, dmat, pos, values, True)
    elif kind == nk.KIND_GREEN:  # its energy is the StVK CST's: the exact tangent keeps the whole stress
        add_cst_tangent(x, tri, kv, dmat, pos, values, False)
    else:
        add_spring_tangent(x, tri, k, st, kind, pos, values)
