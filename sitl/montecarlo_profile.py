"""Where a chunk's CPU time goes: ``python -m sitl.montecarlo_profile [--runs 50] [--beta 1.5]``.

Flies one chunk of the paper scenario in this process and prints its CPU seconds (``thread_time``)
split into ``Guidance.step`` (the guidance, issue 12 part 3), ``QuadBatch.step`` (the batch physics at
500 Hz) and the rest of the chunk's loop (set-up, the commands, storing and accounting), as in
docs/montecarlo.md's "Speed and scale". The two steps are timed by wrapping them; the wrappers'
own cost (under 1 µs a call) falls into the rest.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any


def profile_chunk(runs: int, beta: float) -> dict[str, float]:
    from mavguide.config import GuidanceConfig
    from mavguide.guidance.guidance import Guidance
    from mavguide.guidance.limits import vehicle_limits
    from sitl.montecarlo import CampaignSettings, run_campaign
    from sitl.montecarlo_cli import fit_box, load_scenario, plan_scenario
    from sitl.physics import QuadBatch

    cfg = vehicle_limits(GuidanceConfig(perception_m=beta))
    scenario = load_scenario(None, None, cfg)
    cfg = fit_box(scenario, cfg, None)
    scenario, _ = plan_scenario(scenario, cfg)
    spent = {"guidance": 0.0, "physics": 0.0}

    def timed(fn: Callable[..., Any], key: str) -> Callable[..., Any]:
        def wrapper(*a: Any, **k: Any) -> Any:
            t = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                spent[key] += time.thread_time() - t
        return wrapper

    originals = (Guidance.step, QuadBatch.step)
    Guidance.step = timed(Guidance.step, "guidance")      # type: ignore[method-assign]
    QuadBatch.step = timed(QuadBatch.step, "physics")     # type: ignore[method-assign]
    try:
        t0 = time.thread_time()
        run_campaign(scenario, CampaignSettings(runs=runs, guidance=cfg), workers=1, chunk_size=runs)
        total = time.thread_time() - t0
    finally:
        Guidance.step, QuadBatch.step = originals         # type: ignore[method-assign]
    return {"total": total, "guidance_step": spent["guidance"], "quadbatch_step": spent["physics"],
            "rest": total - spent["guidance"] - spent["physics"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.montecarlo_profile", description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=50, help="runs in the chunk (default 50)")
    p.add_argument("--beta", type=float, default=1.5, help="perception radius (default 1.5 m)")
    args = p.parse_args(argv)
    r = profile_chunk(max(1, args.runs), args.beta)
    print(f"chunk of {args.runs} runs: {r['total']:.2f} CPU-s; Guidance.step {r['guidance_step']:.2f}, "
          f"QuadBatch.step {r['quadbatch_step']:.2f}, the rest {r['rest']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
