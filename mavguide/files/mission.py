"""Mission Planner waypoint files (QGC WPL 110) as users have them.

Format (one item per line, after the header line ``QGC WPL 110``)::

    INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 X/LAT Y/LON Z/ALT AUTOCONTINUE

Accepted, as pymavlink and Mission Planner accept them: fields separated by tabs and/or spaces
(also trailing or leading spaces inside the row), LF, CRLF or CR line endings, a UTF-8 BOM, ``#``
comment lines, blank lines, no final newline, integers written as ``16`` or ``16.0``. Like
pymavlink, items are taken in file order; INDEX is kept for messages and a gap only warns.

The first item is the home row when its INDEX is 0 and its command is 0 (Mission Planner's
command-0 home) or 16 (NAV_WAYPOINT); a file without such a row has no home (``Mission.home`` is
None) and every row is a mission item.

Refused with a :class:`MissionError` naming the file and line: a missing or wrong header (with a
hint for QGroundControl ``.plan`` JSON, old ``QGC WPL 100`` files and fence files), a row without
exactly 12 fields, text in a number field, NaN or infinity, a value out of range (latitude beyond
+-90 deg, longitude beyond +-180 deg in a global frame, any number beyond 1e9), binary junk, an
empty file. A mission is loaded completely or not at all. What the items *mean* (which commands
can be flown) is decided by :mod:`mavguide.files.plan`.

:func:`load_mission` also reads QGroundControl ``.plan`` files (:mod:`mavguide.files.qgc_plan`) into
the same types; :func:`parse_mission` reads only QGC WPL 110 text.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from mavguide.config import ConfigError

MAX_FILE_BYTES = 10_000_000
MAX_ABS_VALUE = 1e9
_MAX_LISTED = 20

FIELD_NAMES = (
    "INDEX",
    "CURRENT",
    "FRAME",
    "COMMAND",
    "PARAM1",
    "PARAM2",
    "PARAM3",
    "PARAM4",
    "X/LATITUDE",
    "Y/LONGITUDE",
    "Z/ALTITUDE",
    "AUTOCONTINUE",
)
_INT_FIELDS = {0: 65535, 1: 255, 2: 255, 3: 65535, 11: 255}  # field index -> largest value
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_LINE_BREAK = re.compile(r"\r\n|\r|\n")

# MAV_FRAME values whose x/y are latitude/longitude in degrees
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})

FRAME_NAMES: dict[int, str] = {
    0: "GLOBAL (AMSL)",
    1: "LOCAL_NED",
    2: "MISSION",
    3: "GLOBAL_RELATIVE_ALT",
    4: "LOCAL_ENU",
    5: "GLOBAL_INT",
    6: "GLOBAL_RELATIVE_ALT_INT",
    7: "LOCAL_OFFSET_NED",
    8: "BODY_NED",
    9: "BODY_OFFSET_NED",
    10: "GLOBAL_TERRAIN_ALT",
    11: "GLOBAL_TERRAIN_ALT_INT",
    12: "BODY_FRD",
    20: "LOCAL_FRD",
    21: "LOCAL_FLU",
}

COMMAND_NAMES: dict[int, str] = {
    0: "HOME",
    16: "NAV_WAYPOINT",
    17: "NAV_LOITER_UNLIM",
    18: "NAV_LOITER_TURNS",
    19: "NAV_LOITER_TIME",
    20: "NAV_RETURN_TO_LAUNCH",
    21: "NAV_LAND",
    22: "NAV_TAKEOFF",
    23: "NAV_LAND_LOCAL",
    24: "NAV_TAKEOFF_LOCAL",
    25: "NAV_FOLLOW",
    30: "NAV_CONTINUE_AND_CHANGE_ALT",
    31: "NAV_LOITER_TO_ALT",
    80: "NAV_ROI",
    81: "NAV_PATHPLANNING",
    82: "NAV_SPLINE_WAYPOINT",
    84: "NAV_VTOL_TAKEOFF",
    85: "NAV_VTOL_LAND",
    92: "NAV_GUIDED_ENABLE",
    93: "NAV_DELAY",
    94: "NAV_PAYLOAD_PLACE",
    112: "CONDITION_DELAY",
    113: "CONDITION_CHANGE_ALT",
    114: "CONDITION_DISTANCE",
    115: "CONDITION_YAW",
    176: "DO_SET_MODE",
    177: "DO_JUMP",
    178: "DO_CHANGE_SPEED",
    179: "DO_SET_HOME",
    180: "DO_SET_PARAMETER",
    181: "DO_SET_RELAY",
    182: "DO_REPEAT_RELAY",
    183: "DO_SET_SERVO",
    184: "DO_REPEAT_SERVO",
    185: "DO_FLIGHTTERMINATION",
    186: "DO_CHANGE_ALTITUDE",
    187: "DO_SET_ACTUATOR",
    189: "DO_LAND_START",
    190: "DO_RALLY_LAND",
    191: "DO_GO_AROUND",
    192: "DO_REPOSITION",
    193: "DO_PAUSE_CONTINUE",
    194: "DO_SET_REVERSE",
    195: "DO_SET_ROI_LOCATION",
    196: "DO_SET_ROI_WPNEXT_OFFSET",
    197: "DO_SET_ROI_NONE",
    198: "DO_SET_ROI_SYSID",
    200: "DO_CONTROL_VIDEO",
    201: "DO_SET_ROI",
    202: "DO_DIGICAM_CONFIGURE",
    203: "DO_DIGICAM_CONTROL",
    204: "DO_MOUNT_CONFIGURE",
    205: "DO_MOUNT_CONTROL",
    206: "DO_SET_CAM_TRIGG_DIST",
    207: "DO_FENCE_ENABLE",
    208: "DO_PARACHUTE",
    209: "DO_MOTOR_TEST",
    210: "DO_INVERTED_FLIGHT",
    211: "DO_GRIPPER",
    212: "DO_AUTOTUNE_ENABLE",
    213: "NAV_SET_YAW_SPEED",
    214: "DO_SET_CAM_TRIGG_INTERVAL",
    215: "DO_SET_RESUME_REPEAT_DIST",
    216: "DO_SPRAYER",
    217: "DO_SEND_SCRIPT_MESSAGE",
    218: "DO_AUX_FUNCTION",
    220: "DO_MOUNT_CONTROL_QUAT",
    222: "DO_GUIDED_LIMITS",
    223: "DO_ENGINE_CONTROL",
    224: "DO_SET_MISSION_CURRENT",
    1000: "DO_GIMBAL_MANAGER_PITCHYAW",
    2000: "IMAGE_START_CAPTURE",
    2001: "IMAGE_STOP_CAPTURE",
    2500: "VIDEO_START_CAPTURE",
    2501: "VIDEO_STOP_CAPTURE",
    5000: "NAV_FENCE_RETURN_POINT",
    5001: "NAV_FENCE_POLYGON_VERTEX_INCLUSION",
    5002: "NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
    5003: "NAV_FENCE_CIRCLE_INCLUSION",
    5004: "NAV_FENCE_CIRCLE_EXCLUSION",
    5100: "NAV_RALLY_POINT",
}


def command_label(command: int) -> str:
    """``NAME (number)`` for messages, e.g. ``DO_JUMP (177)``."""
    name = COMMAND_NAMES.get(command)
    return f"{name} ({command})" if name else f"command {command}"


def frame_label(frame: int) -> str:
    name = FRAME_NAMES.get(frame)
    return f"frame {frame} ({name})" if name else f"frame {frame}"


@dataclass(frozen=True, slots=True)
class Problem:
    """One finding about an input file: ``line`` is the 1-based file line (None: the file as a whole).

    ``message`` names the command concerned but never the file path, so that the same input gives the
    same messages wherever it lies; :func:`format_problem` adds the path for humans. ``json_path``
    (JSON files: a QGroundControl ``.plan``) names the value concerned, e.g.
    ``mission.items[3].params[4]``; None for text files.
    """

    line: int | None
    message: str
    json_path: str | None = None


def format_problem(path: str | Path, problem: Problem) -> str:
    """``FILE:LINE: message`` (``FILE: message`` without a line); with a JSON path
    ``FILE:LINE: JSON.PATH: message`` (``FILE: JSON.PATH: message`` without a line)."""
    where = f"{path}" if problem.line is None else f"{path}:{problem.line}"
    if problem.json_path is not None:
        return f"{where}: {problem.json_path}: {problem.message}"
    return f"{where}: {problem.message}"


class MissionError(ConfigError):
    """An input file that cannot be read; ``str()`` is one ``FILE:LINE: problem`` line per problem."""

    def __init__(self, path: str | Path, problems: list[Problem] | tuple[Problem, ...]) -> None:
        self.path = str(path)
        self.problems = tuple(problems)
        shown = [format_problem(self.path, p) for p in self.problems[:_MAX_LISTED]]
        if len(self.problems) > _MAX_LISTED:
            shown.append(f"{self.path}: ... and {len(self.problems) - _MAX_LISTED} more problems")
        super().__init__("\n".join(shown))


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One row of a QGC WPL 110 file, as written (no unit conversion); ``line`` is the 1-based file line.

    An item of a QGroundControl ``.plan`` holds what the same item would hold in a Mission Planner
    file; its ``line`` is the line of the item's ``{`` in the JSON text and ``json_path`` its place
    (``mission.items[3]``, ``mission.plannedHomePosition`` for the home item; None for text files).
    """

    line: int
    seq: int
    current: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    autocontinue: int
    json_path: str | None = None

    @property
    def label(self) -> str:
        return command_label(self.command)


