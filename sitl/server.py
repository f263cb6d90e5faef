"""The SITL's real-time loop: physics at its rate, the autopilot at 100 Hz, MAVLink, the log.

Time. Simulated time advances in physics steps (``sitl.physics``, 500 Hz) paced by the wall clock
times ``speedup``: after each wake-up the loop runs every step that is due (several per wake-up at
high speedups) and then sleeps in ``select`` on the sockets until the next step is due or a
datagram arrives. The autopilot (modes, GUID_TIMEOUT, the position-estimate delay), the streams and
``time_boot_ms`` all run on simulated time. If the machine cannot keep up, the simulation runs
slower than asked (it never skips steps) and says so once on stdout.

Faults (``sitl.faults``, ``SitlConfig.faults``). Schedules run on simulated time since the
process started. Datagram faults live in the link. Here: LOCAL_POSITION_NED is not sent while the
position is frozen; the REPORTED position (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD
altitude) carries the sum of past position jumps while the autopilot keeps flying the true state
(as ArduPilot shifts its targets on an EKF reset, so the vehicle does not move); and at each
restart time the AUTOPILOT reboots while the physics continues: a fresh
:class:`sitl.autopilot.Autopilot` (time_boot_ms from 0, STABILIZE, disarmed, motors stopped, the
origin, pre-arm and position estimate again on the boot timeline, home re-set; parameters keep
their current values, as if stored in EEPROM, and so do the mission, the fence and the rally points
of :class:`sitl.mission_store.MissionStore`, while an upload that ran is lost), and the link's
sequence numbers and stream rates start afresh. A vehicle in the air therefore falls to the ground,
as a real flight controller that reboots in flight would let it. The ground-truth log keeps the
process's simulated time.

Like the real one (docs/ardupilot-sitl.md), by default; each has an option to switch it off:

* Frames. The physics works in NED around HOME (the start location, ``cfg.home``; the ground is
  D = 0); the obstacles and the ground-truth log are in that frame. The EKF origin is set at "GPS
  lock" from a noisy fix: ``origin_offset_ned`` (the origin's NED position relative to home) is a
  seeded draw, 0.5-0.9 m horizontally in any direction and 0-0.15 m higher (real SITL: 0.67 m east,
  0.12 m south, 9 cm higher), or ``cfg.origin_offset_ned`` (``--origin-offset``; 0,0,0 = origin at
  home). Everything the autopilot and the link see is in EKF-origin NED, p_ekf = p_home - offset,
  so LOCAL_POSITION_NED starts at home's position in that frame (-offset), not at (0, 0, 0);
  GPS_GLOBAL_ORIGIN is the origin, HOME_POSITION the start location.
* Boot timeline (``sitl.autopilot.REAL_TIMELINE``: origin 18.5 s, pre-arm 22 s, position 40 s;
  ``quick_boot``: ``QUICK_TIMELINE``, all within 1.5 s; ``ekf_delay_s`` puts all three at one time).
* Heading ``heading_deg`` (-4.7 deg) reported at start. Until the EKF's in-flight yaw alignment,
  3.5 s after the first arming, the reported yaw is off the true one by a seeded 1-3 deg (either
  sign; the true heading at start is ``heading_deg`` minus that error) and the
  attitude targets are flown in that estimated frame; at the alignment the reported yaw steps to the
  true one ("EKF3 IMU0 MAG0 in-flight yaw alignment complete"), the autopilot shifts its own yaw
  target with it and nothing else moves (no position jump). ``yaw_reset=False``: no error, no step.
* Ground strike: every touchdown faster than 0.1 m/s, at most one per simulated second, prints
  "SIM Hit ground at X m/s" (X = the downward speed; ArduPilot's SIM_Aircraft text and rule, which
  reports any touchdown, also LAND's at 0.5 m/s) on stdout and sends it as a STATUSTEXT.
* The vehicle is :func:`sitl.params.sitl_params`: real SITL's hover throttle 0.369 and ArduPilot
  SITL's inflow loss, momentum drag and body drag, fitted to real SITL's throttle and pitch steps
  (``drag_n_per_mps`` other than its default 0.35: the paper vehicle with that linear horizontal
  drag instead). MOT_THST_HOVER is its true hover throttle / 0.946 = 0.39 (``hover_param_exact``:
  equal), the motors wait 2 s after arming and spin up for MOT_SPOOL_TIME (``sitl.autopilot``), the
  link streams nothing but HEARTBEAT until asked (``stream_defaults``) and forwards another ground
  station's heartbeats (``gcs_heartbeats``).

Order within one autopilot tick (every 5th physics step): read the sockets and handle the
messages, run the autopilot on the true state, send STATUSTEXTs; then the physics steps with the
new attitude target and throttle held; stream messages are sent at the step when they are due.
"""

