r"""Native (numba) force kernels of the spring models of :mod:`msmtn_mj.elastic.forces`.

A triangle is described by its edge vectors :math:`e_1 = x_j - x_i`, :math:`e_2 = x_k - x_i` and their Gram
matrix :math:`G = T^T T`, :math:`T = [e_1\, e_2]`. A slave at barycentric :math:`(1 - s - t, s, t)` sees
corner ``b`` along :math:`v_b = T u_b` with :math:`u_0 = (s, t)`, :math:`u_1 = (s - 1, t)`,
:math:`u_2 = (s, t - 1)`, so

.. math:: |v_b|^2 = u_b^T G u_b, \qquad T^T v_b = G u_b ,

and Newton on :math:`(s, t)` (gradient :math:`\sum_b (1 - L_b/l_b)\, G u_b`, Hessian
:math:`\sum_b (1 - L_b/l_b)\, G + L_b l_b^{-3} (G u_b)(G u_b)^T`) runs in 2D. Every corner force is
:math:`\alpha_c e_1 + \beta_c e_2`; only the final assembly is 3D. Edge springs are kept per triangle
(``SpringModel.triangle_edge_k``): a shared edge's two springs have one rest length, so they sum to the
merged spring of :class:`~msmtn_mj.elastic.forces.SpringModel`.

Per call, :func:`msmtn_mj.runtime.native.accumulate.accumulate` takes chunks of :data:`CHUNK` triangles through four
loops: a scalar loop gathers the edge vectors into a 1D scratch with rows :data:`CHUNK` apart; the branch-free triangle
loops (one Newton step per slave, then the forces, energy and slave residuals) vectorise; a scalar loop re-solves
the rare slaves whose residual is above ``tol`` with the reference Newton of ``exact_slave_positions``; a scalar
loop scatters the corner forces. What it takes for LLVM to vectorise the triangle loops, from its optimisation
remarks: unsigned indices (numba's negative-index wraparound is a select per access), rows a constant distance apart
in the scratch and the warm starts (so LLVM proves the stores do not overlap; the warm starts are blocked by chunk
for that, see :data:`ST_ROWS`), no indirect loads, no inner loops or helpers taking arrays and storing (slaves are
written out three times), helpers inlined by numba (``inline="always"``), and the ``llvm.sqrt`` intrinsic instead of
libm's ``sqrt``. Everything is float64 IEEE arithmetic without fastmath, compiled lazily on first call and cached on
disk (``cache=True``). The loads (pressure, Kelvin–Voigt damping) are :func:`msmtn_mj.runtime.native.loads.add_loads`.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types, uint64
from numba.extending import intrinsic

from msmtn_mj.elastic.forces import SLAVE_MAX_STEP
from msmtn_mj.elastic.tension_field import STRAIN_ROUNDOFF
from msmtn_mj.runtime.native import hyperelastic as nh

#: numba options of every kernel: float64 IEEE arithmetic (no fastmath, so no FMA contraction either), no
#: Python division checks (``error_model="numpy"``, needed for vectorisation), GIL released, disk cache.
NJIT_OPTIONS = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
#: Triangles per chunk; the scratch (``BUF_ROWS * CHUNK`` floats, 40 KiB) stays in L1/L2.
CHUNK = 256
#: Kernel kinds; ``KIND_NONE``: no elastic forces (``"mujoco-flex"``: MuJoCo computes them), loads only.
KIND_NONE, KIND_EDGES, KIND_CLASSIC, KIND_LINEAR, KIND_GREEN, KIND_GREEN_TF = -1, 0, 1, 2, 3, 4
#: The incompressible hyperelastic CST ``fem-rubber`` (:mod:`msmtn_mj.elastic.hyperelastic`, issue 25).
KIND_RUBBER = 5
#: The kinds of the finite-strain ``msmtn`` (:mod:`msmtn_mj.elastic.green`), plain and with a tension field.
GREEN_KINDS = (KIND_GREEN, KIND_GREEN_TF)
#: Rows of the per-triangle constant table ``(rows, m)``.
ROW_EDGE_K = 0  # 3 rows: edge springs ij, jk, ki
ROW_EDGE_L = 3  # 3 rows: their rest lengths
ROW_KC = 6  # 3 rows: slave springs kc (0 for a skipped slave)
ROW_SLAVE_L = 9  # 9 rows: rest length from slave s to corner b at 9 + 3 s + b
ROW_INV_SCALE = 18  # 3 rows: 1 / largest rest length of slave s (Newton tolerance scale)
ROW_A = 21  # 4 rows (msmtn-linear): A = [g_j; g_k], the rest shape gradients, so that F = T A
ROW_M = 25  # 18 rows (msmtn-linear): eq. 11's 2x3 matrix M of slave s at 25 + 6 s + 3 r + c
#: Rows of ``msmtn`` (green kinds): with :math:`d = (G_{11} - G^0_{11}, G_{22} - G^0_{22}, G_{12} - G^0_{12})` the
#: change of the Gram matrix of the edges :math:`e_1, e_2`, the springs' energy is :math:`\tfrac12 d^T Q d`.
ROW_GQ = 0  # 6 rows: Q00, Q11, Q22, Q01, Q02, Q12
ROW_G0 = 6  # 3 rows: rest Gram G0_11, G0_22, G0_12
ROW_GA = 9  # 4 rows: A = T0^-1 (rest 2D edge matrix inverse, row-major), so that E = A^T (G - G0) A / 2
ROW_GT = 13  # 4 rows: T0 (row-major)
ROW_GNU = 17  # 1 row: the Poisson ratio of the tension field (isotropic)
#: Rows of ``fem-rubber``: the rest shape gradients ``A = [g_j; g_k]`` (row-major), so that ``F = [e_1 e_2] A``,
#: area times thickness, then the law (:func:`msmtn_mj.runtime.native.hyperelastic.law_row`).
ROW_RA, ROW_RAT, ROW_RLAW = 0, 4, 5
ROWS = {KIND_EDGES: 6, KIND_CLASSIC: 21, KIND_LINEAR: 43, KIND_GREEN: 18, KIND_GREEN_TF: 18,
        KIND_RUBBER: ROW_RLAW + nh.LAW_ROWS}  # fmt: skip
#: Rows of the per-triangle Kelvin–Voigt constants ``(KV_ROWS, m)`` of :func:`add_loads`: the rest shape
#: gradient ``g_a`` of corner ``a`` in rows ``2 a, 2 a + 1`` (:class:`msmtn_mj.damping.StrainKinematics`),
#: then area times thickness.
KV_G, KV_AT, KV_ROWS = 0, 6, 7


def kv_table(kinematics) -> np.ndarray:
    """``(KV_ROWS, m) float`` of a :class:`msmtn_mj.damping.StrainKinematics`: shape gradients, ``A t``."""
    m = len(kinematics.at)
    out = np.zeros((KV_ROWS, m))
    out[KV_G : KV_G + 6] = kinematics.grads.reshape(m, 6).T
    out[KV_AT] = kinematics.at
    return out


#: Kernel kind of each spring model of :mod:`msmtn_mj.elastic.forces`.
KINDS = {"msmtn": KIND_GREEN, "msmtn-classic": KIND_CLASSIC, "msmtn-linear": KIND_LINEAR, "vangelder": KIND_EDGES,
         "lloyd": KIND_EDGES}  # fmt: skip
#: Kernel kind of the FEM models that have one (:class:`msmtn_mj.runtime.native.model.NativeModel.from_hyperelastic`).
FEM_KINDS = {"fem-rubber": KIND_RUBBER}
#: Seconds spent compiling or loading kernels and callbacks (see :func:`msmtn_mj.runtime.native.compile_seconds`).
COMPILE_SECONDS: dict[str, float] = {}
#: Rows of the chunk scratch: edge vectors e1, e2, e3 (9), corner forces (9), energy, residual.
BUF_E, BUF_F, BUF_EN, BUF_RES, BUF_ROWS = 0, 9, 18, 19, 20
#: When more than one triangle in ``VECTOR_PASS_SHARE`` of a chunk is above the tolerance, the whole chunk
#: takes another vectorised Newton step (at most ``VECTOR_PASSES`` times) before the scalar re-solve: a
#: scalar re-solve costs about as much as 16 triangles of a vectorised pass.
VECTOR_PASS_SHARE, VECTOR_PASSES = 16, 3
#: Largest step of the barycentric coordinates: the reference's :data:`msmtn_mj.elastic.forces.SLAVE_MAX_STEP`
#: (one definition; numba reads it at compile time, and :func:`drop_stale_caches` recompiles when forces.py changes).
MAX_STEP = SLAVE_MAX_STEP
#: Rows of the warm-start array per chunk: ``(s, t)`` of slave ``sl`` in rows ``2 sl, 2 sl + 1``. The array
#: is blocked like the scratch: chunk ``c``, row ``r``, column ``j`` at ``(ST_ROWS c + r) CHUNK + j``, so the
#: triangle loops update it in place (constant row distances) without copies.
ST_ROWS = 6


def st_size(m: int) -> int:
    """Length of the blocked warm-start array of ``m`` triangles."""
    return ST_ROWS * CHUNK * (-(-m // CHUNK))


def block_st(st: np.ndarray) -> np.ndarray:
    """``(6, m)`` warm starts -> blocked ``(st_size(m),)`` (padding at the rest position of slave 0)."""
    m = st.shape[1]
    nc = -(-m // CHUNK)
    out = np.zeros((nc, ST_ROWS, CHUNK))
    padded = np.zeros((ST_ROWS, nc * CHUNK))
    padded[:, :m] = st
    padded[:, m:] = st[:, :1] if m else 0.0
    out[:] = padded.reshape(ST_ROWS, nc, CHUNK).transpose(1, 0, 2)
    return out.ravel()


def unblock_st(st: np.ndarray, m: int) -> np.ndarray:
    """Blocked warm starts -> ``(6, m)``."""
    return st.reshape(-1, ST_ROWS, CHUNK).transpose(1, 0, 2).reshape(ST_ROWS, -1)[:, :m]


#: The modules of the native code in dependency order (``tension_field`` and ``forces`` for constants), as paths
#: in the package. numba keys a cached function to its own file only, though its machine code includes what it
#: uses from the modules before it: :func:`drop_stale_caches`.
CACHED_MODULES = (
    "elastic/tension_field", "elastic/forces", "rubber/laws", "runtime/native/hyperelastic", "runtime/native/kernels",
    "runtime/native/accumulate", "runtime/native/loads", "runtime/native/solve", "runtime/native/sparse_ldl",
    "runtime/native/linear", "runtime/native/tangent", "runtime/native/layout", "runtime/native/intrinsics",
    "runtime/native/constraints", "runtime/native/potential", "runtime/native/implicit", "runtime/native/guard",
    "volume_law", "runtime/native/volume", "runtime/native/passive", "runtime/native/registry",
)  # fmt: skip


@functools.lru_cache(maxsize=1)
def drop_stale_caches() -> tuple[str, ...]:
    """Delete the numba cache files of a native module older than the source of a module it calls (once).

    Called before the first compilation (never at import); returns the names of the files removed. numba
    then recompiles them: an edited ``runtime/native/kernels.py`` reaches the cached callback too. Only numba's default
    cache folder (``__pycache__`` beside each source) is looked at.
    """
    root = Path(__file__).resolve().parents[2]  # the msmtn_mj package
    removed, newest = [], 0.0
    for name in CACHED_MODULES:
        source = root / f"{name}.py"
        folder = source.parent / "__pycache__"  # numba's default; a NUMBA_CACHE_DIR of the user's is theirs to clear
        newest = max(newest, source.stat().st_mtime)
        for f in folder.glob(f"{source.stem}.*.nb[ic]") if folder.is_dir() else ():
            if f.stat().st_mtime < newest:
                f.unlink(missing_ok=True)
                removed.append(f.name)
    return tuple(removed)


@intrinsic
def _sqrt(typingctx, x):
    """IEEE square root as the ``llvm.sqrt`` intrinsic.

    numba's ``np.sqrt`` calls libm ``sqrt``, which may set ``errno`` and so is not vectorised unless LLVM
    proves the argument non-negative.
    """
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.sqrt", [ir.DoubleType()])
        return builder.call(fn, args)

    return types.float64(types.float64), codegen


@njit(inline="always", **NJIT_OPTIONS)
def _at(r, j):
    """Unsigned index of scratch row ``r``, column ``j``: no wraparound check, row offsets constant-fold."""
    return uint64(r * CHUNK) + uint64(j)


@njit(inline="always", **NJIT_OPTIONS)
def _springs(g11, g12, g22, s, t):
    """Lengths ``l_b``, their inverses and ``w_b = G u_b`` of a slave's three springs."""
    w00 = g11 * s + g12 * t
    w01 = g12 * s + g22 * t
    w10, w11 = w00 - g11, w01 - g12
    w20, w21 = w00 - g12, w01 - g22
    n0 = _sqrt(s * w00 + t * w01)
    n1 = _sqrt((s - 1.0) * w10 + t * w11)
    n2 = _sqrt(s * w20 + (t - 1.0) * w21)
    return n0, n1, n2, 1.0 / n0, 1.0 / n1, 1.0 / n2, w00, w01, w10, w11, w20, w21


