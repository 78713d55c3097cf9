"""A native MuJoCo passive callback (numba ``cfunc``) that adds membrane forces without Python per step.

The callback reads the vertex positions from ``qpos`` (``x = base + qpos`` at the three slide joints of a
free vertex, ``base`` its rest position minus ``qpos0``; fixed vertices stay at rest) in the membrane frame,
runs :func:`msmtn_mj.native.kernels.accumulate` and adds the forces straight into ``qfrc_passive`` at the
vertex dofs. That needs each vertex's slide joints to lie along the membrane frame's axes, which
:func:`binding_from_membrane` checks; their generalized forces are then the membrane-frame force
components, and ``qvel`` at them is the vertex velocity relative to the membrane frame. The forces of the
spring models are internal (zero net force and torque for any slave coordinates), so the parent body that
holds the membrane receives no wrench from them: dropping the fixed vertices' forces is exact.

**Loads and damping**, the other terms of :func:`msmtn_mj.scene.callback.membrane_step`: the follower pressure and
the Kelvin–Voigt strain damping (:func:`msmtn_mj.native.kernels.add_loads`) and the explicit
mass-proportional damping ``-alpha m_i qvel`` of a membrane with a flex. The damping forces are internal
too; the pressure's are not: when the parent body moves, their sum and torque (fixed vertices included) go
to it through MuJoCo's ``mj_applyFT``, as the Python callback does. The pressure lives in a float64 array
the callback reads on every call (:meth:`NativeForces.set_pressure`, or the handle's ``pressure`` setter,
see :data:`PRESSURE_CELLS`). ``"mujoco-flex"`` membranes get these terms only (kind ``KIND_NONE``).

**Offsets.** The pointer fields of ``mjData`` move between MuJoCo versions. :mod:`msmtn_mj.native.abi` lays
out ``mjData``/``mjModel`` from the declarations that ``mujoco.introspect`` ships (generated from MuJoCo's
headers) and checks ``qpos``, ``qfrc_passive``, ``time`` (and ``m.opt.timestep``) against ``d.qpos.ctypes.data``,
probe values and friends on two quiet probe models; a scan of the structs' words is only the checked fallback.

**Implicit membranes** (:mod:`msmtn_mj.native.implicit`) keep their history, factor and scratch in the same
slots; the integrator is checked when the context is installed.

**Threads.** Warm starts and scratch live in per-``mjData`` slots: a table of ``max_data`` keys (the
``mjData*``) claimed with an atomic compare-and-swap, each slot's block allocated once with ``calloc``
and freed when the context exits. Threads on different MjData (``mujoco.rollout``) never share a slot; one
MjData is stepped by one thread at a time, as MuJoCo requires anyway. A slot restarts cold (rest
barycentric coordinates, solved to ``tol``) when it is new or ``d.time`` went backwards (a reset, or the
next rollout on that thread), so results do not depend on which thread ran what before: rollout equals
sequential stepping bit for bit. With all slots taken, a call runs cold on a temporary block; otherwise
the callback allocates nothing. Slots are not released while the context is installed (a freed MjData's
address may be reused by a new one: it then starts from a stale warm start, which the residual check
catches).

**Guard.** On every call the callback checks each membrane, for a few nanoseconds per triangle
(``benchmarks/native_speed.py --checks``): coordinates non-finite or beyond :data:`EXPLODE_DIAMETERS` mesh
diameters of the rest centroid, triangles collapsed below
:data:`msmtn_mj.dynamics.divergence.COLLAPSED_AREA_RATIO` of their rest area or with an edge at :data:`MAX_EDGE_STRETCH`
times its rest length, non-finite forces, slaves that cannot be placed, and implicit steps that start where their
potential cannot be evaluated (the ``infeasible_starts`` counter of :mod:`msmtn_mj.native.implicit`; an implicit
step that runs away shows in the next call's positions). The first offence is written into the context's record
(compare-and-swap, first wins across threads, :data:`REASONS`); the membrane then adds nothing on that
``mjData`` (a non-finite or failed call's additions are undone) until it restarts cold.
:meth:`NativeForces.check` raises the record as a :class:`~msmtn_mj.dynamics.divergence.DivergenceError` in the calling
thread, also after ``mujoco.rollout``; leaving the context does too. While a context is entered, MuJoCo's
automatic reset is disabled on its model (``mjDSBL_AUTORESET``), so that a blow-up leaves non-finite positions
for the guard instead of a silent reset to ``qpos0``.

**One cfunc.** The process has one native callback (:func:`make_callback`, cached on disk). It reads a
registry of installed contexts through a linker symbol, so installing needs no compilation and contexts
(for several models, or several membrane sets) nest: each adds its membranes when MuJoCo calls it with its
model. A previously installed native callback (a ctypes function pointer) is chained: called first, and
reinstalled when the last context leaves. A Python callback cannot be called from a thread without the
GIL, so installing over one is refused (the reverse works: :mod:`msmtn_mj.scene.callback` chains a native one).
Contexts are entered and left from one thread while no step runs, in any order (each takes only its own
membranes out); the same membranes cannot be entered twice at once.
"""

from __future__ import annotations

import ctypes
import functools
import math
import time

import llvmlite.binding as llb
import mujoco
import numpy as np
from llvmlite import ir
from numba import carray, cfunc, njit, types
from numba.extending import intrinsic

from msmtn_mj.dynamics.divergence import COLLAPSED_AREA_RATIO, DivergenceError
from msmtn_mj.dynamics.implicit import kelvin_voigt_refusal, refuse_unsupported
from msmtn_mj.elastic.forces import SLAVE_ACCEPT_TOL
from msmtn_mj.native import implicit as ni
from msmtn_mj.native import kernels as nk
from msmtn_mj.native.abi import _libc_calloc, free_blocks, mjdata_offsets, mjmodel_timestep_offset, mujoco_function

# Registry of installed contexts (int64 words): count, previous callback, context addresses.
REG_N, REG_PREV, REG_CTX, REG_SIZE = 0, 1, 2, 66
#: Linker symbol holding the registry's address.
SYMBOL = "msmtn_mj_native_registry"
_REGISTRY = np.zeros(REG_SIZE, dtype=np.int64)
_CELL = np.array([_REGISTRY.ctypes.data], dtype=np.int64)
_STATE: dict = {"previous": None, "contexts": []}  # the Python objects behind the registry
# A context (int64 words): model, mjData offsets, sizes, membrane table, slot table, options.
CTX_MODEL, CTX_QPOS, CTX_QFRC, CTX_TIME, CTX_NQ, CTX_NV, CTX_NMEM, CTX_MEMS = range(8)
CTX_NSLOT, CTX_KEYS, CTX_SLOTMEM, CTX_SLOTTIME, CTX_CALLOC, CTX_STATS, CTX_BLOCK, CTX_STEPS = range(8, 16)
CTX_MAXITER, CTX_ENABLED, CTX_FLOATS, CTX_QVEL, CTX_XPOS, CTX_XMAT, CTX_APPLYFT = 16, 17, 18, 19, 20, 21, 22
CTX_PRESSURE, CTX_MEMF, CTX_TIMESTEP = 23, 24, 25
# ... and the guard: whether to check (0: off), the offence record (FAIL_*, int64) and its floats (FAILF_*).
CTX_CHECKS, CTX_FAIL, CTX_FAILF, CTX_SIZE = 26, 27, 28, 29
# Its floats: tol, then the (3, 3) slave barycentric coordinates, then the guard's limits: squared collapsed area
# ratio, squared edge stretch, slave residual accepted.
CTXF_TOL, CTXF_BARY, CTXF_AREA2, CTXF_STRETCH2, CTXF_ACCEPT, CTXF_SIZE = 0, 1, 10, 11, 12, 13
# One row per membrane: arrays (addresses) and sizes; offsets (in floats) of its x and warm starts in a block.
MEM_TRI, MEM_M, MEM_K, MEM_ROWS, MEM_KIND, MEM_N, MEM_BASE, MEM_QADR, MEM_TARGET, MEM_XOFF = range(10)
MEM_STOFF, MEM_STLEN = 10, 11
# ... and the loads: per-vertex explicit damping alpha m_i (address, 0: none), Kelvin–Voigt constants, the body
# that takes the pressure's wrench (-1: none), offset of the velocities in a block.
MEM_DAMP, MEM_KV, MEM_PARENT, MEM_VOFF = 12, 13, 14, 15
# ... and the implicit step: the address of its row (IMP_*; 0: explicit) and the offset of its slot state.
MEM_IMPL, MEM_IOFF = 16, 17
# ... and the guard: address of its rest table ((4, m) float: squared edge lengths, squared twice-areas), offsets
# in a block of its saved qfrc_passive entries (3 n) and of its "offended" flag (one float).
MEM_GUARD, MEM_SAVE, MEM_DEAD, MEM_FIELDS = 18, 19, 20, 21
# An implicit membrane's row (int64 words): addresses of its arrays (implicit.step), system size,
# envelope size; its slot state is hist, opts, vecs, pts, values (in that order).
IMP_MASS, IMP_SIDX, IMP_FIRST, IMP_ROWPTR, IMP_PERM, IMP_POS, IMP_DIAG, IMP_OPTS, IMP_KV, IMP_DMAT = range(10)
IMP_N, IMP_SIZE, IMP_FIELDS = 10, 11, 12
# Floats per membrane: beta, D (row-major), parent origin in the membrane frame, membrane axes in the parent frame.
MEMF_BETA, MEMF_D, MEMF_CENTER, MEMF_ROT = 0, 1, 10, 13
# ... and the guard: centroid of the rest positions and the largest distance of a coordinate from it.
MEMF_CENTROID, MEMF_BOUND, MEMF_FIELDS = 22, 25, 26
# A block starts with the kernel scratch, then AUX_SIZE floats: membrane-frame wrench (6), world force, torque.
AUX_OFF, AUX_SIZE = nk.BUF_ROWS * nk.CHUNK, 12
#: Statistics counters: calls on the model, triangles re-solved, slaves left unconverged, cold starts,
#: calls without a free slot.
STATS = ("calls", "repaired", "failed", "cold_starts", "no_slot")
#: The offence record (int64 words): state (0 none, 1 being written, 2 written), reason (index in
#: :data:`REASONS`), membrane index, element (triangle, or vertex for the vertex reasons), offences seen.
FAIL_STATE, FAIL_REASON, FAIL_MEMBRANE, FAIL_ELEMENT, FAIL_COUNT, FAIL_SIZE = range(6)
#: ... and its floats: ``d.time`` and a value (see :data:`REASONS`).
FAILF_TIME, FAILF_VALUE, FAILF_SIZE = 0, 1, 2
#: Offences the callback records, by code: (reason of the :class:`~msmtn_mj.dynamics.divergence.DivergenceError`,
#: whether the element is a vertex, what the value says).
REASONS = (
    ("", False, ""),
    ("non-finite position", True, "a coordinate is {value:.4g}"),
    ("exploded position", True, "{value:.4g} mesh diameters from the rest centroid"),
    ("collapsed triangle", False, "its area is {value:.3g} of its rest area"),
    ("stretched triangle", False, "an edge is at {value:.4g} x its rest length"),
    ("non-finite force", True, "its force is {value:.4g}"),
    ("slave placement failed", False, "{value:.0f} slave(s) could not be placed (the most collapsed triangle)"),
    ("implicit step failed", False, "the step started where its potential cannot be evaluated, slaves cannot be "
     "placed (the most collapsed triangle)"),
    ("implicit step ran away", False, "its elastic energy fell to {value:.4g} J, below zero: MSMTN's energy has no "
     "minimum near this state (a hard, uneven press); halve the timestep or soften the press (the "
     "triangle of smallest area ratio)"),
)  # fmt: skip
R_NAN_X, R_FAR_X, R_COLLAPSED, R_STRETCHED, R_NAN_F, R_SLAVES, R_IMPLICIT, R_RUNAWAY = range(1, 9)
#: A coordinate farther than this many mesh diameters from the rest centroid is an explosion.
EXPLODE_DIAMETERS = 1e3
#: An edge at this many times its rest length (100 % strain) or more: far outside what the spring models are
#: identified for (at rest) and than a working membrane reaches under contact or pressure.
MAX_EDGE_STRETCH = 2.0
#: Relative slack on that limit, so that an edge doubled exactly counts whatever its rounding.
_STRETCH_SLACK = 1e-9


