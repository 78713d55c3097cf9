r"""Divergence of a running membrane: non-finite positions, exploding energy, collapsed triangles.

:class:`DivergenceGuard` is checked once per step (or every few) with the membrane-frame positions, the
elastic energy and the simulated time, and raises :class:`DivergenceError` naming the membrane, the triangle
and the time when

1. a position is NaN or inf (the triangle: the first one holding the first non-finite vertex);
2. a triangle has collapsed, :math:`|A| / A_0 <` :data:`COLLAPSED_AREA_RATIO` (the triangle: the most
   collapsed one). The edge-spring models keep finite forces down to zero area, but the exact MSMTN slave
   lies in the triangle's plane, which a zero-area triangle no longer defines (its placement becomes
   singular), and no physical membrane crushes an element to a millionth of its area;
3. the elastic energy is non-finite or jumps by orders of magnitude (the triangle: the most strained one):

   .. math:: |E_n| > f \max(R_{n-1}, E_s),

   ``f`` = :data:`ENERGY_FACTOR`. ``R`` is a running reference that starts at the first energy checked (a
   pre-stressed start is trusted) and follows the energy upwards by at most a factor ``g`` =
   :data:`REFERENCE_GROWTH` per check, :math:`R_n = \max(R_{n-1}, \min(E_n, g \max(R_{n-1}, E_s)))`: a
   load that builds up over a few checks is followed, an instability, whose energy grows by
   :math:`\rho^2 \gg g` per step (about 1,150 at three times the Euler limit), is not. The energy scale
   :math:`E_s = \tfrac12 \lambda_{max}(D)\,t A\,\varepsilon_s^2`, the energy of the whole membrane at strain
   :math:`\varepsilon_s` = :data:`ENERGY_SCALE_STRAIN`, keeps an unstressed start (``R = 0``) from
   triggering: from rest, only an energy above that of a strain of :math:`\sqrt{f}\,\varepsilon_s` = 100 %
   at once does. The magnitude is compared because models with negative springs (MSMTN) reach large
   negative energies in wrecked states.

**Inverted triangles** are reported, not raised: all models here keep finite forces through an inversion
(the edge springs do not see orientation; the StVK and linear slave formulas are polynomials; the exact
slave is placed in the inverted plane). A triangle counts as inverted when its current normal points against
the sum of its edge neighbours' normals (against its own rest normal in the membrane frame where it has no
neighbour): a local fold-through, not a fold of the whole sheet (a creased sheet keeps each triangle aligned
with most of its neighbours). The guard keeps the mask in :attr:`DivergenceGuard.inverted` and warns once
with :class:`InvertedTriangleWarning`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry

#: A triangle whose area falls below this fraction of its rest area has collapsed.
COLLAPSED_AREA_RATIO = 1e-6
#: The energy criterion's factor ``f``: orders of magnitude, not a physical load change.
ENERGY_FACTOR = 1e6
#: Strain of the energy scale ``E_s`` (so that from rest ``sqrt(f) * 1e-3 = 100 %`` strain triggers).
ENERGY_SCALE_STRAIN = 1e-3
#: Largest growth of the reference energy per check.
REFERENCE_GROWTH = 2.0


class DivergenceError(RuntimeError):
    """A membrane simulation diverged.

    Attributes:
        membrane: membrane name.
        element: index of the offending triangle (``None`` if the mesh has none to blame).
        time: simulated time of the check, s.
        reason: ``"non-finite position"``, ``"non-finite energy"``, ``"collapsed triangle"`` or ``"energy"``.
    """

    def __init__(self, message: str, *, membrane: str, element: int | None, time: float, reason: str):
        super().__init__(message)
        self.membrane, self.element, self.time, self.reason = membrane, element, time, reason


class InvertedTriangleWarning(RuntimeWarning):
    """A membrane triangle turned inside out (reported, the forces stay finite)."""


def _neighbours(triangles: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(p, 2) int`` pairs of triangles sharing an edge (each pair once)."""
    t = np.asarray(triangles)
    a, b = t, np.roll(t, -1, axis=1)
    keys = (np.minimum(a, b) * n + np.maximum(a, b)).ravel()
    order = np.argsort(keys, kind="stable")
    same = np.flatnonzero(keys[order][1:] == keys[order][:-1])  # manifold mesh: at most two per edge
    return order[same] // 3, order[same + 1] // 3


