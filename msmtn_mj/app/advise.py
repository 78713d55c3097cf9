r"""``msmtn-mj advise SCENE --tolerance TOL [--json] [--dynamic] [--check]`` and ``run --advise TOL``.

:func:`msmtn_mj.advice.advise` gives, per membrane, the cheapest configuration within the tolerance.
``--check`` then measures what it predicted (:func:`check`), independently of the prediction's machinery:

* **error**: the truth is the Richardson extrapolation (:func:`msmtn_mj.truth.richardson`, with its own
  observed order, not the calibrated one) of the StVK FEM under the same representative load on the last three
  of the advised mesh and its subdivisions 1, 2 and 3 times (as many as stay within
  :data:`MAX_TRUTH_TRIANGLES`; at least two, else the check says so); the measured error is the advised model's
  static answer on the advised mesh against it (a run's steady state is that equilibrium);
* a graded advice (:mod:`msmtn_mj.advice.grade`) is checked the same way on the graded mesh and its
  subdivisions;
* **cost**: the scene refined as advised (:func:`msmtn_mj.scene.remesh.refined_scene`; a graded mesh:
  :func:`msmtn_mj.scene.regrade.graded_scene`), run with the advised
  model, integrator and timestep (:func:`msmtn_mj.advice.cost.time_config`): wall s per simulated s.

:func:`applied` turns advice into what ``msmtn-mj run --advise TOL`` changes mechanically: the model (when every
membrane's advice agrees), the implicit step, the timestep, contact off on membranes nothing touched. The mesh
resolution is reported, not changed.
"""

from __future__ import annotations

import math
import shutil

from msmtn_mj import truth as _truth
from msmtn_mj.advice import Advice, advise
from msmtn_mj.advice import cost as _cost
from msmtn_mj.advice import error as _error
from msmtn_mj.runtime.loading import load
from msmtn_mj.scene.remesh import RemeshError, refined_scene

#: Largest mesh of the check's truth sequence, triangles.
MAX_TRUTH_TRIANGLES = 60_000
#: Longest timing of the advised configuration, wall s (the whole run where it fits).
CHECK_BUDGET = 60.0
#: Columns of the advice table.
COLUMNS = ("membrane", "model", "integrator", "timestep", "triangles", "triangles_needed", "predicted_error",
           "predicted_cost_per_simulated_s", "reason", "unneeded")  # fmt: skip


