"""``mavguide-sitl montecarlo``, ``montecarlo-report`` and ``montecarlo-paper``.

``sitl.cli`` dispatches to this module; it also runs on its own:
``python -m sitl.montecarlo_cli {montecarlo,montecarlo-report,montecarlo-paper} ...``.

* ``montecarlo --mission FILE --obstacles FILE --runs 100 --beta 1.5 --seed 0 --out DIR``: one campaign,
  ``DIR/summary.json`` + ``DIR/runs.npz`` (see :mod:`sitl.montecarlo`).
* ``montecarlo-report DIR_A DIR_B [--out DIR]``: compares two campaigns (e.g. beta = 0 and 1.5):
  ``report.md`` with the table and, with matplotlib (the ``plot`` extra), the paper's Figures 3-8.
* ``montecarlo-layouts --out DIR``: both profiles on layouts beyond the paper's (sitl.montecarlo_layouts).
* ``montecarlo-sweep --set FIELD=V1,V2,... --out DIR``: a campaign per value, one table and plots
  (sitl.montecarlo_sweep).
* ``montecarlo-paper --out DIR``: the paper's Section 4 in one command: for each attitude-gain preset,
  the beta = 0 and beta = 1.5 campaigns of the bundled paper mission and their report, then
  ``DIR/report.md`` with every table (and ``--figures DIR`` writes Figures 3 and 4 of docs/montecarlo.md).

Exit status: 0 done, 2 unusable input (bad file, option or output directory), with a one-line message.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sitl.montecarlo import (
    CampaignSettings,
    MonteCarloError,
    ProgressLine,
    RunsWriter,
    Scenario,
    load_campaign,
    prepare_out_dir,
    process_start_monotonic,
    read_runs_npz,
    run_campaign,
    write_summary,
)

PAPER_MISSION = "paper.waypoints"
PAPER_OBSTACLES = "paper-obstacles.yaml"


# --------------------------------------------------------------------------------------------------
# Parsing helpers
# --------------------------------------------------------------------------------------------------
def _vec3(text: str) -> tuple[float, float, float]:
    try:
        parts = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers N,E,D, got {text!r}") from None
    if len(parts) != 3 or not all(math.isfinite(x) for x in parts):
        raise argparse.ArgumentTypeError(f"expected three finite numbers N,E,D, got {text!r}")
    return parts[0], parts[1], parts[2]


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def _positive_float(text: str) -> float:
    v = _nonneg_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def _add_common_flight_options(p: argparse.ArgumentParser, *, gains: bool = True) -> None:
    g = p.add_argument_group("vehicle, wind and guidance")
    if gains:
        g.add_argument("--gains", choices=("arducopter", "paper"), default="arducopter",
                       help="attitude-loop preset of the SITL (default arducopter: Kp=100, Kd=20; "
                            "paper: 20, 8)")
    g.add_argument("--wind", type=_vec3, default=(0.0, 0.0, 0.0), metavar="N,E,D",
                   help="constant wind force in N, local NED (default 0,0,0)")
    g.add_argument("--no-gusts", dest="gusts", action="store_false",
                   help="without the paper's Gaussian disturbance force N(0, diag(0.1², 0.1², 0.07²)) N")
    g.add_argument("--nominal", dest="uncertainty", action="store_false",
                   help="every run flies the nominal vehicle (no Table 1 uncertainty)")
    g.add_argument("--hover-throttle", choices=("nominal", "true"), default="nominal",
                   help="throttle scaling of the guidance: the configured nominal hover throttle, as over "
                        "MAVLink (default), or each drawn vehicle's true one (a well-learned MOT_THST_HOVER)")
    g.add_argument("--guard", type=_nonneg_float, default=0.0, metavar="M",
                   help="the guidance avoids the obstacles grown by M metres; collisions are still "
                        "counted against the obstacles themselves (default 0)")
    g.add_argument("--profile", choices=("paper", "recommended"), default=None,
                   help="GuidanceConfig profile (default: the config's, paper): recommended adds vehicle "
                        "limits, braking-aware perception, the decelerated approach and detours")
    g.add_argument("--config", metavar="FILE",
                   help="GuidanceConfig YAML (its `guidance:` mapping if the file has one)")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="any GuidanceConfig field, e.g. --set rho=2 --set 'r_min_ned=[-5,-5,-4]' "
                        "(repeatable)")
    lk = p.add_argument_group("radio link (both ways, as the SITL's options; simulated time)")
    lk.add_argument("--loss", type=_nonneg_float, default=0.0, metavar="PCT",
                    help="each sample and each command lost with this probability (%%, default 0)")
    lk.add_argument("--latency", type=_nonneg_float, default=0.0, metavar="MS",
                    help="each sample and each command delayed by this (ms, default 0)")
    lk.add_argument("--jitter", type=_nonneg_float, default=0.0, metavar="MS",
                    help="plus uniform(-MS, +MS), clipped at 0, first-in first-out (default 0)")
    s = p.add_argument_group("simulation")
    s.add_argument("--physics-hz", type=_positive_float, default=500.0, help="physics rate (default 500)")
    s.add_argument("--store-hz", type=_positive_float, default=50.0,
                   help="rate of the stored samples in runs.npz, >= 50 (default 50)")
    s.add_argument("--max-time", type=_positive_float, default=60.0, metavar="S",
                   help="a run that has not reached the last waypoint by then stops (default 60 s)")
    s.add_argument("--settle", type=_nonneg_float, default=4.0, metavar="S",
                   help="seconds flown (hovering) after the last waypoint is reached (default 4)")
    s.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes (default: the CPU cores; 1 = in this process)")
    s.add_argument("--chunk-size", type=_positive_int, default=None,
                   help="runs stepped together as one array batch (default: one chunk per worker, "
                        "in rounds of chunks of at most 200 runs)")
    s.add_argument("--quiet", action="store_true", help="no progress line")


def _guidance_config(args: argparse.Namespace, beta: float | None) -> Any:
    from pydantic import ValidationError

    from mavguide.config import ConfigError, GuidanceConfig, format_validation_error, load_yaml_file

    data: dict[str, Any] = {}
    if args.config:
        raw = load_yaml_file(args.config)
        if isinstance(raw, dict) and isinstance(raw.get("guidance"), dict):
            raw = raw["guidance"]
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            raise ConfigError(f"{args.config}: expected a mapping of GuidanceConfig fields")
        data.update(raw)
    import yaml

    for item in args.overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE")
        key, value = item.split("=", 1)
        key = key.strip()
        if key not in GuidanceConfig.model_fields:
            raise ConfigError(f"--set {key}: not a GuidanceConfig field "
                              f"(one of {', '.join(sorted(GuidanceConfig.model_fields))})")
        try:
            data[key] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ConfigError(f"--set {key}: cannot read the value {value!r}") from None
    if beta is not None:
        data["perception_m"] = beta
    profile = getattr(args, "profile", None)
    if profile is not None:
        data["profile"] = profile
    try:
        from mavguide.guidance.limits import vehicle_limits

        return vehicle_limits(GuidanceConfig.model_validate(data))
    except ValidationError as e:
        raise ConfigError(format_validation_error(args.config or "--set", e)) from None
    except ValueError as e:     # vehicle_limits: a hover throttle that leaves no thrust to climb
        raise ConfigError(f"{args.config or '--set'}: {e}") from None


def _settings(args: argparse.Namespace, guidance: Any, runs: int, seed: int) -> CampaignSettings:
    return CampaignSettings(
        runs=runs, seed=seed, guidance=guidance, gains=args.gains, uncertainty=args.uncertainty,
        gusts=args.gusts, wind_ned=tuple(args.wind), hover_throttle=args.hover_throttle,
        physics_dt_s=1.0 / args.physics_hz, store_hz=args.store_hz, max_time_s=args.max_time,
        settle_s=args.settle, guard_m=args.guard, link=_link(args))


def _link(args: argparse.Namespace) -> Any:
    """The campaign's radio link from --loss / --latency / --jitter; ConfigError naming a bad one."""
    from mavguide.config import ConfigError
    from sitl.mc_link import LinkSettings

    try:
        return LinkSettings(loss_pct=getattr(args, "loss", 0.0), latency_ms=getattr(args, "latency", 0.0),
                            jitter_ms=getattr(args, "jitter", 0.0))
    except ValueError as e:
        raise ConfigError(f"--loss / --latency / --jitter: {e}") from None


