"""Issue 11 on the real ArduCopter SITL: the mission and fence a ground station uploaded, read back
and flown from the vehicle.

MAVProxy (a real ground station, the `gcs` extra) uploads ``missions/paper.waypoints`` and an
inclusion fence (Mission Planner rows of command 5001: a polygon N -10..25, E -10..25 m around the
mission's home row) to the real SITL over its SERIAL2 (tcp 5763; the real SITL serves MAVLink on TCP
only), with ``wp load`` and ``fence load``. Then ``mavguide mission download`` and ``mavguide check
--vehicle`` read them back (SERIAL0, tcp 5760), and ``mavguide run`` with ``mission.source: vehicle``
flies them, judged from the autopilot's dataflash log like the file's flight in
test_real_arducopter.py. A pymavlink peer on SERIAL1 (tcp 5762) watches the vehicle (its
mission counts, its home, the fence it refuses). Every wait is for an event; wall-clock timeouts are
only upper bounds. What the real autopilot does differently from our SITL: docs/ardupilot-sitl.md,
"Missions and fences on the real ArduCopter".
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from test_real_arducopter import PAPER, PAPER_OBSTACLES, _assert_paper_square_flown

import sitl.fidelity as fidelity
from mavguide.files.geodesy import GeoPoint, ned_to_geodetic
from sitl.fidelity import PAPER_HOME, Client, RealSitl, env_speedup, fly_mission_real, read_mission

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

pytest.importorskip(
    "MAVProxy", reason="MAVProxy is not installed: pip install -e '.[gcs]' installs it (the `gcs` extra)"
)
from mavproxy_gcs import MavProxy, mavproxy_script  # noqa: E402

ml = mavutil.mavlink
GCS_PORT = 5763        # SERIAL2 of the real SITL: MAVProxy
WATCH_PORT = 5762      # SERIAL1: our pymavlink peer (in flight, fly_mission_real's Watcher)
FENCE_NE = [(-10.0, -10.0), (25.0, -10.0), (25.0, 25.0), (-10.0, 25.0)]

# MavProxy (tests/mavproxy_gcs.py) starts MAVProxy on "--master udpout:127.0.0.1:PORT"; the real SITL
# has no UDP server, so MAVProxy is started through this script, which makes that master TCP
TCP_MASTER = """import runpy, sys
sys.argv = [{exe!r}] + [a.replace("udpout:", "tcp:") for a in sys.argv[1:]]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _paper_home() -> GeoPoint:
    home = read_mission(PAPER).home
    assert home is not None
    return GeoPoint(home.lat, home.lon, home.alt)


def write_fence(tmp: Path, ne: list[tuple[float, float]], count: int | None = None) -> Path:
    """A Mission Planner fence file: one 5001 row (inclusion polygon vertex, frame 0) per corner at
    (N, E) metres from the paper mission's home row, param1 = ``count`` (default: the corners)."""
    home = _paper_home()
    rows = ["QGC WPL 110"]
    for i, (n, e) in enumerate(ne):
        p = ned_to_geodetic([n, e, 0.0], home)
        rows.append(f"{i}\t0\t0\t5001\t{count or len(ne)}\t0\t0\t0\t{p.lat_deg:.8f}\t{p.lon_deg:.8f}\t0\t1")
    f = tmp / f"fence-{len(ne)}.waypoints"
    f.write_text("\n".join(rows) + "\n")
    return f


def wpl_rows(path: Path) -> list[list[float]]:
    """A QGC WPL file's rows as numbers: frame, command, param1..4, lat, lon, alt."""
    lines = path.read_text().splitlines()[1:]
    return [[float(v) for v in ln.split()[2:11]] for ln in lines if ln.strip()]


