r"""The constraint rows of an implicit step: read from MuJoCo's constraint data, and held as a penalty.

An implicit membrane step (:mod:`msmtn_mj.runtime.native.implicit`, "Constraints") holds MuJoCo's constraint rows that
move the membrane (contacts, equality constraints, limits) inside its own solve: each row's Jacobian on the
membrane dofs, its compliance ``R`` and its reference acceleration ``a_ref`` (MuJoCo's soft constraint,
``R f = a_ref - J a``), and whether it is one-sided. :func:`constraint_rows` builds those rows with MuJoCo's
Python API (the reference, also used by the Python callback's step); :func:`read_rows`, called from the native
callback, reads the same fields from memory, and a test ties the two. The numba functions after them are the
rows' penalty in the step's potential (:func:`penalty`), its gradient and its Newton matrix
(:func:`add_row_blocks`).

**When.** Inside the passive callback of a step, MuJoCo has already built that step's rows (collision and
``mj_makeConstraint`` run in the position stage): ``efc_J``, ``efc_R``, ``efc_pos`` and ``efc_KBIP`` are the step's
own. ``efc_vel``, ``efc_aref`` and ``efc_force`` are computed later in the step and still hold the previous one's,
so ``a_ref = -B (J v) - K I (r - margin)`` is computed here from the step's ``J``, velocities, ``r`` and
``efc_margin`` (``efc_KBIP`` holds ``K, B, I``; MuJoCo's ``mj_referenceConstraint``). The row's other dofs (a
finger's, say) are taken to accelerate as in the last step (``qacc``, not yet overwritten): the membrane's side of
the row must then reach ``a_ref - J_other a_other``.

**Which rows.** Every row with a nonzero Jacobian entry on a membrane dof, at most :data:`MAX_ROW_DOFS` of them
(a triangle's three vertices). One-sided: frictionless and pyramidal contacts (a pyramid's edges are its friction
too), joint and tendon limits; two-sided: equality constraints; an elliptic contact's rows held together (below).
Left out, and counted: rows that move more dofs (an elliptic contact's whole group where one of its rows does) and
friction-loss rows (a box, not a penalty). A row left out stays in the step's lagged estimate of the other forces
(:mod:`msmtn_mj.runtime.native.implicit`, "Constraints").

**Elliptic cones.** An elliptic contact's ``dim`` rows (normal first, then friction) are one cost, MuJoCo's
primal cost of the cone (its Newton solver's, ``mj_constraintUpdate``): with ``g`` the rows' gaps
(:func:`row_gap`, ``h^2`` times MuJoCo's ``jar``), ``U_0 = mu g_0``, ``U_j = f_j g_j`` (``mu`` and the friction
coefficients ``f`` the contact's), ``N = U_0`` and ``T = |U_{1..}|``: nothing where ``N >= mu T`` (separating, or
inside the cone's dual: sticking costs nothing more), every row's quadratic ``pen_j g_j^2 / 2`` where
``mu N + T <= 0`` (the force inside the friction cone), and in between ``pen_0 (N - mu T)^2 / (2 mu^2 (1 + mu^2))``
(the force on the cone's surface: sliding). Its Hessian there (positive semidefinite) is MuJoCo's cone Hessian.
Held row by row, as sticking, the friction rows of a plate pressed into a drum ran away at the first contact; held
as this one cost, the press rests where MuJoCo's explicit run does (``tests/test_native_constraints.py``).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import carray, njit

from msmtn_mj.runtime.native.intrinsics import _ptr_f64, _ptr_i32, _word
from msmtn_mj.runtime.native.kernels import NJIT_OPTIONS
from msmtn_mj.runtime.native.layout import CROW, CTX
from msmtn_mj.runtime.native.linear import entry as linear_entry

#: Largest number of membrane dofs one row may move (a triangle contact moves nine).
MAX_ROW_DOFS = 9

_T = mujoco.mjtConstraint
#: Row types held one-sided (a penalty only where the row pushes).
ONE_SIDED = (_T.mjCNSTR_CONTACT_FRICTIONLESS, _T.mjCNSTR_CONTACT_PYRAMIDAL, _T.mjCNSTR_LIMIT_JOINT,
             _T.mjCNSTR_LIMIT_TENDON)  # fmt: skip
#: Row types left out (friction loss: a force box, not a penalty).
LEFT_OUT = (_T.mjCNSTR_FRICTION_DOF, _T.mjCNSTR_FRICTION_TENDON)


def dense_jacobian(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """``(nefc, nv)`` MuJoCo's constraint Jacobian ``efc_J``, dense."""
    if not mujoco.mj_isSparse(model):
        return data.efc_J[: data.nefc * model.nv].reshape(data.nefc, model.nv).copy()
    out = np.zeros((data.nefc, model.nv))
    if data.nefc:
        mujoco.mju_sparse2dense(out, data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind)
    return out


