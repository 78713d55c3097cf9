"""Tests for runtime/native/layout.py: records declared once, packed by name."""

import numpy as np
import pytest

from msmtn_mj.runtime.native import layout


def test_offsets_follow_the_widths():
    """Each field starts where the previous one ends; size is the total."""
    rec = layout.record("R", ("a", ("b", 3), "c"))
    assert (rec.a, rec.b, rec.c, rec.size) == (0, 1, 4, 5)


def test_pack_places_every_field_by_name():
    """Pack writes each named value at its offset, a wide field from a sequence."""
    rec = layout.record("R", ("a", ("b", 3), "c"))
    np.testing.assert_array_equal(layout.pack(rec, np.float64, c=9.0, a=1.0, b=[2.0, 3.0, 4.0]), [1, 2, 3, 4, 9])


def test_pack_refuses_missing_and_unknown_fields():
    """A record packed without one of its fields, or with a stray one, is refused naming them."""
    rec = layout.record("R", ("a", "b"))
    with pytest.raises(ValueError, match=r"missing fields \['b'\]"):
        layout.pack(rec, a=1)
    with pytest.raises(ValueError, match=r"unknown fields \['z'\]"):
        layout.pack(rec, a=1, b=2, z=3)


def test_reserved_and_repeated_names_are_refused():
    """'size' is the record's total and a name may appear once."""
    with pytest.raises(ValueError, match="reserved or repeated"):
        layout.record("R", ("size",))
    with pytest.raises(ValueError, match="reserved or repeated"):
        layout.record("R", ("a", "a"))


def test_the_callback_records_hold_their_arrays():
    """The membrane floats hold D (3 x 3) and the axes (3 x 3); the registry holds MAX_CONTEXTS contexts."""
    assert layout.MEMF.center - layout.MEMF.d == 9 and layout.MEMF.centroid - layout.MEMF.rot == 9
    assert layout.REG.size - layout.REG.ctx == layout.MAX_CONTEXTS
    assert layout.CTXF.area2 - layout.CTXF.bary == 9


@pytest.mark.parametrize("rec", [layout.HIST, layout.OPT, layout.VEC], ids=["HIST", "OPT", "VEC"])
def test_the_implicit_records_are_one_word_per_field(rec):
    """The implicit step's history, options and vector rows: unique offsets 0..size-1, one per named field."""
    offsets = list(rec[:-1])
    assert offsets == list(range(len(rec._fields) - 1))
    assert len(set(offsets)) == len(offsets) == rec.size


def test_the_implicit_counters_are_history_fields():
    """Every counter the implicit step reports is a history field, read from its own word."""
    from msmtn_mj.runtime.native import implicit

    hist = np.arange(layout.HIST.size, dtype=np.float64) * 10.0  # each word holds 10x its offset
    stats = implicit.stats_of(hist)
    assert list(stats) == list(implicit.STAT_NAMES)
    assert stats == {name: 10 * layout.HIST._fields.index(name) for name in implicit.STAT_NAMES}
    assert len(set(stats.values())) == len(stats)  # no two counters share a word
