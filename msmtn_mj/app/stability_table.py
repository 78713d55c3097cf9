"""The stability table (``msmtn-mj stability``): the largest stable timestep at the extremes.

For each extreme (nearly incompressible and auxetic materials, slivers, an obtuse triangle, stiff and soft
materials, large pre-strain, near-zero slave springs), each model and MuJoCo integrator, a bisection on the
timestep finds the largest one that stays stable over a long run, as a fraction of the estimate of
:func:`msmtn_mj.runtime.stability.stable_timestep`, and whether energy stays bounded without damping.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.linalg
import scipy.sparse.linalg

from msmtn_mj.bench.settings import Quiet
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.runtime.stability import (
    _MJ_INTEGRATORS,
    TimestepEstimate,
    _resolve_elastic,
    bracket_stable_timestep,
    stable_timestep_for_model,
)

# ------------------------------------------------------------------------------------------ stability table
#: Models and MuJoCo integrators of the stability table.
TABLE_MODELS = ("msmtn", "msmtn-classic", "msmtn-linear", "vangelder", "lloyd", "mujoco-flex")
TABLE_INTEGRATORS = ("euler", "implicitfast", "rk4")
#: A run is unstable when the energy of its motion grows by more than this factor or turns non-finite.
GROWTH_LIMIT = 10.0
#: Largest initial velocity: this many smallest triangle altitudes times ``omega_max`` (linear regime).
PERTURBATION = 1e-4
#: The initial velocities are a seeded random mix of the modes up to this fraction of ``omega_max``...
LOW_MODES = 0.5
#: ... plus all modes at this relative amplitude, the seed an instability grows from. Exciting the top modes
#: fully would make a stable symplectic-Euler run's energy swing by up to ``(1 + f) / (1 - f)`` at ``f`` of
#: the limit, which the growth criterion would mistake for instability near ``f = 1``.
HIGH_MODE_SEED = 1e-6
#: Tangents with ``lambda_min < -STATIC_RTOL lambda_max`` are statically unstable: no timestep is stable.
STATIC_RTOL = 1e-9
#: In-plane displacement (in smallest altitudes) of the strained-tangent probe, i.e. strains of about 1e-3.
STRAIN_PROBE = 1e-3
#: The drift run (energy bounded without damping?) runs at this fraction of the estimate.
DRIFT_FRACTION = 0.5
_CHECK_EVERY = 10  # elastic energy every this many steps (kinetic energy every step)
_BRACKET = (0.97, 1.03)  # first probes, fractions of the estimate
_EXPAND = 1.25  # bracket expansion factor
_FRACTION_RANGE = (1.0 / 64.0, 16.0)  # outside it the search stops
_BASE_MATERIAL = Material(1e6, 0.3, 1e-3, 1000.0)  # rubber-like sheet, 1 kg/m^2


@dataclass(frozen=True)
class Extreme:
    """One extreme case of the table: a tiny mesh with its boundary fixed, a material, a pre-stretch.

    Attributes:
        name: label.
        mesh: rest mesh (1 m square or similar, 4 x 4 cells or fewer).
        material: its material.
        stretch: in-plane scale of the held boundary (1: unstressed; 2: 100 % engineering strain).
    """

    name: str
    mesh: Mesh
    material: Material
    stretch: float = 1.0


def squashed_grid(min_angle_deg: float, n: int = 4) -> Mesh:
    """A 1 m ``n x n`` grid whose second row of cells is squashed to slivers of smallest angle ``min_angle_deg``."""
    base = Mesh.grid(1.0, 1.0, n, n)
    ys = np.linspace(-0.5, 0.5, n + 1)
    ys[2] = ys[1] + (1.0 / n) * math.tan(math.radians(min_angle_deg))
    v = base.vertices.copy()
    v[:, 1] = np.tile(ys, n + 1)
    return Mesh(v, base.triangles)


def obtuse_grid(max_angle_deg: float = 170.0, n: int = 4) -> Mesh:
    """A 1 m ``n x n`` grid with one vertex moved so that a triangle has a ``max_angle_deg`` corner."""
    base = Mesh.grid(1.0, 1.0, n, n)
    h = 1.0 / n
    v = base.vertices.copy()
    mid = np.array([-0.5 + 1.5 * h, -0.5 + 1.5 * h, 0.0])  # middle of cell (1, 1)'s diagonal
    half_diag = h / math.sqrt(2.0)
    d = half_diag / math.tan(math.radians(max_angle_deg / 2.0))
    v[2 * (n + 1) + 1] = mid + d * np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)  # vertex (2, 1)
    return Mesh(v, base.triangles)


def equilateral_patch(n: int = 4, size: float = 1.0) -> Mesh:
    """A parallelogram of ``n x n`` cells, each split into two equilateral triangles of side ``size / n``."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    h = size / n
    v = np.column_stack([h * (i + 0.5 * j).ravel(), h * math.sqrt(0.75) * j.ravel(), np.zeros(i.size)])
    ci, cj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v00 = (ci * (n + 1) + cj).ravel()
    v10, v01, v11 = v00 + n + 1, v00 + 1, v00 + n + 2
    tris = np.concatenate([np.stack([v00, v10, v01], 1), np.stack([v10, v11, v01], 1)])
    return Mesh(v - v.mean(axis=0), tris)


