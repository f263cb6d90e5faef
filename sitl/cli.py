"""``mavguide-sitl`` / ``python -m sitl``: an ArduCopter-like quadrotor SITL speaking MAVLink 2 over UDP.

Connect with pymavlink ``udpout:127.0.0.1:5760`` (the default ``--udp``; MAVProxy:
``mavproxy.py --master udpout:127.0.0.1:5760``). 14550 is left free for ground stations, which
``--out udp:127.0.0.1:14550`` feeds as MAVProxy's ``--out`` does. The line
``SITL ready: udp HOST:PORT`` is printed once the endpoint listens (``--udp 127.0.0.1:0`` picks a
free port and prints it). ``--tcp HOST:PORT`` also serves MAVLink over TCP as ArduPilot's SITL
serves ``--serial0 tcp:PORT`` (one client at a time, the next accepted when it goes away;
pymavlink ``tcp:HOST:PORT``); the ready line then ends with ``, tcp HOST:PORT``. Ctrl-C or SIGTERM
stop it and close the log.

Subcommands ``montecarlo``, ``montecarlo-report``, ``montecarlo-paper``, ``montecarlo-layouts`` and
``montecarlo-sweep`` run
the Monte Carlo (``sitl.montecarlo_cli``) instead of the real-time SITL.
"""

from __future__ import annotations

import argparse
import importlib
import math
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from mavguide.cli import fix_negative_values, parse_and_run
from mavguide.config import ConfigError

MONTECARLO_SUBCOMMANDS = ("montecarlo", "montecarlo-report", "montecarlo-paper", "montecarlo-layouts",
                          "montecarlo-sweep", "montecarlo-link")
MONTECARLO_MODULE = "sitl.montecarlo_cli"
NEGATIVE_VALUE_OPTIONS = ("--home", "--wind", "--udp", "--out", "--origin-offset", "--heading")


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != n:
        raise argparse.ArgumentTypeError(f"'{text}': expected {n} comma-separated numbers ({what})")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}': not numbers ({what})") from None
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"'{text}': numbers must be finite ({what})")
    return vals


def _home(text: str) -> Any:
    from sitl.link import GeoOrigin

    lat, lon, alt = _floats(text, 3, "lat,lon,alt: degrees, degrees, metres AMSL")
    if not -90.0 <= lat <= 90.0:
        raise argparse.ArgumentTypeError(f"'{text}': latitude {lat} is outside -90..90")
    if not -180.0 <= lon <= 180.0:
        raise argparse.ArgumentTypeError(f"'{text}': longitude {lon} is outside -180..180")
    return GeoOrigin(lat, lon, alt)


def _offset(text: str) -> tuple[float, float, float]:
    n, e, d = _floats(text, 3, "N,E,D in metres")
    if max(abs(n), abs(e), abs(d)) > 1000.0:
        raise argparse.ArgumentTypeError(f"'{text}': an EKF origin offset is at most 1000 m per axis")
    return (n, e, d)


def _heading(text: str) -> float:
    return _number(text, False, lambda v: -360.0 <= v <= 360.0, "a heading must be within -360..360 deg")


def _drag(text: str) -> float:
    return _number(text, False, lambda v: 0.0 <= v <= 10.0, "the drag must be within 0..10 N s/m")


def _wind(text: str) -> tuple[float, float, float]:
    n, e, d = _floats(text, 3, "N,E,D force in newtons")
    return (n, e, d)


def _udp(text: str) -> tuple[str, int]:
    from sitl.link import parse_hostport

    t = text
    for prefix in ("udp:", "udpin:"):
        if t.startswith(prefix):
            t = t[len(prefix) :]
    try:
        host, port = parse_hostport(t)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return host, port


