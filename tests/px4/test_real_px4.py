"""`mavguide run` on its defaults (vehicle.autopilot auto) against the real PX4 SITL with SIH (issue 15).

Each test: ``px4 -d ETC`` (PX4_SIMULATOR=sihsim, PX4_SIM_MODEL=sihsim_quadx, PX4_SYS_AUTOSTART=10040,
home = the mission's home row through PX4_HOME_LAT/LON/ALT) from a scratch folder, and the service
(``python -m mavguide run --config FILE`` on PX4's onboard link, udpin:127.0.0.1:14540) in one private
network namespace. The truth is the service's flight log: PX4's own estimate of the SIH vehicle
(PX4's ulog is not read here). Wall-clock timeouts are only upper bounds: every wait is for an event
(a line of output, the service's exit).
"""

from __future__ import annotations

import contextlib
import re
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "e2e"))
from e2e_helpers import Proc  # noqa: E402

PAPER = REPO / "missions" / "paper.waypoints"
PAPER_OBSTACLES = REPO / "missions" / "paper-obstacles.yaml"
HOME = (-35.363261, 149.165230, 584.0)      # the paper mission's home row
PAPER_W_HOME = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)
LAMBDA = 0.5
PX4_AUTO_RTL, PX4_AUTO_LAND = 0x05040000, 0x06040000
FLIGHT_LEVEL = 1.0


def start_px4(binary: Path, scratch: Path) -> Proc:
    scratch.mkdir(parents=True, exist_ok=True)
    env = {"PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "sihsim_quadx", "PX4_SYS_AUTOSTART": "10040",
           "PX4_HOME_LAT": f"{HOME[0]}", "PX4_HOME_LON": f"{HOME[1]}", "PX4_HOME_ALT": f"{HOME[2]}"}
    etc = binary.parent.parent / "etc"
    return Proc([str(binary), "-d", str(etc)], scratch / "px4.out", env, cwd=scratch)


def start_service(tmp: Path, behaviour: str) -> Proc:
    cfg = tmp / "config.yaml"
    cfg.write_text("link: {connection: 'udpin:127.0.0.1:14540'}\n"
                   f"mission: {{file: '{PAPER}', obstacles: '{PAPER_OBSTACLES}'}}\n"
                   "guidance: {profile: recommended}\n"
                   f"behaviour: {{{behaviour}}}\nlog: {{directory: logs}}\n")
    return Proc([sys.executable, "-m", "mavguide", "run", "--config", str(cfg)], tmp / "service.out")


def flight(tmp: Path, out: str) -> dict[str, np.ndarray]:
    """The flight log, with ``p_home``: positions moved from the EKF origin's frame to the mission's
    home (by the offset the service printed for w1)."""
    from mavguide.service.flightlog import read_flight_csv

    log = read_flight_csv(next((tmp / "logs").glob("flight-*/flight.csv")))
    m = re.search(r"w1 NED \(([-0-9.]+), ([-0-9.]+), ([-0-9.]+)\)", out)
    assert m is not None, out[-3000:]
    offset = np.array([float(v) for v in m.groups()]) - PAPER_W_HOME[0]
    p = np.column_stack([log["p_n"], log["p_e"], log["p_d"]])
    return {**log, "p_home": p - offset}


def inside_depth(p_home: np.ndarray) -> dict[str, float]:
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import load_obstacles

    depth = {}
    for ob in load_obstacles(PAPER_OBSTACLES, origin=GeoPoint(*HOME)):
        A, b = np.asarray(ob.polytope.A), np.asarray(ob.polytope.b)
        depth[ob.name] = float(np.min(b[None, :] - p_home @ A.T, axis=1).max())
    return depth


def min_clearance(p_home: np.ndarray) -> float:
    """The least Euclidean distance of the flown positions to any obstacle (m)."""
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import load_obstacles
    from mavguide.guidance.obstacles import distance

    obs = [ob.polytope for ob in load_obstacles(PAPER_OBSTACLES, origin=GeoPoint(*HOME))]
    return min(distance(o, x) for o in obs for x in p_home[::5])


def _stop(*procs: Any) -> None:
    for p in procs:
        if p is not None:
            p.stop()


