"""Tests for volume_control.py: rubber inflated through its pressure maximum, against independent solutions.

The clamped circular membrane is checked against an axisymmetric membrane solution written here (a shooting solve of
the equilibrium ODEs, hand-derived strain-energy derivatives, nothing from the package), the closed spherical balloon
against its closed form.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from msmtn_mj import Material, Mesh, rubber
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.loads import pressure_forces
from msmtn_mj.statics import ConvergenceError
from msmtn_mj.volume_control import _volume_hessian, enclosed_volume, solve_volume, volume_gradient

#: The issue's bar for the fine mesh against the independent solutions.
_INFLATION_RTOL = 0.01
#: CST membranes converge in the pressure at second order in h (the inscribed polygon's area too): the fitted slope
#: of log(error) over log(h) on three meshes halving h lies within this of 2.
_ORDER_SLACK = 0.3
#: Central differences of the volume, step 1e-6 of the size: truncation ~1e-12, round-off ~eps / 1e-6.
_FD_STEP, _FD_RTOL = 1e-6, 1e-7
#: The shooting solve: its integration tolerance leaves ~1e-9 in the pressure, far below the FE errors compared.
_ODE_RTOL = 1e-11


# --- the independent axisymmetric solution -----------------------------------------------------------------------


def _neo_hookean(mu):
    """``(W_1, W_2, W_11, W_12)`` of ``W = mu/2 (l1^2 + l2^2 + l1^-2 l2^-2 - 3)`` (per rest volume)."""

    def w(l1, l2):
        j2 = 1.0 / (l1 * l2) ** 2
        return mu * (l1 - j2 / l1), mu * (l2 - j2 / l2), mu * (1.0 + 3.0 * j2 / l1**2), 2.0 * mu * j2 / (l1 * l2)

    return w


def _mooney_rivlin(c1, c2):
    """The same for ``W = c1 (I1 - 3) + c2 (I2 - 3)``, ``I2 = l1^-2 + l2^-2 + l1^2 l2^2``."""

    def w(l1, l2):
        w1 = 2 * c1 * (l1 - l1**-3 * l2**-2) + 2 * c2 * (-(l1**-3) + l1 * l2**2)
        w2 = 2 * c1 * (l2 - l2**-3 * l1**-2) + 2 * c2 * (-(l2**-3) + l2 * l1**2)
        w11 = 2 * c1 * (1 + 3 * l1**-4 * l2**-2) + 2 * c2 * (3 * l1**-4 + l2**2)
        w12 = 4 * c1 * l1**-3 * l2**-3 + 4 * c2 * l1 * l2
        return w1, w2, w11, w12

    return w


def _shoot(w, lam0, p, r0=1e-6):
    r"""Integrate the axisymmetric membrane from the pole out to the rest radius 1; returns ``(lambda_2(1) - 1, y)``.

    Rest radius ``R``, meridional and hoop stretches ``l1, l2`` (``r = l2 R``), slope angle ``theta``; per unit rest
    thickness the meridional and hoop nominal tensions are ``W_1, W_2`` and the true ones ``t1 = W_1 / l2``,
    ``t2 = W_2 / l1``. Equilibrium along the meridian, :math:`(R W_1)' = W_2 \cos\theta`, and normal to it,
    :math:`t_1 \kappa_1 + t_2 \kappa_2 = p` with :math:`\kappa_1 = \theta' / l_1`,
    :math:`\kappa_2 = \sin\theta / r`; ``y = (l1, l2, theta, pole height, volume)``.
    """

    def rhs(rr, y):
        l1, l2, th = y[0], y[1], y[2]
        w1, w2, w11, w12 = w(l1, l2)
        dl2 = (l1 * np.cos(th) - l2) / rr
        dl1 = (w2 * np.cos(th) - w1 - rr * w12 * dl2) / (rr * w11)
        dth = (p * l1 * l2 - w2 * np.sin(th) / rr) / w1
        return [dl1, dl2, dth, l1 * np.sin(th), np.pi * (l2 * rr) ** 2 * l1 * np.sin(th)]

    def runaway(rr, y):  # the profile closes on itself or folds over: pressure too high for this pole stretch
        return min(y[1] - 0.05, np.pi - y[2])

    runaway.terminal = True
    slope = p * lam0 * lam0 / (2.0 * w(lam0, lam0)[0])  # theta ~ slope R at the pole (equal stretches)
    sol = solve_ivp(rhs, (r0, 1.0), [lam0, lam0, slope * r0, 0.0, 0.0], method="DOP853", rtol=_ODE_RTOL,
                    atol=1e-13, events=runaway)  # fmt: skip
    if sol.status == 1:
        return -1.0, None
    return sol.y[1, -1] - 1.0, sol.y[:, -1]


def _axisymmetric(w, lam0, guess):
    """``(pressure, pole height, volume)`` of the clamped unit disk (unit thickness) at pole stretch ``lam0``."""
    lo, hi = 0.8 * guess, 1.25 * guess
    while _shoot(w, lam0, lo)[0] <= 0.0:
        lo *= 0.5
    while _shoot(w, lam0, hi)[0] > 0.0:
        hi *= 1.5
    p = brentq(lambda q: _shoot(w, lam0, q)[0], lo, hi, xtol=1e-13, rtol=1e-13)
    y = _shoot(w, lam0, p)[1]
    return p, y[3], y[4]


# --- the FE inflation ----------------------------------------------------------------------------------------------


def _inflate_disk(law, h, volumes):
    """Clamped unit disk of ``law`` (unit thickness) at ``volumes``: ``(pressures, pole stretches, pole heights)``."""
    mesh = Mesh.disk(1.0, h)
    mat = Material.rubber(law, thickness=1.0)
    x0 = np.column_stack([mesh.vertices[:, :2], np.zeros(mesh.n_vertices)])
    x0[:, 2] = 0.3 * (1.0 - np.sum(x0[:, :2] ** 2, axis=1))  # a flat membrane has no stiffness across its plane
    path = solve_volume(mesh, mat, volumes, fixed=mesh.boundary_vertices(), x0=x0)
    fan = np.flatnonzero((mesh.triangles == 0).any(axis=1))  # vertex 0 is the centre
    lam3 = HyperelasticFem(mesh, mat).thickness_stretch
    poles = np.array([np.mean(lam3(x)[fan] ** -0.5) for x in path.positions])  # equal stretches: l3 = l0^-2
    return path.pressures, poles, path.positions[:, 0, 2]


def _check_disk(law, w, volumes, compare, meshes):
    """FE against the shooting solve at the pole stretches the FE reached; returns the errors per mesh."""
    errors = []
    for h in meshes:
        p, poles, heights = _inflate_disk(law, h, volumes)
        idx = [int(np.argmin(np.abs(volumes - v))) for v in compare]
        err = []
        for i in idx:
            p_ref, z_ref, v_ref = _axisymmetric(w, poles[i], p[i])
            err.append(abs(p[i] / p_ref - 1.0))
            if h == meshes[-1]:
                assert abs(v_ref / volumes[i] - 1.0) < _INFLATION_RTOL, f"volume at pole stretch {poles[i]:.4f}"
                assert abs(heights[i] / z_ref - 1.0) < _INFLATION_RTOL, f"pole height at pole stretch {poles[i]:.4f}"
        errors.append(max(err))
        last = p
    top = int(np.argmax(last))
    assert 0 < top < len(volumes) - 1, "the path must rise through a pressure maximum and fall past it"
    assert errors[-1] < _INFLATION_RTOL, f"fine mesh pressure error {errors[-1]:.3g}"
    return np.array(errors)


@pytest.mark.slow
def test_clamped_disk_neo_hookean_through_the_pressure_maximum_converges_at_second_order():
    """Neo-Hookean clamped disk: pressure vs pole stretch within 1 % past the maximum, error O(h^2) on three meshes."""
    volumes = np.linspace(0.5, 4.0, 8)  # the maximum (p a / mu t = 1.87) is near V = 2.9
    meshes = (0.2, 0.1, 0.05)
    errors = _check_disk(rubber.NeoHookean(1.0), _neo_hookean(1.0), volumes, (1.0, 2.5, 4.0), meshes)
    order = np.polyfit(np.log(meshes), np.log(errors), 1)[0]
    assert abs(order - 2.0) < _ORDER_SLACK, f"observed order {order:.2f}, errors {errors}"


@pytest.mark.slow
def test_clamped_disk_mooney_rivlin_through_the_pressure_maximum():
    """Mooney-Rivlin (c2 = c1 / 50) clamped disk: pressure vs pole stretch within 1 % before, at and past the max."""
    c1 = 0.5 / 1.02
    volumes = np.linspace(0.5, 5.5, 11)  # the maximum (p = 1.98) is near V = 3.3
    errors = _check_disk(rubber.MooneyRivlin(c1, 0.02 * c1), _mooney_rivlin(c1, 0.02 * c1), volumes,
                         (1.0, 3.5, 5.5), (0.1, 0.05))  # fmt: skip
    assert 3.0 < errors[0] / errors[1] < 5.0  # second order: halving h divides the error by about 4


# --- the closed spherical balloon ----------------------------------------------------------------------------------


def _icosphere(level):
    """Unit icosphere ``(vertices, triangles)``, outward counter-clockwise, ``20 * 4^level`` triangles."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=float)  # fmt: skip
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
                  [6, 2, 10], [8, 6, 7], [9, 8, 1]])  # fmt: skip
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(level):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(f)
        ab, bc, ca = (len(v) + inv.ravel()[k * m : (k + 1) * m] for k in range(3))
        v = np.vstack([v, mid])
        f = np.vstack([np.column_stack([f[:, 0], ab, ca]), np.column_stack([ab, f[:, 1], bc]),
                       np.column_stack([ca, bc, f[:, 2]]), np.column_stack([ab, bc, ca])])  # fmt: skip
    return v, f


