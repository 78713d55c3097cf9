"""Tests for tension_field.py, and the tension-field StVK FEM (fem.py) and the sheared-membrane validation case."""

import numpy as np
import pytest
from helpers import assert_close, fd_jacobian
from scipy.optimize import minimize

from msmtn_mj import Material, Mesh
from msmtn_mj.elastic import tension_field as tf
from msmtn_mj.elastic.fem import LinearFem, StVKFem
from msmtn_mj.material import isotropic_matrix
from msmtn_mj.statics import solve_static

#: Poisson ratios tried: auxetic, zero, common, nearly incompressible.
POISSONS = (-0.5, 0.0, 0.3, 0.49)
#: The brute-force minimum over P = L L^T (BFGS, several starts) is converged to about this, relative to the energy
#: scale |D| |E|^2 of the sample (gtol 1e-12 on O(1) numbers).
BRUTE_RTOL = 1e-7
#: Central differences of O(1) functions with step 1e-6: truncation ~1e-12, round-off ~1e-10.
FD_STEP = 1e-6
FD_RTOL = 1e-6
#: Two evaluations of one closed form in a different order of operations.
ROUNDOFF_RTOL = 1e-12


def _random_strains(rng, m, scale=1.0):
    return scale * rng.normal(size=(m, 3))


def _brute_energy(E, D):
    """``min over P = L L^T`` of ``0.5 (E + P) . D (E + P)`` by BFGS from several starts (slow, obvious)."""

    def energy(p):
        L = np.array([[p[0], 0.0], [p[1], p[2]]])
        P = L @ L.T
        e = E + np.array([P[0, 0], P[1, 1], 2.0 * P[0, 1]])
        return 0.5 * e @ D @ e

    starts = [np.zeros(3) + 1e-3, np.array([1.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.3]), np.array([2.0, -1.0, 0.5])]
    best = min((minimize(energy, s, method="BFGS", options={"gtol": 1e-12}) for s in starts), key=lambda r: r.fun)
    return best.fun


def _off_boundaries(E, D, margin=1e-3):
    """Strains whose state does not change within ``margin`` (relative) of them: where W is C2."""
    nu = D[0, 1] / D[0, 0]
    e1, e2, _, _ = tf.principal_strains(E)
    scale = np.abs(E).max(axis=1)
    return (np.abs(e1) > margin * scale) & (np.abs(e2 + nu * e1) > margin * scale)


@pytest.mark.slow
@pytest.mark.parametrize("nu", POISSONS)
def test_relaxed_energy_is_the_minimum_over_psd_wrinkling_strains(nu):
    """W_rel equals a numerical minimisation of the StVK energy over every PSD wrinkling strain P."""
    rng = np.random.default_rng(1)
    D = isotropic_matrix(2.0, nu)
    E = _random_strains(rng, 30)
    W = tf.relaxed_energy(E, D)
    states = tf.tension_state(E, D)
    assert set(states.tolist()) == {tf.TAUT, tf.WRINKLED, tf.SLACK}, "the sample must visit every state"
    for e, w in zip(E, W):
        scale = np.abs(D).max() * float(e @ e)
        assert abs(w - _brute_energy(e, D)) <= BRUTE_RTOL * scale


@pytest.mark.parametrize("nu", POISSONS)
def test_elastic_strain_is_feasible_and_gives_the_energy(nu):
    """E_el - E is PSD, S_rel = D E_el is PSD (no compression), S_rel . (E_el - E) = 0 (complementarity)."""
    rng = np.random.default_rng(2)
    D = isotropic_matrix(3.0, nu)
    E = _random_strains(rng, 200)
    E_el, state = tf.elastic_strain(E, D)
    S = tf.relaxed_stress(E, D)
    P = E_el - E
    for v, shear in ((P, 0.5), (S, 1.0)):  # Voigt strains carry 2 E12, stresses S12
        tensors = np.stack([np.stack([v[:, 0], shear * v[:, 2]], 1), np.stack([shear * v[:, 2], v[:, 1]], 1)], 1)
        assert np.linalg.eigvalsh(tensors).min() >= -1e-12 * np.abs(E).max()
    assert np.abs(np.einsum("mi,mi->m", S, P)).max() <= ROUNDOFF_RTOL * 10 * np.abs(D).max() * np.abs(E).max() ** 2
    assert_close(S, np.einsum("ij,mj->mi", D, E_el), ROUNDOFF_RTOL, "S = D E_el")
    assert_close(tf.relaxed_energy(E, D), 0.5 * np.einsum("mi,mi->m", S, E_el), ROUNDOFF_RTOL, "W = E_el.S/2")
    assert np.all(tf.relaxed_energy(E[state == tf.SLACK], D) == 0.0)


