"""Tests for runtime/host_settings.py: MuJoCo settings that switch membranes off are refused, checked or undone.

Every case runs on both callbacks (``backend``): the Python one
(:class:`msmtn_mj.runtime.python.callback.MembraneForces`) and the native one
(:func:`msmtn_mj.runtime.native.install_native`).
"""

import warnings

import mujoco
import numpy as np
import pytest

from msmtn_mj.damping import Damping
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import host_settings as host
from msmtn_mj.runtime import native
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.runtime.stability import stable_timestep_for_model
from msmtn_mj.scene.spec import add_membrane

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
SPRING = int(mujoco.mjtDisableBit.mjDSBL_SPRING)
DAMPER = int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
AUTORESET = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
SLEEP = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
NEVER = int(mujoco.mjtSleepPolicy.mjSLEEP_NEVER)
#: Round-off between two runs of the same forces added in another order (damping term dropped vs. zero).
SAME_RTOL = 1e-12

pytestmark = pytest.mark.filterwarnings("ignore:flex 'm' is not rigid")  # MuJoCo's spurious flex warning


def _install(backend, model, membranes, **options):
    return (
        native.install_native(model, membranes, **options)
        if backend == "native"
        else MembraneForces(model, membranes, **options)
    )


def _sheet(*, model="msmtn", damping=None, visual=False, disable=0, enable=0):
    """The unit square (6 x 6 cells), boundary pinned, under gravity at half the stable timestep."""
    spec = mujoco.MjSpec()
    spec.option.disableflags |= disable
    spec.option.enableflags |= enable
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=mesh.boundary_vertices(), damping=damping,
                 visual=visual)  # fmt: skip
    compiled = spec.compile()
    membranes = membranes_from_model(compiled)
    compiled.opt.timestep = 0.5 * stable_timestep_for_model(compiled, membranes)["m"].dt_limit
    return compiled, membranes


BACKENDS = ["python", "native"]


def test_mujoco_skips_the_passive_callback_with_springs_and_dampers_off():
    """The fact the refusal rests on: with both flags MuJoCo never calls mjcb_passive (one flag: it does)."""
    calls = []
    for flags, expected in ((SPRING | DAMPER, 0), (SPRING, 3), (DAMPER, 3)):
        compiled, _ = _sheet(disable=flags)
        data = mujoco.MjData(compiled)
        calls.clear()
        mujoco.set_mjcb_passive(lambda m, d: calls.append(1))
        try:
            for _ in range(3):
                mujoco.mj_step(compiled, data)
        finally:
            mujoco.set_mjcb_passive(None)
        assert len(calls) == expected, flags


@pytest.mark.parametrize("backend", BACKENDS)
def test_springs_and_dampers_off_is_refused(backend):
    """Both flags off at install: HostSettingError naming the flags and the fix; nothing stays installed."""
    compiled, membranes = _sheet(disable=SPRING | DAMPER)
    with pytest.raises(host.HostSettingError, match=r"mjDSBL_SPRING \| mjDSBL_DAMPER.*never calls"):
        with _install(backend, compiled, membranes):
            pass
    assert mujoco.get_mjcb_passive() is None
    assert compiled.opt.disableflags & AUTORESET == 0


def test_springs_and_dampers_off_in_mjcf_is_refused():
    """The same from MJCF, ``<flag spring="disable" damper="disable"/>``."""
    from msmtn_mj.runtime.loading import load

    xml = """<mujoco><option><flag spring="disable" damper="disable"/></option><worldbody>
      <flexcomp name="m" type="grid" count="4 4 1" spacing="0.25 0.25 1" dim="2" radius="0.01"/></worldbody>
      <custom><text name="msmtn:m" data="young=80000 poisson=0.4 thickness=0.001 density=10 fixed=boundary"/>
      </custom></mujoco>"""
    compiled, membranes = load(xml)
    for backend in BACKENDS:
        with pytest.raises(host.HostSettingError, match="never calls the passive callback"):
            with _install(backend, compiled, membranes):
                pass