@njit(inline="always", **NJIT_OPTIONS)
def _newton_step(g11, g12, g22, s, t, l0, l1, l2):
    """One step of ``SpringModel.exact_slave_positions`` on ``(s, t)``; returns ``(s, t, |grad|_max)``.

    Gauss-Newton replaces Newton where the Hessian is not positive definite; the step is capped at
    :data:`MAX_STEP`. The gradient is the one before the step.
    """
    n0, n1, n2, i0, i1, i2, w00, w01, w10, w11, w20, w21 = _springs(g11, g12, g22, s, t)
    r0, r1, r2 = l0 * i0, l1 * i1, l2 * i2
    c0, c1, c2 = 1.0 - r0, 1.0 - r1, 1.0 - r2
    gr0 = c0 * w00 + c1 * w10 + c2 * w20
    gr1 = c0 * w01 + c1 * w11 + c2 * w21
    hs = c0 + c1 + c2
    # T^T n_b = w_b / l_b; Hessian T^T (sum (1 - r) I + r n n^T) T, Gauss-Newton T^T (sum n n^T) T.
    x0, y0, x1, y1, x2, y2 = i0 * w00, i0 * w01, i1 * w10, i1 * w11, i2 * w20, i2 * w21
    pa0, pb0, pc0 = x0 * x0, x0 * y0, y0 * y0
    pa1, pb1, pc1 = x1 * x1, x1 * y1, y1 * y1
    pa2, pb2, pc2 = x2 * x2, x2 * y2, y2 * y2
    j00 = hs * g11 + r0 * pa0 + r1 * pa1 + r2 * pa2
    j01 = hs * g12 + r0 * pb0 + r1 * pb1 + r2 * pb2
    j11 = hs * g22 + r0 * pc0 + r1 * pc1 + r2 * pc2
    k00, k01, k11 = pa0 + pa1 + pa2, pb0 + pb1 + pb2, pc0 + pc1 + pc2
    det = j00 * j11 - j01 * j01
    newton = (det > 0.0) & (j00 > 0.0)
    j00 = j00 if newton else k00
    j01 = j01 if newton else k01
    j11 = j11 if newton else k11
    # step = num / det, scaled down to max |step| = MAX_STEP: one division for both,
    # min(1 / det, MAX_STEP / (det max|step|)) = 1 / max(det, max|num| / MAX_STEP) (det > 0 on both branches).
    det = j00 * j11 - j01 * j01
    n0 = j11 * gr0 - j01 * gr1
    n1 = j00 * gr1 - j01 * gr0
    inv = 1.0 / max(det, max(abs(n0), abs(n1)) * (1.0 / MAX_STEP), 1e-300)
    return s - inv * n0, t - inv * n1, max(abs(gr0), abs(gr1))


