r"""Damping that always dissipates, and the membrane strain kinematics it shares with the stress accessors.

MSMTN and the other spring models contain springs of negative stiffness, so a dashpot per spring (damping
proportional to each spring's stiffness) can feed energy in. The terms here are dissipative whatever the
elastic model:

- **mass-proportional** (Rayleigh ``C = alpha M``), coefficient ``alpha`` in 1/s: a force ``-alpha m_i v_i``
  on every free vertex, ``v_i`` its velocity relative to the membrane frame. Without a flex it is the damping
  of the vertex slide joints (``dof_damping = alpha m_i``), which MuJoCo's ``Euler`` (``eulerdamp``),
  ``implicit`` and ``implicitfast`` integrators treat implicitly: stable at any ``alpha``. MuJoCo refuses
  joint damping on flex vertex bodies, so with a flex (``contact=True``) the runtime applies it explicitly,
  stable for ``alpha * timestep < 2``.
- **strain-rate** (Kelvin–Voigt, stiffness-proportional Rayleigh with the *material* stiffness), ``beta`` in
  seconds: per triangle the viscous second Piola–Kirchhoff stress ``S_v = beta D dE/dt`` with ``E`` the
  membrane Green strain, i.e. ``f = -beta K_mat v`` with ``K_mat = sum_e A t B^T D B`` positive
  semi-definite at every configuration (unlike the full tangent of a spring model). Its power is

  .. math:: P = \sum_a f_a \cdot v_a = -\beta \sum_e A_e t\, \dot E_e^T D\, \dot E_e \le 0,

  and it vanishes for every rigid motion, so it exerts no net force or torque. Integrated explicitly.
- **edge** (MuJoCo's flex edge damping), in N s/m: a dashpot on each edge's length rate, dissipative, only
  with a flex.

Strains are measured per triangle in its material frame (:func:`msmtn_mj.material.material_axes`): local x
is the membrane's x axis projected onto the triangle's rest plane (its y axis where the triangle is
perpendicular to x), local y completes it about the normal oriented towards the membrane's +z, whatever the
winding. For a flat mesh in the xy plane these are the membrane's own x and y, so a material's ``D`` (an
orthotropic fibre angle is measured from x) applies as given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msmtn_mj import validation
from msmtn_mj.material import material_axes
from msmtn_mj.mesh import geometry


@dataclass(frozen=True)
class Damping:
    """Damping of one membrane, every term dissipative (see the module docstring).

    Args:
        mass: mass-proportional coefficient ``alpha`` (1/s, >= 0).
        strain: Kelvin–Voigt strain-rate coefficient ``beta`` (s, >= 0); for ``model="mujoco-flex"`` it is
            MuJoCo's own flex elasticity ``damping`` (same meaning: a time scaling the stiffness).
        edge: MuJoCo flex edge damping (N s/m, >= 0); needs a flex (``contact=True`` or ``visual=True``).
    """

    mass: float = 0.0
    strain: float = 0.0
    edge: float = 0.0

    def __post_init__(self):
        for key in ("mass", "strain", "edge"):
            value = validation.finite_number(f"damping {key}", getattr(self, key), minimum=0.0)
            object.__setattr__(self, key, value)

    @classmethod
    def coerce(cls, damping) -> "Damping":
        """A :class:`Damping` from ``None`` (none), a number (mass-proportional ``alpha``), a dict or a Damping.

        Raises:
            ValueError: for anything else (``True``/``False`` and numeric strings included).
        """
        if damping is None:
            return cls()
        if isinstance(damping, Damping):
            return damping
        if isinstance(damping, dict):
            return cls(**damping)
        if not validation.is_real_scalar(damping):
            raise ValueError(
                f"damping must be None, a number (mass-proportional alpha, 1/s), a dict or a Damping, got {damping!r}"
            )
        alpha = float(damping)
        return cls(mass=alpha)


def element_rest_coordinates(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Corner coordinates of every triangle in its material frame (module docstring).

    Args:
        vertices: ``(n, 3) float`` rest positions in the membrane frame.
        triangles: ``(m, 3) int`` vertex indices.

    Returns:
        ``(m, 3, 2) float``, node ``i`` at the origin; counter-clockwise where the triangle is wound
        counter-clockwise about its material normal, clockwise otherwise (a negative signed area).
    """
    # the same material frame as the elastic models (material.material_axes): the membrane's axes projected
    # onto the triangle, oriented by the membrane's normal, not by the winding
    triangles = np.asarray(triangles, dtype=np.int64)
    pts = np.asarray(vertices, dtype=np.float64)[triangles]
    axes = material_axes(vertices, triangles)[:, :2]  # (m, 2, 3)
    return np.einsum("mac,mdc->mad", pts - pts[:, :1], axes)


