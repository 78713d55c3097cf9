r"""Pre-tension through the rest shape: the mesh a user gives is the tensioned state, the models' rest shape is not.

A drum is a membrane stretched over its frame. :class:`Prestress` says how: an in-plane **pre-stress**
``sigma0`` (a number ``s``: isotropic ``(s, s, 0)``; ``(sxx, syy)``; or ``(sxx, syy, sxy)``, in Pa) or a
**pre-stretch** ``U`` (:meth:`Prestress.stretch`: the symmetric stretch from the rest shape to the given one).
:func:`build_model` then builds an elastic model whose rest shape is shrunk so that at the given vertices the
membrane carries exactly that stress:

- **Frame.** Components are in the material frame (:func:`msmtn_mj.material.material_axes`), the frame ``D`` is
  given in: for a flat mesh in the xy plane of the membrane frame, its x and y axes; the xz plane has x, z and the
  yz plane y, z. The mesh must be flat (planar): a uniform in-plane tension on a curved membrane is no equilibrium
  without a normal load (Laplace's law), so it is refused.
- **Stress.** ``sigma0`` is the true (Cauchy) stress of the given state, referred to the material's thickness
  ``t``: the membrane pulls on its boundary with ``sigma0 t`` per unit length of the given edges, and
  ``density`` and ``thickness`` are those of the given state (the vertex masses are the given mesh's).
- **Rest shape.** Per triangle, the rest corners are ``U^-1`` applied to the given corners in the material plane
  (a pure stretch ``U``, symmetric, no rotation). For a Saint Venant--Kirchhoff law (``fem``, ``msmtn``,
  ``mujoco-flex``) ``U = sqrt(I + 2 E0)`` with ``E0 = D^-1 S`` and ``S = det(U) U^-1 sigma0 U^-1`` the second
  Piola--Kirchhoff stress of ``sigma0``: a fixed point, :func:`stvk_stretch`. Every other model's own law is
  inverted numerically: per triangle, Newton on ``U`` until the triangle's own forces at the given corners
  equal the constant-strain-triangle forces of ``sigma0`` (:func:`triangle_stretches`). A triangle's in-plane
  forces that balance (no net force or moment) are those of exactly one constant stress, so this is one
  3x3 solve per triangle, and a fan of triangles carrying the same stress is in equilibrium at its
  interior vertex: the given state is an equilibrium of the held membrane for every model.
- **One rest mesh or one per triangle.** Continuum laws (``fem``, ``fem-linear``, ``fem-neohookean``,
  ``msmtn``) give every triangle the same ``U``: the rest shape is one mesh (:func:`rest_mesh`). The classic
  spring models (``msmtn-classic``, ``msmtn-linear``, ``vangelder``, ``lloyd``) depend on the triangle's
  shape at finite strain (or, for the edge-only ones, at any strain), so their ``U`` varies from triangle to
  triangle and :class:`TriangleRest` gives each triangle its own rest corners: the model is built on the
  "exploded" mesh (three vertices per triangle) and gathered back onto the given mesh. Its edge springs are
  then per triangle; two linear springs on one edge act as one spring of the summed constant and their
  weighted rest length, so this is the classic merged edge with per-triangle rest lengths.
- ``mujoco-flex``: MuJoCo's StVK flex takes its rest shape from the compiled vertex positions;
  :func:`msmtn_mj.scene.spec.apply_flex_prestress` copies the rest edge lengths and element stiffnesses of a
  flex compiled at :func:`rest_mesh` into the scene's model, whose vertices stay at the given positions.

``fem-linear`` carries the pre-stress's in-plane forces but, linear, has no geometric stiffness: pre-tension gives it
no transverse stiffness (the nonlinear models all gain the tension's ``T grad^2 w``).

**Compression** is refused: a membrane cannot be pre-compressed (it wrinkles), so both principal stresses must
be ``>= 0`` (one zero is uniaxial tension) and both principal stretches ``>= 1``. A zero pre-stress is none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msmtn_mj.elastic import registry
from msmtn_mj.elastic.triangle_rest import TriangleRest
from msmtn_mj.material import Material, material_axes
from msmtn_mj.mesh import Mesh, geometry

__all__ = [
    "FLAT_RTOL", "STRESS_RTOL", "Prestress", "TriangleRest", "build_model", "rest_mesh", "rest_stretches",
    "stvk_stretch", "triangle_stretches", "triangle_stress",
]  # fmt: skip

#: A mesh counts as flat when no vertex is further than this times its size from its best-fit plane.
FLAT_RTOL = 1e-9
#: The rest shape is found when every triangle's stress is within this fraction of ``|sigma0|``: round-off of
#: spring forces ``k (l - L)`` at strains of 1e-4 leaves about 1e-12.
STRESS_RTOL = 1e-10
#: The per-triangle stretches count as one when they agree to this (relative): round-off of the Newton solve.
UNIFORM_RTOL = 1e-9
#: Newton iterations of the per-triangle inversion, and fixed-point iterations of :func:`stvk_stretch`.
_MAX_ITER = 40
#: Finite-difference step of the per-triangle Jacobian, in units of the stretch.
_FD_STEP = 1e-7
#: Inputs whose per-triangle inversion :func:`rest_stretches` remembers, and the memory itself (insertion order).
_CACHE_SIZE = 8
_CACHE: dict = {}
#: The Saint Venant-Kirchhoff models, whose law :func:`stvk_stretch` inverts in closed form.
STVK_MODELS = ("fem", "msmtn", registry.MUJOCO_FLEX)


def _voigt_tensor(v: np.ndarray) -> np.ndarray:
    """``(..., 2, 2)`` symmetric tensors of Voigt ``(..., 3)`` ``(xx, yy, xy)``."""
    return np.stack([np.stack([v[..., 0], v[..., 2]], -1), np.stack([v[..., 2], v[..., 1]], -1)], -2)


def _tensor_voigt(t: np.ndarray) -> np.ndarray:
    return np.stack([t[..., 0, 0], t[..., 1, 1], 0.5 * (t[..., 0, 1] + t[..., 1, 0])], -1)


@dataclass(frozen=True)
class Prestress:
    """An in-plane pre-stress or pre-stretch of the given (tensioned) state, in the material frame.

    Attributes:
        kind: ``"stress"`` (Cauchy stress, Pa) or ``"stretch"`` (the stretch ``U`` from rest to the given state).
        values: ``(3,) float`` Voigt ``(xx, yy, xy)`` of the stress, or of the symmetric stretch tensor ``U``.
    """

    kind: str
    values: tuple[float, float, float]

    @classmethod
    def stress(cls, value, *, name: str = "prestress") -> "Prestress":
        """A pre-stress: a number (isotropic), ``(sxx, syy)`` or ``(sxx, syy, sxy)`` (Pa), tension ``>= 0``."""
        v = _components(value, name)
        low = float(np.linalg.eigvalsh(_voigt_tensor(v))[0])
        if low < -1e-12 * float(np.abs(v).max()):
            raise ValueError(
                f"{name} must be a tension (both principal stresses >= 0), got {v.tolist()} with a principal stress "
                f"of {low:.6g}: a membrane cannot be pre-compressed (it wrinkles)"
            )
        return cls("stress", tuple(float(c) for c in v))

    @classmethod
    def stretch(cls, value, *, name: str = "prestress") -> "Prestress":
        """A pre-stretch: a number (isotropic), ``(lxx, lyy)`` or ``(uxx, uyy, uxy)`` of ``U``, principal ``>= 1``."""
        v = _components(value, name)
        low = float(np.linalg.eigvalsh(_voigt_tensor(v))[0])
        if not low >= 1.0 - 1e-12:
            raise ValueError(
                f"{name} stretch must have both principal stretches >= 1 (no pre-compression), got {v.tolist()} "
                f"with a principal stretch of {low:.6g}"
            )
        return cls("stretch", tuple(float(c) for c in v))

    @classmethod
    def coerce(cls, value, *, name: str = "prestress") -> "Prestress | None":
        """``None`` for ``None`` or a zero stress, a :class:`Prestress` as it is, else :meth:`stress` of ``value``.

        Also takes the record's dict ``{"stress": [...]}`` or ``{"stretch": [...]}`` (:meth:`to_dict`).
        """
        if value is None:
            return None
        if isinstance(value, Prestress):
            out = value
        elif isinstance(value, dict):
            if len(value) != 1 or next(iter(value)) not in ("stress", "stretch"):
                raise ValueError(f"{name} as a dict must be {{'stress': ...}} or {{'stretch': ...}}, got {value!r}")
            kind, v = next(iter(value.items()))
            out = cls.stress(v, name=name) if kind == "stress" else cls.stretch(v, name=name)
        else:
            out = cls.stress(value, name=name)
        if out.kind == "stress" and not any(out.values):
            return None
        if out.kind == "stretch" and out.values == (1.0, 1.0, 0.0):
            return None
        return out

    def to_dict(self) -> dict:
        """``{kind: [xx, yy, xy]}``, what :meth:`coerce` reads back (the JSON record)."""
        return {self.kind: list(self.values)}

    @property
    def tensor(self) -> np.ndarray:
        """``(2, 2) float`` the stress or stretch tensor."""
        return _voigt_tensor(np.asarray(self.values))


def _components(value, name: str) -> np.ndarray:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be a number or a sequence of numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number or a sequence of numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.array([arr, arr, 0.0])
    elif arr.shape == (2,):
        arr = np.array([arr[0], arr[1], 0.0])
    elif arr.shape != (3,):
        raise ValueError(f"{name} must be a number, (xx, yy) or (xx, yy, xy), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _sqrt_spd(c: np.ndarray) -> np.ndarray:
    """``(..., 2, 2)`` square roots of symmetric positive definite matrices (ValueError otherwise)."""
    w, v = np.linalg.eigh(c)
    if not np.all(w > 0.0):
        raise ValueError("prestress: the rest shape would need a non-positive stretch (the strain is too large)")
    return np.einsum("...ik,...k,...jk->...ij", v, np.sqrt(w), v)


def stvk_stretch(D: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    r"""``(2, 2) float`` stretch ``U`` at which a Saint Venant--Kirchhoff membrane carries the Cauchy stress ``sigma``.

    .. math:: U = \sqrt{I + 2 E},\qquad D\,E = S = \det(U)\,U^{-1} \sigma\, U^{-1},

    solved by fixed-point iteration from ``S = sigma`` (a contraction of rate about the strain).

    Args:
        D: ``(3, 3) float`` plane-stress matrix in the material frame (Voigt, engineering shear).
        sigma: ``(2, 2) float`` Cauchy stress (per the thickness ``t``) in the material frame.

    Raises:
        ValueError: the iteration does not converge (a stress of the order of the stiffness).
    """
    sigma = np.asarray(sigma, dtype=np.float64)
    scale = float(np.abs(sigma).max())
    S = sigma.copy()
    for _ in range(_MAX_ITER * 5):
        e = np.linalg.solve(D, _tensor_voigt(S))
        U = _sqrt_spd(np.eye(2) + 2.0 * _voigt_tensor(e * np.array([1.0, 1.0, 0.5])))
        Ui = np.linalg.inv(U)
        S_new = np.linalg.det(U) * Ui @ sigma @ Ui
        if np.abs(S_new - S).max() <= 1e-15 * scale:
            return U
        S = S_new
    raise ValueError(f"prestress: no rest shape carries {sigma.tolist()} Pa (a stress of the order of the stiffness)")


def _flat_frame(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(origin (3,), axes (3, 3))`` of a flat mesh's material frame (rows ``x_m, y_m, n_m``), ValueError if curved."""
    v = mesh.vertices
    origin = v.mean(axis=0)
    size = float(np.abs(v - origin).max())
    axes = material_axes(v, mesh.triangles)
    off = float(np.abs((v - origin) @ axes[0, 2]).max())
    if off > FLAT_RTOL * size or not np.allclose(axes, axes[0], atol=1e-9):
        raise ValueError(
            f"prestress needs a flat (planar) mesh, this one leaves its plane by {off:.3g} (size {size:.3g}): a "
            "uniform in-plane tension on a curved membrane is not an equilibrium without a normal load"
        )
    return origin, axes[0]


