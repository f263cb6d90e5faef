"""Failsafe monitors: plain classes over numbers (no I/O), driven by the service's loop.

Times are wall seconds from ``time.monotonic()``; bounds are given in vehicle seconds and divided by
``time_scale`` (the SITL's speedup), so a sped-up simulation keeps the same vehicle-side behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavguide.guidance.types import SolverStatus


@dataclass
class StaleWatch:
    """Position stale when no new sample arrived for ``bound_s`` vehicle seconds.

    Two clocks: the vehicle's own (other messages' ``time_boot_ms`` running on past the last
    position sample: exact whatever the simulation speed) and, for a link gone silent, the wall
    clock: ``bound_s`` wall seconds (``bound_s / time_scale`` when the vehicle runs slower than real
    time). A sped-up SITL that stalls on a loaded machine is indistinguishable from a silent link, so
    the wall bound is never shortened by the speed-up.
    """

    bound_s: float
    time_scale: float = 1.0
    last_wall_s: float | None = None
    last_sample_ms: int | None = None
    clock_ms: int | None = None

    def feed(self, now_wall_s: float, time_boot_ms: int | None = None) -> None:
        self.last_wall_s = now_wall_s
        if time_boot_ms is not None:
            self.last_sample_ms = time_boot_ms
            self.clock_ms = time_boot_ms if self.clock_ms is None else max(self.clock_ms, time_boot_ms)

    def tick(self, time_boot_ms: int) -> None:
        """The vehicle's clock seen on any other message (of the current boot: the tracker decides
        restarts, and the service calls :meth:`new_boot` then)."""
        self.clock_ms = time_boot_ms if self.clock_ms is None else max(self.clock_ms, time_boot_ms)

    def new_boot(self) -> None:
        """The vehicle restarted: its old clock means nothing for the new boot's samples."""
        self.clock_ms = self.last_sample_ms = None

    def reset(self) -> None:
        self.last_wall_s = None
        self.last_sample_ms = None
        self.clock_ms = None

    def vehicle_age_s(self) -> float:
        if self.last_sample_ms is None or self.clock_ms is None:
            return 0.0
        return (self.clock_ms - self.last_sample_ms) / 1000.0

    def age_s(self, now_wall_s: float) -> float:
        """Vehicle seconds since the last sample (0 before the first one)."""
        if self.last_wall_s is None:
            return 0.0
        return max((now_wall_s - self.last_wall_s) * self.time_scale, self.vehicle_age_s())

    def stale(self, now_wall_s: float) -> bool:
        if self.last_wall_s is None:
            return False
        wall_bound = max(self.bound_s / self.time_scale, self.bound_s)
        return self.vehicle_age_s() > self.bound_s or now_wall_s - self.last_wall_s > wall_bound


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
    """Link lost when nothing from the vehicle for ``timeout_s`` vehicle seconds.

    The caller passes the wall time of the last heartbeat or, once heartbeats have been seen, of
    the last message of any kind: a lossy radio loses heartbeats (1 Hz) while the position stream
    still flows, and a stale position is :class:`StaleWatch`'s business."""

    timeout_s: float
    time_scale: float = 1.0

    def lost(self, last_heard_wall_s: float, now_wall_s: float) -> bool:
        if last_heard_wall_s < 0:
            return False
        # heartbeats come at 1 Hz of wall time on a real vehicle and of vehicle time in a SITL,
        # so the scaled bound is never shorter than two wall seconds
        return now_wall_s - last_heard_wall_s > max(self.timeout_s / self.time_scale, 2.0)
