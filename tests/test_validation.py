"""Tests for validation.py and the one model registry: every public function takes an argument the same way.

Each shared argument (``fixed``, ``mesh``, ``material``, ``model``, ``pressure``, ``damping``, positive options,
arrays) is given the same bad values through every public function that takes it: the same error type (the rule in
:mod:`msmtn_mj.validation`'s docstring) and a message naming the argument. The same good values in different
spellings (a list, a tuple, an int32 array) give the same answer everywhere.
"""

import inspect
import math

import mujoco
import numpy as np
import pytest

from msmtn_mj import validation
from msmtn_mj.damping import Damping
from msmtn_mj.elastic import registry
from msmtn_mj.elastic.fem import StVKFem
from msmtn_mj.elastic.forces import SPRING_MODELS, SpringModel
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.divergence import DivergenceGuard
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.stability import stable_timestep
from msmtn_mj.scene.spec import add_membrane
from msmtn_mj.statics import solve_static

MATERIAL = Material(1e4, 0.3, 1e-3, 1000.0)
MESH = Mesh.grid(1.0, 1.0, 2, 2)  # 9 vertices, 8 triangles; vertex 4 is the centre
CORNERS = [0, 2, 6, 8]


# --- one call per public function, the argument under test replaced --------------------------------------------


def _solve(**kw):
    args = {"mesh": MESH, "material": MATERIAL, "fixed": CORNERS, "model": "fem-linear"} | kw
    mesh, material = args.pop("mesh"), args.pop("material")
    return solve_static(mesh, material, **args)


def _add(**kw):
    args = {"mesh": MESH, "material": MATERIAL, "fixed": CORNERS, "model": "fem"} | kw
    mesh, material = args.pop("mesh"), args.pop("material")
    return add_membrane(mujoco.MjSpec(), mesh, material, name="m", **args)


def _stable(**kw):
    args = {"mesh": MESH, "material": MATERIAL, "fixed": CORNERS, "model": "fem"} | kw
    mesh, material = args.pop("mesh"), args.pop("material")
    return stable_timestep(mesh, material, **args)


def _guard(**kw):
    args = {"mesh": MESH, "material": MATERIAL} | kw
    return DivergenceGuard("m", args.pop("mesh"), **args)


def _spring(**kw):
    args = {"mesh": MESH, "material": MATERIAL} | kw
    return SpringModel(args["mesh"], args["material"], "msmtn")


def _stvk(**kw):
    args = {"mesh": MESH, "material": MATERIAL} | kw
    return StVKFem(args["mesh"], args["material"])


def _handle_pressure(pressure):
    spec = mujoco.MjSpec()
    add_membrane(spec, MESH, MATERIAL, name="m", fixed=CORNERS, model="fem")
    membranes_from_model(spec.compile())["m"].pressure = pressure


#: Every function taking a mesh takes a material too.
_MESH_AND_MATERIAL = {
    "solve_static": _solve,
    "add_membrane": _add,
    "stable_timestep": _stable,
    "DivergenceGuard": _guard,
    "SpringModel": _spring,
    "StVKFem": _stvk,
}
TAKES = {
    "fixed": {"solve_static": _solve, "add_membrane": _add, "stable_timestep": _stable},
    "mesh": _MESH_AND_MATERIAL,
    "material": _MESH_AND_MATERIAL,
    "model": {"solve_static": _solve, "add_membrane": _add, "stable_timestep": _stable},
    "pressure": {
        "solve_static": _solve,
        "add_membrane": _add,
        "Membrane.pressure": lambda pressure: _handle_pressure(pressure),
    },
    "damping": {"add_membrane": _add, "stable_timestep": _stable},
}

#: (argument, bad value, error type): the error type follows the rule of msmtn_mj.validation.
BAD = [
    ("fixed", [0.0, 2.0], ValueError),  # the example: floats are not indices, even integral ones
    ("fixed", [1.5], ValueError),
    ("fixed", np.ones(9, dtype=bool), ValueError),
    ("fixed", [0, 9], ValueError),
    ("fixed", [-1], ValueError),
    ("fixed", [[0, 1], [2, 3]], ValueError),
    ("fixed", "ab", ValueError),
    ("fixed", [0, "a"], ValueError),
    ("mesh", "abc", TypeError),
    ("mesh", None, TypeError),
    ("mesh", MESH.vertices, TypeError),
    ("material", "abc", TypeError),
    ("material", 1e4, TypeError),
    ("model", "zzz", ValueError),
    ("model", object(), TypeError),
    ("model", None, TypeError),
    ("model", 3, TypeError),
    ("pressure", math.nan, ValueError),
    ("pressure", math.inf, ValueError),
    ("pressure", "1.0", ValueError),
    ("pressure", None, ValueError),
    ("pressure", True, ValueError),
    ("pressure", np.array([1.0, 2.0]), ValueError),
    ("damping", -1.0, ValueError),
    ("damping", "0.1", ValueError),
    ("damping", True, ValueError),
    ("damping", [0.1], ValueError),
]

