"""`mavguide check` as users run it (subprocess) and in-process: exit codes, JSON, problems found."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavguide.cli import main as cli_main
from mavguide.files import bundled_path
from mavguide.files.check import segment_enters, separating_face
from mavguide.guidance.polytope import Polytope

DATA = Path(__file__).parent / "data"
PAPER = bundled_path("paper.waypoints")
PAPER_OBS = bundled_path("paper-obstacles.yaml")


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mavguide", "check", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )


def check_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict]:
    rc = cli_main(["check", *args, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_paper_mission_subprocess_json_is_the_papers_waypoints() -> None:
    # from the paper's start, hovering at w1 (its Figs. 3-4 and the Monte Carlo; from the ground at
    # the origin the first leg's overshoot matters: see test_check_predicts_the_paper_mission)
    r = run("--mission", str(PAPER), "--obstacles", str(PAPER_OBS), "--json", "--start", "1,1,-1")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)  # stdout is one JSON object and nothing else
    # paper Section 4.2, Z-up (x, y, 1) -> NED (x, y, -1)
    expected = [[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]]
    np.testing.assert_allclose(doc["waypoints_ned"], expected, atol=0.01)
    assert doc["problems"] == [] and doc["flyable"] is True
    assert [o["name"] for o in doc["obstacles"]] == ["wall_leg1", "corner_w2", "corner_w3", "pillar"]
    for o in doc["obstacles"]:
        A, b = np.array(o["A"]), np.array(o["b"])
        for w in expected:  # every waypoint outside every obstacle: some row with A w > b
            assert np.any(A @ np.array(w) > b)


def test_paper_scenario_geometry_for_the_avoidance_experiment() -> None:
    # issue 5: a perceived obstacle (beta = 1.5 m) well before each corner, overshoot regions covered
    r = run("--mission", str(PAPER), "--obstacles", str(PAPER_OBS), "--json")
    doc = json.loads(r.stdout)
    polys = {o["name"]: Polytope(o["A"], o["b"]) for o in doc["obstacles"]}
    boxes = [(P.vertices.min(axis=0), P.vertices.max(axis=0)) for P in polys.values()]

    def perceived(p: np.ndarray) -> bool:  # Euclidean distance to the boxes (exact for boxes) <= beta
        return any(np.linalg.norm(np.maximum(np.maximum(lo - p, 0.0), p - hi)) <= 1.5 for lo, hi in boxes)

    leg1 = [np.array([n, 1.0, -1.0]) for n in np.linspace(1, 12.5, 116)]
    seen = [p[0] for p in leg1 if perceived(p)]
    assert seen and 12.5 - min(seen) >= 4.5  # perceived >= 4.5 m (the stopping distance) before w2
    leg2 = [np.array([12.5, e, -1.0]) for e in np.linspace(1, 13, 121)]
    seen2 = [p[1] for p in leg2 if perceived(p)]
    assert seen2 and 13 - min(seen2) >= 4.5
    assert min(seen) > 5.0  # but not from the very start of leg 1: the vehicle first reaches v-bar
    # a vehicle overshooting w2 at 3 m/s (N + 3t - t^2/2, E + t^2/2) enters an obstacle within 1 s
    t = np.linspace(0, 1, 50)
    path = np.stack([12.0 + 3 * t - t**2 / 2, 1 + t**2 / 2, -np.ones_like(t)], axis=1)
    assert any(polys["corner_w2"].contains(p) for p in path)
    path3 = np.stack([12.5 - t**2 / 2, 12.5 + 3 * t - t**2 / 2, -np.ones_like(t)], axis=1)
    assert any(polys["corner_w3"].contains(p) for p in path3)


def test_crlf_copy_elsewhere_gives_identical_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = DATA / "ardupilot_autotest_DO_CHANGE_SPEED_mission.txt"
    crlf = tmp_path / "deep" / "dir" / "m.waypoints"
    crlf.parent.mkdir(parents=True)
    crlf.write_bytes(src.read_bytes().replace(b"\n", b"\r\n"))
    rc1, a = check_json(capsys, "--mission", str(src))
    rc2, b = check_json(capsys, "--mission", str(crlf))
    assert rc1 == rc2 == 0 and a == b
    capped = [w for w in a["warnings"] if "capped" in w["message"]]
    assert len(capped) == 4  # three capped speeds (15, 10, 17 m/s > 5 m/s) + the last leg's 17
    # and the paper's end: the prediction arrives at the last waypoint at v-bar and overshoots it
    assert [w["message"] for w in a["warnings"] if w not in capped] == [
        m for m in (w["message"] for w in a["warnings"]) if "overshoots the last waypoint" in m]
    assert a["end_action"] == "rtl" and a["speed_mps"] == [3.0, 5.0, 5.0, 5.0, 5.0]
    # takeoff point straight above the start, at 20 m
    assert a["waypoints_ned"][0] == pytest.approx([0.0, 0.0, -20.0], abs=1e-9)
    assert a["kinds"][0] == "takeoff"


@pytest.mark.parametrize(
    "name",
    [
        "4belito_uav-cyber-sim_mission.waypoints",
        "FlightLabsUNSW_uas_lol_mission.waypoints",
        "kuyash71_Lemniscate_mission.waypoints",
    ],
)
def test_real_missions_are_flyable(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc, doc = check_json(capsys, "--mission", str(DATA / name))
    assert rc == 0 and doc["problems"] == []


def test_real_files_that_cannot_be_flown(capsys: pytest.CaptureFixture[str]) -> None:
    # AMSL waypoints at 100 m with home at 133.7 m AMSL: 33.7 m underground
    rc, doc = check_json(capsys, "--mission", str(DATA / "tj-uav_GroundStation_test.waypoints"))
    assert rc == 1 and {p["line"] for p in doc["problems"]} == {3, 4, 5, 6}
    assert "33.7 m below" in doc["problems"][0]["message"]
    rc, doc = check_json(capsys, "--mission", str(DATA / "nxxvaa_fence_test_mission.waypoints"))
    assert rc == 1 and "--fence" in doc["problems"][0]["message"]


def test_origin_with_space_and_equals_and_fence(capsys: pytest.CaptureFixture[str]) -> None:
    m = str(DATA / "FlightLabsUNSW_uas_lol_mission.waypoints")
    rc1, a = check_json(capsys, "--mission", m, "--origin", "-35.363261,149.165235,584")
    rc2, b = check_json(capsys, "--mission", m, "--origin=-35.363261,149.165235,584")
    _, c = check_json(capsys, "--mission", m)
    assert rc1 == rc2 == 0 and a == b
    np.testing.assert_allclose(a["waypoints_ned"], c["waypoints_ned"], atol=1e-9)  # same as the home row
    # a different origin moves every waypoint by the same offset
    _, d = check_json(capsys, "--mission", m, "--origin", "-35.363161,149.165235,574")
    shift = np.array(d["waypoints_ned"]) - np.array(a["waypoints_ned"])
    np.testing.assert_allclose(shift, np.tile(shift[0], (len(shift), 1)), atol=0.01)
    # 1e-4 deg further north: every waypoint 11.1 m further south; relative altitudes follow home = origin
    assert shift[0][0] == pytest.approx(-11.09, abs=0.05) and shift[0][2] == pytest.approx(0.0, abs=0.01)
    # the real fence (around the Canberra SITL field) gives the position box; waypoints are inside it
    rc, e = check_json(capsys, "--mission", m, "--fence", str(DATA / "nxxvaa_fence_test_mission.waypoints"))
    assert rc == 0 and any(w["file"] == "fence" for w in e["warnings"])
    lo, hi = np.array(e["position_box_ned"]["lo"]), np.array(e["position_box_ned"]["hi"])
    assert np.all(np.array(e["waypoints_ned"])[:, :2] > lo[:2]) and np.all(
        np.array(e["waypoints_ned"])[:, :2] < hi[:2]
    )


def _write(p: Path, text: str) -> str:
    p.write_text(text)
    return str(p)


def test_obstacle_problems_are_found(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    obs = _write(
        tmp_path / "o.yaml",
        """
