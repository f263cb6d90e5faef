"""An ArduCopter-like autopilot: flight modes, arming, SET_ATTITUDE_TARGET rules, parameters.

No I/O: the link (``sitl.link``) turns MAVLink messages into calls of :class:`Autopilot` and the
server (``sitl.server``) calls :meth:`Autopilot.update` with the true state at the autopilot rate;
``update`` returns the attitude target (quaternion FRD -> NED, w, x, y, z) and the normalized
throttle that the physics' inner attitude loop and motors follow.

What it copies from ArduCopter (measured on the real ArduCopter SITL: docs/ardupilot-sitl.md):

* Copter mode numbers: STABILIZE 0 (boot), GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17,
  GUIDED_NOGPS 20. GUIDED, LOITER, RTL and BRAKE need a position estimate; LAND, STABILIZE and
  GUIDED_NOGPS do not. RTL, LAND and BRAKE cannot be armed in.
* Boot timeline (:class:`BootTimeline`, simulated seconds since boot; real ArduCopter SITL): the EKF
  origin is set at "GPS lock" (``origin_s``, real SITL 18.5 s; STATUSTEXT "EKF3 IMU0 origin set";
  home is set then too), the pre-arm checks pass at ``prearm_s`` (22 s) and the position estimate
  (LOCAL_POSITION_NED, the modes that need a position) exists from ``position_s`` (40 s;
  STATUSTEXT "EKF3 IMU0 is using GPS").
* Arming (MAV_CMD_COMPONENT_ARM_DISARM) is refused before the pre-arm checks pass, with a
  STATUSTEXT "PreArm: ..." ("Need Position Estimate" before the origin, "EKF3 still initialising"
  after it); param2 = 2989 or 21196 forces it. Disarming in the air is refused unless forced
  (21196). Home is set at GPS lock and again at arming. After a landing the vehicle disarms by
  itself: at once (1 s land detector) in LAND and RTL, after DISARM_DELAY (10 s) of idling on the
  ground in the other modes.
* Motors after arming (ArduCopter motors.cpp, AP_MotorsMulticopter::output_logic spool states):
  SHUT_DOWN (zero) for ``arming_delay_s`` (ARMING_DELAY_SEC, 2.0 s); then GROUND_IDLE, where the
  spin-up ratio (``spool``) moves at 1 / MOT_SPOOL_TIME per second towards ground idle
  (MOT_SPIN_ARM / MOT_SPIN_MIN = 2/3) while nothing is asked, or towards 1 (MOT_SPIN_MIN) while a
  throttle is wanted, the motors giving no more than ground idle (``IDLE_THROTTLE``, no lift); when
  it reaches 1 the motors are THROTTLE_UNLIMITED (``unlimited``): from then on the throttle asked is
  the throttle out. Every mode asks zero throttle while it is landed, so ArduCopter's SPOOLING_UP
  ramp of the throttle limit ends at once (real SITL: RCOU 1000 until +2.09 s after arming, ThO
  jumps to the thrust asked at +2.5 s). A take-off right after arming thus waits 2.5 s; after idling
  on the ground it waits the 1/3 of MOT_SPOOL_TIME from ground idle to MOT_SPIN_MIN. Back on the
  ground at idle (a mode idling) the motors return to GROUND_IDLE.
* ``land_complete`` (ArduCopter's ap.land_complete): true from arming until the motors are
  THROTTLE_UNLIMITED with a throttle wanted (the take-off: real SITL's NOT_LANDED at +2.5 s, whether
  or not the vehicle has risen yet), true again after 1 s on the ground with no more than idle
  throttle (the land detector).
* EXTENDED_SYS_STATE.landed_state (GCS_MAVLINK_Copter::landed_state): ON_GROUND while
  ``land_complete`` (also through the arming delay and the spool-up), LANDING in LAND or RTL's final
  descent, TAKEOFF during a NAV_TAKEOFF climb in GUIDED (ArduCopter's is_taking_off), IN_AIR
  otherwise: never TAKEOFF in GUIDED_NOGPS (as measured on real SITL).
* SET_ATTITUDE_TARGET is used only in GUIDED and GUIDED_NOGPS: THROTTLE_IGNORE set, a quaternion
  whose norm is not 1 +- 1e-3, or a mix of the three body-rate bits -> rejected and the vehicle
  holds (GUIDED: position hold; GUIDED_NOGPS, which has no position controller: level attitude and
  altitude hold). ATTITUDE_IGNORE with all rate bits clear flies the body rates (integrated into
  the attitude target). ``thrust`` is a climb rate, 0.5 = hold altitude, (t - 0.5) 2 WPNAV_SPEED_UP
  above and (0.5 - t) 2 WPNAV_SPEED_DN down below, unless GUID_OPTIONS bit 3 (8) is set: then it is
  the normalized throttle itself, with ArduCopter's angle boost (ATC_ANGLE_BOOST = 1: divided by
  cos(tilt), as ``set_throttle_out(thrust, true, ...)`` in mode_guided.cpp does). After
  GUID_TIMEOUT (3 s, simulated time) without a new target: level at the target yaw, climb rate 0
  (the mode does not change).
* Without GPS (``no_gps``, ``mavguide-sitl --no-gps``: the position comes from an external
  navigation source, as motion capture or visual odometry feeds ArduPilot): the pre-arm checks pass
  and the local position estimate exists on the timeline ("EKF3 IMU0 is using external nav data"),
  but there is no EKF origin until :meth:`Autopilot.set_gps_origin` (SET_GPS_GLOBAL_ORIGIN): then
  "EKF3 IMU0 origin set" and home is set where the vehicle is, as ArduCopter sets home once the AHRS
  has a location. The modes that need a position (GUIDED, LOITER, RTL, BRAKE) are refused until
  then ("Mode change to GUIDED failed: requires position"); STABILIZE, LAND and GUIDED_NOGPS are not.
* STABILIZE has no pilot here: it behaves as with centred sticks (level, hover throttle
  MOT_THST_HOVER with angle boost; on the ground the motors idle).

The internal position controller (LOITER, BRAKE, LAND, RTL, GUIDED hold/takeoff and the altitude
loop of the climb-rate mode) is a plain cascade, not ArduPilot's: position P -> velocity P + I ->
acceleration -> (tilt, throttle) with throttle = MOT_THST_HOVER (g - a_D) / (g cos tilt), the
integrator absorbing the difference between MOT_THST_HOVER and the true hover throttle.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from mavguide.config import GRAVITY_MPS2

FloatArray = npt.NDArray[np.float64]

# --- MAVLink constants used here (values from common.xml; kept local so the logic has no pymavlink) --
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_ERROR = 3
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

# ATTITUDE_TARGET_TYPEMASK
BODY_ROLL_RATE_IGNORE = 1
BODY_PITCH_RATE_IGNORE = 2
BODY_YAW_RATE_IGNORE = 4
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
_RATE_BITS = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE

FORCE_ARM_MAGIC = (2989.0, 21196.0)
FORCE_DISARM_MAGIC = 21196.0

GUID_OPTION_THRUST_AS_THRUST = 8

# MAV_PARAM_TYPE
PARAM_INT8 = 2
PARAM_INT16 = 4
PARAM_INT32 = 6
PARAM_REAL32 = 9


class Mode(IntEnum):
    """ArduCopter custom_mode numbers (ArduCopter/mode.h)."""

    STABILIZE = 0
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17
    GUIDED_NOGPS = 20


REQUIRES_POSITION = frozenset({Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE})
NOT_ARMABLE = frozenset({Mode.RTL, Mode.LAND, Mode.BRAKE})
GUIDED_MODES = frozenset({Mode.GUIDED, Mode.GUIDED_NOGPS})
# modes whose HEARTBEAT base_mode carries MAV_MODE_FLAG_GUIDED_ENABLED (GCS_MAVLINK_Copter::base_mode)
_GUIDED_FLAG_MODES = frozenset({Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE})


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: its default, MAV_PARAM_TYPE, bounds and meaning (units in the text)."""

    default: float
    mav_type: int
    lo: float
    hi: float
    doc: str


