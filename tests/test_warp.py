"""Tests for msmtn_mj.warp: membranes in MuJoCo Warp's batched worlds, on Warp's CPU device.

The reference is the numba passive callback on MuJoCo C (``install_native``, float64), an independent
implementation on another engine. The first Warp step compiles MuJoCo Warp's kernels (a minute or more on 2
cores, cached on disk after), so the module holds few tests and shares one batch of runs between them.
"""

from pathlib import Path

import numpy as np
import pytest

mjw = pytest.importorskip("mujoco_warp")
wp = pytest.importorskip("warp")

import mujoco  # noqa: E402

import msmtn_mj  # noqa: E402
from msmtn_mj import warp as msmtn_warp  # noqa: E402
from msmtn_mj.scene import mjcf  # noqa: E402

SCENE = Path(__file__).resolve().parents[1] / "models" / "square_membrane" / "scene.xml"
NWORLD = 8
STEPS = 400
RECORD_EVERY = 20
#: The issue's bound on the motion, relative to the peak displacement: float32 positions and forces against
#: float64 (about 1e-6 per step, grown by 400 steps of a lightly damped membrane).
MOTION_RTOL = 1e-3
#: Worlds given the same inputs: the same kernels on the same data, so any difference is a mixing of worlds.
WORLDS_RTOL = 1e-6
#: One force evaluation, float32 against float64: a few float32 roundings of the largest force.
FORCE_RTOL = 1e-5
#: Per-world follower pressures of the sweep (Pa; the centre load of 0.1 N spread on the unit square is 0.1 Pa).
PRESSURES = np.array([0.0, 0.05, -0.1, 0.2, 0.0, 0.1, -0.05, 0.15])
#: Per-world Young's modulus scales of the sweep.
YOUNG = np.array([1.0, 1.0, 0.5, 2.0, 1.5, 1.0, 0.8, 1.2])


def _load():
    model, membranes = mjcf.load(SCENE)
    return model, membranes


def _centre_force(model) -> tuple[int, np.ndarray]:
    """The scene's ``xfrc:square_60`` load: ``(body id, (6,) wrench)``."""
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "square_60")
    return body, np.array([0.0, 0.0, -0.1, 0.0, 0.0, 0.0])


def _mujoco_c(pressure: float = 0.0, young: float = 1.0) -> np.ndarray:
    """``(STEPS // RECORD_EVERY, nq)`` qpos of the scene on MuJoCo C with the numba callback."""
    if young != 1.0:
        spec = mujoco.MjSpec.from_file(str(SCENE))
        text = next(t for t in spec.texts if t.name == "msmtn:square")
        text.data = text.data.replace("young=80000", f"young={80000 * young!r}")
        model, membranes = mjcf.load(spec)
    else:
        model, membranes = mjcf.load(SCENE)
    membranes["square"].pressure = pressure
    body, wrench = _centre_force(model)
    d = mujoco.MjData(model)
    d.xfrc_applied[body] = wrench
    out = []
    with msmtn_mj.install_native(model, membranes):
        for i in range(STEPS):
            mujoco.mj_step(model, d)
            if (i + 1) % RECORD_EVERY == 0:
                out.append(d.qpos.copy())
    return np.array(out)


def _warp(pressure=None, young=None) -> tuple[np.ndarray, float]:
    """``(STEPS // RECORD_EVERY, NWORLD, nq)`` qpos of the scene in MuJoCo Warp, and the seconds of the first step."""
    import time

    model, membranes = mjcf.load(SCENE)
    m = mjw.put_model(model)
    d = mjw.make_data(model, nworld=NWORLD)
    hook = msmtn_warp.attach(m, model, membranes, nworld=NWORLD)
    if pressure is not None:
        hook.set_pressure("square", pressure)
    if young is not None:
        hook.set_young_scale("square", young)
    body, wrench = _centre_force(model)
    xfrc = np.zeros((NWORLD, model.nbody, 6), dtype=np.float32)
    xfrc[:, body] = wrench
    d.xfrc_applied.assign(xfrc)
    out, first = [], 0.0
    for i in range(STEPS):
        t0 = time.perf_counter()
        mjw.step(m, d)
        if i == 0:
            wp.synchronize()
            first = time.perf_counter() - t0
        if (i + 1) % RECORD_EVERY == 0:
            out.append(d.qpos.numpy().astype(np.float64))
    hook.detach()
    assert m.callback.passive is None
    return np.array(out), first


