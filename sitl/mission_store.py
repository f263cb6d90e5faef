"""The SITL's mission, fence and rally storage and ArduPilot's MAVLink mission protocol on top of it.

Storage (:class:`MissionStore`) is the vehicle's "EEPROM": it belongs to the server
(:class:`sitl.server.Sitl`), not to the :class:`sitl.autopilot.Autopilot`, so it survives an
autopilot restart (``Sitl.restart_autopilot``) as ArduPilot's mission, fence and rally storage
survives a reboot. It holds three lists of :class:`StoredItem` (MISSION_ITEM_INT fields), one per
MAV_MISSION_TYPE: the mission (0), the fence (1) and the rally points (2).

The protocol (:class:`MissionProtocol`, recreated at every autopilot boot) is ArduPilot's
``libraries/GCS_MAVLink/MissionItemProtocol*.cpp``: one protocol object per mission type, shared by
every channel, which is what ArduPilot has (the state of an upload records the channel and the
ground station it serves; a second ground station is denied while it runs). It does no I/O and
reads no clock: the link gives it each message with the channel it came on and the vehicle's time,
and :meth:`MissionProtocol.update` is called every autopilot tick; each call returns what to send
(:class:`Reply`: a message for a channel) and what to say (:class:`sitl.autopilot.Event`
STATUSTEXTs).

Download. MISSION_REQUEST_LIST -> MISSION_COUNT (the number of stored items; for the mission it
counts item 0, the home item, once a mission was uploaded or the vehicle has a home, as the real
ArduCopter does; an empty or cleared mission counts 0 before home is set);
MISSION_REQUEST_INT -> MISSION_ITEM_INT; the legacy MISSION_REQUEST -> MISSION_ITEM (lat/lon in
degrees) and once "got MISSION_REQUEST; use MISSION_REQUEST_INT!". A sequence number beyond the
list -> MISSION_COUNT (to "educate the GCS") and MISSION_ACK INVALID_SEQUENCE, except mission item
0, which can always be read. While an upload of that type runs, MISSION_REQUEST_LIST and
MISSION_REQUEST_INT get MISSION_ACK DENIED. Nothing is kept per download: the ground station's
closing MISSION_ACK needs no answer. Item 0 of the mission is always the vehicle's CURRENT home
(AP_Mission::read_cmd_from_storage: frame GLOBAL, NAV_WAYPOINT, altitude AMSL; zeros before home is
set), whatever was uploaded as item 0. Downloaded mission items carry current 0 and autocontinue 1
(MissionItemProtocol_Waypoints::get_item; no mission runs here); fence items frame GLOBAL, z 0,
param1 the vertex count or radius (MissionItemProtocol_Fence); rally points frame
GLOBAL_RELATIVE_ALT (MissionItemProtocol_Rally).

Upload. MISSION_COUNT from a ground station starts it; the vehicle asks for item after item with
MISSION_REQUEST (ArduPilot's MissionItemProtocol::queued_request_send sends MISSION_REQUEST, id 40,
with the mission type; ground stations answer it with MISSION_ITEM_INT or MISSION_ITEM), each as
soon as the previous item arrived, and again when no item came for ``REQUEST_RESEND_S`` (1 s);
after ``UPLOAD_TIMEOUT_S`` (8 s) without an item the upload is given up: MISSION_ACK
OPERATION_CANCELLED to the ground station and "Mission upload timeout" ("Fence ...", "Rally ...").
An item with the wrong sequence number gets MISSION_ACK INVALID_SEQUENCE and the upload goes on
(the request is repeated after 1 s); an item from another system or component during the upload
gets DENIED; an item the type refuses ends the upload with its error (mission type 1 takes only the
fence commands 5000-5004 and 5005, in a global frame; type 2 only RALLY_POINT 5100 in
GLOBAL_RELATIVE_ALT; type 0 no fence or rally command and finite parameters, latitude and
longitude in range). The last item -> MISSION_ACK ACCEPTED ("Flight plan received" for a mission).
MISSION_COUNT 0 clears the list (ACCEPTED at once). A MISSION_COUNT from the ground station that
runs the upload restarts it; from another one it is DENIED. As ArduPilot, the mission and the rally
points are written item by item as they arrive (the list is first cut to the new count), so a
cancelled upload leaves a mixture; the fence is kept aside and written at the end only if it
passes AC_PolyFence_loader::validate_fence (polygons of at least 3 vertices whose count matches
the vertices given, one return point, positive circle radii, valid lat/lon), else "Fence
validation failed" and MISSION_ACK ERROR, the old fence kept.

MISSION_CLEAR_ALL (per mission type) -> MISSION_ACK ACCEPTED; DENIED (and ERROR) while another
ground station uploads that type. MISSION_TYPE_ALL (255) is not a protocol of ArduPilot's and is
ignored, as there. MISSION_SET_CURRENT sets the current mission item (1 .. count - 1) and answers
with MISSION_CURRENT, which the link also streams in the EXTENDED_STATUS group as ArduCopter does.

Not copied: ArduPilot stores mission items in its own packed form, which rounds some parameters
(e.g. NAV_WAYPOINT's hold time to whole seconds); here every field comes back as uploaded (floats
as float32 on the wire). MISSION_WRITE_PARTIAL_LIST, opaque ids and the MAVLink 1 refusal of
fence and rally transfers are not implemented.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot import MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING, Event

ML = mavlink

MISSION, FENCE, RALLY = 0, 1, 2
MISSION_TYPES = (MISSION, FENCE, RALLY)
TYPE_NAMES = {MISSION: "Mission", FENCE: "Fence", RALLY: "Rally"}

#: ArduPilot MissionItemProtocol::update: a missing item is asked for again after 1 s (plus the
#: link's stream slow-down, 0 here) ...
REQUEST_RESEND_S = 1.0
#: ... and the upload is given up 8 s (upload_timeout_ms) after the last item arrived
UPLOAD_TIMEOUT_S = 8.0
#: the largest lists accepted (ArduPilot's depend on the board's storage; these are round numbers)
MAX_ITEMS = {MISSION: 700, FENCE: 200, RALLY: 20}

CMD_NAV_WAYPOINT = 16
CMD_FENCE_RETURN_POINT = 5000
CMD_FENCE_POLYGON_INCLUSION = 5001
CMD_FENCE_POLYGON_EXCLUSION = 5002
CMD_FENCE_CIRCLE_INCLUSION = 5003
CMD_FENCE_CIRCLE_EXCLUSION = 5004
CMD_FENCE_HOME_CIRCLE_INCLUSION = 5005  # MAVLink development.xml
CMD_RALLY_POINT = 5100
FENCE_COMMANDS = frozenset(range(5000, 5006))
POLYGON_COMMANDS = frozenset({CMD_FENCE_POLYGON_INCLUSION, CMD_FENCE_POLYGON_EXCLUSION})
CIRCLE_COMMANDS = frozenset(
    {CMD_FENCE_CIRCLE_INCLUSION, CMD_FENCE_CIRCLE_EXCLUSION, CMD_FENCE_HOME_CIRCLE_INCLUSION}
)

#: MAV_FRAME values whose x/y are latitude/longitude (MISSION_ITEM_INT: degrees * 1e7)
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
#: MAV_FRAME values whose x/y are metres (MISSION_ITEM_INT: metres * 1e4, common.xml)
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})
RALLY_FRAMES = frozenset({3, 6})  # GLOBAL_RELATIVE_ALT and its _INT twin

_ENC = mavlink.MAVLink(None)  # builds messages only; the link's channels number and send them


@dataclass(frozen=True, slots=True)
class StoredItem:
    """One stored item with the fields of MISSION_ITEM_INT (x, y as integers: 1e7 deg or 1e4 m)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, m: Any) -> StoredItem:
        """From a MISSION_ITEM_INT, or a MISSION_ITEM (lat/lon in degrees, scaled as ArduPilot's
        convert_MISSION_ITEM_to_MISSION_ITEM_INT does by the frame)."""
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            x, y = _scale_xy(int(m.frame), float(x), float(y))
        return cls(
            int(m.seq), int(m.frame), int(m.command), int(m.current), int(m.autocontinue),
            float(m.param1), float(m.param2), float(m.param3), float(m.param4),
            int(x), int(y), float(m.z),
        )

    def xy_degrees_or_metres(self) -> tuple[float, float]:
        """x, y as MISSION_ITEM carries them (degrees in a global frame, metres in a local one)."""
        if self.frame in GLOBAL_FRAMES:
            return self.x / 1e7, self.y / 1e7
        if self.frame in LOCAL_FRAMES:
            return self.x / 1e4, self.y / 1e4
        return float(self.x), float(self.y)


