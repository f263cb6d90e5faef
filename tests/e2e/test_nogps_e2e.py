"""End-to-end, issue 11 part 3: GPS-denied flights against the SITL's ``--no-gps`` personality
(external navigation: LOCAL_POSITION_NED flows, no EKF origin until SET_GPS_GLOBAL_ORIGIN, GUIDED
refused and GUIDED_NOGPS allowed), the real service as a subprocess, UDP on 127.0.0.1.

* an indoor mission in MAV_FRAME_LOCAL_NED with local obstacles, flown with no origin at all;
* a global (lat/lon) mission after ``vehicle.set_origin`` gave the vehicle its origin.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    assert_commanded_only_when_armed_and_guided,
    read_truth,
    run_until_exit_0,
    start_service,
    waypoints_in_order,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
INDOOR = ROOT / "missions" / "indoor.waypoints"
INDOOR_OBSTACLES = ROOT / "missions" / "indoor-obstacles.yaml"
PAPER = ROOT / "missions" / "paper.waypoints"
# indoor.waypoints' rows 3-6 (frame 1: x = N, y = E, z = D from the EKF origin)
INDOOR_W_NED = np.array([[0, 0, -1.2], [4, 0, -1.2], [4, 4, -1.2], [0, 4, -1.2]], dtype=float)
PAPER_W_NED = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)


def config(tmp: Path, port: int, mission: Path, *, time_scale: float, obstacles: Path | None = None,
           extra: str = "") -> Path:
    cfg = tmp / "config.yaml"
    obs = f", obstacles: '{obstacles}'" if obstacles is not None else ""
    cfg.write_text(
        f"link: {{connection: 'udpout:127.0.0.1:{port}', time_scale: {time_scale:g}}}\n"
        f"mission: {{file: '{mission}'{obs}}}\n"
        "behaviour: {set_guid_options: true, end: hover, exit_when_hovering_s: 1}\n"
        "log: {directory: logs}\n" + extra)
    return cfg


def test_an_indoor_local_ned_mission_flies_with_no_ekf_origin(tmp_path: Path, sitl_factory: Any) -> None:
    """No origin ever exists: the service plans the frame-1 mission and the ekf_origin obstacles as
    they stand, takes off in GUIDED_NOGPS and flies the 4 m square at 1 m/s to its end, outside the
    column; the vehicle never had an origin (the SITL announced none)."""
    sitl = sitl_factory("--quick-boot", "--no-gps", "--speedup", "4", log="truth.npz")
    out = run_until_exit_0(tmp_path, config(tmp_path, sitl.port, INDOOR, time_scale=4.0,
                                            obstacles=INDOOR_OBSTACLES))
    assert "EKF origin: unknown" in out and "no EKF origin (GPS-denied)" in out
    assert "mission: 4 waypoints, 2 obstacles" in out
    assert "waypoint 4/4 reached: mission complete" in out
    assert "EKF origin set" not in sitl.output()
    z = read_truth(sitl)
    p = z["p_ned"]
    assert waypoints_in_order(p, INDOOR_W_NED, radius_m=0.6)
    # the column (N 1.6..2.4, E -1.4..-0.8, the file's box): never entered
    inside = (p[:, 0] > 1.6) & (p[:, 0] < 2.4) & (p[:, 1] > -1.4) & (p[:, 1] < -0.8) & (p[:, 2] > -3.0)
    assert not inside.any()
    assert_commanded_only_when_armed_and_guided(z)


def test_a_global_mission_flies_after_set_origin(tmp_path: Path, sitl_factory: Any) -> None:
    """The paper's lat/lon square on a vehicle without GPS: refused without an origin (nothing armed),
    flown once vehicle.set_origin gives the vehicle the SITL's home as its origin."""
    sitl = sitl_factory("--quick-boot", "--no-gps", "--speedup", "4", log="truth.npz")
    refused = start_service(tmp_path, config(tmp_path, sitl.port, PAPER, time_scale=4.0))
    try:
        code = refused.wait(120)
    finally:
        refused.stop()
    assert code == 1, refused.text()[-3000:]
    assert "has no EKF origin (GPS_GLOBAL_ORIGIN)" in refused.text()
    assert "nothing was commanded" in refused.text()
    run2 = tmp_path / "second"
    run2.mkdir()
    out = run_until_exit_0(run2, config(run2, sitl.port, PAPER, time_scale=4.0,
                                 extra="vehicle: {set_origin: '-35.363261, 149.165230, 584'}\n"))
    assert "the vehicle has no EKF origin: setting it to -35.3632610, 149.1652300, 584.00 m" in out
    assert "EKF origin (GPS_GLOBAL_ORIGIN): -35.3632610, 149.1652300, 584.00 m AMSL" in out
    assert "waypoint 4/4 reached: mission complete" in out
    z = read_truth(sitl)
    # the origin is the home the SITL stands on, so the square lies where the file puts it around it
    assert waypoints_in_order(z["p_ned"], PAPER_W_NED, radius_m=1.0)
    assert_commanded_only_when_armed_and_guided(z)
