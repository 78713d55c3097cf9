"""Tests for runtime/native/implicit.py (and the implicit option of the native callback)."""

import warnings

import mujoco
import numpy as np
import pytest
from helpers import assert_close, implicit_square, jittered_states, sequential_states
from mujoco import rollout

from msmtn_mj import Damping, Material, Mesh, SpringModel, add_membrane, membranes_from_model, solve_static
from msmtn_mj.runtime.native import implicit as ni
from msmtn_mj.runtime.native import install_native
from msmtn_mj.runtime.native.layout import CROW
from msmtn_mj.runtime.python.implicit import ImplicitStep, simulate

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)  # the paper's square: total mass 0.01


def _setup(model="msmtn", alpha=20.0, **options):
    return implicit_square(model, MATERIAL, alpha=alpha, **options)


@pytest.mark.parametrize("model", ["msmtn", "msmtn-classic", "msmtn-linear", "vangelder"])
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


def _loaded(cells=6, model="msmtn", **options):
    mesh, fixed, free, masses, kin, nat, step = _setup(model, cells=cells, **options)
    f_ext = np.zeros((mesh.n_vertices, 3))
    centre = mesh.vertex_nearest((0, 0))
    f_ext[centre, 2] = 0.1
    u = solve_static(mesh, MATERIAL, fixed=fixed, loads=f_ext, model=model)
    return mesh, free, masses, nat, step, f_ext, centre, u


def _explicit_limit(masses, free, mesh, x, model="msmtn"):
    """2 / omega_max of the model's mass-scaled exact tangent (dense eigenvalues: an independent reference)."""
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = SpringModel(mesh, MATERIAL, model).tangent(x).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(masses[free], 3)
    return 2.0 / np.sqrt(np.linalg.eigvalsh(k / np.sqrt(np.outer(m, m))).max())


@pytest.mark.parametrize("cg_max", [0, ni.CG_MAX])
def test_at_thirty_times_the_limit_msmtn_settles_on_the_static_solution(cg_max):
    """``msmtn``'s energy is the StVK CST's (bounded below): at 30x and 100x the Euler limit it settles.

    From flat, the point-loaded square settles on solve_static's answer with energies that stay bounded; with the
    modified Newton step (``cg_max=0``, the default) and with conjugate gradients preconditioned by the kept
    factor (their iterations counted).
    """
    mesh, free, masses, nat, step, f_ext, centre, u = _loaded(cg_max=cg_max)
    for factor in (30.0, 100.0):
        step.reset()
        h = factor * _explicit_limit(masses, free, mesh, mesh.vertices + u)
        x, v = simulate(step.effective_forces, mesh.vertices.copy(), np.zeros_like(mesh.vertices), masses, free, h,
                        100, f_ext)  # fmt: skip
        assert_close(x - mesh.vertices, u, 1e-5, f"{factor:g}x limit")
        assert step.stats["negative_energy"] == 0 and step.stats["failed_factorisations"] == 0
        assert nat.energy(x) >= 0.0
        assert (step.stats["cg_iterations"] > 0) == (cg_max > 0)


@pytest.mark.slow
def test_at_thirty_times_the_limit_classic_runs_off_and_its_counters_show_it():
    """The measured limit of ``msmtn-classic``: at 30x the Euler limit, from flat, the run leaves the static solution.

    Its negative springs make its energy unbounded below far from rest (the Python reference runs off too);
    every step then ends at the iteration cap, with slaves it cannot place in its trials.
    """
    mesh, free, masses, nat, step, f_ext, centre, u = _loaded(model="msmtn-classic")
    h = 30.0 * _explicit_limit(masses, free, mesh, mesh.vertices + u, "msmtn-classic")
    x, _ = simulate(step.effective_forces, mesh.vertices.copy(), np.zeros_like(mesh.vertices), masses, free, h,
                    100, f_ext)  # fmt: skip
    stats = step.stats
    assert np.abs(x - mesh.vertices - u).max() > 10.0 * np.abs(u).max()
    assert stats["iterations"] > 0.9 * ni.MAX_NEWTON * stats["steps"] and stats["unconverged_slaves"] > 0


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


