"""Test doubles for the service's unit tests: a scripted ArduCopter-like MAVLink peer and a toy guidance.

The fake vehicle is a point mass flown by the attitude/thrust it receives, on its own thread, over
UDP on 127.0.0.1 (port 0). It exists so the service's state machine and failsafes can be tested
deterministically and fast; the end-to-end tests in tests/e2e use the real SITL.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil

from mavguide.guidance.types import Command, SolverStatus

ml = mavutil.mavlink
G = 9.81


def q_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def body_z_in_ned(q: np.ndarray) -> np.ndarray:
    """Third column of the rotation matrix of q (w, x, y, z): the body FRD z axis in NED."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


class ToyGuidance:
    """A PD law toward the waypoints, returning real ``Command`` values; not the paper's MPC."""

    def __init__(self, waypoints_ned: np.ndarray, hover_throttle: float, radius_m: float = 0.5,
                 fail_from_step: int | None = None) -> None:
        self.w = np.asarray(waypoints_ned, dtype=float)
        self.j = 0
        self.hover = hover_throttle
        self.radius = radius_m
        self.steps = 0
        self.fail_from_step = fail_from_step
        self.first_p: np.ndarray | None = None
        self.link_delays: list[float | None] = []   # what the service passed (None: not delay-aware)

    def set_hover_throttle(self, hover_throttle: float) -> None:
        self.hover = float(hover_throttle)

    def step(self, p_ned: np.ndarray, v_ned: np.ndarray, *, link_delay_s: float | None = None,
             t_s: float | None = None) -> Command:
        self.steps += 1
        self.link_delays.append(link_delay_s)
        if self.first_p is None:
            self.first_p = np.array(p_ned, dtype=float)
        if np.linalg.norm(p_ned - self.w[self.j]) < self.radius and self.j < len(self.w) - 1:
            self.j += 1
        finished = self.j == len(self.w) - 1 and np.linalg.norm(p_ned - self.w[self.j]) < self.radius
        a = 1.5 * (self.w[self.j] - p_ned) - 2.0 * v_ned
        a[:2] = np.clip(a[:2], -2, 2)
        a[2] = np.clip(a[2], -3, 3)
        failing = self.fail_from_step is not None and self.steps >= self.fail_from_step
        if failing:
            a = -1.0 * v_ned
        f = a - np.array([0, 0, G])           # specific force the thrust must give (NED)
        down = -f / np.linalg.norm(f)         # body z axis
        roll, pitch = -math.asin(np.clip(down[1], -1, 1)), math.atan2(down[0], down[2])
        thrust = self.hover * np.linalg.norm(f) / G
        return Command(accel_ned=a, force_ned=f, q_frd2ned=q_from_euler(roll, pitch, 0.0),
                       thrust=float(thrust), waypoint_index=self.j, avoiding=False, finished=bool(finished),
                       solver_status=SolverStatus.BRAKING if failing else SolverStatus.SOLVED,
                       solve_time_s=0.0, constraint_violation=0.0)


@dataclass
class Sent:
    t: float
    mode: int
    armed: bool
    thrust: float
    boot_ms: int = 0       # the target's time_boot_ms: the sample it answers


