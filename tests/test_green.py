"""The finite-strain MSMTN (``"msmtn"``, :mod:`msmtn_mj.elastic.green`) against independent references.

References: the StVK CST of :class:`msmtn_mj.elastic.fem.StVKFem` (a different code path: deformation gradient,
Green strain, ``D``); the springs summed one by one from their lengths (the definition, with loops); central
finite differences; the linear CST stiffness at rest.
"""

import math

import numpy as np
import pytest
from helpers import fd_gradient, fd_jacobian

from msmtn_mj import Material, Mesh
from msmtn_mj.elastic import fem, identification
from msmtn_mj.elastic.forces import SpringModel
from msmtn_mj.runtime.native.model import NativeModel

MATERIALS = {
    "iso": Material(1000.0, 0.3, 0.01, 1.0),
    "auxetic": Material(1000.0, -0.8, 0.01, 1.0),
    "nearly-incompressible": Material(1000.0, 0.49, 0.01, 1.0),
    "orthotropic": Material.orthotropic(3000.0, 800.0, 400.0, 0.25, 0.6, 0.01),
}


def _triangle(angle_deg: float) -> Mesh:
    """One triangle with its smallest angle ``angle_deg`` at corner 0 (the others equal)."""
    a = math.radians(angle_deg)
    return Mesh([[0, 0, 0], [1, 0, 0], [math.cos(a), math.sin(a), 0]], [[0, 1, 2]])


SHAPES = {
    "equilateral": _triangle(60.0),
    "sliver-5deg": _triangle(5.0),
    "obtuse-170deg": Mesh([[0, 0, 0], [1, 0, 0], [0.5, 0.5 * math.tan(math.radians(5.0)), 0]], [[0, 1, 2]]),
    "right": Mesh([[0, 0, 0], [1, 0, 0], [0, 0.6, 0]], [[0, 1, 2]]),
}


def _angles(p):
    """The three angles (degrees) of the 2D triangle ``p (3, 2)``."""
    out = []
    for a in range(3):
        u, v = p[(a + 1) % 3] - p[a], p[(a + 2) % 3] - p[a]
        out.append(math.degrees(math.acos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))))
    return out


def _jittered_grid(seed=0):
    rng = np.random.default_rng(seed)
    g = Mesh.grid(1.0, 0.8, 6, 5)
    return Mesh(g.vertices + rng.normal(scale=0.02, size=g.vertices.shape) * [1, 1, 0], g.triangles), rng


def _deformed(mesh, rng, stretch=0.5):
    """A random large deformation: an affine map with stretches up to ``1 + stretch``, out of plane, plus noise."""
    a = np.eye(3) + rng.uniform(-stretch, stretch, (3, 3)) * [[1, 0.3, 0.3], [0.3, 1, 0.3], [0.3, 0.3, 0]]
    return mesh.vertices @ a.T + rng.normal(scale=0.02, size=mesh.vertices.shape)


def _spring_energy_by_definition(mesh, material, x):
    """The springs' energy from their lengths, one triangle and spring at a time (the module docstring's formulas)."""
    edge_k, slave_k = identification.spring_constants(mesh, material)
    rest = mesh.rest_coordinates()
    total = 0.0
    for t, tri in enumerate(mesh.triangles):
        x0, xc = mesh.vertices[tri], x[tri]
        for s, (a, b) in enumerate(identification.EDGES):
            big, small = np.sum((xc[b] - xc[a]) ** 2), np.linalg.norm(x0[b] - x0[a])
            total += 0.5 * edge_k[t, s] * ((big - small**2) / (2 * small)) ** 2
        for s in range(3):
            w = identification.SLAVE_BARYCENTRIC[s]
            y0, y = w @ rest[t], w @ xc  # affine slave point, rest (2D) and current
            u = np.array([(rest[t, a] - y0) / np.linalg.norm(rest[t, a] - y0) for a in range(3)])
            q = np.cross(u[:, 0], u[:, 1])
            q /= np.linalg.norm(q)
            lengths = [np.linalg.norm(rest[t, a] - y0) for a in range(3)]
            g = [(np.sum((xc[a] - y) ** 2) - lengths[a] ** 2) / (2 * lengths[a]) for a in range(3)]
            total += 0.5 * slave_k[t, s] * float(np.dot(q, g)) ** 2
    return total


@pytest.mark.parametrize("material", MATERIALS, ids=str)
def test_energy_is_the_springs_and_the_stvk_cst_at_large_strain(material):
    """At large random deformations: energy = the springs' by definition = StVK's; forces and tangent = StVK's."""
    mesh, rng = _jittered_grid()
    mat = MATERIALS[material]
    model, ref = SpringModel(mesh, mat, "msmtn"), fem.StVKFem(mesh, mat)
    for _ in range(3):
        x = _deformed(mesh, rng)
        e = model.energy(x)
        assert e == pytest.approx(_spring_energy_by_definition(mesh, mat, x), rel=1e-11)
        assert e == pytest.approx(ref.energy(x), rel=1e-11)
        f, fr = model.forces(x), ref.forces(x)
        assert np.abs(f - fr).max() <= 1e-11 * np.abs(fr).max()
        k, kr = model.tangent(x).toarray(), ref.tangent(x).toarray()
        assert np.abs(k - kr).max() <= 1e-11 * np.abs(kr).max()


