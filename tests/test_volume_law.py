"""Tests for volume_law.py and runtime/native/volume.py: balloons in MuJoCo under a gas law or a prescribed volume.

The settled MuJoCo states are checked against :func:`msmtn_mj.volume_control.solve_volume` (the statics, a
bordered Newton solve at the settled volume, nothing of the callbacks), the neo-Hookean balloon also against its
closed form; the two callbacks against each other from the same state.
"""

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

import msmtn_mj as mm
from msmtn_mj import Damping, Material, Mesh, rubber
from msmtn_mj.runtime import native
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene.spec import add_membrane
from msmtn_mj.volume_control import solve_volume
from msmtn_mj.volume_law import enclosed_volume

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_volume_control import _balloon  # noqa: E402  (the icosphere balloon and its statically determinate holds)

#: A neo-Hookean balloon: rest radius 5 cm, shear modulus 30 kPa, 1 mm thick. Its closed form
#: p = 2 mu t / R (1/l - 1/l^7) peaks at l = 7^(1/6) = 1.383 with about 744 Pa.
R, MU, T = 0.05, 3e4, 1e-3
RUBBER = Material.rubber(rubber.NeoHookean(MU), thickness=T, density=1100.0)
#: The MuJoCo runs' timestep (the balloon's explicit limit is about 1 ms) and mass damping (1/s, near critical for
#: the breathing mode, ~180 rad/s).
H, ALPHA = 2e-4, 150.0
#: A damped run after 0.4 s (a dozen decay times of the breathing mode) against the statics at its volume: what is
#: left of the transient (seen: 2e-13 on the gas law and the prescribed volume).
_SETTLED_RTOL = 1e-6
#: Python and native callbacks from the same state: the same formulas, summed in another order.
_PATHS_RTOL = 1e-9
#: The icosphere's pressure against the closed form of the smooth sphere (its level-2 discretisation error).
_CLOSED_FORM_RTOL = 0.03


def _scene(level=2, implicit_h=None, **kw):
    """The balloon (no fixed vertex, no gravity) in a compiled model and its handle; the statics' holds."""
    unit, fixed, held = _balloon(level)
    mesh = Mesh(unit.vertices * R, unit.triangles)
    spec = mujoco.MjSpec()
    spec.option.timestep = implicit_h or H
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, RUBBER, name="b", model="fem-rubber", damping=Damping(mass=ALPHA), **kw)
    model = spec.compile()
    membranes = membranes_from_model(model)
    return model, membranes, mesh, fixed, held


def _statics_pressure(mesh, volume, fixed, held):
    """The pressure of the statics at enclosed ``volume``: solve_volume's multiplier."""
    return float(solve_volume(mesh, RUBBER, [volume], fixed=fixed, held_dofs=held).pressures[0])


def _run(model, membranes, steps, implicit=False, data=None, each=None):
    data = data or mujoco.MjData(model)
    with native.install_native(model, membranes, implicit=implicit):
        for k in range(steps):
            if each is not None:
                each(k, data)
            mujoco.mj_step(model, data)
    return data


@pytest.mark.parametrize("gamma", [1.0, 1.4])
def test_gas_law_balloon_settles_on_the_statics_of_the_same_gas(gamma):
    """Inflated from rest by a gas (p_ref at twice its volume), the native run settles where the statics agree."""
    model, membranes, mesh, fixed, held = _scene()
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    law = mm.GasLaw(500.0, v_ref=2.0 * v0, gamma=gamma)
    membranes["b"].volume_control = law
    _run(model, membranes, 2000)
    v = law.volume
    assert law.pressure == pytest.approx(500.0 * (2.0 * v0 / v) ** gamma, rel=1e-14)  # the law's own readout
    assert law.pressure == pytest.approx(_statics_pressure(mesh, v, fixed, held), rel=_SETTLED_RTOL)
    lam = (v / v0) ** (1.0 / 3.0)
    assert 1.05 < lam < 1.383  # inflated, below the pressure maximum (the gas branch is stable there)
    closed = 2.0 * MU * T / R * (1.0 / lam - lam**-7)
    assert law.pressure == pytest.approx(closed, rel=_CLOSED_FORM_RTOL)


