"""The recommended profile's pieces in the core: vehicle limits, braking-aware perception, the approach."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavguide.config import RECOMMENDED_PROFILE, GuidanceConfig
from mavguide.guidance.guidance import Guidance
from mavguide.guidance.limits import stopping_distance_m, vehicle_limits
from mavguide.guidance.polytope import Polytope
from mavguide.guidance.reference import approach_speeds, corner_speed_mps, reference_trajectory

G = 9.81


def test_profile_recommended_fills_only_unset_fields() -> None:
    c = GuidanceConfig(profile="recommended", detours=False)
    assert c.detours is False                       # set explicitly: kept
    assert c.perception_mode == "braking" and c.approach == "decelerate"
    assert c.limits == "vehicle" and c.reference_mode == "hold_at_waypoint"
    paper = GuidanceConfig()
    for key in RECOMMENDED_PROFILE:
        assert getattr(paper, key) == GuidanceConfig.model_fields[key].default  # paper: untouched
    # a round trip keeps the choices (the service copies configs through model_dump)
    assert GuidanceConfig.model_validate(c.model_dump()) == c


def test_vehicle_limits_lean_exactly_the_tilt_limit_at_the_box_corner() -> None:
    c = vehicle_limits(GuidanceConfig(limits="vehicle", tilt_max_deg=30.0, hover_throttle=0.39))
    f_xy = c.f_max_ned[0]
    assert c.f_min_ned[0] == pytest.approx(-f_xy) and c.f_max_ned[1] == pytest.approx(f_xy)
    tilt_at_corner = math.degrees(math.atan2(math.hypot(f_xy, f_xy), 1.0 * G))  # at hover thrust
    assert tilt_at_corner == pytest.approx(30.0)
    assert f_xy == pytest.approx(4.0, abs=0.01)     # the ±4 N of issue 10
    # upward: 80 % of full throttle (m g / hover), at most the configured 20 N
    assert -c.f_min_ned[2] == pytest.approx(min(20.0, 0.8 * G / 0.39))
    assert c.tilt_max_deg == 30.0
    assert vehicle_limits(c) == c                   # idempotent
    paper = GuidanceConfig()
    assert vehicle_limits(paper) is paper           # limits: config leaves the box alone


def test_vehicle_limits_default_tilt_is_arducopters_angle_max() -> None:
    c = vehicle_limits(GuidanceConfig(limits="vehicle"))
    assert c.tilt_max_deg == 30.0


def test_vehicle_limits_refuse_a_hover_throttle_that_cannot_climb() -> None:
    with pytest.raises(ValueError, match="no thrust to climb"):
        vehicle_limits(GuidanceConfig(limits="vehicle", hover_throttle=0.9))


def test_corner_speed_stops_within_the_overshoot() -> None:
    a, lag, o = 2.0, 0.3, 0.5
    v = corner_speed_mps(o, a, lag)
    assert v * lag + v * v / (2 * a) == pytest.approx(o)   # lag distance + braking distance
    assert corner_speed_mps(o, a, 0.0) == pytest.approx(math.sqrt(2 * a * o))


def test_approach_speeds_stop_at_the_end_and_at_holds_and_keep_speed_when_straight() -> None:
    w = np.array([[0, 0, -1], [10, 0, -1], [20, 0, -1], [20, 10, -1], [10, 10, -1]], dtype=float)
    v = approach_speeds(w, 3.0, [0, 0, 0, 2.0, 0], 0.5, 2.0, 0.3)
    v_o = corner_speed_mps(0.5, 2.0, 0.3)
    assert v[0] == pytest.approx(v_o)      # first: incoming direction unknown
    assert v[1] == pytest.approx(3.0)      # straight on: no slowing
    assert v[2] == pytest.approx(v_o)      # 90 degrees: all of the speed is across the next leg
    assert v[3] == 0.0 and v[4] == 0.0     # a hold, the last waypoint


def test_approach_speed_of_a_shallow_turn_is_the_across_component() -> None:
    ang = math.radians(20.0)
    w = np.array([[0, 0, 0], [10, 0, 0], [10 + 10 * math.cos(ang), 10 * math.sin(ang), 0], [30, 10, 0]])
    v = approach_speeds(w, 5.0, 0.0, 0.5, 2.0, 0.3)
    v_o = corner_speed_mps(0.5, 2.0, 0.3)
    assert v[1] * math.sin(ang) == pytest.approx(v_o)


def _speeds(ref: np.ndarray, p: np.ndarray, dt: float) -> np.ndarray:
    pts = np.vstack([p, ref])
    return np.linalg.norm(np.diff(pts, axis=0), axis=1) / dt


def test_approach_reference_brakes_into_the_waypoint_and_stops_at_the_last() -> None:
    p = np.array([0.0, 0.0, -1.0])
    w = np.array([4.0, 0.0, -1.0])
    ref = reference_trajectory(p, w, 3.0, 40, 0.1, decelerate=False, hold=False, approach=(0.0, 2.0))
    along = ref[:, 0]
    assert np.all(np.diff(along) >= -1e-12)               # never back
    assert along.max() == pytest.approx(4.0)              # stops at the waypoint
    sp = _speeds(ref, p, 0.1)
    assert sp.max() <= 3.0 + 1e-9
    assert np.all(np.diff(sp) <= 2.0 * 0.1 + 1e-9)         # slows at most at a, never speeds up
    free = reference_trajectory(p, w, 3.0, 40, 0.1, decelerate=False, hold=False)
    assert free[-1, 0] == pytest.approx(12.0)             # (19) runs on through the waypoint


def test_approach_reference_passes_a_corner_at_the_corner_speed() -> None:
    p = np.array([0.0, 0.0, 0.0])
    w = np.array([10.0, 0.0, 0.0])
    ref = reference_trajectory(p, w, 3.0, 60, 0.1, decelerate=False, hold=False, approach=(1.0, 2.0))
    sp = _speeds(ref, p, 0.1)
    assert sp[:5] == pytest.approx(3.0)                    # cruising far from it
    beyond = ref[:, 0] > 10.0 + 1e-9
    assert beyond.any() and sp[beyond][1:] == pytest.approx(1.0)   # then on at the corner speed


def test_braking_perception_sees_what_the_vehicle_cannot_stop_before() -> None:
    wall = Polytope.box([13.0, -5.0, -3.0], [14.0, 5.0, 0.0], name="wall")   # 3 m ahead of N = 10
    wps = [[30.0, 0.0, -1.0]]
    p, v = np.array([10.0, 0.0, -1.0]), np.array([3.0, 0.0, 0.0])
    fixed = Guidance(GuidanceConfig(limits="vehicle"), wps, [wall])
    assert not fixed.step(p, v).avoiding                   # beta = 1.5 m < 3 m
    braking = Guidance(GuidanceConfig(limits="vehicle", perception_mode="braking", response_lag_s=0.3), wps,
                       [wall])
    cmd = braking.step(p, v)
    need = 3.0 * 0.3 + 3.0**2 / (2 * 0.5 * 4.0049) + 0.5   # lag + v^2 / 2a (half of ±4 N) + margin
    assert braking.perception_radius_m == pytest.approx(need, rel=1e-3)
    assert stopping_distance_m(3.0, braking.config) + 0.5 == pytest.approx(need, rel=1e-3)
    assert cmd.avoiding
    at_rest = Guidance(GuidanceConfig(limits="vehicle", perception_mode="braking"), wps, [wall])
    at_rest.step(p, np.zeros(3))
    assert at_rest.perception_radius_m == 1.5              # never below beta


def test_paper_config_flies_the_paper_formulas() -> None:
    """The defaults are untouched by the new options: same command as the literal (19)."""
    g = Guidance(GuidanceConfig(), [[10.0, 0.0, -1.0]])
    cmd = g.step([0.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    assert g.perception_radius_m == 1.5
    assert g.config.f_max_ned == (1.0, 1.0, -2.0)
    prob = g.last_problem
    assert prob is not None
    np.testing.assert_allclose(prob.y_ref[:, 0], 3.0 * 0.1 * np.arange(1, 21))  # (19)
    assert math.isfinite(cmd.thrust)


def test_approach_reference_speeds_up_from_the_vehicles_speed_at_most_at_a() -> None:
    p = np.array([0.0, 0.0, -1.0])
    w = np.array([20.0, 0.0, -1.0])
    ref = reference_trajectory(p, w, 3.0, 20, 0.1, decelerate=False, hold=False,
                               approach=(0.0, 2.0, 0.0, 0.0))          # at rest
    t = 0.1 * np.arange(1, 21)
    np.testing.assert_allclose(ref[:, 0], np.minimum(3.0 * t, 0.5 * 2.0 * t * t))
    moving = reference_trajectory(p, w, 3.0, 20, 0.1, decelerate=False, hold=False,
                                  approach=(0.0, 2.0, 0.0, 3.0))       # already at v-bar: (19)
    np.testing.assert_allclose(moving[:, 0], 3.0 * t)


def test_approach_lead_starts_the_braking_earlier_and_still_ends_at_the_waypoint() -> None:
    p = np.array([0.0, 0.0, 0.0])
    w = np.array([3.0, 0.0, 0.0])
    plain = reference_trajectory(p, w, 3.0, 30, 0.1, decelerate=False, hold=False, approach=(0.0, 2.0))
    led = reference_trajectory(p, w, 3.0, 30, 0.1, decelerate=False, hold=False, approach=(0.0, 2.0, 1.0))
    assert np.all(led[:, 0] <= plain[:, 0] + 1e-12)
    assert led[-1, 0] == pytest.approx(2.0)           # stops the lead short of the waypoint
    assert plain[-1, 0] == pytest.approx(3.0)