@intrinsic
def _ptr_f64(typingctx, addr):
    """``int64`` address -> ``float64*``."""
    sig = types.CPointer(types.float64)(types.int64)
    return sig, lambda context, builder, s, args: builder.inttoptr(args[0], context.get_value_type(s.return_type))


@intrinsic
def _ptr_i64(typingctx, addr):
    """``int64`` address -> ``int64*``."""
    sig = types.CPointer(types.int64)(types.int64)
    return sig, lambda context, builder, s, args: builder.inttoptr(args[0], context.get_value_type(s.return_type))


@intrinsic
def _ptr_i32(typingctx, addr):
    """``int64`` address -> ``int32*``."""
    sig = types.CPointer(types.int32)(types.int64)
    return sig, lambda context, builder, s, args: builder.inttoptr(args[0], context.get_value_type(s.return_type))


@intrinsic
def _address(typingctx, ptr):
    """``void*`` -> ``int64``."""
    sig = types.int64(types.voidptr)
    return sig, lambda context, builder, s, args: builder.ptrtoint(args[0], ir.IntType(64))


@intrinsic
def _call_passive(typingctx, fn, m, d):
    """Call the ``void (*)(const mjModel*, mjData*)`` at address ``fn``."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, s, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _call_apply_ft(typingctx, fn, m, d, force, torque, point, body, qfrc):
    """Call ``mj_applyFT(m, d, force, torque, point, body, qfrc_target)`` at address ``fn`` (all addresses)."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64, types.int64, types.int64,
                     types.int64)  # fmt: skip

    def codegen(context, builder, s, args):
        vp, dp, i32 = ir.IntType(8).as_pointer(), ir.DoubleType().as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp, dp, dp, dp, i32, dp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        ptr = [builder.inttoptr(a, t) for a, t in zip(args[1:6], (vp, vp, dp, dp, dp))]
        builder.call(f, ptr + [builder.trunc(args[6], i32), builder.inttoptr(args[7], dp)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _calloc(typingctx, fn, count, size):
    """Call the C ``calloc`` at address ``fn``; returns the block's address (0 on failure)."""
    sig = types.int64(types.int64, types.int64, types.int64)

    def codegen(context, builder, s, args):
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.IntType(8).as_pointer(), [i64, i64])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.ptrtoint(builder.call(f, [args[1], args[2]]), i64)

    return sig, codegen


@intrinsic
def _cas(typingctx, addr, expected, value):
    """Atomic compare-and-swap of the ``int64`` at ``addr``; returns the previous value."""
    sig = types.int64(types.int64, types.int64, types.int64)

    def codegen(context, builder, s, args):
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        pair = builder.cmpxchg(ptr, args[1], args[2], "seq_cst", "seq_cst")
        return builder.extract_value(pair, 0)

    return sig, codegen


@intrinsic
def _atomic_add(typingctx, addr, value):
    """Atomic ``+=`` on the ``int64`` at ``addr``."""
    sig = types.void(types.int64, types.int64)

    def codegen(context, builder, s, args):
        builder.atomic_rmw("add", builder.inttoptr(args[0], ir.IntType(64).as_pointer()), args[1], "monotonic")
        return context.get_dummy_value()

    return sig, codegen


@njit(**nk.NJIT_OPTIONS)
def _word(addr):
    return carray(_ptr_i64(addr), (1,))[0]


@njit(**nk.NJIT_OPTIONS)
def _claim_slot(ctx, dptr):
    """Slot of ``mjData`` ``dptr`` and whether it was just claimed; ``-1`` when the table is full."""
    keys = ctx[CTX_KEYS]
    for s in range(ctx[CTX_NSLOT]):
        key = _word(keys + 8 * s)
        if key == dptr:
            return s, False
        if key == 0:
            old = _cas(keys + 8 * s, 0, dptr)
            if old == 0:
                return s, True
            if old == dptr:  # cannot happen: one mjData is used by one thread at a time
                return s, False
    return -1, False


@njit(**nk.NJIT_OPTIONS)
def _cold(ctx, ctxf, block):
    """Rest barycentric warm starts in every membrane's part of ``block``."""
    mems = carray(_ptr_i64(ctx[CTX_MEMS]), (ctx[CTX_NMEM], MEM_FIELDS))
    bary = carray(_ptr_f64(ctx[CTX_FLOATS] + 8 * CTXF_BARY), (3, 3))
    for mi in range(ctx[CTX_NMEM]):
        if mems[mi, MEM_KIND] == nk.KIND_EXACT:
            nk.cold_start(carray(_ptr_f64(block + 8 * mems[mi, MEM_STOFF]), (mems[mi, MEM_STLEN],)), bary)
        if mems[mi, MEM_IMPL] != 0:  # no history, no factor, no output (the counters stay)
            hist = carray(_ptr_f64(block + 8 * mems[mi, MEM_IOFF]), (ni.HIST_SIZE,))
            hist[ni.H_HAVE] = hist[ni.H_DT] = hist[ni.H_TIME] = hist[ni.H_OUT] = 0.0
        carray(_ptr_f64(block + 8 * mems[mi, MEM_DEAD]), (1,))[0] = 0.0  # a new start may run again


# --- the guard: checks of one membrane per call (see NativeForces.check) ---------------------------------------


@njit(**nk.NJIT_OPTIONS)
def _offend(ctx, block, mem, mi, reason, element, time, value):
    """Record an offence of membrane ``mi`` (row ``mem``): it adds nothing more on this ``mjData``.

    Every offence is counted; the context's record keeps the first (compare-and-swap: one writer wins, also
    across the threads of ``mujoco.rollout``).
    """
    carray(_ptr_f64(block + 8 * mem[MEM_DEAD]), (1,))[0] = 1.0
    rec = ctx[CTX_FAIL]
    _atomic_add(rec + 8 * FAIL_COUNT, 1)
    if _cas(rec + 8 * FAIL_STATE, 0, 1) == 0:
        words = carray(_ptr_i64(rec), (FAIL_SIZE,))
        floats = carray(_ptr_f64(ctx[CTX_FAILF]), (FAILF_SIZE,))
        words[FAIL_REASON], words[FAIL_MEMBRANE], words[FAIL_ELEMENT] = reason, mi, element
        floats[FAILF_TIME], floats[FAILF_VALUE] = time, value
        _cas(rec + 8 * FAIL_STATE, 1, 2)


@njit(**nk.NJIT_OPTIONS)
def _positions(qpos, base, qadr, x, memf, check):
    """``x (n, 3)`` := ``base + qpos``; with ``check``, the number of bad coordinates (``0`` without).

    Bad: not finite, or farther than ``memf[MEMF_BOUND]`` from the rest centroid (NaN fails the comparison).
    """
    bound = memf[MEMF_BOUND]
    bad = 0
    for v in range(x.shape[0]):
        q = qadr[v]
        for c in range(3):
            xc = base[v, c] + (qpos[q + c] if q >= 0 else 0.0)
            x[v, c] = xc
            if check:
                bad += 0 if abs(xc - memf[MEMF_CENTROID + c]) <= bound else 1
    return bad


@njit(**nk.NJIT_OPTIONS)
def _bad_vertex(x, memf):
    """``(reason, vertex, value)`` of the first non-finite coordinate, else of the farthest one."""
    far, at = 0.0, -1
    for v in range(x.shape[0]):
        for c in range(3):
            d = abs(x[v, c] - memf[MEMF_CENTROID + c])
            if not math.isfinite(d):
                return R_NAN_X, v, x[v, c]
            if d > far:
                far, at = d, v
    return R_FAR_X, at, far * EXPLODE_DIAMETERS / memf[MEMF_BOUND]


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


@njit(**nk.NJIT_OPTIONS)
def _parent_wrench(ctx, memf, mptr, dptr, parent, aux_addr):
    """Apply the membrane-frame wrench at ``aux_addr`` (about the parent origin) to body ``parent``."""
    aux = carray(_ptr_f64(aux_addr), (AUX_SIZE,))
    xmat = carray(_ptr_f64(_word(dptr + ctx[CTX_XMAT]) + 72 * parent), (9,))
    for r in range(3):  # world = R_parent R_membrane (membrane frame)
        fr, tr = 0.0, 0.0
        for c in range(3):
            rc = xmat[3 * r] * memf[MEMF_ROT + c] + xmat[3 * r + 1] * memf[MEMF_ROT + 3 + c]
            rc += xmat[3 * r + 2] * memf[MEMF_ROT + 6 + c]
            fr += rc * aux[c]
            tr += rc * aux[3 + c]
        aux[6 + r], aux[9 + r] = fr, tr
    point = _word(dptr + ctx[CTX_XPOS]) + 24 * parent
    _call_apply_ft(ctx[CTX_APPLYFT], mptr, dptr, aux_addr + 48, aux_addr + 72, point, parent,
                   _word(dptr + ctx[CTX_QFRC]))  # fmt: skip


@njit(**nk.NJIT_OPTIONS)
def _gather_velocities(qvel, target, v):
    """``v (n, 3)`` := the vertex velocities from ``qvel`` at ``target`` (zero at fixed vertices, ``< 0``)."""
    for i in range(v.shape[0]):
        q = target[i]
        for c in range(3):
            v[i, c] = qvel[q + c] if q >= 0 else 0.0


@njit(**nk.NJIT_OPTIONS)
def _loads(ctx, mem, memf, pressure, mptr, dptr, x, v, block):
    """Pressure, Kelvin–Voigt and explicit mass damping of one membrane (``mem`` its row, ``memf`` floats)."""
    qvel = carray(_ptr_f64(_word(dptr + ctx[CTX_QVEL])), (ctx[CTX_NV],))
    qfrc = carray(_ptr_f64(_word(dptr + ctx[CTX_QFRC])), (ctx[CTX_NV],))
    n, m = mem[MEM_N], mem[MEM_M]
    target = carray(_ptr_i32(mem[MEM_TARGET]), (n,))
    beta = memf[MEMF_BETA]
    if pressure != 0.0 or beta > 0.0:
        if beta > 0.0:
            _gather_velocities(qvel, target, v)
        aux = carray(_ptr_f64(block + 8 * AUX_OFF), (AUX_SIZE,))
        aux[:6] = 0.0
        tri = carray(_ptr_i32(mem[MEM_TRI]), (3, m))
        kv = carray(_ptr_f64(mem[MEM_KV]), (nk.KV_ROWS, m))
        dmat, center = memf[MEMF_D : MEMF_D + 9], memf[MEMF_CENTER : MEMF_CENTER + 3]
        nk.add_loads(x, v, tri, kv, dmat, beta, pressure, center, target, qfrc, aux[:6])
        if pressure != 0.0 and mem[MEM_PARENT] >= 0:
            _parent_wrench(ctx, memf, mptr, dptr, mem[MEM_PARENT], block + 8 * AUX_OFF)
    if mem[MEM_DAMP] != 0:  # joint damping, explicit: between vertex and parent, no wrench
        damp = carray(_ptr_f64(mem[MEM_DAMP]), (n,))
        for i in range(n):
            q = target[i]
            if q >= 0:
                for c in range(3):
                    qfrc[q + c] -= damp[i] * qvel[q + c]


@njit(**nk.NJIT_OPTIONS)
def _implicit(ctx, ctxf, mem, mptr, dptr, x, v, tri, k, bary, st, block):
    """Add one membrane's backward-Euler effective forces (:func:`msmtn_mj.native.implicit.step`).

    A second call at the same ``d.time`` and state (``mj_forward`` before ``mj_step``) adds the same forces
    again and leaves the history alone. The history goes on only at the next step's time (``d.time`` plus
    the timestep, as ``mj_step`` adds it); any other time, or another state at the same time (a reset to new
    positions, the next initial state of a rollout), restarts it.
    """
    qvel = carray(_ptr_f64(_word(dptr + ctx[CTX_QVEL])), (ctx[CTX_NV],))
    qfrc = carray(_ptr_f64(_word(dptr + ctx[CTX_QFRC])), (ctx[CTX_NV],))
    imp = carray(_ptr_i64(mem[MEM_IMPL]), (IMP_FIELDS,))
    n, m, nsys, size = mem[MEM_N], mem[MEM_M], imp[IMP_N], imp[IMP_SIZE]
    target = carray(_ptr_i32(mem[MEM_TARGET]), (n,))
    sidx = carray(_ptr_i32(imp[IMP_SIDX]), (n,))
    off = block + 8 * mem[MEM_IOFF]
    hist = carray(_ptr_f64(off), (ni.HIST_SIZE,))
    opts = carray(_ptr_f64(off + 8 * ni.HIST_SIZE), (ni.OPT_SIZE,))
    vecs_at = off + 8 * (ni.HIST_SIZE + ni.OPT_SIZE)
    vecs = carray(_ptr_f64(vecs_at), (ni.VEC_ROWS, nsys))
    pts = carray(_ptr_f64(vecs_at + 8 * ni.VEC_ROWS * nsys), (2, n, 3))
    values = carray(_ptr_f64(vecs_at + 8 * (ni.VEC_ROWS * nsys + 6 * n)), (size,))
    time = carray(_ptr_f64(dptr + ctx[CTX_TIME]), (1,))[0]
    h = carray(_ptr_f64(mptr + ctx[CTX_TIMESTEP]), (1,))[0]
    if not h > 0.0:  # MuJoCo refuses such a model too; add nothing rather than divide by zero
        return
    _gather_velocities(qvel, target, v)
    same = hist[ni.H_OUT] != 0.0 and time == hist[ni.H_TIME]
    for i in range(n):
        s = sidx[i]
        for c in range(3):
            if same and s >= 0 and (vecs[ni.V_X, s + c] != x[i, c] or vecs[ni.V_VEL, s + c] != v[i, c]):
                same = False
    if not same:
        if hist[ni.H_OUT] != 0.0 and time != hist[ni.H_TIME] + h:  # not the next step (mj_step adds h exactly):
            hist[ni.H_HAVE] = hist[ni.H_DT] = 0.0  # a reset, a jump in time, another state at the same time
        template = carray(_ptr_f64(imp[IMP_OPTS]), (ni.OPT_SIZE,))
        for j in range(ni.OPT_SIZE):
            opts[j] = template[j]
        opts[ni.O_DT] = h
        ni.step(
            x, v, tri, k, bary, st, mem[MEM_KIND], ctx[CTX_STEPS], ctxf[CTXF_TOL], ctx[CTX_MAXITER],
            carray(_ptr_f64(imp[IMP_KV]), (nk.KV_ROWS, m)), carray(_ptr_f64(imp[IMP_DMAT]), (9,)),
            carray(_ptr_f64(imp[IMP_MASS]), (nsys,)), sidx, carray(_ptr_i64(imp[IMP_FIRST]), (nsys,)),
            carray(_ptr_i64(imp[IMP_ROWPTR]), (nsys + 1,)), carray(_ptr_i64(imp[IMP_PERM]), (nsys,)),
            carray(_ptr_i64(imp[IMP_POS]), (m, 9, 9)), carray(_ptr_i64(imp[IMP_DIAG]), (nsys,)), values, vecs, pts,
            carray(_ptr_f64(block), (nk.BUF_ROWS * nk.CHUNK,)), hist, opts,
        )  # fmt: skip
        hist[ni.H_TIME], hist[ni.H_OUT] = time, 1.0
    for i in range(n):
        q, s = target[i], sidx[i]
        if q >= 0:
            for c in range(3):
                qfrc[q + c] += vecs[ni.V_FEFF, s + c]


@njit(**nk.NJIT_OPTIONS)
def _membranes(ctx, ctxf, mptr, dptr, block, time):
    """Add every membrane's forces for ``mjData`` ``dptr`` using the slot ``block``.

    With the checks on (``ctx[CTX_CHECKS]``), a membrane whose positions are not finite or exploding, or whose
    triangles are collapsed or stretched, adds nothing; one whose forces turn out non-finite, whose slaves
    cannot be placed or whose implicit step cannot be evaluated has what it added undone. Either records an
    offence (:func:`_offend`); from then on the membrane adds nothing on this ``mjData`` until a cold start.
    """
    qpos = carray(_ptr_f64(_word(dptr + ctx[CTX_QPOS])), (ctx[CTX_NQ],))
    qfrc = carray(_ptr_f64(_word(dptr + ctx[CTX_QFRC])), (ctx[CTX_NV],))
    mems = carray(_ptr_i64(ctx[CTX_MEMS]), (ctx[CTX_NMEM], MEM_FIELDS))
    memf = carray(_ptr_f64(ctx[CTX_MEMF]), (ctx[CTX_NMEM], MEMF_FIELDS))
    pressure = carray(_ptr_f64(ctx[CTX_PRESSURE]), (ctx[CTX_NMEM],))
    bary = carray(_ptr_f64(ctx[CTX_FLOATS] + 8 * CTXF_BARY), (3, 3))
    buf = carray(_ptr_f64(block), (nk.BUF_ROWS * nk.CHUNK,))
    checks = ctx[CTX_CHECKS] != 0
    lim_area2, lim_stretch2 = ctxf[CTXF_AREA2], ctxf[CTXF_STRETCH2]
    repaired = 0
    failed = 0
    for mi in range(ctx[CTX_NMEM]):
        row = mems[mi]
        if checks and carray(_ptr_f64(block + 8 * row[MEM_DEAD]), (1,))[0] != 0.0:
            continue
        m, n, kind = row[MEM_M], row[MEM_N], row[MEM_KIND]
        tri = carray(_ptr_i32(row[MEM_TRI]), (3, m))
        k = carray(_ptr_f64(row[MEM_K]), (row[MEM_ROWS], m))
        base = carray(_ptr_f64(row[MEM_BASE]), (n, 3))
        qadr = carray(_ptr_i32(row[MEM_QADR]), (n,))
        target = carray(_ptr_i32(row[MEM_TARGET]), (n,))
        x = carray(_ptr_f64(block + 8 * row[MEM_XOFF]), (n, 3))
        st = carray(_ptr_f64(block + 8 * row[MEM_STOFF]), (row[MEM_STLEN],))
        guard = carray(_ptr_f64(row[MEM_GUARD]), (4, m))
        save = carray(_ptr_f64(block + 8 * row[MEM_SAVE]), (n, 3))
        if _positions(qpos, base, qadr, x, memf[mi], checks) > 0:
            reason, vertex, value = _bad_vertex(x, memf[mi])
            _offend(ctx, block, row, mi, reason, vertex, time, value)
            continue
        if checks:
            if _bad_triangles(x, tri, guard, lim_area2, lim_stretch2) > 0:
                reason, t, value = _bad_triangle(x, tri, guard, lim_area2)
                _offend(ctx, block, row, mi, reason, t, time, value)
                continue
            _save(qfrc, target, save)
        v = carray(_ptr_f64(block + 8 * row[MEM_VOFF]), (n, 3))
        fail, worst, infeasible, runaway, energy = 0, 0.0, 0.0, 0.0, 0.0
        if row[MEM_IMPL] != 0:
            hist = carray(_ptr_f64(block + 8 * row[MEM_IOFF]), (ni.HIST_SIZE,))
            before, negative = hist[ni.H_INFEASIBLE], hist[ni.H_NEGATIVE]
            _implicit(ctx, ctxf, row, mptr, dptr, x, v, tri, k, bary, st, block)
            infeasible = hist[ni.H_INFEASIBLE] - before
            runaway, energy = hist[ni.H_NEGATIVE] - negative, hist[ni.H_ENERGY]
        elif kind != nk.KIND_NONE:
            _, rep, fail, worst = nk.accumulate(
                x, tri, k, bary, st, kind, ctx[CTX_STEPS], ctxf[CTXF_TOL], ctx[CTX_MAXITER], target, qfrc, buf
            )
            repaired += rep
            failed += fail
        _loads(ctx, row, memf[mi], pressure[mi], mptr, dptr, x, v, block)
        if checks:
            reason, element, value = 0, -1, 0.0
            if fail > 0 and not worst <= ctxf[CTXF_ACCEPT]:
                reason, element, value = R_SLAVES, _worst_triangle(x, tri, guard), float(fail)
            elif infeasible > 0.0:
                reason, element, value = R_IMPLICIT, _worst_triangle(x, tri, guard), infeasible
            elif runaway > 0.0:
                reason, element, value = R_RUNAWAY, _worst_triangle(x, tri, guard), energy
            else:
                element, value = _nonfinite_force(qfrc, target)
                reason = R_NAN_F if element >= 0 else 0
            if reason != 0:
                _restore(qfrc, target, save)
                _offend(ctx, block, row, mi, reason, element, time, value)
    return repaired, failed


@njit(**nk.NJIT_OPTIONS)
def passive(mptr, dptr, ctx_addr):
    """One installed context: add its membranes' forces if ``mptr`` is its model."""
    ctx = carray(_ptr_i64(ctx_addr), (CTX_SIZE,))
    if ctx[CTX_ENABLED] == 0 or mptr != ctx[CTX_MODEL]:
        return
    ctxf = carray(_ptr_f64(ctx[CTX_FLOATS]), (CTXF_SIZE,))
    stats = ctx[CTX_STATS]  # counters in the order of STATS
    _atomic_add(stats, 1)
    rep, fail = 0, 0
    slot, new = _claim_slot(ctx, dptr)
    time = carray(_ptr_f64(dptr + ctx[CTX_TIME]), (1,))[0]
    if slot >= 0:
        mem = carray(_ptr_i64(ctx[CTX_SLOTMEM]), (ctx[CTX_NSLOT],))
        last = carray(_ptr_f64(ctx[CTX_SLOTTIME]), (ctx[CTX_NSLOT],))
        if new:
            mem[slot] = _calloc(ctx[CTX_CALLOC], ctx[CTX_BLOCK], 8)
        block = mem[slot]
        if block == 0:
            slot = -1
        elif new or time < last[slot]:
            _atomic_add(stats + 24, 1)
            _cold(ctx, ctxf, block)
        if slot >= 0:
            last[slot] = time
            rep, fail = _membranes(ctx, ctxf, mptr, dptr, block, time)
    if slot < 0:
        _atomic_add(stats + 32, 1)
        tmp = np.zeros(ctx[CTX_BLOCK])
        _cold(ctx, ctxf, tmp.ctypes.data)
        rep, fail = _membranes(ctx, ctxf, mptr, dptr, tmp.ctypes.data, time)
    _atomic_add(stats + 8, rep)
    _atomic_add(stats + 16, fail)


@njit(**nk.NJIT_OPTIONS)
def dispatch(mptr, dptr, reg_addr):
    """Body of the cfunc: chain the callback installed before, then run every registered context."""
    if reg_addr == 0:
        return
    reg = carray(_ptr_i64(reg_addr), (REG_SIZE,))
    if reg[REG_PREV] != 0:
        _call_passive(reg[REG_PREV], mptr, dptr)
    for i in range(reg[REG_N]):
        passive(mptr, dptr, reg[REG_CTX + i])


@intrinsic
def _registry(typingctx):
    """Load the registry address from the process symbol :data:`SYMBOL` (bound by :func:`make_callback`)."""

    def codegen(context, builder, s, args):
        gv = builder.module.globals.get(SYMBOL)
        if gv is None:
            gv = ir.GlobalVariable(builder.module, ir.IntType(64), SYMBOL)
            gv.linkage = "external"
        return builder.load(gv)

    return types.int64(), codegen


@functools.lru_cache(maxsize=1)
def make_callback():
    """The process's one native passive callback (a cached cfunc), created on first install.

    It finds the installed contexts through :data:`_REGISTRY`, whose address the JIT links in as the
    symbol :data:`SYMBOL`: the compiled code holds no address, so numba can cache it on disk.
    """
    llb.add_symbol(SYMBOL, _CELL.ctypes.data)
    nk.drop_stale_caches()

    @cfunc(types.void(types.voidptr, types.voidptr), cache=True)
    def callback(m, d):
        dispatch(_address(m), _address(d), _registry())

    return callback


_IMPLICIT_INTEGRATORS = (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_IMPLICITFAST)


#: Relative slave residual above which the callback re-solves a slave after its Newton steps. One step from
#: the previous call's solution leaves about (strain change per call)^2.
CALLBACK_TOL = 1e-9
#: Most MjData with their own warm start per installed callback (more run cold, correct but slower).
MAX_DATA = 64
#: Attribute of a :class:`msmtn_mj.scene.callback.Membrane` handle while native contexts run it: a list of ``(1,)``
#: float64 arrays (one per context, the cell its callback reads) that the handle's ``pressure`` setter writes,
#: ``for cell in getattr(self, PRESSURE_CELLS, ()): cell[0] = value``. While the handle's class does not do
#: that, an installed context relays the setter (:func:`_relay_class`).
PRESSURE_CELLS = "pressure_cells"


class Binding:
    """A membrane placed on a compiled MuJoCo model, for the callback.

    Args:
        native: the :class:`~msmtn_mj.native.NativeModel` (positions in the membrane frame); ``None``: no
            elastic forces (``"mujoco-flex"``, MuJoCo computes them), only the loads below.
        base: ``(n, 3) float`` vertex positions at ``qpos = 0``: rest positions minus ``qpos0`` for free
            vertices (their slide joints along the membrane axes), rest positions for fixed ones.
        qadr: ``(n,) int`` qpos address of each vertex's x slide joint (y, z follow), ``-1`` if fixed.
        dofadr: ``(n,) int`` dof address of the same joint (y, z follow), ``-1`` if fixed.
        triangles: ``(m, 3) int`` corners; default those of ``native`` (required without it).
        name: membrane name, for :meth:`NativeForces.set_pressure`.
        pressure: initial follower pressure.
        mass_damping: ``(n,) float`` explicit damping ``alpha m_i`` of each vertex (N s/m; fixed ones
            ignored); ``None``: none.
        beta: Kelvin–Voigt coefficient (s, ``0``: none).
        strain: ``(kernels.KV_ROWS, m) float`` rest shape gradients and ``A t`` (needed for ``beta``).
        D: ``(3, 3) float`` plane-stress matrix (needed for ``beta``).
        parent: body id that takes the pressure's wrench; ``-1``: none (the parent does not move).
        rotation: ``(3, 3) float`` membrane axes in the parent frame (columns), for that wrench.
        center: ``(3,) float`` parent origin in the membrane frame, for that wrench.
        membrane: the :class:`msmtn_mj.scene.callback.Membrane` handle whose ``pressure`` drives this binding.
        implicit: a :class:`msmtn_mj.native.implicit.NativeImplicitStep` of ``native`` (its pattern, masses and
            options; each ``mjData`` gets its own history): the elastic forces and the mass damping are then
            integrated by backward Euler (``mass_damping`` must be ``None``); ``None``: explicit.
    """

    def __init__(self, native, base, qadr, dofadr, *, triangles=None, name="", pressure=0.0, mass_damping=None,
                 beta=0.0, strain=None, D=None, parent=-1, rotation=None, center=None, membrane=None,
                 implicit=None):  # fmt: skip
        self.native, self.name, self.membrane, self.implicit = native, str(name), membrane, implicit
        #: ``MjModel._address`` this binding was made for (``None``: not known, as for a hand-made binding).
        self.model_address = None
        if implicit is not None and (native is None or implicit.native is not native or mass_damping is not None):
            raise ValueError("an implicit binding needs its own native model and no explicit mass damping")
        self.base = np.ascontiguousarray(base, dtype=np.float64)
        n = native.n_vertices if native is not None else len(self.base)
        self.qadr = np.ascontiguousarray(qadr, dtype=np.int32)
        self.dofadr = np.ascontiguousarray(dofadr, dtype=np.int32)
        if self.base.shape != (n, 3) or self.qadr.shape != (n,) or self.dofadr.shape != (n,):
            raise ValueError(
                f"base, qadr, dofadr must be ({n}, 3), ({n},), ({n},); got {self.base.shape}, "
                f"{self.qadr.shape}, {self.dofadr.shape}"
            )
        if np.any((self.qadr < 0) != (self.dofadr < 0)):
            raise ValueError("qadr and dofadr must mark the same vertices as fixed (-1)")
        if triangles is None and native is None:
            raise ValueError("triangles are needed without a native model")
        tri = native.triangles if triangles is None else np.asarray(triangles).T
        self.triangles = np.ascontiguousarray(tri, dtype=np.int32)
        m = self.triangles.shape[1]
        if self.triangles.shape != (3, m) or (m and (self.triangles.min() < 0 or self.triangles.max() >= n)):
            raise ValueError(f"triangles must be (m, 3) indices below {n}, got shape {self.triangles.shape[::-1]}")
        if implicit is not None:
            if not np.array_equal(self.triangles, native.triangles):
                raise ValueError("an implicit binding's triangles must be its native model's")
            if not np.array_equal(implicit.sidx >= 0, self.dofadr >= 0):
                raise ValueError("an implicit binding's free vertices must be its step's (sidx >= 0 where dofadr >= 0)")
        self.pressure, self.beta, self.parent = _finite("pressure", pressure), float(beta), int(parent)
        if not self.beta >= 0.0:
            raise ValueError(f"beta must be >= 0, got {beta!r}")
        self.mass_damping = None if mass_damping is None else _array("mass_damping", mass_damping, (n,))
        self.strain = _array("strain", np.zeros((nk.KV_ROWS, m)) if strain is None else strain, (nk.KV_ROWS, m))
        self.D = _array("D", np.zeros((3, 3)) if D is None else D, (3, 3))
        self.rotation = _array("rotation", np.eye(3) if rotation is None else rotation, (3, 3))
        self.center = _array("center", np.zeros(3) if center is None else center, (3,))
        if self.beta > 0.0 and (strain is None or D is None):
            raise ValueError("beta > 0 needs strain and D")
        if self.beta > 0.0 and implicit is not None:
            raise ValueError(kelvin_voigt_refusal(self.name, self.beta))

    @property
    def kind(self) -> int:
        """Kernel kind, ``kernels.KIND_NONE`` without a native model."""
        return nk.KIND_NONE if self.native is None else self.native.kind


def _finite(name, value) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _array(name, a, shape) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite {shape} float array, got shape {arr.shape}")
    return arr


def binding_from_membrane(model: mujoco.MjModel, membrane, *, native=None, implicit: bool = False,
                          **implicit_options) -> Binding:  # fmt: skip
    """The :class:`Binding` of a :class:`msmtn_mj.scene.callback.Membrane` (its ``Plan`` gives the dof mapping).

    Every term of :func:`msmtn_mj.scene.callback.membrane_step` is bound: the elastic forces (spring models; none
    for ``"mujoco-flex"``), the pressure (its current value, then driven by the handle), the Kelvin–Voigt
    damping and the explicit mass damping of a membrane with a flex.

    Args:
        model: the compiled model.
        membrane: the handle (built by :mod:`msmtn_mj.scene.callback` for ``model``).
        native: the packed model; default from ``SpringModel(mesh, material, record.model)``.
        implicit: integrate the elastic forces and the mass damping by backward Euler
            (:mod:`msmtn_mj.native.implicit`); spring models only.
        **implicit_options: ``alpha`` (default: the membrane's mass damping), ``rtol``, ``max_newton`` of
            :class:`~msmtn_mj.native.implicit.NativeImplicitStep`.

    Raises:
        ValueError: for elastic models without a native kernel (the FEM ones, custom instances), or slide
            joints not along the membrane axes.
    """
    if getattr(membrane, "model_address", model._address) != model._address:
        raise ValueError(f"membrane {membrane.name!r} was built for another MjModel, not the model given")
    rec, plan = membrane.record, membrane.plan
    if membrane.native:  # "mujoco-flex": MuJoCo's flex has the elasticity and the strain damping
        native, beta = None, 0.0
    else:
        beta = rec.damping.strain
    if native is None and not membrane.native:
        from msmtn_mj.elastic.forces import SpringModel
        from msmtn_mj.native import NativeModel  # imports this module

        if rec.model not in nk.KINDS:
            raise ValueError(f"membrane {rec.name!r}: model {rec.model!r} has no native kernel, have {list(nk.KINDS)}")
        native = NativeModel.from_spring_model(SpringModel(rec.mesh, rec.material, rec.model))
    body, joint, dof = plan.body, plan.joint, plan.dof
    qadr = model.jnt_qposadr[joint]
    if np.any(np.diff(qadr, axis=1) != 1) or np.any(np.diff(dof, axis=1) != 1):
        raise ValueError(f"membrane {rec.name!r}: a vertex's slide joints must have consecutive qpos and dofs")
    axis_err = np.abs(model.jnt_axis[joint] - np.eye(3)).max(initial=0.0)
    quat = model.body_quat[body]
    quat_err = np.minimum(np.abs(quat - rec.quat).max(axis=1), np.abs(quat + rec.quat).max(axis=1)).max(initial=0)
    if axis_err > 1e-12 or quat_err > 1e-12:
        raise ValueError(
            f"membrane {rec.name!r}: slide joints must lie along the membrane axes (joint axis error "
            f"{axis_err:.3g}, body orientation error {quat_err:.3g})"
        )
    n = rec.mesh.n_vertices
    base = plan.rest.copy()
    free_rest = (model.body_pos[body] - plan.offset) @ plan.rotation  # R^T (p - o), row-wise
    base[plan.free] = free_rest - model.qpos0[qadr]
    qa, da = np.full(n, -1), np.full(n, -1)
    qa[plan.free], da[plan.free] = qadr[:, 0], dof[:, 0]
    damping, step = None, None
    kin = membrane.kinematics
    if implicit:
        refuse_unsupported(model, membrane)
        unknown = set(implicit_options) - {"alpha", "rtol", "max_newton"}
        if unknown:
            raise ValueError(f"unknown implicit options {sorted(unknown)}; have alpha, rtol, max_newton")
        masses = np.zeros(n)
        masses[plan.free] = plan.mass
        options = {"alpha": plan.explicit_mass_damping} | implicit_options
        step = ni.NativeImplicitStep(native, kin, masses, plan.free, **options)
    elif plan.explicit_mass_damping > 0.0:
        damping = np.zeros(n)
        damping[plan.free] = plan.explicit_mass_damping * plan.mass
    binding = Binding(
        native, base, qa, da, triangles=rec.mesh.triangles, name=rec.name, pressure=membrane.pressure,
        mass_damping=damping, beta=beta, strain=nk.kv_table(kin), D=kin.D,
        parent=plan.parent if plan.parent_moves else -1, rotation=plan.rotation, center=-plan.rotation.T @ plan.offset,
        membrane=membrane, implicit=step,
    )  # fmt: skip
    binding.model_address = model._address
    return binding


def _guard_table(model: mujoco.MjModel, b: Binding) -> tuple[np.ndarray, np.ndarray]:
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


@functools.lru_cache(maxsize=None)
def _relay_class(cls: type) -> type:
    """Subclass of the handle class ``cls`` whose ``pressure`` setter also writes :data:`PRESSURE_CELLS`.

    A context gives it to a handle it runs while ``cls``'s own setter does not write the cells, and restores
    ``cls`` on leaving. ``isinstance`` checks still hold.
    """
    prop = cls.pressure

    def fset(self, value):
        prop.fset(self, value)
        for cell in self.__dict__.get(PRESSURE_CELLS, ()):
            cell[0] = prop.fget(self)

    namespace = {"pressure": property(prop.fget, fset, doc=prop.__doc__), "_relayed": cls,
                 "__module__": cls.__module__, "__qualname__": cls.__qualname__}  # fmt: skip
    return type(cls.__name__, (cls,), namespace)


def _setter_writes_cells(mem) -> bool:
    """Whether ``mem.pressure = value`` writes :data:`PRESSURE_CELLS` (probed by writing its own value)."""
    probe = np.full(1, np.nan)
    cells = mem.__dict__.setdefault(PRESSURE_CELLS, [])
    cells.append(probe)
    try:
        mem.pressure = mem.pressure
    finally:
        cells[:] = [c for c in cells if c is not probe]
    return probe[0] == mem.pressure


class NativeForces:
    """Context manager installing the native passive callback for ``bindings`` on ``model``.

    Contexts (for one model or several) can be nested; each one's membranes are added on its model. Enter
    and leave them from one thread, while no step is running. They may be left in any order: each one leaving
    takes only its own membranes out, and the last one out restores the callback installed before the first.
    Entering the same membranes twice (the same handles, or membranes sharing vertex joints or a name on one
    model), entering an entered context again or leaving one that is not entered raises ``ValueError``.

    **Guard.** With ``checks`` (the default) the callback checks every membrane on every call (cost: see
    ``benchmarks/native_speed.py --checks``): non-finite coordinates or ones farther than
    :data:`EXPLODE_DIAMETERS` mesh diameters from the rest centroid, collapsed triangles (area below
    :data:`msmtn_mj.dynamics.divergence.COLLAPSED_AREA_RATIO` of the rest area), edges stretched to
    :data:`MAX_EDGE_STRETCH` times their rest length, non-finite forces, slaves that cannot be placed (the
    kernel's failed count, residual above ``SLAVE_ACCEPT_TOL``) and implicit steps that start where the potential
    cannot be evaluated. The first offence is recorded (first wins, also across ``mujoco.rollout`` threads); the
    membrane then adds nothing on that ``mjData`` (what it added in that call is undone) until it restarts cold
    (a new ``mjData`` or ``d.time`` going backwards). :meth:`check` raises it as a
    :class:`~msmtn_mj.dynamics.divergence.DivergenceError`, and so does leaving the ``with`` block without another
    exception.

    **Autoreset.** While a context is entered, MuJoCo's automatic reset is disabled on its model
    (``mjDSBL_AUTORESET`` set in ``model.opt.disableflags``; restored when the last context on that model
    leaves), so that a blow-up leaves non-finite positions for the guard to see instead of a silent reset to
    ``qpos0``. :meth:`check` with ``data`` also reports MuJoCo's own instability warnings.

    The pressures are read by the callback on every call, from an array this object owns: set them with
    :meth:`set_pressure`, or on a bound handle (``membrane.pressure = p``), while running.

    Args:
        model: the compiled model (the callback ignores other models).
        bindings: :class:`Binding` s of its membranes.
        steps: Newton steps per slave and call from the warm start.
        tol: relative residual above which a slave is then solved to ``tol``.
        max_iter: step limit of that solve.
        max_data: slots for per-``mjData`` warm starts.
        checks: run the guard's checks (off: only to measure what they cost).
        check_timestep: on entering, warn about explicit membranes whose stable timestep the model's exceeds,
            as :func:`msmtn_mj.scene.callback.install` does (:func:`msmtn_mj.dynamics.stability.check_timestep`).
    """

    def __init__(self, model, bindings, *, steps=1, tol=CALLBACK_TOL, max_iter=50, max_data=MAX_DATA, checks=True,
                 check_timestep=True):  # fmt: skip
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        self.model, self.bindings = model, list(bindings)
        self.checks, self.check_timestep = bool(checks), bool(check_timestep)
        for i, b in enumerate(self.bindings):
            if not isinstance(b, Binding):
                raise ValueError(f"bindings must be Binding objects, got {type(b).__name__}")
            if b.model_address is not None and b.model_address != model._address:
                raise ValueError(f"binding {b.name!r} was made for another MjModel, not the model given")
            for other in self.bindings[:i]:
                if _overlap(b, other):
                    raise ValueError(f"membrane {b.name!r} is given twice (or shares vertex joints with "
                                     f"{other.name!r})")  # fmt: skip
            used = np.concatenate([b.qadr[b.qadr >= 0] + c for c in range(3)])
            dofs = np.concatenate([b.dofadr[b.dofadr >= 0] + c for c in range(3)])
            if used.size and (used.max() >= model.nq or dofs.max() >= model.nv):
                raise ValueError(f"binding addresses out of range for nq={model.nq}, nv={model.nv}")
            if b.implicit is not None and model.opt.integrator not in _IMPLICIT_INTEGRATORS:
                bad = mujoco.mjtIntegrator(model.opt.integrator).name
                raise ValueError(f"binding {b.name!r}: implicit membranes need the Euler or implicitfast integrator, "
                                 f"model uses {bad}")  # fmt: skip
            if b.parent >= model.nbody:
                raise ValueError(f"binding {b.name!r}: parent body {b.parent} out of range for nbody={model.nbody}")
        if int(steps) < 0 or int(max_iter) < 1 or not float(tol) >= 0.0 or int(max_data) < 0:
            raise ValueError(
                f"need steps >= 0, max_iter >= 1, tol >= 0, max_data >= 0; got {steps}, {max_iter}, {tol}, {max_data}"
            )
        self.steps, self.tol, self.max_iter, self.max_data = int(steps), float(tol), int(max_iter), int(max_data)
        self._pressure = np.array([b.pressure for b in self.bindings], dtype=np.float64)
        self._fail = np.zeros(FAIL_SIZE, dtype=np.int64)
        self._failf = np.zeros(FAILF_SIZE)
        self._relayed = []
        self._installed = False

    def set_pressure(self, name: str, pressure: float) -> None:
        """Set membrane ``name``'s follower pressure, read by the callback from its next call on.

        A bound handle's ``pressure`` is set too, so both stay equal.

        Raises:
            ValueError: no bound membrane ``name`` (or several), or ``pressure`` not finite.
        """
        index = [i for i, b in enumerate(self.bindings) if b.name == name]
        if len(index) != 1:
            raise ValueError(f"need one bound membrane {name!r}, have {[b.name for b in self.bindings]}")
        value, mem = _finite("pressure", pressure), self.bindings[index[0]].membrane
        if mem is not None:
            mem.pressure = value
        self._pressure[index[0]] = value

    def pressures(self) -> dict[str, float]:
        """``{name: pressure}`` the callback reads now."""
        return {b.name: float(p) for b, p in zip(self.bindings, self._pressure)}

    def _context(self) -> None:
        off = mjdata_offsets()
        self._imps, self._guards = [], []
        rows, floats, block = [], [], AUX_OFF + AUX_SIZE
        for b in self.bindings:
            nat, n, m = b.native, len(b.base), b.triangles.shape[1]
            xoff, voff, stoff = block, block + 3 * n, block + 6 * n
            stlen = nk.st_size(m) if b.kind == nk.KIND_EXACT else 0
            block = stoff + stlen
            k = nat.constants if nat is not None else np.zeros((1, 1))
            damp = 0 if b.mass_damping is None else b.mass_damping.ctypes.data
            imp, ioff = self._implicit_row(b), block
            if imp is not None:
                block += ni.HIST_SIZE + ni.OPT_SIZE + ni.VEC_ROWS * imp[IMP_N] + 6 * n + imp[IMP_SIZE]
            rest, table = _guard_table(self.model, b)
            self._guards.append(table)
            save, dead = block, block + 3 * n
            block = dead + 1
            rows.append([b.triangles.ctypes.data, m, k.ctypes.data, k.shape[0], b.kind, n, b.base.ctypes.data,
                         b.qadr.ctypes.data, b.dofadr.ctypes.data, xoff, stoff, stlen, damp, b.strain.ctypes.data,
                         b.parent, voff, 0 if imp is None else imp.ctypes.data, ioff, table.ctypes.data, save,
                         dead])  # fmt: skip
            centroid = rest.mean(axis=0) if n else np.zeros(3)
            diameter = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0))) if n else 0.0
            bound = EXPLODE_DIAMETERS * max(diameter, np.finfo(float).tiny)
            floats.append(np.concatenate([[b.beta], b.D.ravel(), b.center, b.rotation.ravel(), centroid, [bound]]))
        self._mems = np.array(rows, dtype=np.int64).reshape(-1, MEM_FIELDS)
        self._memf = np.ascontiguousarray(np.array(floats, dtype=np.float64).reshape(-1, MEMF_FIELDS))
        self._keys = np.zeros(self.max_data, dtype=np.int64)
        self._slotmem = np.zeros(self.max_data, dtype=np.int64)
        self._slottime = np.zeros(self.max_data)
        self._stats = np.zeros(len(STATS), dtype=np.int64)
        self._ctxf = np.zeros(CTXF_SIZE)
        self._ctxf[CTXF_TOL] = self.tol
        natives = [b.native for b in self.bindings if b.native is not None]
        self._ctxf[CTXF_BARY : CTXF_BARY + 9] = (natives[0].bary if natives else np.zeros((3, 3))).ravel()
        self._ctxf[CTXF_AREA2] = COLLAPSED_AREA_RATIO**2
        self._ctxf[CTXF_STRETCH2] = MAX_EDGE_STRETCH**2 * (1.0 - _STRETCH_SLACK)
        self._ctxf[CTXF_ACCEPT] = SLAVE_ACCEPT_TOL
        self._fail[:], self._failf[:] = 0, 0.0
        apply_ft = mujoco_function("mj_applyFT") if any(b.parent >= 0 for b in self.bindings) else 0
        words = {
            CTX_MODEL: self.model._address, CTX_QPOS: off["qpos"], CTX_QFRC: off["qfrc_passive"],
            CTX_TIME: off["time"], CTX_NQ: self.model.nq, CTX_NV: self.model.nv, CTX_NMEM: len(rows),
            CTX_MEMS: self._mems.ctypes.data, CTX_NSLOT: self.max_data, CTX_KEYS: self._keys.ctypes.data,
            CTX_SLOTMEM: self._slotmem.ctypes.data, CTX_SLOTTIME: self._slottime.ctypes.data,
            CTX_CALLOC: _libc_calloc(), CTX_STATS: self._stats.ctypes.data, CTX_BLOCK: block,
            CTX_STEPS: self.steps, CTX_MAXITER: self.max_iter, CTX_ENABLED: 1, CTX_FLOATS: self._ctxf.ctypes.data,
            CTX_QVEL: off["qvel"], CTX_XPOS: off["xpos"], CTX_XMAT: off["xmat"], CTX_APPLYFT: apply_ft,
            CTX_PRESSURE: self._pressure.ctypes.data, CTX_MEMF: self._memf.ctypes.data,
            CTX_TIMESTEP: self._timestep_offset(), CTX_CHECKS: int(self.checks), CTX_FAIL: self._fail.ctypes.data,
            CTX_FAILF: self._failf.ctypes.data,
        }  # fmt: skip
        ctx = np.zeros(CTX_SIZE, dtype=np.int64)
        ctx[list(words)] = list(words.values())
        self._ctx = ctx

    def _timestep_offset(self) -> int:
        """Offset of ``opt.timestep`` in ``mjModel`` (0 when no membrane is implicit: then it is not read)."""
        if all(b.implicit is None for b in self.bindings):
            return 0
        off = mjmodel_timestep_offset()
        if ctypes.c_double.from_address(self.model._address + off).value != self.model.opt.timestep:
            raise RuntimeError("mjModel.opt.timestep is not where it was found on the probe models")
        return off

    def _implicit_row(self, b: Binding) -> np.ndarray | None:
        """The ``IMP_*`` row of an implicit binding (kept alive by this context), ``None`` for an explicit one."""
        if b.implicit is None:
            return None
        st, env = b.implicit, b.implicit.envelope
        arrays = (st.mass, st.sidx, env.first, env.rowptr, env.perm, env.pos, env.diag, st.opts, st.kv, st.dmat)
        row = np.array([a.ctypes.data for a in arrays] + [len(st.mass), env.size], dtype=np.int64)
        self._imps.append(row)
        return row

    def implicit_stats(self) -> dict[str, int]:
        """The implicit steps' counters (:data:`msmtn_mj.native.implicit.STAT_NAMES`), summed.

        Over every ``mjData`` slot and implicit membrane, while installed (the slots are freed on exit).
        """
        total = dict.fromkeys(ni.STAT_NAMES, 0)
        for block in self._slotmem:
            for row in self._mems:
                if block and row[MEM_IMPL]:
                    hist = np.frombuffer(ctypes.string_at(int(block) + 8 * int(row[MEM_IOFF]), 8 * ni.HIST_SIZE))
                    for name, value in ni.stats_of(hist).items():
                        total[name] += value
        return total

    def _attach(self) -> None:
        """Take the bound handles' pressures and have their setters write this context's cells."""
        for i, b in enumerate(self.bindings):
            mem = b.membrane
            if mem is None:
                continue
            self._pressure[i] = mem.pressure
            mem.__dict__.setdefault(PRESSURE_CELLS, []).append(self._pressure[i : i + 1])
            if isinstance(getattr(type(mem), "pressure", None), property) and not _setter_writes_cells(mem):
                mem.__class__ = _relay_class(type(mem))
                self._relayed.append(mem)

    def _detach(self) -> None:
        for b in self.bindings:
            cells = b.membrane.__dict__.get(PRESSURE_CELLS, []) if b.membrane is not None else []
            cells[:] = [c for c in cells if c.base is not self._pressure]
        for mem in self._relayed:
            if not mem.__dict__.get(PRESSURE_CELLS) and hasattr(type(mem), "_relayed"):
                mem.__class__ = type(mem)._relayed
        self._relayed = []

    def __enter__(self) -> "NativeForces":
        if self._installed:
            raise ValueError("this NativeForces is already installed")
        if len(_STATE["contexts"]) >= REG_SIZE - REG_CTX:
            raise ValueError(f"at most {REG_SIZE - REG_CTX} native contexts can be installed at once")
        self._refuse_installed()
        if self.check_timestep:
            handles = [b.membrane for b in self.bindings if b.membrane is not None and b.implicit is None]
            if handles:
                from msmtn_mj.dynamics.stability import check_timestep

                check_timestep(self.model, handles)
        self._context()
        t0 = time.perf_counter()
        callback = make_callback()
        nk.COMPILE_SECONDS.setdefault("callback", time.perf_counter() - t0)
        current = mujoco.get_mjcb_passive()
        if current is not callback.ctypes:
            if current is not None and not isinstance(current, ctypes._CFuncPtr):
                raise ValueError(
                    "a Python passive callback is installed: a native callback cannot call it without the GIL; "
                    "install the native one first (a Python callback can chain a native one)"
                )
            if _STATE["contexts"]:
                raise ValueError("the passive callback was replaced while native membranes are installed")
            _STATE["previous"] = current
            _REGISTRY[REG_PREV] = 0 if current is None else ctypes.cast(current, ctypes.c_void_p).value
        self._attach()
        _disable_autoreset(self.model)
        _STATE["contexts"].append(self)
        _sync_registry()
        if current is not callback.ctypes:
            mujoco.set_mjcb_passive(callback.ctypes)
        self._installed = True
        return self

    def _refuse_installed(self) -> None:
        """Refuse membranes an installed context already runs on this model (their forces would count twice)."""
        for ctx in _STATE["contexts"]:
            if ctx.model._address != self.model._address:
                continue
            for b in self.bindings:
                for other in ctx.bindings:
                    if _overlap(b, other):
                        raise ValueError(
                            f"membrane {b.name!r} is already installed on this model by another NativeForces "
                            f"(as {other.name!r}): its forces would be added twice; leave that context first"
                        )

    def __exit__(self, exc_type=None, *exc) -> None:
        """Remove this context, in any order; the last one out restores the callback installed before the first.

        Then, when the block ended without an exception, raise the guard's first offence (:meth:`check`).

        Raises:
            ValueError: the context is not entered (left twice, or never entered).
            msmtn_mj.dynamics.divergence.DivergenceError: the callback recorded an offence.
        """
        if not self._installed or self not in _STATE["contexts"]:
            raise ValueError("this NativeForces is not installed: it was left already (or never entered)")
        self._ctx[CTX_ENABLED] = 0
        _STATE["contexts"].remove(self)
        _sync_registry()
        self._detach()
        free_blocks(self._slotmem)
        self._slotmem[:] = 0
        self._installed = False
        _restore_autoreset(self.model)
        if not _STATE["contexts"] and mujoco.get_mjcb_passive() is make_callback().ctypes:
            mujoco.set_mjcb_passive(_STATE["previous"])
            _STATE["previous"] = None
            _REGISTRY[REG_PREV] = 0
        # Else a callback installed over ours may still chain it: it stays valid, chaining the previous one.
        if exc_type is None:
            self.check()

    def failure(self) -> dict | None:
        """The first offence the callback recorded, ``None`` if none.

        Returns:
            ``{"reason", "membrane", "triangle", "vertex", "time", "value", "count"}``: the
            :class:`~msmtn_mj.dynamics.divergence.DivergenceError` reason, the membrane's name, the triangle (for a
            vertex offence, the first one holding the vertex) and the vertex (``None`` for a triangle offence),
            ``d.time``, the value :data:`REASONS` describes, and the number of offences recorded so far (all membranes,
            all ``mjData``).
        """
        if self._fail[FAIL_STATE] != 2:
            return None
        reason, is_vertex, _ = REASONS[int(self._fail[FAIL_REASON])]
        b = self.bindings[int(self._fail[FAIL_MEMBRANE])]
        element = int(self._fail[FAIL_ELEMENT])
        vertex, triangle = (element, None) if is_vertex else (None, element)
        if is_vertex and element >= 0:
            holding = np.flatnonzero((b.triangles == element).any(axis=0))
            triangle = int(holding[0]) if holding.size else None
        return {"reason": reason, "membrane": b.name, "triangle": triangle, "vertex": vertex,
                "time": float(self._failf[FAILF_TIME]), "value": float(self._failf[FAILF_VALUE]),
                "count": int(self._fail[FAIL_COUNT])}  # fmt: skip

    def clear_failure(self) -> None:
        """Forget the recorded offence (after handling it, e.g. resetting the data); the next one is recorded.

        The membranes that stopped on an offence act again on every ``mjData`` (call it while no step runs).
        """
        self._fail[:], self._failf[:] = 0, 0.0
        for block in self._slotmem:
            for row in self._mems:
                if block:
                    ctypes.c_double.from_address(int(block) + 8 * int(row[MEM_DEAD])).value = 0.0

    def check(self, data: mujoco.MjData | None = None) -> None:
        """Raise the first offence the callback recorded, if any; call it as often as wanted (it is cheap).

        Also after ``mujoco.rollout``: its threads record, this raises in the calling thread.

        Args:
            data: also report MuJoCo's instability warnings on it (``mjWARN_BADQACC``, ``mjWARN_BADQVEL``,
                ``mjWARN_BADQPOS``: non-finite or huge accelerations, velocities, positions) as divergence.

        Raises:
            msmtn_mj.dynamics.divergence.DivergenceError: naming the membrane, the time, the triangle or vertex, the
                value and the likely cause (the timestep against the stable estimate, the loads, contact).
        """
        rec = self.failure()
        if rec is not None:
            b = self.bindings[int(self._fail[FAIL_MEMBRANE])]
            what = f"vertex {rec['vertex']} (triangle {rec['triangle']})" if rec["vertex"] is not None else (
                f"triangle {rec['triangle']}")  # fmt: skip
            detail = REASONS[int(self._fail[FAIL_REASON])][2].format(value=rec["value"])
            cause = self._cause(b, data)
            message = (f"membrane {b.name!r} diverged at t = {rec['time']:.6g} s: {rec['reason']} at {what}: {detail} "
                       f"({rec['count']} offence(s) recorded by the native callback, which stopped adding this "
                       f"membrane's forces). Likely cause: {cause}")  # fmt: skip
            raise DivergenceError(message, membrane=b.name, element=rec["triangle"], time=rec["time"],
                                  reason=rec["reason"], vertex=rec["vertex"], cause=cause)  # fmt: skip
        if data is not None:
            self._check_warnings(data)

    def _check_warnings(self, data: mujoco.MjData) -> None:
        for kind in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL,
                     mujoco.mjtWarning.mjWARN_BADQPOS):  # fmt: skip
            warning = data.warning[kind]
            if warning.number <= 0:
                continue
            dof = int(warning.lastinfo)  # MuJoCo's index of the bad dof (the qpos entry for BADQPOS)
            b, vertex = self.bindings[0] if self.bindings else None, None
            for cand in self.bindings:
                adr = cand.qadr if kind == mujoco.mjtWarning.mjWARN_BADQPOS else cand.dofadr
                hit = np.flatnonzero((adr >= 0) & (adr <= dof) & (dof < adr + 3))
                if hit.size:
                    b, vertex = cand, int(hit[0])
                    break
            name = b.name if b is not None else ""
            where = f"vertex {vertex} of membrane {name!r}" if vertex is not None else f"index {dof} (not a membrane's)"
            cause = self._cause(b, data) if b is not None else "not a membrane"
            raise DivergenceError(
                f"MuJoCo reported {mujoco.mjtWarning(kind).name} {warning.number} time(s) (last at {where}) by "
                f"t = {data.time:.6g} s: the simulation diverged. Likely cause: {cause}",
                membrane=name, element=None, time=float(data.time), reason="mujoco warning", vertex=vertex,
                cause=cause,
            )  # fmt: skip

    def _cause(self, b: Binding, data) -> str:
        """A sentence on the likely cause of binding ``b``'s divergence: timestep, loads, contact."""
        h = float(self.model.opt.timestep)
        parts = []
        estimate = None
        if b.membrane is not None:
            from msmtn_mj.dynamics.stability import stable_timestep_for_model

            try:
                estimate = stable_timestep_for_model(self.model, [b.membrane]).get(b.name)
            except (ValueError, RuntimeError, ArithmeticError, np.linalg.LinAlgError):
                estimate = None
        limit = estimate.dt_limit if estimate is not None else math.nan
        if not math.isfinite(limit):
            parts.append(f"the timestep {h:.4g} s (no stable estimate for this membrane)")
        elif b.implicit is not None:
            parts.append(f"the implicit step at timestep {h:.4g} s, {h / limit:.3g} x the explicit stable estimate "
                         f"{limit:.4g} s (backward Euler of MSMTN's non-convex energy holds to ~10 x)")  # fmt: skip
        elif h > limit:
            return (f"the timestep {h:.4g} s exceeds the stable estimate {limit:.4g} s ({h / limit:.3g} x, "
                    "msmtn_mj.dynamics.stability.stable_timestep_for_model): reduce it")  # fmt: skip
        else:
            parts.append(f"not the timestep ({h:.4g} s is within the stable estimate {limit:.4g} s)")
        pressure = float(self._pressure[self.bindings.index(b)])
        if pressure != 0.0:
            parts.append(f"the pressure {pressure:.4g} Pa")
        if data is not None and data.ncon > 0:
            parts.append(f"contact ({data.ncon} contacts at t = {data.time:.6g} s)")
        parts.append("large strain: a load, a contact pressing in too far, or a wrecked initial state")
        return "; or ".join(parts)

    def stats(self) -> dict[str, int]:
        """Counters since install (see :data:`STATS`).

        ``calls`` on the model, ``repaired`` (triangles whose slaves were re-solved), ``failed`` (slaves left
        above ``tol``), ``cold_starts``, ``no_slot`` (calls run cold because all ``max_data`` slots were taken).
        """
        return dict(zip(STATS, (int(v) for v in self._stats)))