@pytest.mark.parametrize("nu", POISSONS)
def test_stress_is_the_gradient_of_the_energy(nu):
    """S_rel = dW_rel/dE (Voigt, engineering shear), by central differences, in every state."""
    rng = np.random.default_rng(3)
    D = isotropic_matrix(1.5, nu)
    E = _random_strains(rng, 100)
    E = E[_off_boundaries(E, D)]
    fd = np.zeros_like(E)
    for i in range(3):
        h = np.zeros(3)
        h[i] = FD_STEP
        fd[:, i] = (tf.relaxed_energy(E + h, D) - tf.relaxed_energy(E - h, D)) / (2 * FD_STEP)
    assert_close(tf.relaxed_stress(E, D), fd, FD_RTOL, "stress vs FD of energy")


@pytest.mark.parametrize("nu", POISSONS)
def test_tangent_is_the_derivative_of_the_stress(nu):
    """relaxed_tangent = dS_rel/dE by central differences, eigenvector-rotation term included, symmetric."""
    rng = np.random.default_rng(4)
    D = isotropic_matrix(1.5, nu)
    E = _random_strains(rng, 100)
    E = E[_off_boundaries(E, D)]
    C = tf.relaxed_tangent(E, D)
    fd = np.zeros_like(C)
    for j in range(3):
        h = np.zeros(3)
        h[j] = FD_STEP
        fd[:, :, j] = (tf.relaxed_stress(E + h, D) - tf.relaxed_stress(E - h, D)) / (2 * FD_STEP)
    wrinkled = tf.tension_state(E, D) == tf.WRINKLED
    assert wrinkled.sum() > 10
    assert_close(C, fd, FD_RTOL, "tangent vs FD of stress")
    assert_close(C, np.swapaxes(C, 1, 2), ROUNDOFF_RTOL, "symmetric")
    assert np.linalg.eigvalsh(C).min() >= -ROUNDOFF_RTOL * np.abs(D).max(), "convex: PSD tangent"
    # the rotation term matters: without it the wrinkled tangent is wrong
    e1, e2, cos2, sin2 = tf.principal_strains(E[wrinkled])
    vm = np.stack([-sin2, sin2, cos2], axis=1)
    young = D[0, 0] * (1 - nu**2)
    rotation = young * (e1 / (2 * (e1 - e2)))[:, None, None] * np.einsum("mi,mj->mij", vm, vm)
    assert np.abs(C[wrinkled] - rotation - fd[wrinkled]).max() > 1e-3 * np.abs(D).max()


@pytest.mark.parametrize("nu", POISSONS)
def test_relaxed_energy_is_convex_along_random_lines(nu):
    """W_rel(a + t (b - a)) lies below the chord, sampled on random lines, and W_rel <= plain StVK."""
    rng = np.random.default_rng(5)
    D = isotropic_matrix(1.0, nu)
    t = np.linspace(0.0, 1.0, 21)
    for _ in range(50):
        a, b = rng.normal(size=3), rng.normal(size=3)
        line = a + t[:, None] * (b - a)
        w = tf.relaxed_energy(line, D)
        chord = (1 - t) * w[0] + t * w[-1]
        assert np.all(w <= chord + 1e-12)
        assert np.all(w <= 0.5 * np.einsum("mi,ij,mj->m", line, D, line) + 1e-12)


