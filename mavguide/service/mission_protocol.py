"""Download a mission or a fence from the vehicle: the client side of the MAVLink mission protocol.

MISSION_REQUEST_LIST(mission_type) -> MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT
(or the deprecated MISSION_ITEM) for seq = 0 .. count-1, one at a time -> MISSION_ACK(ACCEPTED).

:class:`MissionDownload` is the protocol alone (sans-I/O): feed it the vehicle's messages and the
time, it returns what to send (:class:`RequestList`, :class:`RequestItem`, :class:`SendAck`) and
says when it is done (:attr:`~MissionDownload.items`) or failed (:attr:`~MissionDownload.failure`,
a clear reason). Two thin drivers run it: :func:`download_mission` (async, over the service's
:class:`mavguide.service.link.Link`) and :func:`download_mission_blocking` (a pymavlink
``mavlink_connection``, for the command line); :func:`download_plan` fetches the mission and the
fence into one :class:`~mavguide.files.vehicle_items.VehicleMission` (what the service compares to
tell whether the plan changed before the hand-over).

Timeouts and retries (:class:`DownloadTimeouts`), from the MAVLink mission protocol
(mavlink.io/en/services/mission.html, "Timeouts and Retries": default timeout 1500 ms, mission
items 250 ms, at most 5 retries; QGroundControl's PlanManager uses the same 1500 ms and 5):

* MISSION_REQUEST_LIST is re-sent after 1.5 s without MISSION_COUNT, MISSION_REQUEST_INT after
  0.25 s without its item;
* 10 retries (11 sends) of one request without its answer and the vehicle is gone: failure. The
  spec's 5 is its recommended *maximum*; 10 is what the service's start-up reads use, so that the
  lossy link of docs/failsafes.md (20 % loss each way: a round trip fails with p = 0.36) loses a
  40-item download about once in 1800 (0.36**11 per item) instead of once in 12 (0.36**6);
* an optional bound on the whole transfer (``total_s``, the command line's ``--timeout``).

For comparison, the vehicle side: ArduPilot (libraries/GCS_MAVLink/MissionItemProtocol.cpp) answers
each request at once and keeps no download state; while a ground station *uploads* it answers
MISSION_REQUEST_LIST and MISSION_REQUEST_INT with MISSION_ACK(MAV_MISSION_DENIED) (until the upload
ends, or 8 s without an item). MAVProxy (MAVProxy/modules/lib/mission_item_protocol.py) re-requests
missing items after 2 s and never gives up.

Handled: loss of any message either way (re-sent requests); duplicated items (ignored) and items out
of order (dropped and the expected one re-requested, as the spec says; counted as a try); a
MISSION_COUNT answering a repeated request list (ignored) or with another count (the mission
changed on the vehicle: the download starts again, at most 3 times); a MISSION_ACK error from the
vehicle at any point (failure, e.g. MAV_MISSION_DENIED while another station uploads); count 0
(done at once, no items); a duplicate of the last item after the end (our ACK was lost: it is sent
again). Only messages from the vehicle (system and component), addressed to us (or broadcast) and of
this mission_type are looked at.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from mavguide.files.vehicle_items import (
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    MISSION_TYPE_NAMES,
    VehicleItem,
    VehicleMission,
)

if TYPE_CHECKING:
    from mavguide.service.link import Link

LIST_TIMEOUT_S = 1.5     # MAVLink mission protocol: "Timeout (default): 1500 ms"
ITEM_TIMEOUT_S = 0.25    # "Timeout (mission items): 250 ms"
RETRIES = 10             # the spec recommends at most 5; see the module docstring
MAX_RESTARTS = 3         # the vehicle's count changed mid-download this often: give up

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_DENIED = 14
MISSION_RESULT_NAMES = {
    0: "MAV_MISSION_ACCEPTED", 1: "MAV_MISSION_ERROR", 2: "MAV_MISSION_UNSUPPORTED_FRAME",
    3: "MAV_MISSION_UNSUPPORTED", 4: "MAV_MISSION_NO_SPACE", 5: "MAV_MISSION_INVALID",
    6: "MAV_MISSION_INVALID_PARAM1", 7: "MAV_MISSION_INVALID_PARAM2", 8: "MAV_MISSION_INVALID_PARAM3",
    9: "MAV_MISSION_INVALID_PARAM4", 10: "MAV_MISSION_INVALID_PARAM5_X", 11: "MAV_MISSION_INVALID_PARAM6_Y",
    12: "MAV_MISSION_INVALID_PARAM7", 13: "MAV_MISSION_INVALID_SEQUENCE", 14: "MAV_MISSION_DENIED",
    15: "MAV_MISSION_OPERATION_CANCELLED",
}
_HINTS = {
    MAV_MISSION_DENIED: " (busy: is a ground station uploading a plan? try again when it is done)",
    MAV_MISSION_UNSUPPORTED: " (the vehicle does not keep this kind of plan, or needs MAVLink 2 for it)",
}
MESSAGE_TYPES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK")

Progress = Callable[[int, int], None]   # (items received, count)
State = Literal["new", "listing", "items", "done", "failed"]
FailureKind = Literal["no_answer", "refused", "timeout", "changed"]


def result_name(code: int) -> str:
    """``MAV_MISSION_DENIED (14)``."""
    return f"{MISSION_RESULT_NAMES.get(code, 'MAV_MISSION_RESULT')} ({code})"


@dataclass(frozen=True, slots=True)
class DownloadTimeouts:
    """How long to wait for an answer before re-sending, how often, and for the whole transfer."""

    list_s: float = LIST_TIMEOUT_S
    item_s: float = ITEM_TIMEOUT_S
    retries: int = RETRIES
    total_s: float | None = None


# -- what the machine asks the driver to send --------------------------------------------------
@dataclass(frozen=True, slots=True)
class RequestList:
    """MISSION_REQUEST_LIST."""

    mission_type: int


@dataclass(frozen=True, slots=True)
class RequestItem:
    """MISSION_REQUEST_INT for item ``seq``."""

    seq: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class SendAck:
    """MISSION_ACK with ``result`` (MAV_MISSION_RESULT)."""

    result: int
    mission_type: int


Outgoing = RequestList | RequestItem | SendAck


@dataclass(frozen=True, slots=True)
class DownloadFailure:
    """Why a download failed: ``reason`` is one sentence for people; ``seq`` the item waited for (None
    before the count), ``result`` the vehicle's MAV_MISSION_RESULT when it refused."""

    kind: FailureKind
    reason: str
    seq: int | None = None
    result: int | None = None


