"""Mission Planner fence files -> exclusion obstacles and the inclusion box.

Two formats are read (detected from the first line):

* QGC WPL 110 fence items, as Mission Planner saves them (a home row first is allowed):
  5001 / 5002 = polygon vertex (inclusion / exclusion; param1 = the polygon's vertex count),
  5003 / 5004 = circle (inclusion / exclusion; param1 = radius, m), 5000 = return point (ignored),
  5100 = rally point (ignored with a warning). Consecutive vertices of one kind with one count form
  a polygon; a declared count that does not match the vertices present (the real nxxvaa file says 5
  and has 4) is tolerated with a warning and the vertices present are used.
* The legacy format: one ``lat lon`` per line, no header, ``#`` comments; point 0 is the return
  point, the rest is the inclusion polygon, whose last point repeats the first.
* A QGroundControl ``.plan`` (suffix ``.plan`` or JSON text): its ``geoFence`` polygons and circles
  (:func:`mavguide.files.qgc_plan.parse_plan_fence`), with the same rules as the QGC WPL items.

Altitudes: a Mission Planner fence is horizontal only. Its vertices are latitude/longitude (global,
placed with the EKF origin); the altitude column of its rows is ignored, as ArduPilot ignores it (the
fence's ceiling is the parameter FENCE_ALT_MAX, above the vehicle's home, not part of the file). Its
vertical extent is ``d_range``, given in EKF-origin NED by the caller: normally the position box's
D range from :func:`mavguide.files.plan.mission_box` (from its top down to its lowest point above the
ground). Without ``d_range`` it is ``DEFAULT_FENCE_D_RANGE`` relative to the ground reference of
``frames`` (the vehicle's home, else the mission's home row, else the EKF origin).

Exclusion polygons and circles become vertical prisms over ``d_range``; a circle becomes the regular 16-gon
*circumscribed* about it, so the prism covers the whole disc (conservative). Exclusion polygons must
be convex. The inclusion fence gives the position box: the bounding box of the intersection of the
inclusion areas' bounding boxes in N and E, ``d_range`` in D. (The corners of that box outside a
non-rectangular inclusion polygon are not protected: a warning says so.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mavguide.files.frames import Frames, resolve_frames
from mavguide.files.geodesy import GeoModel, GeoPoint, geodetic_to_ned
from mavguide.files.mission import (
    MissionError,
    MissionItem,
    Problem,
    is_plan_file,
    parse_mission,
    parse_number,
    read_text_file,
    split_lines,
)
from mavguide.files.obstacles import NamedObstacle
from mavguide.guidance.polytope import Polytope, PolytopeError

FloatArray = npt.NDArray[np.float64]

CIRCLE_SIDES = 16
# 120 m up to 2 m below the ground reference (a grounded vehicle is strictly inside)
DEFAULT_FENCE_D_RANGE = (-120.0, 2.0)
POLY_INCL, POLY_EXCL, CIRCLE_INCL, CIRCLE_EXCL, RETURN_POINT, RALLY = 5001, 5002, 5003, 5004, 5000, 5100


@dataclass(frozen=True)
class FenceSet:
    """What a fence file means for the guidance: obstacles (margin applied) and the inclusion box."""

    obstacles: list[NamedObstacle]
    inclusion_box_ned: tuple[FloatArray, FloatArray] | None
    warnings: tuple[Problem, ...] = field(default=())

    @property
    def exclusions(self) -> list[NamedObstacle]:
        """Alias of ``obstacles`` (the exclusion areas as prisms)."""
        return self.obstacles


def _ne(lat: float, lon: float, origin: GeoPoint, model: GeoModel) -> FloatArray:
    return geodetic_to_ned(lat, lon, origin.alt_m, origin, model=model)[:2]


def _circumscribed(center_ne: FloatArray, radius_m: float) -> FloatArray:
    r = radius_m / math.cos(math.pi / CIRCLE_SIDES)
    ang = 2 * math.pi * np.arange(CIRCLE_SIDES) / CIRCLE_SIDES
    return center_ne + r * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def _bbox(poly_ne: FloatArray) -> tuple[FloatArray, FloatArray]:
    return poly_ne.min(axis=0), poly_ne.max(axis=0)


def load_fence(
    path: str | Path,
    *,
    origin: GeoPoint | None = None,
    d_range: tuple[float, float] | None = None,
    margin_m: float = 0.0,
    model: GeoModel | None = None,
    frames: Frames | None = None,
) -> FenceSet:
    """Load a fence file (see the module docstring); raise MissionError ("FILE:LINE: problem") if unusable.

    Give ``frames`` (its EKF origin places the vertices, its model is the geodesy model) or, as
    before, ``origin`` (and ``model``, default "wgs84"). ``d_range`` = (d_top, d_bottom), EKF-origin
    NED, d_top < d_bottom: the vertical extent of the exclusion prisms and of the inclusion box;
    normally the position box's (lo[2], hi[2]). Default: ``DEFAULT_FENCE_D_RANGE`` = (-120, 2)
    shifted to the ground reference (``frames.ground_d()``, 0 without frames): from 120 m above it to
    2 m below it. ``margin_m`` grows every exclusion obstacle.
    """
    text = read_text_file(path, what="fence file")
    return parse_fence(
        text, path, origin=origin, d_range=d_range, margin_m=margin_m, model=model, frames=frames
    )


def parse_fence(
    text: str,
    path: str | Path = "<fence>",
    *,
    origin: GeoPoint | None = None,
    d_range: tuple[float, float] | None = None,
    margin_m: float = 0.0,
    model: GeoModel | None = None,
    frames: Frames | None = None,
) -> FenceSet:
    """Parse the text of a fence file; see :func:`load_fence`."""
    fr, model = resolve_frames(frames, origin, model)
    if fr is None:
        raise ValueError("a fence needs the EKF origin: give frames or origin")
    origin = fr.ekf_origin
    ground = fr.ground_d() or 0.0
    path = str(path)
    if d_range is None:
        d_range = (DEFAULT_FENCE_D_RANGE[0] + ground, DEFAULT_FENCE_D_RANGE[1] + ground)
    d_top, d_bottom = float(d_range[0]), float(d_range[1])
    if not d_top < d_bottom:
        raise ValueError(f"d_range must be (d_top, d_bottom) with d_top < d_bottom, got {d_range}")
    if is_plan_file(path, text):
        excl, incl, warnings = _parse_plan_fence(text, path, origin, model)
        return _fence_set(path, excl, incl, warnings, d_top, d_bottom, margin_m)
    lines = split_lines(text)
    first = next((ln.strip() for ln in lines if ln.strip() and not ln.lstrip().startswith("#")), None)
    if first is None:
        raise MissionError(path, [Problem(None, "empty file: no fence points")])
    if first.startswith("QGC WPL"):
        excl, incl, warnings = _parse_wpl_fence(text, path, origin, model)
    else:
        excl, incl, warnings = _parse_legacy_fence(lines, path, origin, model)
    return _fence_set(path, excl, incl, warnings, d_top, d_bottom, margin_m)


def _fence_set(
    path: str,
    excl: list[Area],
    incl: list[Area],
    warnings: list[Problem],
    d_top: float,
    d_bottom: float,
    margin_m: float,
) -> FenceSet:
    """The areas of any fence format -> prisms over [d_top, d_bottom] (margin applied) and the box."""
    obstacles: list[NamedObstacle] = []
    problems: list[Problem] = []
    for name, line, poly in excl:
        try:
            p = Polytope.prism(poly, d_top, d_bottom, name=name)
            if margin_m > 0:
                p = p.expanded(margin_m)
        except PolytopeError as e:
            problems.append(Problem(line, f"{name}: {e} (split it into convex pieces)"))
            continue
        obstacles.append(NamedObstacle(name, p, margin_m, line))
    if problems:
        raise MissionError(path, problems)
    box = None
    if incl:
        lo = np.max([_bbox(p)[0] for _, _, p in incl], axis=0)
        hi = np.min([_bbox(p)[1] for _, _, p in incl], axis=0)
        if np.any(hi <= lo):
            raise MissionError(path, [Problem(incl[0][1], "the inclusion areas do not overlap")])
        box = (np.array([lo[0], lo[1], d_top]), np.array([hi[0], hi[1], d_bottom]))
        for name, line, poly in incl:
            if "circle" in name or not _is_axis_rectangle(poly):
                msg = f"{name}: the position box is its bounding box; the box outside it is not protected"
                warnings.append(Problem(line, msg))
    return FenceSet(obstacles=obstacles, inclusion_box_ned=box, warnings=tuple(warnings))


def _is_axis_rectangle(poly: FloatArray) -> bool:
    lo, hi = _bbox(poly)
    on_edge = (np.abs(poly - lo) < 1e-6) | (np.abs(poly - hi) < 1e-6)
    return len(poly) == 4 and bool(np.all(on_edge))


Area = tuple[str, int, FloatArray]  # name, first file line, polygon (N, E)


def _parse_wpl_fence(
    text: str, path: str, origin: GeoPoint, model: GeoModel
) -> tuple[list[Area], list[Area], list[Problem]]:
    mission = parse_mission(text, path)
    warnings: list[Problem] = list(mission.warnings)
    problems: list[Problem] = []
    items = list(mission.items)
    excl: list[Area] = []
    incl: list[Area] = []
    i = 0
    n_poly = 0
    while i < len(items):
        it = items[i]
        if it.command in (POLY_INCL, POLY_EXCL):
            run = [it]
            while (
                i + len(run) < len(items)
                and items[i + len(run)].command == it.command
                and items[i + len(run)].param1 == it.param1
            ):
                run.append(items[i + len(run)])
            count = int(it.param1) if it.param1 == int(it.param1) else -1
            if count >= 3 and len(run) % count == 0:
                groups = [run[k : k + count] for k in range(0, len(run), count)]
            else:
                warnings.append(
                    Problem(
                        it.line,
                        f"polygon declares {it.param1:g} vertices (param1) but "
                        f"{len(run)} follow; using the {len(run)} given",
                    )
                )
                groups = [run]
            for g in groups:
                n_poly += 1
                kind = "inclusion" if it.command == POLY_INCL else "exclusion"
                if len(g) < 3:
                    problems.append(Problem(g[0].line, f"{kind} polygon has {len(g)} vertices; at least 3"))
                    continue
                bad = _check_latlon(g)
                if bad:
                    problems.extend(bad)
                    continue
                poly = np.array([_ne(v.x, v.y, origin, model) for v in g])
                name = f"{kind} polygon {n_poly} (lines {g[0].line}-{g[-1].line})"
                (incl if kind == "inclusion" else excl).append((name, g[0].line, poly))
            i += len(run)
            continue
        if it.command in (CIRCLE_INCL, CIRCLE_EXCL):
            kind = "inclusion" if it.command == CIRCLE_INCL else "exclusion"
            bad = _check_latlon([it])
            if it.param1 <= 0:
                msg = f"{kind} circle: radius {it.param1:g} m (param1) must be > 0"
                problems.append(Problem(it.line, msg))
            elif bad:
                problems.extend(bad)
            else:
                poly = _circle_polygon(kind, _ne(it.x, it.y, origin, model), it.param1)
                area = (f"{kind} circle (line {it.line})", it.line, poly)
                (incl if kind == "inclusion" else excl).append(area)
        elif it.command == RETURN_POINT:
            pass
        elif it.command == RALLY:
            warnings.append(Problem(it.line, "rally point ignored"))
        else:
            problems.append(Problem(it.line, f"{it.label}: not a fence item (is this a mission file?)"))
        i += 1
    if problems:
        raise MissionError(path, problems)
    return excl, incl, warnings


def _circle_polygon(kind: str, center_ne: FloatArray, radius_m: float) -> FloatArray:
    """An exclusion circle as the polygon circumscribed about it (covers the disc: conservative); an
    inclusion circle as the square around it (only its bounding box is used: exactly the disc's)."""
    if kind == "exclusion":
        return _circumscribed(center_ne, radius_m)
    return center_ne + radius_m * np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [1.0, -1.0]])


