"""Unit tests of the service's parts: configuration, sd_notify, logs, failsafe monitors, systemd unit."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from mavguide.config import ConfigError, load_model
from mavguide.guidance.types import Command, SolverStatus
from mavguide.service.config import ServiceConfig, load_service_config
from mavguide.service.failsafe import HeartbeatWatch, SolverWatch, StaleWatch
from mavguide.service.flightlog import FlightLog, Tlog, new_flight_dir, read_flight_csv
from mavguide.service.sdnotify import SdNotify

ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mavguide", *args], capture_output=True, text=True,
                          timeout=60, cwd=cwd)


# -- configuration ----------------------------------------------------------------------------
def test_bad_field_names_file_and_field(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("mission: {file: m.waypoints}\nfailsafe:\n  mode: SPIN\n  stale_position_s: -1\n")
    with pytest.raises(ConfigError) as e:
        load_service_config(f)
    msg = str(e.value)
    assert str(f) in msg and "failsafe.mode" in msg and "failsafe.stale_position_s" in msg


def test_unknown_key_and_missing_mission_are_reported(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("link: {conection: udpout:127.0.0.1:1}\n")
    with pytest.raises(ConfigError) as e:
        load_service_config(f)
    assert "link.conection" in str(e.value) and "mission" in str(e.value)


def test_missing_mission_file_is_named(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("mission: {file: nowhere.waypoints}\n")
    with pytest.raises(ConfigError) as e:
        load_service_config(f)
    assert "mission.file" in str(e.value) and "nowhere.waypoints" in str(e.value)


def test_paths_are_relative_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "m.waypoints").write_text("QGC WPL 110\n")
    f = tmp_path / "c.yaml"
    f.write_text("mission: {file: m.waypoints}\n")
    cfg = load_service_config(f)
    assert cfg.path(cfg.mission.file) == tmp_path / "m.waypoints"


@pytest.mark.parametrize("conn", ["udpin:0.0.0.0:14550", "udpin::14550", "tcpin:0.0.0.0:5760"])
def test_listening_on_every_interface_is_refused_unless_asked(conn: str) -> None:
    with pytest.raises(ConfigError) as e:
        load_model("c.yaml", ServiceConfig, data={"mission": {"file": "m"}, "link": {"connection": conn}})
    assert "c.yaml: link" in str(e.value) and "every interface" in str(e.value)
    asked = {"connection": conn, "allow_all_interfaces": True}
    ok = load_model("c.yaml", ServiceConfig, data={"mission": {"file": "m"}, "link": asked})
    assert ok.link.connection == conn
    assert load_model("c.yaml", ServiceConfig, data={"mission": {"file": "m"}, "link": {
        "connection": "udpin:127.0.0.1:14550"}}).link.connection == "udpin:127.0.0.1:14550"


def test_example_config_validates() -> None:
    cfg = load_model("example-config.yaml", ServiceConfig,
                     data=__import__("yaml").safe_load((ROOT / "missions/example-config.yaml").read_text()))
    assert cfg.link.component_id == 191 and cfg.failsafe.mode == "LAND"
    assert cfg.guided_mode == 20 and cfg.failsafe_mode == 9         # ArduCopter mode numbers


def test_example_config_documents_every_setting() -> None:
    """docs/service.md says missions/example-config.yaml documents every setting: each field of each
    section appears in it (set or commented out), and its guidance section flies the recommended
    profile (issue 10: the example and the demo use it; the paper stays GuidanceConfig's default)."""
    from pydantic import BaseModel

    text = (ROOT / "missions/example-config.yaml").read_text()
    missing = [f"{sec}.{name}" for sec, f in ServiceConfig.model_fields.items()
               if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)
               for name in f.annotation.model_fields if f"{name}" not in text]
    assert missing == []
    cfg = load_model("example-config.yaml", ServiceConfig, data=__import__("yaml").safe_load(text))
    assert cfg.guidance.profile == "recommended" and cfg.guidance.detours is True
    assert cfg.guidance.reference_mode == "hold_at_waypoint" and "reference_mode: paper" in text
    assert cfg.guidance.position_jump_m == 0.5 and "# position_jump_m: 0.5" in text