def _tcp(text: str) -> tuple[str, int]:
    from sitl.link import parse_hostport

    t = text[len("tcp:") :] if text.startswith("tcp:") else text
    try:
        return parse_hostport(t)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _tcp_drop(text: str) -> Any:
    from sitl.faults import TcpDrop

    parts = text.split(",")
    if len(parts) not in (1, 2):
        raise argparse.ArgumentTypeError(f"'{text}': expected T or T,REFUSE_S (simulated seconds)")
    vals = _floats(text, len(parts), "T[,REFUSE_S] in simulated seconds")
    try:
        return TcpDrop(vals[0], vals[1] if len(vals) == 2 else 0.0)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"'{text}': {e}") from None


def _out(text: str) -> tuple[str, int]:
    t = text
    for prefix in ("udp:", "udpout:"):
        if t.startswith(prefix):
            t = t[len(prefix) :]
            break
    else:
        if (
            ":" in t
            and not t.split(":", 1)[0].replace(".", "").isdigit()
            and t.split(":", 1)[0] != "localhost"
        ):
            raise argparse.ArgumentTypeError(f"'{text}': only udp outputs are supported (udp:HOST:PORT)")
    host, port = _udp(t)
    if port == 0:
        raise argparse.ArgumentTypeError(f"'{text}': an output needs a real port, not 0")
    return host, port


def _number(text: str, whole: bool, ok: Callable[[float], bool], need: str) -> float:
    """Parse one number for argparse; ``need`` says what ``ok`` requires, for the message."""
    try:
        v = float(int(text)) if whole else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a {'whole ' if whole else ''}number") from None
    if not (math.isfinite(v) and ok(v)):
        raise argparse.ArgumentTypeError(f"'{text}': {need}")
    return v


def _speedup(text: str) -> float:
    return _number(text, False, lambda v: 0.0 < v <= 1000.0, "the speedup must be > 0 and <= 1000")


def _nonneg(text: str) -> float:
    return _number(text, False, lambda v: v >= 0.0, "must be a number >= 0")


def _seed(text: str) -> int:
    return int(_number(text, True, lambda v: v >= 0, "the seed must be >= 0"))


def _pct(text: str) -> float:
    return _number(text, False, lambda v: 0.0 <= v <= 100.0, "a percentage must be within 0..100")


def _ms(text: str) -> float:
    return _number(text, False, lambda v: 0.0 <= v <= 60000.0, "milliseconds must be within 0..60000")


def _window(text: str) -> Any:
    from sitl.faults import Window

    start, duration = _floats(text, 2, "START,DURATION in simulated seconds")
    try:
        return Window(start, duration)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"'{text}': {e}") from None


def _jump(text: str) -> Any:
    from sitl.faults import PositionJump

    t, dn, de, dd = _floats(text, 4, "T,dN,dE,dD: simulated seconds, then metres NED")
    try:
        return PositionJump(t, (dn, de, dd))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"'{text}': {e}") from None


