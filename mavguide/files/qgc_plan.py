"""QGroundControl ``.plan`` files (JSON) -> the types of the Mission Planner loaders.

What is read (the format QGroundControl writes: top level ``fileType: "Plan"``, ``version: 1``,
``mission`` version 2, ``geoFence`` version 2, ``rallyPoints``):

* ``mission.items``: every ``SimpleItem`` becomes a :class:`~mavguide.files.mission.MissionItem`
  holding what a Mission Planner file would hold: ``frame``, ``command``, ``params[0..3]`` as
  param1..4, ``params[4..6]`` as x / y / z (latitude, longitude, altitude, or local metres),
  ``autoContinue``. Items are numbered 1, 2, ... after the home item 0, as QGroundControl uploads them;
  a DO_JUMP's param1 (a ``doJumpId`` in the file) becomes the number of the item it names. ``null``
  params (QGroundControl's NaN, "not given") become 0, which means the same for the commands flown
  here (no hold, no radius; latitude and longitude 0 = "where the vehicle is", as in ArduPilot); a
  ``null`` altitude of a waypoint or take-off is refused (QGroundControl computes terrain altitudes
  only when it uploads). Items of the older form with ``coordinate`` and 4 ``params`` are read too.
* ``ComplexItem`` (survey, corridor scan, structure scan, landing patterns): refused with its JSON
  path: QGroundControl generates their waypoints itself, from camera and pattern settings.
* ``mission.plannedHomePosition`` [lat, lon, alt AMSL]: the home item 0, frame 0 (AMSL), as the first
  row of a Mission Planner file.
* ``geoFence`` (only when the file is given as a fence: :func:`parse_plan_fence`): ``polygons``
  (``polygon`` = [[lat, lon], ...], ``inclusion``) and ``circles`` (``circle`` = {``center``:
  [lat, lon], ``radius``: m}, ``inclusion``); ``breachReturn`` is ignored, as the Mission Planner
  fence's return point is. The old ``version: 1`` fence, which QGroundControl itself ignores, is
  refused. :mod:`mavguide.files.fence` turns the areas into obstacles and the inclusion box.
* ``rallyPoints.points``: ignored, with a warning.

Every problem names the JSON path (``mission.items[3].params[4]``) and the line of that value in the
file; invalid JSON names the line and column. Pure apart from reading the file in the ``load_*`` /
:func:`plan_has_fence` functions.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavguide.files.mission import (
    MAX_ABS_VALUE,
    Mission,
    MissionError,
    MissionItem,
    Problem,
    command_label,
    is_plan_file,
    latlon_range_problems,
    read_text_file,
)

__all__ = [
    "COMPLEX_ITEM_NAMES",
    "PlanFence",
    "PlanFenceArea",
    "load_plan_mission",
    "parse_plan_fence",
    "parse_plan_mission",
    "plan_has_fence",
]

COMPLEX_ITEM_NAMES: dict[str, str] = {
    "survey": "survey",
    "CorridorScan": "corridor scan",
    "StructureScan": "structure scan",
    "fwLandingPattern": "fixed-wing landing pattern",
    "vtolLandingPattern": "VTOL landing pattern",
}
_PARAM_NAMES = ("param1", "param2", "param3", "param4", "latitude / x", "longitude / y", "altitude / z")
_NEEDS_ALTITUDE = frozenset({16, 22})  # NAV_WAYPOINT, NAV_TAKEOFF: the guidance flies to their altitude
_DO_JUMP = 177
_MAX_DEPTH = 5  # JSON paths whose lines are indexed: mission.items[i].params[j] is 5 deep
_NEWLINE = re.compile(r"\r\n|\r|\n")

PathKey = tuple[str | int, ...]


def _path_text(key: PathKey) -> str:
    out = ""
    for k in key:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def _short(value: Any) -> str:
    try:
        s = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        s = repr(value)
    return s if len(s) <= 40 else s[:40] + "..."


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    return "an object"


class _Lines:
    """The 1-based line of each JSON value (paths up to ``_MAX_DEPTH`` deep) of a valid JSON text.

    A small scan over the text (strings skipped with their escapes), run only after ``json.loads``
    accepted the text. Line breaks are LF, CRLF or a lone CR.
    """

    def __init__(self, text: str) -> None:
        self._lines: dict[PathKey, int] = {}
        self._scan(text)

    def _scan(self, text: str) -> None:
        stack: list[list[Any]] = []  # [is_object, key or index]
        expect_key = False
        line, i, n = 1, 0, len(text)
        while i < n:
            c = text[i]
            if c == "\n" or c == "\r":
                if not (c == "\r" and i + 1 < n and text[i + 1] == "\n"):
                    line += 1
                i += 1
            elif c in " \t:":
                i += 1
            elif c == '"':
                j = i + 1
                while j < n and text[j] != '"':
                    j += 2 if text[j] == "\\" else 1
                if stack and stack[-1][0] and expect_key:
                    stack[-1][1] = json.loads(text[i : j + 1])
                    expect_key = False
                else:
                    self._record(stack, line)
                i = j + 1
            elif c in "{[":
                self._record(stack, line)
                stack.append([c == "{", None if c == "{" else 0])
                expect_key = c == "{"
                i += 1
            elif c in "}]":
                stack.pop()
                expect_key = False
                i += 1
            elif c == ",":
                if stack[-1][0]:
                    expect_key = True
                else:
                    stack[-1][1] += 1
                i += 1
            else:  # a number or a literal
                self._record(stack, line)
                while i < n and text[i] not in ",]} \t\r\n":
                    i += 1

    def _record(self, stack: list[list[Any]], line: int) -> None:
        if len(stack) <= _MAX_DEPTH:
            key = tuple(f[1] for f in stack)
            self._lines.setdefault(key, line)

    def of(self, key: PathKey) -> int | None:
        """The line of the value at ``key``, or of the deepest enclosing value indexed."""
        for k in range(len(key), -1, -1):
            line = self._lines.get(key[:k])
            if line is not None:
                return line
        return None


def _position(text: str, pos: int) -> tuple[int, int]:
    """1-based line and column of character ``pos`` (LF, CRLF or CR line breaks)."""
    line, start = 1, 0
    for m in _NEWLINE.finditer(text, 0, pos):
        line, start = line + 1, m.end()
    return line, pos - start + 1


def _decode(text: str, path: str) -> tuple[Any, _Lines]:
    text = text.removeprefix("\ufeff")
    if not text.strip():
        raise MissionError(path, [Problem(None, "empty file: no QGroundControl plan (JSON) in it")])
    try:
        doc = json.loads(text, parse_constant=float)
    except json.JSONDecodeError as e:
        line, col = _position(text, e.pos)
        at_end = "" if text[e.pos :].strip() else ": the end of the file; is it cut short?"
        msg = f"invalid JSON: {e.msg} (line {line}, column {col}{at_end})"
        raise MissionError(path, [Problem(line, msg)]) from None
    except RecursionError:
        raise MissionError(path, [Problem(None, "invalid JSON: nested too deeply")]) from None
    return doc, _Lines(text)


class _Reader:
    """Problems of one file, each with its JSON path and line."""

    def __init__(self, lines: _Lines) -> None:
        self.lines = lines
        self.problems: list[Problem] = []
        self.warnings: list[Problem] = []

    def problem(self, key: PathKey, message: str, *, warning: bool = False) -> None:
        p = Problem(self.lines.of(key), message, json_path=_path_text(key) or None)
        (self.warnings if warning else self.problems).append(p)

    def member(self, obj: dict[str, Any], key: PathKey, name: str, kind: type | tuple[type, ...],
               what: str, *, required: bool = True) -> Any:
        """``obj[name]`` if it is of ``kind`` (booleans are not numbers); a problem otherwise."""
        if name not in obj:
            if required:
                self.problem(key, f"{name!r} is missing: expected {what}")
            return None
        v = obj[name]
        if isinstance(v, kind) and not (isinstance(v, bool) and bool not in _as_tuple(kind)):
            return v
        self.problem((*key, name), f"expected {what}, got {_type_name(v)} {_short(v)}")
        return None

    def number(self, value: Any, key: PathKey, what: str) -> float | None:
        """A finite number within the loaders' range, else a problem (None)."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.problem(key, f"{what}: expected a number, got {_type_name(value)} {_short(value)}")
            return None
        v = float(value) if not isinstance(value, int) or abs(value) <= MAX_ABS_VALUE else math.inf
        if not math.isfinite(v):
            if isinstance(value, float) and math.isnan(value):
                self.problem(key, f"{what} is not finite: NaN (write null, as QGroundControl does)")
            else:
                self.problem(key, f"{what} is out of range: {_short(value)}")
            return None
        if abs(v) > MAX_ABS_VALUE:
            self.problem(key, f"{what} is out of range: {_short(value)}")
            return None
        return v

    def whole(self, value: Any, key: PathKey, what: str, largest: int) -> int | None:
        v = self.number(value, key, what)
        if v is None:
            return None
        if v != int(v) or not 0 <= v <= largest:
            self.problem(key, f"{what} must be a whole number from 0 to {largest}, got {_short(value)}")
            return None
        return int(v)


