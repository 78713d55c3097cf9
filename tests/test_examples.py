"""The examples in examples/: each runs with small settings and its number is checked against statics.

Each example's ``main`` returns its deviation from :func:`msmtn_mj.statics.solve_static` (an independent
Newton solve of the same mesh, material and loads). The step counts are the smallest that bring each scene
close to rest, so each tolerance below is set by how far from rest the run still is, stated per case.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: The issue's bar: the damped square within 0.5 % of its static solution (1000 steps: measured 4e-4).
_SQUARE_RTOL = 5e-3
#: Ball released touching the membrane, 1 s later: its contact force is within about 1 % of its weight and
#: deflection goes as force^(1/3) beyond that (measured 0.5 %).
_TRAMPOLINE_RTOL = 2e-2
#: Finger still pressing at 6 cm/s after 0.5 s: the drum's own inertia and damping forces (measured 0.4 %).
_GRIPPER_RTOL = 2e-2
#: Bubble held 0.12 s at full pressure after the ramp, damping alpha = 100 /s: settled to e^-6 (measured 2e-5).
_BUBBLE_RTOL = 1e-3
#: Sheet 0.4 s after the lift stopped, alpha = 20 /s: the stretch wave has decayed to about 0.4 % of the
#: 1 mm static stretch (measured 3.8e-3).
_SHEET_RTOL = 1e-2
#: Action = reaction between the drum's vertices (J^T f) and the fingertips (mj_contactForce): the same contact
#: forces through two routes, equal to round-off (forces ~1 N).
_REACTION_ATOL = 1e-9
#: The drum stops each finger at least this far short of its 1 rad target (measured 0.019 to 0.026 rad); without
#: the drum's contact the fingers end within _FREE_ATOL of it (measured 3.3e-3, gravity on the links).
_STOPPED_BY = 0.01
_FREE_ATOL = 5e-3

#: MuJoCo Warp (float32) against MuJoCo C (float64) after 100 steps: the issue's 1e-3 of the motion.
_WARP_RTOL = 1e-3

#: The parallel gripper's grasps, run by tests/test_parallel_gripper.py.
GRIPPER_EXAMPLES = ("gripper_pinch_drum", "gripper_lift_sheet", "gripper_squeeze_pillow")


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def example(name: str):
    """Import ``examples/{name}.py`` as a module."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_is_tested():
    """Each script in examples/ has a case here (a new example needs one)."""
    assert {p.stem for p in EXAMPLES.glob("*.py")} == {
        "square_membrane", "trampoline", "gripper_drum", "soft_bubble", "held_sheet", "hand_drum",
        "warp_training_loop", *GRIPPER_EXAMPLES,
    }  # fmt: skip


def test_square_membrane_relaxes_to_the_static_solution(capsys):
    """The paper's square, 0.1 N at the centre: the damped run ends on solve_static(model="msmtn")."""
    assert example("square_membrane").main(steps=1000) < _SQUARE_RTOL
    assert "solve_static" in capsys.readouterr().out


def test_square_membrane_at_mujocos_default_timestep_with_the_implicit_option(capsys):
    """At 2 ms (2.7x the explicit limit) the implicit run relaxes onto the same static solution."""
    assert example("square_membrane").main(steps=300, implicit=True, timestep=0.002) < _SQUARE_RTOL
    assert "implicit" in capsys.readouterr().out


def test_ball_resting_on_the_trampoline_deflects_it_as_its_weight_does():
    """Membrane deflection under the resting ball against solve_static under the ball's weight."""
    assert example("trampoline").main(steps=2500, height=0.0) < _TRAMPOLINE_RTOL


def test_finger_pressing_the_drum_prints_force_against_indentation(capsys):
    """Force-indentation table, and the pressed drum against solve_static under the contact loads."""
    assert example("gripper_drum").main(steps=2500, rows=2) < _GRIPPER_RTOL
    out = capsys.readouterr().out
    assert "indentation (m)" in out and "contact force (N)" in out


@pytest.mark.slow
def test_inflated_bubble_reaches_the_static_dome():
    """Pressure ramped on the handle while running: the dome height of solve_static at that pressure."""
    assert example("soft_bubble").main(steps=1500) < _BUBBLE_RTOL


def test_sheet_on_a_moving_body_settles_on_its_static_hanging_shape():
    """Lifted by its holder, the sheet ends, relative to the holder, on the static shape under its weight."""
    assert example("held_sheet").main(steps=1500) < _SHEET_RTOL


@pytest.mark.slow
def test_hand_closing_on_the_drum_is_stopped_by_it(capsys):
    """A hand with its own default classes closes on the drum for 2 s: contacts, fingers stopped, action = reaction."""
    runs = example("hand_drum").main(seconds=2.0)
    pressed, free = runs["pressed"], runs["free"]
    assert pressed["contacts"] >= 3  # every finger touches
    assert np.all(pressed["target"] - pressed["angles"] > _STOPPED_BY)
    np.testing.assert_allclose(free["angles"], free["target"], atol=_FREE_ATOL)
    np.testing.assert_allclose(pressed["membrane_force"], -pressed["finger_force"], rtol=0, atol=_REACTION_ATOL)
    np.testing.assert_allclose(pressed["membrane_total"], -pressed["finger_force"], rtol=0, atol=_REACTION_ATOL)
    assert pressed["finger_force"][2] > 1.0  # the drum pushes the fingers up with Newtons
    assert "without its contact" in capsys.readouterr().out


def test_warp_training_loop_follows_mujoco_c_in_each_world(capsys):
    """The batched bubbles' dome heights after a random-pressure episode: world 0 equals MuJoCo C under its draws."""
    pytest.importorskip("mujoco_warp")
    import mujoco

    import msmtn_mj as mm

    nworld, steps, decimation = 3, 100, 25
    heights = example("warp_training_loop").main(nworld=nworld, episodes=1, steps=steps, decimation=decimation)
    assert "worlds reset []" in capsys.readouterr().out
    model, membranes = mm.load(EXAMPLES.parent / "models" / "soft_bubble" / "scene.xml")
    bubble = membranes["bubble"]
    centre = int(np.argmin(np.linalg.norm(bubble.mesh.vertices[:, :2], axis=1)))
    rng, d = np.random.default_rng(0), mujoco.MjData(model)
    with mm.install_native(model, membranes) as forces:
        for k in range(steps):
            if k % decimation == 0:
                forces.set_pressure("bubble", rng.uniform(0.0, 200.0, nworld)[0])
            mujoco.mj_step(model, d)
    mujoco.mj_kinematics(model, d)  # after mj_step, xpos is the step's start; the batch reads qpos
    expected = bubble.positions(d, frame="membrane")[centre, 2]
    assert expected > 1e-3  # inflated
    assert abs(heights[0] - expected) < _WARP_RTOL * expected
