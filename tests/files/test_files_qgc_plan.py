"""QGroundControl .plan files (issue 11, part 2): real files, the same plan as a Mission Planner file,
refusals with their JSON path, the geofence, `mavguide check` end to end, fuzzing.

Expected values are read from the files by hand (line numbers with an editor / grep), not from the
loader.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavguide.config import ConfigError, GuidanceConfig
from mavguide.files import bundled_path
from mavguide.files.fence import CIRCLE_SIDES, load_fence, plan_has_fence
from mavguide.files.geodesy import GeoPoint, geodetic_to_ned
from mavguide.files.mission import MissionError, Problem, format_problem, load_mission
from mavguide.files.plan import plan_mission
from mavguide.files.qgc_plan import parse_plan_fence, parse_plan_mission

QGC = Path(__file__).parent / "data" / "qgc"
UAVF = QGC / "uci-uav-forge_uavf_mission.plan"
HKU = QGC / "asd65241_HKU-UAS-obstacle-avoidance_mission.plan"
SURVEY = QGC / "ken-hsu_pathplanning_cc3.plan"
CMAC = QGC / "xidian-uav_cptool_mission.plan"
QGC_TEST = QGC / "qgroundcontrol_test_plans_ArduPilotSITL-ArduCopter.plan"
OLD_FENCE = QGC / "DroneIcarus_LaTuqueEasyToPlan.plan"
PAPER_PLAN = QGC / "paper_by_hand.plan"
PAPER = bundled_path("paper.waypoints")


def _error(path: Path | str, text: str | None = None) -> MissionError:
    with pytest.raises(MissionError) as ei:
        if text is None:
            load_mission(path)
        else:
            parse_plan_mission(text, path)
    return ei.value


def _write(tmp_path: Path, doc: Any, name: str = "p.plan") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(doc, indent=4))
    return p


# -- real files ------------------------------------------------------------------------------------


def test_simple_waypoints_file_loads_as_a_mission_planner_file_would() -> None:
    m = load_mission(UAVF)
    assert m.home is not None
    h = m.home
    assert (h.frame, h.command, h.x, h.y, h.z, h.line) == (0, 16, 47.397742, 8.545594, 488.0, 131)
    assert h.json_path == "mission.plannedHomePosition"
    assert [it.command for it in m.items] == [22, 16, 16, 16, 16, 21]
    assert [it.seq for it in m.items] == [1, 2, 3, 4, 5, 6]
    assert all(it.frame == 3 for it in m.items)
    assert [it.line for it in m.items] == [16, 35, 54, 73, 92, 111]  # each item's "{"
    assert [it.z for it in m.items] == [5, 3, 4, 5, 3, 0]
    first, last = m.items[0], m.items[-1]
    assert (first.x, first.y) == (47.39773941040039, 8.5455904006958)
    assert (last.x, last.y) == (47.39773941040039, 8.545591354370117)
    assert first.param4 == 0.0  # null (QGroundControl's NaN yaw) -> 0, as a Mission Planner file holds it
    assert m.items[2].json_path == "mission.items[2]" and m.warnings == ()


def test_the_cmac_file_flies_through_plan_mission() -> None:
    m = load_mission(CMAC)
    assert m.home is not None
    assert (m.home.x, m.home.y, m.home.z) == (-35.362758, 149.165135, 583.9634032000092)
    assert len(m.items) == 16 and [it.command for it in m.items] == [16] * 15 + [21]
    home = GeoPoint(m.home.x, m.home.y, m.home.z)
    plan = plan_mission(m, origin=home, home=home, start_ned=np.zeros(3), config=GuidanceConfig())
    assert plan.problems == ()
    # the first waypoint: -35.3629088, 149.1643086 at 3 m above home
    expected = geodetic_to_ned(-35.3629088, 149.1643086, m.home.z + 3, home)
    np.testing.assert_allclose(plan.waypoints_ned[0], expected, atol=1e-6)
    assert plan.lines[0] == 17 and plan.end_action == "land"


def test_geofence_file_circles_and_polygon() -> None:
    fence = parse_plan_fence(HKU.read_text(), HKU)
    polys = [a for a in fence.areas if not a.is_circle]
    circles = [a for a in fence.areas if a.is_circle]
    assert len(polys) == 1 and polys[0].inclusion and len(polys[0].vertices) == 12
    assert polys[0].vertices[0] == (38.15055282350992, -76.43534998597143)
    assert polys[0].json_path == "geoFence.polygons[0]" and polys[0].line == 73
    assert [a.inclusion for a in circles] == [False] * 6
    radii = [50.06215989965696, 107.58832178958512, 123.34759739539565, 92.52615756585584,
             61.94862638216938, 67.43597169602937]
    assert [a.radius_m for a in circles] == radii
    assert circles[0].center == (38.14951415994524, -76.43285447996581)
    assert [a.line for a in circles] == [5, 16, 27, 38, 49, 60]
    assert plan_has_fence(HKU)


def test_geofence_as_fence_obstacles_and_inclusion_box() -> None:
    home = GeoPoint(38.14479831252449, -76.42773638527646, 0.0)
    fs = load_fence(HKU, origin=home, d_range=(-60.0, 1.0), margin_m=0.5)
    assert len(fs.obstacles) == 6  # the exclusion circles
    first = fs.obstacles[0]
    assert first.name == "exclusion circle (geoFence.circles[0], line 5)" and first.line == 5
    c = geodetic_to_ned(38.14951415994524, -76.43285447996581, 0.0, home)
    r = 50.06215989965696
    # the disc's edge is inside the 16-gon (with the margin), its circumscribed corners are not far out
    edge = np.array([c[0] + r * math.cos(0.3), c[1] + r * math.sin(0.3), -10.0])
    assert first.polytope.contains(edge)
    corner_out = np.array([c[0] + (r / math.cos(math.pi / CIRCLE_SIDES) + 0.6), c[1], -10.0])
    assert not first.polytope.contains(corner_out)
    assert fs.inclusion_box_ned is not None
    lo, hi = fs.inclusion_box_ned
    lats = [38.15055282350992, 38.15199348039473, 38.15176869669868, 38.14662125475105, 38.146199578657296,
            38.147619603846316, 38.14521185585138, 38.14054239301168, 38.1404780179869, 38.143450530960266,
            38.14482096029365, 38.147592581505734]
    lons = [-76.43534998597143, -76.43152545671458, -76.42849155210604, -76.42837496659031,
            -76.42667168280622, -76.42274064242919, -76.4213659116613, -76.42546241446978,
            -76.43275161929854, -76.43466095609621, -76.43263784041704, -76.4323891741666]
    ne = np.array([geodetic_to_ned(la, lo_, 0.0, home)[:2] for la, lo_ in zip(lats, lons, strict=True)])
    np.testing.assert_allclose(lo[:2], ne.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(hi[:2], ne.max(axis=0), atol=1e-6)
    assert (lo[2], hi[2]) == (-60.0, 1.0)
    assert any("geoFence.polygons[0]" in w.message and "bounding box" in w.message for w in fs.warnings)


def test_real_mission_with_unknown_command_is_refused_by_the_plan_rules_with_its_line() -> None:
    m = load_mission(HKU)
    assert len(m.items) == 16 and m.items[0].command == 530 and m.items[0].line == 136
    assert m.items[1].command == 178 and (m.items[1].param1, m.items[1].param2) == (1.0, 12.0)
    assert m.items[-1].command == 20
    home = GeoPoint(38.14479831252449, -76.42773638527646, 0.0)
    plan = plan_mission(m, origin=home, home=home, start_ned=np.zeros(3), config=GuidanceConfig())
    assert [p.line for p in plan.problems] == [136]


def test_survey_is_refused_with_its_json_path() -> None:
    err = _error(SURVEY)
    assert isinstance(err, ConfigError) and len(err.problems) == 1
    p = err.problems[0]
    assert (p.line, p.json_path) == (51, "mission.items[2]")
    assert "survey (ComplexItem) is not read" in p.message
    assert str(err).startswith(f"{SURVEY}:51: mission.items[2]: survey")


def test_null_terrain_altitude_is_refused_with_the_param_path() -> None:
    err = _error(QGC_TEST)
    assert [(p.line, p.json_path) for p in err.problems] == [(122, "mission.items[5].params[6]")]
    assert "NAV_WAYPOINT (16): the altitude is null" in err.problems[0].message


def test_old_version_1_geofence() -> None:
    m = load_mission(OLD_FENCE)  # the mission of this file is fine
    assert [it.command for it in m.items] == [22, 16]
    assert not plan_has_fence(OLD_FENCE)  # "polygon": [] in a version 1 geoFence
    with pytest.raises(MissionError, match="geofence is empty"):
        load_fence(OLD_FENCE, origin=GeoPoint(47.70528263617686, -72.80492157000002, 50.0))


def test_old_version_1_geofence_with_a_polygon_is_refused_not_dropped(tmp_path: Path) -> None:
    doc = json.loads(OLD_FENCE.read_text())
    doc["geoFence"]["polygon"] = [[47.705, -72.805], [47.706, -72.805], [47.706, -72.804]]
    p = _write(tmp_path, doc)
    assert plan_has_fence(p)
    with pytest.raises(MissionError) as ei:
        load_fence(p, origin=GeoPoint(47.705, -72.805, 50.0))
    assert ei.value.problems[0].json_path == "geoFence.version"
    assert "QGroundControl itself no longer reads" in str(ei.value)


def test_plan_without_geofence_given_as_a_fence(tmp_path: Path) -> None:
    origin = GeoPoint(47.397742, 8.545594, 488.0)
    with pytest.raises(MissionError) as ei:
        load_fence(UAVF, origin=origin)
    assert str(ei.value) == f"{UAVF}:3: geoFence: the plan's geofence is empty (no polygons, no circles)"
    doc = json.loads(UAVF.read_text())
    del doc["geoFence"]
    with pytest.raises(MissionError, match=r"geoFence: the plan has no geofence"):
        load_fence(_write(tmp_path, doc), origin=origin)
    assert not plan_has_fence(UAVF) and not plan_has_fence(PAPER)


# -- the same plan as the bundled Mission Planner file ---------------------------------------------


def test_paper_plan_by_hand_gives_the_waypoints_of_paper_waypoints() -> None:
    wpl, qgc = load_mission(PAPER), load_mission(PAPER_PLAN)
    assert wpl.home is not None and qgc.home is not None
    fields = ("frame", "command", "x", "y", "z")
    assert [getattr(qgc.home, f) for f in fields] == [getattr(wpl.home, f) for f in fields]
    origin = GeoPoint(-35.363261, 149.16523, 584.0)
    plans = [plan_mission(m, origin=origin, home=origin, start_ned=np.array([1.0, 1.0, -1.0]),
                          config=GuidanceConfig()) for m in (wpl, qgc)]
    a, b = plans
    np.testing.assert_allclose(a.waypoints_ned, b.waypoints_ned, atol=1e-9)
    np.testing.assert_allclose(a.waypoints_ned, [[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]],
                               atol=0.01)
    assert (a.kinds, a.end_action) == (b.kinds, b.end_action)
    for name in ("radius_m", "speed_mps", "hold_s"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name))
    assert a.problems == b.problems == ()
    assert list(b.lines) == [50, 69, 88, 107]  # the lines of the items' "{" (grep -n)


def test_rally_points_are_ignored_with_a_warning() -> None:
    m = load_mission(PAPER_PLAN)
    assert len(m.warnings) == 1
    w = m.warnings[0]
    assert (w.line, w.json_path) == (136, "rallyPoints.points")
    assert w.message.startswith("2 rally points ignored")


# -- mavguide check, end to end --------------------------------------------------------------------


def _check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mavguide", "check", *args],
                          capture_output=True, text=True, timeout=120)


def test_check_a_plan_with_its_own_fence_end_to_end() -> None:
    r = _check("--mission", str(PAPER_PLAN), "--fence", str(PAPER_PLAN), "--start", "1,1,-1", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["flyable"] is True and doc["problems"] == []
    square = [[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]]
    np.testing.assert_allclose(doc["waypoints_ned"], square, atol=0.01)
    assert [o["name"] for o in doc["obstacles"]] == ["exclusion circle (geoFence.circles[0], line 5)"]
    messages = [w["message"] for w in doc["warnings"]]
    assert any(m.startswith("2 rally points ignored") for m in messages)
    # the inclusion polygon (N -10..25, E -10..25 around home, by construction) is the position box
    text = _check("--mission", str(PAPER_PLAN), "--fence", str(PAPER_PLAN), "--start", "1,1,-1")
    assert "position box (the inclusion fence): N [-10.00, 25.00]  E [-10.00, 25.00]" in text.stdout
    assert f"{PAPER_PLAN}:136: rallyPoints.points: 2 rally points ignored" in text.stdout


def test_check_takes_a_plans_own_fence_without_being_told_and_says_so() -> None:
    """The same .plan given only as --mission: its geofence is the flight's fence all the same (a
    .plan holds mission and fence together), with a warning saying so."""
    r = _check("--mission", str(PAPER_PLAN), "--start", "1,1,-1", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [o["name"] for o in doc["obstacles"]] == ["exclusion circle (geoFence.circles[0], line 5)"]
    assert any(w["message"] == f"the geofence of {PAPER_PLAN} is used" for w in doc["warnings"])


def test_the_plan_rules_name_the_json_path_of_the_item() -> None:
    """The HKU file's first item is a command 530 that plan.py refuses: the problem names
    mission.items[0] as well as the item's line 136."""
    m = load_mission(HKU)
    home = GeoPoint(38.14479831252449, -76.42773638527646, 0.0)
    plan = plan_mission(m, origin=home, home=home, start_ned=np.zeros(3), config=GuidanceConfig())
    assert [(p.line, p.json_path) for p in plan.problems] == [(136, "mission.items[0]")]
    assert format_problem(HKU, plan.problems[0]).startswith(f"{HKU}:136: mission.items[0]: ")