def _balloon(level):
    """Icosphere with vertex 0 at the south pole and vertex 1 in the xz plane; the six rigid motions held."""
    v, f = _icosphere(level)
    a, south = v[0], np.array([0.0, 0.0, -1.0])
    k = np.cross(a, south)
    s, c = np.linalg.norm(k), a @ south
    k /= s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    v = v @ (np.eye(3) + s * kx + (1 - c) * kx @ kx).T  # Rodrigues: vertex 0 to the south pole
    phi = -np.arctan2(v[1, 1], v[1, 0])
    v = v @ np.array([[np.cos(phi), -np.sin(phi), 0], [np.sin(phi), np.cos(phi), 0], [0, 0, 1]]).T
    north = int(np.argmin(np.linalg.norm(v - [0.0, 0.0, 1.0], axis=1)))
    # statically determinate: the south pole whole, the north pole's x and y, vertex 1's y
    return Mesh(v, f), [0], [3 * north, 3 * north + 1, 4]


def test_spherical_balloon_neo_hookean_pressure_maximum_at_the_closed_form_stretch():
    r"""A closed neo-Hookean balloon peaks at the stretch of the closed form, within 1 %, with its pressure.

    A thin sphere of rest radius ``R``, thickness ``t``, stretched uniformly by ``l``: ``W = 4 pi R^2 t w(l, l)``
    and ``V = 4/3 pi R^3 l^3``, so :math:`p = dW/dV = \frac{2 \mu t}{R}(l^{-1} - l^{-7})`, maximal where
    :math:`l^{-2} = 7 l^{-8}`, at :math:`l = 7^{1/6} = 1.3831`.
    """
    mu, t = 1.0, 0.01
    mesh, fixed, held = _balloon(3)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    lams = np.array([1.1, 1.2, 1.3, 1.34, 1.36, 1.38, 1.40, 1.42, 1.5, 1.8])
    path = solve_volume(mesh, Material.rubber(rubber.NeoHookean(mu), thickness=t), v0 * lams**3, fixed=fixed,
                        held_dofs=held)  # fmt: skip
    closed = 2.0 * mu * t * (1.0 / lams - lams**-7.0)
    assert np.abs(path.pressures / closed - 1.0).max() < _INFLATION_RTOL
    near = slice(3, 8)  # a cubic through the five points around the top
    fit = np.polynomial.Polynomial.fit(lams[near], path.pressures[near], 3)
    peak = [r.real for r in fit.deriv().roots() if abs(r.imag) < 1e-12 and 1.34 <= r.real <= 1.42]
    assert len(peak) == 1 and abs(peak[0] / 7.0 ** (1.0 / 6.0) - 1.0) < _INFLATION_RTOL, f"peak at {peak}"
    p_max = 2.0 * mu * t * (7.0 ** (-1.0 / 6.0) - 7.0 ** (-7.0 / 6.0))
    assert abs(fit(peak[0]) / p_max - 1.0) < _INFLATION_RTOL