@pytest.mark.parametrize("nu", (-0.5, 0.3))
def test_residual_stiffness_blends_and_stays_consistent(nu):
    """residual=r keeps a fraction r of the removed energy: W_r = (1 - r) W_rel + r W_StVK, S and C its derivatives."""
    rng = np.random.default_rng(9)
    D, r = isotropic_matrix(2.0, nu), 0.1
    E = _random_strains(rng, 100)
    E = E[_off_boundaries(E, D)]
    plain = 0.5 * np.einsum("mi,ij,mj->m", E, D, E)
    W = tf.relaxed_energy(E, D, residual=r)
    assert_close(W, (1 - r) * tf.relaxed_energy(E, D) + r * plain, ROUNDOFF_RTOL, "blend")
    S, C = tf.relaxed_stress(E, D, residual=r), tf.relaxed_tangent(E, D, residual=r)
    fd_s, fd_c = np.zeros_like(S), np.zeros_like(C)
    for i in range(3):
        h = np.zeros(3)
        h[i] = FD_STEP
        fd_s[:, i] = (tf.relaxed_energy(E + h, D, residual=r) - tf.relaxed_energy(E - h, D, residual=r)) / (2 * FD_STEP)
        fd_c[:, :, i] = (tf.relaxed_stress(E + h, D, residual=r) - tf.relaxed_stress(E - h, D, residual=r)) / (
            2 * FD_STEP
        )
    assert_close(S, fd_s, FD_RTOL, "stress")
    assert_close(C, fd_c, FD_RTOL, "tangent")
    assert np.linalg.eigvalsh(C).min() >= 0.99 * r * np.linalg.eigvalsh(D).min(), "positive definite"
    for bad in (-0.1, 1.0, np.nan, "0.1", True):
        with pytest.raises(ValueError, match="residual"):
            tf.relaxed_stress(E, D, residual=bad)


@pytest.mark.parametrize("nu", POISSONS)
def test_taut_strains_are_plain_stvk(nu):
    """Where StVK's principal stresses are both >= 0 the relaxation changes nothing: W, S and C are StVK's."""
    rng = np.random.default_rng(6)
    D = isotropic_matrix(5.0, nu)
    E = _random_strains(rng, 2000, scale=1e-3)
    S_plain = np.einsum("ij,mj->mi", D, E)
    tensors = np.stack([np.stack([S_plain[:, 0], S_plain[:, 2]], 1), np.stack([S_plain[:, 2], S_plain[:, 1]], 1)], 1)
    taut = np.linalg.eigvalsh(tensors).min(axis=1) > 0.0
    assert taut.sum() > 20
    E = E[taut]
    assert np.all(tf.tension_state(E, D) == tf.TAUT)
    assert_close(tf.relaxed_energy(E, D), 0.5 * np.einsum("mi,ij,mj->m", E, D, E), ROUNDOFF_RTOL, "energy")
    assert_close(tf.relaxed_stress(E, D), S_plain[taut], ROUNDOFF_RTOL, "stress")
    assert_close(tf.relaxed_tangent(E, D), np.broadcast_to(D, (len(E), 3, 3)), ROUNDOFF_RTOL, "tangent")


def test_closed_form_states():
    """Rest is taut, equal compression slack, pure shear wrinkled with uniaxial tension E gamma / 2 at 45 degrees."""
    young, nu, gamma = 7.0, 0.3, 0.02
    D = isotropic_matrix(young, nu)
    E = np.array([[0.0, 0.0, 0.0], [-0.1, -0.1, 0.0], [0.0, 0.0, gamma], [1e-3, -nu * 1e-3, 0.0], [1e-3, -1e-3, 0.0]])
    assert tf.tension_state(E, D).tolist() == [tf.TAUT, tf.SLACK, tf.WRINKLED, tf.TAUT, tf.WRINKLED]
    S = tf.relaxed_stress(E, D)
    sigma1 = young * gamma / 2  # principal strain gamma / 2 along 45 degrees, uniaxial stress
    assert_close(S[2], sigma1 * np.array([0.5, 0.5, 0.5]), ROUNDOFF_RTOL, "pure shear")
    assert S[2, 2] == pytest.approx(young * gamma / 4, rel=ROUNDOFF_RTOL)  # Wagner: tau = E gamma / 4
    assert_close(S[4], np.array([young * 1e-3, 0.0, 0.0]), ROUNDOFF_RTOL, "uniaxial tension along x")
    assert tf.relaxed_energy(E, D)[1] == 0.0


