"""Contact a membrane's step cannot hold: named at install, before the run diverges.

Flat, hard faces (a box pad, a mesh finger, a plane) pressed on a membrane whose elastic forces enter MuJoCo's
step explicitly pump energy into it, whatever the timestep: under a flat face most vertices carry almost no
normal load, the contact set switches about 8 contacts on or off every step, and each switch adds energy; a smaller
step only delays the divergence (``docs/MUJOCO_NOTES.md``, "Flat pads"). A sphere or capsule on the same servo
holds. What holds a flat pad is the elastic stiffness in the same solve as the contact: this package's implicit
step (``implicit=True``, which holds the contact rows) or MuJoCo's own flex under ``integrator="discrete"``.

:func:`check_contact_coupling` finds, for each membrane, the flat geoms that can touch it (by ``contype`` /
``conaffinity``): those on moving bodies other than the one holding it (pads, fingers), and for a membrane with
no fixed vertex also the static ones (the floor or table it will lie on); it warns once
(:class:`ContactCouplingWarning`) where they meet an explicit step. The implicit step holds frictionless,
pyramidal and elliptic contacts (:mod:`msmtn_mj.runtime.native.constraints`).
"""

from __future__ import annotations

import warnings
import weakref

import mujoco
import numpy as np

_G = mujoco.mjtGeom
#: Geom types with flat faces (a cylinder's caps, a mesh's facets, a height field's cells).
FLAT_GEOMS = (_G.mjGEOM_PLANE, _G.mjGEOM_HFIELD, _G.mjGEOM_BOX, _G.mjGEOM_MESH, _G.mjGEOM_CYLINDER)
_WARNED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # membrane handle -> set of messages


class ContactCouplingWarning(UserWarning):
    """A membrane's contact that its step cannot hold faithfully (module docstring)."""


def flat_contacts(model: mujoco.MjModel, membrane) -> list[str]:
    """Names (or ``"geom N"``) of the flat geoms that can collide with ``membrane``'s flex; ``[]`` without one."""
    flex = getattr(membrane.record, "flex", None)
    fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, flex) if flex else -1
    if fid < 0:
        return []
    ftype, faff = int(model.flex_contype[fid]), int(model.flex_conaffinity[fid])
    if ftype == 0 and faff == 0:
        return []
    flat = np.isin(model.geom_type, FLAT_GEOMS)
    touch = ((model.geom_contype & faff) != 0) | ((model.geom_conaffinity & ftype) != 0)
    weld = model.body_weldid[model.geom_bodyid]
    holder = model.body_weldid[membrane.plan.parent]  # the frame holding the rim moves with it: it does not press
    moving = (weld != 0) & (weld != holder)
    held = len(membrane.plan.free) < membrane.mesh.n_vertices
    static = (weld == 0) & (not held)  # a free membrane comes to lie on the floor, the table
    found = np.flatnonzero(flat & touch & (moving | static))
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom {int(g)}" for g in found]


def contact_coupling_problems(model: mujoco.MjModel, membrane, *, implicit: bool) -> list[str]:
    """What ``membrane``'s step cannot hold in ``model`` (one sentence each; ``[]`` when nothing)."""
    out = []
    flat = flat_contacts(model, membrane)
    if not flat:
        return out
    shown = ", ".join(repr(g) for g in flat[:4]) + (f" and {len(flat) - 4} more" if len(flat) > 4 else "")
    discrete = model.opt.integrator == getattr(mujoco.mjtIntegrator, "mjINT_DISCRETE", -1)
    if membrane.mujoco_flex and not discrete:
        out.append(f"membrane {membrane.name!r} (mujoco-flex) can touch flat geoms {shown}: under this integrator "
                   "its elastic forces meet a flat, hard face explicitly, which pumps energy into it until it "
                   "diverges (a smaller timestep only delays it); use integrator=\"discrete\", or a package model "
                   "with implicit=True")  # fmt: skip
    elif not membrane.mujoco_flex and not implicit:
        out.append(f"membrane {membrane.name!r} can touch flat geoms {shown}: with explicit membrane forces a "
                   "flat, hard face pumps energy into the membrane until it diverges (a smaller timestep only "
                   "delays it); install with implicit=True, whose step holds the contact rows")  # fmt: skip
    return out


def check_contact_coupling(model: mujoco.MjModel, membranes, *, implicit: bool, warn: bool = True) -> list[str]:
    """Warn once per membrane and problem (:class:`ContactCouplingWarning`); return every problem found."""
    found = []
    for mem in membranes:
        for text in contact_coupling_problems(model, mem, implicit=implicit):
            found.append(text)
            seen = _WARNED.setdefault(mem, set())
            if warn and text not in seen:
                seen.add(text)
                warnings.warn(text, ContactCouplingWarning, stacklevel=3)
    return found