def test_the_service_flies_a_plans_own_fence() -> None:
    """prepare_flight on the hand-made paper .plan: its inclusion polygon is the position box and its
    exclusion circle an obstacle, with no mission.fence given."""
    from mavguide.service.config import ServiceConfig
    from mavguide.service.plan import prepare_flight

    cfg = ServiceConfig(mission={"file": str(PAPER_PLAN)})
    home = (-35.363261, 149.16523, 584.0)
    s = prepare_flight(cfg, origin=home, home=home, start_ned=np.zeros(3), hover_throttle=0.39, landed=True)
    assert s.obstacle_names == ["exclusion circle (geoFence.circles[0], line 5)"]
    lo, hi = s.guidance_config.r_min_ned, s.guidance_config.r_max_ned
    assert (lo[0], lo[1], hi[0], hi[1]) == pytest.approx((-10.0, -10.0, 25.0, 25.0), abs=0.01)
    assert any("geofence of" in line for line in s.info)


def test_check_json_names_the_json_path_of_a_plan_problem() -> None:
    r = _check("--mission", str(HKU), "--fence", str(HKU), "--json")
    assert r.returncode == 1
    doc = json.loads(r.stdout)
    assert {"line": 136, "json_path": "mission.items[0]"}.items() <= doc["problems"][0].items()


