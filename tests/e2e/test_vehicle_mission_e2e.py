"""End-to-end, issue 11: the mission and fence a ground station uploaded, flown from the vehicle.

The whole chain over UDP on 127.0.0.1: MAVProxy (a real ground station) uploads a Mission Planner
mission and fence into the SITL's storage (``wp load``, ``fence load``), the real service
(``mission.source: vehicle``) downloads and flies them; ``mavguide check --vehicle`` explains them;
``mavguide mission download`` writes them back. Expectations come from the files and the SITL's
ground truth.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    MODES,
    Gcs,
    assert_commanded_only_when_armed_and_guided,
    read_truth,
    start_service,
    waypoints_in_order,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

pytest.importorskip(
    "MAVProxy", reason="MAVProxy is not installed: pip install -e '.[gcs]' installs it (the `gcs` extra)"
)
from mavproxy_gcs import MavProxy, mavproxy_script  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper.waypoints"
OBSTACLES = ROOT / "missions" / "paper-obstacles.yaml"
# paper.waypoints' w1..w4 (frame 3 at 1 m around its home row, the SITL's default home), NED
PAPER_W_NED = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)
HOME = (-35.363261, 149.165230)
M_PER_DEG_LAT = 111_132.0     # near 35 deg S; enough for a fence corner tens of metres out


def _latlon(n_m: float, e_m: float) -> tuple[float, float]:
    lat = HOME[0] + n_m / M_PER_DEG_LAT
    lon = HOME[1] + e_m / (M_PER_DEG_LAT * np.cos(np.radians(HOME[0])))
    return lat, lon


def square_fence(tmp: Path) -> Path:
    """An inclusion polygon N -10..25, E -10..25 m around home (it holds the square with room to
    spare), as a Mission Planner fence file: 4 rows of command 5001, param1 = 4 vertices."""
    rows = ["QGC WPL 110"]
    for i, (n, e) in enumerate([(-10, -10), (25, -10), (25, 25), (-10, 25)]):
        lat, lon = _latlon(n, e)
        rows.append(f"{i}\t0\t0\t5001\t4\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t0\t1")
    f = tmp / "square-fence.waypoints"
    f.write_text("\n".join(rows) + "\n")
    return f


def upload_with_mavproxy(tmp: Path, port: int, mission: Path, fence: Path | None) -> None:
    exe = mavproxy_script()
    if exe is None:
        pytest.skip("MAVProxy is importable but its mavproxy.py script is not on PATH nor next to python")
    mp = MavProxy(exe, port, tmp)
    try:
        mp.until(r"online system 1")
        mp.send(f"wp load {mission}")
        mp.until(r"Flight plan received", 60)
        if fence is not None:
            mp.send(f"fence load {fence}")
            mp.until(r"Sent all \d+ fence items", 60)
    finally:
        mp.stop()


def vehicle_config(tmp: Path, port: int, *, time_scale: float, extra: str = "") -> Path:
    cfg = tmp / "config.yaml"
    cfg.write_text(
        f"link: {{connection: 'udpout:127.0.0.1:{port}', time_scale: {time_scale:g}}}\n"
        f"mission: {{source: vehicle, obstacles: '{OBSTACLES}', vehicle_poll_s: 1.0}}\n"
        "log: {directory: logs}\n" + extra)
    return cfg


def test_mavproxy_uploads_mission_and_fence_and_the_service_flies_them(tmp_path: Path,
                                                                       sitl_factory: Any) -> None:
    """MAVProxy uploads paper.waypoints and an inclusion fence; the service downloads both before
    taking control and flies the square to its end: the waypoints in order, the fence's polygon as
    its position box, nothing commanded while disarmed or not guided."""
    sitl = sitl_factory("--quick-boot", "--speedup", "4", log="truth.npz")
    upload_with_mavproxy(tmp_path, sitl.port, PAPER, square_fence(tmp_path))
    svc = start_service(tmp_path, vehicle_config(
        tmp_path, sitl.port, time_scale=4.0,
        extra="behaviour: {set_guid_options: true, end: hover, exit_when_hovering_s: 1}\n"))
    try:
        code = svc.wait(240)
    finally:
        svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "downloading the vehicle's mission: 5/5 items" in out           # home + the file's 4 rows
    assert "the vehicle holds a mission of 4 items and a fence of 4" in out
    assert "fence: the vehicle's (4 items)" in out
    assert "mission: 4 waypoints" in out and "waypoint 4/4 reached: mission complete" in out
    # the inclusion polygon's N and E bound the position box (the origin is near home: +-1 m)
    box = next(ln for ln in out.splitlines() if "position box NED" in ln)
    lo_n, lo_e = (float(v) for v in box.split("(")[1].split(",")[:2])
    assert lo_n == pytest.approx(-10.0, abs=1.0) and lo_e == pytest.approx(-10.0, abs=1.0), box
    z = read_truth(sitl)
    assert waypoints_in_order(z["p_ned"], PAPER_W_NED, radius_m=1.0)
    assert_commanded_only_when_armed_and_guided(z)


def test_a_mission_uploaded_while_the_service_waits_for_the_pilot_is_the_one_flown(
        tmp_path: Path, sitl_factory: Any) -> None:
    """The vehicle starts with paper.waypoints stored (--mission); the service (arm: pilot) downloads
    it and waits; MAVProxy then uploads a second mission (the square's first two corners only); the
    service plans the new one before the pilot hands over, and flies it: w2 is its end."""
    sitl = sitl_factory("--quick-boot", "--speedup", "3", "--param", "GUID_OPTIONS=8", "--mission",
                        str(PAPER), log="truth.npz")
    short = tmp_path / "short.waypoints"
    short.write_text("\n".join(PAPER.read_text().splitlines()[:4]) + "\n")    # header, home, w1, w2
    svc = start_service(tmp_path, vehicle_config(
        tmp_path, sitl.port, time_scale=3.0,
        # w2, the short mission's end, is next to corner_w2: slowed by it, the paper's literal
        # reference (20) can stall ~1 m short of w2 for ever (docs/guidance.md, "reference_mode"; seen
        # here on a loaded machine), which is not what this test is about
        extra="behaviour: {arm: pilot, end: hover, exit_when_hovering_s: 1}\n"
              "guidance: {reference_mode: hold_at_waypoint}\n"))
    gcs = None
    try:
        svc.wait_for("the vehicle holds a mission of 4 items", 60)
        svc.wait_for("waiting for the pilot", 60)
        upload_with_mavproxy(tmp_path, sitl.port, short, None)
        svc.wait_for(r"the vehicle's mission changed .*: planning it", 60)
        svc.wait_for("mission: 2 waypoints", 30)
        gcs = Gcs(sitl.port)
        gcs.set_mode(MODES["GUIDED_NOGPS"])
        assert gcs.wait_mode(MODES["GUIDED_NOGPS"], 10)
        gcs.c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)    # MAV_CMD_COMPONENT_ARM_DISARM
        code = svc.wait(180)
    finally:
        if gcs is not None:
            gcs.close()
        svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "waypoint 2/2 reached: mission complete" in out
    z = read_truth(sitl)
    p = z["p_ned"]
    assert waypoints_in_order(p, PAPER_W_NED[:2], radius_m=1.0)
    assert np.linalg.norm(p - PAPER_W_NED[2], axis=1).min() > 5.0       # never went on to w3
    assert_commanded_only_when_armed_and_guided(z)


def test_check_and_mission_download_read_what_the_vehicle_holds(tmp_path: Path, sitl_factory: Any) -> None:
    """The vehicle stores paper.waypoints and the fence (preloaded, as after an upload):
    ``mavguide check --vehicle`` explains them with the file's waypoints and the fence as the box;
    ``mavguide mission download`` writes rows equal to the file's."""
    fence = square_fence(tmp_path)
    sitl = sitl_factory("--quick-boot", "--mission", str(PAPER), "--fence", str(fence))
    conn = f"udpout:127.0.0.1:{sitl.port}"
    r = subprocess.run([sys.executable, "-m", "mavguide", "check", "--vehicle", conn,
                        "--obstacles", str(OBSTACLES), "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "mission: 5/5 items" in r.stderr
    doc = json.loads(r.stdout)
    assert doc["flyable"] is True
    np.testing.assert_allclose(doc["waypoints_ned"], PAPER_W_NED, atol=0.01)   # around item 0, the home
    lo, hi = np.asarray(doc["position_box_ned"]["lo"]), np.asarray(doc["position_box_ned"]["hi"])
    # the fence (its corners placed above with a spherical metre per degree: within 0.2 m)
    np.testing.assert_allclose([lo[0], lo[1], hi[0], hi[1]], [-10, -10, 25, 25], atol=0.2)
    out = tmp_path / "got.waypoints"
    d = subprocess.run([sys.executable, "-m", "mavguide", "mission", "download", conn, "-o", str(out),
                        "--fence-out", str(tmp_path / "got-fence.waypoints")],
                       capture_output=True, text=True, timeout=120)
    assert d.returncode == 0, d.stderr[-3000:]

    def rows(path: Path) -> list[list[float]]:
        lines = path.read_text().splitlines()[1:]
        return [[float(v) for v in ln.split()[2:11]] for ln in lines if ln.strip()]

    np.testing.assert_allclose(rows(out)[1:], rows(PAPER)[1:], atol=1e-6)       # item 0 is the home
    np.testing.assert_allclose(rows(tmp_path / "got-fence.waypoints"), rows(fence), atol=1e-6)


def test_check_vehicle_without_a_vehicle_says_so_and_exits_2() -> None:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # a port where nothing answers
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        r = subprocess.run([sys.executable, "-m", "mavguide", "check", "--vehicle",
                            f"udpout:127.0.0.1:{port}", "--timeout", "2"], capture_output=True, text=True,
                           timeout=60)
    finally:
        s.close()
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "no heartbeat from vehicle 1 within 2 s" in r.stderr, r.stderr