def test_guidance_settings_the_service_replaces_are_named_in_a_warning() -> None:
    """guidance.hover_throttle / r_min_ned / r_max_ned (and mass_kg under vehicle.mass_kg) are replaced
    by the service; a file that sets them is told so instead of being silently overridden."""
    from mavguide.service.plan import prepare_flight

    home = (-35.363261, 149.165230, 584.0)      # the bundled mission's home row
    cfg = ServiceConfig(mission={"file": str(ROOT / "missions/paper.waypoints")},
                        guidance={"hover_throttle": 0.3, "r_min_ned": (-50.0, -50.0, -50.0), "mass_kg": 2.0},
                        vehicle={"mass_kg": 1.5})
    setup = prepare_flight(cfg, origin=home, home=home, start_ned=np.zeros(3), hover_throttle=0.45)
    g = setup.guidance_config
    assert g.hover_throttle == 0.45 and g.mass_kg == 1.5 and g.r_min_ned[0] > -50.0
    said = [w for w in setup.warnings if "is not used" in w]
    assert sorted(w.split()[0] for w in said) == ["guidance.hover_throttle", "guidance.mass_kg",
                                                  "guidance.r_min_ned"]
    plain = ServiceConfig(mission={"file": str(ROOT / "missions/paper.waypoints")}, guidance={"rho": 2.0})
    setup = prepare_flight(plain, origin=home, home=home, start_ned=np.zeros(3), hover_throttle=0.45)
    assert not [w for w in setup.warnings if "is not used" in w]


def test_the_fence_files_warnings_reach_the_flight_setup(tmp_path: Path) -> None:
    """An inclusion circle becomes its bounding box (the corners outside it are not protected): the
    fence loader warns, and the service passes that warning on (it used to drop it)."""
    from mavguide.service.plan import prepare_flight

    home = (-35.363261, 149.165230, 584.0)
    fence = tmp_path / "fence.waypoints"
    fence.write_text("QGC WPL 110\n" + f"0\t0\t3\t5003\t60\t0\t0\t0\t{home[0]}\t{home[1]}\t0\t1\n")
    cfg = ServiceConfig(mission={"file": str(ROOT / "missions/paper.waypoints"), "fence": str(fence)})
    setup = prepare_flight(cfg, origin=home, home=home, start_ned=np.zeros(3), hover_throttle=0.4)
    said = [w for w in setup.warnings if "not protected" in w]
    assert len(said) == 1 and str(fence) in said[0] and "circle" in said[0], setup.warnings
    assert setup.guidance_config.r_max_ned[0] == pytest.approx(60.0, abs=0.01)   # the circle's box


def test_example_config_with_its_files_checks_ok() -> None:
    r = run_cli("run", "--config", str(ROOT / "missions/example-config.yaml"), "--check-config")
    assert r.returncode == 0, r.stderr
    assert "configuration OK" in r.stdout


