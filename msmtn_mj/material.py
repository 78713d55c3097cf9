"""Plane-stress membrane materials: isotropic, orthotropic, or any SPD constitutive matrix.

Voigt order is ``(xx, yy, xy)`` with engineering shear strain ``gamma_xy = 2 eps_xy``, so that
``sigma = D eps`` and the strain energy density is ``0.5 eps^T D eps``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    return float(value)


def _positive(name: str, value: float) -> float:
    value = _number(name, value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return value


def isotropic_matrix(young: float, poisson: float) -> np.ndarray:
    r"""Plane-stress constitutive matrix of an isotropic material.

    .. math:: D = \frac{E}{1-\nu^2}\begin{bmatrix}1&\nu&0\\ \nu&1&0\\ 0&0&(1-\nu)/2\end{bmatrix}

    Returns:
        ``(3, 3) float``.
    """
    c = young / (1.0 - poisson**2)
    return c * np.array([[1.0, poisson, 0.0], [poisson, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - poisson)]])


def voigt_rotation(angle: float) -> np.ndarray:
    """Matrix ``T`` taking engineering strains from the material (fibre) frame to the global frame.

    With the fibre axis at ``angle`` (radians) from the global x axis, ``eps_global = T eps_fibre`` and the
    global constitutive matrix is ``T^-T D_fibre T^-1``.

    Returns:
        ``(3, 3) float``.
    """
    c, s = math.cos(angle), math.sin(angle)
    return np.array(
        [[c * c, s * s, -c * s], [s * s, c * c, c * s], [2 * c * s, -2 * c * s, c * c - s * s]]
    )


@dataclass(frozen=True)
class Material:
    """A membrane material under plane stress.

    Args:
        young: Young's modulus ``E`` (> 0).
        poisson: Poisson ratio ``nu`` in the open interval (-1, 0.5).
        thickness: membrane thickness ``t`` (> 0).
        density: mass density (> 0), so the areal density is ``density * thickness``.

    Attributes:
        D: ``(3, 3) float`` plane-stress constitutive matrix (Voigt, engineering shear).
    """

    young: float
    poisson: float
    thickness: float = 1.0
    density: float = 1.0
    D: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]

    def __post_init__(self):
        thickness = _positive("thickness", self.thickness)
        density = _positive("density", self.density)
        object.__setattr__(self, "thickness", thickness)
        object.__setattr__(self, "density", density)
        if self.D is None:
            young = _positive("young", self.young)
            nu = _number("poisson", self.poisson)
            if not math.isfinite(nu) or not -1.0 < nu < 0.5:
                raise ValueError(
                    f"poisson must lie in the open interval (-1, 0.5) for a plane-stress membrane, got {nu!r}"
                )
            object.__setattr__(self, "young", young)
            object.__setattr__(self, "poisson", nu)
            object.__setattr__(self, "D", isotropic_matrix(young, nu))
        else:
            object.__setattr__(self, "D", _check_spd(self.D))
        self.D.setflags(write=False)

    @classmethod
    def from_matrix(cls, D: np.ndarray, thickness: float = 1.0, density: float = 1.0) -> "Material":
        """Any plane-stress material from its symmetric positive-definite ``(3, 3)`` matrix ``D``.

        ``young`` and ``poisson`` of the result are NaN: they do not describe an anisotropic material.
        """
        return cls(math.nan, math.nan, thickness, density, D=np.array(D, dtype=np.float64))

    @classmethod
    def orthotropic(
        cls,
        e1: float,
        e2: float,
        g12: float,
        nu12: float,
        angle: float = 0.0,
        thickness: float = 1.0,
        density: float = 1.0,
    ) -> "Material":
        """Orthotropic plane-stress material with its fibre axis ``1`` at ``angle`` radians from global x.

        Args:
            e1: modulus along the fibre.
            e2: modulus across the fibre.
            g12: in-plane shear modulus.
            nu12: major Poisson ratio (strain across per strain along); ``nu21 = nu12 e2 / e1``.
            angle: fibre angle in radians.
            thickness: membrane thickness.
            density: mass density.
        """
        e1, e2, g12 = _positive("e1", e1), _positive("e2", e2), _positive("g12", g12)
        nu12 = _number("nu12", nu12)
        nu21 = nu12 * e2 / e1
        if not math.isfinite(nu12) or nu12 * nu21 >= 1.0:
            raise ValueError(f"orthotropic material needs nu12 * nu21 < 1, got nu12={nu12!r}, nu21={nu21!r}")
        c = 1.0 / (1.0 - nu12 * nu21)
        d_fibre = np.array([[e1 * c, nu21 * e1 * c, 0.0], [nu21 * e1 * c, e2 * c, 0.0], [0.0, 0.0, g12]])
        t_inv = np.linalg.inv(voigt_rotation(_number("angle", angle)))
        return cls.from_matrix(t_inv.T @ d_fibre @ t_inv, thickness, density)

    def in_frames(self, angles: np.ndarray) -> np.ndarray:
        """``D`` expressed in frames whose x axis lies at ``-angles`` from the material frame's x axis.

        With ``angles = geometry.reference_angles(...)`` (the material x axis seen from each triangle's frame)
        this is every triangle's constitutive matrix in its own frame.

        Args:
            angles: ``(m,) float`` radians.

        Returns:
            ``(m, 3, 3) float``.
        """
        angles = np.asarray(angles, dtype=np.float64)
        if self.is_isotropic:
            return np.broadcast_to(self.D, (len(angles), 3, 3)).copy()
        c, s = np.cos(angles), np.sin(angles)
        t = np.zeros((len(angles), 3, 3))
        t[:, 0] = np.stack([c * c, s * s, -c * s], 1)
        t[:, 1] = np.stack([s * s, c * c, c * s], 1)
        t[:, 2] = np.stack([2 * c * s, -2 * c * s, c * c - s * s], 1)
        t_inv = np.linalg.inv(t)
        return np.einsum("mji,jk,mkl->mil", t_inv, self.D, t_inv)

    def triangle_matrices(self, mesh) -> np.ndarray:
        """``(m, 3, 3) float`` constitutive matrix of every triangle of ``mesh`` in the triangle's rest frame."""
        from msmtn_mj.mesh.geometry import reference_angles

        return self.in_frames(reference_angles(mesh.vertices, mesh.triangles))

    @property
    def areal_density(self) -> float:
        """Mass per unit area, ``density * thickness``."""
        return self.density * self.thickness

    @property
    def is_isotropic(self) -> bool:
        """Whether the material was given by ``young`` and ``poisson``."""
        return math.isfinite(self.young)


def _check_spd(D) -> np.ndarray:
    D = np.array(D, dtype=np.float64)
    if D.shape != (3, 3):
        raise ValueError(f"constitutive matrix D must have shape (3, 3), got {D.shape}")
    if not np.all(np.isfinite(D)):
        raise ValueError("constitutive matrix D contains NaN or inf")
    if not np.allclose(D, D.T, rtol=1e-12, atol=1e-12 * np.abs(D).max()):
        raise ValueError(f"constitutive matrix D must be symmetric, got\n{D}")
    eig = np.linalg.eigvalsh(D)
    if eig.min() <= 1e-12 * eig.max():
        raise ValueError(f"constitutive matrix D must be positive definite, eigenvalues {eig}")
    return 0.5 * (D + D.T)
