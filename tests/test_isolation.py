"""Tests for the membrane's isolation from its host model (scene.py, declaration.py, mjcf.py).

A robot model's ``<default>`` classes (and ``<compiler>`` settings) must not reach what the package adds: the
membrane in a hostile host steps bit for bit like the same membrane alone, through ``add_membrane``, an MJCF
``<include>`` and ``<attach>``; settings that cannot be isolated are refused with their reason.
"""

import textwrap
import warnings

import mujoco
import numpy as np
import pytest

from msmtn_mj import Material, Mesh, add_membrane
from msmtn_mj.runtime import loading
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene import mjcf

#: Defaults of a hand model this package did not write, every physics attribute the membrane must not inherit.
HOSTILE_DEFAULTS = """
  <compiler angle="degree" autolimits="true"/>
  <default>
    <joint limited="true" range="0.15 1.35" armature="0.1" frictionloss="0.2" stiffness="3" springref="0.1"
           damping="0.5" margin="0.01"/>
    <geom contype="3" conaffinity="5" condim="6" friction="2 0.1 0.1" solref="0.5 0.2" solimp="0.1 0.2 0.01"
          margin="0.02" gap="0.01" priority="4"/>
    <default class="robot">
      <joint limited="true" range="-90 90" armature="0.01" damping="0.1"/>
    </default>
  </default>
"""
#: The robot itself, far from the membrane (its joints' range holds qpos 0: no active constraint).
ROBOT_BODIES = """
    <body name="palm" pos="3 3 1" childclass="robot" gravcomp="1">
      <joint name="wrist" type="hinge" axis="0 0 1"/>
      <geom type="box" size="0.05 0.05 0.01" mass="0.3"/>
      <body name="finger" pos="0.05 0 0">
        <joint name="knuckle" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.05 0 0" size="0.01" mass="0.05"/>
      </body>
    </body>
"""
TIMESTEP = 2e-4
#: Under a rotated attachment frame the same motion is computed through other round-offs (positions ~0.1 m).
_ROTATED_ATOL = 1e-12
STEPS = 150
MESH = Mesh.grid(0.2, 0.2, 5, 5)
MATERIAL = Material(1e5, 0.4, 0.001, 1000.0)


def _host(with_robot: bool = True) -> str:
    robot = ROBOT_BODIES if with_robot else ""
    return (f"<mujoco>{HOSTILE_DEFAULTS}<option timestep='{TIMESTEP}'/>"
            f"<worldbody>{robot}</worldbody></mujoco>")  # fmt: skip


def _python_spec(xml: str | None) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_string(xml) if xml else mujoco.MjSpec()
    spec.option.timestep = TIMESTEP
    add_membrane(spec, MESH, MATERIAL, name="m", fixed=MESH.boundary_vertices(), contact=True, pos=[0, 0, 0.5])
    return spec


def _trajectory(model: mujoco.MjModel, name: str) -> np.ndarray:
    """``(STEPS, n, 3)`` membrane-frame positions of membrane ``name``, sagging from rest under gravity."""
    membranes = membranes_from_model(model)
    mem = membranes[name]
    data = mujoco.MjData(model)
    out = []
    with MembraneForces(model, membranes):
        for _ in range(STEPS):
            mujoco.mj_step(model, data)
            out.append(mem.positions(data, frame="membrane"))
    assert data.ncon == 0 and np.isfinite(out[-1]).all()
    return np.array(out)


def test_hostile_defaults_python_spec_bit_identical():
    """add_membrane in a spec whose <default> sets limits, armature, friction loss, stiffness: same trajectory."""
    alone = mjcf.compile_spec(_python_spec(None))
    hosted = mjcf.compile_spec(_python_spec(_host()))
    a = _trajectory(alone, "m")
    assert np.abs(a[-1] - MESH.vertices).max() > 1e-4  # it moved: the comparison is not of two rest states
    np.testing.assert_array_equal(a, _trajectory(hosted, "m"))
    flex = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "m") for m in (alone, hosted)]
    for field in ("flex_contype", "flex_conaffinity", "flex_condim", "flex_friction", "flex_solref", "flex_solimp",
                  "flex_margin", "flex_gap", "flex_priority"):  # fmt: skip
        np.testing.assert_array_equal(getattr(alone, field)[flex[0]], getattr(hosted, field)[flex[1]], err_msg=field)


def test_hostile_defaults_would_leak_without_isolation():
    """The host really is hostile: a slide joint added to it without the layout's settings inherits the limits."""
    spec = mujoco.MjSpec.from_string(_host())
    body = spec.worldbody.add_body(name="probe")
    body.add_joint(name="probe/x", type=mujoco.mjtJoint.mjJNT_SLIDE)
    body.mass = 1.0
    body.inertia = [1.0, 1.0, 1.0]
    model = spec.compile()
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "probe/x")
    assert model.jnt_limited[j] and model.dof_armature[model.jnt_dofadr[j]] == pytest.approx(0.1)


_DRUM = """
    <body name="drum_frame" pos="0 0 0.5">
      <flexcomp name="drum" type="grid" dim="2" count="5 5 1" spacing="0.05 0.05 1" radius="0.002">
        <edge equality="false"/>
      </flexcomp>
    </body>
"""
_DECLARATION = """
  <custom>
    <text name="msmtn:drum" data="model=msmtn young=100000 poisson=0.4 thickness=0.001 density=1000 fixed=boundary"/>
  </custom>
"""


