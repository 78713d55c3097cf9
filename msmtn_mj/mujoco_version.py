"""The MuJoCo versions this package is tested on, checked when ``msmtn_mj`` is imported.

The native callback reads ``mjData``/``mjModel`` fields at offsets taken from the installed headers, and the
Python callback relies on MuJoCo behaviour measured on particular releases (``docs/MUJOCO_NOTES.md``), so a
MuJoCo outside the tested range is refused at import with a message naming both versions instead of failing
later in a less obvious way. Setting ``MSMTN_MJ_ANY_MUJOCO=1`` skips the check (to try a new release).

Keep :data:`SUPPORTED` equal to the ``mujoco`` requirement in ``pyproject.toml`` (a test ties them).
"""

from __future__ import annotations

import os
import re

#: Lowest tested MuJoCo release (inclusive) and the first untested one above (exclusive).
SUPPORTED = ((4, 0, 1), (4, 3))
#: The environment variable that skips the check.
SKIP_VARIABLE = "MSMTN_MJ_ANY_MUJOCO"


def _parse(version: str) -> tuple[int, ...]:
    """``"4.1.0"`` -> ``(4, 1, 0)``; a suffix such as ``rc1`` or ``.dev0`` after the numbers is ignored."""
    match = re.match(r"\d+(\.\d+)*", version.strip())
    if match is None:
        raise ValueError(f"version: cannot read a MuJoCo version from {version!r}")
    return tuple(int(part) for part in match.group(0).split("."))


def _dotted(version: tuple[int, ...]) -> str:
    return ".".join(map(str, version))


def supported_range() -> str:
    """The supported versions in pip's notation, e.g. ``">=4.0.1,<4.3"``."""
    low, high = SUPPORTED
    return f">={_dotted(low)},<{_dotted(high)}"


def check_mujoco_version(version: str | None = None) -> None:
    """Raise unless ``version`` (default the installed ``mujoco.__version__``) is in :data:`SUPPORTED`.

    Args:
        version: a MuJoCo version string; ``None`` reads the installed one.

    Raises:
        ImportError: the version is outside the tested range (the message names it, the range and the way out).
        ValueError: ``version`` is not a version string.
    """
    if version is None:
        if os.environ.get(SKIP_VARIABLE, "") not in ("", "0"):
            return
        import mujoco

        version = mujoco.__version__
    parsed = _parse(version)
    low, high = SUPPORTED
    if low <= parsed < high:
        return
    raise ImportError(
        f"msmtn_mj is tested with mujoco{supported_range()}, but mujoco {version} is installed; install a "
        f'tested one (pip install "mujoco{supported_range()}") or set {SKIP_VARIABLE}=1 to try this one anyway'
    )
