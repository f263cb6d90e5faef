"""The service's reconnect of a TCP or serial link (``Link.reopen()``), end to end: the real
``mavguide run`` as a subprocess against the real SITL on 127.0.0.1, the link taken away mid-flight.

docs/failsafes.md, "link silent": the position goes stale first (the failsafe mode is commanded, into
a dead link), then nothing at all from the vehicle for ``link.heartbeat_timeout_s`` is "link lost"
and the link is reopened (every 2 s until it opens); once the vehicle is heard again the streams are
asked for again and the failsafe mode re-sent until applied; no resume. The vehicle lands and
disarms, and the run ends with exit 1 (a failsafe). Asserted on the SITL's ground truth.

* TCP: the SITL serves ``--tcp`` as ArduPilot's SITL serves ``--serial0 tcp:0``; ``--tcp-drop-at
  T,REFUSE_S`` closes the connection from the vehicle's side at simulated T and refuses connections
  for REFUSE_S (a cable pulled, then plugged back in).
* Serial: a pseudo-terminal pair stands in for the serial port. The service opens a stable device
  name (a symlink to the pty's slave, as udev's /dev/serial/by-id/... names are); on the other side
  a relay in the test (:class:`PtyRadio`, a telemetry radio) passes the bytes to the SITL's UDP port.
  Pulling the cable closes the pty and removes the name; plugging it back opens a new pty under it.
"""

from __future__ import annotations

import os
import re
import select
import signal
import socket
import threading
import tty
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    DATA,
    MODES,
    Gcs,
    assert_commanded_only_when_armed_and_guided,
    read_truth,
    start_service,
    wait_output,
    write_config,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SQUARE = DATA / "square.waypoints"
GUIDED_NOGPS = MODES["GUIDED_NOGPS"]


def _tcp_port(sitl: Any) -> int:
    m = re.search(r"SITL ready: udp [0-9.]+:\d+, tcp 127\.0\.0\.1:(\d+)", sitl.output())
    assert m, sitl.output()
    return int(m.group(1))


def _config(tmp_path: Path, connection: str, extra: str = "", baud: int | None = None) -> Path:
    cfg = write_config(tmp_path, 0, SQUARE, extra="behaviour: {set_guid_options: true}\n" + extra)
    link = f"'{connection}'" + (f", baud: {baud}" if baud is not None else "")
    text = cfg.read_text().replace("'udpout:127.0.0.1:0'", link)
    cfg.write_text(text)
    return cfg


def _flying_at(z: dict[str, Any], t_s: float) -> bool:
    """Armed, in the guided mode and commanded within the last second before ``t_s`` (truth)."""
    i = int(np.searchsorted(z["t_s"], t_s)) - 1
    cmd = np.asarray(z["cmd_t_s"])
    recent = ((cmd > t_s - 1.0) & (cmd <= t_s)).any()
    return bool(z["armed"][i] > 0.5 and z["mode"][i] == GUIDED_NOGPS and recent)


def _check_landed_after_failsafe(z: dict[str, Any], t_cut_s: float, t_back_s: float,
                                 slack_s: float = 0.05) -> None:
    """Truth: flying when the link went, no target after it (the service never resumed; ``slack_s``:
    how late after ``t_cut_s`` the cut may really have come), LAND after the link came back (the
    failsafe mode could only reach the vehicle then), disarmed on the ground."""
    assert _flying_at(z, t_cut_s), "the service was not flying when the link went"
    assert_commanded_only_when_armed_and_guided(z)
    cmd = np.asarray(z["cmd_t_s"])
    assert cmd.max() <= t_cut_s + slack_s, f"targets arrived {cmd.max() - t_cut_s:.2f} s after the cut"
    land = np.flatnonzero(z["mode"] == MODES["LAND"])
    assert land.size, "the vehicle never was in LAND"
    t_land = z["t_s"][land[0]]
    assert t_land >= t_back_s - 0.05, "LAND before the link was back"
    assert (z["mode"][land[0]:] == MODES["LAND"]).all(), "the vehicle left LAND"
    assert z["armed"][-1] < 0.5 and z["p_ned"][-1, 2] > -0.05      # disarmed, on the ground (D = 0)


def test_tcp_link_dropped_mid_flight_is_reopened_and_lands(tmp_path: Path, sitl_factory: Any) -> None:
    # the square's end is a hover at w4, so the service still commands at 25 s however slow its start
    drop_t, refuse_s = 25.0, 5.0
    sitl = sitl_factory("--quick-boot", log="truth.npz", tcp="127.0.0.1:0",
                        tcp_drop_at=[(drop_t, refuse_s)])
    svc = start_service(tmp_path, _config(tmp_path, f"tcp:127.0.0.1:{_tcp_port(sitl)}"))
    gcs = Gcs(sitl.port)                       # a ground station on the UDP port watches the mode
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        wait_output(sitl, r"dropped by the vehicle \(fault injection\)", 30)
        svc.wait_for("FAILSAFE: position stale", 10)
        svc.wait_for("link lost", 10)
        svc.wait_for("reconnecting", 10)
        wait_output(sitl, r"listening on 127\.0\.0\.1:\d+ again", 30)
        svc.wait_for("link back", 15)
        assert gcs.wait_mode(MODES["LAND"], 10)
        wait_output(sitl, "Land complete", 60)
        assert svc.wait(30) == 1                           # a failsafe: the mission failed
    finally:
        gcs.close()
        svc.stop()
    out = svc.text()
    z = read_truth(sitl)
    t_back = drop_t + refuse_s
    _check_landed_after_failsafe(z, drop_t, t_back)
    assert "resuming" not in out
    # the stale bound held while the link was dead: the failsafe came 0.5-1.0 s after the last sample
    m = re.search(r"FAILSAFE: position stale for ([0-9.]+) s", out)
    assert m and float(m.group(1)) < 1.0, out[-3000:]
    assert sitl.output().count("TCP: new connection") >= 2