@dataclass
class FakeVehicle:
    """ArduCopter-like peer. ``speedup`` scales its clock; toggles model faults for the tests."""

    speedup: float = 1.0
    guid_options: int = 8
    hover: float = 0.4
    sysid: int = 1
    mode: int = 0
    armed: bool = False
    freeze_position: bool = False
    ignore_mode_commands: bool = False
    ignore_first_mode_commands: int = 0   # this many DO_SET_MODE rejected first (a lossy radio loses them)
    heartbeat_every: int = 1        # only every k-th heartbeat is sent (a lossy radio loses the others)
    blackout: bool = False
    arming_delay_s: float = 0.0     # motors give no thrust this long after arming (ArduCopter: 2 s + spool)
    send_origin: bool = True        # answers a request for GPS_GLOBAL_ORIGIN (False: no EKF origin yet)
    send_home: bool = True          # answers a request for HOME_POSITION (False: no home yet)
    accept_origin: bool = True      # takes an origin by SET_GPS_GLOBAL_ORIGIN when it has none (ArduPilot)
    origin_e7: tuple[int, int, int] = (-353632610, 1491652350, 584000)   # degE7, degE7, mm AMSL
    home_e7: tuple[int, int, int] = (-353632610, 1491652350, 584000)
    origins_received: list[tuple[int, int, int]] = field(default_factory=list)   # SET_GPS_GLOBAL_ORIGIN
    homes_received: list[tuple[int, int, float]] = field(default_factory=list)   # DO_SET_HOME (COMMAND_INT)
    named_values: list[tuple[int, str, float]] = field(default_factory=list)     # NAMED_VALUE_FLOAT
    timesync_delay_s: float = 0.0   # wall seconds before a TIMESYNC request is answered (a slow link)
    refuse_arming: bool = False     # MAV_RESULT_DENIED to an arming command (a pre-arm check failing)
    ignore_param_set: bool = False  # PARAM_SET unanswered and not applied (a write that never lands)
    targets: list[Sent] = field(default_factory=list)
    modes_requested: list[int] = field(default_factory=list)
    mode_requests: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)  # mode, p, v
    arm_requests: list[float] = field(default_factory=list)   # param1 of each MAV_CMD_COMPONENT_ARM_DISARM

    def __post_init__(self) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=self.sysid,
                                               source_component=1, dialect="ardupilotmega")
        self.port = self.conn.port.getsockname()[1]
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.q = np.array([1.0, 0, 0, 0])
        self.thrust = 0.0
        self.t = 0.0
        self.intervals: dict[int, float] = {}
        self.positions_sent = 0
        self.armed_at: float | None = None
        self._mode_seen = self.mode
        self._hb_count = 0
        self._have_target = False
        self.params = {"GUID_OPTIONS": float(self.guid_options), "MOT_THST_HOVER": self.hover,
                       "ANGLE_MAX": 3000.0}
        self._timesync_due: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeVehicle:
        self._th.start()
        return self

    def __exit__(self, *a: object) -> None:
        self._stop.set()
        self._th.join(5)
        self.conn.close()

    @property
    def max_tilt_deg(self) -> float:
        z = body_z_in_ned(self.q)
        return math.degrees(math.acos(np.clip(z[2], -1, 1)))

    def _send(self, fn: str, *args: object) -> None:
        if self.blackout or not self.conn.clients:
            return
        try:
            getattr(self.conn.mav, fn)(*args)
        except OSError:
            pass

    def _run(self) -> None:
        dt = 0.01
        last = self._last = {"hb": -1.0}
        last_msg = self._last_msg = {}
        while not self._stop.is_set():
            t_wall = time.monotonic()
            while True:
                m = self.conn.recv_msg()
                if m is None:
                    break
                if not self.blackout:
                    self._handle(m)
            self._physics(dt)
            while self._timesync_due and self._timesync_due[0][0] <= time.monotonic():
                self._send("timesync_send", time.monotonic_ns(), self._timesync_due.pop(0)[1])
            if self.t - last["hb"] >= 1.0:
                last["hb"] = self.t
                self._hb_count += 1
                if (self._hb_count - 1) % self.heartbeat_every == 0:
                    armed = ml.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                    base = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed
                    self._send("heartbeat_send", ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               base, self.mode, ml.MAV_STATE_ACTIVE)
            for mid, iv in list(self.intervals.items()):
                if self.t - last_msg.get(mid, -1e9) >= iv - 1e-9:
                    last_msg[mid] = self.t
                    tb = int(self.t * 1000)
                    if mid == 32 and not self.freeze_position:
                        self._send("local_position_ned_send", tb, *self.p, *self.v)
                        self.positions_sent += 1
                    elif mid == 30:
                        self._send("attitude_send", tb, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                    elif mid == 245:
                        self._send("extended_sys_state_send", 0, self.landed_state)
            time.sleep(max(0.0, dt / self.speedup - (time.monotonic() - t_wall)))

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE as ArduCopter reports it: on the ground until it has left it."""
        on_ground = self.p[2] >= 0.0 and abs(self.v[2]) < 1e-6
        return ml.MAV_LANDED_STATE_ON_GROUND if on_ground or not self.armed else ml.MAV_LANDED_STATE_IN_AIR

    def _physics(self, dt: float) -> None:
        self.t += dt
        if self.armed and self.armed_at is None:
            self.armed_at = self.t
        elif not self.armed:
            self.armed_at = None
        motors = self.armed_at is not None and self.t - self.armed_at >= self.arming_delay_s
        if self.mode != self._mode_seen:      # ArduCopter enters guided holding, until a first target
            self._mode_seen, self._have_target = self.mode, False
        if self.armed and self.mode in (4, 20) and not self._have_target and self.p[2] < 0:
            acc = -2.0 * self.v
        elif self.armed and self.mode in (4, 20):
            thrust = self.thrust if motors else 0.0
            acc = body_z_in_ned(self.q) * (-thrust / self.hover * G) + np.array([0, 0, G])
        elif self.armed and self.mode == 5:   # LOITER: holds where it is
            acc = -2.0 * self.v
        elif self.armed and self.mode == 9:   # LAND: descend at 1 m/s
            acc = 2.0 * (np.array([0, 0, 1.0]) - self.v)
        else:
            acc = -2.0 * self.v + np.array([0, 0, G if self.p[2] < 0 else 0.0])
        self.v = self.v + acc * dt
        self.p = self.p + self.v * dt
        if self.p[2] >= 0 and self.v[2] >= 0:  # the ground
            self.p[2] = 0.0
            self.v = np.zeros(3)
            if self.mode == 9 and self.armed:
                self.armed = False

    def _handle(self, m: object) -> None:
        t = m.get_type()  # type: ignore[attr-defined]
        if t == "SET_ATTITUDE_TARGET":
            self.targets.append(Sent(self.t, self.mode, self.armed, float(m.thrust),  # type: ignore[attr-defined]
                                     int(m.time_boot_ms)))  # type: ignore[attr-defined]
            if self.armed and self.mode in (4, 20):
                self._have_target = True
                self.q = np.array(m.q, dtype=float)  # type: ignore[attr-defined]
                self.thrust = float(m.thrust)  # type: ignore[attr-defined]
        elif t == "PARAM_REQUEST_READ":
            name = m.param_id  # type: ignore[attr-defined]
            if name in self.params:
                self._send("param_value_send", name.encode(), self.params[name], ml.MAV_PARAM_TYPE_REAL32,
                           len(self.params), 0)
        elif t == "PARAM_SET" and not self.ignore_param_set:
            name = m.param_id  # type: ignore[attr-defined]
            self.params[name] = float(m.param_value)  # type: ignore[attr-defined]
            self._send("param_value_send", name.encode(), self.params[name], ml.MAV_PARAM_TYPE_REAL32,
                       len(self.params), 0)
        elif t == "COMMAND_LONG":
            c = int(m.command)  # type: ignore[attr-defined]
            p = [m.param1, m.param2]  # type: ignore[attr-defined]
            result = ml.MAV_RESULT_ACCEPTED
            if c == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals[int(p[0])] = p[1] / 1e6
            elif c == ml.MAV_CMD_DO_SET_MODE:
                self.modes_requested.append(int(p[1]))
                self.mode_requests.append((int(p[1]), self.p.copy(), self.v.copy()))
                if self.ignore_mode_commands or len(self.modes_requested) <= self.ignore_first_mode_commands:
                    result = ml.MAV_RESULT_TEMPORARILY_REJECTED
                else:
                    self.mode = int(p[1])
            elif c == ml.MAV_CMD_COMPONENT_ARM_DISARM:
                self.arm_requests.append(float(p[0]))
                if self.refuse_arming and p[0] == 1.0:
                    result = ml.MAV_RESULT_DENIED
                else:
                    self.armed = p[0] == 1.0
            elif c == ml.MAV_CMD_REQUEST_MESSAGE:
                if int(p[0]) == 49 and self.send_origin:
                    self._send("gps_global_origin_send", *self.origin_e7, 0)
                elif int(p[0]) == 242 and self.send_home:
                    self._send("home_position_send", *self.home_e7, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            self._send("command_ack_send", c, result)
        elif t == "TIMESYNC" and int(m.tc1) == 0:  # type: ignore[attr-defined]
            self._timesync_due.append((time.monotonic() + self.timesync_delay_s, int(m.ts1)))  # type: ignore[attr-defined]
        elif t == "NAMED_VALUE_FLOAT":
            self.named_values.append((int(m.time_boot_ms), str(m.name), float(m.value)))  # type: ignore[attr-defined]
        elif t == "SET_GPS_GLOBAL_ORIGIN":
            got = (int(m.latitude), int(m.longitude), int(m.altitude))  # type: ignore[attr-defined]
            self.origins_received.append(got)
            if self.accept_origin and not self.send_origin:      # ArduPilot: only when it has none
                self.origin_e7, self.send_origin = got, True
                self._send("gps_global_origin_send", *self.origin_e7, 0)
        elif t == "COMMAND_INT" and int(m.command) == ml.MAV_CMD_DO_SET_HOME:  # type: ignore[attr-defined]
            home = (int(m.x), int(m.y), float(m.z))  # type: ignore[attr-defined]
            self.homes_received.append(home)
            result = ml.MAV_RESULT_ACCEPTED if self.send_origin else ml.MAV_RESULT_FAILED
            if self.send_origin:
                self.home_e7, self.send_home = (home[0], home[1], round(home[2] * 1000)), True
            self._send("command_ack_send", ml.MAV_CMD_DO_SET_HOME, result)

    # -- faults the tests inject ------------------------------------------------------------
    def reboot_clock(self) -> None:
        """time_boot_ms starts again from 0 (the autopilot restarted; the state is kept)."""
        self.t = 0.0
        self._last["hb"] = -1.0
        self._last_msg.clear()

    def restart(self, *, armed: bool = False, mode: int = 0) -> None:
        """The autopilot restarts as ArduPilot does: time_boot_ms from 0, the message intervals
        forgotten (only HEARTBEAT until asked), back in ``mode`` (STABILIZE) and, unless a watchdog
        reset kept it, disarmed; position and velocity are the vehicle's, wherever it is."""
        self.intervals.clear()
        self.armed, self.mode = armed, mode
        self.reboot_clock()

    def pilot_mode(self, mode: int) -> None:
        self.mode = mode

    def wait(self, pred: object, timeout_s: float = 10.0) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if pred():  # type: ignore[operator]
                return True
            time.sleep(0.01)
        return False
