"""``mavguide check``: explain a mission (and its obstacles / fence) before flight, and find what would fail.

Prints the reference points (EKF origin, vehicle home, the mission's home row) and the offsets
between them, each waypoint in EKF-origin NED with its lambda and v-bar, each obstacle as halfspaces
(with the frame its file declared), and every problem: a home row too far from the vehicle's home
(the wrong mission for this field), a command that cannot be flown, a waypoint inside an obstacle
or closer than its safety margin, a leg that passes through an obstacle (or its margin), a point
outside the position box (whose lowest point is ``--min-height`` above the ground; a start point
below it, on the ground, is the take-off's).
Warnings (skipped commands, capped speeds, a perceived obstacle with no face separating a leg's two
waypoints (16)-(17)) do not make the mission unflyable.
Then the plan becomes what is flown (:func:`mavguide.planning.pipeline.plan_flight`: the vehicle
limits, the detours when configured) and, unless the plan has problems or ``--no-predict`` is given,
the flight is predicted on the guidance's design model with the response lag
(:mod:`mavguide.planning.predict`): per obstacle the closest approach, per waypoint the overshoot,
the mission time; a predicted entry into an obstacle or its margin is a problem.

Exit status: 0 flyable, 1 readable but not flyable, 2 unreadable input (or bad options).
With ``--json`` stdout is exactly one JSON object (see :func:`report_json`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mavguide.config import ConfigError, GuidanceConfig, load_model, load_yaml_file
from mavguide.files.fence import fence_source, load_fence
from mavguide.files.frames import (
    DEFAULT_MAX_HOME_DISTANCE_M,
    Frames,
    frame_offsets,
    home_row_problem,
    mission_home_point,
    offset_lines,
)
from mavguide.files.geodesy import GeoPoint
from mavguide.files.mission import (
    Mission,
    MissionError,
    Problem,
    command_label,
    format_problem,
    load_mission,
)
from mavguide.files.obstacles import NamedObstacle, load_obstacle_set
from mavguide.files.plan import (
    DEFAULT_BOX_MARGIN_M,
    DEFAULT_MIN_HEIGHT_M,
    FlightPlan,
    mission_box,
    needs_global_origin,
    plan_mission,
)
from mavguide.guidance.polytope import Polytope
from mavguide.planning.pipeline import PlannedFlight, plan_flight

FloatArray = npt.NDArray[np.float64]
_TOL = 1e-9


class UsageError(Exception):
    """A bad option value (exit 2)."""


# -- geometry -------------------------------------------------------------------------------------------
def segment_enters(poly: Polytope, a: npt.ArrayLike, b: npt.ArrayLike) -> bool:
    """Whether the segment [a, b] passes through the open interior {A p < b} (Cyrus-Beck clipping)."""
    p0 = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - p0
    num = poly.b - poly.A @ p0
    den = poly.A @ d
    t_lo, t_hi = 0.0, 1.0
    for n_i, d_i in zip(num, den, strict=True):
        if abs(d_i) < 1e-15:
            if n_i <= _TOL:
                return False
        elif d_i > 0:
            t_hi = min(t_hi, n_i / d_i)
        else:
            t_lo = max(t_lo, n_i / d_i)
        if t_lo >= t_hi:
            return False
    mid = p0 + 0.5 * (t_lo + t_hi) * d
    return poly.penetration(mid) > _TOL


def separating_face(poly: Polytope, a: npt.ArrayLike, b: npt.ArrayLike) -> int | None:
    """The first face s with both points in its external side (16) (A_s p >= b_s), or None."""
    s = (poly.A @ np.asarray(a, dtype=float) - poly.b >= -_TOL) & (
        poly.A @ np.asarray(b, dtype=float) - poly.b >= -_TOL
    )
    idx = np.flatnonzero(s)
    return int(idx[0]) if idx.size else None


# -- the report -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Finding:
    """A problem or warning, with the kind of file its line refers to ("mission", "fence", "obstacles")."""

    file: str
    problem: Problem


@dataclass(frozen=True)
class Report:
    plan: FlightPlan
    obstacles: list[NamedObstacle]
    box_lo: FloatArray
    box_hi: FloatArray
    box_source: str
    origin: GeoPoint | None
    origin_source: str
    start_ned: FloatArray
    problems: list[Finding]
    warnings: list[Finding]
    frames: Frames | None = None
    ground_d: float | None = None
    min_height_m: float = DEFAULT_MIN_HEIGHT_M
    obstacle_frame: str | None = None
    obstacle_offset_ned: tuple[float, float, float] | None = None
    flight: PlannedFlight | None = None


def _wp_name(plan: FlightPlan, i: int) -> str:
    kind = plan.kinds[i] if i < len(plan.kinds) else "waypoint"
    label = {"takeoff": "takeoff point", "land_approach": "landing point"}.get(kind, "waypoint")
    return f"{label} {i + 1}"


def analyse(
    plan: FlightPlan,
    obstacles: list[NamedObstacle],
    box: tuple[FloatArray, FloatArray],
    start_ned: FloatArray,
    perception_m: float,
    *,
    detours: bool = False,
) -> tuple[list[Problem], list[Problem]]:
    """Geometric problems and warnings of a plan against obstacles and the position box (lines: mission).

    ``detours``: the planner will route legs around the obstacles they cross or pass too close to
    (``GuidanceConfig.detours``), so those legs are warnings here; whether a path exists, and what the
    detoured flight does, is the pipeline's (:func:`mavguide.planning.pipeline.plan_flight`)."""
    problems: list[Problem] = []
    warnings: list[Problem] = []
    lo, hi = box
    pts = [start_ned] + [np.asarray(p) for p in plan.waypoints_ned]
    names = ["the start point"] + [_wp_name(plan, i) for i in range(len(plan.lines))]
    lines: list[int | None] = [None, *plan.lines]

    raws = [ob.raw() for ob in obstacles]
    seen: dict[int, Polytope] = {}  # obstacle index -> grown by beta (faces moved out: conservative)

    def perceived(i: int) -> Polytope:
        if i not in seen:
            seen[i] = obstacles[i].polytope.expanded(perception_m)
        return seen[i]

    def fmt(p: FloatArray) -> str:
        return f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"

    for k, (p, name, line) in enumerate(zip(pts, names, lines, strict=True)):
        above = p.copy()
        if k == 0:  # the start point may lie below the box (on the ground): the take-off is outside it
            above[2] = min(above[2], hi[2])
        if np.any(above < lo - _TOL) or np.any(above > hi + _TOL):
            low = " (lower than its lowest point, the minimum height above the ground)" if (
                p[2] > hi[2] + _TOL and np.all(p[:2] >= lo[:2] - _TOL) and np.all(p[:2] <= hi[:2] + _TOL)
            ) else ""
            problems.append(
                Problem(
                    line,
                    f"{name} {fmt(p)} is outside the position box "
                    f"N [{lo[0]:.1f}, {hi[0]:.1f}], E [{lo[1]:.1f}, {hi[1]:.1f}], "
                    f"D [{lo[2]:.1f}, {hi[2]:.1f}]{low}",
                )
            )
        for ob, raw in zip(obstacles, raws, strict=True):
            if raw.contains(p):
                problems.append(
                    Problem(
                        line,
                        f"{name} {fmt(p)} is inside obstacle '{ob.name}' ({raw.penetration(p):.2f} m deep)",
                    )
                )
            elif ob.polytope.contains(p):
                problems.append(
                    Problem(
                        line,
                        f"{name} {fmt(p)} is closer to obstacle '{ob.name}' than its "
                        f"safety margin of {ob.margin_m:g} m",
                    )
                )
    for k in range(1, len(pts)):
        a, b = pts[k - 1], pts[k]
        leg = f"the leg from {names[k - 1]} to {names[k]}"
        leg_issues = warnings if detours else problems
        routed = "; detour waypoints go around it" if detours else ""
        for i, (ob, raw) in enumerate(zip(obstacles, raws, strict=True)):
            if segment_enters(raw, a, b):
                leg_issues.append(Problem(lines[k], f"{leg} passes through obstacle '{ob.name}'{routed}"))
            elif ob.margin_m > 0 and segment_enters(ob.polytope, a, b):
                leg_issues.append(
                    Problem(
                        lines[k],
                        f"{leg} passes closer to obstacle '{ob.name}' than its "
                        f"safety margin of {ob.margin_m:g} m{routed}",
                    )
                )
            elif detours:
                continue           # the planner inserts waypoints where no face qualifies
            elif (
                perception_m > 0
                and separating_face(ob.polytope, a, b) is None
                and segment_enters(perceived(i), a, b)
            ):
                warnings.append(
                    Problem(
                        lines[k],
                        f"{leg} passes within the perception radius of obstacle "
                        f"'{ob.name}', but no face of it has both waypoints outside "
                        "(paper (16)-(17)): its constraint cannot be formed there",
                    )
                )
    return problems, warnings


