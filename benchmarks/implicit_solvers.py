"""Cost and memory of one solve of the implicit step's Newton matrix: envelope L D L^T against block-Jacobi PCG.

For square grids (boundary held) of about 2,000, 8,000, 20,000 and 100,000 triangles, the Newton matrix
``M / h^2 + K`` (lumped masses; ``K`` the CST tangent with compression dropped,
:func:`msmtn_mj.runtime.native.tangent.add_cst_tangent`) at a stretched, wrinkled state (``x`` scaled by
``(1.03, 1.02, 1)``, out-of-plane noise of 1 cm), at ``h`` = 2 ms and 20 ms. Per size and ``h`` (best of the
repeats, seconds):

- ``assemble``: zeroing the values, the mass diagonal and the tangent, into each structure;
- ``envelope``: :func:`~msmtn_mj.runtime.native.solve.envelope_factor` plus one
  :func:`~msmtn_mj.runtime.native.solve.envelope_solve` (RCM envelope, :mod:`msmtn_mj.runtime.native.solve`); ``env
  solve``: the solve alone, with a kept factor (the step's modified Newton reuses a factor while it earns its keep);
- ``pcg cold``: :func:`~block_pcg.block_jacobi` plus :func:`~block_pcg.pcg` from zero, to
  a relative residual of 1e-6; ``pcg warm``: the same from the solution of a right-hand side 1% away (the
  previous Newton iteration or step, roughly); ``cold 1e-2``: from zero to 1e-2, an inexact Newton
  forcing term (:func:`~block_pcg.forcing_term`); their iteration counts;
- memory per ``mjData`` (values and work vectors) of each, in MiB; the patterns (``pos`` maps and indices) are
  shared by all ``mjData`` of a model and listed apart.

The right-hand side is gravity on the lumped masses plus in-plane noise of the same size (a random vector is
the hard case for CG: all of the spectrum). Then the fitted exponent ``p`` of ``cost ~ n^p`` (least squares
in log-log, ``n`` the free dofs) of each column.

Material: E = 80000, nu = 0.4, t = 0.001, density 10 on the unit square (total mass 0.01).

With ``--scaling``, instead: the scaling table of the three solvers on squares of 2,000, 8,000, 20,000, 50,000
and 100,000 triangles at ``h`` = 2 ms, per size (best of the repeats):

- ``envelope``: the assembly, :func:`~msmtn_mj.runtime.native.solve.envelope_factor` and one
  :func:`~msmtn_mj.runtime.native.solve.envelope_solve`, apart; skipped above :data:`ENVELOPE_MAX_TRIANGLES` (at 100,000
  triangles its factor takes about 10 s and holds about 0.5 GiB, extrapolated with its exponents);
- ``sparse``: the supernodal nested-dissection ``L D L^T`` (:mod:`msmtn_mj.runtime.native.sparse_ldl`): the symbolic
  analysis (ordering, tree, supernodes, ``pos``; once per membrane), the assembly (as ``assemble`` above), the
  factor, one solve; ``nnz(L)`` in the
  nested-dissection and (for comparison, symbolic only) reverse Cuthill–McKee orders;
- ``pcg``: :func:`~block_pcg.block_jacobi` (its "factor") and :func:`~block_pcg.pcg` from
  zero to 1e-6, its iterations;
- memory per ``mjData`` of each (values and work vectors), in MiB; then the fitted exponents.

Usage: ``python benchmarks/implicit_solvers.py [--quick] [--sizes 2000,8000,...] [--scaling] [--cpu]``
(``--cpu``: time by the process's CPU time, on a machine shared with other work).
"""

# ruff: noqa: T201  (a benchmark script: printing its tables is its job)

from __future__ import annotations

import argparse
import time

import block_pcg as cg  # benchmarks/block_pcg.py, beside this script
import numpy as np

