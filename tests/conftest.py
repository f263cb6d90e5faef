"""Shared fixtures: the real SITL as a subprocess, and pymavlink clients that talk to it.

``sitl_factory(*args, log=None, ready_timeout_s=30.0) -> SitlProcess``
    Starts ``python -m sitl --udp 127.0.0.1:0 *args`` (``sys.executable``; the SITL picks a free
    port and prints it in its ready line, so parallel tests never collide), waits for the line
    ``SITL ready: udp 127.0.0.1:PORT`` and returns a :class:`SitlProcess` with ``.port``, ``.proc``
    (the Popen), ``.stop()``, ``.log_path`` (a Path when ``log`` is given: a file name such as
    ``"truth.npz"`` or ``"truth.csv"``, put in the test's tmp_path and passed as ``--log``),
    ``.out_path`` and ``.output()`` (the SITL's stdout+stderr so far). Every instance is stopped at
    teardown (SIGTERM, then SIGKILL after 5 s).

``mav_client(port, source_system=255, source_component=0, timeout_s=10.0)``
    A pymavlink connection ``udpout:127.0.0.1:PORT`` that has sent a HEARTBEAT and received the
    vehicle's (so ``target_system``/``target_component`` are set); closed at teardown. The same as
    the plain function :func:`connect_mav` (which the caller must close).

Both speak MAVLink 2 (``MAVLINK20=1`` is set before pymavlink is imported).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

READY_RE = re.compile(r"SITL ready: udp ([0-9.]+):(\d+)")


class SitlProcess:
    """A running ``python -m sitl`` (see the module docstring)."""

    def __init__(
        self, args: list[str], out_path: Path, log_path: Path | None, ready_timeout_s: float
    ) -> None:
        self.args = args
        self.out_path = out_path
        self.log_path = log_path
        self._out = open(out_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl", *args],
            stdout=self._out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        self.port = self._wait_ready(ready_timeout_s)

    def output(self) -> str:
        """Everything the SITL printed so far."""
        try:
            return self.out_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def _wait_ready(self, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = READY_RE.search(self.output())
            if m:
                return int(m.group(2))
            if self.proc.poll() is not None:
                self.stop()
                raise RuntimeError(
                    f"the SITL exited with {self.proc.returncode} before it was ready:\n{self.output()}"
                )
            time.sleep(0.02)
        self.stop()
        raise RuntimeError(f"the SITL was not ready within {timeout_s} s:\n{self.output()}")

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL; returns the exit code (idempotent)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not self._out.closed:
            self._out.close()
        return self.proc.returncode


@pytest.fixture
def sitl_factory(tmp_path: Path) -> Iterator[Callable[..., SitlProcess]]:
    """Start SITLs: ``sitl_factory("--speedup", "5", log="truth.npz")`` (see the module docstring)."""
    started: list[SitlProcess] = []

    def start(*args: str, log: str | None = None, ready_timeout_s: float = 30.0) -> SitlProcess:
        n = len(started)
        argv = ["--udp", "127.0.0.1:0", *args]
        log_path = None
        if log is not None:
            log_path = tmp_path / log
            argv += ["--log", str(log_path)]
        s = SitlProcess(argv, tmp_path / f"sitl{n}.out", log_path, ready_timeout_s)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()


def connect_mav(
    port: int, source_system: int = 255, source_component: int = 0, timeout_s: float = 10.0
) -> Any:
    """A pymavlink ``udpout:127.0.0.1:PORT`` connection that has exchanged heartbeats with the vehicle."""
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=source_system, source_component=source_component
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.get_srcSystem() != source_system:
            conn.target_system = hb.get_srcSystem()
            conn.target_component = hb.get_srcComponent()
            return conn
    conn.close()
    raise TimeoutError(f"no HEARTBEAT from udp 127.0.0.1:{port} within {timeout_s} s")


@pytest.fixture
def mav_client() -> Iterator[Callable[..., Any]]:
    """Factory of connected pymavlink clients (see :func:`connect_mav`); all closed at teardown."""
    conns: list[Any] = []

    def make(port: int, source_system: int = 255, source_component: int = 0, timeout_s: float = 10.0) -> Any:
        c = connect_mav(port, source_system, source_component, timeout_s)
        conns.append(c)
        return c

    yield make
    for c in conns:
        c.close()
