"""End-to-end on PX4: ``mavguide mission download`` and ``mavguide check --vehicle`` against the SITL's
PX4 personality (``python -m sitl --autopilot px4``) over UDP, after a ground station uploaded a
mission as to PX4: four waypoints from seq 0, frame 6 (GLOBAL_RELATIVE_ALT), no home item (as measured
on the real PX4 SIH, docs/px4.md). Both commands read the autopilot from the heartbeat and take the
vehicle's HOME_POSITION (the SITL's ``--home``) for the home row.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import Gcs
from pymavlink import mavutil

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

ml = mavutil.mavlink
HOME = (-35.363261, 149.165230, 584.0)
# the paper's w1..w4 (missions/paper.waypoints), 1 m above home; NED around the home
PAPER_W_LATLON = [(-35.363251988, 149.165241002), (-35.363148344, 149.165241002),
                  (-35.363148344, 149.165373028), (-35.363251987, 149.165373028)]
PAPER_W_NED = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)
FRAME_GLOBAL_RELATIVE_ALT = 6


def _upload_px4_style(gcs: Gcs, timeout_s: float = 60.0) -> int:
    """MISSION_COUNT 4, then each requested waypoint as MISSION_ITEM_INT from seq 0 (no home item);
    the vehicle's final MISSION_ACK result."""
    c = gcs.c
    items = [(round(lat * 1e7), round(lon * 1e7)) for lat, lon in PAPER_W_LATLON]
    c.mav.mission_count_send(1, 1, len(items), 0)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = c.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True,
                         timeout=0.5)
        if m is None or m.get_srcSystem() != 1 or m.target_system != 255 or m.mission_type != 0:
            continue
        if m.get_type() == "MISSION_ACK":
            return int(m.type)
        x, y = items[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                    0, 0, 0, 0, x, y, 1.0, 0)
    pytest.fail(f"the upload did not end within {timeout_s} s")


def _mavguide(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mavguide", *args], capture_output=True, text=True,
                          timeout=120)


def test_px4_mission_download_and_check_vehicle_take_the_home_row_from_home_position(
        tmp_path: Path, sitl_factory: Any) -> None:
    sitl = sitl_factory("--autopilot", "px4", "--home", ",".join(str(v) for v in HOME))
    gcs = Gcs(sitl.port)
    try:
        assert _upload_px4_style(gcs) == ml.MAV_MISSION_ACCEPTED
    finally:
        gcs.close()
    conn = f"udpout:127.0.0.1:{sitl.port}"
    said = "PX4: the mission has no home item; home row from HOME_POSITION (-35.3632610, 149.1652300, 584.000"

    out = tmp_path / "px4.waypoints"
    d = _mavguide("mission", "download", conn, "-o", str(out))
    assert d.returncode == 0, d.stderr[-3000:]
    assert "Traceback" not in d.stderr and "mission: 4/4 items" in d.stderr and said in d.stderr
    assert f"wrote {out}: home + 4 items" in d.stdout
    lines = out.read_text().splitlines()
    assert lines[0] == "QGC WPL 110" and len(lines) == 6
    rows = [ln.split("\t") for ln in lines[1:]]
    # the home row: the vehicle's home (HOME_POSITION), seq 0, frame 0, NAV_WAYPOINT, altitude AMSL
    assert rows[0][:4] == ["0", "0", "0", "16"]
    assert [float(v) for v in rows[0][8:11]] == pytest.approx(HOME, abs=1e-7)
    # then the uploaded waypoints in order, one seq up
    for i, (row, (lat, lon)) in enumerate(zip(rows[1:], PAPER_W_LATLON, strict=True)):
        assert [int(v) for v in row[:4]] == [i + 1, 0, FRAME_GLOBAL_RELATIVE_ALT, 16]
        assert [float(v) for v in row[8:11]] == pytest.approx([lat, lon, 1.0], abs=0.51e-7)

    r = _mavguide("check", "--vehicle", conn, "--json")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "mission: 4/4 items" in r.stderr and said in r.stderr
    doc = json.loads(r.stdout)
    assert doc["flyable"] is True
    np.testing.assert_allclose(doc["waypoints_ned"], PAPER_W_NED, atol=0.01)   # around the vehicle's home

    f = _mavguide("check", "--mission", str(out), "--json")     # the written file reads the same
    assert f.returncode == 0, f.stdout[-3000:] + f.stderr[-2000:]
    np.testing.assert_allclose(json.loads(f.stdout)["waypoints_ned"], doc["waypoints_ned"], atol=1e-9)
