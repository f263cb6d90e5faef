"""``mavguide mission download`` end to end: the real command as a subprocess against the scripted
vehicle of tests/mission_vehicle.py (UDP on 127.0.0.1), serving the rows of real Mission Planner files.
The written files are compared with the source files' rows as read here, not by the code under test."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from mission_vehicle import MissionVehicle, Row, read_rows  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mavguide.files.mission import load_mission  # noqa: E402

ml = mavutil.mavlink
DATA = Path(__file__).parent / "files" / "data"
MISSION_FILE = DATA / "kuyash71_Lemniscate_mission.waypoints"
FENCE_FILE = DATA / "nxxvaa_fence_test_mission.waypoints"


def fence_rows() -> list[Row]:
    """The fence file's rows as ArduPilot holds them: no home row, numbered from 0."""
    return [(float(i), *r[1:]) for i, r in enumerate(read_rows(FENCE_FILE)[1:])]


def plans(fence: bool | None = True) -> dict[int, list[Row] | None]:
    """fence True: the fence file; False: an empty fence; None: fences unsupported."""
    return {0: read_rows(MISSION_FILE), 1: fence_rows() if fence else ([] if fence is False else None)}


def mission_cli(port: int, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "mavguide", "mission", "download", f"udpout:127.0.0.1:{port}", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)


def assert_same_rows(path: Path, rows: list[Row]) -> None:
    """The written file, read with load_mission, holds the source rows (lat/lon to the wire's 1e-7 deg,
    params and altitude to float32)."""
    m = load_mission(path)
    got = ([m.home] if m.home is not None else []) + list(m.items)
    assert len(got) == len(rows)
    for it, r in zip(got, rows, strict=True):
        assert (it.seq, it.current, it.frame, it.command, it.autocontinue) == (
            int(r[0]), int(r[1]), int(r[2]), int(r[3]), int(r[11]))
        assert [it.param1, it.param2, it.param3, it.param4, it.z] == pytest.approx(
            [r[4], r[5], r[6], r[7], r[10]], rel=1e-6, abs=1e-6)
        assert it.x == pytest.approx(r[8], abs=0.51e-7) and it.y == pytest.approx(r[9], abs=0.51e-7)


def test_download_writes_the_mission_and_the_fence_as_the_vehicle_holds_them(tmp_path: Path) -> None:
    out, fence = tmp_path / "got.waypoints", tmp_path / "got-fence.waypoints"
    with MissionVehicle(plans()) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out), "--fence-out", str(fence))
    assert r.returncode == 0, r.stderr
    assert_same_rows(out, read_rows(MISSION_FILE))
    assert_same_rows(fence, fence_rows())
    assert "waiting for the heartbeat" in r.stderr and "mission: 39/39 items" in r.stderr
    assert "fence: 4/4 items" in r.stderr
    assert f"wrote {out}: home + 38 items" in r.stdout and f"wrote {fence}: 4 fence items" in r.stdout
    assert vehicle.acks == [(0, 0), (0, 1)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["got-fence.waypoints", "got.waypoints"]


def test_two_downloads_of_the_same_plan_are_the_same_bytes_over_a_lossy_link(tmp_path: Path) -> None:
    first, second = tmp_path / "a.waypoints", tmp_path / "b.waypoints"
    with MissionVehicle(plans()) as vehicle:
        assert mission_cli(vehicle.port, "-o", str(first)).returncode == 0
    with MissionVehicle(plans(), drop_request=lambda n: n % 3 == 2, drop_answer=lambda n: n % 5 == 1,
                        duplicate_items=True) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(second), "--timeout", "120")
    assert r.returncode == 0, r.stderr
    assert first.read_bytes() == second.read_bytes()
    assert "also holds a fence of 4 items: give --fence-out" in r.stderr


def test_a_vehicle_without_a_fence_is_said_and_no_fence_file_written(tmp_path: Path) -> None:
    out, fence = tmp_path / "m.waypoints", tmp_path / "f.waypoints"
    for kind, said in ((False, "the vehicle has no fence"), (None, "MAV_MISSION_UNSUPPORTED")):
        with MissionVehicle(plans(kind)) as vehicle:
            r = mission_cli(vehicle.port, "-o", str(out), "--fence-out", str(fence))
        assert r.returncode == 0, r.stderr
        assert said in r.stderr and out.exists() and not fence.exists()


def test_an_ardupilot_vehicle_with_no_home_yet_is_said_and_its_mission_still_written(tmp_path: Path) -> None:
    """No HOME_POSITION comes (a booting ArduCopter without a position fix): after the wait (bounded by
    --timeout) the download goes on, saying that item 0 will be at 0, 0; the rows are the vehicle's."""
    out = tmp_path / "m.waypoints"
    with MissionVehicle(plans(), home_from_item0=False) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out), "--timeout", "3")
    assert r.returncode == 0, r.stderr
    assert "vehicle 1 has sent no home (HOME_POSITION) yet: waiting for it, at most 3 s" in r.stderr
    assert "the vehicle has no home yet (no HOME_POSITION within 3 s)" in r.stderr
    assert_same_rows(out, read_rows(MISSION_FILE))


