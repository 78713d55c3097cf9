"""Membranes in MuJoCo scenes: add them to an ``MjSpec``, read them back from a compiled model.

Layout of a membrane called ``name`` (all names prefixed by it):

- every **free** vertex ``i`` is a body ``{name}/v{i}``, a child of ``parent`` (the world when ``None``),
  placed at the vertex's rest position, its frame the membrane's placement frame, with three slide joints
  ``{name}/v{i}/x|y|z`` along the membrane's own axes (as MuJoCo's ``flexcomp`` does). ``qpos`` of a vertex is
  thus its displacement in the membrane frame, and a rigid motion of the parent carries the membrane along
  without straining it. Its mass is the lumped mass ``density * thickness * area / 3`` of each adjacent
  triangle; inertia is that of a small sphere (slide joints never rotate it).
- **fixed** vertices add no body and no dof: they are points of ``parent``, move with it and pass the
  membrane's reaction to it. Their lumped masses go to ``parent`` as one welded child body ``{name}/rim``
  (no joint; their total mass, centre of mass and full inertia, :mod:`msmtn_mj.scene.rim`), so the model's total
  mass is the host's plus the membrane's ``density t A``; none under the world, none with ``fixed_mass=False``.
- a ``flex`` (dim 2) over the vertex bodies (fixed vertices are flex vertices of the parent) when
  ``contact`` or ``visual`` is asked for, with MuJoCo's elasticity and edge constraints off, so MuJoCo collides
  and draws the membrane while the elasticity comes from :mod:`msmtn_mj.runtime.python.callback`.
  ``model="mujoco-flex"`` instead switches on MuJoCo's own Saint Venant–Kirchhoff membrane on that flex. Its contact
  parameters are a :class:`~msmtn_mj.scene.contact.Contact` (defaults tuned for light membrane vertices, see
  :mod:`msmtn_mj.scene.contact`).
- **isolation from the host**: every physics attribute of what is added is set explicitly (slide joints:
  no limits, range, armature, friction loss, stiffness, spring reference, margin, actuator gravity
  compensation; joint damping only as below; bodies: no gravity compensation, not mocap; the flex: every
  contact parameter), so a host model's ``<default>`` classes cannot change the membrane's physics.
  :func:`check_compiled` verifies the compiled model against the record (``<compiler settotalmass>`` or
  ``boundmass`` would rescale the vertex masses: that is refused with the reason).
- damping (:class:`~msmtn_mj.damping.Damping`): ``mass`` becomes slide-joint damping ``alpha m_i`` (implicit
  under MuJoCo's Euler and implicit integrators); MuJoCo refuses joint damping on flex vertex bodies, so with
  a flex the callback applies it instead, explicitly. ``strain`` is applied by the callback (for
  ``"mujoco-flex"`` it is the flex's own elasticity damping), ``edge`` is the flex's edge damping. A flex
  with neither edge nor elasticity damping makes MuJoCo warn at compile time that it "has no equality
  constraints or passive forces" (it cannot see the callback). Any nominal damping that would silence it
  switches MuJoCo's flex passive path on, which costs 60–80 % of a step (measured on 800 triangles), so
  :func:`silence_flex_warning` filters exactly that warning for each membrane flex instead, process-wide.
- the metadata (model, material, rest mesh, fixed vertices, parent, placement, damping, pressure, radius
  and, when they are not ``{name}/v{i}``, the vertex body names) as JSON in a custom text ``msmtn_mj/{name}``.
  JSON floats are exact (``to_xml`` writes numerics and body positions with 6 digits), so
  :func:`read_membranes` restores the exact rest geometry after compiling, and after a ``to_xml`` /
  ``MjSpec.from_string`` round trip; :func:`msmtn_mj.scene.mjcf.refresh` writes it back into a reloaded spec (vertex
  body poses, masses, inertias, joint damping, flex vertices), so that the reloaded scene steps like the original.

A membrane declared in MJCF (:mod:`msmtn_mj.scene.declaration`) is a flexcomp turned into this layout in place: its
vertex bodies keep the flexcomp's names (``{name}_{i}``), their joints are named ``{body}/x|y|z``.
:func:`msmtn_mj.scene.mjcf.set_model` switches a recorded membrane to another elastic model (``"mujoco-flex"``
included).

The record (:class:`MembraneSpec`, its JSON metadata, reading it back) is :mod:`msmtn_mj.scene.record`; its names
are importable from here too.
"""

