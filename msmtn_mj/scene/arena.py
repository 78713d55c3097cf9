"""The ``mjData`` arena a scene with large membranes needs, set where MuJoCo would guess it.

Left unset (``spec.memory = -1``, ``<size memory="-1"/>``), MuJoCo's compiler guesses the arena from the model's
sizes, about 400 bytes per pair of bodies in a membrane scene (measured on MuJoCo 4.2: 1.0 GB at 1,522 bodies,
4.7 GB at 3,482; a 50,000-triangle membrane fails to compile with "Could not allocate memory"), while a step takes
2 bytes per pair (the collision broadphase, with contacts or without: 2.00 bytes per pair from 1,522 to 14,162
bodies) plus its contacts and constraints. Every ``mjData`` allocates the whole arena.

:func:`size_arena` (called by :func:`~msmtn_mj.scene.spec.add_membrane`) therefore sets ``spec.memory`` for scenes of
more than :data:`SIZED_FROM_BODIES` bodies to :data:`COLLISION_BYTES_PER_BODY_PAIR` per pair plus
:data:`HEADROOM`, and grows it as membranes are added. A size the user set (``spec.memory``, or the legacy
``njmax`` / ``nstack`` / ``nconmax``) is kept. A scene whose contacts need more raises MuJoCo's own "stack
overflow" at the step (the guard reports it); set ``spec.memory`` larger then.
"""

from __future__ import annotations

import mujoco

#: Bodies beyond which the arena is sized here (MuJoCo's guess is then about 0.4 GB and grows as the square).
SIZED_FROM_BODIES = 1000
#: Bytes per pair of bodies that MuJoCo's collision broadphase takes from the arena (measured, MuJoCo 4.2).
COLLISION_BYTES_PER_BODY_PAIR = 2
#: Bytes left for contacts, constraints and the solver on top of the broadphase.
HEADROOM = 256 * 2**20

_SET: dict[int, int] = {}  # id(spec) -> the spec.memory this module set (a later change by the user wins)


def arena_bytes(nbody: int) -> int:
    """The arena :func:`size_arena` gives a scene of ``nbody`` bodies."""
    return COLLISION_BYTES_PER_BODY_PAIR * int(nbody) ** 2 + HEADROOM


def size_arena(spec: mujoco.MjSpec) -> int | None:
    """Set ``spec.memory`` for a scene of more than :data:`SIZED_FROM_BODIES` bodies; the size set, or ``None``.

    Only where MuJoCo would guess (``memory``, ``njmax``, ``nstack`` and ``nconmax`` all ``-1``; ``nconmax`` enters
    the guess) or where this function set the present value (a membrane added since). Also for membranes declared
    in MJCF (:func:`msmtn_mj.scene.mjcf.prepare`).
    """
    ours = _SET.get(id(spec))
    guessed = spec.memory == -1 and spec.njmax == -1 and spec.nstack == -1 and spec.nconmax == -1
    if not (guessed or (ours is not None and spec.memory == ours)):
        return None
    nbody = len(spec.bodies) + 1  # the world body too, as MjModel.nbody counts it
    if nbody <= SIZED_FROM_BODIES:
        return None
    spec.memory = _SET[id(spec)] = arena_bytes(nbody)
    return spec.memory
