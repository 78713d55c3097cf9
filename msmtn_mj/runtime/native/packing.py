"""The records the native cfunc reads, packed from a :class:`~msmtn_mj.runtime.native.forces.NativeForces`' bindings.

The fields are declared once, in :mod:`msmtn_mj.runtime.native.layout`; the block layout of a slot is
:mod:`msmtn_mj.runtime.native.passive`'s.

**Offsets.** The pointer fields of ``mjData`` move between MuJoCo versions. :mod:`msmtn_mj.runtime.native.abi` lays
out ``mjData``/``mjModel`` from the declarations that ``mujoco.introspect`` ships (generated from MuJoCo's
headers) and checks ``qpos``, ``qfrc_passive``, ``time`` (and ``m.opt.timestep``) against ``d.qpos.ctypes.data``,
probe values and friends on two quiet probe models; a scan of the structs' words is only the checked fallback.
"""

from __future__ import annotations

import ctypes

import mujoco
import numpy as np

from msmtn_mj.elastic.forces import SLAVE_ACCEPT_TOL
from msmtn_mj.runtime.divergence import COLLAPSED_AREA_RATIO
from msmtn_mj.runtime.native import implicit as ni
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.abi import (
    _libc_calloc,
    constraint_offsets,
    mjdata_offsets,
    mjmodel_option_int_offset,
    mjmodel_timestep_offset,
    mujoco_function,
)
from msmtn_mj.runtime.native.binding import Binding
from msmtn_mj.runtime.native.guard import (
    _STRETCH_SLACK,
    EXPLODE_DIAMETERS,
    MAX_EDGE_STRETCH,
    MAX_EDGE_STRETCH_SMALL_STRAIN,
    _guard_table,
)
from msmtn_mj.runtime.native.layout import CROW, CTX, CTXF, DEAD, HIST, IMP, MEM, MEMF, OPT, VEC, pack
from msmtn_mj.runtime.native.passive import HOST_OFF, STATS


class ContextPacking:
    """The record packing of :class:`~.forces.NativeForces` (a mixin: it sets the context's arrays)."""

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
        """The CTX fields of MuJoCo's constraint arrays (:func:`msmtn_mj.runtime.native.abi.constraint_offsets`).

        All 0 without an implicit membrane (nothing reads them then).
        """
        names = {"qacc": "qacc", "efcmargin": "efc_margin", "nefc": "nefc", "efctype": "efc_type",
                 "efcid": "efc_id", "rownnz": "efc_J_rownnz", "rowadr": "efc_J_rowadr", "colind": "efc_J_colind",
                 "efcj": "efc_J", "efcpos": "efc_pos", "efcr": "efc_R", "kbip": "efc_KBIP", "qfrcapp": "qfrc_applied",
                 "xfrcapp": "xfrc_applied", "xipos": "xipos", "qfrcdamp": "qfrc_damper", "contact": "contact",
                 "consize": "contact_size", "conmu": "contact_mu", "confric": "contact_friction"}  # fmt: skip
        if not any(b.implicit is not None for b in self.bindings):
            return dict.fromkeys([*names, "nefc64", "sparse"], 0)
        off = constraint_offsets()
        out = {key: off[field] for key, field in names.items()}
        return out | {"nefc64": int(off["nefc_bytes"] == 8), "sparse": int(mujoco.mj_isSparse(self.model))}

    def _implicit_row(self, b: Binding) -> np.ndarray | None:
        """The :data:`~msmtn_mj.runtime.native.layout.IMP` row of an implicit binding (kept alive by this context).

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
        """The implicit steps' counters (:data:`msmtn_mj.runtime.native.implicit.STAT_NAMES`), summed; and per membrane.

        Over every ``mjData`` slot and implicit membrane, while installed (the slots are freed on exit). Also
        ``"solver"``: ``{membrane: its linear solver}`` (:mod:`msmtn_mj.runtime.native.linear`) and ``"memory_mb"``:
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