@pytest.mark.parametrize("backend", BACKENDS)
def test_springs_and_dampers_switched_off_while_installed_raise(backend):
    """Switched off inside the context: check() raises, and so does leaving it (restored either way)."""
    compiled, membranes = _sheet()
    data = mujoco.MjData(compiled)
    with pytest.raises(host.HostSettingError, match="while the membranes were installed.*never calls"):
        with _install(backend, compiled, membranes) as forces:
            mujoco.mj_step(compiled, data)
            forces.check()
            compiled.opt.disableflags |= SPRING | DAMPER
            mujoco.mj_step(compiled, data)
            with pytest.raises(host.HostSettingError):
                forces.check()
    assert mujoco.get_mjcb_passive() is None


@pytest.mark.parametrize("backend", BACKENDS)
def test_mujoco_flex_with_springs_off_is_refused(backend):
    """mjDSBL_SPRING alone switches MuJoCo's own flex elasticity off: a "mujoco-flex" membrane is refused."""
    compiled, membranes = _sheet(model="mujoco-flex", disable=SPRING)
    with pytest.raises(host.HostSettingError, match="'mujoco-flex' membrane 'm' free-falls"):
        with _install(backend, compiled, membranes):
            pass


@pytest.mark.parametrize("backend", BACKENDS)
def test_dampers_off_removes_the_damping_with_and_without_a_flex(backend):
    """mjDSBL_DAMPER: a damped membrane moves as the undamped one, with a flex (callback's damping) or without."""
    runs = {}
    for visual in (False, True):
        for damping, flags in ((Damping(mass=5.0), DAMPER), (None, 0)):
            compiled, membranes = _sheet(damping=damping, visual=visual, disable=flags)
            compiled.opt.timestep = 2e-4  # the same for every run
            data = mujoco.MjData(compiled)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                with _install(backend, compiled, membranes, check_timestep=False):
                    for _ in range(200):
                        mujoco.mj_step(compiled, data)
            said = [w for w in caught if issubclass(w.category, host.HostSettingWarning)]
            assert bool(said) == bool(flags and damping is not None), (visual, flags, said)
            runs[visual, flags] = data.qpos.copy()
    for visual in (False, True):
        undamped, off = runs[visual, 0], runs[visual, DAMPER]
        assert np.abs(undamped).max() > 1e-4  # it moved
        scale = np.abs(undamped).max()
        assert np.abs(off - undamped).max() <= SAME_RTOL * scale, visual


