"""Tests for mjcf.py: membranes declared in MJCF, Python-built scenes saved and reloaded."""

import subprocess
import sys
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest

from msmtn_mj.damping import Damping
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import loading
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.python.callback import MembraneForces
from msmtn_mj.scene import mjcf
from msmtn_mj.scene.spec import add_membrane

#: MuJoCo computes grid points as spacing * (i - (count - 1) / 2), Mesh.grid with linspace: for spacing 0.1 they
#: differ by an ulp (1e-16 m), which a 200-step damped run carries to about 1e-13 of the motion.
_ULP_TRAJECTORY_RTOL = 1e-10
#: to_xml writes body positions and masses with 6 digits: without refresh the rest state is off by about 1e-6.
_SIX_DIGITS = 1e-7
#: Sums of about a hundred masses in another order: round-off.
_SUM_RTOL = 1e-12

ROOT = Path(__file__).resolve().parents[1]
MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
DECLARATION = "model=msmtn young=80000 poisson=0.4 thickness=0.001 density=10 fixed=boundary damping_mass=20"


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def declared_xml(*, count=9, spacing="0.125", declaration=DECLARATION, flexcomp_extra="", pins="<pin id='0'/>"):
    """A hinged frame holding a declared grid membrane, and a ball that falls on it."""
    return f"""
<mujoco>
  <option timestep="0.0004"/>
  <worldbody>
    <body name="frame" pos="0 0 0.5">
      <joint name="hinge" type="hinge" axis="1 0 0" damping="0.5"/>
      <geom type="box" size="0.6 0.05 0.02" pos="0 0.6 0" mass="0.5"/>
      <flexcomp name="sheet" type="grid" dim="2" count="{count} {count} 1" spacing="{spacing} {spacing} 1"
                radius="0.005" {flexcomp_extra}>
        {pins}
        <contact condim="1"/>
        <edge damping="1e-5"/>
      </flexcomp>
    </body>
    <body name="ball" pos="0.05 0.02 0.75">
      <freejoint/>
      <geom type="sphere" size="0.15" mass="0.02"/>
    </body>
  </worldbody>
  <custom>
    <text name="msmtn:sheet" data="{declaration}"/>
  </custom>
</mujoco>"""


def python_built(*, count=9):
    """The scene of :func:`declared_xml` built with add_membrane."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.0004
    frame = spec.worldbody.add_body(name="frame", pos=[0, 0, 0.5])
    frame.add_joint(name="hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1, 0, 0], damping=[0.5, 0, 0])
    frame.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.6, 0.05, 0.02], pos=[0, 0.6, 0], mass=0.5)
    mesh = Mesh.grid(1.0, 1.0, count - 1, count - 1)
    add_membrane(
        spec, mesh, MATERIAL, name="sheet", fixed=np.union1d(mesh.boundary_vertices(), [0]), parent="frame",
        contact=True, damping=Damping(mass=20.0, edge=1e-5), radius=0.005,
    )  # fmt: skip
    spec.flex("sheet").condim = 1
    ball = spec.worldbody.add_body(name="ball", pos=[0.05, 0.02, 0.75])
    ball.add_freejoint()
    ball.add_geom(size=[0.15, 0, 0], mass=0.02)
    return spec


def trajectory(model, membranes, steps=200):
    """``(steps, nq + nv)`` states of a run under the membrane forces."""
    data = mujoco.MjData(model)
    out = np.zeros((steps, model.nq + model.nv))
    with MembraneForces(model, membranes):
        for k in range(steps):
            mujoco.mj_step(model, data)
            out[k] = np.concatenate([data.qpos, data.qvel])
    return out


def test_declared_membrane_steps_bitwise_like_the_python_built_one():
    """Dyadic grid spacing: MuJoCo's points equal Mesh.grid's, both routes build the same model, bit for bit."""
    declared_model, declared = loading.load_string(declared_xml())
    spec = python_built()
    built_model = mjcf.compile_spec(spec)
    a = trajectory(declared_model, declared)
    b = trajectory(built_model, membranes_from_model(built_model))
    assert np.abs(a[-1, :7] - a[0, :7]).max() > 1e-3  # the frame turns and the ball falls: something happens
    np.testing.assert_array_equal(a, b)


def test_non_dyadic_spacing_agrees_to_round_off():
    """Spacing 0.1: MuJoCo's grid points and linspace differ by an ulp; the runs agree to 1e-10."""
    declared_model, declared = loading.load_string(declared_xml(count=11, spacing="0.1"))
    built_model = mjcf.compile_spec(python_built(count=11))
    a = trajectory(declared_model, declared)
    b = trajectory(built_model, membranes_from_model(built_model))
    np.testing.assert_allclose(a, b, rtol=0, atol=_ULP_TRAJECTORY_RTOL * np.abs(a).max())


