r"""The graded meshes of ``bench --truth``'s ``point-square`` case (issue 24): the ZZ-graded rows of its front.

Each level is the paper's square (clamped rim, ``F = 0.1`` down at the centre) on a mesh graded by
:func:`msmtn_mj.advice.grading.adapt` from the 10 x 10 grid at a triangle count of :data:`GRADED_COUNTS`
(``--quick``: :data:`QUICK_GRADED_COUNTS`): the ZZ estimate of the FEM under the point load, equidistributed,
:data:`~msmtn_mj.advice.grading.ITERATIONS` times. Their records carry ``mesh = "graded"`` (the grids':
``"uniform"``), so the Pareto front shows both. :data:`FLOORED` levels grade with a smallest edge (their case
name says ``floor``), for the explicit steps.
"""

from __future__ import annotations

import numpy as np

from msmtn_mj.advice import error as _error
from msmtn_mj.advice import grading as _grading
from msmtn_mj.bench import cases as bc
from msmtn_mj.mesh import Mesh

#: Triangle counts asked of the graded levels (Triangle lands within about 15 % of each).
GRADED_COUNTS, QUICK_GRADED_COUNTS = (200, 400, 800, 1600, 3200), (200, 400, 800)
#: Graded levels with a smallest edge, ``(count, min_size)``: an explicit step's limit falls with the smallest
#: triangle, so a floor near the load trades a little accuracy for a longer stable timestep.
FLOORED, QUICK_FLOORED = ((700, 0.015), (1600, 0.008)), ((700, 0.015),)
#: Cells per side of the grid the grading starts from (the paper's square).
START_CELLS = 10


def graded_square_case(count: int, force: float, min_size: float = 0.0) -> tuple[bc.Case, np.ndarray]:
    """``(case, (n, 3) float nodal loads)``: the point-loaded square graded to about ``count`` triangles.

    ``min_size``: the smallest edge the size field asks for (0: none).
    """
    mesh = Mesh.grid(1.0, 1.0, START_CELLS, START_CELLS)
    centre = mesh.vertex_nearest((0.0, 0.0))
    load = _error.Load(np.zeros((mesh.n_vertices, 3)), {centre: np.array([0.0, 0.0, -force])}, 0.0, "point", [])
    g = _grading.adapt(mesh, bc.MATERIAL, mesh.boundary_vertices(), load, count, min_size=min_size)
    ((vertex, f),) = g.load.point.items()
    loads = np.zeros((g.mesh.n_vertices, 3))
    loads[vertex] = f
    floor = f"-floor{min_size:g}" if min_size else ""
    case = bc.Case(f"square-graded{floor}-{g.triangles}", g.mesh, g.fixed, 0.0, int(vertex))
    return case, loads


def kind(min_size: float) -> str:
    """The records' ``mesh`` of a graded level: ``graded``, or ``graded, min edge H`` with a floor."""
    return f"graded, min edge {min_size:g}" if min_size else "graded"


def graded_square_cases(quick: bool, force: float) -> list[tuple[bc.Case, np.ndarray, str]]:
    """The graded levels' cases, loads and :func:`kind` of a run (``quick``: fewer, coarser)."""
    counts = [(n, 0.0) for n in (QUICK_GRADED_COUNTS if quick else GRADED_COUNTS)]
    return [(*graded_square_case(n, force, h), kind(h)) for n, h in counts + list(QUICK_FLOORED if quick else FLOORED)]
