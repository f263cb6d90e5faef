"""Perception (14)-(15) and face selection (16)-(18). Expected values by hand or from scipy."""

import math

import numpy as np
import pytest
from scipy.optimize import nnls
from scipy.spatial import ConvexHull

from mavguide.guidance.obstacles import (
    ObstacleRows,
    ObstacleSet,
    distance,
    leg_face_sets,
    obstacle_constraints,
    perceived,
    segment_distance,
)
from mavguide.guidance.polytope import Polytope
from mavguide.guidance.reference import WaypointSwitcher

BOX = Polytope.box([0, 0, -3], [1, 2, 0])


def _scipy_distance(poly: Polytope, p: np.ndarray) -> float:
    """Independent solve of (15) as a least-distance programme (Lawson & Hanson, ch. 23) with scipy's
    NNLS: min |x| s.t. G x >= h, with x = r - p, G = -A, h = A p - b."""
    G = -poly.A
    h = poly.A @ p - poly.b
    if np.all(h <= 0):
        return 0.0
    E = np.vstack([G.T, h])
    f = np.zeros(4)
    f[3] = 1.0
    u, _ = nnls(E, f, maxiter=1000)
    r = E @ u - f
    assert abs(r[3]) > 1e-12    # a non-empty polytope: the LDP is feasible
    x = -r[:3] / r[3]
    assert np.all(poly.A @ (p + x) <= poly.b + 1e-9)
    return float(np.linalg.norm(x))


def _not_a_box(poly: Polytope) -> Polytope:
    """The same set with a redundant diagonal face far away, so the general (non-box) path runs."""
    n = np.array([1.0, 1.0, 1.0]) / math.sqrt(3)
    far = float(np.max(poly.vertices @ n)) + 10.0
    return Polytope(np.vstack([poly.A, n]), np.append(poly.b, far))


@pytest.mark.parametrize(
    ("p", "expected"),
    [
        ([0.5, 1.0, -1.0], 0.0),                      # inside
        ([1.0, 1.0, -1.0], 0.0),                      # on a face
        ([2.0, 1.0, -1.0], 1.0),                      # in front of the +N face
        ([2.0, 3.0, -1.0], math.sqrt(2)),             # next to the (+N, +E) edge
        ([2.0, 3.0, 1.0], math.sqrt(3)),              # next to the (+N, +E, +D) vertex
        ([0.5, -0.5, -4.0], math.sqrt(0.25 + 1.0)),   # next to the (-E, -D) edge
    ],
)
def test_box_distance_by_hand_both_paths(p, expected):
    assert BOX.box_lo is not None
    assert distance(BOX, p) == pytest.approx(expected, abs=1e-12)
    general = _not_a_box(BOX)
    assert general.box_lo is None
    assert distance(general, p) == pytest.approx(expected, abs=1e-12)


def test_rotated_cube_distance_equals_axis_aligned_one():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    eye = np.eye(3)
    lo, hi = np.array([-1.0, -2.0, -0.5]), np.array([1.0, 2.0, 0.5])
    A = np.vstack([eye, -eye]) @ q.T           # faces of {q x : lo <= x <= hi}
    rotated = Polytope(A, np.concatenate([hi, -lo]))
    assert rotated.box_lo is None
    for p in rng.uniform(-4, 4, size=(200, 3)):
        x = q.T @ p
        expected = float(np.linalg.norm(np.maximum(np.maximum(lo - x, 0.0), x - hi)))
        assert distance(rotated, p) == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_random_polytope_distance_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    hull = ConvexHull(rng.normal(size=(12, 3)) * rng.uniform(0.5, 3.0, size=3))
    poly = Polytope(hull.equations[:, :3], -hull.equations[:, 3])
    for p in rng.normal(size=(25, 3)) * 4.0:
        assert distance(poly, p) == pytest.approx(_scipy_distance(poly, p), abs=1e-9)


def test_prism_distance_matches_scipy():
    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0)
    rng = np.random.default_rng(7)
    for p in rng.uniform(-3, 7, size=(40, 3)):
        assert distance(tri, p) == pytest.approx(_scipy_distance(tri, p), abs=1e-9)


