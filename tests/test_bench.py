"""`mavguide bench --json` runs as a subprocess, prints the documented JSON and flies the mission;
`--peer daqp` solves the same QPs with DAQP (skipped without it)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from mavguide import bench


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
    coupled = "coupled_daqp" if _has_daqp() else "coupled"      # qp_solver auto: DAQP when installed
    assert res["obstacles"] == "slanted" and res["paths"].get(coupled, 0) > 0
    assert coupled in res["step_us_by_path"]
    assert res["coupled_solver"].startswith("daqp " if _has_daqp() else "piqp ")
    assert res["daqp_fallbacks"] == 0
    assert res["naive"]["max_abs_accel_difference_mps2"] < 1e-4


def test_bench_qp_solver_piqp_answers_the_coupled_steps_with_piqp() -> None:
    res = bench.run(150, config=bench.GuidanceConfig(qp_solver="piqp"), naive=False, obstacle_set="slanted")
    assert res["paths"].get("coupled", 0) > 0 and "coupled_daqp" not in res["paths"]
    assert res["coupled_solver"].startswith("piqp") and res["daqp_fallbacks"] == 0


def test_bench_detour_times_the_planner_and_keeps_the_default_output() -> None:
    out = subprocess.run([sys.executable, "-m", "mavguide", "bench", "--detour", "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    res = json.loads(out.stdout)
    assert res["case"] == "detour" and res["obstacles"] == 30 and res["legs"] == 4
    assert len(res["layouts"]) == 5 and 0 < res["median_ms"] <= res["max_ms"]
    assert all(r["problems"] == 0 and r["inserted"] > 0 for r in res["layouts"])  # detours, all planned


def _has_daqp() -> bool:
    try:
        import daqp  # noqa: F401
    except ImportError:
        return False
    return True


needs_daqp = pytest.mark.skipif(not _has_daqp(),
                                reason="DAQP is not installed (pip install daqp, or the 'bench' extra)")


@needs_daqp
def test_bench_peer_daqp_prints_the_ratios() -> None:
    out = subprocess.run([sys.executable, "-m", "mavguide", "bench", "--json", "--steps", "150", "--no-naive",
                          "--peer", "daqp"], capture_output=True, text=True, timeout=300, check=True)
    peer = json.loads(out.stdout)["peer"]
    assert peer["solver"].startswith("daqp ") and peer["formulation"]
    for ratio in (peer["ratio"], peer["ratio_cpu"]):
        assert set(ratio) == {"step_median", "step_p99"} and all(v > 0 for v in ratio.values())
    for key in ("solve_us", "step_us", "solve_cpu_us"):
        assert 0 < peer[key]["median"] <= peer[key]["p99"] <= peer[key]["max"]
    assert peer["failed"] == 0 and peer["max_abs_accel_difference_mps2"] < 1e-6


@needs_daqp
@pytest.mark.parametrize("obstacles", ["corners", "slanted"])
def test_daqp_on_the_condensed_qp_equals_the_guidance(obstacles: str) -> None:
    """An independent check of the formulation: the condensed QP (28)-(35) in U built from the full
    F, G, T_N and solved by DAQP (a dual active-set solver) gives the u* the per-axis split, the
    pruning, the certified active sets and PIQP give, step by step (softened steps included)."""
    res = bench.run(400, naive=False, obstacle_set=obstacles, peer="daqp")
    peer = res["peer"]
    assert peer["failed"] == 0
    assert peer["max_abs_accel_difference_mps2"] < 1e-6
    if obstacles == "corners":
        assert peer["softened_solves"] > 0 and res["status"].get("softened", 0) > 0   # both forms checked
    else:
        assert res["paths"].get("coupled_daqp", 0) > 0 and "coupled" not in res["paths"]
        assert res["coupled_solver"].startswith("daqp ")


def test_bench_peer_without_daqp_says_how_to_get_it(monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    import builtins

    real_import = builtins.__import__

    def no_daqp(name: str, *args: object, **kwargs: object) -> object:
        if name == "daqp":
            raise ImportError("no daqp")
        return real_import(name, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", no_daqp)
    args = argparse.Namespace(steps=10, detour=False, compare_reference_modes=False, peer="daqp", json=True,
                              reference_mode="paper", no_naive=True, obstacles="corners", qp_solver="auto")
    assert bench.main(args) == 2
    assert "pip install daqp" in capsys.readouterr().err
