"""Speed of the native spring-model kernels and of the native passive callback against MuJoCo's flex.

Prints two tables (median over repeats, spread = min..max of the repeats):

1. kernel alone, ns per triangle, for every spring model (and the numpy reference of ``msmtn``), warm
   started along a smooth trajectory with the callback's settings (one Newton step per call);
2. microseconds per ``mj_step`` on the same square grid of vertex bodies (Euler, boundary pinned,
   sagging under gravity, timed after :data:`WARMUP_STEPS` steps): bare vertex bodies, + the native MSMTN
   callback (defaults: one Newton step per call), + MuJoCo's own membrane (flex dim 2,
   ``elastic2d="stretch"``), measured interleaved in one run, and the ratios to MuJoCo's flex.

3. the cost of the native callback's guard (``NativeForces(checks=...)``): microseconds per ``mj_step`` on the
   2,048-triangle square with the checks on and off, interleaved in one run, and their ratio.

4. (``--rubber``, alone) the rubber laws' native kernels (``fem-rubber``: neo-Hookean, Mooney-Rivlin, Gent,
   3-term Ogden) against ``msmtn`` on the same mesh and state (the square stretched by 1.3 x 1.1, curved, moving
   along a smooth path), interleaved in one run: ns per triangle of the forces (``runtime.native.kernels.accumulate``)
   and of the Newton matrix the implicit step assembles (the exact tangent:
   ``runtime.native.tangent.add_rubber_tangent``, ``msmtn``'s StVK CST ``add_cst_tangent``), each with its ratio to
   ``msmtn``.

Material: E = 80000, nu = 0.4, t = 0.001 on the unit square, total mass 0.01 (the rubber: ``Material.rubber`` of
the same small-strain stiffness, E = 3 mu_0 = 80000).

Usage: ``python benchmarks/native_speed.py [--quick] [--checks] [--rubber]`` (``--checks``: table 3 only,
``--rubber``: table 4 only).
"""

# ruff: noqa: T201  (a benchmark script: printing its tables is its job)

from __future__ import annotations

import argparse
import time
import warnings

import mujoco
import numpy as np
from numba import njit

from msmtn_mj import Material, Mesh, rubber
from msmtn_mj.bench import trade as bench
from msmtn_mj.damping import StrainKinematics
from msmtn_mj.elastic.forces import SPRING_MODELS, SpringModel
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.runtime import native
from msmtn_mj.runtime.divergence import COLLAPSED_AREA_RATIO
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.native import accumulate as na
from msmtn_mj.runtime.native import guard as ng
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import tangent as nt
from msmtn_mj.scene.spec import add_membrane

MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
KERNEL_SIZES = (200, 2_048, 20_000, 200_000)
STEP_SIZES = (200, 2_048, 20_000)
#: Stable explicit Euler step on 33 x 33 vertices of this material (MUJOCO_NOTES.md), scaled ~ 1 / n.
DT_33 = 0.219e-3
#: MjData arena of every model: MuJoCo's default grows ~ nv^2 without a flex (9 GB at 70 x 70 vertex
#: bodies) and fails to allocate at 100 x 100; all three variants get the same explicit size.
ARENA_BYTES = 256 * 2**20
#: Steps every model takes before it is timed.
WARMUP_STEPS = 300


def cells_for(triangles: int) -> int:
    """Cells per side of a square grid with about ``triangles`` triangles (2 per cell)."""
    return max(1, round(np.sqrt(triangles / 2)))


def machine() -> str:
    """One line naming the CPU, cores, load and versions (:func:`msmtn_mj.bench.trade.machine`)."""
    info = bench.machine()
    load = "" if info["load"] is None else ", load average " + " ".join(f"{x:.2f}" for x in info["load"])
    return (f"{info['cpu']}, {info['cores']} cores{load}; mujoco {info['mujoco']}, numba {info['numba']}, "
            f"numpy {info['numpy']}")  # fmt: skip


def repeat(fn, repeats: int, min_seconds: float) -> tuple[float, float, float]:
    """``(median, min, max)`` seconds per call of ``fn`` over ``repeats`` batches of at least ``min_seconds``."""
    fn()
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < min_seconds / 4 or n < 2:
        fn()
        n += 1
    per = (time.perf_counter() - t0) / n
    calls = max(1, int(min_seconds / per))
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls)
    return float(np.median(out)), float(min(out)), float(max(out))