@pytest.fixture(scope="module")
def same_inputs():
    """Eight worlds with the scene's own inputs, and the MuJoCo C run."""
    return _warp()[0], _mujoco_c()


def test_forces_match_the_native_callback():
    """At a random state (positions and velocities), one world's qfrc_passive is the numba callback's."""
    model, membranes = _load()
    rng = np.random.default_rng(0)
    d = mujoco.MjData(model)
    d.qpos[:] = 0.01 * rng.standard_normal(model.nq)
    d.qvel[:] = 0.1 * rng.standard_normal(model.nv)
    with msmtn_mj.install_native(model, membranes):
        mujoco.mj_forward(model, d)
    m = mjw.put_model(model)
    wd = mjw.put_data(model, d, nworld=1)
    msmtn_warp.attach(m, model, membranes, nworld=1)
    mjw.forward(m, wd)
    got = wd.qfrc_passive.numpy()[0]
    assert np.abs(d.qfrc_passive).max() > 1.0  # the state is strained: the comparison has something to see
    np.testing.assert_allclose(got, d.qfrc_passive, rtol=0, atol=FORCE_RTOL * np.abs(d.qfrc_passive).max())


def test_square_membrane_follows_mujoco_c(same_inputs):
    """400 steps of the pressed square in 8 worlds: each follows MuJoCo C within 1e-3 of the peak displacement."""
    warp_q, ref = same_inputs
    peak = np.abs(ref).max()
    assert peak > 1e-3  # the load moved the membrane
    for w in range(NWORLD):
        err = np.abs(warp_q[:, w] - ref).max()
        assert err <= MOTION_RTOL * peak, f"world {w}: {err:.3g} off, peak displacement {peak:.3g}"


def test_worlds_are_identical_given_the_same_inputs(same_inputs):
    """The 8 worlds, stepped from the same state with the same load, agree to 1e-6 of the peak displacement."""
    warp_q, ref = same_inputs
    peak = np.abs(ref).max()
    spread = np.abs(warp_q - warp_q[:, :1]).max()
    assert spread <= WORLDS_RTOL * peak, f"worlds differ by {spread:.3g}"


def test_per_world_pressure_and_young():
    """Each world of a pressure and Young's modulus sweep follows its own MuJoCo C run."""
    warp_q, _ = _warp(PRESSURES, YOUNG)
    for w in range(NWORLD):
        ref = _mujoco_c(float(PRESSURES[w]), float(YOUNG[w]))
        peak = np.abs(ref).max()
        err = np.abs(warp_q[:, w] - ref).max()
        assert err <= MOTION_RTOL * peak, f"world {w} (p={PRESSURES[w]}, E x{YOUNG[w]}): {err:.3g}, peak {peak:.3g}"


@pytest.mark.parametrize(
    "change, message",
    [
        ('model="vangelder"', "has no Warp kernel"),
        ("damping_strain=0.01", "Kelvin-Voigt"),
    ],
)
def test_refuses_what_it_does_not_run(change, message):
    """Another elastic model, or strain damping, is refused by name before anything is set."""
    spec = mujoco.MjSpec.from_file(str(SCENE))
    text = next(t for t in spec.texts if t.name == "msmtn:square")
    key, value = change.split("=", 1)
    fields = [f for f in text.data.split() if not f.startswith(key + "=")]
    text.data = " ".join(fields + [f"{key}={value.strip(chr(34))}"])
    model, membranes = mjcf.load(spec)
    m = mjw.put_model(model)
    with pytest.raises(ValueError, match=message):
        msmtn_warp.attach(m, model, membranes, nworld=2)
    assert m.callback.passive is None


def test_bad_per_world_values_are_named():
    """A per-world array of the wrong length, or a non-positive scale, is refused naming the world."""
    model, membranes = _load()
    m = mjw.put_model(model)
    hook = msmtn_warp.attach(m, model, membranes, nworld=3)
    with pytest.raises(ValueError, match=r"\(3,\) per world"):
        hook.set_pressure("square", [1.0, 2.0])
    with pytest.raises(ValueError, match="world 1"):
        hook.set_young_scale("square", [1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="no membrane 'drum'"):
        hook.set_pressure("drum", 0.0)
