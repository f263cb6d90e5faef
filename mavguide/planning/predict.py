"""The flight prediction of ``mavguide check``: the planned mission flown on the guidance's design model.

The vehicle model is the design model of the MPC, p'' = a (6), with u = F/m + g the acceleration (7)
(u = 0 is hover), and one addition, the vehicle's attitude/thrust response: the acceleration it
achieves follows the command with a first-order lag,

    a' = (u_c - a) / tau,    tau = ``GuidanceConfig.response_lag_s``,

where u_c is the command *as the vehicle gets it*: after the attitude clipping (tilt limit, thrust
range), i.e. ``Guidance.u_prev_ned`` after the step (the u of the clipped force, see
``Guidance._command``). u_c is held over each sample period T and the model is integrated exactly
there (a, v and p are closed forms of t for a constant u_c; tau = 0 is the design model (8)
itself). The prediction starts at rest (v = 0, a = 0: hover) at ``start_ned`` and drives a
:class:`~mavguide.guidance.guidance.Guidance` built with the same configuration, waypoints,
obstacles and per-waypoint lambda, v-bar and hold, once per sample, with the modelled position
and velocity. It stops once the last waypoint's ball (24) has been reached and the vehicle has
stayed within lambda of it at under 0.2 m/s for 1 s, or at ``max_time_s``.

What it leaves out: wind, drag, sensor noise and estimate errors, the link's latency and lost
samples, a thrust that differs from the one asked (wrong hover throttle, weak rotors), and the
attitude loop's own dynamics beyond one time constant. It is the guidance's own answer on a
vehicle that does what it is told a little late, so a predicted collision is a real one (a
real vehicle does not do better), while a predicted clearance is a best case: the Monte Carlo of
the SITL (docs/montecarlo.md) measures the spread around it.

Geometry is judged on the path between samples too: ``substeps`` points per sample period (exact
positions of the model). Per obstacle (:class:`ObstaclePass`): the least Euclidean distance (15)
to the obstacle as flown (with its safety margin), the depth of the deepest point inside the raw
obstacle, and where and when. Per waypoint (:class:`WaypointPass`): when it was reached (the
guidance's commutation (24), or the start of its hold) and the overshoot:

* an intermediate waypoint w_j: the largest distance of the predicted path from the planned
  polyline w_{j-1} -> w_j -> w_{j+1} (w_{-1} is the start) between reaching w_j and reaching
  w_{j+1} (or the end of the prediction);
* the last waypoint: the largest distance from it after first reaching it.

Problems (sentences for the user, in :attr:`FlightPrediction.problems`): an obstacle entered or
passed closer than its margin, with where, when and why: the speed at the first sample of the
episode in which the guidance perceived the obstacle (14)-(15) (with the radius the guidance used
that step, ``Guidance.perception_radius_m`` when it has one, else beta), the distance to it then
and the distance a stop needs from that speed (the response lag, then the thrust box's lateral
bound); or that it was never perceived; or that no face of it separates the leg's waypoints
(16)-(17). And a flight that does not reach its last waypoint in time.

Pure: no I/O, no logging, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mavguide.config import GuidanceConfig
from mavguide.guidance.guidance import Guidance
from mavguide.guidance.limits import lateral_accel_mps2
from mavguide.guidance.obstacles import distance
from mavguide.guidance.polytope import Polytope

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

SETTLE_SPEED_MPS = 0.2      # settled: slower than this ...
SETTLE_TIME_S = 1.0         # ... for this long, within lambda of the last waypoint
DEFAULT_SUBSTEPS = 4        # path points per sample period judged against the obstacles
_INSIDE_TOL = 1e-9          # a point counts as inside when it is deeper than this (m)
_SIDE_TOL = 1e-9            # as the guidance's face selection (16)-(17)


@dataclass(frozen=True)
class ObstaclePass:
    """How the predicted flight passes one obstacle.

    ``closest_m``: the least distance (15) from the predicted path to the obstacle as flown (with
    its margin), 0 when the path enters it. ``depth_m``: the largest penetration into the raw
    obstacle (without margin), 0 when not entered. ``at_ned`` / ``time_s``: the deepest point in the
    raw obstacle when it was entered, else the deepest point in the margin when that was entered,
    else the point of closest approach. ``entered``: the raw obstacle was entered.
    ``within_margin``: the path came closer than the margin (entered the inflated polytope; also
    True when ``entered``).
    """

    name: str
    closest_m: float
    depth_m: float
    at_ned: tuple[float, float, float]
    time_s: float
    entered: bool
    within_margin: bool
    margin_m: float = 0.0


@dataclass(frozen=True)
class WaypointPass:
    """One waypoint: reached (24) or not, when (s from the start), and its overshoot (module docstring)."""

    index: int
    reached: bool
    time_s: float | None
    overshoot_m: float


@dataclass(frozen=True)
class FlightPrediction:
    """The predicted flight: the samples (``time_s``, ``p_ned``, ``v_ned`` at each guidance step),
    per obstacle and per waypoint what happened, the mission time (the last waypoint's ball
    reached, None if never), whether it was reached (``completed``), the problems (sentences; empty:
    nothing predicted against the flight) and the number of guidance steps."""

    time_s: FloatArray
    p_ned: FloatArray
    v_ned: FloatArray
    obstacles: tuple[ObstaclePass, ...]
    waypoints: tuple[WaypointPass, ...]
    mission_time_s: float | None
    completed: bool
    problems: tuple[str, ...]
    steps: int

    @property
    def flyable(self) -> bool:
        return not self.problems


# -- the model ----------------------------------------------------------------------------------------
def _lag_coefficients(t: FloatArray, tau: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """For a' = (u - a) / tau with u constant from a0: a(t) = u + (a0 - u) ca, v(t) = v0 + u t +
    (a0 - u) cv, p(t) = p0 + v0 t + u t^2 / 2 + (a0 - u) cp. tau = 0: a = u at once (ca = cv = cp = 0)."""
    if tau <= 0.0:
        z = np.zeros_like(t)
        return z, z.copy(), z.copy()
    e = np.exp(-t / tau)
    return e, tau * (1.0 - e), tau * (t - tau * (1.0 - e))


def _default_max_time(start: FloatArray, w: FloatArray, speed: FloatArray, hold: FloatArray) -> float:
    pts = np.vstack([start, w])
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return float(3.0 * np.sum(legs / speed) + np.sum(hold) + 20.0)


# -- geometry of the path -----------------------------------------------------------------------------
def _residuals(poly: Polytope, pts: FloatArray) -> FloatArray:
    """max_s (A_s p - b_s) per point: > 0 outside (a lower bound of the distance), < 0 inside."""
    return np.asarray((pts @ poly.A.T - poly.b).max(axis=1), dtype=float)


def _closest(poly: Polytope, pts: FloatArray, smax: FloatArray) -> tuple[float, int]:
    """The least exact distance (15) over ``pts`` (all outside), screened by the lower bound smax."""
    best, k_best = math.inf, 0
    for k in np.argsort(smax, kind="stable").tolist():
        if smax[k] >= best:
            break
        d = distance(poly, pts[k])
        if d < best:
            best, k_best = d, k
    return best, k_best


def _segment_distances(pts: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    d = b - a
    dd = float(d @ d)
    if dd < 1e-18:
        return np.asarray(np.linalg.norm(pts - a, axis=1), dtype=float)
    t = np.clip((pts - a) @ d / dd, 0.0, 1.0)
    return np.asarray(np.linalg.norm(pts - (a + t[:, None] * d), axis=1), dtype=float)


def _fmt(p: npt.ArrayLike) -> str:
    q = np.asarray(p, dtype=float)
    return f"({q[0]:.1f}, {q[1]:.1f}, {q[2]:.1f})"


def _separating(poly: Polytope, a: FloatArray, b: FloatArray) -> bool:
    """Whether some face has both points on its external side (16)-(17), as the guidance decides."""
    lim = poly.b - _SIDE_TOL * (1.0 + np.abs(poly.b))
    return bool(np.any((poly.A @ a >= lim) & (poly.A @ b >= lim)))


# -- the prediction -----------------------------------------------------------------------------------
def predict_flight(
    config: GuidanceConfig,
    waypoints_ned: npt.ArrayLike,
    obstacles: Sequence[Polytope],
    *,
    start_ned: npt.ArrayLike,
    raw_obstacles: Sequence[Polytope] | None = None,
    names: Sequence[str] | None = None,
    margins_m: Sequence[float] | None = None,
    radius_m: npt.ArrayLike | None = None,
    speed_mps: npt.ArrayLike | None = None,
    hold_s: npt.ArrayLike | None = None,
    max_time_s: float | None = None,
    waypoint_names: Sequence[str] | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
) -> FlightPrediction:
    """Fly ``waypoints_ned`` from rest at ``start_ned`` on the lagged design model (module docstring).

    ``obstacles`` are the polytopes the guidance flies with (margin applied); ``raw_obstacles`` the
    same without their margins (default: ``obstacles`` moved in by ``margins_m``, or ``obstacles``
    themselves). ``names`` / ``margins_m`` per obstacle (default: the polytope's name or "obstacle
    i", 0 m); ``radius_m``, ``speed_mps``, ``hold_s`` per waypoint as for ``Guidance``;
    ``waypoint_names`` for the sentences (default "waypoint i", 1-based). ``max_time_s``: default
    3 x the sum of leg length / v-bar, plus the holds, plus 20 s.
    """
    w = np.array(waypoints_ned, dtype=float).reshape(-1, 3)
    start = np.array(start_ned, dtype=float).reshape(3)
    obs = tuple(obstacles)
    n_obs = len(obs)
    margins = [0.0] * n_obs if margins_m is None else [float(m) for m in margins_m]
    if raw_obstacles is not None:
        raws = tuple(raw_obstacles)
    else:
        raws = tuple(o if m == 0.0 else Polytope(o.A, o.b - m, name=o.name)
                     for o, m in zip(obs, margins, strict=True))
    if names is None:
        obs_names = [o.name or f"obstacle {i + 1}" for i, o in enumerate(obs)]
    else:
        obs_names = [str(s) for s in names]
    if not (len(raws) == len(obs_names) == len(margins) == n_obs):
        raise ValueError("obstacles, raw_obstacles, names and margins_m must have the same length")
    n_w = w.shape[0]
    wp_names = [f"waypoint {i + 1}" for i in range(n_w)] if waypoint_names is None else list(waypoint_names)
    if len(wp_names) != n_w:
        raise ValueError(f"waypoint_names must name every waypoint ({n_w})")
    if substeps < 1:
        raise ValueError("substeps must be >= 1")

    g = Guidance(config, w, obs, radius_m=radius_m, speed_mps=speed_mps, hold_s=hold_s)
    cfg = g.config
    T = cfg.sample_time_s
    radius = np.broadcast_to(np.asarray(cfg.radius_m if radius_m is None else radius_m, float), (n_w,))
    speed = np.broadcast_to(np.asarray(cfg.speed_mps if speed_mps is None else speed_mps, float), (n_w,))
    hold = np.broadcast_to(np.asarray(0.0 if hold_s is None else hold_s, float), (n_w,))
    t_max = _default_max_time(start, w, speed, hold) if max_time_s is None else float(max_time_s)
    k_max = max(1, int(math.ceil(t_max / T)))
    tau = float(cfg.response_lag_s)
    ca_T, cv_T, cp_T = (float(c[0]) for c in _lag_coefficients(np.array([T]), tau))
    half_T2 = 0.5 * T * T
    beta0 = float(cfg.perception_m)

    P = np.empty((k_max, 3))
    V = np.empty((k_max, 3))
    A0 = np.empty((k_max, 3))
    U = np.empty((k_max, 3))
    index = np.empty(k_max, dtype=np.int64)
    holding = np.empty(k_max, dtype=bool)
    finished = np.empty(k_max, dtype=bool)
    beta = np.empty(k_max)

    p, v, a = start.copy(), np.zeros(3), np.zeros(3)
    w_last, r_last2 = w[-1], float(radius[-1]) ** 2
    settle_steps = int(math.ceil(SETTLE_TIME_S / T - 1e-9))
    settled_for = 0
    k = 0
    while k < k_max:
        g.step(p, v)
        u = g.u_prev_ned                       # the command as the vehicle gets it (after clipping)
        P[k], V[k], A0[k], U[k] = p, v, a, u
        index[k], holding[k], finished[k] = g.waypoint_index, g.holding, g.finished
        beta[k] = getattr(g, "perception_radius_m", beta0)
        k += 1
        d = a - u
        p = p + v * T + u * half_T2 + d * cp_T
        v = v + u * T + d * cv_T
        a = u + d * ca_T
        if finished[k - 1]:
            e = p - w_last
            if float(e @ e) <= r_last2 and float(v @ v) < SETTLE_SPEED_MPS**2:
                settled_for += 1
                if settled_for >= settle_steps:
                    break
            else:
                settled_for = 0
    K = k
    P, V, A0, U = P[:K], V[:K], A0[:K], U[:K]
    index, holding, finished, beta = index[:K], holding[:K], finished[:K], beta[:K]
    times: FloatArray = np.arange(K, dtype=np.float64) * T

    # the dense path: the start, then ``substeps`` exact points per sample period
    ts = T * np.arange(1, substeps + 1) / substeps
    _, _, cp = _lag_coefficients(ts, tau)
    D = A0 - U
    sub = (P[:, None, :] + V[:, None, :] * ts[None, :, None] + U[:, None, :] * (0.5 * ts * ts)[None, :, None]
           + D[:, None, :] * cp[None, :, None])
    path = np.vstack([P[:1], sub.reshape(-1, 3)])
    path_t = np.concatenate([[0.0], (times[:, None] + ts[None, :]).reshape(-1)])

    # waypoints: reached at the step the guidance switches past them (or starts holding there)
    reached_k: list[int | None] = []
    for j in range(n_w):
        hit = finished if j == n_w - 1 else (index > j) | ((index == j) & holding)
        nz = np.flatnonzero(hit)
        reached_k.append(int(nz[0]) if nz.size else None)
    passes: list[WaypointPass] = []
    for j in range(n_w):
        kj = reached_k[j]
        if kj is None:
            passes.append(WaypointPass(j, False, None, 0.0))
            continue
        t0 = float(times[kj])
        if j == n_w - 1:
            seg = path[path_t >= t0 - 1e-12]
            over = float(np.linalg.norm(seg - w[j], axis=1).max()) if len(seg) else 0.0
        else:
            kn = reached_k[j + 1]
            t1 = float(times[kn]) if kn is not None else math.inf
            seg = path[(path_t >= t0 - 1e-12) & (path_t <= t1 + 1e-12)]
            prev = start if j == 0 else w[j - 1]
            dist = np.minimum(_segment_distances(seg, prev, w[j]), _segment_distances(seg, w[j], w[j + 1]))
            over = float(dist.max()) if len(seg) else 0.0
        passes.append(WaypointPass(j, True, t0, over))

    def since(t: float) -> str:
        done = [j for j in range(n_w) if reached_k[j] is not None and times[reached_k[j]] <= t + 1e-9]
        if not done:
            return f"{t:.1f} s after the start"
        j = done[-1]
        return f"{t - float(times[reached_k[j]]):.1f} s after {wp_names[j]}"

    problems: list[str] = []
    results: list[ObstaclePass] = []
    lat = lateral_accel_mps2(cfg)
    for i in range(n_obs):
        flown, raw, name, margin = obs[i], raws[i], obs_names[i], margins[i]
        s_flown = _residuals(flown, path)
        s_raw = s_flown if raw is flown else _residuals(raw, path)
        entered = bool(s_raw.min() < -_INSIDE_TOL)
        within = bool(s_flown.min() < -_INSIDE_TOL)
        depth = max(0.0, -float(s_raw.min()))
        if entered:
            k_at, closest = int(s_raw.argmin()), 0.0
        elif within:
            k_at, closest = int(s_flown.argmin()), 0.0
        else:
            closest, k_at = _closest(flown, path, s_flown)
        at, t_at = path[k_at], float(path_t[k_at])
        at_t = (float(at[0]), float(at[1]), float(at[2]))
        results.append(ObstaclePass(name, closest, depth if entered else 0.0, at_t, t_at, entered, within,
                                    margin))
        if not within:
            continue
        if entered:
            what = f"enters obstacle '{name}' {depth:.1f} m deep at {_fmt(at)}, {since(t_at)}"
        else:
            raw_d, k_raw = _closest(raw, path, s_raw)
            what = (f"passes {raw_d:.2f} m from obstacle '{name}', closer than its margin of {margin:g} m, "
                    f"at {_fmt(path[k_raw])}, {since(float(path_t[k_raw]))}")
        why = _why(flown, P, V, beta, index, w, start, wp_names, min(K - 1, max(0, (k_at - 1) // substeps)),
                   cfg.response_lag_s, lat)
        problems.append(f"the predicted flight {what}: {why}")

    completed = bool(finished.any())
    mission_time = float(times[reached_k[-1]]) if reached_k[-1] is not None else None
    if not completed:
        first = next(j for j in range(n_w) if reached_k[j] is None)
        problems.append(f"the predicted flight does not reach {wp_names[first]} within {t_max:.0f} s")
    for arr in (times, P, V):
        arr.setflags(write=False)
    return FlightPrediction(times, P, V, tuple(results), tuple(passes), mission_time, completed,
                            tuple(problems), K)


def _why(poly: Polytope, P: FloatArray, V: FloatArray, beta: FloatArray, index: IntArray, w: FloatArray,
         start: FloatArray, wp_names: Sequence[str], k_at: int, lag_s: float, lat_mps2: float) -> str:
    """Why the guidance did not keep away from ``poly`` up to step ``k_at``: the speed and the
    distance when it was first perceived in the episode that ended there, against the stop."""
    d = np.array([distance(poly, P[k]) for k in range(k_at + 1)])
    seen = (beta[: k_at + 1] > 0.0) & (d <= beta[: k_at + 1])
    if not seen.any():
        b = float(beta[k_at])
        return "never perceived: perception is off (beta = 0)" if b <= 0.0 else (
            f"never perceived: beta = {b:.1f} m")
    k0 = int(np.flatnonzero(seen)[-1])
    while k0 > 0 and seen[k0 - 1]:
        k0 -= 1
    v0 = float(np.linalg.norm(V[k0]))
    stop = v0 * lag_s + v0 * v0 / (2.0 * lat_mps2)
    out = (f"from {v0:.1f} m/s a stop needs {stop:.1f} m ({lag_s:g} s response lag, then "
           f"{lat_mps2:g} m/s^2, the thrust box's lateral bound); the obstacle is perceived "
           f"{d[k0]:.1f} m ahead")
    j = int(index[k0])
    prev = start if j == 0 else w[j - 1]
    if not _separating(poly, prev, w[j]):
        frm = "the start" if j == 0 else wp_names[j - 1]
        out += (f", and no face of it has both {frm} and {wp_names[j]} outside (16)-(17): the guidance "
                "could only keep the face nearest the vehicle")
    return out


__all__ = ["FlightPrediction", "ObstaclePass", "WaypointPass", "predict_flight"]
