"""Delay-aware guidance: the state predicted forward to when the command will act (beyond the paper).

The paper's MPC (28)-(35) takes the sample x_k as the state at which its first input u_k starts to
act. Over a radio link and through an autopilot that is not so: the sample is already old when it
arrives (the downlink's latency), the command takes the uplink's latency to arrive, and the
autopilot adds its own dead time. Over that whole delay ``tau`` the vehicle goes on under the
commands already sent, which the MPC's model does not know: at 3 m/s a 0.1 s delay is 0.3 m of
travel the model places behind the vehicle, and the braking in front of an obstacle starts that much
late (``tests/sitl/test_montecarlo.py`` and docs/guidance.md measure it).

:class:`DelayPredictor` is the classical remedy for a known input delay (a Smith predictor on the
design model): with the commands in flight remembered, the state at the time ``t_k + tau`` when
u_k will act is the sample propagated through those commands on the model of (7)-(8),

    x_hat(t_k + tau) = Phi(tau) x_k + sum over the in-flight u_i of their share of [t_k, t_k + tau],

here the double integrator p'' = u of the design model (u = F/m + g, zero at hover). The MPC then
solves from x_hat as the paper solves from x_k: its prediction (10)-(12) starts where the vehicle
will be when u_k acts, with every command already sent in it; for a delay known in advance this is
the same as augmenting the model (10) with the delay's states, without changing the QP's size.

Timing is in samples, as the rest of the core (no clock): step k's command acts from k T + tau;
``tau`` may change from step to step (the service measures the link). Pure, no I/O.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

MAX_DELAY_S = 1.0
"""Delays above this are clipped (and a caller should not fly on them: a 1 s old state is stale)."""


class DelayPredictor:
    """Remembers the commands sent and predicts (p, v) forward by the delay ``tau`` (s).

    Call :meth:`predict` with each sample (before the MPC step), then :meth:`record` with the command
    the step sends. ``tau <= 0`` returns the sample unchanged (the paper's behaviour). A sample's
    time ``t_s`` (the vehicle's clock: time_boot_ms / 1000) places it when samples are lost or late;
    without one, sample k is at k T. Time going back (a restarted vehicle) forgets the commands."""

    def __init__(self, sample_time_s: float) -> None:
        if not sample_time_s > 0.0:
            raise ValueError(f"sample_time_s must be > 0, got {sample_time_s}")
        self.T = float(sample_time_s)
        self._k = 0                                   # samples seen (the clock without t_s)
        self._t = 0.0                                 # the current sample's time
        # (t_act, u): a command acting from t_act = its sample's time + that sample's tau
        self._sent: deque[tuple[float, FloatArray]] = deque(maxlen=int(MAX_DELAY_S / self.T) + 3)
        self._tau = 0.0
        self.last_tau_s = 0.0

    def reset(self) -> None:
        """Forget the commands in flight (a new start: nothing acts but what the vehicle does)."""
        self._sent.clear()

    def predict(self, p_ned: npt.ArrayLike, v_ned: npt.ArrayLike, tau_s: float,
                t_s: float | None = None) -> tuple[FloatArray, FloatArray]:
        """(p, v) at ``t + tau`` from the sample (p, v) at t and the commands in flight.

        Before the first recorded command the vehicle's acceleration is taken as 0 (hover)."""
        p = np.array(p_ned, dtype=float).reshape(3)
        v = np.array(v_ned, dtype=float).reshape(3)
        t0 = self._k * self.T if t_s is None or not math.isfinite(float(t_s)) else float(t_s)
        if t0 < self._t:
            self.reset()
        self._t = t0
        tau = min(max(float(tau_s), 0.0), MAX_DELAY_S) if math.isfinite(float(tau_s)) else 0.0
        self._tau = tau
        self.last_tau_s = tau
        if tau <= 0.0:
            return p, v
        t1 = t0 + tau
        # the piecewise-constant acceleration over [t0, t1]: each sent command from its start on
        starts = sorted(self._sent, key=lambda s: s[0])
        acting = np.zeros(3)
        for t_start, u in starts:
            if t_start <= t0:
                acting = u
        t = t0
        for t_start, u in starts:
            if t_start <= t0:
                continue
            if t_start >= t1:
                break
            p, v = _integrate(p, v, acting, t_start - t)
            t, acting = t_start, u
        return _integrate(p, v, acting, t1 - t)

    def record(self, u_ned: npt.ArrayLike) -> None:
        """The command this sample sends (it acts from the sample's time + tau); then the next sample."""
        u = np.array(u_ned, dtype=float).reshape(3)
        if np.all(np.isfinite(u)):
            self._sent.append((self._t + self._tau, u))
        self._k += 1


def _integrate(p: FloatArray, v: FloatArray, a: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """The double integrator over ``dt`` at constant acceleration ``a`` (exact)."""
    if dt <= 0.0:
        return p, v
    return p + v * dt + 0.5 * a * dt * dt, v + a * dt