def extremes() -> list[Extreme]:
    """The table's extreme cases (issue 6)."""
    grid, m0 = Mesh.grid(1.0, 1.0, 4, 4), _BASE_MATERIAL

    def mat(**kw):
        args = dict(young=m0.young, poisson=m0.poisson, thickness=m0.thickness, density=m0.density) | kw
        return Material(**args)

    cases = [Extreme("baseline nu=0.3", grid, m0)]
    cases += [Extreme(f"nu={nu}", grid, mat(poisson=nu)) for nu in (0.49, 0.499, -0.5)]
    cases += [Extreme(f"min angle {a} deg", squashed_grid(a), m0) for a in (1, 2, 5)]
    cases += [Extreme("obtuse 170 deg", obtuse_grid(170.0), m0)]
    cases += [Extreme(f"young={e:g}", grid, mat(young=e)) for e in (1.0, 1e9)]
    cases += [Extreme(f"strain {round(100 * (s - 1))} %", grid, m0, s) for s in (1.05, 1.25, 2.0)]
    cases += [Extreme("nu=1/3+1e-7 equilateral", equilateral_patch(), mat(poisson=1.0 / 3.0 + 1e-7))]
    return cases


class StabilityProbe:
    """One extreme and one model in MuJoCo (Python callback), run at any integrator and timestep.

    The boundary is held; a pre-stretched case scales the held boundary and relaxes the interior by Newton
    steps (the elastic model keeps the unstretched rest mesh). Each run starts from that state, without
    gravity, with seeded random velocities: the modes of :math:`M^{-1}K` up to :data:`LOW_MODES` of the
    highest frequency plus every mode at :data:`HIGH_MODE_SEED`; its motion energy (kinetic plus elastic,
    minus the start's elastic energy) is watched.

    Attributes:
        static_ratio: ``lambda_min / lambda_max`` of the start state's ``M^-1 K`` (negative: static instability).
        strained_ratio: the same for the in-plane dofs after random in-plane displacements of up to
            :data:`STRAIN_PROBE` smallest altitudes (strains of that order): negative where the model loses
            in-plane stability within a small strain of the start (an FEM membrane does not).

    Args:
        extreme: the case.
        model: a name of :data:`TABLE_MODELS`.
        damping: the membrane's damping (:func:`msmtn_mj.scene.spec.add_membrane`); the table runs undamped.
    """

    def __init__(self, extreme: Extreme, model: str, *, damping=None):
        from msmtn_mj.elastic.forces import SpringModel
        from msmtn_mj.scene.spec import add_membrane

        self.extreme, self.model_name = extreme, model
        rest, mat, s = extreme.mesh, extreme.material, extreme.stretch
        stretched = s != 1.0
        if stretched and model == "mujoco-flex":
            raise ValueError("mujoco-flex has no pre-stretched rest state here (its rest is the flex's)")
        placed = Mesh(rest.vertices * np.array([s, s, 1.0]), rest.triangles) if stretched else rest
        scene_mat = Material(mat.young, mat.poisson, mat.thickness, mat.density / s**2)  # same masses
        self._factory = (lambda: SpringModel(rest, mat, model)) if stretched else None
        spec = mujoco.MjSpec()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # MuJoCo's spurious "flex ... has no passive forces"
            add_membrane(
                spec,
                placed,
                scene_mat,
                name="m",
                model=self._factory() if stretched else model,
                fixed=placed.boundary_vertices(),
                damping=damping,
            )
            self.m = spec.compile()
        self.m.opt.gravity[:] = 0.0
        self.m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        self.d = mujoco.MjData(self.m)
        mem = self._membranes()["m"]
        plan = mem.plan
        self._qadr = self.m.jnt_qposadr[plan.joint]
        self._dof, self._mass = plan.dof, np.repeat(plan.mass[:, None], 3, axis=1)
        x = placed.vertices.copy()
        if stretched:
            x = self._relax(mem.elastic, x, plan.free)
        self._q0 = (x - placed.vertices)[plan.free]
        self._set_state(np.zeros_like(self._q0))
        self.estimates = {}
        elastic = mem.elastic if not mem.mujoco_flex else _resolve_elastic(model, rest, mat)[0]  # StVK, as MuJoCo
        altitude = (
            2.0
            * np.abs(placed.areas())
            / np.linalg.norm(np.diff(placed.vertices[placed.triangles][:, [0, 1, 2, 0]], axis=1), axis=2).max(axis=1)
        )
        self._h = float(altitude.min())
        self.static_ratio, self._v_dir = self._modes(elastic, x, plan)
        rng = np.random.default_rng(1)
        shaken = x.copy()
        shaken[plan.free, :2] += STRAIN_PROBE * self._h * rng.uniform(-1.0, 1.0, (len(plan.free), 2))
        self.strained_ratio = self._inplane_ratio(elastic, shaken, plan)

    def _modes(self, elastic, x, plan):
        """``lambda_min / lambda_max`` of ``M^-1 K`` and the initial velocity pattern (class docstring)."""
        dofs = (3 * plan.free[:, None] + np.arange(3)).ravel()
        k = elastic.tangent(x).toarray()[np.ix_(dofs, dofs)]
        mass = np.repeat(plan.mass, 3)
        lam, phi = scipy.linalg.eigh(0.5 * (k + k.T), np.diag(mass))
        c = np.random.default_rng(0).standard_normal(len(lam))
        c *= np.where(lam <= LOW_MODES**2 * lam[-1], 1.0, HIGH_MODE_SEED)
        v = (phi @ c).reshape(-1, 3)
        v *= PERTURBATION * self._h / np.abs(v).max()  # times omega_max at run time
        return float(lam[0] / lam[-1]), v

    @staticmethod
    def _inplane_ratio(elastic, x, plan) -> float:
        """``lambda_min / lambda_max`` of the in-plane block of ``M^-1 K`` at ``x``."""
        dofs = (3 * plan.free[:, None] + np.arange(2)).ravel()
        k = elastic.tangent(x).toarray()[np.ix_(dofs, dofs)]
        lam = scipy.linalg.eigvalsh(0.5 * (k + k.T), np.diag(np.repeat(plan.mass, 2)))
        return float(lam[0] / lam[-1])

    def _membranes(self):
        from msmtn_mj.runtime.membrane import membranes_from_model

        return membranes_from_model(self.m, models={"m": self._factory()} if self._factory else None)

    @staticmethod
    def _relax(elastic, x, free, iterations: int = 30):
        dofs = (3 * free[:, None] + np.arange(3)).ravel()
        scale = float(np.abs(elastic.forces(x)).max()) or 1.0
        for _ in range(iterations):
            f = elastic.forces(x).ravel()[dofs]
            if np.abs(f).max() <= 1e-11 * scale:
                break
            k = elastic.tangent(x).tocsr()[dofs][:, dofs]
            x.reshape(-1)[dofs] += scipy.sparse.linalg.spsolve(k.tocsc(), f)
        return x

    def _set_state(self, qvel):
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[self._qadr] = self._q0
        self.d.qvel[self._dof] = qvel
        mujoco.mj_forward(self.m, self.d)

    def estimate(self, integrator: str) -> TimestepEstimate:
        """:func:`stable_timestep_for_model` at the start state, for ``integrator``."""
        if integrator not in self.estimates:
            self.m.opt.integrator = _integrator_enum(integrator)
            self._set_state(np.zeros_like(self._q0))
            self.estimates[integrator] = stable_timestep_for_model(self.m, self._membranes(), data=self.d)["m"]
        return self.estimates[integrator]

    def run(self, integrator: str, fraction: float, steps: int) -> tuple[bool, float, float]:
        """Run ``steps`` steps at ``fraction`` of the estimate.

        Returns:
            ``(stable, max E / E0, final E / E0)`` of the motion energy ``E``.
        """
        est = self.estimate(integrator)
        self.m.opt.integrator = _integrator_enum(integrator)
        self.m.opt.timestep = fraction * est.dt_limit
        v0 = est.omega_max * self._v_dir
        mems = self._membranes()  # fresh elastic models: no warm start left over from a diverged run
        mem = mems["m"]
        self._set_state(v0)
        base = mem.energy(self.d)
        e0 = 0.5 * float(np.sum(self._mass * v0**2))
        e_max = e = 1.0
        from msmtn_mj.runtime.python.callback import MembraneForces

        with MembraneForces(self.m, mems), np.errstate(all="ignore"), Quiet():
            for i in range(steps):
                try:
                    mujoco.mj_step(self.m, self.d)
                except Exception:  # noqa: BLE001 -- a model failing on a wrecked state (slave placement)
                    return False, math.inf, math.inf
                kin = 0.5 * float(np.sum(self._mass * self.d.qvel[self._dof] ** 2)) / e0
                if not kin <= GROWTH_LIMIT:
                    return False, math.inf if not math.isfinite(kin) else kin, kin
                if (i + 1) % _CHECK_EVERY == 0 or i + 1 == steps:
                    e = kin + (mem.energy(self.d) - base) / e0
                    e_max = max(e_max, e)
                    if not e <= GROWTH_LIMIT:
                        return False, e if math.isfinite(e) else math.inf, e
        return True, e_max, e

    def stable_bracket(self, integrator: str, steps: int, tol: float) -> tuple[float, float]:
        """``(largest stable, smallest unstable)`` ``dt / dt_estimate`` found, ``hi / lo <= 1 + tol``.

        :func:`~msmtn_mj.runtime.stability.bracket_stable_timestep` from the bracket :data:`_BRACKET`, widened by
        :data:`_EXPAND` (``0`` or ``inf`` outside :data:`_FRACTION_RANGE`).
        """
        (floor, ceiling), probe = _FRACTION_RANGE, lambda f: self.run(integrator, f, steps)[0]
        return bracket_stable_timestep(probe, *_BRACKET, rtol=tol, floor=floor, expand=_EXPAND, ceiling=ceiling)