def upload_with_mavproxy(tmp: Path, mission: Path, fence: Path) -> None:
    """``wp load`` and ``fence load`` from MAVProxy on SERIAL2, each until the vehicle's own answer
    ("Flight plan received"; "Fence Indexed OK" after MAVProxy's last item)."""
    exe = mavproxy_script()
    if exe is None:
        pytest.skip("MAVProxy is importable but its mavproxy.py script is not on PATH nor next to python")
    wrapper = tmp / "mavproxy_tcp.py"
    wrapper.write_text(TCP_MASTER.format(exe=exe))
    mp = MavProxy(str(wrapper), GCS_PORT, tmp)
    try:
        mp.until(r"online system 1", 60)
        mp.send(f"wp load {mission}")
        mp.until(r"Flight plan received", 60)
        mp.send(f"fence load {fence}")
        mp.until(r"Sent all \d+ fence items", 60)
        mp.until(r"Fence Indexed OK", 30)
    finally:
        mp.stop()


def mission_count(c: Client, mission_type: int) -> int:
    """MISSION_REQUEST_LIST -> the vehicle's MISSION_COUNT."""
    got: list[int] = []

    def answered() -> bool:
        m = c.conn.messages.get("MISSION_COUNT")
        if m is not None and m.mission_type == mission_type:
            got.append(int(m.count))
        return bool(got)

    c.conn.messages.pop("MISSION_COUNT", None)
    c.conn.mav.mission_request_list_send(1, 1, mission_type)
    c.wait(answered, 10, f"MISSION_COUNT (type {mission_type})")
    return got[0]


def upload_with_pymavlink(c: Client, fence: Path) -> tuple[int, list[str]]:
    """A fence upload answered item by item: (MISSION_ACK type, the vehicle's requests)."""
    rows = wpl_rows(fence)
    c.conn.messages.pop("MISSION_ACK", None)
    asked: list[str] = []

    def step() -> bool:
        m = c.conn.messages.get("MISSION_ACK")
        if m is not None and m.type == ml.MAV_MISSION_NO_SPACE and not asked:
            # still booting (its storage not sized yet: room for 0 items): ask again
            c.conn.messages.pop("MISSION_ACK")
            c.conn.mav.mission_count_send(1, 1, len(rows), 1)
            return False
        if m is not None:
            return True
        for kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            r = c.conn.messages.pop(kind, None)
            if r is not None and r.mission_type == 1:
                asked.append(f"{kind}({r.seq})")
                frame, cmd, p1, p2, p3, p4, lat, lon, alt = rows[r.seq]
                c.conn.mav.mission_item_int_send(1, 1, r.seq, int(frame), int(cmd), 0, 1, p1, p2, p3, p4,
                                                 round(lat * 1e7), round(lon * 1e7), alt, 1)
        return False

    c.conn.mav.mission_count_send(1, 1, len(rows), 1)
    c.wait(step, 20, "MISSION_ACK of the fence upload")
    return int(c.conn.messages["MISSION_ACK"].type), asked


def wait_for_home(c: Client) -> tuple[float, float, float]:
    """The vehicle's HOME_POSITION (lat, lon, alt AMSL) once it has one: ArduPilot sets it with the
    EKF origin from the GPS, and only then is mission item 0 its home (and uploads certain to be taken:
    while it boots it answers MISSION_COUNT with MAV_MISSION_NO_SPACE)."""
    c.interval(ml.MAVLINK_MSG_ID_HOME_POSITION, 2)
    c.wait(lambda: c.home is not None and c.home[0] != 0.0, 120, "HOME_POSITION")
    assert c.home is not None
    return c.home


def mavguide(*args: str, timeout_s: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mavguide", *args], capture_output=True, text=True,
                          timeout=timeout_s)


