"""Tests for bench/truth_graded.py: the graded levels of ``bench --truth``'s ``point-square`` case."""

from __future__ import annotations

import numpy as np
import pytest

from msmtn_mj.bench import truth_cases as btc
from msmtn_mj.bench.truth_graded import graded_square_case, kind
from msmtn_mj.bench.truth_report import COLUMNS, format_report


@pytest.mark.slow
def test_graded_level_is_the_point_loaded_square():
    """Unit area, the rim held, the whole force on the centre vertex, which sits at the origin."""
    case, loads = graded_square_case(200, btc.SQUARE_FORCE)
    assert np.isclose(np.abs(case.mesh.areas()).sum(), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(case.fixed, case.mesh.boundary_vertices())
    np.testing.assert_allclose(case.mesh.vertices[case.centre], 0.0, atol=1e-15)
    np.testing.assert_allclose(loads.sum(axis=0), [0.0, 0.0, -btc.SQUARE_FORCE])
    assert loads[case.centre, 2] == -btc.SQUARE_FORCE


def test_records_and_front_name_the_mesh_kind():
    """The level's kind goes into its records' ``mesh`` and the report's columns."""
    uniform = btc.square_level(4)
    level = btc.Level(uniform.case, uniform.point_loads, kind=kind(0.01))
    assert level.kind == "graded, min edge 0.01" and kind(0.0) == "graded" and uniform.kind == "uniform"
    assert "mesh" in COLUMNS
    rec = {"case": "point-square", "quantity": "centre deflection", "truth": 1.0, "truth_source": "x", "damping": 1.0,
           "model": "msmtn", "integrator": "euler", "mesh": "graded", "triangles": 200, "timestep": 1e-4,
           "value": 0.9, "rel_error_vs_truth": 0.1, "rel_error_vs_same_mesh_fem": 0.0, "us_per_step": 10.0,
           "cost_per_simulated_s": 0.1, "value_from": "mujoco", "note": None,
           "machine": {"cpu": "c", "cores": 2, "load": 0, "mujoco": "4"}}  # fmt: skip
    assert "graded" in format_report([rec])
