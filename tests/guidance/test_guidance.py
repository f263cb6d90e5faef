"""Guidance.step end to end on the design model (8): semantics of the public API and a full flight."""

from __future__ import annotations

import numpy as np
import pytest

from mavguide import Guidance, GuidanceConfig, Polytope, SolverStatus
from mavguide.guidance.model import design_model
from mavguide.guidance.obstacles import distance

CFG = GuidanceConfig()
G_NED = np.array([0.0, 0.0, 9.81])
PAPER_WPS = np.array([(1, 1, -1), (12.5, 1, -1), (12.5, 13, -1), (1, 13, -1)], dtype=float)


def fly(g: Guidance, x0: np.ndarray, steps: int, stop_when_finished: bool = True):
    A, B, _ = design_model(g.config.sample_time_s)
    x = np.array(x0, dtype=float)
    cmds, xs = [], [x.copy()]
    for _ in range(steps):
        cmd = g.step(x[:3], x[3:])
        cmds.append(cmd)
        x = A @ x + B @ cmd.accel_ned
        xs.append(x.copy())
        if stop_when_finished and cmd.finished and np.linalg.norm(x[3:]) < 0.05:
            break
    return cmds, np.array(xs)


def test_hover_at_the_only_waypoint() -> None:
    w = np.array([[3.0, -2.0, -3.0]])
    g = Guidance(CFG, w, [])
    cmd = g.step(w[0], np.zeros(3))
    assert cmd.finished and g.finished and cmd.waypoint_index == 0
    assert cmd.solver_status == SolverStatus.FINISHED
    np.testing.assert_allclose(cmd.accel_ned, 0.0, atol=1e-6)             # u = 0 is hover (7)
    np.testing.assert_allclose(cmd.force_ned, [0.0, 0.0, -9.81], atol=1e-6)  # F = m (u - g)
    assert cmd.thrust == pytest.approx(CFG.hover_throttle, abs=1e-6)
    np.testing.assert_allclose(cmd.q_frd2ned, [1.0, 0.0, 0.0, 0.0], atol=1e-6)  # level, yaw 0
    assert not cmd.avoiding and cmd.constraint_violation == 0.0


def test_first_step_has_zero_dx_and_u_prev_then_uses_the_last_command() -> None:
    g = Guidance(CFG, PAPER_WPS, [])
    assert g.last_problem is None and np.all(g.u_prev_ned == 0.0)
    p0, v0 = np.array([1.0, 1.0, -1.0]), np.array([0.5, 0.0, 0.0])
    c0 = g.step(p0, v0)
    prob = g.last_problem
    assert prob is not None
    np.testing.assert_array_equal(prob.z[:6], 0.0)          # dx_0 = 0
    np.testing.assert_array_equal(prob.z[6:], p0)
    np.testing.assert_array_equal(prob.u_prev, 0.0)         # u_{-1} = 0
    np.testing.assert_allclose(c0.force_ned, CFG.mass_kg * (c0.accel_ned - G_NED))
    p1, v1 = np.array([1.06, 1.0, -1.0]), np.array([0.6, 0.01, 0.0])
    g.step(p1, v1)
    prob = g.last_problem
    np.testing.assert_allclose(prob.z[:3], p1 - p0)
    np.testing.assert_allclose(prob.z[3:6], v1 - v0)
    np.testing.assert_allclose(prob.u_prev, c0.accel_ned)   # u_{k-1} is the previous u*


