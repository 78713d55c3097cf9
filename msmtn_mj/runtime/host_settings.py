"""MuJoCo settings that switch installed membranes off or change what they do: refused, checked, warned.

Both callbacks (:mod:`msmtn_mj.runtime.python.callback`, :mod:`msmtn_mj.runtime.native.callback`) call :func:`refuse`
when a context is entered and :func:`check` in their ``check()`` and on leaving (the flags may change after install):

- ``mjDSBL_SPRING | mjDSBL_DAMPER`` (``<flag spring="disable" damper="disable"/>``): MuJoCo then skips the whole
  passive stage and never calls ``mjcb_passive``, so the membranes would free-fall with no guard running.
  Refused (:class:`HostSettingError`).
- ``mjDSBL_SPRING`` alone: MuJoCo drops its own flex elasticity, so a ``"mujoco-flex"`` membrane free-falls:
  refused for those; the spring-model membranes keep their elasticity, said once (:class:`HostSettingWarning`).
- ``mjDSBL_DAMPER`` alone: MuJoCo drops its own flex damping and joint damping (the mass damping of a
  membrane without a flex); the callbacks then drop the damping they add too (the explicit mass damping of a
  membrane with a flex, Kelvin--Voigt), so that the flag means the same for every membrane; said once. An
  implicit membrane integrates its mass damping inside its step, which the flag cannot reach: refused.
- ``mjDSBL_AUTORESET`` cleared while a guarded context runs: MuJoCo would reset a blow-up to ``qpos0``
  silently. :func:`check` raises.
- an integrator other than Euler or implicitfast for implicit membranes (RK4 calls the callback four times per
  step, ``implicit`` solves the velocity derivatives itself): :func:`check` raises.
- ``mjENBL_SLEEP``: MuJoCo may put a membrane's vertex trees to sleep (those without a flex: 1 % off the static
  shape, and later loads move nothing). :func:`keep_awake` sets their trees' sleep policy to
  ``mjSLEEP_NEVER`` while installed (MuJoCo keeps constraint-free flex trees awake itself).
"""

from __future__ import annotations

import warnings

import mujoco
import numpy as np

_SPRING = int(mujoco.mjtDisableBit.mjDSBL_SPRING)
_DAMPER = int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
_AUTORESET = int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
#: The integrators an implicit membrane runs under.
IMPLICIT_INTEGRATORS = (int(mujoco.mjtIntegrator.mjINT_EULER), int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST))
_NEVER = int(mujoco.mjtSleepPolicy.mjSLEEP_NEVER)


class HostSettingError(ValueError):
    """A MuJoCo setting (or a change made while installed) switches the membranes off or breaks their step."""


class HostSettingWarning(RuntimeWarning):
    """A MuJoCo setting changes what the membranes do (their damping, MuJoCo's own springs), said once."""


def _both_off(model: mujoco.MjModel) -> bool:
    return int(model.opt.disableflags) & (_SPRING | _DAMPER) == _SPRING | _DAMPER


def damping_off(model: mujoco.MjModel) -> bool:
    """Whether ``mjDSBL_DAMPER`` is set: the membranes' damping is off (module docstring)."""
    return bool(int(model.opt.disableflags) & _DAMPER)


def problems(model: mujoco.MjModel, *, flex: list[str], implicit_damped: list[str], implicit: bool,
             autoreset_off: bool = False) -> list[str]:  # fmt: skip
    """What in ``model``'s settings stops the membranes now, one sentence each (empty: nothing).

    Args:
        model: the compiled model.
        flex: names of the ``"mujoco-flex"`` membranes (MuJoCo computes their elasticity).
        implicit_damped: names of the implicit membranes with mass damping.
        implicit: some membrane runs an implicit step.
        autoreset_off: the context switched automatic reset off and expects it off.
    """
    out = []
    flags = int(model.opt.disableflags)
    if _both_off(model):
        out.append(
            'springs and dampers are both disabled (mjDSBL_SPRING | mjDSBL_DAMPER, <flag spring="disable" '
            'damper="disable"/>): MuJoCo then never calls the passive callback, so the membranes add no force and '
            "free-fall unguarded; clear one of the two flags (model.opt.disableflags &= ~mujoco.mjtDisableBit."
            "mjDSBL_SPRING)"
        )
    elif flags & _SPRING and flex:
        out.append(
            f"springs are disabled (mjDSBL_SPRING): MuJoCo switches the elasticity of its own flex off, so the "
            f"'mujoco-flex' membrane {flex[0]!r} free-falls; clear the flag or use a spring model (model='msmtn')"
        )
    if flags & _DAMPER and implicit_damped and not _both_off(model):
        out.append(
            f"dampers are disabled (mjDSBL_DAMPER) but the implicit membrane {implicit_damped[0]!r} integrates its "
            "mass damping inside its step, which the flag cannot switch off; clear the flag or give it damping=0"
        )
    if autoreset_off and not flags & _AUTORESET:
        out.append(
            "MuJoCo's automatic reset was switched back on (mjDSBL_AUTORESET cleared) while the membranes are "
            "guarded: MuJoCo would reset a blow-up to qpos0 at time 0 and hide it; leave mjDSBL_AUTORESET set while "
            "installed (the context restores the flag when left)"
        )
    if implicit and int(model.opt.integrator) not in IMPLICIT_INTEGRATORS:
        bad = mujoco.mjtIntegrator(int(model.opt.integrator)).name
        out.append(
            f"the integrator is {bad}: implicit membranes need Euler or implicitfast (RK4 calls the callback four "
            "times per step); set model.opt.integrator to one of them, or install without implicit"
        )
    return out