def test_prescribed_volume_goes_past_the_pressure_maximum_on_the_statics_multiplier():
    """A target volume ramped to 1.7^3 V0 settles on solve_volume's multiplier, past the pressure maximum.

    The pressure rises, peaks near neo-Hookean's 1.383 and falls; the settled stretch is one a pressure-controlled
    run cannot reach.
    """
    model, membranes, mesh, fixed, held = _scene()
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    final = 1.7**3 * v0
    law = mm.VolumeTarget(final)  # stiffness from the timestep at the final target
    membranes["b"].volume_control = law
    curve = []

    def ramp(k, data):
        if k < 1500:  # a smooth step over 0.3 s, ten breathing periods; read by the cfunc at its next call
            tau = (k + 1) / 1500
            law.target = v0 + (final - v0) * tau * tau * (3.0 - 2.0 * tau)
        if k % 50 == 49:
            curve.append((law.volume, law.pressure))

    with pytest.raises(ValueError, match="target volume must be > 0"):
        law.target = 0.0
    _run(model, membranes, 3500, each=ramp)
    assert law.stiffness > 0.0 and law.target == final
    v, p = law.volume, law.pressure
    assert p == pytest.approx(law.stiffness * (final - v) / final, rel=1e-14)
    assert abs(v / final - 1.0) < 0.01  # stiff: within a percent of the target
    lam = (v / v0) ** (1.0 / 3.0)
    assert lam > 1.6
    assert p == pytest.approx(_statics_pressure(mesh, v, fixed, held), rel=_SETTLED_RTOL)  # the bar: 1 %
    assert p == pytest.approx(2.0 * MU * T / R * (1.0 / lam - lam**-7), rel=_CLOSED_FORM_RTOL)
    pressures = np.array([c[1] for c in curve])
    top = int(np.argmax(pressures))
    assert 0 < top < len(pressures) - 5 and pressures[-1] < 0.95 * pressures[top]  # through the maximum
    lam_top = (curve[top][0] / v0) ** (1.0 / 3.0)
    assert 1.33 < lam_top < 1.44  # near the closed form's 1.383 (a moving ramp, sampled every 10 ms)


def test_a_membrane_on_a_rigid_cavity_under_a_gas_law_settles_on_the_statics():
    """A clamped rubber disk over a 0.2 L cavity of gas at 400 Pa: settled, the statics' pressure is the gas'."""
    mesh = Mesh.disk(0.05, 0.015)
    fixed = mesh.boundary_vertices()
    spec = mujoco.MjSpec()
    spec.option.timestep = H
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, RUBBER, name="d", model="fem-rubber", fixed=fixed, damping=Damping(mass=ALPHA))
    model = spec.compile()
    membranes = membranes_from_model(model)
    cavity = 2e-4
    law = mm.GasLaw(400.0, v_ref=cavity, cavity=cavity)
    membranes["d"].volume_control = law
    _run(model, membranes, 2500)
    swept = law.volume - cavity
    assert swept > 0.0 and law.pressure == pytest.approx(400.0 * cavity / law.volume, rel=1e-14)
    x0 = np.column_stack([mesh.vertices[:, :2], 0.01 * (1.0 - np.sum(mesh.vertices[:, :2] ** 2, axis=1) / 0.05**2)])
    statics = solve_volume(mesh, RUBBER, [swept], fixed=fixed, x0=x0).pressures[0]
    assert law.pressure == pytest.approx(statics, rel=_SETTLED_RTOL)


@pytest.mark.filterwarnings("ignore::msmtn_mj.runtime.stability.UnstableTimestepWarning")
def test_gas_law_in_the_native_implicit_step_at_2ms_settles_on_the_statics():
    """The gas-law balloon under the native implicit step at 2 ms (twice its explicit limit): the same equilibrium."""
    model, membranes, mesh, fixed, held = _scene(implicit_h=2e-3)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    law = mm.GasLaw(500.0, v_ref=2.0 * v0)
    membranes["b"].volume_control = law
    _run(model, membranes, 400, implicit=True)
    assert law.pressure == pytest.approx(_statics_pressure(mesh, law.volume, fixed, held), rel=_SETTLED_RTOL)