def constraint_rows(model: mujoco.MjModel, data: mujoco.MjData, system: np.ndarray) -> tuple[np.ndarray, int]:
    """The constraint rows on one membrane, in its passive callback (module docstring).

    Args:
        model: the compiled model.
        data: its data, inside the passive callback of a step (or after ``mj_fwdPosition``).
        system: ``(nv,) int`` the membrane system index of each MuJoCo dof (-1: not the membrane's).

    Returns:
        ``(rows (R, CROW.size), left_out)``: the rows (``pen`` 0: the step sets it) and the number of rows left
        out (module docstring, "Which rows").
    """
    system = np.asarray(system)
    jac = dense_jacobian(model, data)
    rows, left_out, group = [], 0, False  # group: the elliptic contact of the last first row is held
    for i in range(data.nefc):
        cols = np.flatnonzero((jac[i] != 0.0) & (system >= 0))
        kind = int(data.efc_type[i])
        elliptic = kind == _T.mjCNSTR_CONTACT_ELLIPTIC
        first = elliptic and data.contact.efc_address[data.efc_id[i]] == i
        if first:  # the contact is held whole or not at all: each of its rows on at most MAX_ROW_DOFS dofs
            dim = int(data.contact.dim[data.efc_id[i]])
            wide = max(np.count_nonzero((jac[i + j] != 0.0) & (system >= 0)) for j in range(dim)) > MAX_ROW_DOFS
        if elliptic and not first:  # a friction row: held with its contact's first row, or left out with it
            if not group:
                left_out += cols.size > 0
                continue
        elif cols.size == 0 or kind in LEFT_OUT or cols.size > MAX_ROW_DOFS or (first and wide):
            left_out += cols.size > 0
            group = False
            continue
        else:
            group = first
        row = np.zeros(CROW.size)
        row[CROW.dof : CROW.dof + MAX_ROW_DOFS] = -1.0
        row[CROW.dof : CROW.dof + cols.size] = system[cols]
        row[CROW.jac : CROW.jac + cols.size] = jac[i, cols]
        k, b, imp = data.efc_KBIP[i, :3]
        row[CROW.comp] = data.efc_R[i]
        other = np.where(system >= 0, 0.0, jac[i])  # the row's other side: its acceleration of the last step
        violation = data.efc_pos[i] - data.efc_margin[i]  # a contact's reference pushes to its margin
        row[CROW.aref] = -b * float(jac[i] @ data.qvel) - k * imp * violation - float(other @ data.qacc)
        row[CROW.sided] = 1.0 if kind in ONE_SIDED or first else 0.0
        if elliptic:
            con, j = data.contact[int(data.efc_id[i])], i - int(data.contact.efc_address[data.efc_id[i]])
            row[CROW.cone] = con.mu if j == 0 else con.friction[j - 1]
            row[CROW.dim] = con.dim if j == 0 else 0.0
            row[CROW.sided] = 0.0 if j else 1.0
        rows.append(row)
    return np.array(rows).reshape(-1, CROW.size), left_out


#: MuJoCo's constraint types, as :func:`constraint_rows` sorts them.
_EQUALITY, _FRICTION_DOF, _FRICTION_TENDON = (int(mujoco.mjtConstraint.mjCNSTR_EQUALITY),
                                              int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF),
                                              int(mujoco.mjtConstraint.mjCNSTR_FRICTION_TENDON))  # fmt: skip
_ELLIPTIC = int(mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC)


