"""Tests for rim.py: the fixed vertices' mass carried by the body that holds them."""

import mujoco
import numpy as np
import pytest

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import loading
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene import mjcf
from msmtn_mj.scene.rim import SPHERE_INERTIA, rim_inertial
from msmtn_mj.scene.spec import add_membrane, check_compiled

pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py

R, THICKNESS, DENSITY = 0.1, 0.002, 2000.0
MATERIAL = Material(1.0e5, 0.4, THICKNESS, DENSITY)
#: The disk's frame in the forearm's frame: off the joint axes and tilted, so that mass, COM and every inertia
#: component enter the joint torques.
DISK_POS = np.array([0.25, 0.05, -0.03])
DISK_QUAT = np.array([np.cos(0.4), 0.6 * np.sin(0.4), 0.0, 0.8 * np.sin(0.4)])
ARM_MASS = 0.15
#: Sums of a few hundred masses in another order: round-off.
_SUM_RTOL = 1e-12
#: The same point masses, composed by MuJoCo body by body and by rim.py in one body: round-off of the
#: composite-rigid-body sums and of the 3x3 eigen-decomposition MuJoCo applies to a full inertia.
_SAME_BODY_RTOL = 1e-9
#: The issue's criterion; the lumped disk (an inscribed 48-gon, masses at its vertices) differs from the
#: continuous thin disk by about 0.3 % in the torques at h = R / 8.
_DISK_RTOL = 0.01


def arm() -> mujoco.MjSpec:
    """Two hinged links (shoulder about y, elbow about a tilted axis) under gravity; the forearm ``fore``."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 5e-4  # under the membrane's stable limit (1.4 ms)
    upper = spec.worldbody.add_body(name="upper", pos=[0, 0, 1])
    upper.add_joint(name="shoulder", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
    upper.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0.3, 0, 0], size=[0.01, 0, 0], mass=0.1)
    fore = upper.add_body(name="fore", pos=[0.3, 0, 0])
    fore.add_joint(name="elbow", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1, 0, 1])
    fore.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0.2, 0, 0], size=[0.01, 0, 0], mass=0.05)
    return spec


def membrane_arm(mesh: Mesh, **kwargs):
    """The arm holding a rim-fixed disk membrane at ``DISK_POS``/``DISK_QUAT``: (model, record)."""
    spec = arm()
    rec = add_membrane(
        spec, mesh, MATERIAL, name="drum", model="msmtn", fixed=mesh.boundary_vertices(), parent="fore",
        pos=DISK_POS, quat=DISK_QUAT, **kwargs,
    )  # fmt: skip
    return mjcf.compile_spec(spec), rec


def independent_lumped_masses(mesh: Mesh) -> np.ndarray:
    """A third of each triangle's mass to each of its corners, one triangle at a time."""
    m = np.zeros(mesh.n_vertices)
    for tri in mesh.triangles:
        a, b, c = mesh.vertices[tri]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a))
        m[tri] += DENSITY * THICKNESS * area / 3.0
    return m


def rigid_disk_arm() -> mujoco.MjModel:
    """The arm holding a continuous thin rigid disk of the membrane's radius and areal density (formula)."""
    spec = arm()
    mass = DENSITY * THICKNESS * np.pi * R**2
    inertia = mass * R**2 * np.array([0.25, 0.25, 0.5])
    # ipos explicit: a spec body's starts unset (NaN), and MuJoCo 4.2 compiled it, geom-free, to the body's pos
    spec.body("fore").add_body(
        name="disk", pos=DISK_POS, quat=DISK_QUAT, mass=mass, inertia=inertia, ipos=[0, 0, 0], iquat=[1, 0, 0, 0],
        explicitinertial=True,
    )  # fmt: skip
    return spec.compile()


def point_mass_arm(mesh: Mesh, radius: float) -> mujoco.MjModel:
    """The arm holding one welded body per vertex: its lumped mass, the layout's small-sphere inertia."""
    spec = arm()
    frame = spec.body("fore").add_body(name="disk", pos=DISK_POS, quat=DISK_QUAT)
    for i, (m, p) in enumerate(zip(independent_lumped_masses(mesh), mesh.vertices, strict=True)):
        frame.add_body(
            name=f"p{i}", pos=p, mass=m, inertia=np.full(3, SPHERE_INERTIA * m * radius**2), ipos=[0, 0, 0],
            iquat=[1, 0, 0, 0], explicitinertial=True,
        )  # fmt: skip
    return spec.compile()


