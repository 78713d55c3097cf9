"""Tests for runtime/python/host_forces.py: the host's forces at the passive stage, taken by the implicit step."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from helpers import assert_close

from msmtn_mj.runtime.python.host_forces import applied_forces, known_forces
from msmtn_mj.runtime.simulation import Simulation
from msmtn_mj.runtime.stability import stable_timestep_for_model
from msmtn_mj.statics import solve_static

SQUARE = Path(__file__).resolve().parents[1] / "models" / "square_membrane" / "scene.xml"

#: A chain of hinges, a free body and a slider with springs, dampers, an actuator and gravity: every term.
_HOST = """
<mujoco>
  <option gravity="0.3 -0.2 -9.81"/>
  <worldbody>
    <body name="a" pos="0 0 1">
      <joint name="h1" type="hinge" axis="0 1 0" stiffness="3" damping="0.7" springref="0.2"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.8"/>
      <body name="b" pos="0.3 0 0">
        <joint name="h2" type="hinge" axis="1 0 1" damping="0.2"/>
        <geom type="box" size="0.1 0.04 0.02" pos="0.1 0 0" mass="0.5"/>
      </body>
    </body>
    <body name="free" pos="0.5 0.5 1">
      <freejoint/>
      <geom type="ellipsoid" size="0.05 0.08 0.03" mass="0.3"/>
    </body>
    <body name="s" pos="-0.5 0 1">
      <joint name="sl" type="slide" axis="0.6 0 0.8" stiffness="12" damping="1.5"/>
      <geom type="sphere" size="0.04" mass="0.2"/>
    </body>
  </worldbody>
  <actuator><motor joint="h1" gear="2"/></actuator>
</mujoco>
"""


def _host_state():
    m = mujoco.MjModel.from_xml_string(_HOST)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    d.qpos[:] = m.qpos0
    d.qpos[[0, 1, 2, -1]] += 0.3 * rng.standard_normal(4)
    d.qvel[:] = rng.standard_normal(m.nv)
    d.qfrc_applied[:] = rng.standard_normal(m.nv)
    d.xfrc_applied[m.body("b").id] = rng.standard_normal(6)
    d.xfrc_applied[m.body("free").id] = rng.standard_normal(6)
    d.ctrl[:] = 0.4
    return m, d


def test_known_forces_are_mujocos_smooth_forces_less_actuation_and_damping():
    """After ``mj_forward`` MuJoCo's own sum ``qfrc_smooth`` is the known forces plus actuation and damping."""
    m, d = _host_state()
    mujoco.mj_forward(m, d)
    assert np.abs(d.qfrc_damper).max() > 0.1 and np.abs(d.qfrc_actuator).max() > 0.1  # every term is there
    assert_close(known_forces(m, d), d.qfrc_smooth - d.qfrc_actuator - d.qfrc_damper, 1e-12, "known forces")
    assert_close(applied_forces(m, d), d.qfrc_smooth - d.qfrc_actuator - d.qfrc_passive, 1e-12, "applied forces")


def test_inside_the_passive_callback_they_are_already_the_steps_forces():
    """Computed inside ``mjcb_passive`` (before ``qfrc_bias`` exists) they equal what the step then sums."""
    m, d = _host_state()
    seen = []
    mujoco.set_mjcb_passive(lambda m_, d_: seen.append(known_forces(m_, d_)))
    try:
        mujoco.mj_forward(m, d)
    finally:
        mujoco.set_mjcb_passive(None)
    assert len(seen) == 1
    assert_close(seen[0], d.qfrc_smooth - d.qfrc_actuator - d.qfrc_damper, 1e-12, "inside the callback")


def _static(sim, name, loads_of):
    rec = sim.membranes[name].record
    return solve_static(rec.mesh, rec.material, fixed=rec.fixed, loads=loads_of(rec), model=rec.model)


