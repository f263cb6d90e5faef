"""The service's state machine and failsafes against a scripted MAVLink peer (tests/service/service_fakes.py).

Expectations come from the rules (issue 4), not from the service's code: e.g. "after the position
freezes for longer than the bound, LAND (9) is requested and no attitude target arrives any more".
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from service_fakes import FakeVehicle, ToyGuidance

import mavguide.service.controller as controller
from mavguide.config import GuidanceConfig
from mavguide.service.config import (
    BehaviourConfig,
    FailsafeConfig,
    LinkConfig,
    LogConfig,
    MissionConfig,
    ServiceConfig,
    TelemetryConfig,
    VehicleConfig,
)
from mavguide.service.controller import EXIT_INTERNAL, EXIT_OK, EXIT_REFUSED, Service
from mavguide.service.flightlog import read_flight_csv
from mavguide.service.plan import FlightSetup

pytestmark = pytest.mark.slow

SPEEDUP = 3.0
WAYPOINTS = np.array([[0.0, 0.0, -2.0], [3.0, 0.0, -2.0]])
LAND, LOITER, GUIDED_NOGPS = 9, 5, 20


def make_cfg(port: int, tmp_path: Any, **behaviour: Any) -> ServiceConfig:
    fs = behaviour.pop("failsafe", {})
    mission = behaviour.pop("mission", {"file": "unused.waypoints"})
    vehicle = behaviour.pop("vehicle", {})
    telemetry = behaviour.pop("telemetry", {})
    return ServiceConfig(
        link=LinkConfig(connection=f"udpout:127.0.0.1:{port}", time_scale=SPEEDUP),
        mission=MissionConfig(**mission),
        vehicle=VehicleConfig(**vehicle),
        behaviour=BehaviourConfig(**behaviour),
        failsafe=FailsafeConfig(**fs),
        log=LogConfig(directory=str(tmp_path / "logs")),
        telemetry=TelemetryConfig(**telemetry),
    )


@pytest.fixture
def patched_plan(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Skip the mission files: the flight is WAYPOINTS with the end action the test chooses."""
    opts: dict[str, Any] = {"end": "hover"}

    def fake_prepare(cfg: ServiceConfig, *, origin: Any, home: Any, start_ned: Any,
                     hover_throttle: float, **more: Any) -> FlightSetup:
        opts["hover_throttle"] = hover_throttle
        opts.update(more)
        return FlightSetup(guidance_config=GuidanceConfig(hover_throttle=hover_throttle),
                           waypoints_ned=WAYPOINTS, obstacles=[], obstacle_names=[], end_action=opts["end"])

    monkeypatch.setattr(controller, "prepare_flight", fake_prepare)
    return opts


def toy_factory(**kw: Any) -> Any:
    return lambda setup: ToyGuidance(setup.waypoints_ned, setup.guidance_config.hover_throttle, **kw)


async def run_with(service: Service, script: Any = None, timeout_s: float = 40.0) -> int:
    task = asyncio.create_task(service.run())
    if script is not None:
        await script()
    return await asyncio.wait_for(task, timeout_s)


async def until(pred: Any, timeout_s: float = 20.0) -> None:
    t0 = asyncio.get_running_loop().time()
    while not pred():
        if asyncio.get_running_loop().time() - t0 > timeout_s:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.01)


def commanded_while_not_guided(v: FakeVehicle, grace_s: float = 1.2) -> list[Any]:
    """Targets that reached the vehicle while disarmed or not guided, more than grace_s after a change.

    The service learns the mode from the 1 Hz heartbeat, so targets in the second after a pilot's
    switch are expected (ArduCopter ignores them outside guided)."""
    bad = []
    last_ok_t = -1e9
    for s in v.targets:
        if s.armed and s.mode in (4, 20):
            last_ok_t = s.t
        elif s.t - last_ok_t > grace_s:
            bad.append(s)
    return bad


def test_flies_to_the_last_waypoint_and_hovers(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP, hover=0.45) as v:
        cfg = make_cfg(v.port, tmp_path, exit_when_hovering_s=1.0)
        svc = Service(cfg, guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)
        code = asyncio.run(run_with(svc))
        p = v.p.copy()
    assert code == EXIT_OK, lines
    assert np.linalg.norm(p - WAYPOINTS[-1]) < 0.5
    assert patched_plan["hover_throttle"] == pytest.approx(0.45)     # read from MOT_THST_HOVER
    assert v.targets and not commanded_while_not_guided(v, grace_s=0.0)
    assert GUIDED_NOGPS in v.modes_requested
    assert any("waypoint 1/2 reached" in ln for ln in lines)
    log = read_flight_csv(svc.folder / "flight.csv")                 # one row per step, positions logged
    assert len(log["p_n"]) == svc.steps > 10
    assert log["p_d"].min() < -1.5                                   # it took off (D up is negative)
    assert (svc.folder / "flight.npz").is_file()
    # the tlog holds both directions; ours are MAVLink 2 frames (magic 0xFD) from component 191
    r = mavutil.mavlink_connection(str(svc.folder / "mavlink.tlog"))
    ours = []
    while (m := r.recv_match(blocking=False)) is not None:
        if m.get_srcComponent() == 191:
            ours.append(m)
    r.close()
    kinds = {m.get_type() for m in ours}
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG"} <= kinds
    assert all(m.get_msgbuf()[0] == 0xFD for m in ours)


