"""`mavguide run` on its defaults against a real ArduCopter SITL (issue 9, section 3).

Each test: the real SITL (``--model + -w --defaults copter.parm -I0 --serial0 tcp:0``, home = the
mission's home row) and the service (``python -m mavguide run --config FILE`` over
tcp:127.0.0.1:5760) in one private network namespace; then the autopilot's dataflash log (the SIM
records: the simulated vehicle itself) is the truth. Wall-clock timeouts are only upper bounds: every
wait is for an event (the service's exit, the vehicle's disarmed heartbeat).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from ardupilot_helpers import (
    Geo,
    Watcher,
    clearance,
    load_obstacles_in_frame,
    read_mission,
    read_truth,
    run_service,
    speedup,
    tlog_points,
    write_config,
)

from sitl.fidelity import RealSitl

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "missions" / "paper.waypoints"
PAPER_OBSTACLES = REPO / "missions" / "paper-obstacles.yaml"
BELITO = REPO / "tests" / "e2e" / "data" / "4belito_uav-cyber-sim_mission.waypoints"
LAMBDA = 0.5          # waypoint radius (the config's guidance.radius_m default)
FLIGHT_LEVEL = 1.0    # the paper mission's height (m above home)


def _wall(vehicle_s: float) -> float:
    return vehicle_s / speedup() + 60.0


def _land_and_disarm(w: Watcher) -> bool:
    """After the service: LAND (if still armed) and wait for the disarm, so the log is closed."""
    w.pump(0.5)
    if w.armed:
        w.set_mode(9)
    return w.wait_disarmed(_wall(120))


def _flight_folder(tmp: Path) -> Path:
    folders = sorted((tmp / "logs").glob("flight-*"))
    assert folders, "the service wrote no flight log"
    return folders[-1]


def test_paper_mission_on_real_arducopter(tmp_path: Path, real_sitl: Callable[..., RealSitl]) -> None:
    from mavguide.service.flightlog import read_flight_csv

    mission = read_mission(PAPER)
    assert mission.home is not None
    home = mission.home
    sitl = real_sitl(f"{home.lat},{home.lon},{home.alt:g},0")
    w = Watcher()
    try:
        cfg = write_config(tmp_path, PAPER, speedup(), PAPER_OBSTACLES, ", exit_when_hovering_s: 2")
        code, out = run_service(tmp_path, cfg, _wall(300))
        disarmed = _land_and_disarm(w)
    finally:
        w.close()
        sitl.stop()
    print(out[-4000:])
    assert code == 0, out[-3000:]
    assert disarmed, "the vehicle did not land and disarm after the service"
    folder = _flight_folder(tmp_path)
    log = read_flight_csv(folder / "flight.csv")
    t_end = float(log["time_boot_s"][-1])             # the service's last step (vehicle time)
    df = sitl.dataflash()
    assert df is not None, "no dataflash log"
    z = read_truth(df)

    # frames: mission home row, vehicle home, EKF origin (as the vehicle sent them)
    points = {"mission_home": home, **tlog_points(folder / "mavlink.tlog")}
    for k in ("vehicle_home", "ekf_origin"):
        if k in points:
            off = home.ned(np.array([points[k].lat]), np.array([points[k].lon]), np.array([points[k].alt]))[0]
            print(f"{k} in mission-home NED: {np.round(off, 3)}")

    # waypoints in order (the service's index steps by one up to the last) ...
    wi = log["waypoint_index"][log["waypoint_index"] >= 0].astype(int)
    assert wi[0] == 0 and set(np.diff(wi)) <= {0, 1} and wi[-1] == len(mission.waypoints) - 1
    # ... and the true position passes each within lambda, in order
    sel = (z.t >= z.t_arm) & (z.t <= t_end)
    p = z.ned(Geo(home.lat, home.lon, z.ground_alt))[sel]
    wps = mission.ned(z.ground_alt)
    hit: list[int] = []
    for j, wp in enumerate(wps):
        d = np.linalg.norm(p - wp, axis=1)
        start = hit[-1] if hit else 0
        i = np.flatnonzero(d[start:] < LAMBDA + 0.05)
        assert len(i), f"w{j + 1} {np.round(wp, 2)} never reached (closest {d[start:].min():.2f} m)"
        hit.append(start + int(i[0]))

    # no ground strike after take-off
    t_lift = z.liftoff()
    assert np.isfinite(t_lift), "never left the ground"
    hits = z.hits(t_lift, t_end)
    h = z.height[sel]
    print(f"lift-off {t_lift - z.t_arm:.2f} s after arming; max height {h.max():.2f} m; hits {hits}")
    assert not hits, f"ground strike after take-off: {hits}"
    # after the climb the height stays within [0.6, 1.5] m of the 1 m flight level
    i_climb = np.flatnonzero(h >= 0.6)
    assert len(i_climb), f"never climbed to 0.6 m (max {h.max():.2f} m)"
    after = h[i_climb[0]:]
    assert after.max() <= FLIGHT_LEVEL + 0.5, f"height up to {after.max():.2f} m (flight level 1 m)"
    assert after.min() >= FLIGHT_LEVEL - 0.4, f"height down to {after.min():.2f} m after the climb"
    # tilt within ANGLE_MAX
    name, amax = z.angle_max_deg()
    tilt = z.tilt_deg[(z.att_t >= z.t_arm) & (z.att_t <= t_end)]
    print(f"tilt max {tilt.max():.1f} deg ({name} {amax:g} deg)")
    assert tilt.max() <= amax + 0.5, f"tilt {tilt.max():.1f} deg beyond {name} = {amax:g} deg"
    # obstacles in their declared frame: never inside, closest approach >= 0.5 m
    frame, ref, obs = load_obstacles_in_frame(PAPER_OBSTACLES, points)
    cl = clearance(obs, z.ned(ref)[sel])
    print(f"obstacles in frame {frame}: " + ", ".join(f"{k} {d:.2f} m" for k, (d, _) in cl.items()))
    for k, (dmin, depth) in cl.items():
        assert depth <= 0.0, f"inside {k} by {depth:.2f} m"
        assert dmin >= 0.5, f"{k}: closest approach {dmin:.2f} m < 0.5 m"
    # hovering within lambda of the last waypoint at the end
    assert np.linalg.norm(p[-1] - wps[-1]) < LAMBDA, f"ended {np.linalg.norm(p[-1] - wps[-1]):.2f} m off"


def test_4belito_takeoff_and_land_on_real_arducopter(tmp_path: Path,
                                                      real_sitl: Callable[..., RealSitl]) -> None:
    mission = read_mission(BELITO)
    assert mission.home is not None
    home = Geo(mission.home.lat, mission.home.lon, 488.0)   # the home row has no altitude
    sitl = real_sitl(f"{home.lat},{home.lon},{home.alt:g},0")
    w = Watcher()
    try:
        cfg = write_config(tmp_path, BELITO, speedup())
        code, out = run_service(tmp_path, cfg, _wall(300))
        disarmed = w.wait_disarmed(_wall(120))        # LAND is the autopilot's: it disarms itself
    finally:
        w.close()
        sitl.stop()
    print(out[-4000:])
    assert code == 0, out[-3000:]
    assert "handed over: vehicle in LAND" in out
    assert disarmed, "not disarmed after LAND"
    df = sitl.dataflash()
    assert df is not None
    z = read_truth(df)
    t_land = next((t for t, m in z.modes if m == 9 and t > z.t_arm), None)
    assert t_land is not None, "LAND never selected"
    assert any(s == 0 and t > t_land for t, s in z.arm_events), "no disarm after LAND"
    sel = (z.t >= z.t_arm) & (z.t <= t_land)
    h = z.height[sel]
    top = mission.waypoints[0][1].alt      # NAV_TAKEOFF 10 m
    print(f"take-off: max {h.max():.2f} m before LAND (NAV_TAKEOFF {top:g} m)")
    assert h.max() >= top - LAMBDA, f"take-off only to {h.max():.2f} m"
    assert h.max() <= top + 1.0, f"take-off overshoot to {h.max():.2f} m (NAV_TAKEOFF {top:g} m)"
    # handed over at the waypoint
    p = z.ned(Geo(home.lat, home.lon, z.ground_alt))
    i = int(np.searchsorted(z.t, t_land))
    wp = mission.ned(z.ground_alt)[1]
    assert np.linalg.norm(p[i, :2] - wp[:2]) < LAMBDA + 0.1, \
        f"LAND at {np.round(p[i], 2)}, waypoint {np.round(wp, 2)}"