def test_check_refuses_the_real_unflyable_plan_with_lines() -> None:
    r = _check("--mission", str(HKU), "--fence", str(HKU))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"{HKU}:136: mission.items[0]: command 530" in r.stdout
    assert "exclusion circle (geoFence.circles[5], line 60)" in r.stdout


def test_check_unreadable_plans_exit_2_with_path_and_json_path() -> None:
    r = _check("--mission", str(SURVEY))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith(f"{SURVEY}:51: mission.items[2]: survey (ComplexItem)")


# -- small cases -----------------------------------------------------------------------------------


def _plan(items: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": 3, "items": items,
                        "plannedHomePosition": [-35.363261, 149.16523, 584]}, **extra}


def _wp(lat: float = -35.3632, lon: float = 149.1653, alt: float | None = 10.0, **kw: Any) -> dict[str, Any]:
    return {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
            "params": [0, 0, 0, None, lat, lon, alt], **kw}


def test_every_complex_item_is_refused_and_every_problem_listed() -> None:
    items = [_wp(), {"type": "ComplexItem", "complexItemType": "CorridorScan"},
             {"type": "ComplexItem", "complexItemType": "StructureScan"}, _wp(lat=95.0),
             {"type": "Waypoint"}, _wp(alt=None)]
    err = _error("x.plan", json.dumps(_plan(items), indent=4))
    assert [p.json_path for p in err.problems] == [
        "mission.items[1]", "mission.items[2]", "mission.items[3].params[4]", "mission.items[4].type",
        "mission.items[5].params[6]",
    ]
    assert "corridor scan (ComplexItem)" in err.problems[0].message
    assert "structure scan (ComplexItem)" in err.problems[1].message
    assert "latitude 95.0 is outside [-90, 90] degrees" in err.problems[2].message
    lines = str(err).splitlines()
    assert len(lines) == 5 and all(ln.startswith("x.plan:") for ln in lines)


