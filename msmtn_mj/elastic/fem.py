"""Finite-element membranes: the linear CST element, a geometrically nonlinear StVK and a neo-Hookean membrane.

All three follow the package's elastic-model interface (``energy``, ``forces``, ``tangent`` of the
current positions ``x (n, 3)``) and are the reference the mass-spring models are measured against. Every
triangle is a constant-strain triangle (CST) measured in its own rest plane
(:func:`msmtn_mj.mesh.geometry.rest_coordinates`), so curved membranes need no special treatment.

``material.D`` is given in the membrane's frame (for a flat mesh in the xy plane, the global axes) and rotated
into each triangle's rest frame (:meth:`msmtn_mj.material.Material.triangle_matrices`), the same convention
as :mod:`msmtn_mj.elastic.identification`, so FEM and MSMTN stiffnesses agree element by element and an orthotropic
fibre angle means the same thing on every triangle.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from msmtn_mj import validation
from msmtn_mj.elastic import tension_field
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry
from msmtn_mj.mesh.assembly import TriangleAssembler  # noqa: F401 (its home before mesh/; imported from here)


def cst_stiffness(rest: np.ndarray, D: np.ndarray, thickness: float) -> np.ndarray:
    r"""Linear constant-strain-triangle stiffness of every element in its own 2D frame.

    Logan, *A First Course in the Finite Element Method*, ch. 6 (the paper's Eq. (1), its "[9]"): with
    corners ``i, j, k`` at ``(x, y)``,

    .. math::
        b_i = y_j - y_k,\quad b_j = y_k - y_i,\quad b_k = y_i - y_j,\qquad
        c_i = x_k - x_j,\quad c_j = x_i - x_k,\quad c_k = x_j - x_i,

        B = \frac{1}{2A}\begin{bmatrix} b_i&0&b_j&0&b_k&0\\ 0&c_i&0&c_j&0&c_k\\ c_i&b_i&c_j&b_j&c_k&b_k
        \end{bmatrix},\qquad K = t A B^T D B.

    Args:
        rest: ``(m, 3, 2) float`` corner coordinates, counter-clockwise.
        D: ``(3, 3)`` or per-triangle ``(m, 3, 3) float`` plane-stress matrix (Voigt ``xx, yy, xy``,
            engineering shear), in each triangle's frame.
        thickness: membrane thickness ``t``.

    Returns:
        ``(m, 6, 6) float``, dof order ``(u_i, v_i, u_j, v_j, u_k, v_k)``.
    """
    rest = np.asarray(rest, dtype=np.float64)
    x, y = rest[:, :, 0], rest[:, :, 1]
    b = np.roll(y, -1, axis=1) - np.roll(y, -2, axis=1)  # b_a = y_{a+1} - y_{a+2}
    c = np.roll(x, -2, axis=1) - np.roll(x, -1, axis=1)  # c_a = x_{a+2} - x_{a+1}
    area = geometry.areas(rest)
    B = np.zeros((len(rest), 3, 6))
    B[:, 0, 0::2] = b
    B[:, 1, 1::2] = c
    B[:, 2, 0::2] = c
    B[:, 2, 1::2] = b
    B /= (2.0 * area)[:, None, None]
    D = np.broadcast_to(np.asarray(D, dtype=np.float64), (len(rest), 3, 3))
    return np.einsum("m,mpi,mpq,mqj->mij", thickness * area, B, D, B)


def refuse_tension_field(material: Material, model: str) -> None:
    """ValueError if ``material.tension_field`` is set: for the models that cannot honour the relaxation.

    Args:
        material: the material given to the model.
        model: how the message names the model.
    """
    if material.tension_field:
        raise ValueError(
            f"material: {model} cannot honour tension_field=True (the tension-field relaxation of wrinkling is "
            "implemented by the models 'msmtn' and 'fem'); use one of them or a material with tension_field=False"
        )


class LinearFem:
    r"""Linear CST membrane: each element's in-plane stiffness rotated into 3D with its rest frame.

    .. math:: K^e_{3D} = T^T K^e_{2D} T,\qquad f = -K (x - X),\qquad E = \tfrac12 (x - X)^T K (x - X)

    with ``T (6, 9)`` the block-diagonal projection onto the element's rest axes. A flat membrane has no
    transverse stiffness here, so out-of-plane loads make it singular.

    Args:
        mesh: the rest mesh (:class:`msmtn_mj.mesh.Mesh`).
        material: a :class:`msmtn_mj.material.Material`; not one with ``tension_field=True`` (a linear model has no
            principal strains to relax: ValueError, use :class:`StVKFem`).
    """

    def __init__(self, mesh, material):
        self.mesh = validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
        self.material = validation.instance_of("material", material, Material, "msmtn_mj.Material")
        refuse_tension_field(material, "LinearFem ('fem-linear')")
        X = mesh.vertices
        tri = mesh.triangles
        _, axes, _ = geometry.triangle_frames(X[tri])
        k2 = cst_stiffness(geometry.rest_coordinates(X, tri), material.triangle_matrices(mesh), material.thickness)
        T = np.zeros((len(tri), 6, 9))
        for a in range(3):
            T[:, 2 * a : 2 * a + 2, 3 * a : 3 * a + 3] = axes
        self.element_stiffness = np.einsum("mpi,mpq,mqj->mij", T, k2, T)  # (m, 9, 9)
        self._assembler = TriangleAssembler(tri, mesh.n_vertices)
        self._K = self._assembler.matrix(self.element_stiffness)

    def energy(self, x: np.ndarray) -> float:
        """Strain energy ``0.5 d^T K d`` of positions ``x (n, 3) float``."""
        d = (np.asarray(x, dtype=np.float64) - self.mesh.vertices).ravel()
        return float(0.5 * d @ (self._K @ d))

    def forces(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3) float`` internal forces ``-K (x - X)``."""
        d = (np.asarray(x, dtype=np.float64) - self.mesh.vertices).ravel()
        return -(self._K @ d).reshape(-1, 3)

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """``(3n, 3n)`` constant stiffness ``K`` (``x`` is ignored)."""
        return self._K.copy()


class StVKFem:
    r"""Geometrically nonlinear Saint Venant–Kirchhoff CST membrane, total Lagrangian.

    Per triangle, with rest shape gradients ``g_a`` (:func:`msmtn_mj.mesh.geometry.shape_gradients`):

    .. math::
        F = \sum_a x_a g_a^T \in \mathbb{R}^{3\times2},\quad E = \tfrac12 (F^T F - I),\quad
        S = D\,[E_{11}, E_{22}, 2E_{12}]^T,\quad W = A t\,\tfrac12 E : S,

        f_a = -A t\,F S g_a,\qquad
        K_{ab} = A t\,\big(B_a^T D B_b + (g_a^T S g_b)\,I_3\big),

    ``B_a (3, 3)`` the strain-displacement matrix of the current ``F``. At rest its tangent equals
    :class:`LinearFem`'s stiffness.

    With ``material.tension_field`` the energy density is the relaxed one of
    :mod:`msmtn_mj.elastic.tension_field` (wrinkling instead of compression): ``S`` is the relaxed stress and
    ``D`` in the material part is its tangent ``C = dS_rel/dE`` (the forces stay the exact gradient of the energy,
    the tangent their exact Jacobian wherever no triangle sits on a state boundary, where ``C`` jumps).

    Args:
        mesh: the rest mesh (:class:`msmtn_mj.mesh.Mesh`).
        material: a :class:`msmtn_mj.material.Material`.
        residual_stiffness: with ``material.tension_field``, the fraction ``r`` in ``[0, 1)`` of the relaxed-away
            energy kept (:func:`msmtn_mj.elastic.tension_field.relaxation`): ``0`` (default) is the exact
            relaxation; ``1e-4`` to ``1e-3`` removes the zero-stiffness modes of slack and wrinkled regions that can
            stall Newton on fine meshes, changing stresses by ``O(r)``. Only with a tension-field material.
    """

    def __init__(self, mesh, material, *, residual_stiffness: float = 0.0):
        self.mesh = validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
        self.material = validation.instance_of("material", material, Material, "msmtn_mj.Material")
        self.residual_stiffness = tension_field.residual_fraction(residual_stiffness, "residual_stiffness")
        if self.residual_stiffness and not material.tension_field:
            raise ValueError("residual_stiffness needs a material with tension_field=True (it has nothing to keep)")
        rest = mesh.rest_coordinates()
        self._g = geometry.shape_gradients(rest)  # (m, 3, 2)
        self._at = geometry.areas(rest) * material.thickness  # (m,)
        self._D = material.triangle_matrices(mesh)  # (m, 3, 3), each in its triangle's frame
        self._axes = geometry.triangle_frames(mesh.vertices[mesh.triangles])[1]  # (m, 2, 3) rest frames
        self._assembler = TriangleAssembler(mesh.triangles, mesh.n_vertices)

    def _deformation_gradient(self, x: np.ndarray) -> np.ndarray:
        pts = np.asarray(x, dtype=np.float64)[self.mesh.triangles]
        return np.einsum("mac,mad->mcd", pts, self._g)  # (m, 3, 2)

    @staticmethod
    def _green(F: np.ndarray) -> np.ndarray:
        C = np.einsum("mci,mcj->mij", F, F)
        return np.stack([0.5 * (C[:, 0, 0] - 1.0), 0.5 * (C[:, 1, 1] - 1.0), C[:, 0, 1]], axis=1)

    def _stress_voigt(self, strain: np.ndarray) -> np.ndarray:
        if self.material.tension_field:
            return tension_field.relaxed_stress(strain, self._D, residual=self.residual_stiffness)
        return np.einsum("mij,mj->mi", self._D, strain)

    def _stress_tensor(self, strain: np.ndarray) -> np.ndarray:
        s = self._stress_voigt(strain)
        return np.stack([np.stack([s[:, 0], s[:, 2]], 1), np.stack([s[:, 2], s[:, 1]], 1)], 1)

    def strain(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3) float`` Green strain per triangle, Voigt ``(E11, E22, 2 E12)`` in the rest frame."""
        return self._green(self._deformation_gradient(x))

    def stress(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3) float`` second Piola–Kirchhoff stress per triangle, Voigt ``(S11, S22, S12)``.

        The relaxed stress with ``material.tension_field``.
        """
        return self._stress_voigt(self.strain(x))

    def tension_state(self, x: np.ndarray) -> np.ndarray:
        """``(m,) int8`` per triangle: :data:`~msmtn_mj.elastic.tension_field.TAUT`, ``WRINKLED`` or ``SLACK``.

        The state of the tension-field relaxation at the triangle's Green strain: with ``material.tension_field``
        where the membrane wrinkles (``WRINKLED``) or carries nothing (``SLACK``); without it, where the plain
        StVK membrane is in compression and would wrinkle. Needs an isotropic material (ValueError otherwise).
        """
        return tension_field.tension_state(self.strain(x), self._D)

    def tension_directions(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3) float`` unit major principal strain direction ``n1`` of each triangle, in the rest configuration.

        For a ``WRINKLED`` triangle (:meth:`tension_state`) the direction of its tension, along which the wrinkles
        run (their crests are parallel to it); the sign is arbitrary. In the membrane frame's coordinates, like the
        rest mesh's vertices.
        """
        _, _, cos2, sin2 = tension_field.principal_strains(self.strain(x))
        half = 0.5 * np.arctan2(sin2, cos2)
        return np.einsum("ma,mac->mc", np.stack([np.cos(half), np.sin(half)], axis=1), self._axes)

    def energy(self, x: np.ndarray) -> float:
        """Strain energy ``sum_e A t 0.5 E : S`` of positions ``x (n, 3) float``.

        ``sum_e A t W_rel(E)`` with ``material.tension_field``.
        """
        e = self.strain(x)
        if self.material.tension_field:
            return float(np.sum(self._at * tension_field.relaxed_energy(e, self._D, residual=self.residual_stiffness)))
        return float(0.5 * np.sum(self._at * np.einsum("mi,mij,mj->m", e, self._D, e)))

    def forces(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3) float`` internal forces ``-dW/dx``."""
        F = self._deformation_gradient(x)
        S = self._stress_tensor(self._green(F))
        P = np.einsum("mcd,mde->mce", F, S)  # first Piola-Kirchhoff stress (per thickness)
        fe = -self._at[:, None, None] * np.einsum("mce,mae->mac", P, self._g)
        return self._assembler.vector(fe)

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """``(3n, 3n)`` consistent tangent stiffness ``-d forces / dx``: material plus geometric part."""
        F = self._deformation_gradient(x)
        strain = self._green(F)
        if self.material.tension_field:
            _, s, _, D = tension_field.relaxation(strain, self._D, residual=self.residual_stiffness)
            S = np.stack([np.stack([s[:, 0], s[:, 2]], 1), np.stack([s[:, 2], s[:, 1]], 1)], 1)
        else:
            S, D = self._stress_tensor(strain), self._D
        return self._assembler.matrix(_element_tangents(F, self._g, D, S, self._at))


#: Newton on the thickness stretch stops when its step in ``ln lambda_3^2`` is below this (quadratic
#: convergence: the next step would be of order 1e-26, so the root is exact to round-off).
THICKNESS_NEWTON_TOL = 1e-13
#: Newton iterations on the thickness stretch before :class:`NeoHookeanFem` gives up (a few suffice; the
#: iteration converges monotonically from its first step on, see :meth:`NeoHookeanFem._log_thickness`).
THICKNESS_NEWTON_MAX_ITER = 60


def _element_tangents(F, g, D, S, at) -> np.ndarray:
    """``(m, 9, 9)`` CST element tangents ``A t (B^T D B + (g_a^T S g_b) I_3)``, material plus geometric part.

    Args: ``F (m, 3, 2)``, shape gradients ``g (m, 3, 2)``, material tangent ``D (m, 3, 3)`` (Voigt), stress
    tensor ``S (m, 2, 2)``, ``at (m,)`` area times thickness.
    """
    m = len(g)
    B = _strain_displacement(F, g)
    k = np.einsum("mpi,mpj->mij", B, np.einsum("mpq,mqj->mpj", D, B))  # material part
    G = np.einsum("mad,mbd->mab", g, np.einsum("mde,mbe->mbd", S, g))  # g_a^T S g_b
    k = k.reshape(m, 3, 3, 3, 3)
    for c in range(3):  # geometric part (g_a^T S g_b) I_3
        k[:, :, c, :, c] += G
    return at[:, None, None] * k.reshape(m, 9, 9)


def _strain_displacement(F: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``(m, 3, 9)`` derivative of the Green strain (Voigt ``E11, E22, 2 E12``) by the corner positions."""
    m = len(g)
    B = np.zeros((m, 3, 3, 3))  # (element, strain component, corner, displacement component)
    B[:, 0] = np.einsum("ma,mc->mac", g[:, :, 0], F[:, :, 0])
    B[:, 1] = np.einsum("ma,mc->mac", g[:, :, 1], F[:, :, 1])
    B[:, 2] = np.einsum("ma,mc->mac", g[:, :, 0], F[:, :, 1]) + np.einsum("ma,mc->mac", g[:, :, 1], F[:, :, 0])
    return B.reshape(m, 3, 9)


class NeoHookeanFem:
    r"""Compressible neo-Hookean CST membrane under plane stress, total Lagrangian.

    The 3D strain energy density (per rest volume), with Lamé constants :math:`\mu = E / (2 (1 + \nu))` and
    :math:`\lambda = E \nu / ((1 + \nu)(1 - 2 \nu))` of the isotropic material,

    .. math:: W = \tfrac{\mu}{2}\,(I_1 - 3 - 2 \ln J) + \tfrac{\lambda}{2}\,(\ln J)^2,\qquad
        I_1 = \operatorname{tr} C + \lambda_3^2,\quad J = \sqrt{\det C}\,\lambda_3,

    with ``C = F^T F`` the in-plane ``2 x 2`` right Cauchy-Green tensor and :math:`\lambda_3` the thickness
    stretch, found per triangle from plane stress :math:`S_{33} = 0`, i.e. with :math:`c = \lambda_3^2`

    .. math:: \mu\,(c - 1) + \lambda \ln J = 0 .

    By the envelope theorem the in-plane second Piola-Kirchhoff stress is that of the 3D law at this
    :math:`\lambda_3`, and the tangent picks up the derivative of :math:`\lambda_3` through
    :math:`d \ln J = \frac{\mu c}{2 \mu c + \lambda}\,C^{-1} : dC`:

    .. math::
        S = \mu\,I + (\lambda \ln J - \mu)\,C^{-1},\qquad
        \mathbb{C}_{ijkl} = \frac{2 \lambda \mu c}{2 \mu c + \lambda}\,C^{-1}_{ij} C^{-1}_{kl}
        + (\mu - \lambda \ln J)\,(C^{-1}_{ik} C^{-1}_{jl} + C^{-1}_{il} C^{-1}_{jk}).

    At rest :math:`\mathbb{C}` is the plane-stress ``D`` of ``E, nu`` (the condensed
    :math:`2 \lambda \mu / (\lambda + 2 \mu) = E \nu / (1 - \nu^2)`), so the small-strain limit is
    :class:`LinearFem`. Energy ``A t W``, forces and tangent are assembled as in :class:`StVKFem`. A collapsed
    triangle (``det C = 0``), or for ``nu < 0`` (``lambda < 0``) an area so compressed that no thickness gives
    plane stress, is outside the model: energy ``inf``, forces and tangent NaN (a line search backs off).

    Args:
        mesh: the rest mesh (:class:`msmtn_mj.mesh.Mesh`).
        material: an isotropic :class:`msmtn_mj.material.Material` (``Material(young, poisson, ...)``).

    Raises:
        ValueError: ``material`` is anisotropic (neo-Hookean here is an isotropic law).
    """

    def __init__(self, mesh, material):
        self.mesh = validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
        self.material = validation.instance_of("material", material, Material, "msmtn_mj.Material")
        if not material.is_isotropic:
            raise ValueError(
                "material: NeoHookeanFem needs an isotropic Material(young, poisson, ...), got an anisotropic "
                "one (Material.orthotropic / from_matrix); use the StVK model 'fem' for anisotropic membranes"
            )
        refuse_tension_field(material, "NeoHookeanFem ('fem-neohookean')")
        if material.law is not None:
            raise ValueError(
                "material: NeoHookeanFem ('fem-neohookean') is the compressible law of young and poisson; this "
                "material is incompressible rubber (Material.rubber, poisson = 0.5): use the model 'fem-rubber'"
            )
        E, nu = material.young, material.poisson
        self.mu = E / (2.0 * (1.0 + nu))
        self.lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        rest = mesh.rest_coordinates()
        self._g = geometry.shape_gradients(rest)  # (m, 3, 2)
        self._at = geometry.areas(rest) * material.thickness  # (m,)
        self._assembler = TriangleAssembler(mesh.triangles, mesh.n_vertices)

    def _deformation_gradient(self, x: np.ndarray) -> np.ndarray:
        pts = np.asarray(x, dtype=np.float64)[self.mesh.triangles]
        return np.einsum("mac,mad->mcd", pts, self._g)  # (m, 3, 2)

    def _log_thickness(self, half_log_det: np.ndarray) -> np.ndarray:
        r"""``(m,)`` ``s = ln lambda_3^2`` solving :math:`g(s) = \mu (e^s - 1) + \lambda (j + s/2) = 0`.

        ``j = ln sqrt(det C)``. ``g`` is convex in ``s``; Newton from a point where ``g' > 0`` lands right of the
        (largest) root after one step and then decreases to it monotonically. NaN where ``j`` is not finite or,
        for ``lambda < 0``, where ``g`` has no root.
        """
        mu, lam = self.mu, self.lam
        j = np.where(np.isfinite(half_log_det), half_log_det, 0.0)
        s = -lam * j / (mu + 0.5 * lam)  # the linearised root
        if lam < 0.0:  # g' = mu e^s + lam / 2 must be positive at the start
            s = np.maximum(s, math.log(-lam / mu))
        todo = np.ones(len(s), dtype=bool)
        for _ in range(THICKNESS_NEWTON_MAX_ITER):
            c = np.exp(s[todo])
            step = (mu * (c - 1.0) + lam * (j[todo] + 0.5 * s[todo])) / (mu * c + 0.5 * lam)
            s[todo] -= step
            done = np.abs(step) <= THICKNESS_NEWTON_TOL * np.maximum(1.0, np.abs(s[todo]))
            todo[np.flatnonzero(todo)[done]] = False
            if not todo.any():
                break
        out_of_domain = ~np.isfinite(half_log_det)
        if lam < 0.0:  # the minimum of g, at e^s = -lam / (2 mu), is above zero: no plane-stress thickness
            s_min = math.log(-0.5 * lam / mu)
            out_of_domain |= mu * (math.exp(s_min) - 1.0) + lam * (j + 0.5 * s_min) > 0.0
        failed = todo & ~out_of_domain
        if failed.any():
            bad = np.flatnonzero(failed)
            raise RuntimeError(
                f"NeoHookeanFem: the plane-stress thickness stretch did not converge in {THICKNESS_NEWTON_MAX_ITER} "
                f"Newton iterations on {bad.size} triangles, e.g. triangle {bad[0]} (ln sqrt(det C) = {j[bad[0]]!r})"
            )
        return np.where(out_of_domain, np.nan, s)

    def _state(self, x: np.ndarray):
        """``F (m, 3, 2)``, ``C (m, 2, 2)``, ``C^-1 (m, 2, 2)``, ``c = lambda_3^2 (m,)``, ``ln J (m,)``."""
        F = self._deformation_gradient(x)
        C = np.einsum("mci,mcj->mij", F, F)
        det = C[:, 0, 0] * C[:, 1, 1] - C[:, 0, 1] * C[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            half_log_det = np.where(det > 0.0, 0.5 * np.log(np.where(det > 0.0, det, 1.0)), np.nan)
            adj = np.stack([np.stack([C[:, 1, 1], -C[:, 0, 1]], 1), np.stack([-C[:, 1, 0], C[:, 0, 0]], 1)], 1)
            Cinv = adj / det[:, None, None]
        s = self._log_thickness(half_log_det)
        return F, C, Cinv, np.exp(s), half_log_det + 0.5 * s

    def _stress_tensor(self, Cinv: np.ndarray, log_j: np.ndarray) -> np.ndarray:
        return self.mu * np.eye(2) + (self.lam * log_j - self.mu)[:, None, None] * Cinv

    def thickness_stretch(self, x: np.ndarray) -> np.ndarray:
        """``(m,) float`` thickness stretch ``lambda_3`` of every triangle (plane stress, ``S33 = 0``)."""
        return np.sqrt(self._state(x)[3])

    def stress(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3) float`` in-plane second Piola–Kirchhoff stress per triangle, Voigt ``(S11, S22, S12)``."""
        _, _, Cinv, _, log_j = self._state(x)
        S = self._stress_tensor(Cinv, log_j)
        return np.stack([S[:, 0, 0], S[:, 1, 1], S[:, 0, 1]], axis=1)

    def energy(self, x: np.ndarray) -> float:
        r"""Strain energy :math:`\sum_e A t\,W` of positions ``x (n, 3) float`` (``inf`` outside the domain)."""
        _, C, _, c, log_j = self._state(x)
        w = 0.5 * self.mu * (C[:, 0, 0] + C[:, 1, 1] + c - 3.0 - 2.0 * log_j) + 0.5 * self.lam * log_j**2
        total = float(np.sum(self._at * w))
        return total if math.isfinite(total) else math.inf

    def forces(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3) float`` internal forces ``-dW/dx``."""
        F, _, Cinv, _, log_j = self._state(x)
        P = np.einsum("mcd,mde->mce", F, self._stress_tensor(Cinv, log_j))  # first Piola-Kirchhoff (per t)
        fe = -self._at[:, None, None] * np.einsum("mce,mae->mac", P, self._g)
        return self._assembler.vector(fe)

    def material_tangent(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3, 3) float`` plane-stress tangent ``dS/dE`` per triangle, Voigt (engineering shear) as ``D``."""
        _, _, Cinv, c, log_j = self._state(x)
        return self._voigt_tangent(Cinv, c, log_j)

    def _voigt_tangent(self, Cinv: np.ndarray, c: np.ndarray, log_j: np.ndarray) -> np.ndarray:
        mu, lam = self.mu, self.lam
        beta = 2.0 * lam * mu * c / (2.0 * mu * c + lam)
        gamma = mu - lam * log_j
        pairs = ((0, 0), (1, 1), (0, 1))
        out = np.zeros((len(c), 3, 3))
        for p, (i, j) in enumerate(pairs):
            for q, (k, n) in enumerate(pairs):
                out[:, p, q] = beta * Cinv[:, i, j] * Cinv[:, k, n] + gamma * (
                    Cinv[:, i, k] * Cinv[:, j, n] + Cinv[:, i, n] * Cinv[:, j, k]
                )
        return out

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """``(3n, 3n)`` consistent tangent stiffness ``-d forces / dx``: material plus geometric part."""
        F, _, Cinv, c, log_j = self._state(x)
        S = self._stress_tensor(Cinv, log_j)
        D = self._voigt_tangent(Cinv, c, log_j)
        return self._assembler.matrix(_element_tangents(F, self._g, D, S, self._at))
