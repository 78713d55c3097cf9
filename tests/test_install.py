"""Tests for runtime/install.py: one ``mm.install`` over both backends, one rule for what each runs and how it fails."""

import mujoco
import numpy as np
import pytest

import msmtn_mj as mm
from msmtn_mj.runtime.native.callback import NativeForces
from msmtn_mj.runtime.python.callback import MembraneForces

MATERIAL = mm.Material(2e5, 0.3, 5e-4, 1000.0)
BACKENDS = ["python", "native"]

pytestmark = pytest.mark.filterwarnings("ignore:flex 'm' is not rigid")


def _drum(model="msmtn", timestep=2e-4, damping=20.0):
    """A 0.2 m square held on its boundary, under gravity: its own weight is the load."""
    mesh = mm.Mesh.grid(0.2, 0.2, 4, 4)
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    mm.add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=mesh.boundary_vertices(), damping=damping)
    compiled = spec.compile()
    return compiled, mm.membranes_from_model(compiled)


def _run(backend, steps, **options):
    m, mems = _drum(**options.pop("scene", {}))
    d = mujoco.MjData(m)
    with mm.install(m, mems, backend=backend, check_timestep=False, **options) as forces:
        for _ in range(steps):
            mujoco.mj_step(m, d)
        forces.check(d)
    return forces, mems["m"].displacements(d)


def test_auto_takes_the_native_backend_where_every_membrane_has_a_native_kernel():
    """backend='auto' on msmtn membranes: the native backend."""
    m, mems = _drum()
    forces = mm.install(m, mems)
    assert isinstance(forces, NativeForces) and forces.backend == "native"


def test_auto_takes_the_python_backend_for_a_model_without_a_native_kernel_and_says_why():
    """backend='auto' on the FEM model: the Python backend, and the reason names the model."""
    m, mems = _drum(model="fem")
    forces = mm.install(m, mems, check_timestep=False)
    assert isinstance(forces, MembraneForces) and forces.backend == "python"
    assert "'fem'" in forces.backend_reason and "native kernel" in forces.backend_reason


def test_the_native_backend_refuses_a_model_without_a_native_kernel_by_name():
    """backend='native' on the FEM model: a ValueError naming it, no silent fallback."""
    m, mems = _drum(model="fem")
    with pytest.raises(ValueError, match="'fem' has no native kernel"):
        mm.install(m, mems, backend="native")


@pytest.mark.parametrize("backend", ["auto", *BACKENDS])
def test_every_backend_refuses_a_model_that_is_not_compiled_with_a_type_error(backend):
    """An MjSpec where an MjModel belongs: one TypeError whatever the backend."""
    with pytest.raises(TypeError, match="MjModel"):
        mm.install(mujoco.MjSpec(), {}, backend=backend)


def test_an_unknown_backend_is_named():
    """A misspelt backend lists the three there are."""
    m, mems = _drum()
    with pytest.raises(ValueError, match="backend must be one of"):
        mm.install(m, mems, backend="numba")


def test_native_options_given_to_the_python_backend_are_named():
    """A native-only option given to the Python backend is a TypeError naming it, not ignored."""
    m, mems = _drum()
    with pytest.raises(TypeError, match=r"\['max_data'\] are the native backend's"):
        mm.install(m, mems, backend="python", max_data=4)


