"""Disturbance: wind plus the paper's held Gaussian force, seeded and batch-consistent."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.world import Disturbance


def test_wind_only_is_the_constant_force() -> None:
    d = Disturbance([1, 2], wind_force_ned=(0.5, -0.25, 0.0), gusts=False)
    for t in (0.0, 0.37, 12.0):
        np.testing.assert_array_equal(d.force_ned(t), [[0.5, -0.25, 0.0], [0.5, -0.25, 0.0]])


def test_gusts_have_the_papers_statistics() -> None:
    d = Disturbance(list(range(50)))
    samples = np.concatenate([d.gust_ned(0.1 * k + 0.05) for k in range(200)])  # 10 000 draws
    # N(0, diag(0.1^2, 0.1^2, 0.07^2)): std of the sample mean 0.001, of the sample std ~0.0007
    np.testing.assert_allclose(samples.mean(axis=0), 0.0, atol=0.005)
    np.testing.assert_allclose(samples.std(axis=0), [0.10, 0.10, 0.07], rtol=0.04)
    # components and vehicles uncorrelated
    assert abs(np.corrcoef(samples.T)[0, 1]) < 0.05


def test_gust_is_held_for_one_period_and_then_redrawn() -> None:
    d = Disturbance.single(5, wind_force_ned=(1.0, 0.0, 0.0))
    a = d.force_ned(0.0)
    np.testing.assert_array_equal(d.force_ned(0.002), a)
    np.testing.assert_array_equal(d.force_ned(0.098), a)
    assert not np.array_equal(d.force_ned(0.1), a)
    assert np.allclose(d.force_ned(0.0) - d.gust_ned(0.0), [[1.0, 0.0, 0.0]])


def test_same_seed_same_forces_in_a_batch_or_alone_in_any_call_order() -> None:
    batch = Disturbance([11, 22, 33])
    alone = Disturbance.single(22)
    times = [0.0, 0.5, 7.3, 20.0, 0.2]  # out of order, and past the internal block size
    for t in times:
        np.testing.assert_array_equal(batch.force_ned(t)[1], alone.force_ned(t)[0])
    fresh = Disturbance([11, 22, 33])
    np.testing.assert_array_equal(fresh.force_ned(0.2), batch.force_ned(0.2))
    assert not np.array_equal(batch.force_ned(1.0)[0], batch.force_ned(1.0)[2])


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="seed"):
        Disturbance([])
    with pytest.raises(ValueError, match="wind_force_ned"):
        Disturbance([1], wind_force_ned=(1.0, 2.0))
    with pytest.raises(ValueError, match="period_s"):
        Disturbance([1], period_s=0.0)
    with pytest.raises(ValueError, match="t_s"):
        Disturbance([1]).force_ned(-1.0)
