"""`mavguide bench --json` runs as a subprocess, prints the documented JSON and flies the mission."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_json_shape_and_mission_completed() -> None:
    out = subprocess.run([sys.executable, "-m", "mavguide", "bench", "--json", "--steps", "300"],
                         capture_output=True, text=True, timeout=300, check=True)
    res = json.loads(out.stdout)
    assert res["steps"] == 300
    for key in ("step_us", "solve_us"):
        assert set(res[key]) == {"median", "p99", "max"}
        assert 0 < res[key]["median"] <= res[key]["p99"] <= res[key]["max"]
        assert set(res["naive"][key]) == {"median", "p99", "max"}
    assert res["solver"].startswith("piqp") and res["formulation"]
    assert res["speedup"]["step_median"] > 0
    assert res["reached_last_waypoint"] and res["laps_finished"] >= 1     # the flight reached w4
    assert sum(res["paths"].values()) == 300 and sum(res["status"].values()) == 300
    # the fast and the naive formulations solve the same problem
    assert res["naive"]["max_abs_accel_difference_mps2"] < 1e-4
    assert res["min_obstacle_distance_m"] > 0.0


def test_bench_rejects_bad_steps_without_traceback() -> None:
    out = subprocess.run([sys.executable, "-m", "mavguide", "bench", "--steps", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--steps" in out.stderr and "Traceback" not in out.stderr


def test_bench_slanted_prisms_use_the_coupled_qp_and_agree_with_the_naive_way() -> None:
    out = subprocess.run([sys.executable, "-m", "mavguide", "bench", "--json", "--steps", "150",
                          "--obstacles", "slanted"], capture_output=True, text=True, timeout=300, check=True)
    res = json.loads(out.stdout)
    assert res["obstacles"] == "slanted" and res["paths"].get("coupled", 0) > 0
    assert res["naive"]["max_abs_accel_difference_mps2"] < 1e-4


def test_bench_detour_times_the_planner_and_keeps_the_default_output() -> None:
    out = subprocess.run([sys.executable, "-m", "mavguide", "bench", "--detour", "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    res = json.loads(out.stdout)
    assert res["case"] == "detour" and res["obstacles"] == 30 and res["legs"] == 4
    assert len(res["layouts"]) == 5 and 0 < res["median_ms"] <= res["max_ms"]
    assert all(r["problems"] == 0 and r["inserted"] > 0 for r in res["layouts"])  # detours, all planned
