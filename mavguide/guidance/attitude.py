"""Force command to attitude quaternion and normalized thrust (the paper's Section 3.5 iv, after
Prado & Santos 2014): F-bar = m (u* - g) from (7) becomes a thrust magnitude and an attitude.

Conventions (checked numerically in ``tests/guidance/test_attitude.py``):

* ``q_frd2ned`` is (w, x, y, z) and rotates body FRD vectors into local NED:
  ``v_ned = q * v_frd * conj(q)``; its rotation matrix has the body axes x_b, y_b, z_b (in NED) as
  columns. This is the quaternion SET_ATTITUDE_TARGET carries; send it as is. w >= 0.
* The rotors push along -z_b (out of the top), so z_b = -F/|F|.
* Yaw is the ZYX Euler yaw (what the autopilot reports): x_b = normalize(y_c x z_b) with
  y_c = (-sin psi, cos psi, 0), y_b = z_b x x_b, so the horizontal projection of the nose points at psi.

Clipping (applies to the outgoing command; ``Guidance`` then takes the clipped force's u as u_{k-1},
so nothing winds up against a limit), in this order:

1. Tilt <= tilt_max, altitude first: the vertical component of F is kept and the horizontal one is
   scaled down to ``F_up tan(tilt_max)`` (the usual multirotor priority; rotating F at constant
   magnitude would climb instead).
2. |F| clipped to [thrust_min, thrust_max'] along the resulting direction, where thrust_max' also
   respects the normalized-thrust ceiling 1: ``min(thrust_max, m g / hover_throttle)``.

Degenerate forces give a level command at the held yaw, never NaN: a force with no upward component
(zero, horizontal, pointing down) becomes level at ``thrust_min`` (the closest achievable to a demand
of free fall or more); a non-finite force becomes level at hover thrust ``m g`` (clipped to the limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mavguide.config import GuidanceConfig

FloatArray = npt.NDArray[np.float64]

_TILT_CAP_RAD = math.radians(89.0)


@dataclass(frozen=True)
class AttitudeCommand:
    """The outgoing attitude + thrust command.

    q_frd2ned: (w, x, y, z) rotating body FRD into NED (SET_ATTITUDE_TARGET's q, sent as is).
    thrust: normalized t = hover_throttle |F| / (m g) of the clipped force, in [0, 1].
    force_ned: the force actually commanded after clipping (N), = |F| (-z_b).
    clipped: True when the tilt, the magnitude or a degenerate input changed the force.
    """

    q_frd2ned: FloatArray
    thrust: float
    force_ned: FloatArray
    clipped: bool

    @property
    def tilt_rad(self) -> float:
        """Angle between the body z axis and NED down."""
        w, x, y, z = (float(c) for c in self.q_frd2ned)
        r22 = 1.0 - 2.0 * (x * x + y * y)
        return math.acos(max(-1.0, min(1.0, r22)))


def command_limits(config: GuidanceConfig) -> tuple[float, float, float]:
    """(thrust_min_n, thrust_max_n, tilt_max_rad) of the outgoing command.

    Explicit ``config.thrust_min_n`` / ``thrust_max_n`` / ``tilt_max_deg`` win; otherwise they follow
    from the thrust box (5) as in the paper's Section 4: the thrust magnitude range is the range of
    the upward component, ``[max(0, -f_max_ned[2]), -f_min_ned[2]]`` (paper: 2 N, 20 N), and the tilt
    limit is the largest tilt inside the box, ``atan(max |F_h| / min F_up)``
    (paper: atan(sqrt(2) / 2) = 35.26 deg), capped at 89 deg when the box allows zero upward force.
    """
    f_lo = np.asarray(config.f_min_ned, dtype=float)
    f_hi = np.asarray(config.f_max_ned, dtype=float)
    up_max = -float(f_lo[2])
    up_min = max(0.0, -float(f_hi[2]))
    t_min = float(config.thrust_min_n) if config.thrust_min_n is not None else up_min
    if config.thrust_max_n is not None:
        t_max = float(config.thrust_max_n)
    elif up_max > 0.0:
        t_max = up_max
    else:
        raise ValueError("f_min_ned[2] must be negative (some upward thrust) or thrust_max_n must be set")
    if t_max <= t_min:
        raise ValueError(f"thrust limits must satisfy thrust_min_n < thrust_max_n, got {t_min}, {t_max}")
    if config.tilt_max_deg is not None:
        tilt = math.radians(float(config.tilt_max_deg))
    else:
        h_max = math.hypot(max(abs(f_lo[0]), abs(f_hi[0])), max(abs(f_lo[1]), abs(f_hi[1])))
        tilt = min(math.atan2(h_max, up_min), _TILT_CAP_RAD)
    return t_min, t_max, tilt


def _quat_from_body_z(zx: float, zy: float, zz: float, yaw_rad: float) -> FloatArray:
    """Quaternion (w, x, y, z) of the FRD->NED rotation with body z = (zx, zy, zz) (unit, zz > 0) and
    ZYX yaw ``yaw_rad``."""
    sy, cy = math.sin(yaw_rad), math.cos(yaw_rad)
    # x_b = y_c x z_b with y_c = (-sy, cy, 0)
    xx, xy, xz = cy * zz, sy * zz, -sy * zy - cy * zx
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    # y_b = z_b x x_b
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    # rotation matrix R = [x_b y_b z_b] (columns); Shepperd's method
    r00, r01, r02 = xx, yx, zx
    r10, r11, r12 = xy, yy, zy
    r20, r21, r22 = xz, yz, zz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return np.array([w / n, x / n, y / n, z / n])


def force_to_attitude(
    force_ned: npt.ArrayLike,
    *,
    yaw_rad: float,
    thrust_min_n: float,
    thrust_max_n: float,
    tilt_max_rad: float,
    mass_kg: float,
    gravity_mps2: float,
    hover_throttle: float,
) -> AttitudeCommand:
    """Thrust magnitude and attitude for the force F-bar (NED, N), clipped as in the module docstring.

    Postconditions: body z of ``q_frd2ned`` = -force_ned/|force_ned| (level when |force_ned| = 0),
    tilt <= tilt_max_rad, thrust_min_n <= |force_ned| <= thrust_max_n (and <= m g / hover_throttle),
    ZYX yaw = yaw_rad, 0 <= thrust <= 1, everything finite. ``tilt_max_rad`` is clamped to
    [0, 89 deg]; a non-finite yaw is taken as 0 (North).
    """
    f = np.asarray(force_ned, dtype=float).reshape(3)
    fx, fy, fz = float(f[0]), float(f[1]), float(f[2])
    mg = mass_kg * gravity_mps2
    f_max = min(thrust_max_n, mg / hover_throttle)
    f_min = min(thrust_min_n, f_max)
    if not math.isfinite(yaw_rad):
        yaw_rad = 0.0
    # a tilt limit outside [0, 89 deg] (or NaN) is treated as the nearest sane value
    tilt_max_rad = min(max(tilt_max_rad, 0.0), _TILT_CAP_RAD) if math.isfinite(tilt_max_rad) else 0.0
    clipped = False
    up = -fz
    if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        zx, zy, zz = 0.0, 0.0, 1.0
        mag = min(max(mg, f_min), f_max)
        clipped = True
    elif up <= 0.0:
        zx, zy, zz = 0.0, 0.0, 1.0
        mag = f_min
        clipped = True
    else:
        h = math.hypot(fx, fy)
        h_lim = up * math.tan(tilt_max_rad)
        if h > h_lim:
            k = h_lim / h
            fx, fy = fx * k, fy * k
            h = h_lim
            clipped = True
        n = math.sqrt(h * h + up * up)
        zx, zy, zz = -fx / n, -fy / n, up / n
        mag = n
        if mag > f_max:
            mag = f_max
            clipped = True
        elif mag < f_min:
            mag = f_min
            clipped = True
    q = _quat_from_body_z(zx, zy, zz, yaw_rad)
    force = np.array([-zx * mag, -zy * mag, -zz * mag])
    thrust = min(1.0, max(0.0, hover_throttle * mag / mg))
    return AttitudeCommand(q_frd2ned=q, thrust=thrust, force_ned=force, clipped=clipped)