@njit(inline="always", **NJIT_OPTIONS)
def _gram(buf, j):
    """Edge vectors ``e1, e2``, Gram entries, ``|e3|^2`` and ``max |T|`` of scratch column ``j``."""
    e1x, e1y, e1z = buf[_at(0, j)], buf[_at(1, j)], buf[_at(2, j)]
    e2x, e2y, e2z = buf[_at(3, j)], buf[_at(4, j)], buf[_at(5, j)]
    e3x, e3y, e3z = buf[_at(6, j)], buf[_at(7, j)], buf[_at(8, j)]
    g11 = e1x * e1x + e1y * e1y + e1z * e1z
    g12 = e1x * e2x + e1y * e2y + e1z * e2z
    g22 = e2x * e2x + e2y * e2y + e2z * e2z
    g33 = e3x * e3x + e3y * e3y + e3z * e3z
    tmax = max(max(abs(e1x), abs(e1y), abs(e1z)), max(abs(e2x), abs(e2y), abs(e2z)))
    return e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax


@njit(inline="always", **NJIT_OPTIONS)
def _edges(k, i, g11, g22, g33):
    """Edge energy and corner coefficients ``(a0, b0, a1, b1, a2, b2)``: corner ``c`` gets ``a e1 + b e2``."""
    l01, l12, l20 = _sqrt(g11), _sqrt(g33), _sqrt(g22)
    d01, d12, d20 = l01 - k[ROW_EDGE_L, i], l12 - k[ROW_EDGE_L + 1, i], l20 - k[ROW_EDGE_L + 2, i]
    k01, k12, k20 = k[ROW_EDGE_K, i], k[ROW_EDGE_K + 1, i], k[ROW_EDGE_K + 2, i]
    energy = 0.5 * (k01 * d01 * d01 + k12 * d12 * d12 + k20 * d20 * d20)
    t01, t12, t20 = k01 * d01 / l01, k12 * d12 / l12, k20 * d20 / l20
    return energy, t01, t20, -t01 - t12, t12, t12, -t20 - t12