def _overlap(a: Binding, b: Binding) -> bool:
    """Whether two bindings (on one model) are the same membrane: the same handle, name or a shared vertex joint."""
    if a is b or (a.membrane is not None and a.membrane is b.membrane) or (a.name and a.name == b.name):
        return True
    return bool(np.intersect1d(a.qadr[a.qadr >= 0], b.qadr[b.qadr >= 0]).size)


def _disable_autoreset(model: mujoco.MjModel) -> None:
    """Set ``mjDSBL_AUTORESET`` on ``model``, remembering its state for the last context on it to restore."""
    entry = _STATE.setdefault("autoreset", {}).setdefault(model._address, [0, 0])
    if entry[0] == 0:
        entry[1] = int(model.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    entry[0] += 1
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)


def _restore_autoreset(model: mujoco.MjModel) -> None:
    """Undo :func:`_disable_autoreset` when the last context on ``model`` leaves."""
    table = _STATE.setdefault("autoreset", {})
    entry = table.get(model._address)
    if entry is None:
        return
    entry[0] -= 1
    if entry[0] <= 0:
        bit = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        model.opt.disableflags = (int(model.opt.disableflags) & ~bit) | entry[1]
        del table[model._address]


def installed_contexts() -> tuple["NativeForces", ...]:
    """The entered :class:`NativeForces` contexts, innermost last."""
    return tuple(_STATE["contexts"])


