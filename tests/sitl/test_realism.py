"""Our SITL behaves like real ArduCopter SITL (issue 9, section 2), measured on the simulated vehicle.

Every expected figure is a measurement of real ArduCopter SITL (V4.7.0-dev, quad "+", default
parameters; docs/ardupilot-sitl.md, "Measured results": the ``mavguide-sitl fidelity`` manoeuvres
and the dataflash log), with its tolerance, or physics:

* arming delay 2 s with the motors at zero (RCOU 1000 to +2.09 s), then 0.5 s (MOT_SPOOL_TIME) of
  spin-up to MOT_SPIN_MIN with no thrust (CTUN ThO 0), then the thrust asked at once (ThO 0.5 at
  +2.59 s, NOT_LANDED at +2.50 s); thrust 0.5 level: climb > 0.1 m 2.85 s after arming; a ~0.3 s
  dead time at a hand-over after the vehicle idled on the ground;
* EXTENDED_SYS_STATE.landed_state ON_GROUND through arming, the arming delay and the spool-up,
  IN_AIR from +2.55 s (before the vehicle has risen), never TAKEOFF in GUIDED_NOGPS;
* MOT_THST_HOVER reads 0.39 while the vehicle hovers at 0.369;
* GUID_OPTIONS 8, from hover, thrust 0.7: 3.88 / 6.88 / 9.43 / 10.20 m/s climb after
  0.5 / 1.05 / 2.05 / 3.05 s; pitch -15 deg with thrust hover / cos 15 deg (hover = the throttle it
  really hovers at): 3.71 m/s after 2 s, climbing at 0.53 m/s;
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


def climb_0_1_m_time(s: Sim, max_s: float = 10.0) -> float:
    """When the reported position (LOCAL_POSITION_NED) has risen 0.1 m: the fidelity's lift-off."""
    d0 = float(s.reported().p_ned[2])
    return s.run_until(lambda s: float(s.reported().p_ned[2]) < d0 - 0.1, max_s, "climb of 0.1 m")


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
def test_motors_at_zero_for_2_s_then_spin_up_for_0_5_s_then_the_thrust_asked():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        t_arm = s.t_arm
        s.fly(q_euler_deg(), 0.5)  # asked for at once, as the fidelity manoeuvre (a) does
        throttle: list[tuple[float, float]] = []
        while s.t < t_arm + 2.5 - 0.01:  # the steps that start before +2.5 s (100 Hz autopilot ticks)
            s.step()
            throttle.append((s.t - t_arm, float(s.sitl._thr[0])))
            assert s.sitl.quad.landed[0]
        assert max(t for dt, t in throttle if dt < 2.0 - 0.01) == 0.0  # RCOU 1000 until +2.09 s
        assert max(t for _, t in throttle) <= 0.1  # spin-up to MOT_SPIN_MIN: ThO 0, no lift
        s.run(0.02)
        assert float(s.sitl._thr[0]) == pytest.approx(0.5)  # ThO = the thrust asked (0.5 at +2.59 s)
        # real SITL: climb > 0.1 m (LOCAL_POSITION_NED) 2.85 s after arming (2.90 s at speed-up 5)
        assert climb_0_1_m_time(s) - t_arm == pytest.approx(2.85, abs=0.15)
        assert "Hit ground" not in s.output()


def test_the_spin_up_takes_mot_spool_time():
    with armed_sim(params={"GUID_OPTIONS": 8, "MOT_SPOOL_TIME": 1.0}) as s:
        s.fly(q_euler_deg(), 1.0)
        s.run_until(lambda s: s.t >= s.t_arm + 2.0 + 0.95, 5.0)
        assert float(s.sitl._thr[0]) <= 0.1 and s.sitl.quad.landed[0]  # still spinning up
        assert s.landed_state == MAV_LANDED_STATE_ON_GROUND
        s.run(0.07)
        assert float(s.sitl._thr[0]) == pytest.approx(1.0)
        assert s.landed_state == MAV_LANDED_STATE_IN_AIR


def test_hand_over_after_idling_on_the_ground_has_a_spool_dead_time():
    # the pilot armed, the companion took over 3 s later: real SITL still showed ~0.3 s of dead time
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        s.run_until(lambda s: s.t >= s.t_arm + 3.0, 5.0)
        assert s.sitl.quad.landed[0] and s.landed_state == MAV_LANDED_STATE_ON_GROUND
        t_hand = s.t
        s.fly(q_euler_deg(), 0.7)
        dead = climb_0_1_m_time(s) - t_hand
        assert 0.15 <= dead <= 0.45


