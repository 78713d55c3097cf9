"""Assertion helpers shared by the tests."""

import mujoco
import numpy as np


def assert_close(actual, expected, rtol, what=""):
    """Max-norm agreement relative to the largest entry of ``expected``: one helper for every comparison."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    scale = max(float(np.abs(expected).max()), 1e-300)
    err = float(np.abs(actual - expected).max()) / scale
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"


def fd_gradient(fun, x, h=1e-6):
    """Central-difference gradient of the scalar ``fun`` at ``x`` (any shape), shaped like ``x``."""
    g = np.zeros(x.size)
    for i in range(x.size):
        d = np.zeros(x.size)
        d[i] = h
        g[i] = (fun(x + d.reshape(x.shape)) - fun(x - d.reshape(x.shape))) / (2 * h)
    return g.reshape(x.shape)


def fd_jacobian(fun, x, h=1e-6):
    """Central-difference Jacobian ``(fun.size, x.size)`` of the array function ``fun`` at ``x``."""
    cols = []
    for i in range(x.size):
        d = np.zeros(x.size)
        d[i] = h
        cols.append((fun(x + d.reshape(x.shape)) - fun(x - d.reshape(x.shape))).ravel() / (2 * h))
    return np.stack(cols, axis=1)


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
    from msmtn_mj.runtime.native import NativeModel
    from msmtn_mj.runtime.native.implicit import NativeImplicitStep
    from msmtn_mj.scene.spec import lumped_masses

    material = material or Material(80000.0, 0.4, 0.001, 10.0)
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    fixed = mesh.boundary_vertices()
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    masses = lumped_masses(mesh, material)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, material.thickness, material.D)
    nat = NativeModel.from_spring_model(SpringModel(mesh, material, model))
    step = NativeImplicitStep(nat, kin, masses, free, vertices=mesh.vertices, **options)
    return mesh, fixed, free, masses, kin, nat, step


#: The state that rollout tests compare (``mj_getState``/``mj_setState``).
FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def jittered_states(model, data, nbatch: int, rng, scale: float = 0.002) -> np.ndarray:
    """``(nbatch, nstate)`` full physics states: reset, then ``scale`` times a standard normal on every ``qpos``."""
    initial = np.zeros((nbatch, mujoco.mj_stateSize(model, FULL_STATE)))
    for b in range(nbatch):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = scale * rng.standard_normal(model.nq)
        mujoco.mj_getState(model, data, initial[b], FULL_STATE)
    return initial


def sequential_states(model, data, initial, nstep: int, *, forward: bool = False) -> np.ndarray:
    """``(nbatch, nstep, nstate)`` states after each ``mj_step`` from each initial state (then ``mj_forward``)."""
    out = np.zeros((len(initial), nstep, initial.shape[1]))
    for b in range(len(initial)):
        mujoco.mj_setState(model, data, initial[b], FULL_STATE)
        for s in range(nstep):
            mujoco.mj_step(model, data)
            if forward:
                mujoco.mj_forward(model, data)
            mujoco.mj_getState(model, data, out[b, s], FULL_STATE)
    return out
