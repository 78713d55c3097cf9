"""How native MSMTN scales (``msmtn-mj bench``'s scale section): cost per triangle, memory, threads.

:func:`scale_records` steps a square grid of 200 to 200,000 triangles (:func:`scale_scene`) with the native
callback (:func:`msmtn_mj.runtime.native.install_native`) and without any callback, both from the same state of a sag
under gravity, and runs ``mujoco.rollout`` on 1 and on 2 threads with the native callback.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import time
import tracemalloc
from dataclasses import dataclass

import mujoco
import numpy as np

from msmtn_mj.bench.cases import ARENA_BYTES, MATERIAL, cells_for, passive_callback
from msmtn_mj.bench.settings import Settings, machine
from msmtn_mj.elastic.forces import SpringModel
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.native import CALLBACK_TOL, Binding, NativeModel, install_native

#: Damping that pins the boundary vertices of :func:`scale_scene` (1/s: implicit, so any size is stable).
PIN_DAMPING = 1e12
#: Fraction of the Euler limit (``0.746 ms`` at 10 x 10 cells, ~ 1 / cells) the scale scenes step at.
SCALE_DT_FRACTION = 0.5
_DT_10_CELLS = 0.746e-3


@dataclass(eq=False)
class ScaleScene:
    """A square grid of vertex bodies with the native MSMTN callback bound to it (:func:`scale_scene`).

    Attributes:
        mesh: the grid.
        model: the compiled model.
        data: its data.
        binding: the native callback's :class:`~msmtn_mj.runtime.native.Binding`.
    """

    mesh: Mesh
    model: mujoco.MjModel
    data: mujoco.MjData
    binding: object
    installed: object | None = None

    def forces(self):
        """Context manager stepping with the native MSMTN callback (and no other callback).

        While entered, :attr:`installed` is the :class:`~msmtn_mj.runtime.native.NativeForces` (its ``stats()``).
        """
        stack = contextlib.ExitStack()
        stack.enter_context(passive_callback(None))
        self.installed = stack.enter_context(install_native(self.model, [self.binding]))
        return stack


def scale_scene(triangles: int) -> ScaleScene:
    """The unit square of about ``triangles`` triangles as MuJoCo vertex bodies, for timing at any size.

    :func:`~msmtn_mj.scene.spec.add_membrane` is not used: MuJoCo 4.0.1's ``MjSpec`` takes time linear in the
    number of elements for each body or joint added (about 1 ms per vertex at 10,000 vertices: quadratic
    overall, half an hour at 200,000 triangles), while an MJCF ``<replicate>`` grid is several times faster.
    Every vertex is a body of the interior lumped mass ``rho t h^2`` with three world-aligned slide joints;
    the boundary ones are pinned by :data:`PIN_DAMPING` joint damping (implicit under Euler), and the native
    callback is bound to the grid directly. Gravity on, contact off, Euler at :data:`SCALE_DT_FRACTION` of the
    limit.
    """
    n = cells_for(triangles)
    mesh, h = Mesh.grid(1.0, 1.0, n, n), 1.0 / n
    mass = MATERIAL.areal_density * h * h
    inertia = 0.4 * mass * (0.05 * h) ** 2
    joints = "".join(f'<joint name="{a}" type="slide" axis="{e}"/>' for a, e in zip("xyz", ("1 0 0", "0 1 0", "0 0 1")))
    body = (f'<body name="v"><inertial pos="0 0 0" mass="{mass!r}" diaginertia="{inertia!r} {inertia!r} '
            f'{inertia!r}"/>{joints}</body>')  # fmt: skip
    dt = SCALE_DT_FRACTION * _DT_10_CELLS * 10 / n
    xml = (f'<mujoco><size memory="{ARENA_BYTES}"/><option timestep="{dt!r}"/><worldbody><frame pos="-0.5 -0.5 0">'
           f'<replicate count="{n + 1}" offset="{h!r} 0 0"><replicate count="{n + 1}" offset="0 {h!r} 0">{body}'
           "</replicate></replicate></frame></worldbody></mujoco>")  # fmt: skip
    m = mujoco.MjSpec.from_string(xml).compile()
    # Nothing collides; MuJoCo's collision stage still takes arena memory ~ nbody^2 (198 MB at 10,000 bodies).
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    pos = m.body_pos[1:]
    index = np.rint((pos[:, 0] + 0.5) / h).astype(int) * (n + 1) + np.rint((pos[:, 1] + 0.5) / h).astype(int)
    bodies = np.zeros(mesh.n_vertices, dtype=int)
    bodies[index] = np.arange(1, m.nbody)
    joint = m.body_jntadr[bodies]
    pinned = m.jnt_dofadr[joint[mesh.boundary_vertices()]][:, None] + np.arange(3)
    m.dof_damping[pinned.ravel()] = PIN_DAMPING * mass
    native = NativeModel.from_spring_model(SpringModel(mesh, MATERIAL, "msmtn"))
    binding = Binding(native, m.body_pos[bodies], m.jnt_qposadr[joint], m.jnt_dofadr[joint])
    return ScaleScene(mesh, m, mujoco.MjData(m), binding)


#: Sizes (triangles) of the scale section; rollout sizes; rollout batch and its wall-time target (s, 1 thread).
QUICK_SCALE, FULL_SCALE = (200, 2_048, 20_000), (200, 2_048, 20_000, 125_000, 200_000)
QUICK_ROLLOUT, FULL_ROLLOUT = (20_000,), (20_000, 125_000)
#: MuJoCo 4.0.1 refuses models with this many bodies plus flexes ("must be less than 65534").
MAX_BODIES = 65_534
ROLLOUT_BATCH, ROLLOUT_SECONDS, ROLLOUT_REPEATS = 4, 1.0, 3
#: Cap on the rollout's state output array, bytes.
_ROLLOUT_BYTES = 256 * 2**20
#: Steps of the drop before timing the scale scenes.
_SCALE_WARMUP = 50


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return math.nan


def _maxrss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _rollout_ratio(sc: ScaleScene, snapshot: np.ndarray, step_s: float) -> dict:
    """Steps per second of ``mujoco.rollout`` on 1 and 2 threads with the native callback, interleaved."""
    from mujoco import rollout

    m = sc.model
    nstep = int(np.clip(math.ceil(ROLLOUT_SECONDS / (ROLLOUT_BATCH * step_s)), 5, 200))
    nstep = max(2, min(nstep, _ROLLOUT_BYTES // (8 * ROLLOUT_BATCH * snapshot.size)))
    initial = np.tile(snapshot, (ROLLOUT_BATCH, 1))
    state = np.zeros((ROLLOUT_BATCH, nstep, snapshot.size))
    datas = {1: [mujoco.MjData(m)], 2: [mujoco.MjData(m) for _ in range(2)]}
    walls = {1: [], 2: []}
    with sc.forces():
        for _ in range(ROLLOUT_REPEATS):
            for threads, data in datas.items():
                t0 = time.perf_counter()
                rollout.rollout(m, data, initial, nstep=nstep, state=state)
                walls[threads].append(time.perf_counter() - t0)
        failed = sc.installed.stats()["failed"]
    rate = {k: ROLLOUT_BATCH * nstep / float(np.median(v)) for k, v in walls.items()}
    return {"rollout_batch": ROLLOUT_BATCH, "rollout_steps": nstep, "rollout_steps_per_s_1": rate[1],
            "rollout_steps_per_s_2": rate[2], "rollout_ratio_2_vs_1": rate[2] / rate[1],
            "rollout_failed_slaves": failed, "rollout_finite": bool(np.all(np.isfinite(state[:, -1])))}  # fmt: skip


def _kernel_ns(native: NativeModel, mesh: Mesh, settings: Settings) -> float:
    """Nanoseconds per triangle of the callback's kernel alone (one Newton step per call), smooth small motion."""
    rng = np.random.default_rng(0)
    shape = 1e-3 * rng.standard_normal(mesh.vertices.shape) / cells_for(mesh.n_triangles)
    out, state = np.zeros(mesh.vertices.shape), {"k": 0}

    def call():
        state["k"] += 1
        native.add_forces(mesh.vertices + shape * (1.0 + np.sin(0.01 * state["k"])), out, steps=1, tol=CALLBACK_TOL)

    call()
    t0 = time.perf_counter()
    call()
    calls = max(1, round(settings.min_seconds / (time.perf_counter() - t0)))
    runs = []
    for _ in range(settings.repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            call()
        runs.append((time.perf_counter() - t0) / calls)
    return 1e9 * float(np.median(runs)) / mesh.n_triangles


def _step_us(sc: ScaleScene, snapshot: np.ndarray, settings: Settings) -> tuple[dict, int]:
    """µs per ``mj_step`` from ``snapshot`` with the native callback and bare, interleaved; and the batch size."""
    m, d = sc.model, sc.data
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    runs, calls = {"native": [], "bare": []}, None
    for _ in range(settings.repeats):
        for key, ctx in (("native", sc.forces), ("bare", lambda: passive_callback(None))):
            mujoco.mj_setState(m, d, snapshot, spec)
            with ctx():
                mujoco.mj_step(m, d)
                if calls is None:
                    t1 = time.perf_counter()
                    mujoco.mj_step(m, d)
                    calls = max(1, round(settings.min_seconds / (time.perf_counter() - t1)))
                t1 = time.perf_counter()
                for _ in range(calls):
                    mujoco.mj_step(m, d)
                runs[key].append(1e6 * (time.perf_counter() - t1) / calls)
    return runs, calls


def _size_record(size: int, rollout: bool, settings: Settings) -> dict:
    """The scale record of one size (module docstring); kernel only above MuJoCo's body limit."""
    n = cells_for(size)
    rec = {"section": "scale", "model": "msmtn", "integrator": "euler", "triangles": 2 * n * n,
           "vertices": (n + 1) ** 2, "rel_error": None, "stable_dt": None, "cost_per_simulated_s": None}  # fmt: skip
    rec["case"] = f"scale-square-{rec['triangles']}"
    if rec["vertices"] + 1 >= MAX_BODIES:
        mesh = Mesh.grid(1.0, 1.0, n, n)
        native = NativeModel.from_spring_model(SpringModel(mesh, MATERIAL, "msmtn"))
        return rec | {"us_per_step": None, "kernel_ns_per_triangle": _kernel_ns(native, mesh, settings),
                      "note": f"kernel only: MuJoCo allows fewer than {MAX_BODIES} bodies"}  # fmt: skip
    rss0, t0 = _rss_mb(), time.perf_counter()
    tracemalloc.start()
    sc = scale_scene(size)
    python_peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    build = time.perf_counter() - t0
    m, d = sc.model, sc.data
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    snapshot = np.zeros(mujoco.mj_stateSize(m, spec))
    with sc.forces():
        for _ in range(_SCALE_WARMUP):
            mujoco.mj_step(m, d)
    mujoco.mj_getState(m, d, snapshot, spec)
    nat, b = sc.binding.native, sc.binding
    arrays = (nat.triangles, nat.constants, nat.st, b.base, b.qadr, b.dofadr)
    rec |= {"model_mb": m.nbuffer / 2**20, "data_mb": d.nbuffer / 2**20, "arena_peak_mb": d.maxuse_arena / 2**20,
            "native_mb": sum(a.nbytes for a in arrays) / 2**20, "rss_mb": _rss_mb() - rss0,
            "python_peak_mb": python_peak, "maxrss_mb": _maxrss_mb(), "build_s": build,
            "dt": m.opt.timestep}  # fmt: skip
    runs, calls = _step_us(sc, snapshot, settings)
    us, bare = float(np.median(runs["native"])), float(np.median(runs["bare"]))
    tri = rec["triangles"]
    rec |= {"us_per_step": us, "us_per_step_min": min(runs["native"]), "us_per_step_max": max(runs["native"]),
            "us_per_step_bare": bare, "ns_per_triangle": 1e3 * us / tri, "ns_per_triangle_membrane":
            1e3 * (us - bare) / tri, "kernel_ns_per_triangle": _kernel_ns(nat, sc.mesh, settings),
            "repeats": settings.repeats, "steps_per_batch": calls}  # fmt: skip
    if rollout:
        rec |= _rollout_ratio(sc, snapshot, 1e-6 * us)
    return rec


def scale_records(
    sizes=FULL_SCALE, rollout_sizes=FULL_ROLLOUT, settings: Settings = Settings(), log=None
) -> list[dict]:
    """Native MSMTN at growing sizes: µs and ns per triangle per step, memory, rollout on 1 vs 2 threads.

    ``us_per_step_bare`` is the same model and state stepped with no callback, so ``ns_per_triangle_membrane``
    is the membrane's own share; ``kernel_ns_per_triangle`` times the callback's kernel alone
    (:meth:`~msmtn_mj.runtime.native.NativeModel.add_forces`, one Newton step per call), also beyond MuJoCo's limit of
    :data:`MAX_BODIES` bodies (one per vertex). Memory: ``model_mb`` and ``data_mb`` (MuJoCo's buffers),
    ``arena_peak_mb`` (the most of the MjData arena a step used), ``native_mb`` (the callback's per-triangle
    arrays); ``python_peak_mb``: peak of the Python-side allocations while building (``tracemalloc``: numpy
    included, MuJoCo's own allocations not); ``rss_mb``: resident memory the process grew by (0 where freed
    memory of earlier work was reused); ``maxrss_mb``: the process's peak resident memory so far.
    """
    log = log or (lambda msg: None)
    info, out = machine(), []
    warm = scale_scene(8)  # load the callback and touch MuJoCo's arena once: rss_mb is then the scene's own
    with warm.forces():
        mujoco.mj_step(warm.model, warm.data)
    del warm
    for size in sorted(sizes):
        gc.collect()
        rec = _size_record(size, size in rollout_sizes, settings) | {"machine": info}
        us = f"{rec['us_per_step']:.1f} us/step, " if rec["us_per_step"] else ""
        ratio = f", rollout 2/1 threads {rec['rollout_ratio_2_vs_1']:.2f}" if "rollout_ratio_2_vs_1" in rec else ""
        log(f"scale {rec['triangles']}: {us}kernel {rec['kernel_ns_per_triangle']:.1f} ns/triangle{ratio}")
        out.append(rec)
    return out
