r"""What a membrane's answer is off by: the mesh's error, each model's error, the integrator's.

The quantity is the membrane's peak deflection (the largest vertex displacement, what ``msmtn-mj run``
reports) under a *representative load* (:class:`Load`): the scene's gravity, pressure and vertex forces, and
the contact forces a probe run measured at their peak (:mod:`msmtn_mj.advice.probe`). Distributed loads
(gravity, contact) are a pressure field, linear on each triangle of the scene's mesh (its nodal values the
nodal forces over the nodal areas), so a refined mesh carries the same load; vertex forces stay on their
vertex (a point load).

* **Mesh error** (:func:`mesh_error`): the StVK FEM on the scene's mesh and on its midpoint subdivisions
  (:func:`msmtn_mj.scene.remesh.subdivide`, ``h -> h / 2``), two where the second stays within
  :data:`THREE_LEVEL_TRIANGLES`. Three values that converge monotonically give the scene's own order ``p`` and
  Richardson's ``w* = w_2 + (w_2 - w_1) / (2^p - 1)``; otherwise (two values, or not monotone) ``p`` is the
  load family's calibrated order (:mod:`msmtn_mj.advice.calibration`, fitted from ``msmtn-mj bench --truth``)
  on the finest two. The error on a solved level is ``(w_k - w*) / w*``; beyond, ``2^-p`` per subdivision, with
  the lower of the observed and the calibrated order.
* **Model error** (:func:`model_errors`): each model's static answer on the scene's mesh against the FEM's on
  the same mesh (``mujoco-flex`` is the StVK CST itself: zero).
* **Integrator error** (:func:`frequency_error`): the relative error of the lowest mode's frequency, from the
  integrators' exact recurrences on an undamped oscillator: backward Euler
  ``omega_h / omega = atan(omega h) / (omega h)``, MuJoCo's semi-implicit Euler
  ``(2 / h) asin(omega h / 2) / omega``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from msmtn_mj import prestress as _prestress
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.remesh import subdivide
from msmtn_mj.statics import ConvergenceError, solve_static

#: Load increments of a static solve whose default ones do not converge (large deflections under a contact load).
STATIC_STEPS = 20
#: Richardson's ``w*`` uses at least this order: below it the mesh hardly converges (a point load on a
#: pre-tensioned membrane, whose deflection grows like ``ln(1/h)``), and ``2^p - 1`` would blow ``w*`` up.
MIN_ORDER = 0.3
#: The mesh error takes a second subdivision when it has at most this many triangles.
THREE_LEVEL_TRIANGLES = 20_000
#: Halvings of a representative load whose static solve does not converge (:func:`converging_load`).
MAX_HALVINGS = 4
#: The load families, roughest first: the roughest load present sets the mesh-error order.
FAMILIES = ("point", "patch", "smooth")


@dataclass
class Load:
    """A representative static load of one membrane, in the membrane frame.

    Attributes:
        pressure_field: ``(n, 3) float`` force per rest area at each vertex (gravity, contact), linear on each
            triangle.
        point: ``{vertex: (3,) force}`` vertex forces.
        pressure: follower pressure, Pa.
        family: ``"point"``, ``"patch"`` (contact) or ``"smooth"``: :data:`FAMILIES`.
        parts: what went in, in words.
    """

    pressure_field: np.ndarray
    point: dict = field(default_factory=dict)
    pressure: float = 0.0
    family: str = "smooth"
    parts: list = field(default_factory=list)

    def scaled(self, factor: float) -> "Load":
        """The load times ``factor`` (its parts say so)."""
        return Load(factor * self.pressure_field, {v: factor * f for v, f in self.point.items()},
                    factor * self.pressure, self.family, [*self.parts, f"scaled by {factor:g}"])  # fmt: skip


def nodal_areas(mesh: Mesh) -> np.ndarray:
    """``(n,) float`` a third of the area of each vertex's triangles."""
    share = np.repeat(np.abs(mesh.areas()) / 3.0, 3)
    return np.bincount(mesh.triangles.ravel(), weights=share, minlength=mesh.n_vertices)


def consistent_loads(mesh: Mesh, field_: np.ndarray) -> np.ndarray:
    r"""``(n, 3) float`` nodal forces of a pressure field linear on each triangle: :math:`\int q\,\phi_i`.

    On a triangle of area ``A`` with nodal values ``q_a``: ``f_a = A / 12 (2 q_a + q_b + q_c)``.
    """
    tri = mesh.triangles
    q = field_[tri]  # (m, 3, 3)
    area = np.abs(mesh.areas())[:, None, None]
    f = area / 12.0 * (q + q.sum(axis=1, keepdims=True))
    out = np.zeros((mesh.n_vertices, 3))
    np.add.at(out, tri.ravel(), f.reshape(-1, 3))
    return out


