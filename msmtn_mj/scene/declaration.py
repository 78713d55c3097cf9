r"""The MJCF declaration of a membrane: a custom text ``msmtn:NAME`` on a 2D flex, and :func:`declare`.

A membrane is declared in MJCF by a 2D flex (normally a ``<flexcomp>``) and a custom text naming it:

.. code-block:: xml

   <body name="frame">
     <flexcomp name="drum" type="grid" dim="2" count="11 11 1" spacing="0.1 0.1 1" radius="0.005">
       <edge damping="1e-5"/>
     </flexcomp>
   </body>
   ...
   <custom>
     <text name="msmtn:drum" data="model=msmtn young=80000 poisson=0.4 thickness=0.001 density=10
                                   fixed=boundary damping_mass=30"/>
   </custom>

``data`` is whitespace-separated ``key=value`` fields (no spaces inside a field, lists comma-separated):

=================  =====================================================================================
``model``          elastic model (default ``msmtn``): ``msmtn``, ``msmtn-classic``, ``msmtn-linear``, ``vangelder``,
                   ``lloyd``, ``fem``, ``fem-linear``, ``fem-neohookean`` (the callback) or ``mujoco-flex``
                   (MuJoCo's own StVK membrane)
``young``          Young's modulus (Pa); default the flexcomp's ``<elasticity young=>``
``poisson``        Poisson ratio; default the flexcomp's ``<elasticity poisson=>``
``orthotropic``    ``E1,E2,G12,NU12[,ANGLE]`` instead of young/poisson, fibre ``ANGLE`` in radians from the
                   membrane frame's x axis
``thickness``      thickness (m); default the flexcomp's ``<elasticity thickness=>``
``density``        mass density (kg/m^3) -- or ``mass``: the membrane's total mass (kg); one is required
``fixed``          vertex indices and/or ``boundary`` (all boundary vertices), e.g. ``fixed=boundary`` or
                   ``fixed=0,10,110``; the flexcomp's ``<pin>`` points are always fixed
``fixed_mass``     ``true`` (default) or ``1``: the fixed vertices' lumped masses are carried by the parent body
                   (a welded child body ``{name}/rim``, :mod:`msmtn_mj.scene.rim`); ``false`` or ``0``: left
                   out (the robot's own masses already count them)
``pos``, ``quat``  membrane frame in the parent body's frame (default ``0,0,0`` and ``1,0,0,0``); the rest
                   mesh is the flex's points expressed in it. Give the flexcomp's own ``pos``/``quat`` to
                   have the mesh in the flexcomp's point coordinates (the frame of an orthotropic fibre
                   angle, of :meth:`Membrane.displacements`, of :func:`msmtn_mj.statics.solve_static` loads)
``damping_mass``   mass-proportional damping ``alpha`` (1/s), explicit (the membrane has a flex)
``damping_strain`` Kelvin--Voigt ``beta`` (s); default the flexcomp's ``<elasticity damping=>``
``damping_edge``   flex edge damping (N s/m); default the flexcomp's ``<edge damping=>``
``pressure``       initial follower pressure (Pa), settable at run time on the handle
``tension_field``  ``true`` or ``1``: the membrane wrinkles instead of carrying compression
                   (:mod:`msmtn_mj.elastic.tension_field`; isotropic materials, models ``msmtn`` and ``fem``)
``prestress``      in-plane pre-tension of the flex as given (the tensioned state), Cauchy stress in Pa:
                   ``S`` (isotropic), ``SXX,SYY`` or ``SXX,SYY,SXY`` in the material frame (the membrane
                   frame's x, y for a flat mesh in its xy plane); the rest shape is shrunk so that the
                   membrane carries it there (:mod:`msmtn_mj.prestress`); flat meshes, tension only
``prestretch``     instead of ``prestress``: the stretch from rest to the flex as given, ``L`` (isotropic),
                   ``LXX,LYY`` or ``UXX,UYY,UXY`` (principal stretches >= 1)
``contact_KEY``    contact parameter ``KEY`` of :class:`msmtn_mj.scene.contact.Contact` (``solref``, ``solimp``,
                   ``friction``, ``condim``, ``margin``, ``gap``, ``priority``, ``contype``, ``conaffinity``,
                   ``selfcollide``), e.g. ``contact_solref=0.004,1``; overrides the flexcomp's ``<contact>``
=================  =====================================================================================

**Contact.** A declared flex keeps the contact attributes its ``<contact>`` element sets, except those left at
MuJoCo's defaults (``solref="0.02 1"``, ``solimp="0.9 0.95 0.001 0.5 2"``, ``priority="0"``,
``selfcollide="auto"``): those take :class:`msmtn_mj.scene.contact.Contact`'s defaults, tuned for light membrane
vertices whatever the timestep. ``contact_*`` fields override both. Every parameter is then written explicitly.

:func:`declare` (which :func:`msmtn_mj.scene.mjcf.prepare` calls for every declaration) turns a declared flex
into the layout of :mod:`msmtn_mj.scene.spec` **in place**, so the body order, names and every reference to the
flex stay as written: the vertex bodies get lumped masses ``density t A / 3``, the layout's nominal inertia
and their rest pose, their joints are named ``{body}/x|y|z``, vertices fixed by ``fixed=`` lose their body
and become points of the parent, whose welded child body ``{name}/rim`` carries the fixed vertices' masses
(unless ``fixed_mass=false``), MuJoCo's elasticity and edge stiffness on the flex are switched off (on,
with the material, for ``mujoco-flex``), the flex's contact, radius and drawing settings are kept, and the
JSON record ``msmtn_mj/{name}`` that :func:`msmtn_mj.scene.spec.read_membranes` reads is added. A flex equality
constraint on a declared flex is refused (it would make the membrane inextensible).

Equivalence with Python: an MJCF-declared membrane compiles to the same model as
:func:`msmtn_mj.scene.spec.add_membrane` with the same mesh, material, ``fixed``, ``parent``, ``pos``, ``quat``,
damping, ``radius`` and ``visual=True`` (or ``contact=True``), declared at the same place in the tree.
MuJoCo computes grid points as ``spacing * (i - (count - 1) / 2)`` (:meth:`Mesh.grid` uses ``linspace``: equal
for dyadic spacings, within 1 ulp otherwise) and reads mesh files in single precision (write them with
float32-exact coordinates to get the same vertices). MuJoCo does not normalise a flexcomp's ``quat`` (a non-unit
one distorts the points); :func:`msmtn_mj.runtime.loading.load` normalises it on declared membranes, as MuJoCo does a
body's (:func:`msmtn_mj.scene.mjcf_checks.normalise_flexcomp_quats`). A flex whose points repeat instead of being
shared (a triangle soup) is refused.
"""

