"""Tests for stability.py, stability_table.py and divergence.py."""

import json
import math
import warnings

import mujoco
import numpy as np
import pytest
import scipy.linalg

from msmtn_mj.app import cli, stability_table
from msmtn_mj.app.stability_table import Extreme, StabilityProbe
from msmtn_mj.bench import settings as bench_settings
from msmtn_mj.damping import Damping
from msmtn_mj.elastic.fem import StVKFem
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import stability
from msmtn_mj.runtime.divergence import (
    DivergenceError,
    DivergenceGuard,
    InvertedTriangleWarning,
    energy_scale,
    triangle_health,
)
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.runtime.stability import (
    UnstableTimestepWarning,
    check_timestep,
    stable_timestep,
    stable_timestep_for_model,
    timestep_limit,
)
from msmtn_mj.scene.spec import add_membrane, lumped_masses

_EIGEN_RTOL = 1e-9  # dense eigvalsh of the same matrix, round-off only
_EIGSH_RTOL = 1e-6  # Lanczos Ritz value plus residual against the dense value (EIGSH_TOL is 1e-8)
_BOUND_SLACK = 1e-12  # a bound may equal the eigenvalue (one element): round-off below it
_LIMIT_RTOL = 1e-9  # closed-form limits against bisection on the amplification factor
_DRIFT_RTOL = 1e-3  # mean energy, last vs first 10 % of 10^4 steps (each mean spans ~15 slowest periods)
_NONLINEAR_SLACK = 0.01  # energy band beyond the linear theory: displacement 2e-3 of the edge length
_STEPS = 250  # MuJoCo runs of the conservativeness tests (top-mode periods: ~80 at 0.9 of the limit)
_CATCH_STEPS = 3  # the guard raises within this many steps of the energy growing tenfold

MATERIAL = Material(1e4, 0.3, 1e-3, 1000.0)
_CASES = {case.name: case for case in stability_table.extremes()}


def _dense_omega(mesh, material, model, fixed, x=None, masses=None):
    """Reference: ``sqrt`` of the top generalized eigenvalue of ``(K_ff, M_ff)``, dense."""
    elastic = StVKFem(mesh, material) if model == "fem" else stability._resolve_elastic(model, mesh, material)[0]
    x = mesh.vertices if x is None else x
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = elastic.tangent(x).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(lumped_masses(mesh, material) if masses is None else masses, 3)[dofs]
    return math.sqrt(scipy.linalg.eigh(0.5 * (k + k.T), np.diag(m), eigvals_only=True)[-1])


def _jittered(n=4, amount=0.2, seed=0):
    base = Mesh.grid(1.0, 1.0, n, n)
    v = base.vertices.copy()
    inner = np.setdiff1d(np.arange(base.n_vertices), base.boundary_vertices())
    v[inner, :2] += amount / n * np.random.default_rng(seed).uniform(-1, 1, (len(inner), 2))
    return Mesh(v, base.triangles)


# --- estimate -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["msmtn", "msmtn-linear", "vangelder", "lloyd", "fem", "mujoco-flex"])
@pytest.mark.parametrize("mesh_name", ["grid", "jittered", "sliver"])
def test_estimate_is_the_eigenvalue_and_the_bound_is_above(model, mesh_name):
    """omega_eigen equals the dense generalized eigenvalue; the rigorous bound is never below it."""
    mesh = {"grid": Mesh.grid(1.0, 1.0, 3, 3), "jittered": _jittered(), "sliver": stability_table.squashed_grid(2.0)}[
        mesh_name
    ]
    fixed = mesh.boundary_vertices()
    ref = _dense_omega(mesh, MATERIAL, "fem" if model == "mujoco-flex" else model, fixed)
    est = stable_timestep(mesh, MATERIAL, model=model, fixed=fixed)
    assert est.method == "dense"
    assert est.omega_eigen == pytest.approx(ref, rel=_EIGEN_RTOL)
    assert est.omega_max == pytest.approx(ref, rel=_EIGEN_RTOL)
    assert est.omega_bound >= ref * (1.0 - _BOUND_SLACK)
    assert est.dt_limit == pytest.approx(2.0 / ref, rel=_EIGEN_RTOL)
    assert est.dt_bound <= est.dt_limit * (1.0 + _BOUND_SLACK)
    bound = stable_timestep(mesh, MATERIAL, model=model, fixed=fixed, method="bound")
    assert bound.omega_max == bound.omega_bound == pytest.approx(est.omega_bound, rel=_EIGEN_RTOL)
    assert bound.method in ("element-bound", "gershgorin-bound") and math.isnan(bound.omega_eigen)