@njit(inline="always", **NJIT_OPTIONS)
def _store(buf, j, energy, res, e1x, e1y, e1z, e2x, e2y, e2z, a0, b0, a1, b1, a2, b2):
    """Corner forces ``a_c e1 + b_c e2``, energy and residual into scratch column ``j``."""
    buf[_at(BUF_F, j)] = a0 * e1x + b0 * e2x
    buf[_at(BUF_F + 1, j)] = a0 * e1y + b0 * e2y
    buf[_at(BUF_F + 2, j)] = a0 * e1z + b0 * e2z
    buf[_at(BUF_F + 3, j)] = a1 * e1x + b1 * e2x
    buf[_at(BUF_F + 4, j)] = a1 * e1y + b1 * e2y
    buf[_at(BUF_F + 5, j)] = a1 * e1z + b1 * e2z
    buf[_at(BUF_F + 6, j)] = a2 * e1x + b2 * e2x
    buf[_at(BUF_F + 7, j)] = a2 * e1y + b2 * e2y
    buf[_at(BUF_F + 8, j)] = a2 * e1z + b2 * e2z
    buf[_at(BUF_EN, j)] = energy
    buf[_at(BUF_RES, j)] = res


@njit(**NJIT_OPTIONS)
def edge_chunk(buf, k, lo, n):
    """Edge springs only (``vangelder``, ``lloyd``): scratch columns ``0:n`` hold triangles ``lo:lo+n``."""
    ulo = uint64(lo)
    for j in range(uint64(n)):
        i = ulo + j
        e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax = _gram(buf, j)
        energy, a0, b0, a1, b1, a2, b2 = _edges(k, i, g11, g22, g33)
        _store(buf, j, energy, 0.0, e1x, e1y, e1z, e2x, e2y, e2z, a0, b0, a1, b1, a2, b2)


