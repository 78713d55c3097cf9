r"""Stable timesteps of membranes under MuJoCo's integrators, and a check of a compiled model's timestep.

**Highest natural frequency.** Small motions about a state ``x`` obey :math:`M\ddot u + K u = 0`, ``K`` the
elastic model's tangent at ``x`` on the free dofs, ``M`` the lumped vertex masses. The highest natural
frequency is :math:`\omega_{max} = \sqrt{\lambda_{max}(A)}`, :math:`A = M^{-1/2} K M^{-1/2}`. Computed here:

- two rigorous upper bounds, cheap and vectorised; the smaller is ``omega_bound``:

  - *element bound* (the element eigenvalue inequality of Irons, 1970, and Fried, 1972).
    With :math:`K = \sum_e K_e` and :math:`M = \sum_e M_e` (``M_e``: the share of each vertex's mass that
    triangle ``e`` holds, in proportion to its area), for every ``u``

    .. math:: \frac{u^T K u}{u^T M u} = \frac{\sum_e u_e^T K_e u_e}{\sum_e u_e^T M_e u_e}
              \le \max_e \lambda_{max}(K_e, M_e),

    since each :math:`u_e^T K_e u_e \le \lambda_{max}(K_e, M_e)\, u_e^T M_e u_e`; this holds for indefinite
    ``K_e`` too (negative springs, compressed states). Every built-in model's energy is a sum over triangles
    (a shared edge spring is the sum of its triangles' springs), so ``K_e`` is the tangent of the same model
    built on the *exploded* mesh, each triangle on its own three vertices. Fixed dofs are left out of ``K_e``.
  - *Gershgorin bound* :math:`\lambda_{max}(A) \le \max_i \sum_j |A_{ij}|`, for any model with a tangent.
    On slivers it is the tighter one: a sliver's own mass share is tiny, its vertices' masses are not.

- the eigenvalue itself (``omega_eigen``): dense ``eigvalsh`` up to :data:`DENSE_MAX_DOF` free dofs, else
  Lanczos (``scipy.sparse.linalg.eigsh``), plus the residual :math:`r = |A u - \theta u|`. A Ritz value
  :math:`\theta` is a Rayleigh quotient, hence never above :math:`\lambda_{max}`, so alone it is no bound;
  :math:`\theta + r` bounds the eigenvalue it converged to, which for Lanczos from a random start is the
  largest one. ``omega_max`` is that value capped by ``omega_bound`` (``method="auto"``) or the bound alone
  (``method="bound"``, always conservative).

**Integrators** (per mode of frequency :math:`\omega`; mass-proportional damping :math:`\alpha`, strain-rate
damping :math:`\beta` acting on the mode as :math:`\beta\omega^2`, exact when the damping matrix shares ``K``'s
modes, as at rest):

- ``"euler"`` (MuJoCo's semi-implicit Euler, symplectic for conservative forces), ``"implicit"``,
  ``"implicitfast"`` and, for callback forces, ``"discrete"``: the position stiffness of a passive callback
  is explicit in all of them (MUJOCO_NOTES.md), joint damping is implicit (``eulerdamp``). With
  :math:`c = \alpha_{expl} + \beta\omega^2`, :math:`g = \alpha_{impl} - c`, the one-step map
  ``v' = (v - h omega^2 q - h c v) / (1 + h alpha_impl)``, ``q' = q + h v'`` is stable iff

  .. math:: h < \frac{4}{\sqrt{g^2 + 4\omega^2} - g} \quad\text{and}\quad h\,(c - \alpha_{impl}) \le 2,

  i.e. :math:`h < 2/\omega` undamped. MuJoCo's native flex under ``"discrete"`` is stable at any step
  (MUJOCO_NOTES.md); MuJoCo 4.0.1 refuses the native flex under ``"implicit"`` and ``"implicitfast"``.
- ``"rk4"``: every force explicit; stable iff :math:`|R(h\mu)| \le 1` for both mode eigenvalues ``mu``,
  :math:`R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`; undamped :math:`h < 2\sqrt2/\omega \approx 2.83/\omega`.
"""

from __future__ import annotations

import math
import warnings
import weakref
from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.linalg
import scipy.sparse.linalg

from msmtn_mj import validation
from msmtn_mj.damping import Damping
from msmtn_mj.elastic import fem, registry
from msmtn_mj.elastic.forces import SpringModel
from msmtn_mj.material import Material, lumped_masses
from msmtn_mj.mesh import Mesh

