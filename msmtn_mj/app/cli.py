"""The ``msmtn-mj`` command line and its subcommands.

Subcommands: ``run``, ``validate``, ``large-strain``, ``bench``, ``stability``, ``conditioning``, ``speed``.

``strain-study`` runs the single-triangle study of spring laws and slave condensations (docs/strain_study.md).

Bad input (a missing file, a bad option, directive or timestep, an output path that cannot be written) and a
diverging run end with exit status 2 and one line ``msmtn-mj ...: error: ...`` on stderr, no traceback. Output
paths are checked before anything runs; an existing output file is overwritten only with ``--force``. Ctrl-C
ends with exit status 130 (``run``: after the summary of the steps done), no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from msmtn_mj.bench.tables import format_table

#: Exit status after Ctrl-C (128 + SIGINT, as shells report it).
INTERRUPTED = 130


def _emit(records: list[dict], columns: list[str], as_json: bool, title: str) -> None:
    if as_json:
        sys.stdout.write(json.dumps(records, indent=1) + "\n")
    else:
        sys.stdout.write(f"{title}\n\n{format_table(records, columns)}\n")


def _validate(args) -> int:
    from msmtn_mj.app.validate import validate

    records = validate(quick=args.quick)
    cols = ["case", "model", "quantity", "value", "reference", "rel_error", "paper", "seconds", "note"]
    _emit(
        records,
        cols,
        args.json,
        "Tensile membrane cases; reference = nonlinear StVK FEM (msmtn_mj.elastic.fem) on the "
        "same mesh; paper = the paper's value for that model where it gives one (ERRATA.md).",
    )
    return 0


def _large_strain(args) -> int:
    from msmtn_mj.app.large_strain import REFERENCE_MODEL, large_strain_cases, large_strain_records

    models = None if args.models is None else [m.strip() for m in args.models.split(",") if m.strip()]
    try:
        records = large_strain_records(models, large_strain_cases(quick=args.quick))
    except ValueError as exc:
        return _fail("large-strain", exc)
    cols = ["case", "strain", "model", "value", "stvk_value", "rel_error", "seconds", "note"]
    _emit(
        records,
        cols,
        args.json,
        "Nominal strain under the load that gives the StVK FEM the target strain (uniaxial strip, free lateral "
        f"contraction; equibiaxial square); stvk_value = {REFERENCE_MODEL!r} on the same mesh.",
    )
    return 0


def _fail(command: str, message: str) -> int:
    """Write the one-line error of ``command`` and return the exit status 2."""
    line = " ".join(str(message).split())  # one line, whatever the message held
    sys.stderr.write(f"msmtn-mj {command}: error: {line}\n")
    return 2


def _conditioning(args) -> int:
    from msmtn_mj.app.speed import conditioning_records

    if not (math.isfinite(args.poisson) and -1.0 < args.poisson < 0.5):
        return _fail("conditioning", f"--poisson must be in (-1, 0.5) for an isotropic membrane, got {args.poisson:g}")

    records = conditioning_records(args.poisson)
    cols = list(records[0])
    _emit(
        records,
        cols,
        args.json,
        f"MSMTN spring constants (units of E t) and identification condition number, "
        f"isosceles triangles, nu = {args.poisson}",
    )
    return 0


def _speed(args) -> int:
    from msmtn_mj.app.speed import force_records, identification_seconds

    ident = identification_seconds(args.identify)
    sizes = (200, 2_000, 20_000) if args.quick else (200, 2_000, 20_000, 200_000)
    records = force_records(sizes)
    if args.json:
        sys.stdout.write(json.dumps({"identification": ident, "forces": records}, indent=1) + "\n")
        return 0
    sys.stdout.write(
        f"Identification of {ident['triangles']} triangles: {ident['seconds']:.3f} s "
        f"({ident['ns_per_triangle']:.0f} ns per triangle)\n\n"
    )
    _emit(records, list(records[0]), False, "Force evaluation (numpy reference kernels), median of repeats")
    return 0


def _stability(args) -> int:
    from msmtn_mj.app.stability_table import stability_records

    records = stability_records(quick=args.quick)
    cols = [
        "extreme",
        "model",
        "integrator",
        "min_angle",
        "dt_est",
        "bound/eigen",
        "dt_stable/dt_est",
        "unstable_at",
        "E_max/E0",
        "E_end/E0",
        "note",
    ]
    _emit(
        records,
        cols,
        args.json,
        "Largest stable timestep in MuJoCo (Python callback, 4 x 4 cells, boundary "
        "held, no damping) as a fraction of msmtn_mj.runtime.stability.stable_timestep; E: motion energy of an "
        "undamped run at half the estimate, relative to its start.",
    )
    return 0


def _strain_study(args) -> int:
    from msmtn_mj.app.strain_study import format_report
    from msmtn_mj.elastic.strain_study import SHAPES, run_study

    if args.shape and any(s not in SHAPES for s in args.shape):
        return _fail("strain-study", f"--shape must be one of {', '.join(SHAPES)}, got {', '.join(args.shape)}")
    result = run_study(full=args.full, shapes=tuple(args.shape) if args.shape else SHAPES)
    sys.stdout.write(json.dumps(result, indent=1) + "\n" if args.json else format_report(result) + "\n")
    return 0


def _run(args) -> int:
    from msmtn_mj.app.runner import RunError, format_summary, run_scene
    from msmtn_mj.app.video import check_video_path
    from msmtn_mj.runtime.divergence import DivergenceError

    kwargs, changes = {}, []
    try:
        if args.video is not None:  # before --advise's probe runs, too
            check_video_path(args.video, force=args.force)
        if args.advise is not None:
            kwargs, changes = _advised(args)
        kwargs = {"model": args.model, "implicit": args.implicit, **kwargs}
        summary = run_scene(
            args.scene, steps=args.steps, viewer=args.viewer, video=args.video,
            progress=not args.quiet, callback=args.callback, force=args.force, **kwargs,
        )  # fmt: skip
    except (RunError, DivergenceError, OSError, ValueError, TypeError, KeyError) as exc:
        return _fail("run", exc if not isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}")
    if args.advise is not None:
        summary["advice_applied"] = changes
        sys.stderr.write("run --advise: " + ("; ".join(changes) or "nothing to change") + "\n")
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=1) + "\n")
    else:
        sys.stdout.write(format_summary(summary) + "\n")
    if summary.get("interrupted"):
        done, asked = summary["steps"], summary["steps_asked"]
        sys.stderr.write(f"msmtn-mj run: interrupted (Ctrl-C) after {done} of {asked} steps; summary above\n")
        return INTERRUPTED
    return 0


def _advised(args) -> tuple[dict, list[str]]:
    """``run --advise TOL``: the run's keyword arguments from the advice, and what they change."""
    from msmtn_mj.advice import advise
    from msmtn_mj.app.advise import applied, describe_changes, require_membranes
    from msmtn_mj.runtime.loading import load

    if args.model is not None or args.implicit:
        raise ValueError("--advise chooses the model and the integrator: leave out --model and --implicit")
    require_membranes(args.scene)
    advices = advise(args.scene, args.advise, probe_steps=args.steps)  # advice for the run about to be made
    kwargs, notes = applied(advices)
    m, membranes = load(args.scene)
    before = {"models": sorted({mem.record.model for mem in membranes.values()}), "implicit": False,
              "timestep": float(m.opt.timestep)}  # fmt: skip
    return kwargs, describe_changes(kwargs, before) + notes


