"""Tests for prestress.py: pre-tension through the rest shape, in every model, solve_static, scenes and MJCF."""

import contextlib

import mujoco
import numpy as np
import pytest
from helpers import assert_close, fd_jacobian

from msmtn_mj import prestress
from msmtn_mj.elastic import registry
from msmtn_mj.elastic.fem import StVKFem
from msmtn_mj.elastic.forces import SPRING_MODELS
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.prestress import Prestress, TriangleRest
from msmtn_mj.runtime import native
from msmtn_mj.runtime.loading import load_string
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.scene.mjcf import compile_spec
from msmtn_mj.scene.spec import add_membrane
from msmtn_mj.statics import solve_static
from msmtn_mj.truth import square_frequency, tensioned_disk_deflection

pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py

MATERIAL = Material(1e5, 0.3, 1e-3, 1000.0)
ORTHOTROPIC = Material.orthotropic(2e5, 5e4, 3e4, 0.25, 0.4, thickness=1e-3, density=1000.0)
#: A general pre-stress (Pa): unequal normal stresses and a shear, strains of a few 1e-3.
SIGMA = (300.0, 150.0, 40.0)
#: The models' stress at the given state: the per-triangle inversion stops at prestress.STRESS_RTOL, the round-off
#: of spring forces k (l - L) at these strains; the reactions sum a few of them.
_STRESS_RTOL = 1e-8
#: The CST stress from positions: E = (F^T F - I) / 2 at strains of 3e-3 loses about three digits to cancellation.
_CST_RTOL = 1e-10
#: Native kernels against the Python models: round-off of the same formulas in another order.
_NATIVE_RTOL = 1e-10
#: The small-deflection closed form on a 600-triangle disk: mesh error O(h^2) and the load's own stretching
#: (E t (w/R)^2 / T about 1e-3) are well below it.
_DRUM_RTOL = 0.02
ALL_MODELS = tuple(registry.BUILTIN_MODELS)


def boundary_reactions(mesh: Mesh, sigma) -> np.ndarray:
    """``(n, 3)`` membrane forces on the vertices of a uniformly stressed flat mesh, from its boundary alone.

    Each boundary edge of length ``L`` and outward normal ``n`` pulls its two ends inwards by ``t sigma n L / 2``
    (the traction of the constant stress, lumped); interior vertices feel nothing.
    """
    s = prestress.Prestress.stress(sigma).tensor
    out = np.zeros((mesh.n_vertices, 3))
    for a, b in mesh.boundary_edges():  # oriented as in their triangle: counter-clockwise, interior on the left
        d = mesh.vertices[b, :2] - mesh.vertices[a, :2]
        normal_length = np.array([d[1], -d[0]])  # outward normal times the edge length
        pull = -0.5 * MATERIAL.thickness * s @ normal_length
        out[a, :2] += pull
        out[b, :2] += pull
    return out


def square() -> Mesh:
    """A 1 x 0.8 grid of 6 x 5 cells (congruent triangles)."""
    return Mesh.grid(1.0, 0.8, 6, 5)


def disk() -> Mesh:
    """An unstructured disk of radius 0.5 (unequal triangles)."""
    return Mesh.disk(0.5, 0.12)


@pytest.mark.parametrize("model", ALL_MODELS)
@pytest.mark.parametrize("make_mesh", [square, disk])
def test_every_model_carries_the_prestress_at_the_given_state(model, make_mesh):
    """At the given vertices the membrane pulls on its boundary with sigma t per length and is balanced inside."""
    mesh = make_mesh()
    elastic = prestress.build_model(model, mesh, MATERIAL, Prestress.stress(SIGMA))
    assert_close(elastic.forces(mesh.vertices), boundary_reactions(mesh, SIGMA), _STRESS_RTOL, model)