from __future__ import annotations

import json
import re

import mujoco
import numpy as np

from msmtn_mj import validation
from msmtn_mj.damping import Damping
from msmtn_mj.material import Material
from msmtn_mj.mesh import Mesh
from msmtn_mj.prestress import Prestress
from msmtn_mj.scene import rim as _rim
from msmtn_mj.scene import spec as scene
from msmtn_mj.scene.contact import MUJOCO_SOLIMP, MUJOCO_SOLREF, SELFCOLLIDE, Contact
from msmtn_mj.scene.mjcf_checks import check_welded

#: Prefix of the custom text declaring a membrane on the flex named by the rest of the text name.
DECLARATION_PREFIX = "msmtn:"
#: Keys of a declaration.
#: Contact parameters a declaration sets as ``contact_KEY``.
CONTACT_KEYS = (
    "solref", "solimp", "friction", "condim", "margin", "gap", "priority", "contype", "conaffinity", "selfcollide",
)  # fmt: skip
DECLARATION_KEYS = (
    "model", "young", "poisson", "orthotropic", "thickness", "density", "mass", "fixed", "fixed_mass", "pos", "quat",
    "damping_mass", "damping_strain", "damping_edge", "pressure", "tension_field", "prestress", "prestretch",
    *(f"contact_{k}" for k in CONTACT_KEYS),
)  # fmt: skip
_CONTACT_SIZES = {"solref": 2, "solimp": 5, "friction": 3}
_CONTACT_INTS = ("condim", "priority", "contype", "conaffinity")


def parse_fields(data: str, *, where: str) -> dict[str, str]:
    """``{key: value}`` of whitespace-separated ``key=value`` fields.

    Args:
        data: the text.
        where: what holds it, for error messages (e.g. ``"custom text 'msmtn:drum'"``).
    """
    out: dict[str, str] = {}
    for token in data.split():
        key, sep, value = token.partition("=")
        if not sep or not key or not value:
            raise ValueError(f"{where}: field {token!r} is not key=value (no spaces around '=')")
        if key in out:
            raise ValueError(f"{where}: field {key!r} given twice")
        out[key] = value
    return out