_CASES = [(arg, bad, err, fn) for arg, bad, err in BAD for fn in TAKES[arg]]


@pytest.mark.parametrize(
    "arg, bad, error, function", _CASES, ids=[f"{f}-{a}={b!r}"[:60] for a, b, _, f in _CASES]
)  # fmt: skip
def test_every_function_refuses_the_same_bad_input_with_the_same_error(arg, bad, error, function):
    """A bad value of a shared argument raises the same error type everywhere, naming the argument."""
    call = TAKES[arg][function]
    with pytest.raises(Exception) as info:
        call(**{arg: bad})
    assert type(info.value) is error, f"{function}({arg}={bad!r}) raised {type(info.value).__name__}: {info.value}"
    name = "membrane model" if arg == "model" and function == "add_membrane" else arg
    assert name in str(info.value) or (arg == "model" and "unknown" in str(info.value))


@pytest.mark.parametrize("fixed", [[0, 2, 6, 8], (8, 6, 2, 0), np.array([2, 0, 8, 6], dtype=np.int32), [0, 0, 2, 6, 8]])
def test_every_function_takes_the_same_fixed_vertices_in_any_spelling(fixed):
    """A list, a tuple, an unsorted int32 array or a repeated index hold the same vertices in every function."""
    assert _add(fixed=fixed).fixed.tolist() == CORNERS
    loads = np.zeros((9, 3))
    loads[4, 2] = 1.0
    u = _solve(fixed=fixed, loads=loads, model="fem")
    assert np.all(u[CORNERS] == 0.0) and np.all(np.abs(u[[1, 3, 5, 7, 4], 2]) > 0.0)  # only the corners held
    assert _stable(fixed=fixed).omega_max == _stable(fixed=CORNERS).omega_max


@pytest.mark.parametrize("fixed", [None, (), [], np.zeros(0, dtype=np.int64), np.zeros(0)])
def test_no_fixed_vertices_is_spelled_the_same_everywhere(fixed):
    """None and every empty sequence mean no fixed vertex, in every function that takes fixed."""
    assert _add(fixed=fixed).fixed.size == 0
    assert np.all(_solve(fixed=fixed) == 0.0)  # no load, no displacement
    assert _stable(fixed=fixed).omega_max == _stable(fixed=()).omega_max


@pytest.mark.parametrize("pressure", [2, 2.0, np.float32(2.0), np.int64(2)], ids=repr)
def test_every_function_takes_the_same_pressures(pressure):
    """Python and numpy ints and floats are one pressure, the same value everywhere."""
    assert _add(pressure=pressure).pressure == 2.0
    disp = _solve(pressure=pressure, model="fem", fixed=MESH.boundary_vertices())
    assert disp[4, 2] > 0.0  # the centre moves along the normal under p > 0
    _handle_pressure(pressure)


@pytest.mark.parametrize("damping", [None, 0.5, np.float64(0.5), Damping(mass=0.5), {"mass": 0.5}], ids=repr)
def test_every_function_takes_the_same_damping(damping):
    """None, a number, a dict or a Damping mean the same damping in add_membrane and stable_timestep."""
    expected = Damping() if damping is None else Damping(mass=0.5)
    assert _add(damping=damping).damping == expected
    assert _stable(damping=damping).omega_max == _stable(damping=expected).omega_max


@pytest.mark.parametrize("bad", [None, "scene.xml", "spec"], ids=repr)
@pytest.mark.parametrize("function", ["install", "membranes_from_model", "stable_timestep_for_model", "check_timestep"])
def test_every_function_taking_a_compiled_model_refuses_anything_else_with_a_type_error(function, bad):
    """A compiled MjModel is an object argument: anything else (an MjSpec included) is a TypeError naming MjModel."""
    from msmtn_mj.runtime import membrane, stability
    from msmtn_mj.runtime.python import callback

    bad = mujoco.MjSpec() if bad == "spec" else bad
    calls = {
        "install": lambda: callback.MembraneForces(bad, {}),
        "membranes_from_model": lambda: membrane.membranes_from_model(bad),
        "stable_timestep_for_model": lambda: stability.stable_timestep_for_model(bad, []),
        "check_timestep": lambda: stability.check_timestep(bad, []),
    }
    with pytest.raises(TypeError, match="MjModel"):
        calls[function]()