def test_run_with_a_bad_config_exits_2_without_traceback(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("mission: {file: m.waypoints\n")   # broken YAML
    r = run_cli("run", "--config", str(f))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr + r.stdout
    assert str(f) in r.stderr and "line" in r.stderr


# -- sd_notify --------------------------------------------------------------------------------
def test_sdnotify_sends_ready_watchdog_stopping(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(str(path))
    srv.settimeout(2)
    try:
        n = SdNotify({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "4000000"})
        assert n.enabled and n.watchdog_interval_s == pytest.approx(2.0)  # ping at half the period
        assert n.ready("flying")
        assert srv.recv(100) == b"READY=1\nSTATUS=flying"
        n.watchdog()
        assert srv.recv(100) == b"WATCHDOG=1"
        n.stopping()
        assert srv.recv(100) == b"STOPPING=1"
        n.close()
    finally:
        srv.close()


def test_sdnotify_without_systemd_does_nothing() -> None:
    n = SdNotify({})
    assert not n.enabled and n.watchdog_interval_s is None and not n.ready()


# -- logs -------------------------------------------------------------------------------------
def _cmd(i: int) -> Command:
    return Command(accel_ned=np.array([0.1, 0.0, 0.0]), force_ned=np.array([0.1, 0, -9.81]),
                   q_frd2ned=np.array([1.0, 0, 0, 0]), thrust=0.4, waypoint_index=i, avoiding=i == 1,
                   finished=False, solver_status=SolverStatus.SOLVED, solve_time_s=0.001,
                   constraint_violation=0.0)


def test_flight_log_csv_and_npz_round_trip(tmp_path: Path) -> None:
    d = new_flight_dir(tmp_path)
    d2 = new_flight_dir(tmp_path)
    assert d != d2                                           # never reuses a folder
    log = FlightLog(d)
    for k in range(3):
        log.write(time_boot_s=0.1 * k, phase="flying", p_ned=[k, 2 * k, -1], v_ned=[1, 0, 0], cmd=_cmd(k),
                  sent=True, latency_s=0.0005)
    log.close()
    csv = read_flight_csv(d / "flight.csv")
    np.testing.assert_allclose(csv["p_e"], [0, 2, 4])
    np.testing.assert_allclose(csv["avoiding"], [0, 1, 0])
    npz = np.load(d / "flight.npz")
    np.testing.assert_allclose(npz["waypoint_index"], [0, 1, 2])
    assert list(npz["solver_status"]) == ["solved"] * 3


def test_flight_log_keeps_no_rows_in_memory(tmp_path: Path) -> None:
    """A daemon flies for hours: memory must not grow with the rows (one row is ~1 kB as Python
    objects, so 3000 kept rows would hold ~3 MB); the NPZ written at close still has every row."""
    import tracemalloc

    log = FlightLog(new_flight_dir(tmp_path))
    tracemalloc.start()
    try:
        for k in range(200):   # warm-up: the csv writer's and the file's buffers
            log.write(time_boot_s=0.1 * k, phase="flying", p_ned=[k, 0, -1], v_ned=[1, 0, 0], cmd=_cmd(0),
                      sent=True, latency_s=0.0005)
        before = tracemalloc.get_traced_memory()[0]
        for k in range(200, 3200):
            log.write(time_boot_s=0.1 * k, phase="flying", p_ned=[k, 0, -1], v_ned=[1, 0, 0],
                      cmd=None if k % 7 == 0 else _cmd(k % 4), sent=True, latency_s=0.0005)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    log.close()
    assert grown < 200_000, f"{grown / 1e3:.0f} kB kept for 3000 rows"
    npz = np.load(log.npz_path)
    assert len(npz["p_n"]) == 3200 and npz["p_n"][-1] == 3199.0
    assert npz["solver_status"][203] == "" and npz["solver_status"][204] == "solved"
    assert np.isnan(npz["thrust"][203]) and npz["waypoint_index"][203] == -1


def test_flight_csv_cut_mid_row_reads_back_without_the_partial_row(tmp_path: Path) -> None:
    """SIGKILL leaves the CSV cut wherever the last buffer ended: reading it back drops that row."""
    d = new_flight_dir(tmp_path)
    log = FlightLog(d)
    for k in range(3):
        log.write(time_boot_s=0.1 * k, phase="flying", p_ned=[k, 0, -1], v_ned=[1, 0, 0], cmd=_cmd(k),
                  sent=True, latency_s=0.0005)
    log.flush()
    text = (d / "flight.csv").read_text()
    (d / "flight.csv").write_text(text[: text.rindex("flying") + 3])     # cut inside the third row
    got = read_flight_csv(d / "flight.csv")
    np.testing.assert_allclose(got["p_n"], [0, 1])
    assert list(got["phase"]) == ["flying", "flying"]


def test_a_full_disk_stops_the_logs_not_the_flight(tmp_path: Path) -> None:
    """Writing the logs to a full disk (/dev/full: every write fails with ENOSPC) never raises into the
    control loop: each log says so once and stops; close() leaves no NPZ and no temporary file."""
    if not Path("/dev/full").exists():
        pytest.skip("needs /dev/full")
    d = new_flight_dir(tmp_path)
    (d / "flight.csv").symlink_to("/dev/full")
    said: list[str] = []
    log = FlightLog(d, warn=said.append)
    tlog = Tlog(Path("/dev/full"), warn=said.append)
    for k in range(1000):                      # far more than a write buffer
        log.write(time_boot_s=0.1 * k, phase="flying", p_ned=[k, 0, -1], v_ned=[1, 0, 0], cmd=_cmd(0),
                  sent=True, latency_s=0.0005)
        tlog.write(b"\xfd" + bytes(40))
    log.flush()
    log.close()
    tlog.close()
    assert len(said) == 2 and all("No space left on device" in x and "flying on" in x for x in said), said
    assert log.failed and tlog.failed
    assert sorted(p.name for p in d.iterdir()) == ["flight.csv"]


def test_tlog_is_readable_by_pymavlink(tmp_path: Path) -> None:
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "x.tlog"
    t = Tlog(path)
    msgs = [mav.heartbeat_encode(2, 3, 0, 20, 4),
            mav.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0, 0, 0)]
    for m in msgs:
        t.write(bytes(m.pack(mav)))
    t.close()
    r = mavutil.mavlink_connection(str(path))
    got = [r.recv_match(blocking=False) for _ in range(2)]
    r.close()
    assert [g.get_type() for g in got] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert got[1].z == pytest.approx(-3.0) and got[0].custom_mode == 20


# -- failsafe monitors ------------------------------------------------------------------------
def test_stale_watch_on_the_vehicle_clock_is_exact_at_any_speed() -> None:
    w = StaleWatch(bound_s=0.5, time_scale=5.0)
    assert not w.stale(100.0)                                 # nothing seen yet: not stale
    w.feed(100.0, time_boot_ms=10_000)
    w.tick(10_450)                                            # ATTITUDE 0.45 vehicle s later
    assert not w.stale(100.01)
    w.tick(10_550)                                            # 0.55 vehicle s without a position
    assert w.stale(100.02) and w.age_s(100.02) == pytest.approx(0.55)


def test_stale_watch_on_a_silent_link_uses_the_wall_clock() -> None:
    w = StaleWatch(bound_s=0.5)                               # real time: the bound itself
    w.feed(100.0, time_boot_ms=1000)
    assert not w.stale(100.49) and w.stale(100.51)
    fast = StaleWatch(bound_s=0.5, time_scale=5.0)
    fast.feed(100.0, time_boot_ms=1000)                       # sped up: still 0.5 s of wall time
    assert not fast.stale(100.49) and fast.stale(100.51)
    slow = StaleWatch(bound_s=0.5, time_scale=0.5)
    slow.feed(100.0, time_boot_ms=1000)                       # slow motion: 1 s of wall time
    assert not slow.stale(100.99) and slow.stale(101.01)


def test_stale_watch_forgets_the_clock_when_the_vehicle_reboots() -> None:
    w = StaleWatch(bound_s=0.5)
    w.feed(100.0, time_boot_ms=60_000)
    w.new_boot()                                              # the tracker saw a restart
    w.feed(100.1, time_boot_ms=200)
    assert w.vehicle_age_s() == 0.0 and not w.stale(100.2)


def test_after_a_restart_the_stale_watch_runs_on_the_new_boots_clock() -> None:
    """The tracker alone decides restarts; the stale watch then forgets the old boot's clock, also
    when the restart shows on a position sample (before, it kept the old clock and the new boot's
    samples looked a minute old)."""
    from mavguide.service.controller import Service

    enc = mavutil.mavlink.MAVLink(None)
    svc = Service(ServiceConfig(mission={"file": "m.waypoints"}), out=lambda line: None)

    def lpn(tb: int) -> None:
        svc._on_message(_decoded(enc.local_position_ned_encode(tb, 1.0, 0, 0, 0, 0, 0), src=1), 0.0)

    lpn(60_000)
    lpn(60_100)
    lpn(200)                                                  # a new boot, seen on a position sample
    assert svc.tracker.reboots == 1
    assert svc.stale.vehicle_age_s() == 0.0
    lpn(300)
    svc._on_message(_decoded(enc.attitude_encode(350, 0, 0, 0, 0, 0, 0), src=1), 0.0)
    assert svc.stale.vehicle_age_s() == pytest.approx(0.05)


def test_solver_watch_counts_consecutive_failures_only() -> None:
    w = SolverWatch(max_failures=3)
    seq = [SolverStatus.BRAKING, SolverStatus.BRAKING, SolverStatus.SOLVED, SolverStatus.BRAKING,
           SolverStatus.BRAKING]
    assert not any(w.record(s) for s in seq)
    assert w.record(SolverStatus.BRAKING) and w.total == 5


def test_heartbeat_watch() -> None:
    w = HeartbeatWatch(timeout_s=3.0)
    assert not w.lost(-1.0, 50.0)                             # never seen: not "lost"
    assert not w.lost(10.0, 12.9) and w.lost(10.0, 13.1)


# -- systemd ----------------------------------------------------------------------------------
def _unit_copy(tmp_path: Path) -> Path:
    """The unit with ExecStart pointed at an executable that exists here (verify checks it)."""
    text = (ROOT / "systemd/mavguide.service").read_text()
    exe = shutil.which("mavguide") or sys.executable
    out = tmp_path / "mavguide.service"
    out.write_text(text.replace("/opt/mavguide/venv/bin/mavguide", exe))
    return out


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_unit_verifies(tmp_path: Path) -> None:
    r = subprocess.run(["systemd-analyze", "verify", str(_unit_copy(tmp_path))], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "mavguide.service" not in r.stderr                 # no warnings about our unit


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_unit_exposure_score_is_at_most_2_5(tmp_path: Path) -> None:
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(_unit_copy(tmp_path))],
                       capture_output=True, text=True, timeout=60)
    if "--offline" in r.stderr and r.returncode != 0:
        pytest.skip("systemd-analyze security --offline not supported here")
    line = [ln for ln in r.stdout.splitlines() if "Overall exposure level" in ln]
    assert line, r.stdout + r.stderr
    score = float(line[0].split(":")[1].split()[0])
    assert score <= 2.5


