"""The limits the guidance flies with: the thrust box (5) as configured, or from the vehicle.

``GuidanceConfig.limits = "config"`` (the paper): the thrust box is ``f_min_ned`` / ``f_max_ned`` as
given, ±1 N laterally for the paper's 1 kg vehicle, about 6 degrees of tilt. That is a tenth of what
a multirotor can do, and it is what makes the paper's avoidance unsafe beyond its own layout: from
3 m/s with 1 m/s^2 the vehicle needs 4.5 m to stop while it perceives obstacles 1.5 m ahead.

``"vehicle"``: the box follows from what the vehicle can give (:func:`vehicle_limits`):

* lateral, per axis: ``m g tan(tilt) / sqrt(2)``, so that a command at the box's corner (both axes
  at their bound) at hover thrust leans exactly ``tilt``; ``tilt`` is ``tilt_max_deg`` (the service
  sets it from ANGLE_MAX) or ArduCopter's ANGLE_MAX default of 30 degrees. 30 degrees give 4.0 N
  for 1 kg, the "±4 N of lateral authority" with which the layouts that collide with ±1 N were flown
  without a collision (issue 10).
* upward: at most ``THRUST_HEADROOM`` of the thrust the hover throttle says full throttle gives
  (``m g / hover_throttle``; ArduCopter's thrust linearisation makes thrust proportional to the
  throttle it is sent), and never more than the configured box's bound: 0.8 m g / 0.39 = 20.1 N for
  MOT_THST_HOVER 0.39 and 1 kg, the paper's 20 N.
* downward (the least upward thrust): the configured box's bound (the paper's 2 N).

The tilt limit of the outgoing command is set to ``tilt`` as well, so the attitude (7) never leans
further than the vehicle accepts.
"""

from __future__ import annotations

import math

from mavguide.config import GuidanceConfig

DEFAULT_TILT_DEG = 30.0        # ArduCopter's ANGLE_MAX default (3000 cdeg)
THRUST_HEADROOM = 0.8          # share of full-throttle thrust the box may ask for


def vehicle_limits(config: GuidanceConfig) -> GuidanceConfig:
    """``config`` with its thrust box (5) from the vehicle's tilt limit and hover throttle when
    ``config.limits == "vehicle"`` (module docstring); ``config`` itself otherwise. Idempotent."""
    if config.limits != "vehicle":
        return config
    m, g = config.mass_kg, config.gravity_mps2
    tilt_deg = float(config.tilt_max_deg) if config.tilt_max_deg is not None else DEFAULT_TILT_DEG
    f_xy = m * g * math.tan(math.radians(tilt_deg)) / math.sqrt(2.0)
    up_min = -float(config.f_max_ned[2])
    up_max = min(-float(config.f_min_ned[2]), THRUST_HEADROOM * m * g / config.hover_throttle)
    if up_max <= max(up_min, 0.0) or up_max <= m * g:
        raise ValueError(
            f"limits 'vehicle': the hover throttle {config.hover_throttle:g} leaves no thrust to climb "
            f"with ({up_max:.2f} N upward at most for a weight of {m * g:.2f} N)")
    return GuidanceConfig.model_validate({
        **config.model_dump(),
        "f_min_ned": (-f_xy, -f_xy, -up_max),
        "f_max_ned": (f_xy, f_xy, -up_min),
        "tilt_max_deg": tilt_deg,
    })


def lateral_accel_mps2(config: GuidanceConfig) -> float:
    """The smallest lateral acceleration bound of the thrust box (5), m/s^2 (paper: 1)."""
    lo, hi = config.f_min_ned, config.f_max_ned
    return min(abs(lo[0]), abs(hi[0]), abs(lo[1]), abs(hi[1])) / config.mass_kg


def brake_accel_mps2(config: GuidanceConfig) -> float:
    """The deceleration the braking rules count on: ``brake_fraction`` of the lateral bound."""
    return config.brake_fraction * lateral_accel_mps2(config)


def stopping_distance_m(speed_mps: float, config: GuidanceConfig) -> float:
    """Distance to stop from ``speed_mps``: the response lag at that speed, then v^2 / 2a with the
    braking deceleration :func:`brake_accel_mps2`."""
    v = abs(float(speed_mps))
    return v * config.response_lag_s + v * v / (2.0 * brake_accel_mps2(config))
