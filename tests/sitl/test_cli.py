"""``python -m sitl`` as a user runs it: arguments, clean stops, the ground-truth log, obstacles."""

from __future__ import annotations

import csv
import math
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from test_protocol import FAST, GUIDED_NOGPS, arm, attitude, fly, recv, set_mode, texts, wait_position

ML = mavutil.mavlink


def run_sitl(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sitl", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--home", "95,0,0"], "latitude 95.0 is outside"),
        (["--home", "1,2"], "expected 3 comma-separated numbers"),
        (["--wind", "1,x,0"], "not numbers"),
        (["--speedup", "0"], "speedup must be > 0"),
        (["--speedup", "fast"], "is not a number"),
        (["--seed", "-3"], "seed must be >= 0"),
        (["--udp", "127.0.0.1:99999"], "outside 0..65535"),
        (["--out", "tcp:127.0.0.1:5760"], "only udp outputs"),
        (["--param", "NOPE=1"], "unknown parameter NOPE"),
        (["--param", "GUID_TIMEOUT=9"], "must be within 0.1..5"),
        (["--attitude-gains", "fast"], "invalid choice"),
        (["--obstacles", "does-not-exist.yaml"], "does-not-exist.yaml"),
        (["--log", "no-such-folder/x.npz"], "does not exist"),
    ],
)
def test_bad_arguments_exit_2_with_a_message_and_no_traceback(args, message, tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "sitl", "--udp", "127.0.0.1:0", *args],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_negative_values_work_with_a_space():
    r = run_sitl(
        "--udp", "127.0.0.1:0", "--home", "-35.3,149.1,500", "--wind", "-1,0,-0.5", "--duration", "0.1"
    )
    assert r.returncode == 0, r.stderr
    assert "home -35.300000,149.100000,500" in r.stdout
    assert "wind (-1.0, 0.0, -0.5)" in r.stdout
    assert "SITL ready: udp 127.0.0.1:" in r.stdout


def test_help_and_the_start_line_describe_the_real_behaviour_and_its_options():
    r = run_sitl("--help")
    assert r.returncode == 0
    for option in (
        "--quick-boot",
        "--ekf-delay",
        "--origin-offset",
        "--stream-defaults",
        "--no-gcs-heartbeats",
        "--hover-param-exact",
        "--heading",
        "--no-yaw-reset",
        "--arming-delay",
        "--drag",
    ):
        assert option in r.stdout, option
    r = run_sitl("--udp", "127.0.0.1:0", "--duration", "0.1", "--origin-offset", "-0.12,0.67,-0.09")
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("SITL vehicle:"))
    assert "EKF origin -0.12,+0.67,-0.09 m NED from home" in line
    assert "origin/pre-arm/position at 18.5/22/40 s" in line and "arming delay 2 s" in line
    assert "HEARTBEAT only until asked" in line and "heading -4.7 deg" in line


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--origin-offset", "1,2"], "expected 3 comma-separated numbers"),
        (["--origin-offset", "5000,0,0"], "at most 1000 m"),
        (["--heading", "400"], "within -360..360"),
        (["--drag", "-1"], "within 0..10"),
        (["--arming-delay", "-2"], "must be a number >= 0"),
        (["--param", "MOT_SPOOL_TIME=3"], "must be within 0..2"),
    ],
)
def test_bad_realism_options_exit_2(args, message):
    r = run_sitl("--udp", "127.0.0.1:0", *args)
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_a_port_in_use_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = run_sitl("--udp", f"127.0.0.1:{port}", "--duration", "1")
    assert r.returncode == 1
    assert f"cannot listen on udp 127.0.0.1:{port}" in r.stderr
    assert "Traceback" not in r.stderr


def test_montecarlo_subcommands_are_dispatched():
    r = run_sitl("montecarlo", "--help")
    assert r.returncode == 0, r.stderr
    assert "usage: mavguide-sitl montecarlo" in r.stdout
    r = run_sitl("montecarlo-report", "--help")
    assert r.returncode == 0, r.stderr
    assert "usage: mavguide-sitl montecarlo-report" in r.stdout


