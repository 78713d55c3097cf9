"""Tests for statics.py (and the follower-pressure loads of loads.py that it applies)."""

import math
import os

import numpy as np
import pytest
from helpers import assert_close as _assert_close
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from msmtn_mj.elastic.fem import LinearFem, StVKFem, TriangleAssembler
from msmtn_mj.loads import pressure_forces, pressure_tangent
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.statics import MODELS, ConvergenceError, SolveReport, register_model, solve_static

#: Central differences with h = 1e-6 on O(1) coordinates: truncation ~h^2, round-off ~1e-16/h.
FD_STEP = 1e-6
FD_RTOL = 1e-6
#: Equal problems solved in two placements: the solver tolerance (1e-8 of the load) bounds the difference.
PLACEMENT_RTOL = 1e-6
#: The ERRATA values are quoted to 4-5 significant digits.
ERRATA_RTOL = 5e-5
#: Paper section 4.2: nonlinear FEM centre deflection of the square membrane, 10x10 grid, pattern not stated.
SQUARE_PAPER_W = 0.062164
#: Pattern and element type are not stated (ERRATA): the three grid patterns lie within 2% of it; allow 5%.
SQUARE_PAPER_RTOL = 0.05
#: Run the 80x80 square membrane (about 25 s) only when asked.
SLOW = os.environ.get("MSMTN_SLOW", "") not in ("", "0")

SQUARE_MATERIAL = Material(80000.0, 0.4, 0.001, 1.0)


def _rotation(seed=3):
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


def _boundary(mesh):
    if hasattr(mesh, "boundary_vertices"):
        return mesh.boundary_vertices()
    tri = np.sort(mesh.triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)  # fallback
    edges, counts = np.unique(tri, axis=0, return_counts=True)
    return np.unique(edges[counts == 1])


def _square(n, diagonal="flexcomp", force=0.1):
    mesh = Mesh.grid(1.0, 1.0, n, n, diagonal=diagonal)
    centre = mesh.vertex_nearest((0.0, 0.0))
    loads = np.zeros((mesh.n_vertices, 3))
    loads[centre, 2] = force
    return mesh, _boundary(mesh), loads, centre


def _fd_jacobian(fun, x):
    cols = []
    for i in range(x.size):
        d = np.zeros(x.size)
        d[i] = FD_STEP
        cols.append((fun(x + d.reshape(x.shape)) - fun(x - d.reshape(x.shape))).ravel() / (2 * FD_STEP))
    return np.stack(cols, axis=1)


# -------------------------------------------------------------------------------------- pressure loads


def _closed_surface():
    """A jittered octahedron, outward (counter-clockwise seen from outside) triangles."""
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    t = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    v += 0.1 * np.random.default_rng(0).standard_normal(v.shape)
    return v, np.array(t)


def _volume(x, tri):
    p = x[tri]
    return np.einsum("mi,mi->m", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0


def test_pressure_on_flat_triangle():
    """A counter-clockwise triangle in the xy plane gets p A / 3 along +z on each corner."""
    x = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 1.5, 0.0]])
    f = pressure_forces(x, np.array([[0, 1, 2]]), 3.0)
    _assert_close(f, np.tile([0.0, 0.0, 3.0 * 1.5 / 3.0], (3, 1)), 1e-14)


def test_pressure_on_closed_surface_is_volume_gradient():
    """On a closed surface the follower pressure is p dV/dx and its load stiffness is symmetric."""
    x, tri = _closed_surface()
    p = 2.5
    grad = _fd_jacobian(lambda y: np.array([_volume(y, tri)]), x).reshape(x.shape)
    _assert_close(pressure_forces(x, tri, p), p * grad, FD_RTOL)
    K = pressure_tangent(x, tri, p).toarray()
    _assert_close(K, K.T, 1e-12, "symmetric on a closed surface")


