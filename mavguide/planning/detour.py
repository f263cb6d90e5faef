"""Detour waypoints: the shortest way around the obstacles for every leg that needs one.

A leg (the start point to waypoint 1, then waypoint to waypoint) is left alone when it keeps
``clearance_m`` from every obstacle and, for every obstacle within ``perception_m`` of it, some face
has both of its ends in its closed external halfspace ``A_s r >= b_s`` (the face rule (16)-(17) the
guidance uses to form the constraint (18)). Any other leg is replaced by the shortest path around
the obstacles on which every leg satisfies the same two conditions; the obstacles are the polytopes
the guidance flies with (their safety margins already applied), and the clearance is kept beyond them.

Decisions:

* **2-D at the leg's altitude.** Detours are horizontal: an inserted waypoint takes the D of its
  projection onto the leg (clamped to the ends, and into the position box: a start on the ground
  lies below it), so a level leg stays level and a climbing leg keeps its slope. An obstacle blocks
  a leg when its D range overlaps the leg's D range grown by the clearance (strictly); others are
  more than the clearance above or below and do not block it (the face rule is still checked
  against them).
* **Clearance polygons.** An obstacle's footprint is the convex hull of its vertices projected on
  N-E: the exact cross-section of a box or vertical prism, and conservative for a polytope with
  slanted faces. It is grown by the clearance with each footprint edge moved out by ``r`` and each
  corner bevelled: a corner turning by theta gets ceil(theta / 45 deg) - 1 extra edges tangent to
  the circle of radius ``r`` around it, so the polygon holds every point within ``r`` of the
  footprint and every edge of it is at distance ``r``. The candidate vertices are those of the
  polygons grown by ``r + 1e-6`` m; blocking is entering the polygon grown by ``r``, so a leg
  along an edge of a grown polygon is clear. A leg along an edge parallel to a face has both ends
  ``r`` outside that face; one along a bevel at a corner of up to 90 deg has both ends outside both
  faces of the corner, and a leg leaving such a vertex tangentially has its far end outside one of
  them: on boxes and prisms with such corners the face rule holds on the geometric shortest path
  around the obstacle it bends around.
* **Face rule and perception.** An obstacle counts as within ``perception_m`` (beta) of a leg when
  the leg meets its footprint grown by beta as above (bevelled) over its D range grown by beta:
  that holds every point within beta of the obstacle (15), and for a box or prism none further
  than 1.5 beta (moving every face out by beta instead would reach many metres beyond a sharp
  corner); ``beta <= 0``: none, as in the guidance (14). The face test is the guidance's, with a
  flat tolerance of 1e-9 m.
* **Shortest path.** Over the visibility graph whose nodes are the leg's two ends and the candidate
  vertices of the blocking obstacles that lie inside the position box (N-E) and in no other clearance
  polygon, and whose edges are the legs satisfying both conditions, by A* (Euclidean heuristic,
  admissible and consistent, so it returns the Dijkstra shortest path) with lazy edges: a node's
  edges are tested when it is expanded, vectorised over the targets and the obstacles whose bounding
  circle comes near each segment (faces padded to a common count). At most three searches a leg:
  (1) only edges tangent to the polygons at both ends (the reduced visibility graph): a path of
  length L; (2) when no vertex was cut off by the box, the shortest path with the clearance alone
  bends only at vertices on the boundary of the union of the polygons, tangentially, so it is a
  tangent path; the face rule only removes edges, so if no tangent path with the clearance alone is
  shorter than L, L is the shortest of the whole graph; (3) otherwise every edge, with only the
  nodes and obstacles that can meet a path of length L (the ellipse |a - p| + |p - b| <= L). The
  face rule can make a bend that is not tangent the shortest (2 of 60 random layouts of the tests).
* **Over the top** (``over_the_top=True`` only): climb vertically at the leg's start to ``r + 1e-6``
  m above the highest top of the obstacles the crossing would meet, cross level, come down
  vertically at the leg's end; only inside the position box (D is down, so the climb is bounded by
  the box's lowest D), every leg checked as above, and taken only when strictly shorter than the
  2-D detour (or when there is none).
* **Problems, not exceptions**: a leg's end inside an obstacle, or within the clearance of one that
  blocks the leg (no path can keep the clearance), and a leg with no path are reported as sentences
  in :attr:`DetourPlan.problems` and the leg is kept as it was. Every leg returned otherwise has
  been checked; none fails silently.

Complexity: a search expands E nodes (usually tens), each costing O(V + P G) for V nodes, P
(target, nearby obstacle) pairs and G faces an obstacle; at worst O(V^2 n G) for n obstacles. A leg
that needs no detour costs one O(n G) check; the set-up is a hull of each obstacle's vertices
(computed once by :class:`~mavguide.guidance.polytope.Polytope`). Measured with ``mavguide bench
--detour`` (30 boxes and prisms over a 30 m square, a 4-leg mission, 7 to 17 detour waypoints):
a median of 50 ms a mission on 2 shared cores (load average 1.3), most of it numpy's overhead on
small arrays; the command prints the load next to the times.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mavguide.guidance.polytope import Polytope, hull_ne

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: the candidate vertices lie this far (m) outside the polygon grown by the clearance
VERTEX_EPS_M = 1e-6
_SIDE_TOL = 1e-9        # a point on a face plane is in its external halfspace (16)
_T_TOL = 1e-9           # a segment enters a polygon when it overlaps it over more than this fraction
_BEVEL_MAX_RAD = math.pi / 4


@dataclass(frozen=True)
class DetourPlan:
    """The planned waypoints: the original ones with the inserted detour waypoints, in order."""

    #: (m, 3) the planned list: original waypoints plus inserted ones, in order (NED m)
    waypoints_ned: FloatArray
    #: (m,) True for an inserted detour waypoint
    inserted: BoolArray
    #: (m,) for each planned waypoint, the index of the original waypoint it is, or (inserted) of the
    #: original waypoint its leg leads to
    source_index: IntArray
    #: sentences for the user; empty: every leg is clear
    problems: tuple[str, ...]

    @property
    def flyable(self) -> bool:
        """No problems: every leg keeps the clearance and has a qualifying face (16)-(17)."""
        return not self.problems


# -- geometry of one obstacle -----------------------------------------------------------------------
def _shift(x: FloatArray, k: int) -> FloatArray:
    """``x[(i + k) % n]`` along the first axis (np.roll(x, -k, axis=0), without its overhead)."""
    return np.concatenate((x[k:], x[:k]))


def _grown_normals(poly: Polytope) -> tuple[FloatArray, FloatArray]:
    """Outward unit normals (G, 2) of the bevelled clearance polygon, in order, and the footprint's
    support ``max_p n.p`` (G,) along each: the polygon grown by r is ``{x : n.x <= support + r}``."""
    hull = hull_ne(poly.vertices[:, :2])
    edges = _shift(hull, 1) - hull
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)       # outward for counter-clockwise
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    ang = [math.atan2(float(n[1]), float(n[0])) for n in normals]
    out: list[tuple[float, float]] = []
    for i in range(hull.shape[0]):
        a0 = ang[i - 1]                                            # the two edges at hull vertex i
        theta = (ang[i] - a0) % (2.0 * math.pi)                    # the corner's turn, in (0, pi)
        k = max(1, math.ceil(theta / _BEVEL_MAX_RAD - 1e-9))
        for m in range(1, k):                                      # bevels tangent at hull vertex i
            a = a0 + theta * m / k
            out.append((math.cos(a), math.sin(a)))
        out.append((float(normals[i, 0]), float(normals[i, 1])))
    N = np.array(out, dtype=float)
    support = np.max(N @ hull.T, axis=1)
    return N, support


def _polygon_vertices(N: FloatArray, offsets: FloatArray) -> FloatArray:
    """Vertices of ``{x : N x <= offsets}`` (normals in angular order): consecutive lines met."""
    N1 = _shift(N, 1)
    o1 = _shift(offsets, 1)
    det = N[:, 0] * N1[:, 1] - N[:, 1] * N1[:, 0]
    x = (offsets * N1[:, 1] - o1 * N[:, 1]) / det
    y = (N[:, 0] * o1 - N1[:, 0] * offsets) / det
    return np.stack([x, y], axis=1)


def clearance_polygon(poly: Polytope, radius_m: float) -> FloatArray:
    """(n, 2) N-E vertices (counter-clockwise) of the obstacle's footprint grown by ``radius_m``,
    bevelled (module docstring): the detour's candidate vertices are those of ``radius_m + 1e-6``."""
    N, support = _grown_normals(poly)
    return _polygon_vertices(N, support + float(radius_m))


