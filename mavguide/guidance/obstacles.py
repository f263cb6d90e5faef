"""Obstacle perception and face selection: the paper's (14)-(18), in local NED metres.

An obstacle is a :class:`~mavguide.guidance.polytope.Polytope` ``{r : A r <= b}`` (4) with unit
normals, so ``A r - b`` is the signed distance of ``r`` to each face plane.

Decisions the paper leaves open (all tested in ``tests/guidance/test_obstacles.py``):

* Distance (15) is the exact Euclidean distance to the closed polytope (0 inside or on it),
  computed without any solver: the projection of an outside point lies inside a facet (then that
  facet has the largest residual and the distance is that residual), on an edge or at a vertex (the
  smallest clamped edge projection). Edges and the other per-polytope arrays are precomputed by
  ``Polytope``; axis-aligned boxes use the closed form ``|max(lo - p, 0, p - hi)|``. Cross-checked
  against an independent least-distance solve (scipy NNLS) in the tests.
* Perception (14) uses ``d <= beta``; ``beta <= 0`` turns it off (nothing is ever perceived). The
  largest face residual ``max(A p - b)`` is a lower bound of the distance and screens far obstacles
  out before the exact distance is computed.
* Face selection (16)-(17) imposes *every* face whose closed external halfspace ``A_s r >= b_s``
  contains both the previous and the next waypoint (the paper's plural), even a face the vehicle is
  currently on the wrong side of (the QP's slack reports that). For the first waypoint there is no
  previous one: the caller passes the position of the first ``step``
  (:attr:`mavguide.guidance.reference.WaypointSwitcher.previous_ned`).
* No face qualifies when the leg between the two waypoints passes through the obstacle (the mission
  check refuses such missions). In flight the face the vehicle is furthest outside of (largest
  ``A_s p - b_s``) is imposed instead: it keeps the vehicle on the side it is on, and it is the row
  closest to being satisfied. If the vehicle is inside, that is the face with the shallowest
  penetration, the nearest way out. Such rows are flagged in :attr:`ObstacleRows.fallback`.

Speed: :class:`ObstacleSet` stacks the faces of all obstacles, so one step costs one matrix-vector
product plus exact distances only for the obstacles whose largest residual is within beta (boxes in
closed form); the face selection (16)-(17) depends only on the leg and is memoised per leg, and so
are the rows (18) of each set of perceived obstacles on a leg (with the fallback face where one is
used: it is read off the step's residuals). Plain tuples are stacked once and memoised; lists are
stacked per call.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np
import numpy.typing as npt

from mavguide.guidance.polytope import Polytope, PrismData

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_FACE_TOL = 1e-9  # feasibility tolerance of a face-plane projection (relative to 1 + |b|)
_SIDE_TOL = 1e-9  # a waypoint on a face plane counts as inside that face's external halfspace
_LEG_CACHE = 256  # legs whose face selection (16)-(17), and row sets (18), an ObstacleSet keeps


def distance(poly: Polytope, p_ned: npt.ArrayLike) -> float:
    """Exact Euclidean distance (15) from ``p_ned`` to the closed polytope; 0 inside or on the boundary.

    ``d = min_{A r <= b} |r - p|``. Boxes and vertical prisms use closed forms (:func:`_prism_distance`);
    other polytopes the face / edge candidates of :func:`_distance_outside`.
    """
    p = np.asarray(p_ned, dtype=float).reshape(3)
    if poly.box_lo is not None:
        return _box_distance(poly, p)
    s = poly.A @ p - poly.b
    if s.max() <= 0.0:
        return 0.0
    if poly.prism_data is not None:
        return _prism_distance(poly.prism_data, p, s)
    return _distance_outside(poly, p, s)


def _box_distance(poly: Polytope, p: FloatArray) -> float:
    lo, hi = poly.box_lo, poly.box_hi
    assert lo is not None and hi is not None
    x, y, z = float(p[0]), float(p[1]), float(p[2])
    dx = max(float(lo[0]) - x, 0.0, x - float(hi[0]))
    dy = max(float(lo[1]) - y, 0.0, y - float(hi[1]))
    dz = max(float(lo[2]) - z, 0.0, z - float(hi[2]))
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def _prism_distance(pr: PrismData, p: FloatArray, s: FloatArray) -> float:
    """The closed form for a vertical prism (``s = A p - b``): the distance to the polygon in (N, E)
    (0 when no side row is positive, else the nearest edge, the polygon being convex) and to the D
    interval, combined as sqrt(d_ne^2 + d_d^2), exact for a product of sets."""
    n, e, d = p.tolist()
    dd = max(pr.d_min - d, 0.0, d - pr.d_max)
    sl = s.tolist()
    if max(sl[i] for i in pr.side_rows) <= 0.0:
        return dd
    x, y = n - pr.center_ne[0], e - pr.center_ne[1]
    best = math.inf
    for n0, e0, dn, de, inv in pr.edges:
        rn, re = x - n0, y - e0
        t = (rn * dn + re * de) * inv
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        rn -= t * dn
        re -= t * de
        r2 = rn * rn + re * re
        if r2 < best:
            best = r2
    return math.sqrt(best + dd * dd)


def _distance_outside(poly: Polytope, p: FloatArray, s: FloatArray) -> float:
    """The general exact distance for a point outside (``s = A p - b`` has a positive entry).

    If the projection lies inside a facet j, then ``p - proj = s_j A_j`` and every other row has
    ``s_i <= s_j A_i.A_j <= s_j``: facet j has the largest residual. So: project onto the plane of the
    largest residual; if that point is feasible (its residuals are ``s - s_i (A A^T)[:, i]``) the
    distance is ``s_i``. Otherwise the projection is on an edge or a vertex, and the distance is the
    smallest clamped projection onto the edges (the vertices are edge ends). Every candidate is a
    point of the polytope, so the minimum is exact.
    """
    dd = poly.distance_data
    i = int(s.argmax())
    si = float(s[i])
    if (s - si * dd.gram[:, i] <= dd.face_tol).all():
        return si
    diff = (p - dd.center) - dd.edge_start           # (n_e, 3) p - e0, relative to the centroid
    u = (diff * dd.edge_dir).sum(axis=1)              # (p - e0).d
    t = np.minimum(np.maximum(u / dd.d_dot_d, 0.0), 1.0)
    r = diff - t[:, None] * dd.edge_dir               # p - (e0 + t d), formed directly (no cancellation)
    r2 = (r * r).sum(axis=1)
    return math.sqrt(max(float(r2.min()), 0.0))


class ObstacleSet(Sequence[Polytope]):
    """An immutable sequence of polytopes with all their rows stacked (built once, e.g. per mission).

    Perception and face selection then cost one matrix product per step whatever the number of
    obstacles. The functions below accept any sequence of polytopes and wrap it on the fly; pass an
    ObstacleSet to skip that. Indices are those of the sequence given.
    """

    __slots__ = ("_polys", "A", "b", "starts", "stops", "is_box", "_tol", "_legs", "_rows", "_near")

    def __init__(self, obstacles: Iterable[Polytope]) -> None:
        self._polys = tuple(obstacles)
        for o in self._polys:
            if not isinstance(o, Polytope):
                raise TypeError(f"obstacles must be Polytope instances, got {type(o).__name__}")
        counts = np.array([o.A.shape[0] for o in self._polys], dtype=np.int64)
        self.stops = np.cumsum(counts)
        self.starts = self.stops - counts
        self.A = np.vstack([o.A for o in self._polys]) if self._polys else np.zeros((0, 3))
        self.b = np.concatenate([o.b for o in self._polys]) if self._polys else np.zeros(0)
        self.is_box = [o.box_lo is not None for o in self._polys]
        self._tol = _SIDE_TOL * (1.0 + np.abs(self.b))
        for arr in (self.A, self.b, self.starts, self.stops, self._tol):
            arr.setflags(write=False)
        self._legs: dict[bytes, tuple[BoolArray, list[list[int]]]] = {}
        self._rows: dict[tuple[bytes, tuple[int, ...]], ObstacleRows] = {}
        self._near: dict[tuple[bytes, float], list[int]] = {}     # leg_face_sets: per leg and radius

    def both_outside(self, w_prev: FloatArray, w_next: FloatArray) -> BoolArray:
        """Per face: its closed external halfspace holds both waypoints (16)-(17), with the
        waypoint-on-the-plane tolerance; memoised per leg (a leg is flown for many steps)."""
        return self._leg(w_prev.tobytes() + w_next.tobytes(), w_prev, w_next)[0]

    def _leg(self, key: bytes, w_prev: FloatArray, w_next: FloatArray) -> tuple[BoolArray, list[list[int]]]:
        """both_outside for the leg ``key`` and, per obstacle, the local indices of its faces that hold."""
        hit = self._legs.get(key)
        if hit is None:
            lim = self.b - self._tol
            both = (self.A @ w_prev >= lim) & (self.A @ w_next >= lim)
            both.setflags(write=False)
            bounds = zip(self.starts.tolist(), self.stops.tolist(), strict=True)
            sel = [np.flatnonzero(both[a:z]).tolist() for a, z in bounds]
            if len(self._legs) >= _LEG_CACHE:
                self._legs.clear()
                self._rows.clear()
            hit = self._legs[key] = (both, sel)
        return hit

    def leg_rows(self, key: bytes, idx: list[int], sel: list[list[int]],
                 pick: tuple[int, ...]) -> ObstacleRows:
        """The rows (18) of the perceived obstacles ``idx`` on the leg ``key``: per obstacle its faces
        ``sel`` that hold both waypoints, or when it has none the face ``pick`` (its local index, the
        fallback; -1 where not needed). They depend on the leg, ``idx`` and ``pick`` only, so they
        are memoised (read-only arrays)."""
        mk = (key, tuple(idx) + pick)
        hit = self._rows.get(mk)
        if hit is None:
            starts = self.starts.tolist()
            local = [sel[i] if k < 0 else [k] for i, k in zip(idx, pick, strict=True)]
            per = list(zip(idx, pick, local, strict=True))
            ri = np.array([starts[i] + k for i, _, ks in per for k in ks], dtype=np.int64)
            hit = ObstacleRows(self.A[ri], self.b[ri],
                               np.array([i for i, _, ks in per for _ in ks], dtype=np.int64),
                               np.array([k for ks in local for k in ks], dtype=np.int64),
                               np.array([fb >= 0 for _, fb, ks in per for _ in ks], dtype=bool))
            for arr in (hit.normals, hit.offsets, hit.obstacle_index, hit.row_index, hit.fallback):
                arr.setflags(write=False)
            if len(self._rows) >= _LEG_CACHE:
                self._rows.clear()
            self._rows[mk] = hit
        return hit

    @overload
    def __getitem__(self, i: int) -> Polytope: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[Polytope]: ...
    def __getitem__(self, i: int | slice) -> Polytope | Sequence[Polytope]:
        return self._polys[i]

    def __len__(self) -> int:
        return len(self._polys)

    def __repr__(self) -> str:
        return f"ObstacleSet({len(self._polys)} polytopes, {self.b.shape[0]} faces)"


_TUPLE_CACHE: dict[tuple[int, ...], tuple[tuple[Polytope, ...], ObstacleSet]] = {}
_TUPLE_CACHE_SIZE = 16


def as_obstacle_set(obstacles: Sequence[Polytope]) -> ObstacleSet:
    """``obstacles`` itself if it is already an ObstacleSet, else the stacked set.

    Tuples (immutable, like the Polytopes in them) are memoised by the identities of their polytopes
    in a small bounded cache that keeps them alive: a caller passing the same polytopes again (every
    step, or each new Guidance of a campaign, of the bench's laps, of the daemon's next mission) gets
    the same ObstacleSet, with its face selections (16)-(18) already made. Other sequences (lists may
    change between calls) are stacked on every call.
    """
    if isinstance(obstacles, ObstacleSet):
        return obstacles
    if isinstance(obstacles, tuple):
        key = tuple(id(o) for o in obstacles)
        hit = _TUPLE_CACHE.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[0], obstacles, strict=True)):
            return hit[1]
        made = ObstacleSet(obstacles)
        if len(_TUPLE_CACHE) >= _TUPLE_CACHE_SIZE:
            _TUPLE_CACHE.pop(next(iter(_TUPLE_CACHE)))
        _TUPLE_CACHE[key] = (obstacles, made)
        return made
    return ObstacleSet(obstacles)


def _perceived(obs: ObstacleSet, p: FloatArray, s_all: FloatArray, beta_m: float) -> list[int]:
    if not beta_m > 0.0 or not len(obs):
        return []
    smax = np.maximum.reduceat(s_all, obs.starts)  # largest face residual: a lower bound of (15)
    if smax.min() > beta_m:
        return []
    found: list[int] = []
    for i in np.flatnonzero(smax <= beta_m).tolist():
        if smax[i] <= 0.0:
            found.append(i)          # inside or on the boundary: distance 0
            continue
        poly = obs[i]
        if obs.is_box[i]:
            d = _box_distance(poly, p)
        elif poly.prism_data is not None:
            d = _prism_distance(poly.prism_data, p, s_all[obs.starts[i]:obs.stops[i]])
        else:
            d = _distance_outside(poly, p, s_all[obs.starts[i]:obs.stops[i]])
        if d <= beta_m:
            found.append(i)
    return found


def perceived(obstacles: Sequence[Polytope], p_ned: npt.ArrayLike, beta_m: float) -> list[int]:
    """Indices of the obstacles perceived at ``p_ned``: distance (15) <= beta (14). ``beta <= 0``: none."""
    if not beta_m > 0.0:
        return []
    obs = as_obstacle_set(obstacles)
    p = np.asarray(p_ned, dtype=float).reshape(3)
    return _perceived(obs, p, obs.A @ p - obs.b, beta_m)


def _empty_int() -> IntArray:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class ObstacleRows:
    """The stacked obstacle constraint (18): ``-Theta_k y <= -theta_k``, i.e. ``Theta_k y >= theta_k``.

    normals: (n_o, 3) rows Theta_k (unit outward normals of the chosen faces).
    offsets: (n_o,) theta_k.
    obstacle_index: (n_o,) which obstacle (index into the sequence given) each row comes from.
    row_index: (n_o,) which row (face) of that obstacle's ``A``.
    fallback: (n_o,) True where no face held both waypoints and the vehicle's furthest-outside face
        was imposed instead (see the module docstring).
    """

    normals: FloatArray
    offsets: FloatArray
    obstacle_index: IntArray
    row_index: IntArray
    fallback: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def count(self) -> int:
        """n_o, the number of rows."""
        return int(self.offsets.shape[0])

    @classmethod
    def empty(cls) -> ObstacleRows:
        """No rows (a shared instance: its arrays are read-only)."""
        return _EMPTY_ROWS


def _make_empty() -> ObstacleRows:
    arrays = (np.zeros((0, 3)), np.zeros(0), _empty_int(), _empty_int(), np.zeros(0, dtype=bool))
    for a in arrays:
        a.setflags(write=False)
    return ObstacleRows(*arrays)


_EMPTY_ROWS = _make_empty()


def obstacle_constraints(
    obstacles: Sequence[Polytope],
    p_ned: npt.ArrayLike,
    w_prev_ned: npt.ArrayLike,
    w_next_ned: npt.ArrayLike,
    beta_m: float,
) -> ObstacleRows:
    """The rows (18) for the obstacles perceived at ``p_ned`` (14)-(15), faces chosen by (16)-(17).

    ``w_prev_ned`` is w_{j-1} (for the first waypoint: the position of the first step) and
    ``w_next_ned`` is w_j, the waypoint being flown to. For each perceived obstacle every row whose
    closed external halfspace ``A_s r >= b_s`` holds both waypoints is imposed; when none does, the
    row with the largest ``A_s p - b_s`` (flagged ``fallback``). Rows are ordered by obstacle, then
    by face. Pass an :class:`ObstacleSet` to avoid re-stacking the rows every call.
    """
    if not beta_m > 0.0:
        return ObstacleRows.empty()
    obs = as_obstacle_set(obstacles)
    if not len(obs):
        return ObstacleRows.empty()
    p = np.asarray(p_ned, dtype=float).reshape(3)
    s_all = obs.A @ p - obs.b
    idx = _perceived(obs, p, s_all, beta_m)
    if not idx:
        return ObstacleRows.empty()
    wp = np.asarray(w_prev_ned, dtype=float).reshape(3)
    wn = np.asarray(w_next_ned, dtype=float).reshape(3)
    key = wp.tobytes() + wn.tobytes()
    _, sel_leg = obs._leg(key, wp, wn)
    # an obstacle without a face that holds both waypoints: its furthest-outside face (fallback)
    starts, stops = obs.starts, obs.stops
    pick = tuple(-1 if sel_leg[i] else int(np.argmax(s_all[starts[i]:stops[i]])) for i in idx)
    return obs.leg_rows(key, idx, sel_leg, pick)


def segment_distance(poly: Polytope, a_ned: npt.ArrayLike, b_ned: npt.ArrayLike,
                     tol_m: float = 1e-3) -> float:
    """Distance (15) from the segment [a, b] to the polytope, within ``tol_m``: the distance to a convex
    set is convex along a line, so a golden-section search over the segment finds its minimum."""
    a = np.asarray(a_ned, dtype=float).reshape(3)
    b = np.asarray(b_ned, dtype=float).reshape(3)
    d = b - a
    length = float(np.sqrt(d @ d))
    lo, hi = 0.0, 1.0
    inv_phi = (math.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - inv_phi * (hi - lo), lo + inv_phi * (hi - lo)
    f1, f2 = distance(poly, a + x1 * d), distance(poly, a + x2 * d)
    while (hi - lo) * length > tol_m:
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - inv_phi * (hi - lo)
            f1 = distance(poly, a + x1 * d)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + inv_phi * (hi - lo)
            f2 = distance(poly, a + x2 * d)
    return min(f1, f2, distance(poly, a), distance(poly, b))


def leg_face_sets(obs: ObstacleSet, w_prev_ned: npt.ArrayLike, w_next_ned: npt.ArrayLike, radius_m: float,
                  limit: int = 32) -> list[ObstacleRows]:
    """The rows (18) that :func:`obstacle_constraints` can give on the leg w_prev -> w_next when one or
    two of the obstacles within ``radius_m`` of the leg are perceived: for building their face data
    before flight. An obstacle with faces that hold both waypoints gives those; one without gives its
    fallback face, which depends on the vehicle's position, so each of its faces is taken in turn. At
    most ``limit`` sets, the single obstacles first; each set is memoised in ``obs`` as the flight will
    ask for it, and so are the obstacles near each leg."""
    wp = np.asarray(w_prev_ned, dtype=float).reshape(3)
    wn = np.asarray(w_next_ned, dtype=float).reshape(3)
    key = wp.tobytes() + wn.tobytes()
    _, sel = obs._leg(key, wp, wn)
    near = obs._near.get((key, radius_m))
    if near is None:
        near = []
        d = wn - wp
        dd = max(float(d @ d), 1e-12)
        for i, poly in enumerate(obs):
            c = poly.distance_data.center
            reach = float(np.max(np.linalg.norm(poly.vertices - c, axis=1)))
            t = min(max(float((c - wp) @ d) / dd, 0.0), 1.0)
            if float(np.linalg.norm(wp + t * d - c)) - reach > radius_m:     # bounding sphere: too far
                continue
            if segment_distance(poly, wp, wn) <= radius_m:
                near.append(i)
        if len(obs._near) >= _LEG_CACHE:
            obs._near.clear()
        obs._near[(key, radius_m)] = near
    picks = {i: [-1] if sel[i] else list(range(int(obs.stops[i] - obs.starts[i]))) for i in near}
    sets: list[tuple[list[int], tuple[int, ...]]] = [([i], (f,)) for i in near for f in picks[i]]
    sets += [([i, k], (f, g)) for n, i in enumerate(near) for k in near[n + 1:]
             for f in picks[i] for g in picks[k]]
    return [obs.leg_rows(key, idx, sel, pick) for idx, pick in sets[:limit]]
