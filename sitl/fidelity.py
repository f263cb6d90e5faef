"""``mavguide-sitl fidelity``: the same scripted manoeuvres on our SITL and on the real ArduCopter SITL.

Both vehicles are flown over MAVLink (pymavlink) in GUIDED_NOGPS with GUID_OPTIONS = 8 (thrust as
thrust), with SET_ATTITUDE_TARGET sent on every LOCAL_POSITION_NED sample (vehicle time, 20 Hz):

(a) arm, level attitude and thrust 0.5: time from arming to lift-off (first climb > 0.1 m);
(d) climb to 5 m and hold it with a PI-D throttle loop: the hover throttle actually needed, beside
    MOT_THST_HOVER;
(b) throttle step from hover: thrust 0.7 for 3 s -> climb rate after 3 s (and the time to 0.5 m/s);
(c) attitude step from hover: pitch -15 deg with thrust hover / cos 15 deg for 2 s -> ground speed;
(e) the paper mission under ``mavguide run`` (its defaults; ``--no-mission`` skips it): heights after
    the climb, tilt, closest approach to an obstacle placed in the frame its file declares.

One table: manoeuvre, ours, real, ratio, pass/fail against the tolerance (20 % unless stated);
``--json`` prints it as JSON. The real SITL comes from ``--ardupilot PATH`` or ``ARDUPILOT_SITL``
(skipped with a note when absent); with it, everything runs in a private network namespace
(``unshare(CLONE_NEWNET)``, root), because the real SITL listens on every interface.

The helpers here (private network namespace, the real SITL as a subprocess, its dataflash log) are
also used by the opt-in suite ``tests/ardupilot/``.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import fcntl
import json
import math
import os
import re
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from pymavlink import mavutil  # noqa: E402

ml = mavutil.mavlink
CLONE_NEWNET = 0x40000000
GUIDED_NOGPS = 20
LAND = 9
# the paper mission's home row (missions/paper.waypoints)
PAPER_HOME = "-35.363261,149.165230,584,0"
ENV_BINARY = "ARDUPILOT_SITL"
ENV_DEFAULTS = "ARDUPILOT_DEFAULTS"


class FidelityError(RuntimeError):
    """A manoeuvre could not be flown (no vehicle, refused arming, a timeout)."""


# ---------------------------------------------------------------- private network namespace


def _lo_up() -> None:
    """``ip link set lo up`` without the ip tool (SIOCGIFFLAGS / SIOCSIFFLAGS)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = struct.pack("16sH14x", b"lo", 0)
        flags = struct.unpack("16sH14x", fcntl.ioctl(s.fileno(), 0x8913, ifr))[1]
        fcntl.ioctl(s.fileno(), 0x8914, struct.pack("16sH14x", b"lo", flags | 1))


@contextlib.contextmanager
def private_netns() -> Iterator[None]:
    """Move the calling thread (and every process it starts) into a fresh network namespace with
    only loopback, up; back to the old namespace on exit. Raises OSError when this is not possible
    (not Linux, not root, a container that forbids it)."""
    if not sys.platform.startswith("linux"):
        raise OSError("private network namespaces need Linux")
    libc = ctypes.CDLL(None, use_errno=True)
    old = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        if libc.unshare(CLONE_NEWNET) != 0:
            e = ctypes.get_errno()
            raise OSError(e, f"unshare(CLONE_NEWNET): {os.strerror(e)} (needs root)")
        try:
            _lo_up()
            yield
        finally:
            if libc.setns(old, CLONE_NEWNET) != 0:
                e = ctypes.get_errno()
                raise OSError(e, f"setns back to the old network namespace: {os.strerror(e)}")
    finally:
        os.close(old)


def netns_unavailable() -> str | None:
    """Why a private network namespace cannot be made here (None: it can)."""
    try:
        with private_netns():
            pass
    except OSError as e:
        return str(e)
    return None


# ---------------------------------------------------------------- the real ArduCopter SITL


def stop_process(p: subprocess.Popen[Any], grace_s: float = 10.0) -> int:
    """SIGTERM, then SIGKILL after ``grace_s``; its exit status."""
    if p.poll() is None:
        p.terminate()
        try:
            return p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
    return p.wait()


def default_defaults(binary: Path) -> Path:
    """copter.parm of the source tree the binary was built in (SRC/build/sitl/bin/arducopter)."""
    return binary.resolve().parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"


def ardupilot_from_env() -> tuple[Path, Path] | str:
    """(binary, defaults) from ARDUPILOT_SITL / ARDUPILOT_DEFAULTS, or why not."""
    name = os.environ.get(ENV_BINARY, "").strip()
    if not name:
        return f"{ENV_BINARY} is not set (the path of a real ArduCopter SITL binary, 'arducopter')"
    return check_ardupilot(Path(name), os.environ.get(ENV_DEFAULTS, "").strip() or None)


def check_ardupilot(binary: Path, defaults: str | Path | None) -> tuple[Path, Path] | str:
    if binary.name != "arducopter":
        return f"{binary}: not an 'arducopter' binary"
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        return f"{binary}: no such executable"
    d = Path(defaults) if defaults else default_defaults(binary)
    if not d.is_file():
        return f"defaults file {d} not found (set {ENV_DEFAULTS})"
    return binary.resolve(), d.resolve()