class MissionDownloadError(Exception):
    """A download that failed; ``str()`` is the reason, ``failure`` the details."""

    def __init__(self, failure: DownloadFailure) -> None:
        super().__init__(failure.reason)
        self.failure = failure


class MissionDownload:
    """The download of one mission_type as a state machine without I/O (see the module docstring).

    ``start(now)`` once, then ``receive(msg, now)`` for each message and ``tick(now)`` whenever
    ``deadline`` has passed; each returns the messages to send, in order. ``msg`` is a pymavlink
    message (or anything with ``get_type()``, ``get_srcSystem()``, ``get_srcComponent()`` and the
    fields). ``now`` is any monotonic clock in seconds.
    """

    def __init__(self, mission_type: int = MISSION_TYPE_MISSION, *, own_system: int = 1,
                 own_component: int = 191, vehicle_system: int = 1, vehicle_component: int = 1,
                 timeouts: DownloadTimeouts | None = None) -> None:
        self.mission_type = mission_type
        self.own = (own_system, own_component)
        self.vehicle = (vehicle_system, vehicle_component)
        self.timeouts = timeouts or DownloadTimeouts()
        self.state: State = "new"
        self.count: int | None = None
        self._items: list[VehicleItem] = []
        self.failure: DownloadFailure | None = None
        self.deadline: float | None = None     # call tick() at this time
        self._end: float | None = None         # the whole transfer's bound
        self._sends = 0                        # of the request waiting for its answer
        self.restarts = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.resent = 0

    # -- state ----------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        return MISSION_TYPE_NAMES.get(self.mission_type, f"mission_type {self.mission_type}")

    @property
    def done(self) -> bool:
        return self.state == "done"

    @property
    def failed(self) -> bool:
        return self.state == "failed"

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed")

    @property
    def received(self) -> int:
        return len(self._items)

    @property
    def items(self) -> tuple[VehicleItem, ...]:
        """The items, in order (only when done)."""
        if not self.done:
            raise RuntimeError(f"the {self.kind} download is {self.state}, not done")
        return tuple(self._items)

    def next_deadline(self) -> float | None:
        """The earlier of the request's deadline and the transfer's bound."""
        ds = [d for d in (self.deadline, self._end) if d is not None]
        return min(ds) if ds and not self.finished else None

    # -- inputs ---------------------------------------------------------------------------
    def start(self, now: float) -> list[Outgoing]:
        if self.state != "new":
            raise RuntimeError("start() once")
        self.state = "listing"
        if self.timeouts.total_s is not None:
            self._end = now + self.timeouts.total_s
        return self._send_request(now, first=True)

    def tick(self, now: float) -> list[Outgoing]:
        if self.finished or self.state == "new":
            return []
        if self._end is not None and now >= self._end:
            where = "before the count" if self.count is None else f"at item {self.received} of {self.count}"
            return self._fail(now, "timeout", f"the {self.kind} download did not finish within "
                                              f"{self.timeouts.total_s:g} s ({where})")
        if self.deadline is not None and now >= self.deadline:
            return self._retry(now)
        return []

    def receive(self, msg: Any, now: float) -> list[Outgoing]:
        if self.state == "new" or self.state == "failed" or not self._for_us(msg):
            return []
        mtype = msg.get_type()
        if mtype == "MISSION_ACK":
            result = int(msg.type)
            if result == MAV_MISSION_ACCEPTED or self.done:
                return []
            return self._fail(now, "refused", f"the vehicle refused the {self.kind} download: "
                                              f"{result_name(result)}{_HINTS.get(result, '')}", result=result)
        if mtype == "MISSION_COUNT":
            return self._on_count(int(msg.count), now)
        if mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, now)
        return []

    # -- internals ------------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        try:
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self.vehicle:
                return False
            if msg.get_type() not in MESSAGE_TYPES:
                return False
        except AttributeError:
            return False
        ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
        if ts not in (0, self.own[0]) or tc not in (0, self.own[1]):
            return False     # another ground station's transfer, forwarded to us
        return int(getattr(msg, "mission_type", 0)) == self.mission_type

    def _on_count(self, count: int, now: float) -> list[Outgoing]:
        if self.state == "listing":
            self.count = count
            if count == 0:
                return self._finish()
            self.state = "items"
            return self._send_request(now, first=True)
        if self.state == "items" and count != self.count:
            self.restarts += 1
            if self.restarts > MAX_RESTARTS:
                return self._fail(now, "changed", f"the vehicle's {self.kind} kept changing during the "
                                                  f"download ({self.restarts} different counts)")
            self.count = count
            self._items.clear()
            if count == 0:
                return self._finish()
            return self._send_request(now, first=True)
        return []            # the answer to a repeated request list

    def _on_item(self, msg: Any, now: float) -> list[Outgoing]:
        seq = int(msg.seq)
        if self.done:
            # our final ACK may have been lost and the vehicle sends the last item again
            return [SendAck(MAV_MISSION_ACCEPTED, self.mission_type)] if seq == (self.count or 0) - 1 else []
        if self.state != "items" or self.count is None:
            return []
        if seq < self.received:
            self.duplicates += 1
            return []
        if seq != self.received or seq >= self.count:
            self.out_of_order += 1
            return self._retry(now)
        self._items.append(_item(msg, self.mission_type))
        if self.received == self.count:
            return self._finish()
        return self._send_request(now, first=True)

    def _request(self) -> Outgoing:
        if self.state == "listing":
            return RequestList(self.mission_type)
        return RequestItem(self.received, self.mission_type)

    def _send_request(self, now: float, *, first: bool) -> list[Outgoing]:
        if first:
            self._sends = 0
        self._sends += 1
        t = self.timeouts.list_s if self.state == "listing" else self.timeouts.item_s
        self.deadline = now + t
        return [self._request()]

    def _retry(self, now: float) -> list[Outgoing]:
        if self._sends > self.timeouts.retries:
            t = self.timeouts.list_s if self.state == "listing" else self.timeouts.item_s
            if self.state == "listing":
                why = (f"the vehicle did not answer the {self.kind} list request (MISSION_REQUEST_LIST sent "
                       f"{self._sends} times, {t:g} s apart)")
            else:
                why = (f"the vehicle stopped answering at {self.kind} item {self.received} of {self.count} "
                       f"(MISSION_REQUEST_INT sent {self._sends} times, {t:g} s apart)")
            return self._fail(now, "no_answer", why)
        self.resent += 1
        return self._send_request(now, first=False)

    def _finish(self) -> list[Outgoing]:
        self.state = "done"
        self.deadline = None
        return [SendAck(MAV_MISSION_ACCEPTED, self.mission_type)]

    def _fail(self, now: float, kind: FailureKind, reason: str, result: int | None = None) -> list[Outgoing]:
        seq = None if self.count is None else self.received
        self.failure = DownloadFailure(kind, reason, seq, result)
        self.state = "failed"
        self.deadline = None
        return []