@pytest.mark.parametrize("p", [1.7, -0.4])
def test_pressure_tangent_matches_finite_differences(p):
    """The (non-symmetric) load stiffness is -d f / d x of an open, curved, randomly deformed patch."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2, diagonal="unionjack")
    rng = np.random.default_rng(1)
    x = mesh.vertices + 0.2 * rng.standard_normal(mesh.vertices.shape)
    K = pressure_tangent(x, mesh.triangles, p)
    _assert_close(K.toarray(), -_fd_jacobian(lambda y: pressure_forces(y, mesh.triangles, p), x), FD_RTOL)
    assert np.abs(K - K.T).max() > 1e-3 * np.abs(K).max()  # open patch: genuinely non-symmetric
    asm = TriangleAssembler(mesh.triangles, mesh.n_vertices)
    _assert_close(pressure_tangent(x, mesh.triangles, p, assembler=asm).toarray(), K.toarray(), 1e-15)


# -------------------------------------------------------------------------------------- small problems


@pytest.mark.parametrize("model", ["fem-linear", "fem"])
def test_table4_element(model):
    """Table 4 element (ERRATA): one triangle, bottom side fixed, in-plane load; free z stays at zero."""
    mesh = Mesh([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.7, 0.6, 0.0]], [[0, 1, 2]])
    loads = np.zeros((3, 3))
    loads[2, :2] = 0.01
    u = solve_static(mesh, Material(1e5, 0.4, 0.001), fixed=[0, 1], loads=loads, model=model)
    assert u[2, 2] == 0.0
    # geometric nonlinearity changes the answer by O(strain) = O(1e-3)
    rtol = ERRATA_RTOL if model == "fem-linear" else 3e-3
    assert u[2, 0] == pytest.approx(0.336e-3, rel=rtol)
    assert u[2, 1] == pytest.approx(0.1008e-3, rel=rtol)


def test_linear_and_nonlinear_agree_at_small_load():
    """In-plane shear of a clamped strip: StVK -> linear CST as the load -> 0, the gap shrinking with it."""
    mesh = Mesh.grid(2.0, 1.0, 6, 3, diagonal="alternate")
    v = mesh.vertices
    left, right = np.flatnonzero(np.isclose(v[:, 0], -1.0)), np.flatnonzero(np.isclose(v[:, 0], 1.0))
    gaps, rotations = [], []
    for scale in (1e-2, 1e-3):
        loads = np.zeros((mesh.n_vertices, 3))
        loads[right] = [0.3 * scale, scale, 0.0]
        lin = solve_static(mesh, SQUARE_MATERIAL, fixed=left, loads=loads, model="fem-linear")
        non = solve_static(mesh, SQUARE_MATERIAL, fixed=left, loads=loads, model="fem")
        gaps.append(np.abs(non - lin).max() / np.abs(lin).max())
        rotations.append(np.abs(lin).max() / 1.0)  # displacement / strip height: the rotation scale
    # geometric nonlinearity is an O(rotation) relative correction (measured: 0.34 x rotation here)
    assert all(g < r for g, r in zip(gaps, rotations)), (gaps, rotations)
    assert gaps[1] / gaps[0] == pytest.approx(0.1, rel=0.05)  # proportional to the load


def test_flat_linear_membrane_under_normal_load_raises():
    """LinearFem has no transverse stiffness when flat: the solver says so instead of diverging."""
    mesh, fixed, loads, _ = _square(6)
    with pytest.raises(ConvergenceError, match="singular") as err:
        solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, model="fem-linear")
    assert "linear membrane" in str(err.value)
    assert err.value.load_fraction == 0.0


def test_zero_load_gives_zero_displacement():
    """No load: the rest state, reported converged."""
    mesh, fixed, _, _ = _square(4)
    u, report = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, return_report=True, model="fem")
    assert np.all(u == 0.0) and report.converged


# ------------------------------------------------------------------------------------- square membrane


@pytest.fixture(scope="module")
def square_deflections():
    """Centre deflection of the paper's square membrane by (n, pattern), 10, 20, 40 (80 with MSMTN_SLOW)."""
    out = {}
    for n in (10, 20, 40) + ((80,) if SLOW else ()):
        for diagonal in ("flexcomp", "alternate", "unionjack"):
            mesh, fixed, loads, centre = _square(n, diagonal)
            u, report = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, return_report=True, model="fem")
            assert report.converged
            out[n, diagonal] = float(u[centre, 2])
    lines = [
        f"{n:3d}x{n:<3d} {d:10s} w = {w:.6f} ({100 * (w / SQUARE_PAPER_W - 1):+.2f}% vs paper)"
        for (n, d), w in out.items()
    ]
    print("\nsquare membrane centre deflection:\n" + "\n".join(lines))  # noqa: T201 (shown with pytest -s)
    return out


