"""``msmtn-mj bench --backend warp``: a bundled scene in MuJoCo Warp's batched worlds, beside MuJoCo C.

For each ``nworld`` the scene's membranes are attached (:func:`msmtn_mj.warp.attach`), one step runs eagerly
(``first_step_s``: compiling MuJoCo Warp's and this package's kernels, or loading them from Warp's cache), one
step is captured as a Warp graph and replayed ``steps`` times (``steps_per_s``: batch steps per second,
``world_steps_per_s``: times ``nworld``). The MuJoCo C row steps one world with the numba callback. Every row
states the scene's timestep and the explicit stable limit of its membranes (:func:`msmtn_mj.stable_timestep_for_model`):
MuJoCo Warp's integrators do not see the membrane forces' stiffness, so the timestep must stay below it. The
``mujoco-warp-flex`` rows run the same scene with MuJoCo's own StVK flex under ``discrete`` at
:data:`FLEX_TIMESTEP` (what the explicit limit costs against it); ``cost_per_simulated_s`` is wall seconds per
simulated second of all worlds together.
"""

from __future__ import annotations

import json
import sys
import time

import mujoco
import numpy as np

from msmtn_mj.bench.settings import machine
from msmtn_mj.runtime.stability import stable_timestep_for_model

#: Replayed steps per row, and MuJoCo C steps of its row.
STEPS = 200
#: MuJoCo's own flex (``model="mujoco-flex"``) in MuJoCo Warp: its stiffness-aware ``discrete`` integrator at
#: MuJoCo's default timestep (an explicit membrane cannot take it), for the cost per simulated second.
FLEX_TIMESTEP = 0.002


def _scene_path(scene: str) -> str:
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "models" / scene / "scene.xml"
    if not path.is_file():
        raise ValueError(f"--scene: no bundled scene {scene!r} ({path} missing)")
    return str(path)


def _stable_dt(model, membranes) -> float:
    """The smallest stable timestep of the scene's membranes under its integrator (their forces explicit)."""
    return min(est.dt_limit for est in stable_timestep_for_model(model, membranes).values())


def _warp_row(model, membranes, nworld: int, device, steps: int) -> dict:
    """Our membranes (``membranes`` given) or MuJoCo's flex (``None``) in ``nworld`` MuJoCo Warp worlds."""
    import mujoco_warp as mjw
    import warp as wp

    from msmtn_mj import warp as msmtn_warp

    with wp.ScopedDevice(device):
        m = mjw.put_model(model)
        d = mjw.make_data(model, nworld=nworld)
        if membranes is not None:
            msmtn_warp.attach(m, model, membranes, nworld=nworld)
        t0 = time.perf_counter()
        mjw.step(m, d)
        wp.synchronize()
        first = time.perf_counter() - t0
        with wp.ScopedCapture() as capture:
            mjw.step(m, d)
        wp.capture_launch(capture.graph)
        wp.synchronize()
        t0 = time.perf_counter()
        for _ in range(steps):
            wp.capture_launch(capture.graph)
        wp.synchronize()
        seconds = time.perf_counter() - t0
        finite = bool(np.all(np.isfinite(d.qpos.numpy())))
    backend = "mujoco-warp" if membranes is not None else "mujoco-warp-flex"
    return {"backend": backend, "device": str(wp.get_device(device)), "nworld": nworld, "graph": True,
            "first_step_s": first, "steps_per_s": steps / seconds, "world_steps_per_s": nworld * steps / seconds,
            "finite": finite}  # fmt: skip


def _c_row(model, membranes, steps: int) -> dict:
    from msmtn_mj.runtime.native import install_native

    d = mujoco.MjData(model)
    with install_native(model, membranes):
        mujoco.mj_step(model, d)
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, d)
        seconds = time.perf_counter() - t0
    return {"backend": "mujoco-c+numba", "device": "cpu (1 thread)", "nworld": 1, "graph": False,
            "first_step_s": None, "steps_per_s": steps / seconds, "world_steps_per_s": steps / seconds,
            "finite": bool(np.all(np.isfinite(d.qpos)))}  # fmt: skip


