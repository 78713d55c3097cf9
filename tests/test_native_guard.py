"""Tests for the guard of runtime/native/callback.py: divergence raised, never hidden, and install misuse refused."""

import ctypes
import warnings

import mujoco
import numpy as np
import pytest
from mujoco import rollout

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import native
from msmtn_mj.runtime.divergence import COLLAPSED_AREA_RATIO, DivergenceError
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.runtime.stability import UnstableTimestepWarning, stable_timestep_for_model
from msmtn_mj.scene.spec import add_membrane

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
#: The issue's promise: an offence is raised within this many steps of the state going wrong.
STEPS = 50
#: Cells per side of the test sheet (8 x 8: 128 triangles, 81 vertices).
CELLS = 8
#: The autoreset bit the contexts set while entered.
AUTORESET = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)

pytestmark = pytest.mark.filterwarnings("ignore:flex 'm' is not rigid")  # MuJoCo's spurious flex warning


def _sheet(model="msmtn", *, pinned=True, pressure=0.0, damping=0.0):
    """The unit square, boundary pinned (or free), the model's timestep set to half the stable estimate."""
    spec = mujoco.MjSpec()
    mesh = Mesh.grid(1.0, 1.0, CELLS, CELLS)
    fixed = mesh.boundary_vertices() if pinned else ()
    add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=fixed, pressure=pressure, damping=damping)
    compiled = spec.compile()
    membranes = membranes_from_model(compiled)
    limit = stable_timestep_for_model(compiled, membranes)["m"].dt_limit
    compiled.opt.timestep = 0.5 * limit
    return compiled, membranes, mesh, limit


def _vertex_qpos(model, membrane):
    """``(n, 3)`` qpos addresses of each vertex's slide joints (``-1`` rows for pinned vertices)."""
    adr = np.full((membrane.mesh.n_vertices, 3), -1)
    adr[membrane.plan.free] = model.jnt_qposadr[membrane.plan.joint]
    return adr


def _place(model, data, membrane, x):
    """Set the free vertices to membrane-frame positions ``x (n, 3)`` (the scene's frame is the world's)."""
    adr = _vertex_qpos(model, membrane)
    free = membrane.plan.free
    data.qpos[adr[free]] = x[free] - membrane.mesh.vertices[free]


def _diverge(model, membranes, data, steps=STEPS, **options):
    """Step inside an installed context until it raises; the DivergenceError (it must come)."""
    with pytest.raises(DivergenceError) as caught:
        with native.install_native(model, membranes, **options):
            for _ in range(steps):
                mujoco.mj_step(model, data)
    err = caught.value
    assert err.membrane == "m" and isinstance(err.element, int) and err.cause  # the likely cause, as an attribute
    assert 0.0 <= err.time <= steps * model.opt.timestep
    assert mujoco.get_mjcb_passive() is None
    assert model.opt.disableflags & AUTORESET == 0  # restored
    return err


@pytest.mark.parametrize("model", ["msmtn", "mujoco-flex"])
def test_ten_times_the_stable_timestep_raises(model):
    """At 10x the estimate the sheet blows up under gravity: raised within 50 steps, naming the timestep."""
    compiled, membranes, _, limit = _sheet(model)
    compiled.opt.timestep = 10.0 * limit
    data = mujoco.MjData(compiled)
    with pytest.warns(UnstableTimestepWarning):
        err = _diverge(compiled, membranes, data)
    assert "exceeds the stable estimate" in str(err) and "'m'" in str(err)
    assert data.time == pytest.approx(STEPS * compiled.opt.timestep)  # not reset to 0 by MuJoCo


def test_the_same_run_at_a_stable_timestep_raises_nothing():
    """Healthy: pressure, damping and 200 steps at half the estimate; nothing recorded, nothing raised."""
    compiled, membranes, _, _ = _sheet(pressure=2.0, damping=1.0)
    data = mujoco.MjData(compiled)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnstableTimestepWarning)
        with native.install_native(compiled, membranes) as forces:
            assert compiled.opt.disableflags & AUTORESET
            for _ in range(200):
                mujoco.mj_step(compiled, data)
            forces.check(data)
    assert forces.failure() is None
    assert np.abs(data.qpos).max() > 1e-3  # it sagged
    assert compiled.opt.disableflags & AUTORESET == 0