#: Integrator names accepted (MuJoCo's, lower case).
INTEGRATORS = ("euler", "implicit", "implicitfast", "rk4", "discrete")
_MJ_INTEGRATORS = {
    int(mujoco.mjtIntegrator.mjINT_EULER): "euler",
    int(mujoco.mjtIntegrator.mjINT_IMPLICIT): "implicit",
    int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST): "implicitfast",
    int(mujoco.mjtIntegrator.mjINT_RK4): "rk4",
    int(mujoco.mjtIntegrator.mjINT_DISCRETE): "discrete",
}
#: Estimation methods: Lanczos/dense eigenvalue capped by the bounds, or the rigorous bounds alone.
METHODS = ("auto", "bound")
#: Up to this many free dofs the top eigenvalue is computed densely (exact, ~0.1 s at the limit).
DENSE_MAX_DOF = 600
#: Above this many free dofs ``method="auto"`` skips Lanczos and keeps the bound.
EIGEN_MAX_DOF = 300_000
#: Relative tolerance of ``eigsh``; the residual is added to the Ritz value anyway.
EIGSH_TOL = 1e-8
#: Triangles per chunk of the element bound's batched 9x9 eigenvalue problems (memory ~ 0.6 kB each).
_CHUNK = 20_000
#: Scan points and bisection steps of the RK4 stability limit (relative precision ~1e-12).
_RK4_SCAN, _RK4_MODES, _BISECT = 400, 256, 60
_RK4_SLACK = 1e-12  # |R| may exceed 1 by round-off on the undamped boundary


@dataclass(frozen=True)
class TimestepEstimate:
    """Highest natural frequency of a membrane and the largest stable timestep it allows.

    Attributes:
        omega_max: rad/s, the frequency ``dt_limit`` is computed from.
        dt_limit: largest stable timestep in s (``inf`` without free dofs or when unconditionally stable).
        method: how ``omega_max`` was found: ``"dense"`` or ``"eigsh"`` (eigenvalue plus residual, capped by
            the bound), ``"element-bound"`` or ``"gershgorin-bound"`` (the tighter rigorous bound).
        integrator: the integrator ``dt_limit`` is for (one of :data:`INTEGRATORS`).
        omega_bound: rigorous upper bound of the highest natural frequency, rad/s.
        omega_eigen: the computed eigenvalue's frequency, rad/s (NaN when not computed).
        dt_bound: the timestep limit from ``omega_bound``, always safe.
    """

    omega_max: float
    dt_limit: float
    method: str
    integrator: str
    omega_bound: float
    omega_eigen: float
    dt_bound: float


class UnstableTimestepWarning(RuntimeWarning):
    """A model's timestep exceeds a membrane's stable limit: the simulation will diverge."""


def integrator_name(integrator) -> str:
    """One of :data:`INTEGRATORS` from a name (any case) or a ``mujoco.mjtIntegrator`` value."""
    if isinstance(integrator, str):
        name = integrator.lower()
        if name in INTEGRATORS:
            return name
    elif isinstance(integrator, (int, np.integer, mujoco.mjtIntegrator)) and int(integrator) in _MJ_INTEGRATORS:
        return _MJ_INTEGRATORS[int(integrator)]
    raise ValueError(f"integrator must be one of {INTEGRATORS} or a mujoco.mjtIntegrator, got {integrator!r}")


def _rk4_stable(h: float, omega: np.ndarray, c: np.ndarray) -> bool:
    root = np.sqrt(c.astype(complex) ** 2 - 4.0 * omega**2)
    z = h * np.concatenate([(-c + root) / 2.0, (-c - root) / 2.0])
    r = 1.0 + z * (1.0 + z / 2.0 * (1.0 + z / 3.0 * (1.0 + z / 4.0)))
    return bool(np.all(np.abs(r) <= 1.0 + _RK4_SLACK))


