"""The Monte Carlo runner (sitl.montecarlo): small real campaigns on the real guidance and physics.

Expectations are derived by hand (geometry of boxes, kinematic bounds) or recomputed independently
from the stored arrays; nothing is copied from the code under test.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavguide.config import GuidanceConfig
from mavguide.guidance.polytope import Polytope
from sitl.montecarlo import (
    CampaignSettings,
    MonteCarloError,
    ProgressLine,
    Scenario,
    _atomic_write,
    chunk_indices,
    count_outside,
    load_campaign,
    obstacle_stats,
    outside_box,
    prepare_out_dir,
    run_campaign,
    write_runs_npz,
    write_summary,
)

SUMMARY_KEYS = {"runs", "completed", "collided_runs", "max_penetration_m", "min_clearance_m",
                "input_limit_violations", "position_box_violations", "mission_time_s", "solve_us",
                "wall_s", "config"}

# A short mission: 4 m north at 2 m altitude, then 2 m east (about 3 s of flight).
WAYPOINTS = np.array([[0.0, 0.0, -2.0], [4.0, 0.0, -2.0], [4.0, 2.0, -2.0]])
FAR_BOX = Polytope.box([10.0, -1.0, -4.0], [11.0, 1.0, 0.0], name="far")


def _settings(runs: int = 4, seed: int = 7, beta: float = 1.5, **kw: Any) -> CampaignSettings:
    kw.setdefault("max_time_s", 12.0)
    kw.setdefault("settle_s", 0.5)
    return CampaignSettings(runs=runs, seed=seed, guidance=GuidanceConfig(perception_m=beta), **kw)


def _scenario(obstacles: tuple[Polytope, ...] = (FAR_BOX,)) -> Scenario:
    names = tuple(o.name for o in obstacles)
    return Scenario(waypoints_ned=WAYPOINTS, obstacles=obstacles, obstacle_names=names)


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean distance of points (k, 3) to an axis-aligned box (0 inside): clamp and measure."""
    return np.linalg.norm(p - np.clip(p, lo, hi), axis=1)


@pytest.fixture(scope="module")
def small() -> Any:
    """One small real campaign (4 runs, in this process), shared by several tests."""
    return run_campaign(_scenario(), _settings(), workers=1)


# ---------------------------------------------------------------------------------------------- geometry
def test_obstacle_stats_against_hand_geometry() -> None:
    box = Polytope.box([0, 0, 0], [1, 1, 1])
    outside = np.array([[2.0, 0.5, 0.5], [2.0, 2.0, 0.5], [0.5, 0.5, -3.0]])
    collided, pen, clear = obstacle_stats(outside, [box])
    assert not collided and pen == 0.0
    assert clear == pytest.approx(1.0)  # the nearest point (2, .5, .5) is 1 m from the face N = 1
    inside = np.vstack([outside, [[0.5, 0.5, 0.5], [0.9, 0.5, 0.5]]])
    collided, pen, clear = obstacle_stats(inside, [box])
    assert collided and pen == pytest.approx(0.5) and clear == pytest.approx(-0.5)
    # on the boundary is not strictly inside
    assert not obstacle_stats(np.array([[1.0, 0.5, 0.5]]), [box])[0]
    # two obstacles: the clearance is the smaller of the two distances (sqrt(2) and 3)
    other = Polytope.box([5, 0, 0], [6, 1, 1])
    assert obstacle_stats(np.array([[2.0, 2.0, 1.0]]), [box, other])[2] == pytest.approx(math.sqrt(2.0))
    assert obstacle_stats(np.zeros((0, 3)), [box]) == (False, 0.0, math.inf)


def test_box_and_limit_counting() -> None:
    lo, hi = (-1.0, -1.0, -20.0), (1.0, 1.0, -2.0)
    f = np.array([[1.0 + 5e-7, 0.0, -10.0], [1.0 + 2e-6, 0.0, -10.0], [0.0, 0.0, -1.0], [0.0, 0.0, -3.0]])
    assert count_outside(f, lo, hi) == 2  # 5e-7 is inside the 1e-6 tolerance; 2e-6 and D = -1 are not
    assert not outside_box(np.array([[0.0, 0.0, -2.0]]), (-5, -5, -4), (30, 30, 5))
    assert outside_box(np.array([[0.0, 0.0, -4.1]]), (-5, -5, -4), (30, 30, 5))