# --- positive options, integers, arrays ---------------------------------------------------------------------------

_POSITIVE = {
    "solve_static tol": lambda v: _solve(tol=v),
    "add_membrane radius": lambda v: _add(radius=v),
    "DivergenceGuard energy_scale": lambda v: _guard(energy_scale=v),
    "DivergenceGuard collapse_ratio": lambda v: _guard(collapse_ratio=v),
    "Material thickness": lambda v: Material(1e4, 0.3, v),
    "Material young": lambda v: Material(v, 0.3),
    "Mesh.grid width": lambda v: Mesh.grid(v, 1.0, 2, 2),
    "Mesh.disk h": lambda v: Mesh.disk(1.0, v),
}


@pytest.mark.parametrize("where", list(_POSITIVE))
@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, "1", True, np.array([1.0])], ids=repr)
def test_positive_numbers_are_refused_alike(where, bad):  # None is no bad value here: radius=None is the default
    """Every positive option refuses zero, negatives, non-finite values, strings, bools and arrays: ValueError."""
    with pytest.raises(ValueError, match=where.split()[1]):
        _POSITIVE[where](bad)


@pytest.mark.parametrize("name", ["steps", "max_iter"])
@pytest.mark.parametrize("bad", [0, -2, 2.0, True, "3", None], ids=repr)
def test_counts_are_positive_integers(name, bad):
    """Iteration counts are integers >= 1; 2.0 is refused rather than truncated."""
    with pytest.raises(ValueError, match=name):
        _solve(**{name: bad})


_ARRAYS = {
    "solve_static loads": lambda v: _solve(loads=v),
    "stable_timestep x": lambda v: _stable(x=v),
}


@pytest.mark.parametrize("where", list(_ARRAYS))
@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((8, 3)), r"shape \(9, 3\)"),
        (np.zeros(27), r"shape \(9, 3\)"),
        (np.where(np.arange(27).reshape(9, 3) == 13, np.nan, 0.0), r"\[4, 1\] = nan is not finite"),
        (np.ones((9, 3), dtype=bool), "dtype bool"),
        (np.ones((9, 3), dtype=complex), "dtype complex"),
        ("abc", "dtype"),
        ([[0.0, 0.0], [0.0]], "real"),
    ],
    ids=["rows", "flat", "nan", "bool", "complex", "string", "ragged"],
)
def test_arrays_are_refused_alike(where, bad, match):
    """An (n, 3) array argument refuses wrong shapes, non-finite entries and non-real dtypes, naming the entry."""
    name = where.split()[1]
    with pytest.raises(ValueError, match=name + ".*" + match if "dtype" in match or "real" in match else match):
        _ARRAYS[where](bad)


def test_validators_return_clean_copies():
    """The helpers return float64/int64 arrays the caller's data does not alias."""
    loads = np.ones((2, 3), dtype=np.int32)
    out = validation.finite_array("loads", loads, (2, 3))
    assert out.dtype == np.float64 and out.flags.c_contiguous and not np.shares_memory(out, loads)
    idx = validation.vertex_indices("fixed", np.array([3, 1, 3], dtype=np.uint8), 4)
    assert idx.dtype == np.int64 and idx.tolist() == [1, 3]
    assert validation.finite_number("p", np.float32(0.5)) == 0.5 and type(validation.positive_integer("n", 3)) is int


def test_mjcf_fixed_refuses_what_add_membrane_refuses():
    """A declaration's fixed= goes through the same index check (its message names the custom text)."""
    from msmtn_mj.runtime.loading import load_string

    xml = """<mujoco><worldbody><body name="frame">
      <flexcomp name="sheet" type="grid" dim="2" count="3 3 1" spacing="0.5 0.5 1" radius="0.01"><pin id="0"/>
      </flexcomp></body></worldbody>
      <custom><text name="msmtn:sheet" data="young=1e4 poisson=0.3 thickness=0.001 density=1000 fixed=2,9"/></custom>
    </mujoco>"""
    with pytest.raises(ValueError, match=r"msmtn:sheet.*fixed vertex index 9 out of range for a mesh of 9 vertices"):
        load_string(xml)