@pytest.mark.parametrize("seed", range(4))
def test_bound_holds_at_strained_states_and_for_unknown_models(seed):
    """At random strained states (indefinite tangents included) both bounds stay above the eigenvalue."""
    rng = np.random.default_rng(seed)
    mesh = _jittered(3, 0.3, seed)
    material = Material(10 ** rng.uniform(0, 9), rng.uniform(-0.9, 0.49), 1e-3, 10 ** rng.uniform(1, 4))
    x = mesh.vertices + 0.05 / 3 * rng.standard_normal(mesh.vertices.shape)
    fixed = mesh.boundary_vertices()
    for model in ("msmtn", "msmtn-linear", "lloyd", "fem"):
        ref = _dense_omega(mesh, material, model, fixed, x)
        est = stable_timestep(mesh, material, model=model, fixed=fixed, x=x)
        assert est.omega_bound >= ref * (1.0 - _BOUND_SLACK)
        assert est.omega_max == pytest.approx(ref, rel=_EIGEN_RTOL)

    class Wrapped:  # not a sum over triangles as far as the estimator knows: Gershgorin only
        def __init__(self, inner):
            self.inner = inner

        def tangent(self, x):
            return self.inner.tangent(x)

    est = stable_timestep(mesh, material, model=Wrapped(StVKFem(mesh, material)), fixed=fixed, x=x)
    assert est.omega_bound >= _dense_omega(mesh, material, "fem", fixed, x) * (1.0 - _BOUND_SLACK)


#: Symplectic Euler near its limit keeps the amplitude bounded by 1 / sqrt(1 - (h omega / 2)^2); a growth past
#: _SPRING_GROWTH counts as unstable, which puts the bracket up to 1 - sqrt(1 - 1 / _SPRING_GROWTH^2) = 0.5 % low.
_SPRING_GROWTH = 10.0
_SPRING_SLACK = 1.0 - math.sqrt(1.0 - 1.0 / _SPRING_GROWTH**2) + 1e-9


def _spring_is_stable(h, omega=50.0, steps=300):
    """Whether ``steps`` symplectic-Euler steps of ``h`` of one spring and mass stay within _SPRING_GROWTH."""
    x, v = 1.0, 0.0
    for _ in range(steps):
        v -= h * omega**2 * x
        x += h * v
        if not abs(x) <= _SPRING_GROWTH:
            return False
    return True


@pytest.mark.parametrize("start", ["below", "above"])
def test_bracket_holds_the_euler_limit_of_one_spring(start):
    """The bisection brackets 2 / omega, the symplectic-Euler limit of one spring, from either side, under a cap."""
    limit = 2.0 / 50.0
    guess = 0.3 * limit if start == "below" else 3.0 * limit
    lo, hi = stability.bracket_stable_timestep(_spring_is_stable, guess, rtol=0.01, floor=1e-8, cap=1.0)
    assert lo <= limit and hi >= limit * (1.0 - _SPRING_SLACK)
    assert hi / lo <= 1.01 + 1e-12


