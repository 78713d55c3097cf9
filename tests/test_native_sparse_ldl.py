"""Tests for runtime/native/sparse_ldl.py: nested-dissection order, supernodal pattern, assembly, factor and solve.

The references are independent: the matrix assembled by scipy.sparse from the triangles and ``index``, dense
numpy solves and eigenvalues, a dense ``L D L^T`` written out below (its nonzeros counted for ``nnz``), and the
envelope solver of runtime/native/solve.py.
"""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.sparse as sp
from test_native_solve import _index, _shuffled_grid

from msmtn_mj import Material
from msmtn_mj.damping import StrainKinematics
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.solve import Envelope, add_blocks, envelope_factor, envelope_solve
from msmtn_mj.runtime.native.sparse_ldl import (
    ORDERINGS,
    SparseLDL,
    nested_dissection,
    sparse_ldl_factor,
    sparse_ldl_solve,
)
from msmtn_mj.runtime.native.tangent import add_cst_tangent

#: L D L^T against A, relative to |L| |D| |L|^T (the backward error bound of a factor without pivoting, about
#: the dot length, a few hundred, times the unit round-off, 1.1e-16).
_FACTOR_RTOL = 1e-12
#: Solve against numpy: both backward stable; the indefinite matrices' condition numbers reach about 1e4.
_SOLVE_RTOL = 1e-9


_MESHES = {
    "grid": lambda: Mesh.grid(1.0, 1.0, 9, 7),
    "disk": lambda: Mesh.disk(0.5, 0.08),
    "shuffled-grid": lambda: _shuffled_grid(8, 3),
}
_CASES = [(name, fix) for name in _MESHES for fix in (False, True)]


def _system(mesh: Mesh, index: np.ndarray, rng, shift: float = 0.0):
    """Random symmetric blocks ``(m, 9, 9)`` (PSD minus ``shift I``), masses ``(N,)`` and the dense ``A``."""
    n_dof = 3 * int((index >= 0).sum())
    b = rng.standard_normal((mesh.n_triangles, 9, 6))
    blocks = b @ b.transpose(0, 2, 1) / 9.0 - shift * np.eye(9)
    masses = rng.uniform(0.5, 1.5, n_dof)
    dof = (index[mesh.triangles][:, :, None] + np.arange(3)).reshape(-1, 9)
    dof[np.repeat(index[mesh.triangles] < 0, 3, axis=1)] = -1
    rows, cols = np.broadcast_arrays(dof[:, :, None], dof[:, None, :])
    ok = (rows >= 0) & (cols >= 0)
    a = sp.coo_matrix((blocks[ok], (rows[ok], cols[ok])), shape=(n_dof, n_dof)).toarray() + np.diag(masses)
    return blocks, masses, a


