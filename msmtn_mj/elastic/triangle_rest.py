"""An elastic model with its own rest shape per triangle: :class:`TriangleRest`.

A pre-stress (:mod:`msmtn_mj.prestress`) can ask every triangle for a rest shape of its own, which no single rest
mesh has. :class:`TriangleRest` builds any model on the "exploded" rest mesh (three vertices per triangle) and
gathers the given mesh's positions onto it; for the spring models this is the merged edge spring with a rest length
per triangle (two linear springs on one edge act as one of the summed constant and their weighted rest length).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh


class TriangleRest:
    """An elastic model with its own rest shape per triangle, on the given mesh's vertices.

    ``inner`` is built on the exploded mesh (vertex ``3 e + a`` is corner ``a`` of triangle ``e``, at its rest
    position); positions ``x (n, 3)`` of the given mesh are gathered to the corners, forces scattered back.

    Args:
        inner: the model of the exploded rest mesh (``energy``, ``forces``, ``tangent``).
        mesh: the given mesh (its vertices are the tensioned state, not a rest shape).
        material: the material.
    """

    def __init__(self, inner, mesh: Mesh, material: Material):
        self.inner, self.mesh, self.material = inner, mesh, material
        self.model = getattr(inner, "model", None)
        tri = mesh.triangles
        cols = (3 * tri[:, :, None] + np.arange(3)).ravel()
        self._gather = sp.csr_matrix(
            (np.ones(cols.size), (np.arange(cols.size), cols)), shape=(cols.size, 3 * mesh.n_vertices)
        )

    def _corners(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float64)[self.mesh.triangles].reshape(-1, 3)

    def energy(self, x: np.ndarray) -> float:
        """Elastic energy at ``x (n, 3) float``."""
        return float(self.inner.energy(self._corners(x)))

    def forces(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3) float`` internal forces at ``x (n, 3) float``."""
        fe = np.asarray(self.inner.forces(self._corners(x))).ravel()
        return (self._gather.T @ fe).reshape(-1, 3)

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """``(3n, 3n)`` tangent stiffness at ``x (n, 3) float``."""
        return sp.csr_matrix(self._gather.T @ sp.csr_matrix(self.inner.tangent(self._corners(x))) @ self._gather)

    def stress(self, x: np.ndarray) -> np.ndarray:
        """Per-triangle stress of ``inner`` (models that have one), triangles in the mesh's order."""
        return self.inner.stress(self._corners(x))

    def tension_state(self, x: np.ndarray) -> np.ndarray:
        """Per-triangle tension-field state of ``inner`` (models that have one)."""
        return self.inner.tension_state(self._corners(x))
