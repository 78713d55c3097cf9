"""Tests for bench_select.py's options for big rows: ``--no-contact`` and ``--max-time`` (tiny runs, no timing).

The rest of the selective bench (parsers, records, the CLI run) is tested in ``tests/test_bench.py``.
"""

import math

import mujoco
import pytest

from msmtn_mj.app.cli import main
from msmtn_mj.bench import cases as bc
from msmtn_mj.bench import rows as bsel
from msmtn_mj.bench import trade as bench

#: A few repeats of short batches: the records' fields are checked, not their timings.
_TINY = bench.Settings(repeats=2, min_seconds=0.005, settle_rtol=1e-7, max_time=3.0)
#: 72 triangles: the 6 x 6 grid, 25 free vertices.
_TRIANGLES = 72
_VARIANTS = "msmtn-implicit,mujoco-flex:discrete"
#: A sphere resting on a plane: MuJoCo finds a contact there unless the collision stage is off.
_SPHERE_ON_PLANE = """
<mujoco><worldbody><geom type="plane" size="1 1 0.1"/>
<body pos="0 0 0.099"><freejoint/><geom type="sphere" size="0.1"/></body></worldbody></mujoco>
"""


def _contact_off(model: mujoco.MjModel) -> bool:
    return bool(model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)


def test_disable_contact_leaves_no_contact_where_there_was_one():
    """A sphere on a plane has a contact; with :func:`bsel.disable_contact` the same step has none."""
    counts = []
    for off in (False, True):
        m = mujoco.MjModel.from_xml_string(_SPHERE_ON_PLANE)
        if off:
            bsel.disable_contact(m)
        d = mujoco.MjData(m)
        mujoco.mj_step(m, d)
        counts.append(d.ncon)
    assert counts[0] >= 1 and counts[1] == 0


def test_no_contact_selection_records_and_steps_without_contacts():
    """``contact=False``: every model has the collision stage off, records say so, and steps find no contact."""
    records = bsel.selected_records("square", [_TRIANGLES], bsel.parse_variants(_VARIANTS), [0.004], _TINY,
                                    contact=False)  # fmt: skip
    assert [r["variant"] for r in records] == ["msmtn-implicit", "mujoco-flex:discrete"]
    for r in records:
        assert r["triangles"] == _TRIANGLES and r["contact_disabled"] is True and r["ncon"] == 0
        assert r["settled"] and r["rel_error"] < 1e-5  # the collision stage off changes nothing here: no contact
        assert r["us_per_step"] > 0 and r["memory_mb"] > 0
    for sc in bc.build_scenes(bc.square_case(_TRIANGLES), bsel.parse_variants(_VARIANTS)):
        bsel.disable_contact(sc.model)
        assert _contact_off(sc.model)
        with sc.forces():
            for _ in range(5):
                mujoco.mj_step(sc.model, sc.data)
                assert sc.data.ncon == 0


def test_default_selection_keeps_the_collision_stage():
    """Without ``contact=False`` no flag is set (the bench's cases have nothing that collides: 0 contacts)."""
    (sc,) = bc.build_scenes(bc.square_case(_TRIANGLES), [bc.Variant("mujoco-flex", "discrete")])
    assert not _contact_off(sc.model)
    records = bsel.selected_records("square", [_TRIANGLES], bsel.parse_variants("mujoco-flex:discrete"), [0.004], _TINY)
    (r,) = records
    assert r["contact_disabled"] is False and r["ncon"] == 0 and r["settled"]
    assert r["max_time"] == _TINY.max_time and r["settle_time"] == pytest.approx(r["settle_steps"] * 0.004)


def test_max_time_ends_every_variant_at_the_same_simulated_time():
    """``max_time`` stops the whole run in the chunk that reaches it, for every variant alike, not at rest."""
    dt, max_time = 0.002, 0.05
    records = bsel.selected_records("square", [_TRIANGLES], bsel.parse_variants(_VARIANTS), [dt], _TINY,
                                    max_time=max_time)  # fmt: skip
    chunk = 10  # steps of a rest check at 2 ms: 0.02 s (bench.CHUNK_TIME), at least 10
    steps = chunk * math.ceil(max_time / (chunk * dt) - 1e-9)  # whole chunks until T is reached: 3, 0.06 s
    assert steps == 30
    for r in records:
        assert r["max_time"] == max_time and r["settle_steps"] == steps and r["settled"] is False
        assert r["settle_time"] == pytest.approx(steps * dt)
        assert r["settle_cost_per_simulated_s"] > 0 and r["rel_error"] > 1e-3  # mid-drop, far from the statics


@pytest.mark.parametrize("text", ["0", "-1", "nan", "inf", "3s", ""])
def test_parse_max_time_refuses_what_is_not_a_positive_time(text):
    """Not a positive, finite number: ``ValueError`` naming ``--max-time``."""
    with pytest.raises(ValueError, match="--max-time"):
        bsel.parse_max_time(text)


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--max-time", "0"], "--max-time"),
        (["--max-time", "soon"], "--max-time"),
        (["--max-time", "nan", "--triangles", "72"], "--max-time"),
        (["--no-contact", "--scale"], "--scale"),
        (["--max-time", "1", "--scale"], "--scale"),
        (["--triangles", "100352"], "--no-contact"),
    ],
)
def test_bad_big_row_option_is_a_one_line_error(argv, named, capsys, tmp_path):
    """A bad ``--max-time``, or ``--no-contact``/``--max-time`` with ``--scale``: status 2, one line, nothing run."""
    assert main(["bench", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("msmtn-mj bench: error:") and named in err and "\n" not in err
    assert not (tmp_path / "bench_select.json").exists()


def test_a_square_past_the_collision_arena_needs_no_contact():
    """100,352 triangles: 49,730 bodies, whose pairs pass the arena; refused with contact, accepted without."""
    cells = 224  # 224 x 224 cells, 2 triangles each; 225^2 vertices, 4 * 224 of them on the held boundary
    nbody = (cells + 1) ** 2 - 4 * cells + 1
    assert nbody == 49_730 and bsel.COLLISION_BYTES_PER_PAIR * nbody * (nbody - 1) > bc.ARENA_BYTES
    with pytest.raises(ValueError, match="--no-contact"):
        bsel.selected_case("square", 2 * cells**2)
    assert bsel.selected_case("square", 2 * cells**2, contact=False).triangles == 100_352
    assert bsel.selected_case("square", 20_000).triangles == 20_000  # 9,802 bodies: 192 MB of pairs, it fits
