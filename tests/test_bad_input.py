"""Bad input at every public boundary raises ValueError or TypeError naming the problem, changing nothing.

The user's data stays as it was: arrays are compared, an MjSpec through ``to_xml`` before and after.
"""

import math

import mujoco
import numpy as np
import pytest

from msmtn_mj.damping import Damping
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.divergence import DivergenceGuard
from msmtn_mj.scene.spec import add_membrane
from msmtn_mj.statics import solve_static

MATERIAL = Material(1e4, 0.3, 1e-3, 1000.0)
MESH = Mesh.grid(1.0, 1.0, 2, 2)  # 9 vertices, 8 triangles
SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
TWO = np.array([[0, 1, 2], [1, 3, 2]])
BAD = (ValueError, TypeError)
#: A refusal computes a count, no mesh: far below a second even on a loaded 2-core machine.
_REFUSAL_SECONDS = 0.5


def _sliver(angle_deg):
    """One isosceles triangle whose two base angles are ``angle_deg``."""
    return [[0.0, 0.0], [1.0, 0.0], [0.5, 0.5 * math.tan(math.radians(angle_deg))]], [[0, 1, 2]]


# --- Mesh -----------------------------------------------------------------------------------------------------

_MESH_CASES = {
    "collinear": (([[0, 0], [1, 0], [2, 0]], [[0, 1, 2]]), "degenerate"),
    "coincident corners": (([[0, 0], [1, 0], [1, 0]], [[0, 1, 2]]), "degenerate"),
    "sliver below the limit": (_sliver(0.05), "MIN_ANGLE_LIMIT_DEG"),
    "nan vertex": ((np.where(np.arange(12).reshape(4, 3) == 4, np.nan, SQUARE), TWO), "finite"),
    "inf vertex": ((np.where(np.arange(12).reshape(4, 3) == 4, np.inf, SQUARE), TWO), "finite"),
    "non-manifold edge": (
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], [[0, 1, 2], [1, 0, 3], [0, 1, 4]]),
        "non-manifold",
    ),
    "index out of range": ((SQUARE, [[0, 1, 2], [1, 4, 2]]), r"out of range.*triangles\[1, 1\] = 4"),
    "negative index": ((SQUARE, [[0, 1, 2], [1, -1, 2]]), "out of range"),
    "non-integer index": ((SQUARE, [[0, 1, 2], [1, 3.5, 2]]), "integer"),
    "bool indices": ((SQUARE, TWO.astype(bool)), "integer"),
    "triangles shape": ((SQUARE, [[0, 1, 2, 3]]), "shape"),
    "vertices shape": ((np.zeros((4, 4)), TWO), "shape"),
    "vertices not numbers": (("abcd", TWO), "real numeric"),
    "repeated corner": ((SQUARE, [[0, 1, 1], [1, 3, 2]]), "repeated vertex"),
    "unused vertex": ((np.vstack([SQUARE, [5, 5, 5]]), TWO), "unused"),
    "duplicate triangle": ((SQUARE, [[0, 1, 2], [1, 3, 2], [2, 0, 1]]), "duplicate"),
    "inconsistent orientation": ((SQUARE, [[0, 1, 2], [1, 2, 3]]), "orientation"),
    "empty": ((SQUARE, np.zeros((0, 3), dtype=int)), "empty"),
    "overflowing coordinates": ((1e160 * SQUARE, TWO), "too large"),
    "overflowing areas": ((1e100 * SQUARE, TWO), "too large"),
    "underflowing areas": ((1e-100 * SQUARE, TWO), "too small"),
}


@pytest.mark.parametrize("case", list(_MESH_CASES))
def test_mesh_rejects(case):
    """Every invalid mesh raises, naming what is wrong."""
    (vertices, triangles), match = _MESH_CASES[case]
    with pytest.raises(BAD, match=match):
        Mesh(vertices, triangles)


def test_mesh_accepts_a_sliver_just_above_the_limit_and_leaves_input_alone():
    """The limit is the documented one; the caller's arrays are not modified or aliased."""
    v, t = _sliver(0.2)
    v, t = np.array(v), np.array(t)
    mesh = Mesh(v, t)
    assert mesh.min_angles()[0] == pytest.approx(0.2)
    assert mesh.vertices is not v and not mesh.vertices.flags.writeable and v.flags.writeable