def _advise(args) -> int:
    from msmtn_mj.app.advise import advise_records, calibrate, format_records
    from msmtn_mj.runtime.divergence import DivergenceError

    if args.calibrate is not None:
        try:
            sys.stdout.write(calibrate(args.calibrate) + "\n")
        except (OSError, ValueError, KeyError) as exc:
            return _fail("advise", exc)
        return 0
    if args.scene is None or args.tolerance is None:
        return _fail("advise", "give a scene and --tolerance TOL (or --calibrate RECORDS.json)")
    try:
        records = advise_records(args.scene, args.tolerance, dynamic=args.dynamic, with_check=args.check)
    except (DivergenceError, OSError, ValueError, TypeError, RuntimeError) as exc:
        return _fail("advise", exc)
    if args.json:
        sys.stdout.write(json.dumps(records, indent=1, default=float) + "\n")
    else:
        sys.stdout.write(format_records(records) + "\n")
    return 0


def _bench_selection(args) -> dict:
    """The checked arguments of :func:`~msmtn_mj.bench.rows.selected_records` (``ValueError`` if bad).

    ``bench --case/--triangles/--variants/--timestep/--no-contact/--max-time``; what is not given takes its default.
    """
    from msmtn_mj.bench import rows as bsel
    from msmtn_mj.bench.settings import Settings

    if args.scale:
        raise ValueError("--scale does not combine with --case, --triangles, --variants, --timestep, --no-contact "
                         "or --max-time")  # fmt: skip
    max_time = None if args.max_time is None else bsel.parse_max_time(args.max_time)
    case = args.case or "square"
    sizes = bsel.parse_sizes(args.triangles or "2048")
    variants = bsel.parse_variants(args.variants or "msmtn-implicit,mujoco-flex:discrete")
    timesteps = bsel.parse_timesteps(args.timestep or "0.002")
    for t in sizes:  # every case checked before the first run
        bsel.selected_case(case, t, contact=not args.no_contact)
    settings = Settings.quick() if args.quick else Settings()
    return {"case": case, "sizes": sizes, "variants": variants, "timesteps": timesteps, "settings": settings,
            "contact": not args.no_contact, "max_time": max_time}  # fmt: skip