from msmtn_mj import Material, Mesh
from msmtn_mj.bench.settings import machine
from msmtn_mj.damping import StrainKinematics
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import tangent as nt
from msmtn_mj.runtime.native.solve import Envelope, envelope_factor, envelope_solve
from msmtn_mj.runtime.native.sparse_ldl import SparseLDL, sparse_ldl_factor, sparse_ldl_solve
from msmtn_mj.scene.spec import lumped_masses

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
SIZES = (2_000, 8_000, 20_000, 100_000)
TIMESTEPS = (0.002, 0.02)
CG_RTOL = 1e-6
CG_MAX_ITER = 20_000
MIB = 2.0**20
#: The timer (``--cpu``: the process's CPU time, for a shared machine whose other load would be counted).
clock = time.perf_counter
SCALING_SIZES = (2_000, 8_000, 20_000, 50_000, 100_000)
#: Largest square the scaling table factors by the envelope (its O(n^2) factor gets too slow beyond).
ENVELOPE_MAX_TRIANGLES = 60_000


def cells_for(triangles: int) -> int:
    """Cells per side of a square grid with about ``triangles`` triangles (2 per cell)."""
    return max(1, round(np.sqrt(triangles / 2)))


def best(fn, repeats: int) -> float:
    """Least seconds of ``repeats`` calls of ``fn`` (each call prepares its own input outside the timing)."""
    return min(fn() for _ in range(repeats))


def problem(cells: int):
    """Structures and inputs of one square: a dict of arrays."""
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    free = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices())
    sidx = np.full(mesh.n_vertices, -1, dtype=np.int32)
    sidx[free] = 3 * np.arange(len(free))
    kin = StrainKinematics(mesh.vertices, mesh.triangles, MATERIAL.thickness, MATERIAL.D)
    rng = np.random.default_rng(0)
    x = mesh.vertices * np.array([1.03, 1.02, 1.0])
    x[free, 2] += 0.01 * rng.standard_normal(len(free))
    mass = np.repeat(lumped_masses(mesh, MATERIAL)[free], 3)
    b = np.zeros((len(free), 3))
    b[:, 2] = -9.81 * mass[::3]
    b[:, :2] = 9.81 * mass[::3, None] * rng.standard_normal((len(free), 2))
    b = b.ravel()
    return dict(
        tri=np.ascontiguousarray(mesh.triangles.T, dtype=np.int32), x=x, mass=mass, b=b, rng=rng,
        kv=nk.kv_table(kin), dmat=np.ascontiguousarray(MATERIAL.D, dtype=np.float64).ravel(),
        env=Envelope.from_triangles(mesh.triangles, sidx), csr=cg.BlockCSR.from_triangles(mesh.triangles, sidx),
        triangles=mesh.n_triangles, mesh=mesh, sidx=sidx,
    )  # fmt: skip


def assemble(p, obj, mdiag, values) -> float:
    """Seconds to assemble ``M / h^2 + K`` into ``values`` of ``obj`` (an Envelope or a BlockCSR)."""
    t0 = clock()
    values[:] = 0.0
    values[obj.diag] += mdiag
    nt.add_cst_tangent(p["x"], p["tri"], p["kv"], p["dmat"], obj.pos, values, True)
    return clock() - t0