def test_refuses_when_guid_options_bit_3_is_not_set(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP, guid_options=2) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)
        code = asyncio.run(run_with(svc))
    assert code == EXIT_REFUSED
    text = "\n".join(lines)
    assert "GUID_OPTIONS=10" in text and "set_guid_options" in text   # 2 | 8 = 10, and how to fix it
    assert not v.targets and not v.armed


def test_sets_guid_options_when_configured(tmp_path: Any, patched_plan: Any) -> None:
    with FakeVehicle(speedup=SPEEDUP, guid_options=1) as v:
        cfg = make_cfg(v.port, tmp_path, set_guid_options=True, exit_when_hovering_s=0.5)
        code = asyncio.run(run_with(Service(cfg, guidance_factory=toy_factory(), out=lambda s: None,
                                            startup_timeout_s=10)))
    assert code == EXIT_OK
    assert v.params["GUID_OPTIONS"] == 9.0


def test_pilot_takeover_stops_commanding_and_exits_on_disarm(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)          # airborne
            v.pilot_mode(LOITER)
            n = len(v.targets)
            await until(lambda: svc.phase.value == "pilot")
            await asyncio.sleep(1.5 / SPEEDUP)
            assert len(v.targets) - n <= 12               # at most ~1 s of targets before the heartbeat
            m = len(v.targets)
            await asyncio.sleep(1.0)
            assert len(v.targets) == m                    # hands off
            v.armed = False

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_OK
    assert not commanded_while_not_guided(v)
    assert any("pilot took over" in ln for ln in lines)


def test_pilot_takeover_resumes_when_configured(tmp_path: Any, patched_plan: Any) -> None:
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path, resume=True, exit_when_hovering_s=1.0),
                      guidance_factory=toy_factory(), out=lambda s: None, startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            v.pilot_mode(LOITER)
            await until(lambda: svc.phase.value == "pilot")
            v.pilot_mode(GUIDED_NOGPS)

        code = asyncio.run(run_with(svc, script))
        p = v.p.copy()
    assert code == EXIT_OK and np.linalg.norm(p - WAYPOINTS[-1]) < 0.5


def test_stale_position_commands_land_and_stops(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path, failsafe={"stale_position_s": 0.5}),
                      guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)
        t_freeze: list[float] = []

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            v.freeze_position = True
            t_freeze.append(v.t)
            await until(lambda: LAND in v.modes_requested)
            assert v.t - t_freeze[0] < 0.5 + 0.5           # within 0.5 s (vehicle) of the bound
            n = len(v.targets)
            await asyncio.sleep(0.5)
            assert len(v.targets) == n                     # streaming stopped

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_REFUSED                            # landed and disarmed by LAND: mission failed
    assert any("position stale" in ln for ln in lines)


def test_link_loss_commands_failsafe_and_does_not_resume(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            v.blackout = True
            await until(lambda: svc.phase.value == "failsafe")
            await asyncio.sleep(3.0)                      # longer than a heartbeat timeout
            assert not svc.link_up
            n = len(v.targets)
            v.blackout = False
            await until(lambda: v.mode == LAND)           # re-sent after the link came back
            await asyncio.sleep(0.5)
            assert len(v.targets) == n                    # nothing commanded after the link came back

        code = asyncio.run(run_with(svc, script, timeout_s=60))
    assert code == EXIT_REFUSED
    text = "\n".join(lines)
    assert "link lost" in text and "link back" in text


def test_solver_failures_lead_to_the_failsafe_mode(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        cfg = make_cfg(v.port, tmp_path, failsafe={"max_solver_failures": 5, "mode": "BRAKE"})
        svc = Service(cfg, guidance_factory=toy_factory(fail_from_step=15), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: 17 in v.modes_requested)  # BRAKE
            assert svc.guidance.steps == 15 + 5 - 1      # 5 braking MPC steps: 15..19 (after the take-off)
            v.armed = False

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_REFUSED
    assert any("5 consecutive solver failures" in ln for ln in lines)


def test_sigterm_hands_over_to_the_failsafe_mode_then_exits_0(tmp_path: Any, patched_plan: Any) -> None:
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lambda s: None,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            svc.request_stop()

        code = asyncio.run(run_with(svc, script))
        assert v.mode == LAND
    assert code == EXIT_OK


class Exploding(ToyGuidance):
    def step(self, p_ned: Any, v_ned: Any) -> Any:
        if self.steps >= 10:
            raise ZeroDivisionError("boom")
        return super().step(p_ned, v_ned)


def test_unexpected_exception_commands_failsafe_and_exits_non_zero(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path),
                      guidance_factory=lambda s: Exploding(s.waypoints_ned, s.guidance_config.hover_throttle),
                      out=lines.append, startup_timeout_s=10)
        code = asyncio.run(run_with(svc))
        assert v.mode == LAND
    assert code == EXIT_INTERNAL
    assert any("ZeroDivisionError: boom" in ln for ln in lines)


def test_end_of_mission_hands_over_to_land(tmp_path: Any, patched_plan: Any) -> None:
    patched_plan["end"] = "land"
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)
        code = asyncio.run(run_with(svc))
        p = v.p.copy()
    assert code == EXIT_OK
    assert v.modes_requested[-1] == LAND
    assert np.linalg.norm(p[:2] - WAYPOINTS[-1][:2]) < 0.5     # handed over at the last waypoint
    assert any("handing over to LAND" in ln for ln in lines)
    # ... once still there: the LAND request came when the vehicle had stopped (< 0.3 m/s)
    assert any("stopping at the last waypoint before LAND" in ln for ln in lines)
    _, p_req, v_req = next(r for r in v.mode_requests if r[0] == LAND)
    assert float(np.linalg.norm(v_req)) < 0.3 + 0.05
    assert np.linalg.norm(p_req - WAYPOINTS[-1]) < 0.5


