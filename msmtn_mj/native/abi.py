"""What the native callback needs from the MuJoCo and C runtime it runs in, found at run time.

The byte offsets of the ``mjData`` pointers and of ``d.time`` (:func:`mjdata_offsets`) and of
``m.opt.timestep`` (:func:`mjmodel_timestep_offset`), found by matching known addresses and probe values
against the words of the structs of two small models and keeping only offsets that agree, because they move
between MuJoCo versions; the addresses of MuJoCo C functions (:func:`mujoco_function`) and of the C runtime's
``calloc``/``free`` for the per-``mjData`` blocks.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
import sys

import mujoco
import numpy as np

#: The mjData arrays the callback reads or writes (their pointers' offsets, see :func:`mjdata_offsets`).
_POINTER_FIELDS = ("qpos", "qvel", "qfrc_passive", "xpos", "xmat")
#: The field declared right after each that shares its address with another pointer: ``qpos`` with the
#: buffer's, ``xpos`` with empty arrays before it (``plugin``, ...). Its offset is 8 bytes before the next's.
_NEXT_FIELD = {"qpos": "qvel", "xpos": "xquat", "xmat": "xipos"}


def _struct_words(d: mujoco.MjData, wanted) -> np.ndarray:
    """Words of ``*d`` from its start up to the last one equal to a value in ``wanted`` (read in pages)."""
    wanted = set(int(w) for w in wanted)
    pages, found, page = [], set(), 4096
    while found != wanted:
        if len(pages) * page > 16 * 2**20:
            raise RuntimeError(f"mjData fields not found in the first 16 MiB of the struct: {wanted - found}")
        words = np.frombuffer(ctypes.string_at(d._address + len(pages) * page, page), dtype=np.int64)
        pages.append(words)
        found |= wanted & set(words.tolist())
    return np.concatenate(pages)


def _offsets_of(d: mujoco.MjData) -> dict[str, set[int]]:
    probe = np.float64(0.1234567890123456789 + d.model.nq).view(np.int64)  # stored at d.time
    d.time = float(probe.view(np.float64))
    addr = {f: getattr(d, f).ctypes.data for f in set(_POINTER_FIELDS) | set(_NEXT_FIELD.values())}
    words = _struct_words(d, list(addr.values()) + [int(probe)])
    hits = {f: set((8 * np.flatnonzero(words == a)).tolist()) for f, a in addr.items()}
    for f, following in _NEXT_FIELD.items():
        hits[f] = {o for o in hits[f] if o + 8 in hits[following]}
    hits["time"] = set((8 * np.flatnonzero(words == probe)).tolist())
    d.time = 0.0
    return hits


def _probe_models() -> list[mujoco.MjModel]:
    """Two small models of different sizes: their buffers differ, the struct layouts do not."""
    out = []
    for nq in (2, 5):
        joints = "".join(f'<joint type="slide" axis="{1 + j} 0 0"/>' for j in range(nq))
        xml = f'<mujoco><worldbody><body>{joints}<geom size=".1"/></body></worldbody></mujoco>'
        out.append(mujoco.MjModel.from_xml_string(xml))
    return out


@functools.lru_cache(maxsize=1)
def mjmodel_timestep_offset() -> int:
    """Byte offset of ``opt.timestep`` in ``mjModel``, found at run time by a probe value on two models.

    Raises:
        RuntimeError: when it is not found at one unambiguous offset.
    """
    hits = []
    for m in _probe_models():
        m.opt.timestep = 0.0123456789012345 + m.nq
        words = np.frombuffer(ctypes.string_at(m._address, 4096), dtype=np.float64)
        hits.append(set((8 * np.flatnonzero(words == m.opt.timestep)).tolist()))
    common = hits[0] & hits[1]
    if len(common) != 1:
        raise RuntimeError(f"mjModel.opt.timestep: no unique offset (candidates {sorted(common)}); unknown layout")
    return common.pop()


@functools.lru_cache(maxsize=1)
def mjdata_offsets() -> dict[str, int]:
    """Byte offsets of the pointers :data:`_POINTER_FIELDS` and of ``time`` in ``mjData``, found at run time.

    Raises:
        RuntimeError: when a field is not found at one unambiguous offset.
    """
    hits = [_offsets_of(mujoco.MjData(m)) for m in _probe_models()]
    out = {}
    for f in _POINTER_FIELDS + ("time",):
        common = hits[0][f] & hits[1][f]
        if len(common) != 1:
            raise RuntimeError(f"mjData.{f}: no unique offset (candidates {sorted(common)}); unknown mjData layout")
        out[f] = common.pop()
    return out


@functools.lru_cache(maxsize=None)
def mujoco_function(name: str) -> int:
    """Address of the MuJoCo C function ``name``, from the library the ``mujoco`` package loaded.

    Raises:
        RuntimeError: when the library is not found next to the package.
    """
    folder = os.path.dirname(mujoco.__file__)
    paths = sorted(
        glob.glob(os.path.join(folder, "libmujoco.so*")) + glob.glob(os.path.join(folder, "libmujoco*.dylib"))
        + glob.glob(os.path.join(folder, "mujoco.dll"))
    )  # fmt: skip
    if not paths:
        raise RuntimeError(f"the MuJoCo library is not in {folder}: cannot call {name} natively")
    return ctypes.cast(getattr(ctypes.CDLL(paths[0]), name), ctypes.c_void_p).value


def _libc_calloc() -> int:
    """Address of the C runtime's ``calloc``; and the library for ``free``."""
    return ctypes.cast(_libc().calloc, ctypes.c_void_p).value


@functools.lru_cache(maxsize=1)
def _libc():
    if sys.platform == "win32":
        lib = ctypes.cdll.msvcrt
    else:
        lib = ctypes.CDLL(None)
    lib.calloc.restype = ctypes.c_void_p
    lib.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
    lib.free.argtypes = [ctypes.c_void_p]
    return lib


def free_blocks(addresses) -> None:
    """``free`` the slot blocks the callback allocated."""
    for a in addresses:
        if a:
            _libc().free(ctypes.c_void_p(int(a)))