def test_bracket_of_fractions_reports_the_ends_of_its_range():
    """As the stability table uses it: a bracket about 1; ``(lo, inf)`` past the ceiling, ``(0, hi)`` past the floor."""
    lo, hi = stability.bracket_stable_timestep(lambda f: f < 1.1, 0.97, 1.03, rtol=0.01, floor=1 / 64, ceiling=16)
    assert lo <= 1.1 <= hi and hi / lo <= 1.01 + 1e-12
    lo, hi = stability.bracket_stable_timestep(lambda f: True, 0.97, 1.03, rtol=0.01, floor=1 / 64, ceiling=16)
    assert hi == math.inf and lo > 16 / 1.25
    lo, hi = stability.bracket_stable_timestep(lambda f: False, 0.97, 1.03, rtol=0.01, floor=1 / 64, ceiling=16)
    assert lo == 0.0 and hi < 1.25 / 64
    with pytest.raises(ValueError, match="floor > 0"):
        stability.bracket_stable_timestep(lambda f: False, 1.0, rtol=0.01, floor=0.0)


def test_eigsh_path_agrees_with_dense(monkeypatch):
    """Lanczos (forced by lowering DENSE_MAX_DOF) gives the dense value and stays below the bound."""
    mesh = _jittered(6)
    fixed = mesh.boundary_vertices()
    dense = stable_timestep(mesh, MATERIAL, model="msmtn", fixed=fixed)
    monkeypatch.setattr(stability, "DENSE_MAX_DOF", 10)
    lanczos = stable_timestep(mesh, MATERIAL, model="msmtn", fixed=fixed)
    assert lanczos.method == "eigsh"
    assert lanczos.omega_max == pytest.approx(dense.omega_max, rel=_EIGSH_RTOL)
    assert lanczos.omega_max <= lanczos.omega_bound


def test_masses_fixed_and_state_arguments():
    """Masses scale omega as 1/sqrt(m); all vertices fixed gives an infinite limit; bad arguments raise."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    base = stable_timestep(mesh, MATERIAL, fixed=mesh.boundary_vertices())
    heavy = stable_timestep(mesh, MATERIAL, fixed=mesh.boundary_vertices(), masses=4 * lumped_masses(mesh, MATERIAL))
    assert heavy.omega_max == pytest.approx(base.omega_max / 2, rel=_EIGEN_RTOL)
    held = stable_timestep(mesh, MATERIAL, fixed=np.arange(mesh.n_vertices))
    assert held.omega_max == 0.0 and held.dt_limit == math.inf
    with pytest.raises(ValueError, match="integrator"):
        stable_timestep(mesh, MATERIAL, integrator="leapfrog")
    with pytest.raises(ValueError, match="x must"):
        stable_timestep(mesh, MATERIAL, x=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="masses"):
        stable_timestep(mesh, MATERIAL, masses=np.ones(4))
    with pytest.raises(ValueError, match="out of range"):
        stable_timestep(mesh, MATERIAL, fixed=[99])
    with pytest.raises(ValueError, match="method"):
        stable_timestep(mesh, MATERIAL, method="guess")
    assert stable_timestep(mesh, MATERIAL, model="mujoco-flex", integrator="discrete").dt_limit == math.inf


# --- integrator limits ------------------------------------------------------------------------------------------


def _euler_stable(h, omega, ai, ae, beta):
    """Slow reference: spectral radius of the one-step map of MuJoCo's Euler on one mode."""
    ca, c = 1.0 / (1.0 + h * ai), ae + beta * omega**2
    a, b = ca * (1.0 - h * c), ca * h * omega**2
    return np.abs(np.linalg.eigvals(np.array([[1.0 - h * b, h * a], [-b, a]]))).max() < 1.0 + 1e-12


def _rk4_growth(h, omega, c):
    """Slow reference: spectral radius of four RK4 stages on ``q'' + c q' + omega^2 q = 0``."""
    a = np.array([[0.0, 1.0], [-(omega**2), -c]])
    m, term = np.eye(2), np.eye(2)
    for k in range(1, 5):
        term = term @ (h * a) / k
        m = m + term
    return np.abs(np.linalg.eigvals(m)).max()