def _sync_registry() -> None:
    """Write the installed contexts' addresses into the registry (count last, so readers see whole lists)."""
    ctxs = _STATE["contexts"]
    _REGISTRY[REG_N] = 0
    for i, c in enumerate(ctxs):
        _REGISTRY[REG_CTX + i] = c._ctx.ctypes.data
    _REGISTRY[REG_N] = len(ctxs)


def set_pressure(forces: NativeForces, name: str, pressure: float) -> None:
    """:meth:`NativeForces.set_pressure`: membrane ``name``'s pressure, read by the callback on every call."""
    forces.set_pressure(name, pressure)


def install_native(model: mujoco.MjModel, membranes, *, implicit: bool = False, implicit_options=None,
                   **options) -> NativeForces:  # fmt: skip
    """The :class:`NativeForces` context adding the membranes' forces natively while it is entered.

    Args:
        model: the compiled model.
        membranes: :class:`msmtn_mj.scene.callback.Membrane` handles (one, a list, or the dict of
            :func:`msmtn_mj.scene.callback.membranes_from_model`) or :class:`Binding` s. ``"mujoco-flex"``
            membranes get their pressure and explicit damping; MuJoCo computes their elasticity.
        implicit: backward Euler of the spring models' elastic forces and mass damping
            (:mod:`msmtn_mj.native.implicit`), so stiff membranes run at large timesteps; Euler or implicitfast
            only. Other forces (pressure, gravity, contact) stay explicit; Kelvin–Voigt damping is refused.
        implicit_options: ``{"alpha": ..., "rtol": ..., "max_newton": ...}`` of
            :class:`~msmtn_mj.native.implicit.NativeImplicitStep` (``alpha`` defaults to the membrane's mass damping).
        **options: ``steps``, ``tol``, ``max_iter``, ``max_data``, ``checks``, ``check_timestep`` of
            :class:`NativeForces` (its guard, the autoreset it disables and the timestep warning).

    Raises:
        ValueError: membranes built for another ``MjModel``, a membrane given twice, or (on entering) membranes
            another entered context runs already.
    """
    if isinstance(membranes, dict):
        membranes = list(membranes.values())
    elif not isinstance(membranes, (list, tuple)):
        membranes = [membranes]
    extra = dict(implicit_options or {}) if implicit else {}
    bindings = [m if isinstance(m, Binding) else binding_from_membrane(model, m, implicit=implicit, **extra)
                for m in membranes]  # fmt: skip
    return NativeForces(model, bindings, **options)