from __future__ import annotations

import math
import select
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt

from mavguide.guidance.polytope import Polytope
from sitl.attitude_control import ARDUCOPTER_LIKE, PAPER, quat_mul
from sitl.autopilot import (
    ARMING_DELAY_S,
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    QUICK_TIMELINE,
    REAL_TIMELINE,
    Actuation,
    Autopilot,
    BootTimeline,
    Px4Autopilot,
    VehicleState,
    quat_from_euler,
)
from sitl.faults import FaultConfig
from sitl.groundtruth import GroundTruthLog
from sitl.link import ML, GeoOrigin, Link, ned_to_lla
from sitl.mission_store import FENCE, MISSION, RALLY, MissionStore, StoredItem
from sitl.params import (
    DRAG_SITL_N_PER_MPS,
    TRUE_HOVER_PER_MOT_THST_HOVER,
    VehicleParams,
    nominal_params,
    params_for_seed,
    sitl_params,
)
from sitl.physics import DEFAULT_DT_S, QuadBatch
from sitl.world import Disturbance

FloatArray = npt.NDArray[np.float64]
LOCAL_POSITION_NED_ID = ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED

DEFAULT_HOME = GeoOrigin(-35.363261, 149.165230, 584.0)
#: PX4 SITL's home (measured HOME_POSITION: 47.3977379, 8.5455963; the origin's altitude 489.056 m)
PX4_HOME = GeoOrigin(47.3977379, 8.5455963, 489.0)
#: PX4 SITL's heading at start (measured: -0.1 deg, about north)
PX4_HEADING_DEG = -0.1
AUTOPILOTS = ("ardupilot", "px4")
#: PX4 SIH quad's hover thrust: 1 kg x 9.80665 / (4 x SIH_T_MAX 5 N)
PX4_SIH_HOVER_THRUST = 9.80665 / 20.0
DEFAULT_UDP = ("127.0.0.1", 5760)
AUTOPILOT_RATE_HZ = 100.0
STATUS_PERIOD_S = 10.0  # wall time between progress lines
GAINS = {"arducopter": ARDUCOPTER_LIKE, "paper": PAPER}
#: real ArduCopter SITL's heading at start (docs/ardupilot-sitl.md)
DEFAULT_HEADING_DEG = -4.7
#: the EKF's in-flight yaw alignment comes this long after arming (real ArduCopter SITL)
YAW_ALIGN_AFTER_ARM_S = 3.5
#: ArduPilot SIM_Aircraft: at most one "Hit ground" report per second
HIT_GROUND_REPORT_S = 1.0
#: touches slower than this are not reported: the hops of a lift-off (a yaw correction as the vehicle
#: leaves the ground can set it down again at 0.1 mm/s), not impacts; a LAND touchdown is 0.5 m/s
HIT_GROUND_MIN_MPS = 0.1
_STREAM_EKF = 0xE7F0  # seed stream of the origin offset and the yaw error (independent of the vehicle)