obstacles:
  - name: on_w2
    box: {min_ned: [12, 0.5, -2], max_ned: [13, 1.5, 0]}
  - name: across_leg3
    box: {min_ned: [5, 12, -2], max_ned: [6, 14, 0]}
  - name: near_w1
    box: {min_ned: [1.2, 0, -2], max_ned: [2, 2, 0]}
    margin_m: 0.3
""",
    )
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs)
    assert rc == 1
    msgs = [(p["line"], p["message"]) for p in doc["problems"]]
    assert (4, "waypoint 2 (12.50, 1.00, -1.00) is inside obstacle 'on_w2' (0.50 m deep)") in msgs
    assert any(
        line == 6 and "waypoint 3 to waypoint 4 passes through obstacle 'across_leg3'" in m
        for line, m in msgs
    )
    assert any(
        line == 3 and "closer to obstacle 'near_w1' than its safety margin of 0.3 m" in m for line, m in msgs
    )
    # the margin is applied in the JSON: near_w1's min N face moved from 1.2 to 0.9
    near = next(o for o in doc["obstacles"] if o["name"] == "near_w1")
    row = near["A"].index([-1.0, -0.0, -0.0])
    assert near["b"][row] == pytest.approx(-0.9)


def test_outside_the_configured_box(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _write(tmp_path / "c.yaml", "guidance:\n  r_min_ned: [-5, -5, -4]\n  r_max_ned: [10, 30, 5]\n")
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--config", cfg)
    assert rc == 1 and [p["line"] for p in doc["problems"]] == [4, 5]
    assert "outside the position box" in doc["problems"][0]["message"]


def test_exit_2_for_unreadable_input_never_a_traceback(tmp_path: Path) -> None:
    plan = _write(tmp_path / "m.plan", '{"fileType": "Plan"}')
    bad_obs = _write(tmp_path / "o.yaml", "obstacles:\n  - name: x\n    box: {min_ned: [0, 0, 0]}\n")
    cases = [
        ("--mission", plan),
        ("--mission", str(tmp_path / "missing.waypoints")),
        ("--mission", str(PAPER), "--obstacles", bad_obs),
        ("--mission", str(PAPER), "--origin", "-35.3,abc,584"),
        ("--mission", str(PAPER), "--origin", "-95,149,584"),
    ]
    for args in cases:
        r = run(*args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and r.stderr.strip()
    r = run("--mission", plan, "--json")
    err = json.loads(r.stdout)["error"]
    assert r.returncode == 2 and err.startswith("mission:1: 'version' is missing")
    assert str(tmp_path) not in err
    assert f"{plan}:1:" in r.stderr
    r = run("--mission", str(PAPER), "--obstacles", bad_obs, "--json")
    err = json.loads(r.stdout)["error"]
    assert err == "obstacles:3: obstacles.0.box.max_ned (obstacle 'x'): Field required", err
    r = run("--mission", str(tmp_path / "missing.waypoints"), "--json")
    assert str(tmp_path) not in r.stdout and "missing" not in r.stdout and "mission" in r.stdout
    r = run("--mission", str(PAPER), "--obstacles", bad_obs)
    assert f"{bad_obs}:3: obstacles.0.box.max_ned (obstacle 'x'): Field required" in r.stderr


def test_human_report_and_exit_1(tmp_path: Path) -> None:
    m = _write(
        tmp_path / "j.waypoints",
        "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t-35.36\t149.16\t584\t1\n"
        "1\t0\t3\t16\t0\t0\t0\t0\t-35.3601\t149.16\t10\t1\n2\t0\t0\t177\t1\t2\t0\t0\t0\t0\t0\t1\n",
    )
    r = run("--mission", m)
    assert r.returncode == 1
    assert f"{m}:4: DO_JUMP (177): jumps cannot be flown" in r.stdout
    assert "NOT FLYABLE" in r.stdout and "Traceback" not in r.stderr


def test_segment_geometry_helpers() -> None:
    box = Polytope.box([0, 0, 0], [1, 1, 1])
    assert segment_enters(box, [-1, 0.5, 0.5], [2, 0.5, 0.5])
    assert not segment_enters(box, [-1, 1.0, 0.5], [2, 1.0, 0.5])  # along a face: not the interior
    assert not segment_enters(box, [-1, 0.5, 0.5], [-0.1, 0.5, 0.5])
    # diagonal past a corner: misses the box, but no face has both ends outside
    a, b = [-0.5, 0.4, 0.5], [0.4, -0.5, 0.5]
    assert not segment_enters(box, a, b) and separating_face(box, a, b) is None
    assert separating_face(box, [-1, 0, 0], [-1, 5, 5]) is not None


def test_service_config_supplies_files_margin_and_speed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shutil.copy(PAPER, tmp_path / "p.waypoints")
    shutil.copy(PAPER_OBS, tmp_path / "o.yaml")
    cfg = _write(
        tmp_path / "service.yaml",
        "link: {connection: 'udpout:127.0.0.1:14550'}\n"
        "mission: {file: p.waypoints, obstacles: o.yaml, box_margin_m: 2.0, max_speed_mps: 1.5}\n"
        "guidance: {speed_mps: 3.0}\n",
    )
    rc, doc = check_json(capsys, "--config", cfg)
    assert rc == 0 and len(doc["obstacles"]) == 4
    assert doc["speed_mps"] == [1.5] * 4  # capped at the configured maximum, with warnings
    np.testing.assert_allclose(doc["position_box_ned"]["lo"], [-2.0, -2.0, -3.0], atol=1e-3)
    # the command line wins over the config
    rc, doc = check_json(capsys, "--config", cfg, "--box-margin", "4")
    np.testing.assert_allclose(doc["position_box_ned"]["lo"], [-4.0, -4.0, -5.0], atol=1e-3)
    bad = _write(tmp_path / "bad.yaml", "mission: {file: p.waypoints, box_margin_m: -1}\n")
    assert cli_main(["check", "--config", bad]) == 2
    assert "mission.box_margin_m" in capsys.readouterr().err
    bad = _write(tmp_path / "bad2.yaml", "guidance: {speed_mps: fast}\n")
    assert cli_main(["check", "--mission", str(PAPER), "--config", bad]) == 2
    assert "speed_mps" in capsys.readouterr().err


def test_perceived_obstacle_without_a_separating_face_warns_and_the_flight_stalls(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the first leg, start (0, 0, 0) -> w1 (1, 1, -1), passes 0.14 m from this box's vertical edge at
    # (0.6, 0.4): it misses the box, but no face has both ends outside (start: only N <= 0.6; w1: only E >= 0.4)  # noqa: E501
    obs = _write(
        tmp_path / "o.yaml",
        "obstacles:\n  - name: corner\n    box: {min_ned: [0.6, -1.0, -3.0], max_ned: [2.0, 0.4, 0.5]}\n",
    )
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs)
    hits = [w for w in doc["warnings"] if "no face of it has both waypoints outside" in w["message"]]
    assert len(hits) == 1 and hits[0]["line"] == 3 and "the start point to waypoint 1" in hits[0]["message"]
    # and the flight shows what that means: the fallback face (the one the vehicle is furthest
    # outside of, N <= 0.6) holds the vehicle on the start's side, short of w1 (N = 1) for ever
    assert rc == 1
    assert any("does not reach waypoint 1" in p["message"] for p in doc["problems"]), doc["problems"]
    # the recommended profile's planner routes the leg around the corner instead: flyable
    cfg = _write(tmp_path / "rec.yaml", "guidance: {profile: recommended}\n")
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs, "--config", cfg)
    assert rc == 0, doc["problems"]
    assert any(w["inserted"] for w in doc["planned_waypoints_ned"])
    assert all(not o["entered"] for o in doc["prediction"]["obstacles"])


def test_docs_obstacle_example_loads() -> None:
    """The obstacle file example of docs/missions.md (it moved there from the README) loads; it declares
    frame: mission_home, so it is placed with a mission home row (here all three points coincide)."""
    from mavguide.files.frames import Frames
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import parse_obstacles

    doc = (Path(__file__).resolve().parents[2] / "docs" / "missions.md").read_text()
    section = doc[doc.index("## Obstacles") :]
    start = section.index("```yaml") + len("```yaml")
    frames = Frames.coincident(GeoPoint(-35.363261, 149.165230, 584.0))
    obs = parse_obstacles(section[start : section.index("```", start)], "docs/missions.md", frames=frames,
                          box_top_d=-20.0)
    assert [o.name for o in obs] == ["tower", "hangar", "ramp"]


def test_origin_needed_only_for_global_positions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    local = _write(
        tmp_path / "local.waypoints",
        "QGC WPL 110\n1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1\n2\t0\t0\t178\t1\t2\t0\t0\t0\t0\t0\t1\n"
        "3\t0\t1\t16\t0\t0\t0\t0\t4\t-2\t-5\t1\n",
    )
    rc, doc = check_json(capsys, "--mission", local)
    assert rc == 0 and doc["origin"] is None
    assert doc["waypoints_ned"] == [[0.0, 0.0, -5.0], [4.0, -2.0, -5.0]]
    glob = _write(tmp_path / "g.waypoints", "QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t-35.36\t149.16\t5\t1\n")
    assert cli_main(["check", "--mission", glob]) == 2
    assert "give --origin" in capsys.readouterr().err
    rc, doc = check_json(capsys, "--mission", glob, "--origin", "-35.36,149.16,500")
    assert rc == 0 and doc["waypoints_ned"][0] == pytest.approx([0.0, 0.0, -5.0], abs=1e-6)


def test_geodesy_option_ardupilot_model(capsys: pytest.CaptureFixture[str]) -> None:
    import math

    m = str(DATA / "FlightLabsUNSW_uas_lol_mission.waypoints")
    rc, doc = check_json(capsys, "--mission", m, "--geodesy", "ardupilot")
    assert rc == 0
    # ArduPilot's Location::get_distance_NE: sphere of 6378100 m, cos of the mean latitude; flat altitude
    lat0, lon0, lat1, lon1 = -35.363261, 149.165235, -35.362736, 149.164778
    k = 6378100.0 * math.pi / 180
    n = (lat1 - lat0) * k
    e = (lon1 - lon0) * k * math.cos(math.radians((lat0 + lat1) / 2))
    assert doc["waypoints_ned"][0] == pytest.approx([n, e, -100.0], abs=1e-6)
    _, w = check_json(capsys, "--mission", m)
    assert abs(w["waypoints_ned"][0][0] - n) == pytest.approx(0.0034 * abs(n), rel=0.2)  # ~0.3 % apart


# -- the flight prediction (issue 10) -----------------------------------------------------------------
CORNERS = """frame: mission_home
margin_m: 0.0
obstacles:
  - name: beyond_w2
    box: {min_ned: [13.5, -1.0, -3.0], max_ned: [15.5, 3.0, 0.0]}
  - name: beyond_w3
    box: {min_ned: [10.5, 14.0, -3.0], max_ned: [14.5, 16.0, 0.0]}
