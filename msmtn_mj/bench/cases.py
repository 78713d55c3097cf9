"""What ``msmtn-mj bench`` runs: the cases (meshes and loads), the FEM reference, and each model in MuJoCo.

A **case** is a membrane held along its whole boundary under a uniform dead load: the paper's square
(unit square, ``E = 80000``, ``nu = 0.4``, ``t = 0.001``, total mass 0.01) under gravity, and an unstructured
disk (:meth:`~msmtn_mj.mesh.Mesh.disk`) under the nodal loads of a uniform pressure on its rest mesh
(``p A / 3`` per vertex and triangle). Both are applied through ``opt.gravity``: with lumped masses
``rho t A / 3`` gravity *is* that nodal load, for every model alike (MuJoCo's flex has no pressure load).

A **variant** is one model with one integrator: the spring models through the native callback
(:func:`msmtn_mj.runtime.native.install_native`), ``msmtn-implicit`` (MSMTN with the backward-Euler effective forces of
:mod:`msmtn_mj.runtime.native.implicit`, in the same native callback), and MuJoCo's own flex membrane under ``euler``
and ``discrete``. Every variant gets the same mass-proportional damping
:data:`DAMPING`: joint damping, which MuJoCo's Euler and ``discrete`` integrate implicitly (set on the compiled
model: MuJoCo refuses it on flex vertex bodies at compile time, not at run time), and for ``msmtn-implicit``
the implicit step's own ``alpha`` instead.
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np

from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.prestress import Prestress, build_model
from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.runtime.native import NativeModel, binding_from_membrane, install_native
from msmtn_mj.runtime.native.kernels import FEM_KINDS
from msmtn_mj.scene.mjcf import compile_spec
from msmtn_mj.scene.spec import add_membrane, lumped_masses
from msmtn_mj.statics import solve_static

#: The paper's square-membrane material: density 10 gives the unit square a mass of 0.01.
MATERIAL = Material(80000.0, 0.4, 0.001, 10.0)
#: Mass-proportional damping, 1/s: about twice the lowest frequency of the loaded square (36 rad/s from a dense
#: eigen solve of the FEM tangent at its static solution), so the slowest mode is about critically damped.
DAMPING = 70.0
#: Load of the square: gravity, m/s^2 (a dead load of ``rho t g = 0.098`` Pa).
GRAVITY = 9.81
#: Disk radius and the uniform pressure (Pa) whose rest-mesh nodal loads it carries.
DISK_RADIUS, DISK_PRESSURE = 0.5, 0.2
#: MjData arena of every model: MuJoCo's default grows ~ nv^2 without contacts (gigabytes at 20,000 triangles).
ARENA_BYTES = 256 * 2**20
#: MuJoCo's default timestep, s.
DEFAULT_DT = 2e-3
#: Square sizes (triangles) and disk edge lengths.
QUICK_SQUARES, FULL_SQUARES = (200, 2_048), (200, 2_048, 20_000)
QUICK_DISKS, FULL_DISKS = (0.1,), (0.1, 0.025)


@dataclass(frozen=True, eq=False)
class Case:
    """A membrane, its held vertices and its uniform dead load (as gravity).

    Attributes:
        name: ``square-<triangles>`` or ``disk-<triangles>``.
        mesh: rest mesh.
        fixed: ``(k,) int`` held vertices (the boundary).
        gravity: m/s^2 along ``-z``: the nodal load of vertex ``i`` is ``-gravity m_i``.
        centre: the vertex nearest the centre (its deflection is reported too).
        prestress: in-plane pre-tension of ``mesh`` (the tensioned state; :mod:`msmtn_mj.prestress`), for every
            model alike; ``None``: none.
        material: the membrane's material (default :data:`MATERIAL`; a ``Material.rubber`` for the rubber cases).
        pressure: follower pressure, ``p > 0`` along ``+z`` (native variants only: MuJoCo's flex has none).
    """

    name: str
    mesh: Mesh
    fixed: np.ndarray
    gravity: float
    centre: int
    prestress: object = None
    material: Material = MATERIAL
    pressure: float = 0.0

    @property
    def triangles(self) -> int:
        """Number of triangles."""
        return self.mesh.n_triangles

    def loads(self) -> np.ndarray:
        """``(n, 3) float`` nodal loads: ``-gravity`` times the lumped masses, along z."""
        out = np.zeros((self.mesh.n_vertices, 3))
        out[:, 2] = -self.gravity * lumped_masses(self.mesh, self.material)
        return out


def cells_for(triangles: int) -> int:
    """Cells per side of a square grid with about ``triangles`` triangles (2 per cell)."""
    return max(1, round(np.sqrt(triangles / 2)))


def square_case(triangles: int) -> Case:
    """The paper's unit square of about ``triangles`` triangles, edges held, under gravity."""
    n = cells_for(triangles)
    mesh = Mesh.grid(1.0, 1.0, n, n)
    return Case(f"square-{mesh.n_triangles}", mesh, mesh.boundary_vertices(), GRAVITY, mesh.vertex_nearest((0, 0)))


def disk_case(h: float) -> Case:
    """The unstructured disk of edge length about ``h``, rim held, under :data:`DISK_PRESSURE` as nodal loads."""
    mesh = Mesh.disk(DISK_RADIUS, h)
    return Case(f"disk-{mesh.n_triangles}", mesh, mesh.boundary_vertices(), DISK_PRESSURE / MATERIAL.areal_density, 0)


def cases(quick: bool) -> list[Case]:
    """The bench's cases: squares of :data:`QUICK_SQUARES` or :data:`FULL_SQUARES` triangles, then disks."""
    squares, disks = (QUICK_SQUARES, QUICK_DISKS) if quick else (FULL_SQUARES, FULL_DISKS)
    return [square_case(t) for t in squares] + [disk_case(h) for h in disks]


def fem_reference(case: Case) -> np.ndarray:
    """``(n, 3) float`` displacements of the converged StVK FEM static solution (``solve_static(model="fem")``)."""
    return solve_static(case.mesh, case.material, fixed=case.fixed, loads=case.loads(), model="fem",
                        prestress=case.prestress, pressure=case.pressure)  # fmt: skip


#: A variant's model name ending in this runs the native backward-Euler step of the model before it.
IMPLICIT_SUFFIX = "-implicit"


@dataclass(frozen=True)
class Variant:
    """One model under one integrator.

    Attributes:
        model: a model with a native kernel (a spring model, ``"fem-rubber"``), the same with ``-implicit``
            (``"msmtn-implicit"``: backward Euler in the native callback) or ``"mujoco-flex"``.
        integrator: ``"euler"`` or ``"discrete"`` (MuJoCo's ``mjINT_DISCRETE``).
        solver: the implicit step's linear solver (:mod:`msmtn_mj.runtime.native.linear`; ``"auto"`` by size).
    """

    model: str
    integrator: str = "euler"
    solver: str = "auto"

    @property
    def callback(self) -> str:
        """``"native"`` (numba cfunc) or ``"none"`` (MuJoCo's flex)."""
        return "none" if self.model == "mujoco-flex" else "native"

    @property
    def implicit(self) -> bool:
        """Whether the native callback integrates the membrane by backward Euler (``msmtn-implicit``)."""
        return self.model.endswith(IMPLICIT_SUFFIX)

    @property
    def elastic(self) -> str:
        """The elastic model's name (``"msmtn"`` for ``"msmtn-implicit"``)."""
        return self.model.removesuffix(IMPLICIT_SUFFIX)

    @property
    def unconditional(self) -> bool:
        """Whether it is expected stable at any timestep (then also measured at :data:`DEFAULT_DT`)."""
        return self.implicit or (self.model == "mujoco-flex" and self.integrator == "discrete")

    @property
    def label(self) -> str:
        """``model/integrator`` (``/solver`` when one is named)."""
        return f"{self.model}/{self.integrator}" + ("" if self.solver == "auto" else f"/{self.solver}")


VARIANTS = (
    Variant("vangelder"),
    Variant("lloyd"),
    Variant("msmtn"),
    Variant("msmtn-classic"),
    Variant("msmtn-linear"),
    Variant("msmtn-implicit"),
    Variant("mujoco-flex"),
    Variant("mujoco-flex", "discrete"),
)


@contextlib.contextmanager
def passive_callback(fn):
    """Install ``fn`` (``None``: no callback) as MuJoCo's passive callback; restore the previous one on exit."""
    previous = mujoco.get_mjcb_passive()
    mujoco.set_mjcb_passive(fn)
    try:
        yield
    finally:
        mujoco.set_mjcb_passive(previous)


@dataclass(eq=False)
class Scene:
    """One variant on one case, compiled, with its data and the addresses of its vertices.

    Attributes:
        case: the case.
        variant: the variant.
        model: its own ``MjModel`` (a copy: native contexts are keyed by the model).
        data: its ``MjData``.
        free: ``(f,) int`` free vertices.
        qadr: ``(f, 3) int`` qpos addresses of their slide joints.
        dof: ``(f, 3) int`` their dof addresses.
        dof_mass: ``(f, 3) float`` their masses.
        binding: the native callback's binding (native variants), else ``None``.
        installed: the :class:`~msmtn_mj.runtime.native.NativeForces` of the last :meth:`forces` (native variants).
    """

    case: Case
    variant: Variant
    model: mujoco.MjModel
    data: mujoco.MjData
    free: np.ndarray
    qadr: np.ndarray
    dof: np.ndarray
    dof_mass: np.ndarray
    binding: object | None = None
    installed: object | None = field(default=None, repr=False)

    def forces(self):
        """Context manager in which MuJoCo steps this scene with its membrane forces and nothing else."""
        if self.variant.callback == "native":
            stack = contextlib.ExitStack()
            stack.enter_context(passive_callback(None))
            self.installed = stack.enter_context(install_native(self.model, [self.binding], check_timestep=False))
            return stack
        return passive_callback(None)  # MuJoCo's flex

    def displacements(self) -> np.ndarray:
        """``(n, 3) float`` displacements of all vertices (zero at the held ones)."""
        u = np.zeros((self.case.mesh.n_vertices, 3))
        u[self.free] = self.data.qpos[self.qadr]
        return u


def _compile(case: Case, model: str) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.memory = ARENA_BYTES
    add_membrane(spec, case.mesh, case.material, name="m", model=model, fixed=case.fixed, prestress=case.prestress)
    with warnings.catch_warnings():
        # MuJoCo's spurious "flex 'm' is not rigid and has no ... passive forces" at zero flex damping.
        warnings.filterwarnings("ignore", message="flex 'm' is not rigid")
        # compile_spec gives a pre-tensioned "mujoco-flex" its rest shape
        return spec.compile() if case.prestress is None else compile_spec(spec)


def build_scenes(case: Case, variants=VARIANTS, *, damping: float = DAMPING) -> list[Scene]:
    """A :class:`Scene` per variant; one compile for the spring models, one for the flex, copied per variant."""
    compiled = {}
    out = []
    for v in variants:
        kind = "mujoco-flex" if v.model == "mujoco-flex" else "msmtn"
        if kind not in compiled:
            compiled[kind] = _compile(case, kind)
        m = copy.copy(compiled[kind])
        m.opt.integrator = int(getattr(mujoco.mjtIntegrator, f"mjINT_{v.integrator.upper()}"))
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)  # a blow-up shows as NaN, not a reset
        mem = membranes_from_model(m)["m"]
        plan = mem.plan
        dof_mass = np.repeat(plan.mass[:, None], 3, axis=1)
        m.dof_damping[plan.dof] = 0.0 if v.implicit else damping * dof_mass
        sc = Scene(case, v, m, mujoco.MjData(m), plan.free, m.jnt_qposadr[plan.joint], plan.dof, dof_mass)
        if v.callback == "native":
            elastic = build_model(v.elastic, case.mesh, case.material, Prestress.coerce(case.prestress))
            native = (NativeModel.from_hyperelastic(elastic) if v.elastic in FEM_KINDS
                      else NativeModel.from_spring_model(elastic))  # fmt: skip
            options = {"implicit": True, "alpha": damping, "solver": v.solver} if v.implicit else {}
            sc.binding = binding_from_membrane(m, mem, native=native, **options)
        out.append(sc)
    return out
