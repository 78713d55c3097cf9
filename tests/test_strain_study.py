"""Tests for elastic/strain_study.py and the ``msmtn-mj strain-study`` command."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import minimize

from msmtn_mj.elastic import strain_study as ss

#: C4 + Green springs against StVK, relative to tA/2 |D| |E|^2 (an upper bound of the energy): round-off.
_EXACT_RTOL = 1e-10
#: The 170-degree triangle's springs (|k| ~ 2.5e4 E t on an area of 0.022) cancel to an energy about 1e6 times
#: smaller than their terms, so round-off alone reaches ~1e-10 there (measured 1.1e-10 worst of 100 random F).
_EXACT_RTOL_170 = 1e-9
#: The C2 fit at nu = 1/3 is exact up to the round-off of a 9x6 least-squares solve.
_FIT_ATOL = 1e-12
#: Central differences with h = 1e-3 on a smooth function: truncation ~h^2 f'''' ~ 1e-6.
_FD_RTOL = 1e-5


def _D(nu):
    """Plane-stress matrix of E = 1, written out here (independent of the module)."""
    c = 1.0 / (1.0 - nu * nu)
    return c * np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])


def _stvk(rest, x, D):
    """StVK CST energy of one triangle from its corners, t = 1: (A/2) E : D : E in Voigt form."""
    dX = np.column_stack([rest[1] - rest[0], rest[2] - rest[0]])
    F = np.column_stack([x[1] - x[0], x[2] - x[0]]) @ np.linalg.inv(dX)
    E = 0.5 * (F.T @ F - np.eye(2))
    e = np.array([E[0, 0], E[1, 1], 2.0 * E[0, 1]])
    area = 0.5 * abs(np.linalg.det(dX))
    return 0.5 * area * e @ D @ e, 0.5 * area * np.linalg.norm(D, 2) * e @ e


def _random_gradients(rng, n):
    """``n`` random deformation gradients with positive determinant, stretches up to about 2."""
    out = []
    while len(out) < n:
        F = np.eye(2) + 0.4 * rng.standard_normal((2, 2))
        if np.linalg.det(F) > 0.2:
            out.append(F)
    return np.array(out)


@pytest.mark.parametrize("shape", ss.SHAPES)
def test_c4_green_equals_stvk_for_every_shape_and_nu(shape):
    """L2 + C4 with MSMTN's constants is the StVK CST energy for random deformations, every nu."""
    rng = np.random.default_rng(1)
    for nu in ss.POISSON:
        rest = ss.shape_corners(shape)
        tri = ss.make_triangles(np.repeat(rest[None], 20, axis=0), _D(nu)[None])
        F = _random_gradients(rng, 20)
        x = np.einsum("nij,aj->nai", F, rest) + rng.standard_normal((20, 1, 2))  # plus a translation
        w = ss.energy("L2", "C4", tri, x)[0]
        for n in range(20):
            ref, scale = _stvk(rest, x[n], _D(nu))
            rtol = _EXACT_RTOL_170 if shape == "obtuse170" else _EXACT_RTOL
            assert abs(w[n] - ref) <= rtol * scale, (shape, nu, n)


def test_c2_exact_at_one_third_and_misses_at_point_three():
    """C2's affine springs obey the Cauchy relation D01 = D22: exact at nu = 1/3, a closed-form misfit at 0.3."""
    rng = np.random.default_rng(2)
    rest = ss.shape_corners("right")
    F = _random_gradients(rng, 10)
    x = np.einsum("nij,aj->nai", F, rest)
    for nu in (1.0 / 3.0, 0.3):
        D = _D(nu)
        tri = ss.make_triangles(np.repeat(rest[None], 10, axis=0), D[None])
        w = ss.energy("L2", "C2", tri, x)[0]
        errors = [abs(w[n] - _stvk(rest, x[n], D)[0]) / _stvk(rest, x[n], D)[1] for n in range(10)]
        # the best matrix with K01 = K22 has both at (2 D01 + D22) / 3: Frobenius distance sqrt(2/3) |D01 - D22|
        expected = np.sqrt(2.0 / 3.0) * abs(D[0, 1] - D[2, 2]) / np.linalg.norm(D)
        assert abs(tri.affine_misfit[0] - expected) <= _FIT_ATOL
        if nu == 0.3:
            assert tri.affine_misfit[0] > 0.02 and max(errors) > 1e-3
        else:
            assert tri.affine_misfit[0] <= _FIT_ATOL and max(errors) <= _EXACT_RTOL


