"""The Monte Carlo's link (sitl/mc_link.py): the SITL's loss / latency / jitter on simulated time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.mc_link import LinkSettings, RunLink


def test_latency_and_jitter_bound_every_delivery_and_a_flow_stays_in_order() -> None:
    link = RunLink(LinkSettings(latency_ms=50, jitter_ms=20), seed=1)
    sent = {}
    for k in range(200):                       # a sample every 0.1 s
        t = 0.1 * k
        link.send_sample(t, np.array([k, 0.0, 0.0]), np.zeros(3))
        sent[k] = t
    got: list[tuple[float, int]] = []
    t = 0.0
    while math.isfinite(link.next_s()):
        t = link.next_s()
        got += [(t, int(p[0][0])) for kind, p in link.due(t)]
    assert [k for _, k in got] == list(range(200))                     # none lost, in order
    delays = np.array([ta - sent[k] for ta, k in got])
    assert delays.min() >= 0.030 - 1e-9 and delays.max() <= 0.070 + 1e-9
    assert delays.std() > 0.005                                        # the jitter is there


def test_loss_is_independent_at_its_rate_and_the_seed_repeats_it() -> None:
    def lost(seed: int) -> list[int]:
        link = RunLink(LinkSettings(loss_pct=20), seed=seed)
        out = []
        for k in range(5000):
            link.send_command(0.1 * k, k)
            out += [c for _, c in link.due(0.1 * k)]
        assert link.commands_lost == 5000 - len(out)
        return sorted(set(range(5000)) - set(out))
    a, b = lost(7), lost(7)
    assert a == b and lost(8) != a
    assert len(a) / 5000 == pytest.approx(0.20, abs=0.02)              # 3 sigma of a binomial: 0.017


def test_the_round_trip_the_guidance_is_told_and_a_perfect_link() -> None:
    assert LinkSettings(latency_ms=50, jitter_ms=20).round_trip_s == pytest.approx(0.1)
    assert not LinkSettings().active and LinkSettings(loss_pct=1).active
    with pytest.raises(ValueError, match="loss_pct"):
        LinkSettings(loss_pct=120)
