"""Tests for msmtn_mj.warp with two membranes in one model, on Warp's CPU device.

Two squares side by side, of different materials and pressures, one of them with Kelvin-Voigt damping. One batch
of eight worlds is shared by the tests: world 0 runs the scene as declared, the others each give the two
membranes their own per-world parameters (pressures from one ``(nworld, 2)`` device array, Young's modulus scales
on the left square, damping scales on the right one), and in one world the right square alone is made to diverge.
The reference is the numba passive callback on MuJoCo C at each world's values (float64).
"""

from functools import lru_cache

import numpy as np
import pytest

mjw = pytest.importorskip("mujoco_warp")
wp = pytest.importorskip("warp")

import mujoco  # noqa: E402

import msmtn_mj  # noqa: E402
from msmtn_mj import warp as msmtn_warp  # noqa: E402

NWORLD = 8
STEPS = 400
RECORD_EVERY = 20
#: The issue's bound on the motion, relative to each membrane's peak displacement (as tests/test_warp.py):
#: float32 positions and forces against float64.
MOTION_RTOL = 1e-3
#: The world whose right square is made 10^4 times too stiff for the timestep.
DIVERGING_WORLD = 6
#: Per-world pressures (Pa) of the left and right squares; world 0 has the declared ones.
PRESSURE = {
    "left": np.array([0.1, 0.2, 0.1, -0.1, 0.05, 0.1, 0.15, 0.1]),
    "right": np.array([-0.2, -0.2, 0.3, -0.1, 0.15, -0.3, 0.25, -0.2]),
}
#: Per-world Young's modulus scales of the left square (the right one keeps its own, but in DIVERGING_WORLD).
YOUNG_LEFT = np.array([1.0, 0.5, 1.0, 2.0, 1.0, 1.5, 1.0, 0.8])
#: Per-world mass-damping scales of the right square.
DAMPING_RIGHT = np.array([1.0, 1.0, 0.5, 1.0, 2.0, 1.0, 1.0, 1.5])
#: The two squares' declarations; the fields the sweep changes are filled in by :func:`_xml`.
LEFT = "model=msmtn young={young} poisson=0.4 thickness=0.001 density=10 fixed=boundary damping_mass=30 pressure={p}"
RIGHT = (
    "model=msmtn young=120000 poisson=0.3 thickness=0.001 density=20 fixed=boundary damping_mass={damping} "
    "damping_strain=0.0002 pressure={p}"
)
SCENE = """<mujoco model="two_squares">
  <!-- Euler is stable below about 0.75 ms on either square (msmtn_mj.stable_timestep_for_model). -->
  <option timestep="0.0004" gravity="0 0 0" integrator="Euler"/>
  <worldbody>
    <body name="left_frame" pos="-0.4 0 0">
      <flexcomp name="left" type="grid" dim="2" count="7 7 1" spacing="0.1 0.1 1" radius="0.005">
        <contact contype="0" conaffinity="0"/>
      </flexcomp>
    </body>
    <body name="right_frame" pos="0.4 0 0">
      <flexcomp name="right" type="grid" dim="2" count="6 6 1" spacing="0.1 0.1 1" radius="0.005">
        <contact contype="0" conaffinity="0"/>
      </flexcomp>
    </body>
  </worldbody>
  <custom>
    <text name="msmtn:left" data="{left}"/>
    <text name="msmtn:right" data="{right}"/>
  </custom>
</mujoco>"""


def _xml(world: int) -> str:
    """The scene with world ``world``'s parameters declared (world 0: the scene as it is)."""
    left = LEFT.format(young=repr(80000 * float(YOUNG_LEFT[world])), p=repr(float(PRESSURE["left"][world])))
    right = RIGHT.format(damping=repr(20 * float(DAMPING_RIGHT[world])), p=repr(float(PRESSURE["right"][world])))
    return SCENE.format(left=left, right=right)


@lru_cache
def _mujoco_c(world: int) -> dict[str, np.ndarray]:
    """``{name: (STEPS // RECORD_EVERY, n, 3)}`` displacements on MuJoCo C with the numba callback."""
    model, membranes = msmtn_mj.load(_xml(world))
    d = mujoco.MjData(model)
    out = {name: [] for name in membranes}
    with msmtn_mj.install_native(model, membranes):
        for i in range(STEPS):
            mujoco.mj_step(model, d)
            if (i + 1) % RECORD_EVERY == 0:
                mujoco.mj_kinematics(model, d)  # xpos of the new qpos (mj_step leaves the step's start)
                for name, mem in membranes.items():
                    out[name].append(mem.displacements(d))
    return {name: np.array(x) for name, x in out.items()}


