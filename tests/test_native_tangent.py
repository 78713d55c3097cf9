"""Tests for runtime/native/tangent.py: the Newton matrices of the native implicit step against independent tangents."""

import numpy as np
import pytest
from helpers import assert_close, dense_envelope, implicit_square

from msmtn_mj import Material, SpringModel
from msmtn_mj.elastic.fem import StVKFem
from msmtn_mj.runtime.native import tangent as nt

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)  # the paper's square: total mass 0.01


def _setup(model="msmtn", material=MATERIAL):
    return implicit_square(model, material)


def _assemble(x, nat, step, mdiag, values, cst):
    env = step.envelope
    nt.assemble(x, nat.triangles, nat.constants, nat.st, nat.kind, step.kv, step.dmat, env.pos, env.diag, mdiag,
                values, cst)  # fmt: skip


@pytest.mark.parametrize("model", ["msmtn", "vangelder", "lloyd"])
def test_spring_tangent_is_the_reference_tangent(model):
    """With the slaves converged, the assembled exact tangent is SpringModel.tangent.

    The slaves' Schur complement included, on a stretched and perturbed grid.
    """
    mesh, fixed, free, masses, kin, nat, step = _setup(model)
    rng = np.random.default_rng(0)
    x = mesh.vertices * np.array([1.03, 1.01, 1.0])
    x[free] += 0.01 * rng.standard_normal((len(free), 3))
    nat.forces(x)  # the slaves at x (the reference solve)
    values = np.zeros(step.envelope.size)
    _assemble(x, nat, step, np.zeros(3 * len(free)), values, cst=False)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    ref = SpringModel(mesh, MATERIAL, model)
    ref.forces(x)
    expected = ref.tangent(x).toarray()[np.ix_(dofs, dofs)]
    assert_close(dense_envelope(step.envelope, values), expected, 1e-10, f"{model} tangent")


@pytest.mark.parametrize("orthotropic", [False, True])
def test_newton_matrix_is_the_stvk_fem_tangent_plus_mass_in_tension(orthotropic):
    """Stretched (every stress positive), the assembled matrix is StVKFem's tangent plus the mass diagonal."""
    ortho = Material.orthotropic(e1=9e4, e2=3e4, g12=1.2e4, nu12=0.3, angle=0.4, thickness=0.001, density=10.0)
    material = ortho if orthotropic else MATERIAL
    mesh, fixed, free, masses, kin, nat, step = _setup(material=material)
    x = mesh.vertices * np.array([1.03, 1.02, 1.0])
    x[free, 2] += 0.01 * np.random.default_rng(0).standard_normal(len(free))
    mdiag = np.random.default_rng(1).uniform(1.0, 2.0, 3 * len(free))
    values = np.zeros(step.envelope.size)
    _assemble(x, nat, step, mdiag, values, cst=True)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    fem = StVKFem(mesh, material)
    assert np.all(np.linalg.eigvalsh(_stress_tensors(fem, x)) > 0.0)  # the projection is inactive here
    expected = fem.tangent(x).toarray()[np.ix_(dofs, dofs)] + np.diag(mdiag)
    assert_close(dense_envelope(step.envelope, values), expected, 1e-12, "Newton matrix")


def _stress_tensors(fem, x):
    s = fem.stress(x)
    return np.stack([np.stack([s[:, 0], s[:, 2]], 1), np.stack([s[:, 2], s[:, 1]], 1)], 1)


def test_newton_matrix_drops_compression_and_stays_positive_definite():
    """Compressed, StVK's tangent is indefinite; the Newton matrix keeps only the tensile geometric stiffness."""
    mesh, fixed, free, masses, kin, nat, step = _setup()
    x = mesh.vertices * np.array([0.9, 1.05, 1.0])  # compressed along x, stretched along y
    values = np.zeros(step.envelope.size)
    zero = np.zeros(3 * len(free))
    _assemble(x, nat, step, zero, values, cst=True)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    fem_k = StVKFem(mesh, MATERIAL).tangent(x).toarray()[np.ix_(dofs, dofs)]
    ours = dense_envelope(step.envelope, values)
    assert np.linalg.eigvalsh(fem_k).min() < -1e-3 * np.abs(fem_k).max()
    assert np.linalg.eigvalsh(ours).min() > -1e-12 * np.abs(ours).max()
    # StVK's tangent with each stress tensor's negative eigenvalues set to zero (numpy's eigh), independently
    fem = StVKFem(mesh, MATERIAL)
    stress = fem._stress_tensor

    def positive(strain):
        w, q = np.linalg.eigh(stress(strain))
        return np.einsum("mij,mj,mkj->mik", q, np.maximum(w, 0.0), q)

    fem._stress_tensor = positive
    expected = fem.tangent(x).toarray()[np.ix_(dofs, dofs)]
    assert_close(ours, expected, 1e-12, "projected tangent")
