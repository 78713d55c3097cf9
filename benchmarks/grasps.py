"""The parallel-jaw gripper's three grasps (``models/parallel_gripper``): cost per simulated second by variant.

For each grasp (the drum pinched closed, the sheet lifted off the table, the pillow squeezed to half its
thickness) and variant: the package's implicit step at the robot's 2 ms (``implicit``), its forces explicit at
0.9x the stable estimate (``explicit``) and MuJoCo's own flex under ``integrator="discrete"`` at 2 ms
(``flex-discrete``). A row says whether the run held (no divergence, MuJoCo warned nothing), what the install
warned (``ContactCouplingWarning``: a flat pad the step cannot hold), and the wall time per simulated second, as a
ratio to the implicit row of the same grasp measured in the same run.

    python benchmarks/grasps.py [--grasps drum,sheet,pillow] [--variants implicit,explicit,flex-discrete]
"""

# ruff: noqa: T201  (a bench's output is what it prints)

import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import gripper_lift_sheet  # noqa: E402  (the grasps are the examples')
import gripper_pinch_drum  # noqa: E402
import gripper_squeeze_pillow  # noqa: E402

import msmtn_mj as mm  # noqa: E402

GRASPS = {"drum": gripper_pinch_drum.main, "sheet": gripper_lift_sheet.main, "pillow": gripper_squeeze_pillow.main}
VARIANTS = ("implicit", "explicit", "flex-discrete")


def measure(grasp: str, variant: str) -> dict:
    """One grasp under one variant: ``{outcome, warned, timestep, wall_per_sim_second}``."""
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", mm.ContactCouplingWarning)
        try:
            out = GRASPS[grasp](variant=variant)
            outcome = "held" if not out["warnings"] else f"MuJoCo warned {out['warnings']}"
            cost, dt = out["wall_per_sim_second"], out["timestep"]
        except mm.DivergenceError as exc:
            outcome, cost, dt = f"diverged at {exc.time:.3f} s", None, None
        except (ValueError, KeyError) as exc:  # a variant the scene cannot take
            outcome, cost, dt = f"refused: {str(exc)[:60]}", None, None
    warned = any(issubclass(w.category, mm.ContactCouplingWarning) for w in caught)
    return {"outcome": outcome, "warned": warned, "timestep": dt, "wall_per_sim_second": cost,
            "wall": time.perf_counter() - start}  # fmt: skip


def main(grasps=tuple(GRASPS), variants=VARIANTS) -> list[dict]:
    """Print the table; return its rows."""
    rows = []
    for grasp in grasps:
        base = None
        for variant in variants:
            with open("/dev/null", "w") as quiet, _stdout(quiet):
                r = {"grasp": grasp, "variant": variant} | measure(grasp, variant)
            if variant == "implicit":
                base = r["wall_per_sim_second"]
            rows.append(r)
            ratio = f"{r['wall_per_sim_second'] / base:.2f}x" if base and r["wall_per_sim_second"] else "-"
            dt = f"{r['timestep']:.3g}" if r["timestep"] else "-"
            cost = f"{r['wall_per_sim_second']:.3g}" if r["wall_per_sim_second"] else "-"
            print(f"{grasp:7s} {variant:14s} dt {dt:>9s} s  {cost:>8s} wall s/sim s  {ratio:>7s}  "
                  f"{'warned at install; ' if r['warned'] else ''}{r['outcome']}", flush=True)  # fmt: skip
    return rows


class _stdout:
    """Send the examples' own prints elsewhere while a row runs."""

    def __init__(self, stream):
        self.stream = stream

    def __enter__(self):
        self.saved, sys.stdout = sys.stdout, self.stream

    def __exit__(self, *exc):
        sys.stdout = self.saved


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grasps", default=",".join(GRASPS))
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args()
    main(args.grasps.split(","), args.variants.split(","))
