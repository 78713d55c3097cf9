"""Tests for scene/spec.py."""

import json

import mujoco
import numpy as np
import pytest

from msmtn_mj.damping import Damping
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.spec import FLEX_MODEL, add_membrane, lumped_masses, read_membranes

_MASS_RTOL = 1e-12  # sums of a few hundred positive terms
_XML_ATOL = 1e-5  # to_xml writes body positions with 6 significant digits
_POSE_ATOL = 1e-12  # one rotation and translation of unit-sized coordinates

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)


def edge_vertices(mesh: Mesh) -> list[int]:
    """Boundary vertices of a rectangular grid."""
    v = mesh.vertices
    lo, hi = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
    on = np.isclose(v[:, 0], lo[0]) | np.isclose(v[:, 0], hi[0]) | np.isclose(v[:, 1], lo[1])
    return np.flatnonzero(on | np.isclose(v[:, 1], hi[1])).tolist()


def quat_about(axis, angle) -> np.ndarray:
    """Unit quaternion of a rotation by ``angle`` about ``axis``."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def rotation(quat) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), written out (not through MuJoCo)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def spec_with_arm() -> mujoco.MjSpec:
    """A spec with a hinged, rotated body ``arm``."""
    spec = mujoco.MjSpec()
    arm = spec.worldbody.add_body(name="arm", pos=[0.1, -0.2, 1.0], quat=quat_about([1, 1, 0], 0.6))
    arm.add_joint(name="hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    arm.add_geom(size=[0.05, 0, 0], mass=1.0)
    return spec


def test_lumped_masses_sum_to_the_membrane_mass():
    """Lumped vertex masses add up to density * thickness * area, each a third of its triangles."""
    mesh = Mesh.grid(1.2, 0.8, 6, 4, diagonal="unionjack")
    m = lumped_masses(mesh, MATERIAL)
    np.testing.assert_allclose(m.sum(), MATERIAL.density * MATERIAL.thickness * 1.2 * 0.8, rtol=_MASS_RTOL)
    cell = 0.2 * 0.2
    count = np.zeros(mesh.n_vertices)
    for tri in mesh.triangles:
        count[tri] += 1
    np.testing.assert_allclose(m, MATERIAL.areal_density * count * 0.5 * cell / 3.0, rtol=_MASS_RTOL)


@pytest.mark.parametrize("fixed_mass", [True, False])
def test_free_vertices_become_bodies_and_fixed_ones_add_no_dof(fixed_mass):
    """The dof count is 3 x free vertices; fixed vertices add no dof, their mass one rim body (or nothing)."""
    mesh = Mesh.grid(1.0, 1.0, 5, 5)
    fixed = edge_vertices(mesh)
    spec = spec_with_arm()
    base = spec.compile()
    rec = add_membrane(spec, mesh, MATERIAL, name="m", model="fem", fixed=fixed, parent="arm", fixed_mass=fixed_mass)
    model = spec.compile()
    n_free = mesh.n_vertices - len(fixed)
    assert len(rec.free) == n_free and model.nv == base.nv + 3 * n_free
    assert model.nbody == base.nbody + n_free + fixed_mass and (rec.rim == "m/rim") == fixed_mass
    bodies = [model.body(b).id for b in rec.bodies]
    np.testing.assert_allclose(model.body_mass[bodies], rec.masses[rec.free], rtol=_MASS_RTOL)
    carried = rec.masses if fixed_mass else rec.masses[rec.free]
    np.testing.assert_allclose(model.body_mass.sum() - base.body_mass.sum(), carried.sum(), rtol=_MASS_RTOL)
    assert np.all(model.body_parentid[bodies] == model.body("arm").id)
    assert np.all(model.jnt_type[model.body_jntadr[bodies]] == mujoco.mjtJoint.mjJNT_SLIDE)


def test_vertex_bodies_sit_at_the_placed_rest_mesh():
    """At qpos0 the vertex bodies are the rest mesh placed by pos/quat in the rotated parent frame."""
    mesh = Mesh.grid(1.0, 0.5, 4, 2)
    spec = spec_with_arm()
    quat = quat_about([0.3, -1, 0.5], 1.1)
    rec = add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model="fem",
        fixed=[0, 1],
        parent="arm",
        pos=[0.2, 0.1, -0.3],
        quat=quat,
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[model.joint("hinge").qposadr[0]] = 0.7
    mujoco.mj_kinematics(model, data)
    arm = model.body("arm").id
    r_arm, p_arm = data.xmat[arm].reshape(3, 3), data.xpos[arm]
    expect = p_arm + (np.array([0.2, 0.1, -0.3]) + mesh.vertices @ rotation(quat).T) @ r_arm.T
    bodies = [model.body(b).id for b in rec.bodies]
    np.testing.assert_allclose(data.xpos[bodies], expect[rec.free], atol=_POSE_ATOL)
    axes = data.xaxis[model.body_jntadr[bodies]]  # the x slide joints
    np.testing.assert_allclose(axes, np.tile(r_arm @ rotation(quat)[:, 0], (len(bodies), 1)), atol=_POSE_ATOL)


@pytest.mark.parametrize("round_trip", [False, True])
def test_metadata_survives_compile_and_xml(round_trip):
    """The membrane record is rebuilt from the compiled model, exactly, also after to_xml/from_string."""
    mesh = Mesh(np.random.default_rng(0).random((4, 3)) / 7.0, [[0, 1, 2], [0, 2, 3]])
    material = Material.orthotropic(9e4, 3e4, 1e4, 0.3, angle=0.4, thickness=1 / 3, density=2.0)
    spec = spec_with_arm()
    rec = add_membrane(
        spec,
        mesh,
        material,
        name="sheet",
        model="fem-linear",
        fixed=[3],
        parent="arm",
        pos=[1 / 3, 0, 0],
        quat=quat_about([0, 1, 0], 0.3),
        damping=Damping(2.0, 1e-4),
        pressure=5.0,
    )
    if round_trip:
        spec = mujoco.MjSpec.from_string(spec.to_xml())
    back = read_membranes(spec.compile())["sheet"]
    assert back.model == "fem-linear" and back.parent == "arm" and back.pressure == 5.0
    assert back.damping == rec.damping and back.flex is None and not back.contact
    np.testing.assert_array_equal(back.mesh.vertices, mesh.vertices)
    np.testing.assert_array_equal(back.mesh.triangles, mesh.triangles)
    np.testing.assert_array_equal(back.fixed, [3])
    np.testing.assert_array_equal(back.material.D, material.D)
    np.testing.assert_array_equal(back.quat, rec.quat)
    assert back.bodies == rec.bodies and back.material.thickness == 1 / 3


def test_several_membranes_with_their_own_material_and_model():
    """Two membranes in one spec keep separate names, materials, models and dofs."""
    spec = spec_with_arm()
    soft = Material(1e3, 0.3, 0.01, 100.0)
    add_membrane(spec, Mesh.grid(1, 1, 2, 2), MATERIAL, name="a", model="fem", fixed=[0])
    add_membrane(spec, Mesh.grid(1, 1, 3, 1), soft, name="b", model="msmtn", parent="arm", pos=[0, 0, 2])
    model = spec.compile()
    recs = read_membranes(model)
    assert list(recs) == ["a", "b"]
    assert recs["a"].model == "fem" and recs["b"].model == "msmtn" and recs["b"].material == soft
    assert model.nv == 1 + 3 * (9 - 1) + 3 * 8
    assert json.loads(bytes(model.text_data).split(b"\x00")[0])["name"] == "a"  # plain JSON


def _snapshot(spec: mujoco.MjSpec):
    return len(spec.bodies), len(spec.joints), len(spec.texts), len(spec.flexes), spec.to_xml()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fixed": [0, 9]}, "fixed vertex index 9"),
        ({"fixed": [-1]}, "fixed vertex index -1"),
        ({"fixed": [0.5]}, "fixed"),
        ({"parent": "nobody"}, "parent body 'nobody'"),
        ({"model": "springs"}, "unknown membrane model 'springs'"),
        ({"name": "a"}, "membrane name 'a' is already used"),
        ({"name": "two words"}, "whitespace"),
        ({"quat": [0, 0, 0, 0]}, "quat"),
        ({"pos": [0, 0]}, "pos"),
        ({"damping": -1.0}, "damping mass"),
        ({"damping": Damping(edge=1.0)}, "edge needs a flex"),
        ({"pressure": float("nan")}, "pressure"),
    ],
)
def test_invalid_input_raises_and_leaves_the_spec_alone(kwargs, match):
    """Bad arguments raise ValueError naming them, before anything is added."""
    spec = spec_with_arm()
    add_membrane(spec, Mesh.grid(1, 1, 1, 1), MATERIAL, name="a", model="fem")
    before = _snapshot(spec)
    args = {"name": "b", "model": "fem"} | kwargs
    with pytest.raises(ValueError, match=match):
        add_membrane(spec, Mesh.grid(1, 1, 2, 2), MATERIAL, **args)
    assert _snapshot(spec) == before


def test_a_model_object_without_forces_is_a_type_error_and_leaves_the_spec_alone():
    """A model that is neither a name nor an object with forces(x) is the wrong type (msmtn_mj.validation's rule)."""
    spec = spec_with_arm()
    add_membrane(spec, Mesh.grid(1, 1, 1, 1), MATERIAL, name="a", model="fem")
    before = _snapshot(spec)
    with pytest.raises(TypeError, match="membrane model must be"):
        add_membrane(spec, Mesh.grid(1, 1, 2, 2), MATERIAL, name="b", model=object())
    assert _snapshot(spec) == before


def test_native_flex_needs_an_isotropic_material():
    """mujoco-flex refuses materials MuJoCo's isotropic membrane cannot represent."""
    spec = mujoco.MjSpec()
    ortho = Material.orthotropic(9e4, 3e4, 1e4, 0.3)
    with pytest.raises(ValueError, match="isotropic"):
        add_membrane(spec, Mesh.grid(1, 1, 1, 1), ortho, name="a", model=FLEX_MODEL)
    with pytest.raises(ValueError, match="poisson"):
        add_membrane(spec, Mesh.grid(1, 1, 1, 1), Material(1e3, -0.2), name="a", model=FLEX_MODEL)
    assert len(spec.bodies) == 1 and len(spec.texts) == 0


def test_native_flex_carries_the_material():
    """model='mujoco-flex' makes a flex with MuJoCo's StVK stretch elasticity of the material."""
    spec = mujoco.MjSpec()
    mesh = Mesh.grid(1, 1, 2, 2)
    add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="a",
        model=FLEX_MODEL,
        fixed=[0, 2],
        damping=Damping(mass=3.0, strain=1e-3),
    )
    model = spec.compile()
    f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "a")
    assert model.flex_dim[f] == 2 and model.flex_elemnum[f] == mesh.n_triangles
    flex = spec.flexes[0]  # the compiled model keeps only the derived stiffness, see test_callback.py
    assert (flex.young, flex.poisson, flex.thickness) == (
        MATERIAL.young,
        MATERIAL.poisson,
        MATERIAL.thickness,
    )
    assert model.flex_damping[f] == 1e-3
    assert np.all(model.dof_damping == 0.0)  # MuJoCo refuses joint damping on flex vertex bodies
    assert 'elastic2d="stretch"' in spec.to_xml()


