"""The corpus of hand-made broken files (issue 6): exit 2, file and line named, no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mavguide.cli import main as cli_main

BROKEN = Path(__file__).parent / "data" / "broken"
CASES = {  # file -> (line named in the message, words in it)
    "truncated_line.waypoints": (4, "expected 12 fields"),
    "extra_field.waypoints": (3, "found 13"),
    "text_in_number.waypoints": (3, "is not a number: 'forty'"),
    "nan.waypoints": (3, "not finite"),
    "inf.waypoints": (3, "not finite"),
    "huge_value.waypoints": (3, "out of range"),
    "latitude_out_of_range.waypoints": (3, "latitude"),
    "wrong_header.waypoints": (1, "QGC WPL 100"),
    "no_header.waypoints": (1, "first line should be 'QGC WPL 110'"),
    "binary_junk.waypoints": (None, "binary data"),
    "empty.waypoints": (None, "empty file"),
    "qgc_plan_truncated.plan": (8, "invalid JSON: Expecting ',' delimiter (line 8, column 1: the end"),
    "qgc_plan_text_in_param.plan": (13, 'mission.items[1].params[5]: NAV_WAYPOINT (16): longitude / y: '
                                        'expected a number, got a string "149.1653 E"'),
    "crlf_wrong_count.waypoints": (3, "found 11"),
}


def test_corpus_is_complete() -> None:
    assert sorted(p.name for p in BROKEN.iterdir() if p.name != "README.md") == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_broken_file_exit_2_names_file_and_line(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    line, words = CASES[name]
    path = BROKEN / name
    assert cli_main(["check", "--mission", str(path)]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""  # nothing half-reported
    first = cap.err.splitlines()[0]
    assert first.startswith(f"{path}:{line}: " if line is not None else f"{path}: "), first
    assert words in cap.err and "Traceback" not in cap.err


@pytest.mark.parametrize("name", ["nan.waypoints", "binary_junk.waypoints", "qgc_plan_truncated.plan"])
def test_broken_file_as_a_process(name: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "mavguide", "check", "--mission", str(BROKEN / name), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    doc = json.loads(r.stdout)  # still exactly one JSON object
    # the JSON names the file by its kind, never by its path (the same input gives the same JSON
    # wherever it lies); stderr, for the person, keeps the path
    assert doc["error"].startswith("mission") and str(BROKEN) not in r.stdout and name not in r.stdout
    assert str(BROKEN / name) in r.stderr
