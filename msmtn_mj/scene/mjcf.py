"""Load MJCF scenes that hold membranes: :func:`load` returns a compiled model and its membrane handles.

Two kinds of membranes are found in a parsed spec, and :func:`prepare` makes both ready:

- **declared** ones, a 2D flex (normally a ``<flexcomp>``) with a custom text ``msmtn:NAME``, in the format of
  :mod:`msmtn_mj.scene.declaration` (also in ``docs/mjcf.md``): each is turned into the layout of
  :mod:`msmtn_mj.scene.spec` in place, MuJoCo's elasticity on it switched off;
- **recorded** ones, added by :func:`msmtn_mj.scene.spec.add_membrane` to a spec later written with ``to_xml``: they
  are :func:`refresh`-ed from their JSON record, which replaces the 6-digit numbers ``to_xml`` wrote for their
  bodies and flex by the exact ones, so the reloaded scene compiles to the model Python built.

``model=`` switches every membrane to another elastic model (:func:`set_model`), e.g. ``"mujoco-flex"`` for
MuJoCo's own StVK membrane. :func:`compile_spec` compiles, gives pre-tensioned ``mujoco-flex`` membranes their rest
shape (:func:`msmtn_mj.scene.spec.apply_flex_prestress`) and checks that nothing outside the membranes changed
their physics (:func:`msmtn_mj.scene.spec.check_compiled`).

Both kinds also arrive through ``<attach>`` (MuJoCo prefixes the text names: ``p_msmtn:drum`` declares the
flex ``p_drum``; ``p_msmtn_mj/drum`` records the membrane ``p_drum``) and through ``<include>``. Everything
the layout adds or rewrites has its physics attributes set explicitly, so a host's ``<default>`` classes
(which ``<include>`` shares with the included file) do not reach the membrane.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

from msmtn_mj.scene import spec as scene
from msmtn_mj.scene.declaration import (
    DECLARATION_KEYS,
    DECLARATION_PREFIX,
    declare,
    misspelt_declaration,
    parse_fields,
    parse_floats,
)
from msmtn_mj.scene.directives import RUN_TEXT

__all__ = [
    "DECLARATION_KEYS", "DECLARATION_PREFIX", "compile_spec", "declare", "load", "load_spec", "load_string",
    "parse_fields", "parse_floats", "prepare", "refresh", "set_model", "spec_membranes",
]  # fmt: skip


def _recorded(spec: mujoco.MjSpec) -> dict[str, tuple[object, scene.MembraneSpec]]:
    """``{name: (text, record)}`` of the recorded membranes, attached ones renamed by their prefix/suffix."""
    out = {}
    for text in spec.texts:
        if scene.TEXT_PREFIX not in text.name:
            continue
        rec = scene.parse_metadata(text.name, text.data)
        names = scene.attached_names(text.name, rec.name)
        if names is None:
            raise ValueError(f"custom text {text.name!r} records membrane {rec.name!r}, not one of that name")
        if names != ("", ""):
            # the placement stays the attached spec's (the attachment frame lies between; the compiled model
            # gives it, read_membranes): refreshing rewrites masses, damping and contact, which do not depend on it
            rec = scene.renamed_record(rec, *names)
        out[rec.name] = (text, rec)
    return out


def spec_membranes(spec: mujoco.MjSpec) -> dict[str, scene.MembraneSpec]:
    """The membranes recorded in an (uncompiled) spec, by name, as :func:`~msmtn_mj.scene.spec.read_membranes`."""
    return {name: rec for name, (_, rec) in _recorded(spec).items()}


def _apply(spec: mujoco.MjSpec, rec: scene.MembraneSpec) -> None:
    if rec.radius is None:  # metadata written before the radius was recorded
        flex = spec.flex(rec.flex) if rec.flex else None
        rec = replace(rec, radius=flex.radius if flex is not None else scene.default_radius(rec.mesh))
    placed = scene.placed_vertices(rec)
    slide = mujoco.mjtJoint.mjJNT_SLIDE
    for i, name in zip(rec.free, rec.bodies):
        body = spec.body(name)
        if body is None or len(body.joints) != 3 or any(j.type != slide for j in body.joints):
            raise ValueError(f"membrane {rec.name!r}: vertex body {name!r} missing or without three slide joints")
        scene.configure_vertex_body(body, rec, i, placed[i])
    if rec.flex:
        flex = spec.flex(rec.flex)
        if flex is None:
            raise ValueError(f"membrane {rec.name!r}: flex {rec.flex!r} missing from the spec")
        scene.configure_flex(flex, rec, placed)
        flex.radius = float(rec.radius)


def refresh(spec: mujoco.MjSpec) -> dict[str, scene.MembraneSpec]:
    """Write every recorded membrane's exact layout back into ``spec`` (``to_xml`` keeps 6 digits).

    Sets, from the JSON records, the vertex bodies' poses, masses, inertias and joint damping and the flex's
    vertices, radius and elasticity, so that a scene reloaded from XML compiles to the membranes that
    :func:`~msmtn_mj.scene.spec.add_membrane` built. Everything else in the scene is as the XML says.

    Returns:
        ``{name: MembraneSpec}`` of the membranes in the spec.
    """
    records = spec_membranes(spec)
    for rec in records.values():
        _apply(spec, rec)
    return records


def set_model(spec: mujoco.MjSpec, name: str, model: str) -> scene.MembraneSpec:
    """Switch the recorded membrane ``name`` to the elastic model ``model`` (a name, e.g. ``"mujoco-flex"``).

    Switching to ``"mujoco-flex"`` adds a drawing-only flex where the membrane had none; its mass-proportional
    damping is then applied explicitly by the callback (MuJoCo refuses joint damping on flex bodies).

    Returns:
        the updated :class:`~msmtn_mj.scene.spec.MembraneSpec`.
    """
    texts = _recorded(spec)
    if name not in texts:
        raise ValueError(f"no membrane {name!r} in the spec, have {sorted(texts)}")
    if not isinstance(model, str):  # msmtn_mj.validation's rule: the wrong kind of argument
        raise TypeError(f"model must be a model name, got {model!r}")
    text, rec = texts[name]
    model_name, _ = scene.check_model(model, rec.material)
    new = replace(rec, model=model_name)
    if model_name == scene.NATIVE_MODEL and rec.flex is None:
        if spec.flex(rec.name) is not None:
            raise ValueError(f"membrane {name!r}: a flex named {name!r} already exists, cannot add one")
        new = replace(new, flex=rec.name, radius=rec.radius or scene.default_radius(rec.mesh))
        scene.add_flex(spec, new, scene.DEFAULT_RGBA, scene.placed_vertices(new))
    text.data = json.dumps(new.metadata())
    _apply(spec, new)
    return new


#: A flexcomp ``quat`` farther than this from unit length is normalised (:func:`normalise_flexcomp_quats`).
_UNIT_QUAT_TOL = 1e-10
#: A non-unit quat whose matrix has a condition number above this collapsed the points: refused.
_SINGULAR_COND = 1e8


def flexcomp_quats(xml: str, folder: Path | None = None, _seen: frozenset = frozenset()) -> dict[str, tuple]:
    """``{flexcomp name: (pos, quat)}``, each ``(3,)`` and ``(4,) float``, of the flexcomps with a non-unit ``quat``.

    Args:
        xml: the MJCF text; the flexcomps of the files it includes are read too.
        folder: where ``<include file=>`` paths start (``None``: includes are not followed).
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(xml)
    except ET.ParseError:
        return {}  # MuJoCo's parser says what is wrong
    out = {}
    for element in root.iter("flexcomp"):
        try:
            quat = np.array((element.get("quat") or "1 0 0 0").split(), dtype=np.float64)
            pos = np.array((element.get("pos") or "0 0 0").split(), dtype=np.float64)
        except ValueError:
            continue  # MuJoCo's parser refuses it
        if quat.size == 4 and np.all(np.isfinite(quat)) and abs(np.linalg.norm(quat) - 1.0) > _UNIT_QUAT_TOL:
            out[element.get("name")] = (pos, quat)
    for element in root.iter("include") if folder is not None else ():
        path = (folder / element.get("file", "")).resolve()
        if path.is_file() and path not in _seen:
            out.update(flexcomp_quats(path.read_text(errors="replace"), path.parent, _seen | {path}))
    return out