def refine_load(mesh: Mesh, fixed, load: Load) -> tuple[Mesh, np.ndarray, Load]:
    """The subdivided mesh, its held vertices and the same load on it (midpoints take the mean field)."""
    fine, fine_fixed = subdivide(mesh, fixed)
    edges = mesh.edges()  # the midpoints' edges, in subdivide's order (sorted undirected keys)
    q = np.vstack([load.pressure_field, 0.5 * (load.pressure_field[edges[:, 0]] + load.pressure_field[edges[:, 1]])])
    return fine, fine_fixed, Load(q, dict(load.point), load.pressure, load.family, list(load.parts))


def nodal_loads(mesh: Mesh, load: Load) -> np.ndarray:
    """``(n, 3) float`` the load's dead nodal forces on ``mesh`` (the follower pressure is separate)."""
    f = consistent_loads(mesh, load.pressure_field)
    for v, force in load.point.items():
        f[int(v)] += force
    return f


def truth_model(material) -> str:
    """The FEM every model is judged against: ``"fem-rubber"`` for a rubber material (a law), else ``"fem"``."""
    return "fem-rubber" if getattr(material, "law", None) is not None else "fem"


def peak_deflection(mesh: Mesh, material, fixed, load: Load, model: str = "fem", prestress=None) -> float:
    """The largest vertex displacement of ``model``'s static solution under ``load``."""
    return float(np.linalg.norm(static_displacements(mesh, material, fixed, load, model, prestress), axis=1).max())


def static_displacements(mesh: Mesh, material, fixed, load: Load, model: str = "fem", prestress=None) -> np.ndarray:
    """``(n, 3) float`` the static solution under ``load``.

    With :func:`~msmtn_mj.statics.solve_static`'s default increments, then :data:`STATIC_STEPS` where those do not
    converge.
    """
    kw = dict(fixed=fixed, loads=nodal_loads(mesh, load), pressure=load.pressure, model=model, prestress=prestress)
    try:
        return solve_static(mesh, material, **kw)
    except ConvergenceError:
        return solve_static(mesh, material, **kw, steps=STATIC_STEPS)


@dataclass(frozen=True)
class MeshError:
    """The FEM's mesh error on the scene's mesh and its subdivisions (module docstring).

    Attributes:
        levels: the FEM's peak deflection on the scene's mesh and on its subdivisions, coarsest first.
        extrapolated: Richardson's ``w*``.
        order: the order beyond the levels solved: the family's calibrated one, or the observed one where
            that is lower.
        observed: the scene's own observed order (three levels converging monotonically), else ``None``.
    """

    levels: tuple
    extrapolated: float
    order: float
    observed: float | None = None

    @property
    def coarse(self) -> float:
        """The FEM's value on the scene's mesh."""
        return self.levels[0]

    @property
    def error(self) -> float:
        """Relative error on the scene's mesh (signed: ``(w_h - w*) / w*``)."""
        return self.at(0)

    def at(self, refinements: int) -> float:
        """The relative mesh error after ``refinements`` subdivisions: solved, then ``2^-order`` each."""
        star = self.extrapolated
        if star == 0:
            return 0.0
        last = len(self.levels) - 1
        k = min(refinements, last)
        return (self.levels[k] - star) / star * 2.0 ** (-self.order * max(refinements - last, 0))


def converging_load(mesh: Mesh, material, fixed, load: Load, prestress=None,
                    halvings: int = MAX_HALVINGS) -> tuple[Load, np.ndarray]:  # fmt: skip
    """``load``, or the largest ``2^-k`` of it (``k <= halvings``) whose FEM static solve converges on ``mesh``.

    A dead load in place of a contact can have no static equilibrium the solver reaches (the contact's shape
    held the membrane); without pre-tension a membrane's answer is self-similar in the load (Föppl:
    ``w ~ (F / E t)^(1/3)``), so the relative errors hardly depend on its size.

    Returns:
        ``(the load, (n, 3) float the FEM's static displacements under it)``, which :func:`mesh_error` and
        :func:`lowest_frequency` take instead of solving again.

    Raises:
        ConvergenceError: not even the smallest converges.
    """
    for k in range(halvings + 1):
        trial = load if k == 0 else load.scaled(2.0**-k)
        try:
            return trial, static_displacements(mesh, material, fixed, trial, truth_model(material), prestress)
        except ConvergenceError:
            if k == halvings:
                raise
    raise AssertionError("unreachable: the last halving raises")


