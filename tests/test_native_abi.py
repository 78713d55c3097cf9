"""Tests for runtime/native/abi.py: struct offsets from the shipped declarations, checked, and a quiet install."""

import ctypes
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest
from mujoco.introspect import ast_nodes, structs

from msmtn_mj.runtime.native import abi as native_abi

#: A model the probes are not: a free body, a hinge, an actuator (other sizes, other buffer layout).
_XML = """
<mujoco>
  <worldbody>
    <body><freejoint/><geom size=".1"/></body>
    <body pos="1 0 0"><joint name="h" type="hinge"/><geom size=".1" mass="1"/></body>
  </worldbody>
  <actuator><motor joint="h"/></actuator>
</mujoco>
"""

_FIELDS = ("qpos", "qvel", "qfrc_passive", "xpos", "xmat")


def _word(address: int) -> int:
    return ctypes.c_int64.from_address(address).value


@pytest.fixture
def fresh_offsets():
    """Forget the cached offsets before and after a test that changes how they are found."""
    native_abi.mjdata_offsets.cache_clear()
    native_abi.mjmodel_timestep_offset.cache_clear()
    yield
    native_abi.mjdata_offsets.cache_clear()
    native_abi.mjmodel_timestep_offset.cache_clear()


def test_offsets_hold_the_fields_of_a_fresh_model():
    """On a model that is no probe, the offsets hold d.qpos.ctypes.data and friends, and d.time."""
    model = mujoco.MjModel.from_xml_string(_XML)
    data = mujoco.MjData(model)
    data.time = 3.0625
    off = native_abi.mjdata_offsets()
    for field in _FIELDS:
        assert _word(data._address + off[field]) == getattr(data, field).ctypes.data, field
    assert ctypes.c_double.from_address(data._address + off["time"]).value == 3.0625
    model.opt.timestep = 0.00171875
    step = native_abi.mjmodel_timestep_offset()
    assert ctypes.c_double.from_address(model._address + step).value == 0.00171875
    assert native_abi.offsets_source() == {"mjData": "header", "mjModel": "header"}
    native_abi.check_mjdata_offsets(data)  # raises if not


def test_constraint_offsets_hold_a_scene_with_contact_rows():
    """The implicit step's constraint arrays: on a box resting on a plane (no probe), each pointer and ``nefc``."""
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="plane" size="1 1 .1"/><body pos="0 0 .049"><freejoint/>'
        '<geom type="box" size=".05 .05 .05" mass="1"/></body></worldbody></mujoco>'
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.nefc > 0
    off = native_abi.constraint_offsets()
    dense = not mujoco.mj_isSparse(model)
    for field in native_abi.CONSTRAINT_FIELDS:
        if dense and field.startswith("efc_J_") or field == "contact":
            continue  # a dense Jacobian leaves the sparse arrays empty; the contacts are structs (below)
        assert _word(data._address + off[field]) == getattr(data, field).ctypes.data, field
    for i in range(data.ncon):  # each contact's mu and friction where the offsets say
        at = _word(data._address + off["contact"]) + i * off["contact_size"]
        assert ctypes.c_double.from_address(at + off["contact_mu"]).value == data.contact.mu[i]
        read = [ctypes.c_double.from_address(at + off["contact_friction"] + 8 * j).value for j in range(5)]
        assert read == list(data.contact.friction[i])
    width = ctypes.c_int32 if off["nefc_bytes"] == 4 else ctypes.c_int64
    assert width.from_address(data._address + off["nefc"]).value == data.nefc


