r"""Static equilibrium of membranes: one load-stepping Newton solver for every elastic model.

:func:`solve_static` finds ``x`` with ``f_int(x) + lambda f_ext(x) = 0`` on the free dofs for ``lambda``
stepped from 0 to 1, using only the model interface ``energy / forces / tangent`` of :mod:`msmtn_mj.elastic.fem`, so
the FEM reference and the spring models are solved the same way.

Each Newton step solves

.. math:: (K(x) + \lambda K_p(x) + \mu L + \epsilon I)\,\Delta x = r(x)

with ``K_p`` the follower-pressure load stiffness and two regularisations that never change the converged
answer (the residual is always the true one):

* ``mu L``: the stiffness of a tiny fictitious isotropic prestress (``L`` the cotangent Laplacian of the rest
  mesh times ``I_3``, ``mu`` :data:`PRESTRESS_REL` times the mean tangent diagonal at rest). A flat
  unstressed membrane has no transverse stiffness; there the step is set by this prestress, so the first
  step under a point load is a cone and under pressure a smooth dome. (A diagonal term alone moves each
  node by its own load, lifting a pressurised interior as a flat plateau; it converges too, but on the
  square membrane (point load and pressure, 20 to 80 cells) its first load step took 0.9 to 2.9 times as
  many Newton iterations.)
* ``eps I`` (:data:`DIAGONAL_REL`): makes the matrix invertible where neither the model nor ``L`` has
  stiffness (vertices in no triangle, free-floating patches); with no load on those dofs their step is zero.
  Where the model has no stiffness against a zero load (the z dofs of an in-plane problem) the step is zero
  too, so such problems need no extra constraints.

The step is capped (trust region) to move no vertex further than :data:`TRUST_RADIUS` times the median rest
edge length, then a backtracking line search on the residual norm picks its length. A step the tangent
cannot carry (it leaves more than :data:`SINGULAR_RATIO` of the residual unbalanced, as on a flat unstressed
membrane, where the residual norm has no first-order decrease) skips the line search: its length is where
the residual stops doing work along it (the energy minimum on the line for conservative loads), at most the
trust radius. The stress it creates supplies the missing stiffness; when three such steps in a row do not,
the solve stops with a :class:`ConvergenceError` that says the tangent is singular. A load increment whose
Newton iterations fail is halved and retried; the increment grows back after easy steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import brentq

from msmtn_mj import prestress as _prestress
from msmtn_mj import validation
from msmtn_mj.elastic.registry import MODELS, register_model
from msmtn_mj.loads import pressure_element_tangent, pressure_forces
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry
from msmtn_mj.mesh.assembly import TriangleAssembler

__all__ = ["MODELS", "ConvergenceError", "SolveReport", "register_model", "solve_static"]

#: Fictitious prestress of the step regularisation, relative to the mean tangent diagonal at rest.
PRESTRESS_REL = 1e-8
#: Diagonal step regularisation, relative to the mean tangent diagonal at rest.
DIAGONAL_REL = 1e-12
#: Largest vertex move of one Newton step, in median rest edge lengths.
TRUST_RADIUS = 1.0
#: A step is "singular" when the unregularised tangent leaves this fraction of the residual unbalanced.
SINGULAR_RATIO = 0.5
#: Armijo constant: accept a step whose residual-norm decrease is this fraction of the tangent's prediction.
_ARMIJO = 1e-4
#: Relative accuracy of the length of a singular step (:func:`_work_root`).
_WORK_ROOT_XTOL = 1e-3
#: Levenberg-Marquardt shift of an indefinite tangent: first value (relative to the tangent scale), growth.
_SHIFT_START = 1e-6
_SHIFT_GROWTH = 10.0
_MAX_SHIFTS = 12
#: A step counts as of positive curvature unless d.K.d < -this * (r.d) (round-off of the products).
_CURVATURE_RTOL = 1e-12
#: Round-off allowance of the potential-energy line search, relative to the energies compared.
_POTENTIAL_ROUNDOFF = 1e-12
#: Halvings of the line search before a Newton iteration counts as failed.
_LINE_SEARCH_HALVINGS = 30
#: Consecutive singular Newton steps after which the tangent counts as singular along the load.
_MAX_SINGULAR = 3
#: Smallest load increment before the solver gives up.
_MIN_INCREMENT = 1e-5
#: Round-off floor of the residual test, in units of eps * (tangent scale) * (coordinate size) * sqrt(dofs):
#: positions far from the origin lose digits in the edge vectors that the strains are made of.
_ROUNDOFF_FACTOR = 10.0


class ConvergenceError(RuntimeError):
    """The static solve did not converge.

    Attributes:
        load_fraction: the last load fraction reached (converged).
        residual: residual norm of the failed attempt.
        report: the :class:`SolveReport` up to the failure.
    """

    def __init__(self, message: str, load_fraction: float, residual: float, report: "SolveReport"):
        super().__init__(message)
        self.load_fraction = load_fraction
        self.residual = residual
        self.report = report


@dataclass
class SolveReport:
    """What :func:`solve_static` did, one entry per accepted load step.

    Attributes:
        converged: whether the full load was reached within tolerance.
        load_fractions: load fraction ``lambda`` after each accepted step.
        iterations: Newton iterations of each accepted step.
        residuals: residual norms (free dofs) of each Newton iteration of each accepted step.
        cuts: number of load increments rejected and halved.
        load_scale: norm of the full external load on the free dofs at rest (the reference of ``tol``).
        tolerance: absolute residual tolerance that was used.
    """

    converged: bool = False
    load_fractions: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    residuals: list[list[float]] = field(default_factory=list)
    cuts: int = 0
    load_scale: float = 0.0
    tolerance: float = 0.0


def _resolve_model(model, mesh, material, prestress=None):
    name, obj = validation.model_choice(model, MODELS, ("energy", "forces", "tangent"))
    if name is not None:
        return _prestress.build_model(name, mesh, material, prestress)
    if prestress is not None:
        raise ValueError(
            "prestress needs a model name: a model instance carries its own rest shape (build it on "
            "msmtn_mj.prestress.build_model's rest shape instead)"
        )
    own = getattr(obj, "mesh", None)
    if own is not None and own.n_vertices != mesh.n_vertices:
        raise ValueError(f"model was built for {own.n_vertices} vertices, mesh has {mesh.n_vertices}")
    return obj


def _swept_volume(x: np.ndarray, triangles: np.ndarray) -> float:
    """Volume swept by the triangles from the origin, ``sum x_i . (x_j x x_k) / 6`` (signed)."""
    p = x[triangles]
    return float(np.einsum("mi,mi->", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0)


def _prescribed(value, n: int, fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (k,) int64, positions (k, 3) float)`` of ``prescribed``, a ``{vertex: position}`` mapping."""
    if value is None:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    if not isinstance(value, dict):
        raise ValueError(f"prescribed must be a dict {{vertex: (3,) position}}, got {type(value).__name__}")
    keys = list(value)
    idx = validation.vertex_indices("prescribed (its keys)", np.asarray(keys) if keys else None, n)
    pos = np.zeros((len(idx), 3))
    for k in keys:
        pos[np.searchsorted(idx, int(k))] = validation.finite_vector(f"prescribed[{k}]", value[k], 3)
    both = np.intersect1d(idx, fixed)
    if both.size:
        raise ValueError(f"vertex {int(both[0])} is both fixed (held at rest) and prescribed (moved); give it once")
    return idx, pos


