"""The follower pressure and Kelvin–Voigt strain damping of one membrane, natively (:func:`add_loads`).

The Python references are :func:`msmtn_mj.loads.pressure_forces` and
:meth:`msmtn_mj.damping.StrainKinematics.kelvin_voigt_forces`;
the table ``kv`` is :func:`msmtn_mj.runtime.native.kernels.kv_table`'s.
"""

from __future__ import annotations

from numba import njit

from msmtn_mj.runtime.native.kernels import KV_AT, KV_G, NJIT_OPTIONS


@njit(**NJIT_OPTIONS)
def add_loads(x, v, tri, kv, dmat, beta, pressure, center, target, out, wrench):
    r"""Add the follower pressure and the Kelvin–Voigt strain damping of one membrane to ``out``.

    Per triangle, as :func:`msmtn_mj.loads.pressure_forces` and
    :meth:`msmtn_mj.damping.StrainKinematics.kelvin_voigt_forces`:

    .. math:: f_a \mathrel{+}= \frac{p}{6}\, e_1 \times e_2 - A t\, F S_v g_a,\qquad
              S_v = \beta D \operatorname{sym}(F^T \dot F),\quad F = \sum_a x_a g_a^T,\
              \dot F = \sum_a v_a g_a^T

    A scalar loop: these terms cost a few dozen flops per triangle, next to the slaves' hundreds.

    Args:
        x: ``(n, 3) float`` positions.
        v: ``(n, 3) float`` velocities (read only when ``beta > 0``).
        tri: ``(3, m) int32`` corners.
        kv: ``(KV_ROWS, m) float`` shape gradients and ``A t`` (read only when ``beta > 0``).
        dmat: ``(9,) float`` plane-stress matrix ``D``, row-major.
        beta: Kelvin–Voigt coefficient (s); ``0`` skips the term.
        pressure: follower pressure; ``0`` skips the term.
        center: ``(3,) float`` point the torque is taken about.
        target: ``(n,) int32`` index in ``out`` of each vertex's x component, ``< 0``: dropped.
        out: ``(N,) float`` accumulator.
        wrench: ``(6,) float``, gets the pressure forces' sum and torque about ``center`` over all vertices
            (dropped ones too). The damping forces have neither.
    """
    p6 = pressure / 6.0
    for i in range(tri.shape[1]):
        ia, ib, ic = tri[0, i], tri[1, i], tri[2, i]
        ta, tb, tc = target[ia], target[ib], target[ic]
        if pressure != 0.0:
            e1x, e1y, e1z = x[ib, 0] - x[ia, 0], x[ib, 1] - x[ia, 1], x[ib, 2] - x[ia, 2]
            e2x, e2y, e2z = x[ic, 0] - x[ia, 0], x[ic, 1] - x[ia, 1], x[ic, 2] - x[ia, 2]
            nx, ny, nz = p6 * (e1y * e2z - e1z * e2y), p6 * (e1z * e2x - e1x * e2z), p6 * (e1x * e2y - e1y * e2x)
            for t in (ta, tb, tc):
                if t >= 0:
                    out[t] += nx
                    out[t + 1] += ny
                    out[t + 2] += nz
            sx = x[ia, 0] + x[ib, 0] + x[ic, 0] - 3.0 * center[0]
            sy = x[ia, 1] + x[ib, 1] + x[ic, 1] - 3.0 * center[1]
            sz = x[ia, 2] + x[ib, 2] + x[ic, 2] - 3.0 * center[2]
            wrench[0] += 3.0 * nx
            wrench[1] += 3.0 * ny
            wrench[2] += 3.0 * nz
            wrench[3] += sy * nz - sz * ny
            wrench[4] += sz * nx - sx * nz
            wrench[5] += sx * ny - sy * nx
        if beta > 0.0:
            gax, gay, gbx, gby = kv[KV_G, i], kv[KV_G + 1, i], kv[KV_G + 2, i], kv[KV_G + 3, i]
            gcx, gcy, at = kv[KV_G + 4, i], kv[KV_G + 5, i], kv[KV_AT, i]
            h00 = h01 = h10 = h11 = 0.0  # F^T dF
            for c in range(3):
                f0 = x[ia, c] * gax + x[ib, c] * gbx + x[ic, c] * gcx
                f1 = x[ia, c] * gay + x[ib, c] * gby + x[ic, c] * gcy
                d0 = v[ia, c] * gax + v[ib, c] * gbx + v[ic, c] * gcx
                d1 = v[ia, c] * gay + v[ib, c] * gby + v[ic, c] * gcy
                h00 += f0 * d0
                h01 += f0 * d1
                h10 += f1 * d0
                h11 += f1 * d1
            r0, r1, r2 = h00, h11, h01 + h10  # strain rate, Voigt (xx, yy, 2 xy)
            s0 = beta * (dmat[0] * r0 + dmat[1] * r1 + dmat[2] * r2)
            s1 = beta * (dmat[3] * r0 + dmat[4] * r1 + dmat[5] * r2)
            s2 = beta * (dmat[6] * r0 + dmat[7] * r1 + dmat[8] * r2)
            for c in range(3):
                f0 = x[ia, c] * gax + x[ib, c] * gbx + x[ic, c] * gcx
                f1 = x[ia, c] * gay + x[ib, c] * gby + x[ic, c] * gcy
                p0, p1 = f0 * s0 + f1 * s2, f0 * s2 + f1 * s1  # row c of F S_v
                if ta >= 0:
                    out[ta + c] -= at * (gax * p0 + gay * p1)
                if tb >= 0:
                    out[tb + c] -= at * (gbx * p0 + gby * p1)
                if tc >= 0:
                    out[tc + c] -= at * (gcx * p0 + gcy * p1)
