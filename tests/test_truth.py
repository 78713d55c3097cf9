"""Tests for truth.py: each closed form against the FEM reference converging to it under refinement."""

import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from msmtn_mj import truth
from msmtn_mj.elastic.fem import StVKFem, TriangleAssembler
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.spec import lumped_masses
from msmtn_mj.statics import solve_static

# ---------------------------------------------------------------------------------------------- constants

#: Hencky's case: nu, and the load level q a / (E t) (centre slope ~ 0.06, strain ~ 1e-3: Foppl's moderate
#: rotations and the FEM's full Green strain differ by O(strain)).
HENCKY_NU = 0.3
HENCKY_LOAD = 1e-4
HENCKY_MATERIAL = Material(1e5, HENCKY_NU, 1e-3, 1.0)
#: Literature (Fichter, NASA TP-3658, 1997; Timoshenko & Woinowsky-Krieger, sec. 97), nu = 0.3: b0 and the
#: centre deflection coefficient, quoted to four and three digits.
HENCKY_B0_LIT, HENCKY_C_LIT = 1.7244, 0.653
HENCKY_LIT_ATOL = (1e-4, 1e-3)
#: Series against an independent shooting solve of the same ODE: both converged far below this.
SERIES_VS_SHOOTING_RTOL = 1e-8

#: Pre-tensioned drum: rest radius 1 stretched uniformly by STRETCH at its rim (prescribed motion).
DRUM_MATERIAL = Material(1e5, 0.3, 1e-3, 1000.0)
STRETCH = 1.01
#: Cauchy tension of the uniform biaxial stretch of a StVK membrane, force per current length:
#: sigma = F (t S) F^T / J = t S for F = lambda I, S = E / (1 - nu) (lambda^2 - 1) / 2.
DRUM_TENSION = DRUM_MATERIAL.thickness * DRUM_MATERIAL.young / (1 - DRUM_MATERIAL.poisson) * (STRETCH**2 - 1) / 2
#: Load giving a centre deflection of 1e-4 of the radius: the load's own stretching adds E t (w/R)^2 ~ 1e-6 T,
#: far below the discretisation error.
DRUM_PRESSURE = 4e-4 * DRUM_TENSION / STRETCH**2
#: Patch radius over drum radius; 1/2 falls on a ring of Mesh.disk for an even ring count (h = 1/4, 1/8, ...),
#: so the loaded region is a polygon inscribed in the patch circle, O(h^2) from it.
PATCH_FRACTION = 0.5

#: Meshes h, h/2, h/4 (edge lengths, rest radius 1).
DISK_HS = (1 / 4, 1 / 8, 1 / 16)
HENCKY_HS = (0.2, 0.1, 0.05)
SQUARE_CELLS = (8, 16, 32)

#: The issue's accuracy target on the finest mesh: relative error of the FEM against the closed form.
FINEST_RTOL = 0.01
#: Observed order of the last two refinements. P1 elements: O(h^2) for smooth solutions; on the disk's
#: inscribed polygons the uniform-load centre deflection is still pre-asymptotic (measured 1.5-1.8 from h = 1/4
#: to 1/64), hence the wide band.
ORDER_RANGE = (1.5, 2.6)
#: Richardson's value of the FEM sequence must beat the finest mesh by this factor (it removes the h^2 term).
RICHARDSON_GAIN = 2.0


# ---------------------------------------------------------------------------------------------- helpers


def _observed_order(hs, errors):
    """Order of the last refinement, log(e1 / e2) / log(h1 / h2), from signed errors of one sign."""
    e = np.asarray(errors)
    assert np.all(np.sign(e) == np.sign(e[0])), f"errors change sign under refinement: {e}"
    return math.log(abs(e[-2] / e[-1])) / math.log(hs[-2] / hs[-1])


def _check_convergence(hs, values, exact, what):
    """FEM ``values`` on meshes ``hs`` approach ``exact``: within FINEST_RTOL, at an order in ORDER_RANGE."""
    err = np.asarray(values) / exact - 1.0
    assert np.all(np.diff(np.abs(err)) < 0), f"{what}: error must fall under refinement: {err}"
    assert abs(err[-1]) < FINEST_RTOL, f"{what}: finest mesh {err[-1]:.2e} from the closed form"
    order = _observed_order(hs, err)
    assert ORDER_RANGE[0] < order < ORDER_RANGE[1], f"{what}: observed order {order:.2f}, errors {err}"
    rich = truth.richardson(values, ratio=hs[0] / hs[1])
    assert abs(rich["value"] / exact - 1.0) < abs(err[-1]) / RICHARDSON_GAIN, f"{what}: Richardson {rich}"
    return err, order