@pytest.mark.parametrize("kind", ["gas", "gas-in-air", "target"])
def test_python_and_native_callbacks_agree_from_the_same_state(kind):
    """An inflated, jittered balloon: qfrc_passive and the law's readout equal in both callbacks (1e-9).

    In air (``ambient``) the polytropic law holds for the absolute pressure: the gauge pressure is
    ``(p_ref + p_a) (V_ref / V)^gamma - p_a``, computed here.
    """
    model, membranes, mesh, fixed, held = _scene(level=1)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    mem = membranes["b"]
    rng = np.random.default_rng(4)
    state = model.qpos0.copy()
    qadr = model.jnt_qposadr[mem.plan.joint]
    state[qadr] = 0.3 * mesh.vertices[mem.plan.free] + 2e-3 * rng.standard_normal(qadr.shape)
    results = []
    for path in ("python", "native"):
        law = {"gas": lambda: mm.GasLaw(500.0, v_ref=2.0 * v0, gamma=1.4),
               "gas-in-air": lambda: mm.GasLaw(500.0, v_ref=2.0 * v0, gamma=1.4, ambient=101325.0),
               "target": lambda: mm.VolumeTarget(3.0 * v0)}[kind]()  # fmt: skip
        mem.volume_control = law
        data = mujoco.MjData(model)
        data.qpos[:] = state
        with MembraneForces(model, membranes) if path == "python" else native.install_native(model, membranes):
            mujoco.mj_forward(model, data)
        results.append((data.qfrc_passive.copy(), law.volume, law.pressure))
    (qp, vp, pp), (qn, vn, pn) = results
    assert vp == pytest.approx(enclosed_volume(mem.positions(data, frame="membrane"), mesh.triangles), rel=1e-14)
    assert abs(pp) > 100.0 and vn == pytest.approx(vp, rel=_PATHS_RTOL) and pn == pytest.approx(pp, rel=_PATHS_RTOL)
    assert np.abs(qn - qp).max() <= _PATHS_RTOL * np.abs(qp).max()
    if kind == "gas-in-air":
        assert pn == pytest.approx((500.0 + 101325.0) * (2.0 * v0 / vn) ** 1.4 - 101325.0, rel=1e-12)
    # and the pressure's share of the forces is p dV/dx: with p = 0 the elastic forces alone remain
    mem.volume_control = mm.GasLaw(0.0, v_ref=v0)
    data = mujoco.MjData(model)
    data.qpos[:] = state
    with native.install_native(model, membranes):
        mujoco.mj_forward(model, data)
    assert np.abs(data.qfrc_passive - qn).max() > 0.1 * np.abs(qn).max()


def test_python_callback_runs_the_gas_law_as_the_native_one():
    """200 steps of the gas-law balloon in each callback from rest: the same volumes (the paths step alike)."""
    model, membranes, mesh, _, _ = _scene(level=1)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    volumes = []
    for path in ("python", "native"):
        law = mm.GasLaw(500.0, v_ref=2.0 * v0)
        membranes["b"].volume_control = law
        data = mujoco.MjData(model)
        with MembraneForces(model, membranes) if path == "python" else native.install_native(model, membranes):
            for _ in range(200):
                mujoco.mj_step(model, data)
        volumes.append(law.volume)
    assert volumes[0] > 1.2 * v0 and volumes[1] == pytest.approx(volumes[0], rel=1e-8)


