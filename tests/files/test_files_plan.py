"""Mission -> flight plan: frames, takeoff, speeds, holds, end actions, refusals, the speed cap, the box."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguide.config import GuidanceConfig
from mavguide.files.geodesy import GeoPoint
from mavguide.files.mission import parse_mission
from mavguide.files.plan import FlightPlan, mission_box, plan_mission

ORIGIN = GeoPoint(-35.363261, 149.165230, 580.0)  # EKF origin
HOME = GeoPoint(-35.363261, 149.165230, 584.0)  # home 4 m above the origin (same lat/lon)
# metres per 1e-5 degree of latitude here: (M + h) * dphi on WGS-84, computed independently
_A, _E2 = 6378137.0, (1 / 298.257223563) * (2 - 1 / 298.257223563)
_S = math.sin(math.radians(ORIGIN.lat_deg))
M_PER_1E5_LAT = (_A * (1 - _E2) / (1 - _E2 * _S * _S) ** 1.5 + 580.0) * math.radians(1e-5)


def row(
    seq: int,
    cmd: int,
    frame: int = 3,
    p1: float = 0,
    p2: float = 0,
    p3: float = 0,
    p4: float = 0,
    x: float = 0.0,
    y: float = 0.0,
    z: float = 0.0,
) -> str:
    return f"{seq}\t0\t{frame}\t{cmd}\t{p1}\t{p2}\t{p3}\t{p4}\t{x}\t{y}\t{z}\t1"


def plan(*rows: str, start=(0.0, 0.0, 0.0), config: GuidanceConfig | None = None, **kw) -> FlightPlan:
    home_row = "0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.165230\t584.0\t1"
    text = "QGC WPL 110\n" + "\n".join([home_row, *rows]) + "\n"
    return plan_mission(
        parse_mission(text, "t"),
        origin=ORIGIN,
        home=HOME,
        start_ned=start,
        config=config or GuidanceConfig(),
        **kw,
    )


def test_frames_amsl_relative_and_local() -> None:
    lat = ORIGIN.lat_deg + 1e-5
    p = plan(
        row(1, 16, frame=0, x=lat, y=ORIGIN.lon_deg, z=600.0),  # AMSL: 20 m above the origin
        row(2, 16, frame=3, x=lat, y=ORIGIN.lon_deg, z=10.0),  # 10 m above home = 14 m above origin
        row(3, 16, frame=1, x=3.0, y=-2.0, z=-7.0),
    )  # local NED as is
    assert not p.problems
    np.testing.assert_allclose(p.waypoints_ned[0], [M_PER_1E5_LAT, 0.0, -20.0], atol=1e-3)
    np.testing.assert_allclose(p.waypoints_ned[1], [M_PER_1E5_LAT, 0.0, -14.0], atol=1e-3)
    np.testing.assert_allclose(p.waypoints_ned[2], [3.0, -2.0, -7.0])
    assert p.lines == (3, 4, 5) and p.end_action == "hover"


def test_lat_lon_zero_is_where_the_vehicle_is_and_takeoff_climbs_above_the_start() -> None:
    p = plan(row(1, 22, z=20.0), row(2, 16, z=15.0), start=(2.0, -3.0, 4.0))
    np.testing.assert_allclose(p.waypoints_ned, [[2.0, -3.0, -24.0], [2.0, -3.0, -19.0]], atol=1e-9)
    assert p.kinds == ("takeoff", "waypoint")


def test_takeoff_already_high_is_skipped_and_late_takeoff_refused() -> None:
    p = plan(row(1, 22, z=2.0), row(2, 16, z=15.0), start=(0.0, 0.0, -10.0))
    assert p.kinds == ("waypoint",) and "takeoff skipped" in p.warnings[0].message
    p = plan(row(1, 16, z=15.0), row(2, 22, z=20.0))
    assert p.problems and p.problems[0].line == 4 and "NAV_TAKEOFF (22)" in p.problems[0].message


def test_hold_radius_and_ignored_params() -> None:
    p = plan(row(1, 16, p1=5.0, p2=2.0, p3=1.0, p4=90.0, z=10.0), row(2, 93, p1=3.0), row(3, 16, z=10.0))
    assert p.hold_s.tolist() == [8.0, 0.0]  # 5 s hold + 3 s NAV_DELAY
    assert p.radius_m.tolist() == [2.0, 0.5]
    msgs = " ".join(w.message for w in p.warnings)
    assert "pass radius" in msgs and "yaw 90" in msgs


def test_change_speed_applies_from_the_waypoint_before_it_as_in_ardupilot() -> None:
    cfg = GuidanceConfig(radius_m=1.0)  # cap = lambda / T = 10 m/s
    p = plan(
        row(1, 178, frame=0, p1=1, p2=2.0),
        row(2, 16, z=10),
        row(3, 16, z=10, x=-35.3632, y=149.1652),
        row(4, 178, frame=0, p1=1, p2=4.0),
        row(5, 16, z=10),
        row(6, 178, frame=0, p1=0, p2=-2),
        row(7, 16, z=10),
        config=cfg,
    )
    assert p.speed_mps.tolist() == [2.0, 4.0, 3.0, 3.0]
    assert not p.problems


def test_speed_cap_lambda_over_t_and_configured_maximum() -> None:
    p = plan(row(1, 16, z=10), row(2, 178, frame=0, p1=1, p2=15.0), row(3, 16, z=10))
    # lambda = 0.5 m, T = 0.1 s: at most 5 m/s
    assert p.speed_mps.tolist() == [5.0, 5.0]
    assert len([w for w in p.warnings if "capped to 5 m/s" in w.message]) == 2
    p = plan(row(1, 16, z=10), max_speed_mps=2.0)
    assert p.speed_mps.tolist() == [2.0] and "configured maximum" in p.warnings[0].message


def test_end_actions_and_nothing_after_them() -> None:
    assert plan(row(1, 16, z=10), row(2, 20)).end_action == "rtl"
    p = plan(row(1, 16, z=10), row(2, 21))
    assert p.end_action == "land" and len(p.lines) == 1 and not p.problems
    # a LAND somewhere else first flies there at the previous altitude
    p = plan(row(1, 16, z=10), row(2, 21, x=ORIGIN.lat_deg + 1e-4, y=ORIGIN.lon_deg))
    assert p.kinds == ("waypoint", "land_approach")
    assert p.waypoints_ned[1][0] == pytest.approx(10 * M_PER_1E5_LAT, rel=1e-6)
    assert p.waypoints_ned[1][2] == pytest.approx(p.waypoints_ned[0][2])
    p = plan(row(1, 16, z=10), row(2, 21), row(3, 16, z=10), row(4, 183))
    assert [q.line for q in p.problems] == [5, 6]
    assert "comes after NAV_LAND (21) (line 4)" in p.problems[0].message


@pytest.mark.parametrize(
    "bad, words",
    [
        (row(2, 16, frame=10, z=10), "frame 10"),
        (row(2, 16, frame=4, z=10), "frame 4"),
        (row(2, 177, p1=1, p2=3), "DO_JUMP (177)"),
        (row(2, 82, z=10), "NAV_SPLINE_WAYPOINT (82)"),
        (row(2, 17, z=10), "NAV_LOITER_UNLIM (17)"),
        (row(2, 19, p1=10, z=10), "NAV_LOITER_TIME (19)"),
        (row(2, 18, z=10), "NAV_LOITER_TURNS (18)"),
        (row(2, 31, z=10), "NAV_LOITER_TO_ALT (31)"),
        (row(2, 179), "DO_SET_HOME (179)"),
        (row(2, 93, p1=-1), "NAV_DELAY (93)"),
        (row(2, 5001, p1=4), "fence"),
        (row(2, 4242), "command 4242"),
        (row(2, 16, frame=3, z=-5), "below the altitude of home"),
    ],
)
def test_refused_commands_name_line_and_command(bad: str, words: str) -> None:
    p = plan(row(1, 16, z=10), bad)
    assert not p.flyable
    assert p.problems[0].line == 4 and words in p.problems[0].message


def test_harmless_do_commands_are_skipped_with_a_warning() -> None:
    p = plan(row(1, 16, z=10), row(2, 183, p1=9, p2=1500), row(3, 203), row(4, 16, z=12))
    assert p.flyable and len(p.lines) == 2
    assert [w.line for w in p.warnings] == [4, 5]
    assert "DO_SET_SERVO (183): skipped" in p.warnings[0].message


def test_empty_mission_is_not_flyable() -> None:
    p = plan()
    assert not p.flyable and p.problems[0].line is None


def test_mission_box_includes_start_and_stops_above_the_ground() -> None:
    # N, E and the top: bounding box of waypoints and start grown by the margin (2 m); the bottom: the
    # ground not given, so the start's D (0.5, lower than the origin) is the ground, and the lowest
    # point is the default minimum height (0.5 m) above it: D = 0.5 - 0.5 = 0 (not 0.5 + 2 = 2.5)
    lo, hi = mission_box([[10.0, 5.0, -20.0], [30.0, -5.0, -10.0]], 2.0, start_ned=[-4.0, 1.0, 0.5])
    np.testing.assert_allclose(lo, [-6.0, -7.0, -22.0])
    np.testing.assert_allclose(hi, [32.0, 7.0, 0.0])
    lo, hi = mission_box([[1.0, 1.0, -1.0]], 5.0)  # default start: the origin, ground at D = 0
    np.testing.assert_allclose(lo, [-5.0, -5.0, -6.0])
    np.testing.assert_allclose(hi, [6.0, 6.0, -0.5])
    with pytest.raises(ValueError):
        mission_box([[1.0, 1.0, -1.0]], -1.0)
    with pytest.raises(ValueError):
        mission_box([[1.0, 1.0, -1.0]], 5.0, min_height_m=-0.1)
    with pytest.raises(ValueError):
        mission_box([[1.0, 1.0, -1.0]], 5.0, ground_d=float("nan"))


def test_mission_box_bottom_is_the_given_ground_minus_the_minimum_height() -> None:
    # the ground (vehicle home) 0.09 m below the EKF origin, as measured on ArduCopter: D = +0.09
    wps = [[1.0, 1.0, -0.91], [12.5, 13.0, -0.91]]  # 1 m above that ground
    lo, hi = mission_box(wps, 5.0, start_ned=[0.12, -0.67, 0.09], ground_d=0.09, min_height_m=0.3)
    np.testing.assert_allclose(hi, [17.5, 18.0, 0.09 - 0.3])  # never below the ground, margin not added
    np.testing.assert_allclose(lo, [0.12 - 5.0, -0.67 - 5.0, -0.91 - 5.0])
    # the given ground wins over the start (a vehicle started in the air, 10 m up)
    _, hi = mission_box(wps, 5.0, start_ned=[0.0, 0.0, -10.0], ground_d=0.09, min_height_m=0.0)
    assert hi[2] == pytest.approx(0.09)
    # start in the air and no ground given: the origin's altitude is the ground
    _, hi = mission_box(wps, 5.0, start_ned=[0.0, 0.0, -10.0], min_height_m=1.0)
    assert hi[2] == pytest.approx(-1.0)
    # every waypoint too low (0.2 m above the ground, min height 0.5): the box still has a top
    # margin (5 m) above its bottom, and the waypoints lie outside it
    lo, hi = mission_box([[1.0, 1.0, -0.2]], 5.0, ground_d=0.0, min_height_m=0.5)
    assert hi[2] == pytest.approx(-0.5) and lo[2] == pytest.approx(-5.5) and -0.2 > hi[2]


_cmds = st.sampled_from([16, 16, 16, 20, 21, 22, 93, 177, 178, 183, 82, 17, 115, 5001, 4242, 0])
_frames = st.sampled_from([0, 1, 3, 3, 5, 6, 10, 4])
_vals = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(_cmds, _frames, _vals, _vals, st.floats(-1, 1), st.floats(-1, 1), _vals), max_size=8)
)
def test_fuzz_plan_never_raises_and_stays_finite(
    rows: list[tuple[int, int, float, float, float, float, float]],
) -> None:
    lines = [
        row(i + 1, c, frame=f, p1=p1, p2=p2, x=ORIGIN.lat_deg + dx, y=ORIGIN.lon_deg + dy, z=z)
        for i, (c, f, p1, p2, dx, dy, z) in enumerate(rows)
    ]
    p = plan(*lines)
    n = len(p.lines)
    assert p.waypoints_ned.shape == (n, 3) and np.all(np.isfinite(p.waypoints_ned))
    assert p.radius_m.shape == p.speed_mps.shape == p.hold_s.shape == (n,)
    assert np.all(p.speed_mps > 0) and np.all(p.speed_mps <= p.radius_m / 0.1 + 1e-9)
    assert all(isinstance(q.message, str) and q.message for q in (*p.problems, *p.warnings))
