"""What our SITL sends is what real ArduCopter SITL sends (issue 9, section 2), over UDP.

Expected figures are measurements of the real ArduCopter SITL (docs/ardupilot-sitl.md): EKF origin
~18.5 s after boot, pre-arm checks pass ~22 s, first LOCAL_POSITION_NED ~40 s ("EKF3 IMU0 is using
GPS"); nothing but HEARTBEAT (and STATUSTEXT) until streams are asked for; SET_MESSAGE_INTERVAL gives
exactly the rate asked; HOME_POSITION with a NaN quaternion; other ground stations' heartbeats
forwarded; the EKF origin 0.67 m east, 0.12 m south, 9 cm above home in the real runs. Times are
the vehicle's (time_boot_ms), never the wall clock's.
"""

from __future__ import annotations

import math
import time
from typing import Any

import pytest
from pymavlink import mavutil
from test_protocol import GUIDED_NOGPS, arm, attitude, command, recv, set_mode

ML = mavutil.mavlink
pytestmark = pytest.mark.e2e

# 1 deg of latitude at -35.36 deg is 110.947 km (WGS84 meridian radius of curvature), 1 deg of
# longitude 111.320 km x cos(lat) (prime vertical): enough for metres around home
M_PER_DEG_LAT = 110_947.0
M_PER_DEG_LON = 111_320.0 * math.cos(math.radians(-35.363261))