def _assemble(s: SparseLDL, blocks: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """``(size,)`` values of A through ``pos`` and ``diag``."""
    values = s.zeros()
    add_blocks(values, s.pos, blocks)
    values[s.diag] += masses
    return values


def _factor(s: SparseLDL, values: np.ndarray):
    """:func:`sparse_ldl_factor` in place with fresh scratch."""
    return sparse_ldl_factor(values, s.sfirst, s.superptr, s.superrows, s.soff, s.updptr, s.upd, s.relrow, s.work())


def _solve(s: SparseLDL, values: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
    """:func:`sparse_ldl_solve` with fresh scratch."""
    sparse_ldl_solve(values, s.sfirst, s.superptr, s.superrows, s.soff, s.perm, b, x, np.zeros(s.n_dofs))


def _dense_lower(s: SparseLDL, values: np.ndarray) -> np.ndarray:
    """``(N, N)`` lower triangle held by the supernodes' blocks, in permuted order."""
    out = np.zeros((s.n_dofs, s.n_dofs))
    for k in range(s.n_supernodes):
        f, w = s.sfirst[k], s.sfirst[k + 1] - s.sfirst[k]
        rows = s.superrows[s.superptr[k] : s.superptr[k + 1]]
        block = values[s.soff[k] : s.soff[k + 1]].reshape(len(rows), w)
        out[rows, f : f + w] = block
    return np.tril(out)


def _permuted(s: SparseLDL, a: np.ndarray) -> np.ndarray:
    """``a`` in the factor's row order: ``out[perm[i], perm[j]] = a[i, j]``."""
    q = np.argsort(s.perm)
    return a[np.ix_(q, q)]


def _dense_ldl(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit lower ``L`` and ``d`` of ``a = L diag(d) L^T`` by the textbook column recurrence, no pivoting."""
    n = len(a)
    low, d = np.eye(n), np.zeros(n)
    for j in range(n):
        d[j] = a[j, j] - (low[j, :j] ** 2) @ d[:j]
        low[j + 1 :, j] = (a[j + 1 :, j] - low[j + 1 :, :j] @ (d[:j] * low[j, :j])) / d[j]
    return low, d


@pytest.mark.parametrize("ordering", ORDERINGS)
@pytest.mark.parametrize(("name", "fix"), _CASES)
def test_assembly_through_pos_is_the_lower_triangle(name, fix, ordering):
    """Blocks added through ``pos`` and masses through ``diag`` give exactly A's permuted lower triangle."""
    mesh = _MESHES[name]()
    rng = np.random.default_rng(0)
    index = _index(mesh, fix, rng)
    blocks, masses, a = _system(mesh, index, rng)
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices, ordering=ordering)
    values = _assemble(s, blocks, masses)
    np.testing.assert_allclose(_dense_lower(s, values), np.tril(_permuted(s, a)), rtol=0, atol=1e-13)
    assert sorted(s.perm) == list(range(s.n_dofs))
    assert np.array_equal(s.perm[::3] % 3, np.zeros(s.n_dofs // 3)), "a vertex's dofs stay together"


@pytest.mark.parametrize("ordering", ORDERINGS)
@pytest.mark.parametrize("shift", [0.0, 0.45])
@pytest.mark.parametrize(("name", "fix"), _CASES)
def test_factor_and_solve_match_numpy(name, fix, shift, ordering):
    """SPD and indefinite: L D L^T reproduces A, the solve equals numpy's, negatives equals the eigenvalue count."""
    mesh = _MESHES[name]()
    rng = np.random.default_rng(1)
    index = _index(mesh, fix, rng)
    blocks, masses, a = _system(mesh, index, rng, shift)
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices, ordering=ordering)
    values = _assemble(s, blocks, masses)
    row, negatives = _factor(s, values)
    assert row == -1
    eig = np.linalg.eigvalsh(a)
    assert negatives == int((eig < 0).sum())
    if shift:
        assert negatives > 0, "the shifted case must be indefinite"
    low = _dense_lower(s, values)
    d = np.diag(low).copy()
    unit = low - np.diag(d) + np.eye(len(d))
    bound = np.abs(unit) @ np.diag(np.abs(d)) @ np.abs(unit).T
    assert (np.abs(unit @ np.diag(d) @ unit.T - _permuted(s, a)) <= _FACTOR_RTOL * bound).all()
    b = rng.standard_normal(s.n_dofs)
    want = np.linalg.solve(a, b)
    x = np.zeros(s.n_dofs)
    _solve(s, values, b, x)
    np.testing.assert_allclose(x, want, rtol=0, atol=_SOLVE_RTOL * np.abs(want).max())
    _solve(s, values, b, b)  # in place: x is b
    np.testing.assert_allclose(b, want, rtol=0, atol=_SOLVE_RTOL * np.abs(want).max())


@pytest.mark.parametrize("shift", [0.0, 0.45])
def test_matches_the_envelope_solver(shift):
    """The sparse factor's solve and inertia equal the envelope's on the same assembled system."""
    mesh = Mesh.disk(0.5, 0.06)
    rng = np.random.default_rng(2)
    index = _index(mesh, True, rng)
    blocks, masses, _ = _system(mesh, index, rng, shift)
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices)
    env = Envelope.from_triangles(mesh.triangles, index)
    vs = _assemble(s, blocks, masses)
    ve = np.zeros(env.size)
    add_blocks(ve, env.pos, blocks)
    ve[env.diag] += masses
    (rs, ns), (re, ne) = _factor(s, vs), envelope_factor(ve, env.first, env.rowptr)
    assert rs == re == -1 and ns == ne
    b = rng.standard_normal(s.n_dofs)
    xs, xe = np.zeros_like(b), np.zeros_like(b)
    _solve(s, vs, b, xs)
    envelope_solve(ve, env.first, env.rowptr, env.perm, b, xe, np.zeros_like(b))
    np.testing.assert_allclose(xs, xe, rtol=0, atol=_SOLVE_RTOL * np.abs(xe).max())


@pytest.mark.parametrize(("squeeze", "mass"), [(1.02, 1.0), (0.9, 1e-4)])
def test_cst_tangent_through_pos_matches_the_envelope(squeeze, mass):
    """The native CST tangent (compression kept) plus a mass diagonal: the envelope's inertia and solution.

    Stretched and heavy, the matrix is positive definite; squeezed and light, compression makes it indefinite.
    """
    mesh = Mesh.disk(0.5, 0.07)
    rng = np.random.default_rng(7)
    index = _index(mesh, True, rng)
    material = Material(80000.0, 0.4, 0.001, 10.0)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, material.thickness, material.D)
    kv, dmat = nk.kv_table(kin), np.ascontiguousarray(material.D, dtype=np.float64).ravel()
    x = mesh.vertices * np.array([squeeze, squeeze, 1.0])
    x[:, 2] += 1e-3 * rng.standard_normal(mesh.n_vertices)
    tri = np.ascontiguousarray(mesh.triangles.T, dtype=np.int32)
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices)
    env = Envelope.from_triangles(mesh.triangles, index)
    masses = np.full(s.n_dofs, mass)
    vs, ve = s.zeros(), np.zeros(env.size)
    for obj, values in ((s, vs), (env, ve)):
        values[obj.diag] += masses
        add_cst_tangent(x, tri, kv, dmat, obj.pos, values, False)
    (rs, ns), (re, ne) = _factor(s, vs), envelope_factor(ve, env.first, env.rowptr)
    assert rs == re == -1 and ns == ne
    assert (ns > 0) == (squeeze < 1.0), "the squeezed case must be indefinite, the stretched one definite"
    b = rng.standard_normal(s.n_dofs)
    xs, xe = np.zeros_like(b), np.zeros_like(b)
    _solve(s, vs, b, xs)
    envelope_solve(ve, env.first, env.rowptr, env.perm, b, xe, np.zeros_like(b))
    np.testing.assert_allclose(xs, xe, rtol=0, atol=_SOLVE_RTOL * np.abs(xe).max())


