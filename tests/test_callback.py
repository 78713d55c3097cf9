"""Tests for callback.py (and the damping of damping.py it applies)."""

import ctypes
import dataclasses

import mujoco
import numpy as np
import pytest

from msmtn_mj.damping import Damping, StrainKinematics
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry
from msmtn_mj.runtime.membrane import Membrane, membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene.spec import FLEX_MODEL, add_membrane

_MAP_RTOL = 1e-10  # a Jacobian product against the same forces mapped another way: round-off only
_NATIVE_RTOL = 1e-9  # MuJoCo's StVK flex against the stand-in StVK (measured about 1e-12)
_XML_RTOL = 1e-4  # to_xml writes body positions with 6 digits: a prestrain of order 1e-6 / edge 0.25
_POWER_RTOL = 1e-9  # power in generalized coordinates against the strain-rate form, round-off
_STRAIN_ATOL = 1e-12  # Green strain of a homogeneous deformation, unit-sized coordinates
_RELAX_RTOL = 5e-3  # the bar: the damped run within 0.5 % of the static solution
_MOMENTUM_RTOL = 1e-9  # translating parent, Euler: momentum is updated exactly up to round-off

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)


# --- stand-in elastic models, independent of the package's -------------------------------------------------


class SpringStandIn:
    """Linear edge springs ``k (l - L)``: the smallest elastic model with the package's interface."""

    def __init__(self, mesh, k=50.0):
        t = mesh.triangles
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        self.edges = np.unique(e, axis=0)
        self.k = k
        self.rest = np.linalg.norm(np.diff(mesh.vertices[self.edges], axis=1)[:, 0], axis=1)

    def spring_forces(self, x):
        """``(springs,)`` tensions."""
        d = x[self.edges[:, 1]] - x[self.edges[:, 0]]
        return self.k * (np.linalg.norm(d, axis=1) - self.rest)

    def energy(self, x):
        """Spring energy."""
        return 0.5 * np.sum(self.spring_forces(x) ** 2) / self.k

    def forces(self, x):
        """``(n, 3)`` forces, minus the energy gradient."""
        d = x[self.edges[:, 1]] - x[self.edges[:, 0]]
        pull = (self.spring_forces(x) / np.linalg.norm(d, axis=1))[:, None] * d
        f = np.zeros_like(x)
        np.add.at(f, self.edges[:, 0], pull)
        np.add.at(f, self.edges[:, 1], -pull)
        return f


class StVKStandIn:
    """Saint Venant–Kirchhoff CST membrane in each triangle's edge-aligned rest frame, a per-triangle loop."""

    def __init__(self, mesh, material):
        rest = geometry.rest_coordinates(mesh.vertices, mesh.triangles)
        self.t = mesh.triangles
        self.dm_inv = np.linalg.inv(np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]], axis=2))
        self.at = geometry.areas(rest) * material.thickness
        self.D = material.D

    def _strain(self, x, e):
        F = np.stack([x[self.t[e, 1]] - x[self.t[e, 0]], x[self.t[e, 2]] - x[self.t[e, 0]]], 1) @ self.dm_inv[e]
        E = 0.5 * (F.T @ F - np.eye(2))
        return F, E, np.array([E[0, 0], E[1, 1], 2 * E[0, 1]])

    def energy(self, x):
        """StVK energy."""
        return sum(0.5 * self.at[e] * v @ self.D @ v for e in range(len(self.t)) for v in [self._strain(x, e)[2]])

    def forces(self, x):
        """``(n, 3)`` forces, minus the energy gradient."""
        f = np.zeros_like(x)
        for e in range(len(self.t)):
            F, _, v = self._strain(x, e)
            s = self.D @ v
            P = F @ np.array([[s[0], s[2]], [s[2], s[1]]])  # first Piola-Kirchhoff, (3, 2)
            h = -self.at[e] * P @ self.dm_inv[e].T  # forces on corners j, k
            f[self.t[e, 1]] += h[:, 0]
            f[self.t[e, 2]] += h[:, 1]
            f[self.t[e, 0]] -= h[:, 0] + h[:, 1]
        return f


def pressure_reference(x, triangles, p):
    """Follower pressure: each corner gets a third of ``p`` times the triangle's current area vector."""
    f = np.zeros_like(x)
    for tri in triangles:
        a = 0.5 * np.cross(x[tri[1]] - x[tri[0]], x[tri[2]] - x[tri[0]])
        f[tri] += p * a / 3.0
    return f


