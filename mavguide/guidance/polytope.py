"""Polytopic obstacles (4): the obstacle's interior is {p : A p <= b}, in local NED metres."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import combinations
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_TOL = 1e-9


class PolytopeError(ValueError):
    """A polytope that is empty, unbounded, flat or not finite."""


class DistanceData(NamedTuple):
    """Per-polytope arrays for the exact distance (15), precomputed once.

    center: the vertex centroid c; edge starts are stored relative to it (precision far from 0).
    edge_start: (n_e, 3) e0 - c; edge_dir: (n_e, 3) d = e1 - e0; d_dot_d: (n_e,) |d|^2.
    gram: (m, m) A A^T (the residuals of a point projected onto face i are s - s_i gram[:, i]).
    face_tol: (m,) feasibility tolerance of those residuals (1e-9 of the size, not of |b|, so that it
        does not grow with the distance from the origin).
    """

    center: FloatArray
    edge_start: FloatArray
    edge_dir: FloatArray
    d_dot_d: FloatArray
    gram: FloatArray
    face_tol: FloatArray


class PrismData(NamedTuple):
    """A vertical prism's closed-form distance data (a convex polygon in (N, E) times a D interval;
    the distance to a product of sets is the root of the sum of the squared distances to each), as
    plain floats: the polygon's edges relative to its vertex centroid.

    center_ne: (N, E) of the centroid; edges: per edge (n0, e0, dn, de, 1 / |d|^2), n0, e0 relative to
    the centroid; side_rows: the rows of ``A`` with a horizontal normal (the polygon's sides,
    redundant ones included); d_min, d_max: the D interval.
    """

    center_ne: tuple[float, float]
    edges: tuple[tuple[float, float, float, float, float], ...]
    side_rows: tuple[int, ...]
    d_min: float
    d_max: float


class Polytope:
    """A bounded, non-empty convex polytope ``{p : A p <= b}`` (the paper's (4), Theta p <= theta).

    Rows are normalised to unit normals at construction (so ``b`` is a signed distance and a
    safety margin is ``b + margin``); redundant rows are kept, as the paper's face selection (16)-(17)
    works per row. Construction validates: finite, bounded and with a non-empty interior.
    """

    __slots__ = ("A", "b", "vertices", "name", "edges", "box_lo", "box_hi", "distance_data", "prism_data")

    A: FloatArray
    b: FloatArray
    vertices: FloatArray
    name: str
    #: (n_edges, 2, 3) end points of every edge (segment shared by two non-parallel faces), for the
    #: exact distance (15) in :mod:`mavguide.guidance.obstacles`; computed once at construction.
    edges: FloatArray
    #: corners of the box when every row is axis-aligned (the closed-form distance applies), else None.
    box_lo: FloatArray | None
    box_hi: FloatArray | None
    distance_data: DistanceData
    #: the closed-form distance data when the polytope is a vertical prism (every normal horizontal or
    #: +-e_z), else None.
    prism_data: PrismData | None

    def __init__(self, A: npt.ArrayLike, b: npt.ArrayLike, name: str = "") -> None:
        A_ = np.array(A, dtype=float)
        b_ = np.array(b, dtype=float).reshape(-1)
        if A_.ndim != 2 or A_.shape[1] != 3:
            raise PolytopeError(f"A must be an (m, 3) array, got shape {A_.shape}")
        if A_.shape[0] != b_.shape[0]:
            raise PolytopeError(f"A has {A_.shape[0]} rows but b has {b_.shape[0]} entries")
        if not (np.all(np.isfinite(A_)) and np.all(np.isfinite(b_))):
            raise PolytopeError("A and b must be finite")
        norms = np.linalg.norm(A_, axis=1)
        if np.any(norms < 1e-12):
            raise PolytopeError("a row of A is zero")
        self.A = A_ / norms[:, None]
        self.b = b_ / norms
        self.A.setflags(write=False)
        self.b.setflags(write=False)
        self.name = name
        if np.linalg.matrix_rank(self.A) < 3 or _has_recession_direction(self.A):
            raise PolytopeError("the polytope is unbounded (its faces do not close it in every direction)")
        verts = _vertices(self.A, self.b)
        if verts.shape[0] < 4 or np.linalg.matrix_rank(verts[1:] - verts[0], tol=1e-9) < 3:
            raise PolytopeError("the polytope is empty or flat (no interior)")
        verts.setflags(write=False)
        self.vertices = verts
        edges = _edges(self.A, self.b, verts)
        edges.setflags(write=False)
        self.edges = edges
        self.box_lo, self.box_hi = _box_bounds(self.A, self.b)
        self.distance_data = _distance_data(self.A, self.b, verts, edges)
        self.prism_data = _prism_data(self.A, self.b, verts)

    # -- constructors ---------------------------------------------------------------------------------
    @classmethod
    def box(cls, lo_ned: npt.ArrayLike, hi_ned: npt.ArrayLike, name: str = "") -> Polytope:
        """Axis-aligned box lo <= p <= hi (NED)."""
        lo = np.asarray(lo_ned, dtype=float).reshape(3)
        hi = np.asarray(hi_ned, dtype=float).reshape(3)
        if np.any(hi <= lo):
            raise PolytopeError(f"box corners must satisfy lo < hi on every axis, got lo={lo}, hi={hi}")
        eye = np.eye(3)
        return cls(np.vstack([eye, -eye]), np.concatenate([hi, -lo]), name=name)

    @classmethod
    def prism(
        cls, polygon_ne: npt.ArrayLike | Sequence[Sequence[float]], d_min: float, d_max: float, name: str = ""
    ) -> Polytope:
        """Vertical prism over a convex polygon (N, E vertices, either winding) between D = d_min and d_max.

        ``d_min < d_max`` in NED (d_min is the top, since D points down). Non-convex, degenerate or
        self-intersecting polygons are refused.
        """
        poly = np.asarray(polygon_ne, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise PolytopeError("a prism needs a polygon of at least 3 (north, east) vertices")
        if not np.all(np.isfinite(poly)):
            raise PolytopeError("polygon vertices must be finite")
        if np.allclose(poly[0], poly[-1]) and poly.shape[0] > 3:
            poly = poly[:-1]  # closed polygon given with the first vertex repeated
        if not d_min < d_max:
            raise PolytopeError(f"prism down-range must satisfy d_min < d_max, got {d_min}, {d_max}")
        n = poly.shape[0]
        edges = np.roll(poly, -1, axis=0) - poly
        nxt = np.roll(edges, -1, axis=0)
        cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
        if np.any(np.abs(cross) < 1e-12) and np.sum(np.abs(cross) >= 1e-12) < 3:
            raise PolytopeError("the polygon is degenerate (collinear vertices)")
        nz = cross[np.abs(cross) >= 1e-12]
        if not (np.all(nz > 0) or np.all(nz < 0)):
            raise PolytopeError("the polygon is not convex")
        sign = 1.0 if nz[0] > 0 else -1.0  # +1: counter-clockwise in (N, E) coordinates
        # total turning must be one turn, else the polygon winds twice (self-intersecting star)
        ang = np.arctan2(cross, np.sum(edges * nxt, axis=1))
        if abs(abs(np.sum(ang)) - 2 * np.pi) > 1e-6:
            raise PolytopeError("the polygon is self-intersecting")
        rows: list[list[float]] = []
        rhs: list[float] = []
        for i in range(n):
            en, ee = edges[i]
            # outward normal of edge i: for CCW (sign +1) it is (ee, -en)
            nn, ne = sign * ee, -sign * en
            rows.append([nn, ne, 0.0])
            rhs.append(nn * poly[i, 0] + ne * poly[i, 1])
        rows += [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
        rhs += [d_max, -d_min]
        return cls(np.array(rows), np.array(rhs), name=name)

    # -- queries -------------------------------------------------------------------------------------
    def contains(self, p_ned: npt.ArrayLike, strict: bool = True) -> bool:
        """Whether p is inside (strictly: A p < b on every row)."""
        s = self.A @ np.asarray(p_ned, dtype=float) - self.b
        return bool(np.all(s < 0) if strict else np.all(s <= 0))

    def penetration(self, p_ned: npt.ArrayLike) -> float:
        """Depth of p inside the polytope (min over rows of b - A p); <= 0 when outside."""
        return float(np.min(self.b - self.A @ np.asarray(p_ned, dtype=float)))

    def expanded(self, margin_m: float) -> Polytope:
        """The polytope grown by a safety margin (each face moved out by ``margin_m``)."""
        return Polytope(self.A, self.b + float(margin_m), name=self.name)

    def __repr__(self) -> str:
        return f"Polytope(name={self.name!r}, faces={self.A.shape[0]})"


def _has_recession_direction(A: FloatArray) -> bool:
    """True when some d != 0 has A d <= 0 (then the polyhedron, if non-empty, is unbounded).

    With rank(A) = 3 the recession cone {d : A d <= 0} is pointed, so if it is not {0} it has an
    extreme ray on the intersection of two independent face planes: d = +-(a_i x a_j).
    """
    m = A.shape[0]
    for i, j in combinations(range(m), 2):
        d = np.cross(A[i], A[j])
        nd = np.linalg.norm(d)
        if nd < 1e-9:
            continue
        d /= nd
        for s in (d, -d):
            if np.all(A @ s <= 1e-9):
                return True
    return False


def _on_face(A: FloatArray, b: FloatArray, verts: FloatArray) -> npt.NDArray[np.bool_]:
    """(m, n_vertices) incidence: vertex v lies on the plane of face i (same tolerance as ``_vertices``)."""
    return np.abs(A @ verts.T - b[:, None]) <= 1e-7 * (1.0 + np.abs(b))[:, None]


def _edges(A: FloatArray, b: FloatArray, verts: FloatArray) -> FloatArray:
    """Edges as (n, 2, 3) end points: for each pair of non-parallel faces sharing >= 2 vertices, the two
    shared vertices furthest apart (more than two are collinear when several planes meet). Deduplicated,
    so redundant or repeated rows do not duplicate edges."""
    inc = _on_face(A, b, verts)
    seen: set[tuple[int, int]] = set()
    out: list[FloatArray] = []
    for i, j in combinations(range(A.shape[0]), 2):
        if np.linalg.norm(np.cross(A[i], A[j])) < 1e-9:
            continue  # parallel or repeated planes meet in no edge
        idx = np.flatnonzero(inc[i] & inc[j])
        if idx.size < 2:
            continue
        pts = verts[idx]
        dd = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        a, c = np.unravel_index(int(np.argmax(dd)), dd.shape)
        key = (int(min(idx[a], idx[c])), int(max(idx[a], idx[c])))
        if key in seen:
            continue
        seen.add(key)
        out.append(np.array([verts[key[0]], verts[key[1]]]))
    return np.array(out, dtype=float).reshape(-1, 2, 3)


def _distance_data(A: FloatArray, b: FloatArray, verts: FloatArray, edges: FloatArray) -> DistanceData:
    c = verts.mean(axis=0)
    d = edges[:, 1, :] - edges[:, 0, :]
    out = DistanceData(
        center=c,
        edge_start=edges[:, 0, :] - c,
        edge_dir=d,
        d_dot_d=np.sum(d * d, axis=1),
        gram=A @ A.T,
        # scale-aware, origin-free: 1e-9 of the size, plus the rounding of A p - b far from the origin
        face_tol=1e-9 * (1.0 + float(np.max(np.linalg.norm(verts - c, axis=1)))) + 1e-15 * np.abs(b),
    )
    for arr in out:
        arr.setflags(write=False)
    return out


def _prism_data(A: FloatArray, b: FloatArray, verts: FloatArray) -> PrismData | None:
    """:class:`PrismData` when every (unit) row is horizontal (|A_z| <= 1e-12) or +-e_z, else None. The
    polygon is the convex hull of the vertices' (N, E) (each appears at the top and the bottom)."""
    vertical = np.abs(np.abs(A[:, 2]) - 1.0) <= 1e-12
    side = np.abs(A[:, 2]) <= 1e-12
    if not np.all(vertical | side) or not side.any():
        return None
    up, down = vertical & (A[:, 2] > 0), vertical & (A[:, 2] < 0)     # D <= b, -D <= b
    d_max, d_min = float(np.min(b[up])), float(-np.min(b[down]))
    hull = [(float(n), float(e)) for n, e in hull_ne(verts[:, :2])]
    cn = sum(p[0] for p in hull) / len(hull)
    ce = sum(p[1] for p in hull) / len(hull)
    edges = []
    for (n0, e0), (n1, e1) in zip(hull, hull[1:] + hull[:1], strict=True):
        dn, de = n1 - n0, e1 - e0
        edges.append((n0 - cn, e0 - ce, dn, de, 1.0 / (dn * dn + de * de)))
    return PrismData((cn, ce), tuple(edges), tuple(np.flatnonzero(side).tolist()), d_min, d_max)


def hull_ne(points: npt.ArrayLike) -> FloatArray:
    """Convex hull of (N, E) points, counter-clockwise in N-E, without repeated (to 12 decimals) or
    collinear points, by the monotone chain: (n, 2). Shared by the prism distance and the detour
    planner's footprints."""
    pts = np.array(sorted({(round(float(p[0]), 12), round(float(p[1]), 12)) for p in np.asarray(points)}))

    def cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[FloatArray] = []
    upper: list[FloatArray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-12:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-12:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _box_bounds(A: FloatArray, b: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
    """(lo, hi) when every (unit) row is +-e_x, +-e_y or +-e_z, else (None, None)."""
    axis = np.argmax(np.abs(A), axis=1)
    sign = A[np.arange(A.shape[0]), axis]
    if not np.all(np.abs(np.abs(sign) - 1.0) <= 1e-12):
        return None, None
    lo = np.full(3, -np.inf)
    hi = np.full(3, np.inf)
    for r in range(A.shape[0]):
        k = int(axis[r])
        if sign[r] > 0:
            hi[k] = min(hi[k], b[r])
        else:
            lo[k] = max(lo[k], -b[r])
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


def _vertices(A: FloatArray, b: FloatArray) -> FloatArray:
    """Vertices by intersecting triples of face planes and keeping the feasible points (deduplicated)."""
    pts: list[npt.NDArray[np.floating]] = []
    m = A.shape[0]
    for i, j, k in combinations(range(m), 3):
        M = A[[i, j, k]]
        if abs(np.linalg.det(M)) < 1e-10:
            continue
        p = np.linalg.solve(M, b[[i, j, k]])
        if np.all(A @ p <= b + 1e-7 * (1.0 + np.abs(b))):
            if not any(np.allclose(p, q, atol=1e-7) for q in pts):
                pts.append(p)
    return np.array(pts, dtype=float).reshape(-1, 3)
