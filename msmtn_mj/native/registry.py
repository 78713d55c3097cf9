"""The process's one native passive callback, the registry of installed contexts it reads, MuJoCo's autoreset.

**One cfunc.** The process has one native callback (:func:`make_callback`, cached on disk). It reads a
registry of installed contexts through a linker symbol, so installing needs no compilation and contexts
(for several models, or several membrane sets) nest: each adds its membranes when MuJoCo calls it with its
model. A previously installed native callback (a ctypes function pointer) is chained: called first, and
reinstalled when the last context leaves. A Python callback cannot be called from a thread without the
GIL, so installing over one is refused (the reverse works: :mod:`msmtn_mj.scene.callback` chains a native one).
Contexts are entered and left from one thread while no step runs, in any order (each takes only its own
membranes out); the same membranes cannot be entered twice at once.

While a context is entered, MuJoCo's automatic reset is disabled on its model (``mjDSBL_AUTORESET``,
:func:`_disable_autoreset`); the last context on that model to leave restores it.
"""

from __future__ import annotations

import functools

import llvmlite.binding as llb
import mujoco
import numpy as np
from llvmlite import ir
from numba import cfunc, types
from numba.extending import intrinsic

from msmtn_mj.native import kernels as nk
from msmtn_mj.native.intrinsics import _address
from msmtn_mj.native.layout import REG
from msmtn_mj.native.passive import dispatch

#: Linker symbol holding the registry's address (:data:`msmtn_mj.native.layout.REG`).
SYMBOL = "msmtn_mj_native_registry"
_REGISTRY = np.zeros(REG.size, dtype=np.int64)
_CELL = np.array([_REGISTRY.ctypes.data], dtype=np.int64)
_STATE: dict = {"previous": None, "contexts": []}  # the Python objects behind the registry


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


def installed_contexts() -> tuple:
    """The entered :class:`~msmtn_mj.native.forces.NativeForces` contexts, innermost last."""
    return tuple(_STATE["contexts"])


def _sync_registry() -> None:
    """Write the installed contexts' addresses into the registry (count last, so readers see whole lists)."""
    ctxs = _STATE["contexts"]
    _REGISTRY[REG.n] = 0
    for i, c in enumerate(ctxs):
        _REGISTRY[REG.ctx + i] = c._ctx.ctypes.data
    _REGISTRY[REG.n] = len(ctxs)