from __future__ import annotations

import json
import math
import re
import warnings

import mujoco
import numpy as np

from msmtn_mj import prestress as _prestress
from msmtn_mj import validation
from msmtn_mj.damping import Damping
from msmtn_mj.elastic import registry
from msmtn_mj.material import Material, lumped_masses
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene import rim as _rim
from msmtn_mj.scene.arena import size_arena
from msmtn_mj.scene.contact import NO_CONTACT, Contact
from msmtn_mj.scene.record import (  # noqa: F401  (re-exported: the record's names, importable from here)
    CUSTOM_MODEL,
    FLEX_MODEL,
    METADATA_VERSION,
    MODEL_NAMES,
    TEXT_PREFIX,
    MembraneSpec,
    attached_names,
    attached_record,
    default_bodies,
    parse_metadata,
    read_membranes,
    recorded_membranes,
    renamed_record,
)

#: Default flex colour.
DEFAULT_RGBA = (0.35, 0.55, 0.85, 1.0)
#: Default flex radius (collision and drawing half-thickness) as a fraction of the mean edge length.
RADIUS_PER_EDGE = 0.05
#: MuJoCo's compile-time warning for a flex whose passive forces it cannot see (they come from the callback).
SPURIOUS_FLEX_WARNING = "flex '{}' is not rigid and has no equality constraints or passive forces"
#: Relative tolerance of :func:`check_compiled` on vertex masses: MuJoCo stores them as given, and a scene written
#: by ``to_xml`` (6 significant digits) and compiled without :func:`msmtn_mj.scene.mjcf.refresh` is off by up to 5e-6.
MASS_RTOL = 1e-5


def default_radius(mesh: Mesh) -> float:
    """Default flex radius: :data:`RADIUS_PER_EDGE` times the mean edge length."""
    edges = mesh.vertices[mesh.triangles] - mesh.vertices[np.roll(mesh.triangles, 1, axis=1)]
    return RADIUS_PER_EDGE * float(np.mean(np.linalg.norm(edges, axis=2)))


def known_models() -> tuple[str, ...]:
    """Names accepted for ``model``: :func:`msmtn_mj.elastic.registry.scene_models` (registered ones included)."""
    return registry.scene_models()


def check_model(model, material: Material) -> tuple[str, object | None]:
    """``(model name, instance or None)`` of a ``model`` argument.

    Raises:
        ValueError: an unknown name, or ``"mujoco-flex"`` with a material MuJoCo's flex cannot represent.
        TypeError: neither a name nor an object with ``forces(x)``.
    """
    name, elastic = validation.model_choice(model, known_models(), ("forces",), what="membrane model")
    if name is None:
        return CUSTOM_MODEL, elastic
    if name == FLEX_MODEL:
        if not material.is_isotropic:
            raise ValueError("model 'mujoco-flex' needs an isotropic material (MuJoCo's flex is isotropic)")
        if not 0.0 <= material.poisson < 0.5:
            raise ValueError(f"model 'mujoco-flex' needs 0 <= poisson < 0.5, got {material.poisson!r}")
        if material.tension_field:
            raise ValueError("model 'mujoco-flex' cannot honour tension_field=True (MuJoCo's flex carries compression)")
    return name, None


def check_prestress(prestress, model: str, mesh: Mesh, material: Material) -> _prestress.Prestress | None:
    """The :class:`~msmtn_mj.prestress.Prestress` of a ``prestress`` argument, checked against the membrane.

    Finds the rest shape once (:func:`msmtn_mj.prestress.rest_stretches`), so that a mesh or stress the model
    cannot take is refused before anything is built.

    Raises:
        ValueError: bad components, compression, a curved mesh, a model instance, or a stress the model cannot carry.
        TypeError: ``prestress`` is not a number, a sequence of numbers or a ``Prestress``.
    """
    prestress = _prestress.Prestress.coerce(prestress)
    if prestress is None:
        return None
    if model == CUSTOM_MODEL:
        raise ValueError("prestress needs a model name: a model instance carries its own rest shape")
    if model == FLEX_MODEL:
        _prestress.uniform_stretch(model, mesh, material, prestress)
    else:
        _prestress.rest_stretches(model, mesh, material, prestress)
    return prestress


