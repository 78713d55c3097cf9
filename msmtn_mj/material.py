"""Plane-stress membrane materials: isotropic, orthotropic, or any SPD constitutive matrix.

Voigt order is ``(xx, yy, xy)`` with engineering shear strain ``gamma_xy = 2 eps_xy``, so that
``sigma = D eps`` and the strain energy density is ``0.5 eps^T D eps``. A rubber material (``Material.rubber``,
``Material.fit``) also carries an incompressible hyperelastic law (:mod:`msmtn_mj.rubber`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from msmtn_mj import rubber, validation
from msmtn_mj.mesh.geometry import triangle_frames

if TYPE_CHECKING:
    from msmtn_mj.mesh import Mesh


def _number(name: str, value) -> float:
    """One real number (NaN and infinities pass: the caller's range check names them)."""
    if not validation.is_real_scalar(value):
        raise ValueError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    return float(value)


def _positive(name: str, value: float) -> float:
    return validation.positive_number(name, value)


#: Magnitudes of the parameters and of ``D t``, ``density t`` (any units): the forces and energy multiply and square
#: them, so beyond these they leave double precision (``young=1e300``); graphene's E t is 340 N/m, a gel's E 1e3 Pa.
MATERIAL_RANGE = (1e-30, 1e30)


def _in_range(name: str, value: float) -> None:
    low, high = MATERIAL_RANGE
    if not low <= abs(value) <= high:
        raise ValueError(
            f"{name} = {value!r} is outside [{low:g}, {high:g}], the magnitudes this package computes with (its "
            "products in the forces and the energy would leave double precision); check the units (SI: Pa, m, kg/m^3)"
        )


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
    return np.array([[c * c, s * s, -c * s], [s * s, c * c, c * s], [2 * c * s, -2 * c * s, c * c - s * s]])


def voigt_strain_map(q: np.ndarray) -> np.ndarray:
    r"""Matrices ``T(q)`` mapping Voigt strains ``(eps_xx, eps_yy, gamma_xy)`` under in-plane maps ``q``.

    For ``v' = q v`` the strain tensor maps as ``eps' = q eps q^T``; in Voigt form with engineering shear

    .. math::
        T(q) = \begin{bmatrix} q_{00}^2 & q_{01}^2 & q_{00} q_{01}\\ q_{10}^2 & q_{11}^2 & q_{10} q_{11}\\
        2 q_{00} q_{10} & 2 q_{01} q_{11} & q_{00} q_{11} + q_{01} q_{10} \end{bmatrix}.

    A rotation by ``angle`` gives :func:`voigt_rotation`; a reflection ``diag(1, -1)`` flips the shear's sign.

    Args:
        q: ``(..., 2, 2) float``.

    Returns:
        ``(..., 3, 3) float``.
    """
    q = np.asarray(q, dtype=np.float64)
    a, b, c, d = q[..., 0, 0], q[..., 0, 1], q[..., 1, 0], q[..., 1, 1]
    rows = [[a * a, b * b, a * b], [c * c, d * d, c * d], [2 * a * c, 2 * b * d, a * d + b * c]]
    return np.stack([np.stack(r, -1) for r in rows], -2)


#: Where ``|n . x|`` of a triangle's unit normal ``n`` exceeds this, the membrane's x axis is (nearly) normal to
#: the triangle and its y axis is projected instead (see :func:`material_axes`).
X_NORMAL_COS = 0.99

#: A triangle whose unit normal has ``|n_z|`` (then ``|n_y|``) at most this counts as containing the z (and y)
#: direction; well above the round-off of a normal (1e-16), well below any intended tilt.
ORIENTATION_ATOL = 1e-6


def material_axes(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The material frame of every triangle: unit axes ``x_m``, ``y_m`` in its plane and its material normal.

    The frame is defined by the membrane's axes alone, never by the triangles' winding:

    - the material normal ``n_m`` is the triangle's unit normal oriented towards the membrane's +z; for a
      triangle that contains the z direction, towards -y; for one that also contains y, towards +x;
    - ``x_m`` is the membrane's x axis projected onto the triangle's plane, normalised; where that axis is
      (nearly) normal to the triangle (``|n . x| > X_NORMAL_COS``), ``x_m`` is the projected y axis instead;
    - ``y_m = n_m x x_m``.

    So a flat mesh in the xy plane has the material axes x, y (and an orthotropic fibre at +30 degrees acts at
    +30 degrees) however its triangles are wound; the xz plane has x, z and the yz plane y, z.

    Args:
        vertices: ``(n, 3) float`` rest positions in the membrane frame.
        triangles: ``(m, 3) int`` vertex indices.

    Returns:
        ``(m, 3, 3) float``: rows ``x_m``, ``y_m``, ``n_m`` of each triangle (a right-handed orthonormal frame).
    """
    pts = np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)]
    n = np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flat_z, flat_y = np.abs(n[:, 2]) > ORIENTATION_ATOL, np.abs(n[:, 1]) > ORIENTATION_ATOL
    sign = np.where(flat_z, np.sign(n[:, 2]), np.where(flat_y, -np.sign(n[:, 1]), np.sign(n[:, 0])))
    n *= np.where(sign == 0.0, 1.0, sign)[:, None]
    ref = np.where(np.abs(n[:, :1]) > X_NORMAL_COS, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    x = ref - np.einsum("mc,mc->m", ref, n)[:, None] * n
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(n, x), n], axis=1)


#: How close a ``D`` given together with ``young`` and ``poisson`` must be to their isotropic matrix (relative
#: to its largest entry): round-off of the 3x3 formula, so only the matrix those two numbers make is accepted.
_ISOTROPIC_MATCH_RTOL = 1e-12
#: How close a matrix must be to the isotropic form (``D11 = D22``, ``D13 = D23 = 0``, ``D33 = (D11 - D12) / 2``),
#: relative to its largest entry, to count as isotropic in :func:`isotropic_moduli`: the round-off of rotating an
#: isotropic matrix (``Material.orthotropic`` with ``e1 = e2``, ``g12 = E / (2 (1 + nu))``) is ~1e-15; a real
#: anisotropy is many orders larger.
ISOTROPIC_FORM_RTOL = 1e-9


def isotropic_moduli(D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Young's modulus and Poisson ratio of isotropic plane-stress matrices, ValueError if one is not isotropic.

    An isotropic plane-stress matrix (:func:`isotropic_matrix`) has the form

    .. math:: D = \begin{bmatrix} a & b & 0\\ b & a & 0\\ 0 & 0 & (a - b)/2 \end{bmatrix},\qquad
        \nu = b / a,\qquad E = a (1 - \nu^2),

    checked to :data:`ISOTROPIC_FORM_RTOL` of the largest entry (any frame: the form is invariant under rotations
    and reflections).

    Args:
        D: ``(3, 3)`` or ``(m, 3, 3) float`` plane-stress matrices (Voigt, engineering shear).

    Returns:
        ``(young, poisson)``: ``(m,) float`` each (``m = 1`` for a single ``(3, 3)`` matrix).

    Raises:
        ValueError: ``D`` has the wrong shape, is not finite, or one matrix is not of the isotropic form (the message
            names the matrix and the entry that breaks it) or not positive definite.
    """
    D = np.asarray(D, dtype=np.float64)
    if D.ndim == 2:
        D = D[None]
    if D.ndim != 3 or D.shape[1:] != (3, 3):
        raise ValueError(f"D must have shape (3, 3) or (m, 3, 3), got {D.shape}")
    if not np.all(np.isfinite(D)):
        raise ValueError("D contains NaN or inf")
    a, b = D[:, 0, 0], D[:, 0, 1]
    scale = np.abs(D).max(axis=(1, 2))
    checks = {
        "D11 = D22": D[:, 1, 1] - a,
        "D12 = D21": D[:, 1, 0] - b,
        "D13 = D31 = D23 = D32 = 0": np.abs(D[:, [0, 1, 2, 2], [2, 2, 0, 1]]).max(axis=1),
        "D33 = (D11 - D12) / 2": D[:, 2, 2] - 0.5 * (a - b),
    }
    for rule, gap in checks.items():
        bad = np.flatnonzero(np.abs(gap) > ISOTROPIC_FORM_RTOL * scale)
        if bad.size:
            k = int(bad[0])
            raise ValueError(
                f"D[{k}] is not an isotropic plane-stress matrix ({rule} fails by {float(gap[k]):.3e}, relative "
                f"{float(abs(gap[k]) / scale[k]):.3e}):\n{D[k]}"
            )
    bad = np.flatnonzero(~(a > np.abs(b)))
    if bad.size:
        k = int(bad[0])
        raise ValueError(f"D[{k}] is not positive definite (needs D11 > |D12|):\n{D[k]}")
    nu = b / a
    return a * (1.0 - nu * nu), nu


@dataclass(frozen=True)
class Material:
    """A membrane material under plane stress.

    One constructor per kind: ``Material(young, poisson, ...)`` is isotropic, :meth:`orthotropic` and
    :meth:`from_matrix` are anisotropic (their ``young`` and ``poisson`` are NaN). A ``D`` passed together with
    ``young`` and ``poisson`` must be their isotropic matrix, else ValueError.

    Args:
        young: Young's modulus ``E`` (> 0).
        poisson: Poisson ratio ``nu`` in the open interval (-1, 0.5).
        thickness: membrane thickness ``t`` (> 0).
        density: mass density (> 0), so the areal density is ``density * thickness``.
        D: for the alternative constructors; leave it out.
        tension_field: model wrinkling by the tension-field relaxation (:mod:`msmtn_mj.elastic.tension_field`):
            compressive stresses relax to zero. Isotropic materials only (ValueError otherwise); models that cannot
            honour it refuse such a material.
        law: an incompressible hyperelastic law (:mod:`msmtn_mj.rubber`); give it through :meth:`rubber` or
            :meth:`fit`, which set ``young = 3 mu_0`` and ``poisson = 0.5`` (its small-strain limit, the only
            material for which ``poisson = 0.5`` is accepted). The model ``"fem-rubber"`` uses the law; the other
            models see the small-strain ``D`` of ``young`` and ``poisson``.

    Attributes:
        D: ``(3, 3) float`` plane-stress constitutive matrix (Voigt, engineering shear).
    """

    young: float
    poisson: float
    thickness: float = 1.0
    density: float = 1.0
    D: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]
    tension_field: bool = False
    law: rubber.Law | None = None

    def __post_init__(self):
        if self.law is not None and not isinstance(self.law, rubber.Law):
            raise TypeError(
                f"law must be a msmtn_mj.rubber law (NeoHookean, MooneyRivlin, Ogden, Gent), got {self.law!r}"
            )
        if not isinstance(self.tension_field, (bool, np.bool_)):
            raise ValueError(
                f"tension_field must be True or False, got {self.tension_field!r} ({type(self.tension_field).__name__})"
            )
        object.__setattr__(self, "tension_field", bool(self.tension_field))
        thickness = _positive("thickness", self.thickness)
        density = _positive("density", self.density)
        object.__setattr__(self, "thickness", thickness)
        object.__setattr__(self, "density", density)
        if self.D is not None and _is_nan(self.young) and _is_nan(self.poisson):  # from_matrix, orthotropic
            object.__setattr__(self, "D", _check_spd(self.D))
        else:
            young = _positive("young", self.young)
            nu = _number("poisson", self.poisson)
            if self.law is not None:
                if nu != 0.5 or not math.isclose(young, 3.0 * self.law.shear_modulus, rel_tol=1e-12):
                    raise ValueError(
                        f"Material with a law has young = 3 mu_0 = {3.0 * self.law.shear_modulus!r} and poisson = 0.5 "
                        f"(got young={young!r}, poisson={nu!r}); build it with Material.rubber(law, ...)"
                    )
                if self.tension_field:
                    raise ValueError("tension_field=True is not implemented for a hyperelastic law (Material.rubber)")
            elif not math.isfinite(nu) or not -1.0 < nu < 0.5:
                raise ValueError(
                    f"poisson must lie in the open interval (-1, 0.5) for a plane-stress membrane, got {nu!r}"
                )
            object.__setattr__(self, "young", young)
            object.__setattr__(self, "poisson", nu)
            iso = isotropic_matrix(young, nu)
            if self.D is not None:
                given = _check_spd(self.D)
                if np.abs(given - iso).max() > _ISOTROPIC_MATCH_RTOL * np.abs(iso).max():
                    raise ValueError(
                        f"D: Material(young={young!r}, poisson={nu!r}, D=...) got a D that is not the isotropic "
                        "matrix of that young and poisson; give young and poisson alone for an isotropic material, "
                        "or use Material.from_matrix(D) or Material.orthotropic(...) for an anisotropic one"
                    )
            object.__setattr__(self, "D", iso)
        self.D.setflags(write=False)
        self._check_range()
        if self.tension_field:
            try:
                isotropic_moduli(self.D)
            except ValueError as err:
                raise ValueError(
                    "tension_field=True needs an isotropic material: the tension-field relaxation "
                    f"(msmtn_mj.elastic.tension_field) is implemented for isotropic D only, and this D is anisotropic "
                    f"({err})"
                ) from None

    def _check_range(self) -> None:
        """Each parameter and product within :data:`MATERIAL_RANGE` (ValueError naming the first outside)."""
        scale = float(np.abs(self.D).max())
        name, value = ("D (largest entry)", scale) if _is_nan(self.young) else ("young", self.young)
        _in_range(name, value)
        _in_range("thickness", self.thickness)
        _in_range("density", self.density)
        _in_range("D * thickness (largest entry, the membrane stiffness)", scale * self.thickness)
        _in_range("density * thickness (the areal density)", self.density * self.thickness)

    @classmethod
    def rubber(cls, law: rubber.Law, thickness: float = 1.0, density: float = 1.0) -> "Material":
        """An incompressible rubber membrane with the hyperelastic ``law`` (:mod:`msmtn_mj.rubber`).

        Args:
            law: e.g. ``rubber.NeoHookean(mu)``, ``rubber.MooneyRivlin(c1, c2)``, ``rubber.Ogden(mu, alpha)``,
                ``rubber.Gent(mu, jm)``.
            thickness: rest thickness.
            density: mass density.

        Returns:
            a :class:`Material` with ``law`` set, ``young = 3 mu_0`` and ``poisson = 0.5``.
        """
        if not isinstance(law, rubber.Law):
            raise TypeError(f"law must be a msmtn_mj.rubber law (NeoHookean, MooneyRivlin, Ogden, Gent), got {law!r}")
        return cls(3.0 * law.shear_modulus, 0.5, thickness, density, law=law)

    @classmethod
    def fit(
        cls, law: str, data: dict, *, terms: int = 3, thickness: float = 1.0, density: float = 1.0
    ) -> tuple["Material", "rubber.FitReport"]:
        """A rubber material fitted to homogeneous test data, and the fit's error per test.

        Args:
            law: ``"neo-hookean"``, ``"mooney-rivlin"``, ``"ogden"`` or ``"gent"``.
            data: ``{test: (stretch (k,), nominal stress (k,))}``, ``test`` one of ``"uniaxial"``,
                ``"equibiaxial"``, ``"pure_shear"`` (:func:`msmtn_mj.rubber.fit`).
            terms: Ogden terms (1 to 3).
            thickness: rest thickness.
            density: mass density.

        Returns:
            ``(material, report)``: :meth:`rubber` of the fitted law and its :class:`~msmtn_mj.rubber.FitReport`
            (``report.rms[test]``, ``report.max[test]``, ``report.table()``).
        """
        report = rubber.fit(law, data, terms=terms)
        return cls.rubber(report.law, thickness, density), report

    @classmethod
    def from_matrix(
        cls, D: np.ndarray, thickness: float = 1.0, density: float = 1.0, *, tension_field: bool = False
    ) -> "Material":
        """Any plane-stress material from its symmetric positive-definite ``(3, 3)`` matrix ``D``.

        ``young`` and ``poisson`` of the result are NaN: they do not describe an anisotropic material.
        ``tension_field=True`` needs ``D`` of the isotropic form (:func:`isotropic_moduli`), else ValueError.
        """
        return cls(math.nan, math.nan, thickness, density, D=np.array(D, dtype=np.float64), tension_field=tension_field)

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
        *,
        tension_field: bool = False,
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
            tension_field: as for :class:`Material`; ValueError unless the constants make an isotropic ``D``
                (``e1 = e2``, ``g12 = e1 / (2 (1 + nu12))``).
        """
        e1, e2, g12 = _positive("e1", e1), _positive("e2", e2), _positive("g12", g12)
        for name, value in (("e1", e1), ("e2", e2), ("g12", g12)):
            _in_range(name, value)
        nu12 = _number("nu12", nu12)
        nu21 = nu12 * e2 / e1
        if not math.isfinite(nu12) or nu12 * nu21 >= 1.0:
            raise ValueError(f"orthotropic material needs nu12 * nu21 < 1, got nu12={nu12!r}, nu21={nu21!r}")
        c = 1.0 / (1.0 - nu12 * nu21)
        d_fibre = np.array([[e1 * c, nu21 * e1 * c, 0.0], [nu21 * e1 * c, e2 * c, 0.0], [0.0, 0.0, g12]])
        t_inv = np.linalg.inv(voigt_rotation(_number("angle", angle)))
        return cls.from_matrix(t_inv.T @ d_fibre @ t_inv, thickness, density, tension_field=tension_field)

    def in_frames(self, angles: np.ndarray) -> np.ndarray:
        """``D`` expressed in frames whose x axis lies at ``-angles`` from the material frame's x axis.

        Args:
            angles: ``(m,) float`` radians: the material x axis seen from each frame.

        Returns:
            ``(m, 3, 3) float``.
        """
        angles = np.asarray(angles, dtype=np.float64)
        c, s = np.cos(angles), np.sin(angles)
        return self.in_bases(np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2))

    def in_bases(self, q: np.ndarray) -> np.ndarray:
        r"""``D`` expressed in frames related to the material frame by orthogonal ``q`` (rotations or reflections).

        With ``v_frame = q v_material`` for in-plane vectors, strains map as ``eps_frame = T(q) eps_material``
        (Voigt, engineering shear, :func:`voigt_strain_map`) and

        .. math:: D_{frame} = T(q)^{-T} D\, T(q)^{-1},\qquad T(q)^{-1} = T(q^T).

        Args:
            q: ``(m, 2, 2) float`` orthogonal matrices.

        Returns:
            ``(m, 3, 3) float``.
        """
        q = np.asarray(q, dtype=np.float64)
        if self.is_isotropic:  # invariant under rotations and reflections
            return np.broadcast_to(self.D, (len(q), 3, 3)).copy()
        t_inv = voigt_strain_map(np.swapaxes(q, -1, -2))
        return np.einsum("mji,jk,mkl->mil", t_inv, self.D, t_inv)

    def triangle_matrices(self, mesh) -> np.ndarray:
        """``(m, 3, 3) float`` constitutive matrix of every triangle of ``mesh`` in the triangle's rest frame.

        ``D`` holds in the material frame of :func:`material_axes` (the membrane's x and y for a flat mesh in
        the xy plane, whichever way its triangles are wound); each triangle's rest frame
        (:func:`msmtn_mj.mesh.geometry.rest_coordinates`) is rotated from it, and mirrored where the triangle is wound
        clockwise seen from the material normal.
        """
        _, axes, _ = triangle_frames(np.asarray(mesh.vertices, dtype=np.float64)[mesh.triangles])
        frame = material_axes(mesh.vertices, mesh.triangles)
        return self.in_bases(np.einsum("mac,mbc->mab", axes, frame[:, :2]))

    @property
    def areal_density(self) -> float:
        """Mass per unit area, ``density * thickness``."""
        return self.density * self.thickness

    @property
    def is_isotropic(self) -> bool:
        """Whether the material was given by ``young`` and ``poisson`` (then ``D`` is their isotropic matrix)."""
        return math.isfinite(self.young)


def _is_nan(value) -> bool:
    return isinstance(value, (float, np.floating)) and math.isnan(value)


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


def lumped_masses(mesh: "Mesh", material: Material) -> np.ndarray:
    r"""``(n,) float`` lumped vertex masses, a third of each adjacent triangle's mass.

    .. math:: m_i = \sum_{e \ni i} \rho\, t\, A_e / 3
    """
    share = np.repeat(material.areal_density * np.abs(mesh.areas()) / 3.0, 3)
    return np.bincount(mesh.triangles.ravel(), weights=share, minlength=mesh.n_vertices)