def check(path, advice: Advice, *, max_truth_triangles: int = MAX_TRUTH_TRIANGLES, cost: bool = True) -> dict:
    """Measured error and cost of ``advice``'s configuration (module docstring).

    Args:
        path: the scene.
        advice: one membrane's :class:`~msmtn_mj.advice.Advice`.
        max_truth_triangles: largest mesh of the truth sequence.
        cost: also run the advised configuration for its cost.
    """
    c = advice.chosen
    if c is None:
        return {"membrane": advice.membrane, "note": "no configuration to check"}
    _, membranes = load(str(path))
    rec = membranes[advice.membrane].record
    k = c.refinements or 0
    mesh, fixed, load_k = rec.mesh, rec.fixed, advice.load
    if advice.is_graded:  # the graded mesh the advice chose (msmtn_mj.advice.grade), its load carried
        g = advice.graded.graded
        mesh, fixed, load_k, k = g.mesh, g.fixed, g.load, 0
    for _ in range(k):
        mesh, fixed, load_k = _error.refine_load(mesh, fixed, load_k)
    model = "fem" if c.model == "mujoco-flex" else c.model
    value = _error.peak_deflection(mesh, rec.material, fixed, load_k, model, rec.prestress)
    values = [value if model == "fem" else _error.peak_deflection(mesh, rec.material, fixed, load_k, "fem",
                                                                 rec.prestress)]  # fmt: skip
    m_, f_, l_ = mesh, fixed, load_k
    while len(values) < 4 and m_.n_triangles * 4 <= max_truth_triangles:
        m_, f_, l_ = _error.refine_load(m_, f_, l_)
        values.append(_error.peak_deflection(m_, rec.material, f_, l_, "fem", rec.prestress))
    out = {"membrane": advice.membrane, "model": c.model, "integrator": c.integrator,
           "triangles": mesh.n_triangles, "mesh_kind": "graded" if advice.is_graded else "uniform",
           "predicted_error": c.predicted_error,
           "predicted_cost_per_simulated_s": c.predicted_cost}  # fmt: skip
    if len(values) >= 3:
        r = _truth.richardson(values[-3:], ratio=2.0)
        sizes = ", ".join(str(m_.n_triangles // 4**j) for j in (2, 1, 0))
        out.update(truth=r["value"], truth_source=f"Richardson of the FEM on {sizes} triangles, observed order "
                   f"{r['order']:.2f}")  # fmt: skip
        out["measured_error"] = abs(value - r["value"]) / abs(r["value"])
        out["error_ratio"] = out["measured_error"] / c.predicted_error if c.predicted_error else math.inf
    else:
        out["note"] = f"no truth: two subdivisions of the advised mesh exceed {max_truth_triangles} triangles"
    if cost:
        out.update(_measured_cost(path, advice, rec))
    return out


def _measured_cost(path, advice: Advice, rec) -> dict:
    c = advice.chosen
    k = c.refinements or 0
    scene, folder = path, None
    if advice.is_graded:
        from msmtn_mj.scene.regrade import graded_scene

        g = advice.graded.graded
        scene = graded_scene(path, advice.membrane, g.mesh, g.fixed, record=rec)
        folder, k = scene.parent.parent, 0
    elif k:
        try:
            scene = refined_scene(path, advice.membrane, k, record=rec)
            folder = scene.parent.parent
        except (RemeshError, OSError, ValueError) as exc:  # not a flexcomp, an include above the scene's folder
            return {"cost_note": f"not measured: {type(exc).__name__}: {exc}"}
    dt = c.timestep if c.implicit or advice.is_graded else c.timestep * 2.0**-k
    try:
        timing = _cost.time_config(str(scene), c.model, c.implicit, dt, budget=CHECK_BUDGET)
    finally:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
    if timing.us_per_step is None:
        return {"cost_note": f"not measured: {timing.failure}"}
    measured = timing.cost_per_simulated_s
    return {"measured_cost_per_simulated_s": measured, "cost_ratio": c.predicted_cost / measured}


def applied(advices: list[Advice]) -> tuple[dict, list[str]]:
    """``(run_scene keyword arguments, what they change in words)`` of the advice (module docstring)."""
    chosen = [a.chosen for a in advices if a.chosen is not None]
    if not chosen:
        return {}, ["nothing applied: no configuration reaches the tolerance"]
    kwargs, changes = {}, []
    models = {c.model for c in chosen}
    if len(models) == 1:
        kwargs["model"] = models.pop()
    else:
        changes.append(f"model left as each membrane's: the advice differs ({', '.join(sorted(models))})")
    implicit = all(c.implicit for c in chosen)
    kwargs["implicit"] = implicit
    steps = [c.timestep for c in chosen if c.implicit == implicit]
    kwargs["timestep"] = min(steps)
    off = [a.membrane for a in advices if any(u.startswith("contact:") for u in a.unneeded)]
    if off:
        kwargs["contact_off"] = tuple(off)
    for a in advices:
        c = a.chosen
        if c is not None and a.is_graded:
            changes.append(f"{a.membrane}: mesh not changed; the advice is a graded mesh of {a.triangles_advised} "
                           f"triangles, this run keeps {a.triangles}")  # fmt: skip
        elif c is not None and c.refinements:
            changes.append(f"{a.membrane}: mesh not changed; the advice is {a.triangles * 4**c.refinements} triangles "
                           f"({c.refinements} subdivisions), this run keeps {a.triangles}")  # fmt: skip
    return kwargs, changes


def describe_changes(kwargs: dict, before: dict) -> list[str]:
    """What ``kwargs`` change against the scene's ``before`` (``{"model", "implicit", "timestep"}``)."""
    out = []
    if "model" in kwargs and kwargs["model"] not in before.get("models", ()):
        out.append(f"model {', '.join(before.get('models', ()))} -> {kwargs['model']}")
    if kwargs.get("implicit") and not before.get("implicit"):
        out.append("integrator euler -> implicit (native backward Euler)")
    if "timestep" in kwargs and not math.isclose(kwargs["timestep"], before["timestep"], rel_tol=1e-9):
        out.append(f"timestep {before['timestep']:.3g} -> {kwargs['timestep']:.3g} s")
    for name in kwargs.get("contact_off", ()):
        out.append(f"contact off on {name}")
    return out


def calibrate(records_path, out=None) -> str:
    """Refit the calibration (:func:`msmtn_mj.advice.calibration.fit`) from a ``bench --truth`` JSON file.

    Args:
        records_path: the records (``msmtn-mj bench --truth --json``'s list).
        out: where to write it (default: the stored one, :data:`msmtn_mj.advice.calibration.STORED`).
    """
    import json
    from pathlib import Path

    from msmtn_mj.advice import calibration

    path = Path(records_path)
    records = json.loads(path.read_text())
    if not isinstance(records, list):
        raise ValueError(f"{path}: expected the JSON list of bench --truth --json, got {type(records).__name__}")
    machine = next((r.get("machine") for r in records if isinstance(r, dict) and r.get("machine")), None)
    cases = sorted({r.get("case") for r in records if isinstance(r, dict) and r.get("case")})
    where = f"; {machine}" if machine else ""
    source = f"msmtn-mj bench --truth records {path.name} (cases {', '.join(cases)}{where})"
    fitted = calibration.fit(records, source)
    target = calibration.STORED if out is None else out
    fitted.save(target)
    return f"calibration written to {target}: order {fitted.order}, cost exponent {fitted.cost_exponent}"


def require_membranes(path) -> None:
    """Refuse a scene without membranes: there is nothing to advise on (``ValueError`` saying how to add one)."""
    _, membranes = load(str(path))
    if not membranes:
        raise ValueError(
            f"{str(path)!r} has no membranes, so there is nothing to advise: declare one with a custom text "
            "'msmtn:NAME' on a 2D flexcomp NAME (docs/mjcf.md) or add one with msmtn_mj.add_membrane"
        )


def advise_records(path, tolerance, *, dynamic=False, with_check=False) -> list[dict]:
    """The records ``msmtn-mj advise`` prints (with ``check`` merged under ``"check"``).

    Raises:
        ValueError: a scene without membranes (:func:`require_membranes`), before any probe runs.
    """
    require_membranes(path)
    out = []
    for a in advise(path, tolerance, dynamic=dynamic):
        rec = a.record()
        if with_check:
            rec["check"] = check(path, a)
        out.append(rec)
    return out


def format_records(records: list[dict]) -> str:
    """The advice as text: one block per membrane."""
    lines = []
    for r in records:
        lines.append(f"membrane {r['membrane']} ({r['triangles']} triangles, {r['family']} load: {r['load']})")
        if r["model"] is None:
            lines.append(f"  no configuration reaches {r['tolerance']:g}: {r['reason']}")
        else:
            how = ("graded by the ZZ estimate" if r.get("mesh_kind") == "graded" else
                   f"{r['refinements']} subdivisions; about {r['triangles_needed']} needed")  # fmt: skip
            lines += [
                f"  advice          {r['model']}, {r['integrator']} at {r['timestep']:.3g} s on "
                f"{r['triangles_advised']} triangles ({how})",
                f"  predicted       error {r['predicted_error']:.2g} (tolerance {r['tolerance']:g}), "
                f"{r['predicted_cost_per_simulated_s']:.3g} wall s per simulated s",
                f"  reason          {r['reason']}",
            ]
        for u in r["unneeded"]:
            lines.append(f"  not needed      {u}")
        cur = r["current"]
        now = cur["cost_per_simulated_s"]
        cost = "did not run" if now is None else f"{now:.3g} wall s per simulated s (probe)"
        if now is None and cur.get("note"):  # it did not run as given: say why instead of an error it has not got
            lines.append(f"  as given        {cur['model']}, {cur['integrator']} at {cur['timestep']:.3g} s: "
                         f"{cur['note']}")  # fmt: skip
        else:
            lines.append(f"  as given        {cur['model']}, {cur['integrator']} at {cur['timestep']:.3g} s: "
                         f"predicted error {cur['predicted_error']:.2g}, {cost}")  # fmt: skip
        chk = r.get("check")
        if chk and "measured_error" in chk:
            lines.append(f"  measured        error {chk['measured_error']:.2g} ({chk['error_ratio']:.2f}x predicted; "
                         f"truth {chk['truth']:.6g}: {chk['truth_source']})")  # fmt: skip
        if chk and "measured_cost_per_simulated_s" in chk:
            lines.append(f"  measured        {chk['measured_cost_per_simulated_s']:.3g} wall s per simulated s "
                         f"(predicted / measured {chk['cost_ratio']:.2f})")  # fmt: skip
        for key in ("note", "cost_note"):
            if chk and key in chk:
                lines.append(f"  check           {chk[key]}")
    return "\n".join(lines)
