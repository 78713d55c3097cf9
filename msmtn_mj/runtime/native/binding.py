"""A membrane bound to a compiled model for the native callback: :class:`Binding`, :func:`binding_from_membrane`."""

from __future__ import annotations

import mujoco
import numpy as np

from msmtn_mj.damping import StrainKinematics
from msmtn_mj.elastic.triangle_rest import TriangleRest
from msmtn_mj.prestress import build_model
from msmtn_mj.runtime.native import implicit as ni
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.model import NativeModel
from msmtn_mj.runtime.python.implicit import kelvin_voigt_refusal, refuse_unsupported


class Binding:
    """A membrane placed on a compiled MuJoCo model, for the callback.

    Args:
        native: the :class:`~msmtn_mj.runtime.native.NativeModel` (positions in the membrane frame); ``None``: no
            elastic forces (``"mujoco-flex"``, MuJoCo computes them), only the loads below.
        base: ``(n, 3) float`` vertex positions at ``qpos = 0``: rest positions minus ``qpos0`` for free
            vertices (their slide joints along the membrane axes), rest positions for fixed ones.
        qadr: ``(n,) int`` qpos address of each vertex's x slide joint (y, z follow), ``-1`` if fixed.
        dofadr: ``(n,) int`` dof address of the same joint (y, z follow), ``-1`` if fixed.
        triangles: ``(m, 3) int`` corners; default those of ``native`` (required without it).
        name: membrane name, for :meth:`NativeForces.set_pressure`.
        pressure: initial follower pressure.
        mass_damping: ``(n,) float`` explicit damping ``alpha m_i`` of each vertex (N s/m; fixed ones
            ignored); ``None``: none.
        beta: Kelvin–Voigt coefficient (s, ``0``: none).
        strain: ``(kernels.KV_ROWS, m) float`` rest shape gradients and ``A t`` (needed for ``beta``).
        D: ``(3, 3) float`` plane-stress matrix (needed for ``beta``).
        parent: body id that takes the pressure's wrench; ``-1``: none (the parent does not move).
        rotation: ``(3, 3) float`` membrane axes in the parent frame (columns), for that wrench.
        center: ``(3,) float`` parent origin in the membrane frame, for that wrench.
        membrane: the :class:`msmtn_mj.runtime.membrane.Membrane` handle whose ``pressure`` drives this binding.
        implicit: a :class:`msmtn_mj.runtime.native.implicit.NativeImplicitStep` of ``native`` (its pattern, masses and
            options; each ``mjData`` gets its own history): the elastic forces and the mass damping are then
            integrated by backward Euler (``mass_damping`` must be ``None``); ``None``: explicit.
    """

    def __init__(self, native, base, qadr, dofadr, *, triangles=None, name="", pressure=0.0, mass_damping=None,
                 beta=0.0, strain=None, D=None, parent=-1, rotation=None, center=None, membrane=None,
                 implicit=None):  # fmt: skip
        self.native, self.name, self.membrane, self.implicit = native, str(name), membrane, implicit
        #: ``MjModel._address`` this binding was made for (``None``: not known, as for a hand-made binding).
        self.model_address = None
        if implicit is not None and (native is None or implicit.native is not native or mass_damping is not None):
            raise ValueError("an implicit binding needs its own native model and no explicit mass damping")
        self.base = np.ascontiguousarray(base, dtype=np.float64)
        n = native.n_vertices if native is not None else len(self.base)
        self.qadr = np.ascontiguousarray(qadr, dtype=np.int32)
        self.dofadr = np.ascontiguousarray(dofadr, dtype=np.int32)
        if self.base.shape != (n, 3) or self.qadr.shape != (n,) or self.dofadr.shape != (n,):
            raise ValueError(
                f"base, qadr, dofadr must be ({n}, 3), ({n},), ({n},); got {self.base.shape}, "
                f"{self.qadr.shape}, {self.dofadr.shape}"
            )
        if np.any((self.qadr < 0) != (self.dofadr < 0)):
            raise ValueError("qadr and dofadr must mark the same vertices as fixed (-1)")
        if triangles is None and native is None:
            raise ValueError("triangles are needed without a native model")
        tri = native.triangles if triangles is None else np.asarray(triangles).T
        self.triangles = np.ascontiguousarray(tri, dtype=np.int32)
        m = self.triangles.shape[1]
        if self.triangles.shape != (3, m) or (m and (self.triangles.min() < 0 or self.triangles.max() >= n)):
            raise ValueError(f"triangles must be (m, 3) indices below {n}, got shape {self.triangles.shape[::-1]}")
        if implicit is not None:
            if not np.array_equal(self.triangles, native.triangles):
                raise ValueError("an implicit binding's triangles must be its native model's")
            if not np.array_equal(implicit.sidx >= 0, self.dofadr >= 0):
                raise ValueError("an implicit binding's free vertices must be its step's (sidx >= 0 where dofadr >= 0)")
        self.pressure, self.beta, self.parent = _finite("pressure", pressure), float(beta), int(parent)
        if not self.beta >= 0.0:
            raise ValueError(f"beta must be >= 0, got {beta!r}")
        self.mass_damping = None if mass_damping is None else _array("mass_damping", mass_damping, (n,))
        self.strain = _array("strain", np.zeros((nk.KV_ROWS, m)) if strain is None else strain, (nk.KV_ROWS, m))
        self.D = _array("D", np.zeros((3, 3)) if D is None else D, (3, 3))
        self.rotation = _array("rotation", np.eye(3) if rotation is None else rotation, (3, 3))
        self.center = _array("center", np.zeros(3) if center is None else center, (3,))
        if self.beta > 0.0 and (strain is None or D is None):
            raise ValueError("beta > 0 needs strain and D")
        if self.beta > 0.0 and implicit is not None:
            raise ValueError(kelvin_voigt_refusal(self.name, self.beta))

    @property
    def kind(self) -> int:
        """Kernel kind, ``kernels.KIND_NONE`` without a native model."""
        return nk.KIND_NONE if self.native is None else self.native.kind


