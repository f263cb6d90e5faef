"""Mission and fence items downloaded from a vehicle -> Mission Planner text -> the file loaders' types.

Pure: values in, text and types out (no I/O). :mod:`mavguide.service.mission_protocol` downloads the
items; this module turns them into QGC WPL 110 text (:func:`items_to_wpl`, the writer of
``mavguide mission download``) and then into the types of the file loaders with the loaders
themselves (:func:`mission_from_vehicle` -> :func:`mavguide.files.mission.parse_mission`,
:func:`fence_from_vehicle` -> :func:`mavguide.files.fence.parse_fence`), so every rule of ``check``
applies to a downloaded mission as to a file. Problems name where the items came from, e.g.
``vehicle udpin:0.0.0.0:14550 (mission):4: ...`` (:func:`vehicle_label`); a line number is the row
of the text :func:`items_to_wpl` writes (the header is line 1, item ``seq`` is line ``seq + 2``),
the same as in the file ``mission download`` writes.

Values, as ArduPilot and MAVProxy encode them (``AP_Mission::mavlink_int_to_mission_cmd``, MAVProxy
``wp_from_mission_item_int``): in MISSION_ITEM_INT, x and y of a command with a location
(:data:`LOCATION_COMMANDS`, pymavlink's ``has_location``) in a global frame are degrees x 1e7, in a
local frame metres x 1e4 (the MAVLink mission protocol's rule); x and y of other commands are sent
as they are. In the deprecated MISSION_ITEM they are floats as they are. ArduPilot reports its
global items in the non-INT frames (0, 3, 10) with the x 1e7 integers all the same. The fence of
mission_type 1 is rows of commands 5000-5004 (ArduPilot: frame 0, altitude 0, no home row).

Item 0 of an ArduPilot mission (mission_type 0) is the vehicle's home: it is written as item 0
(command 16), which :func:`parse_mission` takes as the home row. A PX4 mission has no home item (its
item 0 is the first waypoint): :func:`with_home_item` puts the vehicle's home in front as item 0.

Refused with a :class:`MissionError` naming the item, before anything is written: a value that is
NaN or infinite, beyond +-1e9 (the loader's limit), an integer field out of its MAVLink range, a
latitude or longitude out of range, items out of sequence or of another mission_type.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from mavguide.files.fence import FenceSet, parse_fence
from mavguide.files.frames import Frames
from mavguide.files.geodesy import GeoModel, GeoPoint
from mavguide.files.mission import (
    GLOBAL_FRAMES,
    MAX_ABS_VALUE,
    Mission,
    MissionError,
    Problem,
    command_label,
    parse_mission,
)

MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2
MISSION_TYPE_NAMES = {
    MISSION_TYPE_MISSION: "mission", MISSION_TYPE_FENCE: "fence", MISSION_TYPE_RALLY: "rally",
}

# MAV_CMD values whose x/y are a position (pymavlink 2.4.50, dialect "all": has_location="true";
# tests/files/test_files_vehicle_items.py checks this against the installed pymavlink)
LOCATION_COMMANDS = frozenset({
    16, 17, 18, 19, 21, 22, 23, 24, 25, 31, 34, 35, 36, 80, 81, 82, 84, 85, 94, 179, 188, 189, 192,
    195, 201, 252, 611, 4001, 4501, 5000, 5001, 5002, 5003, 5004, 5100, 30001, 31000, 31001, 31002,
    31003, 31004, 31005, 31006, 31007, 31008, 31009, 43003,
})
# MAV_FRAME values whose integer x/y are metres x 1e4 (the local frames)
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})
INT32_MAX = 2**31 - 1
MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT = 0, 16

XYEncoding = Literal["int", "float"]


@dataclass(frozen=True, slots=True)
class VehicleItem:
    """One mission item as the vehicle sent it (MISSION_ITEM_INT, or the deprecated MISSION_ITEM).

    ``xy`` says how x and y came: ``"int"`` (MISSION_ITEM_INT: int32 values, scaled as the module
    docstring says) or ``"float"`` (MISSION_ITEM: as they are). param1-4 and z are float32 on the wire.
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = MISSION_TYPE_MISSION
    xy: XYEncoding = "int"

    @property
    def label(self) -> str:
        return command_label(self.command)

    @property
    def xy_scale(self) -> int:
        """What x and y are divided by to give degrees (or metres): 1e7, 1e4 or 1."""
        if self.xy != "int" or self.command not in LOCATION_COMMANDS:
            return 1
        if self.frame in GLOBAL_FRAMES:
            return 10**7
        return 10**4 if self.frame in LOCAL_FRAMES else 1