def _parse_triple(text: str, what: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in text.split(",")]
    vals = [float(p) if p else math.nan for p in parts] if len(parts) == 3 else []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{what} must be three numbers separated by commas, got {text!r}")
    return vals[0], vals[1], vals[2]


def parse_origin(text: str, option: str = "--origin") -> GeoPoint:
    """``lat,lon,alt`` (degrees, degrees, metres AMSL) -> GeoPoint; UsageError if malformed."""
    try:
        lat, lon, alt = _parse_triple(text, f"{option} (lat,lon,alt)")
    except ValueError:
        raise UsageError(f"{option} must be lat,lon,alt in degrees and metres AMSL, got {text!r}") from None
    try:
        return GeoPoint(lat, lon, alt)
    except ValueError as e:
        raise UsageError(f"{option}: {e}") from None


def load_guidance_config(path: str | Path) -> tuple[GuidanceConfig, bool]:
    """A GuidanceConfig from YAML (its ``guidance:`` section if any), and whether it sets the box."""
    raw = load_yaml_file(path)
    if isinstance(raw, dict) and ("guidance" in raw or "mission" in raw):  # a service config
        raw = raw.get("guidance")
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            raise ConfigError(f"{path}: guidance: expected a mapping of settings")
    cfg = load_model(path, GuidanceConfig, data=raw if raw is not None else {})
    sets_box = bool({"r_min_ned", "r_max_ned"} & cfg.model_fields_set)
    return cfg, sets_box


