"""Tests for the implicit step with contact (implicit.py "Contact", native_implicit.py): rigid bodies on membranes.

Each case runs the native implicit step at 1–2 ms and compares with an explicit run at a fraction of the
explicit stability limit (``msmtn_mj.runtime.stability``), the reference.
"""

import re
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
from helpers import implicit_square
from test_native_implicit import MATERIAL

from msmtn_mj import DivergenceError, Material, SpringModel
from msmtn_mj.runtime.loading import load_string
from msmtn_mj.runtime.native import install_native
from msmtn_mj.runtime.native.binding import binding_from_membrane
from msmtn_mj.runtime.native.constraints import constraint_rows
from msmtn_mj.runtime.native.layout import VEC
from msmtn_mj.runtime.python.implicit import ImplicitStep, simulate
from msmtn_mj.runtime.simulation import Simulation
from msmtn_mj.runtime.stability import stable_timestep_for_model

MODELS = Path(__file__).resolve().parents[1] / "models"
#: The drum of ``models/gripper_drum``: 0.2 m square rubber sheet on 9 x 9 vertices, edges clamped.
DRUM = """
    <body name="drum_frame" pos="0 0 0.1">
      <flexcomp name="drum" type="grid" dim="2" count="9 9 1" spacing="0.025 0.025 1" radius="0.002">
        <contact selfcollide="none" condim="1"/>
        <edge damping="1e-6"/>
      </flexcomp>
    </body>"""
DRUM_TEXT = ('<custom><text name="msmtn:drum" data="model=msmtn young=1000000 poisson=0.45 thickness=0.0005 '
             'density=1000 fixed=boundary damping_mass=100"/></custom>')  # fmt: skip
#: Tip radius of the pressing sphere, m.
TIP = 0.012
#: The explicit reference runs at this fraction of the estimated explicit limit.
REFERENCE_FRACTION = 0.2
#: Steady contact force, implicit (2 ms) against the reference: the lagged contact force is exact at steady
#: state, so only the transient's decay is left (measured 2e-5).
STEADY_FORCE_RTOL = 0.01
#: Largest force difference over the whole press, relative to the peak force: the O(h) error of the transient
#: at 2 ms, 20 times the reference step (measured 0.037).
TRANSIENT_FORCE_RTOL = 0.1
#: Steady penetration (implicit against reference): MuJoCo's soft contact sees the same lumped masses in both
#: (measured 3e-4).
PENETRATION_RTOL = 0.05
#: The bundled scenes at 2 ms against their own explicit timestep after 0.5 s (measured: 0.3 % in deflection,
#: 1.2 % in force and peak deflection, 1 % in the trampoline's final deflection, mid-bounce: a phase error).
SCENE_RTOL = 0.05


def _pressed_drum(dt: float) -> str:
    """A sphere on a vertical slide, gravity-compensated, lowered by a position servo into the drum."""
    return f"""<mujoco model="pressed_drum">
  <option timestep="{dt}" integrator="Euler"/>
  <worldbody>{DRUM}
    <body name="pusher" gravcomp="1" pos="0 0 {0.1 + TIP + 0.002}">
      <joint name="lift" type="slide" axis="0 0 1" damping="2"/>
      <geom name="tip" type="sphere" size="{TIP}" mass="0.05"/>
    </body>
  </worldbody>
  <actuator><position name="press" joint="lift" kp="2000"/></actuator>
  {DRUM_TEXT}
</mujoco>"""


def _press(t: float) -> np.ndarray:
    """The servo target: 30 mm down over 0.2 s after 0.02 s."""
    return np.array([-0.03 * min(max((t - 0.02) / 0.2, 0.0), 1.0)])


