"""``mavguide run``: the daemon (one mission per run; systemd restarts it on failure).

Its configuration is the YAML file of ``--config`` (paths in it relative to its folder), built-in
defaults without one, and on top of either the command line's ``--connect``, ``--mission``,
``--obstacles`` and ``--fence`` (paths relative to the current directory)::

    mavguide run --connect udpout:127.0.0.1:5760 --mission m.waypoints

Exit codes: 0 mission over (or SIGTERM handled), 1 refused / mission failed, 2 bad configuration,
3 internal error (after commanding the failsafe mode).
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from mavguide.config import ConfigError
from mavguide.service.config import LinkConfig, MissionConfig, ServiceConfig, load_service_config
from mavguide.service.controller import EXIT_CONFIG, Service, journal_printer

# option -> the mission setting it replaces (a file path)
FILE_OPTIONS = {"--mission": "file", "--obstacles": "obstacles", "--fence": "fence"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE",
                   help="service configuration (YAML); without it: built-in defaults and the options below")
    p.add_argument("--connect", metavar="CONNECTION",
                   help="pymavlink connection string, e.g. udpout:127.0.0.1:5760 or /dev/ttyACM0 "
                   "(replaces link.connection)")
    p.add_argument("--mission", metavar="FILE",
                   help="Mission Planner waypoint file (replaces mission.file; needed without --config)")
    p.add_argument("--obstacles", metavar="FILE", help="obstacle YAML file (replaces mission.obstacles)")
    p.add_argument("--fence", metavar="FILE", help="Mission Planner fence file (replaces mission.fence)")
    p.add_argument("--from-vehicle", action="store_true",
                   help="fly the mission and fence the vehicle holds (mission.source: vehicle): a ground "
                   "station uploaded them; downloaded before taking control")
    p.add_argument("--check-config", action="store_true",
                   help="validate the configuration (file and options) and exit")


def _option_error(option: str, err: ValidationError) -> ConfigError:
    """A ValidationError of one option's value, as ``--option: message`` (pydantic's 'Value error, ' cut)."""
    msgs = [str(e["msg"]).removeprefix("Value error, ") for e in err.errors()]
    return ConfigError(f"{option}: {'; '.join(msgs)}")


def _file_option(option: str, value: str) -> str:
    """The absolute path of a file option (relative to the current directory), or ConfigError."""
    try:
        p = Path(value).expanduser().absolute()
        ok = value.strip() != "" and p.is_file()
    except (RuntimeError, ValueError, OSError):  # "~nobody/x", embedded NUL, name too long
        raise ConfigError(f"{option}: not a usable path: {value!r}") from None
    if not ok:
        what = "is a directory, not a file" if value.strip() and p.is_dir() else "file not found"
        raise ConfigError(f"{option}: {what}: {p if value.strip() else repr(value)}")
    return str(p)


def build_config(args: argparse.Namespace) -> ServiceConfig:
    """The configuration of this run: file (or defaults), then the options; raises ConfigError whose
    message names the file and field, or the option."""
    mission: dict[str, Any] = {
        field: _file_option(option, getattr(args, option[2:]))
        for option, field in FILE_OPTIONS.items() if getattr(args, option[2:]) is not None
    }
    if getattr(args, "from_vehicle", False):
        if "file" in mission or "fence" in mission:
            raise ConfigError("--from-vehicle flies the vehicle's mission and fence: give no --mission or "
                              "--fence")
        mission = {**mission, "source": "vehicle", "file": None, "fence": None}
    if args.config is not None:
        cfg = load_service_config(args.config, overrides={"mission": mission} if mission else None)
    elif "file" not in mission:
        raise ConfigError("--mission: a mission file is needed (or --config FILE that names one, or "
                          "--from-vehicle)")
    else:
        try:
            cfg = ServiceConfig(mission=MissionConfig(**mission), base_dir=str(Path.cwd()))
        except ValidationError as e:  # not expected: the paths are checked above
            raise _option_error("--mission", e) from None
    if args.connect is not None:
        # checked with the rest of the link section (allow_all_interfaces may be set in the file)
        try:
            link = LinkConfig.model_validate({**cfg.link.model_dump(), "connection": args.connect})
        except ValidationError as e:
            raise _option_error("--connect", e) from None
        cfg = cfg.model_copy(update={"link": link})
    return cfg


async def run_service(service: Service) -> int:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, service.request_stop)
        except (NotImplementedError, RuntimeError):  # not the main thread
            pass
    try:
        return await service.run()
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.remove_signal_handler(sig)
            except (NotImplementedError, RuntimeError):
                pass


def main(args: argparse.Namespace) -> int:
    out = journal_printer()
    try:
        cfg: ServiceConfig = build_config(args)
    except ConfigError as e:
        for line in str(e).splitlines():
            print(f"error: {line}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check_config:
        given = [o for o in ("--connect", *FILE_OPTIONS) if getattr(args, o[2:]) is not None]
        where = args.config if args.config is not None else "built-in defaults"
        out(f"{where}{' with ' + ' '.join(given) if given else ''}: configuration OK")
        return 0
    return asyncio.run(run_service(Service(cfg, out=out)))
