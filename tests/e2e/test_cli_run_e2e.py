"""End-to-end: ``mavguide run`` configured from the command line against the real SITL (subprocesses,
MAVLink over UDP on 127.0.0.1): with no YAML at all, and with a YAML that holds only behaviour
settings while ``--connect`` and ``--mission`` replace or fill the rest."""

from __future__ import annotations

import shutil
import signal
import sys
from pathlib import Path

import pytest
from e2e_helpers import DATA, Proc, assert_commanded_only_when_armed_and_guided, read_truth

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SQUARE = DATA / "square.waypoints"


def mavguide_run(cwd: Path, monkeypatch: pytest.MonkeyPatch, port: int, *argv: str,
                 until: str, sigterm: bool) -> str:
    """``mavguide run ARGV`` started in the folder ``cwd`` against the SITL on ``port``, until it
    prints ``until`` (then SIGTERM with ``sigterm``, else it exits by itself); must exit 0 without a
    traceback. Returns its output."""
    monkeypatch.chdir(cwd)
    svc = Proc([sys.executable, "-m", "mavguide", "run", *argv], cwd / "service.out")
    try:
        svc.wait_for(until, 240)
        if sigterm:
            svc.signal(signal.SIGTERM)
        code = svc.wait(120)
    finally:
        svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "Traceback" not in out and f"connecting: udpout:127.0.0.1:{port}" in out
    return out


def test_run_with_options_and_no_config_file(sitl_factory, tmp_path: Path, monkeypatch) -> None:
    # the vehicle is set up for thrust as thrust, as the service asks when it may not set it itself
    sitl = sitl_factory("--quick-boot", "--param", "GUID_OPTIONS=8", log="truth.npz")
    shutil.copy(SQUARE, tmp_path / "m.waypoints")
    # the command line, the mission relative to the current directory
    out = mavguide_run(tmp_path, monkeypatch, sitl.port, "--connect", f"udpout:127.0.0.1:{sitl.port}",
                       "--mission", "m.waypoints", until=r"waypoint 1/4 reached", sigterm=True)
    assert "mission: 4 waypoints" in out
    # built-in defaults: the logs go to ./logs
    assert list((tmp_path / "logs").glob("flight-*/flight.csv")), out[-3000:]
    assert_commanded_only_when_armed_and_guided(read_truth(sitl))


def test_run_with_a_behaviour_only_config_file_and_options(sitl_factory, tmp_path: Path, monkeypatch) -> None:
    sitl = sitl_factory("--quick-boot", "--speedup", "4", log="truth.npz")
    cfg = tmp_path / "behaviour.yaml"
    # a connection that --connect replaces, no mission section (--mission fills it)
    cfg.write_text("link: {connection: 'udpout:127.0.0.1:9', time_scale: 4}\n"
                   "behaviour: {set_guid_options: true, end: hover, exit_when_hovering_s: 1}\n")
    out = mavguide_run(tmp_path, monkeypatch, sitl.port, "--config", str(cfg),
                       "--connect", f"udpout:127.0.0.1:{sitl.port}", "--mission", str(SQUARE),
                       until=r"mission complete", sigterm=False)
    assert [f"waypoint {i}/4 reached" in out for i in (1, 2, 3)] == [True] * 3
    assert "hovering at the last waypoint" in out
    assert_commanded_only_when_armed_and_guided(read_truth(sitl))
