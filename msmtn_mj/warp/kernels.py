r"""Warp kernels of the membrane forces: one thread per (world, triangle), float32, atomic adds into ``qfrc_passive``.

The finite-strain ``msmtn`` (:mod:`msmtn_mj.elastic.green`) as the numba kernel ``green_chunk``
(:mod:`msmtn_mj.runtime.native.kernels`) evaluates it: with :math:`e_1 = x_j - x_i`, :math:`e_2 = x_k - x_i` and
:math:`d = (G_{11} - G^0_{11}, G_{22} - G^0_{22}, G_{12} - G^0_{12})` the change of their Gram matrix, the
condensed springs' energy is :math:`\tfrac12 d^T Q d` (the slaves condensed into ``Q``,
:func:`msmtn_mj.runtime.native.model.green_table`), so with :math:`s = Q d`

.. math:: f_j = -(2 s_0 e_1 + s_2 e_2),\qquad f_k = -(s_2 e_1 + 2 s_1 e_2),\qquad f_i = -f_j - f_k ,

plus the follower pressure :math:`\tfrac{p}{6} e_1 \times e_2` on every corner (:func:`msmtn_mj.loads.pressure_forces`).
In float32 the Gram change is not taken as a difference of two Gram matrices (which cancels about four digits at
a strain of 1e-4): a vertex sits at ``base + u`` with ``u`` its three slide coordinates, the edges are
:math:`e = e^0 + \Delta u`, and :math:`d_{11} = r_{11} + 2 e^0_1\cdot\Delta u_1 + \Delta u_1 \cdot \Delta u_1`
(likewise the others), with :math:`r = G(e^0) - G^0` taken once in float64 (zero unless the vertices at
``qpos = 0`` are not the rest shape).

No ``from __future__ import annotations`` here: Warp reads the kernels' annotations as objects.
"""

import warp as wp

from msmtn_mj.elastic.tension_field import STRAIN_ROUNDOFF

#: Principal strains below this are rest round-off, never wrinkles (as the numba ``relaxed_gram``).
_ROUNDOFF = wp.constant(float(STRAIN_ROUNDOFF))


@wp.func
def _displacement(qpos: wp.array2d(dtype=float), qadr: wp.array(dtype=int), world: int, vertex: int):
    """Slide coordinates ``u`` of ``vertex`` in ``world`` (zero for a fixed vertex, ``qadr < 0``)."""
    a = qadr[vertex]
    if a < 0:
        return wp.vec3(0.0, 0.0, 0.0)
    return wp.vec3(qpos[world, a], qpos[world, a + 1], qpos[world, a + 2])


@wp.func
def _add(qfrc: wp.array2d(dtype=float), dofadr: wp.array(dtype=int), world: int, vertex: int, f: wp.vec3):
    """Atomically add ``f`` to the three slide dofs of ``vertex`` (nothing for a fixed vertex)."""
    a = dofadr[vertex]
    if a >= 0:
        wp.atomic_add(qfrc, world, a, f[0])
        wp.atomic_add(qfrc, world, a + 1, f[1])
        wp.atomic_add(qfrc, world, a + 2, f[2])


