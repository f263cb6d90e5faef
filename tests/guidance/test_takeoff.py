"""The bounded take-off (mavguide/guidance/takeoff.py): no memory, so nothing winds up on the ground."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavguide.guidance.takeoff import Takeoff, TakeoffSettings
from mavguide.guidance.types import SolverStatus

G = 9.81


def make(**kw: float) -> Takeoff:
    return Takeoff(TakeoffSettings(), ground_d_m=0.2, hover_throttle=0.39, mass_kg=1.0, **kw)


def test_on_the_ground_the_command_is_constant_however_long() -> None:
    t = make(yaw_rad=math.radians(-4.7))
    cmds = [t.step([0.1, -0.6, 0.2], [0.0, 0.0, 0.0]) for _ in range(200)]    # 20 s with no motion
    # v_ref = min(1, sqrt(2 x 1 x 1)) = 1; a_up = min(k v_ref, a_max) = min(4, 2.5) -> 0.39 (1 + 2.5 / 9.81)
    expected = 0.39 * (1.0 + 2.5 / 9.81)
    assert all(c.thrust == pytest.approx(expected, abs=1e-12) for c in cmds)
    assert cmds[-1].solver_status == SolverStatus.TAKEOFF and not t.airborne
    w, x, y, z = cmds[-1].q_frd2ned                                # level, nose at -4.7 deg
    assert x == pytest.approx(0.0, abs=1e-12) and y == pytest.approx(0.0, abs=1e-12)
    assert math.degrees(2.0 * math.atan2(z, w)) == pytest.approx(-4.7, abs=1e-9)


def test_flies_a_vehicle_with_a_motor_delay_up_to_the_handover_height_gently() -> None:
    """A vertical point mass whose motors give nothing for 2.5 s after arming (ArduCopter's arming
    delay and spool-up) and whose true hover throttle is 6 % below the parameter."""
    t = make()
    true_hover, dt, T = 0.39 * 0.94, 0.01, 0.1
    d, vd, time_s, cmd = 0.2, 0.0, 0.0, None
    v_max_up = 0.0
    while not t.airborne and time_s < 20.0:
        cmd = t.step([0.0, 0.0, d], [0.0, 0.0, vd])
        for _ in range(int(round(T / dt))):
            thrust = cmd.thrust if time_s >= 2.5 else 0.0
            a_up = G * thrust / true_hover - G
            if d >= 0.2 and a_up < 0.0:                            # on the ground
                a_up, vd = 0.0, 0.0
            vd -= a_up * dt
            d += vd * dt
            time_s += dt
        v_max_up = max(v_max_up, -vd)
    assert t.airborne and t.height_m >= 0.9
    # the hover throttle measured on the way up is the true one, not the parameter's
    assert t.hover_estimate == pytest.approx(true_hover, rel=0.005)
    assert 2.5 < time_s < 6.0                                      # lifts once the motors run
    # climb-rate law without memory: at most v_climb + (1 - 0.94) g / k = 1 + 0.147 plus the
    # first acceleration's overshoot of one sample (a_max T = 0.25 m/s)
    assert 0.5 < v_max_up < 1.0 + 0.06 * G / 4.0 + 0.25
    # and it slows down before the target: handed over at most 0.3 m/s (handover_climb_mps) plus
    # one sample's change of speed (a_max T = 0.25 m/s)
    assert -vd < 0.3 + 0.25


def test_climbing_too_fast_asks_for_less_thrust_and_never_nan() -> None:
    t = make()
    fast = t.step([0.0, 0.0, -1.0], [0.0, 0.0, -3.0])
    assert fast.thrust < 0.39 and fast.thrust >= 0.39 * 0.1 - 1e-12
    assert not t.airborne                                           # 1.2 m up, but climbing at 3 m/s
    t.step([0.0, 0.0, -1.0], [0.0, 0.0, -0.2])
    assert t.airborne                                               # ... and now slowly
    bad = t.step([math.nan, 0.0, math.nan], [0.0, 0.0, math.inf])
    assert all(math.isfinite(float(v)) for v in (*bad.q_frd2ned, bad.thrust, *bad.accel_ned))


@pytest.mark.parametrize("field", ["climb_mps", "gain_per_s", "max_accel_mps2", "target_height_m",
                                   "decel_mps2", "handover_height_m", "handover_climb_mps"])
def test_settings_must_be_positive(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        TakeoffSettings(**{field: 0.0})
    with pytest.raises(ValueError):
        Takeoff(TakeoffSettings(), ground_d_m=0.0, hover_throttle=1.2, mass_kg=1.0)


def test_the_thrust_is_hover_at_the_climb_rate() -> None:
    t = make()      # ground D 0.2: at D 0 it is 0.2 m up, 0.8 m below the target: v_ref = 1 m/s
    np.testing.assert_allclose(t.step([0, 0, 0], [0, 0, -1.0]).thrust, 0.39, atol=1e-12)
    # 0.08 m below the target: v_ref = sqrt(2 x 1 x 0.08) = 0.4 m/s, slowing down at a_dec = 1 m/s^2
    np.testing.assert_allclose(t.step([0, 0, -0.72], [0, 0, -0.4]).thrust, 0.39 * (1 - 1 / 9.81), atol=1e-12)


def test_handover_heights() -> None:
    assert TakeoffSettings.handover_for(10.0, 0.5) == pytest.approx(9.9)
    assert TakeoffSettings.handover_for(1.0, 0.5) == pytest.approx(0.9)
    assert TakeoffSettings.handover_for(0.5, 0.5) == pytest.approx(0.48)
    with pytest.raises(ValueError, match="must not be above"):
        TakeoffSettings(target_height_m=1.0, handover_height_m=1.5)


def test_no_hover_estimate_from_the_ground_or_from_too_few_samples() -> None:
    t = make()
    for _ in range(50):                                      # sitting on the ground: no samples
        t.step([0.0, 0.0, 0.2], [0.0, 0.0, 0.0])
    assert t.hover_estimate is None
    for k in range(3):                                       # 3 samples in the air: still too few
        t.step([0.0, 0.0, -0.2 - 0.05 * k], [0.0, 0.0, -0.5])
    assert t.hover_estimate is None
