r"""External loads on membranes: follower (normal) pressure and its load stiffness.

A follower pressure ``p`` acts on the current surface along its normal. For a linear triangle the
consistent nodal force is the same on its three corners,

.. math:: f_a = \frac{p}{6}\,(x_j - x_i) \times (x_k - x_i),\qquad a \in \{i, j, k\},

a third of ``p`` times the current area vector. ``p > 0`` pushes along the normal of the
counter-clockwise ordering ``(i, j, k)``. On a closed surface (or one whose boundary is held fixed) these
forces are ``p`` times the gradient of the enclosed volume, so the load is conservative there and its load
stiffness symmetric; on an open patch with moving edges it is not.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from msmtn_mj.mesh.assembly import TriangleAssembler


def _corners(x: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)[np.asarray(triangles, dtype=np.int64)]


def pressure_forces(
    x: np.ndarray, triangles: np.ndarray, p: float, *, assembler: TriangleAssembler | None = None
) -> np.ndarray:
    """Nodal forces of a follower pressure.

    Args:
        x: ``(n, 3) float`` current positions.
        triangles: ``(m, 3) int`` vertex indices.
        p: pressure (force per current area); ``p > 0`` pushes along the counter-clockwise normal.
        assembler: optional :class:`~msmtn_mj.mesh.assembly.TriangleAssembler` for the same ``triangles``.

    Returns:
        ``(n, 3) float`` nodal forces.
    """
    pts = _corners(x, triangles)
    n2 = np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0])  # twice the area vector
    fe = np.repeat((p / 6.0) * n2[:, None, :], 3, axis=1)
    if assembler is None:
        assembler = TriangleAssembler(triangles, len(x))
    return assembler.vector(fe)


def pressure_element_tangent(x: np.ndarray, triangles: np.ndarray, p: float) -> np.ndarray:
    r"""Per-triangle load stiffness ``-d f / d x`` of a follower pressure.

    With ``[v]_\times`` the cross-product matrix, every corner ``a`` gets

    .. math:: -\frac{\partial f_a}{\partial x_b} = -\frac{p}{6}\,[x_{b+2} - x_{b+1}]_\times

    (corner indices modulo 3), independent of ``a``.

    Args:
        x: ``(n, 3) float`` current positions.
        triangles: ``(m, 3) int`` vertex indices.
        p: pressure.

    Returns:
        ``(m, 9, 9) float``, element dof order ``3 * a + c``; not symmetric.
    """
    pts = _corners(x, triangles)
    v = np.roll(pts, -2, axis=1) - np.roll(pts, -1, axis=1)  # v_b = x_{b+2} - x_{b+1}, (m, 3, 3)
    skew = np.zeros(v.shape + (3,))  # (m, b, c, d)
    skew[..., 0, 1], skew[..., 0, 2] = -v[..., 2], v[..., 1]
    skew[..., 1, 0], skew[..., 1, 2] = v[..., 2], -v[..., 0]
    skew[..., 2, 0], skew[..., 2, 1] = -v[..., 1], v[..., 0]
    kb = (-p / 6.0) * np.transpose(skew, (0, 2, 1, 3))  # (m, c, b, d)
    ke = np.broadcast_to(kb[:, None], (len(pts), 3, 3, 3, 3))  # (m, a, c, b, d)
    return ke.reshape(len(pts), 9, 9)


def pressure_tangent(
    x: np.ndarray, triangles: np.ndarray, p: float, *, assembler: TriangleAssembler | None = None
) -> sp.csr_matrix:
    """Load stiffness ``-d f / d x`` of a follower pressure, assembled.

    Args:
        x: ``(n, 3) float`` current positions.
        triangles: ``(m, 3) int`` vertex indices.
        p: pressure.
        assembler: reuse the index arrays of a :class:`~msmtn_mj.mesh.assembly.TriangleAssembler` built for the same
            ``triangles`` and vertex count (optional, saves rebuilding them on every call).

    Returns:
        ``(3n, 3n)`` CSR matrix, dof order ``3 * v + c``; not symmetric in general.
    """
    if assembler is None:
        assembler = TriangleAssembler(triangles, len(x))
    return assembler.matrix(pressure_element_tangent(x, triangles, p))