def test_state_counts_and_names():
    """state_counts counts per named state and refuses values that are no state."""
    assert tf.state_counts(np.array([0, 1, 1, 2, 2, 2], dtype=np.int8)) == {"taut": 1, "wrinkled": 2, "slack": 3}
    assert tf.STATE_NAMES[tf.WRINKLED] == "wrinkled"
    with pytest.raises(ValueError, match="state"):
        tf.state_counts(np.array([0, 3]))
    with pytest.raises(ValueError, match="state"):
        tf.state_counts(np.array([0.0, 1.0]))


def test_anisotropic_and_malformed_input_refused():
    """An anisotropic D is refused with the reason; strains of the wrong shape or not finite too."""
    ortho = Material.orthotropic(2000.0, 700.0, 300.0, 0.25, angle=0.4).D
    E = np.zeros((2, 3))
    for fn in (tf.elastic_strain, tf.relaxed_stress, tf.relaxed_tangent, tf.relaxed_energy, tf.tension_state):
        with pytest.raises(ValueError, match="not an isotropic"):
            fn(E, ortho)
    D = isotropic_matrix(1.0, 0.3)
    with pytest.raises(ValueError, match="E must have shape"):
        tf.relaxed_stress(np.zeros(3), D)
    with pytest.raises(ValueError, match="not finite"):
        tf.relaxed_stress(np.array([[np.nan, 0.0, 0.0]]), D)
    with pytest.raises(ValueError, match="D must have shape"):
        tf.relaxed_stress(E, np.broadcast_to(D, (3, 3, 3)))


def test_per_triangle_matrices_and_rotation_invariance():
    """A (m, 3, 3) stack of D is taken per strain, and W_rel is unchanged by rotating the strain (isotropy)."""
    rng = np.random.default_rng(7)
    E = _random_strains(rng, 50)
    Ds = np.stack([isotropic_matrix(1.0 + i, 0.1 + 0.005 * i) for i in range(50)])
    per = tf.relaxed_energy(E, Ds)
    one = np.array([tf.relaxed_energy(E[i : i + 1], Ds[i])[0] for i in range(50)])
    assert_close(per, one, ROUNDOFF_RTOL, "per-triangle D")
    from msmtn_mj.material import voigt_rotation

    T = voigt_rotation(0.7)
    assert_close(tf.relaxed_energy(E @ T.T, Ds), per, 1e-11, "rotated strains")


# ---------------------------------------------------------------------------------------------------------------
# The tension-field StVK FEM


def _jittered(seed=0, n=4):
    rng = np.random.default_rng(seed)
    mesh = Mesh.grid(1.0, 1.0, n, n, diagonal="unionjack")
    v = mesh.vertices.copy()
    v[:, :2] += 0.04 * rng.uniform(-1, 1, (len(v), 2))
    v[:, 2] += 0.02 * rng.uniform(-1, 1, len(v))  # a slightly curved membrane: every triangle in its own plane
    return Mesh(v, mesh.triangles)


def _deformed(mesh, seed):
    """Stretched along x, squeezed along y, jiggled: taut, wrinkled and slack triangles at once."""
    rng = np.random.default_rng(seed)
    x = mesh.vertices * np.array([1.08, 0.9, 1.0])
    return x + 0.03 * rng.normal(size=x.shape)


TF_MATERIAL = Material(1000.0, 0.3, 0.01, 1.0, tension_field=True)