def _hand(dt: float) -> str:
    """A palm lowered onto the drum on a slide; three two-link fingers with 8 mm tips close on it."""
    fingers = ""
    for i, angle in enumerate(np.radians([0.0, 120.0, 240.0])):
        c, s = np.cos(angle), np.sin(angle)
        axis = f"{-s:.5f} {c:.5f} 0"
        fingers += f"""
      <body name="f{i}" pos="{0.05 * c:.5f} {0.05 * s:.5f} 0">
        <joint name="j{i}a" type="hinge" axis="{axis}" range="-60 60"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.05" size="0.006" mass="0.02"/>
        <body pos="0 0 -0.05">
          <joint name="j{i}b" type="hinge" axis="{axis}" range="-60 60"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.03" size="0.005" mass="0.01"/>
          <geom name="tip{i}" type="sphere" pos="0 0 -0.035" size="0.008" mass="0.005" contype="1" conaffinity="1"/>
        </body>
      </body>"""
    acts = "".join(f'<position joint="j{i}a" kp="5" ctrlrange="-1 1"/><position joint="j{i}b" kp="5" '
                   'ctrlrange="-1 1"/>' for i in range(3))  # fmt: skip
    return f"""<mujoco model="hand">
  <option timestep="{dt}" integrator="Euler"/>
  <default><default class="robot"><joint armature="0.001" damping="0.01" frictionloss="0.001" limited="true"/><geom contype="0" conaffinity="0"/></default></default>
  <worldbody>
    <body name="drum_frame" pos="0 0 0.1">
      <flexcomp name="drum" type="grid" dim="2" count="9 9 1" spacing="0.025 0.025 1" radius="0.002">
        <contact selfcollide="none" condim="1"/>
        <edge damping="1e-6"/>
      </flexcomp>
    </body>
    <body name="palm" pos="0 0 0.21" childclass="robot">
      <joint name="lift" type="slide" axis="0 0 1" range="-0.1 0.1" damping="20"/>
      <geom type="cylinder" size="0.06 0.01" mass="0.3"/>
      {fingers}
    </body>
  </worldbody>
  <actuator><position name="lift" joint="lift" kp="3000" ctrlrange="-0.1 0.1"/>{acts}</actuator>
  {DRUM_TEXT}
</mujoco>"""  # noqa: E501  (one line per default, as written by hand)


def _grip(t: float) -> np.ndarray:
    """Palm 40 mm down over 0.3 s, then every finger joint 0.5 rad inwards over 0.3 s."""
    close = -0.5 * min(max((t - 0.3) / 0.3, 0.0), 1.0)
    return np.array([-0.01 - 0.03 * min(t / 0.3, 1.0)] + [close] * 6)


def _contacts(m, d, flex: int) -> tuple[float, float]:
    """Total normal force of the contacts on flex ``flex`` and their deepest penetration (0 without)."""
    force, depth, f6 = 0.0, 0.0, np.zeros(6)
    for i in np.flatnonzero(np.any(d.contact.flex[: d.ncon] == flex, axis=1)):
        mujoco.mj_contactForce(m, d, int(i), f6)
        force += f6[0]
        depth = max(depth, -float(d.contact.dist[i]))
    return force, depth


def _run(xml: str, duration: float, implicit: bool, ctrl):
    """Native run: ``(rows (steps, 4): t, contact force, penetration, largest displacement; stats, bad-QACC count)``."""
    m, mems = load_string(xml)
    d, mem = mujoco.MjData(m), mems["drum"]
    flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, mem.record.flex)
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the timestep warning of the explicit reference's estimate
        with install_native(m, mems, implicit=implicit) as installed:
            for _ in range(int(round(duration / m.opt.timestep))):
                d.ctrl[:] = ctrl(d.time)
                mujoco.mj_step(m, d)
                rows.append((d.time, *_contacts(m, d, flex), np.abs(mem.displacements(d)).max()))
            stats = installed.implicit_stats() if implicit else {}
    return np.array(rows), stats, int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)


def _reference_dt(xml: str) -> float:
    m, mems = load_string(xml)
    return REFERENCE_FRACTION * stable_timestep_for_model(m, mems)["drum"].dt_limit


