"""The report of ``msmtn-mj bench --truth`` (:mod:`msmtn_mj.bench.truth`): Pareto front, tables, plot."""

from __future__ import annotations

import math


def _finite(record: dict, key: str) -> bool:
    value = record.get(key)
    return isinstance(value, (int, float)) and math.isfinite(value)


#: Errors within this fraction of each other are one error level on the front (the cheaper configuration is kept):
#: models that share a discretisation differ by the settle tolerance (~1e-7) there, which is not accuracy.
FRONT_RTOL = 0.01


def pareto_front(records: list[dict], *, cost: str = "cost_per_simulated_s", error: str = "rel_error_vs_truth",
                 rtol: float = FRONT_RTOL) -> list[dict]:  # fmt: skip
    """The cheapest configuration at each error level: sorted by cost, each below every cheaper one's error.

    A record joins the front when its error is below ``(1 - rtol)`` times the lowest error of the cheaper ones
    (:data:`FRONT_RTOL`; ``rtol=0``: any lower error). Records without a finite cost or error are left out; ties in
    cost keep the lower error first.
    """
    ok = [r for r in records if _finite(r, cost) and _finite(r, error)]
    front, best = [], math.inf
    for r in sorted(ok, key=lambda r: (r[cost], r[error])):
        if r[error] < (1.0 - rtol) * best:
            front.append(r)
            best = r[error]
    return front


#: Columns of the printed tables.
COLUMNS = ["model", "integrator", "mesh", "triangles", "timestep", "value", "rel_error_vs_truth",
           "rel_error_vs_same_mesh_fem", "us_per_step", "cost_per_simulated_s", "value_from"]  # fmt: skip


def format_report(records: list[dict]) -> str:
    """Per case: the truth and its source, the Pareto front, then every record."""
    from msmtn_mj.bench.tables import format_table

    parts = []
    if records:
        m = records[0]["machine"]
        parts.append(f"Machine: {m['cpu']}, {m['cores']} cores, load {m['load']}; mujoco {m['mujoco']}")
    for name in dict.fromkeys(r["case"] for r in records):
        rs = [r for r in records if r["case"] == name]
        parts.append(f"{name}: {rs[0]['quantity']}, truth {rs[0]['truth']:.6g} ({rs[0]['truth_source']}); "
                     f"damping {rs[0]['damping']:.3g} 1/s\n\nPareto front (cost = wall s per simulated s):\n\n"
                     + format_table(pareto_front(rs), COLUMNS) + "\n\nAll records:\n\n"
                     + format_table(rs, COLUMNS + ["note"]))  # fmt: skip
    return "\n\n".join(parts)


def plot(records: list[dict], path) -> str:
    """Error against truth vs cost per simulated second, per case; lines join resolutions; the front in black.

    Returns:
        a one-line message: where the plot went, or why there is none (matplotlib missing).
    """
    from msmtn_mj.bench.trade import NO_MATPLOTLIB, pyplot, saved

    plt = pyplot()
    if plt is None:
        return NO_MATPLOTLIB
    names = list(dict.fromkeys(r["case"] for r in records))
    cols = min(2, max(1, len(names)))  # two panels a row: four cases in a 2 x 2 grid
    rows = -(-max(1, len(names)) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 4.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    markers = "osD^v<>ph*"
    for ax, name in zip(axes.ravel(), names):
        rs = [r for r in records if r["case"] == name]
        keys = list(dict.fromkeys((r["model"], r["integrator"], r["timestep"] if r["dt_choice"] == "implicit"
                                   else None) for r in rs))  # fmt: skip
        for k, key in enumerate(keys):
            pts = [r for r in rs if (r["model"], r["integrator"], r["timestep"] if r["dt_choice"] == "implicit"
                                     else None) == key and _finite(r, "cost_per_simulated_s")
                   and _finite(r, "rel_error_vs_truth")]  # fmt: skip
            if not pts:  # the static fem: no MuJoCo cost
                continue
            pts.sort(key=lambda r: r["triangles"])
            label = f"{key[0]} ({key[1]}{f', {1e3 * key[2]:g} ms' if key[2] else ''})"
            ax.plot([r["cost_per_simulated_s"] for r in pts], [max(r["rel_error_vs_truth"], 1e-12) for r in pts],
                    marker=markers[k % len(markers)], lw=0.8, ms=5, label=label)  # fmt: skip
        front = pareto_front(rs)
        ax.plot([r["cost_per_simulated_s"] for r in front], [max(r["rel_error_vs_truth"], 1e-12) for r in front],
                "k-", lw=2.5, alpha=0.35, label="Pareto front")  # fmt: skip
        ax.set(xscale="log", yscale="log", xlabel="wall seconds per simulated second",
               ylabel="relative error against the truth", title=f"{name}: {rs[0]['quantity']}")  # fmt: skip
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    return saved(plt, fig, path)
