"""Tests for runtime/native/__init__.py: its kernels (runtime/native/kernels.py) and its callback (callback.py)."""

import ctypes
import zlib

import mujoco
import numpy as np
import pytest
from helpers import jittered_states, sequential_states
from mujoco import rollout

from msmtn_mj.damping import Damping
from msmtn_mj.elastic import forces
from msmtn_mj.elastic.forces import SPRING_MODELS, SpringModel
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import native
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.python.callback import MembraneForces as python_install
from msmtn_mj.scene.spec import add_membrane

#: Kernel against the numpy reference, both converged: the kernels work in the Gram form (2D, see
#: runtime/native/kernels.py), so they round differently; at 1 % strain the forces, which are differences of
#: lengths, keep about 14 of 16 digits.
_REF_RTOL = 1e-12
#: Slave tolerance of the reference in the comparisons. The forces are first order in a slave's residual:
#: at the default 1e-13 it leaves up to ~1e-12 of the force at 1 % strain. 3e-15 is a few ulps of the
#: gradient (1e-15 is below round-off and does not converge); the kernel side is polished to round-off
#: with two extra Newton steps (:func:`_converged`).
_REFERENCE_TOL = 3e-15
#: The Python callback maps the same forces through xpos/xmat/xaxis: round-off only.
_MAP_RTOL = 1e-12
#: One Newton step per call leaves a slave residual of about (strain change per step)^2, and a force error
#: of about residual / strain: ~1e-11 / 1e-4 while the membrane starts to sag. 100 steps inherit it.
_TRACK_RTOL = 1e-6
#: Native and Python trajectories, slaves solved to round-off on both sides: 200 steps of a damped membrane
#: amplify the per-step round-off (1e-14) by far less than this.
_TRAJECTORY_RTOL = 1e-8
#: A load term counts as exercised when it changes qfrc_passive by this share of its largest entry.
_TERM_SHARE = 1e-3

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)

# The scenes here compare forces at given states and short runs, not stability: the timestep check of
# install_native (tested in test_native_guard.py) would only warn about their default 2 ms.
pytestmark = pytest.mark.filterwarnings("ignore::msmtn_mj.runtime.stability.UnstableTimestepWarning")


def assert_forces_close(actual, expected, rtol=_REF_RTOL):
    """``actual`` equals ``expected`` to ``rtol`` of the largest ``|expected|`` (forces, qfrc, energies)."""
    actual, expected = np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape
    scale = max(float(np.abs(expected).max(initial=0.0)), np.finfo(float).tiny)
    err = float(np.abs(actual - expected).max(initial=0.0))
    assert err <= rtol * scale, f"max error {err:.3g} = {err / scale:.3g} relative, above {rtol:g}"


@pytest.fixture
def tight_reference(monkeypatch):
    """SpringModel's slaves converged to :data:`_REFERENCE_TOL`."""
    monkeypatch.setattr(forces, "SLAVE_NEWTON_TOL", _REFERENCE_TOL)


def _converged(nat, x):
    """Kernel forces and energy at ``x`` with the slaves solved, then two more Newton steps (round-off)."""
    nat.forces(x)
    out = np.zeros_like(x)
    energy = nat.add_forces(x, out, steps=2, tol=np.inf)
    return out, energy


def _meshes():
    rng = np.random.default_rng(0)
    grid = Mesh.grid(1.0, 1.0, 4, 3)
    jit = Mesh.grid(1.0, 1.0, 4, 4, diagonal="unionjack")
    v = jit.vertices.copy()
    v += 0.04 * rng.uniform(-1, 1, v.shape)  # also out of plane: a curved rest shape
    return {"grid": grid, "jittered": Mesh(v, jit.triangles), "disk": Mesh.disk(1.0, 0.3)}


MESHES = _meshes()


