"""Tests for native_implicit.py (and the implicit option of the native callback)."""

import mujoco
import numpy as np
import pytest
from helpers import assert_close
from mujoco import rollout

from msmtn_mj import Damping, Material, Mesh, SpringModel, add_membrane, membranes_from_model, solve_static
from msmtn_mj import native_implicit as ni
from msmtn_mj import native_kernels as nk
from msmtn_mj.damping import StrainKinematics
from msmtn_mj.fem import StVKFem
from msmtn_mj.implicit import ImplicitStep, simulate
from msmtn_mj.native import NativeModel, install_native
from msmtn_mj.native_solve import Envelope
from msmtn_mj.scene import lumped_masses

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)  # the paper's square: total mass 0.01


def _setup(model="msmtn", material=MATERIAL, cells=6, alpha=20.0, **options):
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    fixed = mesh.boundary_vertices()
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    masses = lumped_masses(mesh, material)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, material.thickness, material.D)
    nat = NativeModel.from_spring_model(SpringModel(mesh, material, model))
    step = ni.NativeImplicitStep(nat, kin, masses, free, alpha=alpha, **options)
    return mesh, fixed, free, masses, kin, nat, step


def _dense_envelope(env, values):
    """The symmetric matrix held in the envelope ``values``, in system numbering (independent reconstruction)."""
    n = len(env.first)
    a = np.zeros((n, n))
    for r in range(n):
        for j, c in enumerate(range(env.first[r], r + 1)):
            a[r, c] = a[c, r] = values[env.rowptr[r] + j]
    return a[np.ix_(env.perm, env.perm)]


@pytest.mark.parametrize("orthotropic", [False, True])
def test_newton_matrix_is_the_stvk_fem_tangent_plus_mass_in_tension(orthotropic):
    """Stretched (every stress positive), the assembled matrix is StVKFem's tangent plus the mass diagonal."""
    ortho = Material.orthotropic(e1=9e4, e2=3e4, g12=1.2e4, nu12=0.3, angle=0.4, thickness=0.001, density=10.0)
    material = ortho if orthotropic else MATERIAL
    mesh, fixed, free, masses, kin, nat, step = _setup(material=material)
    x = mesh.vertices * np.array([1.03, 1.02, 1.0])
    x[free, 2] += 0.01 * np.random.default_rng(0).standard_normal(len(free))
    mdiag = np.random.default_rng(1).uniform(1.0, 2.0, 3 * len(free))
    values = np.zeros(step.envelope.size)
    ni.assemble(x, nat.triangles, step.kv, step.dmat, step.envelope.pos, step.envelope.diag, mdiag, values)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    fem = StVKFem(mesh, material)
    assert np.all(np.linalg.eigvalsh(_stress_tensors(fem, x)) > 0.0)  # the projection is inactive here
    expected = fem.tangent(x).toarray()[np.ix_(dofs, dofs)] + np.diag(mdiag)
    assert_close(_dense_envelope(step.envelope, values), expected, 1e-12, "Newton matrix")


def _stress_tensors(fem, x):
    s = fem.stress(x)
    return np.stack([np.stack([s[:, 0], s[:, 2]], 1), np.stack([s[:, 2], s[:, 1]], 1)], 1)


def test_newton_matrix_drops_compression_and_stays_positive_definite():
    """Compressed, StVK's tangent is indefinite; the Newton matrix keeps only the tensile geometric stiffness."""
    mesh, fixed, free, masses, kin, nat, step = _setup()
    x = mesh.vertices * np.array([0.9, 1.05, 1.0])  # compressed along x, stretched along y
    values = np.zeros(step.envelope.size)
    zero = np.zeros(3 * len(free))
    ni.assemble(x, nat.triangles, step.kv, step.dmat, step.envelope.pos, step.envelope.diag, zero, values)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    fem_k = StVKFem(mesh, MATERIAL).tangent(x).toarray()[np.ix_(dofs, dofs)]
    ours = _dense_envelope(step.envelope, values)
    assert np.linalg.eigvalsh(fem_k).min() < -1e-3 * np.abs(fem_k).max()
    assert np.linalg.eigvalsh(ours).min() > -1e-12 * np.abs(ours).max()
    # StVK's tangent with each stress tensor's negative eigenvalues set to zero (numpy's eigh), independently
    fem = StVKFem(mesh, MATERIAL)
    stress = fem._stress_tensor

    def positive(strain):
        w, q = np.linalg.eigh(stress(strain))
        return np.einsum("mij,mj,mkj->mik", q, np.maximum(w, 0.0), q)

    fem._stress_tensor = positive
    expected = fem.tangent(x).toarray()[np.ix_(dofs, dofs)]
    assert_close(ours, expected, 1e-12, "projected tangent")