class _Problem:
    """Residual and regularised tangent of one static problem on its free dofs."""

    def __init__(self, mesh, model, fixed, loads, pressure, moved=None, targets=None):
        n = mesh.n_vertices
        self.model, self.mesh, self.loads, self.pressure = model, mesh, loads, pressure
        self.moved = np.zeros(0, dtype=np.int64) if moved is None else moved
        self.moves = np.zeros((0, 3)) if targets is None else targets - mesh.vertices[self.moved]
        fixed = np.union1d(fixed, self.moved)
        self.boundary_held = bool(np.isin(mesh.boundary_vertices(), fixed).all())
        self.rest_volume = _swept_volume(mesh.vertices, mesh.triangles)
        is_free = np.ones((n, 3), dtype=bool)
        is_free[fixed] = False
        self.free = np.flatnonzero(is_free.ravel())
        self.assembler = TriangleAssembler(mesh.triangles, n)
        k0 = model.tangent(mesh.vertices).diagonal()[self.free]
        nz = np.abs(k0[k0 != 0.0])
        self.scale = float(nz.mean()) if nz.size else 1.0
        rest = mesh.rest_coordinates()
        g = geometry.shape_gradients(rest)
        lap = np.einsum("m,mad,mbd->mab", geometry.areas(rest), g, g)
        lap = self.assembler.matrix(np.einsum("mab,cd->macbd", lap, np.eye(3)).reshape(-1, 9, 9))
        lap = self._sub(lap)
        ldiag = lap.diagonal()
        lmean = float(ldiag[ldiag > 0].mean()) if np.any(ldiag > 0) else 1.0
        self.reg = (PRESTRESS_REL * self.scale / lmean) * lap + DIAGONAL_REL * self.scale * sp.identity(
            len(self.free), format="csr"
        )

    def _sub(self, K: sp.spmatrix) -> sp.csr_matrix:
        return sp.csr_matrix(K)[self.free][:, self.free]

    def place(self, x: np.ndarray, lam: float) -> np.ndarray:
        """A copy of ``x`` with the prescribed vertices at ``X + lam (p - X)``."""
        x = x.copy()
        x[self.moved] = self.mesh.vertices[self.moved] + lam * self.moves
        return x

    def external(self, x: np.ndarray) -> np.ndarray:
        f = self.loads.copy()
        if self.pressure != 0.0:
            f += pressure_forces(x, self.mesh.triangles, self.pressure, assembler=self.assembler)
        return f

    @property
    def conservative(self) -> bool:
        """Equilibria are stationary points of :meth:`potential`, and we want its minima.

        True for dead loads, and for a follower pressure when the whole boundary is held: then the pressure
        forces are the gradient of ``p V(x)``, ``V`` the volume swept from the origin (the terms the corners
        of a triangle do not share cancel around every free vertex's fan of triangles).
        """
        return self.pressure == 0.0 or self.boundary_held

    def potential(self, x: np.ndarray, lam: float) -> float:
        """Total potential energy ``E(x) - lam (f . (x - X) + p (V(x) - V(X)))``."""
        work = float(np.sum(self.loads * (x - self.mesh.vertices)))
        if self.pressure != 0.0:
            work += self.pressure * (_swept_volume(x, self.mesh.triangles) - self.rest_volume)
        return float(self.model.energy(x)) - lam * work

    def residual(self, x: np.ndarray, lam: float) -> np.ndarray:
        return (self.model.forces(x) + lam * self.external(x)).ravel()[self.free]

    def tangent(self, x: np.ndarray, lam: float) -> sp.csr_matrix:
        K = sp.csr_matrix(self.model.tangent(x))
        if self.pressure != 0.0:
            ke = pressure_element_tangent(x, self.mesh.triangles, lam * self.pressure)
            K = K + self.assembler.matrix(ke)
        return self._sub(K)


