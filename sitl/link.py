"""The SITL's MAVLink 2 side: UDP channels, ArduPilot-like streams and message handling.

Channels. The ``--udp HOST:PORT`` endpoint is one channel: a bound UDP socket that serves every
address that has sent it something (a client connects with pymavlink ``udpout:HOST:PORT``); its
stream rates are shared by those peers, as on one ArduPilot serial port. Each ``--out udp:HOST:PORT``
is a channel of its own (own socket, own sequence numbers and rates) that sends to HOST:PORT
whether or not anything answers, as MAVProxy's ``--out`` does; what arrives on it is served too.
``--tcp HOST:PORT`` adds a TCP channel (:class:`TcpChannel`) served as ArduPilot's SITL serves
``--serial0 tcp:PORT``: it listens, serves one client at a time (pymavlink ``tcp:HOST:PORT``), and
when that client goes away accepts the next; MAVLink over the byte stream.

Streams (rates in Hz of SIMULATED time; at ``--speedup K`` they arrive K times faster in wall time).
As on a real ArduCopter (docs/ardupilot-sitl.md), a channel streams nothing but HEARTBEAT (1 Hz) until
asked. With ``stream_defaults`` (``--stream-defaults``) every channel starts with the rates below;
asking (SET_MESSAGE_INTERVAL with interval 0 = "default") gives a message this rate:

====================  =====  ======================  =======================================
message               Hz     REQUEST_DATA_STREAM id  note
====================  =====  ======================  =======================================
HEARTBEAT             1      (none)
SYS_STATUS            2      2 EXTENDED_STATUS
LOCAL_POSITION_NED    10     6 POSITION              once the position estimate is ready (~40 s)
GLOBAL_POSITION_INT   10     6 POSITION              once the position estimate is ready (~40 s)
ATTITUDE              10     10 EXTRA1
ATTITUDE_QUATERNION   10     10 EXTRA1
ATTITUDE_TARGET       10     10 EXTRA1
VFR_HUD               4      11 EXTRA2
SYSTEM_TIME           1      12 EXTRA3
EXTENDED_SYS_STATE    1      12 EXTRA3
HOME_POSITION         1      (none)                  once home is set; also on change
GPS_GLOBAL_ORIGIN     1      (none)                  once the origin is set; also when set
MISSION_CURRENT       2      2 EXTENDED_STATUS       as ArduCopter's MSG_CURRENT_WAYPOINT
====================  =====  ======================  =======================================

LOCAL_POSITION_NED is relative to the EKF origin (``origin``, set at "GPS lock" away from home, see
``sitl.server``), GLOBAL_POSITION_INT and HOME_POSITION's lat/lon/alt are geodetic. HOME_POSITION
carries a NaN quaternion, as ArduPilot's GCS_Common.cpp sends it.

Other traffic. With ``gcs_heartbeats`` the link also carries the HEARTBEAT of another ground
station (system 255, component 190 = MAV_COMP_ID_MISSIONPLANNER, MAV_TYPE_GCS,
MAV_AUTOPILOT_INVALID) at 1 Hz, half a second after the vehicle's own, as ArduPilot forwards what
other ground stations send on its other ports.

MAV_CMD_SET_MESSAGE_INTERVAL (511: interval us, -1 off, 0 default), MAV_CMD_GET_MESSAGE_INTERVAL
(510), MAV_CMD_REQUEST_MESSAGE (512), REQUEST_DATA_STREAM (rate Hz, start_stop 0 stops the group)
change a channel's rates. STATUSTEXT, PARAM_VALUE after PARAM_SET, HOME_POSITION and
GPS_GLOBAL_ORIGIN on change go to every channel; other replies go to the channel asked on.
Messages addressed to another system id are ignored (0 = broadcast is accepted). The MISSION_*
messages go to :class:`sitl.mission_store.MissionProtocol` (ArduPilot's mission protocol over the
mission, fence and rally storage, which the server keeps across reboots); its replies go to the
channel asked on (or the channel of the running upload), its STATUSTEXTs to every channel.

Faults (``sitl.faults``). With datagram faults configured, every datagram sent or received goes
through one :class:`sitl.faults.DatagramFilter` (a flow per channel and peer); what it releases is
sent or handled by :meth:`Link.flush`, which every public entry point calls and the server loop
calls when :meth:`Link.next_release_s` is due. A peer becomes known when its first datagram is
DELIVERED (a lost datagram never reached the vehicle).

Signing (``signing_key``). Every message sent is MAVLink 2 signed (link id = channel index,
timestamp from the wall clock in 10 us units since 2015-01-01, as pymavlink does). Received
messages that are unsigned or badly signed (wrong key, replayed or too old timestamp) are dropped
and counted, except RADIO_STATUS and RADIO, as ArduPilot's GCS_Signing does: commands, mode and
attitude targets, parameter reads and writes, stream requests all need a valid signature. Peers are
still registered from the socket, so telemetry flows to unsigned peers, as on ArduPilot.
"""

from __future__ import annotations

import contextlib
import functools
import math
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np

# MAVLink 2 for everything we send; the v20 parser also reads MAVLink 1 packets.
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavguide.files.geodesy import GeoPoint, geodetic_to_ned, ned_to_geodetic

# the key file format is shared with the service (32 raw bytes or 64 hex digits, private file)
from mavguide.service.signing import SigningKeyError as SigningKeyError
from mavguide.service.signing import load_signing_key as load_signing_key
from sitl.autopilot import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_WARNING,
    Autopilot,
    Event,
    Px4Autopilot,
    VehicleState,
    euler_from_quat,
)
from sitl.faults import DOWN, UP, DatagramFilter, FaultConfig
from sitl.mission_store import Home, MissionProtocol, MissionStore, Reply

ML = mavlink

DEFAULT_RATES_HZ: dict[int, float] = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    ML.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    ML.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    ML.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    ML.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 1.0,
    ML.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
}

STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    # ArduCopter's STREAM_EXTENDED_STATUS also carries MSG_CURRENT_WAYPOINT (MISSION_CURRENT)
    ML.MAV_DATA_STREAM_EXTENDED_STATUS: (ML.MAVLINK_MSG_ID_SYS_STATUS, ML.MAVLINK_MSG_ID_MISSION_CURRENT),
    ML.MAV_DATA_STREAM_POSITION: (
        ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    ),
    ML.MAV_DATA_STREAM_EXTRA1: (
        ML.MAVLINK_MSG_ID_ATTITUDE,
        ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        ML.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    ),
    ML.MAV_DATA_STREAM_EXTRA2: (ML.MAVLINK_MSG_ID_VFR_HUD,),
    ML.MAV_DATA_STREAM_EXTRA3: (ML.MAVLINK_MSG_ID_SYSTEM_TIME, ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
}

#: PX4's onboard link (mode Onboard, UDP 14580 -> 14540) streams these from boot without being asked
#: (measured on PX4 SITL with SIH over 5 s: LOCAL_POSITION_NED 29.8 Hz, ATTITUDE 91, ATTITUDE_QUATERNION
#: 45.6, ATTITUDE_TARGET 9.8, GLOBAL_POSITION_INT 34.6, SYS_STATUS 4.8, EXTENDED_SYS_STATE 4.8,
#: HOME_POSITION 0.4, VFR_HUD 9.8); GPS_GLOBAL_ORIGIN only when the origin is set, and on request
PX4_ONBOARD_RATES_HZ: dict[int, float] = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 35.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 90.0,
    ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 45.0,
    ML.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    ML.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    ML.MAVLINK_MSG_ID_HOME_POSITION: 0.4,
}
#: [S] PX4's mavlink_receiver: a MAV_TYPE_GCS heartbeat counts for this long (HEARTBEAT_TIMEOUT_US)
PX4_GCS_HEARTBEAT_TIMEOUT_S = 2.5

# messages MAV_CMD_REQUEST_MESSAGE can produce beyond the streams
_ON_REQUEST = (ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)

#: the mission protocol's messages (sitl.mission_store)
_MISSION_MESSAGES = frozenset({
    "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_COUNT",
    "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
})

MAX_PEERS = 16
#: accepted without a valid signature when signing is on (ArduPilot GCS_Signing accept_unsigned_callback)
UNSIGNED_ACCEPTED = frozenset({ML.MAVLINK_MSG_ID_RADIO_STATUS, ML.MAVLINK_MSG_ID_RADIO})
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps count from here
REFUSED_REPORT_PERIOD_S = 5.0  # wall time between two stdout lines about refused unsigned messages
MAX_RATE_HZ = 400.0
COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
#: the other ground station whose heartbeats are forwarded (Mission Planner's ids)
OTHER_GCS_SYSID = 255
OTHER_GCS_COMPID = 190
OTHER_GCS_PHASE_S = 0.5
#: what a channel streams before anyone asks (the real ArduCopter: HEARTBEAT only)
ASKED_ONLY_RATES_HZ: dict[int, float] = {ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
NAN_QUATERNION = [math.nan, math.nan, math.nan, math.nan]


#: A geodetic point (home, the EKF origin): degrees and metres AMSL.
GeoOrigin = GeoPoint


def ned_to_lla(p_ned: np.ndarray, origin: GeoOrigin) -> tuple[float, float, float]:
    """Local NED (m) around ``origin`` -> (lat deg, lon deg, alt m AMSL), WGS84 (mavguide.files.geodesy)."""
    g = ned_to_geodetic(
        np.asarray(p_ned, dtype=float), GeoPoint(origin.lat_deg, origin.lon_deg, origin.alt_m)
    )
    return float(g.lat_deg), float(g.lon_deg), float(g.alt_m)


class Channel:
    """One MAVLink channel: socket, encoder (sequence numbers), stream rates and destinations."""

    def __init__(
        self,
        name: str,
        sock: socket.socket,
        fixed_dest: tuple[str, int] | None,
        sysid: int,
        emit: Callable[[Channel, bytes, tuple[str, int]], None] | None = None,
        default_rates_hz: dict[int, float] | None = None,
    ) -> None:
        self.name = name
        #: where the encoder's datagrams go: None = straight to the socket, else e.g. a fault filter
        self.emit = emit
        self.sock = sock
        self.fixed_dest = fixed_dest
        self.peers: dict[tuple[str, int], float] = {}
        self.parsers: dict[tuple[str, int], mavlink.MAVLink] = {}
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=COMPID)
        #: the encoder of the other ground station's forwarded heartbeats (its own sequence numbers)
        self.gcs_mav = mavlink.MAVLink(self, srcSystem=OTHER_GCS_SYSID, srcComponent=OTHER_GCS_COMPID)
        self.default_rates_hz = dict(DEFAULT_RATES_HZ if default_rates_hz is None else default_rates_hz)
        self.intervals: dict[int, float | None] = {}
        self.next_due: dict[int, float] = {}
        #: simulated time of the last MAV_TYPE_GCS heartbeat heard here (PX4 sends STATUSTEXT after one)
        self.gcs_heard_s = -math.inf
        self.reset_streams()
        self.sent = 0
        self.send_errors = 0

    # the encoder writes here
    def write(self, buf: bytes) -> None:
        dests = [self.fixed_dest] if self.fixed_dest is not None else list(self.peers)
        for d in dests:
            if self.emit is not None:
                self.emit(self, bytes(buf), d)
            else:
                self.sendto(buf, d)

    def sendto(self, buf: bytes, dest: tuple[str, int]) -> None:
        try:
            self.sock.sendto(buf, dest)
            self.sent += 1
        except OSError:
            # ICMP port unreachable from a peer that went away, or a full buffer: drop the packet
            self.send_errors += 1

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.mav.send(msg)

    def add_peer(self, addr: tuple[str, int]) -> mavlink.MAVLink:
        if addr not in self.peers and self.fixed_dest is None and len(self.peers) >= MAX_PEERS:
            oldest = min(self.peers, key=lambda a: self.peers[a])
            del self.peers[oldest]
            self.parsers.pop(oldest, None)
        self.peers[addr] = time.monotonic()
        parser = self.parsers.get(addr)
        if parser is None:
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            if self.mav.signing.secret_key is not None:
                # one signing state per channel (as pymavlink's mavfile has): timestamps are shared
                parser.signing = self.mav.signing
                _guard_stream_timestamps(parser)
            self.parsers[addr] = parser
        return parser

    def reset_streams(self) -> None:
        """The channel's stream rates at boot, due at once (also after a reboot)."""
        self.intervals = {k: 1.0 / v for k, v in self.default_rates_hz.items()}
        self.next_due = {k: 0.0 for k in self.default_rates_hz}

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        self.intervals[msg_id] = interval_s
        self.next_due[msg_id] = now_s

    def sockets(self) -> list[socket.socket]:
        """What the server's select waits on for this channel."""
        return [self.sock]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


