r"""The cases of ``msmtn-mj bench --truth`` (:mod:`msmtn_mj.app.bench_truth`): meshes, loads, quantity, truth.

A :class:`TruthCase` is a family of meshes of one problem (:meth:`TruthCase.levels`, coarsest first), the
quantity read from a displacement field (:attr:`TruthCase.measure`) and its reference (:attr:`TruthCase.truth`).
:data:`CASES` holds the static cases:

* ``hencky-disk``: the clamped disk of :mod:`~msmtn_mj.app.bench_cases` (radius 0.5, the paper's material) under
  the uniform vertical load 0.2 Pa, centre deflection against Hencky's series
  (:func:`msmtn_mj.truth.hencky_deflection`);
* ``point-square``: the paper's clamped unit square under ``F = 0.1`` at its centre, centre deflection. The point
  load is singular (no closed form, the FEM converges at order below 1): the truth is the Richardson
  extrapolation (:func:`msmtn_mj.truth.richardson`) of the StVK FEM on meshes of :data:`SQUARE_TRUTH_CELLS`,
  its observed order and error estimate in ``truth_source``.

A new case is one function returning a :class:`TruthCase` (meshes, loads as gravity and nodal dead loads, the
quantity, the truth) appended to :data:`CASES`; a dynamic one (e.g. a frequency) passes its own
:attr:`TruthCase.run` measuring the quantity from a MuJoCo run instead of the damped steady state.
Not yet here (they need the pre-stress input of issue 12): the pre-tensioned drum under a patch load
(:func:`msmtn_mj.truth.tensioned_disk_deflection`) and the drum's fundamental frequency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from msmtn_mj import truth as tr
from msmtn_mj.app import bench_cases as bc
from msmtn_mj.elastic.fem import StVKFem
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.spec import lumped_masses
from msmtn_mj.statics import solve_static

#: Squares of the point-load truth sequence (cells per side, ratio 2): Richardson on the StVK FEM.
SQUARE_TRUTH_CELLS, QUICK_SQUARE_TRUTH_CELLS = (10, 20, 40, 80, 160), (10, 20, 40, 80)
#: Point load of the paper's square (section 4.2), N.
SQUARE_FORCE = 0.1


@dataclass(frozen=True)
class Truth:
    """A reference value and where it comes from.

    Attributes:
        value: the reference.
        source: one line: the closed form, or the extrapolated sequence with its order and error.
        order: observed order of a Richardson sequence (``None`` for a closed form).
        error: its error estimate (absolute; ``None`` for a closed form).
    """

    value: float
    source: str
    order: float | None = None
    error: float | None = None


@dataclass(frozen=True, eq=False)
class Level:
    """One mesh of a case: the bench case (mesh, held vertices, gravity load) plus nodal dead loads.

    Attributes:
        case: :class:`~msmtn_mj.app.bench_cases.Case` (its ``gravity`` is the mass-proportional load).
        point_loads: ``(n, 3) float`` further dead loads (MuJoCo: ``qfrc_applied`` on the slide joints).
    """

    case: bc.Case
    point_loads: np.ndarray

    def loads(self) -> np.ndarray:
        """``(n, 3) float`` all nodal loads: gravity on the lumped masses plus :attr:`point_loads`."""
        return self.case.loads() + self.point_loads


@dataclass(frozen=True, eq=False)
class TruthCase:
    """A problem on refining meshes with a reference answer (module docstring).

    Attributes:
        name: the case's name in the records.
        quantity: what ``value`` is, in words.
        meshes: ``quick -> list[Level]``, coarsest first.
        measure: ``(level, u) -> float``, ``u: (n, 3) float`` displacements.
        truth: ``quick -> Truth``.
        run: ``None`` (the damped steady state, :func:`settle`), or a dynamic case's own
            ``(scene, level, dt, settings) -> bench_truth.Run``.
        damping: mass-proportional damping, 1/s (``None``: twice the lowest frequency of the loaded FEM).
    """

    name: str
    quantity: str
    meshes: Callable[[bool], list]
    measure: Callable[[Level, np.ndarray], float]
    truth: Callable[[bool], Truth]
    run: Callable | None = None
    damping: float | None = None

    def levels(self, quick: bool = False) -> list[Level]:
        """The meshes of a run (``quick``: fewer, coarser)."""
        return self.meshes(quick)


def centre_deflection(level: Level, u: np.ndarray) -> float:
    """Downward deflection ``-u_z`` of the case's centre vertex (the load points along ``-z``)."""
    return float(-u[level.case.centre, 2])


# ---------------------------------------------------------------------------------------------- cases


#: Rings of the Hencky disk (``Mesh.disk(0.5, 0.5 / K)``: 6 K^2 triangles, 54 to 19,494).
DISK_RINGS, QUICK_DISK_RINGS = (3, 5, 10, 20, 40, 57), (3, 5, 10, 20)