def test_mavproxy_uploads_and_mavguide_reads_back_on_real_arducopter(tmp_path: Path,
                                                                     netns: tuple[Path, Path]) -> None:
    """What the fresh real vehicle holds; it refuses a fence whose vertex count is wrong; MAVProxy
    uploads the mission and fence; ``mission download`` writes the file's rows (item 0: the vehicle's
    home) and the fence's, ``check --vehicle`` gives the file's waypoints and the fence's box."""
    sitl = RealSitl(*netns, tmp_path / "ardupilot", home=PAPER_HOME, speedup=env_speedup())
    sitl.start()
    c = None
    try:
        sitl.wait_port(5760, 60)
        c = Client(mavutil.mavlink_connection(f"tcp:127.0.0.1:{WATCH_PORT}", source_system=250,
                                              source_component=190), progress=lambda s: None)
        c.wait(lambda: c.mode >= 0, 30, "heartbeat")
        fresh = (mission_count(c, 0), mission_count(c, 1))
        print(f"fresh vehicle, no home yet: MISSION_COUNT mission {fresh[0]}, fence {fresh[1]}")
        assert fresh == (0, 0)
        # three vertices of a polygon that says it has four: refused (before the vehicle has an origin)
        n_texts = len(c.texts)
        ack, asked = upload_with_pymavlink(c, write_fence(tmp_path, FENCE_NE[:3], count=4))
        c.wait(lambda: any("Fence validation failed" in t for _, t in c.texts[n_texts:]), 10,
               "STATUSTEXT 'Fence validation failed'")
        print(f"3 vertices with param1 = 4: MISSION_ACK {ack}, asked {asked}, texts "
              f"{[t for _, t in c.texts[n_texts:] if 'ence' in t or 'count' in t]}, origin {c.origin}")
        assert ack == ml.MAV_MISSION_ERROR
        # the real vehicle asks for each item with MISSION_REQUEST (id 40), not MISSION_REQUEST_INT
        assert asked == [f"MISSION_REQUEST({i})" for i in range(3)]
        assert mission_count(c, 1) == 0
        # item 0 is the vehicle's home: wait until it has one
        home = wait_for_home(c)
        with_home = (mission_count(c, 0), mission_count(c, 1))
        print(f"vehicle home {home}, EKF origin {c.origin}: MISSION_COUNT mission {with_home[0]}, "
              f"fence {with_home[1]}")
        assert with_home == (1, 0)        # ArduPilot's mission holds its home as item 0 once it has one
        fence = write_fence(tmp_path, FENCE_NE)
        upload_with_mavproxy(tmp_path, PAPER, fence)
        assert (mission_count(c, 0), mission_count(c, 1)) == (5, 4)
        c.conn.close()
        c = None

        conn = "tcp:127.0.0.1:5760"
        got, got_fence = tmp_path / "got.waypoints", tmp_path / "got-fence.waypoints"
        d = mavguide("mission", "download", conn, "-o", str(got), "--fence-out", str(got_fence))
        assert d.returncode == 0, d.stdout[-2000:] + d.stderr[-3000:]
        print(got.read_text(), got_fence.read_text(), sep="")
        rows = wpl_rows(got)
        assert len(rows) == 5
        np.testing.assert_allclose(rows[1:], wpl_rows(PAPER)[1:], atol=1e-6)
        np.testing.assert_allclose(rows[0][6:8], home[:2], atol=2e-7)       # item 0: the vehicle's home
        assert rows[0][8] == pytest.approx(home[2], abs=0.01)
        np.testing.assert_allclose(wpl_rows(got_fence), wpl_rows(fence), atol=1e-6)

        r = mavguide("check", "--vehicle", conn, "--obstacles", str(PAPER_OBSTACLES), "--json")
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
        assert "Traceback" not in r.stderr and "mission: 5/5 items" in r.stderr
        f = mavguide("check", "--mission", str(PAPER), "--fence", str(fence), "--obstacles",
                     str(PAPER_OBSTACLES), "--json")
        assert f.returncode == 0, f.stdout[-3000:] + f.stderr[-2000:]
    finally:
        if c is not None:
            c.conn.close()
        sitl.stop()
    vehicle, file = json.loads(r.stdout), json.loads(f.stdout)
    keys = ("flyable", "waypoints_ned", "position_box_ned")
    print("check --vehicle:", json.dumps({k: vehicle[k] for k in keys}))
    print("check --mission:", json.dumps({k: file[k] for k in keys}))
    assert vehicle["flyable"] is file["flyable"] is True
    # the vehicle's home (item 0) is where its EKF origin is, centimetres from the file's home row
    h = _paper_home()
    print(f"item 0 - home row: {(home[0] - h.lat_deg) * 1e7:.0f}e-7 deg lat, "
          f"{(home[1] - h.lon_deg) * 1e7:.0f}e-7 deg lon, {home[2] - h.alt_m:+.3f} m")
    np.testing.assert_allclose(vehicle["waypoints_ned"], file["waypoints_ned"], atol=0.05)
    for key in ("lo", "hi"):
        np.testing.assert_allclose(vehicle["position_box_ned"][key][:2], file["position_box_ned"][key][:2],
                                   atol=0.05)
    lo, hi = vehicle["position_box_ned"]["lo"], vehicle["position_box_ned"]["hi"]
    np.testing.assert_allclose([lo[0], lo[1], hi[0], hi[1]], [-10, -10, 25, 25], atol=0.1)


