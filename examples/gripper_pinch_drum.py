"""A parallel-jaw gripper pinches a pre-tensioned drum fully closed, at the robot's 2 ms with the implicit step.

Runs ``models/parallel_gripper/drum.xml``: the gripper of ``gripper.xml`` (two tendon- and equality-coupled
fingers, one force-limited position actuator, box pads) closes on the centre of a rubber drum (disk radius
35 mm, E 1 MPa, t 0.5 mm, 20 kPa pre-tension, rim fixed) from both sides and is commanded fully closed: the
drum stops the pads at its squeezed thickness. The membrane runs under the native callback's implicit step.
Returns a summary: the gap between the pads against the membrane's squeezed thickness, the pad forces
(``mj_contactForce``) against the membrane's (``efc_J^T efc_force`` on its vertex dofs: action = reaction), and
the cost per simulated second. The helpers here are shared by the other gripper examples.

    python examples/gripper_pinch_drum.py [--seconds 2] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
import time
from pathlib import Path

import mujoco
import numpy as np

import msmtn_mj as mm

MODELS = Path(__file__).resolve().parents[1] / "models" / "parallel_gripper"
PADS = ("pad_top", "pad_bottom")
FINGERS = ("finger_top", "finger_bottom")
_T = mujoco.mjtConstraint
CONTACT_ROWS = (_T.mjCNSTR_CONTACT_FRICTIONLESS, _T.mjCNSTR_CONTACT_PYRAMIDAL, _T.mjCNSTR_CONTACT_ELLIPTIC)


def ids(model: mujoco.MjModel, kind, names) -> list[int]:
    """MuJoCo ids of ``names`` of object type ``kind``."""
    return [mujoco.mj_name2id(model, kind, n) for n in names]


def pad_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """``(2, 3)`` world force the contacts exert on each pad (top, bottom), by ``mj_contactForce``."""
    pads = ids(model, mujoco.mjtObj.mjOBJ_GEOM, PADS)
    out, f6 = np.zeros((2, 3)), np.zeros(6)
    for i in range(data.ncon):
        con = data.contact[i]
        if con.efc_address < 0:
            continue
        for k, pad in enumerate(pads):
            if pad in con.geom:
                mujoco.mj_contactForce(model, data, i, f6)
                world = con.frame.reshape(3, 3).T @ f6[:3]  # on side 2, along the normal from side 1
                out[k] += world if con.geom[1] == pad else -world
    return out


def membrane_forces(model: mujoco.MjModel, data: mujoco.MjData, membrane) -> np.ndarray:
    """``(2, 3)`` world force each pad's contacts exert on the membrane's free vertices: ``J^T f`` on its dofs.

    Another route than :func:`pad_forces`: MuJoCo's constraint Jacobian and forces (``efc_J^T efc_force`` of the
    pad's contact rows, ``mj_mulJacTVec``), mapped through the vertices' slide axes.
    """
    pads = ids(model, mujoco.mjtObj.mjOBJ_GEOM, PADS)
    plan = membrane.plan
    axes = data.xaxis[plan.joint]  # (f, 3, 3) world axis of each vertex dof
    out = np.zeros((2, 3))
    for i in range(data.ncon):
        con = data.contact[i]
        if con.efc_address < 0:
            continue
        for k, pad in enumerate(pads):
            if pad in con.geom:
                rows = np.flatnonzero((data.efc_id == i) & np.isin(data.efc_type, CONTACT_ROWS))
                force, qfrc = np.zeros(data.nefc), np.zeros(model.nv)
                force[rows] = data.efc_force[rows]
                mujoco.mj_mulJacTVec(model, data, qfrc, force)
                out[k] += np.einsum("fc,fcw->w", qfrc[plan.dof], axes)
    return out


def pad_gap(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Distance between the pads' inner faces (m), from their geoms' world poses."""
    top, bottom = ids(model, mujoco.mjtObj.mjOBJ_GEOM, PADS)
    half = model.geom_size[[top, bottom], 2]
    return float((data.geom_xpos[top, 2] - half[0]) - (data.geom_xpos[bottom, 2] + half[1]))