def _as_tuple(kind: type | tuple[type, ...]) -> tuple[type, ...]:
    return kind if isinstance(kind, tuple) else (kind,)


def _top(doc: Any, r: _Reader) -> dict[str, Any] | None:
    """The top-level object, checked as QGroundControl checks it (fileType "Plan", version 1)."""
    if not isinstance(doc, dict):
        r.problem((), f"expected a QGroundControl plan (a JSON object), got {_type_name(doc)}")
        return None
    file_type = doc.get("fileType")
    if file_type != "Plan":
        got = "no fileType" if "fileType" not in doc else f"fileType {_short(file_type)}"
        r.problem(("fileType",) if "fileType" in doc else (),
                  f"not a QGroundControl plan: expected \"fileType\": \"Plan\", got {got}")
        return None
    version = doc.get("version")
    if "version" not in doc:
        r.problem((), "'version' is missing: expected 1 (the plan file format's version)")
        return None
    if version != 1 or isinstance(version, bool):
        r.problem(("version",),
                  f"plan file version {_short(version)} is not read: only version 1 "
                  "(QGroundControl 3.2 and later)")
        return None
    return doc


def parse_plan_mission(text: str, path: str | Path = "<plan>") -> Mission:
    """The mission of a ``.plan`` text (see the module docstring); MissionError listing every problem."""
    path = str(path)
    doc, lines = _decode(text, path)
    r = _Reader(lines)
    top = _top(doc, r)
    mission = None if top is None else r.member(top, (), "mission", dict, "the mission object")
    if mission is None:
        raise MissionError(path, r.problems)
    mkey: PathKey = ("mission",)
    version = mission.get("version")
    if version != 2 or isinstance(version, bool):
        r.problem((*mkey, "version") if "version" in mission else mkey,
                  f"mission version {_short(version)} is not read: only version 2 (QGroundControl 3.2 and "
                  "later); open and save the plan in a current QGroundControl")
        raise MissionError(path, r.problems)
    home = _home(mission, mkey, r)
    raw_items = r.member(mission, mkey, "items", list, "the list of mission items")
    items: list[MissionItem] = []
    jump_ids: dict[int, int] = {}  # doJumpId -> item number
    jumps: list[tuple[int, PathKey]] = []  # index into items, path
    for i, raw in enumerate(raw_items or []):
        key: PathKey = (*mkey, "items", i)
        item = _simple_item(raw, key, len(items) + 1, r)
        if item is None:
            continue
        jump_id = raw.get("doJumpId") if isinstance(raw, dict) else None
        if isinstance(jump_id, int) and not isinstance(jump_id, bool):
            jump_ids.setdefault(jump_id, item.seq)
        if item.command == _DO_JUMP:
            jumps.append((len(items), key))
        items.append(item)
    for k, key in jumps:
        it = items[k]
        target = jump_ids.get(int(it.param1)) if it.param1 == int(it.param1) else None
        if target is None:
            msg = f"{it.label}: no item has doJumpId {it.param1:g} (param1, the item to jump to)"
            r.problem((*key, "params", 0), msg)
        else:
            items[k] = _replace_param1(it, float(target))
    rally = top.get("rallyPoints") if top is not None else None
    if isinstance(rally, dict) and isinstance(rally.get("points"), list) and rally["points"]:
        n = len(rally["points"])
        r.problem(("rallyPoints", "points"),
                  f"{n} rally point{'s' if n != 1 else ''} ignored: the guidance does not use rally points "
                  "(the autopilot's RTL may, if they are uploaded to it)", warning=True)
    if r.problems:
        raise MissionError(path, r.problems)
    return Mission(path=path, home=home, items=tuple(items), warnings=tuple(r.warnings))


