"""The process's one native passive callback and the registry of installed contexts it reads.

**One cfunc.** The process has one native callback (:func:`make_callback`, cached on disk). It reads a
registry of installed contexts through a linker symbol, so installing needs no compilation and contexts
(for several models, or several membrane sets) nest: each adds its membranes when MuJoCo calls it with its
model. A previously installed native callback (a ctypes function pointer) is chained: called first, and
reinstalled when the last context leaves. A Python callback cannot be called from a thread without the
GIL, so installing over one is refused (the reverse works: :mod:`msmtn_mj.runtime.python.callback` chains a native one).
Contexts are entered and left from one thread while no step runs, in any order (each takes only its own
membranes out); the same membranes cannot be entered twice at once.

A guarded context holds MuJoCo's automatic reset off on its model while entered
(:func:`msmtn_mj.runtime.host_settings.hold_autoreset_off`, one count per model shared with the Python backend).
"""

from __future__ import annotations

import functools

import llvmlite.binding as llb
import numpy as np
from llvmlite import ir
from numba import cfunc, types
from numba.extending import intrinsic

from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.intrinsics import _address
from msmtn_mj.runtime.native.layout import REG
from msmtn_mj.runtime.native.passive import dispatch

#: Linker symbol holding the registry's address (:data:`msmtn_mj.runtime.native.layout.REG`).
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


def installed_contexts() -> tuple:
    """The entered :class:`~msmtn_mj.runtime.native.forces.NativeForces` contexts, innermost last."""
    return tuple(_STATE["contexts"])


def _sync_registry() -> None:
    """Write the installed contexts' addresses into the registry (count last, so readers see whole lists)."""
    ctxs = _STATE["contexts"]
    _REGISTRY[REG.n] = 0
    for i, c in enumerate(ctxs):
        _REGISTRY[REG.ctx + i] = c._ctx.ctypes.data
    _REGISTRY[REG.n] = len(ctxs)