def arm_torques(model: mujoco.MjModel, states, membranes=None) -> np.ndarray:
    """``(k, 2)`` shoulder and elbow torques (``mj_inverse``) for ``(q, v, a)`` states; the membrane at rest on the arm.

    The membrane's dofs get zero position, velocity and acceleration: it moves rigidly with the forearm, so the arm
    feels it as a rigid body; ``membranes`` installed, its own forces act too (zero at rest).
    """
    data = mujoco.MjData(model)
    out = np.zeros((len(states), 2))
    for k, (q, v, a) in enumerate(states):
        data.qpos[:] = model.qpos0
        data.qvel[:] = 0.0
        data.qacc[:] = 0.0
        data.qpos[:2], data.qvel[:2], data.qacc[:2] = q, v, a
        if membranes is None:
            mujoco.mj_inverse(model, data)
        else:
            with MembraneForces(model, membranes):
                mujoco.mj_inverse(model, data)
        out[k] = data.qfrc_inverse[:2]
    return out


def swing_states(count=6):
    """Arm poses, joint speeds and accelerations of a swing, seeded."""
    rng = np.random.default_rng(0)
    return [(rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2), rng.uniform(-10, 10, 2)) for _ in range(count)]


def test_total_mass_is_the_hosts_plus_the_membranes():
    """With the rim carried the model weighs arm + density t A; without it, the free vertices' share only."""
    mesh = Mesh.grid(0.6, 0.4, 6, 4)
    carried, rec = membrane_arm(mesh)
    left_out, _ = membrane_arm(mesh, fixed_mass=False)
    area = 0.6 * 0.4
    np.testing.assert_allclose(carried.body_mass.sum(), ARM_MASS + DENSITY * THICKNESS * area, rtol=_SUM_RTOL)
    boundary = independent_lumped_masses(mesh)[mesh.boundary_vertices()].sum()
    np.testing.assert_allclose(
        left_out.body_mass.sum(), ARM_MASS + DENSITY * THICKNESS * area - boundary, rtol=_SUM_RTOL
    )  # the old model: the fixed vertices' mass missing
    rim = carried.body(rec.rim)
    assert rec.rim == "drum/rim" and rim.parentid[0] == carried.body("fore").id and rim.jntnum[0] == 0
    np.testing.assert_allclose(rim.mass[0], boundary, rtol=_SUM_RTOL)
    assert mujoco.mj_name2id(left_out, mujoco.mjtObj.mjOBJ_BODY, "drum/rim") < 0


def test_an_arm_swinging_a_rim_fixed_membrane_feels_a_rigid_disk():
    """Shoulder and elbow torques (gravity + swing) match a thin rigid disk of the same mass and inertia to 1 %."""
    mesh = Mesh.disk(R, R / 8)
    model, _ = membrane_arm(mesh)
    states = swing_states()
    rigid = arm_torques(rigid_disk_arm(), states)
    torques = arm_torques(model, states, membranes_from_model(model))
    np.testing.assert_allclose(torques, rigid, rtol=_DISK_RTOL)
    left_out, _ = membrane_arm(mesh, fixed_mass=False)
    old = arm_torques(left_out, states)
    assert np.min(np.abs(old / rigid - 1.0)) > 5 * _DISK_RTOL  # the model without the rim fails this test


def test_the_rim_body_composes_like_one_body_per_fixed_vertex():
    """Membrane on the arm = the same lumped masses as welded point bodies (MuJoCo composes them): round-off."""
    mesh = Mesh.disk(R, R / 4)
    model, rec = membrane_arm(mesh)
    states = swing_states()
    np.testing.assert_allclose(
        arm_torques(model, states), arm_torques(point_mass_arm(mesh, rec.radius), states), rtol=_SAME_BODY_RTOL
    )


