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
position estimate again after ``ekf_delay_s``, home re-set; parameters keep their current values,
as if stored in EEPROM), and the link's sequence numbers and stream rates start afresh. A vehicle
in the air therefore falls to the ground, as a real flight controller that reboots in flight would
let it. The ground-truth log keeps the process's simulated time.

Order within one autopilot tick (every 5th physics step): read the sockets and handle the
messages, run the autopilot on the true state, send STATUSTEXTs; then the physics steps with the
new attitude target and throttle held; stream messages are sent at the step when they are due.
"""

from __future__ import annotations

import select
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt

from mavguide.guidance.polytope import Polytope
from sitl.attitude_control import ARDUCOPTER_LIKE, PAPER
from sitl.autopilot import (
    MAV_SEVERITY_CRITICAL,
    Actuation,
    Autopilot,
    Mode,
    VehicleState,
)
from sitl.faults import FaultConfig
from sitl.groundtruth import GroundTruthLog
from sitl.link import ML, GeoOrigin, Link
from sitl.params import VehicleParams, nominal_params, params_for_seed
from sitl.physics import DEFAULT_DT_S, QuadBatch
from sitl.world import Disturbance

FloatArray = npt.NDArray[np.float64]
LOCAL_POSITION_NED_ID = ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED

DEFAULT_HOME = GeoOrigin(-35.363261, 149.165230, 584.0)
DEFAULT_UDP = ("127.0.0.1", 5760)
AUTOPILOT_RATE_HZ = 100.0
STATUS_PERIOD_S = 10.0  # wall time between progress lines
GAINS = {"arducopter": ARDUCOPTER_LIKE, "paper": PAPER}


@dataclass
class SitlConfig:
    """Everything the command line sets (see ``sitl.cli`` for the meaning of each)."""

    udp: tuple[str, int] = DEFAULT_UDP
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
    ekf_delay_s: float = 0.0
    params: dict[str, float] = field(default_factory=dict)
    faults: FaultConfig = field(default_factory=FaultConfig)
    #: 32-byte MAVLink 2 signing key (``sitl.link.load_signing_key``, the service's reader), or None
    signing_key: bytes | None = None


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


class Sitl:
    """One simulated vehicle with its MAVLink endpoint; :meth:`run` until :meth:`stop`."""

    def __init__(self, cfg: SitlConfig, out: TextIO | None = None) -> None:
        self.cfg = cfg
        self.out = out or sys.stdout
        self.vehicle: VehicleParams = params_for_seed(cfg.seed) if cfg.uncertainty else nominal_params()
        self.dt_s = DEFAULT_DT_S
        self.decim = max(1, round(1.0 / (AUTOPILOT_RATE_HZ * self.dt_s)))
        self.quad = QuadBatch([self.vehicle], GAINS[cfg.gains], self.dt_s)
        self.ap = self._new_autopilot(cfg.params)
        #: simulated time of the autopilot's (last) boot: time_boot_ms counts from here
        self.boot_t_s = 0.0
        self._restarts = sorted(cfg.faults.restarts_s)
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
                cfg.home,
                on_attitude_target=self._log_command if self.log is not None else None,
                faults=cfg.faults,
                signing_key=cfg.signing_key,
                say=self.say,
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
        self._last_mode = self.ap.mode
        self._last_armed = False
        self.lagging = False
        self.max_lag_s = 0.0

    def _new_autopilot(self, params: dict[str, float]) -> Autopilot:
        return Autopilot(
            hover_throttle_param=nominal_params().hover_throttle,
            ekf_delay_s=self.cfg.ekf_delay_s,
            params=params,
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
            "speedup": self.cfg.speedup,
            "faults": self.cfg.faults.describe(),
            "signing": self.cfg.signing_key is not None,
        }

    @property
    def port(self) -> int:
        return self.link.port

    @property
    def t_s(self) -> float:
        return float(self.quad.t_s)

    def state(self) -> VehicleState:
        """The true state, at the autopilot's time since boot (what the autopilot sees)."""
        qb = self.quad
        return VehicleState(
            float(qb.t_s) - self.boot_t_s,
            qb.p_ned[0].copy(),
            qb.v_ned[0].copy(),
            qb.q_frd2ned[0].copy(),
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
        faults = self.cfg.faults
        if faults.freeze_position:
            frozen = faults.position_frozen(self.t_s)
            if frozen != bool(self.link.suppressed):
                self.link.suppressed = frozenset({LOCAL_POSITION_NED_ID}) if frozen else frozenset()
                self.say(f"LOCAL_POSITION_NED {'frozen' if frozen else 'flowing again'} (fault injection)")
        vs = self.state()
        self.link.sim_t_s = self.t_s
        self.link.poll(self.reported_state() if faults.position_jumps else vs)
        act = self.ap.update(vs)
        self._act = act
        self._q_t = act.q_target_frd2ned.reshape(1, 4)
        self._thr[0] = act.throttle
        events = self.ap.drain_events()
        for ev in events:
            self.say(ev.text)
            if self.log is not None:
                self.log.event(vs.t_s, ev.text)
        self.link.send_events(self.reported_state() if faults.position_jumps else vs, events)
        if self.ap.mode != self._last_mode or self.ap.armed != self._last_armed:
            text = f"mode {Mode(self.ap.mode).name}, {'armed' if self.ap.armed else 'disarmed'}"
            self.say(text)
            if self.log is not None:
                self.log.event(vs.t_s, text)
            self._last_mode, self._last_armed = self.ap.mode, self.ap.armed
        if self.cfg.obstacles:
            self._check_obstacles(vs)

    def _check_obstacles(self, vs: VehicleState) -> None:
        for i, poly in enumerate(self.cfg.obstacles):
            depth = penetration_depth(poly, vs.p_ned)
            name = poly.name or f"#{i}"
            if depth > 0.0:
                if i not in self._inside:
                    self._inside[i] = depth
                    self._obstacle_event(
                        vs.t_s,
                        f"OBSTACLE {name} entered",
                        f"OBSTACLE {name} entered at "
                        f"p_ned=({vs.p_ned[0]:.2f}, {vs.p_ned[1]:.2f}, {vs.p_ned[2]:.2f})",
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
        qb.step(self._q_t, self._thr, self.force(qb.t_s))
        if self.log is not None:
            self.log.state(
                qb.t_s,
                qb.p_ned[0],
                qb.v_ned[0],
                qb.q_frd2ned[0],
                qb.w_frd[0],
                self._q_t[0],
                float(self._thr[0]),
                int(self.ap.mode),
                self.ap.armed,
                bool(qb.landed[0]),
            )
        t_boot = qb.t_s - self.boot_t_s
        if t_boot >= self._next_due:
            self.link.sim_t_s = float(qb.t_s)
            self.link.send_due(self.reported_state())
            self._next_due = self.link.next_due_s()

    # --- the loop ------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Run in real time x speedup until :meth:`stop` (or ``duration_s`` of simulated time)."""
        speedup = float(self.cfg.speedup)
        socks = self.link.sockets()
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
                    ready, _, _ = select.select(socks, [], [], min(wait, 0.05))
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
            f"status: {Mode(self.ap.mode).name}, {'armed' if self.ap.armed else 'disarmed'}, "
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
        if self.cfg.signing_key is not None:
            parts.append(f"{self.link.unsigned_refused} unsigned or badly signed message(s) refused")
        return "; ".join(parts)

    def close(self) -> None:
        """Close the sockets and finish the log (idempotent)."""
        self.link.close()
        if self.log is not None:
            self.log.close()


def fmt_info(cfg: SitlConfig, vehicle: VehicleParams) -> str:
    """One line that describes the simulated vehicle (printed at start)."""
    return (
        f"SITL vehicle: {'drawn from Table 1 with seed ' + str(cfg.seed) if cfg.uncertainty else 'nominal'}, "
        f"true hover throttle {vehicle.hover_throttle:.3f}, gains {cfg.gains}, "
        f"wind {tuple(cfg.wind_ned)} N, gusts {'on' if cfg.gusts else 'off'}, speedup {cfg.speedup:g}, "
        f"home {cfg.home.lat_deg:.6f},{cfg.home.lon_deg:.6f},{cfg.home.alt_m:g}, "
        f"position estimate after {cfg.ekf_delay_s:g} s, "
        f"signing {'on (commands need a signature)' if cfg.signing_key is not None else 'off'}"
    )