def test_pressed_drum_at_2ms_gives_the_contact_force_and_penetration_of_the_explicit_reference():
    """A sphere servoed 30 mm into the drum: implicit at 2 ms against explicit at a fifth of its limit."""
    h_ref = _reference_dt(_pressed_drum(0.001))
    assert h_ref < 2e-4  # the reference runs at a tenth of the implicit step or less
    ref, _, ref_bad = _run(_pressed_drum(h_ref), 0.5, False, _press)
    imp, stats, bad = _run(_pressed_drum(0.002), 0.5, True, _press)
    assert ref_bad == 0 and bad == 0 and stats["negative_energy"] == 0
    last_ref, last = ref[ref[:, 0] > 0.4], imp[imp[:, 0] > 0.4]
    f_ref = last_ref[:, 1].mean()
    assert f_ref > 0.5  # a real press (about 1.3 N)
    assert abs(last[:, 1].mean() - f_ref) <= STEADY_FORCE_RTOL * f_ref
    f_at = np.interp(ref[:, 0], imp[:, 0], imp[:, 1])
    assert np.abs(f_at - ref[:, 1]).max() <= TRANSIENT_FORCE_RTOL * ref[:, 1].max()
    pen_ref = last_ref[:, 2].mean()
    assert abs(last[:, 2].mean() - pen_ref) <= PENETRATION_RTOL * pen_ref
    assert imp[:, 2].max() <= (1.0 + PENETRATION_RTOL) * ref[:, 2].max() and imp[:, 2].max() < 0.5 * TIP


def _scene_at(tmp_path, name: str, dt: float | None):
    text = (MODELS / name / "scene.xml").read_text()
    if dt is not None:
        text = re.sub(r'timestep="[0-9.eE+-]+"', f'timestep="{dt}"', text, count=1)
    path = tmp_path / f"{name}_{dt}.xml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name, bound", [("gripper_drum", 0.05), ("trampoline", 0.5)])
def test_bundled_scenes_at_2ms_stay_bounded_and_follow_their_explicit_runs(tmp_path, name, bound):
    """0.5 s at 2 ms with the native implicit step: bounded, no MuJoCo warning, close to the scene's own run.

    ``bound``: the physical limit of the deflection (the finger's stroke; the frame's height above the floor).
    """
    runs = {}
    for dt, implicit in ((0.002, True), (None, False)):
        sim = Simulation(_scene_at(tmp_path, name, dt), callback="native", implicit=implicit)
        membrane = next(iter(sim.membranes))
        peak = 0.0
        with sim:
            for _ in range(int(round(0.5 / sim.model.opt.timestep))):
                sim.step()
                peak = max(peak, sim.deflection(membrane))
            stats = sim._context.implicit_stats() if implicit else {"negative_energy": 0}
        assert sim.warnings() == {} and stats["negative_energy"] == 0
        assert abs(sim.data.time - 0.5) < 1e-9  # no automatic reset
        runs[implicit] = (peak, sim.deflection(membrane), sim.contact_force(membrane))
    (peak, final, force), (peak_ref, final_ref, force_ref) = runs[True], runs[False]
    assert peak < bound
    assert abs(peak - peak_ref) <= SCENE_RTOL * peak_ref and abs(final - final_ref) <= SCENE_RTOL * final_ref
    assert abs(force - force_ref) <= SCENE_RTOL * max(force_ref, 1e-3)


def _classic(xml: str) -> str:
    """The same scene with the paper's ``msmtn-classic``."""
    return xml.replace("model=msmtn ", "model=msmtn-classic ")


@pytest.mark.slow
def test_a_hand_gripping_the_drum_hard_follows_the_reference_at_2ms():
    """Three fingers closing on the drum: ``msmtn`` (energy bounded below) follows the explicit reference at 2 ms.

    The explicit reference stays within 30 mm up to 0.44 s (the fingertips push through at 0.45 s, which the
    native guard reports); the implicit step at 1 and 2 ms keeps its energy positive and its peak deflection within
    10 % of the reference's.
    """
    ref, _, ref_bad = _run(_hand(1e-4), 0.44, False, _grip)
    assert ref_bad == 0 and ref[:, 3].max() < 0.03
    for dt in (0.001, 0.002):
        rows, stats, bad = _run(_hand(dt), 0.44, True, _grip)
        assert stats["negative_energy"] == 0 and bad == 0
        assert abs(rows[:, 3].max() - ref[:, 3].max()) < 0.1 * ref[:, 3].max()