def test_chunks_cover_every_run_once() -> None:
    chunks = chunk_indices(10, 4)
    assert chunks == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert chunk_indices(3, 10) == [[0, 1, 2]]


def test_bad_settings_are_refused() -> None:
    with pytest.raises(MonteCarloError, match="store rate"):
        _settings(store_hz=20.0).validate()
    with pytest.raises(MonteCarloError, match="whole number"):
        _settings(physics_dt_s=0.003).validate()
    with pytest.raises(MonteCarloError, match="at least 1"):
        _settings(runs=0).validate()


# ---------------------------------------------------------------------------------------------- a campaign
def test_small_campaign_completes_with_sane_summary(small: Any) -> None:
    s = small.summary()
    assert SUMMARY_KEYS <= set(s)
    assert s["runs"] == 4 and s["completed"] == 4
    assert s["collided_runs"] == 0 and s["max_penetration_m"] == 0.0
    assert s["input_limit_violations"] == 0 and s["position_box_violations"] == 0
    # 3.5 m (4 m leg minus the 0.5 m ball) + 2 m from rest: the true lateral acceleration is at most
    # 1 N / 1 kg x k_f / k_f_nominal (<= 4.17 / 3.13 = 1.33) plus the gusts: below 2 m/s^2, so each leg
    # takes at least sqrt(2 d / a); and the whole mission cannot take the 12 s limit.
    lower = math.sqrt(2 * 3.5 / 2.0)
    assert lower < s["mission_time_s"]["median"] <= s["mission_time_s"]["max"] < 12.0
    assert s["solve_us"]["median"] > 0 and s["solve_us"]["p99"] >= s["solve_us"]["median"]
    assert s["wall_s"] > 0
    json.dumps(s, allow_nan=False)  # plain JSON


def test_stored_samples_agree_with_the_summary(small: Any) -> None:
    lo, hi = np.array([10.0, -1.0, -4.0]), np.array([11.0, 1.0, 0.0])
    clear = min(float(_box_distance(r.p_ned, lo, hi).min()) for r in small.runs)
    assert small.summary()["min_clearance_m"] == pytest.approx(clear, abs=1e-9)
    for r in small.runs:
        n = r.t_s.shape[0]
        assert r.p_ned.shape == r.v_ned.shape == r.u_ned.shape == (n, 3)
        np.testing.assert_allclose(np.diff(r.t_s), 1.0 / 50.0)  # one time base at 50 Hz
        # starts hovering at w1; "completed" means the last waypoint's 0.5 m ball was entered: some
        # 50 Hz sample lies within 0.5 m + (at most 4 m/s) x 20 ms of it
        np.testing.assert_allclose(r.p_ned[0], WAYPOINTS[0], atol=1e-12)
        assert np.min(np.linalg.norm(r.p_ned - WAYPOINTS[-1], axis=1)) < 0.5 + 4.0 * 0.02
        # the force is the thrust box (5) of the paper: |F_N|, |F_E| <= 1 N, 2 N <= -F_D <= 20 N
        assert np.all(np.abs(r.u_ned[:, :2]) <= 1.0 + 1e-6)
        assert np.all((-r.u_ned[:, 2] >= 2.0 - 1e-6) & (-r.u_ned[:, 2] <= 20.0 + 1e-6))
        # the velocity is the derivative of the position (50 Hz samples of the 500 Hz physics)
        dp = np.diff(r.p_ned, axis=0) * 50.0
        vm = 0.5 * (r.v_ned[1:] + r.v_ned[:-1])
        assert np.max(np.abs(dp - vm)) < 0.05


