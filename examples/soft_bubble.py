"""A soft bubble inflated by a pressure ramp set on the membrane handle while it runs; its dome height.

Loads ``models/soft_bubble/scene.xml`` (a clamped circular silicone membrane, mesh from a file) and raises
``membrane.pressure`` step by step from 0 to ``pressure`` over the first 60 % of the run, then holds it (the
scene's own ``pressure:`` schedule is bypassed: this is what a controller would do). The final centre rise is
compared with :func:`msmtn_mj.statics.solve_static` at that pressure and under the vertices' weight; Hencky's
closed form for a clamped circular membrane (``w0 = 0.653 a (p a / E t)^(1/3)`` at ``nu = 0.3``, small strains,
no weight) is printed for scale.

    python examples/soft_bubble.py [--steps 3000] [--pressure 200] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import mujoco
import numpy as np

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "soft_bubble" / "scene.xml"


def main(steps: int = 3000, pressure: float = 200.0, viewer: bool = False) -> float:
    """Inflate to ``pressure`` (Pa) over ``0.6 steps`` steps, hold; return the centre rise's static deviation."""
    model, membranes = mm.load(SCENE)
    data = mujoco.MjData(model)
    bubble = membranes["bubble"]
    handle = None
    if viewer:
        from mujoco import viewer as mj_viewer  # needs a display

        handle = mj_viewer.launch_passive(model, data)
    ramp = max(1, int(0.6 * steps))
    with mm.install(model, membranes):
        for k in range(steps):
            bubble.pressure = pressure * min(1.0, k / ramp)  # read by the callback on every call
            mujoco.mj_step(model, data)
            if handle is not None:
                handle.sync()
    if handle is not None:
        handle.close()
    u = bubble.displacements(data)
    rec = bubble.record
    weight = np.outer(rec.masses, bubble.frame(data)[1].T @ model.opt.gravity)
    # 20 load steps: with the default 5, the MSMTN solve jumps to another, higher-energy equilibrium (a dome
    # 25 % higher); 20 follow the branch that the inflating dynamics takes.
    static = mm.solve_static(
        rec.mesh, rec.material, fixed=rec.fixed, loads=weight, pressure=pressure, model=rec.model, steps=20
    )
    centre = int(np.argmin(np.linalg.norm(rec.mesh.vertices[:, :2], axis=1)))  # Mesh.disk: vertex 0
    error = float(abs(u[centre, 2] - static[centre, 2]) / abs(static[centre, 2]))
    a = float(np.linalg.norm(rec.mesh.vertices[rec.fixed, :2], axis=1).mean())
    hencky = 0.653 * a * (pressure * a / (rec.material.young * rec.material.thickness)) ** (1 / 3)
    print(
        f"{data.time:.3f} s simulated at {bubble.pressure:g} Pa: centre rise MuJoCo {u[centre, 2]:.5f} m, "
        f"solve_static {static[centre, 2]:.5f} m (relative deviation {error:.1e}); Hencky (nu = 0.3) {hencky:.5f} m"
    )
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--pressure", type=float, default=200.0)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.steps, args.pressure, args.viewer)
