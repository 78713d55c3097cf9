r"""Warp kernels of the membrane forces: one thread per (world, triangle), float32, atomic adds into ``qfrc_passive``.

The finite-strain ``msmtn`` (:mod:`msmtn_mj.elastic.green`) as the numba kernel ``green_chunk``
(:mod:`msmtn_mj.native.kernels`) evaluates it: with :math:`e_1 = x_j - x_i`, :math:`e_2 = x_k - x_i` and
:math:`d = (G_{11} - G^0_{11}, G_{22} - G^0_{22}, G_{12} - G^0_{12})` the change of their Gram matrix, the
condensed springs' energy is :math:`\tfrac12 d^T Q d` (the slaves condensed into ``Q``,
:func:`msmtn_mj.native.model.green_table`), so with :math:`s = Q d`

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


@wp.kernel
def green_forces(
    qpos: wp.array2d(dtype=float),
    tri: wp.array(dtype=wp.vec3i),
    qadr: wp.array(dtype=int),
    dofadr: wp.array(dtype=int),
    rest_e1: wp.array(dtype=wp.vec3),
    rest_e2: wp.array(dtype=wp.vec3),
    gram_residual: wp.array(dtype=wp.vec3),
    q_diag: wp.array(dtype=wp.vec3),
    q_off: wp.array(dtype=wp.vec3),
    young_scale: wp.array(dtype=float),
    pressure: wp.array(dtype=float),
    qfrc: wp.array2d(dtype=float),
):
    """Add the ``msmtn`` forces and the follower pressure of triangle ``t`` in world ``w`` to ``qfrc``.

    Args:
        qpos: ``(nworld, nq)`` ``d.qpos``.
        tri: ``(m,)`` corners ``(i, j, k)``.
        qadr: ``(n,)`` qpos address of each vertex's first slide joint, ``-1`` if fixed.
        dofadr: ``(n,)`` dof address of the same joint, ``-1`` if fixed.
        rest_e1: ``(m,)`` edge ``x_j - x_i`` at ``qpos = 0`` (membrane frame).
        rest_e2: ``(m,)`` edge ``x_k - x_i`` at ``qpos = 0``.
        gram_residual: ``(m,)`` ``G(e^0) - G^0`` as ``(11, 22, 12)``.
        q_diag: ``(m,)`` ``Q00, Q11, Q22``.
        q_off: ``(m,)`` ``Q01, Q02, Q12``.
        young_scale: ``(nworld,)`` factor on ``Q`` (Young's modulus relative to the membrane's).
        pressure: ``(nworld,)`` follower pressure.
        qfrc: ``(nworld, nv)`` ``d.qfrc_passive``, added to.
    """
    w, t = wp.tid()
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


@wp.kernel
def mass_damping(
    qvel: wp.array2d(dtype=float),
    dof: wp.array(dtype=int),
    coefficient: wp.array(dtype=float),
    scale: wp.array(dtype=float),
    qfrc: wp.array2d(dtype=float),
):
    """Explicit mass-proportional damping ``-alpha m_i qvel`` on slide dof ``dof[i]`` in world ``w``.

    Args:
        qvel: ``(nworld, nv)`` ``d.qvel``.
        dof: ``(f,)`` dof addresses (each once).
        coefficient: ``(f,)`` ``alpha m_i`` (N s/m).
        scale: ``(nworld,)`` factor on ``alpha`` per world.
        qfrc: ``(nworld, nv)`` ``d.qfrc_passive``, added to.
    """
    w, i = wp.tid()
    a = dof[i]
    qfrc[w, a] = qfrc[w, a] - scale[w] * coefficient[i] * qvel[w, a]