@pytest.mark.parametrize("model", ["msmtn", "fem"])
def test_stvk_stress_from_positions_is_the_prestress(model):
    """The Cauchy stress F S F^T / det F of every triangle, from rest and given corners (CST formula), is sigma."""
    mesh = disk()
    elastic = prestress.build_model(model, mesh, MATERIAL, Prestress.stress(SIGMA))
    rest = elastic.mesh.vertices[mesh.triangles][:, :, :2]
    given = mesh.vertices[mesh.triangles][:, :, :2]
    dm = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]], axis=2)
    ds = np.stack([given[:, 1] - given[:, 0], given[:, 2] - given[:, 0]], axis=2)
    F = ds @ np.linalg.inv(dm)
    E = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(2))
    S = np.einsum("ij,mj->mi", MATERIAL.D, np.stack([E[:, 0, 0], E[:, 1, 1], 2 * E[:, 0, 1]], axis=1))
    S = np.stack([np.stack([S[:, 0], S[:, 2]], -1), np.stack([S[:, 2], S[:, 1]], -1)], -2)
    cauchy = F @ S @ np.swapaxes(F, 1, 2) / np.linalg.det(F)[:, None, None]
    want = np.broadcast_to(Prestress.stress(SIGMA).tensor, cauchy.shape)
    assert_close(cauchy, want, _CST_RTOL, model)
    assert np.abs(rest).max() < np.abs(given).max()  # shrunk


@pytest.mark.parametrize("model", ["fem", "msmtn", "vangelder"])
def test_per_direction_prestress_pulls_each_side_by_its_own_tension(model):
    """Uniaxial-ish (sxx, syy) on a square: the right side is pulled by sxx t H, the top by syy t W, no shear."""
    mesh = Mesh.grid(1.0, 0.8, 6, 4)
    sxx, syy = 500.0, 80.0
    f = prestress.build_model(model, mesh, MATERIAL, Prestress.stress((sxx, syy))).forces(mesh.vertices)
    right = np.isclose(mesh.vertices[:, 0], 0.5)
    top = np.isclose(mesh.vertices[:, 1], 0.4)
    t = MATERIAL.thickness
    # the corner vertices carry half of each adjacent edge: the side's sum minus half the corner's other share
    fx_right = f[right & ~top & ~np.isclose(mesh.vertices[:, 1], -0.4), 0].sum()
    inner_height = 0.8 - 2 * 0.8 / 4 / 2  # the side without the halves of its two end edges at the corners
    assert_close(fx_right, -sxx * t * inner_height, _STRESS_RTOL, "x pull")
    fy_top = f[top & ~right & ~np.isclose(mesh.vertices[:, 0], -0.5), 1].sum()
    assert_close(fy_top, -syy * t * (1.0 - 2 * 1.0 / 6 / 2), _STRESS_RTOL, "y pull")
    assert abs(f[right, 1].sum()) < 1e-9 * sxx * t  # no shear on the side


def test_orthotropic_prestress_follows_the_material_frame():
    """With an orthotropic D the rest shape still gives the Cauchy stress asked (StVK and the inverted spring law)."""
    mesh = disk()
    for model in ("fem", "msmtn-classic"):
        elastic = prestress.build_model(model, mesh, ORTHOTROPIC, Prestress.stress(SIGMA))
        assert_close(elastic.forces(mesh.vertices), boundary_reactions(mesh, SIGMA), _STRESS_RTOL, model)


def test_prestretch_of_an_isotropic_stvk_membrane_gives_its_closed_form_stress():
    """Stretch lam from rest: E = (lam^2 - 1) / 2, Cauchy = 2PK = E_mod E / (1 - nu) (isotropic StVK)."""
    lam = 1.004
    mesh = square()
    e = 0.5 * (lam**2 - 1.0)
    s = MATERIAL.young * e / (1.0 - MATERIAL.poisson)
    elastic = prestress.build_model("fem", mesh, MATERIAL, Prestress.stretch(lam))
    assert_close(elastic.forces(mesh.vertices), boundary_reactions(mesh, (s, s, 0.0)), 1e-12, "prestretch")