@pytest.mark.slow
def test_a_hand_gripping_the_classic_drum_follows_the_reference_at_2ms_with_the_constraints_in_the_step():
    """``msmtn-classic``: with the contact lagged the step ran away at 2 ms (0.36 s); held in the step, it follows.

    Its negative springs make the energy unbounded below, so a lagged contact force could push a step to no
    minimum; MuJoCo's rows in the potential keep the state where the contact holds it (peak within 5 %).
    """
    ref, _, ref_bad = _run(_classic(_hand(1e-4)), 0.44, False, _grip)
    assert ref_bad == 0 and ref[:, 3].max() < 0.03
    rows, stats, bad = _run(_classic(_hand(0.002)), 0.44, True, _grip)
    assert stats["negative_energy"] == 0 and bad == 0 and stats["constrained"] > 0
    assert abs(rows[:, 3].max() - ref[:, 3].max()) < 0.05 * ref[:, 3].max()


def test_a_runaway_implicit_step_raises_through_the_native_callback():
    """``msmtn-classic`` on the point-loaded square at 30x the explicit limit runs off (no minimum near the state).

    The load enters the first step itself (``runtime.python.host_forces``), which finds the energy falling below zero;
    the native guard stops adding the membrane's forces there (or at the first triangle stretched to twice its rest
    length) and the context raises on closing: the run does not end quietly with a wrecked membrane.
    """
    from test_native_implicit import _scene

    from msmtn_mj.runtime.stability import stable_timestep

    mesh, m, d, mems, _ = _scene(model="msmtn-classic")
    limit = stable_timestep(mesh, MATERIAL, model="msmtn-classic", fixed=mesh.boundary_vertices()).dt_limit
    m.opt.timestep = 30.0 * limit
    with pytest.raises(DivergenceError, match="ran away|stretched triangle") as info:
        with install_native(m, mems, implicit=True):
            for _ in range(50):
                mujoco.mj_step(m, d)
    assert info.value.membrane == "sq" and info.value.time < 50 * m.opt.timestep


def _drum_rows_and_step(dt: float):
    """The pressed drum of ``_pressed_drum`` with a Python passive callback around the native step's Python twin.

    Returns ``(model, data, membrane, step, system, record)``; the callback builds the rows with
    :func:`msmtn_mj.runtime.native.constraints.constraint_rows` and records the rows, the state and the step's ``y``.
    """
    m, mems = load_string(_pressed_drum(dt))
    d, mem = mujoco.MjData(m), mems["drum"]
    step = binding_from_membrane(m, mem, implicit=True).implicit
    plan = mem.plan
    system = np.full(m.nv, -1)
    system[plan.dof.ravel()] = np.arange(plan.dof.size)  # the free vertices in order, three dofs each
    return m, d, mem, step, system


@pytest.mark.slow
def test_the_native_callback_reads_the_rows_the_python_reference_builds():
    """Native callback against a Python callback (``constraint_rows`` + the same native step): one trajectory."""
    dt, steps = 0.002, 120  # contact from about 0.05 s on
    m, d, mem, step, system = _drum_rows_and_step(dt)
    plan, mesh = mem.plan, mem.mesh

    def python_callback(model, data):
        x = mesh.vertices + mem.displacements(data)
        v = np.zeros_like(x)
        v[plan.free] = data.qvel[plan.dof]
        rows, _ = constraint_rows(model, data, system)
        known = mem.known_forces(model, data)  # the host's forces at this step, as the native callback takes them
        data.qfrc_passive[plan.dof] += step.effective_forces(x, v, model.opt.timestep, rows, known=known)[plan.free]

    states = []
    mujoco.set_mjcb_passive(python_callback)
    try:
        for _ in range(steps):
            d.ctrl[:] = _press(d.time)
            mujoco.mj_step(m, d)
            states.append(d.qpos.copy())
    finally:
        mujoco.set_mjcb_passive(None)
    assert step.stats["constrained"] > 0 and d.ncon > 0
    m2, mems2 = load_string(_pressed_drum(dt))
    d2 = mujoco.MjData(m2)
    with install_native(m2, mems2, implicit=True) as installed:
        for i in range(steps):
            d2.ctrl[:] = _press(d2.time)
            mujoco.mj_step(m2, d2)
            assert np.abs(d2.qpos - states[i]).max() <= 1e-9, f"step {i}"
        assert installed.implicit_stats()["constrained"] == step.stats["constrained"]