def test_landed_state_on_ground_through_the_spool_up_then_in_air_never_takeoff():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        assert s.landed_state == MAV_LANDED_STATE_ON_GROUND  # armed, nothing asked
        s.fly(q_euler_deg(), 0.6)
        seen: list[tuple[float, int]] = []
        while s.t < s.t_arm + 2.45:  # arming delay and spool-up: ON_GROUND throughout
            s.step()
            seen.append((s.t - s.t_arm, s.landed_state))
        assert {ls for _, ls in seen} == {MAV_LANDED_STATE_ON_GROUND}
        # real SITL: IN_AIR at +2.55 s (NOT_LANDED +2.50 s), ~0.35 s before it has risen 0.1 m
        t_air = s.run_until(lambda s: s.landed_state == MAV_LANDED_STATE_IN_AIR, 0.2) - s.t_arm
        assert t_air == pytest.approx(2.55, abs=0.06)
        assert -float(s.truth()[0][2]) < 0.02
        climb_to(s, 2.0, 0.6)
        assert s.landed_state == MAV_LANDED_STATE_IN_AIR
        assert s.set_mode(LAND) == 0
        s.fly(None)
        s.run(0.2)
        assert s.landed_state == MAV_LANDED_STATE_LANDING
        states = set()
        while s.sitl.ap.armed:
            s.step()
            states.add(s.landed_state)
            assert s.t < s.t_arm + 40.0, "land and disarm"
        assert MAV_LANDED_STATE_TAKEOFF not in states
        assert s.sitl.quad.landed[0] and s.landed_state == MAV_LANDED_STATE_ON_GROUND


def test_landed_state_takeoff_during_a_nav_takeoff_climb_in_guided():
    # ArduCopter reports TAKEOFF only while a user take-off runs (GCS_MAVLINK_Copter::landed_state,
    # Mode::is_taking_off); GUIDED's NAV_TAKEOFF is one. Before it, ON_GROUND through the spool-up.
    with Sim(quick_boot=True) as s:
        s.run_until(lambda s: s.sitl.ap.ekf_ready, 3.0, "position estimate")
        assert s.set_mode(4) == 0 and s.arm() == 0  # GUIDED
        t_arm = s.t
        assert s.sitl.ap.takeoff(3.0) == 0
        while s.t < t_arm + 2.45:
            s.step()
            assert s.landed_state == MAV_LANDED_STATE_ON_GROUND  # arming delay, spool-up
        s.run_until(lambda s: s.landed_state == MAV_LANDED_STATE_TAKEOFF, 3.0, "TAKEOFF")
        s.run_until(lambda s: s.landed_state == MAV_LANDED_STATE_IN_AIR, 20.0, "IN_AIR")
        assert -float(s.truth()[0][2]) > 2.0


# --- 5. hover throttle ------------------------------------------------------------------------------------
def test_true_hover_throttle_is_6_percent_below_mot_thst_hover():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 2.0, 0.6)
        thr = hover_in_altitude_hold(s, 12.0)
        hover = float(np.mean(thr))
        param = s.sitl.ap.params["MOT_THST_HOVER"]
        # real SITL: MOT_THST_HOVER 0.39, hovering at 0.369
        assert param == pytest.approx(0.39, abs=0.005)
        assert hover == pytest.approx(0.369, abs=0.01)
        assert hover / param == pytest.approx(0.369 / 0.39, abs=0.015)
        assert float(np.std(thr)) < 0.01  # a steady hover


def test_hover_param_exact_makes_them_equal():
    with armed_sim(params={"GUID_OPTIONS": 8}, hover_param_exact=True) as s:
        climb_to(s, 2.0, 0.6)
        hover = float(np.mean(hover_in_altitude_hold(s, 12.0)))
        assert hover / s.sitl.ap.params["MOT_THST_HOVER"] == pytest.approx(1.0, abs=0.015)


# --- 7. responses fitted to the real SITL -----------------------------------------------------------------
def test_throttle_0_7_from_hover_climbs_like_real_sitl():
    real = {0.5: 3.88, 1.05: 6.88, 2.05: 9.43, 3.05: 10.20}  # climb rate (m/s) after t s
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 2.0, 0.6)
        hover_in_altitude_hold(s, 6.0)
        assert abs(s.reported().v_ned[2]) < 0.1
        s.param("GUID_OPTIONS", 8)
        s.fly(q_euler_deg(), 0.7)
        t0 = s.t
        for t, v in real.items():
            s.run_until(lambda s, t=t: s.t >= t0 + t, 4.0)
            assert -s.reported().v_ned[2] == pytest.approx(v, rel=0.05), t


def test_pitch_minus_15_deg_with_thrust_hover_over_cos_15_like_real_sitl():
    with armed_sim(params={"GUID_OPTIONS": 8}) as s:
        climb_to(s, 3.0, 0.6)
        # the throttle it really hovers at (also past the yaw alignment, 3.5 s after arming)
        hover = float(np.mean(hover_in_altitude_hold(s, 6.0)))
        v0 = s.reported().v_ned
        assert np.hypot(v0[0], v0[1]) < 0.05
        s.param("GUID_OPTIONS", 8)
        s.fly(q_euler_deg(pitch=-15.0), hover / math.cos(math.radians(15.0)))
        s.run(2.0)
        v = s.reported().v_ned
        assert v[0] == pytest.approx(3.71, rel=0.05)  # real: 3.71 m/s (3.73 at speed-up 5)
        assert abs(v[1]) < 0.2
        assert -v[2] == pytest.approx(0.53, abs=0.1)  # real: climbing at 0.53 m/s (angle boost)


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
