"""What differs between the autopilots the service flies: one small adapter per autopilot.

The controller (:mod:`mavguide.service.controller`) speaks to the vehicle through an
:class:`AutopilotAdapter` for everything autopilot-specific: the mode numbers (the guided / offboard
mode, the failsafe mode, the LAND / RTL hand-over) and how a mode is commanded, the mode names in
messages, the parameters read before flight (the hover throttle, the lean-angle limit, the settings
that must be right), how the thrust goes on the wire, and what arming needs.

* :class:`ArduPilotAdapter`: ArduCopter (HEARTBEAT.autopilot 3). GUIDED / GUIDED_NOGPS with
  GUID_OPTIONS bit 3 (thrust as thrust), MOT_THST_HOVER, ANGLE_MAX / ATC_ANGLE_MAX, the angle boost
  of :mod:`mavguide.service.link`, custom_mode = the Copter mode number.
* :class:`Px4Adapter`: PX4 (HEARTBEAT.autopilot 12), measured on PX4 SITL with SIH (docs/px4.md):
  OFFBOARD, custom_mode = main mode << 16 | sub mode << 24 commanded by MAV_CMD_DO_SET_MODE(base mode
  with CUSTOM_MODE_ENABLED, main, sub); thrust normalized collective thrust clamped to [0, 1] here
  (PX4 does not clamp it) with no hover rescaling and no angle boost; no MOT_THST_HOVER: the hover
  thrust is vehicle.hover_throttle, else MPC_THR_HOVER (or 0.5) as a first guess that the take-off's
  climb measures (``Service._use_learnt_hover``); the setpoint stream must run before arming in
  OFFBOARD (PX4 refuses to arm there without a setpoint younger than COM_OF_LOSS_T, 1 s); on the
  ground the plan's home is where the vehicle rests (PX4 moves its home there when it arms).

Adapters do no I/O of their own except through the :class:`Link` they are handed, and hold no state
that changes in flight.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from mavguide.files.vehicle_items import VehicleMission, with_home_item
from mavguide.service.config import (
    COPTER_MODES,
    PX4_FAILSAFE_MODES,
    ServiceConfig,
    mode_name,
    px4_config_problem,
)
from mavguide.service.link import ATTITUDE_THRUST_MASK, Link, mavlink
from mavguide.service.plan import Refused

AutopilotName = Literal["ardupilot", "px4"]
LatLonAlt = tuple[float, float, float]       # degrees, degrees, metres AMSL
Printer = Callable[[str], None]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
AUTOPILOT_IDS: dict[int, AutopilotName] = {MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", MAV_AUTOPILOT_PX4: "px4"}

LINK_RETRIES = 10           # 1 s tries of a parameter read/write or command: a lossy radio loses some
GUID_OPTIONS_THRUST_AS_THRUST = 8

# PX4's main and sub modes (src/modules/commander/px4_custom_mode.h)
PX4_MAIN_MODES: dict[int, str] = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                                  7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB_MODES: dict[int, str] = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL",
                                      6: "LAND", 8: "FOLLOW_TARGET", 9: "PRECLAND"}
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 4, 6
PX4_SUB_LOITER, PX4_SUB_RTL, PX4_SUB_LAND = 3, 5, 6
#: failsafe.mode -> PX4's AUTO sub mode (BRAKE has no PX4 equivalent: a configuration error)
PX4_FAILSAFE_SUB_MODES = dict(zip(PX4_FAILSAFE_MODES, (PX4_SUB_LAND, PX4_SUB_LOITER, PX4_SUB_RTL),
                                  strict=True))
#: the hover thrust the PX4 take-off starts from when neither vehicle.hover_throttle nor MPC_THR_HOVER
#: (PX4's own default, 0.5) is there; the climb measures the true one
PX4_HOVER_GUESS = 0.5
#: PX4 does not limit the tilt of an OFFBOARD attitude setpoint; the service limits itself to this
#: without vehicle.angle_max_deg (PX4's default MPC_MAN_TILT_MAX, the manual modes' limit)
PX4_DEFAULT_TILT_DEG = 35.0
#: how long an arming refused as TEMPORARILY_REJECTED is retried (PX4's preflight checks settle a
#: few seconds after boot: "Preflight Fail: heading estimate not stable", then "Ready for takeoff!")
PX4_ARM_RETRY_S = 15.0


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: the main mode in bits 16-23, the sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class ParamWrite:
    """A parameter the vehicle needs changed, written only once everything else was checked."""

    name: str
    value: float
    done: str            # printed once confirmed
    failed: str          # the refusal when the vehicle never confirms it


@dataclass(frozen=True)
class Preflight:
    """What the adapter read from the vehicle before planning."""

    hover_throttle: float
    angle_max_deg: float
    writes: tuple[ParamWrite, ...] = ()


class AutopilotAdapter(Protocol):
    """Everything autopilot-specific the service does (module docstring)."""

    name: str                      # for messages: "ArduPilot", "PX4"
    key: AutopilotName
    #: PX4: the setpoint stream must run before (and while) arming and entering the guided mode
    stream_before_arming: bool
    #: seconds an arming answered TEMPORARILY_REJECTED is retried (0: refused at once)
    arm_retry_s: float
    #: the mode handed over to when the run ends hovering (behaviour.exit_when_hovering_s); None: none
    exit_hold_mode: int | None

    @property
    def guided_mode(self) -> int: ...

    @property
    def failsafe_mode(self) -> int: ...

    def handover_mode(self, end: str) -> int:
        """The custom_mode of the end-of-mission hand-over ``end`` ("land" or "rtl")."""
        ...

    def mode_name(self, custom_mode: int) -> str: ...

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE's param1..3 that command ``custom_mode``."""
        ...

    async def preflight(self, link: Link, out: Printer) -> Preflight:
        """Read (and check) the vehicle's parameters; Refused when it cannot be flown so."""
        ...

    def attach(self, link: Link) -> None:
        """Set the link up for this autopilot (thrust handling)."""
        ...

    def send_setpoint(self, link: Link, time_boot_ms: int, q_frd2ned: object, thrust: float) -> bool:
        """One SET_ATTITUDE_TARGET (attitude + thrust) with the thrust as this autopilot reads it."""
        ...

    def home_for_plan(self, home: LatLonAlt | None, origin: LatLonAlt | None, p_ned: Any,
                      landed: bool | None) -> LatLonAlt | None:
        """The vehicle home the plan uses (relative altitudes are above it)."""
        ...

    def vehicle_plan(self, plan: VehicleMission, home: LatLonAlt | None) -> VehicleMission:
        """A downloaded mission as the planner reads it: item 0 the home (ArduPilot's convention)."""
        ...


