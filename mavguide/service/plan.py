"""From the user's files and what the vehicle told us to what the guidance core takes.

An adapter over ``mavguide.files`` (mission, obstacles, fence, planner): the result is one frozen
``FlightSetup`` with NED waypoints, Polytopes and the GuidanceConfig the service flies with (its
position box is the mission's bounding box plus a margin, or the inclusion fence).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavguide.config import ConfigError, GuidanceConfig
from mavguide.frames import FloatArray
from mavguide.guidance.polytope import Polytope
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
                   hover_throttle: float) -> FlightSetup:
    """Load and check mission, obstacles and fence; raise Refused listing every problem."""
    from mavguide.files import mission as mission_mod
    from mavguide.files import plan as plan_mod

    try:
        mission = mission_mod.load_mission(cfg.path(cfg.mission.file))
    except ConfigError as e:
        raise Refused(str(e)) from None
    if origin is None:
        raise Refused("the vehicle did not send its EKF origin (GPS_GLOBAL_ORIGIN), so global waypoints "
                      "cannot be placed in LOCAL_POSITION_NED: wait for a GPS fix or set the origin "
                      "(SET_GPS_GLOBAL_ORIGIN)")
    geo_origin = _geopoint(origin)
    obstacles: list[Polytope] = []
    names: list[str] = []
    if cfg.mission.obstacles:
        from mavguide.files.obstacles import load_obstacles

        try:
            for ob in load_obstacles(cfg.path(cfg.mission.obstacles), origin=geo_origin):
                obstacles.append(ob.polytope)
                names.append(ob.name)
        except ConfigError as e:
            raise Refused(str(e)) from None
    fence_box = None
    fence_warnings: list[str] = []
    if cfg.mission.fence:
        from mavguide.files.fence import load_fence

        try:
            fence = load_fence(cfg.path(cfg.mission.fence), origin=geo_origin)
        except ConfigError as e:
            raise Refused(str(e)) from None
        for ob in getattr(fence, "exclusions", []) or []:
            obstacles.append(getattr(ob, "polytope", ob))
            names.append(getattr(ob, "name", f"fence exclusion {len(names) + 1}"))
        fence_box = _box_from_fence(fence)
        fence_warnings = [_fmt(cfg.path(cfg.mission.fence), w) for w in getattr(fence, "warnings", ())]

    mass = cfg.vehicle.mass_kg if cfg.vehicle.mass_kg is not None else cfg.guidance.mass_kg
    base = GuidanceConfig.model_validate(
        {**cfg.guidance.model_dump(), "mass_kg": mass, "hover_throttle": hover_throttle})
    extra_warnings = [] if home is not None else [
        "no HOME_POSITION from the vehicle: relative altitudes are taken above the EKF origin"]
    extra_warnings += replaced_guidance_settings(cfg) + fence_warnings
    geo_home = _geopoint(home) if home is not None else geo_origin
    mission_path = cfg.path(cfg.mission.file)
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
    if fence_box is not None:
        lo, hi = fence_box
    else:
        lo, hi = mission_box_with_start(wps, np.asarray(start_ned, dtype=float), cfg.mission.box_margin_m)
    outside = [i for i, w in enumerate(wps) if np.any(w < lo) or np.any(w > hi)]
    if outside:
        raise Refused("waypoints outside the fence: " + ", ".join(f"#{i + 1}" for i in outside))
    gcfg = GuidanceConfig.model_validate(
        {**base.model_dump(), "r_min_ned": tuple(map(float, lo)), "r_max_ned": tuple(map(float, hi))})
    end = cfg.behaviour.end if cfg.behaviour.end != "mission" else str(getattr(fp, "end_action", "hover"))
    return FlightSetup(
        guidance_config=gcfg, waypoints_ned=wps, obstacles=obstacles, obstacle_names=names,
        radius_m=getattr(fp, "radius_m", None), speed_mps=getattr(fp, "speed_mps", None),
        hold_s=getattr(fp, "hold_s", None), end_action=end,
        lines=[int(x) for x in (getattr(fp, "lines", None) or [])],
        warnings=extra_warnings + [_fmt(mission_path, w) for w in (getattr(fp, "warnings", None) or [])],
    )


def replaced_guidance_settings(cfg: ServiceConfig) -> list[str]:
    """Warnings for the ``guidance:`` settings the service replaces, when the file sets them."""
    given = cfg.guidance.model_fields_set
    box = "the mission box (mission.box_margin_m) or the inclusion fence"
    instead = {"r_min_ned": box, "r_max_ned": box,
               "hover_throttle": "vehicle.hover_throttle, or MOT_THST_HOVER read from the vehicle"}
    if cfg.vehicle.mass_kg is not None:
        instead["mass_kg"] = "vehicle.mass_kg"
    return [f"guidance.{k} is not used: the service flies with {v}" for k, v in instead.items() if k in given]


def mission_box_with_start(waypoints_ned: FloatArray, start_ned: FloatArray,
                           margin_m: float) -> tuple[FloatArray, FloatArray]:
    """The mission's bounding box (waypoints, start, ground) grown by ``margin_m`` on every side."""
    from mavguide.files.plan import mission_box

    lo, hi = mission_box(waypoints_ned, margin_m, start_ned=start_ned)
    return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)


def _fmt(path: Any, problem: Any) -> str:
    from mavguide.files.mission import format_problem

    return format_problem(path, problem) if hasattr(problem, "message") else str(problem)
