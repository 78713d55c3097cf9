"""The layering of docs/architecture.md, enforced: no upward import between layers, no import cycle.

The layers and their order are read from the table under "## Layers" in docs/architecture.md (its second column
names each layer's files: ``x.py`` for a top-level module, ``msmtn_mj/x/`` for a subpackage), so the page and
this test cannot drift apart. Every module's imports are parsed with :mod:`ast`, those inside functions included.
The package's own ``__init__.py`` is the facade above every layer and is not checked.

``python tests/test_layers.py`` prints the import graph between the layers (how many imports each edge has).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "msmtn_mj"
ARCHITECTURE = ROOT / "docs" / "architecture.md"

#: Upward imports allowed, each with its reason; (importing module, imported module).
ALLOWED_UPWARD: set[tuple[str, str]] = set()


def layer_table(text: str) -> list[tuple[str, set[str]]]:
    """``[(layer name, {unit, ...}), ...]`` in order, from the "## Layers" table of ``text``.

    A unit is a top-level module's or subpackage's name under ``msmtn_mj`` (``"loads"``, ``"scene"``).
    """
    section = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    layers = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or cells[0] in {"layer", ""} or set(cells[0]) <= {"-"}:
            continue
        units = set(re.findall(r"`(?:msmtn_mj/)?(\w+)(?:\.py|/)`", cells[1]))
        assert units, f"architecture.md: layer {cells[0]!r} names no file"
        layers.append((cells[0], units))
    return layers


def module_name(path: Path) -> str:
    """``msmtn_mj.a.b`` for ``msmtn_mj/a/b.py`` (``msmtn_mj.a`` for ``msmtn_mj/a/__init__.py``)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    """Every module of the package, by dotted name."""
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(source: str, name: str, is_package: bool, known) -> set[str]:
    """The package modules the module ``name`` imports anywhere in ``source`` (functions included).

    ``from a.b import c`` counts as importing ``a.b.c`` where that is a module in ``known``, else ``a.b``; a
    name not in ``known`` is cut back to its longest known prefix (``import msmtn_mj.x.y`` of an attribute).
    """
    package = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    """``{module: {imported module, ...}}`` over the whole package."""
    known = modules()
    return {
        name: imports(path.read_text(encoding="utf-8"), name, path.name == "__init__.py", known)
        for name, path in known.items()
    }


def unit_of(module: str) -> str:
    """``loads`` for ``msmtn_mj.loads``, ``scene`` for ``msmtn_mj.scene.spec``; ``""`` for the package itself."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def upward_imports(graph: dict[str, set[str]], layers: list[tuple[str, set[str]]]) -> list[str]:
    """``"a -> b (layer x imports layer y)"`` for each import of a later layer by an earlier one."""
    rank = {unit: i for i, (_, units) in enumerate(layers) for unit in units}
    found = []
    for mod, targets in graph.items():
        if unit_of(mod) == "":
            continue  # the facade
        for target in targets:
            if unit_of(target) and rank[unit_of(target)] > rank[unit_of(mod)] and (mod, target) not in ALLOWED_UPWARD:
                found.append(
                    f"{mod} -> {target} ({layers[rank[unit_of(mod)]][0]} imports {layers[rank[unit_of(target)]][0]})"
                )
        # fmt: skip
    return sorted(found)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


LAYERS = layer_table(ARCHITECTURE.read_text(encoding="utf-8"))
GRAPH = import_graph()


def test_every_module_is_in_a_layer():
    """Each top-level module and subpackage is named in architecture.md's table, once."""
    units = {unit_of(m) for m in GRAPH} - {""}
    named = [u for _, us in LAYERS for u in us]
    assert len(named) == len(set(named)), f"architecture.md names a unit in two layers: {named}"
    assert units <= set(named), f"not in architecture.md's layer table: {sorted(units - set(named))}"
    assert set(named) <= units, f"architecture.md's layer table names what is not there: {sorted(set(named) - units)}"


def test_every_module_file_is_named_in_its_layer():
    """Each module file of a subpackage (``__init__.py`` aside) appears, as ``name.py``, in its layer's row."""
    rows = {
        cells[0].strip(): line
        for line in ARCHITECTURE.read_text(encoding="utf-8").split("## Layers", 1)[1].split("\n## ", 1)[0].splitlines()
        if (cells := line.strip().strip("|").split("|")) and len(cells) >= 3
    }  # fmt: skip
    missing = []
    for layer, units in LAYERS:
        for unit in units:
            folder = PACKAGE / unit
            if folder.is_dir():
                files = [p for p in sorted(folder.rglob("*.py")) if p.name != "__init__.py"]
                missing += [f"{unit}/{p.name}" for p in files if f"`{p.name}`" not in rows[layer]]
    assert not missing, f"architecture.md's layer table omits: {missing}"


def test_no_upward_import():
    """No module imports from a layer listed after its own (function-level imports included)."""
    assert not upward_imports(GRAPH, LAYERS), "\n".join(upward_imports(GRAPH, LAYERS))


def test_no_import_cycle():
    """No modules import each other in a cycle, directly or through others (function-level imports included)."""
    assert not cycles(GRAPH), cycles(GRAPH)


