"""A ball dropped on a trampoline comes to rest; its deflection against the static solution under its weight.

Runs ``models/trampoline/scene.xml``. At the end the ball's weight is put on the membrane vertices in the
proportions the contacts load them (``qfrc_constraint`` on the vertex dofs), with the vertices' own weight,
and :func:`msmtn_mj.statics.solve_static` gives the deflection the resting ball should cause.

    python examples/trampoline.py [--steps 5000] [--height 0.245] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import mujoco
import numpy as np

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "trampoline" / "scene.xml"


def main(steps: int = 5000, height: float | None = None, viewer: bool = False) -> float:
    """Drop the ball from ``height`` above the membrane (default the scene's, 0.245 m), run ``steps``.

    Returns:
        the relative deviation of the centre deflection from the static one under the ball's weight.
    """
    with mm.Simulation(SCENE) as sim:
        m, d = sim.model, sim.data
        ball = m.body("ball")
        radius = float(m.geom_size[ball.geomadr[0], 0])
        membrane = sim.membranes["bed"]
        rec = membrane.record
        origin, rot = membrane.frame(d)
        touch = origin[2] + rec.radius + radius  # ball centre height where it touches the flat membrane
        if height is not None:
            d.qpos[m.jnt_qposadr[ball.jntadr[0]] + 2] = touch + height
        print(f"ball dropped from {d.xpos[ball.id, 2] - touch:.3f} m above the membrane")
        sim.run(steps, viewer=viewer)
        mujoco.mj_forward(m, d)  # contact forces of the final state, membrane forces on
        u = membrane.displacements(d)
        push = d.qfrc_constraint[membrane.plan.dof]  # (f, 3): contact loads on the vertices, membrane frame
        weight = float(m.body_subtreemass[ball.id] * -m.opt.gravity[2])
    share = push[:, 2] / push[:, 2].sum()
    loads = np.zeros_like(rec.mesh.vertices)
    own_weight = np.outer(rec.masses[rec.free], rot.T @ m.opt.gravity)
    loads[rec.free] = np.outer(share, rot.T @ [0.0, 0.0, -weight]) + own_weight
    static = mm.solve_static(rec.mesh, rec.material, fixed=rec.fixed, loads=loads, model=rec.model)
    centre = int(np.argmax(np.abs(static[:, 2])))
    error = float(abs(u[centre, 2] - static[centre, 2]) / abs(static[centre, 2]))
    print(
        f"{d.time:.3f} s simulated ({sim.callback} callback); contact force {-push[:, 2].sum():.4f} N, "
        f"ball weight {weight:.4f} N"
    )
    print(
        f"centre deflection: MuJoCo {u[centre, 2]:.5f} m, solve_static under the weight "
        f"{static[centre, 2]:.5f} m ({error:.2%} apart)"
    )
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--height", type=float, default=None, help="drop height above the membrane (m)")
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.steps, args.height, args.viewer)
