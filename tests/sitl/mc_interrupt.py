"""Ctrl-C for the Monte Carlo CLI tests: a command interrupted as a terminal would interrupt it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path


def interrupt_after_first_line(args: list[str], *, cwd: Path | None = None, stream: str = "stderr",
                               timeout_s: float = 120.0) -> tuple[str, int, str]:
    """Run ``python -m sitl.montecarlo_cli *args`` in a process group of its own, wait for its first
    line on ``stream`` ("stderr": the progress line, or "stdout"), then send SIGINT to the whole group
    (Ctrl-C in a terminal reaches the workers too). Returns (that line, exit status, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "sitl.montecarlo_cli", *args], cwd=cwd, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        pipe = p.stderr if stream == "stderr" else p.stdout
        assert pipe is not None
        first = pipe.readline()
        os.killpg(p.pid, signal.SIGINT)
        err = p.communicate(timeout=timeout_s)[1]
    finally:
        if p.poll() is None:
            p.kill()
    return first, p.returncode, err if stream == "stdout" else first + err
