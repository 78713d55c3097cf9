"""Tests for scene/regrade.py: a scene copied onto a graded mesh keeps its held vertices and its vertex forces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from msmtn_mj.mesh.graded import graded_mesh
from msmtn_mj.runtime.loading import load
from msmtn_mj.scene.regrade import graded_scene, regradable
from msmtn_mj.scene.remesh import RemeshError

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "models" / "square_membrane" / "scene.xml"
#: MuJoCo stores a mesh flexcomp's points in float32.
_FLOAT32_ATOL = 1e-7


def _graded(rec, fixed):
    size = lambda p: 0.02 + 0.3 * np.linalg.norm(p, axis=1)  # noqa: E731
    return graded_mesh(rec.mesh, size, fixed=fixed, keep=rec.mesh.vertices[[60]])


def test_square_on_a_graded_mesh(tmp_path):
    """The square's grid becomes the graded mesh: same points, rim held, the centre force on the centre vertex."""
    from msmtn_mj.runtime.simulation import Simulation

    _, membranes = load(str(SQUARE))
    rec = membranes["square"].record
    g, held, kept = _graded(rec, rec.fixed)
    path = graded_scene(SQUARE, "square", g, held, folder=tmp_path)
    _, membranes = load(str(path))
    new = membranes["square"].record
    np.testing.assert_allclose(new.mesh.vertices, g.vertices, atol=_FLOAT32_ATOL)
    np.testing.assert_array_equal(new.mesh.triangles, g.triangles)
    np.testing.assert_array_equal(np.sort(new.fixed), held)
    sim = Simulation(str(path))
    ((body, wrench),) = sim.directives.xfrc.items()
    vertex = new.free[new.bodies.index(body)]
    np.testing.assert_allclose(new.mesh.vertices[vertex], 0.0, atol=_FLOAT32_ATOL)  # the load's vertex, (0, 0, 0)
    np.testing.assert_allclose(wrench[:3], [0.0, 0.0, -0.1])
    assert "fixed=boundary" in path.read_text()
    assert regradable(SQUARE, rec) and regradable(path, new)
    assert not regradable(tmp_path / "missing.xml", rec)


def test_partly_held_grid_lists_its_held_vertices(tmp_path):
    """A grid held on one edge only: ``fixed=`` lists the graded mesh's vertices on that edge."""
    src = tmp_path / "src" / "square_membrane"
    src.mkdir(parents=True)
    text = SQUARE.read_text().replace("fixed=boundary", "fixed=" + ",".join(str(i) for i in range(11)))
    (src / "scene.xml").write_text(text)
    _, membranes = load(str(src / "scene.xml"))
    rec = membranes["square"].record
    assert np.allclose(rec.mesh.vertices[rec.fixed, 0], -0.5)  # the grid's first column: x = -0.5
    g, held, _ = _graded(rec, rec.fixed)
    path = graded_scene(src / "scene.xml", "square", g, held, folder=tmp_path / "out")
    _, membranes = load(str(path))
    new = membranes["square"].record
    np.testing.assert_array_equal(np.sort(new.fixed), np.flatnonzero(np.isclose(g.vertices[:, 0], -0.5)))


def test_unknown_membrane_is_named(tmp_path):
    """A membrane the scene does not have: RemeshError naming it."""
    _, membranes = load(str(SQUARE))
    rec = membranes["square"].record
    g, held, _ = _graded(rec, rec.fixed)
    with pytest.raises(RemeshError, match="no membrane 'drum'"):
        graded_scene(SQUARE, "drum", g, held, folder=tmp_path)


def test_pinned_vertex_stays_held(tmp_path):
    """A ``<pin>`` inside the grid: the graded scene holds the vertex at its position through ``fixed=``."""
    src = tmp_path / "src" / "square_membrane"
    src.mkdir(parents=True)
    text = SQUARE.read_text().replace('<contact contype="0" conaffinity="0"/>',
                                      '<contact contype="0" conaffinity="0"/><pin id="38"/>')  # fmt: skip
    (src / "scene.xml").write_text(text)
    _, membranes = load(str(src / "scene.xml"))
    rec = membranes["square"].record
    pin = rec.mesh.vertices[38]
    assert 38 in rec.fixed and 38 not in rec.mesh.boundary_vertices()
    g, held, _ = _graded(rec, rec.fixed)
    path = graded_scene(src / "scene.xml", "square", g, held, folder=tmp_path / "out")
    assert "<pin" not in path.read_text()
    _, membranes = load(str(path))
    new = membranes["square"].record
    j = int(np.linalg.norm(new.mesh.vertices - pin, axis=1).argmin())
    np.testing.assert_allclose(new.mesh.vertices[j], pin, atol=_FLOAT32_ATOL)
    assert j in new.fixed
    np.testing.assert_array_equal(np.sort(new.fixed), held)