# --- scene helpers -----------------------------------------------------------------------------------------


def quat_about(axis, angle):
    """Unit quaternion of a rotation by ``angle`` about ``axis``."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def rotation(quat):
    """Rotation matrix of a quaternion, written out (not through MuJoCo)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def robot_spec(*, gravity=True):
    """A free base with a hinged link: the link is a rotated, moving parent."""
    spec = mujoco.MjSpec()
    if not gravity:
        spec.option.gravity = [0, 0, 0]
    base = spec.worldbody.add_body(name="base", pos=[0, 0, 1], quat=quat_about([1, 2, 3], 0.4))
    base.add_freejoint(name="free")
    base.add_geom(size=[0.1, 0, 0], mass=2.0)
    link = base.add_body(name="link", pos=[0.2, 0, 0.1], quat=quat_about([0, 1, 0], 0.8))
    link.add_joint(name="hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    link.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], mass=0.5)
    return spec


def random_state(model, data, rng, *, scale=0.02):
    """Random pose (deformed membranes, turned robot) and velocity, then mj_forward."""
    data.qpos[:] = model.qpos0 + rng.normal(scale=scale, size=model.nq)
    if model.nq > model.nv:  # a free joint: keep its quaternion a unit one
        data.qpos[3:7] = quat_about(rng.normal(size=3), rng.uniform(0, 3))
    data.qvel[:] = rng.normal(scale=0.5, size=model.nv)
    mujoco.mj_forward(model, data)


def world_positions(model, data, rec):
    """Vertex positions in the world from the bodies, computed without the package."""
    parent = 0 if rec.parent is None else model.body(rec.parent).id
    rp, pp = data.xmat[parent].reshape(3, 3), data.xpos[parent]
    x = pp + (rec.pos + rec.mesh.vertices @ rotation(rec.quat).T) @ rp.T
    x[rec.free] = data.xpos[[model.body(b).id for b in rec.bodies]]
    return x, pp + rp @ rec.pos, rp @ rotation(rec.quat)


def mapped_by_hand(model, data, rec, forces_mem):
    """``sum_i J_i^T f_i`` over all vertices, each with MuJoCo's full point Jacobian."""
    x, origin, rot = world_positions(model, data, rec)
    f = forces_mem((x - origin) @ rot) @ rot.T
    parent = 0 if rec.parent is None else model.body(rec.parent).id
    owner = np.full(len(x), parent)
    owner[rec.free] = [model.body(b).id for b in rec.bodies]
    qfrc = np.zeros(model.nv)
    jacp = np.zeros((3, model.nv))
    for i in range(len(x)):
        mujoco.mj_jac(model, data, jacp, None, x[i], int(owner[i]))
        qfrc += jacp.T @ f[i]
    return qfrc


def passive_with(model, data, membranes):
    """``qfrc_passive`` after mj_forward with and without the membranes installed."""
    mujoco.mj_forward(model, data)
    bare = data.qfrc_passive.copy()
    with MembraneForces(model, membranes):
        mujoco.mj_forward(model, data)
        on = data.qfrc_passive.copy()
    return bare, on


def assert_close(actual, expected, rtol):
    """Relative to the largest expected entry: entries near zero are judged on the same scale."""
    scale = max(np.abs(expected).max(), 1e-300)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * scale)


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def grid_edges(mesh):
    """Boundary vertices of a rectangular grid."""
    v = mesh.vertices
    return np.flatnonzero(
        np.isclose(np.abs(v[:, 0]), np.abs(v[:, 0]).max()) | np.isclose(np.abs(v[:, 1]), np.abs(v[:, 1]).max())
    )


# --- forces ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("parent", [None, "link"])
@pytest.mark.parametrize("pressure", [0.0, 300.0])
def test_forces_reach_qfrc_passive(parent, pressure):
    """qfrc_passive gains exactly sum_i J_i^T f_i of the model's forces, rotated placement, moving parent."""
    mesh = Mesh.grid(0.6, 0.4, 3, 2)
    spec = robot_spec()
    quat = quat_about([0.2, 1.0, -0.4], 1.3)
    elastic = StVKStandIn(mesh, MATERIAL)
    rec = add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model=elastic,
        fixed=[0, 1, 2],
        parent=parent,
        pos=[0.1, -0.2, 0.3],
        quat=quat,
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    random_state(model, data, np.random.default_rng(0))
    membrane = membranes_from_model(model, models={"m": elastic})["m"]
    membrane.pressure = pressure
    bare, on = passive_with(model, data, membrane)
    expected = mapped_by_hand(
        model, data, rec, lambda x: elastic.forces(x) + pressure_reference(x, mesh.triangles, pressure)
    )
    assert np.abs(expected).max() > 0.0
    assert_close(on - bare, expected, _MAP_RTOL)