def timestep_limit(
    omega: float,
    integrator="euler",
    *,
    alpha_implicit: float = 0.0,
    alpha_explicit: float = 0.0,
    beta: float = 0.0,
) -> float:
    """Largest stable timestep for modes of frequency up to ``omega`` (formulas in the module docstring).

    Args:
        omega: highest natural frequency, rad/s.
        integrator: one of :data:`INTEGRATORS` or a ``mujoco.mjtIntegrator`` (``"discrete"`` counts as
            Euler here: callback forces stay explicit under it).
        alpha_implicit: mass-proportional damping (1/s) the integrator treats implicitly (joint damping
            under Euler and the implicit integrators); under ``"rk4"`` it is explicit like the rest.
        alpha_explicit: mass-proportional damping applied explicitly (by the callback, with a flex).
        beta: Kelvin–Voigt strain-rate damping (s), explicit.

    Returns:
        the limit in seconds, ``inf`` for ``omega = 0`` without explicit damping.
    """
    name = integrator_name(integrator)
    omega, ai, ae, beta = (float(v) for v in (omega, alpha_implicit, alpha_explicit, beta))
    if not (omega >= 0 and ai >= 0 and ae >= 0 and beta >= 0) or not math.isfinite(omega):
        raise ValueError(f"omega and damping must be finite and >= 0, got {omega, ai, ae, beta}")
    if name != "rk4":
        c = ae + beta * omega**2
        g = ai - c
        den = math.hypot(g, 2.0 * omega) - g
        h = 4.0 / den if den > 0.0 else math.inf
        return min(h, 2.0 / (c - ai)) if c > ai else h
    modes = omega * np.arange(_RK4_MODES + 1) / _RK4_MODES  # from 0: overdamped slow modes matter
    c = ai + ae + beta * modes**2
    scale = max(omega, float(c.max()))
    if scale == 0.0:
        return math.inf
    hs = 4.0 / scale * np.arange(1, _RK4_SCAN + 1) / _RK4_SCAN
    bad = next((k for k, h in enumerate(hs) if not _rk4_stable(h, modes, c)), None)
    if bad is None:
        return float(hs[-1])
    lo, hi = (0.0 if bad == 0 else float(hs[bad - 1])), float(hs[bad])
    for _ in range(_BISECT):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _rk4_stable(mid, modes, c) else (lo, mid)
    return lo


# --------------------------------------------------------------------------------------------- frequencies
def _resolve_elastic(model, mesh: Mesh, material: Material):
    """``(elastic model instance, factory on another mesh or None)``."""
    name, model = validation.model_choice(model, registry.scene_models(), ("tangent",))
    if name is not None:
        name = "fem" if name == registry.MUJOCO_FLEX else name
        return registry.build(name, mesh, material), lambda m: registry.build(name, m, material)
    if isinstance(model, SpringModel):
        return model, lambda m: SpringModel(m, model.material, model.model)
    if isinstance(model, (fem.StVKFem, fem.LinearFem)):
        return model, lambda m: type(model)(m, model.material)
    return model, None  # an unknown model need not be a sum over triangles: Gershgorin only


def _element_bound(factory, rest_mesh: Mesh, x: np.ndarray, dof_mass: np.ndarray, free: np.ndarray) -> float:
    """Largest ``lambda_max(K_e, M_e)`` over the triangles (module docstring)."""
    tri = rest_mesh.triangles
    m = len(tri)
    exploded = Mesh(rest_mesh.vertices[tri].reshape(-1, 3), np.arange(3 * m).reshape(m, 3))
    k = factory(exploded).tangent(x[tri].reshape(-1, 3)).tocsr()
    area = np.abs(rest_mesh.areas())
    share = area[:, None] / np.bincount(tri.ravel(), np.repeat(area, 3), rest_mesh.n_vertices)[tri]
    mass = (dof_mass[tri] * share[:, :, None]).reshape(m, 9)
    scale = np.where(np.repeat(free[tri], 3, axis=1), 1.0 / np.sqrt(mass), 0.0)  # fixed dofs left out
    best = 0.0
    for start in range(0, m, _CHUNK):
        idx = 9 * np.arange(start, min(m, start + _CHUNK))[:, None] + np.arange(9)
        rows, cols = np.repeat(idx, 9, axis=1).ravel(), np.tile(idx, (1, 9)).ravel()
        ke = np.asarray(k[rows, cols]).reshape(-1, 9, 9)
        s = scale[start : start + len(idx)]
        a = s[:, :, None] * 0.5 * (ke + ke.transpose(0, 2, 1)) * s[:, None, :]
        best = max(best, float(np.linalg.eigvalsh(a)[:, -1].max()))
    return best