# -- all obstacles, padded to the same number of faces ----------------------------------------------
def _pad(rows: list[FloatArray], offsets: list[FloatArray], dim: int) -> tuple[FloatArray, FloatArray]:
    """(n, G, dim) normals and (n, G) offsets; padding rows 0.x <= 1 constrain nothing (and a padded
    face of a polytope, 0.x - 1 = -1, never has a point outside it)."""
    g = max((r.shape[0] for r in rows), default=1)
    N = np.zeros((len(rows), g, dim))
    o = np.ones((len(rows), g))
    for k, (r, b) in enumerate(zip(rows, offsets, strict=True)):
        N[k, : r.shape[0]] = r
        o[k, : r.shape[0]] = b
    return N, o


class _Stack:
    """Every obstacle's clearance polygon (2-D, at r = clearance), perception region and faces (3-D),
    padded to common face counts, with bounding boxes to skip the far ones."""

    def __init__(self, obstacles: Sequence[Polytope], clearance_m: float, perception_m: float,
                 corner_cut_m: float = 0.0) -> None:
        self.n = len(obstacles)
        self.perception_m = perception_m
        self.d_top = np.array([float(o.vertices[:, 2].min()) for o in obstacles])
        self.d_bot = np.array([float(o.vertices[:, 2].max()) for o in obstacles])
        normals, supports = [], []
        for o in obstacles:
            N, sup = _grown_normals(o)
            normals.append(N)
            supports.append(sup)
        self.vertices2 = [_polygon_vertices(N, sup + clearance_m + corner_cut_m + VERTEX_EPS_M)
                          for N, sup in zip(normals, supports, strict=True)]
        self.N2, self.o2 = _pad(normals, [sup + clearance_m for sup in supports], 2)
        up_down = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
        self.Np, self.op = _pad(
            [np.vstack([np.column_stack([N, np.zeros(N.shape[0])]), up_down]) for N in normals],
            [np.concatenate([sup, [bot, -top]]) + perception_m
             for sup, top, bot in zip(supports, self.d_top, self.d_bot, strict=True)], 3)
        self.A3, self.b3 = _pad([o.A for o in obstacles], [o.b for o in obstacles], 3)
        # bounding circles (N-E) of the clearance polygons and of the perception regions
        self.center = np.array([v.mean(axis=0) for v in self.vertices2]).reshape(-1, 2)
        self.rad2 = np.array([np.linalg.norm(v - c, axis=1).max() for v, c in
                              zip(self.vertices2, self.center, strict=True)]) + 1e-6
        self.radp = np.array([np.linalg.norm(o.vertices[:, :2] - c, axis=1).max() for o, c in
                              zip(obstacles, self.center, strict=True)]) + 1.1 * perception_m + 1e-6
        # every candidate vertex: its obstacle, its neighbours on its polygon, the polygons it is in
        self.V = np.vstack(self.vertices2) if obstacles else np.zeros((0, 2))
        self.owner = np.concatenate([np.full(v.shape[0], j, dtype=np.int64)
                                     for j, v in enumerate(self.vertices2)]) if obstacles \
            else np.zeros(0, dtype=np.int64)
        self.nbr = (np.vstack([np.stack([_shift(v, -1), _shift(v, 1)], axis=1)
                               for v in self.vertices2]) if obstacles else np.zeros((0, 2, 2)))
        depth = np.min(self.o2[None, :, :] - np.einsum("bgi,vi->vbg", self.N2, self.V), axis=2)
        self.in_other = depth > _T_TOL                               # (vertices, obstacles)
        self.in_other[np.arange(self.V.shape[0]), self.owner] = False