def load_scenario(mission_path: str | None, obstacles_path: str | None, guidance: Any,
                  start_ned: Sequence[float] | None = None, origin: Any = None) -> Scenario:
    """Mission + obstacles files -> Scenario, with the loaders and rules of ``mavguide check``.

    As check does: the origin of local NED is ``origin`` or else the home row (its altitude if the
    row is AMSL, else 0); the plan starts from (0, 0, 0); prisms without a height band reach the top
    of the mission's box (bounding box + 5 m). So the obstacles are those of ``check --json``.
    ``obstacles_path`` "none" flies without obstacles. Default files: the bundled paper ones.
    A LAND or RTL at the end of the mission is not flown: a run ends at the last waypoint.
    """
    from mavguide.config import ConfigError
    from mavguide.files import bundled_path
    from mavguide.files.geodesy import GeoPoint
    from mavguide.files.mission import load_mission
    from mavguide.files.obstacles import load_obstacles
    from mavguide.files.plan import DEFAULT_BOX_MARGIN_M, mission_box, needs_global_origin, plan_mission

    mpath = str(bundled_path(PAPER_MISSION)) if mission_path is None else mission_path
    mission = load_mission(mpath)
    h = mission.home
    if origin is None and h is not None and h.frame in (0, 5, 3, 6):
        origin = GeoPoint(h.x, h.y, h.z if h.frame in (0, 5) else 0.0)
    needs_geo = needs_global_origin(mission)
    if origin is None and needs_geo:
        raise ConfigError(f"{mpath}: the mission has no home row to take the origin from")
    origin_geo = origin if origin is not None else GeoPoint(0.0, 0.0, 0.0)
    start0 = np.zeros(3)
    plan = plan_mission(mission, origin=origin_geo, home=origin_geo, start_ned=start0, config=guidance)
    if plan.problems:
        lines = "; ".join(f"line {pr.line}: {pr.message}" if pr.line else pr.message for pr in plan.problems)
        raise ConfigError(f"{mpath}: the mission cannot be flown: {lines}")
    obstacles: list[Any] = []
    opath = ""
    if obstacles_path is None or obstacles_path.lower() != "none":
        opath = str(bundled_path(PAPER_OBSTACLES)) if obstacles_path is None else obstacles_path
        lo, _ = mission_box(plan.waypoints_ned, DEFAULT_BOX_MARGIN_M, start_ned=start0)
        obstacles = list(load_obstacles(opath, origin=origin, box_top_d=float(lo[2])))
    return Scenario(
        waypoints_ned=np.asarray(plan.waypoints_ned, dtype=float),
        obstacles=tuple(o.polytope for o in obstacles),
        obstacle_names=tuple(o.name for o in obstacles),
        radius_m=np.asarray(plan.radius_m, dtype=float),
        speed_mps=np.asarray(plan.speed_mps, dtype=float),
        hold_s=np.asarray(plan.hold_s, dtype=float),
        start_ned=None if start_ned is None else np.asarray(start_ned, dtype=float),
        mission_path=mpath,
        obstacles_path=opath,
        raw_obstacles=tuple(o.raw() for o in obstacles),
        margins_m=tuple(float(o.margin_m) for o in obstacles),
    )