def run(scene: str = "square_membrane", nworlds=(1, 64, 1024), *, device=None, steps: int = STEPS, flex_rows=True,
        log=None) -> list:  # fmt: skip
    """Bench records: one MuJoCo C row, then per ``nworld`` a MuJoCo Warp row and one of MuJoCo's own flex.

    Args:
        scene: a bundled scene (``models/<scene>/scene.xml``) whose membranes :func:`msmtn_mj.warp.attach` runs.
        nworlds: batch sizes.
        device: Warp device (``"cpu"``, ``"cuda"``, ``"cuda:0"``); ``None``: Warp's default.
        steps: timed steps per row.
        flex_rows: add, per ``nworld``, the scene with ``model="mujoco-flex"`` under ``discrete`` at
            :data:`FLEX_TIMESTEP` (``mujoco-warp-flex``).
        log: ``log(str)`` progress, optional.
    """
    from msmtn_mj.runtime import loading

    nworlds = [int(n) for n in nworlds]
    if not nworlds or min(nworlds) < 1:
        raise ValueError(f"--nworld: positive integers, got {nworlds}")
    model, membranes = loading.load(_scene_path(scene))
    common = {"scene": scene, "timestep": float(model.opt.timestep), "stable_dt": _stable_dt(model, membranes),
              "machine": machine()}  # fmt: skip
    flex, _ = loading.load(_scene_path(scene), model="mujoco-flex")
    flex.opt.timestep, flex.opt.integrator = FLEX_TIMESTEP, mujoco.mjtIntegrator.mjINT_DISCRETE
    rows = [_c_row(model, membranes, 10 * steps)]
    for n in nworlds:
        if log:
            log(f"{scene}: {n} worlds on {device or 'the default device'}")
        rows.append(_warp_row(model, membranes, n, device, steps) | {"timestep": float(model.opt.timestep)})
        if flex_rows:
            rows.append(_warp_row(flex, None, n, device, steps) | {"timestep": FLEX_TIMESTEP})
    for r in rows:
        r.update({k: v for k, v in common.items() if k not in r})
        r["cost_per_simulated_s"] = r["nworld"] / (r["world_steps_per_s"] * r["timestep"])
    return rows


def format_table(records: list) -> str:
    """The plain-text table of :func:`run`'s records."""
    r0 = records[0]
    lines = [
        f"{r0['scene']}: timestep {r0['timestep'] * 1e3:.3g} ms, explicit stable limit {r0['stable_dt'] * 1e3:.3g} ms"
        f" ({r0['machine']['cpu']}, {r0['machine']['cores']} cores)",
        f"{'backend':<17} {'device':<15} {'nworld':>7} {'dt ms':>6} {'steps/s':>10} {'world-steps/s':>14} "
        f"{'wall s per sim s':>17} {'first step s':>13}",
    ]
    for r in records:
        first = "" if r["first_step_s"] is None else f"{r['first_step_s']:.1f}"
        lines.append(f"{r['backend']:<17} {r['device']:<15} {r['nworld']:>7} {r['timestep'] * 1e3:>6.3g} "
                     f"{r['steps_per_s']:>10.1f} {r['world_steps_per_s']:>14.1f} {r['cost_per_simulated_s']:>17.3g} "
                     f"{first:>13}")  # fmt: skip
    return "\n".join(lines)


def main(args, out, fail) -> int:
    """``bench --backend warp`` (needs the ``[warp]`` extra): run, write ``bench_warp.json`` and ``.txt`` to ``out``.

    Args:
        args: the parsed ``bench`` arguments (``nworld``, ``device``, ``json``); the scene is ``square_membrane``.
        out: the checked ``--out`` folder.
        fail: ``fail(command, message) -> int``, the command line's one-line error.
    """
    try:
        nworlds = [int(n) for n in args.nworld.split(",")]
    except ValueError:
        return fail("bench", f"--nworld: a comma list of batch sizes, got {args.nworld!r}")
    try:
        records = run(
            "square_membrane", nworlds, device=args.device, log=lambda msg: sys.stderr.write(f"bench: {msg}\n")
        )
    except ImportError as exc:
        return fail("bench", f"--backend warp needs pip install 'msmtn_mj[warp]' ({exc})")
    except ValueError as exc:
        return fail("bench", exc)
    text = format_table(records) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_warp.json").write_text(json.dumps(records, indent=1) + "\n")
    (out / "bench_warp.txt").write_text(text)
    sys.stdout.write(json.dumps(records, indent=1) + "\n" if args.json else text)
    return 0
