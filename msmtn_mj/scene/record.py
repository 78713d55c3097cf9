"""The record of a membrane in a scene: :class:`MembraneSpec`, its JSON metadata, and reading it back.

:func:`msmtn_mj.scene.spec.add_membrane` writes the record as JSON in a custom text ``msmtn_mj/{name}`` (the layout
it records is described in :mod:`msmtn_mj.scene.spec`); :func:`read_membranes` reads every record of a compiled
model back, those MuJoCo's ``attach`` brought in renamed and placed as MuJoCo placed them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from msmtn_mj import prestress as _prestress
from msmtn_mj import rubber
from msmtn_mj.damping import Damping
from msmtn_mj.elastic import registry
from msmtn_mj.material import Material, lumped_masses
from msmtn_mj.mesh import Mesh
from msmtn_mj.scene.contact import Contact

#: The documented elastic models (:data:`msmtn_mj.elastic.registry.BUILTIN_MODELS`).
MODEL_NAMES = registry.BUILTIN_MODELS
#: MuJoCo's own flex membrane (StVK, isotropic), computed natively by MuJoCo.
FLEX_MODEL = registry.MUJOCO_FLEX
#: Model name recorded for an elastic model given as an instance.
CUSTOM_MODEL = "custom"
#: Prefix of the custom text holding a membrane's metadata.
TEXT_PREFIX = "msmtn_mj/"
#: Version of the metadata layout.
METADATA_VERSION = 1
_AXES = "xyz"


@dataclass(frozen=True, eq=False)
class MembraneSpec:
    """What :func:`add_membrane` added: a membrane's metadata and the names of its MuJoCo elements.

    Attributes:
        name: membrane name, prefix of all its elements.
        model: elastic model name (:data:`MODEL_NAMES`, ``"mujoco-flex"``, or ``"custom"`` for an instance).
        mesh: rest mesh in the membrane frame.
        material: its material.
        fixed: ``(k,) int`` fixed vertex indices, sorted.
        free: ``(n - k,) int`` free vertex indices, sorted.
        parent: name of the body holding the membrane, ``None`` for the world.
        pos: ``(3,) float`` membrane frame origin in the parent frame.
        quat: ``(4,) float`` membrane frame orientation in the parent frame (unit, ``w x y z``).
        masses: ``(n,) float`` lumped masses of all vertices (the fixed ones are carried by ``rim``, if any).
        bodies: names of the free vertex bodies, in the order of ``free``.
        flex: name of the flex, ``None`` without one.
        damping: the :class:`~msmtn_mj.damping.Damping`.
        pressure: initial follower pressure (``p > 0`` along the counter-clockwise normal).
        contact: whether the flex collides.
        elastic: the elastic model instance when one was given, else ``None``.
        radius: flex radius, also the radius of the vertex bodies' nominal sphere inertia.
        contact_settings: the flex's resolved :class:`~msmtn_mj.scene.contact.Contact` (``None``: not colliding,
            or metadata written before it was recorded).
        prestress: the :class:`~msmtn_mj.prestress.Prestress` of the membrane, whose ``mesh`` is then the tensioned
            state (the elastic model's rest shape is shrunk, :mod:`msmtn_mj.prestress`); ``None``: none.
        rim: name of the welded child body of ``parent`` carrying the fixed vertices' mass
            (:mod:`msmtn_mj.scene.rim`); ``None``: none (``fixed_mass=False``, a world parent, or metadata written
            before the fixed mass was carried).
    """

    name: str
    model: str
    mesh: Mesh
    material: Material
    fixed: np.ndarray
    free: np.ndarray
    parent: str | None
    pos: np.ndarray
    quat: np.ndarray
    masses: np.ndarray
    bodies: tuple[str, ...]
    flex: str | None
    damping: Damping
    pressure: float = 0.0
    contact: bool = False
    elastic: object | None = field(default=None, repr=False)
    radius: float | None = None
    contact_settings: Contact | None = None
    prestress: _prestress.Prestress | None = None
    rim: str | None = None

    @classmethod
    def derived(cls, name: str, model: str, mesh: Mesh, material: Material, fixed, *, bodies=None, **fields):
        """The record of a membrane with ``fixed`` vertices, what follows from them derived.

        ``free`` (the other vertices), ``masses`` (:func:`lumped_masses`) and, unless given, ``bodies``
        (:func:`default_bodies`). Not validated: the callers validate their own input first
        (:func:`add_membrane`, :func:`msmtn_mj.scene.declaration.declare`, the metadata reader).

        Args:
            name: membrane name.
            model: elastic model name (as the attribute).
            mesh: rest mesh in the membrane frame.
            material: its material.
            fixed: ``(k,) int`` fixed vertex indices, sorted.
            bodies: names of the free vertex bodies in the order of ``free``, or ``None`` for the defaults.
            **fields: the other attributes, by name.
        """
        fixed = np.asarray(fixed, dtype=np.int64)
        free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
        bodies = default_bodies(name, free) if bodies is None else tuple(bodies)
        return cls(name=name, model=model, mesh=mesh, material=material, fixed=fixed, free=free,
                   masses=lumped_masses(mesh, material), bodies=bodies, **fields)  # fmt: skip

    @property
    def text_name(self) -> str:
        """Name of the custom text holding the metadata."""
        return TEXT_PREFIX + self.name

    def body(self, i: int) -> str:
        """Name of the body of free vertex ``i``."""
        k = int(np.searchsorted(self.free, int(i)))
        if k >= len(self.free) or self.free[k] != int(i):
            raise ValueError(f"membrane {self.name!r}: vertex {i!r} is not a free vertex")
        return self.bodies[k]

    def joints(self, i: int) -> tuple[str, str, str]:
        """Names of the three slide joints of free vertex ``i`` (``{body}/x|y|z``)."""
        body = self.body(i)
        return tuple(f"{body}/{a}" for a in _AXES)

    def metadata(self) -> dict:
        """The JSON-ready metadata dictionary stored in the spec."""
        mat = self.material
        return {
            "version": METADATA_VERSION,
            "name": self.name,
            "model": self.model,
            "model_class": None if self.elastic is None else type(self.elastic).__qualname__,
            "material": {
                "young": mat.young if mat.is_isotropic else None,
                "poisson": mat.poisson if mat.is_isotropic else None,
                "thickness": mat.thickness,
                "density": mat.density,
                "D": np.asarray(mat.D).ravel().tolist(),
                "tension_field": mat.tension_field,
                "law": rubber.law_to_dict(mat.law),  # Material.rubber (issue 25)
            },
            "vertices": self.mesh.vertices.tolist(),
            "triangles": self.mesh.triangles.tolist(),
            "fixed": self.fixed.tolist(),
            "parent": self.parent,
            "pos": self.pos.tolist(),
            "quat": self.quat.tolist(),
            "flex": self.flex,
            "damping": {"mass": self.damping.mass, "strain": self.damping.strain, "edge": self.damping.edge},
            "pressure": self.pressure,
            "contact": self.contact,
            "contact_settings": None if self.contact_settings is None else self.contact_settings.to_dict(),
            "radius": self.radius,
            "prestress": None if self.prestress is None else self.prestress.to_dict(),
            "rim": self.rim,
            **({} if self.bodies == default_bodies(self.name, self.free) else {"bodies": list(self.bodies)}),
        }


def default_bodies(name: str, free: np.ndarray) -> tuple[str, ...]:
    """Names :func:`add_membrane` gives the free vertex bodies: ``{name}/v{i}``."""
    return tuple(f"{name}/v{int(i)}" for i in free)


def _record_from_metadata(meta: dict) -> MembraneSpec:
    if meta.get("version") != METADATA_VERSION:
        raise ValueError(f"membrane metadata version {meta.get('version')!r} is not {METADATA_VERSION}")
    mat = meta["material"]
    wrinkles = bool(mat.get("tension_field", False))
    if mat.get("law") is not None:  # Material.rubber
        material = Material.rubber(rubber.law_from_dict(mat["law"]), mat["thickness"], mat["density"])
    elif mat["young"] is not None:
        material = Material(mat["young"], mat["poisson"], mat["thickness"], mat["density"], tension_field=wrinkles)
    else:
        D = np.reshape(mat["D"], (3, 3))
        material = Material.from_matrix(D, thickness=mat["thickness"], density=mat["density"], tension_field=wrinkles)
    mesh = Mesh(np.asarray(meta["vertices"], dtype=np.float64), np.asarray(meta["triangles"], dtype=np.int64))
    settings = meta.get("contact_settings")
    return MembraneSpec.derived(
        meta["name"], meta["model"], mesh, material, meta["fixed"], bodies=meta.get("bodies"),
        parent=meta["parent"], pos=np.asarray(meta["pos"]), quat=np.asarray(meta["quat"]), flex=meta["flex"],
        damping=Damping(**meta["damping"]), pressure=float(meta["pressure"]), contact=bool(meta["contact"]),
        radius=meta.get("radius"), contact_settings=None if settings is None else Contact(**settings),
        prestress=_prestress.Prestress.coerce(meta.get("prestress")), rim=meta.get("rim"),
    )  # fmt: skip


def parse_metadata(text_name: str, raw: str) -> MembraneSpec:
    """The :class:`MembraneSpec` stored as JSON in the custom text ``text_name`` (``ValueError`` naming it)."""
    try:
        return _record_from_metadata(json.loads(raw))
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"custom text {text_name!r} is not valid membrane metadata: {exc}") from exc


def attached_names(text_name: str, name: str) -> tuple[str, str] | None:
    """``(prefix, suffix)`` that MuJoCo's ``attach`` gave the membrane ``name`` recorded in ``text_name``.

    ``("", "")`` for a membrane of the spec itself; ``None`` when ``text_name`` is not its record.
    """
    k = text_name.find(TEXT_PREFIX)
    rest = text_name[k + len(TEXT_PREFIX) :] if k >= 0 else ""
    if k < 0 or not rest.startswith(name):
        return None
    return text_name[:k], rest[len(name) :]


def renamed_record(rec: MembraneSpec, prefix: str, suffix: str) -> MembraneSpec:
    """``rec`` with its membrane, vertex bodies, flex and parent named as ``attach`` renames them."""

    def named(n):
        return None if n is None else f"{prefix}{n}{suffix}"

    return replace(
        rec, name=named(rec.name), bodies=tuple(named(b) for b in rec.bodies), flex=named(rec.flex),
        parent=named(rec.parent), rim=named(rec.rim),
    )  # fmt: skip


def attached_record(model: mujoco.MjModel, rec: MembraneSpec, prefix: str, suffix: str) -> MembraneSpec:
    """The record of a membrane that ``attach`` brought into ``model`` with ``prefix``/``suffix``.

    Its elements are renamed as MuJoCo renamed them (:func:`renamed_record`); its parent and placement are read
    from the compiled vertex bodies (an attachment frame moves them): the parent is their parent body, the
    orientation their common one, the origin ``p_0 - R v_0`` from the first free vertex.
    """
    rec = renamed_record(rec, prefix, suffix)
    first = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, rec.bodies[0])
    if first < 0:
        raise ValueError(f"membrane {rec.name!r}: vertex body {rec.bodies[0]!r} not in the model")
    parent_id = int(model.body_parentid[first])
    quat = model.body_quat[first].copy()
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    pos = model.body_pos[first] - rot.reshape(3, 3) @ rec.mesh.vertices[rec.free[0]]
    parent = None if parent_id == 0 else mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, parent_id)
    return replace(rec, parent=parent, pos=pos, quat=quat)


def recorded_membranes(model: mujoco.MjModel) -> list[tuple[MembraneSpec, bool]]:
    """``(record, attached)`` of every membrane recorded in a compiled model, in the order they were added.

    ``attached``: MuJoCo's ``attach`` brought it in (its record renamed ``{prefix}msmtn_mj/{name}{suffix}``); the
    record is then renamed and placed as MuJoCo placed it (:func:`attached_record`).
    """
    out = []
    for i in range(model.ntext):
        text_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TEXT, i) or ""
        if TEXT_PREFIX not in text_name:
            continue
        adr, size = int(model.text_adr[i]), int(model.text_size[i])
        raw = bytes(model.text_data[adr : adr + size]).split(b"\x00", 1)[0]
        rec = parse_metadata(text_name, raw.decode("utf-8"))
        names = attached_names(text_name, rec.name)
        if names is None:
            raise ValueError(f"custom text {text_name!r} records membrane {rec.name!r}, not one of that name")
        attached = names != ("", "")
        out.append((attached_record(model, rec, *names) if attached else rec, attached))
    return out


def read_membranes(model: mujoco.MjModel) -> dict[str, MembraneSpec]:
    """The membranes recorded in a compiled model, by name, in the order they were added.

    Attached ones (``<attach>``) are renamed and placed as MuJoCo placed them (:func:`recorded_membranes`).

    Args:
        model: a model compiled from a spec with :func:`add_membrane` calls (directly or through XML).

    Returns:
        ``{name: MembraneSpec}``; ``elastic`` is ``None`` (instances are not serialised).
    """
    return {rec.name: rec for rec, _ in recorded_membranes(model)}
