"""``mavguide-sitl montecarlo-sweep``: one Monte Carlo campaign per value of GuidanceConfig fields.

``--set perception_m=0,0.5,1,1.5,2,3 [--set speed_mps=2,3] [--gains arducopter,paper] --runs 100
--out DIR`` flies one campaign (sitl.montecarlo, the paper scenario unless --mission/--obstacles)
per point of the grid of every ``--set`` list and every attitude-gain preset, then writes

* ``DIR/<preset>_<field>=<value>.../`` each campaign's summary.json and runs.npz;
* ``DIR/sweep.csv``, ``DIR/sweep.md`` and ``DIR/sweep.json``: one row per campaign (collided runs,
  max penetration, min clearance, completion, mission time, solver statuses, CPU-s per run);
* with matplotlib (the ``plot`` extra; ``--no-plots`` without): ``DIR/sweep.png`` (each figure against
  the first swept field, one line per preset and other field values) and ``DIR/collision_rate.png``.

Every grid point is validated (field names against GuidanceConfig, values by its validation, the
mission against each point's position box) before anything is flown. The sweep is flown into a
hidden folder beside DIR and renamed to DIR only when complete: a failed or interrupted sweep leaves
no DIR. Exit status: 0 done, 2 unusable input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import copy
import csv
import io
import itertools
import json
import math
import re
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl.montecarlo import MonteCarloError, _atomic_write, _umask

GAIN_PRESETS = ("arducopter", "paper")


@dataclass(frozen=True)
class SweepAxis:
    field: str
    texts: tuple[str, ...]      # as written on the command line (one per value)
    values: tuple[Any, ...]     # as YAML reads them


@dataclass(frozen=True)
class SweepPoint:
    gains: str
    settings: dict[str, Any]    # field -> value of this grid point
    texts: dict[str, str]       # field -> the value as written

    def name(self) -> str:
        parts = [self.gains] + [f"{k}={v}" for k, v in self.texts.items()]
        return re.sub(r"[^A-Za-z0-9._=+-]", "", "_".join(parts))

    def label(self) -> str:
        return " ".join([self.gains] + [f"{k}={v}" for k, v in self.texts.items()])


# sweepable settings of the campaign's radio link (sitl.mc_link.LinkSettings) -> their option
LINK_FIELDS = {"loss_pct": "loss", "latency_ms": "latency", "jitter_ms": "jitter"}


def split_values(text: str) -> list[str]:
    """``0,0.5,[1,2]`` -> ["0", "0.5", "[1,2]"]: commas inside brackets or braces do not split."""
    out: list[str] = []
    depth = 0
    cur = ""
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    out.append(cur.strip())
    return out


def parse_axes(items: list[str]) -> list[SweepAxis]:
    """The ``--set FIELD=V1,V2,...`` options; ConfigError naming the option for an unknown field, a
    value YAML cannot read, an empty value or a field given twice."""
    import yaml

    from mavguide.config import ConfigError, GuidanceConfig

    axes: list[SweepAxis] = []
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE[,VALUE...]")
        key, text = (x.strip() for x in item.split("=", 1))
        if key not in GuidanceConfig.model_fields and key not in LINK_FIELDS:
            raise ConfigError(f"--set {key}: not a GuidanceConfig field nor a link setting "
                              f"(one of {', '.join(sorted([*GuidanceConfig.model_fields, *LINK_FIELDS]))})")
        if any(a.field == key for a in axes):
            raise ConfigError(f"--set {key}: given twice; list its values in one --set {key}=V1,V2,...")
        texts = split_values(text)
        values = []
        for t in texts:
            if t == "":
                raise ConfigError(f"--set {key}={text}: an empty value")
            try:
                values.append(yaml.safe_load(t))
            except yaml.YAMLError:
                raise ConfigError(f"--set {key}={t}: cannot read the value") from None
        axes.append(SweepAxis(key, tuple(texts), tuple(values)))
    if not axes:
        raise ConfigError("--set FIELD=V1,V2,...: at least one field to sweep")
    return axes


def grid(axes: list[SweepAxis], presets: list[str]) -> list[SweepPoint]:
    """Every preset x every combination of the axes' values (the first axis varies fastest last)."""
    points = []
    for g in presets:
        for combo in itertools.product(*[range(len(a.values)) for a in axes]):
            points.append(SweepPoint(
                gains=g,
                settings={a.field: a.values[i] for a, i in zip(axes, combo, strict=True)},
                texts={a.field: a.texts[i] for a, i in zip(axes, combo, strict=True)}))
    return points


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sitl.montecarlo_cli import _add_common_flight_options, _positive_float, _positive_int

    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (created; must not exist or be empty)")
    p.add_argument("--runs", type=_positive_int, default=100, help="runs per campaign (default 100)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed, the same for every point (default 0)")
    p.add_argument("--gains", default="arducopter",
                   help="attitude-gain presets, comma separated, each a series of the plots "
                        "(arducopter, paper; default arducopter)")
    p.add_argument("--mission", metavar="FILE", help="mission (default: the bundled paper.waypoints)")
    p.add_argument("--obstacles", metavar="FILE",
                   help="obstacles (default: the bundled paper-obstacles.yaml)")
    p.add_argument("--mission-box", type=_positive_float, default=None, metavar="MARGIN",
                   help="position box = the mission's bounding box + MARGIN m (default: the config's)")
    p.add_argument("--no-plots", dest="plots", action="store_false", help="only the tables")
    _add_common_flight_options(p, gains=False)
    for action in p._actions:        # --set here takes a list of values (the common option takes one)
        if action.dest == "overrides":
            action.help = ("a GuidanceConfig field and its values, e.g. --set perception_m=0,0.5,1 "
                           "(repeatable: the grid of every --set); vectors in brackets: "
                           "--set 'r_max_ned=[30,30,5],[40,40,5]'")


