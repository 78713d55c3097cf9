"""Tests for contact.py: contact parameters a user tunes, their defaults, and the contact forces reported."""

import textwrap

import mujoco
import numpy as np
import pytest

from msmtn_mj import Material, Mesh, add_membrane
from msmtn_mj.runtime import loading
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene import contact as ct
from msmtn_mj.scene import mjcf

TIMESTEP = 2e-4  # the drum's Euler limit is 0.33 ms
BALL_MASS = 0.02
G = 9.81
#: Action = reaction and J^T f are exact up to the round-off of the solver's sums (forces ~0.2 N).
_FORCE_ATOL = 1e-12


def _drum(contact=True, steps=2500):
    """A clamped rubber drum with a ball resting on its centre: ``(model, data, membrane)`` after ``steps``."""
    spec = mujoco.MjSpec()
    spec.option.timestep = TIMESTEP
    mesh = Mesh.grid(0.2, 0.2, 12, 12)
    ball = spec.worldbody.add_body(name="ball", pos=[0.0, 0.0, 0.02])
    ball.add_freejoint()
    ball.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.015, 0, 0], mass=BALL_MASS)
    add_membrane(spec, mesh, Material(1e6, 0.45, 5e-4, 1000.0), name="m", fixed=mesh.boundary_vertices(),
                 contact=contact, damping=200.0)  # fmt: skip
    model = mjcf.compile_spec(spec)
    membranes = membranes_from_model(model)
    data = mujoco.MjData(model)
    with MembraneForces(model, membranes):
        for _ in range(steps):
            mujoco.mj_step(model, data)
    return model, data, membranes["m"]


@pytest.fixture(scope="module")
def resting():
    """The drum with the ball at rest on it, shared by the tests that only read it."""
    return _drum()


def test_default_contact_keeps_a_rigid_body_within_a_flex_radius(resting):
    """A ball resting on the drum under the default contact sinks less than one flex radius into it."""
    model, data, mem = resting
    assert data.ncon > 0
    depth = float(np.max(-data.contact.dist[: data.ncon]))
    assert 0.0 < depth < mem.record.radius


@pytest.mark.slow
def test_mujoco_default_contact_sinks_deeper():
    """With MuJoCo's own solref/solimp and priority 0 the same ball sinks several flex radii: the defaults matter."""
    model, data, mem = _drum({"solref": ct.MUJOCO_SOLREF, "solimp": ct.MUJOCO_SOLIMP, "priority": 0})
    assert float(np.max(-data.contact.dist[: data.ncon])) > 2.0 * mem.record.radius


def test_contact_force_is_minus_the_force_on_the_ball(resting):
    """Action = reaction: the membrane's total contact force is minus the ball's constraint force (free joint)."""
    model, data, mem = resting
    report = ct.membrane_contact(model, data, mem)
    on_ball = data.qfrc_constraint[:3]  # a free joint's translational dofs are world-frame forces
    np.testing.assert_allclose(report.total, -on_ball, rtol=0, atol=_FORCE_ATOL)
    assert report.count == sum(1 for i in range(data.ncon) if data.contact.efc_address[i] >= 0)
    assert report.total[2] == pytest.approx(-BALL_MASS * G, rel=0.05)  # nearly at rest


def test_vertex_contact_forces_sum_to_the_total(resting):
    """The ball touches only free vertices' triangles: the per-vertex forces add up to the total, fixed ones 0."""
    model, data, mem = resting
    report = ct.membrane_contact(model, data, mem)
    np.testing.assert_allclose(report.vertex.sum(axis=0), report.total, rtol=0, atol=_FORCE_ATOL)
    assert np.all(report.vertex[mem.record.fixed] == 0.0)
    assert np.count_nonzero(np.linalg.norm(report.vertex, axis=1)) >= 3  # spread over a triangle's corners


def test_no_contact_reports_zero():
    """A membrane whose flex does not collide reports no contact (the ball falls through it)."""
    model, data, mem = _drum(contact=False, steps=50)
    report = ct.membrane_contact(model, data, mem)
    assert report.count == 0 and not report.total.any() and not report.vertex.any()


