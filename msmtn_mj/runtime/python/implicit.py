r"""Implicit membrane forces: backward Euler of the membrane's own stiffness and damping, in an explicit host.

MuJoCo integrates passive forces explicitly in position (its implicit integrators take velocity derivatives
only), so a stiff membrane needs a tiny timestep. This module returns instead the *effective* force that makes
a semi-implicit Euler update (``v += h f / m``, ``x += h v``) of the vertices equal to a backward-Euler step
of the membrane subsystem. MuJoCo's Euler is that update except for joint damping, which it integrates
implicitly itself (``(m + h b) v_1 = ...``): with mass damping as joint damping the step is then exact at
steady state and first-order accurate in between. That step is the minimiser of the incremental potential

.. math::
    \Phi(y) = \frac{1}{2h^2}(y - \hat x)^T M (y - \hat x) + \frac{\alpha}{2h}(y - x)^T M (y - x) + E(y),
    \qquad \hat x = x + h v,

and the effective force is :math:`f_{eff} = M (y - \hat x) / h^2 - f_{pred}`. One Newton iteration from
:math:`y = \hat x` is the classical linearly implicit step (Baraff and Witkin, "Large steps in cloth
simulation", SIGGRAPH 1998); a membrane stiffens strongly as it stretches (a flat membrane starts with no
transverse stiffness), so the linearised step overshoots at large ``h``. Here each Newton iteration is
followed by a backtracking line search on :math:`\Phi`, which makes every iteration decrease the incremental
potential, and iterations stop when the gradient is small: the step is stable at any ``h`` for a convex
energy. ``M`` is the lumped vertex mass.

Other forces (gravity, contact, the robot) stay explicit, and MuJoCo adds them after the callback. So that a
membrane at rest under a steady load sits exactly at its equilibrium (not ``h^2 f / m`` beside it), and so that a
load switched on moves the membrane the way backward Euler would (from rest, towards the static answer without
overshooting it), the prediction includes the other forces of the step,
:math:`\hat x = x + h v + h^2 M^{-1} f_{pred}`, and the effective force subtracts them again. What the host has
computed by the passive stage enters at the current step (``known``: gravity and the bias forces, ``qfrc_applied``,
``xfrc_applied``, MuJoCo's other passive forces except damping;
:func:`msmtn_mj.runtime.python.host_forces.known_forces`); the rest (actuators, tendons, the parent's acceleration,
damping, constraint rows the step does not hold) is measured from the velocity change of the previous step, less what
was known then (a lagged, exact-at-steady-state estimate): :math:`f_{pred} = f_{known} + [M (v - v_{prev}) / h -
f_{eff,prev} - f_{known,prev}]`.

**Constraints.** MuJoCo's constraint solver runs after the callback and sees the lumped vertex masses only. A
constraint force lagged into the prediction (as the estimate of the other forces has it) couples the membrane's
stiffness to the contact explicitly: a small, stiff fingertip pressing a drum ran away at its first contact even at
2.6x the explicit limit, and on ``msmtn-classic`` (negative springs) a hand gripping a drum at 2 ms pushed the step
to where its energy has no minimum. So, given MuJoCo's constraint rows of the step (``rows``:
:func:`msmtn_mj.runtime.native.constraints.constraint_rows`), the step holds them itself: MuJoCo's soft constraint
:math:`R f = a_{ref} - J a` is, on the step's positions :math:`y = x + h v + h^2 a`, the force of the penalty
:math:`\sum_r g_r^2 / (2 h^2 R_r)`, :math:`g_r = J_r (y - x - h v) - h^2 a_{ref,r}` (one-sided rows only where
:math:`g_r < 0`), added to :math:`\Phi`, and the previous step's held rows' force (the penalty's) leaves the
estimate; rows left out stay in it, lagged. The step returns the membrane's own force at :math:`y`; MuJoCo's
solve, given it, then puts the membrane at :math:`y` up to what the step cannot know (the other side's change of
acceleration: 64 µm against 0.5 mm with the contact lagged, ``tests/test_implicit_contact.py``), and the contact
force MuJoCo reports is the penalty's. :mod:`msmtn_mj.runtime.native.implicit` does the same natively, reading the rows
from ``mjData``.

**Runaways.** Where the incremental potential has no minimum close by (``msmtn-classic`` far from rest, very
large steps), the Newton iterations run into the region where MSMTN's energy is negative and unbounded below
(deflections of metres, then kilometres, all finite). Such a step is counted (``negative_energy_steps`` here,
``negative_energy`` in the native counters): its elastic energy is below :func:`energy_floor`, which no physical
state reaches.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from msmtn_mj import validation

#: Newton iterations of one step stop when |grad Phi| is below this fraction of |M (x_hat - x) / h^2| + |f|.
NEWTON_RTOL = 1e-8
#: At most this many Newton iterations per step (1 = the linearly implicit step of Baraff and Witkin).
NEWTON_MAX_ITER = 20
#: Largest move of a coordinate in one Newton iteration, in median rest edge lengths.
TRUST_EDGES = 1.0
#: Halvings of the line search on the incremental potential.
_LINE_SEARCH_HALVINGS = 20
#: The gradient test's round-off floor, times the gross force scale ``2 E / L`` (elastic energy over the trust
#: length, the median rest edge), as :data:`msmtn_mj.runtime.native.implicit.GROSS_ROUNDOFF`: a pre-stressed membrane at
#: rest has ``|f| ~ 0`` and a gradient of round-off.
GROSS_ROUNDOFF = 1e-11
#: A step that ends with an elastic energy below this fraction of the membrane's energy scale
#: (:func:`energy_floor`) has run away (module docstring, "Runaways"): far above round-off, and a physical
#: elastic energy is never negative.
NEGATIVE_ENERGY_RTOL = 1e-9
#: A state continues a step's run where its free positions are ``x_last + h v`` to this (relative, plus an absolute
#: 1 in the coordinates' unit), as :data:`msmtn_mj.runtime.native.passive.CONTINUED_TOL`: above the round-off of
#: MuJoCo's position update, far below any real jump.
CONTINUED_TOL = 1e-11


def energy_floor(D: np.ndarray, at: np.ndarray) -> float:
    r"""Energy below which a step counts as a runaway: :math:`-` :data:`NEGATIVE_ENERGY_RTOL` :math:`\max|D| \sum A t`.

    Args:
        D: ``(3, 3) float`` plane-stress matrix.
        at: ``(m,) float`` rest area times thickness of each triangle.
    """
    return -NEGATIVE_ENERGY_RTOL * float(np.abs(D).max()) * float(np.sum(at))


def kelvin_voigt_refusal(name: str, beta: float) -> str:
    """Why membrane ``name`` with Kelvin–Voigt coefficient ``beta > 0`` cannot be integrated implicitly."""
    return (
        f"membrane {name!r}: Kelvin-Voigt damping (strain={beta:g}) stays explicit and limits the timestep; the "
        "implicit option integrates mass damping only: use Damping(mass=...)"
    )


def refuse_unsupported(model, membrane) -> None:
    """Raise ``ValueError`` for a membrane an implicit step cannot integrate (Python and native callbacks alike).

    MuJoCo's own flex (its elasticity stays MuJoCo's, explicit), vertex masses in the model that are not the
    membrane's lumped ones (armature: the step's mass matrix would be wrong), Kelvin–Voigt damping (explicit).
    """
    if membrane.mujoco_flex:
        raise ValueError(f"membrane {membrane.name!r}: the implicit option needs a spring model, not "
                         f"{membrane.record.model!r} (MuJoCo's flex stays explicit)")  # fmt: skip
    plan = membrane.plan
    if not np.allclose(plan.dof_mass(model), plan.mass[:, None], rtol=1e-12, atol=0.0):
        raise ValueError(
            f"membrane {membrane.name!r}: its vertex bodies' masses in the model (body mass + armature) are not "
            "the membrane's lumped masses; the implicit step needs them equal"
        )
    if membrane.damping.strain > 0.0:
        raise ValueError(kelvin_voigt_refusal(membrane.name, membrane.damping.strain))


class ImplicitStep:
    """Effective membrane forces of a backward-Euler step, computed by line-searched Newton iterations.

    Args:
        model: an elastic model with ``energy(x)``, ``forces(x)`` and ``tangent(x)``.
        masses: ``(n,) float`` lumped vertex masses.
        free: ``(k,) int`` free vertex indices (fixed vertices get no velocity update).
        alpha: mass-proportional damping [1/s], integrated implicitly too.
        max_iter: Newton iterations per step.

    Raises:
        ValueError: ``free`` not vertex indices, ``masses`` not ``(n,)`` finite and positive on the free vertices,
            ``alpha < 0`` or ``max_iter < 1`` (checked by :mod:`msmtn_mj.validation`).
    """

    def __init__(self, model, masses: np.ndarray, free: np.ndarray, *, alpha: float = 0.0,
                 max_iter: int = NEWTON_MAX_ITER):  # fmt: skip
        self.model = model
        n = model.mesh.n_vertices
        self.free = validation.vertex_indices("free", free, n)
        masses = validation.finite_array("masses", masses, (n,))
        if not np.all(masses[self.free] > 0.0):
            raise ValueError(f"masses of the free vertices must be > 0, got {masses[self.free].min()!r}")
        self.dofs = (3 * self.free[:, None] + np.arange(3)).ravel()
        self.m = np.repeat(masses[self.free], 3)
        self.alpha = validation.finite_number("alpha", alpha, minimum=0.0)
        self.max_iter = validation.positive_integer("max_iter", max_iter)
        x0 = model.mesh.vertices
        edges = np.linalg.norm(x0[model.mesh.triangles] - x0[np.roll(model.mesh.triangles, 1, axis=1)], axis=2)
        self.max_move = TRUST_EDGES * float(np.median(edges))
        self.iterations = 0
        material = getattr(model, "material", None)
        at = model.mesh.areas() * material.thickness if material is not None else np.zeros(1)
        #: energy below which a step counts as a runaway (:func:`energy_floor`; 0 for a model without material)
        self.energy_floor = energy_floor(material.D, at) if material is not None else 0.0
        #: steps that ended below :attr:`energy_floor` (module docstring, "Runaways")
        self.negative_energy_steps = 0
        #: constraint rows held in steps, and left out of them (module docstring, "Constraints")
        self.held_rows, self.dropped_rows = 0, 0
        self._held = np.zeros(len(self.dofs))  # the force of the rows the previous step held
        self._f_pred = np.zeros(len(self.dofs))
        self._last = None  # (v, f_eff, f_known) of the previous step, to measure the other forces
        self._last_time, self._last_out, self._last_state = None, None, None

    def _potential(self, y, x, xhat, h, held=None):
        dy, dx = y.ravel()[self.dofs] - xhat, y.ravel()[self.dofs] - x
        try:
            energy = self.model.energy(y)
        except (RuntimeError, np.linalg.LinAlgError):  # a trial state the model cannot evaluate: reject it
            return np.inf
        penalty = 0.0 if held is None else held.energy(y.ravel()[self.dofs])
        return (
            (0.5 / h**2) * np.sum(self.m * dy * dy)
            + (0.5 * self.alpha / h) * np.sum(self.m * dx * dx)
            + energy
            + penalty
        )

    def fresh(self) -> "ImplicitStep":
        """A new step with the same model, masses and settings and no history (one per ``MjData``)."""
        out = ImplicitStep.__new__(ImplicitStep)
        out.__dict__.update(self.__dict__)
        out._f_pred = np.zeros(len(self.dofs))
        out._last, out._last_time, out._last_out = None, None, None
        out.negative_energy_steps, out.held_rows, out.dropped_rows = 0, 0, 0
        out._held = np.zeros(len(self.dofs))
        return out

    def follows(self, time: float, h: float) -> bool:
        """Whether ``time`` is this step's last call's time or the next step's (``mj_step`` adds ``h``)."""
        return self._last_time is not None and time in (self._last_time, self._last_time + h)

    def continued_by(self, x: np.ndarray, v: np.ndarray, time: float, h: float) -> bool:
        """Whether state ``(x, v)`` at ``time`` is the step after this one's last (an ``mj_copyData`` copy's).

        MuJoCo's Euler and implicitfast move positions with the new velocities, so the next state has
        ``x = x_last + h v`` on the free dofs at ``time = t_last + h``; within :data:`CONTINUED_TOL`.
        """
        if self._last is None or self._last_time is None or time != self._last_time + h:
            return False
        x_last = self._last_state[0].ravel()[self.dofs]
        x_now = np.asarray(x, dtype=np.float64).ravel()[self.dofs]
        v_now = np.asarray(v, dtype=np.float64).ravel()[self.dofs]
        return bool(np.all(np.abs(x_now - (x_last + h * v_now)) <= CONTINUED_TOL * (1.0 + np.abs(x_now))))

    def copy(self) -> "ImplicitStep":
        """This step with its history, for another ``MjData`` that continues its run (its counters at zero)."""
        out = self.fresh()
        out._f_pred, out._held = self._f_pred.copy(), self._held.copy()
        out._last = None if self._last is None else tuple(a.copy() for a in self._last)
        out._last_time = self._last_time
        out._last_out = None if self._last_out is None else self._last_out.copy()
        out._last_state = None if self._last_state is None else tuple(a.copy() for a in self._last_state)
        return out

    def reset(self) -> None:
        """Forget the other-force estimate (after a jump of the state, e.g. ``mj_resetData``)."""
        self._f_pred[:] = 0.0
        self._held = np.zeros(len(self.dofs))
        self._last, self._last_time, self._last_out = None, None, None

    def effective_forces(self, x: np.ndarray, v: np.ndarray, h: float, external: np.ndarray | None = None,
                         time: float | None = None, rows: np.ndarray | None = None, dropped: int = 0,
                         known: np.ndarray | None = None):  # fmt: skip
        """``(n, 3)`` forces to apply in one explicit Euler step of size ``h`` from state ``(x, v)``.

        Args:
            x: ``(n, 3) float`` positions.
            v: ``(n, 3) float`` velocities.
            h: timestep.
            external: ``(n, 3) float`` all the other forces the host will add this step, where the caller knows
                them; ``None`` takes ``known`` and estimates the rest from the previous step (module docstring).
            known: ``(n, 3) float`` the other forces the host has computed by the passive stage
                (:func:`msmtn_mj.runtime.python.host_forces.known_forces`, in the frame of ``x``); ``None``: none known,
                all lagged.
            time: the host's simulated time; a second call at the same time and state (``mj_forward``
                between steps) returns the same forces and leaves the history alone. The history goes on only
                at the previous call's time plus ``h`` (as ``mj_step`` advances it); any other time, or another
                state at the same time (a reset, new positions), starts a new one.
            rows: ``(R, CROW.size)`` MuJoCo's constraint rows on the membrane this step, their ``dof`` fields
                indices into ``x.ravel()`` (module docstring, "Constraints"); ``None``: none.
            dropped: rows on the membrane left out of ``rows`` (counted in :attr:`dropped_rows`).
        """
        x = np.asarray(x, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if time is not None and self._last_time is not None:
            if time == self._last_time:
                if np.array_equal(x, self._last_state[0]) and np.array_equal(v, self._last_state[1]):
                    return self._last_out.copy()
                self.reset()
            elif time != self._last_time + h:
                self.reset()
        x_free = x.ravel()[self.dofs]
        v_free = np.asarray(v, dtype=np.float64).ravel()[self.dofs]
        f_known = np.zeros(len(self.dofs)) if known is None else _free_part(known, x.shape, self.dofs)
        if external is not None:
            self._f_pred = _free_part(external, x.shape, self.dofs)
        elif self._last is not None:
            v_prev, f_eff_prev, f_known_prev = self._last
            self._f_pred = f_known + (self.m * (v_free - v_prev) / h - f_eff_prev - f_known_prev)
        else:
            self._f_pred = f_known
        held = _Held.of(rows, self.dofs, x_free, v_free, h) if self._last is not None else None
        self.dropped_rows += int(dropped)
        f_other = self._f_pred - self._held  # the rows held last step: held again (module docstring)
        xhat = x_free + h * v_free + h**2 * f_other / self.m
        y = x.copy().ravel()
        y[self.dofs] = xhat
        y = y.reshape(x.shape)
        mdiag = self.m * (1.0 / h**2 + self.alpha / h)
        scale = np.linalg.norm(self.m * (xhat - x_free)) / h**2
        phi = self._potential(y, x_free, xhat, h, held)
        phi_x = self._potential(x, x_free, xhat, h, held)
        if phi_x < phi:  # near equilibrium the minimiser lies closer to x than to the prediction
            y, phi = x.copy(), phi_x
        self.iterations = 0
        for _ in range(self.max_iter):
            yf = y.ravel()[self.dofs]
            f = self.model.forces(y).ravel()[self.dofs]
            grad = self.m * (yf - xhat) / h**2 + self.alpha * self.m * (yf - x_free) / h - f
            if held is not None:
                grad = grad + held.gradient(yf)
            floor = GROSS_ROUNDOFF * 2.0 * abs(float(self.model.energy(y))) / self.max_move
            if np.linalg.norm(grad) <= NEWTON_RTOL * (scale + np.linalg.norm(f)) + floor:
                break
            hess = sp.diags(mdiag) + sp.csr_matrix(self.model.tangent(y))[self.dofs][:, self.dofs]
            if held is not None:
                hess = hess + held.hessian(yf)
            step = spla.spsolve(sp.csc_matrix(hess), -grad)
            if not np.all(np.isfinite(step)) or step @ grad >= 0.0:  # indefinite: a mass-scaled descent instead
                step = -grad / mdiag
            alpha = min(1.0, self.max_move / max(float(np.abs(step).max()), 1e-300))  # trust region
            for _ in range(_LINE_SEARCH_HALVINGS):
                trial = y.ravel().copy()
                trial[self.dofs] += alpha * step
                trial = trial.reshape(x.shape)
                phi_try = self._potential(trial, x_free, xhat, h, held)
                if phi_try < np.inf and phi_try <= phi + 1e-4 * alpha * float(step @ grad):
                    break
                alpha *= 0.5
            else:
                break  # no decrease found: keep the best state so far
            y, phi = trial, phi_try
            self.iterations += 1
        f_eff = self.m * (y.ravel()[self.dofs] - xhat) / h**2  # the membrane's own: MuJoCo applies the rows'
        self._held = np.zeros(len(self.dofs))
        if held is not None:
            self._held = -held.gradient(y.ravel()[self.dofs])  # the force MuJoCo's held rows apply this step
            f_eff = f_eff - self._held
            self.held_rows += held.count
        try:
            if self.model.energy(y) < self.energy_floor:
                self.negative_energy_steps += 1
        except (RuntimeError, np.linalg.LinAlgError):  # a wrecked state: counted as a runaway too
            self.negative_energy_steps += 1
        self._last = (v_free, f_eff, f_known)
        out = np.zeros(x.size)
        out[self.dofs] = f_eff
        self._last_time, self._last_out, self._last_state = time, out.reshape(x.shape), (x.copy(), v.copy())
        return out.reshape(x.shape).copy()


def _free_part(forces, shape, dofs) -> np.ndarray:
    """``(len(dofs),)`` the free dofs' part of ``forces`` (``shape``, the state's), checked finite."""
    forces = np.asarray(forces, dtype=np.float64)
    if forces.shape != shape or not np.all(np.isfinite(forces)):
        raise ValueError(f"the other forces must be finite {shape}, got shape {forces.shape}")
    return forces.ravel()[dofs]


class _Held:
    """MuJoCo's constraint rows held in one step: their penalty on the free dofs (module docstring, "Constraints").

    Args:
        jac: ``(R, k)`` each row's Jacobian on the step's free dofs (``k = len(dofs)``).
        target: ``(R,)`` ``J (x + h v) + h^2 a_ref`` on those dofs: where the row would take them without force.
        pen: ``(R,)`` ``1 / (h^2 R)``.
        sided: ``(R,) bool`` one-sided rows (a penalty only where they push).
        cones: ``[(first row, dim, (dim,) scales)]`` the elliptic contacts, whose rows are one cost, their cone's
            (:mod:`msmtn_mj.runtime.native.constraints`, "Elliptic cones"); scales ``(mu, friction...)``.
    """

    def __init__(self, jac, target, pen, sided, cones=()):
        self.jac, self.target, self.pen, self.sided, self.cones = jac, target, pen, sided, list(cones)
        self.count = len(pen)
        self._plain = np.ones(len(pen), dtype=bool)  # rows not in a cone
        for first, dim, _ in self.cones:
            self._plain[first : first + dim] = False

    @classmethod
    def of(cls, rows, dofs, x_free, v_free, h) -> "_Held | None":
        """The rows of ``rows (R, CROW.size)`` (``dof`` fields: indices into the vertices' ``x.ravel()``)."""
        from msmtn_mj.runtime.native.layout import CROW

        if rows is None or len(rows) == 0:
            return None
        rows = validation.finite_array("rows", rows, (len(rows), CROW.size))
        where = np.full(int(dofs.max()) + 1 if len(dofs) else 1, -1)
        where[dofs] = np.arange(len(dofs))
        jac = sp.lil_matrix((len(rows), len(dofs)))
        for r, row in enumerate(rows):
            for j in range(9):
                flat = int(row[CROW.dof + j])
                if flat >= 0 and flat < len(where) and where[flat] >= 0:
                    jac[r, where[flat]] = row[CROW.jac + j]
        jac = jac.tocsr()
        comp = rows[:, CROW.comp]
        keep = comp > 0.0
        target = jac @ (x_free + h * v_free) + h**2 * rows[:, CROW.aref]
        pen = np.where(keep, 1.0 / (h**2 * np.where(keep, comp, 1.0)), 0.0)
        cones = [(r, int(rows[r, CROW.dim]), rows[r : r + int(rows[r, CROW.dim]), CROW.cone].copy())
                 for r in np.flatnonzero(rows[:, CROW.dim] > 1)]  # fmt: skip
        return cls(jac, target, pen, rows[:, CROW.sided] != 0.0, cones)

    def _gap(self, yf):
        gap = self.jac @ yf - self.target
        return np.where(self.sided, np.minimum(gap, 0.0), gap) * self._plain

    def _cone(self, first, dim, scale, gaps):
        """``(cost, (dim,) gradient, (dim, dim) Hessian)`` of one elliptic contact in its rows' gaps.

        With ``u = scale g``: nothing where ``u_0 >= mu |u_t|``, each row's quadratic where
        ``mu u_0 + |u_t| <= 0``, else ``pen_0 (u_0 - mu |u_t|)^2 / (2 mu^2 (1 + mu^2))``, differentiated here.
        """
        pen, mu = self.pen[first : first + dim], scale[0]
        g = gaps[first : first + dim]
        u = scale * g
        n, t = u[0], float(np.linalg.norm(u[1:]))
        zero = (0.0, np.zeros(dim), np.zeros((dim, dim)))
        if pen[0] <= 0.0 or n >= mu * t or (t <= 0.0 and n >= 0.0):
            return zero
        if mu * n + t <= 0.0 or (t <= 0.0 and n < 0.0):
            return 0.5 * float(pen @ g**2), pen * g, np.diag(pen)
        dm = pen[0] / (mu**2 * (1.0 + mu**2))
        c = n - mu * t  # the cost is dm c^2 / 2, c(u) = u_0 - mu |u_t|
        dc = np.concatenate([[1.0], -mu * u[1:] / t])
        d2c = np.zeros((dim, dim))
        d2c[1:, 1:] = -mu * (np.eye(dim - 1) / t - np.outer(u[1:], u[1:]) / t**3)
        hess_u = dm * (np.outer(dc, dc) + c * d2c)
        return 0.5 * dm * c * c, scale * dm * c * dc, scale[:, None] * hess_u * scale[None, :]

    def _cones(self, yf):
        gaps = self.jac @ yf - self.target
        return [(first, dim, *self._cone(first, dim, scale, gaps)) for first, dim, scale in self.cones]

    def energy(self, yf) -> float:
        """The penalty at ``yf``."""
        gap = self._gap(yf)
        return 0.5 * float(np.sum(self.pen * gap * gap)) + sum(c[2] for c in self._cones(yf))

    def gradient(self, yf) -> np.ndarray:
        """Its gradient at ``yf``."""
        dg = self.pen * self._gap(yf)
        for first, dim, _, grad, _ in self._cones(yf):
            dg[first : first + dim] = grad
        return self.jac.T @ dg

    def hessian(self, yf):
        """Its Hessian at ``yf``: ``J^T diag(pen) J`` over the rows that hold there, and the cones' ``J^T H J``."""
        active = ((~self.sided) | (self.jac @ yf - self.target < 0.0)) & self._plain
        out = self.jac.T @ sp.diags(self.pen * active) @ self.jac
        for first, dim, _, _, hess in self._cones(yf):
            if np.any(hess):
                block = self.jac[first : first + dim]
                out = out + block.T @ sp.csr_matrix(hess) @ block
        return out.tocsr()


def simulate(step_forces, x0: np.ndarray, v0: np.ndarray, masses: np.ndarray, free: np.ndarray, h: float,
             steps: int, external: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Semi-implicit Euler (MuJoCo's ``Euler``: ``v += h f / m``, then ``x += h v``) of a free-floating membrane.

    A small reference integrator, independent of MuJoCo, to test the implicit step.

    Args:
        step_forces: ``(x, v, h) -> (n, 3)`` forces (the membrane's).
        x0: ``(n, 3)`` initial positions.
        v0: ``(n, 3)`` initial velocities.
        masses: ``(n,)`` vertex masses.
        free: free vertex indices (the others stay put).
        h: timestep.
        steps: number of steps.
        external: ``(n, 3)`` constant external forces.

    Returns:
        Final ``(x, v)``.
    """
    x, v = x0.copy(), v0.copy()
    ext = np.zeros_like(x) if external is None else external
    for _ in range(steps):
        f = step_forces(x, v, h) + ext
        v[free] += h * f[free] / masses[free, None]
        x[free] += h * v[free]
    return x, v