def measure(p, h: float, repeats: int) -> dict:
    """One row: seconds, iterations and bytes of each solver at timestep ``h``."""
    env, csr, b = p["env"], p["csr"], p["b"]
    n = len(b)
    mdiag = p["mass"] / h**2
    ve, vc = np.zeros(env.size), csr.zeros()
    row = dict(n=n, triangles=p["triangles"], h=h)
    row["asm_env"] = best(lambda: assemble(p, env, mdiag, ve), repeats)
    row["asm_cg"] = best(lambda: assemble(p, csr, mdiag, vc), repeats)
    factor, xe, work = np.zeros(env.size), np.zeros(n), np.zeros(n)

    def envelope():
        factor[:] = ve
        t0 = clock()
        row_, _ = envelope_factor(factor, env.first, env.rowptr)
        envelope_solve(factor, env.first, env.rowptr, env.perm, b, xe, work)
        assert row_ == -1
        return clock() - t0

    row["envelope"] = best(envelope, repeats)

    def kept():
        t0 = clock()
        envelope_solve(factor, env.first, env.rowptr, env.perm, b, xe, work)
        return clock() - t0

    row["env_solve"] = best(kept, repeats)
    near = np.zeros(n)  # the solution of a right-hand side 1% away (rms)
    db = 0.01 * np.sqrt(np.mean(b * b)) * p["rng"].standard_normal(n)
    envelope_solve(factor, env.first, env.rowptr, env.perm, b + db, near, work)
    cgwork, inv = csr.work()
    xc = np.zeros(n)

    def pcg(x0, rtol=CG_RTOL):
        def run():
            xc[:] = x0
            t0 = clock()
            cg.block_jacobi(vc, csr.dblock, inv)
            flag, iters, res = cg.pcg(vc, csr.indptr, csr.indices, inv, b, xc, rtol, 0.0, CG_MAX_ITER, cgwork)
            seconds = clock() - t0
            assert flag == cg.CG_CONVERGED, (flag, iters, res)
            row["_iters"] = iters
            return seconds

        return run

    row["cold"] = best(pcg(np.zeros(n)), repeats)
    row["it_cold"] = row.pop("_iters")
    row["err_cold"] = np.linalg.norm(xc - xe) / np.linalg.norm(xe)
    row["warm"] = best(pcg(near), repeats)
    row["it_warm"] = row.pop("_iters")
    row["loose"] = best(pcg(np.zeros(n), 1e-2), repeats)
    row["it_loose"] = row.pop("_iters")
    row["mem_env"] = (env.nbytes + 8 * n) / MIB  # the factor and the solve's work vector
    row["mem_cg"] = (csr.nbytes + csr.work_nbytes) / MIB
    row["pat_env"] = sum(a.nbytes for a in (env.perm, env.first, env.rowptr, env.pos, env.diag)) / MIB
    row["pat_cg"] = csr.pattern_nbytes / MIB
    return row


def timed(fn) -> float:
    """Seconds of one call of ``fn``."""
    t0 = clock()
    fn()
    return clock() - t0


def scaling_row(p, h: float, repeats: int, envelope: bool) -> dict:
    """One row of the scaling table: factor and solve seconds and bytes of the three solvers at timestep ``h``."""
    env, csr, b, mesh = p["env"], p["csr"], p["b"], p["mesh"]
    n = len(b)
    mdiag = p["mass"] / h**2
    row = dict(n=n, triangles=p["triangles"], h=h)
    t0 = clock()
    ldl = SparseLDL.from_triangles(mesh.triangles, p["sidx"], mesh.vertices)
    row["symbolic"] = clock() - t0
    row["nnz_nd"] = ldl.nnz
    row["nnz_rcm"] = SparseLDL.from_triangles(mesh.triangles, p["sidx"], mesh.vertices, ordering="rcm").nnz
    vs = ldl.zeros()
    row["asm_nd"] = best(lambda: assemble(p, ldl, mdiag, vs), repeats)
    fs, xs = ldl.zeros(), np.zeros(n)
    work = ldl.work()
    args = (ldl.sfirst, ldl.superptr, ldl.superrows, ldl.soff, ldl.updptr, ldl.upd, ldl.relrow, work)

    def factor_sparse():
        fs[:] = vs
        t0 = clock()
        bad, _ = sparse_ldl_factor(fs, *args)
        assert bad == -1
        return clock() - t0

    row["nd_factor"] = best(factor_sparse, repeats)
    solve = (fs, ldl.sfirst, ldl.superptr, ldl.superrows, ldl.soff, ldl.perm, b, xs, work)
    row["nd_solve"] = best(lambda: timed(lambda: sparse_ldl_solve(*solve)), repeats)
    row["mem_nd"] = (ldl.nbytes + work.nbytes) / MIB
    row["pat_nd"] = ldl.pattern_nbytes / MIB
    if envelope:
        ve = np.zeros(env.size)
        row["asm_env"] = best(lambda: assemble(p, env, mdiag, ve), repeats)
        fe, xe, ework = np.zeros(env.size), np.zeros(n), np.zeros(n)

        def factor_env():
            fe[:] = ve
            t0 = clock()
            bad, _ = envelope_factor(fe, env.first, env.rowptr)
            assert bad == -1
            return clock() - t0

        row["env_factor"] = best(factor_env, repeats)
        esolve = (fe, env.first, env.rowptr, env.perm, b, xe, ework)
        row["env_solve"] = best(lambda: timed(lambda: envelope_solve(*esolve)), repeats)
        row["mem_env"] = (env.nbytes + 8 * n) / MIB
        row["err_env"] = np.linalg.norm(xs - xe) / np.linalg.norm(xe)
        del ve, fe
    vc = csr.zeros()
    assemble(p, csr, mdiag, vc)
    cgwork, inv = csr.work()
    xc = np.zeros(n)
    row["pcg_setup"] = best(lambda: timed(lambda: cg.block_jacobi(vc, csr.dblock, inv)), repeats)

    def pcg():
        xc[:] = 0.0
        t0 = clock()
        flag, iters, res = cg.pcg(vc, csr.indptr, csr.indices, inv, b, xc, CG_RTOL, 0.0, CG_MAX_ITER, cgwork)
        seconds = clock() - t0
        assert flag == cg.CG_CONVERGED, (flag, iters, res)
        row["it_cg"] = iters
        return seconds

    row["pcg_solve"] = best(pcg, repeats)
    row["mem_cg"] = (csr.nbytes + csr.work_nbytes) / MIB
    row["err_cg"] = np.linalg.norm(xc - xs) / np.linalg.norm(xs)
    return row


