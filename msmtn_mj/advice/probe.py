r"""A probe run of a scene as it is given: what its membranes go through, and what a step costs.

:func:`probe` runs the scene with its run directives (:class:`~msmtn_mj.runtime.simulation.Simulation`, as
``msmtn-mj run`` does) for its ``steps=`` (or :data:`DEFAULT_STEPS`), at most :data:`WALL_BUDGET` CPU
seconds, and records for each membrane (:class:`MembraneProbe`): the peak deflection and the state there,
each vertex's largest displacement, the peak principal Green strain, and the contact forces on its vertices at
the instant of the largest total contact force. A run that diverges stops the probe; the error is kept
(:attr:`Probe.diverged`).

:func:`representative_load` turns what the scene and the probe say into the membrane's
:class:`~msmtn_mj.advice.error.Load`: gravity, the peak of a pressure schedule, ``xfrc:`` vertex forces, and the
normal part of the contact forces at their peak, as a pressure field.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from msmtn_mj.advice import error as _error
from msmtn_mj.runtime.divergence import DivergenceError
from msmtn_mj.runtime.simulation import Simulation

#: Steps of a probe when the scene does not say.
DEFAULT_STEPS = 1000
#: Longest probe, CPU s.
WALL_BUDGET = 30.0


@dataclass
class MembraneProbe:
    """What one membrane went through in the probe (membrane frame).

    Attributes:
        peak_deflection: largest vertex displacement, m.
        max_displacement: ``(n,) float`` each vertex's largest displacement, m.
        peak_strain: largest principal Green strain of any triangle.
        peak_contact: largest total contact force, N (0: no contact).
        contact_forces: ``(n, 3) float`` contact force on each vertex at that instant.
        contacts_seen: steps with at least one contact on the membrane.
        peak_state: ``mjSTATE_FULLPHYSICS`` state at the peak deflection.
    """

    peak_deflection: float
    max_displacement: np.ndarray
    peak_strain: float = 0.0
    peak_contact: float = 0.0
    contact_forces: np.ndarray | None = None
    contacts_seen: int = 0
    peak_state: np.ndarray | None = field(default=None, repr=False)


@dataclass
class Probe:
    """A probe run: per-membrane records, steps, simulated and CPU time, divergence.

    Attributes:
        membranes: ``{name: MembraneProbe}``.
        steps: steps run.
        planned: steps the scene asks for.
        sim_time: simulated s.
        us_per_step: CPU µs per step.
        timestep: the scene's timestep, s.
        implicit: whether the probe ran the implicit step.
        diverged: the divergence's message, ``None`` if it ran.
    """

    membranes: dict
    steps: int
    planned: int
    sim_time: float
    us_per_step: float
    timestep: float
    implicit: bool
    diverged: str | None = None


def _principal(strain: np.ndarray) -> float:
    """Largest principal value of Voigt ``(xx, yy, 2 xy)`` strains ``(m, 3)``."""
    a, b, c = strain[:, 0], strain[:, 1], 0.5 * strain[:, 2]
    return float(np.max(0.5 * (a + b) + np.sqrt(0.25 * (a - b) ** 2 + c**2))) if len(strain) else 0.0


def _contact(sim, name: str):
    if not sim.collides(name):
        return None
    report = sim.contacts(name)
    _, rot = sim.membranes[name].frame(sim.data)
    return report.count, float(np.linalg.norm(report.total)), report.vertex @ rot


def probe(path, *, steps: int | None = None, implicit: bool = False, wall_budget: float = WALL_BUDGET,
          every: int = 5) -> Probe:  # fmt: skip
    """Run scene ``path`` as given and record what its membranes go through (module docstring).

    Args:
        path: the scene.
        steps: steps to run (default the scene's ``steps=``, else :data:`DEFAULT_STEPS`).
        implicit: run the implicit step (as ``msmtn-mj run --implicit``).
        wall_budget: stop after this many CPU seconds of this process.
        every: sample the membranes every this many steps.
    """
    sim = Simulation(path, implicit=implicit)
    m, d = sim.model, sim.data
    planned = int(steps if steps is not None else sim.directives.steps or DEFAULT_STEPS)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    recs = {name: MembraneProbe(0.0, np.zeros(mem.mesh.n_vertices)) for name, mem in sim.membranes.items()}
    done, diverged = 0, None
    start = time.process_time()
    try:  # around the with: leaving it raises what the callback recorded, as after a user's run
        with sim:
            while done < planned and time.process_time() - start < wall_budget:
                chunk = min(every, planned - done)
                sim.step(chunk)
                done += chunk
                mujoco.mj_forward(m, d)
                for name, rec in recs.items():
                    _sample(sim, name, rec, spec)
    except DivergenceError as exc:
        diverged = str(exc).splitlines()[0]
    wall = time.process_time() - start
    return Probe(recs, done, planned, float(d.time), 1e6 * wall / max(done, 1), float(m.opt.timestep), implicit,
                 diverged)  # fmt: skip


def _sample(sim, name: str, rec: MembraneProbe, spec) -> None:
    mem = sim.membranes[name]
    u = np.linalg.norm(mem.displacements(sim.data), axis=1)
    np.maximum(rec.max_displacement, u, out=rec.max_displacement)
    if u.max() > rec.peak_deflection:
        rec.peak_deflection = float(u.max())
        rec.peak_state = np.zeros(mujoco.mj_stateSize(sim.model, spec))
        mujoco.mj_getState(sim.model, sim.data, rec.peak_state, spec)
    rec.peak_strain = max(rec.peak_strain, _principal(mem.strain(sim.data)))
    seen = _contact(sim, name)
    if seen is not None and seen[0]:
        rec.contacts_seen += 1
        if seen[1] > rec.peak_contact:
            rec.peak_contact, rec.contact_forces = seen[1], seen[2]


def representative_load(sim: Simulation, name: str, rec_probe) -> _error.Load:
    """The membrane's load (module docstring of :mod:`msmtn_mj.advice.error`), membrane frame."""
    mem = sim.membranes[name]
    rec, m, d = mem.record, sim.model, sim.data
    _, rot = mem.frame(d)
    n = rec.mesh.n_vertices
    q = np.zeros((n, 3))
    parts = []
    g = rot.T @ np.asarray(m.opt.gravity)
    if np.any(g) and rec.material.areal_density > 0:
        q += rec.material.areal_density * g
        parts.append(f"gravity {np.linalg.norm(g):.3g} m/s^2")
    points = {}
    for body, wrench in sim.directives.xfrc.items():
        if body in rec.bodies:
            points[int(rec.free[rec.bodies.index(body)])] = rot.T @ wrench[:3]
    if points:
        parts.append(f"{len(points)} vertex force(s), {max(np.linalg.norm(f) for f in points.values()):.3g} N")
    pressure = float(mem.pressure)
    sched = sim.directives.pressure.get(name)
    if sched is not None:
        horizon = (sim.directives.steps or 1000) * float(m.opt.timestep)
        samples = [sched(t) for t in np.linspace(0.0, horizon, 201)]
        pressure = max(samples, key=abs)
    if pressure:
        parts.append(f"pressure {pressure:.3g} Pa (peak)")
    if rec_probe is not None and rec_probe.peak_contact > 0 and rec_probe.contact_forces is not None:
        area = _error.nodal_areas(rec.mesh)
        q[:, 2] += rec_probe.contact_forces[:, 2] / area  # the normal part: a contact patch pressing the membrane
        parts.append(f"contact {rec_probe.peak_contact:.3g} N (probe's peak)")
    family = "point" if points else "patch" if rec_probe is not None and rec_probe.peak_contact > 0 else "smooth"
    return _error.Load(q, points, pressure, family, parts or ["none"])
