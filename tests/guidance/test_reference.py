"""Reference (19)-(22) and waypoint commutation (24); expectations by hand from the kinematics."""

import numpy as np
import pytest

from mavguide.guidance.reference import WaypointSwitcher, reference_trajectory

T = 0.1
N = 20


def test_free_flight_reference_is_constant_speed_towards_the_waypoint():
    p = np.array([1.0, 1.0, -1.0])
    w = np.array([1.0 + 30.0, 1.0 + 40.0, -1.0])           # 50 m away along (0.6, 0.8, 0)
    ref = reference_trajectory(p, w, 3.0, N, T, decelerate=False, hold=False)
    assert ref.shape == (N, 3)
    # (19): y_i = p + n v i T, so every step moves 0.3 m along n
    expected = p + np.outer(np.arange(1, N + 1) * 0.3, [0.6, 0.8, 0.0])
    np.testing.assert_allclose(ref, expected, atol=1e-12)


def test_decelerated_reference_literal_turns_back():
    # d = 1.5 m, v = 3 m/s: a = -9 / 3 = -3 m/s^2, s(t) = 3 t - 1.5 t^2, vertex s = 1.5 at t = 1 s
    p = np.zeros(3)
    w = np.array([0.0, 0.0, 1.5])
    ref = reference_trajectory(p, w, 3.0, N, T, decelerate=True, hold=False, mode="paper")
    s = ref[:, 2]
    np.testing.assert_allclose(ref[:, :2], 0.0, atol=1e-15)
    assert s[4] == pytest.approx(3 * 0.5 - 1.5 * 0.25)    # t = 0.5 s: 1.125 m
    assert s[9] == pytest.approx(1.5)                      # t = 1 s: at the waypoint
    assert s[19] == pytest.approx(0.0, abs=1e-12)          # t = 2 s: back at the start
    assert np.argmax(s) == 9


def test_decelerated_reference_hold_at_waypoint_stops_there():
    p = np.zeros(3)
    w = np.array([0.0, 0.0, 1.5])
    ref = reference_trajectory(p, w, 3.0, N, T, decelerate=True, hold=False, mode="hold_at_waypoint")
    assert ref[4, 2] == pytest.approx(1.125)
    np.testing.assert_allclose(ref[9:], np.tile(w, (N - 9, 1)), atol=1e-12)
    assert np.all(np.diff(ref[:, 2]) >= -1e-15)            # never turns back


def test_decelerated_reference_far_away_slows_down_linearly():
    # d = 45 m, v = 3: a = -0.1 m/s^2; speed between samples falls by a T per step
    p = np.array([0.0, 0.0, 0.0])
    w = np.array([45.0, 0.0, 0.0])
    for mode in ("paper", "hold_at_waypoint"):          # the vertex (t = 30 s) is beyond the horizon
        ref = reference_trajectory(p, w, 3.0, N, T, decelerate=True, hold=False, mode=mode)
        t = np.arange(1, N + 1) * T
        np.testing.assert_allclose(ref[:, 0], 3.0 * t - 0.05 * t**2, atol=1e-12)


def test_hold_and_zero_distance_give_the_waypoint():
    w = np.array([1.0, 2.0, -3.0])
    for dec in (False, True):
        ref = reference_trajectory([5.0, 5.0, 5.0], w, 3.0, N, T, decelerate=dec, hold=True)
        np.testing.assert_array_equal(ref, np.tile(w, (N, 1)))
        ref0 = reference_trajectory(w, w, 3.0, N, T, decelerate=dec, hold=False)
        assert np.all(np.isfinite(ref0))
        np.testing.assert_array_equal(ref0, np.tile(w, (N, 1)))


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="mode"):
        reference_trajectory([0, 0, 0], [1, 0, 0], 3.0, N, T, decelerate=True, hold=False, mode="x")
    with pytest.raises(ValueError, match="horizon"):
        reference_trajectory([0, 0, 0], [1, 0, 0], 3.0, 0, T, decelerate=False, hold=False)
    with pytest.raises(ValueError, match="speed"):
        reference_trajectory([0, 0, 0], [1, 0, 0], 0.0, N, T, decelerate=True, hold=False)


WPS = np.array([[1.0, 1.0, -1.0], [1.0, 9.0, -1.0], [9.0, 9.0, -1.0]])


