"""The QP (28)-(35): cross-checked against an independent solve, softened and failure cases forced."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import nnls

from mavguide.config import GuidanceConfig
from mavguide.guidance import qp as qp_module
from mavguide.guidance.model import design_model, prediction_matrices
from mavguide.guidance.qp import MpcQp, daqp_available, input_bounds, solve_naive
from mavguide.guidance.types import SolverStatus

CFG = GuidanceConfig()
PIQP_CFG = CFG.model_copy(update={"qp_solver": "piqp"})
needs_daqp = pytest.mark.skipif(not daqp_available(),
                                reason="DAQP is not installed (pip install 'mavguide[fast]')")
N, T = CFG.horizon_n, CFG.sample_time_s
# (7) by hand for the paper's box: F_min = (-1, -1, -20) N, F_max = (1, 1, -2) N, m = 1 kg, g = 9.81
U_MIN = np.array([-1.0, -1.0, -20.0 + 9.81])
U_MAX = np.array([1.0, 1.0, -2.0 + 9.81])


def consistent_z(p: np.ndarray, v: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """z_k for a vehicle that reached (p, v) under u_prev on the design model (8)."""
    A, B, _ = design_model(T)
    x = np.concatenate([p, v])
    x_prev = np.linalg.solve(A, x - B @ u_prev)
    return np.concatenate([x - x_prev, p])


def straight_reference(p: np.ndarray, w: np.ndarray, speed: float = 3.0) -> np.ndarray:
    d = (w - p) / np.linalg.norm(w - p)
    return p + np.outer(np.arange(1, N + 1) * T * speed, d)


def literal_qp(z, u_prev, y_ref, normals, offsets):
    """The literal hard QP (34)-(35) in dU from the paper's matrices: (H, c, Xi, xi), no slacks."""
    F, G = prediction_matrices(T, N)
    T_N = np.kron(np.tril(np.ones((N, N))), np.eye(3))
    Fz = F @ z
    r_min, r_max = np.tile(CFG.r_min_ned, N), np.tile(CFG.r_max_ned, N)
    O = (np.vstack([np.kron(np.eye(N), n[None, :]) for n in normals]) if len(normals)
         else np.zeros((0, 3 * N)))
    theta = np.concatenate([np.full(N, o) for o in offsets]) if len(offsets) else np.zeros(0)
    Xi = np.vstack([G, -G, -O @ G, T_N, -T_N])
    xi = np.concatenate([r_max - Fz, -r_min + Fz, -theta + O @ Fz,
                         np.tile(U_MAX - u_prev, N), -np.tile(U_MIN - u_prev, N)])
    H = 2 * (G.T @ G + CFG.rho * np.eye(3 * N))
    c = 2 * G.T @ (Fz - y_ref.reshape(-1))
    return H, c, Xi, xi


def check_kkt(H, c, Xi, xi, dU, tol=1e-4) -> None:
    """KKT conditions of the convex QP (sufficient for optimality), checked independently of the code:
    primal feasibility, and stationarity with non-negative multipliers on the active rows (scipy NNLS)."""
    slack = xi - Xi @ dU
    assert np.all(slack >= -1e-6), f"infeasible by {-slack.min()}"
    active = slack <= 1e-6
    grad = H @ dU + c                          # stationarity: grad + Xi_A' lam = 0, lam >= 0
    if active.any():
        lam, res = nnls(Xi[active].T, -grad, maxiter=2000)
    else:
        res = float(np.linalg.norm(grad))
    assert res <= tol * (1.0 + np.linalg.norm(grad)), f"KKT residual {res}"


def test_input_bounds_follow_equation_7() -> None:
    lo, hi = input_bounds(CFG)
    np.testing.assert_allclose(lo, U_MIN)
    np.testing.assert_allclose(hi, U_MAX)


