"""Explicit frames (issue 9): reference points, the one translation into EKF-origin NED, offsets, the far
home row, obstacle files and fences in their declared frame.

Expected numbers are computed by hand here: the EKF origin of the measured ArduCopter runs lies 0.67 m
east, 0.12 m south and 0.09 m above home, so home (and the mission's home row there) lies at
N = +0.12 (north of the origin), E = -0.67 (west), D = +0.09 (below) in the origin's NED, and every
local-NED coordinate given relative to the home row moves by (+0.12, -0.67, +0.09).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mavguide.cli import main as cli_main
from mavguide.config import ConfigError
from mavguide.files import bundled_path
from mavguide.files.fence import parse_fence
from mavguide.files.frames import (
    FrameError,
    Frames,
    frame_offsets,
    home_row_problem,
    mission_home_point,
    offset_lines,
)
from mavguide.files.geodesy import GeoPoint
from mavguide.files.mission import parse_mission
from mavguide.files.obstacles import parse_obstacle_set, parse_obstacles

A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
HOME = GeoPoint(-35.363261, 149.165230, 584.0)  # paper.waypoints' home row


def moved(p: GeoPoint, north: float, east: float, up: float) -> GeoPoint:
    """A point metres away from p, by the radii of curvature of WGS-84 (independent of geodesy.py)."""
    s = math.sin(math.radians(p.lat_deg))
    m = A * (1 - E2) / (1 - E2 * s * s) ** 1.5 + p.alt_m  # meridian radius, at the point's height
    n = A / math.sqrt(1 - E2 * s * s) + p.alt_m  # prime vertical radius
    dlat = math.degrees(north / m)
    dlon = math.degrees(east / (n * math.cos(math.radians(p.lat_deg))))
    return GeoPoint(p.lat_deg + dlat, p.lon_deg + dlon, p.alt_m + up)


ORIGIN = moved(HOME, north=-0.12, east=0.67, up=0.09)  # as measured on ArduCopter SITL
SHIFT = np.array([0.12, -0.67, 0.09])
FRAMES = Frames(ekf_origin=ORIGIN, vehicle_home=HOME, mission_home=HOME)
TOL = 1e-5  # first-order hand formula vs the exact transform: curvature terms ~ d^2 / R ~ 1e-7 m


def test_reference_points_in_ekf_origin_ned() -> None:
    np.testing.assert_allclose(FRAMES.ekf_origin_ned(), [0, 0, 0])
    np.testing.assert_allclose(FRAMES.vehicle_home_ned(), SHIFT, atol=TOL)
    np.testing.assert_allclose(FRAMES.mission_home_ned(), SHIFT, atol=TOL)
    np.testing.assert_allclose(FRAMES.reference_ned("mission_home"), SHIFT, atol=TOL)
    np.testing.assert_allclose(FRAMES.reference_ned("ekf_origin"), [0, 0, 0])
    # a point 10 m north and 2 m up of home: N = 10.12, E = -0.67, D = 0.09 - 2
    np.testing.assert_allclose(FRAMES.reference_ned(moved(HOME, 10, 0, 2)), [10.12, -0.67, -1.91], atol=TOL)
    np.testing.assert_allclose(
        FRAMES.to_origin_ned([[1, 1, -1], [0, 0, 0]], "mission_home"), [[1.12, 0.33, -0.91], SHIFT], atol=TOL
    )
    assert FRAMES.ground_d() == pytest.approx(0.09, abs=TOL)
    assert Frames(ORIGIN).ground_d() is None
    assert Frames(ORIGIN, mission_home=HOME).ground_d() == pytest.approx(0.09, abs=TOL)
    unknown = Frames(ORIGIN)
    assert unknown.vehicle_home_ned() is None and unknown.mission_home_ned() is None
    assert unknown.default_frame() == "ekf_origin" and FRAMES.default_frame() == "mission_home"
    with pytest.raises(FrameError, match="no home row"):
        unknown.reference("mission_home")
    with pytest.raises(FrameError, match="--home"):
        unknown.reference("vehicle_home")


BOX = "obstacles:\n  - name: wall\n    box: {min_ned: [6.2, -0.5, -3.0], max_ned: [13.0, 0.0, 0.0]}\n"


def _extent(text: str, frames: Frames | None = None, **kw: object) -> tuple[np.ndarray, np.ndarray]:
    (ob,) = parse_obstacles(text, "o.yaml", frames=frames, **kw)  # type: ignore[arg-type]
    v = ob.polytope.vertices
    return v.min(axis=0), v.max(axis=0)


def test_box_in_mission_home_frame_moves_by_the_home_rows_offset() -> None:
    for text in ("frame: mission_home\n" + BOX, BOX):  # mission_home is the default with a home row
        lo, hi = _extent(text, FRAMES)
        np.testing.assert_allclose(lo, [6.32, -1.17, -2.91], atol=TOL)
        np.testing.assert_allclose(hi, [13.12, -0.67, 0.09], atol=TOL)
    # leg 1 of paper.waypoints (E = 1 relative to the home row) moves the same: still 1.0 m from the wall
    leg_e = 1.0 + FRAMES.mission_home_ned()[1]
    assert leg_e - hi[1] == pytest.approx(1.0, abs=TOL)
    oset = parse_obstacle_set("frame: mission_home\n" + BOX, "o.yaml", frames=FRAMES)
    assert oset.frame == "mission_home"
    np.testing.assert_allclose(oset.offset_ned, SHIFT, atol=TOL)


def test_other_frames() -> None:
    # EKF origin: used as written
    lo, hi = _extent("frame: ekf_origin\n" + BOX, FRAMES)
    np.testing.assert_allclose(lo, [6.2, -0.5, -3.0], atol=1e-12)
    # vehicle home 5 m east of the home row and 1 m higher: E + (-0.67 + 5), D + (0.09 - 1)
    vh = moved(HOME, 0.0, 5.0, 1.0)
    lo, hi = _extent("frame: vehicle_home\n" + BOX, Frames(ORIGIN, vh, HOME))
    np.testing.assert_allclose(lo, [6.32, -0.5 + 4.33, -3.0 - 0.91], atol=TOL)
    # a given point: the home row written out gives the same as mission_home
    given = f"frame: {{lat: {HOME.lat_deg}, lon: {HOME.lon_deg}, alt: {HOME.alt_m}}}\n"
    lo, hi = _extent(given + BOX, Frames(ORIGIN))
    np.testing.assert_allclose(hi, [13.12, -0.67, 0.09], atol=TOL)
    assert parse_obstacle_set(given + BOX, frames=Frames(ORIGIN)).frame.startswith("lat -35.3632610")
    # no home row and no frame key: the EKF origin
    lo, _ = _extent(BOX, Frames(ORIGIN))
    np.testing.assert_allclose(lo, [6.2, -0.5, -3.0], atol=1e-12)
    # the older call (origin only): all three points coincide, coordinates as written
    lo, _ = _extent("frame: mission_home\n" + BOX, origin=HOME)
    np.testing.assert_allclose(lo, [6.2, -0.5, -3.0], atol=1e-12)


def test_halfspaces_and_prisms_move_too() -> None:
    text = """frame: mission_home