@dataclass
class _Attempt:
    x: np.ndarray
    history: list[float]
    ok: bool
    singular: bool = False


def _work_root(prob: _Problem, x: np.ndarray, d: np.ndarray, lam: float, cap: float) -> float:
    """Length of a singular step: where the residual stops doing work along it, at most ``cap``.

    ``g(alpha) = d . r(x + alpha d)`` is minus the slope of the total potential energy along ``d`` for
    conservative loads, so its root is the energy minimum on the line (exact line search); e.g. the height
    at which a cone under a point load carries the load. Past the root the residual norm is useless as a
    merit function on a flat membrane (its first-order decrease vanishes), so this picks the length instead.
    """

    def work(alpha: float) -> float:
        trial = x.ravel().copy()
        trial[prob.free] += alpha * d
        return float(d @ prob.residual(trial.reshape(x.shape), lam))

    if not work(0.0) > 0.0:
        return cap
    g_cap = work(cap)
    if not math.isfinite(g_cap) or g_cap > 0.0:
        return cap
    return float(brentq(work, 0.0, cap, xtol=_WORK_ROOT_XTOL * cap))


def _descent_step(prob: _Problem, K: sp.csr_matrix, r: np.ndarray):
    """Newton step ``(K + reg) d = r``; for dead loads, shifted until it descends the potential.

    Where the tangent is indefinite (a membrane model past a limit point, or a spring model near a spurious
    saddle), the plain Newton step can climb the potential. A Levenberg-Marquardt shift ``mu I`` growing by
    :data:`_SHIFT_GROWTH` turns it into a descent direction with positive curvature along it.
    Returns ``(d, shifted)``; ``d`` is ``None`` when no finite step is found.
    """
    shift = 0.0
    eye = sp.identity(K.shape[0], format="csr")
    for _ in range(_MAX_SHIFTS):
        with np.errstate(all="ignore"):
            d = spla.spsolve(sp.csc_matrix(K + prob.reg + shift * eye), r)
        if not np.all(np.isfinite(d)):
            return None, False
        if not prob.conservative:
            return d, False
        rd, curvature = float(r @ d), float(d @ (K @ d))
        if rd > 0.0 and curvature >= -_CURVATURE_RTOL * rd:
            return d, shift > 0.0
        shift = prob.scale * _SHIFT_START if shift == 0.0 else shift * _SHIFT_GROWTH
    return None, False


