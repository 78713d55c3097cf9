"""Tests for README.md and docs/: every code block runs (or parses), every name it mentions exists, links resolve.

- every ```python block of README.md and docs/*.md is executed, headless, in a fresh namespace;
- every ```bash line that calls ``msmtn-mj`` parses with the command line's own parser, and every
  ``msmtn-mj WORD`` in the prose names an existing subcommand;
- every ``mm.NAME`` / ``msmtn_mj.NAME[.ATTR...]`` mentioned resolves (attribute or submodule);
- every relative link names a file of this repository.
"""

import argparse
import importlib
import re
import shlex
from pathlib import Path

import mujoco
import numpy as np
import pytest

import msmtn_mj
from msmtn_mj.app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PAGES = [*DOCS, ROOT / "CHANGELOG.md", ROOT / "models" / "README.md"]
#: ``[text](target)`` and ``![alt](target)`` links, targets without a scheme.
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
#: A fenced block: its language and its text.
_BLOCK = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```", re.S | re.M)
#: ``mm.X`` or ``msmtn_mj.X.Y``: a dotted name after the package or its usual alias (not inside a longer word).
_NAME = re.compile(r"(?<![\w./-])(mm|msmtn_mj)((?:\.[A-Za-z_]\w*)+)")
#: MSMTN against the StVK FEM on the example's mesh: within 0.1 % (docs/accuracy.md); 1 % leaves room.
_FEM_RTOL = 1e-2
#: The README example's sag after 2 s under gravity against the static FEM sag under the same weight: the
#: damped run is at rest to well under 1 % by then; 2 % leaves room for the remaining decay.
_SAG_RTOL = 2e-2


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT))


def blocks(language: str) -> list[tuple[Path, int, str]]:
    """``(page, index, text)`` of every fenced block in ``language`` on the README and docs/ pages."""
    found = []
    for page in DOCS:
        for i, (lang, text) in enumerate(m.groups() for m in _BLOCK.finditer(page.read_text(encoding="utf-8"))):
            if lang == language:
                found.append((page, i, text))
    return found


def _readme_example() -> str:
    return re.search(r"## Example\n\n```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)


def test_blocks_are_found():
    """The extraction sees the blocks it is meant to run (a renamed fence would silently test nothing)."""
    pages = {_rel(p) for p, _, _ in blocks("python")}
    assert {"README.md", "docs/model.md", "docs/guide.md", "docs/wrinkling.md"} <= pages
    assert blocks("bash")


@pytest.mark.parametrize(
    "page, index, text",
    [b for b in blocks("python") if b[2] != _readme_example()],
    ids=lambda v: _rel(v) if isinstance(v, Path) else (str(v) if isinstance(v, int) else ""),
)
def test_python_block_runs(page, index, text, recwarn):
    """A Python block of the docs runs as printed, headless, and leaves no passive callback installed."""
    if "import mujoco_warp" in text:
        pytest.importorskip("mujoco_warp", reason="the [warp] extra's block (.ci/run runs it in its warp stage)")
    mujoco.set_mjcb_passive(None)
    try:
        exec(compile(text, f"{_rel(page)} block {index}", "exec"), {"__name__": "__doc_block__"})  # noqa: S102
        assert mujoco.get_mjcb_passive() is None
    finally:
        mujoco.set_mjcb_passive(None)


def test_readme_example_runs(recwarn):
    """The README's example runs as printed: the static deflection and the settled sag against the StVK FEM.

    Seconds once numba's disk cache holds the native callback; its first compile (about a minute) is shared with
    every native test.
    """
    mujoco.set_mjcb_passive(None)
    block = _readme_example()
    assert len(block.splitlines()) <= 25  # a short example
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)  # noqa: S102
    assert mujoco.get_mjcb_passive() is None  # the with block restored the callback
    mm, mesh, mat, loads, model = scope["mm"], scope["mesh"], scope["mat"], scope["loads"], scope["model"]
    fixed = mesh.boundary_vertices()
    fem = mm.solve_static(mesh, mat, fixed=fixed, loads=loads, model="fem")
    assert fem[60, 2] < 0 and abs(scope["u"][60, 2] - fem[60, 2]) < _FEM_RTOL * abs(fem[60, 2])
    # the same membrane under its own weight, lumped masses rho t A / 3 per vertex, solved by the FEM
    share = np.repeat(mat.density * mat.thickness * np.abs(mesh.areas()) / 3.0, 3)
    masses = np.bincount(mesh.triangles.ravel(), weights=share, minlength=mesh.n_vertices)
    weight = np.outer(masses, model.opt.gravity)
    static = mm.solve_static(mesh, mat, fixed=fixed, loads=weight, model="fem")
    assert static[60, 2] < 0 and abs(scope["sag"] - static[60, 2]) < _SAG_RTOL * abs(static[60, 2])


def _resolve(dotted: str):
    """The object ``msmtn_mj.<dotted>`` names: attributes first, then submodules."""
    obj, path = msmtn_mj, "msmtn_mj"
    for part in dotted.split("."):
        path = f"{path}.{part}"
        try:
            obj = getattr(obj, part)
        except AttributeError:
            obj = importlib.import_module(path)  # ModuleNotFoundError when it is neither
    return obj