@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_forces_and_tangent_are_the_derivatives_on_every_shape(shape):
    """Forces are minus the energy's central differences, the tangent minus the forces' (5-degree slivers too)."""
    mesh, rng = SHAPES[shape], np.random.default_rng(3)
    model = SpringModel(mesh, MATERIALS["iso"], "msmtn")
    x = _deformed(mesh, rng, 0.4)
    f, k = model.forces(x), model.tangent(x).toarray()
    grad = fd_gradient(model.energy, x).ravel()
    jac = -fd_jacobian(model.forces, x)
    assert np.abs(-f.ravel() - grad).max() <= 1e-6 * np.abs(grad).max()
    assert np.abs(k - jac).max() <= 1e-6 * np.abs(jac).max()


def test_small_strain_stiffness_is_the_cst_on_a_thousand_triangles():
    """1,000 random triangles (every angle >= 5 degrees) plus 1-degree-free slivers and a 170-degree apex, apart."""
    rng = np.random.default_rng(7)
    tris = []
    while len(tris) < 1000:
        p = rng.uniform(-1.0, 1.0, (3, 2))
        if min(_angles(p)) >= 5.0:
            tris.append(p)
    tris += [SHAPES[s].vertices[:, :2] for s in SHAPES]
    pts = np.concatenate([np.column_stack([p + 3.0 * i, np.zeros(3)]) for i, p in enumerate(tris)])
    mesh = Mesh(pts, np.arange(len(pts)).reshape(-1, 3))
    mat = Material.from_matrix([[3.0, 0.7, 0.4], [0.7, 2.0, -0.3], [0.4, -0.3, 1.1]], 0.02)
    k = SpringModel(mesh, mat, "msmtn").tangent(mesh.vertices)
    kl = fem.LinearFem(mesh, mat).tangent(mesh.vertices)
    assert abs(k - kl).max() <= 1e-9 * abs(kl).max()


@pytest.mark.parametrize("shape", SHAPES, ids=str)
@pytest.mark.parametrize("nu", [-0.89, -0.5, 0.0, 0.3, 0.45, 0.489])
def test_energy_bounded_below_and_tangent_psd_in_tension_on_the_paths(shape, nu):
    """Along uniaxial, equibiaxial, shear and combined paths to 100 % stretch, the energy is bounded below.

    Energy >= 0, and wherever the StVK CST tangent is PSD up to rigid modes, the model's finite-difference
    Hessian is too.
    """
    mesh = SHAPES[shape]
    mat = Material(1.0, nu, 1.0, 1.0)
    model = SpringModel(mesh, mat, "msmtn")
    rest = mesh.vertices
    for angle in (0.0, 0.7):
        c, s = math.cos(angle), math.sin(angle)
        r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        for lam in (0.05, 0.25, 0.5, 1.0):
            paths = {
                "uniaxial": np.diag([1 + lam, 1.0, 1.0]),
                "equibiaxial": np.diag([1 + lam, 1 + lam, 1.0]),
                "shear": np.array([[1, lam, 0], [0, 1, 0], [0, 0, 1.0]]),
                "combined": np.array([[1 + lam, 0.5 * lam, 0], [0, 1 + 0.5 * lam, 0], [0, 0, 1.0]]),
            }
            for a in paths.values():
                x = rest @ (r @ a @ r.T).T
                assert model.energy(x) >= 0.0
                hess = _fd_jacobian(model.forces, x)
                ref = fem.StVKFem(mesh, mat).tangent(x).toarray()
                scale = np.abs(ref).max()
                if np.linalg.eigvalsh(ref).min() >= -1e-9 * scale:
                    assert np.linalg.eigvalsh(hess).min() >= -1e-5 * scale


def _fd_jacobian(forces, x, h=1e-7):
    """Symmetrised central-difference Hessian ``-d forces / dx`` at ``x (n, 3)``.

    The forces are checked against the energy's differences in
    ``test_forces_and_tangent_are_the_derivatives_on_every_shape``.
    """
    out = -fd_jacobian(forces, x, h)
    return 0.5 * (out + out.T)


@pytest.mark.parametrize("material", ["iso", "orthotropic"])
def test_native_kernel_equals_the_python_model(material):
    """The native kernel (the springs' quadratic form in the Gram matrix) equals the Python springs."""
    mesh, rng = _jittered_grid(5)
    sm = SpringModel(mesh, MATERIALS[material], "msmtn")
    nm = NativeModel.from_spring_model(sm)
    for _ in range(3):
        x = _deformed(mesh, rng)
        assert nm.energy(x) == pytest.approx(sm.energy(x), rel=1e-12)
        f = sm.forces(x)
        assert np.abs(nm.forces(x) - f).max() <= 1e-12 * np.abs(f).max()