def _presets(text: str) -> list[str]:
    from mavguide.config import ConfigError

    presets = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in presets if x not in GAIN_PRESETS]
    if bad or not presets:
        raise ConfigError(f"--gains {text}: unknown preset(s) {', '.join(bad) or '(none)'} "
                          f"(one or more of {', '.join(GAIN_PRESETS)})")
    return list(dict.fromkeys(presets))


def _prepare(args: argparse.Namespace, point: SweepPoint) -> tuple[Any, Any]:
    """(scenario, settings) of one grid point; ConfigError naming the point if it cannot be flown."""
    from mavguide.config import ConfigError
    from sitl.montecarlo_cli import _guidance_config, _settings, fit_box, load_scenario, plan_scenario

    a = copy.copy(args)
    a.overrides = [f"{k}={v}" for k, v in point.texts.items() if k not in LINK_FIELDS]
    for k, v in point.settings.items():          # the link's settings go to the campaign, not guidance
        if k in LINK_FIELDS:
            setattr(a, LINK_FIELDS[k], float(v))
    a.gains = point.gains
    try:
        guidance = _guidance_config(a, None)
        scenario = load_scenario(args.mission, args.obstacles, guidance)
        guidance = fit_box(scenario, guidance, args.mission_box)
        scenario, _ = plan_scenario(scenario, guidance)
        settings = _settings(a, guidance, args.runs, args.seed)
        settings.validate()
    except (ConfigError, MonteCarloError) as e:
        where = ", ".join(f"{k}={v}" for k, v in point.texts.items())
        msg = str(e).removeprefix("--set: ")
        raise ConfigError(f"--set {where} ({point.gains}): {msg}") from None
    return scenario, settings


# ---------------------------------------------------------------------------------------------- table
METRICS = (   # (key, column title, format)
    ("collided_runs", "collided runs", "d"),
    ("collision_rate", "collision rate", ".2f"),
    ("max_penetration_m", "max penetration (m)", ".3f"),
    ("min_clearance_m", "min clearance (m)", ".3f"),
    ("completed", "completed", "d"),
    ("mission_time_median_s", "mission time median (s)", ".1f"),
    ("mission_time_max_s", "mission time max (s)", ".1f"),
)


