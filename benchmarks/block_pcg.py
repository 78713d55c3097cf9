r"""Block-Jacobi preconditioned conjugate gradient for the Newton matrix of a native implicit step.

Not part of the package: :mod:`msmtn_mj.runtime.native.linear` chooses between the direct solvers, and this PCG is only
the comparison of ``benchmarks/implicit_solvers.py`` (it was ``msmtn_mj/runtime/native/cg.py``, 96e9123; issue 24 may
want an iterative solver). Compiled on every run, not cached: :func:`msmtn_mj.runtime.native.kernels.drop_stale_caches`
does not look here.

The matrix is that of :mod:`msmtn_mj.runtime.native.solve`: a positive mass diagonal plus symmetric ``9 x 9`` triangle
blocks over the free vertices' dofs (three per vertex, system dof ``index[v] + c``). Here it is held whole
(both triangles) as a block-sparse row matrix of ``3 x 3`` blocks, one block row per free vertex in the system
order, the block columns of a row sorted: row ``s`` (dofs ``3 s .. 3 s + 2``) has the blocks
``k = indptr[s] .. indptr[s + 1] - 1``, block column ``indices[k]``, entry ``(c, d)`` at ``values[9 k + 3 c + d]``.
Storage grows like the mesh: on a grid, 7 blocks per vertex, 504 bytes of values per free vertex.

:class:`BlockCSR` has the ``pos`` and ``diag`` maps of :class:`msmtn_mj.runtime.native.solve.Envelope`, so
:func:`msmtn_mj.runtime.native.tangent.assemble` (and ``add_cst_tangent``, ``add_spring_tangent``) fill it unchanged;
every one of an element's 81 entries has a slot (full storage), so a symmetric element block adds each matrix
entry once.

The solve is the preconditioned conjugate gradient (Hestenes–Stiefel; Saad, *Iterative methods for sparse
linear systems*, Alg. 9.1) with the block-Jacobi preconditioner :math:`P = \mathrm{blockdiag}(A_{ss})^{-1}`
(each vertex's ``3 x 3`` diagonal block inverted, :func:`block_jacobi`; the scalar diagonal where a block is
not positive definite), started from a given ``x0`` (warm start), stopped when

.. math:: \|b - A x\|_2 \le \max(\mathrm{rtol}\,\|b\|_2,\ \mathrm{atol})

(the recurrence's residual) or after ``max_iter`` iterations. CG needs :math:`A` positive definite: a
direction with :math:`p^T A p \le 0` (MSMTN's negative springs) stops it with :data:`CG_NEGATIVE_CURVATURE`,
``x`` left at the last iterate, and the caller falls back (as on the envelope factor's negative pivots).
:func:`forcing_term` gives the inexact-Newton tolerance (Eisenstat–Walker) for ``rtol``.

The numeric functions are numba ``@njit`` (:data:`msmtn_mj.runtime.native.kernels.NJIT_OPTIONS`: no GIL, no fastmath;
here not cached) with array arguments only, callable from other njit code and cfuncs; each call's work vectors are
the caller's (per ``mjData``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from msmtn_mj.runtime.native.kernels import NJIT_OPTIONS as _PACKAGE_OPTIONS
from msmtn_mj.runtime.native.solve import _dot, _vertex_dofs

NJIT_OPTIONS = dict(_PACKAGE_OPTIONS, cache=False)  # outside the package: no stale-cache check sees this file

#: Outcomes of :func:`pcg`: the residual test met; ``max_iter`` reached first; a direction of non-positive
#: curvature met (``A`` not positive definite, ``x`` is the last iterate); a non-finite value met.
CG_CONVERGED, CG_MAX_ITER, CG_NEGATIVE_CURVATURE, CG_NOT_FINITE = 0, 1, 2, 3
#: Rows of the work array of :func:`pcg`, ``(CG_WORK_ROWS, N)``: residual, preconditioned residual, direction,
#: matrix times direction.
CG_WORK_ROWS = 4
#: Bounds and exponent of :func:`forcing_term` (Eisenstat & Walker 1996, choice 2 with their safeguard).
ETA_MAX, ETA_MIN, EW_GAMMA, EW_ALPHA = 0.5, 1e-8, 0.9, 2.0


class BlockCSR:
    """Block-sparse row pattern (``3 x 3`` blocks, full symmetric storage) of a free-vertex Newton matrix.

    Attributes:
        indptr: ``(nf + 1,) int64`` block row ``s`` holds blocks ``indptr[s] .. indptr[s + 1] - 1``.
        indices: ``(nnzb,) int64`` block column of each block, sorted within a row.
        dblock: ``(nf,) int64`` the diagonal block of each row.
        pos: ``(m, 9, 9) int64`` index into values of element entry ``(3 a + c, 3 b + d)`` (corners ``a, b``,
            components ``c, d``) when both corners are free, else -1 (as :attr:`Envelope.pos`).
        diag: ``(N,) int64`` index into values of the diagonal entry of system dof ``i`` (as
            :attr:`Envelope.diag`).
        size: length of the values array (``9 nnzb``); nbytes: its bytes.
        pattern_nbytes: bytes of the pattern (``indptr``, ``indices``, ``dblock``, ``pos``, ``diag``), shared by
            every ``mjData`` of a model.
        work_nbytes: bytes of one solve's work (:func:`pcg`'s vectors and the preconditioner), per ``mjData``.
    """

    def __init__(self, indptr, indices, dblock, pos):
        self.indptr, self.indices, self.dblock, self.pos = indptr, indices, dblock, pos
        nf = len(dblock)
        self.diag = (9 * dblock[:, None] + 4 * np.arange(3)).ravel()
        self.size = 9 * len(indices)
        self.nbytes = 8 * self.size
        self.pattern_nbytes = sum(a.nbytes for a in (indptr, indices, dblock, pos, self.diag))
        self.work_nbytes = 8 * (CG_WORK_ROWS * 3 * nf + 9 * nf)

    @property
    def n_dofs(self) -> int:
        """Number of system dofs ``N = 3 nf``."""
        return 3 * len(self.dblock)

    @classmethod
    def from_triangles(cls, triangles: np.ndarray, index: np.ndarray) -> BlockCSR:
        """Pattern of the mesh ``triangles (m, 3) int`` with the dofs ``index (n,) int`` (-1: fixed vertex).

        Block ``(s, t)`` exists where free vertices ``s, t`` (slots ``index // 3``) share a triangle, and on
        the diagonal of every free vertex.

        Raises:
            ValueError: if the shapes are wrong, a triangle is out of range or the free indices are not the
                consecutive triples ``0, 3, ..., N - 3`` (as :meth:`Envelope.from_triangles`).
        """
        tri, index, nf = _vertex_dofs(triangles, index)
        slot = np.where(index[tri] >= 0, index[tri] // 3, -1)  # (m, 3)
        sa, sb = np.broadcast_arrays(slot[:, :, None], slot[:, None, :])  # (m, 3, 3)
        ok = (sa >= 0) & (sb >= 0)
        keys = np.concatenate([sa[ok] * nf + sb[ok], np.arange(nf) * (nf + 1)])
        uniq, inverse = np.unique(keys, return_inverse=True)  # sorted: row-major, columns sorted in a row
        rows, indices = uniq // max(nf, 1), uniq % max(nf, 1)
        indptr = np.zeros(nf + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=nf), out=indptr[1:])
        block = np.full(sa.shape, -1, dtype=np.int64)
        block[ok] = inverse[: ok.sum()]
        dblock = inverse[ok.sum() :].astype(np.int64)
        comp = 3 * np.arange(3)[:, None] + np.arange(3)  # (c, d) -> 3 c + d
        bl = block[:, :, None, :, None]  # (m, a, c, b, d)
        pos = np.where(bl >= 0, 9 * bl + comp[None, None, :, None, :], -1)
        return cls(indptr, indices.astype(np.int64), dblock, np.ascontiguousarray(pos.reshape(-1, 9, 9)))

    def zeros(self) -> np.ndarray:
        """``(size,) float`` zero values."""
        return np.zeros(self.size)

    def work(self) -> tuple[np.ndarray, np.ndarray]:
        """Zeroed work of one solve: ``(CG_WORK_ROWS, N)`` vectors and the ``(nf, 9)`` preconditioner."""
        return np.zeros((CG_WORK_ROWS, self.n_dofs)), np.zeros((len(self.dblock), 9))


@njit(**NJIT_OPTIONS)
def block_spmv(values, indptr, indices, x, y):
    """``y = A x`` for ``x, y (N,)`` (distinct arrays); returns ``x^T A x``.

    ``values (9 nnzb,)``, ``indptr (nf + 1,)``, ``indices (nnzb,)`` as in :class:`BlockCSR`.
    """
    xax = 0.0
    for s in range(len(indptr) - 1):
        y0 = y1 = y2 = 0.0
        for k in range(indptr[s], indptr[s + 1]):
            j, o = 3 * indices[k], 9 * k
            x0, x1, x2 = x[j], x[j + 1], x[j + 2]
            y0 += values[o] * x0 + values[o + 1] * x1 + values[o + 2] * x2
            y1 += values[o + 3] * x0 + values[o + 4] * x1 + values[o + 5] * x2
            y2 += values[o + 6] * x0 + values[o + 7] * x1 + values[o + 8] * x2
        i = 3 * s
        y[i], y[i + 1], y[i + 2] = y0, y1, y2
        xax += x[i] * y0 + x[i + 1] * y1 + x[i + 2] * y2
    return xax


@njit(**NJIT_OPTIONS)
def block_jacobi(values, dblock, inv):
    r"""``inv (nf, 9)`` := the inverse of each vertex's ``3 x 3`` diagonal block, row-major.

    A block (symmetrised) that is not positive definite (a Cholesky pivot :math:`\le 0` or not finite) gets the
    inverse of its scalar diagonal instead, :math:`1/|a_{cc}|` (1 where :math:`a_{cc} = 0`), so the
    preconditioner stays symmetric positive definite.

    Returns:
        The number of blocks that fell back to the scalar diagonal.
    """
    fallbacks = 0
    for s in range(len(dblock)):
        o = 9 * dblock[s]
        a00, a11, a22 = values[o], values[o + 4], values[o + 8]
        a01 = 0.5 * (values[o + 1] + values[o + 3])
        a02 = 0.5 * (values[o + 2] + values[o + 6])
        a12 = 0.5 * (values[o + 5] + values[o + 7])
        # Cholesky pivots: a00, the Schur complements of a00 and of the leading 2 x 2
        p1 = a00 * a11 - a01 * a01
        det = a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02)
        if a00 > 0.0 and p1 > 0.0 and det > 0.0 and math.isfinite(det):
            c00, c11, c22 = a11 * a22 - a12 * a12, a00 * a22 - a02 * a02, p1
            c01, c02, c12 = a02 * a12 - a01 * a22, a01 * a12 - a02 * a11, a01 * a02 - a00 * a12
            inv[s, 0], inv[s, 1], inv[s, 2] = c00 / det, c01 / det, c02 / det
            inv[s, 3], inv[s, 4], inv[s, 5] = c01 / det, c11 / det, c12 / det
            inv[s, 6], inv[s, 7], inv[s, 8] = c02 / det, c12 / det, c22 / det
        else:
            fallbacks += 1
            inv[s, :] = 0.0
            for c in range(3):
                d = abs(values[o + 4 * c])
                inv[s, 4 * c] = 1.0 / d if d > 0.0 and math.isfinite(d) else 1.0
    return fallbacks


@njit(**NJIT_OPTIONS)
def block_jacobi_apply(inv, r, z):
    """``z = P r`` with the block inverses ``inv (nf, 9)`` of :func:`block_jacobi`; returns ``r^T z``."""
    rz = 0.0
    for s in range(inv.shape[0]):
        i = 3 * s
        r0, r1, r2 = r[i], r[i + 1], r[i + 2]
        z0 = inv[s, 0] * r0 + inv[s, 1] * r1 + inv[s, 2] * r2
        z1 = inv[s, 3] * r0 + inv[s, 4] * r1 + inv[s, 5] * r2
        z2 = inv[s, 6] * r0 + inv[s, 7] * r1 + inv[s, 8] * r2
        z[i], z[i + 1], z[i + 2] = z0, z1, z2
        rz += r0 * z0 + r1 * z1 + r2 * z2
    return rz


@njit(**NJIT_OPTIONS)
def pcg(values, indptr, indices, inv, b, x, rtol, atol, max_iter, work):
    r"""Solve ``A x = b`` by preconditioned CG from the ``x (N,)`` given (warm start), in place.

    ``values, indptr, indices``: ``A`` (:class:`BlockCSR`); ``inv (nf, 9)``: :func:`block_jacobi` of it;
    ``b (N,)``; ``work (CG_WORK_ROWS, N)`` scratch. Stops when :math:`\|r\| \le \max(\mathrm{rtol}\|b\|,
    \mathrm{atol})`, ``r`` the recurrence's residual, or after ``max_iter`` iterations, or on a direction ``p``
    with :math:`p^T A p \le 0` (``x`` then holds the last iterate).

    Returns:
        ``(flag, iterations, residual)``: one of :data:`CG_CONVERGED`, :data:`CG_MAX_ITER`,
        :data:`CG_NEGATIVE_CURVATURE`, :data:`CG_NOT_FINITE`; the matrix products taken after the initial
        residual's; and :math:`\|r\| / \|b\|` (:math:`\|r\|` if ``b = 0``).
    """
    n = b.shape[0]
    r, z, p, q = work[0], work[1], work[2], work[3]
    block_spmv(values, indptr, indices, x, q)
    for i in range(n):
        r[i] = b[i] - q[i]
    bnorm = math.sqrt(_dot(b, 0, b, 0, n))
    scale = bnorm if bnorm > 0.0 else 1.0
    tol = max(rtol * bnorm, atol)
    rnorm = math.sqrt(_dot(r, 0, r, 0, n))
    if not math.isfinite(rnorm):
        return CG_NOT_FINITE, 0, rnorm / scale
    if rnorm <= tol:
        return CG_CONVERGED, 0, rnorm / scale
    rz = block_jacobi_apply(inv, r, z)
    p[:] = z
    for it in range(1, max_iter + 1):
        pap = block_spmv(values, indptr, indices, p, q)
        if not math.isfinite(pap):
            return CG_NOT_FINITE, it - 1, rnorm / scale
        if pap <= 0.0:
            return CG_NEGATIVE_CURVATURE, it - 1, rnorm / scale
        alpha = rz / pap
        for i in range(n):
            x[i] += alpha * p[i]
            r[i] -= alpha * q[i]
        rnorm = math.sqrt(_dot(r, 0, r, 0, n))
        if not math.isfinite(rnorm):
            return CG_NOT_FINITE, it, rnorm / scale
        if rnorm <= tol:
            return CG_CONVERGED, it, rnorm / scale
        rz_new = block_jacobi_apply(inv, r, z)
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            p[i] = z[i] + beta * p[i]
    return CG_MAX_ITER, max_iter, rnorm / scale


@njit(**NJIT_OPTIONS)
def forcing_term(gnorm, gnorm_prev, eta_prev):
    r"""Inexact-Newton relative tolerance for the next linear solve (Eisenstat & Walker 1996, choice 2).

    .. math:: \eta_k = \gamma\,(\|g_k\| / \|g_{k-1}\|)^{\alpha},\quad
       \eta_k \leftarrow \max(\eta_k, \gamma\,\eta_{k-1}^{\alpha})\ \text{if}\ \gamma\,\eta_{k-1}^{\alpha} > 0.1,

    clipped to ``[ETA_MIN, ETA_MAX]``; :data:`ETA_MAX` on the first iteration (``gnorm_prev <= 0``).
    """
    if not gnorm_prev > 0.0:
        return ETA_MAX
    eta = EW_GAMMA * (gnorm / gnorm_prev) ** EW_ALPHA
    safeguard = EW_GAMMA * eta_prev**EW_ALPHA
    if safeguard > 0.1:
        eta = max(eta, safeguard)
    return min(ETA_MAX, max(ETA_MIN, eta))
