"""The ``mavguide`` command: each subcommand lives in its own module, imported only when used.

A subcommand module provides ``add_arguments(parser)`` and ``main(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("mavguide.service.run", "run the guidance daemon against a flight controller"),
    "check": ("mavguide.files.check", "explain and check a mission (and obstacles) before flight"),
    "demo": ("mavguide.service.demo", "start the bundled SITL and fly the bundled paper mission"),
    "bench": ("mavguide.bench", "benchmark the guidance core and print JSON"),
    "latency": ("mavguide.service.latency", "time LOCAL_POSITION_NED in -> SET_ATTITUDE_TARGET out"),
    "mission": ("mavguide.mission_cli", "download the mission and fence a vehicle holds (mission download)"),
}


def fix_negative_values(argv: Sequence[str], options: Sequence[str]) -> list[str]:
    """Join ``--opt -35.3,149.1`` into ``--opt=-35.3,149.1`` so values starting with '-' work with a space."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a in options and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == "."):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def parse_and_run(
    parser: argparse.ArgumentParser,
    subparser: argparse.ArgumentParser,
    argv: Sequence[str],
    fn: Callable[[argparse.Namespace], int | None],
) -> int:
    """Parse ``argv`` (values starting with '-' allowed after the subcommand's options) and run ``fn``.

    Shared by ``mavguide`` and ``mavguide-sitl``; Ctrl-C gives exit 130 with one line, no traceback.
    """
    neg = [o for a in subparser._actions for o in a.option_strings if o.startswith("--")]
    args = parser.parse_args(fix_negative_values(argv, neg))
    try:
        return int(fn(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def version() -> str:
    """``mavguide X.Y.Z``: ``mavguide.__version__``, the one source of the package's version (pyproject.toml
    reads it), so it is right in a checkout that was never installed too."""
    from mavguide import __version__

    return f"mavguide {__version__}"


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="mavguide",
        description="MPC waypoint guidance with polytopic obstacle avoidance, flown over MAVLink.",
    )
    parser.add_argument("--version", action="version", version=version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    if argv and argv[0] in SUBCOMMANDS:
        # import only the module of the chosen subcommand (keeps `mavguide check` fast)
        name = argv[0]
        module = importlib.import_module(SUBCOMMANDS[name][0])
        p = sub.add_parser(name, help=SUBCOMMANDS[name][1], description=SUBCOMMANDS[name][1])
        module.add_arguments(p)
        return parse_and_run(parser, p, argv, module.main)
    for name, (_, help_) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_)
    parser.parse_args(argv)
    return 2


if __name__ == "__main__":
    sys.exit(main())