def _number(section: dict[str, Any], key: str, path: str) -> float | None:
    v = section.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ConfigError(f"{path}: mission.{key}: expected a positive number, got {v!r}")
    return float(v)


def apply_service_config(args: argparse.Namespace) -> None:
    """Fill what the command line left open from a service configuration's ``mission:`` section.

    ``file``, ``obstacles``, ``fence`` (relative to the configuration file), ``box_margin_m``,
    ``max_speed_mps``, ``min_height_m`` and ``max_home_distance_m``: so
    ``mavguide check --config CONFIG`` checks what ``mavguide run`` would fly.
    """
    if not args.config:
        return
    raw = load_yaml_file(args.config)
    section = raw.get("mission") if isinstance(raw, dict) else None
    if not isinstance(section, dict):
        return
    base = Path(args.config).parent
    for key, attr in (("file", "mission"), ("obstacles", "obstacles"), ("fence", "fence")):
        value = section.get(key)
        if getattr(args, attr) is None and isinstance(value, str) and value:
            setattr(args, attr, str(base / value))
    if args.box_margin is None:
        args.box_margin = _number(section, "box_margin_m", str(args.config))
    if args.max_speed is None:
        args.max_speed = _number(section, "max_speed_mps", str(args.config))
    if getattr(args, "max_home_distance", None) is None:
        args.max_home_distance = _number(section, "max_home_distance_m", str(args.config))
    if getattr(args, "min_height", None) is None:
        v = section.get("min_height_m")
        if v is not None:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"{args.config}: mission.min_height_m: expected a number >= 0, got {v!r}")
            args.min_height = float(v)


def _vehicle_sources(args: argparse.Namespace) -> tuple[Mission, tuple[Any, ...]]:
    """``--vehicle``: the mission (item 0, the vehicle's home, as the home row; PX4's has no home item,
    so :func:`mavguide.mission_cli.fetch_vehicle_plan` puts its HOME_POSITION there) and the fence items
    the vehicle holds; ``args.mission`` becomes the vehicle's label, which every message names."""
    from mavguide.files.vehicle_items import MISSION_TYPE_MISSION, mission_from_vehicle, vehicle_label
    from mavguide.mission_cli import CliError, fetch_vehicle_plan
    from mavguide.service.config import LinkConfig

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    link = LinkConfig()
    try:
        plan, note = fetch_vehicle_plan(args.vehicle, baud=link.baud, system_id=link.system_id,
                                        component_id=link.component_id, target_system=link.target_system,
                                        timeout_s=args.timeout, need_fence=False,
                                        out=lambda line: print(line, file=sys.stderr, flush=True))
    except CliError as e:
        raise UsageError(f"--vehicle {args.vehicle}: {e}") from None
    if note:
        print(f"no fence: {note}", file=sys.stderr)
    args.mission = vehicle_label(args.vehicle, MISSION_TYPE_MISSION)
    return mission_from_vehicle(plan.items, args.mission), tuple(plan.fence_items)