def _scale_xy(frame: int, x: float, y: float) -> tuple[int, int]:
    if not (math.isfinite(x) and math.isfinite(y)):
        return 0, 0  # refused later by the item checks (a non-finite latitude is out of range)
    k = 1e7 if frame in GLOBAL_FRAMES else 1e4 if frame in LOCAL_FRAMES else 1.0
    return int(round(x * k)), int(round(y * k))


class MissionStore:
    """The stored mission, fence and rally points (see the module docstring); kept across reboots."""

    def __init__(self) -> None:
        self._items: dict[int, list[StoredItem]] = {t: [] for t in MISSION_TYPES}
        #: the current mission item (MISSION_SET_CURRENT; 0 = none chosen)
        self.current_seq = 0
        #: bumped at every change of any list (tests, and whoever caches a download)
        self.changes = 0

    def items(self, mission_type: int) -> tuple[StoredItem, ...]:
        """The stored items of ``mission_type`` (the mission's item 0 as uploaded, not the home)."""
        return tuple(self._items[mission_type])

    def count(self, mission_type: int) -> int:
        return len(self._items[mission_type])

    def set_items(self, mission_type: int, items: Iterable[StoredItem]) -> None:
        """Replace a whole list (renumbered 0..n-1), as a completed upload or a preload does."""
        self._items[mission_type] = [replace(it, seq=i) for i, it in enumerate(items)]
        self._changed(mission_type)

    def clear(self, mission_type: int) -> None:
        self.set_items(mission_type, [])

    def truncate(self, mission_type: int, count: int) -> None:
        """Cut a list to ``count`` items (AP_Mission::truncate / AP_Rally::truncate)."""
        del self._items[mission_type][count:]
        self._changed(mission_type)

    def put(self, mission_type: int, item: StoredItem) -> bool:
        """Replace item ``item.seq`` or append it right after the last one; False beyond the end."""
        lst = self._items[mission_type]
        if item.seq < len(lst):
            lst[item.seq] = item
        elif item.seq == len(lst):
            lst.append(item)
        else:
            return False
        self._changed(mission_type)
        return True

    def _changed(self, mission_type: int) -> None:
        self.changes += 1
        if mission_type == MISSION and self.current_seq >= len(self._items[MISSION]):
            self.current_seq = 0