def test_waits_for_the_pilot_when_configured(tmp_path: Any, patched_plan: Any) -> None:
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path, arm="pilot", exit_when_hovering_s=0.5),
                      guidance_factory=toy_factory(), out=lambda s: None, startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: svc.phase.value == "waiting")
            await asyncio.sleep(0.5)
            assert not v.armed and not v.targets and not v.modes_requested   # nothing done by itself
            v.mode, v.armed = GUIDED_NOGPS, True

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_OK


def test_vehicle_restart_in_flight_commands_the_failsafe_mode(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        at: dict[str, Any] = {}

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            at["old_ms"], at["n"] = int(v.t * 1000), len(v.targets)
            v.reboot_clock()
            await until(lambda: LAND in v.modes_requested)
            await heartbeats_pass(v, 1)                   # 1 vehicle s of the new boot's samples
            v.armed = False

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_REFUSED
    assert any("vehicle restarted" in ln for ln in lines)
    # stopped at once: no target answers a sample of the new boot (its clock restarted from 0); at
    # most the one on the wire at the restart arrived after it
    after = v.targets[at["n"]:]
    assert len(after) <= 1 and all(t.boot_ms >= at["old_ms"] - 200 for t in after), after


def test_a_crashing_monitor_task_is_not_silent(tmp_path: Any, patched_plan: Any,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)

            def broken(now: float) -> bool:
                raise RuntimeError("monitor broke")

            monkeypatch.setattr(svc.stale, "stale", broken)

        code = asyncio.run(run_with(svc, script))
        assert v.mode == LAND
    assert code == EXIT_INTERNAL
    assert any("RuntimeError: monitor broke" in ln for ln in lines)


def test_failsafe_mode_is_resent_until_applied_but_never_against_the_pilot(tmp_path: Any,
                                                                          patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            v.ignore_mode_commands = True                 # the vehicle does not take LAND at first
            v.freeze_position = True
            await until(lambda: v.modes_requested.count(LAND) >= 3)   # re-sent while still guided
            v.pilot_mode(LOITER)                          # the pilot decides
            await until(lambda: any("the pilot chose LOITER" in ln for ln in lines))
            n = v.modes_requested.count(LAND)
            await asyncio.sleep(1.0)
            assert v.modes_requested.count(LAND) == n     # no more LAND against the pilot's choice
            v.armed = False

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_REFUSED


def test_takeoff_waits_out_the_arming_delay_without_winding_up(tmp_path: Any, patched_plan: Any) -> None:
    """ArduCopter holds the motors at zero for 2 s after arming and spools up for 0.5 s: the take-off
    command stays the same bounded one all that time, and the guidance starts only when airborne."""
    lines: list[str] = []
    hover = 0.4
    v = FakeVehicle(speedup=SPEEDUP, hover=hover, arming_delay_s=2.5)
    v.params["MOT_THST_HOVER"] = 0.42            # the autopilot's estimate is 5 % off the truth
    with v:
        cfg = make_cfg(v.port, tmp_path, exit_when_hovering_s=1.0)
        svc = Service(cfg, guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)
        code = asyncio.run(run_with(svc, timeout_s=60))
        targets = list(v.targets)
        t_arm = v.armed_at
    assert code == EXIT_OK, lines
    assert t_arm is not None
    dead = [s.thrust for s in targets if s.armed and s.t < t_arm + 2.45]   # the motors start at +2.5 s
    assert len(dead) >= 10                                     # samples at 10 Hz while nothing moves
    assert max(dead) - min(dead) < 1e-6                        # constant: nothing winds up
    assert 0.42 < max(dead) <= 0.42 * 1.3                      # enough to lift, bounded
    toy = svc.guidance
    # straight up to the first waypoint's height (2 m), the MPC's first sample 0.1 m below it
    assert toy.first_p is not None and -toy.first_p[2] >= 1.9 - 1e-9
    assert any("airborne at" in ln for ln in lines)
    assert any("taking off to 2.00 m first" in ln for ln in lines)
    # the hover throttle measured in the climb, not MOT_THST_HOVER, is what the MPC flies with
    said = [ln for ln in lines if "hover throttle measured in the climb" in ln]
    assert len(said) == 1, lines
    measured = float(said[0].split(": ")[1].split()[0])
    assert measured == pytest.approx(hover, rel=0.02)
    assert svc.guidance.hover == pytest.approx(measured, abs=1e-3)


def test_takeoff_that_never_lifts_is_a_failsafe(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP, arming_delay_s=1e9) as v:     # the motors never run
        cfg = make_cfg(v.port, tmp_path)
        cfg = cfg.model_copy(update={"takeoff": cfg.takeoff.model_copy(update={"timeout_s": 3.0})})
        svc = Service(cfg, guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: LAND in v.modes_requested)
            v.armed = False

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_REFUSED
    assert any("FAILSAFE: take-off: not airborne 3 s" in ln for ln in lines), lines
    assert svc.guidance.steps == 0                             # the MPC never flew


def test_a_vehicle_already_flying_skips_the_takeoff(tmp_path: Any, patched_plan: Any) -> None:
    lines: list[str] = []
    v = FakeVehicle(speedup=SPEEDUP)
    v.p = np.array([0.0, 0.0, -2.0])                           # the pilot flew it up in another mode
    v.mode, v.armed = LOITER, True
    with v:
        svc = Service(make_cfg(v.port, tmp_path, arm="pilot", exit_when_hovering_s=0.5),
                      guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: svc.phase.value == "waiting")
            v.mode = GUIDED_NOGPS

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_OK, lines
    assert not any("taking off" in ln for ln in lines)
    assert svc.guidance.first_p is not None and svc.guidance.first_p[2] < -1.5


# -- issue 14: restarts while the pilot flies, a disarm mid-mission -------------------------------
async def until_taken_or_over(svc: Service, v: FakeVehicle, arms: int, modes: int,
                              lines: list[str]) -> None:
    """Until the service arms the vehicle or selects the guided mode (then stop it: the test fails on
    what it did), or until the run is over."""
    def taken() -> bool:
        return len(v.arm_requests) > arms or GUIDED_NOGPS in v.modes_requested[modes:]

    try:
        await until(lambda: taken() or (svc._done is not None and svc._done.is_set()), timeout_s=60)
    except AssertionError:
        raise AssertionError(f"neither taken nor over; phase {svc.phase}, said: {lines}") from None
    if taken():
        svc.request_stop()


def test_a_vehicle_that_restarts_while_the_pilot_flies_it_is_never_armed_or_taken(
        tmp_path: Any, patched_plan: Any) -> None:
    """The pilot took over (LOITER) and flies it; long after our last target the autopilot restarts in
    the air and comes back disarmed in STABILIZE. `arm: auto` must not arm it nor select the guided
    mode: the pilot had it. The run ends (exit 1: an autopilot restarted in the air) once disarmed."""
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)
        restarted_at: list[int] = []

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            v.pilot_mode(LOITER)
            await until(lambda: svc.phase.value == "pilot")
            n = len(v.targets)
            await until(lambda: v.t - v.targets[-1].t > 2.5 * SPEEDUP)   # > 2 wall s after our last target
            assert len(v.targets) == n
            restarted_at.extend([len(v.arm_requests), len(v.modes_requested)])
            v.restart(armed=False, mode=0)                 # in the air, disarmed, STABILIZE
            await until_taken_or_over(svc, v, *restarted_at, lines)

        code = asyncio.run(run_with(svc, script))
    assert v.arm_requests[restarted_at[0]:] == [], lines           # never armed
    assert GUIDED_NOGPS not in v.modes_requested[restarted_at[1]:], lines   # never taken
    assert any("restarted" in ln and "pilot" in ln for ln in lines), lines
    assert code == EXIT_REFUSED


def test_a_vehicle_that_restarts_while_the_pilot_flies_it_before_the_hand_over_is_not_armed(
        tmp_path: Any, patched_plan: Any) -> None:
    """Waiting for the pilot to select guided while they fly it (armed at start: never taken by
    `arm: auto`); it restarts in the air and comes back disarmed: it is not armed either."""
    lines: list[str] = []
    v = FakeVehicle(speedup=SPEEDUP)
    v.p = np.array([0.0, 0.0, -3.0])
    v.mode, v.armed = LOITER, True
    with v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: svc.phase.value == "waiting")
            v.restart(armed=False, mode=0)
            await until_taken_or_over(svc, v, 0, 0, lines)

        code = asyncio.run(run_with(svc, script))
    assert v.arm_requests == [] and GUIDED_NOGPS not in v.modes_requested, lines
    assert not v.targets
    assert code == EXIT_REFUSED