def test_vehicle_mission_flown_on_real_arducopter(tmp_path: Path, netns: tuple[Path, Path],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """MAVProxy uploads the paper mission and the fence once the real SITL has its home; ``mavguide run``
    with ``mission.source: vehicle`` (else the file flight's config: the service's defaults, the
    paper obstacles, exit after 2 s of hovering) downloads and flies them: what the file's flight
    asserts, and the plan in the service's words."""
    fence = write_fence(tmp_path, FENCE_NE)
    run_service, write_config = fidelity.run_service, fidelity.write_config

    def vehicle_source(*args: Any, **kw: Any) -> Path:
        cfg = write_config(*args, **kw)
        text, n = re.subn(r"mission: \{file: '[^']*'", "mission: {source: vehicle", cfg.read_text())
        assert n == 1, text
        cfg.write_text(text)
        return cfg

    def upload_then_run(tmp: Path, cfg: Path, timeout_s: float) -> tuple[int, str]:
        c = Client(mavutil.mavlink_connection(f"tcp:127.0.0.1:{GCS_PORT}", source_system=250,
                                              source_component=190), progress=lambda s: None)
        try:
            wait_for_home(c)
        finally:
            c.conn.close()
        upload_with_mavproxy(tmp, PAPER, fence)
        return run_service(tmp, cfg, timeout_s)

    # fly_mission_real as for the file (the real SITL, the watcher, the truth), but the service's
    # config reads the vehicle's mission, and MAVProxy uploads it just before the service starts
    monkeypatch.setattr(fidelity, "write_config", vehicle_source)
    monkeypatch.setattr(fidelity, "run_service", upload_then_run)
    run = fly_mission_real(*netns, env_speedup(), tmp_path, PAPER, PAPER_OBSTACLES, PAPER_HOME,
                           ", exit_when_hovering_s: 2")
    assert "source: vehicle" in (tmp_path / "config.yaml").read_text()
    assert "downloading the vehicle's mission: 5/5 items" in run.out, run.out[-3000:]
    assert "the vehicle holds a mission of 4 items and a fence of 4" in run.out
    assert "fence: the vehicle's (4 items)" in run.out
    assert "mission: 4 waypoints" in run.out
    _assert_paper_square_flown(run, PAPER_OBSTACLES, 0.5)
    box = next(ln for ln in run.out.splitlines() if "position box NED" in ln)
    print(box)
    lo_n, lo_e = (float(v) for v in box.split("(")[1].split(",")[:2])
    assert lo_n == pytest.approx(-10.0, abs=0.2) and lo_e == pytest.approx(-10.0, abs=0.2), box
