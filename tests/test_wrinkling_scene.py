"""A wrinkling membrane in a MuJoCo scene.

The tension field through the spec, the MJCF declaration, both callbacks and the run summary, and its wrinkled
region on the handle.
"""

import mujoco
import numpy as np
import pytest

from msmtn_mj import (
    Material,
    Mesh,
    Simulation,
    add_membrane,
    compile_spec,
    install_native,
    membranes_from_model,
)
from msmtn_mj.elastic import tension_field
from msmtn_mj.elastic.fem import StVKFem
from msmtn_mj.runtime.native import kernels as nk

SQUARE = """<mujoco>
  <option timestep="0.0004" gravity="0 0 0"/>
  <worldbody>
    <flexcomp name="sq" type="grid" dim="2" count="9 9 1" spacing="0.125 0.125 1" radius="0.005"/>
  </worldbody>
  <custom><text name="msmtn:sq" data="model=msmtn young=80000 poisson=0.4 thickness=0.001 density=10
    fixed=0 damping_mass=30 {extra}"/></custom>
</mujoco>"""


def _squeezed(model, data, membrane):
    """Place the sheet squeezed to 0.9 in x and stretched to 1.05 in y about vertex 0 (the fixed one).

    Uniform Green strain (-0.095, 0.051, 0): below the natural width of a strip pulled in y (nu = 0.4), so every
    triangle is wrinkled.
    """
    plan = membrane.plan
    x0 = membrane.mesh.vertices[0]
    x = x0 + (membrane.mesh.vertices - x0) * [0.9, 1.05, 1.0]
    data.qpos[model.jnt_qposadr[plan.joint]] = (x - membrane.mesh.vertices)[plan.free]
    mujoco.mj_forward(model, data)
    return x


def test_the_spec_route_keeps_the_tension_field_and_the_native_kernel_uses_it(tmp_path):
    """add_membrane -> compile -> membranes_from_model: the record's material wrinkles, native kind GREEN_TF."""
    spec = mujoco.MjSpec()
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    add_membrane(
        spec, mesh, Material(8e4, 0.4, 1e-3, 10.0, tension_field=True), name="w", fixed=mesh.boundary_vertices()
    )
    m = compile_spec(spec)
    mem = membranes_from_model(m)["w"]
    assert mem.record.material.tension_field
    with install_native(m, {"w": mem}) as installed:
        assert installed.bindings[0].kind == nk.KIND_GREEN_TF


@pytest.mark.parametrize("callback", ["python", "native"])
def test_a_squeezed_declared_sheet_wrinkles_and_the_handle_shows_where(tmp_path, callback):
    """A sheet squeezed in x, pulled in y: every triangle wrinkled, no compressive stress, relaxed StVK forces.

    The callback's forces are StVKFem's with the same material (an independent model of the relaxation).
    """
    path = tmp_path / "scene.xml"
    path.write_text(SQUARE.format(extra="tension_field=1"))
    with Simulation(path, callback=callback) as sim:
        m, d = sim.model, sim.data
        mem = sim.membranes["sq"]
        x = _squeezed(m, d, mem)
        state = mem.tension_state(d)
        assert np.all(state == tension_field.WRINKLED)
        s = mem.stress(d)
        principal_min = 0.5 * (s[:, 0] + s[:, 1]) - np.hypot(0.5 * (s[:, 0] - s[:, 1]), s[:, 2])
        assert principal_min.min() > -1e-9 * np.abs(s).max()
        assert sim.row()["wrinkled:sq"] == mem.mesh.n_triangles
        ref = StVKFem(mem.mesh, mem.record.material).forces(x)
        free = mem.plan.free
        got = d.qfrc_passive[mem.plan.dof].reshape(-1, 3)
        assert np.abs(got - ref[free]).max() <= 1e-9 * np.abs(ref[free]).max()


def test_without_the_flag_the_handle_shows_where_it_would_wrinkle_and_bad_flags_are_named(tmp_path):
    """Without tension_field the handle still shows the compressed region; bad values and models are named."""
    path = tmp_path / "scene.xml"
    path.write_text(SQUARE.format(extra=""))
    with Simulation(path) as sim:
        mem = sim.membranes["sq"]
        _squeezed(sim.model, sim.data, mem)
        assert np.all(mem.tension_state(sim.data) == tension_field.WRINKLED)  # compressed: it would wrinkle
        assert "wrinkled:sq" not in sim.row()
    path.write_text(SQUARE.format(extra="tension_field=maybe"))
    with pytest.raises(ValueError, match="tension_field= takes true, false, 1 or 0"):
        Simulation(path).__enter__()
    path.write_text(SQUARE.format(extra="tension_field=1").replace("model=msmtn ", "model=msmtn-classic "))
    with pytest.raises(ValueError, match="'msmtn-classic' cannot honour tension_field"):
        Simulation(path).__enter__()