def test_paper_mission_with_corner_obstacles_on_the_design_model() -> None:
    obstacles = [Polytope.box((10.0, 2.5, -3.0), (11.5, 4.0, 0.0)),
                 Polytope.prism([(11.5, 10.0), (11.5, 11.5), (10.0, 11.5)], -3.0, 0.0)]
    g = Guidance(CFG, PAPER_WPS, obstacles)
    cmds, xs = fly(g, np.array([1.0, 1.0, -1.0, 0, 0, 0]), 600)
    assert cmds[-1].finished and g.finished and g.waypoint_index == 3
    assert np.linalg.norm(xs[-1, :3] - PAPER_WPS[3]) < CFG.radius_m
    idx = [c.waypoint_index for c in cmds]
    assert idx == sorted(idx) and set(idx) == {1, 2, 3}     # starts in w1's ball: switches at once
    assert any(c.avoiding for c in cmds)
    # never inside an obstacle, inputs always in the box (7), speed at most about v-bar
    assert min(distance(o, x[:3]) for o in obstacles for x in xs) > 0.0
    u = np.array([c.accel_ned for c in cmds])
    assert np.all(u >= np.array([-1, -1, -10.19]) - 1e-6) and np.all(u <= np.array([1, 1, 7.81]) + 1e-6)
    assert np.max(np.linalg.norm(xs[:, 3:], axis=1)) < 1.2 * CFG.speed_mps
    assert all(np.all(np.isfinite(c.q_frd2ned)) and 0.0 <= c.thrust <= 1.0 for c in cmds)
    # finished latches: keep stepping, keep hovering at w4
    for _ in range(20):
        cmd = g.step(xs[-1, :3], xs[-1, 3:])
        assert cmd.finished and cmd.waypoint_index == 3


def test_avoiding_means_an_obstacle_is_perceived() -> None:
    box = Polytope.box((5.0, 2.0, -3.0), (6.0, 3.0, 0.0))      # 1 m beside the leg at E = 1
    g = Guidance(CFG, PAPER_WPS, [box])
    far = g.step([1.0, 1.0, -1.0], [0.0, 0.0, 0.0])
    near = g.step([5.5, 1.0, -1.0], [0.0, 0.0, 0.0])          # 1.0 m <= beta = 1.5 m
    assert not far.avoiding and near.avoiding
    off = Guidance(CFG.model_copy(update={"perception_m": 0.0}), PAPER_WPS, [box])
    assert not off.step([5.5, 1.0, -1.0], [0.0, 0.0, 0.0]).avoiding


def test_non_finite_sample_brakes_and_recovers() -> None:
    g = Guidance(CFG, PAPER_WPS, [])
    g.step([1.0, 1.0, -1.0], [0.0, 0.0, 0.0])
    cmd = g.step([np.nan, 1.0, -1.0], [2.0, 0.0, 0.0])
    assert cmd.solver_status == SolverStatus.BRAKING
    np.testing.assert_allclose(cmd.accel_ned, [-1.0, 0.0, 0.0])   # clip(-v / 1 s) by hand
    assert np.all(np.isfinite(cmd.q_frd2ned)) and np.isfinite(cmd.thrust)
    cmd = g.step([1.2, 1.0, -1.0], [1.0, 0.0, 0.0])
    assert cmd.solver_status != SolverStatus.BRAKING
    np.testing.assert_array_equal(g.last_problem.z[:6], 0.0)       # restarts with dx = 0