def default_param_specs(hover_throttle: float = 0.4) -> dict[str, ParamSpec]:
    """The parameters the SITL knows, ArduCopter's names and defaults; MOT_THST_HOVER = ``hover_throttle``."""
    return {
        "SYSID_THISMAV": ParamSpec(1, PARAM_INT16, 1, 255, "MAVLink system id (applied at boot)"),
        "GUID_OPTIONS": ParamSpec(
            0, PARAM_INT32, 0, 255, "bit 3 (8): SET_ATTITUDE_TARGET thrust is throttle"
        ),
        "GUID_TIMEOUT": ParamSpec(3.0, PARAM_REAL32, 0.1, 5.0, "s without a new attitude target -> level"),
        "MOT_THST_HOVER": ParamSpec(hover_throttle, PARAM_REAL32, 0.125, 0.6875, "hover throttle (0..1)"),
        "MOT_SPOOL_TIME": ParamSpec(0.5, PARAM_REAL32, 0.0, 2.0, "s to spool the motors up to full throttle"),
        "WPNAV_SPEED": ParamSpec(1000, PARAM_REAL32, 20, 2000, "cm/s horizontal speed (RTL)"),
        "WPNAV_SPEED_UP": ParamSpec(250, PARAM_REAL32, 10, 1000, "cm/s climb speed"),
        "WPNAV_SPEED_DN": ParamSpec(150, PARAM_REAL32, 10, 500, "cm/s descent speed"),
        "LAND_SPEED": ParamSpec(50, PARAM_REAL32, 30, 200, "cm/s descent speed of the final landing"),
        "RTL_ALT": ParamSpec(1500, PARAM_REAL32, 200, 300000, "cm above home on the way back"),
        "DISARM_DELAY": ParamSpec(10, PARAM_INT8, 0, 127, "s idling on the ground before auto-disarm"),
        "ATC_ANGLE_BOOST": ParamSpec(1, PARAM_INT8, 0, 1, "1: throttle divided by cos(tilt)"),
        "ANGLE_MAX": ParamSpec(3000, PARAM_INT16, 1000, 8000, "cdeg lean angle limit of the own controllers"),
        "ARMING_CHECK": ParamSpec(1, PARAM_INT32, 0, 1, "0 disables the pre-arm checks"),
    }


#: ArduCopter's ARMING_DELAY_SEC (motors.cpp): motors held at zero this long after arming
ARMING_DELAY_S = 2.0


@dataclass(frozen=True, slots=True)
class BootTimeline:
    """Simulated seconds after boot when the EKF origin is set, the pre-arm checks pass and the
    position estimate exists (:data:`REAL_TIMELINE` as measured on real ArduCopter SITL)."""

    origin_s: float
    prearm_s: float
    position_s: float

    @classmethod
    def all_at(cls, t_s: float) -> BootTimeline:
        """Origin, pre-arm and position all at ``t_s`` (the old ``--ekf-delay``)."""
        return cls(t_s, t_s, t_s)


#: real ArduCopter SITL: origin ~18.5 s, pre-arm ~22 s, first LOCAL_POSITION_NED ~40 s after boot
REAL_TIMELINE = BootTimeline(18.5, 22.0, 40.0)
#: ``--quick-boot``: the same order, collapsed into 1.5 s
QUICK_TIMELINE = BootTimeline(0.8, 1.0, 1.5)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The (true) state the autopilot sees: a perfect EKF once the position estimate is ready."""

    t_s: float
    p_ned: FloatArray
    v_ned: FloatArray
    q_frd2ned: FloatArray
    w_frd: FloatArray
    landed: bool


@dataclass(frozen=True, slots=True)
class Actuation:
    """What the physics follows until the next update: attitude target and normalized throttle."""

    q_target_frd2ned: FloatArray
    throttle: float


@dataclass(frozen=True, slots=True)
class Event:
    """A STATUSTEXT the link should send (severity is MAV_SEVERITY)."""

    severity: int
    text: str


# --- small scalar quaternion helpers (w, x, y, z; FRD -> NED) --------------------------------------------


def quat_from_euler(roll: float, pitch: float, yaw: float) -> FloatArray:
    """ZYX Euler angles (rad) -> unit quaternion FRD -> NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quat(q: npt.ArrayLike) -> tuple[float, float, float]:
    """Unit quaternion FRD -> NED -> ZYX Euler angles (roll, pitch, yaw) in rad."""
    w, x, y, z = (float(c) for c in np.asarray(q, dtype=float))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def cos_tilt(q: npt.ArrayLike) -> float:
    """Cosine of the angle between body down and NED down: 1 - 2 (x^2 + y^2)."""
    _, x, y, _ = (float(c) for c in np.asarray(q, dtype=float))
    return 1.0 - 2.0 * (x * x + y * y)


def _quat_integrate_body_rates(q: FloatArray, w_frd: FloatArray, dt: float) -> FloatArray:
    """q <- q * exp(w dt / 2) (body rates, rad/s), normalized."""
    angle = float(np.linalg.norm(w_frd)) * dt
    if angle < 1e-12:
        return q
    axis = w_frd / np.linalg.norm(w_frd)
    s = math.sin(angle / 2)
    dq = np.array([math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s])
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = dq
    out = np.array(
        [
            w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
            w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
            w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
            w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
        ]
    )
    return out / np.linalg.norm(out)


def climb_rate_from_thrust(thrust: float, speed_up_mps: float, speed_dn_mps: float) -> float:
    """ArduCopter's SET_ATTITUDE_TARGET climb-rate reading (m/s, up positive; GCS_MAVLink_Copter.cpp).

    thrust is constrained to 0..1; 0.5 -> 0; above: (t - 0.5) 2 up; below: -(0.5 - t) 2 down.
    """
    t = min(1.0, max(0.0, thrust))
    if t > 0.5:
        rate = (t - 0.5) * 2.0 * speed_up_mps
    else:
        rate = -(0.5 - t) * 2.0 * speed_dn_mps
    return min(speed_up_mps, max(-speed_dn_mps, rate))


def angle_boost(throttle: float, cos_tilt_now: float) -> float:
    """AC_AttitudeControl_Multi::get_throttle_boosted: t / cos(tilt), fading out beyond 84 deg."""
    inverted_factor = min(1.0, max(0.0, 10.0 * cos_tilt_now))
    return throttle * inverted_factor / min(1.0, max(0.1, cos_tilt_now))


class _PositionController:
    """Cascade position -> velocity -> acceleration -> (attitude, throttle); see the module docstring."""

    KP_XY = 1.0  # 1/s, position error -> velocity
    KV_XY = 2.0  # 1/s, velocity error -> acceleration
    KI_XY = 0.5  # 1/s^2
    KP_Z = 1.0  # 1/s
    KV_Z = 4.0  # 1/s
    KI_Z = 2.0  # 1/s^2

    def __init__(self) -> None:
        self.i_xy = np.zeros(2)
        self.i_z = 0.0

    def reset(self) -> None:
        self.i_xy[:] = 0.0
        self.i_z = 0.0

    def xy_accel(
        self,
        p_ned: FloatArray,
        v_ned: FloatArray,
        p_target_ne: FloatArray,
        speed_max: float,
        accel_max: float,
        dt: float,
    ) -> FloatArray:
        """Horizontal acceleration demand (N, E; m/s^2) towards ``p_target_ne``."""
        err = p_target_ne - p_ned[:2]
        dist = float(np.linalg.norm(err))
        # square-root controller: linear near the target, v = sqrt(2 a d) far away (no overshoot)
        d_lin = accel_max / (self.KP_XY**2)
        if dist < 1e-9:
            v_t = np.zeros(2)
        elif dist <= d_lin:
            v_t = self.KP_XY * err
        else:
            v_t = err / dist * math.sqrt(2.0 * accel_max * (dist - d_lin / 2.0))
        speed = float(np.linalg.norm(v_t))
        if speed > speed_max:
            v_t = v_t * (speed_max / speed)
        v_err = v_t - v_ned[:2]
        self.i_xy = np.clip(self.i_xy + self.KI_XY * v_err * dt, -1.0, 1.0)
        a = self.KV_XY * v_err + self.i_xy
        n = float(np.linalg.norm(a))
        if n > accel_max:
            a = a * (accel_max / n)
        return a

    def z_accel(
        self,
        d_now: float,
        vd_now: float,
        d_target: float,
        vd_ff: float,
        speed_up: float,
        speed_dn: float,
        dt: float,
    ) -> float:
        """Vertical acceleration demand (NED down, m/s^2) to track d_target with feed-forward vd_ff."""
        vd_t = vd_ff + self.KP_Z * (d_target - d_now)
        vd_t = min(speed_dn, max(-speed_up, vd_t))
        err = vd_t - vd_now
        self.i_z = min(3.0, max(-3.0, self.i_z + self.KI_Z * err * dt))
        return min(GRAVITY_MPS2 * 0.8, max(-GRAVITY_MPS2 * 1.5, self.KV_Z * err + self.i_z))


def attitude_from_accel(a_ne: FloatArray, yaw: float, tilt_max: float) -> FloatArray:
    """Quaternion that points the thrust so that the horizontal acceleration is ``a_ne`` at heading yaw."""
    g = GRAVITY_MPS2
    a_fwd = math.cos(yaw) * a_ne[0] + math.sin(yaw) * a_ne[1]
    a_right = -math.sin(yaw) * a_ne[0] + math.cos(yaw) * a_ne[1]
    pitch = max(-tilt_max, min(tilt_max, math.atan2(-a_fwd, g)))
    roll = max(-tilt_max, min(tilt_max, math.atan2(a_right * math.cos(pitch), g)))
    return quat_from_euler(roll, pitch, yaw)