class PtyRadio:
    """A telemetry radio between a serial port and the SITL: a pseudo-terminal pair whose slave is
    the service's "serial device" (under the stable name ``device``, a symlink), relayed byte for
    byte to the SITL's UDP port. :meth:`unplug` closes the pty and removes the name (the USB cable
    pulled: reads on the service's side fail, opening fails); :meth:`plug` opens a new one under the
    same name. Downlink messages are parsed to know the vehicle's time at each moment."""

    def __init__(self, device: Path, sitl_port: int) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.device = device
        self.dest = ("127.0.0.1", sitl_port)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.setblocking(False)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.vehicle_ms = 0              # time_boot_ms of the last vehicle message seen going down
        self.master: int | None = None
        self._slave: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.plug()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)                # no echo or line editing before the service sets the port up
        os.set_blocking(master, False)
        with self._lock:
            self.master, self._slave = master, slave
        tmp = self.device.with_name(self.device.name + ".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.device)

    def unplug(self) -> None:
        self.device.unlink(missing_ok=True)
        with self._lock:
            for fd in (self.master, self._slave):
                if fd is not None:
                    os.close(fd)
            self.master = self._slave = None

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self.master
            fds = [self.udp] + ([master] if master is not None else [])
            ready, _, _ = select.select(fds, [], [], 0.05)
            with self._lock:
                if self.master != master:          # unplugged or replaced meanwhile
                    continue
                if master is not None and master in ready:
                    try:
                        data = os.read(master, 4096)
                    except OSError:                 # EIO: the slave side is not open yet
                        data = b""
                    if data:
                        self.udp.sendto(data, self.dest)
                if self.udp in ready:
                    try:
                        data = self.udp.recv(65535)
                    except OSError:
                        data = b""
                    for m in self.parser.parse_buffer(data) or []:
                        if m.get_srcSystem() == 1 and hasattr(m, "time_boot_ms"):
                            self.vehicle_ms = max(self.vehicle_ms, int(m.time_boot_ms))
                    if master is not None and data:
                        try:
                            os.write(master, data)
                        except OSError:             # full (nobody reads) or gone: a radio drops it
                            pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.unplug()
        self.udp.close()


def test_serial_device_unplugged_mid_flight_is_reopened_and_lands(tmp_path: Path, sitl_factory: Any) -> None:
    sitl = sitl_factory("--quick-boot", log="truth.npz")
    device = tmp_path / "ttyRADIO"              # as /dev/serial/by-id/... names a USB radio
    radio = PtyRadio(device, sitl.port)
    svc = start_service(tmp_path, _config(tmp_path, str(device), "", baud=57600))
    gcs = Gcs(sitl.port)
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        radio.unplug()
        t_cut = radio.vehicle_ms / 1000.0     # the last sample seen: the cut came before the next one
        svc.wait_for(r"WARNING: link .*ttyRADIO: read failed", 10)
        svc.wait_for("FAILSAFE: position stale", 10)
        svc.wait_for("link lost", 10)
        svc.wait_for(r"cannot open link .*ttyRADIO", 10)      # reopen tried: the device is not there
        radio.plug()
        t_back = radio.vehicle_ms / 1000.0
        svc.wait_for("link back", 15)
        assert gcs.wait_mode(MODES["LAND"], 10)
        wait_output(sitl, "Land complete", 60)
        assert svc.wait(30) == 1
    finally:
        gcs.close()
        svc.stop()
        radio.close()
    out = svc.text()
    z = read_truth(sitl)
    _check_landed_after_failsafe(z, t_cut, t_back, slack_s=0.1 + 0.05)   # 10 Hz samples
    assert "resuming" not in out
    m = re.search(r"FAILSAFE: position stale for ([0-9.]+) s", out)
    assert m and float(m.group(1)) < 1.0, out[-3000:]


def test_sigterm_after_the_tcp_connection_went_away_reopens_it_to_command_land(
        tmp_path: Path, sitl_factory: Any) -> None:
    """SIGTERM between the EOF and "link lost": the connection is open but dead; the hand-over to the
    failsafe mode must reopen it (docs/failsafes.md, SIGTERM row), not send LAND into it."""
    drop_t = 25.0                              # no refusal: the vehicle accepts the next client at once
    sitl = sitl_factory("--quick-boot", log="truth.npz", tcp="127.0.0.1:0", tcp_drop_at=[drop_t])
    svc = start_service(tmp_path, _config(tmp_path, f"tcp:127.0.0.1:{_tcp_port(sitl)}"))
    gcs = Gcs(sitl.port)
    try:
        svc.wait_for("waypoint 1/4 reached", 60)
        svc.wait_for("EOF on the TCP connection", 60)
        svc.signal(signal.SIGTERM)
        assert svc.wait(20) == 0
        assert gcs.wait_mode(MODES["LAND"], 10)
    finally:
        gcs.close()
        svc.stop()
    out = svc.text()
    assert "link lost" not in out and "vehicle in LAND" in out and "no confirmation" not in out, out[-2000:]
    z = read_truth(sitl)
    assert _flying_at(z, drop_t)
    assert_commanded_only_when_armed_and_guided(z)
    assert np.asarray(z["cmd_t_s"]).max() <= drop_t + 0.05
    land = np.flatnonzero(z["mode"] == MODES["LAND"])
    # at once, not by the monitor's reopen once the link is declared lost (3 s of silence)
    assert land.size and z["t_s"][land[0]] < drop_t + 2.0
