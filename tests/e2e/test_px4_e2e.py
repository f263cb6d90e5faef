"""End-to-end on PX4: the real SITL with its PX4 personality (``python -m sitl --autopilot px4``) and
the real service (``mavguide run`` / ``mavguide demo --autopilot px4``) as subprocesses, MAVLink over
UDP on 127.0.0.1. Expectations come from the mission files, px4-notes.md's measured PX4 behaviour
(docs/px4.md) and the SITL's ground truth (its CSV log: PX4's whole custom_mode).

The SITL's PX4 home is PX4 SITL's (Zurich); the bundled paper mission is placed at ArduPilot SITL's
home, so these runs give the SITL that home (``--home``), as ``mavguide demo --autopilot px4`` does.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    PX4_MODES,
    Gcs,
    command,
    px4_set_mode,
    read_csv_truth_px4,
    run_until_exit_0,
    start_service,
    thrust_outside_offboard,
    tilt_deg,
    wait_output,
    waypoints_in_order,
)
from pymavlink import mavutil

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ml = mavutil.mavlink
PAPER_HOME = "-35.363261,149.165230,584"
# the paper's w1..w4, Z-up (1,1,1) ... (1,13,1) -> NED around the mission's home (= the SITL's home)
PAPER_W_NED = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)


def _bundled(name: str) -> Path:
    import mavguide.missions as m

    return Path(m.__file__).parent / name


MISSION, OBSTACLES = _bundled("paper.waypoints"), _bundled("paper-obstacles.yaml")


def _px4_sitl(sitl_factory: Any, speedup: float) -> Any:
    return sitl_factory("--autopilot", "px4", "--speedup", f"{speedup:g}", "--home", PAPER_HOME,
                        "--obstacles", str(OBSTACLES), log="truth.csv")


def _config(tmp: Path, port: int, speedup: float, behaviour: str, extra: str = "") -> Path:
    cfg = tmp / "config.yaml"
    cfg.write_text(f"link: {{connection: 'udpout:127.0.0.1:{port}', time_scale: {speedup:g}}}\n"
                   f"mission: {{file: '{MISSION}', obstacles: '{OBSTACLES}'}}\n"
                   "guidance: {profile: recommended}\n"
                   f"behaviour: {{{behaviour}}}\nlog: {{directory: logs}}\n{extra}")
    return cfg


def _truth(sitl: Any) -> dict[str, np.ndarray]:
    sitl.stop()
    return read_csv_truth_px4(sitl.log_path)


def _mode_times(z: dict[str, np.ndarray], name: str) -> np.ndarray:
    return z["t_s"][z["mode"] == PX4_MODES[name]]


def _assert_no_obstacle_entered(p: np.ndarray) -> None:
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import load_obstacles

    home = GeoPoint(-35.363261, 149.165230, 584.0)
    for ob in load_obstacles(OBSTACLES, origin=home):
        A, b = np.asarray(ob.polytope.A), np.asarray(ob.polytope.b)
        depth = np.min(b[None, :] - p @ A.T, axis=1)          # > 0 strictly inside
        assert depth.max() <= 1e-3, ob.name


def _assert_stream_before_arming(z: dict[str, np.ndarray]) -> None:
    """PX4 arms in OFFBOARD only with a setpoint younger than COM_OF_LOSS_T (1 s): the stream ran
    before the arming, at idle thrust, and its last setpoint before it was less than 1 s old."""
    t_arm = float(z["t_s"][np.argmax(z["armed"] > 0.5)])
    before = z["cmd_t_s"][z["cmd_t_s"] < t_arm]
    assert len(before) >= 3, "no setpoint stream before arming"
    assert t_arm - before.max() < 1.0
    assert np.all(z["cmd_thrust"][z["cmd_t_s"] < t_arm] == 0.0)       # idle on the ground


def test_px4_paper_mission_flies_to_the_end(tmp_path: Path, sitl_factory: Any) -> None:
    """arm: auto. The bundled paper mission with its obstacles, to the end: exit 0, every waypoint in
    order, no obstacle entered, thrust clamped to [0, 1] and above idle only armed in OFFBOARD, the
    hover thrust measured in the climb, Hold (AUTO.LOITER) at the end rather than PX4's offboard loss."""
    sitl = _px4_sitl(sitl_factory, 5.0)
    out = run_until_exit_0(tmp_path, _config(tmp_path, sitl.port, 5.0, "end: hover, exit_when_hovering_s: 2"))
    assert "autopilot: PX4 (from its heartbeat, HEARTBEAT autopilot 12)" in out
    assert "GUID_OPTIONS" not in out and "MOT_THST_HOVER" not in out
    assert "hover throttle measured in the climb" in out          # the estimate is logged
    assert "handed over: vehicle in AUTO.LOITER" in out
    z = _truth(sitl)
    p = z["p_ned"]
    assert waypoints_in_order(p, PAPER_W_NED, radius_m=0.5)
    _assert_no_obstacle_entered(p)
    _assert_stream_before_arming(z)
    bad = thrust_outside_offboard(z)
    assert len(bad) == 0, f"thrust while not armed in OFFBOARD at {bad[:5]} s"
    assert z["cmd_thrust"].max() <= 1.0 and z["cmd_thrust"].min() >= 0.0
    flying = z["cmd_thrust"] > 0.0
    assert tilt_deg(np.loadtxt(sitl.log_path.with_name("truth.commands.csv"), delimiter=",", skiprows=1,
                               usecols=(2, 3, 4, 5), ndmin=2)[flying]).max() <= 35.0 + 0.5
    assert len(_mode_times(z, "AUTO.RTL")) == 0                   # never PX4's offboard-loss action
    assert np.linalg.norm(p[-1] - PAPER_W_NED[3]) < 1.0          # Hold at w4


