"""Tests for README.md and docs/: the example runs, every relative link resolves inside the repository."""

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "models" / "README.md", *(ROOT / "docs").glob("*.md")]
#: ``[text](target)`` and ``![alt](target)`` links, targets without a scheme.
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
#: MSMTN against the StVK FEM on the example's mesh: within 0.1 % (docs/accuracy.md); 1 % leaves room.
_FEM_RTOL = 1e-2


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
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


def test_readme_example_runs(recwarn):
    """The README's Python example runs as printed: the static centre deflection and one step's stresses."""
    mujoco.set_mjcb_passive(None)
    block = re.search(r"## Example\n\n```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    assert len(block.splitlines()) <= 25  # a short example
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)  # noqa: S102
    mm, mesh, mat, loads = scope["mm"], scope["mesh"], scope["mat"], scope["loads"]
    fem = mm.solve_static(mesh, mat, fixed=mesh.boundary_vertices(), loads=loads, model="fem")
    assert fem[60, 2] < 0 and abs(scope["u"][60, 2] - fem[60, 2]) < _FEM_RTOL * abs(fem[60, 2])
    assert scope["stress"].shape == (scope["mesh"].n_triangles, 3) and np.all(np.isfinite(scope["stress"]))
    assert mujoco.get_mjcb_passive() is None  # the with block restored the callback