def scaling(sizes, quick: bool) -> None:
    """Measure and print the scaling table (``h`` = 2 ms) and its fitted exponents."""
    h = TIMESTEPS[0]
    scaling_row(problem(4), h, 1, True)  # compile (or load from the cache)
    rows = []
    for triangles in sizes:
        p = problem(cells_for(triangles))
        repeats = 1 if quick else 2 if p["triangles"] > 50_000 else 5
        rows.append(scaling_row(p, h, repeats, p["triangles"] <= ENVELOPE_MAX_TRIANGLES))
        print(f"# done {rows[-1]['triangles']} triangles", flush=True)
    ms, skip = 1e3, "skipped"
    cols = ("tri", "dofs", "asm env", "env factor", "env solve", "MiB env", "nd symbolic", "asm nd", "nd factor",
            "nd solve", "MiB nd", "pat nd", "nnz(L) nd", "nnz(L) rcm", "pcg setup", "pcg solve", "it", "MiB cg",
            "err env", "err cg")  # fmt: skip
    print(f"\nscaling at h = {h * 1e3:g} ms (err: relative difference to the sparse solve)")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        env = "env_factor" in r
        print(f"| {r['triangles']} | {r['n']} | "
              + (f"{r['asm_env'] * ms:.2f} ms | {r['env_factor'] * ms:.1f} ms | {r['env_solve'] * ms:.2f} ms | "
                 f"{r['mem_env']:.1f} | " if env else f"{skip} | {skip} | {skip} | {skip} | ")
              + f"{r['symbolic']:.2f} s | {r['asm_nd'] * ms:.2f} ms | {r['nd_factor'] * ms:.1f} ms | "
              f"{r['nd_solve'] * ms:.2f} ms | "
              f"{r['mem_nd']:.1f} | {r['pat_nd']:.1f} | {r['nnz_nd']} | {r['nnz_rcm']} | "
              f"{r['pcg_setup'] * ms:.2f} ms | {r['pcg_solve'] * ms:.1f} ms | {r['it_cg']} | {r['mem_cg']:.2f} | "
              + (f"{r['err_env']:.1e} | " if env else f"{skip} | ")
              + f"{r['err_cg']:.1e} |")  # fmt: skip
    if len(rows) > 1:
        print("\nfitted exponent p of cost ~ n^p (n = free dofs; envelope over the sizes it ran):")
        keys = ("asm_env", "env_factor", "env_solve", "mem_env", "symbolic", "asm_nd", "nd_factor", "nd_solve",
                "mem_nd", "nnz_nd", "nnz_rcm", "pcg_solve", "mem_cg", "it_cg")  # fmt: skip
        fits = {}
        for k in keys:
            sel = [r for r in rows if k in r]
            if len(sel) > 1:
                fits[k] = exponent([r["n"] for r in sel], [max(r[k], 1e-12) for r in sel])
        print("  " + ", ".join(f"{k} {v:.2f}" for k, v in fits.items()))


