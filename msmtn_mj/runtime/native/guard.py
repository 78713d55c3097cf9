"""The native callback's guard: per call and membrane, checks that find a diverging state, and their record.

Called from :func:`msmtn_mj.runtime.native.passive._membranes` without the GIL. The limits are the policy's
(:mod:`msmtn_mj.runtime.policy`, the same the Python guard applies). A membrane's positions are checked once read
(:func:`_positions`: non-finite, or a vertex deformed by more than ``EXPLODED_DIAMETERS`` mesh diameters about the
membrane's own centroid, so that a falling sheet is fine), its triangles against the rest table of
:func:`_guard_table` (collapsed below ``COLLAPSED_AREA_RATIO`` of the rest area, an edge at the model's
``max_edge_stretch`` times its rest length), its forces after they were added (:func:`_nonfinite_force`, undone
with :func:`_restore`). The first offence is recorded by
:func:`_offend` in the context's ``FAIL`` record (:mod:`msmtn_mj.runtime.native.layout`), first wins across threads;
:meth:`msmtn_mj.runtime.native.forces.NativeForces.check` raises it in Python.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numba import carray, njit

from msmtn_mj.runtime import policy
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.intrinsics import _atomic_add, _cas, _ptr_f64, _ptr_i64
from msmtn_mj.runtime.native.layout import CTX, DEAD, FAIL, FAILF, MEM, MEMF, START

#: Offences the callback records, by code: (reason of the :class:`~msmtn_mj.runtime.divergence.DivergenceError`,
#: whether the element is a vertex, what the value says).
REASONS = (
    ("", False, ""),
    ("non-finite position", True, "a coordinate is {value:.4g}"),
    ("exploded position", True, "it is deformed by {value:.4g} mesh diameters about the membrane's centroid (over "
     f"{policy.EXPLODED_DIAMETERS:g})"),
    ("collapsed triangle", False, "its area is {value:.3g} of its rest area"),
    ("stretched triangle", False, "an edge is at {value:.4g} x its rest length (at or over the model's limit, twice "
     "the strain range it is made for)"),
    ("non-finite force", True, "its force is {value:.4g}"),
    ("slave placement failed", False, "{value:.0f} slave(s) could not be placed (the most collapsed triangle)"),
    ("implicit step failed", False, "the step started where its potential cannot be evaluated, slaves cannot be "
     "placed (the most collapsed triangle)"),
    ("implicit step ran away", False, "its elastic energy fell to {value:.4g} J, below zero: MSMTN's energy has no "
     "minimum near this state (a hard, uneven press); halve the timestep or soften the press (the "
     "triangle of smallest area ratio)"),
    ("integrator changed", False, "the model's integrator is now {value:.0f} (mjtIntegrator), not Euler or "
     "implicitfast, which the implicit step needs (RK4 calls it four times per step); set model.opt.integrator "
     "back, or install without implicit"),
)  # fmt: skip
R_NAN_X, R_FAR_X, R_COLLAPSED, R_STRETCHED, R_NAN_F, R_SLAVES, R_IMPLICIT, R_RUNAWAY, R_INTEGRATOR = range(1, 10)
#: Offset (floats) of a slot block's :data:`~msmtn_mj.runtime.native.layout.START` record: after the kernel scratch and
#: the 12 floats of the parent wrench.
START_OFF = nk.BUF_ROWS * nk.CHUNK + 12
#: The policy's limits (:mod:`msmtn_mj.runtime.policy`), under the names this module has exported.
EXPLODE_DIAMETERS = policy.EXPLODED_DIAMETERS
MAX_EDGE_STRETCH = policy.MAX_EDGE_STRETCH
MAX_EDGE_STRETCH_SMALL_STRAIN = policy.MAX_EDGE_STRETCH_SMALL_STRAIN
_STRETCH_SLACK = policy.STRETCH_SLACK


# --- the guard: checks of one membrane per call (see NativeForces.check) ---------------------------------------


@njit(**nk.NJIT_OPTIONS)
def _offend(ctx, block, mem, mi, reason, element, time, value):
    """Record an offence of membrane ``mi`` (row ``mem``): it adds nothing more on this ``mjData``.

    The slot's own record (:data:`~msmtn_mj.runtime.native.layout.DEAD`) keeps it for this ``mjData``; every offence is
    counted; the context's record keeps the first (compare-and-swap: one writer wins, also across the threads of
    ``mujoco.rollout``), with the ``mjData`` and the fingerprint of the state it started from.
    """
    dead = carray(_ptr_f64(block + 8 * mem[MEM.dead]), (DEAD.size,))
    dead[DEAD.reason], dead[DEAD.element], dead[DEAD.time], dead[DEAD.value] = reason, element, time, value
    rec = ctx[CTX.fail]
    _atomic_add(rec + 8 * FAIL.count, 1)
    if _cas(rec + 8 * FAIL.state, 0, 1) == 0:
        words = carray(_ptr_i64(rec), (FAIL.size,))
        floats = carray(_ptr_f64(ctx[CTX.failf]), (FAILF.size,))
        start = carray(_ptr_f64(block + 8 * START_OFF), (START.size,))
        words[FAIL.reason], words[FAIL.membrane], words[FAIL.element] = reason, mi, element
        words[FAIL.data], words[FAIL.reported] = np.int64(start[START.data]), 0
        floats[FAILF.time], floats[FAILF.value] = time, value
        floats[FAILF.start_time], floats[FAILF.start_hash] = start[START.time], start[START.hash]
        _cas(rec + 8 * FAIL.state, 1, 2)


@njit(**nk.NJIT_OPTIONS)
def _start(block, qpos, time, dptr):
    """Write the slot's start record (:data:`~msmtn_mj.runtime.native.layout.START`): time, qpos hash, ``mjData``.

    The hash is :func:`msmtn_mj.runtime.policy.start_hash`'s (the same sums in the same order).
    """
    start = carray(_ptr_f64(block + 8 * START_OFF), (START.size,))
    total = 0.0
    for i in range(qpos.shape[0]):
        total += (i + 1) * qpos[i]
    start[START.time], start[START.hash], start[START.data] = time, total, float(dptr)


@njit(**nk.NJIT_OPTIONS)
def _forget(ctx, dptr):
    """``mjData`` ``dptr`` restarted (a reset): clear the context's record if it is ``dptr``'s and was raised.

    Its membranes act again after the reset (:func:`~msmtn_mj.runtime.native.passive._cold`), so a later ``check()``
    must pass; a record not raised yet stays for ``check()`` to raise.
    """
    rec = ctx[CTX.fail]
    words = carray(_ptr_i64(rec), (FAIL.size,))
    if words[FAIL.state] != 2 or words[FAIL.data] != dptr or words[FAIL.reported] == 0:
        return
    if _cas(rec + 8 * FAIL.state, 2, 1) == 2:
        words[FAIL.reason] = words[FAIL.membrane] = words[FAIL.element] = 0
        words[FAIL.data] = words[FAIL.reported] = 0
        _cas(rec + 8 * FAIL.state, 1, 0)


@njit(**nk.NJIT_OPTIONS)
def _positions(qpos, base, qadr, x, rest, memf, check):
    """``x (n, 3)`` := ``base + qpos``; with ``check``, the number of bad vertices (``0`` without).

    Bad: a coordinate not finite, or the vertex deformed by more than ``memf[MEMF.bound]`` (:func:`_deformation2`
    against ``rest (n, 3)``; NaN fails the comparison).
    """
    n = x.shape[0]
    for v in range(n):
        q = qadr[v]
        for c in range(3):
            x[v, c] = base[v, c] + (qpos[q + c] if q >= 0 else 0.0)
    if not check:
        return 0
    bound2 = memf[MEMF.bound] * memf[MEMF.bound]
    shift = _centroid_shift(x, memf)
    bad = 0
    for v in range(n):
        bad += 0 if _deformation2(x, rest, shift, v) <= bound2 else 1
    return bad


@njit(**nk.NJIT_OPTIONS)
def _centroid_shift(x, memf):
    """``(3,)`` the centroid of ``x (n, 3)`` less the rest centroid: the membrane's rigid drift."""
    n = x.shape[0]
    shift = np.zeros(3)
    for v in range(n):
        for c in range(3):
            shift[c] += x[v, c]
    for c in range(3):
        shift[c] = shift[c] / max(n, 1) - memf[MEMF.centroid + c]
    return shift