def _rotation(rng):
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize("mesh_name", sorted(MESHES))
@pytest.mark.parametrize("model", SPRING_MODELS)
@pytest.mark.parametrize("strain", [0.01, 0.1])
def test_kernels_match_the_reference(model, mesh_name, strain, tight_reference):
    """Forces and energy equal SpringModel's at random deformed, rotated and translated states."""
    rng = np.random.default_rng(zlib.crc32(f"{model} {mesh_name} {strain}".encode()))
    mesh = MESHES[mesh_name]
    sm = SpringModel(mesh, MATERIAL, model)
    nat = native.NativeModel.from_spring_model(sm)
    h = np.sqrt(np.abs(mesh.areas()).mean())
    for _ in range(2):
        x = mesh.vertices + strain * h * rng.standard_normal(mesh.vertices.shape)
        x = x @ _rotation(rng).T + rng.uniform(-1, 1, 3)
        out, energy = _converged(nat, x)
        assert_forces_close(out, sm.forces(x))
        assert_forces_close(energy, sm.energy(x))


def test_forces_add_into_out_and_are_checked():
    """add_forces adds to ``out``; wrong shapes name the argument."""
    mesh = MESHES["grid"]
    nat = native.NativeModel.from_spring_model(SpringModel(mesh, MATERIAL, "vangelder"))
    x = mesh.vertices * 1.01
    out = np.ones_like(x)
    nat.add_forces(x, out)
    assert_forces_close(out - 1.0, nat.forces(x))
    with pytest.raises(ValueError, match="x must have shape"):
        nat.forces(x[:-1])
    with pytest.raises(ValueError, match="out must be"):
        nat.add_forces(x, out.astype(np.float32))


def test_newton_steps_converge_quadratically_to_the_reference(tight_reference):
    """Warm-started one Newton step per call after a small motion: three calls reach the reference."""
    mesh = MESHES["jittered"]
    sm = SpringModel(mesh, MATERIAL, "msmtn")
    nat = native.NativeModel.from_spring_model(sm)
    rng = np.random.default_rng(3)
    x = mesh.vertices + 0.01 * rng.standard_normal(mesh.vertices.shape)
    nat.forces(x)
    x += 0.001 * rng.standard_normal(x.shape)
    for _ in range(3):
        f = nat.forces(x, steps=1, tol=np.inf)
    assert_forces_close(f, sm.forces(x))


def test_cold_start_is_repaired():
    """Far from its warm start, every slave is re-solved to the tolerance and reported."""
    mesh = MESHES["grid"]
    sm = SpringModel(mesh, MATERIAL, "msmtn-classic")
    nat = native.NativeModel.from_spring_model(sm)
    x = mesh.vertices * [1.1, 0.95, 1.0]
    nat.forces(x, steps=1)
    assert nat.last_repaired == mesh.n_triangles and nat.last_failed == 0
    nat.forces(x, steps=1, tol=np.inf)
    assert nat.last_repaired == 0
    nat.reset()
    assert_forces_close(nat.warm_start, np.tile(nat.bary[:, 1:].reshape(6, 1), (1, mesh.n_triangles)), rtol=0)


@pytest.mark.slow
def test_compile_seconds_are_reported():
    """After a kernel call and an install, compile_seconds names both (a cache hit is fast, not zero)."""
    nat = native.NativeModel.from_spring_model(SpringModel(MESHES["grid"], MATERIAL, "lloyd"))
    nat.forces(MESHES["grid"].vertices)
    model, membranes = _scene()
    with native.install_native(model, membranes):
        pass
    seconds = native.compile_seconds()
    assert seconds["kernels"] > 0 and seconds["callback"] > 0


# --- the native callback -------------------------------------------------------------------------------------


def _holder_spec(parent: bool, timestep):
    """An ``MjSpec`` (``timestep`` if given) and, if ``parent``, the name of a free-floating body in it (else None)."""
    spec = mujoco.MjSpec()
    if timestep:
        spec.option.timestep = timestep
    if not parent:
        return spec, None
    body = spec.worldbody.add_body(name="holder", pos=[0.1, -0.2, 0.3])
    body.add_freejoint()
    body.add_geom(size=[0.05, 0, 0], mass=1.0)
    return spec, "holder"


def _scene(models=("msmtn",), *, parent=False, timestep=None):
    """Membranes on a grid, corners fixed, the first rotated and offset, optionally on a free-floating body."""
    spec, holder = _holder_spec(parent, timestep)
    sms = {}
    for i, model in enumerate(models):
        mesh = Mesh.grid(1.0, 1.0, 4, 4)
        quat = [np.cos(0.3), np.sin(0.3) * 0.6, 0.0, np.sin(0.3) * 0.8] if i == 0 else [1, 0, 0, 0]
        add_membrane(spec, mesh, MATERIAL, name=f"m{i}", model=model, fixed=[0, 4, 20, 24], parent=holder,
                     pos=[0.2, 0.1 * i, -0.3 + 0.5 * i], quat=quat, damping=2.0)  # fmt: skip
        if model in SPRING_MODELS:
            sms[f"m{i}"] = SpringModel(mesh, MATERIAL, model)
    model = spec.compile()
    return model, membranes_from_model(model, models=sms)