def test_switches_inside_the_ball_and_records_the_previous_waypoint():
    sw = WaypointSwitcher(WPS, 0.5, 0)
    start = np.array([0.0, 0.0, 0.0])
    assert sw.update(start) == 0
    np.testing.assert_array_equal(sw.previous_ned, start)
    assert sw.update([1.0, 1.6, -1.0]) == 0          # 0.6 m away: outside lambda = 0.5
    assert sw.update([1.0, 1.5, -1.0]) == 1          # exactly on the ball: (24) is <=
    np.testing.assert_array_equal(sw.previous_ned, WPS[0])
    np.testing.assert_array_equal(sw.current_ned, WPS[1])
    assert not sw.finished and not sw.holding


def test_at_most_one_switch_per_update():
    sw = WaypointSwitcher([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [5.0, 0.0, 0.0]], 0.5, 0)
    assert sw.update([0.05, 0.0, 0.0]) == 1   # inside both first balls: one switch only
    assert sw.update([0.05, 0.0, 0.0]) == 2


def test_finished_latches_at_the_last_waypoint():
    sw = WaypointSwitcher(WPS, 0.5, 0)
    for w in WPS:
        sw.update(w)
    assert sw.index == 2 and sw.finished and not sw.holding
    sw.update([100.0, 100.0, 100.0])                 # blown away: still finished, still the last one
    assert sw.finished and sw.index == 2


def test_per_waypoint_radius():
    sw = WaypointSwitcher(WPS, [2.0, 0.1, 0.5], 0)
    assert sw.update([1.0, 2.9, -1.0]) == 1          # 1.9 m from w0, radius 2
    assert sw.update([1.0, 8.8, -1.0]) == 1          # 0.2 m from w1, radius 0.1
    assert sw.update([1.0, 8.95, -1.0]) == 2


def test_hold_counts_update_calls():
    sw = WaypointSwitcher(WPS, 0.5, [3, 0, 0])
    sw.update([0.0, 0.0, 0.0])
    states = []
    for _ in range(5):
        idx = sw.update(WPS[0])
        states.append((idx, sw.holding))
    # the reaching call and 2 more hold (3 in all), the 4th switches
    assert states == [(0, True), (0, True), (0, True), (1, False), (1, False)]
    np.testing.assert_array_equal(sw.previous_ned, WPS[0])


def test_hold_continues_even_if_the_vehicle_drifts():
    sw = WaypointSwitcher(WPS, 0.5, [2, 0, 0])
    sw.update(WPS[0])
    assert sw.holding
    assert sw.update([5.0, 5.0, 5.0]) == 0 and sw.holding
    assert sw.update([5.0, 5.0, 5.0]) == 1 and not sw.holding


def test_single_waypoint_mission():
    sw = WaypointSwitcher([[1.0, 2.0, 3.0]], 0.5, 10)
    assert sw.update([0.0, 0.0, 0.0]) == 0 and not sw.finished
    assert sw.update([1.0, 2.0, 3.2]) == 0 and sw.finished and not sw.holding


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"waypoints_ned": np.zeros((0, 3)), "radius_m": 0.5, "hold_steps": 0}, "waypoints"),
        ({"waypoints_ned": np.zeros((2, 2)), "radius_m": 0.5, "hold_steps": 0}, "waypoints"),
        ({"waypoints_ned": [[np.nan, 0, 0]], "radius_m": 0.5, "hold_steps": 0}, "finite"),
        ({"waypoints_ned": WPS, "radius_m": [0.5, 0.0, 0.5], "hold_steps": 0}, "radius"),
        ({"waypoints_ned": WPS, "radius_m": 0.5, "hold_steps": [1.5, 0, 0]}, "hold_steps"),
        ({"waypoints_ned": WPS, "radius_m": 0.5, "hold_steps": -1}, "hold_steps"),
    ],
)
def test_switcher_refuses_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WaypointSwitcher(**kwargs)


def test_literal_deceleration_runs_far_back_when_close_and_hold_mode_does_not():
    # d = 0.5 m (lambda), v = 3: a = -9 m/s^2, s(2 s) = 3 * 2 - 4.5 * 4 = -12 m
    p = np.zeros(3)
    w = np.array([0.5, 0.0, 0.0])
    lit = reference_trajectory(p, w, 3.0, N, T, decelerate=True, hold=False, mode="paper")
    assert lit[-1, 0] == pytest.approx(-12.0)
    held = reference_trajectory(p, w, 3.0, N, T, decelerate=True, hold=False, mode="hold_at_waypoint")
    assert held[:, 0].min() > 0.0 and held[-1, 0] == pytest.approx(0.5)