CASES = [
    # (p, v, u_prev, waypoint, normals, offsets): free flight, u box active, aligned face, slanted face
    ((1.0, 1.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (12.5, 1.0, -1.0), [], []),
    ((5.0, 1.0, -1.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), (5.0, 13.0, -1.0), [], []),
    ((11.0, 1.2, -1.0), (2.0, 0.3, 0.0), (0.2, 0.1, 0.0), (12.5, 6.0, -1.0), [(0.0, -1.0, 0.0)], [-2.0]),
    ((11.0, 1.2, -1.0), (1.0, 0.3, 0.0), (-0.2, 0.1, 0.0), (11.5, 8.0, -1.0),
     [(-np.sqrt(0.5), -np.sqrt(0.5), 0.0)], [-10.5]),
    ((11.0, 1.2, -1.0), (1.0, 0.3, -0.5), (-0.2, 0.1, 0.0), (11.5, 8.0, -3.0),    # 3-axis slanted face
     [(-0.5, -0.5, np.sqrt(0.5))], [-9.3]),
    ((2.0, 2.0, -0.5), (-0.8, 0.5, 1.0), (0.0, 0.0, 0.5), (2.0, 6.0, -3.0),
     [(0.0, 0.0, -1.0), (1.0, 0.0, 0.0)], [0.2, 1.5]),
]


@pytest.mark.parametrize("case", CASES)
def test_satisfies_the_kkt_conditions_of_the_hard_qp(case) -> None:
    p, v, up, w, nn, oo = (np.asarray(c, dtype=float) for c in case)
    nn = nn.reshape(-1, 3)
    z = consistent_z(p, v, up)
    y_ref = straight_reference(p, w)
    qp = MpcQp(CFG)
    sol = qp.solve(z, up, y_ref, nn, oo, v)
    assert sol.status in (SolverStatus.SOLVED, SolverStatus.UNCONSTRAINED)
    assert sol.violation_m <= 1e-6
    assert np.all(sol.U_ned >= U_MIN - 1e-9) and np.all(sol.U_ned <= U_MAX + 1e-9)
    H, c, Xi, xi = literal_qp(z, up, y_ref, nn, oo)
    U = sol.U_ned.reshape(-1)
    dU = U - np.concatenate([up, U[:-3]])      # first differences (32)
    check_kkt(H, c, Xi, xi, dU)
    naive = solve_naive(qp, z, up, y_ref, nn, oo, v)
    np.testing.assert_allclose(naive.accel_ned, sol.accel_ned, atol=1e-5)


def test_kkt_check_rejects_a_wrong_answer() -> None:
    p, v, up = np.array([5.0, 1.0, -1.0]), np.array([3.0, 0.0, 0.0]), np.zeros(3)
    z, y_ref = consistent_z(p, v, up), straight_reference(p, np.array([5.0, 13.0, -1.0]))
    sol = MpcQp(CFG).solve(z, up, y_ref, np.zeros((0, 3)), np.zeros(0), v)
    H, c, Xi, xi = literal_qp(z, up, y_ref, [], [])
    U = sol.U_ned.reshape(-1).copy()
    U[0] *= 0.9
    with pytest.raises(AssertionError):
        check_kkt(H, c, Xi, xi, U - np.concatenate([up, U[:-3]]))


def test_slanted_face_is_respected_by_the_plan() -> None:
    p, v, up = np.array([10.0, 9.0, -1.0]), np.array([1.5, 1.5, 0.0]), np.zeros(3)
    nf = np.array([-1.0, -1.0, 0.0]) / np.sqrt(2.0)
    theta = float(nf @ np.array([10.9, 10.9, 0.0]))          # stay on the side x + y <= 21.8
    qp = MpcQp(CFG)
    sol = qp.solve(consistent_z(p, v, up), up, straight_reference(p, np.array([14.0, 13.0, -1.0])),
                   nf[None, :], np.array([theta]), v)
    assert sol.formulation == ("coupled_daqp" if daqp_available() else "coupled")
    assert sol.status == SolverStatus.SOLVED
    assert np.min(sol.Y_ned @ nf) >= theta - 1e-6
    assert np.max(sol.Y_ned[:, 0] + sol.Y_ned[:, 1]) == pytest.approx(21.8, abs=1e-4)  # it binds


def test_infeasible_face_is_softened_by_the_least_possible_violation() -> None:
    # 3 m/s towards a face 0.5 m ahead with 1 m/s^2 of braking: the hard QP is infeasible
    p, v, up = np.array([13.0, 1.0, -1.0]), np.array([3.0, 0.0, 0.0]), np.zeros(3)
    face_n, face_t = np.array([[-1.0, 0.0, 0.0]]), np.array([-13.5])    # N <= 13.5
    qp = MpcQp(CFG)
    z = consistent_z(p, v, up)
    sol = qp.solve(z, up, straight_reference(p, np.array([20.0, 1.0, -1.0])), face_n, face_t, v)
    assert sol.status == SolverStatus.SOFTENED
    # by hand: full braking (u_N = -1 from now on) minimizes every predicted N at once (W >= 0)
    A, B, _ = design_model(T)
    x, best = np.concatenate([p, v]), -np.inf
    for _ in range(N):
        x = A @ x + B @ np.array([-1.0, 0.0, 0.0])
        best = max(best, x[0])
    assert sol.violation_m == pytest.approx(best - 13.5, abs=1e-4)
    assert sol.accel_ned[0] == pytest.approx(-1.0, abs=1e-6)
    assert np.all(sol.U_ned >= U_MIN - 1e-6) and np.all(sol.U_ned <= U_MAX + 1e-6)
    naive = solve_naive(qp, z, up, straight_reference(p, np.array([20.0, 1.0, -1.0])), face_n, face_t, v)
    assert naive.violation_m == pytest.approx(sol.violation_m, abs=1e-4)


def test_softened_position_box_when_already_outside() -> None:
    # pushed 0.3 m below r_max (D = 5.3 > 5) and still sinking: soft rows, no failure
    p, v, up = np.array([5.0, 5.0, 5.3]), np.array([0.0, 0.0, 0.5]), np.zeros(3)
    qp = MpcQp(CFG)
    sol = qp.solve(consistent_z(p, v, up), up, np.tile([5.0, 5.0, 5.3], (N, 1)), np.zeros((0, 3)),
                   np.zeros(0), v)
    assert sol.status == SolverStatus.SOFTENED
    assert sol.violation_m >= 0.3
    assert sol.accel_ned[2] < 0.0                # pushes up (negative D)
    assert np.all(np.isfinite(sol.accel_ned))


def test_solver_failure_gives_braking_inside_the_input_box() -> None:
    qp = MpcQp(CFG.model_copy(update={"qp_max_iter": 1}))
    p, v, up = np.array([13.0, 1.0, -1.0]), np.array([3.0, -2.0, 20.0]), np.zeros(3)
    sol = qp.solve(consistent_z(p, v, up), up, straight_reference(p, np.array([20.0, 1.0, -1.0])),
                   np.array([[-1.0, 0.0, 0.0]]), np.array([-13.5]), v)
    assert sol.status == SolverStatus.BRAKING
    # u = clip(-v / 1 s) by hand: (-3, 2, -20) -> (-1, 1, -10.19)
    np.testing.assert_allclose(sol.accel_ned, [-1.0, 1.0, -10.19], atol=1e-9)
    assert np.all(sol.accel_ned >= U_MIN - 1e-6) and np.all(sol.accel_ned <= U_MAX + 1e-6)


def test_non_finite_inputs_never_raise() -> None:
    qp = MpcQp(CFG)
    z = np.zeros(9)
    z[6] = np.nan
    sol = qp.solve(z, np.zeros(3), np.zeros((N, 3)), np.zeros((0, 3)), np.zeros(0), [np.nan, 0.0, 0.0])
    assert sol.status == SolverStatus.BRAKING
    np.testing.assert_allclose(sol.accel_ned, 0.0)   # no usable velocity: hover
    assert np.all(np.isfinite(sol.U_ned)) and np.all(np.isfinite(sol.Y_ned))


def test_a_padded_row_re_enabled_really_constrains() -> None:
    """PIQP 0.7.0 zeroes rows with two infinite bounds; padded rows here must come back to life."""
    qp = MpcQp(CFG)
    # from rest at N = 10 the reachable N at step m is 10 + a (mT)^2 / 2 with a <= 1 (by hand):
    # 11.445 (m = 17), 11.62, 11.805, 12.0 (m = 20). A face N <= 11.5 needs rows m = 18..20 (3 rows,
    # a bucket of 4 with one padding row); N <= 11.4 needs m = 17..20: the padding row becomes a
    # constraint in the same solver.
    p, v, up = np.array([10.0, 1.0, -1.0]), np.zeros(3), np.zeros(3)
    z = consistent_z(p, v, up)
    yref = straight_reference(p, np.array([20.0, 1.0, -1.0]))
    face_n = np.array([[-1.0, 0.0, 0.0]])
    for bound in (11.5, 11.4, 11.5, 11.4):
        sol = qp.solve(z, up, yref, face_n, np.array([-bound]), v)
        assert sol.status == SolverStatus.SOLVED and sol.formulation == "per-axis"
        assert np.max(sol.Y_ned[:, 0]) == pytest.approx(bound, abs=1e-6)   # binds, not violated
        fresh = solve_naive(qp, z, up, yref, face_n, np.array([-bound]), v)
        np.testing.assert_allclose(sol.accel_ned, fresh.accel_ned, atol=1e-6)
    assert len([k for k in qp._solvers if k[1] == 4]) == 1    # one solver served both


def test_random_problems_agree_with_the_naive_formulation() -> None:
    rng = np.random.default_rng(5)
    qp = MpcQp(CFG)
    for k in range(60):
        p = rng.uniform([0, 0, -2], [13, 13, 0])
        v = rng.uniform(-3, 3, 3) * np.array([1, 1, 0.3])
        up = rng.uniform(U_MIN, U_MAX) * 0.5
        w = rng.uniform([0, 0, -2], [13, 13, 0])
        if k % 3 == 0:
            nn, oo = np.zeros((0, 3)), np.zeros(0)
        elif k % 3 == 1:
            nn = np.zeros((1, 3))
            a, sgn = int(rng.integers(3)), float(rng.choice([-1.0, 1.0]))
            nn[0, a] = sgn
            oo = np.array([sgn * p[a] - rng.uniform(0, 1.5)])
        else:
            nf = rng.normal(size=3)
            nf[2] = 0.0
            nn = (nf / np.linalg.norm(nf))[None, :]
            oo = np.array([nn[0] @ p - rng.uniform(-0.5, 1.5)])
        z = consistent_z(p, v, up)
        y_ref = straight_reference(p, w)
        a_ = qp.solve(z, up, y_ref, nn, oo, v)
        b_ = solve_naive(qp, z, up, y_ref, nn, oo, v)
        assert a_.status == b_.status
        np.testing.assert_allclose(a_.accel_ned, b_.accel_ned, atol=1e-4)
        assert a_.violation_m == pytest.approx(b_.violation_m, abs=1e-4)


def test_warm_active_set_answers_equal_piqp_along_a_flight() -> None:
    """A receding-horizon flight (design model): the certified warm guesses are used and are exact."""
    qp = MpcQp(CFG)
    A, B, _ = design_model(T)
    x, x_prev, up = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), None, np.zeros(3)
    w = np.array([12.0, 4.0, -2.0])
    face_n, face_t = np.array([[0.0, -1.0, 0.0]]), np.array([-3.0])   # E <= 3 (binds near the end)
    kinds = set()
    for _ in range(80):
        z = np.concatenate([np.zeros(6) if x_prev is None else x - x_prev, x[:3]])
        y_ref = straight_reference(x[:3], w) if np.linalg.norm(w - x[:3]) > 1e-6 else np.tile(w, (N, 1))
        sol = qp.solve(z, up, y_ref, face_n, face_t, x[3:])
        ref = solve_naive(qp, z, up, y_ref, face_n, face_t, x[3:])
        np.testing.assert_allclose(sol.accel_ned, ref.accel_ned, atol=1e-6)
        kinds.add(sol.formulation)
        x_prev, up = x, sol.accel_ned
        x = A @ x + B @ up
    assert qp.warm_hits > 10 and "active-set" in kinds


