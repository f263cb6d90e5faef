"""End-to-end: the real service (listening on ``udpin:127.0.0.1:PORT``, fed by the real SITL's ``--out``)
flies while a stranger sprays its port with junk, malformed frames, impossible vehicle messages and
another vehicle's messages. Expected: it keeps flying, drops and counts the bad input, says so, and
never answers the stranger. Only 127.0.0.1.
"""

from __future__ import annotations

import random
import re
import signal
import socket
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import DATA, commands_outside_guided, read_truth, start_service
from pymavlink import mavutil

pytestmark = [pytest.mark.e2e, pytest.mark.slow]
ml = mavutil.mavlink
FORGED_X = 777.0   # the other vehicle's position: must never reach the guidance


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def junk_datagrams(rng: random.Random) -> list[bytes]:
    """One round of bad input: raw junk, truncated and corrupted frames, impossible messages from the
    vehicle's own system id, and well-formed messages of another system (id 7)."""
    own = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    other = ml.MAVLink(None, srcSystem=7, srcComponent=1)
    nan = float("nan")
    good = own.local_position_ned_encode(1, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0).pack(own)
    flipped = bytearray(good)
    flipped[rng.randrange(10, len(flipped))] ^= 0xFF
    return [
        bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))),
        good[: rng.randint(1, len(good) - 1)],
        bytes(flipped),
        bytes([0xFD, 0xFF, 0, 0, 0, 1, 1, 32, 0, 0]) + bytes(20),              # length says 255, 20 come
        own.local_position_ned_encode(2**31, nan, 0.0, -1.0, 0.0, 0.0, 0.0).pack(own),
        own.local_position_ned_encode(2**31, 3e5, 0.0, -1.0, 0.0, 0.0, 0.0).pack(own),
        own.local_position_ned_encode(2**31, 0.0, 0.0, -1.0, 900.0, 0.0, 0.0).pack(own),
        own.attitude_quaternion_encode(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(own),
        own.param_value_encode(b"GUID_OPTIONS", nan, 9, 1, 0).pack(own),
        other.heartbeat_encode(2, 3, 128 | 1, 20, 4).pack(other),
        other.local_position_ned_encode(2**31, FORGED_X, 0.0, -1.0, 0.0, 0.0, 0.0).pack(other),
    ]


class Sprayer:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.port = port
        self.sent = 0
        self.received = 0
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        rng = random.Random(9)
        while not self._stop.is_set():
            for d in junk_datagrams(rng):
                self.sock.sendto(d, ("127.0.0.1", self.port))
                self.sent += 1
            try:
                while True:
                    self.received += len(self.sock.recv(65535))
            except (TimeoutError, BlockingIOError):
                pass
            self._stop.wait(0.02)

    def stop(self) -> None:
        self._stop.set()
        self._th.join(5)
        self.sock.close()


def test_junk_on_the_service_port_is_survived_counted_unanswered(tmp_path: Path, sitl_factory: Any) -> None:
    port = free_udp_port()
    sitl = sitl_factory("--quick-boot", "--speedup", "3", "--out", f"udp:127.0.0.1:{port}", log="truth.npz")
    cfg = tmp_path / "config.yaml"
    cfg.write_text(f"link: {{connection: 'udpin:127.0.0.1:{port}', time_scale: 3}}\n"
                   f"mission: {{file: '{DATA / 'square.waypoints'}'}}\n"
                   "behaviour: {set_guid_options: true}\nlog: {directory: logs}\n")
    svc = start_service(tmp_path, cfg)
    spray = None
    try:
        svc.wait_for("vehicle found", 30)
        spray = Sprayer(port)
        svc.wait_for("waypoint 1/4 reached", 90)
        svc.wait_for(r"WARNING: link: .*malformed", 30)
        svc.wait_for("waypoint 2/4 reached", 90)
        svc.signal(signal.SIGTERM)
        code = svc.wait(20)
    finally:
        if spray is not None:
            spray.stop()
        svc.stop()
    out = svc.text()
    assert code == 0, out[-3000:]
    assert "Traceback" not in out and "internal error" not in out
    assert spray is not None and spray.sent > 500
    assert spray.received == 0                            # the stranger never got an answer
    reports = re.findall(r"dropped (\d+) malformed, (\d+) implausible \(([^)]*)\)", out)
    assert reports, out[-3000:]
    malformed, implausible, kinds = reports[-1]
    assert int(malformed) > 50 and int(implausible) > 50
    assert "LOCAL_POSITION_NED" in kinds and "ATTITUDE_QUATERNION" in kinds and "PARAM_VALUE" in kinds
    from mavguide.service.flightlog import read_flight_csv

    log = read_flight_csv(next((tmp_path / "logs").glob("flight-*/flight.csv")))
    p = np.column_stack([log["p_n"], log["p_e"], log["p_d"]])
    assert np.isfinite(p).all() and np.abs(p).max() < 50.0      # no forged or impossible position used
    z = read_truth(sitl)
    assert z["cmd_accepted"].sum() > 50
    assert np.isfinite(z["cmd_q"]).all() and np.isfinite(z["cmd_thrust"]).all()
    assert len(commands_outside_guided(z)) == 0
    assert np.abs(z["p_ned"][:, 0]).max() < 20.0