def _rotation_of(quat: np.ndarray) -> np.ndarray:
    """``(3, 3) float`` the map ``mju_rotVecQuat`` applies with ``quat`` as given (no rotation unless unit).

    For ``q = (w, u)`` it is ``I + 2 w [u]x + 2 [u]x^2``, the map MuJoCo's flexcomp placed its points with
    (``quat="0 0 0 2"`` scales x and y by -7, ``"2 0 0 0"`` leaves them).
    """
    out = np.zeros((3, 3))
    for k in range(3):
        column = np.zeros(3)
        mujoco.mju_rotVecQuat(column, np.eye(3)[k], quat)
        out[:, k] = column
    return out


def normalise_flexcomp_quats(spec: mujoco.MjSpec, frames: dict[str, tuple]) -> None:
    """Give the declared flexcomps of ``frames`` the points a unit quat gives, as MuJoCo does for a body's quat.

    MuJoCo places a flexcomp's points with the matrix of its ``quat`` as written, which for a non-unit quat is no
    rotation (``quat="1 1 0 0"`` stretches the mesh by sqrt(5)): the rest mesh, its area and its mass would be
    wrong. Each point ``p = pos + R(q) x`` (vertex body positions, pinned points) becomes ``pos + R(q/|q|) x``.
    Only flexes declared as membranes (``msmtn:NAME``) are changed.

    Args:
        spec: the parsed spec, before :func:`prepare`.
        frames: :func:`flexcomp_quats` of its MJCF.

    Raises:
        ValueError: a quat whose matrix is singular (MuJoCo collapsed the points): give a unit quat.
    """
    declared = {t.name.partition(DECLARATION_PREFIX)[2] for t in spec.texts if DECLARATION_PREFIX in t.name}
    for name, (pos, quat) in frames.items():
        flex = spec.flex(name) if name in declared else None
        if flex is None:
            continue
        given, unit = _rotation_of(quat), _rotation_of(quat / np.linalg.norm(quat))
        if not np.linalg.cond(given) < _SINGULAR_COND:
            raise ValueError(
                f"flexcomp {name!r}: quat {quat.tolist()} is not unit and its matrix is singular, so MuJoCo collapsed "
                f"the points; give a unit quat, e.g. {(quat / np.linalg.norm(quat)).round(6).tolist()}"
            )
        fix = unit @ np.linalg.inv(given)
        vert = np.array(flex.vert, dtype=np.float64).reshape(-1, 3)
        moved = False
        for i, owner in enumerate(flex.vertbody):
            if owner == f"{name}_{i}":  # flexcomp's vertex body i, at its point (its offset in vert is zero)
                body = spec.body(owner)
                body.pos = pos + fix @ (np.asarray(body.pos, dtype=np.float64) - pos)
            else:  # a pinned point, in the parent body's frame
                vert[i] = pos + fix @ (vert[i] - pos)
                moved = True
        if moved:
            flex.vert = vert.ravel()


