"""No silent failure on the Python path: callback.py's guard, simulation.py's checks, ``msmtn-mj run``'s exit.

Every divergence case must raise :class:`~msmtn_mj.runtime.divergence.DivergenceError` (or make the command exit
non-zero with a one-line ``error:``) within :data:`WITHIN` steps of going wrong; MuJoCo's automatic reset, which
puts a blown-up state back to ``qpos0`` at time 0, must not hide one; a healthy run raises nothing.
"""

import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest

from msmtn_mj import Material, Mesh
from msmtn_mj.app.runner import RunError, Simulation, run_scene
from msmtn_mj.runtime.divergence import DivergenceError, StateWatch
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.runtime.stability import UnstableTimestepWarning, stable_timestep_for_model
from msmtn_mj.scene.spec import add_membrane

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "models" / "square_membrane" / "scene.xml"
MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
#: The issue's bar: a divergence is reported within this many steps of going wrong.
WITHIN = 50
#: Energy of a damped implicit run may exceed its start by round-off of the Newton solve only.
_ENERGY_RTOL = 1e-6
AUTORESET = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def square(model="msmtn", *, fixed=True, factor=0.5, cells=6, **options):
    """The unit square, edges held (or all free), no gravity, at ``factor`` times its stable timestep.

    Returns ``(MjModel, {name: Membrane}, Mesh, stable timestep)``.
    """
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    held = mesh.boundary_vertices() if fixed else []
    add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=held, **options)
    m = spec.compile()
    membranes = membranes_from_model(m)
    limit = float(stable_timestep_for_model(m, membranes)["m"].dt_limit)
    m.opt.timestep = factor * limit
    return m, membranes, mesh, limit


def place(m, d, membrane, x):
    """Move the free vertices to ``x`` (``(n, 3)``, membrane frame = world here) through their slide joints."""
    mujoco.mj_forward(m, d)
    now = membrane.positions(d)
    d.qpos[membrane.plan.dof.ravel()] += (x[membrane.plan.free] - now[membrane.plan.free]).ravel()
    mujoco.mj_forward(m, d)


def steps_to_divergence(m, membranes, d, *, implicit=False, steps=WITHIN):
    """The step at which the guarded run raised, and the error; fails the test if it ran ``steps`` quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnstableTimestepWarning)
        with pytest.raises(DivergenceError) as info:
            with MembraneForces(m, membranes, implicit=implicit):
                for k in range(steps):
                    mujoco.mj_step(m, d)
    return k, info.value


def assert_names_the_membrane(err, mesh):
    """The error names the membrane, a triangle, a vertex of it and the time, and is one line."""
    assert err.membrane == "m" and "membrane 'm'" in str(err)
    assert err.element is not None and 0 <= err.element < mesh.n_triangles
    assert err.vertex is not None and 0 <= err.vertex < mesh.n_vertices
    assert np.isfinite(err.time) and "\n" not in str(err)


def kick(m, d, scale=1e-3, seed=0):
    """A small seeded random velocity: something for an instability to grow from."""
    d.qvel[:] = np.random.default_rng(seed).normal(scale=scale, size=m.nv)


# --- divergence cases --------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["msmtn", "fem", "mujoco-flex"])
def test_ten_times_the_stable_timestep_raises(model):
    """At 10x the stable estimate every model (MuJoCo's own flex too) raises, naming the timestep as cause."""
    m, membranes, mesh, limit = square(model, factor=10.0)
    d = mujoco.MjData(m)
    kick(m, d)
    k, err = steps_to_divergence(m, membranes, d)
    assert k < WITHIN
    assert_names_the_membrane(err, mesh)
    assert "timestep" in err.cause and f"{10 * limit:.3g}" in err.cause
    assert np.all(np.isfinite(d.qpos)) or err.reason.startswith("MuJoCo")  # never a NaN handed back quietly


@pytest.mark.parametrize("model", ["msmtn", "fem", "mujoco-flex"])
def test_a_100_percent_prestretched_start_raises(model):
    """A free membrane started at twice its size (Green strain 1.5) at its rest-state timestep raises."""
    m, membranes, mesh, _ = square(model, fixed=False)
    d = mujoco.MjData(m)
    place(m, d, membranes["m"], 2.0 * mesh.vertices)
    k, err = steps_to_divergence(m, membranes, d)
    assert k < WITHIN
    assert_names_the_membrane(err, mesh)
    assert "strain" in err.cause


@pytest.mark.parametrize("model", ["msmtn", "fem", "mujoco-flex"])
def test_a_vertex_pushed_through_raises(model):
    """The centre vertex pushed in-plane through three rings of its neighbours raises."""
    m, membranes, mesh, _ = square(model)
    d = mujoco.MjData(m)
    x = mesh.vertices.copy()
    centre = int(np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1)))
    x[centre, 0] += 0.5  # three edge lengths (1/6 each)
    place(m, d, membranes["m"], x)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # inverted triangles are reported by a warning first
        k, err = steps_to_divergence(m, membranes, d)
    assert k < WITHIN
    assert_names_the_membrane(err, mesh)