def _item(msg: Any, mission_type: int) -> VehicleItem:
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    return VehicleItem(
        seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), current=int(msg.current),
        autocontinue=int(msg.autocontinue), param1=float(msg.param1), param2=float(msg.param2),
        param3=float(msg.param3), param4=float(msg.param4),
        x=int(msg.x) if is_int else float(msg.x), y=int(msg.y) if is_int else float(msg.y),
        z=float(msg.z), mission_type=mission_type, xy="int" if is_int else "float",
    )


def send_outgoing(mav: Any, out: Outgoing, target_system: int, target_component: int) -> None:
    """Send one request of the machine with a pymavlink ``MAVLink`` object (``conn.mav``)."""
    if isinstance(out, RequestList):
        mav.mission_request_list_send(target_system, target_component, out.mission_type)
    elif isinstance(out, RequestItem):
        mav.mission_request_int_send(target_system, target_component, out.seq, out.mission_type)
    else:
        mav.mission_ack_send(target_system, target_component, out.result, out.mission_type)


def _report(machine: MissionDownload, progress: Progress | None, last: tuple[int, int] | None
            ) -> tuple[int, int] | None:
    if progress is None or machine.count is None:
        return last
    now = (machine.received, machine.count)
    if now != last:
        progress(*now)
    return now


