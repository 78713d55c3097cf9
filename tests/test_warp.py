"""Tests for msmtn_mj.warp: membranes in MuJoCo Warp's batched worlds, on Warp's CPU device.

The reference is the numba passive callback on MuJoCo C (``install_native``, float64), an independent
implementation on another engine. The first Warp step compiles MuJoCo Warp's kernels (a minute or more on 2
cores, cached on disk after), so the module holds few tests and shares one batch of runs between two of them.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

mjw = pytest.importorskip("mujoco_warp")
wp = pytest.importorskip("warp")

import mujoco  # noqa: E402

import msmtn_mj  # noqa: E402
from msmtn_mj import warp as msmtn_warp  # noqa: E402
from msmtn_mj.runtime import loading  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "models"
NWORLD = 8
STEPS = 400
RECORD_EVERY = 20
#: The issue's bound on the motion, relative to the peak displacement: float32 positions and forces against
#: float64 (measured about 3e-7 on the square, 1e-5 on the held sheet).
MOTION_RTOL = 1e-3
#: Worlds given the same inputs: the same kernels on the same data, so any difference is a mixing of worlds.
WORLDS_RTOL = 1e-6
#: One force evaluation, float32 against float64: a few float32 roundings of the largest force.
FORCE_RTOL = 1e-5
#: Stresses from float32 slide coordinates (displacements, float32-rounded; rest positions in float64): measured
#: 3e-8 of the largest stress, bounded at a few float32 roundings.
STRESS_RTOL = 1e-6
#: The world the guard test makes diverge.
DIVERGING_WORLD = 3
#: Replays of the captured step (the same launches on the same data: equal to the eager steps bit for bit).
GRAPH_STEPS = 50
#: Per-world follower pressures of the sweep (Pa; the centre load of 0.1 N spread on the unit square is 0.1 Pa).
PRESSURES = np.array([0.0, 0.05, -0.1, 0.2, 0.0, 0.1, -0.05, 0.15])
#: Per-world Young's modulus scales of the sweep.
YOUNG = np.array([1.0, 1.0, 0.5, 2.0, 1.5, 1.0, 0.8, 1.2])
#: Per-world mass-damping scales of the sweep (the scene's damping_mass is 30).
DAMPING = np.array([1.0, 0.5, 1.0, 2.0, 1.0, 0.25, 1.5, 1.0])


@dataclass
class Case:
    """A bundled scene, changes to its membrane declaration, and the constant inputs of a run."""

    scene: str
    fields: dict = field(default_factory=dict)
    xfrc: tuple = ()  # (body name, (6,) wrench)
    ctrl: float | None = None

    def load(self, **fields):
        """``(MjModel, membranes)`` of the scene with ``self.fields`` and ``fields`` set in its declaration."""
        spec = mujoco.MjSpec.from_file(str(MODELS / self.scene / "scene.xml"))
        text = next(t for t in spec.texts if t.name.startswith("msmtn:"))
        changes = {**self.fields, **fields}
        kept = [f for f in text.data.split() if f.split("=", 1)[0] not in changes]
        text.data = " ".join(kept + [f"{k}={v}" for k, v in changes.items()])
        return loading.load(spec)

    def body(self, model) -> int:
        """Id of the body the ``xfrc`` load is on."""
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.xfrc[0])


SQUARE = Case("square_membrane", xfrc=("square_60", (0.0, 0.0, -0.1, 0.0, 0.0, 0.0)))
BUBBLE = Case("soft_bubble", {"pressure": 200})
#: A pre-stressed square (its triangles' rest shapes shrunk by 1 %) with Kelvin-Voigt strain damping.
PRESTRESSED = Case("square_membrane", {"prestretch": "1.01", "damping_strain": "0.0002"}, xfrc=SQUARE.xfrc)
#: The pressed square with a tension field: the point load's hoop compression wrinkles it.
WRINKLING = Case("square_membrane", {"tension_field": "true"}, xfrc=SQUARE.xfrc)
#: A moving parent (the carriage, a position actuator holding it at 0.1) with a pressure: its wrench moves the parent.
HELD = Case("held_sheet", {"pressure": 30}, ctrl=0.1)


def _mujoco_c(case: Case, schedule: dict | None = None, **fields) -> np.ndarray:
    """``(STEPS // RECORD_EVERY, nq)`` qpos on MuJoCo C with the numba callback.

    ``schedule``: ``{step: pressure}``, the membrane's pressure set (``NativeForces.set_pressure``) before that step.
    """
    model, membranes = case.load(**fields)
    name = next(iter(membranes))
    d = mujoco.MjData(model)
    if case.xfrc:
        d.xfrc_applied[case.body(model)] = case.xfrc[1]
    if case.ctrl is not None:
        d.ctrl[:] = case.ctrl
    out = []
    with msmtn_mj.install_native(model, membranes) as forces:
        for i in range(STEPS):
            if schedule and i in schedule:
                forces.set_pressure(name, schedule[i])
            mujoco.mj_step(model, d)
            if (i + 1) % RECORD_EVERY == 0:
                out.append(d.qpos.copy())
    return np.array(out)


def _warp(case: Case, nworld: int = NWORLD, pressure=None, young=None, damping=None) -> np.ndarray:
    """``(STEPS // RECORD_EVERY, nworld, nq)`` qpos in MuJoCo Warp; per-world pressure, Young and damping scales."""
    model, membranes = case.load()
    name = next(iter(membranes))
    m = mjw.put_model(model)
    d = mjw.make_data(model, nworld=nworld)
    hook = msmtn_warp.attach(m, model, membranes, nworld=nworld)
    if pressure is not None:
        hook.set_pressure(name, pressure)
    if young is not None:
        hook.set_young_scale(name, young)
    if damping is not None:
        hook.set_damping_scale(name, damping)
    if case.xfrc:
        xfrc = np.zeros((nworld, model.nbody, 6), dtype=np.float32)
        xfrc[:, case.body(model)] = case.xfrc[1]
        d.xfrc_applied.assign(xfrc)
    if case.ctrl is not None:
        d.ctrl.assign(np.full((nworld, model.nu), case.ctrl, dtype=np.float32))
    out = []
    for i in range(STEPS):
        mjw.step(m, d)
        if (i + 1) % RECORD_EVERY == 0:
            out.append(d.qpos.numpy().astype(np.float64))  # a copy: on the CPU device numpy() is a view
    hook.detach()
    assert m.callback.passive is None
    return np.array(out)


def _assert_follows(got: np.ndarray, ref: np.ndarray, what: str) -> None:
    """``got`` follows ``ref`` within :data:`MOTION_RTOL` of the peak displacement."""
    peak = np.abs(ref).max()
    assert peak > 1e-3, f"{what}: nothing moved"
    err = np.abs(got - ref).max()
    assert err <= MOTION_RTOL * peak, f"{what}: {err:.3g} off, peak displacement {peak:.3g}"


@pytest.fixture(scope="module")
def square_runs():
    """Eight worlds of the pressed square with the scene's own inputs, and the MuJoCo C run."""
    return _warp(SQUARE), _mujoco_c(SQUARE)


@pytest.mark.parametrize(
    "case",
    [SQUARE, HELD, PRESTRESSED, WRINKLING],
    ids=["square", "held-sheet-moving-parent", "prestressed-strain-damping", "tension-field"],
)
def test_forces_match_the_native_callback(case):
    """At a random state (positions and velocities), one world's qfrc_passive is the numba callback's."""
    model, membranes = case.load()
    rng = np.random.default_rng(0)
    d = mujoco.MjData(model)
    d.qpos[:] = 0.003 * rng.standard_normal(model.nq)
    d.qvel[:] = 0.1 * rng.standard_normal(model.nv)
    with msmtn_mj.install_native(model, membranes):
        mujoco.mj_forward(model, d)
    m = mjw.put_model(model)
    wd = mjw.put_data(model, d, nworld=1)
    msmtn_warp.attach(m, model, membranes, nworld=1)
    mjw.forward(m, wd)
    got = wd.qfrc_passive.numpy()[0]
    assert np.abs(d.qfrc_passive).max() > 0.1  # the state is strained: the comparison has something to see
    np.testing.assert_allclose(got, d.qfrc_passive, rtol=0, atol=FORCE_RTOL * np.abs(d.qfrc_passive).max())


def test_square_membrane_follows_mujoco_c(square_runs):
    """400 steps of the pressed square in 8 worlds: each follows MuJoCo C within 1e-3 of the peak displacement."""
    warp_q, ref = square_runs
    for w in range(NWORLD):
        _assert_follows(warp_q[:, w], ref, f"world {w}")


def test_worlds_are_identical_given_the_same_inputs(square_runs):
    """The 8 worlds, stepped from the same state with the same load, agree to 1e-6 of the peak displacement."""
    warp_q, ref = square_runs
    spread = np.abs(warp_q - warp_q[:, :1]).max()
    assert spread <= WORLDS_RTOL * np.abs(ref).max(), f"worlds differ by {spread:.3g}"


@pytest.mark.parametrize(
    "case, nworld",
    [(BUBBLE, NWORLD), (HELD, 2), (PRESTRESSED, 2), (WRINKLING, 2)],
    ids=["soft-bubble", "held-sheet", "prestressed", "tension-field"],
)
def test_scene_follows_mujoco_c(case, nworld):
    """400 steps of a bubble, a sheet pressed on a moving parent, a pre-stressed damped square, a wrinkling square."""
    warp_q, ref = _warp(case, nworld), _mujoco_c(case)
    for w in range(nworld):
        _assert_follows(warp_q[:, w], ref, f"{case.scene} world {w}")


def test_per_world_pressure_young_and_damping():
    """Each world of a pressure, Young's modulus and mass-damping sweep follows its own MuJoCo C run."""
    warp_q = _warp(SQUARE, pressure=PRESSURES, young=YOUNG, damping=DAMPING)
    for w in range(NWORLD):
        p, e, a = float(PRESSURES[w]), 80000 * float(YOUNG[w]), 30 * float(DAMPING[w])
        ref = _mujoco_c(SQUARE, pressure=repr(p), young=repr(e), damping_mass=repr(a))
        _assert_follows(warp_q[:, w], ref, f"world {w} (p={p}, E={e}, damping_mass={a})")


@pytest.mark.parametrize(
    "fields, message",
    [({"model": "vangelder"}, "has no Warp kernel"), ({"model": "mujoco-flex"}, "has no Warp kernel")],
    ids=["vangelder", "mujoco-flex"],
)
def test_refuses_what_it_does_not_run(fields, message):
    """Another elastic model (MuJoCo's own flex included) is refused by name before the hook is set."""
    model, membranes = SQUARE.load(**fields)
    m = mjw.put_model(model)
    with pytest.raises(ValueError, match=message):
        msmtn_warp.attach(m, model, membranes, nworld=2)
    assert m.callback.passive is None


def test_bad_per_world_values_are_named():
    """A per-world array of the wrong length, or a non-positive scale, is refused naming the world."""
    model, membranes = SQUARE.load()
    m = mjw.put_model(model)
    hook = msmtn_warp.attach(m, model, membranes, nworld=3)
    with pytest.raises(ValueError, match=r"\(3,\) per world"):
        hook.set_pressure("square", [1.0, 2.0])
    with pytest.raises(ValueError, match="world 1"):
        hook.set_young_scale("square", [1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="no membrane 'drum'"):
        hook.set_pressure("drum", 0.0)


def test_the_pinned_mujoco_warp_is_installed():
    """The [warp] extra, SUPPORTED_MUJOCO_WARP and the installed mujoco_warp agree; its passive hook is public."""
    text = (MODELS.parent / "pyproject.toml").read_text(encoding="utf-8")
    assert f'"mujoco-warp=={msmtn_warp.SUPPORTED_MUJOCO_WARP}"' in text
    assert mjw.__version__ == msmtn_warp.SUPPORTED_MUJOCO_WARP
    assert "passive" in {f.name for f in dataclasses.fields(mjw.Callback)}


def test_graph_replay_equals_eager_stepping():
    """A captured step (hook included) replayed, its pressures changed halfway, gives the eager steps exactly."""

    def batch():
        model, membranes = SQUARE.load()
        m, d = mjw.put_model(model), mjw.make_data(model, nworld=NWORLD)
        msmtn_warp.attach(m, model, membranes, nworld=NWORLD).set_pressure("square", PRESSURES)
        xfrc = np.zeros((NWORLD, model.nbody, 6), dtype=np.float32)
        xfrc[:, SQUARE.body(model)] = SQUARE.xfrc[1]
        d.xfrc_applied.assign(xfrc)
        return m, d

    m, d = batch()
    hook = m.callback.passive
    mjw.step(m, d)  # compiles (and loads) every kernel before the capture, which records without running
    with wp.ScopedCapture(device=d.qpos.device) as capture:
        mjw.step(m, d)
    for i in range(GRAPH_STEPS):
        if i == GRAPH_STEPS // 2:  # new per-world values reach the captured graph (written in place)
            hook.set_pressure("square", PRESSURES[::-1])
        wp.capture_launch(capture.graph)
    m2, d2 = batch()
    for i in range(GRAPH_STEPS + 1):
        if i == GRAPH_STEPS // 2 + 1:
            m2.callback.passive.set_pressure("square", PRESSURES[::-1])
        mjw.step(m2, d2)
    assert np.abs(d2.qpos.numpy()).max() > 1e-3
    np.testing.assert_array_equal(d.qpos.numpy(), d2.qpos.numpy())


#: The device-pressure test's policy: per-world actions, a new set written into the source array halfway.
ACTIONS = (
    np.array([1.0, 0.5, -1.0, 2.0, 0.25, 1.5, -0.5, 0.75], dtype=np.float32),
    np.array([-0.5, 1.0, 1.5, -1.0, 2.0, 0.5, 1.0, -2.0], dtype=np.float32),
)
#: Pa per unit action (the square's centre load of 0.1 N on its unit area is 0.1 Pa).
ACTION_GAIN = 0.1
#: The step at which the second set of actions is written.
SWITCH = STEPS // 2


@wp.kernel
def _policy(action: wp.array(dtype=float), gain: float, pressure: wp.array(dtype=float)):
    """A policy's last layer: the pressure each world asks for, computed on the device inside the graph."""
    w = wp.tid()
    pressure[w] = gain * action[w]


def _policy_batch():
    """``(d, hook, action, step)``: the square in NWORLD worlds whose ``step()`` runs the policy, then mjw.step."""
    model, membranes = SQUARE.load()
    m, d = mjw.put_model(model), mjw.make_data(model, nworld=NWORLD)
    hook = msmtn_warp.attach(m, model, membranes, nworld=NWORLD)
    action = wp.zeros(NWORLD, dtype=float, device=d.qpos.device)
    pressure = wp.zeros_like(action)

    def step():
        wp.launch(_policy, dim=NWORLD, inputs=[action, ACTION_GAIN], outputs=[pressure], device=d.qpos.device)
        hook.set_pressure_device(pressure)  # no host copy: the graph reads what the policy wrote
        mjw.step(m, d)

    return m, d, hook, action, step


def _run_policy(d, action, step) -> np.ndarray:
    """``(STEPS // RECORD_EVERY, nworld, nq)`` qpos, ``step()`` STEPS times, ACTIONS[1] written at SWITCH."""
    out = []
    for i in range(STEPS):
        if i in (0, SWITCH):
            action.assign(ACTIONS[i // SWITCH])  # the source array, written in place between replays
        step()
        if (i + 1) % RECORD_EVERY == 0:
            out.append(d.qpos.numpy().astype(np.float64))
    return np.array(out)


def test_device_pressure_from_a_policy_in_a_captured_graph():
    """A captured step whose policy kernel writes the pressures follows new actions on replay.

    Each world follows MuJoCo C with the numba callback at the world's pressures (switched halfway), and the
    replay equals eager stepping of the same launches.
    """
    m, d, hook, action, step = _policy_batch()
    step()  # compiles (and loads) every kernel before the capture, which records without running
    mjw.reset_data(m, d)
    with wp.ScopedCapture(device=d.qpos.device) as capture:
        step()
    replayed = _run_policy(d, action, lambda: wp.capture_launch(capture.graph))
    np.testing.assert_array_equal(hook.pressure("square"), np.float32(ACTION_GAIN) * ACTIONS[1])
    _, d2, _, action2, step2 = _policy_batch()
    np.testing.assert_array_equal(replayed, _run_policy(d2, action2, step2))
    for w in range(NWORLD):
        schedule = {0: ACTION_GAIN * float(ACTIONS[0][w]), SWITCH: ACTION_GAIN * float(ACTIONS[1][w])}
        _assert_follows(replayed[:, w], _mujoco_c(dataclasses.replace(SQUARE, xfrc=()), schedule), f"world {w}")


def test_bad_device_pressure_is_named():
    """A host array, another dtype or shape, or a missing name is refused, naming what was wrong."""
    model, membranes = SQUARE.load()
    m = mjw.put_model(model)
    hook = msmtn_warp.attach(m, model, membranes, nworld=3)
    device = m.qpos0.device
    with pytest.raises(TypeError, match="must be a warp.array.*got ndarray"):
        hook.set_pressure_device(np.zeros(3, dtype=np.float32))
    with pytest.raises(TypeError, match="float32 warp.array, got dtype float64"):
        hook.set_pressure_device(wp.zeros(3, dtype=wp.float64, device=device))
    with pytest.raises(ValueError, match=r"shape \(3,\) .* or \(3, 1\) .* got \(4,\)"):
        hook.set_pressure_device(wp.zeros(4, dtype=float, device=device))
    with pytest.raises(ValueError, match=r"got \(3, 2\)"):
        hook.set_pressure_device(wp.zeros((3, 2), dtype=float, device=device))
    with pytest.raises(ValueError, match="name= goes with a"):
        hook.set_pressure_device(wp.zeros((3, 1), dtype=float, device=device), name="square")
    with pytest.raises(ValueError, match="no membrane 'drum'"):
        hook.set_pressure_device(wp.zeros(3, dtype=float, device=device), name="drum")
    assert np.all(hook.pressure("square") == 0.0)  # nothing was written


@pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs a second Warp device (CUDA)")
def test_device_pressure_on_another_device_is_named():
    """A pressure array on another device than the membranes' is refused, naming both devices."""
    model, membranes = SQUARE.load()
    m = mjw.put_model(model)
    hook = msmtn_warp.attach(m, model, membranes, nworld=3)
    other = "cpu" if m.qpos0.device.is_cuda else "cuda:0"
    with pytest.raises(ValueError, match=f"on device {other}, the membranes are on {m.qpos0.device}"):
        hook.set_pressure_device(wp.zeros(3, dtype=float, device=other))


def test_stresses_read_back_per_world():
    """Per-world stresses read back from a batch equal the Membrane handle's on MuJoCo C at each world's state."""
    model, membranes = SQUARE.load()
    rng = np.random.default_rng(1)
    m = mjw.put_model(model)
    hook = msmtn_warp.attach(m, model, membranes, nworld=2)
    states, expected = [], []
    for _ in range(2):
        d = mujoco.MjData(model)
        d.qpos[:] = 0.003 * rng.standard_normal(model.nq)
        mujoco.mj_kinematics(model, d)
        states.append(d.qpos.copy())
        expected.append(membranes["square"].stress(d))
    wd = mjw.make_data(model, nworld=2)
    wd.qpos.assign(np.array(states, dtype=np.float32))
    got = hook.stress("square", wd)
    assert got.shape == (2, membranes["square"].mesh.n_triangles, 3)
    scale = np.abs(expected).max()
    assert scale > 0.0 and not np.allclose(expected[0], expected[1])
    np.testing.assert_allclose(got, np.array(expected), rtol=0, atol=STRESS_RTOL * scale)


def test_guard_marks_one_diverging_world_while_the_others_go_on():
    """A world made 10^4 times too stiff for the timestep diverges: it alone is marked, the others follow MuJoCo C."""
    model, membranes = SQUARE.load()
    m, d = mjw.put_model(model), mjw.make_data(model, nworld=NWORLD)
    hook = msmtn_warp.attach(m, model, membranes, nworld=NWORLD)
    young = np.ones(NWORLD)
    young[DIVERGING_WORLD] = 1e4  # Euler's stable timestep shrinks 100 times, far below the scene's
    hook.set_young_scale("square", young)
    xfrc = np.zeros((NWORLD, model.nbody, 6), dtype=np.float32)
    xfrc[:, SQUARE.body(model)] = SQUARE.xfrc[1]
    d.xfrc_applied.assign(xfrc)
    out = []
    for i in range(STEPS):
        mjw.step(m, d)
        if (i + 1) % RECORD_EVERY == 0:
            out.append(d.qpos.numpy().astype(np.float64))
    marks = hook.marks()
    assert [w for w, *_ in marks] == [DIVERGING_WORLD], marks
    _, when, reason, membrane = marks[0]
    assert reason in msmtn_warp.membranes.REASONS[1:] and 0.0 < when < STEPS * model.opt.timestep
    assert membrane == "square"
    ref, q = _mujoco_c(SQUARE), np.array(out)
    for w in set(range(NWORLD)) - {DIVERGING_WORLD}:
        _assert_follows(q[:, w], ref, f"world {w} beside the diverging one")
    assert np.array_equal(hook.reset_marked(d), [DIVERGING_WORLD])
    assert not hook.marked.any()
    qpos = d.qpos.numpy()
    assert np.all(qpos[DIVERGING_WORLD] == model.qpos0) and np.array_equal(qpos[0], q[-1, 0].astype(np.float32))