def test_a_disarm_in_the_guided_mode_mid_mission_is_a_failure(tmp_path: Any, patched_plan: Any) -> None:
    """The crash check or a motor kill disarms the vehicle in GUIDED_NOGPS mid-mission: that is no
    success (exit 1, said as a failure), unlike the pilot disarming it after taking it over."""
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            v.armed = False                                # in GUIDED_NOGPS, in the air

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_REFUSED, lines
    assert any(ln.startswith("FAILSAFE") and "disarmed" in ln for ln in lines), lines
    # hands off (no target beyond the heartbeat's delay) and no mode commanded to a disarmed vehicle
    assert not commanded_while_not_guided(v) and v.modes_requested == [GUIDED_NOGPS], v.modes_requested


@pytest.mark.parametrize("comes_back_armed", [False, True])
def test_a_restart_in_flight_whose_heartbeat_comes_first_is_a_restart_in_flight(
        tmp_path: Any, patched_plan: Any, comes_back_armed: bool) -> None:
    """ArduPilot's new boot sends HEARTBEAT (STABILIZE; disarmed, or armed after a watchdog reset)
    before any time_boot_ms: that heartbeat looks like a disarm or a pilot's mode change, but no clock
    message of the old boot follows it, so the restart is one in flight: failsafe, exit 1."""
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lines.append,
                      startup_timeout_s=10)

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            n = len(v.modes_requested)
            v.restart(armed=comes_back_armed, mode=0)
            await until(lambda: any("vehicle restarted" in ln for ln in lines))
            if comes_back_armed:
                await until(lambda: LAND in v.modes_requested[n:])
                v.armed = False

        code = asyncio.run(run_with(svc, script))
    assert any("vehicle restarted in flight" in ln for ln in lines), lines
    assert code == EXIT_REFUSED


# -- issue 14: the logs' disk is off the control path ---------------------------------------------
class Gate:
    """Holds every log write while closed; says when the log writer is stuck in one."""

    def __init__(self) -> None:
        self.open = threading.Event()
        self.open.set()
        self.writer_stuck = threading.Event()

    def passing(self) -> None:
        if not self.open.is_set():
            self.writer_stuck.set()
            self.open.wait(60)