async def apply_writes(link: Link, writes: tuple[ParamWrite, ...], out: Printer) -> None:
    """The parameter writes of a Preflight, each confirmed, else Refused."""
    for w in writes:
        if not await link.set_param(w.name, w.value, retries=LINK_RETRIES):
            raise Refused(w.failed)
        out(w.done)


class ArduPilotAdapter:
    """ArduCopter: GUIDED / GUIDED_NOGPS, Copter mode numbers, GUID_OPTIONS, MOT_THST_HOVER, ANGLE_MAX."""

    name = "ArduPilot"
    key: AutopilotName = "ardupilot"
    stream_before_arming = False
    arm_retry_s = 0.0
    exit_hold_mode: int | None = None

    def __init__(self, cfg: ServiceConfig) -> None:
        self.cfg = cfg

    @property
    def guided_mode(self) -> int:
        return COPTER_MODES[self.cfg.behaviour.mode]

    @property
    def failsafe_mode(self) -> int:
        return COPTER_MODES[self.cfg.failsafe.mode]

    def handover_mode(self, end: str) -> int:
        return COPTER_MODES["LAND"] if end == "land" else COPTER_MODES["RTL"]

    def mode_name(self, custom_mode: int) -> str:
        return mode_name(custom_mode)

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        return (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0)

    def attach(self, link: Link) -> None:
        return None

    def send_setpoint(self, link: Link, time_boot_ms: int, q_frd2ned: object, thrust: float) -> bool:
        return link.send_attitude_target(time_boot_ms, q_frd2ned, thrust)   # angle boost: link.py

    def home_for_plan(self, home: LatLonAlt | None, origin: LatLonAlt | None, p_ned: Any,
                      landed: bool | None) -> LatLonAlt | None:
        return home

    def vehicle_plan(self, plan: VehicleMission, home: LatLonAlt | None) -> VehicleMission:
        return plan       # item 0 is ArduPilot's home

    async def preflight(self, link: Link, out: Printer) -> Preflight:
        c = self.cfg
        guid = await link.read_param("GUID_OPTIONS", retries=LINK_RETRIES)
        hover_param = await link.read_param("MOT_THST_HOVER", retries=LINK_RETRIES)
        if guid is None:
            raise Refused("cannot read GUID_OPTIONS from the vehicle (no PARAM_VALUE answer)")
        gi = int(guid)
        if not gi & GUID_OPTIONS_THRUST_AS_THRUST and not c.behaviour.set_guid_options:
            raise Refused(
                f"GUID_OPTIONS is {gi}: bit 3 (value 8, thrust as thrust) is not set, so the vehicle "
                f"would read our thrust as a climb rate. Set GUID_OPTIONS={gi | 8} on the vehicle, or "
                f"put 'behaviour: {{set_guid_options: true}}' in the config")
        if c.vehicle.hover_throttle is not None:
            hover = c.vehicle.hover_throttle
        elif hover_param is not None and 0.05 < hover_param < 0.95:
            hover = hover_param
        else:
            raise Refused("no hover throttle: MOT_THST_HOVER unreadable; give vehicle.hover_throttle")
        src = " (MOT_THST_HOVER)" if c.vehicle.hover_throttle is None else ""
        out(f"hover throttle {hover:.3f}{src}")
        angle_max = await self._angle_max_deg(link, out)
        writes: tuple[ParamWrite, ...] = ()
        if not gi & GUID_OPTIONS_THRUST_AS_THRUST:
            failed = f"could not set GUID_OPTIONS to {gi | 8} (no confirmation from the vehicle)"
            writes = (ParamWrite("GUID_OPTIONS", float(gi | 8),
                                 f"GUID_OPTIONS set to {gi | 8} (thrust as thrust)", failed),)
        return Preflight(hover_throttle=hover, angle_max_deg=angle_max, writes=writes)

    async def _angle_max_deg(self, link: Link, out: Printer) -> float:
        """The vehicle's lean-angle limit: vehicle.angle_max_deg, else ANGLE_MAX (centidegrees), else
        ATC_ANGLE_MAX (degrees; ArduPilot 4.7 renamed it), else ArduCopter's default 30 deg, said."""
        given = self.cfg.vehicle.angle_max_deg
        if given is not None:
            out(f"lean-angle limit {given:g} deg (vehicle.angle_max_deg)")
            return float(given)
        v = await link.read_param("ANGLE_MAX", retries=3)
        if v is not None and 100.0 <= v < 9000.0:
            out(f"lean-angle limit {v / 100.0:g} deg (ANGLE_MAX)")
            return v / 100.0
        v = await link.read_param("ATC_ANGLE_MAX", retries=3)
        if v is not None and 1.0 <= v < 90.0:
            out(f"lean-angle limit {v:g} deg (ATC_ANGLE_MAX)")
            return float(v)
        out("WARNING: neither ANGLE_MAX nor ATC_ANGLE_MAX could be read: assuming ArduCopter's default "
            "lean-angle limit of 30 deg; set vehicle.angle_max_deg")
        return 30.0


