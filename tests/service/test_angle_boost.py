"""Angle-boost compensation at the SET_ATTITUDE_TARGET boundary, checked by hand and against the
SITL's model of ArduCopter's ``get_throttle_boosted`` (an independent implementation)."""

from __future__ import annotations

import asyncio
import math
import socket
from typing import Any

import pytest
from pymavlink import mavutil

from mavguide.service.config import LinkConfig, VehicleConfig
from mavguide.service.link import Link, cos_tilt, thrust_for_angle_boost

ml = mavutil.mavlink


def q_roll(deg: float) -> tuple[float, float, float, float]:
    h = math.radians(deg) / 2
    return (math.cos(h), math.sin(h), 0.0, 0.0)


def q_roll_pitch(roll_deg: float, pitch_deg: float) -> tuple[float, float, float, float]:
    """q = q_pitch * q_roll (ZYX with yaw 0), multiplied out by hand."""
    cr, sr = math.cos(math.radians(roll_deg) / 2), math.sin(math.radians(roll_deg) / 2)
    cp, sp = math.cos(math.radians(pitch_deg) / 2), math.sin(math.radians(pitch_deg) / 2)
    return (cp * cr, cp * sr, sp * cr, -sp * sr)


def test_cos_tilt_by_hand() -> None:
    assert cos_tilt((1.0, 0.0, 0.0, 0.0)) == pytest.approx(1.0)
    assert cos_tilt(q_roll(60.0)) == pytest.approx(0.5)
    assert cos_tilt((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))) == pytest.approx(1.0)  # yaw 90
    # roll 30 then pitch 20: body down makes cos(30) cos(20) with NED down
    expected = math.cos(math.radians(30)) * math.cos(math.radians(20))
    assert cos_tilt(q_roll_pitch(30.0, 20.0)) == pytest.approx(expected)
    assert cos_tilt(tuple(2.0 * c for c in q_roll(60.0))) == pytest.approx(0.5)  # any norm


def test_thrust_sent_by_hand() -> None:
    assert thrust_for_angle_boost(0.4, q_roll(0.0)) == pytest.approx(0.4)
    assert thrust_for_angle_boost(0.4, q_roll(60.0)) == pytest.approx(0.2)
    assert thrust_for_angle_boost(0.5, q_roll(89.0)) == pytest.approx(0.05)     # cos clamped at 0.1
    assert thrust_for_angle_boost(1.3, q_roll(0.0)) == 1.0


@pytest.mark.parametrize("tilt_deg", [0.0, 10.0, 25.0, 45.0, 60.0])
def test_the_vehicle_then_applies_the_wanted_thrust(tilt_deg: float) -> None:
    from sitl.autopilot import angle_boost  # the SITL's model of ArduCopter's get_throttle_boosted

    q = q_roll_pitch(tilt_deg * 0.6, tilt_deg * 0.8)
    c = math.cos(math.radians(tilt_deg * 0.6)) * math.cos(math.radians(tilt_deg * 0.8))
    assert angle_boost(thrust_for_angle_boost(0.45, q), c) == pytest.approx(0.45)


def test_yaml_on_off_are_read_as_the_words() -> None:
    assert VehicleConfig.model_validate({"angle_boost": False}).angle_boost == "off"
    assert VehicleConfig.model_validate({"angle_boost": True}).angle_boost == "on"
    assert VehicleConfig().angle_boost == "auto"


def _param(value: float) -> Any:
    enc = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    raw = enc.param_value_encode(b"ATC_ANGLE_BOOST", value, 2, 1, 0).pack(enc)
    return ml.MAVLink(None).decode(bytearray(raw))


def test_auto_follows_the_vehicle_parameter() -> None:
    lines: list[str] = []
    link = Link(LinkConfig(), lambda m, t: None, out=lines.append, angle_boost="auto")
    assert not link.boost_compensated                 # unknown: thrust as is
    link._dispatch(_param(1.0), 0.0)
    assert link.boost_compensated and "ATC_ANGLE_BOOST = 1: thrust sent x cos(tilt)" in lines[-1]
    link._dispatch(_param(0.0), 0.0)
    assert not link.boost_compensated and "as is" in lines[-1]
    for mode, expected in (("on", True), ("off", False)):
        fixed = Link(LinkConfig(), lambda m, t: None, out=lines.append, angle_boost=mode)  # type: ignore[arg-type]
        fixed._dispatch(_param(0.0 if expected else 1.0), 0.0)
        assert fixed.boost_compensated == expected


async def _sent_thrust(mode: str) -> float:
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.settimeout(2.0)
    link = Link(LinkConfig(connection=f"udpout:127.0.0.1:{veh.getsockname()[1]}"), lambda m, t: None,
                out=lambda s: None, angle_boost=mode)  # type: ignore[arg-type]
    link.open()
    try:
        link.send_attitude_target(1000, q_roll(60.0), 0.4)
        parser = ml.MAVLink(None)
        while True:
            for m in parser.parse_buffer(veh.recv(4096)) or []:
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    return float(m.thrust)
    finally:
        link.close()
        veh.close()


def test_the_thrust_on_the_wire() -> None:
    assert asyncio.run(_sent_thrust("on")) == pytest.approx(0.2, abs=1e-6)
    assert asyncio.run(_sent_thrust("off")) == pytest.approx(0.4, abs=1e-6)