def _top_eigenvalue(a) -> tuple[float, str]:
    """Upper estimate ``theta + |A u - theta u|`` of the top eigenvalue of symmetric ``a``, and the method."""
    n = a.shape[0]
    if n <= DENSE_MAX_DOF:
        dense = a.toarray()
        return float(scipy.linalg.eigvalsh(dense, subset_by_index=[n - 1, n - 1])[0]), "dense"
    v0 = np.random.default_rng(0).standard_normal(n)
    theta, u = scipy.sparse.linalg.eigsh(a, k=1, which="LA", tol=EIGSH_TOL, v0=v0)
    u = u[:, 0]
    return float(theta[0] + np.linalg.norm(a @ u - theta[0] * u)), "eigsh"


def _dof_masses(masses, mesh: Mesh, material: Material) -> np.ndarray:
    n = mesh.n_vertices
    raw = lumped_masses(mesh, material) if masses is None else masses
    arr = np.asarray(raw, dtype=np.float64)
    if arr.shape == (n,):
        arr = np.repeat(arr[:, None], 3, axis=1)
    if arr.shape != (n, 3):
        raise ValueError(f"masses must have shape ({n},) or ({n}, 3), got {arr.shape}")
    return arr


def _free_mask(fixed, n: int) -> np.ndarray:
    free = np.ones(n, dtype=bool)
    free[validation.vertex_indices("fixed", fixed, n)] = False
    return free


def stable_timestep(
    mesh: Mesh,
    material: Material,
    *,
    model="msmtn",
    integrator="euler",
    fixed=(),
    masses=None,
    x=None,
    damping=None,
    method: str = "auto",
    explicit_mass_damping: bool = False,
) -> TimestepEstimate:
    """Highest natural frequency of a membrane and its largest stable timestep (module docstring).

    Args:
        mesh: the membrane's mesh (its masses and, for a model name, its rest shape).
        material: its material.
        model: an elastic model name (``"mujoco-flex"``: the StVK FEM, MuJoCo's membrane) or an instance with
            ``tangent(x)``; the element bound needs a built-in model, others get the Gershgorin bound.
        integrator: one of :data:`INTEGRATORS` or a ``mujoco.mjtIntegrator``.
        fixed: ``(k,) int`` vertices held still (their dofs are left out).
        masses: ``(n,)`` or per-dof ``(n, 3) float`` masses; default the lumped ``density t A / 3`` of each
            adjacent triangle (:func:`msmtn_mj.scene.spec.lumped_masses`).
        x: ``(n, 3) float`` state of the tangent (membrane frame); default the rest mesh.
        damping: ``None``, a number (mass-proportional ``alpha``) or a :class:`~msmtn_mj.damping.Damping`.
        method: ``"auto"`` (eigenvalue capped by the bound) or ``"bound"`` (rigorous bound only).
        explicit_mass_damping: the mass damping is applied explicitly (a membrane with a flex) rather than as
            joint damping, which Euler and the implicit integrators treat implicitly.

    Returns:
        a :class:`TimestepEstimate`.
    """
    validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
    validation.instance_of("material", material, Material, "msmtn_mj.Material")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    name = integrator_name(integrator)
    damping = Damping.coerce(damping)
    n = mesh.n_vertices
    x = mesh.vertices if x is None else validation.finite_array("x", x, (n, 3))
    dof_mass = _dof_masses(masses, mesh, material)
    free = _free_mask(fixed, n)
    if np.any(~(dof_mass[free] > 0)) or not np.all(np.isfinite(dof_mass[free])):
        raise ValueError("masses of free vertices must be finite and > 0")
    elastic, factory = _resolve_elastic(model, mesh, material)
    free_dofs = np.flatnonzero(np.repeat(free, 3))
    s = 1.0 / np.sqrt(dof_mass.ravel()[free_dofs])
    k = elastic.tangent(x).tocsr()[free_dofs][:, free_dofs]
    a = (k.multiply(s[:, None]).multiply(s[None, :])).tocsr()
    a = 0.5 * (a + a.T)
    gersh = float(abs(a).sum(axis=1).max()) if free_dofs.size else 0.0
    bound, bound_method = gersh, "gershgorin-bound"
    if factory is not None and free_dofs.size:
        rest_mesh = getattr(elastic, "mesh", mesh)
        try:
            elem = _element_bound(factory, rest_mesh, x, dof_mass, free)
        except (RuntimeError, np.linalg.LinAlgError):  # a wrecked triangle the model cannot place alone
            elem = math.inf
        if elem < bound:
            bound, bound_method = elem, "element-bound"
    lam, used = bound, bound_method
    eigen = math.nan
    if method == "auto" and 0 < free_dofs.size <= EIGEN_MAX_DOF:
        try:
            top, kind = _top_eigenvalue(a)
        except scipy.sparse.linalg.ArpackNoConvergence:
            top, kind = math.inf, bound_method
        eigen = math.sqrt(max(top, 0.0)) if math.isfinite(top) else math.nan
        if top < bound:
            lam, used = top, kind
    omega, omega_bound = math.sqrt(max(lam, 0.0)), math.sqrt(max(bound, 0.0))
    ai, ae = (0.0, damping.mass) if explicit_mass_damping else (damping.mass, 0.0)
    native_discrete = model == "mujoco-flex" and name == "discrete"

    def limit(w):
        if native_discrete:
            return math.inf
        return timestep_limit(w, name, alpha_implicit=ai, alpha_explicit=ae, beta=damping.strain)

    return TimestepEstimate(omega, limit(omega), used, name, omega_bound, eigen, limit(omega_bound))