class _Topology:
    """What :func:`triangle_health` and :func:`triangle_strain` need of a mesh, computed once."""

    def __init__(self, mesh: Mesh):
        self.triangles = mesh.triangles
        rest = mesh.vertices[mesh.triangles]
        self.rest_normal = np.cross(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0])
        self.rest_size = np.linalg.norm(self.rest_normal, axis=1)
        self.pairs = _neighbours(mesh.triangles, mesh.n_vertices)
        self.lonely = np.bincount(np.concatenate(self.pairs), minlength=len(rest)) == 0
        self.grads = geometry.shape_gradients(mesh.rest_coordinates())

    def health(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = x[self.triangles]
        normal = np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0])  # twice the area
        size = np.linalg.norm(normal, axis=1)
        unit = normal / np.where(size > 0.0, size, 1.0)[:, None]
        ref = np.zeros_like(unit)
        ea, eb = self.pairs
        m = len(unit)
        for c in range(3):  # sum of the edge neighbours' unit normals
            ref[:, c] = np.bincount(ea, unit[eb, c], m) + np.bincount(eb, unit[ea, c], m)
        ref[self.lonely] = self.rest_normal[self.lonely]
        inverted = np.sum(unit * ref, axis=1) < 0.0
        ratio = size / self.rest_size
        return np.where(inverted, -ratio, ratio), inverted

    def strain(self, x: np.ndarray) -> np.ndarray:
        f = np.einsum("mac,mad->mcd", x[self.triangles], self.grads)
        c = np.einsum("mci,mcj->mij", f, f)
        mean, diff = 0.5 * (c[:, 0, 0] + c[:, 1, 1]), 0.5 * (c[:, 0, 0] - c[:, 1, 1])
        radius = np.hypot(diff, c[:, 0, 1])
        return 0.5 * np.maximum(np.abs(mean + radius - 1.0), np.abs(mean - radius - 1.0))


