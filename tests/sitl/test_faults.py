"""Fault injection: the pure datagram filter (statistics of seeded runs) and the faults over UDP.

Expected values come from the definitions of the faults (a Bernoulli loss of probability p drops
N p ± 5 sqrt(N p (1 - p)) of N datagrams; a delay uniform on [L - J, L + J] has mean L and standard
deviation J / sqrt(3)), from the schedules given, and from physics (a disarmed vehicle falls to the
ground), never from the SITL's code.
"""

from __future__ import annotations

import math
import re
import statistics
import time
from typing import Any

import numpy as np
import pytest

from sitl.cli import add_arguments, fault_config
from sitl.faults import DOWN, UP, DatagramFilter, DirectionFaults, FaultConfig, PositionJump, Window

#: boot timeline in 1.5 s and the old default streams (the tests below read the streams)
FAST = ("--quick-boot", "--stream-defaults")


def binomial_ok(k: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1.0 - p))


def run(
    filt: DatagramFilter[int], n: int, direction: Any = UP, gap_s: float = 0.01, flow: Any = "a"
) -> list[int]:
    """Submit 0..n-1 every ``gap_s`` (wall and simulated time alike), releasing as time goes by."""
    out: list[int] = []
    for i in range(n):
        t = i * gap_s
        filt.submit(direction, flow, i, t, t)
        out += [p for _, p in filt.release(t, t)]  # as the link does: flush after every submit
    t_end = n * gap_s + 100.0
    out += [p for _, p in filt.release(t_end, n * gap_s)]
    return out


# --- the filter ------------------------------------------------------------------------------------
def test_loss_rate_is_binomial_and_per_direction() -> None:
    n, p = 20000, 0.2
    cfg = FaultConfig(up=DirectionFaults(loss_pct=100 * p), seed=3)
    f: DatagramFilter[int] = DatagramFilter(cfg)
    up = run(f, n, UP, flow="up")
    down = run(f, n, DOWN, flow="down")
    assert binomial_ok(n - len(up), n, p)
    assert f.stats[UP].lost == n - len(up)
    assert down == list(range(n))  # the other direction is untouched
    assert up == sorted(up) and len(set(up)) == len(up)  # no reordering or duplication on the way


def test_latency_and_jitter_distribution() -> None:
    lat_ms, jit_ms, n = 50.0, 20.0, 3000
    f: DatagramFilter[int] = DatagramFilter(
        FaultConfig(down=DirectionFaults(latency_ms=lat_ms, jitter_ms=jit_ms))
    )
    delays = []
    for i in range(n):
        t = i * 0.2  # gaps far wider than the jitter: order-keeping never delays a datagram
        f.submit(DOWN, "a", i, t, t)
        delays.append((f.next_release_s() - t) * 1e3)
        assert [p for _, p in f.release(t + 1.0, t)] == [i]
    assert min(delays) >= lat_ms - jit_ms - 1e-9 and max(delays) <= lat_ms + jit_ms + 1e-9
    assert abs(statistics.fmean(delays) - lat_ms) < 5 * (jit_ms / math.sqrt(3)) / math.sqrt(n)
    assert abs(statistics.pstdev(delays) - jit_ms / math.sqrt(3)) < 0.05 * jit_ms / math.sqrt(3)
    assert min(delays) < lat_ms - 0.95 * jit_ms and max(delays) > lat_ms + 0.95 * jit_ms


def test_jitter_keeps_order_within_a_flow() -> None:
    # datagrams 1 ms apart with +-20 ms jitter: any independent draw would reorder many of them
    f: DatagramFilter[int] = DatagramFilter(
        FaultConfig(up=DirectionFaults(latency_ms=30, jitter_ms=20), seed=1)
    )
    out = run(f, 2000, UP, gap_s=0.001)
    assert out == list(range(2000))


def test_duplication_happens_at_the_configured_rate() -> None:
    n, p = 10000, 0.1
    f: DatagramFilter[int] = DatagramFilter(FaultConfig(down=DirectionFaults(duplicate_pct=100 * p), seed=5))
    out = run(f, n, DOWN)
    counts = np.bincount(out, minlength=n)
    assert set(np.unique(counts)) == {1, 2}  # every datagram arrives, some twice
    twice = int(np.sum(counts == 2))
    assert binomial_ok(twice, n, p)
    assert twice == f.stats[DOWN].duplicated