@pytest.mark.parametrize("name", ["mjData", "mjModel"])
def test_declared_layout_places_every_pointer_field(name):
    """Every non-null pointer of the declarations sits where the ctypes layout says (not only the five used)."""
    model = mujoco.MjModel.from_xml_string(_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    obj = data if name == "mjData" else model
    layout = native_abi.header_struct(name)
    checked = 0
    for f in structs.STRUCTS[name].fields:
        if not isinstance(f, ast_nodes.StructFieldDecl) or not isinstance(f.type, ast_nodes.PointerType):
            continue
        array = getattr(obj, f.name, None)
        word = _word(obj._address + getattr(layout, f.name).offset)
        if not isinstance(array, np.ndarray) or array.size == 0 or word == 0:
            continue  # not exposed, empty, or not allocated (the bindings then hand out an array of their own)
        assert word == array.ctypes.data, f"{name}.{f.name}"
        checked += 1
    assert checked > 50  # the check covered the struct, not a handful of fields


def test_scan_agrees_with_the_declarations():
    """The fallback scan of the probe models' words finds the same offsets as the declarations."""
    datas = [mujoco.MjData(m) for m in native_abi._probe_models()]
    for d in datas:
        d.time = native_abi._time_probe(d)
    assert native_abi._scan(datas) == native_abi.mjdata_offsets()


def test_wrong_declarations_fall_back_to_the_scan(fresh_offsets, monkeypatch):
    """Declarations that do not match the library are caught by the probe check, and the scan is used."""
    expected = dict(native_abi.mjdata_offsets())
    expected_step = native_abi.mjmodel_timestep_offset()
    native_abi.mjdata_offsets.cache_clear()
    native_abi.mjmodel_timestep_offset.cache_clear()

    class Shifted:  # every field 8 bytes off
        def __getattr__(self, field):
            real = getattr(native_abi.header_struct.__wrapped__(self.name), field)
            return type("F", (), {"offset": real.offset + 8})()

        def __init__(self, name):
            self.name = name

    monkeypatch.setattr(native_abi, "header_struct", Shifted)
    assert native_abi.mjdata_offsets() == expected
    assert native_abi.mjmodel_timestep_offset() == expected_step
    assert native_abi.offsets_source() == {"mjData": "scan", "mjModel": "scan"}


def test_missing_declarations_fall_back_to_the_scan(fresh_offsets, monkeypatch):
    """Without mujoco.introspect the scan finds the offsets."""
    expected = dict(native_abi.mjdata_offsets())
    native_abi.mjdata_offsets.cache_clear()

    def missing(name):
        raise native_abi._LayoutError("no declarations")

    monkeypatch.setattr(native_abi, "header_struct", missing)
    assert native_abi.mjdata_offsets() == expected
    assert native_abi.offsets_source()["mjData"] == "scan"


def test_check_names_fields_that_are_not_there(fresh_offsets, monkeypatch):
    """check_mjdata_offsets refuses offsets that do not hold a data's pointers, naming the fields."""
    data = mujoco.MjData(mujoco.MjModel.from_xml_string(_XML))
    wrong = {**native_abi.mjdata_offsets(), "qvel": 0}
    monkeypatch.setattr(native_abi, "mjdata_offsets", lambda: wrong)
    with pytest.raises(RuntimeError, match="qvel"):
        native_abi.check_mjdata_offsets(data)


_QUIET_SCRIPT = textwrap.dedent(
    """
    import mujoco
    import msmtn_mj
    from msmtn_mj.runtime import native

    spec = mujoco.MjSpec()
    mesh = msmtn_mj.Mesh.grid(0.2, 0.2, 3, 3)
    msmtn_mj.add_membrane(spec, mesh, msmtn_mj.Material(1e4, 0.3, 0.001, 1000.0), name="m",
                          fixed=mesh.boundary_vertices())
    model = spec.compile()
    data = mujoco.MjData(model)
    with native.install_native(model, msmtn_mj.membranes_from_model(model)):
        for _ in range(20):
            mujoco.mj_step(model, data)
    assert abs(data.qpos).max() > 0.0
    print("done")
    """
)


def test_native_install_prints_nothing_and_writes_no_file(tmp_path):
    """A first native install in a fresh process prints no MuJoCo warning and writes no file into the cwd."""
    run = subprocess.run(
        [sys.executable, "-c", _QUIET_SCRIPT], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "done", run.stdout
    for text in (run.stdout, run.stderr):
        assert "WARNING" not in text.upper(), text
        assert "Check model" not in text, text
    assert sorted(p.name for p in tmp_path.iterdir()) == []


_SAVE_LAST_SCRIPT = textwrap.dedent(
    """
    import sys
    import mujoco
    import msmtn_mj
    from msmtn_mj.runtime import native

    user = mujoco.MjModel.from_xml_string(sys.argv[1])  # the user's model A, the last one MuJoCo loaded
    spec = mujoco.MjSpec()
    mesh = msmtn_mj.Mesh.grid(0.2, 0.2, 3, 3)
    msmtn_mj.add_membrane(spec, mesh, msmtn_mj.Material(1e4, 0.3, 0.001, 1000.0), name="m",
                          fixed=mesh.boundary_vertices())
    model = spec.compile()
    data = mujoco.MjData(model)
    with native.install_native(model, msmtn_mj.membranes_from_model(model)):  # the first: the probes run
        mujoco.mj_step(model, data)
    mujoco.mj_saveLastXML("saved.xml", user)
    again = mujoco.MjModel.from_xml_path("saved.xml")
    print(again.nbody, again.njnt, again.nu)
    """
)


def test_first_native_install_leaves_the_users_last_loaded_model(tmp_path):
    """The ABI probes run at the first install do not replace MuJoCo's last loaded model.

    ``mj_saveLastXML`` still saves the user's model A (loaded before the install), which reloads with A's
    bodies, joints and actuators.
    """
    run = subprocess.run(
        [sys.executable, "-c", _SAVE_LAST_SCRIPT, _XML], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stderr
    user = mujoco.MjModel.from_xml_string(_XML)
    assert run.stdout.split() == [str(user.nbody), str(user.njnt), str(user.nu)]