def test_a_wrong_warm_guess_is_rejected() -> None:
    qp = MpcQp(CFG)
    p, v, up = np.array([5.0, 1.0, -1.0]), np.array([0.5, 0.0, 0.0]), np.zeros(3)
    z, y_ref = consistent_z(p, v, up), straight_reference(p, np.array([12.0, 1.0, -1.0]))
    wrong = np.zeros(4 * N, dtype=bool)
    wrong[N : 2 * N] = True                     # "every input at its lower bound": not optimal
    qp._active = [wrong.copy(), None, None]
    sol = qp.solve(z, up, y_ref, np.zeros((0, 3)), np.zeros(0), v)
    ref = solve_naive(qp, z, up, y_ref, np.zeros((0, 3)), np.zeros(0), v)
    np.testing.assert_allclose(sol.accel_ned, ref.accel_ned, atol=1e-6)
    assert sol.accel_ned[0] > 0.0


def test_coupled_steps_by_relaxation_and_by_piqp_equal_the_naive_way() -> None:
    """Beside a slanted prism side: the coupled N-E problem is answered by its separable relaxation
    (its per-axis optimum satisfies the face rows) on some steps and by the coupled PIQP solve on
    others, every answer the naive formulation's."""
    from mavguide.bench import PAPER_WAYPOINTS_NED, slanted_obstacles
    from mavguide.guidance.guidance import Guidance

    g = Guidance(CFG, PAPER_WAYPOINTS_NED, slanted_obstacles())
    A, B, _ = design_model(T)
    x = np.concatenate([PAPER_WAYPOINTS_NED[0], np.zeros(3)])
    kinds: list[str] = []
    for _ in range(160):
        cmd = g.step(x[:3], x[3:])
        sol, prob = g.last_solution, g.last_problem
        assert sol is not None and prob is not None
        if sol.formulation in ("coupled", "coupled_daqp", "relaxation"):
            kinds.append(sol.formulation)
            ref = solve_naive(g.qp, prob.z, prob.u_prev, prob.y_ref, prob.normals, prob.offsets, prob.v_ned)
            np.testing.assert_allclose(cmd.accel_ned, ref.accel_ned, atol=1e-6)
        x = A @ x + B @ cmd.accel_ned
    assert {"coupled_daqp" if daqp_available() else "coupled", "relaxation"} <= set(kinds)