def test_native_flex_matches_an_independent_stvk():
    """model='mujoco-flex' puts the material's StVK membrane into MuJoCo's qfrc_passive, moving parent too."""
    mesh = Mesh.grid(0.6, 0.4, 3, 2)
    spec = robot_spec()
    rec = add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model=FLEX_MODEL,
        fixed=[0, 4],
        parent="link",
        quat=quat_about([1, 0, 0], 0.7),
        damping=Damping(strain=1e-9),
    )
    without = robot_spec().compile()
    model = spec.compile()
    data = mujoco.MjData(model)
    random_state(model, data, np.random.default_rng(1))
    data.qvel[:] = 0.0  # no damping forces
    mujoco.mj_forward(model, data)
    elastic = StVKStandIn(mesh, MATERIAL)
    expected = mapped_by_hand(model, data, rec, elastic.forces)
    # the robot's own passive forces are zero here (no springs, no damping, no velocity)
    assert without.nv < model.nv
    assert_close(data.qfrc_passive, expected, _NATIVE_RTOL)
    membrane = membranes_from_model(model)["m"]
    np.testing.assert_allclose(
        membrane.energy(data), elastic.energy(membrane.positions(data, frame="membrane")), rtol=_NATIVE_RTOL
    )
    bare, on = passive_with(model, data, membrane)
    np.testing.assert_array_equal(on, bare)  # nothing to add: no pressure, no mass damping


def test_several_membranes_in_one_model():
    """Each membrane adds its own model's forces; the callback applies them all."""
    spec = robot_spec()
    mesh_a, mesh_b = Mesh.grid(0.5, 0.5, 2, 2), Mesh.grid(0.3, 0.6, 1, 3, diagonal="alternate")
    soft = Material(2000.0, 0.2, 0.01, 50.0)
    a_model, b_model = StVKStandIn(mesh_a, MATERIAL), SpringStandIn(mesh_b)
    rec_a = add_membrane(spec, mesh_a, MATERIAL, name="a", model=a_model, fixed=[0], pos=[0, 0, 2])
    rec_b = add_membrane(
        spec,
        mesh_b,
        soft,
        name="b",
        model=b_model,
        fixed=[0, 1],
        parent="link",
        quat=quat_about([0, 0, 1], 0.5),
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    random_state(model, data, np.random.default_rng(2))
    membranes = membranes_from_model(model, models={"a": a_model, "b": b_model})
    bare, on = passive_with(model, data, membranes)
    expected = mapped_by_hand(model, data, rec_a, a_model.forces) + mapped_by_hand(model, data, rec_b, b_model.forces)
    assert_close(on - bare, expected, _MAP_RTOL)
    np.testing.assert_allclose(
        membranes["b"].spring_forces(data),
        b_model.spring_forces(membranes["b"].positions(data, frame="membrane")),
    )


def test_handles_by_name_after_an_xml_round_trip():
    """Handles rebuilt from XML, model looked up by name, give the same forces (to the 6-digit XML)."""
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    spec = robot_spec()
    add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model="fem",
        fixed=grid_edges(mesh),
        parent="link",
        quat=quat_about([1, 1, 0], 0.3),
    )
    results = []
    for s in (spec, mujoco.MjSpec.from_string(spec.to_xml())):
        model = s.compile()
        data = mujoco.MjData(model)
        random_state(model, data, np.random.default_rng(3))
        membrane = membranes_from_model(model)["m"]
        results.append(membrane.qfrc(model, data))
    assert np.abs(results[0]).max() > 0.0
    assert_close(results[1], results[0], _XML_RTOL)


def test_spring_forces_need_a_spring_model():
    """spring_forces raises AttributeError for a model without springs."""
    spec = mujoco.MjSpec()
    add_membrane(spec, Mesh.grid(1, 1, 1, 1), MATERIAL, name="m", model="fem", fixed=[0])
    model = spec.compile()
    with pytest.raises(AttributeError, match="spring_forces"):
        membranes_from_model(model)["m"].spring_forces(mujoco.MjData(model))


