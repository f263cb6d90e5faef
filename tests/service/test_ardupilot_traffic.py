"""What a real ArduCopter sends is normal traffic (as measured on the real ArduCopter SITL): HOME_POSITION
with a NaN quaternion is used, forwarded heartbeats of other ground stations and boot console text are
counted without a WARNING, and the tlog keeps every message that arrived, also those then dropped."""

from __future__ import annotations

from typing import Any

from pymavlink import mavutil

from mavguide.service.config import LinkConfig
from mavguide.service.link import Link, implausible_reason
from mavguide.service.vehicle import VehicleTracker

ml = mavutil.mavlink
NAN = float("nan")


def wire(build: Any, src: int = 1, comp: int = 1) -> Any:
    enc = ml.MAVLink(None, srcSystem=src, srcComponent=comp)
    return ml.MAVLink(None).decode(bytearray(build(enc).pack(enc)))


def home_nan_q(e: Any) -> Any:
    # as GCS_Common.cpp sends it: position and approach vector zero, q all NaN
    return e.home_position_encode(-353632610, 1491652300, 584000, 0.0, 0.0, 0.0,
                                  [NAN, NAN, NAN, NAN], 0.0, 0.0, 0.0)


def test_home_position_with_nan_quaternion_is_plausible_and_sets_home() -> None:
    msg = wire(home_nan_q)
    assert implausible_reason(msg) is None
    got: list[Any] = []
    link = Link(LinkConfig(), lambda m, t: got.append(m), out=lambda s: None)
    link._dispatch(msg, 0.0)
    assert [m.get_type() for m in got] == ["HOME_POSITION"]
    tr = VehicleTracker()
    tr.update(got[0], 0.0)
    assert tr.state.home is not None
    lat, lon, alt = tr.state.home
    assert abs(lat - -35.363261) < 1e-7 and abs(lon - 149.16523) < 1e-7 and abs(alt - 584.0) < 1e-6


def test_home_position_with_nan_position_is_still_dropped() -> None:
    msg = wire(lambda e: e.home_position_encode(0, 0, 0, NAN, 0.0, 0.0, [1, 0, 0, 0], 0.0, 0.0, 0.0))
    assert implausible_reason(msg) is not None


def test_console_text_and_forwarded_gcs_heartbeats_are_counted_quietly() -> None:
    lines: list[str] = []
    link = Link(LinkConfig(target_system=1), lambda m, t: None, out=lines.append)
    for ch in b"Init Gyro***\r\n":           # pymavlink hands junk before a frame over byte by byte
        link._dispatch(ml.MAVLink_bad_data(bytes([ch]), "Bad prefix"), 0.0)
    gcs_hb = wire(lambda e: e.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0), src=255)
    for _ in range(20):
        link._dispatch(gcs_hb, 0.0)
    link._report()
    assert lines == []                       # nothing a person must look at
    assert link.text_bytes == 14 and link.ignored == 20 and link.bad_frames == 0
    assert "14 bytes of console text" in link.status_line()
    # a real broken frame still warns
    link._dispatch(ml.MAVLink_bad_data(b"\xfd\x09\x00junk", "invalid MAVLink CRC"), 0.0)
    link._report()
    assert len(lines) == 1 and "1 malformed" in lines[0]


def test_tlog_records_what_the_link_then_drops() -> None:
    raw: list[tuple[bytes, bool]] = []
    got: list[Any] = []
    link = Link(LinkConfig(target_system=1), lambda m, t: got.append(m), lambda b, out: raw.append((b, out)),
                out=lambda s: None)
    other = wire(lambda e: e.heartbeat_encode(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0), src=255)
    nan_pos = wire(lambda e: e.local_position_ned_encode(5, NAN, 0.0, 0.0, 0.0, 0.0, 0.0))
    good = wire(lambda e: e.local_position_ned_encode(6, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0))
    for m in (other, nan_pos, good):
        link._dispatch(m, 0.0)
    assert [m.get_type() for m in got] == ["LOCAL_POSITION_NED"]
    assert len(raw) == 3 and not any(out for _, out in raw)
    parsed = [ml.MAVLink(None).decode(bytearray(b)) for b, _ in raw]
    assert [(m.get_type(), m.get_srcSystem()) for m in parsed] == [
        ("HEARTBEAT", 255), ("LOCAL_POSITION_NED", 1), ("LOCAL_POSITION_NED", 1)]
