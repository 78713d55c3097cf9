"""Tests for runtime/native/solve.py: envelope layout, assembly through ``pos``, Cholesky factor and solve.

The references are assembled independently (scipy.sparse from the triangles and ``index``, dense numpy);
the envelope is read back into a dense lower triangle from ``first`` and ``rowptr``.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.native.solve import Envelope, add_blocks, envelope_factor, envelope_solve

#: L L^T against A: a Cholesky factor reproduces A to a few ulps times the row width.
_FACTOR_RTOL = 1e-12
#: Solve against numpy: both backward stable, the matrices' condition numbers are about 1e2.
_SOLVE_RTOL = 1e-10


def _shuffled_grid(n: int, seed: int) -> Mesh:
    """``Mesh.grid(1, 1, n, n)`` with its vertices renumbered at random."""
    grid = Mesh.grid(1.0, 1.0, n, n)
    new_to_old = np.random.default_rng(seed).permutation(grid.n_vertices)
    old_to_new = np.argsort(new_to_old)
    return Mesh(grid.vertices[new_to_old], old_to_new[grid.triangles])


_MESHES = {
    "grid": lambda: Mesh.grid(1.0, 1.0, 8, 8),
    "disk": lambda: Mesh.disk(0.5, 0.1),
    "shuffled-grid": lambda: _shuffled_grid(8, 3),
}
_CASES = [(name, fix) for name in _MESHES for fix in (False, True)]


def _index(mesh: Mesh, fix: bool, rng) -> np.ndarray:
    """``(n,)`` dof index: boundary fixed (-1) if ``fix``, the free vertices' triples in random order."""
    index = np.full(mesh.n_vertices, -1)
    free = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices() if fix else [])
    index[rng.permutation(free)] = 3 * np.arange(len(free))
    return index


def _system(mesh: Mesh, index: np.ndarray, rng):
    """Random PSD blocks ``(m, 9, 9)``, masses ``(N,)`` and the dense ``A``, ``(N, N)`` bool pattern."""
    n_dof = 3 * int((index >= 0).sum())
    b = rng.standard_normal((mesh.n_triangles, 9, 6))
    blocks = b @ b.transpose(0, 2, 1) / 9.0
    masses = rng.uniform(0.5, 1.5, n_dof)
    dof = (index[mesh.triangles][:, :, None] + np.arange(3)).reshape(-1, 9)
    dof[np.repeat(index[mesh.triangles] < 0, 3, axis=1)] = -1
    rows, cols = np.broadcast_arrays(dof[:, :, None], dof[:, None, :])
    ok = (rows >= 0) & (cols >= 0)
    a = sp.coo_matrix((blocks[ok], (rows[ok], cols[ok])), shape=(n_dof, n_dof)).toarray() + np.diag(masses)
    pattern = sp.coo_matrix((np.ones(ok.sum()), (rows[ok], cols[ok])), shape=(n_dof, n_dof)).toarray() != 0
    return blocks, masses, a, pattern | np.eye(n_dof, dtype=bool)


