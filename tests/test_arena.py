"""Tests for scene/arena.py: a large membrane compiles with the user's own ``spec.compile()`` and steps."""

import mujoco
import numpy as np
import pytest

import msmtn_mj as mm
from msmtn_mj.scene import arena

MATERIAL = mm.Material(1e5, 0.3, 1e-3, 100.0)

pytestmark = pytest.mark.filterwarnings("ignore:flex 'm' is not rigid")


def _spec(cells, **spec_options):
    spec = mujoco.MjSpec()
    for key, value in spec_options.items():
        setattr(spec, key, value)
    mesh = mm.Mesh.grid(1.0, 1.0, cells, cells)
    mm.add_membrane(spec, mesh, MATERIAL, name="m", fixed=mesh.boundary_vertices(), contact=True)
    return spec, mesh


def test_a_small_scene_keeps_mujoco_s_guess():
    """A scene of a few hundred bodies keeps spec.memory at -1: MuJoCo's guess is small there."""
    spec, _ = _spec(10)
    assert spec.memory == -1


def test_a_large_membrane_gets_an_arena_of_two_bytes_per_body_pair_and_steps_in_it():
    """3,482 bodies: MuJoCo's guess would be 4.7 GB per MjData; the step needs 2 bytes per body pair (23 MB)."""
    spec, mesh = _spec(60)
    model = spec.compile()  # the user's own compile
    nbody = model.nbody
    assert nbody == (61 - 2) ** 2 + 1
    assert abs(spec.memory - (2 * nbody**2 + 256 * 2**20)) <= 2 * (2 * nbody + 1)  # the spec's count: +-1 body
    data = mujoco.MjData(model)
    assert spec.memory <= data.narena < spec.memory + 2**20  # MuJoCo adds its own few kB
    membranes = mm.membranes_from_model(model)
    with mm.install(model, membranes, implicit=True, check_timestep=False) as forces:
        for _ in range(3):
            mujoco.mj_step(model, data)
        forces.check(data)
    assert 2 * nbody**2 <= data.maxuse_arena < data.narena
    assert np.isfinite(data.qpos).all()


def test_a_second_membrane_grows_the_arena_this_module_set():
    """A membrane added later grows the size add_membrane set for the first one."""
    spec, mesh = _spec(40)
    first = spec.memory
    mm.add_membrane(spec, mesh, MATERIAL, name="n", fixed=mesh.boundary_vertices(), pos=(0, 0, 1))
    assert spec.memory == arena.arena_bytes(len(spec.bodies) + 1) > first


@pytest.mark.parametrize(
    "setting", [{"memory": 64 * 2**20}, {"njmax": 5000}, {"nstack": 10**6}, {"nconmax": 10**5}], ids=str
)
def test_a_size_the_user_set_is_kept(setting):
    """spec.memory, njmax, nstack or nconmax set by the user: left as set (each enters MuJoCo's own sizing)."""
    spec, _ = _spec(40, **setting)
    for key, value in setting.items():
        assert getattr(spec, key) == value
    if "memory" not in setting:
        assert spec.memory == -1  # MuJoCo refuses memory beside njmax or nstack


def test_a_size_changed_by_the_user_after_a_membrane_is_kept():
    """The user's spec.memory set after the first membrane stays when a second one is added."""
    spec, mesh = _spec(40)
    spec.memory = 512 * 2**20
    mm.add_membrane(spec, mesh, MATERIAL, name="n", fixed=mesh.boundary_vertices(), pos=(0, 0, 1))
    assert spec.memory == 512 * 2**20


@pytest.mark.slow
def test_a_fifty_thousand_triangle_membrane_compiles_with_spec_compile():
    """The issue's case: 49,928 triangles failed with "Could not allocate memory", even with contact off."""
    mesh = mm.Mesh.grid(1.0, 1.0, 158, 158)
    assert mesh.n_triangles > 49_000
    spec = mujoco.MjSpec()
    mm.add_membrane(spec, mesh, MATERIAL, name="m", fixed=mesh.boundary_vertices())
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data)
    assert spec.memory <= data.narena < spec.memory + 2**20
    assert data.narena < 2 * 2**30  # MuJoCo's guess would be about 400 bytes per body pair: 240 GB


def test_a_membrane_declared_in_mjcf_gets_the_arena_too():
    """A flexcomp declared with an msmtn: text (no add_membrane) and loaded by mm.load: the same sizing."""
    xml = """<mujoco><worldbody><flexcomp name="sq" type="grid" count="41 41 1" spacing="0.025 0.025 0.025" dim="2"
      radius="0.001"><pin id="0 40 1640 1680"/></flexcomp></worldbody>
      <custom><text name="msmtn:sq" data="young=100000 poisson=0.3 thickness=0.001 density=100"/></custom></mujoco>"""
    model, _ = mm.load(xml)
    data = mujoco.MjData(model)
    assert data.narena < 2**30  # MuJoCo's guess would be about 400 bytes per body pair: 1 GB here
    assert data.narena >= arena.arena_bytes(model.nbody) - 2 * (2 * model.nbody + 1)