def test_contact_parameters_reach_the_model():
    """Every parameter given to add_membrane(contact=...) is what MuJoCo compiles."""
    given = {"solref": (0.01, 0.8), "solimp": (0.8, 0.9, 0.002, 0.4, 3.0), "friction": (0.5, 0.01, 0.001),
             "condim": 4, "margin": 0.003, "gap": 0.001, "priority": 2, "contype": 2, "conaffinity": 6,
             "selfcollide": "bvh"}  # fmt: skip
    spec = mujoco.MjSpec()
    mesh = Mesh.grid(0.1, 0.1, 3, 3)
    add_membrane(spec, mesh, Material(1e5, 0.3, 1e-3, 1e3), name="m", fixed=[0], contact=given)
    model = spec.compile()
    for key in ("solref", "solimp", "friction", "margin", "gap", "condim", "priority", "contype", "conaffinity"):
        np.testing.assert_array_equal(getattr(model, f"flex_{key}")[0], given[key], err_msg=key)
    assert model.flex_selfcollide[0] == ct.SELFCOLLIDE["bvh"]


def test_default_contact_is_the_same_at_every_timestep():
    """Unset solref is (4 ms, 1) whatever the timestep (MuJoCo's refsafe floor at 2 ms), solimp's width r / 10."""
    for timestep in (0.0001, 0.0007):
        spec = mujoco.MjSpec()
        spec.option.timestep = timestep
        mesh = Mesh.grid(0.1, 0.1, 3, 3)
        rec = add_membrane(spec, mesh, Material(1e5, 0.3, 1e-3, 1e3), name="m", contact=True, radius=0.004)
        model = spec.compile()
        np.testing.assert_array_equal(model.flex_solref[0], [0.004, 1.0])
        np.testing.assert_allclose(model.flex_solimp[0, :3], [0.99, 0.999, 0.0004], rtol=1e-15)
        assert rec.contact_settings.priority == 1


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"solref": (0.01,)}, "solref must be 2"),
        ({"solimp": (1.2, 0.9, 0.001, 0.5, 2)}, "dmin and dmax"),
        ({"condim": 2}, "condim must be 1, 3, 4 or 6"),
        ({"friction": (-1, 0, 0)}, "friction must be >= 0"),
        ({"margin": -0.1}, "margin must be >= 0"),
        ({"contype": 1.5}, "contype must be an integer"),
        ({"selfcollide": "always"}, "selfcollide must be one of"),
        ({"stiffness": 3}, "unknown contact parameter 'stiffness'"),
        ("yes", "contact must be a bool, a dict"),
    ],
)
def test_bad_contact_refused(bad, match):
    """Bad contact parameters are refused with a ValueError naming them, before the spec is touched."""
    spec = mujoco.MjSpec()
    with pytest.raises(ValueError, match=match):
        add_membrane(spec, Mesh.grid(0.1, 0.1, 2, 2), Material(1e5, 0.3, 1e-3, 1e3), name="m", contact=bad)
    assert len(spec.bodies) == 1  # the world only


_SCENE = """
<mujoco>
  <option timestep="0.0005"/>
  <worldbody>
    <flexcomp name="drum" type="grid" dim="2" count="4 4 1" spacing="0.05 0.05 1" radius="0.003">
      <contact {contact}/>
      <edge equality="false"/>
    </flexcomp>
  </worldbody>
  <custom><text name="msmtn:drum" data="young=100000 poisson=0.3 thickness=0.001 density=1000 fixed=0 {fields}"/>
  </custom>
</mujoco>
"""


def _declared(contact: str, fields: str) -> mujoco.MjModel:
    model, _ = loading.load_string(textwrap.dedent(_SCENE.format(contact=contact, fields=fields)))
    return model


def test_declared_flex_takes_the_defaults_where_mujoco_defaults_stand():
    """A flexcomp without contact settings gets the membrane defaults (solref 4 ms, priority 1)."""
    model = _declared("", "")
    np.testing.assert_array_equal(model.flex_solref[0], [0.004, 1.0])
    assert model.flex_priority[0] == 1 and model.flex_selfcollide[0] == ct.SELFCOLLIDE["none"]


def test_declared_flex_keeps_what_its_contact_element_sets():
    """Explicit <contact> attributes are kept; contact_* fields of the declaration override them."""
    model = _declared('solref="0.01 0.5" condim="1" priority="3"', "contact_condim=6 contact_margin=0.002")
    np.testing.assert_array_equal(model.flex_solref[0], [0.01, 0.5])
    assert model.flex_priority[0] == 3 and model.flex_condim[0] == 6 and model.flex_margin[0] == 0.002


def test_declared_contact_field_errors_name_the_field():
    """A malformed contact_* field is refused naming the declaration and the field."""
    with pytest.raises(ValueError, match="contact_solref"):
        _declared("", "contact_solref=0.1")
    with pytest.raises(ValueError, match="contact_priority='x' is not an integer"):
        _declared("", "contact_priority=x")
