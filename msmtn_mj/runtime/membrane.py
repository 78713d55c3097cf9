"""Membrane handles on a compiled model: positions, energy, strain and the passive forces of one membrane.

:class:`Membrane` is the runtime handle of one membrane (from :func:`membranes_from_model`); :class:`Plan` its index
arrays on the compiled model. Per step, for every membrane of an installed model
(:mod:`msmtn_mj.runtime.python.callback`), :func:`membrane_step` (one function on arrays, the part a native kernel
replaces):

1. takes the membrane frame from its parent body (``xpos``, ``xmat``) and the placement, and the free vertex
   positions from ``xpos`` of their bodies, and expresses all vertices in the membrane frame (fixed ones are
   at rest there by definition);
2. evaluates the elastic model's ``forces``, the follower pressure and the Kelvin–Voigt damping of
   :mod:`msmtn_mj.damping` (velocities relative to the membrane frame, from the slide joints);
3. adds, to ``qfrc_passive``, each free vertex's world force projected on its slide joints' axes
   (``xaxis``), and returns the wrench of all vertex forces about the parent body, which the callback
   applies with ``mj_applyFT``. Vertex bodies are children of the parent, so a free vertex's Jacobian is
   its slide axes plus the parent's Jacobian at that point: the parent wrench carries the fixed vertices'
   reaction and that part of the free ones. For purely internal forces it nearly cancels. Mass-proportional
   damping, when MuJoCo cannot apply it (a flex), is added as explicit joint damping ``-alpha m_i qvel`` on
   the slide dofs: like MuJoCo's joint damping it acts between vertex and parent.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from msmtn_mj import validation, volume_law
from msmtn_mj.damping import StrainKinematics
from msmtn_mj.elastic import registry, tension_field
from msmtn_mj.loads import pressure_forces
from msmtn_mj.prestress import build_model
from msmtn_mj.runtime.python.host_forces import HostForces
from msmtn_mj.scene import spec as scene
from msmtn_mj.scene.contact import ContactReport, membrane_contact

_DAMPER = int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
#: The divergence guard evaluates the elastic energy every this many callback calls (it costs a force evaluation).
ENERGY_CHECK_EVERY = 25
VOLUME_CELLS = volume_law.VOLUME_CELLS  # the law-cell addresses a native callback reads, written by the setter


def elastic_model(name: str, mesh, material, prestress=None):
    """Build the elastic model ``name`` of :data:`msmtn_mj.elastic.registry.MODELS`, looked up when called.

    With a :class:`~msmtn_mj.prestress.Prestress`, ``mesh`` is the tensioned state
    (:func:`msmtn_mj.prestress.build_model`).
    """
    if prestress is not None:
        return build_model(name, mesh, material, prestress)
    return registry.build(name, mesh, material)


@dataclass
class Plan:
    """Index arrays and rest data of one membrane on one compiled model (what a native kernel needs).

    Attributes:
        rest: ``(n, 3) float`` rest vertices in the membrane frame.
        triangles: ``(m, 3) int``.
        free: ``(f,) int`` free vertex indices.
        body: ``(f,) int`` body id of each free vertex.
        joint: ``(f, 3) int`` joint ids of its slide joints.
        dof: ``(f, 3) int`` dof addresses of its slide joints.
        mass: ``(f,) float`` masses of the free vertices.
        parent: body id holding the membrane (0: world).
        parent_moves: whether the parent has dofs (else its wrench is dropped).
        offset: ``(3,) float`` membrane origin in the parent frame.
        rotation: ``(3, 3) float`` membrane axes in the parent frame (columns).
        explicit_mass_damping: ``alpha`` applied by the callback (with a flex; else 0, it is joint damping).
    """

    rest: np.ndarray
    triangles: np.ndarray
    free: np.ndarray
    body: np.ndarray
    joint: np.ndarray
    dof: np.ndarray
    mass: np.ndarray
    parent: int
    parent_moves: bool
    offset: np.ndarray
    rotation: np.ndarray
    explicit_mass_damping: float

    def dof_mass(self, model: mujoco.MjModel) -> np.ndarray:
        """``(f, 3) float`` the mass MuJoCo gives each free vertex dof: body mass plus armature."""
        return model.body_mass[self.body][:, None] + model.dof_armature[self.dof]


def membrane_frame(plan: Plan, xpos: np.ndarray, xmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World origin ``(3,)`` and axes ``(3, 3)`` (columns) of the membrane frame."""
    rp = xmat[plan.parent].reshape(3, 3)
    return xpos[plan.parent] + rp @ plan.offset, rp @ plan.rotation


