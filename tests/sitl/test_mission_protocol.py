"""The SITL's mission, fence and rally storage over the MAVLink mission protocol, with a pymavlink
client on 127.0.0.1 UDP (issue 11).

Expected values come from the real Mission Planner files (read with pymavlink's own loader,
``mavwp``, not with the SITL's code), from the MAVLink spec (MISSION_ITEM_INT carries latitude and
longitude as degrees * 1e7, MAV_MISSION_RESULT codes) and from ArduPilot's MissionItemProtocol
(item 0 is the vehicle's home; a missing item is asked for again after 1 s, an upload is given up
8 s after the last item with OPERATION_CANCELLED; a second ground station is DENIED; a fence whose
polygon count does not match its vertices is refused). Times are the vehicle's (time_boot_ms).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil, mavwp
from test_protocol import FAST, command, recv

ML = mavutil.mavlink
pytestmark = pytest.mark.e2e

DATA = Path(__file__).resolve().parents[1] / "files" / "data"
MISSION_FILE = DATA / "ardupilot_autotest_DO_CHANGE_SPEED_mission.txt"
LONG_MISSION_FILE = DATA / "kuyash71_Lemniscate_mission.waypoints"
FENCE_SOURCE = DATA / "nxxvaa_fence_test_mission.waypoints"
LEGACY_FENCE = DATA / "ardupilot_autotest_fence_in_middle_of_nowhere.txt"
MISSION, FENCE = ML.MAV_MISSION_TYPE_MISSION, ML.MAV_MISSION_TYPE_FENCE
GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}


# --- the files, read with pymavlink ---------------------------------------------------------------
def file_rows(path: Path, loader: Any = None) -> list[Any]:
    """The rows of a QGC WPL 110 file as pymavlink's loader reads them (MISSION_ITEM, degrees)."""
    wp = loader if loader is not None else mavwp.MAVWPLoader()
    wp.load(str(path))
    return [wp.wp(i) for i in range(wp.count())]


def consistent_fence(tmp_path: Path) -> Path:
    """The real nxxvaa fence's vertices (its 5001 rows) as a fence ArduPilot stores: only the fence
    rows, numbered from 0, param1 = the number of vertices the file really has (it says 5, has 4)."""
    lines = FENCE_SOURCE.read_text().splitlines()
    rows = [ln.split("\t") for ln in lines[1:] if ln.split("\t")[3] == "5001"]
    out = ["QGC WPL 110"]
    for i, r in enumerate(rows):
        out.append("\t".join([str(i), r[1], r[2], r[3], f"{len(rows)}.0", *r[5:]]))
    path = tmp_path / "fence.waypoints"
    path.write_text("\n".join(out) + "\n")
    return path


def as_int_item(row: Any, seq: int, mission_type: int) -> tuple:
    """MISSION_ITEM_INT fields of a file row: lat/lon * 1e7 in a global frame (common.xml)."""
    k = 1e7 if row.frame in GLOBAL_FRAMES else 1.0
    return (seq, row.frame, row.command, row.param1, row.param2, row.param3, row.param4,
            int(round(row.x * k)), int(round(row.y * k)), row.z, mission_type)


def items_of(path: Path, mission_type: int) -> list[tuple]:
    """The MISSION_ITEM_INT fields of every row of a file (pymavlink's fence loader for a fence)."""
    loader = mavwp.MissionItemProtocol_Fence() if mission_type == FENCE else None
    return [as_int_item(r, i, mission_type) for i, r in enumerate(file_rows(path, loader))]


def assert_fence_equal(got: list[Any], expected: list[tuple]) -> None:
    """Command, param1 (vertex count or radius) and lat/lon of every fence item, in order."""
    assert [(m.command, m.param1, m.x, m.y) for m in got] == [(e[2], e[3], e[7], e[8]) for e in expected]


