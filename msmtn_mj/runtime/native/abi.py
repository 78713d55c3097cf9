"""What the native callback needs from the MuJoCo and C runtime it runs in.

**Struct offsets.** The byte offsets of the ``mjData`` pointers and of ``d.time`` (:func:`mjdata_offsets`) and
of ``m.opt.timestep`` (:func:`mjmodel_timestep_offset`) move between MuJoCo versions, so none is written down
here. They come from the struct declarations that the ``mujoco`` package ships with the library it loads
(``mujoco.introspect.structs``, generated from ``mujoco/include/mujoco/mjdata.h`` and ``mjmodel.h``): each
declaration is rebuilt as a :class:`ctypes.Structure`, so the platform's C alignment rules place the fields, as
the C compiler did. These offsets are then checked on two small probe models against what the library really
holds (the address of ``d.qpos.ctypes.data`` and friends, a probe value in ``d.time`` and
``m.opt.timestep``). Only where the declarations are missing or fail that check are the offsets found by
the old way, a scan of the structs' words for those addresses and values, kept where both probes agree on one
offset (:func:`offsets_source` says which way was used). The probe models are well conditioned (one slide
joint per body, each body with mass): MuJoCo prints no warning for them and writes no ``MUJOCO_LOG.TXT``.

**Functions.** The addresses of MuJoCo C functions (:func:`mujoco_function`) and of the C runtime's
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

#: C scalar types of the MuJoCo structs' declarations (``mjtype.h``); enums are ``int``.
_SCALARS = {
    "mjtNum": ctypes.c_double, "mjtSize": ctypes.c_int64, "mjtBool": ctypes.c_bool, "mjtByte": ctypes.c_ubyte,
    "char": ctypes.c_char, "unsigned char": ctypes.c_ubyte, "int": ctypes.c_int, "unsigned int": ctypes.c_uint,
    "float": ctypes.c_float, "double": ctypes.c_double, "size_t": ctypes.c_size_t, "uintptr_t": ctypes.c_void_p,
    "int64_t": ctypes.c_int64, "uint64_t": ctypes.c_uint64, "int32_t": ctypes.c_int32, "uint8_t": ctypes.c_uint8,
}  # fmt: skip

#: Where the scan looks for the probe models' addresses: the first this many bytes of ``mjData``.
_SCAN_LIMIT = 16 * 2**20

#: Number of generalised coordinates of the two probe models (different sizes: different buffers).
_PROBE_NQ = (2, 5)


class _LayoutError(RuntimeError):
    """The struct declarations are missing or describe a type this module cannot rebuild."""


def _ctype(t, structs, enums):
    """The ctypes type of an ``introspect`` type node (value, array, pointer, anonymous struct or union)."""
    from mujoco.introspect import ast_nodes as ast

    if isinstance(t, ast.PointerType):
        return ctypes.c_void_p
    if isinstance(t, ast.ArrayType):
        inner = _ctype(t.inner_type, structs, enums)
        for n in reversed(t.extents):
            inner = inner * int(n)
        return inner
    if isinstance(t, ast.AnonymousStructDecl):  # AnonymousUnionDecl is a subclass
        return _compose(t, "anonymous", structs, enums)
    if isinstance(t, ast.ValueType):
        if t.name in _SCALARS:
            return _SCALARS[t.name]
        if t.name in enums:
            return ctypes.c_int
        if t.name in structs:
            return _compose(structs[t.name], t.name, structs, enums)
    raise _LayoutError(f"cannot lay out the type {t!r}")


def _compose(decl, name: str, structs, enums):
    """A ctypes Structure (or Union) with the fields of ``decl`` in declaration order."""
    from mujoco.introspect import ast_nodes as ast

    fields = []
    for i, f in enumerate(decl.fields):
        if isinstance(f, ast.StructFieldDecl):
            fields.append((f.name, _ctype(f.type, structs, enums)))
        else:  # an anonymous member struct or union: its fields are the parent's
            fields.append((f"_anonymous{i}", _ctype(f, structs, enums)))
    base = ctypes.Union if isinstance(decl, ast.AnonymousUnionDecl) else ctypes.Structure
    anonymous = [n for n, _ in fields if n.startswith("_anonymous")]
    return type(name, (base,), {"_anonymous_": anonymous, "_fields_": fields})


@functools.lru_cache(maxsize=None)
def header_struct(name: str) -> type:
    """``mujoco.introspect``'s declaration of the MuJoCo struct ``name`` as a :class:`ctypes.Structure`.

    ``header_struct("mjData").qpos.offset`` is the byte offset of ``qpos`` under the platform's C rules;
    nested structs are Structures of their own (``header_struct("mjModel").opt.offset``).

    Raises:
        RuntimeError: when ``mujoco.introspect`` is missing or declares a type that cannot be laid out.
    """
    try:
        from mujoco.introspect import enums, structs
    except ImportError as err:
        raise _LayoutError(f"mujoco.introspect is not available: {err}") from None
    if name not in structs.STRUCTS:
        raise _LayoutError(f"mujoco.introspect declares no struct {name!r}")
    try:
        return _compose(structs.STRUCTS[name], name, structs.STRUCTS, enums.ENUMS)
    except (TypeError, ValueError) as err:  # an extent that is not a number, a field ctypes refuses, ...
        raise _LayoutError(f"cannot lay out {name}: {err}") from None


def _compile(xml: str) -> mujoco.MjModel:
    """``xml`` compiled through an ``MjSpec``, which leaves MuJoCo's last loaded model alone.

    ``MjModel.from_xml_string`` (``mj_loadXML``) would replace it, and the user's ``mj_saveLastXML`` would then
    fail ("incompatible models in CopyBack").
    """
    return mujoco.MjSpec.from_string(xml).compile()


def _probe_models() -> list[mujoco.MjModel]:
    """Two small well-conditioned models of different sizes: their buffers differ, the struct layouts do not.

    Each of the ``nq`` bodies has its own slide joint and a massive sphere, so the mass matrix is diagonal and
    positive: MuJoCo compiles them without a warning (parallel joints on one body would be singular).
    """
    out = []
    for nq in _PROBE_NQ:
        bodies = "".join(
            f'<body pos="{j} 0 0"><joint type="slide" axis="0 0 1"/><geom size=".1" mass="1"/></body>'
            for j in range(nq)
        )
        out.append(_compile(f"<mujoco><worldbody>{bodies}</worldbody></mujoco>"))
    return out


def _time_probe(d: mujoco.MjData) -> float:
    """A value for ``d.time`` unlikely to sit anywhere else in the struct, distinct per probe model."""
    return 0.1234567890123456789 + d.model.nq


def _mjdata_mismatches(off: dict[str, int], d: mujoco.MjData) -> list[str]:
    """Fields of ``off`` whose word in ``*d`` is not the field's address (or ``d.time``)."""
    word = ctypes.c_int64.from_address
    bad = [f for f in _POINTER_FIELDS if word(d._address + off[f]).value != getattr(d, f).ctypes.data]
    if ctypes.c_double.from_address(d._address + off["time"]).value != d.time:
        bad.append("time")
    return bad


