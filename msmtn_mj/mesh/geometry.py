"""Per-triangle rest geometry: each triangle's own plane, its 2D coordinates and area.

Membranes need not be flat, so every triangle is measured in its own plane: node ``i`` at the origin,
edge ``ij`` along the local x axis, node ``k`` in the upper half plane. This is the frame of the paper's
Fig. 2 (vertices ``(0, 0)``, ``(a, 0)``, ``(alpha a, beta a)``).
"""

from __future__ import annotations

import numpy as np

#: Relative area below which a triangle counts as degenerate: area / (longest edge)^2.
DEGENERATE_AREA_RATIO = 1e-12


def triangle_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal frame of each triangle, from its three corner positions.

    Args:
        points: ``(m, 3, 3) float`` corner positions, ``points[e, a]`` is node ``a`` of triangle ``e``.

    Returns:
        ``(origin, axes, normal2)``: ``origin (m, 3)`` is node ``i``; ``axes (m, 2, 3)`` holds the unit local x
        axis (along ``ij``) and y axis (in plane, towards ``k``); ``normal2 (m, 3)`` is the unnormalised
        normal ``(x_j - x_i) x (x_k - x_i)`` (twice the area in length).
    """
    e1 = points[:, 1] - points[:, 0]
    e2 = points[:, 2] - points[:, 0]
    n = np.cross(e1, e2)
    ex = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    nn = n / np.linalg.norm(n, axis=1, keepdims=True)
    ey = np.cross(nn, ex)
    return points[:, 0], np.stack([ex, ey], axis=1), n


def rest_coordinates(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """2D coordinates of every triangle's corners in its own rest plane.

    Args:
        vertices: ``(n, 3) float`` positions.
        triangles: ``(m, 3) int`` vertex indices ``(i, j, k)``.

    Returns:
        ``(m, 3, 2) float``: node ``i`` at ``(0, 0)``, node ``j`` at ``(a, 0)``, node ``k`` at
        ``(alpha a, beta a)`` with ``beta > 0``.
    """
    pts = np.asarray(vertices, dtype=np.float64)[triangles]
    origin, axes, _ = triangle_frames(pts)
    rel = pts - origin[:, None, :]
    return np.einsum("mac,mdc->mad", rel, axes)


def areas(rest: np.ndarray) -> np.ndarray:
    """Signed areas of 2D triangles.

    Args:
        rest: ``(m, 3, 2) float`` corner coordinates.

    Returns:
        ``(m,) float`` areas, positive for counter-clockwise corners.
    """
    d1 = rest[:, 1] - rest[:, 0]
    d2 = rest[:, 2] - rest[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def shape_gradients(rest: np.ndarray) -> np.ndarray:
    """Gradients of the three linear shape functions of each triangle (constant per triangle).

    Args:
        rest: ``(m, 3, 2) float`` corner coordinates.

    Returns:
        ``(m, 3, 2) float``: ``g[e, a]`` is the gradient of node ``a``'s shape function, so that the
        deformation gradient is ``F = sum_a x_a g_a^T``.
    """
    dm = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]], axis=2)  # (m, 2, 2) columns
    dm_inv = np.linalg.inv(dm)  # rows: gradients of nodes j, k
    g = np.zeros((rest.shape[0], 3, 2))
    g[:, 1] = dm_inv[:, 0]
    g[:, 2] = dm_inv[:, 1]
    g[:, 0] = -g[:, 1] - g[:, 2]
    return g