def membrane_step(
    plan: Plan,
    xpos: np.ndarray,
    xmat: np.ndarray,
    xaxis: np.ndarray,
    qvel: np.ndarray,
    qfrc: np.ndarray,
    forces,
    pressure: float,
    beta: float,
    kinematics: StrainKinematics | None,
    pressure_forces=None,
    mass_damping: bool = True,
    elastic_wrench: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One membrane's passive forces: adds the slide-joint part to ``qfrc`` and returns the parent wrench.

    Args:
        plan: the membrane's :class:`Plan`.
        xpos: ``(nbody, 3)`` ``d.xpos``.
        xmat: ``(nbody, 9)`` ``d.xmat``.
        xaxis: ``(njnt, 3)`` ``d.xaxis``.
        qvel: ``(nv,)`` ``d.qvel``.
        qfrc: ``(nv,)`` accumulator (``d.qfrc_passive``), added to in place.
        forces: ``forces(x (n, 3)) -> (n, 3)`` elastic forces in the membrane frame, or ``None`` (MuJoCo's
            own flex supplies them).
        pressure: follower pressure.
        beta: Kelvin–Voigt coefficient (s).
        kinematics: strain kinematics of the mesh (needed when ``beta > 0``).
        pressure_forces: ``(x, triangles, p) -> (n, 3)``, needed when ``pressure != 0``.
        mass_damping: apply the plan's explicit mass damping (off when an implicit step already does).
        elastic_wrench: include ``forces`` in the parent wrench. Elastic forces are internal, so over all
            vertices (the fixed ones included) they add nothing; an implicit step's effective forces are zero
            at the fixed vertices and must be left out (``False``): the wrench is the pressure's then.

    Returns:
        ``(force, torque, point)`` world wrench on the parent body, ``None`` when there is nothing to apply.
    """
    origin, rot = membrane_frame(plan, xpos, xmat)
    x = plan.rest.copy()
    x[plan.free] = (xpos[plan.body] - origin) @ rot  # R^T (x_world - origin), row-wise
    f = np.zeros_like(x) if forces is None else np.asarray(forces(x), dtype=np.float64)
    f_wrench = f if elastic_wrench else np.zeros_like(x)
    if pressure != 0.0:
        fp = pressure_forces(x, plan.triangles, pressure)
        f, f_wrench = f + fp, f_wrench + fp
    if beta > 0.0:
        v = np.zeros_like(x)
        v[plan.free] = np.einsum("fjc,fj->fc", xaxis[plan.joint], qvel[plan.dof]) @ rot
        f = f + kinematics.kelvin_voigt_forces(x, v, beta)
    fw = f @ rot.T  # world forces, (n, 3)
    qfrc[plan.dof] += np.einsum("fjc,fc->fj", xaxis[plan.joint], fw[plan.free])
    if mass_damping and plan.explicit_mass_damping > 0.0:  # joint damping, explicit: vertex and parent
        qfrc[plan.dof] -= plan.explicit_mass_damping * plan.mass[:, None] * qvel[plan.dof]
    if not plan.parent_moves:
        return None
    xw = origin + x @ rot.T
    point = xpos[plan.parent]
    fw = f_wrench @ rot.T if not elastic_wrench else fw  # Kelvin-Voigt forces are internal too
    return fw.sum(axis=0), np.cross(xw - point, fw).sum(axis=0), point


class Membrane:
    """Runtime handle of one membrane on a compiled model.

    Args:
        model: the compiled ``MjModel``.
        record: its :class:`~msmtn_mj.scene.spec.MembraneSpec` (from :func:`~msmtn_mj.scene.spec.add_membrane` or
            :func:`~msmtn_mj.scene.spec.read_membranes`).
        elastic: elastic model instance; default ``record.elastic`` or, by name, :func:`elastic_model`
            (built on first use). ``"mujoco-flex"`` membranes have none: MuJoCo computes their elasticity.
    """

    def __init__(self, model: mujoco.MjModel, record: scene.MembraneSpec, *, elastic=None):
        self.record = record
        self.name = record.name
        self.mesh = record.mesh
        self.material = record.material
        self.damping = record.damping
        self.model_address = model._address
        self._elastic = elastic if elastic is not None else record.elastic
        if self._elastic is None and record.model == scene.CUSTOM_MODEL:
            raise ValueError(f"membrane {record.name!r} uses a custom model instance: pass it as elastic")
        self.pressure = record.pressure
        self._volume_control = None  # a msmtn_mj.volume_law law, evaluated on every call (volume_control)
        self._volume_host = None  # (timestep, implicit) while installed: a law set then is checked for them
        self.kinematics = StrainKinematics(
            record.mesh.vertices, record.mesh.triangles, record.material.thickness, record.material.D
        )
        self._pressure_forces = pressure_forces
        self.plan = self._plan(model, record)
        self.guard = None  # a DivergenceGuard while installed with guard=True
        self.implicit = None  # an ImplicitStep while installed with implicit=True (a template)
        self._implicit_steps = {}  # MjData address -> its own ImplicitStep
        self._row_dofs = None  # MuJoCo dof -> index into x.ravel(), for the implicit step's constraint rows
        self._calls = 0
        self._dt_limit = None  # the stable-timestep estimate, where known

    @staticmethod
    def _plan(model: mujoco.MjModel, rec: scene.MembraneSpec) -> Plan:
        parent = 0
        if rec.parent is not None:
            parent = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, rec.parent)
            if parent < 0:
                raise ValueError(f"membrane {rec.name!r}: parent body {rec.parent!r} not in the model")
        body = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in rec.bodies], dtype=int)
        if np.any(body < 0):
            raise ValueError(f"membrane {rec.name!r}: vertex body {rec.bodies[int(np.argmin(body))]!r} missing")
        body = body.reshape(-1)
        slide = int(mujoco.mjtJoint.mjJNT_SLIDE)
        for b in body:
            jadr = model.body_jntadr[b]
            if model.body_jntnum[b] != 3 or np.any(model.jnt_type[jadr : jadr + 3] != slide):
                raise ValueError(f"membrane {rec.name!r}: vertex body {b} must have exactly three slide joints")
            if model.body_parentid[b] != parent:
                raise ValueError(f"membrane {rec.name!r}: vertex body {b} is not a child of its parent body")
        joint = model.body_jntadr[body][:, None] + np.arange(3)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(rec.quat, dtype=np.float64))
        has_flex = rec.flex is not None
        return Plan(
            rest=np.ascontiguousarray(rec.mesh.vertices),
            triangles=rec.mesh.triangles,
            free=rec.free,
            body=body,
            joint=joint,
            dof=model.jnt_dofadr[joint],
            mass=model.body_mass[body].copy(),
            parent=parent,
            parent_moves=bool(model.body_weldid[parent] != 0),
            offset=np.asarray(rec.pos, dtype=np.float64),
            rotation=rot.reshape(3, 3),
            explicit_mass_damping=rec.damping.mass if has_flex else 0.0,
        )

    @property
    def mujoco_flex(self) -> bool:
        """Whether MuJoCo computes this membrane's elasticity (``model="mujoco-flex"``)."""
        return self.record.model == scene.FLEX_MODEL

    @property
    def elastic(self):
        """The elastic model (``energy``, ``forces``, ``tangent``, membrane frame); ``None`` if native."""
        if self._elastic is None and not self.mujoco_flex:
            self._elastic = elastic_model(self.record.model, self.mesh, self.material, self.record.prestress)
        return self._elastic

    @property
    def pressure(self) -> float:
        """Follower pressure, read by the callback on every call (settable while running)."""
        return self._pressure

    @pressure.setter
    def pressure(self, value: float) -> None:
        value = validation.finite_number("pressure", value)
        self._pressure = value
        for cell in getattr(self, "pressure_cells", ()):  # native callbacks running this membrane read these
            cell[0] = value

    @property
    def volume_control(self):
        """A volume law (:class:`~msmtn_mj.volume_law.GasLaw`, :class:`~msmtn_mj.volume_law.VolumeTarget`) or ``None``.

        With a law, both callbacks set the follower pressure from the enclosed volume on every call
        (:mod:`msmtn_mj.volume_law`); ``law.pressure`` and ``law.volume`` report the last evaluation. Settable while
        running.

        Raises:
            ValueError: the mesh is open with free boundary vertices, its rest volume is not positive, or the law
                cannot run with the installed step (checked at install, and here while installed).
        """
        return self._volume_control

    @volume_control.setter
    def volume_control(self, law) -> None:
        if law is not None:
            validation.instance_of("volume_control", law, volume_law._Law, "msmtn_mj.GasLaw or msmtn_mj.VolumeTarget")
            volume_law.check_mesh(self.mesh, self.plan.free, f"membrane {self.name!r}")
            if self._volume_host is not None:
                law.attach(self.mesh, self.plan, self._volume_host[0], implicit=self._volume_host[1],
                           name=f"membrane {self.name!r}")  # fmt: skip
        self._volume_control = law
        for cell in getattr(self, VOLUME_CELLS, ()):  # native callbacks running this membrane read these
            cell[0] = 0 if law is None else law.cells.ctypes.data

    def attach_volume_control(self, timestep: float | None, implicit: bool) -> None:
        """Check the law for an install at ``timestep`` (``None``: uninstalled), as the callbacks do on entering."""
        self._volume_host = None if timestep is None else (float(timestep), bool(implicit))
        if self._volume_control is not None and timestep is not None:
            self._volume_control.attach(self.mesh, self.plan, timestep, implicit=implicit,
                                        name=f"membrane {self.name!r}")  # fmt: skip

    def frame(self, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """World origin ``(3,)`` and axes ``(3, 3)`` (columns) of the membrane frame (after kinematics)."""
        return membrane_frame(self.plan, d.xpos, d.xmat)

    def positions(self, d: mujoco.MjData, *, frame: str = "world") -> np.ndarray:
        """``(n, 3) float`` vertex positions in the world (``frame="world"``) or the membrane frame."""
        origin, rot = self.frame(d)
        x = self.plan.rest.copy()
        x[self.plan.free] = (d.xpos[self.plan.body] - origin) @ rot
        if frame == "membrane":
            return x
        if frame != "world":
            raise ValueError(f"frame must be 'world' or 'membrane', got {frame!r}")
        return origin + x @ rot.T

    def displacements(self, d: mujoco.MjData) -> np.ndarray:
        """``(n, 3) float`` displacements from the rest mesh, in the membrane frame."""
        return self.positions(d, frame="membrane") - self.plan.rest

    def velocities(self, d: mujoco.MjData) -> np.ndarray:
        """``(n, 3) float`` vertex velocities relative to the membrane frame, in the membrane frame."""
        _, rot = self.frame(d)
        v = np.zeros_like(self.plan.rest)
        v[self.plan.free] = np.einsum("fjc,fj->fc", d.xaxis[self.plan.joint], d.qvel[self.plan.dof]) @ rot
        return v

    def known_forces(self, m: mujoco.MjModel, d: mujoco.MjData, host: HostForces | None = None) -> np.ndarray:
        """``(n, 3) float`` the host's forces on the vertices known at the passive stage, in the membrane frame.

        :func:`msmtn_mj.runtime.python.host_forces.known_forces` on the vertices' slide joints (0 at the fixed
        vertices); inside the passive callback, before this membrane's own forces are added (``host``: this call's, else
        evaluated).
        """
        _, rot = self.frame(d)
        q = (host or HostForces(m, d)).known
        if not np.all(np.isfinite(q[self.plan.dof])):
            raise RuntimeError("the host's forces on the vertices are not finite (a non-finite state)")
        f = np.zeros_like(self.plan.rest)
        f[self.plan.free] = np.einsum("fjc,fj->fc", d.xaxis[self.plan.joint], q[self.plan.dof]) @ rot
        return f

    def energy(self, d: mujoco.MjData) -> float:
        """Elastic energy; for ``"mujoco-flex"`` the StVK energy MuJoCo's membrane stores."""
        x = self.positions(d, frame="membrane")
        return self.kinematics.energy(x) if self.mujoco_flex else float(self.elastic.energy(x))

    def strain(self, d: mujoco.MjData) -> np.ndarray:
        """``(m, 3) float`` membrane Green strain per triangle, Voigt ``(xx, yy, 2 xy)``, membrane-aligned."""
        return self.kinematics.green_strain(self.positions(d, frame="membrane"))

    def stress(self, d: mujoco.MjData) -> np.ndarray:
        """``(m, 3) float`` second Piola–Kirchhoff stress ``D strain`` per triangle, Voigt ``(xx, yy, xy)``.

        Membrane-aligned triangle frames, see :mod:`msmtn_mj.damping`. With ``material.tension_field`` the relaxed
        stress (:func:`msmtn_mj.elastic.tension_field.relaxed_stress`: none across the wrinkles).
        """
        if self.record.material.tension_field:
            return tension_field.relaxed_stress(self.strain(d), self.record.material.D)
        return self.kinematics.stress(self.strain(d))

    def tension_state(self, d: mujoco.MjData) -> np.ndarray:
        """``(m,) int8`` per triangle: taut, wrinkled or slack (:data:`msmtn_mj.elastic.tension_field.TAUT`, ...).

        The wrinkled region: with ``material.tension_field``, where the membrane wrinkles (uniaxial tension) or is
        slack; without it, where the membrane carries compression it could not (it would wrinkle). Isotropic
        materials (``ValueError`` otherwise).
        """
        return tension_field.tension_state(self.strain(d), self.record.material.D)

    def contact_force(self, m: mujoco.MjModel, d: mujoco.MjData) -> ContactReport:
        """Contact forces on this membrane after ``mj_step``/``mj_forward``.

        As :func:`msmtn_mj.scene.contact.membrane_contact`.

        Returns:
            a :class:`~msmtn_mj.scene.contact.ContactReport`: ``vertex (n, 3)`` and ``total (3,)`` forces in the world
            frame, and the number of contacts.
        """
        if m._address != self.model_address:
            raise ValueError(f"membrane {self.name!r} was built for another MjModel")
        return membrane_contact(m, d, self)

    def spring_forces(self, d: mujoco.MjData):
        """Per-spring forces of spring models that expose ``spring_forces(x)``."""
        fn = getattr(self.elastic, "spring_forces", None)
        if fn is None:
            raise AttributeError(f"membrane {self.name!r}: model {self.record.model!r} has no spring_forces")
        return fn(self.positions(d, frame="membrane"))

    def step(self, m: mujoco.MjModel, d: mujoco.MjData, qfrc: np.ndarray, host: HostForces | None = None) -> None:
        """Add this membrane's passive forces to ``qfrc`` (``(nv,)``, normally ``d.qfrc_passive``).

        ``host``: the host's forces of this callback call, shared by its membranes (built here where not given).

        With a :attr:`guard` (installed by :func:`~msmtn_mj.runtime.install.install`), the state is checked first:
        non-finite or collapsed states raise :class:`~msmtn_mj.runtime.divergence.DivergenceError` before any NaN
        reaches MuJoCo, and the energy is checked every :data:`ENERGY_CHECK_EVERY` calls. With an
        :attr:`implicit` step, the elastic forces are replaced by the effective forces of a backward-Euler step
        (:mod:`msmtn_mj.runtime.python.implicit`).
        """
        forces = None if self.mujoco_flex else self.elastic.forces
        damped = not int(m.opt.disableflags) & _DAMPER  # mjDSBL_DAMPER: no membrane damping (runtime.host_settings)
        beta = 0.0 if self.mujoco_flex or not damped else self.damping.strain  # native: MuJoCo's own flex damping
        host = HostForces(m, d) if host is None else host
        x = None
        if self.guard is not None:  # also for "mujoco-flex" membranes, which need no forces from here
            x = self.positions(d, frame="membrane")
            self._calls += 1
            energy = None
            if self._calls % ENERGY_CHECK_EVERY == 0 and np.all(np.isfinite(x)):
                energy = self.kinematics.energy(x) if self.mujoco_flex else self.elastic.energy(x)
            self.guard.check(x, energy, d.time)
        if self._volume_control is not None:  # the pressure of the volume law, at this state
            x = self.positions(d, frame="membrane") if x is None else x
            try:
                self._pressure = self._volume_control.evaluate(x, self.plan.triangles)
            except RuntimeError as err:
                if self.guard is None:
                    raise
                self.guard.model_failed(x, d.time, err)
        if forces is None and self._pressure == 0.0 and (self.plan.explicit_mass_damping == 0.0 or not damped):
            self._check_forces(m, d, qfrc, host)
            return
        try:
            if self.implicit is not None:
                x = self.positions(d, frame="membrane") if x is None else x
                stepper = self._implicit_steps.get(d._address)
                if stepper is None or not stepper.follows(d.time, m.opt.timestep):
                    stepper = self._implicit_steps[d._address] = self._continued_step(m, d, x, stepper)
                negative = stepper.negative_energy_steps
                rows, dropped = self._constraint_rows(m, d)
                f_implicit = stepper.effective_forces(x, self.velocities(d), m.opt.timestep, time=d.time, rows=rows,
                                                      dropped=dropped, known=self.known_forces(m, d, host))  # fmt: skip
                if self.guard is not None and stepper.negative_energy_steps > negative:
                    raise RuntimeError(
                        "the implicit step ran away: its elastic energy fell below zero (MSMTN's energy has no "
                        "minimum near this state, a hard, uneven press); halve the timestep or soften the press"
                    )
                forces = lambda _x: f_implicit  # noqa: E731  (same positions: membrane_step recomputes them)
            wrench = membrane_step(
                self.plan, d.xpos, d.xmat, d.xaxis, d.qvel, qfrc, forces, self._pressure, beta, self.kinematics,
                self._pressure_forces, mass_damping=self.implicit is None and damped,  # implicit: inside its step
                elastic_wrench=self.implicit is None,
            )  # fmt: skip
        except (RuntimeError, np.linalg.LinAlgError) as err:  # the model cannot evaluate a wrecked state
            if self.guard is None:
                raise
            self.guard.model_failed(self.positions(d, frame="membrane"), d.time, err)
        if wrench is not None:
            force, torque, point = wrench
            mujoco.mj_applyFT(m, d, force, torque, np.array(point), self.plan.parent, qfrc)
        self._check_forces(m, d, qfrc, host)

    def _continued_step(self, m: mujoco.MjModel, d: mujoco.MjData, x: np.ndarray, own):
        """The implicit step for ``d``, whose time is not its own step's next: a copy of another one's.

        The implicit history belongs to one ``MjData`` (:mod:`msmtn_mj.runtime.python.implicit`); where ``d``'s state
        continues another ``MjData``'s run (``mj_copyData``), that step's history is copied; else ``own`` (which
        restarts by itself) or a fresh step.
        """
        v, h = self.velocities(d), m.opt.timestep
        for address, step in list(self._implicit_steps.items()):  # rollout threads add entries meanwhile
            if address != d._address and step.continued_by(x, v, d.time, h):
                out = step.copy()  # each MjData counts its own steps, as the native slots do
                if own is not None:
                    out.negative_energy_steps, out.held_rows = own.negative_energy_steps, own.held_rows
                    out.dropped_rows = own.dropped_rows
                return out
        return own if own is not None else self.implicit.fresh()

    def _constraint_rows(self, m: mujoco.MjModel, d: mujoco.MjData) -> tuple[np.ndarray, int]:
        """MuJoCo's constraint rows on this membrane this step, and how many were left out.

        For the implicit step (:mod:`msmtn_mj.runtime.python.implicit`, "Constraints"); the rows' dofs index the
        vertices' ``x.ravel()`` in the membrane frame, whose axes the slide joints follow.
        """
        from msmtn_mj.runtime.native.constraints import constraint_rows

        if self._row_dofs is None or len(self._row_dofs) != m.nv:  # once per model
            self._row_dofs = np.full(m.nv, -1)
            self._row_dofs[self.plan.dof.ravel()] = (3 * self.plan.free[:, None] + np.arange(3)).ravel()
        return constraint_rows(m, d, self._row_dofs)

    def _check_forces(self, m: mujoco.MjModel, d: mujoco.MjData, qfrc: np.ndarray, host: HostForces) -> None:
        """With a guard, check the passive forces on the vertices before MuJoCo sees them.

        A rollout would stop quietly on MuJoCo's own warning; for ``"mujoco-flex"`` MuJoCo's elastic forces are
        in ``qfrc`` already. A finger pressing a light vertex balances a force that alone would throw it far in a
        step, so the check takes the forces net of the previous step's constraint forces; a load the implicit
        step balances, net of the host's forces of this step (gravity, applied forces).
        """
        if self.guard is not None:  # net of the constraints' forces of the previous step, that hold them now
            net = qfrc[self.plan.dof] + d.qfrc_constraint[self.plan.dof] + host.applied[self.plan.dof]
            move = m.opt.timestep**2 * np.linalg.norm(net / self.plan.dof_mass(m), axis=1)
            self.guard.check_forces(self.plan.free, move, d.time)

    def qfrc(self, m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
        """``(nv,) float`` generalized forces this membrane adds to ``qfrc_passive`` in the current state."""
        qfrc = np.zeros(m.nv)
        self.step(m, d, qfrc)
        return qfrc


def membranes_from_model(model: mujoco.MjModel, *, models: dict | None = None) -> dict[str, Membrane]:
    """Handles of all membranes recorded in a compiled model.

    Args:
        model: compiled model.
        models: optional ``{membrane name: elastic model instance}``, required for membranes added with an
            instance, optional override otherwise.

    Returns:
        ``{name: Membrane}`` in the order the membranes were added.
    """
    validation.instance_of("model", model, mujoco.MjModel, "compiled mujoco.MjModel")
    models = models or {}
    records = scene.read_membranes(model)
    unknown = sorted(set(models) - set(records))
    if unknown:
        raise ValueError(f"models given for unknown membranes {unknown}, model has {sorted(records)}")
    for rec in records.values():
        scene.check_compiled(model, rec)  # nothing outside the membrane changed its physics
    return {name: Membrane(model, rec, elastic=models.get(name)) for name, rec in records.items()}


def _as_list(membranes) -> list[Membrane]:
    if isinstance(membranes, Membrane):
        return [membranes]
    if isinstance(membranes, dict):
        return list(membranes.values())
    return list(membranes)
