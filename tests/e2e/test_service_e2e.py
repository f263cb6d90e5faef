"""End-to-end: the real SITL (`python -m sitl`) and the real service (`mavguide run` / `mavguide demo`)
as subprocesses, MAVLink over UDP on 127.0.0.1 only. Expectations come from the mission files, the
paper's limits and the SITL's ground-truth log, never from the service's own numbers.

Timing-sensitive tests (stale position, link loss) run at real time; the others use the SITL's speedup.
"""

from __future__ import annotations

import contextlib
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    DATA,
    MODES,
    Gcs,
    Proc,
    assert_commanded_only_when_armed_and_guided,
    commands_outside_guided,
    read_csv_truth,
    read_truth,
    start_service,
    tilt_deg,
    wait_output,
    write_config,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

# the paper's w1..w4 in frame 3 around the SITL's default home
SQUARE = DATA / "square.waypoints"
# paper Z-up (1,1,1), (12.5,1,1), (12.5,13,1), (1,13,1) -> NED: D = -Z
PAPER_W_NED = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)


def _bundled(name: str) -> Path:
    import mavguide.missions as m

    return Path(m.__file__).parent / name


def test_paper_mission_demo_flies_to_the_end(tmp_path: Path) -> None:
    mission, obstacles = _bundled("paper.waypoints"), _bundled("paper-obstacles.yaml")
    # a failure, not a skip: missing bundled files are a packaging break the demo would hit too
    assert mission.is_file() and obstacles.is_file(), "the bundled paper mission/obstacles are missing"
    out = tmp_path / "demo"
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # a ground station that asks for nothing
    gcs.bind(("127.0.0.1", 0))
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    gcs_port = gcs.getsockname()[1]
    try:
        r = subprocess.run([sys.executable, "-m", "mavguide", "demo", "--out", str(out), "--speedup", "5",
                            "--gcs", f"udp:127.0.0.1:{gcs_port}"],
                           capture_output=True, text=True, timeout=240)
        seen = _mavlink_types(gcs)
    finally:
        gcs.close()
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Traceback" not in r.stdout + r.stderr
    # the GCS port got the vehicle's heartbeat and text; like a real ArduCopter, no streams it did not
    # ask for (real ArduCopter SITL: only HEARTBEAT, STATUSTEXT, PARAM_VALUE until requested)
    assert {"HEARTBEAT", "STATUSTEXT"} <= seen and "LOCAL_POSITION_NED" not in seen
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import load_obstacles
    from mavguide.service.flightlog import read_flight_csv

    log = read_flight_csv(next(out.glob("flight-*/flight.csv")))
    # every waypoint in order: the index only ever steps by one, up to the last
    wi = log["waypoint_index"][log["waypoint_index"] >= 0].astype(int)
    assert set(np.diff(wi)) <= {0, 1} and wi[0] == 0 and wi[-1] == 3
    truth = read_csv_truth(out / "sitl-truth.csv")
    assert_commanded_only_when_armed_and_guided(truth)
    p = truth["p_ned"]
    # hover at w4 = (1, 13, 1) Z-up = (1, 13, -1) NED
    assert np.linalg.norm(p[-1] - PAPER_W_NED[3]) < 0.5
    # each waypoint passed within its radius (0.5 m), in order
    t_hit = [int(np.argmax(np.linalg.norm(p - w, axis=1) < 0.5 + 1e-6)) for w in PAPER_W_NED]
    assert all(np.linalg.norm(p[i] - w) < 0.5 + 1e-6 for i, w in zip(t_hit, PAPER_W_NED, strict=True))
    assert t_hit == sorted(t_hit)
    # the true position never inside an obstacle (A p <= b on every face = inside)
    home = GeoPoint(-35.363261, 149.165230, 584.0)
    for ob in load_obstacles(obstacles, origin=home):
        A, b = np.asarray(ob.polytope.A), np.asarray(ob.polytope.b)
        depth = np.min(b[None, :] - p @ A.T, axis=1)          # > 0 strictly inside
        assert depth.max() <= 1e-3, ob.name
    # limits of the paper: |F| <= 20 N -> throttle <= t_hover * 20 / (m g); tilt <= atan(sqrt 2 / 2)
    cmd = np.loadtxt(out / "sitl-truth.commands.csv", delimiter=",", skiprows=1, usecols=(2, 3, 4, 5, 9))
    assert cmd.shape[0] > 100
    assert cmd[:, 4].max() <= 0.4 * 20.0 / 9.81 + 2e-3
    assert tilt_deg(cmd[:, :4]).max() <= math.degrees(math.atan(math.sqrt(2) / 2)) + 0.5
    assert (out / "flight.png").is_file()