def _parse_plan_fence(
    text: str, path: str, origin: GeoPoint, model: GeoModel
) -> tuple[list[Area], list[Area], list[Problem]]:
    from mavguide.files.qgc_plan import parse_plan_fence

    fence = parse_plan_fence(text, path)
    excl: list[Area] = []
    incl: list[Area] = []
    for a in fence.areas:
        kind = "inclusion" if a.inclusion else "exclusion"
        line = a.line if a.line is not None else 1
        if a.center is not None:
            poly = _circle_polygon(kind, _ne(a.center[0], a.center[1], origin, model), a.radius_m)
            name = f"{kind} circle ({a.json_path}, line {line})"
        else:
            poly = np.array([_ne(lat, lon, origin, model) for lat, lon in a.vertices])
            name = f"{kind} polygon ({a.json_path}, line {line})"
        (incl if a.inclusion else excl).append((name, line, poly))
    return excl, incl, list(fence.warnings)


def _check_latlon(items: list[MissionItem]) -> list[Problem]:
    out = []
    for v in items:
        if v.frame not in (0, 3, 5, 6):
            out.append(Problem(v.line, f"{v.label}: fence points must be latitude/longitude (frame 0 or 3)"))
        elif v.x == 0.0 and v.y == 0.0:
            out.append(Problem(v.line, f"{v.label}: fence point at latitude 0, longitude 0"))
    return out