class Autopilot:
    """The vehicle's flight software (see the module docstring). All times are simulated seconds.

    ``timeline``: when the origin, the pre-arm checks and the position estimate come
    (:class:`BootTimeline`); without it, all three at ``ekf_delay_s``. ``arming_delay_s``: motors at
    zero after arming (ArduCopter: 2 s).
    """

    IDLE_THROTTLE = 0.1  # MOT_SPIN_ARM-like ground idle (well under any hover throttle)
    #: the spin-up ratio at ground idle: MOT_SPIN_ARM / MOT_SPIN_MIN (ArduCopter defaults 0.10 / 0.15)
    GROUND_IDLE_SPOOL = 0.10 / 0.15
    LAND_DETECT_S = 1.0
    LAND_SLOW_BELOW_M = 10.0  # LAND descends at WPNAV_SPEED_DN above this height, LAND_SPEED below
    RTL_NEAR_HOME_M = 1.0
    BRAKE_ACCEL_MPS2 = 5.0
    LOITER_ACCEL_MPS2 = 2.5
    #: HEARTBEAT.autopilot (MAV_AUTOPILOT_ARDUPILOTMEGA)
    MAV_AUTOPILOT = 3
    #: the custom_mode numbers of MAV_CMD_NAV_LAND, _RETURN_TO_LAUNCH and _LOITER_UNLIM
    NAV_MODES = {"LAND": int(Mode.LAND), "RTL": int(Mode.RTL), "LOITER": int(Mode.LOITER)}
    #: STATUSTEXT only on channels that heard a MAV_TYPE_GCS heartbeat (PX4); ArduPilot: everywhere
    STATUSTEXT_NEEDS_GCS = False
    #: LAND and RTL disarm as soon as the land detector says landed (ArduCopter)
    DISARM_ON_LAND_COMPLETE = True

    def __init__(
        self,
        hover_throttle_param: float = 0.4,
        ekf_delay_s: float = 0.0,
        params: dict[str, float] | None = None,
        timeline: BootTimeline | None = None,
        arming_delay_s: float = ARMING_DELAY_S,
        no_gps: bool = False,
    ) -> None:
        self.specs = default_param_specs(hover_throttle_param)
        #: no GPS: position from external navigation, the origin only by :meth:`set_gps_origin`
        self.no_gps = bool(no_gps)
        self.params: dict[str, float] = {k: float(s.default) for k, s in self.specs.items()}
        for k, v in (params or {}).items():
            self.param_set(k, v)
        self.sysid = int(self.params["SYSID_THISMAV"])
        self.timeline = timeline if timeline is not None else BootTimeline.all_at(float(ekf_delay_s))
        self.arming_delay_s = float(arming_delay_s)
        self.mode = Mode.STABILIZE
        self.armed = False
        #: the EKF origin (and home) exist; the pre-arm checks pass; the position estimate exists
        self.origin_set = False
        self.prearm_ok = False
        self.ekf_ready = False
        #: simulated time of the last arming (None: not armed since boot), how often armed since boot
        self.armed_at_s: float | None = None
        self.arm_count = 0
        #: the motors' spin-up ratio 0..1 (GROUND_IDLE), THROTTLE_UNLIMITED, whether the last demand
        #: was ground idle, and ArduCopter's land_complete (module docstring)
        self.spool = 0.0
        self.unlimited = False
        self._demand_idle = True
        self.land_complete = True
        #: set True when the origin/home changed; the link sends GPS_GLOBAL_ORIGIN / HOME_POSITION and clears
        self.origin_changed = False
        self.home_changed = False
        self.home_ned = np.zeros(3)
        self.home_set = False
        self._events: list[Event] = []
        self._pc = _PositionController()
        self._last_t: float | None = None
        self._state: VehicleState | None = None
        # mode-internal state
        self._submode = "idle"  # guided: idle | pos | angle | level
        self._p_target = np.zeros(3)
        self._yaw_target = 0.0
        self._rtl_phase = "climb"
        self._landed_since: float | None = None
        self._idle_since: float | None = None
        self._takeoff_d: float | None = None
        # angle-mode target (SET_ATTITUDE_TARGET)
        self._att_q = np.array([1.0, 0.0, 0.0, 0.0])
        self._att_rates = np.zeros(3)
        self._att_rates_only = False
        self._att_thrust = 0.5
        self._att_use_thrust = False
        self._att_time_s = -math.inf
        self._timed_out = False
        self._rejected_said: dict[str, float] = {}
        # what ATTITUDE_TARGET reports
        self.q_target = np.array([1.0, 0.0, 0.0, 0.0])
        self.throttle_in = 0.0
        self.throttle_out = 0.0

    # --- events and parameters --------------------------------------------------------------------------
    def drain_events(self) -> list[Event]:
        """The STATUSTEXTs produced since the last call."""
        ev, self._events = self._events, []
        return ev

    def _say(self, severity: int, text: str) -> None:
        self._events.append(Event(severity, text[:50]))

    def param_set(self, name: str, value: float) -> bool:
        """Set a known parameter (clamped to its range, ints rounded); False for an unknown name."""
        spec = self.specs.get(name)
        if spec is None or not math.isfinite(value):
            return False
        v = min(spec.hi, max(spec.lo, float(value)))
        if spec.mav_type != PARAM_REAL32:
            v = float(round(v))
        self.params[name] = v
        return True

    @property
    def _speed_up(self) -> float:
        return self.params["WPNAV_SPEED_UP"] / 100.0

    @property
    def _speed_dn(self) -> float:
        return self.params["WPNAV_SPEED_DN"] / 100.0

    @property
    def _tilt_max(self) -> float:
        return math.radians(self.params["ANGLE_MAX"] / 100.0)

    # --- what HEARTBEAT / EXTENDED_SYS_STATE report ------------------------------------------------------
    @property
    def base_mode(self) -> int:
        m = (
            MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MAV_MODE_FLAG_STABILIZE_ENABLED
            | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if self.mode in _GUIDED_FLAG_MODES:
            m |= MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            m |= MAV_MODE_FLAG_SAFETY_ARMED
        return m

    @property
    def system_status(self) -> int:
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: the Copter mode number."""
        return int(self.mode)

    @property
    def mode_name(self) -> str:
        return Mode(self.mode).name

    def param_wire(self, name: str) -> float:
        """PARAM_VALUE.param_value of ``name`` (ArduPilot: the value as a float)."""
        return float(self.params[name])

    def param_set_wire(self, name: str, wire_value: float) -> bool:
        """PARAM_SET with PARAM_SET.param_value as it came on the wire."""
        return self.param_set(name, float(wire_value))

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE (see the module docstring)."""
        s = self._state
        if s is None or not self.armed or self.land_complete:
            return MAV_LANDED_STATE_ON_GROUND
        if self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == "land"):
            return MAV_LANDED_STATE_LANDING
        if self._takeoff_d is not None:
            return MAV_LANDED_STATE_TAKEOFF
        return MAV_LANDED_STATE_IN_AIR

    @property
    def in_arming_delay(self) -> bool:
        s = self._state
        return (
            self.armed
            and self.armed_at_s is not None
            and s is not None
            and s.t_s - self.armed_at_s < self.arming_delay_s
        )

    def ekf_yaw_reset(self, delta_rad: float) -> None:
        """The EKF's yaw estimate stepped by ``delta_rad``: shift the autopilot's own yaw target with it
        (so its modes do not turn the vehicle), as ArduCopter does on a yaw reset, and say so."""
        self._yaw_target = math.atan2(
            math.sin(self._yaw_target + delta_rad), math.cos(self._yaw_target + delta_rad)
        )
        self._say(MAV_SEVERITY_INFO, "EKF3 IMU0 MAG0 in-flight yaw alignment complete")

    # --- commands -------------------------------------------------------------------------------------
    def set_mode(self, number: int) -> int:
        """MAV_CMD_DO_SET_MODE / SET_MODE: returns a MAV_RESULT (STATUSTEXT on failure)."""
        try:
            mode = Mode(int(number))
        except ValueError:
            self._say(MAV_SEVERITY_WARNING, f"No such mode {number}")
            return MAV_RESULT_FAILED
        if mode in REQUIRES_POSITION and not self.position_ok:
            self._say(MAV_SEVERITY_WARNING, f"Mode change to {mode.name} failed: requires position")
            return MAV_RESULT_FAILED
        if mode != self.mode:
            self.mode = mode
            self._enter_mode()
        return MAV_RESULT_ACCEPTED

    def arm(self, arm: bool, force_param: float = 0.0) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: returns a MAV_RESULT (STATUSTEXT with the reason on refusal)."""
        if arm:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            forced = force_param in FORCE_ARM_MAGIC
            if not forced:
                if self.params["ARMING_CHECK"] != 0 and not self.prearm_ok:
                    initialising = self.origin_set or self.no_gps
                    why = "EKF3 still initialising" if initialising else "Need Position Estimate"
                    self._say(MAV_SEVERITY_CRITICAL, f"PreArm: {why}")
                    return MAV_RESULT_FAILED
                if self.mode in NOT_ARMABLE:
                    self._say(MAV_SEVERITY_CRITICAL, f"Arm: Mode not armable ({self.mode.name})")
                    return MAV_RESULT_FAILED
                if self.mode in REQUIRES_POSITION and not self.position_ok:
                    self._say(MAV_SEVERITY_CRITICAL, "Arm: Mode requires position")
                    return MAV_RESULT_FAILED
            self._arm_now("Arming motors")
            return MAV_RESULT_ACCEPTED
        return self._disarm_command(
            force_param, "Disarm: vehicle is flying (force with 21196)", MAV_RESULT_FAILED, "Disarming motors"
        )

    def _disarm_command(self, force_param: float, refused: str, refused_result: int, text: str) -> int:
        """Disarm on the ground, or anywhere with the force magic; else ``refused`` (a STATUSTEXT)."""
        s = self._state
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if s is not None and not s.landed and force_param != FORCE_DISARM_MAGIC:
            self._say(MAV_SEVERITY_CRITICAL, refused)
            return refused_result
        self._disarm(text)
        return MAV_RESULT_ACCEPTED

    def _arm_now(self, text: str) -> None:
        """Arm: the motors' state from zero, home where the vehicle is, the mode entered afresh."""
        s = self._state
        self.armed = True
        self.armed_at_s = s.t_s if s is not None else 0.0
        self.arm_count += 1
        self.spool = 0.0
        self.unlimited = False
        self.land_complete = True
        if s is not None and (self.origin_set or not self.no_gps):  # no location, no home
            self.home_ned = s.p_ned.copy()
            self.home_set = True
            self.home_changed = True
        self._idle_since = None
        self._enter_mode()
        self._say(MAV_SEVERITY_INFO, text)

    def takeoff(self, alt_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF in GUIDED: climb to ``alt_m`` above home and hold."""
        s = self._state
        if self.mode != Mode.GUIDED or not self.armed or s is None or not math.isfinite(alt_m) or alt_m <= 0:
            return MAV_RESULT_FAILED
        if not s.landed:
            return MAV_RESULT_FAILED
        self._submode = "pos"
        self._p_target = s.p_ned.copy()
        self._p_target[2] = self.home_ned[2] - alt_m
        self._takeoff_d = self._p_target[2]
        self._pc.reset()
        return MAV_RESULT_ACCEPTED

    def attitude_target(
        self, type_mask: int, q: npt.ArrayLike, body_rates: npt.ArrayLike, thrust: float
    ) -> bool:
        """SET_ATTITUDE_TARGET with ArduCopter's rules; True if it was accepted."""
        if self.mode not in GUIDED_MODES:
            return False
        q_ = np.asarray(q, dtype=float).reshape(4)
        rates = np.asarray(body_rates, dtype=float).reshape(3)
        reason = None
        if type_mask & THROTTLE_IGNORE:
            reason = "THROTTLE_IGNORE set"
        elif (type_mask & _RATE_BITS) not in (0, _RATE_BITS):
            reason = "body-rate bits mixed"
        elif not (type_mask & ATTITUDE_IGNORE) and (
            not np.all(np.isfinite(q_)) or abs(float(np.linalg.norm(q_)) - 1.0) > 1e-3
        ):
            reason = "quaternion not unit length"
        elif not (math.isfinite(thrust) and np.all(np.isfinite(rates))):
            reason = "not finite"
        if reason is not None:
            self._reject(reason)
            return False
        use_thrust = bool(int(self.params["GUID_OPTIONS"]) & GUID_OPTION_THRUST_AS_THRUST)
        if self._att_use_thrust and not use_thrust:
            self._reset_z()
        self._att_rates_only = bool(type_mask & ATTITUDE_IGNORE)
        self._att_rates = np.zeros(3) if (type_mask & _RATE_BITS) else rates.copy()
        if not self._att_rates_only:
            self._att_q = q_ / np.linalg.norm(q_)
        elif self._submode != "angle":
            self._att_q = self.q_target.copy()
        self._att_use_thrust = use_thrust
        self._att_thrust = min(1.0, max(-1.0, thrust)) if use_thrust else min(1.0, max(0.0, thrust))
        self._att_time_s = self._state.t_s if self._state is not None else 0.0
        self._timed_out = False
        if self._submode != "angle":
            self._submode = "angle"
            self._takeoff_d = None
        return True

    def _reject(self, reason: str) -> None:
        """ArduCopter's ``mode_guided.init(true)``: stop and hold (see the module docstring)."""
        t = self._state.t_s if self._state is not None else 0.0
        if t - self._rejected_said.get(reason, -math.inf) >= 2.0:  # one STATUSTEXT per reason per 2 s
            self._rejected_said[reason] = t
            self._say(MAV_SEVERITY_WARNING, f"SET_ATTITUDE_TARGET rejected: {reason}")
        self._start_hold()

    # --- mode machinery -----------------------------------------------------------------------------
    def _reset_z(self) -> None:
        s = self._state
        if s is not None:
            self._p_target[2] = s.p_ned[2]
        self._pc.i_z = 0.0

    def _start_hold(self) -> None:
        s = self._state
        if s is None:
            return
        self._att_use_thrust = False
        if self.mode == Mode.GUIDED:
            self._submode = "pos" if not s.landed else "idle"
            self._p_target = self._stopping_point(s, self.LOITER_ACCEL_MPS2)
        else:
            self._submode = "level"
            self._p_target = s.p_ned.copy()
        self._yaw_target = euler_from_quat(s.q_frd2ned)[2]
        self._takeoff_d = None

    @staticmethod
    def _stopping_point(s: VehicleState, accel: float) -> FloatArray:
        p = s.p_ned.copy()
        p[:2] += s.v_ned[:2] * float(np.linalg.norm(s.v_ned[:2])) / (2.0 * accel)
        p[2] += s.v_ned[2] * abs(float(s.v_ned[2])) / (2.0 * 5.0)
        return p

    def _enter_mode(self) -> None:
        s = self._state
        self._pc.reset()
        self._takeoff_d = None
        self._landed_since = None
        self._att_time_s = -math.inf
        self._att_use_thrust = False
        if s is None:
            return
        self._yaw_target = euler_from_quat(s.q_frd2ned)[2]
        accel = self.BRAKE_ACCEL_MPS2 if self.mode == Mode.BRAKE else self.LOITER_ACCEL_MPS2
        self._p_target = self._stopping_point(s, accel)
        if self.mode == Mode.GUIDED:
            self._submode = "idle" if s.landed else "pos"
        elif self.mode == Mode.GUIDED_NOGPS:
            # ArduCopter starts GUIDED_NOGPS in angle control with a level target and thrust 0.5
            self._submode = "level"
        self._rtl_phase = "climb"
        if self.mode == Mode.RTL and s.landed:
            self._rtl_phase = "land"

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._say(MAV_SEVERITY_INFO, text)
        self._submode = "idle"
        self._takeoff_d = None
        self._pc.reset()

    @property
    def position_ok(self) -> bool:
        """The position estimate exists and is placed on the globe (what GUIDED, LOITER ... need)."""
        return self.ekf_ready and self.origin_set

    def set_gps_origin(self) -> bool:
        """SET_GPS_GLOBAL_ORIGIN in the no-GPS mode: the origin is set (once; False if it was, or if
        the vehicle has GPS, whose fix sets it) and home where the vehicle is."""
        if not self.no_gps or self.origin_set:
            return False
        self.origin_set = True
        self.origin_changed = True
        self._say(MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
        s = self._state
        if not self.home_set:
            self.home_ned = s.p_ned.copy() if s is not None else np.zeros(3)
            self.home_set = True
            self.home_changed = True
        return True

    def set_home(self, home_ned: FloatArray | None) -> int:
        """MAV_CMD_DO_SET_HOME / SET_HOME_POSITION: home at ``home_ned`` (EKF-origin NED) or, None,
        where the vehicle is; FAILED without an origin (ArduPilot's set_home needs one)."""
        s = self._state
        if not self.origin_set or (home_ned is None and s is None):
            return MAV_RESULT_FAILED
        self.home_ned = (s.p_ned.copy() if home_ned is None and s is not None
                         else np.asarray(home_ned, dtype=float).reshape(3).copy())
        self.home_set = True
        self.home_changed = True
        return MAV_RESULT_ACCEPTED

    def _check_ekf(self, s: VehicleState) -> None:
        tl = self.timeline
        if self.no_gps:
            if not self.prearm_ok and s.t_s >= tl.prearm_s:
                self.prearm_ok = True
            if not self.ekf_ready and self.prearm_ok and s.t_s >= tl.position_s:
                self.ekf_ready = True
                self._say(MAV_SEVERITY_INFO, "EKF3 IMU0 is using external nav data")
            return
        if not self.origin_set and s.t_s >= tl.origin_s:
            self.origin_set = True
            self.origin_changed = True
            self._say(MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
            if not self.home_set:
                # home = where the vehicle is at GPS lock (ArduPilot sets it once the EKF has a position)
                self.home_ned = s.p_ned.copy()
                self.home_set = True
                self.home_changed = True
        if not self.prearm_ok and self.origin_set and s.t_s >= tl.prearm_s:
            self.prearm_ok = True
        if not self.ekf_ready and self.prearm_ok and s.t_s >= tl.position_s:
            self.ekf_ready = True
            self._say(MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")

    # --- the control step ---------------------------------------------------------------------------
    def update(self, s: VehicleState) -> Actuation:
        """One autopilot step at simulated time ``s.t_s``: mode logic, landing/disarm, controllers."""
        dt_raw = 0.0 if self._last_t is None else max(0.0, s.t_s - self._last_t)
        dt = min(0.1, dt_raw)
        self._last_t = s.t_s
        first = self._state is None
        self._state = s
        if first:
            self._yaw_target = euler_from_quat(s.q_frd2ned)[2]
            self._p_target = s.p_ned.copy()
        self._check_ekf(s)
        roll, pitch, yaw = euler_from_quat(s.q_frd2ned)
        if not self.armed:
            self._pc.reset()
            self._landed_since = None
            self._demand_idle = True
            self.spool = 0.0
            self.unlimited = False
            self.land_complete = True
            return self._out(quat_from_euler(0.0, 0.0, yaw), 0.0, 0.0)

        # land detector (1 s on the ground)
        if s.landed:
            if self._landed_since is None:
                self._landed_since = s.t_s
        else:
            self._landed_since = None
            if self._takeoff_d is not None and s.p_ned[2] < self._takeoff_d + 0.5:
                self._takeoff_d = None
        landed_long = self._landed_since is not None and s.t_s - self._landed_since >= self.LAND_DETECT_S

        mode = self.mode
        if (
            self.DISARM_ON_LAND_COMPLETE
            and mode in (Mode.LAND, Mode.RTL)
            and landed_long
            and (mode == Mode.LAND or self._rtl_phase == "land")
        ):
            self._disarm("Land complete: disarming")
            return self._out(quat_from_euler(0.0, 0.0, yaw), 0.0, 0.0)

        self._demand_idle = False
        act = self._motors(s, dt_raw, self._run_mode(s, dt, yaw))
        idle = s.landed and act.throttle <= self.IDLE_THROTTLE + 1e-9
        if landed_long and idle:
            self.land_complete = True  # the land detector
        if idle:
            if self._idle_since is None:
                self._idle_since = s.t_s
            elif s.t_s - self._idle_since >= self.params["DISARM_DELAY"] > 0:
                self._disarm("Auto disarm: landed")
                return self._out(quat_from_euler(0.0, 0.0, yaw), 0.0, 0.0)
        else:
            self._idle_since = None
        return act

    def _motors(self, s: VehicleState, dt: float, act: Actuation) -> Actuation:
        """The spool states after arming (module docstring): zero in the arming delay, then the
        spin-up of GROUND_IDLE, then THROTTLE_UNLIMITED."""
        if self.in_arming_delay:
            self.spool = 0.0
            self.unlimited = False
            self.throttle_out = 0.0
            return Actuation(act.q_target_frd2ned, 0.0)
        spool_time = self.params["MOT_SPOOL_TIME"]
        if self.armed_at_s is not None:  # the spin-up starts when the arming delay ends
            dt = min(dt, s.t_s - (self.armed_at_s + self.arming_delay_s))
        step = math.inf if spool_time <= 0.0 else max(0.0, dt) / spool_time
        if s.landed and self._demand_idle:  # GROUND_IDLE, nothing asked: to (or back to) ground idle
            self.unlimited = False
            self.spool += min(step, max(-step, self.GROUND_IDLE_SPOOL - self.spool))
            return act
        if not self.unlimited:  # GROUND_IDLE, a throttle wanted: spin up to MOT_SPIN_MIN
            self.spool = min(1.0, self.spool + step)
            if self.spool < 1.0:
                self.throttle_out = min(act.throttle, self.IDLE_THROTTLE)
                return Actuation(act.q_target_frd2ned, self.throttle_out)
            self.unlimited = True  # SPOOLING_UP ends at once (the mode asked zero while landed)
            self.land_complete = False
        elif self.land_complete and act.throttle > self.IDLE_THROTTLE:
            self.land_complete = False  # landed, motors unlimited, a throttle asked: taking off
        return act
    def _out(self, q: FloatArray, throttle_in: float, throttle_out: float) -> Actuation:
        self.q_target = q
        self.throttle_in = throttle_in
        self.throttle_out = min(1.0, max(0.0, throttle_out))
        return Actuation(q, self.throttle_out)

    def _idle(self, yaw: float) -> Actuation:
        self._pc.reset()
        self._demand_idle = True
        return self._out(quat_from_euler(0.0, 0.0, yaw), 0.0, self.IDLE_THROTTLE)

    def _throttle_from_accel(self, s: VehicleState, a_down: float) -> tuple[float, float]:
        """(throttle before boost, after boost) for a vertical acceleration demand (NED down)."""
        t_in = self.params["MOT_THST_HOVER"] * (GRAVITY_MPS2 - a_down) / GRAVITY_MPS2
        t_in = min(1.0, max(0.0, t_in))
        return t_in, self._boost(t_in, s)

    def _boost(self, t: float, s: VehicleState) -> float:
        if self.params["ATC_ANGLE_BOOST"] >= 1:
            return angle_boost(t, cos_tilt(s.q_frd2ned))
        return t

    def _hold(
        self,
        s: VehicleState,
        dt: float,
        p_target: FloatArray,
        speed_max: float,
        accel_max: float,
        vd_ff: float = 0.0,
    ) -> Actuation:
        """Fly to / hold ``p_target`` (NED) with the cascade; vd_ff is a vertical velocity feed-forward."""
        a_ne = self._pc.xy_accel(
            s.p_ned,
            s.v_ned,
            p_target[:2],
            speed_max,
            min(accel_max, GRAVITY_MPS2 * math.tan(self._tilt_max)),
            dt,
        )
        q = attitude_from_accel(a_ne, self._yaw_target, self._tilt_max)
        a_d = self._pc.z_accel(
            float(s.p_ned[2]),
            float(s.v_ned[2]),
            float(p_target[2]),
            vd_ff,
            self._speed_up,
            self._speed_dn,
            dt,
        )
        t_in, t_out = self._throttle_from_accel(s, a_d)
        return self._out(q, t_in, t_out)

    def _alt_hold(self, s: VehicleState, dt: float, q: FloatArray, climb_up_mps: float) -> Actuation:
        """Attitude ``q`` with the altitude loop following a climb rate (the climb-rate thrust mode)."""
        # the altitude target moves with the climb rate, kept within 2 m of the vehicle
        d_t = self._p_target[2] - climb_up_mps * dt
        d_t = min(float(s.p_ned[2]) + 2.0, max(float(s.p_ned[2]) - 2.0, d_t))
        self._p_target[2] = d_t
        a_d = self._pc.z_accel(
            float(s.p_ned[2]), float(s.v_ned[2]), d_t, -climb_up_mps, self._speed_up, self._speed_dn, dt
        )
        t_in, t_out = self._throttle_from_accel(s, a_d)
        return self._out(q, t_in, t_out)

    def _run_mode(self, s: VehicleState, dt: float, yaw: float) -> Actuation:
        mode = self.mode
        if mode == Mode.STABILIZE:
            if s.landed:
                return self._idle(yaw)
            t_in = self.params["MOT_THST_HOVER"]
            return self._out(quat_from_euler(0.0, 0.0, self._yaw_target), t_in, self._boost(t_in, s))
        if mode in (Mode.LOITER, Mode.BRAKE):
            if s.landed:
                self._p_target = s.p_ned.copy()
                return self._idle(yaw)
            accel = self.BRAKE_ACCEL_MPS2 if mode == Mode.BRAKE else self.LOITER_ACCEL_MPS2
            return self._hold(s, dt, self._p_target, self.params["WPNAV_SPEED"] / 100.0, accel)
        if mode == Mode.LAND:
            return self._land(s, dt, yaw)
        if mode == Mode.RTL:
            return self._rtl(s, dt, yaw)
        # GUIDED / GUIDED_NOGPS
        if self._submode == "angle":
            return self._angle(s, dt, yaw)
        if self._submode == "level":
            if s.landed:
                self._p_target[2] = s.p_ned[2]
                return self._idle(yaw)
            return self._alt_hold(s, dt, quat_from_euler(0.0, 0.0, self._yaw_target), 0.0)
        if self._submode == "pos" and (not s.landed or self._takeoff_d is not None):
            return self._hold(
                s, dt, self._p_target, self.params["WPNAV_SPEED"] / 100.0, self.LOITER_ACCEL_MPS2
            )
        self._p_target = s.p_ned.copy()
        return self._idle(yaw)

    def _angle(self, s: VehicleState, dt: float, yaw: float) -> Actuation:
        timeout = max(self.params["GUID_TIMEOUT"], 0.1)
        if s.t_s - self._att_time_s > timeout:
            if not self._timed_out:
                self._timed_out = True
                # level at the current target yaw, zero rates, climb rate 0; thrust mode off
                self._yaw_target = euler_from_quat(self._att_q)[2]
                if self._att_use_thrust:
                    self._att_use_thrust = False
                    self._reset_z()
                self._att_rates = np.zeros(3)
                self._att_rates_only = False
            q = quat_from_euler(0.0, 0.0, self._yaw_target)
            if s.landed:
                self._p_target[2] = s.p_ned[2]
                return self._idle(yaw)
            return self._alt_hold(s, dt, q, 0.0)
        # body rates: flown (integrated into the target) when the attitude is ignored; as a feed-forward
        # next to a quaternion they are accepted but not used (the physics' loop takes an attitude only)
        if self._att_rates_only:
            self._att_q = _quat_integrate_body_rates(self._att_q, self._att_rates, dt)
        q = self._att_q
        if self._att_use_thrust:
            t = max(0.0, self._att_thrust)
            return self._out(q, t, self._boost(t, s))
        climb = climb_rate_from_thrust(self._att_thrust, self._speed_up, self._speed_dn)
        if s.landed and climb <= 0.0:
            self._p_target[2] = s.p_ned[2]
            return self._idle(yaw)
        return self._alt_hold(s, dt, q, climb)

    def _land(self, s: VehicleState, dt: float, yaw: float) -> Actuation:
        if s.landed:
            return self._idle(yaw)
        height = float(self.home_ned[2] - s.p_ned[2])
        rate = self._speed_dn if height > self.LAND_SLOW_BELOW_M else self.params["LAND_SPEED"] / 100.0
        # the altitude target is the vehicle's own height, so the vertical loop tracks the descent rate
        p_t = np.array([self._p_target[0], self._p_target[1], s.p_ned[2]])
        return self._hold(s, dt, p_t, self.params["WPNAV_SPEED"] / 100.0, self.LOITER_ACCEL_MPS2, vd_ff=rate)

    def _rtl(self, s: VehicleState, dt: float, yaw: float) -> Actuation:
        if self._rtl_phase == "land":
            self._p_target[:2] = self.home_ned[:2]
            return self._land(s, dt, yaw)
        rtl_d = float(self.home_ned[2] - self.params["RTL_ALT"] / 100.0)
        if self._rtl_phase == "climb":
            target_d = min(rtl_d, float(self._p_target[2]))
            self._p_target[2] = target_d
            if s.p_ned[2] <= target_d + 0.5:
                self._rtl_phase = "return"
            return self._hold(
                s,
                dt,
                np.array([self._p_target[0], self._p_target[1], target_d]),
                self.params["WPNAV_SPEED"] / 100.0,
                self.LOITER_ACCEL_MPS2,
            )
        # return
        target = np.array([self.home_ned[0], self.home_ned[1], self._p_target[2]])
        if (
            float(np.linalg.norm(s.p_ned[:2] - self.home_ned[:2])) < self.RTL_NEAR_HOME_M
            and float(np.linalg.norm(s.v_ned[:2])) < 0.5
        ):
            self._rtl_phase = "land"
            self._p_target[:2] = self.home_ned[:2]
        return self._hold(s, dt, target, self.params["WPNAV_SPEED"] / 100.0, self.LOITER_ACCEL_MPS2)


# --- the PX4 personality (``mavguide-sitl --autopilot px4``) -------------------------------------------
# Measured on PX4 SITL with SIH (PX4 main of 2026-03-02, airframe 10040 sihsim_quadx; docs/sitl.md,
# "PX4 personality"); [S] = read in PX4's source, path in PX4-Autopilot.

MAV_AUTOPILOT_PX4 = 12
MAV_STATE_UNINIT = 0
MAV_STATE_CRITICAL = 5
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_TYPE_GCS = 6

PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: the main mode in byte 2, the sub mode in byte 3 (px4_custom_mode.h)."""
    return ((int(sub) & 0xFF) << 24) | ((int(main) & 0xFF) << 16)


class Px4Mode(IntEnum):
    """The PX4 modes the personality knows, as their custom_mode (heartbeat) values."""

    MANUAL = px4_custom_mode(PX4_MAIN_MANUAL)
    ALTCTL = px4_custom_mode(PX4_MAIN_ALTCTL)
    POSCTL = px4_custom_mode(PX4_MAIN_POSCTL)
    AUTO_LOITER = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
    AUTO_RTL = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL)
    AUTO_LAND = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
    OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)
    STABILIZED = px4_custom_mode(PX4_MAIN_STABILIZED)


#: what each PX4 mode flies with here (the controllers are the ArduCopter personality's own)
_PX4_BEHAVIOUR = {
    Px4Mode.MANUAL: Mode.STABILIZE,
    Px4Mode.ALTCTL: Mode.STABILIZE,
    Px4Mode.STABILIZED: Mode.STABILIZE,
    Px4Mode.POSCTL: Mode.LOITER,
    Px4Mode.AUTO_LOITER: Mode.LOITER,
    Px4Mode.AUTO_RTL: Mode.RTL,
    Px4Mode.AUTO_LAND: Mode.LAND,
    Px4Mode.OFFBOARD: Mode.GUIDED_NOGPS,
}
_PX4_NEEDS_POSITION = frozenset({Px4Mode.POSCTL, Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND})
_PX4_MANUAL_MODES = frozenset({Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.POSCTL, Px4Mode.STABILIZED})
_PX4_AUTO_MODES = frozenset({Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND})

#: measured: EKF origin 0.77 s after boot, LOCAL_POSITION_NED streaming before the first heartbeat
#: (~1 s), "Ready for takeoff!" within a few seconds (arming worked at ~5 s)
PX4_TIMELINE = BootTimeline(origin_s=0.77, prearm_s=4.0, position_s=0.5)
#: measured: the first HOME_POSITION carries time_usec ~2.17 s after boot
PX4_HOME_S = 2.17
PX4_RTL_MIN_DIST_M = 10.0
#: [S] Commander runs its health and arming checks (the offboard signal among them) every 100 ms
PX4_CHECK_PERIOD_S = 0.1


def px4_param_specs() -> dict[str, ParamSpec]:
    """PX4's parameters the personality uses, with the defaults read back from PX4 SITL (SIH)."""
    return {
        "MAV_SYS_ID": ParamSpec(1, PARAM_INT32, 1, 250, "MAVLink system id (applied at boot)"),
        "COM_OF_LOSS_T": ParamSpec(
            1.0, PARAM_REAL32, 0.0, 60.0, "s: an offboard setpoint older = signal lost"
        ),
        "COM_OBL_RC_ACT": ParamSpec(
            0, PARAM_INT32, 0, 5, "offboard loss: 0 Position, 1 Altitude, 2 Manual (no RC: NAV_RCL_ACT), "
            "3 Return, 4 Land, 5 Hold"
        ),
        "NAV_RCL_ACT": ParamSpec(2, PARAM_INT32, 1, 3, "manual control lost: 1 Hold, 2 Return, 3 Land"),
        "COM_RC_IN_MODE": ParamSpec(1, PARAM_INT32, 0, 4, "manual control source (none connected here)"),
        "COM_RCL_EXCEPT": ParamSpec(0, PARAM_INT32, 0, 31, "RC loss exceptions (not modelled)"),
        "NAV_DLL_ACT": ParamSpec(0, PARAM_INT32, 0, 0, "data link loss action (0: disabled)"),
        "COM_FAIL_ACT_T": ParamSpec(5.0, PARAM_REAL32, 0.0, 25.0, "s of Hold before a failsafe action "
                                    "(not applied to offboard loss)"),
        "COM_SPOOLUP_TIME": ParamSpec(1.0, PARAM_REAL32, 0.0, 30.0, "s; gates manual throttle and auto "
                                      "take-off only, not OFFBOARD"),
        "COM_DISARM_PRFLT": ParamSpec(10.0, PARAM_REAL32, -1.0, 20.0, "s armed without take-off -> disarm"),
        "COM_DISARM_LAND": ParamSpec(2.0, PARAM_REAL32, -1.0, 20.0, "s after landing detected -> disarm"),
        "COM_ARM_WO_GPS": ParamSpec(1, PARAM_INT32, 0, 2, "arming without GPS allowed"),
        "MAV_FWDEXTSP": ParamSpec(1, PARAM_INT32, 0, 1, "1: SET_ATTITUDE_TARGET is accepted"),
        "MPC_THR_HOVER": ParamSpec(0.5, PARAM_REAL32, 0.125, 0.6875, "hover thrust of the position "
                                   "modes (not used in OFFBOARD)"),
        "RTL_RETURN_ALT": ParamSpec(30.0, PARAM_REAL32, 2.0, 150.0, "m above home on the way back"),
    }


def _int32_as_float(v: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", int(v)))[0])


def _float_as_int32(f: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", float(f)))[0])


class Px4Autopilot(Autopilot):
    """PX4 as measured on PX4 SITL with SIH (docs/sitl.md, "PX4 personality"), on the same controllers.

    * HEARTBEAT: autopilot 12, custom_mode = main mode << 16 | sub mode << 24, boot mode AUTO.LOITER
      (Hold) with base_mode 29; system_status UNINIT while the checks fail, STANDBY when they pass
      ([S] streams/HEARTBEAT.hpp), ACTIVE armed, CRITICAL in a failsafe.
    * MAV_CMD_DO_SET_MODE(param1 base mode with CUSTOM_MODE_ENABLED, param2 main, param3 sub).
      Disarmed, OFFBOARD is accepted with no setpoint stream (the user-intended mode, no fallback).
      Armed, OFFBOARD needs the offboard signal.
    * The offboard signal: the last SET_ATTITUDE_TARGET with the attitude or the body rates not
      ignored is younger than COM_OF_LOSS_T (1 s), checked every 100 ms. Arming in OFFBOARD without it
      is TEMPORARILY_REJECTED ("Arming denied: Resolve system health failures first"); arming in other
      modes does not need it. Armed in OFFBOARD without it: the mode falls back (COM_OBL_RC_ACT; 0-2
      with no RC are replaced by NAV_RCL_ACT, default Return) at the next check, without
      COM_FAIL_ACT_T's delay, "Failsafe activated"; the fallback clears when the signal returns (the
      user-intended mode stays OFFBOARD) and after a disarm.
    * SET_ATTITUDE_TARGET (MAV_FWDEXTSP 1) counts as the stream in any mode, flies only in OFFBOARD:
      the attitude unless bit 7, the body rates unless both roll and pitch rate bits are set; thrust is
      the normalized collective thrust straight to the motors: not clamped by the autopilot (the
      ATTITUDE_TARGET echo shows |thrust|, the motors saturate at 0 and 1), no hover rescaling, no
      tilt compensation, no arming delay and no spool-up.
    * Auto-disarm: COM_DISARM_PRFLT (+ COM_SPOOLUP_TIME) armed on the ground without a take-off;
      COM_DISARM_LAND after "Landing detected" (1 s on the ground after a flight): "Disarmed by landing".
    * STATUSTEXT only to GCS-type heartbeat peers (the link); INT32 parameters byte-wise in
      PARAM_VALUE / PARAM_SET.
    """

    MAV_AUTOPILOT = MAV_AUTOPILOT_PX4
    NAV_MODES = {
        "LAND": int(Px4Mode.AUTO_LAND), "RTL": int(Px4Mode.AUTO_RTL), "LOITER": int(Px4Mode.AUTO_LOITER)
    }
    STATUSTEXT_NEEDS_GCS = True
    DISARM_ON_LAND_COMPLETE = False

    def __init__(
        self,
        params: dict[str, float] | None = None,
        timeline: BootTimeline | None = None,
    ) -> None:
        specs = px4_param_specs()
        hover = float((params or {}).get("MPC_THR_HOVER", specs["MPC_THR_HOVER"].default))
        super().__init__(hover_throttle_param=hover, timeline=timeline or PX4_TIMELINE, arming_delay_s=0.0)
        # the controllers' own settings (internal, ArduCopter names): thrust is thrust, no angle boost,
        # no spool-up, no ArduCopter idle disarm (PX4's own below)
        internal = {"GUID_OPTIONS": 8.0, "ATC_ANGLE_BOOST": 0.0, "MOT_SPOOL_TIME": 0.0, "DISARM_DELAY": 0.0}
        self.params.update(internal)
        self.specs = specs
        for k, s in specs.items():
            self.params[k] = float(s.default)
        for k, v in (params or {}).items():
            self.param_set(k, v)
        self.sysid = int(self.params["MAV_SYS_ID"])
        #: the user-intended mode and the failsafe fallback (None: none active)
        self.px4_mode = Px4Mode.AUTO_LOITER
        self.fallback: Px4Mode | None = None
        self.mode = _PX4_BEHAVIOUR[self.px4_mode]
        #: simulated time of the last SET_ATTITUDE_TARGET that counts as the offboard stream
        self.offboard_sp_s = -math.inf
        self.offboard_signal_ok = False
        self._offboard_attitude = False
        self._next_check_s = 0.0
        self.origin_set_at_s = math.nan
        self.home_set_at_s = math.nan
        self._said_preflight = False
        self._took_off = False
        self._ground_since: float | None = None
        self._landing_detected_s: float | None = None

    # --- identity -------------------------------------------------------------------------------
    @property
    def nav_mode(self) -> Px4Mode:
        """The live mode (the fallback while one is active)."""
        return self.fallback if self.fallback is not None else self.px4_mode

    @property
    def custom_mode(self) -> int:
        return int(self.nav_mode)

    @property
    def mode_name(self) -> str:
        name = self.nav_mode.name
        return name.replace("_", ".", 1) if self.nav_mode in _PX4_AUTO_MODES else name

    @property
    def base_mode(self) -> int:
        m = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            m |= MAV_MODE_FLAG_SAFETY_ARMED
        nav = self.nav_mode
        if nav in _PX4_MANUAL_MODES:
            m |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        elif nav in _PX4_AUTO_MODES:
            m |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
        elif nav == Px4Mode.OFFBOARD and self._offboard_attitude:
            m |= MAV_MODE_FLAG_STABILIZE_ENABLED  # [S] control_mode.cpp: attitude control enabled
        return m

    @property
    def system_status(self) -> int:
        if self.armed:
            return MAV_STATE_CRITICAL if self.fallback is not None else MAV_STATE_ACTIVE
        return MAV_STATE_STANDBY if self._arm_denied() is None else MAV_STATE_UNINIT

    @property
    def landed_state(self) -> int:
        if not self.armed or not self._took_off or self._landing_detected_s is not None:
            return MAV_LANDED_STATE_ON_GROUND
        if self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == "land"):
            return MAV_LANDED_STATE_LANDING
        return MAV_LANDED_STATE_IN_AIR

    # --- parameters -------------------------------------------------------------------------------
    def param_set(self, name: str, value: float) -> bool:
        if not super().param_set(name, value):
            return False
        if name == "MPC_THR_HOVER":
            self.params["MOT_THST_HOVER"] = self.params[name]
        elif name == "RTL_RETURN_ALT":
            self.params["RTL_ALT"] = self.params[name] * 100.0
        return True

    def param_wire(self, name: str) -> float:
        """PX4 sends INT32 parameters byte-wise: the int's bytes in the float field."""
        if self.specs[name].mav_type == PARAM_INT32:
            return _int32_as_float(int(self.params[name]))
        return float(self.params[name])

    def param_set_wire(self, name: str, wire_value: float) -> bool:
        spec = self.specs.get(name)
        if spec is not None and spec.mav_type == PARAM_INT32:
            return self.param_set(name, float(_float_as_int32(wire_value)))
        return self.param_set(name, float(wire_value))

    # --- modes ------------------------------------------------------------------------------------
    def _fly(self, mode: Px4Mode) -> None:
        behaviour = _PX4_BEHAVIOUR[mode]
        st = self._state
        if mode == Px4Mode.AUTO_RTL and st is not None:
            # [S] navigator/rtl_params.c: within RTL_MIN_DIST (10 m) of home the return altitude is
            # only what the RTL_CONE_ANG (45 deg) cone asks, not RTL_RETURN_ALT
            dist = float(np.linalg.norm(st.p_ned[:2] - self.home_ned[:2]))
            alt = self.params["RTL_RETURN_ALT"]
            if dist < PX4_RTL_MIN_DIST_M:
                alt = min(alt, max(float(self.home_ned[2] - st.p_ned[2]), dist))
            self.params["RTL_ALT"] = alt * 100.0
        if behaviour != self.mode:
            self.mode = behaviour
            self._enter_mode()

    def set_mode(self, number: int) -> int:
        """A PX4 custom_mode value: ACCEPTED or TEMPORARILY_REJECTED (Commander's answers)."""
        try:
            mode = Px4Mode(int(number))
        except ValueError:
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode in _PX4_NEEDS_POSITION and not self.position_ok:
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode == Px4Mode.OFFBOARD and self.armed and not self.offboard_signal_ok:
            return MAV_RESULT_TEMPORARILY_REJECTED
        self.px4_mode = mode
        self.fallback = None
        self._fly(mode)
        return MAV_RESULT_ACCEPTED

    def set_px4_mode(self, base_mode: float, main: float, sub: float) -> int:
        """MAV_CMD_DO_SET_MODE as PX4 reads it: param1 base mode, param2 main mode, param3 sub mode."""
        vals = (base_mode, main, sub)
        if not all(math.isfinite(v) for v in vals) or not int(base_mode) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        main_i = int(main)
        return self.set_mode(px4_custom_mode(main_i, int(sub) if main_i == PX4_MAIN_AUTO else 0))

    def _arm_denied(self) -> str | None:
        if not self.prearm_ok:
            return "Resolve system health failures first"
        if self.px4_mode == Px4Mode.OFFBOARD and not self.offboard_signal_ok:
            return "Resolve system health failures first"
        if self.px4_mode in _PX4_NEEDS_POSITION and not self.position_ok:
            return "Resolve system health failures first"
        return None

    def arm(self, arm: bool, force_param: float = 0.0) -> int:
        if arm:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            why = None if force_param == FORCE_DISARM_MAGIC else self._arm_denied()
            if why is not None:
                self._say(MAV_SEVERITY_CRITICAL, f"Arming denied: {why}")
                return MAV_RESULT_TEMPORARILY_REJECTED
            self._took_off = False
            self._ground_since = None
            self._landing_detected_s = None
            self._arm_now("Armed by external command")
            return MAV_RESULT_ACCEPTED
        return self._disarm_command(
            force_param, "Disarming denied: not landed", MAV_RESULT_TEMPORARILY_REJECTED,
            "Disarmed by external command",
        )

    def _disarm(self, text: str) -> None:
        super()._disarm(text)
        self.fallback = None
        self._fly(self.px4_mode)  # the heartbeat shows the user-intended mode again

    def takeoff(self, alt_m: float) -> int:
        return MAV_RESULT_UNSUPPORTED  # AUTO.TAKEOFF is not modelled

    # --- SET_ATTITUDE_TARGET ----------------------------------------------------------------------
    def attitude_target(
        self, type_mask: int, q: npt.ArrayLike, body_rates: npt.ArrayLike, thrust: float
    ) -> bool:
        if self.params["MAV_FWDEXTSP"] < 1:
            return False
        use_att = not type_mask & ATTITUDE_IGNORE
        both = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE
        use_rates = (type_mask & both) != both
        q_ = np.asarray(q, dtype=float).reshape(4)
        rates = np.asarray(body_rates, dtype=float).reshape(3)
        if not (use_att or use_rates) or not math.isfinite(thrust):
            return False
        if use_att and (not np.all(np.isfinite(q_)) or float(np.linalg.norm(q_)) < 1e-6):
            return False
        if use_rates and not np.all(np.isfinite(rates)):
            return False
        self.offboard_sp_s = self._state.t_s if self._state is not None else 0.0
        self._offboard_attitude = bool(use_att)
        if self.nav_mode != Px4Mode.OFFBOARD:
            return True  # [S] only counts as "stream present" outside OFFBOARD
        self._att_rates_only = not use_att
        self._att_rates = np.zeros(3) if not use_rates else rates.copy()
        if type_mask & BODY_YAW_RATE_IGNORE:
            self._att_rates[2] = 0.0
        if use_att:
            self._att_q = q_ / np.linalg.norm(q_)
        elif self._submode != "angle":
            self._att_q = self.q_target.copy()
        self._att_use_thrust = True
        self._att_thrust = float(thrust)
        self._att_time_s = self.offboard_sp_s
        self._submode = "angle"
        return True

    def _angle(self, s: VehicleState, dt: float, yaw: float) -> Actuation:
        """OFFBOARD attitude: the last setpoint held (the offboard check, not a timeout, ends it)."""
        if self._att_rates_only:
            self._att_q = _quat_integrate_body_rates(self._att_q, self._att_rates, dt)
        t = self._att_thrust
        return self._out(self._att_q, abs(t), t)

    # --- the control step -------------------------------------------------------------------------
    def _check_ekf(self, s: VehicleState) -> None:
        tl = self.timeline
        if not self._said_preflight:
            self._said_preflight = True
            self._say(MAV_SEVERITY_CRITICAL, "Preflight Fail: heading estimate not stable")
        if not self.ekf_ready and s.t_s >= tl.position_s:
            self.ekf_ready = True
        if not self.origin_set and s.t_s >= tl.origin_s:
            self.origin_set = True
            self.origin_changed = True
            self.origin_set_at_s = s.t_s
        if not self.home_set and self.origin_set and s.t_s >= max(PX4_HOME_S, tl.origin_s):
            self.home_ned = s.p_ned.copy()
            self.home_set = True
            self.home_changed = True
            self.home_set_at_s = s.t_s
        if not self.prearm_ok and self.origin_set and s.t_s >= tl.prearm_s:
            self.prearm_ok = True
            self._say(MAV_SEVERITY_INFO, "Ready for takeoff!")

    def _offboard_loss_mode(self) -> Px4Mode:
        act = int(self.params["COM_OBL_RC_ACT"])
        if act <= 2:  # Position / Altitude / Manual need manual control; there is none: NAV_RCL_ACT
            rcl = int(self.params["NAV_RCL_ACT"])
            return {1: Px4Mode.AUTO_LOITER, 3: Px4Mode.AUTO_LAND}.get(rcl, Px4Mode.AUTO_RTL)
        return {3: Px4Mode.AUTO_RTL, 4: Px4Mode.AUTO_LAND}.get(act, Px4Mode.AUTO_LOITER)

    def _check_offboard(self, s: VehicleState) -> None:
        """Commander's 10 Hz check: the offboard signal, and the mode fallback it drives."""
        if s.t_s < self._next_check_s:
            return
        self._next_check_s = (math.floor(s.t_s / PX4_CHECK_PERIOD_S + 1e-9) + 1) * PX4_CHECK_PERIOD_S
        self.offboard_signal_ok = s.t_s - self.offboard_sp_s < self.params["COM_OF_LOSS_T"]
        want = None
        if self.armed and self.px4_mode == Px4Mode.OFFBOARD and not self.offboard_signal_ok:
            want = self._offboard_loss_mode()
        if want != self.fallback:
            if want is not None and self.fallback is None:
                self._say(MAV_SEVERITY_CRITICAL, "Failsafe activated")
            self.fallback = want
            self._fly(self.nav_mode)

    def update(self, s: VehicleState) -> Actuation:
        if self._state is not None:
            self._check_offboard(s)
        act = super().update(s)
        if self.armed:
            self._auto_disarm(s)
            if not self.armed:
                return self._out(quat_from_euler(0.0, 0.0, euler_from_quat(s.q_frd2ned)[2]), 0.0, 0.0)
        return act

    def _auto_disarm(self, s: VehicleState) -> None:
        """COM_DISARM_PRFLT without a take-off, COM_DISARM_LAND after a landing ([S] Commander.cpp)."""
        if not s.landed:
            self._took_off = True
            self._ground_since = None
            self._landing_detected_s = None
            return
        if self._ground_since is None:
            self._ground_since = s.t_s
        armed_at = self.armed_at_s if self.armed_at_s is not None else s.t_s
        if not self._took_off:
            prflt = self.params["COM_DISARM_PRFLT"]
            if prflt > 0 and s.t_s - armed_at >= prflt + self.params["COM_SPOOLUP_TIME"]:
                self._disarm("Disarmed by auto preflight disarming")
            return
        if self._landing_detected_s is None and s.t_s - self._ground_since >= self.LAND_DETECT_S:
            self._landing_detected_s = s.t_s
            self._say(MAV_SEVERITY_INFO, "Landing detected")
        land = self.params["COM_DISARM_LAND"]
        if self._landing_detected_s is not None and land >= 0 and s.t_s - self._landing_detected_s >= land:
            self._disarm("Disarmed by landing")
