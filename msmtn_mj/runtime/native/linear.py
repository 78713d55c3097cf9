r"""The linear solver of a native implicit step: the envelope or the sparse nested-dissection ``L D L^T``.

Both factor the same Newton matrix, assembled through the same ``pos``/``diag`` maps into their own storage
(:class:`msmtn_mj.runtime.native.solve.Envelope`: the envelope in reverse Cuthill–McKee order;
:class:`msmtn_mj.runtime.native.sparse_ldl.SparseLDL`: supernodal blocks in nested-dissection order), without pivoting,
and count the same negative pivots; a step takes the same Newton iterations with either, to round-off
(``tests/test_native_linear.py``). They differ in cost: on a grid the envelope's factor grows as about
:math:`n^{1.8}` and its memory as :math:`n^{1.5}`, the sparse factor's as :math:`n^{1.5}` and :math:`n^{1.2}`
(``benchmarks/implicit_solvers.py --scaling``); they cost the same near 2,000 triangles, so ``"auto"`` takes the
envelope below :data:`SPARSE_FROM_DOFS` free dofs and the sparse factor from there.

A step carries its solver as one tuple, ``lin = (kind, perm, first, rowptr, sfirst, superptr, superrows, soff,
updptr, upd, relrow)`` (the other solver's arrays empty), so the numba step is one function for both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from msmtn_mj.runtime.native.kernels import NJIT_OPTIONS
from msmtn_mj.runtime.native.solve import Envelope, envelope_factor, envelope_solve
from msmtn_mj.runtime.native.sparse_ldl import SparseLDL, sparse_ldl_factor, sparse_ldl_solve

#: The solvers a step can take, by name; ``"auto"`` chooses by size (:func:`choose`).
SOLVERS = ("envelope", "sparse-ldl")
#: ``"auto"`` takes the sparse factor from this many free dofs (about 4,000 triangles on a grid): measured equal
#: at 2,900 dofs, the sparse factor 13 % faster and 25 % smaller at 11,500.
SPARSE_FROM_DOFS = 6000
_EMPTY = np.zeros(0, dtype=np.int64)


def choose(solver: str, n_dofs: int) -> str:
    """The solver a step of ``n_dofs`` free dofs takes for the option ``solver`` (a name or ``"auto"``).

    Raises:
        ValueError: an unknown name.
    """
    if solver == "auto":
        return "sparse-ldl" if n_dofs >= SPARSE_FROM_DOFS else "envelope"
    if solver not in SOLVERS:
        raise ValueError(f"solver must be 'auto' or one of {SOLVERS}, got {solver!r}")
    return solver


def pattern(solver: str, triangles: np.ndarray, index: np.ndarray, vertices: np.ndarray):
    """The pattern of ``solver`` for a mesh (its ``pos``, ``diag``, ``size``, ``nbytes``) and its ``lin`` tuple.

    Args:
        solver: a name of :data:`SOLVERS`.
        triangles: ``(m, 3) int`` the mesh's triangles.
        index: ``(n,) int`` system index of each vertex's first dof (-1: fixed).
        vertices: ``(n, 3) float`` rest positions (the nested dissection is geometric).
    """
    if solver == "envelope":
        env = Envelope.from_triangles(triangles, index)
        lin = (0, env.perm, env.first, env.rowptr, _EMPTY, _EMPTY, _EMPTY, _EMPTY, _EMPTY, np.zeros((0, 4), np.int64),
               _EMPTY)  # fmt: skip
        return env, lin
    ldl = SparseLDL.from_triangles(triangles, index, vertices)
    lin = (1, ldl.perm, _EMPTY, _EMPTY, ldl.sfirst, ldl.superptr, ldl.superrows, ldl.soff, ldl.updptr, ldl.upd,
           ldl.relrow)  # fmt: skip
    return ldl, lin


@njit(**NJIT_OPTIONS)
def factor(values, lin, work):
    """Factor the assembled ``values`` in place; ``(row, negatives)`` as :func:`~.solve.envelope_factor`.

    ``work (N,)``: scratch.
    """
    if lin[0] == 0:
        return envelope_factor(values, lin[2], lin[3])
    return sparse_ldl_factor(values, lin[4], lin[5], lin[6], lin[7], lin[8], lin[9], lin[10], work)


@njit(**NJIT_OPTIONS)
def solve(values, lin, b, x, work):
    """``x = A^{-1} b`` with the factor in ``values``; ``b, x, work (N,)``, system numbering."""
    if lin[0] == 0:
        envelope_solve(values, lin[2], lin[3], lin[1], b, x, work)
    else:
        sparse_ldl_solve(values, lin[4], lin[5], lin[6], lin[7], lin[1], b, x, work)


@njit(**NJIT_OPTIONS)
def entry(lin, i, j):
    """Index into ``values`` of the matrix entry of system dofs ``i, j`` (-1: outside the stored pattern)."""
    a, b = lin[1][i], lin[1][j]
    r, c = max(a, b), min(a, b)
    if lin[0] == 0:
        first, rowptr = lin[2], lin[3]
        return rowptr[r] + c - first[r] if c >= first[r] else -1
    sfirst, superptr, superrows, soff = lin[4], lin[5], lin[6], lin[7]
    lo, hi = 0, len(sfirst) - 1  # the supernode of column c: sfirst[s] <= c < sfirst[s + 1]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if sfirst[mid] <= c:
            lo = mid
        else:
            hi = mid
    s = lo
    start, stop = superptr[s], superptr[s + 1]
    while stop - start > 0:  # row r among the supernode's (sorted) rows
        mid = (start + stop) // 2
        if superrows[mid] < r:
            start = mid + 1
        else:
            stop = mid
    if start == superptr[s + 1] or superrows[start] != r:
        return -1
    width = sfirst[s + 1] - sfirst[s]
    return soff[s] + (start - superptr[s]) * width + c - sfirst[s]