def _replace_param1(it: MissionItem, value: float) -> MissionItem:
    return MissionItem(it.line, it.seq, it.current, it.frame, it.command, value, it.param2, it.param3,
                       it.param4, it.x, it.y, it.z, it.autocontinue, it.json_path)


def _home(mission: dict[str, Any], mkey: PathKey, r: _Reader) -> MissionItem | None:
    """plannedHomePosition as the home item 0 (frame 0, altitude AMSL); None when absent."""
    raw = r.member(mission, mkey, "plannedHomePosition", list, "[latitude, longitude, altitude AMSL]",
                   required=False)
    key: PathKey = (*mkey, "plannedHomePosition")
    if raw is None:
        return None
    if len(raw) != 3:
        r.problem(key, f"expected [latitude, longitude, altitude AMSL], got {len(raw)} values")
        return None
    vals = [r.number(v, (*key, k), name) for k, (v, name) in
            enumerate(zip(raw, ("latitude", "longitude", "altitude"), strict=True))]
    if any(v is None for v in vals):
        return None
    lat, lon, alt = (float(v) for v in vals if v is not None)
    item = MissionItem(r.lines.of(key) or 1, 0, 1, 0, 16, 0.0, 0.0, 0.0, 0.0, lat, lon, alt, 1,
                       json_path=_path_text(key))
    for m in latlon_range_problems(item, _short(raw[0]), _short(raw[1])):
        r.problem(key, m.replace(item.label, "planned home", 1))
    return item