@dataclass(frozen=True, slots=True)
class VehicleMission:
    """What a vehicle holds: its mission (mission_type 0, item 0 = ArduPilot's home) and its fence.

    ``==`` compares everything the vehicle sent; :meth:`same_plan` and :attr:`digest` ignore which item
    is *current* (it moves as a mission is flown, the plan does not), so "the mission changed before
    the hand-over" is ``not old.same_plan(new)``.
    """

    items: tuple[VehicleItem, ...]
    fence_items: tuple[VehicleItem, ...] = ()

    @property
    def digest(self) -> str:
        """SHA-256 (hex) of the plan: every field of every item except ``current``."""
        h = hashlib.sha256()
        for kind, items in (("mission", self.items), ("fence", self.fence_items)):
            h.update(f"{kind} {len(items)}\n".encode())
            for it in items:
                fields = (it.seq, it.frame, it.command, it.autocontinue, it.param1, it.param2, it.param3,
                          it.param4, it.x, it.y, it.z, it.mission_type, it.xy)
                h.update((" ".join(_canonical(v) for v in fields) + "\n").encode())
        return h.hexdigest()

    def same_plan(self, other: VehicleMission) -> bool:
        """True when both hold the same plan (every field equal but ``current``)."""
        return self.digest == other.digest


def with_home_item(plan: VehicleMission, home: tuple[float, float, float]) -> VehicleMission:
    """A mission without a home item (PX4's: measured on PX4 SITL with SIH, 4 waypoints uploaded, 4
    downloaded, seq 0 the first waypoint) with the vehicle's ``home`` (degrees, degrees, m AMSL:
    HOME_POSITION) put in front as item 0 (frame 0, command 16), the mission's home row as on
    ArduPilot; the other items move one seq up, the fence stays as it is."""
    lat, lon, alt = home
    item0 = VehicleItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                        round(lat * 1e7), round(lon * 1e7), float(alt))
    items = (item0, *(replace(it, seq=it.seq + 1) for it in plan.items))
    return VehicleMission(items, plan.fence_items)


def _canonical(v: object) -> str:
    return float(v).hex() if isinstance(v, float) else str(v)


def vehicle_label(connection: str, mission_type: int) -> str:
    """``vehicle CONNECTION (mission)``: the ``path`` of problems about downloaded items."""
    return f"vehicle {connection} ({MISSION_TYPE_NAMES.get(mission_type, f'mission_type {mission_type}')})"


# -- checks -----------------------------------------------------------------------------------
_INT_RANGES = (("seq", 65535), ("frame", 255), ("command", 65535), ("current", 255), ("autocontinue", 255))


def item_problems(items: tuple[VehicleItem, ...] | list[VehicleItem], mission_type: int) -> list[Problem]:
    """Everything that keeps ``items`` from being written (see the module docstring); [] if none.

    Each problem's line is the row the item would have (``seq + 2``), its message names the item.
    """
    problems: list[Problem] = []
    for i, it in enumerate(items):
        line = i + 2
        name = f"item {it.seq} {it.label}" if isinstance(it.command, int) else f"item {it.seq}"
        for field, top in _INT_RANGES:
            v = getattr(it, field)
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= top:
                problems.append(Problem(line, f"{name}: {field} must be a whole number from 0 to {top}, "
                                              f"got {v!r}"))
        if problems and problems[-1].line == line:
            continue
        if it.seq != i:
            problems.append(Problem(line, f"{name}: out of sequence (expected item {i})"))
        if it.mission_type != mission_type:
            problems.append(Problem(line, f"{name}: mission_type {it.mission_type}, expected {mission_type}"))
        if it.xy not in ("int", "float"):
            problems.append(Problem(line, f"{name}: unknown x/y encoding {it.xy!r}"))
            continue
        for field in ("param1", "param2", "param3", "param4", "x", "y", "z"):
            v = getattr(it, field)
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                problems.append(Problem(line, f"{name}: {field} is not a number: {v!r}"))
            elif not math.isfinite(v):
                problems.append(Problem(line, f"{name}: {field} is not finite ({v})"))
            elif field in ("x", "y") and it.xy == "int" and (v != int(v) or abs(v) > INT32_MAX):
                problems.append(Problem(line, f"{name}: {field} must be a 32-bit integer, got {v!r}"))
            elif abs(_value(it, field)) > MAX_ABS_VALUE:
                problems.append(Problem(line, f"{name}: {field} is out of range: {v!r}"))
        if problems and problems[-1].line == line:
            continue
        if it.command in LOCATION_COMMANDS and it.frame in GLOBAL_FRAMES:
            lat, lon = _value(it, "x"), _value(it, "y")
            if not -90.0 <= lat <= 90.0:
                problems.append(Problem(line, f"{name}: latitude {lat:.7f} is outside [-90, 90] degrees"))
            if not -180.0 <= lon <= 180.0:
                problems.append(Problem(line, f"{name}: longitude {lon:.7f} is outside [-180, 180] degrees"))
    return problems


