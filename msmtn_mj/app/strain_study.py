"""``msmtn-mj strain-study``: the single-triangle study of issue 11 as plain-text tables and a verdict."""

from __future__ import annotations

from msmtn_mj.bench.tables import format_table
from msmtn_mj.elastic.strain_study import LEVELS


def _percent(value):
    return None if value is None else 100.0 * value


def path_rows(result: dict) -> list[dict]:
    """One row per law x condensation x path: errors in percent, lowest energy, first loss of definiteness."""
    rows = []
    for rec in result["models"]:
        row = {"model": rec["model"], "path": rec["path"]}
        for level in LEVELS:
            row[f"err%@{level:g}"] = _percent(rec.get(f"err@{level:g}"))
        row["min W/A"] = rec["min_energy"]
        row["first_indef"] = rec["first_indefinite"]
        row["where"] = rec["indefinite_case"]
        row["C1_fail"] = rec["slave_unconverged"] if rec["condensation"] == "C1" else None
        row["lat_lost"] = rec["lateral_lost"] if rec["path"] == "uniaxial" else None
        rows.append(row)
    return rows


def shape_rows(result: dict, key: str) -> list[dict]:
    """One row per model, one column per shape: ``key`` of the per-shape records (``"neg"`` marks negative W)."""
    rows: dict[str, dict] = {}
    for rec in result["shapes"]:
        row = rows.setdefault(rec["model"], {"model": rec["model"]})
        value = _percent(rec[key]) if key.startswith("err") else rec[key]
        if key == "first_indefinite":
            value = "-" if value is None else f"{value:g}"
            value += " neg" if rec["negative"] else ""
        row[rec["shape"]] = value
    return list(rows.values())


def verdict(result: dict) -> str:
    """The combination with bounded energy, no loss of definiteness where StVK keeps it, and the smallest error.

    Bounded: no negative energy on any path; definite: no first loss of definiteness, no lost lateral minimum and no
    unconverged exact slave on any path.
    """
    by_model: dict[str, list[dict]] = {}
    for rec in result["models"]:
        by_model.setdefault(rec["model"], []).append(rec)
    scores = {}
    for model, recs in by_model.items():
        if any(
            r["negative"] or r["first_indefinite"] is not None or r["slave_unconverged"] or r["lateral_lost"]
            for r in recs
        ):
            continue
        scores[model] = max(abs(r[f"err@{lv:g}"]) for r in recs for lv in LEVELS if f"err@{lv:g}" in r)
    if not scores:
        return "Verdict: no combination keeps its energy non-negative and its tangent definite wherever StVK does."
    best = min(scores, key=scores.get)
    failed = len(by_model) - len(scores)
    rest = ", ".join(sorted(set(scores) - {best})) or "none"
    return (
        f"Verdict: {best} (largest energy error against StVK {100 * scores[best]:.2g} %); the others with bounded "
        f"energy and a definite tangent wherever StVK has one: {rest} ({failed} of {len(by_model)} combinations fail)."
    )


def format_report(result: dict) -> str:
    """The tables and the verdict that ``msmtn-mj strain-study`` prints."""
    settings = result["settings"]
    shapes = settings["shapes"]
    stvk = ", ".join(f"{p['path']} {p['stvk_first_indefinite']}" for p in result["paths"])
    lateral = sum(p["stvk_lateral_lost"] for p in result["paths"])
    misfit = ", ".join(f"nu={nu}: {100 * m:.3g} %" for nu, m in result["affine_misfit"].items())
    parts = [
        "Single triangle, E = t = 1, MSMTN constants; every law x condensation against the StVK CST energy.",
        f"Shapes {', '.join(shapes)}; nu {settings['poisson']}; worst of {settings['orientations']} orientations "
        "(uniaxial, shear, combined); compression to 50 %.",
        "err%@s: relative energy error in percent at stretch s, worst case; min W/A: lowest energy per area on the "
        "path; first_indef: first stretch where the tangent (FD, rotation-free dU) is indefinite while StVK's is not;",
        "C1_fail: path points whose exact slaves did not converge; lat_lost: uniaxial points whose lateral energy "
        "minimum was lost (the energy kept falling as the strip narrowed) where StVK's was not.",
        f"StVK's own first loss of definiteness per path: {stvk}; StVK lost its lateral minimum at {lateral} "
        f"uniaxial points (the strip collapses). C2 misfit of A t D: {misfit}.",
        "",
        format_table(
            path_rows(result),
            [
                "model",
                "path",
                *(f"err%@{lv:g}" for lv in LEVELS),
                "min W/A",
                "first_indef",
                "where",
                "C1_fail",
                "lat_lost",
            ],
        ),  # fmt: skip
        "",
        "First loss of definiteness per shape, any path and nu ('neg': the energy went negative there):",
        "",
        format_table(shape_rows(result, "first_indefinite"), ["model", *shapes]),
        "",
        "Worst |energy error| in percent at 10 % stretch per shape, any path and nu:",
        "",
        format_table(shape_rows(result, "err@0.1"), ["model", *shapes]),
        "",
        verdict(result),
    ]
    return "\n".join(parts)
