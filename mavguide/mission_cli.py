"""``mavguide mission download CONNECTION -o FILE [--fence-out FILE] [--timeout S]``.

Connects with pymavlink (as the service: system 1, component 191 unless told otherwise), waits for
the vehicle's heartbeat, downloads its mission (mission_type 0, item 0 = ArduPilot's home) and its
fence (mission_type 1) with :mod:`mavguide.service.mission_protocol`, and writes what the vehicle
holds as a Mission Planner QGC WPL 110 file (:func:`mavguide.files.vehicle_items.items_to_wpl`: the
same plan always gives the same bytes, so two downloads can be diffed) and, with ``--fence-out``,
the fence as a Mission Planner fence file. Each file is written atomically (a temporary file in the
same folder, then renamed): on any failure, Ctrl-C included, nothing is half-written and an
existing file is left as it was. Progress goes to stderr, one line per file written to stdout.

Exit codes: 0 written; 1 the vehicle refused (MISSION_ACK error) or sent values that cannot be
written; 2 bad arguments, the connection cannot be opened or an output cannot be written; 3 no
heartbeat from the vehicle; 4 the vehicle stopped answering or the download did not finish in
time; 130 interrupted.

The autopilot is the heartbeat's (HEARTBEAT.autopilot): PX4 (12) keeps no home item in its mission
(item 0 is the first waypoint), so the vehicle's HOME_POSITION is put in front as item 0, the home row
(:func:`mavguide.files.vehicle_items.with_home_item`, as the service does), and said; without a
HOME_POSITION a PX4 mission is not written (exit 4). Any other autopilot is read as ArduPilot.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_NO_HEARTBEAT, EXIT_TIMEOUT = 0, 1, 2, 3, 4
HEARTBEAT_PERIOD_S = 1.0      # ours, while waiting (a udpout peer learns our address from it)
DEFAULT_TIMEOUT_S = 30.0
HOME_WAIT_S = 30.0            # at most this long for the vehicle's home before downloading


class CliError(Exception):
    """One line for the user and the exit code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def _link_default(name: str) -> int:
    from mavguide.service.config import LinkConfig

    return int(LinkConfig.model_fields[name].default)


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="mission_command", metavar="ACTION")
    sub.required = True
    d = sub.add_parser("download", help="write the mission (and fence) the vehicle holds as files",
                       description="Download the mission and the fence the vehicle holds and write them as "
                                   "Mission Planner files (atomically, byte-stable).")
    d.add_argument("connection", metavar="CONNECTION",
                   help="pymavlink connection string: udpout:HOST:PORT, udpin:ADDR:PORT, tcp:HOST:PORT, "
                        "/dev/ttyACM0 ...")
    d.add_argument("-o", "--out", required=True, metavar="FILE",
                   help="the mission file to write (.waypoints)")
    d.add_argument("--fence-out", metavar="FILE", help="write the vehicle's fence here (when it has one)")
    d.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                   help=f"wait at most S s for the vehicle's heartbeat, and S s for each download "
                        f"(default {DEFAULT_TIMEOUT_S:g})")
    d.add_argument("--baud", type=int, default=115200, help="serial baud rate (serial devices only)")
    d.add_argument("--system-id", type=int, default=_link_default("system_id"),
                   help="our MAVLink system id (default: the service's)")
    d.add_argument("--component-id", type=int, default=_link_default("component_id"),
                   help="our component id (default: the service's, 191 = onboard computer)")
    d.add_argument("--target-system", type=int, default=_link_default("target_system"),
                   help="the vehicle's system id")