def _param(text: str) -> tuple[str, float]:
    from sitl.autopilot import default_param_specs, px4_param_specs

    name, sep, value = text.partition("=")
    name = name.strip().upper()
    if not sep:
        raise argparse.ArgumentTypeError(f"'{text}': expected NAME=VALUE, e.g. GUID_OPTIONS=8")
    # both personalities' names; run_sitl checks the name belongs to the --autopilot chosen
    specs = {**default_param_specs(), **px4_param_specs()}
    if name not in specs:
        raise argparse.ArgumentTypeError(
            f"'{text}': unknown parameter {name} (known: {', '.join(sorted(specs))})"
        )
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}': {value!r} is not a number") from None
    s = specs[name]
    if not (math.isfinite(v) and s.lo <= v <= s.hi):
        raise argparse.ArgumentTypeError(f"'{text}': {name} must be within {s.lo:g}..{s.hi:g}")
    return name, v


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The real-time SITL's options."""
    p.add_argument(
        "--udp",
        type=_udp,
        default=("127.0.0.1", 5760),
        metavar="HOST:PORT",
        help="the MAVLink endpoint; serves whoever sends to it (default 127.0.0.1:5760; port 0 = "
        "any free port, printed in the ready line)",
    )
    p.add_argument(
        "--tcp",
        type=_tcp,
        default=None,
        metavar="HOST:PORT",
        help="also serve MAVLink over TCP, as ArduPilot's SITL serves --serial0 tcp:PORT: listen, one "
        "client at a time, the next accepted when it goes away (port 0 = any free port, printed in the "
        "ready line)",
    )
    p.add_argument(
        "--out",
        type=_out,
        action="append",
        default=[],
        metavar="udp:HOST:PORT",
        help="also stream to HOST:PORT (repeatable), e.g. a ground station on udp:127.0.0.1:14550",
    )
    p.add_argument(
        "--home",
        type=_home,
        default=None,
        metavar="LAT,LON,ALT",
        help="home, the start location on the ground: degrees, degrees, metres AMSL (default "
        "-35.363261,149.165230,584); the EKF origin is set near it (see --origin-offset)",
    )
    p.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        default="ardupilot",
        help="the autopilot personality: ArduCopter (default) or PX4 as measured on PX4 SITL with SIH "
        "(HEARTBEAT autopilot 12, PX4's modes and OFFBOARD rules, the onboard link's streams from boot; "
        "docs/sitl.md); default home then PX4's, 47.3977379,8.5455963,489",
    )
    p.add_argument(
        "--seed", type=_seed, default=0, help="seed of the drawn vehicle and of the gusts (default 0)"
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--uncertainty",
        dest="uncertainty",
        action="store_true",
        help="draw the vehicle (J, k_f, k_t) from the paper's Table 1 with --seed",
    )
    g.add_argument(
        "--nominal",
        dest="uncertainty",
        action="store_false",
        help="the nominal vehicle, midpoint of Table 1 (default)",
    )
    p.add_argument(
        "--wind",
        type=_wind,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="constant wind force in newtons, NED (default 0,0,0)",
    )
    g2 = p.add_mutually_exclusive_group()
    g2.add_argument(
        "--gusts",
        dest="gusts",
        action="store_true",
        help="add the paper's Gaussian force N(0, diag(0.1^2, 0.1^2, 0.07^2)) N",
    )
    g2.add_argument("--no-gusts", dest="gusts", action="store_false", help="no random force (default)")
    p.add_argument(
        "--obstacles",
        type=Path,
        default=None,
        metavar="FILE",
        help="obstacle YAML: report (STATUSTEXT, stdout, log) when the true position enters one; local "
        "NED coordinates in it are taken around home (--home), not around the EKF origin",
    )
    p.add_argument(
        "--mission",
        type=Path,
        default=None,
        metavar="FILE",
        help="preload the vehicle's mission storage with a Mission Planner file (QGC WPL 110; what "
        "mavguide's mission loader reads): a ground station downloads its rows, item 0 being the "
        "vehicle's home",
    )
    p.add_argument(
        "--fence",
        type=Path,
        default=None,
        metavar="FILE",
        help="preload the fence storage with a Mission Planner fence file in QGC WPL 110 (rows 5001-5004, "
        "5000; 5100 rows go to the rally points); legacy 'lat lon' fence files are refused",
    )
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        metavar="FILE",
        help="ground-truth log: FILE.npz (numpy) or any other name for CSV; positions are NED around home "
        "(ground at D = 0), LOCAL_POSITION_NED = that - the EKF origin offset (in the log's meta)",
    )
    p.add_argument(
        "--speedup",
        type=_speedup,
        default=1.0,
        metavar="K",
        help="simulated time runs K times faster than wall time (default 1)",
    )
    p.add_argument(
        "--attitude-gains",
        choices=("arducopter", "paper"),
        default="arducopter",
        help="inner attitude loop: ArduCopter-like (default) or the paper's Kp=20, Kd=8",
    )
    r = p.add_argument_group(
        "realism",
        "By default the SITL behaves as real ArduCopter SITL was measured to (docs/ardupilot-sitl.md). "
        "For fast tests and the demo: --quick-boot --stream-defaults (and, for the old idealised "
        "vehicle, --origin-offset 0,0,0 --heading 0 --no-yaw-reset --no-gcs-heartbeats "
        "--hover-param-exact --arming-delay 0 --param MOT_SPOOL_TIME=0 --drag 0.1).",
    )
    r.add_argument(
        "--quick-boot",
        action="store_true",
        help="collapse the boot timeline into 1.5 simulated s (EKF origin 0.8 s, pre-arm checks 1.0 s, "
        "position estimate 1.5 s) instead of the real 18.5 / 22 / 40 s",
    )
    r.add_argument(
        "--ekf-delay",
        type=_nonneg,
        default=None,
        metavar="S",
        help="EKF origin, pre-arm checks and position estimate all at S simulated seconds after boot "
        "(overrides the timeline and --quick-boot)",
    )
    r.add_argument(
        "--origin-offset",
        type=_offset,
        default=None,
        metavar="N,E,D",
        help="the EKF origin's position relative to home in metres NED (0,0,0 = origin at home); "
        "default: a noisy GPS fix drawn with --seed, 0.5-0.9 m away and up to 0.15 m higher "
        "(real SITL: 0.67 m east, 0.12 m south, 0.09 m up). LOCAL_POSITION_NED is relative to it",
    )
    r.add_argument(
        "--no-gps",
        action="store_true",
        help="indoor: position from an external navigation source (LOCAL_POSITION_NED around where the "
        "vehicle starts), no GPS, no EKF origin and no home until SET_GPS_GLOBAL_ORIGIN arrives; GUIDED, "
        "LOITER, RTL and BRAKE are refused until then, GUIDED_NOGPS, STABILIZE and LAND are not",
    )
    r.add_argument(
        "--stream-defaults",
        action="store_true",
        help="stream position, attitude, status ... at their default rates from boot (the old SITL); "
        "default: only HEARTBEAT until asked (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM), as ArduCopter",
    )
    r.add_argument(
        "--no-gcs-heartbeats",
        dest="gcs_heartbeats",
        action="store_false",
        help="do not forward the 1 Hz heartbeats of another ground station (system 255, component 190) "
        "that ArduPilot passes on by default",
    )
    r.add_argument(
        "--hover-param-exact",
        action="store_true",
        help="MOT_THST_HOVER equal to the true hover throttle (default: it reads 0.39 while the vehicle "
        "hovers at 0.369, as the real ArduCopter SITL does)",
    )
    r.add_argument(
        "--heading",
        type=_heading,
        default=None,
        metavar="DEG",
        help="initial heading in degrees (default -4.7, as measured; --autopilot px4: -0.1)",
    )
    r.add_argument(
        "--no-yaw-reset",
        dest="yaw_reset",
        action="store_false",
        help="no EKF yaw error before and no yaw step at the in-flight yaw alignment (default: a 1-3 deg "
        "error drawn with --seed, reset 3.5 s after arming)",
    )
    r.add_argument(
        "--arming-delay",
        type=_nonneg,
        default=2.0,
        metavar="S",
        help="motors held at zero for S s after arming (ArduCopter ARMING_DELAY_SEC, default 2); the "
        "spool-up that follows is the parameter MOT_SPOOL_TIME (0.5 s; --param MOT_SPOOL_TIME=0 for none)",
    )
    r.add_argument(
        "--drag",
        type=_drag,
        default=0.35,
        metavar="N_S_PER_M",
        help="0.35 (default): the vehicle fitted to the real ArduCopter SITL (ArduPilot SITL's inflow "
        "loss, momentum and body drag; docs/ardupilot-sitl.md); any other value: the Monte Carlo's "
        "paper vehicle (1 kg, hover 0.4) with that horizontal linear drag (0.1: the paper's)",
    )
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a parameter at boot, e.g. GUID_OPTIONS=8 (repeatable)",
    )
    p.add_argument(
        "--duration",
        type=_nonneg,
        default=None,
        metavar="S",
        help="stop after S simulated seconds (default: run until stopped)",
    )
    f = p.add_argument_group(
        "fault injection",
        "Schedules are in simulated seconds since start (so --speedup keeps them), latency and "
        "jitter in wall-clock ms (a property of the link). 'up' is to the vehicle, 'down' from it; "
        "the per-direction options override the two-way ones. Random draws use --fault-seed.",
    )
    for name, kind, conv, what in (
        ("loss", "PCT", _pct, "drop each datagram with this probability in %%"),
        ("latency", "MS", _ms, "delay each datagram by this many ms"),
        ("jitter", "MS", _ms, "add a delay drawn uniformly from -MS..+MS (clipped at 0; order is kept)"),
    ):
        f.add_argument(f"--{name}", type=conv, default=None, metavar=kind, help=f"{what}, both ways (0)")
        f.add_argument(f"--{name}-up", type=conv, default=None, metavar=kind, help="the same, to the vehicle")
        f.add_argument(f"--{name}-down", type=conv, default=None, metavar=kind, help="the same, from it")
    f.add_argument(
        "--duplicate",
        type=_pct,
        default=0.0,
        metavar="PCT",
        help="deliver this %% of datagrams twice, both ways (0)",
    )
    f.add_argument(
        "--reorder",
        type=_pct,
        default=0.0,
        metavar="PCT",
        help="hold this %% of datagrams back until after the next one of their peer, both ways (0)",
    )
    f.add_argument(
        "--blackout",
        type=_window,
        action="append",
        default=[],
        metavar="START,DURATION",
        help="drop every datagram both ways from START for DURATION simulated s (repeatable)",
    )
    f.add_argument(
        "--freeze-position",
        type=_window,
        action="append",
        default=[],
        metavar="START,DURATION",
        help="send no LOCAL_POSITION_NED from START for DURATION simulated s; the rest flows (repeatable)",
    )
    f.add_argument(
        "--position-jump",
        type=_jump,
        action="append",
        default=[],
        metavar="T,dN,dE,dD",
        help="from T on, the reported position is offset by dN,dE,dD m while the true vehicle does "
        "not move (an EKF reset after a GPS glitch); it persists, jumps add up (repeatable)",
    )
    f.add_argument(
        "--restart-at",
        type=_nonneg,
        action="append",
        default=[],
        metavar="T",
        help="reboot the autopilot at simulated T: time_boot_ms from 0, STABILIZE, disarmed (a vehicle "
        "in the air falls), parameters kept; the physics runs on (repeatable)",
    )
    f.add_argument(
        "--tcp-drop-at",
        type=_tcp_drop,
        action="append",
        default=[],
        metavar="T[,REFUSE_S]",
        help="at simulated T the vehicle closes the --tcp connection (a cable pulled); with REFUSE_S, "
        "new connections are refused for that many simulated s, else the next client is accepted at "
        "once (repeatable)",
    )
    f.add_argument("--fault-seed", type=_seed, default=0, metavar="N", help="seed of the fault draws (0)")
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing: FILE holds 32 raw bytes or 64 hex digits and must be private "
        "(chmod 600); every message sent is signed, and only correctly signed messages are obeyed "
        "(telemetry still goes to unsigned peers)",
    )
    p.set_defaults(uncertainty=False, gusts=False, gcs_heartbeats=True, yaw_reset=True)


