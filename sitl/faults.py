"""Fault injection for the SITL: a faulty radio link and a faulty position estimate.

Pure: no sockets, no clocks, no printing. The caller (``sitl.link``, ``sitl.server``) passes the
wall-clock time and the simulated time in, so everything here is unit-testable.

Two kinds of faults:

* **Datagram faults** (:class:`DatagramFilter`), per direction: ``up`` = to the vehicle (what the
  SITL receives), ``down`` = from the vehicle (what it sends). Every datagram goes through
  :meth:`DatagramFilter.submit` and comes out of :meth:`DatagramFilter.release` when due:

  - *blackout* (simulated-time windows ``[start, start + duration)``, both directions): a datagram
    sent, or due for delivery, inside a window is dropped; nothing outside a window is touched;
  - *loss* (% per direction): each datagram is dropped independently with that probability;
  - *latency and jitter* (ms of WALL time, per direction; latency is a property of the link, not of
    the simulation): the delay is drawn uniformly from [latency - jitter, latency + jitter]
    (clipped at 0). A flow (one direction to or from one peer) stays first-in first-out, like a
    serial telemetry radio: a datagram is never delivered before one submitted earlier on the same
    flow, so jitter alone never reorders;
  - *duplication* (%): a delivered datagram is delivered a second time, with its own delay draw;
  - *reordering* (%): a datagram is held back and delivered just after the next datagram of its
    flow (or ``reorder_hold_max_s`` of wall time later if no other datagram comes).

  Every random draw comes from one ``random.Random(seed)``, so the same seed and the same sequence
  of calls give the same faults.

* **State faults** on simulated time (:class:`FaultConfig` methods, applied by ``sitl.server``):
  a frozen LOCAL_POSITION_NED stream (the message is not sent inside the windows; every other
  message keeps flowing), position jumps (from ``t`` on the REPORTED position is offset by
  (dN, dE, dD) while the true vehicle does not move, like an EKF reset to a glitching GPS; the
  offset persists and jumps add up) and autopilot restarts (see ``sitl.server``).

* **TCP drops** (:class:`TcpDrop`, ``--tcp-drop-at T[,REFUSE_S]``, applied by ``sitl.link``): at
  simulated ``t_s`` the vehicle closes its TCP connection (a cable pulled: the client reads EOF); for
  ``refuse_s`` simulated seconds after it, new connections are refused (the port does not listen),
  then it listens and accepts the next client again (with ``refuse_s`` 0 at once, as ArduPilot's
  SITL accepts the next client of ``--serial0 tcp:0`` when one goes away). UDP is not touched.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Generic, Literal, TypeVar

import numpy as np
import numpy.typing as npt

Direction = Literal["up", "down"]
UP: Direction = "up"  # to the vehicle
DOWN: Direction = "down"  # from the vehicle
DIRECTIONS: tuple[Direction, Direction] = (UP, DOWN)

T = TypeVar("T")


@dataclass(frozen=True)
class Window:
    """A simulated-time interval ``[start_s, start_s + duration_s)``."""

    start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ValueError(f"a fault window must start at a time >= 0 s, not {self.start_s}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"a fault window needs a duration > 0 s, not {self.duration_s}")

    def contains(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True)
class PositionJump:
    """From simulated time ``t_s`` on, the reported position is offset by ``d_ned_m`` (persists)."""

    t_s: float
    d_ned_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_s) and self.t_s >= 0.0):
            raise ValueError(f"a position jump needs a time >= 0 s, not {self.t_s}")
        if len(self.d_ned_m) != 3 or not all(math.isfinite(v) for v in self.d_ned_m):
            raise ValueError(f"a position jump needs three finite offsets (N, E, D), not {self.d_ned_m}")


@dataclass(frozen=True)
class TcpDrop:
    """At simulated ``t_s`` the TCP connection is closed; connections are refused for ``refuse_s``."""

    t_s: float
    refuse_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_s) and self.t_s >= 0.0):
            raise ValueError(f"a TCP drop needs a time >= 0 s, not {self.t_s}")
        if not (math.isfinite(self.refuse_s) and self.refuse_s >= 0.0):
            raise ValueError(f"a TCP drop refuses connections for >= 0 s, not {self.refuse_s}")


@dataclass(frozen=True)
class DirectionFaults:
    """The datagram faults of one direction (percentages 0..100, milliseconds of wall time)."""

    loss_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss_pct", "duplicate_pct", "reorder_pct"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 100.0):
                raise ValueError(f"{name} must be within 0..100, not {v}")
        for name in ("latency_ms", "jitter_ms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 60_000.0):
                raise ValueError(f"{name} must be within 0..60000 ms, not {v}")

    @property
    def active(self) -> bool:
        return any((self.loss_pct, self.latency_ms, self.jitter_ms, self.duplicate_pct, self.reorder_pct))


@dataclass(frozen=True)
class FaultConfig:
    """Every fault of one SITL run (see the module docstring); the default injects nothing."""

    up: DirectionFaults = DirectionFaults()
    down: DirectionFaults = DirectionFaults()
    blackouts: tuple[Window, ...] = ()
    freeze_position: tuple[Window, ...] = ()
    position_jumps: tuple[PositionJump, ...] = ()
    restarts_s: tuple[float, ...] = ()
    tcp_drops: tuple[TcpDrop, ...] = ()
    seed: int = 0
    reorder_hold_max_s: float = 0.5

    @property
    def link_active(self) -> bool:
        """True when datagrams must go through a :class:`DatagramFilter`."""
        return self.up.active or self.down.active or bool(self.blackouts)

    @property
    def active(self) -> bool:
        return self.link_active or bool(
            self.freeze_position or self.position_jumps or self.restarts_s or self.tcp_drops
        )

    def direction(self, d: Direction) -> DirectionFaults:
        return self.up if d == UP else self.down

    def in_blackout(self, t_s: float) -> bool:
        return any(w.contains(t_s) for w in self.blackouts)

    def position_frozen(self, t_s: float) -> bool:
        """True while LOCAL_POSITION_NED must not be sent."""
        return any(w.contains(t_s) for w in self.freeze_position)

    def position_offset_ned(self, t_s: float) -> npt.NDArray[np.float64]:
        """Reported minus true position (m, NED) at simulated time ``t_s``: the sum of past jumps."""
        off = np.zeros(3)
        for j in self.position_jumps:
            if t_s >= j.t_s:
                off += np.asarray(j.d_ned_m, dtype=float)
        return off

    def describe(self) -> str:
        """One line for the SITL's start-up output ('' when nothing is injected)."""
        parts: list[str] = []
        for d in DIRECTIONS:
            f = self.direction(d)
            if f.active:
                parts.append(
                    f"{d}: loss {f.loss_pct:g} %, latency {f.latency_ms:g} ± {f.jitter_ms:g} ms, "
                    f"duplicate {f.duplicate_pct:g} %, reorder {f.reorder_pct:g} %"
                )
        parts += [f"blackout {w.start_s:g} s for {w.duration_s:g} s" for w in self.blackouts]
        parts += [
            f"LOCAL_POSITION_NED frozen {w.start_s:g} s for {w.duration_s:g} s" for w in self.freeze_position
        ]
        parts += [
            f"position jump at {j.t_s:g} s by ({j.d_ned_m[0]:g}, {j.d_ned_m[1]:g}, {j.d_ned_m[2]:g}) m"
            for j in self.position_jumps
        ]
        parts += [f"autopilot restart at {t:g} s" for t in self.restarts_s]
        parts += [
            f"TCP connection dropped at {d.t_s:g} s"
            + (f", refused for {d.refuse_s:g} s" if d.refuse_s else "")
            for d in self.tcp_drops
        ]
        if not parts:
            return ""
        return "SITL faults (seed " + str(self.seed) + "): " + "; ".join(parts)