def test_do_jump_target_is_the_item_number_as_in_a_waypoint_file() -> None:
    jump = {"type": "SimpleItem", "command": 177, "frame": 2, "autoContinue": True, "doJumpId": 3,
            "params": [1, 2, 0, 0, 0, 0, 0]}
    m = parse_plan_mission(json.dumps(_plan([_wp(doJumpId=7), _wp(doJumpId=1), jump])), "j.plan")
    assert (m.items[2].param1, m.items[2].param2) == (2.0, 2.0)  # doJumpId 1 is the 2nd item: number 2
    jump["params"] = [9, 2, 0, 0, 0, 0, 0]
    err = _error("j.plan", json.dumps(_plan([_wp(), jump])))
    assert err.problems[0].json_path == "mission.items[1].params[0]"
    assert "doJumpId 9" in err.problems[0].message


def test_older_item_form_with_coordinate() -> None:
    old = {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": False,
           "params": [2, 0, 0, 0], "coordinate": [-35.3631, 149.1654, 12]}
    m = parse_plan_mission(json.dumps(_plan([old])), "o.plan")
    it = m.items[0]
    assert (it.param1, it.x, it.y, it.z, it.autocontinue) == (2.0, -35.3631, 149.1654, 12.0, 0)


def test_invalid_json_names_line_and_column_whatever_the_line_endings() -> None:
    text = '{\n  "fileType": "Plan",\n  "version": 1,\n  "mission": {"items": [}\n}\n'
    for nl in ("\n", "\r\n", "\r"):
        err = _error("b.plan", text.replace("\n", nl))
        assert err.problems[0].line == 4
        assert str(err) == "b.plan:4: invalid JSON: Expecting value (line 4, column 25)"