@pytest.mark.parametrize("diagonal", ["flexcomp", "alternate", "unionjack"])
def test_square_membrane_matches_paper(square_deflections, diagonal, record_property):
    """Paper section 4.2: 10x10 grid, F = 0.1 normal at the centre, all edges fixed, w close to 0.062164."""
    record_property("w_10x10", square_deflections[10, diagonal])
    assert square_deflections[10, diagonal] == pytest.approx(SQUARE_PAPER_W, rel=SQUARE_PAPER_RTOL)


@pytest.mark.parametrize("diagonal", ["flexcomp", "alternate", "unionjack"])
def test_square_membrane_refinement(square_deflections, diagonal, record_property):
    """Point load: the deflection grows under refinement with shrinking increments, rate about h^(2/3).

    Near a point load on a nonlinear (Foppl) membrane the stress goes like r^(-2/3) and the deflection like
    w0 - c r^(2/3), so halving h should add about 2^(-2/3) = 0.63 of the previous increment.
    """
    ns = sorted(n for n, d in square_deflections if d == diagonal)
    w = np.array([square_deflections[n, diagonal] for n in ns])
    record_property("w_by_n", dict(zip(ns, w.tolist())))
    inc = np.diff(w)
    assert np.all(inc > 0), f"deflection must grow under refinement, got {w}"
    rates = -np.log2(inc[1:] / inc[:-1])
    assert np.all((rates > 0.45) & (rates < 0.9)), f"refinement rates {rates}, expected about 2/3"


def test_square_membrane_placement_invariance():
    """The square membrane rotated and translated anywhere in space solves to the rotated displacement."""
    mesh, fixed, loads, _ = _square(10, "unionjack")
    R, shift = _rotation(), np.array([120.0, -40.0, 75.0])
    placed = Mesh(mesh.vertices @ R.T + shift, mesh.triangles)
    u = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, model="fem")
    u_placed = solve_static(placed, SQUARE_MATERIAL, fixed=fixed, loads=loads @ R.T, model="fem")
    _assert_close(u_placed, u @ R.T, PLACEMENT_RTOL)


def test_curved_cap_under_pressure_placement_invariance():
    """A curved (spherical-cap) clamped membrane under follower pressure solves the same in any placement."""
    disk = Mesh.disk(1.0, 0.25)
    v = disk.vertices.copy()
    v[:, 2] = np.sqrt(4.0 - (v[:, 0] ** 2 + v[:, 1] ** 2)) - math.sqrt(3.0)  # cap of a sphere of radius 2
    cap = Mesh(v, disk.triangles)
    R, shift = _rotation(5), np.array([-3.0, 8.0, 1.5])
    placed = Mesh(cap.vertices @ R.T + shift, cap.triangles)
    fixed = _boundary(cap)
    u = solve_static(cap, SQUARE_MATERIAL, fixed=fixed, pressure=2.0, model="fem")
    u_placed = solve_static(placed, SQUARE_MATERIAL, fixed=fixed, pressure=2.0, model="fem")
    assert u[0, 2] > 0.0  # the apex rises
    _assert_close(u_placed, u @ R.T, PLACEMENT_RTOL)


# ---------------------------------------------------------------------------------------------- Hencky