def plan_scenario(scenario: Scenario, guidance: Any, *, predict: bool = False) -> tuple[Scenario, Any]:
    """The scenario as the service flies it: through mavguide's flight-plan pipeline
    (``mavguide.planning.pipeline.plan_flight``: the vehicle limits, detours when the profile asks
    for them, and optionally check's prediction). Returns (the planned scenario, the PlannedFlight).
    Without ``predict``, ConfigError when the planner finds no path; with it, the problems (the
    planner's and the prediction's) are in ``PlannedFlight.problems``."""
    from dataclasses import replace

    from mavguide.config import ConfigError
    from mavguide.planning.pipeline import plan_flight

    n = len(scenario.waypoints_ned)
    planned = plan_flight(
        guidance, scenario.start(), scenario.waypoints_ned,
        radius_m=scenario.radius_m if scenario.radius_m is not None else np.full(n, guidance.radius_m),
        speed_mps=scenario.speed_mps if scenario.speed_mps is not None else np.full(n, guidance.speed_mps),
        hold_s=scenario.hold_s if scenario.hold_s is not None else np.zeros(n),
        obstacles=scenario.obstacles,
        raw_obstacles=scenario.raw_obstacles if scenario.raw_obstacles is not None else scenario.obstacles,
        names=_scenario_names(scenario),
        margins_m=scenario.margins_m if scenario.margins_m is not None else (0.0,) * len(scenario.obstacles),
        predict=predict,
    )
    if not predict and planned.problems:     # without the prediction: the planner's problems only
        raise ConfigError(f"{scenario.mission_path}: " + "; ".join(planned.problems))
    return replace(
        scenario, waypoints_ned=np.asarray(planned.waypoints_ned, dtype=float),
        radius_m=np.asarray(planned.radius_m, dtype=float),
        speed_mps=np.asarray(planned.speed_mps, dtype=float),
        hold_s=np.asarray(planned.hold_s, dtype=float),
        inserted=tuple(bool(x) for x in planned.inserted)), planned