def mentioned_names() -> list[tuple[str, str]]:
    """``(page, dotted)`` for every ``mm.X`` / ``msmtn_mj.X`` on the README and docs/ pages."""
    found = set()
    for page in DOCS:
        for alias, dotted in _NAME.findall(page.read_text(encoding="utf-8")):
            dotted = dotted.strip(".")
            if alias == "mm" and dotted.split(".")[0] in {"py", "json", "md"}:
                continue  # a file name such as `mm.py`, not the alias
            found.add((_rel(page), dotted))
    return sorted(found)


def test_names_are_found():
    """The name scan sees names (a broken pattern would pass the next test vacuously)."""
    names = {d for _, d in mentioned_names()}
    assert {"Mesh.grid", "solve_static", "install", "Simulation"} <= names


@pytest.mark.parametrize("page, dotted", mentioned_names())
def test_mentioned_name_exists(page, dotted):
    """``mm.X`` and ``msmtn_mj.X.Y`` on a page name something the package has."""
    if dotted.split(".")[0] == "warp":  # the [warp] extra's subpackage (.ci/run checks it in its warp stage)
        pytest.importorskip("mujoco_warp", reason="the [warp] extra is not installed")
    try:
        _resolve(dotted)
    except (AttributeError, ImportError) as exc:
        pytest.fail(f"{page}: msmtn_mj.{dotted} does not exist ({exc})")


def _subcommands(parser: argparse.ArgumentParser) -> set[str]:
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_bash_commands_parse():
    """Each ``msmtn-mj`` line of a bash block parses with the command line's parser (subcommand and options)."""
    parser = build_parser()
    lines = [
        (page, line)
        for page, _, text in blocks("bash")
        for line in text.splitlines()
        if line.strip().startswith("msmtn-mj ") or " && msmtn-mj " in line
    ]
    assert lines
    for page, line in lines:
        command = shlex.split(line.split("&& ")[-1], comments=True)
        assert command[0] == "msmtn-mj"
        try:
            parser.parse_args(command[1:])
        except SystemExit:
            pytest.fail(f"{_rel(page)}: {line.strip()!r} does not parse")


def test_commands_in_prose_exist():
    """Every ``msmtn-mj WORD`` in a page's prose or tables names an existing subcommand."""
    known = _subcommands(build_parser())
    for page in [*DOCS, ROOT / "models" / "README.md"]:
        for word in re.findall(r"msmtn-mj ([a-z][\w-]*)", page.read_text(encoding="utf-8")):
            assert word in known, f"{_rel(page)}: msmtn-mj {word} is no subcommand ({sorted(known)})"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_links_resolve_inside_the_repository(page):
    """Every relative link of a page names a file of this repository; nothing points outside it."""
    text = page.read_text()
    assert "../shared" not in text
    for target in _LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):  # a web address or an anchor on this page
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.exists(), f"{page.name}: link {target!r} names no file"
        assert ROOT in path.parents, f"{page.name}: link {target!r} leaves the repository"


def test_readme_is_short():
    """The README is at most 100 lines; the rest lives in docs/."""
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 100


#: A repository path named in prose: a test, benchmark, example, module or scene file.
_PATH = re.compile(r"(?<![\w/.-])((?:tests|benchmarks|examples|msmtn_mj|models|\.ci)/[\w/.-]*\w)(?![\w*/.-])")


def test_named_files_exist():
    """Every ``tests/...``, ``benchmarks/...``, ``examples/...``, ``msmtn_mj/...`` path on a page exists."""
    missing = []
    for page in DOCS:
        for path in _PATH.findall(page.read_text(encoding="utf-8")):
            if "NAME" not in path and "<" not in path and not (ROOT / path).exists():
                missing.append(f"{_rel(page)}: {path}")
    assert not missing, missing


def test_benchmark_options_exist():
    """Each ``python benchmarks/X.py --option`` on a page names an option that script declares."""
    found = []
    for page in DOCS:
        for script, options in re.findall(r"python (benchmarks/\w+\.py)((?: --[\w-]+)*)", page.read_text()):
            source = (ROOT / script).read_text(encoding="utf-8")
            found += [f"{_rel(page)}: {script} {o}" for o in options.split() if f'"{o}"' not in source]
    assert not found, found


def test_mjcf_page_documents_every_declaration_key():
    """Each key a ``msmtn:NAME`` declaration accepts is in docs/mjcf.md's key table (``contact_KEY`` once)."""
    from msmtn_mj.scene.declaration import CONTACT_KEYS, DECLARATION_KEYS

    table = (ROOT / "docs" / "mjcf.md").read_text(encoding="utf-8")
    rows = [line.split("|")[1] for line in table.splitlines() if line.startswith("| `")]
    documented = set(re.findall(r"`(\w+)`", " ".join(rows)))
    missing = [k for k in DECLARATION_KEYS if not k.startswith("contact_") and k not in documented]
    assert not missing, f"docs/mjcf.md's table omits {missing}"
    assert "contact_KEY" in documented and all(f"`{k}`" in table for k in CONTACT_KEYS)