def _complex_refusal(raw: dict[str, Any]) -> str:
    kind = raw.get("complexItemType")
    name = "complex item"
    if isinstance(kind, str):
        name = COMPLEX_ITEM_NAMES.get(kind, f"complex item {_short(kind)}")
    return (
        f"{name} (ComplexItem) is not read: QGroundControl generates its waypoints itself from the "
        "pattern's settings when it uploads; replace it by waypoints (SimpleItem), or fly the "
        "mission the vehicle holds after QGroundControl uploaded it"
    )


def _simple_item(raw: Any, key: PathKey, seq: int, r: _Reader) -> MissionItem | None:
    if not isinstance(raw, dict):
        r.problem(key, f"expected a mission item (an object), got {_type_name(raw)} {_short(raw)}")
        return None
    kind = r.member(raw, key, "type", str, '"SimpleItem" or "ComplexItem"')
    if kind is None:
        return None
    if kind == "ComplexItem":
        r.problem(key, _complex_refusal(raw))
        return None
    if kind != "SimpleItem":
        r.problem((*key, "type"), f'unknown item type {_short(kind)}: expected "SimpleItem" or "ComplexItem"')
        return None
    n_before = len(r.problems)
    command = r.whole(raw["command"], (*key, "command"), "command", 65535) if "command" in raw else None
    if "command" not in raw:
        r.problem(key, "'command' is missing: expected the MAV_CMD number")
    frame = r.whole(raw["frame"], (*key, "frame"), "frame", 255) if "frame" in raw else None
    if "frame" not in raw:
        r.problem(key, "'frame' is missing: expected the MAV_FRAME number")
    auto = r.member(raw, key, "autoContinue", bool, "true or false", required=False)
    params = _params(raw, key, command, r)
    if len(r.problems) > n_before or command is None or frame is None or params is None:
        return None
    p1, p2, p3, p4, x, y, z = params
    item = MissionItem(r.lines.of(key) or 1, seq, 0, frame, command, p1, p2, p3, p4, x, y, z,
                       0 if auto is False else 1, json_path=_path_text(key))
    for m in latlon_range_problems(item, _short(params[4]), _short(params[5])):
        r.problem((*key, "params", 4 if ": latitude " in m else 5), m)
    return None if len(r.problems) > n_before else item


