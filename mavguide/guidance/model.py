"""Design model (6)-(11) and the prediction matrices (27), (32) of the paper's MPC.

State x = [r; v] (NED position and velocity), output y = r, input u = F/m + g (7). The incremental
augmented state is z = [dx; y] with dx = x_k - x_{k-1} (9 entries). Stacked vectors are ordered by
time step, then axis: ``Y = [y_{k+1}; y_{k+2}; ...]`` with ``y = (n, e, d)``.

The dynamics are the same double integrator on every axis, so every stacked matrix is the Kronecker
product of a per-axis matrix with I_3 (see :class:`Prediction`); the QP uses that to split into
three independent per-axis problems when all constraints are axis-aligned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


def design_model(sample_time_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(8)-(9): x_{k+1} = A x_k + B u_k, y_k = C x_k for the double integrator (6) sampled at T."""
    t = float(sample_time_s)
    i3, z3 = np.eye(3), np.zeros((3, 3))
    A = np.block([[i3, t * i3], [z3, i3]])
    B = np.vstack([0.5 * t * t * i3, t * i3])
    C = np.hstack([i3, z3])
    return A, B, C


def incremental_model(sample_time_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(10)-(11): z_{k+1} = At z_k + Bt du_k, y_{k+1} = Ct z_{k+1}, with z = [dx; y] (9 x 1).

    At = [[A, 0], [C A, I]], Bt = [B; C B], Ct = [0, I].
    """
    A, B, C = design_model(sample_time_s)
    At = np.block([[A, np.zeros((6, 3))], [C @ A, np.eye(3)]])
    Bt = np.vstack([B, C @ B])
    Ct = np.hstack([np.zeros((3, 6)), np.eye(3)])
    return At, Bt, Ct


def prediction_matrices(sample_time_s: float, horizon_n: int) -> tuple[FloatArray, FloatArray]:
    """(27): Y_k = F z_k + G dU_k, with F (3N x 9) and G (3N x 3N, block lower triangular)."""
    At, Bt, Ct = incremental_model(sample_time_s)
    n = int(horizon_n)
    F = np.zeros((3 * n, 9))
    G = np.zeros((3 * n, 3 * n))
    power = np.eye(9)  # At^(i)
    markov: list[FloatArray] = []  # Ct At^i Bt
    for i in range(n):
        markov.append(Ct @ power @ Bt)
        power = power @ At
        F[3 * i : 3 * i + 3] = Ct @ power
    for i in range(n):
        for j in range(i + 1):
            G[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] = markov[i - j]
    return F, G


def accumulation_matrix(horizon_n: int) -> FloatArray:
    """(32): U_k = [u_{k-1}]_N + T_N dU_k, T_N block lower triangular with I_3 blocks."""
    n = int(horizon_n)
    return np.kron(np.tril(np.ones((n, n))), np.eye(3)).astype(np.float64)


def augmented_state(x_ned: npt.ArrayLike, x_prev_ned: npt.ArrayLike | None) -> FloatArray:
    """z_k = [x_k - x_{k-1}; y_k] from the 6-state x = [p; v]; dx = 0 when there is no previous x."""
    x = np.asarray(x_ned, dtype=float).reshape(6)
    dx = np.zeros(6) if x_prev_ned is None else x - np.asarray(x_prev_ned, dtype=float).reshape(6)
    return np.concatenate([dx, x[:3]])


@dataclass(frozen=True)
class Prediction:
    """All constant matrices of the MPC for one (T, N), full and per axis.

    Full: F (3N x 9), G (3N x 3N), T_N (3N x 3N). Per axis (the same for n, e and d): with
    z_a = [dp_a, dv_a, y_a], Y_a = F1 z_a + G1 dU_a and U_a = u_{k-1,a} + T1 dU_a, so that
    ``G = kron(G1, I3)``, ``T_N = kron(T1, I3)`` and ``F[3i+a, [a, 3+a, 6+a]] = F1[i]``.
    """

    sample_time_s: float
    horizon_n: int
    F: FloatArray
    G: FloatArray
    T_N: FloatArray
    F1: FloatArray  # (N, 3) acting on (dp_a, dv_a, y_a)
    G1: FloatArray  # (N, N)
    T1: FloatArray  # (N, N)

    @classmethod
    def build(cls, sample_time_s: float, horizon_n: int) -> Prediction:
        F, G = prediction_matrices(sample_time_s, horizon_n)
        T_N = accumulation_matrix(horizon_n)
        F1 = F[0::3][:, [0, 3, 6]].copy()
        G1 = G[0::3, 0::3].copy()
        T1 = T_N[0::3, 0::3].copy()
        return cls(
            float(sample_time_s), int(horizon_n), _frozen(F), _frozen(G), _frozen(T_N),
            _frozen(F1), _frozen(G1), _frozen(T1),
        )

    def free_response_axes(self, z: FloatArray) -> FloatArray:
        """F z as an (N, 3) array (row i = predicted y_{k+i+1} with dU = 0)."""
        zz = np.asarray(z, dtype=float).reshape(3, 3)  # rows: dp, dv, y; columns: axes
        return self.F1 @ zz
