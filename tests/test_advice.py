"""msmtn_mj.advice: the error model against closed forms, the pieces against formulas, the advice on scenes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from msmtn_mj import Material, Mesh, UnstableTimestepWarning
from msmtn_mj.advice import advise, advise_membrane
from msmtn_mj.advice import calibration as cal
from msmtn_mj.advice import error as err
from msmtn_mj.app.advise import applied, check
from msmtn_mj.scene.remesh import subdivide, subdivided
from msmtn_mj.statics import solve_static

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "models" / "square_membrane" / "scene.xml"
MATERIAL = Material(young=80000.0, poisson=0.4, thickness=0.001, density=10.0)


# ---------------------------------------------------------------------------------------------- subdivision


def test_subdivide_counts_areas_and_held_vertices():
    """Four children per triangle, one vertex per edge, the area kept, the boundary held."""
    mesh = Mesh.disk(0.5, 0.2)
    fine, fixed = subdivide(mesh, mesh.boundary_vertices())
    assert fine.n_triangles == 4 * mesh.n_triangles
    assert fine.n_vertices == mesh.n_vertices + len(mesh.edges())
    assert math.isclose(np.abs(fine.areas()).sum(), np.abs(mesh.areas()).sum(), rel_tol=1e-12)
    # held: the old boundary vertices and the midpoints of the boundary edges, nothing inside
    np.testing.assert_array_equal(fixed, fine.boundary_vertices())


def test_subdivided_grid_is_the_grid_of_twice_the_cells():
    """On MuJoCo's grid, subdivision is the grid of twice the cells (same triangles)."""
    coarse, fine = Mesh.grid(1.0, 0.6, 3, 2), Mesh.grid(1.0, 0.6, 6, 4)
    mine, _ = subdivided(coarse, coarse.boundary_vertices(), 1)
    key = lambda m: {tuple(sorted(map(tuple, np.round(m.vertices[t], 12)))) for t in m.triangles}  # noqa: E731
    assert key(mine) == key(fine)


_SHEET_OBJ = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 0\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n"
_SHEET = """<mujoco>
  <worldbody>
    <body name="frame" pos="0 0 1">
      <flexcomp name="sheet" type="mesh" file="sq.obj" dim="2" radius="0.005" scale="0.5 0.5 1" pos="0.1 0 0"/>
    </body>
  </worldbody>
  <custom>
    <text name="msmtn:sheet" data="model=msmtn young=80000 poisson=0.4 thickness=0.001 density=10 fixed=boundary"/>
  </custom>
</mujoco>
"""


def test_refined_mesh_flexcomp_keeps_its_placement(tmp_path):
    """A mesh flexcomp with its own scale and pos: the refined scene's membrane is the same sheet, subdivided.

    The rest mesh holds the flexcomp's placement already; writing it back under the same scale and pos placed the
    refined sheet at half its size and shifted.
    """
    from msmtn_mj.runtime.loading import load
    from msmtn_mj.scene.remesh import refined_scene

    (tmp_path / "scene").mkdir()
    (tmp_path / "scene" / "sq.obj").write_text(_SHEET_OBJ)
    (tmp_path / "scene" / "scene.xml").write_text(_SHEET)
    refined = refined_scene(tmp_path / "scene" / "scene.xml", "sheet", 1, folder=tmp_path / "out")
    _, membranes = load(str(refined))
    rec = membranes["sheet"].record
    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0]]) * [0.5, 0.5, 1.0] + [0.1, 0, 0]
    tri = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    want, want_fixed = subdivide(Mesh(square, tri), [0, 1, 2, 3])  # the sheet placed by hand, then subdivided
    np.testing.assert_allclose(rec.mesh.vertices, want.vertices, atol=1e-7)  # float32 points
    np.testing.assert_array_equal(rec.mesh.triangles, want.triangles)
    np.testing.assert_array_equal(np.sort(rec.fixed), want_fixed)
    assert want.vertices[:, 0].max() == pytest.approx(0.6)  # the hand placement itself: x in [0.1, 0.6]