def _disk_level(rings: int) -> Level:
    mesh = Mesh.disk(bc.DISK_RADIUS, bc.DISK_RADIUS / rings)
    case = bc.Case(f"disk-{mesh.n_triangles}", mesh, mesh.boundary_vertices(),
                   bc.DISK_PRESSURE / bc.MATERIAL.areal_density, 0)  # fmt: skip
    return Level(case, np.zeros((mesh.n_vertices, 3)))


def _hencky_truth(quick: bool) -> Truth:
    m = bc.MATERIAL
    kw = dict(radius=bc.DISK_RADIUS, thickness=m.thickness, young=m.young, poisson=m.poisson)
    w = tr.hencky_deflection(0.0, **kw, load=bc.DISK_PRESSURE)
    ratio = bc.DISK_PRESSURE * bc.DISK_RADIUS / (m.young * m.thickness)
    return Truth(w, f"closed form: Hencky's series (Foppl membrane), q a / E t = {ratio:.3g}, nu = {m.poisson:g}; "
                    "Foppl's moderate rotations vs full Green strain: O(strain) ~ 3e-5 here")  # fmt: skip


def hencky_disk() -> TruthCase:
    """The clamped disk under a uniform vertical load against Hencky's closed form."""
    return TruthCase("hencky-disk", "centre deflection", lambda quick: [_disk_level(k) for k in
                     (QUICK_DISK_RINGS if quick else DISK_RINGS)], centre_deflection, _hencky_truth)  # fmt: skip


#: Cells per side of the point-loaded square (even: a vertex at the centre; 72 to 20,000 triangles).
SQUARE_CELLS, QUICK_SQUARE_CELLS = (6, 12, 24, 48, 100), (6, 12, 24, 48)


def square_level(cells: int) -> Level:
    """The paper's unit square of ``cells`` x ``cells`` cells, edges held, :data:`SQUARE_FORCE` down at the centre."""
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    centre = mesh.vertex_nearest((0.0, 0.0))
    loads = np.zeros((mesh.n_vertices, 3))
    loads[centre, 2] = -SQUARE_FORCE
    return Level(bc.Case(f"square-{mesh.n_triangles}", mesh, mesh.boundary_vertices(), 0.0, centre), loads)


def fem_value(level: Level, measure=centre_deflection) -> float:
    """The quantity of the StVK FEM static solution on ``level``'s mesh."""
    return measure(level, static_solution(level, "fem"))


def square_truth(cells=SQUARE_TRUTH_CELLS) -> Truth:
    """Richardson extrapolation of the FEM centre deflection of the point-loaded square on ``cells`` (ratio 2)."""
    cells = tuple(cells)
    values = [fem_value(square_level(n)) for n in cells]
    r = tr.richardson(values, ratio=cells[1] / cells[0])
    src = (f"Richardson extrapolation of the StVK FEM on {', '.join(map(str, cells))} cells: "
           f"observed order {r['order']:.3f}, extrapolation error {r['error']:.2e} "
           f"({r['error'] / abs(r['value']):.1e} relative)")  # fmt: skip
    return Truth(r["value"], src, r["order"], r["error"])


def point_square() -> TruthCase:
    """The point-loaded square against the Richardson-extrapolated FEM sequence."""
    return TruthCase("point-square", "centre deflection", lambda quick: [square_level(n) for n in
                     (QUICK_SQUARE_CELLS if quick else SQUARE_CELLS)], centre_deflection,
                     lambda quick: square_truth(QUICK_SQUARE_TRUTH_CELLS if quick else SQUARE_TRUTH_CELLS))  # fmt: skip


#: The cases of a run, by name.
CASES: dict[str, Callable[[], TruthCase]] = {"hencky-disk": hencky_disk, "point-square": point_square}


# ---------------------------------------------------------------------------------------------- solves

_STATIC: dict = {}  # (id(level), model) -> displacements; levels are rebuilt per run


def static_solution(level: Level, model: str) -> np.ndarray:
    """``(n, 3) float`` static displacements of ``model`` on ``level`` (cached per level object)."""
    key = (id(level), model)
    if key not in _STATIC:
        c = level.case
        _STATIC[key] = (level, solve_static(c.mesh, bc.MATERIAL, fixed=c.fixed, loads=level.loads(), model=model))
    return _STATIC[key][1]


def clear_static() -> None:
    """Forget the cached static solutions (:func:`static_solution`)."""
    _STATIC.clear()


def lowest_omega(level: Level) -> float:
    """Lowest natural frequency (rad/s) of the StVK FEM tangent at its static solution, lumped masses."""
    c = level.case
    x = c.mesh.vertices + static_solution(level, "fem")
    free = np.setdiff1d(np.arange(c.mesh.n_vertices), c.fixed)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    scale = sp.diags(1.0 / np.sqrt(np.repeat(lumped_masses(c.mesh, bc.MATERIAL), 3)[dofs]))
    k = StVKFem(c.mesh, bc.MATERIAL).tangent(x).tocsr()[dofs][:, dofs]
    w2 = spla.eigsh((scale @ k @ scale).tocsc(), k=1, sigma=0.0, which="LM", return_eigenvectors=False)
    return math.sqrt(max(float(w2[0]), 0.0))
