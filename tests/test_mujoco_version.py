"""Tests for mujoco_version.py: the tested MuJoCo versions, checked at import."""

import importlib
import re
import sys
from pathlib import Path

import mujoco
import pytest

from msmtn_mj import mujoco_version
from msmtn_mj.mujoco_version import SKIP_VARIABLE, check_mujoco_version, supported_range

ROOT = Path(__file__).resolve().parents[1]


def test_installed_mujoco_is_supported():
    """The MuJoCo the suite runs on passes the check."""
    check_mujoco_version(mujoco.__version__)


@pytest.mark.parametrize("version", ["4.0.1", "4.1.0", "4.1.7", "4.1.0rc1", "4.2.0", "4.2.3"])
def test_versions_inside_the_range_pass(version):
    """Every release from 4.0.1 up to, not including, 4.3 passes."""
    check_mujoco_version(version)


@pytest.mark.parametrize("version", ["3.17.0", "4.0.0", "4.3.0", "5.0"])
def test_versions_outside_the_range_are_refused_by_name(version):
    """A version outside the range: ImportError naming the installed version, the range and the way out."""
    with pytest.raises(ImportError) as info:
        check_mujoco_version(version)
    message = str(info.value)
    assert f"mujoco {version} is installed" in message
    assert ">=4.0.1,<4.3" in message and SKIP_VARIABLE in message


def test_not_a_version_is_a_value_error():
    """A string with no leading number is refused as a version."""
    with pytest.raises(ValueError, match="version"):
        check_mujoco_version("latest")


def test_import_of_msmtn_mj_refuses_an_untested_mujoco(monkeypatch):
    """``import msmtn_mj`` under an untested ``mujoco.__version__`` raises that ImportError; the variable skips it."""
    monkeypatch.setattr(mujoco, "__version__", "4.3.0")
    monkeypatch.delenv(SKIP_VARIABLE, raising=False)
    saved = sys.modules.pop("msmtn_mj")
    try:
        with pytest.raises(ImportError, match=re.escape("mujoco 4.3.0 is installed")):
            importlib.import_module("msmtn_mj")
        monkeypatch.setenv(SKIP_VARIABLE, "1")
        assert importlib.import_module("msmtn_mj").Mesh is not None
    finally:
        sys.modules["msmtn_mj"] = saved


def test_pyproject_states_the_same_range():
    """pyproject.toml's mujoco requirement is the range the import checks."""
    text = (ROOT / "pyproject.toml").read_text()
    assert f'"mujoco{supported_range()}"' in text
    assert mujoco_version.SUPPORTED[0] < mujoco_version.SUPPORTED[1]