@njit(inline="always", **NJIT_OPTIONS)
def _green_forces(k, i, d0, d1, d2):
    """Energy and corner coefficients of ``msmtn`` at Gram change ``d`` (``ROW_GQ``): ``s = Q d``, ``-dW/de``."""
    q00, q11, q22 = k[ROW_GQ, i], k[ROW_GQ + 1, i], k[ROW_GQ + 2, i]
    q01, q02, q12 = k[ROW_GQ + 3, i], k[ROW_GQ + 4, i], k[ROW_GQ + 5, i]
    s0 = q00 * d0 + q01 * d1 + q02 * d2
    s1 = q01 * d0 + q11 * d1 + q12 * d2
    s2 = q02 * d0 + q12 * d1 + q22 * d2
    energy = 0.5 * (d0 * s0 + d1 * s1 + d2 * s2)
    a1, b1, a2, b2 = -2.0 * s0, -s2, -s2, -2.0 * s1  # dW/de1 = 2 s0 e1 + s2 e2, dW/de2 = s2 e1 + 2 s1 e2
    return energy, -a1 - a2, -b1 - b2, a1, b1, a2, b2


@njit(**NJIT_OPTIONS)
def green_chunk(buf, k, lo, n):
    """``msmtn`` (finite strain): the springs' quadratic form in the Gram change, no slave iteration."""
    ulo = uint64(lo)
    for j in range(uint64(n)):
        i = ulo + j
        e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax = _gram(buf, j)
        d0, d1, d2 = g11 - k[ROW_G0, i], g22 - k[ROW_G0 + 1, i], g12 - k[ROW_G0 + 2, i]
        energy, a0, b0, a1, b1, a2, b2 = _green_forces(k, i, d0, d1, d2)
        _store(buf, j, energy, 0.0, e1x, e1y, e1z, e2x, e2y, e2z, a0, b0, a1, b1, a2, b2)


@njit(inline="always", **NJIT_OPTIONS)
def relaxed_gram(k, i, d0, d1, d2):
    r"""Gram change of the elastic strain of the isotropic tension field (:mod:`msmtn_mj.elastic.tension_field`).

    :math:`E = A^T \Delta G A / 2`, principal :math:`E_1 \ge E_2`: taut (:math:`E_2 + \nu E_1 \ge 0`) keeps
    :math:`E`; slack (:math:`E_1 \le 0`) gives 0; wrinkled gives :math:`E_{el} = (1 + \nu) E_1 (E - E_2 I) /
    (E_1 - E_2) - \nu E_1 I` (uniaxial tension along the major direction). Returns ``(d0, d1, d2, state)``
    with :math:`\Delta G_{el} = 2 T_0^T E_{el} T_0` and state 0 taut, 1 wrinkled, 2 slack.
    """
    a00, a01, a10, a11 = k[ROW_GA, i], k[ROW_GA + 1, i], k[ROW_GA + 2, i], k[ROW_GA + 3, i]
    # E = A^T M A / 2 with M = [[d0, d2], [d2, d1]]
    m00, m01, m10, m11 = d0 * a00 + d2 * a10, d0 * a01 + d2 * a11, d2 * a00 + d1 * a10, d2 * a01 + d1 * a11
    exx = 0.5 * (a00 * m00 + a10 * m10)
    exy = 0.5 * (a00 * m01 + a10 * m11)
    eyy = 0.5 * (a01 * m01 + a11 * m11)
    nu = k[ROW_GNU, i]
    mean, half = 0.5 * (exx + eyy), 0.5 * (exx - eyy)
    r = _sqrt(half * half + exy * exy)
    e1, e2 = mean + r, mean - r
    if e2 + nu * e1 >= 0.0 or max(abs(e1), abs(e2)) <= STRAIN_ROUNDOFF:  # taut (round-off at rest too)
        return d0, d1, d2, 0
    if e1 <= 0.0:
        return 0.0, 0.0, 0.0, 2
    c = (1.0 + nu) * e1 / (e1 - e2)
    fxx, fyy, fxy = c * (exx - e2) - nu * e1, c * (eyy - e2) - nu * e1, c * exy
    t00, t01, t10, t11 = k[ROW_GT, i], k[ROW_GT + 1, i], k[ROW_GT + 2, i], k[ROW_GT + 3, i]
    # dG = 2 T^T E T
    p00, p01, p10, p11 = fxx * t00 + fxy * t10, fxx * t01 + fxy * t11, fxy * t00 + fyy * t10, fxy * t01 + fyy * t11
    return 2.0 * (t00 * p00 + t10 * p10), 2.0 * (t01 * p01 + t11 * p11), 2.0 * (t00 * p01 + t10 * p11), 1


@njit(**NJIT_OPTIONS)
def green_relaxed_chunk(buf, k, lo, n):
    """``msmtn`` with a tension field: the springs evaluated at each triangle's elastic strain."""
    for j in range(n):
        i = lo + j
        e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax = _gram(buf, j)
        d0, d1, d2, _ = relaxed_gram(k, i, g11 - k[ROW_G0, i], g22 - k[ROW_G0 + 1, i], g12 - k[ROW_G0 + 2, i])
        energy, a0, b0, a1, b1, a2, b2 = _green_forces(k, i, d0, d1, d2)
        _store(buf, j, energy, 0.0, e1x, e1y, e1z, e2x, e2y, e2z, a0, b0, a1, b1, a2, b2)