def test_after_a_non_finite_sample_u_prev_is_the_braking_command_sent() -> None:
    """u_{k-1} of (32) is the input last applied: after a non-finite sample that is the braking
    command the vehicle was sent, not 0 (hover), so the next increment starts from it."""
    g = Guidance(CFG, PAPER_WPS, [])
    g.step([1.0, 1.0, -1.0], [0.0, 0.0, 0.0])
    brake = g.step([np.nan, 1.0, -1.0], [2.0, 0.0, 0.0])
    np.testing.assert_allclose(g.u_prev_ned, brake.accel_ned)
    g.step([1.2, 1.0, -1.0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(g.last_problem.u_prev, brake.accel_ned)


def test_solver_failure_brakes_within_limits() -> None:
    g = Guidance(CFG.model_copy(update={"qp_max_iter": 1}), PAPER_WPS, [])
    # below the position box (D = 5.5 > 5) and sinking: only a softened PIQP solve can answer
    cmd = g.step([5.0, 1.0, 5.5], [3.0, 0.0, 0.5])
    assert cmd.solver_status == SolverStatus.BRAKING
    np.testing.assert_allclose(cmd.accel_ned, [-1.0, 0.0, -0.5], atol=1e-6)   # clip(-v / 1 s)


def test_hold_time_and_per_waypoint_speed() -> None:
    wps = np.array([(0.0, 0.0, -1.0), (4.0, 0.0, -1.0)])
    g = Guidance(CFG, wps, [], hold_s=[0.5, 0.0], speed_mps=[1.0, 1.0])
    cmds, xs = fly(g, np.array([0.0, 0.0, -1.0, 0, 0, 0]), 400)
    idx = [c.waypoint_index for c in cmds]
    assert idx[:5] == [0] * 5 and idx[5] == 1          # 0.5 s = 5 steps of hold at w1 (at T = 0.1 s)
    assert cmds[-1].finished
    assert np.max(np.linalg.norm(xs[:, 3:], axis=1)) < 1.2                     # v-bar = 1 m/s


@pytest.mark.parametrize("kwargs, match", [
    ({"waypoints_ned": np.zeros((0, 3))}, "waypoints_ned"),
    ({"waypoints_ned": np.zeros((2, 2))}, "waypoints_ned"),
    ({"radius_m": [0.5]}, "radius_m"),
    ({"speed_mps": -1.0}, "speed_mps"),
    ({"hold_s": [np.nan, 0.0, 0.0, 0.0]}, "hold_s"),
])
def test_bad_construction_arguments_are_named(kwargs, match) -> None:
    args = {"waypoints_ned": PAPER_WPS} | kwargs
    with pytest.raises(ValueError, match=match):
        Guidance(CFG, args.pop("waypoints_ned"), [], **args)


def test_reference_modes_both_finish_the_mission() -> None:
    for mode in ("paper", "hold_at_waypoint"):
        g = Guidance(CFG.model_copy(update={"reference_mode": mode}), PAPER_WPS,
                     [Polytope.box((10.0, 2.5, -3.0), (11.5, 4.0, 0.0))])
        cmds, _ = fly(g, np.array([1.0, 1.0, -1.0, 0, 0, 0]), 600)
        assert cmds[-1].finished, mode


def test_random_and_extreme_samples_never_raise_and_respect_the_input_box() -> None:
    rng = np.random.default_rng(11)
    obstacles = [Polytope.box((10.0, 2.5, -3.0), (11.5, 4.0, 0.0)),
                 Polytope.prism([(11.5, 10.0), (11.5, 11.5), (10.0, 11.5)], -3.0, 0.0)]
    g = Guidance(CFG, PAPER_WPS, obstacles)
    u_lo, u_hi = np.array([-1, -1, -10.19]), np.array([1, 1, 7.81])
    for k in range(150):
        scale = [1.0, 10.0, 1e3][k % 3]           # inside the box, far outside it, absurdly far
        p = rng.normal(size=3) * scale + np.array([6.0, 6.0, -1.0])
        if k % 7 == 0:
            p = np.array([10.7, 3.2, -1.0]) + rng.normal(size=3) * 0.2    # inside an obstacle
        v = rng.normal(size=3) * [1.0, 5.0, 50.0][k % 3]
        cmd = g.step(p, v)
        assert np.all(np.isfinite(cmd.accel_ned)) and np.all(np.isfinite(cmd.q_frd2ned))
        assert np.isfinite(cmd.thrust) and np.isfinite(cmd.constraint_violation)
        assert np.all(cmd.accel_ned >= u_lo - 1e-6) and np.all(cmd.accel_ned <= u_hi + 1e-6)
        assert cmd.solver_status in set(SolverStatus)


def test_literal_reference_stalls_short_of_the_waypoint_hold_mode_does_not() -> None:
    """(20) runs back after t = 2d/v; for a slow vehicle the reference's mean displacement over the
    horizon, v N T / 2 - v^2 (N T)^2 / (12 d), vanishes at d = v N T / 6 = 1 m (by hand), outside
    lambda = 0.5 m: with an obstacle perceived the literal form parks there, the held one does not."""
    wall = [Polytope.box((6.0, 1.0, -3.0), (11.0, 2.0, 0.0))]
    ends = {}
    for mode in ("paper", "hold_at_waypoint"):
        g = Guidance(CFG.model_copy(update={"reference_mode": mode}), [(10.0, 0.0, -1.0)], wall)
        cmds, xs = fly(g, np.array([8.5, 0.0, -1.0, 0, 0, 0]), 300)
        assert all(c.avoiding for c in cmds)
        ends[mode] = (cmds[-1].finished, float(np.linalg.norm(xs[-1, :3] - [10.0, 0.0, -1.0])))
    assert not ends["paper"][0] and 0.7 < ends["paper"][1] < 1.3
    assert ends["hold_at_waypoint"][0]


def _fly_with_offset(cfg: GuidanceConfig, offset_ned: tuple[float, float, float], at_step: int,
                     steps: int) -> tuple[Guidance, list, np.ndarray]:
    """The paper's first leg on the design model; from ``at_step`` on the REPORTED position carries
    ``offset_ned`` (an EKF reset after a GPS glitch: the vehicle itself does not move)."""
    A, B, _ = design_model(cfg.sample_time_s)
    g = Guidance(cfg, PAPER_WPS, [])
    x = np.array([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])
    cmds, xs = [], []
    for k in range(steps):
        off = np.asarray(offset_ned) if k >= at_step else np.zeros(3)
        xs.append(x.copy())
        cmds.append(g.step(x[:3] + off, x[3:]))
        x = A @ x + B @ cmds[-1].accel_ned
    return g, cmds, np.array(xs)


def test_a_position_jump_is_not_taken_for_a_velocity() -> None:
    """A 1.2 m upward jump of the estimate at 3 m/s on the first leg: (10) alone would read it as a
    12 m/s climb and command the thrust box's hardest descent (u_z = g - 2 N / 1 kg = 7.81 m/s^2)."""
    k_jump, off = 30, (0.0, 0.0, -1.2)
    raw, raw_cmds, _ = _fly_with_offset(CFG.model_copy(update={"position_jump_m": None}), off, k_jump, 45)
    assert raw.position_jumps == 0
    assert max(c.accel_ned[2] for c in raw_cmds[k_jump:]) > 7.8          # the violent answer
    g, cmds, xs = _fly_with_offset(CFG, off, k_jump, 45)
    assert g.position_jumps == 1 and g.last_jump_m == pytest.approx(1.2, abs=0.1)
    # after the jump the vertical command stays that of a gentle correction (< 1 m/s^2) ...
    assert max(abs(c.accel_ned[2]) for c in cmds[k_jump:]) < 1.0
    # ... and the tilt stays what the leg needed before the jump (the horizontal command is unchanged
    # in size: the references (19) start at the new estimate)
    before = max(np.linalg.norm(c.accel_ned[:2]) for c in cmds[k_jump - 10:k_jump])
    assert max(np.linalg.norm(c.accel_ned[:2]) for c in cmds[k_jump:]) <= before + 1e-6


def test_position_jump_step_uses_the_velocity_displacement_then_raw_dx_again() -> None:
    g = Guidance(CFG, PAPER_WPS, [])
    p0, v0 = np.array([2.0, 1.0, -1.0]), np.array([3.0, 0.0, 0.0])
    g.step(p0, v0)
    p1, v1 = np.array([2.3, 4.0, -1.0]), np.array([3.0, 0.2, 0.0])   # 3 m east in one sample at 3 m/s N
    g.step(p1, v1)
    assert g.position_jumps == 1
    # T (v0 + v1) / 2 = 0.1 * (3, 0.1, 0) by hand; the velocity part stays v1 - v0
    np.testing.assert_allclose(g.last_problem.z[:3], [0.3, 0.01, 0.0])
    np.testing.assert_allclose(g.last_problem.z[3:6], [0.0, 0.2, 0.0])
    np.testing.assert_allclose(g.last_problem.z[6:], p1)
    p2, v2 = np.array([2.6, 4.02, -1.0]), np.array([3.0, 0.2, 0.0])
    g.step(p2, v2)
    assert g.position_jumps == 1
    np.testing.assert_allclose(g.last_problem.z[:3], p2 - p1)


def test_the_jump_bound_does_not_change_a_normal_flight() -> None:
    """The paper mission with the corner obstacles: the default bound never fires, and the commands
    are those of the detector switched off."""
    obstacles = [Polytope.box((10.0, 2.5, -3.0), (11.5, 4.0, 0.0)),
                 Polytope.prism([(11.5, 10.0), (11.5, 11.5), (10.0, 11.5)], -3.0, 0.0)]
    on = Guidance(CFG, PAPER_WPS, obstacles)
    off = Guidance(CFG.model_copy(update={"position_jump_m": None}), PAPER_WPS, obstacles)
    c_on, _ = fly(on, np.array([1.0, 1.0, -1.0, 0, 0, 0]), 600)
    c_off, _ = fly(off, np.array([1.0, 1.0, -1.0, 0, 0, 0]), 600)
    assert on.position_jumps == 0 and len(c_on) == len(c_off)
    np.testing.assert_allclose([c.accel_ned for c in c_on], [c.accel_ned for c in c_off], atol=1e-9)


def test_resume_takes_the_next_step_as_a_first_step() -> None:
    g = Guidance(CFG, PAPER_WPS, [])
    g.step([1.0, 1.0, -1.0], [0.0, 0.0, 0.0])
    g.step([1.15, 1.0, -1.0], [3.0, 0.0, 0.0])                # on the first leg, w1 reached
    assert g.waypoint_index == 1
    g.resume()                                                 # e.g. after a failsafe the pilot undid
    p, v = np.array([6.0, 1.5, -3.0]), np.array([0.0, 0.0, 0.5])   # seconds later, elsewhere
    g.step(p, v)
    assert g.position_jumps == 0 and g.waypoint_index == 1
    np.testing.assert_array_equal(g.last_problem.z[:6], 0.0)   # dx = 0, as on the first step
    np.testing.assert_array_equal(g.last_problem.u_prev, 0.0)  # u_{k-1} = 0 (hover)
    np.testing.assert_array_equal(g.last_problem.z[6:], p)


def test_a_clipped_command_does_not_wind_up_u_prev() -> None:
    """Anti-windup: with a 2 deg tilt limit tighter than the thrust box's 35 deg, a far waypoint asks
    for more lateral acceleration than the vehicle gets, g tan(2 deg) = 0.34 m/s^2,
    and u_{k-1} follows what was commanded, not u*."""
    cfg = GuidanceConfig(tilt_max_deg=2.0)
    g = Guidance(cfg, np.array([[40.0, 0.0, -1.0]]), [])
    x = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    A, B, _ = design_model(cfg.sample_time_s)
    for _ in range(30):
        cmd = g.step(x[:3], x[3:])
        x = A @ x + B @ cmd.accel_ned
    # tilt limited with the altitude first: the vertical force is kept and the horizontal one is
    # cut to F_up tan(2 deg), so the achieved u (7) is (g tan 2 deg, 0, u*_z) along the North leg
    up = cfg.mass_kg * (9.81 - float(cmd.accel_ned[2]))
    achieved = np.array([up * np.tan(np.radians(2.0)) / cfg.mass_kg, 0.0, float(cmd.accel_ned[2])])
    assert cmd.clipped
    assert float(cmd.accel_ned[0]) > achieved[0] + 0.05                # u* asks for more than it gets
    np.testing.assert_allclose(g.u_prev_ned, achieved, atol=1e-9)      # ... but u_{k-1} is what it got


def test_within_the_limits_u_prev_is_u_star() -> None:
    g = Guidance(CFG, PAPER_WPS, [])
    cmd = g.step(np.zeros(3), np.zeros(3))
    assert not cmd.clipped
    np.testing.assert_allclose(g.u_prev_ned, cmd.accel_ned, atol=0.0)


def test_set_hover_throttle_scales_the_thrust_from_the_next_step() -> None:
    w = np.array([[0.0, 0.0, -1.0]])
    g = Guidance(CFG, w, [])
    assert g.step(w[0], np.zeros(3)).thrust == pytest.approx(CFG.hover_throttle, abs=1e-6)
    g.set_hover_throttle(0.369)
    assert g.step(w[0], np.zeros(3)).thrust == pytest.approx(0.369, abs=1e-6)   # hover: t = t_hover
    with pytest.raises(ValueError):
        g.set_hover_throttle(1.5)


@pytest.mark.parametrize("layout", ["corners", "slanted"])
def test_the_face_data_a_lap_needs_is_built_before_flight_not_in_it(layout: str) -> None:
    """A new Guidance builds the face data (18) its legs can give before the first step (the slanted
    bench's first leg has a diamond with no face holding both waypoints: each of its faces, the
    position-dependent fallback, is prepared): flying a lap from w1 builds no face set, and the lap is
    flown as by a Guidance whose caches were empty (same commands)."""
    import mavguide.guidance.obstacles as obstacles_module
    import mavguide.guidance.qp as qp_module
    from mavguide.bench import OBSTACLE_SETS, PAPER_WAYPOINTS_NED

    qp_module._FACE_CACHES.clear()
    obstacles_module._TUPLE_CACHE.clear()
    cfg = GuidanceConfig()
    obs = OBSTACLE_SETS[layout]()
    g = Guidance(cfg, PAPER_WAYPOINTS_NED, obs)
    before = g.qp.face_sets_built
    workspaces = set(g.qp._daqp_work)
    assert before > 0
    x0 = np.concatenate([PAPER_WAYPOINTS_NED[0], np.zeros(3)])
    cmds = fly(g, x0, 400)[0]
    assert g.finished and any(c.avoiding for c in cmds)
    assert g.qp.face_sets_built == before            # nothing built in flight
    assert set(g.qp._daqp_work) == workspaces        # no DAQP set up in flight either
    # the same lap with the prepared data thrown away: built in flight, the same commands
    qp_module._FACE_CACHES.clear()
    obstacles_module._TUPLE_CACHE.clear()
    cold = Guidance(cfg, PAPER_WAYPOINTS_NED, obs)
    cold._qp._faces.clear()
    cold._obstacle_set = obstacles_module.ObstacleSet(tuple(obs))
    cmds_cold = fly(cold, x0, 400)[0]
    assert cold.qp.face_sets_built > 0
    assert len(cmds_cold) == len(cmds)
    for a, b in zip(cmds, cmds_cold, strict=True):
        np.testing.assert_array_equal(a.accel_ned, b.accel_ned)


def test_guidances_given_the_same_polytopes_share_their_obstacle_set_and_face_data() -> None:
    """Another Guidance with the same polytopes and configuration (a campaign's next run, the daemon's
    next mission) reuses the stacked obstacles and the face data; other polytopes or another position
    box do not."""
    from mavguide.bench import PAPER_WAYPOINTS_NED, slanted_obstacles

    cfg = GuidanceConfig()
    obs = slanted_obstacles()
    a, b = Guidance(cfg, PAPER_WAYPOINTS_NED, obs), Guidance(cfg, PAPER_WAYPOINTS_NED, list(obs))
    assert a._obstacle_set is b._obstacle_set and a.qp._faces is b.qp._faces
    assert b.qp.face_sets_built == 0
    c = Guidance(cfg, PAPER_WAYPOINTS_NED, slanted_obstacles())          # equal, not the same objects
    assert c._obstacle_set is not a._obstacle_set
    other_box = GuidanceConfig(r_max_ned=(40.0, 40.0, 5.0))
    assert Guidance(other_box, PAPER_WAYPOINTS_NED, obs).qp._faces is not a.qp._faces


def test_a_long_mission_among_many_obstacles_prepares_a_bounded_number_of_face_sets() -> None:
    """30 obstacles and a 12-waypoint zigzag through them: at most _PREPARED_FACE_SETS face sets are
    built before flight, and the face-set cache (which keeps twice as many) holds them all."""
    import mavguide.guidance.guidance as guidance_module
    import mavguide.guidance.obstacles as obstacles_module
    import mavguide.guidance.qp as qp_module
    from mavguide.bench import detour_layout

    qp_module._FACE_CACHES.clear()
    obstacles_module._TUPLE_CACHE.clear()
    wps = np.array([(2.0 + 26.0 * (i % 2), 2.0 + 2.3 * i, -2.0) for i in range(12)])
    g = Guidance(GuidanceConfig(), wps, detour_layout(1, 30))
    prepared = g.qp.face_sets_built
    assert 0 < prepared <= guidance_module._PREPARED_FACE_SETS
    assert prepared <= qp_module._FACE_CACHE // 2
    assert len(g.qp._faces) == prepared