def check_mjdata_offsets(data: mujoco.MjData) -> None:
    """Check that :func:`mjdata_offsets` hold ``data``'s pointers and time.

    Raises:
        RuntimeError: naming the fields that are not where the offsets say.
    """
    bad = _mjdata_mismatches(mjdata_offsets(), data)
    if bad:
        raise RuntimeError(f"mjData fields {bad} are not at the offsets found for this MuJoCo; unknown layout")


def _struct_words(d: mujoco.MjData, wanted) -> np.ndarray:
    """Words of ``*d`` from its start up to the last one equal to a value in ``wanted`` (read in pages)."""
    wanted = set(int(w) for w in wanted)
    pages, found, page = [], set(), 4096
    while found != wanted:
        if len(pages) * page > _SCAN_LIMIT:
            raise RuntimeError(f"mjData fields not found in the first {_SCAN_LIMIT} bytes of the struct")
        words = np.frombuffer(ctypes.string_at(d._address + len(pages) * page, page), dtype=np.int64)
        pages.append(words)
        found |= wanted & set(words.tolist())
    return np.concatenate(pages)


def _scanned_offsets(d: mujoco.MjData) -> dict[str, set[int]]:
    """Candidate offsets of every field in ``*d``: the words equal to its address (or to ``d.time``)."""
    probe = np.float64(d.time).view(np.int64)
    addr = {f: getattr(d, f).ctypes.data for f in set(_POINTER_FIELDS) | set(_NEXT_FIELD.values())}
    words = _struct_words(d, list(addr.values()) + [int(probe)])
    hits = {f: set((8 * np.flatnonzero(words == a)).tolist()) for f, a in addr.items()}
    for f, following in _NEXT_FIELD.items():
        hits[f] = {o for o in hits[f] if o + 8 in hits[following]}
    hits["time"] = set((8 * np.flatnonzero(words == probe)).tolist())
    return hits


