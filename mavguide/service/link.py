"""The MAVLink connection of the service: asyncio reader, 1 Hz heartbeat, commands, parameters.

Only messages from the configured vehicle (``target_system``) are passed on; everything else is
ignored and counted. Reading happens in an event-loop reader callback, so a position sample is
handled the moment its datagram arrives.
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections.abc import Callable
from typing import Any

# MAVLink 2 on the wire (signing needs it; ArduPilot speaks it): pymavlink picks the protocol from
# this variable when a connection sets its dialect.
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mavguide.service.config import LinkConfig

mavlink = mavutil.mavlink

# SET_ATTITUDE_TARGET type_mask: body roll/pitch/yaw rates ignored; attitude and thrust used.
ATTITUDE_THRUST_MASK = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)

MessageHandler = Callable[[Any, float], None]  # (message, perf_counter at receipt)


class LinkError(Exception):
    """The connection string cannot be opened."""


class Link:
    """One pymavlink connection to one vehicle, driven by the asyncio loop."""

    def __init__(self, cfg: LinkConfig, on_message: MessageHandler,
                 on_raw: Callable[[bytes, bool], None] | None = None) -> None:
        self.cfg = cfg
        self.on_message = on_message
        self.on_raw = on_raw  # (bytes, outgoing) for the tlog
        self.conn: Any = None
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: list[tuple[str, Callable[[Any], bool], asyncio.Future[Any]]] = []
        self.ignored = 0
        self.dropped = 0
        self.received = 0
        self.send_errors = 0

    # -- connection -------------------------------------------------------------------------
    def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            self.conn = mavutil.mavlink_connection(
                self.cfg.connection, baud=self.cfg.baud, source_system=self.cfg.system_id,
                source_component=self.cfg.component_id, autoreconnect=True, dialect="ardupilotmega",
            )
        except Exception as e:  # pymavlink raises many types for a bad string or device
            raise LinkError(f"cannot open link {self.cfg.connection!r}: {e}") from None
        self.conn.mav.set_send_callback(self._sent)
        self.conn.mav.robust_parsing = True
        self._fd = self.conn.fd
        if self._fd is not None:
            self._loop.add_reader(self._fd, self._readable)
        self.send_heartbeat()

    def close(self) -> None:
        if self._loop is not None and self._fd is not None:
            try:
                self._loop.remove_reader(self._fd)
            except (ValueError, OSError):
                pass
        self._fd = None
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self.conn = None

    def reopen(self) -> None:
        self.close()
        self.open()

    def _sent(self, msg: Any) -> None:
        if self.on_raw is not None:
            self.on_raw(bytes(msg.get_msgbuf()), True)

    def _readable(self) -> None:
        for _ in range(200):
            t = time.perf_counter()  # the receipt of the datagram this message comes in
            try:
                msg = self.conn.recv_msg()
            except (OSError, ValueError):
                break
            if msg is None:
                break
            self._dispatch(msg, t)
        if self.conn is not None and self.conn.fd != self._fd and self._loop is not None:
            # pymavlink reconnected a TCP/serial link on its own: follow the new descriptor
            if self._fd is not None:
                try:
                    self._loop.remove_reader(self._fd)
                except (ValueError, OSError):
                    pass
            self._fd = self.conn.fd
            if self._fd is not None:
                self._loop.add_reader(self._fd, self._readable)

    def _dispatch(self, msg: Any, t: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.dropped += 1
            return
        if msg.get_srcSystem() != self.cfg.target_system:
            self.ignored += 1
            return
        if not _finite(msg):
            self.dropped += 1
            return
        self.received += 1
        if self.on_raw is not None:
            self.on_raw(bytes(msg.get_msgbuf()), False)
        if self._waiters:
            for w in list(self._waiters):
                name, pred, fut = w
                if name == mtype and not fut.done() and pred(msg):
                    fut.set_result(msg)
        self.on_message(msg, t)

    # -- sending ----------------------------------------------------------------------------
    def _send(self, fn: Callable[..., None], *args: Any) -> bool:
        if self.conn is None:
            return False
        try:
            fn(*args)
            return True
        except OSError:
            self.send_errors += 1
            return False

    def send_heartbeat(self) -> None:
        if self.conn is not None:
            self._send(self.conn.mav.heartbeat_send, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                       mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)

    def send_attitude_target(self, time_boot_ms: int, q_frd2ned: Any, thrust: float) -> bool:
        q = [float(x) for x in q_frd2ned]
        return self._send(self.conn.mav.set_attitude_target_send, int(time_boot_ms) & 0xFFFFFFFF,
                          self.cfg.target_system, self.cfg.target_component, ATTITUDE_THRUST_MASK,
                          q, 0.0, 0.0, 0.0, float(thrust)) if self.conn is not None else False

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        if self.conn is not None:
            self._send(self.conn.mav.statustext_send, severity, text[:50].encode("ascii", "replace"))

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if self.conn is not None:
            self._send(self.conn.mav.command_long_send, self.cfg.target_system, self.cfg.target_component,
                       command, confirmation, *p)

    def set_mode(self, custom_mode: int) -> None:
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          float(custom_mode))

    # -- waiting ----------------------------------------------------------------------------
    async def wait_message(self, mtype: str, timeout_s: float,
                           pred: Callable[[Any], bool] = lambda m: True) -> Any | None:
        assert self._loop is not None
        fut: asyncio.Future[Any] = self._loop.create_future()
        w = (mtype, pred, fut)
        self._waiters.append(w)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            return None
        finally:
            self._waiters.remove(w)

    async def command(self, command: int, *params: float, timeout_s: float = 1.0,
                      retries: int = 3) -> int | None:
        """COMMAND_LONG until a COMMAND_ACK for it arrives; returns MAV_RESULT or None (no answer)."""
        for attempt in range(retries):
            waiter = asyncio.ensure_future(self.wait_message(
                "COMMAND_ACK", timeout_s, lambda m: m.command == command))
            await asyncio.sleep(0)
            self.command_long(command, *params, confirmation=attempt)
            ack = await waiter
            if ack is not None:
                return int(ack.result)
        return None

    async def read_param(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float | None:
        for _ in range(retries):
            waiter = asyncio.ensure_future(self.wait_message(
                "PARAM_VALUE", timeout_s, lambda m: _param_id(m) == name))
            await asyncio.sleep(0)
            if self.conn is not None:
                self._send(self.conn.mav.param_request_read_send, self.cfg.target_system,
                           self.cfg.target_component, name.encode(), -1)
            msg = await waiter
            if msg is not None:
                return float(msg.param_value)
        return None

    async def set_param(self, name: str, value: float, timeout_s: float = 1.0, retries: int = 3) -> bool:
        for _ in range(retries):
            waiter = asyncio.ensure_future(self.wait_message(
                "PARAM_VALUE", timeout_s, lambda m: _param_id(m) == name))
            await asyncio.sleep(0)
            if self.conn is not None:
                self._send(self.conn.mav.param_set_send, self.cfg.target_system, self.cfg.target_component,
                           name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)
            msg = await waiter
            if msg is not None and abs(float(msg.param_value) - value) < 1e-3:
                return True
        return False

    def request_interval(self, msg_id: int, interval_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (fire and forget; the caller checks that messages come)."""
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval_s * 1e6)

    def request_message(self, msg_id: int) -> None:
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id))


def _param_id(m: Any) -> str:
    pid = m.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).rstrip("\x00")


def _finite(msg: Any) -> bool:
    """Drop messages with NaN/inf in the fields the service uses."""
    mtype = msg.get_type()
    vals: tuple[float, ...]
    if mtype == "LOCAL_POSITION_NED":
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
    elif mtype == "ATTITUDE":
        vals = (msg.roll, msg.pitch, msg.yaw)
    else:
        return True
    return all(math.isfinite(v) and abs(v) < 1e6 for v in vals)