@pytest.fixture(scope="module")
def batch():
    """``(model, hook, {name: (STEPS // RECORD_EVERY, nworld, n, 3)} displacements)`` of the worlds in MuJoCo Warp."""
    model, membranes = msmtn_mj.load(_xml(0))
    m, d = mjw.put_model(model), mjw.make_data(model, nworld=NWORLD)
    hook = msmtn_warp.attach(m, model, membranes, nworld=NWORLD)
    assert sorted(hook.names) == ["left", "right"]
    columns = np.stack([PRESSURE[name] for name in hook.names], axis=1).astype(np.float32)
    hook.set_pressure_device(wp.array(columns, dtype=float, device=m.qpos0.device))  # a column per membrane
    hook.set_young_scale("left", YOUNG_LEFT)
    young_right = np.ones(NWORLD)
    young_right[DIVERGING_WORLD] = 1e4  # Euler's stable timestep shrinks 100 times, far below the scene's
    hook.set_young_scale("right", young_right)
    hook.set_damping_scale("right", DAMPING_RIGHT)
    rest = {name: mem.plan.rest for name, mem in membranes.items()}
    out = {name: [] for name in membranes}
    for i in range(STEPS):
        mjw.step(m, d)
        if (i + 1) % RECORD_EVERY == 0:
            for name in membranes:
                out[name].append(hook.positions(name, d) - rest[name])
    return model, hook, {name: np.array(x) for name, x in out.items()}


def _assert_follows(got: np.ndarray, ref: np.ndarray, what: str) -> None:
    """``got`` follows ``ref`` within :data:`MOTION_RTOL` of the peak displacement."""
    peak = np.abs(ref).max()
    assert peak > 1e-3, f"{what}: nothing moved"
    err = np.abs(got - ref).max()
    assert err <= MOTION_RTOL * peak, f"{what}: {err:.3g} off, peak displacement {peak:.3g}"


def test_two_membranes_follow_mujoco_c(batch):
    """400 steps of the two squares as declared: each membrane follows MuJoCo C within 1e-3 of its peak."""
    _, _, got = batch
    ref = _mujoco_c(0)
    for name in ("left", "right"):
        _assert_follows(got[name][:, 0], ref[name], f"{name} in world 0")


@pytest.mark.parametrize("world", [w for w in range(1, NWORLD) if w != DIVERGING_WORLD])
def test_per_world_parameters_address_their_membrane(batch, world):
    """Each world's pressures, left Young's modulus and right damping reach the membrane they name.

    The reference declares each value on its own membrane only: a value that reached the other membrane (or the
    other column of the pressure array) would move both squares off their MuJoCo C runs.
    """
    _, _, got = batch
    ref = _mujoco_c(world)
    for name in ("left", "right"):
        _assert_follows(got[name][:, world], ref[name], f"{name} in world {world}")


def test_guard_marks_the_world_of_the_one_diverging_membrane(batch):
    """Only the right square of one world diverges: that world alone is marked, naming the right square."""
    model, hook, got = batch
    marks = hook.marks()
    assert [(w, name) for w, _, _, name in marks] == [(DIVERGING_WORLD, "right")], marks
    _, when, reason, _ = marks[0]
    assert reason in msmtn_warp.membranes.REASONS[1:] and 0.0 < when < STEPS * model.opt.timestep
    assert hook.marked.sum() == 1 and hook.marked[DIVERGING_WORLD]
    # the other worlds went on: world 0 follows its MuJoCo C run to the end (the others: the test above)
    _assert_follows(got["right"][:, 0], _mujoco_c(0)["right"], "right in world 0 beside the diverging one")


def test_device_pressure_for_one_of_two_membranes():
    """A ``(nworld,)`` device array reaches the membrane named, the other keeps its own; no name is refused."""
    model, membranes = msmtn_mj.load(_xml(0))
    m = mjw.put_model(model)
    hook = msmtn_warp.attach(m, model, membranes, nworld=3)
    source = wp.array(np.array([0.5, -0.25, 1.0], dtype=np.float32), dtype=float, device=m.qpos0.device)
    with pytest.raises(ValueError, match=r"a \(3,\) pressure needs name= \(one of \['left', 'right'\]\)"):
        hook.set_pressure_device(source)
    hook.set_pressure_device(source, name="right")
    np.testing.assert_array_equal(hook.pressure("right"), [0.5, -0.25, 1.0])
    np.testing.assert_array_equal(hook.pressure("left"), np.float32(PRESSURE["left"][0]))  # as declared