def _finite(name, value) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _array(name, a, shape) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite {shape} float array, got shape {arr.shape}")
    return arr


def rest_kinematics(membrane) -> StrainKinematics:
    """The strain kinematics about each triangle's rest shape: the step's CST tangent is taken about it.

    A pre-stressed membrane rests on its model's rest mesh (:func:`msmtn_mj.prestress.build_model`: the shrunk
    mesh of a uniform pre-stress, or a :class:`~msmtn_mj.elastic.triangle_rest.TriangleRest`'s exploded mesh,
    triangle ``e``'s corners ``3 e + a``), not on the given, tensioned one, whose strain is zero there and would drop
    the pre-stress's geometric stiffness from the tangent; otherwise :attr:`Membrane.kinematics`.
    """
    elastic = None if membrane.mujoco_flex else membrane.elastic
    model = elastic.inner if isinstance(elastic, TriangleRest) else elastic
    rest = getattr(model, "mesh", None)
    if rest is None or rest is membrane.mesh:
        return membrane.kinematics
    material = membrane.record.material
    return StrainKinematics(rest.vertices, rest.triangles, material.thickness, material.D)


def binding_from_membrane(model: mujoco.MjModel, membrane, *, native=None, implicit: bool = False,
                          **implicit_options) -> Binding:  # fmt: skip
    """The :class:`Binding` of a :class:`msmtn_mj.runtime.membrane.Membrane` (its ``Plan`` gives the dof mapping).

    Every term of :func:`msmtn_mj.runtime.membrane.membrane_step` is bound: the elastic forces (spring models; none
    for ``"mujoco-flex"``), the pressure (its current value, then driven by the handle), the Kelvin–Voigt
    damping and the explicit mass damping of a membrane with a flex.

    Args:
        model: the compiled model.
        membrane: the handle (built by :mod:`msmtn_mj.runtime.python.callback` for ``model``).
        native: the packed model; default from the record's spring model (its pre-stressed rest shape included).
        implicit: integrate the elastic forces and the mass damping by backward Euler
            (:mod:`msmtn_mj.runtime.native.implicit`); spring models only.
        **implicit_options: ``alpha`` (default: the membrane's mass damping), ``rtol``, ``max_newton`` of
            :class:`~msmtn_mj.runtime.native.implicit.NativeImplicitStep`.

    Raises:
        ValueError: for elastic models without a native kernel (the FEM ones, custom instances), or slide
            joints not along the membrane axes.
    """
    if getattr(membrane, "model_address", model._address) != model._address:
        raise ValueError(f"membrane {membrane.name!r} was built for another MjModel, not the model given")
    rec, plan = membrane.record, membrane.plan
    if membrane.mujoco_flex:  # "mujoco-flex": MuJoCo's flex has the elasticity and the strain damping
        native, beta = None, 0.0
    else:
        beta = rec.damping.strain
    if native is None and not membrane.mujoco_flex:
        if rec.model not in nk.KINDS and rec.model not in nk.FEM_KINDS:
            have = [*nk.KINDS, *nk.FEM_KINDS]
            raise ValueError(f"membrane {rec.name!r}: model {rec.model!r} has no native kernel, have {have}")
        elastic = build_model(rec.model, rec.mesh, rec.material, rec.prestress)
        if rec.model in nk.FEM_KINDS:  # "fem-rubber"
            native = NativeModel.from_hyperelastic(elastic)
        else:
            native = NativeModel.from_spring_model(elastic)
    body, joint, dof = plan.body, plan.joint, plan.dof
    qadr = model.jnt_qposadr[joint]
    if np.any(np.diff(qadr, axis=1) != 1) or np.any(np.diff(dof, axis=1) != 1):
        raise ValueError(f"membrane {rec.name!r}: a vertex's slide joints must have consecutive qpos and dofs")
    axis_err = np.abs(model.jnt_axis[joint] - np.eye(3)).max(initial=0.0)
    quat = model.body_quat[body]
    quat_err = np.minimum(np.abs(quat - rec.quat).max(axis=1), np.abs(quat + rec.quat).max(axis=1)).max(initial=0)
    if axis_err > 1e-12 or quat_err > 1e-12:
        raise ValueError(
            f"membrane {rec.name!r}: slide joints must lie along the membrane axes (joint axis error "
            f"{axis_err:.3g}, body orientation error {quat_err:.3g})"
        )
    n = rec.mesh.n_vertices
    base = plan.rest.copy()
    free_rest = (model.body_pos[body] - plan.offset) @ plan.rotation  # R^T (p - o), row-wise
    base[plan.free] = free_rest - model.qpos0[qadr]
    qa, da = np.full(n, -1), np.full(n, -1)
    qa[plan.free], da[plan.free] = qadr[:, 0], dof[:, 0]
    damping, step = None, None
    kin = membrane.kinematics
    if implicit:
        refuse_unsupported(model, membrane)
        known = ("alpha", "rtol", "max_newton", "solver", "max_rows")
        unknown = set(implicit_options) - set(known)
        if unknown:
            raise ValueError(f"unknown implicit options {sorted(unknown)}; have {', '.join(known)}")
        masses = np.zeros(n)
        masses[plan.free] = plan.mass
        options = {"alpha": plan.explicit_mass_damping, "vertices": plan.rest} | implicit_options
        step = ni.NativeImplicitStep(native, rest_kinematics(membrane), masses, plan.free, **options)
    elif plan.explicit_mass_damping > 0.0:
        damping = np.zeros(n)
        damping[plan.free] = plan.explicit_mass_damping * plan.mass
    binding = Binding(
        native, base, qa, da, triangles=rec.mesh.triangles, name=rec.name, pressure=membrane.pressure,
        mass_damping=damping, beta=beta, strain=nk.kv_table(kin), D=kin.D,
        parent=plan.parent if plan.parent_moves else -1, rotation=plan.rotation, center=-plan.rotation.T @ plan.offset,
        membrane=membrane, implicit=step,
    )  # fmt: skip
    binding.model_address = model._address
    return binding
