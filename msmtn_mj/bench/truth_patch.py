r"""A uniform load on a central circular patch as consistent nodal loads: exact on triangles the patch edge cuts.

The ``drum-patch`` case of :mod:`msmtn_mj.bench.truth_cases` loads a disk of radius ``a`` (centred at the
origin of the xy plane) with ``p`` per area. Its nodal loads are the consistent ones of linear triangles,

.. math:: f_i = p \int_{T \cap D_a} N_i \, dA = p\,\big(\alpha_i\,|T \cap D_a| + \beta_i \cdot M(T \cap D_a)\big),

with :math:`N_i = \alpha_i + \beta_i \cdot x` the corner's shape function and :math:`|\cdot|`, :math:`M` the area
and first moment of the triangle's part inside the patch, computed exactly (no quadrature error, so the FEM
converges at its natural order): as the signed sum over the triangle's edges ``PQ`` of the wedge ``(O, P, Q)``
cut by the circle, whose chord parts inside the circle are triangles and whose parts outside are circular sectors.
Inside the patch (a triangle wholly in it) this is ``p A / 3`` per corner, the usual lumped load.
"""

from __future__ import annotations

import numpy as np

from msmtn_mj.mesh import Mesh


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def wedge_moments(p: np.ndarray, q: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Signed area and first moment of the wedge ``(O, p, q)`` inside the circle of ``radius`` about ``O``.

    The segment ``p + s (q - p)`` meets the circle at the roots ``s1 <= s2`` of ``|p + s d|^2 = radius^2``; its
    part in ``[s1, s2]`` (clipped to ``[0, 1]``) spans a triangle with ``O``, the parts before and after it span
    sectors of angle :math:`\theta`, of area :math:`a^2\theta/2` and first moment
    :math:`\tfrac{a^3}{3}(\sin\varphi_1 - \sin\varphi_0,\ \cos\varphi_0 - \cos\varphi_1)`.

    Args:
        p: ``(m, 2) float`` first ends.
        q: ``(m, 2) float`` second ends.
        radius: circle radius (> 0).

    Returns:
        ``(area (m,), moment (m, 2))``: positive for a counter-clockwise ``(O, p, q)``.
    """
    d = q - p
    a2 = np.einsum("mi,mi->m", d, d)
    b = 2.0 * np.einsum("mi,mi->m", p, d)
    c = np.einsum("mi,mi->m", p, p) - radius**2
    disc = b * b - 4.0 * a2 * c
    root = np.sqrt(np.maximum(disc, 0.0))
    safe = np.where(a2 > 0.0, a2, 1.0)
    s1 = np.clip(np.where(disc > 0.0, (-b - root) / (2.0 * safe), 1.0), 0.0, 1.0)  # no crossing: all outside
    s2 = np.clip(np.where(disc > 0.0, (-b + root) / (2.0 * safe), 1.0), s1, 1.0)
    x1, x2 = p + s1[:, None] * d, p + s2[:, None] * d
    inner = 0.5 * _cross(x1, x2)
    area, moment = inner.copy(), inner[:, None] * (x1 + x2) / 3.0
    for u, v in ((p, x1), (x2, q)):  # the parts outside the circle: sectors (zero angle where there is none)
        theta = np.arctan2(_cross(u, v), np.einsum("mi,mi->m", u, v))
        phi = np.arctan2(u[:, 1], u[:, 0])
        area += 0.5 * radius**2 * theta
        moment += radius**3 / 3.0 * np.stack([np.sin(phi + theta) - np.sin(phi), np.cos(phi) - np.cos(phi + theta)], 1)
    return area, moment


def patch_moments(mesh: Mesh, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """``(area (m,), moment (m, 2))`` of each triangle's part inside the patch (the xy disk of ``radius``)."""
    corners = mesh.vertices[mesh.triangles][:, :, :2]
    sign = np.sign(_cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
    area, moment = np.zeros(len(corners)), np.zeros((len(corners), 2))
    for k in range(3):
        a, m = wedge_moments(corners[:, k], corners[:, (k + 1) % 3], radius)
        area += a
        moment += m
    return sign * area, sign[:, None] * moment


def patch_loads(mesh: Mesh, radius: float, load: float) -> np.ndarray:
    """``(n,) float`` consistent nodal loads of ``load`` per area on the central patch of ``radius`` (module docstring).

    Args:
        mesh: a flat mesh in the xy plane (the patch is centred at the origin).
        radius: patch radius ``a`` (> 0).
        load: ``p``, force per area.

    Returns:
        ``(n,) float`` nodal forces along the load; they sum to ``p pi a^2`` where the mesh covers the patch.
    """
    corners = mesh.vertices[mesh.triangles][:, :, :2]
    area, moment = patch_moments(mesh, radius)
    basis = np.linalg.inv(np.concatenate([np.ones((len(corners), 3, 1)), corners], axis=2))  # N_i = [1, x, y] @ col i
    weights = area[:, None] * basis[:, 0] + moment[:, 0, None] * basis[:, 1] + moment[:, 1, None] * basis[:, 2]
    out = np.zeros(mesh.n_vertices)
    np.add.at(out, mesh.triangles, load * weights)
    return out