def _scenario_names(sc: Scenario) -> tuple[str, ...]:
    names = list(sc.obstacle_names)
    return tuple(names[i] if i < len(names) and names[i] else (o.name or f"obstacle{i + 1}")
                 for i, o in enumerate(sc.obstacles))


def fit_box(scenario: Scenario, guidance: Any, margin_m: float | None) -> Any:
    """The guidance config with its position box (3): the config's (the paper's by default), or with
    ``margin_m`` the mission's bounding box + margin as ``mavguide check`` uses. ConfigError if the
    start or a waypoint lies outside the box."""
    from mavguide.config import ConfigError, GuidanceConfig
    from mavguide.files.plan import mission_box

    if margin_m is not None:
        # the in-process runs fly from their start with the MPC (no take-off phase): the box's bottom
        # is the ground itself (min_height_m = 0; D = 0, or the start if it is lower), never below it
        lo, hi = mission_box(scenario.waypoints_ned, margin_m, start_ned=scenario.start(), min_height_m=0.0)
        guidance = GuidanceConfig.model_validate(
            {**guidance.model_dump(), "r_min_ned": tuple(lo.tolist()), "r_max_ned": tuple(hi.tolist())})
    lo_, hi_ = np.asarray(guidance.r_min_ned), np.asarray(guidance.r_max_ned)
    pts = np.vstack([scenario.start(), scenario.waypoints_ned])
    out = np.flatnonzero(np.any((pts < lo_) | (pts > hi_), axis=1))
    if out.size:
        what = "the start point" if out[0] == 0 else f"waypoint {out[0]}"
        raise ConfigError(
            f"{what} {pts[out[0]].round(2).tolist()} is outside the position box {lo_.tolist()} .. "
            f"{hi_.tolist()}: use --mission-box MARGIN or --set r_min_ned=[...] --set r_max_ned=[...]")
    return guidance


def _run_one(scenario: Scenario, settings: CampaignSettings, out: Path, args: argparse.Namespace,
             t_start: float, label: str, executor: Any = None, workers: int | None = None,
             executor_name: str | None = None, cpu_start_s: float | None = None) -> dict[str, Any]:
    """Fly one campaign into ``out``: runs.npz streamed run by run as the chunks come back (only the
    per-run figures stay in memory), then the figures if asked, then summary.json. ``cpu_start_s``:
    where this process's CPU time of the campaign is counted from (default: now; 0: its start)."""
    cpu0 = time.process_time() if cpu_start_s is None else cpu_start_s
    progress = None if args.quiet else ProgressLine(label)
    with RunsWriter(out) as writer:
        result = run_campaign(scenario, settings, workers=args.workers if workers is None else workers,
                              chunk_size=args.chunk_size, progress=progress, sink=writer.add,
                              executor=executor, executor_name=executor_name)
    if getattr(args, "plots", False):
        from sitl import figures

        figures.campaign_figures(load_campaign_from_result(result, out), out)
    summary = result.summary(wall_s=time.monotonic() - t_start, cpu_start_s=cpu0)
    write_summary(summary, out)
    return summary