@pytest.mark.parametrize("model", ["msmtn", "msmtn-linear", "vangelder"])
def test_step_reaches_the_python_reference_minimiser(model):
    """From the same state both steps minimise the same incremental potential: equal effective forces."""
    mesh, fixed, free, masses, kin, nat, step = _setup(model, rtol=1e-11, max_newton=60)
    rng = np.random.default_rng(2)
    x = mesh.vertices.copy()
    x[free] += 1e-3 * rng.standard_normal((len(free), 3))
    v = np.zeros_like(x)
    v[free] = 0.05 * rng.standard_normal((len(free), 3))
    ref = ImplicitStep(SpringModel(mesh, MATERIAL, model), masses, free, alpha=20.0)
    for h in (2e-3, 2e-2):
        step.reset()
        ref.reset()
        assert_close(step.effective_forces(x, v, h), ref.effective_forces(x, v, h), 1e-6, f"{model} h={h}")
    assert step.stats["failed_factorisations"] == 0 and step.stats["unconverged_slaves"] == 0


def _loaded(cells=6):
    mesh, fixed, free, masses, kin, nat, step = _setup(cells=cells)
    f_ext = np.zeros((mesh.n_vertices, 3))
    centre = mesh.vertex_nearest((0, 0))
    f_ext[centre, 2] = 0.1
    u = solve_static(mesh, MATERIAL, fixed=fixed, loads=f_ext, model="msmtn")
    return mesh, free, masses, nat, step, f_ext, centre, u


def _explicit_limit(masses, free, mesh, x):
    """2 / omega_max of MSMTN's mass-scaled exact tangent (dense eigenvalues: an independent reference)."""
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = SpringModel(mesh, MATERIAL, "msmtn").tangent(x).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(masses[free], 3)
    return 2.0 / np.sqrt(np.linalg.eigvalsh(k / np.sqrt(np.outer(m, m))).max())


@pytest.mark.parametrize("factor", [3.0, 10.0])
def test_far_beyond_the_explicit_limit_it_settles_on_the_static_solution(factor):
    """From flat at 3x and 10x the Euler limit (the load lagged, as in MuJoCo) it settles on solve_static's answer."""
    mesh, free, masses, nat, step, f_ext, centre, u = _loaded()
    h = factor * _explicit_limit(masses, free, mesh, mesh.vertices + u)
    x, v = simulate(step.effective_forces, mesh.vertices.copy(), np.zeros_like(mesh.vertices), masses, free, h,
                    400, f_ext)  # fmt: skip
    assert_close(x - mesh.vertices, u, 1e-6, f"{factor}x limit")
    assert np.abs(v).max() < 1e-6
    assert step.stats["factorisations"] < step.stats["steps"]  # the factor is kept over steps


def test_matches_the_explicit_path_to_first_order_at_small_timesteps():
    """At a fifth and a tenth of the explicit limit the implicit trajectory approaches the explicit one as O(h)."""
    mesh, free, masses, nat, step, f_ext, centre, u = _loaded()
    sm = SpringModel(mesh, MATERIAL, "msmtn")
    h0 = _explicit_limit(masses, free, mesh, mesh.vertices)
    x0 = mesh.vertices.copy()
    x0[:, 0] += 1e-4 * np.sin(np.pi * (x0[:, 0] + 0.5)) * np.sin(np.pi * (x0[:, 1] + 0.5))
    errors = []
    for frac in (0.2, 0.1):
        h, n = frac * h0, int(round(20 / frac))
        xe, _ = simulate(lambda x, v, h: sm.forces(x), x0, np.zeros_like(x0), masses, free, h, n)
        st = _setup(alpha=0.0)[-1]
        xi, _ = simulate(st.effective_forces, x0, np.zeros_like(x0), masses, free, h, n)
        errors.append(np.abs(xe - xi).max() / 1e-4)
    assert errors[0] < 0.3
    assert 1.5 < errors[0] / errors[1] < 2.6


def test_bad_input_is_refused():
    """NaN states, non-positive timesteps, massless free vertices and zero iterations get named errors."""
    mesh, fixed, free, masses, kin, nat, step = _setup()
    with pytest.raises(ValueError, match="NaN"):
        step.effective_forces(np.full((mesh.n_vertices, 3), np.nan), np.zeros((mesh.n_vertices, 3)), 1e-3)
    with pytest.raises(ValueError, match="h must be positive"):
        step.effective_forces(mesh.vertices, np.zeros_like(mesh.vertices), 0.0)
    with pytest.raises(ValueError, match="positive finite masses"):
        ni.NativeImplicitStep(nat, kin, np.zeros(mesh.n_vertices), free)
    with pytest.raises(ValueError, match="max_newton"):
        ni.NativeImplicitStep(nat, kin, masses, free, max_newton=0)