def trajectory(mesh: Mesh, n: int, states: int = 16) -> list[np.ndarray]:
    """Positions along a smooth motion: strain ~1e-3, changing by ~1e-5 from one state to the next."""
    shape = (1e-3 / n) * np.random.default_rng(0).standard_normal(mesh.vertices.shape)
    return [mesh.vertices + shape * (1.0 + np.sin(0.01 * k)) for k in range(states)]


def kernel_table(sizes, repeats, min_seconds) -> None:
    """Table 1: ns per triangle of each kernel (``runtime.native.accumulate.accumulate`` called directly)."""
    cols = list(SPRING_MODELS) + ["numpy msmtn"]
    print("\n1. Kernel alone: ns per triangle, median (min..max); warm started along a smooth motion, one")
    print("   Newton step per call and the callback's tolerance (msmtn); numpy: SpringModel.forces")
    print("| triangles | " + " | ".join(cols) + " | msmtn re-solved per call |")
    print("|---|" + "---|" * (len(cols) + 1))
    for size in sizes:
        n = cells_for(size)
        mesh = Mesh.grid(1.0, 1.0, n, n)
        m = mesh.n_triangles
        xs = trajectory(mesh, n)
        order = list(range(len(xs))) + list(range(len(xs) - 2, 0, -1))  # back and forth: no jumps
        row, resolved = [], "-"
        for model in cols:
            if model.startswith("numpy") and size > 20_000:
                row.append("-")
                continue
            sm = SpringModel(mesh, MATERIAL, model.split()[-1])
            nat = native.NativeModel.from_spring_model(sm)
            nat.forces(xs[0])
            out = np.zeros(mesh.vertices.size)
            buf = np.zeros(nk.BUF_ROWS * nk.CHUNK)
            state = {"k": 0, "repaired": 0, "calls": 0}

            def call(nat=nat, sm=sm, model=model, out=out, buf=buf, state=state):
                x = xs[order[state["k"] % len(order)]]
                state["k"] += 1
                if model.startswith("numpy"):
                    sm.forces(x)
                    return
                _, rep, _, _ = na.accumulate(
                    x, nat.triangles, nat.constants, nat.bary, nat.st, nat.kind, 1, native.CALLBACK_TOL,
                    50, nat._target, out, buf,
                )  # fmt: skip
                state["repaired"] += rep
                state["calls"] += 1

            med, lo, hi = repeat(call, repeats, min_seconds)
            f = 1e9 / m
            row.append(f"{med * f:.1f} ({lo * f:.1f}..{hi * f:.1f})")
            if model == "msmtn":
                resolved = f"{state['repaired'] / state['calls']:.2f}"
        print(f"| {m:,} | " + " | ".join(row) + f" | {resolved} |")


def step_models(size: int):
    """The three models on one grid: bare bodies, the same (compiled again) for the callback, MuJoCo's flex.

    The callback is installed while all three run; it returns at once for the models that are not its own.
    """
    n = cells_for(size)
    mesh = Mesh.grid(1.0, 1.0, n, n)
    boundary = mesh.boundary_vertices()
    out = {}
    # MuJoCo warns that the flex "is not rigid and has no ... passive forces" at zero flex damping although
    # its stretch elasticity is on (MUJOCO_NOTES.md): spurious.
    warnings.filterwarnings("ignore", message="flex 'm' is not rigid")
    for name, model in (("bare", "msmtn"), ("native", "msmtn"), ("classic", "msmtn-classic"), ("flex", "mujoco-flex")):
        spec = mujoco.MjSpec()
        spec.option.timestep = 0.3 * DT_33 * 32 / n
        spec.memory = ARENA_BYTES
        add_membrane(spec, mesh, MATERIAL, name="m", model=model, fixed=boundary)
        out[name] = spec.compile()
    return mesh, out