def _independent_l1c1(rest, x, tri):
    """L1 + C1 energy of one triangle from spring lengths, slaves placed by scipy from the affine point."""
    k = tri.k[0]
    total = 0.0
    for e, (a, b) in enumerate([(0, 1), (1, 2), (2, 0)]):
        total += 0.5 * k[e] * (np.linalg.norm(x[b] - x[a]) - np.linalg.norm(rest[b] - rest[a])) ** 2
    bary = np.array([[4, 4, 1], [1, 4, 4], [4, 1, 4]]) / 9.0
    for m in range(3):
        lengths = [np.linalg.norm(rest[a] - bary[m] @ rest) for a in range(3)]

        def f(y, lengths=lengths):
            return sum((np.linalg.norm(y - x[a]) - lengths[a]) ** 2 for a in range(3))

        y = minimize(f, bary[m] @ x, method="BFGS", options={"gtol": 1e-12}).x
        total += 0.5 * k[3 + m] * f(y)
    return total


def test_l1_c1_energy_goes_negative_on_the_obtuse_triangle():
    """L1 + C1 has negative energy at 20 % equibiaxial compression of the 120-degree triangle, nu = 0.45.

    The energy is recomputed from the spring lengths with slaves placed independently (scipy from the affine point).
    """
    rest = ss.shape_corners("obtuse120")
    tri = ss.make_triangles(rest[None], _D(0.45)[None])
    x = 0.8 * rest[None]
    w, residual = ss.energy("L1", "C1", tri, x)
    ref = _independent_l1c1(rest, x[0], tri)
    assert residual[0] <= ss.SLAVE_TOL
    assert abs(w[0] - ref) <= 1e-8 * np.abs(tri.k).max()
    assert ref < -0.1 * tri.area[0]  # StVK's energy there is +0.1 A E t: far from a round-off sign


def test_l1_c1_tangent_indefinite_on_the_obtuse_triangle_where_stvk_is_not():
    """L1 + C1's tangent is indefinite at 2 % equibiaxial stretch (120 degrees, nu = -0.5), StVK's is not.

    The negative curvature is checked by a second difference of the independent energy along its eigenvector.
    """
    rest = ss.shape_corners("obtuse120")
    tri = ss.make_triangles(rest[None], _D(-0.5)[None])
    F = 1.02 * np.eye(2)[None]
    hess = ss.stretch_hessian(lambda i, sub, x: ss.energy("L1", "C1", sub, x)[0], tri, F)[0]
    eig, vec = np.linalg.eigh(hess)
    assert eig[0] < -ss.PSD_RTOL * np.abs(eig).max()
    h = 1e-3
    d = np.einsum("k,kij->ij", vec[:, 0], ss.STRETCH_BASIS)
    energies = [_independent_l1c1(rest, rest @ (F[0] + t * d).T, tri) for t in (-h, 0.0, h)]
    assert (energies[0] - 2 * energies[1] + energies[2]) / h**2 < 0.5 * eig[0]
    ref = ss.stretch_hessian(lambda i, sub, x: ss.stvk_energy(sub, x), tri, F)[0]
    assert np.linalg.eigvalsh(ref)[0] > 0


def test_fd_hessian_matches_an_analytic_hessian():
    """The batched central-difference Hessian agrees with the exact Hessian of f = sin(z0) z1^2 + exp(z2) z0."""
    z = np.random.default_rng(3).standard_normal((5, 3))

    def f(p):
        return np.sin(p[:, 0]) * p[:, 1] ** 2 + np.exp(p[:, 2]) * p[:, 0]

    exact = np.zeros((5, 3, 3))
    exact[:, 0, 0] = -np.sin(z[:, 0]) * z[:, 1] ** 2
    exact[:, 1, 1] = 2 * np.sin(z[:, 0])
    exact[:, 2, 2] = np.exp(z[:, 2]) * z[:, 0]
    exact[:, 0, 1] = exact[:, 1, 0] = 2 * np.cos(z[:, 0]) * z[:, 1]
    exact[:, 0, 2] = exact[:, 2, 0] = np.exp(z[:, 2])
    fd = ss.fd_hessian(f, z, 1e-3)
    assert np.abs(fd - exact).max() <= _FD_RTOL * np.abs(exact).max()


def test_stretch_hessian_at_rest_is_the_cst_stiffness():
    """At F = I the rotation-free Hessian of StVK is A t B^T D B, B taking (dU11, dU22, dU12) to (e11, e22, 2 e12)."""
    rest = ss.shape_corners("sliver20")
    D = _D(0.3)
    tri = ss.make_triangles(rest[None], D[None])
    hess = ss.stretch_hessian(lambda i, sub, x: ss.stvk_energy(sub, x), tri, np.eye(2)[None])[0]
    B = np.diag([1.0, 1.0, 2.0])
    exact = tri.area[0] * B.T @ D @ B
    assert np.abs(hess - exact).max() <= _FD_RTOL * np.abs(exact).max()