def mesh_error(mesh: Mesh, material, fixed, load: Load, order: float, prestress=None,
               three_levels: int = THREE_LEVEL_TRIANGLES, coarse: np.ndarray | None = None) -> MeshError:  # fmt: skip
    """:class:`MeshError` from the FEM on ``mesh`` and its subdivisions (module docstring).

    Two subdivisions where the second has at most ``three_levels`` triangles, else one. Three values that
    converge monotonically give the scene's own order and Richardson's ``w*`` from it; otherwise ``w*`` comes
    from the finest two with the calibrated ``order``. ``coarse``: the FEM's ``(n, 3)`` displacements on
    ``mesh`` where already solved (:func:`converging_load`).
    """
    if not order > 0:
        raise ValueError(f"order must be > 0, got {order!r}")
    if coarse is None:
        coarse = static_displacements(mesh, material, fixed, load, truth_model(material), prestress)
    values = [float(np.linalg.norm(coarse, axis=1).max())]
    m, f, q = mesh, fixed, load
    while len(values) < 3 and (len(values) < 2 or 4 * m.n_triangles <= three_levels):
        m, f, q = refine_load(m, f, q)
        values.append(peak_deflection(m, material, f, q, truth_model(material), prestress))
    observed = None
    if len(values) == 3:
        d1, d2 = values[0] - values[1], values[1] - values[2]
        if d1 * d2 > 0 and abs(d2) < abs(d1):
            observed = math.log2(d1 / d2)
    p = order if observed is None else max(observed, MIN_ORDER)  # a near-zero order would blow w* up
    star = values[-1] + (values[-1] - values[-2]) / (2.0**p - 1.0)
    beyond = order if observed is None else min(order, observed)
    return MeshError(tuple(float(v) for v in values), float(star), float(beyond), observed)


def model_errors(mesh: Mesh, material, fixed, load: Load, models, reference: float, prestress=None) -> dict:
    """``{model: (w_model - w_fem) / w_fem}`` on ``mesh`` (``reference`` = ``w_fem``; mujoco-flex: 0).

    ``fem`` is :func:`truth_model`'s: ``fem-rubber`` for a rubber material, against which ``fem`` (StVK) has an error.

    NaN where the model's static solve finds no equilibrium under the load.
    """
    out = {}
    for name in models:
        if name in (truth_model(material), "mujoco-flex"):
            out[name] = 0.0
            continue
        try:
            w = peak_deflection(mesh, material, fixed, load, name, prestress)
        except (ConvergenceError, ValueError):  # no equilibrium found, or a model that cannot take this material
            out[name] = math.nan
            continue
        out[name] = (w - reference) / reference if reference else 0.0
    return out


def lowest_frequency(mesh: Mesh, material, fixed, load: Load, masses: np.ndarray, prestress=None,
                     u: np.ndarray | None = None) -> float:  # fmt: skip
    """Lowest natural frequency (rad/s) of the FEM at its static solution under ``load``, ``(n,)`` lumped ``masses``.

    ``u``: that solution's ``(n, 3)`` displacements where already solved (:func:`converging_load`).
    """
    if u is None:
        u = static_displacements(mesh, material, fixed, load, truth_model(material), prestress)
    fem = _prestress.build_model(truth_model(material), mesh, material, _prestress.Prestress.coerce(prestress))
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    dofs = (3 * free[:, None] + np.arange(3)).ravel()
    k = fem.tangent(mesh.vertices + u).tocsr()[dofs][:, dofs]
    scale = sp.diags(1.0 / np.sqrt(np.repeat(masses, 3)[dofs]))
    a = (scale @ k @ scale).tocsc()
    if a.shape[0] <= 3:
        w2 = np.linalg.eigvalsh(a.toarray())[0]
    else:
        w2 = spla.eigsh(a, k=1, sigma=-1e-9 * abs(a).max(), which="LM", return_eigenvectors=False)[0]
    return math.sqrt(max(float(w2), 0.0))


def frequency_error(omega: float, timestep: float, implicit: bool) -> float:
    """Relative error of a mode's frequency ``omega`` under the integrator (module docstring)."""
    x = omega * timestep
    if x == 0:
        return 0.0
    if implicit:
        return math.atan(x) / x - 1.0
    if x >= 2.0:
        return math.inf  # beyond the explicit limit of this mode
    return 2.0 * math.asin(0.5 * x) / x - 1.0
