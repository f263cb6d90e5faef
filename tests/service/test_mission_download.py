"""The mission download (mavguide.service.mission_protocol): the state machine alone on a fake clock
(lost messages both ways, duplicates, out of order, ACK errors, count 0, timeouts: no sleeps), then
both drivers against the scripted vehicle of tests/mission_vehicle.py over UDP on 127.0.0.1, serving
the rows of real Mission Planner files, also over a lossy link."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from mission_vehicle import MissionVehicle, Row, read_rows  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mavguide.files.vehicle_items import VehicleMission, mission_from_vehicle  # noqa: E402
from mavguide.service.config import LinkConfig  # noqa: E402
from mavguide.service.link import Link  # noqa: E402
from mavguide.service.mission_protocol import (  # noqa: E402
    DownloadTimeouts,
    MissionDownload,
    MissionDownloadError,
    RequestItem,
    RequestList,
    SendAck,
    download_mission,
    download_mission_blocking,
    download_plan,
)

ml = mavutil.mavlink
DATA = Path(__file__).resolve().parents[1] / "files" / "data"
MISSION_FILE = DATA / "ardupilot_autotest_DO_CHANGE_SPEED_mission.txt"
FENCE_FILE = DATA / "nxxvaa_fence_test_mission.waypoints"
FAST = DownloadTimeouts(list_s=0.3, item_s=0.1, retries=10)


# -- messages as the vehicle (system 1, component 1) sends them ------------------------------------
def _from(msg: Any, src: int = 1, comp: int = 1) -> Any:
    enc = ml.MAVLink(None, srcSystem=src, srcComponent=comp)
    return ml.MAVLink(None).decode(bytearray(msg.pack(enc)))


def count(n: int, mission_type: int = 0, target: int = 1, **kw: int) -> Any:
    return _from(ml.MAVLink_mission_count_message(target, 191, n, mission_type), **kw)


def item(seq: int, mission_type: int = 0, target: int = 1, **kw: int) -> Any:
    return _from(ml.MAVLink_mission_item_int_message(
        target, 191, seq, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, -353632620 + seq, 1491652370, 10.0 + seq,
        mission_type), **kw)


def ack(result: int, mission_type: int = 0) -> Any:
    return _from(ml.MAVLink_mission_ack_message(1, 191, result, mission_type))


def machine(mission_type: int = 0, **kw: Any) -> MissionDownload:
    return MissionDownload(mission_type, timeouts=DownloadTimeouts(**kw) if kw else None)


# -- the state machine ------------------------------------------------------------------------------
def test_a_clean_download_requests_each_item_once_and_acks() -> None:
    m = machine()
    assert m.start(0.0) == [RequestList(0)]
    assert m.receive(count(3), 0.1) == [RequestItem(0, 0)]
    assert m.receive(item(0), 0.2) == [RequestItem(1, 0)]
    assert m.receive(item(1), 0.3) == [RequestItem(2, 0)]
    assert m.receive(item(2), 0.4) == [SendAck(0, 0)]
    assert m.done and not m.failed and m.failure is None
    assert [it.seq for it in m.items] == [0, 1, 2]
    assert m.items[1].x == -353632619 and m.items[1].xy == "int" and m.items[1].z == 11.0
    assert m.resent == m.duplicates == m.out_of_order == 0


def test_count_zero_is_done_at_once_with_no_items() -> None:
    m = machine(1)
    m.start(0.0)
    assert m.receive(count(0, 1), 0.1) == [SendAck(0, 1)]
    assert m.done and m.items == ()


def test_lost_request_list_is_resent_after_the_spec_timeout() -> None:
    m = machine()
    m.start(0.0)
    assert m.next_deadline() == pytest.approx(1.5)          # the spec's default timeout
    assert m.tick(1.49) == []
    assert m.tick(1.5) == [RequestList(0)]
    assert m.receive(count(1), 1.6) == [RequestItem(0, 0)]
    assert m.next_deadline() == pytest.approx(1.85)         # the spec's item timeout, 250 ms


def test_lost_items_and_lost_requests_are_re_requested() -> None:
    m = machine()
    m.start(0.0)
    m.receive(count(2), 0.0)
    assert m.tick(0.25) == [RequestItem(0, 0)]               # request or its item lost
    assert m.tick(0.5) == [RequestItem(0, 0)]
    assert m.receive(item(0), 0.6) == [RequestItem(1, 0)]
    assert m.tick(0.85) == [RequestItem(1, 0)]
    assert m.receive(item(1), 0.9) == [SendAck(0, 0)]
    assert m.done and m.resent == 3


def test_duplicates_are_ignored_and_out_of_order_items_dropped_and_re_requested() -> None:
    m = machine()
    m.start(0.0)
    m.receive(count(3), 0.0)
    m.receive(item(0), 0.1)
    assert m.receive(item(0), 0.11) == []                    # duplicate
    assert m.receive(item(2), 0.12) == [RequestItem(1, 0)]   # out of order: re-request the expected one
    assert m.receive(item(1), 0.13) == [RequestItem(2, 0)]
    assert m.receive(item(2), 0.14) == [SendAck(0, 0)]
    assert m.duplicates == 1 and m.out_of_order == 1 and [it.seq for it in m.items] == [0, 1, 2]


def test_a_repeated_count_is_ignored_and_a_new_count_restarts_the_download() -> None:
    m = machine()
    m.start(0.0)
    m.receive(count(3), 0.0)
    m.receive(item(0), 0.1)
    assert m.receive(count(3), 0.2) == []                    # the answer to a re-sent request list
    assert m.receive(count(2), 0.3) == [RequestItem(0, 0)]   # the mission changed on the vehicle
    assert m.received == 0 and m.count == 2 and m.restarts == 1
    m.receive(item(0), 0.4)
    assert m.receive(item(1), 0.5) == [SendAck(0, 0)] and m.done


def test_a_mission_that_keeps_changing_fails_clearly() -> None:
    m = machine()
    m.start(0.0)
    m.receive(count(5), 0.0)
    for n in (4, 5, 4):
        assert m.receive(count(n), 0.1) == [RequestItem(0, 0)]
    assert m.receive(count(5), 0.2) == []
    assert m.failed and m.failure is not None and m.failure.kind == "changed"


@pytest.mark.parametrize("when", ["list", "items"])
def test_an_ack_error_from_the_vehicle_fails_with_its_name(when: str) -> None:
    m = machine()
    m.start(0.0)
    if when == "items":
        m.receive(count(4), 0.0)
        m.receive(item(0), 0.1)
    assert m.receive(ack(ml.MAV_MISSION_DENIED), 0.2) == []
    assert m.failed and m.failure is not None
    assert m.failure.kind == "refused" and m.failure.result == ml.MAV_MISSION_DENIED
    assert "MAV_MISSION_DENIED (14)" in m.failure.reason and "busy" in m.failure.reason
    assert m.failure.seq == (1 if when == "items" else None)
    assert m.tick(100.0) == [] and m.next_deadline() is None
    with pytest.raises(RuntimeError):
        _ = m.items


def test_the_vehicle_disappearing_mid_download_fails_after_the_retries_naming_the_item() -> None:
    m = machine(retries=5)
    m.start(0.0)
    m.receive(count(4), 0.0)
    m.receive(item(0), 0.1)
    m.receive(item(1), 0.2)
    t, sent = 0.2, 1
    while not m.finished:
        t = m.next_deadline() or t
        out = m.tick(t)
        sent += len(out)
        assert out in ([], [RequestItem(2, 0)])
    assert sent == 6                                          # 1 + 5 retries
    assert t == pytest.approx(0.2 + 6 * 0.25)
    assert m.failure is not None and m.failure.kind == "no_answer" and m.failure.seq == 2
    assert "item 2 of 4" in m.failure.reason and "6 times" in m.failure.reason


def test_no_answer_to_the_request_list_fails_after_the_retries() -> None:
    m = machine()
    m.start(0.0)
    sends = 1
    t = 0.0
    while not m.finished:
        t = m.next_deadline() or t
        sends += len(m.tick(t))
    assert sends == 11 and t == pytest.approx(11 * 1.5)
    assert m.failure is not None and m.failure.kind == "no_answer" and m.failure.seq is None
    assert "list request" in m.failure.reason


def test_the_total_bound_fails_a_slow_download() -> None:
    m = machine(total_s=2.0)
    m.start(0.0)
    m.receive(count(100), 0.0)
    t = 0.0
    n = 0
    while not m.finished:                                     # a slow vehicle: an item every 0.2 s
        t += 0.2
        m.tick(t)
        if not m.finished:
            m.receive(item(n), t)
            n += 1
    assert m.failure is not None and m.failure.kind == "timeout"
    assert "within 2 s" in m.failure.reason and f"item {m.received} of 100" in m.failure.reason


def test_messages_not_for_this_download_are_ignored() -> None:
    m = machine(mission_type=1)
    m.start(0.0)
    assert m.receive(count(3, mission_type=0), 0.1) == []          # another mission_type
    assert m.receive(count(3, mission_type=1, target=7), 0.1) == []  # to another ground station
    assert m.receive(count(3, mission_type=1, src=2), 0.1) == []     # another vehicle
    assert m.receive(count(3, mission_type=1, comp=100), 0.1) == []  # a camera, not the autopilot
    assert m.state == "listing"
    assert m.receive(count(1, mission_type=1), 0.2) == [RequestItem(0, 1)]
    assert m.receive(ack(ml.MAV_MISSION_DENIED, mission_type=0), 0.3) == []
    assert m.receive(item(0, mission_type=1), 0.4) == [SendAck(0, 1)]


def test_a_lost_final_ack_is_sent_again_when_the_last_item_repeats() -> None:
    m = machine()
    m.start(0.0)
    m.receive(count(2), 0.0)
    m.receive(item(0), 0.1)
    assert m.receive(item(1), 0.2) == [SendAck(0, 0)]
    assert m.receive(item(1), 0.5) == [SendAck(0, 0)]
    assert m.receive(item(0), 0.6) == []


def test_mission_item_answers_are_accepted_as_floats() -> None:
    m = machine()
    m.start(0.0)
    m.receive(count(1), 0.0)
    msg = _from(ml.MAVLink_mission_item_message(1, 191, 0, 0, 16, 1, 1, 0, 0, 0, 0, -35.36, 149.16, 584.0, 0))
    assert m.receive(msg, 0.1) == [SendAck(0, 0)]
    assert m.items[0].xy == "float" and m.items[0].x == pytest.approx(-35.36)


# -- the drivers against the scripted vehicle ----------------------------------------------------------
def _plans(fence: bool = True) -> dict[int, list[Row] | None]:
    fence_rows = [(float(i), *r[1:]) for i, r in enumerate(read_rows(FENCE_FILE)[1:])]   # no home row
    return {0: read_rows(MISSION_FILE), 1: fence_rows if fence else None}


def _blocking(vehicle: MissionVehicle, mission_type: int, **kw: Any) -> Any:
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle.port}", source_system=1,
                                      source_component=191, dialect="ardupilotmega")
    try:
        conn.mav.heartbeat_send(ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is not None
        return download_mission_blocking(conn, mission_type, target_system=1, **kw)
    finally:
        conn.close()


def _assert_rows(items: Any, rows: list[Row]) -> None:
    """The downloaded items are the source rows (lat/lon to the 1e-7 deg of the wire)."""
    assert len(items) == len(rows)
    for it, r in zip(items, rows, strict=True):
        ints = (r[0], r[1], r[2], r[3], r[11])
        assert (it.seq, it.current, it.frame, it.command, it.autocontinue) == tuple(int(v) for v in ints)
        assert [it.param1, it.param2, it.param3, it.param4, it.z] == pytest.approx(
            [r[4], r[5], r[6], r[7], r[10]], rel=1e-6, abs=1e-6)
        scale = 1e7 if it.xy_scale == 10**7 else 1.0
        assert it.x / scale == pytest.approx(r[8], abs=1e-7) and it.y / scale == pytest.approx(r[9], abs=1e-7)


def test_blocking_driver_downloads_a_real_mission_and_its_fence_with_progress() -> None:
    seen: list[tuple[int, int]] = []
    with MissionVehicle(_plans()) as vehicle:
        items = _blocking(vehicle, 0, timeouts=FAST, progress=lambda n, c: seen.append((n, c)))
        fence = _blocking(vehicle, 1, timeouts=FAST)
        assert vehicle.wait_for(lambda: len(vehicle.acks) == 2)
    rows = read_rows(MISSION_FILE)
    _assert_rows(items, rows)
    _assert_rows(fence, _plans()[1] or [])
    assert seen == [(n, len(rows)) for n in range(len(rows) + 1)]
    assert vehicle.acks == [(0, 0), (0, 1)]
    mission = mission_from_vehicle(items, "vehicle test (mission)")
    assert mission.home is not None and len(mission.items) == len(rows) - 1


def test_blocking_driver_completes_over_a_lossy_link_with_duplicates() -> None:
    plans = _plans()
    with MissionVehicle(plans, drop_request=lambda n: n % 3 == 1, drop_answer=lambda n: n % 4 == 2,
                        duplicate_items=True) as vehicle:
        items = _blocking(vehicle, 0, timeouts=FAST)
    _assert_rows(items, plans[0] or [])
    kinds = [r[0] for r in vehicle.requests]
    assert kinds.count("MISSION_REQUEST_INT") > len(items)      # some were re-sent


def test_blocking_driver_accepts_mission_item_answers() -> None:
    with MissionVehicle(_plans(), as_mission_item=True) as vehicle:
        items = _blocking(vehicle, 0, timeouts=FAST)
    assert all(it.xy == "float" for it in items)
    assert items[0].x == pytest.approx(read_rows(MISSION_FILE)[0][8], abs=1e-5)   # float32 on the wire


def test_blocking_driver_reports_a_refusal_and_a_vanished_vehicle() -> None:
    with MissionVehicle(_plans(), refuse=ml.MAV_MISSION_DENIED) as vehicle, \
            pytest.raises(MissionDownloadError) as refused:
        _blocking(vehicle, 0, timeouts=FAST)
    assert refused.value.failure.kind == "refused" and "MAV_MISSION_DENIED" in str(refused.value)
    with MissionVehicle(_plans(), silent_after=3) as vehicle, pytest.raises(MissionDownloadError) as gone:
        _blocking(vehicle, 0, timeouts=DownloadTimeouts(list_s=0.3, item_s=0.05, retries=3))
    assert gone.value.failure.kind == "no_answer" and gone.value.failure.seq == 3
    assert "item 3 of" in str(gone.value)


def _link(vehicle: MissionVehicle) -> Link:
    return Link(LinkConfig(connection=f"udpout:127.0.0.1:{vehicle.port}"), lambda m, t: None,
                out=lambda s: None, angle_boost="off")


async def _link_download(vehicle: MissionVehicle, **kw: Any) -> VehicleMission:
    link = _link(vehicle)
    link.open()
    try:
        hb = await link.wait_message("HEARTBEAT", 30.0)
        assert hb is not None
        return await download_plan(link, **kw)
    finally:
        link.close()


def test_async_driver_over_the_service_link_downloads_mission_and_fence() -> None:
    seen: list[tuple[str, int, int]] = []
    plans = _plans()
    with MissionVehicle(plans) as vehicle:
        plan = asyncio.run(_link_download(vehicle, timeouts=FAST,
                                          progress=lambda k, n, c: seen.append((k, n, c))))
    _assert_rows(plan.items, plans[0] or [])
    _assert_rows(plan.fence_items, plans[1] or [])
    assert seen[-1] == ("fence", 4, 4) and ("mission", len(plan.items), len(plan.items)) in seen


def test_async_driver_over_a_lossy_link_gives_the_same_plan() -> None:
    plans = _plans()
    with MissionVehicle(plans) as vehicle:
        clean = asyncio.run(_link_download(vehicle, timeouts=FAST))
    with MissionVehicle(plans, drop_request=lambda n: n % 2 == 1, drop_answer=lambda n: n % 3 == 0,
                        duplicate_items=True) as vehicle:
        lossy = asyncio.run(_link_download(vehicle, timeouts=FAST))
    assert lossy == clean and lossy.same_plan(clean)


def test_async_driver_without_fence_support_gives_an_empty_fence_and_fails_on_silence() -> None:
    with MissionVehicle(_plans(fence=False)) as vehicle:
        plan = asyncio.run(_link_download(vehicle, timeouts=FAST))
    assert plan.fence_items == () and len(plan.items) == len(read_rows(MISSION_FILE))
    with MissionVehicle(_plans(), answer=False) as vehicle, pytest.raises(MissionDownloadError) as e:
        asyncio.run(_link_download(vehicle, timeouts=DownloadTimeouts(list_s=0.1, retries=2)))
    assert e.value.failure.kind == "no_answer" and "3 times" in str(e.value)
    assert [r[0] for r in vehicle.requests] == ["MISSION_REQUEST_LIST"] * 3


async def _download_one(vehicle: MissionVehicle) -> Any:
    link = _link(vehicle)
    link.open()
    try:
        assert await link.wait_message("HEARTBEAT", 30.0) is not None
        return await download_mission(link, 0, timeouts=FAST)
    finally:
        link.close()


def test_async_driver_download_mission_returns_the_items() -> None:
    with MissionVehicle(_plans()) as vehicle:
        items = asyncio.run(_download_one(vehicle))
    _assert_rows(items, read_rows(MISSION_FILE))


# -- fuzz: whatever the vehicle sends, the download ends cleanly --------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_F32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
_I32 = st.integers(-(2**31), 2**31 - 1)
_vehicle_message = st.one_of(
    st.builds(lambda n, t: _from(ml.MAVLink_mission_count_message(1, 191, n, t)),
              st.integers(0, 65535), st.integers(0, 2)),
    st.builds(lambda seq, frame, cmd, cur, ac, p, x, y, z, t: _from(ml.MAVLink_mission_item_int_message(
        1, 191, seq, frame, cmd, cur, ac, *p, x, y, z, t)),
        st.integers(0, 65535), st.integers(0, 255), st.integers(0, 65535), st.integers(0, 255),
        st.integers(0, 255), st.tuples(_F32, _F32, _F32, _F32), _I32, _I32, _F32, st.integers(0, 2)),
    st.builds(lambda r, t: _from(ml.MAVLink_mission_ack_message(1, 191, r, t)),
              st.integers(0, 255), st.integers(0, 2)),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(_vehicle_message, st.floats(0.0, 2.0)), max_size=40))
def test_any_sequence_of_vehicle_messages_ends_done_or_failed_never_raises(
        script: list[tuple[Any, float]]) -> None:
    """Random MISSION_COUNT / MISSION_ITEM_INT / MISSION_ACK (any field value, NaN and infinities
    included, any mission_type) at random times: the machine only ever asks to send the protocol's
    messages, and after its timeouts it has either finished with as many items as the count it took or
    failed with a reason; the items it gives convert to a Mission or a clear MissionError."""
    from mavguide.files.mission import MissionError

    m = MissionDownload(0, timeouts=FAST)
    now = 0.0
    outs = list(m.start(now))
    for msg, dt in script:
        now += dt
        outs += m.receive(msg, now) + m.tick(now)
        if m.finished:
            break
    for _ in range(200):            # the vehicle falls silent: the timeouts end it
        if m.finished:
            break
        deadline = m.next_deadline()
        now = max(now, deadline if deadline is not None else now) + 0.01
        outs += m.tick(now)
    assert m.finished and m.done != m.failed
    assert all(isinstance(o, RequestList | RequestItem | SendAck) for o in outs)
    if m.failed:
        assert m.failure is not None and m.failure.reason
    else:
        assert len(m.items) == m.count
        try:
            mission_from_vehicle(m.items, "vehicle fuzz (mission)")
        except MissionError as e:
            assert str(e).startswith("vehicle fuzz (mission)")