def build_report(args: argparse.Namespace) -> Report:
    """Everything ``check`` prints; raises ConfigError / UsageError for unreadable input."""
    vehicle_fence: tuple[Any, ...] = ()
    mission_v: Mission | None = None
    from_vehicle = getattr(args, "vehicle", None)
    if from_vehicle and (args.mission or args.fence):
        raise UsageError("--vehicle checks the vehicle's own mission and fence: give no --mission or --fence")
    apply_service_config(args)
    if from_vehicle:
        mission_v, vehicle_fence = _vehicle_sources(args)
        args.fence = None
    if not args.mission:
        raise UsageError("give --mission FILE (or a --config whose mission: section names the file)")
    if args.box_margin is None:
        args.box_margin = DEFAULT_BOX_MARGIN_M
    config, config_box = load_guidance_config(args.config) if args.config else (GuidanceConfig(), False)
    mission: Mission = mission_v if mission_v is not None else load_mission(args.mission)
    start = np.array(_parse_triple(args.start, "--start (N,E,D)") if args.start else (0.0, 0.0, 0.0))
    vehicle_home = parse_origin(args.home, "--home") if getattr(args, "home", None) else None
    h = mission.home
    if args.origin:
        origin: GeoPoint | None = parse_origin(args.origin)
        origin_source = "--origin"
    elif vehicle_home is not None:
        origin, origin_source = vehicle_home, "the vehicle's home (--home)"
    elif h is not None and h.frame in (0, 5, 3, 6):
        origin = GeoPoint(h.x, h.y, h.z if h.frame in (0, 5) else 0.0)
        origin_source = f"the home row (line {h.line})"
    else:
        origin, origin_source = None, "none"
    findings_w: list[Finding] = []
    needs_geo = needs_global_origin(mission)  # a position given as latitude/longitude
    if origin is None:
        if needs_geo:
            raise UsageError(
                f"{args.mission}: the mission has no home row to take the origin from: "
                "give --origin lat,lon,alt"
            )
        origin_geo = GeoPoint(0.0, 0.0, 0.0)
    else:
        origin_geo = origin
    relative_home_row = h is not None and h.frame in (3, 6)
    if relative_home_row and not args.origin and vehicle_home is None:
        assert h is not None
        if any(it.frame in (0, 5) for it in mission.items if it.command in (16, 21, 22)):
            findings_w.append(
                Finding(
                    "mission",
                    Problem(
                        h.line,
                        "the home row has a relative altitude, so AMSL (frame 0) items are placed as if home "
                        "were at 0 m AMSL: give --origin lat,lon,alt (or --home)",
                    ),
                )
            )
    frames: Frames | None = None
    if origin is not None:
        # the home row's altitude, when relative, is above the vehicle's home (--home, else --origin)
        datum = vehicle_home if vehicle_home is not None else (origin if args.origin else None)
        mission_home = mission_home_point(mission, relative_to=datum)
        from_row = origin_source.startswith("the home row")
        if mission_home is None and from_row and not (h and h.x == h.y == 0.0):
            mission_home = origin  # a relative home row is the origin itself (at 0 m AMSL, warned above)
        frames = Frames(origin, vehicle_home, mission_home, model=args.geodesy)
    # relative altitudes are above the vehicle's home: --home, else where the vehicle's EKF origin is
    plan_home = vehicle_home if vehicle_home is not None else origin_geo
    plan = plan_mission(
        mission,
        origin=origin_geo,
        home=plan_home,
        start_ned=start,
        config=config,
        max_speed_mps=args.max_speed,
        model=args.geodesy,
    )
    margin = args.box_margin
    if not (math.isfinite(margin) and margin > 0):
        raise UsageError(f"--box-margin must be a positive number of metres, got {margin}")
    min_height = DEFAULT_MIN_HEIGHT_M if args.min_height is None else args.min_height
    if not (math.isfinite(min_height) and min_height >= 0):
        raise UsageError(f"--min-height must be a number of metres >= 0, got {min_height}")
    max_home = DEFAULT_MAX_HOME_DISTANCE_M if args.max_home_distance is None else args.max_home_distance
    if not (math.isfinite(max_home) and max_home > 0):
        raise UsageError(f"--max-home-distance must be a positive number of metres, got {max_home}")
    # the ground under the mission: the vehicle's home; without --home the origin's altitude (or the start)
    ground_d = float(frames.ned(vehicle_home)[2]) if frames is not None and vehicle_home is not None else None
    lo, hi = mission_box(
        plan.waypoints_ned, margin, start_ned=start, ground_d=ground_d, min_height_m=min_height
    )
    ground_shown = ground_d if ground_d is not None else float(hi[2] + min_height)
    box_source = f"the mission's bounding box + {margin:g} m, lowest point {min_height:g} m above the ground"
    far = home_row_problem(frames, max_home) if frames is not None else None
    home_findings = [Finding("mission", Problem(h.line if h else None, far))] if far else []
    fence_obstacles: list[NamedObstacle] = []
    fence_path = fence_source(args.mission, args.fence)   # a .plan mission brings its own geofence
    if fence_path is not None and args.fence is None:
        findings_w.append(Finding("fence", Problem(None, f"the geofence of {args.mission} is used")))
        args.fence = fence_path
    if args.fence or vehicle_fence:
        where = args.fence or f"{args.mission} fence"
        if frames is None:
            raise UsageError(f"{where}: a fence needs the origin: give --origin lat,lon,alt")
        d_range = (float(lo[2]), float(hi[2]))
        if vehicle_fence:
            from mavguide.files.vehicle_items import MISSION_TYPE_FENCE, fence_from_vehicle, vehicle_label

            fence = fence_from_vehicle(vehicle_fence, vehicle_label(str(from_vehicle), MISSION_TYPE_FENCE),
                                       frames=frames, d_range=d_range)
        else:
            fence = load_fence(args.fence, frames=frames, d_range=d_range)
        fence_obstacles = fence.obstacles
        findings_w += [Finding("fence", w) for w in fence.warnings]
        if fence.inclusion_box_ned is not None:
            lo, hi = fence.inclusion_box_ned
            box_source = "the inclusion fence"
    if config_box:
        lo, hi = np.array(config.r_min_ned), np.array(config.r_max_ned)
        box_source = "the configuration (r_min_ned, r_max_ned)"
    obstacles = list(fence_obstacles)
    obstacle_frame: str | None = None
    obstacle_offset: tuple[float, float, float] | None = None
    if args.obstacles:
        oset = load_obstacle_set(
            args.obstacles,
            frames=frames,
            box_top_d=float(lo[2]),
            model=None if frames is not None else args.geodesy,
        )
        obstacles += oset.obstacles
        obstacle_frame, obstacle_offset = oset.frame, oset.offset_ned
    names = [o.name for o in obstacles]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"obstacle names used twice (fence and obstacle file): {', '.join(dup)}")
    geo_problems, geo_warnings = analyse(plan, obstacles, (lo, hi), start, config.perception_m,
                                         detours=config.detours)
    problems = (
        home_findings
        + [Finding("mission", p) for p in plan.problems]
        + [Finding("mission", p) for p in geo_problems]
    )
    warnings = (
        [Finding("mission", w) for w in plan.warnings]
        + findings_w
        + [Finding("mission", w) for w in geo_warnings]
    )
    flight: PlannedFlight | None = None
    if len(plan.lines) > 0:
        flown = GuidanceConfig.model_validate(
            {**config.model_dump(), "r_min_ned": tuple(map(float, lo)), "r_max_ned": tuple(map(float, hi))})
        flight = plan_flight(
            flown, start, plan.waypoints_ned, radius_m=plan.radius_m, speed_mps=plan.speed_mps,
            hold_s=plan.hold_s, obstacles=[o.polytope for o in obstacles],
            raw_obstacles=[o.raw() for o in obstacles], names=[o.name for o in obstacles],
            margins_m=[o.margin_m for o in obstacles],
            predict=not problems and not getattr(args, "no_predict", False),
            waypoint_names=[_wp_name(plan, i) for i in range(len(plan.lines))],
        )
        problems += [Finding("mission", Problem(None, m)) for m in flight.problems]
        warnings += [Finding("mission", Problem(None, m)) for m in flight.warnings]
    return Report(
        plan,
        obstacles,
        np.asarray(lo, float),
        np.asarray(hi, float),
        box_source,
        origin,
        origin_source,
        start,
        problems,
        warnings,
        frames=frames,
        ground_d=ground_shown,
        min_height_m=min_height,
        obstacle_frame=obstacle_frame,
        obstacle_offset_ned=obstacle_offset,
        flight=flight,
    )