def test_declaration_sets_the_layout():
    """Lumped masses, fixed vertices without bodies, pins on the parent, joints named, elasticity off."""
    model, membranes = loading.load_string(declared_xml())
    rec = membranes["sheet"].record
    mesh = Mesh.grid(1.0, 1.0, 8, 8)
    assert rec.parent == "frame" and rec.model == "msmtn" and rec.contact and rec.flex == "sheet"
    np.testing.assert_array_equal(rec.fixed, np.union1d(mesh.boundary_vertices(), [0]))
    assert model.nv == 1 + 6 + 3 * len(rec.free)
    assert rec.bodies[0] == f"sheet_{rec.free[0]}" and model.joint(f"sheet_{rec.free[0]}/z").id >= 0
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "sheet_1") < 0  # boundary: its body removed
    bodies = [model.body(b).id for b in rec.bodies]
    np.testing.assert_array_equal(model.body_mass[bodies], rec.masses[rec.free])
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, "msmtn:sheet") < 0  # replaced by the record
    data = mujoco.MjData(model)
    data.qpos[7:] = np.random.default_rng(0).normal(scale=0.01, size=model.nq - 7)
    mujoco.mj_forward(model, data)  # no callback: MuJoCo alone adds no membrane force
    np.testing.assert_array_equal(data.qfrc_passive[7:], 0.0)


@pytest.mark.parametrize("option", ["", "fixed_mass=true", "fixed_mass=1", "fixed_mass=false", "fixed_mass=0"])
def test_declared_fixed_vertices_mass_goes_to_the_frame(option):
    """The frame carries the fixed vertices: total mass = frame + ball + density t A, unless fixed_mass=false."""
    model, membranes = loading.load_string(declared_xml(declaration=f"{DECLARATION} {option}"))
    rec = membranes["sheet"].record
    mesh = Mesh.grid(1.0, 1.0, 8, 8)
    cell_share = MATERIAL.density * MATERIAL.thickness * 0.125**2 / 2 / 3  # a third of one grid triangle
    touching = np.zeros(mesh.n_vertices)
    np.add.at(touching, mesh.triangles, 1)
    missing = cell_share * touching[rec.fixed].sum()
    carried = not option.endswith(("false", "0"))
    want = 0.5 + 0.02 + MATERIAL.density * MATERIAL.thickness * 1.0 - (0.0 if carried else missing)
    np.testing.assert_allclose(model.body_mass.sum(), want, rtol=_SUM_RTOL)
    assert (rec.rim == "sheet/rim") == carried
    if carried:
        assert model.body_parentid[model.body("sheet/rim").id] == model.body("frame").id


def test_flexcomp_elasticity_supplies_the_material_and_is_switched_off():
    """young/poisson/thickness/damping come from <elasticity> when the text leaves them out; MuJoCo's is off."""
    extra = ""
    xml = declared_xml(declaration="model=fem density=10 fixed=boundary", flexcomp_extra=extra)
    xml = xml.replace(
        '<edge damping="1e-5"/>',
        '<edge damping="1e-5"/><elasticity young="50000" poisson="0.3" thickness="0.002" damping="0.001" '
        'elastic2d="stretch"/>',
    )
    model, membranes = loading.load_string(xml)
    rec = membranes["sheet"].record
    assert (rec.material.young, rec.material.poisson, rec.material.thickness) == (50000.0, 0.3, 0.002)
    assert rec.damping.strain == 0.001 and rec.damping.edge == 1e-5
    data = mujoco.MjData(model)
    data.qpos[7:] = np.random.default_rng(1).normal(scale=0.01, size=model.nq - 7)
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(data.qfrc_passive[7:], 0.0)