def _flex_rest_mesh(rec: MembraneSpec) -> Mesh:
    """The rest mesh of a pre-tensioned ``"mujoco-flex"`` membrane (one stretch for all triangles: StVK)."""
    stretch = _prestress.uniform_stretch(rec.model, rec.mesh, rec.material, rec.prestress)
    return _prestress.rest_mesh(rec.mesh, stretch)


def apply_flex_prestress(model: mujoco.MjModel, rec: MembraneSpec) -> None:
    """Give the ``"mujoco-flex"`` flex of a pre-tensioned membrane its rest shape in a compiled ``model``, in place.

    MuJoCo's flex takes its rest edge lengths (``flexedge_length0``) and element stiffnesses (``flex_stiffness``)
    from the vertex positions it was compiled at, here the tensioned ones. They are replaced by those of the same
    flex compiled at the rest mesh (:func:`msmtn_mj.prestress.rest_mesh`), so the flex carries the pre-stress at
    the given positions. ``mj_setConst`` would recompute them from ``qpos0`` (undoing this).

    Raises:
        ValueError: the flex's edges are not those of the rest compile (it is not the membrane's flex).
    """
    if rec.model != FLEX_MODEL or rec.prestress is None:
        return
    rest = _flex_rest_mesh(rec)
    twin = mujoco.MjSpec()
    add_membrane(twin, rest, rec.material, name="msmtn_mj_prestress_rest", model=FLEX_MODEL, fixed=rec.fixed,
                 radius=rec.radius)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ref = twin.compile()
    fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, rec.flex)
    e0, ne = int(model.flex_edgeadr[fid]), int(model.flex_edgenum[fid])
    if ne != ref.nflexedge or not np.array_equal(model.flex_edge[e0 : e0 + ne], ref.flex_edge):
        raise ValueError(f"membrane {rec.name!r}: flex {rec.flex!r} does not have the membrane's edges")
    s0, size = int(model.flex_stiffnessadr[fid]), ref.flex_stiffness.size
    model.flexedge_length0[e0 : e0 + ne] = ref.flexedge_length0
    model.flex_stiffness[s0 : s0 + size] = ref.flex_stiffness


def _check_flex_prestress(model: mujoco.MjModel, rec: MembraneSpec) -> None:
    """ValueError unless a pre-tensioned ``"mujoco-flex"`` flex has its rest lengths (:func:`apply_flex_prestress`)."""
    if rec.model != FLEX_MODEL or rec.prestress is None:
        return
    rest = _flex_rest_mesh(rec)
    fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, rec.flex)
    e0, ne = int(model.flex_edgeadr[fid]), int(model.flex_edgenum[fid])
    edges = model.flex_edge[e0 : e0 + ne]
    want = np.linalg.norm(rest.vertices[edges[:, 1]] - rest.vertices[edges[:, 0]], axis=1)
    if not np.allclose(model.flexedge_length0[e0 : e0 + ne], want, rtol=1e-9, atol=0.0):
        raise ValueError(
            f"membrane {rec.name!r}: its 'mujoco-flex' flex was compiled without its pre-stressed rest shape; compile "
            "the spec with msmtn_mj.compile_spec (or load it with msmtn_mj.load), not spec.compile()"
        )


def _existing_names(spec: mujoco.MjSpec) -> tuple[set, set, set, set]:
    return (
        {b.name for b in spec.bodies},
        {j.name for j in spec.joints},
        {f.name for f in spec.flexes},
        {t.name for t in spec.texts},
    )