def _err(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    try:
        return download(args)
    except CliError as e:
        _err(f"mavguide mission download: {e}")
        return e.code


def _check_writable(path: Path, what: str) -> None:
    """Refuse before connecting what cannot be written: a folder, a missing or read-only folder."""
    if path.is_dir():
        raise CliError(f"cannot write the {what} to {path}: it is a directory", EXIT_USAGE)
    parent = path.parent
    if not parent.is_dir():
        raise CliError(f"cannot write the {what} to {path}: no folder {parent}", EXIT_USAGE)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise CliError(f"cannot write the {what} to {path}: folder {parent} is not writable", EXIT_USAGE)


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, flush it to disk, rename it over ``path``.
    Whatever happens (an OSError, Ctrl-C) the temporary file is removed and ``path`` is untouched."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def wait_home(conn: Any, target_system: int, timeout_s: float,
              clock: Callable[[], float] = time.monotonic,
              out: Callable[[str], None] | None = None) -> tuple[float, float, float] | None:
    """Ask for HOME_POSITION (MAV_CMD_REQUEST_MESSAGE, again every second) until it comes or
    ``timeout_s`` passes: a booting ArduCopter has no home for its first seconds (20 s of vehicle time
    on the real SITL), and its mission's item 0 is the home (docs/ardupilot-sitl.md); a PX4 mission's
    home row is this home. Returns (degrees, degrees, m AMSL), None when none came. When none came
    within 2 s, ``out`` is told once that it is waiting, and for how long at most."""
    from pymavlink import mavutil

    ml = mavutil.mavlink
    start = clock()
    asked = -math.inf
    said = False
    while clock() - start < timeout_s:
        if out is not None and not said and clock() - start >= 2.0:
            said = True
            out(f"vehicle {target_system} has sent no home (HOME_POSITION) yet: waiting for it, at most "
                f"{timeout_s:g} s")
        if clock() - asked >= 1.0:
            with contextlib.suppress(OSError):
                conn.mav.command_long_send(target_system, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                                           ml.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
            asked = clock()
        m = conn.recv_match(type="HOME_POSITION", blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == target_system and (m.latitude or m.longitude):
            return (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
    return None


def wait_heartbeat(conn: Any, target_system: int, timeout_s: float, out: Callable[[str], None],
                   clock: Callable[[], float] = time.monotonic) -> Any:
    """The vehicle's autopilot heartbeat (component 1, not a ground station's); CliError after
    ``timeout_s``."""
    from pymavlink import mavutil

    ml = mavutil.mavlink
    start = clock()
    next_hb = start
    next_note = start + 5.0
    while True:
        now = clock()
        if now - start >= timeout_s:
            raise CliError(f"no heartbeat from vehicle {target_system} within {timeout_s:g} s: is it on, "
                           f"and is the connection string right?", EXIT_NO_HEARTBEAT)
        if now >= next_hb:
            with contextlib.suppress(OSError):
                conn.mav.heartbeat_send(ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0,
                                        ml.MAV_STATE_ACTIVE)
            next_hb = now + HEARTBEAT_PERIOD_S
        if now >= next_note:
            out(f"still waiting for the vehicle's heartbeat ({now - start:.0f} s)")
            next_note = now + 5.0
        wait = max(0.0, min(next_hb, next_note, start + timeout_s) - clock())
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=wait)
        if (hb is not None and hb.get_srcSystem() == target_system and hb.get_srcComponent() == 1
                and hb.autopilot != ml.MAV_AUTOPILOT_INVALID):
            return hb


def fetch_vehicle_plan(connection: str, *, baud: int, system_id: int, component_id: int,
                       target_system: int, timeout_s: float, need_fence: bool,
                       out: Callable[[str], None] = _err) -> tuple[Any, str]:
    """Connect, wait for the vehicle's heartbeat and download its mission and fence (blocking).

    Returns (VehicleMission, a note when there is no fence to have: unsupported or not downloadable);
    raises CliError (exit code and one line). ``need_fence``: a fence that cannot be downloaded is an
    error rather than a note. A PX4 vehicle's mission (HEARTBEAT.autopilot 12) gets its HOME_POSITION
    in front as item 0 (module docstring). Shared by ``mission download`` and ``check --vehicle``."""
    os.environ.setdefault("MAVLINK20", "1")    # mission_type (fences) needs MAVLink 2
    from pymavlink import mavutil

    from mavguide.files.vehicle_items import (
        MISSION_TYPE_FENCE,
        MISSION_TYPE_MISSION,
        VehicleItem,
        VehicleMission,
        with_home_item,
    )
    from mavguide.service.mission_protocol import (
        MAV_MISSION_UNSUPPORTED,
        DownloadTimeouts,
        MissionDownloadError,
        download_mission_blocking,
    )

    try:
        conn = mavutil.mavlink_connection(connection, baud=baud, source_system=system_id,
                                          source_component=component_id, dialect="ardupilotmega")
    except ModuleNotFoundError as e:   # a serial device without pyserial
        raise CliError(f"cannot open {connection!r}: serial links need pyserial ({e.name} is not "
                       "installed): pip install 'mavguide[serial]'", EXIT_USAGE) from None
    except Exception as e:  # pymavlink raises many types for a bad string or device
        raise CliError(f"cannot open {connection!r}: {e}", EXIT_USAGE) from None
    try:
        out(f"waiting for the heartbeat of vehicle {target_system} on {connection} ...")
        hb = wait_heartbeat(conn, target_system, timeout_s, out)
        px4 = hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        home = wait_home(conn, target_system, min(timeout_s, HOME_WAIT_S), out=out)
        if home is None and px4:
            raise CliError(f"PX4: the mission has no home item and the vehicle sent no home (HOME_POSITION) "
                           f"within {min(timeout_s, HOME_WAIT_S):g} s to put as its home row: wait for "
                           "its position fix and try again", EXIT_TIMEOUT)
        if home is None:
            out(f"the vehicle has no home yet (no HOME_POSITION within {min(timeout_s, HOME_WAIT_S):g} s): "
                "its item 0 will be at latitude 0, longitude 0")
        out(f"vehicle {target_system} is there; downloading its mission")
        timeouts = DownloadTimeouts(total_s=timeout_s)

        def progress(kind: str) -> Callable[[int, int], None]:
            def report(n: int, count: int) -> None:
                step = max(1, count // 10)
                if n == 0:
                    out(f"{kind}: {count} items on the vehicle")
                elif n == count or n % step == 0:
                    out(f"{kind}: {n}/{count} items")
            return report

        def fetch(mission_type: int, kind: str) -> tuple[VehicleItem, ...]:
            return download_mission_blocking(conn, mission_type, target_system=target_system,
                                             target_component=1, timeouts=timeouts, progress=progress(kind))

        def failed(e: MissionDownloadError) -> CliError:
            return CliError(str(e), EXIT_REFUSED if e.failure.kind == "refused" else EXIT_TIMEOUT)

        try:
            items = fetch(MISSION_TYPE_MISSION, "mission")
        except MissionDownloadError as e:
            raise failed(e) from None
        fence_items: tuple[VehicleItem, ...] = ()
        fence_note = ""
        try:
            fence_items = fetch(MISSION_TYPE_FENCE, "fence")
        except MissionDownloadError as e:
            unsupported = e.failure.kind == "refused" and e.failure.result == MAV_MISSION_UNSUPPORTED
            if need_fence and not unsupported:
                raise failed(e) from None
            fence_note = ("the vehicle keeps no fence it can send (MAV_MISSION_UNSUPPORTED)" if unsupported
                          else f"the fence could not be downloaded: {e}")
    finally:
        conn.close()
    plan = VehicleMission(items, fence_items)
    if px4 and home is not None:
        out(f"PX4: the mission has no home item; home row from HOME_POSITION ({home[0]:.7f}, {home[1]:.7f}, "
            f"{home[2]:.3f} m AMSL)")
        plan = with_home_item(plan, home)
    return plan, fence_note


def download(args: argparse.Namespace) -> int:
    from mavguide.files.mission import MissionError, parse_mission
    from mavguide.files.vehicle_items import (
        MISSION_TYPE_FENCE,
        MISSION_TYPE_MISSION,
        items_to_wpl,
        mission_from_vehicle,
        vehicle_label,
    )

    if not args.timeout > 0:
        raise CliError(f"--timeout must be > 0, got {args.timeout:g}", EXIT_USAGE)
    out_path = Path(args.out)
    fence_path = Path(args.fence_out) if args.fence_out else None
    _check_writable(out_path, "mission")
    if fence_path is not None:
        _check_writable(fence_path, "fence")
        if fence_path.resolve() == out_path.resolve():
            raise CliError("-o and --fence-out name the same file", EXIT_USAGE)
    plan, fence_note = fetch_vehicle_plan(
        args.connection, baud=args.baud, system_id=args.system_id, component_id=args.component_id,
        target_system=args.target_system, timeout_s=args.timeout, need_fence=fence_path is not None)
    items, fence_items = plan.items, plan.fence_items
    label = vehicle_label(args.connection, MISSION_TYPE_MISSION)
    try:
        text = items_to_wpl(items, MISSION_TYPE_MISSION, label)
        mission = mission_from_vehicle(items, label)
        fence_text = items_to_wpl(fence_items, MISSION_TYPE_FENCE,
                                  vehicle_label(args.connection, MISSION_TYPE_FENCE)) if fence_items else None
        if fence_text is not None:
            parse_mission(fence_text, vehicle_label(args.connection, MISSION_TYPE_FENCE))
    except MissionError as e:
        raise CliError(f"the vehicle sent items that cannot be written (nothing written):\n{e}",
                       EXIT_REFUSED) from None
    for w in mission.warnings:
        _err(f"warning: {label}:{w.line}: {w.message}" if w.line else f"warning: {label}: {w.message}")

    try:
        write_atomically(out_path, text)
        home = "home + " if mission.home is not None else ""
        print(f"wrote {out_path}: {home}{len(mission.items)} items (plan {plan.digest[:12]})", flush=True)
        if fence_text is not None and fence_path is not None:
            write_atomically(fence_path, fence_text)
            print(f"wrote {fence_path}: {len(fence_items)} fence items", flush=True)
    except OSError as e:
        raise CliError(f"cannot write: {e.strerror or e} ({e.filename or out_path})", EXIT_USAGE) from None
    if fence_note:
        _err(f"no fence: {fence_note}")
    elif not fence_items:
        kept = f" ({fence_path} not written)" if fence_path is not None else ""
        _err(f"the vehicle has no fence{kept}")
    elif fence_path is None:
        _err(f"the vehicle also holds a fence of {len(fence_items)} items: give --fence-out FILE to save it")
    return EXIT_OK