# -- the drivers -----------------------------------------------------------------------------------
async def download_mission(link: Link, mission_type: int = MISSION_TYPE_MISSION, *,
                           timeouts: DownloadTimeouts | None = None,
                           progress: Progress | None = None) -> tuple[VehicleItem, ...]:
    """Download one mission_type over the service's link; raise :class:`MissionDownloadError`.

    The vehicle is ``link.cfg.target_system`` / ``target_component``, we are ``system_id`` /
    ``component_id``. Messages are taken with :meth:`Link.wait_message`'s predicate, which sees every
    message of its type as the link dispatches it (so none is missed between two waits): one
    predicate per type records the message and never accepts.
    """
    cfg = link.cfg
    machine = MissionDownload(mission_type, own_system=cfg.system_id, own_component=cfg.component_id,
                              vehicle_system=cfg.target_system, vehicle_component=cfg.target_component,
                              timeouts=timeouts)
    loop = asyncio.get_running_loop()
    inbox: asyncio.Queue[Any] = asyncio.Queue()

    def record(msg: Any) -> bool:
        inbox.put_nowait(msg)
        return False

    listeners = [asyncio.ensure_future(link.wait_message(t, 1e9, record)) for t in MESSAGE_TYPES]
    await asyncio.sleep(0)     # registered before the first request goes out

    def send(outs: list[Outgoing]) -> None:
        for out in outs:
            if link.conn is None:
                return
            try:
                send_outgoing(link.conn.mav, out, cfg.target_system, cfg.target_component)
            except OSError:
                pass     # a lost request: the machine re-sends it

    last: tuple[int, int] | None = None
    try:
        send(machine.start(loop.time()))
        while not machine.finished:
            deadline = machine.next_deadline()
            wait = None if deadline is None else max(0.0, deadline - loop.time())
            try:
                msg = await asyncio.wait_for(inbox.get(), wait)
            except TimeoutError:
                send(machine.tick(loop.time()))
                continue
            send(machine.receive(msg, loop.time()))
            send(machine.tick(loop.time()))
            last = _report(machine, progress, last)
    finally:
        for task in listeners:
            task.cancel()
        await asyncio.gather(*listeners, return_exceptions=True)
    if machine.failure is not None:
        raise MissionDownloadError(machine.failure)
    return machine.items