def prepare(spec: mujoco.MjSpec, *, model: str | None = None) -> dict[str, scene.MembraneSpec]:
    """Declare, refresh and optionally re-model every membrane of ``spec``, in place.

    Args:
        spec: a spec parsed from MJCF.
        model: when given, every membrane is switched to this elastic model (:func:`set_model`).

    Returns:
        ``{name: MembraneSpec}`` of all membranes, declared and recorded, in record order.
    """
    flexes = [f.name for f in spec.flexes]
    for text in list(spec.texts):
        prefix, sep, rest = text.name.partition(DECLARATION_PREFIX)
        if sep and rest:  # "p_msmtn:drum" after <attach prefix="p_">: the flex is "p_drum"
            declare(spec, prefix + rest, text.data)
            spec.delete(text)
        elif text.name != RUN_TEXT and (right := misspelt_declaration(text.name, flexes)) is not None:
            raise ValueError(
                f"custom text {text.name!r} looks like a misspelt membrane declaration: write {right!r} (the prefix "
                f"is {DECLARATION_PREFIX!r}); as written it declares nothing and the scene would run without it"
            )
    records = refresh(spec)
    if model is not None:
        records = {name: set_model(spec, name, model) for name in records}
    return records


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """Compile a spec with membranes and check them in the compiled model (:func:`~msmtn_mj.scene.spec.check_compiled`).

    Raises:
        ValueError: when the compiled model changed a membrane's physics (e.g. ``<compiler settotalmass>``).
    """
    records = spec_membranes(spec)
    for rec in records.values():
        if rec.flex:
            scene.silence_flex_warning(rec.flex)
    try:
        model = spec.compile()
    except ValueError as exc:
        raise _compile_failure(spec, records, exc) from None
    if _place_attached_flexes(spec, model):
        model = spec.compile()
    for rec in scene.read_membranes(model).values():
        scene.apply_flex_prestress(model, rec)  # "mujoco-flex" takes its rest shape from the compiled positions
        scene.check_compiled(model, rec)
    return model