def _slanted_bench_coupled_problems(steps: int = 400) -> list:
    """The QPs of the slanted bench's coupled steps (a slanted face binds: path coupled / coupled_daqp),
    flown with the default configuration."""
    from mavguide.bench import PAPER_WAYPOINTS_NED, slanted_obstacles
    from mavguide.guidance.guidance import Guidance

    A, B, _ = design_model(T)
    x0 = np.concatenate([PAPER_WAYPOINTS_NED[0], np.zeros(3)])
    g, x = Guidance(CFG, PAPER_WAYPOINTS_NED, slanted_obstacles()), x0.copy()
    out = []
    for _ in range(steps):
        cmd = g.step(x[:3], x[3:])
        sol, prob = g.last_solution, g.last_problem
        assert sol is not None and prob is not None
        if sol.formulation.startswith("coupled"):
            out.append((prob, sol))
        x = A @ x + B @ cmd.accel_ned
        if cmd.finished:
            g, x = Guidance(CFG, PAPER_WAYPOINTS_NED, slanted_obstacles()), x0.copy()
    return out


def _solve(qp: MpcQp, prob):
    return qp.solve(prob.z, prob.u_prev, prob.y_ref, prob.normals, prob.offsets, prob.v_ned)


@needs_daqp
def test_daqp_answers_the_coupled_steps_of_the_slanted_bench_as_piqp_does() -> None:
    """qp_solver 'auto' with DAQP installed: every coupled step of the slanted bench is answered by DAQP
    (certified), and equals the PIQP path's answer (qp_solver 'piqp') to PIQP's tolerance: u*, the
    whole plan, the predicted positions, the status and the violation."""
    problems = _slanted_bench_coupled_problems()
    assert len(problems) >= 15
    fast, slow = MpcQp(CFG), MpcQp(PIQP_CFG)
    assert fast.uses_daqp and not slow.uses_daqp
    for prob, flown in problems:
        a, b = _solve(fast, prob), _solve(slow, prob)
        assert flown.formulation == a.formulation == "coupled_daqp" and b.formulation == "coupled"
        assert a.status == b.status == SolverStatus.SOLVED
        np.testing.assert_allclose(a.accel_ned, b.accel_ned, atol=1e-6)
        np.testing.assert_allclose(a.U_ned, b.U_ned, atol=1e-5)
        np.testing.assert_allclose(a.Y_ned, b.Y_ned, atol=1e-5)
        assert a.violation_m == pytest.approx(b.violation_m, abs=1e-6)
    assert fast.daqp_fallbacks == 0