def check_item(mission_type: int, it: StoredItem) -> int:
    """The MAV_MISSION_RESULT for storing ``it`` in ``mission_type`` (ACCEPTED or why not)."""
    if mission_type == FENCE:
        if it.frame not in GLOBAL_FRAMES:
            return int(ML.MAV_MISSION_UNSUPPORTED_FRAME)
        if not math.isfinite(it.param1):
            return int(ML.MAV_MISSION_INVALID_PARAM1)
        if it.command in POLYGON_COMMANDS and not 0 <= it.param1 <= 255:
            return int(ML.MAV_MISSION_INVALID_PARAM1)
        if it.command not in FENCE_COMMANDS:
            return int(ML.MAV_MISSION_UNSUPPORTED)
        return int(ML.MAV_MISSION_ACCEPTED)
    if mission_type == RALLY:
        if it.command != CMD_RALLY_POINT:
            return int(ML.MAV_MISSION_UNSUPPORTED)
        if it.frame not in RALLY_FRAMES:
            return int(ML.MAV_MISSION_UNSUPPORTED_FRAME)
        if not -90e7 <= it.x <= 90e7:
            return int(ML.MAV_MISSION_INVALID_PARAM5_X)
        if not -180e7 <= it.y <= 180e7:
            return int(ML.MAV_MISSION_INVALID_PARAM6_Y)
        if not (math.isfinite(it.z) and -32768 <= it.z <= 32767):
            return int(ML.MAV_MISSION_INVALID_PARAM7)
        return int(ML.MAV_MISSION_ACCEPTED)
    # the mission (AP_Mission::mavlink_int_to_mission_cmd / sanity_check_params, in short)
    if it.command in FENCE_COMMANDS or it.command == CMD_RALLY_POINT:
        return int(ML.MAV_MISSION_UNSUPPORTED)
    for i, p in enumerate((it.param1, it.param2, it.param3)):
        if not math.isfinite(p):
            return int(ML.MAV_MISSION_INVALID_PARAM1) + i
    if math.isinf(it.param4):  # param 4 (yaw) may be NaN: "no change"
        return int(ML.MAV_MISSION_INVALID_PARAM4)
    if not math.isfinite(it.z):
        return int(ML.MAV_MISSION_INVALID_PARAM7)
    if it.frame in GLOBAL_FRAMES and (it.x, it.y) != (0, 0):
        if not -90e7 <= it.x <= 90e7:
            return int(ML.MAV_MISSION_INVALID_PARAM5_X)
        if not -180e7 <= it.y <= 180e7:
            return int(ML.MAV_MISSION_INVALID_PARAM6_Y)
    return int(ML.MAV_MISSION_ACCEPTED)