@njit(**NJIT_OPTIONS)
def read_rows(ctx, dptr, qvel, qacc, sysmap, crow):
    """Fill ``crow`` with MuJoCo's constraint rows on one membrane this step; ``(rows, left out)``.

    The native :func:`constraint_rows` (its docstring says which rows, and what
    each field holds), from ``mjData``'s arrays at the offsets of
    :func:`msmtn_mj.runtime.native.abi.constraint_offsets`; rows beyond ``crow``'s length are left out too.
    """
    nv = ctx[CTX.nv]
    nefc = _word(dptr + ctx[CTX.nefc]) if ctx[CTX.nefc64] != 0 else carray(_ptr_i32(dptr + ctx[CTX.nefc]), (1,))[0]
    if nefc <= 0:
        return 0, 0
    kinds = carray(_ptr_i32(_word(dptr + ctx[CTX.efctype])), (nefc,))
    ids = carray(_ptr_i32(_word(dptr + ctx[CTX.efcid])), (nefc,))
    pos = carray(_ptr_f64(_word(dptr + ctx[CTX.efcpos])), (nefc,))
    margin = carray(_ptr_f64(_word(dptr + ctx[CTX.efcmargin])), (nefc,))
    comp = carray(_ptr_f64(_word(dptr + ctx[CTX.efcr])), (nefc,))
    kbip = carray(_ptr_f64(_word(dptr + ctx[CTX.kbip])), (nefc, 4))
    sparse = ctx[CTX.sparse] != 0
    jac_at = _word(dptr + ctx[CTX.efcj])
    rownnz = carray(_ptr_i32(_word(dptr + ctx[CTX.rownnz])), (nefc,)) if sparse else carray(_ptr_i32(0), (0,))
    rowadr = carray(_ptr_i32(_word(dptr + ctx[CTX.rowadr])), (nefc,)) if sparse else carray(_ptr_i32(0), (0,))
    colind_at = _word(dptr + ctx[CTX.colind]) if sparse else 0
    contacts = _word(dptr + ctx[CTX.contact])
    count, left_out, group, dim, start_of = 0, 0, False, 1, 0  # group: the last first row's contact is held
    for i in range(nefc):
        start, nnz = (rowadr[i], rownnz[i]) if sparse else (i * nv, nv)
        vals = carray(_ptr_f64(jac_at + 8 * start), (nnz,))
        cols = carray(_ptr_i32(colind_at + 4 * start), (nnz,)) if sparse else carray(_ptr_i32(0), (0,))
        row = crow[min(count, crow.shape[0] - 1)]
        taken, jv, other = 0, 0.0, 0.0
        for t in range(nnz):
            col = cols[t] if sparse else t
            jv += vals[t] * qvel[col]
            s = sysmap[col]
            other += vals[t] * qacc[col] if s < 0 else 0.0
            if s >= 0 and vals[t] != 0.0:
                if taken < 9 and count < crow.shape[0]:
                    row[CROW.dof + taken], row[CROW.jac + taken] = s, vals[t]
                taken += 1
        kind = kinds[i]
        first = kind == _ELLIPTIC and (i == 0 or kinds[i - 1] != _ELLIPTIC or ids[i - 1] != ids[i])
        if kind == _ELLIPTIC and not first:  # a friction row: held with its contact's first row, or left out
            if not group:
                left_out += 1 if taken > 0 else 0
                continue
        else:
            dim = 1
            while first and i + dim < nefc and kinds[i + dim] == _ELLIPTIC and ids[i + dim] == ids[i]:
                dim += 1
            group = False
            if taken == 0:
                continue
            wide = taken > 9
            for j in range(1, dim):  # the contact is held whole or not at all: each of its rows on at most 9 dofs
                wide = wide or _membrane_dofs(i + j, sparse, nv, rowadr, rownnz, jac_at, colind_at, sysmap) > 9
            if wide or count + dim > crow.shape[0] or kind == _FRICTION_DOF or kind == _FRICTION_TENDON:
                left_out += 1
                continue
            group = first
        for j in range(taken, 9):
            row[CROW.dof + j], row[CROW.jac + j] = -1.0, 0.0
        row[CROW.comp] = comp[i]
        row[CROW.aref] = -kbip[i, 1] * jv - kbip[i, 0] * kbip[i, 2] * (pos[i] - margin[i]) - other
        row[CROW.sided] = 0.0 if kind == _EQUALITY else 1.0
        row[CROW.pen], row[CROW.cone], row[CROW.dim] = 0.0, 0.0, 0.0
        if kind == _ELLIPTIC:  # the contact's mu (first row) or friction coefficient, read in its mjContact
            con = contacts + ids[i] * ctx[CTX.consize]
            j = 0 if first else int(i - start_of)
            at = con + ctx[CTX.conmu] if first else con + ctx[CTX.confric] + 8 * (j - 1)
            row[CROW.cone] = carray(_ptr_f64(at), (1,))[0]
            row[CROW.dim] = dim if first else 0.0
            row[CROW.sided] = 1.0 if first else 0.0
        start_of = i if first else start_of
        count += 1
    return count, left_out


