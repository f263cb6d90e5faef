"""``mavguide-sitl montecarlo-link``: the guidance over a lossy, slow radio link, as statistics
(issue 14 part 1).

The paper scenario (the bundled square and obstacles) flown by the in-process Monte Carlo with the
link of :mod:`sitl.mc_link` (the SITL's loss / latency / jitter filter on simulated time, per run
and seeded) on the sample path and the command path, for three guidances:

* ``paper``: the paper's method (its defaults);
* ``recommended``: ``profile: recommended`` without the delay compensation;
* ``delay-aware``: ``profile: recommended`` (which has ``delay_compensation``): the MPC flies from the
  state predicted for when its command acts (:mod:`mavguide.guidance.delay`), told the link's round
  trip as the service measures it with TIMESYNC.

Two grids: the latency (both ways) at 0 % loss, and the loss (both ways) at 50 ± 20 ms.
Writes ``DIR/<grid>-<value>-<guidance>/`` (summary.json, runs.npz), ``DIR/link.md`` (one table),
``DIR/link.json`` and, with matplotlib, ``DIR/link.png`` (collision rate and least clearance against
latency and against loss). Exit status: 0 done, 2 unusable input, with a one-line message.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl.montecarlo import MonteCarloError, _atomic_write, prepare_out_dir

GUIDANCES = ("paper", "recommended", "delay-aware")
LATENCIES_MS = (0.0, 50.0, 100.0, 150.0, 200.0)
LOSSES_PCT = (0.0, 10.0, 20.0, 30.0, 40.0)
JITTER_MS = 20.0               # on a latency of at least that much (the SITL e2e test's 50 +- 20 ms)
LOSS_GRID_LATENCY_MS = 50.0


@dataclass(frozen=True)
class Point:
    grid: str                  # "latency" | "loss"
    loss_pct: float
    latency_ms: float
    jitter_ms: float

    @property
    def value(self) -> float:
        return self.latency_ms if self.grid == "latency" else self.loss_pct

    @property
    def label(self) -> str:
        return f"{self.grid}-{self.value:g}"


def points(latencies: tuple[float, ...] = LATENCIES_MS,
           losses: tuple[float, ...] = LOSSES_PCT) -> list[Point]:
    out = [Point("latency", 0.0, lat, min(JITTER_MS, lat)) for lat in latencies]
    out += [Point("loss", loss, LOSS_GRID_LATENCY_MS, JITTER_MS) for loss in losses]
    return out


def guidance_config(name: str) -> Any:
    from mavguide.config import GuidanceConfig
    from mavguide.guidance.limits import vehicle_limits

    if name == "paper":
        return GuidanceConfig()
    cfg = GuidanceConfig(profile="recommended")
    if name == "recommended":
        cfg = cfg.model_copy(update={"delay_compensation": False})
    return vehicle_limits(cfg)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--runs", type=int, default=100, help="runs per campaign (default 100)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--latencies", default=",".join(f"{x:g}" for x in LATENCIES_MS), metavar="MS,...",
                   help="the latency grid, ms both ways, at 0 %% loss (default 0,50,100,150,200)")
    p.add_argument("--losses", default=",".join(f"{x:g}" for x in LOSSES_PCT), metavar="PCT,...",
                   help=f"the loss grid, %% both ways, at {LOSS_GRID_LATENCY_MS:g} ± {JITTER_MS:g} ms "
                        "(default 0,10,20,30,40)")
    p.add_argument("--guidances", default=",".join(GUIDANCES),
                   help="which guidances (default all: " + ", ".join(GUIDANCES) + ")")
    p.add_argument("--no-figure", dest="figure", action="store_false", help="no link.png")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU cores)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def run_point(point: Point, name: str, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    from sitl.montecarlo_cli import _run_one, _settings, load_scenario, plan_scenario

    guidance = guidance_config(name)
    scenario = load_scenario(None, None, guidance)
    flown, _ = plan_scenario(scenario, guidance)
    run_args = argparse.Namespace(
        gains="arducopter", uncertainty=True, gusts=True, wind=(0.0, 0.0, 0.0), hover_throttle="nominal",
        physics_hz=500.0, store_hz=50.0, max_time=60.0, settle=4.0, guard=0.0,
        loss=point.loss_pct, latency=point.latency_ms, jitter=point.jitter_ms,
        workers=args.workers, chunk_size=None, quiet=args.quiet, plots=False)
    settings = _settings(run_args, guidance, args.runs, args.seed)
    settings.validate()
    d = prepare_out_dir(out / f"{point.label}-{name}")
    s = _run_one(flown, settings, d, run_args, time.monotonic(), f"{point.label} {name}")
    keys = ("runs", "completed", "collided_runs", "max_penetration_m", "min_clearance_m",
            "max_final_overshoot_m", "mission_time_s")
    return {"grid": point.grid, "value": point.value, "loss_pct": point.loss_pct,
            "latency_ms": point.latency_ms, "jitter_ms": point.jitter_ms, "guidance": name,
            "campaign": {k: s[k] for k in keys}, "dir": d.name}


def _fmt(x: Any, f: str) -> str:
    return "n/a" if x is None else format(x, f)


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| link | guidance | collided runs | max penetration (m) | min clearance (m) | completed | "
            "mission time median (s) |\n|---|---|---:|---:|---:|---:|---:|\n")
    lines = []
    for r in rows:
        m = r["campaign"]
        link = f"loss {r['loss_pct']:g} %, {r['latency_ms']:g} ± {r['jitter_ms']:g} ms"
        lines.append(f"| {link} | {r['guidance']} | {m['collided_runs']}/{m['runs']} | "
                     f"{_fmt(m['max_penetration_m'], '.2f')} | {_fmt(m['min_clearance_m'], '.2f')} | "
                     f"{m['completed']}/{m['runs']} | {_fmt(m['mission_time_s']['median'], '.1f')} |")
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Collision rate and least clearance against latency (left) and loss (right), one line a guidance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sitl import figures as figs

    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex="col")
    for col, (grid, xlabel) in enumerate((("latency", "latency both ways (ms), 0 % loss"),
                                          ("loss", f"loss both ways (%), {LOSS_GRID_LATENCY_MS:g} ± "
                                                   f"{JITTER_MS:g} ms"))):
        for name in dict.fromkeys(r["guidance"] for r in rows):
            rs = sorted((r for r in rows if r["grid"] == grid and r["guidance"] == name),
                        key=lambda r: r["value"])
            if not rs:
                continue
            x = [r["value"] for r in rs]
            rate = [100.0 * r["campaign"]["collided_runs"] / r["campaign"]["runs"] for r in rs]
            clear = [r["campaign"]["min_clearance_m"] for r in rs]
            axes[0][col].plot(x, rate, marker="o", label=name)
            axes[1][col].plot(x, clear, marker="o", label=name)
        axes[0][col].set_ylabel("runs entering an obstacle (%)")
        axes[1][col].set_ylabel("least clearance over the runs (m)")
        axes[1][col].axhline(0.0, color="k", lw=0.8)
        axes[1][col].set_xlabel(xlabel)
        axes[0][col].legend(fontsize=8)
        axes[0][col].grid(alpha=0.3)
        axes[1][col].grid(alpha=0.3)
    fig.suptitle("The paper scenario over a lossy, slow link (mavguide-sitl montecarlo-link)", fontsize=10)
    fig.tight_layout()
    return figs._save(fig, path)


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise MonteCarloError(f"--{what}: expected numbers separated by commas, got {text!r}") from None
    if not vals:
        raise MonteCarloError(f"--{what}: no value")
    return vals


def main(args: argparse.Namespace) -> int:
    from mavguide.config import ConfigError

    try:
        wanted = [x.strip() for x in args.guidances.split(",") if x.strip()]
        bad = [x for x in wanted if x not in GUIDANCES]
        if bad or not wanted:
            raise MonteCarloError(f"--guidances: unknown {bad} (of {', '.join(GUIDANCES)})")
        if args.runs < 1:
            raise MonteCarloError("--runs must be at least 1")
        grid = points(_floats(args.latencies, "latencies"), _floats(args.losses, "losses"))
        for pt in grid:        # every point checked before the first campaign flies
            from sitl.mc_link import LinkSettings

            try:
                LinkSettings(pt.loss_pct, pt.latency_ms, pt.jitter_ms)
            except ValueError as e:
                raise MonteCarloError(f"{pt.label}: {e}") from None
        if args.figure:
            try:
                import matplotlib  # noqa: F401
            except ImportError:
                raise MonteCarloError("the figure needs matplotlib (pip install 'mavguide[plot]'), or give "
                                      "--no-figure") from None
        out = prepare_out_dir(args.out)
        rows = []
        flown: dict[tuple[float, float, float, str], dict[str, Any]] = {}
        for pt in grid:
            for name in wanted:
                key = (pt.loss_pct, pt.latency_ms, pt.jitter_ms, name)
                if key in flown:       # a point of both grids (0 % loss at 50 ms) is flown once
                    row = {**flown[key], "grid": pt.grid, "value": pt.value}
                    rows.append(row)
                    continue
                row = flown[key] = run_point(pt, name, args, out)
                m = row["campaign"]
                print(f"{pt.label} {name}: {m['collided_runs']}/{m['runs']} collided, "
                      f"{m['completed']}/{m['runs']} completed, min clearance "
                      f"{_fmt(m['min_clearance_m'], '.2f')} m", flush=True)
                rows.append(row)
        text = ("# The guidance over a lossy, slow link\n\n`mavguide-sitl montecarlo-link` "
                f"(runs {args.runs}, seed {args.seed}; the paper scenario, ArduCopter-like attitude loop, "
                "Table 1 uncertainty, the paper's gusts, nominal hover throttle).\n\n" + table(rows))
        _atomic_write(out / "link.md", lambda f: f.write(text), mode="w")
        _atomic_write(out / "link.json", lambda f: f.write(json.dumps(rows, indent=1)), mode="w")
        print(f"wrote {out / 'link.md'} and {out / 'link.json'}")
        if args.figure:
            print(f"wrote {figure(rows, out / 'link.png')}")
    except (ConfigError, MonteCarloError) as e:
        print(f"mavguide-sitl montecarlo-link: {e}", file=sys.stderr)
        return 2
    return 0