def test_px4_arming_without_the_stream_is_refused_then_the_pilot_arms_with_it(
        tmp_path: Path, sitl_factory: Any) -> None:
    """arm: pilot. A ground station's arming in OFFBOARD with no setpoint stream: TEMPORARILY_REJECTED
    (measured on PX4 SITL); the service streams level idle setpoints while it waits for the pilot, and
    the same arming is then ACCEPTED and the service flies the mission."""
    sitl = _px4_sitl(sitl_factory, 2.0)
    gcs = Gcs(sitl.port)
    svc = None
    try:
        wait_output(sitl, "Ready for takeoff!", 30)                 # PX4's own checks have passed
        assert px4_set_mode(gcs, PX4_MODES["OFFBOARD"]) == ml.MAV_RESULT_ACCEPTED     # disarmed: accepted
        assert command(gcs, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_TEMPORARILY_REJECTED
        svc = start_service(tmp_path, _config(tmp_path, sitl.port, 2.0,
                                              "arm: pilot, end: hover, exit_when_hovering_s: 1"))
        svc.wait_for("waiting for the pilot: arm and select OFFBOARD", 60)
        assert command(gcs, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ml.MAV_RESULT_ACCEPTED
        svc.wait_for("pilot handed over", 30)
        code = svc.wait(240)
    finally:
        gcs.close()
        if svc is not None:
            svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "waypoint 4/4 reached: mission complete" in out
    z = _truth(sitl)
    _assert_stream_before_arming(z)
    assert len(thrust_outside_offboard(z)) == 0
    assert waypoints_in_order(z["p_ned"], PAPER_W_NED, radius_m=0.5)
    assert "Arming denied" in sitl.output()


def test_px4_position_stream_loss_is_the_services_failsafe_before_px4s(
        tmp_path: Path, sitl_factory: Any) -> None:
    """Real time. The position stream stops in flight (a ground station turns LOCAL_POSITION_NED off
    on the shared link): the service's stale-position failsafe (0.5 s) stops the setpoints and commands
    AUTO.LAND before PX4's offboard-loss action (COM_OF_LOSS_T 1 s, then NAV_RCL_ACT's AUTO.RTL) could
    act: the vehicle goes from OFFBOARD to AUTO.LAND and never to AUTO.RTL, lands, and the run exits 1."""
    sitl = _px4_sitl(sitl_factory, 1.0)
    svc = start_service(tmp_path, _config(tmp_path, sitl.port, 1.0, "end: hover"))
    gcs = Gcs(sitl.port)
    try:
        svc.wait_for("waypoint 1/4 reached", 90)
        gcs.message_interval(32, -1)                                  # LOCAL_POSITION_NED off
        svc.wait_for("FAILSAFE: position stale", 5)
        svc.wait_for("FAILSAFE: vehicle in AUTO.LAND", 10)
        wait_output(sitl, "Disarmed by landing", 60)
        assert svc.wait(30) == 1
    finally:
        gcs.close()
        svc.stop()
    z = _truth(sitl)
    t_land = _mode_times(z, "AUTO.LAND")
    assert len(t_land) and len(_mode_times(z, "AUTO.RTL")) == 0
    t_last_cmd = z["cmd_t_s"].max()
    # the last setpoint came before LAND, and LAND came before PX4 would have missed a setpoint
    assert t_last_cmd < t_land[0] < t_last_cmd + 1.0
    assert len(thrust_outside_offboard(z)) == 0


def test_px4_service_killed_leaves_the_vehicle_to_px4s_offboard_loss(tmp_path: Path,
                                                                    sitl_factory: Any) -> None:
    """The service itself dies (SIGKILL, no failsafe of its own): PX4's offboard-loss action takes
    over after COM_OF_LOSS_T (measured 1.06-1.3 s: AUTO.RTL by NAV_RCL_ACT with no RC)."""
    sitl = _px4_sitl(sitl_factory, 1.0)
    svc = start_service(tmp_path, _config(tmp_path, sitl.port, 1.0, "end: hover"))
    try:
        svc.wait_for("waypoint 1/4 reached", 90)
        svc.signal(signal.SIGKILL)
        wait_output(sitl, "Failsafe activated", 10)
    finally:
        svc.stop()
    z = _truth(sitl)
    t_rtl = _mode_times(z, "AUTO.RTL")
    assert len(t_rtl)
    gap = t_rtl[0] - z["cmd_t_s"].max()
    # the last setpoint's age passes COM_OF_LOSS_T (1 s) at one of PX4's 100 ms checks
    assert 0.9 <= gap <= 1.2, gap


def _mission_count_and_item_0_lat(gcs: Gcs) -> tuple[int, int]:
    """MISSION_COUNT of a mission download and item 0's latitude (degE7), as a ground station asks."""
    count = item0 = None
    for _ in range(10):
        gcs.c.mav.mission_request_list_send(1, 1, 0)
        m = gcs.c.recv_match(type="MISSION_COUNT", blocking=True, timeout=1)
        if m is not None:
            count = int(m.count)
            break
    for _ in range(10):
        gcs.c.mav.mission_request_int_send(1, 1, 0, 0)
        m = gcs.c.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=1)
        if m is not None:
            item0 = int(m.x)
            break
    gcs.c.mav.mission_ack_send(1, 1, 0, 0)
    assert count is not None and item0 is not None
    return count, item0


def test_px4_mission_and_obstacles_from_the_vehicle(tmp_path: Path, sitl_factory: Any) -> None:
    """mission.source: vehicle on PX4: the same mission protocol downloads what the vehicle holds."""
    sitl = sitl_factory("--autopilot", "px4", "--speedup", "5", "--home", PAPER_HOME, "--mission",
                        str(MISSION), "--obstacles", str(OBSTACLES), log="truth.csv")
    cfg = tmp_path / "config.yaml"
    cfg.write_text(f"link: {{connection: 'udpout:127.0.0.1:{sitl.port}', time_scale: 5}}\n"
                   f"mission: {{source: vehicle, obstacles: '{OBSTACLES}'}}\n"
                   "guidance: {profile: recommended}\n"
                   "behaviour: {end: hover, exit_when_hovering_s: 1}\nlog: {directory: logs}\n")
    gcs = Gcs(sitl.port)
    try:   # PX4 has no home item: the stored mission is the file's 4 waypoints, from seq 0
        count, lat0 = _mission_count_and_item_0_lat(gcs)
        assert count == 4 and abs(lat0 - round(-35.363251988 * 1e7)) <= 1      # w1, not the home row
    finally:
        gcs.close()
    out = run_until_exit_0(tmp_path, cfg)
    assert "the vehicle holds a mission of 4 items" in out and "mission complete" in out
    z = _truth(sitl)
    assert waypoints_in_order(z["p_ned"], PAPER_W_NED, radius_m=0.5)
    _assert_no_obstacle_entered(z["p_ned"])


def test_demo_autopilot_px4_flies_the_bundled_mission(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "mavguide", "demo", "--autopilot", "px4", "--out", str(out),
                        "--speedup", "5"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Traceback" not in r.stdout + r.stderr
    assert "autopilot: PX4" in r.stdout and "mission complete" in r.stdout
    assert "PX4 personality" in (out / "sitl.log").read_text()
    z = read_csv_truth_px4(out / "sitl-truth.csv")
    assert waypoints_in_order(z["p_ned"], PAPER_W_NED, radius_m=0.5)
    _assert_no_obstacle_entered(z["p_ned"])
    assert len(thrust_outside_offboard(z)) == 0
    assert math.isfinite(float(z["p_ned"][-1, 0])) and (out / "flight.png").is_file()