def _newton(prob: _Problem, x0: np.ndarray, lam: float, atol: float, max_iter: int, radius: float):
    """Newton iterations at load fraction ``lam`` from ``x0``.

    A singular step (the tangent cannot balance the residual, the regularisation sets the step) gets its
    length from :func:`_work_root`: along such a direction the residual norm has no first-order decrease,
    so a line search on it would only creep. :data:`_MAX_SINGULAR` singular steps in a row mean the tangent
    stays singular as the membrane moves: no geometric stiffening will come.
    """
    x = prob.place(x0, lam)
    r = prob.residual(x, lam)
    history = [float(np.linalg.norm(r))]
    singular_run = 0
    for _ in range(max_iter):
        if history[-1] <= atol:
            return _Attempt(x, history, True)
        K = prob.tangent(x, lam)
        d, shifted = _descent_step(prob, K, r)
        if d is None:
            return _Attempt(x, history, False)
        kd = K @ d
        # a shifted (Levenberg-Marquardt) step is not meant to balance the residual: it is no sign of singularity
        singular = not shifted and bool(np.linalg.norm(kd - r) > SINGULAR_RATIO * history[-1])
        if prob.conservative:
            pot = prob.potential(x, lam)
            slack = _POTENTIAL_ROUNDOFF * (abs(pot) + abs(float(prob.model.energy(x))))
        singular_run = singular_run + 1 if singular else 0
        if singular_run >= _MAX_SINGULAR:
            return _Attempt(x, history, False, singular=True)
        moves = np.zeros(x.size)
        moves[prob.free] = d
        longest = float(np.linalg.norm(moves.reshape(-1, 3), axis=1).max())
        alpha = min(1.0, radius / longest) if longest > 0 else 1.0
        if singular:
            alpha = _work_root(prob, x, d, lam, alpha)
        for _ in range(1 if singular else _LINE_SEARCH_HALVINGS):
            trial = x.ravel().copy()
            trial[prob.free] += alpha * d
            trial = trial.reshape(x.shape)
            r_try = prob.residual(trial, lam)
            norm = float(np.linalg.norm(r_try))
            if not math.isfinite(norm):
                alpha *= 0.5
                continue
            if singular:
                break
            if prob.conservative:
                # Minimise the potential, not the residual norm: a residual-norm search happily converges to
                # saddles, and the spring models (negative springs) have spurious ones at large strain.
                if prob.potential(trial, lam) <= pot - _ARMIJO * alpha * float(r @ d) + slack:
                    break
            else:
                predicted = history[-1] - float(np.linalg.norm(r - alpha * kd))  # by the unregularised tangent
                if norm < history[-1] and history[-1] - norm >= _ARMIJO * max(predicted, 0.0):
                    break
            alpha *= 0.5
        else:
            return _Attempt(x, history, False)
        if not math.isfinite(norm):
            return _Attempt(x, history, False)
        x, r = trial, r_try
        history.append(norm)
    return _Attempt(x, history, history[-1] <= atol)


