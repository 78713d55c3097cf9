r"""The incremental potential of the native implicit step, its gradient, and conjugate gradients on its Hessian.

:func:`potential` is :math:`\Phi(y)` of :mod:`msmtn_mj.runtime.native.implicit` (kinetic and mass-damping terms,
the spring model's energy, the held constraint rows' penalty), :func:`gradient` its gradient, and :func:`pcg`
the inexact Newton step: conjugate gradients on the current Newton matrix, its products forward differences of
the gradient, preconditioned by a kept factor (:mod:`msmtn_mj.runtime.native.implicit`, "Solve").
"""

from __future__ import annotations

import math

from numba import njit

from msmtn_mj.elastic.forces import SLAVE_ACCEPT_TOL
from msmtn_mj.runtime.native import accumulate as na
from msmtn_mj.runtime.native import constraints as nc
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import linear as nl
from msmtn_mj.runtime.native.layout import HIST, VEC

#: The conjugate gradients' Hessian products are forward differences of the gradient over a move of this fraction
#: of ``max_move`` at the largest coordinate: a relative error of about that size from the curvature, and 1e-16
#: over it from round-off.
FD_MOVE = 1e-6


@njit(**nk.NJIT_OPTIONS)
def place(yf, x, sidx, out):
    """``out (n, 3)``: free vertices from the system vector ``yf``, fixed ones from ``x``."""
    for i in range(x.shape[0]):
        s = sidx[i]
        for c in range(3):
            out[i, c] = yf[s + c] if s >= 0 else x[i, c]


@njit(**nk.NJIT_OPTIONS)
def potential(yf, ypts, xf, xhat, mass, h, alpha, tri, k, bary, st, kind, steps, tol, max_iter, sidx, cons, f, buf,
               hist):  # fmt: skip
    r""":math:`\Phi` at ``yf`` (positions ``ypts``), the spring forces there into ``f``.

    The constraint rows' penalty included (``cons``: ``(crow, ncrow, xf, vel, perm)``,
    :func:`msmtn_mj.runtime.native.constraints.penalty`).
    ``inf`` if not finite or if slaves stayed above :data:`msmtn_mj.elastic.forces.SLAVE_ACCEPT_TOL` (a collapsed or
    inverted triangle).
    """
    f[:] = 0.0
    hist[HIST.evaluations] += 1
    energy, _, failed, worst = na.accumulate(ypts, tri, k, bary, st, kind, steps, tol, max_iter, sidx, f, buf)
    hist[HIST.unconverged_slaves] += failed
    hist[HIST.energy] = energy
    if failed > 0 and not worst <= SLAVE_ACCEPT_TOL:  # as the reference: a state it cannot place slaves in
        return math.inf
    kin = 0.0
    for i in range(yf.shape[0]):
        dy, dx = yf[i] - xhat[i], yf[i] - xf[i]
        kin += mass[i] * (dy * dy / (h * h) + alpha * dx * dx / h)
    phi = 0.5 * kin + energy + nc.penalty(cons[0], cons[1], yf, xf, cons[3], h, f, False)
    return phi if math.isfinite(phi) else math.inf


@njit(**nk.NJIT_OPTIONS)
def gradient(yf, xf, xhat, f, mass, h, alpha, g, cons):
    r"""``g`` := :math:`\nabla\Phi` at ``yf`` (spring forces ``f`` there, rows of ``cons``); ``(|g|, |f|)``."""
    crow, ncrow, _, vel, _ = cons
    fnorm = 0.0
    for i in range(yf.shape[0]):
        g[i] = mass[i] * ((yf[i] - xhat[i]) / (h * h) + alpha * (yf[i] - xf[i]) / h) - f[i]
        fnorm += f[i] * f[i]
    nc.penalty(crow, ncrow, yf, xf, vel, h, g, True)
    gnorm = 0.0
    for i in range(yf.shape[0]):
        gnorm += g[i] * g[i]
    return math.sqrt(gnorm), math.sqrt(fnorm)


@njit(**nk.NJIT_OPTIONS)
def pcg(values, lin, g, target, dy, vecs, work, yf, trial_f, x, sidx, trial, xf, xhat, args, ftrial, buf, hist,
         move, cg_max):  # fmt: skip
    r"""``dy`` := conjugate gradients on :math:`A(y)\,dy = -g`, preconditioned by the kept factor in ``values``.

    The products :math:`A p` are forward differences of :math:`\nabla\Phi` (:data:`FD_MOVE`; one evaluation each,
    positions ``trial_f``/``trial``, forces ``ftrial``), so :math:`A` is the exact Hessian of the current iterate
    whatever the kept factor's tangent was. Stops at a residual ``target``, after ``cg_max`` iterations, at
    negative curvature (Steihaug 1983: the iterate so far, or the preconditioned gradient at the first) or where
    the potential cannot be evaluated. Scratch rows ``cgr, cgz, cgp, cgq`` of ``vecs``.

    Returns:
        ``(slope, iterations, converged)``: the slope ``dy . g`` (``inf`` when the preconditioner is not positive
        on the gradient: the caller then takes the factor's own step), iterations, whether ``target`` was reached.
    """
    r, z, p, q = vecs[VEC.cgr], vecs[VEC.cgz], vecs[VEC.cgp], vecs[VEC.cgq]
    mass, h, alpha, cons = args[0], args[1], args[2], args[-1]
    n = g.shape[0]
    for i in range(n):
        r[i], dy[i] = -g[i], 0.0
    nl.solve(values, lin, r, z, work)
    rz = 0.0
    for i in range(n):
        rz += r[i] * z[i]
        p[i] = z[i]
    if not rz > 0.0:
        return math.inf, 0, False
    iterations, moved, converged = 0, False, False
    for _ in range(cg_max):
        big = 0.0
        for i in range(n):
            big = max(big, abs(p[i]))
        delta = FD_MOVE * move / max(big, 1e-300)
        for i in range(n):
            trial_f[i] = yf[i] + delta * p[i]
        place(trial_f, x, sidx, trial)
        if potential(trial_f, trial, xf, xhat, *args, ftrial, buf, hist) == math.inf:
            break
        gradient(trial_f, xf, xhat, ftrial, mass, h, alpha, q, cons)
        iterations += 1
        pq = 0.0
        for i in range(n):
            q[i] = (q[i] - g[i]) / delta
            pq += p[i] * q[i]
        if not pq > 0.0:  # negative curvature (or NaN)
            break
        a = rz / pq
        rnorm = 0.0
        for i in range(n):
            dy[i] += a * p[i]
            r[i] -= a * q[i]
            rnorm += r[i] * r[i]
        moved = True
        if math.sqrt(rnorm) <= target:
            converged = True
            break
        nl.solve(values, lin, r, z, work)
        rz_new = 0.0
        for i in range(n):
            rz_new += r[i] * z[i]
        if not rz_new > 0.0:
            break
        beta, rz = rz_new / rz, rz_new
        for i in range(n):
            p[i] = z[i] + beta * p[i]
    if not moved:  # the preconditioned gradient: the kept factor's own step
        nl.solve(values, lin, g, dy, work)
        for i in range(n):
            dy[i] = -dy[i]
    slope = 0.0
    for i in range(n):
        slope += dy[i] * g[i]
    return (slope if slope < 0.0 else math.inf), iterations, converged