def parse_floats(value: str, *, key: str, where: str, size: int | None = None) -> np.ndarray:
    """``(k,) float`` of a comma-separated list, ``size`` entries when given, all finite."""
    try:
        arr = np.array([float(v) for v in value.split(",")], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{where}: {key}={value!r} is not a comma-separated list of numbers") from None
    if (size is not None and arr.size != size) or not np.all(np.isfinite(arr)):
        want = f"{size} finite numbers" if size else "finite numbers"
        raise ValueError(f"{where}: {key}={value!r} must be {want}")
    return arr


def _number(fields: dict, key: str, where: str, default=None):
    if key not in fields:
        return default
    return float(parse_floats(fields[key], key=key, where=where, size=1)[0])


def _contact(fields: dict, flex, where: str) -> Contact | None:
    """The declared flex's resolved :class:`Contact` (module docstring), ``None`` when it does not collide."""
    names = {int(v): k for k, v in SELFCOLLIDE.items()}
    current = {
        "solref": None if np.array_equal(flex.solref, MUJOCO_SOLREF) else tuple(flex.solref),
        "solimp": None if np.array_equal(flex.solimp, MUJOCO_SOLIMP) else tuple(flex.solimp),
        "friction": tuple(flex.friction), "condim": int(flex.condim), "margin": float(flex.margin),
        "gap": float(flex.gap), "priority": int(flex.priority) or Contact.priority, "contype": int(flex.contype),
        "conaffinity": int(flex.conaffinity),
        "selfcollide": "none" if int(flex.selfcollide) == int(SELFCOLLIDE["auto"]) else names[int(flex.selfcollide)],
    }  # fmt: skip
    for key in CONTACT_KEYS:
        field_name = f"contact_{key}"
        if field_name not in fields:
            continue
        value = fields[field_name]
        if key in _CONTACT_SIZES:
            current[key] = tuple(parse_floats(value, key=field_name, where=where, size=_CONTACT_SIZES[key]))
        elif key in _CONTACT_INTS:
            if not re.fullmatch(r"-?\d+", value):
                raise ValueError(f"{where}: {field_name}={value!r} is not an integer")
            current[key] = int(value)
        elif key == "selfcollide":
            current[key] = value
        else:
            current[key] = _number(fields, field_name, where)
    try:
        contact = Contact(**current)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if contact.contype == 0 and contact.conaffinity == 0:
        return None
    return contact.resolved(float(flex.radius))


def _fixed(value: str | None, mesh: Mesh, where: str) -> np.ndarray:
    out: list[int] = []
    for item in (value or "").split(",") if value else []:
        if item == "boundary":
            out.extend(int(i) for i in mesh.boundary_vertices())
        elif re.fullmatch(r"\d+", item):
            out.append(int(item))
        else:
            raise ValueError(f"{where}: fixed entry {item!r} is neither a vertex index nor 'boundary'")
    try:  # the indices as add_membrane's fixed= takes them
        return validation.vertex_indices("fixed", np.asarray(out, dtype=np.int64), mesh.n_vertices)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _material(fields: dict, flex, area: float, where: str) -> Material:
    thickness = _number(fields, "thickness", where, flex.thickness if flex.thickness > 0 else None)
    if thickness is None:
        raise ValueError(f"{where}: give thickness= (the flex declares no <elasticity thickness>)")
    if ("density" in fields) == ("mass" in fields):
        raise ValueError(f"{where}: give exactly one of density= (kg/m^3) and mass= (kg, whole membrane)")
    density = _number(fields, "density", where)
    if density is None:
        density = _number(fields, "mass", where) / (thickness * area)
    wrinkles = _flag(fields, "tension_field", where)
    if "orthotropic" in fields:
        if "young" in fields or "poisson" in fields:
            raise ValueError(f"{where}: orthotropic= replaces young= and poisson=")
        values = parse_floats(fields["orthotropic"], key="orthotropic", where=where)
        if values.size not in (4, 5):
            raise ValueError(f"{where}: orthotropic= takes E1,E2,G12,NU12[,ANGLE], got {values.size} numbers")
        return Material.orthotropic(*values, thickness=thickness, density=density, tension_field=wrinkles)
    young = _number(fields, "young", where, flex.young if flex.young > 0 else None)
    poisson = _number(fields, "poisson", where, flex.poisson if flex.young > 0 else None)
    if young is None or poisson is None:
        raise ValueError(f"{where}: give young= and poisson= (the flex declares no <elasticity young>)")
    return Material(young, poisson, thickness, density, tension_field=wrinkles)


def _prestress(fields: dict, model: str, mesh: Mesh, material: Material, where: str) -> Prestress | None:
    """The ``prestress=`` or ``prestretch=`` field, checked against the membrane (absent: None)."""
    if "prestress" in fields and "prestretch" in fields:
        raise ValueError(f"{where}: give prestress= or prestretch=, not both")
    key = "prestress" if "prestress" in fields else "prestretch" if "prestretch" in fields else None
    if key is None:
        return None
    values = parse_floats(fields[key], key=key, where=where)
    value = values[0] if values.size == 1 else values
    try:
        ps = Prestress.stress(value, name=key) if key == "prestress" else Prestress.stretch(value, name=key)
        return scene.check_prestress(ps, model, mesh, material)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _flag(fields: dict, key: str, where: str, default: bool = False) -> bool:
    """A ``key=true|false|1|0`` field (absent: ``default``)."""
    value = fields.get(key, str(default)).lower()
    if value not in ("true", "false", "1", "0"):
        raise ValueError(f"{where}: {key}= takes true, false, 1 or 0, got {fields[key]!r}")
    return value in ("true", "1")


def _holder(spec: mujoco.MjSpec, flex, where: str):
    """``(parent body, vertex body or None per vertex)`` of a flex laid out like a flexcomp's."""
    names = list(flex.vertbody)
    if len(names) == 1 and len(flex.vert) > 3:  # MuJoCo makes a flexcomp whose points are all pinned rigid
        raise ValueError(f"{where}: flex {flex.name!r} is rigid (every point is pinned)")
    counts = {b: names.count(b) for b in names}
    bodies = [spec.worldbody if b == "world" else spec.body(b) for b in names]
    candidates = {b for b, body in zip(names, bodies) if counts[b] == 1 and body is not None and not body.bodies}
    if not candidates:
        raise ValueError(f"{where}: flex {flex.name!r} has no vertex bodies (every point is pinned)")
    parents = {spec.body(b).parent.name for b in candidates}
    if len(parents) != 1:
        raise ValueError(f"{where}: vertex bodies of flex {flex.name!r} have several parents {sorted(parents)}")
    parent_name = parents.pop()
    parent = spec.worldbody if parent_name == "world" else spec.body(parent_name)
    owners = []
    for b in names:
        if b in candidates:
            body = spec.body(b)
            joints = list(body.joints)
            if len(joints) != 3 or any(j.type != mujoco.mjtJoint.mjJNT_SLIDE for j in joints) or body.geoms:
                raise ValueError(
                    f"{where}: vertex body {b!r} must have exactly three slide joints and no geoms "
                    f"(flexcomp dof='full')"
                )
            owners.append(body)
        elif b == parent_name:
            owners.append(None)
        else:
            raise ValueError(f"{where}: flex point on body {b!r}, neither a vertex body nor their parent")
    return parent, owners


def _rest_points(flex, owners) -> np.ndarray:
    """``(n, 3) float`` flex points in the parent frame."""
    vert = np.array(flex.vert, dtype=np.float64).reshape(-1, 3)
    if len(vert) == 0:  # a flexcomp without pins leaves the vertices empty: all at their bodies' origins
        vert = np.zeros((len(owners), 3))
    out = vert.copy()
    for i, body in enumerate(owners):
        if body is None:
            continue
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(body.quat, dtype=np.float64))
        out[i] = np.asarray(body.pos) + (rot.reshape(3, 3) @ vert[i] if np.any(vert[i]) else 0.0)
    return out