def _write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_mjcf_include_of_hostile_robot_bit_identical(tmp_path):
    """A scene that <include>s a robot with hostile defaults steps its declared membrane like the scene without."""
    _write(tmp_path, "robot.xml", f"<mujoco>{HOSTILE_DEFAULTS}<worldbody>{ROBOT_BODIES}</worldbody></mujoco>")
    scene = f"<mujoco><option timestep='{TIMESTEP}'/>{{include}}<worldbody>{_DRUM}</worldbody>{_DECLARATION}</mujoco>"
    alone, _ = loading.load(_write(tmp_path, "alone.xml", scene.format(include="")))
    hosted, _ = loading.load(_write(tmp_path, "hosted.xml", scene.format(include="<include file='robot.xml'/>")))
    j = [i for i in range(hosted.njnt) if (mujoco.mj_id2name(hosted, mujoco.mjtObj.mjOBJ_JOINT, i) or "")
         .startswith("drum_")]  # fmt: skip
    assert len(j) == 27 and not hosted.jnt_limited[j].any()  # 9 free vertices x 3, isolated from the include
    np.testing.assert_array_equal(_trajectory(alone, "drum"), _trajectory(hosted, "drum"))


def test_mjcf_attach_membrane_into_hostile_robot_bit_identical(tmp_path):
    """A drum model <attach>ed into a hostile robot scene steps like the drum alone (its names prefixed)."""
    drum = _write(tmp_path, "drum.xml", f"<mujoco><worldbody>{_DRUM}</worldbody>{_DECLARATION}</mujoco>")
    host = (f"<mujoco>{HOSTILE_DEFAULTS}<option timestep='{TIMESTEP}'/><asset><model name='drum' file='{drum.name}'/>"
            f"</asset><worldbody>{ROBOT_BODIES}<attach model='drum' body='drum_frame' prefix='d_'/></worldbody>"
            "</mujoco>")  # fmt: skip
    hosted, membranes = loading.load(_write(tmp_path, "host.xml", host))
    assert list(membranes) == ["d_drum"]
    alone, _ = loading.load(_write(tmp_path, "alone.xml", f"<mujoco><option timestep='{TIMESTEP}'/><worldbody>{_DRUM}"
                                                      f"</worldbody>{_DECLARATION}</mujoco>"))  # fmt: skip
    np.testing.assert_array_equal(_trajectory(alone, "drum"), _trajectory(hosted, "d_drum"))


def test_python_attach_under_a_moved_frame():
    """spec.attach of a membrane spec under a rotated, shifted frame: placed as MuJoCo placed it, at rest there."""
    child = _python_spec(None)
    host = mujoco.MjSpec.from_string(_host())
    frame = host.worldbody.add_frame(pos=[0.3, -0.2, 1.0], quat=[np.cos(0.3), 0, 0, np.sin(0.3)])
    host.attach(child, frame=frame, prefix="h_")
    model = mjcf.compile_spec(host)
    mem = membranes_from_model(model)["h_m"]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    # independent: the frame's transform applied by hand to the rest mesh placed at pos (0, 0, 0.5)
    rot = np.array([[np.cos(0.6), -np.sin(0.6), 0], [np.sin(0.6), np.cos(0.6), 0], [0, 0, 1]])
    expected = np.array([0.3, -0.2, 1.0]) + (MESH.vertices + [0, 0, 0.5]) @ rot.T
    np.testing.assert_allclose(mem.positions(data), expected, atol=1e-12)
    fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "h_m")
    flex_points = data.flexvert_xpos[model.flex_vertadr[fid] : model.flex_vertadr[fid] + model.flex_vertnum[fid]]
    np.testing.assert_allclose(flex_points, expected, atol=1e-12)  # the flex's fixed points moved with the frame
    alone = _trajectory(mjcf.compile_spec(_python_spec(None)), "m")
    np.testing.assert_allclose(_trajectory(model, "h_m"), alone, rtol=0, atol=_ROTATED_ATOL)


@pytest.mark.parametrize("compiler", ['settotalmass="5"', 'boundmass="1"'])
def test_compiler_mass_settings_refused(compiler):
    """<compiler> settings that rescale every body's mass would change the membrane: refused, naming them."""
    spec = _python_spec(
        f"<mujoco>{HOSTILE_DEFAULTS}<compiler {compiler}/><worldbody>{ROBOT_BODIES}</worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="settotalmass> or boundmass"):
        mjcf.compile_spec(spec)


def test_model_edited_after_compiling_refused():
    """Armature set on the compiled model reaches the vertex dofs: membranes_from_model names it."""
    model = mjcf.compile_spec(_python_spec(None))
    mem = next(iter(membranes_from_model(model).values()))
    model.dof_armature[mem.plan.dof[0, 0]] = 0.1
    with pytest.raises(ValueError, match="armature"):
        membranes_from_model(model)


def test_compile_prints_no_warning():
    """Plain spec.compile() of a spec with membranes (flex, no MuJoCo elasticity) raises no UserWarning."""
    spec = _python_spec(_host())
    with warnings.catch_warnings(record=True) as caught:
        spec.compile()
    assert not [w for w in caught if issubclass(w.category, UserWarning)]
    spec.flex("m").name = "renamed"  # the filter is for the membrane's flex only: MuJoCo's warning stays for others
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        spec.compile()
    assert any("not rigid" in str(w.message) for w in caught)
