"""The autopilot adapters (mavguide.service.autopilot) against the autopilots' own numbers.

PX4's values are the ones measured on PX4 SITL with SIH (px4-notes.md of issue 15, docs/px4.md):
the boot heartbeat's custom_mode 0x03040000 is AUTO.LOITER (Hold), OFFBOARD is entered with
MAV_CMD_DO_SET_MODE(base 1, main 6), thrust 1.5 is passed to the motors unclamped and -0.5 is read
as 0.5 (so the companion clamps), attitude + thrust is type_mask 0x07. ArduCopter's are its mode.h
numbers (GUIDED_NOGPS 20, LAND 9, RTL 6), as the real ArduCopter SITL reports them.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavguide.config import ConfigError
from mavguide.service.autopilot import (
    ArduPilotAdapter,
    Px4Adapter,
    make_adapter,
    reads_angle_boost,
    recognise,
)
from mavguide.service.config import MissionConfig, ServiceConfig, load_service_config
from mavguide.service.plan import Refused

# measured on PX4 SITL with SIH: HEARTBEAT.custom_mode at boot, disarmed in Hold
PX4_BOOT_CUSTOM_MODE_AUTO_LOITER = 0x03040000
# PX4's px4_custom_mode.h: main mode in byte 2, sub mode in byte 3 (AUTO 4: LOITER 3, RTL 5, LAND 6)
PX4_OFFBOARD = 0x00060000
PX4_AUTO_RTL = 0x05040000
PX4_AUTO_LAND = 0x06040000
PX4_POSCTL = 0x00030000


def _cfg(**sections: dict[str, Any]) -> ServiceConfig:
    return ServiceConfig(mission=MissionConfig(file="m.waypoints"), **sections)


class RecordingLink:
    """What an adapter asks of the link: parameter reads (answered from ``params``) and setpoints."""

    def __init__(self, params: dict[str, float] | None = None) -> None:
        self.params = params or {}
        self.reads: list[str] = []
        self.sent: list[tuple[str, int, tuple[float, ...], float, int | None]] = []
        self.angle_boost = "auto"

    async def read_param(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float | None:
        self.reads.append(name)
        return self.params.get(name)

    def send_attitude_target(self, time_boot_ms: int, q: Any, thrust: float) -> bool:
        self.sent.append(("boost-aware", time_boot_ms, tuple(q), thrust, None))
        return True

    def send_attitude_target_as_is(self, time_boot_ms: int, q: Any, thrust: float,
                                   type_mask: int = 7) -> bool:
        self.sent.append(("as-is", time_boot_ms, tuple(q), thrust, type_mask))
        return True


def test_px4_mode_numbers_are_the_measured_ones() -> None:
    ap = Px4Adapter(_cfg())
    assert ap.mode_name(PX4_BOOT_CUSTOM_MODE_AUTO_LOITER) == "AUTO.LOITER"
    assert ap.guided_mode == PX4_OFFBOARD and ap.mode_name(PX4_OFFBOARD) == "OFFBOARD"
    assert ap.failsafe_mode == PX4_AUTO_LAND and ap.mode_name(PX4_AUTO_LAND) == "AUTO.LAND"  # mode LAND
    assert ap.handover_mode("land") == PX4_AUTO_LAND
    assert ap.handover_mode("rtl") == PX4_AUTO_RTL and ap.mode_name(PX4_AUTO_RTL) == "AUTO.RTL"
    assert ap.exit_hold_mode == PX4_BOOT_CUSTOM_MODE_AUTO_LOITER
    assert ap.mode_name(PX4_POSCTL) == "POSCTL"
    assert ap.mode_name(0x1234) == "mode 0x00001234"           # not PX4's encoding: said as a number


def test_px4_set_mode_is_do_set_mode_with_base_main_sub() -> None:
    ap = Px4Adapter(_cfg())
    # measured: MAV_CMD_DO_SET_MODE(base=1, custom main=6) enters OFFBOARD
    assert ap.set_mode_params(PX4_OFFBOARD) == (1.0, 6.0, 0.0)
    assert ap.set_mode_params(PX4_BOOT_CUSTOM_MODE_AUTO_LOITER) == (1.0, 4.0, 3.0)
    assert ap.set_mode_params(PX4_AUTO_LAND) == (1.0, 4.0, 6.0)


@pytest.mark.parametrize(("mode", "expected"), [("LAND", PX4_AUTO_LAND), ("RTL", PX4_AUTO_RTL),
                                                ("LOITER", PX4_BOOT_CUSTOM_MODE_AUTO_LOITER)])
def test_px4_failsafe_modes(mode: str, expected: int) -> None:
    assert Px4Adapter(_cfg(failsafe={"mode": mode})).failsafe_mode == expected


def test_brake_has_no_px4_equivalent_a_config_error(tmp_path: Path) -> None:
    (tmp_path / "m.waypoints").write_text("QGC WPL 110\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("mission: {file: m.waypoints}\nvehicle: {autopilot: px4}\nfailsafe: {mode: BRAKE}\n")
    with pytest.raises(ConfigError, match="BRAKE has no PX4 equivalent"):
        load_service_config(cfg)
    # auto and a PX4 heartbeat: refused when the adapter is made, with the same reason
    brake = _cfg(failsafe={"mode": "BRAKE"})
    with pytest.raises(Refused, match="BRAKE has no PX4 equivalent.*set failsafe.mode to LAND, LOITER"):
        make_adapter(recognise(brake, 12), brake)


def test_px4_config_refuses_ardupilot_only_settings() -> None:
    with pytest.raises(ValueError, match="GUID_OPTIONS"):
        _cfg(vehicle={"autopilot": "px4"}, behaviour={"set_guid_options": True})
    with pytest.raises(ValueError, match="ATC_ANGLE_BOOST"):
        _cfg(vehicle={"autopilot": "px4", "angle_boost": "on"})


def test_px4_thrust_is_clamped_normalized_thrust_with_type_mask_7() -> None:
    ap, link = Px4Adapter(_cfg()), RecordingLink()
    q = (1.0, 0.0, 0.0, 0.0)
    for t in (1.5, -0.5, 0.49, float("nan")):
        ap.send_setpoint(link, 100, q, t)   # type: ignore[arg-type]
    assert [s[3] for s in link.sent] == [1.0, 0.0, 0.49, 0.0]
    assert {s[0] for s in link.sent} == {"as-is"} and {s[4] for s in link.sent} == {0x07}
    ap.attach(link)   # type: ignore[arg-type]
    assert link.angle_boost == "off"     # no ATC_ANGLE_BOOST reads on PX4


def test_ardupilot_modes_and_thrust_are_unchanged() -> None:
    ap = ArduPilotAdapter(_cfg())
    assert (ap.guided_mode, ap.failsafe_mode) == (20, 9)            # GUIDED_NOGPS, LAND
    assert (ap.handover_mode("land"), ap.handover_mode("rtl")) == (9, 6)
    assert ap.set_mode_params(20) == (1.0, 20.0, 0.0)
    assert ap.mode_name(20) == "GUIDED_NOGPS" and ap.exit_hold_mode is None
    guided_brake = _cfg(behaviour={"mode": "GUIDED"}, failsafe={"mode": "BRAKE"})
    gb = ArduPilotAdapter(guided_brake)
    assert (gb.guided_mode, gb.failsafe_mode) == (4, 17)
    link = RecordingLink()
    ap.send_setpoint(link, 5, (1.0, 0.0, 0.0, 0.0), 0.4)   # type: ignore[arg-type]
    assert link.sent[0][0] == "boost-aware"                      # the link's angle-boost handling


def test_the_autopilot_is_recognised_from_the_heartbeat_or_refused() -> None:
    assert recognise(_cfg(), 12) == "px4" and recognise(_cfg(), 3) == "ardupilot"
    with pytest.raises(Refused, match="autopilot 0, neither ArduPilot"):
        recognise(_cfg(), 0)
    with pytest.raises(Refused, match="vehicle.autopilot is px4 but the vehicle's HEARTBEAT says ardupilot"):
        recognise(_cfg(vehicle={"autopilot": "px4"}), 3)
    with pytest.raises(Refused, match="vehicle.autopilot is ardupilot but the vehicle's HEARTBEAT says px4"):
        recognise(_cfg(vehicle={"autopilot": "ardupilot"}), 12)
    assert recognise(_cfg(vehicle={"autopilot": "px4"}), 0) == "px4"   # a generic heartbeat: as configured


def test_px4_preflight_reads_no_ardupilot_parameters() -> None:
    lines: list[str] = []
    link = RecordingLink({"MPC_THR_HOVER": 0.5})
    pre = asyncio.run(Px4Adapter(_cfg()).preflight(link, lines.append))   # type: ignore[arg-type]
    assert link.reads == ["MPC_THR_HOVER"] and pre.writes == ()
    assert pre.hover_throttle == 0.5 and "measures the true one" in lines[0]
    # none answered: a first guess, learnt in the climb
    pre = asyncio.run(Px4Adapter(_cfg()).preflight(RecordingLink(), lines.append))   # type: ignore[arg-type]
    assert pre.hover_throttle == 0.5 and "a first guess" in lines[-2]
    given = _cfg(vehicle={"hover_throttle": 0.49, "angle_max_deg": 25})
    link = RecordingLink({"MPC_THR_HOVER": 0.5})
    pre = asyncio.run(Px4Adapter(given).preflight(link, lines.append))   # type: ignore[arg-type]
    assert (pre.hover_throttle, pre.angle_max_deg, link.reads) == (0.49, 25.0, [])


def test_ardupilot_preflight_reads_guid_options_and_mot_thst_hover() -> None:
    lines: list[str] = []
    link = RecordingLink({"GUID_OPTIONS": 0.0, "MOT_THST_HOVER": 0.39, "ANGLE_MAX": 3000.0})
    pre = asyncio.run(ArduPilotAdapter(_cfg(behaviour={"set_guid_options": True})).preflight(
        link, lines.append))   # type: ignore[arg-type]
    assert link.reads == ["GUID_OPTIONS", "MOT_THST_HOVER", "ANGLE_MAX"]
    assert (pre.hover_throttle, pre.angle_max_deg) == (0.39, 30.0)
    assert [(w.name, w.value) for w in pre.writes] == [("GUID_OPTIONS", 8.0)]
    with pytest.raises(Refused, match="GUID_OPTIONS is 0"):
        asyncio.run(ArduPilotAdapter(_cfg()).preflight(link, lines.append))   # type: ignore[arg-type]


def test_px4_plans_with_the_home_where_it_rests() -> None:
    """Measured on PX4 SITL with SIH: before arming HOME_POSITION said 584.007 m with the EKF origin at
    584.425 m and the vehicle resting at z 0.132; at arming PX4 moved its home to 584.293 m (= 584.425 -
    0.132). On the ground the PX4 adapter plans with that home; ArduPilot's home is taken as it is."""
    home, origin = (-35.3632648, 149.1652359, 584.007), (-35.3632638, 149.1652396, 584.425)
    p = np.array([-0.03, -0.01, 0.132])
    px4 = Px4Adapter(_cfg())
    assert px4.home_for_plan(home, origin, p, True) == (home[0], home[1], pytest.approx(584.293))
    assert px4.home_for_plan(home, origin, p, None) == home        # not known to be on the ground
    assert px4.home_for_plan(None, origin, p, True) is None
    assert ArduPilotAdapter(_cfg()).home_for_plan(home, origin, p, True) == home


