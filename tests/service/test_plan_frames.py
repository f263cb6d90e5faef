"""The service's flight plan on a real ArduCopter's geometry (as measured on a real ArduCopter SITL): the
EKF origin set at GPS lock 0.67 m east, 0.12 m south and 0.09 m above home; obstacles placed in their
declared frame, the ground a constraint, the vehicle's ANGLE_MAX a limit, a far home row refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mavguide.service.config import ServiceConfig
from mavguide.service.plan import Refused, limit_tilt, prepare_flight

ROOT = Path(__file__).resolve().parents[2]
HOME = (-35.363261, 149.165230, 584.0)          # the bundled mission's home row = the vehicle's home
R_EARTH = 6378137.0
# the origin 0.67 m east, 0.12 m south and 0.09 m above home (small offsets: a sphere is enough here)
ORIGIN = (HOME[0] - 0.12 / R_EARTH * 180 / math.pi,
          HOME[1] + 0.67 / (R_EARTH * math.cos(math.radians(HOME[0]))) * 180 / math.pi, HOME[2] + 0.09)
HOME_IN_ORIGIN_NED = np.array([0.12, -0.67, 0.09])   # home, seen from that origin (z down)


def paper_cfg(**mission: object) -> ServiceConfig:
    return ServiceConfig(mission={"file": str(ROOT / "missions/paper.waypoints"),
                                  "obstacles": str(ROOT / "missions/paper-obstacles.yaml"), **mission})


def test_obstacles_move_with_the_waypoints_when_the_origin_is_not_home() -> None:
    at_home = prepare_flight(paper_cfg(), origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39)
    offset = prepare_flight(paper_cfg(), origin=ORIGIN, home=HOME, start_ned=HOME_IN_ORIGIN_NED,
                            hover_throttle=0.39, landed=True)
    # waypoints: the same points on the ground, so shifted by home's position in the origin frame
    np.testing.assert_allclose(offset.waypoints_ned - at_home.waypoints_ned,
                               np.tile(HOME_IN_ORIGIN_NED, (4, 1)), atol=0.01)
    # obstacles (declared in the mission's home frame) shift the same way: b' = b + A d
    for a, b in zip(at_home.obstacles, offset.obstacles, strict=True):
        np.testing.assert_allclose(np.asarray(b.A), np.asarray(a.A), atol=1e-12)
        np.testing.assert_allclose(np.asarray(b.b), np.asarray(a.b) + np.asarray(a.A) @ HOME_IN_ORIGIN_NED,
                                   atol=0.01)
    # so leg 1 stays the designed 1.0 m from wall_leg1 (the real flight ran 0.33 m from it)
    i = offset.obstacle_names.index("wall_leg1")
    wall = offset.obstacles[i]
    w1, w2 = offset.waypoints_ned[0], offset.waypoints_ned[1]
    mid = 0.5 * (w1 + w2) + np.array([3.0, 0.0, 0.0])      # beside the wall (N = 9.75)
    gap = max(float(np.asarray(wall.A)[k] @ mid - np.asarray(wall.b)[k]) for k in range(len(wall.b)))
    assert gap == pytest.approx(1.0, abs=0.02)
    assert any("EKF origin" in line for line in offset.info)


def test_the_box_bottom_is_above_the_ground_not_below_it() -> None:
    s = prepare_flight(paper_cfg(), origin=ORIGIN, home=HOME, start_ned=HOME_IN_ORIGIN_NED,
                       hover_throttle=0.39, landed=True)
    assert s.ground_d_m == pytest.approx(0.09, abs=1e-9)                  # landed: where it stands
    assert s.guidance_config.r_max_ned[2] == pytest.approx(0.09 - 0.5, abs=1e-9)   # 0.5 m above it
    # not landed (or never said): the vehicle's home is the ground
    s2 = prepare_flight(paper_cfg(), origin=ORIGIN, home=HOME, start_ned=np.array([0.0, 0.0, -3.0]),
                        hover_throttle=0.39, landed=False)
    assert s2.ground_d_m == pytest.approx(0.09, abs=0.005)


def test_a_waypoint_below_the_minimum_height_is_refused() -> None:
    with pytest.raises(Refused, match=r"lower than mission.min_height_m = 1.5 m .*#1 \(1.00 m\)"):
        prepare_flight(paper_cfg(min_height_m=1.5), origin=HOME, home=HOME, start_ned=np.zeros(3),
                       hover_throttle=0.39, landed=True)


def test_a_home_row_far_from_the_vehicle_is_refused() -> None:
    far_home = (HOME[0] + 0.01, HOME[1], HOME[2])                         # 1.1 km north
    with pytest.raises(Refused, match="max_home_distance_m = 100 m"):
        prepare_flight(paper_cfg(), origin=far_home, home=far_home, start_ned=np.zeros(3),
                       hover_throttle=0.39, landed=True)


def test_angle_max_limits_the_tilt_and_says_so() -> None:
    s = prepare_flight(paper_cfg(), origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                       angle_max_deg=30.0, landed=True)
    assert s.guidance_config.tilt_max_deg == 30.0
    said = [w for w in s.warnings if "lean-angle limit" in w]
    # the paper's box allows atan(sqrt(2) / 2) = 35.26 deg
    assert len(said) == 1 and "35.3 deg" in said[0] and "30 deg" in said[0]
    wide = prepare_flight(paper_cfg(), origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                          angle_max_deg=45.0, landed=True)
    assert wide.guidance_config.tilt_max_deg is None and not [w for w in wide.warnings if "lean" in w]


def test_limit_tilt_keeps_a_tighter_configured_tilt() -> None:
    from mavguide.config import GuidanceConfig

    cfg, warnings = limit_tilt(GuidanceConfig(tilt_max_deg=20.0), 30.0)
    assert cfg.tilt_max_deg == 20.0 and warnings == []


def test_run_refuses_what_check_predicts_unsafe_and_flies_the_recommended_profiles_plan() -> None:
    """Issue 10 in the service: boxes 1 m beyond w2 and w3 are entered by the paper's method (the
    prediction says where and why, and the refusal names the recommended profile); with
    ``profile: recommended`` the plan is accepted, the box is the vehicle's (ANGLE_MAX 30 deg: 4 N
    per axis for 1 kg, not the paper's 1 N) and a blocked leg gets detour waypoints with their lines."""
    corners = {"obstacles": str(ROOT / "missions/layout-corners.yaml")}
    with pytest.raises(Refused) as e:
        prepare_flight(paper_cfg(**corners), origin=HOME, home=HOME, start_ned=np.zeros(3),
                       hover_throttle=0.39, angle_max_deg=30.0, landed=True)
    msg = str(e.value)
    assert "not safe to fly as planned" in msg and "enters obstacle 'beyond_w2'" in msg
    assert "a stop needs" in msg and "profile: recommended" in msg
    rec = ServiceConfig(mission={"file": str(ROOT / "missions/paper.waypoints"), **corners},
                        guidance={"profile": "recommended"})
    s = prepare_flight(rec, origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                       angle_max_deg=30.0, landed=True)
    f_xy = 1.0 * 9.81 * math.tan(math.radians(30.0)) / math.sqrt(2.0)
    assert s.guidance_config.f_max_ned[0] == pytest.approx(f_xy)
    assert s.guidance_config.tilt_max_deg == 30.0
    assert any("predicted flight" in line for line in s.info)
    blocked = ServiceConfig(mission={"file": str(ROOT / "missions/paper.waypoints"),
                                     "obstacles": str(ROOT / "missions/layout-blocked.yaml")},
                            guidance={"profile": "recommended"})
    b = prepare_flight(blocked, origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                       angle_max_deg=30.0, landed=True)
    assert len(b.waypoints_ned) > 4 and len(b.lines) == len(b.waypoints_ned)
    assert set(b.lines) == {3, 4, 5, 6}          # inserted points carry the line of the leg's waypoint
    assert any("detour waypoint" in line for line in b.info)


