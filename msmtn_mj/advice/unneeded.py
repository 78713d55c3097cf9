r"""What a scene pays for that its membrane may not need, from the probe run: :func:`unneeded`.

* contact on a membrane nothing touched in the probe, where the probe ran the whole run (a probe cut short by
  its CPU budget says so, and :func:`msmtn_mj.app.advise.applied` keeps the contact);
* ``msmtn-classic``'s iterated slaves (``msmtn`` condenses them in closed form and is the StVK CST at any strain);
* Kelvin–Voigt (strain-rate) damping that lowers the explicit timestep limit below :data:`DAMPING_LIMIT_FRACTION`
  of the undamped one;
* vertex bodies of free vertices that moved less than :data:`STILL_FRACTION` of the peak deflection.
"""

from __future__ import annotations

import numpy as np

from msmtn_mj.advice.probe import Probe
from msmtn_mj.runtime.simulation import Simulation
from msmtn_mj.runtime.stability import stable_timestep

#: A free vertex that moved less than this fraction of the peak deflection in the probe "never moves".
STILL_FRACTION = 1e-3
#: Damping is reported as limiting the timestep when it lowers the explicit limit below this fraction.
DAMPING_LIMIT_FRACTION = 0.9


def unneeded(sim: Simulation, name: str, rec_probe, probe_run: Probe, configs: list, tol: float) -> list[str]:
    """What membrane ``name`` pays for that the probe says it may not need (module docstring).

    Args:
        sim: the scene as given.
        name: the membrane.
        rec_probe: its :class:`~msmtn_mj.advice.probe.MembraneProbe`.
        probe_run: the :class:`~msmtn_mj.advice.probe.Probe`.
        configs: the configurations considered (their model errors).
        tol: the tolerance.
    """
    mem = sim.membranes[name]
    rec = mem.record
    out = []
    if rec.contact and rec_probe.contacts_seen == 0 and probe_run.steps >= probe_run.planned:
        out.append(f"contact: the membrane collides, but nothing touched it in the probe ({probe_run.sim_time:.3g} s "
                   "simulated); switch it off (contact=false, or run --advise)")  # fmt: skip
    elif rec.contact and rec_probe.contacts_seen == 0:  # the rest of the run may touch it: not "contact:" (applied)
        out.append(f"contact kept: nothing touched the membrane in the probe, but the probe stopped at its "
                   f"CPU budget after {probe_run.steps} of {probe_run.planned} steps")  # fmt: skip
    errs = {c.model: c.model_error for c in configs if c.integrator == "euler"}
    if rec.model == "msmtn-classic":
        linear = abs(errs.get("msmtn-linear", 0.0))
        out.append(f"slaves iterated: msmtn-classic solves each slave's equilibrium every step; at this peak "
                   f"strain ({rec_probe.peak_strain:.2g}) msmtn-linear's condensation is {linear:.1e} off the FEM, "
                   "and msmtn (closed-form condensation, the StVK CST at any strain) costs less")  # fmt: skip
    beta = float(rec.damping.strain)
    if beta > 0 and rec.model != "mujoco-flex":
        kw = dict(model=rec.model, integrator="euler", fixed=rec.fixed)
        with_d = stable_timestep(rec.mesh, rec.material, damping=type(rec.damping)(strain=beta), **kw).dt_limit
        without = stable_timestep(rec.mesh, rec.material, **kw).dt_limit
        if with_d < DAMPING_LIMIT_FRACTION * without:
            out.append(f"damping: the strain-rate damping ({beta:g} s) limits the explicit timestep to {with_d:.3g} s "
                       f"({without:.3g} s without)")  # fmt: skip
    peak = rec_probe.peak_deflection
    if peak > 0:
        still = int(np.count_nonzero(rec_probe.max_displacement[rec.free] < STILL_FRACTION * peak))
        if still:
            out.append(f"vertex bodies: {still} of {len(rec.free)} free vertices moved less than "
                       f"{STILL_FRACTION:.1%} of the peak deflection ({peak:.3g} m) in the probe; holding them "
                       f"(fixed=) drops {3 * still} dofs")  # fmt: skip
    return out
