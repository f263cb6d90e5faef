"""The Monte Carlo over a radio link (issue 14 part 1): sitl/mc_link.py wired into the campaign, and
``mavguide-sitl montecarlo-link``. Expected values come from the link's definition, not the code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavguide.config import GuidanceConfig
from mavguide.guidance.polytope import Polytope
from sitl.mc_link import LinkSettings
from sitl.montecarlo import CampaignSettings, Scenario, run_campaign

WAYPOINTS = np.array([[0.0, 0.0, -2.0], [4.0, 0.0, -2.0], [4.0, 2.0, -2.0]])
FAR_BOX = Polytope.box([10.0, -1.0, -4.0], [11.0, 1.0, 0.0], name="far")
SCENARIO = Scenario(waypoints_ned=WAYPOINTS, obstacles=(FAR_BOX,), obstacle_names=("far",))


def settings(link: LinkSettings, guidance: GuidanceConfig | None = None, runs: int = 3) -> CampaignSettings:
    return CampaignSettings(runs=runs, seed=5, guidance=guidance or GuidanceConfig(), max_time_s=12.0,
                            settle_s=0.5, link=link)


def test_a_link_that_loses_and_delays_nothing_flies_the_perfect_links_runs_exactly() -> None:
    """The link's path with a loss too small to happen: every sample reaches the guidance at once and
    every command the vehicle at once, so the flights are the perfect link's, bit for bit."""
    perfect = run_campaign(SCENARIO, settings(LinkSettings()), workers=1)
    plumbed = run_campaign(SCENARIO, settings(LinkSettings(loss_pct=1e-12)), workers=1)
    for a, b in zip(perfect.runs, plumbed.runs, strict=True):
        np.testing.assert_array_equal(a.p_ned, b.p_ned)
        np.testing.assert_array_equal(a.u_ned, b.u_ned)


def test_the_link_is_seeded_per_run_and_changes_the_flight() -> None:
    link = LinkSettings(loss_pct=20, latency_ms=50, jitter_ms=20)
    a = run_campaign(SCENARIO, settings(link), workers=1)
    b = run_campaign(SCENARIO, settings(link), workers=1)
    perfect = run_campaign(SCENARIO, settings(LinkSettings()), workers=1)
    for ra, rb, rp in zip(a.runs, b.runs, perfect.runs, strict=True):
        np.testing.assert_array_equal(ra.p_ned, rb.p_ned)
        assert not np.array_equal(ra.p_ned, rp.p_ned)
        # 20 % of the samples lost: about a fifth fewer guidance steps than the perfect link's
        steps, steps_p = sum(ra.status_counts.values()), sum(rp.status_counts.values())
        assert steps < steps_p


def test_a_command_arrives_no_sooner_than_the_latency() -> None:
    """100 ms each way, no jitter: the vehicle's first command from the guidance (its force leaving
    the initial hover value) arrives 0.2 s after the first sample (at 0 s), not before."""
    one = run_campaign(SCENARIO, settings(LinkSettings(latency_ms=100), runs=1), workers=1).runs[0]
    ref = run_campaign(SCENARIO, settings(LinkSettings(), runs=1), workers=1).runs[0]

    hover = np.array([0.0, 0.0, -GuidanceConfig().mass_kg * GuidanceConfig().gravity_mps2])

    def first_change(r: Any) -> float:
        moved = np.flatnonzero(np.any(np.abs(r.u_ned - hover) > 1e-9, axis=1))
        return float(r.t_s[moved[0]])
    assert first_change(ref) == 0.0                     # the perfect link: the first sample's command
    assert first_change(one) == pytest.approx(0.2, abs=1e-9)


def test_montecarlo_link_command_writes_its_table(tmp_path: Path) -> None:
    out = tmp_path / "link"
    r = subprocess.run([sys.executable, "-m", "sitl", "montecarlo-link", "--out", str(out), "--runs", "2",
                        "--latencies", "0,100", "--losses", "20", "--guidances", "paper,delay-aware",
                        "--no-figure", "--workers", "1", "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = json.loads((out / "link.json").read_text())
    assert [(x["grid"], x["value"], x["guidance"]) for x in rows] == [
        ("latency", 0.0, "paper"), ("latency", 0.0, "delay-aware"),
        ("latency", 100.0, "paper"), ("latency", 100.0, "delay-aware"),
        ("loss", 20.0, "paper"), ("loss", 20.0, "delay-aware")]
    assert all(x["campaign"]["runs"] == 2 for x in rows)
    md = (out / "link.md").read_text()
    assert "| loss 20 %, 50 ± 20 ms | delay-aware |" in md
    bad = subprocess.run([sys.executable, "-m", "sitl", "montecarlo-link", "--out", str(tmp_path / "b"),
                          "--losses", "120", "--no-figure"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "loss_pct must be within 0..100" in bad.stderr
    assert not (tmp_path / "b").exists()
