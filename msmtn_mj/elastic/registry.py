"""The one registry of elastic model names: every list of model names in the package derives from it.

- :data:`SPRING_MODELS` (:mod:`msmtn_mj.elastic.forces`): the spring models, built by
  :class:`~msmtn_mj.elastic.forces.SpringModel`; :data:`FEM_MODELS`: the CST references of
  :mod:`msmtn_mj.elastic.fem`. :data:`BUILTIN_MODELS` is both, the documented names.
- :data:`MODELS`: factories ``(mesh, material) -> model`` by name, the built-in ones and those added by
  :func:`register_model`; :func:`python_models` lists them, :func:`build` builds one.
- :data:`MUJOCO_FLEX`: MuJoCo's own flex membrane, a name a scene accepts (:func:`scene_models`) but no Python model.

Lists elsewhere are derived from these (``msmtn_mj.statics.MODELS`` is :data:`MODELS`,
``msmtn_mj.scene.spec.MODEL_NAMES`` is :data:`BUILTIN_MODELS`) or tied to them by a test
(``tests/test_validation.py``: ``runtime.native.kernels.KINDS``, the ``msmtn-mj`` tables' model lists).
"""

from __future__ import annotations

from functools import partial
from typing import Callable

from msmtn_mj.elastic.fem import LinearFem, NeoHookeanFem, StVKFem
from msmtn_mj.elastic.forces import SPRING_MODELS, SpringModel
from msmtn_mj.elastic.hyperelastic import HyperelasticFem

#: The CST finite-element references: geometrically nonlinear StVK, linear, and compressible neo-Hookean
#: (plane stress, isotropic materials only).
FEM_MODELS = ("fem", "fem-linear", "fem-neohookean")
#: The built-in models, in the order the documentation lists them.
BUILTIN_MODELS = SPRING_MODELS + FEM_MODELS
#: The incompressible hyperelastic CST membrane of a ``Material.rubber`` law (issue 25). Registered in
#: :data:`MODELS` but not yet one of :data:`BUILTIN_MODELS`: the tables, the native kernels and the app's lists that
#: are tied to the built-in names do not know it yet (``docs/rubber.md``).
RUBBER_MODELS = ("fem-rubber",)
#: MuJoCo's own flex membrane (StVK, isotropic), computed by MuJoCo: a scene model, not a Python one.
MUJOCO_FLEX = "mujoco-flex"

#: Elastic models by name: ``factory(mesh, material) -> model``. Extend with :func:`register_model`.
MODELS: dict[str, Callable] = {name: partial(SpringModel, model=name) for name in SPRING_MODELS}
MODELS.update({"fem": StVKFem, "fem-linear": LinearFem, "fem-neohookean": NeoHookeanFem})
MODELS["fem-rubber"] = HyperelasticFem


def register_model(name: str, factory: Callable, *, replace: bool = False) -> None:
    """Make ``model=name`` (``solve_static``, ``add_membrane``, ...) build its model with ``factory(mesh, material)``.

    Args:
        name: model name.
        factory: callable ``(mesh, material) -> model`` with ``energy``, ``forces`` and ``tangent``.
        replace: allow replacing a different factory already registered under ``name``.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"model name must be a non-empty string, got {name!r}")
    if name == MUJOCO_FLEX:
        raise ValueError(f"model name {name!r} is MuJoCo's own flex membrane and cannot be registered")
    if not callable(factory):
        raise TypeError(f"factory for model {name!r} must be callable, got {factory!r}")
    if name in MODELS and MODELS[name] is not factory and not replace:
        raise ValueError(f"model {name!r} is already registered ({MODELS[name]!r}); pass replace=True")
    MODELS[name] = factory


def python_models() -> tuple[str, ...]:
    """Names of the models with a Python implementation: the built-in ones, then the registered ones."""
    return tuple(MODELS)


def scene_models() -> tuple[str, ...]:
    """Names a scene's membrane accepts: :func:`python_models` and :data:`MUJOCO_FLEX`."""
    return python_models() + (MUJOCO_FLEX,)


def build(name: str, mesh, material):
    """The model ``name`` of :data:`MODELS` for ``mesh`` and ``material`` (looked up when called).

    Raises:
        ValueError: ``name`` is not registered.
    """
    if name not in MODELS:
        raise ValueError(f"elastic model {name!r} is not available, have {sorted(MODELS)}")
    return MODELS[name](mesh, material)