@needs_daqp
def test_the_coupled_qp_hot_start_cuts_daqp_iterations_not_the_answer() -> None:
    """Flown step after step, DAQP starts each coupled QP from the previous step's answer shifted by
    one step: far fewer iterations than the same QPs solved cold (a fresh MpcQp each, with no previous
    step), and the same answers."""
    problems = _slanted_bench_coupled_problems()
    cold = [_solve(MpcQp(CFG), prob) for prob, _ in problems]
    warm_iters = sum(flown.iterations for _, flown in problems)
    cold_iters = sum(c.iterations for c in cold)
    assert 3 * warm_iters < cold_iters
    for (_, flown), c in zip(problems, cold, strict=True):
        assert flown.formulation == c.formulation == "coupled_daqp"
        np.testing.assert_allclose(flown.U_ned, c.U_ned, atol=1e-9)
        np.testing.assert_allclose(flown.Y_ned, c.Y_ned, atol=1e-9)


@needs_daqp
@pytest.mark.parametrize("guess", ["every-row", "upper-bounds"])
def test_a_wrong_hot_start_guess_still_gives_the_optimum(guess: str) -> None:
    """A previous step whose activity makes no sense for this QP (every input at both bounds and every
    face row on, more than the variables; or every input at its upper bound): the answer is still
    the optimum, equal to the PIQP path's, DAQP's or PIQP's after it."""
    problems = _slanted_bench_coupled_problems(200)[:6]
    assert problems
    n = CFG.horizon_n
    for prob, _ in problems:
        qp = MpcQp(CFG)
        act = np.zeros((4 * n, 3), dtype=bool)
        act[: n if guess == "upper-bounds" else 2 * n] = True
        if guess == "every-row":       # this QP's face set, every row at residual 0
            rows = qp._rows(np.zeros((n, 3)), np.asarray(prob.normals, dtype=float).reshape(-1, 3),
                            np.asarray(prob.offsets, dtype=float).reshape(-1))
            qp._prev_plan = (act, np.zeros((n, 3)), rows.face_n, np.zeros((n, rows.face_t.size)))
        else:
            qp._prev_plan = (act, np.zeros((n, 3)), None, None)
        a, b = _solve(qp, prob), _solve(MpcQp(PIQP_CFG), prob)
        assert a.formulation in ("coupled_daqp", "coupled") and a.status == b.status == SolverStatus.SOLVED
        np.testing.assert_allclose(a.accel_ned, b.accel_ned, atol=1e-6)
        np.testing.assert_allclose(a.U_ned, b.U_ned, atol=1e-5)