def download_mission_blocking(conn: Any, mission_type: int = MISSION_TYPE_MISSION, *, target_system: int,
                              target_component: int = 1, timeouts: DownloadTimeouts | None = None,
                              progress: Progress | None = None,
                              clock: Callable[[], float] = time.monotonic) -> tuple[VehicleItem, ...]:
    """Download one mission_type over a pymavlink connection; raise :class:`MissionDownloadError`.

    We are the connection's ``source_system`` / ``source_component``; the vehicle is
    ``target_system`` / ``target_component``.
    """
    machine = MissionDownload(mission_type, own_system=conn.source_system,
                              own_component=conn.source_component, vehicle_system=target_system,
                              vehicle_component=target_component, timeouts=timeouts)

    def send(outs: list[Outgoing]) -> None:
        for out in outs:
            try:
                send_outgoing(conn.mav, out, target_system, target_component)
            except OSError:
                pass

    last: tuple[int, int] | None = None
    send(machine.start(clock()))
    while not machine.finished:
        deadline = machine.next_deadline()
        wait = 1.0 if deadline is None else max(0.0, deadline - clock())
        msg = conn.recv_match(type=list(MESSAGE_TYPES), blocking=True, timeout=wait)
        if msg is not None:
            send(machine.receive(msg, clock()))
        send(machine.tick(clock()))
        last = _report(machine, progress, last)
    if machine.failure is not None:
        raise MissionDownloadError(machine.failure)
    return machine.items


def _no_fence(e: MissionDownloadError) -> bool:
    """A vehicle without fence storage (older ArduPilot, other autopilots) says UNSUPPORTED."""
    return e.failure.kind == "refused" and e.failure.result == MAV_MISSION_UNSUPPORTED


async def download_plan(link: Link, *, fence: bool = True, timeouts: DownloadTimeouts | None = None,
                        progress: Callable[[str, int, int], None] | None = None) -> VehicleMission:
    """The mission and (with ``fence``) the fence; a vehicle without fence support has an empty fence.
    ``progress(kind, received, count)``; raise :class:`MissionDownloadError`."""
    def report(kind: str) -> Progress | None:
        return None if progress is None else (lambda n, c: progress(kind, n, c))

    items = await download_mission(link, MISSION_TYPE_MISSION, timeouts=timeouts, progress=report("mission"))
    fence_items: tuple[VehicleItem, ...] = ()
    if fence:
        try:
            fence_items = await download_mission(link, MISSION_TYPE_FENCE, timeouts=timeouts,
                                                 progress=report("fence"))
        except MissionDownloadError as e:
            if not _no_fence(e):
                raise
    return VehicleMission(items, fence_items)

