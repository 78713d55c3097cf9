"""A parallel-jaw gripper pinches a free sheet off a table, lifts it 10 cm and holds it by friction for 2 s.

Runs ``models/parallel_gripper/sheet.xml`` at the robot's 2 ms with the native callback's implicit step: a
10 cm square sheet (E 1 MPa, t 0.3 mm, no fixed vertex) lies on a table with its edge over the lower pad; the
gripper closes fully on it (0.05–0.25 s), lifts 10 cm (0.4–0.9 s) and holds (to 2.9 s). Returns the summary of
:func:`gripper_pinch_drum.run` and the slip: how far the vertices between the pads at the start of the lift
moved relative to the pads by the end, the sheet's rise and its clearance above the table.

    python examples/gripper_lift_sheet.py [--hold 2] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gripper_pinch_drum import MODELS, PADS, run  # noqa: E402  (the shared gripper helpers, next to this file)

#: When the lift starts and ends (s), and the table's top (m): ``sheet.xml``.
LIFT_START, LIFT_END, TABLE_TOP = 0.4, 0.9, 0.085


class SlipProbe:
    """Records, at the start of the lift, the vertices between the pads and their offsets from the top pad."""

    def __init__(self):
        self.vertices, self.offset, self.rest_z, self.pinch_z = None, None, None, None

    def offsets(self, sim) -> np.ndarray:
        """``(n, 3)`` world offsets of every sheet vertex from the top pad's centre."""
        pad = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, PADS[0])
        return sim.membranes["sheet"].positions(sim.data) - sim.data.geom_xpos[pad]

    def __call__(self, sim) -> dict:
        """Table row: the sheet's lowest and highest points; captures the pinched vertices once."""
        x = sim.membranes["sheet"].positions(sim.data)
        if self.rest_z is None:
            self.rest_z = float(x[:, 2].mean())
        if self.vertices is None and sim.data.time >= LIFT_START - 1e-9:
            rel = self.offsets(sim)
            pad = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, PADS[0])
            half = sim.model.geom_size[pad, :2]
            self.vertices = np.flatnonzero(np.all(np.abs(rel[:, :2]) <= half, axis=1))
            self.offset = rel[self.vertices]
            self.pinch_z = float(x[self.vertices, 2].mean())
        return {"sheet z (m)": [round(float(x[:, 2].min()), 4), round(float(x[:, 2].max()), 4)]}


def main(hold: float = 2.0, viewer: bool = False, callback: str = "native", variant: str = "implicit") -> dict:
    """Pinch, lift and hold for ``hold`` s; print the table and return the summary.

    Adds ``slip`` (m, the largest move of a pinched vertex relative to the pads from the start of the lift to
    the end), ``pinched`` (how many vertices), ``pinch_rise`` (their mean height gain over the lift), ``rise``
    (the sheet's mean height gain from the start) and ``clearance`` (its lowest point above the table).
    """
    probe = SlipProbe()
    seconds = LIFT_END + hold
    rows = int(round(seconds / 0.1))  # a row each 0.1 s: one falls on the start of the lift
    holder = {}

    def capture(sim):
        row = probe(sim)
        if abs(sim.data.time - seconds) < 1e-9:
            holder["offset"] = probe.offsets(sim)[probe.vertices]
            holder["x"] = sim.membranes["sheet"].positions(sim.data)
        return row

    out = run(
        MODELS / "sheet.xml", seconds, callback=callback, viewer=viewer, rows=rows, probe=capture, variant=variant
    )
    x = holder["x"]
    out["pinched"] = int(probe.vertices.size)
    out["slip"] = float(np.linalg.norm(holder["offset"] - probe.offset, axis=1).max())
    out["rise"] = float(x[:, 2].mean()) - probe.rest_z
    out["pinch_rise"] = float(x[probe.vertices, 2].mean()) - probe.pinch_z
    out["clearance"] = float(x[:, 2].min()) - TABLE_TOP
    for row in out.pop("table"):
        print(row)
    print(f"pinch lifted {out['pinch_rise']:.4f} m, sheet {out['rise']:.4f} m (lowest point "
          f"{out['clearance']:.4f} m above the table), held by "
          f"{out['contacts']} contacts; slip of the {out['pinched']} pinched vertices {1e3 * out['slip']:.3f} mm; "
          f"pad forces {np.round(out['pad_force'], 4).tolist()} N, on the sheet "
          f"{np.round(out['membrane_force'], 4).tolist()} N; {out['wall_per_sim_second']:.1f} s per simulated "
          f"second")  # fmt: skip
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hold", type=float, default=2.0, help="seconds held after the lift")
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.hold, args.viewer)