@pytest.mark.parametrize("implicit", [False, True], ids=["explicit", "implicit"])
def test_both_backends_settle_on_the_static_solution(implicit):
    """0.5 s of the damped drum under its weight: both backends on solve_static's sag, and on each other.

    The two agree far closer than either to the static answer: the native forces are the Python ones compiled.
    """
    steps, scene = (250, {"timestep": 2e-3, "damping": 60.0}) if implicit else (2500, {"damping": 60.0})
    runs = {b: _run(b, steps, implicit=implicit, scene=scene)[1] for b in BACKENDS}
    m, mems = _drum()
    mem = mems["m"]
    loads = np.zeros((mem.mesh.n_vertices, 3))
    loads[mem.plan.free, 2] = -9.81 * mem.plan.mass
    static = mm.solve_static(mem.mesh, MATERIAL, fixed=mem.mesh.boundary_vertices(), loads=loads)
    scale = np.abs(static[:, 2]).max()
    for backend, u in runs.items():
        assert np.abs(u - static).max() < 1e-3 * scale, backend
    assert np.abs(runs["python"] - runs["native"]).max() < 1e-6 * scale


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_divergence_raises_in_every_backend(backend):
    """A timestep far past the explicit limit blows up: DivergenceError within 50 steps, in either backend."""
    m, mems = _drum(timestep=2e-2, damping=0.0)
    d = mujoco.MjData(m)
    d.qvel[:] = np.random.default_rng(0).normal(0.0, 1.0, m.nv)
    with pytest.raises(mm.DivergenceError, match="'m'"):
        with mm.install(m, mems, backend=backend, check_timestep=False) as forces:
            for _ in range(50):
                mujoco.mj_step(m, d)
                forces.check(d)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("guard", [True, False], ids=["guard", "no-guard"])
def test_autoreset_is_switched_off_only_by_a_guarded_context_and_restored(backend, guard):
    """One rule in both backends: the guard switches MuJoCo's automatic reset off, and only the guard.

    The reset would hide a blow-up; without the guard the user's setting stands; on leaving it is restored.
    """
    m, mems = _drum()
    bit = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    assert not m.opt.disableflags & bit
    with mm.install(m, mems, backend=backend, guard=guard, check_timestep=False):
        assert bool(m.opt.disableflags & bit) == guard
    assert not m.opt.disableflags & bit


def test_install_native_takes_guard_as_install_does():
    """install_native takes guard= (checks= is its old name); both at once must agree."""
    m, mems = _drum()
    assert mm.install_native(m, mems, guard=False).checks is False
    with pytest.raises(TypeError, match="guard= and checks="):
        mm.install_native(m, mems, guard=False, checks=True)


def test_python_and_native_guarded_contexts_on_one_model_share_the_autoreset_hold():
    """A native and a Python guarded context on one model, left in either order: one autoreset hold.

    Autoreset stays off until the last leaves, then the user's setting is back (no false "switched back on" from
    the other one's exit).
    """
    mesh = mm.Mesh.grid(0.2, 0.2, 4, 4)
    spec = mujoco.MjSpec()
    spec.option.timestep = 2e-4
    for name, z in (("a", 0.0), ("b", 1.0)):
        mm.add_membrane(spec, mesh, MATERIAL, name=name, fixed=mesh.boundary_vertices(), pos=(0, 0, z))
    m = spec.compile()
    mems = mm.membranes_from_model(m)
    bit = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    d = mujoco.MjData(m)
    for first_out in ("native", "python"):
        native = mm.install(m, mems["a"], backend="native", check_timestep=False).__enter__()
        python = mm.install(m, mems["b"], backend="python", check_timestep=False).__enter__()
        order = (native, python) if first_out == "native" else (python, native)
        order[0].__exit__()
        assert m.opt.disableflags & bit
        mujoco.mj_step(m, d)
        order[1].check(d)
        order[1].__exit__()
        assert not m.opt.disableflags & bit


def test_auto_takes_the_python_backend_over_a_python_passive_callback_it_can_chain():
    """Another library's Python passive callback is installed: auto takes the Python backend, which chains it."""
    m, mems = _drum()
    calls = []
    mujoco.set_mjcb_passive(lambda model, data: calls.append(1))
    try:
        with mm.install(m, mems, check_timestep=False) as forces:
            mujoco.mj_step(m, mujoco.MjData(m))
        assert forces.backend == "python" and "Python passive callback" in forces.backend_reason
        assert calls  # chained
    finally:
        mujoco.set_mjcb_passive(None)
