"""Tests for runtime/contact_coupling.py, and the flat box pad pressed into a drum (issue 20's box press).

The press: a pre-tensioned drum (r 35 mm, mesh 5 mm, E 1 MPa, nu 0.45, t 0.5 mm, rho 1100, 20 kPa, rim held)
and a 1 kg box pad (22 x 37.5 x 8 mm) on stiff position servos (kp 1e4, kv 200) lowered at 0.2 m/s, optionally
slid sideways at 0.1 m/s. The reference force is MuJoCo's own flex (the same StVK CST membrane) under
``integrator="discrete"``, where its stiffness enters the contact solve: a different code path, the same physics.
"""

import warnings

import mujoco
import numpy as np
import pytest

import msmtn_mj as mm
from msmtn_mj.runtime.contact_coupling import ContactCouplingWarning, contact_coupling_problems, flat_contacts
from msmtn_mj.scene.mjcf import compile_spec

_PAD = (0.011, 0.01875, 0.004)  # half sizes, m
_GAP = 0.002  # the pad's face starts this far above the drum
_SLIDE = (0.1, 0.25)  # slide from .. to (s) at 0.1 m/s


def _press_scene(dt, **options):
    """The compiled press and its membranes (:func:`press_spec`)."""
    m = compile_spec(press_spec(dt, **options))
    return m, mm.membranes_from_model(m)


def press_spec(dt, *, model="msmtn", integrator="Euler", cone="pyramidal", pad="box", contype=1):
    """The drum and the pad on their servos (module docstring), uncompiled; ``pad``: ``"box"`` or ``"sphere"``."""
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    spec.option.integrator = getattr(mujoco.mjtIntegrator, "mjINT_" + integrator.upper())
    spec.option.cone = getattr(mujoco.mjtCone, "mjCONE_" + cone.upper())
    mesh = mm.Mesh.disk(0.035, 0.005)
    holder = spec.worldbody.add_body(name="holder", pos=[0, 0, 0.1])
    holder.add_geom(name="clamp", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.004, 0.04, 0.002], pos=[0.045, 0, -0.005])
    damping = None if model == "mujoco-flex" else mm.Damping(mass=20.0)
    mm.add_membrane(spec, mesh, mm.Material(1e6, 0.45, 5e-4, 1100.0), name="drum", model=model, parent="holder",
                    fixed=mesh.boundary_vertices(), contact=True, prestress=2e4, damping=damping)  # fmt: skip
    body = spec.worldbody.add_body(name="pad", pos=[0, 0, 0.1 + _PAD[2] + _GAP])
    for name, axis in (("px", [1, 0, 0]), ("pz", [0, 0, 1])):
        body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    shape = {"box": (mujoco.mjtGeom.mjGEOM_BOX, _PAD), "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, [0.01, 0, 0])}[pad]
    body.add_geom(name="pad", type=shape[0], size=shape[1], mass=1.0, contype=contype, conaffinity=contype)
    for name in ("px", "pz"):
        spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(kp=1e4, kv=200)
    return spec


def _press(dt, depth, slide, *, implicit=True, callback="native", **scene):
    """0.5 s of the press: ``(mean force on the pad, deepest penetration, contacts)`` over its last 0.1 s."""
    m, mems = _press_scene(dt, **scene)
    d = mujoco.MjData(m)
    install = mm.install_native if callback == "native" else mm.MembraneForces
    options = {"implicit": True} if implicit else {}
    zdof, pad = m.joint("pz").dofadr[0], m.geom("pad").id
    forces, depths, ncon = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactCouplingWarning)
        with install(m, mems, **options):
            for _ in range(int(round(0.5 / dt))):
                t = d.time
                d.ctrl[m.actuator("pz").id] = -(_GAP + depth) * min(t * 0.2 / (_GAP + depth), 1.0)
                d.ctrl[m.actuator("px").id] = slide * (min(max(t, _SLIDE[0]), _SLIDE[1]) - _SLIDE[0])
                mujoco.mj_step(m, d)
                if d.time > 0.4:
                    forces.append(d.qfrc_constraint[zdof])  # the drum pushing the pad up
                    depths.append(max([-c.dist for c in d.contact[: d.ncon] if pad in c.geom] + [0.0]))
                    ncon.append(d.ncon)
    return float(np.mean(forces)), float(max(depths)), min(ncon)


def test_the_flat_pads_that_can_touch_a_membrane_are_found():
    """The box pad, not the holder's clamp; a sphere pad or a pad that cannot collide: none."""
    m, mems = _press_scene(0.002)
    assert flat_contacts(m, mems["drum"]) == ["pad"]
    for kwargs in ({"pad": "sphere"}, {"contype": 0}):
        m, mems = _press_scene(0.002, **kwargs)
        assert flat_contacts(m, mems["drum"]) == [], kwargs


@pytest.mark.parametrize("install", [mm.MembraneForces, mm.install_native], ids=["python", "native"])
def test_an_explicit_step_against_a_flat_pad_is_warned_at_install(install):
    """Explicit membrane forces against a box pad: one named warning pointing to the implicit step; none there."""
    m, mems = _press_scene(1e-4)
    with pytest.warns(ContactCouplingWarning, match=r"membrane 'drum' can touch flat geoms 'pad'.*implicit=True"):
        with install(m, mems):
            pass
    with warnings.catch_warnings():
        warnings.simplefilter("error", ContactCouplingWarning)
        with install(m, mems, implicit=True):
            mujoco.mj_step(m, mujoco.MjData(m))