def test_vertical_prisms_take_the_closed_form_and_match_scipy_and_the_general_path():
    """A vertical prism (given as a prism, or as plain rows with a redundant side and a repeated top) uses
    the closed form (PrismData); its distances equal scipy's and those of the general face / edge path
    (the same set with a far redundant slanted face, which is no prism); a tilted prism is no prism."""
    quad = Polytope.prism([(13.5, 13.5), (14.2, 15.5), (15.5, 15.0), (15.0, 13.3)], -3.0, 0.0)
    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0)
    side = np.array([0.0, -1.0, 0.0])              # E >= -2: redundant (the triangle has E >= 0)
    rows = Polytope(np.vstack([tri.A, side, [0.0, 0.0, 1.0]]), np.concatenate([tri.b, [2.0, 0.5]]))
    rng = np.random.default_rng(11)
    for poly, lo, hi in ((quad, 10.0, 19.0), (tri, -3.0, 7.0), (rows, -3.0, 7.0)):
        assert poly.prism_data is not None and poly.box_lo is None
        general = _not_a_box(poly)
        assert general.prism_data is None
        points = np.column_stack([rng.uniform(lo, hi, size=(60, 2)), rng.uniform(-7.0, 3.0, size=60)])
        for p in points:
            d = distance(poly, p)
            assert d == pytest.approx(_scipy_distance(poly, p), abs=1e-9)
            assert d == pytest.approx(distance(general, p), abs=1e-12)
    assert rows.prism_data is not None and rows.prism_data.d_min == -5.0 and rows.prism_data.d_max == 0.0
    q, _ = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))
    assert Polytope(tri.A @ q.T, tri.b).prism_data is None          # tilted: the general path


def test_perceived_prisms_match_scipy_distances():
    rng = np.random.default_rng(12)
    hexagon = np.array([[0, 0], [2, 0], [3, 1.5], [2, 3], [0, 3], [-1, 1.5]])
    polys = [Polytope.prism(hexagon * s + c, -3.0, 0.0)
             for s, c in ((1.0, (0.0, 0.0)), (0.5, (5.0, -2.0)), (2.0, (-6.0, 4.0)))]
    checked = 0
    for p in rng.uniform(-9, 9, size=(60, 3)):
        d = [_scipy_distance(o, p) for o in polys]
        for beta in (0.7, 2.0, 5.0):
            if any(abs(di - beta) < 1e-9 for di in d):
                continue
            assert perceived(polys, p, beta) == [i for i, di in enumerate(d) if di <= beta]
            checked += 1
    assert checked > 100


def test_perceived_threshold_and_off():
    far = Polytope.box([10, 10, -3], [11, 11, 0])
    obstacles = [BOX, far]
    p = [2.0, 1.0, -1.0]                       # 1.0 m from BOX, ~12 m from far
    assert perceived(obstacles, p, 1.5) == [0]
    assert perceived(obstacles, p, 1.0) == [0]  # (14) is d <= beta
    assert perceived(obstacles, p, 0.99) == []
    assert perceived(obstacles, p, 0.0) == []   # beta = 0: perception off, even inside
    assert perceived(obstacles, [0.5, 1, -1], 0.0) == []
    assert perceived(obstacles, [0.5, 1, -1], 0.1) == [0]  # inside: distance 0
    # general path: same answers with the non-box copies
    gen = [_not_a_box(o) for o in obstacles]
    assert perceived(gen, p, 1.0) == [0] and perceived(gen, p, 0.99) == []
    # a corner point: face residuals are 1 and 1 but the distance is sqrt(2)
    corner = [2.0, 3.0, -1.0]
    assert perceived(gen, corner, 1.2) == [] and perceived(gen, corner, 1.5) == [0]