class GatedFile:
    """A log file whose writes wait at the gate (a disk that stops answering)."""

    def __init__(self, f: Any, gate: Gate) -> None:
        self.f, self.gate = f, gate

    def write(self, data: Any) -> int:
        self.gate.passing()
        return int(self.f.write(data))

    def flush(self) -> None:
        self.gate.passing()
        self.f.flush()

    def close(self) -> None:
        self.f.close()

    def __enter__(self) -> GatedFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def test_a_log_disk_that_stops_answering_does_not_hold_up_the_commands(tmp_path: Any,
                                                                      patched_plan: Any) -> None:
    """While every write to the flight log and the tlog is stuck, each position sample still gets its
    SET_ATTITUDE_TARGET (counted by messages: before, the writes ran in the message callback and the
    whole loop stopped with the disk); once the disk answers, no row is missing."""
    gate = Gate()
    window: dict[str, int] = {}

    def gated_open(*args: Any, **kw: Any) -> Any:
        return GatedFile(open(*args, **kw), gate)  # noqa: SIM115

    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path, exit_when_hovering_s=1.0), guidance_factory=toy_factory(),
                      out=lines.append, startup_timeout_s=10, log_opener=gated_open)

        def watch() -> None:         # on its own thread: the service's loop may be the one stuck
            if not gate.writer_stuck.wait(30):
                return
            t0, p0 = len(v.targets), v.positions_sent
            v.wait(lambda: len(v.targets) >= t0 + 40, timeout_s=20)
            window["targets"], window["positions"] = len(v.targets) - t0, v.positions_sent - p0
            gate.open.set()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            gate.open.clear()

        code = asyncio.run(run_with(svc, script, timeout_s=90))
        watcher.join(5)
    assert window, "the log writer never got stuck"
    assert window["targets"] >= 40, window                     # commands went on while the disk was stuck
    assert window["targets"] >= window["positions"] - 3, window  # one per sample (samples on the wire aside)
    assert code == EXIT_OK, lines
    assert svc.log_writer is not None and svc.log_writer.dropped == {}
    assert len(read_flight_csv(svc.folder / "flight.csv")["p_n"]) == svc.steps


def test_sigterm_while_the_link_is_reopening_still_commands_the_failsafe_mode(
        tmp_path: Any, patched_plan: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """The link was closed for a reopen (a serial device gone for a moment) when SIGTERM comes: the
    service opens it again to command the failsafe mode instead of leaving the vehicle guided."""
    from mavguide.service.link import LinkError

    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path), guidance_factory=toy_factory(), out=lambda s: None,
                      startup_timeout_s=10)
        real_open = svc.link.open
        tries: list[int] = []

        def flaky_open() -> None:
            tries.append(1)
            if len(tries) == 1:
                raise LinkError("cannot open link: the device is not there yet")
            real_open()

        async def script() -> None:
            await until(lambda: v.p[2] < -1.0)
            svc.link.close()                                   # reopening: closed, not open yet
            monkeypatch.setattr(svc.link, "open", flaky_open)
            svc.request_stop()

        code = asyncio.run(run_with(svc, script))
        assert v.mode == LAND
    assert code == EXIT_OK and len(tries) >= 2


# -- issue 14: every refusal before anything is commanded -----------------------------------------
def run_refused(v: FakeVehicle, tmp_path: Any, why: str, **behaviour: Any) -> list[str]:
    """Run the service against ``v`` (entered): it must refuse with ``why`` in an ERROR line, say that
    nothing was commanded, exit 1 and have sent no attitude target; returns what it said."""
    lines: list[str] = []
    svc = Service(make_cfg(v.port, tmp_path, **behaviour), guidance_factory=toy_factory(), out=lines.append,
                  startup_timeout_s=10)
    code = asyncio.run(run_with(svc, timeout_s=60))
    assert code == EXIT_REFUSED, lines
    assert any(ln.startswith("ERROR:") and why in ln for ln in lines), lines
    assert lines[-1] == "not flying: nothing was commanded", lines
    assert not v.targets and not v.armed
    return lines


def bundled_mission(**more: Any) -> dict[str, Any]:
    from mavguide.files import bundled_path

    return {"file": str(bundled_path("paper.waypoints")), **more}


def test_no_ekf_origin_is_refused_before_anything_is_commanded(tmp_path: Any) -> None:
    """The real plan (the bundled mission's global waypoints) needs the EKF origin: a vehicle that
    never sends GPS_GLOBAL_ORIGIN is refused, neither armed nor switched to any mode."""
    with FakeVehicle(speedup=SPEEDUP, send_origin=False) as v:
        run_refused(v, tmp_path, "has no EKF origin (GPS_GLOBAL_ORIGIN)", mission=bundled_mission())
    assert v.modes_requested == [] and v.arm_requests == []


def test_waypoints_outside_the_fence_are_refused_before_anything_is_commanded(tmp_path: Any) -> None:
    """An inclusion circle of 3 m around home: the bundled mission's w2..w4 (about 12 m out) lie
    outside it; refused naming them, nothing armed or switched."""
    fence = tmp_path / "fence.waypoints"
    fence.write_text("QGC WPL 110\n0\t0\t3\t5003\t3\t0\t0\t0\t-35.363261\t149.165230\t0\t1\n")
    with FakeVehicle(speedup=SPEEDUP) as v:
        lines = run_refused(v, tmp_path, "waypoints outside the fence: ",
                            mission=bundled_mission(fence=str(fence)))
    said = next(ln for ln in lines if "outside the fence" in ln)
    assert said.endswith("#2, #3, #4"), said
    assert v.modes_requested == [] and v.arm_requests == []