@pytest.mark.parametrize("ordering", ORDERINGS)
def test_nnz_equals_a_dense_factor_count(ordering):
    """``nnz`` is the number of nonzeros of a dense L D L^T of the permuted matrix, and the blocks hold them all."""
    mesh = Mesh.grid(1.0, 1.0, 7, 6)
    rng = np.random.default_rng(3)
    index = _index(mesh, True, rng)
    blocks, masses, a = _system(mesh, index, rng)
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices, ordering=ordering)
    low, _ = _dense_ldl(_permuted(s, a))
    nonzero = np.tril(low, -1) != 0.0  # random entries: an exact cancellation has probability 0
    assert s.nnz == int(nonzero.sum())
    held = _dense_lower(s, np.ones(s.size)) != 0.0
    assert not (nonzero & ~held).any(), "a nonzero of L outside the stored blocks"
    assert s.size == s.n_dofs + s.nnz + s.stored_zeros + sum(w * (w - 1) // 2 for w in np.diff(s.sfirst)), (
        "size: the diagonal, the nonzeros, the relaxed zeros and the unused upper triangles"
    )


def test_nested_dissection_fills_less_than_rcm():
    """On a 40 x 40 grid nested dissection's L has fewer nonzeros than reverse Cuthill-McKee's and the envelope."""
    mesh = Mesh.grid(1.0, 1.0, 40, 40)
    index = _index(mesh, True, np.random.default_rng(4))
    nd = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices, ordering="nd")
    rcm = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices, ordering="rcm")
    env = Envelope.from_triangles(mesh.triangles, index)
    assert nd.nnz < 0.8 * rcm.nnz
    assert nd.nnz < 0.8 * (env.size - env.first.size), "the envelope's strict lower part"


