"""Helpers of the end-to-end tests: the real service as a subprocess (the real SITL comes from the
``sitl_factory`` fixture of tests/conftest.py), MAVLink over UDP on 127.0.0.1.

A test talks to the SITL itself as a second ground station (``Gcs``) to play the pilot or to cut
the position stream; the SITL's stream rates are shared by the peers of its UDP endpoint, as on one
ArduPilot serial port, so turning LOCAL_POSITION_NED off there freezes it for the service too.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

DATA = Path(__file__).parent / "data"
ml = mavutil.mavlink
MODES = {"GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17, "GUIDED_NOGPS": 20}


class Proc:
    """A subprocess whose combined output goes to a file that tests can poll."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str] | None = None,
                 cwd: Path | None = None) -> None:
        self.log = log
        self._f = open(log, "w", encoding="utf-8")  # noqa: SIM115
        self.p = subprocess.Popen(args, stdout=self._f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  env={**os.environ, **(env or {})}, cwd=cwd)

    def text(self) -> str:
        return self.log.read_text(encoding="utf-8", errors="replace")

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            m = re.search(pattern, self.text())
            if m:
                return m
            if self.p.poll() is not None:
                m = re.search(pattern, self.text())
                if m:
                    return m
                rc = self.p.returncode
                raise AssertionError(f"process exited ({rc}) before {pattern!r}:\n{self.text()[-3000:]}")
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} within {timeout_s} s:\n{self.text()[-3000:]}")

    def wait(self, timeout_s: float) -> int:
        try:
            return self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"still running after {timeout_s} s:\n{self.text()[-3000:]}") from None

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self._f.close()


def wait_output(sitl: Any, pattern: str, timeout_s: float) -> re.Match[str]:
    """Wait for ``pattern`` in the output of a SITL started by the ``sitl_factory`` fixture."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        m = re.search(pattern, sitl.output())
        if m:
            return m
        time.sleep(0.05)
    raise AssertionError(f"SITL: no {pattern!r} within {timeout_s} s:\n{sitl.output()[-3000:]}")


def write_config(tmp: Path, port: int, mission: Path, *, time_scale: float = 1.0,
                 obstacles: Path | None = None, extra: str = "") -> Path:
    cfg = tmp / "config.yaml"
    lines = [
        f"link: {{connection: 'udpout:127.0.0.1:{port}', time_scale: {time_scale:g}}}",
        f"mission: {{file: '{mission}'" + (f", obstacles: '{obstacles}'" if obstacles else "") + "}",
        "log: {directory: logs}",
        extra,
    ]
    cfg.write_text("\n".join(lines) + "\n")
    return cfg


def start_service(tmp: Path, cfg: Path, env: dict[str, str] | None = None) -> Proc:
    return Proc([sys.executable, "-m", "mavguide", "run", "--config", str(cfg)], tmp / "service.out", env)


def read_truth(sitl: Any) -> dict[str, Any]:
    """The SITL's ground truth (``log="truth.npz"``), complete once the SITL has stopped."""
    sitl.stop()
    with np.load(sitl.log_path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class Gcs:
    """A second MAVLink peer of the SITL (system 255): the pilot's ground station."""

    def __init__(self, port: int) -> None:
        self.c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                            source_component=190)
        self.c.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.mode = -1
        self.armed = False

    def pump(self, timeout_s: float = 0.1) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            m = self.c.recv_match(blocking=True, timeout=0.02)
            if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.mode = int(m.custom_mode)
                self.armed = bool(m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)

    def set_mode(self, mode: int) -> None:
        self.c.mav.command_long_send(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                     mode, 0, 0, 0, 0, 0)

    def message_interval(self, msg_id: int, interval_us: float) -> None:
        self.c.mav.command_long_send(1, 1, ml.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us,
                                     0, 0, 0, 0, 0)

    def wait_mode(self, mode: int, timeout_s: float) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self.pump(0.1)
            if self.mode == mode:
                return True
        return False

    def close(self) -> None:
        self.c.close()


def tilt_deg(q: np.ndarray) -> np.ndarray:
    """Angle between body z and NED down for quaternions (w, x, y, z) in rows."""
    q = np.atleast_2d(q)
    c = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def commands_outside_guided(truth: dict[str, Any], grace_s: float = 1.1) -> np.ndarray:
    """Times of attitude targets that arrived while the vehicle was disarmed or not in a guided mode,
    more than ``grace_s`` after it last was (the service learns the mode from the 1 Hz heartbeat)."""
    t, mode, armed = truth["t_s"], truth["mode"], truth["armed"]
    ok = (armed > 0.5) & np.isin(mode, (4, 20))
    last_ok = np.maximum.accumulate(np.where(ok, t, -1e9))
    idx = np.searchsorted(t, truth["cmd_t_s"]).clip(0, len(t) - 1)
    tc = np.asarray(truth["cmd_t_s"])
    bad = ~ok[idx] & (tc - last_ok[idx] > grace_s)
    return tc[bad]