def _params(raw: dict[str, Any], key: PathKey, command: int | None, r: _Reader) -> list[float] | None:
    """The 7 params as Mission Planner would hold them (null -> 0, see the module docstring)."""
    params = r.member(raw, key, "params", list, "a list of 7 params (numbers or null)")
    if params is None:
        return None
    pkey: PathKey = (*key, "params")
    values: list[Any] = list(params)
    coordinate = raw.get("coordinate")
    if len(values) == 4 and coordinate is not None:  # the older item form: params 1-4 + coordinate
        if not (isinstance(coordinate, list) and len(coordinate) == 3):
            msg = f"expected [latitude, longitude, altitude], got {_short(coordinate)}"
            r.problem((*key, "coordinate"), msg)
            return None
        values += coordinate
    elif len(values) != 7:
        msg = f"expected 7 params (param1-4, latitude / x, longitude / y, altitude / z), got {len(values)}"
        r.problem(pkey, msg)
        return None
    out: list[float] = []
    label = command_label(command) if command is not None else "item"
    for k, v in enumerate(values):
        vkey: PathKey = (*pkey, k) if k < len(params) else (*key, "coordinate", k - 4)
        if v is None:
            if k == 6 and command in _NEEDS_ALTITUDE:
                r.problem(vkey, f"{label}: the altitude is null: give it (QGroundControl computes a terrain-"
                          "following altitude only when it uploads; use a relative or AMSL altitude)")
            out.append(0.0)
            continue
        x = r.number(v, vkey, f"{label}: {_PARAM_NAMES[k]}")
        out.append(0.0 if x is None else x)
    if command in (16, 21, 22) and (values[4] is None) != (values[5] is None):
        r.problem(pkey, f"{label}: only one of latitude and longitude is null: give both, or neither "
                  "(null for both means where the vehicle is)")
    return out


# -- the geofence --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanFenceArea:
    """One area of a ``.plan`` geofence, geodetic (degrees, metres): a polygon (``vertices``) or a
    circle (``center``, ``radius_m``); ``line`` / ``json_path`` say where it is in the file."""

    inclusion: bool
    vertices: tuple[tuple[float, float], ...]  # (lat, lon); empty for a circle
    center: tuple[float, float] | None  # (lat, lon) of a circle
    radius_m: float
    line: int | None
    json_path: str

    @property
    def is_circle(self) -> bool:
        return self.center is not None


@dataclass(frozen=True)
class PlanFence:
    """The geofence of a ``.plan``: its areas in file order (polygons, then circles) and warnings."""

    areas: tuple[PlanFenceArea, ...]
    warnings: tuple[Problem, ...] = ()


def parse_plan_fence(text: str, path: str | Path = "<plan>") -> PlanFence:
    """The geofence of a ``.plan`` text; MissionError when it is broken or the plan has none."""
    path = str(path)
    doc, lines = _decode(text, path)
    r = _Reader(lines)
    top = _top(doc, r)
    if top is None:
        raise MissionError(path, r.problems)
    gkey: PathKey = ("geoFence",)
    fence = r.member(top, (), "geoFence", dict, "the geofence object", required=False)
    if r.problems:
        raise MissionError(path, r.problems)
    if fence is None:
        msg = ("the plan has no geofence (no \"geoFence\" object): draw one in QGroundControl's Plan "
               "view (GeoFence), or give the fence another way")
        raise MissionError(path, [Problem(1, msg, json_path="geoFence")])
    version = fence.get("version")
    if version == 1 and not isinstance(version, bool) and fence.get("polygon") in (None, []):
        msg = "the plan's geofence is empty (an old version 1 geofence without a polygon)"
        raise MissionError(path, [Problem(lines.of(gkey), msg, json_path="geoFence")])
    if version == 1 and not isinstance(version, bool):
        r.problem((*gkey, "version"), "geofence version 1 is an old format that QGroundControl itself no "
                  "longer reads (it ignores it): draw the fence again in a current QGroundControl and save")
        raise MissionError(path, r.problems)
    if version != 2 or isinstance(version, bool):
        r.problem((*gkey, "version") if "version" in fence else gkey,
                  f"geofence version {_short(version)} is not read: only version 2")
        raise MissionError(path, r.problems)
    areas: list[PlanFenceArea] = []
    for name, reader in (("polygons", _fence_polygon), ("circles", _fence_circle)):
        raw_list = r.member(fence, gkey, name, list, f"the list of {name}", required=False) or []
        for i, raw in enumerate(raw_list):
            area = reader(raw, (*gkey, name, i), r)
            if area is not None:
                areas.append(area)
    if r.problems:
        raise MissionError(path, r.problems)
    if not areas:
        msg = "the plan's geofence is empty (no polygons, no circles)"
        raise MissionError(path, [Problem(lines.of(gkey), msg, json_path="geoFence")])
    return PlanFence(areas=tuple(areas), warnings=tuple(r.warnings))


