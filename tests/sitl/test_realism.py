"""Our SITL behaves like real ArduCopter SITL (issue 9, section 2), measured on the simulated vehicle.

Every expected figure is a measurement of real ArduCopter SITL from the project's ArduPilot notes
(sections 7 and 8; V4.7.0-dev, quad "+", default parameters), with its tolerance, or physics:

* arming delay 2 s with the motors at zero, spool-up MOT_SPOOL_TIME 0.5 s, "not landed" 2.5 s after
  arming; a ~0.3 s spool dead time at a hand-over after the vehicle idled on the ground;
* MOT_THST_HOVER reads 0.39 while the vehicle hovers at 0.363-0.370;
* GUID_OPTIONS 8, throttle 0.7: 8 m/s climb after 3 s; pitch -15 deg with thrust hover / cos 15 deg:
  3.8 m/s north after 2 s (hover = the MOT_THST_HOVER a program reads);
* initial heading -4.7 deg; EKF yaw reset ~3.5 s after arming, no position jump;
* "SIM Hit ground at X m/s" on impact.

These run the whole SITL in-process on simulated time (``inproc.Sim``); the boot timeline, the
streams and the other traffic are measured over UDP in ``test_realism_link.py``.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from inproc import GUIDED_NOGPS, Sim, q_euler_deg, yaw_deg_of

from sitl.autopilot import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_LANDING,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_TAKEOFF,
)

LAND = 9
HIT_RE = re.compile(r"SIM Hit ground at (-?[0-9.]+) m/s")


def armed_sim(**cfg: object) -> Sim:
    """Quick boot, wait for the pre-arm checks, GUIDED_NOGPS, armed; returns the Sim (time of arming in
    ``s.t_arm``)."""
    cfg.setdefault("quick_boot", True)
    s = Sim(**cfg)
    s.run_until(lambda s: s.sitl.ap.prearm_ok, 5.0, "pre-arm checks")
    assert s.arm() == 0
    s.t_arm = s.t
    assert s.set_mode(GUIDED_NOGPS) == 0
    return s


def lift_off_time(s: Sim, max_s: float = 10.0) -> float:
    return s.run_until(lambda s: not s.sitl.quad.landed[0], max_s, "lift-off")


def climb_to(s: Sim, height_m: float, thrust: float) -> None:
    """Thrust-mode climb until ``height_m`` above the ground (true position, home frame)."""
    s.fly(q_euler_deg(), thrust)
    s.run_until(lambda s: s.truth()[0][2] < -height_m, 20.0, f"{height_m} m")


def hover_in_altitude_hold(s: Sim, seconds: float) -> list[float]:
    """GUID_OPTIONS 0, thrust 0.5 (climb rate 0: the autopilot's altitude loop) for ``seconds``;
    returns the throttle the motors got at each autopilot tick of the last half."""
    s.param("GUID_OPTIONS", 0)
    s.fly(q_euler_deg(), 0.5)
    out: list[float] = []
    n = round(seconds / s.sitl.dt_s)
    for i in range(n):
        s.step()
        if i > n // 2 and i % 5 == 0:
            out.append(float(s.sitl._thr[0]))
    return out


# --- 1. arming delay and spool-up ---------------------------------------------------------------------
def test_motors_at_zero_for_2_s_after_arming_then_spool_up_and_lift_off_by_2_5_s():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        t_arm = s.t_arm
        s.fly(q_euler_deg(), 0.7)  # asked for at once, as mavguide did on the real vehicle
        throttle: list[float] = []
        while s.t < t_arm + 2.0 - 0.01:  # the steps that start before +2.0 s (100 Hz autopilot ticks)
            s.step()
            throttle.append(float(s.sitl._thr[0]))
            assert s.sitl.quad.landed[0]
        assert max(throttle) == 0.0  # ThO = 0, RCOU = 1000 until +2.0 s
        t_lift = lift_off_time(s) - t_arm
        # the achievable throttle ramps from 0 to 1 over MOT_SPOOL_TIME = 0.5 s: the weight (hover
        # throttle 0.4, thrust-to-weight 2.5) is reached 0.2 s into it; real SITL: "not landed" at +2.5 s
        assert 2.15 <= t_lift <= 2.5
        assert "Hit ground" not in s.output()


def test_spool_ramp_limits_the_throttle_over_mot_spool_time():
    with armed_sim(params={"GUID_OPTIONS": 8, "MOT_SPOOL_TIME": 1.0}) as s:
        s.fly(q_euler_deg(), 1.0)
        s.run_until(lambda s: s.t >= s.t_arm + 2.0 + 0.5, 5.0)
        assert float(s.sitl._thr[0]) == pytest.approx(0.5, abs=0.02)  # half of a 1.0 s ramp
        s.run(0.6)
        assert float(s.sitl._thr[0]) == pytest.approx(1.0)


def test_hand_over_after_idling_on_the_ground_has_a_spool_dead_time():
    # the pilot armed, the companion took over 3 s later: real SITL still showed ~0.3 s of dead time
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        s.run_until(lambda s: s.t >= s.t_arm + 3.0, 5.0)
        assert s.sitl.quad.landed[0] and s.landed_state == MAV_LANDED_STATE_ON_GROUND
        t_hand = s.t
        s.fly(q_euler_deg(), 0.7)
        dead = lift_off_time(s) - t_hand
        assert 0.15 <= dead <= 0.45


def test_landed_state_on_ground_takeoff_in_air_landing():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        assert s.landed_state == MAV_LANDED_STATE_ON_GROUND  # armed, nothing asked
        s.fly(q_euler_deg(), 0.6)
        s.run(0.5)
        assert s.sitl.quad.landed[0] and s.landed_state == MAV_LANDED_STATE_TAKEOFF  # arming delay
        s.run_until(lambda s: s.t >= s.t_arm + 2.1, 3.0)
        assert s.sitl.quad.landed[0] and s.landed_state == MAV_LANDED_STATE_TAKEOFF  # spooling up
        lift_off_time(s)
        s.run(0.1)
        assert s.landed_state == MAV_LANDED_STATE_IN_AIR
        climb_to(s, 2.0, 0.6)
        assert s.set_mode(LAND) == 0
        s.fly(None)
        s.run(0.2)
        assert s.landed_state == MAV_LANDED_STATE_LANDING
        s.run_until(lambda s: not s.sitl.ap.armed, 30.0, "land and disarm")
        assert s.sitl.quad.landed[0] and s.landed_state == MAV_LANDED_STATE_ON_GROUND


# --- 5. hover throttle ------------------------------------------------------------------------------------
def test_true_hover_throttle_is_6_percent_below_mot_thst_hover():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 2.0, 0.6)
        thr = hover_in_altitude_hold(s, 12.0)
        hover = float(np.mean(thr))
        param = s.sitl.ap.params["MOT_THST_HOVER"]
        # real SITL: MOT_THST_HOVER 0.39, hovering at 0.363-0.370
        assert hover / param == pytest.approx(0.3665 / 0.39, abs=0.015)
        assert float(np.std(thr)) < 0.01  # a steady hover


def test_hover_param_exact_makes_them_equal():
    with armed_sim(params={"GUID_OPTIONS": 8}, hover_param_exact=True) as s:
        climb_to(s, 2.0, 0.6)
        hover = float(np.mean(hover_in_altitude_hold(s, 12.0)))
        assert hover / s.sitl.ap.params["MOT_THST_HOVER"] == pytest.approx(1.0, abs=0.015)


# --- 7. responses fitted to the real SITL -----------------------------------------------------------------
def test_throttle_0_7_climbs_at_8_m_s_after_3_s():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 2.0, 0.6)
        hover_in_altitude_hold(s, 6.0)
        assert abs(s.reported().v_ned[2]) < 0.1
        s.param("GUID_OPTIONS", 8)
        s.fly(q_euler_deg(), 0.7)
        s.run(3.0)
        assert -s.reported().v_ned[2] == pytest.approx(8.0, rel=0.1)


def test_pitch_minus_15_deg_with_thrust_hover_over_cos_15_reaches_3_8_m_s_north_in_2_s():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 3.0, 0.6)
        hover_in_altitude_hold(s, 6.0)  # also past the yaw alignment (3.5 s after arming)
        v0 = s.reported().v_ned
        assert np.hypot(v0[0], v0[1]) < 0.05
        s.param("GUID_OPTIONS", 8)
        hover = s.sitl.ap.params["MOT_THST_HOVER"]  # what a program reads as the hover throttle
        s.fly(q_euler_deg(pitch=-15.0), hover / math.cos(math.radians(15.0)))
        s.run(2.0)
        v = s.reported().v_ned
        assert v[0] == pytest.approx(3.8, abs=0.3)
        assert abs(v[1]) < 0.2


# --- 6. heading and the EKF yaw reset ---------------------------------------------------------------------
def test_initial_heading_is_minus_4_7_deg_and_heading_option():
    with Sim(quick_boot=True) as s:
        s.run(0.1)
        assert yaw_deg_of(s.reported().q_frd2ned) == pytest.approx(-4.7, abs=0.05)
    with Sim(quick_boot=True, heading_deg=30.0) as s:
        s.run(0.1)
        assert yaw_deg_of(s.reported().q_frd2ned) == pytest.approx(30.0, abs=0.05)


def test_ekf_yaw_reset_3_5_s_after_arming_steps_the_yaw_and_nothing_else():
    with armed_sim(seed=3) as s:
        s.fly(q_euler_deg(), 0.8)  # climb-rate mode: 1.5 m/s up, yaw target north
        yaw, pos, t = [], [], []
        while s.t < s.t_arm + 6.0:
            s.step()
            r = s.reported()
            yaw.append(yaw_deg_of(r.q_frd2ned))
            pos.append(r.p_ned.copy())
            t.append(s.t - s.t_arm)
        steps = np.abs(np.diff(yaw))
        i = int(np.argmax(steps))
        assert t[i + 1] == pytest.approx(3.5, abs=0.05)
        assert 0.5 <= steps[i] <= 5.0  # a small step
        assert np.sort(steps)[-2] < 0.2  # the only one
        jump = np.linalg.norm(pos[i + 1] - pos[i])
        assert jump < 0.01  # no position jump: the vehicle moves < 1.5 m/s x 2 ms
        assert "EKF3 IMU0 MAG0 in-flight yaw alignment complete" in s.texts()


def test_no_yaw_reset_option():
    with armed_sim(seed=3, yaw_reset=False) as s:
        s.fly(q_euler_deg(), 0.8)
        yaw = []
        while s.t < s.t_arm + 6.0:
            s.step()
            yaw.append(yaw_deg_of(s.reported().q_frd2ned))
        assert np.max(np.abs(np.diff(yaw))) < 0.2
        assert not any("yaw alignment" in x for x in s.texts())


# --- 2. EKF origin offset -------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 7])
def test_ekf_origin_is_about_0_7_m_from_home_and_the_position_starts_there(seed):
    with Sim(quick_boot=True, seed=seed) as s:
        s.run_until(lambda s: s.sitl.ap.ekf_ready, 3.0, "position estimate")
        p = s.reported().p_ned  # what LOCAL_POSITION_NED reports on the ground at home
        # real SITL: 0.67 m east and 0.12 m south (0.68 m), 9 cm higher than home
        assert 0.4 <= math.hypot(p[0], p[1]) <= 1.0
        assert 0.0 <= p[2] <= 0.2  # home below the origin: positive down
        assert np.allclose(s.truth()[0], 0.0)  # the vehicle itself is at home


def test_origin_offset_is_seeded_and_can_be_pinned():
    def start(**cfg: object) -> np.ndarray:
        with Sim(quick_boot=True, **cfg) as s:
            s.run(0.01)
            return s.reported().p_ned

    assert np.array_equal(start(seed=5), start(seed=5))
    assert not np.allclose(start(seed=5), start(seed=6))
    assert np.allclose(start(origin_offset_ned=(0.0, 0.0, 0.0)), 0.0)
    # the real run's origin: 0.12 m south, 0.67 m east, 0.09 m up from home
    assert start(origin_offset_ned=(-0.12, 0.67, -0.09)) == pytest.approx([0.12, -0.67, 0.09])


# --- 8. ground strike -------------------------------------------------------------------------------------
def test_an_impact_prints_sim_hit_ground_with_the_speed():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 1.5, 0.55)
        hover_in_altitude_hold(s, 4.0)
        h = -float(s.truth()[0][2])
        s.param("GUID_OPTIONS", 8)
        s.fly(q_euler_deg(), 0.0)  # motors off: it falls
        vd = 0.0
        while not s.sitl.quad.landed[0]:
            vd = float(s.truth()[1][2])
            s.step()
            assert s.t < s.t_arm + 60
        hits = HIT_RE.findall(s.output())
        assert len(hits) == 1, s.output()
        x = float(hits[0])
        assert x == pytest.approx(vd, abs=0.05)  # the downward speed at the impact
        # a fall from h: below sqrt(2 g h) (drag), well above half of it
        assert 0.6 * math.sqrt(2 * 9.81 * h) < x < math.sqrt(2 * 9.81 * h)


def test_options_for_the_old_idealised_vehicle():
    """The option list the report gives for fast tests that want the old SITL's behaviour."""
    old = dict(
        ekf_delay_s=0.0,
        stream_defaults=True,
        origin_offset_ned=(0.0, 0.0, 0.0),
        heading_deg=0.0,
        yaw_reset=False,
        gcs_heartbeats=False,
        hover_param_exact=True,
        arming_delay_s=0.0,
        params={"MOT_SPOOL_TIME": 0.0, "GUID_OPTIONS": 8},
        drag_n_per_mps=0.1,
    )
    with Sim(**old) as s:
        s.run(0.002)
        assert s.arm() == 0 and s.set_mode(GUIDED_NOGPS) == 0
        r = s.reported()
        assert np.allclose(r.p_ned, 0.0) and yaw_deg_of(r.q_frd2ned) == pytest.approx(0.0, abs=1e-9)
        assert s.sitl.ap.params["MOT_THST_HOVER"] == pytest.approx(0.4)
        s.fly(q_euler_deg(), 0.7)
        t0 = s.t
        assert lift_off_time(s) - t0 < 0.05  # no arming delay, no spool-up