"""


def test_check_predicts_the_paper_mission(capsys: pytest.CaptureFixture[str]) -> None:
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", str(PAPER_OBS), "--start", "1,1,-1")
    assert rc == 0 and doc["flyable"] is True
    pr = doc["prediction"]
    assert pr["completed"] is True and pr["response_lag_s"] == 0.15 and pr["problems"] == []
    assert pr["start_ned"] == pytest.approx([1, 1, -1], abs=0.01)
    by = {o["name"]: o for o in pr["obstacles"]}
    assert list(by) == ["wall_leg1", "corner_w2", "corner_w3", "pillar"]
    assert by["wall_leg1"]["closest_m"] == pytest.approx(1.0, abs=0.1) and not by["wall_leg1"]["entered"]
    assert all(o["closest_m"] > 0.5 and o["depth_m"] == 0 for o in pr["obstacles"])
    assert [w["index"] for w in pr["waypoints"]] == [0, 1, 2, 3]
    assert all(w["reached"] for w in pr["waypoints"])
    assert 15.0 < pr["mission_time_s"] < 25.0
    planned = doc["planned_waypoints_ned"]
    assert [p["inserted"] for p in planned] == [False] * 4
    assert [p["source_index"] for p in planned] == [0, 1, 2, 3]
    np.testing.assert_allclose([p["ned"] for p in planned], doc["waypoints_ned"])
    # from the ground at the origin the MPC takes over at (0, 0, -1), 1.4 m diagonally from w1
    _, doc0 = check_json(capsys, "--mission", str(PAPER), "--obstacles", str(PAPER_OBS))
    assert doc0["prediction"]["start_ned"] == pytest.approx([0, 0, -1], abs=0.01)


def test_check_corner_layout_is_not_flyable_and_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    obs = _write(tmp_path / "corners.yaml", CORNERS)
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs)
    assert rc == 1 and doc["flyable"] is False
    pr = doc["prediction"]
    assert pr["obstacles"][0]["name"] == "beyond_w2" and pr["obstacles"][0]["entered"] is True
    assert pr["obstacles"][0]["closest_m"] == 0 and pr["obstacles"][0]["depth_m"] > 0.3
    msgs = [p["message"] for p in doc["problems"]]
    assert msgs == pr["problems"]
    assert "the predicted flight enters obstacle 'beyond_w2'" in msgs[0] and "after waypoint 2" in msgs[0]
    assert "a stop needs" in msgs[0] and "m ahead" in msgs[0]
    # the text report: the tables and the verdict; exit status 1
    rc_text = cli_main(["check", "--mission", str(PAPER), "--obstacles", obs])
    out = capsys.readouterr().out
    assert rc_text == 1
    assert "prediction (design model, 0.15 s response lag, from rest at (0.00, 0.00, -1.00))" in out
    assert "ENTERED" in out and "overshoot m" in out and "NOT FLYABLE" in out
    assert "enters obstacle 'beyond_w2'" in out
    # --no-predict: the geometry alone finds nothing
    rc, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs, "--no-predict")
    assert rc == 0 and doc["prediction"] is None and doc["flyable"] is True
    rc_text = cli_main(["check", "--mission", str(PAPER), "--obstacles", obs, "--no-predict"])
    assert rc_text == 0 and "prediction: skipped (--no-predict)" in capsys.readouterr().out


def test_check_prediction_flies_the_given_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    obs = _write(tmp_path / "corners.yaml", CORNERS)
    cfg = _write(tmp_path / "g.yaml", "profile: recommended\n")
    _, doc = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs, "--config", cfg)
    pr = doc["prediction"]
    assert pr is not None
    # the recommended profile (vehicle limits, braking perception, decelerated approach) keeps out
    assert not any(o["entered"] for o in pr["obstacles"])
    cfg2 = _write(tmp_path / "lag.yaml", "response_lag_s: 0.0\n")
    _, doc2 = check_json(capsys, "--mission", str(PAPER), "--obstacles", obs, "--config", cfg2)
    assert doc2["prediction"]["response_lag_s"] == 0.0


def test_check_json_is_deterministic_and_skips_the_prediction_after_problems(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ("--mission", str(PAPER), "--obstacles", str(PAPER_OBS))
    r1, r2 = run(*args, "--json"), run(*args, "--json")
    assert r1.stdout == r2.stdout and r1.stdout.count("\n") == 1
    assert str(PAPER.parent) not in r1.stdout
    # a waypoint inside an obstacle: a problem of the plan, so no prediction
    inside = _write(tmp_path / "in.yaml", "frame: mission_home\nobstacles:\n  - name: b\n"
                    "    box: {min_ned: [0.5, 0.5, -2.0], max_ned: [1.5, 1.5, 0.0]}\n")
    rc, doc = check_json(capsys, *args[:2], "--obstacles", inside)
    assert rc == 1 and doc["prediction"] is None and doc["planned_waypoints_ned"]