def _landing_error(with_rows: bool) -> float:
    """Largest distance between the step's ``y`` and where MuJoCo's solve then puts a vertex (press, 0.1-0.3 s)."""
    m, d, mem, step, system = _drum_rows_and_step(0.002)
    plan, mesh = mem.plan, mem.mesh
    record = {"y": None, "worst": 0.0}

    def python_callback(model, data):
        x = mesh.vertices + mem.displacements(data)
        if record["y"] is not None and data.time > 0.1:  # past the first contacts
            record["worst"] = max(record["worst"], float(np.abs(x[plan.free] - record["y"]).max()))
        v = np.zeros_like(x)
        v[plan.free] = data.qvel[plan.dof]
        rows = constraint_rows(model, data, system)[0] if with_rows else None
        f = step.effective_forces(x, v, model.opt.timestep, rows)
        vecs = step._work[1]
        record["y"] = (vecs[VEC.xhat] + vecs[VEC.dprev]).reshape(-1, 3).copy()
        data.qfrc_passive[plan.dof] += f[plan.free]

    mujoco.set_mjcb_passive(python_callback)
    try:
        while d.time < 0.3:
            d.ctrl[:] = _press(d.time)
            mujoco.mj_step(m, d)
    finally:
        mujoco.set_mjcb_passive(None)
    assert d.ncon > 0
    return record["worst"]


def test_the_step_lands_the_membrane_where_mujocos_constraint_solve_puts_it():
    """The step's ``y`` against the positions MuJoCo's solve then gives the vertices, during the press.

    With the contact lagged they differ by the contact's share of a step (measured 0.5 mm, the sphere moving
    0.3 mm per step); with MuJoCo's rows in the step only what the step cannot know is left, the sphere's change
    of acceleration (measured 64 um).
    """
    held, lagged = _landing_error(True), _landing_error(False)
    assert lagged > 3e-4
    assert held < 1e-4 and held < 0.2 * lagged


@pytest.mark.slow
def test_python_and_native_steps_count_the_same_runaways():
    """The paper's square from flat under a point load, 5 steps: none at 3x the explicit limit, equal counts at 30x.

    ``msmtn-classic`` (``msmtn`` never runs away: its energy is bounded below). At 30x the step runs off from the
    second step on: ``test_native_implicit.py``.
    """
    material = Material(80000.0, 0.4, 0.001, 10.0)
    mesh, fixed, free, masses, kin, nat, native = implicit_square("msmtn-classic", material, alpha=20.0)
    f_ext = np.zeros((mesh.n_vertices, 3))
    f_ext[mesh.vertex_nearest((0.0, 0.0)), 2] = 0.1
    model = SpringModel(mesh, material, "msmtn-classic")
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = model.tangent(mesh.vertices).toarray()[np.ix_(dofs, dofs)]
    m = np.repeat(masses[free], 3)
    limit = 2.0 / np.sqrt(np.linalg.eigvalsh(k / np.sqrt(np.outer(m, m))).max())
    counts = {}
    for factor in (3.0, 30.0):
        native = implicit_square("msmtn-classic", material, alpha=20.0)[-1]
        python = ImplicitStep(model, masses, free, alpha=20.0)
        x0, v0 = mesh.vertices.copy(), np.zeros_like(mesh.vertices)
        simulate(native.effective_forces, x0, v0, masses, free, factor * limit, 5, f_ext)
        simulate(python.effective_forces, x0, v0, masses, free, factor * limit, 5, f_ext)
        counts[factor] = (native.stats["negative_energy"], python.negative_energy_steps)
    assert counts[3.0] == (0, 0)
    assert counts[30.0][0] == counts[30.0][1] > 0