def triangle_health(mesh: Mesh, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area ratio and inversion of every triangle (module docstring).

    Args:
        mesh: the rest mesh.
        x: ``(n, 3) float`` current positions in the membrane frame.

    Returns:
        ``(area_ratio (m,) float, inverted (m,) bool)``: current over rest area, negative where inverted.
    """
    return _Topology(mesh).health(np.asarray(x, dtype=np.float64))


def triangle_strain(mesh: Mesh, x: np.ndarray) -> np.ndarray:
    r"""``(m,) float`` largest principal Green strain magnitude of every triangle.

    .. math:: \max_i |\tfrac12(\lambda_i(F^T F) - 1)|,\qquad F = \sum_a x_a g_a^T
    """
    return _Topology(mesh).strain(np.asarray(x, dtype=np.float64))


def energy_scale(mesh: Mesh, material: Material, strain: float = ENERGY_SCALE_STRAIN) -> float:
    """``E_s = 0.5 lambda_max(D) t A strain^2``: the membrane's energy at a uniform ``strain``."""
    area = float(np.abs(mesh.areas()).sum())
    return 0.5 * float(np.linalg.eigvalsh(material.D)[-1]) * material.thickness * area * strain**2


_energy_scale = energy_scale  # DivergenceGuard's argument of the same name shadows it


class DivergenceGuard:
    """Checks one membrane's state for divergence (module docstring).

    Args:
        name: membrane name, quoted in the errors.
        mesh: its rest mesh.
        material: gives the energy scale (:func:`energy_scale`); or pass ``energy_scale``.
        energy_scale: the energy scale ``E_s`` (J), overrides ``material``.
        factor: energy factor ``f``.
        growth: reference growth ``g`` per check.
        collapse_ratio: area ratio of a collapsed triangle.

    Attributes:
        reference: the running reference energy ``R`` (``None`` before the first check).
        inverted: ``(m,) bool`` inverted triangles at the last check.
        first_inversion: simulated time of the first inversion seen, ``None`` if none.
    """

    def __init__(
        self,
        name: str,
        mesh: Mesh,
        *,
        material: Material | None = None,
        energy_scale: float | None = None,
        factor: float = ENERGY_FACTOR,
        growth: float = REFERENCE_GROWTH,
        collapse_ratio: float = COLLAPSED_AREA_RATIO,
    ):
        if not isinstance(mesh, Mesh):
            raise TypeError(f"mesh must be a msmtn_mj.Mesh, got {type(mesh).__name__}")
        if energy_scale is None:
            if not isinstance(material, Material):
                raise ValueError("DivergenceGuard needs material or energy_scale to define the energy scale")
            energy_scale = _energy_scale(mesh, material)
        for key, value, low in (
            ("energy_scale", energy_scale, 0.0),
            ("factor", factor, 1.0),
            ("growth", growth, 1.0),
            ("collapse_ratio", collapse_ratio, 0.0),
        ):
            if not (math.isfinite(float(value)) and float(value) > low):
                raise ValueError(f"{key} must be a finite number > {low}, got {value!r}")
        self.name, self.mesh = str(name), mesh
        self._topology = _Topology(mesh)
        self.scale, self.factor, self.growth = float(energy_scale), float(factor), float(growth)
        self.collapse_ratio = float(collapse_ratio)
        self.reference: float | None = None
        self.inverted = np.zeros(mesh.n_triangles, dtype=bool)
        self.first_inversion: float | None = None

    def reset(self) -> None:
        """Forget the reference and the inversions (a new run)."""
        self.reference, self.first_inversion = None, None
        self.inverted[:] = False

    def _fail(self, reason: str, element: int | None, time: float, detail: str):
        where = "" if element is None else f" at triangle {element} (vertices {self.mesh.triangles[element].tolist()})"
        raise DivergenceError(
            f"membrane {self.name!r} diverged at t = {time:.6g} s: {reason}{where}; {detail}. Reduce the "
            "timestep (msmtn_mj.dynamics.stability.stable_timestep), add damping, or soften/coarsen the membrane.",
            membrane=self.name,
            element=element,
            time=time,
            reason=reason,
        )

    def model_failed(self, x: np.ndarray, time: float, error: Exception) -> None:
        """Raise :class:`DivergenceError` for an elastic model that could not evaluate ``x``.

        For example the exact slave of a wrecked triangle; the error names the most strained triangle.
        """
        strain = self._topology.strain(np.asarray(x, dtype=np.float64)) if np.all(np.isfinite(x)) else None
        element = int(np.nanargmax(strain)) if strain is not None else None
        self._fail("elastic model failed", element, time, str(error))

    def check(self, x: np.ndarray, energy: float | None = None, time: float = 0.0) -> None:
        """Raise :class:`DivergenceError` if the state has diverged; update the reference otherwise.

        Args:
            x: ``(n, 3) float`` positions in the membrane frame.
            energy: elastic energy (J) of ``x``, ``None`` to skip the energy criterion.
            time: simulated time, s.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.mesh.n_vertices, 3):
            raise ValueError(f"x must have shape ({self.mesh.n_vertices}, 3), got {x.shape}")
        time = float(time)
        bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
        if bad.size:
            element = int(np.flatnonzero((self.mesh.triangles == bad[0]).any(axis=1))[0])
            self._fail("non-finite position", element, time, f"vertex {int(bad[0])} is at {x[bad[0]].tolist()}")
        ratio, inverted = self._topology.health(x)
        worst = int(np.argmin(np.abs(ratio)))
        if abs(ratio[worst]) < self.collapse_ratio:
            self._fail(
                "collapsed triangle",
                worst,
                time,
                f"area ratio {abs(ratio[worst]):.3g} < {self.collapse_ratio:g} of the rest area",
            )
        self.inverted = inverted
        if inverted.any() and self.first_inversion is None:
            self.first_inversion = time
            first = int(np.flatnonzero(inverted)[0])
            warnings.warn(
                f"membrane {self.name!r}: {int(inverted.sum())} triangle(s) inverted at t = {time:.6g} s, "
                f"first triangle {first}; forces stay finite, the result is likely unphysical",
                InvertedTriangleWarning,
                stacklevel=2,
            )
        if energy is None:
            return
        energy = float(energy)
        if not math.isfinite(energy):
            self._fail("non-finite energy", int(np.argmax(self._topology.strain(x))), time, f"energy {energy}")
        energy = abs(energy)  # spring models with negative springs reach negative energies when wrecked
        if self.reference is None:
            self.reference = energy
            return
        level = max(self.reference, self.scale)
        if energy > self.factor * level:
            strain = self._topology.strain(x)
            element = int(np.argmax(strain))
            self._fail(
                "energy",
                element,
                time,
                f"elastic energy {energy:.4g} J > {self.factor:g} x {level:.4g} J "
                f"(reference), largest Green strain {strain[element]:.3g}",
            )
        self.reference = max(self.reference, min(energy, self.growth * level))