def row_of(point: SweepPoint, summary: dict[str, Any]) -> dict[str, Any]:
    runs = int(summary["runs"])
    return {
        "campaign": point.name(),
        "gains": point.gains,
        **{k: point.settings[k] for k in point.settings},
        "runs": runs,
        "collided_runs": int(summary["collided_runs"]),
        "collision_rate": summary["collided_runs"] / runs if runs else None,
        "max_penetration_m": summary["max_penetration_m"],
        "min_clearance_m": summary["min_clearance_m"],
        "completed": int(summary["completed"]),
        "mission_time_median_s": summary["mission_time_s"]["median"],
        "mission_time_max_s": summary["mission_time_s"]["max"],
        "solver_status": dict(summary["solver_status"]),
        "cpu_s_per_run": summary.get("cpu_s_per_run"),
        "wall_s": summary["wall_s"],
    }


def _fmt(x: Any, fmt: str = "") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float) and not math.isfinite(x):
        return "n/a"
    if fmt and isinstance(x, int | float) and not isinstance(x, bool):
        return format(x, fmt)
    return str(x)


def _statuses(rows: list[dict[str, Any]]) -> list[str]:
    return sorted({k for r in rows for k in r["solver_status"]})


def tables(rows: list[dict[str, Any]], fields: list[str]) -> tuple[str, str]:
    """(CSV, Markdown) of the rows: the preset, the swept fields, the figures, a column per solver status."""
    statuses = _statuses(rows)
    head = (["gains", *fields, "runs"] + [t for _, t, _ in METRICS]
            + [f"steps {s}" for s in statuses] + ["CPU-s per run", "wall (s)"])

    def cells(r: dict[str, Any], *, md: bool) -> list[str]:
        return ([r["gains"], *[_fmt(r[f]) for f in fields], str(r["runs"])]
                + [_fmt(r[k], f) for k, _, f in METRICS]
                + [str(r["solver_status"].get(s, 0)) for s in statuses]
                + [_fmt(r["cpu_s_per_run"], ".3f"), _fmt(r["wall_s"], ".1f")])

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in rows:
        w.writerow(cells(r, md=False))
    align = "|" + "---|" * (1 + len(fields)) + "---:|" * (len(head) - 1 - len(fields))
    body = "".join("| " + " | ".join(cells(r, md=True)) + " |\n" for r in rows)
    md = "| " + " | ".join(head) + " |\n" + align + "\n" + body
    return buf.getvalue(), md


# ---------------------------------------------------------------------------------------------- plots
PANELS = (   # (row key or callable name, y label)
    ("collision_rate_pct", "collided runs (%)"),
    ("max_penetration_m", "max penetration (m)"),
    ("min_clearance_m", "min clearance (m)"),
    ("completed_pct", "completed (%)"),
    ("mission_time_median_s", "mission time, median (s)"),
    ("not_solved_pct", "steps softened or braking (%)"),
)


def _panel_value(r: dict[str, Any], key: str) -> float:
    if key == "collision_rate_pct":
        return 100.0 * r["collided_runs"] / r["runs"]
    if key == "completed_pct":
        return 100.0 * r["completed"] / r["runs"]
    if key == "not_solved_pct":
        st = r["solver_status"]
        total = sum(st.values())
        return 100.0 * (st.get("softened", 0) + st.get("braking", 0)) / total if total else math.nan
    v = r[key]
    return math.nan if v is None else float(v)


GAINS_LABEL = {"arducopter": "ArduCopter-like (Kp 100, Kd 20)", "paper": "paper (Kp 20, Kd 8)"}


def _series(rows: list[dict[str, Any]], x_field: str, fields: list[str]) -> dict[str, list[dict[str, Any]]]:
    others = [f for f in fields if f != x_field]
    out: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        name = " ".join([GAINS_LABEL.get(r["gains"], r["gains"])] + [f"{f}={r[f]}" for f in others])
        out.setdefault(name, []).append(r)
    return out


def _x(values: list[Any]) -> tuple[list[float], list[str] | None]:
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    labels = list(dict.fromkeys(str(v) for v in values))
    return [float(labels.index(str(v))) for v in values], labels