def rest_mesh(mesh: Mesh, stretch: np.ndarray) -> Mesh:
    """The flat ``mesh`` shrunk by the stretch ``U``: rest vertices ``o + U^-1 (x - o)`` in the material plane.

    Args:
        mesh: the given (tensioned) flat mesh.
        stretch: ``(2, 2) float`` symmetric ``U`` in the material frame.
    """
    origin, axes = _flat_frame(mesh)
    rel = mesh.vertices - origin
    plane = rel @ axes[:2].T  # (n, 2)
    shrunk = plane @ np.linalg.inv(stretch).T
    return Mesh(origin + shrunk @ axes[:2] + np.outer(rel @ axes[2], axes[2]), mesh.triangles)


def _rest_corners(mesh: Mesh, stretch: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)`` rest corners: each triangle of the flat ``mesh`` shrunk by its ``stretch (m, 2, 2)``."""
    _, axes = _flat_frame(mesh)
    given = mesh.vertices[mesh.triangles]
    centre = given.mean(axis=1, keepdims=True)
    plane = (given - centre) @ axes[:2].T  # (m, 3, 2)
    return centre + np.einsum("mai,mji,jc->mac", plane, np.linalg.inv(stretch), axes[:2])


def _uniform(stretch: np.ndarray) -> np.ndarray | None:
    """The one stretch of ``stretch (m, 2, 2)`` when all agree to :data:`UNIFORM_RTOL`, else ``None``."""
    mean = stretch.mean(axis=0)
    return mean if np.abs(stretch - mean).max() <= UNIFORM_RTOL * float(np.abs(mean).max()) else None


def _exploded(corners: np.ndarray) -> Mesh:
    """A mesh of ``corners (m, 3, 3)``, each triangle its own three vertices."""
    m = len(corners)
    return Mesh(corners.reshape(-1, 3), np.arange(3 * m).reshape(m, 3))


def triangle_stress(model, given: np.ndarray, axes: np.ndarray, thickness: float) -> np.ndarray:
    r"""``(m, 3) float`` the constant Cauchy stress (Voigt, material frame) whose CST forces fit each triangle's forces.

    ``model`` is built on an exploded mesh (each triangle its own corners); its forces at the ``given`` corners,
    in the material plane, are fitted by least squares to :math:`f_a = -t\,A\,\sigma\,\nabla N_a` (current area
    and shape gradients): exact for the balanced forces of an objective model.

    Args:
        model: an elastic model of the exploded mesh (``forces(x (3m, 3))``).
        given: ``(m, 3, 3) float`` the given corners.
        axes: ``(3, 3) float`` the material frame (rows).
        thickness: ``t``.
    """
    m = len(given)
    f = np.asarray(model.forces(given.reshape(-1, 3))).reshape(m, 3, 3) @ axes[:2].T  # (m, 3, 2)
    p = given @ axes[:2].T
    g = geometry.shape_gradients(p)
    ta = -thickness * np.abs(geometry.areas(p))
    M = np.zeros((m, 3, 2, 3))
    M[:, :, 0, 0], M[:, :, 0, 2] = g[:, :, 0], g[:, :, 1]
    M[:, :, 1, 1], M[:, :, 1, 2] = g[:, :, 1], g[:, :, 0]
    M = (ta[:, None, None, None] * M).reshape(m, 6, 3)
    rhs = f.reshape(m, 6)
    return np.linalg.solve(np.einsum("mki,mkj->mij", M, M), np.einsum("mki,mk->mi", M, rhs)[..., None])[..., 0]


def triangle_stretches(factory, mesh: Mesh, material: Material, sigma: np.ndarray) -> np.ndarray:
    """``(m, 2, 2) float`` per-triangle stretch ``U`` at which the model ``factory`` carries ``sigma`` at ``mesh``.

    Chord-Newton on the three components of ``U`` per triangle (all triangles at once), from the Saint
    Venant--Kirchhoff stretch (:func:`stvk_stretch`), until every triangle's fitted stress
    (:func:`triangle_stress`) is within :data:`STRESS_RTOL` of ``sigma``. The finite-difference Jacobian is
    kept while each step cuts the error tenfold (the law is nearly linear at membrane pre-strains, so one
    Jacobian usually serves: every evaluation builds the model anew).

    Args:
        factory: ``(mesh, material) -> model``.
        mesh: the given flat mesh.
        material: its material.
        sigma: ``(2, 2) float`` Cauchy stress in the material frame.

    Raises:
        ValueError: the model carries no such stress in some triangle (the Newton solve failed).
    """
    _, axes = _flat_frame(mesh)
    given = mesh.vertices[mesh.triangles]
    target = _tensor_voigt(sigma)
    scale = float(np.abs(target).max())

    def stress(u: np.ndarray) -> np.ndarray:
        corners = _rest_corners(mesh, _voigt_tensor(u))
        return triangle_stress(factory(_exploded(corners), material), given, axes, material.thickness) - target

    u = np.tile(_tensor_voigt(stvk_stretch(material.D, sigma)), (len(given), 1))
    r = stress(u)
    jac, fresh = None, False
    for _ in range(_MAX_ITER):
        if np.abs(r).max() <= STRESS_RTOL * scale:
            return _voigt_tensor(u)
        if jac is None:
            jac = np.stack([(stress(u + _FD_STEP * e) - r) / _FD_STEP for e in np.eye(3)], axis=-1)
            fresh = True
        u_new = u - np.linalg.solve(jac, r[..., None])[..., 0]
        r_new = stress(u_new)
        if not np.abs(r_new).max() < np.abs(r).max():
            if fresh:
                break
            jac = None  # a stale Jacobian: refresh it and retry from u
            continue
        if np.abs(r_new).max() > 0.1 * np.abs(r).max():
            jac = None
        u, r, fresh = u_new, r_new, False
    worst = float(np.abs(r).max() / scale)
    if worst <= 1e3 * STRESS_RTOL:  # stagnated at round-off of the model's forces
        return _voigt_tensor(u)
    raise ValueError(f"prestress: no rest shape of this model carries {sigma.tolist()} Pa (relative error {worst:.3g})")


def rest_stretches(name: str, mesh: Mesh, material: Material, prestress: Prestress) -> np.ndarray:
    """``(m, 2, 2) float`` the stretch ``U`` of every triangle of ``mesh`` for model ``name`` (module docstring).

    The per-triangle inversion of a registered model is remembered for the last :data:`_CACHE_SIZE` inputs (a
    scene builds its model when the membrane is added, when its handle is made and when the native kernels are
    packed), keyed by the name, the factory, the mesh's and material's numbers and the pre-stress.
    """
    _flat_frame(mesh)
    m = mesh.n_triangles
    if prestress.kind == "stretch":
        return np.broadcast_to(prestress.tensor, (m, 2, 2)).copy()
    if name in STVK_MODELS:
        return np.broadcast_to(stvk_stretch(material.D, prestress.tensor), (m, 2, 2)).copy()
    factory = registry.MODELS[name]
    numbers = (mesh.vertices.tobytes(), mesh.triangles.tobytes(), np.asarray(material.D).tobytes(), repr(material))
    key = (name, id(factory), numbers, prestress)
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = triangle_stretches(factory, mesh, material, prestress.tensor)
    return _CACHE[key].copy()


def build_model(name: str, mesh: Mesh, material: Material, prestress: Prestress | None):
    """The elastic model ``name`` of :data:`msmtn_mj.elastic.registry.MODELS` for ``mesh`` given in its tensioned state.

    Without ``prestress``, :func:`msmtn_mj.elastic.registry.build`. With it, the model of the rest shape
    (module docstring): of :func:`rest_mesh` when every triangle has the same stretch (to :data:`UNIFORM_RTOL`),
    else a :class:`TriangleRest`.

    Raises:
        ValueError: ``name`` unknown, a curved mesh, or a pre-stress the model cannot carry.
    """
    if prestress is None:
        return registry.build(name, mesh, material)
    if name not in registry.MODELS:
        raise ValueError(f"elastic model {name!r} is not available, have {sorted(registry.MODELS)}")
    stretch = rest_stretches(name, mesh, material, prestress)
    one = _uniform(stretch)
    if one is not None:
        return registry.MODELS[name](rest_mesh(mesh, one), material)
    return TriangleRest(registry.MODELS[name](_exploded(_rest_corners(mesh, stretch)), material), mesh, material)


def uniform_stretch(name: str, mesh: Mesh, material: Material, prestress: Prestress) -> np.ndarray:
    """``(2, 2) float`` the one stretch of a model whose triangles share it (``mujoco-flex``'s rest mesh).

    Raises:
        ValueError: the model's triangles need different stretches.
    """
    one = _uniform(rest_stretches(name, mesh, material, prestress))
    if one is None:
        raise ValueError(f"prestress: model {name!r} needs a rest shape per triangle, not one rest mesh")
    return one