def test_same_seed_same_result_and_other_seed_differs(small: Any) -> None:
    again = run_campaign(_scenario(), _settings(), workers=1)
    for a, b in zip(small.runs, again.runs, strict=True):
        np.testing.assert_array_equal(a.p_ned, b.p_ned)
        np.testing.assert_array_equal(a.u_ned, b.u_ned)
    other = run_campaign(_scenario(), _settings(runs=1, seed=8), workers=1)
    assert not np.array_equal(other.runs[0].p_ned[:50], small.runs[0].p_ned[:50])


def test_a_run_does_not_depend_on_chunking_or_executor(small: Any) -> None:
    # run 3 alone, in a chunk of one, on a thread pool: the same flight as in the chunk of four
    with ThreadPoolExecutor(max_workers=2) as ex:
        res = run_campaign(_scenario(), _settings(), executor=ex, chunk_size=1)
    assert [r.index for r in res.runs] == [0, 1, 2, 3]
    for a, b in zip(small.runs, res.runs, strict=True):
        assert a.t_s.shape == b.t_s.shape
        np.testing.assert_allclose(a.p_ned, b.p_ned, rtol=0, atol=1e-9)


class CountingExecutor(ThreadPoolExecutor):
    def __init__(self) -> None:
        super().__init__(max_workers=1)
        self.submitted = 0

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future[Any]:
        self.submitted += 1
        return super().submit(fn, *args, **kwargs)


def test_a_given_executor_is_used() -> None:
    with CountingExecutor() as ex:
        res = run_campaign(_scenario(), _settings(runs=3, max_time_s=1.0), executor=ex, chunk_size=2)
    assert ex.submitted == 2 and len(res.runs) == 3 and res.executor == "CountingExecutor"


def test_process_pool_gives_the_same_runs() -> None:
    a = run_campaign(_scenario(), _settings(runs=2, max_time_s=1.5), workers=1)
    b = run_campaign(_scenario(), _settings(runs=2, max_time_s=1.5), workers=2, chunk_size=1)
    assert b.executor == "ProcessPoolExecutor"
    for x, y in zip(a.runs, b.runs, strict=True):
        np.testing.assert_allclose(x.p_ned, y.p_ned, rtol=0, atol=1e-9)


def test_obstacle_across_the_leg_is_entered_without_avoidance() -> None:
    # a slab across the first leg (N 1.5..2.5 over E -1..1, D -3..-1): with beta = 0 the vehicle flies
    # the straight leg at D = -2 through it; deepest point: 0.5 m from the N faces at N = 2
    slab = Polytope.box([1.5, -1.0, -3.0], [2.5, 1.0, -1.0], name="slab")
    res = run_campaign(_scenario((slab,)), _settings(runs=2, beta=0.0, max_time_s=4.0), workers=1)
    s = res.summary()
    assert s["collided_runs"] == 2 and s["collided_run_indices"] == [0, 1]
    assert 0.4 < s["max_penetration_m"] <= 0.5 + 1e-9
    assert s["min_clearance_m"] < 0


def test_guard_makes_the_guidance_perceive_grown_obstacles() -> None:
    # a box 2.5 m beside a 4 m leg: beyond beta = 1.5 m, so never perceived; grown by a 1.5 m guard it
    # is 1 m from the leg, so the decelerated reference (20)-(21) brakes into the waypoint: the
    # mission takes longer. Collisions and clearance still refer to the box itself (2.5 m away).
    leg = np.array([[0.0, 0.0, -2.0], [4.0, 0.0, -2.0]])
    box = Polytope.box([0.0, 2.5, -4.0], [4.0, 3.5, 0.0], name="beside")
    sc = Scenario(waypoints_ned=leg, obstacles=(box,), obstacle_names=("beside",))
    plain = run_campaign(sc, _settings(runs=1, max_time_s=8.0), workers=1).summary()
    guarded = run_campaign(sc, _settings(runs=1, max_time_s=8.0, guard_m=1.5), workers=1).summary()
    assert plain["completed"] == guarded["completed"] == 1
    assert guarded["mission_time_s"]["max"] > plain["mission_time_s"]["max"] + 0.3
    assert guarded["collided_runs"] == 0 and 2.0 < guarded["min_clearance_m"] <= 2.5
    assert guarded["config"]["guard_m"] == 1.5