def test_a_wrecked_start_gives_finite_forces_and_is_counted():
    """A start the model cannot evaluate: finite forces, no trial it cannot evaluate accepted, counted.

    Two free vertices a micrometre apart: the slaves of their triangles cannot be placed, so neither start can
    be evaluated (the kernel's forces there are finite but meaningless). ``msmtn-classic``: ``msmtn`` has no
    slave to place.
    """
    mesh, fixed, free, masses, kin, nat, step = _setup("msmtn-classic")
    x = mesh.vertices.copy()
    a = mesh.vertex_nearest((0.0, 0.0))
    b = next(j for t in mesh.triangles if a in t for j in t if j != a and j in set(free))
    x[b] = x[a] + 1e-6 * np.array([1.0, 0.3, 0.0])
    f = step.effective_forces(x, np.zeros_like(x), 2e-3)
    assert np.all(np.isfinite(f))
    assert step.stats["infeasible_starts"] == 1 and step.stats["iterations"] == 0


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
    zeros = np.zeros_like(mesh.vertices)
    with pytest.raises(ValueError, match="rows must be finite"):
        step.effective_forces(mesh.vertices, zeros, 1e-3, rows=np.zeros((2, 5)))
    with pytest.raises(ValueError, match="rows must be finite"):
        step.effective_forces(mesh.vertices, zeros, 1e-3, rows=np.full((1, CROW.size), np.nan))
    with pytest.raises(ValueError, match="max_rows"):
        ni.NativeImplicitStep(nat, kin, masses, free, max_rows=-1)
    with pytest.raises(ValueError, match="vertices"):
        ni.NativeImplicitStep(nat, kin, masses, free, solver="sparse-ldl")


# ---------------------------------------------------------------- in MuJoCo, through the native callback


def _scene(dt=0.002, cells=6, alpha=20.0, model="msmtn", damping=None):
    """The paper's square at ``dt``, 0.1 N on the centre vertex, gravity off (as tests/test_callback.py)."""
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, MATERIAL, name="sq", model=model, fixed=mesh.boundary_vertices(),
                 damping=damping or Damping(mass=alpha))  # fmt: skip
    m = spec.compile()
    d = mujoco.MjData(m)
    mems = membranes_from_model(m)
    centre = mesh.vertex_nearest((0.0, 0.0))
    d.xfrc_applied[mems["sq"].plan.body[list(mems["sq"].plan.free).index(centre)], 2] = 0.1
    return mesh, m, d, mems, centre


def test_native_implicit_runs_at_2ms_and_settles_on_the_static_solution():
    """In mj_step at MuJoCo's 2 ms (about 2x the Euler limit) it settles on solve_static's answer."""
    from msmtn_mj.runtime.stability import stable_timestep

    mesh, m, d, mems, centre = _scene()
    assert 0.002 > 1.5 * stable_timestep(mesh, MATERIAL, model="msmtn", fixed=mesh.boundary_vertices()).dt_limit
    loads = np.zeros((mesh.n_vertices, 3))
    loads[centre, 2] = 0.1
    u = solve_static(mesh, MATERIAL, fixed=mesh.boundary_vertices(), loads=loads, model="msmtn")
    with install_native(m, mems, implicit=True) as installed:
        for _ in range(600):  # 1.2 s: msmtn (StVK) is softer than msmtn-classic at this deflection, so it rings longer
            mujoco.mj_step(m, d)
        stats = installed.implicit_stats()
    assert_close(mems["sq"].displacements(d), u, 1e-5, "steady state")
    assert stats["steps"] == 600 and stats["failed_factorisations"] == 0
    assert stats["factorisations"] < 150  # the factor is kept over steps
    assert mujoco.get_mjcb_passive() is None


def test_native_implicit_rollout_equals_sequential_and_mj_forward_changes_nothing():
    """Histories are per MjData and restart on reset; an extra mj_forward changes nothing.

    Rollout on two threads reproduces sequential stepping, each step followed by an mj_forward (a viewer, a
    sensor read).
    """
    mesh, m, d, mems, centre = _scene()
    nbatch, nstep = 3, 30
    initial = jittered_states(m, d, nbatch, np.random.default_rng(4))
    with install_native(m, mems, implicit=True):
        sequential = sequential_states(m, d, initial, nstep, forward=True)
        threads = [mujoco.MjData(m) for _ in range(2)]
        state, _ = rollout.rollout(m, threads, initial, nstep=nstep)
    assert np.abs(sequential[:, -1] - initial).max() > 1e-5  # it moved
    assert_close(state, sequential, 1e-12, "rollout")


