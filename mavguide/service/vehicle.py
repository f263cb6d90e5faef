"""What the service knows about the vehicle, and the phases of one flight.

``VehicleTracker`` folds incoming messages into a ``VehicleState`` snapshot (frozen); it does no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np

from mavguide.frames import FloatArray
from mavguide.service.config import GUIDED_MODES

MAV_MODE_FLAG_SAFETY_ARMED = 128
_AUTOPILOT_TYPES_EXCLUDED = (6, 18)  # MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER
AUTOPILOT_COMPONENT = 1              # MAV_COMP_ID_AUTOPILOT1: the vehicle's state comes from it only


class Phase(StrEnum):
    CONNECTING = "connecting"        # waiting for the vehicle's heartbeat
    PREFLIGHT = "preflight"          # reading parameters, origin, home; planning
    WAITING = "waiting"              # waiting for the pilot to arm / select guided mode
    TAKEOFF = "takeoff"              # armed on the ground: the bounded take-off until airborne
    FLYING = "flying"                # commanding the vehicle (the MPC)
    HOVERING = "hovering"            # at the last waypoint, still commanding (hover)
    PILOT = "pilot"                  # mode taken away by the pilot: hands off
    FAILSAFE = "failsafe"            # failsafe mode commanded, hands off
    HANDED_OVER = "handed_over"      # LAND/RTL at the end of the mission
    LINK_LOST = "link_lost"          # no heartbeat: reconnecting
    DONE = "done"


COMMANDING_PHASES = (Phase.TAKEOFF, Phase.FLYING, Phase.HOVERING)

# EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class VehicleState:
    heartbeat_wall_s: float = -1.0       # time.monotonic() of the last heartbeat (-1: never)
    custom_mode: int = -1
    armed: bool = False
    system_status: int = 0
    time_boot_ms: int = -1               # of the last LOCAL_POSITION_NED
    position_wall_s: float = -1.0        # time.monotonic() of the last LOCAL_POSITION_NED
    p_ned: FloatArray | None = None
    v_ned: FloatArray | None = None
    attitude_rpy: tuple[float, float, float] | None = None
    attitude_time_boot_ms: int = -1
    origin: tuple[float, float, float] | None = None   # lat, lon deg; alt m AMSL
    home: tuple[float, float, float] | None = None
    landed_state: int | None = None      # EXTENDED_SYS_STATE.landed_state; None: never heard (or undefined)
    autopilot: int = -1                  # HEARTBEAT.autopilot (3 ArduPilot, 12 PX4); -1: none yet

    @property
    def guided(self) -> bool:
        return self.custom_mode in GUIDED_MODES

    def in_mode(self, mode: int) -> bool:
        return self.custom_mode == mode


_CLOCK_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME")
REBOOT_BACKSTEP_MS = 1000   # time_boot_ms this far behind the vehicle's clock: the vehicle rebooted
# After a silence of the vehicle's clock (no clock message for CLOCK_SILENCE_S wall seconds) any step
# back is a new boot: a reordered or delayed message comes within a fraction of a second of newer
# ones, and a stalled simulator resumes forward. This catches an autopilot restarted soon after its
# own boot, whose new clock is behind the old one by less than REBOOT_BACKSTEP_MS.
CLOCK_SILENCE_S = 1.0


class VehicleTracker:
    """Updates a VehicleState from MAVLink messages.

    ``reboots`` counts the vehicle's ``time_boot_ms`` going back by more than a second on any message
    that carries it (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, SYSTEM_TIME), or by any
    amount after a silence of its clock of CLOCK_SILENCE_S: the autopilot restarted. This is the one
    place that decides a restart (the stale watch is told, :meth:`StaleWatch.new_boot`). Then
    everything learnt from the old boot is forgotten (position, attitude, origin, home, and the mode
    and armed state until the next heartbeat, so nothing is commanded on the old boot's word).

    ``before_reboot`` is what the old boot said last: the state as of its last clock message. A new
    boot's heartbeat can arrive before its first ``time_boot_ms``; a heartbeat no clock message of the
    same boot followed is therefore not counted as the old boot's. ``clock_count`` counts the clock
    messages that continued a boot, so the service can tell whether the old boot was still heard
    after some event (see ``Service._on_vehicle_restart``).
    """

    def __init__(self) -> None:
        self.state = VehicleState()
        self.reboots = 0
        self.position_samples = 0
        self.clock_ms = -1
        self.clock_count = 0
        self._clock_wall_s = 0.0     # wall time of the last clock message
        self.confirmed = VehicleState()       # the state as of the last clock message of this boot
        self.before_reboot = VehicleState()   # the old boot's ``confirmed`` at the last restart

    @property
    def armed_before_reboot(self) -> bool:
        return self.before_reboot.armed

    @property
    def has_heartbeat(self) -> bool:
        """A heartbeat of the current boot has been seen."""
        return self.state.custom_mode >= 0

    def _clock(self, tb: int, now_wall_s: float) -> bool:
        """Fold the vehicle's clock in; True when it shows a restart."""
        after_silence = now_wall_s - self._clock_wall_s >= CLOCK_SILENCE_S
        self._clock_wall_s = now_wall_s
        backstep_ms = 0 if after_silence else REBOOT_BACKSTEP_MS
        if self.clock_ms >= 0 and tb < self.clock_ms - backstep_ms:
            self.reboots += 1
            self.before_reboot = self.confirmed
            self.state = self.confirmed = VehicleState(heartbeat_wall_s=self.state.heartbeat_wall_s)
            self.clock_ms = tb
            return True
        self.clock_ms = max(self.clock_ms, tb)
        return False

    def update(self, msg: Any, now_wall_s: float) -> bool:
        """Fold one message in; True when it was a new position sample.

        Only the autopilot's messages count: another component of the vehicle's system (a camera, a
        companion program) has its own clock and is not the vehicle."""
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT:
            return False
        t = msg.get_type()
        continued = t in _CLOCK_MESSAGES and not self._clock(int(msg.time_boot_ms), now_wall_s)
        new_sample = self._fold(t, msg, now_wall_s)
        if continued:
            self.clock_count += 1
            self.confirmed = self.state
        return new_sample

    def _fold(self, t: str, msg: Any, now_wall_s: float) -> bool:
        s = self.state
        if t == "HEARTBEAT":
            if msg.type in _AUTOPILOT_TYPES_EXCLUDED:
                return False
            self.state = replace(s, heartbeat_wall_s=now_wall_s, custom_mode=int(msg.custom_mode),
                                 armed=bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                                 system_status=int(msg.system_status), autopilot=int(msg.autopilot))
        elif t == "LOCAL_POSITION_NED":
            tb = int(msg.time_boot_ms)
            if tb == s.time_boot_ms:
                return False
            if s.time_boot_ms >= 0 and tb < s.time_boot_ms:
                return False  # reordered: older than what we have
            self.position_samples += 1
            self.state = replace(s, time_boot_ms=tb, position_wall_s=now_wall_s,
                                 p_ned=np.array([msg.x, msg.y, msg.z], dtype=float),
                                 v_ned=np.array([msg.vx, msg.vy, msg.vz], dtype=float))
            return True
        elif t == "ATTITUDE":
            self.state = replace(s, attitude_rpy=(float(msg.roll), float(msg.pitch), float(msg.yaw)),
                                 attitude_time_boot_ms=int(msg.time_boot_ms))
        elif t == "GPS_GLOBAL_ORIGIN":
            self.state = replace(s, origin=(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3))
        elif t == "EXTENDED_SYS_STATE":
            ls = int(msg.landed_state)
            self.state = replace(s, landed_state=ls if ls != LANDED_UNDEFINED else None)
        elif t == "HOME_POSITION":
            self.state = replace(s, home=(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3))
        return False