def test_fem_forces_are_minus_the_gradient_of_the_relaxed_energy():
    """StVKFem with tension_field: forces = -dW/dx by central differences, over triangles in all three states."""
    mesh = _jittered()
    fem = StVKFem(mesh, TF_MATERIAL)
    x = _deformed(mesh, 0)
    assert set(fem.tension_state(x).tolist()) == {tf.TAUT, tf.WRINKLED, tf.SLACK}
    f = fem.forces(x)
    fd = np.zeros_like(x)
    for v in range(len(x)):
        for c in range(3):
            xp, xm = x.copy(), x.copy()
            xp[v, c] += FD_STEP
            xm[v, c] -= FD_STEP
            fd[v, c] = -(fem.energy(xp) - fem.energy(xm)) / (2 * FD_STEP)
    assert_close(f, fd, FD_RTOL, "forces vs -FD of energy")


def test_fem_tangent_is_the_jacobian_of_the_forces():
    """StVKFem with tension_field: tangent = -d forces/dx by central differences (material + relaxed geometric)."""
    mesh = _jittered(1)
    fem = StVKFem(mesh, TF_MATERIAL)
    x = _deformed(mesh, 1)
    assert set(fem.tension_state(x).tolist()) == {tf.TAUT, tf.WRINKLED, tf.SLACK}
    K = fem.tangent(x).toarray()
    fd = -fd_jacobian(fem.forces, x, FD_STEP)
    assert_close(K, fd, FD_RTOL, "tangent vs FD of forces")


def test_fem_in_tension_is_plain_stvk_and_slack_carries_nothing():
    """Equibiaxial stretch: tension-field FEM = plain FEM; uniform shrink: zero energy, forces and tangent."""
    mesh = _jittered(2)
    plain, relaxed = StVKFem(mesh, Material(1000.0, 0.3, 0.01)), StVKFem(mesh, TF_MATERIAL)
    stretched = 1.05 * mesh.vertices
    assert np.all(relaxed.tension_state(stretched) == tf.TAUT)
    assert relaxed.energy(stretched) == pytest.approx(plain.energy(stretched), rel=ROUNDOFF_RTOL)
    assert_close(relaxed.forces(stretched), plain.forces(stretched), ROUNDOFF_RTOL, "forces")
    assert_close(relaxed.tangent(stretched).toarray(), plain.tangent(stretched).toarray(), ROUNDOFF_RTOL, "tangent")
    assert_close(relaxed.tangent(mesh.vertices).toarray(), LinearFem(mesh, Material(1000.0, 0.3, 0.01)).tangent(
        mesh.vertices).toarray(), 1e-10, "at rest: the linear CST")  # fmt: skip
    shrunk = 0.95 * mesh.vertices
    assert np.all(relaxed.tension_state(shrunk) == tf.SLACK)
    assert plain.energy(shrunk) > 0.0
    assert relaxed.energy(shrunk) == 0.0
    assert np.all(relaxed.forces(shrunk) == 0.0)
    assert relaxed.tangent(shrunk).count_nonzero() == 0


def test_fem_tension_directions_and_state_without_the_option():
    """tension_directions is n1 in the rest frame (x for a strip stretched along x); the plain model reports states."""
    mesh = Mesh.grid(2.0, 1.0, 4, 2)
    plain = StVKFem(mesh, Material(1000.0, 0.3, 0.01))
    x = mesh.vertices * np.array([1.1, 1.0, 1.0])  # stretched along x, no Poisson contraction: taut
    n = plain.tension_directions(x)
    assert_close(np.abs(n), np.broadcast_to([1.0, 0.0, 0.0], n.shape), 1e-12, "n1 along x")
    assert np.all(plain.tension_state(x) == tf.TAUT)
    assert np.all(plain.tension_state(mesh.vertices * np.array([1.1, 0.9, 1.0])) == tf.WRINKLED)
    with pytest.raises(ValueError, match="not an isotropic"):
        StVKFem(mesh, Material.orthotropic(2000.0, 700.0, 300.0, 0.25)).tension_state(x)


def test_linear_fem_refuses_a_tension_field_material():
    """LinearFem cannot honour the relaxation and says so."""
    with pytest.raises(ValueError, match="tension_field"):
        LinearFem(Mesh.grid(1.0, 1.0, 2, 2), TF_MATERIAL)
    with pytest.raises(ValueError, match="tension_field"):
        solve_static(Mesh.grid(1.0, 1.0, 2, 2), TF_MATERIAL, fixed=[0], model="fem-linear")


