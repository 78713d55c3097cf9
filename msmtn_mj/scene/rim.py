r"""The fixed vertices' mass, carried by the body that holds them: a welded child body ``{name}/rim``.

Fixed vertices are points of the membrane's parent (:mod:`msmtn_mj.scene.spec`): they add no body and no dof. Their
lumped masses (the ``density t A / 3`` share of each adjacent triangle the free vertices get too) belong to that
parent, so that a robot holding a membrane carries all of it: the model's total mass is the robot's plus the
membrane's ``density t A``. They are added to the parent as one child body without joints (welded), placed at the
membrane frame, with the total mass, centre of mass and full inertia tensor of those point masses
(:func:`rim_inertial`, MuJoCo's ``fullinertia``). Under a world parent there is nothing to carry and no body.
``fixed_mass=False`` (``add_membrane``, MJCF ``fixed_mass=false``) leaves them out, for a robot whose own masses
already count them.

**Regularisation.** Point masses on a line (one fixed vertex, or a straight fixed edge) have no inertia about it,
and MuJoCo refuses an inertia eigenvalue below ``mjMINVAL``; coplanar ones (a flat rim) have ``A + B = C``
exactly, which round-off can turn into MuJoCo's "inertia must satisfy A + B >= C" error. Each fixed vertex is
therefore the small sphere a free vertex body is (radius ``r``, the flex radius, a twentieth of the mean edge
by default): ``0.4 m r^2`` on the diagonal. It makes the tensor positive definite and ``A + B - C >= 0.4 M r^2``;
on a disk of radius ``R`` it changes the inertia by about ``(r / R)^2``, 1e-5 on a 10-edge radius.

The body is isolated from the host like the vertex bodies (explicit inertial, no gravity compensation, not mocap,
never fused by ``<compiler fusestatic>``); :func:`check_rim` verifies it in a compiled model.
"""

from __future__ import annotations

import mujoco
import numpy as np

#: Name of the body carrying a membrane's fixed vertices: ``{name}/rim``.
RIM_NAME = "{}/rim"
#: Inertia of a vertex about its own centre, per unit mass and squared radius (a solid sphere, 2 / 5).
SPHERE_INERTIA = 0.4


def rim_name(name: str, parent: str | None, fixed_masses: np.ndarray, carried: bool) -> str | None:
    """The rim body's name (:data:`RIM_NAME`), ``None`` when there is none.

    None when the mass is not ``carried``, when the world holds the fixed vertices, or when they have no mass.

    Args:
        name: membrane name.
        parent: the holding body's name (``None``: the world).
        fixed_masses: ``(k,) float`` lumped masses of the fixed vertices.
        carried: the ``fixed_mass`` option.
    """
    if not carried or parent is None or not float(np.sum(fixed_masses)) > 0.0:
        return None
    return RIM_NAME.format(name)


def rim_inertial(masses: np.ndarray, points: np.ndarray, radius: float) -> tuple[float, np.ndarray, np.ndarray]:
    r"""Mass, centre of mass and inertia tensor about it of point masses, each a sphere of ``radius``.

    .. math::

        M = \sum_i m_i, \quad c = \frac{1}{M} \sum_i m_i p_i, \quad
        I = \sum_i m_i \left( |d_i|^2 \mathbf{1} - d_i d_i^T \right) + \frac{2}{5} M r^2 \mathbf{1},
        \quad d_i = p_i - c

    Args:
        masses: ``(k,) float`` point masses, total > 0.
        points: ``(k, 3) float`` their positions.
        radius: the sphere radius ``r`` (module docstring: the regularisation).

    Returns:
        ``(M, (3,) float c, (6,) float I)``, ``I`` as MuJoCo's ``fullinertia``: ``Ixx, Iyy, Izz, Ixy, Ixz, Iyz``.
    """
    m = np.asarray(masses, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    total = float(m.sum())
    com = m @ p / total
    d = p - com
    tensor = np.einsum("i,ij,ik->jk", m, d, d)
    inertia = (np.trace(tensor) + SPHERE_INERTIA * total * float(radius) ** 2) * np.eye(3) - tensor
    return total, com, inertia[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]


def configure_rim_body(body, rec) -> None:
    """Give the rim body of membrane record ``rec`` its pose (the membrane frame) and the fixed vertices' inertia.

    Args:
        body: the ``MjsBody``, a child of ``rec.parent`` without joints.
        rec: the :class:`~msmtn_mj.scene.spec.MembraneSpec` (its ``radius`` set).
    """
    mass, com, full = rim_inertial(rec.masses[rec.fixed], rec.mesh.vertices[rec.fixed], rec.radius)
    body.pos = rec.pos
    body.quat = rec.quat
    body.mass = mass
    body.ipos = com
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.inertia = np.zeros(3)  # unset: MuJoCo refuses a diagonal inertia beside fullinertia (an XML reload has one)
    body.fullinertia = full
    body.explicitinertial = True
    body.gravcomp = 0.0
    body.mocap = False
    body.fuse = 0  # 0: never fused (mjsBody.fuse), so the name and check_rim hold under <compiler fusestatic>


def check_rim(model: mujoco.MjModel, rec, rtol: float) -> None:
    """Refuse a compiled model whose rim body (if ``rec.rim``) is missing, moves, or has another mass.

    Args:
        model: the compiled model.
        rec: the membrane's record.
        rtol: relative tolerance on the mass.

    Raises:
        ValueError: naming the membrane, the body and the likely cause.
    """
    if rec.rim is None:
        return
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, rec.rim)
    if body < 0:
        raise ValueError(f"membrane {rec.name!r}: the body {rec.rim!r} carrying its fixed vertices' mass is missing")
    parent = 0 if rec.parent is None else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, rec.parent)
    if model.body_parentid[body] != parent or model.body_jntnum[body] != 0 or model.body_gravcomp[body] != 0:
        raise ValueError(
            f"membrane {rec.name!r}: body {rec.rim!r} must be a child of {rec.parent!r} without joints or gravity "
            "compensation (the model was edited after the membrane was built)"
        )
    want = float(rec.masses[rec.fixed].sum())
    if abs(float(model.body_mass[body]) - want) > rtol * want:
        raise ValueError(
            f"membrane {rec.name!r}: body {rec.rim!r} has mass {float(model.body_mass[body]):.6g} in the model, the "
            f"fixed vertices' lumped mass is {want:.6g} (a <compiler settotalmass> or boundmass rescales it: remove "
            "it, or set the robot's masses on its own bodies)"
        )
