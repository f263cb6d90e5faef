"""The SITL's MAVLink side against a separate pymavlink client over UDP on 127.0.0.1.

Expected values come from ArduCopter's documented behaviour (mode numbers, MAV_RESULT codes, the
climb-rate reading of thrust) and from physics (a 0.8 climb-rate thrust climbs at
(0.8 - 0.5) * 2 * WPNAV_SPEED_UP = 1.5 m/s), not from the SITL's code.

The SITL runs with its real behaviour (arming delay, spool-up, EKF origin away from home, heading,
yaw reset, other ground stations' heartbeats) except for two options that only save time:
:data:`FAST` (the boot timeline in 1.5 s, the old default streams). Positions are compared with the
vehicle's own position on the ground (:func:`wait_position`), never with (0, 0, 0): LOCAL_POSITION_NED
is relative to the EKF origin, not to home.
"""

from __future__ import annotations

import math
import time
from typing import Any

import pytest
from pymavlink import mavutil

ML = mavutil.mavlink
pytestmark = pytest.mark.e2e

GUIDED, LOITER, RTL, LAND, BRAKE, GUIDED_NOGPS, STABILIZE = 4, 5, 6, 9, 17, 20, 0
#: SITL options that only make the tests faster: boot timeline in 1.5 s, the old default streams
FAST = ("--quick-boot", "--stream-defaults")


