"""``msmtn-mj bench --backend warp`` on a CUDA GPU where one exists (nothing else needs one).

Runs the same bench as the command line on ``cuda`` with larger batches (default 1, 64, 1024, 4096 worlds) and
writes ``bench_warp.json`` and ``bench_warp.txt`` into ``--out``; exits with status 0 and one line on stderr when
Warp sees no CUDA device, so a CPU-only machine can run it harmlessly. The first run compiles MuJoCo Warp's and
this package's kernels for the GPU (cached by Warp after).

    python benchmarks/warp_gpu.py [--nworld 1,64,1024,4096] [--out bench_out/gpu]
"""

import argparse
import sys

import warp as wp

from msmtn_mj.app.cli import main as cli


def main(argv=None) -> int:
    """Run the bench on ``cuda``; ``0`` without a CUDA device."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nworld", default="1,64,1024,4096", help="batch sizes, comma list")
    parser.add_argument("--out", default="bench_out/gpu", help="folder for the records (default bench_out/gpu)")
    args = parser.parse_args(argv)
    wp.init()
    if wp.get_cuda_device_count() == 0:
        sys.stderr.write("warp_gpu: Warp sees no CUDA device; nothing to run\n")
        return 0
    argv = ["bench", "--backend", "warp", "--device", "cuda", "--nworld", args.nworld, "--out", args.out, "--force"]
    return cli(argv)


if __name__ == "__main__":
    sys.exit(main())
