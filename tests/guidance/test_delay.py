"""Delay-aware guidance (issue 14 part 1): the state predicted forward to when the command acts."""

from __future__ import annotations

import numpy as np
import pytest

from mavguide.config import GuidanceConfig
from mavguide.guidance.delay import DelayPredictor
from mavguide.guidance.guidance import Guidance

T = 0.1
SQUARE = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)


def test_no_command_in_flight_is_constant_velocity() -> None:
    d = DelayPredictor(T)
    p, v = d.predict([1.0, 2.0, -1.0], [3.0, 0.0, 0.5], 0.25)
    np.testing.assert_allclose(p, [1.75, 2.0, -0.875])
    np.testing.assert_allclose(v, [3.0, 0.0, 0.5])


def test_commands_in_flight_act_from_their_start_by_hand() -> None:
    """Delay 0.15 s. Sample 0 sends a = (1, 0, 0) (acting from 0.15 s); at sample 1 (t = 0.1) the
    prediction to 0.25 s has 0.05 s at rest's acceleration 0, then 0.1 s at a = 1:
    v = v0 + 0.1, p = p0 + v0 0.15 + 0.5 0.1^2."""
    d = DelayPredictor(T)
    d.predict([0, 0, 0], [0, 0, 0], 0.15)
    d.record([1.0, 0.0, 0.0])
    p, v = d.predict([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], 0.15)
    assert v[0] == pytest.approx(2.0 + 0.1)
    assert p[0] == pytest.approx(2.0 * 0.15 + 0.5 * 0.1**2)
    # the next sample (t = 0.2): command 0 acts over [0.2, 0.25], command 1 (a = -2) from 0.25 to 0.35
    d.record([-2.0, 0.0, 0.0])
    p, v = d.predict([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.15)
    assert v[0] == pytest.approx(1.0 * 0.05 - 2.0 * 0.1)
    assert p[0] == pytest.approx(0.5 * 0.05**2 + 0.05 * 0.1 + 0.5 * -2.0 * 0.1**2)


def fly(config: GuidanceConfig, delay_steps: int, *, compensate: bool, steps: int = 300) -> np.ndarray:
    """The paper square on the exact design model p'' = u (u = the command the vehicle gets), at
    10 Hz, with the command of sample k acting ``delay_steps`` samples later; returns p at each
    sample."""
    g = Guidance(config.model_copy(update={"delay_compensation": compensate}), SQUARE)
    p, v = np.zeros(3), np.zeros(3)
    queue = [np.zeros(3)] * delay_steps
    out = []
    for _ in range(steps):
        out.append(p.copy())
        g.step(p, v, link_delay_s=delay_steps * T)
        queue.append(g.u_prev_ned)
        a = queue.pop(0)
        p, v = p + v * T + 0.5 * a * T * T, v + a * T
    return np.array(out)


@pytest.mark.parametrize("profile", ["paper", "recommended"])
def test_with_a_known_delay_the_loop_flies_the_undelayed_flight_shifted_by_it(profile: str) -> None:
    """A Smith predictor on an exact model: with the commands acting 0.2 s late and the delay
    compensated, each sample's predicted state is the undelayed flight's, so the guidance sends the
    same commands and the vehicle flies the undelayed track 0.2 s later, to rounding; uncompensated,
    the same delay makes it a different (worse) flight."""
    cfg = GuidanceConfig(profile=profile)
    free = fly(cfg, 0, compensate=False)
    late = fly(cfg, 2, compensate=True)
    np.testing.assert_allclose(late[2:], free[:-2], atol=1e-6)
    raw = fly(cfg, 2, compensate=False)
    assert np.abs(raw[2:] - free[:-2]).max() > 0.1


def test_off_by_default_and_the_sample_is_flown_as_the_paper_says() -> None:
    assert GuidanceConfig().delay_compensation is False
    a = Guidance(GuidanceConfig(), SQUARE).step([0, 0, 0], [1, 0, 0], link_delay_s=0.3)
    b = Guidance(GuidanceConfig(), SQUARE).step([0, 0, 0], [1, 0, 0])
    np.testing.assert_array_equal(a.accel_ned, b.accel_ned)


def test_sample_times_place_the_commands_when_samples_are_lost_and_a_restart_forgets_them() -> None:
    """Sample 0 (t = 0) sends a = 1 acting from 0.15 s; sample 1 is lost; sample 2 at t = 0.2 predicts
    over [0.2, 0.35], all under a = 1 (without t_s it would take 0.1 s and see 0.05 s at rest)."""
    d = DelayPredictor(T)
    d.predict([0, 0, 0], [0, 0, 0], 0.15, t_s=0.0)
    d.record([1.0, 0.0, 0.0])
    p, v = d.predict([0, 0, 0], [0, 0, 0], 0.15, t_s=0.2)
    assert v[0] == pytest.approx(0.15) and p[0] == pytest.approx(0.5 * 0.15**2)
    d.record([1.0, 0.0, 0.0])
    p, v = d.predict([0, 0, 0], [0, 0, 0], 0.15, t_s=0.05)      # the vehicle's clock went back
    assert v[0] == 0.0 and p[0] == 0.0