def test_rest_shape_per_triangle_is_a_conservative_model():
    """TriangleRest's forces are minus its energy gradient, its tangent minus their Jacobian (finite differences)."""
    mesh = Mesh.disk(0.5, 0.3)  # unequal triangles: a rest shape of its own for each
    elastic = prestress.build_model("msmtn-classic", mesh, MATERIAL, Prestress.stress(SIGMA))
    assert isinstance(elastic, TriangleRest)
    x = mesh.vertices + 0.01 * np.random.default_rng(0).standard_normal(mesh.vertices.shape)
    grad = fd_jacobian(lambda y: np.array([elastic.energy(y)]), x, h=1e-7)[0]
    assert_close(elastic.forces(x).ravel(), -grad, 1e-6, "forces")
    jac = fd_jacobian(elastic.forces, x, h=1e-7)
    assert_close(elastic.tangent(x).toarray(), -jac, 1e-5, "tangent")


@pytest.mark.parametrize("model", ["fem", "msmtn", "vangelder", "fem-neohookean"])
def test_pressurised_drum_matches_the_tensioned_membrane_closed_form(model):
    """solve_static under a small pressure: w(r) = p (R^2 - r^2) / (4 T) with T = sigma t, at every vertex."""
    mesh = Mesh.disk(1.0, 0.1)
    sigma, p = 1e3, 0.012
    tension = sigma * MATERIAL.thickness
    u = solve_static(mesh, MATERIAL, fixed=mesh.boundary_vertices(), pressure=p, model=model, prestress=sigma)
    r = np.linalg.norm(mesh.vertices[:, :2], axis=1)
    assert_close(u[:, 2], tensioned_disk_deflection(r, radius=1.0, tension=tension, load=p), _DRUM_RTOL, model)


@pytest.mark.parametrize("model", ["fem-linear", "msmtn-linear", "lloyd"])
def test_the_given_state_is_a_static_equilibrium(model):
    """No load: solve_static leaves the pre-tensioned membrane where it was given."""
    mesh = disk()
    u = solve_static(mesh, MATERIAL, fixed=mesh.boundary_vertices(), model=model, prestress=SIGMA)
    assert np.abs(u).max() < 1e-9 * np.abs(mesh.vertices).max()


@pytest.mark.parametrize(
    "value, error, words",
    [
        (-10.0, ValueError, "tension"),
        (float("nan"), ValueError, "finite"),
        ((1.0, 2.0, 3.0, 4.0), ValueError, "shape"),
        (np.ones((2, 2)), ValueError, "shape"),
        ((100.0, -10.0), ValueError, "pre-compressed"),
        ((100.0, 100.0, 150.0), ValueError, "principal"),
        ("lots", TypeError, "number"),
        (True, TypeError, "number"),
        ({"stretch": 0.99}, ValueError, "stretch"),
        ({"strain": 0.01}, ValueError, "dict"),
    ],
)
def test_bad_prestress_is_refused_by_name(value, error, words):
    """Negative, NaN, misshapen, compressive or non-numeric pre-stress: an error naming the argument."""
    mesh = square()
    with pytest.raises(error, match="prestress") as info:
        solve_static(mesh, MATERIAL, fixed=mesh.boundary_vertices(), prestress=value)
    assert words in str(info.value)
    spec = mujoco.MjSpec()
    with pytest.raises(error, match="prestress"):
        add_membrane(spec, mesh, MATERIAL, name="m", fixed=[0], prestress=value)
    assert len(spec.bodies) == 1  # untouched: the world only


def test_curved_meshes_and_model_instances_are_refused():
    """A curved membrane cannot hold a uniform in-plane tension; a model instance has its own rest shape."""
    mesh = square()
    bent = Mesh(mesh.vertices + np.c_[0 * mesh.vertices[:, :2], 0.1 * mesh.vertices[:, 0] ** 2], mesh.triangles)
    with pytest.raises(ValueError, match="flat"):
        solve_static(bent, MATERIAL, fixed=bent.boundary_vertices(), prestress=100.0)
    with pytest.raises(ValueError, match="model name"):
        solve_static(mesh, MATERIAL, fixed=[0], model=StVKFem(mesh, MATERIAL), prestress=100.0)


def test_zero_prestress_is_none():
    """prestress=0 builds the unstressed model on the given mesh: nothing to carry."""
    assert Prestress.coerce(0.0) is None and Prestress.coerce((0.0, 0.0, 0.0)) is None
    mesh = square()
    elastic = prestress.build_model("fem", mesh, MATERIAL, Prestress.coerce(0.0))
    assert elastic.mesh is mesh