# ---------------------------------------------------------------------------------------------- files
def test_outputs_are_written_and_read_back(small: Any, tmp_path: Path) -> None:
    out = prepare_out_dir(tmp_path / "mc" / "beta1.5")
    write_runs_npz(small, out)
    write_summary(small.summary(), out)
    assert sorted(p.name for p in out.iterdir()) == ["runs.npz", "summary.json"]  # no temp files left
    with np.load(out / "runs.npz") as z:
        assert set(z.files) == {f"run{i}_{k}" for i in range(4) for k in ("t", "p_ned", "v_ned", "u_ned")}
        np.testing.assert_array_equal(z["run2_p_ned"], small.runs[2].p_ned)
    c = load_campaign(out)
    assert c.summary["runs"] == 4 and c.beta_m == 1.5 and len(c.p_ned) == 4
    assert [o.name for o in c.obstacles()] == ["far"]


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"

    def boom(f: Any) -> None:
        f.write("{ half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        _atomic_write(target, boom, mode="w")
    assert list(tmp_path.iterdir()) == []


def test_unusable_out_dir_and_campaign_dir(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(MonteCarloError, match="not a directory"):
        prepare_out_dir(f)
    with pytest.raises(MonteCarloError, match="summary.json: not found"):
        load_campaign(tmp_path)


def test_progress_line_reports_done_collisions_and_time_left() -> None:
    import io

    buf = io.StringIO()
    p = ProgressLine("mc", stream=buf, every_s=5.0)
    p(25, 100, 3, 5.0, 15.0)
    p(26, 100, 3, 6.0, 14.0)  # within 5 s of the last line: not printed
    p(100, 100, 4, 7.0, 0.0)  # the last line always is
    assert buf.getvalue().splitlines() == ["mc: 25/100 runs, 3 collided, ~15 s left",
                                           "mc: 100/100 runs, 4 collided, done in 7.0 s"]


def test_time_left_comes_from_simulated_time() -> None:
    from sitl.montecarlo import _make_task, _Tracker

    tasks = [_make_task(_scenario(), _settings(), [0, 1]), _make_task(_scenario(), _settings(), [2, 3])]
    calls: list[tuple[Any, ...]] = []
    tr = _Tracker(tasks, expected_s=20.0, progress=lambda *a: calls.append(a), t0=0.0)
    tr("time", 0, 5.0)
    tr("time", 2, 5.0)
    # 10 s flown of the 40 expected: three times as long again as it took so far
    elapsed = calls[-1][3]
    assert calls[-1][:3] == (0, 4, 0) and calls[-1][4] == pytest.approx(3.0 * elapsed, rel=0.05)
    tr("time", 0, 10.0)
    tr("run", 0, 1.0)  # run 0 ended (collided) at 10 s: the runs now look 10 s long
    assert calls[-1][:3] == (1, 4, 1)


# ---------------------------------------------------------------------------------------------- CLI
def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl.montecarlo_cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.slow
def test_cli_campaigns_and_report(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from mavguide.files import bundled_path

    common = ["--mission", str(bundled_path("paper.waypoints")), "--obstacles",
              str(bundled_path("paper-obstacles.yaml")), "--runs", "2", "--max-time", "3", "--workers", "1"]
    for beta in ("0", "1.5"):
        r = _cli("montecarlo", *common, "--beta", beta, "--out", str(tmp_path / f"b{beta}"), cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "2/2 runs" in r.stderr  # the progress line
        s = json.loads((tmp_path / f"b{beta}" / "summary.json").read_text())
        assert s["runs"] == 2 and s["config"]["guidance"]["perception_m"] == float(beta)
        assert s["config"]["waypoints_ned"][0] == pytest.approx([1.0, 1.0, -1.0], abs=0.01)
    r = _cli("montecarlo-report", str(tmp_path / "b0"), str(tmp_path / "b1.5"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    report = (tmp_path / "report.md").read_text()
    assert "| collided runs |" in report and "β = 1.5 m" in report
    for name in ("fig3_trajectories_3d.png", "fig4_top_views.png", "fig5_u_north.png", "fig6_u_east.png",
                 "fig7_u_up.png", "fig8_speed.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_the_scenario_flies_what_mavguide_check_reports(tmp_path: Path) -> None:
    from mavguide.files import bundled_path
    from sitl.montecarlo_cli import load_scenario

    mission, obstacles = str(bundled_path("paper.waypoints")), str(bundled_path("paper-obstacles.yaml"))
    r = subprocess.run([sys.executable, "-m", "mavguide", "check", "--mission", mission,
                        "--obstacles", obstacles, "--json"], capture_output=True, text=True, timeout=120)
    report = json.loads(r.stdout)
    sc = load_scenario(mission, obstacles, GuidanceConfig())
    np.testing.assert_allclose(sc.waypoints_ned, report["waypoints_ned"], atol=1e-9)
    assert list(sc.obstacle_names) == [o["name"] for o in report["obstacles"]]
    for poly, o in zip(sc.obstacles, report["obstacles"], strict=True):
        np.testing.assert_allclose(poly.A, o["A"], atol=1e-12)
        np.testing.assert_allclose(poly.b, o["b"], atol=1e-9)
    # the paper's waypoints (Section 4.2, Z-up (x, y, 1) m) in NED, within 1 cm
    paper = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)
    np.testing.assert_allclose(sc.waypoints_ned, paper, atol=0.01)


def test_a_mission_outside_the_position_box_is_refused(tmp_path: Path) -> None:
    from mavguide.config import ConfigError
    from sitl.montecarlo_cli import fit_box

    far = Scenario(waypoints_ned=np.array([[0.0, 0.0, -2.0], [40.0, 0.0, -2.0]]))
    with pytest.raises(ConfigError, match="waypoint 2 .* outside the position box"):
        fit_box(far, GuidanceConfig(), None)
    cfg = fit_box(far, GuidanceConfig(), 5.0)  # bounding box (0..40, 0, -2..0) grown by 5 m, but
    assert cfg.r_min_ned == pytest.approx((-5.0, -5.0, -7.0))
    assert cfg.r_max_ned == pytest.approx((45.0, 5.0, 0.0))   # not below the ground under the start


def test_cli_refuses_bad_input_without_traceback(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    r = _cli("montecarlo", "--out", str(tmp_path / "file"), "--runs", "1", cwd=tmp_path)
    assert r.returncode == 2 and "not a directory" in r.stderr and "Traceback" not in r.stderr
    r = _cli("montecarlo", "--out", str(tmp_path / "o"), "--set", "rho=-1", cwd=tmp_path)
    assert r.returncode == 2 and "rho" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()  # nothing created for a refused command
    r = _cli("montecarlo-report", str(tmp_path), str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2 and "summary.json: not found" in r.stderr


def test_ctrl_c_stops_the_workers_and_writes_nothing(tmp_path: Path) -> None:
    from mc_interrupt import interrupt_after_first_line

    out = tmp_path / "o"
    first, code, err = interrupt_after_first_line(["montecarlo", "--runs", "4", "--workers", "2",
                                                   "--out", str(out)])
    assert "0/4 runs" in first  # the first progress line: the campaign is flying
    assert code == 130 and "interrupted" in err and "Traceback" not in err
    assert list(out.iterdir()) == []


@pytest.mark.slow
def test_the_readme_command_runs_both_betas_and_copies_the_figures(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    r = _cli("montecarlo-paper", "--out", str(tmp_path / "mc"), "--figures", str(tmp_path / "figs"),
             "--runs", "2", "--presets", "arducopter", "--max-time", "2", "--workers", "1", "--quiet",
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for beta in ("0", "1.5"):
        s = json.loads((tmp_path / "mc" / "arducopter" / f"beta{beta}" / "summary.json").read_text())
        assert s["config"]["guidance"]["perception_m"] == float(beta) and s["runs"] == 2
    table = (tmp_path / "mc" / "report.md").read_text()
    assert "arducopter, β = 0 m" in table and "arducopter, β = 1.5 m" in table
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == ["fig3_trajectories_3d.png",
                                                                    "fig4_top_views.png"]


def test_figure_geometry_helpers() -> None:
    pytest.importorskip("matplotlib")
    from sitl.figures import convex_hull_2d, padded, polytope_faces

    faces = polytope_faces(Polytope.box([0, 0, 0], [1, 2, 3]))
    assert len(faces) == 6 and all(f.shape == (4, 3) for f in faces)  # a box: six rectangles
    # the vector area of a loop (1/2 sum p_i x p_i+1) is the full area only if the vertices go round in order
    def area(f: np.ndarray) -> float:
        return round(0.5 * float(np.linalg.norm(sum(np.cross(f[i], f[(i + 1) % 4]) for i in range(4)))), 9)

    assert sorted(area(f) for f in faces) == [2.0, 2.0, 3.0, 3.0, 6.0, 6.0]  # 1x2, 1x3, 2x3, twice each
    hull = convex_hull_2d(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.2, 0.8]], dtype=float))
    assert sorted(map(tuple, hull.tolist())) == [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)]
    stacked = padded([np.zeros((2, 3)), np.ones((3, 3))], fill=np.nan)
    assert stacked.shape == (2, 3, 3) and np.isnan(stacked[0, 2]).all() and (stacked[1] == 1).all()


def test_layouts_check_refuses_what_collides_and_the_recommended_profile_flies_it(tmp_path: Path) -> None:
    """montecarlo-layouts on the corner layout (issue 10): the paper's method is refused by check and
    collides in flight; the recommended profile is called flyable and flies it without a collision,
    inside lambda at the end."""
    r = _cli("montecarlo-layouts", "--layouts", "corners", "--runs", "3", "--no-figure", "--quiet",
             "--workers", "1", "--out", str(tmp_path / "lay"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = {x["profile"]: x for x in json.loads((tmp_path / "lay" / "layouts.json").read_text())}
    paper, rec = rows["paper"], rows["recommended"]
    assert paper["check"]["flyable"] is False and paper["campaign"]["collided_runs"] == 3
    assert rec["check"]["flyable"] is True and rec["campaign"]["collided_runs"] == 0
    assert rec["campaign"]["completed"] == 3
    assert rec["campaign"]["max_final_overshoot_m"] <= 0.5
    assert "| corners | recommended | flyable |" in (tmp_path / "lay" / "layouts.md").read_text()


def test_montecarlo_flies_the_detours_of_the_recommended_profile(tmp_path: Path) -> None:
    """A leg straight through a box: with --profile recommended the campaign flies the planned
    detour waypoints (the summary's waypoints include them) and never enters the box."""
    obs = tmp_path / "o.yaml"
    obs.write_text("frame: mission_home\nobstacles:\n  - name: across\n"
                   "    box: {min_ned: [5.0, -1.0, -3.0], max_ned: [7.0, 3.0, 0.0]}\n")
    r = _cli("montecarlo", "--obstacles", str(obs), "--runs", "2", "--workers", "1", "--quiet",
             "--profile", "recommended", "--out", str(tmp_path / "rec"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "rec" / "summary.json").read_text())
    assert len(s["config"]["waypoints_ned"]) > 4           # the paper's four plus the detour points
    assert s["collided_runs"] == 0 and s["completed"] == 2


# ------------------------------------------------------------------------------- streaming, chunks, CPU
def test_streamed_runs_are_the_same_file_and_the_campaign_keeps_no_samples(small: Any,
                                                                           tmp_path: Path) -> None:
    from sitl.montecarlo import RunsWriter

    out = prepare_out_dir(tmp_path / "s")
    with RunsWriter(out) as w:
        streamed = run_campaign(_scenario(), _settings(), workers=1, sink=w.add)   # one chunk, as small
    assert w.count == 4 and sorted(p.name for p in out.iterdir()) == ["runs.npz"]   # no temp file left
    assert all(r.p_ned.size == 0 and r.t_s.size == 0 for r in streamed.runs)        # samples only on disk
    with np.load(out / "runs.npz") as z:       # what the unstreamed campaign holds in memory
        assert set(z.files) == {f"run{i}_{k}" for i in range(4) for k in ("t", "p_ned", "v_ned", "u_ned")}
        for r in small.runs:
            np.testing.assert_array_equal(z[f"run{r.index}_p_ned"], r.p_ned)
            np.testing.assert_array_equal(z[f"run{r.index}_u_ned"], r.u_ned)
            np.testing.assert_array_equal(z[f"run{r.index}_t"], r.t_s)
    a, b = small.summary(), streamed.summary()
    assert a["per_run"] == b["per_run"] and a["min_clearance_m"] == b["min_clearance_m"]


def test_a_failed_campaign_leaves_no_runs_file(tmp_path: Path) -> None:
    from sitl.montecarlo import RunsWriter

    def boom(r: Any) -> None:
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"), RunsWriter(tmp_path) as w:
        run_campaign(_scenario(), _settings(runs=1, max_time_s=0.5), workers=1,
                     sink=lambda r: (w.add(r), boom(r)))
    assert list(tmp_path.iterdir()) == []


def test_default_chunks_are_bounded_and_a_whole_number_of_rounds() -> None:
    from sitl.montecarlo import MAX_CHUNK, default_chunk_size

    assert default_chunk_size(100, 2) == 50                 # one chunk per worker
    assert default_chunk_size(1000, 2) == 167               # 6 chunks: 3 rounds of 2, each <= 200
    assert default_chunk_size(10_000, 2) == 200             # 50 chunks: 25 rounds of 2
    assert default_chunk_size(10_000, 3) == 197             # 51 chunks: 17 rounds of 3
    assert default_chunk_size(1000, 1, in_process=True) == 200
    assert MAX_CHUNK == 200


def test_the_summary_counts_cpu_seconds_per_run(small: Any) -> None:
    s = small.summary()
    chunks = sum(r.cpu_s for r in small.runs)
    assert chunks > 0 and all(r.cpu_s == small.runs[0].cpu_s for r in small.runs)  # one chunk, shared
    # in this process: its own CPU time since it started covers the chunk's, and is a whole pytest run
    assert s["cpu_s"] >= chunks and s["chunk_cpu_s_per_run"] == pytest.approx(chunks / 4)
    assert s["cpu_s_per_run"] == pytest.approx(s["cpu_s"] / 4)
    later = small.summary(cpu_start_s=1e9)          # counted from a later start: the process part is gone
    assert later["cpu_s"] < 0 < s["cpu_s"]


def test_with_a_sink_nothing_keeps_the_samples_of_a_finished_chunk() -> None:
    """When a chunk's runs reach the sink, the runs of the chunks before (handed over with their
    samples) are no longer referenced: neither the campaign nor the executor's futures keep them,
    so memory does not grow with the campaign (10 000 runs would not fit)."""
    import gc
    import weakref

    refs: list[weakref.ref[Any]] = []
    alive_before: list[int] = []

    def sink(r: Any) -> None:
        gc.collect()
        alive_before.append(sum(ref() is not None for ref in refs))
        refs.append(weakref.ref(r))

    res = run_campaign(_scenario(), _settings(runs=4, max_time_s=1.0), workers=2, chunk_size=1, sink=sink)
    assert len(res.runs) == 4 and alive_before == [0, 0, 0, 0]


def test_progress_from_a_given_executor_counts_whole_chunks() -> None:
    from sitl.montecarlo import _make_task, _Tracker

    tasks = [_make_task(_scenario(), _settings(), [0, 1, 2]), _make_task(_scenario(), _settings(), [3])]
    calls: list[tuple[Any, ...]] = []
    tr = _Tracker(tasks, expected_s=20.0, progress=lambda *a: calls.append(a), t0=0.0)
    tr("chunk", 0, 1.0)        # runs 0-2 back, one of them collided
    assert calls[-1][:3] == (3, 4, 1) and calls[-1][4] is not None and calls[-1][4] > 0
    tr("chunk", 3, 0.0)
    assert calls[-1][:3] == (4, 4, 1) and calls[-1][4] == 0.0