@dataclass
class RealSitl:
    """The real ArduCopter SITL as a subprocess in a scratch folder (eeprom.bin, logs/ go there)."""

    binary: Path
    defaults: Path
    workdir: Path
    home: str = PAPER_HOME
    speedup: float = 1.0
    model: str = "+"
    proc: subprocess.Popen[bytes] | None = None
    _out: IO[bytes] | None = None

    @property
    def out_path(self) -> Path:
        return self.workdir / "arducopter.out"

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._out = open(self.out_path, "wb")  # noqa: SIM115
        args = [str(self.binary), "--model", self.model, "--speedup", f"{self.speedup:g}", "-w",
                "--defaults", str(self.defaults), "-I0", "--serial0", "tcp:0", "--home", self.home]
        self.proc = subprocess.Popen(args, cwd=self.workdir, stdout=self._out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.out_path.read_text(encoding="utf-8", errors="replace") if self.out_path.exists() else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_port(self, port: int = 5760, timeout_s: float = 60.0) -> None:
        """Until the SITL accepts TCP connections on ``port`` (it listens once it has booted)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if not self.alive():
                raise FidelityError(f"arducopter exited at start:\n{self.output()[-2000:]}")
            with socket.socket() as s:
                s.settimeout(0.5)
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    return
            time.sleep(0.1)
        raise FidelityError(f"arducopter: nothing listens on TCP {port} after {timeout_s:g} s")

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)
        if self._out is not None:
            self._out.close()
            self._out = None

    def dataflash(self) -> Path | None:
        """The newest dataflash log (logs/000000NN.BIN)."""
        logs = sorted((self.workdir / "logs").glob("*.BIN"))
        return logs[-1] if logs else None


def read_dataflash(path: Path, types: tuple[str, ...]) -> dict[str, list[dict[str, Any]]]:
    """The records of ``types`` in a dataflash log (pymavlink), as dicts; PARM as well, always."""
    want = set(types) | {"PARM"}
    mlog = mavutil.mavlink_connection(str(path))
    out: dict[str, list[dict[str, Any]]] = {t: [] for t in want}
    while True:
        m = mlog.recv_match(type=list(want))
        if m is None:
            break
        out[m.get_type()].append(m.to_dict())
    mlog.close()
    return out


# ---------------------------------------------------------------- a MAVLink client of either SITL


@dataclass
class Sample:
    t_s: float           # vehicle time
    n: float
    e: float
    d: float
    vn: float
    ve: float
    vd: float


@dataclass
class Client:
    """One pymavlink connection to the vehicle (system 1, component 1) and what it has heard."""

    conn: Any
    progress: Callable[[str], None] = print
    t_boot_s: float = 0.0
    pos: Sample | None = None
    samples: list[Sample] = field(default_factory=list)
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    armed: bool = False
    mode: int = -1
    landed: list[tuple[float, int]] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    acks: list[tuple[int, int]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    imu: list[tuple[float, float]] = field(default_factory=list)   # (t, body z accel m/s^2)
    types: set[str] = field(default_factory=set)
    origin: Any = None
    home: Any = None
    _last_hb: float = 0.0

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb > 1.0:
            self._last_hb = now
            self.conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def pump(self, timeout_s: float = 0.05) -> Any:
        self.heartbeat()
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None:
            return None
        if m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
            return m
        typ = m.get_type()
        self.types.add(typ)
        tb = getattr(m, "time_boot_ms", None)
        if isinstance(tb, int) and typ != "SET_ATTITUDE_TARGET":
            self.t_boot_s = max(self.t_boot_s, tb / 1000.0)
        if typ == "HEARTBEAT":
            self.armed = bool(m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = int(m.custom_mode)
        elif typ == "LOCAL_POSITION_NED":
            self.pos = Sample(m.time_boot_ms / 1000.0, m.x, m.y, m.z, m.vx, m.vy, m.vz)
            self.samples.append(self.pos)
        elif typ == "ATTITUDE":
            self.roll, self.pitch, self.yaw = m.roll, m.pitch, m.yaw
        elif typ == "EXTENDED_SYS_STATE":
            if not self.landed or self.landed[-1][1] != m.landed_state:
                self.landed.append((self.t_boot_s, int(m.landed_state)))
        elif typ == "STATUSTEXT":
            self.texts.append((self.t_boot_s, m.text))
        elif typ == "COMMAND_ACK":
            self.acks.append((int(m.command), int(m.result)))
        elif typ == "PARAM_VALUE":
            self.params[m.param_id] = float(m.param_value)
        elif typ == "RAW_IMU":
            self.imu.append((m.time_usec / 1e6, m.zacc * 9.80665e-3))
        elif typ == "GPS_GLOBAL_ORIGIN":
            self.origin = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        elif typ == "HOME_POSITION":
            self.home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        return m

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str,
             every: Callable[[], None] | None = None) -> None:
        """Pump until ``pred()``; ``every`` runs on each received position sample."""
        t0 = time.monotonic()
        while not pred():
            if time.monotonic() - t0 > timeout_s:
                raise FidelityError(f"no {what} within {timeout_s:.0f} s (wall)")
            m = self.pump()
            if every is not None and m is not None and m.get_type() == "LOCAL_POSITION_NED" \
                    and m.get_srcSystem() == 1:
                every()

    def command(self, cmd: int, *p: float) -> None:
        args = (list(p) + [0.0] * 7)[:7]
        self.conn.mav.command_long_send(1, 1, cmd, 0, *args)

    def interval(self, msg_id: int, hz: float) -> None:
        self.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def param_set(self, name: str, value: float, timeout_s: float) -> None:
        self.params.pop(name, None)
        t0 = time.monotonic()
        while True:
            self.conn.mav.param_set_send(1, 1, name.encode(), value, ml.MAV_PARAM_TYPE_REAL32)
            t1 = time.monotonic()
            while time.monotonic() - t1 < 1.0:
                self.pump()
                if name in self.params and abs(self.params[name] - value) < 1e-6:
                    return
            if time.monotonic() - t0 > timeout_s:
                raise FidelityError(f"{name} = {value:g} not confirmed within {timeout_s:.0f} s")

    def param_list(self, timeout_s: float) -> None:
        """PARAM_REQUEST_LIST: every parameter the vehicle lists (until 2 s of silence)."""
        self.conn.mav.param_request_list_send(1, 1)
        t0 = last = time.monotonic()
        n = len(self.params)
        while time.monotonic() - t0 < timeout_s and time.monotonic() - last < 2.0:
            self.pump()
            if len(self.params) != n:
                n, last = len(self.params), time.monotonic()

    def attitude(self, roll: float, pitch: float, thrust: float) -> None:
        q = euler_to_q(roll, pitch, self.yaw_hold)
        self.conn.mav.set_attitude_target_send(int(self.t_boot_s * 1000) & 0xFFFFFFFF, 1, 1, 7, q,
                                               0.0, 0.0, 0.0, thrust)

    yaw_hold: float = 0.0


def euler_to_q(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


# ---------------------------------------------------------------- the manoeuvres


@dataclass
class AltHold:
    """PI-D throttle loop on altitude (up) and climb rate; the integral learns the hover throttle."""

    hover: float
    ref_up: float
    kp: float = 0.09
    kd: float = 0.10
    ki: float = 0.04
    integ: float = 0.0
    t_last: float | None = None

    def thrust(self, s: Sample) -> float:
        err = self.ref_up - (-s.d)
        dt = 0.0 if self.t_last is None else max(0.0, min(0.2, s.t_s - self.t_last))
        self.t_last = s.t_s
        self.integ = max(-0.2, min(0.2, self.integ + self.ki * err * dt))
        return max(0.05, min(0.85, self.hover + self.integ + self.kp * err - self.kd * (-s.vd)))


def fly_manoeuvres(c: Client, speedup: float, *, list_params: bool = True) -> dict[str, Any]:
    """Fly (a), (d), (b), (c) on a connected vehicle; returns the figures (vehicle seconds, m/s)."""
    say = c.progress
    wall = lambda s: s / speedup + 20.0  # noqa: E731  wall bound of a wait of s vehicle seconds
    res: dict[str, Any] = {}
    c.wait(lambda: c.mode >= 0, 60, "heartbeat of the vehicle")
    say(f"vehicle found: mode {c.mode}, {'armed' if c.armed else 'disarmed'}")

    def streams() -> None:
        for mid, hz in ((32, 20), (30, 20), (245, 10), (27, 50), (2, 2)):
            c.interval(mid, hz)

    streams()
    if list_params:
        c.param_list(wall(60))
        say(f"{len(c.params)} parameters listed")
        res["angle_params"] = {k: v for k, v in c.params.items() if "ANGLE_MAX" in k}
    for name in ("MOT_THST_HOVER", "ANGLE_MAX", "ATC_ANGLE_BOOST", "MOT_SPOOL_TIME", "GUID_TIMEOUT"):
        if name not in c.params:
            c.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    c.param_set("GUID_OPTIONS", 8, wall(20))
    c.wait(lambda: "MOT_THST_HOVER" in c.params, wall(10), "MOT_THST_HOVER")
    res["params"] = {k: c.params[k] for k in ("MOT_THST_HOVER", "ANGLE_MAX", "ATC_ANGLE_BOOST",
                                               "MOT_SPOOL_TIME", "GUID_OPTIONS", "GUID_TIMEOUT")
                     if k in c.params}
    say("waiting for LOCAL_POSITION_NED (EKF using GPS)")
    t_req = time.monotonic()

    def re_request() -> None:
        nonlocal t_req
        if time.monotonic() - t_req > 5.0:
            t_req = time.monotonic()
            streams()

    t0w = time.monotonic()
    while c.pos is None:
        if time.monotonic() - t0w > wall(120):
            raise FidelityError("no LOCAL_POSITION_NED")
        c.pump()
        re_request()
    res["t_first_position_s"] = c.t_boot_s
    say(f"position at t = {c.t_boot_s:.1f} s (vehicle)")
    c.command(ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED_NOGPS)
    c.wait(lambda: c.mode == GUIDED_NOGPS, wall(10), "GUIDED_NOGPS")
    # arm (pre-arm checks may still fail for a while): retry every 2 s of vehicle time
    assert c.pos is not None
    z0 = c.pos.d
    c.yaw_hold = c.yaw
    t_try = -1e9
    t0w = time.monotonic()
    while not c.armed:
        if c.t_boot_s - t_try > 2.0:
            t_try = c.t_boot_s
            c.acks.clear()
            c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if time.monotonic() - t0w > wall(90):
            raise FidelityError(f"not armed; last texts: {c.texts[-5:]}")
        m = c.pump()
        if m is not None and m.get_type() == "COMMAND_ACK" and m.command == 400 and m.result == 0:
            break
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            z0 = c.pos.d
    t_arm = c.t_boot_s
    c.attitude(0.0, 0.0, 0.5)
    say(f"armed at t = {t_arm:.2f} s; thrust 0.5, level")
    res["landed_at_arm"] = c.landed[-1][1] if c.landed else None
    n0 = len(c.landed)
    # (a) arm -> lift-off
    state = {"thr": 0.5}

    def send() -> None:
        c.attitude(0.0, 0.0, state["thr"])

    c.wait(lambda: c.pos is not None and -(c.pos.d - z0) > 0.1, wall(20), "lift-off", every=send)
    assert c.pos is not None
    res["liftoff_s"] = c.pos.t_s - t_arm
    say(f"(a) lift-off {res['liftoff_s']:.2f} s after arming")
    # (d) hover at 5 m
    hover0 = float(c.params.get("MOT_THST_HOVER", 0.39))
    ctl = AltHold(hover0, -z0 + 5.0)
    hist: list[tuple[float, float, float, float]] = []   # t, thrust, up, climb

    def hold() -> None:
        assert c.pos is not None
        state["thr"] = ctl.thrust(c.pos)
        hist.append((c.pos.t_s, state["thr"], -c.pos.d, -c.pos.vd))
        send()

    def steady(span: float, tol_up: float = 0.1, tol_v: float = 0.05) -> bool:
        if not hist or hist[-1][0] - hist[0][0] < span:
            return False
        t_end = hist[-1][0]
        w = [h for h in hist if h[0] >= t_end - span]
        return all(abs(h[2] - ctl.ref_up) < tol_up and abs(h[3]) < tol_v for h in w)

    c.wait(lambda: steady(3.0), wall(60), "a steady hover at 5 m", every=hold)
    t_m = hist[-1][0]
    hist.clear()
    c.wait(lambda: bool(hist) and hist[-1][0] - t_m >= 3.0, wall(5), "hover", every=hold)
    res["hover_throttle"] = sum(h[1] for h in hist) / len(hist)
    res["mot_thst_hover"] = hover0
    res["landed_in_air"] = c.landed[n0:]
    say(f"(d) hover throttle {res['hover_throttle']:.3f} (MOT_THST_HOVER {hover0:.3f})")
    hover = res["hover_throttle"]
    # (b) throttle step 0.7 for 3 s
    assert c.pos is not None
    t_step = c.t_boot_s
    up0 = -c.pos.d
    state["thr"] = 0.7
    send()
    imu0 = len(c.imu)
    trace: list[Sample] = []

    def step() -> None:
        assert c.pos is not None
        trace.append(c.pos)
        send()

    c.wait(lambda: bool(trace) and trace[-1].t_s - t_step >= 3.0, wall(10), "3 s of the throttle step",
           every=step)
    res["step_climb_mps"] = -trace[-1].vd
    res["step_climb_curve"] = _curve(trace, t_step, lambda s: -s.vd)
    res["step_climb_m"] = -trace[-1].d - up0
    t05 = next((s.t_s for s in trace if -s.vd > 0.5), math.nan)
    res["step_to_0p5_mps_s"] = t05 - t_step
    res["step_dead_time_imu_s"] = _imu_dead_time(c.imu[max(0, imu0 - 50):], t_step)
    say(f"(b) climb {res['step_climb_mps']:.2f} m/s after 3 s "
        f"(0.5 m/s after {res['step_to_0p5_mps_s']:.2f} s)")
    # brake and hover again (reference: where a 6 m/s^2 stop would end)
    v = -trace[-1].vd
    ctl.ref_up = -trace[-1].d + v * v / 12.0
    ctl.t_last = None
    hist.clear()
    c.wait(lambda: steady(2.0, 0.3, 0.1), wall(60), "a hover after the throttle step", every=hold)
    # (c) pitch -15 deg, thrust hover / cos 15 for 2 s
    assert c.pos is not None
    t_step = c.t_boot_s
    vh0 = math.hypot(c.pos.vn, c.pos.ve)
    state_thr = hover / math.cos(math.radians(15))
    trace.clear()

    def pitch() -> None:
        assert c.pos is not None
        trace.append(c.pos)
        c.attitude(0.0, math.radians(-15.0), state_thr)

    pitch()
    c.wait(lambda: bool(trace) and trace[-1].t_s - t_step >= 2.0, wall(10), "2 s of the pitch step",
           every=pitch)
    s = trace[-1]
    res["pitch_speed_mps"] = math.hypot(s.vn, s.ve)
    res["pitch_speed_curve"] = _curve(trace, t_step, lambda s: math.hypot(s.vn, s.ve))
    res["pitch_speed_before_mps"] = vh0
    res["pitch_climb_mps"] = -s.vd
    res["pitch_reached_deg"] = math.degrees(c.pitch)
    say(f"(c) ground speed {res['pitch_speed_mps']:.2f} m/s after 2 s at -15 deg pitch "
        f"(climb {res['pitch_climb_mps']:.2f} m/s)")
    # level again and hand over to LAND (no wait)
    for _ in range(5):
        c.attitude(0.0, 0.0, hover)
        c.pump()
    c.command(ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)
    res["landed_states"] = c.landed
    res["streamed"] = sorted(c.types)
    res["extended_sys_state_streams"] = "EXTENDED_SYS_STATE" in c.types
    res["origin"], res["home"] = c.origin, c.home
    return res


def _curve(trace: list[Sample], t0: float, f: Callable[[Sample], float]) -> list[tuple[float, float]]:
    """(t - t0, f) every 0.25 s of vehicle time along a trace (the first sample at or after each)."""
    out: list[tuple[float, float]] = []
    for s in trace:
        if s.t_s - t0 >= 0.25 * len(out):
            out.append((round(s.t_s - t0, 3), round(f(s), 3)))
    return out


def _imu_dead_time(imu: list[tuple[float, float]], t_cmd: float) -> float | None:
    """Time from the command to the first IMU z-acceleration 1 m/s^2 away from its level before."""
    before = [a for t, a in imu if t < t_cmd]
    after = [(t, a) for t, a in imu if t >= t_cmd]
    if len(before) < 5 or not after:
        return None
    base = sum(before[-10:]) / len(before[-10:])
    for t, a in after:
        if abs(a - base) > 1.0:
            return t - t_cmd
    return None


# ---------------------------------------------------------------- running each SITL


def fly_ours(speedup: float, workdir: Path, say: Callable[[str], None]) -> dict[str, Any]:
    """Our SITL (``python -m sitl --udp 127.0.0.1:0``) with its defaults."""
    out = workdir / "ours.out"
    with open(out, "w", encoding="utf-8") as f:
        args = [sys.executable, "-m", "sitl", "--udp", "127.0.0.1:0", "--speedup", f"{speedup:g}"]
        p = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            t0 = time.monotonic()
            port = None
            while port is None:
                m = re.search(r"SITL ready: udp [0-9.]+:(\d+)", out.read_text(encoding="utf-8"))
                if m:
                    port = int(m.group(1))
                elif p.poll() is not None or time.monotonic() - t0 > 30:
                    raise FidelityError(f"our SITL did not start:\n{out.read_text(encoding='utf-8')[-2000:]}")
                else:
                    time.sleep(0.05)
            conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                              source_component=190)
            try:
                return fly_manoeuvres(Client(conn, progress=lambda s: say(f"ours: {s}")), speedup)
            finally:
                conn.close()
        finally:
            stop_process(p)


def fly_real(binary: Path, defaults: Path, speedup: float, workdir: Path,
             say: Callable[[str], None]) -> dict[str, Any]:
    """The real ArduCopter SITL on tcp:127.0.0.1:5760 (call inside a private network namespace)."""
    sitl = RealSitl(binary, defaults, workdir, speedup=speedup)
    sitl.start()
    try:
        sitl.wait_port(5760, 60)
        conn = mavutil.mavlink_connection("tcp:127.0.0.1:5760", source_system=255, source_component=190)
        try:
            res = fly_manoeuvres(Client(conn, progress=lambda s: say(f"real: {s}")), speedup)
        finally:
            conn.close()
    finally:
        sitl.stop()
    res["dataflash"] = str(sitl.dataflash())
    df = sitl.dataflash()
    if df is not None:
        res["dataflash_figures"] = dataflash_figures(df)
    return res


def arm_time(d: dict[str, list[dict[str, Any]]]) -> float | None:
    """When the vehicle armed, from a dataflash log read with MSG, EV and ARM (the log itself starts
    at arming, so the ARMED event is often not in it; the "Arming motors" text is)."""
    for r in d.get("ARM", []):
        if r.get("ArmState") == 1:
            return float(r["TimeUS"]) / 1e6
    for r in d.get("EV", []):
        if r.get("Id") == 10:
            return float(r["TimeUS"]) / 1e6
    for r in d.get("MSG", []):
        if "Arming motors" in str(r.get("Message")):
            return float(r["TimeUS"]) / 1e6
    return None


def dataflash_figures(path: Path) -> dict[str, Any]:
    """From the real SITL's own log: motors at zero after arming, throttle out, landed flag, lift-off
    (SIM2, the simulated vehicle at 400 Hz), and the dead time of a thrust step (GUIA: the attitude
    target it received; SIM2: its true vertical acceleration)."""
    d = read_dataflash(path, ("EV", "CTUN", "RCOU", "SIM2", "ARM", "MSG", "GUIA", "ATT"))
    out: dict[str, Any] = {}
    t_arm = arm_time(d)
    if t_arm is None:
        return out
    out["t_arm_s"] = t_arm
    ts = lambda r: float(r["TimeUS"]) / 1e6  # noqa: E731
    first_motor = next((ts(r) for r in d["RCOU"] if ts(r) >= t_arm and r["C1"] > 1000), None)
    if first_motor is not None:
        out["motors_zero_after_arm_s"] = first_motor - t_arm
    tho = next((ts(r) for r in d["CTUN"] if ts(r) >= t_arm and r["ThO"] > 0.0), None)
    if tho is not None:
        out["throttle_out_after_arm_s"] = tho - t_arm
    not_landed = next((ts(r) for r in d["EV"] if r["Id"] == 28 and ts(r) >= t_arm), None)
    if not_landed is not None:
        out["not_landed_after_arm_s"] = not_landed - t_arm
    sim = [(ts(r), float(r["PD"]), float(r["VD"])) for r in d["SIM2"]]
    if sim:
        pd0 = next(pd for t, pd, _ in sim if t >= t_arm)
        lift = next((t for t, pd, _ in sim if t >= t_arm and pd0 - pd > 0.1), None)
        if lift is not None:
            out["liftoff_after_arm_s"] = lift - t_arm
        moved = next((t for t, pd, _ in sim if t >= t_arm and pd0 - pd > 0.005), None)
        if moved is not None:
            out["first_motion_after_arm_s"] = moved - t_arm
    # the throttle step: the first attitude target of 0.7 after a hover
    guia = [(ts(r), float(r["Thrust"])) for r in d["GUIA"]]
    t_step = next((t for (t, th), (_, th0) in zip(guia[1:], guia[:-1], strict=False)
                   if th >= 0.695 and th0 < 0.6 and t - t_arm > 5.0), None)
    if t_step is not None and len(sim) > 10:
        out["step_t_s"] = t_step
        acc = [((t0 + t1) / 2, -(v1 - v0) / (t1 - t0)) for (t0, _, v0), (t1, _, v1)
               in zip(sim[:-1], sim[1:], strict=False) if t1 > t0]
        base = [a for t, a in acc if t_step - 0.3 <= t < t_step]
        if base:
            b = sum(base) / len(base)
            for thr in (0.5, 2.0):
                t_a = next((t for t, a in acc if t >= t_step and a - b > thr), None)
                if t_a is not None:
                    out[f"step_dead_time_{thr:g}_mps2_s"] = t_a - t_step
            a_end = [a for t, a in acc if t_step + 0.5 <= t < t_step + 0.7]
            if a_end:
                out["step_accel_at_0p5_s_mps2"] = sum(a_end) / len(a_end) - b
    yaw = next((float(r["Yaw"]) for r in d["ATT"] if ts(r) >= t_arm), None)
    out["heading_at_arm_deg"] = yaw
    params = {r["Name"]: r["Value"] for r in d["PARM"]}
    out["ANGLE_MAX"] = params.get("ANGLE_MAX")
    return out


# ---------------------------------------------------------------- the service on a mission: truth, frames


def env_speedup() -> float:
    """The real SITL's --speedup and the service's time_scale in tests/ardupilot (ARDUPILOT_SPEEDUP, 5)."""
    return float(os.environ.get("ARDUPILOT_SPEEDUP", "5"))


# WGS84
_A, _F = 6378137.0, 1 / 298.257223563
_E2 = _F * (2 - _F)


@dataclass(frozen=True)
class Geo:
    lat: float
    lon: float
    alt: float

    def ned(self, lat: np.ndarray, lon: np.ndarray, alt: np.ndarray) -> np.ndarray:
        """Points (degrees, degrees, m AMSL) in this point's local NED (WGS84 radii of curvature)."""
        phi = math.radians(self.lat)
        s = 1 - _E2 * math.sin(phi) ** 2
        r_m = _A * (1 - _E2) / s ** 1.5
        r_n = _A / math.sqrt(s)
        n = np.radians(np.asarray(lat) - self.lat) * r_m
        e = np.radians(np.asarray(lon) - self.lon) * r_n * math.cos(phi)
        return np.column_stack([n, e, -(np.asarray(alt) - self.alt)])


@dataclass(frozen=True)
class Mission:
    home: Geo | None
    waypoints: list[tuple[int, Geo, int]]      # (command, point with alt as written, frame)

    def ned(self, ground_alt: float) -> np.ndarray:
        """Waypoints in the home row's NED, heights of frame 3 (relative) above ``ground_alt``."""
        assert self.home is not None
        ref = Geo(self.home.lat, self.home.lon, ground_alt)
        out = []
        for _cmd, p, frame in self.waypoints:
            alt = p.alt + ground_alt if frame in (3, 6, 10) else p.alt
            out.append(ref.ned(np.array([p.lat]), np.array([p.lon]), np.array([alt]))[0])
        return np.array(out)


def read_mission(path: Path) -> Mission:
    """A QGC WPL 110 file (Mission Planner): the home row and the NAV commands."""
    home = None
    wps: list[tuple[int, Geo, int]] = []
    for line in path.read_text().splitlines()[1:]:
        f = line.split()
        if len(f) < 12:
            continue
        seq, frame, cmd = int(f[0]), int(f[2]), int(f[3])
        p = Geo(float(f[8]), float(f[9]), float(f[10]))
        if seq == 0:
            home = p
        elif cmd in (16, 21, 22):
            wps.append((cmd, p, frame))
    return Mission(home, wps)


def write_config(tmp: Path, mission: Path, speedup: float, obstacles: Path | None = None,
                 extra: str = "", connection: str = "tcp:127.0.0.1:5760", profile: str | None = None) -> Path:
    """A service config on its defaults (GUIDED_NOGPS, arm: auto, set_guid_options) for a SITL;
    ``profile``: the guidance profile (default: GuidanceConfig's, the paper's)."""
    cfg = tmp / "config.yaml"
    ob = f", obstacles: '{obstacles}'" if obstacles else ""
    cfg.write_text(
        f"link: {{connection: '{connection}', time_scale: {speedup:g}}}\n"
        f"mission: {{file: '{mission}'{ob}}}\n"
        "behaviour: {mode: GUIDED_NOGPS, arm: auto, set_guid_options: true" + extra + "}\n"
        + (f"guidance: {{profile: {profile}}}\n" if profile else "")
        + "log: {directory: logs}\n")
    return cfg


def run_service(tmp: Path, cfg: Path, timeout_s: float) -> tuple[int, str]:
    """``python -m mavguide run --config cfg`` until it exits (at most timeout_s wall seconds)."""
    out = tmp / "service.out"
    with open(out, "w", encoding="utf-8") as f:
        p = subprocess.Popen([sys.executable, "-m", "mavguide", "run", "--config", str(cfg)], cwd=tmp,
                             stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            code = p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            stop_process(p, 20.0)
            code = -999
    return code, out.read_text(encoding="utf-8", errors="replace")


class Watcher:
    """A silent second MAVLink peer on SERIAL1 (tcp 5762): heartbeats and status texts; it sends
    nothing until asked (so nothing of it is forwarded to the service's link)."""

    def __init__(self) -> None:
        self.ml = mavutil.mavlink
        self.c = mavutil.mavlink_connection("tcp:127.0.0.1:5762", source_system=254, source_component=190)
        self.armed: bool | None = None
        self.mode = -1
        self.texts: list[str] = []

    def pump(self, timeout_s: float = 0.1) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            m = self.c.recv_match(blocking=True, timeout=0.05)
            if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                self.armed = bool(m.base_mode & self.ml.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = int(m.custom_mode)
            elif m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)

    def set_mode(self, mode: int) -> None:
        self.c.mav.command_long_send(1, 1, self.ml.MAV_CMD_DO_SET_MODE, 0,
                                     self.ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 0, 0, 0, 0, 0)

    def wait_disarmed(self, timeout_s: float) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self.pump(0.2)
            if self.armed is False:
                return True
        return False

    def close(self) -> None:
        self.c.close()


@dataclass
class Truth:
    """The dataflash log of one flight, from arming on (vehicle seconds since boot)."""

    t_arm: float
    t: np.ndarray            # SIM: the simulated vehicle
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    ground_alt: float        # SIM altitude at arming (on the ground)
    att_t: np.ndarray        # ATT: the autopilot's attitude
    tilt_deg: np.ndarray
    sim_tilt_deg: np.ndarray
    texts: list[tuple[float, str]]
    modes: list[tuple[float, int]]
    arm_events: list[tuple[float, int]]
    params: dict[str, float]

    @property
    def height(self) -> np.ndarray:
        return self.alt - self.ground_alt

    def liftoff(self, dz: float = 0.1) -> float:
        i = np.flatnonzero((self.t >= self.t_arm) & (self.height > dz))
        return float(self.t[i[0]]) if len(i) else math.inf

    def ned(self, ref: Geo) -> np.ndarray:
        return ref.ned(self.lat, self.lon, self.alt)

    def hits(self, t0: float, t1: float) -> list[tuple[float, str]]:
        return [(t, s) for t, s in self.texts if "Hit ground" in s and t0 <= t <= t1]

    def angle_max_deg(self) -> tuple[str, float]:
        for name, scale in (("ANGLE_MAX", 0.01), ("ATC_ANGLE_MAX", 1.0)):
            if name in self.params:
                return name, self.params[name] * scale
        raise AssertionError("no ANGLE_MAX (or ATC_ANGLE_MAX) in the dataflash log's parameters")


def _tilt(roll_deg: np.ndarray, pitch_deg: np.ndarray) -> np.ndarray:
    c = np.cos(np.radians(roll_deg)) * np.cos(np.radians(pitch_deg))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def read_truth(path: Path) -> Truth:
    d = read_dataflash(path, ("SIM", "ATT", "MSG", "MODE", "ARM", "EV"))
    t_arm = arm_time(d)
    assert t_arm is not None, "no arming in the dataflash log"
    arms = [(r["TimeUS"] / 1e6, int(r["ArmState"])) for r in d["ARM"]]
    arms += [(r["TimeUS"] / 1e6, 1 if r["Id"] == 10 else 0) for r in d["EV"] if r["Id"] in (10, 11)]
    arms += [(r["TimeUS"] / 1e6, 0 if "Disarm" in str(r["Message"]) else 1) for r in d["MSG"]
             if "arming motors" in str(r["Message"]).lower()]
    arms.sort()
    sim = d["SIM"]
    t = np.array([r["TimeUS"] / 1e6 for r in sim])
    alt = np.array([r["Alt"] for r in sim])
    i0 = int(np.searchsorted(t, t_arm))
    att = d["ATT"]
    return Truth(
        t_arm=t_arm, t=t, lat=np.array([r["Lat"] for r in sim]), lon=np.array([r["Lng"] for r in sim]),
        alt=alt, ground_alt=float(alt[min(i0, len(alt) - 1)]),
        att_t=np.array([r["TimeUS"] / 1e6 for r in att]),
        tilt_deg=_tilt(np.array([r["Roll"] for r in att]), np.array([r["Pitch"] for r in att])),
        sim_tilt_deg=_tilt(np.array([r["Roll"] for r in sim]), np.array([r["Pitch"] for r in sim])),
        texts=[(r["TimeUS"] / 1e6, str(r["Message"])) for r in d["MSG"]],
        modes=[(r["TimeUS"] / 1e6, int(r["Mode"])) for r in d["MODE"]],
        arm_events=arms,
        params={str(r["Name"]): float(r["Value"]) for r in d["PARM"]},
    )


def tlog_points(tlog: Path) -> dict[str, Geo]:
    """GPS_GLOBAL_ORIGIN and HOME_POSITION as the vehicle sent them (the service's raw tlog)."""
    out: dict[str, Geo] = {}
    m = mavutil.mavlink_connection(str(tlog))
    while True:
        msg = m.recv_match(type=["GPS_GLOBAL_ORIGIN", "HOME_POSITION"])
        if msg is None:
            break
        key = "ekf_origin" if msg.get_type() == "GPS_GLOBAL_ORIGIN" else "vehicle_home"
        out[key] = Geo(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
    m.close()
    return out


def load_obstacles_in_frame(path: Path, points: dict[str, Geo]) -> tuple[str, Geo, list[Any]]:
    """The obstacle file's shapes in its declared frame's NED: (frame, its point, obstacles).

    ``frame`` (mission_home when absent, as the file format says for a mission with a home row),
    vehicle_home, ekf_origin or {lat, lon, alt}; ``points`` has the first three."""
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.obstacles import parse_obstacles

    data = yaml.safe_load(path.read_text())
    frame = data.pop("frame", None) or "mission_home"
    if isinstance(frame, dict):
        ref, name = Geo(float(frame["lat"]), float(frame["lon"]), float(frame["alt"])), "given point"
    else:
        ref, name = points[str(frame)], str(frame)
    obs = parse_obstacles(yaml.safe_dump(data), path, origin=GeoPoint(ref.lat, ref.lon, ref.alt))
    return name, ref, obs


def clearance(obstacles: list[Any], p: np.ndarray) -> dict[str, tuple[float, float]]:
    """Per obstacle: (closest approach in m, deepest penetration in m; > 0 means inside)."""
    from mavguide.guidance.obstacles import distance

    out = {}
    for ob in obstacles:
        poly = ob.raw()
        A, b = np.asarray(poly.A), np.asarray(poly.b)
        depth = float(np.max(np.min(b[None, :] - p @ A.T, axis=1)))
        # exact distance only where the face bound says it may be small
        lower = np.max(p @ A.T - b[None, :], axis=1)
        idx = np.flatnonzero(lower < 3.0)
        dmin = min((float(distance(poly, p[i])) for i in idx), default=float(lower.min()))
        out[ob.name] = (dmin, depth)
    return out


@dataclass
class MissionRun:
    """One flight of the service, as the truth saw it: positions in the mission home row's NED (D = 0
    at the home row's altitude), height above the ground, tilt, over [t_arm, t_end] (vehicle s)."""

    code: int
    out: str
    t: np.ndarray
    p_home: np.ndarray
    height: np.ndarray
    tilt_t: np.ndarray
    tilt_deg: np.ndarray
    t_arm: float
    t_end: float
    hits: list[tuple[float, str]]
    angle_max: tuple[str, float] | None
    points: dict[str, Geo]
    waypoint_index: np.ndarray
    folder: Path | None = None
    truth: Truth | None = None      # the real SITL's dataflash log


def _service_log(tmp: Path) -> tuple[Path | None, np.ndarray, float]:
    from mavguide.service.flightlog import read_flight_csv

    folders = sorted((tmp / "logs").glob("flight-*"))
    if not folders or not (folders[-1] / "flight.csv").is_file():
        return None, np.zeros(0), math.inf
    log = read_flight_csv(folders[-1] / "flight.csv")
    t = log["time_boot_s"]
    return folders[-1], np.asarray(log["waypoint_index"]), float(t[-1]) if len(t) else math.inf


def fly_mission_real(binary: Path, defaults: Path, speedup: float, workdir: Path, mission: Path,
                     obstacles: Path | None, home: str, extra: str = "", timeout_vehicle_s: float = 300.0,
                     land: bool = True, profile: str | None = None) -> MissionRun:
    """``mavguide run`` on a mission against the real SITL (inside a private network namespace);
    afterwards LAND through SERIAL1 (when still armed) and wait for the disarm, so the log is closed."""
    sitl = RealSitl(binary, defaults, workdir / "ardupilot", home=home, speedup=speedup)
    sitl.start()
    try:
        sitl.wait_port(5760, 60)
        w = Watcher()
        try:
            cfg = write_config(workdir, mission, speedup, obstacles, extra, profile=profile)
            code, out = run_service(workdir, cfg, timeout_vehicle_s / speedup + 60)
            w.pump(0.5)
            if land and w.armed:
                w.set_mode(LAND)
            w.wait_disarmed(120 / speedup + 30)
        finally:
            w.close()
    finally:
        sitl.stop()
    folder, wi, t_end = _service_log(workdir)
    df = sitl.dataflash()
    if df is None:
        raise FidelityError(f"the real SITL wrote no dataflash log; service output:\n{out[-2000:]}")
    z = read_truth(df)
    m = read_mission(mission)
    assert m.home is not None
    points = {"mission_home": m.home, **(tlog_points(folder / "mavlink.tlog") if folder else {})}
    sel = (z.t >= z.t_arm) & (z.t <= t_end)
    asel = (z.att_t >= z.t_arm) & (z.att_t <= t_end)
    try:
        amax: tuple[str, float] | None = z.angle_max_deg()
    except AssertionError:
        amax = None
    return MissionRun(code, out, z.t[sel], z.ned(m.home)[sel], z.height[sel], z.att_t[asel], z.tilt_deg[asel],
                      z.t_arm, t_end, z.hits(z.liftoff(), t_end), amax, points, wi, folder, z)


def fly_mission_ours(speedup: float, workdir: Path, mission: Path, obstacles: Path | None,
                     extra: str = "", timeout_vehicle_s: float = 300.0) -> MissionRun:
    """``mavguide run`` on a mission against our SITL (its defaults; home = the mission's home row)."""
    m = read_mission(mission)
    assert m.home is not None
    workdir.mkdir(parents=True, exist_ok=True)
    out_path = workdir / "ours.out"
    truth = workdir / "truth.npz"
    with open(out_path, "w", encoding="utf-8") as f:
        args = [sys.executable, "-m", "sitl", "--udp", "127.0.0.1:0", "--speedup", f"{speedup:g}",
                "--home", f"{m.home.lat},{m.home.lon},{m.home.alt}", "--log", str(truth)]
        p = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            port = _ready_port(p, out_path)
            cfg = write_config(workdir, mission, speedup, obstacles, extra,
                               connection=f"udpout:127.0.0.1:{port}")
            code, out = run_service(workdir, cfg, timeout_vehicle_s / speedup + 60)
        finally:
            stop_process(p)
    folder, wi, t_end = _service_log(workdir)
    with np.load(truth, allow_pickle=False) as zf:
        t, p_ned, q, armed = zf["t_s"], zf["p_ned"], zf["q_frd2ned"], zf["armed"]
        events = [(float(a), str(b)) for a, b in zip(zf["event_t_s"], zf["event_text"], strict=False)]
    i_arm = np.flatnonzero(armed > 0.5)
    t_arm = float(t[i_arm[0]]) if len(i_arm) else math.inf
    sel = (t >= t_arm) & (t <= t_end)
    c = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    tilt = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    h = -p_ned[:, 2]
    lift = t[sel][h[sel] > 0.1]
    t_lift = float(lift[0]) if len(lift) else math.inf
    texts = events + [(math.nan, ln) for ln in out_path.read_text(encoding="utf-8").splitlines()]
    hits = [(tt, s) for tt, s in texts if "Hit ground" in s and not tt < t_lift and not tt > t_end]
    points = {"mission_home": m.home, **(tlog_points(folder / "mavlink.tlog") if folder else {})}
    return MissionRun(code, out, t[sel], p_ned[sel], h[sel], t[sel], tilt[sel], t_arm, t_end, hits,
                      ("ANGLE_MAX", 30.0), points, wi, folder)


def _ready_port(p: subprocess.Popen[Any], out: Path, timeout_s: float = 30.0) -> int:
    t0 = time.monotonic()
    while True:
        m = re.search(r"SITL ready: udp [0-9.]+:(\d+)", out.read_text(encoding="utf-8"))
        if m:
            return int(m.group(1))
        if p.poll() is not None or time.monotonic() - t0 > timeout_s:
            raise FidelityError(f"our SITL did not start:\n{out.read_text(encoding='utf-8')[-2000:]}")
        time.sleep(0.05)


def mission_figures(run: MissionRun, mission: Path, obstacles: Path | None,
                    radius_m: float = 0.5) -> dict[str, Any]:
    """What issue 9 asserts, measured: heights after the climb, tilt, clearances, waypoints, the end."""
    m = read_mission(mission)
    assert m.home is not None
    # frame-3 heights are above the vehicle's home; truth D = 0 at the home row's altitude
    ground = run.points.get("vehicle_home", m.home).alt
    wps = m.ned(ground)
    wps[:, 2] -= ground - m.home.alt
    p, h = run.p_home, run.height
    out: dict[str, Any] = {"exit_code": run.code, "hits": run.hits}
    if len(p) == 0:
        return out
    out["max_height_m"] = float(h.max())
    climb = np.flatnonzero(h >= 0.6 * float(-wps[:, 2].max()) if len(wps) else h >= 0.6)
    if len(climb):
        out["max_height_after_climb_m"] = float(h[climb[0]:].max())
        out["min_height_after_climb_m"] = float(h[climb[0]:].min())
    out["tilt_max_deg"] = float(run.tilt_deg.max()) if len(run.tilt_deg) else None
    out["angle_max"] = run.angle_max
    hit: list[int] = []
    for wp in wps:
        d = np.linalg.norm(p - wp, axis=1)
        start = hit[-1] if hit else 0
        i = np.flatnonzero(d[start:] < radius_m + 0.05)
        if not len(i):
            break
        hit.append(start + int(i[0]))
    out["waypoints_reached"] = len(hit)
    out["waypoints"] = len(wps)
    wi = run.waypoint_index[run.waypoint_index >= 0].astype(int)
    out["index_in_order"] = bool(len(wi) and wi[0] == 0 and set(np.diff(wi).tolist()) <= {0, 1}
                                 and wi[-1] == len(wps) - 1)
    out["end_error_m"] = float(np.linalg.norm(p[-1] - wps[-1]))
    out["last_waypoint_ned"] = [float(x) for x in wps[-1]]
    if obstacles is not None:
        frame, ref, obs = load_obstacles_in_frame(obstacles, run.points)
        off = m.home.ned(np.array([ref.lat]), np.array([ref.lon]), np.array([ref.alt]))[0]
        cl = clearance(obs, p - off)
        out["frame"] = frame
        out["clearance_m"] = {k: round(d, 3) for k, (d, _) in cl.items()}
        out["inside_depth_m"] = {k: round(dep, 3) for k, (_, dep) in cl.items()}
        out["min_clearance_m"] = min(d for d, _ in cl.values())
    return out


# ---------------------------------------------------------------- the table


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    unit: str
    tol: float | None = 0.20      # relative tolerance; None: shown only


ROWS = (
    Row("liftoff_s", "(a) arm -> lift-off (climb > 0.1 m), thrust 0.5", "s"),
    Row("hover_throttle", "(d) hover throttle needed", ""),
    Row("mot_thst_hover", "(d) MOT_THST_HOVER", "", None),
    Row("hover_ratio", "(d) hover needed / MOT_THST_HOVER", "", 0.03),
    Row("step_climb_mps", "(b) thrust 0.7 from hover: climb after 3 s", "m/s"),
    Row("step_to_0p5_mps_s", "(b) thrust step -> 0.5 m/s climb", "s"),
    Row("step_dead_time_imu_s", "(b) thrust step -> IMU 1 m/s^2 (dead time)", "s", None),
    Row("pitch_speed_mps", "(c) pitch -15 deg, hover/cos15: speed after 2 s", "m/s"),
    Row("pitch_climb_mps", "(c) ... climb rate after 2 s", "m/s", None),
    Row("mission_max_height_after_climb_m", "(e) paper mission: max height after the climb", "m"),
    Row("mission_min_height_after_climb_m", "(e) ... min height after the climb", "m"),
    Row("mission_tilt_max_deg", "(e) ... max tilt", "deg"),
    Row("mission_min_clearance_m", "(e) ... closest approach to an obstacle", "m"),
    Row("mission_end_error_m", "(e) ... distance from w4 at the end", "m", None),
)


def table(ours: dict[str, Any] | None, real: dict[str, Any] | None) -> list[dict[str, Any]]:
    rows = []
    for res in (ours, real):
        if res and "hover_throttle" in res and res.get("mot_thst_hover"):
            res["hover_ratio"] = res["hover_throttle"] / res["mot_thst_hover"]
    for r in ROWS:
        a = None if ours is None else ours.get(r.key)
        b = None if real is None else real.get(r.key)
        ratio = a / b if isinstance(a, float) and isinstance(b, float) and b != 0 else None
        ok = None if ratio is None or r.tol is None else abs(ratio - 1.0) <= r.tol
        rows.append({"manoeuvre": r.label, "unit": r.unit, "ours": a, "real": b, "ratio": ratio,
                     "tolerance": r.tol, "pass": ok})
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    def f(v: Any) -> str:
        return "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))

    head = f"{'manoeuvre':<52} {'unit':<5} {'ours':>8} {'real':>8} {'ratio':>7}  {'tol':>5}  result"
    lines = [head, "-" * len(head)]
    for r in rows:
        tol = "-" if r["tolerance"] is None else f"{r['tolerance'] * 100:.0f}%"
        res = {None: "-", True: "pass", False: "FAIL"}[r["pass"]]
        lines.append(f"{r['manoeuvre']:<52} {r['unit']:<5} {f(r['ours']):>8} {f(r['real']):>8} "
                     f"{f(r['ratio']):>7}  {tol:>5}  {res}")
    return "\n".join(lines)


_MISSIONS = Path(__file__).resolve().parents[1] / "missions"
PAPER_MISSION = _MISSIONS / "paper.waypoints"
PAPER_OBSTACLES = _MISSIONS / "paper-obstacles.yaml"
HOVER_EXIT = ", exit_when_hovering_s: 2"    # behaviour settings added to the service's config


def _mission_rows(run: MissionRun, say: Callable[[str], None], who: str) -> dict[str, Any]:
    f = mission_figures(run, PAPER_MISSION, PAPER_OBSTACLES)
    g = lambda k: f.get(k) if isinstance(f.get(k), float) else math.nan  # noqa: E731
    say(f"{who}: (e) exit {run.code}, height {g('min_height_after_climb_m'):.2f}.."
        f"{g('max_height_after_climb_m'):.2f} m after the climb, tilt {g('tilt_max_deg'):.1f} deg, "
        f"closest {g('min_clearance_m'):.2f} m, ground strikes {len(f['hits'])}")
    return {f"mission_{k}": v for k, v in f.items()}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ardupilot", type=Path, default=None, metavar="PATH",
                   help=f"the real ArduCopter SITL binary (default: ${ENV_BINARY}); absent: ours only")
    p.add_argument("--defaults", type=Path, default=None, metavar="FILE",
                   help=f"its defaults file (default: ${ENV_DEFAULTS}, or copter.parm of its source tree)")
    p.add_argument("--speedup", type=float, default=5.0, help="both SITLs' speed-up (default 5)")
    p.add_argument("--only", choices=("ours", "real", "both"), default="both", help="which SITLs to fly")
    p.add_argument("--no-mission", dest="mission", action="store_false",
                   help="skip (e), the paper mission under mavguide run")
    p.add_argument("--json", action="store_true", help="print the table (and the raw figures) as JSON")
    p.add_argument("--workdir", type=Path, default=None,
                   help="keep the SITLs' files here (default: a tmp dir)")


def main(args: argparse.Namespace) -> int:
    def say(s: str) -> None:
        print(s, file=sys.stderr if args.json else sys.stdout, flush=True)

    if not 0.0 < args.speedup <= 100.0:
        print("mavguide-sitl fidelity: error: --speedup must be in (0, 100]", file=sys.stderr)
        return 2
    notes: list[str] = []
    real_spec: tuple[Path, Path] | None = None
    if args.only != "ours":
        if args.ardupilot is not None:
            spec = check_ardupilot(args.ardupilot, args.defaults or os.environ.get(ENV_DEFAULTS) or None)
        else:
            spec = ardupilot_from_env()
        if isinstance(spec, str):
            notes.append(f"real SITL skipped: {spec}")
        else:
            real_spec = spec
    ours = real = None
    with contextlib.ExitStack() as stack:
        work = args.workdir or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fidelity-")))
        work.mkdir(parents=True, exist_ok=True)
        if real_spec is not None:
            try:
                stack.enter_context(private_netns())
                say("in a private network namespace (loopback only)")
            except OSError as e:
                notes.append(f"real SITL skipped: no private network namespace ({e})")
                real_spec = None
        try:
            if args.only != "real":
                ours = fly_ours(args.speedup, work, say)
                if args.mission:
                    say("ours: (e) the paper mission under mavguide run")
                    run = fly_mission_ours(args.speedup, work / "mission-ours", PAPER_MISSION,
                                           PAPER_OBSTACLES, HOVER_EXIT)
                    ours.update(_mission_rows(run, say, "ours"))
            if real_spec is not None:
                real = fly_real(real_spec[0], real_spec[1], args.speedup, work / "ardupilot", say)
                if args.mission:
                    say("real: (e) the paper mission under mavguide run")
                    run = fly_mission_real(real_spec[0], real_spec[1], args.speedup, work / "mission-real",
                                           PAPER_MISSION, PAPER_OBSTACLES, PAPER_HOME, HOVER_EXIT)
                    real.update(_mission_rows(run, say, "real"))
        except FidelityError as e:
            print(f"mavguide-sitl fidelity: error: {e}", file=sys.stderr)
            return 1
    rows = table(ours, real)
    if args.json:
        print(json.dumps({"rows": rows, "ours": ours, "real": real, "notes": notes,
                          "speedup": args.speedup}, indent=2, default=str))
    else:
        print(format_table(rows))
        for n in notes:
            print(f"note: {n}")
    return 0 if all(r["pass"] is not False for r in rows) else 1


SUBCOMMANDS = {"fidelity": (add_arguments, main, "the same scripted manoeuvres on our SITL and on the real "
                             "ArduCopter SITL, side by side (see docs/ardupilot-sitl.md)")}


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mavguide-sitl fidelity", description=SUBCOMMANDS["fidelity"][2])
    add_arguments(p)
    return main(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(cli())