def test_leg_along_one_side_imposes_that_face():
    # leg along the +N side of BOX (N = 2 for both waypoints), vehicle 0.5 m north of the face
    rows = obstacle_constraints([BOX], [1.5, 1.0, -1.0], [2.0, -3.0, -1.0], [2.0, 5.0, -1.0], 1.5)
    assert rows.count == 1
    np.testing.assert_allclose(rows.normals, [[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(rows.offsets, [1.0])            # N >= 1
    assert rows.obstacle_index.tolist() == [0] and rows.row_index.tolist() == [0]
    assert not rows.fallback.any()


def test_every_qualifying_face_is_imposed():
    # both waypoints are north AND above the box: faces +N (row 0) and -D (row 5: -D <= 3 -> D >= ... )
    w_prev, w_next = [2.0, -3.0, -4.0], [2.0, 5.0, -4.0]
    rows = obstacle_constraints([BOX], [1.5, 1.0, -3.5], w_prev, w_next, 1.5)
    assert sorted(rows.row_index.tolist()) == [0, 5]
    # every imposed row holds at both waypoints: Theta w >= theta
    for w in (w_prev, w_next):
        assert np.all(rows.normals @ np.array(w) >= rows.offsets - 1e-12)


def test_waypoint_on_a_face_plane_counts_as_outside():
    rows = obstacle_constraints([BOX], [1.2, 1.0, -1.0], [1.0, -3.0, -1.0], [1.0, 5.0, -1.0], 1.5)
    assert rows.row_index.tolist() == [0]


def test_leg_through_obstacle_falls_back_to_the_furthest_outside_face():
    # leg from south-west to north-east straight through BOX; vehicle west of it (E < 0), 0.4 m away,
    # and 0.2 m south of the N range (N = -0.2): its largest residual is the -E face (row 4)
    p = [-0.2, -0.4, -1.0]
    rows = obstacle_constraints([BOX], p, [-2.0, -2.0, -1.0], [3.0, 4.0, -1.0], 1.5)
    assert rows.count == 1 and rows.fallback.tolist() == [True]
    assert rows.row_index.tolist() == [4]
    np.testing.assert_allclose(rows.normals[0], [0.0, -1.0, 0.0])
    assert rows.normals[0] @ np.array(p) >= rows.offsets[0]   # the vehicle satisfies the imposed row


def test_inside_the_obstacle_imposes_the_nearest_exit():
    p = [0.9, 1.0, -1.0]  # 0.1 m inside the +N face
    rows = obstacle_constraints([BOX], p, [-2.0, -2.0, -1.0], [3.0, 4.0, -1.0], 1.5)
    assert rows.row_index.tolist() == [0] and rows.fallback.tolist() == [True]


def test_first_waypoint_uses_the_first_step_position():
    # start north of the box and fly along its north side to w0: previous = start position
    start = np.array([1.5, -2.0, -1.0])
    sw = WaypointSwitcher([[1.5, 4.0, -1.0], [5.0, 4.0, -1.0]], 0.5, 0)
    sw.update(start)
    np.testing.assert_allclose(sw.previous_ned, start)
    rows = obstacle_constraints([BOX], [1.5, 0.5, -1.0], sw.previous_ned, sw.current_ned, 1.5)
    assert rows.row_index.tolist() == [0] and not rows.fallback.any()


def test_several_obstacles_are_stacked_in_order():
    other = Polytope.box([3, 0, -3], [4, 2, 0])
    # between the boxes at N = 2, flying east: BOX's +N face and other's -N face both qualify
    rows = obstacle_constraints([BOX, other], [2.0, 1.0, -1.0], [2.0, -3.0, -1.0], [2.0, 5.0, -1.0], 1.5)
    assert rows.obstacle_index.tolist() == [0, 1]
    np.testing.assert_allclose(rows.normals, [[1, 0, 0], [-1, 0, 0]])
    np.testing.assert_allclose(rows.offsets, [1.0, -3.0])   # N >= 1 and -N >= -3 (N <= 3)


def test_nothing_perceived_gives_empty_rows():
    rows = obstacle_constraints([BOX], [10.0, 10.0, -1.0], [9, 9, -1], [12, 12, -1], 1.5)
    assert isinstance(rows, ObstacleRows) and rows.count == 0
    assert rows.normals.shape == (0, 3) and rows.offsets.shape == (0,)
    assert rows.obstacle_index.dtype.kind == "i" and rows.row_index.shape == (0,)
    assert obstacle_constraints([], [0, 0, 0], [0, 0, 0], [1, 1, 1], 1.5).count == 0


def test_obstacle_set_behaves_like_the_sequence():
    from mavguide.guidance.obstacles import ObstacleSet

    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0)
    polys = [Polytope.box([5, 5, -3], [6, 6, 0]), tri, BOX]
    s = ObstacleSet(polys)
    assert len(s) == 3 and s[1] is tri and list(s) == polys
    rng = np.random.default_rng(5)
    for p in rng.uniform(-2, 8, size=(60, 3)):
        for beta in (0.5, 1.5, 3.0):
            assert perceived(s, p, beta) == perceived(polys, p, beta) == perceived(tuple(polys), p, beta)
            a = obstacle_constraints(s, p, [-1, -1, -1], [7, 7, -1], beta)
            b = obstacle_constraints(polys, p, [-1, -1, -1], [7, 7, -1], beta)
            for f in ("normals", "offsets", "obstacle_index", "row_index", "fallback"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    with pytest.raises(TypeError):
        ObstacleSet([BOX, "not a polytope"])  # type: ignore[list-item]


def test_perceived_matches_scipy_distances():
    rng = np.random.default_rng(9)
    polys = []
    for _ in range(5):
        hull = ConvexHull(rng.normal(size=(10, 3)) + rng.uniform(-6, 6, size=3))
        polys.append(Polytope(hull.equations[:, :3], -hull.equations[:, 3]))
    for p in rng.uniform(-8, 8, size=(30, 3)):
        d = [_scipy_distance(o, p) for o in polys]
        for beta in (0.7, 2.0):
            expected = [i for i, di in enumerate(d) if di <= beta]
            # skip the measure-zero ties within the cross-check tolerance
            if any(abs(di - beta) < 1e-9 for di in d):
                continue
            assert perceived(polys, p, beta) == expected


def test_every_imposed_row_is_a_face_of_its_obstacle_and_holds_at_both_waypoints():
    rng = np.random.default_rng(2)
    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0)
    polys = [BOX, tri]
    for _ in range(200):
        p, wp, wn = rng.uniform(-3, 6, size=(3, 3))
        rows = obstacle_constraints(polys, p, wp, wn, 2.0)
        assert rows.count >= len(perceived(polys, p, 2.0))
        for k in range(rows.count):
            o = polys[rows.obstacle_index[k]]
            np.testing.assert_array_equal(rows.normals[k], o.A[rows.row_index[k]])
            assert rows.offsets[k] == o.b[rows.row_index[k]]
            if not rows.fallback[k]:
                assert rows.normals[k] @ wp >= rows.offsets[k] - 1e-9
                assert rows.normals[k] @ wn >= rows.offsets[k] - 1e-9
            else:   # the furthest-outside face of the vehicle, and no face of o holds both waypoints
                assert rows.row_index[k] == int(np.argmax(o.A @ p - o.b))
                assert not np.any((o.A @ wp >= o.b) & (o.A @ wn >= o.b))


def test_redundant_face_with_the_largest_residual_does_not_fool_the_distance():
    general = _not_a_box(BOX)
    p = np.array([20.0, 20.0, 20.0])   # the far diagonal face has the largest residual here
    s = general.A @ p - general.b
    assert int(np.argmax(s)) == 6
    expected = float(np.linalg.norm(p - np.array([1.0, 2.0, 0.0])))   # nearest point: the corner
    assert distance(general, p) == pytest.approx(expected, rel=1e-12)


def test_distance_far_from_the_origin_keeps_its_precision():
    off = np.array([3000.0, -2000.0, 100.0])
    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0)
    moved = Polytope(tri.A, tri.b + tri.A @ off)       # the same prism translated by off
    rng = np.random.default_rng(4)
    for p in rng.uniform(-3, 7, size=(30, 3)):
        assert distance(moved, p + off) == pytest.approx(distance(tri, p), abs=1e-9)
    # just outside an edge: 1 micrometre
    edge_mid = 0.5 * (tri.edges[0, 0] + tri.edges[0, 1])
    out = edge_mid + 1e-6 * (tri.edges[0, 0] - tri.vertices.mean(axis=0)) / np.linalg.norm(
        tri.edges[0, 0] - tri.vertices.mean(axis=0))
    assert distance(moved, out + off) == pytest.approx(distance(tri, out), abs=1e-9)


def test_segment_distance_is_the_smallest_distance_along_the_segment():
    """Golden-section search against a dense sampling of (15) along the segment (within its 1 mm)."""
    rng = np.random.default_rng(13)
    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0)
    for poly in (BOX, tri, _not_a_box(tri)):
        for _ in range(15):
            a, b = rng.uniform(-6, 8, size=(2, 3))
            sampled = min(distance(poly, a + t * (b - a)) for t in np.linspace(0.0, 1.0, 4001))
            got = segment_distance(poly, a, b)
            assert sampled - 2e-3 <= got <= sampled + 1e-9 * (1 + sampled)
    assert segment_distance(BOX, [-1, 1, -1], [3, 1, -1]) == 0.0          # through the box


