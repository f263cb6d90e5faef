"""Helpers of the real-ArduCopter suite: the service as a subprocess over tcp:127.0.0.1:5760, a
watcher on SERIAL1 (tcp:127.0.0.1:5762), and the truth from the autopilot's dataflash log (SIM: the
simulated vehicle's true lat/lon/alt and attitude; ATT; MSG; MODE; ARM; PARM).

Expectations come from the mission and obstacle files, never from the service's own numbers.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sitl.fidelity import read_dataflash, stop_process


def speedup() -> float:
    """The real SITL's --speedup and the service's time_scale (ARDUPILOT_SPEEDUP, default 5)."""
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
                 extra: str = "") -> Path:
    cfg = tmp / "config.yaml"
    ob = f", obstacles: '{obstacles}'" if obstacles else ""
    cfg.write_text(
        f"link: {{connection: 'tcp:127.0.0.1:5760', time_scale: {speedup:g}}}\n"
        f"mission: {{file: '{mission}'{ob}}}\n"
        "behaviour: {mode: GUIDED_NOGPS, arm: auto, set_guid_options: true" + extra + "}\n"
        "log: {directory: logs}\n")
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
        from pymavlink import mavutil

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
    arms = [(r["TimeUS"] / 1e6, int(r["ArmState"])) for r in d["ARM"]]
    if not arms:
        arms = [(r["TimeUS"] / 1e6, 1 if r["Id"] == 10 else 0) for r in d["EV"] if r["Id"] in (10, 11)]
    t_arm = next(t for t, s in arms if s == 1)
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
    from pymavlink import mavutil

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