def validate_fence(items: Sequence[StoredItem]) -> str | None:
    """None when ArduPilot would store this fence (AC_PolyFence_loader::validate_fence), else why not
    (ArduPilot's STATUSTEXT)."""
    expecting: int | None = None
    remaining = 0
    declared = 0
    seen_return = False
    for it in items:
        cmd = it.command
        latlon = True
        if cmd in POLYGON_COMMANDS:
            n = int(it.param1)
            if n < 3:
                return f"Invalid vertex count ({n})"
            if remaining == 0:
                remaining = declared = n
                expecting = cmd
            elif cmd != expecting:
                return f"Received incorrect vertex type (want={expecting} got={cmd})"
            elif n != declared:
                return f"Unexpected vertex count want={declared} got={n}"
            remaining -= 1
        elif cmd in CIRCLE_COMMANDS or cmd == CMD_FENCE_RETURN_POINT:
            if remaining:
                return f"Received incorrect type (want={expecting} got={cmd})"
            if cmd == CMD_FENCE_RETURN_POINT:
                if seen_return:
                    return "Multiple return points"
                seen_return = True
            elif not it.param1 > 0.0:
                return "Non-positive circle radius"
            latlon = cmd != CMD_FENCE_HOME_CIRCLE_INCLUSION
        else:
            return f"Unsupported fence command {cmd}"
        if latlon and not (-90e7 <= it.x <= 90e7 and -180e7 <= it.y <= 180e7):
            return "Bad lat or lon"
    if remaining:
        return "Incorrect item count"
    return None


@dataclass(frozen=True, slots=True)
class Reply:
    """A message for the link to send on ``channel`` (the channel object the request came on)."""

    channel: Any
    msg: Any


Output = Reply | Event


@dataclass(frozen=True, slots=True)
class Home:
    """The vehicle's home for mission item 0: degrees * 1e7 and metres AMSL (zeros: not set)."""

    lat_e7: int = 0
    lon_e7: int = 0
    alt_m: float = 0.0


@dataclass
class _Upload:
    """The state of one running upload (MissionItemProtocol's receiving, request_i, dest_*, link)."""

    channel: Any
    sysid: int
    compid: int
    count: int
    next_seq: int
    last_receive_s: float
    last_request_s: float
    #: the fence is collected here and written at the end (MissionItemProtocol_Fence._new_items)
    buffer: list[StoredItem] = field(default_factory=list)
    item_warning_sent: bool = False


