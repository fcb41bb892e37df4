"""The QGC WPL 110 mission file reader/writer of the ``ftc mission`` tool: a round trip keeps
every field, global coordinates go to degE7 and local ones x 1e4, and a bad file is refused with
a message naming the line and the field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs_tools.mission_file import (
    MissionFileError,
    WireItem,
    format_mission_text,
    parse_mission_text,
    read_mission_file,
    write_mission_file,
)

QGC_SAMPLE = """QGC WPL 110
0\t1\t3\t22\t0\t0\t0\tnan\t0\t0\t5\t1
1\t0\t3\t16\t0.000000\t0.5\t0\tnan\t47.3977419\t8.5455938\t5.000000\t1
2\t0\t1\t16\t0\t0\t0\t0\t6.5\t-2.25\t-5\t1
3\t0\t3\t21\t0\t0\t0\tnan\t0\t0\t0\t1
"""


def test_a_qgc_file_is_read_with_degE7_globals_and_local_metres_x_1e4() -> None:
    items = parse_mission_text(QGC_SAMPLE)
    assert [it.command for it in items] == [22, 16, 16, 21]
    assert items[0].current == 1 and items[1].current == 0
    assert (items[1].x, items[1].y) == (473977419, 85455938)
    assert (items[2].x, items[2].y, items[2].z) == (65000, -22500, -5.0)
    assert math.isnan(items[1].param4) and items[1].param2 == 0.5


def test_the_written_file_reads_back_unchanged(tmp_path: Path) -> None:
    items = parse_mission_text(QGC_SAMPLE)
    path = tmp_path / "m.waypoints"
    write_mission_file(path, items)
    assert format_mission_text(read_mission_file(path)) == format_mission_text(items)
    assert not path.with_name("m.waypoints.tmp").exists()


_finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(
    st.lists(
        st.tuples(
            st.sampled_from([0, 1, 2, 3, 6]),
            st.integers(0, 65535),
            st.integers(0, 1),
            st.integers(0, 1),
            st.floats(allow_infinity=False),
            _finite,
            _finite,
            st.floats(allow_infinity=False),
            st.integers(-(2**31) + 1, 2**31 - 1),
            st.integers(-(2**31) + 1, 2**31 - 1),
            _finite,
        ),  # fmt: skip
        max_size=8,
    )
)
def test_any_items_survive_the_text_round_trip(
    rows: list[tuple[int, int, int, int, float, float, float, float, int, int, float]],
) -> None:
    items = [WireItem(i, *r) for i, r in enumerate(rows)]
    again = parse_mission_text(format_mission_text(items))
    assert format_mission_text(again) == format_mission_text(items)
    assert [(it.frame, it.command, it.x, it.y) for it in again] == [(it.frame, it.command, it.x, it.y) for it in items]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "line 1: expected the header 'QGC WPL 110'"),
        ("QGC WPL 120\n", "line 1: expected the header"),
        ("QGC WPL 110\n0\t1\t3\t22\t0\t0\t0\t0\t0\t0\t5\n", "line 2: 11 fields, expected 12"),
        ("QGC WPL 110\n0\t1\t3\t22\t0\t0\t0\t0\t0\t0\tfive\t1\n", "line 2: field z 'five' is not a number"),
        ("QGC WPL 110\n0\t1\t3\t22\t0\t0\t0\t0\tinf\t0\t5\t1\n", "line 2: field x 'inf' is not finite"),
        ("QGC WPL 110\n0\t1\t3\t2.5\t0\t0\t0\t0\t0\t0\t5\t1\n", "line 2: field command '2.5' is not a whole number"),
        ("QGC WPL 110\n1\t1\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1\n", "line 2: field index is 1, expected 0"),
        ("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t300\t0\t5\t1\n", "line 2: field x or y does not fit"),
    ],
)
def test_a_bad_file_is_refused_naming_the_line_and_field(text: str, message: str) -> None:
    with pytest.raises(MissionFileError, match=message.replace("(", r"\(")):
        parse_mission_text(text, "plan.waypoints")


def test_an_unreadable_file_is_refused_with_its_name(tmp_path: Path) -> None:
    with pytest.raises(MissionFileError, match="missing.waypoints: cannot read"):
        read_mission_file(tmp_path / "missing.waypoints")
    binary = tmp_path / "b.waypoints"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(MissionFileError, match="b.waypoints: cannot read"):
        read_mission_file(binary)