def _hencky(nu):
    """Hencky's clamped circular membrane under uniform transverse load q, from the Foppl membrane equations.

    With xi = r / a and sigma_r = (1/4) (E q^2 a^2 / t^2)^(1/3) S(xi), equilibrium and compatibility give
    xi d/dxi [(1/xi) d/dxi (xi^2 S)] = -8 xi^2 / S^2, S'(0) = 0, and the clamped edge (zero hoop strain)
    (1 - nu) S(1) + S'(1) = 0. The slope is 2 xi (q a / E t)^(1/3) / S, so the centre deflection is
    w0 = a (q a / E t)^(1/3) int_0^1 2 xi / S dxi. Integrated by shooting on b0 = S(0).

    Returns:
        ``(b0, c)`` with ``w0 = c a (q a / (E t))^(1/3)``.
    """
    xi0 = 1e-6

    def rhs(xi, y):
        s, z, w = y  # z = 2 S + xi S' = (sigma_r + sigma_theta) / scale
        return [(z - 2 * s) / xi, -8 * xi / s**2, 2 * xi / s]

    def shoot(b0):
        y0 = [b0 - xi0**2 / b0**2, 2 * b0 - 4 * xi0**2 / b0**2, 0.0]  # series start, S = b0 - xi^2 / b0^2
        s, z, w = solve_ivp(rhs, [xi0, 1.0], y0, rtol=1e-12, atol=1e-14).y[:, -1]
        return z - (1 + nu) * s, w

    b0 = brentq(lambda b: shoot(b)[0], 0.5, 5.0, xtol=1e-13)
    return b0, shoot(b0)[1]


#: nu of the Hencky comparison.
HENCKY_NU = 0.3
#: Load level q a / (E t): centre slope ~ 2 w0 / a ~ 0.06, strain ~ 1e-3, where Foppl's moderate-rotation
#: theory and full Green strain differ by O(strain).
HENCKY_LOAD = 1e-4
#: Literature (Hencky 1915 as corrected by Chien 1948; e.g. Fichter, NASA TP-3658, 1997, and Timoshenko &
#: Woinowsky-Krieger, Theory of Plates and Shells, section 97): b0 = 1.7244 and w0 = 0.653 a (qa/Et)^(1/3)
#: for nu = 0.3 (0.662 there is the approximate energy-method value, not Hencky's).
HENCKY_B0_LIT, HENCKY_C_LIT = 1.7244, 0.653
#: Quoted to four and three digits.
HENCKY_LIT_ATOL = (1e-4, 1e-3)
#: Finest disk (h = 0.05) within this of Hencky: O(h^2) discretisation (~0.05%) plus O(strain) theory gap.
HENCKY_RTOL = 2e-3
#: Follower pressure instead of Hencky's vertical load: differs at O(slope^2) ~ 1e-3 relative, measured 2e-4.
FOLLOWER_RTOL = 1e-3


def _disk(h):
    if hasattr(Mesh, "disk"):
        return Mesh.disk(1.0, h)
    from scipy.spatial import Delaunay  # fallback: concentric rings of 6k points

    k = math.ceil(1.0 / h)
    pts = [np.zeros(2)] + [
        (j / k) * np.column_stack([np.cos(a), np.sin(a)])
        for j in range(1, k + 1)
        for a in [2 * np.pi * np.arange(6 * j) / (6 * j)]
    ]
    pts = np.vstack(pts)
    tri = Delaunay(pts).simplices
    d1, d2 = pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]]
    flip = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return Mesh(pts, tri)


def _hencky_fem(h, follower=False):
    mat = Material(1e5, HENCKY_NU, 0.001, 1.0)
    q = HENCKY_LOAD * mat.young * mat.thickness  # radius a = 1
    mesh = _disk(h)
    centre = mesh.vertex_nearest((0.0, 0.0))
    if follower:
        u = solve_static(mesh, mat, fixed=_boundary(mesh), pressure=q, model="fem")
    else:  # consistent nodal loads of a uniform vertical load per rest area: q A / 3 on each corner
        fe = np.zeros((mesh.n_triangles, 3, 3))
        fe[:, :, 2] = (q * mesh.areas() / 3.0)[:, None]
        loads = TriangleAssembler(mesh.triangles, mesh.n_vertices).vector(fe)
        u = solve_static(mesh, mat, fixed=_boundary(mesh), loads=loads, model="fem")
    return u[centre, 2] / HENCKY_LOAD ** (1 / 3)