@pytest.mark.parametrize("hover", [None, 0.0], ids=["unanswered", "implausible"])
def test_an_unreadable_mot_thst_hover_is_refused(tmp_path: Any, patched_plan: Any,
                                                 hover: float | None) -> None:
    """No hover throttle (MOT_THST_HOVER unanswered, or outside 0.05..0.95) and none in the config:
    refused, saying to give vehicle.hover_throttle; nothing armed or switched."""
    v = FakeVehicle(speedup=SPEEDUP)
    if hover is None:
        del v.params["MOT_THST_HOVER"]
    else:
        v.params["MOT_THST_HOVER"] = hover
    with v:
        run_refused(v, tmp_path, "MOT_THST_HOVER unreadable; give vehicle.hover_throttle")
    assert v.modes_requested == [] and v.arm_requests == []


def test_a_mode_change_the_vehicle_refuses_is_refused_and_it_is_never_armed(tmp_path: Any,
                                                                           patched_plan: Any) -> None:
    """`arm: auto`: the vehicle rejects GUIDED_NOGPS (COMMAND_ACK TEMPORARILY_REJECTED, as ArduCopter
    with no position): asked again every second until 5 heartbeats and 5 s have shown another mode,
    then refused; the arming is never asked for."""
    with FakeVehicle(speedup=SPEEDUP, ignore_mode_commands=True) as v:
        run_refused(v, tmp_path, "the vehicle did not switch to GUIDED_NOGPS")
    assert len(v.modes_requested) >= 2 and set(v.modes_requested) == {GUIDED_NOGPS}
    assert v.arm_requests == [] and v.mode == 0


def test_the_mode_switch_waits_for_heartbeats_not_only_seconds(tmp_path: Any, patched_plan: Any) -> None:
    """A lossy radio: only every 6th heartbeat arrives and the first 6 mode commands are lost (6 s of
    resending). The switch is given up only after 5 heartbeats without the mode, not after 5 s, so
    the 7th command takes the vehicle to GUIDED_NOGPS and the mission is flown."""
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP, heartbeat_every=6, ignore_first_mode_commands=6) as v:
        svc = Service(make_cfg(v.port, tmp_path, exit_when_hovering_s=0.5), guidance_factory=toy_factory(),
                      out=lines.append, startup_timeout_s=10)
        code = asyncio.run(run_with(svc, timeout_s=90))
    assert code == EXIT_OK, lines
    assert len(v.modes_requested) >= 7 and set(v.modes_requested) == {GUIDED_NOGPS}, v.modes_requested
    assert "arming" in lines and v.arm_requests[:1] == [1.0], lines


def test_an_arming_the_vehicle_refuses_is_refused(tmp_path: Any, patched_plan: Any) -> None:
    """`arm: auto`: in GUIDED_NOGPS, the vehicle denies the arming (a pre-arm check): refused with
    its MAV_RESULT after the one answer (a denial is not retried); disarmed, nothing commanded."""
    with FakeVehicle(speedup=SPEEDUP, refuse_arming=True) as v:
        run_refused(v, tmp_path, f"refused to arm (MAV_RESULT {mavutil.mavlink.MAV_RESULT_DENIED})")
    assert v.modes_requested == [GUIDED_NOGPS] and v.arm_requests == [1.0]


def test_a_guid_options_write_that_is_not_confirmed_is_refused(tmp_path: Any, patched_plan: Any) -> None:
    """`set_guid_options: true` and GUID_OPTIONS 0: the write is never confirmed (no PARAM_VALUE with
    the new value): refused, the vehicle neither switched nor armed."""
    with FakeVehicle(speedup=SPEEDUP, guid_options=0, ignore_param_set=True) as v:
        run_refused(v, tmp_path, "could not set GUID_OPTIONS to 8 (no confirmation", set_guid_options=True)
    assert v.modes_requested == [] and v.arm_requests == [] and v.params["GUID_OPTIONS"] == 0.0


async def heartbeats_pass(v: FakeVehicle, n: int) -> None:
    """Until ``n`` more of the vehicle's 1 Hz heartbeats (vehicle time) have gone out."""
    t0 = v.t
    await until(lambda: v.t >= t0 + n + 0.05, timeout_s=30)


async def pilot_reselects_guided(svc: Service, v: FakeVehicle) -> float:
    """The pilot selects LOITER, waits until the service heard it, then GUIDED_NOGPS; returns the
    vehicle time of that selection."""
    v.pilot_mode(LOITER)
    await until(lambda: svc.tracker.state.custom_mode == LOITER)
    assert not v.targets
    v.pilot_mode(GUIDED_NOGPS)
    return v.t