def _to_frame(points: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    if not np.any(pos) and np.array_equal(quat, [1.0, 0.0, 0.0, 0.0]):
        return points.copy()  # exact: the parent frame itself
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    return (points - pos) @ rot.reshape(3, 3)


def declare(spec: mujoco.MjSpec, name: str, data: str) -> scene.MembraneSpec:
    """Turn the 2D flex ``name`` of ``spec`` into a membrane declared by ``data`` (the module's format).

    Edits ``spec`` in place (see the module docstring) and adds the membrane's JSON record; the declaration
    text itself, if any, is left to the caller (:func:`prepare` deletes it).

    Returns:
        the :class:`~msmtn_mj.scene.spec.MembraneSpec`.
    """
    where = f"custom text {DECLARATION_PREFIX + name!r}"
    fields = parse_fields(data, where=where)
    unknown = sorted(set(fields) - set(DECLARATION_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown field {unknown[0]!r}, expected one of {DECLARATION_KEYS}")
    flex = spec.flex(name)
    if flex is None:
        raise ValueError(f"{where}: the model has no flex {name!r} (name the flexcomp {name!r})")
    if flex.dim != 2:
        raise ValueError(f"{where}: flex {name!r} has dim {flex.dim}, a membrane needs dim 2")
    for eq in spec.equalities:
        if eq.type in (mujoco.mjtEq.mjEQ_FLEX, mujoco.mjtEq.mjEQ_FLEXSTRAIN) and eq.name1 == name:
            raise ValueError(f"{where}: flex {name!r} has an edge equality constraint; use <edge equality='false'>")
    if spec.text(scene.TEXT_PREFIX + name) is not None:
        raise ValueError(f"{where}: membrane {name!r} is already recorded in the spec")
    parent, owners = _holder(spec, flex, where)
    pos = parse_floats(fields.get("pos", "0,0,0"), key="pos", where=where, size=3)
    quat = parse_floats(fields.get("quat", "1,0,0,0"), key="quat", where=where, size=4)
    if not np.linalg.norm(quat) > 0.0:
        raise ValueError(f"{where}: quat must not be zero")
    quat = quat / np.linalg.norm(quat)
    try:
        mesh = Mesh(_to_frame(_rest_points(flex, owners), pos, quat), np.array(flex.elem).reshape(-1, 3))
    except ValueError as exc:
        raise ValueError(f"{where}: the flex's triangles are not a valid membrane mesh: {exc}") from exc
    check_welded(mesh, name, where)
    try:
        material = _material(fields, flex, float(np.abs(mesh.areas()).sum()), where)
        model_name, _ = scene.check_model(fields.get("model", "msmtn"), material)
        damping = Damping(
            mass=_number(fields, "damping_mass", where, 0.0),
            strain=_number(fields, "damping_strain", where, flex.damping if flex.young > 0 else 0.0),
            edge=_number(fields, "damping_edge", where, flex.edgedamping),
        )
    except ValueError as exc:
        raise ValueError(str(exc) if str(exc).startswith(where) else f"{where}: {exc}") from None
    contact = _contact(fields, flex, where)
    prestress = _prestress(fields, model_name, mesh, material, where)
    pinned = np.array([i for i, body in enumerate(owners) if body is None], dtype=np.int64)
    fixed = np.union1d(pinned, _fixed(fields.get("fixed"), mesh, where))
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    if free.size == 0:
        raise ValueError(f"{where}: every vertex is fixed")
    parent_name = None if parent is spec.worldbody else parent.name
    carried = _flag(fields, "fixed_mass", where, default=True)
    rim_name = _rim.rim_name(name, parent_name, scene.lumped_masses(mesh, material)[fixed], carried)
    if rim_name is not None and spec.body(rim_name) is not None:
        raise ValueError(f"{where}: a body {rim_name!r} already exists (the fixed vertices' mass goes to that name)")
    rec = scene.MembraneSpec.derived(
        name, model_name, mesh, material, fixed, bodies=[owners[i].name for i in free],
        parent=parent_name, pos=pos, quat=quat, flex=name, damping=damping,
        pressure=_number(fields, "pressure", where, 0.0), contact=contact is not None, radius=float(flex.radius),
        contact_settings=contact, prestress=prestress, rim=rim_name,
    )  # fmt: skip
    if np.any(rec.masses[free] <= 0.0):
        raise ValueError(f"{where}: free vertex {int(free[rec.masses[free] <= 0.0][0])} is in no triangle")
    try:
        scene.check_vertex_bodies(rec, radius_is="the flexcomp's radius=")
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    placed = scene.placed_vertices(rec)
    for i in free:
        body = owners[i]
        for joint, joint_name in zip(body.joints, rec.joints(i)):
            joint.name = joint.name or joint_name
        scene.configure_vertex_body(body, rec, i, placed[i])
    scene.configure_flex(flex, rec, placed)  # before deleting bodies: deleting a flex's body deletes the flex
    for i in np.setdiff1d(fixed, pinned):
        spec.delete(owners[i])
    if rec.rim is not None:
        _rim.configure_rim_body(parent.add_body(name=rec.rim), rec)
    spec.add_text(name=rec.text_name, data=json.dumps(rec.metadata()))
    return rec