def _scan(datas: list[mujoco.MjData]) -> dict[str, int]:
    """Offsets found in the probes' words, each one unambiguous and common to all probes."""
    hits = [_scanned_offsets(d) for d in datas]
    out = {}
    for f in _POINTER_FIELDS + ("time",):
        common = set.intersection(*(h[f] for h in hits))
        if len(common) != 1:
            raise RuntimeError(f"mjData.{f}: no unique offset (candidates {sorted(common)}); unknown mjData layout")
        out[f] = common.pop()
    return out


#: How each offset table was obtained: ``"header"`` (declarations, verified) or ``"scan"`` (fallback).
_SOURCES: dict[str, str] = {}


def offsets_source() -> dict[str, str]:
    """``{"mjData": how, "mjModel": how}`` for the tables found so far, ``how`` ``"header"`` or ``"scan"``.

    ``"header"``: from the shipped struct declarations, verified on the probe models; ``"scan"``: the
    declarations were missing or failed that check, and the probe models' words were searched instead.
    """
    return dict(_SOURCES)


@functools.lru_cache(maxsize=1)
def mjdata_offsets() -> dict[str, int]:
    """Byte offsets of the pointers :data:`_POINTER_FIELDS` and of ``time`` in ``mjData``.

    From the shipped declarations, checked on the probe models; the scan where that fails (module docstring).

    Returns:
        ``{field: offset}`` for ``qpos``, ``qvel``, ``qfrc_passive``, ``xpos``, ``xmat`` and ``time``.

    Raises:
        RuntimeError: when neither way finds every field at one offset that holds on both probe models.
    """
    datas = [mujoco.MjData(m) for m in _probe_models()]
    for d in datas:
        d.time = _time_probe(d)
    try:
        layout = header_struct("mjData")
        off = {f: getattr(layout, f).offset for f in _POINTER_FIELDS + ("time",)}
    except (_LayoutError, AttributeError):
        off = None
    if off is not None and not any(_mjdata_mismatches(off, d) for d in datas):
        _SOURCES["mjData"] = "header"
        return off
    off = _scan(datas)
    _SOURCES["mjData"] = "scan"
    return off


#: The arrays an implicit step reads: for MuJoCo's constraints (``runtime.native.constraints``), the previous step's
#: accelerations and the constraint rows, pointers into ``mjData``'s arena set anew every step (``nefc``, the rows'
#: count, is an integer field); for the host's known forces (``runtime.python.host_forces``), the applied forces, the
#: bodies' centres of mass and MuJoCo's damping forces; the contacts (an elliptic cone's ``mu`` and ``friction``).
CONSTRAINT_FIELDS = ("qacc", "efc_type", "efc_id", "efc_J_rownnz", "efc_J_rowadr", "efc_J_colind", "efc_J", "efc_pos",
                     "efc_margin", "efc_R", "efc_KBIP",
                     "qfrc_applied", "xfrc_applied", "xipos", "qfrc_damper", "contact")  # fmt: skip
#: The ones a dense Jacobian leaves empty.
_SPARSE_ONLY = ("efc_J_rownnz", "efc_J_rowadr", "efc_J_colind")