# --- strain, stress, energy --------------------------------------------------------------------------------


def test_strain_and_stress_of_a_homogeneous_deformation():
    """A homogeneous in-plane stretch and shear gives its Green strain and D times it in every triangle."""
    mesh = Mesh.grid(1.0, 0.6, 4, 3, diagonal="unionjack")
    spec = robot_spec()
    material = Material.orthotropic(9e4, 3e4, 1e4, 0.3, angle=0.4, thickness=0.002, density=5.0)
    add_membrane(spec, mesh, material, name="m", model="fem", parent="link", quat=quat_about([1, 2, 0], 0.9))
    model = spec.compile()
    data = mujoco.MjData(model)
    random_state(model, data, np.random.default_rng(4))
    membrane = membranes_from_model(model)["m"]
    A = np.array([[1.05, 0.02], [0.0, 0.97]])  # x -> A x in the membrane plane
    u = np.zeros_like(mesh.vertices)
    u[:, :2] = mesh.vertices[:, :2] @ (A - np.eye(2)).T
    for b, i in zip(membrane.plan.body, membrane.record.free):  # qpos of a vertex: displacement, membrane frame
        data.qpos[model.jnt_qposadr[model.body_jntadr[b]] + np.arange(3)] = u[i]
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(membrane.displacements(data), u, atol=_STRAIN_ATOL)
    E = 0.5 * (A.T @ A - np.eye(2))
    strain = np.array([E[0, 0], E[1, 1], 2 * E[0, 1]])
    np.testing.assert_allclose(membrane.strain(data), np.tile(strain, (mesh.n_triangles, 1)), atol=_STRAIN_ATOL)
    np.testing.assert_allclose(membrane.stress(data), np.tile(material.D @ strain, (mesh.n_triangles, 1)), rtol=1e-9)


def test_rigid_motion_of_the_parent_does_not_strain():
    """Moving and turning the parent carries the membrane along: zero strain, zero energy, zero forces."""
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    spec = robot_spec()
    add_membrane(spec, mesh, MATERIAL, name="m", model="fem", fixed=[0, 3], parent="link")
    model = spec.compile()
    data = mujoco.MjData(model)
    random_state(model, data, np.random.default_rng(5))
    membrane = membranes_from_model(model)["m"]
    data.qpos[8:] = 0.0  # vertex dofs at rest (after the free base, 7, and the hinge, 1), the robot anywhere
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(membrane.strain(data), 0.0, atol=_STRAIN_ATOL)
    assert abs(membrane.energy(data)) < _STRAIN_ATOL
    mujoco.mj_comPos(model, data)
    np.testing.assert_allclose(membrane.qfrc(model, data), 0.0, atol=1e-9)


# --- damping -----------------------------------------------------------------------------------------------


def test_kelvin_voigt_power_is_never_positive():
    """Random states, anisotropic D: power of the strain-rate forces is -beta sum A t dE^T D dE <= 0."""
    rng = np.random.default_rng(6)
    mesh = Mesh.grid(1.0, 1.0, 3, 3, diagonal="alternate")
    material = Material.orthotropic(9e4, 3e4, 1e4, 0.3, angle=0.7, thickness=0.002)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, material.thickness, material.D)
    for _ in range(20):
        x = mesh.vertices + rng.normal(scale=0.1, size=mesh.vertices.shape)
        v = rng.normal(size=x.shape)
        f = kin.kelvin_voigt_forces(x, v, 0.01)
        power = np.sum(f * v)
        assert power <= 0.0
        np.testing.assert_allclose(power, -kin.dissipation(x, v, 0.01), rtol=_POWER_RTOL)
        omega, a = rng.normal(size=3), rng.normal(size=3)
        rigid = a + np.cross(omega, x)
        np.testing.assert_allclose(kin.kelvin_voigt_forces(x, rigid, 0.01), 0.0, atol=1e-9 * np.abs(f).max())


