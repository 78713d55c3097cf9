r"""Incompressible hyperelastic CST membrane (model ``"fem-rubber"``): any law of :mod:`msmtn_mj.rubber`.

Per triangle, total Lagrangian as :class:`~msmtn_mj.elastic.fem.StVKFem`: ``F = sum_a x_a g_a^T (3, 2)``,
``C = F^T F (2, 2)``, ``T = tr C``, ``D = det C``; the thickness stretch is :math:`\lambda_3 = D^{-1/2}`
(incompressibility; plane stress fixes the pressure), so the law is a function ``w(T, D)`` and

.. math::
    S = 2 \frac{\partial w}{\partial C} = 2\,(w_T\, I + w_D\, D\, C^{-1}),

    \mathbb{C} = 2 \frac{\partial S}{\partial C} = 4\big[w_{TT}\, I \otimes I
    + w_{TD}\, D\,(I \otimes C^{-1} + C^{-1} \otimes I) + (w_{DD} D^2 + w_D D)\, C^{-1} \otimes C^{-1}\big]
    - 2\, w_D\, D\, (C^{-1}_{ik} C^{-1}_{jl} + C^{-1}_{il} C^{-1}_{jk}),

using :math:`\partial D / \partial C = D\,C^{-1}` and :math:`\partial C^{-1}_{ij} / \partial C_{kl} = -\tfrac12
(C^{-1}_{ik} C^{-1}_{jl} + C^{-1}_{il} C^{-1}_{jk})`. Energy ``sum A t w``, forces ``-A t F S g_a``, tangent
``A t (B^T C B + (g_a^T S g_b) I_3)`` (:func:`msmtn_mj.elastic.fem._element_tangents`). At rest ``C`` is the
plane-stress matrix of ``E = 3 mu_0``, ``nu = 1/2``: the small-strain limit is ``fem-linear`` of
``Material.rubber(law)``.

A triangle collapsed or inverted in its plane (``det C <= 0``), or for :class:`~msmtn_mj.rubber.Gent` past the
chain limit, is outside the law: energy ``inf``, forces and tangent NaN (the static solver's line search backs off).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from msmtn_mj import validation
from msmtn_mj.elastic.fem import TriangleAssembler, _element_tangents
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry

_PAIRS = ((0, 0), (1, 1), (0, 1))


class HyperelasticFem:
    """CST membrane of an incompressible hyperelastic law (``material.law``, :meth:`Material.rubber`).

    Args:
        mesh: the rest mesh (:class:`msmtn_mj.mesh.Mesh`).
        material: a :class:`msmtn_mj.material.Material` with a ``law`` (``Material.rubber`` or ``Material.fit``).

    Raises:
        ValueError: ``material`` has no law.
    """

    def __init__(self, mesh, material):
        self.mesh = validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
        self.material = validation.instance_of("material", material, Material, "msmtn_mj.Material")
        if material.law is None:
            raise ValueError(
                "material: the model 'fem-rubber' needs a hyperelastic law; build the material with "
                "Material.rubber(msmtn_mj.rubber.NeoHookean(mu), thickness=...) or Material.fit(...)"
            )
        self.law = material.law
        rest = mesh.rest_coordinates()
        self._g = geometry.shape_gradients(rest)  # (m, 3, 2)
        self._at = geometry.areas(rest) * material.thickness  # (m,)
        self._assembler = TriangleAssembler(mesh.triangles, mesh.n_vertices)

    def _state(self, x: np.ndarray):
        """``F (m, 3, 2)``, ``C^-1 (m, 2, 2)``, ``D (m,)`` and the law's six derivatives ``(m,)`` each."""
        pts = np.asarray(x, dtype=np.float64)[self.mesh.triangles]
        F = np.einsum("mac,mad->mcd", pts, self._g)
        C = np.einsum("mci,mcj->mij", F, F)
        T = C[:, 0, 0] + C[:, 1, 1]
        D = C[:, 0, 0] * C[:, 1, 1] - C[:, 0, 1] * C[:, 1, 0]
        ok = D > 0.0
        Ds = np.where(ok, D, 1.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            derivs = [np.where(ok, v, np.nan) for v in self.law.derivatives(np.where(ok, T, 2.0), Ds)]
        adj = np.stack([np.stack([C[:, 1, 1], -C[:, 0, 1]], 1), np.stack([-C[:, 1, 0], C[:, 0, 0]], 1)], 1)
        return F, adj / Ds[:, None, None], np.where(ok, D, np.nan), derivs

    @staticmethod
    def _stress(Cinv, D, w_t, w_d) -> np.ndarray:
        return 2.0 * (w_t[:, None, None] * np.eye(2) + (w_d * D)[:, None, None] * Cinv)

    @staticmethod
    def _voigt_tangent(Cinv, D, derivs) -> np.ndarray:
        _, _, w_d, w_tt, w_td, w_dd = derivs
        eye = np.eye(2)
        a, b, c, e = 4.0 * w_tt, 4.0 * w_td * D, 4.0 * (w_dd * D * D + w_d * D), -2.0 * w_d * D
        out = np.zeros((len(D), 3, 3))
        for p, (i, j) in enumerate(_PAIRS):
            for q, (k, n) in enumerate(_PAIRS):
                out[:, p, q] = (
                    a * eye[i, j] * eye[k, n]
                    + b * (eye[i, j] * Cinv[:, k, n] + Cinv[:, i, j] * eye[k, n])
                    + c * Cinv[:, i, j] * Cinv[:, k, n]
                    + e * (Cinv[:, i, k] * Cinv[:, j, n] + Cinv[:, i, n] * Cinv[:, j, k])
                )
        return out

    def thickness_stretch(self, x: np.ndarray) -> np.ndarray:
        """``(m,) float`` thickness stretch ``lambda_3 = 1 / sqrt(det C)`` of every triangle."""
        return 1.0 / np.sqrt(self._state(x)[2])

    def stress(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3) float`` in-plane second Piola-Kirchhoff stress per triangle, Voigt ``(S11, S22, S12)``."""
        _, Cinv, D, d = self._state(x)
        S = self._stress(Cinv, D, d[1], d[2])
        return np.stack([S[:, 0, 0], S[:, 1, 1], S[:, 0, 1]], axis=1)

    def material_tangent(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3, 3) float`` tangent ``dS/dE`` per triangle, Voigt (engineering shear) like ``Material.D``."""
        _, Cinv, D, d = self._state(x)
        return self._voigt_tangent(Cinv, D, d)

    def energy(self, x: np.ndarray) -> float:
        """Strain energy ``sum_e A t w`` of positions ``x (n, 3) float`` (``inf`` outside the law's domain)."""
        total = float(np.sum(self._at * self._state(x)[3][0]))
        return total if math.isfinite(total) else math.inf

    def forces(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3) float`` internal forces ``-dW/dx``."""
        F, Cinv, D, d = self._state(x)
        P = np.einsum("mcd,mde->mce", F, self._stress(Cinv, D, d[1], d[2]))
        return self._assembler.vector(-self._at[:, None, None] * np.einsum("mce,mae->mac", P, self._g))

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """``(3n, 3n)`` consistent tangent stiffness ``-d forces / dx``: material plus geometric part."""
        F, Cinv, D, d = self._state(x)
        S = self._stress(Cinv, D, d[1], d[2])
        return self._assembler.matrix(_element_tangents(F, self._g, self._voigt_tangent(Cinv, D, d), S, self._at))
