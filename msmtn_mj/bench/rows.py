"""A selection of ``msmtn-mj bench``'s rows, to rerun one: a case, sizes, variants and timesteps.

``msmtn-mj bench --case square --triangles 20000 --variants msmtn-implicit,mujoco-flex:discrete --timestep 0.002``
runs each selected variant at each selected timestep on the case at each size, exactly as the full bench runs
its rows (:func:`msmtn_mj.bench.trade.settle`, then :func:`msmtn_mj.bench.trade.time_records`): the damped steady
state from flat against the StVK FEM, µs per step in the drop window (``us_per_step``,
``cost_per_simulated_s``) and over the whole run (``settle_cost_per_simulated_s``), with the solver, memory and
iteration fields of :mod:`msmtn_mj.bench.memory`. No stable timestep is bracketed (``stable_dt`` is
``None``, ``dt_choice`` is ``"selected"``), so the cost is per the selected timestep.

Sizes: the square of ``T`` triangles is the grid of ``c = round(sqrt(T / 2))`` cells a side, ``2 c^2``
triangles (:func:`~msmtn_mj.bench.cases.cells_for`: 20,000 is exact, 2,000 gives 32 cells and 2,048); the
disk's edge length is ``r sqrt(6 / T)`` (``T`` to within the mesher's rings). ``triangles`` in a record is the
mesh's count, ``triangles_requested`` the selection's.

Big rows (``msmtn-mj bench ... --no-contact --max-time T``):

- ``contact=False`` (``--no-contact``) sets MuJoCo's ``mjDSBL_CONTACT`` on every variant's model: no collision
  stage at all. Nothing in the bench's cases collides anyway (no floor; the membrane's flex has ``contype`` and
  ``conaffinity`` 0, the vertex bodies have no geoms), but MuJoCo's collision stage still takes arena memory
  about quadratic in the body count (:mod:`msmtn_mj.bench.scale`), which a square of 100,000 triangles
  (50,625 vertex bodies) does not fit. Records carry ``contact_disabled`` and ``ncon`` (the contacts at the end
  of the whole run: 0 either way in these cases).
- ``max_time`` (``--max-time T``, simulated s) ends the whole run at ``T`` if it has not come to rest before
  (:attr:`~msmtn_mj.bench.settings.Settings.max_time`, 3 s by default), the same ``T`` for every variant and
  timestep of the selection; the record carries ``max_time`` and ``settle_time`` (simulated s run, in whole
  chunks of at least 10 steps, so at 20 ms it can pass ``T`` by up to a chunk). A run stopped there has
  ``settled`` false, its ``rel_error`` is the state's at ``T``, and ``settle_cost_per_simulated_s`` is the cost of
  the run's first ``settle_time`` s: the drop and its first swings, the dearest part for an implicit step.
"""

from __future__ import annotations

import dataclasses
import math
import time

import mujoco

from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import trade as bench
from msmtn_mj.bench.scale import MAX_BODIES
from msmtn_mj.bench.settings import Settings, machine
from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.native.linear import SOLVERS

#: The cases a selection can name.
CASES = ("square", "disk")
#: Fewest triangles of a selection: the 2 x 2 grid, one free vertex.
MIN_TRIANGLES = 8
#: Bytes of arena MuJoCo's collision stage asks per ordered pair of bodies, even where nothing collides
#: (``2 nbody (nbody - 1)``: 4,946,046,340 bytes at 49,730 bodies, mujoco 4.1.0): a case whose pairs alone pass
#: the scenes' arena (:data:`~msmtn_mj.bench.cases.ARENA_BYTES`) needs ``contact=False``.
COLLISION_BYTES_PER_PAIR = 2


def variant_name(v: bc.Variant) -> str:
    """``model`` for Euler, else ``model:integrator``, or ``model:solver`` (``msmtn-implicit:sparse-ldl``)."""
    if v.implicit and v.solver != "auto":
        return f"{v.model}:{v.solver}"
    return v.model if v.integrator == "euler" else f"{v.model}:{v.integrator}"


