r"""Spring constants: MSMTN (exact, FEM-equivalent) and the classical edge-spring baselines.

Every triangle ``(i, j, k)`` carries three edge springs, on ``ij``, ``jk``, ``ki`` (``k1, k2, k3`` in the
paper), and, for MSMTN, three slave nodes ``c1, c2, c3`` at the centroids of the sub-triangles
``(i, j, G)``, ``(j, k, G)``, ``(k, i, G)`` (``G`` the centroid), each tied to all three corners by springs of
one shared stiffness ``kc``. Numbering follows the paper's Table 2 as read in ERRATA.md.

**Why the identification is one small linear solve.** Any nodal displacement of a triangle is a linear
field with strain :math:`\varepsilon = (\varepsilon_{xx}, \varepsilon_{yy}, \gamma_{xy})`. An edge spring of
rest vector :math:`L e` stretches by :math:`g^T\varepsilon` with :math:`g = L(e_x^2, e_y^2, e_x e_y)`. A
slave's three springs stretch by :math:`W\varepsilon - E v` (rows :math:`W_a = L_a(e_{ax}^2, e_{ay}^2,
e_{ax}e_{ay})`, :math:`E_a = e_a^T`, :math:`v` the slave's deviation from the linear field); condensing
:math:`v` out (eq. 3, equivalently eq. 11) leaves :math:`(n^T W \varepsilon)^2` with :math:`n` the unit null
vector of :math:`E^T`. So each of the six springs adds a rank-one term :math:`k_s g_s g_s^T` and the
condensed element stiffness equals the CST stiffness :math:`A t B^T D B` exactly when

.. math:: \sum_{s=1}^{6} k_s\, g_s g_s^T = A\, t\, D ,

six linear equations (the independent entries of a symmetric 3x3 matrix) in six unknowns, for any
plane-stress ``D``. This replaces the paper's eta/theta detour and eq. (8), whose ``k0`` is undefined in
the paper (ERRATA.md); the test suite checks eq. (8) with the ERRATA ``k0``.
"""

from __future__ import annotations

import numpy as np

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry

#: Corner pairs of the three edge springs (ij, jk, ki).
EDGES = np.array([[0, 1], [1, 2], [2, 0]])
#: Barycentric rest coordinates of the slaves c1 (i, j, G), c2 (j, k, G), c3 (k, i, G).
SLAVE_BARYCENTRIC = np.array([[4.0, 4.0, 1.0], [1.0, 4.0, 4.0], [4.0, 1.0, 4.0]]) / 9.0
_SYM = (np.array([0, 1, 2, 0, 0, 1]), np.array([0, 1, 2, 1, 2, 2]))


def _strain_vectors(d: np.ndarray) -> np.ndarray:
    """``(..., 2)`` rest vectors -> ``(..., 3)`` strain vectors ``L (e_x^2, e_y^2, e_x e_y)``."""
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    e = d / length
    return length * np.stack([e[..., 0] ** 2, e[..., 1] ** 2, e[..., 0] * e[..., 1]], axis=-1)


def slave_rest_positions(rest: np.ndarray) -> np.ndarray:
    """``(m, 3, 2)`` corner coordinates -> ``(m, 3, 2)`` rest positions of slaves c1, c2, c3."""
    return np.einsum("sa,mad->msd", SLAVE_BARYCENTRIC, rest)


def spring_strain_vectors(rest: np.ndarray) -> np.ndarray:
    """Strain vectors ``g_s`` of the six springs of every triangle.

    Args:
        rest: ``(m, 3, 2) float`` corner coordinates in each triangle's plane.

    Returns:
        ``(m, 6, 3) float``: rows 0-2 the edge springs ij, jk, ki; rows 3-5 the condensed slaves c1-c3,
        so that the condensed element energy is ``0.5 sum_s k_s (g_s . eps)^2``.
    """
    edge_vec = rest[:, EDGES[:, 1]] - rest[:, EDGES[:, 0]]  # (m, 3, 2)
    g_edge = _strain_vectors(edge_vec)
    slaves = slave_rest_positions(rest)
    r = rest[:, None, :, :] - slaves[:, :, None, :]  # (m, slave, corner, 2)
    w = _strain_vectors(r)  # (m, s, a, 3)
    e = r / np.linalg.norm(r, axis=-1, keepdims=True)
    n = np.cross(e[..., 0], e[..., 1])  # (m, s, 3) null vector of E^T: sum_a n_a e_a = 0
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    g_slave = np.einsum("msa,msak->msk", n, w)
    return np.concatenate([g_edge, g_slave], axis=1)


def _identification_system(rest: np.ndarray) -> np.ndarray:
    """``(m, 6, 6)`` matrix whose column ``s`` is the symmetric-entry vector of ``g_s g_s^T``."""
    g = spring_strain_vectors(rest)
    outer = np.einsum("msi,msj->msij", g, g)
    return np.transpose(outer[:, :, _SYM[0], _SYM[1]], (0, 2, 1))


