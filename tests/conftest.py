"""Shared fixtures: the real SITL as a subprocess, and pymavlink clients that talk to it.

``sitl_factory(*args, log=None, ready_timeout_s=30.0, **options) -> SitlProcess``
    Starts ``python -m sitl --udp 127.0.0.1:0 *args`` (``sys.executable``; the SITL picks a free
    port and prints it in its ready line, so parallel tests never collide), waits for the line
    ``SITL ready: udp 127.0.0.1:PORT`` and returns a :class:`SitlProcess` with ``.port``, ``.proc``
    (the Popen), ``.stop()``, ``.restart()`` (kill and start again on the same port: a process
    restart), ``.log_path`` (a Path when ``log`` is given: a file name such as ``"truth.npz"`` or
    ``"truth.csv"``, put in the test's tmp_path and passed as ``--log``), ``.out_path`` and
    ``.output()`` (the SITL's stdout+stderr so far). Every instance is stopped at teardown
    (SIGTERM, then SIGKILL after 5 s).

    ``options`` are more command-line options, spelled as keywords (see :func:`sitl_args`), so the
    faults and signing read naturally in a test::

        sitl_factory("--speedup", "5", loss=20, latency=50, jitter=20, fault_seed=1)
        sitl_factory(blackout=[(10, 5)], freeze_position=[(20, 3)], restart_at=[30])
        sitl_factory(position_jump=[(12, 5, 0, 0)], signing_key=signing_key.path)

``mav_client(port, source_system=255, source_component=0, timeout_s=10.0, signing_key=None)``
    A pymavlink connection ``udpout:127.0.0.1:PORT`` that has sent a HEARTBEAT and received the
    vehicle's (so ``target_system``/``target_component`` are set); closed at teardown. The same as
    the plain function :func:`connect_mav` (which the caller must close). With ``signing_key``
    (32 bytes) it signs what it sends (pymavlink ``setup_signing``).

``signing_key`` fixture -> :class:`SigningKeyFile` ``(path, key)``: a fresh random 32-byte key
    written as 64 hex digits to a private (0600) file in the test's tmp_path.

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
from typing import Any, NamedTuple

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

READY_RE = re.compile(r"SITL ready: udp ([0-9.]+):(\d+)")


def sitl_args(**options: Any) -> list[str]:
    """Keywords -> SITL command-line options: ``loss=20`` -> ``--loss 20``; a list or tuple of
    values repeats the option (``restart_at=[5, 9]``), an inner tuple is comma-joined
    (``blackout=[(10, 5)]`` -> ``--blackout 10,5``); True adds the bare flag, None/False nothing."""

    def one(v: Any) -> str:
        if isinstance(v, (tuple, list)):
            return ",".join(str(x) for x in v)
        return str(v)

    out: list[str] = []
    for name, value in options.items():
        flag = "--" + name.replace("_", "-")
        if value is None or value is False:
            continue
        if value is True:
            out.append(flag)
        elif isinstance(value, list) or (
            isinstance(value, tuple) and value and isinstance(value[0], (tuple, list))
        ):
            for v in value:
                out += [flag, one(v)]
        else:
            out += [flag, one(value)]
    return out


class SitlProcess:
    """A running ``python -m sitl`` (see the module docstring)."""

    def __init__(
        self, args: list[str], out_path: Path, log_path: Path | None, ready_timeout_s: float
    ) -> None:
        self.args = args
        self.out_path = out_path
        self.log_path = log_path
        self._out = open(out_path, "wb")  # noqa: SIM115
        self.proc = self._popen(args)
        self.port = self._wait_ready(ready_timeout_s)

    def _popen(self, args: list[str]) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [sys.executable, "-m", "sitl", *args],
            stdout=self._out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )

    def restart(self, ready_timeout_s: float = 30.0, kill: bool = True) -> int:
        """Stop the process (SIGKILL, or SIGTERM with ``kill=False``) and start it again with the
        same arguments on the same port (its output is appended); returns the port."""
        if self.proc.poll() is None:
            if kill:
                self.proc.kill()
            else:
                self.proc.terminate()
            self.proc.wait()
        args = list(self.args)
        i = args.index("--udp")
        args[i + 1] = f"127.0.0.1:{self.port}"
        start = len(self.output())
        if self._out.closed:
            self._out = open(self.out_path, "ab")  # noqa: SIM115
        self.proc = self._popen(args)
        self.port = self._wait_ready(ready_timeout_s, start)
        return self.port

    def output(self) -> str:
        """Everything the SITL printed so far."""
        try:
            return self.out_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def _wait_ready(self, timeout_s: float, start: int = 0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = READY_RE.search(self.output()[start:])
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

    def start(
        *args: str, log: str | None = None, ready_timeout_s: float = 30.0, **options: Any
    ) -> SitlProcess:
        n = len(started)
        argv = ["--udp", "127.0.0.1:0", *args, *sitl_args(**options)]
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
    port: int,
    source_system: int = 255,
    source_component: int = 0,
    timeout_s: float = 10.0,
    signing_key: bytes | None = None,
) -> Any:
    """A pymavlink ``udpout:127.0.0.1:PORT`` connection that has exchanged heartbeats with the vehicle
    (signing what it sends with ``signing_key`` if given)."""
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=source_system, source_component=source_component
    )
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        # the vehicle's, not another ground station's that the autopilot forwards (ArduCopter does)
        vehicle = hb is not None and hb.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID \
            and hb.type != mavutil.mavlink.MAV_TYPE_GCS
        if hb is not None and vehicle and hb.get_srcSystem() != source_system:
            conn.target_system = hb.get_srcSystem()
            conn.target_component = hb.get_srcComponent()
            return conn
    conn.close()
    raise TimeoutError(f"no HEARTBEAT from udp 127.0.0.1:{port} within {timeout_s} s")


@pytest.fixture
def mav_client() -> Iterator[Callable[..., Any]]:
    """Factory of connected pymavlink clients (see :func:`connect_mav`); all closed at teardown."""
    conns: list[Any] = []

    def make(port: int, *args: Any, **kwargs: Any) -> Any:
        c = connect_mav(port, *args, **kwargs)
        conns.append(c)
        return c

    yield make
    for c in conns:
        c.close()


class SigningKeyFile(NamedTuple):
    """A MAVLink 2 signing key and the private file it is stored in (64 hex digits)."""

    path: Path
    key: bytes


@pytest.fixture
def signing_key(tmp_path: Path) -> SigningKeyFile:
    """A fresh random 32-byte signing key in ``tmp_path/signing.key``, mode 0600."""
    key = os.urandom(32)
    path = tmp_path / "signing.key"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return SigningKeyFile(path, key)
