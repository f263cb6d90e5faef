"""The prediction (27) equals stepping the incremental model (10)-(11) by hand."""

from __future__ import annotations

import numpy as np

from mavguide.guidance.model import (
    Prediction,
    augmented_state,
    design_model,
    incremental_model,
    prediction_matrices,
)


def test_design_model_is_exact_constant_acceleration_kinematics() -> None:
    t = 0.1
    A, B, C = design_model(t)
    p, v, u = np.array([1.0, -2.0, 3.0]), np.array([0.5, 0.0, -1.0]), np.array([0.2, -0.3, 9.81])
    x1 = A @ np.concatenate([p, v]) + B @ u
    # p + v t + u t^2 / 2 and v + u t, by hand
    np.testing.assert_allclose(x1[:3], p + v * t + 0.5 * u * t * t, atol=1e-12)
    np.testing.assert_allclose(x1[3:], v + u * t, atol=1e-12)
    np.testing.assert_allclose(C @ x1, x1[:3])


def test_incremental_model_tracks_the_plain_model() -> None:
    t = 0.2
    A, B, _ = design_model(t)
    At, Bt, Ct = incremental_model(t)
    rng = np.random.default_rng(1)
    x_prev, u_prev = rng.normal(size=6), rng.normal(size=3)
    x = A @ x_prev + B @ u_prev
    z = augmented_state(x, x_prev)
    for _ in range(5):
        u = rng.normal(size=3)
        x_next = A @ x + B @ u
        z = At @ z + Bt @ (u - u_prev)
        np.testing.assert_allclose(z[:6], x_next - x, atol=1e-12)
        np.testing.assert_allclose(Ct @ z, x_next[:3], atol=1e-12)
        x, u_prev = x_next, u


def test_prediction_equals_stepping_by_hand() -> None:
    t, n = 0.1, 20
    F, G = prediction_matrices(t, n)
    assert F.shape == (3 * n, 9) and G.shape == (3 * n, 3 * n)
    At, Bt, Ct = incremental_model(t)
    rng = np.random.default_rng(7)
    z0 = rng.normal(size=9)
    dU = rng.normal(size=3 * n)
    z = z0.copy()
    ys = []
    for i in range(n):
        z = At @ z + Bt @ dU[3 * i : 3 * i + 3]
        ys.append(Ct @ z)
    np.testing.assert_allclose(F @ z0 + G @ dU, np.concatenate(ys), atol=1e-10)


def test_accumulation_and_axis_split() -> None:
    t, n = 0.1, 6
    pr = Prediction.build(t, n)
    rng = np.random.default_rng(3)
    dU = rng.normal(size=3 * n)
    u_prev = rng.normal(size=3)
    U = np.tile(u_prev, n) + pr.T_N @ dU
    np.testing.assert_allclose(U.reshape(n, 3), u_prev + np.cumsum(dU.reshape(n, 3), axis=0), atol=1e-12)
    np.testing.assert_allclose(pr.G, np.kron(pr.G1, np.eye(3)))
    np.testing.assert_allclose(pr.T_N, np.kron(pr.T1, np.eye(3)))
    z = rng.normal(size=9)
    np.testing.assert_allclose(pr.free_response_axes(z).reshape(-1), pr.F @ z, atol=1e-12)