def test_spherical_balloon_mooney_rivlin_snap_through_traced_to_5x_stretch():
    r"""A Mooney-Rivlin balloon through its pressure maximum and minimum to 5x stretch, on its closed form within 1 %.

    :math:`p = \frac{4 t}{R}(l^{-1} - l^{-7})(c_1 + c_2 l^2)` rises, falls and rises again for :math:`c_2 < 0.21 c_1`:
    under pressure control the balloon snaps from the maximum to the far rising branch; under volume control the
    falling branch between is traced, and the balloon stays spherical.
    """
    c1, c2, t = 0.4, 0.04, 0.01
    mesh, fixed, held = _balloon(3)
    v0 = enclosed_volume(mesh.vertices, mesh.triangles)
    lams = np.array([1.2, 1.4, 1.8, 2.5, 3.0, 3.5, 4.2, 5.0])
    path = solve_volume(mesh, Material.rubber(rubber.MooneyRivlin(c1, c2), thickness=t), v0 * lams**3, fixed=fixed,
                        held_dofs=held)  # fmt: skip
    closed = 4.0 * t * (1.0 / lams - lams**-7.0) * (c1 + c2 * lams**2)
    rises = np.sign(np.diff(path.pressures))
    assert list(rises) == [1, -1, -1, -1, 1, 1, 1], "a maximum near 1.5 and a minimum near 3"
    assert np.abs(path.pressures / closed - 1.0).max() < _INFLATION_RTOL
    x = path.positions[-1]
    radius = np.linalg.norm(x - x.mean(axis=0), axis=1)
    assert radius.std() < 1e-3 * radius.mean()


