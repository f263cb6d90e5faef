"""``mavguide-sitl --autopilot px4`` behaves as PX4 SITL with SIH was measured to (issue 15).

Every expected figure is a measurement on PX4 SITL (PX4 main of 2026-03-02, px4_sitl_sih, airframe
10040 sihsim_quadx, flown from pymavlink on the onboard link) or read in PX4's source; docs/sitl.md,
"PX4 personality", lists them. The expected values are written out here from those measurements, not
taken from the SITL's code. The in-process tests step the SITL on simulated time (``inproc.Sim``);
the link tests run it as a process over UDP and time everything by the vehicle's clock.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import pytest
from inproc import Sim, q_euler_deg
from pymavlink import mavutil
from test_protocol import command, recv

ML = mavutil.mavlink

# PX4's custom_mode: main mode in byte 2, sub mode in byte 3 (px4_custom_mode.h)
AUTO_LOITER = 0x03040000
AUTO_RTL = 0x05040000
AUTO_LAND = 0x06040000
OFFBOARD = 0x00060000
POSCTL = 0x00030000
TEMPORARILY_REJECTED = 1


def px4_sim(**cfg: Any) -> Sim:
    """The PX4 personality in-process, past "Ready for takeoff!"."""
    s = Sim(autopilot="px4", **cfg)
    s.run_until(lambda s: s.sitl.ap.prearm_ok, 10.0, "Ready for takeoff")
    return s


def hold_altitude(s: Sim, z_ref: float, seconds: float) -> list[float]:
    """The companion's PI-D on thrust of the measurements (0.49 + 0.12 ez + 0.03 int ez + 0.10 vz),
    level attitude, at 50 Hz; returns the thrusts sent."""
    integ = 0.0
    sent: list[float] = []
    for _ in range(round(seconds * 50)):
        st = s.reported()
        ez = float(st.p_ned[2]) - z_ref
        integ += ez / 50.0
        thrust = 0.49 + 0.12 * ez + 0.03 * integ + 0.10 * float(st.v_ned[2])
        sent.append(thrust)
        s.fly(q_euler_deg(), thrust)
        s.run(0.02)
    return sent


def armed_in_offboard(s: Sim) -> None:
    """OFFBOARD, the stream running at thrust 0, armed."""
    assert s.set_mode(OFFBOARD) == 0
    s.fly(q_euler_deg(), 0.0)
    s.run(0.2)  # Commander's checks run every 100 ms
    assert s.arm() == 0


def airborne(s: Sim, height_m: float = 3.7) -> None:
    """OFFBOARD, armed with the stream running, climbed to ``height_m`` and holding."""
    armed_in_offboard(s)
    z0 = float(s.reported().p_ned[2])
    s.fly(q_euler_deg(), 0.7)
    s.run_until(lambda s: float(s.reported().p_ned[2]) < z0 - height_m, 10.0, f"{height_m} m")
    hold_altitude(s, z0 - height_m, 2.0)


# --- modes, OFFBOARD entry and arming -----------------------------------------------------------------
def test_boot_heartbeat_fields_and_ready_for_takeoff():
    with Sim(autopilot="px4") as s:
        s.run(0.3)
        ap = s.sitl.ap
        # measured first heartbeat: AUTO.LOITER (Hold), base_mode 29, system_status 0 (UNINIT)
        assert (ap.MAV_AUTOPILOT, ap.custom_mode, ap.base_mode, ap.system_status) == (12, AUTO_LOITER, 29, 0)
        assert s.arm() == TEMPORARILY_REJECTED  # "Preflight Fail: heading estimate not stable"
        s.run(0.01)
        assert s.texts()[0] == "Preflight Fail: heading estimate not stable"
        # measured: "Ready for takeoff!" within a few seconds; arming worked ~5 s after boot
        s.run_until(lambda s: s.t >= 5.0, 6.0)
        assert "Ready for takeoff!" in s.texts()
        assert ap.system_status == ML.MAV_STATE_STANDBY
        assert s.arm() == 0
        assert ap.system_status == ML.MAV_STATE_ACTIVE and ap.base_mode == 29 | 128


def test_offboard_is_accepted_disarmed_without_a_stream_and_stays():
    with px4_sim() as s:
        assert s.sitl.ap.custom_mode == AUTO_LOITER  # boots in Hold
        assert s.set_mode(OFFBOARD) == 0  # measured: ACCEPTED with no setpoint stream at all
        s.run(10.0)  # measured: 10 s without a stream never left OFFBOARD while disarmed
        assert s.sitl.ap.custom_mode == OFFBOARD


@pytest.mark.parametrize(
    ("period_s", "accepted"),
    [(None, False), (2.0, False), (1 / 1.2, True), (0.5, True), (0.02, True)],
    ids=["no-stream", "0.5Hz", "1.2Hz", "2Hz", "50Hz"],
)
def test_arming_in_offboard_needs_a_setpoint_younger_than_com_of_loss_t(period_s, accepted):
    with px4_sim() as s:
        assert s.set_mode(OFFBOARD) == 0
        if period_s is not None:
            # a few periods of the stream (and of the 100 ms checks); the arm comes at the end of a gap
            for _ in range(max(4, math.ceil(0.3 / period_s))):
                s.sitl.ap.attitude_target(7, q_euler_deg(), [0.0, 0.0, 0.0], 0.0)
                s.run(period_s * 0.97)
        result = s.arm()
        s.run(0.01)  # the STATUSTEXT goes out at the next autopilot tick
        if not accepted:
            assert result == TEMPORARILY_REJECTED
            assert any(t.startswith("Arming denied: Resolve system health") for t in s.texts())
            return
        assert result == 0
        # stream on at that rate: it stays OFFBOARD (measured at 1.2 Hz, 2 Hz and 50 Hz)
        assert period_s is not None
        for _ in range(round(3.0 / period_s)):
            s.sitl.ap.attitude_target(7, q_euler_deg(), [0.0, 0.0, 0.0], 0.0)
            s.run(period_s)
            assert s.sitl.ap.custom_mode == OFFBOARD


def test_a_setpoint_with_attitude_and_rates_ignored_is_no_stream():
    with px4_sim() as s:
        assert s.set_mode(OFFBOARD) == 0
        for _ in range(20):
            # ATTITUDE_IGNORE with the roll- and pitch-rate bits set: nothing is commanded
            s.sitl.ap.attitude_target(0x80 | 0x03, q_euler_deg(), [0.0, 0.0, 0.0], 0.5)
            s.run(0.02)
        assert s.arm() == TEMPORARILY_REJECTED


def test_arming_in_hold_needs_no_stream_and_offboard_armed_needs_one():
    with px4_sim() as s:
        assert s.sitl.ap.custom_mode == AUTO_LOITER
        assert s.arm() == 0  # measured: ACCEPTED in Hold on the ground with no stream
        assert s.set_mode(OFFBOARD) == TEMPORARILY_REJECTED  # armed: OFFBOARD needs the signal
        s.fly(q_euler_deg(), 0.0)
        s.run(0.2)
        assert s.set_mode(OFFBOARD) == 0  # measured: stream started, then OFFBOARD while armed
        assert s.sitl.ap.custom_mode == OFFBOARD


def test_force_disarm_on_the_ground_shows_offboard_again():
    with px4_sim() as s:
        armed_in_offboard(s)
        assert s.sitl.ap.arm(False, 21196.0) == 0  # measured: COMPONENT_ARM_DISARM(0, 21196) ACCEPTED
        assert not s.sitl.ap.armed and s.sitl.ap.custom_mode == OFFBOARD


# --- thrust ---------------------------------------------------------------------------------------------
def test_no_arming_delay_and_no_spool_up_in_offboard():
    with px4_sim() as s:
        armed_in_offboard(s)
        t_arm = s.t
        z0 = float(s.reported().p_ned[2])
        s.fly(q_euler_deg(), 0.7)
        # measured: ATTITUDE_TARGET thrust > 0.3 after 0.026 s, z up 5 cm after 0.29 s, 1 m within ~1 s
        s.run_until(lambda s: s.sitl.ap.throttle_in > 0.3, 0.05, "thrust echoed")
        assert float(s.sitl._thr[0]) == pytest.approx(0.7)
        t5 = s.run_until(lambda s: float(s.reported().p_ned[2]) < z0 - 0.05, 2.0, "5 cm") - t_arm
        assert t5 == pytest.approx(0.29, abs=0.15)
        t1 = s.run_until(lambda s: float(s.reported().p_ned[2]) < z0 - 1.0, 3.0, "1 m") - t_arm
        assert t1 <= 1.3


def test_hover_thrust_is_0_49_and_there_is_no_hover_rescaling():
    with px4_sim() as s:
        airborne(s, 3.0)
        z_ref = float(s.reported().p_ned[2])
        sent = hold_altitude(s, z_ref, 8.0)
        # measured: mean thrust of this hold 0.488-0.493 in four runs (SIH: 9.81 / 20 = 0.490)
        mean = sum(sent[-250:]) / 250
        assert 0.485 <= mean <= 0.495
        # open loop at 0.4901 for 3 s: measured drift about 4 cm/s
        s.fly(q_euler_deg(), 0.4901)
        z1 = float(s.reported().p_ned[2])
        s.run(3.0)
        assert abs(float(s.reported().p_ned[2]) - z1) / 3.0 < 0.1


def test_thrust_out_of_range_is_passed_through_not_rejected():
    with px4_sim() as s:
        airborne(s, 3.0)
        s.fly(q_euler_deg(), 1.5)
        s.run(0.1)
        assert s.sitl.ap.throttle_in == pytest.approx(1.5)  # measured: echoed as 1.500
        assert float(s.sitl._thr[0]) == pytest.approx(1.0)  # the motors saturate
        s.fly(q_euler_deg(), -0.5)
        s.run(0.1)
        assert s.sitl.ap.throttle_in == pytest.approx(0.5)  # measured: echoed as the magnitude
        assert float(s.sitl._thr[0]) == 0.0  # the motors at idle


# --- offboard loss --------------------------------------------------------------------------------------
def test_offboard_loss_with_defaults_returns_lands_and_disarms():
    with px4_sim() as s:
        airborne(s, 3.7)
        t_stop = s.t
        s.fly(None)
        t_rtl = s.run_until(lambda s: s.sitl.ap.custom_mode == AUTO_RTL, 3.0, "AUTO.RTL") - t_stop
        # measured 1.09 s and 1.3 s (through the 1 Hz heartbeat): COM_OF_LOSS_T 1 s, no COM_FAIL_ACT_T
        assert 1.0 <= t_rtl <= 1.2
        assert "Failsafe activated" in s.texts()
        assert s.sitl.ap.system_status == ML.MAV_STATE_CRITICAL
        t_off = s.run_until(lambda s: not s.sitl.ap.armed, 30.0, "disarm") - t_stop
        assert 8.0 <= t_off <= 18.0  # measured 13.3 s (home ~1 m away)
        texts = s.texts()
        assert "Landing detected" in texts and "Disarmed by landing" in texts
        assert s.sitl.ap.custom_mode == OFFBOARD  # measured: the user-intended mode after the disarm


def test_landing_detected_then_disarmed_after_com_disarm_land():
    with px4_sim() as s:
        airborne(s, 3.0)
        s.fly(None)
        s.run_until(lambda s: "Landing detected" in s.texts(), 30.0, "landing detected")
        t_land = s.t
        s.run_until(lambda s: not s.sitl.ap.armed, 5.0, "disarm")
        assert s.t - t_land == pytest.approx(2.0, abs=0.05)  # measured ~2.0 s (COM_DISARM_LAND 2)


def test_offboard_loss_action_land():
    with px4_sim(params={"COM_OBL_RC_ACT": 4}) as s:
        airborne(s, 3.0)
        t_stop = s.t
        s.fly(None)
        t = s.run_until(lambda s: s.sitl.ap.custom_mode == AUTO_LAND, 3.0, "AUTO.LAND") - t_stop
        assert 1.0 <= t <= 1.3  # measured 1.21 s and 1.26 s


def test_offboard_loss_action_hold_flips_back_to_offboard_with_the_next_setpoint():
    with px4_sim(params={"COM_OBL_RC_ACT": 5}) as s:
        airborne(s, 3.0)
        s.fly(None)
        t_slow = s.t
        modes: list[int] = []
        fails_at: list[float] = []
        for _ in range(5):  # 0.8 Hz: 1.25 s gaps
            s.sitl.ap.attitude_target(7, q_euler_deg(), [0.0, 0.0, 0.0], 0.49)
            for _ in range(125):
                s.run(0.01)
                if not modes or modes[-1] != s.sitl.ap.custom_mode:
                    modes.append(s.sitl.ap.custom_mode)
                    if modes[-1] == AUTO_LOITER:
                        fails_at.append(s.t)
        # measured: "Failsafe activated" 1.06 s after the slow-down, then Hold ~0.25 s in every gap and
        # OFFBOARD again at the next setpoint, with no mode command
        assert fails_at[0] - t_slow == pytest.approx(1.06, abs=0.1)
        assert modes[:4] == [OFFBOARD, AUTO_LOITER, OFFBOARD, AUTO_LOITER]
        assert len(fails_at) >= 4
        assert s.sitl.ap.px4_mode == OFFBOARD  # the user-intended mode stays OFFBOARD


# --- over UDP: identity, streams, STATUSTEXT, origin and home, parameters -----------------------------
def vehicle_time_window(c: Any, seconds: float, timeout: float = 60.0) -> dict[str, int]:
    """Count the vehicle's messages by type over ``seconds`` of its own time (ATTITUDE's time_boot_ms)."""
    counts: dict[str, int] = {}
    t0 = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != 1:
            continue
        kind = m.get_type()
        if kind == "ATTITUDE":
            if t0 is None:
                t0 = m.time_boot_ms
            elif m.time_boot_ms - t0 >= seconds * 1000:
                return counts
        if t0 is not None:
            counts[kind] = counts.get(kind, 0) + 1
    pytest.fail("the window did not end")


def test_heartbeat_and_the_onboard_streams_from_boot(sitl_factory, mav_client):
    s = sitl_factory("--autopilot", "px4", "--speedup", "2")
    c = mav_client(s.port)
    hb = recv(c, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
    # measured: type 2, autopilot 12, base_mode 29, custom_mode 0x03040000, UNINIT, MAVLink 3
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (2, 12, 29, AUTO_LOITER)
    assert hb.mavlink_version == 3
    assert hb.system_status in (ML.MAV_STATE_UNINIT, ML.MAV_STATE_STANDBY)
    counts = vehicle_time_window(c, 5.0)
    # measured over 5 s, in Hz, with nothing asked for
    measured = {"LOCAL_POSITION_NED": 29.8, "ATTITUDE": 91, "ATTITUDE_QUATERNION": 45.6,
                "ATTITUDE_TARGET": 9.8, "GLOBAL_POSITION_INT": 34.6, "SYS_STATUS": 4.8,
                "EXTENDED_SYS_STATE": 4.8, "VFR_HUD": 9.8}
    for kind, hz in measured.items():
        assert counts.get(kind, 0) / 5.0 == pytest.approx(hz, rel=0.15), (kind, counts)
    assert 4 <= counts.get("HEARTBEAT", 0) <= 6
    assert 1 <= counts.get("HOME_POSITION", 0) <= 3  # 0.4 Hz
    assert "GPS_GLOBAL_ORIGIN" not in counts  # measured: none in a 5 s window after connecting


def test_origin_and_home_timings_and_requests(sitl_factory, mav_client):
    s = sitl_factory("--autopilot", "px4", "--speedup", "2")
    c = mav_client(s.port)
    recv(c, "ATTITUDE", 20.0, lambda m: m.time_boot_ms > 2500)  # home is set ~2.17 s after boot
    assert command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == 0
    origin = recv(c, "GPS_GLOBAL_ORIGIN")
    assert origin.time_usec == pytest.approx(768_000, abs=20_000)  # measured: set 0.77 s after boot
    assert command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = recv(c, "HOME_POSITION")
    assert home.time_usec == pytest.approx(2_170_000, abs=30_000)  # measured: ~2.17 s after boot
    # the default home is PX4 SITL's (measured HOME_POSITION lat 47.3977379, lon 8.5455963)
    assert home.latitude == pytest.approx(473977379, abs=2)
    assert home.longitude == pytest.approx(85455963, abs=2)


def test_set_mode_by_command_and_by_set_mode_in_px4_encoding(sitl_factory, mav_client):
    s = sitl_factory("--autopilot", "px4", "--speedup", "2")
    c = mav_client(s.port)
    # MAV_CMD_DO_SET_MODE(base 1 = custom mode enabled, main 6 = OFFBOARD): measured ACCEPTED
    assert command(c, ML.MAV_CMD_DO_SET_MODE, 1, 6) == 0
    recv(c, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode == OFFBOARD)
    # main 4 = AUTO, sub 3 = LOITER, and SET_MODE with the whole custom_mode
    assert command(c, ML.MAV_CMD_DO_SET_MODE, 1, 4, 3) == 0
    recv(c, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode == AUTO_LOITER)
    c.mav.set_mode_send(1, 1, POSCTL)
    recv(c, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode == POSCTL)


def test_statustext_only_after_a_gcs_heartbeat(sitl_factory):
    s = sitl_factory("--autopilot", "px4", "--speedup", "2")
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.port}", source_system=2, source_component=191)
    try:
        def arm_attempt() -> tuple[int, list[str]]:
            """An arm in OFFBOARD without a stream (refused with a STATUSTEXT) and the texts that came
            until 0.5 s of vehicle time after its COMMAND_ACK."""
            c.mav.command_long_send(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            texts: list[str] = []
            result = t_end = None
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                m = c.recv_match(type=["STATUSTEXT", "COMMAND_ACK", "ATTITUDE"], blocking=True, timeout=0.5)
                if m is None:
                    continue
                if m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
                elif m.get_type() == "COMMAND_ACK" and m.command == ML.MAV_CMD_COMPONENT_ARM_DISARM:
                    result = int(m.result)
                elif m.get_type() == "ATTITUDE" and result is not None:
                    if t_end is None:
                        t_end = m.time_boot_ms + 500
                    elif m.time_boot_ms >= t_end:
                        return result, texts
            pytest.fail("no COMMAND_ACK")

        c.mav.heartbeat_send(ML.MAV_TYPE_ONBOARD_CONTROLLER, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        recv(c, "HEARTBEAT", 10.0, lambda m: m.autopilot == 12)
        recv(c, "ATTITUDE", 20.0, lambda m: m.time_boot_ms > 5000)  # past "Ready for takeoff!"
        c.mav.command_long_send(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        recv(c, "COMMAND_ACK", cond=lambda m: m.command == ML.MAV_CMD_DO_SET_MODE)
        # HEARTBEAT type ONBOARD_CONTROLLER (18): measured 0 STATUSTEXT
        result, texts = arm_attempt()
        assert result == TEMPORARILY_REJECTED and texts == []
        # type GCS (6): the texts come
        c.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        recv(c, "ATTITUDE")
        result, texts = arm_attempt()
        assert result == TEMPORARILY_REJECTED
        assert any(t.startswith("Arming denied: Resolve system health") for t in texts)
    finally:
        c.close()


def test_int32_parameters_are_sent_and_set_byte_wise(sitl_factory, mav_client):
    s = sitl_factory("--autopilot", "px4", "--speedup", "2")
    c = mav_client(s.port)
    c.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
    v = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert v.param_type == ML.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 0  # read back 0 (Position)
    c.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    v = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert v.param_value == pytest.approx(1.0) and v.param_type == ML.MAV_PARAM_TYPE_REAL32
    four = struct.unpack("<f", struct.pack("<i", 4))[0]
    c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", four, ML.MAV_PARAM_TYPE_INT32)
    v = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 4
    assert not math.isnan(v.param_value)


@pytest.mark.parametrize(("roll", "pitch", "axis", "measured"), [(0, -10, 0, 1.49), (10, 0, 1, 1.45)],
                         ids=["pitch-10-north", "roll+10-east"])
def test_a_10_deg_tilt_for_2_s_gives_the_measured_speed(roll, pitch, axis, measured):
    with px4_sim() as s:
        airborne(s, 3.0)
        v0 = s.reported().v_ned.copy()
        # q body FRD -> NED: nose down = north, right wing down = east; thrust compensated for the tilt
        s.fly(q_euler_deg(roll=roll, pitch=pitch), 0.49 / math.cos(math.radians(10)))
        s.run(2.0)
        dv = s.reported().v_ned - v0
        assert dv[axis] == pytest.approx(measured, abs=0.2)  # measured: 1.49 m/s north, 1.45 m/s east
        assert abs(dv[1 - axis]) < 0.1


def test_the_npz_truth_log_keeps_a_whole_px4_custom_mode(tmp_path: Any) -> None:
    """PX4's custom_mode needs 32 bits (AUTO.LOITER is 0x03040000 in the measured heartbeat,
    px4-notes.md): the NPZ log's ``mode`` column holds it whole, as the CSV log does."""
    import numpy as np

    from sitl.groundtruth import GroundTruthLog

    log = GroundTruthLog(tmp_path / "truth.npz")
    z3, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    for mode in (0x03040000, 0x00060000):
        log.state(0.0, z3, z3, q, z3, q, 0.0, mode, False, True)
    log.close()
    assert np.load(tmp_path / "truth.npz")["mode"].tolist() == [0x03040000, 0x00060000]