@njit(**NJIT_OPTIONS)
def _membrane_dofs(i, sparse, nv, rowadr, rownnz, jac_at, colind_at, sysmap):
    """The number of membrane dofs row ``i`` of ``efc_J`` moves (nonzero entries on them)."""
    start, nnz = (rowadr[i], rownnz[i]) if sparse else (i * nv, nv)
    vals = carray(_ptr_f64(jac_at + 8 * start), (nnz,))
    cols = carray(_ptr_i32(colind_at + 4 * start), (nnz,)) if sparse else carray(_ptr_i32(0), (0,))
    taken = 0
    for t in range(nnz):
        if sysmap[cols[t] if sparse else t] >= 0 and vals[t] != 0.0:
            taken += 1
    return taken


@njit(**NJIT_OPTIONS)
def hold_rows(crow, ncrow, h, have):
    """Give each constraint row its penalty ``1 / (h^2 R)`` (none without a history); returns their count.

    MuJoCo's soft constraint ``R f = a_ref - J a`` is, on the positions ``y = x + h v + h^2 a``, the force of
    this penalty on :func:`row_gap`.
    """
    count = 0
    for r in range(ncrow):
        comp = crow[r, CROW.comp]
        on = have and comp > 0.0
        crow[r, CROW.pen] = 1.0 / (h * h * comp) if on else 0.0
        count += 1 if on else 0
    return count


@njit(**NJIT_OPTIONS)
def row_gap(row, yf, xf, vel, h):
    """``J (y - x - h v) - h^2 a_ref`` of a row at ``yf``: ``h^2 (J a - a_ref)``, < 0 where the row pushes."""
    r = -h * h * row[CROW.aref]
    for j in range(9):
        s = int(row[CROW.dof + j])
        if s >= 0:
            r += row[CROW.jac + j] * (yf[s] - xf[s] - h * vel[s])
    return r


@njit(**NJIT_OPTIONS)
def active_gap(row, yf, xf, vel, h):
    """The row's gap where it holds at ``yf`` (two-sided, or one-sided and pushing), else 0."""
    if row[CROW.pen] <= 0.0:
        return 0.0
    gap = row_gap(row, yf, xf, vel, h)
    return min(gap, 0.0) if row[CROW.sided] != 0.0 else gap


@njit(**NJIT_OPTIONS)
def cone(crow, r, yf, xf, vel, h, gap, dg, hess, want):
    """The elliptic contact whose rows start at ``crow[r]``: its cost at ``yf`` (module docstring, "Elliptic cones").

    Fills ``gap (6,)`` with the rows' gaps, ``dg (6,)`` with the cost's gradient in them and, with ``want``,
    ``hess (6, 6)`` with its Hessian there (MuJoCo's cone Hessian in the middle zone); entries past the contact's
    ``dim`` are left alone (the caller's scratch, allocated once per call of :func:`penalty` or
    :func:`add_row_blocks`, not per contact).
    """
    dim, mu, pen0 = int(crow[r, CROW.dim]), crow[r, CROW.cone], crow[r, CROW.pen]
    t2 = 0.0
    for j in range(dim):
        gap[j] = row_gap(crow[r + j], yf, xf, vel, h)
        dg[j] = 0.0
        if want:
            for k in range(dim):
                hess[j, k] = 0.0
        if j > 0:
            t2 += (crow[r + j, CROW.cone] * gap[j]) ** 2
    n, t = mu * gap[0], np.sqrt(t2)
    if pen0 <= 0.0 or n >= mu * t or (t <= 0.0 and n >= 0.0):  # separating, or sticking inside the dual cone
        return 0.0
    if mu * n + t <= 0.0 or (t <= 0.0 and n < 0.0):  # inside the friction cone: every row's quadratic
        energy = 0.0
        for j in range(dim):
            pen = crow[r + j, CROW.pen]
            energy += 0.5 * pen * gap[j] * gap[j]
            dg[j] = pen * gap[j]
            if want:
                hess[j, j] = pen
        return energy
    dm = pen0 / (mu * mu * (1.0 + mu * mu))  # on the cone's surface: sliding
    nmt = n - mu * t
    dg[0] = dm * nmt * mu
    for j in range(1, dim):
        f = crow[r + j, CROW.cone]
        dg[j] = -dm * nmt * mu * f * gap[j] * f / t
    if want:  # MuJoCo's cone Hessian in U = diag(mu, f) g, then scaled back to the gaps
        hess[0, 0] = 1.0
        for j in range(1, dim):
            uj = crow[r + j, CROW.cone] * gap[j]
            hess[0, j] = hess[j, 0] = -mu * uj / t
            for k in range(1, dim):
                uk = crow[r + k, CROW.cone] * gap[k]
                hess[j, k] = mu * n / (t * t * t) * uj * uk + ((mu * mu - mu * n / t) if j == k else 0.0)
        for j in range(dim):
            sj = mu if j == 0 else crow[r + j, CROW.cone]
            for k in range(dim):
                hess[j, k] *= dm * sj * (mu if k == 0 else crow[r + k, CROW.cone])
    return 0.5 * dm * nmt * nmt


