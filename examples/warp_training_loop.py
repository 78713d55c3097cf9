"""A training loop's shape in MuJoCo Warp: batched soft bubbles, a random policy setting each world's pressure.

Loads ``models/soft_bubble/scene.xml`` into ``nworld`` MuJoCo Warp worlds (``pip install 'msmtn_mj[warp]'``),
attaches the membrane (``mm.warp.attach``) and runs episodes: every ``decimation`` steps a random
policy picks each world's pressure (the action), the dome height of each world is read back (the observation)
and rewarded for being near ``target``; worlds the guard marks (a torn or non-finite membrane) are reset. Warp's
CPU device needs no GPU; ``--device cuda`` runs the same batch on one.

    python examples/warp_training_loop.py [--nworld 64] [--episodes 2] [--steps 500] [--device cpu]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
from pathlib import Path

import mujoco_warp as mjw
import numpy as np
import warp as wp

import msmtn_mj as mm

SCENE = Path(__file__).resolve().parents[1] / "models" / "soft_bubble" / "scene.xml"


def main(nworld=64, episodes=2, steps=500, decimation=25, target=0.01, device=None, seed=0) -> np.ndarray:
    """Run the loop; return the ``(nworld,)`` dome heights (m) at the end of the last episode."""
    rng = np.random.default_rng(seed)
    model, membranes = mm.load(SCENE)
    centre = int(np.argmin(np.linalg.norm(membranes["bubble"].mesh.vertices[:, :2], axis=1)))
    with wp.ScopedDevice(device):
        m, d = mjw.put_model(model), mjw.make_data(model, nworld=nworld)
        bubbles = mm.warp.attach(m, model, membranes, nworld=nworld)
        for episode in range(episodes):
            mjw.reset_data(m, d)
            total = np.zeros(nworld)
            for k in range(steps):
                if k % decimation == 0:
                    bubbles.set_pressure("bubble", rng.uniform(0.0, 200.0, nworld))  # the policy's action, Pa
                mjw.step(m, d)
                if k % decimation == decimation - 1:
                    height = bubbles.positions("bubble", d)[:, centre, 2]  # the observation
                    total -= (height - target) ** 2  # the reward
            reset = bubbles.reset_marked(d)
            print(f"episode {episode}: mean return {total.mean():.3g}, worlds reset {list(reset)}")
    return height


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nworld", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--device", default=None)
    args = parser.parse_args()
    h = main(args.nworld, args.episodes, args.steps, device=args.device)
    print(f"dome heights: {h.min() * 1e3:.2f} to {h.max() * 1e3:.2f} mm over {args.nworld} worlds")