@pytest.mark.parametrize("mode", [LOITER, GUIDED_NOGPS], ids=["loiter", "guided"])
def test_arm_auto_never_takes_a_vehicle_armed_at_start(tmp_path: Any, patched_plan: Any, mode: int) -> None:
    """`arm: auto` and the vehicle already armed in the air (the pilot flies it, or a run that exited
    3 left it in the guided mode): neither armed, nor switched, nor commanded for 3 heartbeats; it is
    flown only once the pilot selects GUIDED_NOGPS (from another mode, when it was in it already)."""
    lines: list[str] = []
    v = FakeVehicle(speedup=SPEEDUP)
    v.p = np.array([0.0, 0.0, -2.0])
    v.mode, v.armed = mode, True
    with v:
        svc = Service(make_cfg(v.port, tmp_path, exit_when_hovering_s=0.5), guidance_factory=toy_factory(),
                      out=lines.append, startup_timeout_s=10)
        handed: list[float] = []

        async def script() -> None:
            await until(lambda: svc.phase.value == "waiting")
            await heartbeats_pass(v, 3)
            assert not v.targets and v.modes_requested == [] and v.arm_requests == [], lines
            if mode == GUIDED_NOGPS:
                handed.append(await pilot_reselects_guided(svc, v))
            else:
                v.pilot_mode(GUIDED_NOGPS)
                handed.append(v.t)

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_OK, lines
    assert any("already armed" in ln and "not taking it" in ln for ln in lines), lines
    assert v.modes_requested == [] and v.arm_requests == []
    assert v.targets and min(s.t for s in v.targets) >= handed[0]


def test_a_vehicle_back_from_a_restart_armed_in_guided_is_not_taken(tmp_path: Any, patched_plan: Any) -> None:
    """Waiting for the pilot (`arm: pilot`, disarmed on the ground); the autopilot restarts and comes
    back armed in GUIDED_NOGPS: nobody's hand-over. Nothing is sent until the pilot selects another
    mode and GUIDED_NOGPS again; then the mission is flown."""
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        svc = Service(make_cfg(v.port, tmp_path, arm="pilot", exit_when_hovering_s=0.5),
                      guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)
        handed: list[float] = []

        async def script() -> None:
            await until(lambda: svc.phase.value == "waiting")
            v.restart(armed=True, mode=GUIDED_NOGPS)
            await until(lambda: any("came back from a restart armed in GUIDED_NOGPS" in ln for ln in lines))
            await heartbeats_pass(v, 3)
            handed.append(await pilot_reselects_guided(svc, v))

        code = asyncio.run(run_with(svc, script))
    assert code == EXIT_OK, lines
    assert v.modes_requested == [] and v.arm_requests == []
    assert v.targets and min(s.t for s in v.targets) >= handed[0]


def test_an_emergency_failsafe_the_vehicle_never_confirms(tmp_path: Any, patched_plan: Any) -> None:
    """An internal error in flight and a vehicle that rejects every mode change: LAND is asked for
    for 3 s (re-sent every second), no target after the error, `WARNING: no confirmation of LAND`,
    exit 3 (the vehicle stays in GUIDED_NOGPS: its GUID_TIMEOUT levels it)."""
    lines: list[str] = []
    at_error: list[int] = []

    with FakeVehicle(speedup=SPEEDUP) as v:
        class Deaf(Exploding):
            def step(self, p_ned: Any, v_ned: Any) -> Any:
                if self.steps >= 10 and not at_error:
                    v.ignore_mode_commands = True
                    at_error.append(len(v.targets))
                return super().step(p_ned, v_ned)

        svc = Service(make_cfg(v.port, tmp_path),
                      guidance_factory=lambda s: Deaf(s.waypoints_ned, s.guidance_config.hover_throttle),
                      out=lines.append, startup_timeout_s=10)
        code = asyncio.run(run_with(svc))
    assert code == EXIT_INTERNAL, lines
    assert "WARNING: no confirmation of LAND" in lines, lines
    assert v.modes_requested.count(LAND) >= 3 and v.mode == GUIDED_NOGPS
    assert len(v.targets) - at_error[0] <= 1              # at most the one on the wire at the error


# -- issue 11: GPS-denied: vehicle.set_origin ------------------------------------------------------
ORIGIN_GIVEN = (47.3977419, 8.5455938, 488.25)      # not the fake's own (Canberra) coordinates


def run_with_origin(v: FakeVehicle, tmp_path: Any, monkeypatch: pytest.MonkeyPatch,
                    **vehicle: Any) -> tuple[int, list[str], dict[str, Any]]:
    """The service against ``v`` with ``vehicle`` settings; prepare_flight records what it was given."""
    seen: dict[str, Any] = {}

    def fake_prepare(cfg: ServiceConfig, *, origin: Any, home: Any, start_ned: Any, hover_throttle: float,
                     **more: Any) -> FlightSetup:
        seen.update(origin=origin, home=home)
        return FlightSetup(guidance_config=GuidanceConfig(hover_throttle=hover_throttle),
                           waypoints_ned=WAYPOINTS, obstacles=[], obstacle_names=[], end_action="hover")

    monkeypatch.setattr(controller, "prepare_flight", fake_prepare)
    cfg = make_cfg(v.port, tmp_path, exit_when_hovering_s=0.5, vehicle=vehicle)
    lines: list[str] = []
    svc = Service(cfg, guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)
    code = asyncio.run(run_with(svc, timeout_s=60))
    return code, lines, seen


