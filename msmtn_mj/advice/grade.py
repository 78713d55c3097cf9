r"""The graded alternative of an advice that needs a finer mesh: :func:`grade`.

Where uniform subdivision reaches the tolerance only after ``k >= 1`` subdivisions, :func:`grade` looks for a
graded mesh of the membrane's flat domain that reaches it with fewer triangles:

1. the ZZ estimate (:mod:`msmtn_mj.advice.estimator`) of the FEM on the scene's mesh gives the first count, from
   a graded mesh's error falling as ``1 / N`` (:data:`GRADED_ORDER_N`, an optimally graded CST's energy error
   squared);
2. :func:`msmtn_mj.advice.grading.adapt` grades a mesh of that count under the representative load;
3. its mesh error is measured as the uniform one is, by Richardson on its own midpoint subdivisions
   (:func:`msmtn_mj.advice.error.mesh_error`), and the count corrected by the same law until the error is within
   :data:`MARGIN` of the budget (the tolerance less the model's error), at most :data:`ROUNDS` times;
4. the scene with the graded membrane (:func:`msmtn_mj.scene.regrade.graded_scene`) is timed for every
   configuration the error allows (an explicit step's limit falls with the smallest triangle, so it is measured,
   not scaled).

The advice takes the graded configuration where it is the cheapest (:mod:`msmtn_mj.advice.advise`).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from dataclasses import dataclass

from msmtn_mj.advice import error as _error
from msmtn_mj.advice import grading as _grading
from msmtn_mj.mesh.graded import plane_frame

#: The graded mesh's deflection error falls as ``N^-GRADED_ORDER_N`` (what the count is corrected with).
GRADED_ORDER_N = 1.0
#: The graded mesh aims at this fraction of the error budget (the check's truth is another extrapolation).
MARGIN = 0.8
#: A mesh within the budget whose error is above this fraction of the target ends the search (else a smaller
#: count is tried).
CLOSE = 0.7
#: Counts tried before the graded alternative is given up.
ROUNDS = 4
#: Fewest triangles of a graded mesh.
MIN_TRIANGLES = 50


@dataclass
class GradedChoice:
    """The graded alternative of one membrane's advice.

    Attributes:
        graded: the :class:`~msmtn_mj.advice.grading.Graded` mesh, its held vertices and load.
        mesh_error: its :class:`~msmtn_mj.advice.error.MeshError` (Richardson on its subdivisions).
        zz_error: the ZZ estimate of its relative deflection error.
        configs: the configurations timed on it (copies, ``refinements = 0``).
        chosen: the cheapest of them within the tolerance, or ``None``.
        note: why there is none, where there is none.
    """

    graded: _grading.Graded
    mesh_error: _error.MeshError
    zz_error: float
    configs: list
    chosen: object = None
    note: str = ""

    @property
    def triangles(self) -> int:
        """The graded mesh's triangles."""
        return self.graded.triangles


def flat(mesh) -> bool:
    """Whether ``mesh`` lies in a plane (a graded mesh needs a planar domain)."""
    try:
        plane_frame(mesh)
    except ValueError:
        return False
    return True


def choose_count(mesh, material, fixed, load, budget: float, *, order: float, limit: int, u=None, prestress=None,
                 rounds: int = ROUNDS):  # fmt: skip
    """``(Graded, MeshError)``: the graded mesh whose mesh error is within ``MARGIN * budget`` (module docstring).

    ``None`` where none with fewer than ``limit`` triangles reaches it in ``rounds`` counts.
    """
    g = _grading.Graded(mesh, fixed, load)
    if u is None:
        _grading.solve(g, material, prestress)
    else:
        g.u = u
        from msmtn_mj.advice.estimator import estimate

        g.estimate = estimate(mesh, material, u)
    target = MARGIN * budget
    count = max(MIN_TRIANGLES, int(mesh.n_triangles * (g.estimate.deflection_error / target) ** (1 / GRADED_ORDER_N)))
    start, best = g, None
    for _ in range(rounds):
        if count >= limit:
            break
        g = _grading.adapt(mesh, material, fixed, load, count, prestress=prestress, start=start)
        err = _error.mesh_error(g.mesh, material, g.fixed, g.load, order, prestress=prestress, coarse=g.u)
        if abs(err.error) <= budget and g.triangles < limit and (best is None or g.triangles < best[0].triangles):
            best = (g, err)
        if best is not None and abs(err.error) >= CLOSE * target:  # within the budget and near the target
            break
        count = max(MIN_TRIANGLES, int(math.ceil(g.triangles * (abs(err.error) / target) ** (1 / GRADED_ORDER_N))))
    return best


def grade(source, name: str, rec, load, configs, tol: float, order: float, *, limit: int, time_config,
          u=None) -> GradedChoice | None:  # fmt: skip
    """The graded alternative (module docstring), or ``None`` where the domain is not flat or none is cheaper.

    Args:
        source: the scene file.
        name: the membrane.
        rec: its record.
        load: its representative :class:`~msmtn_mj.advice.error.Load` on ``rec.mesh``.
        configs: the advice's configurations (their ``model_error`` filled).
        tol: the tolerance.
        order: the load family's calibrated order (Richardson's fallback).
        limit: triangles of the uniform advice: a graded mesh must have fewer.
        time_config: ``(scene path, Config) -> None``, the advice's timing of one configuration.
        u: the FEM's ``(n, 3)`` solution on ``rec.mesh`` under ``load``, where already solved.
    """
    from msmtn_mj.scene.regrade import graded_scene, regradable
    from msmtn_mj.scene.remesh import RemeshError

    if not flat(rec.mesh) or not regradable(source, rec):
        return None
    usable = [
        c
        for c in configs
        if math.isfinite(c.model_error)
        and abs(c.model_error) < tol
        and c.timing is not None
        and c.timing.us_per_step is not None
    ]  # not advised, or failed: not here
    if not usable:
        return None
    budget = tol - min(abs(c.model_error) for c in usable)
    found = choose_count(rec.mesh, rec.material, rec.fixed, load, budget, order=order, limit=limit, u=u,
                         prestress=rec.prestress)  # fmt: skip
    if found is None:
        return None
    g, err = found
    try:
        path = graded_scene(source, name, g.mesh, g.fixed, record=rec)
    except (RemeshError, OSError, ValueError):
        return None
    timed = []
    try:
        for cfg in usable:
            if abs(err.error) + abs(cfg.model_error) > tol:
                continue
            new = dataclasses.replace(cfg, timing=None, refined_timing=None, note="",
                                      timestep=cfg.timestep if cfg.implicit else math.nan)  # fmt: skip
            time_config(str(path), new)
            if new.timing is None or new.timing.us_per_step is None or new.timing.failure:
                continue
            new.refinements = 0
            new.predicted_error = abs(err.error) + abs(new.model_error)
            new.predicted_cost = new.timing.cost_per_simulated_s
            timed.append(new)
    finally:
        shutil.rmtree(path.parent.parent, ignore_errors=True)
    chosen = min(timed, key=lambda c: c.predicted_cost) if timed else None
    note = "" if chosen else "no configuration ran on the graded mesh"
    return GradedChoice(g, err, g.estimate.deflection_error, timed, chosen, note)
