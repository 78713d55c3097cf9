"""A spring model or the rubber CST packed for the native kernels: :class:`NativeModel`, and compile times."""

from __future__ import annotations

import time

import numpy as np

from msmtn_mj.elastic import forces, green, identification
from msmtn_mj.elastic.forces import SpringModel
from msmtn_mj.elastic.hyperelastic import HyperelasticFem
from msmtn_mj.elastic.triangle_rest import TriangleRest
from msmtn_mj.material import isotropic_moduli
from msmtn_mj.mesh import geometry
from msmtn_mj.runtime.native import accumulate as na
from msmtn_mj.runtime.native import hyperelastic as nh
from msmtn_mj.runtime.native import kernels as nk


def compile_seconds() -> dict[str, float]:
    """Seconds spent compiling (or loading from numba's cache): ``"kernels"`` and ``"callback"``."""
    return dict(nk.COMPILE_SECONDS)


def _compile_kernels() -> None:
    """Compile the kernels for every kind on a one-triangle mesh, once per process."""
    if "kernels" in nk.COMPILE_SECONDS:
        return
    nk.drop_stale_caches()
    t0 = time.perf_counter()
    x = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    tri = np.array([[0], [1], [2]], dtype=np.int32)
    target = np.array([0, 3, 6], dtype=np.int32)
    buf = np.zeros(nk.BUF_ROWS * nk.CHUNK)
    for kind, rows in nk.ROWS.items():
        st = np.full(nk.st_size(1) if kind == nk.KIND_CLASSIC else 0, 1.0 / 3.0)
        k = np.ones((rows, 1))
        na.accumulate(x, tri, k, identification.SLAVE_BARYCENTRIC, st, kind, 1, 1.0, 1, target, np.zeros(9), buf)
    nk.COMPILE_SECONDS["kernels"] = time.perf_counter() - t0


def green_table(gs) -> np.ndarray:
    r"""``(kernels.ROWS[KIND_GREEN], m) float`` constants of a :class:`msmtn_mj.elastic.green.GreenSprings`.

    Spring ``s`` of vector :math:`v_s = \alpha e_1 + \beta e_2` (its corner weights at ``j`` and ``k``) has the
    Green strain :math:`\gamma_s = r_s \cdot d`, :math:`r_s = (\alpha^2, \beta^2, 2\alpha\beta) / (2 L_s)`; the
    condensed strains are :math:`h = N r\, d` and :math:`Q = \sum_r k_r (N r)_r (N r)_r^T`.
    """
    m = gs.mesh.n_triangles
    alpha, beta = green.STENCILS[:, 1], green.STENCILS[:, 2]
    r = np.stack([alpha**2, beta**2, 2.0 * alpha * beta], axis=-1)[None] / (2.0 * gs.rest_length[..., None])
    h = np.concatenate([r[:, :3], np.einsum("msa,msai->msi", gs.null, r[:, 3:].reshape(m, 3, 3, 3))], axis=1)
    q = np.einsum("mr,mri,mrj->mij", gs.k, h, h)
    rest = gs.mesh.rest_coordinates()
    t0 = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0]], axis=2)  # (m, 2, 2) columns e1, e2
    g0 = np.einsum("mki,mkj->mij", t0, t0)
    out = np.zeros((nk.ROWS[nk.KIND_GREEN], m))
    out[nk.ROW_GQ : nk.ROW_GQ + 6] = q[:, [0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]].T
    out[nk.ROW_G0 : nk.ROW_G0 + 3] = g0[:, [0, 1, 0], [0, 1, 1]].T
    out[nk.ROW_GA : nk.ROW_GA + 4] = np.linalg.inv(t0).reshape(m, 4).T
    out[nk.ROW_GT : nk.ROW_GT + 4] = t0.reshape(m, 4).T
    if gs.tension_field:  # from D: a Material.from_matrix of isotropic form has no ``poisson``
        out[nk.ROW_GNU] = isotropic_moduli(gs._D)[1]
    return out


