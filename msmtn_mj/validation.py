"""Boundary validators shared by every public function: same input, same answer, same error type.

Each public function coerces and checks its arguments once, through these helpers, so that an argument called
the same (``fixed``, ``loads``, ``pressure``, ``mesh``, ``material``, ``model``, ...) is accepted or refused the
same way everywhere, with a message that names the argument, the offending entry and the value.

The rule for the error type:

- **TypeError** when an argument that must be an *object* of a given kind is something else: a
  :class:`~msmtn_mj.mesh.Mesh`, a :class:`~msmtn_mj.material.Material`, a ``mujoco.MjSpec``, an elastic model
  object lacking the methods asked for (``energy``, ``forces``, ``tangent``), a path that is not ``str`` or
  path-like.
- **ValueError** for every *data* argument (a number, an array, an index list, a name) that cannot be used: not a
  real number at all (a string, ``None``, ``True``), the wrong dtype (a float or boolean index array, a
  complex load), the wrong shape, out of range, not finite, an unknown name. A missing object that is needed
  (``None`` where one of two options must be given) is a ValueError too.

Inner kernels assume what these return: ``float64`` C-contiguous arrays, ``int64`` sorted unique indices,
Python ``float``/``int`` scalars.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

#: dtype kinds that are real numbers (bool ``b``, complex ``c``, objects and strings are not).
_REAL_KINDS = "iuf"


def instance_of(name: str, value, cls, what: str | None = None):
    """``value`` if it is an instance of ``cls``, else ``TypeError`` naming ``name`` and the type received.

    Args:
        name: the argument's name.
        value: what was passed.
        cls: the class (or a tuple of classes) required.
        what: how the message names the class (default ``cls.__name__``).
    """
    if not isinstance(value, cls):
        what = what or getattr(cls, "__name__", str(cls))
        raise TypeError(f"{name} must be a {what}, got {type(value).__name__}")
    return value


def is_real_scalar(value) -> bool:
    """Whether ``value`` is one real number (Python or numpy int or float; ``bool`` is not)."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))


def finite_number(name: str, value, *, above: float | None = None, minimum: float | None = None) -> float:
    """One finite real number as a ``float``, optionally ``> above`` or ``>= minimum``.

    Raises:
        ValueError: not a real number (strings, ``None``, bools, arrays included), not finite, or out of bounds.
    """
    if above is not None:
        want = "a finite positive number" if above == 0.0 else f"a finite number > {above:g}"
    elif minimum is not None:
        want = f"a finite number >= {minimum:g}"
    else:
        want = "a finite number"
    if not is_real_scalar(value):
        raise ValueError(f"{name} must be {want}, got {value!r} ({type(value).__name__})")
    out = float(value)
    if not math.isfinite(out) or (above is not None and not out > above) or (minimum is not None and out < minimum):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return out


def positive_number(name: str, value) -> float:
    """One finite number ``> 0`` as a ``float`` (``ValueError`` otherwise)."""
    return finite_number(name, value, above=0.0)


def positive_integer(name: str, value) -> int:
    """One integer ``>= 1`` as an ``int``; a float, even ``2.0``, is refused (``ValueError``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _first_bad(arr: np.ndarray) -> str:
    index = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
    return f"[{', '.join(map(str, index))}] = {arr[index]}"


def finite_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """A real array of exactly ``shape``, finite, as a new ``float64`` C-contiguous array.

    Args:
        name: the argument's name.
        value: anything numpy converts.
        shape: the shape required.

    Raises:
        ValueError: not numbers (a ragged list, strings, bools, complex), the wrong shape, a non-finite entry
            (the message quotes the first, e.g. ``loads[4, 1] = nan``).
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real {shape} array, got {value!r}") from None
    if raw.dtype.kind not in _REAL_KINDS:  # bool, complex, object, strings: not numbers, even where they convert
        raise ValueError(f"{name} must be a real {shape} array, got dtype {raw.dtype}")
    if raw.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {raw.shape}")
    arr = np.array(raw, dtype=np.float64, order="C")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}{_first_bad(arr)} is not finite")
    return arr


def finite_vector(name: str, value, size: int) -> np.ndarray:
    """``(size,) float``: :func:`finite_array` of one dimension."""
    return finite_array(name, value, (size,))


def vertex_indices(name: str, value, n: int) -> np.ndarray:
    """Vertex indices of a mesh of ``n`` vertices, sorted and unique, as ``(k,) int64``.

    ``None`` and empty sequences are no vertices. Only integer arrays are indices: a float array (even
    ``[0.0, 2.0]``) and a boolean mask are refused, so that a mask or a coordinate is never taken for indices.

    Raises:
        ValueError: not integers, not one-dimensional, or an index outside ``[0, n)`` (the message quotes the first,
            e.g. ``fixed[1] = 99``).
    """
    if value is None:
        return np.zeros(0, dtype=np.int64)
    if isinstance(value, str):
        raise ValueError(f"{name} must hold integer vertex indices, got {value!r}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must hold integer vertex indices, got {value!r}") from None
    if arr.ndim > 1:
        raise ValueError(f"{name} must be a 1-D array of integer vertex indices, got shape {arr.shape}")
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind == "b":
        raise ValueError(f"{name} must hold integer vertex indices, not a boolean mask (use np.flatnonzero(mask))")
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integer vertex indices, got dtype {arr.dtype}: {value!r}")
    arr = arr.ravel().astype(np.int64)
    bad = np.flatnonzero((arr < 0) | (arr >= n))
    if bad.size:
        k, v = int(bad[0]), int(arr[bad[0]])
        raise ValueError(f"{name} vertex index {v} out of range for a mesh of {n} vertices ({name}[{k}] = {v})")
    return np.unique(arr)


def model_choice(value, names: Iterable[str], methods: tuple[str, ...], *, what: str = "model"):
    """``(name, None)`` for a model name in ``names``, ``(None, value)`` for a model object.

    Args:
        value: a model name or a model object.
        names: the names accepted here.
        methods: the methods a model object must have (e.g. ``("energy", "forces", "tangent")``).
        what: how the message calls the argument (``"model"``, ``"membrane model"``).

    Raises:
        ValueError: an unknown name.
        TypeError: neither a string nor an object with ``methods``.
    """
    names = tuple(names)
    if isinstance(value, str):
        if value not in names:
            raise ValueError(f"unknown {what} {value!r}; known models: {sorted(names)}")
        return value, None
    missing = [m for m in methods if not callable(getattr(value, m, None))]
    if missing:
        raise TypeError(
            f"{what} must be a name in {sorted(names)} or an object with {', '.join(methods)}; "
            f"{value!r} lacks {missing}"
        )
    return None, value
