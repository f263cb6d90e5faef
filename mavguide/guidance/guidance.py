"""Guidance.step: one MPC step of the paper's Section 3, from a position/velocity sample to a Command.

Order of one step (k):

1. waypoint commutation (24) at y_k = p_k, before anything else;
2. perception (14)-(15) and face selection (16)-(18) for the leg w_{j-1} -> w_j;
3. the reference (19)-(22): (22) once the last waypoint is reached or while holding at a waypoint,
   else decelerated (20)-(21) while some obstacle is perceived, else (19);
4. z_k = [x_k - x_{k-1}; y_k] (dx = 0 on the first step, and on a position jump, below) and the
   QP (28)-(35) with u_{k-1} the previous step's u* (0 on the first step);
5. F = m (u* - g) (7) becomes the attitude quaternion and normalized thrust.

The core has no clock that influences behaviour; ``solve_time_s`` is measured with
``time.perf_counter()`` around the QP for reporting only. A non-finite position or velocity never
raises: it gives the braking command (status BRAKING) and the next step starts again with dx = 0.

Position jumps. The incremental model (10) predicts with dx = x_k - x_{k-1}: an EKF reset or a GPS
glitch that moves the estimate by metres between two samples would enter dx as a velocity of tens
of m/s that the model predicts to continue, and the QP answers with a saturated thrust or tilt
command against a motion that does not exist (measured on the design model: a 0.6 m vertical
jump on the paper's first leg gives a 6.5 m/s^2 downward command). So when
``GuidanceConfig.position_jump_m`` is set (default 0.5 m) and the displacement misses the one the
velocities say, |(p_k - p_{k-1}) - T (v_k + v_{k-1})/2|, by more than that, the step is a position
jump: the position part of dx is taken as T (v_k + v_{k-1})/2 for that step (the velocity part stays
v_k - v_{k-1}; dx = 0, as after a non-finite sample, would tell the model the vehicle was at rest
and make it accelerate), and the step is flown from the new estimate; the next step uses the raw dx
again. The references (19)-(21) start at p_k, so on a leg the jump changes nothing else; at a
waypoint hold (22) the vehicle flies back to the waypoint in the new estimate's frame, within the
thrust box (5) as always. ``position_jumps`` counts the jumps and ``last_jump_m`` is the size of the
last one, for the service to log.

Beyond the paper (opt-in, all on with ``profile: recommended``; defaults keep (14)-(22) literal):

* ``limits: vehicle``: the thrust box (5) from the tilt limit and the hover throttle
  (:mod:`mavguide.guidance.limits`), applied when the Guidance is built; ``config`` returns it.
* ``perception_mode: braking``: the perception radius (14) of a step is the larger of beta and the
  distance the vehicle needs to stop from its current speed (its response lag at that speed plus
  v^2 / 2a with ``brake_fraction`` of the lateral bound), plus ``perception_margin_m``: an obstacle
  is taken into account while the vehicle could not stop before it. From 3 m/s with ±4 N per axis
  (30 degrees) and a 0.25 s lag that is 0.75 + 2.25 + 0.5 = 3.5 m instead of 1.5 m.
  ``perception_radius_m`` is the last step's radius.
* ``approach: decelerate``: the reference (19)-(21) is capped by a braking profile that passes each
  waypoint at the speed from which the overshoot stays within ``overshoot_max_m`` (default lambda)
  and stops at the last one and at holds (:func:`mavguide.guidance.reference.approach_speeds`);
  the braking starts ``APPROACH_LEAD`` response lags' travel early, and the reference speeds up
  from the vehicle's own speed along the leg at most at the braking deceleration.

Why the default leaves the paper's behaviour alone in normal flight: the trapezoidal displacement
differs from the true one by at most a_max T^2 / 2 = 0.1 m (a_max = 20 m/s^2 of the paper's thrust
box, T = 0.1 s), well under 0.5 m. When samples are lost on the link a step spans g T and the raw
dx is g times too long; beyond 0.5 m of miss (at 3 m/s: g >= 3) the velocity-integrated increment
is the better one for the model (10), so a "false" detection there only helps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from mavguide.config import GuidanceConfig
from mavguide.guidance.attitude import command_limits, force_to_attitude
from mavguide.guidance.delay import DelayPredictor
from mavguide.guidance.limits import brake_accel_mps2, stopping_distance_m, vehicle_limits
from mavguide.guidance.model import Prediction
from mavguide.guidance.obstacles import as_obstacle_set, leg_face_sets, obstacle_constraints
from mavguide.guidance.polytope import Polytope
from mavguide.guidance.qp import MpcQp, QpSolution, braking_accel
from mavguide.guidance.reference import WaypointSwitcher, approach_speeds, reference_trajectory
from mavguide.guidance.types import Command, SolverStatus

FloatArray = npt.NDArray[np.float64]


# face sets (18) whose data a new Guidance builds before flight, at most (see _prepare_faces)
_PREPARED_FACE_SETS = 128
APPROACH_LEAD = 2.0
"""approach 'decelerate' brakes as if each waypoint were this many response lags' travel nearer:
one lag for the vehicle's answer, one for the MPC's, whose model has no lag and brakes late
(measured: ``mavguide-sitl montecarlo-layouts``, the 4belito layout's weakest vehicles overshoot
the last waypoint by 0.8 m with 1 lag, stay within lambda with 2)."""


@lru_cache(maxsize=16)
def _prediction(sample_time_s: float, horizon_n: int) -> Prediction:
    return Prediction.build(sample_time_s, horizon_n)  # immutable: shared by every Guidance


@dataclass(frozen=True)
class QpProblem:
    """The inputs of the last QP solve (for the benchmark's naive re-solve and for diagnostics)."""

    z: FloatArray
    u_prev: FloatArray
    y_ref: FloatArray
    normals: FloatArray
    offsets: FloatArray
    v_ned: FloatArray


def _per_waypoint(value: npt.ArrayLike | None, default: float, n: int, name: str, *,
                  positive: bool) -> FloatArray:
    if value is None:
        return np.full(n, float(default))
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be a number or one value per waypoint ({n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or (np.any(a <= 0.0) if positive else np.any(a < 0.0)):
        raise ValueError(f"every {name} must be finite and {'> 0' if positive else '>= 0'}")
    return a


class Guidance:
    """The paper's MPC waypoint guidance with polytopic obstacle avoidance, one call per sample time.

    ``waypoints_ned``: (n, 3) local NED metres; ``obstacles``: Polytopes (NED). ``radius_m``,
    ``speed_mps``, ``hold_s``: optional per-waypoint lambda (24), v-bar (19)-(21) and hold time (s),
    a number or one value per waypoint; defaults come from the config (no hold).
    """

    def __init__(
        self,
        config: GuidanceConfig,
        waypoints_ned: npt.ArrayLike,
        obstacles: Sequence[Polytope] = (),
        radius_m: npt.ArrayLike | None = None,
        speed_mps: npt.ArrayLike | None = None,
        hold_s: npt.ArrayLike | None = None,
    ) -> None:
        w = np.array(waypoints_ned, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 1:
            raise ValueError(f"waypoints_ned must be an (n >= 1, 3) array, got shape {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("waypoints_ned must be finite")
        n = w.shape[0]
        config = vehicle_limits(config)            # the thrust box (5) from the vehicle, if so configured
        obs = tuple(obstacles)
        for i, o in enumerate(obs):
            if not isinstance(o, Polytope):
                raise TypeError(f"obstacle {i} is a {type(o).__name__}, expected a Polytope")
        # faces stacked once (one matmul per step), shared by every Guidance given the same polytopes
        self._obstacle_set = as_obstacle_set(obs)
        self._config = config
        self._w = w
        self._w.setflags(write=False)
        self._obstacles = obs
        self._radius = _per_waypoint(radius_m, config.radius_m, n, "radius_m", positive=True)
        self._speed = _per_waypoint(speed_mps, config.speed_mps, n, "speed_mps", positive=True)
        hold = _per_waypoint(hold_s, 0.0, n, "hold_s", positive=False)
        hold_steps = np.rint(hold / config.sample_time_s).astype(np.int64)
        self._switcher = WaypointSwitcher(w, self._radius, hold_steps)
        self._brake = brake_accel_mps2(config)
        if not self._brake > 0.0 and (config.approach != "paper" or config.perception_mode != "fixed"):
            raise ValueError("approach 'decelerate' and perception_mode 'braking' need lateral authority: "
                             "the thrust box (5) has a zero lateral bound")
        self._approach_v: FloatArray | None = None
        if config.approach == "decelerate":
            over = self._radius if config.overshoot_max_m is None else np.full(n, config.overshoot_max_m)
            self._approach_v = approach_speeds(w, self._speed, hold, over, self._brake, config.response_lag_s)
        self.perception_radius_m = config.perception_m   # the radius (14) of the last step
        self._qp = MpcQp(config, _prediction(config.sample_time_s, config.horizon_n))
        self._prepare_faces()
        self._t_min, self._t_max, self._tilt_max = command_limits(config)
        self._yaw_rad = math.radians(config.yaw_deg)
        self._g = np.array([0.0, 0.0, config.gravity_mps2])
        self._x_prev: FloatArray | None = None
        self.position_jumps = 0
        self.last_jump_m = 0.0
        self._dx0 = np.zeros(6)
        self._u_prev = np.zeros(3)
        self._last_solution: QpSolution | None = None
        self._last_problem: QpProblem | None = None
        self._delay = DelayPredictor(config.sample_time_s) if config.delay_compensation else None
        self._t_s: float | None = None

    # -- read-only state -----------------------------------------------------------------------------
    @property
    def config(self) -> GuidanceConfig:
        """The configuration flown: the one given, with its limits resolved (``limits: vehicle``)."""
        return self._config

    @property
    def waypoints_ned(self) -> FloatArray:
        return self._w

    @property
    def obstacles(self) -> tuple[Polytope, ...]:
        return self._obstacles

    @property
    def waypoint_index(self) -> int:
        """0-based index of the waypoint being flown to (the last one once finished)."""
        return int(self._switcher.index)

    @property
    def finished(self) -> bool:
        """Latched once the last waypoint's ball (24) has been reached."""
        return bool(self._switcher.finished)

    @property
    def holding(self) -> bool:
        """True while holding at a waypoint with a hold time."""
        return bool(self._switcher.holding)

    @property
    def u_prev_ned(self) -> FloatArray:
        """u_{k-1}: the last step's u* (zeros before the first step)."""
        return self._u_prev.copy()

    @property
    def qp(self) -> MpcQp:
        return self._qp

    @property
    def last_solution(self) -> QpSolution | None:
        """The QP answer of the last step (planned inputs and predicted positions), None before."""
        return self._last_solution

    @property
    def last_problem(self) -> QpProblem | None:
        """The QP inputs of the last step, None before the first step or after a non-finite sample."""
        return self._last_problem

    def set_hover_throttle(self, hover_throttle: float) -> None:
        """The normalized throttle that holds the vehicle's weight, as measured in flight (the
        take-off's estimate): from the next step on the force (7) is scaled to throttle with it."""
        h = float(hover_throttle)
        if not (math.isfinite(h) and 0.0 < h < 1.0):
            raise ValueError(f"hover_throttle must be in (0, 1), got {hover_throttle}")
        self._config = self._config.model_copy(update={"hover_throttle": h})

    def resume(self) -> None:
        """After a pause in the sample stream (a failsafe, the pilot flying): the next step is taken
        as a first step, dx = 0 and u_{k-1} = 0 in (10), since the last sample before the pause is
        no increment; the waypoint reached so far is kept."""
        self._x_prev = None
        self._u_prev = np.zeros(3)
        if self._delay is not None:
            self._delay.reset()

    # -- one step ------------------------------------------------------------------------------------
    def step(self, p_ned: npt.ArrayLike, v_ned: npt.ArrayLike, *, link_delay_s: float = 0.0,
             t_s: float | None = None) -> Command:
        """One guidance step at sample k from the NED position (m) and velocity (m/s).

        ``link_delay_s``: with ``delay_compensation``, the link's part of the delay from this sample's
        measurement to its command acting (the sample's age plus the command's travel); the vehicle's
        ``input_delay_s`` is added, and the step flies from the state predicted for then
        (:mod:`mavguide.guidance.delay`); ``t_s``, the sample's time on the vehicle's clock, places
        the commands in flight when samples are lost (default: k T). Both ignored without
        ``delay_compensation``."""
        self._t_s = t_s
        cmd = self._step(p_ned, v_ned, link_delay_s)
        if self._delay is not None:
            self._delay.record(self._u_prev)        # what the vehicle gets: the clipped command's u
        return cmd

    def _step(self, p_ned: npt.ArrayLike, v_ned: npt.ArrayLike, link_delay_s: float) -> Command:
        cfg = self._config
        p = np.asarray(p_ned, dtype=float).reshape(3)
        v = np.asarray(v_ned, dtype=float).reshape(3)
        if not math.isfinite(float(p.sum()) + float(v.sum())):      # any NaN or inf
            u = braking_accel(v, self._qp.u_min, self._qp.u_max)
            self._x_prev = None
            self._last_problem = None
            return self._command(u, SolverStatus.BRAKING, 0.0, 0.0, avoiding=False)
        if self._delay is not None:                # where the vehicle will be when this command acts
            p, v = self._delay.predict(p, v, float(link_delay_s) + cfg.input_delay_s, self._t_s)
        j = self._switcher.update(p)                                        # (24) first
        w_j = self._w[j]
        speed = math.sqrt(float(v @ v))
        beta = cfg.perception_m
        if cfg.perception_mode == "braking" and beta > 0.0:   # see "Beyond the paper" in the module
            beta = max(beta, stopping_distance_m(speed, cfg) + cfg.perception_margin_m)
        self.perception_radius_m = beta
        rows = obstacle_constraints(self._obstacle_set, p, self._switcher.previous_ned, w_j,
                                    beta)                                   # (14)-(18)
        avoiding = rows.count > 0
        approach = None
        if self._approach_v is not None:
            dw = w_j - p
            dist = float(np.sqrt(dw @ dw))
            along = float(v @ dw) / dist if dist > 1e-9 else 0.0
            approach = (float(self._approach_v[j]), self._brake, APPROACH_LEAD * speed * cfg.response_lag_s,
                        along)
        y_ref = reference_trajectory(
            p, w_j, float(self._speed[j]), cfg.horizon_n, cfg.sample_time_s,
            decelerate=avoiding, hold=self._switcher.finished or self._switcher.holding,
            mode=cfg.reference_mode, approach=approach,
        )                                                                   # (19)-(22)
        x = np.concatenate([p, v])
        dx = self._dx0 if self._x_prev is None else self._increment(x, self._x_prev)
        z = np.concatenate([dx, p])                                         # z_k (10)
        sol = self._qp.solve(z, self._u_prev, y_ref, rows.normals, rows.offsets, v)
        self._last_problem = QpProblem(z, self._u_prev.copy(), y_ref, rows.normals, rows.offsets, v)
        self._last_solution = sol
        self._x_prev = x
        status = sol.status
        if self._switcher.finished and status in (SolverStatus.SOLVED, SolverStatus.UNCONSTRAINED):
            status = SolverStatus.FINISHED
        return self._command(sol.accel_ned, status, sol.solve_time_s, sol.violation_m, avoiding=avoiding)

    def _prepare_faces(self) -> None:
        """Before flight, the face data of the rows (18) each leg after the first can give (one or two
        obstacles within the perception radius, plus 1 m, of the straight leg; see
        :func:`leg_face_sets`), so that the first step meeting them does not build them in flight. The
        first leg starts where the first step is, not known yet; others are built when met, and so
        are the sets of the legs beyond the first _PREPARED_FACE_SETS prepared (a long mission)."""
        cfg = self._config
        beta = cfg.perception_m
        if not beta > 0.0 or not len(self._obstacle_set):
            return
        if cfg.perception_mode == "braking":      # the radius grows with the speed: 1.5x the fastest leg
            fastest = 1.5 * float(np.max(self._speed))
            beta = max(beta, stopping_distance_m(fastest, cfg) + cfg.perception_margin_m)
        budget = _PREPARED_FACE_SETS              # the caches keep twice as many (qp, obstacles)
        for j in range(1, self._w.shape[0]):
            if budget <= 0:
                break
            sets = leg_face_sets(self._obstacle_set, self._w[j - 1], self._w[j], beta + 1.0, min(32, budget))
            budget -= len(sets)
            for rows in sets:
                self._qp.prepare_faces(rows.normals, rows.offsets)

    def _increment(self, x: FloatArray, x_prev: FloatArray) -> FloatArray:
        """dx_k = x_k - x_{k-1} of (10); on a position jump (see the module) its position part is
        T (v_k + v_{k-1}) / 2, the displacement the velocities say."""
        dx = x - x_prev
        bound = self._config.position_jump_m
        if bound is None:
            return dx
        h = 0.5 * self._config.sample_time_s
        d = dx.tolist()
        a, b = x.tolist(), x_prev.tolist()
        integrated = [h * (a[3 + i] + b[3 + i]) for i in range(3)]
        m0, m1, m2 = (d[i] - integrated[i] for i in range(3))
        size = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if size > bound:
            self.position_jumps += 1
            self.last_jump_m = size
            dx[:3] = integrated
        return dx

    def _command(self, u: FloatArray, status: SolverStatus, solve_time_s: float, violation: float, *,
                 avoiding: bool) -> Command:
        cfg = self._config
        u = np.array(u, dtype=float)
        force = cfg.mass_kg * (u - self._g)                                 # (7)
        att = force_to_attitude(
            force, yaw_rad=self._yaw_rad, thrust_min_n=self._t_min, thrust_max_n=self._t_max,
            tilt_max_rad=self._tilt_max, mass_kg=cfg.mass_kg, gravity_mps2=cfg.gravity_mps2,
            hover_throttle=cfg.hover_throttle,
        )
        # u_{k-1} of (32) for the next step. Anti-windup: when the outgoing command was clipped (tilt
        # limit, thrust ceiling), the vehicle gets the clipped force, so the next increment starts from
        # the u that force gives (7), not from u* beyond it; otherwise u* keeps growing against a limit
        # the vehicle never passes. Within the limits (the paper's box) u_{k-1} = u* exactly.
        if att.clipped and np.all(np.isfinite(att.force_ned)):
            self._u_prev = att.force_ned / cfg.mass_kg + self._g
        else:
            self._u_prev = u.copy()
        u.setflags(write=False)
        force.setflags(write=False)
        return Command(
            accel_ned=u, force_ned=force, q_frd2ned=att.q_frd2ned, thrust=float(att.thrust),
            waypoint_index=self.waypoint_index, avoiding=avoiding, finished=self.finished,
            solver_status=status, solve_time_s=float(solve_time_s), constraint_violation=float(violation),
            clipped=bool(att.clipped),
        )
