"""Geodesy: round trips, known distances from independent formulas, the ArduPilot model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguide.files.geodesy import GeoPoint, geodetic_to_ned, ned_to_geodetic

CANBERRA = GeoPoint(-35.363261, 149.165230, 584.0)
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def meridian_radius(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    return A * (1 - E2) / (1 - E2 * s * s) ** 1.5


def test_1e5_deg_latitude_is_about_1_11_m() -> None:
    p = geodetic_to_ned(CANBERRA.lat_deg + 1e-5, CANBERRA.lon_deg, CANBERRA.alt_m, CANBERRA)
    # textbook: one degree of latitude ~ 111 km, so 1e-5 deg ~ 1.11 m; exactly M * dphi on WGS-84
    assert p[0] == pytest.approx(1.11, rel=0.01)
    # arc length at height h above the ellipsoid: (M + h) dphi
    arc = (meridian_radius(CANBERRA.lat_deg) + CANBERRA.alt_m) * math.radians(1e-5)
    assert p[0] == pytest.approx(arc, rel=1e-6)
    assert abs(p[1]) < 1e-6 and abs(p[2]) < 1e-6


def test_longitude_at_the_equator_and_altitude_up_is_minus_d() -> None:
    o = GeoPoint(0.0, 10.0, 0.0)
    p = geodetic_to_ned(0.0, 10.0 + 1e-5, 0.0, o)
    assert p[1] == pytest.approx(A * math.radians(1e-5), rel=1e-9)  # equatorial radius
    up = geodetic_to_ned(CANBERRA.lat_deg, CANBERRA.lon_deg, CANBERRA.alt_m + 10.0, CANBERRA)
    np.testing.assert_allclose(up, [0.0, 0.0, -10.0], atol=1e-9)


def test_tangent_plane_curvature_drop() -> None:
    # a point 1 km north at the origin's altitude lies below the tangent plane by ~ d^2 / (2 R)
    dlat = math.degrees(1000.0 / (meridian_radius(CANBERRA.lat_deg) + CANBERRA.alt_m))
    p = geodetic_to_ned(CANBERRA.lat_deg + dlat, CANBERRA.lon_deg, CANBERRA.alt_m, CANBERRA)
    assert p[2] == pytest.approx(1000.0**2 / (2 * meridian_radius(CANBERRA.lat_deg)), rel=0.02)
    assert math.hypot(p[0], p[2]) == pytest.approx(1000.0, abs=0.01)


@settings(max_examples=200, deadline=None)
@given(
    lat=st.floats(-85, 85),
    lon=st.floats(-180, 180),
    alt=st.floats(-100, 5000),
    n=st.floats(-20000, 20000),
    e=st.floats(-20000, 20000),
    d=st.floats(-3000, 100),
)
def test_round_trip(lat: float, lon: float, alt: float, n: float, e: float, d: float) -> None:
    o = GeoPoint(lat, lon, alt)
    g = ned_to_geodetic([n, e, d], o)
    back = geodetic_to_ned(g.lat_deg, g.lon_deg, g.alt_m, o)
    np.testing.assert_allclose(back, [n, e, d], atol=1e-6)


def test_ardupilot_model_matches_its_definition() -> None:
    # ArduPilot: sphere of radius 6378100 m, longitude scaled by cos(mean latitude), flat altitude
    r = 6378100.0
    lat2, lon2 = CANBERRA.lat_deg + 0.001, CANBERRA.lon_deg + 0.002
    p = geodetic_to_ned(lat2, lon2, 600.0, CANBERRA, model="ardupilot")
    assert p[0] == pytest.approx(r * math.radians(0.001), rel=1e-6)
    mean = math.radians(CANBERRA.lat_deg + 0.0005)
    assert p[1] == pytest.approx(r * math.radians(0.002) * math.cos(mean), rel=1e-6)
    assert p[2] == pytest.approx(-16.0)
    g = ned_to_geodetic(p, CANBERRA, model="ardupilot")
    assert (g.lat_deg, g.lon_deg, g.alt_m) == pytest.approx((lat2, lon2, 600.0), abs=1e-9)
    # the two models agree to a few tenths of a percent over 100 m
    w = geodetic_to_ned(lat2, lon2, 600.0, CANBERRA)
    assert np.linalg.norm(w[:2] - p[:2]) < 0.005 * np.linalg.norm(w[:2])


def test_geopoint_refuses_nonsense() -> None:
    for bad in ((91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (float("nan"), 0.0, 0.0), (0.0, 0.0, float("inf"))):
        with pytest.raises(ValueError):
            GeoPoint(*bad)