def test_timestep_limit_closed_forms():
    """Undamped: 2/omega (Euler family) and 2 sqrt 2/omega (RK4); damping moves the limits the right way."""
    for name in ("euler", "implicit", "implicitfast", "discrete", mujoco.mjtIntegrator.mjINT_EULER):
        assert timestep_limit(10.0, name) == pytest.approx(0.2, rel=_LIMIT_RTOL)
    assert timestep_limit(10.0, "RK4") == pytest.approx(2 * math.sqrt(2) / 10.0, rel=_LIMIT_RTOL)
    assert timestep_limit(0.0, "euler") == math.inf
    assert timestep_limit(10.0, "euler", alpha_implicit=5.0) > 0.2  # implicit joint damping helps
    assert timestep_limit(10.0, "euler", alpha_explicit=5.0) < 0.2  # explicit damping hurts
    assert timestep_limit(10.0, "euler", beta=0.01) < 0.2
    assert timestep_limit(10.0, "rk4", alpha_implicit=5.0) != timestep_limit(10.0, "rk4")


@pytest.mark.parametrize("ai, ae, beta", [(0, 0, 0), (3, 0, 0), (40, 0, 0), (0, 3, 0), (0, 0, 0.01), (5, 2, 0.02)])
def test_euler_limit_matches_the_amplification_factor(ai, ae, beta):
    """The Euler formula is the edge of the one-step map's stability for every mode up to omega."""
    omega = 10.0
    h = timestep_limit(omega, "euler", alpha_implicit=ai, alpha_explicit=ae, beta=beta)
    for w in np.linspace(0.1, 1.0, 10) * omega:
        assert _euler_stable(h * (1 - 1e-6), w, ai, ae, beta)
    assert not _euler_stable(h * (1 + 1e-6), omega, ai, ae, beta)


@pytest.mark.parametrize("alpha, beta", [(0, 0), (3, 0), (0, 0.01), (30, 0.005)])
def test_rk4_limit_matches_the_amplification_factor(alpha, beta):
    """The RK4 limit is where the four-stage map's spectral radius first exceeds one over the modes."""
    omega = 10.0
    h = timestep_limit(omega, "rk4", alpha_explicit=alpha, beta=beta)
    modes = np.linspace(0.01, 1.0, 200) * omega
    assert max(_rk4_growth(h * (1 - 1e-6), w, alpha + beta * w**2) for w in modes) <= 1.0 + 1e-9
    assert max(_rk4_growth(h * (1 + 1e-4), w, alpha + beta * w**2) for w in modes) > 1.0


# --- MuJoCo runs ------------------------------------------------------------------------------------------------

_CONSERVATIVE = [
    ("baseline nu=0.3", "msmtn"),
    ("nu=0.49", "msmtn-linear"),
    ("young=1e+09", "vangelder"),
    ("min angle 5 deg", "lloyd"),
    ("nu=1/3+1e-7 equilateral", "msmtn"),
    ("strain 5 %", "msmtn"),
    ("obtuse 170 deg", "mujoco-flex"),
]


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
@pytest.mark.parametrize("case, model", _CONSERVATIVE)
def test_estimate_is_conservative_in_mujoco(case, model, integrator):
    """A run at 0.9 of the estimate stays stable, one at 3 times it diverges."""
    probe = StabilityProbe(_CASES[case], model)
    assert probe.run(integrator, 0.9, _STEPS)[0]
    assert not probe.run(integrator, 3.0, _STEPS)[0]


def test_implicit_joint_damping_raises_the_euler_limit_in_mujoco():
    """With strong joint damping the predicted (larger) Euler limit holds in MuJoCo, and is tight."""
    undamped = StabilityProbe(_CASES["baseline nu=0.3"], "vangelder").estimate("euler")
    probe = StabilityProbe(_CASES["baseline nu=0.3"], "vangelder", damping=Damping(mass=200.0))
    est = probe.estimate("euler")
    assert est.dt_limit > 1.3 * undamped.dt_limit
    assert probe.run("euler", 0.95, _STEPS)[0]
    assert not probe.run("euler", 1.1, _STEPS)[0]