def exponent(ns, ys) -> float:
    """Least-squares slope of ``log y`` against ``log n``."""
    return float(np.polyfit(np.log(ns), np.log(ys), 1)[0])


def main() -> None:
    """Measure every size and timestep, print the table and the fitted exponents."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="sizes 2,000 and 8,000 only, one repeat")
    parser.add_argument("--sizes", default=None, help="comma-separated triangle counts")
    parser.add_argument("--scaling", action="store_true", help="the scaling table: envelope, sparse ND, PCG")
    parser.add_argument("--cpu", action="store_true", help="time by the process's CPU time, not the wall clock")
    args = parser.parse_args()
    global clock
    clock = time.process_time if args.cpu else time.perf_counter
    sizes = (2_000, 8_000) if args.quick else SCALING_SIZES if args.scaling else SIZES
    if args.sizes:
        sizes = tuple(int(s) for s in args.sizes.split(","))
    info = machine()
    load = "" if info["load"] is None else ", load average " + " ".join(f"{x:.2f}" for x in info["load"])
    print(f"# {info['cpu']}, {info['cores']} cores{load}; numba {info['numba']}, numpy {info['numpy']}; "
          f"{'CPU' if args.cpu else 'wall'} time")  # fmt: skip
    if args.scaling:
        scaling(sizes, args.quick)
        return
    measure(problem(4), 0.002, 1)  # compile (or load from the cache)
    rows = []
    for triangles in sizes:
        p = problem(cells_for(triangles))
        repeats = 1 if args.quick or p["triangles"] > 50_000 else 3
        for h in TIMESTEPS:
            rows.append(measure(p, h, repeats))
            r = rows[-1]
            print(f"# done {r['triangles']} triangles at h = {h * 1e3:g} ms", flush=True)
    cols = ("tri", "dofs", "h ms", "asm env", "asm cg", "envelope", "env solve", "pcg cold", "it", "pcg warm", "it",
            "cold 1e-2", "it", "cg/env", "err", "MiB env", "MiB cg", "pat env", "pat cg")  # fmt: skip
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print(f"| {r['triangles']} | {r['n']} | {r['h'] * 1e3:g} | {r['asm_env'] * 1e3:.2f} ms | "
              f"{r['asm_cg'] * 1e3:.2f} ms | {r['envelope'] * 1e3:.1f} ms | {r['env_solve'] * 1e3:.2f} ms | "
              f"{r['cold'] * 1e3:.1f} ms | "
              f"{r['it_cold']} | {r['warm'] * 1e3:.1f} ms | {r['it_warm']} | {r['loose'] * 1e3:.1f} ms | "
              f"{r['it_loose']} | "
              f"{r['cold'] / r['envelope']:.2f} | "
              f"{r['err_cold']:.1e} | {r['mem_env']:.2f} | {r['mem_cg']:.2f} | {r['pat_env']:.2f} | "
              f"{r['pat_cg']:.2f} |")  # fmt: skip
    if len(sizes) > 1:
        print("\nfitted exponent p of cost ~ n^p (n = free dofs):")
        for h in TIMESTEPS:
            sel = [r for r in rows if r["h"] == h]
            ns = [r["n"] for r in sel]
            keys = ("envelope", "env_solve", "cold", "warm", "loose", "mem_env", "mem_cg")
            fits = {k: exponent(ns, [r[k] for r in sel]) for k in keys}
            fits["it_cold"] = exponent(ns, [max(r["it_cold"], 1) for r in sel])
            print(f"  h = {h * 1e3:g} ms: " + ", ".join(f"{k} {v:.2f}" for k, v in fits.items()))


if __name__ == "__main__":
    main()