def refuse(model: mujoco.MjModel, **kinds) -> None:
    """Raise :class:`HostSettingError` for :func:`problems` at install; warn once for the flags that change things.

    Args:
        model: the compiled model.
        **kinds: as :func:`problems`, plus ``damped``: names of the membranes with explicit damping (mass
            damping or Kelvin--Voigt) and ``elastic``: names of the spring-model membranes.
    """
    damped, elastic = kinds.pop("damped", []), kinds.pop("elastic", [])
    found = problems(model, **kinds)
    if found:
        raise HostSettingError("; and ".join(found))
    flags = int(model.opt.disableflags)
    if flags & _DAMPER and damped:
        warnings.warn(
            f"dampers are disabled (mjDSBL_DAMPER): the damping of membrane {damped[0]!r} is off while the flag is "
            "set, as MuJoCo's own flex and joint damping are; clear the flag to keep it",
            HostSettingWarning,
            stacklevel=3,
        )
    if flags & _SPRING and elastic:
        warnings.warn(
            f"springs are disabled (mjDSBL_SPRING): MuJoCo's own springs and flex elasticity are off, membrane "
            f"{elastic[0]!r} keeps its elastic forces (it is the installed model); clear the flag to match MuJoCo",
            HostSettingWarning,
            stacklevel=3,
        )


def check(model: mujoco.MjModel, **kinds) -> None:
    """Raise :class:`HostSettingError` for :func:`problems` found while running (named, with the fix)."""
    found = problems(model, **kinds)
    if found:
        raise HostSettingError("while the membranes were installed: " + "; and ".join(found))


def keep_awake(model: mujoco.MjModel, bodies: np.ndarray) -> dict[int, int]:
    """Set the sleep policy of the trees holding ``bodies`` to ``mjSLEEP_NEVER``; the previous policies.

    Args:
        model: the compiled model.
        bodies: ``(k,) int`` body ids (the membranes' vertex bodies).

    Returns:
        ``{tree id: previous policy}`` for :func:`restore_sleep`.
    """
    bodies = np.asarray(bodies, dtype=int).ravel()
    trees = np.unique(model.body_treeid[bodies]) if bodies.size else np.zeros(0, dtype=int)
    trees = trees[trees >= 0]
    before = {int(t): int(model.tree_sleep_policy[t]) for t in trees}
    if trees.size:
        model.tree_sleep_policy[trees] = _NEVER
    return before


def restore_sleep(model: mujoco.MjModel, before: dict[int, int]) -> None:
    """Undo :func:`keep_awake`."""
    for tree, policy in before.items():
        model.tree_sleep_policy[tree] = policy


class CallbackReplacedError(RuntimeError):
    """The passive callback was replaced while membranes were installed: they stopped acting."""


def chain_holds(current, is_ours) -> bool:
    """Whether the installed passive callback ``current`` is ours or chains to ours through membrane contexts.

    Args:
        current: ``mujoco.get_mjcb_passive()``.
        is_ours: ``is_ours(callback) -> bool``.
    """
    node, seen = current, 0
    while node is not None and seen < 1000:
        if is_ours(node):
            return True
        node = getattr(node, "_previous", None) if hasattr(node, "_previous") else None
        seen += 1
    return False


def replaced_message(current, what: str) -> str:
    """The :class:`CallbackReplacedError` text: what replaced ``what`` and the fix."""
    return (
        f"the passive callback was replaced by {current!r} while {what} were installed, and it does not chain them: "
        "the membranes add no force since; install the other library's callback before entering the membrane "
        "context (which chains it), or leave the context first"
    )


_AUTORESET_HOLDS: dict[int, list[int]] = {}  # model address -> [guarded contexts holding it off, the user's bit]


def hold_autoreset_off(model: mujoco.MjModel) -> None:
    """Set ``mjDSBL_AUTORESET`` on ``model`` for a guarded context of either backend (counted per model).

    The first hold remembers the user's setting; :func:`release_autoreset` by the last one restores it, in whatever
    order Python and native contexts on one model leave.
    """
    entry = _AUTORESET_HOLDS.setdefault(model._address, [0, 0])
    if entry[0] == 0:
        entry[1] = int(model.opt.disableflags) & _AUTORESET
    entry[0] += 1
    model.opt.disableflags |= _AUTORESET


def release_autoreset(model: mujoco.MjModel) -> None:
    """Undo one :func:`hold_autoreset_off`; the last one restores the user's setting."""
    entry = _AUTORESET_HOLDS.get(model._address)
    if entry is None:
        return
    entry[0] -= 1
    if entry[0] <= 0:
        model.opt.disableflags = (int(model.opt.disableflags) & ~_AUTORESET) | entry[1]
        del _AUTORESET_HOLDS[model._address]