@pytest.mark.parametrize("contact", [False, True])
def test_damping_power_in_generalized_coordinates(contact):
    """With a moving parent, qvel . qfrc of the membrane damping is minus its dissipation, <= 0."""
    mesh = Mesh.grid(0.6, 0.6, 3, 3)
    spec = robot_spec()
    alpha, beta = 20.0, 2e-3
    elastic = StVKStandIn(mesh, MATERIAL)
    rec = add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model=elastic,
        fixed=[0, 1],
        parent="link",
        contact=contact,
        damping=Damping(mass=alpha, strain=beta, edge=1e-6 * contact),
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    undamped = Membrane(model, dataclasses.replace(rec, damping=Damping()), elastic=elastic)
    damped = Membrane(model, rec, elastic=elastic)
    rng = np.random.default_rng(7)
    for _ in range(5):
        random_state(model, data, rng, scale=0.05)
        qfrc = damped.qfrc(model, data) - undamped.qfrc(model, data)
        x, v = damped.positions(data, frame="membrane"), damped.velocities(data)
        loss = damped.kinematics.dissipation(x, v, beta)
        if contact:  # MuJoCo refuses joint damping on flex bodies: the callback applies alpha itself
            loss += alpha * np.sum(rec.masses[:, None] * v**2)
        else:
            assert np.allclose(model.dof_damping[damped.plan.dof.ravel()], alpha * np.repeat(rec.masses[rec.free], 3))
        power = data.qvel @ qfrc
        assert power <= 0.0
        np.testing.assert_allclose(power, -loss, rtol=_POWER_RTOL)


def test_relative_velocities_are_the_joint_rates():
    """velocities() is the vertex velocity minus the parent's there, in the membrane frame."""
    mesh = Mesh.grid(0.6, 0.6, 2, 2)
    spec = robot_spec()
    rec = add_membrane(
        spec, mesh, MATERIAL, name="m", model="fem", fixed=[0], parent="link", quat=quat_about([3, 1, 1], 2.0)
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    random_state(model, data, np.random.default_rng(8))
    membrane = membranes_from_model(model)["m"]
    x, _, rot = world_positions(model, data, rec)
    jac_v, jac_p = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    link = model.body("link").id
    for i, b in zip(rec.free, rec.bodies):
        mujoco.mj_jac(model, data, jac_v, None, x[i], model.body(b).id)
        mujoco.mj_jac(model, data, jac_p, None, x[i], link)
        np.testing.assert_allclose(membrane.velocities(data)[i], rot.T @ ((jac_v - jac_p) @ data.qvel), atol=1e-12)


# --- installation ------------------------------------------------------------------------------------------


def simple_scene(model_name="fem"):
    """A drum held by the robot's link, edges fixed."""
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    spec = robot_spec()
    spec.option.timestep = 2e-4
    add_membrane(spec, mesh, MATERIAL, name="m", model=model_name, fixed=grid_edges(mesh), parent="link", damping=5.0)
    return spec


def trajectory(model, steps=60, seed=9):
    """``(steps, nq)`` qpos of a run from a seeded random velocity, on a fresh MjData."""
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    data.qvel[:] = rng.normal(scale=0.2, size=model.nv)
    out = []
    for _ in range(steps):
        mujoco.mj_step(model, data)
        out.append(data.qpos.copy())
    return np.array(out)


def test_user_callback_is_chained_and_restored():
    """A user's passive callback keeps running while installed, and is restored on exit and on error."""
    model = simple_scene().compile()
    data = mujoco.MjData(model)
    calls = []

    def user(m, d):
        calls.append(m is model)
        d.qfrc_passive[0] += 1.25

    mujoco.set_mjcb_passive(user)
    membrane = membranes_from_model(model)["m"]
    random_state(model, data, np.random.default_rng(10))
    user_only = data.qfrc_passive.copy()
    with MembraneForces(model, membrane):
        assert mujoco.get_mjcb_passive() is not user
        mujoco.mj_forward(model, data)
        assert_close(data.qfrc_passive, user_only + membrane.qfrc(model, data), _MAP_RTOL)
    assert mujoco.get_mjcb_passive() is user and calls == [True, True]
    with pytest.raises(RuntimeError, match="inside"):
        with MembraneForces(model, membrane):
            raise RuntimeError("inside")
    assert mujoco.get_mjcb_passive() is user
    mujoco.set_mjcb_passive(None)


def test_native_previous_callback_is_chained():
    """A previously installed ctypes callback is called with the raw pointers and put back afterwards."""
    model = simple_scene().compile()
    data = mujoco.MjData(model)
    calls = []

    @ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)
    def native(m, d):
        calls.append((m, d))

    mujoco.set_mjcb_passive(native)
    try:
        with MembraneForces(model, membranes_from_model(model)):
            mujoco.mj_forward(model, data)
        assert calls[-1] == (model._address, data._address)
        assert mujoco.get_mjcb_passive() is native
    finally:
        mujoco.set_mjcb_passive(None)


