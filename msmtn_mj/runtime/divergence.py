r"""Divergence of a running membrane: non-finite positions, exploding energy, collapsed triangles.

:class:`DivergenceGuard` is checked once per step (or every few) with the membrane-frame positions, the
elastic energy and the simulated time, and raises :class:`DivergenceError` naming the membrane, the triangle
and the time when

1. a position is NaN or inf (the triangle: the first one holding the first non-finite vertex);
2. a triangle has collapsed, :math:`|A| / A_0 <` :data:`COLLAPSED_AREA_RATIO` (the triangle: the most
   collapsed one). The edge-spring models keep finite forces down to zero area, but the exact MSMTN slave
   lies in the triangle's plane, which a zero-area triangle no longer defines (its placement becomes
   singular), and no physical membrane crushes an element to a millionth of its area;
3. a vertex is farther than :data:`EXPLODED_DIAMETERS` mesh diameters from its rest position, the membrane's
   mean displacement taken out (a free sheet may fall or drift any distance), or the forces
   on it would move it by more than :data:`STEP_MOVE_DIAMETERS` in one step (:meth:`DivergenceGuard.check_forces`);
4. the elastic energy is non-finite or jumps by orders of magnitude (the triangle: the most strained one):

   .. math:: |E_n| > f \max(R_{n-1}, E_s),

   ``f`` = :data:`ENERGY_FACTOR`. ``R`` is a running reference that starts at the first energy checked (a
   pre-stressed start is trusted) and follows the energy upwards by at most a factor ``g`` =
   :data:`REFERENCE_GROWTH` per check, :math:`R_n = \max(R_{n-1}, \min(E_n, g \max(R_{n-1}, E_s)))`: a
   load that builds up over a few checks is followed, an instability, whose energy grows by
   :math:`\rho^2 \gg g` per step (about 1,150 at three times the Euler limit), is not. The energy scale
   :math:`E_s = \tfrac12 \lambda_{max}(D)\,t A\,\varepsilon_s^2`, the energy of the whole membrane at strain
   :math:`\varepsilon_s` = :data:`ENERGY_SCALE_STRAIN`, keeps an unstressed start (``R = 0``) from
   triggering: from rest, only an energy above that of a strain of :math:`\sqrt{f}\,\varepsilon_s` = 100 %
   at once does. The magnitude is compared because models with negative springs (MSMTN) reach large
   negative energies in wrecked states.

**Inverted triangles** are reported, not raised: all models here keep finite forces through an inversion
(the edge springs do not see orientation; the StVK and linear slave formulas are polynomials; the exact
slave is placed in the inverted plane). A triangle counts as inverted when its current normal points against
the sum of its edge neighbours' normals (against its own rest normal in the membrane frame where it has no
neighbour): a local fold-through, not a fold of the whole sheet (a creased sheet keeps each triangle aligned
with most of its neighbours). The guard keeps the mask in :attr:`DivergenceGuard.inverted` and warns once
with :class:`InvertedTriangleWarning`.

5. an edge is at ``max_stretch`` times its rest length or more (the triangle: the most stretched one), the
   limit of :func:`msmtn_mj.runtime.policy.max_edge_stretch` for the membrane's model.

The limits of 1--3 and 5 are the policy's (:mod:`msmtn_mj.runtime.policy`), which the native guard
(:mod:`msmtn_mj.runtime.native.guard`) applies too: one verdict and one element for a state in both paths.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from msmtn_mj import validation
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh, geometry
from msmtn_mj.runtime import policy

#: A triangle whose area falls below this fraction of its rest area has collapsed (the policy's).
COLLAPSED_AREA_RATIO = policy.COLLAPSED_AREA_RATIO
#: The energy criterion's factor ``f``: orders of magnitude, not a physical load change.
ENERGY_FACTOR = 1e6
#: Strain of the energy scale ``E_s`` (so that from rest ``sqrt(f) * 1e-3 = 100 %`` strain triggers).
ENERGY_SCALE_STRAIN = 1e-3
#: Largest growth of the reference energy per check.
REFERENCE_GROWTH = 2.0
#: A vertex farther than this many mesh diameters from its rest position (membrane frame, less the membrane's mean
#: displacement) has exploded (the policy's, :data:`msmtn_mj.runtime.policy.EXPLODED_DIAMETERS`).
EXPLODED_DIAMETERS = policy.EXPLODED_DIAMETERS
#: Forces that would move a vertex by more than this many mesh diameters in one step (``h^2 |f| / m``) explode.
#: Checked before MuJoCo sees them, so that ``mujoco.rollout`` (which stops a trajectory quietly on MuJoCo's
#: warning) cannot hide it.
STEP_MOVE_DIAMETERS = 1.0


class DivergenceError(RuntimeError):
    """A membrane simulation diverged.

    Attributes:
        membrane: membrane name.
        element: index of the offending triangle (``None`` if the mesh has none to blame).
        time: simulated time of the check, s (for a state MuJoCo reset: the last time before the reset).
        reason: the Python guard's ``"non-finite position"``, ``"exploded position"``, ``"exploding force"``,
            ``"non-finite energy"``, ``"collapsed triangle"``, ``"energy"``, ``"elastic model failed"`` or
            ``"MuJoCo warning mjWARN_..."`` (see :data:`STATE_WARNINGS`); the native callback's
            (:data:`msmtn_mj.runtime.native.guard.REASONS`) ``"stretched triangle"``,
            ``"non-finite force"``, ``"slave placement failed"``, ``"implicit step failed"``, ``"mujoco warning"``.
        vertex: index of the vertex where it started, ``None`` if unknown.
        cause: the likely cause in words (timestep against its stable estimate, strain, contact, pressure),
            empty if none was found.
    """

    def __init__(
        self,
        message: str,
        *,
        membrane: str,
        element: int | None,
        time: float,
        reason: str,
        vertex: int | None = None,
        cause: str = "",
    ):
        super().__init__(message)
        self.membrane, self.element, self.time, self.reason = membrane, element, time, reason
        self.vertex, self.cause = vertex, cause
        self.batch: int | None = None  # the mujoco.rollout batch member, where the native callback named it


class InvertedTriangleWarning(RuntimeWarning):
    """A membrane triangle turned inside out (reported, the forces stay finite)."""


def _neighbours(triangles: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(p, 2) int`` pairs of triangles sharing an edge (each pair once)."""
    t = np.asarray(triangles)
    a, b = t, np.roll(t, -1, axis=1)
    keys = (np.minimum(a, b) * n + np.maximum(a, b)).ravel()
    order = np.argsort(keys, kind="stable")
    same = np.flatnonzero(keys[order][1:] == keys[order][:-1])  # manifold mesh: at most two per edge
    return order[same] // 3, order[same + 1] // 3


