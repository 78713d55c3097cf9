"""The body of the native passive callback: numba kernels that add membrane forces without Python per step.

:func:`dispatch` is what the process's one cfunc (:mod:`msmtn_mj.runtime.native.registry`) runs on every call; it runs
:func:`passive` for each installed context, whose records :mod:`msmtn_mj.runtime.native.packing` packs.

The callback reads the vertex positions from ``qpos`` (``x = base + qpos`` at the three slide joints of a
free vertex, ``base`` its rest position minus ``qpos0``; fixed vertices stay at rest) in the membrane frame,
runs :func:`msmtn_mj.runtime.native.accumulate.accumulate` and adds the forces straight into ``qfrc_passive`` at the
vertex dofs. That needs each vertex's slide joints to lie along the membrane frame's axes, which
:func:`binding_from_membrane` checks; their generalized forces are then the membrane-frame force
components, and ``qvel`` at them is the vertex velocity relative to the membrane frame. The forces of the
spring models are internal (zero net force and torque for any slave coordinates), so the parent body that
holds the membrane receives no wrench from them: dropping the fixed vertices' forces is exact.

**Loads and damping**, the other terms of :func:`msmtn_mj.runtime.membrane.membrane_step`: the follower pressure and
the Kelvin–Voigt strain damping (:func:`msmtn_mj.runtime.native.loads.add_loads`) and the explicit
mass-proportional damping ``-alpha m_i qvel`` of a membrane with a flex. The damping forces are internal
too; the pressure's are not: when the parent body moves, their sum and torque (fixed vertices included) go
to it through MuJoCo's ``mj_applyFT``, as the Python callback does. The pressure lives in a float64 array
the callback reads on every call (:meth:`NativeForces.set_pressure`, or the handle's ``pressure`` setter,
see :data:`PRESSURE_CELLS`). ``"mujoco-flex"`` membranes get these terms only (kind ``KIND_NONE``).

**Implicit membranes** (:mod:`msmtn_mj.runtime.native.implicit`) keep their history, factor and scratch in the same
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
(``benchmarks/native_speed.py --checks``), with the limits of :mod:`msmtn_mj.runtime.policy` (the Python guard's):
coordinates non-finite or a vertex deformed by more than :data:`EXPLODE_DIAMETERS` mesh diameters about the
membrane's centroid (a falling sheet is fine), triangles collapsed below
:data:`msmtn_mj.runtime.divergence.COLLAPSED_AREA_RATIO` of their rest area or with an edge at the model's
:func:`~msmtn_mj.runtime.policy.max_edge_stretch` times its rest length, non-finite forces, slaves that cannot be
placed, and implicit steps that start where their
potential cannot be evaluated (the ``infeasible_starts`` counter of :mod:`msmtn_mj.runtime.native.implicit`; an implicit
step that runs away shows in the next call's positions). The first offence is written into the context's record
(compare-and-swap, first wins across threads, :data:`REASONS`); the membrane then adds nothing on that
``mjData`` (a non-finite or failed call's additions are undone) until it restarts cold.
:meth:`NativeForces.check` raises the record as a :class:`~msmtn_mj.runtime.divergence.DivergenceError` in the calling
thread, also after ``mujoco.rollout``; leaving the context does too. While a guarded context is entered, MuJoCo's
automatic reset is disabled on its model (``mjDSBL_AUTORESET``), so that a blow-up leaves non-finite positions
for the guard instead of a silent reset to ``qpos0``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import carray, njit

from msmtn_mj.runtime.native import accumulate as na
from msmtn_mj.runtime.native import constraints as nc
from msmtn_mj.runtime.native import implicit as ni
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native import volume as nvol
from msmtn_mj.runtime.native.guard import (
    R_IMPLICIT,
    R_INTEGRATOR,
    R_NAN_F,
    R_RUNAWAY,
    R_SLAVES,
    START_OFF,
    _bad_triangle,
    _bad_triangles,
    _bad_vertex,
    _forget,
    _nonfinite_force,
    _offend,
    _positions,
    _restore,
    _save,
    _start,
    _worst_triangle,
)
from msmtn_mj.runtime.native.intrinsics import (
    _atomic_add,
    _call_apply_ft,
    _call_passive,
    _call_rne,
    _calloc,
    _cas,
    _ptr_f64,
    _ptr_i32,
    _ptr_i64,
    _word,
)
from msmtn_mj.runtime.native.layout import CROW, CTX, CTXF, DEAD, HIST, IMP, MEM, MEMF, OPT, REG, START, STAT, VEC
from msmtn_mj.runtime.native.loads import add_loads

_IMPLICIT_INTEGRATORS = (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
_EULER, _IMPLICITFAST = (int(i) for i in _IMPLICIT_INTEGRATORS)
_DAMPER = int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
# A block starts with the kernel scratch, then AUX_SIZE floats: membrane-frame wrench (6), world force, torque;
# then the slot's start record (START, at guard.START_OFF); then, with an implicit membrane, the host's known forces
# (nv floats, :func:`_host_forces`) at HOST_OFF.
AUX_OFF, AUX_SIZE = nk.BUF_ROWS * nk.CHUNK, 12
if START_OFF != AUX_OFF + AUX_SIZE:  # guard.py writes the start record there
    raise ImportError("msmtn_mj.runtime.native.guard.START_OFF does not follow the block's AUX floats")
HOST_OFF = START_OFF + START.size
#: Statistics counters (:data:`msmtn_mj.runtime.native.layout.STAT`): calls on the model, triangles re-solved, slaves
#: left unconverged, cold starts, calls without a free slot, new states that continued another ``mjData``'s run
#: (:func:`_continued`: an ``mj_copyData`` copy).
STATS = STAT._fields[:-1]
#: A new ``mjData`` continues another's run where its positions are that run's next ones to this (relative, plus
#: an absolute 1 in the coordinates' unit): far above the round-off of ``qpos + h qvel``, far below any real jump.
CONTINUED_TOL = 1e-11
# The implicit history's counters (a continued copy keeps its own; the state fields and the energy are copied).
_HIST_COUNTERS = tuple(getattr(HIST, f) for f in (
    "steps", "iterations", "factorisations", "failed_factorisations", "stalls", "unconverged_slaves",
    "cst_factorisations", "infeasible_starts", "negative_energy", "contacts", "constrained", "dropped_rows",
    "cg_iterations", "evaluations",
))  # fmt: skip


@njit(**nk.NJIT_OPTIONS)
def _claim_slot(ctx, dptr):
    """Slot of ``mjData`` ``dptr`` and whether it was just claimed; ``-1`` when the table is full."""
    keys = ctx[CTX.keys]
    for s in range(ctx[CTX.nslot]):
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
def _continued(ctx, mptr, dptr, slot, time):
    """The slot whose ``mjData`` this new one continues (an ``mj_copyData`` copy taken after a step), or ``-1``.

    A copy's state is the next step's of the ``mjData`` it was copied from: its time is that slot's last time plus
    the timestep, and every implicit membrane's free positions are its last ones plus ``h`` times the copy's
    velocities (MuJoCo's Euler and implicitfast move positions with the new velocities). Only implicit membranes
    keep a history across steps, so a context without one continues nothing.
    """
    if ctx[CTX.rne] == 0 or not time > 0.0:  # no implicit membrane (and the timestep's offset is not set then)
        return -1
    h = carray(_ptr_f64(mptr + ctx[CTX.timestep]), (1,))[0]
    if not h > 0.0:
        return -1
    keys = ctx[CTX.keys]
    blocks = carray(_ptr_i64(ctx[CTX.slotmem]), (ctx[CTX.nslot],))
    last = carray(_ptr_f64(ctx[CTX.slottime]), (ctx[CTX.nslot],))
    for s in range(ctx[CTX.nslot]):
        if s != slot and _word(keys + 8 * s) != 0 and blocks[s] != 0 and last[s] + h == time:
            if _continues(ctx, dptr, blocks[s], h, time):
                return s
    return -1


@njit(**nk.NJIT_OPTIONS)
def _continues(ctx, dptr, block, h, time):
    """Whether ``mjData`` ``dptr``'s state is the step after the last one of every implicit membrane in ``block``."""
    qpos = carray(_ptr_f64(_word(dptr + ctx[CTX.qpos])), (ctx[CTX.nq],))
    qvel = carray(_ptr_f64(_word(dptr + ctx[CTX.qvel])), (ctx[CTX.nv],))
    mems = carray(_ptr_i64(ctx[CTX.mems]), (ctx[CTX.nmem], MEM.size))
    for mi in range(ctx[CTX.nmem]):
        row = mems[mi]
        if row[MEM.impl] == 0:
            continue
        hist = carray(_ptr_f64(block + 8 * row[MEM.ioff]), (HIST.size,))
        if hist[HIST.out] == 0.0 or hist[HIST.time] + h != time:
            return False
        n = row[MEM.n]
        imp = carray(_ptr_i64(row[MEM.impl]), (IMP.size,))
        nsys = imp[IMP.nsys]
        sidx = carray(_ptr_i32(imp[IMP.sidx]), (n,))
        base = carray(_ptr_f64(row[MEM.base]), (n, 3))
        qadr = carray(_ptr_i32(row[MEM.qadr]), (n,))
        target = carray(_ptr_i32(row[MEM.target]), (n,))
        vecs = carray(_ptr_f64(block + 8 * (row[MEM.ioff] + HIST.size + OPT.size)), (VEC.size, nsys))
        for i in range(n):
            if qadr[i] < 0 or sidx[i] < 0:
                continue
            for c in range(3):
                x = base[i, c] + qpos[qadr[i] + c]
                expect = vecs[VEC.x, sidx[i] + c] + h * qvel[target[i] + c]
                if not abs(x - expect) <= CONTINUED_TOL * (1.0 + abs(x)):  # a NaN never matches
                    return False
    return True


@njit(**nk.NJIT_OPTIONS)
def _continue_block(ctx, block, src):
    """Copy slot block ``src`` (warm starts, implicit history, records) into ``block``, keeping ``block``'s counters.

    The implicit steps' counters count each ``mjData``'s own steps, as across a cold start.
    """
    mems = carray(_ptr_i64(ctx[CTX.mems]), (ctx[CTX.nmem], MEM.size))
    kept = np.zeros((ctx[CTX.nmem], len(_HIST_COUNTERS)))
    for mi in range(ctx[CTX.nmem]):
        if mems[mi, MEM.impl] != 0:
            hist = carray(_ptr_f64(block + 8 * mems[mi, MEM.ioff]), (HIST.size,))
            for j, field in enumerate(_HIST_COUNTERS):
                kept[mi, j] = hist[field]
    carray(_ptr_f64(block), (ctx[CTX.block],))[:] = carray(_ptr_f64(src), (ctx[CTX.block],))
    for mi in range(ctx[CTX.nmem]):
        if mems[mi, MEM.impl] != 0:
            hist = carray(_ptr_f64(block + 8 * mems[mi, MEM.ioff]), (HIST.size,))
            for j, field in enumerate(_HIST_COUNTERS):
                hist[field] = kept[mi, j]


@njit(**nk.NJIT_OPTIONS)
def _cold(ctx, ctxf, block):
    """Rest barycentric warm starts in every membrane's part of ``block``."""
    mems = carray(_ptr_i64(ctx[CTX.mems]), (ctx[CTX.nmem], MEM.size))
    bary = carray(_ptr_f64(ctx[CTX.floats] + 8 * CTXF.bary), (3, 3))
    for mi in range(ctx[CTX.nmem]):
        if mems[mi, MEM.kind] == nk.KIND_CLASSIC:
            na.cold_start(carray(_ptr_f64(block + 8 * mems[mi, MEM.stoff]), (mems[mi, MEM.stlen],)), bary)
        if mems[mi, MEM.impl] != 0:  # no history, no factor, no output (the counters stay)
            hist = carray(_ptr_f64(block + 8 * mems[mi, MEM.ioff]), (HIST.size,))
            hist[HIST.have] = hist[HIST.dt] = hist[HIST.time] = hist[HIST.out] = 0.0
        carray(_ptr_f64(block + 8 * mems[mi, MEM.dead]), (DEAD.size,))[:] = 0.0  # a new start may run again


@njit(**nk.NJIT_OPTIONS)
def _parent_wrench(ctx, memf, mptr, dptr, parent, aux_addr):
    """Apply the membrane-frame wrench at ``aux_addr`` (about the parent origin) to body ``parent``."""
    aux = carray(_ptr_f64(aux_addr), (AUX_SIZE,))
    xmat = carray(_ptr_f64(_word(dptr + ctx[CTX.xmat]) + 72 * parent), (9,))
    for r in range(3):  # world = R_parent R_membrane (membrane frame)
        fr, tr = 0.0, 0.0
        for c in range(3):
            rc = xmat[3 * r] * memf[MEMF.rot + c] + xmat[3 * r + 1] * memf[MEMF.rot + 3 + c]
            rc += xmat[3 * r + 2] * memf[MEMF.rot + 6 + c]
            fr += rc * aux[c]
            tr += rc * aux[3 + c]
        aux[6 + r], aux[9 + r] = fr, tr
    point = _word(dptr + ctx[CTX.xpos]) + 24 * parent
    _call_apply_ft(ctx[CTX.applyft], mptr, dptr, aux_addr + 48, aux_addr + 72, point, parent,
                   _word(dptr + ctx[CTX.qfrc]))  # fmt: skip


@njit(**nk.NJIT_OPTIONS)
def _host_forces(ctx, mptr, dptr, out):
    """``out (nv,)`` := the host's forces known at the passive stage (``runtime.python.host_forces.known_forces``).

    ``-mj_rne(flg_acc=0) + qfrc_applied + J^T xfrc_applied + qfrc_passive - qfrc_damper``; call it before any
    membrane adds to ``qfrc_passive``.
    """
    nv = ctx[CTX.nv]
    out[:] = 0.0
    _call_rne(ctx[CTX.rne], mptr, dptr, out.ctypes.data)
    applied = carray(_ptr_f64(_word(dptr + ctx[CTX.qfrcapp])), (nv,))
    passive = carray(_ptr_f64(_word(dptr + ctx[CTX.qfrc])), (nv,))
    damper = carray(_ptr_f64(_word(dptr + ctx[CTX.qfrcdamp])), (nv,))
    for j in range(nv):
        out[j] = applied[j] + passive[j] - damper[j] - out[j]
    xfrc_at, xipos_at = _word(dptr + ctx[CTX.xfrcapp]), _word(dptr + ctx[CTX.xipos])
    xfrc = carray(_ptr_f64(xfrc_at), (ctx[CTX.nbody], 6))
    for b in range(ctx[CTX.nbody]):
        wrenched = False
        for c in range(6):
            wrenched = wrenched or xfrc[b, c] != 0.0
        if wrenched:  # as MuJoCo's own accumulation: the wrench at the body's centre of mass
            _call_apply_ft(ctx[CTX.applyft], mptr, dptr, xfrc_at + 48 * b, xfrc_at + 48 * b + 24, xipos_at + 24 * b, b,
                           out.ctypes.data)  # fmt: skip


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
    qvel = carray(_ptr_f64(_word(dptr + ctx[CTX.qvel])), (ctx[CTX.nv],))
    qfrc = carray(_ptr_f64(_word(dptr + ctx[CTX.qfrc])), (ctx[CTX.nv],))
    n, m = mem[MEM.n], mem[MEM.m]
    target = carray(_ptr_i32(mem[MEM.target]), (n,))
    damped = ctx[CTX.dflags] < 0 or (carray(_ptr_i32(mptr + ctx[CTX.dflags]), (1,))[0] & _DAMPER) == 0
    beta = memf[MEMF.beta] if damped else 0.0  # mjDSBL_DAMPER: no membrane damping (runtime.host_settings)
    if pressure != 0.0 or beta > 0.0:
        if beta > 0.0:
            _gather_velocities(qvel, target, v)
        aux = carray(_ptr_f64(block + 8 * AUX_OFF), (AUX_SIZE,))
        aux[:6] = 0.0
        tri = carray(_ptr_i32(mem[MEM.tri]), (3, m))
        kv = carray(_ptr_f64(mem[MEM.kv]), (nk.KV_ROWS, m))
        dmat, center = memf[MEMF.d : MEMF.d + 9], memf[MEMF.center : MEMF.center + 3]
        add_loads(x, v, tri, kv, dmat, beta, pressure, center, target, qfrc, aux[:6])
        if pressure != 0.0 and mem[MEM.parent] >= 0:
            _parent_wrench(ctx, memf, mptr, dptr, mem[MEM.parent], block + 8 * AUX_OFF)
    if mem[MEM.damp] != 0 and damped:  # joint damping, explicit: between vertex and parent, no wrench
        damp = carray(_ptr_f64(mem[MEM.damp]), (n,))
        for i in range(n):
            q = target[i]
            if q >= 0:
                for c in range(3):
                    qfrc[q + c] -= damp[i] * qvel[q + c]


@njit(**nk.NJIT_OPTIONS)
def _vec(addr, n):
    """``(n,) int64`` at ``addr`` (an empty array for ``n = 0``)."""
    return carray(_ptr_i64(addr), (n,))


@njit(**nk.NJIT_OPTIONS)
def _lin(imp):
    """The step's linear solver tuple (:mod:`msmtn_mj.runtime.native.linear`) from its IMP row."""
    nsys, ns, envelope = imp[IMP.nsys], imp[IMP.nsuper], imp[IMP.solver] == 0
    return (imp[IMP.solver], _vec(imp[IMP.perm], nsys), _vec(imp[IMP.first], nsys if envelope else 0),
            _vec(imp[IMP.rowptr], nsys + 1 if envelope else 0), _vec(imp[IMP.sfirst], ns + 1 if ns else 0),
            _vec(imp[IMP.superptr], ns + 1 if ns else 0), _vec(imp[IMP.superrows], imp[IMP.nsuperrows]),
            _vec(imp[IMP.soff], ns + 1 if ns else 0), _vec(imp[IMP.updptr], ns + 1 if ns else 0),
            carray(_ptr_i64(imp[IMP.upd]), (imp[IMP.nupd], 4)), _vec(imp[IMP.relrow], imp[IMP.nrel]))  # fmt: skip


@njit(**nk.NJIT_OPTIONS)
def _implicit(ctx, ctxf, mem, mptr, dptr, x, v, tri, k, bary, st, block):
    """Add one membrane's backward-Euler effective forces (:func:`msmtn_mj.runtime.native.implicit.step`).

    A second call at the same ``d.time`` and state (``mj_forward`` before ``mj_step``) adds the same forces
    again and leaves the history alone. The history goes on only at the next step's time (``d.time`` plus
    the timestep, as ``mj_step`` adds it); any other time, or another state at the same time (a reset to new
    positions, the next initial state of a rollout), restarts it.
    """
    qvel = carray(_ptr_f64(_word(dptr + ctx[CTX.qvel])), (ctx[CTX.nv],))
    qfrc = carray(_ptr_f64(_word(dptr + ctx[CTX.qfrc])), (ctx[CTX.nv],))
    imp = carray(_ptr_i64(mem[MEM.impl]), (IMP.size,))
    n, m, nsys, size = mem[MEM.n], mem[MEM.m], imp[IMP.nsys], imp[IMP.envelope]
    target = carray(_ptr_i32(mem[MEM.target]), (n,))
    sidx = carray(_ptr_i32(imp[IMP.sidx]), (n,))
    off = block + 8 * mem[MEM.ioff]
    hist = carray(_ptr_f64(off), (HIST.size,))
    opts = carray(_ptr_f64(off + 8 * HIST.size), (OPT.size,))
    vecs_at = off + 8 * (HIST.size + OPT.size)
    vecs = carray(_ptr_f64(vecs_at), (VEC.size, nsys))
    pts = carray(_ptr_f64(vecs_at + 8 * VEC.size * nsys), (2, n, 3))
    values = carray(_ptr_f64(vecs_at + 8 * (VEC.size * nsys + 6 * n)), (size,))
    time = carray(_ptr_f64(dptr + ctx[CTX.time]), (1,))[0]
    h = carray(_ptr_f64(mptr + ctx[CTX.timestep]), (1,))[0]
    if not h > 0.0:  # MuJoCo refuses such a model too; add nothing rather than divide by zero
        return
    _gather_velocities(qvel, target, v)
    same = hist[HIST.out] != 0.0 and time == hist[HIST.time]
    for i in range(n):
        s = sidx[i]
        for c in range(3):
            if same and s >= 0 and (vecs[VEC.x, s + c] != x[i, c] or vecs[VEC.vel, s + c] != v[i, c]):
                same = False
    if not same:
        if hist[HIST.out] != 0.0 and time != hist[HIST.time] + h:  # not the next step (mj_step adds h exactly):
            hist[HIST.have] = hist[HIST.dt] = 0.0  # a reset, a jump in time, another state at the same time
        template = carray(_ptr_f64(imp[IMP.opts]), (OPT.size,))
        for j in range(OPT.size):
            opts[j] = template[j]
        opts[OPT.dt] = h
        cap = imp[IMP.rowcap]
        crow = carray(_ptr_f64(vecs_at + 8 * (VEC.size * nsys + 6 * n + size)), (cap, CROW.size))
        sysmap = carray(_ptr_i32(imp[IMP.sysmap]), (ctx[CTX.nv],))
        qacc = carray(_ptr_f64(_word(dptr + ctx[CTX.qacc])), (ctx[CTX.nv],))  # the previous step's
        ncrow, left_out = nc.read_rows(ctx, dptr, qvel, qacc, sysmap, crow)
        hist[HIST.dropped_rows] += left_out
        host = carray(_ptr_f64(block + 8 * HOST_OFF), (ctx[CTX.nv],))
        for i in range(n):
            q, s = target[i], sidx[i]
            if q >= 0 and s >= 0:
                for c in range(3):
                    vecs[VEC.known, s + c] = host[q + c]
        ni.step(
            x, v, tri, k, bary, st, mem[MEM.kind], ctx[CTX.steps], ctxf[CTXF.tol], ctx[CTX.maxiter],
            carray(_ptr_f64(imp[IMP.kv]), (nk.KV_ROWS, m)), carray(_ptr_f64(imp[IMP.dmat]), (9,)),
            carray(_ptr_f64(imp[IMP.mass]), (nsys,)), sidx, _lin(imp),
            carray(_ptr_i64(imp[IMP.pos]), (m, 9, 9)), carray(_ptr_i64(imp[IMP.diag]), (nsys,)), values, vecs, pts,
            carray(_ptr_f64(block), (nk.BUF_ROWS * nk.CHUNK,)), hist, opts, crow, ncrow,
        )  # fmt: skip
        hist[HIST.time], hist[HIST.out] = time, 1.0
    for i in range(n):
        q, s = target[i], sidx[i]
        if q >= 0:
            for c in range(3):
                qfrc[q + c] += vecs[VEC.feff, s + c]


@njit(**nk.NJIT_OPTIONS)
def _membranes(ctx, ctxf, mptr, dptr, block, time):
    """Add every membrane's forces for ``mjData`` ``dptr`` using the slot ``block``.

    With the checks on (``ctx[CTX.checks]``), a membrane whose positions are not finite or exploding, or whose
    triangles are collapsed or stretched, adds nothing; one whose forces turn out non-finite, whose slaves
    cannot be placed or whose implicit step cannot be evaluated has what it added undone. Either records an
    offence (:func:`_offend`); from then on the membrane adds nothing on this ``mjData`` until a cold start.
    """
    qpos = carray(_ptr_f64(_word(dptr + ctx[CTX.qpos])), (ctx[CTX.nq],))
    qfrc = carray(_ptr_f64(_word(dptr + ctx[CTX.qfrc])), (ctx[CTX.nv],))
    mems = carray(_ptr_i64(ctx[CTX.mems]), (ctx[CTX.nmem], MEM.size))
    memf = carray(_ptr_f64(ctx[CTX.memf]), (ctx[CTX.nmem], MEMF.size))
    pressure = carray(_ptr_f64(ctx[CTX.pressure]), (ctx[CTX.nmem],))
    bary = carray(_ptr_f64(ctx[CTX.floats] + 8 * CTXF.bary), (3, 3))
    buf = carray(_ptr_f64(block), (nk.BUF_ROWS * nk.CHUNK,))
    checks = ctx[CTX.checks] != 0
    lim_area2, lim_stretch2, lim_small2 = ctxf[CTXF.area2], ctxf[CTXF.stretch2], ctxf[CTXF.stretch2_small]
    repaired = 0
    failed = 0
    if ctx[CTX.rne] != 0:  # an implicit membrane: the host's known forces, before any membrane adds its own
        _host_forces(ctx, mptr, dptr, carray(_ptr_f64(block + 8 * HOST_OFF), (ctx[CTX.nv],)))
    for mi in range(ctx[CTX.nmem]):
        row = mems[mi]
        if carray(_ptr_f64(block + 8 * row[MEM.dead]), (1,))[0] != 0.0:  # its guard, or RK4 under implicit
            continue
        m, n, kind = row[MEM.m], row[MEM.n], row[MEM.kind]
        tri = carray(_ptr_i32(row[MEM.tri]), (3, m))
        k = carray(_ptr_f64(row[MEM.k]), (row[MEM.rows], m))
        base = carray(_ptr_f64(row[MEM.base]), (n, 3))
        qadr = carray(_ptr_i32(row[MEM.qadr]), (n,))
        target = carray(_ptr_i32(row[MEM.target]), (n,))
        x = carray(_ptr_f64(block + 8 * row[MEM.xoff]), (n, 3))
        st = carray(_ptr_f64(block + 8 * row[MEM.stoff]), (row[MEM.stlen],))
        guard = carray(_ptr_f64(row[MEM.guard]), (4, m))
        save = carray(_ptr_f64(block + 8 * row[MEM.save]), (n, 3))
        rest = carray(_ptr_f64(row[MEM.rest]), (n, 3))
        if _positions(qpos, base, qadr, x, rest, memf[mi], checks) > 0:
            reason, vertex, value = _bad_vertex(x, rest, memf[mi])
            _offend(ctx, block, row, mi, reason, vertex, time, value)
            continue
        if checks:
            green = kind == nk.KIND_GREEN or kind == nk.KIND_GREEN_TF or kind == nk.KIND_RUBBER  # finite strain
            if _bad_triangles(x, tri, guard, lim_area2, lim_stretch2 if green else lim_small2) > 0:
                reason, t, value = _bad_triangle(x, tri, guard, lim_area2)
                _offend(ctx, block, row, mi, reason, t, time, value)
                continue
            _save(qfrc, target, save)
        v = carray(_ptr_f64(block + 8 * row[MEM.voff]), (n, 3))
        fail, worst, infeasible, runaway, energy = 0, 0.0, 0.0, 0.0, 0.0
        if row[MEM.impl] != 0:
            hist = carray(_ptr_f64(block + 8 * row[MEM.ioff]), (HIST.size,))
            before, negative = hist[HIST.infeasible_starts], hist[HIST.negative_energy]
            _implicit(ctx, ctxf, row, mptr, dptr, x, v, tri, k, bary, st, block)
            infeasible = hist[HIST.infeasible_starts] - before
            runaway, energy = hist[HIST.negative_energy] - negative, hist[HIST.energy]
        elif kind != nk.KIND_NONE:
            _, rep, fail, worst = na.accumulate(
                x, tri, k, bary, st, kind, ctx[CTX.steps], ctxf[CTXF.tol], ctx[CTX.maxiter], target, qfrc, buf
            )
            repaired += rep
            failed += fail
        p = nvol.law_pressure(ctx[CTX.volume], mi, x, tri, pressure[mi])  # a volume law's, else the set one
        _loads(ctx, row, memf[mi], p, mptr, dptr, x, v, block)
        if checks:
            reason, element, value = 0, -1, 0.0
            if fail > 0 and not worst <= ctxf[CTXF.accept]:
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
def _integrator(ctx, mptr, block, time):
    """Stop the implicit membranes when the model's integrator is no longer Euler or implicitfast.

    ``ctx[CTX.integ]``: the offset of ``opt.integrator`` in ``mjModel``, ``-1`` when no membrane is implicit.
    """
    if ctx[CTX.integ] < 0:
        return
    integ = carray(_ptr_i32(mptr + ctx[CTX.integ]), (1,))[0]
    if integ == _EULER or integ == _IMPLICITFAST:
        return
    mems = carray(_ptr_i64(ctx[CTX.mems]), (ctx[CTX.nmem], MEM.size))
    for mi in range(ctx[CTX.nmem]):
        row = mems[mi]
        if row[MEM.impl] != 0 and carray(_ptr_f64(block + 8 * row[MEM.dead]), (1,))[0] == 0.0:
            _offend(ctx, block, row, mi, R_INTEGRATOR, 0, time, float(integ))


@njit(**nk.NJIT_OPTIONS)
def passive(mptr, dptr, ctx_addr):
    """One installed context: add its membranes' forces if ``mptr`` is its model."""
    ctx = carray(_ptr_i64(ctx_addr), (CTX.size,))
    if ctx[CTX.enabled] == 0 or mptr != ctx[CTX.model]:
        return
    ctxf = carray(_ptr_f64(ctx[CTX.floats]), (CTXF.size,))
    stats = ctx[CTX.stats]  # counters in the order of STATS
    _atomic_add(stats + 8 * STAT.calls, 1)
    rep, fail = 0, 0
    slot, new = _claim_slot(ctx, dptr)
    time = carray(_ptr_f64(dptr + ctx[CTX.time]), (1,))[0]
    if slot >= 0:
        mem = carray(_ptr_i64(ctx[CTX.slotmem]), (ctx[CTX.nslot],))
        last = carray(_ptr_f64(ctx[CTX.slottime]), (ctx[CTX.nslot],))
        if new:
            mem[slot] = _calloc(ctx[CTX.calloc], ctx[CTX.block], 8)
        block = mem[slot]
        if block == 0:
            slot = -1
        else:
            jump = new or time < last[slot]
            ahead = False  # a state set ahead of this slot's next step (implicit membranes only keep a history)
            if ctx[CTX.rne] != 0:
                ahead = time > last[slot] + carray(_ptr_f64(mptr + ctx[CTX.timestep]), (1,))[0]
            src = _continued(ctx, mptr, dptr, slot, time) if jump or ahead else -1
            if src >= 0:  # a copy of another mjData's state: its warm starts, history and records go on here
                _atomic_add(stats + 8 * STAT.continued, 1)
                _continue_block(ctx, block, mem[src])
                _start(block, carray(_ptr_f64(_word(dptr + ctx[CTX.qpos])), (ctx[CTX.nq],)), time, dptr)
                if not new:
                    _forget(ctx, dptr)
            elif jump:
                _atomic_add(stats + 8 * STAT.cold_starts, 1)
                _cold(ctx, ctxf, block)
                _start(block, carray(_ptr_f64(_word(dptr + ctx[CTX.qpos])), (ctx[CTX.nq],)), time, dptr)
                if not new:
                    _forget(ctx, dptr)
        if slot >= 0:
            last[slot] = time
            _integrator(ctx, mptr, block, time)
            rep, fail = _membranes(ctx, ctxf, mptr, dptr, block, time)
    if slot < 0:
        _atomic_add(stats + 8 * STAT.no_slot, 1)
        tmp = np.zeros(ctx[CTX.block])
        _cold(ctx, ctxf, tmp.ctypes.data)
        _start(tmp.ctypes.data, carray(_ptr_f64(_word(dptr + ctx[CTX.qpos])), (ctx[CTX.nq],)), time, dptr)
        _integrator(ctx, mptr, tmp.ctypes.data, time)
        rep, fail = _membranes(ctx, ctxf, mptr, dptr, tmp.ctypes.data, time)
    _atomic_add(stats + 8 * STAT.repaired, rep)
    _atomic_add(stats + 8 * STAT.failed, fail)


@njit(**nk.NJIT_OPTIONS)
def dispatch(mptr, dptr, reg_addr):
    """Body of the cfunc: chain the callback installed before, then run every registered context."""
    if reg_addr == 0:
        return
    reg = carray(_ptr_i64(reg_addr), (REG.size,))
    if reg[REG.prev] != 0:
        _call_passive(reg[REG.prev], mptr, dptr)
    for i in range(reg[REG.n]):
        passive(mptr, dptr, reg[REG.ctx + i])
