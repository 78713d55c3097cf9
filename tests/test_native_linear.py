"""Tests for msmtn_mj/runtime/native/linear.py: the implicit step's two linear solvers give one trajectory."""

import mujoco
import numpy as np
import pytest
from helpers import implicit_square
from test_implicit_contact import _press, _pressed_drum
from test_native_implicit import MATERIAL, _scene

from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.loading import load_string
from msmtn_mj.runtime.native import install_native
from msmtn_mj.runtime.native import linear as nl
from msmtn_mj.runtime.native.implicit import NativeImplicitStep
from msmtn_mj.runtime.python.implicit import simulate


def test_auto_takes_the_envelope_for_small_membranes_and_the_sparse_factor_for_large_ones():
    """The threshold in free dofs, and names that are not solvers refused."""
    assert nl.choose("auto", nl.SPARSE_FROM_DOFS - 1) == "envelope"
    assert nl.choose("auto", nl.SPARSE_FROM_DOFS) == "sparse-ldl"
    assert nl.choose("envelope", 10**6) == "envelope" and nl.choose("sparse-ldl", 3) == "sparse-ldl"
    with pytest.raises(ValueError, match="solver must be"):
        nl.choose("cholmod", 100)


@pytest.mark.parametrize("solver", nl.SOLVERS)
def test_entry_finds_every_triangle_entry_where_pos_puts_it(solver):
    """``entry(lin, i, j)`` against the assembly map ``pos`` of each triangle's 9 x 9 block (either triangle)."""
    mesh = Mesh.grid(1.0, 1.0, 7, 5)
    index = np.full(mesh.n_vertices, -1)
    free = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices())
    index[free] = 3 * np.arange(len(free))
    pat, lin = nl.pattern(solver, mesh.triangles, index, mesh.vertices)
    checked = 0
    for e, tri in enumerate(mesh.triangles):
        for a in range(9):
            for b in range(9):
                ia, ib = index[tri[a // 3]], index[tri[b // 3]]
                if ia < 0 or ib < 0:
                    continue
                want = pat.pos[e, a, b] if pat.pos[e, a, b] >= 0 else pat.pos[e, b, a]
                assert nl.entry(lin, ia + a % 3, ib + b % 3) == want
                checked += 1
    assert checked > 1000
    far = (index[free[0]], index[free[-1]])  # opposite corners of the interior share no triangle
    assert nl.entry(lin, *far) == -1 or solver == "envelope"


def test_both_solvers_take_the_same_steps():
    """The point-loaded square through the Python step: the same forces to round-off, each solver named."""
    out = {}
    for solver in nl.SOLVERS:
        mesh, fixed, free, masses, kin, nat, _ = implicit_square("msmtn", MATERIAL, alpha=20.0)
        step = NativeImplicitStep(nat, kin, masses, free, alpha=20.0, solver=solver, vertices=mesh.vertices)
        assert step.solver == solver
        f_ext = np.zeros((mesh.n_vertices, 3))
        f_ext[mesh.vertex_nearest((0.0, 0.0)), 2] = 0.1
        out[solver] = simulate(step.effective_forces, mesh.vertices.copy(), np.zeros_like(mesh.vertices), masses,
                               free, 0.002, 30, f_ext)[0]  # fmt: skip
    moved = np.abs(out["envelope"] - mesh.vertices).max()
    assert moved > 1e-3
    assert np.abs(out["envelope"] - out["sparse-ldl"]).max() < 1e-9 * moved


def test_the_callback_reports_its_solver_and_memory_and_both_solvers_press_the_drum_alike():
    """In MuJoCo: ``implicit_stats()`` names the solver and its memory; one sphere press with either solver.

    The press of ``test_implicit_contact`` puts constraint rows in the Newton matrix.
    """
    finals = {}
    for solver in nl.SOLVERS:
        m, mems = load_string(_pressed_drum(0.002))
        d = mujoco.MjData(m)
        with install_native(m, mems, implicit=True, implicit_options={"solver": solver}) as installed:
            for _ in range(120):
                d.ctrl[:] = _press(d.time)
                mujoco.mj_step(m, d)
            stats = installed.implicit_stats()
            step = installed.bindings[0].implicit
        assert stats["solver"] == {"drum": solver} and stats["constrained"] > 0
        assert stats["memory_mb"]["drum"] == pytest.approx(step.memory_bytes() / 2**20)
        assert step.memory_bytes() > 8 * step.pattern.size
        finals[solver] = d.qpos.copy()
    assert np.abs(finals["envelope"] - finals["sparse-ldl"]).max() < 1e-9


def test_auto_picks_the_sparse_factor_on_a_large_square():
    """A 60 x 60 square (7,200 triangles, 10,443 free dofs): ``auto`` builds the sparse factor, smaller."""
    mesh, m, d, mems, _ = _scene(cells=60)
    with install_native(m, mems, implicit=True) as installed:
        step = installed.bindings[0].implicit
        assert step.solver == "sparse-ldl" and installed.implicit_stats()["solver"] == {"sq": "sparse-ldl"}
    envelope, _ = nl.pattern("envelope", mesh.triangles, step.sidx, mesh.vertices)
    assert step.pattern.nbytes < envelope.nbytes


def test_rollout_with_the_sparse_factor_and_contact_rows_equals_sequential_stepping():
    """Two threads through ``mujoco.rollout``, the sphere pressing the drum: each MjData its own factor and rows."""
    from helpers import jittered_states, sequential_states
    from mujoco import rollout

    m, mems = load_string(_pressed_drum(0.002))
    d = mujoco.MjData(m)
    nbatch, nstep = 3, 60
    initial = jittered_states(m, d, nbatch, np.random.default_rng(7), scale=1e-4)
    d.ctrl[:] = -0.03  # the servo's full press from the start (mj_setState keeps ctrl): contact within the run
    control = np.full((nbatch, nstep, m.nu), -0.03)
    with install_native(m, mems, implicit=True, implicit_options={"solver": "sparse-ldl"}) as installed:
        sequential = sequential_states(m, d, initial, nstep)  # d.ctrl stays at the press: rollout's control
        held = installed.implicit_stats()["constrained"]
        threads = [mujoco.MjData(m) for _ in range(2)]
        state, _ = rollout.rollout(m, threads, initial, control, nstep=nstep)
    assert held > 0
    assert np.abs(state - sequential).max() <= 1e-12 * max(1.0, np.abs(sequential).max())