def test_an_error_in_the_model_propagates_and_uninstalls():
    """An exception from the elastic model leaves mj_step, and the context still restores the callback."""

    class Broken:
        def forces(self, x):
            raise FloatingPointError("model blew up")

    spec = mujoco.MjSpec()
    add_membrane(spec, Mesh.grid(1, 1, 1, 1), MATERIAL, name="m", model=Broken(), fixed=[0])
    model = spec.compile()
    membranes = membranes_from_model(model, models={"m": Broken()})
    with pytest.raises(FloatingPointError, match="blew up"):
        with MembraneForces(model, membranes):
            mujoco.mj_step(model, mujoco.MjData(model))
    assert mujoco.get_mjcb_passive() is None


def test_uninstalled_runs_are_bitwise_identical():
    """After uninstall MuJoCo steps exactly as if nothing had ever been installed."""
    model = simple_scene().compile()
    never = trajectory(model)
    with MembraneForces(model, membranes_from_model(model)):
        during = trajectory(model)
    after = trajectory(model)
    assert not np.array_equal(during, never)
    np.testing.assert_array_equal(after, never)


def test_two_models_in_one_process():
    """The callback ignores models it was not given; nested installs drive each model with its own handles."""
    m1, m2 = simple_scene().compile(), simple_scene().compile()
    pure2 = trajectory(m2)
    h1, h2 = membranes_from_model(m1), membranes_from_model(m2)
    with MembraneForces(m1, h1):
        np.testing.assert_array_equal(trajectory(m2), pure2)  # unknown model: untouched
        with pytest.raises(ValueError, match="already installed"):
            MembraneForces(m1, h1).__enter__()
        with pytest.raises(ValueError, match="another MjModel"):
            MembraneForces(m1, h2)
        with MembraneForces(m2, h2):
            for m, h in ((m1, h1), (m2, h2)):
                d = mujoco.MjData(m)
                random_state(m, d, np.random.default_rng(11))  # mj_forward with both installed
                own = h["m"].qfrc(m, d)
                assert np.abs(own).max() > 0.0
                bare = mujoco.MjData(m)
                bare.qpos[:], bare.qvel[:] = d.qpos, d.qvel
                assert_close(d.qfrc_passive, _bare_passive(m, bare) + own, _MAP_RTOL)


def _bare_passive(model, data):
    """qfrc_passive with no callback at all, the installed one put back afterwards."""
    installed = mujoco.get_mjcb_passive()
    mujoco.set_mjcb_passive(None)
    try:
        mujoco.mj_forward(model, data)
        return data.qfrc_passive.copy()
    finally:
        mujoco.set_mjcb_passive(installed)


def test_pressure_set_while_running():
    """membrane.pressure changes the forces from the next call on."""
    model = simple_scene().compile()
    data = mujoco.MjData(model)
    membrane = membranes_from_model(model)["m"]
    rec = membrane.record
    with MembraneForces(model, membrane):
        mujoco.mj_forward(model, data)
        before = data.qfrc_passive.copy()
        membrane.pressure = 40.0
        mujoco.mj_forward(model, data)
        after = data.qfrc_passive.copy()
    expected = mapped_by_hand(model, data, rec, lambda x: pressure_reference(x, rec.mesh.triangles, 40.0))
    assert_close(after - before, expected, _MAP_RTOL)
    with pytest.raises(ValueError, match="pressure"):
        membrane.pressure = float("inf")


# --- dynamics ----------------------------------------------------------------------------------------------


