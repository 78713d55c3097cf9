r"""The models of the single-triangle study (:mod:`msmtn_mj.elastic.strain_study`): spring laws, slave condensations.

One free triangle in its own plane, corners ``X (3, 2)`` moved homogeneously to ``x = F X``, with the MSMTN spring
constants of :func:`msmtn_mj.elastic.identification.msmtn_constants` (C2 has its own identification), and the StVK
reference; self-contained numpy (it does not use ``SpringModel``, so that it stays an independent check of the
models it measures), vectorised over a leading batch axis of ``N`` triangles.

**Spring laws** (all ``psi = k g^2 / 2`` with a strain measure ``g(l, L)`` of the same small-strain slope):

- ``L1`` linear in length, :math:`g = l - L`;
- ``L2`` Green (biquadratic), :math:`g = (l^2 - L^2) / (2L)`, i.e. :math:`\psi = k (l^2 - L^2)^2 / (8 L^2)`;
- ``L3`` log strain, :math:`g = L \ln(l / L)`, i.e. :math:`\psi = k L^2 \ln(l/L)^2 / 2`.

**Condensations** (where the slaves are):

- ``C1`` each slave at its exact equilibrium in the triangle plane, the stationary point of
  :math:`\sum_a g(|y - x_a|, L_a)^2` (independent of ``kc``), found by a safeguarded Newton minimiser;
- ``C2`` slaves carried affinely, :math:`y = \sum_b \lambda_b x_b`, with their own least-squares identification
  (the affine slave's springs give a rank-5 family, :func:`affine_constants`);
- ``C3`` the paper's linear condensation (eq. 11) in the element's convected frame, as ``msmtn-linear`` does:
  :math:`y = \sum_b \lambda_b x_b + F M E`;
- ``C4`` finding 6 of the large-strain probe: slave strains measured from the affine slave point and condensed at
  first order, :math:`W_m = \tfrac{k_c}{2}(q_m \cdot g_m)^2` with :math:`q_m` the unit null vector of the slave's
  reference unit vectors; with ``L2`` it equals the StVK CST energy :math:`\tfrac{tA}{2} E : D : E` exactly.

The finite-difference tangents (:func:`fd_hessian`, :func:`stretch_hessian`) are here too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msmtn_mj.elastic import identification

LAWS = ("L1", "L2", "L3")
CONDENSATIONS = ("C1", "C2", "C3", "C4")
#: Slave Newton (C1) stops when the gradient of the slave objective is below this fraction of the rest size.
SLAVE_TOL = 1e-11
SLAVE_MAX_ITER = 60
#: Largest Newton step of a slave, as a fraction of its mean rest spring length (a trust region).
SLAVE_MAX_STEP = 0.5
#: The line search accepts a step that raises the slave objective by no more than its round-off.
_ROUNDOFF = 1e-12
_EDGES = identification.EDGES
_BARY = identification.SLAVE_BARYCENTRIC  # (slave, corner)


# ----------------------------------------------------------------------------------------------- triangles
@dataclass
class Triangles:
    """A batch of ``N`` reference triangles with the constants of every model.

    Attributes:
        rest: ``(N, 3, 2)`` corners. D: ``(N, 3, 3)`` plane-stress matrices. area: ``(N,)``.
        edge_len: ``(N, 3)`` rest lengths of ij, jk, ki.
        k: ``(N, 6)`` MSMTN constants (edges ij, jk, ki; slaves c1-c3). k_affine: ``(N, 6)`` C2's constants.
        affine_misfit: ``(N,)`` C2's relative Frobenius misfit of ``A t D``.
        slave_len: ``(N, 3, 3)`` rest lengths (slave, corner). u: ``(N, 3, 3, 2)`` unit slave->corner vectors.
        lin_m: ``(N, 3, 2, 3)`` eq. 11's slave offset per Voigt strain (C3). q: ``(N, 3, 3)`` C4's null vectors.
    """

    rest: np.ndarray
    D: np.ndarray
    area: np.ndarray
    edge_len: np.ndarray
    k: np.ndarray
    k_affine: np.ndarray
    affine_misfit: np.ndarray
    slave_len: np.ndarray
    u: np.ndarray
    lin_m: np.ndarray
    q: np.ndarray

    def take(self, index: np.ndarray) -> Triangles:
        """The triangles at ``index (M,) int``, as a new batch."""
        return Triangles(**{name: value[index] for name, value in vars(self).items()})


def _voigt_vectors(r: np.ndarray) -> np.ndarray:
    """``(..., 2)`` rest vectors -> ``(..., 3)`` ``L (e_x^2, e_y^2, e_x e_y)``: ``dl = w . eps`` (engineering)."""
    length = np.linalg.norm(r, axis=-1, keepdims=True)
    e = r / length
    return length * np.stack([e[..., 0] ** 2, e[..., 1] ** 2, e[..., 0] * e[..., 1]], axis=-1)


def affine_constants(rest: np.ndarray, D: np.ndarray, thickness: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    r"""C2's identification: least-squares constants for springs whose slaves move affinely.

    An affine slave's spring stretches by :math:`w_a \cdot \varepsilon`, so slave ``m`` adds
    :math:`k_{c,m} \sum_a w_a w_a^T` and each edge :math:`k_e w_e w_e^T`; the six constants minimise
    :math:`\|\sum_s k_s K_s - A t D\|_F` (minimum-norm ``lstsq``; every term has entry (0, 1) equal to (2, 2), so
    the family has rank 5 and fits exactly only where :math:`D_{01} = D_{22}`).

    Args:
        rest: ``(N, 3, 2)`` corners.
        D: ``(N, 3, 3)`` plane-stress matrices.
        thickness: membrane thickness.

    Returns:
        ``(k (N, 6), misfit (N,))``: constants (edges, slaves) and the relative Frobenius misfit.
    """
    w_edge = _voigt_vectors(rest[:, _EDGES[:, 1]] - rest[:, _EDGES[:, 0]])  # (N, 3, 3)
    slaves = np.einsum("sa,nad->nsd", _BARY, rest)
    w_slave = _voigt_vectors(rest[:, None] - slaves[:, :, None])  # (N, slave, corner, 3)
    terms = np.concatenate(
        [np.einsum("nei,nej->neij", w_edge, w_edge), np.einsum("nsai,nsaj->nsij", w_slave, w_slave)], axis=1
    )  # (N, 6, 3, 3)
    target = np.abs(_areas(rest))[:, None, None] * thickness * D
    k = np.zeros((len(rest), 6))
    misfit = np.zeros(len(rest))
    for n in range(len(rest)):  # a handful of distinct triangles: a loop is clearest
        a = terms[n].reshape(6, 9).T
        k[n] = np.linalg.lstsq(a, target[n].ravel(), rcond=1e-12)[0]
        misfit[n] = np.linalg.norm(a @ k[n] - target[n].ravel()) / np.linalg.norm(target[n])
    return k, misfit


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(...)`` z component of the cross product of ``(..., 2)`` vectors."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _areas(rest: np.ndarray) -> np.ndarray:
    return 0.5 * _cross2(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0])


def make_triangles(rest: np.ndarray, D: np.ndarray, thickness: float = 1.0) -> Triangles:
    """Build a :class:`Triangles` batch.

    Args:
        rest: ``(N, 3, 2) float`` counter-clockwise corners.
        D: ``(N, 3, 3) float`` plane-stress matrices.
        thickness: membrane thickness.

    Returns:
        the batch, with the constants of every condensation.
    """
    rest = np.ascontiguousarray(rest, dtype=np.float64)
    D = np.ascontiguousarray(np.broadcast_to(D, (len(rest), 3, 3)), dtype=np.float64)
    edge_k, slave_k = identification.msmtn_constants(rest, D, thickness)
    k_affine, misfit = affine_constants(rest, D, thickness)
    slaves = np.einsum("sa,nad->nsd", _BARY, rest)
    r = rest[:, None] - slaves[:, :, None]  # (N, slave, corner, 2)
    slave_len = np.linalg.norm(r, axis=-1)
    u = r / slave_len[..., None]
    w = _voigt_vectors(r)
    lin_m = np.linalg.solve(np.einsum("nsai,nsaj->nsij", u, u), np.einsum("nsai,nsak->nsik", u, w))
    cross = [_cross2(u[..., (a + 1) % 3, :], u[..., (a + 2) % 3, :]) for a in range(3)]
    q = np.stack(cross, axis=-1)  # sum_a q_a u_a = 0: the cofactors of the 2x3 matrix [u1 u2 u3]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    edge_len = np.linalg.norm(rest[:, _EDGES[:, 1]] - rest[:, _EDGES[:, 0]], axis=-1)
    return Triangles(
        rest, D, np.abs(_areas(rest)), edge_len, np.concatenate([edge_k, slave_k], axis=1), k_affine, misfit,
        slave_len, u, lin_m, q,
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------- kinematics
def deformation_gradient(rest: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``(N, 2, 2)`` deformation gradient of the linear map taking corners ``rest (N, 3, 2)`` to ``x (N, 3, 2)``."""
    dx = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]], axis=-1)
    dX = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]], axis=-1)
    return dx @ np.linalg.inv(dX)


