"""The one place where altitude-up numbers become MAVLink local NED (z down), and back.

Everything inside mavguide is local NED in SI units. The paper's ground frame is Z-up
(X_G, Y_G, Z_G); it maps to NED as N = X_G, E = Y_G, D = -Z_G (a reflection, not a rotation).
Mission files carry altitudes (up); they become D = -(alt - alt_ref).

Local NED is always around the EKF origin (GPS_GLOBAL_ORIGIN, LOCAL_POSITION_NED's frame). Which
geodetic point a *file's* local coordinates are relative to (the mission's home row, the vehicle's
home, the EKF origin or a given lat/lon/alt) and the one translation into the EKF origin's NED are in
:mod:`mavguide.files.frames`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def paper_zup_to_ned(xyz_zup: npt.ArrayLike) -> FloatArray:
    """Paper ground frame (X_G, Y_G, Z_G up) -> local NED: (x, y, z) -> (x, y, -z). Works on (..., 3)."""
    a = np.array(xyz_zup, dtype=float)
    a[..., 2] = -a[..., 2]
    return a


def ned_to_paper_zup(p_ned: npt.ArrayLike) -> FloatArray:
    """Inverse of :func:`paper_zup_to_ned` (the map is its own inverse)."""
    return paper_zup_to_ned(p_ned)


def altitude_to_down(alt_m: float, alt_ref_m: float) -> float:
    """An altitude above some datum (up) -> D relative to a reference altitude on the same datum."""
    return -(float(alt_m) - float(alt_ref_m))


def down_to_altitude(d_m: float, alt_ref_m: float) -> float:
    """Inverse of :func:`altitude_to_down`."""
    return float(alt_ref_m) - float(d_m)
