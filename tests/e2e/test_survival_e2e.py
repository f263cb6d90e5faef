"""End-to-end survival (issue 6): the real SITL with fault injection (``sitl_factory`` keywords, see
tests/conftest.py) and the real service (`mavguide run`) over UDP on 127.0.0.1.

Expectations come from the fault schedule, the mission file, the thrust box and the SITL's ground
truth (or the service's tlog, which records every datagram with its wall time), never from the
service's own numbers. Tests where wall time matters (latency, the stale bound) run at real time.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    MODES,
    Gcs,
    assert_commanded_only_when_armed_and_guided,
    commands_outside_guided,
    read_truth,
    start_service,
    tilt_deg,
    wait_output,
    waypoints_in_order,
    write_config,
)
from pymavlink import mavutil
from test_service_e2e import PAPER_W_NED, SQUARE, _bundled

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

HOME = (-35.363261, 149.165230, 584.0)
# the paper's thrust box: |F| <= 20 N on 1 kg -> throttle <= t_hover 20 / (m g) (t_hover = 0.4)


def _sitl_time(sitl: Any, pattern: str) -> float:
    """Simulated time of the first SITL output line matching ``pattern`` (lines are ``[   t.tt] text``)."""
    m = re.search(r"\[\s*([0-9.]+)\]\s[^\n]*" + pattern, sitl.output())
    assert m, f"no {pattern!r} in the SITL's output:\n{sitl.output()[-2000:]}"
    return float(m.group(1))


def _tlog(tmp_path: Path) -> list[tuple[float, bool, Any]]:
    """(wall time, outgoing, message) of every message in the service's tlog."""
    path = next((tmp_path / "logs").glob("flight-*/mavlink.tlog"))
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            break
        if m.get_type() != "BAD_DATA":
            out.append((float(m._timestamp), m.get_srcComponent() == 191, m))
    conn.close()
    return out


def _penetration_depths(p_ned: np.ndarray, obstacles_file: Path) -> dict[str, float]:
    """Deepest true position inside each obstacle (> 0 means inside; A p <= b is the interior)."""
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import load_obstacles

    depths = {}
    for ob in load_obstacles(obstacles_file, origin=GeoPoint(*HOME)):
        A, b = np.asarray(ob.polytope.A), np.asarray(ob.polytope.b)
        depths[ob.name] = float(np.min(b[None, :] - p_ned @ A.T, axis=1).max())
    return depths


def test_lossy_slow_link_paper_mission_completes_without_penetration(tmp_path: Path,
                                                                     sitl_factory: Any) -> None:
    """20 % loss both ways and 50 ms +- 20 ms of latency both ways, real time, flown with the
    delay-aware guidance (``profile: recommended``, whose delay_compensation flies from the state
    predicted for when each command acts, with the link's round trip measured by TIMESYNC).

    The bound this one flight can keep: ``mavguide-sitl montecarlo-link`` flies the same link 100
    times (runs drawn from the paper's Table 1 uncertainty, gusts): 0/100 entered an obstacle, the
    least clearance over the runs 0.9 m (docs/link.md). The paper's guidance on the same link entered
    one in 1/100 (and the recommended one without the compensation in 10/100), which is why this
    test, with the paper's guidance, failed now and then. The stale bound is raised to 1 s: at 20 %
    loss five samples in a row (the default 0.5 s) are lost about once in 3000 samples. The end:
    still (|v| < 0.3 m/s) within 0.5 m of w4 for 10 s of vehicle time, then the service exits 0 (the
    limit cycle the paper's guidance kept there on such a link is gone)."""
    mission, obstacles = _bundled("paper.waypoints"), _bundled("paper-obstacles.yaml")
    sitl = sitl_factory("--quick-boot", log="truth.npz", loss=20, latency=50, jitter=20, fault_seed=3)
    cfg = write_config(tmp_path, sitl.port, mission, obstacles=obstacles,
                       extra="guidance: {profile: recommended}\n"
                             "behaviour: {set_guid_options: true, exit_when_hovering_s: 10}\n"
                             "failsafe: {stale_position_s: 1.0}")
    svc = start_service(tmp_path, cfg)
    try:
        code = svc.wait(180)
    finally:
        svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "FAILSAFE: position stale" not in out
    assert "hovered at the last waypoint for 10 s" in out
    assert re.search(r"link round trip \d+ ms", out), out[-2000:]      # the delay it flew with
    assert "SITL faults (seed 3)" in sitl.output()
    z = read_truth(sitl)
    p, t = z["p_ned"], z["t_s"]
    assert waypoints_in_order(p, PAPER_W_NED)
    t_end = float(np.asarray(z["cmd_t_s"]).max())
    hover = (t > t_end - 9.0) & (t <= t_end)
    assert np.linalg.norm(p[hover] - PAPER_W_NED[3], axis=1).max() < 0.5   # hovering at w4
    for name, depth in _penetration_depths(p, obstacles).items():
        assert depth <= 1e-3, f"inside {name} by {depth:.3f} m"
    assert len(commands_outside_guided(z)) == 0
    assert np.asarray(z["cmd_thrust"]).max() <= 1.0 + 1e-9
    assert tilt_deg(np.asarray(z["cmd_q"])).max() <= 30.0 + 0.5       # ANGLE_MAX (limits: vehicle)


