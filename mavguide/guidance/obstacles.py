"""Obstacle perception and face selection: the paper's (14)-(18), in local NED metres.

An obstacle is a :class:`~mavguide.guidance.polytope.Polytope` ``{r : A r <= b}`` (4) with unit
normals, so ``A r - b`` is the signed distance of ``r`` to each face plane.

Decisions the paper leaves open (all tested in ``tests/guidance/test_obstacles.py``):

* Distance (15) is the exact Euclidean distance to the closed polytope (0 inside or on it). It is
  computed without any solver: the projection of an outside point onto a convex polytope lies in the
  relative interior of a face, of an edge or at a vertex, so the distance is the smallest over the
  face-plane projections that are feasible, the clamped edge projections and the vertices (all of
  which are points of the polytope). The edges are precomputed by ``Polytope``; axis-aligned boxes use
  the closed form ``|max(lo - p, 0, p - hi)|``.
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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mavguide.guidance.polytope import Polytope

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_FACE_TOL = 1e-9  # feasibility tolerance of a face-plane projection (relative to 1 + |b|)
_SIDE_TOL = 1e-9  # a waypoint on a face plane counts as inside that face's external halfspace


def distance(poly: Polytope, p_ned: npt.ArrayLike) -> float:
    """Exact Euclidean distance (15) from ``p_ned`` to the closed polytope; 0 inside or on the boundary.

    ``d = min_{A r <= b} |r - p|``. Boxes use the closed form; other polytopes the minimum over the
    feasible face projections, the edges (clamped segment projections) and the vertices.
    """
    p = np.asarray(p_ned, dtype=float).reshape(3)
    if poly.box_lo is not None and poly.box_hi is not None:
        lo, hi = poly.box_lo, poly.box_hi
        dx = max(lo[0] - p[0], 0.0, p[0] - hi[0])
        dy = max(lo[1] - p[1], 0.0, p[1] - hi[1])
        dz = max(lo[2] - p[2], 0.0, p[2] - hi[2])
        return math.sqrt(dx * dx + dy * dy + dz * dz)
    A, b = poly.A, poly.b
    s = A @ p - b
    if s.max() <= 0.0:
        return 0.0
    return _distance_outside(poly, p, s)


def _distance_outside(poly: Polytope, p: FloatArray, s: FloatArray) -> float:
    """The general exact distance for a point outside (``s = A p - b`` has a positive entry)."""
    A, b = poly.A, poly.b
    best = float(np.min(np.sum((poly.vertices - p) ** 2, axis=1)))
    # face planes: only faces the point is outside of can hold the projection
    out = s > 0.0
    if np.any(out):
        q = p - s[out, None] * A[out]  # (k, 3) projections onto the face planes
        feasible = np.all(A @ q.T <= (b + _FACE_TOL * (1.0 + np.abs(b)))[:, None], axis=0)
        if np.any(feasible):
            best = min(best, float(np.min(s[out][feasible] ** 2)))
    e = poly.edges
    if e.shape[0]:
        a = e[:, 0, :]
        d = e[:, 1, :] - a
        t = np.clip(np.sum((p - a) * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
        r = a + t[:, None] * d - p
        best = min(best, float(np.min(np.sum(r * r, axis=1))))
    return math.sqrt(best)


def perceived(obstacles: Sequence[Polytope], p_ned: npt.ArrayLike, beta_m: float) -> list[int]:
    """Indices of the obstacles perceived at ``p_ned``: distance (15) <= beta (14). ``beta <= 0``: none."""
    if not beta_m > 0.0:
        return []
    p = np.asarray(p_ned, dtype=float).reshape(3)
    found: list[int] = []
    for i, poly in enumerate(obstacles):
        if poly.box_lo is not None:
            if distance(poly, p) <= beta_m:
                found.append(i)
            continue
        s = poly.A @ p - poly.b
        smax = float(s.max())
        if smax > beta_m:  # the largest face residual is a lower bound of the distance
            continue
        if smax <= 0.0 or _distance_outside(poly, p, s) <= beta_m:
            found.append(i)
    return found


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
        return cls(np.zeros((0, 3)), np.zeros(0), _empty_int(), _empty_int(), np.zeros(0, dtype=bool))


def select_faces(poly: Polytope, p_ned: FloatArray, w_prev_ned: FloatArray, w_next_ned: FloatArray
                 ) -> tuple[IntArray, bool]:
    """Face selection (16)-(17) for one obstacle: the rows whose external halfspace holds both waypoints.

    Returns (row indices, fallback). When no row qualifies, the single row the vehicle is furthest
    outside of (largest ``A_s p - b_s``) with ``fallback = True``.
    """
    A, b = poly.A, poly.b
    tol = _SIDE_TOL * (1.0 + np.abs(b))
    ok = (A @ w_prev_ned >= b - tol) & (A @ w_next_ned >= b - tol)
    rows = np.flatnonzero(ok)
    if rows.size:
        return rows.astype(np.int64), False
    return np.array([int(np.argmax(A @ p_ned - b))], dtype=np.int64), True


def obstacle_constraints(
    obstacles: Sequence[Polytope],
    p_ned: npt.ArrayLike,
    w_prev_ned: npt.ArrayLike,
    w_next_ned: npt.ArrayLike,
    beta_m: float,
) -> ObstacleRows:
    """The rows (18) for the obstacles perceived at ``p_ned`` (14)-(15), faces chosen by (16)-(17).

    ``w_prev_ned`` is w_{j-1} (for the first waypoint: the position of the first step) and
    ``w_next_ned`` is w_j, the waypoint being flown to. Rows are ordered by obstacle, then by face.
    """
    p = np.asarray(p_ned, dtype=float).reshape(3)
    idx = perceived(obstacles, p, beta_m)
    if not idx:
        return ObstacleRows.empty()
    wp = np.asarray(w_prev_ned, dtype=float).reshape(3)
    wn = np.asarray(w_next_ned, dtype=float).reshape(3)
    normals: list[FloatArray] = []
    offsets: list[FloatArray] = []
    oi: list[IntArray] = []
    ri: list[IntArray] = []
    fb: list[BoolArray] = []
    for i in idx:
        poly = obstacles[i]
        rows, fallback = select_faces(poly, p, wp, wn)
        normals.append(poly.A[rows])
        offsets.append(poly.b[rows])
        oi.append(np.full(rows.size, i, dtype=np.int64))
        ri.append(rows)
        fb.append(np.full(rows.size, fallback, dtype=bool))
    return ObstacleRows(
        np.concatenate(normals), np.concatenate(offsets), np.concatenate(oi), np.concatenate(ri),
        np.concatenate(fb),
    )