@njit(**nk.NJIT_OPTIONS)
def _deformation2(x, rest, shift, v):
    """Squared deformation of vertex ``v``: ``|(x_v - centroid) - (X_v - rest centroid)|^2``."""
    total = 0.0
    for c in range(3):
        d = x[v, c] - shift[c] - rest[v, c]
        total += d * d
    return total


@njit(**nk.NJIT_OPTIONS)
def _bad_vertex(x, rest, memf):
    """``(reason, vertex, value)`` of the first non-finite coordinate, else of the most deformed one (diameters)."""
    for v in range(x.shape[0]):
        for c in range(3):
            if not math.isfinite(x[v, c]):
                return R_NAN_X, v, x[v, c]
    shift = _centroid_shift(x, memf)
    far, at = 0.0, -1
    for v in range(x.shape[0]):
        d = _deformation2(x, rest, shift, v)
        if d > far:
            far, at = d, v
    return R_FAR_X, at, math.sqrt(far) * EXPLODE_DIAMETERS / memf[MEMF.bound]


@njit(**nk.NJIT_OPTIONS)
def _triangle_ratios(x, tri, guard, t):
    """Squared area ratio and largest squared edge stretch of triangle ``t`` (``guard`` its rest table)."""
    a, b, c = tri[0, t], tri[1, t], tri[2, t]
    e0, e1, e2 = x[b] - x[a], x[c] - x[b], x[a] - x[c]
    nx = e0[1] * e2[2] - e0[2] * e2[1]
    ny = e0[2] * e2[0] - e0[0] * e2[2]
    nz = e0[0] * e2[1] - e0[1] * e2[0]
    area2 = (nx * nx + ny * ny + nz * nz) / guard[3, t]
    s0 = (e0[0] * e0[0] + e0[1] * e0[1] + e0[2] * e0[2]) / guard[0, t]
    s1 = (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]) / guard[1, t]
    s2 = (e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2]) / guard[2, t]
    return area2, max(s0, s1, s2)


