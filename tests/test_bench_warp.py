"""Tests for bench_warp.py: ``msmtn-mj bench --backend warp`` on Warp's CPU device."""

import json

import pytest

pytest.importorskip("mujoco_warp")

from msmtn_mj.app.cli import main  # noqa: E402
from msmtn_mj.bench import warp as bench_warp  # noqa: E402


def test_bench_warp_writes_one_row_per_batch_beside_mujoco_c(tmp_path, capsys):
    """Two batch sizes: a MuJoCo C row, then per batch a MuJoCo Warp row (inside the explicit limit) and a flex row."""
    argv = ["bench", "--backend", "warp", "--nworld", "1,2", "--device", "cpu", "--out", str(tmp_path)]
    assert main(argv) == 0
    records = json.loads((tmp_path / "bench_warp.json").read_text())
    assert [(r["backend"], r["nworld"]) for r in records] == [
        ("mujoco-c+numba", 1), ("mujoco-warp", 1), ("mujoco-warp-flex", 1), ("mujoco-warp", 2), ("mujoco-warp-flex", 2),
    ]  # fmt: skip
    for r in records:
        assert r["finite"] and r["steps_per_s"] > 0
        assert r["world_steps_per_s"] == pytest.approx(r["nworld"] * r["steps_per_s"])
        assert r["cost_per_simulated_s"] == pytest.approx(r["nworld"] / (r["world_steps_per_s"] * r["timestep"]))
        if r["backend"] == "mujoco-warp-flex":
            assert r["timestep"] == bench_warp.FLEX_TIMESTEP
        else:
            assert 0 < r["timestep"] < r["stable_dt"]  # the explicit membrane runs inside its limit
    assert "explicit stable limit" in capsys.readouterr().out


def test_bench_warp_refuses_a_bad_batch_size(tmp_path, capsys):
    """A zero batch size is refused in one line naming --nworld."""
    assert main(["bench", "--backend", "warp", "--nworld", "0", "--out", str(tmp_path)]) == 2
    assert "--nworld" in capsys.readouterr().err


def test_gpu_script_is_a_no_op_without_cuda(capsys):
    """benchmarks/warp_gpu.py exits 0 with one line where Warp sees no CUDA device (as on the test machines)."""
    import importlib.util
    from pathlib import Path

    import warp as wp

    wp.init()
    if wp.get_cuda_device_count() > 0:
        pytest.skip("a CUDA device is present: the script would run the GPU bench")
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "warp_gpu.py"
    spec = importlib.util.spec_from_file_location("warp_gpu", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main([]) == 0
    assert "no CUDA device" in capsys.readouterr().err