def write_plots(rows: list[dict[str, Any]], fields: list[str], x_field: str, out: Path,
                title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = _series(rows, x_field, fields)
    written = []
    fig, axs = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for ax, (key, ylabel) in zip(axs.flat, PANELS, strict=True):
        labels = None
        for name, rs in series.items():
            xs, labels = _x([r[x_field] for r in rs])
            ax.plot(xs, [_panel_value(r, key) for r in rs], marker="o", label=name)
        if labels is not None:
            ax.set_xticks(range(len(labels)), labels)
        if key.endswith("_pct"):
            ax.set_ylim(-3, 103)
        ax.set_xlabel(x_field)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axs.flat[0].legend(fontsize=8)
    fig.suptitle(title)
    path = out / "sweep.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)

    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    labels = None
    for name, rs in series.items():
        xs, labels = _x([r[x_field] for r in rs])
        ax.plot(xs, [_panel_value(r, "collision_rate_pct") for r in rs], marker="o", label=name)
    if labels is not None:
        ax.set_xticks(range(len(labels)), labels)
    ax.set_xlabel("β, perception radius (m)" if x_field == "perception_m" else x_field)
    ax.set_ylabel("collided runs (%)")
    ax.set_ylim(-3, 103)
    ax.grid(True, alpha=0.3)
    ax.legend(title="attitude loop", fontsize=8)
    ax.set_title(title, fontsize=9)
    path = out / "collision_rate.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


# ---------------------------------------------------------------------------------------------- main
def _check_target(out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise MonteCarloError(f"{out}: exists and is not a directory")
        if any(out.iterdir()):
            raise MonteCarloError(f"{out}: exists and is not empty (a sweep writes a new folder)")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise MonteCarloError(f"{parent}: no such directory for --out")


def main(args: argparse.Namespace) -> int:
    from mavguide.config import ConfigError
    from sitl.montecarlo_cli import _one_line, _require_matplotlib, _run_one

    out = Path(args.out)
    staging: Path | None = None
    try:
        _check_target(out)
        axes = parse_axes(args.overrides)
        presets = _presets(args.gains)
        points = grid(axes, presets)
        if args.plots:
            _require_matplotlib()
        prepared = [_prepare(args, pt) for pt in points]     # every point checked before any flight
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial",
                                        dir=out.parent if str(out.parent) else "."))
        staging.chmod(0o777 & ~_umask())     # mkdtemp's 0700: the folder gets the usual permissions
        fields = [a.field for a in axes]
        run_args = copy.copy(args)
        run_args.plots = False           # the sweep's plots, not every campaign's
        rows = []
        t0 = time.monotonic()
        for i, (pt, (scenario, settings)) in enumerate(zip(points, prepared, strict=True), start=1):
            d = staging / pt.name()
            d.mkdir()
            s = _run_one(scenario, settings, d, run_args, time.monotonic(),
                         f"sweep {i}/{len(points)} {pt.label()}")
            rows.append(row_of(pt, s))
            print(f"[{i}/{len(points)}] {pt.label()}: {_one_line(s)}", flush=True)
        csv_text, md_table = tables(rows, fields)
        x_field = next((a.field for a in axes if len(a.values) > 1), fields[0])
        title = (f"{args.runs} runs per point, seed {args.seed}, "
                 f"{Path(args.mission).name if args.mission else 'paper.waypoints'} / "
                 f"{Path(args.obstacles).name if args.obstacles else 'paper-obstacles.yaml'}")
        _atomic_write(staging / "sweep.csv", lambda f: f.write(csv_text), mode="w")
        md = (f"# Monte Carlo sweep\n\n{title}; one campaign per row (its folder: `campaign`).\n\n"
              + md_table)
        _atomic_write(staging / "sweep.md", lambda f: f.write(md), mode="w")
        meta = {"fields": fields, "gains": presets, "runs": args.runs, "seed": args.seed,
                "wall_s": time.monotonic() - t0, "rows": rows}
        _atomic_write(staging / "sweep.json",
                      lambda f: f.write(json.dumps(meta, indent=2, allow_nan=False) + "\n"), mode="w")
        if args.plots:
            write_plots(rows, fields, x_field, staging, title)
        if out.exists():
            out.rmdir()          # empty (checked above)
        staging.rename(out)
        staging = None
    except (ConfigError, MonteCarloError) as e:
        print(f"mavguide-sitl montecarlo-sweep: {e}", file=sys.stderr)
        return 2
    finally:
        if staging is not None:     # failed or interrupted: nothing half-written is left
            shutil.rmtree(staging, ignore_errors=True)
    print(f"wrote {out / 'sweep.md'}, {out / 'sweep.csv'}"
          + (f", {out / 'sweep.png'}, {out / 'collision_rate.png'}" if args.plots else ""))
    return 0