@pytest.mark.parametrize("model", ["msmtn", "fem", "mujoco-flex"])
def test_a_crushed_start_raises_at_the_first_step(model):
    """All vertices coincident: a collapsed triangle at the first call."""
    m, membranes, mesh, _ = square(model, fixed=False)
    d = mujoco.MjData(m)
    place(m, d, membranes["m"], np.zeros_like(mesh.vertices))
    k, err = steps_to_divergence(m, membranes, d)
    assert k == 0 and err.reason == "collapsed triangle"
    assert_names_the_membrane(err, mesh)


def test_pressure_1e12_raises_naming_the_pressure():
    """A pressure of 1e12 Pa raises before its forces reach MuJoCo, the pressure named as the cause."""
    m, membranes, mesh, _ = square(pressure=1e12)
    d = mujoco.MjData(m)
    k, err = steps_to_divergence(m, membranes, d)
    assert k == 0 and err.reason == "exploding force"
    assert "pressure" in err.cause
    assert d.warning[BADQACC].number == 0  # caught before MuJoCo saw it


@pytest.mark.slow
def test_implicit_step_at_100x_is_either_sound_or_raises():
    """The Python implicit step at 100x the Euler limit stays sound: damped, its energy never exceeds the start.

    Nothing is reported because nothing went wrong: no MuJoCo warning, time advanced step by step, the motion
    and elastic energy below the initial kinetic energy (backward Euler with damping only dissipates).
    """
    m, membranes, mesh, _ = square(factor=100.0, damping=5.0)
    mem = membranes["m"]
    d = mujoco.MjData(m)
    kick(m, d, scale=0.1)
    mujoco.mj_forward(m, d)
    start = 0.5 * float(np.sum(mem.plan.dof_mass(m).ravel() * d.qvel[mem.plan.dof.ravel()] ** 2))
    n = 2 * WITHIN
    with MembraneForces(m, membranes, implicit=True):
        for k in range(n):
            mujoco.mj_step(m, d)
            kinetic = 0.5 * float(np.sum(mem.plan.dof_mass(m).ravel() * d.qvel[mem.plan.dof.ravel()] ** 2))
            assert kinetic + mem.energy(d) <= start * (1 + _ENERGY_RTOL), f"energy grew at step {k}"
    assert d.time == pytest.approx(n * m.opt.timestep) and not d.warning[BADQACC].number


def test_implicit_step_at_100x_with_pressure_1e12_raises():
    """The implicit step does not hide an absurd load: pressure 1e12 Pa at 100x raises within the limit."""
    m, membranes, mesh, _ = square(factor=100.0, damping=5.0, pressure=1e12)
    d = mujoco.MjData(m)
    k, err = steps_to_divergence(m, membranes, d, implicit=True)
    assert k < WITHIN
    assert_names_the_membrane(err, mesh)


# --- MuJoCo's automatic reset ------------------------------------------------------------------------------


def test_autoreset_is_off_while_guarded_and_restored():
    """guard=True switches MuJoCo's automatic reset off on the model and puts the flag back on exit."""
    m, membranes, _, _ = square()
    assert not m.opt.disableflags & AUTORESET
    with MembraneForces(m, membranes):
        assert m.opt.disableflags & AUTORESET
    assert not m.opt.disableflags & AUTORESET
    m.opt.disableflags |= AUTORESET  # the user's own choice survives
    with MembraneForces(m, membranes):
        pass
    assert m.opt.disableflags & AUTORESET
    m.opt.disableflags &= ~AUTORESET
    with MembraneForces(m, membranes, guard=False):
        assert not m.opt.disableflags & AUTORESET