def _assemble(env: Envelope, blocks: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """``(size,)`` values of A through ``pos`` and ``diag``."""
    values = np.zeros(env.size)
    add_blocks(values, env.pos, blocks)
    values[env.diag] += masses
    return values


def _dense_lower(env: Envelope, values: np.ndarray) -> np.ndarray:
    """``(N, N)`` lower triangle held by the envelope, in permuted order."""
    n = len(env.first)
    out = np.zeros((n, n))
    for r in range(n):
        out[r, env.first[r] : r + 1] = values[env.rowptr[r] : env.rowptr[r + 1]]
    return out


def _permuted(env: Envelope, a: np.ndarray) -> np.ndarray:
    """``a`` in the envelope's row order: ``out[perm[i], perm[j]] = a[i, j]``."""
    q = np.argsort(env.perm)
    return a[np.ix_(q, q)]


def _profile(pattern: np.ndarray) -> int:
    """Envelope size of a symmetric bool pattern: sum over rows of (row - first nonzero column + 1)."""
    return int(sum(r - np.flatnonzero(pattern[r, : r + 1])[0] + 1 for r in range(len(pattern))))


def _setup(name: str, fix: bool, seed: int = 0):
    rng = np.random.default_rng(seed)
    mesh = _MESHES[name]()
    index = _index(mesh, fix, rng)
    env = Envelope.from_triangles(mesh.triangles, index)
    return rng, mesh, index, env, *_system(mesh, index, rng)


@pytest.mark.parametrize("name, fix", _CASES)
def test_layout(name, fix):
    """The permutation keeps vertex triples together; first, rowptr, size, dtypes and the -1 of fixed dofs in pos."""
    _, mesh, index, env, _, _, a, _ = _setup(name, fix)
    n = len(a)
    assert n == 3 * (index >= 0).sum() and len(env.first) == n and len(env.rowptr) == n + 1
    assert np.array_equal(np.sort(env.perm), np.arange(n))
    x = index[index >= 0]
    assert np.all(env.perm[x] % 3 == 0) and np.all(env.perm[x + 1] == env.perm[x] + 1)
    assert np.all(env.perm[x + 2] == env.perm[x] + 2)
    assert np.all((env.first >= 0) & (env.first <= np.arange(n)))
    assert env.rowptr[0] == 0 and np.array_equal(np.diff(env.rowptr), np.arange(n) - env.first + 1)
    assert env.size == env.rowptr[-1] and env.nbytes == 8 * env.size
    assert all(arr.dtype == np.int64 for arr in (env.perm, env.first, env.rowptr, env.pos, env.diag))
    assert env.pos.shape == (mesh.n_triangles, 9, 9)
    fixed = np.repeat(index[mesh.triangles] < 0, 3, axis=1)
    assert np.all(env.pos[fixed] == -1) and np.all(env.pos.transpose(0, 2, 1)[fixed] == -1)


@pytest.mark.parametrize("name, fix", _CASES)
def test_pos_assembles_lower_envelope(name, fix):
    """Adding blocks through pos gives A's lower triangle, which lies in the (tight) envelope; diag is A's diagonal."""
    _, _, _, env, blocks, masses, a, pattern = _setup(name, fix)
    values = _assemble(env, blocks, masses)
    ap = _permuted(env, a)
    lower = _dense_lower(env, values)
    np.testing.assert_allclose(lower, np.tril(ap), rtol=1e-14, atol=1e-14 * np.abs(a).max())
    np.testing.assert_array_equal(values[env.diag], np.diag(a))
    inside = _dense_lower(env, np.ones(env.size)) != 0
    pp = _permuted(env, pattern)
    assert not np.any(np.tril(pp) & ~inside)  # every nonzero of the lower triangle lies in the envelope
    assert env.size == _profile(pp)  # and the envelope is no larger than the pattern needs


def _ldl(env: Envelope, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit lower ``L`` and the diagonal ``D`` held in a factored envelope (permuted order)."""
    low = _dense_lower(env, values)
    d = np.diag(low).copy()
    return low - np.diag(d) + np.eye(len(d)), d


@pytest.mark.parametrize("name, fix", _CASES)
def test_factor_reconstructs(name, fix):
    """The factor in the envelope is the L D L^T factor of the permuted A (D from numpy's Cholesky)."""
    _, _, _, env, blocks, masses, a, _ = _setup(name, fix, seed=1)
    values = _assemble(env, blocks, masses)
    assert envelope_factor(values, env.first, env.rowptr) == (-1, 0)
    low, d = _ldl(env, values)
    ap = _permuted(env, a)
    assert np.abs(low @ np.diag(d) @ low.T - ap).max() <= _FACTOR_RTOL * np.abs(ap).max()
    chol = np.linalg.cholesky(ap)  # L D L^T = (L sqrt D)(L sqrt D)^T
    np.testing.assert_allclose(d, np.diag(chol) ** 2, rtol=1e-10)


@pytest.mark.parametrize("name, fix", _CASES)
def test_indefinite_matrix_factors_and_counts_its_negative_eigenvalues(name, fix):
    """A symmetric indefinite A (SPD blocks minus a large diagonal) factors and solves.

    Its negative pivots number its negative eigenvalues (Sylvester's law of inertia; numpy's eigvalsh).
    """
    rng, _, _, env, blocks, masses, a, _ = _setup(name, fix, seed=4)
    w = np.linalg.eigvalsh(a)
    shift = 0.5 * (w[len(w) // 2] + w[len(w) // 2 + 1])  # half way between two eigenvalues: well conditioned
    values = _assemble(env, blocks, masses - shift)
    a = a - shift * np.eye(len(a))
    row, negatives = envelope_factor(values, env.first, env.rowptr)
    assert row == -1
    assert negatives == np.sum(np.linalg.eigvalsh(a) < 0.0) > 0
    b = rng.standard_normal(len(a))
    x, work = np.zeros_like(b), np.zeros_like(b)
    envelope_solve(values, env.first, env.rowptr, env.perm, b, x, work)
    ref = np.linalg.solve(a, b)
    assert np.linalg.norm(x - ref) <= 1e-8 * np.linalg.norm(ref)


@pytest.mark.parametrize("name, fix", _CASES)
def test_solve(name, fix):
    """envelope_solve against numpy.linalg.solve, b untouched, and with x aliasing b."""
    rng, _, _, env, blocks, masses, a, _ = _setup(name, fix, seed=2)
    values = _assemble(env, blocks, masses)
    assert envelope_factor(values, env.first, env.rowptr) == (-1, 0)
    b = rng.standard_normal(len(a))
    ref = np.linalg.solve(a, b)
    x, work = np.full_like(b, np.nan), np.full_like(b, np.nan)
    b_copy = b.copy()
    envelope_solve(values, env.first, env.rowptr, env.perm, b, x, work)
    assert np.array_equal(b, b_copy)
    assert np.linalg.norm(x - ref) <= _SOLVE_RTOL * np.linalg.norm(ref)
    envelope_solve(values, env.first, env.rowptr, env.perm, b, b, work)  # x is b
    np.testing.assert_array_equal(b, x)


def test_rcm_shrinks_envelope():
    """On a randomly numbered grid RCM shrinks the envelope well below the natural order's."""
    mesh = _shuffled_grid(16, 7)
    index = 3 * np.arange(mesh.n_vertices)
    _, _, _, pattern = _system(mesh, index, np.random.default_rng(0))
    natural = _profile(pattern)
    env = Envelope.from_triangles(mesh.triangles, index)
    assert env.size < natural / 4
    rcm_grid = Envelope.from_triangles(Mesh.grid(1.0, 1.0, 16, 16).triangles, index)
    assert env.size < 1.5 * rcm_grid.size  # about as small as RCM on the grid's own numbering


@pytest.mark.parametrize("bad", [0.0, np.nan, np.inf])
def test_zero_or_nonfinite_pivot_is_reported(bad):
    """A zero or non-finite pivot is reported as its permuted row, not left as NaN."""
    rng, mesh, index, env, blocks, masses, a, _ = _setup("grid", True, seed=3)
    k = 3 * (len(a) // 6) + 1
    masses[k] = bad
    values = _assemble(env, 0.0 * blocks, masses)
    assert envelope_factor(values, env.first, env.rowptr)[0] == env.perm[k]


def test_all_fixed_is_empty():
    """With every vertex fixed the system is empty and factor and solve are no-ops."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    env = Envelope.from_triangles(mesh.triangles, np.full(mesh.n_vertices, -1))
    assert env.size == 0 and len(env.perm) == 0 and np.all(env.pos == -1)
    values, empty = np.zeros(0), np.zeros(0)
    assert envelope_factor(values, env.first, env.rowptr) == (-1, 0)
    envelope_solve(values, env.first, env.rowptr, env.perm, empty, empty, empty)


_TRI = Mesh.grid(1.0, 1.0, 2, 2).triangles
_GOOD = 3 * np.arange(9)


@pytest.mark.parametrize(
    "triangles, index, match",
    [
        (_TRI, _GOOD[:, None], "index must be a 1D integer array"),
        (_TRI, _GOOD.astype(float), "index must be a 1D integer array"),
        (_TRI[:, :2], _GOOD, r"triangles must be an \(m, 3\)"),
        (_TRI, _GOOD[:8], "outside 0..7"),
        (np.where(_TRI == 0, -1, _TRI), _GOOD, "outside 0..8"),
        (_TRI, np.where(_GOOD == 6, -2, _GOOD), "-1 .fixed. or >= 0"),
        (_TRI, np.where(_GOOD == 6, 7, _GOOD), "0, 3, ..., 24, each once"),
        (_TRI, np.where(_GOOD == 24, 27, _GOOD), "0, 3, ..., 24, each once"),
        (_TRI, np.where(_GOOD == 6, 3, _GOOD), "0, 3, ..., 24, each once"),
    ],
)
def test_bad_input(triangles, index, match):
    """Malformed triangles or index are refused with a message naming the problem."""
    with pytest.raises(ValueError, match=match):
        Envelope.from_triangles(triangles, index)
