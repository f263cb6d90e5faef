"""Reference trajectory (19)-(23) and waypoint commutation (24), in local NED metres.

Decisions the paper leaves open (tested in ``tests/guidance/test_reference.py``):

* Commutation (24) is checked once per step, before the reference is built, and advances at most one
  waypoint per step (the paper switches "as soon as" ``|y_k - w_j| <= lambda``; a ball reached in the
  same step as the next one is handled on the next step).
* Hold times (Mission Planner's hold, converted by the caller to steps): on reaching a waypoint with
  ``hold_steps = h > 0`` the switcher reports ``holding`` for ``h`` update() calls (the reaching one
  included), counted whatever the position does, and switches on the call after them. The caller
  flies the (22)-style reference ``w_j`` meanwhile. ``h = 0``: switch immediately.
* The last waypoint: once its ball is reached ``finished`` latches and the reference is (22) forever;
  its hold time is irrelevant (the hover never ends) and ``holding`` stays False.
* ``mode="paper"`` takes (20) literally. Its parabola peaks at the waypoint at t = 2d/v and then
  runs back, fast when d is small: with v = 3 m/s, N T = 2 s and d = lambda = 0.5 m the last
  reference point is 12 m behind the vehicle (s(2 s) = 6 - 9 * 4 / 2 = -12 m). ``"hold_at_waypoint"``
  caps t at 2d/v, so the reference stops at w_j. Measured on the design model (paper limits,
  disturbance N(0, 0.1^2) m/s^2 per axis, 10 to 20 seeds), the two differ little: hold_at_waypoint
  finishes about 0.1 s sooner per decelerated approach but reaches the waypoint faster and passes
  closer to a wall beside it (0.51 m against 0.73 m in a corridor case); the literal turn-back acts
  as extra braking. The literal form stays the default.
* The vehicle exactly at the waypoint (``d = |w_j - y_k| < 1e-9`` m): ``n_k`` is undefined, the
  reference is the waypoint itself (as (22)); this is the limit of the decelerated form (20)-(21).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_D_EPS_M = 1e-9
REFERENCE_MODES = ("paper", "hold_at_waypoint")


@lru_cache(maxsize=32)
def _times(horizon_n: int, sample_time_s: float) -> FloatArray:
    t = np.arange(1, horizon_n + 1, dtype=float) * sample_time_s
    t.setflags(write=False)
    return t


class WaypointSwitcher:
    """Waypoint commutation (24) with per-waypoint radius lambda and hold time (in steps).

    ``update(p_ned)`` is called once per step before the reference is built and returns the 0-based
    index of the waypoint being flown to. ``previous_ned`` is w_{j-1}, or for j = 0 the position
    passed to the first update() (the start of the first leg, used by the face selection (16)-(17));
    before the first update() it is w_0.
    """

    __slots__ = ("_w", "_r", "_hold", "index", "finished", "holding", "previous_ned", "_left", "_started")

    def __init__(self, waypoints_ned: npt.ArrayLike, radius_m: npt.ArrayLike,
                 hold_steps: npt.ArrayLike) -> None:
        w = np.array(waypoints_ned, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 1:
            raise ValueError(f"waypoints must be an (n >= 1, 3) NED array, got shape {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("waypoints must be finite")
        n = w.shape[0]
        r = np.broadcast_to(np.asarray(radius_m, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(r)) or np.any(r <= 0.0):
            raise ValueError("every waypoint radius must be finite and > 0")
        h_raw = np.broadcast_to(np.asarray(hold_steps), (n,))
        h = h_raw.astype(np.int64)
        if np.any(h != h_raw) or np.any(h < 0):
            raise ValueError("hold_steps must be non-negative integers")
        w.setflags(write=False)
        self._w = w
        self._r = r
        self._hold = h
        self.index = 0
        self.finished = False
        self.holding = False
        self.previous_ned: FloatArray = w[0].copy()  # replaced by the first update()'s position
        self._left = 0
        self._started = False

    @property
    def waypoints_ned(self) -> FloatArray:
        return self._w

    @property
    def current_ned(self) -> FloatArray:
        """w_j, the waypoint being flown to (the last one once finished)."""
        return self._w[self.index]

    def _advance(self) -> None:
        self.previous_ned = self._w[self.index].copy()
        self.index += 1
        self.holding = False

    def update(self, p_ned: npt.ArrayLike) -> int:
        """Apply (24) at the position ``p_ned``; returns the index of the waypoint being flown to."""
        p = np.asarray(p_ned, dtype=float).reshape(3)
        if not self._started:
            self._started = True
            self.previous_ned = p.copy()
        if self.finished:
            return self.index
        if self.holding:
            if self._left <= 0:
                self._advance()
            else:
                self._left -= 1
            return self.index
        j = self.index
        dv = p - self._w[j]
        if float(dv @ dv) <= self._r[j] * self._r[j]:
            if j == self._w.shape[0] - 1:
                self.finished = True
            elif self._hold[j] > 0:
                self.holding = True
                self._left = int(self._hold[j]) - 1  # holding calls still to come after this one
            else:
                self._advance()
        return self.index


def corner_speed_mps(overshoot_m: float, brake_mps2: float, lag_s: float) -> float:
    """The speed from which the vehicle stops within ``overshoot_m``: its response lag at that speed
    plus v^2 / 2a, i.e. the root of ``v lag + v^2 / (2 a) = overshoot_m`` (approach 'decelerate')."""
    a, lag, o = float(brake_mps2), float(lag_s), float(overshoot_m)
    return a * (-lag + float(np.sqrt(lag * lag + 2.0 * o / a)))


def approach_speeds(waypoints_ned: npt.ArrayLike, speed_mps: npt.ArrayLike, hold_s: npt.ArrayLike,
                    overshoot_m: npt.ArrayLike, brake_mps2: float, lag_s: float) -> FloatArray:
    """Per waypoint, the speed at which approach 'decelerate' reaches it (not part of the paper).

    The last waypoint and one with a hold time: 0 (stop there). Otherwise the overshoot of a turn by
    theta comes from the velocity across the next leg, v sin(theta) (all of v beyond 90 degrees), so
    v_c = v_o / sin(theta), capped at the leg's v-bar, where v_o = :func:`corner_speed_mps` of the
    overshoot bound; the first waypoint, whose incoming leg starts wherever the vehicle is, takes v_o.
    """
    w = np.asarray(waypoints_ned, dtype=float).reshape(-1, 3)
    n = w.shape[0]
    v_bar = np.broadcast_to(np.asarray(speed_mps, dtype=float), (n,))
    hold = np.broadcast_to(np.asarray(hold_s, dtype=float), (n,))
    over = np.broadcast_to(np.asarray(overshoot_m, dtype=float), (n,))
    out = np.zeros(n)
    for j in range(n - 1):
        if hold[j] > 0.0:
            continue
        v_o = corner_speed_mps(float(over[j]), brake_mps2, lag_s)
        if j == 0:
            out[j] = min(v_o, float(v_bar[j]))
            continue
        a_in, a_out = w[j] - w[j - 1], w[j + 1] - w[j]
        n_in, n_out = float(np.sqrt(a_in @ a_in)), float(np.sqrt(a_out @ a_out))
        if n_in < _D_EPS_M or n_out < _D_EPS_M:
            out[j] = min(v_o, float(v_bar[j]))
            continue
        cos_t = float(a_in @ a_out) / (n_in * n_out)
        sin_t = float(np.sqrt(max(0.0, 1.0 - cos_t * cos_t))) if cos_t > 0.0 else 1.0
        out[j] = float(v_bar[j]) if sin_t * float(v_bar[j]) <= v_o else v_o / sin_t
    return out


def _approach_distance(d: float, v_bar: float, v_end: float, a: float, t: FloatArray) -> FloatArray:
    """Distance along the leg at times ``t`` of a point that starts ``d`` before the waypoint at the
    speed the profile allows there, cruises at ``v_bar``, brakes at ``a`` to pass the waypoint at
    ``v_end`` and goes on at ``v_end`` (stops there when ``v_end = 0``)."""
    v_end = min(v_end, v_bar)
    d_brake = (v_bar * v_bar - v_end * v_end) / (2.0 * a)      # braking distance from v_bar to v_end
    if d >= d_brake:                                           # cruise first
        v0, t_cruise = v_bar, (d - d_brake) / v_bar
    else:                                                      # already braking
        v0, t_cruise = float(np.sqrt(v_end * v_end + 2.0 * a * d)), 0.0
    t_brake = (v0 - v_end) / a
    tb = np.clip(t - t_cruise, 0.0, t_brake)
    s = v0 * np.minimum(t, t_cruise) + v0 * tb - 0.5 * a * tb * tb
    return s + v_end * np.maximum(t - t_cruise - t_brake, 0.0)


def reference_trajectory(
    p_ned: npt.ArrayLike,
    w_ned: npt.ArrayLike,
    speed_mps: float,
    horizon_n: int,
    sample_time_s: float,
    *,
    decelerate: bool,
    hold: bool,
    mode: str = "paper",
    approach: tuple[float, ...] | None = None,
) -> FloatArray:
    """The reference (23) as an (N, 3) array of y-bar_{k+i|k}, i = 1..N.

    ``hold``: (22), every row is ``w_ned``. Otherwise, with ``n_k = (w - p)/|w - p|``:
    ``decelerate=False``: (19) ``p + n v i T``;
    ``decelerate=True``: (20) ``p + n (v t + a t^2/2)`` with t = iT and a = -v^2/(2|w - p|) (21).
    ``mode="paper"`` takes (20) literally: the parabola's vertex is at the waypoint (t = 2d/v), after
    which it turns back. ``mode="hold_at_waypoint"`` stops the decelerated reference at ``w_ned``
    (t is capped at 2d/v). ``|w - p| < 1e-9`` m gives the waypoint itself on every row.

    ``approach = (v_end, a[, lead_m[, v_now]])`` (approach 'decelerate', beyond the paper): the
    distance along ``n`` is at most that of a point braking at ``a`` so as to pass ``w_ned`` at
    ``v_end`` (and to stop there when ``v_end = 0``); the smaller of it and the form above is taken,
    row by row. ``lead_m`` (default 0) starts that braking as if the waypoint were ``lead_m``
    nearer: the caller's allowance for the vehicle's response lag (its speed times the lag), so a
    vehicle that answers late still passes the waypoint at ``v_end``. ``v_now`` (default: none) is
    the vehicle's speed along ``n``: the reference then also speeds up from it at most at ``a``
    (``v_now t + a t^2 / 2``), so the MPC is not asked to catch a reference that runs away from a
    vehicle at rest and then overshoots the braking that follows.
    """
    w = np.asarray(w_ned, dtype=float).reshape(3)
    if mode not in REFERENCE_MODES:
        raise ValueError(f"unknown reference mode {mode!r}, expected one of {REFERENCE_MODES}")
    if horizon_n < 1:
        raise ValueError("horizon_n must be >= 1")
    if hold:
        return np.tile(w, (horizon_n, 1))
    p = np.asarray(p_ned, dtype=float).reshape(3)
    dv = w - p
    d = float(np.sqrt(dv @ dv))
    if d < _D_EPS_M:
        return np.tile(w, (horizon_n, 1))
    v = float(speed_mps)
    if not v > 0.0:
        raise ValueError("speed_mps must be > 0")
    n = dv / d
    t = _times(int(horizon_n), float(sample_time_s))
    if decelerate:
        a = -v * v / (2.0 * d)  # (21)
        if mode == "hold_at_waypoint":
            t = np.minimum(t, 2.0 * d / v)
        s = v * t + 0.5 * a * t * t  # (20)
    else:
        s = v * t  # (19)
    if approach is not None:
        v_end, a_b = float(approach[0]), float(approach[1])
        lead = float(approach[2]) if len(approach) > 2 else 0.0
        s = np.minimum(s, _approach_distance(max(d - lead, 0.0), v, v_end, a_b, t))
        if len(approach) > 3:
            v_now = max(float(approach[3]), 0.0)
            s = np.minimum(s, v_now * t + 0.5 * a_b * t * t)
    return p + s[:, None] * n