# --- the one model registry ---------------------------------------------------------------------------------------


def test_every_model_list_derives_from_the_registry():
    """The scene's names, statics.MODELS, the native kernels' kinds and the app's tables all come from one registry."""
    from msmtn_mj import statics
    from msmtn_mj.scene import spec

    assert statics.MODELS is registry.MODELS
    assert spec.MODEL_NAMES == registry.BUILTIN_MODELS == SPRING_MODELS + registry.FEM_MODELS
    assert spec.FLEX_MODEL == registry.MUJOCO_FLEX
    assert spec.known_models() == registry.scene_models()
    assert set(registry.BUILTIN_MODELS) <= set(registry.MODELS)


def test_native_kernel_kinds_cover_exactly_the_spring_models():
    """Every spring model has a native kernel, and no kernel serves a model the registry does not know."""
    from msmtn_mj.runtime.native import kernels

    assert set(kernels.KINDS) == set(SPRING_MODELS)


def test_app_model_lists_are_registered_models():
    """The tables of msmtn-mj validate / stability / bench name registered models only, and cover the built-ins."""
    from msmtn_mj.app import large_strain, stability_table, validate
    from msmtn_mj.bench import cases as bench_cases

    scene = set(registry.scene_models())
    # validate measures against StVK on the paper's cases; the neo-Hookean material is compared in large-strain
    assert set(validate.VALIDATE_MODELS) == set(registry.BUILTIN_MODELS) - {"fem-neohookean"}
    assert set(large_strain.default_models()) == set(registry.BUILTIN_MODELS) - {"fem-linear"}
    assert set(stability_table.TABLE_MODELS) == set(SPRING_MODELS) | {registry.MUJOCO_FLEX}
    bench = {v.model.removesuffix("-implicit") for v in bench_cases.VARIANTS}
    assert bench <= scene and set(SPRING_MODELS) <= bench


def test_a_registered_model_is_known_to_every_function():
    """register_model makes a name usable by solve_static, add_membrane and stable_timestep alike."""
    registry.register_model("test-registered", lambda mesh, material: SpringModel(mesh, material, "lloyd"))
    try:
        assert "test-registered" in registry.scene_models()
        loads = np.zeros((9, 3))
        loads[4, 0] = 1.0
        ours = _solve(model="test-registered", loads=loads)
        np.testing.assert_array_equal(ours, _solve(model="lloyd", loads=loads))
        assert _add(model="test-registered").model == "test-registered"
        assert _stable(model="test-registered").omega_max == _stable(model="lloyd").omega_max
    finally:
        del registry.MODELS["test-registered"]
    with pytest.raises(ValueError, match="unknown"):
        _add(model="test-registered")


def test_mujoco_flex_cannot_be_registered():
    """The name of MuJoCo's own membrane is reserved."""
    with pytest.raises(ValueError, match="mujoco-flex"):
        registry.register_model(registry.MUJOCO_FLEX, lambda mesh, material: None)


# --- constants shared by two implementations --------------------------------------------------------------------


def test_native_constants_are_the_reference_ones():
    """The native kernels and implicit step use the Python reference's slave Newton and implicit-step settings."""
    from msmtn_mj.elastic import forces
    from msmtn_mj.runtime.native import NativeModel, kernels
    from msmtn_mj.runtime.native import implicit as native_implicit
    from msmtn_mj.runtime.python import implicit as python_implicit

    assert kernels.MAX_STEP == forces.SLAVE_MAX_STEP
    defaults = inspect.signature(native_implicit.NativeImplicitStep).parameters
    assert defaults["tol"].default == forces.SLAVE_NEWTON_TOL
    assert defaults["max_iter"].default == forces.SLAVE_NEWTON_MAX_ITER
    assert native_implicit.MAX_NEWTON == python_implicit.NEWTON_MAX_ITER
    accumulate = inspect.signature(NativeModel.add_forces).parameters
    assert accumulate["tol"].default == forces.SLAVE_NEWTON_TOL
    assert accumulate["max_iter"].default == forces.SLAVE_NEWTON_MAX_ITER


def test_the_declaration_format_documents_every_scene_model():
    """The MJCF declaration's field table lists every built-in model name a scene accepts."""
    from msmtn_mj.scene import declaration

    for name in registry.BUILTIN_MODELS + (registry.MUJOCO_FLEX,):
        assert f"``{name}``" in declaration.__doc__, name