#: what a TCP client that does not read may have waiting; beyond it whole messages are dropped
TCP_OUT_MAX_BYTES = 256 * 1024


class TcpChannel(Channel):
    """The ``--tcp HOST:PORT`` channel, as ArduPilot's SITL serves ``--serial0 tcp:PORT``
    (HAL_SITL UARTDriver: listen, ``_check_connection`` accepts only while nobody is connected, EOF
    closes the connection and the next client is accepted; "New connection on serial port 0").

    One client at a time; a second one waits in the listen backlog until the first goes away. The
    stream rates belong to the port and survive reconnections, as on ArduPilot. Outgoing bytes are
    buffered (a partial send never cuts a frame; beyond :data:`TCP_OUT_MAX_BYTES` waiting, whole
    messages are dropped). Datagram faults do not apply (TCP is reliable); :meth:`drop` is the
    ``--tcp-drop-at`` fault.
    """

    def __init__(
        self,
        addr: tuple[str, int],
        sysid: int,
        default_rates_hz: dict[int, float],
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.listener: socket.socket | None = self._listen(addr)
        self.port = int(self.listener.getsockname()[1])
        self.addr = (addr[0], self.port)
        self.client: socket.socket | None = None
        self.client_addr: tuple[str, int] | None = None
        self._out = bytearray()
        self._say = say
        #: simulated time until which connections are refused (``--tcp-drop-at T,REFUSE_S``)
        self.refuse_until_s = -math.inf
        self.connections = 0
        self.drops = 0
        super().__init__(f"tcp {addr[0]}:{self.port}", self.listener, None, sysid, None, default_rates_hz)

    @staticmethod
    def _listen(addr: tuple[str, int]) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(addr)
            s.listen(4)
            s.setblocking(False)
        except OSError as e:
            s.close()
            raise OSError(f"cannot listen on tcp {addr[0]}:{addr[1]}: {e.strerror or e}") from None
        return s

    def _tell(self, text: str) -> None:
        if self._say is not None:
            self._say(text)

    def sockets(self) -> list[socket.socket]:
        if self.client is not None:
            return [self.client]
        return [self.listener] if self.listener is not None else []

    def write(self, buf: bytes) -> None:
        if self.client is None:
            return  # nobody connected: the bytes go nowhere, as on an unconnected serial port
        if len(self._out) + len(buf) > TCP_OUT_MAX_BYTES:
            self.send_errors += 1
            return
        self._out += buf
        self._send_out()

    def _send_out(self) -> None:
        while self._out and self.client is not None:
            try:
                n = self.client.send(self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self.disconnect(f"send failed: {e.strerror or e}")
                return
            del self._out[:n]
            self.sent += 1

    def service(self, now_s: float, receive: Callable[[tuple[str, int], bytes], int]) -> int:
        """Listen again after a refusal, accept a client if none, read what it sent (handed to
        ``receive``), send what waits; returns the number of messages handled."""
        if self.listener is None and now_s >= self.refuse_until_s:
            self.listener = self.sock = self._listen(self.addr)
            self._tell(f"TCP: listening on {self.addr[0]}:{self.port} again")
        if self.client is None and self.listener is not None:
            try:
                client, caddr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                client = None
            except OSError:
                client = None
            if client is not None:
                client.setblocking(False)
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.client, self.client_addr = client, (str(caddr[0]), int(caddr[1]))
                self.connections += 1
                self._tell(f"TCP: new connection from {caddr[0]}:{caddr[1]}")
        n = 0
        for _ in range(64):
            if self.client is None or self.client_addr is None:
                break
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self.disconnect(f"{e.strerror or e}")
                break
            if not data:
                self.disconnect("closed by the client")
                break
            n += receive(self.client_addr, data)
        self._send_out()
        return n

    def disconnect(self, why: str) -> None:
        """Close the client's connection (the next client is accepted at the next service)."""
        if self.client is None:
            return
        with contextlib.suppress(OSError):
            self.client.close()
        addr = self.client_addr
        self.client = self.client_addr = None
        self._out.clear()
        if addr is not None:
            self.parsers.pop(addr, None)
            self.peers.pop(addr, None)
            self._tell(f"TCP: connection from {addr[0]}:{addr[1]} closed ({why})")

    def drop(self, refuse_s: float, now_s: float) -> None:
        """The ``--tcp-drop-at`` fault: close the connection from the vehicle's side and refuse new
        ones for ``refuse_s`` simulated seconds (0: accept the next client at once)."""
        self.drops += 1
        self.disconnect("dropped by the vehicle (fault injection)")
        if refuse_s > 0.0 and self.listener is not None:
            with contextlib.suppress(OSError):
                self.listener.close()
            self.listener = None
            self.refuse_until_s = now_s + refuse_s
            self._tell(f"TCP: refusing connections for {refuse_s:g} s (fault injection)")

    def close(self) -> None:
        self.disconnect("the SITL stops")
        if self.listener is not None:
            with contextlib.suppress(OSError):
                self.listener.close()
        self.listener = None


def parse_hostport(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT', ':PORT' or 'PORT' -> (host, port); ValueError with a readable message."""
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = default_host, text
    host = host or default_host
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"'{text}' is not HOST:PORT (the port must be a number)") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"'{text}': port {port} is outside 0..65535")
    return host, port


class Link:
    """All channels of the SITL and the MAVLink protocol on top of an :class:`Autopilot`.

    ``on_attitude_target(t_s, type_mask, q, body_rates, thrust, accepted)`` is called for every
    SET_ATTITUDE_TARGET addressed to us (the ground-truth log records them).
    """

    def __init__(
        self,
        autopilot: Autopilot,
        udp: tuple[str, int],
        outs: list[tuple[str, int]],
        origin: GeoOrigin,
        on_attitude_target: Callable[..., None] | None = None,
        unix_time_at_boot_s: float | None = None,
        faults: FaultConfig | None = None,
        signing_key: bytes | None = None,
        say: Callable[[str], None] | None = None,
        stream_defaults: bool = True,
        gcs_heartbeats: bool = False,
        store: MissionStore | None = None,
        tcp: tuple[str, int] | None = None,
    ) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key has 32 bytes")
        self.ap = autopilot
        self.signing_key = signing_key
        self.say = say
        #: datagram faults, or None (then datagrams go straight to and from the sockets)
        self.filter: DatagramFilter[_Datagram] | None = (
            DatagramFilter(faults) if faults is not None and faults.link_active else None
        )
        #: simulated time since the process started (fault schedules); set by the server
        self.sim_t_s = 0.0
        #: messages dropped because signing is on and they were not correctly signed
        self.unsigned_refused = 0
        self._refused_since_report = 0
        self._refused_report_wall = -math.inf
        #: the EKF origin: LOCAL_POSITION_NED is NED around it
        self.origin = origin
        self.gcs_heartbeats = bool(gcs_heartbeats)
        self._gcs_next_s = OTHER_GCS_PHASE_S
        #: the PX4 personality (sitl.autopilot.Px4Autopilot)
        self.px4 = isinstance(autopilot, Px4Autopilot)
        if self.px4:
            rates = PX4_ONBOARD_RATES_HZ
        else:
            rates = DEFAULT_RATES_HZ if stream_defaults else ASKED_ONLY_RATES_HZ
        self.sysid = autopilot.sysid
        #: the mission, fence and rally storage (kept across reboots) and the protocol over it
        self.store = store if store is not None else MissionStore()
        self.mission = MissionProtocol(self.store, self.sysid, COMPID, home_item=not self.px4)
        self.on_attitude_target = on_attitude_target
        self.unix_boot_s = time.time() if unix_time_at_boot_s is None else unix_time_at_boot_s
        self.channels: list[Channel] = []
        try:
            main = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            main.setblocking(False)
            main.bind(udp)
        except OSError as e:
            main.close()
            raise OSError(f"cannot listen on udp {udp[0]}:{udp[1]}: {e.strerror or e}") from None
        emit = self._emit_down if self.filter is not None else None
        self.channels.append(Channel(f"udp {udp[0]}:{udp[1]}", main, None, self.sysid, emit, rates))
        for host, port in outs:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(False)
            try:
                s.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
            except OSError as e:
                self.close()
                s.close()
                raise OSError(f"cannot open --out udp:{host}:{port}: {e.strerror or e}") from None
            self.channels.append(Channel(f"out {host}:{port}", s, (host, port), self.sysid, emit, rates))
        #: the ``--tcp`` channel, or None
        self.tcp: TcpChannel | None = None
        if tcp is not None:
            try:
                self.tcp = TcpChannel(tcp, self.sysid, rates, say)
            except OSError:
                self.close()
                raise
            self.channels.append(self.tcp)
        self._vs: VehicleState | None = None
        self._msg_cache: dict[int, mavlink.MAVLink_message | None] = {}
        self._cache_t = -1.0
        self._statustext_id = 0
        self.rx_count = 0
        #: message ids not sent at the moment (a frozen LOCAL_POSITION_NED); set by the server
        self.suppressed: frozenset[int] = frozenset()
        for i, ch in enumerate(self.channels):
            self._setup_signing(ch, i)

    @property
    def port(self) -> int:
        """The bound port of the ``--udp`` endpoint (useful with port 0)."""
        return int(self.channels[0].sock.getsockname()[1])

    @property
    def tcp_port(self) -> int | None:
        """The listening port of the ``--tcp`` channel (useful with port 0), or None."""
        return self.tcp.port if self.tcp is not None else None

    def sockets(self) -> list[socket.socket]:
        """What to wait on now (a TCP channel's change as clients come and go)."""
        return [s for c in self.channels for s in c.sockets()]

    def drop_tcp(self, refuse_s: float) -> None:
        """The ``--tcp-drop-at`` fault (:meth:`TcpChannel.drop`) at the current simulated time."""
        if self.tcp is not None:
            self.tcp.drop(refuse_s, self.sim_t_s)

    def close(self) -> None:
        for c in self.channels:
            c.close()

    def _setup_signing(self, ch: Channel, link_id: int) -> None:
        if self.signing_key is None:
            return
        sg = ch.mav.signing
        sg.secret_key = self.signing_key
        sg.sign_outgoing = True
        sg.link_id = link_id & 0xFF
        # unsigned messages are parsed, then refused (and counted) in _receive
        sg.allow_unsigned_callback = _accept_for_counting
        sg.timestamp = max(sg.timestamp, signing_timestamp(time.time()))
        # the other ground station signs with the same key (it is on the same signed network)
        ch.gcs_mav.signing = sg

    def reboot(self, autopilot: Autopilot) -> None:
        """The autopilot rebooted: new sequence numbers, default stream rates, fresh signing state.

        The sockets and the peers they know stay (the network did not change)."""
        self.ap = autopilot
        self.sysid = autopilot.sysid
        for i, ch in enumerate(self.channels):
            old_ts = ch.mav.signing.timestamp
            ch.mav = mavlink.MAVLink(ch, srcSystem=self.sysid, srcComponent=COMPID)
            ch.mav.signing.timestamp = old_ts  # signing timestamps never go back
            ch.gcs_mav.signing = ch.mav.signing
            ch.parsers.clear()
            ch.reset_streams()
            self._setup_signing(ch, i)
        self._msg_cache.clear()
        self._cache_t = -1.0
        self._gcs_next_s = OTHER_GCS_PHASE_S
        # an upload that ran is lost with the autopilot's RAM; the storage stays
        self.mission = MissionProtocol(self.store, self.sysid, COMPID, home_item=not self.px4)

    # --- the fault filter -------------------------------------------------------------------------
    def _emit_down(self, ch: Channel, buf: bytes, dest: tuple[str, int]) -> None:
        assert self.filter is not None
        self.filter.submit(DOWN, (id(ch), dest), _Datagram(ch, dest, buf), time.monotonic(), self.sim_t_s)

    def next_release_s(self) -> float:
        """Monotonic wall time when the fault filter next has a datagram to deliver (inf: none)."""
        return self.filter.next_release_s() if self.filter is not None else math.inf

    def flush(self) -> int:
        """Send and handle what the fault filter releases now; returns how many messages were handled."""
        if self.filter is None:
            return 0
        n = 0
        for _ in range(8):  # replies to released messages may be due at once too
            released = self.filter.release(time.monotonic(), self.sim_t_s)
            if not released:
                break
            for direction, dg in released:
                if direction == DOWN:
                    dg.ch.sendto(dg.data, dg.addr)
                else:
                    n += self._receive(dg.ch, dg.addr, dg.data)
        self.rx_count += n
        return n

    # --- receiving --------------------------------------------------------------------------------
    def poll(self, vs: VehicleState) -> int:
        """Read and handle every datagram waiting on every channel; returns how many messages."""
        self._vs = vs
        n = 0
        filt = self.filter
        for ch in self.channels:
            if isinstance(ch, TcpChannel):
                n += ch.service(self.sim_t_s, functools.partial(self._receive, ch))
                continue
            for _ in range(256):
                try:
                    data, addr = ch.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue  # e.g. ECONNREFUSED reported for an earlier send: ignore
                if filt is not None:
                    filt.submit(UP, (id(ch), addr), _Datagram(ch, addr, data), time.monotonic(), self.sim_t_s)
                else:
                    n += self._receive(ch, addr, data)
        self.rx_count += n
        return n + self.flush()

    def _receive(self, ch: Channel, addr: tuple[str, int], data: bytes) -> int:
        """Parse and handle one datagram from ``addr``; returns how many messages were handled."""
        parser = ch.add_peer(addr)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # a malformed datagram must never stop the vehicle
            return 0
        n = 0
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            if self.signing_key is not None and not m.get_signed() and m.get_msgId() not in UNSIGNED_ACCEPTED:
                self._refuse_unsigned(m, addr)
                continue
            n += 1
            self._handle(ch, m)
        return n

    def _refuse_unsigned(self, m: Any, addr: tuple[str, int]) -> None:
        self.unsigned_refused += 1
        self._refused_since_report += 1
        now = time.monotonic()
        if self.say is not None and now - self._refused_report_wall >= REFUSED_REPORT_PERIOD_S:
            self.say(
                f"signing: refused {self._refused_since_report} unsigned or badly signed message(s) "
                f"(last: {m.get_type()} from {addr[0]}:{addr[1]}; {self.unsigned_refused} in all)"
            )
            self._refused_report_wall = now
            self._refused_since_report = 0

    def _for_us(self, m: Any) -> bool:
        ts = getattr(m, "target_system", 0)
        return ts in (0, self.sysid)

    def _handle(self, ch: Channel, m: Any) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            if int(m.type) == ML.MAV_TYPE_GCS:
                ch.gcs_heard_s = self._vs.t_s if self._vs is not None else 0.0
            return
        if not self._for_us(m):
            return
        if t == "COMMAND_LONG":
            self._command(
                ch, m, int(m.command), [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
            )
        elif t == "COMMAND_INT":
            self._command(ch, m, int(m.command), [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z])
        elif t == "SET_MODE" and isinstance(self.ap, Px4Autopilot):
            # [S] PX4's mavlink_receiver turns SET_MODE into MAV_CMD_DO_SET_MODE(base, main, sub)
            cm = int(m.custom_mode)
            main, sub = float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)
            result = self.ap.set_px4_mode(float(m.base_mode), main, sub)
            ch.send(ch.mav.command_ack_encode(
                ML.MAV_CMD_DO_SET_MODE, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        elif t == "SET_MODE":
            result = self._set_mode(int(m.base_mode), float(m.custom_mode))
            ch.send(
                ch.mav.command_ack_encode(
                    ML.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                )
            )
        elif t == "SET_ATTITUDE_TARGET":
            rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
            ok = self.ap.attitude_target(int(m.type_mask), m.q, rates, float(m.thrust))
            if self.on_attitude_target is not None and self._vs is not None:
                self.on_attitude_target(
                    self._vs.t_s, int(m.type_mask), tuple(m.q), rates, float(m.thrust), ok
                )
        elif t == "PARAM_REQUEST_LIST":
            names = sorted(self.ap.specs)
            for i, name in enumerate(names):
                ch.send(self._param_value(name, i, len(names)))
        elif t == "PARAM_REQUEST_READ":
            names = sorted(self.ap.specs)
            name = _param_name(m.param_id)
            if int(m.param_index) >= 0:
                if int(m.param_index) < len(names):
                    name = names[int(m.param_index)]
                else:
                    return
            if name in self.ap.specs:
                ch.send(self._param_value(name, names.index(name), len(names)))
        elif t == "PARAM_SET":
            name = _param_name(m.param_id)
            if self.ap.param_set_wire(name, float(m.param_value)):
                names = sorted(self.ap.specs)
                msg = self._param_value(name, names.index(name), len(names))
                for c in self.channels:
                    c.send(msg)
            else:
                self._statustext(Event(MAV_SEVERITY_WARNING, f"Unknown parameter {name}"))
        elif t == "REQUEST_DATA_STREAM":
            self._request_data_stream(ch, int(m.req_stream_id), int(m.req_message_rate), int(m.start_stop))
        elif t in _MISSION_MESSAGES:
            now = self._vs.t_s if self._vs is not None else 0.0
            self._mission_out(self.mission.handle(ch, m, now, self._home()))
        elif t == "SET_GPS_GLOBAL_ORIGIN":
            self._set_gps_origin(m)
        elif t == "SET_HOME_POSITION":
            self._set_home(1.0 if m.latitude == 0 and m.longitude == 0 else 0.0,
                           m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
        elif t == "FILE_TRANSFER_PROTOCOL":
            ch.send(self._ftp_nak(m))
        elif t == "TIMESYNC" and int(m.tc1) == 0:
            ch.send(ch.mav.timesync_encode(self._time_ns(), int(m.ts1)))

    def _set_gps_origin(self, m: Any) -> None:
        """SET_GPS_GLOBAL_ORIGIN (lat, lon * 1e7, alt mm AMSL): the no-GPS vehicle's EKF origin, once;
        announced by the next :meth:`send_events` (GPS_GLOBAL_ORIGIN, then HOME_POSITION)."""
        lat, lon, alt = m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            return
        if self.ap.no_gps and not self.ap.origin_set:
            self.origin = GeoOrigin(lat, lon, alt)
            self.ap.set_gps_origin()

    def _set_home(self, use_current: float, lat: float, lon: float, alt: float) -> int:
        """MAV_CMD_DO_SET_HOME / SET_HOME_POSITION: home where the vehicle is (use_current 1) or at
        lat, lon, alt AMSL; FAILED without an EKF origin."""
        if use_current == 1.0:
            return self.ap.set_home(None)
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)) or not (
            -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0
        ):
            return MAV_RESULT_FAILED
        if not self.ap.origin_set:
            return MAV_RESULT_FAILED
        return self.ap.set_home(geodetic_to_ned(lat, lon, alt, self.origin))

    def _home(self) -> Home:
        """The current home for mission item 0 (zeros until home and the origin are set)."""
        if not (self.ap.home_set and self.ap.origin_set):
            return Home()
        lat, lon, alt = ned_to_lla(self.ap.home_ned, self.origin)
        return Home(int(round(lat * 1e7)), int(round(lon * 1e7)), alt)

    def _mission_out(self, outputs: list[Reply | Event]) -> None:
        for o in outputs:
            if isinstance(o, Reply):
                o.channel.send(o.msg)
            else:
                self._statustext(o)
                if self.say is not None:
                    self.say(o.text)

    def _ftp_nak(self, m: Any) -> Any:
        """No MAVFTP here: NAK every request (FileNotFound for an open) so that ground stations fall
        back to the PARAM protocol at once instead of timing out."""
        req = bytes(m.payload)
        seq = int.from_bytes(req[0:2], "little") if len(req) >= 2 else 0
        session = req[2] if len(req) > 2 else 0
        opcode = req[3] if len(req) > 3 else 0
        error = 10 if opcode in (4, 6, 13) else 1  # FileNotFound for OpenFileRO/W, Create; else Fail
        header = (seq + 1).to_bytes(2, "little") + bytes([session, 129, 1, opcode, 0, 0]) + bytes(4)
        payload = list(header + bytes([error]))
        payload += [0] * (251 - len(payload))
        return self.channels[0].mav.file_transfer_protocol_encode(
            0, m.get_srcSystem(), m.get_srcComponent(), payload
        )

    def _time_ns(self) -> int:
        return int((self._vs.t_s if self._vs is not None else 0.0) * 1e9)

    def _set_mode(self, base_mode: int, custom: float) -> int:
        if not base_mode & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._statustext(
                Event(MAV_SEVERITY_WARNING, "Mode change needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED")
            )
            return MAV_RESULT_FAILED
        if not math.isfinite(custom):
            return MAV_RESULT_FAILED
        return self.ap.set_mode(int(custom))

    def _command(self, ch: Channel, m: Any, cmd: int, p: list[float]) -> None:
        result = self._run_command(ch, cmd, p)
        ch.send(ch.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if result == MAV_RESULT_ACCEPTED and cmd == ML.MAV_CMD_REQUEST_MESSAGE:
            self._send_now(ch, int(p[0]))
        elif result == MAV_RESULT_ACCEPTED and cmd == ML.MAV_CMD_GET_HOME_POSITION:
            self._send_now(ch, ML.MAVLINK_MSG_ID_HOME_POSITION)
        elif result == MAV_RESULT_ACCEPTED and cmd == ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_now(ch, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif result == MAV_RESULT_ACCEPTED and cmd == ML.MAV_CMD_GET_MESSAGE_INTERVAL:
            iv = ch.intervals.get(int(p[0]))
            us = -1 if iv is None else int(round(iv * 1e6))
            ch.send(ch.mav.message_interval_encode(int(p[0]), us))

    def _run_command(self, ch: Channel, cmd: int, p: list[float]) -> int:
        now = self._vs.t_s if self._vs is not None else 0.0
        if cmd == ML.MAV_CMD_DO_SET_MODE and isinstance(self.ap, Px4Autopilot):
            return self.ap.set_px4_mode(p[0], p[1], p[2])
        if cmd == ML.MAV_CMD_DO_SET_MODE:
            return self._set_mode(int(p[0]) if math.isfinite(p[0]) else 0, p[1])
        if cmd == ML.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return self.ap.arm(True, p[1])
            if p[0] == 0.0:
                return self.ap.arm(False, p[1])
            return MAV_RESULT_DENIED
        if cmd == ML.MAV_CMD_NAV_TAKEOFF:
            return self.ap.takeoff(float(p[6]))
        if cmd == ML.MAV_CMD_NAV_LAND:
            return self.ap.set_mode(self.ap.NAV_MODES["LAND"])
        if cmd == ML.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.ap.set_mode(self.ap.NAV_MODES["RTL"])
        if cmd == ML.MAV_CMD_NAV_LOITER_UNLIM:
            return self.ap.set_mode(self.ap.NAV_MODES["LOITER"])
        if cmd == ML.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if msg_id not in DEFAULT_RATES_HZ or not math.isfinite(p[1]):
                return MAV_RESULT_FAILED
            us = p[1]
            if us < 0:
                ch.set_interval(msg_id, None, now)
            elif us == 0:
                ch.set_interval(msg_id, 1.0 / DEFAULT_RATES_HZ[msg_id], now)
            else:
                ch.set_interval(msg_id, max(us * 1e-6, 1.0 / MAX_RATE_HZ), now)
            return MAV_RESULT_ACCEPTED
        if cmd == ML.MAV_CMD_GET_MESSAGE_INTERVAL:
            return MAV_RESULT_ACCEPTED if int(p[0]) in DEFAULT_RATES_HZ else MAV_RESULT_FAILED
        if cmd == ML.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if msg_id not in DEFAULT_RATES_HZ and msg_id not in _ON_REQUEST:
                return MAV_RESULT_UNSUPPORTED
            if self._build(msg_id) is None:
                return MAV_RESULT_FAILED  # e.g. no position estimate yet
            return MAV_RESULT_ACCEPTED
        if cmd == ML.MAV_CMD_DO_SET_HOME:
            return self._set_home(p[0], p[4], p[5], p[6])
        if cmd == ML.MAV_CMD_GET_HOME_POSITION:
            return MAV_RESULT_ACCEPTED if self.ap.home_set and self.ap.origin_set else MAV_RESULT_FAILED
        if cmd == ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    def _request_data_stream(self, ch: Channel, stream_id: int, rate_hz: int, start_stop: int) -> None:
        now = self._vs.t_s if self._vs is not None else 0.0
        groups = list(STREAM_GROUPS) if stream_id == ML.MAV_DATA_STREAM_ALL else [stream_id]
        for g in groups:
            for msg_id in STREAM_GROUPS.get(g, ()):
                if start_stop == 0 or rate_hz <= 0:
                    ch.set_interval(msg_id, None, now)
                else:
                    ch.set_interval(msg_id, 1.0 / min(float(rate_hz), MAX_RATE_HZ), now)

    # --- sending ----------------------------------------------------------------------------------
    def _statustext(self, ev: Event) -> None:
        msg = self.channels[0].mav.statustext_encode(ev.severity, ev.text.encode()[:50])
        now = self._vs.t_s if self._vs is not None else 0.0
        for c in self.channels:
            # PX4 ([S] STATUSTEXT.hpp, is_gcs_connected): only where a GCS heartbeat was heard lately
            if self.ap.STATUSTEXT_NEEDS_GCS and now - c.gcs_heard_s > PX4_GCS_HEARTBEAT_TIMEOUT_S:
                continue
            c.send(msg)

    def _send_now(self, ch: Channel, msg_id: int) -> None:
        msg = self._build(msg_id)
        if msg is not None:
            ch.send(msg)

    def _param_value(self, name: str, index: int, count: int) -> Any:
        spec = self.ap.specs[name]
        return self.channels[0].mav.param_value_encode(
            name.encode(), self.ap.param_wire(name), spec.mav_type, count, index
        )

    def send_events(self, vs: VehicleState, events: list[Event]) -> None:
        """STATUSTEXTs (from :meth:`Autopilot.drain_events`) and origin/home news, to every channel;
        the mission protocol's re-requests and timeouts (every autopilot tick)."""
        self._vs = vs
        for ev in events:
            self._statustext(ev)
        self._mission_out(self.mission.update(vs.t_s))
        for flag, msg_id in (
            ("origin_changed", ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),
            ("home_changed", ML.MAVLINK_MSG_ID_HOME_POSITION),
        ):
            if getattr(self.ap, flag) and self.ap.origin_set:
                setattr(self.ap, flag, False)
                self._cache_t = -1.0
                msg = self._build(msg_id)
                if msg is not None:
                    for c in self.channels:
                        c.send(msg)
        self.flush()

    def send_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT from the world (e.g. an obstacle penetration) to every channel."""
        self._statustext(Event(severity, text[:50]))
        self.flush()

    def next_due_s(self) -> float:
        """Simulated time of the next stream message on any channel."""
        best = self._gcs_next_s if self.gcs_heartbeats else math.inf
        for c in self.channels:
            for k, iv in c.intervals.items():
                if iv is not None:
                    best = min(best, c.next_due[k])
        return best

    def send_due(self, vs: VehicleState) -> None:
        """Send every stream message that is due at ``vs.t_s``."""
        self._vs = vs
        if vs.t_s != self._cache_t:
            self._msg_cache.clear()
            self._cache_t = vs.t_s
        t = vs.t_s
        if self.gcs_heartbeats and t >= self._gcs_next_s:
            nd = self._gcs_next_s + 1.0
            self._gcs_next_s = nd if nd > t else t + 1.0
            for c in self.channels:
                hb = c.gcs_mav.heartbeat_encode(
                    ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, ML.MAV_STATE_ACTIVE, 3
                )
                c.gcs_mav.send(hb)
        for c in self.channels:
            for k, iv in c.intervals.items():
                if iv is None or c.next_due[k] > t:
                    continue
                nd = c.next_due[k] + iv
                c.next_due[k] = nd if nd > t else t + iv
                if k in self._msg_cache:
                    msg = self._msg_cache[k]
                else:
                    msg = self._msg_cache[k] = self._build(k)
                if msg is not None:
                    c.send(msg)
        self.flush()

    def _build(self, msg_id: int) -> Any:
        """The message ``msg_id`` for the current state, or None when it does not exist yet."""
        vs = self._vs
        ap = self.ap
        mav = self.channels[0].mav
        if vs is None or msg_id in self.suppressed:
            return None
        tb = int(vs.t_s * 1000.0) & 0xFFFFFFFF
        if msg_id == ML.MAVLINK_MSG_ID_HEARTBEAT:
            return mav.heartbeat_encode(
                ML.MAV_TYPE_QUADROTOR,
                ap.MAV_AUTOPILOT,
                ap.base_mode,
                ap.custom_mode,
                ap.system_status,
                3,
            )
        if msg_id == ML.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (
                ML.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | ML.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | ML.MAV_SYS_STATUS_SENSOR_3D_MAG
                | ML.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | ML.MAV_SYS_STATUS_SENSOR_GPS
                | ML.MAV_SYS_STATUS_AHRS
            )
            if ap.no_gps:
                sensors &= ~ML.MAV_SYS_STATUS_SENSOR_GPS
            health = (
                sensors
                if ap.ekf_ready
                else sensors & ~(ML.MAV_SYS_STATUS_SENSOR_GPS | ML.MAV_SYS_STATUS_AHRS)
            )
            return mav.sys_status_encode(sensors, sensors, health, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0)
        if msg_id == ML.MAVLINK_MSG_ID_SYSTEM_TIME:
            return mav.system_time_encode(int((self.unix_boot_s + vs.t_s) * 1e6), tb)
        roll, pitch, yaw = euler_from_quat(vs.q_frd2ned)
        w = vs.w_frd
        if msg_id == ML.MAVLINK_MSG_ID_ATTITUDE:
            return mav.attitude_encode(tb, roll, pitch, yaw, float(w[0]), float(w[1]), float(w[2]))
        if msg_id == ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = vs.q_frd2ned
            return mav.attitude_quaternion_encode(
                tb, float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(w[0]), float(w[1]), float(w[2])
            )
        if msg_id == ML.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            qt = [float(c) for c in ap.q_target]
            return mav.attitude_target_encode(tb, 0, qt, 0.0, 0.0, 0.0, float(ap.throttle_in))
        if msg_id == ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(ML.MAV_VTOL_STATE_UNDEFINED, ap.landed_state)
        if msg_id == ML.MAVLINK_MSG_ID_VFR_HUD:
            # without an origin (no GPS) the altitude is above the local origin
            alt = ned_to_lla(vs.p_ned, self.origin)[2] if ap.origin_set else -float(vs.p_ned[2])
            gs = float(np.hypot(vs.v_ned[0], vs.v_ned[1]))
            hdg = int(round(math.degrees(yaw))) % 360
            return mav.vfr_hud_encode(
                gs, gs, hdg, int(round(ap.throttle_out * 100)), alt, -float(vs.v_ned[2])
            )
        if msg_id == ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | ML.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | ML.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | ML.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                # the mission protocol with MISSION_ITEM_INT, fences and rally points as mission items
                # (MAVProxy and QGroundControl then use it instead of FENCE_POINT / RALLY_POINT)
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            )
            version = (4 << 24) | (5 << 16) | (0 << 8) | ML.FIRMWARE_VERSION_TYPE_OFFICIAL
            return mav.autopilot_version_encode(
                caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid
            )
        if msg_id == ML.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.mission.mission_current()
        o = self.origin
        if msg_id == ML.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            if not ap.origin_set:
                return None
            # PX4: the time (since boot) the origin was set, as measured; ArduPilot: the time now
            t_us = (int(ap.origin_set_at_s * 1e6) if isinstance(ap, Px4Autopilot)
                    else int((self.unix_boot_s + vs.t_s) * 1e6))
            return mav.gps_global_origin_encode(
                int(round(o.lat_deg * 1e7)),
                int(round(o.lon_deg * 1e7)),
                int(round(o.alt_m * 1000)),
                t_us,
            )
        if msg_id == ML.MAVLINK_MSG_ID_HOME_POSITION:
            if not (ap.home_set and ap.origin_set):
                return None
            h = ap.home_ned
            lat, lon, alt = ned_to_lla(h, o)
            h_us = (int(ap.home_set_at_s * 1e6) if isinstance(ap, Px4Autopilot)
                    else int((self.unix_boot_s + vs.t_s) * 1e6))
            return mav.home_position_encode(
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                float(h[0]),
                float(h[1]),
                float(h[2]),
                NAN_QUATERNION,  # GCS_Common.cpp: q is all NaN
                0.0,
                0.0,
                0.0,
                h_us,
            )
        # everything below needs the position estimate
        if not ap.ekf_ready:
            return None
        if msg_id == ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = vs.p_ned, vs.v_ned
            return mav.local_position_ned_encode(
                tb, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2])
            )
        if msg_id == ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            # GCS_Common.cpp send_global_position_int ignores whether the AHRS has a location ("we
            # send stale data"): without an origin that is the unset location, zeros
            lat, lon, alt = ned_to_lla(vs.p_ned, o) if ap.origin_set else (0.0, 0.0, 0.0)
            rel = float(ap.home_ned[2] - vs.p_ned[2]) if ap.home_set else 0.0
            hdg = int(round(math.degrees(yaw) * 100)) % 36000
            v = vs.v_ned
            return mav.global_position_int_encode(
                tb,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                int(round(rel * 1000)),
                int(round(v[0] * 100)),
                int(round(v[1] * 100)),
                int(round(v[2] * 100)),
                hdg,
            )
        return None


class _Datagram:
    """One datagram in the fault filter: the channel, the peer (source or destination), the bytes."""

    __slots__ = ("ch", "addr", "data")

    def __init__(self, ch: Channel, addr: tuple[str, int], data: bytes) -> None:
        self.ch = ch
        self.addr = addr
        self.data = data


def _accept_for_counting(mav: Any, msg_id: int) -> bool:
    """pymavlink's allow_unsigned_callback: parse everything, :meth:`Link._receive` refuses."""
    return True


def _guard_stream_timestamps(parser: mavlink.MAVLink) -> None:
    """pymavlink's check_signature records a stream's timestamp BEFORE it checks the hash, so one
    forged packet with a far-future timestamp would make every later genuine packet of that
    (link id, system, component) look replayed. Undo the record when the check fails."""
    check = parser.check_signature

    def guarded(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        streams = parser.signing.stream_timestamps
        key = (msgbuf[-13], src_system, src_component)
        before = streams.get(key)
        ok = check(msgbuf, src_system, src_component)
        if not ok:
            if before is None:
                streams.pop(key, None)
            else:
                streams[key] = before
        return ok

    parser.check_signature = guarded


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp: 10 us units since 2015-01-01 00:00 UTC."""
    return int(max(0.0, unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()
