"""MAVProxy (from PyPI, the `gcs` extra) as a real ground station, driven through its standard input.

MAVProxy reads no commands with ``--non-interactive`` (its ``--cmd`` ones run before the vehicle is
detected, when mode names are still unknown), so it runs in its normal mode with its standard input
a pipe: it needs no terminal for that, and a test types commands into it as a user would, each after
the previous one has shown its effect. Used by tests/sitl/test_mavproxy.py and the e2e tests.
"""

from __future__ import annotations

import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest


def mavproxy_script() -> str | None:
    here = Path(sys.executable).parent / "mavproxy.py"
    return str(here) if here.exists() else shutil.which("mavproxy.py")


class MavProxy:
    def __init__(self, exe: str, port: int, cwd: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, exe, "--master", f"udpout:127.0.0.1:{port}"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=cwd,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def until(self, pattern: str, timeout: float = 20.0, seen_before: bool = False) -> str:
        """The next line matching ``pattern`` (or, with ``seen_before``, one already printed)."""
        if seen_before:
            for line in self.seen:
                if re.search(pattern, line):
                    return line
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if re.search(pattern, line):
                return line
        pytest.fail(f"MAVProxy never printed /{pattern}/; it printed:\n{''.join(self.seen)}")

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
