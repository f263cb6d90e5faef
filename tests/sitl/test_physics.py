"""SITL physics against hand-derived facts (numbers computed here from physics, not from the code)."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import numpy as np
import pytest

from sitl.attitude_control import ARDUCOPTER_LIKE, PAPER, mix_plus, rpy_from_quat
from sitl.params import VehicleParams, nominal_params, params_for_seed, sitl_params
from sitl.physics import Quad, QuadBatch
from sitl.world import Disturbance

G = 9.81
QuadFactory = Callable[..., Quad]
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
NOMINAL_KF = 0.5 * (2.09e-5 + 4.17e-5)
FULL_THRUST = 2.5 * 1.0 * G  # N, at throttle 1 with the nominal k_f


@pytest.fixture(params=[True, False], ids=["scalar", "numpy"])
def make_quad(request: pytest.FixtureRequest) -> QuadFactory:
    """Every single-vehicle test runs on both step implementations (plain floats and numpy)."""
    return functools.partial(Quad, scalar_path=request.param)


def q_axis(axis: int, angle_rad: float) -> np.ndarray:
    """Rotation by angle about body axis 0 (roll), 1 (pitch) or 2 (yaw), written out by hand."""
    q = np.zeros(4)
    q[0] = math.cos(angle_rad / 2)
    q[1 + axis] = math.sin(angle_rad / 2)
    return q


def no_drag() -> VehicleParams:
    return dataclasses.replace(nominal_params(), drag_n_per_mps=0.0, drag_vertical_n_per_mps=0.0)


# -- hover and free fall -------------------------------------------------------------------------------

def test_nominal_vehicle_hovers_at_throttle_0_4(make_quad: QuadFactory) -> None:
    quad = make_quad(p0_ned=[1.0, 2.0, -10.0], throttle0=0.4)
    quad.run(5.0, LEVEL, 0.4)
    np.testing.assert_allclose(quad.p_ned, [1.0, 2.0, -10.0], atol=1e-9)
    np.testing.assert_allclose(quad.v_ned, 0.0, atol=1e-9)
    assert quad.batch.thrust_n[0] == pytest.approx(G, rel=1e-12)  # 0.4 * 2.5 m g
    assert not quad.landed


def test_drawn_kf_hovers_at_the_throttle_derived_by_hand(make_quad: QuadFactory) -> None:
    kf = 2.5e-5
    hover = 0.4 * NOMINAL_KF / kf  # ESC assumes the nominal k_f: thrust = t * 2.5 m g * kf / kf_nom
    p = dataclasses.replace(nominal_params(), kf=kf)
    quad = make_quad(p, p0_ned=[0.0, 0.0, -10.0], throttle0=hover)
    quad.run(5.0, LEVEL, hover)
    np.testing.assert_allclose(quad.p_ned, [0.0, 0.0, -10.0], atol=1e-9)
    # At the nominal 0.4 the weaker vehicle sinks: a_D = g - 0.4 * 2.5 g * kf / kf_nom at first.
    sinking = make_quad(p, p0_ned=[0.0, 0.0, -10.0], throttle0=0.4)
    sinking.step(LEVEL, 0.4)
    assert sinking.accel_ned[2] == pytest.approx(G - 0.4 * FULL_THRUST * kf / NOMINAL_KF, rel=1e-9)


def test_free_fall_at_zero_throttle_is_g(make_quad: QuadFactory) -> None:
    quad = make_quad(no_drag(), p0_ned=[0.0, 0.0, -100.0])
    quad.step(LEVEL, 0.0)
    np.testing.assert_allclose(quad.accel_ned, [0.0, 0.0, G], atol=1e-12)
    np.testing.assert_allclose(quad.specific_force_frd, 0.0, atol=1e-12)  # an IMU reads 0 in free fall
    quad.run(1.0 - quad.dt_s, LEVEL, 0.0)
    assert quad.v_ned[2] == pytest.approx(G, rel=1e-9)
    assert quad.p_ned[2] == pytest.approx(-100.0 + 0.5 * G, abs=0.02)  # 1/2 g t^2 (Euler: +g dt t / 2)


def test_free_fall_with_drag_follows_the_closed_form(make_quad: QuadFactory) -> None:
    c = nominal_params().drag_vertical_n_per_mps
    quad = make_quad(p0_ned=[0.0, 0.0, -100.0])
    quad.run(2.0, LEVEL, 0.0)
    expected = G / c * (1.0 - math.exp(-c * 2.0))  # m v' = m g - c v, m = 1
    assert quad.v_ned[2] == pytest.approx(expected, abs=0.01)


# -- rotors, mixer, torque directions -------------------------------------------------------------

# For each rotor (front, right, back, left) made faster: sign of (roll, pitch, yaw) torque in FRD.
# Front up -> nose up (+pitch); right up -> right side lifts -> roll left (-roll); front/back spin
# clockwise seen from above, so their drag torque pushes the body anticlockwise: -yaw; right/left +yaw.
ROTOR_TORQUE_SIGNS = np.array([[0, 1, -1], [-1, 0, 1], [0, -1, -1], [1, 0, 1]])


def test_speeding_up_one_rotor_gives_the_expected_torque() -> None:
    p = dataclasses.replace(nominal_params(), motor_tau_s=1e9)  # rotor speeds stay where we put them
    batch = QuadBatch([p] * 4, p0_ned=[0.0, 0.0, -10.0], throttle0=0.4)
    w_h = math.sqrt(G / 4 / p.kf)  # hover rotor speed
    dw = 50.0
    omega = np.full((4, 4), w_h) + dw * np.eye(4)
    batch.omega_radps = omega
    batch.step(np.tile(LEVEL, (4, 1)), 0.4)
    d_sq = (w_h + dw) ** 2 - w_h**2
    expected = ROTOR_TORQUE_SIGNS * np.array([p.arm_m * p.kf * d_sq, p.arm_m * p.kf * d_sq, p.kt * d_sq])
    np.testing.assert_allclose(batch.torque_frd, expected, rtol=1e-6, atol=1e-9)
    # and the body starts turning that way: w = dt J^-1 tau (J nominal is diagonal)
    np.testing.assert_allclose(batch.w_frd, batch.dt_s * expected / np.array([0.02, 0.02, 0.03]), rtol=1e-6)


@pytest.mark.parametrize(("axis", "faster", "slower"), [
    (0, 3, 1),  # roll right: left rotor up, right rotor down
    (1, 0, 2),  # pitch up: front up, back down
    (2, 1, 0),  # yaw right: the anticlockwise (right, left) rotors up, clockwise (front, back) down
])
def test_attitude_target_drives_the_right_rotors(
    axis: int, faster: int, slower: int, make_quad: QuadFactory
) -> None:
    quad = make_quad(p0_ned=[0.0, 0.0, -10.0], throttle0=0.4)
    quad.step(q_axis(axis, math.radians(10)), 0.4)
    w_h = math.sqrt(G / 4 / NOMINAL_KF)
    assert quad.omega_radps[faster] > w_h + 1.0
    assert quad.omega_radps[slower] < w_h - 1.0
    quad.run(0.05, q_axis(axis, math.radians(10)), 0.4)
    assert quad.w_frd[axis] > 0.1
    # the other axes barely move (the lag acts on omega, not omega^2, so the pair that splits
    # apart does not keep omega_a^2 + omega_b^2 exactly constant: a tiny cross-coupling)
    assert np.all(np.abs(np.delete(quad.w_frd, axis)) < 0.01 * quad.w_frd[axis])


def test_mixer_saturation_keeps_roll_sign_and_rotor_range() -> None:
    rotor_max = FULL_THRUST / 4
    yaw_m = 7.5e-7 / NOMINAL_KF
    # an impossible roll torque at hover: rotors stay in [0, max], left at max, right at 0
    f = mix_plus(np.array([G]), np.array([[50.0, 0.0, 0.0]]), 0.2, yaw_m, rotor_max)[0]
    assert f.min() >= 0.0 and f.max() <= rotor_max
    assert f[3] == pytest.approx(rotor_max) and f[1] == pytest.approx(0.0)
    # a huge yaw torque at hover: yaw gets only the room around the hover collective (lowest priority)
    f = mix_plus(np.array([G]), np.array([[0.0, 0.0, 5.0]]), 0.2, yaw_m, rotor_max)[0]
    assert f.sum() == pytest.approx(G)
    np.testing.assert_allclose(f, [0.0, G / 2, 0.0, G / 2], atol=1e-12)
    # unsaturated: exact inverse of tau = (l (F3 - F1), l (F0 - F2), yaw_m (F1 + F3 - F0 - F2))
    tau = np.array([0.1, -0.05, 0.02])
    f = mix_plus(np.array([G]), tau[None, :], 0.2, yaw_m, rotor_max)[0]
    assert f.sum() == pytest.approx(G)
    achieved = [0.2 * (f[3] - f[1]), 0.2 * (f[0] - f[2]), yaw_m * (f[1] + f[3] - f[0] - f[2])]
    np.testing.assert_allclose(achieved, tau, rtol=1e-12)


def test_mixer_on_random_demands_stays_in_range_and_keeps_directions() -> None:
    rng = np.random.default_rng(0)
    rotor_max = FULL_THRUST / 4
    yaw_m = 7.5e-7 / NOMINAL_KF
    n = 5000
    thrust = rng.uniform(-2.0, 30.0, n)
    tau = rng.normal(0.0, [0.5, 0.5, 0.1], (n, 3)) * rng.choice([0.01, 1.0], (n, 1))
    f = mix_plus(thrust, tau, 0.2, yaw_m, rotor_max)
    assert f.min() >= 0.0 and f.max() <= rotor_max
    got = np.stack([0.2 * (f[:, 3] - f[:, 1]), 0.2 * (f[:, 0] - f[:, 2]),
                    yaw_m * (f[:, 1] + f[:, 3] - f[:, 0] - f[:, 2])], axis=1)
    # never the wrong way round, never more than asked for
    assert np.all(got * tau >= -1e-12)
    assert np.all(np.abs(got) <= np.abs(tau) + 1e-12)
    # roll and pitch keep their ratio (scaled together)
    rp = np.abs(tau[:, 0]) > 1e-3
    np.testing.assert_allclose(got[rp, 1] * tau[rp, 0], got[rp, 0] * tau[rp, 1], atol=1e-12)
    # when the plain inverse fits, it is used exactly
    plain = thrust[:, None] / 4 + np.stack([tau[:, 1] / 0.4 - tau[:, 2] / (4 * yaw_m),
                                            -tau[:, 0] / 0.4 + tau[:, 2] / (4 * yaw_m),
                                            -tau[:, 1] / 0.4 - tau[:, 2] / (4 * yaw_m),
                                            tau[:, 0] / 0.4 + tau[:, 2] / (4 * yaw_m)], axis=1)
    fits = np.all((plain >= 0.0) & (plain <= rotor_max), axis=1)
    assert fits.sum() > 100
    np.testing.assert_allclose(f[fits], plain[fits], atol=1e-12)


def test_rotor_speed_never_exceeds_omega_max(make_quad: QuadFactory) -> None:
    p = dataclasses.replace(nominal_params(), omega_max_radps=300.0)  # below full-throttle 442.6 rad/s
    quad = make_quad(p)
    quad.run(1.0, LEVEL, 1.0)
    assert quad.omega_radps.max() == pytest.approx(300.0)
    full = make_quad()
    full.run(1.0, LEVEL, 1.0)
    np.testing.assert_allclose(full.omega_radps, math.sqrt(FULL_THRUST / 4 / NOMINAL_KF), rtol=1e-9)
    assert full.omega_radps.max() < 10000 * 2 * math.pi / 60


# -- attitude loop --------------------------------------------------------------------------------

def test_default_attitude_step_response_is_critically_damped_and_settles_in_0_7_s(
    make_quad: QuadFactory,
) -> None:
    step = math.radians(20)
    quad = make_quad(p0_ned=[0.0, 0.0, -50.0], throttle0=0.4)
    roll = []
    for _ in range(600):  # 1.2 s
        quad.step(q_axis(0, step), 0.4)
        roll.append(rpy_from_quat(quad.q_frd2ned)[0])
    t = quad.dt_s * np.arange(1, 601)
    # theta'' + 20 theta' + 100 theta = 100 step: 1 - (1 + 10 t) e^(-10 t); the 10 ms motor lag and
    # the 2 sin(e/2) error shift it by < 0.5 deg.
    ideal = step * (1 - (1 + 10 * t) * np.exp(-10 * t))
    assert np.max(np.abs(np.array(roll) - ideal)) < math.radians(0.5)
    settled = np.array(roll)[t >= 0.7]
    assert np.all(np.abs(settled - step) < 0.02 * step)
    assert max(roll) < 1.01 * step


def test_paper_gains_step_response_is_slower_and_settles_in_1_4_s(make_quad: QuadFactory) -> None:
    step = math.radians(20)
    quad = make_quad(gains=PAPER, p0_ned=[0.0, 0.0, -50.0], throttle0=0.4)
    pitch = []
    for _ in range(1000):  # 2 s
        quad.step(q_axis(1, step), 0.4)
        pitch.append(rpy_from_quat(quad.q_frd2ned)[1])
    t = quad.dt_s * np.arange(1, 1001)
    # theta'' + 8 theta' + 20 theta = 20 step, poles -4 +/- 2j: 1 - e^(-4t) (cos 2t + 2 sin 2t)
    ideal = step * (1 - np.exp(-4 * t) * (np.cos(2 * t) + 2 * np.sin(2 * t)))
    assert np.max(np.abs(np.array(pitch) - ideal)) < math.radians(0.5)
    p = np.array(pitch)
    assert np.all(np.abs(p[t >= 1.4] - step) < 0.02 * step)
    assert abs(p[np.searchsorted(t, 0.7)] - step) > 0.05 * step  # still far off where the default is done


def test_yaw_step_settles_despite_the_weak_yaw_authority(make_quad: QuadFactory) -> None:
    quad = make_quad(p0_ned=[0.0, 0.0, -50.0], throttle0=0.4)
    target = math.radians(45)
    quad.run(3.0, q_axis(2, target), 0.4)
    assert rpy_from_quat(quad.q_frd2ned)[2] == pytest.approx(target, abs=math.radians(0.5))
    # yaw is lowest priority: the collective was kept (what moves is the motor-lag transient only)
    assert abs(quad.p_ned[2] + 50.0) < 0.2


def test_drawn_vehicles_still_settle_with_the_nominal_tuning() -> None:
    # The autopilot assumes the nominal J; Table 1's J differs by up to +-35 % on the diagonal and
    # has products of inertia. A PD with that gain error stays stable and settles (slower or faster).
    n = 20
    batch = QuadBatch([params_for_seed(s) for s in range(n)], p0_ned=[0.0, 0.0, -50.0], throttle0=0.4)
    target = np.tile(q_axis(0, math.radians(20)), (n, 1))
    hover = np.array([p.hover_throttle for p in batch.params])
    batch.run(1.5, target, hover)
    rpy = rpy_from_quat(batch.q_frd2ned)
    np.testing.assert_allclose(rpy[:, 0], math.radians(20), atol=0.03 * math.radians(20))
    np.testing.assert_allclose(rpy[:, 1:], 0.0, atol=math.radians(0.5))
    np.testing.assert_allclose(batch.w_frd, 0.0, atol=0.02)


def test_attitude_error_takes_the_short_way_round(make_quad: QuadFactory) -> None:
    quad = make_quad(p0_ned=[0.0, 0.0, -50.0], throttle0=0.4)
    quad.run(0.1, q_axis(2, math.radians(200)), 0.4)  # 200 deg right = 160 deg left: turn left
    assert quad.w_frd[2] < -0.1
    # the same rotation with the quaternion's sign flipped (q and -q are one attitude)
    other = make_quad(p0_ned=[0.0, 0.0, -50.0], throttle0=0.4)
    other.run(0.1, -q_axis(2, math.radians(200)), 0.4)
    np.testing.assert_allclose(other.w_frd, quad.w_frd, atol=1e-12)


def test_euler_equation_conserves_momentum_and_energy_of_a_tumbling_body(make_quad: QuadFactory) -> None:
    # Rotors stopped and frozen (tau -> huge): a torque-free rigid body with a full J. Its angular
    # momentum in NED, R J w, and its energy w.J w / 2 are constant while w itself changes.
    J = np.array([[0.02, 0.004, -0.003], [0.004, 0.017, 0.002], [-0.003, 0.002, 0.031]])
    p = dataclasses.replace(nominal_params(), J_kgm2=J, motor_tau_s=1e9)
    quad = make_quad(p, dt_s=5e-4, p0_ned=[0.0, 0.0, -1000.0])
    w0 = np.array([3.0, -1.0, 2.0])
    quad.batch.w_frd = w0[None, :]

    def momentum_and_energy() -> tuple[np.ndarray, float]:
        from sitl.attitude_control import quat_to_rotmat
        w = quad.w_frd
        return quat_to_rotmat(quad.q_frd2ned) @ (J @ w), 0.5 * w @ J @ w

    L0, E0 = momentum_and_energy()
    quad.run(0.5, LEVEL, 0.0)
    L1, E1 = momentum_and_energy()
    np.testing.assert_allclose(L1, L0, rtol=2e-3, atol=1e-5)
    assert E1 == pytest.approx(E0, rel=2e-3)
    assert np.linalg.norm(quad.w_frd - w0) > 0.1  # the body rates did change (w x J w != 0)
    assert np.linalg.norm(quad.q_frd2ned) == pytest.approx(1.0, abs=1e-12)


def test_500_hz_agrees_with_a_four_times_finer_step(make_quad: QuadFactory) -> None:
    # The fixed 500 Hz step is accurate, not just stable: the same manoeuvre at 2 kHz lands within
    # a centimetre and a tenth of a degree after 2 s.
    def fly(dt: float) -> Quad:
        quad = make_quad(params_for_seed(9), dt_s=dt, p0_ned=[0.0, 0.0, -10.0], throttle0=0.45)
        quad.run(1.0, q_axis(0, math.radians(20)), 0.5)
        quad.run(1.0, q_axis(1, math.radians(-10)), 0.45)
        return quad

    coarse, fine = fly(1 / 500), fly(1 / 2000)
    np.testing.assert_allclose(coarse.p_ned, fine.p_ned, atol=0.01)
    np.testing.assert_allclose(rpy_from_quat(coarse.q_frd2ned), rpy_from_quat(fine.q_frd2ned),
                               atol=math.radians(0.1))


# -- drag -----------------------------------------------------------------------------------------

def test_climb_at_0_7_throttle_matches_the_closed_form_and_ardupilot_sitl(make_quad: QuadFactory) -> None:
    c = nominal_params().drag_vertical_n_per_mps
    quad = make_quad(throttle0=0.7)
    quad.run(3.0, LEVEL, 0.7)
    excess = 0.7 * FULL_THRUST - G  # N, m = 1 kg
    expected = excess / c * (1 - math.exp(-c * 3.0))
    assert -quad.v_ned[2] == pytest.approx(expected, abs=0.02)
    assert 7.5 < -quad.v_ned[2] < 8.5  # ArduCopter SITL: 0.7 throttle climbs to about 8 m/s in 3 s


def test_full_throttle_reaches_a_terminal_climb_rate(make_quad: QuadFactory) -> None:
    c = nominal_params().drag_vertical_n_per_mps
    quad = make_quad(throttle0=1.0)
    quad.run(12.0, LEVEL, 1.0)
    a = quad.accel_ned[2]
    assert -quad.v_ned[2] == pytest.approx((FULL_THRUST - G) / c, rel=0.001)  # e^(-0.85*12) = 4e-5
    assert abs(a) < 0.01


def test_horizontal_drag_decays_a_level_glide(make_quad: QuadFactory) -> None:
    c_h = nominal_params().drag_n_per_mps
    quad = make_quad(p0_ned=[0.0, 0.0, -50.0], v0_ned=[5.0, 0.0, 0.0], throttle0=0.4)
    quad.run(1.0, LEVEL, 0.4)
    assert quad.v_ned[0] == pytest.approx(5.0 * math.exp(-c_h * 1.0), abs=1e-3)
    assert abs(quad.v_ned[2]) < 1e-9


@pytest.mark.parametrize(("axis", "angle_deg", "moves"), [(1, -15.0, 0), (0, 15.0, 1)])
def test_tilt_accelerates_the_way_ardupilot_does(
    axis: int, angle_deg: float, moves: int, make_quad: QuadFactory
) -> None:
    # ArduCopter SITL: pitch -15 deg (nose down) accelerates north, roll +15 deg accelerates east.
    # Held at the tilt with throttle 0.4 / cos(15 deg), the vertical thrust is exactly m g and the
    # horizontal force m g tan(15 deg): v(t) = (F / c_h)(1 - e^(-c_h t)) with the horizontal drag.
    c_h = nominal_params().drag_n_per_mps
    tilt = math.radians(angle_deg)
    thr = 0.4 / math.cos(tilt)
    quad = make_quad(p0_ned=[0.0, 0.0, -20.0], q0_frd2ned=q_axis(axis, tilt), throttle0=thr)
    quad.run(2.0, q_axis(axis, tilt), thr)
    f = G * math.tan(abs(tilt))
    assert quad.v_ned[moves] == pytest.approx(f / c_h * (1 - math.exp(-2.0 * c_h)), rel=1e-3)
    assert abs(quad.v_ned[1 - moves]) < 1e-9
    assert abs(quad.v_ned[2]) < 1e-9


# -- the real-time SITL's aerodynamics (ArduPilot SITL's inflow, momentum drag and body drag) ----------

def only(**terms: float) -> VehicleParams:
    """The paper vehicle without its linear drag, with just the given aerodynamic terms."""
    return dataclasses.replace(no_drag(), **terms)


def test_inflow_loss_takes_k_v_squared_off_the_thrust_only_when_climbing(make_quad: QuadFactory) -> None:
    p = only(inflow_loss_n_per_mps2=0.1)
    up = make_quad(p, p0_ned=[0.0, 0.0, -50.0], v0_ned=[0.0, 0.0, -5.0], throttle0=0.5)
    up.step(LEVEL, 0.5)
    assert up.batch.thrust_n[0] == pytest.approx(0.5 * FULL_THRUST - 0.1 * 5.0**2, rel=1e-6)
    down = make_quad(p, p0_ned=[0.0, 0.0, -50.0], v0_ned=[0.0, 0.0, 5.0], throttle0=0.5)
    down.step(LEVEL, 0.5)
    assert down.batch.thrust_n[0] == pytest.approx(0.5 * FULL_THRUST, rel=1e-6)  # no inflow descending


def test_inflow_loss_alone_gives_a_terminal_climb_rate(make_quad: QuadFactory) -> None:
    # 0.7 FULL - m g = k v^2: v = sqrt(7.3575 / 0.1) = 8.58 m/s (tanh approach, time constant 1.2 s)
    quad = make_quad(only(inflow_loss_n_per_mps2=0.1), p0_ned=[0.0, 0.0, -1.0], throttle0=0.7)
    quad.run(12.0, LEVEL, 0.7)
    assert -quad.v_ned[2] == pytest.approx(math.sqrt((0.7 * FULL_THRUST - G) / 0.1), rel=1e-3)


@pytest.mark.parametrize("throttle", [0.4, 0.8])
def test_momentum_drag_scales_with_the_square_root_of_the_thrust(
    throttle: float, make_quad: QuadFactory
) -> None:
    # a level glide: the horizontal speed decays as exp(-c sqrt(T / m g) t / m), T = throttle FULL
    c = 0.3
    quad = make_quad(only(momentum_drag_n_per_mps=c), p0_ned=[0.0, 0.0, -50.0], v0_ned=[4.0, 0.0, 0.0],
                     throttle0=throttle)
    quad.run(1.0, LEVEL, throttle)
    rate = c * math.sqrt(throttle * FULL_THRUST / G)
    assert quad.v_ned[0] == pytest.approx(4.0 * math.exp(-rate * 1.0), rel=1e-3)


def test_body_drag_alone_gives_the_tanh_free_fall(make_quad: QuadFactory) -> None:
    # motors off: m v' = m g - k v^2, v(t) = v_t tanh(g t / v_t), v_t = sqrt(m g / k)
    k = 0.05
    quad = make_quad(only(drag_quadratic_n_per_mps2=k), p0_ned=[0.0, 0.0, -500.0])
    quad.run(3.0, LEVEL, 0.0)
    v_t = math.sqrt(G / k)
    assert quad.v_ned[2] == pytest.approx(v_t * math.tanh(G * 3.0 / v_t), rel=1e-3)


def test_sitl_vehicle_hovers_at_0_369_and_climbs_like_real_sitl(make_quad: QuadFactory) -> None:
    # real ArduCopter SITL: hover throttle 0.369; from hover, thrust 0.7: 3.88 / 6.88 / 9.43 / 10.20 m/s
    # after 0.5 / 1.05 / 2.05 / 3.05 s (LOCAL_POSITION_NED, ~10 ms later than the true state)
    p = sitl_params()
    quad = make_quad(p, p0_ned=[0.0, 0.0, -20.0], throttle0=0.369)
    quad.run(2.0, LEVEL, 0.369)
    assert abs(quad.v_ned[2]) < 0.005
    t = 0.0
    for t_real, v_real in ((0.5, 3.88), (1.05, 6.88), (2.05, 9.43), (3.05, 10.20)):
        quad.run(t_real - t, LEVEL, 0.7)
        t = t_real
        assert -quad.v_ned[2] == pytest.approx(v_real, rel=0.03), t_real


def test_paper_vehicle_has_none_of_the_sitl_terms() -> None:
    p = nominal_params()
    assert (p.momentum_drag_n_per_mps, p.drag_quadratic_n_per_mps2, p.inflow_loss_n_per_mps2) == (0, 0, 0)
    assert p.mass_kg == 1.0 and p.drag_n_per_mps == 0.1 and p.drag_vertical_n_per_mps == 0.85


def test_scalar_and_numpy_paths_agree_for_the_sitl_vehicle() -> None:
    p = sitl_params()
    fast, slow = (Quad(p, p0_ned=[0.0, 0.0, -3.0], throttle0=0.37, scalar_path=s) for s in (True, False))
    script = [(LEVEL, 0.9, 1.5),                          # climbs into the inflow
              (q_axis(1, math.radians(-25)), 0.5, 1.5),   # tilted: forward and vertical drag
              (q_axis(0, math.radians(20)), 0.2, 1.0),    # sinks
              (LEVEL, 0.0, 6.0)]                          # falls, lands
    for target, thr, duration in script:
        for _ in range(round(duration / fast.dt_s)):
            fast.step(target, thr, [0.05, -0.02, 0.01])
            slow.step(target, thr, [0.05, -0.02, 0.01])
            assert fast.landed == slow.landed
        np.testing.assert_allclose(fast.p_ned, slow.p_ned, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.v_ned, slow.v_ned, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.q_frd2ned, slow.q_frd2ned, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.batch.thrust_n, slow.batch.thrust_n, rtol=1e-9, atol=1e-9)
    assert fast.landed


# -- ground ---------------------------------------------------------------------------------------

def test_on_the_ground_below_hover_throttle_stays_put_and_reads_minus_g(make_quad: QuadFactory) -> None:
    quad = make_quad()
    assert quad.landed
    quad.run(2.0, q_axis(0, math.radians(15)), 0.3)  # thrust 7.4 N < weight; a tilt target is ignored
    assert quad.landed
    np.testing.assert_array_equal(quad.p_ned, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(quad.v_ned, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(quad.q_frd2ned, LEVEL, atol=1e-15)
    np.testing.assert_allclose(quad.specific_force_frd, [0.0, 0.0, -G], atol=1e-12)


def test_takes_off_when_thrust_exceeds_weight(make_quad: QuadFactory) -> None:
    quad = make_quad()
    c = nominal_params().drag_vertical_n_per_mps
    quad.run(1.0, LEVEL, 0.5)  # thrust 12.26 N > 9.81 N
    assert not quad.landed
    # m v' = F - c v, F = 2.4525 N: height (F / c) (t - (1 - e^(-c t)) / c) = 0.94 m at t = 1 s,
    # a little less for the rotors' 10 ms spin-up from rest
    f = 0.5 * FULL_THRUST - G
    assert -quad.p_ned[2] == pytest.approx(f / c * (1.0 - (1.0 - math.exp(-c)) / c), rel=0.1)


def test_lands_without_sinking_or_bouncing_and_sits_level(make_quad: QuadFactory) -> None:
    quad = make_quad(p0_ned=[3.0, 4.0, -2.0], throttle0=0.3)
    max_d = -math.inf
    for _ in range(1500):  # 3 s: falls at ~2.4 m/s^2, lands within ~1.4 s, then sits
        quad.step(q_axis(0, math.radians(8)), 0.3)
        max_d = max(max_d, quad.p_ned[2])
    assert quad.landed
    assert max_d <= 0.0  # never below the ground
    assert quad.p_ned[2] == 0.0
    np.testing.assert_array_equal(quad.v_ned, 0.0)
    roll, pitch, _ = rpy_from_quat(quad.q_frd2ned)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    quad.run(1.0, LEVEL, 0.35)  # still below weight: no bounce
    assert quad.landed and quad.p_ned[2] == 0.0


# -- batch, determinism, inputs --------------------------------------------------------------------

def test_same_seed_same_flight() -> None:
    def fly() -> np.ndarray:
        seeds = [5, 6, 7]
        batch = QuadBatch([params_for_seed(s) for s in seeds], p0_ned=[0.0, 0.0, -5.0], throttle0=0.4)
        dist = Disturbance(seeds, wind_force_ned=(0.3, -0.2, 0.0))
        for k in range(500):
            target = np.tile(q_axis(0, 0.1 * math.sin(0.01 * k)), (3, 1))
            batch.step(target, 0.45, dist.force_ned(batch.t_s))
        return np.concatenate([batch.p_ned.ravel(), batch.q_frd2ned.ravel(), batch.omega_radps.ravel()])

    np.testing.assert_array_equal(fly(), fly())


def test_batch_equals_single_vehicles() -> None:
    params = [params_for_seed(s) for s in (1, 2, 3)]
    targets = np.array([q_axis(0, 0.2), q_axis(1, -0.3), q_axis(2, 0.5)])
    throttles = np.array([0.45, 0.5, 0.0])
    forces = np.array([[0.1, 0.0, 0.0], [0.0, -0.2, 0.05], [0.0, 0.0, 0.0]])
    p0 = np.array([[0.0, 0.0, -5.0], [1.0, 1.0, -3.0], [0.0, 0.0, -0.5]])  # the third one lands
    batch = QuadBatch(params, p0_ned=p0, throttle0=0.4)
    singles = [Quad(p, p0_ned=p0[k], throttle0=0.4) for k, p in enumerate(params)]
    for _ in range(1000):
        batch.step(targets, throttles, forces)
        for k, quad in enumerate(singles):
            quad.step(targets[k], throttles[k], forces[k])
    for k, quad in enumerate(singles):
        np.testing.assert_allclose(batch.p_ned[k], quad.p_ned, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(batch.q_frd2ned[k], quad.q_frd2ned, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(batch.omega_radps[k], quad.omega_radps, rtol=1e-10, atol=1e-8)
        assert batch.landed[k] == quad.landed
    assert batch.landed[2] and not batch.landed[0]


def test_scalar_and_numpy_paths_agree_through_saturation_landing_and_takeoff() -> None:
    p = dataclasses.replace(params_for_seed(4), omega_max_radps=400.0)  # the clip is active too
    fast, slow = (Quad(p, p0_ned=[0.0, 0.0, -3.0], throttle0=0.4, scalar_path=s) for s in (True, False))
    script = [(q_axis(0, math.radians(60)), 1.0, 0.5),   # mixer saturated, omega clipped
              (q_axis(2, math.radians(170)), 0.1, 2.0),   # yaw saturated, falling, lands
              (q_axis(1, math.radians(-20)), 0.9, 1.0),   # takes off tilted
              (LEVEL, 0.0, 4.0)]                          # falls and lands again
    transitions = 0
    for target, thr, duration in script:
        for _ in range(round(duration / fast.dt_s)):
            was = fast.landed
            fast.step(target, thr, [0.05, -0.02, 0.01])
            slow.step(target, thr, [0.05, -0.02, 0.01])
            assert fast.landed == slow.landed
            transitions += fast.landed != was
        np.testing.assert_allclose(fast.p_ned, slow.p_ned, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.v_ned, slow.v_ned, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.q_frd2ned, slow.q_frd2ned, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.omega_radps, slow.omega_radps, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(fast.accel_ned, slow.accel_ned, rtol=1e-8, atol=1e-8)
    assert fast.landed and transitions == 3  # landed, took off, landed


def test_bad_inputs_are_refused_with_a_message(make_quad: QuadFactory) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        make_quad(dt_s=0.01)  # 100 Hz is below the 500 Hz minimum
    with pytest.raises(ValueError, match="at least one"):
        QuadBatch([])
    batch = QuadBatch([nominal_params()] * 2)
    with pytest.raises(ValueError, match="q_target"):
        batch.step(np.ones((3, 4)), 0.5)
    with pytest.raises(ValueError, match="throttle"):
        batch.step(LEVEL, [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="f_ext"):
        batch.step(LEVEL, 0.5, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="p0_ned"):
        QuadBatch([nominal_params()], p0_ned=[0.0, math.nan, 0.0])


def test_default_gains_are_the_documented_ones() -> None:
    assert (ARDUCOPTER_LIKE.kp, ARDUCOPTER_LIKE.kd) == (100.0, 20.0)
    assert (PAPER.kp, PAPER.kd) == (20.0, 8.0)
