"""Tests for validate.py: the tensile cases of the paper, every model against the FEM reference."""

import json
import subprocess
import sys

import numpy as np
import pytest

from msmtn_mj.app.validate import run_case, square_case, table3_cases, table4_cases

#: The issue's bar: MSMTN within 1 % of the nonlinear FEM on the same 200-triangle square.
SQUARE_RTOL = 0.01


def _by_model(records, quantity):
    return {r["model"]: r for r in records if r["quantity"] == quantity}


@pytest.mark.parametrize("diagonal", ["flexcomp", "alternate"])
def test_square_membrane_msmtn_within_one_percent_of_fem(diagonal):
    """Paper sec. 4.2 (10x10, F = 0.1): MSMTN within 1 % of FEM on the same mesh, paper values beside ours."""
    recs = _by_model(run_case(square_case(10, diagonal), ("msmtn-classic", "vangelder", "lloyd", "fem")), "w_centre")
    assert abs(recs["msmtn-classic"]["rel_error"]) < SQUARE_RTOL
    # the paper's numbers (sec. 4.2: MSMTN 0.0619271, FEM 0.062164) lie within 1 % of our FEM on this mesh
    assert abs(0.062164 / recs["fem"]["value"] - 1) < 0.01
    assert abs(0.0619271 / recs["msmtn-classic"]["value"] - 1) < 0.01
    # what MSMTN buys: the classical edge springs are off by several percent on the same mesh
    assert abs(recs["vangelder"]["rel_error"]) > 3 * abs(recs["msmtn-classic"]["rel_error"])
    assert abs(recs["lloyd"]["rel_error"]) > 3 * abs(recs["msmtn-classic"]["rel_error"])


def test_table4_small_load_reproduces_linear_cst_values_of_errata():
    """Table 4 at F = 0.01 (labels corrected): MSMTN gives ERRATA's linear CST UX = 0.336e-3, UY = 0.1008e-3."""
    recs = run_case(table4_cases((0.01,))[0], ("msmtn-classic", "msmtn-linear", "vangelder", "lloyd", "fem"))
    ux, uy = _by_model(recs, "UX"), _by_model(recs, "UY")
    for model in ("msmtn-classic", "msmtn-linear"):
        # at 0.03 % strain the geometric nonlinearity is ~1e-3 relative
        assert ux[model]["value"] == pytest.approx(0.336e-3, rel=2e-3)
        assert uy[model]["value"] == pytest.approx(0.1008e-3, rel=2e-3)
    # Van Gelder and Lloyd miss UY by tens of percent on this element: edge springs cannot be exact
    assert abs(uy["vangelder"]["rel_error"]) > 0.3 and abs(uy["lloyd"]["rel_error"]) > 0.3


def test_table3_msmtn_over_linear_fem_ratio_matches_paper_claim():
    """Table 3 at Fy = 0.1: MSMTN / linear FEM = 1 to 1e-3 (the paper's 0.00 %), and apex UY = 0.16238e-2."""
    recs = _by_model(run_case(table3_cases((0.1,))[0], ("msmtn-classic", "fem-linear", "fem")), "UY")
    assert recs["fem-linear"]["value"] == pytest.approx(0.16238e-2, rel=5e-5)  # ERRATA.md
    assert recs["msmtn-classic"]["value"] / recs["fem-linear"]["value"] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.slow
def test_validate_command_prints_json_records():
    """``msmtn-mj validate --quick --json`` prints one JSON list with the documented keys."""
    out = subprocess.run(
        [sys.executable, "-m", "msmtn_mj", "validate", "--quick", "--json"], capture_output=True, text=True, check=True
    ).stdout
    records = json.loads(out)
    keys = {"case", "model", "quantity", "value", "reference", "rel_error", "paper", "seconds"}
    assert all(keys <= set(r) for r in records)
    assert {r["model"] for r in records} >= {"msmtn", "msmtn-linear", "vangelder", "lloyd", "fem"}
    square = [r for r in records if "square" in r["case"] and r["model"] == "fem"]
    assert square and all(np.isfinite(r["value"]) for r in square)