def test_membrane_on_a_pushed_body_conserves_momentum():
    """No gravity, a force on the holding body: momentum changes by its impulse, the membrane follows."""
    mesh = Mesh.grid(0.5, 0.5, 3, 3)
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    spec.option.timestep = 2e-4
    holder = spec.worldbody.add_body(name="holder", quat=quat_about([1, 1, 1], 0.5))
    for axis in np.eye(3):  # a translating holder: Euler updates momentum exactly
        holder.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    holder.add_geom(size=[0.05, 0, 0], mass=0.3)
    elastic = SpringStandIn(mesh, k=30.0)
    add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model=elastic,
        fixed=grid_edges(mesh),
        parent="holder",
        pos=[0.3, 0, 0],
        quat=quat_about([0, 1, 0], 0.4),
        damping=3.0,
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    membrane = membranes_from_model(model, models={"m": elastic})["m"]
    data.qvel[3:] = np.random.default_rng(12).normal(scale=0.05, size=model.nv - 3)  # vibrating membrane
    mujoco.mj_forward(model, data)
    force = np.array([2.0, -1.0, 0.5])
    holder = model.body("holder").id
    data.xfrc_applied[holder, :3] = force
    total = model.body_subtreemass[0]

    def momentum():
        mujoco.mj_forward(model, data)  # cvel of the current qvel (mj_step leaves that of the step's start)
        mujoco.mj_subtreeVel(model, data)
        return total * data.subtree_linvel[0].copy()

    p0, start, holder_start = momentum(), membrane.positions(data).mean(axis=0), data.xpos[holder].copy()
    steps = 2000
    with MembraneForces(model, membrane):
        for _ in range(steps):
            mujoco.mj_step(model, data)
    impulse = force * steps * model.opt.timestep
    np.testing.assert_allclose(momentum() - p0, impulse, rtol=0, atol=_MOMENTUM_RTOL * np.abs(impulse).max())
    moved = membrane.positions(data).mean(axis=0) - start
    travel = data.xpos[holder] - holder_start
    assert np.linalg.norm(travel) > 0.5
    # it follows; a flat spring net has no transverse stiffness at rest, so it sags under the push
    np.testing.assert_allclose(moved, travel, atol=0.1 * np.linalg.norm(travel))
    assert np.abs(membrane.displacements(data)).max() < 0.1 * np.linalg.norm(travel)


@pytest.mark.parametrize("model_name", ["fem", "msmtn", "vangelder", "lloyd"])
@pytest.mark.slow
def test_damped_relaxation_reaches_the_static_solution(model_name):
    """Unit square, edges fixed, 0.1 N at the centre: the damped MuJoCo run ends within 0.5 % of statics."""
    statics = pytest.importorskip("msmtn_mj.statics")
    if model_name not in statics.MODELS:
        pytest.skip(f"model {model_name!r} not registered yet")
    mesh = Mesh.grid(1.0, 1.0, 10, 10)
    material = Material(80000.0, 0.4, 0.001, 0.01 / 0.001)  # total mass 0.01
    fixed = grid_edges(mesh)
    centre = mesh.vertex_nearest((0.0, 0.0))
    loads = np.zeros_like(mesh.vertices)
    loads[centre, 2] = 0.1
    static = statics.solve_static(mesh, material, fixed=fixed, loads=loads, model=model_name)

    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    spec.option.timestep = 4e-4  # Euler's stability limit is about 0.67 ms here
    add_membrane(spec, mesh, material, name="sq", model=model_name, fixed=fixed, damping=30.0)
    model = spec.compile()
    data = mujoco.MjData(model)
    membrane = membranes_from_model(model)["sq"]
    data.xfrc_applied[model.body(f"sq/v{centre}").id, :3] = loads[centre]
    with MembraneForces(model, membrane):
        for _ in range(3000):
            mujoco.mj_step(model, data)
    u = membrane.displacements(data)
    scale = np.abs(static).max()
    assert scale > 0.01
    np.testing.assert_allclose(u, static, rtol=0, atol=_RELAX_RTOL * scale)
    assert np.abs(data.qvel).max() < 1e-2 * scale  # at rest: under 1 % of the deflection per second


@pytest.mark.slow
@pytest.mark.parametrize("contact", [True, False])
def test_contact_flex_catches_a_ball(contact):
    """With contact=True a dropped ball bounces off the drum; without, it falls through."""
    mesh = Mesh.grid(1.0, 1.0, 8, 8)
    spec = mujoco.MjSpec()
    spec.option.timestep = 2e-4
    ball = spec.worldbody.add_body(name="ball", pos=[0, 0, 0.2])
    ball.add_freejoint()
    ball.add_geom(size=[0.1, 0, 0], mass=0.01)
    add_membrane(
        spec, mesh, MATERIAL, name="drum", model="fem", fixed=grid_edges(mesh), contact=contact,
        damping=Damping(mass=30.0, edge=1e-6 if contact else 0.0),
    )  # fmt: skip
    model = spec.compile()
    data = mujoco.MjData(model)
    lowest = np.inf
    with MembraneForces(model, membranes_from_model(model)):
        for _ in range(1500):  # 0.3 s: free fall would take the ball to z = -0.24
            mujoco.mj_step(model, data)
            lowest = min(lowest, data.qpos[2])
    if contact:
        assert lowest > -0.1  # the centre sags about 0.1 under the ball, radius 0.1
    else:
        assert lowest < -0.2


