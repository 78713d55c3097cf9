"""Load an MJCF scene with membranes: the compiled model and its membrane handles.

:func:`load` is :func:`msmtn_mj.scene.mjcf.load_model` (declared and recorded membranes made ready, compiled,
checked) followed by :func:`~msmtn_mj.runtime.membrane.membranes_from_model`, the handles both backends take.
"""

from __future__ import annotations

from msmtn_mj.runtime.membrane import membranes_from_model
from msmtn_mj.scene import mjcf


def load(source, *, model: str | None = None):
    """Compile an MJCF scene with membranes: ``(mj_model, {name: Membrane})``, ready for ``install``.

    Membranes are those declared with ``msmtn:NAME`` texts (:mod:`msmtn_mj.scene.declaration`) and those recorded by
    :func:`~msmtn_mj.scene.spec.add_membrane` in a spec (or a spec written with ``to_xml``).

    Args:
        source: the scene: a file path, an MJCF string (its first non-blank character is ``<``), an ``MjSpec``
            (prepared in place, then compiled) or a compiled ``MjModel`` with membranes.
        model: override every membrane's elastic model (e.g. ``"mujoco-flex"``); not for an ``MjModel``.

    Returns:
        ``(mujoco.MjModel, dict[str, msmtn_mj.runtime.membrane.Membrane])``.

    Raises:
        TypeError: ``source`` is none of these.
        ValueError: ``model`` given with an ``MjModel`` (its membranes are compiled already).
    """
    mj_model = mjcf.load_model(source, model=model)
    return mj_model, membranes_from_model(mj_model)


def load_string(xml: str, *, model: str | None = None, assets: dict | None = None):
    """:func:`load` for an MJCF string (file assets are resolved against the working directory)."""
    mj_model = mjcf.load_model_string(xml, model=model, assets=assets)
    return mj_model, membranes_from_model(mj_model)