def test_fem_residual_stiffness_is_consistent_and_needs_the_option():
    """residual_stiffness: forces and tangent stay derivatives of the energy; refused without tension_field."""
    mesh = _jittered(3, n=3)
    fem = StVKFem(mesh, TF_MATERIAL, residual_stiffness=0.05)
    x = _deformed(mesh, 3)
    K = fem.tangent(x).toarray()
    fd = -fd_jacobian(fem.forces, x, FD_STEP)
    assert_close(K, fd, FD_RTOL, "tangent vs FD of forces")
    shrunk = 0.95 * mesh.vertices  # slack: only the residual StVK energy is left
    plain = StVKFem(mesh, Material(1000.0, 0.3, 0.01))
    assert fem.energy(shrunk) == pytest.approx(0.05 * plain.energy(shrunk), rel=ROUNDOFF_RTOL)
    with pytest.raises(ValueError, match="residual_stiffness needs"):
        StVKFem(mesh, Material(1000.0, 0.3, 0.01), residual_stiffness=1e-3)
    with pytest.raises(ValueError, match="residual_stiffness"):
        StVKFem(mesh, TF_MATERIAL, residual_stiffness=1.5)


# ---------------------------------------------------------------------------------------------------------------
# Validation: the sheared rectangular membrane (Wagner's complete diagonal tension)

#: Sheet: long edges (y = +-H/2) clamped, the top one displaced by gamma H along x, short edges free.
SHEAR_L, SHEAR_H, SHEAR_CELLS = 4.0, 1.0, (24, 6)
SHEAR_GAMMA = 0.01
#: Triangles and edge nodes farther than this from the free short edges count as interior: in tension-field
#: theory the rays at 45 degrees through points within H of a free edge end on that edge, so its disturbance reaches
#: about one height in; 1.5 H leaves a margin for the plain sheet's shear-lag decay too.
SHEAR_MARGIN = 1.5
#: The interior shear force against the first-order E t gamma / 4 (and G t gamma for the plain sheet): the exact
#: finite-strain simple shear of an endless strip is 1.5 % above E t gamma / 4 at gamma = 0.01 (Green-strain terms,
#: O(gamma)), and at L/H = 4 the free ends still pull the interior edge force down by ~1 % (it is 1.3 % above at
#: L/H = 8); measured +0.2 % here, +0.2 % on the doubly refined mesh. 3 % covers both effects, not their cancellation.
SHEAR_RTOL = 0.03
#: Interior shear force on the doubly refined mesh against the coarse one: mesh convergence of an interior that is
#: nearly homogeneous, plus the O(1e-3) of the residual stiffness the fine solve uses (measured 0.05 %).
SHEAR_REFINE_RTOL = 0.005
#: The interior wrinkle angle: 45 degrees to first order; at finite strain n1 turns by atan(gamma/2)/2 = 0.14
#: degrees, and the interior triangles next to the disturbed zones by up to ~1 degree in this mesh; 2 degrees.
SHEAR_ANGLE_TOL = 2.0


def _sheared_sheet(tension, cells=SHEAR_CELLS, residual=0.0):
    """Solve the sheared sheet; returns (mesh, model, x, interior triangles, interior top nodes)."""
    mesh = Mesh.grid(SHEAR_L, SHEAR_H, *cells, diagonal="unionjack")
    X = mesh.vertices
    bottom = np.flatnonzero(np.isclose(X[:, 1], -SHEAR_H / 2))
    top = np.flatnonzero(np.isclose(X[:, 1], SHEAR_H / 2))
    material = Material(1000.0, 0.3, 0.01, 1.0, tension_field=tension)
    model = StVKFem(mesh, material, residual_stiffness=residual)
    moved = {int(v): X[v] + np.array([SHEAR_GAMMA * SHEAR_H, 0.0, 0.0]) for v in top}
    u = solve_static(mesh, material, fixed=bottom, prescribed=moved, model=model, steps=1)
    reach = SHEAR_L / 2 - SHEAR_MARGIN * SHEAR_H
    interior = np.abs(X[mesh.triangles].mean(axis=1)[:, 0]) < reach
    return mesh, model, X + u, interior, top[np.abs(X[top, 0]) < reach]