def read_csv_truth(path: Path) -> dict[str, np.ndarray]:
    """A CSV ground-truth log (``log="truth.csv"``, streamed to disk; the demo's ``sitl-truth.csv``)
    as ``read_truth``'s arrays ``t_s``, ``p_ned``, ``mode``, ``armed`` and the commands' ``cmd_t_s``
    (from ``<name>.commands.csv`` beside it). Complete once the SITL has stopped."""
    a = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0, 1, 2, 3, 19, 20), ndmin=2)
    commands = path.with_name(path.name[: -len(path.suffix)] + ".commands.csv")
    c = np.loadtxt(commands, delimiter=",", skiprows=1, usecols=(0,), ndmin=1)
    return {"t_s": a[:, 0], "p_ned": a[:, 1:4], "mode": a[:, 4].astype(int), "armed": a[:, 5], "cmd_t_s": c}


def assert_commanded_only_when_armed_and_guided(truth: dict[str, Any], grace_s: float = 1.1) -> None:
    """The README's first guarantee, in the SITL's ground truth: no attitude target arrived while the
    vehicle was disarmed or not in a guided mode (beyond the 1 Hz heartbeat's ``grace_s``), and the
    run did command it (else the check says nothing)."""
    assert len(truth["cmd_t_s"]) > 0, "no attitude target arrived at all"
    bad = commands_outside_guided(truth, grace_s)
    assert len(bad) == 0, f"{len(bad)} targets while disarmed or not guided, the first at {bad[:5]} s"


def waypoints_in_order(p_ned: np.ndarray, w_ned: np.ndarray, radius_m: float = 0.5) -> bool:
    """Whether the track ``p_ned`` comes within ``radius_m`` of every waypoint, in the waypoints' order
    (each waypoint's first visit after the previous one's)."""
    hits = []
    for w in w_ned:
        near = np.linalg.norm(p_ned - w, axis=1) < radius_m + 1e-6
        if not near.any():
            return False
        hits.append(int(np.argmax(near)))
    return hits == sorted(hits)


# PX4's HEARTBEAT.custom_mode values (main << 16 | sub << 24; measured: 0x03040000 is AUTO.LOITER)
PX4_MODES = {"POSCTL": 0x00030000, "AUTO.LOITER": 0x03040000, "AUTO.RTL": 0x05040000,
             "AUTO.LAND": 0x06040000, "OFFBOARD": 0x00060000}


def px4_set_mode(gcs: Gcs, custom_mode: int) -> int | None:
    """MAV_CMD_DO_SET_MODE as PX4 reads it: param1 base mode (CUSTOM_MODE_ENABLED), param2 main mode,
    param3 sub mode; returns the COMMAND_ACK's result (:func:`command`)."""
    return command(gcs, ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                   (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def command(gcs: Gcs, cmd: int, *params: float, tries: int = 5) -> int | None:
    """COMMAND_LONG from the ground station until its COMMAND_ACK (1 s per try; what waited in the
    socket is read first: PX4's onboard link streams from boot); the result, None if never answered."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    for attempt in range(tries):
        while gcs.c.recv_match(blocking=False) is not None:
            pass
        gcs.c.mav.command_long_send(1, 1, cmd, attempt, *p)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            m = gcs.c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if m is not None and m.command == cmd:
                return int(m.result)
    return None


def thrust_outside_offboard(truth: dict[str, Any], grace_s: float = 1.1) -> np.ndarray:
    """PX4: times of setpoints with a thrust above idle that arrived while the vehicle was disarmed or
    not in OFFBOARD, more than ``grace_s`` after it last was. The setpoint stream itself runs before
    arming (PX4 refuses to arm in OFFBOARD without it), at idle thrust."""
    t, mode, armed = truth["t_s"], truth["mode"], truth["armed"]
    ok = (armed > 0.5) & (mode == PX4_MODES["OFFBOARD"])
    last_ok = np.maximum.accumulate(np.where(ok, t, -1e9))
    tc, thrust = np.asarray(truth["cmd_t_s"]), np.asarray(truth["cmd_thrust"])
    idx = np.searchsorted(t, tc).clip(0, len(t) - 1)
    bad = (thrust > 1e-6) & ~ok[idx] & (tc - last_ok[idx] > grace_s)
    return tc[bad]


def read_csv_truth_px4(path: Path) -> dict[str, np.ndarray]:
    """``read_csv_truth`` with the commands' thrust (``cmd_thrust``): the CSV log keeps PX4's whole
    custom_mode, as the NPZ log does (its ``mode`` column is int64)."""
    z = read_csv_truth(path)
    commands = path.with_name(path.name[: -len(path.suffix)] + ".commands.csv")
    z["cmd_thrust"] = np.loadtxt(commands, delimiter=",", skiprows=1, usecols=(9,), ndmin=1)
    return z


def run_until_exit_0(tmp: Path, cfg: Path, timeout_s: float = 240.0) -> str:
    """``mavguide run --config cfg`` to its end; it must exit 0 without a traceback. Its output."""
    svc = start_service(tmp, cfg)
    try:
        code = svc.wait(timeout_s)
    finally:
        svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "Traceback" not in out
    return out