class MissionProtocol:
    """ArduPilot's mission item protocol for the three types over one :class:`MissionStore`.

    ``home_item`` False (the PX4 personality): the mission has no home item: a download answers the
    stored items as they are, item 0 being the first uploaded (PX4's mission protocol; measured on PX4
    SITL with SIH: four waypoints uploaded, four downloaded, seq 0 the first waypoint)."""

    def __init__(self, store: MissionStore, sysid: int, compid: int = 1, *, home_item: bool = True) -> None:
        self.home_item = home_item
        self.store = store
        self.sysid = sysid
        self.compid = compid
        self._uploads: dict[int, _Upload] = {}
        self._request_warning_sent = False

    def receiving(self, mission_type: int) -> bool:
        """An upload of ``mission_type`` is running."""
        return mission_type in self._uploads

    # --- messages -----------------------------------------------------------------------------------
    def handle(self, channel: Any, m: Any, now_s: float, home: Home) -> list[Output]:
        """One MISSION_* message from a ground station on ``channel`` at vehicle time ``now_s``."""
        kind = m.get_type()
        mt = int(getattr(m, "mission_type", 0))
        if kind == "MISSION_SET_CURRENT":
            return self._set_current(channel, int(m.seq))
        if mt not in MISSION_TYPES:
            return []  # ArduPilot has no protocol for it (MISSION_TYPE_ALL included): ignored
        src = (m.get_srcSystem(), m.get_srcComponent())
        if kind == "MISSION_REQUEST_LIST":
            if self.receiving(mt):
                return [self._ack(channel, src, ML.MAV_MISSION_DENIED, mt)]
            return [Reply(channel, _ENC.mission_count_encode(*src, self._download_count(mt, home), mt))]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._request(channel, src, mt, int(m.seq), kind == "MISSION_REQUEST", home)
        if kind == "MISSION_COUNT":
            return self._count(channel, src, mt, int(m.count), now_s)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(channel, src, mt, m, now_s)
        if kind == "MISSION_CLEAR_ALL":
            out = self._cancel_upload(channel, src, mt)
            if out:
                return [*out, self._ack(channel, src, ML.MAV_MISSION_ERROR, mt)]
            self.store.clear(mt)
            return [self._ack(channel, src, ML.MAV_MISSION_ACCEPTED, mt)]
        return []  # MISSION_ACK closing a download, and what is not implemented

    def update(self, now_s: float) -> list[Output]:
        """Re-request a missing item after REQUEST_RESEND_S, give up after UPLOAD_TIMEOUT_S."""
        out: list[Output] = []
        for mt, up in list(self._uploads.items()):
            if now_s - up.last_receive_s > UPLOAD_TIMEOUT_S:
                del self._uploads[mt]
                out.append(Event(MAV_SEVERITY_WARNING, f"{TYPE_NAMES[mt]} upload timeout"))
                cancelled = ML.MAV_MISSION_OPERATION_CANCELLED
                out.append(self._ack(up.channel, (up.sysid, up.compid), cancelled, mt))
            elif now_s - up.last_request_s > REQUEST_RESEND_S:
                out.append(self._next_request(mt, up, now_s))
        return out

    def mission_current(self) -> Any:
        """MISSION_CURRENT as ArduPilot fills it: current item, total = count - 1, mission state."""
        n = self.store.count(MISSION)
        state = ML.MISSION_STATE_NOT_STARTED if n > 1 else ML.MISSION_STATE_NO_MISSION
        return _ENC.mission_current_encode(self.store.current_seq, max(0, n - 1), state, 0)

    # --- download -----------------------------------------------------------------------------------
    def _download_count(self, mt: int, home: Home) -> int:
        """MISSION_COUNT of a download: the stored items; the mission counts at least its item 0 once
        the vehicle has a home (measured on the real ArduCopter: 1 with nothing uploaded, 0 before
        home is set; docs/ardupilot-sitl.md, "Missions and fences on the real ArduCopter")."""
        n = self.store.count(mt)
        if mt == MISSION and self.home_item and (home.lat_e7 != 0 or home.lon_e7 != 0):
            return max(n, 1)
        return n

    def _request(
        self, channel: Any, src: tuple[int, int], mt: int, seq: int, legacy: bool, home: Home
    ) -> list[Output]:
        if not legacy and self.receiving(mt):
            return [self._ack(channel, src, ML.MAV_MISSION_DENIED, mt)]
        item = self._item_for_download(mt, seq, home)
        if item is None:
            return [
                Reply(channel, _ENC.mission_count_encode(*src, self._download_count(mt, home), mt)),
                self._ack(channel, src, ML.MAV_MISSION_INVALID_SEQUENCE, mt),
            ]
        out: list[Output] = []
        if legacy:
            x, y = item.xy_degrees_or_metres()
            msg = _ENC.mission_item_encode(
                *src, item.seq, item.frame, item.command, item.current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4, x, y, item.z, mt,
            )
            if not self._request_warning_sent:
                self._request_warning_sent = True
                out.append(Event(MAV_SEVERITY_WARNING, "got MISSION_REQUEST; use MISSION_REQUEST_INT!"))
        else:
            msg = _ENC.mission_item_int_encode(
                *src, item.seq, item.frame, item.command, item.current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z, mt,
            )
        out.append(Reply(channel, msg))
        return out

    def _item_for_download(self, mt: int, seq: int, home: Home) -> StoredItem | None:
        items = self.store.items(mt)
        if mt == MISSION and seq == 0 and self.home_item:  # always readable: the current home
            return StoredItem(0, 0, CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, home.lat_e7, home.lon_e7, home.alt_m)
        if not 0 <= seq < len(items):
            return None
        it = items[seq]
        if mt == MISSION:
            return replace(it, current=0, autocontinue=1)
        if mt == FENCE:
            return StoredItem(seq, 0, it.command, 0, 0, it.param1 if it.command != CMD_FENCE_RETURN_POINT
                              else 0.0, 0, 0, 0, it.x, it.y, 0.0)
        return StoredItem(seq, 3, CMD_RALLY_POINT, 0, 0, 0, 0, 0, 0, it.x, it.y, float(round(it.z)))

    # --- upload -------------------------------------------------------------------------------------
    def _cancel_upload(self, channel: Any, src: tuple[int, int], mt: int) -> list[Output]:
        """MissionItemProtocol::cancel_upload: [] if nothing runs or it was this station's (dropped),
        else the DENIED reply."""
        up = self._uploads.get(mt)
        if up is None:
            return []
        if (up.sysid, up.compid) != src:
            return [self._ack(channel, src, ML.MAV_MISSION_DENIED, mt)]
        del self._uploads[mt]
        return []

    def _count(self, channel: Any, src: tuple[int, int], mt: int, count: int, now_s: float) -> list[Output]:
        out = self._cancel_upload(channel, src, mt)
        if out:
            return out
        if count > MAX_ITEMS[mt]:
            return [
                self._ack(channel, src, ML.MAV_MISSION_NO_SPACE, mt),
                Event(MAV_SEVERITY_WARNING, f"Only {MAX_ITEMS[mt]} items are supported"),
            ]
        if mt != FENCE:
            self.store.truncate(mt, count)  # the mission and the rally points are cut at once
        up = _Upload(channel, src[0], src[1], count, 0, now_s, now_s)
        if count == 0:
            return self._complete(mt, up)
        self._uploads[mt] = up
        return [self._next_request(mt, up, now_s)]

    def _next_request(self, mt: int, up: _Upload, now_s: float) -> Reply:
        up.last_request_s = now_s
        return Reply(up.channel, _ENC.mission_request_encode(up.sysid, up.compid, up.next_seq, mt))

    def _item(self, channel: Any, src: tuple[int, int], mt: int, m: Any, now_s: float) -> list[Output]:
        up = self._uploads.get(mt)
        if up is None:
            return []  # not receiving: ArduPilot drops it
        out: list[Output] = []
        if m.get_type() == "MISSION_ITEM" and not up.item_warning_sent:
            up.item_warning_sent = True
            out.append(Event(MAV_SEVERITY_WARNING, "got MISSION_ITEM; GCS should send MISSION_ITEM_INT"))
        if int(m.seq) != up.next_seq:
            return [*out, self._ack(up.channel, src, ML.MAV_MISSION_INVALID_SEQUENCE, mt)]
        if src != (up.sysid, up.compid):
            return [*out, self._ack(up.channel, src, ML.MAV_MISSION_DENIED, mt)]
        item = StoredItem.from_message(m)
        result = check_item(mt, item)
        if result == ML.MAV_MISSION_ACCEPTED:
            if mt == FENCE:
                up.buffer.append(item)
            elif not self.store.put(mt, item):
                result = int(ML.MAV_MISSION_ERROR)
        if result != ML.MAV_MISSION_ACCEPTED:
            del self._uploads[mt]
            return [*out, self._ack(up.channel, src, result, mt)]
        up.last_receive_s = now_s
        up.next_seq += 1
        if up.next_seq >= up.count:
            del self._uploads[mt]
            return [*out, *self._complete(mt, up)]
        return [*out, self._next_request(mt, up, now_s)]

    def _complete(self, mt: int, up: _Upload) -> list[Output]:
        """MissionItemProtocol::transfer_is_complete: the type's complete(), then the ack."""
        src = (up.sysid, up.compid)
        out: list[Output] = []
        result = int(ML.MAV_MISSION_ACCEPTED)
        if mt == FENCE:
            why = validate_fence(up.buffer)
            if why is None:
                self.store.set_items(FENCE, up.buffer)
            else:
                out.append(Event(MAV_SEVERITY_WARNING, why))
                out.append(Event(MAV_SEVERITY_WARNING, "Fence validation failed"))
                result = int(ML.MAV_MISSION_ERROR)
        elif mt == MISSION:
            out.append(Event(MAV_SEVERITY_INFO, "Flight plan received"))
        else:
            out.append(Event(MAV_SEVERITY_INFO, "Rally points received"))
        out.append(self._ack(up.channel, src, result, mt))
        return out

    # --- the rest -----------------------------------------------------------------------------------
    def _set_current(self, channel: Any, seq: int) -> list[Output]:
        if not 0 < seq < self.store.count(MISSION):
            return []  # AP_Mission::set_current_cmd fails: nothing is sent
        self.store.current_seq = seq
        return [Reply(channel, self.mission_current())]

    @staticmethod
    def _ack(channel: Any, dest: tuple[int, int], result: int, mt: int) -> Reply:
        return Reply(channel, _ENC.mission_ack_encode(dest[0], dest[1], int(result), mt))