def _overlap(num: FloatArray, den: FloatArray, closed: bool) -> BoolArray:
    """Cyrus-Beck for P segments u + t d, t in [0, 1], each against a polytope {n.x <= o}.

    num = o - n.u and den = n.d, (P, G). Returns (P,): the segment overlaps the open polytope over
    more than ``_T_TOL`` of its length, or (closed) touches the closed one.
    """
    neg, pos = den < -1e-15, den > 1e-15
    ratio = num / np.where(neg | pos, den, 1.0)
    lo = np.where(neg, ratio, -np.inf).max(axis=1)
    out_tol = -1e-12 if closed else 1e-12                 # parallel and outside that face: no overlap
    hi = np.where(pos, ratio, np.where(~neg & (num <= out_tol), -np.inf, np.inf)).min(axis=1)
    gap = np.minimum(hi, 1.0) - np.maximum(lo, 0.0)
    return np.asarray(gap >= -1e-12 if closed else gap > _T_TOL, dtype=bool)


class _Checker:
    """The two conditions for legs u -> v against the obstacles ``cols`` (default: all): no entry into
    the clearance polygon of one that blocks (``blocking``), a qualifying face (16)-(17) of every
    perceived one."""

    def __init__(self, st: _Stack, blocking: BoolArray, face_rule: bool = True,
                 cols: IntArray | None = None) -> None:
        c = np.arange(st.n) if cols is None else cols
        self.n = int(c.size)
        self.blocking = blocking[c]
        self.beta = st.perception_m if face_rule else 0.0
        self.center, self.rad2, self.radp = st.center[c], st.rad2[c] ** 2, st.radp[c] ** 2
        self.N2, self.o2, self.Np, self.op = st.N2[c], st.o2[c], st.Np[c], st.op[c]
        self.A3, self.b3, self.d_top, self.d_bot = st.A3[c], st.b3[c], st.d_top[c], st.d_bot[c]
        self.c2 = np.einsum("ni,ni->n", self.center, self.center)

    def bad(self, u: FloatArray, V: FloatArray) -> BoolArray:
        """(k, len(cols)): leg u -> V[i] fails obstacle cols[j]."""
        k = V.shape[0]
        out = np.zeros((k, self.n), dtype=bool)
        if k == 0 or self.n == 0:
            return out
        d = V[:, :2] - u[:2]                      # cull by the bounding circles: squared distance
        dd = np.einsum("ki,ki->k", d, d)[:, None]  # from each circle's centre to each segment
        W = self.center - u[:2]
        proj = d @ W.T                                                    # (k, n)
        t = np.clip(proj / np.maximum(dd, 1e-300), 0.0, 1.0)
        dist2 = (self.c2 - 2.0 * self.center @ u[:2] + float(u[:2] @ u[:2]))[None, :] \
            - 2.0 * t * proj + t * t * dd
        ti, oj = np.nonzero(self.blocking[None, :] & (dist2 < self.rad2[None, :]))
        if ti.size:
            num = (self.o2 - self.N2 @ u[:2])[oj]
            den = np.einsum("pgi,pi->pg", self.N2[oj], d[ti])
            out[ti, oj] = _overlap(num, den, closed=False)
        if self.beta > 0.0:
            d_lo = np.minimum(V[:, 2], u[2])[:, None]
            d_hi = np.maximum(V[:, 2], u[2])[:, None]
            ti, oj = np.nonzero((dist2 <= self.radp[None, :]) & (d_lo <= self.d_bot[None, :] + self.beta)
                                & (d_hi >= self.d_top[None, :] - self.beta))
            if ti.size:
                num = (self.op - self.Np @ u)[oj]
                den = np.einsum("pgi,pi->pg", self.Np[oj], V[ti] - u)
                seen = _overlap(num, den, closed=True)
                ti, oj = ti[seen], oj[seen]
                su = (self.A3 @ u - self.b3)[oj] >= -_SIDE_TOL
                sv = np.einsum("pgi,pi->pg", self.A3[oj], V[ti]) - self.b3[oj] >= -_SIDE_TOL
                out[ti, oj] |= ~np.any(su & sv, axis=1)
        return out