def _shear_force_per_length(mesh, model, x, nodes):
    """Tangential force the sheet exerts on the moving edge's ``nodes``, per unit length of the edge they cover."""
    spacing = float(np.diff(np.sort(mesh.vertices[nodes, 0])).mean())
    return -model.forces(x)[nodes, 0].sum() / (len(nodes) * spacing)


def test_sheared_membrane_is_a_complete_diagonal_tension_field():
    """Wagner's sheared panel: interior triangles WRINKLED, tension at 45 degrees, shear force E t gamma / 4.

    A sheet clamped on its long edges, one of them displaced parallel to itself by ``gamma H``, cannot carry the
    diagonal compression of simple shear: it wrinkles and carries uniaxial tension ``sigma_t`` along the other
    diagonal (Wagner's complete diagonal tension, as presented in T. H. G. Megson, *Aircraft Structures for
    Engineering Students*, section "Complete diagonal tension": ``sigma_t = 2 tau / sin 2 alpha``; experiments and
    simulations of the sheared rectangular membrane, whose central-region wrinkles run at 45 degrees: Y. W. Wong and
    S. Pellegrino, "Wrinkled membranes, parts I and III", J. Mech. Mater. Struct. 1(1), 2006). Simple shear stretches
    the 45-degree diagonal by ``gamma / 2``; uniaxially, ``sigma_t = E gamma / 2`` and with ``alpha = 45``
    degrees ``tau = sigma_t / 2 = E gamma / 4``, against ``G gamma = E gamma / (2 (1 + nu))`` for the same sheet
    held flat (which the plain in-plane StVK solve is: nothing perturbs it out of plane, so it compresses in-plane
    instead of buckling).
    """
    young, nu, t = 1000.0, 0.3, 0.01
    mesh, model, x, interior, nodes = _sheared_sheet(True)
    state = model.tension_state(x)
    assert np.all(state[interior] == tf.WRINKLED)
    n = model.tension_directions(x)[interior]
    angle = np.degrees(np.arctan2(n[:, 1], n[:, 0])) % 180.0
    assert np.abs(angle - 45.0).max() < SHEAR_ANGLE_TOL
    tau = _shear_force_per_length(mesh, model, x, nodes)
    assert tau == pytest.approx(young * t * SHEAR_GAMMA / 4, rel=SHEAR_RTOL)
    # the plain sheet, solved flat, carries the elastic shear G gamma: stiffer by 2 (1 + nu)
    mesh, plain, xp, _, nodes = _sheared_sheet(False)
    assert np.all(xp[:, 2] == 0.0), "the plain solve stays flat"
    tau_plain = _shear_force_per_length(mesh, plain, xp, nodes)
    assert tau_plain == pytest.approx(young / (2 * (1 + nu)) * t * SHEAR_GAMMA, rel=SHEAR_RTOL)
    assert tau / tau_plain == pytest.approx((1 + nu) / 2, rel=SHEAR_RTOL)
    # the plain sheet carries the diagonal compression -G gamma; its states say where it would wrinkle
    s = plain.stress(xp)[interior]
    least = 0.5 * (s[:, 0] + s[:, 1]) - np.hypot(0.5 * (s[:, 0] - s[:, 1]), s[:, 2])
    assert least.mean() == pytest.approx(-young / (2 * (1 + nu)) * SHEAR_GAMMA, rel=SHEAR_RTOL)
    assert np.all(plain.tension_state(xp)[interior] == tf.WRINKLED)


# ---------------------------------------------------------------------------------------------------------------
# Displacement control in solve_static (``prescribed``), which the validation case needs

#: Newton's converged residual (tol 1e-10 of the reference force) on positions of O(1).
PATCH_RTOL = 1e-8


