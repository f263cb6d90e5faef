"""``mavguide-sitl montecarlo-layouts``: the paper's method and the recommended profile on layouts
beyond the paper's, each beside what ``mavguide check`` predicts for it (issue 10's evidence).

For every layout (:data:`LAYOUTS`: the paper's own, boxes beyond the corners, legs blocked, a gap and
a slalom, a real mission with a tree in the leg and a wall beyond its end) and every profile
(``paper``, ``recommended``): the check's verdict from the flight-plan pipeline (detours and the
prediction on the design model, :mod:`mavguide.planning`), then a Monte Carlo campaign of ``--runs``
runs on the SITL's physics with the Table 1 uncertainty and the paper's gusts, flying the planned
waypoints. Writes ``DIR/<layout>-<profile>/`` (summary.json, runs.npz), ``DIR/layouts.md`` (one table),
``DIR/layouts.json`` and, with matplotlib, ``DIR/layouts.png`` (top views of every campaign).

Exit status: 0 done, 2 unusable input, with a one-line message.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl.montecarlo import MonteCarloError, _atomic_write, prepare_out_dir

PROFILES = ("paper", "recommended")


@dataclass(frozen=True)
class Layout:
    name: str
    mission: str          # bundled file name (mavguide.files.bundled_path)
    obstacles: str
    box_margin_m: float | None   # None: the paper's position box (GuidanceConfig), else mission box + margin
    what: str


LAYOUTS = (
    Layout("paper", "paper.waypoints", "paper-obstacles.yaml", None,
           "the paper's square and obstacles (issue 5)"),
    Layout("corners", "paper.waypoints", "layout-corners.yaml", None,
           "boxes 1 m beyond w2 and w3, nothing beside the legs"),
    Layout("blocked", "paper.waypoints", "layout-blocked.yaml", None, "boxes across legs 1 and 3"),
    Layout("gap", "paper.waypoints", "layout-gap.yaml", None, "a 1.6 m gap on leg 2, a slalom on leg 3"),
    Layout("4belito", "4belito.waypoints", "layout-4belito.yaml", 5.0,
           "a real mission: a tree in the leg, a wall 1.5 m beyond the end"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--runs", type=int, default=100, help="runs per campaign (default 100)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--layouts", default=",".join(x.name for x in LAYOUTS),
                   help="comma-separated layouts (default: all: " + ", ".join(x.name for x in LAYOUTS) + ")")
    p.add_argument("--no-figure", dest="figure", action="store_false", help="no layouts.png")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU cores)")
    p.add_argument("--hover-throttle", choices=("true", "nominal"), default="true",
                   help="the hover throttle the guidance flies with: each drawn vehicle's own (default: "
                        "what the service flies, MOT_THST_HOVER refined in the take-off climb) or the "
                        "nominal one for every vehicle (issue 5's campaigns)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _verdict(planned: Any) -> dict[str, Any]:
    pred = planned.prediction
    closest = None
    if pred is not None and pred.obstacles:
        o = min(pred.obstacles, key=lambda x: x.closest_m - x.depth_m)
        closest = {"name": o.name, "closest_m": o.closest_m, "depth_m": o.depth_m}
    return {
        "flyable": not planned.problems,
        "problems": list(planned.problems),
        "inserted_waypoints": int(np.count_nonzero(planned.inserted)),
        "predicted_closest": closest,
        "predicted_final_overshoot_m": (pred.waypoints[-1].overshoot_m
                                        if pred is not None and pred.waypoints else None),
        "predicted_mission_time_s": None if pred is None else pred.mission_time_s,
    }


def run_layout(layout: Layout, profile: str, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """One (layout, profile): check's verdict, then the campaign; returns the table row's data."""
    from mavguide.config import GuidanceConfig
    from mavguide.files import bundled_path
    from mavguide.guidance.limits import vehicle_limits
    from sitl.montecarlo_cli import (
        _run_one,
        _settings,
        fit_box,
        load_scenario,
        plan_scenario,
    )

    guidance = vehicle_limits(GuidanceConfig(profile=profile))
    scenario = load_scenario(str(bundled_path(layout.mission)), str(bundled_path(layout.obstacles)), guidance)
    guidance = fit_box(scenario, guidance, layout.box_margin_m)
    _, checked = plan_scenario(scenario, guidance, predict=True)
    verdict = _verdict(checked)
    try:
        flown, _ = plan_scenario(scenario, guidance)
    except Exception as e:  # the planner found no path: nothing to fly (the check says why)
        return {"layout": layout.name, "profile": profile, "check": verdict, "campaign": None,
                "error": str(e)}
    args_run = argparse.Namespace(
        gains="arducopter", uncertainty=True, gusts=True, wind=(0.0, 0.0, 0.0),
        hover_throttle=args.hover_throttle,
        physics_hz=500.0, store_hz=50.0, max_time=60.0, settle=4.0, guard=0.0,
        workers=args.workers, chunk_size=None, quiet=args.quiet, plots=False)
    settings = _settings(args_run, guidance, args.runs, args.seed)
    settings.validate()
    d = prepare_out_dir(out / f"{layout.name}-{profile}")
    summary = _run_one(flown, settings, d, args_run, time.monotonic(), f"{layout.name} {profile}")
    keys = ("runs", "completed", "collided_runs", "max_penetration_m", "min_clearance_m",
            "max_final_overshoot_m", "mission_time_s", "position_box_violations", "input_limit_violations")
    return {"layout": layout.name, "profile": profile, "check": verdict,
            "campaign": {k: summary[k] for k in keys}, "dir": d.name}


def _fmt(x: Any, f: str) -> str:
    return "n/a" if x is None else format(x, f)


def table(rows: list[dict[str, Any]]) -> str:
    """One Markdown table: the check's verdict beside the Monte Carlo's result per layout and profile."""
    head = ("| layout | profile | check says | detour waypoints | predicted closest (m) | "
            "collided runs | max penetration (m) | min clearance (m) | completed | "
            "final overshoot max (m) | mission time median (s) |\n"
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    for r in rows:
        c, m = r["check"], r["campaign"]
        pc = c["predicted_closest"]
        closest = "n/a" if pc is None else (f"inside {pc['name']} {pc['depth_m']:.2f}" if pc["depth_m"] > 0
                                            else f"{pc['closest_m']:.2f} ({pc['name']})")
        says = "flyable" if c["flyable"] else "**not flyable**"
        if m is None:
            lines.append(f"| {r['layout']} | {r['profile']} | {says} | {c['inserted_waypoints']} | "
                         f"{closest} | not flown: no path | | | | | |")
            continue
        lines.append(
            f"| {r['layout']} | {r['profile']} | {says} | {c['inserted_waypoints']} | {closest} | "
            f"{m['collided_runs']}/{m['runs']} | {_fmt(m['max_penetration_m'], '.2f')} | "
            f"{_fmt(m['min_clearance_m'], '.2f')} | {m['completed']}/{m['runs']} | "
            f"{_fmt(m['max_final_overshoot_m'], '.2f')} | {_fmt(m['mission_time_s']['median'], '.1f')} |")
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], out: Path, path: Path) -> Path:
    """Top views: one column per layout, the paper profile above the recommended one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sitl import figures as figs
    from sitl.montecarlo import load_campaign

    names = list(dict.fromkeys(r["layout"] for r in rows))
    fig, axes = plt.subplots(len(PROFILES), len(names), figsize=(3.4 * len(names), 6.6), squeeze=False)
    for r in rows:
        ax = axes[PROFILES.index(r["profile"])][names.index(r["layout"])]
        if r["campaign"] is None:
            ax.set_title(f"{r['layout']}, {r['profile']}: no path", fontsize=9)
            ax.axis("off")
            continue
        figs._top_view(ax, load_campaign(out / r["dir"]), "")
        m = r["campaign"]
        ax.set_title(f"{r['layout']}, {r['profile']}: {m['collided_runs']}/{m['runs']} collided", fontsize=9)
        ax.set_xlabel("N (m)", fontsize=8)
        ax.set_ylabel("E (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return figs._save(fig, path)


def main(args: argparse.Namespace) -> int:
    from mavguide.config import ConfigError

    wanted = [x.strip() for x in args.layouts.split(",") if x.strip()]
    known = {x.name: x for x in LAYOUTS}
    bad = [x for x in wanted if x not in known]
    if bad or not wanted:
        print(f"mavguide-sitl montecarlo-layouts: unknown layout(s) {bad} ({', '.join(known)})",
              file=sys.stderr)
        return 2
    if args.runs < 1:
        print("mavguide-sitl montecarlo-layouts: --runs must be at least 1", file=sys.stderr)
        return 2
    if args.figure:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("mavguide-sitl montecarlo-layouts: the figure needs matplotlib "
                  "(pip install 'mavguide[plot]'), or give --no-figure", file=sys.stderr)
            return 2
    try:
        out = prepare_out_dir(args.out)
        rows = []
        for name in wanted:
            for profile in PROFILES:
                row = run_layout(known[name], profile, args, out)
                m = row["campaign"]
                verdict = "flyable" if row["check"]["flyable"] else "NOT flyable"
                flown = ("not flown (no path)" if m is None else
                         f"{m['collided_runs']}/{m['runs']} collided, {m['completed']}/{m['runs']} completed")
                print(f"{name} {profile}: check {verdict}; {flown}", flush=True)
                rows.append(row)
        text = ("# Layouts beyond the paper: check's verdict and the Monte Carlo\n\n"
                "`mavguide-sitl montecarlo-layouts` "
                f"(runs {args.runs}, seed {args.seed}, ArduCopter-like attitude loop, Table 1 uncertainty, "
                f"the paper's gusts, hover throttle: {args.hover_throttle}).\n\n" + table(rows))
        _atomic_write(out / "layouts.md", lambda f: f.write(text), mode="w")
        _atomic_write(out / "layouts.json", lambda f: f.write(json.dumps(rows, indent=1)), mode="w")
        print(f"wrote {out / 'layouts.md'} and {out / 'layouts.json'}")
        if args.figure:
            print(f"wrote {figure(rows, out, out / 'layouts.png')}")
    except (ConfigError, MonteCarloError) as e:
        print(f"mavguide-sitl montecarlo-layouts: {e}", file=sys.stderr)
        return 2
    return 0
