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


#: No module is longer than this: split it by concept instead (issue 22, item 4).
_MODULE_LINES = 600
#: Modules over this get a warning: the house aims under 300 lines and splits well before the hard limit.
_MODULE_LINES_SOFT = 400


def _module_lengths() -> dict[str, int]:
    """``{path under msmtn_mj/: line count}`` of every module of the package."""
    from pathlib import Path

    root = Path(msmtn_mj.__file__).parent
    paths = sorted(root.rglob("*.py"))
    return {p.relative_to(root).as_posix(): p.read_text(encoding="utf-8").count("\n") for p in paths}


def test_no_module_is_over_the_line_limit():
    """Every module has at most _MODULE_LINES lines (no exception list, no paragraph that excuses it)."""
    import warnings

    lengths = _module_lengths()
    assert len(lengths) > 10  # the package was found
    long = {name: n for name, n in lengths.items() if n > _MODULE_LINES}
    assert not long, f"modules over {_MODULE_LINES} lines (split them): {long}"
    soft = {name: n for name, n in lengths.items() if n > _MODULE_LINES_SOFT}
    if soft:
        warnings.warn(f"modules over {_MODULE_LINES_SOFT} lines (split before {_MODULE_LINES}): {soft}", stacklevel=1)


def test_import_leaves_out_the_app_and_numba():
    """``import msmtn_mj`` loads neither :mod:`msmtn_mj.app` (command line), :mod:`msmtn_mj.bench` nor numba."""
    import subprocess
    import sys
    from pathlib import Path

    left_out = "('msmtn_mj.app', 'msmtn_mj.bench', 'numba')"
    code = f"import msmtn_mj, sys; print(sorted(m for m in sys.modules if m.startswith({left_out})))"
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