# --- the protocol, as a ground station speaks it -------------------------------------------------
def upload(c: Any, items: list[tuple], mission_type: int, timeout: float = 60.0,
           legacy: bool = False) -> int | None:
    """MISSION_COUNT, then every item the vehicle requests; the final MISSION_ACK's result (None if
    it never came, e.g. lost on a lossy link)."""
    c.mav.mission_count_send(c.target_system, c.target_component, len(items), mission_type)
    deadline = time.monotonic() + timeout
    last_sent = time.monotonic()
    while time.monotonic() < deadline:
        m = c.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True,
                         timeout=0.2)
        if m is None:
            if len(items) and time.monotonic() - last_sent > 15.0:
                return None  # the vehicle stopped asking: it finished (or gave up); the ack was lost
            continue
        if m.mission_type != mission_type or m.target_system != c.mav.srcSystem:
            continue  # the channel's other ground stations see these too
        if m.get_type() == "MISSION_ACK":
            return int(m.type)
        seq, frame, cmd, p1, p2, p3, p4, x, y, z, mt = items[m.seq]
        if legacy:
            k = 1e7 if frame in GLOBAL_FRAMES else 1.0
            c.mav.mission_item_send(c.target_system, c.target_component, seq, frame, cmd, 0, 1,
                                    p1, p2, p3, p4, x / k, y / k, z, mt)
        else:
            c.mav.mission_item_int_send(c.target_system, c.target_component, seq, frame, cmd, 0, 1,
                                        p1, p2, p3, p4, x, y, z, mt)
        last_sent = time.monotonic()
    pytest.fail(f"upload of {len(items)} items (type {mission_type}) did not end within {timeout} s")


def _ask(c: Any, send: Any, kind: str, cond: Any, timeout: float = 60.0, every: float = 1.5) -> Any:
    """Send, and again every ``every`` s, until a ``kind`` satisfying ``cond`` arrives."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        send()
        t_next = time.monotonic() + every
        while time.monotonic() < min(t_next, deadline):
            m = c.recv_match(type=kind, blocking=True, timeout=0.1)
            if m is not None and cond(m):
                return m
    pytest.fail(f"no {kind} within {timeout} s")


def download(c: Any, mission_type: int, legacy: bool = False) -> list[Any]:
    """MISSION_REQUEST_LIST, every item by MISSION_REQUEST_INT (or MISSION_REQUEST), MISSION_ACK;
    requests are repeated as a ground station does on a lossy link."""
    ts, tc = c.target_system, c.target_component
    n = _ask(c, lambda: c.mav.mission_request_list_send(ts, tc, mission_type), "MISSION_COUNT",
             lambda m: m.mission_type == mission_type).count
    out = []
    kind = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
    for seq in range(n):
        if legacy:
            def send(seq: int = seq) -> None:
                c.mav.mission_request_send(ts, tc, seq, mission_type)
        else:
            def send(seq: int = seq) -> None:
                c.mav.mission_request_int_send(ts, tc, seq, mission_type)
        out.append(_ask(c, send, kind, lambda m, seq=seq: m.seq == seq and m.mission_type == mission_type))
    c.mav.mission_ack_send(ts, tc, ML.MAV_MISSION_ACCEPTED, mission_type)
    return out


def assert_items_equal(got: list[Any], expected: list[tuple], skip_seq0: bool = False) -> None:
    assert len(got) == len(expected)
    for m, e in zip(got, expected, strict=True):
        if skip_seq0 and m.seq == 0:
            continue
        seq, frame, cmd, p1, p2, p3, p4, x, y, z, mt = e
        assert (m.seq, m.command, m.x, m.y, m.mission_type) == (seq, cmd, x, y, mt), (m, e)
        params = [m.param1, m.param2, m.param3, m.param4, m.z]
        assert params == pytest.approx([p1, p2, p3, p4, z], rel=1e-6), m
        assert m.frame == frame and m.autocontinue == 1 and m.current == 0, m


def boot_ms(c: Any) -> int:
    return int(recv(c, "ATTITUDE", 10).time_boot_ms)


def home_args(path: Path) -> tuple[str, str]:
    """``--home`` at the file's home row (so item 0, the vehicle's home, is the file's)."""
    h = file_rows(path)[0]
    return ("--home", f"{h.x},{h.y},{h.z}")