@pytest.mark.parametrize(
    "kwargs, match",
    [({"nx": 0}, "nx"), ({"width": -1.0}, "width"), ({"height": math.nan}, "height"), ({"diagonal": "x"}, "diagonal")],
)
def test_grid_rejects(kwargs, match):
    """Grid arguments out of range raise, naming the argument."""
    args = {"width": 1.0, "height": 1.0, "nx": 2, "ny": 2} | kwargs
    with pytest.raises(BAD, match=match):
        Mesh.grid(**args)


@pytest.mark.parametrize(
    "make",
    [lambda: Mesh.disk(1.0, 1e-5), lambda: Mesh.disk(1.0, 1e-320), lambda: Mesh.grid(1.0, 1.0, 10**5, 10**5),
     lambda: Mesh.polygon([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], 1e-5)],
    ids=["disk", "disk, ratio overflows", "grid", "polygon"],
)  # fmt: skip
def test_generators_refuse_a_mesh_too_large_before_allocating(make):
    """A generator asked for billions of vertices refuses at once, naming the limit and the count."""
    import time

    start = time.perf_counter()
    with pytest.raises(ValueError, match="MAX_GENERATED_VERTICES") as info:
        make()
    assert time.perf_counter() - start < _REFUSAL_SECONDS  # nothing was allocated or meshed
    assert "would need" in str(info.value)


def test_grid_rejects_fractional_cell_counts():
    """A fractional cell count is an error, not a truncation."""
    with pytest.raises(BAD, match="nx"):
        Mesh.grid(1.0, 1.0, 2.5, 2)


def test_grid_names_a_non_numeric_cell_count():
    """The message names the argument."""
    with pytest.raises(BAD, match="nx"):
        Mesh.grid(1.0, 1.0, "a", 2)


# --- Material -------------------------------------------------------------------------------------------------


def test_material_refuses_magnitudes_outside_the_computable_range():
    """young=1e300 is refused naming the parameter; so is any magnitude or product outside MATERIAL_RANGE.

    SI values of real membranes (graphene, a gel) pass.
    """
    for kwargs, name in [
        ({"young": 1e300, "poisson": 0.3}, "young"), ({"young": 1e5, "poisson": 0.3, "thickness": 1e-40}, "thickness"),
        ({"young": 1e5, "poisson": 0.3, "density": 1e31}, "density"),
        ({"young": 1e20, "poisson": 0.3, "thickness": 1e20}, "D \\* thickness"),
    ]:  # fmt: skip
        with pytest.raises(BAD, match=f"{name}.* = .* is outside \\[1e-30, 1e\\+30\\]"):
            Material(**kwargs)
    with pytest.raises(BAD, match="e1 = 1e\\+300 is outside"):
        Material.orthotropic(1e300, 1e5, 1e5, 0.3)
    Material(340.0 / 3.4e-10, 0.17, 3.4e-10, 2200.0)  # graphene
    Material(1e3, 0.49, 1e-3, 1000.0)  # a gel


@pytest.mark.parametrize(
    "args, match",
    [
        ((1.0, 0.5), "poisson"),
        ((1.0, -1.0), "poisson"),
        ((1.0, 0.6), "poisson"),
        ((1.0, -1.5), "poisson"),
        ((1.0, math.nan), "poisson"),
        ((0.0, 0.3), "young"),
        ((-1.0, 0.3), "young"),
        ((math.nan, 0.3), "young"),
        ((math.inf, 0.3), "young"),
        ((1.0, 0.3, 0.0), "thickness"),
        ((1.0, 0.3, -1e-3), "thickness"),
        ((1.0, 0.3, math.inf), "thickness"),
        ((1.0, 0.3, 1e-3, 0.0), "density"),
        ((1.0, 0.3, 1e-3, -5.0), "density"),
    ],
)
def test_material_rejects(args, match):
    """Poisson ratio at or outside (-1, 0.5) and non-positive or non-finite moduli, thickness, density."""
    with pytest.raises(BAD, match=match):
        Material(*args)


@pytest.mark.parametrize(
    "D, match",
    [
        (-np.eye(3), "positive definite"),
        (np.triu(np.ones((3, 3))) + np.eye(3), "symmetric"),
        (np.eye(2), "shape"),
        (np.full((3, 3), np.nan), "NaN"),
    ],
)
def test_material_from_matrix_rejects(D, match):
    """A constitutive matrix must be a finite symmetric positive-definite 3 x 3."""
    with pytest.raises(BAD, match=match):
        Material.from_matrix(D)


