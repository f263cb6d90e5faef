"""``mavguide-sitl montecarlo-sweep`` (sitl.montecarlo_sweep): a small sweep through the CLI writes the
table (CSV, Markdown) and the plots, each row the figures of its own campaign's summary.json; bad
--set names or values are one-line errors that create nothing; an interrupted sweep leaves nothing.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.montecarlo_sweep import grid, parse_axes, split_values

PNG = b"\x89PNG\r\n\x1a\n"


def _sweep(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl.montecarlo_cli", "montecarlo-sweep", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_values_split_at_top_level_commas_and_the_grid_is_every_combination() -> None:
    assert split_values("0,0.5, 1") == ["0", "0.5", "1"]
    assert split_values("[30,30,5],[40,40,5]") == ["[30,30,5]", "[40,40,5]"]
    axes = parse_axes(["perception_m=0,1.5", "speed_mps=2,2.5,3"])
    assert [(a.field, a.values) for a in axes] == [("perception_m", (0, 1.5)), ("speed_mps", (2, 2.5, 3))]
    points = grid(axes, ["arducopter", "paper"])
    assert len(points) == 2 * 2 * 3
    assert {(p.gains, p.settings["perception_m"], p.settings["speed_mps"]) for p in points} == {
        (g, b, v) for g in ("arducopter", "paper") for b in (0, 1.5) for v in (2, 2.5, 3)}
    assert points[0].name() == "arducopter_perception_m=0_speed_mps=2"


def test_a_small_sweep_writes_the_table_and_the_plots(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "sweep"
    r = _sweep("--set", "perception_m=0,1.5", "--gains", "arducopter,paper", "--runs", "2", "--max-time", "3",
               "--workers", "1", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "[4/4]" in r.stdout and "2/2 runs" in r.stderr           # per campaign: a line, and progress
    with (out / "sweep.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(x["gains"], x["perception_m"]) for x in rows] == [
        ("arducopter", "0"), ("arducopter", "1.5"), ("paper", "0"), ("paper", "1.5")]
    for x in rows:      # each row is its campaign's own summary
        s = json.loads((out / f"{x['gains']}_perception_m={x['perception_m']}" / "summary.json").read_text())
        assert s["config"]["attitude_gains"] == x["gains"]
        assert s["config"]["guidance"]["perception_m"] == float(x["perception_m"])
        assert int(x["collided runs"]) == s["collided_runs"] and int(x["completed"]) == s["completed"]
        assert float(x["min clearance (m)"]) == pytest.approx(s["min_clearance_m"], abs=5e-4)
        assert int(x["steps solved"]) == s["solver_status"].get("solved", 0)
    md = (out / "sweep.md").read_text()
    assert "| gains | perception_m | runs | collided runs |" in md and md.count("\n| paper | ") == 2
    for name in ("sweep.png", "collision_rate.png"):
        assert (out / name).read_bytes()[:8] == PNG, name
    assert [p.name for p in tmp_path.iterdir()] == ["sweep"]        # no staging folder left beside it


@pytest.mark.parametrize(("option", "says"), [
    ("beta=0,1", "--set beta: not a GuidanceConfig field"),
    ("perception_m=0,-1", "perception_m=-1"),
    ("perception_m=0,,1", "an empty value"),
    ("speed_mps=fast", "speed_mps=fast"),
])
def test_a_bad_set_is_a_clean_error_and_creates_nothing(tmp_path: Path, option: str, says: str) -> None:
    r = _sweep("--set", option, "--runs", "2", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_sweep_leaves_no_output_folder(tmp_path: Path) -> None:
    from mc_interrupt import interrupt_after_first_line

    first, code, err = interrupt_after_first_line(
        ["montecarlo-sweep", "--set", "perception_m=0,1.5", "--runs", "2", "--max-time", "6",
         "--workers", "1", "--quiet", "--no-plots", "--out", str(tmp_path / "o")],
        cwd=tmp_path, stream="stdout")
    assert first.startswith("[1/2]"), first    # the first campaign is done and written: half way
    assert code == 130 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
