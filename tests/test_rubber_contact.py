"""The rubber drum pressed by a contact finger (issue 25): fem-rubber, native implicit step at 2 ms, MuJoCo contact.

A clamped neo-Hookean silicone drum (radius 50 mm, 1 mm thick) and a sphere finger on a position servo pressed
into it a third of its radius, through MuJoCo's flex contact (not a point force). The settled state is checked
against an independent static solve: the vertices the finger touches are held where MuJoCo put them
(``solve_static(prescribed=...)``, the Python ``HyperelasticFem`` and Newton, no MuJoCo, no native kernel), and the
force the membrane needs there is the finger's.
"""

import warnings

import mujoco
import numpy as np
import pytest

from msmtn_mj import Damping, Material, Mesh, SpringModel, rubber, solve_static
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.runtime import native
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.stability import stable_timestep_for_model
from msmtn_mj.scene.contact import total_contact_force, vertex_contact_forces
from msmtn_mj.scene.spec import add_membrane

#: Silicone (mu = 50 kPa, E = 150 kPa), 1 mm thick; the drum's radius, the finger's radius and its press, m.
SILICONE = Material.rubber(rubber.NeoHookean(5e4), thickness=1e-3, density=1100.0)
RADIUS, TIP, PRESS = 0.05, 0.01, 0.018
#: The timestep and the run: the press ramps over RAMP s, then the finger holds until DURATION.
DT, RAMP, DURATION = 0.002, 0.3, 1.0
#: "Within a few %": the settled finger force against the static reaction, and the settled shape against the static
#: one (relative to the centre's depth). Both are the same equilibrium; what is left is the transient after 0.7 s
#: of holding and the servo's joint damping (measured 3e-7 and 1e-7).
FORCE_RTOL, SHAPE_RTOL = 0.02, 1e-3
#: A vertex touches the finger when its contact force exceeds this share of the total (round-off elsewhere).
_TOUCH = 1e-9
#: StVK (``msmtn`` on the same rubber) needs this much more force for the same indentation at a third of the
#: radius (its stiffening, docs/rubber.md; 22 % seen): the check tells the laws apart.
_STVK_EXCESS = 1.1


def _scene():
    """The drum (fem-rubber, contact flex, mass damping) and the gravity-compensated finger on a servoed slide."""
    mesh = Mesh.disk(RADIUS, 0.008)
    spec = mujoco.MjSpec()
    spec.option.timestep = DT  # before add_membrane: the contact defaults are tuned at the spec's timestep
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, SILICONE, name="drum", model="fem-rubber", fixed=mesh.boundary_vertices(),
                 damping=Damping(mass=30.0), contact=True)  # fmt: skip
    body = spec.worldbody.add_body(name="finger", pos=[0.0, 0.0, TIP + 0.003], gravcomp=1)
    body.add_joint(name="lift", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0], damping=2.0)
    body.add_geom(name="tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[TIP, 0.0, 0.0], mass=0.05)
    spec.add_actuator(name="press", target="lift", trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(kp=2000.0)
    model = spec.compile()
    return mesh, model, membranes_from_model(model)


@pytest.fixture(scope="module")
def pressed():
    """The run: ``(mesh, model, data, membrane, flex id, contacts per step during the hold, implicit stats, limit)``."""
    mesh, model, mems = _scene()
    data, mem = mujoco.MjData(model), mems["drum"]
    flex = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, mem.record.flex)
    held = []
    with native.install_native(model, mems, implicit=True) as installed:
        for _ in range(int(round(DURATION / DT))):
            data.ctrl[0] = -(PRESS + 0.003) * min(data.time / RAMP, 1.0)
            mujoco.mj_step(model, data)
            if data.time > RAMP:
                held.append(int(np.count_nonzero(np.any(data.contact.flex[: data.ncon] == flex, axis=1))))
        stats = installed.implicit_stats()
        assert installed.failure() is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        limit = stable_timestep_for_model(model, mems, data=data)["drum"].dt_limit  # explicit Euler, pressed state
    return mesh, model, data, mem, flex, np.array(held), stats, limit


def test_the_press_runs_at_2ms_without_divergence_with_contacts_throughout(pressed):
    """1 s at 2 ms (4 times the explicit limit): no bad accelerations, every Newton matrix factored, contacts held."""
    mesh, model, data, mem, flex, held, stats, limit = pressed
    assert DT > 3.0 * limit, f"the explicit limit is {limit:.3g} s"
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    assert stats["steps"] == round(DURATION / DT) and stats["failed_factorisations"] == 0
    assert stats["negative_energy"] == 0
    assert np.all(np.isfinite(data.qpos)) and held.min() > 0
    depth = -mem.displacements(data)[0, 2]  # vertex 0 is the disk's centre
    assert RADIUS / 4 < depth < RADIUS / 2.5  # a real press: about a third of the radius


def test_the_settled_finger_force_is_the_static_reaction_of_the_same_indentation(pressed):
    """Touched vertices held where MuJoCo put them: solve_static's shape is MuJoCo's, its reaction the finger's."""
    mesh, model, data, mem, flex, held, stats, limit = pressed
    plan = mem.plan
    on_vertex = vertex_contact_forces(model, data, flex, plan.dof, data.xaxis[plan.joint])
    touched = plan.free[np.linalg.norm(on_vertex, axis=1) > _TOUCH * np.abs(on_vertex).sum()]
    finger = -float(data.actuator_force[0])  # the servo's push down, balancing the contact (gravity compensated)
    assert finger > 0.1 and -total_contact_force(model, data, flex)[2] == pytest.approx(finger, rel=FORCE_RTOL)
    x = mesh.vertices + mem.displacements(data)
    u = solve_static(mesh, SILICONE, fixed=mesh.boundary_vertices(), prescribed={int(i): x[i] for i in touched},
                     model="fem-rubber")  # fmt: skip
    depth = -mem.displacements(data)[0, 2]
    assert np.abs(mesh.vertices + u - x).max() < SHAPE_RTOL * depth
    reaction = HyperelasticFem(mesh, SILICONE).forces(mesh.vertices + u)[touched].sum(axis=0)  # the membrane pushes up
    assert reaction[2] == pytest.approx(finger, rel=FORCE_RTOL)
    stvk = solve_static(mesh, SILICONE, fixed=mesh.boundary_vertices(), prescribed={int(i): x[i] for i in touched},
                        model="msmtn")  # fmt: skip
    stvk_reaction = SpringModel(mesh, SILICONE, "msmtn").forces(mesh.vertices + stvk)[touched].sum(axis=0)[2]
    assert stvk_reaction > _STVK_EXCESS * finger