def fault_config(args: argparse.Namespace) -> Any:
    """The :class:`sitl.faults.FaultConfig` of the parsed fault options."""
    from sitl.faults import DirectionFaults, FaultConfig

    def one(name: str, direction: str) -> float:
        v = getattr(args, f"{name}_{direction}")
        if v is None:
            v = getattr(args, name)
        return 0.0 if v is None else float(v)

    dirs = {
        d: DirectionFaults(
            loss_pct=one("loss", d),
            latency_ms=one("latency", d),
            jitter_ms=one("jitter", d),
            duplicate_pct=args.duplicate,
            reorder_pct=args.reorder,
        )
        for d in ("up", "down")
    }
    return FaultConfig(
        up=dirs["up"],
        down=dirs["down"],
        blackouts=tuple(args.blackout),
        freeze_position=tuple(args.freeze_position),
        position_jumps=tuple(args.position_jump),
        restarts_s=tuple(args.restart_at),
        tcp_drops=tuple(args.tcp_drop_at),
        seed=args.fault_seed,
    )


def _load_obstacles(path: Path, home: Any) -> list[Any]:
    """The obstacles of ``path`` WITHOUT their safety margins (the SITL reports true contact)."""
    try:
        from mavguide.files.geodesy import GeoPoint
        from mavguide.files.obstacles import load_obstacles
        from mavguide.guidance.polytope import Polytope
    except ImportError as e:
        raise ConfigError(f"{path}: reading obstacle files needs mavguide.files.obstacles ({e})") from None
    origin = GeoPoint(home.lat_deg, home.lon_deg, home.alt_m)
    out = []
    for o in load_obstacles(path, origin=origin):
        p = o.raw()
        out.append(p if p.name == o.name else Polytope(p.A, p.b, name=o.name))
    return out


