"""msmtn_mj.advice with graded meshes (advice/grade.py): the square membrane's advice is graded, and checked.

The truth is independent of the grading: Richardson's extrapolation (:func:`msmtn_mj.truth.richardson`) of the StVK
FEM centre deflection on uniform grids of 10, 20 and 40 cells.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from msmtn_mj import Material, Mesh
from msmtn_mj import truth as tr
from msmtn_mj.advice import advise, grade
from msmtn_mj.advice import error as err

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "models" / "square_membrane" / "scene.xml"
MATERIAL = Material(young=80000.0, poisson=0.4, thickness=0.001, density=10.0)
TOLERANCE = 0.05
#: The issue's bound: at most half the uniform advice's 1,678 triangles.
MAX_GRADED_TRIANGLES = 800


def _point_square(cells: int):
    mesh = Mesh.grid(1.0, 1.0, cells, cells)
    load = err.Load(np.zeros((mesh.n_vertices, 3)), {mesh.vertex_nearest((0, 0)): np.array([0, 0, -0.1])}, 0.0,
                    "point", [])  # fmt: skip
    return mesh, mesh.boundary_vertices(), load


@functools.lru_cache(maxsize=None)
def _uniform_truth() -> float:
    values = []
    for cells in (10, 20, 40):
        mesh, fixed, load = _point_square(cells)
        values.append(err.peak_deflection(mesh, MATERIAL, fixed, load))
    return tr.richardson(values, ratio=2.0)["value"]


@pytest.mark.slow
def test_square_advice_is_graded_and_checked(cli, tmp_path):
    """``msmtn-mj advise SQUARE --tolerance 0.05 --check``: graded, at most 800 triangles, measured error <= 5 %.

    And the advised mesh's FEM is within the tolerance of the uniform grids' truth (not the check's own).
    """
    res = cli("advise", SQUARE, "--tolerance", TOLERANCE, "--check", "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    (rec,) = json.loads(res.stdout)
    assert rec["mesh_kind"] == "graded", rec["reason"]
    assert rec["triangles_advised"] <= MAX_GRADED_TRIANGLES
    assert rec["check"]["mesh_kind"] == "graded"
    assert rec["check"]["triangles"] == rec["triangles_advised"]
    assert rec["check"]["measured_error"] <= TOLERANCE
    assert abs(rec["graded"]["mesh_levels"][0] - _uniform_truth()) / _uniform_truth() <= TOLERANCE


def test_uniform_advice_when_grading_is_off():
    """``graded=False`` gives the uniform advice; a graded mesh needs a flat membrane."""
    assert not grade.flat(Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 1, 2], [0, 2, 3]]))
    assert grade.flat(Mesh.grid(1.0, 1.0, 2, 2))
    with pytest.raises(ValueError, match="tolerance"):
        advise(SQUARE, 0.0, graded=False)
