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


class FlightLog:
    """One CSV row per guidance step; ``close()`` also writes the same table as ``flight.npz``.

    No row is kept in memory (a daemon flies for hours): each row goes to the CSV as it comes and
    the NPZ is built from the CSV at close.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.csv_path = folder / "flight.csv"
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
        self._w.writerow(row)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is None:
            return
        self._f.close()
        self._f = None
        arrays = read_flight_csv(self.csv_path)
        tmp = self.npz_path.with_suffix(".npz.tmp")
        with open(tmp, "wb") as f:               # complete or absent: written aside, renamed into place
            np.savez(f, **arrays)
        os.replace(tmp, self.npz_path)


class Tlog:
    """MAVLink telemetry log (both directions)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: IO[bytes] | None = open(path, "wb")  # noqa: SIM115

    def write(self, raw: bytes, outgoing: bool = False) -> None:
        if self._f is None:
            return
        usec = int(time.time() * 1e6)
        self._f.write(struct.pack(">Q", usec) + raw)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def read_flight_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a flight.csv back into numpy columns (text columns stay strings).

    Streamed column by column: 8 bytes per number, never a list of every row's strings.
    """
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        head = next(reader)
        numeric = {i: array("d") for i, c in enumerate(head) if c not in TEXT_COLUMNS}
        text: dict[int, list[str]] = {i: [] for i, c in enumerate(head) if c in TEXT_COLUMNS}
        for r in reader:
            for i, col in numeric.items():
                col.append(float(r[i]))
            for i, tcol in text.items():
                tcol.append(r[i])
    out: dict[str, np.ndarray] = {}
    for i, c in enumerate(head):
        out[c] = np.array(text[i], dtype=str) if i in text else np.frombuffer(numeric[i], dtype=float).copy()
    return out