def interval(c: Any, msg_id: int, hz: float) -> None:
    assert command(c, ML.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == ML.MAV_RESULT_ACCEPTED


def vehicle_messages(c: Any, n_heartbeats: int, timeout: float = 30.0) -> list[Any]:
    """Everything from the vehicle (system 1) until it has sent ``n_heartbeats`` HEARTBEATs (1 Hz:
    that many simulated seconds)."""
    out: list[Any] = []
    beats = 0
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != 1:
            continue
        out.append(m)
        if m.get_type() == "HEARTBEAT":
            beats += 1
            if beats >= n_heartbeats:
                return out
    pytest.fail(f"fewer than {n_heartbeats} HEARTBEATs within {timeout} s")


def test_boot_timeline_origin_pre_arm_and_position_as_on_real_sitl(sitl_factory, mav_client):
    s = sitl_factory("--speedup", "10")
    c = mav_client(s.port)
    interval(c, ML.MAVLINK_MSG_ID_SYSTEM_TIME, 10)  # our clock: time_boot_ms at 10 Hz
    interval(c, ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    t_ms = 0
    origin_ms = lpn_ms = arm_ok_ms = None
    refused: list[int] = []
    texts: list[tuple[int, str]] = []
    next_try = 0
    deadline = time.monotonic() + 120.0
    while lpn_ms is None and time.monotonic() < deadline:
        if arm_ok_ms is None and t_ms >= next_try:
            c.mav.command_long_send(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            next_try = t_ms + 500
        m = c.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != 1:
            continue
        kind = m.get_type()
        if kind == "SYSTEM_TIME":
            t_ms = m.time_boot_ms
        elif kind == "GPS_GLOBAL_ORIGIN" and origin_ms is None:
            origin_ms = t_ms
        elif kind == "STATUSTEXT":
            texts.append((t_ms, m.text))
        elif kind == "COMMAND_ACK" and m.command == ML.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.result == ML.MAV_RESULT_ACCEPTED:
                arm_ok_ms = t_ms
            else:
                refused.append(t_ms)
        elif kind == "LOCAL_POSITION_NED":
            lpn_ms = m.time_boot_ms
    assert lpn_ms is not None, texts
    assert origin_ms is not None and 17_500 <= origin_ms <= 19_500
    assert arm_ok_ms is not None and 21_500 <= arm_ok_ms <= 23_000
    assert refused and min(refused) < 5_000 and max(refused) < arm_ok_ms
    assert any(t.startswith("PreArm: ") for _, t in texts)
    assert 39_000 <= lpn_ms <= 41_000
    using = [t for t, x in texts if x == "EKF3 IMU0 is using GPS"]
    assert using and abs(using[0] - lpn_ms) <= 300


def test_nothing_but_heartbeat_until_asked_then_what_was_asked(sitl_factory, mav_client):
    s = sitl_factory("--speedup", "4", "--quick-boot")
    c = mav_client(s.port)
    seen = [m.get_type() for m in vehicle_messages(c, 4)]
    # no stream before it is asked for; GPS_GLOBAL_ORIGIN and HOME_POSITION are announced once when
    # set (as ArduPilot does), which a client sees when it was there first (on a busy machine it is)
    once = {"GPS_GLOBAL_ORIGIN", "HOME_POSITION"}
    assert set(seen) <= {"HEARTBEAT", "STATUSTEXT"} | once, set(seen)
    assert all(seen.count(k) <= 1 for k in once), seen
    # EXTENDED_SYS_STATE (245) by SET_MESSAGE_INTERVAL: the service detects the take-off with it
    interval(c, ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2)
    assert recv(c, "EXTENDED_SYS_STATE").landed_state == ML.MAV_LANDED_STATE_ON_GROUND
    # LOCAL_POSITION_NED at exactly the rate asked (real SITL: 10.0 Hz, steps 98-102 ms)
    interval(c, ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    first = recv(c, "LOCAL_POSITION_NED", 10)
    stamps = [first.time_boot_ms]
    while len(stamps) < 21:
        stamps.append(recv(c, "LOCAL_POSITION_NED").time_boot_ms)
    # the steady stream (real SITL: steps of 98-102 ms); the first step after the request may be
    # shorter (seen once under load: 90 ms, the stream's phase set by the request's arrival)
    steps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)][1:]
    assert all(98 <= d <= 102 for d in steps), steps
    # REQUEST_DATA_STREAM, as Mission Planner asks
    c.mav.request_data_stream_send(1, 1, ML.MAV_DATA_STREAM_EXTRA1, 4, 1)
    recv(c, "ATTITUDE")
    # REQUEST_MESSAGE: one HOME_POSITION, with ArduPilot's NaN quaternion, at the start location
    assert command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_HOME_POSITION) == ML.MAV_RESULT_ACCEPTED
    home = recv(c, "HOME_POSITION")
    assert all(math.isnan(q) for q in home.q)
    assert home.latitude == pytest.approx(-35.363261e7, abs=1)
    assert home.longitude == pytest.approx(149.165230e7, abs=1)
    # still not streamed: what nobody asked for
    later = {m.get_type() for m in vehicle_messages(c, 2)}
    assert not later & {"SYS_STATUS", "GLOBAL_POSITION_INT", "VFR_HUD", "HOME_POSITION"}, later


def test_other_ground_stations_heartbeats_are_forwarded(sitl_factory, mav_client):
    s = sitl_factory("--speedup", "4")
    c = mav_client(s.port)
    own = other = 0
    deadline = time.monotonic() + 30.0
    while own < 6 and time.monotonic() < deadline:
        m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_srcSystem() == 1:
            own += 1
        elif (m.get_srcSystem(), m.get_srcComponent()) == (255, 190):
            assert m.type == ML.MAV_TYPE_GCS and m.autopilot == ML.MAV_AUTOPILOT_INVALID
            other += 1
    assert own == 6 and 4 <= other <= 7  # ~1 Hz, as the vehicle's own


def test_no_gcs_heartbeats_option(sitl_factory, mav_client):
    s = sitl_factory("--speedup", "4", "--no-gcs-heartbeats")
    c = mav_client(s.port)
    beats = [m for m in vehicle_messages(c, 1) if m.get_type() == "HEARTBEAT"]
    assert beats
    seen = []
    for _ in range(4):
        m = recv(c, "HEARTBEAT")
        seen.append(m.get_srcSystem())
    assert set(seen) == {1}


def test_ekf_origin_is_away_from_home_and_local_position_is_relative_to_it(sitl_factory, mav_client):
    s = sitl_factory("--speedup", "4", "--quick-boot", "--seed", "3")
    c = mav_client(s.port)
    interval(c, ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    lpn = recv(c, "LOCAL_POSITION_NED", 10)
    assert command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == 0
    origin = recv(c, "GPS_GLOBAL_ORIGIN")
    assert command(c, ML.MAV_CMD_GET_HOME_POSITION) == 0
    home = recv(c, "HOME_POSITION")
    # home in NED around the origin, from the two geodetic positions alone
    n = (home.latitude - origin.latitude) * 1e-7 * M_PER_DEG_LAT
    e = (home.longitude - origin.longitude) * 1e-7 * M_PER_DEG_LON
    d = -(home.altitude - origin.altitude) / 1000.0
    # real SITL: 0.68 m between them horizontally, the origin 9 cm higher
    assert 0.4 <= math.hypot(n, e) <= 1.0 and 0.0 <= d <= 0.2
    assert (home.x, home.y, home.z) == pytest.approx((n, e, d), abs=0.02)
    # the vehicle on the ground at home reports home's position, not (0, 0, 0)
    assert (lpn.x, lpn.y, lpn.z) == pytest.approx((n, e, d), abs=0.02)


def test_origin_offset_option_pins_the_origin(sitl_factory, mav_client):
    # the real runs' origin: 0.12 m south, 0.67 m east, 0.09 m up
    s = sitl_factory("--speedup", "4", "--quick-boot", "--origin-offset", "-0.12,0.67,-0.09")
    c = mav_client(s.port)
    interval(c, ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    lpn = recv(c, "LOCAL_POSITION_NED", 10)
    assert (lpn.x, lpn.y, lpn.z) == pytest.approx((0.12, -0.67, 0.09), abs=0.005)
    assert command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == 0
    origin = recv(c, "GPS_GLOBAL_ORIGIN")
    assert (origin.latitude - -35.363261e7) * 1e-7 * M_PER_DEG_LAT == pytest.approx(-0.12, abs=0.02)
    assert (origin.longitude - 149.165230e7) * 1e-7 * M_PER_DEG_LON == pytest.approx(0.67, abs=0.02)
    assert origin.altitude == pytest.approx(584_090, abs=5)


def test_take_off_seen_in_extended_sys_state_and_an_impact_in_statustext(sitl_factory, mav_client):
    speedup = 4.0
    s = sitl_factory("--speedup", str(speedup), "--quick-boot", "--param", "GUID_OPTIONS=8")
    c = mav_client(s.port)
    interval(c, ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10)
    interval(c, ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    g = recv(c, "LOCAL_POSITION_NED", 10)
    states = [recv(c, "EXTENDED_SYS_STATE").landed_state]  # disarmed
    assert set_mode(c, GUIDED_NOGPS) == 0 and arm(c) == 0
    hits: list[str] = []
    top = None
    peak_z = g.z  # the highest point (most negative z) reached, also after the motors stop
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        climbing = top is None
        attitude(c, [1, 0, 0, 0], 0.55 if climbing else 0.0)  # up to 1.5 m, then motors off: it falls
        kinds = ["EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "STATUSTEXT"]
        m = c.recv_match(type=kinds, blocking=True, timeout=0.05)
        if m is None:
            continue
        if m.get_type() == "EXTENDED_SYS_STATE":
            if not states or states[-1] != m.landed_state:
                states.append(m.landed_state)
        elif m.get_type() == "LOCAL_POSITION_NED":
            peak_z = min(peak_z, m.z)
            if climbing and m.z < g.z - 1.5:
                top = m
        elif m.get_type() == "STATUSTEXT" and "Hit ground" in m.text:
            hits.append(m.text)
            break
    # real SITL (GUIDED_NOGPS): ON_GROUND through arming, the arming delay and the spool-up, then
    # IN_AIR; never TAKEOFF
    on, air = ML.MAV_LANDED_STATE_ON_GROUND, ML.MAV_LANDED_STATE_IN_AIR
    assert states[:2] == [on, air], states
    assert ML.MAV_LANDED_STATE_TAKEOFF not in states, states
    assert len(hits) == 1, hits
    speed = float(hits[0].split("at ")[1].split(" m/s")[0])
    fall = g.z - peak_z  # it coasts up a little after the motors stop at 1.5 m
    assert fall > 1.5
    assert 0.6 * math.sqrt(2 * 9.81 * fall) < speed < 1.02 * math.sqrt(2 * 9.81 * fall)
    assert hits[0] in s.output()  # the SITL's own output says it too
