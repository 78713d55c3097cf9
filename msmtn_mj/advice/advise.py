r"""Which model, integrator, timestep and mesh reach a tolerance at the lowest cost: :func:`advise`.

For each membrane of a scene:

1. a probe run of the scene as given (:func:`msmtn_mj.advice.probe.probe`) finds what loads it (gravity,
   pressure, vertex forces, the contact forces at their peak), how far it strains and moves, what touches it;
2. the error of the peak deflection under that load (:mod:`msmtn_mj.advice.error`): the mesh's, from the FEM
   on the scene's mesh and on its subdivision with the load family's calibrated order
   (:mod:`msmtn_mj.advice.calibration`, from ``msmtn-mj bench --truth``); each model's, against the FEM on the
   same mesh; with ``dynamic=True`` also the integrator's error on the lowest mode's frequency;
3. the cost of each configuration (:data:`ADVISED_MODELS` under Euler at :data:`SAFETY` times its stable timestep at the
   probe's peak state, and the native backward Euler ``msmtn`` at the larger of the scene's timestep and
   :data:`IMPLICIT_TIMESTEP`), timed on the scene (:mod:`msmtn_mj.advice.cost`) and carried to finer meshes
   by the calibrated exponent;
4. the cheapest configuration whose predicted error ``|mesh error| + |model error| (+ |frequency error|)`` is
   within the tolerance after the fewest midpoint subdivisions (at most :data:`MAX_REFINEMENTS`, and no more
   vertices than MuJoCo holds as bodies), the reason, and what the scene pays for that it may not need
   (:func:`msmtn_mj.advice.unneeded.unneeded`);
5. where that needs a finer mesh of a flat membrane, a mesh graded by the ZZ error estimate
   (:mod:`msmtn_mj.advice.grade`), its configurations timed on the scene with it: the advice where cheaper.

:class:`Advice` holds it; :meth:`Advice.record` is the row ``msmtn-mj advise`` prints.
:func:`advise_membrane` gives the same for a membrane described in Python (a mesh, a material, loads).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np

from msmtn_mj.advice import calibration as _calibration
from msmtn_mj.advice import cost as _cost
from msmtn_mj.advice import error as _error
from msmtn_mj.advice.probe import Probe, probe, representative_load
from msmtn_mj.advice.unneeded import unneeded
from msmtn_mj.runtime.contact_coupling import flat_contacts
from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.simulation import Simulation
from msmtn_mj.runtime.stability import UnstableTimestepWarning

#: Models a configuration may take (every membrane of the scene; ``mujoco-flex`` is MuJoCo's StVK flex).
ADVISED_MODELS = ("msmtn", "msmtn-linear", "vangelder", "lloyd", "mujoco-flex")
#: Added to the models of a rubber membrane (``Material.rubber``, issue 25), the truth its errors are measured from.
RUBBER_MODELS = ("fem-rubber",)
#: Explicit configurations run at this fraction of the stable timestep.
SAFETY = 0.9
#: Smallest timestep of the implicit configuration, s (MuJoCo's default).
IMPLICIT_TIMESTEP = 2e-3
#: Most midpoint subdivisions considered (each: four times the triangles).
MAX_REFINEMENTS = 4
#: MuJoCo holds fewer bodies than this.
MAX_BODIES = 65_534


@dataclass
class Config:
    """One configuration of one membrane and what it is predicted to give.

    Attributes:
        model: elastic model.
        integrator: ``"euler"`` or ``"implicit"`` (the native backward Euler).
        timestep: s, on the scene's mesh (explicit: halved per subdivision).
        timing: the measured :class:`~msmtn_mj.advice.cost.Timing` on the scene's mesh.
        refined_timing: the same on its subdivision, where the advice needs a finer mesh and the scene can be
            refined (:func:`~msmtn_mj.advice.cost.two_level_cost`), else ``None``.
        model_error: relative, against the FEM on the same mesh (signed).
        refinements: subdivisions to reach the tolerance (``None``: it cannot).
        predicted_error: ``|mesh| + |model| (+ |frequency|)`` there.
        predicted_cost: wall s per simulated s there.
        frequency_error: the lowest mode's frequency error there.
        note: why it cannot, where it cannot.
    """

    model: str
    integrator: str
    timestep: float
    timing: _cost.Timing | None = None
    refined_timing: _cost.Timing | None = None
    model_error: float = 0.0
    refinements: int | None = None
    predicted_error: float = math.inf
    predicted_cost: float = math.inf
    frequency_error: float = 0.0
    note: str = ""

    @property
    def implicit(self) -> bool:
        """Whether it is the native backward Euler."""
        return self.integrator == "implicit"

    def label(self) -> str:
        """``model, integrator at dt``."""
        return f"{self.model}, {self.integrator} at {self.timestep:.3g} s"


@dataclass
class Advice:
    """The advice for one membrane (module docstring).

    Attributes:
        membrane: its name.
        tolerance: the relative error asked for.
        chosen: the cheapest :class:`Config` within the tolerance (``None``: none reaches it).
        current: the scene's own configuration, predicted the same way.
        configs: every configuration considered.
        triangles: the scene's triangles.
        triangles_needed: the fewest triangles the chosen model needs (mesh-error law; may be below
            ``triangles``: the mesh is finer than needed).
        mesh: the :class:`~msmtn_mj.advice.error.MeshError`.
        load: the representative :class:`~msmtn_mj.advice.error.Load`.
        omega: lowest natural frequency, rad/s.
        reason: why, in words.
        unneeded: what the scene pays for that it may not need.
        probe: the probe run.
        graded: the graded alternative (:class:`~msmtn_mj.advice.grade.GradedChoice`) where one was sought;
            ``chosen`` is its configuration where it is the cheapest (:attr:`is_graded`).
    """

    membrane: str
    tolerance: float
    chosen: Config | None
    current: Config
    configs: list
    triangles: int
    triangles_needed: int | None
    mesh: _error.MeshError
    load: _error.Load
    omega: float
    reason: str
    unneeded: list = field(default_factory=list)
    probe: Probe | None = field(default=None, repr=False)
    graded: object = field(default=None, repr=False)

    @property
    def is_graded(self) -> bool:
        """Whether the advice is the graded mesh."""
        return self.graded is not None and self.chosen is not None and self.chosen is self.graded.chosen

    def _graded_record(self) -> dict | None:
        g = self.graded
        if g is None:
            return None
        c = g.chosen
        return {"triangles": g.triangles, "mesh_error": g.mesh_error.error, "mesh_levels": list(g.mesh_error.levels),
                "zz_error": g.zz_error, "chosen": None if c is None else c.label(),
                "predicted_cost_per_simulated_s": None if c is None else c.predicted_cost}  # fmt: skip

    @property
    def triangles_advised(self) -> int | None:
        """Triangles of the advised mesh (graded, or the scene's subdivided)."""
        if self.chosen is None:
            return None
        return self.graded.triangles if self.is_graded else self.triangles * 4 ** (self.chosen.refinements or 0)

    def record(self) -> dict:
        """The row of ``msmtn-mj advise``: the issue's fields first, then the detail behind them.

        ``{membrane, model, integrator, timestep, triangles_needed, predicted_error, predicted_cost_per_simulated_s,
        reason, unneeded}``, then the tolerance, triangles, refinements, load, errors, the scene's own
        configuration and every configuration considered.
        """
        c = self.chosen
        dt = None if c is None else c.timestep * (1.0 if c.implicit else 2.0 ** -(c.refinements or 0))
        return {
            "membrane": self.membrane,
            "model": None if c is None else c.model,
            "integrator": None if c is None else c.integrator,
            "timestep": dt,
            "triangles_needed": self.triangles_needed,
            "predicted_error": None if c is None else c.predicted_error,
            "predicted_cost_per_simulated_s": None if c is None else c.predicted_cost,
            "reason": self.reason,
            "unneeded": list(self.unneeded),
            "tolerance": self.tolerance,
            "triangles": self.triangles,
            "refinements": None if c is None else c.refinements,
            "triangles_advised": self.triangles_advised,
            "mesh_kind": None if c is None else "graded" if self.is_graded else "uniform",
            "graded": self._graded_record(),
            "family": self.load.family,
            "load": "; ".join(self.load.parts),
            "mesh_error": self.mesh.error,
            "mesh_order": self.mesh.order,
            "mesh_observed_order": self.mesh.observed,
            "mesh_levels": list(self.mesh.levels),
            "model_error": None if c is None else c.model_error,
            "frequency_error": None if c is None else c.frequency_error,
            "current": {
                "model": self.current.model,
                "integrator": self.current.integrator,
                "timestep": self.current.timestep,
                "predicted_error": self.current.predicted_error,
                "cost_per_simulated_s": self.current.timing.cost_per_simulated_s if self.current.timing else None,
                "note": self.current.note,
            },  # fmt: skip
            "configs": [
                {
                    "model": k.model,
                    "integrator": k.integrator,
                    "timestep": k.timestep,
                    "us_per_step": k.timing.us_per_step if k.timing else None,
                    "model_error": k.model_error,
                    "refinements": k.refinements,
                    "predicted_error": k.predicted_error,
                    "predicted_cost_per_simulated_s": k.predicted_cost,
                    "note": k.note,
                }
                for k in self.configs
            ],  # fmt: skip
        }


def _check_tolerance(tolerance) -> float:
    try:
        tol = float(tolerance)
    except (TypeError, ValueError):
        raise ValueError(f"tolerance must be a number in (0, 1), got {tolerance!r}") from None
    if not (0.0 < tol < 1.0):
        raise ValueError(f"tolerance must be a relative error in (0, 1), got {tolerance!r}")
    return tol


# ---------------------------------------------------------------------------------------------- configurations


def _configs(scene_dt: float, models) -> list[Config]:
    """The explicit configurations (their timestep set when timed) and the implicit one."""
    out = [Config(model, "euler", math.nan) for model in models]
    dt = max(scene_dt, IMPLICIT_TIMESTEP) if math.isfinite(scene_dt) else IMPLICIT_TIMESTEP
    out.append(Config("msmtn", "implicit", dt))
    return out


def _time(path, cfg: Config, state=None) -> None:
    """Time ``cfg`` on scene ``path``; an explicit one at :data:`SAFETY` times its limit (halved if it diverges)."""
    with warnings.catch_warnings():  # a timestep beyond the limit is measured: its divergence is the answer
        warnings.simplefilter("ignore", UnstableTimestepWarning)
        dt = None if cfg.integrator == "euler" and not math.isfinite(cfg.timestep) else cfg.timestep
        timing = _cost.time_config(path, cfg.model, cfg.implicit, dt, state=state, safety=SAFETY)
        if timing.failure and timing.failure.startswith("diverged") and not cfg.implicit and dt is None:
            # the estimate was at rest and at the probe's peak: contact may stiffen it further
            timing = _cost.time_config(path, cfg.model, cfg.implicit, 0.5 * timing.timestep)
    cfg.timing, cfg.timestep = timing, timing.timestep
    if timing.failure:
        cfg.note = timing.failure


def _predict(cfg: Config, mesh_err: _error.MeshError, tol: float, cal, omega: float, dynamic: bool,
             vertices: int, most: int = MAX_REFINEMENTS) -> None:  # fmt: skip
    """Fill ``refinements``, ``predicted_error`` and ``predicted_cost`` of ``cfg`` (up to ``most`` subdivisions)."""
    if cfg.timing is None or cfg.timing.us_per_step is None:
        return
    if math.isnan(cfg.model_error):
        cfg.note = cfg.note or "its static solve found no equilibrium under this load: model error unknown"
        return
    exponent = cal.cost_exponent["implicit" if cfg.implicit else "euler"]
    for k in range(most + 1):
        if vertices * 4**k >= MAX_BODIES:
            cfg.note = cfg.note or f"beyond {MAX_BODIES} vertex bodies after {k} subdivisions"
            break
        if cfg.refined_timing is not None and cfg.refined_timing.us_per_step is not None:
            dt, cost = _cost.two_level_cost(cfg.timing, cfg.refined_timing, k, exponent, cfg.implicit)
        else:
            dt, cost = _cost.scaled_cost(cfg.timing, k, exponent, cfg.implicit)
        freq = _error.frequency_error(omega, dt, cfg.implicit) if omega > 0 else 0.0
        err = abs(mesh_err.at(k)) + abs(cfg.model_error) + (abs(freq) if dynamic else 0.0)
        if k == 0 or err <= tol:
            cfg.predicted_error, cfg.predicted_cost, cfg.frequency_error = err, cost, freq
        if err <= tol:
            cfg.refinements = k
            return
    if abs(cfg.model_error) >= tol:
        cfg.note = cfg.note or f"model error {abs(cfg.model_error):.2g} is above the tolerance on any mesh"


def _time_refined(source, name: str, rec, configs: list, rp) -> None:
    """Time ``configs`` on the scene with membrane ``name`` subdivided once (where it can be refined)."""
    import shutil

    from msmtn_mj.scene.remesh import RemeshError, refined_scene

    try:
        path = refined_scene(source, name, 1, record=rec)
    except (RemeshError, OSError, ValueError):
        return  # not a flexcomp scene: the one-mesh law (scaled_cost)
    try:
        for cfg in configs:
            probe_cfg = Config(cfg.model, cfg.integrator, cfg.timestep if cfg.implicit else math.nan)
            _time(str(path), probe_cfg)
            cfg.refined_timing = probe_cfg.timing
    finally:
        shutil.rmtree(path.parent.parent, ignore_errors=True)


def _needed(mesh_err: _error.MeshError, budget: float, triangles: int) -> int | None:
    """Fewest triangles with ``|mesh error| <= budget`` (``|e| ~ n^(-p/2)``)."""
    if budget <= 0:
        return None
    if mesh_err.error == 0:
        return 1
    return int(math.ceil(triangles * (abs(mesh_err.error) / budget) ** (2.0 / mesh_err.order)))


# ---------------------------------------------------------------------------------------------- the advice


def _reason(chosen: Config | None, current: Config, mesh_err: _error.MeshError, load, triangles: int,
            needed: int | None, tol: float, configs=()) -> str:  # fmt: skip
    if chosen is None and abs(mesh_err.error) < tol:  # the mesh is not what stops it: say what does
        why = sorted({c.note for c in configs if c.note}) or [f"none reaches it within {MAX_REFINEMENTS} subdivisions"]
        return (f"no configuration reaches {tol:g}, although the mesh error is only {abs(mesh_err.error):.2g}: "
                + "; ".join(why))  # fmt: skip
    if chosen is None:
        out = (f"no configuration reaches {tol:g} within {MAX_REFINEMENTS} subdivisions: the mesh error is "
               f"{abs(mesh_err.error):.2g} on {triangles} triangles at order {mesh_err.order:.2g} "
               f"({load.family} load)")  # fmt: skip
        if mesh_err.observed is not None and mesh_err.observed < 2 * _error.MIN_ORDER:
            out += ("; the mesh hardly converges (a point load on a tensioned membrane is singular: its deflection "
                    "grows like ln(1/h)): spread the load over a patch")  # fmt: skip
        return out
    k = chosen.refinements or 0
    parts = []
    if abs(current.model_error) >= tol:
        parts.append(f"the scene's model ({current.model}) is {abs(current.model_error):.2g} off the FEM: "
                     "no mesh brings it within the tolerance")  # fmt: skip
    if k:
        how = "observed" if mesh_err.observed is not None else f"calibrated for a {load.family} load"
        parts.append(f"mesh error dominates ({abs(mesh_err.error):.2g} on {triangles} triangles, order "
                     f"{mesh_err.order:.2g}, {how}): refine {k}x ({triangles * 4**k} triangles) "
                     "before changing model")  # fmt: skip
    elif needed is not None and needed < triangles:
        parts.append(f"the mesh is finer than the tolerance needs ({abs(mesh_err.error):.2g} mesh error; about "
                     f"{needed} triangles would do)")  # fmt: skip
    else:
        parts.append(f"the scene's mesh reaches the tolerance ({abs(mesh_err.error):.2g} mesh error)")
    now = current.timing.cost_per_simulated_s if current.timing else None
    if now and not (current.note and current.note.startswith("diverges")):  # (a diverging scene says so first)
        parts.append(f"{chosen.label()} costs {chosen.predicted_cost / now:.2g}x the scene as given "
                     f"({current.label()})")  # fmt: skip
    return "; ".join(parts)


def _advice_for(source, name: str, rec, load: _error.Load, current: Config, settings: dict, rp=None,
                run=None, sim=None, explicit_problem=()) -> Advice:  # fmt: skip
    """The advice for one membrane of ``source`` under ``load`` (steps 2 to 4 of the module docstring).

    ``explicit_problem``: why an explicit step cannot hold the scene's contact
    (:func:`~msmtn_mj.runtime.contact_coupling.contact_coupling_problems`): its configurations are then not timed
    and not advised.
    """
    tol, cal, dynamic, models = settings["tol"], settings["cal"], settings["dynamic"], settings["models"]
    load, u_fem = _error.converging_load(rec.mesh, rec.material, rec.fixed, load, rec.prestress)
    args = (rec.mesh, rec.material, rec.fixed, load)
    mesh_err = _error.mesh_error(*args, cal.order_of(load.family), prestress=rec.prestress, coarse=u_fem)
    if not any(mesh_err.levels):  # no load deflects it: every error would read 0 and any mesh "reach" the tolerance
        reason = (f"membrane {name!r}: its load ({'; '.join(load.parts)}) deflects it by nothing, so there is no "
                  "error to estimate: give the scene the load it is meant for (gravity, pressure, xfrc: vertex "
                  "forces, or a contact the probe run reaches)")  # fmt: skip
        return Advice(name, tol, None, current, [], rec.mesh.n_triangles, None, mesh_err, load, 0.0, reason, [], run)
    if rec.material.law is not None:  # rubber: judged against fem-rubber, which runs too; MuJoCo's flex cannot take it
        models = tuple(m for m in models if m != "mujoco-flex") + tuple(m for m in RUBBER_MODELS if m not in models)
    configs = _configs(current.timestep, models)
    wanted = sorted({c.model for c in configs} | ({rec.model} - {"custom"}))
    errs = _error.model_errors(*args, wanted, mesh_err.coarse, prestress=rec.prestress)
    omega = _error.lowest_frequency(*args, rec.masses, prestress=rec.prestress, u=u_fem)
    for cfg in [*configs, current]:
        cfg.model_error = errs.get(cfg.model, 0.0)
    for cfg in configs:
        if explicit_problem and not cfg.implicit:
            cfg.timing = _cost.Timing(None, math.nan, 0, explicit_problem[0])
            cfg.note = "not advised: " + explicit_problem[0]
            continue
        _time(source, cfg, None if rp is None else rp.peak_state)
    if current.timing is None:
        _time(source, current)
    n = rec.mesh.n_vertices
    for cfg in configs:
        _predict(cfg, mesh_err, tol, cal, omega, dynamic, n)
    if any(c.refinements for c in configs):
        _time_refined(source, name, rec, [c for c in configs if c.refinements], rp)
        for cfg in configs:
            _predict(cfg, mesh_err, tol, cal, omega, dynamic, n)
    _predict(current, mesh_err, tol, cal, omega, dynamic, n, most=0)
    feasible = [c for c in configs if c.refinements is not None]
    chosen = min(feasible, key=lambda c: c.predicted_cost) if feasible else None
    m = rec.mesh.n_triangles
    needed = _needed(mesh_err, tol - abs(chosen.model_error), m) if chosen else None
    reason = _reason(chosen, current, mesh_err, load, m, needed, tol, configs)
    graded = None
    if chosen is not None and chosen.refinements and settings.get("graded", True):
        from msmtn_mj.advice.grade import grade

        graded = grade(source, name, rec, load, configs, tol, cal.order_of(load.family), time_config=_time, u=u_fem,
                       limit=m * 4**chosen.refinements)  # fmt: skip
        if graded is not None and graded.chosen is not None and graded.chosen.predicted_cost < chosen.predicted_cost:
            uniform, chosen = chosen, graded.chosen
            reason += (f"; a mesh graded by the ZZ estimate reaches it on {graded.triangles} triangles (mesh error "
                       f"{abs(graded.mesh_error.error):.2g}, Richardson on its subdivisions) for "
                       f"{chosen.predicted_cost / uniform.predicted_cost:.2g}x the cost of "
                       f"{m * 4**uniform.refinements} uniform ({uniform.label()}): advised "
                       f"{chosen.label()} on it")  # fmt: skip
    extra = [] if sim is None else unneeded(sim, name, rp, run, configs, tol)
    return Advice(name, tol, chosen, current, configs, m, needed, mesh_err, load, omega, reason, extra, run, graded)


def _settings(tolerance, calibration, dynamic, models, graded: bool = True) -> dict:
    unknown = sorted(set(models) - set(ADVISED_MODELS) - set(RUBBER_MODELS))
    if unknown:
        raise ValueError(f"models: unknown {unknown}; choose from {', '.join(ADVISED_MODELS + RUBBER_MODELS)}")
    cal = _calibration.stored() if calibration is None else calibration
    return {"tol": _check_tolerance(tolerance), "cal": cal, "dynamic": bool(dynamic), "models": tuple(models),
            "graded": bool(graded)}  # fmt: skip


def advise(path, tolerance, *, dynamic: bool = False, calibration=None, models=ADVISED_MODELS,
           probe_steps: int | None = None, graded: bool = True) -> list[Advice]:  # fmt: skip
    """The :class:`Advice` for every membrane of scene ``path`` at relative ``tolerance`` (module docstring).

    Args:
        path: the scene file.
        tolerance: relative error of the peak deflection, in (0, 1).
        dynamic: also hold the lowest mode's frequency error of the integrator within the tolerance.
        calibration: a :class:`~msmtn_mj.advice.calibration.Calibration` (default: the stored one).
        models: models to consider (of :data:`ADVISED_MODELS`).
        probe_steps: steps of the probe run (default: the scene's).
        graded: where the advice needs a finer mesh, also seek a mesh graded by the ZZ estimate
            (:mod:`msmtn_mj.advice.grade`) and advise it where it is cheaper.

    Raises:
        ValueError: a tolerance outside (0, 1), an unknown model.
        DivergenceError: the scene diverges as given, explicit and implicit.
    """
    settings = _settings(tolerance, calibration, dynamic, models, graded)
    run = given = probe(path, steps=probe_steps)
    first = run.diverged
    if first:
        run = probe(path, steps=probe_steps, implicit=True)
        if run.diverged:
            raise DivergenceError(f"the scene diverges as given ({first}) and with the implicit step ({run.diverged})")
    sim = Simulation(path)
    mujoco.mj_forward(sim.model, sim.data)
    scene_dt = float(sim.model.opt.timestep)
    out = []
    for name, mem in sim.membranes.items():
        rec, rp = mem.record, run.membranes[name]
        current = Config(rec.model, "implicit" if given.implicit else "euler", scene_dt)  # the scene as given
        failure = f"diverges: {first}" if first else None
        current.timing = _cost.Timing(None if first else run.us_per_step, scene_dt, given.steps, failure)
        current.note = failure or ""
        load = representative_load(sim, name, rp)
        flat = flat_contacts(sim.model, mem)  # every explicit configuration runs Euler, whatever the scene's model
        held = [f"flat geoms {', '.join(map(repr, flat[:4]))} can touch it: an explicit step cannot hold a flat, "
                "hard face (ContactCouplingWarning); the implicit step does"] if flat else []  # fmt: skip
        advice = _advice_for(path, name, rec, load, current, settings, rp, run, sim, explicit_problem=held)
        if first:  # the probe that found the loads then ran the implicit step at the scene's timestep
            advice.reason = f"the scene as given diverges ({first}); probed with the implicit step; " + advice.reason
        out.append(advice)
    return out


def advise_membrane(mesh, material, tolerance, *, fixed, loads=None, pressure: float = 0.0, gravity=(0.0, 0.0, 0.0),
                    prestress=None, model: str = "msmtn", timestep: float | None = None,
                    family: str | None = None, dynamic: bool = False, calibration=None,
                    models=ADVISED_MODELS) -> Advice:  # fmt: skip
    """The :class:`Advice` for a membrane described in Python: a mesh, a material and its loads.

    The membrane is timed alone (a scene of it, :func:`~msmtn_mj.scene.spec.add_membrane`); nothing else loads,
    touches or moves it.

    Args:
        mesh: the :class:`~msmtn_mj.mesh.Mesh` (membrane frame).
        material: its :class:`~msmtn_mj.material.Material`.
        tolerance: relative error of the peak deflection, in (0, 1).
        fixed: ``(k,) int`` held vertices.
        loads: ``(n, 3) float`` nodal dead loads, or ``None``.
        pressure: follower pressure, Pa.
        gravity: ``(3,)`` m/s^2 in the membrane frame.
        prestress: as :func:`~msmtn_mj.scene.spec.add_membrane`'s.
        model: the model it would otherwise run (the "as given" row).
        timestep: the timestep it would otherwise run at, s (default: Euler at :data:`SAFETY` times its limit).
        family: ``"point"``, ``"patch"`` or ``"smooth"``: how ``loads`` act (default: ``"point"`` when at most
            three vertices carry them, else ``"smooth"``, the nodal forces then spread as a pressure field).
        dynamic: as :func:`advise`.
        calibration: as :func:`advise`.
        models: as :func:`advise`.
    """
    import tempfile
    from pathlib import Path

    from msmtn_mj.scene.spec import add_membrane

    settings = _settings(tolerance, calibration, dynamic, models)
    n = mesh.n_vertices
    f = np.zeros((n, 3)) if loads is None else np.asarray(loads, dtype=float).reshape(n, 3)
    g = np.asarray(gravity, dtype=float).reshape(3)
    loaded = np.flatnonzero(np.abs(f).sum(axis=1))
    family = family or ("point" if 0 < len(loaded) <= 3 else "smooth")
    if family not in _error.FAMILIES:
        raise ValueError(f"family must be one of {_error.FAMILIES}, got {family!r}")
    q = material.areal_density * np.tile(g, (n, 1))
    points = {}
    if family == "point":
        points = {int(v): f[v] for v in loaded}
    else:
        q = q + f / _error.nodal_areas(mesh)[:, None]
    parts = [p for p, on in ((f"gravity {np.linalg.norm(g):.3g} m/s^2", np.any(g)), (f"pressure {pressure:g} Pa",
             pressure), (f"nodal loads on {len(loaded)} vertices", len(loaded))) if on]  # fmt: skip
    load = _error.Load(q, points, float(pressure), family, parts or ["none"])
    spec = mujoco.MjSpec()
    spec.option.timestep = IMPLICIT_TIMESTEP if timestep is None else timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.gravity = [0.0, 0.0, 0.0]
    add_membrane(spec, mesh, material, name="membrane", model=model, fixed=fixed, pressure=pressure,
                 prestress=prestress)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="msmtn_advise_") as folder:
        path = Path(folder) / "membrane.xml"
        path.write_text(spec.to_xml())
        sim = Simulation(str(path))
        rec = sim.membranes["membrane"].record
        current = Config(rec.model, "euler", math.nan if timestep is None else float(timestep))
        return _advice_for(str(path), "membrane", rec, load, current, settings)
