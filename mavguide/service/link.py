"""The MAVLink connection of the service: asyncio reader, 1 Hz heartbeat, commands, parameters.

Only messages from the configured vehicle (``target_system``) are passed on; everything else is
ignored and counted. Reading happens in an event-loop reader callback, so a position sample is
handled the moment its datagram arrives.

Bad input never reaches the service: malformed frames (BAD_DATA), messages failing the signature
check (with ``link.signing_key_file``), and messages whose fields are NaN, infinite or physically
absurd (:func:`implausible_reason`) are dropped and counted; a WARNING line with the counters
(:meth:`Link.status_line`) is printed when they change, at most every 10 s. On ``udpin`` only
addresses that sent a valid message of the vehicle receive what the service sends.

Serial and TCP links are reconnected by the controller (:meth:`Link.reopen`, once the vehicle has been
silent for ``link.heartbeat_timeout_s``), never inside pymavlink: its autoreconnect sleeps a second
per failed try inside the read or the write, which would stop the event loop (the stale-position
failsafe among it) for as long as the vehicle is unreachable. A connection that went away (EOF or
reset on TCP, a read error on a serial device that was unplugged) stops being read until then, so a
dead descriptor does not keep the loop busy.

Angle boost: ArduCopter with GUID_OPTIONS bit 3 divides the thrust of SET_ATTITUDE_TARGET by
cos(tilt) (``set_throttle_out(thrust, apply_angle_boost=true)``, ATC_ANGLE_BOOST = 1). With boost on
(``vehicle.angle_boost``: on, or auto and the vehicle's ATC_ANGLE_BOOST >= 1) the thrust is sent
multiplied by the cos(tilt) of the commanded attitude (:func:`thrust_for_angle_boost`), so the
vehicle applies the thrust the guidance asked for.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import time
from collections.abc import Callable
from typing import Any, Literal

# MAVLink 2 on the wire (signing needs it; ArduPilot speaks it): pymavlink picks the protocol from
# this variable when a connection sets its dialect.
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mavguide.service.config import LinkConfig
from mavguide.service.signing import SigningKeyError, load_signing_key, setup_signing

mavlink = mavutil.mavlink

# SET_ATTITUDE_TARGET type_mask: body roll/pitch/yaw rates ignored; attitude and thrust used.
ATTITUDE_THRUST_MASK = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)

MessageHandler = Callable[[Any, float], None]  # (message, perf_counter at receipt)
Printer = Callable[[str], None]
AngleBoost = Literal["auto", "on", "off"]

# plausibility bounds of incoming fields (beyond them a message is a corrupted or forged one)
MAX_POSITION_M = 1e5          # |x|, |y|, |z| of LOCAL_POSITION_NED: 100 km from the EKF origin
MAX_SPEED_MPS = 200.0         # |v| of LOCAL_POSITION_NED
MAX_RATE_RADPS = 50.0         # body rates of ATTITUDE (gyros saturate near 35 rad/s)
MAX_ALT_MM = 100_000_000      # |altitude| of GPS_GLOBAL_ORIGIN / HOME_POSITION: 100 km
REPORT_PERIOD_S = 10.0        # at most one counters line this often
READ_BATCH = 200             # messages per readable event before the loop's other callbacks get a turn
BOOST_READ_TRIES = 5          # ATC_ANGLE_BOOST requests (one per vehicle heartbeat) before giving up


class LinkError(Exception):
    """The connection string cannot be opened."""


class Link:
    """One pymavlink connection to one vehicle, driven by the asyncio loop."""

    def __init__(self, cfg: LinkConfig, on_message: MessageHandler,
                 on_raw: Callable[[bytes, bool], None] | None = None, *,
                 out: Printer | None = None, angle_boost: AngleBoost = "auto",
                 reads_boost: Callable[[Any], bool] | None = None) -> None:
        """``reads_boost(heartbeat)``: whether the vehicle of that heartbeat is asked for ATC_ANGLE_BOOST
        with ``angle_boost`` auto (None: always; the service asks ArduPilot vehicles only)."""
        self.cfg = cfg
        self.on_message = on_message
        self.on_raw = on_raw  # (bytes, outgoing) for the tlog
        self.out: Printer = out or (lambda line: print(line, flush=True))
        self.conn: Any = None
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: list[tuple[str, Callable[[Any], bool], asyncio.Future[Any]]] = []
        self.ignored = 0            # from another system id
        self.bad_frames = 0         # malformed MAVLink (bad CRC, truncated, junk bytes)
        self.text_bytes = 0         # printable non-MAVLink bytes (an autopilot's boot console text)
        self.unsigned_refused = 0   # unsigned or badly signed while signatures are required
        self.implausible: dict[str, int] = {}  # message type -> dropped for NaN / absurd fields
        self.received = 0
        self.send_errors = 0
        # angle boost (module docstring)
        self.angle_boost = angle_boost
        self.reads_boost = reads_boost
        self.vehicle_angle_boost: float | None = None   # ATC_ANGLE_BOOST as read from the vehicle
        self._boost_tries = 0
        self._last_addr: Any = None       # UDP: sender of the datagram being parsed
        self._msg_t: float | None = None  # UDP: perf_counter when that datagram was read
        self.foreign_datagrams = 0        # udpout: datagrams from an address that is not the peer's
        self._reported: tuple[int, ...] = (0, 0, 0, 0)
        self._report_wall = -1e9
        self._warned_signed = False
        self.vehicle_signs = False        # a signed heartbeat came while we have no key

    @property
    def dropped(self) -> int:
        """Messages dropped as bad input (malformed, unsigned, implausible)."""
        return self.bad_frames + self.unsigned_refused + sum(self.implausible.values())

    def counters(self) -> dict[str, int]:
        return {"received": self.received, "ignored_other_system": self.ignored,
                "bad_frames": self.bad_frames, "console_text_bytes": self.text_bytes,
                "unsigned_refused": self.unsigned_refused, "implausible": sum(self.implausible.values()),
                "foreign_datagrams": self.foreign_datagrams, "send_errors": self.send_errors}

    def status_line(self) -> str:
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.implausible.items()))
        imp = sum(self.implausible.values())
        return (f"link: {self.received} messages from the vehicle; dropped {self.bad_frames} malformed, "
                f"{imp} implausible{f' ({kinds})' if kinds else ''}, {self.unsigned_refused} unsigned or "
                f"badly signed; ignored {self.ignored} from other systems"
                + (f", {self.text_bytes} bytes of console text" if self.text_bytes else "")
                + (f", {self.foreign_datagrams} datagrams from strangers" if self.foreign_datagrams else ""))

    @property
    def boost_compensated(self) -> bool:
        """True when the thrust is sent multiplied by cos(tilt) (see the module docstring)."""
        if self.angle_boost == "auto":
            return self.vehicle_angle_boost is not None and self.vehicle_angle_boost >= 1.0
        return self.angle_boost == "on"

    # -- connection -------------------------------------------------------------------------
    def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            self.conn = mavutil.mavlink_connection(
                self.cfg.connection, baud=self.cfg.baud, source_system=self.cfg.system_id,
                source_component=self.cfg.component_id, autoreconnect=False, retries=0,
                dialect="ardupilotmega",   # no sleeping reconnects in pymavlink: see the module docstring
            )
        except ModuleNotFoundError as e:   # a serial device without pyserial
            raise LinkError(f"cannot open link {self.cfg.connection!r}: serial links need pyserial "
                            f"({e.name} is not installed): pip install 'mavguide[serial]'") from None
        except Exception as e:  # pymavlink raises many types for a bad string or device
            raise LinkError(f"cannot open link {self.cfg.connection!r}: {e}") from None
        if self.cfg.signing_key_file is not None:
            try:
                key = load_signing_key(self.cfg.signing_key_file)
            except SigningKeyError as e:
                self.conn.close()
                self.conn = None
                raise LinkError(str(e)) from None
            setup_signing(self.conn, key, require_signed=self.cfg.signed_only)
        if isinstance(self.conn, mavutil.mavudp):
            self._per_datagram_reader()
        elif isinstance(self.conn, mavutil.mavtcp):
            self.conn.handle_eof = lambda: self._stream_gone("EOF on the TCP connection")
            self.conn.handle_disconnect = lambda: self._stream_gone("the TCP connection was reset")
        self.conn.mav.set_send_callback(self._sent)
        self.conn.mav.robust_parsing = True
        if self.angle_boost != "auto":
            self.out(f"angle boost: {self.angle_boost} (vehicle.angle_boost): thrust sent "
                     + ("x cos(tilt)" if self.angle_boost == "on" else "as is"))
        self._fd = self.conn.fd
        if self._fd is not None:
            self._loop.add_reader(self._fd, self._readable)
        self.send_heartbeat()

    def close(self) -> None:
        self._report()   # the final counters, if anything was dropped since the last line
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

    @property
    def gone(self) -> bool:
        """A serial or TCP connection that went away (EOF, reset, read error) and is not read any more:
        open, but nothing sent on it arrives until :meth:`reopen`."""
        return self.conn is not None and self._fd is None

    def _stream_gone(self, why: str) -> None:
        """A serial or TCP connection went away: stop reading its descriptor (it would signal
        readable forever) until the controller reopens the link."""
        if self._fd is None:
            return
        if self._loop is not None:
            try:
                self._loop.remove_reader(self._fd)
            except (ValueError, OSError):
                pass
        self._fd = None
        self.out(f"WARNING: link {self.cfg.connection}: {why}; reopened once the vehicle is declared lost")

    def _sent(self, msg: Any) -> None:
        if self.on_raw is not None:
            self.on_raw(bytes(msg.get_msgbuf()), True)

    def _per_datagram_reader(self) -> None:
        """UDP: parse each datagram on its own (a stranger's partial frame never swallows the vehicle's
        bytes) and know who sent each message. ``udpout``: datagrams from any address but the peer's
        are ignored. ``udpin``: pymavlink answers every address that ever sent a datagram; here only
        those that sent a valid message of the vehicle are answered (see ``_dispatch``)."""
        conn = self.conn
        sock = conn.port
        pending: list[Any] = []
        server = bool(conn.udp_server)

        def recv_msg() -> Any:
            conn.pre_message()
            while not pending:
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    return None
                if conn.broadcast:         # udpbcast: the first answer fixes the peer (as pymavlink does)
                    conn.last_address = addr
                elif not server and addr != _resolved_peer(conn):
                    self.foreign_datagrams += 1
                    continue
                t_recv = time.perf_counter()
                self._reset_parser()
                msgs = conn.mav.parse_buffer(data) or []
                pending.extend((m, addr, t_recv) for m in msgs)
            m, self._last_addr, self._msg_t = pending.pop(0)
            conn.post_message(m)
            return m

        conn.recv_msg = recv_msg

    def _readable(self) -> None:
        if self.conn is None:
            return
        for _ in range(READ_BATCH):
            t = time.perf_counter()  # the receipt of the datagram this message comes in
            try:
                msg = self.conn.recv_msg()
            except OSError as e:   # UDP: e.g. an ICMP error; serial/TCP: the device or peer is gone
                if not isinstance(self.conn, mavutil.mavudp):
                    self._stream_gone(f"read failed: {e}")
                break
            except Exception:  # malformed input pymavlink did not turn into BAD_DATA: never fatal
                self.bad_frames += 1
                self._reset_parser()
                break
            if msg is None:
                break
            self._dispatch(msg, self._msg_t if self._msg_t is not None else t)
            if self.conn is None:
                return
        else:
            # more may wait in the parser (or a UDP datagram's remaining messages), which the
            # descriptor no longer signals: go on after the loop's other callbacks had their turn
            if self._loop is not None:
                self._loop.call_soon(self._readable)
        if time.monotonic() - self._report_wall >= REPORT_PERIOD_S:
            self._report()

    def _reset_parser(self) -> None:
        mav = self.conn.mav if self.conn is not None else None
        if mav is not None:
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False

    def _report(self) -> None:
        """A WARNING line when input that needs a person shows up: malformed frames, implausible or
        unsigned messages, datagrams from strangers. Normal traffic is only counted (the final counters
        line has it): other systems' heartbeats forwarded by the autopilot (a ground station's), and
        an autopilot's boot console text (printable bytes that are no MAVLink, e.g. "Init Gyro***")."""
        now = (self.bad_frames, self.unsigned_refused, sum(self.implausible.values()), self.foreign_datagrams)
        if now != self._reported:
            self._reported = now
            self._report_wall = time.monotonic()
            self.out(f"WARNING: {self.status_line()}")
            if self.unsigned_refused and not self.received:
                self.out(f"WARNING: every message is refused by the signature check: does the vehicle use "
                         f"the key in {self.cfg.signing_key_file}?")

    def _dispatch(self, msg: Any, t: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")):
                self.unsigned_refused += 1
            elif _console_text(getattr(msg, "data", b"")):
                self.text_bytes += len(msg.data)
            else:
                self.bad_frames += 1
            return
        if self.on_raw is not None:     # the tlog is the raw record: also what is dropped below
            self.on_raw(bytes(msg.get_msgbuf()), False)
        if msg.get_srcSystem() != self.cfg.target_system:
            self.ignored += 1
            return
        why = implausible_reason(msg)
        if why is not None:
            self.implausible[mtype] = self.implausible.get(mtype, 0) + 1
            return
        self.received += 1
        addr = self._last_addr
        if addr is not None and getattr(self.conn, "udp_server", False) and addr not in self.conn.clients:
            self.conn.clients.add(addr)     # udpin: now this address gets what we send
            self.conn.clients_last_alive[addr] = time.time()
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self._on_vehicle_heartbeat(msg)
        elif mtype == "PARAM_VALUE" and _param_id(msg) == "ATC_ANGLE_BOOST":
            self._on_angle_boost(float(msg.param_value))
        if self._waiters:
            for w in list(self._waiters):
                name, pred, fut = w
                if name == mtype and not fut.done() and pred(msg):
                    fut.set_result(msg)
        self.on_message(msg, t)

    def _on_vehicle_heartbeat(self, msg: Any) -> None:
        if self.cfg.signing_key_file is None and _carries_signature(msg) and not self._warned_signed:
            self._warned_signed = True
            self.vehicle_signs = True
            self.out("WARNING: the vehicle signs its messages (MAVLink 2 signing) and link.signing_key_file "
                     "is not set: it will ignore our commands and parameter requests")
        if self.angle_boost == "auto" and self.vehicle_angle_boost is None and (
                self.reads_boost is None or self.reads_boost(msg)):
            if self._boost_tries < BOOST_READ_TRIES:
                self._boost_tries += 1
                self._send(self.conn.mav.param_request_read_send, self.cfg.target_system,
                           self.cfg.target_component, b"ATC_ANGLE_BOOST", -1)
            elif self._boost_tries == BOOST_READ_TRIES:
                self._boost_tries += 1
                self.out("WARNING: ATC_ANGLE_BOOST unreadable: assuming no angle boost, thrust sent as is "
                         "(set vehicle.angle_boost: on for an ArduCopter that boosts)")

    def _on_angle_boost(self, value: float) -> None:
        known = self.vehicle_angle_boost
        self.vehicle_angle_boost = value
        if self.angle_boost == "auto" and (known is None or (known >= 1.0) != (value >= 1.0)):
            self.out(f"angle boost: ATC_ANGLE_BOOST = {value:g}: thrust sent "
                     + ("x cos(tilt)" if value >= 1.0 else "as is"))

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
        """SET_ATTITUDE_TARGET (attitude + thrust); the thrust is the one the vehicle should apply,
        multiplied by cos(tilt) here when the vehicle boosts it (module docstring)."""
        q = [float(x) for x in q_frd2ned]
        t = thrust_for_angle_boost(thrust, q) if self.boost_compensated else float(thrust)
        return self._send(self.conn.mav.set_attitude_target_send, int(time_boot_ms) & 0xFFFFFFFF,
                          self.cfg.target_system, self.cfg.target_component, ATTITUDE_THRUST_MASK,
                          q, 0.0, 0.0, 0.0, t) if self.conn is not None else False

    def send_attitude_target_as_is(self, time_boot_ms: int, q_frd2ned: Any, thrust: float,
                                   type_mask: int = ATTITUDE_THRUST_MASK) -> bool:
        """SET_ATTITUDE_TARGET with the thrust exactly as given (no angle boost handling): PX4's
        normalized collective thrust (mavguide.service.autopilot.Px4Adapter)."""
        if self.conn is None:
            return False
        return self._send(self.conn.mav.set_attitude_target_send, int(time_boot_ms) & 0xFFFFFFFF,
                          self.cfg.target_system, self.cfg.target_component, type_mask,
                          [float(x) for x in q_frd2ned], 0.0, 0.0, 0.0, float(thrust))

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        if self.conn is not None:
            self._send(self.conn.mav.statustext_send, severity, text[:50].encode("ascii", "replace"))

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if self.conn is not None:
            self._send(self.conn.mav.command_long_send, self.cfg.target_system, self.cfg.target_component,
                       command, confirmation, *p)

    def set_gps_global_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN: the EKF origin of a vehicle without one (ArduPilot ignores it when it has
        one, and announces a new one with GPS_GLOBAL_ORIGIN)."""
        if self.conn is not None:
            self._send(self.conn.mav.set_gps_global_origin_send, self.cfg.target_system,
                       round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000.0), 0)

    def send_timesync(self, ts1_ns: int) -> None:
        """A TIMESYNC request (tc1 = 0): the vehicle answers with ts1 echoed (mavguide.service.timesync)."""
        if self.conn is not None:
            self._send(self.conn.mav.timesync_send, 0, int(ts1_ns))

    def named_value_float(self, time_boot_ms: int, name: str, value: float) -> None:
        """NAMED_VALUE_FLOAT (a ground station's status view and graphs); ``name`` at most 10 characters."""
        if self.conn is not None:
            self._send(self.conn.mav.named_value_float_send, int(time_boot_ms) & 0xFFFFFFFF,
                       name[:10].encode("ascii", "replace"), float(value))

    async def command_int(self, command: int, params: tuple[float, float, float, float],
                          lat_deg: float, lon_deg: float, alt_m: float, *,
                          frame: int = mavlink.MAV_FRAME_GLOBAL, timeout_s: float = 1.0,
                          retries: int = 3) -> int | None:
        """COMMAND_INT with a position (degE7 latitude / longitude: no float32 rounding) until its
        COMMAND_ACK; returns MAV_RESULT or None (no answer)."""
        for _ in range(retries):
            waiter = asyncio.ensure_future(self.wait_message(
                "COMMAND_ACK", timeout_s, lambda m: m.command == command))
            await asyncio.sleep(0)
            if self.conn is not None:
                self._send(self.conn.mav.command_int_send, self.cfg.target_system, self.cfg.target_component,
                           frame, command, 0, 0, *[float(p) for p in params],
                           round(lat_deg * 1e7), round(lon_deg * 1e7), float(alt_m))
            ack = await waiter
            if ack is not None:
                return int(ack.result)
        return None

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


def _carries_signature(msg: Any) -> bool:
    """The frame has a MAVLink 2 signature (checked or not: without a key pymavlink does not check)."""
    try:
        return bool(msg.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)
    except AttributeError:
        return False


def _resolved_peer(conn: Any) -> tuple[str, int]:
    """The udpout peer as (IP, port); pymavlink resolves a host name only at its first write."""
    host, port = conn.destination_addr
    if not host.replace(".", "").isdigit():
        try:
            host = socket.gethostbyname(host)
        except OSError:
            pass
        conn.destination_addr = (host, port)
        conn.resolved_destination_addr = host
    return (host, int(port))


def cos_tilt(q_frd2ned: Any) -> float:
    """Cosine of the angle between body down and NED down for a quaternion (w, x, y, z), any norm:
    the (3, 3) entry of the rotation matrix, 1 - 2 (x^2 + y^2) / |q|^2."""
    w, x, y, z = (float(c) for c in q_frd2ned)
    n2 = w * w + x * x + y * y + z * z
    return 1.0 - 2.0 * (x * x + y * y) / n2 if n2 > 0.0 else 1.0


def thrust_for_angle_boost(thrust: float, q_frd2ned: Any) -> float:
    """The thrust to send so that a vehicle dividing it by cos(tilt) applies ``thrust``.

    ArduCopter's ``get_throttle_boosted`` divides by cos(tilt) clamped to [0.1, 1] (tilts beyond
    84 deg are not flown here); the tilt is that of the commanded attitude, which the vehicle's
    attitude loop tracks.
    """
    c = min(1.0, max(0.1, cos_tilt(q_frd2ned)))
    return min(1.0, max(0.0, float(thrust))) * c


def _console_text(data: Any) -> bool:
    """Bytes that are printable text (with line ends), not a broken MAVLink frame: no start marker."""
    try:
        b = bytes(data)
    except (TypeError, ValueError):
        return False
    if not b or 0xFD in b or 0xFE in b:
        return False
    return all(32 <= c < 127 or c in (9, 10, 13) for c in b)


def _all_finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def implausible_reason(msg: Any) -> str | None:
    """Why an incoming message cannot be true (NaN, infinite or absurd fields), or None if it can."""
    mtype = msg.get_type()
    if mtype == "LOCAL_POSITION_NED":
        p, v = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        if not _all_finite(*p, *v):
            return "NaN or infinite"
        if max(abs(c) for c in p) > MAX_POSITION_M:
            return f"position beyond {MAX_POSITION_M:g} m"
        if math.sqrt(sum(c * c for c in v)) > MAX_SPEED_MPS:
            return f"speed above {MAX_SPEED_MPS:g} m/s"
    elif mtype == "ATTITUDE":
        a, r = (msg.roll, msg.pitch, msg.yaw), (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        if not _all_finite(*a, *r):
            return "NaN or infinite"
        if max(abs(c) for c in a) > 2 * math.pi + 1e-3 or max(abs(c) for c in r) > MAX_RATE_RADPS:
            return "angle beyond 2 pi or rate beyond 50 rad/s"
    elif mtype == "ATTITUDE_QUATERNION":
        q = (msg.q1, msg.q2, msg.q3, msg.q4)
        if not _all_finite(*q, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
            return "NaN or infinite"
        if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 0.1:
            return "quaternion norm not 1"
    elif mtype in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION", "GLOBAL_POSITION_INT"):
        alt = msg.alt if mtype == "GLOBAL_POSITION_INT" else msg.altitude
        lat = msg.lat if mtype == "GLOBAL_POSITION_INT" else msg.latitude
        lon = msg.lon if mtype == "GLOBAL_POSITION_INT" else msg.longitude
        if abs(lat) > 900_000_000 or abs(lon) > 1_800_000_000 or abs(alt) > MAX_ALT_MM:
            return "latitude, longitude or altitude out of range"
        # ArduPilot always fills HOME_POSITION.q with NaN (GCS_Common.cpp): that is normal, not checked
        if mtype == "HOME_POSITION" and not _all_finite(msg.x, msg.y, msg.z):
            return "NaN or infinite"
    elif mtype == "PARAM_VALUE" and not math.isfinite(msg.param_value):
        return "NaN or infinite"
    return None
