"""A scripted vehicle that serves a mission and a fence with the MAVLink mission protocol (server side).

For tests/service/test_mission_protocol.py and tests/test_mission_cli.py: pymavlink over UDP on
127.0.0.1 (``udpin``, port 0: ``vehicle.port``), on its own thread, ArduPilot-like (item 0 of the
mission is home; a location's latitude/longitude go as degrees x 1e7 in MISSION_ITEM_INT, decided
by pymavlink's own ``has_location``; the fence has no home row). The rows it serves are read from a
Mission Planner file by :func:`read_rows`, a plain split of the text written here, independent of
the code under test. Faults the tests script: dropped requests and answers (deterministic patterns),
duplicated items, answers as MISSION_ITEM, a refusal (MISSION_ACK error), silence after some items,
slow answers, no heartbeat at all, no home yet. An ArduPilot vehicle answers MAV_CMD_REQUEST_MESSAGE
for HOME_POSITION with its item 0 (its home). ``autopilot`` and ``home`` script a PX4 vehicle: its
heartbeat's autopilot (12) and the HOME_POSITION it answers with (PX4's mission has no home item: the
rows are served as they are, item 0 the first waypoint).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

ml = mavutil.mavlink

Row = tuple[float, ...]   # the 12 numbers of a QGC WPL 110 row


def read_rows(path: Path) -> list[Row]:
    """The rows of a QGC WPL 110 file as numbers: header and blank / comment lines skipped."""
    rows: list[Row] = []
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    assert lines[0].strip() == "QGC WPL 110", path
    for ln in lines[1:]:
        s = ln.strip()
        if s and not s.startswith("#"):
            fields = s.split()
            assert len(fields) == 12, (path, ln)
            rows.append(tuple(float(f) for f in fields))
    return rows


def has_location(command: int) -> bool:
    cmd = ml.enums["MAV_CMD"].get(command)
    return bool(getattr(cmd, "has_location", False)) if cmd is not None else False


@dataclass
class MissionVehicle:
    """The vehicle; ``plans[mission_type]`` are the rows it holds (None: that type is UNSUPPORTED)."""

    plans: dict[int, list[Row] | None]
    sysid: int = 1
    heartbeat: bool = True
    answer: bool = True                          # False: heartbeats only, mission requests unanswered
    refuse: int | None = None                    # MAV_MISSION_RESULT sent to every request
    as_mission_item: bool = False                # answer with the deprecated MISSION_ITEM
    drop_request: Callable[[int], bool] = lambda n: False   # n-th request received (0-based) -> drop it
    drop_answer: Callable[[int], bool] = lambda n: False    # n-th item about to be sent -> drop it
    duplicate_items: bool = False                # every item sent twice
    silent_after: int | None = None              # stop answering item requests from this seq on
    item_delay_s: float = 0.0                    # a slow vehicle: each item this long after its request
    autopilot: int = ml.MAV_AUTOPILOT_ARDUPILOTMEGA   # HEARTBEAT.autopilot (12: PX4)
    home: tuple[int, int, int] | None = None     # HOME_POSITION (degE7, degE7, mm AMSL) when asked for it
    # ArduPilot's home is its mission's item 0: without ``home``, an ArduPilot vehicle answers with that
    # row's position (as a real one does once it has a home); False: it has no home yet
    home_from_item0: bool = True
    requests: list[tuple[str, int, int]] = field(default_factory=list)  # (type, mission_type, seq)
    acks: list[tuple[int, int]] = field(default_factory=list)           # (result, mission_type) received
    items_sent: int = 0

    def __post_init__(self) -> None:
        rows = self.plans.get(0)
        if (self.home is None and self.home_from_item0 and rows
                and self.autopilot == ml.MAV_AUTOPILOT_ARDUPILOTMEGA):
            r = rows[0]
            self.home = (round(r[8] * 1e7), round(r[9] * 1e7), round(r[10] * 1e3))
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=self.sysid,
                                               source_component=1, dialect="ardupilotmega")
        self.port: int = self.conn.port.getsockname()[1]
        self.served = threading.Condition()
        self._stop = threading.Event()
        self._n_requests = 0
        self._th = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> MissionVehicle:
        self._th.start()
        return self

    def __exit__(self, *a: object) -> None:
        self._stop.set()
        self._th.join(5)
        self.conn.close()

    def wait_for(self, pred: Callable[[], bool], timeout_s: float = 30.0) -> bool:
        """Wait (on the condition the vehicle notifies after each message) until ``pred()``."""
        with self.served:
            return self.served.wait_for(pred, timeout_s)

    # -- the server ---------------------------------------------------------------------------
    def _send(self, fn: str, *args: object) -> None:
        if self.conn.clients:
            try:
                getattr(self.conn.mav, fn)(*args)
            except OSError:
                pass

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat and now >= next_hb:
                next_hb = now + 0.5
                self._send("heartbeat_send", ml.MAV_TYPE_QUADROTOR, self.autopilot,
                           ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, ml.MAV_STATE_STANDBY)
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            self._handle(m)
            with self.served:
                self.served.notify_all()

    def _handle(self, m: object) -> None:
        t = m.get_type()  # type: ignore[attr-defined]
        if (t == "COMMAND_LONG" and self.home is not None
                and m.command == ml.MAV_CMD_REQUEST_MESSAGE  # type: ignore[attr-defined]
                and int(m.param1) == ml.MAVLINK_MSG_ID_HOME_POSITION):  # type: ignore[attr-defined]
            self._send("home_position_send", *self.home, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
            return
        if t == "MISSION_ACK":
            self.acks.append((int(m.type), int(m.mission_type)))  # type: ignore[attr-defined]
            return
        if t not in ("MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return
        mission_type = int(getattr(m, "mission_type", 0))
        seq = int(getattr(m, "seq", -1))
        self.requests.append((t, mission_type, seq))
        n = self._n_requests
        self._n_requests += 1
        if not self.answer or self.drop_request(n):
            return
        src, comp = m.get_srcSystem(), m.get_srcComponent()  # type: ignore[attr-defined]
        if self.refuse is not None:
            self._send("mission_ack_send", src, comp, self.refuse, mission_type)
            return
        rows = self.plans.get(mission_type)
        if rows is None:
            self._send("mission_ack_send", src, comp, ml.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if t == "MISSION_REQUEST_LIST":
            self._send("mission_count_send", src, comp, len(rows), mission_type)
            return
        if self.silent_after is not None and seq >= self.silent_after:
            return
        if not 0 <= seq < len(rows):
            self._send("mission_ack_send", src, comp, ml.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        if self.item_delay_s:
            time.sleep(self.item_delay_s)        # the vehicle's own slowness, not a synchronisation
        k = self.items_sent
        self.items_sent += 1
        if self.drop_answer(k):
            return
        for _ in range(2 if self.duplicate_items else 1):
            self._send_item(src, comp, seq, rows[seq], mission_type)

    def _send_item(self, src: int, comp: int, seq: int, row: Row, mission_type: int) -> None:
        _, current, frame, command, p1, p2, p3, p4, x, y, z, autocontinue = row
        cmd = int(command)
        if self.as_mission_item:
            self._send("mission_item_send", src, comp, seq, int(frame), cmd, int(current), int(autocontinue),
                       p1, p2, p3, p4, x, y, z, mission_type)
            return
        if has_location(cmd):
            xi, yi = round(x * 1e7), round(y * 1e7)
        else:
            xi, yi = int(x), int(y)
        self._send("mission_item_int_send", src, comp, seq, int(frame), cmd, int(current), int(autocontinue),
                   p1, p2, p3, p4, xi, yi, z, mission_type)