def test_a_blow_up_outside_the_membranes_is_reported_not_reset():
    """A NaN force on a non-membrane dof (another callback's): MuJoCo's warning raises at the next step.

    Without the guard MuJoCo resets the state (time goes back to 0) and the run goes on as if nothing happened.
    """
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    ball = spec.worldbody.add_body(name="ball", pos=[0, 0, 1])
    ball.add_joint(name="slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    ball.add_geom(size=[0.05, 0, 0], mass=1.0)
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    add_membrane(spec, mesh, MATERIAL, name="m", fixed=mesh.boundary_vertices())
    m = spec.compile()
    m.opt.timestep = 1e-4
    membranes = membranes_from_model(m)
    ball_dof = int(m.jnt_dofadr[m.joint("slide").id])

    def poison(_m, d):
        if d.time > 5e-4:
            d.qfrc_passive[ball_dof] = np.nan

    def run(guard):
        d = mujoco.MjData(m)
        mujoco.set_mjcb_passive(poison)
        try:
            with MembraneForces(m, membranes, guard=guard):
                for _ in range(20):
                    mujoco.mj_step(m, d)
        finally:
            mujoco.set_mjcb_passive(None)
        return d

    unguarded = run(guard=False)  # the old behaviour: reset, no error, time back near 0
    assert unguarded.warning[BADQACC].number > 0 and unguarded.time < 20 * 1e-4
    with pytest.raises(DivergenceError, match="not a membrane vertex") as info:
        run(guard=True)
    assert info.value.reason == "MuJoCo warning mjWARN_BADQACC" and info.value.time == pytest.approx(6e-4)


def test_state_watch_sees_an_automatic_reset_and_forgives_a_user_reset():
    """StateWatch: MuJoCo's reset (a warning, time back) is an event; mj_resetData by the user is not."""
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="slide"/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    d = mujoco.MjData(m)
    for _ in range(3):
        mujoco.mj_step(m, d)
    watch = StateWatch(d)
    mujoco.mj_resetData(m, d)  # the user's reset: counters cleared, time 0
    assert watch.check(d) is None
    mujoco.mj_step(m, d)
    assert watch.check(d) is None  # a healthy step
    d.qvel[0] = np.inf
    mujoco.mj_step(m, d)  # MuJoCo warns and resets to qpos0, time 0
    assert d.time < 2 * m.opt.timestep
    name, dof, before, went_back = watch.check(d)
    assert name == "mjWARN_BADQVEL" and dof == 0 and went_back and before == pytest.approx(m.opt.timestep)
    assert watch.check(d) is None  # one report per event


def test_a_user_reset_inside_a_guarded_run_is_no_divergence():
    """mj_resetData between guarded steps starts over without an error."""
    m, membranes, _, _ = square()
    d = mujoco.MjData(m)
    kick(m, d)
    with MembraneForces(m, membranes) as forces:
        for _ in range(5):
            mujoco.mj_step(m, d)
        mujoco.mj_resetData(m, d)
        for _ in range(5):
            mujoco.mj_step(m, d)
        forces.check(d)
    assert d.time == pytest.approx(5 * m.opt.timestep)


# --- misuse ------------------------------------------------------------------------------------------------


def test_divergence_error_keeps_its_constructor():
    """The old keyword constructor still works; vertex and cause are optional keywords."""
    old = DivergenceError("x", membrane="a", element=3, time=0.5, reason="energy")
    assert (old.membrane, old.element, old.time, old.reason, old.vertex, old.cause) == ("a", 3, 0.5, "energy", None, "")
    new = DivergenceError("x", membrane="a", element=None, time=0.0, reason="r", vertex=7, cause="contact")
    assert new.vertex == 7 and new.cause == "contact"


def test_contexts_left_out_of_order_keep_the_other_acting():
    """Entering A then B and leaving A first leaves B installed and acting, and nothing after B exits."""
    m1, h1, _, _ = square()
    m2, h2, _, _ = square()
    d1, d2 = mujoco.MjData(m1), mujoco.MjData(m2)
    for m, d in ((m1, d1), (m2, d2)):
        kick(m, d, scale=0.1)
    a, b = MembraneForces(m1, h1), MembraneForces(m2, h2)
    a.__enter__()
    b.__enter__()
    a.__exit__(None, None, None)
    assert mujoco.get_mjcb_passive() is b
    mujoco.mj_forward(m2, d2)
    assert np.abs(d2.qfrc_passive).max() > 0.0  # B still drives its membrane
    mujoco.mj_forward(m1, d1)
    np.testing.assert_array_equal(d1.qfrc_passive, 0.0)  # A's no longer acts
    b.__exit__(None, None, None)
    assert mujoco.get_mjcb_passive() is None


def test_leaving_twice_is_an_error_that_leaves_the_callback_alone():
    """A second exit raises and does not touch what is installed."""
    m, membranes, _, _ = square()

    def user(_m, _d):
        pass

    ctx = MembraneForces(m, membranes)
    with ctx:
        pass
    mujoco.set_mjcb_passive(user)
    with pytest.raises(RuntimeError, match="not installed"):
        ctx.__exit__(None, None, None)
    assert mujoco.get_mjcb_passive() is user
    mujoco.set_mjcb_passive(None)


@pytest.mark.parametrize("dt", [0.0, -1e-3])
def test_a_non_positive_timestep_is_refused(dt):
    """`install` refuses a timestep <= 0 before anything runs."""
    m, membranes, _, _ = square()
    m.opt.timestep = dt
    with pytest.raises(ValueError, match="timestep"):
        with MembraneForces(m, membranes):
            pass


_ROLLOUT_SETUP = textwrap.dedent(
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
    spec.option.timestep = 0.02  # 10x its stable estimate
    add_membrane(spec, mesh, Material(80000.0, 0.4, 0.001, 10.0), name="m", fixed=mesh.boundary_vertices())
    m = spec.compile()
    datas = [mujoco.MjData(m) for _ in range(2)]  # two threads
    datas[0].qvel[:] = np.random.default_rng(0).normal(scale=1e-2, size=m.nv)
    state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, datas[0], state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    """
)
_ROLLOUT_SCRIPT = _ROLLOUT_SETUP + textwrap.dedent(
    """\
    try:
        with MembraneForces(m, membranes_from_model(m)):
            rollout.rollout([m] * 4, datas, np.tile(state, (4, 1)), nstep=50)
            print("rollout returned")
    except DivergenceError as err:
        print("DivergenceError after the rollout:", err.membrane, err.reason)
    print("alive")
    """
)


def test_a_guard_failing_inside_rollout_threads_is_raised_after_it(tmp_path):
    """A guard raising in mujoco.rollout's threads does not end the process: it is raised on leaving the context.

    Run in a child process: before, MuJoCo ended the process ("ERROR: Python exception raised").
    """
    result = subprocess.run(
        [sys.executable, "-c", _ROLLOUT_SCRIPT], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "rollout returned" in result.stdout
    assert "DivergenceError after the rollout: m exploding force" in result.stdout
    assert result.stdout.rstrip().endswith("alive")


# --- Simulation and the command line -----------------------------------------------------------------------


def scene_with_timestep(tmp_path, timestep: str, steps: int = 3000) -> Path:
    """The bundled square scene with another ``<option timestep>`` (and steps), written to ``tmp_path``."""
    text = SQUARE.read_text().replace('timestep="0.0004"', f'timestep="{timestep}"')
    assert f'timestep="{timestep}"' in text
    path = tmp_path / "scene.xml"
    path.write_text(text.replace("steps=3000", f"steps={steps}"))
    return path


def msmtn_mj(*args, cwd) -> subprocess.CompletedProcess:
    """``python -m msmtn_mj ARGS`` in a fresh process, from ``cwd``."""
    return subprocess.run(
        [sys.executable, "-m", "msmtn_mj", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def assert_one_line_error(result, *needles):
    """Exit status non-zero, the last stderr line ``... error: ...`` holding ``needles``, no traceback."""
    assert result.returncode != 0, result.stdout[-1000:]
    last = result.stderr.strip().splitlines()[-1]
    assert " error: " in last and "Traceback" not in result.stderr, result.stderr[-2000:]
    for needle in needles:
        assert needle in last, last


@pytest.mark.parametrize("timestep", ["0", "-0.001"])
def test_a_scene_with_a_non_positive_timestep_is_refused(tmp_path, cli, timestep):
    """Simulation raises before stepping; ``msmtn-mj run`` says so in one line from another folder."""
    path = scene_with_timestep(tmp_path, timestep)
    with pytest.raises(RunError, match="timestep"):
        Simulation(path, callback="python")
    assert_one_line_error(cli("run", path.name, "--quiet", "--callback", "python", cwd=tmp_path), "timestep")


@pytest.mark.slow
def test_a_diverging_scene_raises_in_simulation_and_fails_the_command(tmp_path):
    """The square at 25x its timestep (10x+ its estimate): DivergenceError, and exit non-zero with one line."""
    path = scene_with_timestep(tmp_path, "0.01", steps=WITHIN)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnstableTimestepWarning)
        with pytest.raises(DivergenceError), Simulation(path, callback="python") as sim:
            sim.step(WITHIN)
    assert sim.data.time < WITHIN * 0.01
    assert_one_line_error(msmtn_mj("run", path.name, "--quiet", "--callback", "python", cwd=tmp_path), "diverged")


@pytest.mark.slow
def test_a_diverging_scene_fails_the_command_with_the_default_callback(tmp_path):
    """The same with the callback ``auto`` picks (the native one where available): never a summary."""
    path = scene_with_timestep(tmp_path, "0.01", steps=WITHIN)
    result = msmtn_mj("run", path.name, "--quiet", cwd=tmp_path)
    assert_one_line_error(result, "diverged")
    assert "simulated" not in result.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["conditioning", "--poisson", "0.5"], "--poisson"),
        (["conditioning", "--poisson", "-1"], "--poisson"),
        (["run", "missing.xml"], "missing.xml"),
        (["run", "scene.xml", "--steps", "many"], "--steps"),
        (["run", "scene.xml", "--callback", "fast"], "--callback"),
        (["run", "scene.xml", "--bogus"], "--bogus"),
    ],
)
def test_bad_input_is_a_one_line_error(tmp_path, cli, args, needle):
    """Bad options and files exit non-zero with one ``error:`` line naming what was wrong (in process)."""
    scene_with_timestep(tmp_path, "0.0004")
    assert_one_line_error(cli(*args, cwd=tmp_path), needle)


def test_a_bad_directive_is_a_one_line_error(tmp_path, cli):
    """An unknown run directive in the scene: one line naming it."""
    path = scene_with_timestep(tmp_path, "0.0004")
    path.write_text(path.read_text().replace("steps=3000", "steps=3 wobble=1"))
    assert_one_line_error(cli("run", path.name, "--quiet", "--callback", "python", cwd=tmp_path), "wobble")


def test_a_healthy_run_raises_nothing_and_reports_what_ran():
    """The bundled square, 200 steps: no error, and the summary's steps, time and deflection are this run's."""
    summary = run_scene(SQUARE, steps=200, progress=False, callback="python")
    assert summary["steps"] == 200 and summary["warnings"] == {}
    assert summary["sim_time"] == pytest.approx(200 * 0.0004)  # the scene's timestep, read from its file
    with Simulation(SQUARE, callback="python") as sim:
        sim.step(200)
        mujoco.mj_forward(sim.model, sim.data)  # positions of the final state, as the summary takes them
        expected = float(np.linalg.norm(sim.membranes["square"].displacements(sim.data), axis=1).max())
    assert summary["membranes"]["square"]["deflection"] == pytest.approx(expected, rel=1e-12)
    assert 0.01 < expected < 0.2  # 0.1 N on a 1 m drum of E t = 80 N/m: centimetres, not a reset's 1e-7 m


_ROLLOUT_AGAIN_SCRIPT = _ROLLOUT_SETUP + textwrap.dedent(
    """\
    with MembraneForces(m, membranes_from_model(m)) as forces:
        rollout.rollout([m] * 4, datas, np.tile(state, (4, 1)), nstep=50)
        try:
            forces.check()
        except DivergenceError as err:
            print("raised:", err.reason)
        for d in datas:  # the same MjData, reset and displaced: its membrane must act again
            mujoco.mj_resetData(m, d)
            d.qpos[2] = 0.01
            mujoco.mj_forward(m, d)
            print("acting:", bool(np.abs(d.qfrc_passive).max() > 0))
    """
)


def test_after_a_rollout_failure_is_raised_the_membranes_act_again(tmp_path):
    """Once check() raised a rollout thread's failure, the MjData it happened on get the membrane forces again."""
    result = subprocess.run(
        [sys.executable, "-c", _ROLLOUT_AGAIN_SCRIPT], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "raised: exploding force" in result.stdout
    assert result.stdout.count("acting: True") == 2 and "acting: False" not in result.stdout


@pytest.mark.slow
def test_a_free_sheet_falling_far_is_not_an_explosion():
    """A sheet with no fixed vertex falls 70 of its diameters under gravity: a rigid drift, no DivergenceError."""
    mesh = Mesh.grid(0.05, 0.05, 3, 3)
    spec = mujoco.MjSpec()
    spec.option.timestep = 5e-4
    add_membrane(spec, mesh, Material(1e4, 0.3, 1e-3, 100.0), name="m")
    m = spec.compile()
    membranes = membranes_from_model(m)
    d = mujoco.MjData(m)
    with MembraneForces(m, membranes):
        while d.time < 1.0:  # falls g t^2 / 2 = 4.9 m, 70 diameters
            mujoco.mj_step(m, d)
    fallen = -membranes["m"].displacements(d)[:, 2].mean()
    assert fallen == pytest.approx(0.5 * 9.81 * d.time**2, rel=0.02)