# -- issue 11: GPS-denied (no EKF origin) ---------------------------------------------------------
def indoor_cfg(**mission: object) -> ServiceConfig:
    return ServiceConfig(mission={"file": str(ROOT / "missions/indoor.waypoints"),
                                  "obstacles": str(ROOT / "missions/indoor-obstacles.yaml"), **mission})


def test_a_local_ned_mission_flies_without_an_ekf_origin() -> None:
    """missions/indoor.waypoints: MAV_FRAME_LOCAL_NED items (x = N, y = E, z = D from the origin) and
    obstacles in frame ekf_origin: nothing needs a latitude, so no origin is needed. The waypoints are
    the file's numbers as they stand (rows 3-6: (0,0), (4,0), (4,4), (0,4) at D = -1.2), the obstacle
    the file's box, and the startup log says how it is flown."""
    s = prepare_flight(indoor_cfg(), origin=None, home=None, start_ned=np.zeros(3), hover_throttle=0.39,
                       landed=True)
    np.testing.assert_allclose(s.waypoints_ned, [[0, 0, -1.2], [4, 0, -1.2], [4, 4, -1.2], [0, 4, -1.2]],
                               atol=1e-9)
    assert np.asarray(s.speed_mps) == pytest.approx(1.0)        # the file's DO_CHANGE_SPEED 1 m/s
    col = s.obstacles[s.obstacle_names.index("column")]
    assert col.contains(np.array([2.0, -1.0, -1.2]))
    assert not col.contains(np.array([2.0, -0.7, -1.2]))
    assert s.ground_d_m == pytest.approx(0.0)                   # landed where it stands
    assert any("no EKF origin" in line for line in s.info)