def test_orthotropic_rejects_inadmissible_poisson_ratios():
    """nu12 * nu21 >= 1 has no positive-definite stiffness."""
    with pytest.raises(BAD, match="nu12"):
        Material.orthotropic(1.0, 1.0, 1.0, 1.5)


def test_material_names_a_non_numeric_modulus():
    """The message names the argument."""
    with pytest.raises(BAD, match="young"):
        Material("abc", 0.3)


def test_material_names_a_missing_modulus():
    """The message names the argument."""
    with pytest.raises(BAD, match="young"):
        Material(None, 0.3)


def test_material_rejects_bool_modulus():
    """A bool is not a modulus."""
    with pytest.raises(BAD, match="young"):
        Material(True, 0.3)


# --- solve_static ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fixed": [0, 99]}, r"fixed\[1\] = 99"),
        ({"fixed": [-1]}, "fixed"),
        ({"fixed": [0.0, 1.0]}, "fixed"),
        ({"fixed": np.ones(9, dtype=bool)}, "fixed"),
        ({"loads": np.zeros((3, 3))}, r"loads must have shape \(9, 3\)"),
        ({"loads": np.zeros(27)}, "loads must have shape"),
        ({"loads": np.where(np.arange(27).reshape(9, 3) == 13, np.nan, 0.0)}, r"loads\[4, 1\] = nan"),
        ({"loads": np.full((9, 3), np.inf)}, "not finite"),
        ({"pressure": math.nan}, "pressure"),
        ({"steps": 0}, "steps"),
        ({"tol": -1.0}, "tol"),
        ({"max_iter": 0}, "max_iter"),
        ({"model": "zzz"}, "unknown model"),
    ],
)
def test_solve_static_rejects(kwargs, match):
    """Fixed indices out of range or not integers, loads of the wrong shape or not finite, bad options."""
    args = {"fixed": [0, 1, 2]} | kwargs
    loads = args.get("loads")
    copy = None if loads is None else np.array(loads, copy=True)
    with pytest.raises(BAD, match=match):
        solve_static(MESH, MATERIAL, **args)
    if copy is not None:
        np.testing.assert_array_equal(loads, copy)  # the caller's loads are untouched


def test_solve_static_rejects_a_non_mesh():
    """The mesh argument is checked."""
    with pytest.raises(BAD, match="mesh"):
        solve_static("abc", MATERIAL, fixed=[0])


def test_solve_static_rejects_a_non_material():
    """The material argument is checked."""
    with pytest.raises(BAD, match="material"):
        solve_static(MESH, "abc", fixed=[0])


def test_solve_static_names_non_numeric_loads():
    """The message names the argument."""
    with pytest.raises(BAD, match="loads"):
        solve_static(MESH, MATERIAL, fixed=[0], loads="abc")


# --- scene.add_membrane ---------------------------------------------------------------------------------------


@pytest.fixture
def spec():
    """A spec holding a body and one membrane already."""
    s = mujoco.MjSpec()
    s.worldbody.add_body(name="holder")
    add_membrane(s, MESH, MATERIAL, name="existing", fixed=[0])
    return s


def _rejected(spec, match, **kwargs):
    before = spec.to_xml()
    args = {"mesh": MESH, "material": MATERIAL, "name": "new", "fixed": [0, 1, 2]} | kwargs
    with pytest.raises(BAD, match=match):
        add_membrane(spec, **args)
    assert spec.to_xml() == before


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fixed": [9]}, "fixed vertex index 9 out of range"),
        ({"fixed": [-1]}, "fixed vertex index -1 out of range"),
        ({"fixed": [1.5]}, "fixed"),
        ({"parent": "nowhere"}, "parent body 'nowhere' does not exist"),
        ({"parent": 3}, "parent"),
        ({"model": "zzz"}, "unknown membrane model 'zzz'"),
        ({"model": None}, "model"),
        ({"model": "mujoco-flex", "material": Material(1e4, -0.2)}, "poisson"),
        ({"name": "existing"}, "already used"),
        ({"name": "two words"}, "name"),
        ({"name": ""}, "name"),
        ({"pressure": math.nan}, "pressure"),
        ({"damping": -1.0}, "damping"),
        ({"damping": "x"}, "damping"),
        ({"damping": Damping(edge=0.1)}, "flex"),
        ({"pos": (math.nan, 0.0, 0.0)}, "pos"),
        ({"quat": (0.0, 0.0, 0.0, 0.0)}, "quat"),
        ({"radius": -1.0}, "radius"),
        ({"mesh": "abc"}, "mesh"),
        ({"material": "abc"}, "material"),
    ],
)
def test_add_membrane_rejects_and_leaves_the_spec_unchanged(spec, kwargs, match):
    """Every invalid argument raises before the spec is touched."""
    _rejected(spec, match, **kwargs)


