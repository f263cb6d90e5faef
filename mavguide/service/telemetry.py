"""What the ground station sees of the guidance: NAMED_VALUE_FLOAT at a low rate.

Mission Planner turns each NAMED_VALUE_FLOAT name into a field ``MAV_<NAME>`` of the vehicle's state
(shown in its Status tab, selectable for the Quick tab and the tuning graph), QGroundControl shows
them in its MAVLink Inspector, and MAVProxy can ``graph`` them. They are sent with the service's own
system and component ids (``link.system_id`` / ``link.component_id``). The values, by their config
key and default name (a name is at most 10 characters on the wire):

=============  ============  ===================================================================
key            default name  value
=============  ============  ===================================================================
waypoint       MG_WP         the waypoint being flown to, 1-based (the planned list, detours in)
wp_dist        MG_WPDIST     distance to it, m
clearance      MG_CLEAR      distance to the closest obstacle, m (margin included; -1: no obstacle)
avoiding       MG_AVOID      1 while an obstacle is perceived (its constraints are in the QP), else 0
solve_ms       MG_SOLVEMS    the guidance step's solve time, ms
status         MG_STATUS     how the command was obtained: :data:`STATUS_CODES`
phase          MG_PHASE      the service's phase: :data:`PHASE_CODES`
=============  ============  ===================================================================

MISSION_CURRENT is not sent: ground stations take it from the autopilot component, which sends its
own (of the mission it stores); a second source would make their display jump between the two.
Progress also goes out as STATUSTEXT ("mavguide: waypoint 2/4 reached"), which every ground station
shows.

Pure except for :class:`TelemetrySender`'s ``send`` callable: no I/O, clocks or logging here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mavguide.guidance.obstacles import distance
from mavguide.guidance.polytope import Polytope
from mavguide.guidance.types import Command, SolverStatus

FloatArray = npt.NDArray[np.float64]

DEFAULT_NAMES: dict[str, str] = {
    "waypoint": "MG_WP",
    "wp_dist": "MG_WPDIST",
    "clearance": "MG_CLEAR",
    "avoiding": "MG_AVOID",
    "solve_ms": "MG_SOLVEMS",
    "status": "MG_STATUS",
    "phase": "MG_PHASE",
}
STATUS_CODES: dict[SolverStatus, int] = {
    SolverStatus.SOLVED: 0,
    SolverStatus.UNCONSTRAINED: 1,
    SolverStatus.SOFTENED: 2,
    SolverStatus.BRAKING: 3,
    SolverStatus.FINISHED: 4,
    SolverStatus.TAKEOFF: 5,
}
# the phases that send telemetry (the service commands in these)
PHASE_CODES: dict[str, int] = {"takeoff": 1, "flying": 2, "hovering": 3}
NO_OBSTACLE = -1.0


def telemetry_values(cmd: Command, phase: str, p_ned: npt.ArrayLike, waypoints_ned: npt.ArrayLike,
                     obstacles: Sequence[Polytope]) -> dict[str, float]:
    """The values of one telemetry tick, by key (module docstring), from the step's command and the
    vehicle's position (EKF-origin NED). Distances are Euclidean, to the closed obstacle (15)."""
    p = np.asarray(p_ned, dtype=float).reshape(3)
    wps = np.asarray(waypoints_ned, dtype=float).reshape(-1, 3)
    i = min(max(int(cmd.waypoint_index), 0), len(wps) - 1)
    clear = min((distance(o, p) for o in obstacles), default=NO_OBSTACLE)
    return {
        "waypoint": float(i + 1),
        "wp_dist": float(np.linalg.norm(wps[i] - p)),
        "clearance": float(clear),
        "avoiding": 1.0 if cmd.avoiding else 0.0,
        "solve_ms": float(cmd.solve_time_s) * 1000.0,
        "status": float(STATUS_CODES.get(cmd.solver_status, -1)),
        "phase": float(PHASE_CODES.get(phase, 0)),
    }


@dataclass
class TelemetrySender:
    """Sends :func:`telemetry_values` every ``1 / rate_hz`` s of vehicle time (``time_boot_ms``, so a
    sped-up SITL gets the same count per flight), each value under its configured name.

    ``send(time_boot_ms, name, value)`` puts one NAMED_VALUE_FLOAT on the link. A vehicle restart
    (time going back) starts the period afresh."""

    send: Callable[[int, str, float], None]
    rate_hz: float = 2.0
    names: Mapping[str, str] | None = None
    _last_ms: int = -1

    def due(self, time_boot_ms: int) -> bool:
        if self._last_ms < 0 or time_boot_ms < self._last_ms:
            return True
        return time_boot_ms - self._last_ms >= 1000.0 / self.rate_hz - 1e-6

    def tick(self, time_boot_ms: int, cmd: Command, phase: str, p_ned: npt.ArrayLike,
             waypoints_ned: npt.ArrayLike, obstacles: Sequence[Polytope]) -> bool:
        """Send this tick's values if one is due; returns whether it sent."""
        if not self.due(time_boot_ms):
            return False
        self._last_ms = time_boot_ms
        names = {**DEFAULT_NAMES, **(self.names or {})}
        for key, value in telemetry_values(cmd, phase, p_ned, waypoints_ned, obstacles).items():
            self.send(time_boot_ms, names[key], value)
        return True