@pytest.mark.parametrize("leaf_size", [1, 4, 32, 10_000])
def test_nested_dissection_order_is_a_permutation_with_separators_last(leaf_size):
    """The order is a permutation; above the leaves, the last vertex eliminated separates the graph's halves."""
    mesh = Mesh.grid(1.0, 1.0, 12, 12)
    e = mesh.edges()
    order = nested_dissection(mesh.vertices, e[:, 0], e[:, 1], leaf_size=leaf_size)
    assert sorted(order) == list(range(mesh.n_vertices))
    if leaf_size < mesh.n_vertices:  # removing the top separator (a grid line) must disconnect the mesh
        line = mesh.vertices[order[-1], 0]
        sep = np.flatnonzero(np.isclose(mesh.vertices[:, 0], line))
        keep = np.setdiff1d(np.arange(mesh.n_vertices), sep)
        assert set(order[-len(sep) :]) == set(sep)
        ok = np.isin(e, keep).all(axis=1)
        graph = sp.coo_matrix((np.ones(ok.sum()), (e[ok, 0], e[ok, 1])), shape=(mesh.n_vertices,) * 2)
        n_comp, labels = sp.csgraph.connected_components(graph, directed=False)
        assert len(np.unique(labels[keep])) == 2


def test_threads_share_the_pattern():
    """Factor and solve in two threads at once, each with its own values and work: the sequential answer."""
    mesh = Mesh.grid(1.0, 1.0, 24, 24)
    rng = np.random.default_rng(6)
    index = _index(mesh, True, rng)
    blocks, masses, _ = _system(mesh, index, rng, 0.3)
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices)
    rhs = rng.standard_normal((4, s.n_dofs))

    def run(b):
        values = _assemble(s, blocks, masses)
        out = np.zeros_like(b)
        return _factor(s, values), _solve(s, values, b, out), out

    sequential = [run(b) for b in rhs]
    with ThreadPoolExecutor(2) as pool:
        parallel = list(pool.map(run, rhs))
    for (fs, _, xs), (fp, _, xp) in zip(sequential, parallel, strict=True):
        assert fs == fp
        assert np.array_equal(xs, xp), "a fixed order of operations: bit for bit"


def test_zero_and_nan_pivots_are_reported():
    """A zero or NaN pivot returns its permuted row and the negative pivots before it."""
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    index = _index(mesh, True, np.random.default_rng(5))
    s = SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices)
    blocks = np.zeros((mesh.n_triangles, 9, 9))
    rows = np.arange(s.n_dofs)
    masses = np.where(s.perm % 4 == 1, -1.0, 1.0)  # diagonal matrix: D is the masses in permuted order
    bad = s.n_dofs // 2
    for poison in (0.0, np.nan):
        m = masses.copy()
        m[s.perm == bad] = poison
        row, negatives = _factor(s, _assemble(s, blocks, m))
        assert row == bad
        assert negatives == int(((rows[s.perm] < bad) & (m < 0)).sum())


def test_bad_input_raises_naming_the_argument():
    """Wrong shapes, out-of-range triangles, bad index triples, vertices and ordering raise ValueError."""
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    index = 3 * np.arange(mesh.n_vertices)
    with pytest.raises(ValueError, match="triangles"):
        SparseLDL.from_triangles(mesh.triangles[:, :2], index, mesh.vertices)
    with pytest.raises(ValueError, match="index"):
        SparseLDL.from_triangles(mesh.triangles, index + 1, mesh.vertices)
    with pytest.raises(ValueError, match="vertices"):
        SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices[:, :2])
    with pytest.raises(ValueError, match="vertices"):
        SparseLDL.from_triangles(mesh.triangles, index, np.full_like(mesh.vertices, np.nan))
    with pytest.raises(ValueError, match="ordering"):
        SparseLDL.from_triangles(mesh.triangles, index, mesh.vertices, ordering="amd")
    with pytest.raises(ValueError, match="points"):
        nested_dissection(np.zeros(5), [0], [1])
    with pytest.raises(ValueError, match="a and b"):
        nested_dissection(np.zeros((5, 2)), [0], [5])
    with pytest.raises(ValueError, match="leaf_size"):
        nested_dissection(np.zeros((5, 2)), [0], [1], leaf_size=0)


def test_empty_system():
    """All vertices fixed: an empty factor that factors and solves."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    s = SparseLDL.from_triangles(mesh.triangles, np.full(mesh.n_vertices, -1), mesh.vertices)
    assert s.size == s.nnz == s.n_dofs == 0
    assert _factor(s, s.zeros()) == (-1, 0)
