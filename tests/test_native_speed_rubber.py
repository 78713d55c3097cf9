"""Smoke test of benchmarks/native_speed.py's ``--rubber`` table: it times the right kernels, side by side."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from msmtn_mj import Material, Mesh, SpringModel
from msmtn_mj.elastic.hyperelastic import HyperelasticFem

#: The native kernels against their Python references at the bench's state (tests/test_native_rubber.py: 1e-9).
_REF_RTOL = 1e-9


@pytest.fixture(scope="module")
def script():
    """benchmarks/native_speed.py, imported as a module."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "native_speed.py"
    spec = importlib.util.spec_from_file_location("native_speed", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rubber_models_are_the_laws_at_finite_strain(script):
    """Each timed kernel's forces are its reference's at the bench's state (stretch 1.3 x 1.1), and not msmtn's."""
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    x = script.rubber_state(mesh, 6)[3]
    models = script.rubber_models(mesh)
    assert list(models) == ["msmtn", *script.RUBBER_LAWS]
    mat = Material.rubber(script.RUBBER_LAWS["neo-Hookean"], thickness=script.MATERIAL.thickness)
    want = {"msmtn": SpringModel(mesh, mat, "msmtn").forces(x)}
    for name, law in script.RUBBER_LAWS.items():
        assert 3.0 * law.shear_modulus == pytest.approx(script.MATERIAL.young)  # one small-strain stiffness
        want[name] = HyperelasticFem(mesh, Material.rubber(law, script.MATERIAL.thickness)).forces(x)
    for name, (nat, _) in models.items():
        got = nat.forces(x)
        assert np.abs(got - want[name]).max() <= _REF_RTOL * np.abs(want[name]).max(), name
    # at 30 % stretch StVK is far stiffer than the rubber laws (issue 25: 26 % at 10 % uniaxial)
    assert np.abs(want["msmtn"]).max() > 1.2 * np.abs(want["neo-Hookean"]).max()


def test_rubber_table_prints_one_row_per_part_with_ratios(script, capsys):
    """A tiny run: one mesh, forces and tangent rows, every kernel timed, msmtn's ratio 1."""
    (row,) = script.rubber_table((200,), 1, 0.002)
    assert row["triangles"] == 200
    for part in ("forces", "tangent"):
        assert set(row[part]) == {"msmtn", *script.RUBBER_LAWS}
        assert all(np.isfinite(v) and v > 0 for v in row[part].values())
    out = capsys.readouterr().out
    assert "| 200 | forces |" in out and "| 200 | tangent |" in out and out.count("1.00x") == 2
