r"""Graded meshes chosen by the error estimate: :func:`adapt`, :func:`transfer_load`.

:func:`adapt` iterates ``solve -> estimate -> size field -> mesh`` (:mod:`msmtn_mj.advice.estimator`,
:func:`msmtn_mj.mesh.graded.graded_mesh`) :data:`ITERATIONS` times at a given triangle count: the FEM's static
solution under the representative load on the current mesh, its ZZ indicators, the size field that
equidistributes them at that count (the vertex sizes linear on the current mesh), a new mesh by Triangle that
keeps the held vertices and segments and a vertex at each point load. The load follows each mesh
(:func:`transfer_load`): the pressure field is interpolated, point loads stay on the vertex at their position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msmtn_mj.advice import error as _error
from msmtn_mj.advice import estimator as _est
from msmtn_mj.mesh import Mesh
from msmtn_mj.mesh.graded import background_size, graded_mesh, linear_field

#: Iterations of :func:`adapt` (each a solve and a new mesh).
ITERATIONS = 3
#: :func:`adapt` corrects its size field's scale (up to :data:`COUNT_TRIES` times) to land within this fraction of
#: the asked triangle count.
COUNT_RTOL = 0.15
#: Corrections of the size field's scale towards the asked count, per iteration.
COUNT_TRIES = 3


@dataclass
class Graded:
    """A graded mesh and what goes with it.

    Attributes:
        mesh: the graded :class:`~msmtn_mj.mesh.Mesh` (the membrane frame of the mesh it came from).
        fixed: ``(k,) int`` its held vertices.
        load: the representative :class:`~msmtn_mj.advice.error.Load` on it.
        estimate: the ZZ :class:`~msmtn_mj.advice.estimator.Estimate` of the FEM on it (``None`` until solved).
        u: ``(n, 3) float`` that FEM solution.
    """

    mesh: Mesh
    fixed: np.ndarray
    load: _error.Load
    estimate: _est.Estimate | None = None
    u: np.ndarray | None = None

    @property
    def triangles(self) -> int:
        """Its triangle count."""
        return self.mesh.n_triangles


def transfer_load(old: Mesh, load: _error.Load, new: Mesh, kept: np.ndarray) -> _error.Load:
    """``load`` on ``new``: its pressure field interpolated linearly, point ``v`` on new vertex ``kept[i]``.

    ``kept``: the new mesh's vertex of each point load, in the order of ``load.point``.
    """
    q = (
        linear_field(old, load.pressure_field)(new.vertices)
        if np.any(load.pressure_field)
        else np.zeros((new.n_vertices, 3))
    )
    points = {int(j): np.asarray(f, dtype=np.float64) for j, f in zip(kept, load.point.values())}
    return _error.Load(q, points, load.pressure, load.family, list(load.parts))


def regrade(g: Graded, material, h: np.ndarray, prestress=None) -> Graded:
    """The mesh of size field ``h: (m,) float`` (per triangle of ``g.mesh``) from ``g``, its load carried."""
    keep = np.array([g.mesh.vertices[v] for v in g.load.point], dtype=np.float64).reshape(-1, 3)
    size = background_size(g.mesh, _est.vertex_sizes(g.mesh, h))
    mesh, fixed, kept = graded_mesh(g.mesh, size, fixed=g.fixed, keep=keep)
    return Graded(mesh, fixed, transfer_load(g.mesh, g.load, mesh, kept))


def solve(g: Graded, material, prestress=None) -> Graded:
    """Fill ``g.u`` (the FEM static solution) and ``g.estimate``."""
    g.u = _error.static_displacements(g.mesh, material, g.fixed, g.load, _error.truth_model(material), prestress)
    g.estimate = _est.estimate(g.mesh, material, g.u)
    return g


def _at_count(g: Graded, material, h: np.ndarray, count: int, prestress=None) -> Graded:
    """The mesh of ``s h`` from ``g``, the scale ``s`` found by secant steps on ``log N(log s)`` (towards ``count``).

    The count is not ``N(1) / s^2``: Triangle's areas fall below their bounds, and the held rim keeps its vertices.
    """
    scale, new = 1.0, regrade(g, material, h, prestress)
    slope = -2.0  # d log N / d log s of a size field with no floor
    best = new
    for _ in range(COUNT_TRIES):
        if abs(new.triangles - count) <= COUNT_RTOL * count:
            return new
        step = np.log(count / new.triangles) / slope
        trial_scale = scale * np.exp(np.clip(step, -1.5, 1.5))
        trial = regrade(g, material, h * trial_scale, prestress)
        moved = np.log(trial.triangles / new.triangles)
        if abs(np.log(trial_scale / scale)) > 1e-9 and moved < 0:
            slope = moved / np.log(trial_scale / scale)
        scale, new = trial_scale, trial
        if abs(new.triangles - count) < abs(best.triangles - count):
            best = new
    return best


def adapt(mesh: Mesh, material, fixed, load: _error.Load, count: int, *, iterations: int = ITERATIONS,
          prestress=None, start: Graded | None = None, min_size: float = 0.0) -> Graded:  # fmt: skip
    """A mesh of about ``count`` triangles graded by the ZZ estimate under ``load`` (module docstring).

    Args:
        mesh: the membrane's flat mesh (the domain and the first solve).
        material: its material.
        fixed: ``(k,) int`` held vertices.
        load: the representative load on ``mesh``.
        count: triangles asked for (> 0).
        iterations: solve-estimate-remesh passes (>= 1).
        prestress: as :func:`~msmtn_mj.statics.solve_static`'s.
        start: an already solved :class:`Graded` to start from instead of ``mesh``.
        min_size: the smallest edge the size field asks for (:func:`~msmtn_mj.advice.estimator.size_field`).

    Returns:
        the last :class:`Graded`, solved.
    """
    if not (int(count) == count and count > 0):
        raise ValueError(f"count must be a positive whole number of triangles, got {count!r}")
    if not (int(iterations) == iterations and iterations >= 1):
        raise ValueError(f"iterations must be a whole number >= 1, got {iterations!r}")
    g = start or solve(Graded(mesh, np.asarray(fixed, dtype=np.int64), load), material, prestress)
    for _ in range(int(iterations)):
        h = _est.size_field(g.mesh, g.estimate, count=int(count), min_size=min_size)
        g = solve(_at_count(g, material, h, int(count), prestress), material, prestress)
    return g
