"""Tests for the bundled scenes in models/: each compiles and steps without a MuJoCo warning, stably."""

import os
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
import scipy.sparse as sp

from msmtn_mj.app.runner import Simulation
from msmtn_mj.runtime import loading
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene import mjcf

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "models").glob("*/scene.xml"))
#: The issue's scenes; each must be bundled.
EXPECTED = {"square_membrane", "trampoline", "gripper_drum", "soft_bubble", "held_sheet"}
#: Timestep at most this fraction of the explicit Euler limit 2 / omega_max at rest: stretching stiffens a
#: membrane (the trampoline's centre triangles stretch by 15 % under the ball), so keep a margin.
_EULER_MARGIN = 0.6
#: Steps of the smoke runs: enough to apply every directive once and step the callback.
_SMOKE_STEPS = 20


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def test_the_issue_scenes_are_bundled_with_a_readme():
    """models/ holds the five scenes, each with a README.md; models/README.md documents the format."""
    assert EXPECTED <= {p.parent.name for p in SCENES}
    for scene in SCENES:
        assert (scene.parent / "README.md").is_file(), f"{scene.parent.name} has no README.md"
    assert "msmtn:NAME" in (ROOT / "models" / "README.md").read_text()


@pytest.mark.parametrize("model", [None, "mujoco-flex"])
@pytest.mark.parametrize("scene", SCENES, ids=lambda p: p.parent.name)
def test_scene_compiles_and_steps_without_warnings(scene, model, tmp_path, monkeypatch):
    """Load, apply the directives, step: no Python warning, no MuJoCo warning counter, no MUJOCO_LOG.TXT."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with Simulation(scene, model=model, callback="python") as sim:
            sim.step(_SMOKE_STEPS)
            deflection = {name: sim.deflection(name) for name in sim.membranes}
    assert sim.warnings() == {}
    assert all(np.isfinite(v) for v in deflection.values())
    assert sim.data.time > 0 and np.all(np.isfinite(sim.data.qpos))
    assert not os.path.exists(tmp_path / "MUJOCO_LOG.TXT")
    if model is not None:
        assert all(mem.record.model == model for mem in sim.membranes.values())


def euler_limit(membrane) -> float:
    """``2 / omega_max`` of the membrane's tangent at rest with its lumped masses, free dofs only."""
    rec = membrane.record
    K = membrane.elastic.tangent(rec.mesh.vertices)
    K = K.toarray() if sp.issparse(K) else np.asarray(K)
    dofs = (3 * rec.free[:, None] + np.arange(3)).ravel()
    scale = 1.0 / np.sqrt(np.repeat(rec.masses[rec.free], 3))
    omega2 = np.linalg.eigvalsh(scale[:, None] * K[np.ix_(dofs, dofs)] * scale[None, :]).max()
    return 2.0 / np.sqrt(omega2)


@pytest.mark.parametrize("scene", SCENES, ids=lambda p: p.parent.name)
def test_timestep_is_below_the_euler_limit(scene):
    """Each scene's timestep leaves a margin below explicit Euler's limit, and explicit damping is stable."""
    model, membranes = loading.load(scene)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    for membrane in membranes.values():
        assert model.opt.timestep <= _EULER_MARGIN * euler_limit(membrane), membrane.name
        assert membrane.damping.mass * model.opt.timestep < 0.2  # explicit mass damping: alpha dt < 2


def test_every_scene_declares_its_membranes_in_mjcf():
    """The scenes use the MJCF route (msmtn: texts on flexcomps), not JSON records written by Python."""
    for scene in SCENES:
        spec = mujoco.MjSpec.from_file(str(scene))
        declared = [t.name for t in spec.texts if t.name.startswith(mjcf.DECLARATION_PREFIX)]
        assert declared, scene.parent.name
        assert not mjcf.spec_membranes(spec), scene.parent.name


def test_square_membrane_is_the_papers():
    """Unit square, 10 x 10 cells, t = 0.001, E = 80000, nu = 0.4, total mass 0.01, edges fixed, 0.1 N at the centre."""
    with Simulation(ROOT / "models" / "square_membrane" / "scene.xml", callback="python") as sim:
        rec = sim.membranes["square"].record
        vertex, force = sim.vertex_force("square")
    mat = rec.material
    assert (mat.young, mat.poisson, mat.thickness) == (80000.0, 0.4, 0.001)
    assert rec.mesh.n_triangles == 200 and np.isclose(np.abs(rec.mesh.areas()).sum(), 1.0)
    np.testing.assert_allclose(rec.masses.sum(), 0.01, rtol=1e-12)
    np.testing.assert_array_equal(rec.fixed, rec.mesh.boundary_vertices())
    assert np.allclose(rec.mesh.vertices[vertex], 0.0) and np.isclose(np.linalg.norm(force), 0.1)
    assert sim.model.opt.gravity.tolist() == [0.0, 0.0, 0.0]


def test_held_sheet_is_fixed_to_the_moving_body():
    """The sheet's fixed vertices are points of the slide-jointed carriage; lifting it carries them along."""
    model, membranes = loading.load(ROOT / "models" / "held_sheet" / "scene.xml")
    sheet = membranes["sheet"]
    assert sheet.record.parent == "carriage" and sheet.plan.parent_moves
    data = mujoco.MjData(model)
    data.qpos[model.joint("lift").qposadr[0]] = 0.05
    mujoco.mj_forward(model, data)
    fixed_world = sheet.positions(data)[sheet.record.fixed]
    np.testing.assert_allclose(fixed_world[:, 2], data.xpos[model.body("carriage").id, 2], atol=1e-12)


def test_soft_bubble_pressure_is_settable_while_running():
    """Raising the bubble's pressure between steps lifts its centre (the callback reads it every call)."""
    model, membranes = loading.load(ROOT / "models" / "soft_bubble" / "scene.xml")
    data = mujoco.MjData(model)
    bubble = membranes["bubble"]
    with MembraneForces(model, membranes):
        for p in (0.0, 100.0):
            bubble.pressure = p
            mujoco.mj_forward(model, data)
            if p == 0.0:
                rest = data.qacc[bubble.plan.dof[0, 2]]
    assert data.qacc[bubble.plan.dof[0, 2]] > rest + 1.0