def test_the_warnings_name_what_holds_instead():
    """MuJoCo's flex holds a pad under ``discrete`` only; the implicit step holds either cone."""
    m, mems = _press_scene(0.002, model="mujoco-flex")
    assert "discrete" in contact_coupling_problems(m, mems["drum"], implicit=False)[0]
    m, mems = _press_scene(0.002, model="mujoco-flex", integrator="discrete")
    assert contact_coupling_problems(m, mems["drum"], implicit=False) == []
    m, mems = _press_scene(0.002, cone="elliptic")
    assert contact_coupling_problems(m, mems["drum"], implicit=True) == []
    assert "implicit=True" in contact_coupling_problems(m, mems["drum"], implicit=False)[0]


@pytest.mark.slow
def test_the_warned_explicit_press_does_diverge_and_raises():
    """The warning is not idle: explicit at 1e-4 s the press diverges within 0.1 s, and the context raises."""
    with pytest.raises(mm.DivergenceError, match="membrane 'drum'") as caught:
        _press(1e-4, 0.008, 0.0, implicit=False)
    assert caught.value.time < 0.1


@pytest.mark.parametrize("slide", [0.0, 0.1])
def test_the_implicit_step_holds_a_box_pad_under_an_elliptic_cone(slide):
    """The 8 mm press at 2 ms with an elliptic cone, pressed straight or slid: MuJoCo's flex force within 5 %.

    Before the step held the cone (its friction rows lagged) this press diverged at 0.15 s.
    """
    force, deepest, ncon = _press(0.002, 0.008, slide, cone="elliptic")
    reference, ref_deepest, _ = _press(0.002, 0.008, slide, implicit=False, model="mujoco-flex",
                                       integrator="discrete", cone="elliptic")  # fmt: skip
    assert ncon > 0 and (deepest < 5e-4 or slide > 0)
    assert abs(force - reference) <= 0.05 * reference, (force, reference)
    assert abs(deepest - ref_deepest) <= 0.05 * ref_deepest, (deepest, ref_deepest)


@pytest.mark.parametrize("depth", [0.002, 0.008])
@pytest.mark.parametrize("slide", [0.0, 0.1])
def test_the_implicit_step_holds_a_box_pad_at_2ms(depth, slide):
    """At the robot's 2 ms: no divergence, the force and penetration of MuJoCo's flex within 5 %.

    Pressed straight down the pad sinks under 0.5 mm; slid 15 mm first, the dragged membrane wraps the pad's
    leading edge and MuJoCo's contacts there sit about 1.1 mm deep, with MuJoCo's own flex as with this step.
    """
    force, deepest, ncon = _press(0.002, depth, slide)
    reference, ref_deepest, _ = _press(0.002, depth, slide, implicit=False, model="mujoco-flex", integrator="discrete")
    assert ncon > 0 and (deepest < 5e-4 or slide > 0)
    assert abs(force - reference) <= 0.05 * reference, (force, reference)
    assert abs(deepest - ref_deepest) <= 0.05 * ref_deepest, (deepest, ref_deepest)


@pytest.mark.slow
@pytest.mark.parametrize("slide", [0.0, 0.1])
def test_the_implicit_step_holds_a_box_pad_at_a_tenth_of_a_millisecond(slide):
    """At 1e-4 s (where the explicit press diverges): the same force and penetration."""
    force, deepest, ncon = _press(1e-4, 0.008, slide)
    reference, ref_deepest, _ = _press(0.002, 0.008, slide, implicit=False, model="mujoco-flex", integrator="discrete")
    assert ncon > 0 and deepest < max(5e-4, 1.05 * ref_deepest)
    assert abs(force - reference) <= 0.05 * reference, (force, reference)


@pytest.mark.slow
def test_the_python_reference_step_presses_as_the_native_one():
    """The Python callback's implicit step on the same press at 2 ms: the same force to 1e-3 (its Newton tolerance).

    An elliptic cone's rows are tied between the two at the penalty's level (``tests/test_native_constraints.py``:
    the same cost, gradient and Hessian as MuJoCo's in every zone).
    """
    native, _, _ = _press(0.002, 0.008, 0.0)
    python, _, _ = _press(0.002, 0.008, 0.0, callback="python")
    assert abs(native - python) <= 1e-3 * native


def test_a_free_sheet_counts_the_table_it_lies_on():
    """A membrane with no fixed vertex comes to lie on static flat geoms: they count; a held drum's floor does not."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "models"
    m, mems = mm.load(root / "parallel_gripper" / "sheet.xml")
    assert {"table", "pad_top", "pad_bottom"} <= set(flat_contacts(m, mems["sheet"]))
    m, mems = mm.load(root / "gripper_drum" / "scene.xml")  # held by its frame, 0.1 m above the floor
    assert flat_contacts(m, mems["drum"]) == []