class _Wrapped:
    """A DAQP model whose solve() is replaced (the extension type's attributes are read-only)."""

    def __init__(self, real, solve) -> None:
        self.real, self._solve = real, solve

    def update(self, **kwargs):
        return self.real.update(**kwargs)

    def solve(self):
        return self._solve(self.real)


@needs_daqp
@pytest.mark.parametrize("how", ["iteration-limit", "error"])
def test_a_failing_daqp_falls_back_to_piqp(how: str) -> None:
    """DAQP forced to fail on every coupled step (its iteration limit at 1; an exception): PIQP answers
    each step, exactly as with qp_solver 'piqp' (an answer DAQP gets wrong: the next test)."""
    problems = _slanted_bench_coupled_problems(200)[:8]
    assert problems
    qp = MpcQp(CFG)
    for w in qp._daqp_work.values():
        assert isinstance(w, qp_module._DaqpWork)
        if how == "iteration-limit":
            w.model.settings = {"iter_limit": 1}
        elif how == "error":
            w.model = _Wrapped(w.model, lambda real: (_ for _ in ()).throw(RuntimeError("boom")))
    ref = MpcQp(PIQP_CFG)
    for prob, _ in problems:
        a, b = _solve(qp, prob), _solve(ref, prob)
        assert a.formulation == b.formulation == "coupled"
        np.testing.assert_allclose(a.accel_ned, b.accel_ned, atol=1e-12)
        np.testing.assert_allclose(a.U_ned, b.U_ned, atol=1e-12)
    assert qp.daqp_fallbacks == len(problems)


