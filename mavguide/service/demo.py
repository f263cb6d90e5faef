"""``mavguide demo``: start the bundled SITL on loopback and fly the bundled paper mission.

The SITL runs as a separate process (``python -m sitl``) on free 127.0.0.1 ports and is talked to
over UDP as a real vehicle would be; mavguide does not import it. The SITL is stopped on every
exit path. Exit 0 once the vehicle hovers at the last waypoint, 1 when the mission failed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import re
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np

from mavguide.config import ConfigError, GuidanceConfig
from mavguide.service.config import (
    BehaviourConfig,
    LinkConfig,
    LogConfig,
    MissionConfig,
    ServiceConfig,
    VehicleConfig,
)
from mavguide.service.controller import EXIT_OK, EXIT_REFUSED, Service, latency_summary
from mavguide.service.flightlog import Opener
from mavguide.service.run import run_service

SITL_READY = "SITL ready"
#: where the bundled missions are placed (their home row): ArduPilot SITL's home, the SITL's default;
#: the PX4 personality's own default home is PX4 SITL's, so the demo gives it this one
BUNDLED_HOME = "-35.363261,149.165230,584"


def bounded_number(lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: a finite number in (lo, hi]; otherwise a one-line usage error (exit 2)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(v) and lo < v <= hi):
            raise argparse.ArgumentTypeError(f"{text}: must be above {lo:g} and at most {hi:g}")
        return v

    return parse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gcs", metavar="udp:HOST:PORT", help="also send the vehicle's telemetry to a GCS there")
    # at most the service's link.time_scale limit
    p.add_argument("--speedup", type=bounded_number(0.0, 100.0), default=5.0,
                   help="simulation speed-up (default 5, at most 100)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: ./mavguide-demo-<time>)")
    p.add_argument("--timeout", type=bounded_number(0.0, 1e6), default=180.0,
                   help="give up after this many vehicle seconds")
    p.add_argument("--mission", metavar="FILE", help="another mission file (default: the bundled paper one)")
    p.add_argument("--obstacles", metavar="FILE", help="another obstacle file (default: the bundled one)")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                   help="the SITL's autopilot personality: ArduCopter (default) or PX4 in OFFBOARD "
                   "(docs/px4.md)")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now (bind port 0 and ask)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bundled(name: str) -> Path:
    try:
        from mavguide.files import bundled_path

        return Path(bundled_path(name))
    except ImportError:
        import mavguide.missions as m

        return Path(m.__file__).parent / name


class Sitl:
    """The SITL subprocess: started, waited for, drained to a log file, always stopped."""

    def __init__(self, args: list[str], log_path: Path, nice: int = 0) -> None:
        self.args = args
        self.nice = nice
        self.log_path = log_path
        self.proc: asyncio.subprocess.Process | None = None
        self._drain: asyncio.Task[None] | None = None
        self.lines: list[str] = []
        self.port: int | None = None

    async def start(self, timeout_s: float = 30.0) -> None:
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl", *self.args, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT, stdin=asyncio.subprocess.DEVNULL,
            preexec_fn=(lambda: os.nice(self.nice)) if self.nice else None)
        ready = asyncio.get_running_loop().create_future()
        self._drain = asyncio.create_task(self._read(ready))
        try:
            await asyncio.wait_for(asyncio.shield(ready), timeout_s)
        except TimeoutError:
            raise RuntimeError(f"the SITL did not start within {timeout_s:.0f} s; its output is in "
                               f"{self.log_path}") from None
        if not ready.result():
            raise RuntimeError(f"the SITL exited at start; its output is in {self.log_path}")

    async def _read(self, ready: asyncio.Future[bool]) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        with open(self.log_path, "w", encoding="utf-8") as f:
            while True:
                raw = await self.proc.stdout.readline()
                if not raw:
                    break
                line = raw.decode("utf-8", "replace").rstrip()
                self.lines.append(line)
                f.write(line + "\n")
                f.flush()
                if SITL_READY in line and not ready.done():
                    m = re.search(r"udp [0-9.]+:(\d+)", line)
                    self.port = int(m.group(1)) if m else None
                    ready.set_result(self.port is not None)
        if not ready.done():
            ready.set_result(False)

    async def stop(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.terminate()
            try:
                await asyncio.wait_for(self.proc.wait(), 5.0)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.kill()
                await self.proc.wait()
        if self._drain is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._drain, 2.0)


def demo_config(port: int, out: Path, speedup: float, mission: Path, obstacles: Path | None,
                autopilot: Literal["ardupilot", "px4"] = "ardupilot") -> ServiceConfig:
    px4 = autopilot == "px4"
    return ServiceConfig(
        link=LinkConfig(connection=f"udpout:127.0.0.1:{port}", time_scale=speedup),
        mission=MissionConfig(file=str(mission), obstacles=str(obstacles) if obstacles else None),
        guidance=GuidanceConfig(profile="recommended"),    # what users fly (docs/guidance.md)
        # PX4 has no GUID_OPTIONS (thrust is always thrust in OFFBOARD)
        vehicle=VehicleConfig(autopilot=autopilot),
        behaviour=BehaviourConfig(set_guid_options=not px4, exit_when_hovering_s=2.0, end="hover"),
        log=LogConfig(directory=str(out)),
        base_dir=str(out),
    )


async def fly(make_cfg: Callable[[int], ServiceConfig], sitl_args: list[str], out: Path,
              timeout_vehicle_s: float, printer: Callable[[str], None] = print,
              stop_after_steps: int | None = None, sitl_nice: int = 0,
              log_opener: Opener = open) -> tuple[int, Service | None]:
    """Start the SITL (on a free port it picks), fly with the service, stop the SITL.

    ``make_cfg(port)`` builds the service configuration once the SITL's port is known; with
    ``stop_after_steps`` the service is stopped (as by SIGTERM) after that many guidance steps;
    ``sitl_nice`` lowers the SITL's priority and ``log_opener`` opens the log files (both for
    ``mavguide latency``).
    Returns (exit code, service)."""
    sitl = Sitl(["--udp", "127.0.0.1:0", *sitl_args], out / "sitl.log", nice=sitl_nice)
    service: Service | None = None
    stopper: asyncio.Task[None] | None = None
    try:
        await sitl.start()
        assert sitl.port is not None
        printer(f"SITL started on udp 127.0.0.1:{sitl.port} (log: {sitl.log_path})")
        cfg = make_cfg(sitl.port)
        # the vehicle's own boot counts too: a real ArduCopter (and the SITL by default) sends its
        # position only once its EKF uses GPS, ~40 vehicle seconds after boot
        service = Service(cfg, out=printer, startup_timeout_s=30.0 + 60.0 / cfg.link.time_scale,
                          log_opener=log_opener)
        task = asyncio.create_task(run_service(service))
        if stop_after_steps is not None:   # kept (the loop holds tasks weakly) and ended below
            stopper = asyncio.create_task(_stop_after(service, task, stop_after_steps))
        wall_limit = timeout_vehicle_s / cfg.link.time_scale + 30.0
        try:
            code = await asyncio.wait_for(asyncio.shield(task), wall_limit)
        except TimeoutError:
            printer(f"ERROR: the mission did not finish within {timeout_vehicle_s:.0f} vehicle seconds")
            service.request_stop()
            await task
            code = EXIT_REFUSED
        return code, service
    finally:
        if stopper is not None:
            stopper.cancel()
            await asyncio.gather(stopper, return_exceptions=True)
        await sitl.stop()


async def _stop_after(service: Service, task: asyncio.Task[int], steps: int) -> None:
    while not task.done() and service.steps < steps:
        await asyncio.sleep(0.05)
    service.request_stop()


def main(args: argparse.Namespace) -> int:
    default_out = Path.cwd() / time.strftime("mavguide-demo-%Y%m%d-%H%M%S")
    out = (Path(args.out) if args.out else default_out).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"error: cannot create the output folder {out}: {e.strerror}", file=sys.stderr)
        return 2
    mission = (Path(args.mission) if args.mission else bundled("paper.waypoints")).resolve()
    obstacles = Path(args.obstacles).resolve() if args.obstacles else (None if args.mission else bundled(
        "paper-obstacles.yaml"))
    for p in (mission, obstacles):
        if p is not None and not p.is_file():
            print(f"error: {p}: file not found", file=sys.stderr)
            return 2
    sitl_args = ["--speedup", f"{args.speedup:g}", "--log", str(out / "sitl-truth.csv")]
    if args.autopilot == "px4":
        sitl_args += ["--autopilot", "px4", "--home", BUNDLED_HOME]
    if obstacles is not None:
        sitl_args += ["--obstacles", str(obstacles)]
    if args.gcs:
        sitl_args += ["--out", args.gcs]
    print(f"mavguide demo: output in {out}")
    gcs = f", telemetry to {args.gcs}" if args.gcs else ""
    on = " on PX4 (the SITL's PX4 personality, OFFBOARD)" if args.autopilot == "px4" else ""
    print(f"flying {mission.name}{on} at speed-up {args.speedup:g}{gcs}")
    t0 = time.monotonic()
    try:
        code, service = asyncio.run(fly(
            lambda port: demo_config(port, out, args.speedup, mission, obstacles, args.autopilot),
            sitl_args, out, args.timeout))
    except (RuntimeError, ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if service is None:
        return 1
    lat = latency_summary(service.latencies_s)
    print(f"{service.steps} guidance steps in {time.monotonic() - t0:.1f} s; latency median "
          f"{lat['median_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms")
    if service.folder is not None and service.setup is not None:
        print(f"flight log: {service.folder / 'flight.csv'}")
        png = plot_flight(service, out / "flight.png")
        if png is not None:
            print(f"plot: {png}")
    print("mission complete: hovering at the last waypoint" if code == EXIT_OK else "mission FAILED")
    return EXIT_OK if code == EXIT_OK else 1


def _hull_2d(pts: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points (monotone chain), counter-clockwise."""
    p = sorted({(round(float(a), 9), round(float(b), 9)) for a, b in pts})
    if len(p) < 3:
        return np.array(p)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for q in p:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list[tuple[float, float]] = []
    for q in reversed(p):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def plot_flight(service: Service, path: Path) -> Path | None:
    """Top view (N horizontal, E vertical, as the paper's figures) of the flight; None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from mavguide.service.flightlog import read_flight_csv

    assert service.folder is not None and service.setup is not None
    try:
        log = read_flight_csv(service.folder / "flight.csv")
    except (OSError, IndexError, ValueError):
        return None
    fig, ax = plt.subplots(figsize=(6, 6))
    for ob in service.setup.obstacles:
        h = _hull_2d(np.asarray(ob.vertices)[:, :2])
        if len(h) >= 3:
            ax.fill(h[:, 0], h[:, 1], color="tab:green", alpha=0.5)
    w = service.setup.waypoints_ned
    ax.plot(w[:, 0], w[:, 1], "r--", lw=1, label="waypoints")
    ax.plot(w[:, 0], w[:, 1], "k*")
    if len(log.get("p_n", [])):
        ax.plot(log["p_n"], log["p_e"], "b-", lw=1.5, label="flight")
    ax.set_xlabel("N (m)")
    ax.set_ylabel("E (m)")
    ax.set_aspect("equal")
    ax.legend()
    ax.set_title("mavguide demo (top view)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