# ------------------------------------------------------------------------------------------- compiled models
def _as_list(membranes) -> list:
    if isinstance(membranes, dict):
        return list(membranes.values())
    if hasattr(membranes, "record") and hasattr(membranes, "plan"):
        return [membranes]
    return list(membranes)


def _membrane_estimate(mj_model: mujoco.MjModel, mem, data, method: str) -> TimestepEstimate:
    rec, plan = mem.record, mem.plan
    name = integrator_name(mj_model.opt.integrator)
    dof_mass = np.ones((rec.mesh.n_vertices, 3))
    dof_mass[plan.free] = plan.dof_mass(mj_model)
    joint_alpha = mj_model.dof_damping[plan.dof] / dof_mass[plan.free]
    eulerdamp = not mj_model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    implicit = name in ("implicit", "implicitfast") or (name in ("euler", "discrete") and eulerdamp)
    # conservative: the least of the implicit damping, the most of the explicit damping
    ai = float(joint_alpha.min()) if implicit and joint_alpha.size else 0.0
    ae = plan.explicit_mass_damping + (0.0 if implicit else float(joint_alpha.max(initial=0.0)))
    x = None if data is None else mem.positions(data, frame="membrane")
    model = rec.model if mem.mujoco_flex else mem.elastic
    est = stable_timestep(
        rec.mesh,
        rec.material,
        model=model,
        integrator=name,
        fixed=rec.fixed,
        masses=dof_mass,
        x=x,
        method=method,
        damping=Damping(mass=ai, strain=rec.damping.strain),
    )
    if ae == 0.0:
        return est
    lim = lambda w: timestep_limit(w, name, alpha_implicit=ai, alpha_explicit=ae, beta=rec.damping.strain)  # noqa: E731
    return TimestepEstimate(
        est.omega_max, lim(est.omega_max), est.method, name, est.omega_bound, est.omega_eigen, lim(est.omega_bound)
    )


def stable_timestep_for_model(
    mj_model: mujoco.MjModel, membranes, *, data: mujoco.MjData | None = None, method: str = "auto"
) -> dict[str, TimestepEstimate]:
    """:func:`stable_timestep` of every membrane of a compiled model, for ``mj_model.opt.integrator``.

    Masses are the model's (body mass plus dof armature), damping the model's joint damping (implicit under
    Euler unless ``eulerdamp`` is disabled, and under the implicit integrators) and the membranes' explicit
    damping. The parent body is taken as fixed or much heavier than the membrane.

    Args:
        mj_model: the compiled model.
        membranes: a :class:`~msmtn_mj.runtime.membrane.Membrane`, a list, or the dict of
            :func:`~msmtn_mj.runtime.membrane.membranes_from_model`.
        data: take the tangent at this state (default: the rest state).
        method: ``"auto"`` or ``"bound"``.

    Returns:
        ``{membrane name: TimestepEstimate}``.
    """
    validation.instance_of("mj_model", mj_model, mujoco.MjModel, "compiled mujoco.MjModel")
    return {mem.name: _membrane_estimate(mj_model, mem, data, method) for mem in _as_list(membranes)}


_WARNED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # Membrane -> (timestep, integrator)