def test_leg_face_sets_give_the_rows_the_flight_asks_for():
    """On a leg beside a box (a face holds both waypoints) and a diamond prism (none does: every face is
    a possible fallback), the sets prepared include every row set obstacle_constraints gives along the
    leg, as the same memoised objects; an obstacle far from the leg gives none."""
    diamond = Polytope.prism([(6.0, 1.9), (7.0, 2.9), (6.0, 3.9), (5.0, 2.9)], -3.0, 0.0)
    box = Polytope.box([2.0, -2.0, -3.0], [3.0, -1.5, 0.0])
    far = Polytope.box([30.0, 30.0, -3.0], [31.0, 31.0, 0.0])
    obs = ObstacleSet([diamond, box, far])
    w0, w1 = np.array([1.0, 1.0, -1.0]), np.array([12.5, 1.0, -1.0])
    sets = leg_face_sets(obs, w0, w1, 2.5)
    assert {int(i) for r in sets for i in r.obstacle_index} == {0, 1}
    assert sum(1 for r in sets if r.obstacle_index.tolist() == [0]) == diamond.A.shape[0]   # each face
    prepared = {id(r) for r in sets}
    checked = 0
    for t in np.linspace(0.0, 1.0, 200):
        for offset in (-1.0, -0.5, 0.0, 0.5, 1.0):
            p = w0 + t * (w1 - w0) + np.array([0.0, offset, 0.0])
            rows = obstacle_constraints(obs, p, w0, w1, 1.5)
            if rows.count and len(set(rows.obstacle_index.tolist())) <= 2:
                assert id(rows) in prepared, (p, rows)
                checked += 1
    assert checked > 50
