"""A loaded mission -> the flight plan the guidance flies: waypoints in local NED with their lambda and v-bar.

What is flown (ArduCopter's meaning of each command, restricted to what the paper's guidance can
fly faithfully):

* Frames: 0 / 5 (altitude AMSL), 3 / 6 (altitude relative to home) and 1 (local NED: x = N, y = E,
  z = D, metres from the origin). Terrain frames 10 / 11 and every other frame are refused.
* NAV_WAYPOINT (16): a waypoint; param1 = hold time (s) hovering there, param2 > 0 = this
  waypoint's detection radius lambda (24), otherwise ``GuidanceConfig.radius_m``. Latitude and
  longitude both 0 mean "where the vehicle is": the start point's N and E.
* NAV_TAKEOFF (22), only before every other navigation command: a point straight above the start
  point at the item's altitude (lat/lon ignored, as ArduCopter does). Skipped with a warning when the
  start point is already that high.
* DO_CHANGE_SPEED (178), speed type 0 or 1, param2 > 0: the reference speed v-bar from then on.
  As in ArduPilot, a DO command runs when the navigation command before it starts, so the new speed
  already applies on the leg *to* the waypoint just above it in the file (one before any waypoint
  applies from the start). param2 = -2 returns to the configured speed; -1 / 0 change nothing.
* NAV_DELAY (93) with param1 >= 0 s: a hold added to the waypoint before it.
* NAV_LAND (21) / NAV_RETURN_TO_LAUNCH (20) end the mission (``end_action`` "land" / "rtl": the
  service hands over to the autopilot's LAND / RTL mode). A LAND with a location first flies there
  at the altitude of the previous waypoint. Nothing may follow them.
* Skipped with a warning (harmless to the path): camera, servo, relay, gimbal, ROI, gripper, fence
  enable, LAND_START markers, CONDITION_DELAY / DISTANCE / YAW (the guidance holds its heading).
* Refused (a problem, the plan is not flyable): DO_JUMP, splines, loiters, DO_SET_HOME, mode and
  parameter changes, pause, reposition, fence/rally items and every unknown command.

Speed cap: a leg is flown at most at ``lambda / T`` (v-bar T <= lambda, the sample spacing along
the path never exceeds the detection radius, so a path through the ball within sqrt(3)/2 lambda of
its centre always has a sample inside it; the paper's 3 m/s with lambda = 0.5 m, T = 0.1 s is
v-bar T = 0.3 m) and at most at ``max_speed_mps`` when given; a higher speed is capped with a warning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from mavguide.config import GuidanceConfig
from mavguide.files.geodesy import GeoModel, GeoPoint, geodetic_to_ned
from mavguide.files.mission import (
    GLOBAL_FRAMES,
    Mission,
    MissionItem,
    Problem,
    command_label,
    format_problem,
    frame_label,
)

FloatArray = npt.NDArray[np.float64]
EndAction = Literal["hover", "land", "rtl"]

__all__ = [
    "DEFAULT_BOX_MARGIN_M",
    "DEFAULT_MIN_HEIGHT_M",
    "EndAction",
    "FlightPlan",
    "Problem",
    "format_problem",
    "mission_box",
    "needs_global_origin",
    "plan_mission",
]

DEFAULT_BOX_MARGIN_M = 5.0
DEFAULT_MIN_HEIGHT_M = 0.5  # a flight's lowest height above the ground (the box's bottom)

NAV_WAYPOINT, NAV_RTL, NAV_LAND, NAV_TAKEOFF, NAV_DELAY, DO_CHANGE_SPEED = 16, 20, 21, 22, 93, 178

# harmless to skip: they do not move the vehicle (the guidance flies the path and holds its heading)
SKIPPABLE: dict[int, str] = {
    80: "sets a region of interest, which only points the camera/heading",
    112: "only delays the DO commands after it, which are skipped or applied at once here",
    114: "only delays the DO commands after it, which are skipped or applied at once here",
    115: "the guidance holds its own heading (GuidanceConfig.yaw_deg)",
    181: "relay output",
    182: "relay output",
    183: "servo output",
    184: "servo output",
    187: "actuator output",
    189: "a marker for the autopilot's landing sequence",
    195: "camera/gimbal pointing",
    196: "camera/gimbal pointing",
    197: "camera/gimbal pointing",
    198: "camera/gimbal pointing",
    200: "camera control",
    201: "camera/gimbal pointing",
    202: "camera control",
    203: "camera control",
    204: "gimbal control",
    205: "gimbal control",
    206: "camera control",
    207: "the autopilot's own fence",
    211: "payload gripper",
    214: "camera control",
    216: "sprayer output",
    217: "a message to a script",
    218: "an auxiliary switch",
    220: "gimbal control",
    1000: "gimbal control",
    2000: "camera control",
    2001: "camera control",
    2500: "camera control",
    2501: "camera control",
}

REFUSED: dict[int, str] = {
    17: "loiters cannot be flown by the waypoint guidance; use NAV_WAYPOINT with a hold time (param1)",
    18: "loiters cannot be flown by the waypoint guidance; use NAV_WAYPOINT with a hold time (param1)",
    19: "loiters cannot be flown by the waypoint guidance; use NAV_WAYPOINT with a hold time (param1)",
    31: "loiters cannot be flown by the waypoint guidance; use NAV_WAYPOINT with a hold time (param1)",
    82: "spline paths cannot be flown (the guidance flies straight legs); use NAV_WAYPOINT",
    177: "jumps cannot be flown: the guidance flies the items once, in order; write the repeats out",
    179: "changing home in flight would move the relative altitudes and RTL; set home before the flight",
    176: "mode changes belong to the autopilot, not to the guidance",
    180: "parameter changes in flight are not supported",
    185: "flight termination cannot be part of a guided mission",
    186: "use the altitude of the waypoints instead",
    190: "rally landing cannot be flown by the guidance",
    191: "go-around cannot be flown by the guidance",
    192: "reposition cannot be flown by the guidance",
    193: "pause/continue cannot be flown by the guidance",
    208: "a parachute command must not be silently skipped",
    113: "altitude changes outside waypoints cannot be flown; use the altitude of the waypoints",
    5000: "fence items belong in a fence file (--fence), not in the mission",
    5001: "fence items belong in a fence file (--fence), not in the mission",
    5002: "fence items belong in a fence file (--fence), not in the mission",
    5003: "fence items belong in a fence file (--fence), not in the mission",
    5004: "fence items belong in a fence file (--fence), not in the mission",
    5100: "rally points are not mission items",
}


@dataclass(frozen=True)
class FlightPlan:
    """The waypoints the guidance flies, in local NED, with their own lambda (24), v-bar and hold.

    ``speed_mps[i]`` is the reference speed on the leg *to* waypoint i; ``lines[i]`` the file line it
    came from; ``kinds[i]`` one of "takeoff", "waypoint", "land_approach". ``problems`` empty means
    flyable.
    """

    waypoints_ned: FloatArray
    radius_m: FloatArray
    speed_mps: FloatArray
    hold_s: FloatArray
    lines: tuple[int, ...]
    end_action: EndAction
    warnings: tuple[Problem, ...]
    problems: tuple[Problem, ...]
    kinds: tuple[str, ...] = field(default=())

    @property
    def flyable(self) -> bool:
        return not self.problems and len(self.lines) > 0


def _with_json_path(p: Problem, paths: dict[int, str]) -> Problem:
    if p.json_path is not None or p.line is None or p.line not in paths:
        return p
    return Problem(p.line, p.message, paths[p.line])


def needs_global_origin(mission: Mission) -> bool:
    """Whether placing the mission needs the EKF origin's latitude and longitude: some waypoint or
    LAND has a latitude/longitude (a global frame with lat, lon not both 0). A mission of local-NED
    items (frame 1), or of "where the vehicle is" items (lat = lon = 0) with relative altitudes,
    flies without one (GPS-denied: the vehicle's EKF runs on external navigation, no origin)."""
    return any(it.command in (0, 16, 21) and it.frame in GLOBAL_FRAMES and not (it.x == 0.0 and it.y == 0.0)
               for it in mission.items)


def _item_ned(
    it: MissionItem, origin: GeoPoint, home: GeoPoint, start_ned: FloatArray, model: GeoModel
) -> tuple[FloatArray | None, str | None]:
    """The item's position in local NED, or a reason why it cannot be placed."""
    if it.frame in (10, 11):
        return None, (
            f"{it.label}: {frame_label(it.frame)} is relative to the terrain, which the guidance "
            "does not know; use frame 3 (relative to home) or 0 (AMSL)"
        )
    if it.frame == 1:
        return np.array([it.x, it.y, it.z], dtype=float), None
    if it.frame not in (0, 3, 5, 6):
        return None, f"{it.label}: {frame_label(it.frame)} is not supported (use frame 0, 3 or 1)"
    alt_amsl = it.z if it.frame in (0, 5) else home.alt_m + it.z
    if it.x == 0.0 and it.y == 0.0:  # ArduPilot: lat = lon = 0 means "where the vehicle is"
        d = float(geodetic_to_ned(origin.lat_deg, origin.lon_deg, alt_amsl, origin, model=model)[2])
        return np.array([start_ned[0], start_ned[1], d]), None
    return geodetic_to_ned(it.x, it.y, alt_amsl, origin, model=model), None


def plan_mission(
    mission: Mission,
    *,
    origin: GeoPoint,
    home: GeoPoint,
    start_ned: npt.ArrayLike,
    config: GuidanceConfig,
    max_speed_mps: float | None = None,
    model: GeoModel = "wgs84",
) -> FlightPlan:
    """Turn ``mission`` into a :class:`FlightPlan` around ``origin`` (see the module docstring).

    ``home`` is the datum of relative altitudes (frame 3); ``start_ned`` the vehicle's position when
    the mission starts (the takeoff point is above it; lat = lon = 0 items take its N and E).
    Never raises for anything in the file: every issue becomes a warning or a problem with its line.
    """
    start = np.asarray(start_ned, dtype=float).reshape(3)
    T = config.sample_time_s
    pts: list[FloatArray] = []
    radius: list[float] = []
    speed: list[float] = []
    hold: list[float] = []
    lines: list[int] = []
    kinds: list[str] = []
    speed_lines: list[int | None] = []  # the line that set each waypoint's speed
    warnings: list[Problem] = list(mission.warnings)
    problems: list[Problem] = []
    v_now, v_line = config.speed_mps, None
    end_action: EndAction = "hover"
    end_item: MissionItem | None = None
    home_d = float(geodetic_to_ned(home.lat_deg, home.lon_deg, home.alt_m, origin, model=model)[2])

    def add(p: FloatArray, lam: float, h: float, it: MissionItem, kind: str) -> None:
        pts.append(p)
        radius.append(lam)
        speed.append(v_now)
        hold.append(h)
        lines.append(it.line)
        kinds.append(kind)
        speed_lines.append(v_line)

    def warn(it: MissionItem, message: str) -> None:
        warnings.append(Problem(it.line, message))

    def refuse(it: MissionItem, message: str) -> None:
        problems.append(Problem(it.line, message))

    for it in mission.items:
        lab = it.label
        if end_item is not None:
            refuse(
                it,
                f"{lab}: comes after {end_item.label} (line {end_item.line}), "
                "which hands the vehicle to the autopilot; nothing may follow it",
            )
            continue
        cmd = it.command
        if cmd == NAV_WAYPOINT:
            p, why = _item_ned(it, origin, home, start, model)
            if p is None:
                refuse(it, str(why))
                continue
            h = it.param1
            if h < 0:
                refuse(it, f"{lab}: negative hold time {h:g} s (param1)")
                h = 0.0
            lam = config.radius_m
            if it.param2 > 0:
                lam = it.param2
            elif it.param2 < 0:
                warn(
                    it, f"{lab}: negative acceptance radius {it.param2:g} m (param2) ignored; using {lam:g} m"
                )
            if it.param3 != 0:
                warn(
                    it,
                    f"{lab}: pass radius {it.param3:g} m (param3) ignored; the "
                    "guidance flies through the waypoint's detection ball",
                )
            if it.param4 != 0:
                warn(
                    it,
                    f"{lab}: yaw {it.param4:g} deg (param4) ignored; the guidance "
                    f"holds heading {config.yaw_deg:g} deg",
                )
            if p[2] > home_d + 1e-6:
                refuse(
                    it,
                    f"{lab}: {p[2] - home_d:.1f} m below the altitude of home, i.e. below the ground "
                    "there; check the frame (0 = AMSL, 3 = relative to home)",
                )
            add(p, lam, h, it, "waypoint")
        elif cmd == NAV_TAKEOFF:
            if pts:
                refuse(it, f"{lab}: a takeoff after other waypoints cannot be flown")
                continue
            if it.frame == 1:
                d = it.z
            elif it.frame in (0, 5, 3, 6):
                alt = it.z if it.frame in (0, 5) else home.alt_m + it.z
                d = float(geodetic_to_ned(origin.lat_deg, origin.lon_deg, alt, origin, model=model)[2])
            else:
                _, why = _item_ned(it, origin, home, start, model)
                refuse(it, str(why))
                continue
            if d >= start[2] - 0.05:
                warn(
                    it, f"{lab}: the start point is already at or above the takeoff altitude; takeoff skipped"
                )
                continue
            add(np.array([start[0], start[1], d]), config.radius_m, 0.0, it, "takeoff")
        elif cmd == DO_CHANGE_SPEED:
            kind, v = int(it.param1), it.param2
            if kind in (2, 3):
                warn(
                    it,
                    f"{lab}: climb/descent speed (param1 = {kind}) ignored; the "
                    "guidance has one reference speed",
                )
            elif kind not in (0, 1):
                refuse(it, f"{lab}: unknown speed type {it.param1:g} (param1)")
            elif v > 0 or v == -2:
                v_now, v_line = (v if v > 0 else config.speed_mps), it.line
                if speed:  # ArduPilot: DO commands run while flying to the NAV item before them
                    speed[-1], speed_lines[-1] = v_now, v_line
            elif v in (0, -1):
                warn(it, f"{lab}: speed {v:g} means no change")
            else:
                refuse(it, f"{lab}: invalid speed {v:g} m/s (param2)")
        elif cmd == NAV_DELAY:
            if it.param1 < 0:
                refuse(
                    it,
                    f"{lab}: a delay until a time of day cannot be flown; give the delay in seconds (param1)",
                )
            elif not pts:
                refuse(it, f"{lab}: a delay before the first waypoint cannot be flown")
            else:
                hold[-1] += it.param1
        elif cmd in (NAV_LAND, NAV_RTL):
            end_item = it
            end_action = "land" if cmd == NAV_LAND else "rtl"
            if cmd == NAV_LAND and not (it.x == 0.0 and it.y == 0.0):
                p, why = _item_ned(it, origin, home, start, model)
                if p is None:
                    refuse(it, str(why))
                    continue
                prev = pts[-1] if pts else start
                if math.hypot(p[0] - prev[0], p[1] - prev[1]) > config.radius_m:
                    add(np.array([p[0], p[1], prev[2]]), config.radius_m, 0.0, it, "land_approach")
        elif cmd in SKIPPABLE:
            warn(it, f"{lab}: skipped ({SKIPPABLE[cmd]})")
        elif cmd in REFUSED:
            refuse(it, f"{lab}: {REFUSED[cmd]}")
        else:
            refuse(
                it,
                f"{lab}: unknown or unsupported command; the guidance cannot tell "
                "whether skipping it is safe",
            )

    # speed cap: v-bar T <= lambda of the waypoint flown to, and the configured maximum
    for i in range(len(speed)):
        cap = radius[i] / T
        if max_speed_mps is not None:
            cap = min(cap, max_speed_mps)
        if speed[i] > cap + 1e-12:
            src = f"set on line {speed_lines[i]}" if speed_lines[i] is not None else "configured"
            why = (
                f"v-bar T must not exceed lambda = {radius[i]:g} m"
                if cap == radius[i] / T
                else "the configured maximum"
            )
            warnings.append(
                Problem(
                    lines[i],
                    f"{command_label(16 if kinds[i] != 'takeoff' else 22)}: speed "
                    f"{speed[i]:g} m/s ({src}) capped to {cap:g} m/s ({why})",
                )
            )
            speed[i] = cap
    if not pts and not problems:
        problems.append(Problem(None, "the mission has no waypoint to fly"))
    # a .plan's items carry their JSON path: every finding on an item names it too
    paths = {it.line: it.json_path for it in mission.items if it.json_path}
    if paths:
        warnings = [_with_json_path(w, paths) for w in warnings]
        problems = [_with_json_path(p, paths) for p in problems]
    return FlightPlan(
        waypoints_ned=np.array(pts, dtype=float).reshape(-1, 3),
        radius_m=np.array(radius, dtype=float),
        speed_mps=np.array(speed, dtype=float),
        hold_s=np.array(hold, dtype=float),
        lines=tuple(lines),
        end_action=end_action,
        warnings=tuple(warnings),
        problems=tuple(problems),
        kinds=tuple(kinds),
    )


def mission_box(
    waypoints_ned: npt.ArrayLike,
    margin_m: float = DEFAULT_BOX_MARGIN_M,
    *,
    start_ned: npt.ArrayLike | None = None,
    ground_d: float | None = None,
    min_height_m: float = DEFAULT_MIN_HEIGHT_M,
) -> tuple[FloatArray, FloatArray]:
    """The position box (3) for a user's mission, in EKF-origin NED. Returns (lo, hi).

    N, E and the top (smallest D): the bounding box of the waypoints and the start point (default:
    the origin), grown by ``margin_m``. The lowest point (largest D) is ``min_height_m`` above the
    ground under the mission: ``hi[2] = ground_d - min_height_m``, never below the ground and not
    grown by the margin (take-off and landing below it are the service's, outside the box).

    ``ground_d``: D of the ground, the vehicle's home (HOME_POSITION in EKF-origin NED) or the start
    position when the vehicle is landed. When the caller does not know it (None), the ground is taken
    at the EKF origin's altitude (D = 0: ArduPilot sets the origin at GPS lock, on the ground), or at
    the start point if that is lower (``max(0, start D)``: a vehicle standing below the origin).
    The top is at least ``margin_m`` above the lowest point, so a box exists even for a mission whose
    waypoints are all too low (they are then outside it, and refused).
    """
    if not (math.isfinite(margin_m) and margin_m > 0):
        raise ValueError(f"the box margin must be a positive number of metres, got {margin_m}")
    if not (math.isfinite(min_height_m) and min_height_m >= 0):
        raise ValueError(f"the minimum height must be a number of metres >= 0, got {min_height_m}")
    pts = np.asarray(waypoints_ned, dtype=float).reshape(-1, 3)
    start = np.zeros(3) if start_ned is None else np.asarray(start_ned, dtype=float).reshape(3)
    if ground_d is None:
        ground = max(0.0, float(start[2]))
    else:
        ground = float(ground_d)
        if not math.isfinite(ground):
            raise ValueError(f"ground_d must be a finite D in metres, got {ground_d}")
    allp = np.vstack([pts, start.reshape(1, 3)])
    lo = allp.min(axis=0) - margin_m
    hi = allp.max(axis=0) + margin_m
    hi[2] = ground - min_height_m
    lo[2] = min(lo[2], hi[2] - margin_m)
    return lo, hi