#: The selectable variants: the bench's, then the implicit step with each linear solver named.
SELECTABLE = bc.VARIANTS + tuple(bc.Variant("msmtn-implicit", solver=s) for s in SOLVERS)
#: Names of the selectable variants, in that order.
VARIANT_NAMES = tuple(variant_name(v) for v in SELECTABLE)


def _items(name: str, text: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",")]
    if not items or not all(items):
        raise ValueError(f"{name} must be a comma-separated list without empty items, got {text!r}")
    return items


def parse_variants(text: str) -> list[bc.Variant]:
    """The variants of a comma list of :data:`VARIANT_NAMES` (``ValueError`` naming an unknown one)."""
    out = []
    for item in _items("--variants", text):
        if item not in VARIANT_NAMES:
            raise ValueError(f"--variants: unknown variant {item!r}; choose from {', '.join(VARIANT_NAMES)}")
        v = SELECTABLE[VARIANT_NAMES.index(item)]
        if v not in out:
            out.append(v)
    return out


def parse_sizes(text: str) -> list[int]:
    """Triangle counts of a comma list, each an integer of at least :data:`MIN_TRIANGLES`."""
    out = []
    for item in _items("--triangles", text):
        try:
            value = int(item)
        except ValueError:
            raise ValueError(f"--triangles must be integers, got {item!r}") from None
        if value < MIN_TRIANGLES:
            raise ValueError(f"--triangles: {value} is too few; at least {MIN_TRIANGLES} (a 2 x 2 grid)")
        out.append(value)
    return out


def parse_timesteps(text: str) -> list[float]:
    """Timesteps (s) of a comma list, each positive and finite."""
    out = []
    for item in _items("--timestep", text):
        try:
            value = float(item)
        except ValueError:
            raise ValueError(f"--timestep must be numbers (s), got {item!r}") from None
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"--timestep must be positive and finite, got {item!r}")
        out.append(value)
    return out


def parse_max_time(text: str) -> float:
    """The whole run's longest simulated time (s): one positive, finite number."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"--max-time must be a number of simulated seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"--max-time must be positive and finite (simulated s), got {text!r}")
    return value


def disable_contact(model: mujoco.MjModel) -> None:
    """Switch MuJoCo's collision stage off on ``model`` (``mjDSBL_CONTACT``): no contacts, no collision arena."""
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


def selected_case(name: str, triangles: int, *, contact: bool = True) -> bc.Case:
    """The case ``name`` of :data:`CASES` at about ``triangles`` triangles (module docstring).

    Raises:
        ValueError: an unknown case, too few triangles for a free vertex, more vertex bodies than MuJoCo holds, or
            (``contact`` on) more than MuJoCo's collision stage fits in the arena (:data:`COLLISION_BYTES_PER_PAIR`).
    """
    if name not in CASES:
        raise ValueError(f"--case: unknown case {name!r}; choose from {', '.join(CASES)}")
    if int(triangles) < MIN_TRIANGLES:
        raise ValueError(f"--triangles: {triangles} is too few; at least {MIN_TRIANGLES} (a 2 x 2 grid)")
    if name == "square":
        n = bc.cells_for(triangles)
        if (n + 1) ** 2 + 1 >= MAX_BODIES:
            raise ValueError(f"--triangles: {triangles} gives {(n + 1) ** 2} vertex bodies; MuJoCo holds fewer "
                             f"than {MAX_BODIES} bodies")  # fmt: skip
        case = bc.square_case(triangles)
    else:
        case = bc.disk_case(bc.DISK_RADIUS * math.sqrt(6.0 / triangles))
    if case.mesh.n_vertices + 1 >= MAX_BODIES:
        raise ValueError(f"--triangles: {triangles} gives {case.mesh.n_vertices} vertex bodies; MuJoCo holds "
                         f"fewer than {MAX_BODIES} bodies")  # fmt: skip
    if case.mesh.n_vertices <= len(case.fixed):
        raise ValueError(f"--triangles: {triangles} is too few for the {name}: its mesh has no free vertex")
    nbody = case.mesh.n_vertices - len(case.fixed) + 1
    pairs = COLLISION_BYTES_PER_PAIR * nbody * (nbody - 1)
    if contact and pairs > bc.ARENA_BYTES:
        raise ValueError(f"--triangles: {triangles} gives {nbody} bodies, whose pairs take {pairs / 2**20:.0f} MiB of "
                         f"MuJoCo's collision arena (the scenes have {bc.ARENA_BYTES / 2**20:.0f} MiB): "
                         "pass --no-contact")  # fmt: skip
    return case


