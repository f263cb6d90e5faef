"""`mavguide run` on its defaults against a real ArduCopter SITL (issue 9, section 3).

Each test: the real SITL (``--model + -w --defaults copter.parm -I0 --serial0 tcp:0``, home = the
mission's home row) and the service (``python -m mavguide run --config FILE`` over
tcp:127.0.0.1:5760) in one private network namespace; then the autopilot's dataflash log (SIM: the
simulated vehicle itself) is the truth, and the obstacles are placed in the frame their file declares.
Wall-clock timeouts are only upper bounds: every wait is for an event (the service's exit, the
vehicle's disarmed heartbeat).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sitl.fidelity import PAPER_HOME, env_speedup, fly_mission_real, mission_figures, read_mission

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "missions" / "paper.waypoints"
PAPER_OBSTACLES = REPO / "missions" / "paper-obstacles.yaml"
BELITO = REPO / "tests" / "e2e" / "data" / "4belito_uav-cyber-sim_mission.waypoints"
LAMBDA = 0.5          # waypoint radius (the config's guidance.radius_m default)
FLIGHT_LEVEL = 1.0    # the paper mission's height (m above home)
LAND = 9


def _assert_paper_square_flown(run: Any, obstacles: Path, min_clearance_m: float) -> dict[str, Any]:
    """What both paper-square flights assert: exit 0, waypoints in order, no ground strike, the
    height band after the climb, the tilt within the vehicle's limit, no obstacle entered (in its
    declared frame) with at least ``min_clearance_m``, hovering within lambda of w4 at the end."""
    f = mission_figures(run, PAPER, obstacles, LAMBDA)
    print(run.out[-3000:])
    print(json.dumps(f, indent=1, default=str))
    assert run.code == 0, run.out[-3000:]
    # waypoints in order: the service's index steps by one up to the last, and the true position
    # passes each within lambda, in order
    assert f["index_in_order"]
    assert f["waypoints_reached"] == f["waypoints"] == 4
    assert not f["hits"], f"ground strike after take-off: {f['hits']}"
    # after the climb the height stays within [0.6, 1.5] m of the 1 m flight level
    assert f["min_height_after_climb_m"] >= FLIGHT_LEVEL - 0.4
    assert f["max_height_after_climb_m"] <= FLIGHT_LEVEL + 0.5
    assert run.angle_max is not None
    name, amax = run.angle_max
    assert f["tilt_max_deg"] <= amax + 0.5, f"tilt {f['tilt_max_deg']:.1f} deg beyond {name} = {amax:g}"
    assert max(f["inside_depth_m"].values()) <= 0.0, f["inside_depth_m"]
    assert f["min_clearance_m"] >= min_clearance_m, f["clearance_m"]
    # hovering within lambda of the last waypoint at the end
    assert f["end_error_m"] < LAMBDA
    return f


def test_paper_mission_on_real_arducopter(tmp_path: Path, netns: tuple[Path, Path]) -> None:
    run = fly_mission_real(*netns, env_speedup(), tmp_path, PAPER, PAPER_OBSTACLES, PAPER_HOME,
                           ", exit_when_hovering_s: 2")
    _assert_paper_square_flown(run, PAPER_OBSTACLES, 0.5)


def test_4belito_takeoff_and_land_on_real_arducopter(tmp_path: Path, netns: tuple[Path, Path]) -> None:
    mission = read_mission(BELITO)
    assert mission.home is not None
    home = f"{mission.home.lat},{mission.home.lon},488,0"       # the home row has no altitude
    run = fly_mission_real(*netns, env_speedup(), tmp_path, BELITO, None, home, land=False)
    print(run.out[-3000:])
    assert run.code == 0, run.out[-3000:]
    assert "handed over: vehicle in LAND" in run.out
    z = run.truth
    assert z is not None
    t_land = next((t for t, m in z.modes if m == LAND and t > z.t_arm), None)
    assert t_land is not None, "LAND never selected"
    assert any(s == 0 and t > t_land for t, s in z.arm_events), "no disarm after LAND"
    h = z.height[(z.t >= z.t_arm) & (z.t <= t_land)]
    top = mission.waypoints[0][1].alt      # NAV_TAKEOFF 10 m
    print(f"take-off: max {h.max():.2f} m before LAND (NAV_TAKEOFF {top:g} m)")
    assert h.max() >= top - LAMBDA, f"take-off only to {h.max():.2f} m"
    assert h.max() <= top + 1.0, f"take-off overshoot to {h.max():.2f} m (NAV_TAKEOFF {top:g} m)"
    # handed over at the waypoint, 5 m north
    i = int(np.searchsorted(run.t, t_land))
    wp = mission.ned(z.ground_alt)[1]
    at = run.p_home[min(i, len(run.p_home) - 1)]
    assert np.linalg.norm(at[:2] - wp[:2]) < LAMBDA + 0.1, \
        f"LAND at {np.round(at, 2)}, waypoint {np.round(wp, 2)}"


@pytest.mark.parametrize("layout", ["paper-obstacles.yaml", "layout-corners.yaml"])
def test_recommended_profile_on_real_arducopter(tmp_path: Path, netns: tuple[Path, Path],
                                                layout: str) -> None:
    """Issue 10: the recommended profile (vehicle limits, braking-aware perception, the decelerated
    approach) on the paper's square, with the paper's obstacles and with boxes 1 m beyond w2 and w3
    (where the paper's method collides in every Monte Carlo run): no obstacle entered, waypoints in
    order, and the end within lambda (no overshoot beyond the last waypoint's ball)."""
    obstacles = REPO / "missions" / layout
    run = fly_mission_real(*netns, env_speedup(), tmp_path, PAPER, obstacles, PAPER_HOME,
                           ", exit_when_hovering_s: 2", profile="recommended")
    f = _assert_paper_square_flown(run, obstacles, 0.3)
    assert "Traceback" not in run.out
    # once at the last waypoint the vehicle stays within its ball (the paper's end overshoots by metres)
    w4 = np.asarray(f["last_waypoint_ned"])
    i_end = int(np.argmax(np.linalg.norm(run.p_home - w4, axis=1) < LAMBDA))
    after = np.linalg.norm(run.p_home[i_end:] - w4, axis=1)
    print(f"after reaching w4: farthest {after.max():.2f} m")
    assert after.max() <= LAMBDA + 0.1
