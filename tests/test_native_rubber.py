"""Tests for runtime/native/hyperelastic.py: the native ``fem-rubber`` kernel (``KIND_RUBBER``), tangent, callback."""

import mujoco
import numpy as np
import pytest

from msmtn_mj import rubber
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime import native
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.native import hyperelastic as nh
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import tangent as nt
from msmtn_mj.runtime.native.model import NativeModel
from msmtn_mj.runtime.python.callback import MembraneForces as python_install
from msmtn_mj.scene.spec import add_membrane

#: Native against the numpy reference: the kernel forms C = A^T G A from the Gram matrix, the reference from F; both
#: are float64 sums of a few dozen terms, so they agree to a few ulps of the largest force (1e-9 is the issue's bar).
_REF_RTOL = 1e-9
#: Central differences of the native forces with step 1e-6 of the mesh size: truncation ~1e-12, round-off
#: ~eps / 1e-6 ~ 1e-10 of the tangent's scale.
_FD_STEP, _FD_RTOL = 1e-6, 1e-6
#: qfrc_passive of the native callback against the Python callback: the same forces mapped through xpos/xmat.
_MAP_RTOL = 1e-12

LAWS = {
    "neo-hookean": rubber.NeoHookean(0.4),
    "mooney-rivlin": rubber.MooneyRivlin(0.3, 0.05),
    "gent": rubber.Gent(0.4, 97.2),  # jm of natural rubber (Gent 1996)
    "ogden": rubber.Ogden((0.618, 0.00118, -0.00981), (1.3, 5.0, -2.0)),  # Ogden (1972), Treloar's rubber, MPa
}


def assert_close(actual, expected, rtol):
    """``actual`` equals ``expected`` to ``rtol`` of the largest ``|expected|``."""
    actual, expected = np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape
    scale = float(np.abs(expected).max(initial=0.0))
    err = float(np.abs(actual - expected).max(initial=0.0))
    assert err <= rtol * scale, f"max error {err:.3g} = {err / scale:.3g} relative, above {rtol:g}"


def _deformed(mesh, stretch, noise, seed=0):
    """``(n, 3)`` positions: the rest mesh stretched by ``stretch`` (x, y), lifted into 3D and jittered."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([mesh.vertices[:, :2] * stretch, np.zeros(mesh.n_vertices)])
    x[:, 2] = 0.3 * (x[:, 0] ** 2 - x[:, 1] ** 2)
    return x + noise * rng.standard_normal(x.shape)


def _dense_tangent(nat, x, clamp=False):
    """``(3n, 3n)`` native tangent of ``nat`` at ``x``, assembled densely through a full ``pos`` map."""
    n3 = 3 * nat.n_vertices
    dof = (3 * nat.triangles.T[:, :, None] + np.arange(3)).reshape(-1, 9)  # (m, 9)
    pos = (dof[:, :, None] * n3 + dof[:, None, :]).astype(np.int64)
    values = np.zeros(n3 * n3)
    nt.add_rubber_tangent(np.ascontiguousarray(x), nat.triangles, nat.constants, pos, values, clamp)
    return values.reshape(n3, n3)


@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize(("stretch", "noise"), [(1.0, 0.0), (1.7, 0.04), (2.5, 0.0), (3.0, 0.1), (5.0, 0.0)])
def test_kernel_matches_the_reference(law, stretch, noise):
    """Energy and forces of the native kernel equal HyperelasticFem's on deformed meshes (equal stretches too)."""
    mesh = Mesh.disk(1.0, 0.3)
    hf = HyperelasticFem(mesh, Material.rubber(LAWS[law], thickness=0.01))
    nat = NativeModel.from_hyperelastic(hf)
    assert nat.kind == nk.KIND_RUBBER
    x = _deformed(mesh, stretch, noise, seed=3)
    if not np.isfinite(hf.energy(x)):  # Gent at 5x: past its chain limit (I1 - 3 > jm) in both
        assert law == "gent" and nat.energy(x) == np.inf and np.isnan(nat.forces(x)).any()
        return
    assert_close(nat.forces(x), hf.forces(x), _REF_RTOL)
    if stretch == 1.0 and noise == 0.0:  # the warped rest state is not stress-free: energy > 0
        assert nat.energy(x) > 0.0
    assert abs(nat.energy(x) - hf.energy(x)) <= _REF_RTOL * abs(hf.energy(x))