def _value(it: VehicleItem, field: str) -> float:
    v = float(getattr(it, field))
    return v / it.xy_scale if field in ("x", "y") else v


# -- the writer -------------------------------------------------------------------------------
def _float32(v: float) -> str:
    """The shortest decimal that reads back as the same float32 (584.09, not 584.0900268554688)."""
    s = np.format_float_positional(np.float32(v), unique=True, trim="-")
    return "0" if s in ("-0", "0") else s


def _scaled(v: float, scale: int) -> str:
    """An integer over 10**k written exactly: -353632622 / 1e7 -> -35.3632622."""
    n = int(v)
    if scale == 1:
        return str(n)
    digits = len(str(scale)) - 1
    sign = "-" if n < 0 else ""
    whole, frac = divmod(abs(n), scale)
    return f"{sign}{whole}.{frac:0{digits}d}"


def _row(it: VehicleItem) -> str:
    if it.xy == "int":
        x, y = _scaled(it.x, it.xy_scale), _scaled(it.y, it.xy_scale)
    else:
        x, y = _float32(it.x), _float32(it.y)
    fields = [str(it.seq), str(it.current), str(it.frame), str(it.command),
              *(_float32(p) for p in (it.param1, it.param2, it.param3, it.param4)), x, y, _float32(it.z),
              str(it.autocontinue)]
    return "\t".join(fields)


def items_to_wpl(items: tuple[VehicleItem, ...] | list[VehicleItem], mission_type: int,
                 path: str = "<vehicle>") -> str:
    """QGC WPL 110 text of ``items`` (tab-separated, LF, one row per item in order): the same items
    always give the same bytes. Raise :class:`MissionError` (``path``, one problem per bad value)
    instead of writing anything not finite or out of range."""
    problems = item_problems(items, mission_type)
    if problems:
        raise MissionError(path, problems)
    return "QGC WPL 110\n" + "".join(_row(it) + "\n" for it in items)


# -- into the loaders' types ------------------------------------------------------------------
def mission_from_vehicle(items: tuple[VehicleItem, ...] | list[VehicleItem], path: str) -> Mission:
    """The downloaded mission (mission_type 0) as :func:`parse_mission` reads it; item 0 is the home row.

    A home at latitude 0, longitude 0 (ArduPilot before it has a position) is kept with a warning.
    """
    mission = parse_mission(items_to_wpl(items, MISSION_TYPE_MISSION, path), path)
    home = mission.home
    if home is not None and home.x == 0.0 and home.y == 0.0 and home.frame in GLOBAL_FRAMES:
        warning = Problem(home.line, "item 0 (the vehicle's home) is at latitude 0, longitude 0: the vehicle "
                                     "had no home position yet")
        return Mission(path=mission.path, home=home, items=mission.items,
                       warnings=(warning, *mission.warnings))
    return mission


def fence_from_vehicle(
    items: tuple[VehicleItem, ...] | list[VehicleItem],
    path: str,
    *,
    origin: GeoPoint | None = None,
    d_range: tuple[float, float] | None = None,
    margin_m: float = 0.0,
    model: GeoModel | None = None,
    frames: Frames | None = None,
) -> FenceSet:
    """The downloaded fence (mission_type 1) as :func:`parse_fence` reads it (the same keywords)."""
    text = items_to_wpl(items, MISSION_TYPE_FENCE, path)
    return parse_fence(text, path, origin=origin, d_range=d_range, margin_m=margin_m, model=model,
                       frames=frames)


__all__ = [
    "LOCATION_COMMANDS", "MISSION_TYPE_FENCE", "MISSION_TYPE_MISSION", "MISSION_TYPE_RALLY", "VehicleItem",
    "VehicleMission", "fence_from_vehicle", "item_problems", "items_to_wpl", "mission_from_vehicle",
    "vehicle_label", "with_home_item",
]