def test_hencky_reference_matches_literature():
    """The shooting solution of the Foppl-Hencky equations reproduces the published b0 and coefficient."""
    b0, c = _hencky(HENCKY_NU)
    assert abs(b0 - HENCKY_B0_LIT) < HENCKY_LIT_ATOL[0]
    assert abs(c - HENCKY_C_LIT) < HENCKY_LIT_ATOL[1]


@pytest.mark.slow
def test_hencky_circular_membrane_convergence(record_property):
    """Clamped disk, uniform vertical load: FEM centre deflection converges to Hencky's at about O(h^2)."""
    _, c = _hencky(HENCKY_NU)
    hs = np.array([0.2, 0.1, 0.05])
    err = np.array([abs(_hencky_fem(h) - c) / c for h in hs])
    record_property("hencky_relative_errors", dict(zip(hs.tolist(), err.tolist())))
    assert np.all(np.diff(err) < 0), f"error must decrease under refinement: {err}"
    slope = np.polyfit(np.log(hs), np.log(err), 1)[0]
    assert slope > 1.5, f"convergence order {slope:.2f}, expected about 2"
    assert err[-1] < HENCKY_RTOL


def test_hencky_follower_pressure_close_to_vertical_load():
    """At this load level the follower pressure deflects the disk like Hencky's vertical load."""
    assert _hencky_fem(0.1, follower=True) == pytest.approx(_hencky_fem(0.1), rel=FOLLOWER_RTOL)


# ------------------------------------------------------------------------------------------ solver API


def test_report_and_convergence_criterion():
    """The report lists increasing load fractions up to 1, each step ending below the documented tolerance."""
    mesh, fixed, loads, _ = _square(8, "alternate")
    tol = 1e-10
    _, report = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, tol=tol, return_report=True, model="fem")
    assert isinstance(report, SolveReport) and report.converged
    assert np.all(np.diff(report.load_fractions) > 0) and report.load_fractions[-1] == 1.0
    assert report.load_scale == pytest.approx(np.linalg.norm(loads))
    assert report.tolerance >= tol * report.load_scale
    assert report.tolerance < 2 * tol * report.load_scale  # the round-off floor is negligible here
    for it, hist in zip(report.iterations, report.residuals):
        assert len(hist) == it + 1 and hist[-1] <= report.tolerance


def test_nonconvergence_raises_with_load_fraction_and_residual():
    """With one Newton iteration per increment a nonlinear solve fails, naming load fraction and residual."""
    mesh, fixed, loads, _ = _square(6)
    with pytest.raises(ConvergenceError, match=r"load fraction .* residual") as err:
        solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, steps=1, max_iter=1, model="fem")
    assert isinstance(err.value, RuntimeError)
    assert err.value.report.converged is False and err.value.residual > 0


def test_models_by_name_instance_and_registry():
    """A model may be named, registered under a new name, or passed as an instance: same answer."""
    mesh, fixed, loads, centre = _square(6)
    u = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, model="fem")
    u_instance = solve_static(mesh, None, fixed=fixed, loads=loads, model=StVKFem(mesh, SQUARE_MATERIAL))
    _assert_close(u_instance, u, 1e-12)
    assert MODELS["fem"] is StVKFem and MODELS["fem-linear"] is LinearFem
    register_model("test-stvk", StVKFem)
    try:
        u_named = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, model="test-stvk")
        _assert_close(u_named, u, 1e-12)
        register_model("test-stvk", StVKFem)  # same factory again: fine
        with pytest.raises(ValueError, match="already registered"):
            register_model("test-stvk", LinearFem)
    finally:
        MODELS.pop("test-stvk", None)
    assert u[centre, 2] > 0.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(fixed=[0, 99]), r"fixed\[1\] = 99"),
        (dict(fixed=[-1]), r"fixed\[0\] = -1"),
        (dict(fixed=[0.0, 1.0]), "integer"),
        (dict(fixed=np.ones(9, dtype=bool)), "integer"),
        (dict(fixed=[0], loads=np.zeros((9, 2))), r"shape \(9, 3\)"),
        (dict(fixed=[0], loads=np.full((9, 3), np.nan)), r"loads\[0, 0\]"),
        (dict(fixed=[0], model="nope"), r"unknown model 'nope'.*'fem', 'fem-linear'"),
        (dict(fixed=[0], steps=0), "steps"),
        (dict(fixed=[0], tol=-1.0), "tol"),
        (dict(fixed=[0], pressure=math.inf), "pressure"),
    ],
)
def test_inputs_are_validated(kwargs, message):
    """Bad arguments raise ValueError naming the argument and the offending entry."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match=message):
        solve_static(mesh, SQUARE_MATERIAL, **kwargs)


def test_model_without_interface_is_refused():
    """An object without energy / forces / tangent, or built on another mesh, is refused."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    with pytest.raises(TypeError, match="tangent"):
        solve_static(mesh, SQUARE_MATERIAL, fixed=[0], model=object())
    other = StVKFem(Mesh.grid(1.0, 1.0, 3, 3), SQUARE_MATERIAL)
    with pytest.raises(ValueError, match="16 vertices, mesh has 9"):
        solve_static(mesh, SQUARE_MATERIAL, fixed=[0], model=other)