def _mavlink_types(sock: socket.socket) -> set[str]:
    """The message types waiting in a UDP socket's buffer."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    parser = mav2.MAVLink(None)
    parser.robust_parsing = True
    sock.setblocking(False)
    seen: set[str] = set()
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return seen
        for m in parser.parse_buffer(data) or []:
            seen.add(m.get_type())


def test_real_mission_file_global_frame_land_at_the_end(tmp_path: Path, sitl_factory: Any) -> None:
    """4belito's file (Zurich, frame 3): TAKEOFF to 10 m, one waypoint 5 m north, LAND."""
    mission = DATA / "4belito_uav-cyber-sim_mission.waypoints"
    sitl = sitl_factory("--quick-boot", "--speedup", "5", "--home", "47.397742,8.545594,488", log="truth.npz")
    svc = None
    try:
        cfg = write_config(tmp_path, sitl.port, mission, time_scale=5.0,
                           extra="behaviour: {set_guid_options: true}")
        svc = start_service(tmp_path, cfg)
        code = svc.wait(90)
        assert code == 0, svc.text()[-3000:]
        assert "handed over: vehicle in LAND" in svc.text()
        wait_output(sitl, "Land complete", 60)       # the autopilot lands it and disarms
    finally:
        if svc is not None:
            svc.stop()
    z = read_truth(sitl)
    p, mode = z["p_ned"], z["mode"]
    assert -p[:, 2].max() == pytest.approx(0.0, abs=0.1)          # started on the ground
    # the takeoff point, 10 m above home, is reached within its radius (0.5 m), before any northing
    i_top = int(np.argmax(np.linalg.norm(p - [0.0, 0.0, -10.0], axis=1) < 0.5))
    assert np.linalg.norm(p[i_top] - [0.0, 0.0, -10.0]) < 0.5
    assert (-p[:, 2]).max() < 15.0                                # the box: mission + 5 m margin
    i_land = int(np.argmax(mode == MODES["LAND"]))
    # handed over at the waypoint: 0.000045 deg of latitude north of home = 5.0 m (WGS84 at 47.4 deg)
    north_m = math.radians(47.397787 - 47.397742) * 6_367_000
    assert p[i_land, 0] == pytest.approx(north_m, abs=0.6)
    assert abs(p[i_land, 1]) < 0.6
    assert p[-1, 2] == pytest.approx(0.0, abs=0.05) and not z["armed"][-1]
    assert len(commands_outside_guided(z)) == 0


def _fly_square(tmp_path: Path, sitl_factory: Any, speedup: float,
                env: dict[str, str] | None = None) -> tuple[Any, Proc, Gcs]:
    sitl = sitl_factory("--quick-boot", "--speedup", f"{speedup:g}", log="truth.npz")
    cfg = write_config(tmp_path, sitl.port, SQUARE, time_scale=speedup,
                       extra="behaviour: {set_guid_options: true}")
    svc = start_service(tmp_path, cfg, env)
    gcs = Gcs(sitl.port)
    return sitl, svc, gcs


def test_pilot_takeover_hands_off_at_once(tmp_path: Path, sitl_factory: Any) -> None:
    sitl, svc, gcs = _fly_square(tmp_path, sitl_factory, 2.0)
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        gcs.set_mode(MODES["LOITER"])
        assert gcs.wait_mode(MODES["LOITER"], 5)
        svc.wait_for(r"pilot took over \(mode LOITER\)", 5)
        gcs.pump(1.0)
        gcs.set_mode(MODES["LAND"])
        svc.wait_for("flight over", 60)
        assert svc.wait(10) == 0
    finally:
        gcs.close()
        svc.stop()
        sitl.proc.send_signal(signal.SIGCONT)
    z = read_truth(sitl)
    assert len(commands_outside_guided(z, grace_s=1.3)) == 0
    i_loiter = int(np.argmax(z["mode"] == MODES["LOITER"]))
    assert z["cmd_t_s"].max() < z["t_s"][i_loiter] + 1.3        # nothing after the next heartbeat