def test_refined_grid_scene_holds_the_same_points_given_by_index(tmp_path):
    """``fixed=`` indices name the held points of the scene's grid; in the refined grid they name others.

    Held here: two corners and a boundary edge, whose midpoint the refinement holds too (positions by hand).
    """
    from msmtn_mj.runtime.loading import load
    from msmtn_mj.scene.remesh import refined_scene

    (tmp_path / "scene").mkdir()
    (tmp_path / "scene" / "scene.xml").write_text(
        _SHEET.replace('type="mesh" file="sq.obj"', 'type="grid" count="5 5 1" spacing="0.25 0.25 1"')
        .replace(' scale="0.5 0.5 1" pos="0.1 0 0"', "")
        .replace("fixed=boundary", "fixed=0,1,24")
    )  # fmt: skip
    _, membranes = load(str(tmp_path / "scene" / "scene.xml"))
    given = membranes["sheet"].record.mesh.vertices[[0, 1, 24]]
    np.testing.assert_allclose(given, [[-0.5, -0.5, 0.0], [-0.5, -0.25, 0.0], [0.5, 0.5, 0.0]])  # the grid's order
    refined = refined_scene(tmp_path / "scene" / "scene.xml", "sheet", 1, folder=tmp_path / "out")
    _, membranes = load(str(refined))
    rec = membranes["sheet"].record
    assert rec.mesh.n_vertices == 81
    held = rec.mesh.vertices[rec.fixed]
    want = [[-0.5, -0.5, 0.0], [-0.5, -0.375, 0.0], [-0.5, -0.25, 0.0], [0.5, 0.5, 0.0]]
    np.testing.assert_allclose(held[np.lexsort(held.T[::-1])], want, atol=1e-7)


def test_subdivided_rejects_negative_levels():
    """A negative number of subdivisions is named."""
    with pytest.raises(ValueError, match="levels"):
        subdivided(Mesh.grid(1.0, 1.0, 2, 2), (), -1)


# ---------------------------------------------------------------------------------------------- loads


def test_consistent_loads_integrate_a_linear_field_exactly():
    """Total force and first moment of a linear field against their integrals."""
    mesh = Mesh.grid(1.0, 1.0, 5, 5)  # [-1/2, 1/2]^2
    x = mesh.vertices[:, 0]
    q = np.zeros((mesh.n_vertices, 3))
    q[:, 2] = x + 2.0
    f = err.consistent_loads(mesh, q)
    assert math.isclose(f[:, 2].sum(), 2.0, rel_tol=1e-12)  # int (x + 2) dA
    assert math.isclose(f[:, 2] @ x, 1.0 / 12.0, rel_tol=1e-12)  # int (x + 2) x dA = int x^2 = 1/12


def test_refined_load_keeps_the_total_force():
    """The load carried to the subdivided mesh has the same resultant."""
    mesh = Mesh.disk(0.5, 0.2)
    rng = np.random.default_rng(3)
    load = err.Load(rng.normal(size=(mesh.n_vertices, 3)), {0: np.array([0.0, 0.0, -1.0])})
    fine, _, fine_load = err.refine_load(mesh, mesh.boundary_vertices(), load)
    np.testing.assert_allclose(err.nodal_loads(fine, fine_load).sum(0), err.nodal_loads(mesh, load).sum(0),
                               rtol=1e-12, atol=1e-12)  # fmt: skip


# ---------------------------------------------------------------------------------------------- integrator


@pytest.mark.parametrize("implicit", [True, False])
@pytest.mark.parametrize("x", [0.05, 0.5, 1.5])
def test_frequency_error_is_the_recurrence_phase(implicit, x):
    """The formula against the phase of the integrator's own step matrix on an undamped oscillator."""
    h, w = 1e-3, x / 1e-3
    if implicit:  # backward Euler: (x, v)_{n+1} = A^-1 (x, v)_n
        step = np.linalg.inv(np.array([[1.0, -h], [h * w**2, 1.0]]))
    else:  # MuJoCo's semi-implicit Euler: v += h a(x); x += h v
        step = np.array([[1.0 - h**2 * w**2, h], [-h * w**2, 1.0]])
    lam = np.linalg.eigvals(step)
    phase = abs(np.angle(lam[0])) / h
    assert math.isclose(1.0 + err.frequency_error(w, h, implicit), phase / w, rel_tol=1e-10)