def test_kernel_at_rest_has_no_force():
    """At the flat rest state the forces vanish and the energy is zero for every law."""
    mesh = Mesh.disk(1.0, 0.3)
    x = np.column_stack([mesh.vertices[:, :2], np.zeros(mesh.n_vertices)])
    for law in LAWS.values():
        nat = NativeModel.from_hyperelastic(HyperelasticFem(mesh, Material.rubber(law)))
        assert np.abs(nat.forces(x)).max() < 1e-14 and abs(nat.energy(x)) < 1e-14


def test_outside_the_law_gives_inf_energy_and_nan_forces():
    """A collapsed sheet (det C = 0), or Gent past its chain limit, gets energy inf and NaN forces, as the reference."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    x = np.zeros((mesh.n_vertices, 3))  # every vertex at one point
    hf = HyperelasticFem(mesh, Material.rubber(LAWS["neo-hookean"]))
    nat = NativeModel.from_hyperelastic(hf)
    assert nat.energy(x) == hf.energy(x) == np.inf and np.isnan(nat.forces(x)).all() and np.isnan(hf.forces(x)).all()
    gent = NativeModel.from_hyperelastic(HyperelasticFem(mesh, Material.rubber(rubber.Gent(1.0, 2.0))))
    far = np.column_stack([mesh.vertices[:, :2] * 3.0, np.zeros(mesh.n_vertices)])  # I1 - 3 = 16.1 > jm
    assert gent.energy(far) == np.inf and np.isnan(gent.forces(far)).all()


@pytest.mark.parametrize("law", list(LAWS))
def test_tangent_matches_the_reference_and_finite_differences(law):
    """The native tangent equals HyperelasticFem.tangent and the central differences of the native forces."""
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    hf = HyperelasticFem(mesh, Material.rubber(LAWS[law], thickness=0.01))
    nat = NativeModel.from_hyperelastic(hf)
    x = _deformed(mesh, 1.8, 0.05, seed=5)
    k = _dense_tangent(nat, x)
    assert_close(k, hf.tangent(x).toarray(), _REF_RTOL)
    fd = np.zeros_like(k)
    h = _FD_STEP
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp.flat[i] += h
        xm.flat[i] -= h
        fd[:, i] = -(nat.forces(xp) - nat.forces(xm)).ravel() / (2.0 * h)
    assert_close(k, fd, _FD_RTOL)
    assert_close(k, k.T, 1e-12)


def test_clamped_tangent_is_positive_semidefinite_in_compression():
    """The tangent of a compressed, crumpled sheet is indefinite; without compressive geometric stress it is not."""
    mesh = Mesh.grid(1.0, 1.0, 3, 3)
    nat = NativeModel.from_hyperelastic(HyperelasticFem(mesh, Material.rubber(LAWS["mooney-rivlin"])))
    x = _deformed(mesh, 0.8, 0.03, seed=2)
    exact, clamped = np.linalg.eigvalsh(_dense_tangent(nat, x)), np.linalg.eigvalsh(_dense_tangent(nat, x, True))
    scale = np.abs(exact).max()
    assert exact.min() < -1e-6 * scale and clamped.min() > -1e-12 * scale


def test_law_row_refuses_what_it_cannot_pack():
    """A law type without a native kernel, or an Ogden law of more than three terms, is refused by name."""
    with pytest.raises(ValueError, match="at most 3 terms"):
        nh.law_row(rubber.Ogden((1.0, 1.0, 1.0, 1.0), (1.0, 2.0, 3.0, 4.0)))

    class Odd(rubber.Law):
        shear_modulus = 1.0

    with pytest.raises(ValueError, match="Odd has no native kernel"):
        nh.law_row(Odd())
    with pytest.raises(ValueError, match="HyperelasticFem"):
        NativeModel.from_hyperelastic(object())


def test_law_round_trips_through_a_dictionary():
    """law_from_dict(law_to_dict(law)) is the law (scene metadata)."""
    for law in LAWS.values():
        assert rubber.law_from_dict(rubber.law_to_dict(law)) == law
    with pytest.raises(ValueError, match="unknown type"):
        rubber.law_from_dict({"type": "Yeoh", "c1": 1.0})


@pytest.mark.filterwarnings("ignore::msmtn_mj.runtime.stability.UnstableTimestepWarning")
@pytest.mark.parametrize("law", ["mooney-rivlin", "ogden"])
def test_callback_adds_the_python_callbacks_forces(law):
    """A rotated ``fem-rubber`` membrane with pressure and damping: native qfrc_passive is the Python callback's."""
    mat = Material.rubber(LAWS[law], thickness=1e-3, density=1000.0)
    spec = mujoco.MjSpec()
    quat = [np.cos(0.3), np.sin(0.3) * 0.6, 0.0, np.sin(0.3) * 0.8]
    add_membrane(spec, Mesh.grid(1.0, 1.0, 4, 4), mat, name="m0", model="fem-rubber", fixed=[0, 4, 20, 24],
                 pos=[0.2, 0.1, -0.3], quat=quat, pressure=3e-4, damping=2.0)  # fmt: skip
    model = spec.compile()
    membranes = membranes_from_model(model)
    assert membranes["m0"].record.material.law == LAWS[law]  # through the scene metadata
    state = model.qpos0 + 0.03 * np.random.default_rng(3).standard_normal(model.nq)
    expected = mujoco.MjData(model)
    expected.qpos[:] = state
    with python_install(model, membranes, check_timestep=False):
        mujoco.mj_forward(model, expected)
    data = mujoco.MjData(model)
    data.qpos[:] = state
    with native.install_native(model, membranes) as installed:
        mujoco.mj_forward(model, data)
    assert [b.kind for b in installed.bindings] == [nk.KIND_RUBBER]
    assert_close(data.qfrc_passive, expected.qfrc_passive, _MAP_RTOL)