def test_model_override_switches_to_mujocos_membrane():
    """load(..., model="mujoco-flex") turns MuJoCo's StVK on; its forces match the fem model's."""
    flex_model, flex_membranes = loading.load_string(declared_xml(), model="mujoco-flex")
    fem_model, fem_membranes = loading.load_string(declared_xml(), model="fem")
    assert flex_membranes["sheet"].record.model == "mujoco-flex"
    qpos = np.random.default_rng(2).normal(scale=0.005, size=flex_model.nq)
    qpos[3:7] = [1, 0, 0, 0]
    forces = []
    for model, membranes in ((flex_model, flex_membranes), (fem_model, fem_membranes)):
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        with MembraneForces(model, membranes, guard=False):  # a random, wildly strained state: compare forces only
            mujoco.mj_forward(model, data)
        forces.append(data.qfrc_passive[7:].copy())
    assert np.abs(forces[0]).max() > 0.0
    np.testing.assert_allclose(forces[0], forces[1], rtol=0, atol=1e-9 * np.abs(forces[1]).max())


def test_to_xml_round_trip_steps_bitwise(tmp_path):
    """A Python-built spec saved with to_xml and loaded with loading.load runs the same trajectory, bit for bit.

    The rest of the scene uses numbers that 6 digits write exactly; the membrane's own numbers are restored
    from its JSON record (refresh). Without refresh the reloaded scene starts prestrained by about 1e-6.
    """
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.0003
    arm = spec.worldbody.add_body(name="arm", pos=[0.1, 0, 0.3], quat=[0.6, 0, 0.8, 0])
    arm.add_joint(name="h", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    arm.add_geom(size=[0.05, 0, 0], mass=0.3)
    ball = spec.worldbody.add_body(name="ball", pos=[0, 0, 0.6])
    ball.add_freejoint()
    ball.add_geom(size=[0.07, 0, 0], mass=0.02)
    mesh = Mesh.grid(0.7, 0.5, 7, 5)
    add_membrane(
        spec, mesh, Material(30000, 0.3, 0.001, 20), name="m", model="fem", fixed=mesh.boundary_vertices()[:5],
        parent="arm",
        pos=[0.01, 0.02, -0.1], quat=[0.8, 0.2, 0.1, 0.3], contact=True, damping=Damping(10.0, 1e-4, 1e-5),
        pressure=3.0,
    )  # fmt: skip
    original = mjcf.compile_spec(spec)
    path = tmp_path / "scene.xml"
    path.write_text(spec.to_xml())
    loaded, membranes = loading.load(path)
    assert membranes["m"].pressure == 3.0
    a = trajectory(original, membranes_from_model(original))
    b = trajectory(loaded, membranes)
    np.testing.assert_array_equal(a, b)
    plain = mjcf.compile_spec(mujoco.MjSpec.from_string(spec.to_xml()))
    c = trajectory(plain, membranes_from_model(plain))
    assert np.abs(c - a).max() > _SIX_DIGITS * np.abs(a).max()


def test_mesh_flexcomp_reads_the_asset_exactly():
    """soft_bubble's float32-exact OBJ gives the loader and Mesh.load the same vertices and triangles."""
    _, membranes = loading.load(ROOT / "models" / "soft_bubble" / "scene.xml")
    rec = membranes["bubble"].record
    mesh = Mesh.load(ROOT / "models" / "soft_bubble" / "assets" / "disk.obj")
    np.testing.assert_array_equal(rec.mesh.vertices, mesh.vertices)
    np.testing.assert_array_equal(rec.mesh.triangles, mesh.triangles)
    np.testing.assert_array_equal(rec.fixed, mesh.boundary_vertices())


def test_spurious_flex_warning_is_silenced_only_for_membranes():
    """MuJoCo's "no passive forces" warning is dropped for membrane flexes, kept for any other flex."""
    xml = declared_xml().replace('<edge damping="1e-5"/>', "")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loading.load_string(xml)
        spec = mujoco.MjSpec.from_string(xml.replace("msmtn:sheet", "other"))
        mjcf.prepare(spec)
    with pytest.warns(UserWarning, match="no equality constraints or passive forces"):
        mjcf.compile_spec(spec)


@pytest.mark.parametrize(
    ("declaration", "match"),
    [
        ("model=msmtn young=1 poisson=0.3 thickness=0.001 density=1 colour=red", "unknown field 'colour'"),
        ("young=1 poisson=0.3 thickness=0.001", "exactly one of density"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 mass=2", "exactly one of density"),
        ("young=1 poisson=0.3 density=1", "thickness"),
        ("poisson=0.3 thickness=0.001 density=1", "young"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 fixed=0,edge", "'edge'"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 fixed=999", "out of range"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 pos=1,2", "pos"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 model=rubber", "unknown membrane model"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 young=2", "twice"),
        ("young = 1", "key=value"),
        ("young=1 poisson=0.3 thickness=0.001 density=1 fixed=boundary fixed_mass=yes", "fixed_mass= takes true"),
    ],
)
def test_bad_declarations_name_the_text(declaration, match):
    """Every malformed declaration raises ValueError naming the custom text and the problem."""
    with pytest.raises(ValueError, match="msmtn:sheet") as info:
        loading.load_string(declared_xml(declaration=declaration))
    assert info.match(match)


def test_declarations_the_layout_cannot_take():
    """No such flex, an edge equality constraint, every vertex fixed, the rim's name taken: each refused, saying why."""
    with pytest.raises(ValueError, match="no flex 'sheet'"):
        loading.load_string(declared_xml().replace('name="sheet"', 'name="cloth"'))
    with pytest.raises(ValueError, match="equality"):
        loading.load_string(declared_xml().replace('<edge damping="1e-5"/>', '<edge equality="true"/>'))
    with pytest.raises(ValueError, match="every point is pinned"):
        loading.load_string(declared_xml(pins="<pin gridrange='0 0 8 8'/>"))
    with pytest.raises(ValueError, match="a body 'sheet/rim' already exists"):
        loading.load_string(declared_xml().replace('<body name="ball"', '<body name="sheet/rim"/><body name="ball"'))


def test_declared_membrane_relaxes_like_the_python_one_on_a_moving_parent():
    """Pinned points belong to the flexcomp's parent: the membrane frame follows the hinged frame."""
    model, membranes = loading.load_string(declared_xml())
    data = mujoco.MjData(model)
    data.qpos[0] = 0.3  # turn the frame
    mujoco.mj_forward(model, data)
    sheet = membranes["sheet"]
    np.testing.assert_allclose(sheet.displacements(data), 0.0, atol=1e-12)
    origin, rot = sheet.frame(data)
    np.testing.assert_allclose(rot[:, 1], [0, np.cos(0.3), np.sin(0.3)], atol=1e-12)


def test_prepared_declaration_saves_and_reloads_bitwise(tmp_path):
    """A declared scene, prepared and written with to_xml, reloads (as a record now) to the same run."""
    source = tmp_path / "declared.xml"
    source.write_text(declared_xml(count=11, spacing="0.1"))
    spec, records = mjcf.load_spec(source)
    assert records["sheet"].bodies[0].startswith("sheet_")  # the flexcomp's names are kept and recorded
    saved = tmp_path / "saved.xml"
    saved.write_text(spec.to_xml())
    assert "msmtn:sheet" not in saved.read_text()
    first = mjcf.compile_spec(spec)
    again, membranes = loading.load(saved)
    np.testing.assert_array_equal(
        trajectory(first, membranes_from_model(first), steps=100), trajectory(again, membranes, steps=100)
    )


def test_load_takes_a_path_a_string_a_spec_and_a_model(tmp_path):
    """load() of the same scene as a file, an MJCF string, an MjSpec and its compiled MjModel: the same membranes."""
    xml = declared_xml()
    path = tmp_path / "scene.xml"
    path.write_text(xml)
    spec = mujoco.MjSpec.from_string(xml)
    compiled, _ = loading.load(path)
    models = [loading.load(source)[0] for source in (path, str(path), xml, spec, compiled)]
    for m in models:
        assert m.nq == compiled.nq and np.array_equal(m.body_mass, compiled.body_mass)
        assert list(loading.load(m)[1]) == ["sheet"]
    with pytest.raises(ValueError, match="cannot switch the membranes of a compiled MjModel"):
        loading.load(compiled, model="fem")
    with pytest.raises(TypeError, match="source must be a path"):
        loading.load(3)
    assert [mjcf.describe(s) for s in (path, xml, spec, compiled)] == [str(path), "<MJCF string>", "<MjSpec>",
                                                                       "<MjModel>"]  # fmt: skip


def test_simulation_takes_a_spec_and_a_string():
    """Simulation runs a scene given as an MjSpec or an MJCF string as it runs the file (same trajectory)."""
    from msmtn_mj.runtime.simulation import Simulation

    runs = []
    for source in (declared_xml(), mujoco.MjSpec.from_string(declared_xml())):
        with Simulation(source, callback="python") as sim:
            sim.step(20)
            runs.append(sim.data.qpos.copy())
            assert sim.path in ("<MJCF string>", "<MjSpec>")
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize(
    ("text", "right"),
    [("msmnt:sheet", "msmtn:sheet"), ("MSMTN:sheet", "msmtn:sheet"), ("msmtn-sheet", "msmtn:sheet"),
     ("msmn:sheet", "msmtn:sheet")],
)  # fmt: skip
def test_misspelt_declaration_prefix_names_the_right_spelling(text, right):
    """A text one or two edits from ``msmtn:`` is refused with the right spelling, not run without the membrane."""
    xml = declared_xml().replace('name="msmtn:sheet"', f'name="{text}"')
    with pytest.raises(ValueError, match=f"custom text '{text}' looks like a misspelt.*write '{right}'"):
        loading.load_string(xml)


def test_texts_far_from_the_prefix_are_left_alone():
    """Other custom texts (``note:...``, ``mesh:...``) are not taken for declarations: the scene loads."""
    xml = declared_xml().replace("<custom>", '<custom><text name="note:sheet" data="x"/><text name="mesh:a" data="y"/>')
    _, membranes = loading.load_string(xml)
    assert list(membranes) == ["sheet"]


def _area(mesh: Mesh) -> float:
    return float(np.abs(mesh.areas()).sum())


@pytest.mark.parametrize("quat", ["2 0 0 0", "1 1 0 0", "0 0 0 2", "0.5 0 0 0.5"])
def test_non_unit_flexcomp_quat_is_normalised(quat):
    """A non-unit flexcomp quat places the points as its unit quat does (as MuJoCo treats a body's quat).

    The 8 x 8-cell grid of spacing 0.125 is a unit square: area 1.0, and the vertices (a pinned one included)
    equal those of the flexcomp given the normalised quat.
    """
    q = np.array(quat.split(), dtype=float)
    unit = " ".join(repr(float(v)) for v in q / np.linalg.norm(q))
    extra = 'pos="0.1 -0.2 0.05" quat="{}"'
    _, given = loading.load_string(declared_xml(flexcomp_extra=extra.format(quat)))
    _, normal = loading.load_string(declared_xml(flexcomp_extra=extra.format(unit)))
    assert _area(given["sheet"].mesh) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(given["sheet"].mesh.vertices, normal["sheet"].mesh.vertices, atol=1e-12)
    np.testing.assert_allclose(given["sheet"].record.masses, normal["sheet"].record.masses, rtol=1e-12)


def test_singular_flexcomp_quat_is_refused():
    """A non-unit quat whose map collapses the points (``0 0.7071 0 0``: w = 0, |u|^2 = 1/2) is refused."""
    with pytest.raises(ValueError, match="flexcomp 'sheet': quat .* singular.*give a unit quat"):
        loading.load_string(declared_xml(flexcomp_extra='quat="0 0.7071067811865476 0 0"'))


@pytest.mark.parametrize(("name", "content", "match"), [
    ("README.md", "# a readme\n", "is not an MJCF/XML scene"),
    ("scene.txt", "<mujoco/>", r"only from files named \*.xml; rename it to 'scene.xml'"),
    ("scene.XML", "<mujoco/>", "rename it to 'scene.xml'"),
])  # fmt: skip
def test_a_file_that_is_not_an_mjcf_scene_says_so(tmp_path, name, content, match):
    """A non-.xml file is refused with what it is, not MuJoCo's 'could not find decoder for resource'."""
    (tmp_path / name).write_text(content)
    with pytest.raises(ValueError, match=match):
        loading.load(tmp_path / name)


def test_declared_patch_too_light_for_mujoco_names_the_flexcomp_radius():
    """A declared 1 cm, 20 x 20 patch of 0.2 mm rubber: the membrane and the flexcomp's radius= that compiles."""
    import re

    patch = """<mujoco><worldbody><body name="finger">
      <flexcomp name="pad" type="grid" dim="2" count="21 21 1" spacing="0.0005 0.0005 1" radius="{r}"/>
    </body></worldbody><custom><text name="msmtn:pad"
      data="young=1e6 poisson=0.45 thickness=0.0002 density=1000 fixed=boundary"/></custom></mujoco>"""
    with pytest.raises(ValueError, match="custom text 'msmtn:pad': membrane 'pad': vertex body") as info:
        loading.load_string(patch.format(r="0.00002"))
    radius = re.search(r"pass the flexcomp's radius=(\S+) or more", str(info.value)).group(1)
    _, membranes = loading.load_string(patch.format(r=radius))
    assert membranes["pad"].mesh.n_vertices == 441


def _soup_xml(*, welded: bool) -> str:
    """A 2 x 2-cell unit square as a direct flexcomp: each point once, or every triangle with its own points."""
    points = np.array([[x, y, 0.0] for x in (0.0, 0.5, 1.0) for y in (0.0, 0.5, 1.0)])
    triangles = []
    for i in range(2):
        for j in range(2):
            a, b, c, d = 3 * i + j, 3 * (i + 1) + j, 3 * (i + 1) + j + 1, 3 * i + j + 1
            triangles += [(a, b, c), (a, c, d)]
    triangles = np.array(triangles)
    if not welded:
        points, triangles = points[triangles.ravel()], np.arange(triangles.size).reshape(-1, 3)
    return f"""<mujoco><worldbody><body name="frame">
      <flexcomp name="soup" type="direct" dim="2" radius="0.01" point="{" ".join(map(str, points.ravel()))}"
                element="{" ".join(map(str, triangles.ravel()))}"/>
    </body></worldbody><custom><text name="msmtn:soup"
      data="young=1e4 poisson=0.3 thickness=0.001 density=1000 fixed=boundary"/></custom></mujoco>"""


def test_triangle_soup_is_reported_as_such():
    """Unwelded duplicate points are named a triangle soup with the fix, not 'every vertex is fixed'."""
    with pytest.raises(ValueError, match="flex .soup. is a triangle soup: 15 of its 24 points .* 8 unconnected") as e:
        loading.load_string(_soup_xml(welded=False))
    assert "every vertex is fixed" not in str(e.value)
    _, membranes = loading.load_string(_soup_xml(welded=True))
    assert membranes["soup"].mesh.n_vertices == 9


_ARENA_SCRIPT = """
import resource, sys
import mujoco, msmtn_mj
from msmtn_mj.scene import mjcf
from msmtn_mj.runtime import loading
resource.setrlimit(resource.RLIMIT_AS, (900 << 20, resource.RLIM_INFINITY))  # MuJoCo's guess here: about 1 GB
spec = mujoco.MjSpec()
mesh = msmtn_mj.Mesh.grid(1.0, 1.0, 40, 40)
msmtn_mj.add_membrane(spec, mesh, msmtn_mj.Material(1e5, 0.3, 0.001, 1000.0), name="big",
                      fixed=mesh.boundary_vertices())
if sys.argv[1] == "guess":  # MuJoCo's own guess: a legacy size given leaves it to MuJoCo (scene/arena.py)
    spec.memory, spec.nconmax = -1, 100
if sys.argv[1] == "set":
    spec.memory = 64 << 20
try:
    loading.load(spec)
    print("loaded")
except ValueError as exc:
    print(exc)
"""


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the address-space limit is Linux's")
def test_arena_too_large_to_allocate_suggests_spec_memory():
    """MuJoCo's arena guess failing to allocate ("Could not allocate memory") is explained with spec.memory.

    ``add_membrane`` sizes the arena of such a scene itself ("sized"); MuJoCo guesses where the user gave a legacy
    size (``nconmax`` here) and left ``memory`` unset.
    """
    runs = {
        how: subprocess.run([sys.executable, "-c", _ARENA_SCRIPT, how], capture_output=True, text=True, timeout=300)
        for how in ("guess", "set", "sized")
    }
    assert runs["sized"].stdout.strip() == "loaded", runs["sized"]
    assert "could not allocate mjData's arena" in runs["guess"].stdout, runs["guess"]
    assert "spec.memory = 2**29" in runs["guess"].stdout and "1521 of them membrane vertices" in runs["guess"].stdout
    assert runs["set"].stdout.strip() == "loaded", runs["set"]
