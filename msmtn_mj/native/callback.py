"""A native MuJoCo passive callback (numba ``cfunc``) that adds membrane forces without Python per step.

**Why one module** (about 1,250 lines): it holds the cfunc's body (slots, loads, the implicit glue, dispatch) and
:class:`NativeForces`, the context that packs the records that body reads; both follow the record layout of
:mod:`msmtn_mj.native.layout` and the same block layout of a slot, so they change together. The guard's checks
are in :mod:`msmtn_mj.native.guard`, the LLVM intrinsics in :mod:`msmtn_mj.native.intrinsics`, the membrane
bindings in :mod:`msmtn_mj.native.binding`.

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
(``benchmarks/native_speed.py --checks``), with the limits of :mod:`msmtn_mj.dynamics.policy` (the Python guard's):
coordinates non-finite or a vertex deformed by more than :data:`EXPLODE_DIAMETERS` mesh diameters about the
membrane's centroid (a falling sheet is fine), triangles collapsed below
:data:`msmtn_mj.dynamics.divergence.COLLAPSED_AREA_RATIO` of their rest area or with an edge at the model's
:func:`~msmtn_mj.dynamics.policy.max_edge_stretch` times its rest length, non-finite forces, slaves that cannot be
placed, and implicit steps that start where their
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
import warnings

import llvmlite.binding as llb
import mujoco
import numpy as np
from llvmlite import ir
from numba import carray, cfunc, njit, types
from numba.extending import intrinsic

from msmtn_mj.dynamics import cause as causes
from msmtn_mj.dynamics import host_settings, policy
from msmtn_mj.dynamics.contact_coupling import check_contact_coupling
from msmtn_mj.dynamics.divergence import COLLAPSED_AREA_RATIO, DivergenceError, warning_error, watch_of
from msmtn_mj.elastic.forces import SLAVE_ACCEPT_TOL
from msmtn_mj.native import constraints as nc
from msmtn_mj.native import implicit as ni
from msmtn_mj.native import kernels as nk
from msmtn_mj.native import volume as nvol
from msmtn_mj.native.abi import (
    _libc_calloc,
    constraint_offsets,
    free_blocks,
    mjdata_offsets,
    mjmodel_option_int_offset,
    mjmodel_timestep_offset,
    mujoco_function,
)
from msmtn_mj.native.binding import Binding, _finite, binding_from_membrane
from msmtn_mj.native.guard import (
    _STRETCH_SLACK,
    EXPLODE_DIAMETERS,
    MAX_EDGE_STRETCH,
    MAX_EDGE_STRETCH_SMALL_STRAIN,
    R_IMPLICIT,
    R_INTEGRATOR,
    R_NAN_F,
    R_RUNAWAY,
    R_SLAVES,
    REASONS,
    START_OFF,
    _bad_triangle,
    _bad_triangles,
    _bad_vertex,
    _forget,
    _guard_table,
    _nonfinite_force,
    _offend,
    _positions,
    _restore,
    _save,
    _start,
    _worst_triangle,
)  # fmt: skip
from msmtn_mj.native.intrinsics import (
    _address,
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
)  # fmt: skip
from msmtn_mj.native.layout import (
    CROW,
    CTX,
    CTXF,
    DEAD,
    FAIL,
    FAILF,
    HIST,
    IMP,
    MEM,
    MEMF,
    OPT,
    REG,
    START,
    STAT,
    VEC,
    pack,
)

_IMPLICIT_INTEGRATORS = (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
_EULER, _IMPLICITFAST = (int(i) for i in _IMPLICIT_INTEGRATORS)
_DAMPER = int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
#: Linker symbol holding the registry's address (:data:`msmtn_mj.native.layout.REG`).
SYMBOL = "msmtn_mj_native_registry"
_REGISTRY = np.zeros(REG.size, dtype=np.int64)
_CELL = np.array([_REGISTRY.ctypes.data], dtype=np.int64)
_STATE: dict = {"previous": None, "contexts": []}  # the Python objects behind the registry
# A block starts with the kernel scratch, then AUX_SIZE floats: membrane-frame wrench (6), world force, torque;
# then the slot's start record (START, at guard.START_OFF); then, with an implicit membrane, the host's known forces
# (nv floats, :func:`_host_forces`) at HOST_OFF.
AUX_OFF, AUX_SIZE = nk.BUF_ROWS * nk.CHUNK, 12
if START_OFF != AUX_OFF + AUX_SIZE:  # guard.py writes the start record there
    raise ImportError("msmtn_mj.native.guard.START_OFF does not follow the block's AUX floats")
HOST_OFF = START_OFF + START.size
#: Statistics counters (:data:`msmtn_mj.native.layout.STAT`): calls on the model, triangles re-solved, slaves
#: left unconverged, cold starts, calls without a free slot.
STATS = STAT._fields[:-1]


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
def _cold(ctx, ctxf, block):
    """Rest barycentric warm starts in every membrane's part of ``block``."""
    mems = carray(_ptr_i64(ctx[CTX.mems]), (ctx[CTX.nmem], MEM.size))
    bary = carray(_ptr_f64(ctx[CTX.floats] + 8 * CTXF.bary), (3, 3))
    for mi in range(ctx[CTX.nmem]):
        if mems[mi, MEM.kind] == nk.KIND_CLASSIC:
            nk.cold_start(carray(_ptr_f64(block + 8 * mems[mi, MEM.stoff]), (mems[mi, MEM.stlen],)), bary)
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
    """``out (nv,)`` := the host's forces known at the passive stage (:func:`msmtn_mj.scene.host_forces.known_forces`).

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
    beta = memf[MEMF.beta] if damped else 0.0  # mjDSBL_DAMPER: no membrane damping (dynamics.host_settings)
    if pressure != 0.0 or beta > 0.0:
        if beta > 0.0:
            _gather_velocities(qvel, target, v)
        aux = carray(_ptr_f64(block + 8 * AUX_OFF), (AUX_SIZE,))
        aux[:6] = 0.0
        tri = carray(_ptr_i32(mem[MEM.tri]), (3, m))
        kv = carray(_ptr_f64(mem[MEM.kv]), (nk.KV_ROWS, m))
        dmat, center = memf[MEMF.d : MEMF.d + 9], memf[MEMF.center : MEMF.center + 3]
        nk.add_loads(x, v, tri, kv, dmat, beta, pressure, center, target, qfrc, aux[:6])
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
    """The step's linear solver tuple (:mod:`msmtn_mj.native.linear`) from its IMP row."""
    nsys, ns, envelope = imp[IMP.nsys], imp[IMP.nsuper], imp[IMP.solver] == 0
    return (imp[IMP.solver], _vec(imp[IMP.perm], nsys), _vec(imp[IMP.first], nsys if envelope else 0),
            _vec(imp[IMP.rowptr], nsys + 1 if envelope else 0), _vec(imp[IMP.sfirst], ns + 1 if ns else 0),
            _vec(imp[IMP.superptr], ns + 1 if ns else 0), _vec(imp[IMP.superrows], imp[IMP.nsuperrows]),
            _vec(imp[IMP.soff], ns + 1 if ns else 0), _vec(imp[IMP.updptr], ns + 1 if ns else 0),
            carray(_ptr_i64(imp[IMP.upd]), (imp[IMP.nupd], 4)), _vec(imp[IMP.relrow], imp[IMP.nrel]))  # fmt: skip


