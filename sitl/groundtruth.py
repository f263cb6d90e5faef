"""The SITL's ground-truth log: the true state at the physics rate, the commands received, events.

Two formats, chosen by the file name:

* ``*.npz`` (numpy): arrays ``t_s`` (n,), ``p_ned`` (n, 3), ``v_ned`` (n, 3), ``q_frd2ned`` (n, 4),
  ``w_frd`` (n, 3), ``q_target_frd2ned`` (n, 4), ``throttle`` (n,), ``mode`` (n,), ``armed`` (n,),
  ``landed`` (n,); the SET_ATTITUDE_TARGET messages received: ``cmd_t_s``, ``cmd_type_mask``,
  ``cmd_q`` (m, 4), ``cmd_body_rates`` (m, 3), ``cmd_thrust``, ``cmd_accepted``; events (mode
  changes, obstacle penetrations, ...): ``event_t_s``, ``event_text``; and ``meta`` (a JSON string:
  seed, home, vehicle parameters, ...). It is kept in memory (about 200 bytes per physics step,
  100 kB per simulated second at 500 Hz) and written when the log is closed, through a temporary
  file renamed into place, so a log is either complete or absent.
* anything else is CSV: the state rows stream into the file itself (header on the first line);
  the commands go to ``<name>.commands.csv`` and the events to ``<name>.events.csv`` next to it.
  The files are flushed at close.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

STATE_COLUMNS = (
    "t_s",
    "pn",
    "pe",
    "pd",
    "vn",
    "ve",
    "vd",
    "qw",
    "qx",
    "qy",
    "qz",
    "wx",
    "wy",
    "wz",
    "qtw",
    "qtx",
    "qty",
    "qtz",
    "throttle",
    "mode",
    "armed",
    "landed",
)
_NCOL = len(STATE_COLUMNS)
COMMAND_COLUMNS = (
    "t_s",
    "type_mask",
    "qw",
    "qx",
    "qy",
    "qz",
    "roll_rate",
    "pitch_rate",
    "yaw_rate",
    "thrust",
    "accepted",
)
_CHUNK = 4096


class LogError(Exception):
    """The log file cannot be written (the message names the file and the reason)."""


class GroundTruthLog:
    """Append rows with :meth:`state`, :meth:`command`, :meth:`event`; :meth:`close` finishes the file."""

    def __init__(self, path: str | Path, meta: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.meta = dict(meta or {})
        self.npz = self.path.suffix.lower() == ".npz"
        self._closed = False
        self._chunks: list[FloatArray] = []
        self._buf = np.empty((_CHUNK, _NCOL))
        self._i = 0
        self.rows = 0
        self._cmds: list[tuple[float, ...]] = []
        self._events: list[tuple[float, str]] = []
        self._files: list[IO[str]] = []
        parent = self.path.parent
        if not parent.is_dir():
            raise LogError(f"{self.path}: the folder {parent} does not exist")
        if self.path.is_dir():
            raise LogError(f"{self.path}: is a directory")
        if self.npz:
            if not os.access(parent, os.W_OK):
                raise LogError(f"{self.path}: cannot write in {parent} (permission denied)")
            return
        try:
            self._state_f = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
            self._files.append(self._state_f)
            self._cmd_f = open(self._sibling("commands"), "w", newline="", encoding="utf-8")  # noqa: SIM115
            self._files.append(self._cmd_f)
            self._event_f = open(self._sibling("events"), "w", newline="", encoding="utf-8")  # noqa: SIM115
            self._files.append(self._event_f)
        except OSError as e:
            for f in self._files:
                f.close()
            raise LogError(f"{self.path}: cannot write: {e.strerror or e}") from None
        self._state_w = csv.writer(self._state_f)
        self._state_w.writerow(STATE_COLUMNS)
        self._cmd_w = csv.writer(self._cmd_f)
        self._cmd_w.writerow(COMMAND_COLUMNS)
        self._event_w = csv.writer(self._event_f)
        self._event_w.writerow(("t_s", "text"))
        if self.meta:
            self._event_w.writerow((0.0, "meta " + json.dumps(self.meta, sort_keys=True)))

    def _sibling(self, kind: str) -> Path:
        stem = self.path.name[: -len(self.path.suffix)] if self.path.suffix else self.path.name
        return self.path.with_name(f"{stem}.{kind}.csv")

    @property
    def command_path(self) -> Path | None:
        return None if self.npz else self._sibling("commands")

    @property
    def event_path(self) -> Path | None:
        return None if self.npz else self._sibling("events")

    def state(
        self,
        t_s: float,
        p_ned: FloatArray,
        v_ned: FloatArray,
        q_frd2ned: FloatArray,
        w_frd: FloatArray,
        q_target: FloatArray,
        throttle: float,
        mode: int,
        armed: bool,
        landed: bool,
    ) -> None:
        """One physics step's true state and the inputs that were held over it."""
        r = self._buf[self._i]
        r[0] = t_s
        r[1:4] = p_ned
        r[4:7] = v_ned
        r[7:11] = q_frd2ned
        r[11:14] = w_frd
        r[14:18] = q_target
        r[18] = throttle
        r[19] = mode
        r[20] = armed
        r[21] = landed
        self._i += 1
        self.rows += 1
        if self._i == _CHUNK:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        if self._i == 0:
            return
        block = self._buf[: self._i]
        if self.npz:
            self._chunks.append(block.copy())
        else:
            self._state_w.writerows(block.tolist())
        self._i = 0

    def command(
        self,
        t_s: float,
        type_mask: int,
        q: tuple[float, ...],
        body_rates: tuple[float, ...],
        thrust: float,
        accepted: bool,
    ) -> None:
        """One SET_ATTITUDE_TARGET as received (simulated time of reception)."""
        row = (t_s, type_mask, *q, *body_rates, thrust, int(accepted))
        if self.npz:
            self._cmds.append(tuple(float(x) for x in row))
        else:
            self._cmd_w.writerow(row)

    def event(self, t_s: float, text: str) -> None:
        if self.npz:
            self._events.append((t_s, text))
        else:
            self._event_w.writerow((t_s, text))

    def close(self) -> None:
        """Finish the log (idempotent). NPZ: written to a temporary file, then renamed."""
        if self._closed:
            return
        self._closed = True
        self._flush_chunk()
        if not self.npz:
            for f in self._files:
                f.close()
            return
        state = np.concatenate(self._chunks) if self._chunks else np.empty((0, _NCOL))
        cmds = np.array(self._cmds, dtype=float).reshape(-1, len(COMMAND_COLUMNS))
        arrays: dict[str, Any] = {
            "t_s": state[:, 0],
            "p_ned": state[:, 1:4],
            "v_ned": state[:, 4:7],
            "q_frd2ned": state[:, 7:11],
            "w_frd": state[:, 11:14],
            "q_target_frd2ned": state[:, 14:18],
            "throttle": state[:, 18],
            "mode": state[:, 19].astype(np.int64),      # PX4 custom_mode values need 32 bits
            "armed": state[:, 20].astype(bool),
            "landed": state[:, 21].astype(bool),
            "cmd_t_s": cmds[:, 0],
            "cmd_type_mask": cmds[:, 1].astype(np.int32),
            "cmd_q": cmds[:, 2:6],
            "cmd_body_rates": cmds[:, 6:9],
            "cmd_thrust": cmds[:, 9],
            "cmd_accepted": cmds[:, 10].astype(bool),
            "event_t_s": np.array([e[0] for e in self._events], dtype=float),
            "event_text": np.array([e[1] for e in self._events], dtype=str),
            "meta": np.array(json.dumps(self.meta, sort_keys=True)),
        }
        tmp = self.path.with_name(self.path.name + ".partial")
        try:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            os.replace(tmp, self.path)
        except OSError as e:
            tmp.unlink(missing_ok=True)
            raise LogError(f"{self.path}: cannot write: {e.strerror or e}") from None