def pad_penetration(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """``(2,)`` mean contact penetration of each pad (m, > 0 inside): minus its contacts' mean distance."""
    pads = ids(model, mujoco.mjtObj.mjOBJ_GEOM, PADS)
    out, count = np.zeros(2), np.zeros(2)
    for i in range(data.ncon):
        con = data.contact[i]
        for k, pad in enumerate(pads):
            if pad in con.geom and con.efc_address >= 0:
                out[k] += -float(con.dist)
                count[k] += 1
    return out / np.maximum(count, 1)


def run(scene: Path, seconds: float, *, callback: str = "native", viewer: bool = False, rows: int = 10,
        probe=None, each_step=None, variant: str = "implicit") -> dict:  # fmt: skip
    """Run ``scene`` with the implicit step for ``seconds``; ``probe(sim)`` is called after each row's chunk.

    ``each_step(sim)``, where given, is called before every step (the steps then run one by one). ``variant``
    (``benchmarks/grasps.py``): ``"implicit"`` at the scene's 2 ms; ``"explicit"``: the package's forces explicit
    at 0.9x the stable estimate; ``"flex-discrete"``: MuJoCo's own flex under ``integrator="discrete"`` at 2 ms.

    Returns the shared part of a summary: time, steps, wall time and its cost per simulated second, the pad
    forces and the membrane's, their largest mismatch, the gap between the pads, the finger travel, the
    actuator force, the per-row ``table``, MuJoCo's nonzero ``warnings``, the membrane's ``mass``, and
    ``squeezed_thickness``: the membrane's contact thickness (twice the flex radius) less the pads' mean
    penetrations into it, which the gap equals when the membrane is what stops the pads.
    """
    sim = mm.Simulation(scene, implicit=variant == "implicit", callback=callback,
                        model="mujoco-flex" if variant == "flex-discrete" else None)  # fmt: skip
    name = next(iter(sim.membranes))
    if variant == "explicit":
        sim.model.opt.timestep = 0.9 * mm.stable_timestep_for_model(sim.model, sim.membranes)[name].dt_limit
    elif variant == "flex-discrete":
        sim.model.opt.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    with sim:
        m, d = sim.model, sim.data
        qadr = [m.jnt_qposadr[j] for j in ids(m, mujoco.mjtObj.mjOBJ_JOINT, FINGERS)]
        grip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "grip")
        steps = int(round(seconds / m.opt.timestep))
        table, chunk, done, peak, wall = [], max(1, steps // rows), 0, 0.0, 0.0
        while done < steps:
            n = min(chunk, steps - done)
            start = time.perf_counter()
            if each_step is None:
                sim.run(n, viewer=viewer)
            else:
                for _ in range(n):
                    each_step(sim)
                    sim.run(1, viewer=viewer)
            wall += time.perf_counter() - start
            done += n
            pads = pad_forces(m, d)
            peak = max(peak, float(np.abs(pads[:, 2]).max()))
            row = {"t (s)": round(d.time, 3), "gap (mm)": round(1e3 * pad_gap(m, d), 4), "contacts": d.ncon,
                   "pad force z (N)": np.round(pads[:, 2], 4).tolist(),
                   "grip force (N)": round(float(d.actuator_force[grip]), 3)}  # fmt: skip
            if probe is not None:
                row.update(probe(sim))
            table.append(row)
        pads, on_membrane = pad_forces(m, d), membrane_forces(m, d, sim.membranes[name])
        out = {
            "scene": scene.name, "callback": sim.callback, "timestep": float(m.opt.timestep),
            "sim_time": float(d.time), "steps": steps, "wall_time": wall, "wall_per_sim_second": wall / d.time,
            "contacts": int(d.ncon), "pad_force": pads, "membrane_force": on_membrane,
            "reaction_error": float(np.abs(pads + on_membrane).max()), "peak_pad_force": peak,
            "gap": pad_gap(m, d), "travel": d.qpos[qadr].copy(), "penetration": pad_penetration(m, d),
            "grip_force": float(d.actuator_force[grip]), "radius": float(m.flex_radius[0]), "table": table,
        }  # fmt: skip
        out["final"] = {"qpos": d.qpos.copy(), "qvel": d.qvel.copy()}
        out["squeezed_thickness"] = 2.0 * out["radius"] - float(out["penetration"].sum())
        out["warnings"] = sim.warnings()  # MuJoCo's warning counters that are not zero
        out["mass"] = float(sim.membranes[name].record.masses.sum())  # the membrane's, fixed vertices included
    return out


def main(seconds: float = 2.0, viewer: bool = False, callback: str = "native", variant: str = "implicit") -> dict:
    """Pinch the drum for ``seconds``; print the table and return the summary (see :func:`run`)."""
    out = run(MODELS / "drum.xml", seconds, callback=callback, viewer=viewer, variant=variant)
    for row in out.pop("table"):
        print(row)
    print(f"gap {1e3 * out['gap']:.4f} mm, squeezed thickness {1e3 * out['squeezed_thickness']:.4f} mm "
          f"(flex skin {2e3 * out['radius']:.2f} mm); pad forces {np.round(out['pad_force'], 4).tolist()} N, "
          f"on the membrane {np.round(out['membrane_force'], 4).tolist()} N (mismatch {out['reaction_error']:.1e}); "
          f"{out['wall_per_sim_second']:.1f} s per simulated second")  # fmt: skip
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.seconds, args.viewer)