@njit(inline="always", **NJIT_OPTIONS)
def _exact_slave(kc, l0, l1, l2, inv_scale, s, t, g11, g12, g22):
    r"""A ``msmtn`` slave at ``(s, t)``: energy, ``|grad|_max / scale`` (0 if skipped), ``a0, b0, ..., b2``.

    Its corner forces are :math:`g_c - \lambda_c q` (``SpringModel.forces``), :math:`q` the net spring force.
    """
    n0, n1, n2, i0, i1, i2, w00, w01, w10, w11, w20, w21 = _springs(g11, g12, g22, s, t)
    c0, c1, c2 = 1.0 - l0 * i0, 1.0 - l1 * i1, 1.0 - l2 * i2
    gr = max(abs(c0 * w00 + c1 * w10 + c2 * w20), abs(c0 * w01 + c1 * w11 + c2 * w21))
    res = gr * inv_scale if kc != 0.0 else 0.0
    d0, d1, d2 = n0 - l0, n1 - l1, n2 - l2
    energy = 0.5 * kc * (d0 * d0 + d1 * d1 + d2 * d2)
    c0, c1, c2 = kc * c0, kc * c1, kc * c2
    q0 = c0 * s + c1 * (s - 1.0) + c2 * s  # the slave's net spring force is T (q0, q1)
    q1 = c0 * t + c1 * t + c2 * (t - 1.0)
    lam0 = 1.0 - s - t
    return (
        energy, res, c0 * s - lam0 * q0, c0 * t - lam0 * q1, c1 * (s - 1.0) - s * q0, c1 * t - s * q1,
        c2 * s - t * q0, c2 * (t - 1.0) - t * q1,
    )  # fmt: skip


@njit(inline="always", **NJIT_OPTIONS)
def _slave_consts(k, i, sl):
    """``kc, L0, L1, L2, 1 / scale`` of slave ``sl`` of triangle ``i``."""
    r = ROW_SLAVE_L + 3 * sl
    return k[ROW_KC + sl, i], k[r, i], k[r + 1, i], k[r + 2, i], k[ROW_INV_SCALE + sl, i]


@njit(**NJIT_OPTIONS)
def exact_chunk(buf, k, st, lo, j0, n):
    """``msmtn`` forces of scratch columns ``j0:j0+n`` (triangle ``lo + j``) with the slaves at ``st``.

    The residual row gets the largest relative residual ``|grad|_max / (scale max|T|)`` of the active
    slaves, the quantity ``exact_slave_positions`` compares with its tolerance.
    """
    ulo, sb = uint64(lo), uint64(ST_ROWS * lo)
    for j in range(uint64(j0), uint64(j0 + n)):
        i = ulo + j
        e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax = _gram(buf, j)
        energy, a0, b0, a1, b1, a2, b2 = _edges(k, i, g11, g22, g33)
        kc, l0, l1, l2, sc = _slave_consts(k, i, 0)
        en0, r0, p0, p1, p2, p3, p4, p5 = _exact_slave(
            kc, l0, l1, l2, sc, st[sb + _at(0, j)], st[sb + _at(1, j)], g11, g12, g22
        )
        kc, l0, l1, l2, sc = _slave_consts(k, i, 1)
        en1, r1, q0, q1, q2, q3, q4, q5 = _exact_slave(
            kc, l0, l1, l2, sc, st[sb + _at(2, j)], st[sb + _at(3, j)], g11, g12, g22
        )
        kc, l0, l1, l2, sc = _slave_consts(k, i, 2)
        en2, r2, u0, u1, u2, u3, u4, u5 = _exact_slave(
            kc, l0, l1, l2, sc, st[sb + _at(4, j)], st[sb + _at(5, j)], g11, g12, g22
        )
        _store(
            buf, j, energy + en0 + en1 + en2, max(r0, r1, r2) / tmax, e1x, e1y, e1z, e2x, e2y, e2z,
            a0 + p0 + q0 + u0, b0 + p1 + q1 + u1, a1 + p2 + q2 + u2, b1 + p3 + q3 + u3, a2 + p4 + q4 + u4,
            b2 + p5 + q5 + u5,
        )  # fmt: skip


@njit(**NJIT_OPTIONS)
def exact_step_chunk(buf, k, st, lo, n):
    """One Newton step (:func:`_newton_step`) for every slave of triangles ``lo:lo+n``, in ``st``."""
    ulo, sb = uint64(lo), uint64(ST_ROWS * lo)
    for j in range(uint64(n)):
        i = ulo + j
        _, _, _, _, _, _, g11, g12, g22, _, _ = _gram(buf, j)
        r = ROW_SLAVE_L  # three explicit blocks: an inner loop or an array-taking helper stops vectorising
        s, t, _ = _newton_step(g11, g12, g22, st[sb + _at(0, j)], st[sb + _at(1, j)], k[r, i], k[r + 1, i], k[r + 2, i])
        st[sb + _at(0, j)], st[sb + _at(1, j)] = s, t
        s, t, _ = _newton_step(
            g11, g12, g22, st[sb + _at(2, j)], st[sb + _at(3, j)], k[r + 3, i], k[r + 4, i], k[r + 5, i]
        )
        st[sb + _at(2, j)], st[sb + _at(3, j)] = s, t
        s, t, _ = _newton_step(
            g11, g12, g22, st[sb + _at(4, j)], st[sb + _at(5, j)], k[r + 6, i], k[r + 7, i], k[r + 8, i]
        )
        st[sb + _at(4, j)], st[sb + _at(5, j)] = s, t


