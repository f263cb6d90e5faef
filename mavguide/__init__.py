"""mavguide: MPC waypoint guidance with polytopic obstacle avoidance, flown over MAVLink.

Public API::

    from mavguide import Guidance, GuidanceConfig, Polytope
    g = Guidance(GuidanceConfig(), waypoints_ned, obstacles)
    cmd = g.step(p_ned, v_ned)
"""

from mavguide.config import GuidanceConfig
from mavguide.guidance.guidance import Guidance
from mavguide.guidance.polytope import Polytope, PolytopeError
from mavguide.guidance.types import Command, SolverStatus

__all__ = ["Command", "Guidance", "GuidanceConfig", "Polytope", "PolytopeError", "SolverStatus"]
__version__ = "0.1.0"