def _constraint_probe(jacobian: str) -> mujoco.MjData:
    """Two spheres resting on a plane, with a ``dense`` or ``sparse`` Jacobian, after ``mj_forward`` (rows > 0).

    The second sphere's friction differs from the first's (the contacts' fields are told apart).
    """
    model = _compile(
        f'<mujoco><option jacobian="{jacobian}"/><worldbody><geom type="plane" size="1 1 .1"/>'
        '<body pos="0 0 .09"><freejoint/><geom size=".1" mass="1"/></body>'
        '<body pos=".5 0 .09"><freejoint/><geom size=".1" mass="1" friction=".7 .02 .003"/></body>'
        "</worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return data


def _contact_fields(d: mujoco.MjData, off: dict[str, int]) -> list[float]:
    """``[mu, *friction]`` of ``d``'s last contact, read at the offsets ``off`` (``d.ncon > 0``)."""
    last = ctypes.c_int64.from_address(d._address + off["contact"]).value + (d.ncon - 1) * off["contact_size"]
    read = [ctypes.c_double.from_address(last + off["contact_mu"]).value]
    return read + [ctypes.c_double.from_address(last + off["contact_friction"] + 8 * j).value for j in range(5)]


@functools.lru_cache(maxsize=1)
def constraint_offsets() -> dict[str, int]:
    """Byte offsets of :data:`CONSTRAINT_FIELDS`, ``nefc`` and ``mjContact``'s fields; ``nefc``'s size in bytes.

    ``contact_size``, ``contact_mu``, ``contact_friction``: ``sizeof(mjContact)`` and its fields' offsets.

    From the shipped declarations only (the arrays are empty until a step makes rows, so there is nothing to scan
    for), checked on a dense and a sparse probe with contact rows.

    Raises:
        RuntimeError: when the declarations are missing or do not hold (the implicit step then cannot hold
            MuJoCo's constraints).
    """
    try:
        layout = header_struct("mjData")
        off = {f: getattr(layout, f).offset for f in CONSTRAINT_FIELDS + ("nefc",)}
        off["nefc_bytes"] = getattr(layout, "nefc").size
        contact = header_struct("mjContact")
        off |= {"contact_size": ctypes.sizeof(contact), "contact_mu": contact.mu.offset,
                "contact_friction": contact.friction.offset}  # fmt: skip
    except (_LayoutError, AttributeError) as err:
        raise RuntimeError(f"cannot find mjData's constraint arrays for the implicit step: {err}") from None
    word = ctypes.c_int64.from_address
    count = ctypes.c_int32 if off["nefc_bytes"] == 4 else ctypes.c_int64
    for jacobian in ("dense", "sparse"):  # also the checks of the fields the scan cannot tell apart (qacc)
        d = _constraint_probe(jacobian)
        fields = [f for f in CONSTRAINT_FIELDS if (jacobian == "sparse" or f not in _SPARSE_ONLY) and f != "contact"]
        bad = [f for f in fields if word(d._address + off[f]).value != getattr(d, f).ctypes.data]
        if count.from_address(d._address + off["nefc"]).value != d.nefc or d.nefc == 0:
            bad.append("nefc")
        if d.ncon == 0 or _contact_fields(d, off) != [d.contact.mu[-1], *d.contact.friction[-1]]:
            bad.append("contact")  # its pointer and the fields read in it
        if bad:
            raise RuntimeError(f"mjData fields {bad} are not where this MuJoCo's declarations put them")
    return off


@functools.lru_cache(maxsize=1)
def mjmodel_timestep_offset() -> int:
    """Byte offset of ``opt.timestep`` in ``mjModel``.

    From the shipped declarations, checked with a probe value on two models; the scan where that fails.

    Raises:
        RuntimeError: when it is not found at one unambiguous offset.
    """
    models = _probe_models()
    for m in models:
        m.opt.timestep = 0.0123456789012345 + m.nq

    def holds(off: int) -> bool:
        return all(ctypes.c_double.from_address(m._address + off).value == m.opt.timestep for m in models)

    try:
        layout = header_struct("mjModel")
        off = layout.opt.offset + header_struct("mjOption").timestep.offset
    except (_LayoutError, AttributeError):
        off = None
    if off is not None and holds(off):
        _SOURCES["mjModel"] = "header"
        return off
    hits = []
    for m in models:
        words = np.frombuffer(ctypes.string_at(m._address, 4096), dtype=np.float64)
        hits.append(set((8 * np.flatnonzero(words == m.opt.timestep)).tolist()))
    common = set.intersection(*hits)
    if len(common) != 1:
        raise RuntimeError(f"mjModel.opt.timestep: no unique offset (candidates {sorted(common)}); unknown layout")
    _SOURCES["mjModel"] = "scan"
    return common.pop()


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


@functools.lru_cache(maxsize=None)
def mjmodel_option_int_offset(field: str) -> int:
    """Byte offset of the ``int`` field ``opt.<field>`` of ``mjModel`` (``integrator``, ``disableflags``).

    From the shipped declarations, checked with probe values on two models; ``-1`` where that fails (the callback
    then leaves the check to Python).
    """
    models = _probe_models()
    try:
        off = header_struct("mjModel").opt.offset + getattr(header_struct("mjOption"), field).offset
    except (_LayoutError, AttributeError):
        return -1
    saved = [int(getattr(m.opt, field)) for m in models]
    try:
        for probe in (1, 3):
            for m in models:
                setattr(m.opt, field, probe)
            if any(ctypes.c_int32.from_address(m._address + off).value != probe for m in models):
                return -1
    finally:
        for m, v in zip(models, saved):
            setattr(m.opt, field, v)
    return off


def free_blocks(addresses) -> None:
    """``free`` the slot blocks the callback allocated."""
    for a in addresses:
        if a:
            _libc().free(ctypes.c_void_p(int(a)))