class StrainKinematics:
    """Rest shape gradients of a mesh, for Green strains, strain rates and Kelvin–Voigt forces.

    Args:
        vertices: ``(n, 3) float`` rest positions in the membrane frame.
        triangles: ``(m, 3) int`` vertex indices (either winding: strains are taken in the material frame).
        thickness: membrane thickness ``t``.
        D: ``(3, 3) float`` plane-stress matrix (Voigt ``xx, yy, xy``, engineering shear).
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, thickness: float, D: np.ndarray):
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.n_vertices = len(vertices)
        rest = element_rest_coordinates(vertices, self.triangles)
        self.grads = geometry.shape_gradients(rest)  # (m, 3, 2)
        self.areas = np.abs(geometry.areas(rest))  # (m,) clockwise in the material frame where mirrored
        self.at = self.areas * float(thickness)  # (m,)
        self.D = np.ascontiguousarray(D, dtype=np.float64)

    def deformation_gradient(self, x: np.ndarray) -> np.ndarray:
        """``(m, 3, 2) float`` ``F = sum_a x_a g_a^T`` of positions ``x (n, 3)`` (its rate for velocities)."""
        return np.matmul(x[self.triangles].transpose(0, 2, 1), self.grads)

    def green_strain(self, x: np.ndarray) -> np.ndarray:
        r"""``(m, 3) float`` membrane Green strain, Voigt ``(E_xx, E_yy, 2 E_xy)``.

        .. math:: E = \tfrac12 (F^T F - I)
        """
        F = self.deformation_gradient(x)
        C = np.matmul(F.transpose(0, 2, 1), F)
        return np.stack([0.5 * (C[:, 0, 0] - 1.0), 0.5 * (C[:, 1, 1] - 1.0), C[:, 0, 1]], axis=1)

    def strain_rate(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        r"""``(m, 3) float`` Green strain rate, Voigt ``(dE_xx, dE_yy, 2 dE_xy)``.

        .. math:: \dot E = \operatorname{sym}(F^T \dot F),\qquad \dot F = \sum_a v_a g_a^T
        """
        F = self.deformation_gradient(x)
        Fd = self.deformation_gradient(v)
        G = np.matmul(F.transpose(0, 2, 1), Fd)
        return np.stack([G[:, 0, 0], G[:, 1, 1], G[:, 0, 1] + G[:, 1, 0]], axis=1)

    def stress(self, strain: np.ndarray) -> np.ndarray:
        """``(m, 3) float`` second Piola–Kirchhoff stress ``D strain``, Voigt ``(S_xx, S_yy, S_xy)``."""
        return strain @ self.D.T

    def energy(self, x: np.ndarray) -> float:
        """Saint Venant–Kirchhoff energy ``sum_e A t 0.5 E^T D E`` (MuJoCo's flex membrane)."""
        e = self.green_strain(x)
        return float(0.5 * np.sum(self.at * np.einsum("mi,ij,mj->m", e, self.D, e)))

    def kelvin_voigt_forces(self, x: np.ndarray, v: np.ndarray, beta: float) -> np.ndarray:
        r"""Strain-rate damping forces ``-beta K_mat(x) v``.

        .. math:: S_v = \beta D \dot E,\qquad f_a = -A t\, F S_v g_a

        Args:
            x: ``(n, 3) float`` positions in the membrane frame.
            v: ``(n, 3) float`` velocities in the membrane frame.
            beta: coefficient in seconds.

        Returns:
            ``(n, 3) float`` forces, power ``sum f . v <= 0``.
        """
        F = self.deformation_gradient(x)
        s = beta * self.stress(self.strain_rate(x, v))
        S = np.stack([np.stack([s[:, 0], s[:, 2]], 1), np.stack([s[:, 2], s[:, 1]], 1)], 1)
        P = np.matmul(F, S)  # first Piola–Kirchhoff stress times beta, (m, 3, 2)
        fe = -self.at[:, None, None] * np.matmul(self.grads, P.transpose(0, 2, 1))  # (m, corner, 3)
        out = np.zeros((self.n_vertices, 3))
        idx = self.triangles.ravel()
        for c in range(3):
            out[:, c] = np.bincount(idx, weights=fe[:, :, c].ravel(), minlength=self.n_vertices)
        return out

    def dissipation(self, x: np.ndarray, v: np.ndarray, beta: float) -> float:
        """Dissipated power ``beta sum_e A t dE^T D dE >= 0`` of the Kelvin–Voigt forces."""
        r = self.strain_rate(x, v)
        return float(beta * np.sum(self.at * np.einsum("mi,ij,mj->m", r, self.D, r)))