@pytest.mark.parametrize("cond", ["C1", "C3", "C4"])
def test_every_law_has_the_cst_stiffness_at_rest(cond):
    """With MSMTN's constants every law under C1, C3 and C4 has the CST stiffness A t B^T D B at rest (small strain)."""
    B = np.diag([1.0, 1.0, 2.0])
    for shape in ("equilateral", "right", "sliver20", "obtuse120"):
        D = _D(0.3)
        tri = ss.make_triangles(ss.shape_corners(shape)[None], D[None])
        exact = tri.area[0] * B.T @ D @ B
        for law in ss.LAWS:
            hess = ss.stretch_hessian(lambda i, sub, x, law=law: ss.energy(law, cond, sub, x)[0], tri, np.eye(2)[None])
            # the identification's springs reach |k| ~ 70 E t on the 120-degree triangle: FD round-off ~1e-16 k / h^2
            assert np.abs(hess[0] - exact).max() <= 1e-5 * np.abs(tri.k).max(), (shape, law)


def test_linear_condensation_places_slaves_at_the_exact_equilibrium_to_first_order():
    """C3's slave (eq. 11 in the convected frame) differs from C1's exact slave by O(strain^2), not O(strain)."""
    rest = ss.shape_corners("right")
    tri = ss.make_triangles(rest[None], _D(0.3)[None])
    d = np.array([[0.7, 0.3], [0.3, -0.4]])
    gaps = []
    for eps in (1e-2, 5e-3):
        R = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])  # a rotation: objectivity too
        x = (rest @ (R @ (np.eye(2) + eps * d)).T)[None]
        gaps.append(np.abs(ss.slave_positions("C3", "L1", tri, x)[0] - ss.exact_slaves("L1", tri, x)[0]).max())
    assert 3.0 < gaps[0] / gaps[1] < 5.0  # halving the strain quarters the gap


def test_exact_slaves_are_stationary_and_converge_on_hard_paths():
    """C1's minimiser converges on compression and shear of every shape, to stationary points of the objective.

    Stationary: a finite-difference gradient of the slave objective vanishes there.
    """
    s = np.linspace(0.05, 0.5, 10)
    for path in ("compression", "shear"):
        F = ss.path_gradient(path, s, np.full_like(s, 0.3))
        for shape in ss.SHAPES:
            tri = ss.make_triangles(np.repeat(ss.shape_corners(shape)[None], len(s), axis=0), _D(0.3)[None])
            x = np.einsum("nij,naj->nai", F, tri.rest)
            for law in ss.LAWS:
                y, residual = ss.exact_slaves(law, tri, x)
                assert residual.max() <= ss.SLAVE_TOL, (path, shape, law)
                n, m, h = len(s) - 1, 1, 1e-6
                lengths = tri.slave_len[n, m]

                def f(p, law=law, n=n, lengths=lengths):
                    dist = np.linalg.norm(p - x[n], axis=1)
                    return 0.5 * np.sum(ss.spring_strain(law, dist, lengths)[0] ** 2)

                grad = [(f(y[n, m] + h * e) - f(y[n, m] - h * e)) / (2 * h) for e in np.eye(2)]
                assert np.abs(grad).max() <= 1e-6 * lengths.mean()


def test_bad_subsets_are_named():
    """An unknown shape, law or an out-of-range Poisson ratio is a ValueError naming the argument."""
    with pytest.raises(ValueError, match="shapes"):
        ss.run_study(shapes=("hexagon",))
    with pytest.raises(ValueError, match="laws"):
        ss.run_study(laws=("L9",))
    with pytest.raises(ValueError, match="poisson"):
        ss.run_study(poisson=(0.5,))


@pytest.mark.slow
def test_cli_json_runs_from_another_folder(tmp_path):
    """``msmtn-mj strain-study --json --shape equilateral`` runs outside the repository and prints the records."""
    out = subprocess.run(
        [sys.executable, "-m", "msmtn_mj.app.cli", "strain-study", "--json", "--shape", "equilateral"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    result = json.loads(out.stdout)
    assert len(result["models"]) == len(ss.LAWS) * len(ss.CONDENSATIONS) * len(ss.PATHS)
    green_c4 = [r for r in result["models"] if r["model"] == "L2+C4"]
    assert all(abs(r["err@0.1"]) < 1e-9 and r["first_indefinite"] is None and not r["negative"] for r in green_c4)
    from msmtn_mj.app.strain_study import format_report, verdict

    assert verdict(result).startswith("Verdict: L2+C4")
    assert "L2+C4" in format_report(result)


def test_cli_rejects_an_unknown_shape():
    """A bad ``--shape`` ends with status 2 and one error line."""
    out = subprocess.run(
        [sys.executable, "-m", "msmtn_mj.app.cli", "strain-study", "--shape", "hexagon"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2 and "--shape" in out.stderr and len(out.stderr.splitlines()) == 1
