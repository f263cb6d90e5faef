"""The link's delay, measured with TIMESYNC, for the delay-aware guidance (``delay_compensation``).

The service sends TIMESYNC (tc1 = 0, ts1 = its own clock in ns) once a second; ArduPilot (and our
SITL) answers every such request at once with tc1 = its clock and ts1 echoed
(``GCS_MAVLINK::handle_timesync``). The round trip of an answer is the link's latency both ways:
the sample's age when it arrives (the downlink) plus the command's travel (the uplink), to within
the radio's asymmetry, which is what :meth:`Guidance.step`'s ``link_delay_s`` asks for. The median of
the last :data:`KEEP` round trips resists a single late answer; answers older than
:data:`MAX_RTT_S` are not round trips of a live link and are ignored.

Pure: the caller passes its clock in. Wall seconds in, vehicle seconds out (``time_scale``: a sped-up
SITL lives ``time_scale`` vehicle seconds per wall second).
"""

from __future__ import annotations

from collections import deque
from statistics import median

KEEP = 8
MAX_RTT_S = 2.0


class LinkDelay:
    """Round trips of TIMESYNC requests; :meth:`delay_s` is the link's delay in vehicle seconds."""

    def __init__(self, time_scale: float = 1.0) -> None:
        self.time_scale = float(time_scale)
        self._pending: dict[int, int] = {}       # ts1 sent -> the same (answers are matched by it)
        self._rtts: deque[float] = deque(maxlen=KEEP)

    def request(self, now_ns: int) -> int:
        """The ts1 of a new request sent at ``now_ns``."""
        ts1 = int(now_ns)
        self._pending[ts1] = ts1
        for old in [t for t in self._pending if now_ns - t > MAX_RTT_S * 1e9]:
            del self._pending[old]
        return ts1

    def answer(self, tc1: int, ts1: int, now_ns: int) -> bool:
        """A TIMESYNC from the vehicle; True if it answered one of our requests."""
        if int(tc1) == 0 or int(ts1) not in self._pending:
            return False
        del self._pending[int(ts1)]
        rtt = (int(now_ns) - int(ts1)) / 1e9
        if 0.0 <= rtt <= MAX_RTT_S:
            self._rtts.append(rtt)
            return True
        return False

    @property
    def rtt_s(self) -> float | None:
        """The median round trip, wall seconds (None before the first answer)."""
        return median(self._rtts) if self._rtts else None

    def delay_s(self) -> float:
        """The link's delay from a sample's measurement to its command's arrival, vehicle seconds
        (0 before the first answer: the guidance then flies from the sample, as without it)."""
        rtt = self.rtt_s
        return 0.0 if rtt is None else rtt * self.time_scale