@wp.func
def _relaxed(d: wp.vec3, a: wp.vec4, t0: wp.vec4, nu: float):
    r"""Gram change of the elastic strain of the isotropic tension field (the numba ``relaxed_gram``).

    :math:`E = A^T \Delta G A / 2`, principal :math:`E_1 \ge E_2`: taut (:math:`E_2 + \nu E_1 \ge 0`) keeps
    :math:`E`; slack (:math:`E_1 \le 0`) gives 0; wrinkled gives :math:`E_{el} = (1 + \nu) E_1 (E - E_2 I) /
    (E_1 - E_2) - \nu E_1 I`; returns :math:`\Delta G_{el} = 2 T_0^T E_{el} T_0` as ``(11, 22, 12)``.
    """
    m00 = d[0] * a[0] + d[2] * a[2]
    m01 = d[0] * a[1] + d[2] * a[3]
    m10 = d[2] * a[0] + d[1] * a[2]
    m11 = d[2] * a[1] + d[1] * a[3]
    exx = 0.5 * (a[0] * m00 + a[2] * m10)
    exy = 0.5 * (a[0] * m01 + a[2] * m11)
    eyy = 0.5 * (a[1] * m01 + a[3] * m11)
    mean = 0.5 * (exx + eyy)
    half = 0.5 * (exx - eyy)
    r = wp.sqrt(half * half + exy * exy)
    e1 = mean + r
    e2 = mean - r
    if e2 + nu * e1 >= 0.0 or wp.max(wp.abs(e1), wp.abs(e2)) <= _ROUNDOFF:
        return d
    if e1 <= 0.0:
        return wp.vec3(0.0, 0.0, 0.0)
    c = (1.0 + nu) * e1 / (e1 - e2)
    fxx = c * (exx - e2) - nu * e1
    fyy = c * (eyy - e2) - nu * e1
    fxy = c * exy
    p00 = fxx * t0[0] + fxy * t0[2]
    p01 = fxx * t0[1] + fxy * t0[3]
    p10 = fxy * t0[0] + fyy * t0[2]
    p11 = fxy * t0[1] + fyy * t0[3]
    return wp.vec3(
        2.0 * (t0[0] * p00 + t0[2] * p10), 2.0 * (t0[1] * p01 + t0[3] * p11), 2.0 * (t0[0] * p01 + t0[2] * p11)
    )


@wp.kernel
def green_forces(
    qpos: wp.array2d(dtype=float),
    tri: wp.array(dtype=wp.vec3i),
    qadr: wp.array(dtype=int),
    dofadr: wp.array(dtype=int),
    base: wp.array(dtype=wp.vec3),
    rest_e1: wp.array(dtype=wp.vec3),
    rest_e2: wp.array(dtype=wp.vec3),
    gram_residual: wp.array(dtype=wp.vec3),
    q_diag: wp.array(dtype=wp.vec3),
    q_off: wp.array(dtype=wp.vec3),
    relax: int,
    rest_inverse: wp.array(dtype=wp.vec4),
    rest_edges: wp.array(dtype=wp.vec4),
    poisson: wp.array(dtype=float),
    young_scale: wp.array(dtype=float),
    pressure: wp.array(dtype=float),
    moving_parent: int,
    marked: wp.array(dtype=int),
    qfrc: wp.array2d(dtype=float),
    wrench: wp.array2d(dtype=wp.vec3),
):
    """Add the ``msmtn`` forces and the follower pressure of triangle ``t`` in world ``w`` to ``qfrc``.

    On a moving parent the pressure's force and moment about the membrane origin (membrane frame) are summed
    into ``wrench`` for :func:`parent_wrench`; the elastic forces are balanced and have none.

    Args:
        qpos: ``(nworld, nq)`` ``d.qpos``.
        tri: ``(m,)`` corners ``(i, j, k)``.
        qadr: ``(n,)`` qpos address of each vertex's first slide joint, ``-1`` if fixed.
        dofadr: ``(n,)`` dof address of the same joint, ``-1`` if fixed.
        base: ``(n,)`` vertex positions at ``qpos = 0`` (membrane frame).
        rest_e1: ``(m,)`` edge ``x_j - x_i`` at ``qpos = 0`` (membrane frame).
        rest_e2: ``(m,)`` edge ``x_k - x_i`` at ``qpos = 0``.
        gram_residual: ``(m,)`` ``G(e^0) - G^0`` as ``(11, 22, 12)``.
        q_diag: ``(m,)`` ``Q00, Q11, Q22``.
        q_off: ``(m,)`` ``Q01, Q02, Q12``.
        relax: ``1``: the tension field (the springs at the elastic strain, :func:`_relaxed`).
        rest_inverse: ``(m,)`` ``A = T0^-1`` row-major (read with ``relax``).
        rest_edges: ``(m,)`` ``T0`` row-major, the rest 2D edges as columns (read with ``relax``).
        poisson: ``(m,)`` Poisson ratio of the tension field (read with ``relax``).
        young_scale: ``(nworld,)`` factor on ``Q`` (Young's modulus relative to the membrane's).
        pressure: ``(nworld,)`` follower pressure.
        moving_parent: ``1``: sum the pressure's wrench into ``wrench``.
        marked: ``(nworld,)`` the guard's marks (:func:`guard`): a marked world gets nothing.
        qfrc: ``(nworld, nv)`` ``d.qfrc_passive``, added to.
        wrench: ``(nworld, 2)`` force and moment about the membrane origin, added to (when ``moving_parent``).
    """
    w, t = wp.tid()
    if marked[w] != 0:
        return
    c = tri[t]
    ua = _displacement(qpos, qadr, w, c[0])
    du1 = _displacement(qpos, qadr, w, c[1]) - ua
    du2 = _displacement(qpos, qadr, w, c[2]) - ua
    e01 = rest_e1[t]
    e02 = rest_e2[t]
    r = gram_residual[t]
    d0 = r[0] + 2.0 * wp.dot(e01, du1) + wp.dot(du1, du1)
    d1 = r[1] + 2.0 * wp.dot(e02, du2) + wp.dot(du2, du2)
    d2 = r[2] + wp.dot(e01, du2) + wp.dot(du1, e02) + wp.dot(du1, du2)
    d = wp.vec3(d0, d1, d2)
    if relax != 0:
        d = _relaxed(d, rest_inverse[t], rest_edges[t], poisson[t])
    d0 = d[0]
    d1 = d[1]
    d2 = d[2]
    qd = q_diag[t]
    qo = q_off[t]
    k = young_scale[w]
    s0 = k * (qd[0] * d0 + qo[0] * d1 + qo[1] * d2)
    s1 = k * (qo[0] * d0 + qd[1] * d1 + qo[2] * d2)
    s2 = k * (qo[1] * d0 + qo[2] * d1 + qd[2] * d2)
    e1 = e01 + du1
    e2 = e02 + du2
    fj = -(2.0 * s0) * e1 - s2 * e2
    fk = -s2 * e1 - (2.0 * s1) * e2
    fi = -fj - fk
    fp = (pressure[w] / 6.0) * wp.cross(e1, e2)
    _add(qfrc, dofadr, w, c[0], fi + fp)
    _add(qfrc, dofadr, w, c[1], fj + fp)
    _add(qfrc, dofadr, w, c[2], fk + fp)
    if moving_parent != 0:
        xs = base[c[0]] + base[c[1]] + base[c[2]] + 3.0 * ua + du1 + du2  # x_i + x_j + x_k
        wp.atomic_add(wrench, w, 0, 3.0 * fp)
        wp.atomic_add(wrench, w, 1, wp.cross(xs, fp))