def _point_json(p: GeoPoint | None) -> dict[str, float] | None:
    return None if p is None else {"lat_deg": p.lat_deg, "lon_deg": p.lon_deg, "alt_m": p.alt_m}


def _frames_json(f: Frames | None) -> dict[str, Any] | None:
    if f is None:
        return None
    return {
        "ekf_origin": _point_json(f.ekf_origin),
        "vehicle_home": _point_json(f.vehicle_home),
        "mission_home": _point_json(f.mission_home),
        "offsets": [o.as_dict() for o in frame_offsets(f)],
    }


def _finding_json(f: Finding) -> dict[str, Any]:
    out: dict[str, Any] = {"line": f.problem.line, "message": f.problem.message, "file": f.file}
    if f.problem.json_path is not None:     # a QGroundControl .plan: the value concerned
        out["json_path"] = f.problem.json_path
    return out


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None else round(float(x), nd)


def prediction_json(f: PlannedFlight | None) -> dict[str, Any] | None:
    """The ``prediction`` object of ``--json`` (None when the prediction was skipped): the model
    (``response_lag_s``, ``start_ned``), ``mission_time_s``, ``completed``, ``steps``, per obstacle
    ``name``, ``closest_m``, ``depth_m``, ``at_ned``, ``time_s``, ``entered``, ``within_margin``,
    ``margin_m``, per planned waypoint ``index``, ``reached``, ``time_s``, ``overshoot_m``, and its
    ``problems``. Lengths in m (mm resolution), times in s."""
    if f is None or f.prediction is None:
        return None
    pr = f.prediction
    return {
        "model": "design model p'' = a, a' = (u - a) / response_lag_s",
        "response_lag_s": f.config.response_lag_s,
        "start_ned": [_r(x) for x in f.start_ned],
        "mission_time_s": _r(pr.mission_time_s, 2),
        "completed": pr.completed,
        "steps": pr.steps,
        "obstacles": [
            {"name": o.name, "closest_m": _r(o.closest_m), "depth_m": _r(o.depth_m),
             "at_ned": [_r(x) for x in o.at_ned], "time_s": _r(o.time_s, 2), "entered": o.entered,
             "within_margin": o.within_margin, "margin_m": o.margin_m}
            for o in pr.obstacles
        ],
        "waypoints": [
            {"index": w.index, "reached": w.reached, "time_s": _r(w.time_s, 2),
             "overshoot_m": _r(w.overshoot_m)}
            for w in pr.waypoints
        ],
        "problems": list(pr.problems),
    }


