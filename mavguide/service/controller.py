"""The service: startup checks, the control loop and the failsafes, on one asyncio event loop.

One guidance step per new LOCAL_POSITION_NED sample (paced at T on the vehicle's ``time_boot_ms``),
one SET_ATTITUDE_TARGET per step, sent from the reader callback the moment the sample arrives.
The guidance's commands are only ever sent while the last heartbeat says armed and in the guided
mode. Everything autopilot-specific goes through ``self.ap`` (mavguide.service.autopilot); on PX4
that adds the setpoint stream before arming (level, idle thrust on the ground, hover thrust in the
air; PX4 flies it only in OFFBOARD and refuses to arm there without it), one per position sample
until the first guidance step is sent.
"""

from __future__ import annotations

import asyncio
import math
import os
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mavguide.guidance.takeoff import Takeoff, TakeoffSettings
from mavguide.guidance.types import Command
from mavguide.service.autopilot import (
    LINK_RETRIES,
    AutopilotAdapter,
    apply_writes,
    make_adapter,
    reads_angle_boost,
    recognise,
)
from mavguide.service.config import ServiceConfig
from mavguide.service.failsafe import HeartbeatWatch, SolverWatch, StaleWatch
from mavguide.service.flightlog import FlightLog, LogWriter, Opener, Tlog, new_flight_dir
from mavguide.service.link import Link, LinkError, mavlink
from mavguide.service.plan import FlightSetup, Refused, prepare_flight
from mavguide.service.sdnotify import SdNotify
from mavguide.service.telemetry import TelemetrySender
from mavguide.service.timesync import LinkDelay
from mavguide.service.vehicle import (
    AUTOPILOT_COMPONENT,
    COMMANDING_PHASES,
    LANDED_ON_GROUND,
    Phase,
    VehicleTracker,
)

# exit codes of `mavguide run`
EXIT_OK, EXIT_REFUSED, EXIT_CONFIG, EXIT_INTERNAL = 0, 1, 2, 3

MSG_LOCAL_POSITION_NED, MSG_ATTITUDE, MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION = 32, 30, 49, 242
MSG_EXTENDED_SYS_STATE = 245
EXTENDED_SYS_STATE_PERIOD_S = 0.2   # landed state: enough to see the take-off and the touchdown

DISARM_CONFIRM_S = 0.5      # a disarm ends the run only if no restart shows up this soon after it
# the guided mode at take-control: given up only once this many heartbeats (1 Hz of vehicle time) and
# at least MODE_SWITCH_MIN_S have shown another mode, so that a lossy radio (lost heartbeats do not
# count) or a SITL lagging on a busy machine gets more time; never longer than MODE_SWITCH_MAX_S
MODE_SWITCH_HEARTBEATS = 5
MODE_SWITCH_MIN_S = 5.0
MODE_SWITCH_MAX_S = 30.0
MSG_SYSTEM_TIME = 2
STREAMS_RETRY_S = 1.0       # vehicle seconds without a position sample before the streams are asked again
HANDOVER_HOLD_MAX_S = 15.0  # vehicle s of holding the last waypoint before a LAND/RTL hand-over at most
EMERGENCY_REOPEN_S = 3.0    # wall s of reopening a closed link to command the failsafe mode (SIGTERM, error)
STATUS_EVERY_S = 30.0       # vehicle seconds between two "status:" lines while flying
KEEP_LATENCIES = 6000       # latency samples kept for the summaries (10 min at 10 Hz): memory stays flat

GuidanceFactory = Callable[[FlightSetup], Any]
Printer = Callable[[str], None]


def journal_printer(stream: Any = None) -> Printer:
    """Lines on stdout; with a ``<N>`` syslog level prefix when stdout goes to journald."""
    journald = bool(os.environ.get("JOURNAL_STREAM"))

    def out(line: str) -> None:
        level = 6
        if line.startswith(("ERROR", "FAILSAFE")):
            level = 3
        elif line.startswith("WARNING"):
            level = 4
        print((f"<{level}>" if journald else "") + line, file=stream or sys.stdout, flush=True)

    return out


def default_guidance_factory(setup: FlightSetup) -> Any:
    from mavguide.guidance.guidance import Guidance

    return Guidance(setup.guidance_config, setup.waypoints_ned, setup.obstacles, radius_m=setup.radius_m,
                    speed_mps=setup.speed_mps, hold_s=setup.hold_s)