def add_membrane(
    spec: mujoco.MjSpec,
    mesh: Mesh,
    material: Material,
    *,
    name: str,
    model="msmtn",
    fixed=(),
    parent: str | None = None,
    pos=(0.0, 0.0, 0.0),
    quat=(1.0, 0.0, 0.0, 0.0),
    contact=False,
    visual: bool = False,
    damping=None,
    pressure: float = 0.0,
    rgba=DEFAULT_RGBA,
    radius: float | None = None,
    prestress=None,
    fixed_mass: bool = True,
) -> MembraneSpec:
    """Add a membrane to ``spec`` (see the module docstring for what is added).

    Everything is validated before the spec is touched (:mod:`msmtn_mj.validation`): on ``ValueError`` or
    ``TypeError`` it is unchanged.

    Args:
        spec: the spec to add to.
        mesh: rest mesh, in the membrane's own frame.
        material: membrane material.
        name: unique membrane name, prefix of its elements (no whitespace).
        model: elastic model name (:func:`known_models`), ``"mujoco-flex"`` for MuJoCo's native membrane, or
            an instance with ``forces(x)`` (then pass it again to
            :func:`msmtn_mj.runtime.membrane.membranes_from_model`).
        fixed: ``(k,) int`` indices of vertices held by ``parent`` (an integer array: floats and masks are refused).
        parent: name of the body that holds the fixed vertices and the membrane frame; ``None``: the world.
        pos: ``(3,)`` membrane frame origin in the parent frame.
        quat: ``(4,)`` membrane frame orientation in the parent frame (``w x y z``, normalised here).
        contact: add a colliding flex (MuJoCo's contact machinery): ``True`` for the defaults of
            :class:`~msmtn_mj.scene.contact.Contact` (tuned for light vertices at the spec's timestep), a
            :class:`~msmtn_mj.scene.contact.Contact` or a dict of its fields (``solref``, ``solimp``, ``friction``,
            ``condim``, ``margin``, ``gap``, ``priority``, ``contype``, ``conaffinity``, ``selfcollide``);
            ``False``: none.
        visual: add a flex that only draws the membrane (implied by ``contact`` and ``"mujoco-flex"``). With a
            flex, mass-proportional damping is explicit (MuJoCo refuses joint damping on flex vertex bodies).
        damping: ``None``, a number (mass-proportional ``alpha`` in 1/s) or a
            :class:`~msmtn_mj.damping.Damping`.
        pressure: initial follower pressure, settable later on the runtime handle.
        rgba: ``(4,)`` flex colour.
        radius: flex radius; default :data:`RADIUS_PER_EDGE` times the mean edge length.
        prestress: in-plane pre-tension; ``mesh`` is then the tensioned state, where the vertex bodies start
            and the fixed vertices are held, and the elastic model's rest shape is shrunk so that the membrane
            carries the pre-stress there (:mod:`msmtn_mj.prestress`): a number (isotropic Cauchy stress, Pa),
            ``(sxx, syy)`` or ``(sxx, syy, sxy)`` in the material frame (the membrane frame's x, y for a flat
            mesh in its xy plane), or a :class:`~msmtn_mj.prestress.Prestress` (``Prestress.stretch(1.01)`` for
            a pre-stretch). Flat meshes and model names only; tension only (principal stresses >= 0). For
            ``"mujoco-flex"`` the flex's rest shape is set when :func:`msmtn_mj.scene.mjcf.compile_spec` (or
            :func:`msmtn_mj.runtime.loading.load`) compiles the spec (:func:`apply_flex_prestress`); a plain
            ``spec.compile()`` leaves it unstressed, and :func:`check_compiled` refuses that model.
        fixed_mass: ``True``: the fixed vertices' lumped masses are carried by ``parent``, as its welded child body
            ``{name}/rim`` (:mod:`msmtn_mj.scene.rim`); ``False``: left out of the model (a robot whose own masses
            already count them). Nothing is added under the world either way.

    A scene grown past :data:`~msmtn_mj.scene.arena.SIZED_FROM_BODIES` bodies gets ``spec.memory`` sized for its
    bodies where it was left to MuJoCo's guess, which grows as their square (:mod:`msmtn_mj.scene.arena`).

    Returns:
        the :class:`MembraneSpec` record.
    """
    validation.instance_of("spec", spec, mujoco.MjSpec, "mujoco.MjSpec")
    validation.instance_of("mesh", mesh, Mesh, "msmtn_mj.Mesh")
    validation.instance_of("material", material, Material, "msmtn_mj.Material")
    if not isinstance(name, str) or not name or any(c.isspace() for c in name):
        raise ValueError(f"name must be a non-empty string without whitespace, got {name!r}")
    model_name, elastic = check_model(model, material)
    fixed_idx = validation.vertex_indices("fixed", fixed, mesh.n_vertices)
    if parent is not None and (not isinstance(parent, str) or spec.body(parent) is None):
        raise ValueError(f"parent body {parent!r} does not exist in the spec")
    pos = validation.finite_vector("pos", pos, 3)
    quat = validation.finite_vector("quat", quat, 4)
    if np.linalg.norm(quat) == 0.0:
        raise ValueError(f"quat must not be zero, got {quat.tolist()}")
    quat = quat / np.linalg.norm(quat)
    damping = Damping.coerce(damping)
    pressure = validation.finite_number("pressure", pressure)
    rgba = validation.finite_vector("rgba", rgba, 4)
    contact = Contact.coerce(contact)
    use_flex = bool(contact is not None or visual or model_name == FLEX_MODEL)
    if damping.edge > 0.0 and not use_flex:
        raise ValueError("damping edge needs a flex: pass contact=True or visual=True")
    if radius is not None:
        radius = validation.positive_number("radius", radius)
    radius = default_radius(mesh) if radius is None else float(radius)
    if contact is not None:
        contact = contact.resolved(radius)
    prestress = check_prestress(prestress, model_name, mesh, material)
    if not isinstance(fixed_mass, (bool, np.bool_)):
        raise TypeError(f"fixed_mass must be True or False, got {type(fixed_mass).__name__}")
    rim = _rim.rim_name(name, parent, lumped_masses(mesh, material)[fixed_idx], bool(fixed_mass))
    record = MembraneSpec.derived(
        name, model_name, mesh, material, fixed_idx, parent=parent, pos=pos, quat=quat,
        flex=name if use_flex else None, damping=damping, pressure=pressure, contact=contact is not None,
        elastic=elastic, radius=radius, contact_settings=contact, prestress=prestress, rim=rim,
    )  # fmt: skip
    empty = record.free[record.masses[record.free] <= 0.0]
    if empty.size:
        raise ValueError(f"free vertex {int(empty[0])} belongs to no triangle of positive area (zero mass)")
    check_vertex_bodies(record)
    body_names, joint_names, flex_names, text_names = _existing_names(spec)
    clash = [b for b in (*record.bodies, record.rim) if b in body_names]
    clash += [j for i in record.free for j in record.joints(i) if j in joint_names]
    if record.text_name in text_names or (use_flex and name in flex_names) or clash:
        raise ValueError(f"membrane name {name!r} is already used in the spec ({(clash or [name])[0]!r})")
    _build(spec, record, rgba)
    size_arena(spec)  # MuJoCo's guess of the arena grows as the square of the vertex bodies (scene/arena.py)
    return record