def load_campaign_from_result(result: Any, out: Path) -> Any:
    """The campaign as the report reads it (the summary is not written yet: build it in memory; the
    samples from ``out/runs.npz`` when the campaign streamed them there)."""
    from sitl.montecarlo import Campaign

    if result.runs and result.runs[0].t_s.size == 0:
        t, p, v, u = read_runs_npz(out / "runs.npz")
    else:
        t, p, v, u = ([getattr(r, k) for r in result.runs] for k in ("t_s", "p_ned", "v_ned", "u_ned"))
    return Campaign(path=out, summary=result.summary(wall_s=result.wall_s), t_s=t, p_ned=p, v_ned=v, u_ned=u)


def _one_line(summary: dict[str, Any]) -> str:
    mt = summary["mission_time_s"]["median"]
    mt_txt = "n/a" if mt is None else f"{mt:.1f} s"
    return (f"beta={summary['beta_m']:g} m: {summary['completed']}/{summary['runs']} completed, "
            f"{summary['collided_runs']} collided, max penetration {summary['max_penetration_m']:.3f} m, "
            f"median mission time {mt_txt}, wall {summary['wall_s']:.1f} s, "
            f"{summary['cpu_s_per_run']:.3f} CPU-s/run")


# --------------------------------------------------------------------------------------------------
# montecarlo
# --------------------------------------------------------------------------------------------------
def add_arguments_montecarlo(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", metavar="FILE",
                   help="Mission Planner mission (default: the bundled paper.waypoints)")
    p.add_argument("--obstacles", metavar="FILE",
                   help="obstacle YAML (default: the bundled paper-obstacles.yaml; 'none' for no obstacles)")
    p.add_argument("--runs", type=_positive_int, default=100, help="number of runs (default 100)")
    p.add_argument("--beta", type=_nonneg_float, default=None,
                   help="obstacle perception radius beta in m (0 = avoidance off; default the config's, 1.5)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed; run i uses (seed, i) (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--start", type=_vec3, default=None, metavar="N,E,D",
                   help="start point, hovering (default: the first waypoint)")
    p.add_argument("--mission-box", type=_positive_float, default=None, metavar="MARGIN",
                   help="position box = the mission's bounding box + MARGIN m, as mavguide check "
                        "(default: GuidanceConfig's r_min_ned/r_max_ned, the paper's box)")
    p.add_argument("--plots", action="store_true",
                   help="also write this campaign's figures (needs matplotlib, the `plot` extra)")
    p.add_argument("--dask", metavar="local:N|tcp://HOST:PORT", default=None, type=_dask_spec,
                   help="fly the chunks on Dask (the `dask` extra): local:N starts a LocalCluster of N "
                        "worker processes, tcp://HOST:PORT uses a running scheduler (its workers need "
                        "mavguide installed); default: a process pool on this machine")
    _add_common_flight_options(p)


def _dask_spec(text: str) -> Any:
    from sitl.montecarlo_dask import parse_dask_spec

    return parse_dask_spec(text)