def _stiff_square_scene(dt, cells=6, alpha=20.0):
    """The paper's square (total mass 0.01) at timestep ``dt``, 0.1 N on the centre vertex, gravity off."""
    from msmtn_mj import Damping, Material, Mesh, add_membrane, membranes_from_model

    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    mat = Material(80000.0, 0.4, 0.001, 10.0)
    spec = mujoco.MjSpec()
    spec.option.timestep = dt
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, mat, name="sq", model="msmtn", fixed=mesh.boundary_vertices(), damping=Damping(mass=alpha))
    m = spec.compile()
    d = mujoco.MjData(m)
    mems = membranes_from_model(m)
    centre = mesh.vertex_nearest((0.0, 0.0))
    d.xfrc_applied[mems["sq"].plan.body[list(mems["sq"].plan.free).index(centre)], 2] = 0.1
    return mesh, mat, m, d, mems, centre


@pytest.mark.slow
def test_implicit_membrane_runs_at_2ms_where_explicit_diverges():
    """At MuJoCo's default 2 ms (about 2x the Euler limit) implicit settles, explicit diverges and is caught.

    The implicit option settles on the static solution; the explicit callback diverges and the guard names
    the membrane, after one timestep warning.
    """
    import warnings as _warnings

    from msmtn_mj import solve_static
    from msmtn_mj.runtime.divergence import DivergenceError
    from msmtn_mj.runtime.stability import UnstableTimestepWarning, stable_timestep

    mesh, mat, m, d, mems, centre = _stiff_square_scene(0.002)
    limit = stable_timestep(mesh, mat, model="msmtn", fixed=mesh.boundary_vertices()).dt_limit
    assert 0.002 > 1.5 * limit
    u = solve_static(
        mesh,
        mat,
        fixed=mesh.boundary_vertices(),
        loads=np.eye(1, mesh.n_vertices, centre).T @ np.array([[0.0, 0.0, 0.1]]),
        model="msmtn",
    )
    with MembraneForces(m, mems, implicit=True):
        for _ in range(400):
            mujoco.mj_step(m, d)
    w = mems["sq"].displacements(d)[centre, 2]
    assert abs(w / u[centre, 2] - 1.0) < 5e-3
    mesh, mat, m, d, mems, centre = _stiff_square_scene(0.002)
    d.qvel[:] = 1e-3 * np.random.default_rng(0).standard_normal(m.nv)
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        with pytest.raises(DivergenceError, match="'sq'"), MembraneForces(m, mems):
            for _ in range(2000):
                mujoco.mj_step(m, d)
    assert sum(issubclass(w.category, UnstableTimestepWarning) for w in caught) == 1


def test_implicit_option_refuses_rk4():
    """RK4 calls the callback four times per step: the implicit effective force is an Euler construction."""
    _, _, m, d, mems, _ = _stiff_square_scene(0.002)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    with pytest.raises(ValueError, match="Euler"):
        with MembraneForces(m, mems, implicit=True):
            pass
    assert mujoco.get_mjcb_passive() is None


@pytest.mark.slow
def test_implicit_is_unchanged_by_mj_forward_between_steps_and_keeps_one_history_per_data():
    """An extra mj_forward at the same time reuses the step's forces; a second MjData has its own history."""
    _, _, m, d, mems, centre = _stiff_square_scene(0.002)
    d2 = mujoco.MjData(m)
    d2.xfrc_applied[:] = d.xfrc_applied
    d3 = mujoco.MjData(m)
    d3.xfrc_applied[:] = d.xfrc_applied
    with MembraneForces(m, mems, implicit=True):
        for _ in range(60):
            mujoco.mj_step(m, d)
            mujoco.mj_step(m, d2)
            mujoco.mj_forward(m, d2)  # e.g. a viewer or a sensor read between steps
            mujoco.mj_step(m, d3)  # interleaved with d: each MjData keeps its own estimate
    # equal up to the implicit Newton tolerance (1e-8 of the forces) and the shared exact-slave warm start;
    # without per-data histories the extra mj_forward makes the run diverge (DivergenceError)
    np.testing.assert_allclose(d2.qpos, d.qpos, rtol=0, atol=1e-8)
    np.testing.assert_allclose(d3.qpos, d.qpos, rtol=0, atol=1e-8)
    assert mems["sq"].displacements(d)[centre, 2] > 0.01
