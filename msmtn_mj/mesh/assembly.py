"""Scatter of per-triangle vectors and matrices into global arrays (:class:`TriangleAssembler`).

Here, below :mod:`msmtn_mj.elastic`, because follower-pressure loads (:mod:`msmtn_mj.loads`) assemble with it too;
it needs the triangles and nothing of a material or a model.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class TriangleAssembler:
    """Scatter of per-triangle vectors and ``9 x 9`` matrices into global arrays, index arrays built once.

    The global dof order is ``3 * v + c`` (vertex ``v``, component ``c``); an element's dof order is
    ``3 * a + c`` for its corner ``a``.

    Args:
        triangles: ``(m, 3) int`` vertex indices.
        n_vertices: number of vertices ``n``.
    """

    def __init__(self, triangles: np.ndarray, n_vertices: int):
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.n_vertices = int(n_vertices)
        self._slot = None  # sparsity pattern, built on the first call of ``matrix``

    def _pattern(self) -> None:
        ndof = 3 * self.n_vertices
        dofs = (3 * self.triangles[:, :, None] + np.arange(3)).reshape(-1, 9)
        rows = np.repeat(dofs, 9, axis=1).ravel()
        cols = np.tile(dofs, (1, 9)).ravel()
        keys, self._slot = np.unique(rows * ndof + cols, return_inverse=True)
        self._slot = self._slot.ravel()
        self._indices = (keys % ndof).astype(np.int32)
        counts = np.bincount(keys // ndof, minlength=ndof)
        self._indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

    def matrix(self, ke: np.ndarray) -> sp.csr_matrix:
        """Sum of element matrices ``ke (m, 9, 9) float`` as a ``(3n, 3n)`` CSR matrix."""
        if self._slot is None:
            self._pattern()
        data = np.bincount(self._slot, weights=ke.ravel(), minlength=len(self._indices))
        ndof = 3 * self.n_vertices
        return sp.csr_matrix((data, self._indices.copy(), self._indptr.copy()), shape=(ndof, ndof))

    def vector(self, fe: np.ndarray) -> np.ndarray:
        """Sum of element nodal vectors ``fe (m, 3, 3) float`` (element, corner, component) as ``(n, 3)``."""
        out = np.zeros((self.n_vertices, 3))
        idx = self.triangles.ravel()
        for c in range(3):
            out[:, c] = np.bincount(idx, weights=fe[:, :, c].ravel(), minlength=self.n_vertices)
        return out