def msmtn_constants(rest: np.ndarray, D: np.ndarray, thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """MSMTN spring constants of triangles given by their 2D corner coordinates.

    Args:
        rest: ``(m, 3, 2) float`` corners (any orientation; clockwise triangles give the same springs).
        D: ``(3, 3)`` or per-triangle ``(m, 3, 3) float`` plane-stress matrix in each triangle's frame.
        thickness: membrane thickness.

    Returns:
        ``(edge_k, slave_k)``, both ``(m, 3) float``: edge springs on ij, jk, ki and slave springs c1-c3.
    """
    D = np.broadcast_to(np.asarray(D, dtype=np.float64), (len(rest), 3, 3))
    target = np.abs(geometry.areas(rest))[:, None] * thickness * D[:, _SYM[0], _SYM[1]]
    k = np.linalg.solve(_identification_system(rest), target[..., None])[..., 0]
    return k[:, :3], k[:, 3:]


def spring_constants(mesh: Mesh, material: Material) -> tuple[np.ndarray, np.ndarray]:
    """MSMTN spring constants of every triangle of a mesh (vectorised, no loop per element).

    The slave-condensed stiffness of each triangle equals its constant-strain-triangle stiffness exactly.

    Args:
        mesh: the membrane.
        material: plane-stress material (isotropic or any SPD ``D``).

    Returns:
        ``(edge_k, slave_k)``, both ``(m, 3) float``: edge springs on ij, jk, ki; slave springs c1, c2, c3.
    """
    return msmtn_constants(mesh.rest_coordinates(), material.triangle_matrices(mesh), material.thickness)


def identification_condition(rest: np.ndarray) -> np.ndarray:
    """Condition number of each triangle's 6x6 identification system, for triangles scaled to unit size.

    The system is scale-free in ``k`` up to a factor ``L^2`` of every entry, so triangles are scaled to a
    longest edge of 1 first. Columns are left as they are.

    Returns:
        ``(m,) float``.
    """
    edge_len = np.linalg.norm(rest[:, EDGES[:, 1]] - rest[:, EDGES[:, 0]], axis=-1)
    return np.linalg.cond(_identification_system(rest / edge_len.max(axis=1)[:, None, None]))


def vangelder_constants(mesh: Mesh, material: Material) -> np.ndarray:
    r"""Van Gelder's edge springs, per triangle.

    A. Van Gelder, "Approximate simulation of elastic membranes by triangulated spring meshes", Journal of
    Graphics Tools 3(2):21-41, 1998: in its simplest form the stiffness of edge ``c`` is

    .. math:: k_c = E\,t \sum_{T \ni c} \frac{|T|}{|c|^2},

    the sum running over the (one or two) triangles that share the edge. Here each triangle contributes its
    own term, so the sum happens when the springs of neighbouring triangles are assembled. Van Gelder's
    formula holds no Poisson ratio (a spring mesh cannot represent a general one); for anisotropic materials
    ``E`` is taken as the mean of ``D_xx`` and ``D_yy`` times ``1 - nu^2`` with ``nu = D_xy / D_xx``, which for
    an isotropic material is ``E`` itself.

    Returns:
        ``(m, 3) float`` springs on ij, jk, ki.
    """
    rest = mesh.rest_coordinates()
    D = material.D
    young = material.young if material.is_isotropic else 0.5 * (D[0, 0] + D[1, 1]) * (1 - (D[0, 1] / D[0, 0]) ** 2)
    length2 = np.sum((rest[:, EDGES[:, 1]] - rest[:, EDGES[:, 0]]) ** 2, axis=-1)
    return young * material.thickness * np.abs(geometry.areas(rest))[:, None] / length2


def edge_spring_stiffness_6x6(rest: np.ndarray) -> np.ndarray:
    """Unit-stiffness 6x6 matrices of the three edge springs of each triangle, in the triangle's plane.

    Returns:
        ``(m, 3, 6, 6) float``, dof order ``(u_i, v_i, u_j, v_j, u_k, v_k)``.
    """
    m = rest.shape[0]
    d = rest[:, EDGES[:, 1]] - rest[:, EDGES[:, 0]]
    e = d / np.linalg.norm(d, axis=-1, keepdims=True)
    ee = np.einsum("msi,msj->msij", e, e)
    k = np.zeros((m, 3, 6, 6))
    for s, (a, b) in enumerate(EDGES):
        for p, q, sign in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
            k[:, s, 2 * p : 2 * p + 2, 2 * q : 2 * q + 2] = sign * ee[:, s]
    return k


def lloyd_constants(mesh: Mesh, material: Material) -> np.ndarray:
    r"""Lloyd et al.'s edge springs, per triangle.

    B. A. Lloyd, G. Szekely, M. Harders, "Identification of spring parameters for deformable object
    simulation", IEEE TVCG 13(5):1081-1094, 2007, identify edge springs by making the mass-spring element
    stiffness match the FEM (CST) element stiffness; their closed form is for the equilateral triangle,
    :math:`k = \frac{\sqrt{3}}{4} E t`, exact only for :math:`\nu = 1/3`. The generalisation used here
    applies their criterion to every triangle: the three springs minimise
    :math:`\| \sum_s k_s K_s - K_{CST} \|_F` (Frobenius norm of the 6x6 element matrices), a 3x3
    least-squares solve per triangle. It reproduces the closed form on the equilateral triangle.

    Returns:
        ``(m, 3) float`` springs on ij, jk, ki.
    """
    from msmtn_mj.elastic.fem import cst_stiffness

    rest = mesh.rest_coordinates()
    k_springs = edge_spring_stiffness_6x6(rest)
    k_cst = cst_stiffness(rest, material.triangle_matrices(mesh), material.thickness)
    gram = np.einsum("msij,mtij->mst", k_springs, k_springs)
    rhs = np.einsum("msij,mij->ms", k_springs, k_cst)
    return np.linalg.solve(gram, rhs[..., None])[..., 0]