# --- helpers ----------------------------------------------------------------------------------------
def recv(c: Any, kind: str | list[str], timeout: float = 5.0, cond: Any = None) -> Any:
    """The next message of ``kind`` (satisfying ``cond``) within ``timeout`` s, else fail."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(type=kind, blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if m is not None and (cond is None or cond(m)):
            return m
    pytest.fail(f"no {kind} within {timeout} s")


def command(c: Any, cmd: int, *params: float, timeout: float = 5.0) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(c.target_system, c.target_component, cmd, 0, *p)
    return int(recv(c, "COMMAND_ACK", timeout, lambda m: m.command == cmd).result)


def set_mode(c: Any, mode: int) -> int:
    return command(c, ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def arm(c: Any, value: float = 1.0, force: float = 0.0) -> int:
    return command(c, ML.MAV_CMD_COMPONENT_ARM_DISARM, value, force)


def heartbeat_with(c: Any, cond: Any, timeout: float = 10.0) -> Any:
    return recv(c, "HEARTBEAT", timeout, lambda m: m.get_srcSystem() == c.target_system and cond(m))


def attitude(c: Any, q: list[float], thrust: float, mask: int = 7) -> None:
    c.mav.set_attitude_target_send(0, c.target_system, c.target_component, mask, q, 0.0, 0.0, 0.0, thrust)


def q_pitch(deg: float) -> list[float]:
    h = math.radians(deg) / 2
    return [math.cos(h), 0.0, math.sin(h), 0.0]


def fly(c: Any, q: list[float], thrust: float, seconds_sim: float, speedup: float, mask: int = 7) -> Any:
    """Send the target at ~20 Hz (wall) for ``seconds_sim`` of SIMULATED time (read from time_boot_ms,
    so a slow machine only makes it take longer); returns the last LOCAL_POSITION_NED."""
    last = None
    t_end_ms = None
    deadline = time.monotonic() + 10.0 * seconds_sim / speedup + 10.0
    while time.monotonic() < deadline:
        attitude(c, q, thrust, mask)
        m = c.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=0.05)
        if m is not None and m.get_type() == "STATUSTEXT":
            texts(c).append(m.text)
        elif m is not None:
            last = m
            if t_end_ms is None:
                t_end_ms = m.time_boot_ms + seconds_sim * 1000.0
            elif m.time_boot_ms >= t_end_ms:
                return last
    pytest.fail(f"simulated time did not advance by {seconds_sim} s")


def sim_wait(c: Any, seconds_sim: float, kind: str = "ATTITUDE") -> Any:
    """Wait until ``seconds_sim`` of simulated time has passed (by ``kind``'s time_boot_ms); returns
    the first ``kind`` message after it."""
    t_end = recv(c, kind).time_boot_ms + seconds_sim * 1000.0
    return recv(c, kind, 10.0 * seconds_sim + 10.0, lambda m: m.time_boot_ms >= t_end)


def texts(c: Any) -> list[str]:
    """The STATUSTEXTs that :func:`fly` has seen on this connection."""
    if not hasattr(c, "seen_texts"):
        c.seen_texts = []
    return c.seen_texts


def latest(c: Any, kind: str, timeout: float = 5.0) -> Any:
    """Drain the socket and return the most recent ``kind``."""
    m = recv(c, kind, timeout)
    while True:
        n = c.recv_match(type=kind, blocking=False)
        if n is None:
            return m
        m = n


def wait_position(c: Any, timeout: float = 20.0) -> Any:
    """The first LOCAL_POSITION_NED (the position estimate exists, so the pre-arm checks passed too);
    kept as ``c.ground`` (the vehicle on the ground, in EKF-origin NED)."""
    m = recv(c, "LOCAL_POSITION_NED", timeout)
    c.ground = m
    return m


def takeoff_nogps(c: Any, speedup: float, height_m: float = 3.0) -> Any:
    """GUIDED_NOGPS, arm, climb at thrust 0.8 until ``height_m`` above the ground position; returns
    LOCAL_POSITION_NED."""
    g = wait_position(c)
    assert set_mode(c, GUIDED_NOGPS) == ML.MAV_RESULT_ACCEPTED
    assert arm(c) == ML.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        attitude(c, [1, 0, 0, 0], 0.8)
        m = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.05)
        if m is not None and m.z < g.z - height_m:
            return m
    pytest.fail("did not climb")


# --- heartbeat, modes, arming -------------------------------------------------------------------------
def test_heartbeat_identifies_an_arducopter_quad_in_stabilize(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    hb = heartbeat_with(c, lambda m: True)
    assert hb.type == ML.MAV_TYPE_QUADROTOR
    assert hb.autopilot == ML.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == STABILIZE
    assert hb.base_mode & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == ML.MAV_STATE_STANDBY
    assert c.WIRE_PROTOCOL_VERSION == "2.0" or hb.get_msgbuf()[0] == 0xFD


def test_every_mode_change_is_acked_and_shown_in_the_heartbeat(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    wait_position(c)  # GUIDED, LOITER, RTL, BRAKE need it
    for mode in (GUIDED, LOITER, RTL, LAND, BRAKE, GUIDED_NOGPS, STABILIZE):
        assert set_mode(c, mode) == ML.MAV_RESULT_ACCEPTED, mode
        heartbeat_with(c, lambda m, mode=mode: m.custom_mode == mode)
    # SET_MODE message: ArduPilot acks it as command id 11
    c.mav.set_mode_send(c.target_system, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
    ack = recv(c, "COMMAND_ACK", cond=lambda m: m.command == ML.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == ML.MAV_RESULT_ACCEPTED
    heartbeat_with(c, lambda m: m.custom_mode == LOITER)
    # a mode that Copter does not have
    assert set_mode(c, 99) == ML.MAV_RESULT_FAILED


def test_arming_is_refused_until_the_position_estimate_exists(sitl_factory, mav_client):
    s = sitl_factory("--ekf-delay", "4", "--speedup", "2", "--stream-defaults")
    c = mav_client(s.port)
    assert arm(c) == ML.MAV_RESULT_FAILED
    text = recv(c, "STATUSTEXT", cond=lambda m: "PreArm" in m.text)
    assert "Position" in text.text
    # GUIDED needs a position estimate, GUIDED_NOGPS does not
    assert set_mode(c, GUIDED) == ML.MAV_RESULT_FAILED
    assert set_mode(c, GUIDED_NOGPS) == ML.MAV_RESULT_ACCEPTED
    assert c.recv_match(type="LOCAL_POSITION_NED", blocking=False) is None
    # once the origin is set, LOCAL_POSITION_NED flows and arming works
    origin = recv(c, "GPS_GLOBAL_ORIGIN", timeout=10)
    assert origin.latitude == pytest.approx(-35.363261e7, abs=100)  # within 1.1 m of home
    m = recv(c, "LOCAL_POSITION_NED", timeout=5)
    assert m.time_boot_ms >= 4000
    assert arm(c) == ML.MAV_RESULT_ACCEPTED
    heartbeat_with(c, lambda m: m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)


def test_arming_refused_in_land_and_forced_arming(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    wait_position(c)
    assert set_mode(c, LAND) == ML.MAV_RESULT_ACCEPTED
    assert arm(c) == ML.MAV_RESULT_FAILED
    recv(c, "STATUSTEXT", cond=lambda m: "armable" in m.text)
    assert arm(c, 1.0, 2989.0) == ML.MAV_RESULT_ACCEPTED
    assert arm(c, 0.0) == ML.MAV_RESULT_ACCEPTED  # on the ground: disarm allowed
    heartbeat_with(c, lambda m: not m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)


# --- SET_ATTITUDE_TARGET ----------------------------------------------------------------------------
def test_climb_rate_thrust_takes_off_and_holds_altitude(sitl_factory, mav_client):
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    fly(c, [1, 0, 0, 0], 0.8, 2.0, speedup)
    m = latest(c, "LOCAL_POSITION_NED")
    # thrust 0.8 = climb at (0.8 - 0.5) * 2 * 2.5 m/s (WPNAV_SPEED_UP 250 cm/s)
    assert m.vz == pytest.approx(-1.5, abs=0.15)
    fly(c, [1, 0, 0, 0], 0.5, 3.0, speedup)
    a = latest(c, "LOCAL_POSITION_NED")
    fly(c, [1, 0, 0, 0], 0.5, 2.0, speedup)
    b = latest(c, "LOCAL_POSITION_NED")
    assert abs(b.z - a.z) < 0.15 and abs(b.vz) < 0.15
    ext = latest(c, "EXTENDED_SYS_STATE")
    assert ext.landed_state == ML.MAV_LANDED_STATE_IN_AIR


def test_pitch_forward_accelerates_north(sitl_factory, mav_client):
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    fly(c, q_pitch(-10.0), 0.5, 2.0, speedup)
    m = latest(c, "LOCAL_POSITION_NED")
    # nose down 10 deg with altitude held: a_N = g tan(10 deg) = 1.73 m/s^2 less drag and lag
    assert m.vx > 1.5
    assert abs(m.vy) < 0.3
    att = latest(c, "ATTITUDE")
    assert att.pitch == pytest.approx(math.radians(-10.0), abs=math.radians(1.5))


@pytest.mark.parametrize(
    ("mask", "q", "why"),
    [
        (7 | ML.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, None, "THROTTLE_IGNORE"),
        (7, [1.01, 0.0, 0.0, 0.0], "quaternion"),
        (ML.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, None, "mixed"),
    ],
)
def test_invalid_attitude_targets_are_rejected_and_the_vehicle_levels(sitl_factory, mav_client, mask, q, why):
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    fly(c, q_pitch(-10.0), 0.5, 1.5, speedup)
    assert latest(c, "ATTITUDE").pitch < math.radians(-8)
    qq = q if q is not None else q_pitch(-10.0)
    fly(c, qq, 0.5, 1.0, speedup, mask=mask)  # well within GUID_TIMEOUT (3 s)
    assert any("rejected" in t and why in t for t in texts(c)), texts(c)
    att = latest(c, "ATTITUDE")
    assert abs(att.pitch) < math.radians(1.0) and abs(att.roll) < math.radians(1.0)
    heartbeat_with(c, lambda m: m.custom_mode == GUIDED_NOGPS)


def test_attitude_target_ignored_outside_guided(sitl_factory, mav_client):
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    assert set_mode(c, LOITER) == ML.MAV_RESULT_ACCEPTED
    fly(c, q_pitch(-15.0), 1.0, 2.0, speedup)
    att = latest(c, "ATTITUDE")
    assert abs(att.pitch) < math.radians(3.0)
    m = latest(c, "LOCAL_POSITION_NED")
    assert abs(m.vz) < 0.4 and math.hypot(m.vx, m.vy) < 0.5


def test_guid_timeout_levels_and_holds_altitude(sitl_factory, mav_client):
    # speedup-aware: every time below is simulated time read from time_boot_ms
    speedup = 3.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 1.5)
    fly(c, q_pitch(-8.0), 0.5, 1.5, speedup)
    t_last = latest(c, "ATTITUDE").time_boot_ms  # at or just after the last target
    # still tilted well before GUID_TIMEOUT (3 s)
    a = recv(c, "ATTITUDE", 10, lambda m: m.time_boot_ms >= t_last + 2000)
    assert a.pitch < math.radians(-6)
    # levelled after the timeout (+ 0.8 s to settle), altitude held, mode unchanged
    b = recv(c, "ATTITUDE", 10, lambda m: m.time_boot_ms >= t_last + 3800)
    assert abs(b.pitch) < math.radians(1.0) and abs(b.roll) < math.radians(1.0)
    m = latest(c, "LOCAL_POSITION_NED")
    assert abs(m.vz) < 0.3
    heartbeat_with(c, lambda m: m.custom_mode == GUIDED_NOGPS)


def test_thrust_as_throttle_with_guid_options_8(sitl_factory, mav_client):
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    c.mav.param_set_send(c.target_system, c.target_component, b"GUID_OPTIONS", 8, ML.MAV_PARAM_TYPE_INT32)
    assert recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_OPTIONS").param_value == 8
    g = wait_position(c)
    assert set_mode(c, GUIDED_NOGPS) == ML.MAV_RESULT_ACCEPTED
    assert arm(c) == ML.MAV_RESULT_ACCEPTED
    # throttle 0.3 < true hover 0.369 (real SITL's; thrust-to-weight 2.71): stays on the
    # ground, also after the arming delay (2 s) and the spool-up (0.5 s) have passed
    fly(c, [1, 0, 0, 0], 0.3, 3.0, speedup)
    assert latest(c, "LOCAL_POSITION_NED").z > g.z - 0.01
    # throttle 0.6: net upward force (0.6 / 0.369 - 1) m g = 0.63 g; after 1 s about 6.1 m/s less drag
    fly(c, [1, 0, 0, 0], 0.6, 1.0, speedup)
    m = latest(c, "LOCAL_POSITION_NED")
    assert -6.2 < m.vz < -4.0


# --- parameters, streams, clients -------------------------------------------------------------------
def test_params_read_list_set(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    c.mav.param_request_read_send(c.target_system, c.target_component, b"MOT_THST_HOVER", -1)
    # real SITL reads MOT_THST_HOVER 0.39 and hovers at 0.369; so does ours
    assert recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MOT_THST_HOVER").param_value == pytest.approx(
        0.39, rel=0.01
    )
    c.mav.param_request_list_send(c.target_system, c.target_component)
    first = recv(c, "PARAM_VALUE")
    got = {first.param_id: first.param_value}
    while len(got) < first.param_count:
        m = recv(c, "PARAM_VALUE")
        got[m.param_id] = m.param_value
    for name, value in {
        "GUID_OPTIONS": 0,
        "GUID_TIMEOUT": 3.0,
        "WPNAV_SPEED_UP": 250,
        "WPNAV_SPEED_DN": 150,
        "SYSID_THISMAV": 1,
        "MOT_SPOOL_TIME": 0.5,  # ArduCopter's default
    }.items():
        assert got[name] == pytest.approx(value), name
    c.mav.param_set_send(c.target_system, c.target_component, b"GUID_TIMEOUT", 1.5, ML.MAV_PARAM_TYPE_REAL32)
    assert recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_TIMEOUT").param_value == pytest.approx(
        1.5
    )
    c.mav.param_request_read_send(c.target_system, c.target_component, b"GUID_TIMEOUT", -1)
    assert recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_TIMEOUT").param_value == pytest.approx(
        1.5
    )


def sim_rate(c: Any, kind: str, seconds_sim: float) -> float:
    """Rate of ``kind`` in messages per SIMULATED second (from time_boot_ms) over ``seconds_sim``."""
    first = recv(c, kind)
    while (n := c.recv_match(type=kind, blocking=False)) is not None:
        first = n  # skip what was queued before
    t0, count = first.time_boot_ms, 0
    while True:
        m = recv(c, kind, 10.0 * seconds_sim + 5.0)
        count += 1
        if m.time_boot_ms - t0 >= seconds_sim * 1000.0:
            return count / ((m.time_boot_ms - t0) / 1000.0)


def none_for(c: Any, kind: str, seconds_sim: float) -> bool:
    """True if no ``kind`` arrives during ``seconds_sim`` of simulated time (clocked by HEARTBEATs)."""
    while c.recv_match(type=kind, blocking=False) is not None:
        pass
    t_end = recv(c, "SYSTEM_TIME").time_boot_ms + seconds_sim * 1000.0
    while True:
        m = recv(c, [kind, "SYSTEM_TIME"], 10.0 * seconds_sim + 5.0)
        if m.get_type() == kind:
            return False
        if m.time_boot_ms >= t_end:
            return True


def test_message_interval_and_request_data_stream(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "3")
    c = mav_client(s.port)
    assert sim_rate(c, "LOCAL_POSITION_NED", 2.0) == pytest.approx(10, abs=1)
    assert command(c, ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000) == 0
    assert sim_rate(c, "LOCAL_POSITION_NED", 2.0) == pytest.approx(50, abs=2)
    assert command(c, ML.MAV_CMD_SET_MESSAGE_INTERVAL, ML.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    assert none_for(c, "ATTITUDE", 2.0)
    c.mav.command_long_send(
        c.target_system,
        c.target_component,
        ML.MAV_CMD_GET_MESSAGE_INTERVAL,
        0,
        ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    assert recv(c, "MESSAGE_INTERVAL").interval_us == 20000
    # REQUEST_DATA_STREAM POSITION at 2 Hz, as Mission Planner does
    c.mav.request_data_stream_send(c.target_system, c.target_component, ML.MAV_DATA_STREAM_POSITION, 2, 1)
    assert sim_rate(c, "GLOBAL_POSITION_INT", 3.0) == pytest.approx(2, abs=0.5)
    # one-off messages
    assert command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert recv(c, "AUTOPILOT_VERSION").capabilities & ML.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert command(c, ML.MAV_CMD_GET_HOME_POSITION) == ML.MAV_RESULT_ACCEPTED
    home = recv(c, "HOME_POSITION")
    # home is the start location (--home's default), to the centimetre
    assert home.latitude == pytest.approx(-35.363261e7, abs=1)
    assert home.longitude == pytest.approx(149.165230e7, abs=1)
    assert home.altitude == pytest.approx(584000, abs=10)


def test_two_clients_at_once_and_an_out_listener(sitl_factory, mav_client):
    import socket

    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(0.2)
    out_port = listener.getsockname()[1]
    try:
        # no forwarded heartbeats of another ground station: client b (system 254) would take the
        # first one it hears (system 255) for the vehicle
        s = sitl_factory(*FAST, "--speedup", "1", "--no-gcs-heartbeats", "--out", f"udp:127.0.0.1:{out_port}")
        a = mav_client(s.port)
        b = mav_client(s.port, source_system=254)
        wait_position(a)
        assert set_mode(a, GUIDED_NOGPS) == 0
        heartbeat_with(b, lambda m: m.custom_mode == GUIDED_NOGPS)
        assert arm(b) == 0
        heartbeat_with(a, lambda m: m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)
        # the --out station has never sent anything and still gets the default streams
        parser = ML.MAVLink(None)
        counts: dict[str, int] = {}
        lpn_ms: list[int] = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.5 and (len(lpn_ms) < 2 or lpn_ms[-1] - lpn_ms[0] < 2000):
            try:
                data = listener.recv(65535)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
                if m.get_type() == "LOCAL_POSITION_NED":
                    lpn_ms.append(m.time_boot_ms)
        assert counts.get("HEARTBEAT", 0) >= 1
        # >= 10 Hz of simulated time
        assert (len(lpn_ms) - 1) / ((lpn_ms[-1] - lpn_ms[0]) / 1000.0) >= 9.5
        for kind in ("ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE", "SYSTEM_TIME"):
            assert counts.get(kind, 0) >= 1, kind
        # commands arriving on the --out link are served too
        mav = ML.MAVLink(None, srcSystem=250)
        listener.sendto(
            mav.command_long_encode(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0).pack(mav),
            ("127.0.0.1", _out_port_of(listener, parser)),
        )
        heartbeat_with(a, lambda m: m.custom_mode == LOITER)
    finally:
        listener.close()


def _out_port_of(listener: Any, parser: Any) -> int:
    """The SITL's --out socket port: the source of the datagrams the listener receives."""
    _, addr = listener.recvfrom(65535)
    return int(addr[1])


def test_land_descends_and_disarms(sitl_factory, mav_client):
    speedup = 5.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    assert set_mode(c, LAND) == 0
    recv(c, "EXTENDED_SYS_STATE", cond=lambda m: m.landed_state == ML.MAV_LANDED_STATE_LANDING)
    heartbeat_with(c, lambda m: not m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)
    m = latest(c, "LOCAL_POSITION_NED")
    assert m.z > c.ground.z - 0.05


def test_rtl_returns_home_and_lands_and_global_position_matches_local(sitl_factory, mav_client):
    speedup = 5.0
    s = sitl_factory(*FAST, "--speedup", str(speedup), "--param", "RTL_ALT=500")
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    fly(c, q_pitch(-10.0), 0.5, 2.5, speedup)
    fly(c, [1, 0, 0, 0], 0.5, 1.5, speedup)
    lp, gp = same_time(c, "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
    g = c.ground
    assert lp.x - g.x > 2.0
    # LOCAL_POSITION_NED is NED around the EKF origin (GPS_GLOBAL_ORIGIN), not around home
    origin = recv(c, "GPS_GLOBAL_ORIGIN")
    home = latest(c, "HOME_POSITION")
    # independent check of the geodesy: 1 deg of latitude is 110.947 km at -35.36 deg (WGS84 meridian radius)
    north_m = (gp.lat - origin.latitude) * 1e-7 * 110_947.0
    assert north_m == pytest.approx(lp.x, abs=0.2)
    assert gp.alt / 1000.0 == pytest.approx(origin.altitude / 1000.0 - lp.z, abs=0.2)
    # relative_alt is above home; the vehicle started on the ground at home
    assert gp.relative_alt / 1000.0 == pytest.approx(g.z - lp.z, abs=0.2)
    assert (home.x, home.y, home.z) == pytest.approx((g.x, g.y, g.z), abs=0.05)
    assert set_mode(c, RTL) == 0
    # climbs to RTL_ALT = 5 m above home, then comes back over home
    recv(c, "LOCAL_POSITION_NED", 20, lambda m: m.z < g.z - 4.7)
    recv(c, "LOCAL_POSITION_NED", 20, lambda m: math.hypot(m.x - g.x, m.y - g.y) < 1.0 and m.z < g.z - 3.0)
    heartbeat_with(c, lambda m: not m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)
    m = latest(c, "LOCAL_POSITION_NED")
    assert m.z > g.z - 0.05 and math.hypot(m.x - g.x, m.y - g.y) < 1.0


def same_time(c: Any, kind_a: str, kind_b: str) -> tuple[Any, Any]:
    """A message of each kind with the same time_boot_ms (sampled at the same simulated instant)."""
    seen: dict[str, dict[int, Any]] = {kind_a: {}, kind_b: {}}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        m = recv(c, [kind_a, kind_b])
        seen[m.get_type()][m.time_boot_ms] = m
        common = seen[kind_a].keys() & seen[kind_b].keys()
        if common:
            t = max(common)
            return seen[kind_a][t], seen[kind_b][t]
    pytest.fail(f"no {kind_a} and {kind_b} with the same time_boot_ms")


def test_brake_stops_and_holds(sitl_factory, mav_client):
    speedup = 5.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    takeoff_nogps(c, speedup, 2.0)
    fly(c, q_pitch(-15.0), 0.5, 2.0, speedup)
    assert latest(c, "LOCAL_POSITION_NED").vx > 3.0
    assert set_mode(c, BRAKE) == 0
    a = sim_wait(c, 4.0, "LOCAL_POSITION_NED")
    assert math.hypot(a.vx, a.vy) < 0.3 and abs(a.vz) < 0.3
    b = sim_wait(c, 2.0, "LOCAL_POSITION_NED")
    assert math.dist((a.x, a.y, a.z), (b.x, b.y, b.z)) < 0.3


def test_guided_takeoff_command_climbs_to_the_altitude(sitl_factory, mav_client):
    speedup = 5.0
    s = sitl_factory(*FAST, "--speedup", str(speedup))
    c = mav_client(s.port)
    g = wait_position(c)
    assert set_mode(c, GUIDED) == 0
    assert arm(c) == 0
    assert command(c, ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == 0
    recv(c, "LOCAL_POSITION_NED", 20, lambda m: m.z < g.z - 2.9)
    m = sim_wait(c, 3.0, "LOCAL_POSITION_NED")
    assert m.z - g.z == pytest.approx(-3.0, abs=0.2) and math.hypot(m.x - g.x, m.y - g.y) < 0.3
    # flying: a normal disarm is refused
    assert arm(c, 0.0) == ML.MAV_RESULT_FAILED


# --- the autopilot's rules without the network (pure, fast) --------------------------------------------
def _state(t: float, landed: bool = False, d: float = -5.0):
    import numpy as np

    from sitl.autopilot import VehicleState

    return VehicleState(
        t, np.array([0.0, 0.0, d]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), landed
    )


def test_climb_rate_reading_of_thrust_is_arducopters():
    from sitl.autopilot import climb_rate_from_thrust

    # ArduCopter: 0.5 = 0; 1 = +WPNAV_SPEED_UP; 0 = -WPNAV_SPEED_DN; linear in between; clipped to 0..1
    up, dn = 2.5, 1.5
    assert climb_rate_from_thrust(0.5, up, dn) == 0.0
    assert climb_rate_from_thrust(1.0, up, dn) == pytest.approx(2.5)
    assert climb_rate_from_thrust(0.75, up, dn) == pytest.approx(1.25)
    assert climb_rate_from_thrust(0.0, up, dn) == pytest.approx(-1.5)
    assert climb_rate_from_thrust(0.25, up, dn) == pytest.approx(-0.75)
    assert climb_rate_from_thrust(7.0, up, dn) == pytest.approx(2.5)
    assert climb_rate_from_thrust(-3.0, up, dn) == pytest.approx(-1.5)


def test_angle_boost_divides_by_the_cosine_of_the_tilt():
    from sitl.autopilot import angle_boost

    assert angle_boost(0.4, 1.0) == pytest.approx(0.4)
    assert angle_boost(0.4, math.cos(math.radians(60))) == pytest.approx(0.8)
    assert angle_boost(0.4, 0.0) == 0.0  # inverted: no boost, no thrust


def test_autopilot_rules_on_simulated_time():
    from sitl.autopilot import Autopilot, Mode

    ap = Autopilot(ekf_delay_s=2.0)
    ap.update(_state(0.0, landed=True, d=0.0))
    assert ap.arm(True) == ML.MAV_RESULT_FAILED and not ap.ekf_ready
    ap.update(_state(2.0, landed=True, d=0.0))
    assert ap.ekf_ready and ap.set_mode(Mode.GUIDED_NOGPS) == 0 and ap.arm(True) == 0
    # outside GUIDED*: ignored
    ap.set_mode(Mode.LOITER)
    assert not ap.attitude_target(7, [1, 0, 0, 0], [0, 0, 0], 0.5)
    ap.set_mode(Mode.GUIDED_NOGPS)
    h = math.radians(10) / 2
    q = [math.cos(h), 0.0, math.sin(h), 0.0]
    assert ap.attitude_target(7, q, [0, 0, 0], 0.5)
    assert ap.attitude_target(0, q, [0.1, 0.0, 0.0], 0.5)  # all rate bits clear: rates as feed-forward
    assert ap.attitude_target(128, [0, 0, 0, 0], [0.1, 0.0, 0.0], 0.5)  # ATTITUDE_IGNORE: rates only
    assert not ap.attitude_target(7 | 64, q, [0, 0, 0], 0.5)
    assert not ap.attitude_target(7, [1.002, 0, 0, 0], [0, 0, 0], 0.5)
    assert ap.attitude_target(7, [1.0009, 0, 0, 0], [0, 0, 0], 0.5)  # within +-1e-3
    assert not ap.attitude_target(3, q, [0, 0, 0], 0.5)
    # a valid target at t = 3 s is followed until GUID_TIMEOUT (3 s) has passed, then level
    ap.update(_state(3.0))
    assert ap.attitude_target(7, q, [0, 0, 0], 0.5)
    assert ap.update(_state(5.9)).q_target_frd2ned == pytest.approx(q)
    assert ap.update(_state(6.1)).q_target_frd2ned == pytest.approx([1, 0, 0, 0], abs=1e-9)
    assert ap.mode == Mode.GUIDED_NOGPS


def test_garbage_and_foreign_targets_are_ignored_and_sysid_is_configurable(sitl_factory, mav_client):
    import socket

    s = sitl_factory(*FAST, "--speedup", "4", "--param", "SYSID_THISMAV=7")
    c = mav_client(s.port)
    assert c.target_system == 7
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(b"\xfd\x09garbage that is not mavlink \x00\xff" * 3, ("127.0.0.1", s.port))
        raw.sendto(b"", ("127.0.0.1", s.port))
    # a mode change addressed to system 1 is not for us
    c.mav.command_long_send(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
    assert c.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
    # ours still works
    assert set_mode(c, LOITER) == ML.MAV_RESULT_ACCEPTED
    heartbeat_with(c, lambda m: m.custom_mode == LOITER)
    assert s.proc.poll() is None


def test_thrust_mode_timeout_falls_back_to_altitude_hold_and_idle_disarms():
    from sitl.autopilot import Autopilot, Mode

    ap = Autopilot(params={"GUID_OPTIONS": 8})
    ap.update(_state(0.0))
    assert ap.set_mode(Mode.GUIDED_NOGPS) == 0 and ap.arm(True) == 0
    assert ap.attitude_target(7, [1, 0, 0, 0], [0, 0, 0], 0.9)
    assert ap.update(_state(1.0)).throttle == 0.0  # ArduCopter's 2 s arming delay: motors at zero
    assert ap.attitude_target(7, [1, 0, 0, 0], [0, 0, 0], 0.9)
    ap.update(_state(2.0))
    # then 0.5 s (MOT_SPOOL_TIME) of spin-up with no thrust; real SITL: ThO 0 until +2.5 s
    assert ap.update(_state(2.25)).throttle <= 0.1
    assert ap.update(_state(2.6)).throttle == pytest.approx(0.9)  # level: no boost
    # after GUID_TIMEOUT the autopilot's own altitude loop: hover throttle (MOT_THST_HOVER 0.4) at rest
    assert ap.update(_state(5.7)).throttle == pytest.approx(0.4, abs=0.02)
    # idling on the ground: auto-disarm after DISARM_DELAY = 10 s
    ground = Autopilot()
    ground.update(_state(0.0, landed=True, d=0.0))
    assert ground.set_mode(Mode.GUIDED_NOGPS) == 0 and ground.arm(True) == 0
    ground.update(_state(0.01, landed=True, d=0.0))
    assert ground.update(_state(9.9, landed=True, d=0.0)).throttle < 0.4 and ground.armed
    ground.update(_state(10.1, landed=True, d=0.0))
    assert not ground.armed


def test_attitude_ignore_flies_the_body_rates():
    from sitl.autopilot import Autopilot, Mode, euler_from_quat

    ap = Autopilot()
    ap.update(_state(0.0))
    assert ap.set_mode(Mode.GUIDED_NOGPS) == 0 and ap.arm(True) == 0
    for i in range(201):  # 2 s at 100 Hz, re-sent every step as a companion would
        t = i * 0.01
        ap.attitude_target(128, [0, 0, 0, 0], [0.0, 0.0, 0.5], 0.5)
        act = ap.update(_state(t))
    # yaw rate 0.5 rad/s for 2 s, level: the target has turned by 1 rad
    roll, pitch, yaw = euler_from_quat(act.q_target_frd2ned)
    assert yaw == pytest.approx(1.0, abs=0.02) and abs(roll) < 1e-9 and abs(pitch) < 1e-9