def step_table(sizes, repeats, min_seconds) -> None:
    """Table 2: us per mj_step, interleaved, and ratios to MuJoCo's flex."""
    print(f"\n2. mj_step: us per step, median (min..max), Euler, boundary pinned, gravity, after {WARMUP_STEPS} steps")
    print("| triangles | bare vertex bodies | + native MSMTN | + native msmtn-classic | + MuJoCo flex | "
          "MSMTN / flex step | MSMTN / flex membrane cost | MSMTN / classic step |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for size in sizes:
        mesh, models = step_models(size)
        datas = {k: mujoco.MjData(m) for k, m in models.items()}
        classic = native.install_native(models["classic"], membranes_from_model(models["classic"]))
        with native.install_native(models["native"], membranes_from_model(models["native"])), classic:
            for key, m in models.items():  # let the sag start: the first steps of a drop re-solve more
                for _ in range(WARMUP_STEPS):
                    mujoco.mj_step(m, datas[key])
            runs = {k: [] for k in models}
            for _ in range(repeats):  # interleaved: every repeat times all three
                for key, m in models.items():
                    d = datas[key]
                    runs[key].append(repeat(lambda m=m, d=d: mujoco.mj_step(m, d), 1, min_seconds)[0])
        cells = {}
        for key, ts in runs.items():
            ts = 1e6 * np.asarray(ts)
            cells[key] = (np.median(ts), ts.min(), ts.max())
        fmt = {k: f"{v[0]:.1f} ({v[1]:.1f}..{v[2]:.1f})" for k, v in cells.items()}
        ratio = cells["native"][0] / cells["flex"][0]
        extra = (cells["native"][0] - cells["bare"][0]) / (cells["flex"][0] - cells["bare"][0])
        to_classic = cells["native"][0] / cells["classic"][0]
        print(f"| {mesh.n_triangles:,} | {fmt['bare']} | {fmt['native']} | {fmt['classic']} | {fmt['flex']} | "
              f"{ratio:.2f} | {extra:.2f} | {to_classic:.2f} |")  # fmt: skip


@njit(cache=False)
def _checks_loop(
    qpos, base, qadr, x, rest, memf, tri, guard, lim_area2, lim_stretch2, qfrc, target, save, reps, checks
):
    """``reps`` times what the guard adds to one membrane's call (``checks``), or only the positions (not)."""
    bad = 0
    for _ in range(reps):
        bad += ng._positions(qpos, base, qadr, x, rest, memf, checks)
        if checks:
            bad += ng._bad_triangles(x, tri, guard, lim_area2, lim_stretch2)
            ng._save(qfrc, target, save)
            bad += ng._nonfinite_force(qfrc, target)[0] + 1
    return bad


def checks_alone(forces, model, data, reps=2000) -> tuple[float, float]:
    """Microseconds per call of the checks of ``forces``'s first membrane, on and off, at ``data``'s state."""
    b = forces.bindings[0]
    rest, guard = ng._guard_table(model, b)
    memf = forces._memf[0]
    x, save = np.zeros((len(b.base), 3)), np.zeros((len(b.base), 3))
    lim = (COLLAPSED_AREA_RATIO**2, ng.MAX_EDGE_STRETCH**2)
    args = (data.qpos, b.base, b.qadr, x, rest, memf, b.triangles, guard, *lim, data.qfrc_passive, b.dofadr, save)
    out = []
    for checks in (True, False):
        assert _checks_loop(*args, 1, checks) == 0  # compiled, and the state passes
        t0 = time.perf_counter()
        _checks_loop(*args, reps, checks)
        out.append(1e6 * (time.perf_counter() - t0) / reps)
    return out[0], out[1]


def checks_table(size, repeats, min_seconds) -> None:
    """Table 3: us per mj_step with the guard's checks on and off (two compiled copies, interleaved)."""
    n = cells_for(size)
    mesh = Mesh.grid(1.0, 1.0, n, n)
    models = {}
    for name in ("bare", "checks on", "checks off"):
        spec = mujoco.MjSpec()
        spec.option.timestep = 0.3 * DT_33 * 32 / n
        spec.memory = ARENA_BYTES
        add_membrane(spec, mesh, MATERIAL, name="m", model="msmtn", fixed=mesh.boundary_vertices())
        models[name] = spec.compile()
    datas = {k: mujoco.MjData(m) for k, m in models.items()}
    on = native.install_native(models["checks on"], membranes_from_model(models["checks on"]), checks=True)
    off = native.install_native(models["checks off"], membranes_from_model(models["checks off"]), checks=False)
    with on, off:
        for key, m in models.items():
            for _ in range(WARMUP_STEPS):
                mujoco.mj_step(m, datas[key])
        runs = {k: [] for k in models}
        for _ in range(repeats):
            for key, m in models.items():
                d = datas[key]
                runs[key].append(1e6 * repeat(lambda m=m, d=d: mujoco.mj_step(m, d), 1, min_seconds)[0])
        on.check()
        alone = [checks_alone(on, models["checks on"], datas["checks on"]) for _ in range(repeats)]
    alone_on, alone_off = min(a[0] for a in alone), min(a[1] for a in alone)
    med = {k: float(np.median(v)) for k, v in runs.items()}
    low = {k: float(min(v)) for k, v in runs.items()}  # the least disturbed repeat: steadier on a loaded machine
    fmt = {k: f"{med[k]:.1f} ({low[k]:.1f}..{max(v):.1f})" for k, v in runs.items()}
    share = (low["checks on"] - low["checks off"]) / max(low["checks off"] - low["bare"], 1e-9)
    print("\n3. Guard of the native callback: us per mj_step, median (min..max), interleaved, Euler, gravity;")
    print("   ratios of the medians and (in brackets) of the minima")
    print("| triangles | bare vertex bodies | native, checks off | native, checks on | on / off step | "
          "checks / membrane cost (minima) |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    print(f"| {mesh.n_triangles:,} | {fmt['bare']} | {fmt['checks off']} | {fmt['checks on']} | "
          f"{med['checks on'] / med['checks off']:.3f} ({low['checks on'] / low['checks off']:.3f}) | "
          f"{share:.3f} |")  # fmt: skip
    print(f"   The checks alone (njit loop over one call's checks, least of {repeats} runs): "
          f"{alone_on - alone_off:.2f} us per call beyond gathering the positions ({alone_on:.2f} vs {alone_off:.2f} "
          f"us), {1e3 * (alone_on - alone_off) / mesh.n_triangles:.2f} ns per triangle, "
          f"{(alone_on - alone_off) / low['checks off']:.3f} of the step without checks (minimum)")  # fmt: skip


#: The rubber laws of table 4, all of the bench material's small-strain stiffness (mu_0 = E / 3); Gent's jm and the
#: Ogden ratios are natural rubber's (Gent 1996; Ogden 1972 on Treloar's data).
RUBBER_MU = MATERIAL.young / 3.0
_OGDEN_1972 = rubber.Ogden((0.63, 0.0012, -0.01), (1.3, 5.0, -2.0))  # MPa
RUBBER_LAWS = {
    "neo-Hookean": rubber.NeoHookean(RUBBER_MU),
    "Mooney-Rivlin": rubber.MooneyRivlin(RUBBER_MU / 2.2, 0.1 * RUBBER_MU / 2.2),
    "Gent": rubber.Gent(RUBBER_MU, 97.2),
    "Ogden (3 terms)": rubber.Ogden(
        tuple(RUBBER_MU / _OGDEN_1972.shear_modulus * np.array(_OGDEN_1972.mu)), _OGDEN_1972.alpha
    ),
}
RUBBER_SIZES = (2_048, 20_000)


def rubber_state(mesh: Mesh, n: int) -> list[np.ndarray]:
    """Positions along a smooth motion about the square stretched by 1.3 x 1.1 and curved (finite strain)."""
    base = mesh.vertices * np.array([1.3, 1.1, 1.0])
    base[:, 2] = 0.1 * (base[:, 0] ** 2 - base[:, 1] ** 2)
    return [base + (x - mesh.vertices) for x in trajectory(mesh, n)]


def rubber_models(mesh: Mesh) -> dict:
    """``{name: (NativeModel, tangent(x, pos, values))}``: ``msmtn`` on the rubber, then each of :data:`RUBBER_LAWS`."""
    mat = Material.rubber(RUBBER_LAWS["neo-Hookean"], thickness=MATERIAL.thickness, density=MATERIAL.density)
    kin = StrainKinematics(mesh.vertices, mesh.triangles, mat.thickness, mat.D)
    kv, dmat = nk.kv_table(kin), np.ascontiguousarray(kin.D, dtype=np.float64).ravel()
    msmtn = native.NativeModel.from_spring_model(SpringModel(mesh, mat, "msmtn"))
    out = {"msmtn": (msmtn, lambda x, pos, values: nt.add_cst_tangent(x, msmtn.triangles, kv, dmat, pos, values,
                                                                       False))}  # fmt: skip
    for name, law in RUBBER_LAWS.items():
        nat = native.NativeModel.from_hyperelastic(HyperelasticFem(mesh, Material.rubber(law, MATERIAL.thickness)))
        out[name] = (nat, lambda x, pos, values, nat=nat: nt.add_rubber_tangent(x, nat.triangles, nat.constants, pos,
                                                                                 values, False))  # fmt: skip
    return out


def rubber_table(sizes, repeats, min_seconds) -> list[dict]:
    """Table 4: ns per triangle of the rubber kernels and ``msmtn``'s, forces and tangent, interleaved.

    Returns:
        one ``{"triangles", "forces": {name: ns}, "tangent": {name: ns}}`` per size (medians).
    """
    print("\n4. Rubber laws (fem-rubber) against msmtn: ns per triangle, median (min..max), and the ratio of the")
    print("   medians to msmtn's, timed interleaved on the same mesh and state (stretch 1.3 x 1.1, curved, moving);")
    print("   forces: runtime.native.kernels.accumulate; tangent: the implicit step's exact element matrices")
    rows = []
    for size in sizes:
        n = cells_for(size)
        mesh = Mesh.grid(1.0, 1.0, n, n)
        m = mesh.n_triangles
        xs = rubber_state(mesh, n)
        models = rubber_models(mesh)
        out, buf = np.zeros(mesh.vertices.size), np.zeros(nk.BUF_ROWS * nk.CHUNK)
        pos = np.arange(81 * m, dtype=np.int64).reshape(m, 9, 9)  # each element's own block: no assembly
        values = np.zeros(81 * m)
        calls = {}
        for name, (nat, tangent) in models.items():
            nat.forces(xs[0])
            state = {"k": 0}

            def force(nat=nat, state=state):
                state["k"] += 1
                na.accumulate(xs[state["k"] % len(xs)], nat.triangles, nat.constants, nat.bary, nat.st, nat.kind, 1,
                              native.CALLBACK_TOL, 50, nat._target, out, buf)  # fmt: skip

            def matrix(tangent=tangent, state=state):
                state["k"] += 1
                tangent(xs[state["k"] % len(xs)], pos, values)

            calls[name] = {"forces": force, "tangent": matrix}
        runs = {(name, part): [] for name in models for part in ("forces", "tangent")}
        for _ in range(repeats):  # interleaved: every repeat times every kernel
            for (name, part), ts in runs.items():
                ts.append(1e9 * repeat(calls[name][part], 1, min_seconds)[0] / m)
        row = {"triangles": m}
        for part in ("forces", "tangent"):
            med = {name: float(np.median(runs[(name, part)])) for name in models}
            row[part] = med
            cells = [f"{med[k]:.1f} ({min(runs[(k, part)]):.1f}..{max(runs[(k, part)]):.1f}), "
                     f"{med[k] / med['msmtn']:.2f}x" for k in models]  # fmt: skip
            if part == "forces" and not rows:
                print("| triangles | part | " + " | ".join(models) + " |")
                print("|---|---|" + "---|" * len(models))
            print(f"| {m:,} | {part} | " + " | ".join(cells) + " |")
        rows.append(row)
    return rows


def main() -> None:
    """Run the tables (``--checks``: table 3 only, ``--rubber``: table 4 only)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes and shorter timings")
    parser.add_argument("--checks", action="store_true", help="only the cost of the guard's checks (table 3)")
    parser.add_argument("--rubber", action="store_true", help="only the rubber laws against msmtn (table 4)")
    args = parser.parse_args()
    repeats, min_seconds = (3, 0.05) if args.quick else (7, 0.2)
    print(f"Machine: {machine()}")
    if args.checks:
        checks_table(2_048, 3 * repeats, min_seconds)
        return
    if args.rubber:
        rubber_table(RUBBER_SIZES[:1] if args.quick else RUBBER_SIZES, repeats, min_seconds)
        return
    t0 = time.perf_counter()
    native.NativeModel.from_spring_model(SpringModel(Mesh.grid(1, 1, 1, 1), MATERIAL)).forces(
        Mesh.grid(1, 1, 1, 1).vertices
    )
    print(f"JIT / cache load: kernels {native.compile_seconds()['kernels']:.2f} s "
          f"(first call {time.perf_counter() - t0:.2f} s)")  # fmt: skip
    kernel_table(KERNEL_SIZES[:3] if args.quick else KERNEL_SIZES, repeats, min_seconds)
    step_table(STEP_SIZES[:2] if args.quick else STEP_SIZES, repeats, min_seconds)
    checks_table(2_048, repeats, min_seconds)
    print(f"\nCallback cfunc compile / cache load: {native.compile_seconds()['callback']:.2f} s")


if __name__ == "__main__":
    main()