@njit(**NJIT_OPTIONS)
def penalty(crow, ncrow, yf, xf, vel, h, g, gradient):
    """The constraint rows' penalty energy at ``yf``; with ``gradient``, its gradient added into ``g (N,)``.

    ``pen / 2`` times the active gap squared: MuJoCo's primal cost of the row (one-sided rows: half a quadratic);
    an elliptic contact's rows together, its cone's cost (:func:`cone`).
    """
    energy = 0.0
    gaps, dg, hess = np.empty(6), np.empty(6), np.empty((6, 6))  # one contact's scratch (:func:`cone`)
    r = 0
    while r < ncrow:
        row = crow[r]
        dim = int(row[CROW.dim])
        if dim > 1:
            energy += cone(crow, r, yf, xf, vel, h, gaps, dg, hess, False)
            for a in range(dim if gradient else 0):
                for j in range(9):
                    s = int(crow[r + a, CROW.dof + j])
                    if s >= 0:
                        g[s] += dg[a] * crow[r + a, CROW.jac + j]
            r += dim
            continue
        gap = active_gap(row, yf, xf, vel, h)
        if gap != 0.0:
            energy += 0.5 * row[CROW.pen] * gap * gap
            if gradient:
                for j in range(9):
                    s = int(row[CROW.dof + j])
                    if s >= 0:
                        g[s] += row[CROW.pen] * gap * row[CROW.jac + j]
        r += 1
    return energy


@njit(**NJIT_OPTIONS)
def rows_signature(crow, ncrow):
    """A number that changes with the set of penalised rows (the kept factor has theirs)."""
    signature = 0.0
    for r in range(ncrow):
        if crow[r, CROW.pen] > 0.0:
            key = crow[r, CROW.dof] + 2.0
            signature += key * key
    return signature


@njit(**NJIT_OPTIONS)
def add_row_blocks(values, lin, crow, ncrow, yf, xf, vel, h):
    """Add ``pen J^T J`` of each row active at ``yf`` to the Newton matrix ``values`` (entries its solver stores).

    An elliptic contact's rows add ``J^T H J``, ``H`` its cone's Hessian in their gaps (:func:`cone`). ``lin``: the
    solver (:mod:`msmtn_mj.runtime.native.linear`). An entry outside the stored pattern (two dofs of one row that share
    no triangle) is left out: the matrix of the Newton step only, not the potential.
    """
    gaps, dg, hess = np.empty(6), np.empty(6), np.empty((6, 6))  # one contact's scratch (:func:`cone`)
    r = 0
    while r < ncrow:
        row = crow[r]
        dim = int(row[CROW.dim])
        if dim > 1:
            if cone(crow, r, yf, xf, vel, h, gaps, dg, hess, True) > 0.0:
                _add_group_blocks(values, lin, crow, r, dim, hess)
            r += dim
            continue
        r += 1
        if row[CROW.pen] <= 0.0 or (row[CROW.sided] != 0.0 and row_gap(row, yf, xf, vel, h) >= 0.0):
            continue
        for j in range(9):
            sj = int(row[CROW.dof + j])
            if sj < 0:
                continue
            for k in range(j + 1):
                sk = int(row[CROW.dof + k])
                if sk < 0:
                    continue
                p = linear_entry(lin, sj, sk)
                if p >= 0:
                    values[p] += row[CROW.pen] * row[CROW.jac + j] * row[CROW.jac + k]


@njit(**NJIT_OPTIONS)
def _add_group_blocks(values, lin, crow, r, dim, hess):
    """Add ``J^T H J`` of the ``dim`` rows from ``crow[r]`` (``H``: ``hess``), each stored entry once."""
    for a in range(dim):
        for j in range(9):
            sj = int(crow[r + a, CROW.dof + j])
            if sj < 0:
                continue
            for b in range(dim):
                for k in range(9):
                    sk = int(crow[r + b, CROW.dof + k])
                    if sk < 0 or sk > sj:  # the entry (sj, sk) once: from its lower half and the diagonal
                        continue
                    p = linear_entry(lin, sj, sk)
                    if p >= 0:
                        values[p] += hess[a, b] * crow[r + a, CROW.jac + j] * crow[r + b, CROW.jac + k]
