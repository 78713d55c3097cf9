"""Volume laws in the native callback: the pressure of a :mod:`msmtn_mj.volume_law` law at the current state.

The cfunc calls :func:`law_pressure` for every membrane before its loads: where the membrane has a law (a nonzero
law-cell address in the context's ``volume`` table, one int64 per membrane, written by the ``volume_control``
setter of its handle through :data:`msmtn_mj.runtime.membrane.VOLUME_CELLS`), the pressure is the law's at the
enclosed volume of ``x``, and the volume and pressure are written back to the law's cells (its readout); else the
membrane's own pressure. A gas whose volume is not positive gets a non-finite pressure, which the guard reports as
non-finite forces (and undoes).
"""

from __future__ import annotations

import numpy as np
from numba import carray, njit

from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.intrinsics import _ptr_f64, _ptr_i64
from msmtn_mj.volume_law import KIND_GAS, LAW, VOLUME_CELLS

__all__ = ["attach", "check", "detach", "law_pressure", "swept_volume"]


@njit(**nk.NJIT_OPTIONS)
def swept_volume(x, tri):
    """``sum x_a . (x_b x x_c) / 6`` over the triangles ``tri (3, m) int32`` at ``x (n, 3)``."""
    total = 0.0
    for i in range(tri.shape[1]):
        a, b, c = tri[0, i], tri[1, i], tri[2, i]
        cx = x[b, 1] * x[c, 2] - x[b, 2] * x[c, 1]
        cy = x[b, 2] * x[c, 0] - x[b, 0] * x[c, 2]
        cz = x[b, 0] * x[c, 1] - x[b, 1] * x[c, 0]
        total += x[a, 0] * cx + x[a, 1] * cy + x[a, 2] * cz
    return total / 6.0


@njit(**nk.NJIT_OPTIONS)
def law_pressure(table_addr, mi, x, tri, pressure):
    """Membrane ``mi``'s pressure: its law's at ``x`` (recorded in the law's cells), or ``pressure`` without one."""
    if table_addr == 0:
        return pressure
    addr = carray(_ptr_i64(table_addr), (mi + 1,))[mi]
    if addr == 0:
        return pressure
    cells = carray(_ptr_f64(addr), (LAW.size,))
    volume = cells[LAW.cavity] + swept_volume(x, tri)
    if cells[LAW.kind] == KIND_GAS:
        if not volume > 0.0:
            p = np.nan  # collapsed: the guard's non-finite forces
        else:
            if cells[LAW.v_ref] <= 0.0:
                cells[LAW.v_ref] = volume  # closed in now
            pa = cells[LAW.ambient]  # the polytropic law holds for the absolute pressure
            p = (cells[LAW.p_ref] + pa) * (cells[LAW.v_ref] / volume) ** cells[LAW.gamma] - pa
    else:
        p = cells[LAW.stiffness] * (cells[LAW.target] - volume) / cells[LAW.target]
    cells[LAW.volume] = volume
    cells[LAW.pressure] = p
    return p


def check(bindings, timestep: float) -> None:
    """Check the volume laws of the bound handles for an install at ``timestep`` (``ValueError``; none is kept)."""
    handles = [(b.membrane, b.implicit is not None) for b in bindings if hasattr(b.membrane, "attach_volume_control")]
    try:
        for membrane, implicit in handles:
            membrane.attach_volume_control(timestep, implicit)
    except ValueError:
        for membrane, _ in handles:
            membrane.attach_volume_control(None, False)
        raise


def attach(table: np.ndarray, index: int, membrane) -> None:
    """Give ``membrane``'s ``volume_control`` setter the cell ``table[index]`` and write its law's address there."""
    if not hasattr(membrane, "attach_volume_control"):
        return
    law = membrane.volume_control
    table[index] = 0 if law is None else law.cells.ctypes.data
    membrane.__dict__.setdefault(VOLUME_CELLS, []).append(table[index : index + 1])


def detach(table: np.ndarray, membrane) -> None:
    """Take ``table``'s cells off ``membrane``'s setter (the context left)."""
    if membrane is None:
        return
    cells = membrane.__dict__.get(VOLUME_CELLS, [])
    cells[:] = [c for c in cells if c.base is not table]
    if hasattr(membrane, "attach_volume_control") and not cells:
        membrane.attach_volume_control(None, False)
