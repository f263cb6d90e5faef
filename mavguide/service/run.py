"""``mavguide run --config FILE``: the daemon (one mission per run; systemd restarts it on failure).

Exit codes: 0 mission over (or SIGTERM handled), 1 refused / mission failed, 2 bad configuration,
3 internal error (after commanding the failsafe mode).
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

from mavguide.config import ConfigError
from mavguide.service.config import ServiceConfig, load_service_config
from mavguide.service.controller import EXIT_CONFIG, Service, journal_printer


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, metavar="FILE", help="service configuration (YAML)")
    p.add_argument("--check-config", action="store_true", help="validate the configuration and exit")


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
        cfg: ServiceConfig = load_service_config(args.config)
    except ConfigError as e:
        for line in str(e).splitlines():
            print(f"error: {line}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check_config:
        out(f"{args.config}: configuration OK")
        return 0
    return asyncio.run(run_service(Service(cfg, out=out)))
