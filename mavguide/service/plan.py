"""From the user's files and what the vehicle told us to what the guidance core takes.

An adapter over ``mavguide.files`` (mission, obstacles, fence, planner): the result is one frozen
``FlightSetup`` with NED waypoints, Polytopes and the GuidanceConfig the service flies with (its
position box is the mission's bounding box plus a margin, or the inclusion fence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavguide.config import ConfigError, GuidanceConfig
from mavguide.frames import FloatArray
from mavguide.guidance.limits import vehicle_limits
from mavguide.guidance.polytope import Polytope
from mavguide.planning.pipeline import plan_flight
from mavguide.service.config import ServiceConfig


class Refused(Exception):
    """The service will not fly: the message says why and what to do."""


@dataclass(frozen=True)
class FlightSetup:
    guidance_config: GuidanceConfig
    waypoints_ned: FloatArray
    obstacles: list[Polytope]
    obstacle_names: list[str]
    radius_m: Any = None
    speed_mps: Any = None
    hold_s: Any = None
    end_action: str = "hover"          # 'hover' | 'land' | 'rtl'
    lines: list[int] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    ground_d_m: float | None = None    # D (EKF-origin NED) of the ground under the mission
    info: list[str] = field(default_factory=list)   # frames and offsets, for the startup log


def _geopoint(t: tuple[float, float, float] | None) -> Any:
    if t is None:
        return None
    from mavguide.files.geodesy import GeoPoint

    return GeoPoint(t[0], t[1], t[2])


def _box_from_fence(fence: Any) -> tuple[FloatArray, FloatArray] | None:
    """The inclusion fence's bounding box in NED, if the loaded fence has one."""
    for name in ("inclusion_box_ned", "box_ned", "inclusion_box"):
        box = getattr(fence, name, None)
        if callable(box):
            box = box()
        if box is not None:
            lo, hi = box
            return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return None


