"""Load MJCF scenes that hold membranes: :func:`load_model` returns the compiled model.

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

from msmtn_mj.scene import mjcf_checks as checks
from msmtn_mj.scene import rim
from msmtn_mj.scene import spec as scene
from msmtn_mj.scene.arena import size_arena
from msmtn_mj.scene.declaration import (
    DECLARATION_KEYS,
    DECLARATION_PREFIX,
    declare,
    parse_fields,
    parse_floats,
)
from msmtn_mj.scene.directives import RUN_TEXT

__all__ = [
    "DECLARATION_KEYS", "DECLARATION_PREFIX", "compile_spec", "declare", "load_model", "load_model_string",
    "load_spec", "parse_fields", "parse_floats", "prepare", "refresh", "set_model", "spec_membranes",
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
    if rec.rim is not None:
        body = spec.body(rec.rim)
        if body is None or len(body.joints) != 0:
            raise ValueError(f"membrane {rec.name!r}: body {rec.rim!r} (its fixed vertices' mass) missing or jointed")
        rim.configure_rim_body(body, rec)
    if rec.flex:
        flex = spec.flex(rec.flex)
        if flex is None:
            raise ValueError(f"membrane {rec.name!r}: flex {rec.flex!r} missing from the spec")
        scene.configure_flex(flex, rec, placed)
        flex.radius = float(rec.radius)


def refresh(spec: mujoco.MjSpec) -> dict[str, scene.MembraneSpec]:
    """Write every recorded membrane's exact layout back into ``spec`` (``to_xml`` keeps 6 digits).

    Sets, from the JSON records, the vertex bodies' poses, masses, inertias and joint damping, the rim body's
    (:mod:`msmtn_mj.scene.rim`) pose, mass and inertia, and the flex's vertices, radius and elasticity, so that a
    scene reloaded from XML compiles to the membranes that :func:`~msmtn_mj.scene.spec.add_membrane` built.
    Everything else in the scene is as the XML says.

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
    if model_name == scene.FLEX_MODEL and rec.flex is None:
        if spec.flex(rec.name) is not None:
            raise ValueError(f"membrane {name!r}: a flex named {name!r} already exists, cannot add one")
        new = replace(new, flex=rec.name, radius=rec.radius or scene.default_radius(rec.mesh))
        scene.add_flex(spec, new, scene.DEFAULT_RGBA, scene.placed_vertices(new))
    text.data = json.dumps(new.metadata())
    _apply(spec, new)
    return new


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
        elif (
            text.name != RUN_TEXT
            and (right := checks.misspelt_declaration(text.name, flexes, DECLARATION_PREFIX)) is not None
        ):
            raise ValueError(
                f"custom text {text.name!r} looks like a misspelt membrane declaration: write {right!r} (the prefix "
                f"is {DECLARATION_PREFIX!r}); as written it declares nothing and the scene would run without it"
            )
    records = refresh(spec)
    if model is not None:
        records = {name: set_model(spec, name, model) for name in records}
    if records:
        size_arena(spec)  # declared membranes too: MuJoCo's guess grows as the square of the bodies (scene/arena.py)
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
        raise checks.compile_failure(spec, records, exc) from None
    if _place_attached_flexes(spec, model):
        model = spec.compile()
    for rec in scene.read_membranes(model).values():
        scene.apply_flex_prestress(model, rec)  # "mujoco-flex" takes its rest shape from the compiled positions
        scene.check_compiled(model, rec)
    return model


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
    checks.check_mjcf_file(path)
    spec = mujoco.MjSpec.from_file(str(path))
    checks.normalise_flexcomp_quats(
        spec, checks.flexcomp_quats(path.read_text(errors="replace"), path.parent), DECLARATION_PREFIX
    )
    return spec, prepare(spec, model=model)


def load_model(source, *, model: str | None = None) -> mujoco.MjModel:
    """Compile an MJCF scene with membranes: the ``MjModel`` (:func:`msmtn_mj.runtime.loading.load` adds the handles).

    Membranes are those declared with ``msmtn:NAME`` texts (:mod:`msmtn_mj.scene.declaration`) and those recorded by
    :func:`~msmtn_mj.scene.spec.add_membrane` in a spec (or a spec written with ``to_xml``); their records are
    :func:`~msmtn_mj.scene.spec.read_membranes` of the model.

    Args:
        source: the scene: a file path, an MJCF string (its first non-blank character is ``<``), an ``MjSpec``
            (prepared in place, then compiled) or a compiled ``MjModel`` with membranes (returned as it is).
        model: override every membrane's elastic model (e.g. ``"mujoco-flex"``); not for an ``MjModel``.

    Raises:
        TypeError: ``source`` is none of these.
        ValueError: ``model`` given with an ``MjModel`` (its membranes are compiled already).
    """
    if isinstance(source, mujoco.MjModel):
        if model is not None:
            raise ValueError("model= cannot switch the membranes of a compiled MjModel: pass its spec or file")
        return source
    if isinstance(source, mujoco.MjSpec):
        prepare(source, model=model)
        return compile_spec(source)
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return load_model_string(source, model=model)
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"source must be a path, an MJCF string, an MjSpec or an MjModel, got {type(source).__name__}")
    spec, _ = load_spec(source, model=model)
    return compile_spec(spec)


def describe(source) -> str:
    """What :func:`load` was given, for a run's summary: the path, or ``<MjSpec>``/``<MjModel>``/``<MJCF string>``."""
    if isinstance(source, mujoco.MjModel):
        return "<MjModel>"
    if isinstance(source, mujoco.MjSpec):
        return "<MjSpec>"
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return "<MJCF string>"
    return str(source)


def load_model_string(xml: str, *, model: str | None = None, assets: dict | None = None) -> mujoco.MjModel:
    """:func:`load_model` for an MJCF string (file assets are resolved against the working directory)."""
    spec = mujoco.MjSpec.from_string(xml, assets=assets or {})
    checks.normalise_flexcomp_quats(spec, checks.flexcomp_quats(xml, Path.cwd()), DECLARATION_PREFIX)
    prepare(spec, model=model)
    return compile_spec(spec)
