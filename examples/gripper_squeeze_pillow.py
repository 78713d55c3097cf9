"""A parallel-jaw gripper squeezes an inflated pillow, a closed membrane under gas pressure, to half its thickness.

Runs ``models/parallel_gripper/pillow.xml`` at the robot's 2 ms with the native callback's implicit step: a
closed lens (radius 35 mm, 20 mm thick at rest, E 1 MPa, t 0.5 mm, no fixed vertex) rests on the open lower
pad and is inflated at 300 Pa for 0.3 s; then the gripper closes on it over 0.5 s and holds. From the start of
the squeeze the enclosed gas is isothermal, ``p = p0 V0 / V``: the membrane gets an :class:`msmtn_mj.GasLaw`
then, which closes the gas in at its first evaluation and sets the pressure from the enclosed volume inside the
callback on every step. Returns the summary of :func:`gripper_pinch_drum.run`, the pillow's thickness at its
centre (vertex 0 the top face's centre, vertex 1 the bottom's), its volume and pressure at the start of the
squeeze and at the end (the gas law's readout).

    python examples/gripper_squeeze_pillow.py [--seconds 2] [--viewer]
"""

# ruff: noqa: T201  (an example's output is what it prints)

import argparse
import sys
from pathlib import Path

import numpy as np

import msmtn_mj as mm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gripper_pinch_drum import MODELS, run  # noqa: E402  (the shared gripper helpers, next to this file)

#: The fill pressure (Pa, ``pillow.xml``) and when the squeeze starts (s): the gas is closed in from then on.
FILL_PRESSURE, SQUEEZE_START = 300.0, 0.3


def enclosed_volume(x: np.ndarray, triangles: np.ndarray) -> float:
    r"""Volume enclosed by the closed, outward-oriented surface ``x (n, 3)``, ``triangles (m, 3)``.

    .. math:: V = \frac{1}{6} \sum_t x_i \cdot (x_j \times x_k)
    """
    p = x[triangles]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


class Gas:
    """The pillow's gas: the fill pressure until the squeeze starts, then isothermal (an :class:`mm.GasLaw`)."""

    def __init__(self):
        self.law, self.v0, self.thickness0 = None, None, None

    def state(self, sim) -> tuple[float, float]:
        """``(volume, centre thickness)`` of the pillow now (m^3, m; the thickness between its two surfaces)."""
        mem = sim.membranes["pillow"]
        x = mem.positions(sim.data)
        return enclosed_volume(x, mem.mesh.triangles), float(x[0, 2] - x[1, 2])

    def pressure(self, sim) -> float:
        """The pressure acting now: the gas law's last evaluation once the gas is closed in."""
        return sim.membranes["pillow"].pressure if self.law is None else self.law.pressure

    def __call__(self, sim) -> None:
        """Before a step: close the gas in when the squeeze starts (then the callback sets the pressure)."""
        if self.law is not None or sim.data.time < SQUEEZE_START - 1e-9:
            return
        self.v0, self.thickness0 = self.state(sim)
        self.law = mm.GasLaw(FILL_PRESSURE)  # v_ref: the volume at its first evaluation, this step's
        sim.membranes["pillow"].volume_control = self.law


def main(seconds: float = 2.0, viewer: bool = False, callback: str = "native", variant: str = "implicit") -> dict:
    """Inflate, squeeze and hold the pillow for ``seconds``; print the table and return the summary.

    Adds ``thickness0``, ``volume0`` (at the start of the squeeze, at ``FILL_PRESSURE``), ``thickness``,
    ``volume``, ``pressure`` (at the end), ``squeeze`` (``thickness / thickness0``) and ``outer_thickness``: the
    pillow's thickness plus its two contact skins (twice the flex radius), what the gap between the pads
    equals when the pillow stops them.
    """
    gas = Gas()
    end = {}

    def probe(sim) -> dict:
        volume, thickness = gas.state(sim)
        end.update(volume=volume, thickness=thickness, pressure=gas.pressure(sim))
        return {"thickness (mm)": round(1e3 * thickness, 3), "volume (cm^3)": round(1e6 * volume, 3),
                "pressure (Pa)": round(end["pressure"], 2)}  # fmt: skip

    out = run(
        MODELS / "pillow.xml",
        seconds,
        callback=callback,
        viewer=viewer,
        rows=20,
        probe=probe,
        each_step=gas,
        variant=variant,
    )
    out.update(end, thickness0=gas.thickness0, volume0=gas.v0)
    out["squeeze"] = out["thickness"] / out["thickness0"]
    out["outer_thickness"] = out["thickness"] + 2.0 * out["radius"]
    for row in out.pop("table"):
        print(row)
    print(f"thickness {1e3 * out['thickness0']:.3f} -> {1e3 * out['thickness']:.3f} mm ({out['squeeze']:.3f}); "
          f"volume {1e6 * out['volume0']:.3f} -> {1e6 * out['volume']:.3f} cm^3, pressure {FILL_PRESSURE:.0f} -> "
          f"{out['pressure']:.1f} Pa; gap {1e3 * out['gap']:.3f} mm; pad forces "
          f"{np.round(out['pad_force'], 4).tolist()} N, on the pillow {np.round(out['membrane_force'], 4).tolist()} N; "
          f"{out['wall_per_sim_second']:.1f} s per simulated second")  # fmt: skip
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--viewer", action="store_true", help="show MuJoCo's viewer (needs a display)")
    args = parser.parse_args()
    main(args.seconds, args.viewer)