def main_montecarlo(args: argparse.Namespace) -> int:
    t_start = getattr(args, "t_start", None) or process_start_monotonic()
    from mavguide.config import ConfigError

    try:
        _check_out(args.out)
        guidance = _guidance_config(args, args.beta)
        scenario = load_scenario(args.mission, args.obstacles, guidance, start_ned=args.start)
        guidance = fit_box(scenario, guidance, args.mission_box)
        scenario, _ = plan_scenario(scenario, guidance)      # detours, as run and check fly it
        settings = _settings(args, guidance, args.runs, args.seed)
        settings.validate()
        if args.plots:
            _require_matplotlib()
        label = f"montecarlo beta={guidance.perception_m:g}"
        if args.dask is not None:
            from sitl.montecarlo_dask import dask_executor, require_dask

            require_dask()
            with dask_executor(args.dask) as (executor, n_workers, name):
                out = prepare_out_dir(args.out)
                summary = _run_one(scenario, settings, out, args, t_start, label, executor=executor,
                                   workers=n_workers, executor_name=name, cpu_start_s=0.0)
        else:
            out = prepare_out_dir(args.out)  # only once everything else is known to be usable
            summary = _run_one(scenario, settings, out, args, t_start, label, cpu_start_s=0.0)
    except (ConfigError, MonteCarloError) as e:
        print(f"mavguide-sitl montecarlo: {e}", file=sys.stderr)
        return 2
    print(_one_line(summary))
    print(f"wrote {out / 'summary.json'} and {out / 'runs.npz'}")
    return 0


def _check_out(path: str | Path) -> None:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise MonteCarloError(f"{p}: exists and is not a directory")


def _require_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise MonteCarloError("the figures need matplotlib: pip install 'mavguide[plot]'") from None


# --------------------------------------------------------------------------------------------------
# montecarlo-report
# --------------------------------------------------------------------------------------------------
def add_arguments_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir_a", metavar="DIR_A", help="first campaign (e.g. beta = 0)")
    p.add_argument("dir_b", metavar="DIR_B", help="second campaign (e.g. beta = 1.5)")
    p.add_argument("--out", metavar="DIR",
                   help="where report.md and the figures go (default: the common parent of DIR_A and DIR_B)")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="only report.md")


def report_table(summaries: Sequence[dict[str, Any]], titles: Sequence[str]) -> str:
    """The comparison table (Markdown) of campaigns' summaries."""

    def num(x: Any, fmt: str) -> str:
        return "n/a" if x is None else format(x, fmt)

    rows: list[tuple[str, list[str]]] = [
        ("β (m)", [f"{s['beta_m']:g}" for s in summaries]),
        ("attitude gains", [s["config"]["attitude_gains"] for s in summaries]),
        ("runs", [str(s["runs"]) for s in summaries]),
        ("completed (reached the last waypoint)", [str(s["completed"]) for s in summaries]),
        ("collided runs", [str(s["collided_runs"]) for s in summaries]),
        ("max penetration (m)", [num(s["max_penetration_m"], ".3f") for s in summaries]),
        ("min clearance (m)", [num(s["min_clearance_m"], ".3f") for s in summaries]),
        ("input limit violations (steps)", [str(s["input_limit_violations"]) for s in summaries]),
        ("position box violations (runs)", [str(s["position_box_violations"]) for s in summaries]),
        ("mission time median (s)", [num(s["mission_time_s"]["median"], ".1f") for s in summaries]),
        ("mission time max (s)", [num(s["mission_time_s"]["max"], ".1f") for s in summaries]),
        ("solve median (µs)", [num(s["solve_us"]["median"], ".0f") for s in summaries]),
        ("solve p99 (µs)", [num(s["solve_us"]["p99"], ".0f") for s in summaries]),
        ("braking fallbacks (steps)", [str(s["solver_status"].get("braking", 0)) for s in summaries]),
        ("softened steps", [str(s["solver_status"].get("softened", 0)) for s in summaries]),
        ("wall time (s)", [num(s["wall_s"], ".1f") for s in summaries]),
    ]
    head = "| | " + " | ".join(titles) + " |\n|---|" + "---:|" * len(titles) + "\n"
    return head + "".join(f"| {name} | " + " | ".join(vals) + " |\n" for name, vals in rows)


def _default_report_dir(a: Path, b: Path) -> Path:
    pa, pb = a.resolve().parent, b.resolve().parent
    return Path(a).parent if pa == pb else Path(b)