def test_native_implicit_is_refused_where_it_cannot_work():
    """What the implicit step cannot integrate is refused by name, through both callbacks.

    RK4 (four callback calls per step), MuJoCo's own flex (no spring model), Kelvin-Voigt damping (explicit, it
    would limit the timestep), masses the step does not know (armature), unknown options.
    """
    from msmtn_mj.runtime.native import Binding, binding_from_membrane
    from msmtn_mj.runtime.python.callback import MembraneForces as python_install

    mesh, m, d, mems, centre = _scene()
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    with pytest.raises(ValueError, match="Euler or implicitfast"):
        install_native(m, mems, implicit=True)
    spec = mujoco.MjSpec()
    add_membrane(spec, mesh, MATERIAL, name="flex", model="mujoco-flex", fixed=mesh.boundary_vertices())
    with warnings.catch_warnings(record=True) as caught:  # MuJoCo's spurious "not rigid" warning is filtered
        mf = spec.compile()
    assert not [w for w in caught if "not rigid" in str(w.message)]
    for install in (install_native, python_install):
        with pytest.raises(ValueError, match="needs a spring model"):
            with install(mf, membranes_from_model(mf), implicit=True):
                pass
    mesh, m, d, mems, centre = _scene(damping=Damping(mass=20.0, strain=1e-4))
    for install in (install_native, python_install):
        with pytest.raises(ValueError, match="Kelvin-Voigt"):
            with install(m, mems, implicit=True):
                pass
    mesh, m, d, mems, centre = _scene()
    with pytest.raises(ValueError, match="unknown implicit options"):
        binding_from_membrane(m, mems["sq"], implicit=True, tol=1e-3)
    with pytest.raises(ValueError, match="max_newton"):
        install_native(m, mems, implicit=True, implicit_options={"max_newton": 0})
    b = binding_from_membrane(m, mems["sq"], implicit=True)
    with pytest.raises(ValueError, match="triangles must be its native model's"):
        Binding(b.native, b.base, b.qadr, b.dofadr, triangles=b.triangles.T[::-1], implicit=b.implicit)
    m.dof_armature[mems["sq"].plan.dof] = 1e-3
    with pytest.raises(ValueError, match="armature"):
        binding_from_membrane(m, mems["sq"], implicit=True)
    assert mujoco.get_mjcb_passive() is None


@pytest.mark.parametrize("model", ["msmtn-linear", "vangelder"])
def test_other_spring_models_at_2ms_settle_where_their_explicit_runs_do(model):
    """msmtn-linear (CST Newton matrix) and vangelder (exact edge tangent) at 2 ms settle as explicit runs do.

    The explicit runs at a tenth of their Euler limit; both for 1.6 s (damped to about 1e-7).
    """
    from msmtn_mj.runtime.stability import stable_timestep

    mesh, m, d, mems, centre = _scene(model=model)
    with install_native(m, mems, implicit=True) as installed:
        for _ in range(800):
            mujoco.mj_step(m, d)
        stats = installed.implicit_stats()
    implicit = mems["sq"].displacements(d)
    limit = stable_timestep(mesh, MATERIAL, model=model, fixed=mesh.boundary_vertices()).dt_limit
    mesh, m, d, mems, centre = _scene(dt=0.1 * limit, model=model)
    with install_native(m, mems):
        for _ in range(int(1.6 / m.opt.timestep)):
            mujoco.mj_step(m, d)
    assert_close(implicit, mems["sq"].displacements(d), 1e-5, model)
    assert (stats["cst_factorisations"] == stats["factorisations"]) == (model == "msmtn-linear")


def test_a_history_goes_on_only_at_the_next_step():
    """The history goes on only at the previous step's time plus the timestep.

    After a reset to new positions (native and Python callbacks), and in a one-thread rollout over states at
    the same or at later times, each step equals a fresh MjData's from that state.
    """
    from msmtn_mj.runtime.python.callback import MembraneForces as python_install

    mesh, m, d, mems, centre = _scene()
    rng = np.random.default_rng(7)
    starts = [0.002 * rng.standard_normal(m.nq) for _ in range(3)]
    times = [0.0, 0.0, 1.0]

    def fresh_step(q, t):
        df = mujoco.MjData(m)
        df.qpos[:], df.time = q, t
        mujoco.mj_step(m, df)
        return df

    for install in (install_native, python_install):
        with install(m, mems, implicit=True):
            for q in starts:
                for _ in range(5):  # a history to forget
                    mujoco.mj_step(m, d)
                ref = fresh_step(q, 0.0).qvel.copy()
                mujoco.mj_resetData(m, d)
                d.xfrc_applied[:] = 0.0
                d.qpos[:] = q
                mujoco.mj_step(m, d)
                # the Python step's Newton tolerance (1e-8) and shared slave warm start leave ~1e-8
                rtol = 1e-12 if install is install_native else 1e-6
                assert_close(d.qvel, ref, rtol, f"{install.__name__} after a reset")
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.zeros((len(starts), mujoco.mj_stateSize(m, spec)))
    for b, (q, t) in enumerate(zip(starts, times)):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.time = q, t
        mujoco.mj_getState(m, d, initial[b], spec)
    with install_native(m, mems, implicit=True):
        state, _ = rollout.rollout(m, [mujoco.MjData(m)], initial, nstep=1)
        for b, (q, t) in enumerate(zip(starts, times)):
            expected = np.zeros(initial.shape[1])
            mujoco.mj_getState(m, fresh_step(q, t), expected, spec)
            assert_close(state[b, 0], expected, 1e-12, f"one-step rollout, state {b} at t = {t}")


