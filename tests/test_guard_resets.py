"""Tests for the state both callbacks keep per ``mjData`` (runtime/native/guard.py and the two callback.py).

The implicit step's history per ``mjData`` (any number of them, contexts re-entered), the guard's record across
``mj_resetData``, rollouts (the batch member named) and a MuJoCo failure after a divergence.
"""

import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest
from mujoco import rollout

from msmtn_mj.damping import Damping
from msmtn_mj.material import Material, lumped_masses
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import native
from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.runtime.stability import stable_timestep_for_model
from msmtn_mj.scene.spec import add_membrane
from msmtn_mj.statics import solve_static

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
BACKENDS = ["python", "native"]
#: More MjData than the 64 slots the native callback had (the issue's case #70).
MANY = 70
#: Settled within this of the static solution (relative to its largest displacement): the damped transient left.
SETTLED_RTOL = 1e-4

pytestmark = pytest.mark.filterwarnings("ignore:flex 'm' is not rigid")


def _install(backend, model, membranes, **options):
    return (
        native.install_native(model, membranes, **options)
        if backend == "native"
        else MembraneForces(model, membranes, **options)
    )


def _hung(dt=0.004, cells=4):
    """A pinned square under gravity at ``dt`` (well above its Euler limit), mass damped; its static solution."""
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    fixed = mesh.boundary_vertices()
    add_membrane(spec, mesh, MATERIAL, name="m", fixed=fixed, damping=Damping(mass=40.0))
    compiled = spec.compile()
    loads = np.zeros((mesh.n_vertices, 3))
    loads[:, 2] = -9.81 * lumped_masses(mesh, MATERIAL)
    static = solve_static(mesh, MATERIAL, fixed=fixed, loads=loads, model="msmtn")
    return compiled, membranes_from_model(compiled), static


def _sheet():
    """The pinned unit square (8 x 8 cells) at half its stable timestep."""
    spec = mujoco.MjSpec()
    mesh = Mesh.grid(1.0, 1.0, 8, 8)
    add_membrane(spec, mesh, MATERIAL, name="m", fixed=mesh.boundary_vertices())
    compiled = spec.compile()
    membranes = membranes_from_model(compiled)
    limit = stable_timestep_for_model(compiled, membranes)["m"].dt_limit
    compiled.opt.timestep = 0.5 * limit
    return compiled, membranes, mesh, limit


# --- the implicit step's history per mjData -------------------------------------------------------------------


def test_seventy_mjdata_each_keep_their_implicit_history():
    """70 MjData stepped in turn under one native context: the 70th settles as the first, on the static answer."""
    compiled, membranes, static = _hung()
    datas = [mujoco.MjData(compiled) for _ in range(MANY)]
    with native.install_native(compiled, membranes, implicit=True) as forces:
        for _ in range(250):  # 1 s
            for d in datas:
                mujoco.mj_step(compiled, d)
        assert forces.stats()["no_slot"] == 0
    np.testing.assert_array_equal(datas[-1].qpos, datas[0].qpos)
    u = membranes["m"].displacements(datas[-1])
    assert np.abs(u - static).max() <= SETTLED_RTOL * np.abs(static).max()


def test_more_mjdata_than_slots_is_said_with_the_fix():
    """Past max_data the implicit steps run without their history: a RuntimeWarning naming max_data, on leaving."""
    compiled, membranes, _ = _hung()
    datas = [mujoco.MjData(compiled) for _ in range(3)]
    with pytest.warns(RuntimeWarning, match="larger max_data"):
        with native.install_native(compiled, membranes, implicit=True, max_data=2) as forces:
            for d in datas:
                mujoco.mj_step(compiled, d)
            assert forces.stats()["no_slot"] == 1


@pytest.mark.slow
def test_seventy_mjdata_under_the_python_implicit_step_step_alike():
    """The same under the Python implicit step (fewer steps: its cost): the 70th equals the first, bit for bit."""
    compiled, membranes, _ = _hung()
    datas = [mujoco.MjData(compiled) for _ in range(MANY)]
    with MembraneForces(compiled, membranes, implicit=True):
        for _ in range(5):
            for d in datas:
                mujoco.mj_step(compiled, d)
    assert np.abs(datas[0].qpos).max() > 0.0
    np.testing.assert_array_equal(datas[-1].qpos, datas[0].qpos)