def test_unit_has_the_required_settings() -> None:
    text = (ROOT / "systemd/mavguide.service").read_text()
    for key in ("Type=notify", "Restart=on-failure", "WatchdogSec=", "/etc/mavguide/config.yaml", "User=",
                "NoNewPrivileges=yes", "ProtectSystem=strict", "PrivateTmp=yes", "LogsDirectory=mavguide"):
        assert key in text, key




# -- link filtering and vehicle tracking ------------------------------------------------------
def _decoded(msg: Any, src: int, comp: int = 1) -> Any:
    """A message as it arrives on the wire from system ``src``, component ``comp``."""
    enc = mavutil.mavlink.MAVLink(None, srcSystem=src, srcComponent=comp)
    raw = msg.pack(enc)
    return mavutil.mavlink.MAVLink(None).decode(bytearray(raw))


def test_link_passes_only_the_configured_vehicle_and_drops_nan() -> None:
    from mavguide.service.config import LinkConfig
    from mavguide.service.link import Link

    got: list[Any] = []
    link = Link(LinkConfig(target_system=7), lambda m, t: got.append(m))
    enc = mavutil.mavlink.MAVLink(None)
    link._dispatch(_decoded(enc.local_position_ned_encode(1, 1.0, 2.0, -3.0, 0, 0, 0), src=7), 0.0)
    link._dispatch(_decoded(enc.local_position_ned_encode(2, 9.0, 9.0, -9.0, 0, 0, 0), src=8), 0.0)
    link._dispatch(_decoded(enc.local_position_ned_encode(3, float("nan"), 0, 0, 0, 0, 0), src=7), 0.0)
    assert [m.time_boot_ms for m in got] == [1]
    assert link.ignored == 1 and link.dropped == 1


