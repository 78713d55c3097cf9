"""Tests for runtime/policy.py: both guards (Python and native) give one verdict and one element for a state."""

import mujoco
import numpy as np
import pytest

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import native, policy
from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene.spec import add_membrane

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
BACKENDS = ["python", "native"]
#: The vertex the issue's report named wrongly (the Python guard said 12 for a NaN put into 24).
VERTEX = 24
#: Gravity, m/s^2 (MuJoCo's default).
G = 9.81

pytestmark = pytest.mark.filterwarnings("ignore:flex 'm' is not rigid")


def _sheet(*, size=1.0, cells=6, timestep=2e-4, material=MATERIAL, model="msmtn"):
    """A free square sheet (no vertex held) under gravity."""
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    mesh = Mesh.grid(size, size, cells, cells)
    add_membrane(spec, mesh, material, name="m", model=model)
    compiled = spec.compile()
    return compiled, membranes_from_model(compiled), mesh


def _place(model, data, membrane, x):
    """Set every (free) vertex to membrane-frame positions ``x (n, 3)``."""
    free = membrane.plan.free
    data.qpos[model.jnt_qposadr[membrane.plan.joint[:, 0]][:, None] + np.arange(3)] = (
        x[free] - membrane.mesh.vertices[free]
    )


def _verdict(backend, model, membranes, data) -> DivergenceError | None:
    """The guard's verdict on ``data``'s state: one ``mj_forward`` inside the backend's context."""
    try:
        if backend == "native":
            with native.install_native(model, membranes, check_timestep=False):
                mujoco.mj_forward(model, data)
        else:
            with MembraneForces(model, membranes, check_timestep=False):
                mujoco.mj_forward(model, data)
    except DivergenceError as err:
        return err
    return None


def test_the_limits_are_the_policy_s_in_both_guards():
    """One set of limits: the native guard and the Python guard read the policy's constants."""
    from msmtn_mj.runtime import divergence
    from msmtn_mj.runtime.native import guard

    assert divergence.EXPLODED_DIAMETERS == guard.EXPLODE_DIAMETERS == policy.EXPLODED_DIAMETERS
    assert divergence.COLLAPSED_AREA_RATIO == policy.COLLAPSED_AREA_RATIO
    assert guard.MAX_EDGE_STRETCH == policy.max_edge_stretch(True)
    assert guard.MAX_EDGE_STRETCH_SMALL_STRAIN == policy.max_edge_stretch(False)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_free_sheet_falling_a_thousand_diameters_is_not_an_explosion(backend):
    """A free 5 cm sheet falls 1,000 of its diameters (70 m): a rigid drift, no DivergenceError in either path."""
    compiled, membranes, mesh = _sheet(size=0.05, cells=3, timestep=5e-4, material=Material(1e4, 0.3, 1e-3, 100.0))
    data = mujoco.MjData(compiled)
    diameter = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    depth = 1000.0 * diameter
    context = native.install_native if backend == "native" else MembraneForces
    with context(compiled, membranes) as forces:
        while 0.5 * G * data.time**2 < depth:
            mujoco.mj_step(compiled, data)
        forces.check(data)
    fallen = -membranes["m"].displacements(data)[:, 2].mean()
    assert fallen == pytest.approx(0.5 * G * data.time**2, rel=0.02) and fallen >= 0.99 * depth


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_vertex_deformed_eleven_diameters_explodes_at_that_vertex(backend):
    """Vertex 24 moved 11 diameters off a resting sheet: "exploded position" at vertex 24 in both paths."""
    compiled, membranes, mesh = _sheet()
    data = mujoco.MjData(compiled)
    x = mesh.vertices.copy()
    diameter = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    x[VERTEX, 0] += 11.0 * diameter * mesh.n_vertices / (mesh.n_vertices - 1)  # 11 D off the moved centroid
    _place(compiled, data, membranes["m"], x)
    err = _verdict(backend, compiled, membranes, data)
    assert err is not None and err.reason == "exploded position" and err.vertex == VERTEX


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_vertex_deformed_nine_diameters_is_no_explosion(backend):
    """The same vertex 9 diameters off is within the policy's 10: not an explosion (a stretched triangle)."""
    compiled, membranes, mesh = _sheet()
    data = mujoco.MjData(compiled)
    x = mesh.vertices.copy()
    diameter = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    x[VERTEX, 0] += 9.0 * diameter * mesh.n_vertices / (mesh.n_vertices - 1)
    _place(compiled, data, membranes["m"], x)
    err = _verdict(backend, compiled, membranes, data)
    assert err is not None and err.reason == "stretched triangle"
    assert VERTEX in mesh.triangles[err.element]


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_nan_in_vertex_24_is_named_vertex_24(backend):
    """A NaN put into vertex 24's position: "non-finite position" at vertex 24 in both paths."""
    compiled, membranes, mesh = _sheet()
    data = mujoco.MjData(compiled)
    x = mesh.vertices.copy()
    x[VERTEX, 1] = np.nan
    _place(compiled, data, membranes["m"], x)
    err = _verdict(backend, compiled, membranes, data)
    assert err is not None and err.reason == "non-finite position" and err.vertex == VERTEX


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("model", "limit"), [("msmtn", 3.0), ("msmtn-classic", 2.0)])
def test_a_stretch_past_the_model_s_limit_is_the_same_triangle_in_both_paths(backend, model, limit):
    """A sheet stretched to 1.07 x the model's limit (3.2 for msmtn): "stretched triangle", the most stretched one."""
    compiled, membranes, mesh = _sheet(model=model)
    data = mujoco.MjData(compiled)
    rng = np.random.default_rng(5)
    x = 1.07 * limit * mesh.vertices + 1e-3 * rng.standard_normal(mesh.vertices.shape)
    _place(compiled, data, membranes["m"], x)
    err = _verdict(backend, compiled, membranes, data)
    corners = x[mesh.triangles]
    rest = mesh.vertices[mesh.triangles]
    stretch = [
        np.linalg.norm(corners[:, (i + 1) % 3] - corners[:, i], axis=1)
        / np.linalg.norm(rest[:, (i + 1) % 3] - rest[:, i], axis=1)
        for i in range(3)
    ]
    most = int(np.argmax(np.max(stretch, axis=0)))  # independent: per-edge lengths
    assert err is not None and err.reason == "stretched triangle" and err.element == most


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_stretch_within_the_limit_passes(backend):
    """2.9 x (under msmtn's 3): no verdict in either path."""
    compiled, membranes, mesh = _sheet()
    data = mujoco.MjData(compiled)
    _place(compiled, data, membranes["m"], 2.9 * mesh.vertices)
    assert _verdict(backend, compiled, membranes, data) is None