def _square_run(callback, factor, gravity=False, implicit=True):
    """The paper's square at ``factor`` times its explicit limit, 3 s from rest: (peak, final, static)."""
    sim = Simulation(SQUARE, callback=callback, implicit=implicit)
    limit = stable_timestep_for_model(sim.model, sim.membranes)["square"].dt_limit
    sim.model.opt.timestep = factor * limit
    vertex, force = sim.vertex_force("square")
    g = np.array([0.0, 0.0, -9.81])
    if gravity:  # the load is the vertices' weight instead of the point force
        sim.model.opt.gravity[:] = g
        sim.data.xfrc_applied[:] = 0.0
    with sim:
        mem = sim.membranes["square"]
        peak = 0.0
        for _ in range(int(round(3.0 / sim.model.opt.timestep))):
            sim.step()
            peak = max(peak, np.abs(mem.displacements(sim.data)[:, 2]).max())
        final = mem.displacements(sim.data)

    def loads_of(rec):
        loads = np.zeros_like(rec.mesh.vertices)
        if gravity:  # each free vertex's weight, its mass as MuJoCo has it
            plan = sim.membranes["square"].plan
            loads[plan.free] = plan.dof_mass(sim.model) * g
        else:
            loads[vertex] = force
        return loads

    return peak, final, _static(sim, "square", loads_of)


@pytest.mark.parametrize("callback", ["python", "native"])
@pytest.mark.parametrize("factor", [pytest.param(10, marks=pytest.mark.slow), 30, 100])
def test_the_point_loaded_square_does_not_overshoot_at_large_steps(callback, factor):
    """Backward Euler from rest with the load taken at the current step: peak <= 1.05 static, final within 1 %.

    With the host's force taken from the previous step the first step saw no load and the second an impulse:
    at 15x the peak was twice the static deflection and at 30x an edge reached 4.9x its rest length.
    """
    peak, final, static = _square_run(callback, factor)
    assert peak <= 1.05 * np.abs(static[:, 2]).max(), f"peak {peak / np.abs(static[:, 2]).max():.3f} x static"
    assert np.abs(final - static).max() <= 0.01 * np.abs(static).max()


@pytest.mark.slow
@pytest.mark.parametrize("callback", ["python", "native"])
def test_the_square_under_its_own_weight_swings_no_further_than_it_physically_does(callback):
    """Gravity switched on at rest, 30x the limit: no further than the resolved motion, then the static sag.

    A load switched on at rest swings the damped square past its static sag (about 1.16x, resolved by an
    explicit run at half the limit); backward Euler damps that swing, and must not add to it.
    """
    resolved, _, _ = _square_run("native", 0.5, gravity=True, implicit=False)
    peak, final, static = _square_run(callback, 30, gravity=True)
    assert 1.1 * np.abs(static[:, 2]).max() < resolved  # the reference does swing past the sag
    assert peak <= resolved
    assert np.abs(final - static).max() <= 0.01 * np.abs(static).max()


def test_native_and_python_steps_take_the_same_host_forces():
    """A membrane on a moving, spinning parent under gravity, ``xfrc_applied`` and ``qfrc_applied``: both equal.

    Bias forces (the parent's motion), a wrench at a vertex body's centre of mass and a generalised force on a
    vertex dof each enter the native step exactly as the Python one computes them: the runs agree to the
    Python Newton tolerance, far below the effect of any one of these forces.
    """
    from msmtn_mj import Damping, Material, Mesh, add_membrane, membranes_from_model
    from msmtn_mj.runtime.native import install_native
    from msmtn_mj.runtime.python.callback import MembraneForces as python_install

    mesh = Mesh.grid(0.2, 0.2, 4, 4)
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.004
    frame = spec.worldbody.add_body(name="frame", pos=[0, 0, 1])
    frame.add_joint(type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.3, 0.2, 1.0])
    frame.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.01], mass=1.0, contype=0, conaffinity=0)
    add_membrane(spec, mesh, Material(2e5, 0.3, 5e-4, 1000.0), name="m", parent="frame",
                 fixed=mesh.boundary_vertices(), damping=Damping(mass=5.0))  # fmt: skip
    m = spec.compile()
    mems = membranes_from_model(m)
    plan = mems["m"].plan
    body, dof = plan.body[0], m.body_dofadr[plan.body[1]]

    def run(install, loaded=True):
        d = mujoco.MjData(m)
        d.qvel[0] = 4.0  # the frame spins: Coriolis and centrifugal forces on the vertices
        if loaded:
            d.xfrc_applied[body] = [0.02, -0.01, 0.05, 1e-4, 0.0, -2e-4]
            d.qfrc_applied[dof] = -0.03
        with install(m, mems, implicit=True):
            for _ in range(20):
                mujoco.mj_step(m, d)
        return d.qpos.copy()

    native, python = run(install_native), run(python_install)
    effect = np.abs(native - run(install_native, loaded=False)).max()
    assert effect > 1e-4
    assert np.abs(native - python).max() < 1e-3 * effect