def _compile_failure(spec: mujoco.MjSpec, records: dict, exc: ValueError) -> ValueError:
    """MuJoCo's compile error ``exc``, with the membrane and the fix where it is one a membrane causes."""
    text = " ".join(str(exc).split())
    if "mjMINVAL" in text:
        body = text.partition("Element name '")[2].partition("'")[0]
        for rec in records.values():
            if body in rec.bodies:
                try:
                    scene.check_vertex_bodies(rec)
                except ValueError as ours:
                    return ValueError(f"{ours} (MuJoCo: {text})")
                return ValueError(f"membrane {rec.name!r}: vertex body {body!r} is too light for MuJoCo ({text})")
    if "Could not allocate memory" in text:
        vertices = sum(len(rec.free) for rec in records.values())
        if spec.memory == -1:
            return ValueError(
                f"MuJoCo could not allocate mjData's arena while compiling ({len(spec.bodies)} bodies, {vertices} of "
                'them membrane vertices): left unset (spec.memory = -1, <size memory="-1"/>) its guess grows '
                "faster than the body count (about 1 GB at 1,500 vertex bodies); set it, e.g. spec.memory = 2**29 "
                'or <size memory="512M"/> in the MJCF (more where the scene makes many contacts)'
            )
        return ValueError(
            f"MuJoCo could not allocate the arena this scene asks for (spec.memory = {spec.memory} bytes, "
            "<size memory>): lower it"
        )
    return exc


def _place_attached_flexes(spec: mujoco.MjSpec, model: mujoco.MjModel) -> bool:
    """Put the fixed points of attached membranes' flexes where the attachment frame put the membranes.

    MuJoCo's ``attach`` moves bodies by the attachment frame but leaves the coordinates of flex points owned by
    the attached spec's world as they were; the membrane's placement in ``model`` (read from its vertex bodies)
    says where they belong. Returns whether ``spec`` was changed (then compile it again).
    """
    changed = False
    for rec, attached in scene.recorded_membranes(model):
        if not attached:
            continue
        flex = spec.flex(rec.flex) if rec.flex else None
        if flex is None or rec.fixed.size == 0:
            continue
        placed = scene.placed_vertices(rec)
        vert = np.array(flex.vert, dtype=np.float64).reshape(-1, 3)
        owners = list(flex.vertbody)
        holder = "world" if rec.parent is None else rec.parent
        for i in rec.fixed:
            if owners[i] != holder or not np.array_equal(vert[i], placed[i]):
                owners[i], vert[i] = holder, placed[i]
                changed = True
        flex.vertbody = owners
        flex.vert = vert.ravel()
    return changed