class Px4Adapter:
    """PX4 in OFFBOARD attitude control, as measured on PX4 SITL with SIH (module docstring)."""

    name = "PX4"
    key: AutopilotName = "px4"
    stream_before_arming = True
    arm_retry_s = PX4_ARM_RETRY_S
    #: the end of the stream would be an offboard loss (NAV_RCL_ACT: AUTO.RTL): Hold instead
    exit_hold_mode: int | None = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER)

    def __init__(self, cfg: ServiceConfig) -> None:
        problem = px4_config_problem(cfg)
        if problem is not None:
            raise Refused(problem)
        self.cfg = cfg

    @property
    def guided_mode(self) -> int:
        return px4_custom_mode(PX4_MAIN_OFFBOARD)

    @property
    def failsafe_mode(self) -> int:
        return px4_custom_mode(PX4_MAIN_AUTO, PX4_FAILSAFE_SUB_MODES[self.cfg.failsafe.mode])

    def handover_mode(self, end: str) -> int:
        return px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND if end == "land" else PX4_SUB_RTL)

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if custom_mode < 0 or custom_mode & 0xFFFF or main not in PX4_MAIN_MODES:
            return f"mode {custom_mode:#010x}" if custom_mode >= 0 else f"mode {custom_mode}"
        if main == PX4_MAIN_AUTO:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
        return PX4_MAIN_MODES[main]

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))

    def attach(self, link: Link) -> None:
        link.angle_boost = "off"    # PX4 neither boosts nor has ATC_ANGLE_BOOST: stop asking for it

    def send_setpoint(self, link: Link, time_boot_ms: int, q_frd2ned: object, thrust: float) -> bool:
        # PX4 passes any thrust to the motors (1.5 saturates them, -0.5 is read as 0.5): clamp here
        t = min(1.0, max(0.0, float(thrust))) if math.isfinite(thrust) else 0.0
        return link.send_attitude_target_as_is(time_boot_ms, q_frd2ned, t, ATTITUDE_THRUST_MASK)

    def home_for_plan(self, home: LatLonAlt | None, origin: LatLonAlt | None, p_ned: Any,
                      landed: bool | None) -> LatLonAlt | None:
        """PX4 moves its home to where it arms. Before, its HOME_POSITION is a preliminary one (measured
        on PX4 SITL with SIH: altitude 584.007 m while the EKF origin's 584.425 m and the resting z
        0.13 m put the ground at 584.29 m, the altitude of the home set at arming). On the ground the
        plan's home altitude is therefore where the vehicle rests: origin altitude - z."""
        if home is None or origin is None or p_ned is None or landed is not True:
            return home
        return (home[0], home[1], round(float(origin[2]) - float(p_ned[2]), 3))

    def vehicle_plan(self, plan: VehicleMission, home: LatLonAlt | None) -> VehicleMission:
        """PX4's mission has no home item (measured on PX4 SITL with SIH: 4 waypoints uploaded, 4
        downloaded, seq 0 the first waypoint): the vehicle's home goes in front as item 0, as the
        mission's home row (:func:`mavguide.files.vehicle_items.with_home_item`)."""
        if home is None:
            raise Refused("a mission from a PX4 vehicle needs its home (no HOME_POSITION): its items are "
                          "placed relative to it")
        return with_home_item(plan, home)

    async def preflight(self, link: Link, out: Printer) -> Preflight:
        v = self.cfg.vehicle
        if v.hover_throttle is not None:
            hover = float(v.hover_throttle)
            out(f"hover thrust {hover:.3f} (vehicle.hover_throttle)")
        else:
            guess = await link.read_param("MPC_THR_HOVER", retries=3)
            if guess is not None and 0.1 <= guess <= 0.8:
                hover, src = float(guess), "MPC_THR_HOVER, PX4's position-mode hover thrust"
            else:
                hover, src = PX4_HOVER_GUESS, "no MPC_THR_HOVER: a first guess"
            out(f"hover thrust: starting from {hover:.3f} ({src}; PX4 does not use it in OFFBOARD): "
                "the take-off's climb measures the true one")
        if v.angle_max_deg is not None:
            tilt = float(v.angle_max_deg)
            out(f"lean-angle limit {tilt:g} deg (vehicle.angle_max_deg)")
        else:
            tilt = PX4_DEFAULT_TILT_DEG
            out(f"lean-angle limit {tilt:g} deg (PX4 does not limit OFFBOARD attitude setpoints: "
                "MPC_MAN_TILT_MAX's default; set vehicle.angle_max_deg)")
        return Preflight(hover_throttle=hover, angle_max_deg=tilt)