def _load_store_files(args: argparse.Namespace) -> dict[str, Any]:
    """SitlConfig's mission_items / fence_items / rally_items from --mission and --fence;
    ConfigError with the file and the problem."""
    from sitl.mission_store import StoreFileError, fence_items_from_file, mission_items_from_file

    out: dict[str, Any] = {}
    try:
        if args.mission is not None:
            out["mission_items"] = tuple(mission_items_from_file(str(args.mission)))
        if args.fence is not None:
            fence, rally = fence_items_from_file(str(args.fence))
            out["fence_items"], out["rally_items"] = tuple(fence), tuple(rally)
    except StoreFileError as e:
        raise ConfigError(str(e)) from None
    return out


def run_sitl(args: argparse.Namespace) -> int:
    """The real-time SITL (the default command)."""
    from sitl.autopilot import px4_param_specs
    from sitl.groundtruth import LogError
    from sitl.link import SigningKeyError, load_signing_key
    from sitl.server import DEFAULT_HOME, PX4_HOME, Sitl, SitlConfig, fmt_info

    px4 = args.autopilot == "px4"
    home = args.home or (PX4_HOME if px4 else DEFAULT_HOME)
    if px4 and args.no_gps:
        print("mavguide-sitl: error: --no-gps is ArduCopter's (--autopilot ardupilot)", file=sys.stderr)
        return 2
    px4_names = set(px4_param_specs())
    wrong = sorted(n for n, _ in args.param if (n in px4_names) != px4)
    if wrong:
        print(f"mavguide-sitl: error: --param {', '.join(wrong)}: not a parameter of --autopilot "
              f"{args.autopilot}", file=sys.stderr)
        return 2
    if args.tcp_drop_at and args.tcp is None:
        print("mavguide-sitl: error: --tcp-drop-at needs --tcp HOST:PORT (it drops the TCP connection)",
              file=sys.stderr)
        return 2
    key = None
    if args.signing_key is not None:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as e:
            print(f"mavguide-sitl: error: {e}", file=sys.stderr)
            return 2
    faults = fault_config(args)
    try:
        obstacles = _load_obstacles(args.obstacles, home) if args.obstacles is not None else []
        stored = _load_store_files(args)
    except ConfigError as e:
        print(f"mavguide-sitl: error: {e}", file=sys.stderr)
        return 2
    cfg = SitlConfig(
        udp=args.udp,
        tcp=args.tcp,
        outs=list(args.out),
        home=home,
        seed=args.seed,
        uncertainty=args.uncertainty,
        wind_ned=args.wind,
        gusts=args.gusts,
        obstacles=obstacles,
        log_path=args.log,
        speedup=args.speedup,
        gains=args.attitude_gains,
        ekf_delay_s=args.ekf_delay,
        quick_boot=args.quick_boot,
        origin_offset_ned=args.origin_offset,
        stream_defaults=args.stream_defaults,
        gcs_heartbeats=args.gcs_heartbeats,
        hover_param_exact=args.hover_param_exact,
        heading_deg=args.heading,
        yaw_reset=args.yaw_reset,
        arming_delay_s=args.arming_delay,
        drag_n_per_mps=args.drag,
        params=dict(args.param),
        faults=faults,
        signing_key=key,
        no_gps=args.no_gps,
        autopilot=args.autopilot,
        **stored,
    )
    try:
        sitl = Sitl(cfg)
    except LogError as e:
        print(f"mavguide-sitl: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"mavguide-sitl: error: {e}", file=sys.stderr)
        return 1

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        sitl.stop()

    # SIGINT too, explicitly: a process started in the background of a non-interactive shell (nohup,
    # `cmd &` in a script, some CI runners) inherits SIGINT ignored, and Python then never raises
    # KeyboardInterrupt, so Ctrl-C / kill -INT would not stop it (seen in a fresh-clone .ci/run)
    old_term = signal.signal(signal.SIGTERM, _on_signal)
    old_int = signal.signal(signal.SIGINT, _on_signal)
    code = 0
    try:
        print(fmt_info(cfg, sitl.vehicle, sitl), flush=True)
        if faults.active:
            print(faults.describe(), flush=True)
        if obstacles:
            print(f"SITL obstacles: {len(obstacles)} from {args.obstacles}", flush=True)
        preloads = (("mission", "mission_items", args.mission), ("fence", "fence_items", args.fence))
        for what, field_name, path in preloads:
            if path is not None:
                print(f"SITL {what}: {len(stored[field_name])} items from {path}", flush=True)
        if args.log is not None:
            print(f"SITL ground-truth log: {args.log}", flush=True)
        outs = "".join(f", out {h}:{p}" for h, p in cfg.outs)
        tcp = f", tcp {cfg.tcp[0]}:{sitl.link.tcp_port}" if cfg.tcp is not None else ""
        print(f"SITL ready: udp {cfg.udp[0]}:{sitl.port}{tcp}{outs}", flush=True)
        sitl.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
        try:
            sitl.close()
        except LogError as e:
            print(f"mavguide-sitl: error: {e}", file=sys.stderr)
            code = 1
        summary = sitl.fault_summary()
        if summary:
            print(f"SITL fault summary: {summary}", flush=True)
        print(f"SITL stopped at t = {sitl.t_s:.2f} s simulated", flush=True)
    return code


def _montecarlo(argv: list[str]) -> int:
    name = argv[0]
    try:
        mod = importlib.import_module(MONTECARLO_MODULE)
    except ImportError as e:
        print(
            f"mavguide-sitl: error: '{name}' needs the module {MONTECARLO_MODULE}, which cannot be imported "
            f"({e})",
            file=sys.stderr,
        )
        return 2
    parser = argparse.ArgumentParser(prog="mavguide-sitl")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    table = getattr(mod, "SUBCOMMANDS", None)
    if isinstance(table, dict) and name in table:
        add, fn, help_ = table[name]
        sp = sub.add_parser(name, help=help_, description=help_)
        add(sp)
    elif hasattr(mod, "add_arguments") and hasattr(mod, "main"):
        sp = sub.add_parser(name)
        add, fn = mod.add_arguments, mod.main
        add(sp)
    else:
        print(f"mavguide-sitl: error: {MONTECARLO_MODULE} does not provide '{name}'", file=sys.stderr)
        return 2
    return parse_and_run(parser, sp, argv, fn)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["fidelity"]:  # sitl.fidelity: our SITL beside the real ArduCopter SITL
        return int(importlib.import_module("sitl.fidelity").cli(argv[1:]))
    if argv and argv[0] in MONTECARLO_SUBCOMMANDS:
        return _montecarlo(argv)
    doc = __doc__ or ""
    parser = argparse.ArgumentParser(
        prog="mavguide-sitl",
        description=doc.splitlines()[0],
        epilog="subcommands: " + ", ".join((*MONTECARLO_SUBCOMMANDS, "fidelity"))
        + " (see mavguide-sitl SUBCOMMAND --help)",
    )
    add_arguments(parser)
    args = parser.parse_args(fix_negative_values(argv, NEGATIVE_VALUE_OPTIONS))
    return run_sitl(args)


if __name__ == "__main__":
    sys.exit(main())