class Service:
    """Flies one mission. ``await run()`` returns the exit code; ``request_stop()`` is the SIGTERM path."""

    def __init__(self, cfg: ServiceConfig, *, guidance_factory: GuidanceFactory | None = None,
                 out: Printer | None = None, notifier: SdNotify | None = None,
                 startup_timeout_s: float | None = None, log_opener: Opener = open) -> None:
        """``log_opener`` opens the log files (``open``; a test or ``mavguide latency --slow-log-ms``
        gives a slow one)."""
        self.cfg = cfg
        self._log_opener = log_opener
        self.out = out or journal_printer()
        self.notifier = notifier or SdNotify()
        self.guidance_factory = guidance_factory or default_guidance_factory
        self.startup_timeout_s = startup_timeout_s
        self.T = cfg.guidance.sample_time_s
        scale = cfg.link.time_scale
        self.tracker = VehicleTracker()
        self.stale = StaleWatch(cfg.failsafe.stale_position_s, scale)
        self.solver = SolverWatch(cfg.failsafe.max_solver_failures)
        self.hb_watch = HeartbeatWatch(cfg.link.heartbeat_timeout_s, scale)
        self.phase = Phase.CONNECTING
        self.link_up = False
        self.heartbeats = 0                # the vehicle's heartbeats seen (their count paces waits)
        self.setup: FlightSetup | None = None
        self.guidance: Any = None
        self.folder: Path | None = None
        self.flightlog: FlightLog | None = None
        self.tlog: Tlog | None = None
        self.log_writer: LogWriter | None = None
        self.link = Link(cfg.link, self._on_message, self._on_raw, out=self.out,
                         angle_boost=cfg.vehicle.angle_boost,
                         reads_boost=lambda hb: reads_angle_boost(cfg, int(hb.autopilot)))
        # everything autopilot-specific (mavguide.service.autopilot); with vehicle.autopilot auto the
        # vehicle's first heartbeat decides (_startup)
        self.ap: AutopilotAdapter = make_adapter(
            "px4" if cfg.vehicle.autopilot == "px4" else "ardupilot", cfg)
        self.ap.attach(self.link)
        self._keepalive = False            # PX4: the setpoint stream before and while arming
        self._keepalive_sent = 0
        self.link_delay = LinkDelay(cfg.link.time_scale)
        tc = cfg.telemetry
        self.telemetry = (TelemetrySender(self.link.named_value_float, tc.rate_hz, tc.names)
                          if tc.enabled else None)
        self.last_cmd: Command | None = None
        self.latencies_s: deque[float] = deque(maxlen=KEEP_LATENCIES)
        self.step_times_s: deque[float] = deque(maxlen=KEEP_LATENCIES)    # of which Guidance.step
        self.to_send_call_s: deque[float] = deque(maxlen=KEEP_LATENCIES)  # receipt -> the send call
        self.steps = 0
        self.exit_code: int | None = None
        self.failsafe_reason: str | None = None
        self._failsafe_confirmed = False
        self._last_step_ms = -1
        self._last_failsafe_send = -1e9
        self._hover_since_ms: int | None = None
        self._handover_mode: int | None = None
        self._stop_requested = False
        self._done: asyncio.Event | None = None
        self._fatal: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fresh_start = asyncio.Event()
        self._failsafe_pending = False     # failsafe mode to command once the new boot's heartbeat is in
        self._reread: asyncio.Task[None] | None = None
        self._last_jumps = 0
        self._hands_off_clock = -1          # tracker.clock_count when a heartbeat made us hands off
        self._pilot_restart = False         # restarted in the air while the pilot had it: hands off for good
        self._pilot_had_it = False          # restarted while the pilot had it: the fresh start never arms
        self._startup_task: asyncio.Task[None] | None = None
        self._last_rx_wall = -1.0
        self._finish_at: float | None = None
        self.vehicle_restarts = 0
        self.takeoff: Takeoff | None = None
        self.vehicle_plan: Any = None               # mission.source vehicle: what was downloaded
        self._plan_inputs: tuple[float, float | None] = (0.0, None)   # hover throttle, ANGLE_MAX
        self._takeoff_start_ms = 0
        self._handover_end: str | None = None      # LAND/RTL to hand over to once still at the end
        self._handover_hold_since_ms = 0

    # -- public -------------------------------------------------------------------------------
    def request_stop(self) -> None:
        self._stop_requested = True
        if self._done is not None:
            self._done.set()

    async def run(self) -> int:
        self._loop = asyncio.get_running_loop()
        self._done = asyncio.Event()
        background: list[asyncio.Task[None]] = []
        try:
            self._open_logs()
            self.notifier.ready("connecting to the vehicle")
            background = [asyncio.create_task(self._guard(self._heartbeat_task())),
                          asyncio.create_task(self._guard(self._monitor_task()))]
            await self._open_link()
            if self._stop_requested:
                return EXIT_OK
            await self._fly()
            if self._fatal is not None:
                raise self._fatal
            if self._stop_requested:
                await self._on_sigterm()
                return EXIT_OK
            return self.exit_code if self.exit_code is not None else EXIT_OK
        except Refused as e:
            for line in str(e).splitlines():
                self.out(f"ERROR: {line}" if not line.startswith(" ") else line)
            self.out("not flying: nothing was commanded")
            return EXIT_REFUSED
        except LinkError as e:
            self.out(f"ERROR: {e}")
            return EXIT_REFUSED
        except Exception as e:  # the loop must never die silently: failsafe, then non-zero
            self.out(f"ERROR: internal error: {type(e).__name__}: {e}")
            for line in traceback.format_exception(e):
                for sub in line.rstrip().splitlines():
                    self.out(f"ERROR:   {sub}")
            await self._emergency_failsafe()
            return EXIT_INTERNAL
        finally:
            if self._reread is not None:
                background.append(self._reread)
            for t in background:
                t.cancel()
            await asyncio.gather(*background, return_exceptions=True)
            self.notifier.stopping()
            self.notifier.close()
            self._close_logs()
            self.link.close()

    async def _fly(self) -> None:
        """Startup then the flight, until done; a vehicle restart on the ground starts it afresh."""
        assert self._done is not None
        while True:
            self._fresh_start.clear()
            startup = self._startup_task = asyncio.create_task(self._startup())
            done_wait = asyncio.create_task(self._done.wait())
            fresh_wait = asyncio.create_task(self._fresh_start.wait())
            try:
                await asyncio.wait({startup, done_wait, fresh_wait}, return_when=asyncio.FIRST_COMPLETED)
                if startup.done() and not (self._done.is_set() or self._fresh_start.is_set()):
                    if not startup.cancelled():    # cancelled: hands off for good (_on_vehicle_restart)
                        startup.result()  # raises Refused
                    await asyncio.wait({done_wait, fresh_wait}, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for t in (startup, done_wait, fresh_wait):
                    t.cancel()
                await asyncio.gather(startup, done_wait, fresh_wait, return_exceptions=True)
            if self._done.is_set() or not self._fresh_start.is_set():
                if startup.done() and not startup.cancelled() and startup.exception() is not None \
                        and not self._done.is_set():
                    startup.result()
                return
            self._reset_for_fresh_start()

    def _reset_for_fresh_start(self) -> None:
        """Forget the old boot's flight: plan, guidance, watches (the tracker forgot the vehicle)."""
        self.phase = Phase.CONNECTING
        self.setup = None
        self.guidance = None
        self.last_cmd = None
        self._last_step_ms = -1
        self._hover_since_ms = None
        self._handover_mode = None
        self._handover_end = None
        self._keepalive = False
        self.takeoff = None
        self._last_jumps = 0
        self._status_ms = -1
        self.stale.reset()
        self.solver = SolverWatch(self.cfg.failsafe.max_solver_failures)
        self.out("starting afresh: reading the vehicle's state, parameters, origin and home again")

    async def _open_link(self) -> None:
        """Open the link, retrying every 2 s (a serial device may not be there yet at boot)."""
        t0 = time.monotonic()
        attempt = 0
        while True:
            try:
                self.link.open()
                return
            except LinkError as e:
                waited = time.monotonic() - t0
                if self.startup_timeout_s is not None and waited > self.startup_timeout_s:
                    raise
                if attempt % 5 == 0:
                    self.out(f"WARNING: {e}; retrying every 2 s")
                attempt += 1
                self.notifier.status(f"cannot open the link: {e}")
                for _ in range(40):
                    if self._stop_requested:
                        return
                    await asyncio.sleep(0.05)

    async def _guard(self, coro: Any) -> None:
        """A background task that dies takes the service down (failsafe, exit 3), never silently."""
        try:
            await coro
        except asyncio.CancelledError:
            raise
        except Exception as e:
            self._fatal = e
            if self._done is not None:
                self._done.set()

    # -- startup ------------------------------------------------------------------------------
    async def _startup(self) -> None:
        c = self.cfg
        self.out(f"connecting: {c.link.connection} as system {c.link.system_id} component "
                 f"{c.link.component_id}, vehicle system {c.link.target_system}")
        t0 = time.monotonic()
        while not self.tracker.has_heartbeat:
            await self._sleep_progress(t0, "waiting for the vehicle's heartbeat")
        self.link_up = True
        s = self.tracker.state
        key = recognise(c, s.autopilot)
        if key != self.ap.key:
            self.ap = make_adapter(key, c)
            self.ap.attach(self.link)
        how = "vehicle.autopilot" if c.vehicle.autopilot != "auto" else "from its heartbeat"
        self.out(f"autopilot: {self.ap.name} ({how}, HEARTBEAT autopilot {s.autopilot})")
        self.out(f"vehicle found: mode {self.ap.mode_name(s.custom_mode)}, "
                 f"{'armed' if s.armed else 'disarmed'}")
        if self.link.vehicle_signs:
            # ArduPilot obeys only signed commands on a link with a key: not even the streams would come
            raise Refused("the vehicle signs its messages and obeys only signed commands: set "
                          "link.signing_key_file to the vehicle's key")
        self.phase = Phase.PREFLIGHT
        self._request_streams()
        t0 = time.monotonic()
        while self.tracker.state.p_ned is None:
            await self._sleep_progress(t0, "waiting for LOCAL_POSITION_NED (ArduCopter sends it once its "
                                       "EKF has a position: ~40 s after boot with GPS)",
                                       resend=self._request_streams)
        pre = await self.ap.preflight(self.link, self.out)
        hover, angle_max = pre.hover_throttle, pre.angle_max_deg
        await self._get_origin_home()
        if c.mission.source == "vehicle":
            self.vehicle_plan = await self._download_plan()
        self._plan_inputs = (hover, angle_max)
        self.setup = self._plan()
        for w in self.setup.warnings:
            self.out(f"WARNING: {w}")
        self._describe_plan(self.setup)
        self.guidance = self.guidance_factory(self.setup)
        # the vehicle is changed only now that everything has been checked
        await apply_writes(self.link, pre.writes, self.out)
        await self._take_control()

    def _plan(self) -> FlightSetup:
        """prepare_flight on what the vehicle said (its origin, home, position, limits; with
        mission.source vehicle, its mission and fence)."""
        s = self.tracker.state
        assert s.p_ned is not None
        hover, angle_max = self._plan_inputs
        landed = self._landed(s)
        home = self.ap.home_for_plan(s.home, s.origin, s.p_ned, landed)
        if home is not None and s.home is not None and home != s.home:
            self.out(f"home altitude {home[2]:.2f} m AMSL, where the vehicle rests ({self.ap.name} sets its "
                     f"home there when it arms; its HOME_POSITION says {s.home[2]:.2f} m)")
        return prepare_flight(self.cfg, origin=s.origin, home=home, start_ned=s.p_ned, hover_throttle=hover,
                              angle_max_deg=angle_max, landed=landed, vehicle_plan=self.vehicle_plan)

    async def _download_plan(self, *, quiet: bool = False, total_s: float | None = None) -> Any:
        """The mission and fence the vehicle holds (mission.source: vehicle), with progress lines;
        Refused when the download fails (the reason says which item and why). ``total_s`` bounds
        each of the two downloads (the looks while waiting and at the hand-over)."""
        from mavguide.service.mission_protocol import DownloadTimeouts, MissionDownloadError, download_plan

        said: dict[str, int] = {}

        def progress(kind: str, received: int, count: int) -> None:
            if not quiet and (received == count or received - said.get(kind, 0) >= 10):
                said[kind] = received
                self.out(f"downloading the vehicle's {kind}: {received}/{count} items")

        try:
            timeouts = DownloadTimeouts(total_s=total_s) if total_s is not None else None
            plan = await download_plan(self.link, progress=progress, timeouts=timeouts)
        except MissionDownloadError as e:
            raise Refused(f"could not download the mission from the vehicle: {e}") from None
        s = self.tracker.state
        plan = self.ap.vehicle_plan(plan, self.ap.home_for_plan(s.home, s.origin, s.p_ned, self._landed(s)))
        if not quiet:
            self.out(f"the vehicle holds a mission of {max(len(plan.items) - 1, 0)} items and a fence of "
                     f"{len(plan.fence_items)} (plan {plan.digest[:12]})")
        return plan

    async def _vehicle_plan_changed(self, total_s: float) -> bool:
        """While waiting for the pilot (source: vehicle): download the vehicle's plan again; if it is not
        the one planned, plan the new one (refused as at the start when it cannot be flown)."""
        from mavguide.files.vehicle_items import VehicleMission

        try:
            new = await self._download_plan(quiet=True, total_s=total_s)
        except Refused as e:     # a lost look is no new plan: the one checked and planned stays
            self.out(f"WARNING: {e}; flying the plan downloaded before")
            return False
        old = self.vehicle_plan
        # item 0 is the vehicle's home, which ArduPilot moves when it arms: not a change of the plan
        if old is not None and VehicleMission(new.items[1:], new.fence_items).same_plan(
                VehicleMission(old.items[1:], old.fence_items)):
            return False
        self.out(f"the vehicle's mission changed (plan {new.digest[:12]}): planning it")
        self.vehicle_plan = new
        self.setup = self._plan()
        for w in self.setup.warnings:
            self.out(f"WARNING: {w}")
        self._describe_plan(self.setup)
        self.guidance = self.guidance_factory(self.setup)
        self.link.statustext("mavguide: new mission planned")
        return True

    @staticmethod
    def _landed(s: Any) -> bool | None:
        """The vehicle's own word on being on the ground (EXTENDED_SYS_STATE); None if it never said."""
        if s.landed_state is None:
            return None
        return bool(s.landed_state == LANDED_ON_GROUND)

    def _describe_plan(self, setup: FlightSetup) -> None:
        self.out(f"mission: {len(setup.waypoints_ned)} waypoints, {len(setup.obstacles)} obstacles, "
                 f"end: {setup.end_action}")
        for line in setup.info:
            self.out(f"  {line}")
        for i, w in enumerate(setup.waypoints_ned):
            self.out(f"  w{i + 1} NED ({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f})")
        g = setup.guidance_config
        lo, hi = (tuple(round(x, 1) for x in b) for b in (g.r_min_ned, g.r_max_ned))
        self.out(f"position box NED {lo}..{hi}")
        if setup.ground_d_m is not None:
            above = setup.ground_d_m - float(g.r_max_ned[2])
            self.out(f"ground D {setup.ground_d_m:.2f} m; the box's bottom is {above:.2f} m above it "
                     "(only the take-off flies lower)")

    async def _get_origin_home(self) -> None:
        for _ in range(3):
            if self.tracker.state.origin is None:
                self.link.request_message(MSG_GPS_GLOBAL_ORIGIN)
            if self.tracker.state.home is None:
                self.link.request_message(MSG_HOME_POSITION)
            if self.tracker.state.origin is not None and self.tracker.state.home is not None:
                break
            await asyncio.sleep(0.5)
        if self.tracker.state.home is None:
            self.link.command_long(mavlink.MAV_CMD_GET_HOME_POSITION)
            await asyncio.sleep(0.5)
        if self.tracker.state.origin is None and self.cfg.vehicle.set_origin is not None:
            await self._set_origin_home()
        s = self.tracker.state
        self.out(f"EKF origin: {s.origin or 'unknown'}; home: {s.home or 'unknown'}")

    async def _set_origin_home(self) -> None:
        """GPS-denied: the vehicle has no EKF origin, so give it ``vehicle.set_origin``
        (SET_GPS_GLOBAL_ORIGIN, as ArduPilot's non-GPS navigation guides do) and wait for its
        GPS_GLOBAL_ORIGIN; with ``vehicle.set_home`` also set its home there (MAV_CMD_DO_SET_HOME:
        ArduPilot has no SET_HOME_POSITION handler) when it has none. Refused when the vehicle never
        confirms: nothing is flown on an origin the vehicle does not use."""
        v = self.cfg.vehicle
        assert v.set_origin is not None
        lat, lon, alt = v.set_origin
        self.out(f"the vehicle has no EKF origin: setting it to {lat:.7f}, {lon:.7f}, {alt:.2f} m "
                 "(vehicle.set_origin)")
        for _ in range(LINK_RETRIES):
            waiter = asyncio.ensure_future(self.link.wait_message("GPS_GLOBAL_ORIGIN", 1.0))
            await asyncio.sleep(0)
            self.link.set_gps_global_origin(lat, lon, alt)
            if await waiter is not None or self.tracker.state.origin is not None:
                break
        if self.tracker.state.origin is None:
            raise Refused("the vehicle did not confirm the EKF origin sent with vehicle.set_origin (no "
                          "GPS_GLOBAL_ORIGIN came back): is its EKF running on external navigation?")
        got = self.tracker.state.origin
        if abs(got[0] - lat) > 1e-6 or abs(got[1] - lon) > 1e-6:
            self.out(f"WARNING: the vehicle's EKF origin is {got}, not the one sent: it had one already")
        if v.set_home and self.tracker.state.home is None:
            res = await self.link.command_int(mavlink.MAV_CMD_DO_SET_HOME, (0.0, 0.0, 0.0, 0.0),
                                              lat, lon, alt, retries=LINK_RETRIES)
            if res != mavlink.MAV_RESULT_ACCEPTED:
                raise Refused(f"the vehicle did not accept its home at the origin (MAV_CMD_DO_SET_HOME: "
                              f"{'no answer' if res is None else f'MAV_RESULT {res}'})")
            if not await self._wait_state(lambda st: st.home is not None, float(LINK_RETRIES),
                                          lambda: self.link.request_message(MSG_HOME_POSITION)):
                raise Refused("the vehicle accepted its home but sent no HOME_POSITION")

    async def _take_control(self) -> None:
        c, gm = self.cfg, self.ap.guided_mode
        gname = self.ap.mode_name(gm)
        s = self.tracker.state
        if self._pilot_had_it:
            self.out("the vehicle restarted while the pilot had it: not arming it nor selecting "
                     f"{gname}")
        if self.ap.stream_before_arming:
            await self._start_keepalive()
        if c.behaviour.arm == "auto" and not s.armed and not self._pilot_had_it:
            if not s.in_mode(gm):
                self.out(f"switching to {gname}")
                if not await self._switch_mode(gm):
                    raise Refused(f"the vehicle did not switch to {gname}")
            self.out("arming")
            res = await self._arm()
            if res not in (None, mavlink.MAV_RESULT_ACCEPTED):
                raise Refused(f"the vehicle refused to arm (MAV_RESULT {res})")
            if not await self._wait_state(lambda st: st.armed, 5.0):
                raise Refused("the vehicle did not arm")
        else:
            if c.behaviour.arm == "auto" and not self._pilot_had_it:
                self.out("the vehicle is already armed: not taking it; select "
                         f"{gname} to hand it over")
            self.phase = Phase.WAITING
            self.out(f"waiting for the pilot: arm and select {gname}")
            self.notifier.status("waiting for the pilot")
            # armed in the guided mode already: after a restart, or at start with `arm: auto` (e.g. left
            # so by a run that exited 3), that is nobody's hand-over: wait for the pilot to re-select it
            if (self.vehicle_restarts or c.behaviour.arm == "auto") and s.armed and s.in_mode(gm):
                how = "came back from a restart" if self.vehicle_restarts else "is already"
                self.out(f"the vehicle {how} armed in {gname}: not taking "
                         f"it; select another mode and then {gname} again to hand it over")
                while self.tracker.state.armed and self.tracker.state.in_mode(gm):
                    await asyncio.sleep(0.05)
            # the hand-over as of a clock message of this boot: a restarted autopilot's first heartbeat
            # (armed in the guided mode after a watchdog reset) comes before its clock says it restarted
            polled = time.monotonic()
            while not (self.tracker.confirmed.armed and self.tracker.confirmed.in_mode(gm)):
                if c.mission.source == "vehicle" and time.monotonic() - polled >= c.mission.vehicle_poll_s:
                    await self._vehicle_plan_changed(5.0)   # a new upload before the hand-over is flown
                    polled = time.monotonic()
                await asyncio.sleep(0.05)
            self.out("pilot handed over")
            if c.mission.source == "vehicle" and self._on_the_ground():
                # still on the ground: one last, short look (an upload since the last poll), armed in
                # the guided mode with nothing commanded yet; never in the air
                await self._vehicle_plan_changed(2.0)
        self._start_flying("flying the mission")

    async def _switch_mode(self, mode: int) -> bool:
        """Command ``mode`` (again every second) until a heartbeat shows it; False once
        MODE_SWITCH_HEARTBEATS heartbeats and MODE_SWITCH_MIN_S have passed without it, or after
        MODE_SWITCH_MAX_S."""
        hb0, t0 = self.heartbeats, time.monotonic()

        def settled(st: Any) -> bool:
            return bool(st.in_mode(mode)) or (self.heartbeats - hb0 >= MODE_SWITCH_HEARTBEATS
                                              and time.monotonic() - t0 >= MODE_SWITCH_MIN_S)

        self._set_mode(mode)
        await self._wait_state(settled, MODE_SWITCH_MAX_S, lambda: self._set_mode(mode))
        return bool(self.tracker.state.in_mode(mode))

    async def _arm(self) -> int | None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1) until its COMMAND_ACK; an autopilot whose checks settle after
        boot (PX4: TEMPORARILY_REJECTED until "Ready for takeoff!") is asked again for its adapter's
        arm_retry_s vehicle seconds."""
        t0 = time.monotonic()
        bound_s = self.ap.arm_retry_s / self.cfg.link.time_scale
        said = False
        while True:
            res = await self.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, retries=LINK_RETRIES)
            if res != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() - t0 >= bound_s:
                return res
            if not said:
                said = True
                self.out(f"the vehicle refused to arm for now (TEMPORARILY_REJECTED): asking again for up to "
                         f"{self.ap.arm_retry_s:g} s")
            await asyncio.sleep(0.5 / self.cfg.link.time_scale)

    async def _start_keepalive(self) -> None:
        """PX4: the setpoint stream (level, idle on the ground, hover thrust in the air) from now until
        the first step's setpoint, one per position sample (vehicle time), so that arming and
        entering OFFBOARD find a setpoint younger than COM_OF_LOSS_T; waits for the first few."""
        if not self._keepalive:
            self._keepalive, self._keepalive_sent = True, 0
            self.out(f"{self.ap.name}: streaming level setpoints (idle on the ground) before arming and "
                     f"{self.ap.mode_name(self.ap.guided_mode)}")
        if not await self._wait_state(lambda _: self._keepalive_sent >= 3, 5.0):
            raise Refused("no position samples to pace the setpoint stream before arming")

    def _send_keepalive(self) -> None:
        s = self.tracker.state
        if self.phase not in (Phase.PREFLIGHT, Phase.WAITING, Phase.TAKEOFF, Phase.PILOT):
            return
        yaw = (s.attitude_rpy[2] if s.attitude_rpy is not None
               else math.radians(float(self.cfg.guidance.yaw_deg)))
        q = (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
        thrust = 0.0 if self._on_the_ground() else self._plan_inputs[0]
        if self.ap.send_setpoint(self.link, s.time_boot_ms, q, thrust):
            self._keepalive_sent += 1

    def _start_flying(self, why: str) -> None:
        self._last_step_ms = -1
        self._hands_off_clock = -1
        self._left_failsafe = False
        if self.last_cmd is not None and hasattr(self.guidance, "resume"):
            self.guidance.resume()   # the samples before the pause are no increment of (10)
        self.stale.feed(time.monotonic(), self.tracker.state.time_boot_ms)
        finished = self.last_cmd is not None and self.last_cmd.finished
        self.takeoff = None
        if not finished and self._on_the_ground():
            self.takeoff = self._new_takeoff()
            self.phase = Phase.TAKEOFF
            why += f": taking off to {self.takeoff.settings.target_height_m:.2f} m first"
        else:
            self.phase = Phase.HOVERING if finished else Phase.FLYING
        self.out(why)
        self.link.statustext(f"mavguide: {why}")
        self.notifier.status(why)

    def _ground_d(self) -> float:
        """D of the ground under the vehicle: where it sits now if it says it is landed, else the
        plan's ground (the vehicle's home, or the start position)."""
        s = self.tracker.state
        if self._landed(s) and s.p_ned is not None:
            return float(s.p_ned[2])
        if self.setup is not None and self.setup.ground_d_m is not None:
            return float(self.setup.ground_d_m)
        return float(s.p_ned[2]) if s.p_ned is not None else 0.0

    def _on_the_ground(self) -> bool:
        """On the ground by the vehicle's landed state; without one, lower than mission.min_height_m
        above the plan's ground."""
        s = self.tracker.state
        landed = self._landed(s)
        if landed is not None:
            return landed
        if s.p_ned is None:
            return True
        return self._ground_d() - float(s.p_ned[2]) < self.cfg.mission.min_height_m

    def _new_takeoff(self) -> Takeoff:
        """Up to the height of the waypoint being flown to (the mission's NAV_TAKEOFF point, or the
        first waypoint), straight above the start; the MPC takes over just below it."""
        assert self.setup is not None
        g = self.setup.guidance_config
        ground = self._ground_d()
        j = int(getattr(self.guidance, "waypoint_index", 0))
        target = max(ground - float(self.setup.waypoints_ned[j][2]), 0.05)
        tc = self.cfg.takeoff
        handover = (min(tc.handover_height_m, target) if tc.handover_height_m is not None
                    else TakeoffSettings.handover_for(target, self.cfg.mission.min_height_m))
        settings = TakeoffSettings(climb_mps=tc.climb_mps, target_height_m=target,
                                   handover_height_m=handover)
        self._takeoff_start_ms = self.tracker.state.time_boot_ms
        return Takeoff(settings, ground_d_m=ground, hover_throttle=g.hover_throttle,
                       mass_kg=g.mass_kg, gravity_mps2=g.gravity_mps2, yaw_rad=math.radians(g.yaw_deg),
                       waypoint_index=j, sample_time_s=self.T)

    async def _wait_state(self, pred: Callable[[Any], bool], timeout_s: float,
                          resend: Callable[[], None] | None = None) -> bool:
        t0 = time.monotonic()
        last = t0
        while time.monotonic() - t0 < timeout_s:
            if pred(self.tracker.state):
                return True
            if resend is not None and time.monotonic() - last > 1.0:
                resend()
                last = time.monotonic()
            await asyncio.sleep(0.02)
        return pred(self.tracker.state)

    async def _sleep_progress(self, t0: float, what: str, resend: Callable[[], None] | None = None) -> None:
        waited = time.monotonic() - t0
        if self.startup_timeout_s is not None and waited > self.startup_timeout_s:
            raise Refused(f"{what}: nothing after {waited:.0f} s")
        k = int(waited / 5.0)
        if k > getattr(self, "_progress_k", -1) and waited >= 5.0:
            self.out(f"{what} ({waited:.0f} s)")
            if resend is not None:
                resend()
        self._progress_k = k if waited >= 5.0 else -1
        await asyncio.sleep(0.05)

    def _request_streams(self) -> None:
        self.link.request_interval(MSG_LOCAL_POSITION_NED, self.T)
        self.link.request_interval(MSG_ATTITUDE, self.T)
        self.link.request_interval(MSG_EXTENDED_SYS_STATE, EXTENDED_SYS_STATE_PERIOD_S)

    # -- messages and the control step ---------------------------------------------------------
    def _on_raw(self, raw: bytes, outgoing: bool) -> None:
        if self.tlog is not None:
            self.tlog.write(raw, outgoing)

    def _on_message(self, msg: Any, t_recv: float) -> None:
        try:
            now = time.monotonic()
            mtype = msg.get_type()
            if mtype == "STATUSTEXT" and self.phase in COMMANDING_PHASES + (Phase.FAILSAFE,):
                self.out(f"vehicle: {msg.text}")
            if msg.get_srcComponent() != AUTOPILOT_COMPONENT:   # a camera, a companion: not the vehicle
                return
            self._last_rx_wall = now
            reboots = self.tracker.reboots
            new_pos = self.tracker.update(msg, now)
            if self.tracker.reboots != reboots:
                self.stale.new_boot()
                self._on_vehicle_restart()
            if mtype in ("ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"):
                self.stale.tick(int(msg.time_boot_ms))
            if mtype == "HEARTBEAT":
                self._on_heartbeat()
            elif mtype == "TIMESYNC":
                self.link_delay.answer(int(msg.tc1), int(msg.ts1), time.monotonic_ns())
            if new_pos:
                self.stale.feed(now, self.tracker.state.time_boot_ms)
                if self.phase in COMMANDING_PHASES:
                    self._step(t_recv)
                if self._keepalive:
                    self._send_keepalive()
        except Exception as e:  # surfaces in run(): failsafe and exit non-zero
            self._fatal = e
            if self._done is not None:
                self._done.set()

    def _on_vehicle_restart(self) -> None:
        """``time_boot_ms`` went back: the autopilot restarted (the tracker forgot the old boot).

        In flight (we were commanding, or went hands off only on the new boot's first heartbeat:
        no clock message of the old boot came after it): hands off at once and the failsafe: its mode
        is commanded when the new boot's first heartbeat says armed (ArduPilot can come back armed
        after a watchdog reset in flight; a vehicle that comes back disarmed is beyond any command),
        and the run ends with exit 1 once disarmed, as after any failsafe: a human looks at an
        autopilot that rebooted in flight. Already hands off (failsafe, hand-over): stays so.

        The pilot had it (hands off after a pilot's mode change, or armed while we never took it): in
        the air, it is never armed or taken by this run (hands off until it is disarmed, then exit 1);
        on the ground, a fresh start that waits for the pilot to arm and select the guided mode,
        whatever ``behaviour.arm`` says. Otherwise (on the ground, preflight, waiting, disarmed): a
        fresh start, as if the service had just been started. "On the ground" is the old boot's last
        word: its landed state and its height (:meth:`_was_on_the_ground`), never the time since our
        last target.
        """
        self.vehicle_restarts += 1
        self._finish_at = None
        old = self.tracker.before_reboot
        on_ground = self._was_on_the_ground(old)
        # the new boot's heartbeat (disarmed, STABILIZE) may come before its first time_boot_ms: a
        # hand-off that no clock message of the old boot followed was the restart's
        by_restart = (self.phase in (Phase.PILOT, Phase.FAILSAFE)
                      and self._hands_off_clock == self.tracker.clock_count)
        flying = self.phase in COMMANDING_PHASES or by_restart
        pilot_had_it = not flying and (self.phase == Phase.PILOT or old.armed or self._pilot_restart)
        where = ("in flight" if flying else "on the ground" if on_ground else "in the air") + (
            " while the pilot had it" if pilot_had_it else "")
        self.out(f"WARNING: the vehicle's time_boot_ms went back: vehicle restarted {where}")
        if flying:
            self._trip("vehicle restarted in flight", again=True)
            self._start_reread()
        elif self.phase in (Phase.FAILSAFE, Phase.HANDED_OVER, Phase.DONE):
            self._failsafe_pending = self.phase == Phase.FAILSAFE
            self._start_reread()
        elif pilot_had_it and (not on_ground or self._pilot_restart):
            self._pilot_restart = True
            self.phase = Phase.PILOT
            if self._startup_task is not None:
                self._startup_task.cancel()     # waiting for a hand-over that will not be taken
            self.out("the pilot had the vehicle: hands off; this run never arms or takes it, and ends "
                     "once it is disarmed")
            self.link.statustext("mavguide: vehicle restarted: hands off", mavlink.MAV_SEVERITY_WARNING)
            self._start_reread()
        else:
            self._pilot_had_it = self._pilot_had_it or pilot_had_it
            self.link.statustext("mavguide: vehicle restarted: starting afresh")
            self.phase = Phase.PREFLIGHT     # nothing is commanded until the fresh start hands over
            self._fresh_start.set()

    def _was_on_the_ground(self, s: Any) -> bool:
        """On the ground by the vehicle's own word: its landed state not saying otherwise and its
        height above the ground below ``mission.min_height_m``; unknown (neither heard) is not on the
        ground."""
        landed = self._landed(s)
        height = self._height_above_ground(s)
        if landed is False or (height is not None and height >= self.cfg.mission.min_height_m):
            return False
        return landed is True or height is not None

    def _height_above_ground(self, s: Any) -> float | None:
        """Height of a state's position above the plan's ground, else above the vehicle's home."""
        if s.p_ned is None:
            return None
        if self.setup is not None and self.setup.ground_d_m is not None:
            ground = float(self.setup.ground_d_m)
        elif s.origin is not None and s.home is not None:
            ground = float(s.origin[2] - s.home[2])     # home's D in the EKF-origin NED frame
        else:
            return None
        return ground - float(s.p_ned[2])

    def _start_reread(self) -> None:
        if self._loop is not None and (self._reread is None or self._reread.done()):
            self._reread = self._loop.create_task(self._guard(self._reread_vehicle()))

    async def _reread_vehicle(self) -> None:
        """After a restart in flight: the new boot's state and origin, for the log (nothing is flown)."""
        t0 = time.monotonic()
        while not self.tracker.has_heartbeat and time.monotonic() - t0 < 10.0:
            await asyncio.sleep(0.05)
        self._request_streams()
        await self._get_origin_home()
        s = self.tracker.state
        self.out(f"vehicle after the restart: mode {self.ap.mode_name(s.custom_mode)}, "
                 f"{'armed' if s.armed else 'disarmed'}")
        if (self.phase == Phase.FAILSAFE or self._pilot_restart) and self.tracker.has_heartbeat \
                and not s.armed:
            self.out("vehicle disarmed: flight over")
            self._finish(EXIT_REFUSED)

    def _on_heartbeat(self) -> None:
        self.heartbeats += 1
        s = self.tracker.state
        gm, fm = self.ap.guided_mode, self.ap.failsafe_mode
        if self._failsafe_pending and self.phase == Phase.FAILSAFE:
            self._failsafe_pending = False
            if s.armed and not s.in_mode(fm):
                self.out(f"FAILSAFE: the vehicle came back armed in {self.ap.mode_name(s.custom_mode)}: "
                         f"switching to {self.ap.mode_name(fm)}")
                self._set_mode(fm)
                self._last_failsafe_send = time.monotonic()
        if not self.link_up and self.phase != Phase.CONNECTING:
            self.link_up = True
            armed = 'armed' if s.armed else 'disarmed'
            self.out(f"link back: vehicle in {self.ap.mode_name(s.custom_mode)}, {armed}")
            self._request_streams()
        if self.phase in COMMANDING_PHASES and not (s.armed and s.in_mode(gm)):
            self._hands_off_clock = self.tracker.clock_count
            if not s.armed:
                self._disarmed_mid_mission(self.ap.mode_name(s.custom_mode))
            else:
                self.out(f"pilot took over (mode {self.ap.mode_name(s.custom_mode)}): stopped commanding")
                self.link.statustext(f"mavguide: hands off ({self.ap.mode_name(s.custom_mode)})")
                self.phase = Phase.PILOT
                # PX4 takes OFFBOARD back only with a live stream: keep one for behaviour.resume
                self._keepalive = self.ap.stream_before_arming and self.cfg.behaviour.resume
        elif self.phase == Phase.FAILSAFE and not self._failsafe_confirmed and not s.in_mode(gm):
            self._failsafe_confirmed = True
            if s.in_mode(fm):
                self.out(f"FAILSAFE: vehicle in {self.ap.mode_name(s.custom_mode)}")
            else:
                self.out(f"FAILSAFE: the pilot chose {self.ap.mode_name(s.custom_mode)}: hands off")
                self._left_failsafe = True
        elif self.phase == Phase.HANDED_OVER and self._handover_mode is not None and not s.in_mode(gm):
            if s.in_mode(self._handover_mode):
                self.out(f"handed over: vehicle in {self.ap.mode_name(s.custom_mode)}")
            else:
                self.out(f"handed over to the pilot: vehicle in {self.ap.mode_name(s.custom_mode)}")
            self._finish(EXIT_OK)
            return
        if self.phase == Phase.FAILSAFE and self._failsafe_confirmed and not s.in_mode(fm):
            self._left_failsafe = True  # the pilot chose another mode after the failsafe
        fresh = not self.stale.stale(time.monotonic())
        stopping = self._stop_requested or self._fatal is not None
        stopping = stopping or self._pilot_restart
        if self.cfg.behaviour.resume and s.armed and s.in_mode(gm) and fresh and not stopping \
                and (self.phase == Phase.PILOT or (self.phase == Phase.FAILSAFE and self._left_failsafe)):
            self._start_flying(f"{self.ap.mode_name(gm)} again: resuming")
            return
        rereading = self._reread is not None and not self._reread.done()
        if self.phase in (Phase.PILOT, Phase.FAILSAFE) and not s.armed and self._finish_at is None \
                and not rereading:
            self._finish_at = time.monotonic() + DISARM_CONFIRM_S
            # a rebooted ArduPilot streams nothing but HEARTBEAT until asked: ask for its clock now,
            # so that a restart shows up (time_boot_ms back) before the disarm is taken as the end
            self.link.request_message(MSG_SYSTEM_TIME)
            self._request_streams()

    def _finish_if_disarmed(self, now: float) -> None:
        """The run ends DISARM_CONFIRM_S after a disarm, unless the vehicle restarted meanwhile."""
        if self._finish_at is None or now < self._finish_at:
            return
        self._finish_at = None
        s = self.tracker.state
        if self.phase in (Phase.PILOT, Phase.FAILSAFE) and self.tracker.has_heartbeat and not s.armed:
            self.out("vehicle disarmed: flight over")
            self._finish(EXIT_OK if self.phase == Phase.PILOT and not self._pilot_restart else EXIT_REFUSED)

    _left_failsafe = False

    def _disarmed_mid_mission(self, mode: str) -> None:
        """Disarmed while we commanded (ArduCopter's crash check, a motor kill, a disarm by the
        pilot's switch in the guided mode): the mission failed. Hands off; a disarmed vehicle obeys no
        mode, so none is commanded (a restart that shows as this disarm is handled as in flight)."""
        self.phase = Phase.FAILSAFE
        self.failsafe_reason = f"vehicle disarmed in {mode} mid-mission"
        self._failsafe_confirmed = True
        self._left_failsafe = False
        self.out(f"FAILSAFE: vehicle disarmed in {mode} mid-mission (crash check, motor kill?): stopped "
                 "commanding; the mission failed")
        self.link.statustext("mavguide failsafe: disarmed mid-mission", mavlink.MAV_SEVERITY_CRITICAL)
        if self.flightlog is not None:
            self.flightlog.flush()

    def _step(self, t_recv: float) -> None:
        s = self.tracker.state
        assert s.p_ned is not None and s.v_ned is not None
        if self._last_step_ms >= 0 and s.time_boot_ms - self._last_step_ms < 0.75 * self.T * 1000:
            return  # the stream is faster than T: keep the step period at T
        gap_ms = s.time_boot_ms - self._last_step_ms if self._last_step_ms >= 0 else 0
        self._last_step_ms = s.time_boot_ms
        prev = self.last_cmd
        t_step = time.perf_counter()
        cmd: Command | None = self._takeoff_step(s) if self.phase == Phase.TAKEOFF else None
        if cmd is None and self._delay_aware:
            # the sample's age and the command's travel, measured (TIMESYNC); the core adds input_delay_s
            cmd = self.guidance.step(s.p_ned, s.v_ned, link_delay_s=self.link_delay.delay_s(),
                                     t_s=s.time_boot_ms / 1000.0)
        elif cmd is None:
            cmd = self.guidance.step(s.p_ned, s.v_ned)
        self.step_times_s.append(time.perf_counter() - t_step)
        jumps = getattr(self.guidance, "position_jumps", 0)
        if jumps != self._last_jumps and gap_ms > 1500 * self.T:
            self._last_jumps = jumps   # samples were lost: the guidance used T v for this long step
        elif jumps != self._last_jumps:
            self._last_jumps = jumps
            size = float(getattr(self.guidance, "last_jump_m", math.nan))
            self.out(f"WARNING: position jump of {size:.2f} m (EKF reset / GPS glitch): "
                     "not taken as a velocity, flying on from the new estimate")
            self.link.statustext(f"mavguide: position jump {size:.1f} m", mavlink.MAV_SEVERITY_WARNING)
        ok = s.armed and s.in_mode(self.ap.guided_mode) and self.phase in COMMANDING_PHASES
        t_call = time.perf_counter()
        sent = bool(ok and self.ap.send_setpoint(self.link, s.time_boot_ms, cmd.q_frd2ned, cmd.thrust))
        if sent:
            self._keepalive = False     # the steps' setpoints are the stream from now on
        latency = time.perf_counter() - t_recv
        if sent:
            self.latencies_s.append(latency)
            self.to_send_call_s.append(t_call - t_recv)
        self.steps += 1
        self.last_cmd = cmd
        if self.flightlog is not None:
            self.flightlog.write(time_boot_s=s.time_boot_ms / 1000.0, phase=self.phase.value, p_ned=s.p_ned,
                                 v_ned=s.v_ned, cmd=cmd, sent=sent, latency_s=latency)
        self._events(prev, cmd)
        if self.telemetry is not None and self.setup is not None and ok:
            self.telemetry.tick(s.time_boot_ms, cmd, self.phase.value, s.p_ned, self.setup.waypoints_ned,
                                self.setup.obstacles)
        self._status_line(s.time_boot_ms)
        if self.solver.record(cmd.solver_status):
            self._trip(f"{self.solver.consecutive} consecutive solver failures")

    @property
    def _delay_aware(self) -> bool:
        """The plan flies with delay_compensation: each step gets the link's measured delay."""
        return self.setup is not None and bool(self.setup.guidance_config.delay_compensation)

    def _takeoff_step(self, s: Any) -> Command | None:
        """The take-off's command, or None once airborne: then the MPC flies from this sample on, its
        increment and u_{k-1} started afresh (the take-off's samples are no increment of (10))."""
        assert self.takeoff is not None
        cmd = self.takeoff.step(s.p_ned, s.v_ned)
        # airborne by the height and climb rate, and by the vehicle's own landed state (ArduCopter says
        # IN_AIR before it rises); a landed state that lags far behind the height does not hold it back
        lagging = self.takeoff.height_m >= self.takeoff.settings.handover_height_m + 0.5
        if self.takeoff.airborne and (self._landed(s) is not True or lagging):
            if hasattr(self.guidance, "resume"):
                self.guidance.resume()
            self._use_learnt_hover(self.takeoff)
            self.phase = Phase.FLYING
            took = (s.time_boot_ms - self._takeoff_start_ms) / 1000.0
            self._say(f"airborne at {self.takeoff.height_m:.2f} m after {took:.1f} s: flying the mission")
            self.takeoff = None
            return None
        if s.time_boot_ms - self._takeoff_start_ms > 1000.0 * self.cfg.takeoff.timeout_s:
            self._trip(f"take-off: not airborne {self.cfg.takeoff.timeout_s:g} s after the start "
                       f"({self.takeoff.height_m:.2f} m up)")
        return cmd

    def _use_learnt_hover(self, takeoff: Takeoff) -> None:
        """The MPC flies with the hover throttle measured in the climb when it is plausible (within
        25 % of the one it had) and the hover throttle was not given in the config."""
        est, had = takeoff.hover_estimate, takeoff.hover_throttle
        if est is None or self.cfg.vehicle.hover_throttle is not None or not hasattr(self.guidance,
                                                                                      "set_hover_throttle"):
            return
        if abs(est / had - 1.0) > 0.25:
            self.out(f"WARNING: the climb measured a hover throttle of {est:.3f}, implausibly far from "
                     f"{had:.3f}: flying with {had:.3f}")
            return
        self.guidance.set_hover_throttle(est)
        self.out(f"hover throttle measured in the climb: {est:.3f} (was {had:.3f}); flying with it")

    def _events(self, prev: Command | None, cmd: Command) -> None:
        assert self.setup is not None
        n = len(self.setup.waypoints_ned)
        if prev is not None and cmd.waypoint_index != prev.waypoint_index:
            self._say(f"waypoint {prev.waypoint_index + 1}/{n} reached")
        if prev is not None and cmd.avoiding != prev.avoiding:
            self._say("avoiding an obstacle" if cmd.avoiding else "obstacle cleared")
        if cmd.finished and (prev is None or not prev.finished):
            self._say(f"waypoint {n}/{n} reached: mission complete")
            end = self.setup.end_action
            self.phase = Phase.HOVERING
            if end in ("land", "rtl"):
                # the ball (24) is reached at speed: hold the last waypoint (22) until the vehicle is
                # still there, then hand over, so that LAND lands at the waypoint, not where a
                # braking from v-bar ends (0.6 m beyond the ball on the real ArduCopter SITL)
                self._handover_end = end
                self._handover_hold_since_ms = self.tracker.state.time_boot_ms
                self._say(f"stopping at the last waypoint before {end.upper()}")
            else:
                self._say("hovering at the last waypoint")
        if self.phase != Phase.HOVERING:
            return
        s = self.tracker.state
        assert s.p_ned is not None and s.v_ned is not None
        w = self.setup.waypoints_ned[-1]
        still = float(np.linalg.norm(s.v_ned)) < 0.3 and float(np.linalg.norm(s.p_ned - w)) < max(
            0.5, float(self.cfg.guidance.radius_m))
        if self._handover_end is not None:
            waited_s = (s.time_boot_ms - self._handover_hold_since_ms) / 1000.0
            if still or waited_s >= HANDOVER_HOLD_MAX_S:
                end, self._handover_end = self._handover_end, None
                self._handover(end)
            return
        if self.cfg.behaviour.exit_when_hovering_s is not None:
            if not still:
                self._hover_since_ms = None
            elif self._hover_since_ms is None:
                self._hover_since_ms = s.time_boot_ms
            elif s.time_boot_ms - self._hover_since_ms >= 1000 * self.cfg.behaviour.exit_when_hovering_s:
                self.out(f"hovered at the last waypoint for {self.cfg.behaviour.exit_when_hovering_s:g} s")
                hold = self.ap.exit_hold_mode
                if hold is not None:    # PX4 would take the end of the stream for an offboard loss
                    self._hand_over_to(hold)
                else:
                    self._finish(EXIT_OK)

    def _status_line(self, time_boot_ms: int) -> None:
        """Every STATUS_EVERY_S vehicle seconds while flying: steps, waypoint, latency, tasks, memory."""
        if time_boot_ms - self._status_ms < 1000 * STATUS_EVERY_S and self._status_ms >= 0:
            return
        first = self._status_ms < 0
        self._status_ms = time_boot_ms
        if first or self.setup is None or self.last_cmd is None:
            return
        recent = list(self.latencies_s)[-int(STATUS_EVERY_S / self.T):]
        lat = latency_summary(recent)
        rtt = self.link_delay.rtt_s
        link = (f", link round trip {rtt * 1000:.0f} ms" if self._delay_aware and rtt is not None else "")
        self.out(f"status: {self.steps} steps, waypoint {self.last_cmd.waypoint_index + 1}/"
                 f"{len(self.setup.waypoints_ned)}, latency median {lat['median_ms']:.2f} ms "
                 f"p99 {lat['p99_ms']:.2f} ms{link}, {len(asyncio.all_tasks())} tasks, "
                 f"rss {_rss_mb():.1f} MB")

    _status_ms = -1

    def _say(self, text: str) -> None:
        self.out(text)
        self.link.statustext(f"mavguide: {text}")

    def _handover(self, end: str) -> None:
        self._hand_over_to(self.ap.handover_mode(end))

    def _hand_over_to(self, mode: int) -> None:
        self._handover_mode = mode
        self.phase = Phase.HANDED_OVER
        self._say(f"handing over to {self.ap.mode_name(mode)}")
        self._set_mode(mode)
        self._last_failsafe_send = time.monotonic()

    def _set_mode(self, custom_mode: int) -> None:
        """MAV_CMD_DO_SET_MODE as the autopilot reads it (its adapter's params)."""
        self.link.command_long(mavlink.MAV_CMD_DO_SET_MODE, *self.ap.set_mode_params(custom_mode))

    def _finish(self, code: int) -> None:
        self.exit_code = code
        if self.phase not in (Phase.HANDED_OVER, Phase.FAILSAFE, Phase.PILOT):
            self.phase = Phase.DONE
        if self._done is not None:
            self._done.set()

    # -- failsafes ----------------------------------------------------------------------------
    def _trip(self, reason: str, *, again: bool = False) -> None:
        """The failsafe: hands off, the failsafe mode commanded (and re-sent by the monitor until
        applied). ``again``: also when already in the failsafe (e.g. a disarm that was a restart's)."""
        if self.phase == Phase.FAILSAFE and not again:
            return
        self.phase = Phase.FAILSAFE
        self.failsafe_reason = reason
        self._failsafe_confirmed = False
        self._left_failsafe = False
        fm = self.ap.failsafe_mode
        self.out(f"FAILSAFE: {reason}: stopped commanding, switching to {self.ap.mode_name(fm)}")
        self.link.statustext(f"mavguide failsafe: {reason}"[:50], mavlink.MAV_SEVERITY_CRITICAL)
        if self.tracker.has_heartbeat:
            self._set_mode(fm)
        else:  # the vehicle just restarted: command it once its new boot says it is armed
            self._failsafe_pending = True
        self._last_failsafe_send = time.monotonic()
        if self.flightlog is not None:
            self.flightlog.flush()

    async def _monitor_task(self) -> None:
        last_reopen = time.monotonic()
        while True:
            await asyncio.sleep(0.02)
            now = time.monotonic()
            s = self.tracker.state
            self._finish_if_disarmed(now)
            if self.phase in COMMANDING_PHASES and self.stale.stale(now):
                self._trip(f"position stale for {self.stale.age_s(now):.2f} s")
            # lost = nothing at all from the vehicle (a lossy radio loses heartbeats while the
            # position flows; a stale position is the stale watch's business)
            heard = max(s.heartbeat_wall_s, self._last_rx_wall) if s.heartbeat_wall_s >= 0 else -1.0
            if self.link_up and self.hb_watch.lost(heard, now):
                self.link_up = False
                self.out("WARNING: link lost: no heartbeat from the vehicle")
                if self.phase in COMMANDING_PHASES:
                    self._trip("link lost")
            if not self.link_up and s.heartbeat_wall_s >= 0 and now - last_reopen > 2.0:
                last_reopen = now
                if not self.cfg.link.connection.startswith(("udp", "udpout", "udpin")):
                    self.out("reconnecting")
                    try:
                        self.link.reopen()
                    except LinkError as e:
                        self.out(f"WARNING: {e}")
            self._streams_watch(now)
            # re-send only while the vehicle still reports the guided mode: once it shows another
            # mode, ours was applied or the pilot chose one, and the service never fights the pilot
            resend = (self.phase == Phase.FAILSAFE and not self._failsafe_confirmed) or (
                self.phase == Phase.HANDED_OVER)
            resend = resend and s.in_mode(self.ap.guided_mode)
            if resend and now - self._last_failsafe_send > 0.5:
                mode = self.ap.failsafe_mode if self.phase == Phase.FAILSAFE else self._handover_mode
                assert mode is not None
                self._set_mode(mode)
                self._last_failsafe_send = now

    def _streams_watch(self, now: float) -> None:
        """Ask for the streams again when no position sample came for STREAMS_RETRY_S while the
        vehicle's heartbeat does: an autopilot that restarted (ArduPilot forgets message intervals
        at boot and sends only HEARTBEAT until asked), or another ground station that changed the
        rates. Its clock (SYSTEM_TIME) is asked too: that is how a restart is recognised."""
        s = self.tracker.state
        if self.phase in (Phase.CONNECTING, Phase.DONE) or not self.tracker.has_heartbeat:
            return
        if now - s.heartbeat_wall_s > 2.0:
            return
        scale = self.cfg.link.time_scale
        last = s.position_wall_s
        if last >= 0 and (now - last) * scale < STREAMS_RETRY_S:
            return
        if (now - self._streams_asked_wall) * scale < STREAMS_RETRY_S:
            return
        self._streams_asked_wall = now
        self._request_streams()
        self.link.request_message(MSG_SYSTEM_TIME)

    _streams_asked_wall = -1e9

    async def _heartbeat_task(self) -> None:
        while True:
            self.link.send_heartbeat()
            if self.cfg.guidance.delay_compensation:
                self.link.send_timesync(self.link_delay.request(time.monotonic_ns()))
            if self.notifier.watchdog_interval_s is not None and self._fatal is None:
                self.notifier.watchdog()
            await asyncio.sleep(min(1.0, self.notifier.watchdog_interval_s or 1.0))

    async def _on_sigterm(self) -> None:
        self.out("SIGTERM: stopping")
        s = self.tracker.state
        if self.phase in COMMANDING_PHASES or (s.armed and s.in_mode(self.ap.guided_mode)
                                               and self.phase != Phase.WAITING):
            await self._emergency_failsafe("service stopping")

    async def _emergency_failsafe(self, reason: str = "internal error") -> None:
        if self.link.gone:       # a serial/TCP connection that went away: commands on it go nowhere
            self.link.close()
        if self.link.conn is None and not await self._reopen_for_failsafe():
            return
        s = self.tracker.state
        if not s.armed or s.in_mode(self.ap.failsafe_mode):
            return
        self.phase = Phase.FAILSAFE
        self._failsafe_confirmed = False
        self._left_failsafe = False
        fm = self.ap.failsafe_mode
        self.out(f"FAILSAFE: {reason}: switching to {self.ap.mode_name(fm)}")
        self.link.statustext(f"mavguide failsafe: {reason}"[:50], mavlink.MAV_SEVERITY_CRITICAL)
        ok = await self._wait_state(lambda st: st.in_mode(fm), 3.0, lambda: self._set_mode(fm))
        self._set_mode(fm)
        name = self.ap.mode_name(fm)
        self.out(f"vehicle in {name}" if ok else f"WARNING: no confirmation of {name}")

    async def _reopen_for_failsafe(self) -> bool:
        """The link is closed (being reopened after a loss, e.g. a serial device that went away): try
        to open it for EMERGENCY_REOPEN_S, so that the failsafe mode can still be commanded."""
        t0 = time.monotonic()
        while True:
            try:
                self.link.open()
                return True
            except LinkError as e:
                if time.monotonic() - t0 > EMERGENCY_REOPEN_S:
                    self.out(f"ERROR: {e}: the failsafe mode could not be commanded")
                    return False
            await asyncio.sleep(0.25)

    # -- logs ---------------------------------------------------------------------------------
    def _open_logs(self) -> None:
        d = self.cfg.log.directory
        if d is None:
            return
        try:
            self.folder = new_flight_dir(self.cfg.path(d))
            self.log_writer = LogWriter(warn=self.out)
            self.flightlog = FlightLog(self.folder, warn=self.out, writer=self.log_writer,
                                       opener=self._log_opener)
            if self.cfg.log.tlog:
                self.tlog = Tlog(self.folder / "mavlink.tlog", warn=self.out, writer=self.log_writer,
                                 opener=self._log_opener)
        except OSError as e:
            where = self.cfg.path(d)
            raise Refused(f"log.directory: cannot write flight logs in {where}: {e.strerror}") from None
        self.out(f"flight log: {self.folder}")

    def _close_logs(self) -> None:
        """Every exit path (run()'s finally): the queued records, then the files closed and the NPZ
        written on the writer's thread; waits for it (at most CLOSE_WAIT_S) and says what was dropped."""
        if self.flightlog is not None:
            self.flightlog.close()
        if self.tlog is not None:
            self.tlog.close()
        if self.log_writer is not None:
            self.log_writer.close()
            said = self.log_writer.summary()
            if said is not None:
                self.out(said)


def _rss_mb() -> float:
    """Resident memory of this process (Linux /proc; NaN elsewhere)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return math.nan


def latency_summary(latencies_s: Any) -> dict[str, float]:
    if not latencies_s:
        return {"samples": 0, "median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    a = np.sort(np.asarray(latencies_s)) * 1e3
    return {"samples": len(a), "median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a[-1])}