def _uniform_loads(mesh, load_per_rest_area, mask=None):
    """``(n, 3) float`` consistent nodal loads of a vertical load per rest area, on the triangles in ``mask``."""
    share = load_per_rest_area * mesh.areas() / 3.0 * (1.0 if mask is None else mask)
    fe = np.zeros((mesh.n_triangles, 3, 3))
    fe[:, :, 2] = share[:, None]
    return TriangleAssembler(mesh.triangles, mesh.n_vertices).vector(fe)


def _stretched_rim(mesh, stretch=STRETCH):
    """Prescribed motion of the boundary: uniform radial stretch about the origin."""
    return {int(i): stretch * mesh.vertices[i] for i in mesh.boundary_vertices()}


def _shooting_hencky(nu):
    """Independent Foppl-Hencky solve: integrate S'' of Hencky's ODE from the centre, shoot on b0 = S(0).

    Returns ``(b0, c)``, ``w0 = c a (q a / E t)^(1/3)`` (the ODE as in :func:`msmtn_mj.truth.hencky`).
    """
    xi0 = 1e-6

    def rhs(xi, y):
        s, z, w = y  # z = 2 S + xi S'
        return [(z - 2 * s) / xi, -8 * xi / s**2, 2 * xi / s]

    def shoot(b0):
        y0 = [b0 - xi0**2 / b0**2, 2 * b0 - 4 * xi0**2 / b0**2, 0.0]
        s, z, w = solve_ivp(rhs, [xi0, 1.0], y0, rtol=1e-12, atol=1e-14).y[:, -1]
        return z - (1 + nu) * s, w

    b0 = brentq(lambda b: shoot(b)[0], 0.5, 5.0, xtol=1e-13)
    return b0, shoot(b0)[1]


def _centre_stress(mesh, x, material):
    """Mean in-plane Cauchy stress ``(sigma_1 + sigma_2) / 2`` (per thickness) of the triangles at vertex 0.

    The Green strain of each triangle from its three edges, ``dX^T E dX = (|dx|^2 - |dX|^2) / 2``; at the strains
    here (1e-3) the second Piola-Kirchhoff stress ``D E`` is the Cauchy stress to O(strain).
    """
    tris = mesh.triangles[np.any(mesh.triangles == 0, axis=1)]
    means = []
    for tri in tris:
        rows, rhs = [], []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            dX = mesh.vertices[tri[b]] - mesh.vertices[tri[a]]
            dx = x[tri[b]] - x[tri[a]]
            rows.append([dX[0] ** 2, dX[1] ** 2, dX[0] * dX[1]])
            rhs.append(0.5 * (dx @ dx - dX @ dX))
        e11, e22, g12 = np.linalg.solve(np.array(rows), np.array(rhs))  # g12 = 2 E12
        s = material.D @ np.array([e11, e22, g12])
        means.append(0.5 * (s[0] + s[1]))
    return float(np.mean(means))


# ---------------------------------------------------------------------------------------------- Hencky


def test_hencky_series_matches_literature_and_shooting():
    """The series' b0 and deflection coefficient match the published values and an independent shooting solve."""
    ref = truth.hencky(HENCKY_NU)
    assert abs(ref["b0"] - HENCKY_B0_LIT) < HENCKY_LIT_ATOL[0]
    assert abs(ref["deflection"] - HENCKY_C_LIT) < HENCKY_LIT_ATOL[1]
    for nu in (0.0, 0.3, 0.45):
        b0, c = _shooting_hencky(nu)
        ref = truth.hencky(nu)
        assert ref["b0"] == pytest.approx(b0, rel=SERIES_VS_SHOOTING_RTOL)
        assert ref["deflection"] == pytest.approx(c, rel=SERIES_VS_SHOOTING_RTOL)


def test_hencky_stress_satisfies_the_clamped_edge():
    """At the clamped edge the hoop strain vanishes: sigma_theta = nu sigma_r; at the centre they are equal."""
    kw = dict(radius=2.0, thickness=1e-3, young=1e5, poisson=HENCKY_NU, load=0.3)
    centre, edge = truth.hencky_stress(np.array([0.0, 2.0]), **kw)
    assert centre[1] == pytest.approx(centre[0], rel=1e-14)
    assert edge[1] == pytest.approx(HENCKY_NU * edge[0], rel=1e-10)
    assert truth.hencky_deflection(2.0, **kw) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.slow