class _Topology:
    """What :func:`triangle_health` and :func:`triangle_strain` need of a mesh, computed once."""

    def __init__(self, mesh: Mesh):
        self.triangles = mesh.triangles
        rest = mesh.vertices[mesh.triangles]
        self.rest_normal = np.cross(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0])
        self.rest_size = np.linalg.norm(self.rest_normal, axis=1)
        self.pairs = _neighbours(mesh.triangles, mesh.n_vertices)
        self.lonely = np.bincount(np.concatenate(self.pairs), minlength=len(rest)) == 0
        self.grads = geometry.shape_gradients(mesh.rest_coordinates())
        edges = self._edges(mesh.vertices)
        self.rest_edge2 = np.maximum(np.einsum("ekc,ekc->ek", edges, edges), np.finfo(float).tiny)

    def _edges(self, x: np.ndarray) -> np.ndarray:
        """``(3, m, 3)`` the triangles' edges: corner 0 to 1, 1 to 2, 2 to 0 (the native guard's order)."""
        pts = x[self.triangles]
        return np.stack([pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 1], pts[:, 0] - pts[:, 2]])

    def stretch2(self, x: np.ndarray) -> np.ndarray:
        """``(m,) float`` the squared largest edge stretch of every triangle."""
        e = self._edges(x)
        sq = e[..., 0] * e[..., 0] + e[..., 1] * e[..., 1] + e[..., 2] * e[..., 2]
        return (sq / self.rest_edge2).max(axis=0)

    def health(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = x[self.triangles]
        normal = np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0])  # twice the area
        size = np.linalg.norm(normal, axis=1)
        unit = normal / np.where(size > 0.0, size, 1.0)[:, None]
        ref = np.zeros_like(unit)
        ea, eb = self.pairs
        m = len(unit)
        for c in range(3):  # sum of the edge neighbours' unit normals
            ref[:, c] = np.bincount(ea, unit[eb, c], m) + np.bincount(eb, unit[ea, c], m)
        ref[self.lonely] = self.rest_normal[self.lonely]
        inverted = np.sum(unit * ref, axis=1) < 0.0
        ratio = size / self.rest_size
        return np.where(inverted, -ratio, ratio), inverted

    def strain(self, x: np.ndarray) -> np.ndarray:
        f = np.einsum("mac,mad->mcd", x[self.triangles], self.grads)
        c = np.einsum("mci,mcj->mij", f, f)
        mean, diff = 0.5 * (c[:, 0, 0] + c[:, 1, 1]), 0.5 * (c[:, 0, 0] - c[:, 1, 1])
        radius = np.hypot(diff, c[:, 0, 1])
        return 0.5 * np.maximum(np.abs(mean + radius - 1.0), np.abs(mean - radius - 1.0))