def test_slaves_sit_at_rest_and_move_rigidly():
    """Slave positions: the rest slaves at rest, carried along by a rigid motion."""
    mesh, _ = _jittered_grid(2)
    sm = SpringModel(mesh, MATERIALS["iso"], "msmtn")
    active = np.flatnonzero(sm.slave_k.ravel())
    rest = np.einsum("sb,mbc->msc", identification.SLAVE_BARYCENTRIC, mesh.vertices[mesh.triangles])
    rest = rest.reshape(-1, 3)[active]
    assert np.abs(sm.slave_positions(mesh.vertices) - rest).max() <= 1e-14
    c, s = math.cos(0.4), math.sin(0.4)
    r = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    moved = sm.slave_positions(mesh.vertices @ r.T + [0.3, -1, 2])
    assert np.abs(moved - (rest @ r.T + [0.3, -1, 2])).max() <= 1e-13


@pytest.mark.parametrize("from_matrix", [False, True])
@pytest.mark.parametrize("stretch", [0.2, 0.5])
def test_tension_field_equals_the_relaxed_stvk_fem_in_python_and_native(stretch, from_matrix):
    """With ``tension_field=True`` the springs are StVKFem's relaxed membrane, in Python and native.

    Energy, forces, tangent and states equal StVKFem's (taut, wrinkled and slack triangles present); the native
    kernel (``KIND_GREEN_TF``) equals the Python springs.
    """
    from msmtn_mj.elastic.tension_field import SLACK, TAUT, WRINKLED
    from msmtn_mj.runtime.native import kernels as nk

    mesh, rng = _jittered_grid(9)
    mat = Material(2.0, 0.3, 0.01, tension_field=True)
    if from_matrix:  # isotropic, but given as a matrix: no ``poisson`` attribute to read
        mat = Material.from_matrix(mat.D, 0.01, tension_field=True)
    sm, ref = SpringModel(mesh, mat, "msmtn"), fem.StVKFem(mesh, mat)
    nm = NativeModel.from_spring_model(sm)
    assert nm.kind == nk.KIND_GREEN_TF
    seen = set()
    for _ in range(3):
        x = _deformed(mesh, rng, stretch)
        state = sm.tension_state(x)
        np.testing.assert_array_equal(state, ref.tension_state(x))
        seen |= set(state.tolist())
        assert sm.energy(x) == pytest.approx(ref.energy(x), rel=1e-11, abs=1e-300)
        f, fr = sm.forces(x), ref.forces(x)
        assert np.abs(f - fr).max() <= 1e-11 * np.abs(fr).max()
        k, kr = sm.tangent(x).toarray(), ref.tangent(x).toarray()
        assert np.abs(k - kr).max() <= 1e-11 * np.abs(kr).max()
        assert nm.energy(x) == pytest.approx(sm.energy(x), rel=1e-12, abs=1e-300)
        assert np.abs(nm.forces(x) - f).max() <= 1e-12 * np.abs(f).max()
    assert seen == {int(TAUT), int(WRINKLED), int(SLACK)}


def test_models_that_cannot_wrinkle_refuse_a_tension_field_material():
    """Every spring model but ``msmtn`` names itself and refuses ``tension_field=True``."""
    mesh, _ = _jittered_grid(1)
    mat = Material(2.0, 0.3, 0.01, tension_field=True)
    for model in ("msmtn-classic", "msmtn-linear", "vangelder", "lloyd"):
        with pytest.raises(ValueError, match=f"'{model}' cannot honour tension_field"):
            SpringModel(mesh, mat, model)
    with pytest.raises(ValueError, match="fem-neohookean"):
        fem.NeoHookeanFem(mesh, mat)


def test_implicit_step_with_a_tension_field_reaches_the_python_reference():
    """Native and Python backward Euler minimise the same relaxed potential: equal effective forces.

    From a state with compressed (wrinkling) triangles; the native Newton matrix is the CST tangent without
    compression, the Python one the exact relaxed tangent, so only the iterations differ.
    """
    from helpers import assert_close, implicit_square

    from msmtn_mj.elastic.tension_field import WRINKLED
    from msmtn_mj.runtime.python.implicit import ImplicitStep

    mat = Material(80000.0, 0.4, 0.001, 10.0, tension_field=True)
    mesh, fixed, free, masses, kin, nat, step = implicit_square("msmtn", mat, alpha=20.0, rtol=1e-11, max_newton=200)
    rng = np.random.default_rng(4)
    x = mesh.vertices.copy()
    x[free] *= [0.97, 1.01, 1.0]
    x[free] += 1e-3 * rng.standard_normal((len(free), 3))
    sm = SpringModel(mesh, mat, "msmtn")
    assert np.any(sm.tension_state(x) == WRINKLED)
    ref = ImplicitStep(sm, masses, free, alpha=20.0)
    assert_close(step.effective_forces(x, np.zeros_like(x), 2e-3), ref.effective_forces(x, np.zeros_like(x), 2e-3),
                 1e-6, "tension field h=2ms")  # fmt: skip
    assert step.stats["failed_factorisations"] == 0 and step.stats["negative_energy"] == 0
