"""Obstacle files (YAML): named convex polytopes (4) in local NED, with an optional safety margin.

Schema (every length in metres, every coordinate local NED relative to the file's ``frame`` unless it
says lat/lon)::

    frame: mission_home           # optional: what the file's coordinates are relative to (below)
    margin_m: 0.2                 # optional, default 0: every face moved out by this much
    obstacles:                    # a list; each entry has a unique `name` and exactly one shape
      - name: tower
        box: {min_ned: [n, e, d], max_ned: [n, e, d]}         # axis-aligned box, min < max on every axis
      - name: hangar
        prism:                                                 # vertical prism over a convex polygon
          polygon_ne: [[n, e], [n, e], [n, e]]                 # or polygon_latlon: [[lat, lon], ...]
          alt_band: [0.0, 12.0]    # heights above the frame's point (up), or down_range: [d_top, d_bottom]
        margin_m: 0.5              # optional, overrides the file's margin for this obstacle
      - name: ramp
        halfspaces: {A: [[a_n, a_e, a_d], ...], b: [...]}      # interior A p <= b, closed and bounded

``frame`` (see :mod:`mavguide.files.frames`) is one of

* ``mission_home``: the mission's home row (line 0 of the Mission Planner file). The default when
  the mission has a home row; an error when it has none.
* ``vehicle_home``: the vehicle's home (HOME_POSITION).
* ``ekf_origin``: the EKF origin (GPS_GLOBAL_ORIGIN), the frame of LOCAL_POSITION_NED. The default
  when the mission has no home row.
* ``{lat: .., lon: .., alt: ..}``: a given point (degrees, degrees, metres AMSL).

Local-NED coordinates (``box``, ``polygon_ne``, ``halfspaces``, ``down_range``) are relative to that
point: D = 0 is its altitude, N = E = 0 its position. ``polygon_latlon`` vertices are global; their
``alt_band`` / ``down_range`` are relative to the frame's altitude too. A prism without a band reaches
from the top of the position box (``box_top_d``, already EKF-origin NED) down to the frame's
altitude (its D = 0, the ground there). The loaders return every polytope in EKF-origin NED: given
``frames`` (a :class:`~mavguide.files.frames.Frames`), each obstacle is moved by the frame's position
in it. Without ``frames`` (the older call with only ``origin``) the three reference points are taken
to coincide at ``origin``, so the coordinates are used as written. ``polygon_latlon`` needs the
origin. Refused with a message naming the file, the line and
the obstacle: unknown keys, missing or non-finite numbers, a polygon that is not convex (or
self-intersecting, or degenerate), halfspaces that are unbounded or empty, duplicate names.
The returned polytopes already include the margin (A p <= b + margin, each row a unit normal), so
"inside" means "closer than the margin or inside".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from mavguide.config import ConfigError
from mavguide.files.frames import (
    FRAME_NAMES,
    FrameError,
    FrameName,
    FrameRef,
    Frames,
    frame_label,
    missing_reference,
    resolve_frames,
)
from mavguide.files.geodesy import GeoModel, GeoPoint, geodetic_to_ned
from mavguide.files.mission import MissionError, Problem, read_text_file
from mavguide.guidance.polytope import Polytope, PolytopeError

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class NamedObstacle:
    """An obstacle as the guidance takes it: ``polytope`` has the safety margin already applied."""

    name: str
    polytope: Polytope
    margin_m: float = 0.0
    line: int | None = None  # where it is defined in its file

    def raw(self) -> Polytope:
        """The obstacle without its margin."""
        if self.margin_m == 0.0:
            return self.polytope
        return Polytope(self.polytope.A, self.polytope.b - self.margin_m, name=self.name)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class BoxSpec(_Strict):
    min_ned: Vec3
    max_ned: Vec3


class PrismSpec(_Strict):
    polygon_ne: list[Vec2] | None = None
    polygon_latlon: list[Vec2] | None = None
    alt_band: Vec2 | None = Field(None, description="[low, high] heights above the origin, metres up")
    down_range: Vec2 | None = Field(None, description="[d_top, d_bottom] in NED, d_top < d_bottom")

    @model_validator(mode="after")
    def _one_polygon(self) -> PrismSpec:
        if (self.polygon_ne is None) == (self.polygon_latlon is None):
            raise ValueError("give exactly one of polygon_ne and polygon_latlon")
        if self.alt_band is not None and self.down_range is not None:
            raise ValueError("give at most one of alt_band and down_range")
        if self.alt_band is not None and not self.alt_band[0] < self.alt_band[1]:
            raise ValueError("alt_band must be [low, high] with low < high")
        if self.down_range is not None and not self.down_range[0] < self.down_range[1]:
            raise ValueError("down_range must be [d_top, d_bottom] with d_top < d_bottom (D is down)")
        poly = self.polygon_ne if self.polygon_ne is not None else self.polygon_latlon
        if poly is not None and len(poly) < 3:
            raise ValueError("a polygon needs at least 3 vertices")
        return self


class HalfspacesSpec(_Strict):
    A: list[Vec3]
    b: list[float]

    @model_validator(mode="after")
    def _same_length(self) -> HalfspacesSpec:
        if len(self.A) != len(self.b):
            raise ValueError(f"A has {len(self.A)} rows but b has {len(self.b)} entries")
        if len(self.A) < 4:
            raise ValueError("a bounded polytope needs at least 4 halfspaces")
        return self


class ObstacleSpec(_Strict):
    name: str = Field(min_length=1, max_length=100)
    box: BoxSpec | None = None
    prism: PrismSpec | None = None
    halfspaces: HalfspacesSpec | None = None
    margin_m: float | None = Field(None, ge=0.0, le=100.0)

    @model_validator(mode="after")
    def _one_shape(self) -> ObstacleSpec:
        n = sum(s is not None for s in (self.box, self.prism, self.halfspaces))
        if n != 1:
            raise ValueError("give exactly one shape: box, prism or halfspaces")
        return self


class GeoFrameSpec(_Strict):
    lat: float = Field(ge=-90.0, le=90.0, description="degrees")
    lon: float = Field(ge=-180.0, le=180.0, description="degrees")
    alt: float = Field(ge=-1000.0, le=100_000.0, description="metres AMSL")


class ObstacleFile(_Strict):
    frame: FrameName | GeoFrameSpec | None = None
    margin_m: float = Field(0.0, ge=0.0, le=100.0)
    obstacles: list[ObstacleSpec]


@dataclass(frozen=True)
class ObstacleSet:
    """A loaded obstacle file: its obstacles in EKF-origin NED, the frame its coordinates were in, and the
    translation applied (that frame's reference point in EKF-origin NED)."""

    obstacles: list[NamedObstacle]
    frame: str
    offset_ned: tuple[float, float, float]


def _line_of(node: yaml.Node | None, loc: tuple[Any, ...]) -> int | None:
    """The 1-based line of the deepest YAML node found along a pydantic error location."""
    line = None
    for key in loc:
        if node is None:
            break
        line = node.start_mark.line + 1
        nxt = None
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == str(key):
                    nxt = v
                    break
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and 0 <= key < len(node.value):
            nxt = node.value[key]
        node = nxt
    if node is not None:
        line = node.start_mark.line + 1
    return line


def _parse_yaml(path: str, text: str) -> tuple[object, yaml.Node | None]:
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        line = mark.line + 1 if mark is not None else None
        raise MissionError(path, [Problem(line, f"invalid YAML: {problem}")]) from None
    except (RecursionError, ValueError, TypeError) as e:
        raise MissionError(path, [Problem(None, f"invalid YAML: {e}")]) from None
    return data, node


def parse_obstacle_set(
    text: str,
    path: str | Path = "<obstacles>",
    *,
    frames: Frames | None = None,
    origin: GeoPoint | None = None,
    box_top_d: float | None = None,
    model: GeoModel | None = None,
) -> ObstacleSet:
    """Parse the YAML text of an obstacle file (see the module docstring) into EKF-origin NED.

    ``frames``: the reference points (their ``model`` is the geodesy model). Without it, ``origin``
    (optional) stands for all three points and ``model`` (default "wgs84") is used. ``box_top_d``: the
    top of the position box in EKF-origin NED, for prisms without a band. Raises ConfigError
    (a MissionError naming file, line and obstacle) if unusable; ValueError for bad arguments.
    """
    path = str(path)
    fr, model_ = resolve_frames(frames, origin, model)
    data, node = _parse_yaml(path, text)
    if data is None:
        raise MissionError(path, [Problem(None, "empty file: expected a mapping with an 'obstacles:' list")])
    if not isinstance(data, dict):
        what = type(data).__name__
        raise MissionError(path, [Problem(1, f"expected a mapping with an 'obstacles:' list, got {what}")])
    try:
        spec = ObstacleFile.model_validate(data)
    except ValidationError as e:
        problems: list[Problem] = []
        for err in e.errors():
            loc = tuple(err["loc"])
            if loc and loc[0] == "frame" and isinstance(data.get("frame"), str):
                msg = f"frame: {data['frame']!r} is not a frame; use one of {', '.join(FRAME_NAMES)} or {{lat: .., lon: .., alt: ..}}"  # noqa: E501
                if not any(p.message == msg for p in problems):
                    problems.append(Problem(_line_of(node, ("frame",)), msg))
                continue
            if loc and loc[0] == "frame":  # a {lat, lon, alt} mapping: only its own errors, no union branch
                if len(loc) > 1 and str(loc[1]).startswith("literal"):
                    continue
                loc = tuple(k for k in loc if k != "GeoFrameSpec")
            where = ".".join(str(p) for p in loc) or "(top level)"
            name = _name_at(data, loc)
            msg = str(err["msg"]).removeprefix("Value error, ")
            problems.append(Problem(_line_of(node, loc), f"{where}{name}: {msg}"))
        raise MissionError(path, problems) from None
    frame: FrameRef
    if isinstance(spec.frame, GeoFrameSpec):
        frame = GeoPoint(spec.frame.lat, spec.frame.lon, spec.frame.alt)
    elif spec.frame is not None:
        frame = spec.frame
    else:
        frame = fr.default_frame() if fr is not None else "ekf_origin"
    ref: GeoPoint | None
    if fr is None:
        if spec.frame is not None and frame != "ekf_origin":
            raise MissionError(path, [Problem(_line_of(node, ("frame",)), str(missing_reference(frame)))])
        ref, ref_ned = None, np.zeros(3)
    else:
        try:
            ref, ref_ned = fr.reference(frame), fr.reference_ned(frame)
        except FrameError as e:
            line = _line_of(node, ("frame",)) if spec.frame is not None else None
            raise MissionError(path, [Problem(line, str(e))]) from None
    origin_ = fr.ekf_origin if fr is not None else None
    out: list[NamedObstacle] = []
    problems = []
    seen: dict[str, int] = {}
    for i, ob in enumerate(spec.obstacles):
        line = _line_of(node, ("obstacles", i))
        if ob.name in seen:
            msg = f"obstacle '{ob.name}': the name is already used (obstacles.{seen[ob.name]})"
            problems.append(Problem(line, msg))
            continue
        seen[ob.name] = i
        margin = spec.margin_m if ob.margin_m is None else ob.margin_m
        try:
            poly = _build(ob, origin_, ref, ref_ned, box_top_d, model_)
            if margin > 0:
                poly = poly.expanded(margin)
        except (PolytopeError, ValueError) as e:
            problems.append(Problem(line, f"obstacle '{ob.name}': {e}"))
            continue
        out.append(NamedObstacle(ob.name, poly, margin, line))
    if problems:
        raise MissionError(path, problems)
    offset = (float(ref_ned[0]), float(ref_ned[1]), float(ref_ned[2]))
    return ObstacleSet(out, frame_label(frame), offset)


def parse_obstacles(
    text: str,
    path: str | Path = "<obstacles>",
    *,
    frames: Frames | None = None,
    origin: GeoPoint | None = None,
    box_top_d: float | None = None,
    model: GeoModel | None = None,
) -> list[NamedObstacle]:
    """The obstacles of :func:`parse_obstacle_set` (EKF-origin NED, margin applied)."""
    return parse_obstacle_set(
        text, path, frames=frames, origin=origin, box_top_d=box_top_d, model=model
    ).obstacles


def _name_at(data: object, loc: tuple[Any, ...]) -> str:
    if len(loc) >= 2 and loc[0] == "obstacles" and isinstance(data, dict):
        obs = data.get("obstacles")
        i = loc[1]
        if isinstance(obs, list) and isinstance(i, int) and i < len(obs) and isinstance(obs[i], dict):
            name = obs[i].get("name")
            if isinstance(name, str):
                return f" (obstacle '{name}')"
    return ""


def _build(
    ob: ObstacleSpec,
    origin: GeoPoint | None,
    ref: GeoPoint | None,
    ref_ned: npt.NDArray[np.float64],
    box_top_d: float | None,
    model: GeoModel,
) -> Polytope:
    """The obstacle in EKF-origin NED: file coordinates + ``ref_ned`` (the frame's point)."""
    if ob.box is not None:
        lo = np.asarray(ob.box.min_ned, dtype=float) + ref_ned
        hi = np.asarray(ob.box.max_ned, dtype=float) + ref_ned
        return Polytope.box(lo, hi, name=ob.name)
    if ob.halfspaces is not None:
        A = np.asarray(ob.halfspaces.A, dtype=float)
        # A (p - ref) <= b  <=>  A p <= b + A ref
        return Polytope(A, np.asarray(ob.halfspaces.b, dtype=float) + A @ ref_ned, name=ob.name)
    pr = ob.prism
    assert pr is not None
    if pr.polygon_ne is not None:
        poly = [[v[0] + ref_ned[0], v[1] + ref_ned[1]] for v in pr.polygon_ne]
    else:
        if origin is None or ref is None:
            raise ValueError("polygon_latlon needs the origin (give --origin or a mission with a home row)")
        assert pr.polygon_latlon is not None
        for lat, lon in pr.polygon_latlon:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ValueError(f"vertex ({lat}, {lon}) is not a latitude/longitude in degrees")
        poly = [
            list(geodetic_to_ned(lat, lon, ref.alt_m, origin, model=model)[:2])
            for lat, lon in pr.polygon_latlon
        ]
    ground = float(ref_ned[2])  # the frame's altitude: its D = 0
    if pr.down_range is not None:
        d_top, d_bottom = pr.down_range[0] + ground, pr.down_range[1] + ground
    elif pr.alt_band is not None:
        d_top, d_bottom = ground - pr.alt_band[1], ground - pr.alt_band[0]
    elif box_top_d is not None:
        d_top, d_bottom = box_top_d, ground
    else:
        raise ValueError("the prism has neither alt_band nor down_range, and no position box top is known")
    return Polytope.prism(poly, d_top, d_bottom, name=ob.name)


def load_obstacle_set(
    path: str | Path,
    *,
    frames: Frames | None = None,
    origin: GeoPoint | None = None,
    box_top_d: float | None = None,
    model: GeoModel | None = None,
) -> ObstacleSet:
    """Load an obstacle YAML file (schema in the module docstring) into EKF-origin NED; see
    :func:`parse_obstacle_set`. Raises :class:`~mavguide.config.ConfigError` (a MissionError:
    ``FILE:LINE: obstacle 'name': problem``)."""
    text = read_text_file(path, what="obstacle file")
    return parse_obstacle_set(text, path, frames=frames, origin=origin, box_top_d=box_top_d, model=model)


def load_obstacles(
    path: str | Path,
    *,
    frames: Frames | None = None,
    origin: GeoPoint | None = None,
    box_top_d: float | None = None,
    model: GeoModel | None = None,
) -> list[NamedObstacle]:
    """Load an obstacle YAML file into margin-expanded polytopes in EKF-origin NED (see
    :func:`load_obstacle_set`, which also says the frame and the offset applied)."""
    return load_obstacle_set(path, frames=frames, origin=origin, box_top_d=box_top_d, model=model).obstacles


__all__ = [
    "ConfigError",
    "NamedObstacle",
    "ObstacleSet",
    "load_obstacle_set",
    "load_obstacles",
    "parse_obstacle_set",
    "parse_obstacles",
]
