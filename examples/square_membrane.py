"""The paper's square membrane in MuJoCo: 0.1 N at the centre, damped, relaxing to its static solution.

Runs ``models/square_membrane/scene.xml`` (MSMTN, Python or native callback) and compares the final
displacements with :func:`msmtn_mj.statics.solve_static` for the same mesh, material, fixed vertices and load.
With ``--implicit --timestep 0.002`` it runs at MuJoCo's default timestep, 2.7x the scene's explicit limit, by
the native backward-Euler step (:mod:`msmtn_mj.runtime.native.implicit`).

    python examples/square_membrane.py [--steps 3000] [--viewer] [--implicit] [--timestep 0.002]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import numpy as np

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "square_membrane" / "scene.xml"


def main(steps: int = 3000, viewer: bool = False, implicit: bool = False, timestep: float | None = None) -> float:
    """Relax the square for ``steps`` steps; return ``max |u - u_static| / max |u_static|``.

    Args:
        steps: steps to run.
        viewer: show MuJoCo's viewer.
        implicit: integrate the membrane by backward Euler inside the callback.
        timestep: override the scene's timestep (s).
    """
    sim = mm.Simulation(SCENE, implicit=implicit)
    if timestep is not None:
        sim.model.opt.timestep = timestep
    with sim:
        sim.run(steps, viewer=viewer)
        membrane = sim.membranes["square"]
        vertex, force = sim.vertex_force("square")  # the scene's xfrc: directive, in the membrane frame
        u = membrane.displacements(sim.data)
    rec = membrane.record
    loads = np.zeros_like(rec.mesh.vertices)
    loads[vertex] = force
    static = mm.solve_static(rec.mesh, rec.material, fixed=rec.fixed, loads=loads, model=rec.model)
    error = float(np.abs(u - static).max() / np.abs(static).max())
    mode = "implicit" if implicit else "explicit"
    print(f"{sim.data.time:.3f} s simulated at {sim.model.opt.timestep:g} s ({sim.callback} callback, {mode})")
    print(f"centre deflection: MuJoCo {u[vertex, 2]:.6f} m, solve_static {static[vertex, 2]:.6f} m")
    print(f"largest deviation from the static solution: {error:.2e} of the peak deflection")
    return error


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    parser.add_argument("--implicit", action="store_true", help="backward Euler of the membrane in the callback")
    parser.add_argument("--timestep", type=float, default=None, help="override the scene's timestep (s)")
    args = parser.parse_args()
    main(args.steps, args.viewer, args.implicit, args.timestep)
