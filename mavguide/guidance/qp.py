"""The MPC quadratic program (28)-(35), softened, solved with PIQP.

Formulation (the paper's problem, rewritten exactly; see docs/guidance.md):

* Variables are the planned inputs ``U = [u_{k|k} ... u_{k+N-1|k}]`` per axis instead of the
  increments dU (32): ``dU = D (U - [u_{k-1}]_N)`` with ``D = T_N^{-1}`` (first differences). The cost
  (35) keeps a constant Hessian ``2 (W'W + rho D'D)`` with ``W = G D`` and the input box (13)/(33)
  becomes a plain variable box, which PIQP treats without constraint rows.
* The dynamics and the cost are the same on each axis, so the Hessian is block diagonal per axis. The
  position box (28)/(30) and every axis-aligned obstacle face (17)/(31) are bounds on one axis; when
  no other face row is needed the QP splits exactly into three N-variable problems, solved one by one.
  A slanted face couples only the axes its normal involves (N and E for the side of a vertical
  prism): those are solved together, the other axes alone.
* Redundant rows are dropped exactly: with ``U`` inside its hard box, the reachable interval of every
  predicted position is known in closed form (W >= 0), and a row that no admissible ``U`` can violate
  changes nothing and is left out.
* Unconstrained fast path: the unconstrained optimum ``-H^{-1} c`` (H factored once) is checked
  against every row and the box first; on an axis where it is feasible it is the solution.
* Warm active set (per axis): the active set of the previous step's answer, shifted by one step (the
  receding horizon), and the constraints the unconstrained optimum violates are tried as guesses (the
  inverse of the dual system's block is cached per guessed set: sets recur; the cache is shared by
  every MpcQp with the same matrices, e.g. each new Guidance of a campaign). A guess is accepted
  only with a KKT certificate for the hard QP: the equality-constrained solution on the guessed set is
  primal feasible, every multiplier has the right sign, and the multipliers of each slack's rows sum
  to less than the penalty (so it is the softened QP's optimum too). Otherwise PIQP solves the axis.
  It is a certified shortcut, not a second solver: any doubt falls through to PIQP.
* Softening (issue item 7): the position rows and the axis-aligned face rows of one axis and one side
  share a slack ``s >= 0`` (an L-infinity slack over the horizon), the other face rows one more slack;
  each slack costs ``slack_penalty * s``. This is an exact penalty: whenever the hard QP is feasible
  and the penalty exceeds the sum of the multipliers of the rows sharing a slack, the softened QP has
  the same solution. The input box stays hard (it is always feasible).
* PIQP is set up once per (size, row-count bucket) and afterwards only updated (cost vector, rows,
  bounds); the Hessian never changes. Rows are one-sided ``G x <= h`` with a finite ``h`` and unused
  rows of a bucket are padded as ``0 x <= 1``, which cannot bind. That sidesteps the PIQP 0.7.0
  pitfall where a row with two infinite bounds is zeroed internally and stays zero after an update.
* The coupled QP by DAQP (``GuidanceConfig.qp_solver`` "auto", DAQP installed: the ``fast`` extra):
  DAQP (a dual active-set solver in C) solves the coupled QP hard, over the planned inputs only, with
  the input box as simple bounds, set up once per (coupled axes, row bucket) and afterwards only
  updated (cost vector, rows, bounds; unused rows of a bucket ``e_0 x <= inf``, which DAQP ignores).
  Its working set starts from a guess (a hot start; the optimum of a strictly convex QP does not
  depend on it, only the iterations do): the previous step's plan shifted by one step, its inputs at
  a bound of the box and its predicted positions on a face row taken as active. The answer is
  kept only with a KKT certificate checked here: primal feasible, stationary with DAQP's multipliers,
  each multiplier of the right sign and zero on inactive rows, and the multipliers of the rows of each
  slack summing below the penalty, so it is the softened QP's optimum too (the exact penalty above).
  Anything else (hard QP infeasible, i.e. a softened step; iteration limit; an error; no certificate)
  falls back to the PIQP solve of the softened coupled QP, so behaviour never depends on DAQP being
  right. Formulation "coupled_daqp" when DAQP answered, "coupled" when PIQP did.
* Failure (solver status not solved, or a non-finite answer): a braking command ``u = clip(-v/tau)``
  inside the input box, with status BRAKING. Nothing here raises on bad numbers.

:func:`solve_naive` is the straightforward way, kept for the benchmark and the tests: the condensed QP
(34)-(35) in dU with every row, handed to a fresh dense PIQP solver on every call.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar, cast

import numpy as np
import numpy.typing as npt
import piqp

try:                                   # optional (the 'fast' extra): the coupled QP's solver
    import daqp as _daqp
except ImportError:                    # pragma: no cover - depends on the environment
    _daqp = None

from mavguide.config import GuidanceConfig
from mavguide.guidance.model import Prediction
from mavguide.guidance.types import SolverStatus

FloatArray = npt.NDArray[np.float64]

_ALIGN_TOL = 1e-9       # a unit normal within this of +-e_a is axis-aligned
_FEAS_TOL = 1e-9        # the unconstrained optimum may violate a row by this much (m, m/s^2)
_SOFT_TOL = 1e-6        # a plan violating a row by more than this is reported SOFTENED (m)
_BRAKE_TAU_S = 1.0      # braking fallback: u = -v / tau, clipped to the input box
_PAD_H = 1.0            # padding row 0 x <= 1: finite bound that cannot bind
_BUCKETS = (4, 8, 12, 16, 24, 32, 48, 64)
_ACT_TOL = 1e-7         # a bound or row within this of binding belongs to the recorded active set
_KKT_TOL = 1e-8         # primal and dual tolerance of the warm active-set certificate
_FACE_CACHE = 256       # face sets whose bounds and slanted rows (_Rows) a face-set cache keeps
_DUAL_CACHE = 256       # inverses of (A H^-1 A')_SS kept, keyed by the active set S
_MISSING: Any = object()
_PDAS_STEPS = 4         # primal-dual active-set steps tried after the two warm guesses
# S, inv((A H^-1 A')_SS), (A H^-1 A')_S, (H^-1 A_S')', the rows of S of each slack that has some
_DualEntry = tuple[npt.NDArray[np.intp], FloatArray, FloatArray, FloatArray, list[npt.NDArray[np.bool_]]]
# the dual caches, one per (A H^-1, A H^-1 A') (bytes): an entry depends only on them and on S, so
# every MpcQp with the same matrices (the same config's prediction and rho: each new Guidance of a
# campaign or of the bench's laps) shares it; bounded like each cache (_DUAL_CACHE entries)
_DUAL_CACHES: dict[bytes, dict[bytes, _DualEntry | None]] = {}
_DUAL_CACHES_MAX = 8
# the face-set data (_Rows' bounds, reach and coupled face rows per face set: MpcQp._face_bounds), one
# cache per (W, input box, position box): shared likewise, so that a face set met again by another
# Guidance with the same configuration (the next run of a campaign, the next lap of the bench, the next
# mission of the daemon) is not built again in flight; bounded like each cache (_FACE_CACHE entries)
_FaceData = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, tuple[tuple[bool, ...], ...],
                  "dict[tuple[int, ...], _FaceBlock]"]
_FACE_CACHES: dict[bytes, dict[bytes, _FaceData]] = {}
_NO_FACE = np.zeros((0, 0), dtype=bool)   # need_face without face rows (never indexed)
_NO_FACE.setflags(write=False)
_DAQP_INF = 1e30        # DAQP's infinity: a bound at or beyond it is no bound
_DAQP_ITER = 1000       # DAQP's iteration limit on the coupled QP (then PIQP solves it)
_DAQP_PRIMAL_TOL = 1e-9  # DAQP's primal feasibility tolerance (m; its default is 1e-6)
_DAQP_FAILED = ("daqp-failed",)   # a _DaqpWork slot whose setup failed: PIQP only for that shape


_V = TypeVar("_V")


def _shared_cache(caches: dict[bytes, dict[bytes, _V]], key: bytes) -> dict[bytes, _V]:
    """The cache of ``caches`` shared by every MpcQp whose matrices give ``key`` (_DUAL_CACHES: A H^-1
    and A H^-1 A'; _FACE_CACHES: W and the boxes), made on first use; at most _DUAL_CACHES_MAX kept."""
    cache = caches.get(key)
    if cache is None:
        if len(caches) >= _DUAL_CACHES_MAX:
            caches.pop(next(iter(caches)))
        cache = caches[key] = {}
    return cache


def _axes_index(axes: list[int]) -> slice | list[int]:
    """``axes`` (sorted) as a slice when they are consecutive (N-E: 0:2), which indexes by views."""
    return slice(axes[0], axes[-1] + 1) if axes and axes[-1] - axes[0] == len(axes) - 1 else axes


def daqp_available() -> bool:
    """Whether DAQP (the 'fast' extra) can be imported, i.e. qp_solver 'auto' uses it."""
    return _daqp is not None


class _DaqpWork:
    """One DAQP workspace: the model set up for (coupled axes, row bucket) and its data buffers,
    filled in place every step (A: the rows, row-major; bu/bl: the simple bounds then the rows;
    rows: how many rows the last step used, the others being padding)."""

    __slots__ = ("model", "P", "f", "A", "bu", "bl", "sense", "rows")

    def __init__(self, model: Any, P: FloatArray, f: FloatArray, A: FloatArray, bu: FloatArray,
                 bl: FloatArray, sense: npt.NDArray[np.int32]) -> None:
        self.model, self.P, self.f, self.A, self.bu, self.bl, self.sense = model, P, f, A, bu, bl, sense
        self.rows = 0



def input_bounds(config: GuidanceConfig) -> tuple[FloatArray, FloatArray]:
    """(13): u_min, u_max from the thrust box (5) through (7), u = F/m + g with g = (0, 0, +g) in NED."""
    g = np.array([0.0, 0.0, config.gravity_mps2])
    u_min = np.asarray(config.f_min_ned, dtype=float) / config.mass_kg + g
    u_max = np.asarray(config.f_max_ned, dtype=float) / config.mass_kg + g
    return u_min, u_max


@dataclass(frozen=True)
class QpSolution:
    """The answer of one QP solve.

    accel_ned: u*_k (NED m/s^2), inside the input box.
    U_ned: (N, 3) the planned inputs u_{k+i|k}; Y_ned: (N, 3) the predicted positions y_{k+i+1|k}.
    status: UNCONSTRAINED (fast path on every axis), SOLVED, SOFTENED (the plan violates a position
        or obstacle row by ``violation_m``) or BRAKING (solver failure: braking command).
    violation_m: largest violation of a position or obstacle row by the plan (0 when none).
    solver_calls: solver calls used (PIQP, and DAQP for the coupled QP); iterations: their total
        iterations; formulation: what was solved ("unconstrained", "active-set", "per-axis",
        "relaxation": a slanted face could bind but the per-axis optimum satisfies it, "coupled": the
        coupled QP by PIQP, "coupled_daqp": by DAQP, "naive", "braking").
    """

    accel_ned: FloatArray
    U_ned: FloatArray
    Y_ned: FloatArray
    status: SolverStatus
    violation_m: float
    solver_calls: int
    iterations: int
    formulation: str
    solve_time_s: float


class _FaceBlock(NamedTuple):
    """The face rows (31) of the coupled problem over ``axes`` for every (face f, step i), row f N + i:
    G = -[n_f,a W_i for a in axes] (n_f restricted to the axes); n_r: the normals with the other
    components 0, so that n_r base_i is n_f . base_i on the axes; t_rep: theta_f per row."""

    G: FloatArray
    n_r: FloatArray
    t_rep: FloatArray


class _Rows:
    """The per-step row data shared by both formulations (a plain slotted class: built every step).

    base (N, 3): F z - W 1 u_{k-1}, the predicted positions for U = 0; lo, hi (3,): position bounds,
    r_min / r_max tightened by the axis-aligned faces (+e_a: y_a >= theta, -e_a: y_a <= -theta);
    face_n (k, 3), face_t (k,): the other faces, face_n y >= face_t; face_reach (N, k): the smallest
    n_f . (W U)_i over the input box (rowsum_i times min over the box of n_f . u); face_axes: per
    such face, the axes whose normal component exceeds _ALIGN_TOL (the axes it couples);
    face_blocks: per coupled axes, the constant parts of the face rows of the coupled problem
    (:meth:`MpcQp._face_block`). All but base are shared by the steps with the same faces.
    """

    __slots__ = ("base", "lo", "hi", "face_n", "face_t", "face_reach", "face_axes", "face_blocks")

    def __init__(self, base: FloatArray, lo: FloatArray, hi: FloatArray, face_n: FloatArray,
                 face_t: FloatArray, face_reach: FloatArray | None = None,
                 face_axes: tuple[tuple[bool, ...], ...] = (),
                 face_blocks: dict[tuple[int, ...], _FaceBlock] | None = None) -> None:
        self.base, self.lo, self.hi, self.face_n, self.face_t = base, lo, hi, face_n, face_t
        self.face_reach = face_reach    # (N, k): min over the input box of n_f . (W U)_i
        self.face_axes = face_axes      # per face of face_n: which axes its normal involves
        self.face_blocks = {} if face_blocks is None else face_blocks   # per coupled axes (below)


def _aligned_axis(nf: list[float]) -> int:
    """The axis a when the unit normal is +-e_a (within _ALIGN_TOL), else -1."""
    ax = [abs(v) for v in nf]
    a = ax.index(max(ax))
    if abs(ax[a] - 1.0) <= _ALIGN_TOL and sum(ax) - ax[a] <= _ALIGN_TOL:
        return a
    return -1


def _key_bucket(m: int) -> int:
    for b in _BUCKETS:
        if m <= b:
            return b
    return 32 * math.ceil(m / 32)


def braking_accel(v_ned: npt.ArrayLike, u_min: FloatArray, u_max: FloatArray) -> FloatArray:
    """The fallback command: decelerate, u = clip(-v / tau, u_min, u_max); hover for a non-finite v."""
    v = np.asarray(v_ned, dtype=float).reshape(3)
    if not np.all(np.isfinite(v)):
        v = np.zeros(3)
    return np.clip(-v / _BRAKE_TAU_S, u_min, u_max)


class MpcQp:
    """The softened QP (28)-(35) with PIQP set up once; call :meth:`solve` once per step."""

    def __init__(self, config: GuidanceConfig, prediction: Prediction | None = None) -> None:
        self.config = config
        pr = prediction or Prediction.build(config.sample_time_s, config.horizon_n)
        self.prediction = pr
        n = pr.horizon_n
        self.n = n
        D = np.linalg.inv(pr.T1)                      # first differences: dU = D (U - u_{k-1})
        W = pr.G1 @ D                                 # Y_a = base_a + W U_a
        self._W = W
        self._D = D
        self._rowsum = W.sum(axis=1)                  # W >= 0, so reach = base + [u_min, u_max] * rowsum
        H = 2.0 * (W.T @ W + config.rho * D.T @ D)
        H = 0.5 * (H + H.T)
        self._H = H
        L = np.linalg.cholesky(H)
        self._Hinv = np.linalg.solve(L.T, np.linalg.solve(L, np.eye(n)))
        self.u_min, self.u_max = input_bounds(config)
        self._reach_hi = np.outer(self._rowsum, self.u_max)     # W U's largest and smallest rows (W >= 0)
        self._reach_lo = np.outer(self._rowsum, self.u_min)
        self.penalty = float(config.slack_penalty)
        self._max_iter = int(config.qp_max_iter)
        self._solvers: dict[tuple[int, int], piqp.DenseSolver] = {}
        # every per-axis constraint as a_i' U <= b_i: [I; -I; W; -W] (u box, then position rows)
        Aall = np.vstack([np.eye(n), -np.eye(n), W, -W])
        self._Aall = Aall
        self._AHi = np.ascontiguousarray(Aall @ self._Hinv)  # A H^-1 (rows taken per guess)
        self._Mall = np.ascontiguousarray(self._AHi @ Aall.T)  # A H^-1 A' (dual Hessian), symmetric
        self._active: list[npt.NDArray[np.bool_] | None] = [None, None, None]
        # the previous step's activity for the coupled QP's hot start (_daqp_guess), kept only when a
        # slanted face could bind in it (formulation relaxation or coupled*, else None): its
        # per-axis rows at their bound (``act`` of solve), its predicted positions Y, its face set
        # (face_n) and the face rows' residuals theta_f - n_f . y_i there
        self._prev_plan: tuple[npt.NDArray[np.bool_], FloatArray, FloatArray, FloatArray] | None = None
        self._dual_inv = _shared_cache(_DUAL_CACHES, self._AHi.tobytes() + self._Mall.tobytes())
        self._b_template = np.vstack([np.tile(self.u_max, (n, 1)), np.tile(-self.u_min, (n, 1)),
                                      np.zeros((2 * n, 3))])
        self._W2T = np.ascontiguousarray(2.0 * W.T)
        self._r_min = tuple(float(v) for v in config.r_min_ned)
        self._r_max = tuple(float(v) for v in config.r_max_ned)
        self._F1 = pr.F1
        self._lo0 = np.array(self._r_min)
        self._hi0 = np.array(self._r_max)
        self._lo0.setflags(write=False)
        self._hi0.setflags(write=False)
        self._faces = _shared_cache(_FACE_CACHES, W.tobytes() + self.u_min.tobytes() + self.u_max.tobytes()
                                    + self._lo0.tobytes() + self._hi0.tobytes())
        assert np.array_equal(D[0], np.eye(n)[0])          # dU_0 = U_0 - u_{k-1}
        self._two_rho = 2.0 * float(config.rho)
        self._K = self._step_map()
        # the shifted previous active set of one axis: step i+1 becomes step i, the last one stays
        blk = np.concatenate([np.arange(1, n), [n - 1]])
        self._shift = np.concatenate([q * n + blk for q in range(4)])
        self._shift2 = self._shift[: 2 * n].copy()         # the input-box rows of one axis, shifted
        self.warm_hits = 0          # axes answered by a certified warm active set (diagnostics)
        self.face_sets_built = 0    # face sets whose data this MpcQp built (the others were cached)
        # the coupled QP by DAQP (qp_solver "auto" and DAQP importable), PIQP when DAQP fails
        self.uses_daqp = config.qp_solver == "auto" and _daqp is not None
        self.daqp_fallbacks = 0     # coupled QPs DAQP did not answer (certified), PIQP did (diagnostics)
        self._daqp_work: dict[tuple[tuple[int, ...], int], _DaqpWork | tuple[str]] = {}
        self._P_axis = self._block_hessian(1, 2)
        self._P_coupled: dict[tuple[int, int], FloatArray] = {}
        # the per-axis solvers flights use are set up now (~35 us each), not in flight; others lazily
        self._solver(n, 0, np.asfortranarray(self._H))
        for b in _BUCKETS[:6]:
            self._solver(n + 2, b, self._P_axis)
        if self.uses_daqp:          # the N-E problem of a vertical prism's side, likewise
            for b in _BUCKETS[1:6]:
                self._daqp_workspace((0, 1), b)

    # -- construction helpers ------------------------------------------------------------------------
    def _step_map(self) -> FloatArray:
        """The constant (7N, N+4) matrix K of one step's linear algebra, all (27)-(35) in one product.

        With V = [dp; dv; y; u_{k-1}; Y_ref] stacked as (N + 4, 3) (one column per axis), K V stacks
        base = F1 z - W 1 u_{k-1} (the predicted positions (27) for U = 0), the gradient
        c = 2 W'(base - Y_ref) - 2 rho e_0 u_{k-1} of (35), the unconstrained optimum U_u = -H^-1 c and
        A U_u + [0; 0; base; -base] (the per-axis rows of (30) and (33) at U_u, before their bounds).
        """
        n = self.n
        Fb = np.hstack([self._F1, -self._rowsum[:, None]])          # base = Fb [z_a; u_{k-1,a}]
        Cx = self._W2T @ Fb
        Cx[0, 3] -= self._two_rho                                   # D' e_0 = e_0
        Ux = -self._Hinv @ Cx
        Uy = self._Hinv @ self._W2T
        Rx = self._Aall @ Ux
        Rx[2 * n : 3 * n] += Fb
        Rx[3 * n :] -= Fb
        K = np.vstack([np.hstack([Fb, np.zeros((n, n))]), np.hstack([Cx, -self._W2T]),
                       np.hstack([Ux, Uy]), np.hstack([Rx, self._Aall @ Uy])])
        return np.ascontiguousarray(K)

    def _block_hessian(self, axes: int, slacks: int) -> FloatArray:
        n = self.n
        P = np.zeros((axes * n + slacks, axes * n + slacks))
        for a in range(axes):
            P[a * n : (a + 1) * n, a * n : (a + 1) * n] = self._H
        return np.asfortranarray(P)

    def _solver(self, nvar: int, m: int, P: FloatArray) -> piqp.DenseSolver:
        """The PIQP solver for nvar variables and a bucket of >= m rows, set up on first use."""
        key = (nvar, m)
        s = self._solvers.get(key)
        if s is None:
            s = piqp.DenseSolver()
            s.settings.max_iter = self._max_iter
            s.settings.verbose = False
            c = np.zeros(nvar)
            xl = np.full(nvar, -1.0)
            xu = np.full(nvar, 1.0)
            if m:
                s.setup(P, c, None, None, np.zeros((m, nvar), order="F"), None, np.full(m, _PAD_H), xl, xu)
            else:
                s.setup(P, c, None, None, None, None, None, xl, xu)
            self._solvers[key] = s
        return s

    # -- per-step data -------------------------------------------------------------------------------
    def rows(self, z: FloatArray, u_prev: FloatArray, normals: FloatArray, offsets: FloatArray) -> _Rows:
        """Bounds of (28)-(31) for this step; axis-aligned faces become position bounds on their axis."""
        base = self._F1 @ z.reshape(3, 3) - np.outer(self._rowsum, u_prev)   # rows: dp, dv, y
        return self._rows(base, normals, offsets)

    def _rows(self, base: FloatArray, normals: FloatArray, offsets: FloatArray) -> _Rows:
        if not offsets.shape[0]:
            return _Rows(base, self._lo0, self._hi0, normals, offsets)
        key = normals.tobytes() + offsets.tobytes()      # the faces recur for many steps (a leg)
        hit = self._faces.get(key)
        if hit is None:
            self.face_sets_built += 1
            hit = self._face_bounds(normals, offsets)
            if len(self._faces) >= _FACE_CACHE:
                self._faces.clear()
            self._faces[key] = hit
        return _Rows(base, *hit)

    def _face_bounds(self, normals: FloatArray, offsets: FloatArray) -> _FaceData:
        """lo, hi, face_n, face_t, face_reach, face_axes, face_blocks of :class:`_Rows` for these
        faces (read-only arrays)."""
        lo, hi = list(self._r_min), list(self._r_max)
        other: list[int] = []
        for f, (nf, tf) in enumerate(zip(normals.tolist(), offsets.tolist(), strict=True)):
            a = _aligned_axis(nf)
            if a < 0:
                other.append(f)
            elif nf[a] > 0:                        # y_a >= theta
                lo[a] = max(lo[a], tf)
            else:                                  # -y_a >= theta
                hi[a] = min(hi[a], -tf)
        if len(other) == normals.shape[0]:
            face_n, face_t = normals.copy(), offsets.copy()
        else:
            face_n, face_t = normals[other].reshape(-1, 3), offsets[other].reshape(-1)
        lo_gain = np.minimum(face_n * self.u_min, face_n * self.u_max).sum(axis=1)     # (k,)
        arrays = (np.array(lo), np.array(hi), face_n, face_t, self._rowsum[:, None] * lo_gain[None, :])
        for arr in arrays:
            arr.setflags(write=False)
        face_axes = tuple(tuple(abs(v) > _ALIGN_TOL for v in nf) for nf in face_n.tolist())
        return (*arrays, face_axes, {})

    def prepare_faces(self, normals: npt.ArrayLike, offsets: npt.ArrayLike) -> None:
        """Build, before flight, what :meth:`solve` builds the first time it meets these face rows (18):
        their bounds and reach, the coupled problem's face rows over the axes they involve and, with
        DAQP, the workspace for that many rows; nothing else changes (the answers do not depend on it)."""
        nn = np.asarray(normals, dtype=float).reshape(-1, 3)
        oo = np.asarray(offsets, dtype=float).reshape(-1)
        if not oo.shape[0]:
            return
        rows = self._rows(np.zeros((self.n, 3)), nn, oo)
        axes = tuple(a for a in range(3) if any(m[a] for m in rows.face_axes))
        if not axes:
            return
        self._face_block(rows, axes)
        if self.uses_daqp:                # every row bucket the needed face rows (at most k N) can take
            top = _key_bucket(rows.face_t.size * self.n)
            for b in sorted({*(b for b in _BUCKETS if b < top), *range(96, top + 1, 32), top}):
                self._daqp_workspace(axes, b)

    def violation(self, rows: _Rows, Y: FloatArray) -> float:
        """Largest violation (m) of a position or obstacle row by the predicted positions Y (N, 3)."""
        v = max(float(np.max(Y - rows.hi)), float(np.max(rows.lo - Y)), 0.0)
        if rows.face_t.size:
            v = max(v, float(np.max(rows.face_t[None, :] - Y @ rows.face_n.T)))
        return v

    # -- the solve -----------------------------------------------------------------------------------
    def solve(
        self,
        z: npt.ArrayLike,
        u_prev: npt.ArrayLike,
        y_ref: npt.ArrayLike,
        normals: npt.ArrayLike,
        offsets: npt.ArrayLike,
        v_ned: npt.ArrayLike,
    ) -> QpSolution:
        """Minimize (35) subject to the softened (34) for z_k, u_{k-1}, the reference (23) as (N, 3)
        and the face rows (18) ``normals y >= offsets``. ``v_ned`` is only used by the braking fallback.
        Never raises on non-finite numbers: they give the braking command."""
        t0 = time.perf_counter()
        n = self.n
        nn = np.asarray(normals, dtype=float).reshape(-1, 3)
        oo = np.asarray(offsets, dtype=float).reshape(-1)
        # V = [dp; dv; y; u_{k-1}; Y_ref], one column per axis (see _step_map)
        V = np.concatenate((np.asarray(z, dtype=float).reshape(9), np.asarray(u_prev, dtype=float).reshape(3),
                            np.asarray(y_ref, dtype=float).reshape(3 * n))).reshape(n + 4, 3)
        # one sum per array: any NaN or inf makes it non-finite
        if not math.isfinite(float(V.sum()) + (float(nn.sum()) + float(oo.sum()) if oo.shape[0] else 0.0)):
            self._active = [None, None, None]
            return self._braking(v_ned, None, t0, 0, 0)
        out = self._K @ V                  # base, c, U_u and the per-axis rows at U_u, at once
        rows = self._rows(out[:n], nn, oo)
        c = out[n : 2 * n]
        umin, umax = self.u_min, self.u_max
        Uu = out[2 * n : 3 * n]            # the unconstrained optimum, per axis
        r_u = out[3 * n :]                 # every per-axis constraint at the unconstrained optimum
        Yu = r_u[2 * n : 3 * n].copy()     # rows 2N..3N are W U_u + base = Y (27) before the bound
        r_u[: 2 * n] -= self._b_template[: 2 * n]
        r_u[2 * n : 3 * n] -= rows.hi
        r_u[3 * n :] += rows.lo
        ok_axis: npt.NDArray[np.bool_] = r_u.max(axis=0) <= _FEAS_TOL
        all_ok = all(ok_axis.tolist())
        faces_ok = True
        need_face = _NO_FACE
        if rows.face_t.size:
            faces_ok = bool((Yu @ rows.face_n.T >= rows.face_t - _FEAS_TOL).all())
            # reach: min over the input box of face_n . Y_i
            assert rows.face_reach is not None                  # set with every face (_face_bounds)
            need_face = rows.base @ rows.face_n.T + rows.face_reach < rows.face_t
        if faces_ok and all_ok:
            self._active = [None, None, None]
            self._prev_plan = None
            return QpSolution(np.minimum(np.maximum(Uu[0], umin), umax), Uu, Yu, SolverStatus.UNCONSTRAINED,
                              0.0, 0, 0, "unconstrained", time.perf_counter() - t0)
        b = self._ball(rows)
        coupled: list[int] = []
        if need_face.any():
            # the axes some needed slanted face couples (N and E for a vertical prism); the others
            # stay independent problems (normal components below _ALIGN_TOL count as zero)
            used = need_face.any(axis=0)
            used_l = cast(list[bool], used.tolist())
            involved = [m for m, u in zip(rows.face_axes, used_l, strict=True) if u]
            coupled = [a for a in range(3) if any(m[a] for m in involved)]
            ax = _axes_index(coupled)
            # the coupled axes' problem without its face rows is separable: solved per axis, its
            # optimum is the coupled optimum when it satisfies the face rows (a relaxation's optimum
            # that is feasible), else the coupled QP is solved (PIQP). The relaxation is tried by
            # warm active sets only: where a coupled axis would need PIQP, the coupled QP is solved
            # at once instead (it bounds the slowest steps: one PIQP solve, not three)
            U1, calls1, iters1 = self._solve_axes(rows, c, ok_axis, Uu, r_u, tuple(coupled))
            formulation = "relaxation"
            relaxed = calls1 >= 0
            if not relaxed:
                alone = ok_axis.copy()
                alone[coupled] = True
                U1, calls1, iters1 = self._solve_axes(rows, c, alone, Uu, r_u)
            result = (U1, calls1, iters1)
            # where every coupled axis is unconstrained alone, the relaxation's plan there is U_u,
            # which breaks a face row already (faces_ok): no need to check it again
            holds = False
            if relaxed and U1 is not None and (faces_ok or not all(ok_axis[a] for a in coupled)):
                holds = self._faces_hold(rows, U1, rows.face_n[used][:, ax], rows.face_t[used], ax)
            if U1 is not None and not holds:
                formulation = "coupled"
                G, h, sid, flat = self._coupled_rows(rows, need_face, coupled)
                warm = self._daqp_guess(rows, flat, h.size, coupled) if self.uses_daqp else None
                Uc, calls2, iters2, by_daqp = self._solve_coupled(c, G, h, sid, coupled, warm)
                if by_daqp:
                    formulation = "coupled_daqp"
                if Uc is not None:
                    U1[:, coupled] = Uc
                result = (None if Uc is None else U1, calls1 + calls2, iters1 + iters2)
        else:
            result = self._solve_axes(rows, c, ok_axis, Uu, r_u)
            formulation = "per-axis" if result[1] else "active-set"
        U, calls, iters = result
        if U is None:
            self._active = [None, None, None]
            return self._braking(v_ned, rows, t0, calls, iters)
        U = np.minimum(np.maximum(U, umin), umax)
        r = self._Aall @ U - b
        Y = r[2 * n : 3 * n] + rows.hi
        viol = max(float(r[2 * n :].max()), 0.0)      # position rows (axis-aligned faces included)
        if rows.face_t.size:
            face_r = rows.face_t - Y @ rows.face_n.T
            viol = max(viol, float(face_r.max()))
        status = SolverStatus.SOFTENED if viol > _SOFT_TOL else SolverStatus.SOLVED
        act = r >= -_ACT_TOL                # remember the active sets for the next step's guess
        for a in range(3):
            self._active[a] = None if (ok_axis[a] or viol > _SOFT_TOL or a in coupled) else act[:, a]
        self._prev_plan = (act, Y, rows.face_n, face_r) if coupled else None
        return QpSolution(U[0].copy(), U, Y, status, viol, calls, iters, formulation,
                          time.perf_counter() - t0)

    def _braking(self, v_ned: npt.ArrayLike, rows: _Rows | None, t0: float, calls: int,
                 iters: int) -> QpSolution:
        self._prev_plan = None
        u = braking_accel(v_ned, self.u_min, self.u_max)
        U = np.tile(u, (self.n, 1))
        if rows is None:        # no usable state: no prediction either
            Y, viol = np.zeros((self.n, 3)), 0.0
        else:
            Y = rows.base + self._W @ U
            viol = self.violation(rows, Y)
        return QpSolution(u, U, Y, SolverStatus.BRAKING, viol, calls, iters, "braking",
                          time.perf_counter() - t0)

    def _run(self, s: piqp.DenseSolver, c: FloatArray, Gm: FloatArray | None, h: FloatArray | None,
             xl: FloatArray, xu: FloatArray) -> FloatArray | None:
        try:
            if Gm is None:
                s.update(c=c, x_l=xl, x_u=xu)
            else:
                s.update(c=c, G=Gm, h_u=h, x_l=xl, x_u=xu)
            status = s.solve()
            x = np.asarray(s.result.x)
        except (ValueError, RuntimeError):          # a solver error is a failure, never a crash
            return None
        if status != piqp.PIQP_SOLVED or not np.all(np.isfinite(x)):
            return None
        return x

    def _faces_hold(self, rows: _Rows, U: FloatArray, face_n: FloatArray, face_t: FloatArray,
                    ax: slice | list[int]) -> bool:
        """Whether the plan U satisfies the needed faces' rows (31) of the coupled problem (``face_n``:
        their normals restricted to the coupled axes ``ax``, as there): theta_f - n_f . y_i <= _FEAS_TOL."""
        Ua = np.minimum(np.maximum(U[:, ax], self.u_min[ax]), self.u_max[ax])
        Y = rows.base[:, ax] + self._W @ Ua
        return bool((face_t - Y @ face_n.T).max() <= _FEAS_TOL)

    def _needed(self, rows: _Rows) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """Exact pruning: (need_lo, need_hi), the position rows some admissible U can violate."""
        need_hi = rows.base + self._reach_hi > rows.hi
        need_lo = rows.base + self._reach_lo < rows.lo
        return need_lo, need_hi

    def _solve_axes(self, rows: _Rows, c: FloatArray, ok_axis: npt.NDArray[np.bool_], Uu: FloatArray,
                    r_u: FloatArray, warm_only: tuple[int, ...] = ()
                    ) -> tuple[FloatArray | None, int, int]:
        """Every axis not ``ok_axis`` by its warm active set, else PIQP; an axis of ``warm_only``
        without a certified warm answer makes the whole call return (None, -1, 0) at once."""
        n = self.n
        U = Uu.copy()
        calls = iters = 0
        need: tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]] | None = None
        c_max: list[float] | None = None
        for a in range(3):
            if ok_axis[a]:
                continue
            if c_max is None:
                c_max = np.abs(c).max(axis=0).tolist()
            Ua = self._warm(a, _KKT_TOL * (1.0 + c_max[a]), Uu[:, a], r_u[:, a])
            if Ua is not None:
                self.warm_hits += 1
                U[:, a] = Ua
                continue
            if a in warm_only:
                return None, -1, 0
            if need is None:
                need = self._needed(rows)
            need_lo, need_hi = need
            ih = np.flatnonzero(need_hi[:, a])
            il = np.flatnonzero(need_lo[:, a])
            m = ih.size + il.size
            if m == 0:
                s = self._solver(n, 0, np.asfortranarray(self._H))
                xl = np.full(n, self.u_min[a])
                xu = np.full(n, self.u_max[a])
                x = self._run(s, c[:, a].copy(), None, None, xl, xu)
            else:
                mb = _key_bucket(m)
                s = self._solver(n + 2, mb, self._P_axis)
                Gm = np.zeros((mb, n + 2), order="F")
                h = np.full(mb, _PAD_H)
                k = ih.size
                Gm[:k, :n] = self._W[ih]
                Gm[:k, n + 1] = -1.0                                   # s_hi
                h[:k] = rows.hi[a] - rows.base[ih, a]
                Gm[k:m, :n] = -self._W[il]
                Gm[k:m, n] = -1.0                                      # s_lo
                h[k:m] = rows.base[il, a] - rows.lo[a]
                cc = np.concatenate([c[:, a], [self.penalty, self.penalty]])
                xl = np.concatenate([np.full(n, self.u_min[a]), [0.0, 0.0]])
                xu = np.concatenate([np.full(n, self.u_max[a]), [np.inf, np.inf]])
                x = self._run(s, cc, Gm, h, xl, xu)
            calls += 1
            iters += int(s.result.info.iter)
            if x is None:
                return None, calls, iters
            U[:, a] = x[:n]
        return U, calls, iters

    def _ball(self, rows: _Rows) -> FloatArray:
        """(4N, 3) right-hand sides b of the per-axis constraints a_i' U <= b_i (see ``_Aall``)."""
        n = self.n
        b = self._b_template.copy()                     # rows 0..2N: the input box, constant
        np.subtract(rows.hi, rows.base, out=b[2 * n : 3 * n])
        np.subtract(rows.base, rows.lo, out=b[3 * n :])
        return b

    def _warm(self, a: int, tol: float, Uu: FloatArray, r_u: FloatArray) -> FloatArray | None:
        """Axis a by a KKT-certified guess of its active set, or None (then PIQP solves it).

        The constraints are this axis's rows ``A U <= b`` of (30) and (33) (``_Aall``), ``r_u`` is
        ``A U_u - b`` at the unconstrained optimum U_u = -H^-1 c; ``tol`` the dual tolerance,
        _KKT_TOL (1 + max |c|). For a guessed active set S the
        multipliers solve (A H^-1 A')_SS lam = r_u_S and U = U_u - (H^-1 A_S')' lam; S is accepted when
        lam >= 0 (dual feasible), A U <= b (primal feasible), A_S U = b_S (complementary slackness:
        it holds by construction; checked against an ill-conditioned S) and the multipliers of each
        slack's rows sum below the penalty (so U is the softened QP's optimum too). Those are the KKT
        conditions of a strictly convex QP: U is then its optimum, exactly.

        Guesses: the previous step's active set shifted by one step, the constraints U_u violates,
        then up to ``_PDAS_STEPS`` primal-dual active-set steps (the rows of the last guess with
        lam > 0 plus the rows its U violates), stopping at a repeated guess. The inverse of
        (A H^-1 A')_SS is cached per set (:meth:`_dual_entry`): active sets recur.
        """
        prev = self._active[a]
        g = prev[self._shift] if prev is not None else r_u > _FEAS_TOL
        pending = prev is not None         # the violated set is still to be tried after the shifted one
        seen: set[bytes] = set()
        for _ in range(2 + _PDAS_STEPS):
            key = g.tobytes()
            seen.add(key)
            entry = self._dual_inv.get(key, _MISSING)
            if entry is _MISSING:
                entry = self._dual_entry(g)
                if len(self._dual_inv) >= _DUAL_CACHE:
                    self._dual_inv.clear()
                self._dual_inv[key] = entry
            nxt: npt.NDArray[np.bool_] | None = None
            if entry is not None:
                S, inv, M_S, AHi_S, groups = entry
                lam = inv @ r_u.take(S)
                res = r_u - lam @ M_S                       # A U - b at the guess's U
                if (lam.min() >= -tol and res.max() <= _KKT_TOL          # lam: also rejects NaN
                        and float(np.abs(res.take(S)).max()) <= _KKT_TOL
                        and all(lam[m].sum() < self.penalty for m in groups)):
                    return Uu - lam @ AHi_S
                if math.isfinite(float(lam.sum())):
                    nxt = res > _FEAS_TOL
                    nxt[S[lam > tol]] = True
            if pending:
                pending = False
                g = r_u > _FEAS_TOL
            elif nxt is not None:
                g = nxt
            else:
                return None
            if g.tobytes() in seen:
                return None
        return None

    def _dual_entry(self, g: npt.NDArray[np.bool_]) -> _DualEntry | None:
        """For the guessed active set g: S, inv((A H^-1 A')_SS), (A H^-1 A')_S, (H^-1 A_S')' and the rows
        of S of each slack that has some; None if S is empty, larger than N or singular."""
        n = self.n
        S = np.flatnonzero(g)
        if S.size == 0 or S.size > n:
            return None
        M_S = self._Mall.take(S, axis=0)
        try:
            inv = np.linalg.inv(M_S.take(S, axis=1))
        except np.linalg.LinAlgError:
            return None
        groups = [m for m in ((S >= 2 * n) & (S < 3 * n), S >= 3 * n) if m.any()]
        return S, inv, M_S, self._AHi.take(S, axis=0), groups

    def _coupled_rows(self, rows: _Rows, need_face: npt.NDArray[np.bool_], axes: list[int]
                      ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp] | None, npt.NDArray[np.intp]]:
        """The rows of the coupled problem over x = [U_a for a in axes] as ``G x <= h`` with the slack
        id of each row (2q + 1: upper position rows of axis q, 2q: lower ones, 2 len(axes): faces;
        None when every row is a face row, the usual case),
        and ``flat``: the (face f, step i) of each face row, as f N + i (the last ``flat.size`` rows):
        the needed position rows (30) (:meth:`_needed`, on these axes) and face rows (31),
        ``-(n_f . W_i U) <= n_f . base_i - theta_f`` with n_f restricted to the coupled axes."""
        n = self.n
        na = len(axes)
        # the face rows of every face at once, in the order (face, step): the needed (step i, face f)
        flat = np.flatnonzero(need_face.T)                              # f N + i
        ax = _axes_index(axes)
        mf = flat.size
        m_pos = 0
        pos: list[tuple[npt.NDArray[np.intp], float, int, int]] = []
        need_lo, need_hi = self._needed(rows)
        if need_hi[:, ax].any() or need_lo[:, ax].any():                # the position box: seldom
            for q, a in enumerate(axes):
                for need, sign, k in ((need_hi[:, a], 1.0, 2 * q + 1), (need_lo[:, a], -1.0, 2 * q)):
                    idx = np.flatnonzero(need)
                    if idx.size:
                        pos.append((idx, sign, q, k))
                        m_pos += idx.size
        if not m_pos:                                                   # face rows only
            fb = self._face_block(rows, tuple(axes))
            h = (fb.n_r @ rows.base.T).reshape(-1)[flat]
            h -= fb.t_rep[flat]
            return fb.G[flat], h, None, flat
        m = m_pos + mf
        G = np.zeros((m, na * n))
        h = np.empty(m)
        sid = np.full(m, 2 * na, dtype=np.intp)
        r0 = 0
        for idx, sign, q, k in pos:
            a = axes[q]
            r1 = r0 + idx.size
            G[r0:r1, q * n : (q + 1) * n] = sign * self._W[idx]
            h[r0:r1] = rows.hi[a] - rows.base[idx, a] if sign > 0 else rows.base[idx, a] - rows.lo[a]
            sid[r0:r1] = k
            r0 = r1
        if mf:
            # -(n_f . W_i U) <= n_f . base_i - theta_f, n_f restricted to the coupled axes
            fb = self._face_block(rows, tuple(axes))
            G[r0:] = fb.G[flat]
            h[r0:] = (fb.n_r @ rows.base.T).reshape(-1)[flat] - fb.t_rep[flat]
        return G, h, sid, flat

    def _daqp_guess(self, rows: _Rows, flat: npt.NDArray[np.intp], m: int, axes: list[int]
                    ) -> npt.NDArray[np.int32] | None:
        """DAQP's starting working set for the coupled QP (its ``sense`` over the simple bounds and
        the first ``m`` rows), from the previous step's answer shifted by one step (the receding
        horizon: step i+1 becomes step i, the last stays): an input at its bound is active at that
        bound (DAQP: 1 upper, 3 lower), a face row whose shifted predicted position lies on it (within
        _ACT_TOL) is active; the position-box rows (seldom there) start inactive. None (cold) when no
        slanted face could bind in the previous step: its active set says nothing of the face rows,
        and its bounds alone start DAQP further away than nothing (36 iterations against 28 on the
        slanted bench). Only the iterations depend on it: the optimum and its certificate do not."""
        prev = self._prev_plan
        if prev is None:
            return None
        act, Y, face_n, face_r = prev
        n = self.n
        na = len(axes)
        sense = np.zeros(na * n + m, dtype=np.int32)
        # rows 0..N: U <= u_max, N..2N: -U <= -u_min
        box = act[self._shift2][:, _axes_index(axes)].T             # (na, 2N), shifted
        sense[: na * n].reshape(na, n)[:] = np.minimum(box[:, :n] + 3 * box[:, n:], 3)  # never 4
        if flat.size:
            blk = self._shift2[:n]
            if face_n is rows.face_n:                               # the same faces: their residuals
                on = face_r[blk] >= -_ACT_TOL
            else:
                on = Y[blk] @ rows.face_n.T - rows.face_t <= _ACT_TOL
            sense[na * n + m - flat.size :] = on.T.reshape(-1)[flat]
        return sense

    def _face_block(self, rows: _Rows, axes: tuple[int, ...]) -> _FaceBlock:
        """The constant face rows of the coupled problem over ``axes`` (:class:`_FaceBlock`), made
        once per face set and axes."""
        fb = rows.face_blocks.get(axes)
        if fb is None:
            n = self.n
            k = rows.face_t.size
            nfa = rows.face_n[:, list(axes)]                                     # (k, na)
            G = (-nfa[:, None, :, None] * self._W[None, :, None, :]).reshape(k * n, len(axes) * n)
            n_r = np.zeros((k, 3))
            n_r[:, list(axes)] = nfa
            fb = rows.face_blocks[axes] = _FaceBlock(G, n_r, np.repeat(rows.face_t, n))
        return fb

    def _daqp_workspace(self, axes: tuple[int, ...], mb: int) -> _DaqpWork | None:
        """The DAQP model for the coupled QP over ``axes`` with a bucket of ``mb`` rows, set up on
        first use (the block-diagonal Hessian, the input box as simple bounds, every row padding);
        None if DAQP refused the setup (then PIQP solves that shape)."""
        key = (axes, mb)
        w = self._daqp_work.get(key)
        if w is None:
            n = self.n
            nv = len(axes) * n
            P = np.ascontiguousarray(self._block_hessian(len(axes), 0))
            A = np.zeros((mb, nv))
            A[:, 0] = 1.0
            bu = np.full(nv + mb, _DAQP_INF)
            bl = np.full(nv + mb, -_DAQP_INF)
            bu[:nv] = np.repeat(self.u_max[list(axes)], n)
            bl[:nv] = np.repeat(self.u_min[list(axes)], n)
            f = np.zeros(nv)
            sense = np.zeros(nv + mb, dtype=np.int32)
            assert _daqp is not None
            model = _daqp.Model()
            try:
                model.settings = {"iter_limit": _DAQP_ITER, "primal_tol": _DAQP_PRIMAL_TOL}
                flag = model.setup(P, f, A, bu, bl, sense)[0]
            except (ValueError, RuntimeError, TypeError):
                flag = -1
            # the certificate's own copy of the Hessian (whatever DAQP does with the one it was given)
            w = _DaqpWork(model, P.copy(), f, A, bu, bl, sense) if flag >= 0 else _DAQP_FAILED
            self._daqp_work[key] = w
        return w if isinstance(w, _DaqpWork) else None

    def _solve_coupled_daqp(self, c: FloatArray, G: FloatArray, h: FloatArray,
                            sid: npt.NDArray[np.intp] | None,
                            axes: list[int], warm: npt.NDArray[np.int32] | None = None
                            ) -> tuple[FloatArray | None, int]:
        """The coupled QP, hard, by DAQP, from the working set ``warm`` (:meth:`_daqp_guess`; cold
        without one); the answer only with a KKT certificate of the softened QP (see the module
        docstring), else (None, iterations) and PIQP solves it."""
        n = self.n
        na = len(axes)
        nv = na * n
        m = h.size
        w = self._daqp_workspace(tuple(axes), _key_bucket(m))
        if w is None:
            return None, 0
        A, bu = w.A, w.bu
        A[:m] = G
        bu[nv : nv + m] = h
        if w.rows > m:                              # padding rows: e_0 x <= inf, never binding
            A[m : w.rows] = 0.0
            A[m : w.rows, 0] = 1.0
            bu[nv + m : nv + w.rows] = _DAQP_INF
        w.rows = m
        w.f.reshape(na, n)[:] = c[:, _axes_index(axes)].T
        if warm is None:                            # cold: an empty working set, or the guess
            w.sense[:] = 0
        else:
            w.sense[: warm.size] = warm
            w.sense[warm.size :] = 0
        try:
            w.model.update(f=w.f, A=A, bupper=bu, blower=w.bl, sense=w.sense)
            x_, _, flag, info = w.model.solve()
            x = np.asarray(x_, dtype=float)
            lam = np.asarray(info["lam"], dtype=float)
            iters = int(info["iterations"])
        except (ValueError, RuntimeError, TypeError, KeyError):
            return None, 0
        if flag != 1 or x.shape != (nv,) or lam.shape != (nv + A.shape[0],):
            return None, iters
        # the KKT certificate of the hard QP (a strictly convex QP: then x is its optimum), with the
        # multipliers lr >= 0 of the rows from DAQP; the box by the natural residual
        # x - clip(x - g, lo, ub) = 0 (stationarity, the box, its multipliers' signs and complementary
        # slackness at once, g the gradient of the Lagrangian without the box). A NaN in x or in the
        # multipliers makes d NaN and fails the first test (then the lists below hold no NaN).
        lr = lam[nv : nv + m]
        f = w.f
        tol = _KKT_TOL * (1.0 + float(np.abs(f).max()))
        g = w.P @ x + f                                         # the block-diagonal Hessian
        if m:
            g += lr @ G
        d = x - np.minimum(np.maximum(x - g, w.bl[:nv]), bu[:nv])
        if not float(np.abs(d).max()) <= tol:
            return None, iters
        if m:
            res = G @ x - h                                     # <= 0: the rows hold
            # per slack: the multipliers of its rows sum below the penalty (only the face slack
            # when no position row is there: sid None)
            # (every multiplier >= -tol, so their sum bounds the sum of their sizes to m tol)
            total = float(lr.sum())
            lr_sum = total if sid is None else float(np.bincount(sid, weights=lr, minlength=2 * na + 1).max())
            if not (float(res.max()) <= _KKT_TOL and float(lr.min()) >= -tol
                    and abs(float(lr @ res)) <= _KKT_TOL * (1.0 + abs(total) + 2.0 * m * tol)
                    and lr_sum < self.penalty):
                return None, iters
        return x.reshape(na, n).T.copy(), iters

    def _solve_coupled(self, c: FloatArray, G: FloatArray, h: FloatArray, sid: npt.NDArray[np.intp] | None,
                       axes: list[int], warm: npt.NDArray[np.int32] | None = None
                       ) -> tuple[FloatArray | None, int, int, bool]:
        """The axes a slanted face couples, together: by DAQP when it is used and certified
        (:meth:`_solve_coupled_daqp`), else with PIQP over x = [U_a for a in axes, slacks].
        Returns (U of the axes, solver calls, iterations, answered by DAQP).

        Only the slacks that carry a row are variables (a slack without rows would be 0): usually
        just the face slack, the position box being far away."""
        calls0 = iters0 = 0
        if self.uses_daqp:
            Ud, iters0 = self._solve_coupled_daqp(c, G, h, sid, axes, warm)
            if Ud is not None:
                return Ud, 1, iters0, True
            calls0 = 1
            self.daqp_fallbacks += 1
        Up, calls, iters = self._solve_coupled_piqp(c, G, h, sid, axes)
        return Up, calls0 + calls, iters0 + iters, False

    def _solve_coupled_piqp(self, c: FloatArray, G: FloatArray, h: FloatArray,
                            sid: npt.NDArray[np.intp] | None,
                            axes: list[int]) -> tuple[FloatArray | None, int, int]:
        """The coupled QP, softened, with PIQP: x = [U_a for a in axes, slacks]."""
        n = self.n
        na = len(axes)
        if sid is None:                                   # face rows only: the face slack
            sid = np.full(h.size, 2 * na, dtype=np.intp)
        sids = sorted(set(sid.tolist()))
        ns = len(sids)
        nv = na * n + ns
        P = self._P_coupled.get((na, ns))
        if P is None:
            P = self._P_coupled[(na, ns)] = self._block_hessian(na, ns)
        m = h.size
        mb = _key_bucket(m)
        s = self._solver(nv, mb, P)
        Gm = np.zeros((mb, nv), order="F")
        hh = np.full(mb, _PAD_H)
        Gm[:m, : na * n] = G
        Gm[np.arange(m), na * n + np.searchsorted(sids, sid)] = -1.0
        hh[:m] = h
        cc = np.concatenate([c[:, axes].T.reshape(-1), np.full(ns, self.penalty)])
        xl = np.concatenate([np.repeat(self.u_min[axes], n), np.zeros(ns)])
        xu = np.concatenate([np.repeat(self.u_max[axes], n), np.full(ns, np.inf)])
        x = self._run(s, cc, Gm, hh, xl, xu)
        it_ = int(s.result.info.iter)
        if x is None:
            return None, 1, it_
        return x[: na * n].reshape(na, n).T.copy(), 1, it_