def test_no_heartbeat_exits_3_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    with MissionVehicle(plans(), heartbeat=False, answer=False) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out), "--timeout", "1.5")
    assert r.returncode == 3
    assert r.stderr.strip().splitlines()[-1] == (
        "mavguide mission download: no heartbeat from vehicle 1 within 1.5 s: is it on, and is the "
        "connection string right?")
    assert list(tmp_path.iterdir()) == []
    assert "Traceback" not in r.stderr


def test_a_vehicle_that_never_answers_the_requests_exits_4_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    out.write_text("the previous download\n")
    with MissionVehicle(plans(), answer=False) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out))
    assert r.returncode == 4
    assert "did not answer the mission list request (MISSION_REQUEST_LIST sent 11 times" in r.stderr
    assert out.read_text() == "the previous download\n" and [p.name for p in tmp_path.iterdir()] == [out.name]


def test_a_vehicle_that_stops_mid_download_exits_4_naming_the_item(tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    with MissionVehicle(plans(), silent_after=7) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out))
    assert r.returncode == 4
    assert "the vehicle stopped answering at mission item 7 of 39" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_the_total_timeout_names_the_item(tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    with MissionVehicle(plans(), item_delay_s=0.2) as vehicle:       # 39 items take about 8 s
        r = mission_cli(vehicle.port, "-o", str(out), "--timeout", "4")
    assert r.returncode == 4, r.stderr
    assert re.search(r"did not finish within 4 s \(at item (\d+) of 39\)", r.stderr), r.stderr
    assert not out.exists()


def test_a_refusal_exits_1_with_the_vehicles_reason(tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    with MissionVehicle(plans(), refuse=ml.MAV_MISSION_DENIED) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out))
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == (
        "mavguide mission download: the vehicle refused the mission download: MAV_MISSION_DENIED (14) "
        "(busy: is a ground station uploading a plan? try again when it is done)")
    assert not out.exists()


@pytest.mark.parametrize("where", ["missing-folder", "a-directory", "read-only"])
def test_an_unwritable_output_exits_2_before_connecting(tmp_path: Path, where: str) -> None:
    if where == "missing-folder":
        out = tmp_path / "nowhere" / "m.waypoints"
    elif where == "a-directory":
        out = tmp_path
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only folders")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        out = ro / "m.waypoints"
    r = mission_cli(9, "-o", str(out), "--timeout", "60")     # port 9: nothing there, never reached
    assert r.returncode == 2
    assert r.stderr.startswith("mavguide mission download: cannot write the mission to ")
    assert "waiting for the heartbeat" not in r.stderr


def test_ctrl_c_mid_download_exits_130_and_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    with MissionVehicle(plans(), silent_after=3) as vehicle:
        proc = subprocess.Popen([sys.executable, "-m", "mavguide", "mission", "download",
                                 f"udpout:127.0.0.1:{vehicle.port}", "-o", str(out), "--timeout", "120"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert vehicle.wait_for(lambda: any(r[2] == 3 for r in vehicle.requests), 60)
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 130 and err.strip().splitlines()[-1] == "interrupted"
    assert list(tmp_path.iterdir()) == []


def px4_rows() -> list[Row]:
    """The mission file's items as PX4 holds them: no home item, the first waypoint is item 0."""
    return [(float(i), *r[1:]) for i, r in enumerate(read_rows(MISSION_FILE)[1:])]


def test_a_px4_mission_gets_the_vehicles_home_position_as_its_home_row(tmp_path: Path) -> None:
    """HEARTBEAT.autopilot 12: the vehicle's HOME_POSITION is written as the home row (seq 0, frame 0,
    command 16), the vehicle's items after it as seq 1, 2, ...; said on stderr."""
    out = tmp_path / "px4.waypoints"
    home = (-353632610, 1491652300, 584090)     # degE7, degE7, mm
    with MissionVehicle({0: px4_rows(), 1: None}, autopilot=ml.MAV_AUTOPILOT_PX4, home=home) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out))
    assert r.returncode == 0, r.stderr
    home_row: Row = (0.0, 0.0, 0.0, 16.0, 0.0, 0.0, 0.0, 0.0, -35.363261, 149.16523, 584.09, 1.0)
    assert_same_rows(out, [home_row, *((float(i + 1), *r[1:]) for i, r in enumerate(px4_rows()))])
    assert out.read_text().splitlines()[1] == "0\t0\t0\t16\t0\t0\t0\t0\t-35.3632610\t149.1652300\t584.09\t1"
    assert "mission: 38/38 items" in r.stderr
    assert ("PX4: the mission has no home item; home row from HOME_POSITION (-35.3632610, 149.1652300, "
            "584.090 m AMSL)") in r.stderr
    assert f"wrote {out}: home + 38 items" in r.stdout


def test_a_px4_vehicle_without_a_home_position_exits_4_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "px4.waypoints"
    with MissionVehicle({0: px4_rows(), 1: None}, autopilot=ml.MAV_AUTOPILOT_PX4) as vehicle:
        r = mission_cli(vehicle.port, "-o", str(out), "--timeout", "2")
    assert r.returncode == 4, r.stderr
    assert r.stderr.strip().splitlines()[-1] == (
        "mavguide mission download: PX4: the mission has no home item and the vehicle sent no home "
        "(HOME_POSITION) within 2 s to put as its home row: wait for its position fix and try again")
    assert list(tmp_path.iterdir()) == [] and "Traceback" not in r.stderr
