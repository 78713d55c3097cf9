"""Tests for advice/error.py with rubber materials: errors measured against ``fem-rubber`` (issue 25)."""

import importlib

import numpy as np
import pytest

from msmtn_mj import Material, Mesh, rubber
from msmtn_mj.advice import error as err
from msmtn_mj.statics import solve_static

#: Both sides solve the same static problems with solve_static's tolerance (1e-8 of the load): round-off beyond.
_SAME_RTOL = 1e-6
adv = importlib.import_module("msmtn_mj.advice.advise")  # the package exports the function under the same name
SILICONE = Material.rubber(rubber.NeoHookean(3e4), thickness=1e-3, density=1100.0)


def _peak(mesh, material, model, pressure):
    u = solve_static(mesh, material, fixed=mesh.boundary_vertices(), pressure=pressure, model=model)
    return float(np.linalg.norm(u, axis=1).max())


def test_the_truth_of_a_rubber_material_is_fem_rubber():
    """A rubber material is judged against fem-rubber, any other against the StVK fem."""
    assert err.truth_model(SILICONE) == "fem-rubber" and err.truth_model(Material(1e5, 0.3)) == "fem"
    assert "fem-rubber" in adv.RUBBER_MODELS and adv._settings(0.05, None, False, ("msmtn", "fem-rubber"))


@pytest.mark.slow
def test_model_errors_of_a_rubber_drum_are_measured_from_fem_rubber():
    """A pressed silicone drum: the StVK models' errors are their deflections against fem-rubber's, computed here.

    The truth's own error is zero and the load is the one asked for (fem-rubber converges under it).
    """
    mesh = Mesh.grid(0.1, 0.1, 6, 6)
    fixed = mesh.boundary_vertices()
    load = err.Load(np.zeros((mesh.n_vertices, 3)), pressure=300.0)
    load, u = err.converging_load(mesh, SILICONE, fixed, load)
    w_rubber = _peak(mesh, SILICONE, "fem-rubber", 300.0)
    assert load.pressure == 300.0 and abs(np.linalg.norm(u, axis=1).max() / w_rubber - 1.0) < _SAME_RTOL
    errors = err.model_errors(mesh, SILICONE, fixed, load, ["fem-rubber", "fem", "msmtn"], w_rubber)
    assert errors["fem-rubber"] == 0.0
    for model in ("fem", "msmtn"):
        expected = _peak(mesh, SILICONE, model, 300.0) / w_rubber - 1.0
        assert abs(errors[model] - expected) < _SAME_RTOL and errors[model] < -0.05  # StVK is stiffer than rubber
