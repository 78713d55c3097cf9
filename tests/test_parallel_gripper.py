"""The parallel-jaw gripper of models/parallel_gripper grasping membranes at its own 2 ms, implicit step.

Each test runs an example (``examples/gripper_*.py``) with the native callback's implicit step and checks what
issue 20 asks of the grasp: no divergence, contacts at the end, the fingers stopped where the membrane stops
them, action = reaction between the pads (``mj_contactForce``) and the membrane (``efc_J^T efc_force`` on its
vertex dofs), and the Python reference step against the native one on a short run. Each grasp runs 2 s after
it starts (the sheet 2.9 s: closing, lifting, 2 s held), 9 to 33 s of wall time each on a shared 2-core machine.
"""

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest

from msmtn_mj.mesh import Mesh

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
MODELS = Path(__file__).resolve().parents[1] / "models" / "parallel_gripper"
#: Action = reaction: the same contact forces through two routes (contact frames against constraint Jacobian
#: rows), equal to round-off on forces of ~10 N (measured 2e-15).
REACTION_ATOL = 1e-9
#: Each finger's actuator share is 10 N (20 N tendon limit, coefficients 1/2); the pad's contact force balances it
#: up to the finger's friction loss (0.01 N), damping and the equality's share (measured 0.008 N).
SQUEEZE_ATOL = 0.1
#: The gap between the pads against the membrane's squeezed thickness (twice the flex radius less the mean
#: penetration of each pad's contacts): the membrane is not flat under the pad, so its contacts' depths spread
#: (measured 4 um).
THICKNESS_ATOL = 2e-5
#: The contact's give under 10 N on 96 contacts of light vertices, as a fraction of the 0.5 mm skin (MuJoCo's soft
#: contact, solimp dmax 0.9999: measured 17 %).
SKIN_RTOL = 0.25
#: Python reference against the native implicit step, 0.3 s (15 steps into the pinch): the two Newton loops stop at
#: different residuals within their tolerances (measured 2e-8 m in the gap and 0.5 % in the pad forces while the
#: native step's tangent still missed the pre-stress; bounds kept).
PYTHON_GAP_ATOL = 1e-6
#: The issue's bar for the lifted sheet's slip relative to the pads over the lift and a 2 s hold (measured 0.09 mm).
SLIP_MAX = 5e-3
#: The pinch rises with the lift servo's 10 cm: the servo's steady error under a few grams (measured 1e-4 m).
LIFT_ATOL = 1e-3
#: The squeeze reaches half the pillow's thickness: the servo's target is set for it, less its give under the
#: pillow's ~1 N (measured 0.497).
HALF_ATOL = 0.05
#: Isothermal gas, p V = p0 V0: the pressure is set from the volume before each step, so it lags one step of the
#: squeeze (measured 2e-4 after the hold).
GAS_RTOL = 1e-3
#: The pads hold the pillow up: the net pad force is its weight (rho t A g from the mesh file), once the squeeze is
#: steady (measured 0.4 %: what is left of the squeeze's motion after the 1.2 s hold, damping alpha 20 /s).
WEIGHT_RTOL = 0.05
#: Each pad's force against its finger's share of the servo force: friction loss, damping and the equality's
#: share (measured 0.022 N on 0.5 N: the pillow's weight splits them).
SHARE_ATOL = 0.05
PYTHON_FORCE_RTOL = 0.02


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def example(name: str):
    """Import ``examples/{name}.py`` as a module."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_reaction(out: dict) -> None:
    """Action = reaction, pad by pad; and no MuJoCo warning on the way."""
    assert out["warnings"] == {}
    np.testing.assert_allclose(out["membrane_force"], -out["pad_force"], rtol=0, atol=REACTION_ATOL)


@pytest.mark.slow
def test_pinched_drum_stops_the_pads_at_its_squeezed_thickness(capsys):
    """Fully closed on the drum's centre at 2 ms implicit: the drum carries the full squeeze and stops the pads."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = example("gripper_pinch_drum").main(seconds=2.0)
    assert out["callback"] == "native" and out["timestep"] == 0.002
    assert out["sim_time"] == pytest.approx(2.0)
    assert out["contacts"] >= 20  # the pads lie on the drum, not on a few vertices
    check_reaction(out)
    assert out["grip_force"] == pytest.approx(20.0)  # the servo squeezes with its full force: fully closed
    np.testing.assert_allclose(out["pad_force"][:, 2], [10.0, -10.0], atol=SQUEEZE_ATOL)
    assert np.all(out["travel"] < 0.015)  # the joint limit (pads touching) is not what stops them
    assert out["gap"] > 0.0
    assert out["gap"] == pytest.approx(out["squeezed_thickness"], abs=THICKNESS_ATOL)
    assert out["gap"] == pytest.approx(2.0 * out["radius"], rel=SKIN_RTOL)
    assert "squeezed thickness" in capsys.readouterr().out