# --- the implicit step ------------------------------------------------------------------------------------------

#: Silicone-like rubber (shear modulus 70 kPa), 1 mm thick.
SILICONE = Material.rubber(rubber.MooneyRivlin(3e4, 5e3), thickness=1e-3, density=1100.0)
#: Both steps minimise the same incremental potential to their gradient tolerance (1e-11 relative here), so
#: their effective forces agree to a small multiple of it over the condition of the Newton matrix.
_STEP_RTOL = 1e-6
#: The drum at rest after 1 s of damped ringing against solve_static: the remaining transient.
_SETTLED_RTOL = 1e-5


def test_native_implicit_step_reaches_the_python_reference_minimiser():
    """From a jittered, moving state the native and the Python backward-Euler steps give equal effective forces."""
    from msmtn_mj.damping import StrainKinematics
    from msmtn_mj.runtime.native.implicit import NativeImplicitStep
    from msmtn_mj.runtime.python.implicit import ImplicitStep
    from msmtn_mj.scene.spec import lumped_masses

    mesh = Mesh.grid(0.1, 0.1, 6, 6)
    free = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices())
    masses = lumped_masses(mesh, SILICONE)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, SILICONE.thickness, SILICONE.D)
    hf = HyperelasticFem(mesh, SILICONE)
    step = NativeImplicitStep(NativeModel.from_hyperelastic(hf), kin, masses, free, vertices=mesh.vertices,
                              alpha=20.0, rtol=1e-11, max_newton=60)  # fmt: skip
    ref = ImplicitStep(hf, masses, free, alpha=20.0)
    rng = np.random.default_rng(2)
    x = np.column_stack([mesh.vertices[:, :2], np.zeros(mesh.n_vertices)])
    x[free] += 3e-3 * rng.standard_normal((len(free), 3))
    v = np.zeros_like(x)
    v[free] = 0.5 * rng.standard_normal((len(free), 3))
    for h in (2e-3, 2e-2):
        step.reset()
        ref.reset()
        assert_close(step.effective_forces(x, v, h), ref.effective_forces(x, v, h), _STEP_RTOL)
    assert step.stats["failed_factorisations"] == 0


