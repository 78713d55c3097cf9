r"""An a-posteriori error estimate of a flat membrane's FEM solution, and the size field that equidistributes it.

**Zienkiewicz–Zhu recovery** (:func:`estimate`): the CST's second Piola–Kirchhoff stress
:math:`S_T = D\,E_T` is constant on each triangle (:math:`E_T` its Green strain, in the mesh's plane frame);
the recovered field :math:`S^*` is linear on each triangle through the area-weighted means of ``S`` at the
vertices. Each triangle's indicator is the energy norm of the difference,

.. math::  \eta_T^2 = t \int_T (S^* - S_T)^\top D^{-1} (S^* - S_T)\, dA,

integrated exactly by the edge-midpoint rule (the integrand is quadratic). The relative estimate is
:math:`\eta = \sqrt{\sum_T \eta_T^2 / \sum_T t A_T S_T^\top D^{-1} S_T}`. For a linear problem under a point
load ``F`` the deflection error is an energy error, :math:`F (w - w_h) = \|u - u_h\|_E^2`, so
:attr:`Estimate.deflection_error` is :math:`\eta^2`: an estimate of the relative peak-deflection error, which
for the geometrically nonlinear membrane holds within a factor (``tests/test_estimator.py`` measures it).

**Equidistribution** (:func:`size_field`): with :math:`\eta_T \sim h_T^q` (:data:`ORDER`), the new edge length
is :math:`h_T' = h_T (\tau / \eta_T)^{1/q}`, the per-triangle target ``tau`` set by a relative error or a
triangle count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msmtn_mj.mesh import Mesh
from msmtn_mj.mesh.graded import EQUILATERAL, plane_frame

#: Local order of the indicator in the edge length, ``eta_T ~ h^q`` (CST stress error ``O(h)`` times the
#: square root of the area ``O(h)``).
ORDER = 2.0
#: Green strains below this are the round-off of ``F^T F`` (unit-sized terms), not strain.
STRAIN_ROUNDOFF = 1e-13
#: One pass of :func:`size_field` changes an edge length by at most this factor either way.
MAX_CHANGE = 8.0


@dataclass(frozen=True)
class Estimate:
    r"""The ZZ estimate of one solution (module docstring).

    Attributes:
        indicators: ``(m,) float`` :math:`\eta_T`, J^(1/2).
        energy: :math:`\sum_T t A_T S^\top D^{-1} S`, J.
        relative: :math:`\eta`, the relative energy-norm error.
    """

    indicators: np.ndarray
    energy: float
    relative: float

    @property
    def deflection_error(self) -> float:
        r"""The estimated relative peak-deflection error, :math:`\eta^2` (module docstring)."""
        return self.relative**2


def _as_displacements(mesh: Mesh, u) -> np.ndarray:
    u = np.asarray(u, dtype=np.float64)
    if u.shape != (mesh.n_vertices, 3):
        raise ValueError(f"u must be (n, 3) = ({mesh.n_vertices}, 3) displacements, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"u has a non-finite value at vertex {int(np.flatnonzero(~np.isfinite(u).all(1))[0])}")
    return u


def triangle_stress(mesh: Mesh, material, u: np.ndarray) -> np.ndarray:
    """``(m, 3) float`` each triangle's Voigt stress ``D E`` (Green strain, engineering shear), plane frame."""
    origin, basis = plane_frame(mesh)
    X = (mesh.vertices - origin) @ basis.T  # (n, 2)
    P = X[mesh.triangles]  # (m, 3, 2)
    J = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=2)  # (m, 2, 2): columns the edge vectors
    x = (mesh.vertices + u)[mesh.triangles]  # (m, 3, 3)
    dx = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]], axis=2)  # (m, 3, 2)
    F = dx @ np.linalg.inv(J)  # (m, 3, 2)
    C = np.einsum("mki,mkj->mij", F, F)
    E = 0.5 * (C - np.eye(2))
    voigt = np.stack([E[:, 0, 0], E[:, 1, 1], 2.0 * E[:, 0, 1]], axis=1)
    voigt[np.abs(voigt) < STRAIN_ROUNDOFF] = 0.0  # the round-off of F^T F at rest is no strain
    return voigt @ np.asarray(material.D, dtype=np.float64).T


def recovered_stress(mesh: Mesh, stress: np.ndarray) -> np.ndarray:
    """``(n, 3) float`` the area-weighted mean of the triangles' ``(m, 3)`` stress at each vertex."""
    area = np.abs(mesh.areas())
    out = np.zeros((mesh.n_vertices, stress.shape[1]))
    weight = np.bincount(mesh.triangles.ravel(), weights=np.repeat(area, 3), minlength=mesh.n_vertices)
    for a in range(3):
        np.add.at(out, mesh.triangles[:, a], area[:, None] * stress)
    return out / weight[:, None]