@njit(inline="always", **NJIT_OPTIONS)
def _linear_slave(kc, l0, l1, l2, m00, m01, m02, m10, m11, m12, la0, la1, la2, a00, a01, a10, a11, g11, g12, g22,
                  ex, ey, exy):  # fmt: skip
    r"""A ``msmtn-linear`` slave: energy and corner coefficients.

    The slave sits at :math:`(s, t) = \lambda_{jk} + A v`, :math:`v = M E`; its corner force is
    :math:`g_c - (\lambda_c + g_c \cdot v)\, q - F S g_c` with :math:`S` the symmetric 2x2 of
    :math:`p = M^T F^T q` (Voigt), as in ``SpringModel._linear_dy``.
    """
    v0 = m00 * ex + m01 * ey + m02 * exy
    v1 = m10 * ex + m11 * ey + m12 * exy
    s = la1 + a00 * v0 + a01 * v1
    t = la2 + a10 * v0 + a11 * v1
    n0, n1, n2, i0, i1, i2, w00, w01, w10, w11, w20, w21 = _springs(g11, g12, g22, s, t)
    d0, d1, d2 = n0 - l0, n1 - l1, n2 - l2
    energy = 0.5 * kc * (d0 * d0 + d1 * d1 + d2 * d2)
    c0, c1, c2 = kc * (1.0 - l0 * i0), kc * (1.0 - l1 * i1), kc * (1.0 - l2 * i2)
    q0 = c0 * s + c1 * (s - 1.0) + c2 * s
    q1 = c0 * t + c1 * t + c2 * (t - 1.0)
    h0, h1 = g11 * q0 + g12 * q1, g12 * q0 + g22 * q1  # T^T q
    f0, f1 = a00 * h0 + a10 * h1, a01 * h0 + a11 * h1  # F^T q = A^T T^T q
    p0, p1, p2 = m00 * f0 + m10 * f1, m01 * f0 + m11 * f1, m02 * f0 + m12 * f1  # M^T F^T q
    gx0, gy0 = -a00 - a10, -a01 - a11  # shape gradients: g_0, g_1 = (a00, a01), g_2 = (a10, a11)
    sc0 = la0 + gx0 * v0 + gy0 * v1
    sc1 = la1 + a00 * v0 + a01 * v1
    sc2 = la2 + a10 * v0 + a11 * v1
    z00, z01 = p0 * gx0 + p2 * gy0, p2 * gx0 + p1 * gy0  # S g_c; F S g_c = T (A S g_c)
    z10, z11 = p0 * a00 + p2 * a01, p2 * a00 + p1 * a01
    z20, z21 = p0 * a10 + p2 * a11, p2 * a10 + p1 * a11
    return (
        energy,
        c0 * s - sc0 * q0 - (a00 * z00 + a01 * z01), c0 * t - sc0 * q1 - (a10 * z00 + a11 * z01),
        c1 * (s - 1.0) - sc1 * q0 - (a00 * z10 + a01 * z11), c1 * t - sc1 * q1 - (a10 * z10 + a11 * z11),
        c2 * s - sc2 * q0 - (a00 * z20 + a01 * z21), c2 * (t - 1.0) - sc2 * q1 - (a10 * z20 + a11 * z21),
    )  # fmt: skip


@njit(inline="always", **NJIT_OPTIONS)
def _linear_consts(k, i, sl):
    """``kc, L0, L1, L2`` and the 2x3 ``M`` (row-major) of slave ``sl`` of triangle ``i``."""
    r, mb = ROW_SLAVE_L + 3 * sl, ROW_M + 6 * sl
    return (
        k[ROW_KC + sl, i], k[r, i], k[r + 1, i], k[r + 2, i],
        k[mb, i], k[mb + 1, i], k[mb + 2, i], k[mb + 3, i], k[mb + 4, i], k[mb + 5, i],
    )  # fmt: skip