def test_only_ardupilot_vehicles_are_asked_for_atc_angle_boost() -> None:
    assert reads_angle_boost(_cfg(), 3) and not reads_angle_boost(_cfg(), 12)
    assert not reads_angle_boost(_cfg(vehicle={"autopilot": "px4"}), 3)
    assert reads_angle_boost(_cfg(vehicle={"autopilot": "ardupilot"}), 12)


def test_a_px4_mission_gets_the_vehicle_home_as_its_item_0() -> None:
    """PX4's mission has no home item (measured on PX4 SITL with SIH: the paper mission's 4 waypoints
    uploaded, 4 downloaded, seq 0 = w1 at -35.3632519, 149.1652410, frame 6); ArduPilot's item 0 is its
    home and stays as it is."""
    from mavguide.files.vehicle_items import VehicleItem, VehicleMission

    wps = tuple(VehicleItem(i, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, lat, 1491652410, 1.0)
                for i, lat in enumerate((-353632519, -353631483, -353631483, -353632519)))
    plan = VehicleMission(wps)
    home = (-35.363261, 149.165230, 584.0)
    got = Px4Adapter(_cfg()).vehicle_plan(plan, home)
    assert [it.seq for it in got.items] == [0, 1, 2, 3, 4]
    assert (got.items[0].frame, got.items[0].command, got.items[0].x, got.items[0].y, got.items[0].z) == (
        0, 16, -353632610, 1491652300, 584.0)
    assert [it.x for it in got.items[1:]] == [it.x for it in wps]
    assert ArduPilotAdapter(_cfg()).vehicle_plan(plan, home) is plan
    with pytest.raises(Refused, match="needs its home"):
        Px4Adapter(_cfg()).vehicle_plan(plan, None)