def prepare_flight(cfg: ServiceConfig, *, origin: tuple[float, float, float] | None,
                   home: tuple[float, float, float] | None, start_ned: FloatArray,
                   hover_throttle: float, angle_max_deg: float | None = None,
                   landed: bool | None = None, vehicle_plan: Any = None) -> FlightSetup:
    """Load and check mission, obstacles and fence; raise Refused listing every problem.

    Frames: everything ends in the EKF-origin NED that LOCAL_POSITION_NED uses
    (``mavguide.files.frames.Frames`` of the EKF origin, the vehicle's home and the mission's home
    row): global waypoints through the origin (relative altitudes above the vehicle's home, as
    ArduPilot flies them), obstacle files in the frame they declare (default: the mission's home
    row), fences by lat/lon. A home row farther than ``mission.max_home_distance_m`` from the
    vehicle's home is refused. ``FlightSetup.info`` has the offsets between the three points.

    ``angle_max_deg``: the vehicle's lean-angle limit (ANGLE_MAX): the outgoing tilt limit is the
    smaller of it and the configured / thrust-box one, with a warning when the box implies more.
    ``landed``: the vehicle's landed state (EXTENDED_SYS_STATE) at planning time; the ground under
    the mission is the start position when landed, else the vehicle's home (else the start). The
    position box's bottom is ``mission.min_height_m`` above that ground."""
    from mavguide.files import mission as mission_mod
    from mavguide.files import plan as plan_mod
    from mavguide.files.fence import fence_source
    from mavguide.files.frames import Frames, home_row_problem, mission_home_point, offset_lines

    fence_items: Any = None     # the vehicle's fence (source: vehicle), else a file's
    fence_path: Any
    try:
        if cfg.mission.source == "vehicle":
            from mavguide.files.vehicle_items import MISSION_TYPE_FENCE, mission_from_vehicle, vehicle_label

            if vehicle_plan is None:
                raise Refused("mission.source is vehicle, but no mission was downloaded from the vehicle")
            mission_path = vehicle_label(cfg.link.connection, 0)
            mission = mission_from_vehicle(vehicle_plan.items, mission_path)
            if not mission.items:
                raise Refused(f"{mission_path}: the vehicle holds no mission: upload one from the ground "
                              "station (Mission Planner: Write WPs; MAVProxy: wp load FILE)")
            if vehicle_plan.fence_items:
                fence_items = vehicle_plan.fence_items
                fence_path = vehicle_label(cfg.link.connection, MISSION_TYPE_FENCE)
            else:
                fence_path = None
        else:
            assert cfg.mission.file is not None
            mission_path = str(cfg.path(cfg.mission.file))
            mission = mission_mod.load_mission(mission_path)
            # the fence file, else a .plan mission's own geofence
            fence_file = cfg.path(cfg.mission.fence) if cfg.mission.fence else None
            fence_path = fence_source(mission_path, fence_file)
    except ConfigError as e:
        raise Refused(str(e)) from None
    frames: Frames | None
    if origin is None:
        # GPS-denied (external navigation, no origin): a local-NED mission flies in LOCAL_POSITION_NED
        # as it is; anything given by latitude/longitude cannot be placed
        if plan_mod.needs_global_origin(mission):
            raise Refused(
                f"{mission_path}: the mission has latitude/longitude waypoints, but the vehicle has no EKF "
                "origin (GPS_GLOBAL_ORIGIN) to place them in LOCAL_POSITION_NED: wait for a GPS fix, give "
                "vehicle.set_origin: LAT,LON,ALT (GPS-denied flight), or fly a mission in local NED "
                "(frame 1, MAV_FRAME_LOCAL_NED)")
        if fence_path is not None:
            raise Refused(f"{fence_path}: a fence is given by latitude/longitude, but the "
                          "vehicle has no EKF origin (GPS_GLOBAL_ORIGIN): give vehicle.set_origin: "
                          "LAT,LON,ALT, or fly without the fence")
        from mavguide.files.geodesy import GeoPoint

        frames, vehicle_home = None, None
        geo_origin = GeoPoint(0.0, 0.0, 0.0)   # a datum for relative altitudes only: no lat/lon is placed
        info = ["no EKF origin (GPS-denied): the mission is flown in the vehicle's local NED frame as it is; "
                "obstacle files must be in frame ekf_origin (their default without an origin)"]
    else:
        geo_origin = _geopoint(origin)
        vehicle_home = _geopoint(home) if home is not None else None
        frames = Frames(geo_origin, vehicle_home, mission_home_point(mission, relative_to=vehicle_home))
        info = offset_lines(frames)
        far = home_row_problem(frames, cfg.mission.max_home_distance_m)
        if far is not None:
            raise Refused(f"{mission_path}: {far} (the wrong mission for this field? "
                          f"mission.max_home_distance_m = {cfg.mission.max_home_distance_m:g} m)")

    mass = cfg.vehicle.mass_kg if cfg.vehicle.mass_kg is not None else cfg.guidance.mass_kg
    base = GuidanceConfig.model_validate(
        {**cfg.guidance.model_dump(), "mass_kg": mass, "hover_throttle": hover_throttle})
    tilt_warnings: list[str] = []
    if base.limits == "vehicle":      # the box from the vehicle's own lean-angle limit and hover throttle
        tilt = angle_max_deg if base.tilt_max_deg is None else base.tilt_max_deg
        if angle_max_deg is not None and tilt is not None:
            tilt = min(float(tilt), float(angle_max_deg))
        try:
            base = vehicle_limits(base.model_copy(update={"tilt_max_deg": tilt}))
        except ValueError as e:
            raise Refused(f"guidance.limits = vehicle: {e}") from None
    elif angle_max_deg is not None:
        base, tilt_warnings = limit_tilt(base, float(angle_max_deg))
    extra_warnings = [] if vehicle_home is not None else [
        "no HOME_POSITION from the vehicle: relative altitudes are taken above the EKF origin"]
    geo_home = vehicle_home if vehicle_home is not None else geo_origin
    try:
        fp = plan_mod.plan_mission(mission, origin=geo_origin, home=geo_home,
                                   start_ned=np.asarray(start_ned, dtype=float), config=base,
                                   max_speed_mps=cfg.mission.max_speed_mps)
    except ConfigError as e:
        raise Refused(str(e)) from None
    problems = [_fmt(mission_path, p) for p in (getattr(fp, "problems", None) or [])]
    if problems:
        raise Refused("the mission cannot be flown:\n  " + "\n  ".join(problems))
    wps = np.asarray(fp.waypoints_ned, dtype=float).reshape(-1, 3)
    if len(wps) == 0:
        raise Refused(f"{mission_path}: no waypoint to fly")
    start = np.asarray(start_ned, dtype=float).reshape(3)
    if landed:
        ground_d = float(start[2])
    else:
        g = frames.ground_d() if frames is not None else None
        ground_d = float(g) if g is not None else float(start[2])
    min_h = float(cfg.mission.min_height_m)
    low = [i for i, w in enumerate(wps) if w[2] > ground_d - min_h + 1e-9]
    if low:
        raise Refused(f"{mission_path}: waypoints lower than mission.min_height_m = {min_h:g} m above "
                      "the ground: " + ", ".join(f"#{i + 1} ({ground_d - wps[i][2]:.2f} m)" for i in low))
    lo, hi = mission_box_with_start(wps, start, cfg.mission.box_margin_m, ground_d=ground_d,
                                    min_height_m=min_h)

    obstacles: list[Polytope] = []
    raws: list[Polytope] = []
    margins: list[float] = []
    names: list[str] = []
    if cfg.mission.obstacles:
        from mavguide.files.obstacles import load_obstacle_set

        try:
            oset = load_obstacle_set(cfg.path(cfg.mission.obstacles), frames=frames, box_top_d=float(lo[2]))
        except ConfigError as e:
            raise Refused(str(e)) from None
        for ob in oset.obstacles:
            obstacles.append(ob.polytope)
            raws.append(ob.raw())
            margins.append(float(ob.margin_m))
            names.append(ob.name)
        off = np.asarray(oset.offset_ned, dtype=float).reshape(3)
        info.append(f"obstacles in frame {_frame_name(oset.frame)}: moved by NED "
                    f"({off[0]:.2f}, {off[1]:.2f}, {off[2]:.2f}) m into the EKF-origin frame")
    fence_warnings: list[str] = []
    if fence_path is not None:
        from mavguide.files.fence import load_fence
        from mavguide.files.vehicle_items import fence_from_vehicle

        if fence_items is not None:
            info.append(f"fence: the vehicle's ({len(fence_items)} items)")
        elif not cfg.mission.fence:
            info.append(f"fence: the geofence of {mission_path}")
        d_range = (float(lo[2]), float(hi[2]))
        try:
            fence = (fence_from_vehicle(fence_items, fence_path, frames=frames, d_range=d_range)
                     if fence_items is not None else load_fence(fence_path, frames=frames, d_range=d_range))
        except ConfigError as e:
            raise Refused(str(e)) from None
        for ob in getattr(fence, "exclusions", []) or []:
            poly = getattr(ob, "polytope", ob)
            obstacles.append(poly)
            raws.append(ob.raw() if hasattr(ob, "raw") else poly)
            margins.append(float(getattr(ob, "margin_m", 0.0)))
            names.append(getattr(ob, "name", f"fence exclusion {len(names) + 1}"))
        fence_box = _box_from_fence(fence)
        if fence_box is not None:            # the inclusion fence's N and E; up and down as above
            lo = np.array([fence_box[0][0], fence_box[0][1], lo[2]])
            hi = np.array([fence_box[1][0], fence_box[1][1], hi[2]])
        fence_warnings = [_fmt(fence_path, w) for w in getattr(fence, "warnings", ())]
    extra_warnings += replaced_guidance_settings(cfg) + fence_warnings + tilt_warnings
    outside = [i for i, w in enumerate(wps) if np.any(w < lo) or np.any(w > hi)]
    if outside:
        raise Refused("waypoints outside the fence: " + ", ".join(f"#{i + 1}" for i in outside))
    gcfg = GuidanceConfig.model_validate(
        {**base.model_dump(), "r_min_ned": tuple(map(float, lo)), "r_max_ned": tuple(map(float, hi))})
    # the flight-plan pipeline shared with check and the Monte Carlo: detours, then the prediction of
    # the flight on the design model (from where the take-off hands over, when on the ground)
    planned = plan_flight(
        gcfg, start, wps, radius_m=np.asarray(fp.radius_m, dtype=float),
        speed_mps=np.asarray(fp.speed_mps, dtype=float), hold_s=np.asarray(fp.hold_s, dtype=float),
        obstacles=tuple(obstacles), raw_obstacles=tuple(raws), names=tuple(names), margins_m=tuple(margins),
        predict=cfg.mission.predict)
    if planned.problems:
        hint = ("" if gcfg.profile == "recommended" else
                "\n  (guidance.profile: recommended flies with the vehicle's limits, braking-aware "
                "perception and detours: see docs/guidance.md)")
        raise Refused("the mission is not safe to fly as planned (mavguide check says the same):\n  "
                      + "\n  ".join(planned.problems) + hint)
    src_lines = [int(x) for x in (getattr(fp, "lines", None) or [])]
    lines = [src_lines[int(i)] for i in planned.source_index] if src_lines else []
    if planned.prediction is not None:
        pr = planned.prediction
        info.append(f"predicted flight (design model, response lag {gcfg.response_lag_s:g} s): "
                    + (f"{pr.mission_time_s:.1f} s" if pr.mission_time_s is not None else "incomplete")
                    + "".join(f"; {o.name} {o.closest_m:.2f} m" for o in pr.obstacles))
    inserted = int(np.count_nonzero(planned.inserted))
    if inserted:
        info.append(f"{inserted} detour waypoint(s) inserted around obstacles")
    end = cfg.behaviour.end if cfg.behaviour.end != "mission" else str(getattr(fp, "end_action", "hover"))
    return FlightSetup(
        guidance_config=planned.config, waypoints_ned=np.asarray(planned.waypoints_ned, dtype=float),
        obstacles=obstacles, obstacle_names=names,
        radius_m=planned.radius_m, speed_mps=planned.speed_mps, hold_s=planned.hold_s, end_action=end,
        lines=lines,
        warnings=(extra_warnings + [_fmt(mission_path, w) for w in (getattr(fp, "warnings", None) or [])]
                  + list(planned.warnings)),
        ground_d_m=ground_d, info=info,
    )


