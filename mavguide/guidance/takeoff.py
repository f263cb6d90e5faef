"""The bounded take-off: from the ground to a safe height, before the MPC takes over.

Why the MPC does not fly the take-off. Its model (8)-(11) is incremental: u_k = u_{k-1} + du_k, and
z_k carries dx = x_k - x_{k-1}. On the ground nothing moves while the autopilot holds the motors
at zero after arming (ArduCopter: 2 s, ARMING_DELAY_SEC) and spools them up (MOT_SPOOL_TIME 0.5 s),
so the position error stays and u keeps growing: measured on a real ArduCopter SITL, the thrust
wound up to 0.795 within 1.2 s, the vehicle left the ground at 3.2 m/s, overshot the 1 m flight
level to 2.57 m and fell back onto the ground (measured on the real ArduCopter SITL, docs/ardupilot-sitl.md).

So the take-off is a state-free law: level attitude at the held yaw and a thrust from the climb
rate alone, towards a climb rate that slows down before the target height h_t (the mission's
NAV_TAKEOFF altitude, or the first waypoint's height) as a stop at a_dec would,

    v_ref = min(v_climb, sqrt(2 a_dec max(0, h_t - h))),
    a_up = clip(a_ff + k (v_ref - v_up), -a_max, a_max),  thrust = t_hover (1 + a_up / g),

with the feed-forward a_ff = -a_dec while v_ref slows down (else the climb-rate error would lag
by a_dec / k and the vehicle arrive too fast), and t_hover the hover throttle measured in the
climb (below) once there is one, MOT_THST_HOVER before;

which has no integrator and no memory, so nothing winds up however long the vehicle cannot respond:
on the ground (v_up = 0) it asks a constant t_hover (1 + min(k v_climb, a_max) / g), e.g.
0.39 x 1.26 = 0.49 with the defaults, which lifts a vehicle whose true hover throttle is anything
below that (the real one's is ~6 % under MOT_THST_HOVER) and then climbs at about v_climb.
``airborne`` turns true once the vehicle is ``handover_height_m`` above the ground it took off
from (a little below h_t) and climbs no faster than ``handover_climb_mps``; then the MPC starts with its
increment and u_{k-1} afresh (``Guidance.resume``). Without the slow-down the MPC took over still
climbing and overshot a 10 m take-off by 1.3-1.5 m on the real ArduCopter SITL.

The hover throttle, learnt on the way up. MOT_THST_HOVER is only the autopilot's estimate: the real
ArduCopter SITL hovers at 0.369 while it reads 0.39 (docs/ardupilot-sitl.md), and with 6 % too
much thrust the MPC, started at u_{k-1} = 0 (hover by its model), climbs at 0.6 m/s^2 until its
increments catch up. Once off the ground every sample gives t_hover = t / (1 + a_up / g) from the
throttle t commanded over the last sample period and the climb acceleration a_up measured over it
(velocity difference / T); ``hover_estimate`` is their mean (None before ``MIN_HOVER_SAMPLES``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mavguide.guidance.attitude import _quat_from_body_z
from mavguide.guidance.types import Command, SolverStatus

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TakeoffSettings:
    """climb_mps: the climb rate asked (m/s, up); gain_per_s: k, m/s^2 of acceleration per m/s of
    climb-rate error; max_accel_mps2: the bound on |a_up|; target_height_m: h_t, the height above
    the take-off ground to climb to; decel_mps2: a_dec of the slow-down before it;
    handover_height_m: height above the take-off ground at which the MPC takes over (at most h_t)."""

    climb_mps: float = 1.0
    gain_per_s: float = 4.0
    max_accel_mps2: float = 2.5
    target_height_m: float = 1.0
    decel_mps2: float = 1.0
    handover_height_m: float = 0.9
    handover_climb_mps: float = 0.3

    def __post_init__(self) -> None:
        for name in ("climb_mps", "gain_per_s", "max_accel_mps2", "target_height_m", "decel_mps2",
                     "handover_height_m", "handover_climb_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"take-off {name} must be a positive number, got {v}")
        if self.handover_height_m > self.target_height_m:
            raise ValueError(f"take-off handover_height_m ({self.handover_height_m}) must not be above "
                             f"target_height_m ({self.target_height_m})")

    @staticmethod
    def handover_for(target_height_m: float, min_height_m: float) -> float:
        """Where the MPC takes over on the way to ``target_height_m``: 0.1 m below it, not below the
        position box's bottom ``min_height_m`` (unless the target itself is that low: then 2 cm
        below the target, so that a slow last centimetre never stalls the hand-over)."""
        return max(target_height_m - 0.1, min(min_height_m, target_height_m - 0.02), 0.01)


MIN_HOVER_SAMPLES = 5           # off-the-ground samples before the hover estimate is given
HOVER_SAMPLE_MIN_HEIGHT_M = 0.15  # samples this far off the ground only (no ground reaction)


class Takeoff:
    """The take-off law of the module docstring: ``step(p_ned, v_ned)`` -> a Command; ``airborne``."""

    def __init__(self, settings: TakeoffSettings, *, ground_d_m: float, hover_throttle: float,
                 mass_kg: float, gravity_mps2: float = 9.81, yaw_rad: float = 0.0,
                 waypoint_index: int = 0, sample_time_s: float = 0.1) -> None:
        if not (0.0 < hover_throttle < 1.0):
            raise ValueError(f"hover_throttle must be in (0, 1), got {hover_throttle}")
        if not math.isfinite(ground_d_m):
            raise ValueError("the take-off ground must be a finite D")
        self.settings = settings
        self.ground_d_m = float(ground_d_m)
        self.hover_throttle = float(hover_throttle)
        self.mass_kg = float(mass_kg)
        self.g = float(gravity_mps2)
        self.yaw_rad = float(yaw_rad) if math.isfinite(yaw_rad) else 0.0
        self.waypoint_index = int(waypoint_index)
        self.airborne = False
        self.height_m = 0.0
        self.sample_time_s = float(sample_time_s)
        self._last: tuple[float, float, float] | None = None   # (thrust, v_up, height) of the last step
        self._hover_sum = 0.0
        self._hover_n = 0

    @property
    def hover_estimate(self) -> float | None:
        """The hover throttle measured in the climb (module docstring), None until enough samples."""
        if self._hover_n < MIN_HOVER_SAMPLES:
            return None
        return self._hover_sum / self._hover_n

    def _learn(self, v_up: float) -> None:
        if self._last is None:
            return
        thrust, v_prev, h_prev = self._last
        if h_prev < HOVER_SAMPLE_MIN_HEIGHT_M or self.height_m < HOVER_SAMPLE_MIN_HEIGHT_M or thrust <= 0.0:
            return
        a_up = (v_up - v_prev) / self.sample_time_s
        if not math.isfinite(a_up) or abs(a_up) > 0.5 * self.g:
            return                               # a bump, a jump of the estimate: not a thrust balance
        self._hover_sum += thrust / (1.0 + a_up / self.g)
        self._hover_n += 1

    def height_above_ground(self, p_ned: npt.ArrayLike) -> float:
        return self.ground_d_m - float(np.asarray(p_ned, dtype=float).reshape(3)[2])

    def step(self, p_ned: npt.ArrayLike, v_ned: npt.ArrayLike) -> Command:
        s = self.settings
        p = np.asarray(p_ned, dtype=float).reshape(3)
        v = np.asarray(v_ned, dtype=float).reshape(3)
        finite_v = math.isfinite(float(v[2]))
        v_up = -float(v[2]) if finite_v else 0.0
        if math.isfinite(float(p[2])):
            self.height_m = self.height_above_ground(p)
            if self.height_m >= s.handover_height_m and finite_v and v_up <= s.handover_climb_mps:
                self.airborne = True        # latched: the MPC flies from here on
            if finite_v:
                self._learn(v_up)
        to_go = max(0.0, s.target_height_m - self.height_m)
        v_stop = math.sqrt(2.0 * s.decel_mps2 * to_go)
        v_ref = min(s.climb_mps, v_stop)
        a_ff = -s.decel_mps2 if v_stop < s.climb_mps and to_go > 0.0 else 0.0
        a_up = min(max(a_ff + s.gain_per_s * (v_ref - v_up), -s.max_accel_mps2), s.max_accel_mps2)
        a_up = max(a_up, -0.9 * self.g)     # never ask for less than a tenth of the weight
        est = self.hover_estimate
        plausible = est is not None and abs(est / self.hover_throttle - 1.0) <= 0.25
        hover = est if est is not None and plausible else self.hover_throttle
        thrust = min(1.0, max(0.0, hover * (1.0 + a_up / self.g)))
        ok = finite_v and math.isfinite(float(p[2]))
        self._last = (thrust, v_up, self.height_m) if ok else None
        force = np.array([0.0, 0.0, -self.mass_kg * (self.g + a_up)])
        accel = np.array([0.0, 0.0, -a_up])          # u = F/m + g (7)
        q = _quat_from_body_z(0.0, 0.0, 1.0, self.yaw_rad)
        for a in (force, accel, q):
            a.setflags(write=False)
        return Command(accel_ned=accel, force_ned=force, q_frd2ned=q, thrust=thrust,
                       waypoint_index=self.waypoint_index, avoiding=False, finished=False,
                       solver_status=SolverStatus.TAKEOFF, solve_time_s=0.0, constraint_violation=0.0)
