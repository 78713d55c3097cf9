"""Tests for material.py."""

import math

import numpy as np
import pytest

from msmtn_mj import Material
from msmtn_mj.material import voigt_rotation


def test_isotropic_matrix_is_the_plane_stress_law():
    """D gives sigma_xx = E/(1-nu^2)(eps_xx + nu eps_yy) and tau = E/(2(1+nu)) gamma."""
    mat = Material(200.0, 0.3, 0.01, 1000.0)
    sig = mat.D @ np.array([1e-3, 2e-3, 3e-3])
    assert sig[0] == pytest.approx(200.0 / (1 - 0.09) * (1e-3 + 0.3 * 2e-3))
    assert sig[2] == pytest.approx(200.0 / (2 * 1.3) * 3e-3)
    assert mat.areal_density == pytest.approx(10.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(young=1.0, poisson=0.5), "poisson"),
        (dict(young=1.0, poisson=-1.0), "poisson"),
        (dict(young=1.0, poisson=0.7), "poisson"),
        (dict(young=1.0, poisson=float("nan")), "poisson"),
        (dict(young=0.0, poisson=0.3), "young"),
        (dict(young=-5.0, poisson=0.3), "young"),
        (dict(young=float("inf"), poisson=0.3), "young"),
        (dict(young=1.0, poisson=0.3, thickness=0.0), "thickness"),
        (dict(young=1.0, poisson=0.3, thickness=-1e-3), "thickness"),
        (dict(young=1.0, poisson=0.3, density=0.0), "density"),
        (dict(young=1.0, poisson=0.3, density=float("nan")), "density"),
    ],
)
def test_invalid_isotropic_values_are_rejected(kwargs, match):
    """Every out-of-range material parameter raises a ValueError that names it."""
    with pytest.raises(ValueError, match=match):
        Material(**kwargs)


@pytest.mark.parametrize(
    "D, match",
    [
        (np.eye(2), "shape"),
        (np.array([[1.0, 0.5, 0], [0.4, 1, 0], [0, 0, 1]]), "symmetric"),
        (np.array([[1.0, 2.0, 0], [2.0, 1, 0], [0, 0, 1]]), "positive definite"),
        (np.diag([1.0, 1.0, np.nan]), "NaN"),
    ],
)
def test_invalid_constitutive_matrix_is_rejected(D, match):
    """A constitutive matrix that is not a symmetric positive-definite 3x3 is refused."""
    with pytest.raises(ValueError, match=match):
        Material.from_matrix(D)


def test_orthotropic_at_zero_angle_and_isotropic_limit():
    """Orthotropic compliance is the textbook one; with E1 = E2, G = E/(2(1+nu)) it is isotropic at any angle."""
    e1, e2, g12, nu12 = 10.0, 2.0, 1.5, 0.3
    mat = Material.orthotropic(e1, e2, g12, nu12)
    compliance = np.array([[1 / e1, -nu12 / e1, 0], [-nu12 / e1, 1 / e2, 0], [0, 0, 1 / g12]])
    np.testing.assert_allclose(np.linalg.inv(mat.D), compliance, rtol=1e-12)
    iso = Material(3.0, 0.25)
    for angle in (0.0, 0.4, 1.3):
        rot = Material.orthotropic(3.0, 3.0, 3.0 / 2.5, 0.25, angle)
        np.testing.assert_allclose(rot.D, iso.D, rtol=1e-12, atol=1e-12)


def test_fibre_rotation_by_90_degrees_swaps_axes():
    """Rotating the fibre by 90 degrees swaps the xx and yy stiffnesses."""
    a = Material.orthotropic(10.0, 2.0, 1.5, 0.3, 0.0)
    b = Material.orthotropic(10.0, 2.0, 1.5, 0.3, math.pi / 2)
    assert b.D[0, 0] == pytest.approx(a.D[1, 1])
    assert b.D[1, 1] == pytest.approx(a.D[0, 0])
    assert voigt_rotation(0.3).shape == (3, 3)


def test_fibre_angle_has_the_right_sign():
    """A fibre at +30 degrees is stiff along +30 degrees (about E1) and soft along -30 degrees."""
    e1, e2 = 10.0, 1.0
    mat = Material.orthotropic(e1, e2, 0.5, 0.3, angle=math.radians(30.0))
    compliance = np.linalg.inv(mat.D)

    def modulus_along(deg):  # uniaxial stress sigma along direction deg: E = 1 / (n^T S n) in Voigt form
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        sig = np.array([c * c, s * s, c * s])
        return 1.0 / (sig @ compliance @ sig)

    assert modulus_along(30.0) == pytest.approx(e1, rel=1e-12)
    assert modulus_along(120.0) == pytest.approx(e2, rel=1e-12)
    assert modulus_along(-30.0) < 0.5 * e1


def test_orthotropic_rejects_inadmissible_poisson():
    """nu12 * nu21 >= 1 is not a positive-definite material."""
    with pytest.raises(ValueError, match="nu12"):
        Material.orthotropic(1.0, 1.0, 1.0, 1.2)


def test_triangle_matrices_put_the_fibre_on_the_membrane_axis():
    """Per-triangle D of an orthotropic material gives the same stress along global x on every triangle."""
    from msmtn_mj import Mesh
    from msmtn_mj.mesh.geometry import rest_coordinates, triangle_frames

    mesh = Mesh.grid(1.0, 1.0, 2, 2, diagonal="unionjack")
    mat = Material.orthotropic(10.0, 2.0, 1.5, 0.3, angle=0.0)
    d_tri = mat.triangle_matrices(mesh)
    _, axes, _ = triangle_frames(mesh.vertices[mesh.triangles])
    assert rest_coordinates(mesh.vertices, mesh.triangles).shape == (mesh.n_triangles, 3, 2)
    # a uniaxial global strain eps_xx = 1e-3, expressed in every triangle's frame (axes rows = local x, y)
    e_glob = np.diag([1e-3, 0.0])
    for dt, ax in zip(d_tri, axes):
        r = ax[:, :2]  # local axes in global xy
        e_loc = r @ e_glob @ r.T
        s_loc = dt @ np.array([e_loc[0, 0], e_loc[1, 1], 2 * e_loc[0, 1]])
        s_tensor = np.array([[s_loc[0], s_loc[2]], [s_loc[2], s_loc[1]]])
        s_glob = r.T @ s_tensor @ r
        np.testing.assert_allclose(s_glob[0, 0], mat.D[0, 0] * 1e-3, rtol=1e-12)
        np.testing.assert_allclose(s_glob[1, 1], mat.D[1, 0] * 1e-3, rtol=1e-12)