# -- one leg ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Leg:
    a: FloatArray
    b: FloatArray
    blocking: BoolArray   # (n_obstacles,) the obstacles whose D range meets the leg's (+- clearance)


def _spanning(st: _Stack, d_lo: float, d_hi: float, clearance_m: float) -> BoolArray:
    return np.asarray((st.d_top < d_hi + clearance_m) & (st.d_bot > d_lo - clearance_m), dtype=bool)


def _leg_d(a: FloatArray, b: FloatArray, ne: FloatArray) -> FloatArray:
    """D of points (k, 2) on the leg's altitude: that of their projection onto the leg (clamped)."""
    h = b[:2] - a[:2]
    hh = float(h @ h)
    t = np.clip((ne - a[:2]) @ h / hh, 0.0, 1.0) if hh > 1e-18 else np.full(ne.shape[0], 0.5)
    return np.asarray(a[2] + t * (b[2] - a[2]), dtype=float)


def _path_bad(st: _Stack, pts: FloatArray, blocking: BoolArray | None, clearance_m: float) -> list[int]:
    """Obstacles that some leg of the polyline ``pts`` fails (blocking None: per leg, by its D range)."""
    bad: set[int] = set()
    for i in range(pts.shape[0] - 1):
        u, v = pts[i], pts[i + 1]
        blk = blocking if blocking is not None else _spanning(
            st, min(u[2], v[2]), max(u[2], v[2]), clearance_m)
        row = _Checker(st, blk).bad(u, v[None, :])[0]
        bad.update(np.flatnonzero(row).tolist())
    return sorted(bad)