def test_reordering_swaps_with_the_next_datagram() -> None:
    n, p = 10000, 0.1
    f: DatagramFilter[int] = DatagramFilter(FaultConfig(up=DirectionFaults(reorder_pct=100 * p), seed=7))
    out = run(f, n, UP)
    assert sorted(out) == list(range(n))  # nothing lost, nothing duplicated
    held = f.stats[UP].reordered
    assert binomial_ok(held, n, p)
    inversions = [i for i in range(n - 1) if out[i] > out[i + 1]]
    # each inversion is a datagram delivered just after its successor; two held in a row make one
    assert all(out[i] == out[i + 1] + 1 for i in inversions)
    assert 0.8 * held <= len(inversions) <= held


def test_a_held_datagram_is_released_after_the_hold_limit() -> None:
    cfg = FaultConfig(up=DirectionFaults(reorder_pct=100.0), reorder_hold_max_s=0.5)
    f: DatagramFilter[int] = DatagramFilter(cfg)
    f.submit(UP, "a", 1, 0.0, 0.0)
    assert f.release(0.49, 0.49) == []
    assert f.release(0.51, 0.51) == [(UP, 1)]


def test_blackout_drops_its_window_and_nothing_else() -> None:
    cfg = FaultConfig(blackouts=(Window(5.0, 2.0), Window(12.0, 0.5)))
    f: DatagramFilter[int] = DatagramFilter(cfg)
    n = 2000  # t = 0 .. 19.99 s
    out = set(run(f, n, DOWN))
    inside = {i for i in range(n) if 5.0 <= i * 0.01 < 7.0 or 12.0 <= i * 0.01 < 12.5}
    assert out == set(range(n)) - inside
    assert f.stats[DOWN].blackout_dropped == len(inside)


def test_blackout_also_drops_what_would_arrive_inside_it() -> None:
    cfg = FaultConfig(up=DirectionFaults(latency_ms=100.0), blackouts=(Window(5.0, 1.0),))
    f: DatagramFilter[int] = DatagramFilter(cfg)
    f.submit(UP, "a", 1, 4.95, 4.95)  # sent before the blackout, due at 5.05 s: inside it
    f.submit(UP, "a", 2, 5.95, 5.95)  # sent inside: dropped at once
    f.submit(UP, "a", 3, 6.0, 6.0)  # sent at the end of the window: delivered
    assert f.release(5.06, 5.06) == []
    assert f.release(6.2, 6.2) == [(UP, 3)]


def test_same_seed_same_faults() -> None:
    cfg = DirectionFaults(loss_pct=20, latency_ms=40, jitter_ms=30, duplicate_pct=5, reorder_pct=5)

    def once(seed: int) -> list[int]:
        return run(DatagramFilter(FaultConfig(up=cfg, down=cfg, seed=seed)), 3000, UP)

    assert once(11) == once(11)
    assert once(11) != once(12)


def test_position_faults_on_simulated_time() -> None:
    cfg = FaultConfig(
        freeze_position=(Window(10.0, 3.0),),
        position_jumps=(PositionJump(5.0, (1.0, -2.0, 0.5)), PositionJump(8.0, (0.5, 0.0, 0.0))),
    )
    assert not cfg.position_frozen(9.99) and cfg.position_frozen(10.0) and cfg.position_frozen(12.99)
    assert not cfg.position_frozen(13.0)
    assert np.allclose(cfg.position_offset_ned(4.99), 0.0)
    assert np.allclose(cfg.position_offset_ned(5.0), [1.0, -2.0, 0.5])
    assert np.allclose(cfg.position_offset_ned(100.0), [1.5, -2.0, 0.5])  # persists, adds up
    assert not FaultConfig().active and cfg.active and not cfg.link_active


def test_bad_fault_values_are_refused() -> None:
    with pytest.raises(ValueError, match="0..100"):
        DirectionFaults(loss_pct=101)
    with pytest.raises(ValueError, match="duration"):
        Window(1.0, 0.0)


# --- the command line ------------------------------------------------------------------------------
def parse(*argv: str) -> Any:
    import argparse

    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_cli_fault_options() -> None:
    cfg = fault_config(
        parse(
            "--loss", "20", "--loss-down", "5", "--latency", "50", "--jitter-up", "10", "--duplicate", "1",
            "--blackout", "10,5", "--blackout", "30,1", "--freeze-position", "3,2",
            "--position-jump", "7,1,-2,0.5", "--restart-at", "40", "--fault-seed", "9",
        )
    )  # fmt: skip
    assert cfg.up == DirectionFaults(loss_pct=20, latency_ms=50, jitter_ms=10, duplicate_pct=1)
    assert cfg.down == DirectionFaults(loss_pct=5, latency_ms=50, jitter_ms=0, duplicate_pct=1)
    assert cfg.blackouts == (Window(10, 5), Window(30, 1))
    assert cfg.freeze_position == (Window(3, 2),)
    assert cfg.position_jumps == (PositionJump(7, (1, -2, 0.5)),)
    assert cfg.restarts_s == (40,) and cfg.seed == 9
    assert not fault_config(parse()).active


