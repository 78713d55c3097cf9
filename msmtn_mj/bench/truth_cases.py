r"""The cases of ``msmtn-mj bench --truth`` (:mod:`msmtn_mj.bench.truth`): meshes, loads, quantity, truth.

A :class:`TruthCase` is a family of meshes of one problem (:meth:`TruthCase.levels`, coarsest first), the
quantity read from a displacement field (:attr:`TruthCase.measure`) and its reference (:attr:`TruthCase.truth`).
:data:`CASES` holds the static cases:

* ``hencky-disk``: the clamped disk of :mod:`~msmtn_mj.bench.cases` (radius 0.5, the paper's material) under
  the uniform vertical load 0.2 Pa, centre deflection against Hencky's series
  (:func:`msmtn_mj.truth.hencky_deflection`);
* ``point-square``: the paper's clamped unit square under ``F = 0.1`` at its centre, centre deflection, on uniform
  grids and on meshes graded by the ZZ estimate (:mod:`~msmtn_mj.bench.truth_graded`). The point
  load is singular (no closed form, the FEM converges at order below 1): the truth is the Richardson
  extrapolation (:func:`msmtn_mj.truth.richardson`) of the StVK FEM on meshes of :data:`SQUARE_TRUTH_CELLS`,
  its observed order and error estimate in ``truth_source``.

* ``drum-patch``: the same disk pre-tensioned to :data:`DRUM_PRESTRESS` (isotropic, through the ``prestress``
  input of every model: the mesh is the tensioned state) under :data:`DRUM_PATCH_LOAD` on the central patch of
  radius :data:`DRUM_PATCH_RADIUS` (a contact-like tactile load; consistent nodal loads, exact where the patch
  edge cuts a triangle: :mod:`msmtn_mj.bench.truth_patch`), centre deflection against the small-deflection
  closed form (:func:`msmtn_mj.truth.tensioned_disk_deflection`). The load is small enough that the linear
  theory holds: the nonlinearity, measured from the FEM at ten times the load, is stated in ``truth_source``;
* ``drum-frequency``: the same pre-tensioned drum unloaded, its fundamental frequency measured from a MuJoCo run
  (:func:`~msmtn_mj.bench.truth_ring.ring_down`: released from the fundamental mode shape, undamped, zero
  crossings of the centre over :data:`~msmtn_mj.bench.truth_ring.RING_PERIODS` periods) against
  :func:`msmtn_mj.truth.disk_frequency`; its ``fem`` record is the lowest eigenfrequency of the same-mesh StVK
  FEM tangent with lumped masses (:func:`fem_frequency`);
* ``rubber-disk-nh``, ``rubber-disk-mr`` (:func:`rubber_disk`, :mod:`~msmtn_mj.bench.truth_rubber`): the disk
  made of neo-Hookean or Mooney-Rivlin rubber inflated by a follower pressure to pole stretch 1.5, pole height
  against the axisymmetric shooting solution (:mod:`msmtn_mj.rubber.axisymmetric`); variants ``fem-rubber``
  (explicit, native backward Euler) and the StVK ``msmtn``; the static record is ``fem-rubber``'s.

A new case is one function returning a :class:`TruthCase` (meshes, loads as gravity and nodal dead loads, the
quantity, the truth, its family and length scale) appended to :data:`CASES`; a dynamic one (e.g. a frequency)
passes its own :attr:`TruthCase.run` measuring the quantity from a MuJoCo run instead of the damped steady state,
and its :attr:`TruthCase.same_mesh` value of the FEM.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from msmtn_mj import truth as tr
from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import truth_rubber as btr
from msmtn_mj.bench.truth_graded import graded_square_cases
from msmtn_mj.bench.truth_patch import patch_loads
from msmtn_mj.bench.truth_ring import RING_AMPLITUDE, RING_PERIODS, ring_down
from msmtn_mj.loads import pressure_element_tangent
from msmtn_mj.mesh import Mesh
from msmtn_mj.mesh.assembly import TriangleAssembler
from msmtn_mj.prestress import Prestress, build_model
from msmtn_mj.rubber import axisymmetric as ax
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
        case: :class:`~msmtn_mj.bench.cases.Case` (its ``gravity`` is the mass-proportional load, its
            ``prestress`` the pre-tension of every model, its ``pressure`` a follower pressure).
        point_loads: ``(n, 3) float`` further dead loads (MuJoCo: ``qfrc_applied`` on the slide joints).
        static: ``(case, model) -> (n, 3) float`` the level's own static solve (``None``:
            :func:`~msmtn_mj.statics.solve_static` from flat).
        kind: ``"uniform"`` or ``"graded"`` (:mod:`~msmtn_mj.bench.truth_graded`; ``"graded, min edge H"``
            with a floor), the records' ``mesh``.
    """

    case: bc.Case
    point_loads: np.ndarray
    static: Callable | None = None
    kind: str = "uniform"

    @property
    def prestress(self):
        """The pre-tension of the mesh (the case's; ``None``: none)."""
        return self.case.prestress

    @property
    def mean_edge(self) -> float:
        """Mean edge length of the mesh."""
        v, e = self.case.mesh.vertices, self.case.mesh.edges()
        return float(np.mean(np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)))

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
            ``(scene, level, dt, settings) -> bench_truth_ring.Run``.
        damping: mass-proportional damping, 1/s (``None``: twice the lowest frequency of the loaded FEM).
        family: the error model's family in the records: ``"smooth"``, ``"point"``, ``"patch"``, ``"dynamic"``.
        length: the case's length scale (disk radius, square side): records carry mean edge / ``length``.
        patch_radius: radius of a patch load (records then carry mean edge / ``patch_radius`` too), else ``None``.
        prestress: the pre-tension its levels carry (Pa, isotropic), for the records; ``None``: none.
        same_mesh: ``level -> float``, the same-mesh FEM value (``None``: :attr:`measure` of the FEM static
            solution).
        fem_note: note of the ``fem`` records (``None``: the static solve's).
        fem_model: the same-mesh reference model of the static record (``"fem"``: the StVK CST; the rubber cases:
            ``"fem-rubber"``).
        variants: the variants the case runs (``None``: :data:`msmtn_mj.bench.truth.VARIANTS`).
    """

    name: str
    quantity: str
    meshes: Callable[[bool], list]
    measure: Callable[[Level, np.ndarray], float]
    truth: Callable[[bool], Truth]
    run: Callable | None = None
    damping: float | None = None
    family: str = "smooth"
    length: float = 1.0
    patch_radius: float | None = None
    prestress: float | None = None
    same_mesh: Callable[[Level], float] | None = None
    fem_note: str | None = None
    fem_model: str = "fem"
    variants: tuple | None = None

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
                     (QUICK_DISK_RINGS if quick else DISK_RINGS)], centre_deflection, _hencky_truth,
                     family="smooth", length=bc.DISK_RADIUS)  # fmt: skip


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


def graded_square_levels(quick: bool) -> list[Level]:
    """The point-loaded square on meshes graded by the ZZ estimate (:mod:`~msmtn_mj.bench.truth_graded`)."""
    return [Level(case, loads, kind=kind) for case, loads, kind in graded_square_cases(quick, SQUARE_FORCE)]


def point_square() -> TruthCase:
    """The point-loaded square against the Richardson-extrapolated FEM sequence."""
    return TruthCase("point-square", "centre deflection", lambda quick: [square_level(n) for n in
                     (QUICK_SQUARE_CELLS if quick else SQUARE_CELLS)] + graded_square_levels(quick),
                     centre_deflection,
                     lambda quick: square_truth(QUICK_SQUARE_TRUTH_CELLS if quick else SQUARE_TRUTH_CELLS),
                     family="point", length=1.0)  # fmt: skip


#: The drum: the bench disk pre-tensioned isotropically to this Cauchy stress, Pa (tension ``T = sigma t``
#: = 0.8 N/m, a pre-strain of 0.6 %, wave speed ``sqrt(T / rho t)`` = 8.9 m/s).
DRUM_PRESTRESS = 800.0
#: Radius of the loaded central patch (a quarter of the drum's) and its load, Pa: centre deflection 9.2e-5
#: (w / R = 1.8e-4), so the load's own stretching ``E t (w / R)^2 / T`` is about 3e-6 of the tension.
DRUM_PATCH_RADIUS, DRUM_PATCH_LOAD = bc.DISK_RADIUS / 4, 0.005
#: Rings of the drum meshes (those of the Hencky disk: 54 to 19,494 triangles).
DRUM_RINGS, QUICK_DRUM_RINGS = DISK_RINGS, QUICK_DISK_RINGS
#: Rings of the mesh on which ``drum-patch``'s truth measures the nonlinearity (600 triangles), and the load factor.
NONLINEARITY_RINGS, NONLINEARITY_FACTOR = 10, 10.0


def drum_level(rings: int, *, load: float = DRUM_PATCH_LOAD) -> Level:
    """The pre-tensioned drum on ``Mesh.disk(R, R / rings)``, rim held, ``load`` (Pa) on the central patch."""
    mesh = Mesh.disk(bc.DISK_RADIUS, bc.DISK_RADIUS / rings)
    loads = np.zeros((mesh.n_vertices, 3))
    if load:
        loads[:, 2] = -patch_loads(mesh, DRUM_PATCH_RADIUS, load)
    case = bc.Case(f"drum-{mesh.n_triangles}", mesh, mesh.boundary_vertices(), 0.0, 0, DRUM_PRESTRESS)
    return Level(case, loads)


def drum_tension() -> float:
    """The drum's tension ``T = sigma t``, N/m."""
    return DRUM_PRESTRESS * bc.MATERIAL.thickness


def patch_nonlinearity(rings: int = NONLINEARITY_RINGS, factor: float = NONLINEARITY_FACTOR) -> float:
    r"""The nonlinearity at the patch load: ``c`` in :math:`w(\lambda p) = \lambda w_1 (1 - c \lambda^2)`.

    From the StVK FEM's centre deflection at the load and at ``factor`` times it:
    :math:`c = (w(p) - w(\lambda p) / \lambda) / ((\lambda^2 - 1)\, w(p))` (the stiffening of a membrane is odd
    in the load: its first term is cubic).
    """
    w1 = fem_value(drum_level(rings))
    wk = fem_value(drum_level(rings, load=factor * DRUM_PATCH_LOAD)) / factor
    return (w1 - wk) / ((factor**2 - 1.0) * w1)


def _patch_truth(quick: bool) -> Truth:
    w = tr.tensioned_disk_deflection(0.0, radius=bc.DISK_RADIUS, tension=drum_tension(), load=DRUM_PATCH_LOAD,
                                     patch_radius=DRUM_PATCH_RADIUS)  # fmt: skip
    c = patch_nonlinearity()
    return Truth(w, f"closed form: small-deflection pre-tensioned disk (Poisson equation), T = {drum_tension():g} N/m, "
                    f"patch a = R / {bc.DISK_RADIUS / DRUM_PATCH_RADIUS:g}, p = {DRUM_PATCH_LOAD:g} Pa; nonlinearity "
                    f"{c:.1e} (StVK FEM at {NONLINEARITY_FACTOR:g} p, 600 triangles)")  # fmt: skip


def drum_patch() -> TruthCase:
    """The pre-tensioned drum under a central patch load against the small-deflection closed form."""
    return TruthCase("drum-patch", "centre deflection", lambda quick: [drum_level(k) for k in
                     (QUICK_DRUM_RINGS if quick else DRUM_RINGS)], centre_deflection, _patch_truth, family="patch",
                     length=bc.DISK_RADIUS, patch_radius=DRUM_PATCH_RADIUS, prestress=DRUM_PRESTRESS)  # fmt: skip


def drum_frequency_truth() -> float:
    """The drum's fundamental frequency, Hz (:func:`msmtn_mj.truth.disk_frequency`)."""
    return tr.disk_frequency(radius=bc.DISK_RADIUS, tension=drum_tension(), areal_density=bc.MATERIAL.areal_density)


def fem_frequency(level: Level) -> float:
    """Lowest eigenfrequency (Hz) of the same-mesh StVK FEM at its static state, lumped masses."""
    return lowest_omega(level) / (2.0 * math.pi)


def _drum_ring_down(sc: bc.Scene, level: Level, dt: float, settings) -> object:
    """The drum's ring-down (:func:`msmtn_mj.bench.truth_ring.ring_down`), run as long as its closed form says."""
    return ring_down(sc, level, dt, settings, radius=bc.DISK_RADIUS, frequency=drum_frequency_truth())


#: Note of the ``drum-frequency`` ``fem`` records.
FREQUENCY_NOTE = "StVK FEM: lowest eigenfrequency of the same-mesh tangent, lumped masses (no MuJoCo run)"


def drum_frequency() -> TruthCase:
    """The pre-tensioned drum's fundamental frequency from a MuJoCo ring-down against the closed form."""
    src = (f"closed form: j01 c / (2 pi R), c = sqrt(T / rho t), T = {drum_tension():g} N/m, "
           f"R = {bc.DISK_RADIUS:g}; MuJoCo ring-down from the mode shape (amplitude {RING_AMPLITUDE:g} R), "
           f"{RING_PERIODS} periods")  # fmt: skip
    return TruthCase("drum-frequency", "fundamental frequency (Hz)", lambda quick: [drum_level(k, load=0.0) for k in
                     (QUICK_DRUM_RINGS if quick else DRUM_RINGS)], centre_deflection,
                     lambda quick: Truth(drum_frequency_truth(), src), run=_drum_ring_down, damping=0.0,
                     family="dynamic", length=bc.DISK_RADIUS, prestress=DRUM_PRESTRESS, same_mesh=fem_frequency,
                     fem_note=FREQUENCY_NOTE)  # fmt: skip


def _rubber_level(law, rings: int) -> Level:
    case = btr.disk_case(law, rings)
    return Level(case, np.zeros((case.mesh.n_vertices, 3)), btr.static_solution)


def rubber_disk(name: str) -> TruthCase:
    """The clamped rubber disk inflated to pole stretch 1.5 against the axisymmetric shooting solution.

    Args:
        name: ``"rubber-disk-nh"`` (neo-Hookean) or ``"rubber-disk-mr"`` (Mooney-Rivlin): a key of
            :data:`msmtn_mj.bench.truth_rubber.LAWS`.
    """
    law = btr.LAWS[name]

    def truth(quick: bool) -> Truth:
        ref, mu = btr.reference(law), law.shear_modulus
        return Truth(ref.pole_height, f"axisymmetric shooting (msmtn_mj.rubber.axisymmetric, ODE rtol "
                     f"{ax.ODE_RTOL:g}): {law!r}, pole stretch {ref.pole_stretch:g}, p = {ref.pressure:.6g} Pa "
                     f"(p R / mu t = {ref.pressure * bc.DISK_RADIUS / (mu * bc.MATERIAL.thickness):.4f})")  # fmt: skip

    return TruthCase(name, "pole height", lambda quick: [_rubber_level(law, k) for k in
                     (btr.QUICK_RUBBER_RINGS if quick else btr.RUBBER_RINGS)],
                     lambda level, u: btr.pole_height(level.case.centre, u), truth, family="smooth",
                     length=bc.DISK_RADIUS, fem_model="fem-rubber", variants=btr.RUBBER_VARIANTS,
                     fem_note=f"fem-rubber ({type(law).__name__}) static solve from the truth's profile")  # fmt: skip


#: The cases of a run, by name.
CASES: dict[str, Callable[[], TruthCase]] = {"hencky-disk": hencky_disk, "point-square": point_square,
                                             "drum-patch": drum_patch, "drum-frequency": drum_frequency,
                                             **{n: functools.partial(rubber_disk, n) for n in btr.LAWS}}  # fmt: skip


# ---------------------------------------------------------------------------------------------- solves

_STATIC: dict = {}  # (id(level), model) -> displacements; levels are rebuilt per run


def static_solution(level: Level, model: str) -> np.ndarray:
    """``(n, 3) float`` static displacements of ``model`` on ``level`` (cached per level object)."""
    key = (id(level), model)
    if key not in _STATIC and level.static is not None:
        _STATIC[key] = (level, level.static(level.case, model))
    if key not in _STATIC:
        c = level.case
        # a pre-tensioned membrane under a small load is nearly linear: one increment (two Newton iterations)
        steps = 5 if c.prestress is None else 1
        _STATIC[key] = (level, solve_static(c.mesh, c.material, fixed=c.fixed, loads=level.loads(), model=model,
                                            prestress=c.prestress, pressure=c.pressure, steps=steps))  # fmt: skip
    return _STATIC[key][1]


def clear_static() -> None:
    """Forget the cached static solutions (:func:`static_solution`)."""
    _STATIC.clear()


def lowest_omega(level: Level, model: str = "fem") -> float:
    """Lowest natural frequency (rad/s) of the FEM tangent at its static solution, lumped masses.

    ``model``: the StVK ``"fem"`` or the rubber cases' ``"fem-rubber"``; a follower pressure adds its load
    stiffness (symmetric: the rim is held).
    """
    c = level.case
    x = c.mesh.vertices + static_solution(level, model)
    free = np.setdiff1d(np.arange(c.mesh.n_vertices), c.fixed)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    scale = sp.diags(1.0 / np.sqrt(np.repeat(lumped_masses(c.mesh, c.material), 3)[dofs]))
    fem = build_model(model, c.mesh, c.material, Prestress.coerce(c.prestress))
    k = fem.tangent(x)
    if c.pressure:
        k = k + TriangleAssembler(c.mesh.triangles, c.mesh.n_vertices).matrix(
            pressure_element_tangent(x, c.mesh.triangles, c.pressure)
        )
    k = sp.csr_matrix(k)[dofs][:, dofs]
    w2 = spla.eigsh((scale @ k @ scale).tocsc(), k=1, sigma=0.0, which="LM", return_eigenvectors=False)
    return math.sqrt(max(float(w2[0]), 0.0))