@pytest.mark.parametrize("model", ["msmtn", "vangelder"])
@pytest.mark.slow
def test_undamped_run_conserves_energy(model):
    """10^4 Euler steps at 0.1 of the limit: energy within the symplectic band, no secular drift.

    Symplectic Euler on a linear oscillator conserves a modified energy; the true energy stays within
    ``[H/(1 + h w/2), H/(1 - h w/2)]``, so ``|E/E0 - 1| <= h w / (1 - h w / 2)`` (0.22 here, the pure
    top-mode worst case), plus :data:`_NONLINEAR_SLACK`; its mean over many periods does not drift.
    """
    mesh = Mesh([[0, 0], [1, 0], [0.4, 0.9], [1.2, 1.0]], [[0, 1, 2], [1, 3, 2]])
    spec = mujoco.MjSpec()
    add_membrane(spec, mesh, MATERIAL, name="two", fixed=[0, 1, 3], model=model)
    m = spec.compile()
    m.opt.gravity[:] = 0.0
    d = mujoco.MjData(m)
    mems = membranes_from_model(m)
    est = stable_timestep_for_model(m, mems)["two"]
    m.opt.timestep = 0.1 * est.dt_limit
    d.qpos[:2] = [1e-3, -2e-3]
    mujoco.mj_forward(m, d)
    mem, mass = mems["two"], m.body_mass[1]
    e0 = mem.energy(d)
    energy = []
    with MembraneForces(m, mems):
        for i in range(10_000):
            mujoco.mj_step(m, d)
            if i % 10 == 0:
                energy.append(mem.energy(d) + 0.5 * mass * float(np.sum(d.qvel**2)))
    energy = np.array(energy) / e0
    x = m.opt.timestep * est.omega_max
    assert np.abs(energy - 1.0).max() <= x / (1.0 - x / 2.0) + _NONLINEAR_SLACK
    assert energy[-100:].mean() == pytest.approx(energy[:100].mean(), rel=_DRIFT_RTOL)


def _guarded_run(probe, est, fraction, gravity, steps=1000):
    """Step with a guard checked every step: ``(error or None, step reached, step the energy grew tenfold)``.

    All modes start equally excited (seeded random velocities), so an instability grows at the top mode's
    rate (about 1,150 per step in energy at 3 times the limit).
    """
    m, d = probe.m, probe.d
    v_dir = np.random.default_rng(0).standard_normal(probe._v_dir.shape)
    v_dir *= np.abs(probe._v_dir).max() / np.abs(v_dir).max()
    m.opt.timestep = fraction * est.dt_limit
    m.opt.gravity[:] = (0.0, 0.0, gravity)
    mems = probe._membranes()
    mem = mems["m"]
    probe._set_state(est.omega_max * v_dir)
    guard = DivergenceGuard("m", probe.extreme.mesh, material=probe.extreme.material)
    kinetic = lambda: 0.5 * float(np.sum(probe._mass * d.qvel[probe._dof] ** 2))  # noqa: E731
    e0, grown_at = mem.energy(d) + kinetic(), None
    try:
        with (
            MembraneForces(m, mems),
            np.errstate(all="ignore"),
            bench_settings.Quiet(),
            warnings.catch_warnings(),
        ):
            warnings.simplefilter("ignore", InvertedTriangleWarning)  # a diverging run inverts triangles
            for step in range(steps):
                mujoco.mj_step(m, d)
                energy = mem.energy(d)
                if grown_at is None and not energy + kinetic() <= 10.0 * e0:
                    grown_at = step
                guard.check(mem.positions(d, frame="membrane"), energy, d.time)
    except DivergenceError as err:
        return err, step, grown_at
    finally:
        m.opt.gravity[:] = 0.0
    return None, step, grown_at


@pytest.mark.slow
def test_guard_catches_an_unstable_run_within_a_few_steps():
    """At 3 times the limit the guard raises within a few steps of the energy growing tenfold.

    The error names the membrane, a triangle and the time; at 0.9, with gravity loading the membrane from rest,
    the guard never raises.
    """
    probe = StabilityProbe(_CASES["baseline nu=0.3"], "msmtn-linear")
    est = probe.estimate("euler")
    err, _, _ = _guarded_run(probe, est, 0.9, -9.81)
    assert err is None
    err, step, grown_at = _guarded_run(probe, est, 3.0, 0.0)
    assert err is not None and grown_at is not None and step - grown_at <= _CATCH_STEPS
    assert err.membrane == "m" and 0 <= err.element < probe.extreme.mesh.n_triangles
    assert err.time == pytest.approx(probe.d.time)
    assert err.reason in ("energy", "non-finite position", "exploding force")
    assert f"triangle {err.element}" in str(err) and "'m'" in str(err) and "t = " in str(err)


