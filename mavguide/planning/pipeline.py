"""From a planned mission to what is flown: the one place where the limits, the detours and the
flight prediction are applied, for ``mavguide check``, the service and the Monte Carlo alike.

:func:`plan_flight`:

1. the limits: :func:`mavguide.guidance.limits.vehicle_limits` (the thrust box (5) from the vehicle
   when ``limits: vehicle``); the position box (3) is the config's ``r_min_ned`` / ``r_max_ned``,
   which the caller sets (check: the report's box);
2. the detours, when ``config.detours``: :func:`mavguide.planning.detour.plan_detours` inserts
   waypoints around the obstacles a leg would cross, pass too close to or find no face (16)-(17)
   for; an inserted waypoint gets the configured lambda, the speed of the leg it is on and no hold;
3. the prediction (:func:`mavguide.planning.predict.predict_flight`) of the planned waypoints,
   unless ``predict`` is False or the plan already has problems.

Where the MPC starts: a start point below the position box (on the ground, the box's lowest point
is above it) is the take-off's, which climbs straight up to the first waypoint's height before the
MPC takes over (:mod:`mavguide.guidance.takeoff`); the legs, the detours and the prediction then
start from that hand-over point, :func:`mpc_start_ned`.

Pure: no I/O, no logging.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from mavguide.config import GuidanceConfig
from mavguide.guidance.limits import vehicle_limits
from mavguide.guidance.polytope import Polytope
from mavguide.planning.predict import FlightPrediction, predict_flight

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
A = TypeVar("A", bound=np.ndarray)


@dataclass(frozen=True)
class PlannedFlight:
    """What is flown. ``config``: as flown (vehicle limits applied, the position box the caller set).
    Per planned waypoint: ``waypoints_ned`` (m, 3), ``inserted`` (a detour waypoint),
    ``source_index`` (the original waypoint it is, or for an inserted one the original waypoint its
    leg leads to), ``radius_m``, ``speed_mps``, ``hold_s``. The obstacles as flown (with margins),
    raw (without), their names and margins. ``start_ned``: where the MPC starts
    (:func:`mpc_start_ned`). ``problems``: the detours' and the prediction's, in that order (empty:
    flyable). ``prediction``: None when not asked for or skipped because of earlier problems."""

    config: GuidanceConfig
    start_ned: FloatArray
    waypoints_ned: FloatArray
    inserted: BoolArray
    source_index: IntArray
    radius_m: FloatArray
    speed_mps: FloatArray
    hold_s: FloatArray
    obstacles: tuple[Polytope, ...]
    raw_obstacles: tuple[Polytope, ...]
    names: tuple[str, ...]
    margins_m: tuple[float, ...]
    problems: tuple[str, ...]
    prediction: FlightPrediction | None
    warnings: tuple[str, ...] = ()

    @property
    def flyable(self) -> bool:
        return not self.problems


def method_warnings(cfg: GuidanceConfig, speed_mps: npt.ArrayLike, n_obstacles: int,
                    prediction: FlightPrediction | None, radius_last_m: float) -> list[str]:
    """Where the configured method is unsafe by its own numbers, said before flight (the paper's
    profile; the recommended one is safe by construction on these two points):

    * the stopping distance from the fastest leg's v-bar (the response lag, then the thrust box's
      whole lateral bound) beyond the perception radius beta with ``perception_mode: fixed``: an
      obstacle first perceived ahead can be entered;
    * the predicted flight overshooting the last waypoint's ball (the paper's (22) arrives at v-bar).
    """
    from mavguide.guidance.limits import lateral_accel_mps2

    out: list[str] = []
    v = float(np.max(np.asarray(speed_mps, dtype=float))) if np.size(speed_mps) else cfg.speed_mps
    a = lateral_accel_mps2(cfg)
    if n_obstacles and cfg.perception_mode == "fixed" and cfg.perception_m > 0 and a > 0:
        stop = v * cfg.response_lag_s + v * v / (2.0 * a)
        if stop > cfg.perception_m:
            out.append(f"from {v:.1f} m/s the vehicle needs {stop:.1f} m to stop ({cfg.response_lag_s:g} s "
                       f"response lag, then {a:.2g} m/s^2), more than the perception radius beta = "
                       f"{cfg.perception_m:g} m: an obstacle first perceived ahead can be entered "
                       "(profile: recommended perceives by the stopping distance)")
    if prediction is not None and prediction.waypoints:
        last = prediction.waypoints[-1]
        if last.reached and last.overshoot_m > radius_last_m + 1e-9:
            why = ", as the paper's reference (22) arrives at v-bar" if cfg.approach == "paper" else ""
            out.append(f"the predicted flight overshoots the last waypoint by {last.overshoot_m:.1f} m "
                       f"before it settles (lambda = {radius_last_m:g} m{why}): approach: decelerate "
                       "(profile: recommended) stops within lambda")
    return out


def mpc_start_ned(start_ned: npt.ArrayLike, waypoints_ned: npt.ArrayLike, box_hi_d: float) -> FloatArray:
    """Where the MPC takes over: ``start_ned``, or straight above it at the first waypoint's height
    when the start lies below the position box's lowest point ``box_hi_d`` (the take-off's climb)."""
    s = np.array(start_ned, dtype=float).reshape(3)
    w = np.asarray(waypoints_ned, dtype=float).reshape(-1, 3)
    if s[2] > box_hi_d and w.shape[0]:
        s[2] = min(float(w[0, 2]), box_hi_d)
    return s


def _frozen(a: A) -> A:
    a.setflags(write=False)
    return a


def plan_flight(
    config: GuidanceConfig,
    start_ned: npt.ArrayLike,
    waypoints_ned: npt.ArrayLike,
    *,
    radius_m: npt.ArrayLike,
    speed_mps: npt.ArrayLike,
    hold_s: npt.ArrayLike,
    obstacles: Sequence[Polytope],
    raw_obstacles: Sequence[Polytope],
    names: Sequence[str],
    margins_m: Sequence[float],
    predict: bool = True,
    waypoint_names: Sequence[str] | None = None,
) -> PlannedFlight:
    """Limits, detours and prediction for ``waypoints_ned`` flown from ``start_ned`` (module docstring).

    ``radius_m``, ``speed_mps``, ``hold_s``: per original waypoint (a number applies to all);
    ``waypoint_names``: how sentences name the original waypoints (default "waypoint i", 1-based).
    """
    cfg = vehicle_limits(config)
    w0 = np.array(waypoints_ned, dtype=float).reshape(-1, 3)
    n = w0.shape[0]
    rad0 = np.broadcast_to(np.asarray(radius_m, dtype=float), (n,))
    spd0 = np.broadcast_to(np.asarray(speed_mps, dtype=float), (n,))
    hld0 = np.broadcast_to(np.asarray(hold_s, dtype=float), (n,))
    obs, raws = tuple(obstacles), tuple(raw_obstacles)
    obs_names, margins = tuple(str(s) for s in names), tuple(float(m) for m in margins_m)
    box_lo, box_hi = np.array(cfg.r_min_ned, dtype=float), np.array(cfg.r_max_ned, dtype=float)
    start = mpc_start_ned(start_ned, w0, float(box_hi[2]))
    problems: list[str] = []
    w, inserted, source = w0, np.zeros(n, dtype=bool), np.arange(n, dtype=np.int64)
    if cfg.detours and n:
        try:
            from mavguide.planning.detour import plan_detours
        except ImportError:   # the detour planner is optional while it is being written
            plan_detours = None  # type: ignore[assignment]
        if plan_detours is not None:
            plan = plan_detours(start, w0, obs, box_lo_ned=box_lo, box_hi_ned=box_hi,
                                clearance_m=cfg.detour_clearance_m, perception_m=cfg.perception_m,
                                names=obs_names, over_the_top=cfg.detour_over_top,
                                corner_cut_m=float(np.max(rad0)) if n else 0.0)
            w = np.asarray(plan.waypoints_ned, dtype=float).reshape(-1, 3)
            inserted = np.asarray(plan.inserted, dtype=bool)
            source = np.asarray(plan.source_index, dtype=np.int64)
            problems += list(plan.problems)
    radius = np.where(inserted, cfg.radius_m, rad0[source])
    speed = spd0[source].astype(float)
    hold = np.where(inserted, 0.0, hld0[source])
    base = [f"waypoint {i + 1}" for i in range(n)] if waypoint_names is None else list(waypoint_names)
    labels = [f"the detour point before {base[s]}" if ins else base[s]
              for ins, s in zip(inserted.tolist(), source.tolist(), strict=True)]
    prediction: FlightPrediction | None = None
    if predict and not problems and w.shape[0]:
        prediction = predict_flight(cfg, w, obs, start_ned=start, raw_obstacles=raws, names=obs_names,
                                    margins_m=margins, radius_m=radius, speed_mps=speed, hold_s=hold,
                                    waypoint_names=labels)
        problems += list(prediction.problems)
    warnings = method_warnings(cfg, speed, len(obs), prediction, float(radius[-1]) if len(radius) else 0.0)
    return PlannedFlight(
        cfg, _frozen(start), _frozen(w.copy()), _frozen(inserted.copy()), _frozen(source.copy()),
        _frozen(np.asarray(radius, float)), _frozen(speed), _frozen(np.asarray(hold, float)),
        obs, raws, obs_names, margins, tuple(problems), prediction, tuple(warnings),
    )


__all__ = ["PlannedFlight", "method_warnings", "mpc_start_ned", "plan_flight"]