def test_paper_mission_on_real_px4(tmp_path: Path, netns: Path) -> None:
    """Exit 0, waypoints in order, no obstacle entered, the height band after the climb, the tilt
    within the service's PX4 limit (35 deg), hovering within lambda of w4 at the end."""
    px4 = start_px4(netns, tmp_path / "px4")
    svc = None
    try:
        px4.wait_for(r"Ready for takeoff|home set|mavlink.*14540", 60)
        svc = start_service(tmp_path, "end: hover, exit_when_hovering_s: 2")
        code = svc.wait(300)
    finally:
        _stop(svc, px4)
    out = svc.text()
    print(out[-3000:])
    assert code == 0, out[-3000:] + px4.text()[-2000:]
    assert "autopilot: PX4 (from its heartbeat, HEARTBEAT autopilot 12)" in out
    assert "hover throttle measured in the climb" in out
    log = flight(tmp_path, out)
    p = log["p_home"]
    wi = log["waypoint_index"][log["waypoint_index"] >= 0].astype(int)
    assert set(np.diff(wi)) <= {0, 1} and wi[0] == 0 and wi[-1] == 3
    hits = [int(np.argmax(np.linalg.norm(p - w, axis=1) < LAMBDA + 1e-6)) for w in PAPER_W_HOME]
    assert all(np.linalg.norm(p[i] - w) < LAMBDA + 1e-6 for i, w in zip(hits, PAPER_W_HOME, strict=True))
    assert hits == sorted(hits)
    flying = np.asarray(log["phase"]) != "takeoff"
    h = -p[flying & (np.arange(len(p)) >= hits[0]), 2]
    print(f"height after the climb: {h.min():.2f}..{h.max():.2f} m")
    assert FLIGHT_LEVEL - 0.4 <= h.min() and h.max() <= FLIGHT_LEVEL + 0.5
    depth = inside_depth(p)
    assert max(depth.values()) <= 0.0, depth
    end_m = float(np.linalg.norm(p[-1] - PAPER_W_HOME[3]))
    print(f"least clearance {min_clearance(p):.2f} m; at the end {end_m:.2f} m from w4")
    q = np.column_stack([log["q_w"], log["q_x"], log["q_y"], log["q_z"]])
    tilt = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))
    assert tilt.max() <= 35.0 + 0.5
    assert np.linalg.norm(p[-1] - PAPER_W_HOME[3]) < LAMBDA


class GcsWatch:
    """PX4's ground-station link (it sends to UDP 14550): the modes its heartbeats show, in order."""

    def __init__(self) -> None:
        from pymavlink import mavutil

        self.c = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=255, source_component=190)
        self.modes: list[int] = []

    def pump_until(self, custom_mode: int, timeout_s: float) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            m = self.c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                if not self.modes or self.modes[-1] != m.custom_mode:
                    self.modes.append(int(m.custom_mode))
                if m.custom_mode == custom_mode:
                    return True
        return False

    def close(self) -> None:
        self.c.close()


@contextlib.contextmanager
def flying_at_w1(tmp: Path, binary: Path) -> Iterator[tuple[Proc, Proc, GcsWatch]]:
    """PX4 started, a GCS watching its modes, the service flying the paper mission (end: hover) and
    past w1; everything stopped at the end (PX4 resumed first if the test stopped it)."""
    px4 = start_px4(binary, tmp / "px4")
    svc = gcs = None
    try:
        px4.wait_for(r"Ready for takeoff|home set|mavlink.*14540", 60)
        gcs = GcsWatch()
        svc = start_service(tmp, "end: hover")
        svc.wait_for("waypoint 1/4 reached", 120)
        yield px4, svc, gcs
    finally:
        px4.signal(signal.SIGCONT)
        if gcs is not None:
            gcs.close()
        _stop(svc, px4)