def selected_records(case: str, sizes, variants, timesteps, settings: Settings = Settings(), log=None, *,
                     contact: bool = True, max_time: float | None = None) -> list[dict]:  # fmt: skip
    """The records of a selection: every variant at every timestep on the case at every size.

    Every case is built (and checked) before any run. The variants and timesteps of one size are timed together
    (interleaved repeats, :func:`msmtn_mj.bench.trade.time_records`). Non-finite numbers become ``None``.

    Args:
        case: a name of :data:`CASES`.
        sizes: triangle counts (:func:`parse_sizes`).
        variants: :class:`~msmtn_mj.bench.cases.Variant` list (:func:`parse_variants`).
        timesteps: timesteps, s (:func:`parse_timesteps`).
        settings: the effort of each run.
        log: ``str -> None`` progress messages.
        contact: ``False``: MuJoCo's collision stage off on every model (:func:`disable_contact`).
        max_time: the whole run's longest simulated time, s (:func:`parse_max_time`); ``None``: ``settings``'.
    """
    log = log or (lambda msg: None)
    if not variants or not timesteps or not sizes:
        raise ValueError("a selection needs at least one size, variant and timestep")
    if max_time is not None:
        settings = dataclasses.replace(settings, max_time=parse_max_time(max_time))
    cases = [(t, selected_case(case, t, contact=contact)) for t in sizes]
    info, out = machine(), []
    for requested, c in cases:
        t0 = time.perf_counter()
        ref = bc.fem_reference(c)
        log(f"{c.name}: FEM reference {time.perf_counter() - t0:.1f} s")
        runs = []
        t0 = time.perf_counter()
        scenes = bc.build_scenes(c, variants)
        log(f"{c.name}: {len(scenes)} scenes built, {time.perf_counter() - t0:.1f} s")
        for sc in scenes:
            if not contact:
                disable_contact(sc.model)
            v = sc.variant
            base = {"model": v.model, "integrator": v.integrator, "variant": variant_name(v), "case": c.name,
                    "triangles": c.triangles, "triangles_requested": requested, "vertices": c.mesh.n_vertices,
                    "callback": v.callback, "stable_dt": None, "stable_dt_capped": False,
                    "dt_choice": "selected", "contact_disabled": not contact,
                    "max_time": settings.max_time}  # fmt: skip
            for dt in timesteps:
                t1 = time.perf_counter()
                rec = base | {"dt": dt, "settle_time": None, "ncon": None}
                try:
                    s = bench.settle(sc, dt, settings)
                except DivergenceError as exc:  # the native guard stopped a run past its stable limit
                    runs.append((sc, rec | {"settled": False, "note": f"diverged at this timestep: {exc}"}, None))
                    log(f"{c.name}: {v.label} at {dt:g} s: diverged")
                    continue
                rel, centre = bench._errors(s.value, ref, c.centre)
                rec |= {"rel_error": rel, "centre_error": centre, "settle_steps": s.steps, "settled": s.converged,
                        "settle_time": s.steps * dt, "ncon": int(sc.data.ncon)}  # fmt: skip
                runs.append((sc, rec, s))
                end = "to rest" if s.converged else f"(not at rest at {s.steps * dt:g} s)"
                log(f"{c.name}: {v.label} at {dt:g} s: {s.steps} steps {end}, {time.perf_counter() - t1:.1f} s")
        out += [r | {"section": "trade", "machine": info} for r in bench.time_records(runs, settings)]
    return bench.strict(out)