# --- the volume and its derivatives, input checks -----------------------------------------------------------------


def test_volume_gradient_and_hessian_match_finite_differences():
    """volume_gradient is dV/dx and _volume_hessian its derivative (central differences on a warped disk)."""
    mesh = Mesh.disk(1.0, 0.4)
    rng = np.random.default_rng(0)
    x = np.column_stack([mesh.vertices[:, :2], np.zeros(mesh.n_vertices)]) + 0.1 * rng.standard_normal(
        (mesh.n_vertices, 3)
    )
    g = volume_gradient(x, mesh.triangles)
    from msmtn_mj.elastic.fem import TriangleAssembler

    hess = _volume_hessian(x, mesh.triangles, TriangleAssembler(mesh.triangles, mesh.n_vertices)).toarray()
    fd_g, fd_h = np.zeros(x.size), np.zeros_like(hess)
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp.flat[i] += _FD_STEP
        xm.flat[i] -= _FD_STEP
        fd_g[i] = (enclosed_volume(xp, mesh.triangles) - enclosed_volume(xm, mesh.triangles)) / (2 * _FD_STEP)
        fd_h[:, i] = (volume_gradient(xp, mesh.triangles) - volume_gradient(xm, mesh.triangles)).ravel() / (
            2 * _FD_STEP
        )
    assert np.abs(g.ravel() - fd_g).max() < _FD_RTOL * np.abs(fd_g).max()
    assert np.abs(hess - fd_h).max() < _FD_RTOL * np.abs(fd_h).max()
    assert np.abs(hess - hess.T).max() == 0.0


def test_pressure_times_the_volume_gradient_is_the_follower_pressure():
    """On a closed mesh p dV/dx is pressure_forces at every vertex (the multiplier is the pressure)."""
    v, f = _icosphere(1)
    x = v * np.array([1.0, 1.3, 0.8]) + 0.02 * np.random.default_rng(1).standard_normal(v.shape)
    assert np.abs(2.5 * volume_gradient(x, f) - pressure_forces(x, f, 2.5)).max() < 1e-14


def test_bad_input_is_refused_by_name():
    """Volumes, held dofs and x0 of the wrong form are refused naming the argument; a collapse names the volume."""
    mesh = Mesh.disk(1.0, 0.5)
    mat = Material.rubber(rubber.NeoHookean(1.0))
    fixed = mesh.boundary_vertices()
    with pytest.raises(ValueError, match="volumes"):
        solve_volume(mesh, mat, [], fixed=fixed)
    with pytest.raises(ValueError, match="volumes"):
        solve_volume(mesh, mat, [np.nan], fixed=fixed)
    with pytest.raises(ValueError, match="held_dofs"):
        solve_volume(mesh, mat, [0.1], fixed=fixed, held_dofs=[3 * mesh.n_vertices])
    with pytest.raises(ValueError, match="x0"):
        solve_volume(mesh, mat, [0.1], fixed=fixed, x0=np.zeros((2, 3)))
    x0 = np.column_stack([mesh.vertices[:, :2], 0.3 * (1.0 - np.sum(mesh.vertices[:, :2] ** 2, axis=1))])
    gent = Material.rubber(rubber.Gent(1.0, 0.5))  # the chain limit I1 - 3 < 0.5 caps the stretch near 1.2
    with pytest.raises(ConvergenceError, match="no equilibrium found at volume"):
        solve_volume(mesh, gent, [3.0], fixed=fixed, x0=x0)
