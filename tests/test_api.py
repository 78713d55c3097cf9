"""Tests for the public API in __init__.py."""

import msmtn_mj


def test_every_public_name_imports():
    """Every name in ``__all__`` exists and the list has no duplicates."""
    assert len(set(msmtn_mj.__all__)) == len(msmtn_mj.__all__)
    for name in msmtn_mj.__all__:
        assert getattr(msmtn_mj, name) is not None


def test_all_spring_models_are_registered_for_the_static_solver():
    """``solve_static`` knows every spring model and both FEM models by name."""
    assert set(msmtn_mj.SPRING_MODELS) | {"fem", "fem-linear"} <= set(msmtn_mj.MODELS)


#: A module longer than this states why it is one module (``Why one module`` in its docstring) or is split.
_MODULE_LINES = 400
#: Modules over the limit whose reason their owners have yet to write (remove a name once it has one).
_REASON_PENDING: set[str] = set()


def test_long_modules_state_why_they_are_one():
    """Every module over _MODULE_LINES lines says why it is one module; the pending list holds only such modules."""
    import ast
    from pathlib import Path

    root = Path(msmtn_mj.__file__).parent
    long = {}
    for path in sorted(root.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if text.count("\n") > _MODULE_LINES:
            long[path.relative_to(root).as_posix()] = "Why one module" in (ast.get_docstring(ast.parse(text)) or "")
    missing = sorted(name for name, stated in long.items() if not stated and name not in _REASON_PENDING)
    assert not missing, f"modules over {_MODULE_LINES} lines without a 'Why one module' paragraph: {missing}"
    stale = sorted(_REASON_PENDING - {name for name, stated in long.items() if not stated})
    assert not stale, f"remove from _REASON_PENDING (short now, or stating a reason): {stale}"


def test_import_leaves_out_the_app_and_numba():
    """``import msmtn_mj`` loads neither :mod:`msmtn_mj.app` (command line, benches) nor numba, in a fresh process."""
    import subprocess
    import sys
    from pathlib import Path

    code = "import msmtn_mj, sys; print(sorted(m for m in sys.modules if m.startswith(('msmtn_mj.app', 'numba'))))"
    root = Path(msmtn_mj.__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    assert callable(msmtn_mj.run_scene) and callable(msmtn_mj.install_native)  # on first use


def test_examples_use_only_the_public_api():
    """Each script in examples/ imports the package as ``import msmtn_mj as mm`` and nothing below it."""
    import ast
    from pathlib import Path

    examples = sorted((Path(msmtn_mj.__file__).resolve().parents[1] / "examples").glob("*.py"))
    assert examples
    for path in examples:
        found = []
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found += [(a.name, a.asname) for a in node.names if a.name.split(".")[0] == "msmtn_mj"]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "msmtn_mj":
                found.append((f"from {node.module}", None))
        assert found in ([("msmtn_mj", "mm")], []), f"{path.name}: {found}"  # [] : only a sibling example's helpers