@wp.func
def _quat_to_mat(q: wp.quat):
    """Rotation matrix of a MuJoCo quaternion stored ``(w, x, y, z)`` (as ``mju_quat2Mat``)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return wp.mat33(
        w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z,
    )  # fmt: skip


@wp.kernel
def parent_wrench(
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    subtree_com: wp.array2d(dtype=wp.vec3),
    cdof: wp.array2d(dtype=wp.spatial_vector),
    parent: int,
    root: int,
    rotation: wp.mat33,
    offset: wp.vec3,
    chain: wp.array(dtype=int),
    wrench: wp.array2d(dtype=wp.vec3),
    qfrc: wp.array2d(dtype=float),
):
    r"""Apply the wrench summed by :func:`green_forces` to the parent: ``qfrc += J^T (f, torque)`` (``mj_applyFT``).

    With :math:`R` the membrane axes in the world and :math:`o` its origin, the world force is :math:`R F` and the
    torque about the root's subtree centre of mass :math:`c` is :math:`R M_o + (o - c) \times R F`; dof ``j`` of the
    parent's chain gets :math:`\mathrm{cdof}_{lin} \cdot f + \mathrm{cdof}_{ang} \cdot \tau` (MuJoCo's ``cdof``
    is angular, then linear).

    Args:
        xpos: ``(nworld, nbody)`` ``d.xpos``.
        xquat: ``(nworld, nbody)`` ``d.xquat`` (MuJoCo's order ``w, x, y, z`` in Warp's ``quat``).
        subtree_com: ``(nworld, nbody)`` ``d.subtree_com``.
        cdof: ``(nworld, nv)`` ``d.cdof``.
        parent: the parent body id.
        root: its root body id.
        rotation: membrane axes in the parent frame (columns).
        offset: membrane origin in the parent frame.
        chain: ``(c,)`` the dofs the parent's motion depends on.
        wrench: ``(nworld, 2)`` force and moment about the membrane origin, membrane frame.
        qfrc: ``(nworld, nv)`` ``d.qfrc_passive``, added to.
    """
    w, i = wp.tid()
    r = _quat_to_mat(xquat[w, parent])
    rm = r * rotation
    origin = xpos[w, parent] + r * offset
    f = rm * wrench[w, 0]
    torque = rm * wrench[w, 1] + wp.cross(origin - subtree_com[w, root], f)
    dof = chain[i]
    c = cdof[w, dof]
    qfrc[w, dof] = qfrc[w, dof] + wp.dot(wp.spatial_bottom(c), f) + wp.dot(wp.spatial_top(c), torque)


@wp.kernel
def strain_damping(
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    tri: wp.array(dtype=wp.vec3i),
    qadr: wp.array(dtype=int),
    dofadr: wp.array(dtype=int),
    base: wp.array(dtype=wp.vec3),
    grads: wp.array(dtype=wp.mat33),
    at: wp.array(dtype=float),
    dmat: wp.mat33,
    beta: float,
    marked: wp.array(dtype=int),
    qfrc: wp.array2d(dtype=float),
):
    r"""Kelvin–Voigt strain damping of triangle ``t`` in world ``w`` (the numba ``add_loads``'s ``beta`` term).

    .. math:: f_a \mathrel{-}= A t\, F S_v g_a,\qquad S_v = \beta D \operatorname{sym}(F^T \dot F),\quad
              F = \sum_a x_a g_a^T,\ \dot F = \sum_a v_a g_a^T

    Args:
        qpos: ``(nworld, nq)`` ``d.qpos``.
        qvel: ``(nworld, nv)`` ``d.qvel`` (slide velocities relative to the parent, along the membrane axes).
        tri: ``(m,)`` corners.
        qadr: ``(n,)`` qpos address of each vertex's first slide joint, ``-1`` if fixed.
        dofadr: ``(n,)`` its dof address, ``-1`` if fixed.
        base: ``(n,)`` vertex positions at ``qpos = 0`` (membrane frame).
        grads: ``(m,)`` rows ``a``: the rest shape gradient ``g_a`` of corner ``a`` (third column unused).
        at: ``(m,)`` rest area times thickness.
        dmat: the plane-stress matrix ``D`` (Voigt, engineering shear).
        beta: Kelvin–Voigt coefficient (s).
        marked: ``(nworld,)`` the guard's marks: a marked world gets nothing.
        qfrc: ``(nworld, nv)`` ``d.qfrc_passive``, added to.
    """
    w, t = wp.tid()
    if marked[w] != 0:
        return
    c = tri[t]
    g = grads[t]
    f0 = wp.vec3(0.0)
    f1 = wp.vec3(0.0)
    d0 = wp.vec3(0.0)
    d1 = wp.vec3(0.0)
    for a in range(3):
        x = base[c[a]] + _displacement(qpos, qadr, w, c[a])
        v = _displacement(qvel, dofadr, w, c[a])
        f0 += g[a, 0] * x
        f1 += g[a, 1] * x
        d0 += g[a, 0] * v
        d1 += g[a, 1] * v
    rate = wp.vec3(wp.dot(f0, d0), wp.dot(f1, d1), wp.dot(f0, d1) + wp.dot(f1, d0))  # strain rate, Voigt
    sv = beta * (dmat * rate)
    p0 = sv[0] * f0 + sv[2] * f1  # the columns of F S_v
    p1 = sv[2] * f0 + sv[1] * f1
    k = at[t]
    for a in range(3):
        _add(qfrc, dofadr, w, c[a], -k * (g[a, 0] * p0 + g[a, 1] * p1))


#: Reasons a world is marked by :func:`guard` (index into :data:`msmtn_mj.warp.membranes.REASONS`).
REASON_NONFINITE = wp.constant(1)
REASON_STRETCHED = wp.constant(2)


@wp.kernel
def guard(
    qpos: wp.array2d(dtype=float),
    time: wp.array(dtype=float),
    tri: wp.array(dtype=wp.vec3i),
    qadr: wp.array(dtype=int),
    rest_e1: wp.array(dtype=wp.vec3),
    rest_e2: wp.array(dtype=wp.vec3),
    max_stretch2: float,
    membrane: int,
    marked: wp.array(dtype=int),
    mark_time: wp.array(dtype=float),
    mark_membrane: wp.array(dtype=int),
):
    """Mark world ``w`` where triangle ``t`` has a non-finite corner or an edge beyond ``sqrt(max_stretch2)`` x rest.

    The first mark of a world wins (compare-and-swap); its time is ``d.time`` then, and ``membrane`` the index of
    the membrane that tripped it. A marked world is skipped by the force kernels of every membrane until it is
    reset; the other worlds go on.

    Args:
        qpos: ``(nworld, nq)`` ``d.qpos``.
        time: ``(nworld,)`` ``d.time``.
        tri: ``(m,)`` corners.
        qadr: ``(n,)`` qpos address of each vertex's first slide joint, ``-1`` if fixed.
        rest_e1: ``(m,)`` edge ``x_j - x_i`` at ``qpos = 0``.
        rest_e2: ``(m,)`` edge ``x_k - x_i`` at ``qpos = 0``.
        max_stretch2: the squared largest edge stretch.
        membrane: index of this membrane among the attached ones.
        marked: ``(nworld,)`` ``0`` or the reason (``REASON_*``), set here.
        mark_time: ``(nworld,)`` time of the mark, set here.
        mark_membrane: ``(nworld,)`` index of the membrane that marked the world, set here.
    """
    w, t = wp.tid()
    if marked[w] != 0:
        return
    c = tri[t]
    ua = _displacement(qpos, qadr, w, c[0])
    e01 = rest_e1[t]
    e02 = rest_e2[t]
    e1 = e01 + _displacement(qpos, qadr, w, c[1]) - ua
    e2 = e02 + _displacement(qpos, qadr, w, c[2]) - ua
    e3 = e2 - e1
    reason = int(0)
    if not (wp.isfinite(ua) and wp.isfinite(e1) and wp.isfinite(e2)):
        reason = REASON_NONFINITE
    elif (
        wp.dot(e1, e1) > max_stretch2 * wp.dot(e01, e01)
        or wp.dot(e2, e2) > max_stretch2 * wp.dot(e02, e02)
        or wp.dot(e3, e3) > max_stretch2 * wp.dot(e02 - e01, e02 - e01)
    ):
        reason = REASON_STRETCHED
    if reason != 0:
        if wp.atomic_cas(marked, w, 0, reason) == 0:
            mark_time[w] = time[w]
            mark_membrane[w] = membrane


@wp.kernel
def mass_damping(
    qvel: wp.array2d(dtype=float),
    dof: wp.array(dtype=int),
    coefficient: wp.array(dtype=float),
    scale: wp.array(dtype=float),
    marked: wp.array(dtype=int),
    qfrc: wp.array2d(dtype=float),
):
    """Explicit mass-proportional damping ``-alpha m_i qvel`` on slide dof ``dof[i]`` in world ``w``.

    Args:
        qvel: ``(nworld, nv)`` ``d.qvel``.
        dof: ``(f,)`` dof addresses (each once).
        coefficient: ``(f,)`` ``alpha m_i`` (N s/m).
        scale: ``(nworld,)`` factor on ``alpha`` per world.
        marked: ``(nworld,)`` the guard's marks: a marked world gets nothing.
        qfrc: ``(nworld, nv)`` ``d.qfrc_passive``, added to.
    """
    w, i = wp.tid()
    if marked[w] != 0:
        return
    a = dof[i]
    qfrc[w, a] = qfrc[w, a] - scale[w] * coefficient[i] * qvel[w, a]


@wp.kernel
def copy_world(source: wp.array(dtype=float), out: wp.array(dtype=float)):
    """``out[w] = source[w]``, both ``(nworld,)``: a per-world value set on the device (a graph copies on replay)."""
    w = wp.tid()
    out[w] = source[w]


@wp.kernel
def copy_column(source: wp.array2d(dtype=float), column: int, out: wp.array(dtype=float)):
    """``out[w] = source[w, column]``: :func:`copy_world` from a column of a ``(nworld, nmembrane)`` array."""
    w = wp.tid()
    out[w] = source[w, column]
