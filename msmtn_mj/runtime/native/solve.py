r"""Envelope (skyline) ``L D L^T`` solver for the symmetric systems of a native implicit step.

The unknowns are the displacements of the free vertices of a triangle mesh, three dofs per vertex, and the
matrix is a positive mass diagonal plus symmetric ``9 x 9`` triangle blocks. The vertices are renumbered by
reverse Cuthill–McKee (scipy, on the free-vertex adjacency graph), a vertex's three dofs kept together, so
system dof ``i`` becomes row ``perm[i]``.

Storage: the lower envelope of the permuted matrix, row by row. Row ``r`` holds columns ``first[r]`` to
``r`` (the diagonal last), ``first[r]`` being the first column of any nonzero in the row, at
``values[rowptr[r] : rowptr[r + 1]]``; column ``c`` of row ``r`` is ``values[rowptr[r] + c - first[r]]``.
An envelope is closed under fill, so the factor (``A = L D L^T``, ``L`` unit lower triangular, ``D`` on its
diagonal) overwrites ``A`` in place. Without pivoting it also factors the indefinite matrices of an implicit
step with negative springs (it fails only on a zero pivot) and counts the negative eigenvalues on the way.

Factorisation by bordering, row after row: for ``first[r] <= c < r``, with :math:`u_{rk} = L_{rk} D_k`,

.. math:: u_{rc} = A_{rc} - \sum_{k = \max(f_r, f_c)}^{c - 1} u_{rk} L_{ck},\qquad
   L_{rc} = u_{rc} / D_c,\qquad D_r = A_{rr} - \sum_{k = f_r}^{r - 1} u_{rk} L_{rk},

each sum a dot of two contiguous ranges of ``values``, computed in ``<4 x double>`` vectors (:func:`_dot8`)
in an order fixed by the code, so the IEEE results do not depend on the machine. The forward solve
``L y = b`` is row oriented (dots), the backward solve ``L^T x = D^{-1} y`` column oriented (row ``r`` of ``L``
times ``x_r`` subtracted from ``y[first[r] : r]``, an axpy). The numeric functions are numba ``@njit`` with
array arguments only, callable from other njit code and from cfuncs without the GIL.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from llvmlite import ir
from numba import njit, types, uint64
from numba.core import cgutils
from numba.extending import intrinsic
from scipy.sparse.csgraph import reverse_cuthill_mckee

from msmtn_mj.runtime.native.kernels import NJIT_OPTIONS


def _vertex_dofs(triangles, index) -> tuple[np.ndarray, np.ndarray, int]:
    """Checked ``(m, 3) int64`` triangles, ``(n,) int64`` index and the number of free vertices."""
    index = np.asarray(index)
    if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer):
        raise ValueError(f"index must be a 1D integer array, got shape {index.shape} of dtype {index.dtype}")
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise ValueError(f"triangles must be an (m, 3) integer array, got shape {tri.shape} of dtype {tri.dtype}")
    n = len(index)
    bad = np.flatnonzero(((tri < 0) | (tri >= n)).any(axis=1))
    if len(bad):
        raise ValueError(f"triangles {bad[:5].tolist()} refer to vertices outside 0..{n - 1} (len(index) = {n})")
    if (index < -1).any():
        raise ValueError(f"index must be -1 (fixed) or >= 0; vertices {np.flatnonzero(index < -1)[:5].tolist()}")
    got = np.sort(index[index >= 0])
    want = 3 * np.arange(len(got))
    if not np.array_equal(got, want):
        k = np.flatnonzero(got != want)[:5]
        raise ValueError(
            f"the free vertices' index must be 0, 3, ..., {3 * len(got) - 3}, each once; sorted, "
            f"it has {got[k].tolist()} where {want[k].tolist()} belong"
        )
    return tri.astype(np.int64), index.astype(np.int64), len(got)


def _rcm(tri, index, nf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RCM order of the free vertices, a vertex's slot being ``index // 3``.

    Returns the ``(nf,)`` position of each slot, the ``(m, 3)`` corner slots (-1: fixed) and, by position,
    the ``(nf,)`` first position among the vertex and its neighbours.
    """
    slot = np.where(index[tri] >= 0, index[tri] // 3, -1)
    a, b = slot[:, [0, 0, 1, 1, 2, 2]].ravel(), slot[:, [1, 2, 0, 2, 0, 1]].ravel()
    a, b = a[(a >= 0) & (b >= 0)], b[(a >= 0) & (b >= 0)]
    graph = sp.csr_matrix((np.ones(len(a)), (a, b)), shape=(nf, nf))
    order = reverse_cuthill_mckee(graph, symmetric_mode=True) if nf else np.zeros(0, dtype=np.int64)
    position = np.empty(nf, dtype=np.int64)
    position[order] = np.arange(nf)
    front = np.arange(nf, dtype=np.int64)
    np.minimum.at(front, position[a], position[b])
    return position, slot, front


class Envelope:
    """Envelope (profile) storage of the lower triangle of a symmetric matrix, rows in RCM order.

    Attributes:
        perm: ``(N,) int64`` row (in the permuted order) of system dof ``i``.
        first: ``(N,) int64`` first stored column of permuted row ``r`` (columns ``first[r]..r``).
        rowptr: ``(N + 1,) int64`` row ``r``'s entries are ``values[rowptr[r] : rowptr[r + 1]]``.
        pos: ``(m, 9, 9) int64`` index into values of the element entry ``(3 a + c, 3 b + d)`` when both dofs
            are free and ``perm[dof_a] >= perm[dof_b]``, else -1: a full symmetric block added through ``pos``
            adds each matrix entry once.
        diag: ``(N,) int64`` index into values of the diagonal entry of system dof ``i``.
        size: length of the values array; nbytes: its bytes (``8 * size``).
    """

    def __init__(self, perm, first, rowptr, pos):
        self.perm, self.first, self.rowptr, self.pos = perm, first, rowptr, pos
        self.diag = rowptr[1:][perm] - 1
        self.size = int(rowptr[-1])
        self.nbytes = 8 * self.size

    @classmethod
    def from_triangles(cls, triangles: np.ndarray, index: np.ndarray) -> Envelope:
        """Envelope of the mesh ``triangles (m, 3) int`` with the dofs ``index (n,) int`` (-1: fixed vertex).

        RCM at the vertex level (on the free-vertex adjacency graph), the three dofs of a vertex together.

        Raises:
            ValueError: if the shapes are wrong, a triangle is out of range or the free indices are not the
                consecutive triples ``0, 3, ..., N - 3``.
        """
        tri, index, nf = _vertex_dofs(triangles, index)
        position, slot, front = _rcm(tri, index, nf)
        perm = (3 * position[:, None] + np.arange(3)).ravel()
        first = np.repeat(3 * front, 3)
        rowptr = np.zeros(3 * nf + 1, dtype=np.int64)
        np.cumsum(np.arange(3 * nf) - first + 1, out=rowptr[1:])
        row = np.full(slot.shape + (3,), -1, dtype=np.int64)  # permuted row of local dof 3 a + c, -1: fixed
        row[slot >= 0] = 3 * position[slot[slot >= 0], None] + np.arange(3)
        ra, rb = np.broadcast_arrays(row.reshape(-1, 9, 1), row.reshape(-1, 1, 9))
        ok = (rb >= 0) & (ra >= rb)
        pos = np.full(ok.shape, -1, dtype=np.int64)
        pos[ok] = rowptr[ra[ok]] - first[ra[ok]] + rb[ok]
        return cls(perm, first, rowptr, pos)


#: Four float64 lanes, the vector type of the dots: one ymm register with AVX, two xmm with SSE2.
_V4 = ir.VectorType(ir.DoubleType(), 4)


@intrinsic
def _dot8(typingctx, v, i, w, j, m):
    """``sum(v[i : i + 8 m] * w[j : j + 8 m])`` of C-contiguous float64 arrays, in a fixed order.

    Two ``<4 x double>`` partial sums (term ``k`` in lane ``k % 4`` of sum ``k // 4 % 2``), added lane-wise,
    then ``(l0 + l1) + (l2 + l3)``. Written out because numba turns LLVM's SLP vectoriser off, and without
    fastmath the loop vectoriser may not reorder a sum.
    """
    if not all(isinstance(a, types.Array) and a.dtype == types.float64 and a.layout == "C" for a in (v, w)):
        return None

    def codegen(context, builder, signature, args):
        pv, pw = (context.make_array(signature.args[n])(context, builder, args[n]).data for n in (0, 2))
        i, j, m = (context.cast(builder, args[n], signature.args[n], types.intp) for n in (1, 3, 4))
        acc = [cgutils.alloca_once_value(builder, ir.Constant(_V4, [0.0] * 4)) for _ in range(2)]

        def load(p, o, k):  # <4 x double> at p[o + k]
            return builder.load(builder.bitcast(builder.gep(p, [builder.add(o, k)]), _V4.as_pointer()), align=8)

        with cgutils.for_range(builder, m) as loop:
            for h in range(2):
                k = builder.add(builder.mul(loop.index, ir.Constant(i.type, 8)), ir.Constant(i.type, 4 * h))
                builder.store(builder.fadd(builder.load(acc[h]), builder.fmul(load(pv, i, k), load(pw, j, k))), acc[h])
        s = builder.fadd(builder.load(acc[0]), builder.load(acc[1]))
        lane = [builder.extract_element(s, ir.Constant(ir.IntType(32), n)) for n in range(4)]
        return builder.fadd(builder.fadd(lane[0], lane[1]), builder.fadd(lane[2], lane[3]))

    return types.float64(v, i, w, j, m), codegen


@njit(inline="always", **NJIT_OPTIONS)
def _dot(v, i, w, j, n):
    """``sum(v[i : i + n] * w[j : j + n])`` of C-contiguous float64 arrays, vectorised (:func:`_dot8`)."""
    s = _dot8(v, i, w, j, n // 8)
    i, j = uint64(i), uint64(j)
    for k in range(uint64(n - n % 8), uint64(n)):
        s += v[i + k] * w[j + k]
    return s


@njit(**NJIT_OPTIONS)
def envelope_factor(values, first, rowptr):
    """In place: ``values`` (A's lower envelope, ``(size,)``) becomes its ``L D L^T`` factor, same storage.

    ``L`` is unit lower triangular (its off-diagonal entries stored), ``D`` on the diagonal; no pivoting, so
    symmetric indefinite matrices factor too unless a pivot vanishes. ``first (N,)``, ``rowptr (N + 1,)`` as in
    :class:`Envelope`.

    Returns:
        ``(row, negatives)``: ``row`` -1 on success, else the permuted row whose pivot was zero or not finite
        (``values`` is then undefined); ``negatives`` the number of negative pivots, which by Sylvester's law
        of inertia is the number of negative eigenvalues of ``A``.
    """
    negatives = 0
    for r in range(len(first)):
        fr, pr = first[r], rowptr[r]
        for c in range(fr, r):  # u_rc = L_rc D_c, from the u of row r so far and the L of row c
            lo = max(fr, first[c])
            pc = rowptr[c] - first[c]
            values[pr + c - fr] -= _dot(values, pr + lo - fr, values, pc + lo, c - lo)
        d = values[pr + r - fr]
        for c in range(fr, r):
            u = values[pr + c - fr]
            lrc = u / values[rowptr[c] + c - first[c]]
            d -= u * lrc
            values[pr + c - fr] = lrc
        if not (d != 0.0 and abs(d) < math.inf):
            return r, negatives
        negatives += 1 if d < 0.0 else 0
        values[pr + r - fr] = d
    return -1, negatives


@njit(**NJIT_OPTIONS)
def envelope_solve(values, first, rowptr, perm, b, x, work):
    """``x = A^{-1} b`` with the factor of :func:`envelope_factor`.

    ``b, x (N,)`` in system numbering (``x`` may be ``b``), ``work (N,)`` scratch; ``perm (N,)`` of the
    :class:`Envelope`.
    """
    n = len(first)
    for i in range(n):
        work[perm[i]] = b[i]
    for r in range(n):  # L z = b
        fr, pr = first[r], rowptr[r]
        work[r] -= _dot(values, pr, work, fr, r - fr)
    for r in range(n):  # D w = z
        work[r] /= values[rowptr[r] + r - first[r]]
    for r in range(n - 1, -1, -1):  # L^T x = w, column by column
        fr, pr = uint64(first[r]), uint64(rowptr[r])
        xr = work[r]
        for k in range(uint64(r) - fr):
            work[fr + k] -= xr * values[pr + k]
    for i in range(n):
        x[i] = work[perm[i]]


@njit(**NJIT_OPTIONS)
def add_blocks(values, pos, blocks):
    """``values[pos[e, a, b]] += blocks[e, a, b]`` where ``pos >= 0``; ``pos, blocks (m, 9, 9)``."""
    for e in range(pos.shape[0]):
        for a in range(9):
            for b in range(9):
                p = pos[e, a, b]
                if p >= 0:
                    values[p] += blocks[e, a, b]
