"""Force -> attitude + thrust: quaternion conventions checked by rotating body vectors by hand."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavguide.config import GuidanceConfig
from mavguide.guidance.attitude import AttitudeCommand, command_limits, force_to_attitude

G = 9.81
PAPER = {"thrust_min_n": 2.0, "thrust_max_n": 20.0, "tilt_max_rad": math.atan(math.sqrt(2) / 2),
         "mass_kg": 1.0, "gravity_mps2": G, "hover_throttle": 0.4}


def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def rotate(q, v_frd):
    """v_ned = q v q* (Hamilton product, written out here independently of the code under test)."""
    qc = np.array([q[0], -q[1], -q[2], -q[3]])
    return qmul(qmul(q, np.concatenate([[0.0], v_frd])), qc)[1:]


def cmd(force, yaw=0.0, **over):
    kw = dict(PAPER)
    kw.update(over)
    return force_to_attitude(np.asarray(force, dtype=float), yaw_rad=yaw, **kw)


def test_hover_is_level_at_hover_throttle():
    c = cmd([0.0, 0.0, -G])
    np.testing.assert_allclose(c.q_frd2ned, [1, 0, 0, 0], atol=1e-12)
    assert c.thrust == pytest.approx(0.4)
    assert not c.clipped
    np.testing.assert_allclose(c.force_ned, [0, 0, -G])


def test_pitch_nose_down_for_a_northward_force():
    # F = T (sin 15, 0, -cos 15): a rotation about body y by theta = -15 deg (nose down):
    # q = (cos(theta/2), 0, sin(theta/2), 0), by hand
    th = math.radians(15)
    c = cmd(10.0 * np.array([math.sin(th), 0.0, -math.cos(th)]))
    np.testing.assert_allclose(c.q_frd2ned, [math.cos(-th / 2), 0, math.sin(-th / 2), 0], atol=1e-12)
    nose = rotate(c.q_frd2ned, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(nose, [math.cos(th), 0.0, math.sin(th)], atol=1e-12)   # N and down
    assert c.thrust == pytest.approx(0.4 * 10.0 / G)


def test_roll_right_for_an_eastward_force():
    ph = math.radians(15)
    c = cmd(10.0 * np.array([0.0, math.sin(ph), -math.cos(ph)]))
    np.testing.assert_allclose(c.q_frd2ned, [math.cos(ph / 2), math.sin(ph / 2), 0, 0], atol=1e-12)
    right_wing = rotate(c.q_frd2ned, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(right_wing, [0.0, math.cos(ph), math.sin(ph)], atol=1e-12)   # E and down


def test_pure_yaw():
    c = cmd([0.0, 0.0, -G], yaw=math.radians(90))
    np.testing.assert_allclose(c.q_frd2ned, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(rotate(c.q_frd2ned, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-12)  # nose east


@pytest.mark.parametrize("seed", range(4))
def test_body_z_is_minus_force_direction_and_yaw_is_kept(seed):
    rng = np.random.default_rng(seed)
    for _ in range(100):
        yaw = rng.uniform(-math.pi, math.pi)
        # inside the paper's box: no clipping except the 20 N corner
        f = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-19.9, -2)])
        c = cmd(f, yaw=yaw)
        assert np.linalg.norm(c.q_frd2ned) == pytest.approx(1.0)
        assert c.q_frd2ned[0] >= 0.0
        z_b = rotate(c.q_frd2ned, [0.0, 0.0, 1.0])
        np.testing.assert_allclose(z_b, -f / np.linalg.norm(f), atol=1e-12)
        np.testing.assert_allclose(c.force_ned, f, atol=1e-12)
        assert not c.clipped
        # ZYX yaw from an independent library (scipy takes scalar-last quaternions)
        w, x, y, z = c.q_frd2ned
        yaw_s, _pitch, _roll = Rotation.from_quat([x, y, z, w]).as_euler("ZYX")
        assert math.remainder(yaw_s - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        # the nose's horizontal projection points at the yaw
        nose = rotate(c.q_frd2ned, [1.0, 0.0, 0.0])
        assert abs(math.remainder(math.atan2(nose[1], nose[0]) - yaw, 2 * math.pi)) < 1e-9
        assert c.thrust == pytest.approx(0.4 * np.linalg.norm(f) / G)


def test_limits_hold_for_arbitrary_forces():
    rng = np.random.default_rng(11)
    tilt_max = math.radians(20)
    for f in rng.normal(size=(500, 3)) * 15.0:
        c = cmd(f, yaw=0.7, tilt_max_rad=tilt_max)
        assert np.all(np.isfinite(c.q_frd2ned)) and np.all(np.isfinite(c.force_ned))
        mag = float(np.linalg.norm(c.force_ned))
        assert 2.0 - 1e-9 <= mag <= 20.0 + 1e-9
        assert c.tilt_rad <= tilt_max + 1e-9
        assert 0.0 <= c.thrust <= 1.0
        assert c.thrust == pytest.approx(0.4 * mag / G)
        z_b = rotate(c.q_frd2ned, [0.0, 0.0, 1.0])
        np.testing.assert_allclose(z_b, -c.force_ned / mag, atol=1e-9)   # command is self-consistent


def test_tilt_clip_keeps_the_vertical_component():
    # 5 N east at hover, tilt limit 20 deg: vertical stays 9.81 N, horizontal becomes 9.81 tan 20
    c = cmd([0.0, 5.0, -G], tilt_max_rad=math.radians(20))
    assert c.clipped
    np.testing.assert_allclose(c.force_ned, [0.0, G * math.tan(math.radians(20)), -G], atol=1e-12)
    assert c.tilt_rad == pytest.approx(math.radians(20))


def test_magnitude_clip_at_the_paper_box_corner():
    # the corner (1, 1, -20) has |F| = 20.05 > 20: scaled along its own direction to 20 N
    f = np.array([1.0, 1.0, -20.0])
    c = cmd(f)
    assert c.clipped
    np.testing.assert_allclose(c.force_ned, f / np.linalg.norm(f) * 20.0, atol=1e-12)
    assert c.thrust == pytest.approx(0.4 * 20.0 / G)
    low = cmd([0.0, 0.0, -1.0])                      # below F_min = 2 N: raised to 2 N, level
    np.testing.assert_allclose(low.force_ned, [0, 0, -2.0])
    assert low.clipped


def test_thrust_never_exceeds_one():
    # hover throttle 0.6: 20 N would be 1.22 of full throttle; the ceiling is m g / 0.6 = 16.35 N
    c = cmd([0.0, 0.0, -20.0], hover_throttle=0.6)
    assert c.thrust == pytest.approx(1.0) and c.clipped
    assert np.linalg.norm(c.force_ned) == pytest.approx(G / 0.6)


@pytest.mark.parametrize(
    ("force", "mag"),
    [
        ([0.0, 0.0, 0.0], 2.0),           # zero: level at F_min
        ([0.0, 0.0, 5.0], 2.0),           # straight down
        ([3.0, -2.0, 5.0], 2.0),          # down and sideways (upside-down demand)
        ([3.0, 0.0, 0.0], 2.0),           # horizontal only
        ([np.nan, 0.0, -9.0], G),         # not finite: level at hover thrust
        ([np.inf, 0.0, -9.0], G),
    ],
)
def test_degenerate_forces_give_a_level_command(force, mag):
    yaw = math.radians(30)
    c = cmd(force, yaw=yaw)
    assert isinstance(c, AttitudeCommand) and c.clipped
    np.testing.assert_allclose(c.q_frd2ned, [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], atol=1e-12)
    np.testing.assert_allclose(c.force_ned, [0.0, 0.0, -mag], atol=1e-12)
    assert c.thrust == pytest.approx(0.4 * mag / G)


def test_command_limits_from_the_paper_box():
    t_min, t_max, tilt = command_limits(GuidanceConfig())
    assert t_min == pytest.approx(2.0) and t_max == pytest.approx(20.0)
    assert math.degrees(tilt) == pytest.approx(35.26, abs=0.01)    # atan(sqrt(2) * 1 / 2)


def test_command_limits_explicit_and_user_units():
    cfg = GuidanceConfig(thrust_min_n=1.0, thrust_max_n=15.0, tilt_max_deg=25.0)
    t_min, t_max, tilt = command_limits(cfg)
    assert (t_min, t_max) == (1.0, 15.0) and tilt == pytest.approx(math.radians(25.0))
    user = GuidanceConfig.from_user_limits(tilt_max_deg=30.0, accel_max_horizontal_mps2=3.0,
                                           thrust_max_n=25.0, thrust_min_n=3.0, mass_kg=1.5)
    assert command_limits(user) == pytest.approx((3.0, 25.0, math.radians(30.0)))
    # a box with zero minimum upward force: tilt capped below 90 deg
    flat = GuidanceConfig(f_min_ned=(-1, -1, -20), f_max_ned=(1, 1, 0))
    assert command_limits(flat)[2] == pytest.approx(math.radians(89.0))


def test_insane_tilt_limits_are_clamped():
    f = [3.0, 0.0, -G]
    flat = cmd(f, tilt_max_rad=0.0)
    np.testing.assert_allclose(flat.force_ned, [0.0, 0.0, -G], atol=1e-12)
    wide = cmd(f, tilt_max_rad=math.radians(120))      # treated as 89 deg: no tilt clipping here
    np.testing.assert_allclose(wide.force_ned, f, atol=1e-12)
    nan = cmd(f, tilt_max_rad=math.nan, yaw=math.nan)
    np.testing.assert_allclose(nan.q_frd2ned, [1, 0, 0, 0], atol=1e-12)