@pytest.mark.parametrize("backend", BACKENDS)
def test_implicit_mass_damping_with_dampers_off_is_refused(backend):
    """With a flex the implicit step integrates the mass damping itself, which mjDSBL_DAMPER cannot reach: refused.

    Without a flex the mass damping is MuJoCo's joint damping, which the flag switches off: accepted (warned).
    """
    compiled, membranes = _sheet(damping=Damping(mass=5.0), disable=DAMPER, visual=True)
    with pytest.raises(host.HostSettingError, match="implicit membrane 'm' integrates its mass damping"):
        with _install(backend, compiled, membranes, implicit=True):
            pass
    compiled, membranes = _sheet(damping=Damping(mass=5.0), disable=DAMPER)
    with pytest.warns(host.HostSettingWarning, match="mjDSBL_DAMPER"):
        with _install(backend, compiled, membranes, implicit=True):
            pass


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_sleep_keeps_the_membrane_awake_and_is_restored(backend):
    """mjENBL_SLEEP: the vertex trees are kept awake while installed; later loads move the sheet."""
    compiled, membranes = _sheet(damping=Damping(mass=20.0), enable=SLEEP)
    trees = np.unique(compiled.body_treeid[membranes["m"].plan.body])
    before = compiled.tree_sleep_policy[trees].copy()
    assert np.all(before != NEVER)
    data = mujoco.MjData(compiled)
    with _install(backend, compiled, membranes, check_timestep=False):
        assert np.all(compiled.tree_sleep_policy[trees] == NEVER)
        for _ in range(3000):  # settle under gravity
            mujoco.mj_step(compiled, data)
        assert np.all(data.tree_awake[trees] == 1)
        settled = data.qpos.copy()
        data.xfrc_applied[membranes["m"].plan.body[len(trees) // 2], 2] = 1e-3  # a later load
        for _ in range(200):
            mujoco.mj_step(compiled, data)
        assert np.abs(data.qpos - settled).max() > 1e-7
    np.testing.assert_array_equal(compiled.tree_sleep_policy[trees], before)


@pytest.mark.parametrize("backend", BACKENDS)
def test_autoreset_turned_back_on_inside_the_context_raises(backend):
    """The user clears mjDSBL_AUTORESET inside a guarded context: check() and leaving raise, naming the flag."""
    compiled, membranes = _sheet()
    data = mujoco.MjData(compiled)
    with pytest.raises(host.HostSettingError, match="automatic reset was switched back on"):
        with _install(backend, compiled, membranes) as forces:
            compiled.opt.disableflags &= ~AUTORESET
            mujoco.mj_step(compiled, data)
            with pytest.raises(host.HostSettingError, match="mjDSBL_AUTORESET"):
                forces.check(data)
    assert compiled.opt.disableflags & AUTORESET == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_replaced_passive_callback_raises_in_check_and_on_leaving(backend):
    """Another library's callback replaces ours inside the context: check() raises, and leaving raises too."""
    compiled, membranes = _sheet()
    data = mujoco.MjData(compiled)
    other = lambda m, d: None  # noqa: E731
    try:
        with pytest.raises(host.CallbackReplacedError, match="replaced"):
            with _install(backend, compiled, membranes) as forces:
                mujoco.mj_step(compiled, data)
                mujoco.set_mjcb_passive(other)
                with pytest.raises(host.CallbackReplacedError, match="install the other library's callback before"):
                    forces.check()
        assert mujoco.get_mjcb_passive() is other  # the other library's stays
    finally:
        mujoco.set_mjcb_passive(None)
    with _install(backend, compiled, membranes):  # installable again afterwards
        mujoco.mj_step(compiled, data)
    assert mujoco.get_mjcb_passive() is None


def test_a_callback_installed_before_entering_is_chained():
    """The fix the error names: a callback installed before entering is chained, and check() passes."""
    compiled, membranes = _sheet()
    data = mujoco.MjData(compiled)
    calls = []
    mujoco.set_mjcb_passive(lambda m, d: calls.append(1))
    try:
        with MembraneForces(compiled, membranes) as forces:
            mujoco.mj_step(compiled, data)
            forces.check()
    finally:
        mujoco.set_mjcb_passive(None)
    assert calls


@pytest.mark.parametrize("backend", BACKENDS)
def test_rk4_after_an_implicit_install_raises(backend):
    """The integrator switched to RK4 after an implicit install: check() raises naming it and the fix."""
    compiled, membranes = _sheet()
    data = mujoco.MjData(compiled)
    with pytest.raises(host.HostSettingError, match="RK4"):
        with _install(backend, compiled, membranes, implicit=True) as forces:
            mujoco.mj_step(compiled, data)
            forces.check()
            compiled.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
            mujoco.mj_step(compiled, data)
            forces.check()
    compiled.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER


@pytest.mark.parametrize("callback", ["python", "native"])
def test_msmtn_mj_run_with_springs_and_dampers_off_fails_naming_the_flags(tmp_path, capsys, callback):
    """The issue's run: the bundled square with both flags off printed a free fall and exit 0; now exit 2, why."""
    from pathlib import Path

    from msmtn_mj.app import cli

    scene = Path(__file__).resolve().parents[1] / "models" / "square_membrane" / "scene.xml"
    xml = scene.read_text().replace('integrator="Euler"/>', 'integrator="Euler"><flag spring="disable" '
                                    'damper="disable"/></option>')  # fmt: skip
    assert "spring=" in xml
    path = tmp_path / "scene.xml"
    path.write_text(xml)
    assert cli.main(["run", str(path), "--steps", "5", "--quiet", "--callback", callback]) == 2
    err = capsys.readouterr().err
    assert "mjDSBL_SPRING | mjDSBL_DAMPER" in err and "Traceback" not in err
