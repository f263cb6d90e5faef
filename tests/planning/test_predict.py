"""The flight prediction (mavguide.planning.predict) and the pipeline (mavguide.planning.pipeline)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mavguide.config import GuidanceConfig
from mavguide.guidance.polytope import Polytope
from mavguide.planning.pipeline import mpc_start_ned, plan_flight
from mavguide.planning.predict import predict_flight

SQUARE = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)
W1 = SQUARE[0]


def paper_obstacles() -> list[Polytope]:
    """missions/paper-obstacles.yaml, in the NED of its home row (the paper's frame)."""
    return [
        Polytope.box([6.2, -0.5, -3.0], [13.0, 0.0, 0.0], name="wall_leg1"),
        Polytope.prism([[14.4, -1.0], [17.0, -1.0], [17.0, 12.0], [13.6, 12.0]], -3.0, 0.0, name="corner_w2"),
        Polytope.box([9.0, 14.9, -3.0], [14.0, 16.5, 0.0], name="corner_w3"),
        Polytope.prism([[8.25, 7.0], [7.5, 8.3], [6.0, 8.3], [5.25, 7.0], [6.0, 5.7], [7.5, 5.7]], -3.0, 0.0,
                       name="pillar"),
    ]


def corner_obstacles() -> list[Polytope]:
    """Boxes about 1 m beyond the corners w2 and w3, nothing beside the legs (issue 10)."""
    return [
        Polytope.box([13.5, -1.0, -3.0], [15.5, 3.0, 0.0], name="beyond_w2"),
        Polytope.box([10.5, 14.0, -3.0], [14.5, 16.0, 0.0], name="beyond_w3"),
    ]


def test_a_free_leg_takes_the_kinematic_time_plus_the_lag() -> None:
    # 20 m from rest, v-bar 3 m/s, lateral bound 1 m/s^2 (the paper's box): the fastest way is 3 s
    # of acceleration over 4.5 m, then 3 m/s up to the ball (lambda 0.5 m) 19.5 m away
    cfg = GuidanceConfig()
    v, a, lam, length = cfg.speed_mps, 1.0, cfg.radius_m, 20.0
    t_min = v / a + (length - lam - v * v / (2 * a)) / v
    for lag in (0.0, 0.3):
        pr = predict_flight(cfg.model_copy(update={"response_lag_s": lag}), [[length, 0, -1]], [],
                            start_ned=[0, 0, -1])
        assert pr.completed and pr.problems == ()
        assert pr.mission_time_s is not None
        assert t_min - 0.11 <= pr.mission_time_s <= t_min + lag + 0.5, (lag, pr.mission_time_s, t_min)
        # ends settled: within lambda, slower than 0.2 m/s
        assert np.linalg.norm(pr.p_ned[-1] - [length, 0, -1]) <= lam
        assert np.linalg.norm(pr.v_ned[-1]) < 0.25
        assert pr.steps == len(pr.time_s) == len(pr.p_ned)


def test_the_response_lag_makes_the_corners_wider() -> None:
    # one right-angle corner at 3 m/s, then the end: the MPC, whose model has no lag, turns and
    # brakes late on a vehicle that responds late
    over = {}
    for lag in (0.0, 0.3):
        pr = predict_flight(GuidanceConfig(response_lag_s=lag), [[10, 0, -1], [10, 10, -1]], [],
                            start_ned=[0, 0, -1])
        assert pr.completed
        over[lag] = [w.overshoot_m for w in pr.waypoints]
    for j in (0, 1):
        assert over[0.3][j] > over[0.0][j] + 0.1, over


def test_a_wall_beside_a_straight_leg_is_passed_at_its_distance() -> None:
    wall = Polytope.box([5.0, 2.0, -3.0], [15.0, 3.0, 0.0], name="wall")   # 2 m beside the leg, > beta
    pr = predict_flight(GuidanceConfig(), [[20, 0, -1]], [wall], start_ned=[0, 0, -1])
    (o,) = pr.obstacles
    assert o.name == "wall" and not o.entered and not o.within_margin and o.depth_m == 0.0
    assert o.closest_m == pytest.approx(2.0, abs=0.02)
    assert 5.0 <= o.at_ned[0] <= 15.0
    assert pr.problems == ()


def test_the_paper_layout_from_the_papers_start_is_not_entered() -> None:
    pr = predict_flight(GuidanceConfig(), SQUARE, paper_obstacles(), start_ned=W1)
    assert pr.completed and pr.problems == ()
    by = {o.name: o for o in pr.obstacles}
    assert not any(o.entered for o in pr.obstacles)
    assert by["wall_leg1"].closest_m == pytest.approx(1.0, abs=0.1)   # designed 1 m beside leg 1
    assert by["pillar"].closest_m > 3.0


def test_the_corner_layout_is_entered_with_the_paper_config_and_says_why() -> None:
    pr = predict_flight(GuidanceConfig(), SQUARE, corner_obstacles(), start_ned=[0, 0, -1])
    assert pr.obstacles[0].entered and pr.obstacles[0].depth_m > 0.3 and pr.obstacles[0].closest_m == 0.0
    text = " | ".join(pr.problems)
    assert "enters obstacle 'beyond_w2'" in text and "after waypoint 2" in text
    # from 3 m/s the stop needs 0.3 s x 3 + 9 / 2 = 5.4 m; the box is perceived within beta = 1.5 m
    m = [p for p in pr.problems if "beyond_w2" in p][0]
    assert "a stop needs" in m and "perceived" in m and "m ahead" in m
    ahead = float(m.split("perceived ")[1].split(" m ahead")[0])
    assert ahead <= 1.5 + 1e-9


def test_a_pass_within_the_margin_and_perception_off() -> None:
    raw = Polytope.box([5.0, 1.0, -3.0], [15.0, 2.0, 0.0], name="wall")
    flown = raw.expanded(1.2)                                  # its face at E = -0.2: the leg is inside
    pr = predict_flight(GuidanceConfig(perception_m=0.0), [[20, 0, -1]], [flown], start_ned=[0, 0, -1],
                        raw_obstacles=[raw], margins_m=[1.2])
    (o,) = pr.obstacles
    assert o.within_margin and not o.entered and o.closest_m == 0.0 and o.depth_m == 0.0
    (p,) = pr.problems
    assert "passes 1.00 m from obstacle 'wall', closer than its margin of 1.2 m" in p
    assert "never perceived: perception is off" in p
    # the raw obstacle is derived from the margin when not given
    pr2 = predict_flight(GuidanceConfig(perception_m=0.0), [[20, 0, -1]], [flown], start_ned=[0, 0, -1],
                         margins_m=[1.2])
    assert pr2.problems == pr.problems


def test_a_flight_that_does_not_arrive_in_time_is_a_problem() -> None:
    pr = predict_flight(GuidanceConfig(), SQUARE, [], start_ned=W1, max_time_s=5.0)
    assert not pr.completed and pr.mission_time_s is None
    assert pr.problems == ("the predicted flight does not reach waypoint 2 within 5 s",)
    assert [w.reached for w in pr.waypoints] == [True, False, False, False]
    assert pr.waypoints[1].time_s is None and pr.time_s[-1] < 5.0


def test_the_paper_mission_is_predicted_well_under_a_second() -> None:
    obs = paper_obstacles()
    predict_flight(GuidanceConfig(), SQUARE, obs, start_ned=[0, 0, -1])   # warm caches
    t0 = time.perf_counter()
    pr = predict_flight(GuidanceConfig(), SQUARE, obs, start_ned=[0, 0, -1])
    wall = time.perf_counter() - t0
    assert pr.steps > 100
    assert wall < 1.0, wall   # about 0.15 s on an idle core


# -- the pipeline ---------------------------------------------------------------------------------------
BOX = {"r_min_ned": (-5.0, -5.0, -6.0), "r_max_ned": (25.0, 25.0, -0.5)}


def _plan(cfg: GuidanceConfig, obstacles: list[Polytope], **kw: object):  # type: ignore[no-untyped-def]
    return plan_flight(cfg, [0, 0, 0], [[20, 0, -1]], radius_m=0.5, speed_mps=2.0, hold_s=0.0,
                       obstacles=obstacles, raw_obstacles=obstacles, names=[o.name for o in obstacles],
                       margins_m=[0.0] * len(obstacles), **kw)  # type: ignore[arg-type]


def test_the_mpc_starts_where_the_take_off_hands_over() -> None:
    np.testing.assert_allclose(mpc_start_ned([0, 0, 0], SQUARE, -0.5), [0, 0, -1])    # on the ground
    np.testing.assert_allclose(mpc_start_ned([2, 3, -2], SQUARE, -0.5), [2, 3, -2])   # in the air
    f = _plan(GuidanceConfig(**BOX), [])
    np.testing.assert_allclose(f.start_ned, [0, 0, -1])
    assert f.prediction is not None and f.prediction.p_ned[0][2] == -1.0


def test_plan_flight_without_detours_predicts_the_waypoints_as_given() -> None:
    wall = Polytope.box([5.0, 2.0, -3.0], [15.0, 3.0, 0.0], name="wall")
    f = _plan(GuidanceConfig(**BOX), [wall])
    assert not f.inserted.any() and f.source_index.tolist() == [0]
    assert f.speed_mps.tolist() == [2.0] and f.flyable
    assert f.prediction is not None and f.prediction.obstacles[0].closest_m == pytest.approx(2.0, abs=0.02)
    assert _plan(GuidanceConfig(**BOX), [wall], predict=False).prediction is None


def test_plan_flight_limits_vehicle_applied() -> None:
    f = _plan(GuidanceConfig(limits="vehicle", **BOX), [])
    assert f.config.f_max_ned[0] == pytest.approx(9.81 * math.tan(math.radians(30)) / math.sqrt(2))


def test_plan_flight_detours_and_their_prediction() -> None:
    pytest.importorskip("mavguide.planning.detour")
    block = Polytope.box([9.0, -1.0, -3.0], [11.0, 1.0, 0.0], name="block")   # across the leg
    f = _plan(GuidanceConfig(detours=True, **BOX), [block])
    assert f.inserted.any() and not f.inserted[-1]
    assert (f.source_index == 0).all()
    np.testing.assert_allclose(f.waypoints_ned[-1], [20, 0, -1])
    np.testing.assert_allclose(f.speed_mps, 2.0)                       # the leg's speed
    np.testing.assert_allclose(f.radius_m[f.inserted], f.config.radius_m)
    assert (f.hold_s[f.inserted] == 0).all()
    assert f.prediction is not None and f.prediction.completed
    assert not f.prediction.obstacles[0].entered
