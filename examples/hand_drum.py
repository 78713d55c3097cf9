"""A three-finger hand with its own default classes closes on a rubber drum, which stops its fingers.

Runs ``models/hand_drum/scene.xml`` (``hand.xml`` included, with limits, armature and friction loss in its
main ``<default>``): position servos close the three knuckles towards 1 rad, which would put the fingertips
29 mm below the drum's rest plane; the drum stops them short. Prints the knuckle angles and the contact force
on the membrane against time, then checks action = reaction: the membrane's contact force (``J^T f`` at its
vertices, :meth:`msmtn_mj.Membrane.contact_force`) against the contact forces on the fingertips
(``mj_contactForce``), and runs the same hand once more with the drum's contact switched off, where the
fingers reach their target.

    python examples/hand_drum.py [--seconds 2] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import mujoco
import numpy as np

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "hand_drum" / "scene.xml"
KNUCKLES = ("knuckle1", "knuckle2", "knuckle3")
TIPS = ("tip1", "tip2", "tip3")


def format_table(rows: list[dict]) -> str:
    """``rows`` as aligned plain-text columns, headed by the first row's keys."""
    cells = [list(rows[0])] + [[f"{v:.6g}" if isinstance(v, float) else str(v) for v in r.values()] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in cells)


def fingertip_force(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """``(3,)`` world force the contacts exert on the fingertips (each contact's force, signed by its side)."""
    tips = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, t) for t in TIPS}
    total, f6 = np.zeros(3), np.zeros(6)
    for i in range(data.ncon):
        con = data.contact[i]
        if con.efc_address < 0 or not tips.intersection(con.geom):
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        world = con.frame.reshape(3, 3).T @ f6[:3]  # on side 2, along the normal from side 1
        total += world if con.geom[1] in tips else -world
    return total


def run(seconds: float, *, drum_contact: bool = True, viewer: bool = False, rows: int = 10) -> dict:
    """Close the hand for ``seconds``; return the final angles, targets and forces (and print a table)."""
    with mm.Simulation(SCENE) as sim:
        m, d = sim.model, sim.data
        if not drum_contact:
            fid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "drum")
            m.flex_contype[fid] = m.flex_conaffinity[fid] = 0
        qadr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in KNUCKLES]
        steps = int(round(seconds / m.opt.timestep))
        table, chunk, done = [], max(1, steps // rows), 0
        while done < steps:
            n = min(chunk, steps - done)
            sim.run(n, viewer=viewer)
            done += n
            report = sim.membranes["drum"].contact_force(m, d)
            table.append({"t (s)": round(d.time, 3), "knuckles (rad)": np.round(d.qpos[qadr], 4).tolist(),
                          "target (rad)": round(float(d.ctrl[0]), 4), "contacts": report.count,
                          "drum contact force z (N)": round(float(report.total[2]), 5)})  # fmt: skip
        report = sim.membranes["drum"].contact_force(m, d)
        out = {
            "angles": d.qpos[qadr].copy(),
            "target": d.ctrl[:3].copy(),
            "contacts": report.count,
            "membrane_force": report.vertex.sum(axis=0),
            "membrane_total": report.total,
            "finger_force": fingertip_force(m, d),
            "deflection": sim.deflection("drum"),
        }
    print(format_table(table))
    return out


def main(seconds: float = 2.0, viewer: bool = False) -> dict:
    """The run with the drum, the run without its contact, and the action = reaction check; returns both runs."""
    pressed = run(seconds, viewer=viewer)
    free = run(seconds, drum_contact=False)
    short = pressed["target"] - pressed["angles"]
    print(f"with the drum: knuckles {np.round(pressed['angles'], 4)} rad, {np.round(short, 4)} short of the target; "
          f"drum deflection {pressed['deflection']:.4f} m")  # fmt: skip
    print(f"without its contact: knuckles {np.round(free['angles'], 4)} rad")
    print(f"membrane contact force {np.round(pressed['membrane_force'], 5)} N (J^T f at its vertices), "
          f"on the fingertips {np.round(pressed['finger_force'], 5)} N")  # fmt: skip
    return {"pressed": pressed, "free": free}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.seconds, args.viewer)