def _membrane_qfrc(model, data, membranes):
    """qfrc_passive from the membranes alone, by the Python path of callback.py."""
    return sum(mem.qfrc(model, data) for mem in membranes.values())


@pytest.mark.parametrize("models", [("msmtn",), ("msmtn-linear", "vangelder", "lloyd")])
@pytest.mark.parametrize("parent", [False, True])
def test_callback_adds_the_reference_forces(models, parent, tight_reference):
    """After mj_forward, qfrc_passive gains exactly the membranes' forces mapped onto the dofs."""
    model, membranes = _scene(models, parent=parent)
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0 + 0.01 * np.random.default_rng(1).standard_normal(model.nq)
    if parent:
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
    mujoco.mj_forward(model, data)
    bare = data.qfrc_passive.copy()
    with native.install_native(model, membranes, steps=2) as installed:
        mujoco.mj_forward(model, data)  # cold: solved to the tolerance
        mujoco.mj_forward(model, data)  # two more Newton steps: round-off
    assert installed.stats()["calls"] == 2 and installed.stats()["failed"] == 0
    assert_forces_close(data.qfrc_passive - bare, _membrane_qfrc(model, data, membranes), rtol=_MAP_RTOL)


def test_callback_is_restored_also_on_error():
    """The previous callback is back after the block, also when the block raises."""
    model, membranes = _scene()
    assert mujoco.get_mjcb_passive() is None
    with pytest.raises(RuntimeError, match="inside"):
        with native.install_native(model, membranes):
            assert mujoco.get_mjcb_passive() is not None
            raise RuntimeError("inside")
    assert mujoco.get_mjcb_passive() is None


def test_previous_native_callback_is_chained_and_restored():
    """A ctypes callback installed before is called on every evaluation and reinstalled afterwards."""
    model, membranes = _scene()
    data = mujoco.MjData(model)
    calls = []

    @ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)
    def user(m, d):
        calls.append((m, d))

    mujoco.set_mjcb_passive(user)
    try:
        with native.install_native(model, membranes):
            mujoco.mj_forward(model, data)
            mujoco.mj_step(model, data)
        assert calls == [(model._address, data._address)] * 2
        assert mujoco.get_mjcb_passive() is user
    finally:
        mujoco.set_mjcb_passive(None)


def test_python_callback_is_refused():
    """A Python callback cannot be chained without the GIL: installing over it fails and changes nothing."""
    model, membranes = _scene()

    def user(m, d):
        pass

    mujoco.set_mjcb_passive(user)
    try:
        with pytest.raises(ValueError, match="Python passive callback"):
            with native.install_native(model, membranes):
                pass
        assert mujoco.get_mjcb_passive() is user
    finally:
        mujoco.set_mjcb_passive(None)


def test_python_callback_over_the_native_one_chains_it(tight_reference):
    """callback.py's Python callback installed inside the native context calls it: both membranes act."""
    model, membranes = _scene(("msmtn", "lloyd"))
    data = mujoco.MjData(model)
    data.qpos[:] = 0.01 * np.random.default_rng(6).standard_normal(model.nq)
    mujoco.mj_forward(model, data)
    bare = data.qfrc_passive.copy()
    with native.install_native(model, membranes["m0"], steps=2):
        with python_install(model, membranes["m1"]):
            mujoco.mj_forward(model, data)
            mujoco.mj_forward(model, data)
        assert mujoco.get_mjcb_passive() is not None
    assert mujoco.get_mjcb_passive() is None
    assert_forces_close(data.qfrc_passive - bare, _membrane_qfrc(model, data, membranes), rtol=_MAP_RTOL)


