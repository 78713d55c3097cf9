"""Tests for elastic/hyperelastic.py: the incompressible rubber CST membrane ``fem-rubber``."""

import math

import numpy as np
import pytest
from helpers import assert_close, fd_gradient, fd_jacobian

from msmtn_mj import rubber
from msmtn_mj.elastic.fem import LinearFem
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.elastic.registry import build
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.rubber.treloar import OGDEN_1972

#: Central differences with h = 1e-6 on O(1) coordinates: truncation ~h^2, round-off ~1e-16/h.
FD_STEP = 1e-6
FD_RTOL = 1e-6
#: Two evaluations of the same closed form that differ in the order of floating-point operations.
ROUNDOFF_RTOL = 1e-10

LAWS = {
    "neo-hookean": rubber.NeoHookean(0.4),
    "mooney-rivlin": rubber.MooneyRivlin(0.3, 0.05),
    "ogden": rubber.Ogden(*OGDEN_1972),
    "gent": rubber.Gent(0.3, 40.0),
}


def _mesh(curved=False, seed=0):
    rng = np.random.default_rng(seed)
    mesh = Mesh.grid(1.0, 0.8, 3, 3, diagonal="unionjack")
    v = mesh.vertices.copy()
    v[:, :2] += 0.04 * rng.uniform(-1, 1, (len(v), 2))
    if curved:
        v[:, 2] = 0.3 * v[:, 0] ** 2 - 0.2 * v[:, 1] ** 2
    return Mesh(v, mesh.triangles)


def _deformed(mesh, seed=1, scale=0.25):
    """Positions at stretches up to about 1.5 with out-of-plane motion."""
    rng = np.random.default_rng(seed)
    x = mesh.vertices @ np.array([[1.3, 0.1, 0.05], [-0.05, 1.1, 0.1], [0.0, 0.0, 1.0]])
    return x + scale * 0.2 * rng.standard_normal(x.shape)


@pytest.mark.parametrize("name", sorted(LAWS))
@pytest.mark.parametrize("curved", [False, True])
def test_forces_are_minus_the_energy_gradient(name, curved):
    """``forces`` is ``-dE/dx`` by central differences, on flat and curved rest shapes."""
    mesh = _mesh(curved)
    model = HyperelasticFem(mesh, Material.rubber(LAWS[name], 0.01))
    x = _deformed(mesh)
    assert_close(model.forces(x), -fd_gradient(model.energy, x, FD_STEP), FD_RTOL, name)


@pytest.mark.parametrize("name", sorted(LAWS))
def test_tangent_is_minus_the_force_jacobian(name):
    """``tangent`` is ``-d forces/dx`` by central differences (material and geometric parts)."""
    mesh = _mesh(curved=True)
    model = HyperelasticFem(mesh, Material.rubber(LAWS[name], 0.01))
    x = _deformed(mesh, seed=2)
    K = model.tangent(x).toarray()
    assert_close(K, -fd_jacobian(model.forces, x, FD_STEP), FD_RTOL, name)
    assert_close(K, K.T, ROUNDOFF_RTOL, f"{name}: symmetry")


def test_tangent_at_equal_stretches_matches_finite_differences():
    """At an equibiaxial stretch (equal eigenvalues of ``C``, the Ogden series branch) the tangent is still exact."""
    mesh = _mesh()
    model = HyperelasticFem(mesh, Material.rubber(LAWS["ogden"], 0.01))
    x = 1.6 * mesh.vertices
    assert_close(model.tangent(x).toarray(), -fd_jacobian(model.forces, x, FD_STEP), FD_RTOL, "equibiaxial")


@pytest.mark.parametrize("name", sorted(LAWS))
def test_rest_tangent_is_the_incompressible_linear_cst(name):
    """At rest the tangent is the linear CST of ``E = 3 mu_0``, ``nu = 1/2`` (plane stress, built independently)."""
    mesh = _mesh(curved=True)
    law = LAWS[name]
    model = HyperelasticFem(mesh, Material.rubber(law, 0.01))
    linear = LinearFem(mesh, Material(3 * law.shear_modulus, 0.5 - 1e-12, 0.01))
    assert_close(model.tangent(mesh.vertices).toarray(), linear.tangent(mesh.vertices).toarray(), 1e-10, name)
    # zero stress at rest, to the round-off of w_T - w_D D (a few eps of mu_0) times the area-thickness
    assert np.abs(model.forces(mesh.vertices)).max() <= ROUNDOFF_RTOL * law.shear_modulus * 0.01


