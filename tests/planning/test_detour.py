"""mavguide.planning.detour: shortest detours (against an independent brute force), the face rule
(16)-(17) on every produced leg, problems instead of crashes, altitude and over-the-top choices."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from mavguide.cli import main as cli_main
from mavguide.files import bundled_path
from mavguide.guidance.obstacles import distance
from mavguide.guidance.polytope import Polytope
from mavguide.planning.detour import VERTEX_EPS_M, DetourPlan, clearance_polygon, plan_detours

BIG_LO, BIG_HI = (-50.0, -50.0, -20.0), (50.0, 50.0, 5.0)
TAN = math.tan(math.pi / 8)  # the 45-degree bevel at a box corner reaches r tan(22.5 deg) along each face


def detour(start: Any, wps: Any, obstacles: list[Polytope], **kw: Any) -> DetourPlan:
    """plan_detours with the defaults of these tests: a big box, clearance 0.5 m, perception 1.5 m."""
    args: dict[str, Any] = {"box_lo_ned": BIG_LO, "box_hi_ned": BIG_HI, "clearance_m": 0.5,
                               "perception_m": 1.5}
    args.update(kw)
    return plan_detours(start, wps, obstacles, **args)


def full_path(start: tuple[float, ...] | np.ndarray, plan: DetourPlan) -> np.ndarray:
    return np.vstack([np.asarray(start, dtype=float)[None, :], plan.waypoints_ned])


def length(pts: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


# -- an independent brute force -------------------------------------------------------------------------
def octagon(lo: np.ndarray, hi: np.ndarray, r: float) -> np.ndarray:
    """A box's N-E footprint grown by r with 45-degree bevels at the corners, written from geometry."""
    (n0, e0), (n1, e1) = lo[:2], hi[:2]
    t = r * TAN
    return np.array([(n0 - t, e0 - r), (n1 + t, e0 - r), (n1 + r, e0 - t), (n1 + r, e1 + t),
                     (n1 + t, e1 + r), (n0 - t, e1 + r), (n0 - r, e1 + t), (n0 - r, e0 - t)])


def crosses_interior(p: np.ndarray, q: np.ndarray, poly: np.ndarray, tol: float = 1e-8) -> bool:
    """Separating-axis test: the segment overlaps the convex polygon's interior (by more than tol; a
    negative tol: meets the closed polygon)."""
    edges = np.roll(poly, -1, axis=0) - poly
    axes = [np.array([e[1], -e[0]]) / np.linalg.norm(e) for e in edges]
    d = q - p
    axes.append(np.array([-d[1], d[0]]) / np.linalg.norm(d))
    for ax in axes:  # the open polygon's interval must meet the closed segment's on every axis
        pp, ss = poly @ ax, np.array([p @ ax, q @ ax])
        if ss.max() <= pp.min() + tol or ss.min() >= pp.max() - tol:
            return False
    return True