def test_hencky_fem_converges_to_the_series(record_property):
    """Clamped disk, uniform vertical load: FEM centre deflection and stress converge to Hencky's."""
    mat = HENCKY_MATERIAL
    q = HENCKY_LOAD * mat.young * mat.thickness  # radius 1
    kw = dict(radius=1.0, thickness=mat.thickness, young=mat.young, poisson=HENCKY_NU, load=q)
    w_exact = truth.hencky_deflection(0.0, **kw)
    s_exact = truth.hencky_stress(0.0, **kw)[0]
    w, s = [], []
    for h in HENCKY_HS:
        mesh = Mesh.disk(1.0, h)
        u = solve_static(mesh, mat, fixed=mesh.boundary_vertices(), loads=_uniform_loads(mesh, q), model="fem")
        w.append(u[0, 2])
        s.append(_centre_stress(mesh, mesh.vertices + u, mat))
    err, order = _check_convergence(HENCKY_HS, w, w_exact, "Hencky deflection")
    s_err = s[-1] / s_exact - 1.0
    r = np.minimum(np.hypot(*mesh.vertices[:, :2].T), 1.0)  # Foppl's w is a function of the rest radius
    profile = np.max(np.abs(u[:, 2] - truth.hencky_deflection(r, **kw))) / w_exact
    record_property("hencky", {"errors": err.tolist(), "order": order, "stress_error": s_err, "profile": profile})
    assert profile < FINEST_RTOL, f"deflection profile {profile:.2e} from Hencky's"
    assert abs(s_err) < FINEST_RTOL, f"centre stress {s[-1]:.4g} vs Hencky {s_exact:.4g}"


# ---------------------------------------------------------------------------------------------- drum


@pytest.mark.parametrize("patch", [None, PATCH_FRACTION], ids=["uniform", "patch"])
def test_pretensioned_disk_deflection_converges_to_the_poisson_solution(patch, record_property):
    """A drum pre-tensioned by stretching its rim deflects under a small load as T lap w = -p predicts."""
    radius = STRETCH  # current radius
    p = DRUM_PRESSURE
    a = None if patch is None else patch * radius
    exact = truth.tensioned_disk_deflection(0.0, radius=radius, tension=DRUM_TENSION, load=p, patch_radius=a)
    w = []
    for h in DISK_HS:
        mesh = Mesh.disk(1.0, h)
        rim = _stretched_rim(mesh)
        if patch is None:  # follower pressure on the current area
            u = solve_static(mesh, DRUM_MATERIAL, fixed=[], prescribed=rim, pressure=p, model="fem")
        else:  # dead load on the triangles whose centroid is in the patch, per current area = STRETCH^2 rest area
            centroid = mesh.vertices[mesh.triangles].mean(axis=1)
            inside = np.hypot(centroid[:, 0], centroid[:, 1]) < patch
            loads = _uniform_loads(mesh, p * STRETCH**2, inside)
            u = solve_static(mesh, DRUM_MATERIAL, fixed=[], prescribed=rim, loads=loads, model="fem")
        w.append(u[0, 2])
    err, order = _check_convergence(DISK_HS, w, exact, f"drum ({'uniform' if patch is None else 'patch'})")
    r = np.minimum(np.hypot(*(mesh.vertices + u)[:, :2].T), radius)  # the closed form is in current radii
    deflection = truth.tensioned_disk_deflection(r, radius=radius, tension=DRUM_TENSION, load=p, patch_radius=a)
    profile = np.max(np.abs(u[:, 2] - deflection)) / exact
    record_property("drum", {"errors": err.tolist(), "order": order, "profile": profile})
    assert profile < FINEST_RTOL, f"deflection profile {profile:.2e} from the closed form"


def test_tensioned_disk_patch_solution_is_continuous_and_solves_poisson():
    """The piecewise closed form is continuous with its slope at r = a and satisfies (r w')' = -p r [r<a] / T."""
    kw = dict(radius=2.0, tension=3.0, load=0.7, patch_radius=0.8)
    a, eps = 0.8, 1e-7
    w = lambda r: truth.tensioned_disk_deflection(r, **kw)  # noqa: E731
    assert w(a - eps) == pytest.approx(w(a + eps), abs=eps)  # no jump: the slope is below 1 here
    assert (w(a) - w(a - eps)) / eps == pytest.approx((w(a + eps) - w(a)) / eps, rel=1e-5)
    r = np.array([0.3, 0.6, 1.2, 1.9])
    dr = 1e-4
    flux = lambda s: s * (w(s + dr / 2) - w(s - dr / 2)) / dr  # noqa: E731  r w'
    div = (flux(r + dr / 2) - flux(r - dr / 2)) / dr
    assert np.allclose(div, -0.7 * r * (r < a) / 3.0, atol=1e-5)
    assert w(2.0) == 0.0
    full = truth.tensioned_disk_deflection(r, radius=2.0, tension=3.0, load=0.7)
    assert np.allclose(full, 0.7 * (4.0 - r**2) / 12.0, rtol=1e-14)