def _integrator_enum(name: str) -> int:
    return next(k for k, v in _MJ_INTEGRATORS.items() if v == name)


def _refusal(probe: StabilityProbe, integrator: str) -> str | None:
    """MuJoCo's refusal of this integrator for this scene (the native flex under the implicit ones)."""
    probe.m.opt.integrator = _integrator_enum(integrator)
    try:
        mujoco.mj_forward(probe.m, probe.d)
    except mujoco.FatalError as exc:
        return str(exc).split(":", 1)[-1].strip()
    return None


def stability_records(
    *, quick: bool = False, cases=None, models=TABLE_MODELS, integrators=TABLE_INTEGRATORS
) -> list[dict]:
    """The stability table: per extreme, model and integrator, the largest stable timestep over a long run.

    Args:
        quick: 200-step runs and a 7 % bisection (under two minutes), else 1,000 steps and 1.5 %.
        cases: extremes (default :func:`extremes`).
        models: model names (``"mujoco-flex"`` is skipped where it does not apply).
        integrators: integrator names.

    Returns:
        one dict per row: ``dt_stable/dt_est`` is the largest stable fraction of the estimate found
        (``0``: unstable at every fraction tried), ``unstable_at`` the smallest unstable one, ``E_max/E0``,
        ``E_end/E0`` the motion energy of an undamped run at :data:`DRIFT_FRACTION` of the estimate.
    """
    steps, tol = (200, 0.07) if quick else (1000, 0.015)
    out = []
    for case in cases if cases is not None else extremes():
        for model in models:
            if model == "mujoco-flex" and (case.stretch != 1.0 or not 0.0 <= case.material.poisson < 0.5):
                continue
            probe = StabilityProbe(case, model)
            for integrator in integrators:
                row = {
                    "extreme": case.name,
                    "model": model,
                    "integrator": integrator,
                    "min_angle": float(case.mesh.min_angles().min()),
                }
                refused = _refusal(probe, integrator)
                if refused:
                    out.append(row | {"note": f"MuJoCo refuses: {refused[:48]}"})
                    continue
                est = probe.estimate(integrator)
                row |= {"dt_est": est.dt_limit, "bound/eigen": est.omega_bound / est.omega_max}
                if probe.static_ratio < -STATIC_RTOL:
                    out.append(
                        row
                        | {
                            "dt_stable/dt_est": 0.0,
                            "unstable_at": 0.0,
                            "note": "statically unstable "
                            f"(tangent min/max eigenvalue {probe.static_ratio:.2g}): no timestep is stable",
                        }
                    )
                    continue
                frac, unstable = probe.stable_bracket(integrator, steps, tol)
                _, e_max, e_end = probe.run(integrator, DRIFT_FRACTION, steps)
                note = ""
                if probe.strained_ratio < -STATIC_RTOL:
                    note = f"model: in-plane tangent indefinite at strain 1e-3 (min/max {probe.strained_ratio:.2g})"
                out.append(
                    row
                    | {
                        "dt_stable/dt_est": frac,
                        "unstable_at": unstable,
                        "E_max/E0": e_max,
                        "E_end/E0": e_end,
                        "note": note,
                    }
                )
    return out