def test_guard_names_non_finite_and_collapsed_triangles():
    """NaN positions name the first triangle of the first bad vertex; a collapse names the collapsed one."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    guard = DivergenceGuard("sheet", mesh, material=MATERIAL)
    x = mesh.vertices.copy()
    guard.check(x, 0.0, 0.0)
    x[5, 1] = np.nan
    with pytest.raises(DivergenceError, match="non-finite position") as info:
        guard.check(x, 0.0, 0.25)
    assert info.value.element == int(np.flatnonzero((mesh.triangles == 5).any(axis=1))[0])
    assert info.value.time == 0.25
    x = mesh.vertices.copy()
    x[4] = 0.5 * (x[0] + x[3]) + [0.0, 1e-9, 0.0]  # vertex 4 onto edge 0-3 of triangle [0, 3, 4]
    with pytest.raises(DivergenceError, match="collapsed triangle") as info:
        guard.check(x, 0.0, 1.0)
    assert info.value.element == 0 and info.value.reason == "collapsed triangle"
    with pytest.raises(DivergenceError, match="non-finite energy"):
        guard.check(mesh.vertices, math.inf, 1.0)


def test_guard_energy_reference_follows_loads_but_not_jumps():
    """From rest, energy rising over many checks to a large strain passes; a jump of 1e6 at once raises."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    scale = energy_scale(mesh, MATERIAL)
    guard = DivergenceGuard("sheet", mesh, material=MATERIAL)
    assert guard.scale == scale
    for k, energy in enumerate(np.geomspace(1e-9 * scale, 1e6 * scale, 60)):  # 0 -> ~100 % strain
        guard.check(mesh.vertices, float(energy), 0.01 * k)
    with pytest.raises(DivergenceError, match="energy"):
        guard.check(mesh.vertices, 1e7 * guard.reference, 1.0)
    prestressed = DivergenceGuard("sheet", mesh, energy_scale=scale)
    prestressed.check(mesh.vertices, 1e9 * scale, 0.0)  # the first energy is trusted
    prestressed.check(mesh.vertices, 1e10 * scale, 0.01)
    with pytest.raises(ValueError, match="energy_scale"):
        DivergenceGuard("sheet", mesh)


def test_triangle_health_inversion_is_local_and_objective():
    """A vertex pushed through its opposite edge inverts its triangles; rigid flips and folds do not."""
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    ratio, inverted = triangle_health(mesh, mesh.vertices)
    np.testing.assert_allclose(ratio, 1.0, rtol=1e-12)
    assert not inverted.any()
    flip = np.diag([1.0, -1.0, -1.0])  # rotation by pi about x: the whole sheet upside down
    assert not triangle_health(mesh, mesh.vertices @ flip.T)[1].any()
    sheet = Mesh.grid(1.0, 1.0, 4, 4)
    folded, right = sheet.vertices.copy(), sheet.vertices[:, 0] > 0.0
    angle = math.radians(179.0)  # the right half folded over along the crease x = 0
    folded[right, 0] = sheet.vertices[right, 0] * math.cos(angle)
    folded[right, 2] = sheet.vertices[right, 0] * math.sin(angle)
    assert not triangle_health(sheet, folded)[1].any()
    x = mesh.vertices.copy()
    v = 5  # interior vertex (1, 1)
    x[v, :2] += [0.4, 0.4]  # through the diagonal of cell (1, 1)
    ratio, inverted = triangle_health(mesh, x)
    p = x[mesh.triangles]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    np.testing.assert_array_equal(inverted, signed < 0)
    assert inverted.any() and np.all(ratio[inverted] < 0)
    guard = DivergenceGuard("sheet", mesh, material=MATERIAL)
    with pytest.warns(InvertedTriangleWarning, match="inverted"):
        guard.check(x, 0.0, 0.5)
    assert guard.first_inversion == 0.5 and np.array_equal(guard.inverted, inverted)
    for model in ("msmtn", "msmtn-linear", "vangelder", "lloyd", "fem"):  # the documented policy
        assert np.all(np.isfinite(stability._resolve_elastic(model, mesh, MATERIAL)[0].forces(x)))


