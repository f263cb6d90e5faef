"""The radio link in the in-process Monte Carlo: loss, latency and jitter on the sample path (down,
the vehicle's LOCAL_POSITION_NED to the guidance) and on the command path (up, SET_ATTITUDE_TARGET
to the vehicle), per run and seeded (issue 14 part 1).

The same filter as the SITL's ``--loss`` / ``--latency`` / ``--jitter`` options
(:class:`sitl.faults.DatagramFilter`): each datagram is lost independently with the direction's
probability, delayed by latency + uniform(-jitter, +jitter) ms (clipped at 0), and a flow stays
first-in first-out; here the delays are of simulated time (the SITL's are of wall time, which is
the simulated time at speed-up 1). A lost sample is a guidance step that does not happen (the
vehicle keeps its last command, as ArduCopter holds the last attitude target); a lost command is
one the vehicle never gets. The guidance is told the link's delay as the service measures it with
TIMESYNC (mavguide.service.timesync): the round trip, down latency + up latency (the median of the
jitter's uniform draw is the latency).

Pure apart from the filter's seeded random draws; no clocks, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sitl.faults import DOWN, UP, DatagramFilter, DirectionFaults, FaultConfig

FloatArray = npt.NDArray[np.float64]
SAMPLE, COMMAND = "sample", "command"


@dataclass(frozen=True)
class LinkSettings:
    """The link of every run of a campaign: the same loss, latency and jitter both ways (percent,
    milliseconds of simulated time); the default is a perfect link (and the campaign's old path)."""

    loss_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0

    def __post_init__(self) -> None:
        DirectionFaults(loss_pct=self.loss_pct, latency_ms=self.latency_ms, jitter_ms=self.jitter_ms)

    @property
    def active(self) -> bool:
        return any((self.loss_pct, self.latency_ms, self.jitter_ms))

    @property
    def round_trip_s(self) -> float:
        """What TIMESYNC measures: the latency down plus the latency up (the jitter's median is 0)."""
        return 2.0 * self.latency_ms * 1e-3

    def describe(self) -> str:
        if not self.active:
            return "perfect link"
        return (f"link: loss {self.loss_pct:g} %, latency {self.latency_ms:g} ± {self.jitter_ms:g} ms "
                "both ways")


class RunLink:
    """One run's link: samples go down, commands go up, each through the SITL's filter."""

    def __init__(self, settings: LinkSettings, seed: int) -> None:
        d = DirectionFaults(loss_pct=settings.loss_pct, latency_ms=settings.latency_ms,
                            jitter_ms=settings.jitter_ms)
        self._filter: DatagramFilter[tuple[str, Any]] = DatagramFilter(FaultConfig(up=d, down=d, seed=seed))
        self.samples_lost = 0
        self.commands_lost = 0

    def send_sample(self, t_s: float, p_ned: FloatArray, v_ned: FloatArray) -> None:
        before = self._filter.stats[DOWN].lost
        self._filter.submit(DOWN, SAMPLE, (SAMPLE, (p_ned.copy(), v_ned.copy())), t_s, t_s)
        self.samples_lost += self._filter.stats[DOWN].lost - before

    def send_command(self, t_s: float, command: Any) -> None:
        before = self._filter.stats[UP].lost
        self._filter.submit(UP, COMMAND, (COMMAND, command), t_s, t_s)
        self.commands_lost += self._filter.stats[UP].lost - before

    def due(self, t_s: float) -> list[tuple[str, Any]]:
        """What arrives by ``t_s``, in order: ("sample", (p, v)) at the guidance, ("command", c) at
        the vehicle."""
        return [payload for _, payload in self._filter.release(t_s, t_s)]

    def next_s(self) -> float:
        """When the next datagram arrives (inf: nothing in flight)."""
        t = self._filter.next_release_s()
        return t if math.isfinite(t) else math.inf
