"""One membrane's elastic forces from the chunk kernels of :mod:`.kernels`: gather, slaves, scatter.

Chunk by chunk: gather the edge vectors (:func:`gather`), run the kind's chunk kernel (for ``msmtn-classic``:
warm-started vectorised Newton steps, then the reference Newton on the rare slaves left above ``tol``,
:func:`_repair`), scatter the corner forces into ``out``. Why the loops are cut so:
:mod:`msmtn_mj.runtime.native.kernels`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, uint64

from msmtn_mj.runtime.native.kernels import (
    BUF_E,
    BUF_EN,
    BUF_F,
    BUF_RES,
    CHUNK,
    KIND_CLASSIC,
    KIND_GREEN,
    KIND_GREEN_TF,
    KIND_LINEAR,
    KIND_RUBBER,
    NJIT_OPTIONS,
    ROW_INV_SCALE,
    ROW_KC,
    ROW_SLAVE_L,
    ST_ROWS,
    VECTOR_PASS_SHARE,
    VECTOR_PASSES,
    _at,
    _gram,
    _newton_step,
    edge_chunk,
    exact_chunk,
    exact_step_chunk,
    green_chunk,
    green_relaxed_chunk,
    linear_chunk,
    rubber_chunk,
)


@njit(**NJIT_OPTIONS)
def gather(x, tri, lo, n, buf):
    """Edge vectors of triangles ``lo:lo+n`` into scratch columns ``0:n``.

    A separate scalar loop: indirect loads would keep the triangle loop from vectorising.
    """
    for j in range(n):
        i = lo + j
        a, b, c = tri[0, i], tri[1, i], tri[2, i]
        for d in range(3):
            buf[_at(BUF_E + d, j)] = x[b, d] - x[a, d]
            buf[_at(BUF_E + 3 + d, j)] = x[c, d] - x[a, d]
            buf[_at(BUF_E + 6 + d, j)] = x[c, d] - x[b, d]


@njit(**NJIT_OPTIONS)
def cold_start(st, bary):
    """Every warm start at its rest barycentric coordinates (``st`` blocked, see :func:`st_size`)."""
    for c in range(st.shape[0] // (ST_ROWS * CHUNK)):
        for sl in range(3):
            for j in range(CHUNK):
                st[_at(ST_ROWS * c + 2 * sl, j)] = bary[sl, 1]
                st[_at(ST_ROWS * c + 2 * sl + 1, j)] = bary[sl, 2]


@njit(**NJIT_OPTIONS)
def _repair(buf, k, st, lo, j, tol, max_iter):
    """Reference Newton (``exact_slave_positions``) on the active slaves of scratch column ``j``.

    Returns:
        the number of slaves still above ``tol`` after ``max_iter`` steps, and the largest relative
        residual among them (that of their last iterate but one, as the reference reports).
    """
    _, _, _, _, _, _, g11, g12, g22, _, tmax = _gram(buf, j)
    i, sb = lo + j, uint64(ST_ROWS * lo)
    failed, worst = 0, 0.0
    for sl in range(3):
        if k[ROW_KC + sl, i] == 0.0:
            continue
        l0, l1, l2 = k[ROW_SLAVE_L + 3 * sl, i], k[ROW_SLAVE_L + 3 * sl + 1, i], k[ROW_SLAVE_L + 3 * sl + 2, i]
        scale = tmax / k[ROW_INV_SCALE + sl, i]
        s, t = st[sb + _at(2 * sl, j)], st[sb + _at(2 * sl + 1, j)]
        gr = np.inf
        for _ in range(max_iter):
            s1, t1, gr = _newton_step(g11, g12, g22, s, t, l0, l1, l2)
            if gr <= tol * scale:
                break
            s, t = s1, t1
        if not gr <= tol * scale:
            failed += 1
            worst = max(worst, gr / scale)
        st[sb + _at(2 * sl, j)] = s
        st[sb + _at(2 * sl + 1, j)] = t
    return failed, worst


@njit(**NJIT_OPTIONS)
def _count_above(buf, n, tol):
    """Number of scratch columns ``0:n`` whose residual is above ``tol``."""
    count = 0
    for j in range(n):
        count += 1 if buf[_at(BUF_RES, j)] > tol else 0
    return count


@njit(**NJIT_OPTIONS)
def accumulate(x, tri, k, bary, st, kind, steps, tol, max_iter, target, out, buf):
    """Add one membrane's forces to ``out``.

    Returns:
        energy, number of triangles re-solved, number of slaves left above ``tol``, and the largest relative
        residual among those.


    Args:
        x: ``(n, 3) float`` positions.
        tri: ``(3, m) int32`` corners.
        k: ``(rows, m) float`` constants (``ROW_*``).
        bary: ``(3, 3) float`` rest barycentric coordinates of the slaves.
        st: ``(st_size(m),) float`` blocked warm starts of ``msmtn`` (updated in place), empty otherwise.
        kind: ``KIND_*``.
        steps: Newton steps every ``msmtn`` slave takes from its warm start (branch-free, vectorised).
        tol: a slave whose relative residual is then above ``tol`` is re-solved to ``tol`` (by more
            vectorised steps of its chunk while many are, then alone by the reference Newton).
        max_iter: step limit of that re-solve.
        target: ``(n,) int32`` index in ``out`` of each vertex's x component (y, z follow), ``< 0``: dropped.
        out: ``(N,) float`` accumulator.
        buf: ``(BUF_ROWS * CHUNK,) float`` scratch.
    """
    m = tri.shape[1]
    energy, worst = 0.0, 0.0
    repaired = 0
    failed = 0
    for lo in range(0, m, CHUNK):
        n = min(CHUNK, m - lo)
        gather(x, tri, lo, n, buf)
        if kind == KIND_CLASSIC:
            for _ in range(steps):
                exact_step_chunk(buf, k, st, lo, n)
            exact_chunk(buf, k, st, lo, 0, n)
            flagged = _count_above(buf, n, tol)
            repaired += flagged
            for _ in range(VECTOR_PASSES):  # many slaves to re-solve: more vectorised steps are cheaper
                if flagged * VECTOR_PASS_SHARE <= n:
                    break
                exact_step_chunk(buf, k, st, lo, n)
                exact_chunk(buf, k, st, lo, 0, n)
                flagged = _count_above(buf, n, tol)
            for j in range(n):
                if buf[_at(BUF_RES, j)] > tol:
                    fail, res = _repair(buf, k, st, lo, j, tol, max_iter)
                    failed += fail
                    worst = max(worst, res)
                    exact_chunk(buf, k, st, lo, j, 1)
        elif kind == KIND_LINEAR:
            linear_chunk(buf, k, bary, lo, n)
        elif kind == KIND_GREEN:
            green_chunk(buf, k, lo, n)
        elif kind == KIND_GREEN_TF:
            green_relaxed_chunk(buf, k, lo, n)
        elif kind == KIND_RUBBER:
            rubber_chunk(buf, k, lo, n)
        else:
            edge_chunk(buf, k, lo, n)
        for j in range(n):
            energy += buf[_at(BUF_EN, j)]
            for c in range(3):
                o = target[tri[c, lo + j]]
                if o >= 0:
                    out[o] += buf[_at(BUF_F + 3 * c, j)]
                    out[o + 1] += buf[_at(BUF_F + 3 * c + 1, j)]
                    out[o + 2] += buf[_at(BUF_F + 3 * c + 2, j)]
    return energy, repaired, failed, worst
