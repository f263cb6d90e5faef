"""Failsafe monitors: plain classes over numbers (no I/O), driven by the service's loop.

Times are wall seconds from ``time.monotonic()``; bounds are given in vehicle seconds and divided by
``time_scale`` (the SITL's speedup), so a sped-up simulation keeps the same vehicle-side behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavguide.guidance.types import SolverStatus


@dataclass
class StaleWatch:
    """Position stale when no new sample arrived for ``bound_s`` vehicle seconds."""

    bound_s: float
    time_scale: float = 1.0
    last_wall_s: float | None = None

    def feed(self, now_wall_s: float) -> None:
        self.last_wall_s = now_wall_s

    def reset(self) -> None:
        self.last_wall_s = None

    def age_s(self, now_wall_s: float) -> float:
        """Vehicle seconds since the last sample (0 before the first one)."""
        if self.last_wall_s is None:
            return 0.0
        return (now_wall_s - self.last_wall_s) * self.time_scale

    def stale(self, now_wall_s: float) -> bool:
        return self.last_wall_s is not None and self.age_s(now_wall_s) > self.bound_s


@dataclass
class SolverWatch:
    """Counts consecutive braking fallbacks of the core; trips at ``max_failures``."""

    max_failures: int
    consecutive: int = 0
    total: int = 0

    def record(self, status: SolverStatus) -> bool:
        if status == SolverStatus.BRAKING:
            self.consecutive += 1
            self.total += 1
        else:
            self.consecutive = 0
        return self.consecutive >= self.max_failures


@dataclass
class HeartbeatWatch:
    """Link lost when no vehicle heartbeat for ``timeout_s`` vehicle seconds (1 Hz nominal)."""

    timeout_s: float
    time_scale: float = 1.0

    def lost(self, last_heartbeat_wall_s: float, now_wall_s: float) -> bool:
        if last_heartbeat_wall_s < 0:
            return False
        # heartbeats come at 1 Hz of wall time on a real vehicle and of vehicle time in a SITL,
        # so the scaled bound is never shorter than two wall seconds
        return now_wall_s - last_heartbeat_wall_s > max(self.timeout_s / self.time_scale, 2.0)
