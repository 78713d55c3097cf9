"""A sheet held by a moving body: lifted by a servo, it stretches, then settles on its static hanging shape.

Runs ``models/held_sheet/scene.xml``: the sheet's top row is fixed to a bar on a slide joint that a position
servo lifts by 0.1 m. The membrane moves with its holder without straining from the rigid motion, so once the
holder stops the displacements relative to it are those of :func:`msmtn_mj.statics.solve_static` under the
vertices' weight (gravity expressed in the membrane frame).

    python examples/held_sheet.py [--steps 2000] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import numpy as np

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "held_sheet" / "scene.xml"


def main(steps: int = 2000, viewer: bool = False) -> float:
    """Lift and settle for ``steps`` steps; return ``max |u - u_static| / max |u_static|``."""
    with mm.Simulation(SCENE) as sim:
        m, d = sim.model, sim.data
        start = d.xpos[m.body("carriage").id].copy()
        peak = 0.0
        for _ in range(max(1, steps // 50)):
            sim.run(min(50, steps), viewer=viewer)
            peak = max(peak, sim.deflection("sheet"))
        sheet = sim.membranes["sheet"]
        u = sheet.displacements(d)
        _, rot = sheet.frame(d)
        lift = d.xpos[m.body("carriage").id] - start
    rec = sheet.record
    loads = np.outer(rec.masses, rot.T @ m.opt.gravity)  # the weight, in the membrane frame
    static = mm.solve_static(rec.mesh, rec.material, fixed=rec.fixed, loads=loads, model=rec.model)
    error = float(np.abs(u - static).max() / np.abs(static).max())
    print(
        f"{d.time:.3f} s simulated ({sim.callback} callback): holder lifted {lift[2]:.4f} m, peak stretch "
        f"{peak:.5f} m while moving, at rest {np.abs(u).max():.6f} m vs static {np.abs(static).max():.6f} m "
        f"(deviation {error:.2e} of it)"
    )
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.steps, args.viewer)