def test_joint_damping_is_mass_proportional_without_a_flex():
    """Damping.mass becomes slide-joint damping alpha * m_i on each free vertex."""
    spec = mujoco.MjSpec()
    rec = add_membrane(spec, Mesh.grid(1, 1, 3, 3), MATERIAL, name="a", model="fem", fixed=[0], damping=7.0)
    model = spec.compile()
    expect = 7.0 * np.repeat(rec.masses[rec.free], 3)
    np.testing.assert_allclose(model.dof_damping, expect, rtol=_MASS_RTOL)


@pytest.mark.parametrize("contact", [True, False])
def test_flex_vertices_follow_bodies_and_parent(contact):
    """The contact/visual flex puts free vertices on their bodies and fixed ones on the parent."""
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    spec = spec_with_arm()
    rec = add_membrane(
        spec,
        mesh,
        MATERIAL,
        name="m",
        model="fem",
        fixed=[0, 5, 15],
        parent="arm",
        pos=[0, 0, 0.4],
        quat=quat_about([1, 0, 0], 0.5),
        contact=contact,
        visual=True,
        damping=Damping(edge=1e-4),
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[:] = np.random.default_rng(1).normal(scale=0.05, size=model.nq)
    mujoco.mj_forward(model, data)
    f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "m")
    assert model.flex_contype[f] == int(contact) and model.flex_conaffinity[f] == int(contact)
    assert model.flex_edgedamping[f] == 1e-4
    arm = model.body("arm").id
    world_rest = (
        data.xpos[arm] + (np.array([0, 0, 0.4]) + mesh.vertices @ rotation(rec.quat).T) @ data.xmat[arm].reshape(3, 3).T
    )
    vert = data.flexvert_xpos[model.flex_vertadr[f] : model.flex_vertadr[f] + mesh.n_vertices]
    np.testing.assert_allclose(vert[rec.fixed], world_rest[rec.fixed], atol=_POSE_ATOL)
    np.testing.assert_allclose(vert[rec.free], data.xpos[[model.body(b).id for b in rec.bodies]])