@njit(**nk.NJIT_OPTIONS)
def _bad_triangles(x, tri, guard, lim_area2, lim_stretch2):
    """Number of collapsed or stretched triangles (finite ``x``): a branch-free pass over the corners."""
    bad = 0
    for t in range(tri.shape[1]):
        a, b, c = tri[0, t], tri[1, t], tri[2, t]
        ax, ay, az = x[a, 0], x[a, 1], x[a, 2]
        ux, uy, uz = x[b, 0] - ax, x[b, 1] - ay, x[b, 2] - az
        wx, wy, wz = x[c, 0] - ax, x[c, 1] - ay, x[c, 2] - az
        vx, vy, vz = wx - ux, wy - uy, wz - uz
        nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        bad += (nx * nx + ny * ny + nz * nz) < lim_area2 * guard[3, t]
        bad += (ux * ux + uy * uy + uz * uz) >= lim_stretch2 * guard[0, t]
        bad += (vx * vx + vy * vy + vz * vz) >= lim_stretch2 * guard[1, t]
        bad += (wx * wx + wy * wy + wz * wz) >= lim_stretch2 * guard[2, t]
    return bad


@njit(**nk.NJIT_OPTIONS)
def _bad_triangle(x, tri, guard, lim_area2):
    """``(reason, triangle, value)`` of the most collapsed triangle if one is collapsed, else the most stretched."""
    small, at_small, big, at_big = math.inf, 0, 0.0, 0
    for t in range(tri.shape[1]):
        area2, stretch2 = _triangle_ratios(x, tri, guard, t)
        if area2 < small:
            small, at_small = area2, t
        if stretch2 > big:
            big, at_big = stretch2, t
    if small < lim_area2:
        return R_COLLAPSED, at_small, math.sqrt(small)
    return R_STRETCHED, at_big, math.sqrt(big)


@njit(**nk.NJIT_OPTIONS)
def _worst_triangle(x, tri, guard):
    """The triangle with the smallest area ratio (where slaves fail to be placed)."""
    worst, at = math.inf, 0
    for t in range(tri.shape[1]):
        area2, _ = _triangle_ratios(x, tri, guard, t)
        if area2 < worst:
            worst, at = area2, t
    return at


@njit(**nk.NJIT_OPTIONS)
def _save(qfrc, target, save):
    """``save (n, 3)`` := ``qfrc_passive`` at the membrane's dofs."""
    for i in range(target.shape[0]):
        q = target[i]
        if q >= 0:
            for c in range(3):
                save[i, c] = qfrc[q + c]


@njit(**nk.NJIT_OPTIONS)
def _restore(qfrc, target, save):
    """Undo what the membrane added: ``qfrc_passive`` at its dofs := ``save``."""
    for i in range(target.shape[0]):
        q = target[i]
        if q >= 0:
            for c in range(3):
                qfrc[q + c] = save[i, c]


@njit(**nk.NJIT_OPTIONS)
def _nonfinite_force(qfrc, target):
    """First vertex whose ``qfrc_passive`` entries are not finite (``-1``: none) and the value."""
    for i in range(target.shape[0]):
        q = target[i]
        if q >= 0:
            for c in range(3):
                if not math.isfinite(qfrc[q + c]):
                    return i, qfrc[q + c]
    return -1, 0.0


def _guard_table(model: mujoco.MjModel, b) -> tuple[np.ndarray, np.ndarray]:
    """Rest positions ``(n, 3)`` of a binding (membrane frame) and its guard's rest table ``(4, m)``.

    The table's rows: squared lengths of the edges (corner 0 to 1, 1 to 2, 2 to 0), squared twice-area; floored
    at the smallest positive float so that a degenerate rest triangle cannot divide by zero.
    """
    rest = b.base.copy()
    free = b.qadr >= 0
    rest[free] += model.qpos0[b.qadr[free, None] + np.arange(3)]
    corners = rest[b.triangles]  # (3, m, 3)
    e0, e1, e2 = corners[1] - corners[0], corners[2] - corners[1], corners[0] - corners[2]
    rows = [np.einsum("ij,ij->i", e, e) for e in (e0, e1, e2)]
    normal = np.cross(e0, e2)
    rows.append(np.einsum("ij,ij->i", normal, normal))
    table = np.maximum(np.array(rows).reshape(4, -1), np.finfo(float).tiny)
    return rest, np.ascontiguousarray(table)