def _fly_square(tmp_path: Path, sitl_factory: Any, speedup: float, extra: str = "",
                **faults: Any) -> tuple[Any, Any]:
    sitl = sitl_factory("--quick-boot", "--speedup", f"{speedup:g}", log="truth.npz", **faults)
    cfg = write_config(tmp_path, sitl.port, SQUARE, time_scale=speedup,
                       extra="behaviour: {set_guid_options: true" + extra + "}")
    return sitl, start_service(tmp_path, cfg)


@pytest.mark.parametrize("fault", ["blackout", "freeze_position"])
def test_stale_position_failsafe_within_half_a_second_of_the_bound_and_no_resume(
        tmp_path: Path, sitl_factory: Any, fault: str) -> None:
    """Real time. From 15 s for 4 s: a blackout (nothing either way) or a frozen LOCAL_POSITION_NED
    (everything else flows). The failsafe mode (LAND) must be commanded within bound (0.5 s) + 0.5 s
    of the last sample, the service must not fly again when the link/position comes back, and no
    attitude target may reach a vehicle that is disarmed or not guided."""
    t0, dur = 15.0, 4.0
    sitl, svc = _fly_square(tmp_path, sitl_factory, 1.0, **{fault: [(t0, dur)]})
    gcs = Gcs(sitl.port)
    try:
        svc.wait_for("FAILSAFE: position stale", t0 + 20)
        assert gcs.wait_mode(MODES["LAND"], dur + 5)
        wait_output(sitl, "Land complete", 60)
        assert svc.wait(20) == 1                              # the mission failed
    finally:
        gcs.close()
        svc.stop()
    assert _sitl_time(sitl, "mode GUIDED_NOGPS, armed") < t0 - 3.0     # it was flying before
    log = _tlog(tmp_path)
    t_last_pos = max(t for t, out, m in log if not out and m.get_type() == "LOCAL_POSITION_NED"
                     and m.time_boot_ms / 1000.0 < t0 + 0.05)
    t_land_cmd = min(t for t, out, m in log if out and m.get_type() == "COMMAND_LONG"
                     and m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE and int(m.param2) == MODES["LAND"])
    assert t_land_cmd - t_last_pos <= 0.5 + 0.5, (t_land_cmd - t_last_pos)
    assert t_land_cmd - t_last_pos >= 0.5 - 0.05                        # not before the bound either
    # the SITL's truth: no target after the failsafe, none outside guided, LAND applied
    z = read_truth(sitl)
    i_land = int(np.argmax(z["mode"] == MODES["LAND"]))
    t_land = z["t_s"][i_land]
    assert z["cmd_t_s"].max() < t_land
    assert len(commands_outside_guided(z)) == 0
    if fault == "freeze_position":                                       # the LAND got through at once
        assert t_land - t0 <= 0.5 + 0.5 + 0.1
    else:                                                                # re-sent when the link came back
        assert t0 + dur <= t_land <= t0 + dur + 1.5
    assert "resuming" not in svc.text() and "flying the mission" in svc.text()