def test_a_fully_pre_stretched_start_raises_at_once():
    """Every edge stretched to the model's limit: a stretched triangle, at t = 0.

    3x for ``msmtn`` (made for 100 % strain), 2x for the small-strain models; ``msmtn`` doubled runs on.
    """
    for model, factor in (("msmtn", 3.0), ("msmtn-classic", 2.0)):
        compiled, membranes, mesh, _ = _sheet(model, pinned=False)
        data = mujoco.MjData(compiled)
        _place(compiled, data, membranes["m"], factor * mesh.vertices)
        err = _diverge(compiled, membranes, data)
        assert err.reason == "stretched triangle" and err.time == 0.0
        assert f"{factor:g} x its rest length" in str(err)
    compiled, membranes, mesh, _ = _sheet(pinned=False)
    data = mujoco.MjData(compiled)
    _place(compiled, data, membranes["m"], 2.0 * mesh.vertices)
    with native.install_native(compiled, membranes) as forces:
        mujoco.mj_step(compiled, data)
        assert forces.failure() is None


def test_a_crushed_start_raises_and_adds_nothing():
    """All vertices at one point: a collapsed triangle at t = 0; the membrane adds no force from then on."""
    compiled, membranes, mesh, _ = _sheet(pinned=False)
    data = mujoco.MjData(compiled)
    _place(compiled, data, membranes["m"], np.tile(mesh.vertices.mean(axis=0), (mesh.n_vertices, 1)))
    with pytest.raises(DivergenceError) as caught:
        with native.install_native(compiled, membranes) as forces:
            mujoco.mj_forward(compiled, data)
            with_membrane = data.qfrc_passive.copy()
    assert caught.value.reason == "collapsed triangle" and caught.value.time == 0.0
    assert forces.failure()["value"] < COLLAPSED_AREA_RATIO
    mujoco.mj_forward(compiled, data)  # no callback: MuJoCo's passive forces alone
    np.testing.assert_array_equal(with_membrane, data.qfrc_passive)


def test_a_vertex_pushed_through_the_sheet_raises_at_that_vertex():
    """The centre vertex pushed 0.5 m through the pinned sheet: one of the triangles around it is blamed."""
    compiled, membranes, mesh, _ = _sheet()
    data = mujoco.MjData(compiled)
    centre = int(np.argmin(np.linalg.norm(mesh.vertices - mesh.vertices.mean(axis=0), axis=1)))
    x = mesh.vertices.copy()
    x[centre, 2] -= 0.5
    _place(compiled, data, membranes["m"], x)
    err = _diverge(compiled, membranes, data)
    assert err.reason == "stretched triangle" and err.time == 0.0
    assert centre in mesh.triangles[err.element]


def test_a_huge_pressure_raises():
    """A pressure of 1e12 Pa throws the sheet away within a few steps."""
    compiled, membranes, _, _ = _sheet(pressure=1e12)
    data = mujoco.MjData(compiled)
    err = _diverge(compiled, membranes, data)
    assert err.reason in ("stretched triangle", "exploded position", "non-finite position")
    assert "pressure 1e+12 Pa" in str(err)


def test_the_implicit_step_at_a_hundred_times_the_euler_limit_raises():
    """``msmtn-classic``'s implicit step at 100x the explicit limit, pressed at the centre, runs off: raised.

    (Under its own weight alone it now settles there: the weight enters the step at once,
    ``runtime.python.host_forces``.)
    """
    compiled, membranes, mesh, limit = _sheet("msmtn-classic")
    compiled.opt.timestep = 100.0 * limit
    data = mujoco.MjData(compiled)
    plan = membranes["m"].plan
    data.xfrc_applied[plan.body[list(plan.free).index(mesh.vertex_nearest((0.0, 0.0)))], 2] = -0.1
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnstableTimestepWarning)  # the implicit path does not warn
        err = _diverge(compiled, membranes, data, implicit=True)
    assert "implicit step" in str(err) and "100 x the explicit stable estimate" in str(err)


def test_mujoco_instability_warnings_count_as_divergence():
    """With the guard off, a non-finite velocity still raises through check(data), naming the vertex.

    Without the guard the user's autoreset stands (both backends' rule): MuJoCo resets the state, and its warning
    is what is left to report.
    """
    compiled, membranes, _, _ = _sheet()
    data = mujoco.MjData(compiled)
    mem = membranes["m"]
    vertex = int(mem.plan.free[3])
    data.qvel[compiled.jnt_dofadr[mem.plan.joint[3, 0]]] = np.nan
    with native.install_native(compiled, membranes, guard=False) as forces:
        assert not compiled.opt.disableflags & AUTORESET
        mujoco.mj_step(compiled, data)
        forces.check()  # no record: the checks are off
        with pytest.raises(DivergenceError, match=f"mjWARN_BADQ(VEL|ACC).*starting at vertex {vertex}") as caught:
            forces.check(data)
    assert caught.value.reason.startswith("MuJoCo warning mjWARN_BADQ") and caught.value.membrane == "m"
    assert caught.value.vertex == vertex
    assert np.isfinite(data.qpos).all()  # MuJoCo's reset, which the user left on