def reads_angle_boost(cfg: ServiceConfig, heartbeat_autopilot: int) -> bool:
    """Whether the vehicle of a heartbeat is asked for ArduCopter's ATC_ANGLE_BOOST (vehicle.angle_boost
    auto): not a PX4 one, by the configuration or, with auto, by its heartbeat."""
    if cfg.vehicle.autopilot != "auto":
        return cfg.vehicle.autopilot == "ardupilot"
    return heartbeat_autopilot != MAV_AUTOPILOT_PX4


def make_adapter(key: AutopilotName, cfg: ServiceConfig) -> AutopilotAdapter:
    return Px4Adapter(cfg) if key == "px4" else ArduPilotAdapter(cfg)


def recognise(cfg: ServiceConfig, heartbeat_autopilot: int) -> AutopilotName:
    """The autopilot to fly: vehicle.autopilot, checked against the vehicle's HEARTBEAT.autopilot;
    Refused on a mismatch or, with ``auto``, an autopilot the service does not know."""
    seen = AUTOPILOT_IDS.get(heartbeat_autopilot)
    want = cfg.vehicle.autopilot
    if want == "auto":
        if seen is None:
            raise Refused(f"the vehicle's HEARTBEAT says autopilot {heartbeat_autopilot}, neither ArduPilot "
                          f"(3) nor PX4 (12): set vehicle.autopilot to ardupilot or px4 if it speaks as one")
        return seen
    if seen is not None and seen != want:
        raise Refused(f"vehicle.autopilot is {want} but the vehicle's HEARTBEAT says {seen} (autopilot "
                      f"{heartbeat_autopilot}): set vehicle.autopilot to {seen} or auto")
    return want