def _inclusion(raw: dict[str, Any], key: PathKey, r: _Reader) -> bool | None:
    v = r.member(raw, key, "inclusion", bool, "true (keep in) or false (keep out)")
    return v if isinstance(v, bool) else None


def _latlon(raw: Any, key: PathKey, r: _Reader, what: str) -> tuple[float, float] | None:
    if not (isinstance(raw, list) and len(raw) in (2, 3)):
        r.problem(key, f"{what}: expected [latitude, longitude], got {_short(raw)}")
        return None
    lat = r.number(raw[0], (*key, 0), f"{what}: latitude")
    lon = r.number(raw[1], (*key, 1), f"{what}: longitude")
    if lat is None or lon is None:
        return None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        r.problem(key, f"{what}: ({lat:g}, {lon:g}) is not a latitude/longitude in degrees")
        return None
    if lat == 0.0 and lon == 0.0:
        r.problem(key, f"{what}: fence point at latitude 0, longitude 0")
        return None
    return lat, lon


def _area_head(raw: Any, key: PathKey, r: _Reader, what: str, name: str, kind: type,
               expected: str) -> tuple[bool, str, Any] | None:
    """``inclusion``, its word and the member ``name`` of a fence area object, or None (problems noted)."""
    if not isinstance(raw, dict):
        r.problem(key, f"expected a fence {what} (an object), got {_type_name(raw)} {_short(raw)}")
        return None
    inclusion = _inclusion(raw, key, r)
    value = r.member(raw, key, name, kind, expected)
    if inclusion is None or value is None:
        return None
    return inclusion, "inclusion" if inclusion else "exclusion", value


def _fence_polygon(raw: Any, key: PathKey, r: _Reader) -> PlanFenceArea | None:
    expected = "the list of [latitude, longitude] vertices"
    head = _area_head(raw, key, r, "polygon", "polygon", list, expected)
    if head is None:
        return None
    inclusion, kind, verts_raw = head
    verts = [_latlon(v, (*key, "polygon", k), r, f"{kind} polygon vertex {k + 1}")
             for k, v in enumerate(verts_raw)]
    if any(v is None for v in verts):
        return None
    if len(verts) < 3:
        r.problem((*key, "polygon"), f"{kind} polygon has {len(verts)} vertices; at least 3")
        return None
    return PlanFenceArea(inclusion, tuple(v for v in verts if v is not None), None, 0.0,
                         r.lines.of(key), _path_text(key))


def _fence_circle(raw: Any, key: PathKey, r: _Reader) -> PlanFenceArea | None:
    head = _area_head(raw, key, r, "circle", "circle", dict, '{"center": [lat, lon], "radius": metres}')
    if head is None:
        return None
    inclusion, kind, circle = head
    ckey: PathKey = (*key, "circle")
    center = _latlon(circle.get("center"), (*ckey, "center"), r, f"{kind} circle centre")
    radius = r.number(circle.get("radius"), (*ckey, "radius"), f"{kind} circle radius")
    if center is None or radius is None:
        return None
    if radius <= 0:
        r.problem((*ckey, "radius"), f"{kind} circle: radius {radius:g} m must be > 0")
        return None
    return PlanFenceArea(inclusion, (), center, radius, r.lines.of(key), _path_text(key))


# -- reading files -------------------------------------------------------------------------------


def load_plan_mission(path: str | Path) -> Mission:
    """Read a ``.plan`` file's mission (:func:`parse_plan_mission`)."""
    return parse_plan_mission(read_text_file(path, what="plan file"), path)


def plan_has_fence(path: str | Path) -> bool:
    """Whether a ``.plan`` file has a geofence worth loading (a polygon or circle, in any version, so
    that an old one is refused by :func:`parse_plan_fence` rather than dropped); False for files that
    are not ``.plan`` JSON. MissionError if the file cannot be read or is not valid JSON."""
    text = read_text_file(path, what="plan file")
    if not is_plan_file(path, text):
        return False
    doc, _ = _decode(text, str(path))
    fence = doc.get("geoFence") if isinstance(doc, dict) else None
    if not isinstance(fence, dict):
        return False
    return any(isinstance(fence.get(k), list) and bool(fence[k]) for k in ("polygons", "circles", "polygon"))