@dataclass(frozen=True, slots=True)
class Mission:
    """A whole mission file: the home row (if any) and the items after it, in file order."""

    path: str
    home: MissionItem | None
    items: tuple[MissionItem, ...]
    warnings: tuple[Problem, ...] = ()


def read_text_file(path: str | Path, *, what: str = "file") -> str:
    """Read a small text file, refusing missing, unreadable, huge, binary or non-text files clearly.

    UTF-8 (with or without BOM) is expected; other 8-bit text is read as Latin-1 so that a comment in
    a legacy encoding does not make a file unreadable (its number fields are still checked).
    """
    p = Path(path)
    try:
        if p.is_dir():
            raise MissionError(p, [Problem(None, "is a directory, not a file")])
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise MissionError(p, [Problem(None, f"{size} bytes is too large for a {what}")])
        data = p.read_bytes()
    except FileNotFoundError:
        raise MissionError(p, [Problem(None, "file not found")]) from None
    except PermissionError:
        raise MissionError(p, [Problem(None, "permission denied")]) from None
    except OSError as e:
        raise MissionError(p, [Problem(None, f"cannot read: {e.strerror or e}")]) from None
    if b"\x00" in data:
        raise MissionError(p, [Problem(None, f"binary data, not a text {what}")])
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def split_lines(text: str) -> list[str]:
    """Lines of a text whatever its line endings (LF, CRLF, CR)."""
    lines = _LINE_BREAK.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def parse_number(token: str) -> float | None:
    """A finite decimal number (no NaN, inf, hex or underscores), or None."""
    if not _NUMBER.fullmatch(token):
        return None
    v = float(token)
    return v if v == v and abs(v) != float("inf") else None


