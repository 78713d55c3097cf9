"""A robot finger presses into a drum membrane: force against indentation, and the static check.

Runs ``models/gripper_drum/scene.xml``: a position servo lowers a finger with a round tip into a rubber drum
clamped in a frame. Prints the contact force against the indentation (the tip's depth below the drum's rest
plane) as the finger goes down. At the end, :func:`msmtn_mj.statics.solve_static` under the loads the contacts
put on the vertices (``qfrc_constraint`` on the vertex dofs) and the vertices' weight gives the drum's shape.

    python examples/gripper_drum.py [--steps 4000] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import mujoco
import numpy as np

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "gripper_drum" / "scene.xml"


def format_table(rows: list[dict]) -> str:
    """``rows`` as aligned plain-text columns, headed by the first row's keys."""
    cells = [list(rows[0])] + [[f"{v:.6g}" if isinstance(v, float) else str(v) for v in r.values()] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in cells)


def main(steps: int = 4000, viewer: bool = False, rows: int = 10) -> float:
    """Press for ``steps`` steps, printing ``rows`` force-indentation samples; return the static deviation.

    Returns:
        the relative deviation of the drum's final peak deflection from the static one.
    """
    table = []
    with mm.Simulation(SCENE) as sim:
        m, d = sim.model, sim.data
        chunk = max(1, steps // rows)
        done = 0
        while done < steps:
            n = min(chunk, steps - done)
            sim.run(n, viewer=viewer)
            done += n
            mujoco.mj_forward(m, d)
            table.append({"t": round(d.time, 4), "indentation (m)": sim.indentation("drum"),
                          "contact force (N)": sim.contact_force("drum"),
                          "drum deflection (m)": sim.deflection("drum")})  # fmt: skip
        membrane = sim.membranes["drum"]
        u = membrane.displacements(d)
        _, rot = membrane.frame(d)
        push = d.qfrc_constraint[membrane.plan.dof]  # (f, 3) contact loads, membrane frame
    print(format_table(table))
    rec = membrane.record
    loads = np.zeros_like(rec.mesh.vertices)
    loads[rec.free] = push + np.outer(rec.masses[rec.free], rot.T @ m.opt.gravity)
    static = mm.solve_static(rec.mesh, rec.material, fixed=rec.fixed, loads=loads, model=rec.model)
    peak = int(np.argmax(np.linalg.norm(static, axis=1)))
    error = float(np.linalg.norm(u[peak] - static[peak]) / np.linalg.norm(static[peak]))
    print(
        f"final: indentation {table[-1]['indentation (m)']:.4f} m, force {table[-1]['contact force (N)']:.4f} N; "
        f"deflection MuJoCo {np.linalg.norm(u[peak]):.5f} m, solve_static {np.linalg.norm(static[peak]):.5f} m "
        f"(relative deviation {error:.1e})"
    )
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.steps, args.viewer)