def test_nested_contexts_on_two_models(tight_reference):
    """Two installed contexts each act on their own model only; the last one out restores None."""
    (m1, mem1), (m2, mem2) = _scene(), _scene(("lloyd",))
    d1, d2 = mujoco.MjData(m1), mujoco.MjData(m2)
    for m, d in ((m1, d1), (m2, d2)):
        d.qpos[:] = 0.01 * np.random.default_rng(4).standard_normal(m.nq)
        mujoco.mj_forward(m, d)
    bare1, bare2 = d1.qfrc_passive.copy(), d2.qfrc_passive.copy()
    with native.install_native(m1, mem1, steps=2):
        with native.install_native(m2, mem2):
            for _ in range(2):
                mujoco.mj_forward(m1, d1)
                mujoco.mj_forward(m2, d2)
        assert mujoco.get_mjcb_passive() is not None
    assert mujoco.get_mjcb_passive() is None
    assert_forces_close(d1.qfrc_passive - bare1, _membrane_qfrc(m1, d1, mem1), rtol=_MAP_RTOL)
    assert_forces_close(d2.qfrc_passive - bare2, _membrane_qfrc(m2, d2, mem2), rtol=_MAP_RTOL)


@pytest.mark.filterwarnings("ignore:flex 'm1' is not rigid")  # MuJoCo's spurious warning at zero flex damping
def test_mujoco_flex_membranes_are_left_to_mujoco():
    """A "mujoco-flex" membrane next to an MSMTN one: only the MSMTN one gets native elastic forces."""
    model, membranes = _scene(("msmtn", "mujoco-flex"))
    installed = native.install_native(model, membranes)
    assert [b.kind for b in installed.bindings] == [nk.KIND_GREEN, nk.KIND_NONE]


def test_models_without_a_kernel_are_refused():
    """An FEM membrane has no native kernel: binding it names the model."""
    model, membranes = _scene(("fem",))
    with pytest.raises(ValueError, match="'fem' has no native kernel"):
        native.install_native(model, membranes)


# --- loads and damping: pressure, Kelvin–Voigt, explicit mass damping ------------------------------------------

#: Each load term at a size where it is a visible part of qfrc_passive (see _TERM_SHARE).
TERMS = {"mass": Damping(mass=3000.0), "strain": Damping(strain=0.01), "pressure": 3.0}
LOADS = [("mass",), ("strain",), ("pressure",), ("mass", "strain", "pressure")]


def _loaded_scene(terms, *, model="msmtn", contact=False, parent=False, timestep=None):
    """One membrane with the load ``terms`` (of :data:`TERMS`), rotated, optionally on a free-floating body."""
    spec, holder = _holder_spec(parent, timestep)
    damping = Damping(
        mass=TERMS["mass"].mass if "mass" in terms else 0.0, strain=TERMS["strain"].strain if "strain" in terms else 0.0
    )
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    quat = [np.cos(0.3), np.sin(0.3) * 0.6, 0.0, np.sin(0.3) * 0.8]
    pressure = TERMS["pressure"] if "pressure" in terms else 0.0
    add_membrane(spec, mesh, MATERIAL, name="m0", model=model, fixed=[0, 4, 20, 24], parent=holder,
                 pos=[0.2, 0.1, -0.3], quat=quat, damping=damping, pressure=pressure, contact=contact)  # fmt: skip
    compiled = spec.compile()
    return compiled, membranes_from_model(compiled)


def _random_state(model, data, seed):
    rng = np.random.default_rng(seed)
    data.qpos[:] = model.qpos0 + 0.01 * rng.standard_normal(model.nq)
    data.qvel[:] = 0.1 * rng.standard_normal(model.nv)
    if model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])