def triangle_health(mesh: Mesh, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area ratio and inversion of every triangle (module docstring).

    Args:
        mesh: the rest mesh.
        x: ``(n, 3) float`` current positions in the membrane frame.

    Returns:
        ``(area_ratio (m,) float, inverted (m,) bool)``: current over rest area, negative where inverted.
    """
    return _Topology(mesh).health(np.asarray(x, dtype=np.float64))


def triangle_strain(mesh: Mesh, x: np.ndarray) -> np.ndarray:
    r"""``(m,) float`` largest principal Green strain magnitude of every triangle.

    .. math:: \max_i |\tfrac12(\lambda_i(F^T F) - 1)|,\qquad F = \sum_a x_a g_a^T
    """
    return _Topology(mesh).strain(np.asarray(x, dtype=np.float64))


def energy_scale(mesh: Mesh, material: Material, strain: float = ENERGY_SCALE_STRAIN) -> float:
    """``E_s = 0.5 lambda_max(D) t A strain^2``: the membrane's energy at a uniform ``strain``."""
    area = float(np.abs(mesh.areas()).sum())
    return 0.5 * float(np.linalg.eigvalsh(material.D)[-1]) * material.thickness * area * strain**2


_energy_scale = energy_scale  # DivergenceGuard's argument of the same name shadows it


class DivergenceGuard:
    """Checks one membrane's state for divergence (module docstring).

    Args:
        name: membrane name, quoted in the errors.
        mesh: its rest mesh.
        material: gives the energy scale (:func:`energy_scale`); or pass ``energy_scale``.
        energy_scale: the energy scale ``E_s`` (J), overrides ``material``.
        factor: energy factor ``f``.
        growth: reference growth ``g`` per check.
        collapse_ratio: area ratio of a collapsed triangle.
        max_stretch: edge stretch (current over rest length) at which a triangle counts as stretched
            (:func:`msmtn_mj.runtime.policy.max_edge_stretch`); ``None``: not checked.

    Attributes:
        reference: the running reference energy ``R`` (``None`` before the first check).
        inverted: ``(m,) bool`` inverted triangles at the last check.
        first_inversion: simulated time of the first inversion seen, ``None`` if none.
        last_x: ``(n, 3) float`` positions of the last check that passed (``None`` before): what the state
            looked like before MuJoCo reset it.
        last_time: simulated time of that check.
        explain: ``explain(x) -> str``, the likely cause of a divergence at positions ``x`` (``(n, 3)`` or
            ``None``), quoted in the errors; set by the callback that knows the model, ``None``: no cause.
    """

    def __init__(
        self,
        name: str,
        mesh: Mesh,
        *,
        material: Material | None = None,
        energy_scale: float | None = None,
        factor: float = ENERGY_FACTOR,
        growth: float = REFERENCE_GROWTH,
        collapse_ratio: float = COLLAPSED_AREA_RATIO,
        max_stretch: float | None = None,
    ):
        validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
        if energy_scale is None:
            if material is None:
                raise ValueError("DivergenceGuard needs material or energy_scale to define the energy scale")
            material = validation.instance_of("material", material, Material, "msmtn_mj.Material")
            energy_scale = _energy_scale(mesh, material)
        self.scale = validation.positive_number("energy_scale", energy_scale)
        self.factor = validation.finite_number("factor", factor, above=1.0)
        self.growth = validation.finite_number("growth", growth, above=1.0)
        self.collapse_ratio = validation.positive_number("collapse_ratio", collapse_ratio)
        self.max_stretch = None if max_stretch is None else validation.finite_number("max_stretch", max_stretch,
                                                                                      above=1.0)  # fmt: skip
        self.name, self.mesh = str(name), mesh
        self._topology = _Topology(mesh)
        v = mesh.vertices
        self.diameter = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
        self.reference: float | None = None
        self.inverted = np.zeros(mesh.n_triangles, dtype=bool)
        self.first_inversion: float | None = None
        self.last_x: np.ndarray | None = None
        self.last_time: float | None = None
        self.explain = None

    def reset(self) -> None:
        """Forget the reference, the inversions and the last healthy state (a new run)."""
        self.reference, self.first_inversion = None, None
        self.last_x, self.last_time = None, None
        self.inverted[:] = False

    def start_vertex(self, element: int | None, x: np.ndarray | None) -> int | None:
        """The vertex of triangle ``element`` that moved farthest from its rest position in ``x``."""
        if element is None:
            return None
        corners = self.mesh.triangles[element]
        if x is None or not np.all(np.isfinite(x[corners])):
            return int(corners[0])
        moved = np.linalg.norm(x[corners] - self.mesh.vertices[corners], axis=1)
        return int(corners[int(np.argmax(moved))])

    def cause(self, x: np.ndarray | None) -> str:
        """The likely cause from :attr:`explain` (empty without one; never raises)."""
        if self.explain is None:
            return ""
        try:
            return str(self.explain(x))
        except Exception as exc:  # noqa: BLE001 (the cause is a hint; the divergence is the error)
            return f"(no cause found: {type(exc).__name__}: {exc})"

    def _fail(self, reason: str, element: int | None, time: float, detail: str, x=None, vertex=None):
        vertex = self.start_vertex(element, x) if vertex is None else vertex
        raise make_error(self.name, self.mesh, reason, element, vertex, time, detail, self.cause(x))

    def model_failed(self, x: np.ndarray, time: float, error: Exception) -> None:
        """Raise :class:`DivergenceError` for an elastic model that could not evaluate ``x``.

        For example the exact slave of a wrecked triangle; the error names the most strained triangle.
        """
        strain = self._topology.strain(np.asarray(x, dtype=np.float64)) if np.all(np.isfinite(x)) else None
        element = int(np.nanargmax(strain)) if strain is not None else None
        self._fail("elastic model failed", element, time, str(error), x=x)

    def check_forces(self, vertices: np.ndarray, move: np.ndarray, time: float = 0.0) -> None:
        """Raise :class:`DivergenceError` where the forces would move a vertex too far in one step.

        Args:
            vertices: ``(k,) int`` vertex indices.
            move: ``(k,) float`` ``h^2 |f_i| / m_i``, the distance the forces alone move each in one step.
            time: simulated time, s.
        """
        move = np.asarray(move, dtype=np.float64)
        bad = np.flatnonzero(~(move <= STEP_MOVE_DIAMETERS * self.diameter))  # NaN included
        if bad.size:
            worst = int(bad[np.argmax(np.nan_to_num(move[bad], nan=np.inf))])
            vertex = int(vertices[worst])
            element = int(np.flatnonzero((self.mesh.triangles == vertex).any(axis=1))[0])
            detail = (f"the forces on vertex {vertex} would move it {move[worst]:.3g} m in one step, over "
                      f"{STEP_MOVE_DIAMETERS:g} mesh diameter")  # fmt: skip
            self._fail("exploding force", element, float(time), detail, x=self.last_x, vertex=vertex)

    def check(self, x: np.ndarray, energy: float | None = None, time: float = 0.0) -> None:
        """Raise :class:`DivergenceError` if the state has diverged; update the reference otherwise.

        Args:
            x: ``(n, 3) float`` positions in the membrane frame.
            energy: elastic energy (J) of ``x``, ``None`` to skip the energy criterion.
            time: simulated time, s.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.mesh.n_vertices, 3):
            raise ValueError(f"x must have shape ({self.mesh.n_vertices}, 3), got {x.shape}")
        time = float(time)
        bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
        if bad.size:
            element = int(np.flatnonzero((self.mesh.triangles == bad[0]).any(axis=1))[0])
            detail = f"vertex {int(bad[0])} is at {x[bad[0]].tolist()}"
            self._fail("non-finite position", element, time, detail, x=self.last_x, vertex=int(bad[0]))
        u = x - self.mesh.vertices
        moved = np.linalg.norm(u - u.mean(axis=0), axis=1)  # a rigid translation (a free sheet falling) is fine
        far = int(np.argmax(moved))
        if moved[far] > EXPLODED_DIAMETERS * self.diameter:
            element = int(np.flatnonzero((self.mesh.triangles == far).any(axis=1))[0])
            detail = (f"vertex {far} moved {moved[far]:.3g} m relative to the membrane's mean displacement, over "
                      f"{EXPLODED_DIAMETERS:g} mesh diameters")  # fmt: skip
            self._fail("exploded position", element, time, detail, x=self.last_x, vertex=far)
        ratio, inverted = self._topology.health(x)
        worst = int(np.argmin(np.abs(ratio)))
        if abs(ratio[worst]) < self.collapse_ratio:
            self._fail(
                "collapsed triangle",
                worst,
                time,
                f"area ratio {abs(ratio[worst]):.3g} < {self.collapse_ratio:g} of the rest area",
                x=x,
            )
        if self.max_stretch is not None:
            stretch = self._topology.stretch2(x)
            most = int(np.argmax(stretch))
            if stretch[most] >= self.max_stretch**2 * (1.0 - policy.STRETCH_SLACK):
                detail = policy.stretch_detail(math.sqrt(stretch[most]), self.max_stretch)
                self._fail("stretched triangle", most, time, detail, x=x)
        self.inverted = inverted
        if inverted.any() and self.first_inversion is None:
            self.first_inversion = time
            first = int(np.flatnonzero(inverted)[0])
            warnings.warn(
                f"membrane {self.name!r}: {int(inverted.sum())} triangle(s) inverted at t = {time:.6g} s, "
                f"first triangle {first}; forces stay finite, the result is likely unphysical",
                InvertedTriangleWarning,
                stacklevel=2,
            )
        if energy is None:
            self.last_x, self.last_time = x, time
            return
        energy = float(energy)
        if not math.isfinite(energy):
            self._fail("non-finite energy", int(np.argmax(self._topology.strain(x))), time, f"energy {energy}", x=x)
        energy = abs(energy)  # spring models with negative springs reach negative energies when wrecked
        if self.reference is None:
            self.reference = energy
            self.last_x, self.last_time = x, time
            return
        level = max(self.reference, self.scale)
        if energy > self.factor * level:
            strain = self._topology.strain(x)
            element = int(np.argmax(strain))
            self._fail(
                "energy",
                element,
                time,
                f"elastic energy {energy:.4g} J > {self.factor:g} x {level:.4g} J "
                f"(reference), largest Green strain {strain[element]:.3g}",
                x=x,
            )
        self.reference = max(self.reference, min(energy, self.growth * level))
        self.last_x, self.last_time = x, time


def make_error(
    name: str,
    mesh: Mesh,
    reason: str,
    element: int | None,
    vertex: int | None,
    time: float,
    detail: str,
    cause: str = "",
) -> DivergenceError:
    """The :class:`DivergenceError` of membrane ``name``, its message naming the triangle, vertex and cause."""
    where = "" if element is None else f" at triangle {element} (vertices {mesh.triangles[element].tolist()})"
    if vertex is not None:
        where += f", starting at vertex {vertex}"
    because = f" Likely cause: {cause}." if cause else ""
    return DivergenceError(
        f"membrane {name!r} diverged at t = {time:.6g} s: {reason}{where}; {detail}.{because} Reduce the "
        "timestep (msmtn_mj.runtime.stability.stable_timestep), add damping, or soften/coarsen the membrane.",
        membrane=name,
        element=element,
        time=time,
        reason=reason,
        vertex=vertex,
        cause=cause,
    )


#: MuJoCo's warnings of a state that blew up; unless ``autoreset`` is disabled MuJoCo then resets the state to
#: ``qpos0`` at time 0, so that the positions never show it: each one is a divergence.
STATE_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")
_WARNING_TEXT = {
    "mjWARN_BADQPOS": "NaN, Inf or huge position (QPOS)",
    "mjWARN_BADQVEL": "NaN, Inf or huge velocity (QVEL)",
    "mjWARN_BADQACC": "NaN, Inf or huge acceleration (QACC)",
}


def state_warnings(data) -> np.ndarray:
    """``(3,) int`` MuJoCo's counters of :data:`STATE_WARNINGS` in ``data`` (an ``MjData``)."""
    import mujoco

    return np.array([int(data.warning[int(getattr(mujoco.mjtWarning, w))].number) for w in STATE_WARNINGS])


#: Most ``MjData`` a context keeps a :class:`StateWatch` for: a watch's live views keep its ``MjData`` alive, so a
#: loop that makes a fresh ``MjData`` per episode would otherwise keep every one; the oldest is let go.
MAX_WATCHES = 64


def watch_of(watches: dict, data) -> "tuple[StateWatch, bool]":
    """``(watch, new)``: ``data``'s :class:`StateWatch` in ``watches`` (by address), made if missing.

    At :data:`MAX_WATCHES` the oldest is dropped first (and with it the ``MjData`` its views hold).
    """
    watch = watches.get(data._address)
    if watch is not None:
        return watch, False
    while len(watches) >= MAX_WATCHES:
        watches.pop(next(iter(watches)))
    watch = watches[data._address] = StateWatch(data)
    return watch, True


class StateWatch:
    """Watches one ``MjData`` for MuJoCo's :data:`STATE_WARNINGS` and for time going backwards.

    A warning counter that grows since the last look is a divergence (with ``autoreset`` on, MuJoCo has reset
    the state: time went backwards); time going backwards with no new warning is the user's own reset
    (``mj_resetData`` clears the counters) and starts a new baseline.

    Args:
        data: the ``MjData``.

    Attributes:
        counts: ``(3,) int`` counters at the last look.
        time: simulated time at the last look.
    """

    def __init__(self, data):
        import mujoco

        self.counts = state_warnings(data)
        self.time = float(data.time)
        # MuJoCo's counters, as live views (read in about a microsecond each: check() runs after every step)
        self._stats = [data.warning[int(getattr(mujoco.mjtWarning, w))] for w in STATE_WARNINGS]
        self._data = data._address

    def check(self, data) -> tuple[str, int, float, bool] | None:
        """``(warning name, MuJoCo's info on it (a dof index), last time seen before it, time went back)``.

        ``None`` when nothing happened; the baseline moves on either way (one report per event).
        """
        import mujoco

        live = data._address == self._data
        counts = [w.number for w in self._stats] if live else state_warnings(data).tolist()
        now = float(data.time)
        grew = [i for i, (c, old) in enumerate(zip(counts, self.counts)) if c > old]
        before, self.counts = self.time, np.array(counts)
        self.time = now
        if not grew:
            return None
        names = [STATE_WARNINGS[i] for i in grew]
        name = "mjWARN_BADQACC" if "mjWARN_BADQACC" in names else names[0]  # acceleration: where it began
        info = int(data.warning[int(getattr(mujoco.mjtWarning, name))].lastinfo)
        return name, info, before, now <= before  # reset to 0, then maybe one step: not past where it was


def warning_error(model, membranes, event: tuple[str, int, float, bool], explain=None) -> DivergenceError:
    """The :class:`DivergenceError` of a :class:`StateWatch` event on ``model`` running ``membranes``.

    Args:
        model: the ``MjModel``.
        membranes: the runtime handles (:class:`msmtn_mj.runtime.membrane.Membrane`), at least one.
        event: from :meth:`StateWatch.check`.
        explain: ``explain(membrane, x) -> str`` the likely cause, ``x`` ``(n, 3)`` or ``None``.

    The membrane is the one owning the dof (or, for ``mjWARN_BADQPOS``, the ``qpos`` entry) MuJoCo named, else the
    first; the vertex is the one MuJoCo named and the triangle the first holding it; with no vertex of ours named,
    the most strained triangle of the last healthy state (its guard's :attr:`DivergenceGuard.last_x`).
    """
    import mujoco

    name, dof, before, went_back = event
    membranes = list(membranes)
    owner, vertex, ours = membranes[0], None, False
    for mem in membranes:  # MuJoCo's index: a qpos address for mjWARN_BADQPOS, a dof address for the others
        adr = np.asarray(mem.plan.dof) if name != "mjWARN_BADQPOS" else model.jnt_qposadr[np.asarray(mem.plan.joint)]
        rows = np.flatnonzero((adr == dof).any(axis=1))
        if rows.size:
            owner, vertex, ours = mem, int(mem.plan.free[rows[0]]), True
            break
    guard = getattr(owner, "guard", None)
    x = None if guard is None else guard.last_x
    element = None
    if vertex is not None:  # the vertex MuJoCo named, and the first triangle holding it (as the native guard)
        element = int(np.flatnonzero((owner.mesh.triangles == vertex).any(axis=1))[0])
    elif x is not None and np.all(np.isfinite(x)):  # else where the last healthy state was worst
        element = int(np.argmax(triangle_strain(owner.mesh, x)))
        vertex = guard.start_vertex(element, x)
    if not ours and 0 <= dof < model.nv:
        joint = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.dof_jntid[dof])) or "unnamed"
        detail = f"MuJoCo warned of a {_WARNING_TEXT[name]} at dof {dof} (joint {joint!r}, not a membrane vertex)"
    else:
        detail = f"MuJoCo warned of a {_WARNING_TEXT[name]} at dof {dof}"
    if went_back:
        detail += " and reset the state to qpos0 and time 0 (automatic reset): the positions no longer show it"
    cause = ""
    if explain is not None:
        try:
            cause = str(explain(owner, x))
        except Exception as exc:  # noqa: BLE001 (the cause is a hint; the divergence is the error)
            cause = f"(no cause found: {type(exc).__name__}: {exc})"
    return make_error(owner.name, owner.mesh, f"MuJoCo warning {name}", element, vertex, before, detail, cause)