def _scene(model, fixed, mesh=None, **extra):
    """``(mesh, spec)``: the square pre-stressed by SIGMA as membrane ``m``, ``fixed`` held by the world."""
    mesh = square() if mesh is None else mesh
    spec = mujoco.MjSpec()
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=fixed, prestress=SIGMA, **extra)
    return mesh, spec


@pytest.mark.parametrize("model", SPRING_MODELS + ("fem", "mujoco-flex"))
def test_scene_membranes_carry_the_prestress_at_qpos0(model):
    """Compiled, at qpos0 the free vertices feel the boundary pull (two corners held), MuJoCo's flex too."""
    mesh, spec = _scene(model, fixed=[0, 6])
    m = compile_spec(spec)
    membranes = membranes_from_model(m)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    qfrc = d.qfrc_passive if model == "mujoco-flex" else membranes["m"].qfrc(m, d)
    want = boundary_reactions(mesh, SIGMA)[membranes["m"].record.free]
    assert_close(qfrc.reshape(-1, 3), want, _STRESS_RTOL, model)


@pytest.mark.parametrize("model", SPRING_MODELS)
def test_native_callback_forces_equal_the_python_ones(model):
    """The native kernels of the pre-tensioned rest shape add the Python forces; boundary held, they vanish."""
    for fixed in ([0, 6], square().boundary_vertices()):
        mesh, spec = _scene(model, fixed=fixed)
        m = compile_spec(spec)
        membranes = membranes_from_model(m)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        bare = d.qfrc_passive.copy()
        python = membranes["m"].qfrc(m, d)
        with native.install_native(m, membranes, steps=2):
            mujoco.mj_forward(m, d)
            mujoco.mj_forward(m, d)
        scale = MATERIAL.thickness * max(SIGMA) * 0.2  # the pull on one boundary vertex
        assert np.abs(d.qfrc_passive - bare - python).max() <= _NATIVE_RTOL * scale
        if len(fixed) > 2:  # every boundary vertex held: the given state is an equilibrium
            assert np.abs(d.qfrc_passive - bare).max() <= _STRESS_RTOL * scale


def test_a_plain_compile_of_a_prestressed_mujoco_flex_is_refused():
    """spec.compile() leaves MuJoCo's flex unstressed at the given state: the handles refuse that model."""
    _, spec = _scene("mujoco-flex", fixed=[0])
    with pytest.raises(ValueError, match="compile_spec"):
        membranes_from_model(spec.compile())


def test_prestress_survives_the_xml_round_trip():
    """A spec written with to_xml and loaded again keeps the record's pre-stress and its forces."""
    mesh, spec = _scene("msmtn", fixed=[0, 6])
    m0 = compile_spec(spec)
    model, membranes = load_string(spec.to_xml())
    assert membranes["m"].record.prestress == Prestress.stress(SIGMA)
    d0, d = mujoco.MjData(m0), mujoco.MjData(model)
    mujoco.mj_forward(m0, d0)
    mujoco.mj_forward(model, d)
    assert_close(membranes["m"].qfrc(model, d), membranes_from_model(m0)["m"].qfrc(m0, d0), 1e-12, "round trip")


DRUM_XML = """
<mujoco>
  <worldbody>
    <flexcomp name="drum" type="grid" dim="2" count="7 7 1" spacing="0.125 0.125 1" radius="0.005">
      <edge damping="0"/>
    </flexcomp>
  </worldbody>
  <custom>
    <text name="msmtn:drum" data="model={model} young=100000 poisson=0.3 thickness=0.001 density=1000 {extra}"/>
  </custom>
</mujoco>"""


@pytest.mark.parametrize("model", ["msmtn", "vangelder", "mujoco-flex"])
def test_the_mjcf_declaration_sets_the_prestress(model):
    """``prestress=SXX,SYY,SXY`` on a declared flexcomp: recorded, and the free boundary vertices feel it."""
    extra = "fixed=0 prestress=" + ",".join(str(v) for v in SIGMA)
    m, membranes = load_string(DRUM_XML.format(model=model, extra=extra))
    rec = membranes["drum"].record
    assert rec.prestress == Prestress.stress(SIGMA)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    qfrc = d.qfrc_passive if model == "mujoco-flex" else membranes["drum"].qfrc(m, d)
    assert_close(qfrc.reshape(-1, 3), boundary_reactions(rec.mesh, SIGMA)[rec.free], _STRESS_RTOL, model)