@pytest.mark.parametrize("name", sorted(LAWS))
@pytest.mark.parametrize("test", rubber.TESTS)
def test_homogeneous_test_is_in_equilibrium_with_the_closed_form_traction(name, test):
    """Stretched homogeneously, interior nodes carry no force and the edge x = L/2 carries ``P t W`` (closed form).

    ``P`` is the textbook nominal stress (Ogden 1984), e.g. neo-Hookean uniaxial ``mu (l - l^-2)``.
    """
    law, lam, t = LAWS[name], 2.2, 0.01
    mesh = Mesh.grid(1.0, 0.6, 4, 3)
    model = HyperelasticFem(mesh, Material.rubber(law, t))
    l1, l2 = rubber.homogeneous_stretches(test, np.array([lam]))
    x = mesh.vertices * np.array([l1[0], l2[0], 1.0])
    f = model.forces(x)
    boundary = mesh.boundary_vertices()
    interior = np.setdiff1d(np.arange(mesh.n_vertices), boundary)
    scale = float(np.abs(f).max())
    assert np.abs(f[interior]).max() <= ROUNDOFF_RTOL * scale
    right = np.flatnonzero(np.isclose(mesh.vertices[:, 0], 0.5))  # the grid is centred on the origin
    expected = _textbook_nominal(name, law, test, lam) * t * 0.6
    assert abs(-f[right, 0].sum() / expected - 1.0) < ROUNDOFF_RTOL


def _textbook_nominal(name, law, test, lam):
    lateral = {"uniaxial": -0.5, "equibiaxial": -2.0, "pure_shear": -1.0}[test]  # lambda_3 = lam^lateral
    if name == "ogden":
        return sum(m * (lam ** (a - 1) - lam ** (lateral * a - 1)) for m, a in zip(law.mu, law.alpha))
    l2 = {"uniaxial": lam**-0.5, "equibiaxial": lam, "pure_shear": 1.0}[test]
    l3 = lam**lateral
    i1 = lam**2 + l2**2 + l3**2
    if name == "mooney-rivlin":  # P = 2 (l - l3^2 / l) (c1 + c2 l2^2)
        return 2 * (lam - l3**2 / lam) * (law.c1 + law.c2 * l2**2)
    mu_eff = law.mu / (1 - (i1 - 3) / law.jm) if name == "gent" else law.mu
    return mu_eff * (lam - l3**2 / lam)


def test_rigid_motion_changes_nothing():
    """Energy is invariant and forces rotate with a rigid motion of the deformed state."""
    mesh = _mesh(curved=True)
    model = HyperelasticFem(mesh, Material.rubber(LAWS["ogden"], 0.01))
    x = _deformed(mesh)
    q, _ = np.linalg.qr(np.random.default_rng(4).standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    y = x @ q.T + np.array([0.3, -2.0, 1.0])
    assert math.isclose(model.energy(y), model.energy(x), rel_tol=ROUNDOFF_RTOL)
    assert_close(model.forces(y), model.forces(x) @ q.T, ROUNDOFF_RTOL, "forces")


def test_collapsed_triangle_is_outside_the_law():
    """A triangle collapsed to a line has energy ``inf`` and NaN forces (the line search backs off)."""
    mesh = _mesh()
    model = HyperelasticFem(mesh, Material.rubber(LAWS["neo-hookean"], 0.01))
    x = mesh.vertices.copy()
    x[:, 1] = 0.0
    assert model.energy(x) == math.inf
    assert np.isnan(model.forces(x)).any()


def test_registry_builds_it_and_refuses_a_plain_material():
    """``fem-rubber`` is registered; a material without a law gets a message naming ``Material.rubber``."""
    mesh = _mesh()
    assert isinstance(build("fem-rubber", mesh, Material.rubber(LAWS["gent"], 0.01)), HyperelasticFem)
    with pytest.raises(ValueError, match="Material.rubber"):
        build("fem-rubber", mesh, Material(1.0, 0.3))
    with pytest.raises(ValueError, match="fem-rubber"):
        build("fem-neohookean", mesh, Material.rubber(LAWS["neo-hookean"], 0.01))