# --- compiled models -----------------------------------------------------------------------------------------


def _compiled(dt, **kw):
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MuJoCo's spurious flex warning with visual=True
        add_membrane(spec, mesh, MATERIAL, name="drum", fixed=mesh.boundary_vertices(), **kw)
        m = spec.compile()
    return mesh, m, membranes_from_model(m)


def test_for_model_matches_the_mesh_estimate_and_reads_damping():
    """The compiled model gives the mesh-level estimate and reads the damping.

    Joint damping (implicit under Euler, explicit under RK4) and flex damping (explicit) move the limit as
    :func:`timestep_limit` says.
    """
    mesh, m, mems = _compiled(1e-3)
    direct = stable_timestep(mesh, MATERIAL, fixed=mesh.boundary_vertices())
    got = stable_timestep_for_model(m, mems)["drum"]
    assert got.omega_max == pytest.approx(direct.omega_max, rel=_EIGEN_RTOL)
    assert got.dt_limit == pytest.approx(direct.dt_limit, rel=_EIGEN_RTOL)
    _, m2, mems2 = _compiled(1e-3, damping=50.0)
    joint = stable_timestep_for_model(m2, mems2)["drum"]
    assert joint.dt_limit == pytest.approx(timestep_limit(got.omega_max, "euler", alpha_implicit=50.0), rel=1e-9)
    m2.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    rk4 = stable_timestep_for_model(m2, mems2)["drum"]
    assert rk4.dt_limit == pytest.approx(timestep_limit(got.omega_max, "rk4", alpha_explicit=50.0), rel=1e-9)
    _, m3, mems3 = _compiled(1e-3, damping=50.0, visual=True)
    flex = stable_timestep_for_model(m3, mems3)["drum"]
    assert flex.dt_limit == pytest.approx(timestep_limit(got.omega_max, "euler", alpha_explicit=50.0), rel=1e-9)


def test_check_timestep_warns_once_and_never_changes_the_model():
    """Above the limit: one warning however often it is called; below it: silence; the model is untouched.

    The warning names the membrane, the limit and the ways out.
    """
    _, m, mems = _compiled(1.0)
    before = (m.opt.timestep, m.body_mass.copy(), m.dof_damping.copy(), m.opt.integrator)
    with pytest.warns(UnstableTimestepWarning) as record:
        bad = check_timestep(m, mems)
        again = check_timestep(m, mems)
    assert len(record) == 1 and set(bad) == set(again) == {"drum"}
    text = str(record[0].message)
    limit = bad["drum"].dt_limit
    assert "'drum'" in text and f"{limit:.4g}" in text
    for way in ("smaller timestep", "damping", "coarser mesh", "stiffness"):
        assert way in text
    assert before[0] == m.opt.timestep and before[3] == m.opt.integrator
    np.testing.assert_array_equal(before[1], m.body_mass)
    np.testing.assert_array_equal(before[2], m.dof_damping)
    m.opt.timestep = 0.5 * limit
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_timestep(m, mems) == {}
    m.opt.timestep = 2.0 * limit  # a new timestep warns again
    with pytest.warns(UnstableTimestepWarning):
        check_timestep(m, mems)
    assert check_timestep(m, mems, warn=False).keys() == {"drum"}


# --- stability table: one regression test per extreme ----------------------------------------------------------