def test_tracker_counts_reboots_and_ignores_old_samples() -> None:
    from mavguide.service.vehicle import VehicleTracker

    enc = mavutil.mavlink.MAVLink(None)
    tr = VehicleTracker()

    def lpn(tb: int) -> bool:
        return tr.update(_decoded(enc.local_position_ned_encode(tb, 1.0, 0, 0, 0, 0, 0), src=1), 0.0)

    assert lpn(5000) and not lpn(5000)          # a duplicate is not a new sample
    assert not lpn(4900)                        # reordered: older than the last one
    assert lpn(5100) and tr.reboots == 0
    assert lpn(200) and tr.reboots == 1         # time_boot_ms went back by more than 1 s: a new boot


def test_tracker_counts_a_small_step_back_after_a_silence_as_a_reboot() -> None:
    """An autopilot restarted soon after its own boot: its new clock is less than a second behind the
    old one, but it comes after a silence, which reordering never makes; a stalled clock that resumes
    forward after a silence is no reboot."""
    from mavguide.service.vehicle import VehicleTracker

    enc = mavutil.mavlink.MAVLink(None)
    tr = VehicleTracker()

    def lpn(tb: int, wall_s: float) -> bool:
        return tr.update(_decoded(enc.local_position_ned_encode(tb, 1.0, 0, 0, 0, 0, 0), src=1), wall_s)

    assert lpn(3000, 10.0) and lpn(3100, 10.1)
    assert not lpn(2900, 10.3) and tr.reboots == 0      # 200 ms back without a silence: reordered
    assert lpn(3200, 14.0) and tr.reboots == 0          # 3.9 s of silence, clock resumes forward
    assert lpn(2500, 16.0) and tr.reboots == 1          # 2 s of silence, 700 ms back: a new boot