def _search(st: _Stack, leg: _Leg, nodes: FloatArray, nbr: FloatArray | None, bound: float = math.inf,
            cols: IntArray | None = None, face_rule: bool = True) -> list[int] | None:
    """A* over the nodes (0 = start, 1 = goal) with lazily tested edges: node indices, or None.

    ``nbr`` (n, 2, 2): each node's two neighbours on its polygon (an end: itself); given, only edges
    tangent to the polygons at both ends are tried (the reduced visibility graph, exact for the
    geometric shortest path). Nodes with g + |u - v| + h(v) above ``bound`` are not tried; ``cols``:
    the obstacles that can meet such a path (default: all); ``face_rule`` False: clearance only.
    """
    chk = _Checker(st, leg.blocking, face_rule=face_rule, cols=cols)
    n = nodes.shape[0]
    h = np.linalg.norm(nodes - nodes[1], axis=1)
    g = np.full(n, np.inf)
    g[0] = 0.0
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=bool)
    heap: list[tuple[float, int]] = [(float(h[0]), 0)]
    limit = bound * (1.0 + 1e-12) + 1e-9
    while heap:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == 1:
            path = [1]
            while path[-1] != 0:
                path.append(int(parent[path[-1]]))
            return path[::-1]
        targets = np.flatnonzero(~closed)
        cand = g[u] + np.linalg.norm(nodes[targets] - nodes[u], axis=1)
        useful = (cand < g[targets] - 1e-12) & (cand + h[targets] < min(g[1] - 1e-12, limit))
        if nbr is not None:
            useful &= _tangent(nodes[u, :2], nodes[targets, :2], nbr[u], nbr[targets])
        targets, cand = targets[useful], cand[useful]
        if targets.size == 0:
            continue
        ok = ~chk.bad(nodes[u], nodes[targets]).any(axis=1)
        for v, c in zip(targets[ok].tolist(), cand[ok].tolist(), strict=True):
            g[v] = c
            parent[v] = u
            heapq.heappush(heap, (c + float(h[v]), v))
    return None


