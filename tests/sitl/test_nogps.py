"""``mavguide-sitl --no-gps``: an indoor vehicle on external navigation, over UDP (issue 11, part 3).

Expected behaviour from ArduPilot's documentation and code: without GPS the EKF has no origin until
a ground station sends SET_GPS_GLOBAL_ORIGIN (docs: "Without GPS it must be set with
SET_GPS_GLOBAL_ORIGIN"); LOCAL_POSITION_NED flows around the local origin; GLOBAL_POSITION_INT is
sent with the unset location (GCS_Common.cpp: "we send stale data"), no GPS_GLOBAL_ORIGIN and no
HOME_POSITION until the origin exists; ArduCopter refuses the modes that need a position ("Mode
change to GUIDED failed: requires position", MAV_RESULT_FAILED) and allows GUIDED_NOGPS, STABILIZE
and LAND; home is set once the AHRS has a location, and by MAV_CMD_DO_SET_HOME.
"""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from test_protocol import (
    BRAKE,
    FAST,
    GUIDED,
    GUIDED_NOGPS,
    LAND,
    LOITER,
    RTL,
    STABILIZE,
    arm,
    command,
    recv,
    set_mode,
)
from test_realism_link import vehicle_messages

ML = mavutil.mavlink
pytestmark = pytest.mark.e2e

NO_GPS = (*FAST, "--no-gps", "--speedup", "4")
# the example of ArduPilot's non-GPS guide (ardupilot-notes 3.2): lat, lon * 1e7, alt mm AMSL
ORIGIN = (-353621474, 1491651746, 600000)


def wait_local_position(c):
    return recv(c, "LOCAL_POSITION_NED", 20)


def set_origin(c, lat: int, lon: int, alt_mm: int) -> None:
    c.mav.set_gps_global_origin_send(c.target_system, lat, lon, alt_mm, 0)


def request_origin(c) -> int:
    return command(c, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)


def test_local_position_flows_with_no_origin_no_home_and_no_gps(sitl_factory, mav_client):
    s = sitl_factory(*NO_GPS)
    c = mav_client(s.port)
    lpn = wait_local_position(c)
    assert math.hypot(lpn.x, lpn.y) < 0.1  # around the local origin, where the vehicle started
    gpi = recv(c, "GLOBAL_POSITION_INT")
    assert (gpi.lat, gpi.lon) == (0, 0)  # the unset location, as ArduPilot sends it
    seen = {m.get_type() for m in vehicle_messages(c, 4)}
    assert {"LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"} <= seen
    assert not seen & {"GPS_GLOBAL_ORIGIN", "HOME_POSITION"}, seen
    assert command(c, ML.MAV_CMD_GET_HOME_POSITION) == ML.MAV_RESULT_FAILED
    assert request_origin(c) == ML.MAV_RESULT_FAILED
    assert not recv(c, "SYS_STATUS").onboard_control_sensors_present & ML.MAV_SYS_STATUS_SENSOR_GPS
    out = s.output()
    assert "EKF3 IMU0 is using external nav data" in out and "origin set" not in out


def test_gps_modes_are_refused_without_an_origin_and_guided_nogps_flies(sitl_factory, mav_client):
    s = sitl_factory(*NO_GPS)
    c = mav_client(s.port)
    wait_local_position(c)
    for mode in (GUIDED, LOITER, RTL, BRAKE):
        assert set_mode(c, mode) == ML.MAV_RESULT_FAILED, mode
    text = recv(c, "STATUSTEXT", cond=lambda m: "failed" in m.text).text
    assert "Mode change to" in text and "requires position" in text
    for mode in (STABILIZE, LAND, GUIDED_NOGPS):
        assert set_mode(c, mode) == ML.MAV_RESULT_ACCEPTED, mode
    # the arming checks do not ask for GPS
    assert arm(c) == ML.MAV_RESULT_ACCEPTED
    assert recv(c, "HEARTBEAT", cond=lambda m: m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)
    assert "Arming motors" in s.output()


def test_set_gps_global_origin_announces_origin_and_home_then_guided_is_allowed(sitl_factory, mav_client):
    s = sitl_factory(*NO_GPS)
    c = mav_client(s.port)
    lpn = wait_local_position(c)
    set_origin(c, *ORIGIN)
    o = recv(c, "GPS_GLOBAL_ORIGIN", 10)
    assert (o.latitude, o.longitude, o.altitude) == ORIGIN
    home = recv(c, "HOME_POSITION", 10)
    # home where the vehicle is: at the local position around the new origin (1e-7 deg ~ 1.1 cm)
    assert home.x == pytest.approx(lpn.x, abs=0.05) and home.y == pytest.approx(lpn.y, abs=0.05)
    assert home.latitude == pytest.approx(ORIGIN[0] + lpn.x / 0.0111, abs=10)
    gpi = recv(c, "GLOBAL_POSITION_INT", cond=lambda m: m.lat != 0)
    assert gpi.lat == pytest.approx(ORIGIN[0], abs=20) and gpi.lon == pytest.approx(ORIGIN[1], abs=20)
    assert "EKF3 IMU0 origin set" in s.output()
    assert set_mode(c, GUIDED) == ML.MAV_RESULT_ACCEPTED
    # the origin is set once: a second one changes nothing
    set_origin(c, ORIGIN[0] + 100000, ORIGIN[1], ORIGIN[2])
    assert request_origin(c) == ML.MAV_RESULT_ACCEPTED
    assert recv(c, "GPS_GLOBAL_ORIGIN").latitude == ORIGIN[0]


def test_do_set_home_needs_the_origin_then_moves_home(sitl_factory, mav_client):
    s = sitl_factory(*NO_GPS)
    c = mav_client(s.port)
    wait_local_position(c)
    lat, lon, alt = -35.3620, 149.1650, 605.0
    assert command(c, ML.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, alt) == ML.MAV_RESULT_FAILED
    set_origin(c, *ORIGIN)
    recv(c, "GPS_GLOBAL_ORIGIN", 10)
    assert command(c, ML.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, alt) == ML.MAV_RESULT_ACCEPTED
    # COMMAND_LONG carries degrees as float32: 4e-6 deg of latitude, 1.5e-5 of longitude apart here
    home = recv(c, "HOME_POSITION", cond=lambda m: abs(m.latitude - lat * 1e7) < 40)
    assert home.longitude == pytest.approx(lon * 1e7, abs=160)
    assert home.altitude == pytest.approx(alt * 1e3, abs=5)


def test_a_gps_vehicle_ignores_set_gps_global_origin(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4", "--origin-offset", "0,0,0")
    c = mav_client(s.port)
    recv(c, "LOCAL_POSITION_NED", 20)
    first = recv(c, "GPS_GLOBAL_ORIGIN", 10)
    set_origin(c, *ORIGIN)
    assert request_origin(c) == ML.MAV_RESULT_ACCEPTED
    assert recv(c, "GPS_GLOBAL_ORIGIN").latitude == first.latitude != ORIGIN[0]