# Expected behaviour per extreme: "stable" (limit near the estimate), "strained" (in-plane tangent indefinite
# within a strain of ~1e-3: the model fails whatever the timestep), "static" (tangent indefinite at the start
# state). The finite-strain "msmtn" is stable on every extreme; "msmtn-classic" (the paper's) is not.
_EXPECTED = {"msmtn": {name: "stable" for name in _CASES}, "msmtn-classic": {name: "stable" for name in _CASES}}
_EXPECTED["msmtn-classic"] |= {name: "strained" for name in ("min angle 1 deg", "min angle 2 deg", "obtuse 170 deg")}
_EXPECTED["msmtn-classic"] |= {"strain 25 %": "static", "strain 100 %": "static"}


@pytest.mark.parametrize("model", list(_EXPECTED))
@pytest.mark.parametrize("name", list(_CASES))
def test_extreme_regression(name, model):
    """Each extreme of the table behaves as the table recorded.

    The edge-spring baseline (Van Gelder) is stable at 0.9 of the estimate and not at 1.5; MSMTN likewise, or
    it is statically unstable (start state), or loses in-plane stability within a strain of 1e-3.
    """
    case = _CASES[name]
    steps = 150
    if model == "msmtn":
        baseline = StabilityProbe(case, "vangelder")
        assert baseline.run("euler", 0.9, steps)[0] and not baseline.run("euler", 1.5, steps)[0]
    probe = StabilityProbe(case, model)
    expected = _EXPECTED[model][name]
    assert (probe.static_ratio < -stability_table.STATIC_RTOL) == (expected == "static")
    if expected == "static":
        return
    assert (probe.strained_ratio < -stability_table.STATIC_RTOL) == (expected == "strained")
    if expected == "stable":
        assert probe.run("euler", 0.9, steps)[0] and not probe.run("euler", 1.5, steps)[0]
    else:  # FEM (MuJoCo's flex) on the same mesh keeps its in-plane stability
        assert StabilityProbe(case, "mujoco-flex").strained_ratio > 0


def test_msmtn_linear_loses_stability_at_small_prestretch():
    """MSMTN-linear is statically unstable at 5 % biaxial pre-stretch, where both MSMTNs and the FEM are not."""
    case = _CASES["strain 5 %"]
    assert StabilityProbe(case, "msmtn-linear").static_ratio < -stability_table.STATIC_RTOL
    assert StabilityProbe(case, "msmtn").static_ratio > 0
    assert StabilityProbe(case, "msmtn-classic").static_ratio > 0


def test_stability_records_and_cli(monkeypatch, capsys):
    """One row of the table has the documented fields; the CLI prints the records as JSON."""
    case = Extreme("tiny", Mesh.grid(1.0, 1.0, 2, 2), MATERIAL)
    rows = stability_table.stability_records(
        quick=True, cases=[case], models=("vangelder", "mujoco-flex"), integrators=("euler", "implicitfast")
    )
    pairs = [
        ("vangelder", "euler"),
        ("vangelder", "implicitfast"),
        ("mujoco-flex", "euler"),
        ("mujoco-flex", "implicitfast"),
    ]
    assert [(r["model"], r["integrator"]) for r in rows] == pairs
    assert rows[0]["dt_stable/dt_est"] < rows[0]["unstable_at"] <= 1.1
    assert 0.9 <= rows[0]["dt_stable/dt_est"] <= 1.1 and rows[0]["E_max/E0"] < stability_table.GROWTH_LIMIT
    assert rows[3]["note"].startswith("MuJoCo refuses")
    monkeypatch.setattr(stability_table, "stability_records", lambda quick: rows[:1])
    assert cli.main(["stability", "--quick", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["model"] == "vangelder"


def test_check_timestep_skips_models_without_a_tangent():
    """A custom elastic model with forces only cannot be estimated: no warning, no error."""

    class ForcesOnly:
        def __init__(self, mesh):
            self.mesh = mesh

        def forces(self, x):
            return np.zeros_like(x)

    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    spec = mujoco.MjSpec()
    spec.option.timestep = 10.0
    add_membrane(spec, mesh, MATERIAL, name="custom", fixed=[0], model=ForcesOnly(mesh))
    m = spec.compile()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_timestep(m, membranes_from_model(m, models={"custom": ForcesOnly(mesh)})) == {}
