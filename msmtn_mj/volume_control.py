r"""Static inflation under volume control: the enclosed volume prescribed, the pressure its Lagrange multiplier.

A pressure-controlled solve (:func:`msmtn_mj.statics.solve_static`) cannot pass the pressure maximum of a rubber
balloon or bubble: past it there is no equilibrium at a higher pressure. Prescribing the enclosed volume instead
passes it without a singular point. :func:`solve_volume` finds stationary points of the Lagrangian

.. math:: L(x, p) = E(x) - p\,\big(V(x) - V^*\big),\qquad V(x) = \tfrac16 \sum_e x_i \cdot (x_j \times x_k),

the volume swept from the origin (the enclosed volume of a closed mesh, or of a membrane whose held boundary lies
in a plane through the origin with the base of the cavity), by Newton on the bordered system

.. math:: \begin{pmatrix} K - p\,H & -g \\ -g^T & 0 \end{pmatrix}
    \begin{pmatrix} \Delta x \\ \Delta p \end{pmatrix} = \begin{pmatrix} f + p\,g \\ V - V^* \end{pmatrix},

``f`` the model's forces, ``K`` its tangent, ``g = dV/dx`` and ``H`` the Hessian of ``V``. ``p g`` is the follower
pressure's nodal force (:func:`msmtn_mj.loads.pressure_forces`) wherever the vertex's fan of triangles is closed
or its boundary held. The volumes are stepped in the order given, each solve starting from the last (a secant
predictor from the two before); an increment whose Newton iterations fail is halved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from msmtn_mj import validation
from msmtn_mj.elastic.fem import TriangleAssembler
from msmtn_mj.mesh import Mesh
from msmtn_mj.statics import ConvergenceError, _resolve_model

__all__ = ["VolumePath", "enclosed_volume", "solve_volume", "volume_gradient"]

#: Newton has converged when the force residual is below this share of the pressure force ``|p g|`` (or of the
#: model's forces' scale) and the volume within this share of ``V*``.
RTOL = 1e-10
#: Largest Newton step of a coordinate, relative to the median rest edge (a trust region against overshoot).
MAX_MOVE = 2.0
#: Smallest volume increment, relative to the first one, before the solve gives up.
MIN_SHARE = 1.0 / 64.0


def enclosed_volume(x: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume ``sum x_i . (x_j x x_k) / 6`` swept from the origin by ``triangles (m, 3)`` at ``x (n, 3)``."""
    p = np.asarray(x, dtype=np.float64)[triangles]
    return float(np.einsum("mi,mi->", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0)


def volume_gradient(x: np.ndarray, triangles: np.ndarray, assembler: TriangleAssembler | None = None) -> np.ndarray:
    """``(n, 3) float`` gradient of :func:`enclosed_volume`: corner ``a`` of a triangle gets ``x_b x x_c / 6``."""
    p = np.asarray(x, dtype=np.float64)[triangles]
    ge = np.cross(np.roll(p, -1, axis=1), np.roll(p, -2, axis=1)) / 6.0  # (m, 3 corners, 3)
    assembler = assembler or TriangleAssembler(triangles, len(x))
    return assembler.vector(ge)


def _volume_hessian(x: np.ndarray, triangles: np.ndarray, assembler: TriangleAssembler) -> sp.csr_matrix:
    """``(3n, 3n)`` Hessian of :func:`enclosed_volume`.

    Corner blocks of a triangle: ``(a, a+1)`` is ``-[x_{a+2}]_x / 6``, ``(a, a+2)`` is ``[x_{a+1}]_x / 6``.
    """
    p = np.asarray(x, dtype=np.float64)[triangles]
    m = len(p)
    skew = np.zeros((m, 3, 3, 3))  # [x_c]_x of every corner c
    skew[..., 0, 1], skew[..., 0, 2] = -p[..., 2], p[..., 1]
    skew[..., 1, 0], skew[..., 1, 2] = p[..., 2], -p[..., 0]
    skew[..., 2, 0], skew[..., 2, 1] = -p[..., 1], p[..., 0]
    ke = np.zeros((m, 3, 3, 3, 3))  # (m, a, i, b, j)
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        ke[:, a, :, b, :] = -skew[:, c] / 6.0
        ke[:, a, :, c, :] = skew[:, b] / 6.0
    return assembler.matrix(ke.reshape(m, 9, 9))


@dataclass
class VolumePath:
    """The equilibria of :func:`solve_volume`, one per prescribed volume.

    Attributes:
        volumes: ``(k,) float`` the prescribed volumes.
        pressures: ``(k,) float`` the pressure at each (the Lagrange multiplier).
        positions: ``(k, n, 3) float`` the equilibrium positions.
        iterations: ``(k,) int`` Newton iterations spent reaching each.
    """

    volumes: np.ndarray
    pressures: np.ndarray
    positions: np.ndarray
    iterations: np.ndarray


def solve_volume(mesh, material, volumes, *, fixed, held_dofs=None, model="fem-rubber", x0=None,
                 pressure0: float = 0.0, max_iter: int = 30) -> VolumePath:  # fmt: skip
    """Equilibria of a membrane at prescribed enclosed volumes (through and past a pressure maximum).

    Args:
        mesh: the rest mesh (:class:`msmtn_mj.mesh.Mesh`), closed or with its ``fixed`` boundary in a plane through
            the origin (:func:`enclosed_volume` is then the volume between the membrane and that plane).
        material: a :class:`msmtn_mj.material.Material` (``Material.rubber`` for ``fem-rubber``).
        volumes: ``(k,) float`` prescribed volumes, in the order to step through them.
        fixed: ``(j,) int`` vertices held at their positions in ``x0``.
        held_dofs: ``(l,) int`` further single coordinates held, as indices ``3 v + c``: a closed mesh has six rigid
            motions to stop, statically determinately (all three coordinates of one vertex, two of a second, one of
            a third), so that the holds carry no force.
        model: a model name of :data:`msmtn_mj.statics.MODELS` or a model object.
        x0: ``(n, 3) float`` start (default: the rest positions); a flat membrane has no stiffness across its plane,
            so start a flat one from a slightly inflated shape.
        pressure0: the pressure guess at ``x0``.
        max_iter: Newton iterations per volume before the increment is halved.

    Returns:
        a :class:`VolumePath`.

    Raises:
        ValueError: invalid input (the message names the argument).
        ConvergenceError: when an increment falls below :data:`MIN_SHARE` of the first without converging.
    """
    validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
    n = mesh.n_vertices
    volumes = np.atleast_1d(np.asarray(volumes, dtype=np.float64))
    if volumes.ndim != 1 or volumes.size == 0 or not np.all(np.isfinite(volumes)):
        raise ValueError(f"volumes must be a non-empty (k,) array of finite numbers, got {volumes!r}")
    fixed = validation.vertex_indices("fixed", fixed, n)
    x = np.asarray(mesh.vertices if x0 is None else x0, dtype=np.float64)
    x = validation.finite_array("x0", np.column_stack([x, np.zeros(n)]) if x.shape == (n, 2) else x, (n, 3)).copy()
    elastic = _resolve_model(model, mesh, material)
    tri = mesh.triangles
    assembler = TriangleAssembler(tri, n)
    is_free = np.ones((n, 3), dtype=bool)
    is_free[fixed] = False
    if held_dofs is not None:
        held = np.atleast_1d(np.asarray(held_dofs))
        if held.ndim != 1 or held.dtype.kind not in "iu" or np.any((held < 0) | (held >= 3 * n)):
            raise ValueError(f"held_dofs must be (l,) integers in [0, {3 * n}), got {held_dofs!r}")
        is_free.ravel()[held] = False
    free = np.flatnonzero(is_free.ravel())
    edges = np.linalg.norm(mesh.vertices[tri] - mesh.vertices[np.roll(tri, 1, axis=1)], axis=2)
    move = MAX_MOVE * float(np.median(edges))

    def newton(xs, p, target):
        for it in range(1, max_iter + 1):
            g = volume_gradient(xs, tri, assembler).ravel()[free]
            f = elastic.forces(xs).ravel()[free]
            r = np.concatenate([f + p * g, [enclosed_volume(xs, tri) - target]])
            scale = max(np.linalg.norm(p * g), np.linalg.norm(f), np.finfo(float).tiny)
            if np.linalg.norm(r[:-1]) <= RTOL * scale and abs(r[-1]) <= RTOL * max(abs(target), 1e-300):
                return xs, p, it - 1
            k = sp.csr_matrix(elastic.tangent(xs) - p * _volume_hessian(xs, tri, assembler))[free][:, free]
            with np.errstate(all="ignore"):  # bordered solve by the Schur complement of K - p H (one factor)
                try:
                    lu = spla.splu(sp.csc_matrix(k))
                except RuntimeError:  # singular
                    return None
                kr, kg = lu.solve(r[:-1]), lu.solve(g)
                dp = -(r[-1] + g @ kr) / (g @ kg)  # from -g^T dx = V - V* with dx = K^-1 (r_f + g dp)
                step = np.concatenate([kr + dp * kg, [dp]])
            if not np.all(np.isfinite(step)):
                return None
            dx = step[:-1]
            big = np.abs(dx).max(initial=0.0)
            share = min(1.0, move / big) if big > 0 else 1.0
            xs = xs.copy()
            xs.ravel()[free] += share * dx
            p += share * step[-1]
            if not np.isfinite(elastic.energy(xs)):
                return None
        return None

    out_x, out_p, out_it = [], [], []
    prev = None  # (volume, x, p) of the solution before the current one, for the secant predictor
    vol, p = enclosed_volume(x, tri), float(pressure0)
    for target in volumes:
        start_vol = vol
        first = target - start_vol
        done, share, spent = 0.0, 1.0, 0
        while done < 1.0:
            t = min(1.0, done + share)
            v_t = start_vol + t * first
            guess_x, guess_p = x, p
            if prev is not None and prev[0] != vol:  # secant predictor in the volume
                w = (v_t - vol) / (vol - prev[0])
                guess_x, guess_p = x + w * (x - prev[1]), p + w * (p - prev[2])
            res = newton(guess_x, guess_p, v_t)
            if res is None and guess_x is not x:
                res = newton(x, p, v_t)
            if res is None:
                share *= 0.5
                if share < MIN_SHARE:
                    raise ConvergenceError(
                        f"solve_volume: no equilibrium found at volume {v_t:.6g} (from {vol:.6g}, increment "
                        f"{share * first:.3g}); the membrane may be collapsing or outside its law",
                        t, float("nan"), None,
                    )  # fmt: skip
                continue
            prev = (vol, x, p)
            x, p, its = res
            vol, done, spent = v_t, t, spent + its
            share = min(1.0, 2.0 * share)
        out_x.append(x.copy())
        out_p.append(p)
        out_it.append(spent)
    return VolumePath(volumes.copy(), np.array(out_p), np.array(out_x), np.array(out_it))
