"""Per-flight logs: a CSV (and an NPZ copy on close) of every guidance step, and a MAVLink .tlog.

The .tlog is the format MAVExplorer and Mission Planner read: each message's raw bytes preceded by
its time as an 8-byte big-endian count of microseconds since the Unix epoch.
"""

from __future__ import annotations

import csv
import os
import struct
import time
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

COLUMNS = (
    "time_boot_s", "wall_s", "phase",
    "p_n", "p_e", "p_d", "v_n", "v_e", "v_d",
    "accel_n", "accel_e", "accel_d", "q_w", "q_x", "q_y", "q_z", "thrust",
    "waypoint_index", "avoiding", "finished", "solver_status", "solve_time_s",
    "constraint_violation", "clipped", "sent", "latency_s",
)


def new_flight_dir(root: Path, prefix: str = "flight") -> Path:
    """A fresh folder ``root/prefix-YYYYmmdd-HHMMSS[-n]`` (never reuses an existing one)."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    for n in range(1000):
        d = root / (f"{prefix}-{stamp}" + (f"-{n}" if n else ""))
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise OSError(f"cannot create a new flight folder in {root}")


TEXT_COLUMNS = ("phase", "solver_status")
Warn = Callable[[str], None]


class _LogFile:
    """A log file that never stops a flight: a write error (disk full, device gone) closes it, says
    so once through ``warn`` and the flight goes on without it."""

    _f: IO[Any] | None
    path: Path

    def __init__(self, warn: Warn | None) -> None:
        self.warn = warn
        self.failed = False

    def _fail(self, e: OSError) -> None:
        f, self._f = self._f, None
        self.failed = True
        if f is not None:
            try:
                f.close()
            except OSError:
                pass
        if self.warn is not None:
            self.warn(f"WARNING: {self.path}: {e.strerror or e}: this log stops here, flying on")


class FlightLog(_LogFile):
    """One CSV row per guidance step; ``close()`` also writes the same table as ``flight.npz``.

    No row is kept in memory (a daemon flies for hours): each row goes to the CSV as it comes and
    the NPZ is built from the CSV at close.
    """

    def __init__(self, folder: Path, warn: Warn | None = None) -> None:
        super().__init__(warn)
        self.folder = folder
        self.csv_path = self.path = folder / "flight.csv"
        self.npz_path = folder / "flight.npz"
        self._f: IO[str] | None = open(self.csv_path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._w = csv.writer(self._f)
        self._w.writerow(COLUMNS)

    def write(self, *, time_boot_s: float, phase: str, p_ned: Any, v_ned: Any, cmd: Any, sent: bool,
              latency_s: float) -> None:
        if self._f is None:
            return
        row: list[Any] = [round(time_boot_s, 3), round(time.time(), 3), phase,
                          *(float(x) for x in p_ned), *(float(x) for x in v_ned)]
        if cmd is None:
            row += [float("nan")] * 8 + [-1, 0, 0, "", float("nan"), float("nan"), 0]
        else:
            row += [*(float(x) for x in cmd.accel_ned), *(float(x) for x in cmd.q_frd2ned), float(cmd.thrust),
                    int(cmd.waypoint_index), int(cmd.avoiding), int(cmd.finished),
                    getattr(cmd.solver_status, "value", str(cmd.solver_status)), float(cmd.solve_time_s),
                    float(cmd.constraint_violation), int(cmd.clipped)]
        row += [int(sent), latency_s]
        try:
            self._w.writerow(row)
        except OSError as e:
            self._fail(e)

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError as e:
                self._fail(e)

    def close(self) -> None:
        if self._f is None:
            return
        f, self._f = self._f, None
        try:
            f.close()
        except OSError as e:
            self._f = f
            self._fail(e)
            return
        tmp = self.npz_path.with_suffix(".npz.tmp")
        try:
            arrays: dict[str, Any] = dict(read_flight_csv(self.csv_path))
            with open(tmp, "wb") as out:           # complete or absent: written aside, renamed into place
                np.savez(out, **arrays)
            os.replace(tmp, self.npz_path)
        except (OSError, ValueError, IndexError, StopIteration) as e:
            tmp.unlink(missing_ok=True)
            if self.warn is not None:
                self.warn(f"WARNING: {self.npz_path} not written: {getattr(e, 'strerror', None) or e}")


class Tlog(_LogFile):
    """MAVLink telemetry log (both directions)."""

    def __init__(self, path: Path, warn: Warn | None = None) -> None:
        super().__init__(warn)
        self.path = path
        self._f = open(path, "wb")  # noqa: SIM115

    def write(self, raw: bytes, outgoing: bool = False) -> None:
        if self._f is None:
            return
        usec = int(time.time() * 1e6)
        try:
            self._f.write(struct.pack(">Q", usec) + raw)
        except OSError as e:
            self._fail(e)

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
                self._f = None
            except OSError as e:
                self._fail(e)


def read_flight_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a flight.csv back into numpy columns (text columns stay strings).

    Streamed column by column: 8 bytes per number, never a list of every row's strings. A last row
    cut short (the service killed mid-write: rows reach the disk in buffer-sized pieces) is left out.
    """
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        head = next(reader)
        numeric = {i: array("d") for i, c in enumerate(head) if c not in TEXT_COLUMNS}
        text: dict[int, list[str]] = {i: [] for i, c in enumerate(head) if c in TEXT_COLUMNS}
        for r in reader:
            if len(r) != len(head):
                continue
            for i, col in numeric.items():
                col.append(float(r[i]))
            for i, tcol in text.items():
                tcol.append(r[i])
    out: dict[str, np.ndarray] = {}
    for i, c in enumerate(head):
        out[c] = np.array(text[i], dtype=str) if i in text else np.frombuffer(numeric[i], dtype=float).copy()
    return out
