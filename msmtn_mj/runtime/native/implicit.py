r"""Native (numba) backward-Euler step of a membrane: the fast path of :mod:`msmtn_mj.runtime.python.implicit`.

The step minimises the same incremental potential as :class:`msmtn_mj.runtime.python.implicit.ImplicitStep`,

.. math::
    \Phi(y) = \frac{1}{2h^2}\|y - \hat x\|_M^2 + \frac{\alpha}{2h}\|y - x\|_M^2 + E(y),
    \qquad \hat x = x + h v + h^2 M^{-1} f_{pred},

and returns the same effective force :math:`M (y - \hat x) / h^2`, with the spring model's own energy and
forces (:func:`msmtn_mj.runtime.native.accumulate.accumulate`) in :math:`\Phi` and its gradient: the two agree to the
Newton tolerance (``tests/test_native_implicit.py``).

**Newton matrix.** :math:`A = M (1/h^2 + \alpha/h) + K(y)` with the spring model's exact tangent
(:func:`msmtn_mj.runtime.native.tangent.add_spring_tangent`: edge springs and ``msmtn``'s condensed slaves, as
:meth:`msmtn_mj.elastic.forces.SpringModel.tangent`). MSMTN's negative springs can make it indefinite; where its
Newton step then goes uphill, or for ``msmtn-linear`` (no native exact tangent), :math:`K` is the Saint
Venant–Kirchhoff constant-strain-triangle tangent of the same material with the compressive part of each
element's stress dropped from its geometric term (:func:`~msmtn_mj.runtime.native.tangent.add_cst_tangent`), positive
semidefinite at any state
and equal to MSMTN's condensed stiffness at rest (that is how its springs are identified).

**Solve.** :math:`A` is factored as :math:`L D L^T` on its envelope in reverse Cuthill–McKee order
(:mod:`msmtn_mj.runtime.native.solve`), and the factor is kept across iterations and steps while it earns its keep. A
kept factor (positive definite) preconditions conjugate gradients on the current Newton matrix
(:func:`~msmtn_mj.runtime.native.potential.pcg`, its products forward differences of :math:`\nabla\Phi`: an
inexact Newton step, to :data:`CG_RTOL` of the gradient);
when they do not converge in ``cg_max`` iterations (an option, default 0: none; :data:`CG_MAX` measured) the matrix is
rebuilt at the next iterate. (Before, a step of
the kept factor alone had to reduce the gradient norm by :data:`REFACTOR_RATIO`, else it was discarded and the
matrix rebuilt: 6.8 factorisations a step at 20 ms on 20,000 triangles; that test still holds for an indefinite
kept factor.) The matrix is also rebuilt when ``h`` changes. A fresh factor takes the step
:math:`-A^{-1}\nabla\Phi` (mass-scaled steepest descent without a factor). Each step is capped at ``max_move``
per coordinate and halved until :math:`\Phi` decreases (Armijo), so every iteration decreases :math:`\Phi`;
iterations stop when :math:`|\nabla\Phi| \le` ``rtol``
:math:`(|M(\hat x - x)|/h^2 + |f|)` :math:`+` :data:`GROSS_ROUNDOFF` :math:`2 E / L`, as in
:mod:`msmtn_mj.runtime.python.implicit`: :math:`E` the elastic energy, :math:`L` the median rest edge. The last term is
a round-off floor at the scale of the membrane's gross forces: a pre-stressed membrane at rest has
:math:`|f| \approx 0` and a gradient that is the round-off of large balanced forces, which the relative test
alone chased to ``max_newton`` (14 iterations and factorisations a step on a drum at rest). Trial states
whose slaves cannot be placed (collapsed or inverted triangles) have :math:`\Phi = \infty`.

**Warm start.** A step starts from the lower of :math:`\Phi(\hat x + d_{prev})`, with :math:`d = y - \hat x`
the previous step's correction (at a steady state that *is* the answer: the step costs two force
evaluations), and :math:`\Phi(x)`. The other forces of a step are, as in :mod:`msmtn_mj.runtime.python.implicit`, the
host's forces known at the passive stage (``vecs[VEC.known]``, :mod:`msmtn_mj.runtime.python.host_forces`: gravity,
applied forces, MuJoCo's passive forces but damping) at this step, plus the rest estimated from the previous step's
velocity change.

**Constraints.** MuJoCo's constraint solver runs after the callback and sees the vertices' masses only, so a
constraint force lagged into :math:`\hat x` couples the membrane's stiffness to the constraint explicitly: a
1 cm fingertip pressing a rubber drum ran away at its first contact even at 2.6x the explicit limit. So the step
holds MuJoCo's constraint rows on the membrane itself (contacts, equality constraints, limits;
:mod:`msmtn_mj.runtime.native.constraints`). MuJoCo's soft constraint is :math:`R f = a_{ref} - J a` row by row, and on
the step's positions, :math:`y = x + h v + h^2 a`, its force is that of the penalty

.. math:: P(y) = \sum_r \frac{1}{2 h^2 R_r}\, g_r(y)^2, \qquad g_r = J_r (y - x - h v) - h^2 a_{ref,r},

(one-sided rows, contacts and limits, only where :math:`g_r < 0`: MuJoCo's own primal cost), which the step adds
to :math:`\Phi`. The membrane's force at :math:`y` (:math:`\Phi`'s stationarity without :math:`P`'s share) is what
the step returns, and MuJoCo's solve, given it, lands the membrane at :math:`y` up to what the step cannot know
(the other side's change of acceleration: 64 µm on a sphere pressing the drum, against 0.5 mm with the contact
lagged). The held rows' force of the previous step (the penalty's at its :math:`y`) leaves the estimate of the
other forces; the rest of the constraints (rows left out) stays in it, lagged, as before. The step reads
the rows MuJoCo has already built for this step (``efc_J``, ``efc_R``, ``efc_pos``, ``efc_KBIP``: the position
stage runs before the passive callback) and computes :math:`a_{ref} = -B J v - K I r` itself, since
``efc_aref`` is still the previous step's.

**Limits.** Backward Euler of a convex energy is stable at any ``h``; MSMTN's energy is not convex far from
rest (negative springs), so at very large ``h`` a step can run to a spurious minimum: on the paper's square
under a point load from flat, 10x the explicit limit settles correctly and 30x does not, for this path and for
the Python reference alike.

Arrays are in the *system* numbering: the three dofs of free vertex ``i`` at ``sidx[i] + (0, 1, 2)``; fixed
vertices (``sidx < 0``) stay where they are.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from msmtn_mj.runtime.native import constraints as nc
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import linear as nl
from msmtn_mj.runtime.native import tangent as nt
from msmtn_mj.runtime.native.layout import CROW, HIST, OPT, VEC, pack
from msmtn_mj.runtime.native.potential import gradient as _gradient
from msmtn_mj.runtime.native.potential import pcg as _pcg
from msmtn_mj.runtime.native.potential import place as _place
from msmtn_mj.runtime.native.potential import potential as _potential
from msmtn_mj.runtime.python.implicit import energy_floor

# The fields of a step's history ``hist``, options ``opts`` and vector rows ``vecs``: the records
# :data:`~msmtn_mj.runtime.native.layout.HIST`, :data:`~msmtn_mj.runtime.native.layout.OPT`,
# :data:`~msmtn_mj.runtime.native.layout.VEC`.
#: Default gradient tolerance (relative): a millionth of the forces, far below the O(h) error of the step itself
#: (:data:`msmtn_mj.runtime.python.implicit.NEWTON_RTOL`, the Python reference, uses 1e-8).
RTOL = 1e-6
#: Default Newton iterations per step (as :data:`msmtn_mj.runtime.python.implicit.NEWTON_MAX_ITER`).
MAX_NEWTON = 20
#: A kept factor is rebuilt (and its step discarded) when its step reduces the gradient norm by less than this.
REFACTOR_RATIO = 0.5
#: Halvings of a line search.
LINE_SEARCH_HALVINGS = 20
#: Armijo constant of the line search.
ARMIJO = 1e-4
#: The gradient test's round-off floor, times the gross force scale ``2 E / L`` (elastic energy over the median rest
#: edge): 1e-11 is ~14x the round-off of a pre-stressed drum's balanced forces at rest (2e-13 N against 0.28 N
#: on 2,400 triangles), ~1000x below a small load's own tolerance (``rtol`` times a 0.25 mN patch), and keeps a
#: 1e-7 m/s vibration of the drum linear to 2e-4 (at 1e-10: 2e-3).
GROSS_ROUNDOFF = 1e-11
#: Changes of the potential below this fraction of it are round-off: a trial there is accepted when it
#: reduces the gradient norm instead.
ROUNDOFF = 1e-13
#: The conjugate gradients on the current Newton matrix, preconditioned by a kept factor, stop once their residual
#: is this fraction of the gradient's norm (an inexact Newton step: Dembo, Eisenstat & Steihaug 1982), or
#: :data:`CG_FLOOR` of the gradient tolerance.
CG_RTOL = 0.3
#: ... the last iteration of a step lands this far below the tolerance (at half of it the paper's square settled
#: 1.4e-6 off the static solution, at a gradient tolerance of 1e-6).
CG_FLOOR = 0.1
#: ... or after this many iterations; the factor is then rebuilt at the next iterate. One factorisation costs about
#: 8 (5,000 triangles) to 12 (20,000) solves with it.
CG_MAX = 2


@njit(**nk.NJIT_OPTIONS)
def step(x, v, tri, k, bary, st, kind, steps, tol, max_iter, kv, dmat, mass, sidx, lin, pos, diag, values, vecs, pts,
         buf, hist, opts, crow, ncrow):  # fmt: skip
    """One backward-Euler step of a membrane: ``vecs[VEC.feff]`` becomes the effective forces (module docstring).

    ``x, v (n, 3)``: positions and velocities. ``tri, k, bary, st, kind, steps, tol, max_iter``: the spring
    model, as for :func:`~msmtn_mj.runtime.native.accumulate.accumulate`. ``kv, dmat``: rest shape gradients and ``A
    t``, plane-stress matrix (for the CST matrix). ``mass (N,)``: lumped mass of each free dof; ``sidx (n,) int32``:
    system index of each vertex's dofs. ``lin``: the linear solver (:mod:`msmtn_mj.runtime.native.linear`), ``pos,
    diag`` its assembly maps; ``values (size,)``: the kept factor (rebuilt as needed).
    ``vecs (VEC.size, N)``: history and scratch; ``pts (2, n, 3)``: scratch positions; ``buf``: kernel scratch
    (``kernels.BUF_ROWS * CHUNK``).
    ``hist (HIST.size,)``: history scalars and counters; ``opts (OPT.size,)``: options. ``crow (R, CROW.size)``:
    MuJoCo's constraint rows on the membrane now, ``ncrow`` of them (module docstring, "Constraints").

    Returns:
        Newton iterations taken.
    """
    h, alpha, rtol = opts[OPT.dt], opts[OPT.alpha], opts[OPT.rtol]
    xf, xhat, vel, dprev, mdiag = vecs[VEC.x], vecs[VEC.xhat], vecs[VEC.vel], vecs[VEC.dprev], vecs[VEC.mdiag]
    yf, trial_f, f, ftrial = vecs[VEC.y], vecs[VEC.ytrial], vecs[VEC.f], vecs[VEC.ftrial]
    g, dy, work = vecs[VEC.g], vecs[VEC.step], vecs[VEC.work]
    y, trial = pts[0], pts[1]
    nsys = mass.shape[0]
    for i in range(x.shape[0]):
        s = sidx[i]
        if s >= 0:
            for c in range(3):
                xf[s + c], vel[s + c] = x[i, c], v[i, c]
    have = hist[HIST.have] != 0.0
    held = nc.hold_rows(crow, ncrow, h, have)
    hist[HIST.constrained] += held
    signature = nc.rows_signature(crow, ncrow)
    if signature != hist[HIST.contacts]:  # another set of rows: the kept factor lacks theirs
        hist[HIST.dt], hist[HIST.contacts] = 0.0, signature
    cons = (crow, ncrow, xf, vel, lin)
    scale = 0.0
    for i in range(nsys):  # prediction: the host's known forces now, the rest lagged; constraints apart
        fpred = vecs[VEC.known, i]
        if have:  # the previous step's other forces, less its known ones and the held rows' (held again)
            fpred += mass[i] * (vel[i] - vecs[VEC.prev, i]) / h - vecs[VEC.feff, i]
            fpred -= vecs[VEC.fheld, i] + vecs[VEC.kprev, i]
        xhat[i] = xf[i] + h * vel[i] + h * h * fpred / mass[i]
        yf[i] = xhat[i] + (dprev[i] if have else 0.0)
        mdiag[i] = mass[i] * (1.0 / (h * h) + alpha / h)
        scale += (mass[i] * (xhat[i] - xf[i])) ** 2
    _place(yf, x, sidx, y)
    args = (mass, h, alpha, tri, k, bary, st, kind, steps, tol, max_iter, sidx, cons)
    phi = _potential(yf, y, xf, xhat, *args, f, buf, hist)
    energy = hist[HIST.energy]  # of the current iterate
    # as in msmtn_mj.runtime.python.implicit: start from x where that is lower (the prediction of a stiff membrane
    # overshoots, and MSMTN's negative springs make far-off states treacherous for Newton)
    phi_x = _potential(xf, x, xf, xhat, *args, ftrial, buf, hist)
    if phi_x < phi:
        energy = hist[HIST.energy]
        yf[:] = xf
        _place(yf, x, sidx, y)
        phi, f, ftrial = phi_x, ftrial, f
    scale = math.sqrt(scale) / (h * h)
    if phi == math.inf:  # neither start can be evaluated: the line search accepts only states that can
        hist[HIST.infeasible_starts] += 1
    model = (kind, tri, k, st, kv, dmat, pos, diag, mdiag, values, lin, hist, h, work)
    # conjugate gradients want a positive definite preconditioner; msmtn-classic keeps its exact indefinite factor
    # as before (not measured with the CST one in its place)
    definite = opts[OPT.cg_max] > 0 and kind != nk.KIND_CLASSIC
    fresh = False  # whether the factor was built at the current iterate
    iterations = 0
    for _ in range(int(opts[OPT.max_newton])):
        gnorm, fnorm = _gradient(yf, xf, xhat, f, mass, h, alpha, g, cons)
        # as msmtn_mj.runtime.python.implicit: |M (x_hat - x)| / h^2 + |f| at the iterate, and a round-off floor: the
        # gross force scale 2 E / L (a pre-stressed membrane at rest has |f| ~ 0 and a gradient of round-off)
        tol_g = rtol * (scale + fnorm) + GROSS_ROUNDOFF * 2.0 * abs(energy) / opts[OPT.max_move]
        if gnorm <= tol_g:
            break
        if not fresh and hist[HIST.dt] != h:
            _potential(yf, y, xf, xhat, *args, work, buf, hist)  # the slaves at y
            fresh = _refactor(y, yf, model, cons, False, definite)
        accepted = False
        for _attempt in range(3):  # the kept factor; if its step fails, a fresh one; if uphill, the CST one
            factored, indefinite = hist[HIST.dt] == h, hist[HIST.indefinite] != 0
            krylov = factored and not indefinite and not fresh and opts[OPT.cg_max] > 0
            converged = True
            if krylov:  # the kept factor preconditions conjugate gradients on the current Newton matrix
                target = max(opts[OPT.cg_rtol] * gnorm, CG_FLOOR * tol_g)
                slope, ncg, converged = _pcg(values, lin, g, target, dy, vecs, work, yf, trial_f, x, sidx, trial, xf,
                                             xhat, args, ftrial, buf, hist, opts[OPT.max_move],
                                             int(opts[OPT.cg_max]))  # fmt: skip
                hist[HIST.cg_iterations] += ncg
                krylov = slope < math.inf
            if not krylov:
                slope = _direction(values, lin, g, dy, work, mdiag, factored, indefinite)
            if slope == math.inf:
                fresh = _refactor(y, yf, model, cons, True, definite)
                continue
            big = 0.0
            for i in range(nsys):
                big = max(big, abs(dy[i]))
            t = min(1.0, opts[OPT.max_move] / max(big, 1e-300))
            for _ in range(LINE_SEARCH_HALVINGS):
                for i in range(nsys):
                    trial_f[i] = yf[i] + t * dy[i]
                _place(trial_f, x, sidx, trial)
                phi_t = _potential(trial_f, trial, xf, xhat, *args, ftrial, buf, hist)
                energy_t = hist[HIST.energy]
                gt, _ = _gradient(trial_f, xf, xhat, ftrial, mass, h, alpha, work, cons)
                # a state that can be evaluated, and Armijo, or for a change below round-off a smaller gradient
                decrease = phi_t <= phi + ARMIJO * t * slope
                accepted = phi_t < math.inf and (decrease or (phi_t <= phi + ROUNDOFF * abs(phi) and gt < gnorm))
                if accepted and not fresh and not krylov and gt > REFACTOR_RATIO * gnorm and gt > tol_g:
                    accepted = False  # a kept factor must earn its keep: a fresh one instead
                    break
                if accepted:
                    break
                t *= 0.5
            if accepted or fresh:
                break
            _potential(yf, y, xf, xhat, *args, work, buf, hist)
            fresh = _refactor(y, yf, model, cons, False, definite)
        if not accepted:
            hist[HIST.stalls] += 1
            break
        yf, trial_f = trial_f, yf
        y, trial = trial, y
        f, ftrial = ftrial, f
        phi, energy = phi_t, energy_t
        iterations += 1
        fresh = False
        if not converged:  # the kept factor is too far off to precondition: a fresh one at the next iterate
            hist[HIST.dt] = 0.0
    for i in range(nsys):  # the membrane's own force at y: MuJoCo applies the constraints' (the penalty's)
        vecs[VEC.dprev, i] = yf[i] - xhat[i]
        vecs[VEC.feff, i] = mass[i] * (yf[i] - xhat[i]) / (h * h)
        vecs[VEC.prev, i] = vel[i]
        vecs[VEC.kprev, i] = vecs[VEC.known, i]
    vecs[VEC.fheld, :] = 0.0
    nc.penalty(crow, ncrow, yf, xf, vel, h, vecs[VEC.fheld], True)
    for i in range(nsys):  # the penalty's force on the membrane: what MuJoCo's held rows apply this step
        vecs[VEC.feff, i] += vecs[VEC.fheld, i]
        vecs[VEC.fheld, i] = -vecs[VEC.fheld, i]
    hist[HIST.have] = 1.0
    hist[HIST.steps] += 1
    if energy < opts[OPT.energy_floor]:
        hist[HIST.negative_energy] += 1
    hist[HIST.iterations] += iterations
    return iterations


@njit(**nk.NJIT_OPTIONS)
def _direction(values, lin, g, dy, work, mdiag, factored, indefinite):
    """``dy`` := the Newton step ``-A^{-1} g``, or ``-g / mdiag`` without a factor; returns the slope ``dy . g``.

    An uphill Newton step returns ``inf`` if the factor is indefinite (the caller then takes the CST
    matrix, positive definite), else falls back to ``-g / mdiag``.
    """
    slope = 0.0
    if factored:
        nl.solve(values, lin, g, dy, work)
        for i in range(g.shape[0]):
            dy[i] = -dy[i]
            slope += dy[i] * g[i]
        if not slope < 0.0 and indefinite:
            return math.inf
    if not slope < 0.0:  # no factor, or a step uphill (NaN included)
        slope = 0.0
        for i in range(g.shape[0]):
            dy[i] = -g[i] / mdiag[i]
            slope += dy[i] * g[i]
    return slope


@njit(**nk.NJIT_OPTIONS)
def _refactor(y, yf, model, cons, cst, definite):
    """Assemble and factor (``L D L^T``) the Newton matrix at ``y`` (``yf``); ``hist[HIST.dt]`` becomes ``h``.

    ``model``: ``(kind, tri, k, st, kv, dmat, pos, diag, mdiag, values, lin, hist, h, work)``; ``cons``:
    ``(crow, ncrow, xf, vel, lin)``, the constraint rows (their penalty where active at ``yf``). The spring
    model's exact tangent (``st`` must hold the slaves at ``y``), unless ``cst``, for ``msmtn-linear`` and
    ``msmtn`` with a tension field (no exact tangent here) or when its factorisation fails: then the CST tangent
    without compression, positive definite. ``hist[HIST.indefinite]`` records whether the factor has negative
    pivots; ``hist[HIST.dt]`` is 0 if even that factorisation failed. With ``definite``, an exact tangent with
    negative pivots is replaced by the CST one too: it preconditions conjugate gradients on the exact Newton
    matrix (:func:`~msmtn_mj.runtime.native.potential.pcg`), which need a positive definite preconditioner.
    """
    kind, tri, k, st, kv, dmat, pos, diag, mdiag, values, lin, hist, h, work = model
    crow, ncrow, xf, vel, _ = cons
    hist[HIST.factorisations] += 1
    if not cst and kind != nk.KIND_LINEAR and kind != nk.KIND_GREEN_TF:
        nt.assemble(y, tri, k, st, kind, kv, dmat, pos, diag, mdiag, values, False)
        nc.add_row_blocks(values, lin, crow, ncrow, yf, xf, vel, h)
        row, negatives = nl.factor(values, lin, work)
        if row < 0 and not (definite and negatives > 0):
            hist[HIST.dt], hist[HIST.indefinite] = h, 1.0 if negatives > 0 else 0.0
            return True
    hist[HIST.cst_factorisations] += 1
    nt.assemble(y, tri, k, st, kind, kv, dmat, pos, diag, mdiag, values, True)
    nc.add_row_blocks(values, lin, crow, ncrow, yf, xf, vel, h)
    row, negatives = nl.factor(values, lin, work)
    if row >= 0:
        hist[HIST.failed_factorisations] += 1
        hist[HIST.dt] = 0.0
    else:
        hist[HIST.dt], hist[HIST.indefinite] = h, 1.0 if negatives > 0 else 0.0
    return True


#: Counters of a step's history (fields of :data:`~msmtn_mj.runtime.native.layout.HIST`): steps, Newton iterations,
#: factorisations (those that fell back to the CST tangent, those that failed), line searches that found no
#: decrease, slaves left unconverged (in any evaluation, rejected trials included), steps that started in a state
#: the model cannot evaluate, steps that ended below the energy floor, constraint rows held and left out
#: ("Constraints"), conjugate-gradient iterations and evaluations of the potential ("Solve").
STAT_NAMES = ("steps", "iterations", "factorisations", "cst_factorisations", "failed_factorisations", "stalls",
              "unconverged_slaves", "infeasible_starts", "negative_energy", "constrained", "dropped_rows",
              "cg_iterations", "evaluations")  # fmt: skip


def stats_of(hist: np.ndarray) -> dict[str, int]:
    """``{name: count}`` of :data:`STAT_NAMES` from a history ``hist (HIST.size,)``."""
    return {name: int(hist[getattr(HIST, name)]) for name in STAT_NAMES}


class NativeImplicitStep:
    """The native backward-Euler step of one membrane, from Python (the callback runs :func:`step` itself).

    The counterpart of :class:`msmtn_mj.runtime.python.implicit.ImplicitStep`, with its ``effective_forces`` (the host's
    forces known at the passive stage taken at this step, the rest estimated from the previous one).

    Args:
        native: a :class:`msmtn_mj.runtime.native.NativeModel` (its warm starts are used and updated).
        kinematics: the mesh's :class:`msmtn_mj.damping.StrainKinematics` (rest shape gradients, ``A t``, ``D``).
        masses: ``(n,) float`` lumped vertex masses (positive at the free vertices).
        free: ``(k,) int`` free vertices.
        alpha: mass-proportional damping, 1/s, integrated implicitly too.
        rtol: gradient tolerance of the Newton iterations (module docstring).
        max_newton: Newton iterations per step.
        steps, tol, max_iter: slave options of :func:`~msmtn_mj.runtime.native.accumulate.accumulate`.
        solver: ``"auto"``, ``"envelope"`` or ``"sparse-ldl"`` (:mod:`msmtn_mj.runtime.native.linear`).
        vertices: ``(n, 3)`` rest positions, for the sparse solver's geometric ordering.
        max_rows: constraint rows a step holds at most (``None``: :func:`row_capacity`); more are left out and
            counted (``dropped_rows``).
        cg_max: conjugate-gradient iterations per Newton step preconditioned by a kept factor (module docstring,
            "Solve"); 0, the default, is the modified Newton step. :data:`CG_MAX` (2) cut the 20 ms cost on 20,000
            triangles 2.5x, but is not the default yet: on the gripper's squeezed pillow it settled with the
            pillow 0.2 mm thicker than the pads' gap allows (``tests/test_parallel_gripper.py``; cause open).
    """

    def __init__(self, native, kinematics, masses, free, *, alpha=0.0, rtol=RTOL, max_newton=MAX_NEWTON, steps=0,
                 tol=1e-13, max_iter=50, solver="auto", vertices=None, max_rows=None, cg_max=0):  # fmt: skip
        n = native.n_vertices
        free = np.unique(np.asarray(free, dtype=np.int64))
        masses = np.asarray(masses, dtype=np.float64)
        if masses.shape != (n,) or free.size and (free[0] < 0 or free[-1] >= n):
            raise ValueError(f"masses must be ({n},) and free vertices in [0, {n}), got {masses.shape}")
        if not np.all(masses[free] > 0.0) or not np.all(np.isfinite(masses)):
            raise ValueError("free vertices need positive finite masses")
        if not (0.0 <= float(alpha) < math.inf and 0.0 <= float(rtol) < math.inf and int(max_newton) >= 1):
            raise ValueError(f"need alpha >= 0, rtol >= 0, max_newton >= 1; got {alpha}, {rtol}, {max_newton}")
        nk.drop_stale_caches()
        self.native, self.free = native, free
        self.sidx = np.full(n, -1, dtype=np.int32)
        self.sidx[free] = 3 * np.arange(len(free))
        self.mass = np.repeat(masses[free], 3)
        #: the linear solver's name (:data:`msmtn_mj.runtime.native.linear.SOLVERS`), chosen by size for ``"auto"``
        self.solver = nl.choose(solver, len(self.mass))
        if vertices is None and self.solver != "envelope":
            raise ValueError(f"vertices (rest positions) are needed by the {self.solver!r} solver's geometric ordering")
        vertices = np.zeros((n, 3)) if vertices is None else vertices  # the envelope's RCM order needs none
        self.pattern, self.lin = nl.pattern(self.solver, native.triangles.T, self.sidx, vertices)
        self.max_rows = row_capacity(native.triangles) if max_rows is None else int(max_rows)
        if self.max_rows < 0:
            raise ValueError(f"max_rows must be >= 0, got {max_rows!r}")
        self.envelope = self.pattern  # its pos, diag, size and nbytes (an Envelope for the envelope solver)
        self.kv = nk.kv_table(kinematics)
        self.dmat = np.ascontiguousarray(kinematics.D, dtype=np.float64).ravel()
        self._work = None  # factor, vectors, positions, kernel scratch: allocated on the first step (the
        # native callback keeps its own per mjData and uses this object as a template only)
        self.hist = np.zeros(HIST.size)
        self.opts = pack(OPT, np.float64, rtol=rtol, max_newton=max_newton, max_move=max_move(native), dt=0.0,
                         alpha=alpha, energy_floor=energy_floor(kinematics.D, kinematics.at), cg_rtol=CG_RTOL,
                         cg_max=int(cg_max))  # fmt: skip
        if not 0 <= self.opts[OPT.cg_max] <= 100:
            raise ValueError(f"cg_max must be in [0, 100], got {cg_max!r}")
        self.slave = (int(steps), float(tol), int(max_iter))
        self.iterations = 0

    def reset(self) -> None:
        """Forget the history (other-force estimate, warm start, factor); the counters stay."""
        self.hist[[HIST.have, HIST.dt, HIST.time, HIST.out]] = 0.0

    @property
    def stats(self) -> dict[str, int]:
        """The counters of :data:`STAT_NAMES` (:func:`stats_of`)."""
        return stats_of(self.hist)

    def memory_bytes(self) -> int:
        """Bytes the native callback's slot holds for this step per ``mjData`` (``callback._context`` sizing).

        History, options, the ``(VEC.size, N)`` vectors, ``6 n`` scratch, the factor's values (envelope or sparse:
        :attr:`solver`) and the constraint rows (:func:`row_capacity`); the factor's pattern is shared by every
        ``mjData``.
        """
        n, rows = self.native.n_vertices, self.max_rows
        return 8 * (HIST.size + OPT.size + VEC.size * len(self.mass) + 6 * n + self.pattern.size + rows * CROW.size)

    def effective_forces(self, x: np.ndarray, v: np.ndarray, h: float, rows: np.ndarray | None = None,
                         known: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """``(n, 3)`` forces to apply in one explicit Euler step of size ``h`` from ``(x, v)`` (0 at fixed ones).

        Args:
            x: ``(n, 3)`` positions.
            v: ``(n, 3)`` velocities.
            h: the timestep.
            rows: ``(R, CROW.size)`` MuJoCo's constraint rows on the membrane this step (module docstring,
                "Constraints"; :func:`msmtn_mj.runtime.native.constraints.constraint_rows` builds them); their ``pen``
                is the step's. ``None``: none.
            known: ``(n, 3)`` the host's forces known at the passive stage, in the frame of ``x``
                (:func:`msmtn_mj.runtime.python.host_forces.known_forces`); ``None``: none known (all lagged).
        """
        nat, env = self.native, self.envelope
        x = np.ascontiguousarray(x, dtype=np.float64)
        v = np.ascontiguousarray(v, dtype=np.float64)
        if x.shape != (nat.n_vertices, 3) or v.shape != x.shape:
            raise ValueError(f"x and v must be ({nat.n_vertices}, 3), got {x.shape}, {v.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            raise ValueError("x and v must be finite (NaN state)")
        if not float(h) > 0.0:
            raise ValueError(f"h must be positive, got {h!r}")
        rows = np.zeros((0, CROW.size)) if rows is None else np.ascontiguousarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != CROW.size or not np.all(np.isfinite(rows)):
            raise ValueError(f"rows must be finite (R, {CROW.size}), got shape {rows.shape}")
        self.opts[OPT.dt] = h
        steps, tol, max_iter = self.slave
        if self._work is None:
            self._work = (np.zeros(env.size), np.zeros((VEC.size, len(self.mass))), np.zeros((2, nat.n_vertices, 3)),
                          np.zeros(nk.BUF_ROWS * nk.CHUNK))  # fmt: skip
        values, vecs, pts, buf = self._work
        known = np.zeros_like(x) if known is None else np.asarray(known, dtype=np.float64)
        if known.shape != x.shape or not np.all(np.isfinite(known)):
            raise ValueError(f"known must be finite {x.shape}, got shape {known.shape}")
        vecs[VEC.known] = known[self.free].ravel()
        self.iterations = step(
            x, v, nat.triangles, nat.constants, nat.bary, nat.st, nat.kind, steps, tol, max_iter, self.kv,
            self.dmat, self.mass, self.sidx, self.lin, env.pos, env.diag, values, vecs, pts, buf, self.hist, self.opts,
            rows, len(rows),
        )  # fmt: skip
        out = np.zeros((nat.n_vertices, 3))
        out[self.free] = vecs[VEC.feff].reshape(-1, 3)
        return out


#: Constraint rows a slot holds beyond one per triangle (a pyramidal contact takes four); more are left out of
#: the step and counted (``dropped_rows``; their forces leave the estimate of the other forces too).
EXTRA_ROWS = 256


def row_capacity(triangles: np.ndarray) -> int:
    """Constraint rows a slot holds for a membrane of ``triangles (3, m)``: one per triangle and :data:`EXTRA_ROWS`."""
    return int(np.asarray(triangles).shape[-1]) + EXTRA_ROWS


def max_move(native) -> float:
    """Largest move of a coordinate in one Newton iteration.

    :data:`msmtn_mj.runtime.python.implicit.TRUST_EDGES` median rest edges.
    """
    from msmtn_mj.runtime.python.implicit import TRUST_EDGES

    if not native.median_edge > 0.0:
        raise ValueError("native model has no median rest edge (build it with NativeModel.from_spring_model)")
    return TRUST_EDGES * native.median_edge