def _planned_json(f: PlannedFlight | None) -> list[dict[str, Any]]:
    if f is None:
        return []
    return [
        {"ned": [float(x) for x in w], "inserted": bool(ins), "source_index": int(s)}
        for w, ins, s in zip(f.waypoints_ned, f.inserted, f.source_index, strict=True)
    ]


def report_json(r: Report) -> dict[str, Any]:
    """The ``--json`` object: waypoints_ned, obstacles (name, A, b; interior A p <= b, margin applied),
    problems and warnings (line, message, file kind), plus radius_m, speed_mps, hold_s, lines, kinds,
    end_action, position_box_ned, origin, frames (ekf_origin, vehicle_home, mission_home as lat_deg /
    lon_deg / alt_m or null, and offsets: point, from, n_m, e_m, d_m, horizontal_m), obstacle_frame
    (frame, offset_ned: the translation applied to the obstacle file), ground_d, min_height_m,
    planned_waypoints_ned (ned, inserted, source_index: what is flown after the detours),
    prediction (:func:`prediction_json`, null when skipped) and flyable. No file paths and no timings
    appear in it."""
    p = r.plan
    return {
        "flyable": not r.problems and len(p.lines) > 0,
        "waypoints_ned": p.waypoints_ned.tolist(),
        "radius_m": p.radius_m.tolist(),
        "speed_mps": p.speed_mps.tolist(),
        "hold_s": p.hold_s.tolist(),
        "lines": list(p.lines),
        "kinds": list(p.kinds),
        "end_action": p.end_action,
        "start_ned": r.start_ned.tolist(),
        "origin": None
        if r.origin is None
        else {"lat_deg": r.origin.lat_deg, "lon_deg": r.origin.lon_deg, "alt_m": r.origin.alt_m},
        "frames": _frames_json(r.frames),
        "obstacle_frame": None
        if r.obstacle_frame is None
        else {"frame": r.obstacle_frame, "offset_ned": list(r.obstacle_offset_ned or (0.0, 0.0, 0.0))},
        "ground_d": r.ground_d,
        "min_height_m": r.min_height_m,
        "position_box_ned": {"lo": r.box_lo.tolist(), "hi": r.box_hi.tolist()},
        "obstacles": [
            {"name": o.name, "A": o.polytope.A.tolist(), "b": o.polytope.b.tolist(), "margin_m": o.margin_m}
            for o in r.obstacles
        ],
        "planned_waypoints_ned": _planned_json(r.flight),
        "prediction": prediction_json(r.flight),
        "problems": [_finding_json(f) for f in r.problems],
        "warnings": [_finding_json(f) for f in r.warnings],
    }


def _paths(args: argparse.Namespace) -> dict[str, str]:
    return {
        "mission": args.mission,
        "fence": args.fence or "fence",
        "obstacles": args.obstacles or "obstacles",
    }