def _snippet(text: str, n: int = 40) -> str:
    s = text.strip()
    return repr(s if len(s) <= n else s[:n] + "...")


def _parse_row(fields: list[str], line_no: int) -> tuple[MissionItem | None, list[Problem]]:
    problems: list[Problem] = []
    values: list[float] = []
    for i, tok in enumerate(fields):
        v = parse_number(tok)
        if v is None:
            low = tok.lower().lstrip("+-")
            why = "is not finite" if low in ("nan", "inf", "infinity") else "is not a number"
            problems.append(Problem(line_no, f"field {i + 1} ({FIELD_NAMES[i]}) {why}: {_snippet(tok)}"))
            values.append(0.0)
            continue
        if i in _INT_FIELDS:
            if v != int(v) or not 0 <= v <= _INT_FIELDS[i]:
                problems.append(
                    Problem(
                        line_no,
                        f"field {i + 1} ({FIELD_NAMES[i]}) must be a whole number from 0 to "
                        f"{_INT_FIELDS[i]}, got {tok}",
                    )
                )
        elif abs(v) > MAX_ABS_VALUE:
            problems.append(Problem(line_no, f"field {i + 1} ({FIELD_NAMES[i]}) is out of range: {tok}"))
        values.append(v)
    if problems:
        return None, problems
    item = MissionItem(
        line=line_no,
        seq=int(values[0]),
        current=int(values[1]),
        frame=int(values[2]),
        command=int(values[3]),
        param1=values[4],
        param2=values[5],
        param3=values[6],
        param4=values[7],
        x=values[8],
        y=values[9],
        z=values[10],
        autocontinue=int(values[11]),
    )
    problems += [Problem(line_no, m) for m in latlon_range_problems(item, fields[8], fields[9])]
    return (None, problems) if problems else (item, [])