def _parse_legacy_fence(
    lines: list[str], path: str, origin: GeoPoint, model: GeoModel
) -> tuple[list[Area], list[Area], list[Problem]]:
    pts: list[tuple[int, float, float]] = []
    problems: list[Problem] = []
    for i, ln in enumerate(lines):
        s = ln.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split()
        if len(f) != 2:
            problems.append(Problem(i + 1, f"expected 'lat lon' (2 fields), found {len(f)} fields"))
            continue
        lat, lon = parse_number(f[0]), parse_number(f[1])
        if lat is None or lon is None:
            problems.append(Problem(i + 1, f"not a latitude/longitude pair: {s[:40]!r}"))
        elif not (-90 <= lat <= 90 and -180 <= lon <= 180):
            problems.append(Problem(i + 1, f"({lat:g}, {lon:g}) is not a latitude/longitude in degrees"))
        else:
            pts.append((i + 1, lat, lon))
    if problems:
        raise MissionError(path, problems)
    if len(pts) < 4:
        msg = f"{len(pts)} points: a legacy fence needs the return point and at least 3 polygon vertices"
        raise MissionError(path, [Problem(None, msg)])
    verts = pts[1:]
    if len(verts) > 3 and verts[-1][1:] == verts[0][1:]:
        verts = verts[:-1]
    poly = np.array([_ne(lat, lon, origin, model) for _, lat, lon in verts])
    return [], [(f"inclusion polygon (lines {verts[0][0]}-{verts[-1][0]})", verts[0][0], poly)], []


__all__ = ["FenceSet", "fence_source", "load_fence", "parse_fence", "plan_has_fence"]


def plan_has_fence(path: str | Path) -> bool:
    """Whether ``path`` is a QGroundControl ``.plan`` with a geofence (:func:`load_fence` reads it)."""
    from mavguide.files.qgc_plan import plan_has_fence as has_fence

    return has_fence(path)


def fence_source(mission_path: str | Path, fence_path: str | Path | None) -> str | None:
    """The fence file a flight uses: ``fence_path`` when given, else the mission's own geofence when the
    mission is a QGroundControl ``.plan`` that has one (a .plan holds mission and fence together), else
    None. Shared by ``mavguide check`` and the service, so both fly the same fence."""
    if fence_path is not None:
        return str(fence_path)
    if Path(mission_path).suffix.lower() == ".plan" and plan_has_fence(mission_path):
        return str(mission_path)
    return None
