"""Table 1 parameters: nominal midpoint, uncertainty sampling, hover throttle (hand-derived numbers)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from sitl.params import VehicleParams, nominal_params, params_for_seed, sample_params

# Table 1 of the paper, typed in again here (not imported) so the test checks the module against it.
J_MIN = np.array([[0.013, -0.007, -0.007], [-0.007, 0.013, -0.007], [-0.007, -0.007, 0.023]])
J_MAX = np.array([[0.027, 0.007, 0.007], [0.007, 0.027, 0.007], [0.007, 0.007, 0.037]])


def test_nominal_is_the_midpoint_of_table_1() -> None:
    p = nominal_params()
    assert p.mass_kg == 1.0
    assert p.arm_m == 0.2
    assert p.motor_tau_s == 0.01
    np.testing.assert_allclose(p.J_kgm2, np.diag([0.020, 0.020, 0.030]), atol=1e-15)
    assert p.kf == pytest.approx(3.13e-5, rel=1e-12)
    assert p.kt == pytest.approx(7.5e-7, rel=1e-12)
    assert p.omega_max_radps == pytest.approx(10000 * 2 * math.pi / 60)  # 10000 rpm
    assert p.gravity_mps2 == 9.81


def test_full_throttle_is_two_and_a_half_weights_and_nominal_hovers_at_0_4() -> None:
    p = nominal_params()
    assert p.full_throttle_thrust_n == pytest.approx(2.5 * 1.0 * 9.81)
    assert p.hover_throttle == pytest.approx(0.4, abs=1e-12)


def test_drawn_kf_moves_the_true_hover_throttle() -> None:
    # The ESC maps throttle to rotor speed with the nominal k_f = 3.13e-5; with a true k_f of
    # 2.5e-5 every demanded newton gives 2.5 / 3.13 N, so hover needs 0.4 * 3.13 / 2.5 = 0.5008.
    p = dataclasses.replace(nominal_params(), kf=2.5e-5)
    assert p.hover_throttle == pytest.approx(0.5008, abs=1e-12)
    strong = dataclasses.replace(nominal_params(), kf=4.0e-5)
    assert strong.hover_throttle == pytest.approx(0.4 * 3.13 / 4.0, abs=1e-12)


def test_sampled_inertia_is_symmetric_positive_definite_and_within_table_1() -> None:
    rng = np.random.default_rng(12345)
    draws = [sample_params(rng) for _ in range(2000)]
    Js = np.stack([d.J_kgm2 for d in draws])
    assert np.all(Js >= J_MIN - 1e-15) and np.all(Js <= J_MAX + 1e-15)
    np.testing.assert_array_equal(Js, np.transpose(Js, (0, 2, 1)))
    assert np.all(np.linalg.eigvalsh(Js)[:, 0] > 0.0)
    kf = np.array([d.kf for d in draws])
    kt = np.array([d.kt for d in draws])
    assert kf.min() >= 2.09e-5 and kf.max() <= 4.17e-5
    assert kt.min() >= 5.0e-7 and kt.max() <= 10.0e-7
    # Uniform draws: the means are near the midpoints (std of a mean of 2000 uniforms: 0.65 % of range).
    assert kf.mean() == pytest.approx(3.13e-5, abs=0.03 * 2.08e-5)
    assert kt.mean() == pytest.approx(7.5e-7, abs=0.03 * 5e-7)
    # Off-diagonal entries really vary over both signs (the full matrix is drawn, not just a diagonal).
    assert Js[:, 0, 1].min() < -0.005 and Js[:, 0, 1].max() > 0.005


def test_every_inertia_in_table_1s_box_is_positive_definite() -> None:
    # The smallest eigenvalue is a concave function of the symmetric matrix (a minimum of linear
    # functions x'Jx), so over the box its minimum is at one of the 2^6 vertices: check them all.
    idx = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    smallest = math.inf
    for corner in itertools.product((J_MIN, J_MAX), repeat=6):
        J = np.empty((3, 3))
        for (i, j), bound in zip(idx, corner, strict=True):
            J[i, j] = J[j, i] = bound[i, j]
        smallest = min(smallest, np.linalg.eigvalsh(J)[0])
    assert smallest > 0.0014  # (J_min itself: 0.00145 kg m^2), so the redraw never actually fires


class _ScriptedRng:
    """Stands in for a Generator: returns scripted uniform draws, to exercise the redraw loop."""

    def __init__(self, draws: list[np.ndarray]) -> None:
        self.draws = draws
        self.calls = 0

    def uniform(self, lo: object, hi: object) -> np.ndarray:
        self.calls += 1
        return self.draws.pop(0)


def test_a_non_positive_definite_draw_is_redrawn() -> None:
    indefinite = np.array([0.013, 0.013, 0.013, 0.02, 0.0, 0.0])  # J11 J22 J33 J12 J13 J23: eig < 0
    good = np.array([0.02, 0.021, 0.03, 0.001, -0.002, 0.003])
    rng = _ScriptedRng([indefinite, good, np.array(3.0e-5), np.array(6.0e-7)])
    p = sample_params(rng)  # type: ignore[arg-type]
    assert rng.calls == 4
    np.testing.assert_array_equal(p.J_kgm2, [[0.02, 0.001, -0.002], [0.001, 0.021, 0.003],
                                             [-0.002, 0.003, 0.03]])
    assert (p.kf, p.kt) == (3.0e-5, 6.0e-7)


def test_same_seed_same_vehicle_and_different_seeds_differ() -> None:
    assert params_for_seed(3) == params_for_seed(3)
    assert params_for_seed(3) != params_for_seed(4)
    assert hash(params_for_seed(3)) == hash(params_for_seed(3))


def test_invalid_parameters_are_refused_with_a_message() -> None:
    with pytest.raises(ValueError, match="mass_kg"):
        VehicleParams(mass_kg=0.0)
    with pytest.raises(ValueError, match="positive definite"):
        VehicleParams(J_kgm2=np.diag([0.02, -0.02, 0.03]))
    with pytest.raises(ValueError, match="drag"):
        VehicleParams(drag_n_per_mps=-1.0)
