"""Mission Planner waypoint files: the real files, their quirks, and every kind of broken file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavguide.config import ConfigError
from mavguide.files.mission import MAX_ABS_VALUE, Mission, MissionError, load_mission, parse_mission

DATA = Path(__file__).parent / "data"
REAL_MISSIONS = [
    "4belito_uav-cyber-sim_mission.waypoints",
    "FlightLabsUNSW_uas_lol_mission.waypoints",
    "ardupilot_autotest_DO_CHANGE_SPEED_mission.txt",
    "kuyash71_Lemniscate_mission.waypoints",
    "nxxvaa_fence_test_mission.waypoints",
    "tj-uav_GroundStation_test.waypoints",
]
HEADER = "QGC WPL 110\n"
HOME = "0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.165230\t584.000000\t1\n"
WP = "1\t0\t3\t16\t0\t0\t0\t0\t-35.36320\t149.16530\t10\t1\n"


def _counts(m: Mission) -> tuple[bool, int]:
    return m.home is not None, len(m.items)


@pytest.mark.parametrize(
    "name, expected",
    [
        ("4belito_uav-cyber-sim_mission.waypoints", (True, 3)),
        ("FlightLabsUNSW_uas_lol_mission.waypoints", (True, 5)),
        ("ardupilot_autotest_DO_CHANGE_SPEED_mission.txt", (True, 9)),
        ("kuyash71_Lemniscate_mission.waypoints", (True, 38)),
        ("nxxvaa_fence_test_mission.waypoints", (True, 4)),
        ("tj-uav_GroundStation_test.waypoints", (True, 5)),
    ],
)
def test_every_real_file_loads(name: str, expected: tuple[bool, int]) -> None:
    # counts read off the files by eye (see data/SOURCES.md)
    m = load_mission(DATA / name)
    assert _counts(m) == expected
    assert m.warnings == ()
    assert [it.line for it in m.items] == list(range(3, 3 + expected[1]))


def test_quirky_4belito_file_fields() -> None:
    # trailing spaces inside a field, leading spaces before the last one, no final newline
    m = load_mission(DATA / "4belito_uav-cyber-sim_mission.waypoints")
    assert m.home is not None and m.home.frame == 3 and m.home.z == 0.0
    land = m.items[-1]
    assert (land.command, land.x, land.y, land.z, land.autocontinue) == (21, 47.397787, 8.545594, 0.0, 1)
    assert m.items[0].command == 22 and m.items[0].param1 == 15.0


def test_crlf_cr_lf_tabs_spaces_comments_bom_are_equivalent() -> None:
    base = (DATA / "ardupilot_autotest_DO_CHANGE_SPEED_mission.txt").read_text()
    ref = parse_mission(base, "x")
    variants = [
        base.replace("\n", "\r\n"),
        base.replace("\n", "\r"),
        base.replace("\t", "   "),
        "\ufeff" + base,
        "# saved by hand\n\n" + base.replace("\n", "\n\n# comment\n", 3) + "   \n",
        base.rstrip("\n"),
        "\n".join(line + " \t " for line in base.splitlines()),
    ]
    for text in variants:
        m = parse_mission(text, "x")
        assert [(i.seq, i.command, i.x, i.y, i.z, i.param2) for i in m.items] == [
            (i.seq, i.command, i.x, i.y, i.z, i.param2) for i in ref.items
        ]
        assert m.home == ref.home or (m.home is not None and m.home.x == ref.home.x)  # type: ignore[union-attr]


def test_home_row_variants() -> None:
    # Mission Planner's command-0 home row
    m = parse_mission(HEADER + HOME.replace("\t16\t", "\t0\t", 1) + WP)
    assert m.home is not None and m.home.command == 0 and len(m.items) == 1
    # no home row: items numbered from 1
    m = parse_mission(HEADER + WP)
    assert m.home is None and len(m.items) == 1 and m.items[0].line == 2
    # no home row: first item 0 is a takeoff, which is a mission item, not a home
    m = parse_mission(HEADER + "0\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1\n" + WP)
    assert m.home is None and [i.command for i in m.items] == [22, 16]
    # integers written as floats are accepted
    m = parse_mission(HEADER + HOME + WP.replace("1\t0\t3\t16", "1.0\t0.0\t3.0\t16.000"))
    assert m.items[0].command == 16 and m.items[0].frame == 3


def test_out_of_sequence_numbers_only_warn() -> None:
    m = parse_mission(HEADER + HOME + WP + WP.replace("1\t", "5\t", 1))
    assert len(m.items) == 2
    assert len(m.warnings) == 1 and m.warnings[0].line == 4 and "out of sequence" in m.warnings[0].message


def _error(text: str, path: str = "m.waypoints") -> MissionError:
    with pytest.raises(MissionError) as ei:
        parse_mission(text, path)
    return ei.value


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("", None, "empty"),
        ("\n\n# only a comment\n", None, "empty"),
        ('{"fileType": "Plan", "mission": {}}', 1, ".plan"),
        ("QGC WPL 100\n", 1, "old 13-column"),
        ("QGC WPL 120\n", 1, "unsupported version"),
        ("-35.36 149.16\n-35.37 149.17\n", 1, "--fence"),
        ("hello world\n", 1, "first line should be 'QGC WPL 110'"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-35.3\t149.1\t10\n", 3, "expected 12 fields"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-35.3\t149.1\t10\t1\t1\n", 3, "found 13"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\tabc\t149.1\t10\t1\n", 3, "X/LATITUDE) is not a number"),
        (HEADER + HOME + "1\t0\t3\t16\tnan\t0\t0\t0\t-35.3\t149.1\t10\t1\n", 3, "not finite"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-35.3\t149.1\tinf\t1\n", 3, "not finite"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-35.3\t149.1\t1e300\t1\n", 3, "out of range"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-135.3\t149.1\t10\t1\n", 3, "latitude"),
        (HEADER + HOME + "1\t0\t3\t16\t0\t0\t0\t0\t-35.3\t249.1\t10\t1\n", 3, "longitude"),
        (HEADER + HOME + "1\t0\t3\t16.5\t0\t0\t0\t0\t-35.3\t149.1\t10\t1\n", 3, "whole number"),
        (HEADER + HOME + "1\t0\t-3\t16\t0\t0\t0\t0\t-35.3\t149.1\t10\t1\n", 3, "whole number"),
        (HEADER + HOME + "1\t0\t3\t16\t1_0\t0\t0\t0\t-35.3\t149.1\t10\t1\n", 3, "not a number"),
        (HEADER + HOME + WP + "2\t0\t3\t16\t0\t0\t0\n", 4, "found 7"),  # truncated line
    ],
)
def test_broken_files_name_file_and_line(text: str, line: int | None, words: str) -> None:
    err = _error(text)
    assert isinstance(err, ConfigError)
    assert words in str(err)
    first = str(err).splitlines()[0]
    assert first.startswith(f"m.waypoints:{line}: " if line is not None else "m.waypoints: ")
    assert err.problems[0].line == line


def test_every_bad_line_is_listed_and_nothing_is_half_loaded() -> None:
    text = HEADER + HOME + WP + "2\tx\t3\t16\t0\t0\t0\t0\t1\t1\t1\t1\n" + WP + "4\t0\n"
    err = _error(text)
    assert [p.line for p in err.problems] == [4, 6]


def test_file_level_errors(tmp_path: Path) -> None:
    cases = {
        "missing.waypoints": (None, "file not found"),
        "dir": ("mkdir", "is a directory"),
        "binary.waypoints": (b"\x00\x01\x02QGC\xff\xfe", "binary"),
    }
    for name, (content, words) in cases.items():
        p = tmp_path / name
        if content == "mkdir":
            p.mkdir()
        elif isinstance(content, bytes):
            p.write_bytes(content)
        with pytest.raises(MissionError) as ei:
            load_mission(p)
        assert str(ei.value).startswith(str(p)) and words in str(ei.value)
    # non-UTF-8 text in a comment is tolerated
    p = tmp_path / "latin1.waypoints"
    p.write_bytes(b"QGC WPL 110\n# caf\xe9\n" + HOME.encode() + WP.encode())
    assert len(load_mission(p).items) == 1


_row_tokens = st.sampled_from(
    ["0", "1", "3", "16", "22", "-35.36", "149.16", "1e9", "nan", "-", "", "x", "\t", " ", "1.5", "inf"]
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.lists(_row_tokens, max_size=14).map("\t".join), max_size=6), st.booleans())
def test_fuzz_rows_only_mission_errors(rows: list[str], header: bool) -> None:
    text = (HEADER if header else "") + "\n".join(rows)
    try:
        m = parse_mission(text, "f")
    except MissionError as e:
        assert str(e).startswith("f")
        return
    # what was accepted is what the rows said: finite values within the parser's range, each item
    # from a line of the text
    n_lines = len(text.splitlines())
    for it in [*m.items, *([m.home] if m.home is not None else [])]:
        values = (it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z)
        assert all(math.isfinite(v) and abs(v) <= MAX_ABS_VALUE for v in values), it
        assert 1 <= it.line <= n_lines, it


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=400))
def test_fuzz_any_text_only_mission_errors(text: str) -> None:
    n_lines = len(text.splitlines()) + 1
    try:
        m = parse_mission(text, "f")
    except MissionError as e:      # anything else (a traceback) fails the test
        assert e.problems and all(line.startswith("f:") for line in str(e).splitlines())
        assert all(p.line is None or 1 <= p.line <= n_lines for p in e.problems)
    else:
        assert all(1 <= it.line <= n_lines for it in m.items)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 300), st.integers(1, 6), st.binary(max_size=8))
def test_fuzz_mutated_real_file(pos: int, cut: int, junk: bytes) -> None:
    data = (DATA / "ardupilot_autotest_DO_CHANGE_SPEED_mission.txt").read_bytes()
    pos = min(pos, len(data))
    text = (data[:pos] + junk + data[pos + cut :]).decode("latin-1")
    try:
        m = parse_mission(text, "f")
    except MissionError:
        return
    assert len(m.items) <= 12