def test_allowed_exceptions_still_exist():
    """Each allowed upward import is still made (a fixed one must leave the allow-list)."""
    stale = sorted(pair for pair in ALLOWED_UPWARD if pair[1] not in GRAPH.get(pair[0], ()))
    assert not stale, f"remove from ALLOWED_UPWARD: {stale}"


def test_the_checks_catch_what_they_are_for():
    """On a made-up package: an import inside a function counts, an upward one is reported, a cycle is found."""
    known = {"msmtn_mj.mesh.a", "msmtn_mj.scene.b", "msmtn_mj.scene", "msmtn_mj.mesh"}
    source = "import numpy\n\ndef f():\n    from msmtn_mj.scene import b\n"
    assert imports(source, "msmtn_mj.mesh.a", False, known) == {"msmtn_mj.scene.b"}
    assert imports("from . import a\n", "msmtn_mj.mesh", True, known) == {"msmtn_mj.mesh.a"}
    layers = [("mesh", {"mesh"}), ("scene", {"scene"})]
    graph = {"msmtn_mj.mesh.a": {"msmtn_mj.scene.b"}, "msmtn_mj.scene.b": {"msmtn_mj.mesh.a"}}
    assert upward_imports(graph, layers) == ["msmtn_mj.mesh.a -> msmtn_mj.scene.b (mesh imports scene)"]
    assert cycles(graph) == [["msmtn_mj.mesh.a", "msmtn_mj.scene.b"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


@pytest.mark.parametrize("text", ["## Layers\n\n| layer | folder |\n|---|---|\n| x | none | what |\n"])
def test_a_layer_without_files_is_refused(text):
    """A table row that names no file is an error, not an empty layer."""
    with pytest.raises(AssertionError, match="names no file"):
        layer_table(text)


def layer_graph() -> dict[tuple[str, str], int]:
    """``{(layer, imported layer): number of module imports}`` between different layers."""
    layer = {unit: name for name, units in LAYERS for unit in units}
    edges: dict[tuple[str, str], int] = {}
    for mod, targets in GRAPH.items():
        for target in targets:
            a, b = layer.get(unit_of(mod), "msmtn_mj (facade)"), layer.get(unit_of(target), "msmtn_mj (facade)")
            if a != b:
                edges[a, b] = edges.get((a, b), 0) + 1
    return edges


def describe() -> str:
    """The layers, lowest first, each layer's imports of the others (counted by module), exceptions and cycles."""
    order = [name for name, _ in LAYERS]
    lines = ["layers, lowest first: " + " < ".join(order)]
    edges = layer_graph()
    for name in ["msmtn_mj (facade)", *reversed(order)]:
        targets = sorted((b for a, b in edges if a == name), key=lambda b: order.index(b) if b in order else -1)
        if targets:
            lines.append(f"{name:28s} -> " + ", ".join(f"{b} ({edges[name, b]})" for b in targets))
    lines.append(f"upward: {upward_imports(GRAPH, LAYERS) or 'none'}; allowed: {sorted(ALLOWED_UPWARD)}")
    lines.append(f"cycles: {cycles(GRAPH) or 'none'}")
    return "\n".join(lines)


def sizes(root: Path = PACKAGE) -> dict:
    """Modules, code and docstring lines, and the largest module (physical lines) of the package under ``root``.

    Code lines: non-blank lines outside docstrings that are not only a comment; docstring lines: the lines of
    every module, class and function docstring.
    """
    modules, code, docs, largest = 0, 0, 0, ("", 0)
    for path in sorted(root.rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()
        in_doc = set()
        for node in ast.walk(ast.parse(text)):
            body = getattr(node, "body", None)
            if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
                value = body[0].value
                if isinstance(value, ast.Constant) and isinstance(value.value, str):
                    in_doc.update(range(body[0].lineno, body[0].end_lineno + 1))
        modules += 1
        docs += len(in_doc)
        code += sum(1 for i, line in enumerate(lines, 1) if i not in in_doc and line.strip()
                    and not line.strip().startswith("#"))  # fmt: skip
        if len(lines) > largest[1]:
            largest = (str(path.relative_to(root)), len(lines))
    return {"modules": modules, "code": code, "docstrings": docs, "largest": largest}


def test_sizes_count_this_file_s_own_package():
    """The counts are positive and the largest module is one of the package's files, under the 600-line bound."""
    out = sizes()
    assert out["modules"] > 50 and out["code"] > out["docstrings"] > 0
    assert (PACKAGE / out["largest"][0]).is_file() and out["largest"][1] <= 600


def test_describe_names_every_layer():
    """The printed graph lists every layer in order."""
    text = describe()
    assert all(name in text for name, _ in LAYERS) and "cycles: none" in text


if __name__ == "__main__":
    import sys

    sys.stdout.write(describe() + "\n")
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else PACKAGE
    size = sizes(root)
    sys.stdout.write(f"{size['modules']} modules, {size['code']:,} code lines, {size['docstrings']:,} docstring lines, "
                     f"largest {size['largest'][0]} ({size['largest'][1]:,} lines)\n")  # fmt: skip