def load_spec(path, *, model: str | None = None) -> tuple[mujoco.MjSpec, dict[str, scene.MembraneSpec]]:
    """Parse an MJCF file and :func:`prepare` its membranes; the spec can be edited, compiled or saved.

    Args:
        path: the scene file (assets resolved relative to it, as MuJoCo does).
        model: override every membrane's elastic model.

    Returns:
        ``(spec, {name: MembraneSpec})``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no scene file {str(path)!r}")
    _check_mjcf_file(path)
    spec = mujoco.MjSpec.from_file(str(path))
    normalise_flexcomp_quats(spec, flexcomp_quats(path.read_text(errors="replace"), path.parent))
    return spec, prepare(spec, model=model)


def _check_mjcf_file(path: Path) -> None:
    """Refuse a file MuJoCo would not read as MJCF ("could not find decoder"), saying what it is instead."""
    if path.suffix == ".xml":  # MuJoCo picks its decoder by this suffix, lower case
        return
    with open(path, "rb") as f:
        head = f.read(4096)
    looks_xml = head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"<")
    what = f"a {path.suffix} file" if path.suffix else "a file without suffix"
    if looks_xml:
        raise ValueError(
            f"{str(path)!r} is {what}: MuJoCo reads MJCF (XML) scenes only from files named *.xml; "
            f"rename it to {path.with_suffix('.xml').name!r}"
        )
    raise ValueError(f"{str(path)!r} is not an MJCF/XML scene ({what} that is not XML): give the scene's .xml file")


def load(source, *, model: str | None = None):
    """Compile an MJCF scene with membranes: ``(mj_model, {name: Membrane})``, ready for ``install``.

    Membranes are those declared with ``msmtn:NAME`` texts (:mod:`msmtn_mj.scene.declaration`) and those recorded by
    :func:`~msmtn_mj.scene.spec.add_membrane` in a spec (or a spec written with ``to_xml``).

    Args:
        source: the scene: a file path, an MJCF string (its first non-blank character is ``<``), an ``MjSpec``
            (prepared in place, then compiled) or a compiled ``MjModel`` with membranes.
        model: override every membrane's elastic model (e.g. ``"mujoco-flex"``); not for an ``MjModel``.

    Returns:
        ``(mujoco.MjModel, dict[str, msmtn_mj.scene.callback.Membrane])``.

    Raises:
        TypeError: ``source`` is none of these.
        ValueError: ``model`` given with an ``MjModel`` (its membranes are compiled already).
    """
    from msmtn_mj.scene.callback import membranes_from_model

    if isinstance(source, mujoco.MjModel):
        if model is not None:
            raise ValueError("model= cannot switch the membranes of a compiled MjModel: pass its spec or file")
        return source, membranes_from_model(source)
    if isinstance(source, mujoco.MjSpec):
        prepare(source, model=model)
        mj_model = compile_spec(source)
        return mj_model, membranes_from_model(mj_model)
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return load_string(source, model=model)
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"source must be a path, an MJCF string, an MjSpec or an MjModel, got {type(source).__name__}")
    spec, _ = load_spec(source, model=model)
    mj_model = compile_spec(spec)
    return mj_model, membranes_from_model(mj_model)


def describe(source) -> str:
    """What :func:`load` was given, for a run's summary: the path, or ``<MjSpec>``/``<MjModel>``/``<MJCF string>``."""
    if isinstance(source, mujoco.MjModel):
        return "<MjModel>"
    if isinstance(source, mujoco.MjSpec):
        return "<MjSpec>"
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return "<MJCF string>"
    return str(source)


def load_string(xml: str, *, model: str | None = None, assets: dict | None = None):
    """:func:`load` for an MJCF string (file assets are resolved against the working directory)."""
    from msmtn_mj.scene.callback import membranes_from_model

    spec = mujoco.MjSpec.from_string(xml, assets=assets or {})
    normalise_flexcomp_quats(spec, flexcomp_quats(xml, Path.cwd()))
    prepare(spec, model=model)
    mj_model = compile_spec(spec)
    return mj_model, membranes_from_model(mj_model)