def test_an_exception_in_the_block_wins_and_the_context_still_uninstalls():
    """A block that raises something else propagates it; the recorded offence stays readable."""
    compiled, membranes, mesh, _ = _sheet(pinned=False)
    data = mujoco.MjData(compiled)
    _place(compiled, data, membranes["m"], np.zeros((mesh.n_vertices, 3)))
    with pytest.raises(KeyError):
        with native.install_native(compiled, membranes) as forces:
            mujoco.mj_forward(compiled, data)
            raise KeyError("inside")
    assert mujoco.get_mjcb_passive() is None and forces.failure()["reason"] == "collapsed triangle"
    with pytest.raises(DivergenceError):
        forces.check()
    forces.clear_failure()
    forces.check()


def test_rollout_records_in_its_threads_and_check_raises_after():
    """A rollout with one crushed initial state raises after it; the others equal a healthy rollout."""
    compiled, membranes, mesh, _ = _sheet()
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(compiled)
    states = []
    rng = np.random.default_rng(2)
    for crushed in (False, True, False):
        mujoco.mj_resetData(compiled, data)
        x = mesh.vertices + 1e-3 * rng.standard_normal(mesh.vertices.shape)
        _place(compiled, data, membranes["m"], np.zeros_like(x) if crushed else x)
        states.append(np.zeros(mujoco.mj_stateSize(compiled, spec)))
        mujoco.mj_getState(compiled, data, states[-1], spec)
    initial = np.array(states)
    threads = [mujoco.MjData(compiled) for _ in range(2)]
    with native.install_native(compiled, membranes) as forces:
        healthy, _ = rollout.rollout(compiled, threads, initial[[0, 2]], nstep=20)
        forces.check()
        mixed, _ = rollout.rollout(compiled, [threads[0]], initial, nstep=20)  # one thread: crushed, then healthy
        with pytest.raises(DivergenceError, match="collapsed triangle") as caught:
            forces.check()
        assert caught.value.time == 0.0 and forces.failure()["count"] == 1
        forces.clear_failure()
        rollout.rollout(compiled, threads, initial[[1, 1]], nstep=20)  # both threads offend: the first one wins
        record = forces.failure()
        assert record["count"] == 2 and record["reason"] == "collapsed triangle" and record["time"] == 0.0
        forces.clear_failure()
    np.testing.assert_array_equal(mixed[[0, 2]], healthy)  # the crushed state's offence does not leak


# --- misuse ---------------------------------------------------------------------------------------------------


def test_a_second_install_of_the_same_membranes_is_refused():
    """The same handles, new handles of the same model, or one handle twice: refused, the first stays."""
    compiled, membranes, _, _ = _sheet()
    data = mujoco.MjData(compiled)
    with pytest.raises(ValueError, match="given twice"):
        native.install_native(compiled, [membranes["m"], membranes["m"]])
    with native.install_native(compiled, membranes) as first:
        for again in (membranes, membranes_from_model(compiled)):
            with pytest.raises(ValueError, match="'m' is already installed"):
                with native.install_native(compiled, again):
                    pass
        mujoco.mj_step(compiled, data)
        assert first.stats()["calls"] == 1
    assert mujoco.get_mjcb_passive() is None


def test_membranes_of_another_model_are_refused():
    """Handles built for one compiled model cannot be installed on another, even an identical one."""
    compiled, membranes, _, _ = _sheet()
    other, _, _, _ = _sheet()
    with pytest.raises(ValueError, match="another MjModel"):
        native.install_native(other, membranes)