def test_xml_round_trip_keeps_the_layout():
    """A to_xml/from_string round trip compiles to the same bodies and dofs, positions to 6 digits."""
    spec = spec_with_arm()
    add_membrane(
        spec,
        Mesh.grid(1.0, 1.0, 3, 3),
        MATERIAL,
        name="m",
        model="fem",
        fixed=[0],
        parent="arm",
        quat=quat_about([0, 0, 1], 0.3),
        contact=True,
        damping=Damping(edge=1e-6),
    )  # edge damping: no MuJoCo "no passive forces" warning
    a = spec.compile()
    b = mujoco.MjSpec.from_string(spec.to_xml()).compile()
    assert (a.nbody, a.nv, a.nflex) == (b.nbody, b.nv, b.nflex)
    np.testing.assert_allclose(a.body_pos, b.body_pos, atol=_XML_ATOL)
    np.testing.assert_allclose(a.body_mass, b.body_mass, rtol=_XML_ATOL)


def test_broken_metadata_is_reported():
    """A custom text with the membrane prefix but unreadable content raises ValueError naming it."""
    spec = mujoco.MjSpec()
    spec.add_text(name="msmtn_mj/bad", data="{not json")
    with pytest.raises(ValueError, match="msmtn_mj/bad"):
        read_membranes(spec.compile())


