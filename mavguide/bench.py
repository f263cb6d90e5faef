"""``mavguide bench``: time Guidance.step on the paper's mission, against the naive way, and print JSON.

The vehicle is the design model itself (x_{k+1} = A x_k + B u_k, (8)) flying the paper's four
waypoints (NED (1,1,-1), (12.5,1,-1), (12.5,13,-1), (1,13,-1)) with four obstacles near the corners,
clear of the straight legs. Whenever a lap finishes (the last waypoint's ball is reached) a new lap
starts from w1 at rest with a fresh Guidance, so every timed step is a flying step.

The QP of every step is recorded and, after the flight, solved again the naive way (the condensed
QP (34)-(35) in dU with every row, handed to a fresh dense PIQP solver): its time, the step time with
it in place of the fast solve, and the largest difference between the two answers are reported.
Wall-clock figures (``*_us``) depend on what else runs on the machine: the thread CPU time of the
step (``step_cpu_us``) and the 1-minute load average are reported next to them.

``--peer daqp``: every step's QP is also solved by DAQP (:func:`condensed_qp`, :func:`daqp_solve`)
right after the step, and the ratios step / DAQP solve of the median and the p99 are printed
(issue 12's targets: within 1.5x and 2x; docs/benchmarks.md).

The guidance itself solves the coupled N-E QP with DAQP when it is installed (``qp_solver`` "auto",
the 'fast' extra) and PIQP otherwise; ``--qp-solver piqp`` pins PIQP. The JSON's ``coupled_solver``
says which, ``paths`` / ``step_us_by_path`` count and time ``coupled_daqp`` (DAQP answered) apart
from ``coupled`` (PIQP answered), and ``daqp_fallbacks`` counts the coupled QPs DAQP left to PIQP.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import piqp

from mavguide.config import GuidanceConfig
from mavguide.guidance.guidance import Guidance, QpProblem
from mavguide.guidance.model import design_model
from mavguide.guidance.obstacles import distance
from mavguide.guidance.polytope import Polytope
from mavguide.guidance.qp import MpcQp, solve_naive
from mavguide.guidance.types import SolverStatus
from mavguide.planning.detour import plan_detours

FloatArray = npt.NDArray[np.float64]

PAPER_WAYPOINTS_NED = np.array([(1.0, 1.0, -1.0), (12.5, 1.0, -1.0), (12.5, 13.0, -1.0), (1.0, 13.0, -1.0)])


def bench_obstacles() -> list[Polytope]:
    """Four obstacles near the corners, at least 1 m from the straight legs (one slanted prism)."""
    return [
        Polytope.box((10.0, 2.5, -3.0), (11.5, 4.0, 0.0), name="inside-w2"),
        Polytope.prism([(11.5, 10.0), (11.5, 11.5), (10.0, 11.5)], -3.0, 0.0, name="inside-w3"),
        Polytope.box((15.5, -1.5, -3.0), (17.0, 0.5, 0.0), name="beyond-w2"),
        Polytope.box((11.0, 15.5, -3.0), (13.0, 17.0, 0.0), name="beyond-w3"),
    ]


def slanted_obstacles() -> list[Polytope]:
    """Three vertical prisms with slanted sides beside the legs and beyond w3, clear of the legs and
    waypoints (the coupled N-E QP case)."""
    return [
        Polytope.prism([(6.0, 1.9), (7.0, 2.9), (6.0, 3.9), (5.0, 2.9)], -3.0, 0.0, name="diamond-leg1"),
        Polytope.prism([(11.2, 6.0), (11.6, 7.0), (11.2, 8.0), (10.4, 7.0)], -3.0, 0.0, name="diamond-leg2"),
        Polytope.prism([(13.5, 13.5), (14.2, 15.5), (15.5, 15.0), (15.0, 13.3)], -3.0, 0.0, name="quad-w3"),
    ]


OBSTACLE_SETS = {"corners": bench_obstacles, "slanted": slanted_obstacles}
PEERS = ("daqp",)


class CondensedQp(NamedTuple):
    """One step's QP (28)-(35) condensed in the planned inputs U (3N, time-major as (32)), for a peer
    solver: minimize 1/2 U'H U + f'U subject to u_min <= U <= u_max (13)/(33) as simple bounds and
    lower <= A U <= upper, the rows (30) and (31) of every step and perceived face (all rows).

    ``H``, ``f``, ``A``, ``upper``, ``lower``: the hard QP, simple bounds first (DAQP's convention).
    ``soft_*``: the same QP with the slacks of :mod:`mavguide.guidance.qp` (per axis and side for the
    position box and axis-aligned faces, one for the other faces, each costing ``slack_penalty``),
    the extra variables at the end with 0 <= s; the form flown whenever the hard QP is infeasible.
    """

    H: FloatArray
    f: FloatArray
    A: FloatArray
    upper: FloatArray
    lower: FloatArray
    soft_H: FloatArray
    soft_f: FloatArray
    soft_A: FloatArray
    soft_upper: FloatArray
    soft_lower: FloatArray


_INF = 1e30        # DAQP's infinity


def condensed_qp(qp: MpcQp, problem: QpProblem) -> CondensedQp:
    """The step's QP as :class:`CondensedQp`, built from the full matrices F, G, T_N of (27), (32)
    (not from the per-axis split of :mod:`mavguide.guidance.qp`: an independent formulation).

    With dU = T_N^-1 (U - [u_{k-1}]_N) (32): Y = F z + W (U - [u_{k-1}]_N) with W = G T_N^-1 (27), and
    (35) = |Y - Y_ref|^2 + rho |T_N^-1 (U - [u_{k-1}]_N)|^2.
    """
    cfg = qp.config
    pr = qp.prediction
    n = pr.horizon_n
    nd = 3 * n
    Dn = np.linalg.inv(pr.T_N)
    W = pr.G @ Dn
    up = np.tile(problem.u_prev, n)
    y0 = pr.F @ problem.z - W @ up                       # Y for U = 0
    H = 2.0 * (W.T @ W + cfg.rho * Dn.T @ Dn)
    f = 2.0 * W.T @ (y0 - problem.y_ref.reshape(-1)) - 2.0 * cfg.rho * Dn.T @ (Dn @ up)
    r_min = np.tile(np.asarray(cfg.r_min_ned, dtype=float), n) - y0
    r_max = np.tile(np.asarray(cfg.r_max_ned, dtype=float), n) - y0
    face_A = [np.kron(np.eye(n), nf[None, :]) @ W for nf in problem.normals]   # (31): n_f . y_i >= theta_f
    face_lo = [tf - np.kron(np.eye(n), nf[None, :]) @ y0 for nf, tf in zip(problem.normals,
                                                                           problem.offsets, strict=True)]
    A = np.vstack([W, *face_A])
    k = A.shape[0]
    box_hi, box_lo = np.tile(qp.u_max, n), np.tile(qp.u_min, n)
    hard_up = np.concatenate([box_hi, r_max, np.full(k - nd, _INF)])
    hard_lo = np.concatenate([box_lo, r_min, *face_lo])
    # softened: the upper rows of (30) W U - s_{hi,a} <= ..., the lower ones W U + s_{lo,a} >= ..., the
    # faces O W U + s >= ... with s the lower slack of their axis (+e_a), the upper one (-e_a), or s_6
    axis = np.tile(np.arange(3), n)
    slack = [3 + axis, axis]
    for nf in problem.normals:
        ax = np.flatnonzero(np.abs(nf) > 1e-9)
        slack.append(np.full(n, (ax[0] if nf[ax[0]] > 0 else 3 + ax[0]) if ax.size == 1 else 6))
    SA = np.zeros((k + nd, nd + 7))
    SA[:nd, :nd] = W
    SA[nd:, :nd] = A
    sid = np.concatenate(slack)
    SA[np.arange(k + nd), nd + sid] = np.where(np.arange(k + nd) < nd, -1.0, 1.0)
    sH = np.zeros((nd + 7, nd + 7))
    sH[:nd, :nd] = H
    return CondensedQp(
        H, f, np.ascontiguousarray(A), hard_up, hard_lo,
        sH, np.concatenate([f, np.full(7, qp.penalty)]), SA,
        np.concatenate([box_hi, np.full(7, _INF), r_max, np.full(k, _INF)]),
        np.concatenate([box_lo, np.zeros(7), np.full(nd, -_INF), r_min, *face_lo]),
    )


def daqp_solve(cq: CondensedQp) -> tuple[FloatArray | None, float, float, bool]:
    """Solve with DAQP, cold (a fresh solve from the problem data): the hard QP, and when DAQP finds it
    infeasible the softened one. Returns (u*_k or None, wall and thread CPU seconds of the solve that
    answered, softened).
    The matrices are built beforehand: only DAQP's own work is timed."""
    import daqp

    c0 = time.thread_time()
    t0 = time.perf_counter()
    x, _, flag, _ = daqp.solve(cq.H, cq.f, cq.A, cq.upper, cq.lower)
    dt = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    if flag == 1:
        return np.asarray(x[:3]), dt, cpu, False
    c0 = time.thread_time()
    t0 = time.perf_counter()
    x, _, flag, _ = daqp.solve(cq.soft_H, cq.soft_f, cq.soft_A, cq.soft_upper, cq.soft_lower)
    dt = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    return (np.asarray(x[:3]) if flag == 1 else None), dt, cpu, True


def _coupled_solver(qp: MpcQp) -> str:
    """What solves the coupled N-E QP: DAQP (with its version; PIQP on its failures) or PIQP."""
    if not qp.uses_daqp:
        return f"piqp {piqp.__version__}"
    from importlib.metadata import version

    return f"daqp {version('daqp')} (piqp {piqp.__version__} where DAQP fails)"


def _stats_us(seconds: list[float]) -> dict[str, float]:
    a = np.asarray(seconds) * 1e6
    return {"median": round(float(np.median(a)), 1), "p99": round(float(np.percentile(a, 99)), 1),
            "max": round(float(np.max(a)), 1)}


def _progress(k: int, total: int) -> None:
    if sys.stderr.isatty() and (k % 50 == 0 or k == total):
        print(f"\rbench: step {k}/{total}", end="" if k < total else "\n", file=sys.stderr, flush=True)


def run(steps: int, config: GuidanceConfig | None = None, naive: bool = True,
        obstacle_set: str = "corners", peer: str | None = None) -> dict[str, Any]:
    """Fly ``steps`` steps (laps of the paper mission) and return the figures as a JSON-able dict.

    ``peer="daqp"``: right after each step (so that both see the same load), DAQP solves that step's
    QP condensed in U (:func:`condensed_qp`, all rows, cold); the JSON's ``peer`` holds its times, the
    ratios step / peer solve (``ratio``: wall clock, ``ratio_cpu``: thread CPU time, which a loaded
    machine disturbs less) and the largest difference between the two answers."""
    cfg = config or GuidanceConfig()
    obstacles = OBSTACLE_SETS[obstacle_set]()
    A, B, _ = design_model(cfg.sample_time_s)
    x0 = np.concatenate([PAPER_WAYPOINTS_NED[0], np.zeros(3)])
    step_s: list[float] = []
    cpu_s: list[float] = []
    problems = []
    solve_s: list[float] = []
    naive_solve_s: list[float] = []
    naive_step_s: list[float] = []
    paths: dict[str, int] = {}
    by_path: dict[str, list[float]] = {}
    status_count: dict[str, int] = {}
    max_diff = 0.0
    max_violation = 0.0
    laps: list[dict[str, float]] = []
    min_dist = math.inf
    peer_s: list[float] = []
    peer_steps: list[float] = []
    peer_cpu_s: list[float] = []
    peer_step_cpu: list[float] = []
    peer_soft = 0
    peer_failed = 0
    peer_diff = 0.0
    fallbacks = 0
    g = Guidance(cfg, PAPER_WAYPOINTS_NED, obstacles)
    x = x0.copy()
    lap_start, lap_max_speed, lap_min_dist = 0, 0.0, math.inf
    for k in range(steps):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        cmd = g.step(x[:3], x[3:])
        dt = time.perf_counter() - t0
        cpu_s.append(time.thread_time() - c0)
        sol = g.last_solution
        step_s.append(dt)
        solve_s.append(cmd.solve_time_s)
        status_count[cmd.solver_status.value] = status_count.get(cmd.solver_status.value, 0) + 1
        if sol is not None:
            paths[sol.formulation] = paths.get(sol.formulation, 0) + 1
            by_path.setdefault(sol.formulation, []).append(dt)
        max_violation = max(max_violation, cmd.constraint_violation)
        if naive and g.last_problem is not None:
            problems.append((g.qp, g.last_problem, cmd, dt))
        if peer is not None and g.last_problem is not None:
            u_p, t_p, c_p, soft = daqp_solve(condensed_qp(g.qp, g.last_problem))
            peer_s.append(t_p)
            peer_cpu_s.append(c_p)
            peer_steps.append(dt)
            peer_step_cpu.append(cpu_s[-1])
            peer_soft += soft
            if u_p is None:
                peer_failed += 1
            elif cmd.solver_status != SolverStatus.BRAKING:
                peer_diff = max(peer_diff, float(np.max(np.abs(u_p - cmd.accel_ned))))
        x = A @ x + B @ cmd.accel_ned
        lap_max_speed = max(lap_max_speed, float(np.linalg.norm(x[3:])))
        d = min(distance(o, x[:3]) for o in obstacles)
        lap_min_dist = min(lap_min_dist, d)
        min_dist = min(min_dist, d)
        if cmd.finished:
            laps.append({"time_s": round((k + 1 - lap_start) * cfg.sample_time_s, 2),
                         "max_speed_mps": round(lap_max_speed, 3),
                         "min_obstacle_distance_m": round(lap_min_dist, 3)})
            fallbacks += g.qp.daqp_fallbacks
            g = Guidance(cfg, PAPER_WAYPOINTS_NED, obstacles)
            x = x0.copy()
            lap_start, lap_max_speed, lap_min_dist = k + 1, 0.0, math.inf
        _progress(k + 1, steps)
    fallbacks += g.qp.daqp_fallbacks
    for qp, prob, cmd, dt in problems:          # the naive way, on the very same QPs
        t1 = time.perf_counter()
        ref = solve_naive(qp, prob.z, prob.u_prev, prob.y_ref, prob.normals, prob.offsets, prob.v_ned)
        tn = time.perf_counter() - t1
        naive_solve_s.append(tn)
        naive_step_s.append(dt - cmd.solve_time_s + tn)
        if ref.status != SolverStatus.BRAKING and cmd.solver_status != SolverStatus.BRAKING:
            max_diff = max(max_diff, float(np.max(np.abs(ref.accel_ned - cmd.accel_ned))))
    out: dict[str, Any] = {
        "steps": steps,
        "formulation": "per-axis split QPs in U with exact row pruning, an unconstrained fast path and a "
                       "KKT-certified warm active set; one coupled QP when a slanted face row binds "
                       "(its separable relaxation first; DAQP, certified, when installed, else PIQP); "
                       "PIQP and DAQP set up once per row bucket",
        "solver": f"piqp {piqp.__version__} DenseSolver",
        "coupled_solver": _coupled_solver(g.qp),
        "daqp_fallbacks": fallbacks,
        "step_us": _stats_us(step_s),
        "solve_us": _stats_us(solve_s),
        "step_cpu_us": _stats_us(cpu_s),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "paths": paths,
        "step_us_by_path": {k: _stats_us(v) for k, v in sorted(by_path.items())},
        "status": status_count,
        "laps_finished": len(laps),
        "reached_last_waypoint": len(laps) > 0,
        "laps": laps,
        "reference_mode": cfg.reference_mode,
        "obstacles": obstacle_set,
        "max_constraint_violation_m": round(max_violation, 4),
        "min_obstacle_distance_m": round(min_dist, 3),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    if naive and naive_step_s:
        out["naive"] = {
            "formulation": "condensed QP (34)-(35) in dU, all rows, fresh dense PIQP solver every step",
            "step_us": _stats_us(naive_step_s),
            "solve_us": _stats_us(naive_solve_s),
            "max_abs_accel_difference_mps2": float(f"{max_diff:.3g}"),
        }
        out["speedup"] = {
            "step_median": round(float(np.median(naive_step_s) / np.median(step_s)), 1),
            "solve_median": round(float(np.median(naive_solve_s) / np.median(solve_s)), 1),
        }
    if peer is not None and peer_s:
        from importlib.metadata import version

        def ratios(step: list[float], solve: list[float]) -> dict[str, float]:
            st, ps = np.asarray(step), np.asarray(solve)
            return {"step_median": round(float(np.median(st) / np.median(ps)), 2),
                    "step_p99": round(float(np.percentile(st, 99) / np.percentile(ps, 99)), 2)}

        out["peer"] = {
            "solver": f"daqp {version('daqp')}",
            "formulation": "condensed QP (28)-(35) in U (the box (33) as simple bounds), every row of "
                           "(30)-(31), hard; softened (the same slacks) where DAQP finds it infeasible; "
                           "cold, only the solve timed",
            "solve_us": _stats_us(peer_s),
            "step_us": _stats_us(peer_steps),
            "softened_solves": peer_soft,
            "failed": peer_failed,
            "max_abs_accel_difference_mps2": float(f"{peer_diff:.3g}"),
            "solve_cpu_us": _stats_us(peer_cpu_s),
            "ratio": ratios(peer_steps, peer_s),
            "ratio_cpu": ratios(peer_step_cpu, peer_cpu_s),
        }
    return out


def _mode_scenarios() -> list[tuple[str, npt.NDArray[np.float64], list[Polytope], dict[str, Any]]]:
    leg = np.array([(0.0, 0.0, -1.0), (10.0, 0.0, -1.0)])
    wall = [Polytope.box((6.0, 1.0, -3.0), (11.0, 2.0, 0.0), name="wall")]
    return [
        ("bench mission", PAPER_WAYPOINTS_NED, bench_obstacles(), {}),
        ("wall beside the last 4 m, v=3", leg, wall, {}),
        ("wall beside the last 4 m, v=1", leg, wall, {"speed_mps": 1.0}),
        ("same, 3 m/s^2 lateral, v=3", leg, wall, {"f_min_ned": (-3.0, -3.0, -20.0),
                                                   "f_max_ned": (3.0, 3.0, -2.0)}),
        ("at rest 1.5 m before the waypoint, wall", np.array([(8.5, 0.0, -1.0), (10.0, 0.0, -1.0)]),
         wall, {}),
    ]


def compare_reference_modes() -> list[dict[str, Any]]:
    """Fly each scenario with reference_mode 'paper' and 'hold_at_waypoint' on the design model.

    Per flight: time until the last waypoint's ball is reached (None: not within 60 s), how far the
    vehicle then goes past the last waypoint along the last leg (negative: short of it), the distance
    to it 5 s later (or at the end), the closest approach to an obstacle, the softened steps.
    """
    out: list[dict[str, Any]] = []
    for name, wps, obstacles, overrides in _mode_scenarios():
        for mode in ("paper", "hold_at_waypoint"):
            cfg = GuidanceConfig(reference_mode=mode, **overrides)
            A, B, _ = design_model(cfg.sample_time_s)
            g = Guidance(cfg, wps, obstacles)
            x = np.concatenate([wps[0], np.zeros(3)])
            xs, soft, k_fin = [x], 0, -1
            for k in range(600):
                cmd = g.step(x[:3], x[3:])
                soft += cmd.solver_status == SolverStatus.SOFTENED
                x = A @ x + B @ cmd.accel_ned
                xs.append(x)
                if cmd.finished and k_fin < 0:
                    k_fin = k + 1
                if k_fin >= 0 and k + 1 >= k_fin + round(5.0 / cfg.sample_time_s):
                    break
            traj = np.array(xs)[:, :3]
            last = (wps[-1] - wps[-2]) / np.linalg.norm(wps[-1] - wps[-2])
            out.append({
                "scenario": name, "reference_mode": mode,
                "finish_s": round(k_fin * cfg.sample_time_s, 2) if k_fin >= 0 else None,
                "past_last_waypoint_m": round(float(np.max((traj[k_fin:] - wps[-1]) @ last)), 3),
                "error_5s_after_m": round(float(np.linalg.norm(traj[-1] - wps[-1])), 3),
                "min_obstacle_distance_m": round(min(distance(o, p) for o in obstacles for p in traj), 3),
                "softened_steps": int(soft),
            })
    return out


DETOUR_WAYPOINTS_NED = np.array([(2.0, 2.0, -2.0), (28.0, 2.0, -2.0), (28.0, 28.0, -3.0), (2.0, 28.0, -2.0)])


def detour_layout(seed: int, count: int = 30) -> list[Polytope]:
    """``count`` random obstacles (boxes and convex prisms, half-widths 0.4-1.5 m, D -8..0) over the
    30 m x 30 m square of :data:`DETOUR_WAYPOINTS_NED`, each >= 1.5 m from the start (0, 0, -2) and
    the waypoints."""
    rng = np.random.default_rng(seed)
    ends = np.vstack([[0.0, 0.0, -2.0], DETOUR_WAYPOINTS_NED])
    out: list[Polytope] = []
    while len(out) < count:
        c = rng.uniform(0.0, 30.0, size=2)
        if len(out) % 2 == 0:
            h = rng.uniform(0.4, 1.5, size=2)
            P = Polytope.box((c[0] - h[0], c[1] - h[1], -8.0), (c[0] + h[0], c[1] + h[1], 0.0))
        else:
            ang = np.sort(rng.uniform(0.0, 2 * np.pi, int(rng.integers(3, 7))))
            try:
                P = Polytope.prism(c + rng.uniform(0.5, 1.5) * np.column_stack([np.cos(ang), np.sin(ang)]),
                                   -8.0, 0.0)
            except ValueError:
                continue
        if min(distance(P, p) for p in ends) >= 1.5:
            out.append(Polytope(P.A, P.b, name=f"obstacle {len(out) + 1}"))
    return out


def bench_detour(layouts: int = 5, repeats: int = 5, count: int = 30) -> dict[str, Any]:
    """Time :func:`mavguide.planning.detour.plan_detours` (the whole mission: start + 4 legs, clearance
    0.5 m, perception 1.5 m, box N/E -5..35, D -10..0) on ``layouts`` random layouts of ``count``
    obstacles, ``repeats`` times each: the median per layout (wall clock and thread CPU) and overall."""
    start = np.array([0.0, 0.0, -2.0])
    rows: list[dict[str, Any]] = []
    wall_all: list[float] = []
    cpu_all: list[float] = []
    for seed in range(layouts):
        obstacles = detour_layout(seed, count)
        wall: list[float] = []
        cpu: list[float] = []
        for _ in range(repeats):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            plan = plan_detours(start, DETOUR_WAYPOINTS_NED, obstacles, box_lo_ned=(-5.0, -5.0, -10.0),
                                box_hi_ned=(35.0, 35.0, 0.0), clearance_m=0.5, perception_m=1.5)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        wall_all += wall
        cpu_all += cpu
        rows.append({"seed": seed, "median_ms": round(1e3 * float(np.median(wall)), 2),
                     "cpu_median_ms": round(1e3 * float(np.median(cpu)), 2),
                     "inserted": int(plan.inserted.sum()), "problems": len(plan.problems)})
    return {
        "case": "detour",
        "obstacles": count,
        "legs": len(DETOUR_WAYPOINTS_NED),
        "layouts": rows,
        "median_ms": round(1e3 * float(np.median(wall_all)), 2),
        "max_ms": round(1e3 * float(np.max(wall_all)), 2),
        "cpu_median_ms": round(1e3 * float(np.median(cpu_all)), 2),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--steps", type=int, default=300, help="number of guidance steps to time (>= 1)")
    p.add_argument("--reference-mode", choices=("paper", "hold_at_waypoint"), default="paper",
                   help="reference (20) taken literally or held at the waypoint")
    p.add_argument("--no-naive", action="store_true", help="skip the naive comparison")
    p.add_argument("--obstacles", choices=sorted(OBSTACLE_SETS), default="corners",
                   help="corners: boxes near the corners (default); slanted: prisms with slanted sides")
    p.add_argument("--peer", choices=PEERS, default=None,
                   help="also solve every step's QP with a peer solver (daqp: pip install daqp, or the "
                        "'bench' extra) and print the ratios step / peer solve")
    p.add_argument("--qp-solver", choices=("auto", "piqp"), default="auto",
                   help="the guidance's solver of the coupled N-E QP: auto (DAQP when installed, the "
                        "'fast' extra; PIQP otherwise) or piqp (GuidanceConfig.qp_solver)")
    p.add_argument("--compare-reference-modes", action="store_true",
                   help="instead of timing: fly a few scenarios with both reference modes, print a table")
    p.add_argument("--detour", action="store_true",
                   help="instead of the guidance: time the detour planner on 30 random obstacles around a "
                        "4-leg mission (5 layouts x 5 runs)")


def _table(res: dict[str, Any]) -> str:
    rows = [f"mavguide bench: {res['steps']} steps, {res['laps_finished']} laps of the paper mission, "
            f"{res['solver']}"]
    rows.append(f"{'':22}{'median':>10}{'p99':>10}{'max':>10}  (us)")

    def line(name: str, s: dict[str, float]) -> str:
        return f"{name:22}{s['median']:10.1f}{s['p99']:10.1f}{s['max']:10.1f}"

    rows.append(line("step", res["step_us"]))
    rows.append(line("  solve", res["solve_us"]))
    rows.append(line("step (thread CPU)", res["step_cpu_us"]))
    if "naive" in res:
        rows.append(line("naive step", res["naive"]["step_us"]))
        rows.append(line("  naive solve", res["naive"]["solve_us"]))
        rows.append(f"speed-up (median step): {res['speedup']['step_median']}x; largest |u - u_naive| = "
                    f"{res['naive']['max_abs_accel_difference_mps2']} m/s^2")
    if "peer" in res:
        pr = res["peer"]
        rows.append(line(f"  peer solve ({pr['solver'].split()[0]})", pr["solve_us"]))
        ratio = pr["ratio"]
        rows.append(f"step / peer solve: median {ratio['step_median']}x, p99 {ratio['step_p99']}x; "
                    f"largest |u - u_peer| = {pr['max_abs_accel_difference_mps2']} m/s^2")
    rows.append(f"coupled N-E QP: {res['coupled_solver']}; DAQP fallbacks: {res['daqp_fallbacks']}")
    rows.append(f"paths: {res['paths']}; status: {res['status']}")
    rows.append(f"load average {res['load_average_1min']} on {res['cpus']} CPUs "
                "(wall-clock figures depend on it)")
    return "\n".join(rows)


def main(args: argparse.Namespace) -> int:
    if args.steps < 1:
        print("mavguide bench: --steps must be at least 1", file=sys.stderr)
        return 2
    if args.detour:
        res = bench_detour()
        if args.json:
            return _emit(json.dumps(res, indent=2))
        lines = [f"mavguide bench --detour: plan_detours, {res['obstacles']} obstacles, {res['legs']} legs"]
        lines += [f"  layout {r['seed']}: {r['median_ms']:8.2f} ms (CPU {r['cpu_median_ms']:.2f} ms), "
                  f"{r['inserted']} detour waypoints, {r['problems']} problems" for r in res["layouts"]]
        lines.append(f"median {res['median_ms']} ms, max {res['max_ms']} ms (CPU median "
                     f"{res['cpu_median_ms']} ms); load average {res['load_average_1min']} "
                     f"on {res['cpus']} CPUs")
        return _emit("\n".join(lines))
    if args.compare_reference_modes:
        table = compare_reference_modes()
        if args.json:
            return _emit(json.dumps(table, indent=2))
        keys = list(table[0])
        return _emit("\n".join([" | ".join(keys)] + [" | ".join(str(r[k]) for k in keys) for r in table]))
    if args.peer == "daqp":
        try:
            import daqp  # noqa: F401
        except ImportError:
            print("mavguide bench: --peer daqp needs DAQP: pip install daqp (or the 'bench' extra)",
                  file=sys.stderr)
            return 2
    cfg = GuidanceConfig(reference_mode=args.reference_mode, qp_solver=getattr(args, "qp_solver", "auto"))
    res = run(args.steps, cfg, naive=not args.no_naive,
              obstacle_set=args.obstacles, peer=args.peer)
    return _emit(json.dumps(res, indent=2) if args.json else _table(res))


def _emit(text: str) -> int:
    """Print, tolerating a reader that closed the pipe (``mavguide bench | head``)."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
    return 0