def test_contexts_left_out_of_order_keep_the_others_running():
    """Leaving the outer context first takes only its membranes out; the inner one still acts; all restored."""
    (m1, mem1, _, _), (m2, mem2, _, _) = _sheet(), _sheet("lloyd")
    m2.opt.disableflags |= AUTORESET  # the user's own setting survives
    d1, d2 = mujoco.MjData(m1), mujoco.MjData(m2)

    @ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)
    def user(m, d):
        pass

    mujoco.set_mjcb_passive(user)
    try:
        outer, inner = native.install_native(m1, mem1), native.install_native(m2, mem2)
        outer.__enter__()
        inner.__enter__()
        outer.__exit__(None, None, None)
        assert m1.opt.disableflags & AUTORESET == 0 and m2.opt.disableflags & AUTORESET
        d2.qpos[:] = 0.01 * np.random.default_rng(0).standard_normal(m2.nq)
        mujoco.mj_forward(m1, d1)
        mujoco.mj_forward(m2, d2)
        assert inner.stats()["calls"] == 1 and outer.stats()["calls"] == 0
        np.testing.assert_allclose(d2.qfrc_passive, mem2["m"].qfrc(m2, d2), rtol=1e-9, atol=1e-12)
        assert np.all(d1.qfrc_passive == 0.0)  # the outer membranes are out
        inner.__exit__(None, None, None)
        assert mujoco.get_mjcb_passive() is user
        assert m2.opt.disableflags & AUTORESET  # it was the user's
    finally:
        mujoco.set_mjcb_passive(None)


def test_leaving_twice_is_a_clear_error():
    """A second exit (or an exit without entering) raises ValueError and changes nothing."""
    compiled, membranes, _, _ = _sheet()
    forces = native.install_native(compiled, membranes)
    with pytest.raises(ValueError, match="not installed"):
        forces.__exit__(None, None, None)
    with forces:
        pass
    with pytest.raises(ValueError, match="left already"):
        forces.__exit__(None, None, None)
    assert mujoco.get_mjcb_passive() is None and compiled.opt.disableflags & AUTORESET == 0


def test_an_unstable_timestep_warns_as_the_python_install_does():
    """install_native warns once about a timestep above the estimate, through stability.check_timestep."""
    compiled, membranes, _, limit = _sheet()
    compiled.opt.timestep = 3.0 * limit
    with pytest.warns(UnstableTimestepWarning, match="membrane 'm': timestep"):
        with native.install_native(compiled, membranes):
            pass
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnstableTimestepWarning)
        with native.install_native(compiled, membranes, check_timestep=False):
            pass


def test_non_finite_forces_are_not_added():
    """A NaN velocity under Kelvin–Voigt damping makes the membrane's forces NaN: recorded, none added."""
    from msmtn_mj.damping import Damping

    compiled, membranes, mesh, _ = _sheet(damping=Damping(strain=0.01))
    data = mujoco.MjData(compiled)
    mem = membranes["m"]
    vertex = int(mem.plan.free[10])
    data.qvel[compiled.jnt_dofadr[mem.plan.joint[10, 0]]] = np.nan
    with pytest.raises(DivergenceError, match="non-finite force") as caught:
        with native.install_native(compiled, membranes) as forces:
            mujoco.mj_forward(compiled, data)
            qfrc = data.qfrc_passive.copy()
    near = np.unique(mesh.triangles[(mesh.triangles == vertex).any(axis=1)])
    assert forces.failure()["vertex"] in near and caught.value.element in np.flatnonzero(
        (mesh.triangles == forces.failure()["vertex"]).any(axis=1)
    )
    assert np.all(np.isfinite(qfrc))


def test_clear_failure_lets_a_stopped_membrane_act_again():
    """After an offence at t = 0, clear_failure and a reset to a healthy state: the membrane's forces are back."""
    compiled, membranes, mesh, _ = _sheet(pinned=False)
    data = mujoco.MjData(compiled)
    _place(compiled, data, membranes["m"], np.tile(mesh.vertices.mean(axis=0), (mesh.n_vertices, 1)))
    with native.install_native(compiled, membranes) as forces:
        mujoco.mj_forward(compiled, data)
        assert forces.failure()["reason"] == "collapsed triangle"
        forces.clear_failure()
        mujoco.mj_resetData(compiled, data)  # back to the rest state, still at t = 0
        data.qpos[_vertex_qpos(compiled, membranes["m"])[membranes["m"].plan.free[0], 2]] = 0.01
        mujoco.mj_forward(compiled, data)
        assert forces.failure() is None
        acting = np.abs(data.qfrc_passive).max()
    mujoco.mj_forward(compiled, data)  # the same state without the membrane: no passive force at all
    assert acting > 0.0 and np.abs(data.qfrc_passive).max() == 0.0


def test_the_python_callback_over_the_native_one_is_refused():
    """MembraneForces() of membranes install_native already runs would add their forces twice: refused."""
    compiled, membranes, _, _ = _sheet()
    with native.install_native(compiled, membranes):
        with pytest.raises(ValueError, match="already installed by the native callback"):
            with MembraneForces(compiled, membranes):
                pass