def _tangent(u: FloatArray, V: FloatArray, nbr_u: FloatArray, nbr_v: FloatArray) -> BoolArray:
    """Whether the line u -> V[i] leaves both of u's polygon neighbours on one side, and both of V[i]'s."""
    d = V - u

    def side(p: FloatArray, q: FloatArray) -> FloatArray:     # cross(d, q - p), broadcast
        return np.asarray(d[:, 0] * (q[..., 1] - p[..., 1]) - d[:, 1] * (q[..., 0] - p[..., 0]))

    at_v = side(V, nbr_v[:, 0]) * side(V, nbr_v[:, 1]) >= -1e-12
    at_u = side(u, nbr_u[0]) * side(u, nbr_u[1]) >= -1e-12
    return np.asarray(at_v & at_u, dtype=bool)


def _length(pts: FloatArray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def _over_the_top(st: _Stack, leg: _Leg, blockers: list[int], box_lo: FloatArray,
                  clearance_m: float) -> FloatArray | None:
    """a, (a, D_x), (b, D_x), b with D_x above the tops of everything the level crossing meets."""
    a, b = leg.a, leg.b
    tops = set(blockers)
    for _ in range(st.n + 1):
        d_x = min(float(st.d_top[j]) for j in tops) - clearance_m - VERTEX_EPS_M
        if d_x < box_lo[2] - 1e-9:
            return None
        cross = np.array([[a[0], a[1], d_x], [b[0], b[1], d_x]])
        chk = _Checker(st, _spanning(st, d_x, d_x, clearance_m), face_rule=False)
        hit = set(np.flatnonzero(chk.bad(cross[0], cross[1:])[0]).tolist())
        if hit <= tops:
            break
        tops |= hit
    else:
        return None
    pts = [a]
    if abs(a[2] - d_x) > 1e-9:
        pts.append(cross[0])
    if abs(b[2] - d_x) > 1e-9:
        pts.append(cross[1])
    pts.append(b)
    path = np.array(pts)
    return None if _path_bad(st, path, None, clearance_m) else path


# -- the planner ------------------------------------------------------------------------------------
def plan_detours(
    start_ned: npt.ArrayLike,
    waypoints_ned: npt.ArrayLike,
    obstacles: Sequence[Polytope],
    *,
    box_lo_ned: npt.ArrayLike,
    box_hi_ned: npt.ArrayLike,
    clearance_m: float,
    perception_m: float,
    names: Sequence[str] | None = None,
    over_the_top: bool = False,
    corner_cut_m: float = 0.0,
) -> DetourPlan:
    """Insert detour waypoints where a leg needs them (module docstring); legs start at ``start_ned``.

    ``corner_cut_m``: the inserted waypoints lie this much further out than the clearance. The
    guidance switches to the next waypoint as soon as it is within lambda of one (24), so it cuts
    each corner of a detour by up to lambda, towards the obstacle it bends around: with the corner
    points lambda further out the cut corner still keeps the clearance (the pipeline passes the
    largest lambda). The legs are still checked against the clearance alone; the path is the
    shortest through these corner points.

    ``obstacles`` are the polytopes the guidance flies with (margins applied); ``names`` name them in
    problems (default: their ``name``, else "obstacle k"). The position box bounds the inserted
    waypoints. Never raises for geometry: what cannot be planned is in :attr:`DetourPlan.problems`.
    """
    start = np.asarray(start_ned, dtype=float).reshape(3)
    wps = np.asarray(waypoints_ned, dtype=float).reshape(-1, 3)
    box_lo = np.asarray(box_lo_ned, dtype=float).reshape(3)
    box_hi = np.asarray(box_hi_ned, dtype=float).reshape(3)
    obstacles = list(obstacles)
    if names is not None and len(names) != len(obstacles):
        raise ValueError(f"names has {len(names)} entries for {len(obstacles)} obstacles")
    labels = [names[j] if names is not None else (o.name or f"obstacle {j + 1}")
              for j, o in enumerate(obstacles)]
    clearance_m = max(float(clearance_m), 0.0)
    st = _Stack(obstacles, clearance_m, float(perception_m), max(float(corner_cut_m), 0.0))
    pts = np.vstack([start[None, :], wps])
    point_names = ["the start point"] + [f"waypoint {k + 1}" for k in range(wps.shape[0])]
    problems: dict[str, None] = {}
    out_pts: list[FloatArray] = []
    out_src: list[int] = []
    out_ins: list[bool] = []

    def fmt(p: FloatArray) -> str:
        return f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"

    # (points, obstacles): strictly inside the polytope; strictly inside its clearance polygon
    inside = np.all(np.einsum("ngi,pi->png", st.A3, pts) - st.b3[None] < 0.0, axis=2)
    near = np.min(st.o2[None] - np.einsum("ngi,pi->png", st.N2, pts[:, :2]), axis=2) > _T_TOL
    for k in range(wps.shape[0]):
        a, b = pts[k], pts[k + 1]
        blocking = _spanning(st, min(a[2], b[2]), max(a[2], b[2]), clearance_m)
        leg = _Leg(a, b, blocking)
        ends_ok = True
        for i, p in ((k, a), (k + 1, b)):
            pname = point_names[i]
            for j in np.flatnonzero(inside[i] | (blocking & near[i])).tolist():
                if inside[i, j]:
                    problems[f"{pname} {fmt(p)} is inside obstacle '{labels[j]}'"] = None
                    ends_ok = False
                else:
                    problems[f"{pname} {fmt(p)} is within the detour clearance of {clearance_m:g} m of "
                             f"obstacle '{labels[j]}', so no detour can keep it: move the waypoint "
                             "or lower detour_clearance_m"] = None
                    ends_ok = False
        path: FloatArray | None = np.array([a, b])
        if ends_ok:
            path = _plan_leg(st, leg, box_lo, box_hi, clearance_m, over_the_top)
            if path is None:
                blockers = _path_bad(st, np.array([a, b]), blocking, clearance_m)
                around = ", ".join(f"'{labels[j]}'" for j in blockers)
                problems[f"no path from {point_names[k]} to {point_names[k + 1]} around {around} "
                         f"inside the position box keeping {clearance_m:g} m clearance and a face of "
                         "every perceived obstacle (16)-(17)"] = None
        legs = path if path is not None else np.array([a, b])
        for q in legs[1:-1]:
            out_pts.append(q)
            out_src.append(k)
            out_ins.append(True)
        out_pts.append(b)
        out_src.append(k)
        out_ins.append(False)
    return DetourPlan(
        waypoints_ned=np.array(out_pts, dtype=float).reshape(-1, 3),
        inserted=np.array(out_ins, dtype=bool),
        source_index=np.array(out_src, dtype=np.int64),
        problems=tuple(problems),
    )


def _candidates(st: _Stack, leg: _Leg, box_lo: FloatArray,
                box_hi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The nodes: the leg's ends, then the candidate vertices of the blocking obstacles inside the box
    (N-E) and in no other clearance polygon, at the leg's altitude; and their neighbours (n, 2, 2)
    on their polygons (an end: itself)."""
    ends = np.array([leg.a, leg.b])
    end_nbr = np.repeat(ends[:, None, :2], 2, axis=1)
    keep = (leg.blocking[st.owner] & np.all((st.V >= box_lo[:2] - 1e-9) & (st.V <= box_hi[:2] + 1e-9), axis=1)
            & ~st.in_other[:, leg.blocking].any(axis=1))
    V = st.V[keep]
    d = _leg_d(leg.a, leg.b, V)
    d_lo = max(float(box_lo[2]), min(float(leg.a[2]), float(leg.b[2])))
    d_hi = min(float(box_hi[2]), max(float(leg.a[2]), float(leg.b[2])))
    if d_lo <= d_hi:        # inside the box too (a start on the ground lies below it)
        d = np.clip(d, d_lo, d_hi)
    nodes = np.vstack([ends, np.column_stack([V, d])])
    return nodes, np.vstack([end_nbr, st.nbr[keep]])


def _proven_shortest(st: _Stack, leg: _Leg, nodes: FloatArray, nbr: FloatArray, box_lo: FloatArray,
                     box_hi: FloatArray, length: float) -> bool:
    """Whether a path of ``length`` found on the tangent edges is the shortest of the whole graph.

    When no vertex of a blocking obstacle was dropped for lying outside the box, the geometric
    shortest path (clearance only) bends only at vertices on the boundary of the union of the
    clearance polygons, tangentially, so it is a path of the tangent edges; the face rule only
    removes edges. So if no tangent path with clearance only is shorter, none of the whole graph is.
    """
    V = st.V[leg.blocking[st.owner]]
    if not np.all((V >= box_lo[:2] - 1e-9) & (V <= box_hi[:2] + 1e-9)):
        return False
    if not st.perception_m > 0.0:
        return True                                    # the search was with clearance only
    return _search(st, leg, nodes, nbr, length - 1e-6, face_rule=False) is None


def _plan_leg(st: _Stack, leg: _Leg, box_lo: FloatArray, box_hi: FloatArray, clearance_m: float,
              over_the_top: bool) -> FloatArray | None:
    """The leg's polyline (a, ..., b): the leg itself when clear, else the shortest detour, or None."""
    direct = np.array([leg.a, leg.b])
    if not _path_bad(st, direct, leg.blocking, clearance_m):
        return direct
    nodes, nbr = _candidates(st, leg, box_lo, box_hi)
    idx = _search(st, leg, nodes, nbr)                 # tangent edges only: fast, an upper bound
    if idx is None:
        idx = _search(st, leg, nodes, None)            # every edge
    elif not _proven_shortest(st, leg, nodes, nbr, box_lo, box_hi, _length(nodes[idx])):
        bound = _length(nodes[idx])                    # every edge within that bound: exact
        limit = bound * (1.0 + 1e-12) + 1e-9
        foci = np.linalg.norm(nodes - leg.a, axis=1) + np.linalg.norm(nodes - leg.b, axis=1)
        mine = np.flatnonzero(foci <= limit)           # nodes 0 and 1 first: inside the ellipse
        reach = (np.linalg.norm(st.center - leg.a[:2], axis=1) + np.linalg.norm(st.center - leg.b[:2], axis=1)
                 - 2.0 * np.maximum(st.rad2, st.radp))
        cols = np.flatnonzero(reach <= limit)          # obstacles that can meet a path within the bound
        full = _search(st, leg, nodes[mine], None, bound, cols)
        if full is not None:
            idx = mine[full].tolist()
    best = None if idx is None else nodes[idx]
    if best is not None and _path_bad(st, best, leg.blocking, clearance_m):
        best = None     # cannot happen (the search tested every edge); never return a failing leg
    if over_the_top:
        row = _Checker(st, leg.blocking, face_rule=False).bad(leg.a, leg.b[None, :])[0]
        blockers = np.flatnonzero(row).tolist()
        if blockers:
            top = _over_the_top(st, leg, blockers, box_lo, clearance_m)
            if top is not None and (best is None or _length(top) < _length(best) - 1e-9):
                best = top
    return best
