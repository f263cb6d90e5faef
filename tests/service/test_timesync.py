"""LinkDelay: the link's round trip from TIMESYNC answers (issue 14 part 1)."""

from __future__ import annotations

import pytest

from mavguide.service.timesync import MAX_RTT_S, LinkDelay


def test_the_median_round_trip_in_vehicle_seconds() -> None:
    d = LinkDelay(time_scale=4.0)
    assert d.rtt_s is None and d.delay_s() == 0.0
    for i, rtt_ms in enumerate([100, 120, 900, 110]):     # one late answer among four
        t0 = i * 1_000_000_000
        ts1 = d.request(t0)
        assert d.answer(tc1=123, ts1=ts1, now_ns=t0 + rtt_ms * 1_000_000)
    assert d.rtt_s == pytest.approx(0.115)                 # the median of 100, 110, 120, 900
    assert d.delay_s() == pytest.approx(0.46)              # x 4: vehicle seconds


def test_requests_answers_and_strangers() -> None:
    d = LinkDelay()
    ts1 = d.request(5_000_000_000)
    assert not d.answer(tc1=0, ts1=ts1, now_ns=5_100_000_000)         # a request, not an answer
    assert not d.answer(tc1=7, ts1=ts1 + 1, now_ns=5_100_000_000)     # not one of ours
    assert d.answer(tc1=7, ts1=ts1, now_ns=5_050_000_000)
    assert not d.answer(tc1=7, ts1=ts1, now_ns=5_060_000_000)         # answered once only
    old = d.request(6_000_000_000)
    d.request(6_000_000_000 + int((MAX_RTT_S + 1) * 1e9))             # forgets requests too old
    assert not d.answer(tc1=7, ts1=old, now_ns=9_000_000_000)
    assert d.rtt_s == pytest.approx(0.05)