@needs_daqp
def test_the_daqp_certificate_rejects_an_answer_that_is_not_optimal() -> None:
    """DAQP says 'solved' but its answer is moved off the optimum: the KKT check refuses it, PIQP answers."""
    prob, _ = _slanted_bench_coupled_problems(200)[0]
    qp = MpcQp(CFG)
    ref = _solve(MpcQp(PIQP_CFG), prob)
    for w in qp._daqp_work.values():
        assert isinstance(w, qp_module._DaqpWork)

        def off(real):
            x, fval, flag, info = real.solve()
            x = np.array(x)
            x[5] += 1e-4                  # feasible or not, no longer stationary
            return x, fval, flag, info
        w.model = _Wrapped(w.model, off)
    sol = _solve(qp, prob)
    assert sol.formulation == "coupled" and qp.daqp_fallbacks == 1
    np.testing.assert_allclose(sol.accel_ned, ref.accel_ned, atol=1e-12)


@needs_daqp
def test_an_infeasible_coupled_qp_is_softened_by_piqp() -> None:
    """A slanted face the vehicle cannot keep out of (hard QP infeasible): DAQP finds it infeasible,
    PIQP's softened QP answers, as the naive way does."""
    p, v, up = np.array([10.0, 9.0, -1.0]), np.array([2.5, 2.5, 0.0]), np.zeros(3)
    nf = np.array([-1.0, -1.0, 0.0]) / np.sqrt(2.0)
    theta = float(nf @ np.array([10.3, 10.3, 0.0]))          # x + y <= 20.6, 1.6 m ahead at 3.5 m/s
    z, y_ref = consistent_z(p, v, up), straight_reference(p, np.array([14.0, 13.0, -1.0]))
    qp = MpcQp(CFG)
    sol = qp.solve(z, up, y_ref, nf[None, :], np.array([theta]), v)
    assert sol.formulation == "coupled" and sol.status == SolverStatus.SOFTENED and qp.daqp_fallbacks == 1
    naive = solve_naive(qp, z, up, y_ref, nf[None, :], np.array([theta]), v)
    np.testing.assert_allclose(sol.accel_ned, naive.accel_ned, atol=1e-5)
    assert sol.violation_m == pytest.approx(naive.violation_m, abs=1e-4)


def test_qp_solver_piqp_or_no_daqp_solves_the_coupled_qp_with_piqp(monkeypatch: pytest.MonkeyPatch) -> None:
    """qp_solver 'piqp' pins PIQP; 'auto' without DAQP importable is PIQP too; the answers are equal."""
    p, v, up = np.array([10.0, 9.0, -1.0]), np.array([1.5, 1.5, 0.0]), np.zeros(3)
    nf = np.array([-1.0, -1.0, 0.0]) / np.sqrt(2.0)
    args = (consistent_z(p, v, up), up, straight_reference(p, np.array([14.0, 13.0, -1.0])), nf[None, :],
            np.array([float(nf @ np.array([10.9, 10.9, 0.0]))]), v)
    pinned = MpcQp(PIQP_CFG)
    a = pinned.solve(*args)
    assert not pinned.uses_daqp and not pinned._daqp_work and a.formulation == "coupled"
    monkeypatch.setattr(qp_module, "_daqp", None)
    auto = MpcQp(CFG)
    b = auto.solve(*args)
    assert not auto.uses_daqp and b.formulation == "coupled"
    np.testing.assert_allclose(a.accel_ned, b.accel_ned, atol=1e-12)