# --- preloading from files (``mavguide-sitl --mission FILE --fence FILE``) ----------------------------
class StoreFileError(ValueError):
    """A file that cannot be preloaded; the message names the file and what to do."""


def _row_item(row: Any, seq: int) -> StoredItem:
    x, y = _scale_xy(int(row.frame), float(row.x), float(row.y))
    return StoredItem(
        seq, int(row.frame), int(row.command), int(row.current), int(row.autocontinue),
        float(row.param1), float(row.param2), float(row.param3), float(row.param4), x, y, float(row.z),
    )


def mission_items_from_file(path: str) -> list[StoredItem]:
    """The rows of a mission file (``mavguide.files.mission.load_mission``) as a stored mission: its
    home row (or a blank NAV_WAYPOINT when it has none) as item 0, then its items in file order."""
    from mavguide.files.mission import load_mission

    mission = load_mission(path)  # MissionError (a ConfigError) says what is wrong, with the line
    rows = list(mission.items)
    items = [_row_item(mission.home, 0) if mission.home is not None
             else StoredItem(0, 0, CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 0, 0, 0.0)]
    items += [_row_item(r, i + 1) for i, r in enumerate(rows)]
    for it, row in zip(items[1:], rows, strict=True):
        result = check_item(MISSION, it)
        if result != ML.MAV_MISSION_ACCEPTED:
            raise StoreFileError(f"{path}:{row.line}: {_result_name(result)}: ArduPilot refuses this item")
    if len(items) > MAX_ITEMS[MISSION]:
        raise StoreFileError(f"{path}: {len(items)} items, the vehicle stores at most {MAX_ITEMS[MISSION]}")
    return items


