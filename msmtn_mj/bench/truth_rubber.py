r"""The inflated rubber disks of ``msmtn-mj bench --truth``: material, meshes, truth and their static solutions.

``rubber-disk-nh`` and ``rubber-disk-mr`` (:func:`msmtn_mj.bench.truth_cases.rubber_disk`): the bench disk
(radius 0.5, clamped rim) made of an incompressible rubber of the small-strain stiffness of the other cases
(``E = 3 mu_0`` = 80 kPa, a soft silicone; thickness 1 mm, density :data:`RUBBER_DENSITY`), neo-Hookean or
Mooney-Rivlin (:data:`LAWS`), inflated by the follower pressure that stretches its pole by :data:`POLE_STRETCH`
(50 % equibiaxial: the StVK ``msmtn`` is far too stiff there). The quantity is the pole's height, the truth the
axisymmetric shooting solution of :mod:`msmtn_mj.rubber.axisymmetric` (no mesh). The variants
(:data:`RUBBER_VARIANTS`) are ``fem-rubber`` (explicit and native backward Euler) and ``msmtn``, which identifies
its springs from ``Material.rubber``'s ``young`` and ``poisson``: its record is the error of using the StVK
membrane on rubber.

A flat membrane has no stiffness across its plane, so a pressure-controlled solve from flat creeps through many
load increments (tens of seconds at 600 triangles); :func:`static_solution` starts Newton at the full pressure
from the truth's own profile mapped onto the mesh (:func:`msmtn_mj.rubber.axisymmetric.profile`) instead, which
converges in a few iterations onto the same discrete equilibrium, and falls back on
:func:`~msmtn_mj.statics.solve_static` where it does not.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from msmtn_mj import rubber
from msmtn_mj.bench import cases as bc
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.prestress import build_model
from msmtn_mj.rubber import axisymmetric as ax
from msmtn_mj.statics import _newton, _Problem, solve_static  # the solver's Newton, started from our own guess

#: Initial shear modulus, Pa: ``E = 3 mu_0`` is the bench material's Young's modulus.
RUBBER_MU = bc.MATERIAL.young / 3.0
#: Density of the rubber, kg/m^3 (silicone). The bench material's 10 would make the sheet 110 times lighter, and the
#: follower pressure's load stiffness, which the native implicit step leaves explicit, then destabilises it at 2 ms
#: from 600 triangles on (its frequency ``sqrt(p / (rho t h))``, ``h`` the edge, passes ``2 / dt``).
RUBBER_DENSITY = 1100.0
#: Mooney-Rivlin's second constant over its first (a typical rubber's, from uniaxial tests), same ``mu_0``.
MOONEY_RATIO = 0.1
#: The laws, by case name.
LAWS = {
    "rubber-disk-nh": rubber.NeoHookean(RUBBER_MU),
    "rubber-disk-mr": rubber.MooneyRivlin(RUBBER_MU / (2.0 * (1.0 + MOONEY_RATIO)),
                                          MOONEY_RATIO * RUBBER_MU / (2.0 * (1.0 + MOONEY_RATIO))),
}  # fmt: skip
#: The pole stretch that fixes each case's pressure (below every law's pressure maximum: 2.2 for neo-Hookean).
POLE_STRETCH = 1.5
#: Rings of the meshes (``Mesh.disk(R, R / K)``: 6 K^2 triangles, 54 to 9,600), and those of ``--quick``.
RUBBER_RINGS, QUICK_RUBBER_RINGS = (3, 5, 10, 20, 40), (3, 5)
#: The variants: the rubber CST explicit and by backward Euler, and the StVK ``msmtn`` on the same material.
RUBBER_VARIANTS = (bc.Variant("fem-rubber"), bc.Variant("fem-rubber-implicit"), bc.Variant("msmtn"))
#: Newton from the profile: iterations before falling back on solve_static, and the residual tolerance (that of
#: :func:`~msmtn_mj.statics.solve_static`, relative to the pressure load on the free dofs).
NEWTON_ITERATIONS, NEWTON_TOL = 40, 1e-8


def material(law: rubber.Law) -> Material:
    """The rubber of the cases: ``Material.rubber(law)`` 1 mm thick, density :data:`RUBBER_DENSITY`."""
    return Material.rubber(law, thickness=bc.MATERIAL.thickness, density=RUBBER_DENSITY)


@functools.lru_cache(maxsize=None)
def reference(law: rubber.Law) -> ax.InflatedDisk:
    """The axisymmetric equilibrium at :data:`POLE_STRETCH` (its pressure is the case's)."""
    return ax.pressure_at_stretch(law, POLE_STRETCH, radius=bc.DISK_RADIUS, thickness=bc.MATERIAL.thickness)


def disk_case(law: rubber.Law, rings: int) -> bc.Case:
    """The clamped rubber disk on ``Mesh.disk(R, R / rings)`` under the reference's pressure (no gravity)."""
    mesh = Mesh.disk(bc.DISK_RADIUS, bc.DISK_RADIUS / rings)
    return bc.Case(f"rubber-{mesh.n_triangles}", mesh, mesh.boundary_vertices(), 0.0, 0, None, material(law),
                   reference(law).pressure)  # fmt: skip


def profile_guess(case: bc.Case) -> np.ndarray:
    """``(n, 3) float`` the truth's deformed shape at the mesh's vertices (the rim held where it is)."""
    law = case.material.law
    xy = case.mesh.vertices[:, :2]
    rest = np.linalg.norm(xy, axis=1)
    r, z = ax.profile(law, reference(law), np.minimum(rest, bc.DISK_RADIUS), radius=bc.DISK_RADIUS,
                      thickness=case.material.thickness)  # fmt: skip
    scale = np.divide(r, rest, out=np.ones_like(r), where=rest > 0.0)
    x = np.column_stack([xy * scale[:, None], z])
    x[case.fixed] = case.mesh.vertices[case.fixed]
    return x


def static_solution(case: bc.Case, model: str) -> np.ndarray:
    """``(n, 3) float`` static displacements of ``model`` under the case's pressure: Newton from the profile."""
    mesh = case.mesh
    elastic = build_model(model, mesh, case.material, None)
    prob = _Problem(mesh, elastic, case.fixed, np.zeros((mesh.n_vertices, 3)), case.pressure)
    scale = float(np.linalg.norm(prob.external(mesh.vertices).ravel()[prob.free]))
    edges = mesh.vertices[mesh.triangles] - mesh.vertices[np.roll(mesh.triangles, 1, axis=1)]
    radius = float(np.median(np.linalg.norm(edges, axis=2)))
    attempt = _newton(prob, profile_guess(case), 1.0, NEWTON_TOL * scale, NEWTON_ITERATIONS, radius)
    if attempt.ok and math.isfinite(attempt.history[-1]):
        return attempt.x - mesh.vertices
    return solve_static(mesh, case.material, fixed=case.fixed, pressure=case.pressure, model=model)


def pole_height(centre: int, u: np.ndarray) -> float:
    """The rise ``u_z`` of the centre vertex ``centre`` (the pressure pushes along ``+z``)."""
    return float(u[centre, 2])