def _frame_name(frame: Any) -> str:
    if isinstance(frame, str):
        return frame
    lat, lon, alt = (getattr(frame, k, None) for k in ("lat_deg", "lon_deg", "alt_m"))
    return f"lat {lat:.7f} lon {lon:.7f} alt {alt:.2f} m" if lat is not None else str(frame)


def limit_tilt(config: GuidanceConfig, angle_max_deg: float) -> tuple[GuidanceConfig, list[str]]:
    """The config with its outgoing tilt limit at most the vehicle's ``angle_max_deg``, and a warning
    when the thrust box (5) or the configured tilt implies more (the vehicle would clip it itself,
    and the MPC would plan with lateral authority it does not get)."""
    from mavguide.guidance.attitude import command_limits

    _, _, tilt_rad = command_limits(config)
    tilt_deg = math.degrees(tilt_rad)
    if tilt_deg <= angle_max_deg + 1e-9:
        return config, []
    src = ("guidance.tilt_max_deg" if config.tilt_max_deg is not None
           else "the thrust box (guidance.f_min_ned/f_max_ned)")
    warning = (f"{src} implies tilts up to {tilt_deg:.1f} deg, beyond the vehicle's lean-angle limit of "
               f"{angle_max_deg:g} deg (ANGLE_MAX): commands are limited to {angle_max_deg:g} deg")
    limited = GuidanceConfig.model_validate({**config.model_dump(), "tilt_max_deg": float(angle_max_deg)})
    return limited, [warning]