def test_stale_position_lands_within_half_a_second_of_the_bound(tmp_path: Path, sitl_factory: Any) -> None:
    sitl, svc, gcs = _fly_square(tmp_path, sitl_factory, 1.0)
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        gcs.message_interval(32, -1)                  # LOCAL_POSITION_NED off on the shared endpoint
        svc.wait_for("FAILSAFE: position stale", 5)
        assert gcs.wait_mode(MODES["LAND"], 5)
        wait_output(sitl, "Land complete", 60)
        assert svc.wait(20) == 1                      # the mission failed
    finally:
        gcs.close()
        svc.stop()
        sitl.proc.send_signal(signal.SIGCONT)
    z = read_truth(sitl)
    i_land = int(np.argmax(z["mode"] == MODES["LAND"]))
    t_land = z["t_s"][i_land]
    t_last_cmd = z["cmd_t_s"].max()
    # the service stopped streaming at the trip and LAND came within bound + 0.5 s of the last sample,
    # whose time is at most one sample period (0.1 s) before the last command it answered
    assert t_land - t_last_cmd <= 0.5 + 0.5 + 0.1
    assert t_last_cmd < t_land
    assert len(commands_outside_guided(z)) == 0


def test_link_loss_failsafe_and_no_resume(tmp_path: Path, sitl_factory: Any) -> None:
    sitl, svc, gcs = _fly_square(tmp_path, sitl_factory, 1.0)
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        sitl.proc.send_signal(signal.SIGSTOP)                   # the vehicle goes silent both ways
        svc.wait_for("FAILSAFE: position stale", 5)
        svc.wait_for("link lost", 8)
        sitl.proc.send_signal(signal.SIGCONT)
        svc.wait_for("link back", 10)
        assert gcs.wait_mode(MODES["LAND"], 5)        # the failsafe mode reached the vehicle
        wait_output(sitl, "Land complete", 60)
        assert svc.wait(20) == 1
    finally:
        gcs.close()
        svc.stop()
        sitl.proc.send_signal(signal.SIGCONT)
    z = read_truth(sitl)
    assert len(commands_outside_guided(z)) == 0
    i_land = int(np.argmax(z["mode"] == MODES["LAND"]))
    # the SITL's clock stood still while stopped: whatever the service sent before it went silent
    # arrived before LAND; nothing was sent after the link came back
    assert z["cmd_t_s"].max() < z["t_s"][i_land]
    assert "resuming" not in svc.text()


def test_sigterm_hands_the_vehicle_to_land_then_exits_0(tmp_path: Path, sitl_factory: Any) -> None:
    """Also the systemd side: READY, WATCHDOG and STOPPING arrive on $NOTIFY_SOCKET."""
    notify_path = tmp_path / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    env = {"NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "1000000"}
    states: list[bytes] = []
    stop = threading.Event()

    def read_notify() -> None:        # as systemd does: read them as they come
        notify.settimeout(0.1)
        while not stop.is_set():
            with contextlib.suppress(TimeoutError, BlockingIOError):
                states.append(notify.recv(4096))

    reader = threading.Thread(target=read_notify, daemon=True)
    reader.start()
    sitl, svc, gcs = _fly_square(tmp_path, sitl_factory, 2.0, env)
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        svc.signal(signal.SIGTERM)
        assert svc.wait(10) == 0
        assert gcs.wait_mode(MODES["LAND"], 5)
        assert "SIGTERM" in svc.text()
        time.sleep(0.3)
    finally:
        stop.set()
        reader.join(2)
        notify.close()
        gcs.close()
        svc.stop()
    assert states[0].startswith(b"READY=1")
    assert states.count(b"WATCHDOG=1") >= 2                # every 0.5 s with WatchdogSec=1
    assert states[-1] == b"STOPPING=1"
    assert_commanded_only_when_armed_and_guided(read_truth(sitl))


def test_latency_command_prints_one_json_object() -> None:
    r = subprocess.run([sys.executable, "-m", "mavguide", "latency", "--json", "--steps", "30"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    import json

    d = json.loads(r.stdout)                              # stdout is the JSON object and nothing else
    assert d["samples"] >= 20 and d["target_median_ms"] == 1.0
    assert 0 < d["guidance_step_median_ms"] <= d["to_send_call_median_ms"] <= d["median_ms"] <= d["p99_ms"]


def test_demo_with_an_unflyable_mission_fails_cleanly_and_stops_the_sitl(tmp_path: Path) -> None:
    bad = tmp_path / "bad.waypoints"                       # DO_JUMP cannot be flown faithfully
    bad.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.165230\t584\t1\n"
                   "1\t0\t3\t16\t0\t0\t0\t0\t-35.363200\t149.165230\t5\t1\n"
                   "2\t0\t0\t177\t1\t3\t0\t0\t0\t0\t0\t1\n")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "mavguide", "demo", "--mission", str(bad), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    assert "Traceback" not in r.stdout + r.stderr
    assert f"{bad}:4: DO_JUMP" in r.stdout                 # file, line and command of the problem
    assert "GUID_OPTIONS set" not in r.stdout              # the vehicle was not touched
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out / "sitl-truth.csv") not in ps           # the SITL is gone