def test_pressure_on_a_moving_frame_matches_the_explicit_run():
    """A membrane under pressure on a sliding frame: implicit at 2 ms moves the frame as explicit runs do.

    Native and Python implicit at 2 ms against the explicit run at a tenth of the limit: the pressure's wrench
    reaches the frame, the effective forces' does not.
    """
    from msmtn_mj.runtime.python.callback import MembraneForces as python_install
    from msmtn_mj.runtime.stability import stable_timestep

    def frame_z(dt, install, implicit):
        mesh = Mesh.grid(0.2, 0.2, 4, 4)
        spec = mujoco.MjSpec()
        spec.option.timestep = dt
        spec.option.gravity = [0.0, 0.0, 0.0]
        body = spec.worldbody.add_body(name="frame")
        body.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], damping=0.5)
        body.add_geom(size=[0.05, 0, 0], mass=0.05)
        add_membrane(spec, mesh, MATERIAL, name="sq", model="msmtn", fixed=mesh.boundary_vertices(), parent="frame",
                     damping=Damping(mass=20.0), pressure=5.0)  # fmt: skip
        m = spec.compile()
        d = mujoco.MjData(m)
        mems = membranes_from_model(m)
        with install(m, mems, implicit=implicit) if implicit else install(m, mems):
            for _ in range(int(round(0.2 / dt))):
                mujoco.mj_step(m, d)
        return float(d.qpos[0]), mesh

    _, mesh = frame_z(0.002, install_native, True)
    limit = stable_timestep(mesh, MATERIAL, model="msmtn", fixed=mesh.boundary_vertices()).dt_limit
    explicit, _ = frame_z(0.1 * limit, install_native, False)
    native, _ = frame_z(0.002, install_native, True)
    python, _ = frame_z(0.002, python_install, True)
    assert abs(explicit) > 1e-3  # the pressure pushes the frame
    assert abs(native - explicit) < 2e-2 * abs(explicit)  # backward Euler at 2 ms: O(h) from the explicit run
    assert abs(python - native) < 1e-5 * abs(explicit)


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


def _prestressed_drum():
    """``(mesh, model)``: a 0.5 m disk drum pre-tensioned to 800 Pa, 2 ms, no gravity."""
    mesh = Mesh.disk(0.5, 0.1)
    spec = mujoco.MjSpec()
    spec.option.timestep, spec.option.gravity = 0.002, [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, Material(80000.0, 0.4, 0.001, 10.0), name="d", fixed=mesh.boundary_vertices(),
                 prestress=800.0)  # fmt: skip
    return mesh, spec.compile()


def test_a_prestressed_drum_at_rest_costs_no_newton_iterations():
    """A pre-tensioned drum at its given state is in equilibrium: the step sees it converged.

    There |f| ~ 0 while the gradient is the round-off of large balanced forces; the gradient test alone chased
    it with 14 iterations and factorisations a step; the test's round-off floor (2 E / L) sees it converged.
    """
    mesh, m = _prestressed_drum()
    d = mujoco.MjData(m)
    mems = membranes_from_model(m)
    with install_native(m, mems, implicit=True) as ctx:
        for _ in range(40):
            mujoco.mj_step(m, d)
        stats = ctx.implicit_stats()
    assert stats["iterations"] <= 2 and stats["factorisations"] <= 2 and stats["stalls"] == 0, stats
    assert np.abs(d.qvel).max() < 1e-12
    step = ImplicitStep(mems["d"].elastic, mems["d"].record.masses, free=mems["d"].record.free)  # the reference
    x = np.array(mesh.vertices)
    f = step.effective_forces(x, np.zeros_like(x), 0.002, external=np.zeros_like(x))
    assert step.iterations <= 1
    np.testing.assert_allclose(f, 0.0, atol=1e-9)


