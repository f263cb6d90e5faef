"""Typed, immutable values that cross the boundary of the guidance core."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class SolverStatus(StrEnum):
    """How the command of one step was obtained."""

    SOLVED = "solved"                  # the QP was solved (hard constraints all satisfied)
    UNCONSTRAINED = "unconstrained"    # the precomputed unconstrained optimum was feasible
    SOFTENED = "softened"              # solved with some slack > 0: constraint_violation says how much
    BRAKING = "braking"                # the solver failed: the braking fallback was commanded
    FINISHED = "finished"              # hovering at the last waypoint (still solved; kept for logs)
    TAKEOFF = "takeoff"                # the bounded take-off law (guidance/takeoff.py), no QP


@dataclass(frozen=True, slots=True)
class Command:
    """The output of one guidance step.

    accel_ned: u* = F-bar/m + g (zero at hover), NED m/s^2; the next step's u_{k-1}, unless the
        command was clipped (then u_{k-1} is the u of the clipped force: no wind-up).
    force_ned: F-bar = m (u* - g) from (7), NED N (before the command-side clipping).
    q_frd2ned: attitude quaternion (w, x, y, z) rotating body FRD into local NED, as
        SET_ATTITUDE_TARGET carries it.
    thrust: normalized throttle t = t_hover |F| / (m g) of the clipped force.
    """

    accel_ned: FloatArray
    force_ned: FloatArray
    q_frd2ned: FloatArray
    thrust: float
    waypoint_index: int
    avoiding: bool
    finished: bool
    solver_status: SolverStatus
    solve_time_s: float
    constraint_violation: float
    clipped: bool = False