def latlon_range_problems(item: MissionItem, lat_text: str, lon_text: str) -> list[str]:
    """Messages for a latitude / longitude out of range in a global frame (0, 0 means "here": allowed);
    ``lat_text`` / ``lon_text`` are the values as the file wrote them."""
    out: list[str] = []
    if item.frame in GLOBAL_FRAMES and not (item.x == 0.0 and item.y == 0.0):
        if not -90.0 <= item.x <= 90.0:
            out.append(f"{item.label}: latitude {lat_text} is outside [-90, 90] degrees")
        if not -180.0 <= item.y <= 180.0:
            out.append(f"{item.label}: longitude {lon_text} is outside [-180, 180] degrees")
    return out


def _header_problem(first: str) -> str:
    s = first.strip()
    if s.startswith("{") or s.startswith("["):
        return (
            "this is a JSON file (a QGroundControl .plan?), not a Mission Planner waypoint file: "
            "save the mission as .waypoints (QGC WPL 110)"
        )
    if s.startswith("QGC WPL 100"):
        return "'QGC WPL 100' is the old 13-column format: save the mission again as QGC WPL 110"
    if s.startswith("QGC WPL"):
        return f"unsupported version {_snippet(s)}: only 'QGC WPL 110' is read"
    parts = s.split()
    if len(parts) == 2 and all(parse_number(t) is not None for t in parts):
        return "this looks like a fence file ('lat lon' per line), not a mission: pass it with --fence"
    return f"not a QGC WPL 110 mission file: the first line should be 'QGC WPL 110', got {_snippet(s)}"


def parse_mission(text: str, path: str | Path = "<mission>") -> Mission:
    """Parse the text of a QGC WPL 110 file (see the module docstring); raise MissionError if unreadable."""
    path = str(path)
    lines = split_lines(text.removeprefix("\ufeff"))
    content = (i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#"))
    header_at = next(content, None)
    if header_at is None:
        raise MissionError(path, [Problem(None, "empty file: no 'QGC WPL 110' header and no items")])
    if lines[header_at].strip() != "QGC WPL 110":
        raise MissionError(path, [Problem(header_at + 1, _header_problem(lines[header_at]))])
    items: list[MissionItem] = []
    problems: list[Problem] = []
    for i in range(header_at + 1, len(lines)):
        s = lines[i].strip()
        if not s or s.startswith("#"):
            continue
        fields = s.split()
        if len(fields) != 12:
            problems.append(
                Problem(i + 1, f"expected 12 fields ({' '.join(FIELD_NAMES)}), found {len(fields)}")
            )
            continue
        item, row_problems = _parse_row(fields, i + 1)
        problems.extend(row_problems)
        if item is not None:
            items.append(item)
    if problems:
        raise MissionError(path, problems)
    warnings: list[Problem] = []
    home: MissionItem | None = None
    if items and items[0].seq == 0 and items[0].command in (0, 16):
        home = items.pop(0)
    expected = (home.seq + 1) if home is not None else (items[0].seq if items else 0)
    for it in items:
        if it.seq != expected:
            warnings.append(
                Problem(
                    it.line,
                    f"{it.label}: item number {it.seq} out of sequence (expected {expected}); "
                    "items are flown in file order",
                )
            )
        expected = it.seq + 1
    return Mission(path=path, home=home, items=tuple(items), warnings=tuple(warnings))


def is_plan_file(path: str | Path, text: str) -> bool:
    """Whether a file is a QGroundControl ``.plan`` (JSON): its suffix is ``.plan`` or its first
    non-blank character is ``{``."""
    return Path(path).suffix.lower() == ".plan" or text.lstrip("\ufeff \t\r\n").startswith("{")


def load_mission(path: str | Path) -> Mission:
    """Load a Mission Planner waypoint file (QGC WPL 110) or a QGroundControl ``.plan``
    (:mod:`mavguide.files.qgc_plan`, chosen by :func:`is_plan_file`); raise MissionError
    ("FILE:LINE: problem")."""
    text = read_text_file(path, what="mission file")
    if is_plan_file(path, text):
        from mavguide.files.qgc_plan import parse_plan_mission

        return parse_plan_mission(text, path)
    return parse_mission(text, path)
