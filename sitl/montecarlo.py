"""Monte Carlo evaluation of the guidance on the SITL's physics, in-process (the paper's Section 4).

One *campaign* flies ``runs`` realisations of one scenario (waypoints + obstacles) with one
``GuidanceConfig`` (so one perception radius beta). Each run is a closed loop:

* the real :class:`mavguide.Guidance` steps every ``T = config.sample_time_s`` on the TRUE state of the
  simulated vehicle (no estimator, no network);
* its ``q_frd2ned`` and normalized ``thrust`` go to :class:`sitl.physics.QuadBatch` exactly as
  SET_ATTITUDE_TARGET with GUID_OPTIONS = 8 (thrust as throttle) would deliver them, held for the
  ``T / dt`` physics steps until the next command;
* the disturbance is the SITL's :class:`sitl.world.Disturbance`: a constant wind force plus the
  paper's Gaussian force N(0, diag(0.10^2, 0.10^2, 0.07^2)) N.

Reproducibility: run ``i`` of a campaign with seed ``s`` draws its vehicle (Table 1) and its wind from
generators derived from ``numpy.random.SeedSequence(s, spawn_key=(i,))`` only. Its result therefore
does not depend on how runs are grouped into chunks, on the executor or on the number of cores.

Start: every run starts hovering (level, at rest, rotors at the hover speed) at the scenario's start
point, by default the first waypoint, as the paper's Figures 3-4 (all trajectories leave from w1).
It ends ``settle_s`` after the guidance reports ``finished`` (the last waypoint's ball reached) or at
``max_time_s``.

Parallelism: the runs of a chunk are stepped together as arrays (one ``QuadBatch`` of the chunk's
vehicles; one ``Guidance`` per run, called in turn at each sample time). Chunks go to any
``concurrent.futures.Executor``: by default a local process pool over the CPU cores; a Dask cluster
works through ``distributed.Client(...).get_executor()``.

Outputs (``write_campaign``): ``summary.json`` and ``runs.npz``, each written to a temporary file in
the output directory and renamed into place, so a failure never leaves a half-written file.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from mavguide.config import GuidanceConfig
from mavguide.guidance.limits import vehicle_limits
from mavguide.guidance.polytope import Polytope
from sitl.mc_link import SAMPLE, LinkSettings, RunLink

FloatArray = npt.NDArray[np.float64]

LIMIT_TOL = 1e-6
"""Tolerance of the input-limit and position-box checks (issue 5)."""

GainsName = Literal["arducopter", "paper"]
HoverThrottleSource = Literal["true", "nominal"]


class MonteCarloError(Exception):
    """A campaign that cannot be run or read; the message says why (no traceback for users)."""


# --------------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """What is flown: waypoints (n, 3) NED, the obstacles (margin applied) and optional per-waypoint data.

    ``obstacles`` are given to the guidance AND are the ones collisions are counted against.
    ``start_ned`` defaults to the first waypoint.
    """

    waypoints_ned: FloatArray
    obstacles: tuple[Polytope, ...] = ()
    obstacle_names: tuple[str, ...] = ()
    radius_m: FloatArray | None = None
    speed_mps: FloatArray | None = None
    hold_s: FloatArray | None = None
    start_ned: FloatArray | None = None
    mission_path: str = ""
    obstacles_path: str = ""
    raw_obstacles: tuple[Polytope, ...] | None = None   # without their margins (None: as obstacles)
    margins_m: tuple[float, ...] | None = None
    inserted: tuple[bool, ...] | None = None            # per waypoint: a detour waypoint of the planner

    def start(self) -> FloatArray:
        s = self.waypoints_ned[0] if self.start_ned is None else self.start_ned
        return np.asarray(s, dtype=float).reshape(3)


@dataclass(frozen=True)
class CampaignSettings:
    """How the runs are drawn and flown (everything except the scenario).

    hover_throttle: the hover throttle the guidance converts force to throttle with: ``"nominal"``
    (default: ``guidance.hover_throttle`` for every vehicle, as the service reads MOT_THST_HOVER from
    the SITL, and as the paper's controller, which does not know the drawn k_f) or ``"true"`` (each
    drawn vehicle's own, as a well-learned MOT_THST_HOVER would give it).
    guard_m: the guidance avoids the obstacles grown by this much (every face moved out); collisions
    are still counted against the scenario's obstacles themselves.
    """

    runs: int = 100
    seed: int = 0
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    gains: GainsName = "arducopter"
    uncertainty: bool = True
    gusts: bool = True
    wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hover_throttle: HoverThrottleSource = "nominal"
    physics_dt_s: float = 0.002
    store_hz: float = 50.0
    max_time_s: float = 60.0
    settle_s: float = 4.0
    guard_m: float = 0.0
    link: LinkSettings = field(default_factory=LinkSettings)   # loss / latency / jitter both ways

    def validate(self) -> None:
        if self.runs < 1:
            raise MonteCarloError(f"runs must be at least 1, got {self.runs}")
        if not (self.physics_dt_s > 0 and math.isfinite(self.physics_dt_s)):
            raise MonteCarloError(f"physics dt must be positive, got {self.physics_dt_s}")
        ratio = self.guidance.sample_time_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise MonteCarloError(
                f"the guidance sample time {self.guidance.sample_time_s} s must be a whole number of "
                f"physics steps of {self.physics_dt_s} s")
        every = 1.0 / (self.store_hz * self.physics_dt_s)
        if self.store_hz < 50.0 - 1e-9 or abs(every - round(every)) > 1e-6 or round(every) < 1:
            raise MonteCarloError(
                f"store rate {self.store_hz} Hz must be at least 50 Hz and divide the physics rate "
                f"{1.0 / self.physics_dt_s:g} Hz")
        if not self.max_time_s > 0:
            raise MonteCarloError(f"max time must be positive, got {self.max_time_s}")
        if not (self.guard_m >= 0 and math.isfinite(self.guard_m)):
            raise MonteCarloError(f"guard must be >= 0, got {self.guard_m}")
        if self.settle_s < 0:
            raise MonteCarloError(f"settle time must be >= 0, got {self.settle_s}")
        if self.gains not in ("arducopter", "paper"):
            raise MonteCarloError(f"unknown attitude gains {self.gains!r} (arducopter or paper)")

    def as_json(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "seed": self.seed,
            "guidance": self.guidance.model_dump(mode="json"),
            "attitude_gains": self.gains,
            "uncertainty": self.uncertainty,
            "gusts": self.gusts,
            "wind_ned": list(self.wind_ned),
            "hover_throttle": self.hover_throttle,
            "physics_dt_s": self.physics_dt_s,
            "store_hz": self.store_hz,
            "max_time_s": self.max_time_s,
            "settle_s": self.settle_s,
            "guard_m": self.guard_m,
        }


def run_seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """The seed sequence of run ``index`` of a campaign: depends on (seed, index) only."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(index),))


# --------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------
@dataclass
class RunResult:
    """One run: its stored samples (one time base, ``store_hz``) and what was measured on it."""

    index: int
    t_s: FloatArray
    p_ned: FloatArray
    v_ned: FloatArray
    u_ned: FloatArray
    completed: bool
    mission_time_s: float | None
    solve_time_s: FloatArray
    status_counts: dict[str, int]
    input_limit_violations: int
    box_violation: bool
    collided: bool
    max_penetration_m: float
    min_clearance_m: float
    hover_throttle: float
    hover_throttle_commanded: float
    final_overshoot_m: float | None = None   # farthest from the last waypoint after reaching its ball
    cpu_s: float = 0.0        # this run's share of its chunk's CPU time (thread time of the worker)
    worker_pid: int = 0       # the process that flew it (the summary counts other processes' CPU)

    def without_samples(self) -> RunResult:
        """The same result without its stored samples (what a campaign keeps once they are on disk)."""
        empty = np.zeros((0, 3))
        return replace(self, t_s=np.zeros(0), p_ned=empty, v_ned=empty, u_ned=empty)

    def brief(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "completed": self.completed,
            "mission_time_s": self.mission_time_s,
            "collided": self.collided,
            "max_penetration_m": self.max_penetration_m,
            "min_clearance_m": self.min_clearance_m,
            "input_limit_violations": self.input_limit_violations,
            "position_box_violation": self.box_violation,
            "solver_status": dict(self.status_counts),
            "hover_throttle": self.hover_throttle,
            "hover_throttle_commanded": self.hover_throttle_commanded,
            "final_overshoot_m": self.final_overshoot_m,
        }


@dataclass
class CampaignResult:
    settings: CampaignSettings
    scenario: Scenario
    runs: list[RunResult]
    wall_s: float
    workers: int
    chunks: int
    executor: str

    def summary(self, wall_s: float | None = None, cpu_start_s: float = 0.0) -> dict[str, Any]:
        return summarize(self, wall_s=self.wall_s if wall_s is None else wall_s, cpu_start_s=cpu_start_s)


# --------------------------------------------------------------------------------------------------
# Geometry of the stored samples
# --------------------------------------------------------------------------------------------------
def obstacle_stats(points_ned: FloatArray, obstacles: Sequence[Polytope]) -> tuple[bool, float, float]:
    """(collided, max_penetration_m, min_clearance_m) of a set of points against the obstacles.

    collided: some point strictly inside some obstacle (A p < b on every row). Penetration: the
    largest depth min(b - A p) of an inside point (0 if none). Clearance: the smallest exact
    Euclidean distance (15) from an outside point to an obstacle; if some point is strictly inside,
    the clearance is minus the penetration (negative). With no obstacles: (False, 0, inf).
    """
    if not obstacles or points_ned.shape[0] == 0:
        return False, 0.0, math.inf
    from mavguide.guidance.obstacles import distance

    collided = False
    max_pen = 0.0
    min_clear = math.inf
    for poly in obstacles:
        s = points_ned @ poly.A.T - poly.b  # (n, m): > 0 outside that face
        worst = s.max(axis=1)  # max_i (a_i p - b_i): a lower bound of the distance (unit normals)
        inside = worst < 0.0
        if np.any(inside):
            collided = True
            max_pen = max(max_pen, float(-worst[inside].min()))
            continue
        # exact distance only where the lower bound could still beat the best found
        order = np.argsort(worst)
        for k in order:
            if worst[k] >= min_clear:
                break
            min_clear = min(min_clear, float(distance(poly, points_ned[k])))
    if collided:
        min_clear = -max_pen
    return collided, max_pen, min_clear


def outside_box(points_ned: FloatArray, lo: Sequence[float], hi: Sequence[float],
                tol: float = LIMIT_TOL) -> bool:
    """Whether some point lies outside the box [lo, hi] by more than ``tol``."""
    lo_ = np.asarray(lo, dtype=float)
    hi_ = np.asarray(hi, dtype=float)
    return bool(np.any(points_ned < lo_ - tol) or np.any(points_ned > hi_ + tol))


def count_outside(values: FloatArray, lo: Sequence[float], hi: Sequence[float],
                  tol: float = LIMIT_TOL) -> int:
    """Number of rows of ``values`` (k, 3) with some entry outside [lo, hi] by more than ``tol``."""
    if values.shape[0] == 0:
        return 0
    lo_ = np.asarray(lo, dtype=float)
    hi_ = np.asarray(hi, dtype=float)
    bad = np.any((values < lo_ - tol) | (values > hi_ + tol), axis=1)
    return int(np.count_nonzero(bad))


# --------------------------------------------------------------------------------------------------
# One chunk of runs, stepped together (runs in a worker process)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChunkTask:
    """Everything a worker needs, as plain picklable data (polytopes travel as A, b)."""

    run_indices: tuple[int, ...]
    settings: CampaignSettings
    waypoints_ned: FloatArray
    obstacles_ab: tuple[tuple[FloatArray, FloatArray, str], ...]
    radius_m: FloatArray | None
    speed_mps: FloatArray | None
    hold_s: FloatArray | None
    start_ned: FloatArray


def _make_task(scenario: Scenario, settings: CampaignSettings, indices: Sequence[int]) -> ChunkTask:
    return ChunkTask(
        run_indices=tuple(int(i) for i in indices),
        settings=settings,
        waypoints_ned=np.asarray(scenario.waypoints_ned, dtype=float),
        obstacles_ab=tuple((np.array(o.A), np.array(o.b), o.name) for o in scenario.obstacles),
        radius_m=scenario.radius_m,
        speed_mps=scenario.speed_mps,
        hold_s=scenario.hold_s,
        start_ned=scenario.start(),
    )


def _gains(name: str) -> Any:
    from sitl import attitude_control

    return attitude_control.PAPER if name == "paper" else attitude_control.ARDUCOPTER_LIKE


RunHook = Callable[[str, int, float], None]
"""hook(event, key, value), for the progress line: ("run", run_index, collided 0/1) as soon as a run has
ended; ("time", first run index of the chunk, simulated time s) every TICK_S of simulated time;
("chunk", first run index of the chunk, runs collided) when a given executor returns a whole chunk."""

TICK_S = 1.0

_RUN_HOOK: RunHook | None = None
"""Set in the parent before its own process pool forks; the forked workers inherit it (a queue's put)."""


def simulate_chunk(task: ChunkTask, on_run_done: RunHook | None = None) -> list[RunResult]:
    """Fly the runs of one chunk together; a pure function of ``task`` (used by every executor)."""
    from mavguide.guidance.guidance import Guidance
    from sitl.params import nominal_params, sample_params
    from sitl.physics import QuadBatch
    from sitl.world import Disturbance

    cpu0 = time.thread_time()
    hook = on_run_done if on_run_done is not None else _RUN_HOOK
    st = task.settings
    cfg0 = vehicle_limits(st.guidance)     # the box flown (limits: vehicle), for the accounting too
    n = len(task.run_indices)
    obstacles = [Polytope(A, b, name=name) for A, b, name in task.obstacles_ab]
    avoided = [o.expanded(st.guard_m) for o in obstacles] if st.guard_m > 0 else obstacles
    dt = st.physics_dt_s
    steps_per_control = int(round(cfg0.sample_time_s / dt))
    store_every = int(round(1.0 / (st.store_hz * dt)))
    max_steps = int(math.floor(st.max_time_s / dt + 1e-9))

    params = []
    wind_seeds = []
    link_seeds: list[int] = []
    for i in task.run_indices:
        # a third child for the link: spawn(3)'s first two are spawn(2)'s, so old results stand
        vehicle_ss, wind_ss, link_ss = run_seed_sequence(st.seed, i).spawn(3)
        link_seeds.append(int(link_ss.generate_state(1, np.uint64)[0]))
        vehicle_rng = np.random.default_rng(vehicle_ss)
        params.append(sample_params(vehicle_rng) if st.uncertainty else nominal_params())
        wind_seeds.append(int(wind_ss.generate_state(1, np.uint64)[0]))
    # each vehicle's forces come from its own seed only (sitl.world: vehicle k of a batch sees what a
    # Disturbance of that vehicle alone would): the wind of run i depends on (seed, i) only
    disturbance = Disturbance(wind_seeds, wind_force_ned=st.wind_ned, gusts=st.gusts)

    guidances = []
    commanded_hover = []
    for p in params:
        ht = float(p.hover_throttle) if st.hover_throttle == "true" else cfg0.hover_throttle
        ht = min(max(ht, 1e-3), 0.999)
        commanded_hover.append(ht)
        cfg = cfg0 if ht == cfg0.hover_throttle else cfg0.model_copy(update={"hover_throttle": ht})
        guidances.append(Guidance(cfg, task.waypoints_ned, avoided, radius_m=task.radius_m,
                                  speed_mps=task.speed_mps, hold_s=task.hold_s))

    p0 = np.repeat(task.start_ned.reshape(1, 3), n, axis=0)
    hover_true = np.array([p.hover_throttle for p in params], dtype=float)
    batch = QuadBatch(params, _gains(st.gains), dt_s=dt, p0_ned=p0, throttle0=np.clip(hover_true, 0.0, 1.0))

    max_samples = max_steps // store_every + 2
    P = np.zeros((n, max_samples, 3))
    V = np.zeros((n, max_samples, 3))
    U = np.zeros((n, max_samples, 3))
    n_samples = np.zeros(n, dtype=int)
    active = np.ones(n, dtype=bool)
    finish_t = np.full(n, np.nan)
    end_step = np.full(n, max_steps, dtype=int)
    solve: list[list[float]] = [[] for _ in range(n)]
    forces: list[list[FloatArray]] = [[] for _ in range(n)]
    status: list[dict[str, int]] = [{} for _ in range(n)]
    results: list[RunResult | None] = [None] * n

    q_cmd = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
    thr_cmd = np.array(commanded_hover, dtype=float)
    u_cmd = np.zeros((n, 3))
    u_cmd[:, 2] = -cfg0.mass_kg * cfg0.gravity_mps2

    def finish(j: int) -> None:
        m = int(n_samples[j])
        pj = P[j, :m].copy()
        collided, pen, clear = obstacle_stats(pj, obstacles)
        fj = np.array(forces[j]).reshape(-1, 3)
        over = math.nan
        if not math.isnan(finish_t[j]):   # farthest from the last waypoint once its ball was reached
            first = int(math.ceil(finish_t[j] / (store_every * dt) - 1e-9))
            after = pj[first:] - task.waypoints_ned[-1]
            over = float(np.sqrt((after * after).sum(axis=1)).max()) if after.size else 0.0
        results[j] = RunResult(
            index=task.run_indices[j],
            t_s=np.arange(m, dtype=np.float64) * (store_every * dt),
            p_ned=pj,
            v_ned=V[j, :m].copy(),
            u_ned=U[j, :m].copy(),
            completed=not math.isnan(finish_t[j]),
            mission_time_s=None if math.isnan(finish_t[j]) else float(finish_t[j]),
            solve_time_s=np.array(solve[j]),
            status_counts=status[j],
            input_limit_violations=count_outside(fj, cfg0.f_min_ned, cfg0.f_max_ned),
            box_violation=outside_box(pj, cfg0.r_min_ned, cfg0.r_max_ned),
            collided=collided,
            max_penetration_m=pen,
            min_clearance_m=clear,
            hover_throttle=float(params[j].hover_throttle),
            hover_throttle_commanded=commanded_hover[j],
            final_overshoot_m=None if math.isnan(over) else over,
            worker_pid=os.getpid(),
        )
        if hook is not None:
            hook("run", task.run_indices[j], float(collided))

    def apply(j: Any, cmd: Any) -> None:
        q_cmd[j] = cmd.q_frd2ned
        thr_cmd[j] = cmd.thrust
        u_cmd[j] = cmd.force_ned

    def stepped(j: Any, cmd: Any, t: float, k: int, next_end: int) -> int:
        """The accounting of one guidance step of run j at t (physics step k); the next end step."""
        solve[j].append(float(cmd.solve_time_s))
        forces[j].append(np.asarray(cmd.force_ned, dtype=float))
        key = getattr(cmd.solver_status, "value", str(cmd.solver_status))
        status[j][key] = status[j].get(key, 0) + 1
        if cmd.finished and math.isnan(finish_t[j]):
            finish_t[j] = round(t, 9)
            end_step[j] = min(max_steps, k + int(round(st.settle_s / dt)))
            next_end = min(next_end, int(end_step[j]))
        return next_end

    # the radio link (sitl.mc_link), when the campaign has one: samples down, commands up, per run
    links = [RunLink(st.link, seed) for seed in link_seeds] if st.link.active else None
    next_rel = np.full(n, np.inf)
    rtt_s = st.link.round_trip_s     # what the service's TIMESYNC would measure

    tick_every = max(1, int(round(TICK_S / dt)))
    # per physics step only what must be: the command and the gust are held (recomputed when they
    # change), the active set and the next end are kept instead of searched for at every step
    act = np.arange(n)
    next_end = int(end_step.min())
    period = disturbance.period_s
    gust_k = -1
    f_ext = disturbance.force_ned(0.0)
    for k in range(max_steps + 1):
        t = k * dt
        if hook is not None and k % tick_every == 0:
            hook("time", task.run_indices[0], t)
        if k % steps_per_control == 0:
            p_now = batch.p_ned.copy()
            v_now = batch.v_ned.copy()
            if links is None:
                for j in act:
                    cmd = guidances[j].step(p_now[j], v_now[j])
                    apply(j, cmd)
                    next_end = stepped(j, cmd, t, k, next_end)
            else:                   # each sample goes down the run's link; what arrives is below
                for j in act:
                    links[j].send_sample(t, p_now[j], v_now[j])
                    next_rel[j] = links[j].next_s()
        if links is not None:
            for j in act[next_rel[act] <= t + 1e-12]:
                while True:
                    arrived = links[j].due(t)
                    if not arrived:
                        break
                    for kind, payload in arrived:
                        if kind == SAMPLE:     # at the guidance: its command goes up the link
                            cmd = guidances[j].step(payload[0], payload[1], link_delay_s=rtt_s, t_s=t)
                            next_end = stepped(j, cmd, t, k, next_end)
                            links[j].send_command(t, cmd)
                        else:                  # at the vehicle: it flies this command from now on
                            apply(j, payload)
                next_rel[j] = links[j].next_s()
        if k % store_every == 0:
            s = n_samples[act]
            P[act, s] = batch.p_ned[act]
            V[act, s] = batch.v_ned[act]
            U[act, s] = u_cmd[act]
            n_samples[act] += 1
        if k >= next_end:
            for j in act[end_step[act] <= k]:
                active[j] = False
                finish(int(j))
            act = np.flatnonzero(active)
            if act.size == 0:
                break
            next_end = int(end_step[act].min())
        gk = math.floor(t / period + 1e-9)     # the gust period of t, as Disturbance.gust_ned has it
        if gk != gust_k:
            f_ext, gust_k = disturbance.force_ned(t), gk
        batch.step(q_cmd, thr_cmd, f_ext)
    done = [r for r in results if r is not None]
    share = (time.thread_time() - cpu0) / max(1, len(done))
    for r in done:
        r.cpu_s = share
    return done


# --------------------------------------------------------------------------------------------------
# The campaign: chunks over an executor
# --------------------------------------------------------------------------------------------------
ProgressFn = Callable[[int, int, int, float, float | None], None]
"""progress(runs_done, runs_total, collided_so_far, elapsed_s, time_left_s or None)."""


class _Tracker:
    """Turns run/time events into progress calls with an estimate of the time left.

    All runs of a chunk fly at once, so runs end in bursts; the estimate uses simulated time instead:
    each chunk must fly until its last run ends, expected at ``expected_s`` of simulated time (from the
    mission's length until runs have ended, then from the longest run seen).
    """

    def __init__(self, tasks: Sequence[ChunkTask], expected_s: float, progress: ProgressFn | None,
                 t0: float) -> None:
        self.total = sum(len(t.run_indices) for t in tasks)
        self.sim = {t.run_indices[0]: 0.0 for t in tasks}
        self.sizes = {t.run_indices[0]: len(t.run_indices) for t in tasks}
        self.left = dict(self.sizes)
        self.chunk_of = {i: t.run_indices[0] for t in tasks for i in t.run_indices}
        self.expected_s = expected_s
        self.longest_s = 0.0
        self.done = 0
        self.collided = 0
        self.progress = progress
        self.t0 = t0

    def __call__(self, event: str, key: int, value: float) -> None:
        if event == "time":
            self.sim[key] = max(self.sim.get(key, 0.0), value)
        elif event == "chunk":   # every run of the chunk starting at run ``key``; ``value`` collided
            c = self.chunk_of.get(key)
            n = self.left.get(c, 0) if c is not None else 0
            self.done += n
            self.collided += int(value)
            if c is not None:
                self.left[c] = 0
        else:
            self.done += 1
            self.collided += int(value > 0)
            c = self.chunk_of.get(key)
            if c is not None:
                self.left[c] -= 1
                self.longest_s = max(self.longest_s, self.sim[c])
        if self.progress is not None:
            self.progress(self.done, self.total, self.collided, time.monotonic() - self.t0, self.eta())

    def eta(self) -> float | None:
        if self.done >= self.total:
            return 0.0
        longest = max((self.sim[c] for c in self.sim if self.left[c] > 0), default=0.0)
        expected = max(self.expected_s if self.done == 0 else self.longest_s, longest)
        flown = sum(self.sim.values())
        remaining = sum(max(0.0, expected - self.sim[c]) for c in self.sim if self.left[c] > 0)
        if flown <= 0.0:     # no simulated-time events (a given executor reports whole chunks)
            if self.done == 0:
                return None
            elapsed = max(time.monotonic() - self.t0, 1e-6)
            return elapsed * (self.total - self.done) / self.done
        rate = flown / max(time.monotonic() - self.t0, 1e-6)  # simulated s per wall s, all workers
        return remaining / rate


def expected_flight_s(scenario: Scenario, settings: CampaignSettings) -> float:
    """A rough flight time for the first progress estimates: legs at v-bar, 2 s per corner, settle."""
    pts = np.vstack([scenario.start(), np.asarray(scenario.waypoints_ned, dtype=float)])
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    t = length / settings.guidance.speed_mps + 2.0 * len(pts) + settings.settle_s
    return min(t, settings.max_time_s)


def chunk_indices(runs: int, chunk_size: int) -> list[list[int]]:
    """Split run indices 0..runs-1 into consecutive chunks of at most ``chunk_size``."""
    size = max(1, int(chunk_size))
    return [list(range(a, min(runs, a + size))) for a in range(0, runs, size)]


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


MAX_CHUNK = 200
"""Default largest chunk: a chunk's stored samples take ~0.2 MB a run in its worker until it returns."""

RunSink = Callable[[RunResult], None]
"""sink(run): called in the calling process for every run as its chunk comes back (e.g. RunsWriter.add)."""


def default_chunk_size(runs: int, workers: int, *, in_process: bool = False) -> int:
    """Runs per chunk: the physics step costs about the same for 1 or 50 vehicles, so few, large
    chunks are fastest (on a Dask cluster too, whose workers also take time to start): a whole
    number of rounds of one chunk per worker, each at most :data:`MAX_CHUNK` runs."""
    if in_process:
        return max(1, min(runs, MAX_CHUNK))
    parts = workers * math.ceil(runs / (workers * MAX_CHUNK))
    return max(1, math.ceil(runs / parts))


def run_campaign(
    scenario: Scenario,
    settings: CampaignSettings,
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    chunk_size: int | None = None,
    progress: ProgressFn | None = None,
    sink: RunSink | None = None,
    executor_name: str | None = None,
) -> CampaignResult:
    """Fly a campaign and return every run (sorted by index).

    executor: any ``concurrent.futures.Executor`` (its ``submit`` is called once per chunk with
    :func:`simulate_chunk`); e.g. ``distributed.Client(address).get_executor()`` for a Dask cluster
    (``sitl.montecarlo_dask``). Without one: ``workers`` processes (default: the CPU cores available;
    1 runs in this process). With an executor, ``workers`` is its number of workers (for the chunking).
    chunk_size: runs stepped together in one QuadBatch (default :func:`default_chunk_size`).
    sink: every run goes to it as soon as its chunk is back, and the campaign keeps the run without
    its stored samples (:meth:`RunResult.without_samples`): memory does not grow with the samples of
    a large campaign (the CLI streams them into runs.npz with :class:`RunsWriter`).
    """
    settings.validate()
    t0 = time.monotonic()
    n_workers = default_workers() if workers is None else max(1, int(workers))
    in_process = executor is None and (n_workers <= 1 or settings.runs == 1)
    if chunk_size is None:
        chunk_size = default_chunk_size(settings.runs, n_workers, in_process=in_process)
    chunks = chunk_indices(settings.runs, chunk_size)
    tasks = [_make_task(scenario, settings, c) for c in chunks]
    results: list[RunResult] = []
    on_run = _Tracker(tasks, expected_flight_s(scenario, settings), progress, t0)
    if progress is not None:    # at once: a cluster's first chunk may take a while to come back
        progress(0, settings.runs, 0, time.monotonic() - t0, None)

    def keep(rs: Sequence[RunResult]) -> None:
        for r in rs:
            if sink is not None:
                sink(r)
            results.append(r if sink is None else r.without_samples())

    if in_process or (executor is None and len(tasks) == 1):
        name = "in-process"
        for task in tasks:
            keep(simulate_chunk(task, on_run_done=on_run))
    else:
        name = _run_on_executor(tasks, executor, min(n_workers, len(tasks)), on_run, keep)
    if executor_name is not None:
        name = executor_name
    results.sort(key=lambda r: r.index)
    return CampaignResult(settings=settings, scenario=scenario, runs=results, wall_s=time.monotonic() - t0,
                          workers=n_workers, chunks=len(tasks), executor=name)


def _run_on_executor(tasks: Sequence[ChunkTask], executor: Executor | None, workers: int,
                     on_run: RunHook, keep: Callable[[Sequence[RunResult]], None]) -> str:
    """Chunks on the given executor (progress per chunk) or on our own fork pool (progress per run)."""
    global _RUN_HOOK
    queue = None
    ex: Executor
    if executor is None:
        ex, queue = _process_pool(workers)
        if queue is not None:
            put = queue.put
            _RUN_HOOK = lambda e, k, v: put((e, k, v))  # noqa: E731 - inherited by the workers forked below
    else:
        ex = executor
    name = type(ex).__name__
    try:
        futures: set[Future[list[RunResult]]] = {ex.submit(simulate_chunk, task) for task in tasks}
        _RUN_HOOK = None
        try:
            pending = futures
            while pending:
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                while queue is not None and not queue.empty():
                    on_run(*queue.get())
                while done:                  # a done future holds its chunk's samples: let each go
                    fut = done.pop()
                    futures.discard(fut)
                    rs = fut.result()
                    del fut
                    keep(rs)
                    if queue is None:        # a given executor: the whole chunk at once
                        on_run("chunk", rs[0].index if rs else -1, float(sum(r.collided for r in rs)))
                    del rs
        except BaseException:
            for fut in futures:
                fut.cancel()
            if executor is None:  # our own pool: stop the chunks in flight too (Ctrl-C, a failed chunk)
                for proc in list(getattr(ex, "_processes", {}).values()):
                    proc.terminate()
            raise
    finally:
        _RUN_HOOK = None
        if executor is None:
            ex.shutdown(wait=True, cancel_futures=True)
    return name


def _process_pool(workers: int) -> tuple[ProcessPoolExecutor, Any]:
    """Our own pool: fork (workers inherit the imported modules and the progress queue) where possible."""
    import multiprocessing as mp

    if "fork" in mp.get_all_start_methods():
        ctx = mp.get_context("fork")
        return (ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init),
                ctx.SimpleQueue())
    return ProcessPoolExecutor(max_workers=workers, initializer=_worker_init), None  # pragma: no cover


