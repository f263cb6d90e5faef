"""Per-flight logs: a CSV (and an NPZ copy on close) of every guidance step, and a MAVLink .tlog.

The .tlog is the format MAVExplorer and Mission Planner read: each message's raw bytes preceded by
its time as an 8-byte big-endian count of microseconds since the Unix epoch.

Off the control path: with a :class:`LogWriter` the logs' ``write``, ``flush`` and ``close`` only
queue the record (its time taken when it is queued) and the writer's own thread does the disk's
work, so a slow SD card never stalls the message callback that sends the next command. The queue is
bounded: when the disk falls that far behind, the oldest waiting record is dropped and counted
(:attr:`LogWriter.dropped`), and the control path never waits.
"""

from __future__ import annotations

import csv
import os
import struct
import threading
import time
from array import array
from collections import deque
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
Opener = Callable[..., IO[Any]]
QUEUE_RECORDS = 20_000      # waiting records at most (~5 min of a 10 Hz flight's rows and tlog at 60/s)
CLOSE_WAIT_S = 5.0          # closing waits this long for the writer (systemd stops us after 10 s)


class LogWriter:
    """The logs' writer thread and its bounded queue (module docstring).

    ``put`` never blocks on the disk: it holds a lock only to append (the writer holds it only to
    take the next record, never while writing). Full: the oldest waiting record is dropped and
    counted in ``dropped`` by kind. ``close`` lets the writer finish every queued record (the logs'
    own close included), waiting at most ``timeout_s``.
    """

    def __init__(self, capacity: int = QUEUE_RECORDS, warn: Warn | None = None) -> None:
        self.capacity = capacity
        self.warn = warn
        self.dropped: dict[str, int] = {}
        self.written = 0
        self._q: deque[tuple[str, Callable[..., None], tuple[Any, ...]]] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="mavguide-log-writer", daemon=True)
        self._thread.start()

    @property
    def queued(self) -> int:
        return len(self._q)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def put(self, kind: str, fn: Callable[..., None], *args: Any) -> None:
        with self._cond:
            if self._closing and kind != "close":
                return
            if len(self._q) >= self.capacity:
                old = self._q.popleft()[0]
                self.dropped[old] = self.dropped.get(old, 0) + 1
            self._q.append((kind, fn, args))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._q and not self._closing:
                    self._cond.wait()
                if not self._q:
                    return
                _, fn, args = self._q.popleft()
            try:
                fn(*args)
                self.written += 1
            except Exception as e:  # a log never takes the service down (OSError is handled inside)
                if self.warn is not None:
                    self.warn(f"WARNING: log writer: {type(e).__name__}: {e}")

    def close(self, timeout_s: float = CLOSE_WAIT_S) -> bool:
        """Finish the queue and stop the thread; False when the disk did not let it finish in time."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            if self.warn is not None:
                self.warn(f"WARNING: the log disk did not finish within {timeout_s:g} s: {len(self._q)} log "
                          "records not written")
            return False
        return True

    def summary(self) -> str | None:
        """A line for the end of the run when records were dropped, else None."""
        if not self.dropped:
            return None
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(self.dropped.items()))
        return (f"WARNING: the log disk was too slow: {self.dropped_total} log records dropped ({kinds}; the "
                f"oldest waiting ones, the queue holds {self.capacity}); the flight was not held up")


class _LogFile:
    """A log file that never stops a flight: a write error (disk full, device gone) closes it, says
    so once through ``warn`` and the flight goes on without it."""

    _f: IO[Any] | None
    path: Path

    def __init__(self, warn: Warn | None, writer: LogWriter | None = None) -> None:
        self.warn = warn
        self.failed = False
        self.writer = writer

    def _later(self, kind: str, fn: Callable[..., None], *args: Any) -> None:
        """Run on the writer's thread when there is one, else now."""
        if self.writer is not None:
            self.writer.put(kind, fn, *args)
        else:
            fn(*args)

    def flush(self) -> None:
        self._later("flush", self._flush)

    def _flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError as e:
                self._fail(e)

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

    def __init__(self, folder: Path, warn: Warn | None = None, *, writer: LogWriter | None = None,
                 opener: Opener = open) -> None:
        super().__init__(warn, writer)
        self.folder = folder
        self.csv_path = self.path = folder / "flight.csv"
        self.npz_path = folder / "flight.npz"
        self._f: IO[str] | None = opener(self.csv_path, "w", newline="", encoding="utf-8")
        self._w = csv.writer(self._f)
        self._later("row", self._w.writerow, COLUMNS)

    def write(self, *, time_boot_s: float, phase: str, p_ned: Any, v_ned: Any, cmd: Any, sent: bool,
              latency_s: float) -> None:
        """One row; with a writer it is queued (the wall time is now's) and formatted and written
        on the writer's thread. ``p_ned``, ``v_ned`` and ``cmd`` must not change afterwards (the
        service's are fresh arrays and a frozen Command)."""
        self._later("row", self._write, time_boot_s, time.time(), phase, p_ned, v_ned, cmd, sent, latency_s)

    def _write(self, time_boot_s: float, wall_s: float, phase: str, p_ned: Any, v_ned: Any, cmd: Any,
               sent: bool, latency_s: float) -> None:
        if self._f is None:
            return
        row: list[Any] = [round(time_boot_s, 3), round(wall_s, 3), phase,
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

    def close(self) -> None:
        """Close the CSV and write the NPZ (after every queued row, on the writer's thread)."""
        self._later("close", self._close)

    def _close(self) -> None:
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

    def __init__(self, path: Path, warn: Warn | None = None, *, writer: LogWriter | None = None,
                 opener: Opener = open) -> None:
        super().__init__(warn, writer)
        self.path = path
        self._f = opener(path, "wb")

    def write(self, raw: bytes, outgoing: bool = False) -> None:
        """One message, stamped now (queued with a writer)."""
        self._later("tlog", self._write, raw, int(time.time() * 1e6))

    def _write(self, raw: bytes, usec: int) -> None:
        if self._f is None:
            return
        try:
            self._f.write(struct.pack(">Q", usec) + raw)
        except OSError as e:
            self._fail(e)

    def close(self) -> None:
        self._later("close", self._close)

    def _close(self) -> None:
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
