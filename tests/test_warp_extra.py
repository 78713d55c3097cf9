"""msmtn_mj.warp without its extra: ``import msmtn_mj`` never needs it, importing the subpackage names it."""

import importlib.util
import subprocess
import sys

import pytest


def test_import_msmtn_mj_leaves_out_warp():
    """``import msmtn_mj`` imports neither Warp nor MuJoCo Warp nor msmtn_mj.warp."""
    code = "import sys, msmtn_mj; print(sorted({'warp', 'mujoco_warp', 'msmtn_mj.warp'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.skipif(importlib.util.find_spec("mujoco_warp") is not None, reason="the [warp] extra is installed")
def test_without_the_extra_the_import_names_it():
    """Without mujoco_warp, ``import msmtn_mj.warp`` raises ImportError naming the [warp] extra."""
    with pytest.raises(ImportError, match=r"\[warp\] extra"):
        import msmtn_mj.warp  # noqa: F401