def test_add_membrane_rejects_a_name_clash_with_a_user_body(spec):
    """A user body named like a vertex body counts as a clash, and nothing is added."""
    spec.worldbody.add_body(name="new/v4")
    _rejected(spec, "already used")


def test_add_membrane_rejects_a_non_spec():
    """The spec argument is checked."""
    with pytest.raises(BAD, match="spec"):
        add_membrane("spec", MESH, MATERIAL, name="m")


def test_add_membrane_rejects_a_boolean_fixed_mask(spec):
    """A boolean mask is not a list of indices (solve_static rejects it too)."""
    mask = np.zeros(MESH.n_vertices, dtype=bool)
    mask[[2, 6, 8]] = True
    _rejected(spec, "fixed", fixed=mask)


def test_add_membrane_names_non_numeric_fixed(spec):
    """The message names the argument."""
    _rejected(spec, "fixed", fixed="ab")


def test_add_membrane_names_non_numeric_pressure(spec):
    """The message names the argument."""
    _rejected(spec, "pressure", pressure="x")


# --- divergence guard -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({}, "energy_scale"),
        ({"energy_scale": -1.0}, "energy_scale"),
        ({"energy_scale": 1.0, "factor": 0.5}, "factor"),
        ({"energy_scale": 1.0, "growth": math.nan}, "growth"),
        ({"energy_scale": 1.0, "collapse_ratio": 0.0}, "collapse"),
    ],
)
def test_divergence_guard_rejects(kwargs, match):
    """The guard's thresholds must be meaningful."""
    with pytest.raises(BAD, match=match):
        DivergenceGuard("m", MESH, **kwargs)


def test_divergence_guard_rejects_positions_of_the_wrong_shape():
    """check() names the expected shape."""
    with pytest.raises(ValueError, match=r"\(9, 3\)"):
        DivergenceGuard("m", MESH, material=MATERIAL).check(np.zeros((8, 3)), 0.0, 0.0)


@pytest.mark.parametrize("pressure", [np.array([1.0, 2.0]), "a", None])
def test_solve_static_names_a_bad_pressure(pressure):
    """Pressure is one number: an array or a string is refused with a message naming it."""
    with pytest.raises(BAD, match="pressure"):
        solve_static(MESH, MATERIAL, fixed=[0], pressure=pressure)


@pytest.mark.parametrize(
    "loads", [np.ones((9, 3), dtype=bool), np.ones((9, 3), dtype=complex), np.full((9, 3), "1")], ids=str
)
def test_solve_static_refuses_loads_that_are_not_real_numbers(loads):
    """A bool (or complex, or string) array is not a set of nodal forces, though numpy would convert it."""
    with pytest.raises(ValueError, match="loads.*dtype"):
        solve_static(MESH, MATERIAL, fixed=[0], loads=loads)


@pytest.mark.parametrize("damping", [True, False, np.bool_(True), "0.1", [0.1]], ids=repr)
def test_damping_refuses_bools_and_non_numbers(damping):
    """Damping.coerce (add_membrane's damping=) refuses True/False and strings; so do the fields."""
    with pytest.raises(ValueError, match="damping"):
        Damping.coerce(damping)
    with pytest.raises(ValueError, match="damping mass"):
        Damping(mass=damping)


def test_add_membrane_refuses_damping_true(spec):
    """damping=True names the argument and leaves the spec alone."""
    _rejected(spec, "damping", damping=True)


def test_solve_static_refuses_a_2d_fixed_array():
    """A 2-D index array is not silently flattened."""
    with pytest.raises(BAD, match="fixed"):
        solve_static(MESH, MATERIAL, fixed=[[0, 1], [2, 3]])


def test_orthotropic_names_a_bad_angle():
    """The fibre angle must be a number."""
    with pytest.raises(BAD, match="angle"):
        Material.orthotropic(2.0, 1.0, 0.5, 0.3, angle="x")


def test_install_refuses_a_model_that_is_not_compiled():
    """install(None, ...) says what it needs instead of failing on a missing attribute."""
    from msmtn_mj import install

    with pytest.raises(BAD, match="MjModel"):
        install(None, {})


def test_add_membrane_names_a_bad_radius(spec):
    """The vertex radius must be a positive number."""
    _rejected(spec, "radius", radius="a")