@pytest.mark.parametrize(
    "argv",
    [["--loss", "120"], ["--latency", "-5"], ["--blackout", "5"], ["--blackout", "5,0"],
     ["--position-jump", "1,2,3"], ["--reorder", "x"], ["--restart-at", "-1"]],
)  # fmt: skip
def test_cli_bad_fault_options_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    from sitl.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert argv[1] in capsys.readouterr().err


# --- over UDP --------------------------------------------------------------------------------------
def collect(c: Any, until_boot_ms: float, timeout_s: float = 30.0) -> list[tuple[float, Any]]:
    """Every message until the vehicle's clock (time_boot_ms of ATTITUDE) passes ``until_boot_ms``,
    each with the last vehicle time seen (so messages without a time, e.g. HEARTBEAT, are placed)."""
    out: list[tuple[float, Any]] = []
    t_ms = 0.0
    deadline = time.monotonic() + timeout_s
    last_hb = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() - last_hb > 0.5:
            c.mav.heartbeat_send(6, 8, 0, 0, 0)  # stay a known peer
            last_hb = time.monotonic()
        m = c.recv_match(blocking=True, timeout=0.1)
        if m is None or m.get_srcSystem() != 1:
            continue
        if hasattr(m, "time_boot_ms") and m.get_type() == "ATTITUDE":
            t_ms = float(m.time_boot_ms)
        out.append((t_ms, m))
        if t_ms >= until_boot_ms:
            return out
    pytest.fail(f"the vehicle's clock did not reach {until_boot_ms} ms")


def times(msgs: list[tuple[float, Any]], kind: str) -> list[float]:
    return [
        float(m.time_boot_ms) if hasattr(m, "time_boot_ms") else t for t, m in msgs if m.get_type() == kind
    ]


@pytest.mark.e2e
def test_frozen_position_stops_local_position_only(sitl_factory: Any, mav_client: Any) -> None:
    s = sitl_factory(*FAST, "--speedup", "4", freeze_position=[(2, 3)])
    msgs = collect(mav_client(s.port), 7000)
    lpn = times(msgs, "LOCAL_POSITION_NED")
    hb = times(msgs, "HEARTBEAT")
    att = times(msgs, "ATTITUDE")
    assert not [t for t in lpn if 2000 <= t < 5000]
    assert [t for t in lpn if t < 2000] and [t for t in lpn if t >= 5000]
    # the rest keeps flowing: ATTITUDE at 10 Hz and HEARTBEAT at 1 Hz inside the window
    assert len([t for t in att if 2000 <= t < 5000]) >= 20
    assert len([t for t in hb if 2100 <= t < 5000]) >= 2
    assert "LOCAL_POSITION_NED frozen" in s.output()


@pytest.mark.e2e
def test_position_jump_offsets_the_reported_position(sitl_factory: Any, mav_client: Any) -> None:
    s = sitl_factory(*FAST, "--speedup", "4", position_jump=[(2, 4.0, -3.0, -2.0)])
    msgs = collect(mav_client(s.port), 4000)
    before = [m for t, m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms < 1900]
    after = [m for t, m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= 2100]
    gpi_b = [m for t, m in msgs if m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms < 1900]
    gpi_a = [m for t, m in msgs if m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms >= 2100]
    assert before and after and gpi_b and gpi_a
    # the vehicle sits on the ground (at home, which is not the EKF origin): the same position
    # before, moved by the jump after
    g = before[0]
    for m in before:
        assert abs(m.x - g.x) < 0.01 and abs(m.y - g.y) < 0.01 and abs(m.z - g.z) < 0.01
    for m in after:
        assert abs(m.x - g.x - 4.0) < 0.01 and abs(m.y - g.y + 3.0) < 0.01 and abs(m.z - g.z + 2.0) < 0.01
        assert abs(m.vx) < 0.01 and abs(m.vy) < 0.01  # a jump, not a motion
    # the same jump in GLOBAL_POSITION_INT: 4 m north is 4 / 6.36e6 rad of latitude (about 3.6e-5 deg)
    dlat_deg = (gpi_a[-1].lat - gpi_b[-1].lat) * 1e-7
    assert abs(dlat_deg - math.degrees(4.0 / 6.3568e6)) < 2e-7
    assert abs((gpi_a[-1].relative_alt - gpi_b[-1].relative_alt) - 2000) <= 2  # mm, 2 m up


def command(c: Any, cmd: int, *p: float, timeout: float = 5.0) -> int | None:
    params = list(p) + [0.0] * (7 - len(p))
    c.mav.command_long_send(c.target_system, c.target_component, cmd, 0, *params)
    m = c.recv_match(
        type="COMMAND_ACK", blocking=True, timeout=timeout, condition=f"COMMAND_ACK.command=={cmd}"
    )
    return None if m is None else int(m.result)