def replaced_guidance_settings(cfg: ServiceConfig) -> list[str]:
    """Warnings for the ``guidance:`` settings the service replaces, when the file sets them."""
    given = cfg.guidance.model_fields_set
    box = "the mission box (mission.box_margin_m) or the inclusion fence"
    instead = {"r_min_ned": box, "r_max_ned": box,
               "hover_throttle": "vehicle.hover_throttle, or MOT_THST_HOVER read from the vehicle"}
    if cfg.vehicle.mass_kg is not None:
        instead["mass_kg"] = "vehicle.mass_kg"
    return [f"guidance.{k} is not used: the service flies with {v}" for k, v in instead.items() if k in given]


def mission_box_with_start(waypoints_ned: FloatArray, start_ned: FloatArray, margin_m: float, *,
                           ground_d: float, min_height_m: float) -> tuple[FloatArray, FloatArray]:
    """The mission's bounding box (waypoints, start) grown by ``margin_m``, its bottom
    ``min_height_m`` above the ground ``ground_d`` (mavguide.files.plan.mission_box)."""
    from mavguide.files.plan import mission_box

    lo, hi = mission_box(waypoints_ned, margin_m, start_ned=start_ned, ground_d=ground_d,
                         min_height_m=min_height_m)
    return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)


def _fmt(path: Any, problem: Any) -> str:
    from mavguide.files.mission import format_problem

    return format_problem(path, problem) if hasattr(problem, "message") else str(problem)