def test_without_an_origin_a_global_mission_is_refused_naming_set_origin() -> None:
    with pytest.raises(Refused, match=r"no EKF\s+origin.*vehicle.set_origin"):
        prepare_flight(paper_cfg(), origin=None, home=None, start_ned=np.zeros(3), hover_throttle=0.39)


def test_without_an_origin_a_fence_or_a_home_frame_obstacle_file_is_refused(tmp_path: Path) -> None:
    fence = tmp_path / "fence.waypoints"
    fence.write_text("QGC WPL 110\n0\t0\t3\t5003\t30\t0\t0\t0\t-35.363261\t149.165230\t0\t1\n")
    with pytest.raises(Refused, match="fence is given by latitude/longitude"):
        prepare_flight(indoor_cfg(fence=str(fence)), origin=None, home=None, start_ned=np.zeros(3),
                       hover_throttle=0.39)
    # the paper's obstacles are in frame mission_home: without an origin there is no such point
    with pytest.raises(Refused, match="frame: mission_home"):
        prepare_flight(indoor_cfg(obstacles=str(ROOT / "missions/paper-obstacles.yaml")), origin=None,
                       home=None, start_ned=np.zeros(3), hover_throttle=0.39)


# -- issue 11: mission.source vehicle ---------------------------------------------------------------
def rows_as_vehicle_items(path: Path, mission_type: int = 0) -> tuple:
    """A Mission Planner file's rows as a vehicle sends them (MISSION_ITEM_INT: lat/lon x 1e7)."""
    from mavguide.files.vehicle_items import VehicleItem

    out = []
    for ln in path.read_text().splitlines()[1:]:
        f = ln.split()
        seq, cur, frame, cmd, ac = int(f[0]), int(f[1]), int(f[2]), int(f[3]), int(f[11])
        p1, p2, p3, p4, x, y, z = (float(v) for v in f[4:11])
        out.append(VehicleItem(seq, frame, cmd, cur, ac, p1, p2, p3, p4, round(x * 1e7), round(y * 1e7), z,
                               mission_type=mission_type))
    return tuple(out)


def test_the_vehicles_mission_is_planned_as_the_same_file_would_be(tmp_path: Path) -> None:
    from mavguide.files.vehicle_items import VehicleMission

    plan = VehicleMission(rows_as_vehicle_items(ROOT / "missions/paper.waypoints"))
    cfg = ServiceConfig(mission={"source": "vehicle",
                                 "obstacles": str(ROOT / "missions/paper-obstacles.yaml")})
    got = prepare_flight(cfg, origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                         vehicle_plan=plan)
    want = prepare_flight(paper_cfg(), origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39)
    np.testing.assert_allclose(got.waypoints_ned, want.waypoints_ned, atol=0.01)
    assert got.obstacle_names == want.obstacle_names
    # the vehicle's fence: an inclusion circle of 3 m around home leaves w2..w4 outside
    fence = VehicleMission(plan.items, rows_as_vehicle_items(_circle_fence(tmp_path), mission_type=1))
    with pytest.raises(Refused, match="waypoints outside the fence: #2, #3, #4"):
        prepare_flight(cfg, origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                       vehicle_plan=fence)
    # only a home (item 0): nothing to fly, and the message says how to upload one
    with pytest.raises(Refused, match="the vehicle holds no mission: upload one"):
        prepare_flight(cfg, origin=HOME, home=HOME, start_ned=np.zeros(3), hover_throttle=0.39,
                       vehicle_plan=VehicleMission(plan.items[:1]))


def _circle_fence(tmp_path: Path) -> Path:
    f = tmp_path / "fence.waypoints"
    f.write_text("QGC WPL 110\n0\t0\t0\t5003\t3\t0\t0\t0\t-35.363261\t149.165230\t0\t1\n")
    return f


@pytest.mark.parametrize("mission, word", [
    ({"source": "vehicle", "file": "m.waypoints"}, "remove file"),
    ({"source": "vehicle", "fence": "f.waypoints"}, "remove fence"),
    ({}, "a mission file is needed"),
])
def test_the_mission_source_settings_that_contradict_are_refused(mission: dict, word: str) -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=word):
        ServiceConfig(mission=mission)