def _shaken(dt=0.004):
    """The hung square on a frame that a stiff servo shakes sideways.

    The frame's acceleration reaches the vertices only through the mass matrix, so the implicit step has it from
    its history (nothing of it is known at the passive stage).
    """
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    frame = spec.worldbody.add_body(name="frame", pos=[0, 0, 1])
    frame.add_joint(name="shake", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    frame.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.01], mass=2.0, contype=0, conaffinity=0)
    spec.add_actuator(name="servo", target="shake", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                      gainprm=[400.0] + [0] * 9, biasprm=[0, -400.0, -40.0] + [0] * 7,
                      biastype=mujoco.mjtBias.mjBIAS_AFFINE)  # fmt: skip
    add_membrane(spec, mesh, MATERIAL, name="m", parent="frame", fixed=mesh.boundary_vertices(),
                 damping=Damping(mass=5.0))  # fmt: skip
    compiled = spec.compile()
    return compiled, membranes_from_model(compiled)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("into", ["new", "scratch"])
def test_an_mj_copydata_copy_continues_the_implicit_history(backend, into):
    """A copy taken mid-transient (a new MjData, or an old one copied into) steps exactly as the original does.

    The copy's state is the original's next step (positions x + h v at time t + h), so its step continues the
    original's history instead of starting without one (which put it 4e-5 of the motion off, measured here before
    the change). It must step before the original steps again: then the original's history has moved on.
    """
    compiled, membranes = _shaken()
    original = mujoco.MjData(compiled)
    scratch = mujoco.MjData(compiled)
    with _install(backend, compiled, membranes, implicit=True, check_timestep=False) as forces:
        for k in range(60):
            original.ctrl[0] = 0.05 * np.sin(40.0 * original.time)
            mujoco.mj_step(compiled, original)
            if into == "scratch" and k < 50:  # the scratch runs ahead (a later time): copying goes back
                mujoco.mj_step(compiled, scratch)
        copy = mujoco.MjData(compiled) if into == "new" else scratch
        mujoco.mj_copyData(copy, compiled, original)
        for d in (copy, original):  # the copy first, as a rollout from the current state does
            for _ in range(40):
                d.ctrl[0] = 0.05 * np.sin(40.0 * d.time)
                mujoco.mj_step(compiled, d)
        forces.check(original)
        forces.check(copy)
        if backend == "native":
            assert forces.stats()["continued"] == 1
            scratch_steps = 50 if into == "scratch" else 0  # the scratch's own steps before the copy
            assert forces.implicit_stats()["steps"] == 100 + 40 + scratch_steps  # each MjData counts its own
    motion = np.abs(original.qpos[1:]).max()
    assert np.abs(copy.qpos - original.qpos).max() <= 1e-12 * motion