def test_tracker_reads_mode_and_armed_from_the_autopilot_heartbeat_only() -> None:
    from mavguide.service.vehicle import VehicleTracker

    enc = mavutil.mavlink.MAVLink(None)
    tr = VehicleTracker()
    tr.update(_decoded(enc.heartbeat_encode(2, 3, 128 | 1, 20, 4), src=1), 1.0)    # quad, armed, GUIDED_NOGPS
    assert tr.state.armed and tr.state.custom_mode == 20 and tr.state.guided
    tr.update(_decoded(enc.heartbeat_encode(6, 8, 0, 0, 4), src=1), 2.0)           # a GCS on the same system
    assert tr.state.armed and tr.state.custom_mode == 20


def test_tracker_and_link_loss_watch_use_only_the_autopilot_component() -> None:
    """Other components of the vehicle's system (a camera, a companion program such as MAVROS,
    which sends SYSTEM_TIME on its own clock) are not the vehicle: their position is not ours, their
    clock is no reboot, and their messages do not keep a lost autopilot link alive."""
    from mavguide.service.controller import Service
    from mavguide.service.vehicle import VehicleTracker

    enc = mavutil.mavlink.MAVLink(None)
    tr = VehicleTracker()
    assert tr.update(_decoded(enc.local_position_ned_encode(50_000, 1.0, 2.0, -3.0, 0, 0, 0), src=1), 0.0)
    assert not tr.update(_decoded(enc.local_position_ned_encode(50_100, 9.0, 9.0, -9.0, 0, 0, 0), src=1,
                                  comp=197), 0.0)
    tr.update(_decoded(enc.system_time_encode(0, 1_000), src=1, comp=240), 0.0)     # companion's clock
    tr.update(_decoded(enc.attitude_encode(2_000, 0.5, 0, 0, 0, 0, 0), src=1, comp=154), 0.0)
    assert tr.reboots == 0 and tr.state.p_ned is not None and tr.state.p_ned[0] == 1.0
    assert tr.state.attitude_rpy is None

    svc = Service(ServiceConfig(mission={"file": "m.waypoints"}), out=lambda line: None)
    svc._on_message(_decoded(enc.system_time_encode(0, 1_000), src=1, comp=240), 0.0)
    assert svc._last_rx_wall < 0                 # heard nothing from the autopilot yet
    svc._on_message(_decoded(enc.system_time_encode(0, 1_000), src=1, comp=1), 0.0)
    assert svc._last_rx_wall > 0