def _python_qfrc(model, membranes, state):
    """qfrc_passive after mj_forward under callback.py's Python callback, from ``state`` (qpos, qvel)."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = state
    with python_install(model, membranes, check_timestep=False):
        mujoco.mj_forward(model, data)
    return data.qfrc_passive.copy()


@pytest.mark.filterwarnings("ignore:flex 'm0' is not rigid")
@pytest.mark.parametrize("terms", LOADS, ids="+".join)
@pytest.mark.parametrize(("model", "contact"), [("msmtn", False), ("msmtn", True), ("mujoco-flex", False)])
@pytest.mark.parametrize("parent", [False, True], ids=["fixed", "moving"])
def test_loads_match_the_python_callback(terms, model, contact, parent, tight_reference):
    """With pressure and damping, qfrc_passive after mj_forward is the Python callback's, flex or not."""
    loaded, membranes = _loaded_scene(terms, model=model, contact=contact, parent=parent)
    data = mujoco.MjData(loaded)
    _random_state(loaded, data, 7)
    state = data.qpos.copy(), data.qvel.copy()
    expected = _python_qfrc(loaded, membranes, state)
    plain, plain_membranes = _loaded_scene((), model=model, contact=contact, parent=parent)
    assert np.abs(expected - _python_qfrc(plain, plain_membranes, state)).max() > _TERM_SHARE * np.abs(expected).max()
    with native.install_native(loaded, membranes, steps=2):
        mujoco.mj_forward(loaded, data)  # cold: solved to the tolerance
        mujoco.mj_forward(loaded, data)  # two more Newton steps: round-off
    assert_forces_close(data.qfrc_passive, expected, rtol=_MAP_RTOL)


def test_pressure_set_while_running_takes_effect(tight_reference):
    """membrane.pressure and runtime.native.set_pressure reach the running callback; the handle is restored after."""
    model, membranes = _loaded_scene(("pressure",), parent=True)
    mem = membranes["m0"]
    data = mujoco.MjData(model)
    _random_state(model, data, 8)
    state = data.qpos.copy(), data.qvel.copy()
    handle_class, results = type(mem), []
    with native.install_native(model, membranes, steps=2) as installed:
        for pressure, setter in ((-5.0, "handle"), (7.5, "set_pressure"), (0.0, "handle")):
            if setter == "handle":
                mem.pressure = pressure
            else:
                native.set_pressure(installed, "m0", pressure)
            assert mem.pressure == pressure and installed.pressures() == {"m0": pressure}
            mujoco.mj_forward(model, data)
            mujoco.mj_forward(model, data)
            results.append((pressure, data.qfrc_passive.copy()))
        with pytest.raises(ValueError, match="need one bound membrane 'nope'"):
            installed.set_pressure("nope", 1.0)
    assert type(mem) is handle_class and not getattr(mem, native.PRESSURE_CELLS, [])
    for pressure, qfrc in results:  # the Python callback outside: inside, it would chain the native one
        mem.pressure = pressure
        assert_forces_close(qfrc, _python_qfrc(model, membranes, state), rtol=_MAP_RTOL)


def test_a_handle_setter_that_writes_the_cells_is_used_as_it_is():
    """A handle class whose setter writes PRESSURE_CELLS (the wiring for callback.py) is not relayed."""
    from msmtn_mj.runtime.membrane import Membrane

    def fset(self, value):
        Membrane.pressure.fset(self, value)
        for cell in getattr(self, native.PRESSURE_CELLS, ()):
            cell[0] = value

    wired = type("Wired", (Membrane,), {"pressure": property(Membrane.pressure.fget, fset)})
    model, membranes = _loaded_scene(("pressure",))
    mem = membranes["m0"]
    mem.__class__ = wired
    with native.install_native(model, membranes) as installed:
        assert type(mem) is wired
        mem.pressure = 4.0
        assert installed.pressures() == {"m0": 4.0}
    assert type(mem) is wired and not getattr(mem, native.PRESSURE_CELLS)


@pytest.mark.filterwarnings("ignore:flex 'm0' is not rigid")
@pytest.mark.parametrize("contact", [False, True], ids=["no-flex", "flex"])
def test_trajectories_match_the_python_callback(contact, tight_reference):
    """200 steps with every load term, the pressure changed halfway on the handle: the Python trajectory."""
    model, membranes = _loaded_scene(LOADS[-1], contact=contact, parent=True, timestep=1e-4)
    runs = []
    for install in (python_install, native.install_native):
        options = {"check_timestep": False} if install is python_install else {"tol": 1e-14}
        data = mujoco.MjData(model)
        membranes["m0"].pressure = TERMS["pressure"]
        with install(model, membranes, **options):
            for k in range(200):
                if k == 100:
                    membranes["m0"].pressure = -2.0 * TERMS["pressure"]
                mujoco.mj_step(model, data)
        runs.append(np.concatenate([data.qpos, data.qvel]))
    assert np.abs(runs[0][: model.nq] - model.qpos0).max() > 1e-4  # it moved
    assert_forces_close(runs[1], runs[0], rtol=_TRAJECTORY_RTOL)