def test_the_mjcf_declaration_takes_a_prestretch_and_refuses_both():
    """``prestretch=L`` is the stretch from rest; prestress= and prestretch= together, or a bad value, are refused."""
    _, membranes = load_string(DRUM_XML.format(model="fem", extra="fixed=boundary prestretch=1.002"))
    assert membranes["drum"].record.prestress == Prestress.stretch(1.002)
    with pytest.raises(ValueError, match="not both"):
        load_string(DRUM_XML.format(model="fem", extra="prestress=10 prestretch=1.01"))
    with pytest.raises(ValueError, match="msmtn:drum.*prestress"):
        load_string(DRUM_XML.format(model="fem", extra="prestress=-10"))


def test_a_membrane_in_the_xz_plane_takes_its_prestress_along_x_and_z():
    """The material frame of the xz plane is x, z: the square turned into it is pulled as the flat one, turned."""
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # y -> z, z -> -y
    flat = square()
    upright = flat.transformed(rotation=turn)
    for model in ("fem", "vangelder"):
        f = prestress.build_model(model, upright, MATERIAL, Prestress.stress(SIGMA)).forces(upright.vertices)
        assert_close(f, boundary_reactions(flat, SIGMA) @ turn.T, _STRESS_RTOL, model)


def test_the_per_triangle_inversion_is_remembered():
    """Building the same pre-stressed spring model again reuses the inversion and gives the same forces."""
    mesh = disk()
    first = prestress.build_model("lloyd", mesh, MATERIAL, Prestress.stress(SIGMA)).forces(mesh.vertices)
    remembered = len(prestress._CACHE)
    copy = Mesh(mesh.vertices.copy(), mesh.triangles)  # another object with the same numbers
    again = prestress.build_model("lloyd", copy, MATERIAL, Prestress.stress(SIGMA))
    assert len(prestress._CACHE) == remembered  # no new inversion
    assert np.array_equal(again.forces(mesh.vertices), first)


#: The fundamental frequency on a 16 x 16 grid with lumped masses: its discretisation error is about 0.15 %.
_FREQUENCY_RTOL = 0.01


@pytest.mark.parametrize("model", ["msmtn", "mujoco-flex"])
def test_a_pretensioned_square_drum_rings_at_its_closed_form_frequency(model):
    """Released from its first mode's shape, the centre crosses zero at f = (c / 2L) sqrt(2), c = sqrt(T / rho t)."""
    mesh = Mesh.grid(1.0, 1.0, 16, 16)
    sigma = 1e3
    spec = mujoco.MjSpec()
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.timestep = 5e-4
    add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=mesh.boundary_vertices(), prestress=sigma)
    m = compile_spec(spec)
    membranes = membranes_from_model(m)
    d = mujoco.MjData(m)
    free = mesh.vertices[membranes["m"].record.free]
    d.qpos[2::3] = 1e-3 * np.cos(np.pi * free[:, 0]) * np.cos(np.pi * free[:, 1])
    centre = 3 * int(np.argmin(np.linalg.norm(free[:, :2], axis=1))) + 2
    z = np.zeros(6000)
    with native.install_native(m, membranes) if model != "mujoco-flex" else contextlib.nullcontext():
        for i in range(len(z)):
            mujoco.mj_step(m, d)
            z[i] = d.qpos[centre]
    t = (np.arange(len(z)) + 1) * m.opt.timestep
    k = np.flatnonzero(np.sign(z[1:]) != np.sign(z[:-1]))
    crossings = t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])
    measured = 0.5 / np.mean(np.diff(crossings))
    want = square_frequency(side=1.0, tension=sigma * MATERIAL.thickness, areal_density=MATERIAL.areal_density)
    assert len(crossings) >= 4  # two periods
    assert measured == pytest.approx(want, rel=_FREQUENCY_RTOL)
