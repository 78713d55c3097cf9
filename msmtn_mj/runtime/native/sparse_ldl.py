r"""Sparse ``L D L^T`` in a nested-dissection order for the symmetric systems of a native implicit step.

The system is that of :mod:`msmtn_mj.runtime.native.solve`: three dofs per free vertex (system dof ``index[v] + c``), a
positive mass diagonal plus symmetric ``9 x 9`` triangle blocks. The envelope there costs :math:`O(n^2)` on a
grid; here the free vertices are ordered by geometric nested dissection (:func:`nested_dissection`) and only the
nonzeros of ``L`` are stored, which on a planar mesh holds :math:`O(n \log n)` entries and costs
:math:`O(n^{3/2})` to factor (George 1973; Lipton, Rose & Tarjan 1979).

**Ordering** (once, numpy): recursive bisection of the free vertices at the median of the longest axis of their
bounding box; the separator is the vertices of the lower half with a neighbour in the upper half; each half is
ordered first, the separator last; parts of at most :data:`LEAF_SIZE` vertices are sorted by their coordinate
along the longest axis (ties by the next: lines across the part, one after the other, whatever the input
numbering). A vertex's three dofs stay together, so system dof ``i`` becomes row ``perm[i]``.

**Symbolic analysis** (once, numba; Davis, *Direct methods for sparse linear systems*, SIAM 2006, ch. 4): the
elimination tree of the permuted matrix (Liu's algorithm, path compression through an ``ancestor`` array) and the
column counts of ``L`` (row ``k`` of ``L`` is the reach of row ``k`` of ``A`` in the tree); then supernodes,
chains of the tree whose columns share their rows below, relaxed to admit up to :data:`RELAX_ZEROS` explicit
zeros, and each supernode's rows; the update list (which earlier supernode's rows meet which later one's
columns).

**Storage**: supernode ``s`` (columns ``sfirst[s] .. sfirst[s + 1] - 1``, width ``w``) holds an ``h x w`` dense
block, row-major, for its ``h`` rows (its own columns first): the diagonal (``A_jj``, then ``D_j``) and the
entries of ``L`` below it. The lower triangle of ``A`` lies inside these blocks, so ``A`` is assembled into the
same array through ``pos`` (zero where ``L`` has fill) and factored in place, exactly as the envelope.

**Factorisation**, left-looking by supernodes (Davis §9.1; Ng & Peyton 1993): supernode ``t`` takes the updates
:math:`A_{ij} \mathrel{-}= \sum_k L_{ik} D_k L_{jk}` of each earlier supernode ``d`` whose rows meet ``t``'s
columns (``relrow``: where ``d``'s rows lie among ``t``'s), each a dot of a row of ``d``'s block with another
scaled by ``D`` (a chunk of those scaled once in the work vector), then its dense block is factored by bordering
(:func:`msmtn_mj.runtime.native.solve.envelope_factor`): for each row ``r`` and column ``c < \min(r, w)``, with
:math:`u_{rc} = L_{rc} D_c`,

.. math:: u_{rc} = A_{rc} - \sum_{k < c} u_{rk} L_{ck},\qquad L_{rc} = u_{rc} / D_c,\qquad
   D_r = A_{rr} - \sum_{k < r} u_{rk} L_{rk}\ (r < w).

Without pivoting it factors the indefinite matrices of MSMTN's negative springs too (failing only on a zero or
non-finite pivot) and counts the negative pivots, the negative eigenvalues (Sylvester). The numeric functions are
numba ``@njit`` (:data:`msmtn_mj.runtime.native.kernels.NJIT_OPTIONS`) with array arguments only, callable from other
njit code and cfuncs without the GIL; the dots are :func:`msmtn_mj.runtime.native.solve._dot`'s, in a fixed order.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.sparse.csgraph import reverse_cuthill_mckee

from msmtn_mj.runtime.native.kernels import NJIT_OPTIONS
from msmtn_mj.runtime.native.solve import _dot, _vertex_dofs

#: Parts of the nested dissection with at most this many vertices are not split further (their 3 x 32 dofs
#: are a dense enough block that more separators would only cost bookkeeping).
LEAF_SIZE = 32
#: Largest fraction of explicit zeros in a relaxed supernode's block (:func:`_supernodes`).
RELAX_ZEROS = 0.2
#: Rows of a diagonal block kept in cache while the rows below it stream past (:func:`sparse_ldl_factor`).
BORDER_TILE = 32
#: The orderings :meth:`SparseLDL.from_triangles` knows: nested dissection, reverse Cuthill–McKee (scipy).
ORDERINGS = ("nd", "rcm")


def _free_edges(tri: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corner slots ``(m, 3)`` (``index // 3``, -1: fixed) and the free-vertex edges ``a < b``, each once."""
    slot = np.where(index[tri] >= 0, index[tri] // 3, -1)
    a, b = slot[:, [0, 1, 2]].ravel(), slot[:, [1, 2, 0]].ravel()
    ok = (a >= 0) & (b >= 0) & (a != b)
    lo, hi = np.minimum(a[ok], b[ok]), np.maximum(a[ok], b[ok])
    n = int(slot.max()) + 1 if slot.size else 0
    key = np.unique(lo * max(n, 1) + hi)
    return slot, key // max(n, 1), key % max(n, 1)


def _lower_pattern(pa: np.ndarray, pb: np.ndarray, nf: int) -> tuple[np.ndarray, np.ndarray]:
    """Strict lower pattern of ``A`` by rows (CSR, columns ascending) from the vertex edges in permuted order.

    ``pa, pb (e,)``: the positions of each edge's ends (each edge once); ``nf`` vertices. Dof row ``3 P + c`` has
    the columns ``3 Q + d`` of its neighbours ``Q < P``, then ``3 P + d``, ``d < c``.
    """
    hi, lo = np.maximum(pa, pb), np.minimum(pa, pb)
    key = np.sort(hi * max(nf, 1) + lo)  # vertex rows, neighbours ascending
    vrow, vcol = key // max(nf, 1), key % max(nf, 1)
    deg = np.bincount(vrow, minlength=nf)
    vptr = np.zeros(nf + 1, dtype=np.int64)
    np.cumsum(deg, out=vptr[1:])
    aptr = np.zeros(3 * nf + 1, dtype=np.int64)
    np.cumsum(3 * np.repeat(deg, 3) + np.tile(np.arange(3), nf), out=aptr[1:])
    acol = np.zeros(aptr[-1], dtype=np.int64)
    c, d = np.arange(3)[:, None], np.arange(3)[None, :]
    at = aptr[3 * vrow[:, None, None] + c] + 3 * (np.arange(len(key)) - vptr[vrow])[:, None, None] + d
    acol[at.ravel()] = np.broadcast_to(3 * vcol[:, None, None] + d, at.shape).ravel()
    own = np.arange(nf)[:, None, None]
    at = aptr[3 * own + c] + 3 * deg[:, None, None] + d  # own dofs d < c
    keep = np.broadcast_to(d < c, at.shape)
    acol[at[keep]] = np.broadcast_to(3 * own + d, at.shape)[keep]
    return aptr, acol


def nested_dissection(points: np.ndarray, a: np.ndarray, b: np.ndarray, *, leaf_size: int = LEAF_SIZE) -> np.ndarray:
    """Geometric nested-dissection order of a graph with vertex coordinates.

    Args:
        points: ``(n, d) float`` coordinates of the graph's vertices.
        a: ``(e,) int`` first ends of the edges.
        b: ``(e,) int`` second ends (an edge listed once or twice, either way, both do).
        leaf_size: parts of at most this many vertices are not split but sorted by coordinate, the longest axis
            first.

    Returns:
        ``(n,) int64`` the vertices in elimination order: ``order[r]`` is eliminated ``r``-th.

    Raises:
        ValueError: if ``points`` is not 2D, an edge end is out of range or ``leaf_size < 1``.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2:
        raise ValueError(f"points must be an (n, d) array, got shape {points.shape}")
    n = len(points)
    a, b = np.asarray(a, dtype=np.int64).ravel(), np.asarray(b, dtype=np.int64).ravel()
    if len(a) != len(b) or ((a < 0) | (a >= n) | (b < 0) | (b >= n)).any():
        raise ValueError(f"a and b must be edge ends of equal length in 0..{n - 1}, got lengths {len(a)}, {len(b)}")
    if leaf_size < 1:
        raise ValueError(f"leaf_size must be >= 1, got {leaf_size}")
    side = np.zeros(n, dtype=np.int8)  # scratch: 1 marks the upper half of the part being split
    sep_mask = np.zeros(n, dtype=bool)  # scratch: the separator of the part being split (reset after each)
    out = np.zeros(n, dtype=np.int64)
    stack = [(np.arange(n), a, b, 0)]  # (vertices, their internal edges, where their order starts in out)
    while stack:
        verts, ea, eb, start = stack.pop()
        p = points[verts]
        extent = p.max(axis=0) - p.min(axis=0) if len(verts) else np.zeros(points.shape[1])
        if len(verts) <= leaf_size:  # by the longest axis, ties by the next: lines across the part, in turn
            out[start : start + len(verts)] = verts[np.lexsort(p[:, np.argsort(extent, kind="stable")].T)]
            continue
        axis = int(np.argmax(extent))
        coord = p[:, axis]
        rank = np.argsort(coord, kind="stable")
        upper = coord >= coord[rank[len(verts) // 2]]
        if upper.all() or not upper.any():  # all on one coordinate: split by rank
            upper = np.zeros(len(verts), dtype=bool)
            upper[rank[len(verts) // 2 :]] = True
        side[verts] = upper
        cross = side[ea] != side[eb]
        sep_mask[np.where(side[ea[cross]] == 0, ea[cross], eb[cross])] = True
        sep = verts[sep_mask[verts]]
        lower = verts[~upper & ~sep_mask[verts]]
        high = verts[upper]
        keep_lo = (side[ea] == 0) & (side[eb] == 0) & ~sep_mask[ea] & ~sep_mask[eb]
        keep_hi = (side[ea] == 1) & (side[eb] == 1)
        sep_mask[sep] = False
        out[start + len(lower) + len(high) : start + len(verts)] = sep
        stack.append((lower, ea[keep_lo], eb[keep_lo], start))
        stack.append((high, ea[keep_hi], eb[keep_hi], start + len(lower)))
    return out


@njit(**NJIT_OPTIONS)
def _etree_counts(aptr, acol, n):
    """Elimination tree and column counts of ``L`` from the strict lower rows of ``A`` (CSR).

    ``aptr (n + 1,)``, ``acol``: row ``k`` of ``A`` has columns ``acol[aptr[k] : aptr[k + 1]]`` (all ``< k``).
    Returns ``parent (n,)`` (-1: a root) and ``counts (n,)``, the entries of each column of ``L``, its diagonal
    included. Row ``k`` of ``L`` is the reach of row ``k`` of ``A`` in the tree: the paths from each
    :math:`A_{kj}` up to ``k``.
    """
    parent = np.full(n, -1, dtype=np.int64)
    ancestor = np.full(n, -1, dtype=np.int64)
    for k in range(n):  # Liu's algorithm, path compression through ancestor
        for p in range(aptr[k], aptr[k + 1]):
            i = acol[p]
            while i != -1 and i < k:
                nxt = ancestor[i]
                ancestor[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    mark = np.full(n, -1, dtype=np.int64)
    counts = np.ones(n, dtype=np.int64)
    for k in range(n):
        mark[k] = k
        for p in range(aptr[k], aptr[k + 1]):
            i = acol[p]
            while mark[i] != k:  # row k's reach: L_ki != 0
                mark[i] = k
                counts[i] += 1
                i = parent[i]
    return parent, counts


@njit(**NJIT_OPTIONS)
def _supernodes(parent, counts):
    """``sfirst (ns + 1,)``: relaxed supernodes, chains ``f .. l - 1`` of the tree (``parent[j] = j + 1``).

    A chain grows while its dense block (own columns, then the rows of its last column below) holds at most
    :data:`RELAX_ZEROS` explicit zeros, as a fraction of its stored entries, or none (a fundamental supernode:
    Davis, sec. 4.5); the zeros buy dense dots in place of many short ones (Ashcraft & Grimes 1989).
    """
    n = len(parent)
    sfirst = np.zeros(n + 1, dtype=np.int64)
    ns, f, true = 0, 0, counts[0] if n else 0
    for j in range(1, n):
        if parent[j - 1] == j:  # j may join the supernode f .. j - 1
            w = j - f + 1
            stored = w * (w - 1 + counts[j]) - w * (w - 1) // 2
            if stored == true + counts[j] or stored - true - counts[j] <= RELAX_ZEROS * stored:
                true += counts[j]
                continue
        ns += 1
        sfirst[ns] = j
        f, true = j, counts[j]
    if n:
        ns += 1
        sfirst[ns] = n
    return sfirst[: ns + 1].copy()


@njit(**NJIT_OPTIONS)
def _supernode_rows(aptr, acol, parent, sfirst, super_of, superptr):
    """``superrows``: the rows of each supernode (its own columns, then the rows below, ascending).

    A row ``k`` below supernode ``s`` is one whose reach in the tree visits ``s``'s last column (whose rows hold
    those of the earlier columns, a chain in the tree).
    """
    n, ns = len(parent), len(sfirst) - 1
    rows = np.zeros(superptr[ns], dtype=np.int64)
    fill = np.zeros(ns, dtype=np.int64)
    for s in range(ns):
        for j in range(sfirst[s], sfirst[s + 1]):
            rows[superptr[s] + j - sfirst[s]] = j
        fill[s] = superptr[s] + sfirst[s + 1] - sfirst[s]
    mark = np.full(n, -1, dtype=np.int64)
    for k in range(n):
        mark[k] = k
        for p in range(aptr[k], aptr[k + 1]):
            i = acol[p]
            while mark[i] != k:
                mark[i] = k
                s = super_of[i]
                if i == sfirst[s + 1] - 1 and k >= sfirst[s + 1]:
                    rows[fill[s]] = k
                    fill[s] += 1
                i = parent[i]
    return rows


class SparseLDL:
    """Supernodal pattern of the ``L D L^T`` factor of a free-vertex Newton matrix, rows in nested-dissection order.

    Supernode ``s`` is the columns ``sfirst[s] .. sfirst[s + 1] - 1`` (width ``w``) with the same rows below the
    diagonal block; its rows ``superrows[superptr[s] : superptr[s + 1]]`` (height ``h``, its own columns first)
    and an ``h x w`` dense block, row-major, at ``values[soff[s] : soff[s + 1]]``: row ``r``, column ``c`` at
    ``soff[s] + r w + c`` (the strict upper triangle of the diagonal block unused, 0).

    Attributes:
        perm: ``(N,) int64`` row (in the permuted order) of system dof ``i`` (as :attr:`Envelope.perm`).
        parent: ``(N,) int64`` the elimination tree (-1: a root).
        sfirst: ``(ns + 1,) int64`` first column of each supernode.
        superptr: ``(ns + 1,) int64``, superrows: ``(sum h,) int64`` the rows of each supernode.
        soff: ``(ns + 1,) int64`` where each supernode's block starts in ``values``.
        updptr: ``(ns + 1,) int64``, upd: ``(nu, 4) int64`` the updates of supernode ``t``:
            ``upd[updptr[t] : updptr[t + 1]]``, rows ``(d, a, b, p)``: supernode ``d < t`` whose rows ``a .. b - 1``
            (local) are ``t``'s columns; its rows ``a + i`` are rows ``relrow[p + i]`` (local) of ``t``.
        relrow: ``(nr,) int64`` the relative rows of the updates.
        pos: ``(m, 9, 9) int64`` index into values of element entry ``(3 a + c, 3 b + d)`` when both dofs are
            free and ``perm[dof_a] >= perm[dof_b]``, else -1 (as :attr:`Envelope.pos`).
        diag: ``(N,) int64`` index into values of the diagonal entry of system dof ``i``.
        size: length of the values array; nbytes: its bytes (``8 * size``), the factor held per ``mjData``.
        nnz: entries of ``L`` strictly below the diagonal (its pattern's, without the relaxed supernodes' zeros).
        stored_zeros: explicit zeros the relaxed supernodes store below their diagonal on top of ``nnz``.
        pattern_nbytes: bytes of the pattern arrays, shared by every ``mjData`` of a model.
    """

    def __init__(self, perm, parent, sfirst, superptr, superrows, updptr, upd, relrow, pos, nnz):
        self.perm, self.parent, self.sfirst, self.superptr, self.superrows = perm, parent, sfirst, superptr, superrows
        self.updptr, self.upd, self.relrow, self.pos = updptr, upd, relrow, pos
        width, height = np.diff(sfirst), np.diff(superptr)
        self.soff = np.zeros(len(sfirst), dtype=np.int64)
        np.cumsum(width * height, out=self.soff[1:])
        col = np.arange(len(perm))
        s = np.repeat(np.arange(len(width)), width)
        local = col - sfirst[s]
        self.diag = (self.soff[s] + local * (width[s] + 1))[perm]
        self.size = int(self.soff[-1])
        self.nbytes = 8 * self.size
        self.nnz = int(nnz)
        self.stored_zeros = int((width * height - width * (width + 1) // 2).sum()) - self.nnz
        arrays = (perm, parent, sfirst, superptr, superrows, self.soff, updptr, upd, relrow, pos, self.diag)
        self.pattern_nbytes = sum(x.nbytes for x in arrays)

    @property
    def n_dofs(self) -> int:
        """Number of system dofs ``N``."""
        return len(self.perm)

    @property
    def n_supernodes(self) -> int:
        """Number of supernodes ``ns``."""
        return len(self.sfirst) - 1

    @classmethod
    def from_triangles(
        cls, triangles: np.ndarray, index: np.ndarray, vertices: np.ndarray, *, ordering: str = "nd"
    ) -> SparseLDL:
        """Factor pattern of the mesh ``triangles (m, 3) int`` with the dofs ``index (n,) int`` (-1: fixed vertex).

        Args:
            triangles: ``(m, 3) int`` vertex indices.
            index: ``(n,) int`` system index of each vertex's first dof, -1 for a fixed vertex; the free ones
                ``0, 3, ..., N - 3``, each once.
            vertices: ``(n, 3) float`` vertex positions, for the geometric ordering.
            ordering: ``"nd"`` (nested dissection, :func:`nested_dissection`) or ``"rcm"`` (scipy's reverse
                Cuthill–McKee, the envelope's order, for comparison).

        Raises:
            ValueError: if the shapes are wrong, a triangle is out of range, the free indices are not the
                consecutive triples, ``vertices`` is not ``(n, 3)`` finite or ``ordering`` is unknown.
        """
        tri, index, nf = _vertex_dofs(triangles, index)
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != (len(index), 3) or not np.isfinite(vertices).all():
            raise ValueError(f"vertices must be a finite ({len(index)}, 3) array, got shape {vertices.shape}")
        if ordering not in ORDERINGS:
            raise ValueError(f"ordering must be one of {ORDERINGS}, got {ordering!r}")
        slot, ea, eb = _free_edges(tri, index)
        points = np.zeros((nf, 3))
        points[index[index >= 0] // 3] = vertices[index >= 0]
        if ordering == "nd":
            order = nested_dissection(points, ea, eb)
        else:
            graph = sp.csr_matrix((np.ones(len(ea)), (ea, eb)), shape=(nf, nf))
            order = reverse_cuthill_mckee((graph + graph.T).tocsr(), symmetric_mode=True).astype(np.int64)
        position = np.zeros(nf, dtype=np.int64)
        position[order] = np.arange(nf)
        n, big = 3 * nf, max(3 * nf, 1)
        perm = (3 * position[:, None] + np.arange(3)).ravel()
        row = np.full(slot.shape + (3,), -1, dtype=np.int64)  # permuted row of local dof 3 a + c, -1: fixed
        row[slot >= 0] = 3 * position[slot[slot >= 0], None] + np.arange(3)
        ra, rb = np.broadcast_arrays(row.reshape(-1, 9, 1), row.reshape(-1, 1, 9))
        ok = (rb >= 0) & (ra >= rb)
        aptr, acol = _lower_pattern(position[ea], position[eb], nf)
        parent, counts = _etree_counts(aptr, acol, n)
        sfirst = _supernodes(parent, counts)
        width = np.diff(sfirst)
        super_of = np.repeat(np.arange(len(width)), width)
        superptr = np.zeros(len(sfirst), dtype=np.int64)
        np.cumsum(np.diff(sfirst) - 1 + counts[sfirst[1:] - 1], out=superptr[1:])
        superrows = _supernode_rows(aptr, acol, parent, sfirst, super_of, superptr)
        # updates: runs of a supernode's rows below its own columns that fall in one later supernode
        owner = np.repeat(np.arange(len(width)), np.diff(superptr))
        local = np.arange(len(superrows)) - superptr[owner]
        below = local >= width[owner]
        d, a, t = owner[below], local[below], super_of[superrows[below]]
        start = np.ones(len(d), dtype=bool)
        start[1:] = (d[1:] != d[:-1]) | (t[1:] != t[:-1])
        runs = np.flatnonzero(start)
        stop = a[np.append(runs[1:], len(a))[: len(runs)] - 1] + 1  # a run: consecutive rows of d
        by_target = np.argsort(t[runs], kind="stable")
        ud, ua, ub, ut = d[runs][by_target], a[runs][by_target], stop[by_target], t[runs][by_target]
        updptr = np.zeros(len(sfirst), dtype=np.int64)
        np.cumsum(np.bincount(ut, minlength=len(width)), out=updptr[1:])
        # relative rows: where rows a .. h - 1 of d lie among the rows of t (a search in the sorted keys)
        rkey = owner * big + superrows  # sorted: supernodes ascending, rows ascending in each
        span = np.diff(superptr)[ud] - ua
        relptr = np.zeros(len(ud) + 1, dtype=np.int64)
        np.cumsum(span, out=relptr[1:])
        q = np.repeat(np.arange(len(ud)), span)
        src = superptr[ud][q] + ua[q] + np.arange(relptr[-1]) - relptr[q]
        relrow = np.searchsorted(rkey, ut[q] * big + superrows[src]) - superptr[ut][q]
        upd = np.ascontiguousarray(np.stack([ud, ua, ub, relptr[:-1]], axis=1).astype(np.int64))
        # pos: entry (i, j), i >= j, is row rank(i in rows of super_of[j]), column j - sfirst[super_of[j]]
        soff = np.zeros(len(sfirst), dtype=np.int64)
        np.cumsum(width * np.diff(superptr), out=soff[1:])
        si, sj = super_of[rb[ok]], rb[ok]
        rank = np.searchsorted(rkey, si * big + ra[ok]) - superptr[si]
        pos = np.full(ok.shape, -1, dtype=np.int64)
        pos[ok] = soff[si] + rank * width[si] + sj - sfirst[si]
        relrow = relrow.astype(np.int64)
        return cls(perm, parent, sfirst, superptr, superrows, updptr, upd, relrow, pos, counts.sum() - n)

    def zeros(self) -> np.ndarray:
        """``(size,) float`` zero values."""
        return np.zeros(self.size)

    def work(self) -> np.ndarray:
        """Zeroed scratch of :func:`sparse_ldl_factor` and :func:`sparse_ldl_solve`: ``(N,) float``."""
        return np.zeros(self.n_dofs)


@njit(**NJIT_OPTIONS)
def sparse_ldl_factor(values, sfirst, superptr, superrows, soff, updptr, upd, relrow, work):
    r"""In place: ``values`` (A's lower triangle in ``L``'s blocks, ``(size,)``) becomes its ``L D L^T`` factor.

    ``L`` unit lower triangular (its strict entries stored), ``D`` on the diagonal slots; no pivoting, so
    symmetric indefinite matrices factor too unless a pivot vanishes. ``sfirst, superptr, superrows, soff,
    updptr, upd, relrow`` as in :class:`SparseLDL`; ``work (N,) float`` scratch (its contents on entry do not
    matter).

    Left-looking by supernodes (see the module's docstring): the updates ``upd`` into supernode ``t``, then
    its dense block by bordering.

    Returns:
        ``(row, negatives)``: ``row`` -1 on success, else the permuted row whose pivot was zero or not finite
        (``values`` is then undefined); ``negatives`` the number of negative pivots, the number of negative
        eigenvalues of ``A`` (as :func:`msmtn_mj.runtime.native.solve.envelope_factor`).
    """
    negatives = 0
    for t in range(len(sfirst) - 1):
        f, w, rp, off = sfirst[t], sfirst[t + 1] - sfirst[t], superptr[t], soff[t]
        h = superptr[t + 1] - rp
        for q in range(updptr[t], updptr[t + 1]):
            d, a0, a1, p0 = upd[q, 0], upd[q, 1], upd[q, 2], upd[q, 3] - upd[q, 1]
            wd, rpd, offd = sfirst[d + 1] - sfirst[d], superptr[d], soff[d]
            hd = superptr[d + 1] - rpd
            chunk = max(1, len(work) // max(wd, 1))
            for c0 in range(a0, a1, chunk):  # target columns j = rows[c0 .. c1 - 1] of d, scaled in work
                c1 = min(a1, c0 + chunk)
                for a in range(c0, c1):  # work row a - c0 = D_d * (row a of d)
                    pa, pw = offd + a * wd, (a - c0) * wd
                    for k in range(wd):
                        work[pw + k] = values[offd + k * (wd + 1)] * values[pa + k]
                for b in range(c0, hd):  # target rows i = rows[b] >= j: row b of d read once, in cache
                    pt = off + relrow[p0 + b] * w - f
                    pb = offd + b * wd
                    for a in range(c0, min(b + 1, c1)):
                        values[pt + superrows[rpd + a]] -= _dot(values, pb, work, (a - c0) * wd, wd)
        for r in range(w):  # dense L D L^T of the diagonal block, by bordering
            pr = off + r * w
            for c in range(r):  # u_rc = L_rc D_c
                values[pr + c] -= _dot(values, pr, values, off + c * w, c)
            piv = values[pr + r]
            for c in range(r):
                u = values[pr + c]
                lrc = u / values[off + c * (w + 1)]
                piv -= u * lrc
                values[pr + c] = lrc
            if not (piv != 0.0 and abs(piv) < math.inf):
                return f + r, negatives
            negatives += 1 if piv < 0.0 else 0
            values[pr + r] = piv
        for c0 in range(0, w, BORDER_TILE):  # the rows below, u_rc the same dots, BORDER_TILE rows c in cache
            for r in range(w, h):
                pr = off + r * w
                for c in range(c0, min(w, c0 + BORDER_TILE)):
                    values[pr + c] -= _dot(values, pr, values, off + c * w, c)
        for r in range(w, h):
            pr = off + r * w
            for c in range(w):
                values[pr + c] /= values[off + c * (w + 1)]
    return -1, negatives


@njit(**NJIT_OPTIONS)
def sparse_ldl_solve(values, sfirst, superptr, superrows, soff, perm, b, x, work):
    """``x = A^{-1} b`` with the factor of :func:`sparse_ldl_factor`.

    ``b, x (N,)`` in system numbering (``x`` may be ``b``), ``work (N,)`` scratch; the other arrays of the
    :class:`SparseLDL`.
    """
    n, ns = len(perm), len(sfirst) - 1
    for i in range(n):
        work[perm[i]] = b[i]
    for s in range(ns):  # L z = b: a dot per row of each block
        f, w, rp, off = sfirst[s], sfirst[s + 1] - sfirst[s], superptr[s], soff[s]
        for r in range(w):
            work[f + r] -= _dot(values, off + r * w, work, f, r)
        for r in range(w, superptr[s + 1] - rp):
            work[superrows[rp + r]] -= _dot(values, off + r * w, work, f, w)
    for s in range(ns):  # D w = z
        w, off = sfirst[s + 1] - sfirst[s], soff[s]
        for c in range(w):
            work[sfirst[s] + c] /= values[off + c * (w + 1)]
    for s in range(ns - 1, -1, -1):  # L^T x = w: an axpy per row of each block
        f, w, rp, off = sfirst[s], sfirst[s + 1] - sfirst[s], superptr[s], soff[s]
        for r in range(superptr[s + 1] - rp - 1, -1, -1):
            xr = work[superrows[rp + r]]
            pr = off + r * w
            for c in range(min(r, w)):
                work[f + c] -= values[pr + c] * xr
    for i in range(n):
        x[i] = work[perm[i]]