#: MuJoCo's ``mjMINVAL``: a moving body's mass and each principal inertia must exceed it, or compiling fails.
MJ_MINVAL = 1e-15


def check_vertex_bodies(rec: MembraneSpec, *, radius_is: str = "radius=") -> None:
    """Refuse a membrane whose vertex bodies MuJoCo would refuse (mass or inertia below :data:`MJ_MINVAL`).

    The nominal inertia ``0.4 m radius^2`` (slide joints never rotate a vertex body) is what fails first on small,
    fine or light membranes (a 1 cm, 20 x 20 patch of 0.2 mm rubber): the message gives the radius that passes.

    Raises:
        ValueError: naming the membrane, the body, its mass and inertia, and the fix.
    """
    masses = rec.masses[rec.free]
    if masses.size == 0:
        return
    k = int(np.argmin(masses))
    mass, radius = float(masses[k]), float(rec.radius)
    inertia = 0.4 * mass * radius**2
    if mass > MJ_MINVAL and inertia > MJ_MINVAL:
        return
    body = rec.bodies[k]
    where = f"membrane {rec.name!r}: vertex body {body!r} (mass {mass:.3g} kg, nominal inertia {inertia:.3g} kg m^2)"
    if not mass > MJ_MINVAL:
        raise ValueError(
            f"{where}: its mass is below MuJoCo's limit for moving bodies (mjMINVAL = {MJ_MINVAL:g}), so the model "
            "cannot compile; use a coarser mesh, a thicker or denser material, or fix that vertex"
        )
    needed = float(f"{1.01 * math.sqrt(MJ_MINVAL / (0.4 * mass)):.2g}")
    needed = needed if 0.4 * mass * needed**2 > MJ_MINVAL else needed * 1.1
    raise ValueError(
        f"{where}: the inertia 0.4 m radius^2 is below MuJoCo's limit for moving bodies (mjMINVAL = {MJ_MINVAL:g}) "
        f"with radius {radius:.3g} m, so the model cannot compile; pass {radius_is}{needed:.2g} or more (the "
        "radius only sets this nominal inertia, which slide joints never use, and the flex's contact thickness)"
    )