class NativeModel:
    """A spring model (or the rubber CST) packed for the native kernels (structure of arrays, per triangle).

    An instance keeps its own scratch and warm starts: use one per thread.

    Attributes:
        model: spring model name.
        kind: kernel kind (``kernels.KIND_*``).
        n_vertices: ``n``.
        triangles: ``(3, m) int32`` corners, one row per corner.
        constants: ``(rows, m) float`` per-triangle constants (``kernels.ROW_*``): edge springs and
            rest lengths (the per-triangle springs of ``SpringModel.triangle_edge_k``), slave springs, rest
            lengths and tolerance scales, and for ``msmtn-linear`` the shape gradients and eq. 11's ``M``.
        bary: ``(3, 3) float`` rest barycentric coordinates of the slaves.
        st: warm-started ``(s, t)`` of the slaves (``msmtn``; empty otherwise), blocked by chunk (see
            ``kernels.ST_ROWS``); :attr:`warm_start` is the ``(6, m)`` view.
    """

    def __init__(self, model, kind, n_vertices, triangles, constants, bary, st):
        self.model, self.kind, self.n_vertices = model, kind, n_vertices
        self.triangles, self.constants, self.bary, self.st = triangles, constants, bary, st
        self.median_edge = 0.0  #: median rest edge length (the implicit step's trust region), set by the builder
        self.last_repaired = self.last_failed = 0
        self._buf = np.zeros(nk.BUF_ROWS * nk.CHUNK)
        self._target = (3 * np.arange(n_vertices)).astype(np.int32)

    @classmethod
    def from_spring_model(cls, sm: SpringModel) -> "NativeModel":
        """Pack ``sm`` (its constants and current warm start ``sm._st``).

        ``sm`` may be a :class:`msmtn_mj.elastic.triangle_rest.TriangleRest` of a spring model (a rest shape per
        triangle, from a pre-stress): its tables are per triangle already, so the exploded model's are packed with
        the mesh's corners.
        """
        topology = None
        if isinstance(sm, TriangleRest) and isinstance(sm.inner, SpringModel):
            topology, sm = sm.mesh, sm.inner
        if not isinstance(sm, SpringModel):
            raise ValueError(f"sm must be a msmtn_mj.elastic.forces.SpringModel, got {type(sm).__name__}")
        mesh, kind = sm.mesh, nk.KINDS[sm.model]
        m = mesh.n_triangles
        corners_of = mesh if topology is None else topology
        tri = np.ascontiguousarray(corners_of.triangles.T, dtype=np.int32)
        n_vertices = corners_of.n_vertices
        bary = np.ascontiguousarray(identification.SLAVE_BARYCENTRIC, dtype=np.float64)
        corners = mesh.vertices[mesh.triangles]
        edges = np.linalg.norm(corners[:, [1, 2, 0]] - corners, axis=2)
        if kind == nk.KIND_GREEN:
            kind = nk.KIND_GREEN_TF if sm._green.tension_field else kind
            k = np.ascontiguousarray(green_table(sm._green))
            out = cls(sm.model, kind, n_vertices, tri, k, bary, np.zeros(0))
            out.median_edge = float(np.median(edges))
            return out
        k = np.zeros((nk.ROWS[kind], m))
        k[nk.ROW_EDGE_K : nk.ROW_EDGE_K + 3] = sm.triangle_edge_k.T
        k[nk.ROW_EDGE_L : nk.ROW_EDGE_L + 3] = edges.T
        st = np.zeros(0)
        if kind != nk.KIND_EDGES:
            rest = mesh.rest_coordinates()
            r = rest[:, None, :, :] - identification.slave_rest_positions(rest)[:, :, None, :]  # (m, s, b, 2)
            lengths = np.linalg.norm(r, axis=-1)
            k[nk.ROW_KC : nk.ROW_KC + 3] = sm.slave_k.T
            k[nk.ROW_SLAVE_L : nk.ROW_SLAVE_L + 9] = lengths.reshape(m, 9).T
            k[nk.ROW_INV_SCALE : nk.ROW_INV_SCALE + 3] = 1.0 / lengths.max(axis=2).T
            if kind == nk.KIND_LINEAR:  # as SpringModel._init_linear, for every slave (skipped ones too)
                k[nk.ROW_A : nk.ROW_A + 4] = geometry.shape_gradients(rest)[:, 1:].reshape(m, 4).T
                e = r / lengths[..., None]
                w = identification._strain_vectors(r)
                mm = np.linalg.solve(np.einsum("msbi,msbj->msij", e, e), np.einsum("msbi,msbk->msik", e, w))
                k[nk.ROW_M : nk.ROW_M + 18] = mm.reshape(m, 18).T
            else:
                st = np.tile(identification.SLAVE_BARYCENTRIC[:, 1:].reshape(1, 6), (m, 1))
                st[sm._slave_tri, 2 * (np.flatnonzero(sm.slave_k.ravel()) % 3)] = sm._st[:, 0]
                st[sm._slave_tri, 2 * (np.flatnonzero(sm.slave_k.ravel()) % 3) + 1] = sm._st[:, 1]
                st = nk.block_st(st.T)
        out = cls(sm.model, kind, n_vertices, tri, np.ascontiguousarray(k), bary, st)
        out.median_edge = float(np.median(edges))
        return out

    @classmethod
    def from_hyperelastic(cls, hf) -> "NativeModel":
        """Pack a :class:`msmtn_mj.elastic.hyperelastic.HyperelasticFem` (``fem-rubber``) for ``KIND_RUBBER``.

        Raises:
            ValueError: not a ``HyperelasticFem`` (a pre-stressed rest shape is not packed), or a law without a
                native kernel (:func:`msmtn_mj.runtime.native.hyperelastic.law_row`).
        """
        if not isinstance(hf, HyperelasticFem):
            raise ValueError(f"hf must be a msmtn_mj.elastic.hyperelastic.HyperelasticFem, got {type(hf).__name__}")
        mesh, m = hf.mesh, hf.mesh.n_triangles
        k = np.zeros((nk.ROWS[nk.KIND_RUBBER], m))
        k[nk.ROW_RA : nk.ROW_RA + 4] = hf._g[:, 1:].reshape(m, 4).T
        k[nk.ROW_RAT] = hf._at
        k[nk.ROW_RLAW :] = nh.law_row(hf.law)[:, None]
        tri = np.ascontiguousarray(mesh.triangles.T, dtype=np.int32)
        bary = np.ascontiguousarray(identification.SLAVE_BARYCENTRIC, dtype=np.float64)
        out = cls("fem-rubber", nk.KIND_RUBBER, mesh.n_vertices, tri, np.ascontiguousarray(k), bary, np.zeros(0))
        corners = mesh.vertices[mesh.triangles]
        out.median_edge = float(np.median(np.linalg.norm(corners[:, [1, 2, 0]] - corners, axis=2)))
        return out

    @property
    def n_triangles(self) -> int:
        """Number of triangles ``m``."""
        return self.triangles.shape[1]

    @property
    def warm_start(self) -> np.ndarray:
        """``(6, m) float`` copy of the warm starts: ``(s, t)`` of slave ``s`` in rows ``2 s, 2 s + 1``."""
        if self.kind != nk.KIND_CLASSIC:
            return np.zeros((6, 0))
        return nk.unblock_st(self.st, self.n_triangles).copy()

    def reset(self) -> None:
        """Forget the warm start: every slave restarts from its rest barycentric coordinates."""
        na.cold_start(self.st, self.bary)

    def add_forces(
        self,
        x: np.ndarray,
        out: np.ndarray,
        *,
        steps: int = 0,
        tol: float = forces.SLAVE_NEWTON_TOL,
        max_iter: int = forces.SLAVE_NEWTON_MAX_ITER,
    ) -> float:
        """Add the internal forces at ``x`` to ``out`` and return the energy.

        Args:
            x: ``(n, 3) float`` positions.
            out: ``(n, 3) float`` C-contiguous accumulator, added to in place.
            steps: Newton steps every ``msmtn`` slave takes from its warm start before its residual is
                checked; ``0`` is the reference (``SpringModel.exact_slave_positions``).
            tol: slaves whose relative residual is above ``tol`` are iterated to ``tol``.
            max_iter: step limit of that iteration.

        Raises:
            RuntimeError: when slaves did not converge within ``max_iter`` (as the reference does, which
                accepts slaves within ``SLAVE_ACCEPT_TOL`` then; :attr:`last_failed` counts them).
        """
        x = self._check("x", x)
        out = self._check("out", out)
        _compile_kernels()
        energy, self.last_repaired, self.last_failed, worst = na.accumulate(
            x, self.triangles, self.constants, self.bary, self.st, self.kind, int(steps), float(tol), int(max_iter),
            self._target, out.reshape(-1), self._buf,
        )  # fmt: skip
        # As the reference: after max_iter steps, slaves within SLAVE_ACCEPT_TOL are accepted.
        if self.last_failed and not worst <= max(tol, forces.SLAVE_ACCEPT_TOL):
            raise RuntimeError(
                f"{self.last_failed} slaves did not converge to {tol:g} in {max_iter} steps (largest relative "
                f"residual {worst:.3g}): a triangle is collapsed or inverted beyond the model's reach"
            )
        return float(energy)

    def forces(self, x: np.ndarray, **options) -> np.ndarray:
        """``(n, 3) float`` internal forces at ``x (n, 3)``; ``options`` as for :meth:`add_forces`."""
        out = np.zeros((self.n_vertices, 3))
        self.add_forces(x, out, **options)
        return out

    def energy(self, x: np.ndarray, **options) -> float:
        """Elastic energy at ``x (n, 3)``; ``options`` as for :meth:`add_forces`."""
        return self.add_forces(x, np.zeros((self.n_vertices, 3)), **options)

    def _check(self, name, a):
        arr = np.asarray(a)
        if arr.shape != (self.n_vertices, 3):
            raise ValueError(f"{name} must have shape ({self.n_vertices}, 3), got {arr.shape}")
        if name == "out":
            if arr.dtype != np.float64 or not arr.flags.c_contiguous or not arr.flags.writeable:
                raise ValueError(f"out must be a writeable C-contiguous float64 array, got {arr.dtype}")
            return arr
        return np.ascontiguousarray(arr, dtype=np.float64)