def write_report(dir_a: str | Path, dir_b: str | Path, out: str | Path | None, *, figures: bool = True,
                 extra_md: str = "") -> Path:
    """Compare two campaigns: ``report.md`` (+ figures); returns the report path."""
    from sitl.montecarlo import _atomic_write

    ca, cb = load_campaign(dir_a), load_campaign(dir_b)
    out_dir = prepare_out_dir(out if out is not None else _default_report_dir(Path(dir_a), Path(dir_b)))
    written: list[str] = []
    if figures:
        try:
            from sitl import figures as figs
        except ImportError:
            figs = None  # type: ignore[assignment]
            print("montecarlo-report: matplotlib not installed (pip install 'mavguide[plot]'): "
                  "report.md only", file=sys.stderr)
        if figs is not None:
            written = [p.name for p in figs.comparison_figures(ca, cb, out_dir)]
    ta, tb = (f"β = {c.beta_m:g} m ({c.path.name})" for c in (ca, cb))
    md = ["# Monte Carlo comparison\n", f"A: `{ca.path}`, B: `{cb.path}`\n", report_table(
        [ca.summary, cb.summary], [ta, tb])]
    if written:
        md.append("\nFigures: " + ", ".join(f"[{n}]({n})" for n in written) + "\n")
    if extra_md:
        md.append("\n" + extra_md)
    path = out_dir / "report.md"
    text = "\n".join(md)
    _atomic_write(path, lambda f: f.write(text), mode="w")
    return path


