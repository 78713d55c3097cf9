"""Fixtures shared by the tests."""

import subprocess

import mujoco
import pytest


@pytest.fixture
def no_callback_left():
    """The test starts and ends with no passive callback installed (a module opts in with ``usefixtures``)."""
    mujoco.set_mjcb_passive(None)
    yield
    assert mujoco.get_mjcb_passive() is None
    mujoco.set_mjcb_passive(None)  # the next test starts clean even when this one left one


@pytest.fixture
def cli(monkeypatch, capsys):
    """``msmtn-mj ARGS`` in this process, from folder ``cwd``: a ``CompletedProcess`` (status, stdout, stderr).

    For argument and input errors, which need no fresh process; an exception escaping the command fails the test,
    as a traceback would fail a subprocess run's one-line check.
    """
    from msmtn_mj.app import cli as command

    def run(*args, cwd):
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            code = command.main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        out = capsys.readouterr()
        return subprocess.CompletedProcess(list(args), code, out.out, out.err)

    return run