@pytest.mark.slow
def test_python_reference_step_matches_the_native_one_on_the_drum():
    """The same pinch, 0.3 s (into the squeeze), under the Python reference step and the native one."""
    drum = example("gripper_pinch_drum")
    native = drum.run(drum.MODELS / "drum.xml", 0.3, callback="native", rows=1)
    python = drum.run(drum.MODELS / "drum.xml", 0.3, callback="python", rows=1)
    assert native["contacts"] >= 20 and python["contacts"] == native["contacts"]
    assert python["gap"] == pytest.approx(native["gap"], abs=PYTHON_GAP_ATOL)
    np.testing.assert_allclose(python["pad_force"][:, 2], native["pad_force"][:, 2], rtol=PYTHON_FORCE_RTOL)
    check_reaction(python)


@pytest.mark.slow
def test_sheet_is_lifted_off_the_table_and_held_by_friction():
    """Pinched at its edge, lifted 10 cm and held 2 s at 2 ms implicit: it hangs from the pads without slipping."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = example("gripper_lift_sheet").main(hold=2.0)
    assert out["sim_time"] == pytest.approx(2.9) and out["timestep"] == 0.002
    assert out["contacts"] >= 10 and out["pinched"] >= 4
    check_reaction(out)
    np.testing.assert_allclose(out["pad_force"][:, 2], [10.0, -10.0], atol=SQUEEZE_ATOL)
    assert out["slip"] < SLIP_MAX
    assert out["pinch_rise"] == pytest.approx(0.1, abs=LIFT_ATOL)
    assert out["clearance"] > 0.0  # all of it off the table: friction on the pads carries its weight
    assert out["gap"] > 0.0 and np.all(out["travel"] < 0.015)
    assert out["gap"] == pytest.approx(out["squeezed_thickness"], abs=THICKNESS_ATOL)


@pytest.mark.slow
def test_pillow_is_squeezed_to_half_its_thickness():
    """An inflated closed membrane, isothermal gas, squeezed to half its thickness at 2 ms implicit and held."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = example("gripper_squeeze_pillow").main(seconds=2.0)
    assert out["sim_time"] == pytest.approx(2.0) and out["timestep"] == 0.002
    assert out["contacts"] >= 10
    check_reaction(out)
    assert out["squeeze"] == pytest.approx(0.5, abs=HALF_ATOL)
    assert out["volume"] < out["volume0"] and out["pressure"] > 300.0
    assert out["pressure"] * out["volume"] == pytest.approx(300.0 * out["volume0"], rel=GAS_RTOL)
    # the pads stop where the pillow does: the gap is its centre thickness plus its skins, less the contacts' give
    assert out["gap"] > 0.0 and np.all(out["travel"] < 0.015)
    assert out["gap"] == pytest.approx(out["outer_thickness"] - out["penetration"].sum(), abs=THICKNESS_ATOL)
    assert out["gap"] == pytest.approx(out["squeezed_thickness"] + out["thickness"], abs=THICKNESS_ATOL)
    weight = 9.81 * 1100.0 * 0.0005 * Mesh.load(MODELS / "assets" / "pillow.obj").areas().sum()  # rho t A g
    assert out["pad_force"][:, 2].sum() == pytest.approx(-weight, rel=WEIGHT_RTOL)  # the pillow weighs on the pads
    np.testing.assert_allclose(np.abs(out["pad_force"][:, 2]), 0.5 * out["grip_force"], atol=SHARE_ATOL)


@pytest.mark.parametrize("scene", ["drum.xml", "sheet.xml", "pillow.xml"])
def test_the_grasps_explicit_are_warned_about_at_install(scene):
    """Explicit membrane forces against the box pads: the install names the pads and points to the implicit step."""
    import msmtn_mj as mm

    sim = mm.Simulation(MODELS / scene, implicit=False)
    with pytest.warns(mm.ContactCouplingWarning, match="pad_top.*implicit=True"):
        with sim:
            pass
