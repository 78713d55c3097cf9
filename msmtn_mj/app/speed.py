"""Benchmarks of the library's kernels: identification cost, conditioning, force-evaluation cost.

Run them with ``msmtn-mj conditioning`` and ``msmtn-mj speed``; timings are medians of repeats.
"""

from __future__ import annotations

import math
import time

import numpy as np

from msmtn_mj.elastic.forces import SPRING_MODELS, SpringModel
from msmtn_mj.elastic.identification import EDGES, identification_condition, msmtn_constants
from msmtn_mj.material import Material, isotropic_matrix
from msmtn_mj.mesh import Mesh


def _isosceles(apex_deg: float) -> np.ndarray:
    """Isosceles triangle with base 1 and apex angle ``apex_deg``: ``(1, 3, 2)``."""
    h = 0.5 / math.tan(math.radians(apex_deg) / 2)
    return np.array([[[0.0, 0.0], [1.0, 0.0], [0.5, h]]])


def conditioning_records(poisson: float = 0.3) -> list[dict]:
    """Spring constants and conditioning of the identification as the minimum angle falls.

    Two families: thin isosceles triangles (apex = minimum angle) and flat obtuse ones (apex = largest angle).
    Springs are reported in units of ``E t``.
    """
    records = []
    cases = [("sliver", a, _isosceles(a)) for a in (60.0, 30.0, 20.0, 10.0, 5.0, 2.0, 1.0)]
    cases += [("obtuse", a, _isosceles(a)) for a in (120.0, 150.0, 160.0, 170.0)]
    for family, apex, rest in cases:
        edge_k, slave_k = msmtn_constants(rest, isotropic_matrix(1.0, poisson), 1.0)
        k = np.concatenate([edge_k, slave_k], axis=1)[0]
        angles = [apex, (180.0 - apex) / 2]
        records.append(
            {
                "family": family,
                "min_angle_deg": min(angles),
                "max_angle_deg": max(angles),
                "max_abs_k_over_Et": float(np.abs(k).max()),
                "min_k_over_Et": float(k.min()),
                "negative_springs": int(np.sum(k < 0)),
                "condition": float(identification_condition(rest)[0]),
            }
        )
    return records


def _median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def identification_seconds(n_triangles: int = 100_000, repeats: int = 3) -> dict:
    """Time :func:`msmtn_constants` on ``n_triangles`` random triangles."""
    rng = np.random.default_rng(0)
    rest = np.zeros((n_triangles, 3, 2))
    rest[:, 1, 0] = 1.0
    rest[:, 2] = np.column_stack([rng.uniform(0.1, 0.9, n_triangles), rng.uniform(0.4, 1.2, n_triangles)])
    d = isotropic_matrix(1.0, 0.3)
    seconds = _median_seconds(lambda: msmtn_constants(rest, d, 1.0), repeats)
    return {"triangles": n_triangles, "seconds": seconds, "ns_per_triangle": 1e9 * seconds / n_triangles}


def force_records(sizes=(200, 2_000, 20_000, 200_000), repeats: int = 5) -> list[dict]:
    """Microseconds per force evaluation of every spring model on square grids, side by side.

    The state is a small random perturbation of the rest shape; the exact slaves are warm-started from the
    previous evaluation, as in a time-stepping loop.
    """
    rng = np.random.default_rng(0)
    material = Material(80000.0, 0.4, 0.001, 1.0)
    records = []
    for target in sizes:
        cells = max(1, int(round(math.sqrt(target / 2))))
        mesh = Mesh.grid(1.0, 1.0, cells, cells, diagonal="unionjack")
        x = mesh.vertices + 1e-3 / cells * rng.standard_normal(mesh.vertices.shape)
        reps = repeats if mesh.n_triangles <= 20_000 else max(2, repeats // 2)
        row = {}
        for model in SPRING_MODELS:
            sm = SpringModel(mesh, material, model)
            sm.forces(x)
            row[model] = 1e6 * _median_seconds(lambda sm=sm: sm.forces(x), reps)
        for model in SPRING_MODELS:
            records.append(
                {
                    "triangles": mesh.n_triangles,
                    "model": model,
                    "us_per_eval": row[model],
                    "ns_per_triangle": 1e3 * row[model] / mesh.n_triangles,
                    "ratio_to_vangelder": row[model] / row["vangelder"],
                }
            )
    return records


__all__ = ["EDGES", "conditioning_records", "force_records", "identification_seconds"]