def test_with_resume_configured_only_the_pilot_brings_the_mission_back(tmp_path: Path,
                                                                     sitl_factory: Any) -> None:
    """`behaviour.resume: true`: after a frozen position (14 s for 2 s, speedup 2) the failsafe LAND
    stands when the position flows again; only the pilot selecting GUIDED_NOGPS resumes the mission.
    The square at 5 m (LAND descends at 0.5 m/s: 10 s to the ground)."""
    t0, dur = 14.0, 2.0
    high = tmp_path / "square5.waypoints"
    high.write_text(re.sub(r"\t1\.000\t1$", "\t5.000\t1", SQUARE.read_text(), flags=re.M))
    sitl = sitl_factory("--quick-boot", "--speedup", "2", log="truth.npz", freeze_position=[(t0, dur)])
    cfg = write_config(tmp_path, sitl.port, high, time_scale=2.0,
                       extra="behaviour: {set_guid_options: true, resume: true}")
    svc = start_service(tmp_path, cfg)
    gcs = Gcs(sitl.port)
    try:
        svc.wait_for("FAILSAFE: position stale", 40)
        assert gcs.wait_mode(MODES["LAND"], 5)
        wait_output(sitl, "LOCAL_POSITION_NED flowing again", 10)
        time.sleep(1.5)                                          # 3 vehicle s with the position back
        assert "resuming" not in svc.text()
        assert gcs.mode == MODES["LAND"] and gcs.armed
        gcs.set_mode(MODES["GUIDED_NOGPS"])
        svc.wait_for("GUIDED_NOGPS again: resuming", 10)
        svc.wait_for(r"resuming[\s\S]*waypoint [0-9]/4 reached", 40)   # flown on after the resume
        svc.signal(signal.SIGTERM)
        assert svc.wait(15) == 0
    finally:
        gcs.close()
        svc.stop()
    text = svc.text()
    assert text.count("resuming") == 1 and "position jump" not in text   # no resume during SIGTERM
    z = read_truth(sitl)
    t, mode = z["t_s"], z["mode"]
    i_land = int(np.argmax(mode == MODES["LAND"]))
    i_back = i_land + int(np.argmax(mode[i_land:] == MODES["GUIDED_NOGPS"]))
    tc = np.asarray(z["cmd_t_s"])
    assert not ((tc > t[i_land]) & (tc < t[i_back])).any()      # nothing while LAND stood
    assert (tc > t[i_back]).sum() > 10                           # flying again after the pilot's choice
    assert len(commands_outside_guided(z)) == 0


def test_position_jump_is_no_violent_manoeuvre_and_the_mission_completes(tmp_path: Path,
                                                                        sitl_factory: Any) -> None:
    """At 12 s the reported position jumps 1.5 m east (an EKF reset); the vehicle does not move.
    Read as a 15 m/s drift by the incremental model (10), the MPC would answer with its full tilt.
    The guidance flies on from the new estimate, so the mission ends with the vehicle 1.5 m west of
    w4 (true position = estimate - offset). (A jump down would put the estimate below the position
    box's bottom, min_height_m above the ground, and the box rightly makes the vehicle climb.)"""
    t_jump, d_east = 12.0, 1.5
    sitl, svc = _fly_square(tmp_path, sitl_factory, 2.0, ", exit_when_hovering_s: 2",
                            position_jump=[(t_jump, 0, d_east, 0)])
    try:
        code = svc.wait(120)
    finally:
        svc.stop()
    assert code == 0, svc.text()[-3000:]
    assert re.search(r"position jump of 1\.[45]\d m", svc.text())
    assert _sitl_time(sitl, "mode GUIDED_NOGPS, armed") < t_jump - 3.0
    z = read_truth(sitl)
    tc = np.asarray(z["cmd_t_s"])
    after = (tc >= t_jump) & (tc < t_jump + 3.0)
    assert after.sum() >= 20
    thr = np.asarray(z["cmd_thrust"])[after]
    q = np.asarray(z["cmd_q"])[after]
    before = (tc >= t_jump - 3.0) & (tc < t_jump)
    # a gentle correction: the throttle stays near hover (|u_z| < 2 m/s^2 -> <= 0.4 * 11.8 / 9.81)
    assert thr.max() <= 0.4 * (9.81 + 2.0) / 9.81, thr.max()
    assert thr.min() >= 0.4 * (9.81 - 2.0) / 9.81, thr.min()
    assert tilt_deg(q).max() <= max(tilt_deg(np.asarray(z["cmd_q"])[before]).max(), 10.0) + 1.0
    # the true vehicle did not accelerate hard: vertical speed within 1 m/s over the 3 s after the jump
    t = z["t_s"]
    win = (t >= t_jump) & (t < t_jump + 3.0)
    assert np.abs(z["v_ned"][win, 2]).max() < 1.0
    w4_true = PAPER_W_NED[3] - np.array([0.0, d_east, 0.0])
    assert np.linalg.norm(z["p_ned"][-1] - w4_true) < 0.5
    assert len(commands_outside_guided(z)) == 0


