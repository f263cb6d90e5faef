"""``mavguide latency [--json]``: time from receiving LOCAL_POSITION_NED to sending SET_ATTITUDE_TARGET.

Starts the bundled SITL at real-time speed on loopback, flies the bundled paper mission with the
real service for a number of guidance steps and reports the service's own measurement per step:
from the moment the datagram carrying the position sample is read to the return of the socket call
that sends the attitude target (the guidance step included), with the guidance step's share and the
time up to the send call. Target: median <= 1 ms.

``--slow-log-ms MS`` makes every write to the flight log and the tlog sleep MS milliseconds (a slow
SD card): the logs are written on their own thread (``mavguide.service.flightlog.LogWriter``), so
the control latency must not follow the disk; the result says how many log records were written,
still queued and dropped.

The SITL runs at a lower priority (nice 10): a real flight controller has its own processor, while
on a machine with few cores the simulator, woken by our datagram, would otherwise preempt the service
inside its ``sendto`` and its own work would be counted as ours.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any

from mavguide.service.config import ServiceConfig
from mavguide.service.controller import latency_summary
from mavguide.service.demo import bounded_number, bundled, demo_config, fly

TARGET_MEDIAN_MS = 1.0
SITL_NICE = 10


class SlowFile:
    """A log file whose every write (and flush) first sleeps: a slow disk, deliberately."""

    def __init__(self, f: IO[Any], delay_s: float) -> None:
        self._f, self.delay_s = f, delay_s

    def write(self, data: Any) -> int:
        time.sleep(self.delay_s)
        return int(self._f.write(data))

    def flush(self) -> None:
        time.sleep(self.delay_s)
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def slow_opener(delay_s: float) -> Any:
    def opener(*args: Any, **kw: Any) -> SlowFile:
        return SlowFile(open(*args, **kw), delay_s)  # noqa: SIM115  (closed by the log)

    return opener


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    p.add_argument("--steps", type=int, default=300, help="guidance steps to measure (default 300)")
    p.add_argument("--speedup", type=bounded_number(0.0, 100.0), default=1.0,
                   help="SITL speed-up (default 1: real time, at most 100)")
    p.add_argument("--verbose", action="store_true", help="show the service's output (on stderr)")
    p.add_argument("--slow-log-ms", type=bounded_number(-1e-9, 10_000.0), default=0.0, metavar="MS",
                   help="every log write sleeps MS ms (a slow disk: the latency must not follow it)")


def measure(steps: int, speedup: float = 1.0, quiet: bool = True,
            slow_log_ms: float = 0.0) -> dict[str, float | int | bool]:
    mission, obstacles = bundled("paper.waypoints"), bundled("paper-obstacles.yaml")
    obstacles_or_none = obstacles if obstacles.is_file() else None

    def say(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr)

    with tempfile.TemporaryDirectory(prefix="mavguide-latency-") as tmp:
        out = Path(tmp)
        sitl_args = ["--speedup", f"{speedup:g}", "--quick-boot"]   # the boot is not what is measured
        def make_cfg(port: int) -> ServiceConfig:
            return demo_config(port, out, speedup, mission, obstacles_or_none)

        opener = slow_opener(slow_log_ms / 1000.0) if slow_log_ms > 0 else open
        _, service = asyncio.run(fly(make_cfg, sitl_args, out, timeout_vehicle_s=steps * 0.1 + 120,
                                     printer=say, stop_after_steps=steps, sitl_nice=SITL_NICE,
                                     log_opener=opener))
    if service is None:
        raise RuntimeError("the SITL did not start")
    s = latency_summary(service.latencies_s)
    g = latency_summary(service.step_times_s)
    c = latency_summary(service.to_send_call_s)
    w = service.log_writer
    logs: dict[str, float | int | bool] = {"slow_log_ms": slow_log_ms}
    if w is not None:
        logs.update(log_records_written=w.written, log_records_queued=w.queued,
                    log_records_dropped=w.dropped_total)
    return {**s, **logs, "guidance_step_median_ms": g["median_ms"], "guidance_step_p99_ms": g["p99_ms"],
            "to_send_call_median_ms": c["median_ms"], "to_send_call_p99_ms": c["p99_ms"],
            "target_median_ms": TARGET_MEDIAN_MS, "ok": bool(s["median_ms"] <= TARGET_MEDIAN_MS),
            "speedup": speedup}


def main(args: argparse.Namespace) -> int:
    if args.steps < 10:
        print("error: --steps must be at least 10", file=sys.stderr)
        return 2
    if not args.json:
        print(f"measuring {args.steps} guidance steps against the SITL at speed-up {args.speedup:g} ...",
              file=sys.stderr)
    try:
        r = measure(args.steps, args.speedup, quiet=args.json or not args.verbose,
                    slow_log_ms=args.slow_log_ms)
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(r))
    else:
        print(f"LOCAL_POSITION_NED -> SET_ATTITUDE_TARGET over {r['samples']} steps: median "
              f"{r['median_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms "
              f"(target median <= {TARGET_MEDIAN_MS:g} ms: {'met' if r['ok'] else 'NOT met'}); of which "
              f"the guidance step: median {r['guidance_step_median_ms']:.3f} ms, "
              f"p99 {r['guidance_step_p99_ms']:.3f} ms; up to the send call (before packing and the "
              f"socket): median {r['to_send_call_median_ms']:.3f} ms")
        if args.slow_log_ms > 0:
            print(f"with every log write sleeping {args.slow_log_ms:g} ms: {r.get('log_records_written', 0)} "
                  f"log records written, {r.get('log_records_queued', 0)} still queued at the end, "
                  f"{r.get('log_records_dropped', 0)} dropped")
    return 0