@pytest.mark.parametrize(
    "doc, path, words",
    [
        ([1, 2], None, "got a list"),
        ({"fileType": "Mission", "version": 1}, "fileType", 'expected "fileType": "Plan"'),
        ({"fileType": "Plan", "version": 2}, "version", "only version 1"),
        ({"fileType": "Plan", "version": 1}, None, "'mission' is missing"),
        ({"fileType": "Plan", "version": 1, "mission": {"version": 1, "items": []}}, "mission.version",
         "only version 2"),
        (_plan([_wp()]) | {"mission": _plan([])["mission"] | {"plannedHomePosition": [1, 2]}},
         "mission.plannedHomePosition", "got 2 values"),
        (_plan([_wp() | {"params": [0, 0, 0]}]), "mission.items[0].params", "expected 7 params"),
        (_plan([_wp() | {"command": 16.5}]), "mission.items[0].command", "whole number"),
        (_plan([_wp() | {"frame": True}]), "mission.items[0].frame", "expected a number, got a boolean"),
        (_plan([_wp() | {"autoContinue": 1}]), "mission.items[0].autoContinue", "expected true or false"),
        (_plan([_wp(lat=1e12)]), "mission.items[0].params[4]", "out of range"),
    ],
)
def test_structural_problems_name_their_json_path(doc: Any, path: str | None, words: str) -> None:
    err = _error("s.plan", json.dumps(doc, indent=2))
    assert err.problems[0].json_path == path and words in err.problems[0].message, str(err)


