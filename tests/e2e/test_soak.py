"""Soak (issue 6): one long-lived service (`mavguide run`) flies the paper square lap after lap
(one mission of repeated laps) against the real SITL sped up, and must show no memory growth, no
latency drift and no stuck tasks.

The default run soaks 5 simulated minutes (speedup 10: about 30-60 s of wall time);
``MAVGUIDE_SOAK_MIN=30`` soaks 30 simulated minutes (about 3-5 minutes of wall time)::

    MAVGUIDE_SOAK_MIN=30 python -m pytest tests/e2e/test_soak.py -q

Measured from outside the service: its RSS from /proc/PID/status, sampled every 0.5 s of wall
time; the latency of every step from its flight log; the asyncio task count from its "status:"
lines (every 30 vehicle seconds).
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import (
    assert_commanded_only_when_armed_and_guided,
    read_csv_truth,
    start_service,
    write_config,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SPEEDUP = 10.0
LAP_S = 20.0          # one lap of the 11.5 x 12 m square at 3 m/s with its four corners (vehicle s)
# the square of tests/e2e/data/square.waypoints, frame 3 (relative altitude 1 m)
LAP = [(-35.36325199, 149.16524100), (-35.36314834, 149.16524100), (-35.36314834, 149.16537303),
       (-35.36325199, 149.16537303)]


def _laps_mission(path: Path, laps: int) -> Path:
    rows = ["QGC WPL 110", "0\t1\t0\t16\t0\t0\t0\t0\t-35.36326100\t149.16523000\t584.000\t1"]
    for i in range(laps * len(LAP)):
        lat, lon = LAP[i % len(LAP)]
        rows.append(f"{i + 1}\t0\t3\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t1.000\t1")
    path.write_text("\n".join(rows) + "\n")
    return path


def _rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def test_soak_repeated_laps_no_memory_growth_latency_drift_or_stuck_tasks(tmp_path: Path,
                                                                         sitl_factory: Any) -> None:
    if not Path("/proc/self/status").exists():
        pytest.skip("needs Linux /proc for the RSS samples")
    minutes = float(os.environ.get("MAVGUIDE_SOAK_MIN", "5"))
    laps = max(2, int(round(minutes * 60.0 / LAP_S)))
    mission = _laps_mission(tmp_path / "laps.waypoints", laps)
    # the ground truth streamed to CSV (an npz would grow in the SITL's memory)
    sitl = sitl_factory("--quick-boot", "--speedup", f"{SPEEDUP:g}", log="truth.csv")
    cfg = write_config(tmp_path, sitl.port, mission, time_scale=SPEEDUP,
                       extra="behaviour: {set_guid_options: true, exit_when_hovering_s: 2}")
    svc = start_service(tmp_path, cfg)
    rss: list[tuple[float, int]] = []
    try:
        svc.wait_for("flying the mission", 60)
        t0 = time.monotonic()
        wall_limit = 60.0 + 3.0 * minutes * 60.0 / SPEEDUP * 2.0     # even at a third of the speed-up
        while svc.p.poll() is None and time.monotonic() - t0 < wall_limit:
            kb = _rss_kb(svc.p.pid)
            if kb is not None and "hovering at the last waypoint" not in svc.text():
                rss.append((time.time(), kb))          # the flight log's wall_s clock
            time.sleep(0.5)
        code = svc.wait(30)
    finally:
        svc.stop()
    text = svc.text()
    assert code == 0, text[-3000:]
    sitl.stop()
    assert_commanded_only_when_armed_and_guided(read_csv_truth(sitl.log_path))
    assert f"waypoint {4 * laps}/{4 * laps} reached: mission complete" in text
    assert "FAILSAFE" not in text and "WARNING: position jump" not in text
    from mavguide.service.flightlog import read_flight_csv

    log = read_flight_csv(next((tmp_path / "logs").glob("flight-*/flight.csv")))
    flown_s = log["time_boot_s"][-1] - log["time_boot_s"][0]
    assert flown_s >= 0.8 * minutes * 60.0, flown_s                # the soak lasted what it says
    # memory: RSS over the last fifth of the flight vs over the second fifth (after the warm-up). A
    # flight-log row kept in memory costs ~0.67 kB (measured with tracemalloc): keeping every row
    # would add that per step between the two windows (1800 steps, 1.2 MB, in the 5-minute soak),
    # so the bound is half of it (and never above 1 MB); without a leak RSS grows ~0.2 MB here
    t_rss = np.array([t for t, _ in rss])
    kb = np.array([k for _, k in rss], dtype=float)
    n = len(kb)
    assert n >= 20
    early, late = np.median(kb[n // 5: 2 * n // 5]), np.median(kb[-n // 5:])
    t_early, t_late = np.median(t_rss[n // 5: 2 * n // 5]), np.median(t_rss[-n // 5:])
    steps_between = int(np.count_nonzero((log["wall_s"] > t_early) & (log["wall_s"] < t_late)))
    bound_kb = min(1024.0, 0.5 * 0.67 * steps_between)
    assert steps_between > 1000, steps_between
    assert late - early < bound_kb, (f"RSS grew by {late - early:.0f} kB over {steps_between} steps "
                                     f"(bound {bound_kb:.0f} kB; {early / 1024:.1f} MB before)")
    # latency: median of the last 20 % of the sent steps vs the first 20 %
    lat = log["latency_s"][log["sent"] > 0.5] * 1e3
    m = len(lat) // 5
    first, last = float(np.median(lat[:m])), float(np.median(lat[-m:]))
    assert last <= 1.5 * first + 0.5, f"latency median {first:.2f} ms -> {last:.2f} ms"
    # tasks: the same count in every status line
    tasks = [int(x) for x in re.findall(r"status: .* (\d+) tasks", text)]
    assert len(tasks) >= max(2, int(0.8 * minutes * 2) - 1), tasks
    assert len(set(tasks)) == 1, tasks
    print(f"soak {minutes:g} min ({flown_s:.0f} s flown, {laps} laps): RSS {early / 1024:.1f} -> "
          f"{late / 1024:.1f} MB (bound +{bound_kb:.0f} kB over {steps_between} steps), latency median "
          f"{first:.2f} -> {last:.2f} ms, {tasks[0]} tasks")
