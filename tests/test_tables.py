"""The course's one text-table formatter: columns line up, numbers right, text left."""

import doctest

from course_lib import tables
from course_lib.tables import format_table

ROWS = [{"method": "DIS", "epe": 1.771, "pairs": 1200, "note": None},
        {"method": "PWC-Net", "epe": 12.5, "pairs": 80, "note": "1/4 size"}]
COLUMNS = [("method", "method", ""), ("epe", "EPE px", ".2f"), ("pairs", "pairs", ",d"),
           ("note", "note", ""), (lambda row: row["epe"] > 2, "bad", "")]


def test_columns_are_as_wide_as_their_widest_cell_and_align_by_kind():
    heading, first, second = format_table(ROWS, COLUMNS).splitlines()
    assert heading.split() == ["method", "EPE", "px", "pairs", "note", "bad"]
    # text left-aligned under its heading, numbers right-aligned to the heading's end
    assert first.startswith("DIS     ") and second.startswith("PWC-Net ")
    assert first.index("1.77") + len("1.77") == heading.index("EPE px") + len("EPE px")
    assert second.index("12.50") + len("12.50") == heading.index("EPE px") + len("EPE px")
    assert first.index("1,200") + 5 == second.index("80") + 2  # ",d" keeps the separator
    assert " - " in first  # a missing value
    assert format_table([{"a": 1.5}, {"a": None}], [("a", "value", ".1f")]).splitlines() == [
        "value", "  1.5", "    -"]  # a missing number aligns with the numbers
    assert first.endswith("False") and second.endswith("True")  # booleans are text


def test_a_title_comes_first_and_an_empty_table_keeps_its_heading():
    text = format_table([], COLUMNS[:2], title="Table 1")
    assert text.splitlines() == ["Table 1", "method  EPE px"]


def test_the_module_example_holds():
    assert doctest.testmod(tables).failed == 0