def green_voigt(F: np.ndarray) -> np.ndarray:
    """``(N, 3)`` Green strain ``(E11, E22, 2 E12)`` of ``F (N, 2, 2)``."""
    c = np.einsum("nki,nkj->nij", F, F)
    return np.stack([0.5 * (c[:, 0, 0] - 1.0), 0.5 * (c[:, 1, 1] - 1.0), c[:, 0, 1]], axis=-1)


def stvk_energy(tri: Triangles, x: np.ndarray, thickness: float = 1.0) -> np.ndarray:
    r"""StVK constant-strain-triangle energy :math:`\tfrac{tA}{2} E : D : E`, ``(N,)``, of corners ``x (N, 3, 2)``."""
    e = green_voigt(deformation_gradient(tri.rest, x))
    return 0.5 * thickness * tri.area * np.einsum("ni,nij,nj->n", e, tri.D, e)


# ----------------------------------------------------------------------------------------------- spring laws
def spring_strain(law: str, length: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Strain measure ``g`` of a spring law and its first two derivatives in ``length`` (``psi = k g^2 / 2``).

    Args:
        law: ``"L1"``, ``"L2"`` or ``"L3"``.
        length: current lengths, any shape.
        rest: rest lengths, the same shape.

    Returns:
        ``(g, dg/dl, d2g/dl2)``, each of that shape.
    """
    if law == "L1":
        return length - rest, np.ones_like(length), np.zeros_like(length)
    if law == "L2":
        return (length**2 - rest**2) / (2.0 * rest), length / rest, 1.0 / rest
    if law == "L3":
        return rest * np.log(length / rest), rest / length, -rest / length**2
    raise ValueError(f"law must be one of {LAWS}, got {law!r}")


def _edge_energy(law: str, k: np.ndarray, tri: Triangles, x: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(x[:, _EDGES[:, 1]] - x[:, _EDGES[:, 0]], axis=-1)
    return 0.5 * np.sum(k[:, :3] * spring_strain(law, length, tri.edge_len)[0] ** 2, axis=1)


def _slave_energy(law: str, kc: np.ndarray, tri: Triangles, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(N,)`` energy of slaves at ``y (N, 3, 2)``: ``sum_m kc_m / 2 sum_a g(|x_a - y_m|)^2``."""
    length = np.linalg.norm(x[:, None] - y[:, :, None], axis=-1)  # (N, slave, corner)
    g = spring_strain(law, length, tri.slave_len)[0]
    return 0.5 * np.sum(kc * np.sum(g**2, axis=2), axis=1)


# ----------------------------------------------------------------------------------------------- C1 slaves
def _slave_objective(law, corners, rest_len, y, *, derivatives=True):
    """Unit-stiffness slave objective ``f = sum_a g_a^2 / 2`` ``(S,)``, gradient ``(S, 2)``, Hessian ``(S, 2, 2)``.

    Args:
        law: spring law.
        corners: ``(S, 3, 2)`` corners of each slave's triangle.
        rest_len: ``(S, 3)`` rest lengths of its springs.
        y: ``(S, 2)`` slave positions.
        derivatives: also return the gradient and the Hessian.
    """
    v = y[:, None] - corners  # (S, corner, 2): corner -> slave
    length = np.linalg.norm(v, axis=-1)
    g, dg, d2g = spring_strain(law, length, rest_len)
    f = 0.5 * np.sum(g**2, axis=1)
    if not derivatives:
        return f
    n = v / length[..., None]
    grad = np.sum((g * dg)[..., None] * n, axis=1)
    nn = n[..., :, None] * n[..., None, :]
    curv = (dg**2 + g * d2g)[..., None, None] * nn + (g * dg / length)[..., None, None] * (np.eye(2) - nn)
    return f, grad, np.sum(curv, axis=1)


def exact_slaves(law: str, tri: Triangles, x: np.ndarray, start: np.ndarray | None = None):
    """C1: every slave at the local minimum of its objective reached from ``start`` (default the affine point).

    Safeguarded Newton: the 2x2 Hessian is shifted to be positive definite, the step capped at
    :data:`SLAVE_MAX_STEP` rest lengths and halved until the objective decreases (Armijo). A slave stops when its
    gradient is below :data:`SLAVE_TOL` or its Newton step below round-off; only unfinished slaves are iterated.

    Args:
        law: spring law.
        tri: ``N`` triangles.
        x: ``(N, 3, 2)`` corners.
        start: ``(N, 3, 2)`` starting slave positions, or None.

    Returns:
        ``(y (N, 3, 2), residual (N,))``: slave positions and the largest relative gradient left, per triangle
        (converged where ``residual <= SLAVE_TOL``; above :data:`SLAVE_FAIL_TOL` the study reports a failure).
    """
    y = (np.einsum("sa,nad->nsd", _BARY, x) if start is None else start).reshape(-1, 2).copy()
    corners = np.repeat(x, 3, axis=0)  # (S, 3, 2), S = 3 N slaves
    rest_len = tri.slave_len.reshape(-1, 3)
    scale = rest_len.mean(axis=1)
    residual = np.zeros(len(y))
    todo = np.arange(len(y))
    for _ in range(SLAVE_MAX_ITER):
        c, lr, yt, sc = corners[todo], rest_len[todo], y[todo], scale[todo]
        f, grad, hess = _slave_objective(law, c, lr, yt)
        residual[todo] = np.linalg.norm(grad, axis=-1) / sc
        tr = hess[:, 0, 0] + hess[:, 1, 1]
        det = hess[:, 0, 0] * hess[:, 1, 1] - hess[:, 0, 1] ** 2
        lam_min = 0.5 * tr - np.sqrt(np.maximum(0.25 * tr**2 - det, 0.0))
        shift = np.where(lam_min > 1e-8 * np.abs(tr), 0.0, 1e-3 * np.abs(tr) + 1e-12 - lam_min)
        step = -np.linalg.solve(hess + shift[:, None, None] * np.eye(2), grad[..., None])[..., 0]
        step /= np.maximum(np.linalg.norm(step, axis=-1) / (SLAVE_MAX_STEP * sc), 1.0)[:, None]
        alpha = np.ones(len(todo))
        slope = np.sum(grad * step, axis=-1)
        for _ in range(30):  # halve until each slave's objective decreases (to within round-off)
            ft = _slave_objective(law, c, lr, yt + alpha[:, None] * step, derivatives=False)
            ok = ft <= f + 1e-4 * alpha * slope + _ROUNDOFF * np.abs(f)
            if ok.all():
                break
            alpha = np.where(ok, alpha, 0.5 * alpha)
        y[todo] = yt + alpha[:, None] * step
        done = (residual[todo] <= SLAVE_TOL) | (np.linalg.norm(step, axis=-1) <= 1e-14 * sc)
        todo = todo[~done]
        if not len(todo):
            break
    return y.reshape(-1, 3, 2), residual.reshape(-1, 3).max(axis=1)


# ----------------------------------------------------------------------------------------------- energies
def slave_positions(cond: str, law: str, tri: Triangles, x: np.ndarray, start=None) -> tuple[np.ndarray, np.ndarray]:
    """``(y (N, 3, 2), residual (N,))`` slave positions of C1, C2 or C3 (C4 has no slave point; C1's residual)."""
    if cond == "C1":
        return exact_slaves(law, tri, x, start)
    affine = np.einsum("sa,nad->nsd", _BARY, x)
    if cond == "C2":
        return affine, np.zeros(len(x))
    if cond == "C3":
        F = deformation_gradient(tri.rest, x)
        v = np.einsum("nsij,nj->nsi", tri.lin_m, green_voigt(F))  # (N, slave, 2) rest-frame offset
        return affine + np.einsum("nij,nsj->nsi", F, v), np.zeros(len(x))
    raise ValueError(f"condensation {cond!r} has no slave positions")


def energy(law: str, cond: str, tri: Triangles, x: np.ndarray, start=None) -> tuple[np.ndarray, np.ndarray]:
    """Condensed energy of a law and condensation at corners ``x (N, 3, 2)``.

    Args:
        law: one of :data:`LAWS`.
        cond: one of :data:`CONDENSATIONS`.
        tri: ``N`` triangles.
        x: ``(N, 3, 2)`` corners.
        start: C1's starting slave positions ``(N, 3, 2)`` or None.

    Returns:
        ``(W (N,), residual (N,))``; the residual is C1's slave residual (zero for the others).
    """
    if cond not in CONDENSATIONS:
        raise ValueError(f"cond must be one of {CONDENSATIONS}, got {cond!r}")
    k = tri.k_affine if cond == "C2" else tri.k
    w = _edge_energy(law, k, tri, x)
    if cond == "C4":
        xbar = np.einsum("sa,nad->nsd", _BARY, x)
        length = np.linalg.norm(x[:, None] - xbar[:, :, None], axis=-1)
        qg = np.sum(tri.q * spring_strain(law, length, tri.slave_len)[0], axis=2)
        return w + 0.5 * np.sum(k[:, 3:] * qg**2, axis=1), np.zeros(len(x))
    y, residual = slave_positions(cond, law, tri, x, start)
    return w + _slave_energy(law, k[:, 3:], tri, x, y), residual


# ----------------------------------------------------------------------------------------------- tangents
def fd_hessian(fun, z0: np.ndarray, h: float) -> np.ndarray:
    """Central finite-difference Hessian of a batched scalar function.

    ``H_ii = (f(z + h e_i) - 2 f(z) + f(z - h e_i)) / h^2``, ``H_ij = (f(++) - f(+-) - f(-+) + f(--)) / (4 h^2)``;
    all ``1 + 2n^2`` points go to ``fun`` in one call.

    Args:
        fun: maps ``(B, n)`` points to ``(B,)`` values.
        z0: ``(N, n) float`` points.
        h: step.

    Returns:
        ``(N, n, n) float``.
    """
    z0 = np.asarray(z0, dtype=np.float64)
    nb, n = z0.shape
    eye = np.eye(n) * h
    offsets = [np.zeros(n)]
    for i in range(n):
        offsets += [eye[i], -eye[i]]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    for i, j in pairs:
        offsets += [eye[i] + eye[j], eye[i] - eye[j], -eye[i] + eye[j], -eye[i] - eye[j]]
    offsets = np.array(offsets)  # (P, n)
    values = fun((z0[None] + offsets[:, None]).reshape(-1, n)).reshape(len(offsets), nb)
    hess = np.zeros((nb, n, n))
    for i in range(n):
        hess[:, i, i] = (values[1 + 2 * i] - 2.0 * values[0] + values[2 + 2 * i]) / h**2
    base = 1 + 2 * n
    for p, (i, j) in enumerate(pairs):
        pp, pm, mp, mm = values[base + 4 * p : base + 4 * p + 4]
        hess[:, i, j] = hess[:, j, i] = (pp - pm - mp + mm) / (4.0 * h**2)
    return hess


#: Symmetric perturbations ``dU`` of the stretch tensor (rotation-free directions of a homogeneous triangle).
STRETCH_BASIS = np.array([[[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]])


def stretch_hessian(energy_fn, tri: Triangles, F: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """FD Hessian ``(N, 3, 3)`` of the energy along rotation-free perturbations ``F' = R (U + dU)``, ``F = R U``.

    A plain rigid-mode projection would count the rotation's second variation, which is not zero at a stressed,
    unbalanced state, so the tangent is tested on the three symmetric ``dU`` directions instead.

    Args:
        energy_fn: ``(index (B,), sub, x (B, 3, 2)) -> (B,)`` energy of corners ``x`` of the triangles
            ``sub = tri.take(index)``.
        tri: ``N`` triangles.
        F: ``(N, 2, 2)`` deformation gradients.
        h: step in ``dU``.

    Returns:
        ``(N, 3, 3) float`` in the basis :data:`STRETCH_BASIS`.
    """
    u_svd, s, vt = np.linalg.svd(F)
    R = u_svd @ vt
    U = np.einsum("nki,nk,nkj->nij", vt, s, vt)
    nb = len(F)

    def fun(z):
        index = np.arange(len(z)) % nb
        Fz = R[index] @ (U[index] + np.einsum("bk,kij->bij", z, STRETCH_BASIS))
        sub = tri.take(index)
        return energy_fn(index, sub, np.einsum("bij,baj->bai", Fz, sub.rest))

    return fd_hessian(fun, np.zeros((nb, 3)), h)
