r"""The measured trade the advice extrapolates with: mesh-error orders and cost exponents, from ``bench --truth``.

:func:`fit` reads the records of ``msmtn-mj bench --truth`` (:mod:`msmtn_mj.bench.truth`) and returns a
:class:`Calibration`:

* ``order[family]``: the observed order ``p`` of the StVK FEM's error against the truth,
  ``|e| ~ h^p ~ n^(-p/2)`` (``n`` triangles), the least-squares slope over the finest :data:`FIT_LEVELS` meshes
  of that family's case (``hencky-disk``: ``smooth``, ``drum-patch``: ``patch``, ``point-square``: ``point``);
* ``cost_exponent[integrator]``: ``q`` in ``us_per_step ~ n^q`` for native ``msmtn`` under Euler and under the
  native backward Euler, fitted on the meshes of at least :data:`COST_MIN_TRIANGLES` triangles (below, fixed
  costs dominate).

:func:`stored` is the calibration shipped with the package (``trade.json``, written by
``msmtn-mj advise --calibrate RECORDS.json``, which says which run it came from).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

#: The stored calibration.
STORED = Path(__file__).with_name("trade.json")
#: Finest meshes of a case in the order fit.
FIT_LEVELS = 3
#: Smallest mesh in the cost fit.
COST_MIN_TRIANGLES = 500
#: Which bench case calibrates which load family.
CASE_FAMILY = {"hencky-disk": "smooth", "drum-patch": "patch", "point-square": "point"}


@dataclass(frozen=True)
class Calibration:
    """Mesh-error orders per load family and cost exponents per integrator (module docstring).

    Attributes:
        order: ``{family: p}``.
        cost_exponent: ``{"euler" | "implicit": q}``.
        source: where the numbers come from.
    """

    order: dict
    cost_exponent: dict
    source: str

    def order_of(self, family: str) -> float:
        """The order of ``family`` (a family without a case falls back to the roughest one calibrated)."""
        if family in self.order:
            return float(self.order[family])
        return float(min(self.order.values()))

    def save(self, path=STORED) -> None:
        """Write the calibration as JSON."""
        Path(path).write_text(json.dumps(asdict(self), indent=1, sort_keys=True) + "\n")


def stored(path=STORED) -> Calibration:
    """The calibration in ``path`` (default: the one shipped with the package)."""
    data = json.loads(Path(path).read_text())
    return Calibration(dict(data["order"]), dict(data["cost_exponent"]), str(data["source"]))


def _slope(x, y) -> float:
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    return float(np.polyfit(x, y, 1)[0])


def fit(records: list[dict], source: str) -> Calibration:
    """:class:`Calibration` from ``bench --truth`` records (module docstring).

    Raises:
        ValueError: no case of :data:`CASE_FAMILY` with at least two FEM levels, or no cost records.
    """
    records = [r for r in records if r.get("mesh", "uniform") == "uniform"]  # graded rows follow another law
    order = {}
    for case, family in CASE_FAMILY.items():
        fem = sorted((r for r in records if r.get("case") == case and r.get("model") == "fem"
                      and r.get("rel_error_vs_truth")), key=lambda r: r["triangles"])[-FIT_LEVELS:]  # fmt: skip
        if len(fem) >= 2:
            order[family] = -2.0 * _slope([r["triangles"] for r in fem], [r["rel_error_vs_truth"] for r in fem])
    if not order:
        raise ValueError(f"no FEM records of the cases {sorted(CASE_FAMILY)} with two or more meshes to fit orders")
    cost = {}
    for key, integrator in (("euler", "euler"), ("implicit", "native-implicit")):
        rows = [r for r in records if r.get("model") == "msmtn" and r.get("integrator") == integrator
                and r.get("us_per_step") and r["triangles"] >= COST_MIN_TRIANGLES]  # fmt: skip
        sizes = sorted({r["triangles"] for r in rows})
        if len(sizes) >= 2:
            best = [min(r["us_per_step"] for r in rows if r["triangles"] == n) for n in sizes]
            cost[key] = _slope(sizes, best)
    if not cost:
        raise ValueError(f"no msmtn cost records of {COST_MIN_TRIANGLES}+ triangles on two or more meshes")
    bad = {k: v for k, v in {**order, **cost}.items() if not (math.isfinite(v) and v > 0)}
    if bad:
        raise ValueError(f"fitted exponents must be finite and > 0, got {bad}")
    return Calibration(order, cost, source)