def test_mjdata_offsets_point_at_the_fields():
    """The offsets found at run time hold the pointers the callback uses and the time of any MjData."""
    model, _ = _scene()
    data = mujoco.MjData(model)
    data.time = 1.25
    off = native.mjdata_offsets()
    word = ctypes.c_int64.from_address
    for field in ("qpos", "qvel", "qfrc_passive", "xpos", "xmat"):
        assert word(data._address + off[field]).value == getattr(data, field).ctypes.data, field
    assert ctypes.c_double.from_address(data._address + off["time"]).value == 1.25


def test_rollout_with_two_threads_equals_sequential_stepping():
    """mujoco.rollout on two threads reproduces sequential mj_step: warm starts are per MjData and reset."""
    model, membranes = _scene(timestep=1e-4)
    membranes["m0"].pressure = 1.0  # the loads' scratch is per MjData too
    nbatch, nstep = 4, 40
    data = mujoco.MjData(model)
    initial = jittered_states(model, data, nbatch, np.random.default_rng(5))
    with native.install_native(model, membranes) as installed:
        sequential = sequential_states(model, data, initial, nstep)
        threads = [mujoco.MjData(model) for _ in range(2)]
        state, _ = rollout.rollout(model, threads, initial, nstep=nstep)
    assert installed.stats()["calls"] == 2 * nbatch * nstep and installed.stats()["failed"] == 0
    assert np.abs(sequential[:, -1] - initial).max() > 1e-6  # it moved
    assert_forces_close(state, sequential, rtol=0.0)
    assert mujoco.get_mjcb_passive() is None


def test_one_newton_step_per_call_tracks_the_converged_slaves():
    """Sagging under gravity, the default callback (one step per call) follows the converged trajectory."""
    model, membranes = _scene(timestep=1e-4)
    runs = []
    for options in ({}, {"tol": 1e-14}):
        data = mujoco.MjData(model)
        with native.install_native(model, membranes, **options) as installed:
            for _ in range(100):
                mujoco.mj_step(model, data)
        runs.append((data.qpos.copy(), installed.stats()))
    (fast, fast_stats), (tight, _) = runs
    assert fast_stats["repaired"] <= model.nq  # the first (cold) call re-solves, the others rarely need to
    assert_forces_close(fast, tight, rtol=_TRACK_RTOL)


def test_stale_numba_caches_of_dependent_modules_are_dropped():
    """A cache file older than the source of a module its code calls is deleted; a newer one stays."""
    import os
    import time
    from pathlib import Path

    folder = Path(nk.__file__).resolve().parent / "__pycache__"
    folder.mkdir(exist_ok=True)
    stale = folder / "registry.msmtn_test_stale-1.py0.nbi"
    fresh = folder / "registry.msmtn_test_fresh-1.py0.nbi"
    for f in (stale, fresh):
        f.write_bytes(b"")
    upstream = Path(nk.__file__).resolve().stat().st_mtime
    os.utime(stale, (upstream - 10.0, upstream - 10.0))
    os.utime(fresh, (time.time() + 10.0, time.time() + 10.0))
    try:
        removed = nk.drop_stale_caches.__wrapped__()
        assert stale.name in removed and not stale.exists()
        assert fresh.exists() and fresh.name not in removed
    finally:
        stale.unlink(missing_ok=True)
        fresh.unlink(missing_ok=True)


def test_a_handle_setter_that_does_not_write_the_cells_is_refused():
    """A handle class overriding the pressure setter without writing PRESSURE_CELLS: refused, its class unchanged."""
    from msmtn_mj.runtime.membrane import Membrane

    def fset(self, value):
        self._pressure = float(value)  # forgets the cells: the cfunc would never see the change

    unwired = type("Unwired", (Membrane,), {"pressure": property(Membrane.pressure.fget, fset)})
    model, membranes = _loaded_scene(("pressure",))
    mem = membranes["m0"]
    mem.__class__ = unwired
    with pytest.raises(ValueError, match="does not write 'pressure_cells'"):
        native.install_native(model, membranes).__enter__()
    assert type(mem) is unwired and mujoco.get_mjcb_passive() is None