@dataclass
class SitlConfig:
    """Everything the command line sets (see ``sitl.cli`` for the meaning of each)."""

    udp: tuple[str, int] = DEFAULT_UDP
    #: also serve MAVLink over TCP here, as ArduPilot's ``--serial0 tcp:PORT`` (``--tcp``), or None
    tcp: tuple[str, int] | None = None
    outs: list[tuple[str, int]] = field(default_factory=list)
    home: GeoOrigin = DEFAULT_HOME
    seed: int = 0
    uncertainty: bool = False
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: bool = False
    obstacles: Sequence[Polytope] = ()
    log_path: Path | None = None
    speedup: float = 1.0
    gains: str = "arducopter"
    #: all of origin, pre-arm and position at this simulated time (overrides the timeline), or None
    ekf_delay_s: float | None = None
    #: the boot timeline collapsed into ~1.5 s (``--quick-boot``)
    quick_boot: bool = False
    #: the EKF origin's NED position relative to home (m); None: a seeded draw (~0.7 m)
    origin_offset_ned: tuple[float, float, float] | None = None
    #: every channel starts with the old default streams (``--stream-defaults``)
    stream_defaults: bool = False
    #: forward another ground station's heartbeats (``--no-gcs-heartbeats`` turns it off)
    gcs_heartbeats: bool = True
    #: MOT_THST_HOVER equal to the true hover throttle (default: true = 0.94 x MOT_THST_HOVER)
    hover_param_exact: bool = False
    #: None: the autopilot's own (ArduCopter -4.7 deg, PX4 -0.1 deg)
    heading_deg: float | None = None
    #: the EKF yaw error and its in-flight reset 3.5 s after arming
    yaw_reset: bool = True
    arming_delay_s: float = ARMING_DELAY_S
    #: DRAG_SITL_N_PER_MPS (``--drag``'s default): the vehicle fitted to real SITL; another value: the
    #: paper vehicle with this linear horizontal drag (N s/m; see :func:`sitl.params.sitl_params`)
    drag_n_per_mps: float = DRAG_SITL_N_PER_MPS
    params: dict[str, float] = field(default_factory=dict)
    faults: FaultConfig = field(default_factory=FaultConfig)
    #: 32-byte MAVLink 2 signing key (``sitl.link.load_signing_key``, the service's reader), or None
    signing_key: bytes | None = None
    #: no GPS: position from external navigation, no EKF origin until SET_GPS_GLOBAL_ORIGIN
    #: (``--no-gps``; the local origin is where the vehicle starts unless origin_offset_ned is given)
    no_gps: bool = False
    #: what the mission, fence and rally storage holds at start (``--mission``, ``--fence``)
    mission_items: Sequence[StoredItem] = ()
    fence_items: Sequence[StoredItem] = ()
    rally_items: Sequence[StoredItem] = ()
    #: the autopilot personality (``--autopilot``): "ardupilot" (ArduCopter) or "px4"
    autopilot: str = "ardupilot"


def px4_sih_params() -> VehicleParams:
    """A vehicle that flies like PX4 SIH's quad (sihsim_quadx: 1 kg, 4 x 5 N at full thrust, so it
    hovers at 9.81 / 20 = 0.490, measured 0.488-0.493; linear drag SIH_KDV 1 N s/m, measured: pitch
    -10 deg for 2 s gives 1.49 m/s). The physics' ESC assumes the paper frame's full-throttle thrust,
    so this is that frame with the mass that hovers at 0.490 and the drag per kilogram of SIH."""
    base = nominal_params()
    mass = PX4_SIH_HOVER_THRUST * base.full_throttle_thrust_n / base.gravity_mps2
    return replace(base, mass_kg=mass, drag_n_per_mps=mass * 1.0, drag_vertical_n_per_mps=mass * 1.0)


def _disturbance(cfg: SitlConfig) -> Callable[[float], FloatArray | None]:
    """f(t_s) -> external force (1, 3) N or None: :class:`sitl.world.Disturbance` seeded by ``--seed``.

    Constant wind force plus, with ``--gusts``, the paper's Gaussian force (held 0.1 s).
    """
    wind = np.asarray(cfg.wind_ned, dtype=float)
    if not cfg.gusts and not np.any(wind):
        return lambda t: None
    d = Disturbance.single(int(cfg.seed), wind_force_ned=wind, gusts=cfg.gusts)
    return lambda t: d.force_ned(t)


def penetration_depth(poly: Polytope, p_ned: FloatArray) -> float:
    """Distance from ``p_ned`` to the boundary of ``poly`` if inside (> 0), else <= 0.

    The rows of ``poly.A`` are unit normals, so b_i - a_i p is the distance to face i's plane; inside
    a convex polytope the nearest boundary point lies on the nearest face plane: depth = min_i.
    """
    return float(np.min(poly.b - poly.A @ p_ned))


def origin_offset_and_yaw_error(cfg: SitlConfig) -> tuple[FloatArray, float]:
    """The EKF origin's NED offset from home (m) and the yaw error before the alignment (rad).

    Seeded by ``cfg.seed`` on a stream of its own: bearing U(0, 360 deg), horizontal distance
    U(0.5, 0.9) m, height above home U(0, 0.15) m; yaw error U(1, 3) deg with a random sign.
    ``cfg.origin_offset_ned`` replaces the offset, ``cfg.yaw_reset=False`` makes the error 0.
    """
    rng = np.random.default_rng([int(cfg.seed), _STREAM_EKF])
    bearing = rng.uniform(0.0, 2.0 * np.pi)
    dist = rng.uniform(0.5, 0.9)
    up = rng.uniform(0.0, 0.15)
    yaw_err = float(np.radians(rng.uniform(1.0, 3.0)) * rng.choice([-1.0, 1.0]))
    if cfg.origin_offset_ned is not None:
        offset = np.asarray(cfg.origin_offset_ned, dtype=float).reshape(3)
    elif cfg.no_gps:
        offset = np.zeros(3)  # external navigation: its frame starts where the vehicle does
    else:
        offset = np.array([dist * np.cos(bearing), dist * np.sin(bearing), -up])
    return offset, (yaw_err if cfg.yaw_reset else 0.0)