def test_nan_literal_and_empty_mission() -> None:
    err = _error("n.plan", json.dumps(_plan([_wp()])).replace("149.1653", "NaN"))
    assert err.problems[0].json_path == "mission.items[0].params[5]" and "NaN" in err.problems[0].message
    m = parse_plan_mission(json.dumps(_plan([])), "e.plan")
    assert m.items == () and m.home is not None


def test_format_problem_with_and_without_a_json_path() -> None:
    with_line = Problem(3, "bad", json_path="mission.items[0]")
    assert format_problem("f.plan", with_line) == "f.plan:3: mission.items[0]: bad"
    assert format_problem("f.plan", Problem(None, "bad", json_path="geoFence")) == "f.plan: geoFence: bad"
    assert format_problem("f.waypoints", Problem(3, "bad")) == "f.waypoints:3: bad"
    assert format_problem("f.waypoints", Problem(None, "bad")) == "f.waypoints: bad"


def test_json_text_without_the_plan_suffix_is_read_as_a_plan(tmp_path: Path) -> None:
    p = tmp_path / "mission.json"
    p.write_text(PAPER_PLAN.read_text())
    assert len(load_mission(p).items) == 4


# -- fuzzing ---------------------------------------------------------------------------------------

_VALID = PAPER_PLAN.read_text()
_DOC = json.loads(_VALID)
_JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=True)
    | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=8,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


_ALL_PATHS = _paths(_DOC)


def _loaded_or_mission_error(text: str) -> None:
    try:
        m = parse_plan_mission(text, "f.plan")
    except MissionError as e:  # anything else (a traceback) fails the test
        assert e.problems and all(ln.startswith("f.plan") for ln in str(e).splitlines())
        n_lines = text.count("\n") + text.count("\r") + 1
        assert all(p.line is None or 1 <= p.line <= n_lines for p in e.problems)
        return
    for it in [*m.items, *([m.home] if m.home is not None else [])]:
        values = (it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z)
        assert all(math.isfinite(v) and abs(v) <= 1e9 for v in values), it
        assert 0 <= it.command <= 65535 and 0 <= it.frame <= 255


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_ALL_PATHS), _JSON_VALUES, st.booleans())
def test_fuzz_replaced_values_give_a_mission_or_a_mission_error(
    path: tuple[Any, ...], value: Any, delete: bool
) -> None:
    doc = copy.deepcopy(_DOC)
    if not path:
        doc = value
    else:
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        if delete and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = value
    _loaded_or_mission_error(json.dumps(doc, indent=4, allow_nan=True))


@settings(max_examples=250, deadline=None)
@given(st.integers(0, len(_VALID)), st.integers(0, 8), st.text(max_size=6))
def test_fuzz_mutated_text_gives_a_mission_or_a_mission_error(pos: int, cut: int, junk: str) -> None:
    _loaded_or_mission_error(_VALID[:pos] + junk + _VALID[pos + cut :])


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(_ALL_PATHS), _JSON_VALUES)
def test_fuzz_fence_gives_a_fence_or_a_mission_error(path: tuple[Any, ...], value: Any) -> None:
    doc = copy.deepcopy(_DOC)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if path:
        parent[path[-1]] = value
    try:
        fence = parse_plan_fence(json.dumps(doc, allow_nan=True), "f.plan")
    except MissionError as e:
        assert e.problems and str(e).startswith("f.plan")
        return
    for a in fence.areas:
        pts = [a.center] if a.center is not None else list(a.vertices)
        assert all(-90 <= la <= 90 and -180 <= lo <= 180 for la, lo in pts if la is not None)
        assert a.center is None or a.radius_m > 0