def _bench(args) -> int:
    import time

    from msmtn_mj.app.outputs import bench_outputs, bench_selective, bench_stem
    from msmtn_mj.bench.rows import selected_records
    from msmtn_mj.bench.trade import format_report, plot, run

    try:
        out = bench_outputs(args)
    except ValueError as exc:
        return _fail("bench", exc)
    if args.backend == "warp":
        from msmtn_mj.bench.warp import main as bench_warp

        return bench_warp(args, out, _fail)
    if args.truth:
        from msmtn_mj.bench.truth import main

        try:
            return main(args)
        except ValueError as exc:  # bad --cases, --models or --levels, refused before the run
            return _fail("bench", exc)
    t0 = time.perf_counter()

    def log(msg: str) -> None:
        sys.stderr.write(f"bench: {msg}\n")

    selective = bench_selective(args)
    if selective:
        try:
            selection = _bench_selection(args)
        except ValueError as exc:
            return _fail("bench", exc)
        records = selected_records(**selection, log=log)
    else:
        records = run(quick=args.quick, scale_only=args.scale, log=log)
    out.mkdir(parents=True, exist_ok=True)
    stem = bench_stem(args)
    text = format_report(records) + f"\n\nTotal {time.perf_counter() - t0:.0f} s.\n"
    (out / f"{stem}.json").write_text(json.dumps(records, indent=1) + "\n")
    (out / f"{stem}.txt").write_text(text)
    sys.stdout.write(json.dumps(records, indent=1) + "\n" if args.json else text)
    sys.stderr.write(f"bench: records written to {out / (stem + '.json')}\n")
    if args.plot:
        sys.stderr.write(f"bench: {plot(records, args.plot)}\n")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``prog: error: ...``), status 2, no usage block."""

    def error(self, message: str):
        """Exit with status 2 and the one-line error."""
        sys.stderr.write(f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``msmtn-mj``."""
    parser = _Parser(prog="msmtn-mj", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("validate", help="tensile cases, every model against the FEM reference")
    p.add_argument("--quick", action="store_true", help="fewer load levels, coarser disk (under a minute)")
    p.add_argument("--json", action="store_true", help="print the records as one JSON list")
    p.set_defaults(func=_validate)
    p = sub.add_parser("large-strain", help="uniaxial 10 %% and 50 %%, equibiaxial 25 %%: every model against StVK")
    p.add_argument("--models", default=None, help="comma-separated model names (default: the registered ones)")
    p.add_argument("--quick", action="store_true", help="coarser meshes: 8 x 2 strip, 4 x 4 square")
    p.add_argument("--json", action="store_true", help="print the records as one JSON list")
    p.set_defaults(func=_large_strain)
    p = sub.add_parser("conditioning", help="spring constants and conditioning against the minimum angle")
    p.add_argument("--poisson", type=float, default=0.3)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_conditioning)
    p = sub.add_parser("speed", help="identification and force-evaluation cost of every spring model")
    p.add_argument("--identify", type=int, default=100_000, help="triangles to identify")
    p.add_argument("--quick", action="store_true", help="skip the 200,000-triangle mesh")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_speed)
    p = sub.add_parser("stability", help="largest stable timestep per extreme case, model and integrator")
    p.add_argument("--quick", action="store_true", help="200-step runs, coarser bisection (under a minute)")
    p.add_argument("--json", action="store_true", help="print the records as one JSON list")
    p.set_defaults(func=_stability)
    p = sub.add_parser("strain-study", help="single-triangle study: spring laws x slave condensations against StVK")
    p.add_argument("--full", action="store_true", help="12 orientations instead of 4 (a few minutes)")
    p.add_argument("--shape", action="append", default=None, help="only this shape (repeatable; default all six)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_strain_study)
    p = sub.add_parser("run", help="run an MJCF scene with membranes (msmtn_mj.scene.mjcf) and print a summary")
    p.add_argument("scene", help="the scene file, e.g. models/square_membrane/scene.xml")
    p.add_argument("--steps", type=int, default=None, help="steps to run (default: the scene's, else 1000)")
    p.add_argument("--viewer", action="store_true", help="show MuJoCo's passive viewer (needs a display)")
    p.add_argument("--video", metavar="PATH", default=None, help="write a video (.png: animated PNG, .mp4: H.264)")
    p.add_argument("--model", default=None, help="elastic model of every membrane, e.g. mujoco-flex, fem, msmtn")
    p.add_argument("--callback", choices=["auto", "python", "native"], default="auto",
                   help="membrane force callback (auto: native where available)")  # fmt: skip
    p.add_argument(
        "--implicit",
        action="store_true",
        help="backward Euler of the membranes inside the callback (timesteps beyond the explicit limit)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="overwrite an existing --video file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--advise", type=float, metavar="TOL", default=None,
                   help="apply the advice for this tolerance: model, integrator, timestep, contact off")  # fmt: skip
    p.set_defaults(func=_run)

    p = sub.add_parser("advise", help="the cheapest model, integrator, timestep and mesh within a tolerance")
    p.add_argument("scene", nargs="?", default=None, help="the scene file")
    p.add_argument("--tolerance", type=float, default=None, help="relative error of the peak deflection, e.g. 0.01")
    p.add_argument("--calibrate", metavar="RECORDS", default=None,
                   help="refit the stored calibration from bench --truth --json records, then stop")  # fmt: skip
    p.add_argument("--dynamic", action="store_true", help="also hold the lowest mode's frequency error within it")
    p.add_argument("--check", action="store_true", help="then measure the advised configuration's error and cost")
    p.add_argument("--json", action="store_true", help="print the records as JSON")
    p.set_defaults(func=_advise)
    p = sub.add_parser("bench", help="speed-accuracy trade of every model in MuJoCo, and how MSMTN scales")
    p.add_argument("--quick", action="store_true", help="200 and 2,048 triangles, a small disk (minutes)")
    p.add_argument("--scale", action="store_true", help="scale section only (to 200,000 triangles; --quick: 20,000)")
    p.add_argument("--json", action="store_true", help="print the records as one JSON list")
    p.add_argument("--out", default="bench_out", help="folder for the JSON records and the table (default bench_out)")
    p.add_argument("--plot", metavar="PATH", default=None, help="PNG: error vs cost per simulated s (matplotlib)")
    p.add_argument("--force", action="store_true", help="overwrite the records and --plot where they exist")
    p.add_argument("--case", default=None, help="selective run: square or disk (default square)")
    p.add_argument("--triangles", default=None, help="selective run: triangle counts, comma list (default 2048)")
    p.add_argument(
        "--variants",
        default=None,
        help="selective run: model[:integrator], comma list (default msmtn-implicit,mujoco-flex:discrete)",
    )
    p.add_argument("--timestep", default=None, help="selective run: timesteps in s, comma list (default 0.002)")
    p.add_argument("--no-contact", action="store_true", help="selective run: MuJoCo's collision stage off (big rows)")
    p.add_argument("--max-time", default=None, help="selective run: end each whole run at this simulated time, s "
                   "(default 3, or at rest before)")  # fmt: skip
    p.add_argument("--truth", action="store_true", help="the trade against closed forms / Richardson (bench/truth.py)")
    p.add_argument("--cases", default=None, help="--truth: comma-separated case names (default all)")
    p.add_argument("--models", default=None, help="--truth: comma-separated model names (default all)")
    p.add_argument("--levels", type=int, default=None, help="--truth: only the first N meshes of each case")
    p.add_argument("--backend", choices=("mujoco", "warp"), default="mujoco", help="warp: MuJoCo Warp's batches")
    p.add_argument("--nworld", default="1,64,1024", help="--backend warp: batch sizes, comma list (default 1,64,1024)")
    p.add_argument("--device", default=None, help="--backend warp: Warp device, cpu or cuda (default Warp's own)")
    p.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``msmtn-mj``."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:  # Ctrl-C outside a run's steps (loading, a bench): one line, no traceback
        sys.stderr.write(f"msmtn-mj {args.command}: interrupted (Ctrl-C) before it finished\n")
        return INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
