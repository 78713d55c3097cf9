"""Assertion helpers shared by the tests."""

import numpy as np


def assert_close(actual, expected, rtol, what=""):
    """Max-norm agreement relative to the largest entry of ``expected``: one helper for every comparison."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    scale = max(float(np.abs(expected).max()), 1e-300)
    err = float(np.abs(actual - expected).max()) / scale
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"


def dense_envelope(env, values):
    """The symmetric matrix held in an envelope's ``values``, in system numbering (rebuilt entry by entry)."""
    n = len(env.first)
    a = np.zeros((n, n))
    for r in range(n):
        for j, c in enumerate(range(env.first[r], r + 1)):
            a[r, c] = a[c, r] = values[env.rowptr[r] + j]
    return a[np.ix_(env.perm, env.perm)]


def implicit_square(model="msmtn", material=None, cells=6, **options):
    """The unit square grid, boundary held, packed for the native implicit step (``options`` of the step).

    Returns ``(mesh, fixed, free, masses, kinematics, native model, NativeImplicitStep)``; the material defaults
    to the paper's square (total mass 0.01).
    """
    from msmtn_mj import Material, Mesh, SpringModel
    from msmtn_mj.damping import StrainKinematics
    from msmtn_mj.native import NativeModel
    from msmtn_mj.native.implicit import NativeImplicitStep
    from msmtn_mj.scene.spec import lumped_masses

    material = material or Material(80000.0, 0.4, 0.001, 10.0)
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    fixed = mesh.boundary_vertices()
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    masses = lumped_masses(mesh, material)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, material.thickness, material.D)
    nat = NativeModel.from_spring_model(SpringModel(mesh, material, model))
    return mesh, fixed, free, masses, kin, nat, NativeImplicitStep(nat, kin, masses, free, **options)