def _yaw_quat(yaw: float) -> FloatArray:
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


class Sitl:
    """One simulated vehicle with its MAVLink endpoint; :meth:`run` until :meth:`stop`."""

    def __init__(self, cfg: SitlConfig, out: TextIO | None = None) -> None:
        self.cfg = cfg
        self.out = out or sys.stdout
        if cfg.autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot {cfg.autopilot!r}: expected one of {', '.join(AUTOPILOTS)}")
        self.px4 = cfg.autopilot == "px4"
        if self.px4 and cfg.no_gps:
            raise ValueError("the PX4 personality has no --no-gps mode")
        #: the heading reported at boot
        self.heading_deg = (cfg.heading_deg if cfg.heading_deg is not None
                            else PX4_HEADING_DEG if self.px4 else DEFAULT_HEADING_DEG)
        base = px4_sih_params() if self.px4 else sitl_params(cfg.drag_n_per_mps)
        self.vehicle: VehicleParams = params_for_seed(cfg.seed, base) if cfg.uncertainty else base
        self.dt_s = DEFAULT_DT_S
        self.decim = max(1, round(1.0 / (AUTOPILOT_RATE_HZ * self.dt_s)))
        #: the EKF origin's NED position relative to home, and the origin itself
        self.origin_offset_ned, self._yaw_err = origin_offset_and_yaw_error(cfg)
        if self.px4:
            self._yaw_err = 0.0  # ArduPilot's EKF3 in-flight yaw alignment is not PX4's
        # the heading is what the vehicle REPORTS at boot: the true one is off by the EKF's yaw error
        self.quad = QuadBatch(
            [self.vehicle],
            GAINS[cfg.gains],
            self.dt_s,
            q0_frd2ned=quat_from_euler(0.0, 0.0, np.radians(self.heading_deg) - self._yaw_err),
        )
        self.yaw_error_at_start_rad = self._yaw_err
        lat, lon, alt = ned_to_lla(self.origin_offset_ned, cfg.home)
        self.ekf_origin = GeoOrigin(lat, lon, alt)
        self._yaw_reset_pending = self._yaw_err != 0.0
        self._last_hit_report_s = -math.inf
        self.ground_strikes: list[tuple[float, float]] = []
        self.ap = self._new_autopilot(cfg.params)
        #: the mission, fence and rally storage: the vehicle's EEPROM, kept across autopilot restarts
        self.store = MissionStore()
        for kind, items in ((MISSION, cfg.mission_items), (FENCE, cfg.fence_items), (RALLY, cfg.rally_items)):
            if items and kind == MISSION and self.px4:
                # PX4 has no home item: the file's home row is not stored, its items are from seq 0
                items = [replace(it, seq=i) for i, it in enumerate(items[1:])]
            if items:
                self.store.set_items(kind, items)
        #: simulated time of the autopilot's (last) boot: time_boot_ms counts from here
        self.boot_t_s = 0.0
        self._restarts = sorted(cfg.faults.restarts_s)
        self._tcp_drops = sorted(cfg.faults.tcp_drops, key=lambda d: d.t_s)
        self.restart_count = 0
        self.force = _disturbance(cfg)
        self.log: GroundTruthLog | None = None
        if cfg.log_path is not None:
            self.log = GroundTruthLog(cfg.log_path, meta=self._meta())
        try:
            self.link = Link(
                self.ap,
                cfg.udp,
                cfg.outs,
                self.ekf_origin,
                on_attitude_target=self._log_command if self.log is not None else None,
                faults=cfg.faults,
                signing_key=cfg.signing_key,
                say=self.say,
                stream_defaults=cfg.stream_defaults,
                gcs_heartbeats=cfg.gcs_heartbeats and not self.px4,  # ArduPilot forwards them
                store=self.store,
                tcp=cfg.tcp,
            )
        except OSError:
            if self.log is not None:
                self.log.close()
            raise
        self._stop = False
        self._act = Actuation(np.array([1.0, 0.0, 0.0, 0.0]), 0.0)
        self._q_t = self._act.q_target_frd2ned.reshape(1, 4)
        self._thr = np.zeros(1)
        self._step_i = 0
        self._next_due = 0.0
        self._inside: dict[int, float] = {}
        self._last_mode = self.ap.custom_mode
        self._last_armed = False
        self.lagging = False
        self.max_lag_s = 0.0

    @property
    def timeline(self) -> BootTimeline:
        cfg = self.cfg
        if cfg.ekf_delay_s is not None:
            return BootTimeline.all_at(cfg.ekf_delay_s)
        return QUICK_TIMELINE if cfg.quick_boot else REAL_TIMELINE

    @property
    def mot_thst_hover(self) -> float:
        """MOT_THST_HOVER at boot: the nominal vehicle's true hover throttle, / 0.946 by default."""
        true_hover = sitl_params(self.cfg.drag_n_per_mps).hover_throttle
        return true_hover if self.cfg.hover_param_exact else true_hover / TRUE_HOVER_PER_MOT_THST_HOVER

    def _new_autopilot(self, params: dict[str, float]) -> Autopilot:
        if self.cfg.autopilot == "px4":
            tl = BootTimeline.all_at(self.cfg.ekf_delay_s) if self.cfg.ekf_delay_s is not None else None
            return Px4Autopilot(params=params, timeline=tl)
        return Autopilot(
            hover_throttle_param=round(self.mot_thst_hover, 4),
            params=params,
            timeline=self.timeline,
            arming_delay_s=self.cfg.arming_delay_s,
            no_gps=self.cfg.no_gps,
        )

    def _log_command(self, t_boot_s: float, *args: Any) -> None:
        if self.log is not None:
            self.log.command(t_boot_s + self.boot_t_s, *args)

    def _meta(self) -> dict[str, Any]:
        v = self.vehicle
        return {
            "seed": self.cfg.seed,
            "uncertainty": self.cfg.uncertainty,
            "gains": self.cfg.gains,
            "home": [self.cfg.home.lat_deg, self.cfg.home.lon_deg, self.cfg.home.alt_m],
            "wind_ned": list(self.cfg.wind_ned),
            "gusts": self.cfg.gusts,
            "dt_s": DEFAULT_DT_S,
            "mass_kg": v.mass_kg,
            "kf": v.kf,
            "kt": v.kt,
            "J_kgm2": np.asarray(v.J_kgm2).tolist(),
            "hover_throttle": v.hover_throttle,
            "mot_thst_hover": self.mot_thst_hover,
            "drag_n_per_mps": v.drag_n_per_mps,
            "drag_vertical_n_per_mps": v.drag_vertical_n_per_mps,
            "momentum_drag_n_per_mps": v.momentum_drag_n_per_mps,
            "drag_quadratic_n_per_mps2": v.drag_quadratic_n_per_mps2,
            "inflow_loss_n_per_mps2": v.inflow_loss_n_per_mps2,
            "origin_offset_ned": [float(x) for x in self.origin_offset_ned],
            "ekf_origin": [self.ekf_origin.lat_deg, self.ekf_origin.lon_deg, self.ekf_origin.alt_m],
            "frame": "p_ned: NED around home (ground D = 0); LOCAL_POSITION_NED = p_ned - origin_offset_ned",
            "heading_deg": self.heading_deg,
            "yaw_error_deg": math.degrees(self.yaw_error_at_start_rad),
            "timeline_s": [self.timeline.origin_s, self.timeline.prearm_s, self.timeline.position_s],
            "arming_delay_s": self.cfg.arming_delay_s,
            "stream_defaults": self.cfg.stream_defaults,
            "gcs_heartbeats": self.cfg.gcs_heartbeats,
            "speedup": self.cfg.speedup,
            "faults": self.cfg.faults.describe(),
            "signing": self.cfg.signing_key is not None,
            "no_gps": self.cfg.no_gps,
            **({"autopilot": "px4"} if self.px4 else {}),
        }

    @property
    def port(self) -> int:
        return self.link.port

    @property
    def t_s(self) -> float:
        return float(self.quad.t_s)

    def state(self) -> VehicleState:
        """What the autopilot sees, at its time since boot: the true state in EKF-origin NED, with the
        EKF's yaw error until the in-flight alignment (see the module docstring)."""
        qb = self.quad
        q = qb.q_frd2ned[0].copy()
        if self._yaw_err != 0.0:
            q = quat_mul(_yaw_quat(self._yaw_err), q)
        return VehicleState(
            float(qb.t_s) - self.boot_t_s,
            qb.p_ned[0] - self.origin_offset_ned,
            qb.v_ned[0].copy(),
            q,
            qb.w_frd[0].copy(),
            bool(qb.landed[0]),
        )

    def reported_state(self) -> VehicleState:
        """What the link reports: :meth:`state` with the injected position jumps added."""
        vs = self.state()
        faults = self.cfg.faults
        if not faults.position_jumps:
            return vs
        p = vs.p_ned + faults.position_offset_ned(self.t_s)
        return VehicleState(vs.t_s, p, vs.v_ned, vs.q_frd2ned, vs.w_frd, vs.landed)

    def restart_autopilot(self) -> None:
        """Reboot the autopilot in place (see the module docstring); the physics continues."""
        self.ap = self._new_autopilot(dict(self.ap.params))
        self.boot_t_s = self.t_s
        self.restart_count += 1
        self.link.reboot(self.ap)
        self._next_due = 0.0
        self._act = Actuation(np.array([1.0, 0.0, 0.0, 0.0]), 0.0)
        self._thr[0] = 0.0
        text = "autopilot restart (fault injection): time_boot_ms from 0, STABILIZE, disarmed"
        self.say(text)
        if self.log is not None:
            self.log.event(self.t_s, text)

    def stop(self) -> None:
        self._stop = True

    def say(self, text: str) -> None:
        print(f"[{self.t_s:9.2f}] {text}", file=self.out, flush=True)

    # --- one autopilot tick and one physics step ------------------------------------------------------
    def _tick(self) -> None:
        if self._restarts and self.t_s >= self._restarts[0]:
            self._restarts.pop(0)
            self.restart_autopilot()
        if self._tcp_drops and self.t_s >= self._tcp_drops[0].t_s:
            drop = self._tcp_drops.pop(0)
            self.link.sim_t_s = self.t_s
            self.link.drop_tcp(drop.refuse_s)
            if self.log is not None:
                self.log.event(self.t_s, "TCP connection dropped (fault injection)")
        faults = self.cfg.faults
        if faults.freeze_position:
            frozen = faults.position_frozen(self.t_s)
            if frozen != bool(self.link.suppressed):
                self.link.suppressed = frozenset({LOCAL_POSITION_NED_ID}) if frozen else frozenset()
                self.say(f"LOCAL_POSITION_NED {'frozen' if frozen else 'flowing again'} (fault injection)")
        vs = self.state()
        self.link.sim_t_s = self.t_s
        self.link.poll(self.reported_state() if faults.position_jumps else vs)
        ap = self.ap
        if (
            self._yaw_reset_pending
            and ap.armed_at_s is not None
            and vs.t_s >= ap.armed_at_s + YAW_ALIGN_AFTER_ARM_S
        ):
            # the reported yaw steps from true + error to true; the autopilot's own target moves with it
            self._yaw_reset_pending = False
            ap.ekf_yaw_reset(-self._yaw_err)
            self._yaw_err = 0.0
            vs = self.state()
        act = ap.update(vs)
        self._act = act
        q_t = act.q_target_frd2ned
        if self._yaw_err != 0.0:
            q_t = quat_mul(_yaw_quat(-self._yaw_err), q_t)  # the estimated frame -> the true one
        self._q_t = q_t.reshape(1, 4)
        self._thr[0] = act.throttle
        events = self.ap.drain_events()
        for ev in events:
            self.say(ev.text)
            if self.log is not None:
                self.log.event(vs.t_s, ev.text)
        self.link.send_events(self.reported_state() if faults.position_jumps else vs, events)
        if self.ap.custom_mode != self._last_mode or self.ap.armed != self._last_armed:
            text = f"mode {self.ap.mode_name}, {'armed' if self.ap.armed else 'disarmed'}"
            self.say(text)
            if self.log is not None:
                self.log.event(vs.t_s, text)
            self._last_mode, self._last_armed = self.ap.custom_mode, self.ap.armed
        if self.cfg.obstacles:
            self._check_obstacles(vs)

    def _check_obstacles(self, vs: VehicleState) -> None:
        p_home = self.quad.p_ned[0]  # the obstacles are in NED around home, as the physics
        for i, poly in enumerate(self.cfg.obstacles):
            depth = penetration_depth(poly, p_home)
            name = poly.name or f"#{i}"
            if depth > 0.0:
                if i not in self._inside:
                    self._inside[i] = depth
                    self._obstacle_event(
                        vs.t_s,
                        f"OBSTACLE {name} entered",
                        f"OBSTACLE {name} entered at "
                        f"p_ned=({p_home[0]:.2f}, {p_home[1]:.2f}, {p_home[2]:.2f})",
                    )
                elif depth > self._inside[i]:
                    self._inside[i] = depth
            elif i in self._inside:
                worst = self._inside.pop(i)
                self._obstacle_event(
                    vs.t_s,
                    f"OBSTACLE {name} left, depth {worst:.2f} m",
                    f"OBSTACLE {name} left, max depth {worst:.3f} m",
                )

    def _obstacle_event(self, t_s: float, short: str, long: str) -> None:
        self.link.send_text(MAV_SEVERITY_CRITICAL, short)
        self.say(long)
        if self.log is not None:
            self.log.event(t_s, long)

    def step(self) -> None:
        """One physics step (and an autopilot tick every ``decim`` steps)."""
        if self._step_i % self.decim == 0:
            self._tick()
        self._step_i += 1
        qb = self.quad
        was_on_ground = bool(qb.landed[0]) or qb.p_ned[0, 2] >= 0.0
        vd_before = float(qb.v_ned[0, 2])
        qb.step(self._q_t, self._thr, self.force(qb.t_s))
        if not was_on_ground and vd_before > HIT_GROUND_MIN_MPS and qb.p_ned[0, 2] >= 0.0:
            self._hit_ground(vd_before)
        if self.log is not None:
            self.log.state(
                qb.t_s,
                qb.p_ned[0],
                qb.v_ned[0],
                qb.q_frd2ned[0],
                qb.w_frd[0],
                self._q_t[0],
                float(self._thr[0]),
                self.ap.custom_mode,
                self.ap.armed,
                bool(qb.landed[0]),
            )
        t_boot = qb.t_s - self.boot_t_s
        if t_boot >= self._next_due:
            self.link.sim_t_s = float(qb.t_s)
            self.link.send_due(self.reported_state())
            self._next_due = self.link.next_due_s()

    def _hit_ground(self, vd_mps: float) -> None:
        """ArduPilot's SIM_Aircraft: a touchdown, more than 1 s after the last report, is reported."""
        t = self.t_s
        self.ground_strikes.append((t, vd_mps))
        if t - self._last_hit_report_s <= HIT_GROUND_REPORT_S:
            return
        self._last_hit_report_s = t
        text = f"SIM Hit ground at {vd_mps:f} m/s"
        self.say(text)
        self.link.send_text(MAV_SEVERITY_INFO, text)
        if self.log is not None:
            self.log.event(t, text)

    # --- the loop ------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Run in real time x speedup until :meth:`stop` (or ``duration_s`` of simulated time)."""
        speedup = float(self.cfg.speedup)
        self._next_due = 0.0
        wall0 = time.monotonic()
        sim0 = self.t_s
        max_batch = max(1, int(0.05 / self.dt_s))  # at most 50 ms of simulated time per wake-up
        next_status = time.monotonic() + STATUS_PERIOD_S
        status_sim, status_wall = self.t_s, time.monotonic()
        while not self._stop:
            if time.monotonic() >= next_status:
                now = time.monotonic()
                rate = (self.t_s - status_sim) / max(1e-9, now - status_wall)
                self.say(self.status_line(rate))
                status_sim, status_wall, next_status = self.t_s, now, now + STATUS_PERIOD_S
            if duration_s is not None and self.t_s - sim0 >= duration_s:
                break
            target = sim0 + (time.monotonic() - wall0) * speedup
            n = int((target - self.t_s) / self.dt_s)
            if n > max_batch:
                lag = target - self.t_s
                self.max_lag_s = max(self.max_lag_s, lag)
                if lag > 0.5 and not self.lagging:
                    self.lagging = True
                    self.say(
                        f"warning: this machine cannot keep up with --speedup {speedup:g}; "
                        "simulated time runs slower than asked"
                    )
                if lag > 0.5:
                    # do not try to catch up: re-anchor the clock
                    wall0 = time.monotonic() - (self.t_s - sim0 + max_batch * self.dt_s) / speedup
                n = max_batch
            for _ in range(n):
                self.step()
                if self._stop:
                    break
            # sleep until the next step is due or a datagram arrives
            next_wall = min(wall0 + (self.t_s + self.dt_s - sim0) / speedup, self.link.next_release_s())
            wait = next_wall - time.monotonic()
            if wait > 0.0005:
                try:
                    ready, _, _ = select.select(self.link.sockets(), [], [], min(wait, 0.05))
                except (InterruptedError, ValueError):
                    ready = []
                if ready:
                    self.link.poll(self.reported_state())
            if self.link.filter is not None:
                self.link.flush()

    def status_line(self, rate: float) -> str:
        """The progress line printed every STATUS_PERIOD_S of wall time."""
        p = self.quad.p_ned[0]
        return (
            f"status: {self.ap.mode_name}, {'armed' if self.ap.armed else 'disarmed'}, "
            f"p_ned ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m, {rate:.1f} x real time, "
            f"{self.link.rx_count} messages received"
        )

    def fault_summary(self) -> str:
        """What the injected faults and the signing check did so far ('' when neither is on)."""
        parts: list[str] = []
        filt = self.link.filter
        if filt is not None:
            for d, st in filt.stats.items():
                parts.append(
                    f"{d}: {st.submitted} datagrams, {st.lost} lost, {st.blackout_dropped} in blackouts, "
                    f"{st.duplicated} duplicated, {st.reordered} held back"
                )
        if self.cfg.faults.restarts_s:
            parts.append(f"{self.restart_count} autopilot restart(s)")
        tcp = self.link.tcp
        if tcp is not None:
            parts.append(f"tcp: {tcp.connections} connection(s), {tcp.drops} dropped by the vehicle")
        if self.cfg.signing_key is not None:
            parts.append(f"{self.link.unsigned_refused} unsigned or badly signed message(s) refused")
        return "; ".join(parts)

    def close(self) -> None:
        """Close the sockets and finish the log (idempotent)."""
        self.link.close()
        if self.log is not None:
            self.log.close()