def estimate(mesh: Mesh, material, u) -> Estimate:
    """The ZZ :class:`Estimate` of displacements ``u: (n, 3) float`` on flat ``mesh`` (module docstring)."""
    u = _as_displacements(mesh, u)
    s = triangle_stress(mesh, material, u)
    star = recovered_stress(mesh, s)[mesh.triangles]  # (m, 3, 3): vertex values
    mid = 0.5 * (star + np.roll(star, -1, axis=1)) - s[:, None, :]  # at the edge midpoints, minus S_T
    d_inv = np.linalg.inv(np.asarray(material.D, dtype=np.float64))
    area = np.abs(mesh.areas())
    t = float(material.thickness)
    eta2 = t * area / 3.0 * np.einsum("mki,ij,mkj->m", mid, d_inv, mid)
    energy = float(t * np.sum(area * np.einsum("mi,ij,mj->m", s, d_inv, s)))
    rel = float(np.sqrt(eta2.sum() / energy)) if energy > 0 else 0.0
    return Estimate(np.sqrt(eta2), energy, rel)


def edge_lengths(mesh: Mesh) -> np.ndarray:
    """``(m,) float`` each triangle's size: the edge of the equilateral triangle of its area."""
    return np.sqrt(np.abs(mesh.areas()) / EQUILATERAL)


def size_field(mesh: Mesh, est: Estimate, *, relative: float | None = None, count: int | None = None,
               order: float = ORDER, max_change: float = MAX_CHANGE, min_size: float = 0.0) -> np.ndarray:  # fmt: skip
    r"""``(m,) float`` new edge lengths that equidistribute ``est``'s indicators (module docstring).

    Give one of ``relative`` (the relative energy-norm error :math:`\eta` to reach) or ``count`` (about how many
    triangles). With :math:`h' = h (\tau/\eta_T)^{1/q}` the new mesh has about
    :math:`N(\tau) = \sum_T (\eta_T / \tau)^{2/q}` triangles and the squared error :math:`N \tau^2`.

    ``min_size``: no edge below it (an explicit step's limit falls with the smallest triangle); the count is then
    met before the floor is applied, so a floor adds triangles nowhere and removes them where it binds.

    Raises:
        ValueError: neither or both targets, a target that is not positive, an estimate with no error, a negative
            ``min_size``.
    """
    if not (np.isfinite(min_size) and min_size >= 0):
        raise ValueError(f"min_size must be a length >= 0, got {min_size!r}")
    if (relative is None) == (count is None):
        raise ValueError("give exactly one of relative= (an error to reach) and count= (triangles)")
    if not order > 0:
        raise ValueError(f"order must be > 0, got {order!r}")
    eta = np.asarray(est.indicators, dtype=np.float64)
    if eta.shape != (mesh.n_triangles,):
        raise ValueError(f"the estimate has {eta.shape} indicators for {mesh.n_triangles} triangles")
    if not np.any(eta > 0):
        raise ValueError("the estimate is zero everywhere (an unloaded or rigid solution): nothing to grade")
    eta = np.maximum(eta, 1e-12 * eta.max())
    power = 2.0 / order
    if count is not None:
        if not (int(count) == count and count > 0):
            raise ValueError(f"count must be a positive whole number of triangles, got {count!r}")
        tau = (np.sum(eta**power) / float(count)) ** (1.0 / power)
    else:
        if not (np.isfinite(relative) and relative > 0):
            raise ValueError(f"relative must be a positive error, got {relative!r}")
        target2 = (relative**2) * est.energy  # N tau^2 = target^2, N = sum (eta/tau)^power
        tau = (target2 / np.sum(eta**power)) ** (1.0 / (2.0 - power)) if power != 2.0 else None
        if tau is None:
            raise ValueError("order 1 gives no relative target (the count is free): pass count=")
    h = edge_lengths(mesh)
    ratio = np.clip((tau / eta) ** (1.0 / order), 1.0 / max_change, max_change)
    return np.maximum(h * ratio, min_size)


def vertex_sizes(mesh: Mesh, h_triangle: np.ndarray) -> np.ndarray:
    """``(n,) float`` the geometric mean of the adjacent triangles' sizes at each vertex."""
    logs = np.repeat(np.log(np.asarray(h_triangle, dtype=np.float64)), 3)
    tri = mesh.triangles.ravel()
    total = np.bincount(tri, weights=logs, minlength=mesh.n_vertices)
    count = np.bincount(tri, minlength=mesh.n_vertices)
    return np.exp(total / count)