@pytest.mark.e2e
@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_it_cleanly_and_the_npz_log_holds_the_flight(sitl_factory, mav_client, stop_signal):
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup), log="truth.npz")
    c = mav_client(s.port)
    wait_position(c)
    assert set_mode(c, GUIDED_NOGPS) == 0
    assert arm(c) == 0
    fly(c, [1, 0, 0, 0], 0.8, 5.0, speedup)  # 2.5 s of arming delay and spool-up, then climbing
    attitude(c, [1, 0, 0, 0], 0.5, mask=7 | ML.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)  # one rejected
    for _ in range(2):   # two heartbeats later (vehicle time) the SITL has read the datagram before them
        assert c.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is not None
    s.proc.send_signal(stop_signal)
    # writing the npz log takes a while when the machine is busy: a generous bound, not a timing claim
    assert s.proc.wait(60) == 0
    assert "SITL stopped" in s.output()
    with np.load(s.log_path) as z:
        t, p, v, armed, mode = z["t_s"], z["p_ned"], z["v_ned"], z["armed"], z["mode"]
        cmd_thrust, cmd_ok, cmd_t = z["cmd_thrust"], z["cmd_accepted"], z["cmd_t_s"]
        events = list(z["event_text"])
    # the physics rate: 500 Hz, no gaps
    assert np.allclose(np.diff(t), 0.002)
    assert t[-1] > 4.0
    # climbing at thrust 0.8 = 1.5 m/s (WPNAV_SPEED_UP 2.5 m/s x (0.8 - 0.5) x 2), integrated = height
    climbing = (armed) & (v[:, 2] < -1.4)
    assert climbing.sum() * 0.002 > 1.0
    assert np.allclose(np.cumsum(v[:, 2]) * 0.002 + 0.0, p[:, 2], atol=0.05)
    assert mode[-1] == GUIDED_NOGPS
    # every SET_ATTITUDE_TARGET is there, the last one rejected
    assert np.all(cmd_thrust[:-1] == np.float32(0.8)) and np.all(cmd_ok[:-1]) and not cmd_ok[-1]
    assert np.all(np.diff(cmd_t) >= 0)
    assert any("Arming" in e for e in events)


@pytest.mark.e2e
def test_csv_log_and_obstacle_reports(sitl_factory, mav_client, tmp_path):
    obstacles = tmp_path / "obstacles.yaml"
    # a 2 m cube centred 2 m above the take-off point: a vertical climb goes through its middle,
    # so the deepest point is the centre, 1.0 m from every face
    obstacles.write_text(
        "obstacles:\n  - name: cube\n    box: {min_ned: [-1.0, -1.0, -3.0], max_ned: [1.0, 1.0, -1.0]}\n"
    )
    speedup = 4.0
    s = sitl_factory(*FAST, "--speedup", str(speedup), "--obstacles", str(obstacles), log="truth.csv")
    c = mav_client(s.port)
    wait_position(c)
    assert set_mode(c, GUIDED_NOGPS) == 0
    assert arm(c) == 0
    # 2.5 s of arming delay and spool-up, then 1.5 m/s for ~4 s: up to ~6 m, through the cube
    fly(c, [1, 0, 0, 0], 0.8, 7.0, speedup)
    seen = texts(c)
    if not any("left" in x for x in seen):
        seen.append(recv(c, "STATUSTEXT", 5, lambda m: "OBSTACLE" in m.text and "left" in m.text).text)
    assert any("OBSTACLE cube entered" in x for x in seen), seen
    left = next(x for x in seen if "OBSTACLE cube left" in x)
    assert float(left.split("depth")[1].split()[0]) == pytest.approx(1.0, abs=0.05)
    assert s.stop() == 0
    rows = list(csv.reader(open(s.log_path, newline="")))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    assert header[:4] == ["t_s", "pn", "pe", "pd"]
    assert data.shape[0] > 1000 and np.allclose(np.diff(data[:, 0]), 0.002)
    base = Path(s.log_path).with_suffix("")
    cmds = list(csv.reader(open(f"{base}.commands.csv", newline="")))
    assert cmds[0][0] == "t_s" and len(cmds) > 10
    assert math.isclose(float(cmds[1][cmds[0].index("thrust")]), 0.8, rel_tol=1e-6)
    events = open(f"{base}.events.csv").read()
    assert "OBSTACLE cube entered" in events and "max depth" in events