def test_a_prestressed_drum_vibrating_slightly_keeps_its_linear_force():
    """A small vibration of a pre-tensioned drum is linear: the step's velocity change scales with its amplitude.

    Its Newton decrement lies far below 1e-13 of the potential (which holds the pre-stress energy) while its
    gradient is far above round-off: a round-off stop on the decrement alone returned no membrane force at all;
    the gradient test's floor must stay below it.
    """
    mesh, m = _prestressed_drum()
    mems = membranes_from_model(m)
    free = mems["d"].record.free
    assert m.nv == 3 * len(free) and np.allclose(m.jnt_axis[2::3], [0.0, 0.0, 1.0])  # x, y, z slides per vertex
    x = np.array(mesh.vertices)
    shape = np.cos(np.pi * np.linalg.norm(x[free, :2], axis=1))  # the drum's first mode, roughly
    changes = {}
    for amp in (1e-3, 1e-7):
        d = mujoco.MjData(m)
        d.qvel[2::3] = amp * shape
        with install_native(m, mems, implicit=True):
            for _ in range(3):
                mujoco.mj_step(m, d)
        changes[amp] = (d.qvel[2::3] - amp * shape) / amp
    assert np.abs(changes[1e-3]).max() > 1e-3  # the membrane does pull the drum back
    np.testing.assert_allclose(changes[1e-7], changes[1e-3], rtol=1e-3)  # the Newton tolerance: ~4e-5
    step = ImplicitStep(mems["d"].elastic, mems["d"].record.masses, free=free)  # the reference
    forces = {}
    for amp in (1e-3, 1e-7):
        v = np.zeros_like(x)
        v[free, 2] = amp * shape
        forces[amp] = step.effective_forces(x, v, 0.002, external=np.zeros_like(x)) / amp
    assert np.abs(forces[1e-3]).max() > 0.0
    fz = {amp: f[:, 2] for amp, f in forces.items()}  # in-plane: second order in the amplitude, and round-off
    np.testing.assert_allclose(fz[1e-7], fz[1e-3], rtol=1e-5, atol=1e-6 * np.abs(fz[1e-3]).max())


def test_a_prestressed_drum_under_its_weight_converges_as_newton_does():
    """Sagging under gravity at 2 ms, the pre-tensioned drum's step takes Newton's few iterations, as the Python one.

    The step's tangent is taken about each triangle's own rest shape (the shrunk one that carries the pre-stress),
    not the given, tensioned mesh: about the given mesh the pre-stress's geometric stiffness (all of a flat drum's
    transverse stiffness) was missing, and every step ran to ``max_newton``.
    """
    from msmtn_mj.runtime.python.callback import MembraneForces as python_install

    mesh, m = _prestressed_drum()
    m.opt.gravity[:] = [0.0, 0.0, -9.81]
    mems = membranes_from_model(m)
    runs = {}
    for install in (install_native, python_install):
        d = mujoco.MjData(m)
        with install(m, mems, implicit=True) as ctx:
            for _ in range(25):
                mujoco.mj_step(m, d)
            if install is install_native:
                stats = ctx.implicit_stats()
        runs[install] = d.qpos.copy()
    assert stats["iterations"] <= 4 * 25, stats  # quadratic convergence: a few iterations a step
    sag = np.abs(runs[python_install]).max()
    assert sag > 1e-4 and np.abs(runs[install_native] - runs[python_install]).max() < 1e-5 * sag


def test_the_steps_tangent_of_a_prestressed_drum_is_its_models():
    """The native step's CST tangent (``msmtn``'s exact one) equals the pre-stressed model's tangent, off rest."""
    from msmtn_mj.runtime.native import tangent as nt
    from msmtn_mj.runtime.native.binding import binding_from_membrane

    mesh, m = _prestressed_drum()
    mem = membranes_from_model(m)["d"]
    step = binding_from_membrane(m, mem, implicit=True).implicit
    x = np.array(mesh.vertices) + 1e-3 * np.random.default_rng(0).standard_normal((mesh.n_vertices, 3))
    n, tri = mesh.n_vertices, mesh.triangles
    dofs = 3 * tri[:, :, None] + np.arange(3)  # (m, 3, 3) the dofs of each corner
    flat = dofs.reshape(len(tri), 9)
    pos = (flat[:, :, None] * 3 * n + flat[:, None, :]).astype(np.int64)  # a dense matrix as the "envelope"
    values = np.zeros(9 * n * n)
    dmat = np.ascontiguousarray(mem.record.material.D).ravel()
    nt.add_cst_tangent(x, np.ascontiguousarray(tri.T).astype(np.int32), step.kv, dmat, pos, values, False)
    expected = mem.elastic.tangent(x).toarray()
    assert_close(values.reshape(3 * n, 3 * n), expected, 1e-10, "tangent about the rest shape")
