"""The output files of the commands, checked before anything runs: :func:`check_output`.

A run or a bench that fails only when it writes its result loses everything it computed, so every command checks
each file it will write before it starts: a known suffix, a parent folder that exists, not a folder, and not a
file already there unless the command was given ``--force``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["OutputError", "bench_outputs", "bench_selective", "bench_stem", "check_output", "check_output_folder"]


class OutputError(ValueError):
    """An output path that cannot be written as asked (the message names the path, the cause and the fix)."""


def check_output(path, *, what: str, suffixes: tuple[str, ...] | None = None, force: bool = False) -> Path:
    """``path`` as a ``Path`` once it is a file the command may write, else :class:`OutputError`.

    Args:
        path: the file the command will write.
        what: what it is, for the message (e.g. ``"--video"``).
        suffixes: the suffixes (lower case, with the dot) the writer knows; ``None``: any.
        force: overwrite a file that is already there.

    Raises:
        OutputError: an unknown suffix, a missing parent folder, a folder at ``path``, or an existing file
            without ``force``.
    """
    p = Path(path)
    if p.is_dir():
        example = str(p / ("out" + (suffixes[0] if suffixes else "")))
        raise OutputError(f"{what} {str(p)!r} is a folder: give a file name in it, e.g. {example!r}")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        got = f"suffix {p.suffix!r}" if p.suffix else "no suffix"
        raise OutputError(f"{what} {str(p)!r} has {got}: use one of {', '.join(suffixes)}")
    parent = p.parent
    if not parent.is_dir():
        why = "is a file" if parent.exists() else "does not exist"
        raise OutputError(f"{what} {str(p)!r}: the folder {str(parent)!r} {why}; create it first or write elsewhere")
    if p.exists() and not force:
        raise OutputError(f"{what} {str(p)!r} exists already: remove it, choose another name, or pass --force")
    return p


def check_output_folder(folder, names: list[str], *, what: str, force: bool = False) -> Path:
    """``folder`` as a ``Path`` once ``names`` can be written into it (it is created where missing, later).

    Raises:
        OutputError: ``folder`` is a file, or one of ``names`` is there already without ``force``.
    """
    p = Path(folder)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{what} {str(p)!r} is a file, not a folder: give a folder (it is created if missing)")
    for up in p.parents:  # a file where a folder above it should be: mkdir would fail after the run
        if up.exists():
            if not up.is_dir():
                raise OutputError(f"{what} {str(p)!r}: {str(up)!r} is a file, so the folder cannot be created")
            break
    there = [n for n in names if (p / n).exists()]
    if there and not force:
        raise OutputError(
            f"{what} {str(p)!r} already holds {', '.join(there)}: choose another folder, remove them, or pass --force"
        )
    return p


def bench_selective(args) -> bool:
    """Whether ``msmtn-mj bench`` was given a selection (``--case``, ``--triangles``, ...): a selective run."""
    return args.no_contact or any(
        x is not None for x in (args.case, args.triangles, args.variants, args.timestep, args.max_time)
    )


def bench_stem(args) -> str:
    """The name (no suffix) of the files ``msmtn-mj bench`` writes into ``--out``."""
    if getattr(args, "backend", "mujoco") == "warp":
        return "bench_warp"
    if args.truth:
        return "bench_truth_quick" if args.quick else "bench_truth"
    if bench_selective(args):
        return "bench_select"
    return "bench_scale" if args.scale else "bench_quick" if args.quick else "bench"


def bench_outputs(args) -> Path:
    """``msmtn-mj bench``'s ``--out`` as a ``Path`` once its files and ``--plot`` can be written.

    Raises:
        OutputError: before the bench runs (:func:`check_output_folder`, :func:`check_output`).
    """
    stem = bench_stem(args)
    out = check_output_folder(args.out, [f"{stem}.json", f"{stem}.txt"], what="--out", force=args.force)
    if args.plot:
        check_output(args.plot, what="--plot", suffixes=(".png",), force=args.force)
    return out