# --- the tests ---------------------------------------------------------------------------------------
def test_upload_then_download_round_trips_a_real_mission_item_0_is_home(sitl_factory, mav_client):
    rows = file_rows(MISSION_FILE)
    s = sitl_factory(*FAST, "--speedup", "4", *home_args(MISSION_FILE))
    c = mav_client(s.port)
    recv(c, "HOME_POSITION", 20)  # home is set (GPS lock)
    items = [as_int_item(r, i, MISSION) for i, r in enumerate(rows)]
    assert upload(c, items, MISSION) == ML.MAV_MISSION_ACCEPTED
    got = download(c, MISSION)
    assert_items_equal(got, items, skip_seq0=True)
    # item 0: the vehicle's home, frame GLOBAL (AMSL), NAV_WAYPOINT, as ArduPilot sends it
    home = rows[0]
    assert (got[0].command, got[0].frame) == (ML.MAV_CMD_NAV_WAYPOINT, ML.MAV_FRAME_GLOBAL)
    assert got[0].x == pytest.approx(home.x * 1e7, abs=1) and got[0].y == pytest.approx(home.y * 1e7, abs=1)
    assert got[0].z == pytest.approx(home.z, abs=0.01)
    assert "Flight plan received" in s.output()


def test_fence_round_trip_and_a_wrong_vertex_count_is_refused(sitl_factory, mav_client, tmp_path):
    fence_rows = file_rows(consistent_fence(tmp_path), mavwp.MissionItemProtocol_Fence())
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    items = [as_int_item(r, i, FENCE) for i, r in enumerate(fence_rows)]
    assert [r.command for r in fence_rows] == [ML.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4
    assert upload(c, items, FENCE) == ML.MAV_MISSION_ACCEPTED
    got = download(c, FENCE)
    assert [(m.seq, m.command, m.param1, m.x, m.y) for m in got] == [
        (e[0], e[2], 4.0, e[7], e[8]) for e in items
    ]
    # ArduPilot returns fence items in frame GLOBAL with z = 0 (MissionItemProtocol_Fence)
    assert all(m.frame == ML.MAV_FRAME_GLOBAL and m.z == 0 for m in got)
    # the file as saved: its polygon rows say 5 vertices and there are 4 (and a home row first):
    # ArduPilot's validate_fence refuses it at the end, and the stored fence stays
    raw = [as_int_item(r, i, FENCE) for i, r in enumerate(file_rows(FENCE_SOURCE)) if r.command == 5001]
    raw = [(i, *e[1:]) for i, e in enumerate(raw)]
    assert upload(c, raw, FENCE) == ML.MAV_MISSION_ERROR
    assert [(m.param1, m.x) for m in download(c, FENCE)] == [(4.0, e[7]) for e in items]
    out = s.output()
    assert "Incorrect item count" in out and "Fence validation failed" in out
    # a mission command is no fence item: MAV_MISSION_UNSUPPORTED ends the upload
    bad = [(0, 3, ML.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, items[0][7], items[0][8], 10.0, FENCE)]
    assert upload(c, bad, FENCE) == ML.MAV_MISSION_UNSUPPORTED


def test_clear_all_and_count_zero_clear_one_mission_type(sitl_factory, mav_client, tmp_path):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    mission = items_of(MISSION_FILE, MISSION)
    fence = items_of(consistent_fence(tmp_path), FENCE)
    assert upload(c, mission, MISSION) == ML.MAV_MISSION_ACCEPTED
    assert upload(c, fence, FENCE) == ML.MAV_MISSION_ACCEPTED
    c.mav.mission_clear_all_send(c.target_system, c.target_component, MISSION)
    assert recv(c, "MISSION_ACK", cond=lambda m: m.mission_type == MISSION).type == ML.MAV_MISSION_ACCEPTED
    # what is left is item 0, the vehicle's home (the real ArduCopter counts 1 once it has a home)
    assert [it.seq for it in download(c, MISSION)] == [0]
    assert len(download(c, FENCE)) == len(fence)  # the fence is another list
    assert upload(c, [], FENCE) == ML.MAV_MISSION_ACCEPTED  # MISSION_COUNT 0 clears too
    assert download(c, FENCE) == []


def test_a_second_upload_is_denied_and_an_abandoned_one_times_out(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "2")
    a = mav_client(s.port)
    b = mav_client(s.port, source_system=254)
    a.mav.mission_count_send(1, 1, 3, MISSION)
    first = recv(a, "MISSION_REQUEST", cond=lambda m: m.seq == 0 and m.target_system == 255)
    t0 = boot_ms(a)
    # another ground station can neither upload nor download that type meanwhile
    b.mav.mission_count_send(1, 1, 2, MISSION)
    assert recv(b, "MISSION_ACK", cond=lambda m: m.target_system == 254).type == ML.MAV_MISSION_DENIED
    b.mav.mission_request_list_send(1, 1, MISSION)
    assert recv(b, "MISSION_ACK", cond=lambda m: m.target_system == 254).type == ML.MAV_MISSION_DENIED
    # nobody answers: the request comes again about every second, then OPERATION_CANCELLED at 8 s
    stamps: list[int] = []
    t_ms = t0
    deadline = time.monotonic() + 40.0
    while time.monotonic() < deadline:
        m = a.recv_match(type=["ATTITUDE", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_type() == "ATTITUDE":
            t_ms = m.time_boot_ms
        elif m.get_type() == "MISSION_REQUEST" and m.target_system == 255:
            stamps.append(t_ms)
        elif m.get_type() == "MISSION_ACK" and m.target_system == 255:
            assert m.type == ML.MAV_MISSION_OPERATION_CANCELLED
            assert 7_500 <= t_ms - t0 <= 8_600, (t0, t_ms)
            break
    else:
        pytest.fail("the abandoned upload was never cancelled")
    assert first.mission_type == MISSION
    steps = [b - a_ for a_, b in zip([t0, *stamps], stamps, strict=False)]
    assert len(stamps) >= 6 and all(900 <= d <= 1_250 for d in steps), steps
    assert "Mission upload timeout" in s.output()
    # then the other station may (after draining what its socket buffered meanwhile)
    while b.recv_msg() is not None:
        pass
    assert upload(b, [], MISSION) == ML.MAV_MISSION_ACCEPTED


def test_a_wrong_sequence_number_gets_invalid_sequence_and_the_upload_goes_on(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4", *home_args(MISSION_FILE))
    c = mav_client(s.port)
    items = items_of(MISSION_FILE, MISSION)
    c.mav.mission_count_send(1, 1, len(items), MISSION)
    recv(c, "MISSION_REQUEST", cond=lambda m: m.seq == 0)
    seq, frame, cmd, p1, p2, p3, p4, x, y, z, mt = items[1]
    c.mav.mission_item_int_send(1, 1, 1, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, mt)  # 1, not 0
    assert recv(c, "MISSION_ACK").type == ML.MAV_MISSION_INVALID_SEQUENCE
    assert recv(c, "MISSION_REQUEST", 5).seq == 0  # asked again
    # a ground station that now answers every request completes it
    assert upload(c, items, MISSION) == ML.MAV_MISSION_ACCEPTED
    assert_items_equal(download(c, MISSION), items, skip_seq0=True)


def test_a_lossy_link_still_transfers_the_whole_mission(sitl_factory, mav_client):
    rows = file_rows(LONG_MISSION_FILE)
    items = [as_int_item(r, i, MISSION) for i, r in enumerate(rows)]
    assert len(items) > 30
    s = sitl_factory(*FAST, "--speedup", "4", loss=20, fault_seed=3)
    c = mav_client(s.port, timeout_s=30.0)
    result = upload(c, items, MISSION, timeout=180.0)
    assert result in (ML.MAV_MISSION_ACCEPTED, None)  # None: the final ack was among the lost ones
    assert_items_equal(download(c, MISSION), items, skip_seq0=True)
    assert "Flight plan received" in s.output()
    s.stop()
    # datagrams were lost both ways (the SITL's fault summary at exit)
    lost = re.findall(r"(up|down): \d+ datagrams, (\d+) lost", s.output())
    assert {d for d, n in lost if int(n) > 0} == {"up", "down"}, lost


def test_mission_and_fence_survive_an_autopilot_restart(sitl_factory, mav_client, tmp_path):
    s = sitl_factory(*FAST, "--speedup", "8", restart_at=[40])
    c = mav_client(s.port)
    mission = items_of(MISSION_FILE, MISSION)
    fence = items_of(consistent_fence(tmp_path), FENCE)
    assert upload(c, mission, MISSION) == ML.MAV_MISSION_ACCEPTED
    assert upload(c, fence, FENCE) == ML.MAV_MISSION_ACCEPTED
    assert boot_ms(c) < 40_000, "the uploads ended after the restart: the test says nothing"
    # the restart: time_boot_ms starts again from 0
    recv(c, "ATTITUDE", 60, lambda m: m.time_boot_ms < 5_000)
    assert "autopilot restart" in s.output()
    assert_items_equal(download(c, MISSION), mission, skip_seq0=True)
    assert_fence_equal(download(c, FENCE), fence)


def test_legacy_mission_request_and_mission_item(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    items = items_of(MISSION_FILE, MISSION)
    assert upload(c, items, MISSION, legacy=True) == ML.MAV_MISSION_ACCEPTED
    got = download(c, MISSION)
    # MISSION_ITEM carries degrees as float32: within half its spacing there (the reason for _INT)
    for m, e in zip(got[1:], items[1:], strict=True):
        for v, ev in ((m.x, e[7]), (m.y, e[8])):
            assert abs(v - ev) <= abs(np.spacing(np.float32(ev / 1e7))) * 1e7 / 2 + 1, (m, e)
        assert (m.seq, m.command, m.frame) == (e[0], e[2], e[1])
    legacy = download(c, MISSION, legacy=True)
    rows = file_rows(MISSION_FILE)
    for m, r in zip(legacy[1:], rows[1:], strict=True):
        assert (m.command, m.frame) == (r.command, r.frame)
        # float32 degrees both ways: within one float32 spacing at the file's value
        for v, ev in ((m.x, r.x), (m.y, r.y)):
            assert abs(v - ev) <= abs(float(np.spacing(np.float32(ev)))), (m, r)
    out = s.output()
    assert "got MISSION_ITEM; GCS should send MISSION_ITEM_INT" in out
    assert "got MISSION_REQUEST; use MISSION_REQUEST_INT!" in out


def test_autopilot_version_mission_current_and_set_current(sitl_factory, mav_client):
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    assert command(c, ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ML.MAV_RESULT_ACCEPTED
    caps = recv(c, "AUTOPILOT_VERSION").capabilities
    for bit in (ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT, ML.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                ML.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
        assert caps & bit
    assert recv(c, "MISSION_CURRENT").mission_state == ML.MISSION_STATE_NO_MISSION
    items = items_of(MISSION_FILE, MISSION)
    assert upload(c, items, MISSION) == ML.MAV_MISSION_ACCEPTED
    c.mav.mission_set_current_send(1, 1, 3)
    cur = recv(c, "MISSION_CURRENT", cond=lambda m: m.seq == 3)
    assert cur.total == len(items) - 1 and cur.mission_state == ML.MISSION_STATE_NOT_STARTED


def test_mission_and_fence_options_preload_the_files_rows(sitl_factory, mav_client, tmp_path):
    fence_path = consistent_fence(tmp_path)
    s = sitl_factory(*FAST, "--speedup", "4", "--mission", str(MISSION_FILE), "--fence", str(fence_path))
    assert f"SITL mission: {len(file_rows(MISSION_FILE))} items from" in s.output()
    c = mav_client(s.port)
    items = items_of(MISSION_FILE, MISSION)
    assert_items_equal(download(c, MISSION), items, skip_seq0=True)
    assert_fence_equal(download(c, FENCE), items_of(fence_path, FENCE))


@pytest.mark.parametrize(
    "path, message",
    [
        (LEGACY_FENCE, "legacy 'lat lon' fence file"),
        (FENCE_SOURCE, "Incorrect item count; 'Fence validation failed'"),
        (MISSION_FILE, "a fence file holds only fence rows"),
    ],
)
def test_fence_option_refuses_what_arducopter_would_not_store(path, message):
    p = subprocess.run([sys.executable, "-m", "sitl", "--udp", "127.0.0.1:0", "--fence", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert message in p.stderr and str(path) in p.stderr and "Traceback" not in p.stderr
