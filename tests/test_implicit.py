"""Tests for implicit.py."""

import numpy as np
import pytest

from msmtn_mj import Material, Mesh, SpringModel, solve_static
from msmtn_mj.runtime.python.implicit import ImplicitStep, simulate
from msmtn_mj.scene.spec import lumped_masses


def _square():
    mesh = Mesh.grid(1.0, 1.0, 6, 6, diagonal="flexcomp")
    mat = Material(80000.0, 0.4, 0.001, 10.0 / 0.001 * 0.001)  # total mass 0.01
    fixed = mesh.boundary_vertices()
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    return mesh, mat, fixed, free


def _loaded_square():
    """The square under its centre point load, with its static msmtn solution."""
    mesh, mat, fixed, free = _square()
    sm = SpringModel(mesh, mat, "msmtn")
    f_ext = np.zeros((mesh.n_vertices, 3))
    centre = mesh.vertex_nearest((0, 0))
    f_ext[centre, 2] = 0.1
    u_static = solve_static(mesh, mat, fixed=fixed, loads=f_ext, model="msmtn")
    return mesh, free, sm, lumped_masses(mesh, mat), f_ext, centre, u_static


def _explicit_limit(model, masses, free, x):
    """2 / omega_max of the mass-scaled tangent, computed densely (an independent reference)."""
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = model.tangent(x).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(masses[free], 3)
    omega2 = np.linalg.eigvalsh(k / np.sqrt(np.outer(m, m))).max()
    return 2.0 / np.sqrt(omega2)


@pytest.mark.slow
def test_implicit_is_stable_far_beyond_the_explicit_limit_and_returns_to_the_static_solution():
    """At 10x the explicit Euler limit the implicit step stays bounded and settles on solve_static's answer."""
    mesh, free, sm, masses, f_ext, centre, u_static = _loaded_square()
    # the explicit limit at the loaded (stretched) state: stiffer than at rest
    h = 10.0 * _explicit_limit(sm, masses, free, mesh.vertices + u_static)
    step = ImplicitStep(sm, masses, free, alpha=20.0)
    rng = np.random.default_rng(0)
    x0 = mesh.vertices + u_static
    x0[free] += 2e-3 * rng.standard_normal((len(free), 3))
    x, v = simulate(
        lambda x, v, h: step.effective_forces(x, v, h, f_ext), x0, np.zeros_like(x0), masses, free, h, 300, f_ext
    )
    assert np.all(np.isfinite(x))
    w = x[centre, 2] - mesh.vertices[centre, 2]
    assert abs(w / u_static[centre, 2] - 1.0) < 1e-3
    assert np.abs(v).max() < 1e-3


@pytest.mark.slow
def test_implicit_from_flat_reaches_the_static_solution_at_three_times_the_limit():
    """Loaded from flat at 3x the explicit limit (about MuJoCo's 2 ms here) the implicit run settles correctly."""
    mesh, free, sm, masses, f_ext, centre, u_static = _loaded_square()
    h = 3.0 * _explicit_limit(sm, masses, free, mesh.vertices + u_static)
    step = ImplicitStep(sm, masses, free, alpha=20.0)
    # the load is not told to the step: the other forces are estimated from the previous step (lagged)
    x, _ = simulate(
        step.effective_forces, mesh.vertices.copy(), np.zeros_like(mesh.vertices), masses, free, h, 250, f_ext
    )
    assert abs((x[centre, 2] - mesh.vertices[centre, 2]) / u_static[centre, 2] - 1.0) < 1e-3


def test_explicit_diverges_at_a_few_times_its_limit():
    """The same state with explicit forces at 3x the limit blows up: the implicit option is what buys the step."""
    mesh, mat, fixed, free = _square()
    sm = SpringModel(mesh, mat, "msmtn")
    masses = lumped_masses(mesh, mat)
    h = 3.0 * _explicit_limit(sm, masses, free, mesh.vertices)
    rng = np.random.default_rng(0)
    x0 = mesh.vertices.copy()
    x0[free] += 1e-4 * rng.standard_normal((len(free), 3))
    try:
        x, _ = simulate(lambda x, v, h: sm.forces(x), x0, np.zeros_like(x0), masses, free, h, 200)
    except RuntimeError:  # the blow-up collapsed a triangle so far that the exact slave cannot be placed
        return
    assert not np.all(np.isfinite(x)) or np.abs(x - mesh.vertices).max() > 1.0


def test_implicit_matches_explicit_at_small_timesteps():
    """At a tenth of the explicit limit the two trajectories agree to first order in h."""
    mesh, mat, fixed, free = _square()
    sm = SpringModel(mesh, mat, "msmtn")
    masses = lumped_masses(mesh, mat)
    h0 = _explicit_limit(sm, masses, free, mesh.vertices)
    x0 = mesh.vertices.copy()
    # the lowest in-plane mode shape, roughly: backward Euler damps the highest modes by design
    x0[:, 0] += 1e-4 * np.sin(np.pi * (x0[:, 0] + 0.5)) * np.sin(np.pi * (x0[:, 1] + 0.5))
    t_end = 20 * h0
    errors = []
    for frac in (0.2, 0.1):
        h = frac * h0
        n = int(round(t_end / h))
        xe, _ = simulate(lambda x, v, h: sm.forces(x), x0, np.zeros_like(x0), masses, free, h, n)
        xi, _ = simulate(ImplicitStep(sm, masses, free).effective_forces, x0, np.zeros_like(x0), masses, free, h, n)
        errors.append(np.abs(xe - xi).max() / 1e-4)
    assert errors[0] < 0.3
    assert 1.5 < errors[0] / errors[1] < 2.6  # first order: halving h halves the gap