def check_timestep(
    mj_model: mujoco.MjModel, membranes, *, warn: bool = True, data: mujoco.MjData | None = None
) -> dict[str, TimestepEstimate]:
    """Compare ``mj_model.opt.timestep`` with every membrane's stable limit; never changes the model.

    The cheap bound is tried first (a timestep below its limit is safe for certain); only otherwise is the
    eigenvalue computed. Each offending membrane gets one :class:`UnstableTimestepWarning` per handle and
    (timestep, integrator), however often this is called. Membranes whose elastic model has no ``tangent``
    are skipped.

    Returns:
        ``{name: TimestepEstimate}`` of the membranes whose limit the timestep exceeds (empty when all are fine).
    """
    validation.instance_of("mj_model", mj_model, mujoco.MjModel, "compiled mujoco.MjModel")
    dt = float(mj_model.opt.timestep)
    out = {}
    for mem in _as_list(membranes):
        if not mem.mujoco_flex and not callable(getattr(mem.elastic, "tangent", None)):
            continue  # a custom model without a tangent: nothing to estimate from
        if dt <= _membrane_estimate(mj_model, mem, data, "bound").dt_limit:
            continue
        est = _membrane_estimate(mj_model, mem, data, "auto")
        if dt <= est.dt_limit:
            continue
        out[mem.name] = est
        key = (dt, est.integrator)
        if warn and _WARNED.get(mem) != key:
            _WARNED[mem] = key
            warnings.warn(
                f"membrane {mem.name!r}: timestep {dt:.4g} s exceeds its stable limit {est.dt_limit:.4g} s "
                f"under integrator {est.integrator!r} (highest natural frequency {est.omega_max:.4g} rad/s, "
                f"{est.method}); the simulation will diverge. Ways out: a smaller timestep "
                f"(<= {est.dt_limit:.4g} s, with margin for large strains), more damping (mass-proportional "
                "joint damping is integrated implicitly and raises the limit), a coarser mesh or one without "
                "slivers (the smallest, thinnest triangles set the limit), or a lower stiffness "
                "(young * thickness).",
                UnstableTimestepWarning,
                stacklevel=2,
            )
    return out


def bracket_stable_timestep(
    is_stable, lo: float, hi: float | None = None, *, rtol: float, floor: float, expand: float = 1.25,
    ceiling: float = math.inf, cap: float | None = None,
) -> tuple[float, float]:  # fmt: skip
    """``(largest stable, smallest unstable)`` timestep found by probing runs, ``hi / lo <= 1 + rtol``.

    The measured limit that :func:`stable_timestep` estimates, for the benches (``msmtn-mj bench``, ``msmtn-mj
    stability``): stability is taken to be lost once, at the limit. With ``cap``, it is probed first (stable there:
    ``(cap, inf)``) and no larger step is tried. Then ``lo`` is probed: unstable, the bracket widens down by
    ``expand`` until a stable step (``(0, smallest unstable)`` once below ``floor``); stable, ``hi`` (default
    ``lo * expand``) and the steps above it are probed, widening by ``expand``, until an unstable one
    (``(largest stable, inf)`` once above ``ceiling``). The bracket is then bisected geometrically.

    Args:
        is_stable: ``dt -> bool``, ``dt`` a timestep or a fraction of an estimate.
        lo: the first step probed (at most ``cap / expand``).
        hi: the second, probed when ``lo`` is stable.
        rtol: relative width of the bracket.
        floor: smallest step tried, ``> 0``.
        expand: widening factor, ``> 1``.
        ceiling: largest step the upward search goes to.
        cap: largest step tried, probed first.
    """
    if not floor > 0.0 or not expand > 1.0 or not rtol > 0.0:
        raise ValueError(f"need floor > 0, expand > 1 and rtol > 0; got {floor}, {expand}, {rtol}")
    if cap is not None:
        if is_stable(cap):
            return cap, math.inf
        lo = min(lo, cap / expand)
    top = math.inf if cap is None else cap  # no step from here on is tried (unstable, or not probed)
    hi = min(lo * expand if hi is None else hi, top)
    if not is_stable(lo):
        hi, lo = lo, lo / expand
        while not is_stable(lo):
            hi, lo = lo, lo / expand
            if lo < floor:
                return 0.0, hi
    else:
        while hi < top and is_stable(hi):
            lo, hi = hi, min(hi * expand, top)
            if hi > ceiling:
                return lo, math.inf
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if is_stable(mid) else (lo, mid)
    return lo, hi