#: A 1 cm, 20 x 20-cell tactile patch of 0.2 mm rubber: its vertex bodies are about 5e-8 kg.
PATCH = Mesh.grid(0.01, 0.01, 20, 20)
RUBBER = Material(1e6, 0.45, 0.0002, 1000.0)


def test_vertex_bodies_too_light_for_mujoco_name_the_membrane_and_the_radius(monkeypatch):
    """Instead of MuJoCo's raw mjMINVAL error: the membrane, the body and the radius that compiles.

    The limit is MuJoCo's own: the suggested radius compiles, 0.9 of it (the check switched off) fails in MuJoCo.
    """
    import re

    from msmtn_mj.scene import spec as scene

    with pytest.raises(ValueError, match="membrane 'patch': vertex body 'patch/v") as info:
        add_membrane(mujoco.MjSpec(), PATCH, RUBBER, name="patch", fixed=PATCH.boundary_vertices())
    radius = float(re.search(r"pass radius=(\S+) or more", str(info.value)).group(1))
    spec = mujoco.MjSpec()
    add_membrane(spec, PATCH, RUBBER, name="patch", fixed=PATCH.boundary_vertices(), radius=radius)
    spec.compile()
    monkeypatch.setattr(scene, "check_vertex_bodies", lambda rec, **kw: None)
    for r in (None, 0.9 * radius):  # the default radius, and just below the suggestion
        spec = mujoco.MjSpec()
        add_membrane(spec, PATCH, RUBBER, name="patch", fixed=PATCH.boundary_vertices(), radius=r)
        with pytest.raises(ValueError, match="mass and inertia of moving bodies must be larger than mjMINVAL"):
            spec.compile()
