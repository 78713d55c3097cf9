"""Tests for bench/tables.py: plain-text tables for the command line."""

import math

from msmtn_mj.bench.tables import format_table


def test_columns_align_and_missing_keys_print_as_dash():
    """Every row has its values starting where the header's columns start; a missing key prints ``-``."""
    text = format_table([{"case": "square", "error": 0.5}, {"case": "disk, 150 tri"}], ["case", "error"])
    header, rule, *rows = text.splitlines()
    assert header.split() == ["case", "error"] and set(rule.replace(" ", "")) == {"-"}
    start = header.index("error")
    assert start == len("disk, 150 tri") + 2  # the widest cell plus the two-space gap
    assert rows[0][start:].rstrip() == "0.5" and rows[1][start:].strip() == "-"


def test_numbers_are_short():
    """Floats print in at most six significant digits, tiny and huge ones in exponent form, zero and nan plainly."""
    values = [1 / 3, 2.5e-7, 123456.0, 0.0, math.nan, 7]
    text = format_table([{"v": v} for v in values], ["v"])
    assert [line.strip() for line in text.splitlines()[2:]] == ["0.333333", "2.5000e-07", "1.2346e+05", "0", "nan", "7"]