@pytest.mark.parametrize("model", ["fem", "fem-linear"])
def test_prescribed_affine_boundary_gives_the_affine_interior(model):
    """Patch test: the whole boundary moved by an affine map moves a CST mesh's interior by the same map."""
    rng = np.random.default_rng(8)
    mesh = Mesh.grid(1.0, 1.0, 4, 4, diagonal="unionjack")
    v = mesh.vertices.copy()
    interior = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices())
    v[interior, :2] += 0.05 * rng.uniform(-1, 1, (len(interior), 2))
    mesh = Mesh(v, mesh.triangles)
    A = np.array([[1.04, 0.03, 0.0], [-0.02, 0.97, 0.0], [0.0, 0.0, 1.0]])
    target = mesh.vertices @ A.T + np.array([0.1, -0.2, 0.0])
    moved = {int(k): target[k] for k in mesh.boundary_vertices()}
    u = solve_static(mesh, Material(1000.0, 0.3, 0.01), fixed=None, prescribed=moved, model=model, tol=1e-10)
    assert_close(mesh.vertices + u, target, PATCH_RTOL, f"{model}: affine patch")


def test_prescribed_with_fixed_and_without_free_dofs():
    """Prescribed vertices end exactly at their positions, beside fixed ones; with no free dof nothing is solved."""
    mesh = Mesh.grid(2.0, 1.0, 4, 2)
    X = mesh.vertices
    left, right = np.flatnonzero(np.isclose(X[:, 0], -1.0)), np.flatnonzero(np.isclose(X[:, 0], 1.0))
    moved = {int(k): X[k] + [0.02, 0.0, 0.0] for k in right}
    u = solve_static(mesh, Material(1000.0, 0.3, 0.01), fixed=left, prescribed=moved, model="fem")
    assert np.all(u[left] == 0.0)
    assert_close(u[right], np.broadcast_to([0.02, 0.0, 0.0], (len(right), 3)), 1e-15, "prescribed")
    assert np.all(u[np.setdiff1d(np.arange(len(X)), np.r_[left, right]), 0] > 0.0)  # pulled along
    everything = {int(k): X[k] * 1.01 for k in range(len(X))}
    u_all = solve_static(mesh, Material(1000.0, 0.3, 0.01), fixed=None, prescribed=everything, model="fem")
    assert_close(u_all, 0.01 * X, 1e-15, "no free dofs")


def test_prescribed_bad_input_refused():
    """The prescribed argument must map integer vertices to finite 3-vectors, disjoint from fixed."""
    mesh, mat = Mesh.grid(1.0, 1.0, 2, 2), Material(1000.0, 0.3, 0.01)
    for bad, match in (
        ([(0, [0.0, 0.0, 0.0])], "dict"),
        ({0.0: [0.0, 0.0, 0.0]}, "prescribed"),
        ({99: [0.0, 0.0, 0.0]}, "prescribed"),
        ({0: [0.0, 0.0]}, r"prescribed\[0\]"),
        ({0: [np.nan, 0.0, 0.0]}, r"prescribed\[0\]"),
        ({1: [0.0, 0.0, 0.0]}, "both fixed"),
    ):
        with pytest.raises(ValueError, match=match):
            solve_static(mesh, mat, fixed=[1], prescribed=bad)


def test_sheared_membrane_interior_force_is_mesh_converged():
    """The interior shear force of the tension field is the same on a doubly refined mesh (solved with r = 1e-3).

    The exact relaxation has zero-stiffness modes in the slack corners and along the wrinkles, which stall Newton on
    fine meshes (on 32 x 8 cells it crawls at 1e-5 residuals); a residual stiffness of 1e-3 removes them.
    """
    coarse = _shear_force_per_length(*_take(_sheared_sheet(True)))
    mesh, model, x, interior, nodes = _sheared_sheet(True, cells=(48, 12), residual=1e-3)
    assert np.all(model.tension_state(x)[interior] == tf.WRINKLED)
    assert _shear_force_per_length(mesh, model, x, nodes) == pytest.approx(coarse, rel=SHEAR_REFINE_RTOL)


def _take(solved):
    mesh, model, x, _, nodes = solved
    return mesh, model, x, nodes