def test_autopilot_restart_in_flight_hands_off_and_fails_safe(tmp_path: Path, sitl_factory: Any) -> None:
    """At 14 s the autopilot reboots (time_boot_ms from 0, STABILIZE, disarmed: the vehicle falls).
    The service notices on the first message of the new boot, stops commanding at once, re-reads the
    vehicle's state and origin, and ends the run with exit 1 (a failed mission)."""
    t_restart = 14.0
    sitl, svc = _fly_square(tmp_path, sitl_factory, 2.0, restart_at=[t_restart])
    try:
        code = svc.wait(60)
    finally:
        svc.stop()
    text = svc.text()
    assert code == 1, text[-3000:]
    assert "vehicle restarted in flight" in text
    assert "vehicle after the restart: mode STABILIZE, disarmed" in text
    assert text.count("EKF origin:") == 2                          # read again from the new boot
    assert _sitl_time(sitl, "mode GUIDED_NOGPS, armed") < t_restart - 3.0
    z = read_truth(sitl)
    # nothing reached the rebooted vehicle: the new boot's first message comes within 0.1 s
    # (10 Hz streams); allow one in flight on the loopback
    assert z["cmd_t_s"].max() < t_restart + 0.3
    assert not z["armed"][z["t_s"] > t_restart + 0.01].any()
    assert len(commands_outside_guided(z)) == 0


def test_sitl_restart_on_the_ground_is_a_fresh_start(tmp_path: Path, sitl_factory: Any) -> None:
    """`arm: pilot`: the service waits for the pilot; the SITL process restarts (same port); the
    service notices, reads everything again and waits again; the pilot arms and selects
    GUIDED_NOGPS and the mission is flown from its first waypoint."""
    sitl = sitl_factory("--quick-boot", "--speedup", "2", log="truth.npz")
    cfg = write_config(tmp_path, sitl.port, SQUARE, time_scale=2.0,
                       extra="behaviour: {set_guid_options: true, arm: pilot}")
    svc = start_service(tmp_path, cfg)
    gcs = None
    try:
        svc.wait_for("waiting for the pilot", 60)
        time.sleep(2.0)     # let the old boot's clock run ahead of where the new one will be heard
        sitl.restart()
        svc.wait_for("vehicle restarted on the ground", 15)
        svc.wait_for("starting afresh", 5)
        svc.wait_for(r"waiting for the pilot[\s\S]*waiting for the pilot", 30)
        assert svc.text().count("EKF origin:") == 2
        gcs = Gcs(sitl.port)
        gcs.set_mode(MODES["GUIDED_NOGPS"])
        assert gcs.wait_mode(MODES["GUIDED_NOGPS"], 5)
        gcs.c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                    1, 0, 0, 0, 0, 0, 0)
        svc.wait_for("flying the mission", 10)
        svc.wait_for("waypoint 1/4 reached", 30)
        svc.signal(signal.SIGTERM)
        assert svc.wait(15) == 0
    finally:
        if gcs is not None:
            gcs.close()
        svc.stop()
    z = read_truth(sitl)                       # the second process's truth: it flew w1 from the ground
    p = z["p_ned"]
    assert -p[0, 2] < 0.1 and np.linalg.norm(p - PAPER_W_NED[0], axis=1).min() < 0.5
    assert len(commands_outside_guided(z)) == 0


def test_sigkill_in_flight_guid_timeout_levels_and_holds_altitude(tmp_path: Path, sitl_factory: Any) -> None:
    """SIGKILL leaves no time for a hand-over: the SITL's GUID_TIMEOUT (3 s of vehicle time without a
    target) must level the vehicle and hold its altitude, in the guided mode. (SIGTERM, the hand-over
    to LAND first: tests/e2e/test_service_e2e.py::test_sigterm_hands_the_vehicle_to_land_then_exits_0.)"""
    sitl, svc = _fly_square(tmp_path, sitl_factory, 2.0)
    try:
        # in level flight on leg 2: the vehicle keeps the last thrust until GUID_TIMEOUT, so a kill
        # while it still settles onto the flight level after the climb (a descent of 0.3 m/s with a
        # thrust just under hover, at 1 m) can reach the ground within those 3 s, real or simulated
        svc.wait_for("waypoint 2/4 reached", 60)
        svc.signal(signal.SIGKILL)
        svc.wait(10)
        time.sleep(6.0)                                           # 12 s of vehicle time at speedup 2
    finally:
        svc.stop()
    z = read_truth(sitl)
    t = z["t_s"]
    t_last = float(np.asarray(z["cmd_t_s"]).max())
    assert t[-1] > t_last + 8.0
    held = (t > t_last + 3.0 + 1.0) & (t < t_last + 8.0)          # 1 s after the timeout to settle
    assert tilt_deg(z["q_frd2ned"][held]).max() < 2.0             # level
    d = z["p_ned"][held, 2]
    assert d.max() - d.min() < 0.3 and np.abs(z["v_ned"][held, 2]).max() < 0.2   # altitude held
    assert -d.mean() > 0.3                                        # still in the air
    assert np.all(z["armed"][held]) and np.all(np.isin(z["mode"][held], (MODES["GUIDED_NOGPS"],)))
    assert_commanded_only_when_armed_and_guided(z)