@pytest.mark.e2e
def test_autopilot_restart_in_flight(sitl_factory: Any, mav_client: Any) -> None:
    from pymavlink import mavutil

    ml = mavutil.mavlink
    # the position estimate at once after boot (--ekf-delay 0), also after the reboot: the fall takes
    # about 1 s, less than even the quick boot timeline
    s = sitl_factory("--ekf-delay", "0", "--stream-defaults", "--speedup", "5", restart_at=[8])
    c = mav_client(s.port)
    assert c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10) is not None  # GUIDED needs it
    assert command(c, ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == 0
    assert command(c, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert command(c, ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == 0
    msgs = collect(c, 7500)
    flying = [m for _, m in msgs if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > 6000]
    assert flying and all(m.z < -2.0 for m in flying)  # climbed towards 5 m
    # after the reboot at 8 s: the clock starts again from 0, STABILIZE and disarmed, origin re-sent
    boot_ms: list[int] = []
    hb_after: list[Any] = []
    z_after: list[float] = []
    texts: list[str] = []
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not (z_after and z_after[-1] > -0.05 and len(hb_after) >= 2):
        m = c.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != 1:
            continue
        if m.get_type() == "ATTITUDE":
            boot_ms.append(int(m.time_boot_ms))
        elif m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif boot_ms and boot_ms[-1] < 5000 and m.get_type() == "HEARTBEAT":
            hb_after.append(m)
        elif boot_ms and boot_ms[-1] < 5000 and m.get_type() == "LOCAL_POSITION_NED":
            z_after.append(float(m.z))
    drops = [i for i in range(1, len(boot_ms)) if boot_ms[i] < boot_ms[i - 1]]
    assert len(drops) == 1 and boot_ms[drops[0] - 1] > 7500 and boot_ms[drops[0]] < 500
    assert hb_after and all(h.custom_mode == 0 for h in hb_after)
    assert all(not h.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED for h in hb_after)
    assert any("origin set" in t for t in texts)
    # motors stopped: it falls from ~5 m and ends on the ground (z >= -0.05: home is at most 0.15 m
    # below the EKF origin, never above it)
    assert z_after and z_after[-1] > -0.05 and min(z_after) < -1.0
    assert "autopilot restart" in s.output()


@pytest.mark.e2e
def test_process_restart_on_the_same_port(sitl_factory: Any, mav_client: Any) -> None:
    s = sitl_factory(*FAST, "--speedup", "4")
    c = mav_client(s.port)
    first = collect(c, 3000)
    port = s.port
    assert s.restart() == port
    again = collect(c, 1000)
    t_first = times(first, "ATTITUDE")
    t_again = times(again, "ATTITUDE")
    assert max(t_first) >= 3000 and min(t_again) < 1000


@pytest.mark.e2e
def test_blackout_and_loss_over_udp(sitl_factory: Any, mav_client: Any) -> None:
    s = sitl_factory(*FAST, "--speedup", "4", blackout=[(3, 2)], loss_down=50, fault_seed=2)
    c = mav_client(s.port, timeout_s=20.0)
    msgs = collect(c, 9000)
    att = [t for t in times(msgs, "ATTITUDE") if t >= 1000]
    assert not [t for t in att if 3000 <= t < 5000]
    # 10 Hz ATTITUDE outside the blackout, half of it lost: from 1..3 s and 5..9 s, 60 sent
    n = len(att)
    assert binomial_ok(n, 60, 0.5)
    assert s.output().count("SITL faults") == 1
    # the summary at exit: half of what was sent outside the blackout was lost
    assert s.stop() == 0
    m = re.search(r"down: (\d+) datagrams, (\d+) lost, (\d+) in blackouts", s.output())
    assert m is not None, s.output()
    sent, lost, dark = (int(g) for g in m.groups())
    assert dark > 0 and binomial_ok(lost, sent - dark, 0.5)


@pytest.mark.e2e
def test_latency_both_ways_delays_a_round_trip(sitl_factory: Any, mav_client: Any) -> None:
    s = sitl_factory(latency_up=100, latency_down=150)
    c = mav_client(s.port)
    rtts = []
    for i in range(3):
        t0 = time.monotonic()
        c.mav.timesync_send(0, i + 1)
        m = c.recv_match(type="TIMESYNC", blocking=True, timeout=5.0, condition=f"TIMESYNC.ts1=={i + 1}")
        assert m is not None
        rtts.append(time.monotonic() - t0)
    assert min(rtts) >= 0.25  # 100 ms up + 150 ms down can only be added to, never shortened
