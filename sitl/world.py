"""The world around the vehicles: external forces (wind and the paper's random disturbance).

Pure and seeded: the same seeds give the same forces at the same simulated times, however often and
in whatever batch they are asked for. The ground (D = 0) is part of :mod:`sitl.physics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# The paper's disturbance F_G^d ~ N(0, diag(0.10^2, 0.10^2, 0.07^2)) N (Section 4.2). Its Z-up
# ground frame maps to NED by flipping Z, which leaves a zero-mean normal law with these
# standard deviations unchanged.
PAPER_SIGMA_N = (0.10, 0.10, 0.07)
# How long one draw is held. The paper does not say; 0.1 s is its MPC sample time T (a Simulink
# random source with that sample time). White noise redrawn at the 500 Hz physics rate would
# average out to almost nothing over the vehicle's time constants; a draw held for T acts on it.
DEFAULT_PERIOD_S = 0.1
# Stream key mixed into each vehicle seed, so that a vehicle's disturbance draws are independent of
# the parameter draws of sitl.params.params_for_seed(seed), which uses default_rng(seed).
_STREAM = 0x57D15
_BLOCK = 64  # draws generated at once per vehicle


class Disturbance:
    """External force on n vehicles: a constant wind force plus a held Gaussian force.

    f_ext(t) = wind_force_ned + G_k, k = floor(t / period_s), G_k ~ N(0, diag(sigma_n^2)) drawn
    independently per vehicle and per period from that vehicle's own generator
    ``np.random.default_rng([seed, 0x57D15])`` (zero-order hold: redrawn every period_s of
    simulated time, 10 Hz by default). ``seeds``: one int per vehicle (their number is n), so vehicle
    k of a batch sees exactly the forces a single-vehicle Disturbance with seeds=[seeds[k]] sees.
    ``wind_force_ned``: (3,) for all or (n, 3), N. ``gusts=False``: the wind force only.
    """

    def __init__(self, seeds: Sequence[int], wind_force_ned: npt.ArrayLike = (0.0, 0.0, 0.0),
                 gusts: bool = True, sigma_n: npt.ArrayLike = PAPER_SIGMA_N,
                 period_s: float = DEFAULT_PERIOD_S) -> None:
        self.seeds = tuple(int(s) for s in seeds)
        if not self.seeds:
            raise ValueError("Disturbance needs at least one seed (one per vehicle)")
        n = len(self.seeds)
        self.n = n
        wind = np.asarray(wind_force_ned, dtype=float)
        if wind.shape == (3,):
            wind = np.broadcast_to(wind, (n, 3))
        if wind.shape != (n, 3) or not np.all(np.isfinite(wind)):
            raise ValueError(f"wind_force_ned must be 3 finite numbers or ({n}, 3), got shape {wind.shape}")
        self.wind_force_ned = np.array(wind)
        sigma = np.asarray(sigma_n, dtype=float)
        if sigma.shape != (3,) or not np.all(np.isfinite(sigma)) or np.any(sigma < 0.0):
            raise ValueError(f"sigma_n must be 3 numbers >= 0, got {sigma_n!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.sigma_n = sigma
        self.period_s = float(period_s)
        self.gusts = bool(gusts) and bool(np.any(sigma > 0.0))
        self._rngs = [np.random.default_rng([s, _STREAM]) for s in self.seeds]
        self._blocks: list[FloatArray] = []  # (n, _BLOCK, 3) standard normals, from _first_block on
        self._first_block = 0

    @classmethod
    def single(cls, seed: int, **kwargs: object) -> Disturbance:
        """One vehicle's disturbance (n = 1)."""
        return cls([seed], **kwargs)  # type: ignore[arg-type]

    def _draws(self, k: int) -> FloatArray:
        """(n, 3) standard normals of period k. Blocks are generated in order and old ones dropped
        (a long real-time run keeps constant memory); asking for a dropped period regenerates."""
        b, i = divmod(k, _BLOCK)
        if b < self._first_block:
            self._rngs = [np.random.default_rng([s, _STREAM]) for s in self.seeds]
            self._blocks, self._first_block = [], 0
        while self._first_block + len(self._blocks) <= b:
            self._blocks.append(np.stack([rng.standard_normal((_BLOCK, 3)) for rng in self._rngs]))
            if len(self._blocks) > 2:
                self._blocks.pop(0)
                self._first_block += 1
        return self._blocks[b - self._first_block][:, i, :]

    def gust_ned(self, t_s: float) -> FloatArray:
        """(n, 3) the Gaussian part at simulated time t_s (>= 0), N; zeros without gusts."""
        if not self.gusts:
            return np.zeros((self.n, 3))
        if not (t_s >= 0.0 and math.isfinite(t_s)):
            raise ValueError(f"t_s must be a finite time >= 0, got {t_s!r}")
        k = math.floor(t_s / self.period_s + 1e-9)
        return self._draws(k) * self.sigma_n

    def force_ned(self, t_s: float) -> FloatArray:
        """(n, 3) total external force at simulated time t_s, N (pass it to QuadBatch.step)."""
        if not self.gusts:
            return self.wind_force_ned.copy()
        return self.wind_force_ned + self.gust_ned(t_s)