def test_follower_pressure_is_the_gradient_of_the_swept_volume_on_free_vertices():
    """With the boundary held, p * dV/dx equals the follower pressure forces on every free vertex (FD check)."""
    from msmtn_mj.statics import _swept_volume

    mesh = Mesh.disk(1.0, 0.4)
    rng = np.random.default_rng(5)
    x = mesh.vertices + 0.05 * rng.standard_normal(mesh.vertices.shape)
    free = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices())
    f = pressure_forces(x, mesh.triangles, 2.0)
    h = 1e-6
    for v in free[:5]:
        for c in range(3):
            xp, xm = x.copy(), x.copy()
            xp[v, c] += h
            xm[v, c] -= h
            grad = (_swept_volume(xp, mesh.triangles) - _swept_volume(xm, mesh.triangles)) / (2 * h)
            assert 2.0 * grad == pytest.approx(f[v, c], rel=1e-6, abs=1e-9)


@pytest.mark.slow
def test_msmtn_under_pressure_finds_the_same_dome_with_few_or_many_load_steps():
    """The potential line search also holds under pressure: 5 and 20 load steps reach the same equilibrium.

    The soft-bubble scene's membrane (rubber, 96 triangles, 200 Pa): a residual-norm line search lands on a
    spurious MSMTN equilibrium 23 % higher with 5 load steps.
    """
    mesh = Mesh.disk(0.05, 0.0125)
    mat = Material(2e5, 0.45, 5e-4, 1100.0)
    fixed = mesh.boundary_vertices()
    w5 = solve_static(mesh, mat, fixed=fixed, pressure=200.0, model="msmtn", steps=5)[0, 2]
    w20 = solve_static(mesh, mat, fixed=fixed, pressure=200.0, model="msmtn", steps=20)[0, 2]
    w_fem = solve_static(mesh, mat, fixed=fixed, pressure=200.0, model="fem")[0, 2]
    assert w5 == pytest.approx(w20, rel=1e-8)
    assert w5 == pytest.approx(w_fem, rel=2e-2)  # 1.3 % apart: linear springs vs StVK at ~10 % strain


def test_default_model_is_the_one_add_membrane_builds():
    """``solve_static`` without ``model=`` solves the model a scene gets from ``add_membrane`` without it (msmtn).

    Its answer is the StVK FEM's, which msmtn's energy equals at every strain (docs/accuracy.md).
    """
    import inspect

    from msmtn_mj.scene.spec import add_membrane

    default = inspect.signature(add_membrane).parameters["model"].default
    assert default == "msmtn"
    assert inspect.signature(solve_static).parameters["model"].default == default
    mesh, fixed, loads, centre = _square(6)
    u = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads)
    assert np.array_equal(u, solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, model=default))
    fem = solve_static(mesh, SQUARE_MATERIAL, fixed=fixed, loads=loads, model="fem")
    _assert_close(u, fem, 1e-8)
