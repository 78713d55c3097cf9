"""Tests for damping.py."""

import math

import numpy as np
import pytest

from msmtn_mj import Material, Mesh
from msmtn_mj.damping import StrainKinematics
from msmtn_mj.elastic.fem import LinearFem, StVKFem

#: Two formulas of the same quantity that differ in the order of floating-point operations.
ROUNDOFF_RTOL = 1e-10


def _rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@pytest.mark.parametrize("tilt", [0.0, math.asin(0.995), math.pi / 2], ids=["flat", "tilted", "yz-plane"])
def test_kinematics_uses_the_material_frame_of_the_elastic_models(tilt):
    """Strain energy and Kelvin-Voigt forces see an orthotropic material in the same frame as the FEM.

    The Kelvin-Voigt force at unit beta and rest is -K v with K the linear CST stiffness (independent code).
    """
    mat = Material.orthotropic(10.0, 1.0, 0.5, 0.3, angle=0.3, thickness=0.01)
    base = Mesh.grid(1.0, 1.0, 3, 3)
    mesh = Mesh(base.vertices @ _rot_y(tilt).T, base.triangles)
    rng = np.random.default_rng(0)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, mat.thickness, mat.D)
    x = mesh.vertices + 0.01 * rng.standard_normal(mesh.vertices.shape)
    assert kin.energy(x) == pytest.approx(StVKFem(mesh, mat).energy(x), rel=ROUNDOFF_RTOL)
    v = rng.standard_normal(mesh.vertices.shape)
    k = LinearFem(mesh, mat).tangent(mesh.vertices).toarray()
    np.testing.assert_allclose(
        kin.kelvin_voigt_forces(mesh.vertices, v, 1.0).ravel(),
        -k @ v.ravel(),
        atol=ROUNDOFF_RTOL * np.abs(k @ v.ravel()).max(),
    )