@pytest.mark.filterwarnings("ignore::msmtn_mj.runtime.stability.UnstableTimestepWarning")
def test_rubber_drum_pressed_by_a_finger_at_2ms_settles_on_the_static_solution():
    """A silicone drum pressed on its centre, native implicit at 2 ms (3.5x the Euler limit), settles on the statics.

    0.5 N on the centre of a clamped disk, radius 50 mm: the centre deflection is a third of the radius.
    """
    from msmtn_mj import Damping, solve_static
    from msmtn_mj.runtime.stability import stable_timestep

    mesh = Mesh.disk(0.05, 0.01)
    fixed = mesh.boundary_vertices()
    assert 0.002 > 3.0 * stable_timestep(mesh, SILICONE, model="fem-rubber", fixed=fixed).dt_limit
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, SILICONE, name="drum", model="fem-rubber", fixed=fixed, damping=Damping(mass=30.0))
    model = spec.compile()
    data = mujoco.MjData(model)
    membranes = membranes_from_model(model)
    plan = membranes["drum"].plan
    data.xfrc_applied[plan.body[list(plan.free).index(0)], 2] = 0.5  # vertex 0 is the disk's centre
    loads = np.zeros((mesh.n_vertices, 3))
    loads[0, 2] = 0.5
    u = solve_static(mesh, SILICONE, fixed=fixed, loads=loads, model="fem-rubber")
    assert u[0, 2] > 0.3 * 0.05
    with native.install_native(model, membranes, implicit=True) as installed:
        for _ in range(500):
            mujoco.mj_step(model, data)
        stats = installed.implicit_stats()
    assert_close(membranes["drum"].displacements(data), u, _SETTLED_RTOL)
    assert stats["steps"] == 500 and stats["failed_factorisations"] == 0


@pytest.mark.filterwarnings("ignore::msmtn_mj.runtime.stability.UnstableTimestepWarning")
def test_the_guard_lets_rubber_stretch_to_its_finite_strain_limit_and_names_the_offence_beyond():
    """A free rubber sheet at 2.5x its size runs on; at 3x the native guard refuses a "stretched triangle" at t = 0.

    The small-strain models stop at 2x; 3x is the limit of the finite-strain kinds (``msmtn``, ``fem-rubber``).
    """
    from msmtn_mj.runtime.divergence import DivergenceError

    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    for factor, refused in ((2.5, False), (3.0, True)):
        spec = mujoco.MjSpec()
        spec.option.timestep = 1e-5
        add_membrane(spec, mesh, SILICONE, name="m", model="fem-rubber", fixed=())
        model = spec.compile()
        membranes = membranes_from_model(model)
        data = mujoco.MjData(model)
        plan = membranes["m"].plan
        qadr = model.jnt_qposadr[plan.joint]
        x = np.column_stack([mesh.vertices[:, :2], np.zeros(mesh.n_vertices)])
        data.qpos[qadr] = (factor - 1.0) * x[plan.free]
        if refused:
            with pytest.raises(DivergenceError) as caught:
                with native.install_native(model, membranes):
                    mujoco.mj_step(model, data)
            assert caught.value.reason == "stretched triangle" and caught.value.time == 0.0
        else:
            with native.install_native(model, membranes) as installed:
                for _ in range(5):
                    mujoco.mj_step(model, data)
                assert installed.failure() is None