obstacles:
  - name: cube
    halfspaces:
      A: [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
      b: [1, 1, 1, 1, 1, 1]
  - name: ranged
    prism: {polygon_ne: [[0, 0], [0, 2], [2, 2], [2, 0]], down_range: [-3, 0]}
  - name: banded
    prism: {polygon_ne: [[0, 0], [0, 2], [2, 2], [2, 0]], alt_band: [1, 4]}
  - name: to_ground
    prism: {polygon_ne: [[0, 0], [0, 2], [2, 2], [2, 0]]}
"""
    cube, ranged, banded, ground = parse_obstacles(text, frames=FRAMES, box_top_d=-8.0)
    np.testing.assert_allclose(cube.polytope.vertices.min(axis=0), SHIFT - 1, atol=TOL)
    np.testing.assert_allclose(cube.polytope.vertices.max(axis=0), SHIFT + 1, atol=TOL)
    np.testing.assert_allclose(ranged.polytope.vertices.min(axis=0), [0.12, -0.67, -2.91], atol=TOL)
    np.testing.assert_allclose(ranged.polytope.vertices.max(axis=0), [2.12, 1.33, 0.09], atol=TOL)
    # 1 m to 4 m above the home row's altitude: D from 0.09 - 4 to 0.09 - 1
    np.testing.assert_allclose(banded.polytope.vertices[:, 2].min(), -3.91, atol=TOL)
    np.testing.assert_allclose(banded.polytope.vertices[:, 2].max(), -0.91, atol=TOL)
    # no band: from the box top (already EKF-origin NED, not moved) down to the home row's ground
    np.testing.assert_allclose(ground.polytope.vertices[:, 2].min(), -8.0, atol=1e-12)
    np.testing.assert_allclose(ground.polytope.vertices[:, 2].max(), 0.09, atol=TOL)


def test_latlon_prism_is_global_but_its_band_follows_the_frames_altitude() -> None:
    lat, lon = HOME.lat_deg, HOME.lon_deg
    poly = f"[[{lat}, {lon}], [{lat}, {lon + 1e-4}], [{lat + 1e-4}, {lon + 1e-4}]]"
    text = f"obstacles:\n  - name: ll\n    prism: {{polygon_latlon: {poly}, alt_band: [0, 3]}}\n"
    up10 = moved(HOME, 0.0, 0.0, 10.0)  # a frame 10 m above home
    for frame, d_top in (("mission_home", 0.09 - 3), ("ekf_origin", -3.0),
                         (f"{{lat: {up10.lat_deg}, lon: {up10.lon_deg}, alt: {up10.alt_m}}}", 0.09 - 13)):
        (ob,) = parse_obstacles(f"frame: {frame}\n" + text, frames=FRAMES)
        v = ob.polytope.vertices
        # the vertex at the home row's lat/lon is at the home row's N, E whatever the frame
        assert np.min(np.linalg.norm(v[:, :2] - SHIFT[:2], axis=1)) < 1e-4
        assert v[:, 2].min() == pytest.approx(d_top, abs=TOL) and np.ptp(v[:, 2]) == pytest.approx(3.0)


def test_mission_home_frame_without_a_home_row_is_refused_naming_file_line_and_fix() -> None:
    text = "margin_m: 0.1\nframe: mission_home\n" + BOX
    for kw in ({"frames": Frames(ORIGIN)}, {}, {"origin": None}):
        with pytest.raises(ConfigError) as e:
            parse_obstacles(text, "obst.yaml", **kw)  # type: ignore[arg-type]
        msg = str(e.value)
        assert msg.startswith("obst.yaml:2: frame: mission_home") and "no home row" in msg
        assert "frame: ekf_origin" in msg  # what to do instead
    with pytest.raises(ConfigError, match=r"o.yaml:1: frame: vehicle_home.*--home"):
        parse_obstacles("frame: vehicle_home\n" + BOX, "o.yaml", frames=Frames(ORIGIN, mission_home=HOME))
    with pytest.raises(ConfigError, match=r"o.yaml:1: frame: 'home' is not a frame; use one of mission_home"):
        parse_obstacles("frame: home\n" + BOX, "o.yaml", frames=FRAMES)
    with pytest.raises(ConfigError, match=r"o.yaml:1: frame.alt: Field required"):
        parse_obstacles("frame: {lat: 1, lon: 2}\n" + BOX, "o.yaml", frames=FRAMES)
    with pytest.raises(ValueError, match="either frames or origin"):
        parse_obstacles(BOX, frames=FRAMES, origin=HOME)
    with pytest.raises(ValueError, match="differs from frames.model"):
        parse_obstacles(BOX, frames=FRAMES, model="ardupilot")


def test_mission_home_point_from_the_home_row() -> None:
    amsl = parse_mission("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t-35.1\t149.2\t584.5\t1\n")
    assert mission_home_point(amsl) == GeoPoint(-35.1, 149.2, 584.5)
    rel = parse_mission("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t47.39\t8.54\t0\t1\n")  # the 4belito kind
    assert mission_home_point(rel) is None  # no altitude of its own
    assert mission_home_point(rel, relative_to=GeoPoint(47.0, 8.0, 400.0)) == GeoPoint(47.39, 8.54, 400.0)
    unset = parse_mission("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n")
    assert mission_home_point(unset) is None
    none = parse_mission("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t-35.1\t149.2\t5\t1\n")
    assert none.home is None and mission_home_point(none) is None


def test_offsets_printed_between_home_row_vehicle_home_and_origin() -> None:
    offs = {(o.point, o.seen_from): o for o in frame_offsets(FRAMES)}
    vh = offs[("vehicle_home", "ekf_origin")]
    assert (vh.n_m, vh.e_m, vh.d_m) == pytest.approx((0.12, -0.67, 0.09), abs=TOL)
    assert vh.horizontal_m == pytest.approx(math.hypot(0.12, 0.67), abs=TOL)  # 0.6807 m
    assert offs[("mission_home", "vehicle_home")].horizontal_m == pytest.approx(0.0, abs=1e-9)
    lines = offset_lines(FRAMES)
    o = ORIGIN
    assert lines[0] == f"EKF origin (GPS_GLOBAL_ORIGIN): {o.lat_deg:.7f}, {o.lon_deg:.7f}, 584.09 m AMSL"
    assert lines[1].startswith("vehicle home (HOME_POSITION): -35.3632610, 149.1652300, 584.00 m AMSL; ")
    assert "N +0.12 E -0.67 D +0.09 m from the EKF origin (0.68 m horizontally)" in lines[1]
    assert lines[2].startswith("mission home row: -35.3632610, 149.1652300, 584.00 m AMSL; N +0.12 E -0.67")
    assert "N +0.00 E +0.00 D +0.00 m from the vehicle home (0.00 m horizontally)" in lines[2]
    assert offset_lines(Frames(ORIGIN))[1:] == ["vehicle home (HOME_POSITION): not known",
                                                "mission home row: not known"]


def test_a_home_row_far_from_the_vehicles_home_is_refused() -> None:
    far_home = moved(HOME, 150.0, 0.0, 0.0)  # the vehicle stands 150 m north of the mission's home row
    frames = Frames(ORIGIN, vehicle_home=far_home, mission_home=HOME)
    msg = home_row_problem(frames)
    assert msg is not None
    assert "-35.3632610, 149.1652300, 584.00 m AMSL" in msg  # the home row
    assert f"{far_home.lat_deg:.7f}, {far_home.lon_deg:.7f}" in msg  # the vehicle's home
    assert "150.0 m" in msg and "more than 100 m" in msg
    assert home_row_problem(frames, 200.0) is None  # configurable
    assert home_row_problem(Frames(ORIGIN, moved(HOME, 99.0, 0.0, 0.0), HOME)) is None
    assert home_row_problem(Frames(ORIGIN, mission_home=HOME)) is None  # vehicle home unknown
    assert home_row_problem(Frames(ORIGIN, vehicle_home=HOME)) is None  # no home row
    with pytest.raises(ValueError):
        home_row_problem(frames, 0.0)


FENCE = "QGC WPL 110\n" + "".join(
    f"{i}\t0\t3\t5002\t4\t0\t0\t0\t{lat}\t{lon}\t0\t1\n"
    for i, (lat, lon) in enumerate(
        [(HOME.lat_deg, HOME.lon_deg), (HOME.lat_deg, HOME.lon_deg + 1e-4),
         (HOME.lat_deg + 1e-4, HOME.lon_deg + 1e-4), (HOME.lat_deg + 1e-4, HOME.lon_deg)]
    )
)


def test_fence_is_global_and_its_default_heights_are_around_the_vehicles_home() -> None:
    (ob,) = parse_fence(FENCE, frames=FRAMES).obstacles
    v = ob.polytope.vertices
    assert np.min(np.linalg.norm(v[:, :2] - SHIFT[:2], axis=1)) < 1e-4  # the vertex at home, as placed
    # from 120 m above to 2 m below the vehicle's home (D = 0.09)
    assert v[:, 2].min() == pytest.approx(0.09 - 120, abs=TOL)
    assert v[:, 2].max() == pytest.approx(2.09, abs=TOL)
    # the older call: the same horizontal place, heights around the origin
    (old,) = parse_fence(FENCE, origin=ORIGIN).obstacles
    old_ne = np.sort(old.polytope.vertices[:, :2], axis=0)
    np.testing.assert_allclose(old_ne, np.sort(v[:, :2], axis=0), atol=1e-9)
    assert old.polytope.vertices[:, 2].max() == pytest.approx(2.0)
    # a given d_range is EKF-origin NED, used as is
    (given,) = parse_fence(FENCE, frames=FRAMES, d_range=(-30.0, -0.41)).obstacles
    assert given.polytope.vertices[:, 2].max() == pytest.approx(-0.41)
    with pytest.raises(ValueError, match="needs the EKF origin"):
        parse_fence(FENCE)


# -- mavguide check --------------------------------------------------------------------------------------
PAPER = str(bundled_path("paper.waypoints"))
PAPER_OBS = str(bundled_path("paper-obstacles.yaml"))


def _origin_arg(p: GeoPoint) -> str:
    return f"{p.lat_deg!r},{p.lon_deg!r},{p.alt_m!r}"


def test_check_places_the_paper_obstacles_in_their_declared_frame(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["check", "--mission", PAPER, "--obstacles", PAPER_OBS, "--origin", _origin_arg(ORIGIN),
            "--home", _origin_arg(HOME)]
    assert cli_main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    # waypoints (global) and obstacles (mission_home frame) move together by the home row's offset
    np.testing.assert_allclose(doc["waypoints_ned"][0], [1.12, 0.33, -0.91], atol=0.01)
    assert doc["obstacle_frame"]["frame"] == "mission_home"
    np.testing.assert_allclose(doc["obstacle_frame"]["offset_ned"], SHIFT, atol=TOL)
    wall = next(o for o in doc["obstacles"] if o["name"] == "wall_leg1")
    A, b = np.array(wall["A"]), np.array(wall["b"])
    e_max = b[np.argmax(A[:, 1])]  # the face E <= e_max
    assert e_max == pytest.approx(-0.67, abs=TOL)
    assert doc["waypoints_ned"][0][1] - e_max == pytest.approx(1.0, abs=0.01)  # leg 1 still 1 m away
    # the ground is the vehicle's home (D = 0.09): the box stops 0.5 m above it
    assert doc["ground_d"] == pytest.approx(0.09, abs=TOL) and doc["min_height_m"] == 0.5
    assert doc["position_box_ned"]["hi"][2] == pytest.approx(0.09 - 0.5, abs=TOL)
    offs = {(o["point"], o["from"]): o for o in doc["frames"]["offsets"]}
    assert offs[("vehicle_home", "ekf_origin")]["e_m"] == pytest.approx(-0.67, abs=TOL)
    assert doc["frames"]["mission_home"] == {"lat_deg": HOME.lat_deg, "lon_deg": HOME.lon_deg, "alt_m": 584.0}
    assert cli_main(args) == 0
    text = capsys.readouterr().out
    assert "N +0.12 E -0.67 D +0.09 m from the EKF origin (0.68 m horizontally)" in text
    assert "obstacle file frame: mission_home, moved by N +0.12 E -0.67 D +0.09 m" in text
    assert "ground under the mission: D 0.09; minimum height 0.5 m" in text


def test_check_refuses_a_home_row_far_from_the_vehicle(capsys: pytest.CaptureFixture[str]) -> None:
    far = moved(HOME, 0.0, 250.0, 0.0)
    args = ["check", "--mission", PAPER, "--home", _origin_arg(far)]
    assert cli_main([*args, "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert not doc["flyable"]
    (p,) = [p for p in doc["problems"] if "planned for another field" in p["message"]]
    assert p["line"] == 2 and "250.0 m" in p["message"] and "more than 100 m" in p["message"]
    assert cli_main([*args, "--max-home-distance", "300", "--json"]) == 0
    capsys.readouterr()
    assert cli_main(args) == 1
    assert "NOT FLYABLE" in capsys.readouterr().out
    assert cli_main([*args, "--max-home-distance", "-1"]) == 2
    assert "--max-home-distance" in capsys.readouterr().err


def test_check_min_height_and_service_config_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # paper waypoints 1 m above the home row: a minimum height of 1.5 m puts them below the box
    assert cli_main(["check", "--mission", PAPER, "--min-height", "1.5", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["position_box_ned"]["hi"][2] == pytest.approx(-1.5)
    assert any("lower than its lowest point" in p["message"] for p in doc["problems"])
    # the start point on the ground, below the box, is the take-off's: not a problem
    assert cli_main(["check", "--mission", PAPER, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["start_ned"] == [0.0, 0.0, 0.0] and doc["position_box_ned"]["hi"][2] == pytest.approx(-0.5)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"mission: {{file: {PAPER}, min_height_m: 0.2, max_home_distance_m: 50}}\n")
    far = moved(HOME, 60.0, 0.0, 0.0)
    assert cli_main(["check", "--config", str(cfg), "--home", _origin_arg(far), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["min_height_m"] == 0.2 and "more than 50 m" in doc["problems"][0]["message"]
    assert str(tmp_path) not in json.dumps(doc)
    cfg.write_text(f"mission: {{file: {PAPER}, min_height_m: -1}}\n")
    assert cli_main(["check", "--config", str(cfg), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err.startswith("config: mission.min_height_m") and str(tmp_path) not in err