def test_set_origin_gives_a_vehicle_without_one_its_origin_and_home(tmp_path: Any,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A vehicle with no EKF origin and no home (GPS-denied): vehicle.set_origin sends
    SET_GPS_GLOBAL_ORIGIN with the configured point in degE7 / mm, set_home a MAV_CMD_DO_SET_HOME
    there (COMMAND_INT, degE7: no float32 rounding); the plan is made on what the vehicle then
    reports, and the flight goes on."""
    with FakeVehicle(speedup=SPEEDUP, send_origin=False, send_home=False) as v:
        code, lines, seen = run_with_origin(v, tmp_path, monkeypatch,
                                            set_origin="47.3977419, 8.5455938, 488.25", set_home=True)
    assert code == EXIT_OK, lines
    assert v.origins_received[:1] == [(473977419, 85455938, 488250)]
    assert v.homes_received[:1] == [(473977419, 85455938, pytest.approx(488.25))]
    assert seen["origin"] == pytest.approx(ORIGIN_GIVEN)
    assert seen["home"] == pytest.approx(ORIGIN_GIVEN)
    assert v.arm_requests[:1] == [1.0] and v.targets


def test_set_origin_is_never_sent_to_a_vehicle_that_has_one(tmp_path: Any,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    with FakeVehicle(speedup=SPEEDUP) as v:
        code, lines, seen = run_with_origin(v, tmp_path, monkeypatch, set_origin=list(ORIGIN_GIVEN))
    assert code == EXIT_OK, lines
    assert v.origins_received == [] and v.homes_received == []
    assert seen["origin"] == pytest.approx((-35.363261, 149.165235, 584.0))     # the fake's own


def test_an_origin_the_vehicle_does_not_confirm_is_refused(tmp_path: Any) -> None:
    """The vehicle ignores SET_GPS_GLOBAL_ORIGIN (an EKF not on external navigation): refused, nothing
    armed or switched, after the retries."""
    with FakeVehicle(speedup=SPEEDUP, send_origin=False, accept_origin=False) as v:
        run_refused(v, tmp_path, "did not confirm the EKF origin", mission=bundled_mission(),
                    vehicle={"set_origin": "47.3977419,8.5455938,488.25"})
        assert len(v.origins_received) >= 2
    assert v.modes_requested == [] and v.arm_requests == []


# -- issue 11: the ground station sees the guidance ------------------------------------------------
@pytest.mark.parametrize("enabled", [True, False], ids=["on", "off"])
def test_named_value_floats_reach_the_vehicle_at_the_configured_rate(tmp_path: Any, patched_plan: Any,
                                                                     enabled: bool) -> None:
    """While it commands, the service sends its NAMED_VALUE_FLOATs every 0.5 s of vehicle time
    (rate_hz 2, by their time_boot_ms), each tick all seven names; the waypoint is one of the plan's;
    with telemetry.enabled false, none."""
    lines: list[str] = []
    with FakeVehicle(speedup=SPEEDUP) as v:
        cfg = make_cfg(v.port, tmp_path, exit_when_hovering_s=1.0, telemetry={"enabled": enabled})
        svc = Service(cfg, guidance_factory=toy_factory(), out=lines.append, startup_timeout_s=10)
        code = asyncio.run(run_with(svc))
    assert code == EXIT_OK, lines
    if not enabled:
        assert v.named_values == []
        return
    wp = [(t, x) for t, n, x in v.named_values if n == "MG_WP"]
    assert len(wp) >= 4
    gaps = np.diff([t for t, _ in wp])
    assert np.all(gaps >= 499) and np.median(gaps) <= 600, gaps
    assert {x for _, x in wp} <= {1.0, 2.0}
    assert {n for _, n, _ in v.named_values} == {"MG_WP", "MG_WPDIST", "MG_CLEAR", "MG_AVOID", "MG_SOLVEMS",
                                                 "MG_STATUS", "MG_PHASE"}
    assert all(x == -1.0 for _, n, x in v.named_values if n == "MG_CLEAR")   # the toy plan has no obstacle


# -- issue 14 part 1: the delay-aware guidance gets the link's measured delay ------------------------
def test_the_delay_aware_guidance_gets_the_round_trip_measured_with_timesync(
        tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """delay_compensation on: the service sends TIMESYNC and passes each step the median round trip
    in vehicle seconds; the fake answers TIMESYNC 0.08 wall seconds late at speed-up 3, so the delay
    is 0.24 vehicle seconds (plus the localhost round trip and the fake's 10 ms loop); off: no
    TIMESYNC is needed and the guidance is called as the paper's."""
    toys: list[Any] = []

    def factory(setup: FlightSetup) -> Any:
        toys.append(ToyGuidance(setup.waypoints_ned, setup.guidance_config.hover_throttle))
        return toys[-1]

    def fake_prepare(cfg: ServiceConfig, *, hover_throttle: float, **more: Any) -> FlightSetup:
        return FlightSetup(guidance_config=GuidanceConfig(hover_throttle=hover_throttle,
                                                          delay_compensation=cfg.guidance.delay_compensation),
                           waypoints_ned=WAYPOINTS, obstacles=[], obstacle_names=[], end_action="hover")

    monkeypatch.setattr(controller, "prepare_flight", fake_prepare)
    for on in (True, False):
        lines: list[str] = []
        with FakeVehicle(speedup=SPEEDUP, timesync_delay_s=0.08) as v:
            cfg = make_cfg(v.port, tmp_path / str(on), exit_when_hovering_s=1.0)
            cfg = cfg.model_copy(update={"guidance": GuidanceConfig(delay_compensation=on)})
            svc = Service(cfg, guidance_factory=factory, out=lines.append, startup_timeout_s=10)
            code = asyncio.run(run_with(svc))
        assert code == EXIT_OK, lines
        delays = toys[-1].link_delays
        if not on:
            assert set(delays) == {None}
            continue
        measured = [d for d in delays if d]
        assert measured and len(measured) > len(delays) // 2, delays
        assert np.median(measured) == pytest.approx(0.08 * SPEEDUP, abs=0.06)
