"""The native callback's records, declared once: field offsets for the cfunc and packing for Python.

A record is a flat ``int64`` or ``float64`` array whose fields sit at fixed offsets. :func:`record` declares one
from its field names (and widths, for a field of several words) and returns a named tuple of the offsets, with
``size`` the total: the cfunc reads ``ctx[CTX.qpos]`` (numba freezes a global named tuple into constants, so
this costs nothing), Python writes a whole record with :func:`pack`, by name, refusing a missing or unknown
field. Adding a field is one edit here plus the value where the record is packed.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np


def record(name: str, fields) -> tuple:
    """Offsets of a record's fields: a named tuple ``(field..., size)``.

    Args:
        name: the record's name (the tuple's type name).
        fields: field names (one word each) or ``(name, width)`` pairs, in memory order.
    """
    names, offsets, at = [], [], 0
    for field in fields:
        key, width = (field, 1) if isinstance(field, str) else field
        if key == "size" or key in names:
            raise ValueError(f"record {name}: field {key!r} is reserved or repeated")
        names.append(key)
        offsets.append(at)
        at += int(width)
    return namedtuple(name, [*names, "size"])(*offsets, at)


def pack(layout: tuple, dtype=np.int64, **values) -> np.ndarray:
    """``(layout.size,)`` array with every field of ``layout`` set from ``values`` (by name).

    A field of width ``w`` takes ``w`` values (a sequence or array, flattened).

    Raises:
        ValueError: a field missing from ``values``, or a name that is not a field.
    """
    fields = layout._fields[:-1]
    missing = [f for f in fields if f not in values]
    unknown = sorted(set(values) - set(fields))
    if missing or unknown:
        raise ValueError(f"{type(layout).__name__}: missing fields {missing}, unknown fields {unknown}")
    out = np.zeros(layout.size, dtype=dtype)
    ends = [*layout[1:-1], layout.size]
    for field, start, end in zip(fields, layout[:-1], ends):
        out[start:end] = np.ravel(values[field])
    return out


#: Registry of installed contexts (int64 words): count, the callback installed before, context addresses.
MAX_CONTEXTS = 64
REG = record("Registry", ("n", "prev", ("ctx", MAX_CONTEXTS)))
#: A context (int64 words): model, mjData offsets, sizes, membrane table, slot table, options; the guard's
#: switch (0: off), its offence record (FAIL) and that record's floats (FAILF); the byte offsets of
#: ``opt.integrator`` and ``opt.disableflags`` in ``mjModel`` (-1: not read); the volume laws' cell addresses
#: (``(nmem,) int64``, 0: none; :mod:`msmtn_mj.runtime.native.volume`).
CTX = record("Context", (
    "model", "qpos", "qfrc", "time", "nq", "nv", "nmem", "mems", "nslot", "keys", "slotmem", "slottime", "calloc",
    "stats", "block", "steps", "maxiter", "enabled", "floats", "qvel", "xpos", "xmat", "applyft", "pressure", "memf",
    "timestep", "checks", "fail", "failf", "nefc", "nefc64", "efctype", "efcid", "rownnz", "rowadr", "colind",
    "efcj", "efcpos", "efcr", "kbip", "sparse", "qacc", "efcmargin", "qfrcapp", "xfrcapp", "xipos", "qfrcdamp",
    "nbody", "rne", "integ", "dflags", "volume", "contact", "consize", "conmu", "confric",
))  # fmt: skip
#: A context's floats: slave tolerance, the (3, 3) slave barycentric coordinates, the guard's limits (squared
#: collapsed area ratio, squared edge stretch, accepted slave residual).
CTXF = record("ContextFloats", ("tol", ("bary", 9), "area2", "stretch2", "stretch2_small", "accept"))
#: One row per membrane: arrays (addresses) and sizes; offsets (in floats) of its x and warm starts in a block;
#: the loads (per-vertex explicit damping alpha m_i, 0: none; Kelvin–Voigt constants; the body that takes the
#: pressure's wrench, -1: none; offset of the velocities); the implicit step (its IMP row's address, 0: explicit;
#: offset of its slot state); the guard (its rest table, offsets of the saved qfrc_passive entries and of the
#: "offended" flag, its rest positions ``(n, 3)`` in the membrane frame).
MEM = record("Membrane", (
    "tri", "m", "k", "rows", "kind", "n", "base", "qadr", "target", "xoff", "stoff", "stlen", "damp", "kv", "parent",
    "voff", "impl", "ioff", "guard", "save", "dead", "rest",
))  # fmt: skip
#: An implicit membrane's row (int64 words): addresses of its arrays (``runtime.native.implicit.step``), system size,
#: the size of its factor's values (envelope or sparse), the membrane system index of each MuJoCo dof
#: (``(nv,) int32``, -1: not the membrane's) and the constraint rows a slot holds; its linear solver
#: (``runtime.native.linear``: 0 envelope, 1 sparse), its arrays and their lengths; its slot state is hist, opts, vecs,
#: pts, values, rows (in that order).
IMP = record("Implicit", (
    "mass", "sidx", "pos", "diag", "opts", "kv", "dmat", "nsys", "envelope", "sysmap", "rowcap", "solver", "perm",
    "first", "rowptr", "sfirst", "superptr", "superrows", "soff", "updptr", "upd", "relrow", "nsuper", "nsuperrows",
    "nupd", "nrel",
))  # fmt: skip
#: Floats per membrane: beta, D (row-major), parent origin in the membrane frame, membrane axes in the parent
#: frame; the guard's rest centroid and the bound on a coordinate's distance from it.
MEMF = record("MembraneFloats", ("beta", ("d", 9), ("center", 3), ("rot", 9), ("centroid", 3), "bound"))
#: Statistics counters: calls on the model, triangles re-solved, slaves left unconverged, cold starts, calls
#: without a free slot.
STAT = record("Stats", ("calls", "repaired", "failed", "cold_starts", "no_slot", "continued"))
#: The offence record (int64 words): state (0 none, 1 being written, 2 written), reason (index in
#: ``callback.REASONS``), membrane index, element (triangle, or vertex for the vertex reasons), offences seen, the
#: ``mjData`` address, whether ``check()`` raised it (a reset of that ``mjData`` then clears it).
FAIL = record("Offence", ("state", "reason", "membrane", "element", "count", "data", "reported"))
#: ... and its floats: ``d.time``, a value, and the fingerprint of the state that ``mjData`` started from (its time
#: and :data:`START`'s hash), which names a ``mujoco.rollout`` member.
FAILF = record("OffenceFloats", ("time", "value", "start_time", "start_hash"))
#: A slot's start (floats at ``START_OFF`` of its block, written at each cold start): time, the hash
#: ``sum_i (i + 1) qpos[i]``, the ``mjData`` address.
START = record("Start", ("time", "hash", "data"))
#: A membrane's offence on one slot (floats in the block): the reason (``> 0``: not yet raised, ``< 0``: raised;
#: ``0``: none, the membrane acts), element, ``d.time``, value.
DEAD = record("Dead", ("reason", "element", "time", "value"))

# The implicit step's slot state (``runtime.native.implicit.step``; float64 words). Its counters are named as
# ``implicit.STAT_NAMES`` reports them.
#: History scalars: history present (0/1), timestep of the current factor (0: none), time of the last output,
#: output present, then counters (steps, Newton iterations, factorisations, failed factorisations, line searches
#: that failed, slaves left unconverged in any evaluation, factorisations that fell back to the CST tangent),
#: whether the kept factor has negative pivots, a counter of steps that started where the potential cannot be
#: evaluated (slaves that cannot be placed: a wrecked state), the elastic energy of the last evaluation (scratch)
#: and a counter of steps that ended below the energy floor (a runaway); a signature of the set of vertices
#: constrained in the kept factor, counters of constraint rows taken and of those left out (beyond the buffer,
#: or moving too many membrane dofs) (``runtime.native.implicit``, "Constraints"); counters of the conjugate-gradient
#: iterations preconditioned by a kept factor and of the potential's evaluations (line-search trials and the
#: conjugate gradients' Hessian products included) (``runtime.native.implicit``, "Solve").
HIST = record("History", (
    "have", "dt", "time", "out", "steps", "iterations", "factorisations", "failed_factorisations", "stalls",
    "unconverged_slaves", "cst_factorisations", "indefinite", "infeasible_starts", "energy", "negative_energy",
    "contacts", "constrained", "dropped_rows", "cg_iterations", "evaluations",
))  # fmt: skip
#: Options: gradient tolerance, Newton iterations per step, largest move of a coordinate in one iteration,
#: timestep, mass damping alpha, energy floor (``runtime.python.implicit.energy_floor``), the conjugate gradients'
#: relative residual and iterations (``runtime.native.implicit.CG_RTOL``, ``CG_MAX``; 0 iterations: none).
OPT = record("Options", ("rtol", "max_newton", "max_move", "dt", "alpha", "energy_floor", "cg_rtol", "cg_max"))
#: Rows of the per-step vectors ``(VEC.size, N)``: previous velocity, effective force and correction (the
#: history), then scratch: positions, prediction, velocities, iterate, trial iterate, forces there and at the
#: trial, gradient, step, solve work, mass diagonal of the Newton matrix, the force of the constraint rows the
#: previous step held (history), the host's forces known at this step (input:
#: ``runtime.python.host_forces.known_forces``) and at the previous one (history); the conjugate gradients'
#: residual, preconditioned residual, direction and Hessian product (scratch).
VEC = record("Vectors", (
    "prev", "feff", "dprev", "x", "xhat", "vel", "y", "ytrial", "f", "ftrial", "g", "step", "work", "mdiag", "fheld",
    "known", "kprev", "cgr", "cgz", "cgp", "cgq",
))  # fmt: skip
#: A constraint row of an implicit step (``runtime.native.implicit``, "Constraints"), one of MuJoCo's ``efc`` rows that
#: moves the membrane: the system indices of the membrane dofs it moves (-1: none) and its Jacobian there, MuJoCo's
#: compliance ``R`` (``R f = a_ref - J a``) and reference acceleration ``a_ref`` now, whether it is one-sided
#: (contacts, limits: 1) or not (equality: 0), the penalty the step gives it, and for an elliptic contact's rows
#: (held together, ``runtime.native.constraints``, "Elliptic cones") the scale of its cone (``mu`` on the first row, the
#: friction coefficient on the others; 0 on any other row) and, on the first row, the contact's ``dim`` (else 0).
CROW = record("ConstraintRow", (("dof", 9), ("jac", 9), "comp", "aref", "sided", "pen", "cone", "dim"))