def test_bad_input_is_refused_by_name():
    """Bad laws and membranes are refused naming the problem, in both callbacks.

    Non-positive volumes and gamma, an open mesh with a free boundary, an inward mesh, a too stiff target, a target
    under the implicit step.
    """
    with pytest.raises(ValueError, match="gamma must be > 0"):
        mm.GasLaw(100.0, gamma=0.0)
    with pytest.raises(ValueError, match="ambient must be a pressure >= 0"):
        mm.GasLaw(100.0, ambient=-1.0)
    with pytest.raises(ValueError, match="p_ref \\+ ambient must be > 0"):
        mm.GasLaw(-2e5, ambient=101325.0)
    with pytest.raises(ValueError, match="v_ref must be a volume > 0"):
        mm.GasLaw(100.0, v_ref=-1.0)
    with pytest.raises(ValueError, match="p_ref"):
        mm.GasLaw(np.nan)
    with pytest.raises(ValueError, match="target volume must be > 0"):
        mm.VolumeTarget(0.0)
    with pytest.raises(ValueError, match="stiffness must be > 0"):
        mm.VolumeTarget(1.0, stiffness=-2.0)
    with pytest.raises(ValueError, match="cavity"):
        mm.GasLaw(1.0, cavity=-1.0)
    spec = mujoco.MjSpec()
    add_membrane(spec, Mesh.grid(0.1, 0.1, 3, 3), RUBBER, name="sheet", model="fem-rubber", fixed=[0])
    sheet = membranes_from_model(spec.compile())["sheet"]
    with pytest.raises(ValueError, match="closed mesh or a membrane whose whole boundary is fixed"):
        sheet.volume_control = mm.GasLaw(100.0)
    with pytest.raises(TypeError, match="volume_control"):
        sheet.volume_control = 100.0
    unit, _, _ = _balloon(1)
    spec = mujoco.MjSpec()
    add_membrane(spec, Mesh(unit.vertices * R, unit.triangles[:, ::-1]), RUBBER, name="in", model="fem-rubber")
    model = spec.compile()
    membranes = membranes_from_model(model)
    membranes["in"].volume_control = mm.GasLaw(100.0)
    for enter in (lambda: MembraneForces(model, membranes), lambda: native.install_native(model, membranes)):
        with pytest.raises(ValueError, match="enclosed volume at rest is .*not > 0"):
            with enter():
                pass
    model, membranes, mesh, _, _ = _scene(level=1)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    membranes["b"].volume_control = mm.VolumeTarget(2.0 * v0, stiffness=1e12)
    for enter in (lambda: MembraneForces(model, membranes), lambda: native.install_native(model, membranes)):
        with pytest.raises(ValueError, match="stiffness 1e\\+12 is above what the explicit step holds"):
            with enter():
                pass
    membranes["b"].volume_control = mm.VolumeTarget(2.0 * v0)
    for enter in (lambda: MembraneForces(model, membranes, implicit=True),
                  lambda: native.install_native(model, membranes, implicit=True)):  # fmt: skip
        with pytest.raises(ValueError, match="VolumeTarget is not available with the implicit step"):
            with enter():
                pass
    assert mujoco.get_mjcb_passive() is None  # nothing left installed


def test_a_collapsing_gas_is_a_divergence_not_a_nan():
    """A gas law whose volume is not positive: the native guard reports non-finite forces, the Python one names it."""
    model, membranes, mesh, _, _ = _scene(level=1)
    mem = membranes["b"]
    mem.volume_control = mm.GasLaw(100.0)
    data = mujoco.MjData(model)
    qadr = model.jnt_qposadr[mem.plan.joint]
    data.qpos[qadr] = -1.5 * mesh.vertices[mem.plan.free]  # turned inside out: V = -0.125 V0
    with pytest.raises(mm.DivergenceError):
        with native.install_native(model, membranes):
            mujoco.mj_forward(model, data)
    data = mujoco.MjData(model)
    data.qpos[qadr] = -1.5 * mesh.vertices[mem.plan.free]
    with pytest.raises(mm.DivergenceError, match="not > 0"):
        with MembraneForces(model, membranes):
            mujoco.mj_forward(model, data)


#: The Python (Newton to 1e-8) and the native (1e-6) implicit steps after 30 steps: their tolerances apart.
_IMPLICIT_PATHS_RTOL = 1e-6