@njit(**nk.NJIT_OPTIONS)
def _implicit(ctx, ctxf, mem, mptr, dptr, x, v, tri, k, bary, st, block):
    """Add one membrane's backward-Euler effective forces (:func:`msmtn_mj.native.implicit.step`).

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
            _, rep, fail, worst = nk.accumulate(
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
        elif new or time < last[slot]:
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


#: Relative slave residual above which the callback re-solves a slave after its Newton steps. One step from
#: the previous call's solution leaves about (strain change per call)^2.
CALLBACK_TOL = 1e-9
#: Most MjData with their own warm start and implicit history per installed callback (more run cold: correct but
#: slower, and an implicit step then loses the history that corrects its lagged forces, which check() warns of).
#: A slot costs 3 words until its MjData first calls (its block is allocated then).
MAX_DATA = 1024
#: Attribute of a :class:`msmtn_mj.scene.callback.Membrane` handle while native contexts run it: a list of ``(1,)``
#: float64 arrays (one per context, the cell its callback reads) that the handle's ``pressure`` setter writes,
#: ``for cell in getattr(self, PRESSURE_CELLS, ()): cell[0] = value``, as :class:`msmtn_mj.scene.callback.Membrane`
#: does; a handle whose setter does not is refused at install (its pressure changes would not reach the cfunc).
PRESSURE_CELLS = "pressure_cells"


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
    ``benchmarks/native_speed.py --checks``), with the policy's limits (:mod:`msmtn_mj.dynamics.policy`):
    non-finite coordinates or a vertex deformed by more than :data:`EXPLODE_DIAMETERS` mesh diameters about the
    membrane's centroid, collapsed triangles (area below
    :data:`msmtn_mj.dynamics.divergence.COLLAPSED_AREA_RATIO` of the rest area), edges stretched to the model's
    :func:`~msmtn_mj.dynamics.policy.max_edge_stretch` times their rest length, non-finite forces, slaves that
    cannot be placed (the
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
        self._laws = np.zeros(len(self.bindings), dtype=np.int64)  # volume-law cell addresses (native.volume)
        self._fail = np.zeros(FAIL.size, dtype=np.int64)
        self._failf = np.zeros(FAILF.size)
        self._installed = False
        self._asleep = {}  # tree id -> sleep policy before entering (host_settings.keep_awake)
        self._warned_no_slot = False
        self._watches = {}  # MjData address -> StateWatch of check(data)

    def _host_kinds(self) -> dict:
        """What :mod:`msmtn_mj.dynamics.host_settings` checks of these membranes."""
        imp = [b for b in self.bindings if b.implicit is not None]
        return {"flex": [b.name for b in self.bindings if b.kind == nk.KIND_NONE],
                "implicit_damped": [b.name for b in imp if float(b.implicit.opts[OPT.alpha]) > 0.0],
                "implicit": bool(imp)}  # fmt: skip

    def _replaced(self) -> bool:
        """Whether the passive callback was replaced by one that does not chain this context's cfunc."""
        ours = make_callback().ctypes
        return not host_settings.chain_holds(mujoco.get_mjcb_passive(), lambda node: node is ours)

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
        implicit = any(b.implicit is not None for b in self.bindings)
        rows, floats, block = [], [], HOST_OFF + (self.model.nv if implicit else 0)
        for b in self.bindings:
            nat, n, m = b.native, len(b.base), b.triangles.shape[1]
            xoff, voff, stoff = block, block + 3 * n, block + 6 * n
            stlen = nk.st_size(m) if b.kind == nk.KIND_CLASSIC else 0
            block = stoff + stlen
            k = nat.constants if nat is not None else np.zeros((1, 1))
            damp = 0 if b.mass_damping is None else b.mass_damping.ctypes.data
            imp, ioff = self._implicit_row(b), block
            if imp is not None:
                block += HIST.size + OPT.size + VEC.size * imp[IMP.nsys] + 6 * n + imp[IMP.envelope]
                block += imp[IMP.rowcap] * CROW.size
            rest, table = _guard_table(self.model, b)
            rest = np.ascontiguousarray(rest, dtype=np.float64)
            self._guards.append((table, rest))
            save, dead = block, block + 3 * n
            block = dead + DEAD.size
            rows.append(pack(
                MEM, tri=b.triangles.ctypes.data, m=m, k=k.ctypes.data, rows=k.shape[0], kind=b.kind, n=n,
                base=b.base.ctypes.data, qadr=b.qadr.ctypes.data, target=b.dofadr.ctypes.data, xoff=xoff, stoff=stoff,
                stlen=stlen, damp=damp, kv=b.strain.ctypes.data, parent=b.parent, voff=voff,
                impl=0 if imp is None else imp.ctypes.data, ioff=ioff, guard=table.ctypes.data, save=save, dead=dead,
                rest=rest.ctypes.data,
            ))  # fmt: skip
            centroid = rest.mean(axis=0) if n else np.zeros(3)
            diameter = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0))) if n else 0.0
            bound = EXPLODE_DIAMETERS * max(diameter, np.finfo(float).tiny)
            floats.append(pack(MEMF, np.float64, beta=b.beta, d=b.D, center=b.center, rot=b.rotation,
                               centroid=centroid, bound=bound))  # fmt: skip
        self._mems = np.array(rows, dtype=np.int64).reshape(-1, MEM.size)
        self._memf = np.ascontiguousarray(np.array(floats, dtype=np.float64).reshape(-1, MEMF.size))
        self._keys = np.zeros(self.max_data, dtype=np.int64)
        self._slotmem = np.zeros(self.max_data, dtype=np.int64)
        self._slottime = np.zeros(self.max_data)
        self._stats = np.zeros(len(STATS), dtype=np.int64)
        natives = [b.native for b in self.bindings if b.native is not None]
        self._ctxf = pack(
            CTXF, np.float64, tol=self.tol, bary=natives[0].bary if natives else np.zeros((3, 3)),
            area2=COLLAPSED_AREA_RATIO**2, stretch2=MAX_EDGE_STRETCH**2 * (1.0 - _STRETCH_SLACK),
            stretch2_small=MAX_EDGE_STRETCH_SMALL_STRAIN**2 * (1.0 - _STRETCH_SLACK), accept=SLAVE_ACCEPT_TOL,
        )  # fmt: skip
        self._fail[:], self._failf[:] = 0, 0.0
        apply_ft = mujoco_function("mj_applyFT") if implicit or any(b.parent >= 0 for b in self.bindings) else 0
        self._ctx = pack(
            CTX, model=self.model._address, qpos=off["qpos"], qfrc=off["qfrc_passive"], time=off["time"],
            nq=self.model.nq, nv=self.model.nv, nmem=len(rows), mems=self._mems.ctypes.data, nslot=self.max_data,
            keys=self._keys.ctypes.data, slotmem=self._slotmem.ctypes.data, slottime=self._slottime.ctypes.data,
            calloc=_libc_calloc(), stats=self._stats.ctypes.data, block=block, steps=self.steps, maxiter=self.max_iter,
            enabled=1, floats=self._ctxf.ctypes.data, qvel=off["qvel"], xpos=off["xpos"], xmat=off["xmat"],
            **self._constraint_context(),
            applyft=apply_ft, rne=mujoco_function("mj_rne") if implicit else 0, nbody=self.model.nbody,
            pressure=self._pressure.ctypes.data, memf=self._memf.ctypes.data, volume=self._laws.ctypes.data,
            timestep=self._timestep_offset(), checks=int(self.checks), fail=self._fail.ctypes.data,
            failf=self._failf.ctypes.data, dflags=mjmodel_option_int_offset("disableflags"),
            integ=mjmodel_option_int_offset("integrator") if implicit else -1,
        )  # fmt: skip

    def _timestep_offset(self) -> int:
        """Offset of ``opt.timestep`` in ``mjModel`` (0 when no membrane is implicit: then it is not read)."""
        if all(b.implicit is None for b in self.bindings):
            return 0
        off = mjmodel_timestep_offset()
        if ctypes.c_double.from_address(self.model._address + off).value != self.model.opt.timestep:
            raise RuntimeError("mjModel.opt.timestep is not where it was found on the probe models")
        return off

    def _constraint_context(self) -> dict[str, int]:
        """The CTX fields of MuJoCo's constraint arrays (:func:`msmtn_mj.native.abi.constraint_offsets`).

        All 0 without an implicit membrane (nothing reads them then).
        """
        names = {"qacc": "qacc", "efcmargin": "efc_margin", "nefc": "nefc", "efctype": "efc_type",
                 "efcid": "efc_id", "rownnz": "efc_J_rownnz", "rowadr": "efc_J_rowadr", "colind": "efc_J_colind",
                 "efcj": "efc_J", "efcpos": "efc_pos", "efcr": "efc_R", "kbip": "efc_KBIP", "qfrcapp": "qfrc_applied",
                 "xfrcapp": "xfrc_applied", "xipos": "xipos", "qfrcdamp": "qfrc_damper"}  # fmt: skip
        if not any(b.implicit is not None for b in self.bindings):
            return dict.fromkeys([*names, "nefc64", "sparse"], 0)
        off = constraint_offsets()
        out = {key: off[field] for key, field in names.items()}
        return out | {"nefc64": int(off["nefc_bytes"] == 8), "sparse": int(mujoco.mj_isSparse(self.model))}

    def _implicit_row(self, b: Binding) -> np.ndarray | None:
        """The :data:`~msmtn_mj.native.layout.IMP` row of an implicit binding (kept alive by this context).

        ``None`` for an explicit one.
        """
        if b.implicit is None:
            return None
        st, env = b.implicit, b.implicit.envelope
        sysmap = np.full(self.model.nv, -1, dtype=np.int32)  # MuJoCo dof -> system index
        free = st.sidx >= 0
        sysmap[(b.dofadr[free, None] + np.arange(3)).ravel()] = (st.sidx[free, None] + np.arange(3)).ravel()
        kind, perm, first, rowptr, sfirst, superptr, superrows, soff, updptr, upd, relrow = st.lin
        row = pack(
            IMP, mass=st.mass.ctypes.data, sidx=st.sidx.ctypes.data, pos=env.pos.ctypes.data,
            diag=env.diag.ctypes.data, opts=st.opts.ctypes.data, kv=st.kv.ctypes.data, dmat=st.dmat.ctypes.data,
            nsys=len(st.mass), envelope=env.size, sysmap=sysmap.ctypes.data, rowcap=st.max_rows,
            solver=kind, perm=perm.ctypes.data, first=first.ctypes.data, rowptr=rowptr.ctypes.data,
            sfirst=sfirst.ctypes.data, superptr=superptr.ctypes.data, superrows=superrows.ctypes.data,
            soff=soff.ctypes.data, updptr=updptr.ctypes.data, upd=upd.ctypes.data, relrow=relrow.ctypes.data,
            nsuper=max(len(sfirst) - 1, 0), nsuperrows=len(superrows), nupd=len(upd), nrel=len(relrow),
        )  # fmt: skip
        self._imps.append((row, sysmap))
        return row

    def implicit_stats(self) -> dict:
        """The implicit steps' counters (:data:`msmtn_mj.native.implicit.STAT_NAMES`), summed; and per membrane.

        Over every ``mjData`` slot and implicit membrane, while installed (the slots are freed on exit). Also
        ``"solver"``: ``{membrane: its linear solver}`` (:mod:`msmtn_mj.native.linear`) and ``"memory_mb"``:
        ``{membrane: its step's state per mjData, MiB}``.
        """
        total = dict.fromkeys(ni.STAT_NAMES, 0)
        for block in self._slotmem:
            for row in self._mems:
                if block and row[MEM.impl]:
                    hist = np.frombuffer(ctypes.string_at(int(block) + 8 * int(row[MEM.ioff]), 8 * HIST.size))
                    for name, value in ni.stats_of(hist).items():
                        total[name] += value
        steps = {b.name: b.implicit for b in self.bindings if b.implicit is not None}
        total["solver"] = {name: step.solver for name, step in steps.items()}
        total["memory_mb"] = {name: step.memory_bytes() / 2**20 for name, step in steps.items()}
        return total

    def _refuse_unwired(self) -> None:
        """Refuse a handle whose ``pressure`` setter does not write :data:`PRESSURE_CELLS` (``ValueError``)."""
        for b in self.bindings:
            mem = b.membrane
            if mem is not None and isinstance(getattr(type(mem), "pressure", None), property):
                if not _setter_writes_cells(mem):
                    raise ValueError(
                        f"membrane {b.name!r}: the pressure setter of its handle class {type(mem).__name__} does not "
                        f"write {PRESSURE_CELLS!r}, so pressure changes would not reach the native callback; keep "
                        "msmtn_mj.scene.callback.Membrane's setter (call it from an override)"
                    )

    def _attach(self) -> None:
        """Take the bound handles' pressures and give their setters this context's cells to write."""
        for i, b in enumerate(self.bindings):
            mem = b.membrane
            if mem is None:
                continue
            self._pressure[i] = mem.pressure
            mem._dt_limit = None  # the likely cause's estimate, for this model's settings now
            mem.__dict__.setdefault(PRESSURE_CELLS, []).append(self._pressure[i : i + 1])
            nvol.attach(self._laws, i, mem)

    def _detach(self) -> None:
        for b in self.bindings:
            cells = b.membrane.__dict__.get(PRESSURE_CELLS, []) if b.membrane is not None else []
            cells[:] = [c for c in cells if c.base is not self._pressure]
            nvol.detach(self._laws, b.membrane)

    def __enter__(self) -> "NativeForces":
        if self._installed:
            raise ValueError("this NativeForces is already installed")
        host_settings.refuse(self.model, **self._host_kinds(),
                    damped=[b.name for b in self.bindings if _damped(b)],
                    elastic=[b.name for b in self.bindings if b.kind != nk.KIND_NONE])  # fmt: skip
        if len(_STATE["contexts"]) >= REG.size - REG.ctx:
            raise ValueError(f"at most {REG.size - REG.ctx} native contexts can be installed at once")
        self._refuse_installed()
        if self.check_timestep:
            for b in self.bindings:
                if b.membrane is not None:
                    check_contact_coupling(self.model, [b.membrane], implicit=b.implicit is not None)
            handles = [b.membrane for b in self.bindings if b.membrane is not None and b.implicit is None]
            if handles:
                from msmtn_mj.dynamics.stability import check_timestep

                check_timestep(self.model, handles)
        self._refuse_unwired()
        nvol.check(self.bindings, self.model.opt.timestep)  # the volume laws, before anything is installed
        self._context()
        self._warned_no_slot, self._watches, self._host_seen = False, {}, None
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
            _REGISTRY[REG.prev] = 0 if current is None else ctypes.cast(current, ctypes.c_void_p).value
        self._attach()
        _disable_autoreset(self.model)
        bodies = [self.model.dof_bodyid[b.dofadr[b.dofadr >= 0]] for b in self.bindings]
        self._asleep = host_settings.keep_awake(self.model, np.concatenate(bodies or [np.zeros(0, dtype=int)]))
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

    def __exit__(self, exc_type=None, exc=None, tb=None) -> None:
        """Remove this context, in any order; the last one out restores the callback installed before the first.

        Then, when the block ended without an exception, raise the guard's first offence (:meth:`check`).

        Raises:
            ValueError: the context is not entered (left twice, or never entered).
            msmtn_mj.dynamics.divergence.DivergenceError: the callback recorded an offence.
        """
        if not self._installed or self not in _STATE["contexts"]:
            raise ValueError("this NativeForces is not installed: it was left already (or never entered)")
        self._warn_no_slot()
        late = None  # what a change of MuJoCo's settings or callback since entering broke
        if self._replaced():
            late = host_settings.CallbackReplacedError(
                host_settings.replaced_message(mujoco.get_mjcb_passive(), "native membranes")
            )
        else:
            try:
                host_settings.check(self.model, **self._host_kinds(), autoreset_off=True)
            except host_settings.HostSettingError as err:
                late = err
        self._ctx[CTX.enabled] = 0
        _STATE["contexts"].remove(self)
        _sync_registry()
        self._detach()
        free_blocks(self._slotmem)
        self._slotmem[:] = 0
        self._installed = False
        _restore_autoreset(self.model)
        host_settings.restore_sleep(self.model, self._asleep)
        if not _STATE["contexts"] and mujoco.get_mjcb_passive() is make_callback().ctypes:
            mujoco.set_mjcb_passive(_STATE["previous"])
            _STATE["previous"] = None
            _REGISTRY[REG.prev] = 0
        elif not _STATE["contexts"] and isinstance(late, host_settings.CallbackReplacedError):  # the other one stays
            _STATE["previous"] = None
            _REGISTRY[REG.prev] = 0
        # Else a callback installed over ours may still chain it: it stays valid, chaining the previous one.
        if exc_type is None:
            self.check()
            if late is not None:
                raise late
        elif isinstance(exc, mujoco.FatalError) and self.failure() is not None:  # MuJoCo failed after divergence
            try:
                self.check()
            except DivergenceError as err:
                raise err from exc

    def failure(self) -> dict | None:
        """The first offence the callback recorded, ``None`` if none.

        Returns:
            ``{"reason", "membrane", "triangle", "vertex", "time", "value", "count"}``: the
            :class:`~msmtn_mj.dynamics.divergence.DivergenceError` reason, the membrane's name, the triangle (for a
            vertex offence, the first one holding the vertex) and the vertex (``None`` for a triangle offence),
            ``d.time``, the value :data:`REASONS` describes, and the number of offences recorded so far (all membranes,
            all ``mjData``).
        """
        if self._fail[FAIL.state] != 2:
            return None
        reason, is_vertex, _ = REASONS[int(self._fail[FAIL.reason])]
        b = self.bindings[int(self._fail[FAIL.membrane])]
        element = int(self._fail[FAIL.element])
        vertex, triangle = (element, None) if is_vertex else (None, element)
        if is_vertex and element >= 0:
            holding = np.flatnonzero((b.triangles == element).any(axis=0))
            triangle = int(holding[0]) if holding.size else None
        return {"reason": reason, "membrane": b.name, "triangle": triangle, "vertex": vertex,
                "time": float(self._failf[FAILF.time]), "value": float(self._failf[FAILF.value]),
                "count": int(self._fail[FAIL.count]), "data": int(self._fail[FAIL.data]),
                "start_time": float(self._failf[FAILF.start_time])}  # fmt: skip

    def clear_failure(self) -> None:
        """Forget the recorded offence (after handling it, e.g. resetting the data); the next one is recorded.

        The membranes that stopped on an offence act again on every ``mjData`` (call it while no step runs).
        """
        self._fail[:], self._failf[:] = 0, 0.0
        for block in self._slotmem:
            for row in self._mems:
                if block:
                    ctypes.memset(int(block) + 8 * int(row[MEM.dead]), 0, 8 * DEAD.size)

    def check(self, data: mujoco.MjData | None = None, *, initial_state: np.ndarray | None = None) -> None:
        """Raise the first offence the callback recorded, if any; call it as often as wanted (it is cheap).

        Also after ``mujoco.rollout``: its threads record, this raises in the calling thread. Once raised, the
        offence is forgotten when the ``mjData`` it happened on restarts (``mj_resetData`` or ``d.time`` set back,
        the next rollout: its membranes act again there), or by :meth:`clear_failure`; until then it is raised
        again. While installed it also raises what a change of MuJoCo's settings or passive
        callback since entering broke (:mod:`msmtn_mj.dynamics.host_settings`).

        Args:
            data: also report MuJoCo's instability warnings on it (``mjWARN_BADQACC``, ``mjWARN_BADQVEL``,
                ``mjWARN_BADQPOS``: non-finite or huge accelerations, velocities, positions) as divergence.
            initial_state: ``(nbatch, nstate) float`` the ``initial_state`` given to ``mujoco.rollout``
                (``mjSTATE_FULLPHYSICS``, or the ``control_spec`` ... of the call: any spec holding ``time`` and
                ``qpos``, named by ``state_spec``); the error then names the batch member that diverged.

        Raises:
            msmtn_mj.dynamics.divergence.DivergenceError: naming the membrane, the time, the triangle or vertex, the
                value, the ``mjData`` (the rollout member) and the likely cause (timestep, loads, contact).
            msmtn_mj.dynamics.host_settings.HostSettingError: a setting changed while installed.
            msmtn_mj.dynamics.host_settings.CallbackReplacedError: another passive callback replaced this one.
        """
        rec = self.failure()
        if rec is not None and int(self._fail[FAIL.reason]) == R_INTEGRATOR:  # a setting, not a divergence
            self._fail[FAIL.reported] = 1
            raise host_settings.HostSettingError(
                f"while the membranes were installed (t = {rec['time']:.6g} s): the integrator is "
                f"{mujoco.mjtIntegrator(int(rec['value'])).name}, changed after install: implicit membranes need Euler "
                "or implicitfast (RK4 calls the callback four times per step); set model.opt.integrator back, or "
                "install without implicit (the implicit membranes stopped adding forces)"
            )
        if rec is not None:
            b = self.bindings[int(self._fail[FAIL.membrane])]
            what = f"vertex {rec['vertex']} (triangle {rec['triangle']})" if rec["vertex"] is not None else (
                f"triangle {rec['triangle']}")  # fmt: skip
            detail = REASONS[int(self._fail[FAIL.reason])][2].format(value=rec["value"])
            cause = self._cause(b, data)
            where = self._where(rec, initial_state)
            message = (f"membrane {b.name!r} diverged at t = {rec['time']:.6g} s{where}: {rec['reason']} at {what}: "
                       f"{detail} ({rec['count']} offence(s) recorded by the native callback, which stopped adding "
                       f"this membrane's forces there: the state after that time is not the membrane's, finite as it "
                       f"may look). Likely cause: {cause}")  # fmt: skip
            err = DivergenceError(message, membrane=b.name, element=rec["triangle"], time=rec["time"],
                                  reason=rec["reason"], vertex=rec["vertex"], cause=cause)  # fmt: skip
            err.batch = self._member(rec, initial_state)
            self._fail[FAIL.reported] = 1  # the next restart of that mjData forgets it (guard._forget)
            raise err
        if self._installed:
            self._warn_no_slot()
            if self._replaced():
                raise host_settings.CallbackReplacedError(
                    host_settings.replaced_message(mujoco.get_mjcb_passive(), "native membranes")
                )
            seen = (int(self.model.opt.disableflags), int(self.model.opt.integrator))
            if seen != self._host_seen:  # the settings changed since the last look (check() runs after every step)
                host_settings.check(self.model, **self._host_kinds(), autoreset_off=True)
                self._host_seen = seen
        if data is not None:
            self._check_warnings(data)

    def _warn_no_slot(self) -> None:
        """Warn once when implicit membranes ran without their history (more ``mjData`` than ``max_data``)."""
        if (
            self._stats[STAT.no_slot]
            and not self._warned_no_slot
            and any(b.implicit is not None for b in self.bindings)
        ):
            self._warned_no_slot = True
            warnings.warn(
                f"{int(self._stats[STAT.no_slot])} call(s) ran on more mjData than max_data={self.max_data} slots: "
                "their implicit steps ran without their history (the lagged forces it corrects are then missed); "
                "install with a larger max_data",
                RuntimeWarning,
                stacklevel=3,
            )

    def _member(self, rec: dict, initial_state) -> int | None:
        """The row of ``initial_state`` the failed ``mjData`` started from (``None``: not given, or none)."""
        if initial_state is None:
            return None
        return policy.rollout_member(self.model, initial_state, rec["start_time"], float(self._failf[FAILF.start_hash]))

    def _where(self, rec: dict, initial_state) -> str:
        """Where the offence happened: the batch member (with ``initial_state``) or the ``mjData``, and its start."""
        start = f"it started at t = {rec['start_time']:.6g} s"
        if rec["data"] == 0:
            return ""
        member = self._member(rec, initial_state)
        if member is not None:
            return f" in rollout batch member {member} ({start})"
        hint = "" if initial_state is not None else "; pass check(initial_state=...) after mujoco.rollout to name it"
        return f" on the mjData at {rec['data']:#x} ({start}{hint})"

    def _check_warnings(self, data: mujoco.MjData) -> None:
        """MuJoCo's warnings of a bad state on ``data`` since the last look (the first look: since it was made).

        Raised as the Python callback raises them (:func:`msmtn_mj.dynamics.divergence.warning_error`: the same
        reason, vertex and triangle) when every binding has its handle; bare bindings get a shorter error.
        """
        watch, new = watch_of(self._watches, data)
        if new:
            watch.counts = np.zeros_like(watch.counts)  # warnings from before the first look count too
        event = watch.check(data)
        if event is None:
            return
        handles = [b.membrane for b in self.bindings if b.membrane is not None]
        if not handles or len(handles) != len(self.bindings):
            self._bare_warnings(data)
            return
        name, info, _, _ = event  # autoreset is off while installed: the state was not reset
        implicit = {id(b.membrane) for b in self.bindings if b.implicit is not None}

        def explain(mem, x):
            return causes.likely_cause(self.model, mem, x, data, implicit=id(mem) in implicit)

        raise warning_error(self.model, handles, (name, info, float(data.time), False), explain=explain)

    def _bare_warnings(self, data: mujoco.MjData) -> None:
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
        """The likely cause of binding ``b``'s divergence (:func:`msmtn_mj.dynamics.cause.likely_cause`)."""
        implicit = b.implicit is not None
        mem = b.membrane
        if mem is None:  # a bare binding: only the timestep is known
            return policy.timestep_cause(float(self.model.opt.timestep), math.nan, implicit=implicit)
        x = None
        if data is not None:
            try:
                x = mem.positions(data, frame="membrane")
            except (ValueError, AttributeError):
                x = None
        return causes.likely_cause(self.model, mem, x, data, implicit=implicit)

    def stats(self) -> dict[str, int]:
        """Counters since install (see :data:`STATS`).

        ``calls`` on the model, ``repaired`` (triangles whose slaves were re-solved), ``failed`` (slaves left
        above ``tol``), ``cold_starts``, ``no_slot`` (calls run cold because all ``max_data`` slots were taken).
        """
        return dict(zip(STATS, (int(v) for v in self._stats)))


def _damped(b: Binding) -> bool:
    """Whether ``b``'s membrane is damped (Kelvin--Voigt, or mass damping: the callback's or MuJoCo's joints')."""
    mem = b.membrane
    return b.beta > 0.0 or b.mass_damping is not None or (mem is not None and mem.damping.mass > 0.0)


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
    _REGISTRY[REG.n] = 0
    for i, c in enumerate(ctxs):
        _REGISTRY[REG.ctx + i] = c._ctx.ctypes.data
    _REGISTRY[REG.n] = len(ctxs)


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
        implicit_options: ``{"alpha": ..., "rtol": ..., "max_newton": ..., "solver": ..., "max_rows": ...}`` of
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