@dataclass
class DirectionStats:
    """What the filter did to one direction."""

    submitted: int = 0
    lost: int = 0
    blackout_dropped: int = 0
    duplicated: int = 0
    reordered: int = 0  # held back to be delivered after the next datagram of the flow
    delivered: int = 0


@dataclass
class _Entry(Generic[T]):
    release_s: float
    direction: Direction
    payload: T
    held: bool = False  # a reordered datagram waiting for the next one of its flow
    cancelled: bool = False


@dataclass
class _Flow(Generic[T]):
    last_release_s: float = -math.inf
    held: list[_Entry[T]] = field(default_factory=list)


class DatagramFilter(Generic[T]):
    """Loss, latency/jitter, duplication, reordering and blackouts for opaque datagrams ``T``.

    ``submit(direction, flow, payload, now_wall_s, t_sim_s)`` accepts one datagram of a flow (any
    hashable key: e.g. the peer address); ``release(now_wall_s, t_sim_s)`` returns, in delivery
    order, the ``(direction, payload)`` pairs due by ``now_wall_s``; :meth:`next_release_s` says when
    the next one is due (to bound the caller's sleep). ``stats[direction]`` counts what happened.
    """

    def __init__(self, cfg: FaultConfig) -> None:
        self.cfg = cfg
        self.rng = random.Random(cfg.seed)
        self.stats: dict[Direction, DirectionStats] = {d: DirectionStats() for d in DIRECTIONS}
        self._heap: list[tuple[float, int, _Entry[T]]] = []
        self._seq = 0
        self._flows: dict[tuple[Direction, Hashable], _Flow[T]] = {}

    def _push(self, e: _Entry[T]) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (e.release_s, self._seq, e))

    def _delay_s(self, f: DirectionFaults) -> float:
        if f.jitter_ms > 0.0:
            ms = f.latency_ms + self.rng.uniform(-f.jitter_ms, f.jitter_ms)
        else:
            ms = f.latency_ms
        return max(0.0, ms) * 1e-3

    def submit(
        self, direction: Direction, flow: Hashable, payload: T, now_wall_s: float, t_sim_s: float
    ) -> None:
        """Take one datagram (it may be dropped, delayed, duplicated or held back)."""
        st = self.stats[direction]
        st.submitted += 1
        if self.cfg.in_blackout(t_sim_s):
            st.blackout_dropped += 1
            return
        f = self.cfg.direction(direction)
        if f.loss_pct > 0.0 and self.rng.random() * 100.0 < f.loss_pct:
            st.lost += 1
            return
        fl = self._flows.get((direction, flow))
        if fl is None:
            fl = self._flows[(direction, flow)] = _Flow()
        release = max(now_wall_s + self._delay_s(f), fl.last_release_s)
        fl.last_release_s = release
        earlier_held, fl.held = fl.held, []
        if f.reorder_pct > 0.0 and self.rng.random() * 100.0 < f.reorder_pct:
            st.reordered += 1
            e = _Entry(release + self.cfg.reorder_hold_max_s, direction, payload, held=True)
            fl.held.append(e)
            self._push(e)
        else:
            self._push(_Entry(release, direction, payload))
        # a datagram held back earlier now goes right after this one (same time, pushed later)
        for h in earlier_held:
            if not h.cancelled:
                h.cancelled = True
                self._push(_Entry(release, direction, h.payload))
        if f.duplicate_pct > 0.0 and self.rng.random() * 100.0 < f.duplicate_pct:
            st.duplicated += 1
            dup = max(now_wall_s + self._delay_s(f), release)
            fl.last_release_s = dup
            self._push(_Entry(dup, direction, payload))

    def release(self, now_wall_s: float, t_sim_s: float) -> list[tuple[Direction, T]]:
        """The datagrams due by ``now_wall_s``, in delivery order (dropped in a blackout at ``t_sim_s``)."""
        out: list[tuple[Direction, T]] = []
        blackout = self.cfg.in_blackout(t_sim_s) if self._heap else False
        while self._heap and self._heap[0][0] <= now_wall_s:
            _, _, e = heapq.heappop(self._heap)
            if e.cancelled:
                continue
            if e.held:
                e.cancelled = True  # the hold expired: no later datagram overtook it
            st = self.stats[e.direction]
            if blackout:
                st.blackout_dropped += 1
                continue
            st.delivered += 1
            out.append((e.direction, e.payload))
        return out

    def next_release_s(self) -> float:
        """Wall time at which :meth:`release` has something to deliver (inf when the queue is empty)."""
        while self._heap and self._heap[0][2].cancelled:
            heapq.heappop(self._heap)
        return self._heap[0][0] if self._heap else math.inf

    def pending(self) -> int:
        return sum(1 for _, _, e in self._heap if not e.cancelled)