def solve_static(
    mesh,
    material,
    *,
    fixed,
    loads: np.ndarray | None = None,
    pressure: float = 0.0,
    prescribed: dict | None = None,
    model="msmtn",
    prestress=None,
    steps: int = 5,
    tol: float = 1e-8,
    max_iter: int = 30,
    return_report: bool = False,
):
    r"""Static equilibrium of a membrane under nodal loads and a follower pressure.

    Solves :math:`f_{int}(x) + \lambda\,(f + p\,f_p(x)) = 0` on the free dofs for load fractions
    :math:`\lambda` from 0 to 1 (at least ``steps`` equal increments, halved on failure). A load step has
    converged when the residual norm on the free dofs is at most ``tol`` times the norm of the full external
    load on the free dofs at rest, :math:`\|f + p\,f_p(X)\|` (plus a round-off floor of order machine epsilon
    times the stiffness and the coordinate size). The solver works for any placement of the membrane
    (rotated, translated, curved): every ingredient is invariant under rigid motions.

    Args:
        mesh: the rest mesh (:class:`msmtn_mj.mesh.Mesh`).
        material: a :class:`msmtn_mj.material.Material` (passed to the model factory).
        fixed: ``(k,) int`` vertex indices held at their rest positions.
        loads: ``(n, 3) float`` nodal forces (dead loads), or ``None``.
        pressure: follower pressure ``p`` (:func:`msmtn_mj.loads.pressure_forces`), ``p > 0`` along the
            counter-clockwise normal.
        prescribed: ``{vertex: (3,) position}``: vertices moved to these positions (displacement control), each
            at ``X + lambda (p - X)`` at load fraction ``lambda``, held there like ``fixed`` vertices; a vertex is
            either fixed or prescribed. With prescribed motions the residual tolerance's reference adds the
            free-dof forces that the full motion makes at rest (the rest of the mesh undeformed).
        model: a name in :data:`MODELS` (the default ``"msmtn"``, as for
            :func:`~msmtn_mj.scene.spec.add_membrane`; ``"fem"``: :class:`~msmtn_mj.elastic.fem.StVKFem`,
            ``"fem-linear"``: :class:`~msmtn_mj.elastic.fem.LinearFem`, others added by :func:`register_model`) or a
            model object.
        prestress: in-plane pre-tension of ``mesh``, which is then the tensioned state (the model's rest shape is
            shrunk so that the membrane carries it there, :mod:`msmtn_mj.prestress`): a number (isotropic Cauchy
            stress, Pa), ``(sxx, syy)``, ``(sxx, syy, sxy)`` in the material frame (x, y for a flat mesh in the
            xy plane) or a :class:`msmtn_mj.prestress.Prestress` (e.g. ``Prestress.stretch(1.01)``). Flat meshes
            and model names only; ``fixed`` vertices are held at the given (tensioned) positions.
        steps: number of nominal load increments.
        tol: relative residual tolerance (see above).
        max_iter: Newton iterations per load increment before it is cut.
        return_report: also return a :class:`SolveReport`.

    Returns:
        ``(n, 3) float`` displacements ``x - X``, and the :class:`SolveReport` if ``return_report``.

    Raises:
        TypeError: ``mesh`` is not a :class:`~msmtn_mj.mesh.Mesh`, ``material`` not a
            :class:`~msmtn_mj.material.Material` (with a model name), ``model`` neither a name nor a model object.
        ValueError: on invalid data (the message names the argument and the offending entry), as
            :mod:`msmtn_mj.validation` checks it.
        ConvergenceError: when the increment falls below its minimum, or at once when the tangent is singular
            along the load (e.g. an out-of-plane load on a flat :class:`~msmtn_mj.elastic.fem.LinearFem` membrane).
    """
    validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
    if isinstance(model, str):  # a model instance carries its own material
        validation.instance_of("material", material, Material, "msmtn_mj.Material")
    n = mesh.n_vertices
    fixed = validation.vertex_indices("fixed", fixed, n)
    loads = np.zeros((n, 3)) if loads is None else validation.finite_array("loads", loads, (n, 3))
    pressure = validation.finite_number("pressure", pressure)
    steps = validation.positive_integer("steps", steps)
    max_iter = validation.positive_integer("max_iter", max_iter)
    tol = validation.positive_number("tol", tol)
    moved, targets = _prescribed(prescribed, n, fixed)
    prestress = _prestress.Prestress.coerce(prestress)
    model = _resolve_model(model, mesh, material, prestress)

    X = np.array(mesh.vertices, dtype=np.float64)
    prob = _Problem(mesh, model, fixed, loads, pressure, moved, targets)
    report = SolveReport()
    eps = np.finfo(float).eps
    floor = _ROUNDOFF_FACTOR * eps * prob.scale * float(np.abs(X).max()) * math.sqrt(prob.free.size)
    load_scale = float(np.linalg.norm(prob.external(X).ravel()[prob.free]))
    if moved.size:  # the forces the full prescribed motion makes on the free dofs, the rest undeformed
        jump = float(np.linalg.norm((model.forces(prob.place(X, 1.0)) - model.forces(X)).ravel()[prob.free]))
        load_scale = math.hypot(load_scale, jump)
    if load_scale == 0.0:  # no load: the rest state, unless the model is prestressed
        load_scale = float(np.linalg.norm(prob.residual(X, 0.0)))
        load_scale = 0.0 if load_scale <= floor else load_scale
    report.load_scale = load_scale
    atol = tol * load_scale + floor
    report.tolerance = atol
    if load_scale == 0.0 or prob.free.size == 0:
        report.converged = True
        disp = prob.place(X, 1.0) - X
        return (disp, report) if return_report else disp

    edges = X[mesh.triangles] - X[np.roll(mesh.triangles, 1, axis=1)]
    radius = TRUST_RADIUS * float(np.median(np.linalg.norm(edges, axis=2)))

    x, lam, nominal = X.copy(), 0.0, 1.0 / steps
    increment = nominal
    while lam < 1.0:
        target = 1.0 if lam + increment > 1.0 - 1e-12 else lam + increment
        attempt = _newton(prob, x, target, atol, max_iter, radius)
        if attempt.ok:
            x, lam = attempt.x, target
            report.load_fractions.append(lam)
            report.iterations.append(len(attempt.history) - 1)
            report.residuals.append(attempt.history)
            if len(attempt.history) - 1 <= 4:
                increment = min(nominal, 2.0 * increment)
            continue
        last = attempt.history[-1]
        if attempt.singular:
            raise ConvergenceError(
                f"tangent stiffness is singular along the load at load fraction {target:.6g} (last converged "
                f"{lam:.6g}, residual {last:.3e}, {last / load_scale:.3e} of the load): the model has no "
                "stiffness against part of the load, e.g. an out-of-plane load on a flat linear membrane "
                "(use the nonlinear model) or an unconstrained rigid-body motion (fix more vertices)",
                lam,
                last,
                report,
            )
        report.cuts += 1
        increment *= 0.5
        if increment < _MIN_INCREMENT:
            raise ConvergenceError(
                f"no convergence: reached load fraction {lam:.6g}; the increment to {target:.6g} left a "
                f"residual of {last:.3e} ({last / load_scale:.3e} of the load, tolerance {tol:.1e}) after "
                f"{report.cuts} cuts; try more steps or a larger max_iter",
                lam,
                last,
                report,
            )
    report.converged = True
    disp = x - X
    return (disp, report) if return_report else disp
