"""LLVM intrinsics the native callback is built from: raw pointers, C calls, atomics.

numba cannot hold a pointer that MuJoCo hands it as a number, call a C function pointer, or do an atomic update
of shared memory; each intrinsic here emits the few LLVM instructions for one of those. They are the only
unchecked code of the package: each takes an address the caller got from MuJoCo or numpy.
"""

from __future__ import annotations

from llvmlite import ir
from numba import carray, njit, types
from numba.extending import intrinsic

from msmtn_mj.runtime.native import kernels as nk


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
def _call_rne(typingctx, fn, m, d, result):
    """Call ``mj_rne(m, d, 0, result)`` at address ``fn``: the bias forces without acceleration (all addresses)."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, s, args):
        vp, dp, i32 = ir.IntType(8).as_pointer(), ir.DoubleType().as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp, i32, dp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        m_, d_ = builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp)
        builder.call(f, [m_, d_, ir.Constant(i32, 0), builder.inttoptr(args[3], dp)])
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