def placed_vertices(rec: MembraneSpec) -> np.ndarray:
    """``(n, 3) float`` rest vertices in the parent frame: ``pos + R(quat) v``, as the spec places them."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, rec.quat)
    return rec.pos + rec.mesh.vertices @ rot.reshape(3, 3).T


def configure_vertex_body(body, rec: MembraneSpec, i: int, placed: np.ndarray) -> None:
    """Give the body of free vertex ``i`` (with its three slide joints) the layout's pose, mass and damping.

    Args:
        body: the ``MjsBody``; its first three joints are its slide joints.
        rec: the membrane record.
        i: the free vertex index.
        placed: ``(3,) float`` its rest position in the parent frame.
    """
    mass = float(rec.masses[i])
    body.pos = placed
    body.quat = rec.quat
    body.mass = mass
    body.ipos = np.zeros(3)
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    body.inertia = np.full(3, 0.4 * mass * float(rec.radius) ** 2)
    body.explicitinertial = True
    body.gravcomp = 0.0
    body.mocap = False
    joint_damping = 0.0 if rec.flex else rec.damping.mass  # MuJoCo refuses joint damping on flex bodies
    for axis, joint in zip(np.eye(3), body.joints):
        configure_slide_joint(joint, axis, joint_damping * mass)


def configure_slide_joint(joint, axis: np.ndarray, damping: float) -> None:
    """Set every physics attribute of a vertex slide joint, so that no ``<default>`` class reaches it.

    Args:
        joint: the ``MjsJoint``.
        axis: ``(3,) float`` its axis in the vertex body's frame.
        damping: its linear damping (N s/m).
    """
    joint.type = mujoco.mjtJoint.mjJNT_SLIDE
    joint.axis = axis
    joint.pos = np.zeros(3)
    joint.ref = 0.0
    joint.damping = [damping, 0.0, 0.0]
    joint.stiffness = [0.0, 0.0, 0.0]
    joint.springref = 0.0
    joint.springdamper = [0.0, 0.0]
    joint.armature = 0.0
    joint.frictionloss = 0.0
    joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    joint.range = [0.0, 0.0]
    joint.margin = 0.0
    joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    joint.actgravcomp = False


def configure_flex(flex, rec: MembraneSpec, placed: np.ndarray) -> None:
    """Point ``flex`` at the membrane's vertices and set its elasticity by model (off unless native).

    Sets its contact parameters from ``rec.contact_settings`` (none: ``rec.contact`` false), leaves radius and
    drawing attributes alone.
    """
    owner = np.full(rec.mesh.n_vertices, "world" if rec.parent is None else rec.parent, dtype=object)
    owner[rec.free] = rec.bodies
    local = placed.copy()
    local[rec.free] = 0.0
    flex.dim = 2
    flex.vertbody = [str(b) for b in owner]
    flex.vert = local.ravel()
    flex.elem = rec.mesh.triangles.ravel()
    flex.edgedamping = rec.damping.edge
    flex.edgestiffness = 0.0
    native = rec.model == FLEX_MODEL
    flex.young = rec.material.young if native else 0.0
    flex.poisson = rec.material.poisson if native else 0.0
    flex.thickness = rec.material.thickness if native else -1.0
    flex.elastic2d = 2 if native else 0  # 2: "stretch", the membrane part only
    flex.damping = rec.damping.strain if native else 0.0
    silence_flex_warning(flex.name)
    if rec.contact_settings is not None:
        rec.contact_settings.apply(flex)
    elif not rec.contact:
        NO_CONTACT.resolved(1.0).apply(flex)


def silence_flex_warning(name: str) -> None:
    """Filter MuJoCo's "no equality constraints or passive forces" ``UserWarning`` for the membrane flex ``name``.

    The callback supplies that flex's passive forces, which MuJoCo's compiler cannot see; every other warning,
    and this one for any other flex, still passes. A process-wide filter (``warnings.filterwarnings`` keeps one
    copy per pattern); :func:`msmtn_mj.scene.mjcf.compile_spec` adds it again for every membrane it compiles, so a
    ``warnings.catch_warnings`` block that reset the filters in between does not bring the warning back there.
    """
    warnings.filterwarnings("ignore", message=re.escape(SPURIOUS_FLEX_WARNING.format(name)), category=UserWarning)


def add_flex(spec: mujoco.MjSpec, rec: MembraneSpec, rgba, placed: np.ndarray) -> None:
    """Add the flex ``rec.flex`` of a membrane: radius, colour, contact by ``rec.contact_settings``."""
    flex = spec.add_flex(name=rec.flex)
    flex.radius = float(rec.radius)
    flex.rgba = rgba
    flex.group = 0
    configure_flex(flex, rec, placed)


def _build(spec: mujoco.MjSpec, rec: MembraneSpec, rgba: np.ndarray) -> None:
    holder = spec.worldbody if rec.parent is None else spec.body(rec.parent)
    placed = placed_vertices(rec)
    for i, body_name in zip(rec.free, rec.bodies):
        body = holder.add_body(name=body_name)
        for joint_name in rec.joints(i):
            body.add_joint(name=joint_name, type=mujoco.mjtJoint.mjJNT_SLIDE)
        configure_vertex_body(body, rec, i, placed[i])
    if rec.rim is not None:
        _rim.configure_rim_body(holder.add_body(name=rec.rim), rec)
    if rec.flex:
        add_flex(spec, rec, rgba, placed)
    spec.add_text(name=rec.text_name, data=json.dumps(rec.metadata()))


def check_compiled(model: mujoco.MjModel, rec: MembraneSpec) -> None:
    """Refuse a compiled model in which something outside the membrane changed its physics.

    Checks the free vertices' bodies and slide joints against the layout (and the rim body,
    :func:`msmtn_mj.scene.rim.check_rim`): masses (``<compiler settotalmass>``,
    ``boundmass`` rescale them), no gravity compensation, and joints without limits, armature, friction loss,
    stiffness or margin (set explicitly by :func:`configure_slide_joint`; a model edited after compiling can
    still change them).

    A pre-tensioned ``"mujoco-flex"`` membrane must have its flex's rest shape (:func:`apply_flex_prestress`).

    Raises:
        ValueError: naming the membrane, the vertex, the attribute and the likely cause.
    """
    _check_flex_prestress(model, rec)
    _rim.check_rim(model, rec, MASS_RTOL)
    body = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in rec.bodies], dtype=int)
    if np.any(body < 0):
        raise ValueError(f"membrane {rec.name!r}: vertex body {rec.bodies[int(np.argmin(body))]!r} missing")
    mass = model.body_mass[body]
    bad = np.flatnonzero(np.abs(mass - rec.masses[rec.free]) > MASS_RTOL * rec.masses[rec.free])
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"membrane {rec.name!r}: vertex {int(rec.free[i])} has mass {mass[i]:.6g} in the model, its lumped mass "
            f"is {rec.masses[rec.free[i]]:.6g} (a <compiler settotalmass> or boundmass rescales the vertex bodies: "
            "remove it, or set the robot's masses on its own bodies)"
        )
    joint = (model.body_jntadr[body][:, None] + np.arange(3)).ravel()
    dof = model.jnt_dofadr[joint]
    checks = (
        ("gravity compensation", model.body_gravcomp[body], "body gravcomp"),
        ("a joint limit", model.jnt_limited[joint], "joint limited/range"),
        ("armature", model.dof_armature[dof], "joint armature"),
        ("friction loss", model.dof_frictionloss[dof], "joint frictionloss"),
        ("joint stiffness", model.jnt_stiffness[joint], "joint stiffness"),
        ("a joint margin", model.jnt_margin[joint], "joint margin"),
    )
    for what, values, attribute in checks:
        values = np.asarray(values).reshape(len(values), -1)
        hit = np.flatnonzero(np.any(values != 0, axis=1))
        if hit.size:
            k = int(hit[0]) // (1 if len(values) == len(body) else 3)
            raise ValueError(
                f"membrane {rec.name!r}: vertex {int(rec.free[k])} has {what} in the model ({attribute}); the "
                "membrane layout sets none, so the model was edited after it was built"
            )