def solve_naive(
    qp: MpcQp,
    z: npt.ArrayLike,
    u_prev: npt.ArrayLike,
    y_ref: npt.ArrayLike,
    normals: npt.ArrayLike,
    offsets: npt.ArrayLike,
    v_ned: npt.ArrayLike,
) -> QpSolution:
    """The naive way: the condensed QP (34)-(35) in dU, every row of Xi, a fresh dense PIQP each call.

    Same softened problem as :meth:`MpcQp.solve` (same slacks and penalty), so the answers agree;
    ``qp`` only provides the configuration and the prediction matrices.
    """
    t0 = time.perf_counter()
    cfg = qp.config
    pr = qp.prediction
    n = pr.horizon_n
    zz = np.asarray(z, dtype=float).reshape(9)
    up = np.asarray(u_prev, dtype=float).reshape(3)
    yr = np.asarray(y_ref, dtype=float).reshape(-1)           # time-major, as (23)
    nn = np.asarray(normals, dtype=float).reshape(-1, 3)
    oo = np.asarray(offsets, dtype=float).reshape(-1)
    F, G, T_N = pr.F, pr.G, pr.T_N
    Fz = F @ zz
    nd = 3 * n
    nv = nd + 7
    P = np.zeros((nv, nv))
    P[:nd, :nd] = 2.0 * (G.T @ G + cfg.rho * np.eye(nd))
    c = np.concatenate([2.0 * G.T @ (Fz - yr), np.full(7, qp.penalty)])
    rmin = np.tile(np.asarray(cfg.r_min_ned, dtype=float), n)
    rmax = np.tile(np.asarray(cfg.r_max_ned, dtype=float), n)
    axis_of = np.tile(np.arange(3), n)
    blocks: list[FloatArray] = []
    rhs: list[FloatArray] = []
    # (30) upper and lower, slack s_hi[a] / s_lo[a]
    S = np.zeros((nd, 7))
    S[np.arange(nd), 3 + axis_of] = -1.0
    blocks.append(np.hstack([G, S]))
    rhs.append(rmax - Fz)
    S = np.zeros((nd, 7))
    S[np.arange(nd), axis_of] = -1.0
    blocks.append(np.hstack([-G, S]))
    rhs.append(-rmin + Fz)
    # (31): -O G dU <= -theta + O F z, one block of N rows per face
    for f in range(nn.shape[0]):
        nf = nn[f]
        O = np.kron(np.eye(n), nf[None, :])                   # (N, 3N)
        S = np.zeros((n, 7))
        a = _aligned_axis(nf.tolist())              # the slack this row shares (as in MpcQp)
        S[:, 6 if a < 0 else (a if nf[a] > 0 else 3 + a)] = -1.0
        blocks.append(np.hstack([-O @ G, S]))
        rhs.append(-np.full(n, oo[f]) + O @ Fz)
    # (33) as two one-sided blocks
    Z = np.zeros((nd, 7))
    blocks.append(np.hstack([T_N, Z]))
    rhs.append(np.tile(qp.u_max - up, n))
    blocks.append(np.hstack([-T_N, Z]))
    rhs.append(-np.tile(qp.u_min - up, n))
    Xi = np.vstack(blocks)
    xi = np.concatenate(rhs)
    xl = np.concatenate([np.full(nd, -np.inf), np.zeros(7)])
    xu = np.full(nv, np.inf)
    s = piqp.DenseSolver()
    s.settings.max_iter = qp._max_iter
    try:
        s.setup(np.asfortranarray(P), c, None, None, np.asfortranarray(Xi), None, xi, xl, xu)
        status = s.solve()
    except (ValueError, RuntimeError):
        return qp._braking(v_ned, None, t0, 1, 0)
    x = np.asarray(s.result.x)
    iters = int(s.result.info.iter)
    if status != piqp.PIQP_SOLVED or not np.all(np.isfinite(x)):
        return qp._braking(v_ned, None, t0, 1, iters)
    dU = x[:nd]
    U = (np.tile(up, n) + T_N @ dU).reshape(n, 3)
    Y = (Fz + G @ dU).reshape(n, 3)
    rows = qp.rows(zz, up, nn, oo)
    viol = qp.violation(rows, Y)
    status_ = SolverStatus.SOFTENED if viol > _SOFT_TOL else SolverStatus.SOLVED
    u0 = np.clip(U[0], qp.u_min, qp.u_max)
    return QpSolution(u0, U, Y, status_, viol, 1, iters, "naive", time.perf_counter() - t0)