def test_python_and_native_implicit_steps_run_the_gas_law_alike():
    """30 implicit steps at 2 ms of the gas-law balloon from rest in each callback: the same volume and pressure."""
    model, membranes, mesh, _, _ = _scene(level=1, implicit_h=2e-3)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    out = []
    for path in ("python", "native"):
        law = mm.GasLaw(500.0, v_ref=2.0 * v0)
        membranes["b"].volume_control = law
        data = mujoco.MjData(model)
        with (
            MembraneForces(model, membranes, implicit=True)
            if path == "python"
            else native.install_native(model, membranes, implicit=True)
        ):
            for _ in range(30):
                mujoco.mj_step(model, data)
        out.append((law.volume, law.pressure))
    assert out[0][0] > 1.3 * v0
    np.testing.assert_allclose(out[1], out[0], rtol=_IMPLICIT_PATHS_RTOL)


def test_a_law_set_while_running_reaches_the_native_callback_and_leaves_with_the_context():
    """volume_control set and cleared between steps of a native run: the cfunc follows; leaving drops its cells."""
    model, membranes, mesh, _, _ = _scene(level=1, pressure=50.0)
    mem = membranes["b"]
    data = mujoco.MjData(model)
    law = mm.GasLaw(300.0)  # closed in at its first evaluation
    with native.install_native(model, membranes):
        mujoco.mj_forward(model, data)
        fixed_pressure = data.qfrc_passive.copy()
        mem.volume_control = law
        mujoco.mj_forward(model, data)
        assert law.v_ref == pytest.approx(enclosed_volume(mesh.vertices, mesh.triangles), rel=1e-12)
        assert law.pressure == 300.0
        scale = 1e-12 * np.abs(fixed_pressure).max()  # round-off of the elastic forces at rest
        np.testing.assert_allclose(data.qfrc_passive, 6.0 * fixed_pressure, atol=6.0 * scale)  # at rest: pressure only
        with pytest.raises(ValueError, match="VolumeTarget stiffness .* is above"):  # checked for the running step
            mem.volume_control = mm.VolumeTarget(law.v_ref, stiffness=1e12)
        mem.volume_control = None
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.qfrc_passive, fixed_pressure, atol=scale)
        assert mem.__dict__[mm.volume_law.VOLUME_CELLS]
    assert not mem.__dict__[mm.volume_law.VOLUME_CELLS] and mem._volume_host is None
    mem.volume_control = mm.VolumeTarget(1.0, stiffness=1e12)  # uninstalled: checked at the next install only


def test_a_native_rollout_on_two_threads_steps_the_gas_law_as_sequential_steps():
    """mujoco.rollout of two balloons, inflated differently, on two threads: each as its own sequential run.

    Bit for bit: the law holds no state per run once its gas is closed in (``v_ref`` given).
    """
    from mujoco import rollout

    model, membranes, mesh, _, _ = _scene(level=1)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    mem = membranes["b"]
    mem.volume_control = mm.GasLaw(500.0, v_ref=2.0 * v0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    qadr = model.jnt_qposadr[mem.plan.joint]
    states, finals = [], []
    for scale in (0.0, 0.2):
        data = mujoco.MjData(model)
        data.qpos[qadr] = scale * mesh.vertices[mem.plan.free]
        states.append(np.zeros(mujoco.mj_stateSize(model, spec)))
        mujoco.mj_getState(model, data, states[-1], spec)
        with native.install_native(model, membranes):
            for _ in range(100):
                mujoco.mj_step(model, data)
        finals.append(data.qpos.copy())
    threads = [mujoco.MjData(model) for _ in range(2)]
    with native.install_native(model, membranes) as forces:
        out, _ = rollout.rollout(model, threads, np.array(states), nstep=100)
        forces.check()
    qpos = out[:, -1, 1 : 1 + model.nq]  # FULLPHYSICS: time, then qpos
    assert np.abs(finals[1] - finals[0]).max() > 1e-3  # two different runs
    np.testing.assert_array_equal(qpos, np.array(finals))