def test_the_services_failsafe_acts_before_px4s_on_real_px4(tmp_path: Path, netns: Path) -> None:
    """PX4 stalls (SIGSTOP: no position samples, its lockstep clock stands still) in flight: the
    service's stale-position failsafe stops the setpoints and commands AUTO.LAND; PX4, resumed, goes
    from OFFBOARD to AUTO.LAND, never to its own offboard-loss AUTO.RTL; the run exits 1."""
    with flying_at_w1(tmp_path, netns) as (px4, svc, gcs):
        px4.signal(signal.SIGSTOP)
        svc.wait_for("FAILSAFE: position stale", 10)
        px4.signal(signal.SIGCONT)
        assert gcs.pump_until(PX4_AUTO_LAND, 15), gcs.modes
        assert svc.wait(90) == 1
    assert PX4_AUTO_RTL not in gcs.modes
    assert "Traceback" not in svc.text()


def test_px4s_offboard_loss_when_the_service_dies_on_real_px4(tmp_path: Path, netns: Path) -> None:
    """The service killed in flight (SIGKILL: no failsafe of its own): PX4's offboard-loss action,
    AUTO.RTL (NAV_RCL_ACT with no RC), within a few seconds (measured 1.09-1.3 s after the stream
    stopped, seen through the 1 Hz heartbeat)."""
    with flying_at_w1(tmp_path, netns) as (_, svc, gcs):
        t_kill = time.monotonic()
        svc.signal(signal.SIGKILL)
        assert gcs.pump_until(PX4_AUTO_RTL, 10), gcs.modes
        print(f"AUTO.RTL seen {time.monotonic() - t_kill:.2f} s after the kill")


def upload_mission(path: Path, timeout_s: float = 15.0) -> int:
    """Upload a .waypoints file's items (its home row left out: PX4 has no home item) over PX4's
    ground-station link, as QGroundControl does; the MISSION_ACK's type."""
    from pymavlink import mavutil

    c = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=255, source_component=190)
    try:
        c.wait_heartbeat(timeout=20)
        rows = [line.split("\t") for line in path.read_text().splitlines()[2:]]
        c.mav.mission_count_send(1, 1, len(rows), 0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            m = c.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                             timeout=1)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                return int(m.type)
            r = rows[m.seq]
            c.mav.mission_item_int_send(1, 1, m.seq, int(r[2]), int(r[3]), 0, 1, 0, 0, 0, 0,
                                        round(float(r[8]) * 1e7), round(float(r[9]) * 1e7), float(r[10]), 0)
        raise AssertionError("no MISSION_ACK for the upload")
    finally:
        c.close()


def test_mission_from_the_vehicle_on_real_px4(tmp_path: Path, netns: Path) -> None:
    """mission.source: vehicle: the paper mission uploaded to PX4 (no home item), downloaded and flown
    by the service with the vehicle's home as its home row: all 4 waypoints in order. No obstacles:
    the paper's are placed around the mission's home row, which a vehicle mission takes from the
    vehicle's home, and PX4 SIH's home is off the paper's by its GPS noise (0.7 m in one run), enough
    to put w2 and w3 within the detour clearance of a wall (refused, as it should be)."""
    px4 = start_px4(netns, tmp_path / "px4")
    svc = None
    try:
        px4.wait_for(r"Ready for takeoff|home set|mavlink.*14540", 60)
        assert upload_mission(PAPER) == 0          # MAV_MISSION_ACCEPTED
        cfg = tmp_path / "config.yaml"
        cfg.write_text("link: {connection: 'udpin:127.0.0.1:14540'}\n"
                       "mission: {source: vehicle}\n"
                       "guidance: {profile: recommended}\n"
                       "behaviour: {end: hover, exit_when_hovering_s: 2}\nlog: {directory: logs}\n")
        svc = Proc([sys.executable, "-m", "mavguide", "run", "--config", str(cfg)], tmp_path / "service.out")
        code = svc.wait(300)
    finally:
        _stop(svc, px4)
    out = svc.text()
    print(out[-3000:])
    assert code == 0, out[-3000:]
    assert "the vehicle holds a mission of 4 items" in out and "waypoint 4/4 reached: mission complete" in out
    p = flight(tmp_path, out)["p_home"]
    hits = [int(np.argmax(np.linalg.norm(p - w, axis=1) < LAMBDA + 1e-6)) for w in PAPER_W_HOME]
    assert all(np.linalg.norm(p[i] - w) < LAMBDA + 1e-6 for i, w in zip(hits, PAPER_W_HOME, strict=True))
    assert hits == sorted(hits)