def _drag_info(v: VehicleParams) -> str:
    if v.momentum_drag_n_per_mps or v.drag_quadratic_n_per_mps2 or v.inflow_loss_n_per_mps2:
        return (f"drag fitted to real SITL (momentum {v.momentum_drag_n_per_mps:.3g} N s/m at hover thrust, "
                f"body {v.drag_quadratic_n_per_mps2:.3g} N s^2/m^2, inflow loss "
                f"{v.inflow_loss_n_per_mps2:.3g} N s^2/m^2)")
    return f"horizontal drag {v.drag_n_per_mps:g} N s/m, vertical {v.drag_vertical_n_per_mps:g} N s/m"


def fmt_info(cfg: SitlConfig, vehicle: VehicleParams, sitl: Sitl) -> str:
    """One line that describes the simulated vehicle (printed at start)."""
    o = sitl.origin_offset_ned
    tl = sitl.timeline
    if sitl.px4:
        return (
            f"SITL vehicle: PX4 personality (PX4 SIH quad, true hover thrust {vehicle.hover_throttle:.3f}), "
            f"{'drawn from Table 1 with seed ' + str(cfg.seed) if cfg.uncertainty else 'nominal'}, "
            f"wind {tuple(cfg.wind_ned)} N, gusts {'on' if cfg.gusts else 'off'}, speedup {cfg.speedup:g}, "
            f"home {cfg.home.lat_deg:.7f},{cfg.home.lon_deg:.7f},{cfg.home.alt_m:g}, "
            f"heading {sitl.heading_deg:g} deg, "
            f"EKF origin {o[0]:+.2f},{o[1]:+.2f},{o[2]:+.2f} m NED from home, "
            "the onboard link's streams from boot, no arming delay, STATUSTEXT only to GCS heartbeats, "
            f"signing {'on (commands need a signature)' if cfg.signing_key is not None else 'off'}"
        )
    return (
        f"SITL vehicle: {'drawn from Table 1 with seed ' + str(cfg.seed) if cfg.uncertainty else 'nominal'}, "
        f"true hover throttle {vehicle.hover_throttle:.3f}, gains {cfg.gains}, "
        f"wind {tuple(cfg.wind_ned)} N, gusts {'on' if cfg.gusts else 'off'}, speedup {cfg.speedup:g}, "
        f"home {cfg.home.lat_deg:.6f},{cfg.home.lon_deg:.6f},{cfg.home.alt_m:g}, "
        f"MOT_THST_HOVER {round(sitl.mot_thst_hover, 4):g}, "
        f"{_drag_info(vehicle)}, "
        f"heading {sitl.heading_deg:g} deg, EKF origin {o[0]:+.2f},{o[1]:+.2f},{o[2]:+.2f} m NED from home, "
        f"origin/pre-arm/position at {tl.origin_s:g}/{tl.prearm_s:g}/{tl.position_s:g} s, "
        f"arming delay {cfg.arming_delay_s:g} s, "
        f"streams {'default' if cfg.stream_defaults else 'HEARTBEAT only until asked'}, "
        f"other GCS heartbeats {'on' if cfg.gcs_heartbeats else 'off'}, "
        f"signing {'on (commands need a signature)' if cfg.signing_key is not None else 'off'}"
        + (", no GPS: position from external navigation, no EKF origin until SET_GPS_GLOBAL_ORIGIN"
           if cfg.no_gps else "")
    )