@njit(**NJIT_OPTIONS)
def linear_chunk(buf, k, bary, lo, n):
    """``msmtn-linear`` forces on scratch columns ``0:n`` (triangle ``lo + j``); ``bary (3, 3)``."""
    ulo = uint64(lo)
    for j in range(uint64(n)):
        i = ulo + j
        e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax = _gram(buf, j)
        energy, a0, b0, a1, b1, a2, b2 = _edges(k, i, g11, g22, g33)
        a00, a01, a10, a11 = k[ROW_A, i], k[ROW_A + 1, i], k[ROW_A + 2, i], k[ROW_A + 3, i]
        ga00, ga01 = g11 * a00 + g12 * a10, g11 * a01 + g12 * a11  # G A
        ga10, ga11 = g12 * a00 + g22 * a10, g12 * a01 + g22 * a11
        ex = 0.5 * (a00 * ga00 + a10 * ga10 - 1.0)  # Green strain of C = A^T G A
        ey = 0.5 * (a01 * ga01 + a11 * ga11 - 1.0)
        exy = a00 * ga01 + a10 * ga11
        kc, l0, l1, l2, m00, m01, m02, m10, m11, m12 = _linear_consts(k, i, 0)
        en0, p0, p1, p2, p3, p4, p5 = _linear_slave(
            kc, l0, l1, l2, m00, m01, m02, m10, m11, m12, bary[0, 0], bary[0, 1], bary[0, 2], a00, a01, a10, a11,
            g11, g12, g22, ex, ey, exy,
        )  # fmt: skip
        kc, l0, l1, l2, m00, m01, m02, m10, m11, m12 = _linear_consts(k, i, 1)
        en1, q0, q1, q2, q3, q4, q5 = _linear_slave(
            kc, l0, l1, l2, m00, m01, m02, m10, m11, m12, bary[1, 0], bary[1, 1], bary[1, 2], a00, a01, a10, a11,
            g11, g12, g22, ex, ey, exy,
        )  # fmt: skip
        kc, l0, l1, l2, m00, m01, m02, m10, m11, m12 = _linear_consts(k, i, 2)
        en2, u0, u1, u2, u3, u4, u5 = _linear_slave(
            kc, l0, l1, l2, m00, m01, m02, m10, m11, m12, bary[2, 0], bary[2, 1], bary[2, 2], a00, a01, a10, a11,
            g11, g12, g22, ex, ey, exy,
        )  # fmt: skip
        _store(
            buf, j, energy + en0 + en1 + en2, 0.0, e1x, e1y, e1z, e2x, e2y, e2z,
            a0 + p0 + q0 + u0, b0 + p1 + q1 + u1, a1 + p2 + q2 + u2, b1 + p3 + q3 + u3, a2 + p4 + q4 + u4,
            b2 + p5 + q5 + u5,
        )  # fmt: skip


@njit(inline="always", **NJIT_OPTIONS)
def rubber_stress(k, i, g11, g12, g22):
    r"""``fem-rubber`` at the Gram matrix ``G`` of ``e_1, e_2``: energy density, ``C``, ``S`` and the law's derivatives.

    .. math:: C = A^T G A,\qquad S = 2\,(w_T\, I + w_D \operatorname{adj} C)

    (:math:`D\,C^{-1} = \operatorname{adj} C`). Returns ``w, (c00, c01, c11), (s00, s01, s11), derivatives``.
    """
    a00, a01, a10, a11 = k[ROW_RA, i], k[ROW_RA + 1, i], k[ROW_RA + 2, i], k[ROW_RA + 3, i]
    h00, h01 = g11 * a00 + g12 * a10, g11 * a01 + g12 * a11  # G A
    h10, h11 = g12 * a00 + g22 * a10, g12 * a01 + g22 * a11
    c00, c01, c11 = a00 * h00 + a10 * h10, a00 * h01 + a10 * h11, a01 * h01 + a11 * h11
    d = nh.derivatives(k, i, ROW_RLAW, c00 + c11, c00 * c11 - c01 * c01)
    w_t, w_d = d[1], d[2]
    return d[0], c00, c01, c11, 2.0 * (w_t + w_d * c11), -2.0 * w_d * c01, 2.0 * (w_t + w_d * c00), d


@njit(**NJIT_OPTIONS)
def rubber_chunk(buf, k, lo, n):
    r"""``fem-rubber``: energy ``A t w`` and corner forces :math:`-A t\, F S g_a = -A t\,[e_1 e_2]\, A S g_a`.

    A triangle outside its law's domain (collapsed, inverted, a Gent chain limit) gets energy ``inf`` and NaN forces,
    as :class:`msmtn_mj.elastic.hyperelastic.HyperelasticFem`.
    """
    ulo = uint64(lo)
    for j in range(uint64(n)):
        i = ulo + j
        e1x, e1y, e1z, e2x, e2y, e2z, g11, g12, g22, g33, tmax = _gram(buf, j)
        w, c00, c01, c11, s00, s01, s11, _ = rubber_stress(k, i, g11, g12, g22)
        a00, a01, a10, a11 = k[ROW_RA, i], k[ROW_RA + 1, i], k[ROW_RA + 2, i], k[ROW_RA + 3, i]
        at = k[ROW_RAT, i]
        m00, m01 = -at * (a00 * s00 + a01 * s01), -at * (a00 * s01 + a01 * s11)  # -A t (A S)
        m10, m11 = -at * (a10 * s00 + a11 * s01), -at * (a10 * s01 + a11 * s11)
        aj, bj = m00 * a00 + m01 * a01, m10 * a00 + m11 * a01  # (A S) g_j with g_j = (a00, a01)
        ak, bk = m00 * a10 + m01 * a11, m10 * a10 + m11 * a11
        energy = at * w if w == w else math.inf
        _store(buf, j, energy, 0.0, e1x, e1y, e1z, e2x, e2y, e2z, -aj - ak, -bj - bk, aj, bj, ak, bk)
