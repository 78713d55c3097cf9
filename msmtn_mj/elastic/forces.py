r"""Nonlinear spring forces, energy and tangent stiffness of the spring models.

Models (all vectorised over triangles; positions ``x`` are ``(n, 3) float``):

- ``"msmtn"`` (the default): the finite-strain MSMTN of :mod:`msmtn_mj.elastic.green`: the same constants and
  slaves, Green springs, slaves condensed at first order from the point the triangle carries affinely; its energy
  is the StVK CST's at every strain (bounded below, no slave iteration).
- ``"msmtn-classic"``: the paper's model: edge springs linear in length plus three slave nodes per triangle, each
  slave at its *exact* equilibrium in
  the triangle's current plane. With one stiffness on its three springs, a slave sits at the stationary point
  of :math:`\sum_a (|y - x_a| - L_a)^2` over :math:`y = x_i + s(x_j - x_i) + t(x_k - x_i)`, independent of
  :math:`k_c` (ERRATA.md); it is found by warm-started Newton steps on :math:`(s, t)`. By the envelope theorem
  the forces are minus the gradient of the condensed energy; the model is objective and conservative.
- ``"msmtn-linear"``: the paper's linear slave condensation (eq. 11 in the element plane; eq. 12, the slave
  following the element plane, out of it), made objective by working in the element's convected frame: the
  slave sits at :math:`y = \sum_a \lambda_a x_a + F\,M\,E`, with :math:`\lambda` its rest barycentric
  coordinates, :math:`F` the element's deformation gradient, :math:`E` its Green strain (zero under any rigid
  motion) and :math:`M` the 2x3 matrix of eq. 11's solve, done once at rest. It agrees with ``"msmtn-classic"`` to
  first order in the strain, needs no iteration, and is conservative (forces are the exact gradient).
- ``"vangelder"``, ``"lloyd"``: edge springs only, constants from :mod:`msmtn_mj.elastic.identification`.

Slaves with a negligible spring constant (for example every slave of an equilateral triangle at nu = 1/3)
are skipped. Slaves carry no mass and no load; their spring forces reach the corners.

**Warm start.** :meth:`SpringModel.forces` and :meth:`SpringModel.tangent` keep the exact slaves' solution as the
next call's starting point (``SpringModel._st``, also what the native kernels start from); :meth:`~SpringModel.energy`,
:meth:`~SpringModel.slave_positions` and :meth:`~SpringModel.spring_forces` read it but never write it. The
start only changes where the slave Newton stops inside its tolerance (:data:`SLAVE_NEWTON_TOL`), so results
depend on the order of calls by no more than :data:`CALL_ORDER_RTOL`, and an ``energy`` call changes no later result.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from msmtn_mj import validation
from msmtn_mj.elastic import green, identification
from msmtn_mj.elastic.fem import refuse_tension_field
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry

#: Spring models of this module.
SPRING_MODELS = ("msmtn", "msmtn-classic", "msmtn-linear", "vangelder", "lloyd")
#: The models with slave nodes (MSMTN's identified constants).
SLAVE_MODELS = ("msmtn", "msmtn-classic", "msmtn-linear")
#: A slave whose |kc| is below this fraction of the triangle's largest |k| is skipped (round-off of the
#: 6x6 identification solve leaves ~1e-15 relative where the exact value is 0).
SLAVE_SKIP_RTOL = 1e-10
#: Newton on the slave position stops when the in-plane residual is below this fraction of the rest size.
SLAVE_NEWTON_TOL = 1e-13
SLAVE_NEWTON_MAX_ITER = 50
#: After the iterations run out, a slave this close to equilibrium is accepted (Gauss-Newton steps on strongly
#: distorted triangles converge only linearly); forces then lack conservativeness at this relative level.
SLAVE_ACCEPT_TOL = 1e-8
#: Largest change of a slave's barycentric coordinates in one Newton step (a trust region).
SLAVE_MAX_STEP = 0.25
#: Largest difference, relative to the largest force (or tangent entry), between results at one state reached
#: from different warm starts: the slave Newton stops anywhere below SLAVE_NEWTON_TOL, and its last step is
#: quadratic, so the slaves differ by round-off of a few SLAVE_NEWTON_TOL at most.
CALL_ORDER_RTOL = 1e-11

_I3 = np.eye(3)


def spring_hessian(n: np.ndarray, stretch_ratio: np.ndarray) -> np.ndarray:
    r"""Unit-stiffness Hessian of :math:`\tfrac12(|v| - L)^2` with respect to ``v``.

    .. math:: H = n n^T + (1 - L/l)(I - n n^T)

    Args:
        n: ``(..., 3)`` unit spring directions.
        stretch_ratio: ``(...)`` rest over current length ``L / l``.

    Returns:
        ``(..., 3, 3) float``.
    """
    nn = n[..., :, None] * n[..., None, :]
    return nn + (1.0 - stretch_ratio)[..., None, None] * (_I3 - nn)


def _merge_edges(triangles: np.ndarray, edge_k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique undirected edges ``(e, 2)``, their summed springs ``(e,)`` and the edge of each triangle's ``(3 m,)``."""
    pairs = np.sort(triangles[:, identification.EDGES].reshape(-1, 2), axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    k = np.bincount(inverse.ravel(), weights=edge_k.ravel(), minlength=len(edges))
    return edges, k, inverse.ravel()


def _scatter_add(out: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """``out[index] += values`` with repeated indices summed (``np.add.at``, faster through bincount)."""
    idx, vals = index.ravel(), values.reshape(-1, 3)
    for c in range(3):
        out[:, c] += np.bincount(idx, weights=vals[:, c], minlength=len(out))


def _triangle_dofs(triangles: np.ndarray) -> np.ndarray:
    """``(m, 9) int`` global dof indices ``3 v + c`` of each triangle's corners."""
    return (3 * triangles[:, :, None] + np.arange(3)).reshape(-1, 9)


def assemble_blocks(dofs: np.ndarray, blocks: np.ndarray, ndof: int) -> sp.csr_matrix:
    """Sum element matrices into a sparse global matrix.

    Args:
        dofs: ``(m, d) int`` global dof of each element dof.
        blocks: ``(m, d, d) float`` element matrices.
        ndof: size of the global matrix.

    Returns:
        ``(ndof, ndof)`` CSR matrix.
    """
    d = dofs.shape[1]
    rows = np.repeat(dofs, d, axis=1).ravel()
    cols = np.tile(dofs, (1, d)).ravel()
    return sp.coo_matrix((blocks.ravel(), (rows, cols)), shape=(ndof, ndof)).tocsr()


class SpringModel:
    """Forces, energy and tangent of a spring model of a membrane.

    Args:
        mesh: rest configuration (its vertices are the rest positions).
        material: membrane material.
        model: one of :data:`SPRING_MODELS`.

    Attributes:
        edges: ``(e, 2) int`` unique edges; ``edge_k (e,)`` their springs (summed over the triangles sharing
            an edge) and ``edge_rest (e,)`` their rest lengths.
        slave_k: ``(m, 3) float`` slave springs (zero for the edge-only models and for skipped slaves).
    """

    def __init__(self, mesh: Mesh, material: Material, model: str = "msmtn"):
        validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
        validation.instance_of("material", material, Material, "msmtn_mj.Material")
        if model not in SPRING_MODELS:
            raise ValueError(f"unknown spring model {model!r}; choose one of {SPRING_MODELS}")
        if model != "msmtn":
            refuse_tension_field(material, f"the spring model {model!r}")
        self.mesh, self.material, self.model = mesh, material, model
        rest = mesh.rest_coordinates()
        if model in SLAVE_MODELS:
            edge_k, slave_k = identification.spring_constants(mesh, material)
            scale = np.maximum(np.abs(edge_k).max(axis=1), np.abs(slave_k).max(axis=1))
            slave_k = np.where(np.abs(slave_k) > SLAVE_SKIP_RTOL * scale[:, None], slave_k, 0.0)
        elif model == "vangelder":
            edge_k, slave_k = identification.vangelder_constants(mesh, material), np.zeros((len(rest), 3))
        else:
            edge_k, slave_k = identification.lloyd_constants(mesh, material), np.zeros((len(rest), 3))
        self.triangle_edge_k = edge_k
        self.edges, self.edge_k, self._edge_of = _merge_edges(mesh.triangles, edge_k)
        x0 = mesh.vertices
        self.edge_rest = np.linalg.norm(x0[self.edges[:, 1]] - x0[self.edges[:, 0]], axis=1)
        self.slave_k = slave_k
        active = np.nonzero(slave_k.ravel())[0]
        self._slave_tri = active // 3  # triangle of each active slave
        self._slave_kc = slave_k.ravel()[active]
        bary = np.tile(identification.SLAVE_BARYCENTRIC, (len(rest), 1, 1)).reshape(-1, 3)[active]
        self._slave_bary0 = bary  # (a, 3) rest barycentric coordinates
        slaves2d = identification.slave_rest_positions(rest).reshape(-1, 2)[active]
        r = rest[self._slave_tri] - slaves2d[:, None, :]  # (a, 3, 2) slave -> corners, rest plane
        self._slave_rest = np.linalg.norm(r, axis=-1)  # (a, 3)
        self._st = bary[:, 1:].copy()  # warm-started (s, t) of the exact slaves
        self._tri_dofs = _triangle_dofs(mesh.triangles)
        self._green = green.GreenSprings(mesh, material, edge_k, slave_k) if model == "msmtn" else None
        if model == "msmtn-linear":
            self._init_linear(rest, r)

    # ------------------------------------------------------------------ edges
    def _edge_terms(self, x):
        d = x[self.edges[:, 1]] - x[self.edges[:, 0]]
        length = np.linalg.norm(d, axis=1)
        n = d / length[:, None]
        return d, length, n

    # ------------------------------------------------------------------ slaves
    def _corners(self, x):
        return x[self.mesh.triangles[self._slave_tri]]  # (a, 3, 3) corner positions per active slave

    def _slave_springs(self, y, xc):
        v = y[:, None, :] - xc  # (a, 3, 3) corner -> slave
        length = np.linalg.norm(v, axis=-1)
        return v / length[..., None], length

    def exact_slave_positions(
        self, x: np.ndarray, *, warm_start: bool = True, remember: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Place every active slave at its exact equilibrium in its triangle's current plane.

        Args:
            x: ``(n, 3) float`` positions.
            warm_start: start from the kept warm start (else from the rest barycentric position).
            remember: keep this solution as the warm start of later calls (:meth:`forces` and :meth:`tangent` do;
                queries such as :meth:`energy` do not, so that they change no later result).

        Returns:
            ``(y, lam)``: ``(a, 3)`` slave positions and ``(a, 3)`` their barycentric coordinates.
        """
        xc = self._corners(x)
        t_mat = np.stack([xc[:, 1] - xc[:, 0], xc[:, 2] - xc[:, 0]], axis=2)  # (a, 3, 2)
        st = self._st.copy() if warm_start else self._slave_bary0[:, 1:].copy()
        tol = SLAVE_NEWTON_TOL * self._slave_rest.max(axis=1)
        for _ in range(SLAVE_NEWTON_MAX_ITER):
            y = xc[:, 0] + np.einsum("aij,aj->ai", t_mat, st)
            n, length = self._slave_springs(y, xc)
            q = np.einsum("ab,abi->ai", length - self._slave_rest, n)
            grad = np.einsum("aij,ai->aj", t_mat, q)
            if np.all(np.abs(grad).max(axis=1) <= tol * np.abs(t_mat).max(axis=(1, 2))):
                break
            h = spring_hessian(n, self._slave_rest / length).sum(axis=1)
            jac = np.einsum("aij,aik,akl->ajl", t_mat, h, t_mat)
            # A minimiser, not a root finder: where the Hessian is not positive definite (compressed
            # springs) take the Gauss-Newton step, which always descends, so the slave stays on the
            # branch of the rest equilibrium instead of jumping to a saddle.
            det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
            indefinite = (det <= 0.0) | (jac[:, 0, 0] <= 0.0)
            if np.any(indefinite):
                nn = np.einsum("abi,abj->aij", n[indefinite], n[indefinite])
                jac[indefinite] = np.einsum("aij,aik,akl->ajl", t_mat[indefinite], nn, t_mat[indefinite])
            det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
            collapsed = ~(np.abs(det) > 0.0)
            if np.any(collapsed):
                raise RuntimeError(
                    "exact slave placement impossible: triangles "
                    f"{np.unique(self._slave_tri[collapsed])[:10].tolist()} are collapsed (zero area)"
                )
            step = np.linalg.solve(jac, grad[..., None])[..., 0]
            big = np.abs(step).max(axis=1, keepdims=True)
            st -= step * np.minimum(1.0, SLAVE_MAX_STEP / np.maximum(big, 1e-300))
        else:
            worst = float((np.abs(grad).max(axis=1) / (tol * np.abs(t_mat).max(axis=(1, 2)))).max())
            if not worst * SLAVE_NEWTON_TOL <= SLAVE_ACCEPT_TOL:
                raise RuntimeError(
                    "exact slave placement did not converge: a triangle is collapsed or inverted beyond the "
                    f"model's reach (largest relative in-plane residual {worst * SLAVE_NEWTON_TOL:.3g})"
                )
        if remember:
            self._st = st
        lam = np.column_stack([1.0 - st.sum(axis=1), st])
        return xc[:, 0] + np.einsum("aij,aj->ai", t_mat, st), lam

    def _init_linear(self, rest, r):
        """Precompute eq. 11's slave correction ``v = M eps`` and shape gradients (``msmtn-linear``)."""
        e = r / self._slave_rest[..., None]  # (a, 3, 2)
        w = identification._strain_vectors(r)  # (a, 3, 3): W rows
        self._lin_m = np.linalg.solve(np.einsum("abi,abj->aij", e, e), np.einsum("abi,abk->aik", e, w))
        self._lin_g = geometry.shape_gradients(rest)[self._slave_tri]  # (a, 3, 2)

    def linear_slave_positions(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slave positions of ``msmtn-linear``: ``y = sum_a lam_a x_a + F M E``.

        Returns:
            ``(y (a, 3), F (a, 3, 2), v (a, 2))`` with ``v = M E`` the rest-frame correction.
        """
        xc = self._corners(x)
        f = np.einsum("aci,acj->aij", xc, self._lin_g)
        c = np.einsum("aki,akj->aij", f, f)
        strain = np.stack([0.5 * (c[:, 0, 0] - 1.0), 0.5 * (c[:, 1, 1] - 1.0), c[:, 0, 1]], axis=1)
        v = np.einsum("aij,aj->ai", self._lin_m, strain)
        y = np.einsum("ac,aci->ai", self._slave_bary0, xc) + np.einsum("aij,aj->ai", f, v)
        return y, f, v

    def _linear_dy(self, f, v):
        """``dy/dx_a`` of ``msmtn-linear``: ``(a, corner, 3, 3)`` and the strain Jacobian ``(a, c, 3, 3)``."""
        g = self._lin_g
        b = np.stack(
            [
                g[:, :, 0, None] * f[:, None, :, 0],
                g[:, :, 1, None] * f[:, None, :, 1],
                g[:, :, 0, None] * f[:, None, :, 1] + g[:, :, 1, None] * f[:, None, :, 0],
            ],
            axis=2,
        )  # (a, c, voigt, xyz)
        fm = np.einsum("aij,ajk->aik", f, self._lin_m)  # (a, 3, voigt)
        scal = self._slave_bary0 + np.einsum("acj,aj->ac", g, v)
        dy = scal[..., None, None] * _I3 + np.einsum("aik,ackl->acil", fm, b)
        return dy, b, fm

    # ------------------------------------------------------------------ public API
    def slave_positions(self, x: np.ndarray) -> np.ndarray:
        """``(a, 3)`` current positions of the active slaves (empty for edge-only models); keeps no warm start."""
        x = np.asarray(x, dtype=np.float64)
        if self._green is not None:
            return self._green.slave_positions(x, np.flatnonzero(self.slave_k.ravel()))
        if self.model == "msmtn-linear":
            return self.linear_slave_positions(x)[0]
        return self.exact_slave_positions(x)[0]

    def energy(self, x: np.ndarray) -> float:
        """Elastic energy of the condensed model at positions ``x (n, 3)``; keeps no warm start (module docstring)."""
        x = np.asarray(x, dtype=np.float64)
        if self._green is not None:
            return self._green.energy(x)
        _, length, _ = self._edge_terms(x)
        total = 0.5 * np.sum(self.edge_k * (length - self.edge_rest) ** 2)
        if len(self._slave_kc):
            y = self.slave_positions(x)
            _, sl = self._slave_springs(y, self._corners(x))
            total += 0.5 * np.sum(self._slave_kc[:, None] * (sl - self._slave_rest) ** 2)
        return float(total)

    def forces(self, x: np.ndarray) -> np.ndarray:
        """Internal forces ``(n, 3)`` at positions ``x (n, 3)``: minus the energy gradient."""
        x = np.asarray(x, dtype=np.float64)
        out = np.zeros_like(x)
        if self._green is not None:
            _scatter_add(out, self.mesh.triangles, self._green.element_forces(x))
            return out
        _, length, n = self._edge_terms(x)
        fe = (self.edge_k * (length - self.edge_rest))[:, None] * n  # pulls a towards b when stretched
        _scatter_add(out, self.edges[:, 0], fe)
        _scatter_add(out, self.edges[:, 1], -fe)
        if len(self._slave_kc):
            xc = self._corners(x)
            if self.model == "msmtn-linear":
                y, f, v = self.linear_slave_positions(x)
            else:
                y, lam = self.exact_slave_positions(x, remember=True)
            sn, sl = self._slave_springs(y, xc)
            g = (self._slave_kc[:, None] * (sl - self._slave_rest))[..., None] * sn  # dE/dy per spring
            q = g.sum(axis=1)
            if self.model == "msmtn-linear":
                # (dy/dx_c)^T q = (lam_c + G_c . v) q + F S(p) G_c, with p = M^T F^T q (see _linear_dy)
                p = np.einsum("aiv,ai->av", np.einsum("aij,ajk->aik", f, self._lin_m), q)
                sig = np.stack([np.stack([p[:, 0], p[:, 2]], -1), np.stack([p[:, 2], p[:, 1]], -1)], -2)
                scal = self._slave_bary0 + np.einsum("acj,aj->ac", self._lin_g, v)
                dyq = scal[..., None] * q[:, None, :] + np.einsum("aij,ajk,ack->aci", f, sig, self._lin_g)
            else:
                dyq = lam[..., None] * q[:, None, :]
            fc = g - dyq  # -dE/dx_c
            _scatter_add(out, self.mesh.triangles[self._slave_tri], fc)
        return out

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """Tangent stiffness ``(3n, 3n)``: minus the Jacobian of :meth:`forces`, analytic."""
        x = np.asarray(x, dtype=np.float64)
        ndof = 3 * len(x)
        if self._green is not None:
            return assemble_blocks(self._tri_dofs, self._green.element_tangents(x), ndof)
        _, length, n = self._edge_terms(x)
        h = self.edge_k[:, None, None] * spring_hessian(n, self.edge_rest / length)
        edge_blocks = np.block([[h, -h], [-h, h]]) if len(h) else np.zeros((0, 6, 6))
        edge_dofs = (3 * self.edges[:, :, None] + np.arange(3)).reshape(-1, 6)
        k = assemble_blocks(edge_dofs, edge_blocks, ndof)
        if len(self._slave_kc):
            blocks = self._slave_tangent_linear(x) if self.model == "msmtn-linear" else self._slave_tangent_exact(x)
            k = k + assemble_blocks(self._tri_dofs[self._slave_tri], blocks, ndof)
        return k

    def _slave_tangent_exact(self, x):
        """Condensed 9x9 tangent of each exact slave: Schur complement of its (s, t) coordinates."""
        xc = self._corners(x)
        y, lam = self.exact_slave_positions(x, remember=True)
        sn, sl = self._slave_springs(y, xc)
        kc = self._slave_kc
        hb = kc[:, None, None, None] * spring_hessian(sn, self._slave_rest / sl)  # (a, b, 3, 3)
        q = np.einsum("ab,abi->ai", kc[:, None] * (sl - self._slave_rest), sn)
        c = lam[:, :, None] - _I3[None]  # c[a, corner, b] = lam_corner - delta(corner, b)
        hxx = np.einsum("acb,adb,abij->acidj", c, c, hb).reshape(-1, 9, 9)
        t_mat = np.stack([xc[:, 1] - xc[:, 0], xc[:, 2] - xc[:, 0]], axis=2)
        hsum = hb.sum(axis=1)
        hxl = np.einsum("acb,abij,ajk->acik", c, hb, t_mat)  # (a, corner, 3, 2)
        hxl[:, 1, :, 0] += q
        hxl[:, 0, :, 0] -= q
        hxl[:, 2, :, 1] += q
        hxl[:, 0, :, 1] -= q
        hxl = hxl.reshape(-1, 9, 2)
        hll = np.einsum("aji,ajk,akl->ail", t_mat, hsum, t_mat)
        return hxx - hxl @ np.linalg.solve(hll, np.transpose(hxl, (0, 2, 1)))

    def _slave_tangent_linear(self, x):
        """9x9 Hessian of each ``msmtn-linear`` slave's energy, including the curvature of ``y(x)``."""
        xc = self._corners(x)
        y, f, v = self.linear_slave_positions(x)
        dy, b, fm = self._linear_dy(f, v)
        sn, sl = self._slave_springs(y, xc)
        kc = self._slave_kc
        hb = kc[:, None, None, None] * spring_hessian(sn, self._slave_rest / sl)
        q = np.einsum("ab,abi->ai", kc[:, None] * (sl - self._slave_rest), sn)
        jac = dy[:, None] - np.einsum("bc,ij->bcij", _I3, _I3)[None]  # (a, spring b, corner c, 3, 3)
        hxx = np.einsum("abcki,abkl,abdlj->acidj", jac, hb, jac)
        g = self._lin_g
        mb = np.einsum("avw,adwj->advj", self._lin_m, b)  # (a, corner d, 2, 3): M dE/dx_d
        gm = np.einsum("ack,adkj->acdj", g, mb)  # G_c . (M B_d)[:, j]
        term1 = np.einsum("ai,acdj->acidj", q, gm)  # q . dF/dx_c M dE/dx_d
        term2 = np.transpose(term1, (0, 3, 4, 1, 2))
        p = np.einsum("aiv,ai->av", fm, q)  # M^T F^T q, a Voigt "stress"
        sig = np.stack([np.stack([p[:, 0], p[:, 2]], -1), np.stack([p[:, 2], p[:, 1]], -1)], -2)
        geo = np.einsum("ack,akl,adl->acd", g, sig, g)
        term3 = geo[:, :, None, :, None] * _I3[None, None, :, None, :]
        return (hxx + term1 + term2 + term3).reshape(-1, 9, 9)

    def tension_state(self, x: np.ndarray) -> np.ndarray:
        """``(m,) int8`` tension-field state per triangle (:mod:`msmtn_mj.elastic.tension_field`), ``msmtn`` only.

        With ``material.tension_field``: where the membrane wrinkles or is slack; without it, where it is in
        compression (and would wrinkle). Needs an isotropic material.
        """
        if self._green is None:
            raise ValueError(f"tension_state: the spring model {self.model!r} has none (use 'msmtn' or 'fem')")
        return self._green.tension_state(np.asarray(x, dtype=np.float64))

    def spring_forces(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Spring tensions: ``(e,)`` on the edges and ``(m, 3, 3)`` on the slave springs (slave, corner).

        Positive is tension. Skipped slaves report zero. For the classic models the axial force ``k (l - L)``; for
        ``msmtn`` the Green tension ``dW/dgamma = k gamma`` (the axial force is that times ``l / L``), its slave
        springs' condensed share ``kc n_a (n . gamma)``.
        """
        x = np.asarray(x, dtype=np.float64)
        if self._green is not None:
            edge_t, slave_t = self._green.spring_tensions(x)
            merged = np.bincount(self._edge_of, weights=edge_t.ravel(), minlength=len(self.edges))
            return merged, np.where(self.slave_k[..., None] != 0.0, slave_t, 0.0)
        _, length, _ = self._edge_terms(x)
        edge_t = self.edge_k * (length - self.edge_rest)
        slave_t = np.zeros((self.mesh.n_triangles * 3, 3))
        if len(self._slave_kc):
            _, sl = self._slave_springs(self.slave_positions(x), self._corners(x))
            slave_t[np.nonzero(self.slave_k.ravel())[0]] = self._slave_kc[:, None] * (sl - self._slave_rest)
        return edge_t, slave_t.reshape(-1, 3, 3)