# ---------------------------------------------------------------------------------------------- frequency


def _lowest_frequency(mesh, masses, x, free):
    """Lowest ``sqrt(w^2) / 2 pi`` of ``K(x) v = w^2 M v`` on the free vertices' dofs, and the mode's z share."""
    K = StVKFem(mesh, DRUM_MATERIAL).tangent(x)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    scale = sp.diags(1.0 / np.sqrt(np.repeat(masses, 3)[dofs]))
    A = (scale @ K[dofs][:, dofs] @ scale).tocsc()
    w2, v = spla.eigsh(A, k=1, sigma=0.0, which="LM")
    return math.sqrt(w2[0]) / (2.0 * math.pi), float(np.linalg.norm(v[2::3, 0]) / np.linalg.norm(v[:, 0]))


@pytest.mark.parametrize("shape", ["disk", "square"])
def test_pretensioned_membrane_frequency_converges_to_the_closed_form(shape, record_property):
    """Lowest eigenfrequency of the FEM tangent at the pre-stretched state with lumped masses, against c j01/2piR."""
    rho_t = DRUM_MATERIAL.density * DRUM_MATERIAL.thickness
    if shape == "disk":
        meshes, hs = [Mesh.disk(1.0, h) for h in DISK_HS], DISK_HS
        exact = truth.disk_frequency(radius=1.0, tension=DRUM_TENSION, areal_density=rho_t)
    else:
        meshes, hs = (
            [Mesh.grid(1.0, 1.0, n, n, diagonal="alternate") for n in SQUARE_CELLS],
            [1 / n for n in SQUARE_CELLS],
        )
        exact = truth.square_frequency(side=1.0, tension=DRUM_TENSION, areal_density=rho_t)
    f = []
    for mesh in meshes:
        u = solve_static(mesh, DRUM_MATERIAL, fixed=[], prescribed=_stretched_rim(mesh), model="fem")
        free = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices())
        freq, z_share = _lowest_frequency(mesh, lumped_masses(mesh, DRUM_MATERIAL), mesh.vertices + u, free)
        assert z_share > 1.0 - 1e-9, f"lowest mode is not transverse (z share {z_share})"
        f.append(freq)
    err, order = _check_convergence(hs, f, exact, f"{shape} frequency")
    record_property("frequency", {"shape": shape, "errors": err.tolist(), "order": order})


# ---------------------------------------------------------------------------------------------- Richardson


def test_richardson_recovers_a_known_power_law():
    """On v_h = v + C h^p (+ a higher term) the extrapolation returns v, p, and an error that bounds the miss."""
    hs = 0.3 / 2.0 ** np.arange(4)
    exact = truth.richardson(2.5 - 0.7 * hs**1.5)
    assert exact["value"] == pytest.approx(2.5, rel=1e-12)
    assert exact["order"] == pytest.approx(1.5, rel=1e-10)
    assert exact["error"] == pytest.approx(0.0, abs=1e-12)
    perturbed = truth.richardson(2.5 - 0.7 * hs**2 + 0.4 * hs**3)
    assert perturbed["order"] == pytest.approx(2.0, abs=0.2)
    assert abs(perturbed["value"] - 2.5) < perturbed["error"]
    three = truth.richardson((2.5 - 0.7 * hs**2)[:3], ratio=2.0)
    assert three["error"] == pytest.approx(abs(three["value"] - (2.5 - 0.7 * hs[2] ** 2)), rel=1e-12)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: truth.richardson([1.0, 2.0]), "at least 3"),
        (lambda: truth.richardson([1.0, 2.0, 1.5]), "monotonically"),
        (lambda: truth.richardson([1.0, 1.1, 1.3]), "monotonically"),
        (lambda: truth.richardson([1.0, 1.5, 1.6], ratio=1.0), "ratio"),
        (lambda: truth.hencky(0.5), "poisson"),
        (lambda: truth.hencky_deflection(1.5, radius=1.0, thickness=1.0, young=1.0, poisson=0.3, load=1.0), "r must"),
        (lambda: truth.tensioned_disk_deflection(0.0, radius=1.0, tension=1.0, load=1.0, patch_radius=2.0), "patch"),
        (lambda: truth.tensioned_disk_deflection(0.0, radius=1.0, tension=-1.0, load=1.0), "tension"),
        (lambda: truth.disk_frequency(radius=0.0, tension=1.0, areal_density=1.0), "radius"),
        (lambda: truth.square_frequency(side=1.0, tension=1.0, areal_density=float("nan")), "areal_density"),
    ],
)
def test_bad_input_is_refused_with_the_argument_named(call, message):
    """Unusable input raises ValueError naming the argument."""
    with pytest.raises(ValueError, match=message):
        call()