# ---------------------------------------------------------------------------------------------- cost


@pytest.mark.parametrize("implicit", [True, False])
def test_two_level_cost_recovers_a_fixed_part_plus_a_power_law(implicit):
    """Costs F + B 4^(k q) measured at k = 0, 1 give the law back at k = 3; explicit timesteps halve."""
    from msmtn_mj.advice.cost import Timing, scaled_cost, two_level_cost

    fixed, b, q = 40.0, 10.0, 1.3
    us = lambda k: fixed + b * 4.0 ** (k * q)  # noqa: E731
    dt0 = 1e-3
    t0 = Timing(us(0), dt0, 100)
    t1 = Timing(us(1), dt0 if implicit else dt0 / 2, 100)
    dt, cost = two_level_cost(t0, t1, 3, q, implicit)
    want_dt = dt0 if implicit else dt0 / 8
    assert math.isclose(dt, want_dt, rel_tol=1e-12)
    assert math.isclose(cost, 1e-6 * us(3) / want_dt, rel_tol=1e-12)
    _, one = scaled_cost(t0, 3, q, implicit)  # no fixed part: the whole step grows
    assert one > cost


# ---------------------------------------------------------------------------------------------- the mesh error


def _square_poisson_centre(side: float, tension: float, pressure: float, terms: int = 200) -> float:
    """Centre deflection of ``T lap w = -p`` on a square held at its edges: the double sine series."""
    total = 0.0
    for m in range(1, terms, 2):
        for n in range(1, terms, 2):
            sign = (-1) ** ((m - 1) // 2 + (n - 1) // 2)
            total += sign / (m * n * (m * m + n * n))
    return 16.0 * pressure * side**2 / (math.pi**4 * tension) * total


@pytest.mark.slow
def test_mesh_error_estimate_matches_the_closed_form_error():
    """Richardson's estimate against the true error of a tensioned square under pressure (double sine series).

    Three levels (8, 16, 32 cells) give the scene's own order; the error beyond them (64 cells) is extrapolated;
    with two levels only, the smooth family's calibrated order does it.
    """
    sigma, p = 100.0, 1e-5  # Pa; deflection ~1e-5 of the side: the stiffening by it is ~1e-5 (at 1e-3 Pa, 0.15 %)
    tension = sigma * MATERIAL.thickness
    exact = _square_poisson_centre(1.0, tension, p)
    mesh = Mesh.grid(1.0, 1.0, 8, 8)
    fixed = mesh.boundary_vertices()
    load = err.Load(np.zeros((mesh.n_vertices, 3)))
    load.pressure_field[:, 2] = -p
    smooth = cal.stored().order_of("smooth")
    est = err.mesh_error(mesh, MATERIAL, fixed, load, order=smooth, prestress=sigma)
    two = err.mesh_error(mesh, MATERIAL, fixed, load, order=smooth, prestress=sigma, three_levels=0)
    assert len(est.levels) == 3 and len(two.levels) == 2
    assert 1.8 < est.observed < 2.2
    fine = Mesh.grid(1.0, 1.0, 64, 64)
    q = np.zeros((fine.n_vertices, 3))
    q[:, 2] = -p
    u = solve_static(fine, MATERIAL, fixed=fine.boundary_vertices(), loads=err.consistent_loads(fine, q), model="fem",
                     prestress=sigma)  # fmt: skip
    true = {0: (est.coarse - exact) / exact, 3: (np.linalg.norm(u, axis=1).max() - exact) / exact}
    assert 0.8 < est.error / true[0] < 1.25
    assert 0.5 < est.at(3) / true[3] < 2.0
    assert 0.5 < two.error / true[0] < 2.0
    assert 0.5 < two.at(3) / true[3] < 2.0


def test_a_point_load_on_a_tensioned_membrane_hardly_converges_and_says_so():
    """Its deflection grows like ln(1/h) (Green's function of the Laplacian): a tiny observed order, a bounded w*."""
    mesh = Mesh.grid(1.0, 1.0, 8, 8)
    load = err.Load(np.zeros((mesh.n_vertices, 3)), {mesh.vertex_nearest((0.0, 0.0)): np.array([0.0, 0.0, -1e-6])})
    est = err.mesh_error(mesh, MATERIAL, mesh.boundary_vertices(), load, order=0.69, prestress=100.0)
    d1, d2 = est.levels[0] - est.levels[1], est.levels[1] - est.levels[2]
    assert d1 < 0 and d2 < 0 and math.isclose(d1, d2, rel_tol=0.3)  # ln(1/h): equal steps per halving
    assert est.observed is not None and est.observed < 0.3
    assert est.extrapolated > est.levels[-1] > 0  # finite, past the finest level (the clamped order)


def test_mesh_error_rejects_a_bad_order():
    """A non-positive order is named."""
    mesh = Mesh.grid(1.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match="order"):
        err.mesh_error(mesh, MATERIAL, mesh.boundary_vertices(), err.Load(np.zeros((9, 3))), order=0.0)


# ---------------------------------------------------------------------------------------------- calibration


def test_fit_recovers_known_orders_and_exponents():
    """Synthetic records with known power laws give their exponents back."""
    recs = []
    for n in (100, 400, 1600, 6400):
        recs.append({"case": "hencky-disk", "model": "fem", "triangles": n, "rel_error_vs_truth": 3.0 * n**-1.0})
        recs.append({"case": "point-square", "model": "fem", "triangles": n, "rel_error_vs_truth": 0.5 * n**-0.35})
        for integ, q in (("euler", 1.0), ("native-implicit", 1.5)):
            recs.append({"case": "hencky-disk", "model": "msmtn", "integrator": integ, "triangles": n,
                         "us_per_step": 2e-3 * n**q})  # fmt: skip
    fitted = cal.fit(recs, "synthetic")
    assert math.isclose(fitted.order["smooth"], 2.0, rel_tol=1e-9)
    assert math.isclose(fitted.order["point"], 0.7, rel_tol=1e-9)
    assert math.isclose(fitted.cost_exponent["euler"], 1.0, rel_tol=1e-9)
    assert math.isclose(fitted.cost_exponent["implicit"], 1.5, rel_tol=1e-9)
    assert fitted.order_of("patch") == fitted.order["point"]  # an uncalibrated family takes the roughest order


def test_calibrate_writes_what_fit_finds(tmp_path):
    """The command's refit goes through fit and round-trips through the stored format."""
    from msmtn_mj.app.advise import calibrate

    recs = [
        {"case": "point-square", "model": "fem", "triangles": n, "rel_error_vs_truth": n**-0.25}
        for n in (72, 288, 1152)
    ]
    recs += [{"case": "point-square", "model": "msmtn", "integrator": "euler", "triangles": n, "us_per_step": n * 1e-2}
             for n in (600, 2400)]  # fmt: skip
    src = tmp_path / "records.json"
    src.write_text(json.dumps(recs))
    calibrate(src, out=tmp_path / "trade.json")
    back = cal.stored(tmp_path / "trade.json")
    assert math.isclose(back.order["point"], 0.5, rel_tol=1e-9)
    assert math.isclose(back.cost_exponent["euler"], 1.0, rel_tol=1e-9)
    assert "records.json" in back.source
    src.write_text("{}")
    with pytest.raises(ValueError, match="JSON list"):
        calibrate(src, out=tmp_path / "x.json")


def test_fit_needs_fem_records():
    """Records without FEM rows cannot calibrate an order."""
    with pytest.raises(ValueError, match="FEM records"):
        cal.fit([{"case": "hencky-disk", "model": "msmtn", "triangles": 10}], "x")


def test_stored_orders_are_physical():
    """A smooth load converges at about h^2 (linear elements), a point load below h^1 (singular)."""
    c = cal.stored()
    assert 1.5 < c.order["smooth"] < 2.6
    assert 0.3 < c.order["point"] < 1.0
    assert c.source


# ---------------------------------------------------------------------------------------------- the advice


@pytest.fixture(scope="module")
def square_advice():
    """The advice for the bundled point-loaded square at 20 %."""
    return advise(SQUARE, 0.2, probe_steps=600)


@pytest.mark.slow
def test_advice_on_the_point_loaded_square(square_advice):
    """The record has the issue's fields; the edge-only models are off by their measured error."""
    (a,) = square_advice
    r = a.record()
    for key in ("membrane", "model", "integrator", "timestep", "triangles_needed", "predicted_error",
                "predicted_cost_per_simulated_s", "reason", "unneeded"):  # fmt: skip
        assert key in r
    assert r["family"] == "point"
    assert r["predicted_error"] <= 0.2
    assert r["model"] in ("msmtn", "mujoco-flex", "msmtn-linear")  # the edge-only models are ~5 % off here
    lloyd = next(c for c in r["configs"] if c["model"] == "lloyd")
    assert abs(lloyd["model_error"]) > 0.01


@pytest.mark.slow
def test_check_measures_the_predicted_error_within_a_factor_two(square_advice):
    """The truth is an independent Richardson sequence (its own observed order)."""
    out = check(SQUARE, square_advice[0], max_truth_triangles=3200, cost=False)  # 200, 800, 3,200 triangles
    assert "measured_error" in out, out
    assert 0.5 < out["error_ratio"] < 2.0, out


@pytest.mark.slow
def test_applied_sets_model_integrator_and_timestep(square_advice):
    """``run --advise`` takes the chosen model, integrator and timestep."""
    kwargs, _ = applied(square_advice)
    c = square_advice[0].chosen
    assert kwargs["model"] == c.model and kwargs["implicit"] == c.implicit
    assert math.isclose(kwargs["timestep"], c.timestep)


@pytest.mark.slow
def test_advise_membrane_in_python():
    """A mesh, a material and a pressure: the smooth family, within the tolerance; a bad family named."""
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    a = advise_membrane(mesh, MATERIAL, 0.05, fixed=mesh.boundary_vertices(), pressure=0.2, prestress=50.0,
                        models=("msmtn", "lloyd"))  # fmt: skip
    assert a.load.family == "smooth" and a.chosen is not None
    assert a.chosen.predicted_error <= 0.05
    with pytest.raises(ValueError, match="family"):
        advise_membrane(mesh, MATERIAL, 0.05, fixed=mesh.boundary_vertices(), family="bumpy")


def test_a_membrane_no_load_deflects_gets_no_configuration():
    """Without gravity, pressure or forces the deflection is zero: nothing chosen, not a zero-error advice.

    Every error would read 0 (``w* = 0``) and the cheapest configuration on any mesh would "reach" the tolerance.
    """
    mesh = Mesh.grid(1.0, 1.0, 4, 4)
    a = advise_membrane(mesh, MATERIAL, 0.05, fixed=mesh.boundary_vertices())
    assert a.chosen is None and a.configs == []
    assert "deflects it by nothing" in a.reason and "none" in a.reason
    assert a.record()["model"] is None and a.record()["predicted_error"] is None


@pytest.mark.parametrize("tol", [0.0, 1.0, -0.1, float("nan"), "x"])
def test_bad_tolerance_is_named(tol):
    """A tolerance outside (0, 1) is refused by name."""
    with pytest.raises(ValueError, match="tolerance"):
        advise(SQUARE, tol)


def test_unknown_model_is_named():
    """An unknown model is refused by name."""
    with pytest.raises(ValueError, match="models"):
        advise(SQUARE, 0.1, models=("msmtn", "bogus"))


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "msmtn_mj", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_bad_tolerance_is_one_line(tmp_path):
    """From another folder: exit 2 and one line naming the tolerance."""
    res = _cli("advise", str(SQUARE), "--tolerance", "2", cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "tolerance" in res.stderr


@pytest.mark.slow
def test_contact_nothing_touches_is_reported(tmp_path):
    """The trampoline without its ball: contact on, nothing to touch."""
    xml = (ROOT / "models" / "trampoline" / "scene.xml").read_text()
    start, end = xml.index('<body name="ball"'), xml.index("</body>", xml.index('<body name="ball"'))
    scene = tmp_path / "bare.xml"
    scene.write_text(xml[:start] + xml[end + len("</body>") :].replace("steps=5000", "steps=400"))
    (a,) = advise(scene, 0.3, models=("msmtn",))
    assert any(u.startswith("contact:") for u in a.unneeded), a.unneeded
    assert a.load.family == "smooth"
    kwargs, _ = applied([a])
    assert kwargs["contact_off"] == (a.membrane,)


def test_contact_is_kept_where_the_probe_stopped_short():
    """A probe cut short by its budget saw no contact in part of the run only: contact stays on (not "contact:")."""
    from msmtn_mj.advice.probe import MembraneProbe, Probe
    from msmtn_mj.advice.unneeded import unneeded
    from msmtn_mj.runtime.simulation import Simulation

    sim = Simulation(str(ROOT / "models" / "trampoline" / "scene.xml"))
    (name,) = sim.membranes
    n = sim.membranes[name].mesh.n_vertices
    quiet = MembraneProbe(0.0, np.zeros(n))
    short = Probe({name: quiet}, 40, 5000, 0.08, 10.0, 0.002, False)
    whole = Probe({name: quiet}, 5000, 5000, 10.0, 10.0, 0.002, False)
    kept = unneeded(sim, name, quiet, short, [], 0.1)
    assert not any(u.startswith("contact:") for u in kept) and any("40 of 5000" in u for u in kept), kept
    assert any(u.startswith("contact:") for u in unneeded(sim, name, quiet, whole, [], 0.1))


@pytest.mark.slow
def test_a_scene_that_diverges_as_given_is_probed_implicitly_and_says_so(tmp_path):
    """The gripper drum at 4.5 ms, 9x its explicit limit: the explicit probe diverges, the advice still comes."""
    scene = tmp_path / "gripper_drum" / "scene.xml"
    scene.parent.mkdir()
    scene.write_text((ROOT / "models" / "gripper_drum" / "scene.xml").read_text().replace(
        '<option timestep="0.0002"', '<option timestep="0.0045"'))  # fmt: skip
    with pytest.warns(UnstableTimestepWarning):
        (a,) = advise(scene, 0.1, models=("msmtn",), probe_steps=200)
    assert a.reason.startswith("the scene as given diverges (") and "implicit step" in a.reason
    assert a.chosen is not None and a.chosen.implicit
    assert a.current.integrator == "euler" and a.current.note.startswith("diverges")  # the scene as given
    assert "no configuration" not in a.reason


@pytest.mark.slow
def test_run_advise_from_another_folder(tmp_path):
    """``run --advise`` runs and says what it changed."""
    res = _cli("run", str(SQUARE), "--advise", "0.2", "--steps", "50", "--quiet", "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert isinstance(summary["advice_applied"], list)
    assert "run --advise" in res.stderr
    assert summary["steps"] == 50


@pytest.mark.parametrize("argv", [["advise", "{scene}", "--tolerance", "0.1"], ["run", "{scene}", "--advise", "0.1"]])
def test_advise_on_a_scene_without_membranes_says_so(argv, tmp_path, capsys):
    """``advise`` (and ``run --advise``) on a scene without membranes: exit status 2 and a line saying so."""
    from msmtn_mj.app import cli

    scene = tmp_path / "empty.xml"
    scene.write_text('<mujoco><worldbody><body><freejoint/><geom size=".1"/></body></worldbody></mujoco>')
    assert cli.main([a.format(scene=scene) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "has no membranes, so there is nothing to advise" in err and "msmtn:NAME" in err


@pytest.mark.slow
def test_a_flat_pad_scene_is_advised_the_implicit_step_at_its_own_timestep(tmp_path):
    """The box press at the robot's 2 ms: explicit steps are not advised (they cannot hold a flat pad), implicit is.

    The scene as given is described as it is (Euler, diverging), and the reason does not contradict the rows.
    """
    from test_contact_coupling import press_spec

    spec = press_spec(0.002)
    spec.add_text(name="msmtn-run", data="steps=150 ctrl:pz=ramp(0,-0.006,0,0.03)")
    scene = tmp_path / "press.xml"
    scene.write_text(spec.to_xml())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (a,) = advise(scene, 0.1, models=("msmtn", "vangelder"), probe_steps=150)
    explicit = [c for c in a.configs if not c.implicit]
    assert explicit and all(c.note.startswith("not advised: ") and "'pad'" in c.note for c in explicit)
    assert a.chosen is not None and a.chosen.implicit and a.chosen.timestep == pytest.approx(0.002)
    assert a.current.integrator == "euler"
    assert "no configuration" not in a.reason