# ---------------------------------------------------------------- in MuJoCo, through the native callback


def _scene(dt=0.002, cells=6, alpha=20.0):
    """The paper's square at ``dt``, 0.1 N on the centre vertex, gravity off (as tests/test_callback.py)."""
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, MATERIAL, name="sq", model="msmtn", fixed=mesh.boundary_vertices(),
                 damping=Damping(mass=alpha))  # fmt: skip
    m = spec.compile()
    d = mujoco.MjData(m)
    mems = membranes_from_model(m)
    centre = mesh.vertex_nearest((0.0, 0.0))
    d.xfrc_applied[mems["sq"].plan.body[list(mems["sq"].plan.free).index(centre)], 2] = 0.1
    return mesh, m, d, mems, centre


def test_native_implicit_runs_at_2ms_and_settles_on_the_static_solution():
    """In mj_step at MuJoCo's 2 ms (about 2x the Euler limit) it settles on solve_static's answer."""
    from msmtn_mj.stability import stable_timestep

    mesh, m, d, mems, centre = _scene()
    assert 0.002 > 1.5 * stable_timestep(mesh, MATERIAL, model="msmtn", fixed=mesh.boundary_vertices()).dt_limit
    loads = np.zeros((mesh.n_vertices, 3))
    loads[centre, 2] = 0.1
    u = solve_static(mesh, MATERIAL, fixed=mesh.boundary_vertices(), loads=loads, model="msmtn")
    with install_native(m, mems, implicit=True) as installed:
        for _ in range(400):
            mujoco.mj_step(m, d)
        stats = installed.implicit_stats()
    assert_close(mems["sq"].displacements(d), u, 1e-5, "steady state")
    assert stats["steps"] == 400 and stats["failed_factorisations"] == 0
    assert stats["factorisations"] < 100  # the factor is kept over steps
    assert mujoco.get_mjcb_passive() is None


def test_native_implicit_rollout_equals_sequential_and_mj_forward_changes_nothing():
    """Histories are per MjData and restart on reset; an extra mj_forward changes nothing.

    Rollout on two threads reproduces sequential stepping, each step followed by an mj_forward (a viewer, a
    sensor read).
    """
    mesh, m, d, mems, centre = _scene()
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate, nbatch, nstep = mujoco.mj_stateSize(m, spec), 3, 30
    rng = np.random.default_rng(4)
    initial = np.zeros((nbatch, nstate))
    for b in range(nbatch):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = 0.002 * rng.standard_normal(m.nq)
        mujoco.mj_getState(m, d, initial[b], spec)
    sequential = np.zeros((nbatch, nstep, nstate))
    with install_native(m, mems, implicit=True):
        for b in range(nbatch):
            mujoco.mj_setState(m, d, initial[b], spec)
            for s in range(nstep):
                mujoco.mj_step(m, d)
                mujoco.mj_forward(m, d)
                mujoco.mj_getState(m, d, sequential[b, s], spec)
        threads = [mujoco.MjData(m) for _ in range(2)]
        state, _ = rollout.rollout(m, threads, initial, nstep=nstep)
    assert np.abs(sequential[:, -1] - initial).max() > 1e-5  # it moved
    assert_close(state, sequential, 1e-12, "rollout")


def test_native_implicit_is_refused_where_it_cannot_work():
    """RK4 (four callback calls per step) and MuJoCo's own flex (no spring model) are refused by name."""
    mesh, m, d, mems, centre = _scene()
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    with pytest.raises(ValueError, match="Euler or implicitfast"):
        install_native(m, mems, implicit=True)
    spec = mujoco.MjSpec()
    add_membrane(spec, mesh, MATERIAL, name="flex", model="mujoco-flex", fixed=mesh.boundary_vertices())
    with pytest.warns(UserWarning, match="not rigid"):  # MuJoCo's, for a flex without damping
        mf = spec.compile()
    with pytest.raises(ValueError, match="needs a spring model"):
        install_native(mf, membranes_from_model(mf), implicit=True)


def test_envelope_pattern_of_the_step_covers_its_triangles():
    """Every free-dof pair of a triangle has a stored entry: the Newton matrix loses nothing."""
    mesh, fixed, free, masses, kin, nat, step = _setup()
    pos = step.envelope.pos
    tri = mesh.triangles
    for e in range(len(tri)):
        free_local = [3 * a + c for a in range(3) for c in range(3) if tri[e, a] in set(free)]
        block = pos[e][np.ix_(free_local, free_local)]
        stored = (block >= 0) | (block.T >= 0)
        assert stored.all()
    assert isinstance(step.envelope, Envelope) and nk.KV_ROWS == step.kv.shape[0]