def box_face_qualifies(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Some face of the box has both points in its closed outside (16)-(17), written per face."""
    tol = 1e-9
    return any((p[k] >= hi[k] - tol and q[k] >= hi[k] - tol) or (p[k] <= lo[k] + tol and q[k] <= lo[k] + tol)
               for k in range(3))


def brute_force(a: np.ndarray, b: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]], c: float,
                beta: float, box_lo: np.ndarray, box_hi: np.ndarray) -> float:
    """Floyd-Warshall over every pair of candidate vertices (level leg, every box spans its altitude
    and beta): an edge is valid when it crosses no clearance octagon and every box whose octagon grown
    by beta it meets has a face with both ends outside."""
    cand = [a[:2], b[:2]]
    for lo, hi in boxes:
        for v in octagon(lo, hi, c + VERTEX_EPS_M):
            if np.all(v >= box_lo[:2]) and np.all(v <= box_hi[:2]):
                cand.append(v)
    P = np.array(cand)
    P3 = np.column_stack([P, np.full(len(P), a[2])])
    blockers = [octagon(lo, hi, c) for lo, hi in boxes]
    n = len(P)
    D = np.full((n, n), np.inf)
    np.fill_diagonal(D, 0.0)
    for i in range(n):
        for j in range(i + 1, n):
            if any(crosses_interior(P[i], P[j], poly) for poly in blockers):
                continue
            if beta > 0 and any(  # perceived: meets the closed bevelled footprint grown by beta
                crosses_interior(P[i], P[j], octagon(lo, hi, beta), tol=-1e-9)
                and not box_face_qualifies(P3[i], P3[j], lo, hi)
                for lo, hi in boxes
            ):
                continue
            D[i, j] = D[j, i] = float(np.linalg.norm(P[i] - P[j]))
    for k in range(n):
        D = np.minimum(D, D[:, k, None] + D[None, k, :])
    return float(D[0, 1])


def random_layout(seed: int) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]], np.ndarray,
                                      np.ndarray]:
    rng = np.random.default_rng(seed)
    a = np.array([0.0, rng.uniform(-3, 3), -1.0])
    b = np.array([20.0, rng.uniform(-3, 3), -1.0])
    tight = seed % 3 == 0  # every third layout: a position box that cuts some detours off
    box_lo = np.array([-2.0, -4.0 if tight else -30.0, -10.0])
    box_hi = np.array([22.0, 4.0 if tight else 30.0, 5.0])
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    while len(boxes) < int(rng.integers(3, 8)):
        c = np.array([rng.uniform(2, 18), rng.uniform(-4, 4)])
        h = rng.uniform(0.3, 2.0, size=2)
        lo = np.array([c[0] - h[0], c[1] - h[1], -5.0])
        hi = np.array([c[0] + h[0], c[1] + h[1], 0.0])
        if any(np.all(p[:2] > lo[:2] - 1.0) and np.all(p[:2] < hi[:2] + 1.0) for p in (a, b)):
            continue  # the ends stay clear of the clearance
        boxes.append((lo, hi))
    return a, b, boxes, box_lo, box_hi


@pytest.mark.parametrize("beta", [0.0, 1.5])
@pytest.mark.parametrize("seed", range(12))
def test_shortest_path_equals_a_brute_force_visibility_graph(seed: int, beta: float) -> None:
    a, b, boxes, box_lo, box_hi = random_layout(seed)
    polys = [Polytope.box(lo, hi, name=f"box{i}") for i, (lo, hi) in enumerate(boxes)]
    got = detour(a, [b], polys, box_lo_ned=box_lo, box_hi_ned=box_hi, perception_m=beta)
    want = brute_force(a, b, boxes, 0.5, beta, box_lo, box_hi)
    if math.isinf(want):
        assert not got.flyable and "no path from the start point to waypoint 1" in got.problems[0]
        return
    assert got.flyable, got.problems
    assert length(full_path(a, got)) == pytest.approx(want, abs=1e-5)


def test_the_clearance_polygon_of_a_box_is_the_bevelled_octagon() -> None:
    box = Polytope.box((4.0, -1.0, -5.0), (6.0, 1.0, 0.0))
    got = clearance_polygon(box, 0.5)
    want = octagon(np.array([4.0, -1.0]), np.array([6.0, 1.0]), 0.5)
    assert len(got) == 8
    for v in want:
        assert np.min(np.linalg.norm(got - v, axis=1)) < 1e-12


def test_a_general_clearance_polygon_holds_the_disk_and_every_edge_is_tangent_to_it() -> None:
    tri = Polytope.prism([(0.0, 0.0), (4.0, 0.5), (0.5, 1.0)], -3.0, 0.0)  # one sharp corner
    r = 0.7
    poly = clearance_polygon(tri, r)
    foot = tri.vertices[:, :2]
    for p, q in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = np.array([q[1] - p[1], p[0] - q[0]]) / np.linalg.norm(q - p)   # outward (counter-clockwise)
        assert float(np.max(foot @ n) - p @ n) == pytest.approx(-r, abs=1e-9)  # r from the footprint
    for ang in np.linspace(0, 2 * np.pi, 73):       # every point r from a corner is inside
        for f in foot:
            x = f + (r - 1e-9) * np.array([np.cos(ang), np.sin(ang)])
            for p, q in zip(poly, np.roll(poly, -1, axis=0), strict=True):  # left of every edge
                assert (q[0] - p[0]) * (x[1] - p[1]) - (q[1] - p[1]) * (x[0] - p[0]) >= -1e-12


# -- a leg straight through a box, by hand ----------------------------------------------------------------
def test_a_leg_through_a_box_goes_round_the_bevelled_corners() -> None:
    box = Polytope.box((4.0, -1.0, -5.0), (6.0, 1.0, 0.0), name="box_a")
    a = (0.0, 0.0, -1.0)
    plan = detour(a, [(10.0, 0.0, -1.0)], [box])
    assert plan.flyable
    r = 0.5 + VERTEX_EPS_M
    # to the near bevel (4 - r tan 22.5, 1 + r) at the side, along it past the box, to the far end
    want = 2 * math.hypot(4.0 - r * TAN, 1.0 + r) + 2.0 + 2 * r * TAN
    assert length(full_path(a, plan)) == pytest.approx(want, abs=1e-9)
    assert plan.inserted.tolist() == [True, True, False] and plan.source_index.tolist() == [0, 0, 0]
    assert np.allclose(plan.waypoints_ned[:, 2], -1.0)               # the leg's altitude
    assert np.allclose(np.abs(plan.waypoints_ned[:2, 1]), 1.0 + r)   # one side or the other


def test_corner_points_lie_a_corner_cut_further_out_so_a_cut_corner_keeps_the_clearance() -> None:
    """The guidance switches lambda before a waypoint (24): the pipeline moves the detour's corners
    lambda further out. Flying the chord from lambda before a corner to lambda after it keeps the
    clearance from the box (sampled), which it does not with the corners at the clearance itself."""
    box = Polytope.box((4.0, -1.0, -5.0), (6.0, 1.0, 0.0), name="box_a")
    a, b = (0.0, 0.0, -1.0), (10.0, 0.0, -1.0)
    lam, clear = 0.5, 0.5

    def cut_clearance(plan: DetourPlan) -> float:
        pts = full_path(a, plan)
        worst = math.inf
        for k in range(1, len(pts) - 1):        # every bend: from lambda before it to lambda after
            p, q, r = pts[k - 1], pts[k], pts[k + 1]
            u = q - (q - p) / np.linalg.norm(q - p) * min(lam, np.linalg.norm(q - p))
            w = q + (r - q) / np.linalg.norm(r - q) * min(lam, np.linalg.norm(r - q))
            for t in np.linspace(0.0, 1.0, 41):
                worst = min(worst, distance(box, u + t * (w - u)))
        return worst

    plain = detour(a, [b], [box])
    moved = plan_detours(a, [b], [box], box_lo_ned=(-20, -20, -10), box_hi_ned=(20, 20, 0),
                         clearance_m=clear, perception_m=1.5, corner_cut_m=lam)
    assert plain.flyable and moved.flyable
    assert cut_clearance(plain) < clear - 0.05          # the cut corner comes closer than the clearance
    assert cut_clearance(moved) >= clear - 1e-6
    r = clear + lam + VERTEX_EPS_M
    assert np.allclose(np.abs(moved.waypoints_ned[:2, 1]), 1.0 + r)


def test_the_detour_keeps_a_climbing_legs_slope() -> None:
    box = Polytope.box((4.0, -1.0, -8.0), (6.0, 1.0, 0.0))
    plan = detour((0.0, 0.0, -1.0), [(10.0, 0.0, -3.0)], [box])
    assert plan.flyable and plan.inserted.sum() == 2
    ins = plan.waypoints_ned[plan.inserted]
    np.testing.assert_allclose(ins[:, 2], -1.0 - 2.0 * ins[:, 0] / 10.0)  # D of the projection on the leg


def test_detour_waypoints_of_a_leg_from_the_ground_stay_inside_the_position_box() -> None:
    box = Polytope.box((1.0, -1.0, -5.0), (2.0, 1.0, 0.0))
    plan = detour((0.0, 0.0, 0.0), [(10.0, 0.0, -2.0)], [box], box_hi_ned=(50.0, 50.0, -0.5))
    assert plan.flyable and plan.inserted.sum() >= 2
    ins = plan.waypoints_ned[plan.inserted]
    assert np.all(ins[:, 2] <= -0.5) and np.all(ins[:, 2] >= -2.0)


def test_a_leg_that_is_clear_but_has_no_qualifying_face_is_split() -> None:
    # the leg passes the box's corner diagonally 0.71 m off: clear of 0.5 m, perceived (1.5 m), and no
    # face of the box has both ends outside it
    box = Polytope.box((0.0, 0.0, -5.0), (1.0, 1.0, 0.0), name="corner")
    a, b = np.array([2.8, 0.2, -1.0]), np.array([0.2, 2.8, -1.0])
    plan = detour(a, [b], [box])
    assert plan.flyable and plan.inserted.any()
    pts = full_path(a, plan)
    for p, q in zip(pts[:-1], pts[1:], strict=True):
        assert box_face_qualifies(p, q, np.array([0.0, 0.0, -5.0]), np.array([1.0, 1.0, 0.0]))
    # without perception the leg is fine as it is
    plain = detour(a, [b], [box], perception_m=0.0)
    assert plain.flyable and not plain.inserted.any()


# -- the face rule and the clearance on every produced leg ------------------------------------------------
def random_mixed_layout(seed: int) -> list[Polytope]:
    rng = np.random.default_rng(100 + seed)
    out: list[Polytope] = []
    while len(out) < 8:
        c = np.array([rng.uniform(3, 17), rng.uniform(-5, 5)])
        kind = len(out) % 3
        if kind == 0:
            h = rng.uniform(0.3, 1.5, size=2)
            P = Polytope.box((c[0] - h[0], c[1] - h[1], -6.0), (c[0] + h[0], c[1] + h[1], 0.0))
        elif kind == 1:  # a random convex polygon (the hull of random points) as a prism
            ang = np.sort(rng.uniform(0, 2 * np.pi, size=6))
            rad = rng.uniform(0.5, 1.5)
            poly = c + rad * np.column_stack([np.cos(ang), np.sin(ang)])
            try:
                P = Polytope.prism(poly, -6.0, 0.0)
            except ValueError:
                continue
        else:  # a wedge: a box with one slanted face (a general polytope)
            w = float(rng.uniform(0.5, 1.5))
            A = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0.4, 0, -1]])
            b = np.array([c[0] + w, -(c[0] - w), c[1] + w, -(c[1] - w), 0.0, 0.4 * c[0] + 5.0])
            P = Polytope(A, b)
        ends = (np.array([0.0, 0.0, -1.0]), np.array([20.0, 0.0, -1.0]), np.array([20.0, 6.0, -2.0]))
        if any(distance(P, p) < 1.0 for p in ends):
            continue
        out.append(Polytope(P.A, P.b, name=f"ob{len(out)}"))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_every_produced_leg_keeps_the_clearance_and_a_face_for_every_perceived_obstacle(seed: int) -> None:
    obstacles = random_mixed_layout(seed)
    start = np.array([0.0, 0.0, -1.0])
    wps = [(20.0, 0.0, -1.0), (20.0, 6.0, -2.0), (0.0, 0.0, -1.0)]
    c, beta = 0.5, 1.5
    plan = detour(start, wps, obstacles, box_lo_ned=(-5, -12, -10), box_hi_ned=(25, 12, 5), clearance_m=c,
                  perception_m=beta)
    if not plan.flyable:
        assert all(p.startswith("no path") for p in plan.problems)
        return
    np.testing.assert_allclose(plan.waypoints_ned[~plan.inserted], wps)
    assert plan.source_index[~plan.inserted].tolist() == [0, 1, 2]
    pts = full_path(start, plan)
    for p, q in zip(pts[:-1], pts[1:], strict=True):
        samples = p + np.linspace(0, 1, 200)[:, None] * (q - p)
        for P in obstacles:
            d = min(distance(P, s) for s in samples)
            assert d >= c - 1e-6, f"{P.name}: {d}"
            if d <= beta:  # perceived somewhere on the leg: some face has both ends outside (16)-(17)
                assert np.any((P.A @ p - P.b >= -1e-9) & (P.A @ q - P.b >= -1e-9)), P.name


# -- problems, not crashes --------------------------------------------------------------------------------
def test_a_waypoint_enclosed_by_obstacles_is_a_problem() -> None:
    walls = [Polytope.box((4.0, -3.0, -5.0), (4.5, 3.0, 0.0), name="south"),
             Polytope.box((7.5, -3.0, -5.0), (8.0, 3.0, 0.0), name="north"),
             Polytope.box((4.0, -3.0, -5.0), (8.0, -2.5, 0.0), name="west"),
             Polytope.box((4.0, 2.5, -5.0), (8.0, 3.0, 0.0), name="east")]
    plan = detour((0.0, 0.0, -1.0), [(6.0, 0.0, -1.0), (0.0, 5.0, -1.0)], walls)
    assert not plan.flyable
    assert len(plan.problems) == 2
    assert plan.problems[0].startswith("no path from the start point to waypoint 1 around 'south'")
    assert "waypoint 1 to waypoint 2" in plan.problems[1]
    np.testing.assert_allclose(plan.waypoints_ned, [(6.0, 0.0, -1.0), (0.0, 5.0, -1.0)])  # kept as they were


def test_a_waypoint_inside_or_too_close_is_a_problem_not_a_crash() -> None:
    box = Polytope.box((4.0, -1.0, -5.0), (6.0, 1.0, 0.0), name="box_a")
    plan = detour((0.0, 0.0, -1.0), [(5.0, 0.0, -1.0), (10.0, 0.0, -1.0)], [box])
    assert plan.problems == ("waypoint 1 (5.00, 0.00, -1.00) is inside obstacle 'box_a'",)
    close = detour((0.0, 0.0, -1.0), [(3.8, 0.0, -1.0)], [box], names=["the shed"])
    assert len(close.problems) == 1 and "within the detour clearance of 0.5 m of obstacle 'the shed'" in \
        close.problems[0]


def test_a_position_box_that_cuts_every_way_round_is_a_problem() -> None:
    wall = Polytope.box((4.0, -3.0, -5.0), (6.0, 3.0, 0.0), name="wall")
    plan = detour((0.0, 0.0, -1.0), [(10.0, 0.0, -1.0)], [wall], box_lo_ned=(-1, -3, -10),
                  box_hi_ned=(11, 3, 5))
    assert plan.problems == ("no path from the start point to waypoint 1 around 'wall' inside the position "
                             "box keeping 0.5 m clearance and a face of every perceived obstacle (16)-(17)",)


# -- the paper's own layout -------------------------------------------------------------------------------
def test_the_paper_layout_gets_no_detours(capsys: pytest.CaptureFixture[str]) -> None:
    cli_main(["check", "--mission", str(bundled_path("paper.waypoints")),
              "--obstacles", str(bundled_path("paper-obstacles.yaml")), "--json"])
    doc = json.loads(capsys.readouterr().out)  # the loaders' NED (its exit status judges more than geometry)
    obstacles = [Polytope(o["A"], o["b"], name=o["name"]) for o in doc["obstacles"]]
    box = doc["position_box_ned"]
    for start in (doc["start_ned"], doc["waypoints_ned"][0]):
        plan = detour(start, doc["waypoints_ned"], obstacles, box_lo_ned=box["lo"], box_hi_ned=box["hi"])
        assert plan.flyable, plan.problems
        assert not plan.inserted.any()
        np.testing.assert_array_equal(plan.waypoints_ned, doc["waypoints_ned"])
        assert plan.source_index.tolist() == [0, 1, 2, 3]


def test_the_paper_layout_built_by_hand_gets_no_detours() -> None:
    obstacles = [  # missions/paper-obstacles.yaml (frame mission_home, margin 0)
        Polytope.box((6.2, -0.5, -3.0), (13.0, 0.0, 0.0), name="wall_leg1"),
        Polytope.prism([(14.4, -1.0), (17.0, -1.0), (17.0, 12.0), (13.6, 12.0)], -3.0, 0.0, name="corner_w2"),
        Polytope.box((9.0, 14.9, -3.0), (14.0, 16.5, 0.0), name="corner_w3"),
        Polytope.prism([(8.25, 7.0), (7.5, 8.3), (6.0, 8.3), (5.25, 7.0), (6.0, 5.7), (7.5, 5.7)], -3.0, 0.0,
                       name="pillar"),
    ]
    wps = [(1.0, 1.0, -1.0), (12.5, 1.0, -1.0), (12.5, 13.0, -1.0), (1.0, 13.0, -1.0)]
    plan = detour((0.0, 0.0, 0.0), wps, obstacles, box_lo_ned=(-5, -5, -6), box_hi_ned=(17.5, 18, -0.5))
    assert plan.flyable and not plan.inserted.any()


# -- altitude and over the top ----------------------------------------------------------------------------
def test_obstacles_that_do_not_span_the_legs_altitude_do_not_block_it() -> None:
    high = Polytope.box((4.0, -1.0, -5.0), (6.0, 1.0, -3.0), name="high")      # 2 m above the leg
    plan = detour((0.0, 0.0, -1.0), [(10.0, 0.0, -1.0)], [high])
    assert plan.flyable and not plan.inserted.any()
    low = Polytope.box((4.0, -1.0, -5.0), (6.0, 1.0, -1.4), name="low")        # 0.4 m above: within clearance
    plan = detour((0.0, 0.0, -1.0), [(10.0, 0.0, -1.0)], [low])
    assert plan.flyable and plan.inserted.sum() == 2


def test_over_the_top_only_when_enabled_and_shorter() -> None:
    wall = Polytope.box((4.0, -10.0, -2.0), (6.0, 10.0, 0.0), name="low wall")  # wide and low
    a, b = (0.0, 0.0, -1.0), (10.0, 0.0, -1.0)
    flat = detour(a, [b], [wall])
    assert flat.flyable and np.allclose(flat.waypoints_ned[:, 2], -1.0) and length(full_path(a, flat)) > 20
    top = detour(a, [b], [wall], over_the_top=True)
    d_x = -2.0 - 0.5 - VERTEX_EPS_M
    np.testing.assert_allclose(top.waypoints_ned, [(0.0, 0.0, d_x), (10.0, 0.0, d_x), b])
    assert top.flyable and length(full_path(a, top)) == pytest.approx(10.0 + 2 * 1.5, abs=1e-5)
    # the box does not let it climb that high: around, as without the option
    capped = detour(a, [b], [wall], box_lo_ned=(-50, -50, -2.2), over_the_top=True)
    np.testing.assert_allclose(capped.waypoints_ned, flat.waypoints_ned)
    # a narrow tall box: around is shorter than over
    tower = Polytope.box((4.0, -1.0, -8.0), (6.0, 1.0, 0.0), name="tower")
    t = detour(a, [b], [tower], over_the_top=True)
    assert t.flyable and np.allclose(t.waypoints_ned[:, 2], -1.0)


def test_over_the_top_rises_above_a_taller_obstacle_on_the_crossing() -> None:
    low = Polytope.box((4.0, -10.0, -2.0), (6.0, 10.0, 0.0), name="low wall")
    taller = Polytope.box((7.0, -10.0, -3.0), (7.5, 10.0, 0.0), name="taller wall")
    a, b = (0.0, 0.0, -1.0), (10.0, 0.0, -1.0)
    top = detour(a, [b], [low, taller], over_the_top=True)
    assert top.flyable
    np.testing.assert_allclose(top.waypoints_ned[:2, 2], -3.5 - VERTEX_EPS_M)


def test_names_must_match_the_obstacles() -> None:
    with pytest.raises(ValueError, match="names"):
        detour((0, 0, -1), [(1, 0, -1)], [Polytope.box((4, 4, -1), (5, 5, 0))], names=["a", "b"])


def test_no_obstacles_or_no_waypoints() -> None:
    empty = detour((0.0, 0.0, -1.0), np.zeros((0, 3)), [])
    assert empty.flyable and empty.waypoints_ned.shape == (0, 3) and empty.source_index.size == 0
    alone = detour((0.0, 0.0, -1.0), [(5.0, 0.0, -1.0)], [])
    assert alone.flyable and alone.waypoints_ned.tolist() == [[5.0, 0.0, -1.0]]