def test_rim_inertial_of_a_ring_is_the_thin_ring_formula():
    """``k`` equal masses on a circle: M R^2 / 2 in the plane, M R^2 about the normal, plus the spheres' 2/5 M r^2."""
    k, mass, radius, r = 12, 0.3, 0.2, 0.01
    theta = 2 * np.pi * np.arange(k) / k
    points = np.column_stack([radius * np.cos(theta), radius * np.sin(theta), np.full(k, 0.05)])
    total, com, full = rim_inertial(np.full(k, mass / k), points + [1.0, -2.0, 0.0], r)
    sphere = 0.4 * mass * r**2
    np.testing.assert_allclose(total, mass, rtol=_SUM_RTOL)
    np.testing.assert_allclose(com, [1.0, -2.0, 0.05], atol=1e-15)
    want = [mass * radius**2 / 2 + sphere, mass * radius**2 / 2 + sphere, mass * radius**2 + sphere, 0, 0, 0]
    np.testing.assert_allclose(full, want, rtol=_SUM_RTOL, atol=1e-17)


def test_a_straight_fixed_edge_compiles():
    """Fixed vertices on a line have no inertia about it: the small spheres keep the rim body valid for MuJoCo."""
    mesh = Mesh.grid(0.4, 0.4, 4, 4)
    spec = arm()
    rec = add_membrane(spec, mesh, MATERIAL, name="flag", model="msmtn", fixed=[0, 1, 2, 3, 4], parent="fore")
    model = spec.compile()
    np.testing.assert_allclose(model.body(rec.rim).mass[0], independent_lumped_masses(mesh)[:5].sum(), rtol=_SUM_RTOL)
    assert np.all(model.body(rec.rim).inertia > 0.0)


def test_no_rim_under_the_world_and_bad_option_values():
    """A world-held membrane adds no body; ``fixed_mass`` takes only a bool."""
    mesh = Mesh.grid(0.4, 0.4, 2, 2)
    spec = mujoco.MjSpec()
    rec = add_membrane(spec, mesh, MATERIAL, name="m", model="msmtn", fixed=mesh.boundary_vertices())
    assert rec.rim is None and spec.compile().nbody == 1 + len(rec.free)
    for bad in ("false", 1, None):
        with pytest.raises(TypeError, match="fixed_mass must be True or False"):
            add_membrane(arm(), mesh, MATERIAL, name="m", fixed=[0], parent="fore", fixed_mass=bad)


def test_a_body_on_the_rim_name_is_refused():
    """The rim body's name ``{name}/rim`` already taken: ValueError naming it, nothing added."""
    spec = arm()
    spec.body("fore").add_body(name="m/rim")
    with pytest.raises(ValueError, match="m/rim"):
        add_membrane(spec, Mesh.grid(0.4, 0.4, 2, 2), MATERIAL, name="m", fixed=[0], parent="fore")


def test_a_rescaled_rim_mass_is_refused():
    """``<compiler settotalmass>`` rescales the rim body too: check_compiled names the body and the cause."""
    mesh = Mesh.grid(0.4, 0.4, 2, 2)
    spec = arm()
    rec = add_membrane(spec, mesh, MATERIAL, name="m", model="msmtn", fixed=[0, 1], parent="fore")
    model = spec.compile()
    check_compiled(model, rec)
    model.body_mass[model.body(rec.rim).id] *= 2.0
    with pytest.raises(ValueError, match="m/rim"):
        check_compiled(model, rec)


def test_the_rim_survives_fusestatic_and_an_xml_round_trip():
    """``<compiler fusestatic>`` keeps the rim body; to_xml and load give it the same mass, COM and inertia."""
    mesh = Mesh.disk(R, R / 4)
    spec = arm()
    spec.compiler.fusestatic = True
    rec = add_membrane(spec, mesh, MATERIAL, name="drum", fixed=mesh.boundary_vertices(), parent="fore", quat=DISK_QUAT)
    built = mjcf.compile_spec(spec)
    loaded, membranes = loading.load_string(spec.to_xml())
    assert membranes["drum"].record.rim == rec.rim
    a, b = built.body(rec.rim), loaded.body(rec.rim)
    assert a.parentid[0] == built.body("fore").id
    for field in ("mass", "ipos", "iquat", "inertia", "pos", "quat"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