def _worker_init() -> None:
    """Workers ignore Ctrl-C: the parent handles it and stops them (no traceback per worker)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


# --------------------------------------------------------------------------------------------------
# Summary and files
# --------------------------------------------------------------------------------------------------
def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarize(result: CampaignResult, *, wall_s: float, cpu_start_s: float = 0.0) -> dict[str, Any]:
    """The ``summary.json`` content (issue 5's keys, then details). ``cpu_start_s``: this process's
    CPU time (``time.process_time()``) when the campaign's command started (0: the process start)."""
    runs = result.runs
    times = [r.mission_time_s for r in runs if r.mission_time_s is not None]
    solve = np.concatenate([r.solve_time_s for r in runs]) if runs else np.zeros(0)
    status: dict[str, int] = {}
    for r in runs:
        for k, v in r.status_counts.items():
            status[k] = status.get(k, 0) + v
    sc = result.scenario
    return {
        "runs": len(runs),
        "completed": sum(r.completed for r in runs),
        "collided_runs": sum(r.collided for r in runs),
        "max_penetration_m": max((r.max_penetration_m for r in runs), default=0.0),
        "min_clearance_m": _finite_or_none(min((r.min_clearance_m for r in runs), default=math.inf)),
        "input_limit_violations": sum(r.input_limit_violations for r in runs),
        "position_box_violations": sum(r.box_violation for r in runs),
        "max_final_overshoot_m": max((r.final_overshoot_m for r in runs if r.final_overshoot_m is not None),
                                     default=None),
        "mission_time_s": {
            "median": float(np.median(times)) if times else None,
            "max": float(np.max(times)) if times else None,
        },
        "solve_us": {
            "median": float(np.median(solve) * 1e6) if solve.size else None,
            "p99": float(np.percentile(solve, 99) * 1e6) if solve.size else None,
        },
        "wall_s": float(wall_s),
        "simulate_s": float(result.wall_s),
        **cpu_figures(runs, cpu_start_s),
        "beta_m": result.settings.guidance.perception_m,
        "collided_run_indices": [r.index for r in runs if r.collided],
        "incomplete_run_indices": [r.index for r in runs if not r.completed],
        "guidance_steps": int(solve.size),
        "solver_status": status,
        "definitions": {
            "collided_runs": "runs with a stored sample strictly inside an obstacle (A p < b)",
            "input_limit_violations":
                "guidance steps whose force_ned leaves [f_min_ned, f_max_ned] by > 1e-6 N",
            "position_box_violations": "runs with a stored sample outside [r_min_ned, r_max_ned] by > 1e-6 m",
            "min_clearance_m":
                "smallest Euclidean distance of a stored sample to an obstacle (negative: inside)",
            "mission_time_s": "time from the start to reaching the last waypoint's ball, completed runs",
            "cpu_s": "CPU seconds of the command's process (since its start for montecarlo, since the "
                     "campaign's start in a sweep, paper or layouts command) plus the chunks' CPU time in "
                     "the worker processes (the workers' start-up not included)",
            "chunk_cpu_s_per_run": "CPU seconds per run inside the chunks (guidance, physics, accounting)",
            "max_final_overshoot_m": "largest distance from the last waypoint of a stored sample after "
                                     "its ball (24) was reached, over the completed runs",
        },
        "config": {
            **result.settings.as_json(),
            "mission": sc.mission_path,
            "obstacles_file": sc.obstacles_path,
            "waypoints_ned": np.asarray(sc.waypoints_ned).tolist(),
            "start_ned": sc.start().tolist(),
            "obstacles": [
                {"name": name, "A": np.asarray(o.A).tolist(), "b": np.asarray(o.b).tolist()}
                for o, name in zip(sc.obstacles, _names(sc), strict=True)
            ],
            "workers": result.workers,
            "chunks": result.chunks,
            "executor": result.executor,
        },
        "per_run": [r.brief() for r in runs],
    }


def cpu_figures(runs: Sequence[RunResult], cpu_start_s: float = 0.0) -> dict[str, Any]:
    """CPU seconds: those of this process since ``cpu_start_s`` (its ``process_time``; 0: since the
    process started, imports included), set-up, writing and the chunks flown in it, plus the chunks'
    thread time in every other process (pool or Dask workers). Comparable on a loaded machine where
    the wall time is not."""
    here = os.getpid()
    chunks = float(sum(r.cpu_s for r in runs))
    elsewhere = float(sum(r.cpu_s for r in runs if r.worker_pid != here))
    total = time.process_time() - cpu_start_s + elsewhere
    return {
        "cpu_s": total,
        "cpu_s_per_run": total / len(runs) if runs else None,
        "chunk_cpu_s_per_run": chunks / len(runs) if runs else None,
    }


def _names(sc: Scenario) -> list[str]:
    names = list(sc.obstacle_names)
    return [names[i] if i < len(names) and names[i] else (o.name or f"obstacle{i}")
            for i, o in enumerate(sc.obstacles)]


def _atomic_write(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    """Write via a temporary file in the same directory, then rename: never a half-written ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def prepare_out_dir(out: str | Path) -> Path:
    """Create the output directory (parents too); a clear MonteCarloError if that is impossible."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise MonteCarloError(f"{p}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise MonteCarloError(f"{p}: cannot create the output directory: {e.strerror}") from None
    if not os.access(p, os.W_OK):
        raise MonteCarloError(f"{p}: the output directory is not writable")
    return p


def write_runs_npz(result: CampaignResult, out_dir: Path) -> Path:
    arrays: dict[str, Any] = {}
    for r in result.runs:
        arrays[f"run{r.index}_t"] = r.t_s
        arrays[f"run{r.index}_p_ned"] = r.p_ned
        arrays[f"run{r.index}_v_ned"] = r.v_ned
        arrays[f"run{r.index}_u_ned"] = r.u_ned
    path = out_dir / "runs.npz"
    _atomic_write(path, lambda f: np.savez(f, **arrays))
    return path


class RunsWriter:
    """``runs.npz`` written run by run as the chunks come back (the same file ``write_runs_npz`` writes,
    ``numpy.load`` reads it): a temporary file in ``out_dir``, renamed into place by :meth:`close`,
    removed by :meth:`abort` (a failure never leaves a half-written runs.npz). Use as a context
    manager: an exception aborts."""

    def __init__(self, out_dir: Path, name: str = "runs.npz") -> None:
        import zipfile

        self.path = Path(out_dir) / name
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self._zip: Any = zipfile.ZipFile(self._tmp, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True)
        self.count = 0

    def add(self, run: RunResult) -> None:
        for key, arr in (("t", run.t_s), ("p_ned", run.p_ned), ("v_ned", run.v_ned), ("u_ned", run.u_ned)):
            with self._zip.open(f"run{run.index}_{key}.npy", mode="w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
        self.count += 1

    def close(self) -> Path:
        self._zip.close()
        os.chmod(self._tmp, 0o666 & ~_umask())
        with open(self._tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self._zip.close()
        except Exception:  # removing the file is what matters
            pass
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> RunsWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_summary(summary: dict[str, Any], out_dir: Path) -> Path:
    path = out_dir / "summary.json"
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text), mode="w")
    return path


# --------------------------------------------------------------------------------------------------
# Reading a campaign back (for the report)
# --------------------------------------------------------------------------------------------------
@dataclass
class Campaign:
    """A campaign read from its directory: summary and the per-run arrays (sorted by run index)."""

    path: Path
    summary: dict[str, Any]
    t_s: list[FloatArray]
    p_ned: list[FloatArray]
    v_ned: list[FloatArray]
    u_ned: list[FloatArray]

    @property
    def beta_m(self) -> float:
        return float(self.summary["config"]["guidance"]["perception_m"])

    @property
    def config(self) -> GuidanceConfig:
        return GuidanceConfig.model_validate(self.summary["config"]["guidance"])

    def obstacles(self) -> list[Polytope]:
        return [Polytope(o["A"], o["b"], name=o["name"]) for o in self.summary["config"]["obstacles"]]

    @property
    def waypoints_ned(self) -> FloatArray:
        return np.asarray(self.summary["config"]["waypoints_ned"], dtype=float)


def load_campaign(path: str | Path) -> Campaign:
    """Read ``DIR/summary.json`` and ``DIR/runs.npz``; MonteCarloError naming the file if unusable."""
    d = Path(path)
    sp, rp = d / "summary.json", d / "runs.npz"
    for f in (sp, rp):
        if not f.is_file():
            raise MonteCarloError(f"{f}: not found (is {d} the output directory of a montecarlo campaign?)")
    try:
        summary = json.loads(sp.read_text(encoding="utf-8"))
        _ = summary["config"]["guidance"], summary["config"]["obstacles"], summary["runs"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise MonteCarloError(f"{sp}: not a montecarlo summary ({type(e).__name__}: {e})") from None
    t, p, v, u = read_runs_npz(rp)
    return Campaign(path=d, summary=summary, t_s=t, p_ned=p, v_ned=v, u_ned=u)


def read_runs_npz(rp: Path) -> tuple[list[FloatArray], list[FloatArray], list[FloatArray], list[FloatArray]]:
    """(t, p, v, u) of every run of a runs.npz, sorted by run index; MonteCarloError if unusable."""
    try:
        with np.load(rp) as z:
            idx = sorted(int(k[3:-2]) for k in z.files if k.endswith("_t") and k.startswith("run"))
            t = [z[f"run{i}_t"] for i in idx]
            p = [z[f"run{i}_p_ned"] for i in idx]
            v = [z[f"run{i}_v_ned"] for i in idx]
            u = [z[f"run{i}_u_ned"] for i in idx]
    except (OSError, ValueError, KeyError) as e:
        raise MonteCarloError(f"{rp}: not a montecarlo runs file ({type(e).__name__}: {e})") from None
    return t, p, v, u


# --------------------------------------------------------------------------------------------------
# Progress line
# --------------------------------------------------------------------------------------------------
class ProgressLine:
    """``runs done, collisions so far, time left`` on stderr.

    On a terminal the line is rewritten in place (at most 5 times a second); otherwise one line is
    printed at most every ``every_s`` seconds, and always the last one.
    """

    def __init__(self, label: str, stream: Any = None, every_s: float = 5.0) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = 0.2 if self.tty else every_s
        self._last = -math.inf

    def __call__(self, done: int, total: int, collided: int, elapsed_s: float,
                 left_s: float | None = None) -> None:
        final = done >= total
        if not final and elapsed_s - self._last < self.every_s:
            return
        self._last = elapsed_s
        if final:
            left_txt = f"done in {elapsed_s:.1f} s"
        elif left_s is None:
            left_txt = "time left unknown"
        else:
            left_txt = f"~{left_s:.0f} s left"
        line = f"{self.label}: {done}/{total} runs, {collided} collided, {left_txt}"
        if self.tty:
            self.stream.write("\r\033[K" + line + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def process_start_monotonic() -> float:
    """``time.monotonic()`` of this process's start (Linux /proc), else of this call.

    The speed target of issue 5 is counted from the command's start, imports included.
    """
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        start_ticks = int(fields[19])  # field 22 (starttime), counted after the ")"
        hz = os.sysconf("SC_CLK_TCK")
        with open("/proc/uptime", encoding="ascii") as f:
            uptime = float(f.read().split()[0])
        age = max(0.0, uptime - start_ticks / hz)
        return time.monotonic() - age
    except (OSError, ValueError, IndexError):
        return time.monotonic()
