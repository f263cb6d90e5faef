"""Geodetic coordinates <-> the local NED frame of the vehicle (a local tangent plane on WGS-84).

Every global coordinate that enters mavguide (mission rows, fence vertices, lat/lon obstacles) is
converted here, once, into MAVLink local NED around an origin (the vehicle's EKF origin,
GPS_GLOBAL_ORIGIN): N and E along the tangent plane at the origin, D down along the origin's
ellipsoid normal. Altitudes are AMSL (strictly: above the WGS-84 ellipsoid; the geoid offset is a
constant shift near the origin and cancels because the origin's altitude is on the same datum).

Two models, chosen with ``model=``:

``"wgs84"`` (default)
    The exact transform geodetic -> ECEF -> NED on the WGS-84 ellipsoid. No approximation: the
    round trip and the distances are exact to floating-point rounding (< 1 micrometre within
    100 km). Being a *plane*, it sees a distant point at the same altitude below the origin's
    horizon: D grows by about d^2 / (2 R) = 7.8 cm at 1 km, 0.8 mm at 100 m.

``"ardupilot"``
    ArduPilot's own flat-earth approximation (``Location::get_distance_NE``: a sphere of radius
    6378100 m, longitude scaled by the cosine of the mean latitude, D = -(alt - alt_origin)). The
    autopilot's EKF turns GPS fixes into local NED this way, so this model puts a waypoint exactly
    where an ArduPilot vehicle's own local frame has it. It differs from ``"wgs84"`` by about
    0.3 % of the north distance and 0.1 % of the east distance at 35 degrees latitude
    (30 cm and 10 cm at 100 m).

Frames and units follow :mod:`mavguide.frames`: N, E, D in metres, D down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
GeoModel = Literal["wgs84", "ardupilot"]

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
# ArduPilot's LOCATION_SCALING_FACTOR (metres per 1e-7 degree, sphere of radius 6378100 m)
ARDUPILOT_M_PER_DEG = 0.011131884502145034 * 1e7


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A geodetic position: latitude and longitude in degrees, altitude AMSL in metres (up)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"latitude must be within [-90, 90] degrees, got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"longitude must be within [-180, 180] degrees, got {self.lon_deg}")


def _ecef(lat_deg: float, lon_deg: float, alt_m: float) -> FloatArray:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
    return np.array(
        [(n + alt_m) * c * math.cos(lon), (n + alt_m) * c * math.sin(lon), (n * (1.0 - WGS84_E2) + alt_m) * s]
    )


def _ecef_to_ned_matrix(origin: GeoPoint) -> FloatArray:
    lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def _ecef_to_geodetic(xyz: FloatArray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in xyz)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(10):  # converges to ~1e-15 rad in 3-4 iterations for |h| << a
        s = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
        new = math.atan2(z + WGS84_E2 * n * s, p)
        if abs(new - lat) < 1e-15:
            lat = new
            break
        lat = new
    s, c = math.sin(lat), math.cos(lat)
    alt = p * c + z * s - WGS84_A_M * math.sqrt(1.0 - WGS84_E2 * s * s)
    return math.degrees(lat), math.degrees(lon), alt


def _wrap_lon_diff(dlon_deg: float) -> float:
    return (dlon_deg + 180.0) % 360.0 - 180.0


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_m: float, origin: GeoPoint, *, model: GeoModel = "wgs84"
) -> FloatArray:
    """The local NED position (m, shape (3,)) of a geodetic point (alt AMSL) around ``origin``."""
    if model == "ardupilot":
        lat_mid = math.radians(0.5 * (lat_deg + origin.lat_deg))
        scale = max(math.cos(lat_mid), 0.01)
        return np.array(
            [
                (lat_deg - origin.lat_deg) * ARDUPILOT_M_PER_DEG,
                _wrap_lon_diff(lon_deg - origin.lon_deg) * ARDUPILOT_M_PER_DEG * scale,
                -(alt_m - origin.alt_m),
            ]
        )
    if model != "wgs84":
        raise ValueError(f"unknown geodesy model {model!r} (use 'wgs84' or 'ardupilot')")
    d = _ecef(lat_deg, lon_deg, alt_m) - _ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    return _ecef_to_ned_matrix(origin) @ d


def ned_to_geodetic(p_ned: npt.ArrayLike, origin: GeoPoint, *, model: GeoModel = "wgs84") -> GeoPoint:
    """Inverse of :func:`geodetic_to_ned`: the geodetic point (alt AMSL) at local NED ``p_ned``."""
    p = np.asarray(p_ned, dtype=float).reshape(3)
    if model == "ardupilot":
        lat = origin.lat_deg + p[0] / ARDUPILOT_M_PER_DEG
        scale = max(math.cos(math.radians(0.5 * (lat + origin.lat_deg))), 0.01)
        lon = origin.lon_deg + p[1] / (ARDUPILOT_M_PER_DEG * scale)
        lon = (lon + 180.0) % 360.0 - 180.0
        return GeoPoint(float(lat), float(lon), float(origin.alt_m - p[2]))
    if model != "wgs84":
        raise ValueError(f"unknown geodesy model {model!r} (use 'wgs84' or 'ardupilot')")
    xyz = _ecef(origin.lat_deg, origin.lon_deg, origin.alt_m) + _ecef_to_ned_matrix(origin).T @ p
    lat, lon, alt = _ecef_to_geodetic(xyz)
    return GeoPoint(lat, lon, alt)