def report_text(r: Report, args: argparse.Namespace) -> str:
    """The human-readable report."""
    p, paths = r.plan, _paths(args)
    out: list[str] = []
    o = r.origin
    where = f"{o.lat_deg:.7f}, {o.lon_deg:.7f}, {o.alt_m:.2f} m AMSL" if o else "none (local frame only)"
    out.append(f"mission {args.mission}: {len(p.lines)} waypoint(s), origin {where} from {r.origin_source}")
    if r.frames is not None:
        out += offset_lines(r.frames)
    out.append(f"start point (NED): ({r.start_ned[0]:.2f}, {r.start_ned[1]:.2f}, {r.start_ned[2]:.2f})")
    out.append("   #  line  kind           N m       E m       D m   lambda m  v-bar m/s  hold s")
    for i, w in enumerate(p.waypoints_ned):
        out.append(
            f"{i + 1:4d}  {p.lines[i]:4d}  {p.kinds[i]:<12s}{w[0]:9.2f} {w[1]:9.2f} {w[2]:9.2f} "
            f"{p.radius_m[i]:9.2f} {p.speed_mps[i]:10.2f} {p.hold_s[i]:7.1f}"
        )
    end = {"hover": "hover at the last waypoint", "land": "hand over to LAND", "rtl": "hand over to RTL"}
    out.append(f"end: {end[p.end_action]}")
    lo, hi = r.box_lo, r.box_hi
    out.append(
        f"position box ({r.box_source}): N [{lo[0]:.2f}, {hi[0]:.2f}]  E [{lo[1]:.2f}, {hi[1]:.2f}]  "
        f"D [{lo[2]:.2f}, {hi[2]:.2f}]"
    )
    if r.ground_d is not None:
        out.append(f"ground under the mission: D {r.ground_d:.2f}; minimum height {r.min_height_m:g} m")
    if r.obstacle_frame is not None and r.obstacle_offset_ned is not None:
        n, e, d = r.obstacle_offset_ned
        out.append(
            f"obstacle file frame: {r.obstacle_frame}, moved by N {n:+.2f} E {e:+.2f} D {d:+.2f} m "
            "into EKF-origin NED"
        )
    if r.obstacles:
        out.append(f"obstacles: {len(r.obstacles)} (interior: A p <= b, EKF-origin NED, margin applied)")
        for ob in r.obstacles:
            out.append(f"  {ob.name}: {ob.polytope.A.shape[0]} faces, margin {ob.margin_m:g} m")
            for a, b in zip(ob.polytope.A, ob.polytope.b, strict=True):
                out.append(f"    {a[0]:+.4f} N {a[1]:+.4f} E {a[2]:+.4f} D <= {b:+.4f}")
    out += _flight_text(r)
    for title, items in (("warnings", r.warnings), ("problems", r.problems)):
        if items:
            out.append(f"{title}:")
            out += [f"  {format_problem(paths[f.file], f.problem)}" for f in items]
    if r.problems:
        out.append(f"NOT FLYABLE: {len(r.problems)} problem(s)")
    else:
        out.append("flyable")
    return "\n".join(out)


