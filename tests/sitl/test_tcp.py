"""The SITL's TCP channel (``--tcp``), served as ArduPilot's SITL serves ``--serial0 tcp:PORT``, and
the ``--tcp-drop-at`` fault. Raw sockets with a pymavlink parser, so that what the vehicle does to
the connection (EOF, refusal) is seen as it is, not through pymavlink's reconnect logic."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

FAST = ("--quick-boot", "--stream-defaults")


def tcp_port(sitl: Any) -> int:
    m = re.search(r"SITL ready: udp [0-9.]+:\d+, tcp 127\.0\.0\.1:(\d+)", sitl.output())
    assert m, sitl.output()
    return int(m.group(1))


class TcpClient:
    """A MAVLink peer on a TCP connection to the SITL (system 255)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.mav = mavlink.MAVLink(self, srcSystem=255, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.eof = False

    def write(self, buf: bytes) -> None:
        self.sock.sendall(buf)

    def recv_until(self, pred: Any, timeout_s: float = 10.0) -> Any:
        """The first message for which ``pred`` holds; None at EOF or after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return None
            except ConnectionResetError:
                data = b""
            if not data:
                self.eof = True
                return None
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA" and pred(m):
                    return m
        return None

    def vehicle(self, mtype: str, timeout_s: float = 10.0) -> Any:
        return self.recv_until(lambda m: m.get_type() == mtype and m.get_srcSystem() == 1, timeout_s)

    def close(self) -> None:
        self.sock.close()


def test_tcp_serves_mavlink_beside_udp(sitl_factory: Any, mav_client: Any) -> None:
    sitl = sitl_factory(*FAST, tcp="127.0.0.1:0")
    c = TcpClient(tcp_port(sitl))
    try:
        assert c.vehicle("HEARTBEAT") is not None
        assert c.vehicle("LOCAL_POSITION_NED") is not None
        c.mav.param_request_read_send(1, 1, b"MOT_THST_HOVER", -1)        # a request answered on TCP
        pv = c.recv_until(lambda m: m.get_type() == "PARAM_VALUE")
        assert pv is not None and pv.param_id == "MOT_THST_HOVER"
        udp = mav_client(sitl.port)                                        # UDP unchanged beside it
        assert udp.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
    finally:
        c.close()
    assert re.search(r"TCP: new connection from 127\.0\.0\.1:\d+", sitl.output())


def test_one_client_at_a_time_and_the_next_after_it_goes(sitl_factory: Any) -> None:
    sitl = sitl_factory(*FAST, tcp="127.0.0.1:0")
    port = tcp_port(sitl)
    first = TcpClient(port)
    second = TcpClient(port)           # waits in the listen backlog, as on ArduPilot
    try:
        assert first.vehicle("HEARTBEAT") is not None
        assert second.recv_until(lambda m: True, timeout_s=1.5) is None and not second.eof
        first.close()
        assert second.vehicle("HEARTBEAT") is not None
    finally:
        first.close()
        second.close()
    assert sitl.output().count("TCP: new connection") == 2
    assert re.search(r"TCP: connection from 127\.0\.0\.1:\d+ closed \(", sitl.output())  # EOF or reset


def test_tcp_drop_closes_the_connection_refuses_then_accepts_again(sitl_factory: Any) -> None:
    drop_t, refuse_s = 3.0, 2.0
    sitl = sitl_factory(*FAST, "--speedup", "2", tcp="127.0.0.1:0", tcp_drop_at=[(drop_t, refuse_s)])
    port = tcp_port(sitl)
    c = TcpClient(port)
    c.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 100_000, 0, 0, 0, 0, 0)
    last_ms = 0
    try:
        while True:                                            # until the vehicle closes it
            m = c.recv_until(lambda m: hasattr(m, "time_boot_ms") and m.get_srcSystem() == 1, 20)
            if m is None:
                break
            last_ms = m.time_boot_ms
        assert c.eof, "the vehicle did not close the connection"
        assert drop_t - 0.2 <= last_ms / 1000.0 <= drop_t + 0.05    # at the scheduled vehicle time
        with pytest.raises(ConnectionRefusedError):           # the port does not listen meanwhile
            socket.create_connection(("127.0.0.1", port), timeout=5.0).close()
    finally:
        c.close()
    # the next connection is served once the refusal is over (vehicle time), with the port's rates
    deadline = time.monotonic() + 30
    again = None
    while again is None and time.monotonic() < deadline:
        try:
            again = TcpClient(port)
        except ConnectionRefusedError:
            time.sleep(0.05)
    assert again is not None
    try:
        st = again.vehicle("SYSTEM_TIME")
        assert st is not None and st.time_boot_ms / 1000.0 >= drop_t + refuse_s
        n = 0
        t0 = st.time_boot_ms
        while (m := again.vehicle("SYSTEM_TIME", 5)) is not None and m.time_boot_ms - t0 < 1000:
            n += 1
        assert n >= 8                       # the 10 Hz asked for before the drop still holds
    finally:
        again.close()
    out = sitl.output()
    assert "dropped by the vehicle (fault injection)" in out and "listening on 127.0.0.1" in out
    sitl.stop()
    assert "tcp: 2 connection(s), 1 dropped by the vehicle" in sitl.output()


def test_tcp_drop_needs_tcp() -> None:
    r = subprocess.run([sys.executable, "-m", "sitl", "--tcp-drop-at", "5"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "--tcp-drop-at needs --tcp" in r.stderr
    r = subprocess.run([sys.executable, "-m", "sitl", "--tcp", "127.0.0.1:0", "--tcp-drop-at", "5,-1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and ">= 0 s" in r.stderr