def fence_items_from_file(path: str) -> tuple[list[StoredItem], list[StoredItem]]:
    """(fence items, rally points) of a Mission Planner fence file in QGC WPL 110 (5000-5005 rows,
    5100 rows as rally points; a home row first is skipped). A legacy ``lat lon`` fence file is
    refused: save the fence as QGC WPL 110."""
    from mavguide.files.mission import parse_mission, parse_number, read_text_file, split_lines

    text = read_text_file(path, what="fence file")
    for line in split_lines(text.removeprefix("\ufeff")):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) == 2 and all(parse_number(p) is not None for p in parts):
            raise StoreFileError(
                f"{path}: a legacy 'lat lon' fence file; the SITL stores fences as mission items: "
                "save the fence from Mission Planner as QGC WPL 110 (rows 5001-5004)"
            )
        break
    mission = parse_mission(text, path)
    fence: list[StoredItem] = []
    rally: list[StoredItem] = []
    for row in mission.items:
        if row.command == CMD_RALLY_POINT:
            it = _row_item(row, len(rally))
            kind, dest = RALLY, rally
        else:
            it = _row_item(row, len(fence))
            kind, dest = FENCE, fence
        result = check_item(kind, it)
        if result != ML.MAV_MISSION_ACCEPTED:
            raise StoreFileError(
                f"{path}:{row.line}: {row.label} ({row.command}): {_result_name(result)}: "
                "a fence file holds only fence rows (5000-5004) and rally points (5100)"
            )
        dest.append(it)
    why = validate_fence(fence)
    if why is not None:
        raise StoreFileError(
            f"{path}: ArduPilot would refuse this fence ({why}; 'Fence validation failed'): every "
            "polygon row's param1 must be the number of its vertices"
        )
    return fence, rally


def _result_name(result: int) -> str:
    for k, v in vars(ML).items():
        if k.startswith("MAV_MISSION_") and v == result and "TYPE" not in k and "ENUM_END" not in k:
            return k
    return f"MAV_MISSION_RESULT {result}"