def _flight_text(r: Report) -> list[str]:
    f = r.flight
    if f is None:
        return []
    out: list[str] = []
    if f.inserted.any():
        out.append("planned waypoints (detour points inserted, marked +):")
        out.append("   #        N m       E m       D m   from")
        for i, (w, ins, s) in enumerate(zip(f.waypoints_ned, f.inserted, f.source_index, strict=True)):
            what = f"+ detour before waypoint {s + 1}" if ins else f"  waypoint {s + 1}"
            out.append(f"{i + 1:4d}  {w[0]:9.2f} {w[1]:9.2f} {w[2]:9.2f}   {what}")
    pr = f.prediction
    if pr is None:
        out.append("prediction: skipped" + (" (--no-predict)" if not f.problems and not r.problems else
                                           " (the plan has problems)"))
        return out
    s = f.start_ned
    t = f"{pr.mission_time_s:.1f} s" if pr.mission_time_s is not None else "not reached"
    out.append(
        f"prediction (design model, {f.config.response_lag_s:g} s response lag, from rest at "
        f"({s[0]:.2f}, {s[1]:.2f}, {s[2]:.2f})): mission time {t}"
    )
    if pr.obstacles:
        out.append("  obstacle              closest m  depth m        at N, E, D     t s")
        for o in pr.obstacles:
            flag = "  ENTERED" if o.entered else ("  WITHIN MARGIN" if o.within_margin else "")
            a = o.at_ned
            out.append(f"  {o.name:<20s} {o.closest_m:9.2f} {o.depth_m:8.2f}  {a[0]:6.1f} {a[1]:6.1f} "
                       f"{a[2]:6.1f} {o.time_s:7.1f}{flag}")
    out.append("  waypoint   reached at s  overshoot m")
    for w in pr.waypoints:
        at = f"{w.time_s:12.1f}" if w.time_s is not None else "         not"
        out.append(f"  {w.index + 1:8d} {at} {w.overshoot_m:12.2f}")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mission", metavar="FILE", help="Mission Planner waypoint file (QGC WPL 110); default: the config's"
    )
    parser.add_argument(
        "--vehicle", metavar="CONNECTION",
        help="check the mission and fence the vehicle holds (downloaded over MAVLink, e.g. "
        "udpout:127.0.0.1:14550 or /dev/ttyACM0) instead of files; its home (item 0; on PX4, "
        "whose mission has none, its HOME_POSITION) is the home row")
    parser.add_argument("--timeout", type=float, default=30.0, metavar="S",
                        help="--vehicle: wait at most S s for its heartbeat and for each download")
    parser.add_argument("--obstacles", metavar="FILE", help="obstacle YAML file")
    parser.add_argument(
        "--fence", metavar="FILE", help="Mission Planner fence file (QGC WPL fence items or lat lon)"
    )
    parser.add_argument(
        "--origin",
        metavar="LAT,LON,ALT",
        help="the EKF origin (degrees, degrees, m AMSL); default: the mission's home row",
    )
    parser.add_argument(
        "--home",
        metavar="LAT,LON,ALT",
        help="the vehicle's home, HOME_POSITION (degrees, degrees, m AMSL): the ground and the datum of "
        "relative altitudes; default: where the EKF origin is",
    )
    parser.add_argument(
        "--max-home-distance",
        type=float,
        default=None,
        metavar="M",
        help="refuse a mission whose home row is farther than this from --home "
        f"(default: the config's mission.max_home_distance_m, else {DEFAULT_MAX_HOME_DISTANCE_M:g})",
    )
    parser.add_argument(
        "--min-height",
        type=float,
        default=None,
        metavar="M",
        help="the position box's lowest point above the ground "
        f"(default: the config's mission.min_height_m, else {DEFAULT_MIN_HEIGHT_M:g})",
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="GuidanceConfig YAML, or a service config (its guidance: and mission: sections)",
    )
    parser.add_argument(
        "--start", metavar="N,E,D", help="the vehicle's start point in local NED (default 0,0,0)"
    )
    parser.add_argument(
        "--box-margin",
        type=float,
        default=None,
        metavar="M",
        help=f"margin (m) around the mission's box (default: the config's, else {DEFAULT_BOX_MARGIN_M:g})",
    )
    parser.add_argument(
        "--max-speed",
        type=float,
        default=None,
        metavar="M/S",
        help="cap every speed here (besides lambda / T)",
    )
    parser.add_argument(
        "--geodesy",
        choices=("wgs84", "ardupilot"),
        default="wgs84",
        help="lat/lon -> NED: exact WGS-84 tangent plane (default) or ArduPilot's flat-earth model",
    )
    parser.add_argument(
        "--no-predict", action="store_true",
        help="skip the flight prediction (the mission flown on the guidance's design model)",
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout and nothing else"
    )


def main(args: argparse.Namespace) -> int:
    try:
        if args.max_speed is not None and not (math.isfinite(args.max_speed) and args.max_speed > 0):
            raise UsageError(f"--max-speed must be a positive speed in m/s, got {args.max_speed}")
        report = build_report(args)
    except (ConfigError, UsageError) as e:
        return _fail(args, str(e), e.problems if isinstance(e, MissionError) else ())
    except Exception as e:  # a bug: still no traceback for the user, but say what happened
        return _fail(args, f"internal error while checking (please report): {type(e).__name__}: {e}", ())
    if args.json:
        print(json.dumps(report_json(report)))
    else:
        print(report_text(report, args))
    return 1 if report.problems or not report.plan.lines else 0


def _without_paths(args: argparse.Namespace, message: str) -> str:
    """``message`` with every input file's path replaced by its kind ("mission", "obstacles", ...)."""
    names = []
    for attr in ("mission", "obstacles", "fence", "config"):
        kind = attr
        value = getattr(args, attr, None)
        if isinstance(value, str) and value:
            names += [(value, kind)]
            try:
                names += [(str(Path(value).resolve()), kind), (str(Path(value)), kind)]
            except (OSError, RuntimeError):
                pass
    for value, kind in sorted(names, key=lambda t: -len(t[0])):  # the longest first: a path inside another
        message = message.replace(value, kind)
    return message


def _fail(args: argparse.Namespace, message: str, problems: tuple[Problem, ...]) -> int:
    print(message, file=sys.stderr)
    if getattr(args, "json", False):
        print(
            json.dumps(
                {
                    "error": _without_paths(args, message),
                    "problems": [{"line": p.line, "message": p.message,
                                  **({"json_path": p.json_path} if p.json_path else {})} for p in problems],
                }
            )
        )
    return 2


__all__ = ["add_arguments", "analyse", "command_label", "main", "segment_enters", "separating_face"]