def test_a_continued_copy_names_its_own_start_and_forgets_a_raised_record():
    """A continued copy is its own run: a divergence there names its start (a rollout member), not the original's.

    And copying a healthy state into an MjData whose divergence was raised lets its membranes act with a clean
    record, as a reset does.
    """
    compiled, membranes = _shaken()
    original = mujoco.MjData(compiled)
    with native.install_native(compiled, membranes, implicit=True, check_timestep=False) as forces:
        for _ in range(60):
            mujoco.mj_step(compiled, original)
        start = np.zeros(mujoco.mj_stateSize(compiled, mujoco.mjtState.mjSTATE_FULLPHYSICS))
        mujoco.mj_getState(compiled, original, start, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        copy = mujoco.MjData(compiled)
        mujoco.mj_copyData(copy, compiled, original)
        mujoco.mj_step(compiled, copy)
        assert forces.stats()["continued"] == 1
        copy.qpos[5] = np.nan
        mujoco.mj_step(compiled, copy)
        with pytest.raises(DivergenceError) as caught:
            forces.check(initial_state=start[None])
        assert caught.value.batch == 0
        mujoco.mj_copyData(copy, compiled, original)  # healthy again: the original's next step
        mujoco.mj_step(compiled, copy)
        forces.check()  # the raised record is forgotten, as after mj_resetData
        mujoco.mj_step(compiled, original)
        forces.check(original)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_state_that_does_not_continue_a_run_starts_its_own_history(backend):
    """A fresh MjData given the original's state nudged by 1e-6 m is not a copy: it starts cold (and differs)."""
    compiled, membranes = _shaken()
    original = mujoco.MjData(compiled)
    with _install(backend, compiled, membranes, implicit=True, check_timestep=False) as forces:
        for _ in range(60):
            original.ctrl[0] = 0.05 * np.sin(40.0 * original.time)
            mujoco.mj_step(compiled, original)
        other = mujoco.MjData(compiled)
        mujoco.mj_copyData(other, compiled, original)
        other.qpos[5] += 1e-6
        mujoco.mj_step(compiled, other)
        forces.check(other)
        if backend == "native":
            assert forces.stats()["continued"] == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_context_entered_around_each_step_settles_on_the_static_answer(backend):
    """A Gym-style env.step(): the context entered around every mj_step; it settles where the static solve does."""
    compiled, membranes, static = _hung(dt=0.02)
    d = mujoco.MjData(compiled)
    for _ in range(150 if backend == "native" else 60):  # 3 s / 1.2 s at 20 ms
        with _install(backend, compiled, membranes, implicit=True):
            mujoco.mj_step(compiled, d)
    u = membranes["m"].displacements(d)
    assert np.abs(u - static).max() <= 1e3 * SETTLED_RTOL * np.abs(static).max()  # 10 %: the 13.5 % case fails
    with _install(backend, compiled, membranes, implicit=True):  # and a little longer, closer
        for _ in range(100):
            mujoco.mj_step(compiled, d)
    for _ in range(50):
        with _install(backend, compiled, membranes, implicit=True):
            mujoco.mj_step(compiled, d)
    u = membranes["m"].displacements(d)
    assert np.abs(u - static).max() <= 10 * SETTLED_RTOL * np.abs(static).max()


# --- the guard's record across resets, rollouts and MuJoCo failures -------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_reset_after_a_divergence_lets_check_pass_again(backend):
    """A learning loop: diverge, catch, reset, run at a stable timestep: check() passes and the forces act."""
    compiled, membranes, _, limit = _sheet()
    d = mujoco.MjData(compiled)
    d.qvel[:] = np.random.default_rng(0).normal(scale=1e-2, size=compiled.nv)
    with _install(backend, compiled, membranes, check_timestep=False) as forces:
        compiled.opt.timestep = 10.0 * limit
        with pytest.raises(DivergenceError):
            for _ in range(200):
                mujoco.mj_step(compiled, d)
                forces.check()
        compiled.opt.timestep = 0.5 * limit
        mujoco.mj_resetData(compiled, d)
        d.qpos[2] = 0.01
        for _ in range(20):
            mujoco.mj_step(compiled, d)
            forces.check(d)
        assert np.all(np.isfinite(d.qpos)) and np.abs(d.qfrc_passive).max() > 0.0


def _states(compiled, membranes, mesh):
    """Three rollout initial states, member 1 crushed onto one point."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(compiled)
    rng = np.random.default_rng(2)
    states = []
    plan = membranes["m"].plan
    adr = compiled.jnt_qposadr[plan.joint[:, 0]][:, None] + np.arange(3)
    for crushed in (False, True, False):
        mujoco.mj_resetData(compiled, data)
        x = mesh.vertices + 1e-3 * rng.standard_normal(mesh.vertices.shape)
        if crushed:
            x = np.zeros_like(x)
        data.qpos[adr] = x[plan.free] - mesh.vertices[plan.free]
        states.append(np.zeros(mujoco.mj_stateSize(compiled, spec)))
        mujoco.mj_getState(compiled, data, states[-1], spec)
    return np.array(states)


def test_a_native_rollout_failure_names_the_batch_member_and_time():
    """After mujoco.rollout the native error names member 1 (the crushed one) and its time; without the states, how."""
    compiled, membranes, mesh, _ = _sheet()
    initial = _states(compiled, membranes, mesh)
    threads = [mujoco.MjData(compiled) for _ in range(2)]
    with native.install_native(compiled, membranes) as forces:
        rollout.rollout(compiled, threads, initial, nstep=20)
        with pytest.raises(DivergenceError, match=r"in rollout batch member 1 \(it started at t = 0 s\)") as caught:
            forces.check(initial_state=initial)
        assert caught.value.batch == 1 and caught.value.time == 0.0
        with pytest.raises(DivergenceError, match=r"pass check\(initial_state=...\)"):
            forces.check()
        forces.clear_failure()


_PY_ROLLOUT = textwrap.dedent(
    """
    import warnings
    import mujoco, numpy as np
    from mujoco import rollout
    from msmtn_mj import Material, Mesh
    from msmtn_mj.runtime.python.callback import MembraneForces
    from msmtn_mj.runtime.membrane import membranes_from_model
    from msmtn_mj.runtime.divergence import DivergenceError
    from msmtn_mj.scene.spec import add_membrane

    warnings.simplefilter("ignore")
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    spec.option.timestep = 0.001  # half its stable estimate
    add_membrane(spec, mesh, Material(80000.0, 0.4, 0.001, 10.0), name="m", fixed=mesh.boundary_vertices())
    m = spec.compile()
    membranes = membranes_from_model(m)
    plan = membranes["m"].plan
    adr = m.jnt_qposadr[plan.joint[:, 0]][:, None] + np.arange(3)
    datas = [mujoco.MjData(m) for _ in range(2)]
    spec_ = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.zeros((3, mujoco.mj_stateSize(m, spec_)))
    for i in range(3):
        mujoco.mj_resetData(m, datas[0])
        if i == 2:  # only member 2 is crushed onto one point: its triangles collapse
            datas[0].qpos[adr] = -mesh.vertices[plan.free]
        mujoco.mj_getState(m, datas[0], states[i], spec_)
    with MembraneForces(m, membranes) as forces:
        rollout.rollout([m] * 3, datas, states, nstep=50)
        try:
            forces.check(initial_state=states)
        except DivergenceError as err:
            print("member", err.batch, "|", err)
    """
)


def test_a_python_rollout_failure_names_the_batch_member(tmp_path):
    """The same through the Python callback (in a subprocess: rollout threads): member 2 named, with its start."""
    result = subprocess.run([sys.executable, "-c", _PY_ROLLOUT], capture_output=True, text=True, cwd=tmp_path,
                            timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert "member 2 |" in result.stdout and "rollout batch member 2 that started at t = 0 s" in result.stdout


@pytest.mark.parametrize("model", ["mujoco-flex", "msmtn"])
def test_a_mujoco_failure_after_a_divergence_keeps_the_divergence(model):
    """MuJoCo fails (a FatalError, as its stack overflow) after the guard recorded one: DivergenceError, from it."""
    compiled, membranes, _, limit = _sheet() if model == "msmtn" else (None, None, None, None)
    if model == "mujoco-flex":
        spec = mujoco.MjSpec()
        mesh = Mesh.grid(1.0, 1.0, 8, 8)
        add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=mesh.boundary_vertices())
        compiled = spec.compile()
        membranes = membranes_from_model(compiled)
        limit = stable_timestep_for_model(compiled, membranes)["m"].dt_limit
    compiled.opt.timestep = 10.0 * limit
    d = mujoco.MjData(compiled)
    d.qvel[:] = np.random.default_rng(0).normal(scale=1e-2, size=compiled.nv)
    with pytest.raises(DivergenceError) as caught:
        with native.install_native(compiled, membranes, check_timestep=False) as forces:
            while forces.failure() is None and d.time < 1.0:
                mujoco.mj_step(compiled, d)
            raise mujoco.FatalError("mj_stackAlloc: stack overflow (max = 1000000, available = 0)")
    assert isinstance(caught.value.__cause__, mujoco.FatalError)
    assert caught.value.membrane == "m"


@pytest.mark.parametrize("backend", ["native", "python"])
def test_a_fresh_mjdata_per_episode_is_let_go(backend):
    """Checked once each inside one context, 200 episodes' MjData: the context does not keep them all alive."""
    import gc
    import weakref

    from msmtn_mj.runtime.divergence import MAX_WATCHES

    compiled, membranes, _, _ = _sheet()
    refs = []
    with _install(backend, compiled, membranes) as forces:
        for _ in range(200):
            data = mujoco.MjData(compiled)
            mujoco.mj_step(compiled, data)
            forces.check(data) if backend == "native" else None  # the Python callback watches inside the step
            refs.append(weakref.ref(data))
            del data
        gc.collect()
        alive = sum(r() is not None for r in refs)
        assert alive <= MAX_WATCHES, alive
        assert refs[0]() is None  # the first episode's data is gone