def test_mavguide_never_imports_the_sitl() -> None:
    code = ("import sys, mavguide.cli, mavguide.service.run, mavguide.service.demo, "
            "mavguide.service.latency, mavguide.service.controller\n"
            "bad = [m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')]\n"
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_journal_prefixes_only_under_journald(monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    from mavguide.service.controller import journal_printer

    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    journal_printer()("flying")
    monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
    out = journal_printer()
    out("waypoint 1/4 reached")
    out("FAILSAFE: position stale")
    out("WARNING: link lost")
    assert capsys.readouterr().out.splitlines() == [
        "flying", "<6>waypoint 1/4 reached", "<3>FAILSAFE: position stale", "<4>WARNING: link lost"]


def test_a_link_that_cannot_be_opened_is_retried_then_reported(tmp_path: Path) -> None:
    import asyncio

    from mavguide.service.controller import EXIT_REFUSED, Service

    cfg = load_model("c.yaml", ServiceConfig, data={
        "mission": {"file": "m"}, "link": {"connection": str(tmp_path / "no-such-tty")},
        "log": {"directory": None}})
    lines: list[str] = []
    code = asyncio.run(Service(cfg, out=lines.append, startup_timeout_s=2.5).run())
    assert code == EXIT_REFUSED
    text = "\n".join(lines)
    assert text.count("retrying every 2 s") == 1 and "no-such-tty" in text


def test_sd_notify_never_blocks_when_the_reader_does_not_keep_up(tmp_path: Path) -> None:
    """A blocked $NOTIFY_SOCKET queue (nobody reading) must not stall the event loop: notifications
    are dropped instead (a blocking send hung the service at exit once the queue was full)."""
    import socket as _socket
    import threading

    from mavguide.service.sdnotify import SdNotify

    path = tmp_path / "n.sock"
    reader = _socket.socket(_socket.AF_UNIX, _socket.SOCK_DGRAM)
    reader.bind(str(path))
    try:
        n = SdNotify({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000000"})
        done = threading.Event()

        def spam() -> None:
            for _ in range(2000):          # far beyond any datagram queue
                n.watchdog()
            done.set()

        t = threading.Thread(target=spam, daemon=True)
        t.start()
        t.join(20)
        assert done.is_set()                # a blocking socket would hang here
        assert reader.recv(64) == b"WATCHDOG=1"
        n.close()
    finally:
        reader.close()


def test_the_link_reads_every_message_of_a_burst_without_a_next_datagram() -> None:
    """One datagram with more messages than one readable event handles (200): the rest are not left
    waiting in the parser until something else arrives."""
    import asyncio

    from mavguide.service.config import LinkConfig
    from mavguide.service.link import Link

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    enc = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    burst = b"".join(bytes(enc.heartbeat_encode(2, 3, 0, 0, 4).pack(enc)) for _ in range(300))
    burst += bytes(enc.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0, 0, 0).pack(enc))

    async def main() -> list[str]:
        got: list[str] = []
        link = Link(LinkConfig(connection=f"udpin:127.0.0.1:{port}"), lambda m, t: got.append(m.get_type()),
                    out=lambda line: None, angle_boost="off")
        link.open()
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                tx.sendto(burst, ("127.0.0.1", port))
                t0 = time.monotonic()
                while len(got) < 301 and time.monotonic() - t0 < 10.0:
                    await asyncio.sleep(0.01)
        finally:
            link.close()
        return got

    got = asyncio.run(main())
    assert len(got) == 301 and got[-1] == "LOCAL_POSITION_NED", len(got)


def test_the_service_closes_its_sd_notify_socket_on_exit(tmp_path: Path) -> None:
    import asyncio

    from mavguide.service.controller import EXIT_REFUSED, Service

    path = tmp_path / "notify.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(str(path))
    try:
        n = SdNotify({"NOTIFY_SOCKET": str(path)})
        cfg = load_model("c.yaml", ServiceConfig, data={
            "mission": {"file": "m"}, "link": {"connection": str(tmp_path / "no-such-tty")},
            "log": {"directory": None}})
        code = asyncio.run(Service(cfg, out=lambda line: None, notifier=n, startup_timeout_s=0.5).run())
        assert code == EXIT_REFUSED
        assert srv.recv(100).startswith(b"READY=1")       # it was used ...
        assert n._sock is None                             # ... and closed
    finally:
        srv.close()


def test_a_full_log_queue_drops_the_oldest_records_counts_them_and_never_blocks() -> None:
    """The writer stuck on the disk: put() returns at once whatever the queue holds; beyond its
    capacity the oldest waiting records go, counted by kind; the newest are written once it answers."""
    import threading

    from mavguide.service.flightlog import LogWriter

    inside, release = threading.Event(), threading.Event()
    done: list[int] = []

    def stuck(k: int) -> None:
        inside.set()
        release.wait(30)
        done.append(k)

    w = LogWriter(capacity=10)
    w.put("row", stuck, 0)
    assert inside.wait(10)                       # the writer is in the disk's hands with record 0
    for k in range(1, 25):
        w.put("row" if k % 2 else "tlog", done.append, k)
    assert w.queued == 10 and w.dropped == {"row": 7, "tlog": 7}   # records 1..14 went
    said = w.summary()
    assert said is not None and "14 log records dropped" in said
    release.set()
    assert w.close()
    assert done == [0, *range(15, 25)]


# -- issue 11: vehicle.set_origin in the YAML ------------------------------------------------------
@pytest.mark.parametrize("value, word", [
    ('"47.39, 8.54"', "three numbers"),
    ('"47.39, 8.54, high"', "three numbers"),
    ('"95, 8.54, 400"', "latitude in [-90, 90]"),
    ("[47.39, .nan, 400]", "not a finite number"),
])
def test_a_bad_set_origin_names_the_file_and_the_field(tmp_path: Any, value: str, word: str) -> None:
    f = tmp_path / "svc.yaml"
    f.write_text(f"mission: {{file: m.waypoints}}\nvehicle:\n  set_origin: {value}\n")
    with pytest.raises(ConfigError) as e:
        load_service_config(f)
    msg = str(e.value)
    assert str(f) in msg and "vehicle.set_origin" in msg and word in msg, msg


def test_set_origin_parses_and_set_home_needs_it(tmp_path: Any) -> None:
    (tmp_path / "m.waypoints").write_text("QGC WPL 110\n")
    f = tmp_path / "svc.yaml"
    f.write_text("mission: {file: m.waypoints}\nvehicle: {set_origin: '-35.3632610, 149.1652350, 584', "
                 "set_home: true}\n")
    v = load_service_config(f).vehicle
    assert v.set_origin == (-35.363261, 149.165235, 584.0) and v.set_home
    f.write_text("mission: {file: m.waypoints}\nvehicle: {set_home: true}\n")
    with pytest.raises(ConfigError, match="set_home needs set_origin"):
        load_service_config(f)


def test_a_serial_link_without_pyserial_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    """pyserial is the `serial` extra: without it, opening a serial device is a LinkError that says
    which extra to install (pymavlink imports it only for serial devices)."""
    import asyncio
    import builtins

    from mavguide.service.config import LinkConfig
    from mavguide.service.link import Link, LinkError

    real = builtins.__import__

    def no_serial(name: str, *a: Any, **k: Any) -> Any:
        if name == "serial" or name.startswith("serial."):
            raise ModuleNotFoundError("No module named 'serial'", name="serial")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_serial)

    async def go() -> None:
        link = Link(LinkConfig(connection="/dev/ttyS99", baud=57600), lambda m, t: None)
        with pytest.raises(LinkError, match=r"pip install 'mavguide\[serial\]'"):
            link.open()

    asyncio.run(go())