def main_report(args: argparse.Namespace) -> int:
    try:
        path = write_report(args.dir_a, args.dir_b, args.out, figures=args.figures)
    except MonteCarloError as e:
        print(f"mavguide-sitl montecarlo-report: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------------------------------
# montecarlo-paper
# --------------------------------------------------------------------------------------------------
def add_arguments_paper(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--runs", type=_positive_int, default=100, help="runs per campaign (default 100)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0, as in docs/montecarlo.md)")
    p.add_argument("--presets", default="arducopter,paper",
                   help="attitude-gain presets to fly, comma separated (default arducopter,paper)")
    p.add_argument("--figures", metavar="DIR",
                   help="also copy Figs. 3 and 4 of docs/montecarlo.md (first preset) here")
    p.add_argument("--mission", metavar="FILE", help=argparse.SUPPRESS)
    p.add_argument("--obstacles", metavar="FILE", help=argparse.SUPPRESS)
    _add_common_flight_options(p, gains=False)
    p.set_defaults(gains="arducopter")


def main_paper(args: argparse.Namespace) -> int:
    from mavguide.config import ConfigError

    presets = [x.strip() for x in args.presets.split(",") if x.strip()]
    bad = [x for x in presets if x not in ("arducopter", "paper")]
    if bad or not presets:
        print(f"mavguide-sitl montecarlo-paper: unknown preset(s) {bad} (arducopter, paper)", file=sys.stderr)
        return 2
    try:
        _check_out(args.out)
        if args.figures:
            _check_out(args.figures)
            _require_matplotlib()
        for beta in (0.0, 1.5):  # every input checked before anything is flown or written
            fit_box(load_scenario(args.mission, args.obstacles, _guidance_config(args, beta)),
                    _guidance_config(args, beta), None)
        out = prepare_out_dir(args.out)
        sections = []
        for preset in presets:
            dirs = []
            summaries = []
            for beta in (0.0, 1.5):
                args.gains = preset
                guidance = _guidance_config(args, beta)
                scenario = load_scenario(args.mission, args.obstacles, guidance)
                guidance = fit_box(scenario, guidance, None)
                scenario, _ = plan_scenario(scenario, guidance)   # the same pipeline (paper: as planned)
                settings = _settings(args, guidance, args.runs, args.seed)
                settings.validate()
                d = prepare_out_dir(out / preset / f"beta{beta:g}")
                s = _run_one(scenario, settings, d, args, time.monotonic(), f"{preset} beta={beta:g}")
                print(f"{preset}: {_one_line(s)}")
                dirs.append(d)
                summaries.append(s)
            report = write_report(dirs[0], dirs[1], out / preset)
            print(f"wrote {report}")
            sections.append((preset, summaries))
        titles = [f"{p}, β = {s['beta_m']:g} m" for p, ss in sections for s in ss]
        table = report_table([s for _, ss in sections for s in ss], titles)
        from sitl.montecarlo import _atomic_write

        text = ("# Monte Carlo of the paper's Section 4\n\n"
                "Each campaign's wall time is counted from its own start (imports excluded).\n\n" + table)
        _atomic_write(out / "report.md", lambda f: f.write(text), mode="w")
        print(f"wrote {out / 'report.md'}")
        if args.figures:
            fig_dir = prepare_out_dir(args.figures)
            src = out / presets[0]
            for name in ("fig3_trajectories_3d.png", "fig4_top_views.png"):
                if (src / name).is_file():
                    shutil.copyfile(src / name, fig_dir / name)
            print(f"copied Fig. 3 and Fig. 4 to {fig_dir}")
    except (ConfigError, MonteCarloError) as e:
        print(f"mavguide-sitl montecarlo-paper: {e}", file=sys.stderr)
        return 2
    return 0


def _sweep_add(p: argparse.ArgumentParser) -> None:
    from sitl import montecarlo_sweep

    montecarlo_sweep.add_arguments(p)


def _sweep_main(args: argparse.Namespace) -> int:
    from sitl import montecarlo_sweep

    return montecarlo_sweep.main(args)


def _layouts_add(p: argparse.ArgumentParser) -> None:
    from sitl import montecarlo_layouts

    montecarlo_layouts.add_arguments(p)


def _layouts_main(args: argparse.Namespace) -> int:
    from sitl import montecarlo_layouts

    return montecarlo_layouts.main(args)


def _link_add(p: argparse.ArgumentParser) -> None:
    from sitl import montecarlo_link

    montecarlo_link.add_arguments(p)


def _link_main(args: argparse.Namespace) -> int:
    from sitl import montecarlo_link

    return montecarlo_link.main(args)


# --------------------------------------------------------------------------------------------------
# Standalone entry point and the names sitl.cli may look up
# --------------------------------------------------------------------------------------------------
SUBCOMMANDS = {
    "montecarlo": (add_arguments_montecarlo, main_montecarlo, "fly a Monte Carlo campaign in-process"),
    "montecarlo-report": (add_arguments_report, main_report, "compare two Monte Carlo campaigns"),
    "montecarlo-paper": (add_arguments_paper, main_paper,
                         "the paper's Section 4: beta 0 and 1.5 campaigns, both gain presets, report"),
    "montecarlo-layouts": (_layouts_add, _layouts_main,
                           "the paper's method and the recommended profile on layouts beyond the paper's, "
                           "beside check's prediction"),
    "montecarlo-sweep": (_sweep_add, _sweep_main,
                         "one campaign per value of GuidanceConfig fields (--set F=V1,V2,...): "
                         "table and plots"),
    "montecarlo-link": (_link_add, _link_main,
                        "the paper scenario over a lossy, slow link: paper, recommended and delay-aware "
                        "guidance against latency and loss"),
}

# sitl.cli's convention is add_arguments(parser) / main(args) per subcommand; these dispatch on the
# subcommand name (argparse's prog ends with it).


def add_arguments(p: argparse.ArgumentParser, name: str | None = None) -> None:
    name = name or p.prog.split()[-1]
    add, _, _ = SUBCOMMANDS.get(name, SUBCOMMANDS["montecarlo"])
    add(p)
    p.set_defaults(_mc_main=SUBCOMMANDS.get(name, SUBCOMMANDS["montecarlo"])[1])


def main(args: argparse.Namespace) -> int:
    fn = getattr(args, "_mc_main", main_montecarlo)
    return int(fn(args))


def cli(argv: Sequence[str] | None = None) -> int:
    from mavguide.cli import fix_negative_values

    t_start = process_start_monotonic()
    parser = argparse.ArgumentParser(prog="python -m sitl.montecarlo_cli",
                                     description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (add, fn, help_) in SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        add(sp)
        sp.set_defaults(_mc_main=fn)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(fix_negative_values(argv, ["--wind", "--start"]))
    args.t_start = t_start
    try:
        return int(args._mc_main(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(cli())
