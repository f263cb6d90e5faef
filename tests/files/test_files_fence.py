"""Fence files: the real QGC WPL fence (inconsistent count) and legacy fence, circles, exclusions, errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguide.config import ConfigError
from mavguide.files.fence import load_fence, parse_fence
from mavguide.files.geodesy import GeoPoint, geodetic_to_ned

DATA = Path(__file__).parent / "data"
ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)
D = (-30.0, 0.0)


def _ne(lat: float, lon: float) -> np.ndarray:
    return geodetic_to_ned(lat, lon, ORIGIN.alt_m, ORIGIN)[:2]


def test_real_mission_planner_fence_with_wrong_vertex_count() -> None:
    fs = load_fence(DATA / "nxxvaa_fence_test_mission.waypoints", origin=ORIGIN, d_range=D)
    assert fs.obstacles == [] and fs.inclusion_box_ned is not None
    assert any("declares 5 vertices" in w.message and w.line == 3 for w in fs.warnings)
    verts = np.array(
        [
            _ne(-35.36179110, 149.16605470),
            _ne(-35.36180860, 149.16408060),
            _ne(-35.36382090, 149.16431670),
            _ne(-35.36397840, 149.16693450),
        ]
    )
    lo, hi = fs.inclusion_box_ned
    np.testing.assert_allclose(lo, [*verts.min(axis=0), -30.0])
    np.testing.assert_allclose(hi, [*verts.max(axis=0), 0.0])
    # the polygon spans ~240 m north-south: (-35.3617911 - -35.3639784) deg * 111 km/deg
    assert hi[0] - lo[0] == pytest.approx(0.0021873 * 110_950, rel=0.01)


def test_legacy_fence_drops_return_point_and_closing_point() -> None:
    fs = load_fence(DATA / "ardupilot_autotest_fence_in_middle_of_nowhere.txt", origin=ORIGIN, d_range=D)
    assert fs.inclusion_box_ned is not None
    lo, hi = fs.inclusion_box_ned
    verts = np.array(
        [
            _ne(-35.362522, 149.161926),
            _ne(-35.362072, 149.164459),
            _ne(-35.360195, 149.163742),
            _ne(-35.360554, 149.161285),
        ]
    )
    np.testing.assert_allclose(lo[:2], verts.min(axis=0))
    np.testing.assert_allclose(hi[:2], verts.max(axis=0))
    # the return point (line 1) is not part of the polygon: it lies north of... check it is not a vertex
    ret = _ne(-35.361359, 149.162872)
    assert not np.any(np.all(np.isclose(verts, ret), axis=1))


def _wpl(*rows: str) -> str:
    return "QGC WPL 110\n" + "\n".join(rows) + "\n"


def test_exclusion_polygon_and_circle_become_prisms() -> None:
    lat0, lon0 = ORIGIN.lat_deg, ORIGIN.lon_deg
    rows = [
        f"{i}\t0\t3\t5002\t4\t0\t0\t0\t{lat0 + dy}\t{lon0 + dx}\t0\t1"
        for i, (dy, dx) in enumerate([(1e-4, 1e-4), (1e-4, 2e-4), (2e-4, 2e-4), (2e-4, 1e-4)], 1)
    ]
    rows.append(f"5\t0\t3\t5004\t10\t0\t0\t0\t{lat0 - 3e-4}\t{lon0}\t0\t1")
    fs = parse_fence(_wpl(*rows), "f", origin=ORIGIN, d_range=D, margin_m=0.0)
    assert fs.inclusion_box_ned is None
    poly, circ = fs.obstacles
    c = _ne(lat0 + 1.5e-4, lon0 + 1.5e-4)
    assert poly.polytope.contains([c[0], c[1], -5.0]) and not poly.polytope.contains([c[0], c[1], -31.0])
    centre = _ne(lat0 - 3e-4, lon0)
    # circumscribed: every point of the 10 m circle is inside, and points 10.3 m out are not
    for a in np.linspace(0, 2 * math.pi, 73):
        p = [centre[0] + 9.999 * math.cos(a), centre[1] + 9.999 * math.sin(a), -1.0]
        assert circ.polytope.contains(p)
    assert not circ.polytope.contains([centre[0] + 10.3, centre[1], -1.0])


def test_inclusion_circle_gives_its_box_and_rally_is_ignored() -> None:
    text = _wpl(
        f"0\t0\t3\t5003\t50\t0\t0\t0\t{ORIGIN.lat_deg}\t{ORIGIN.lon_deg}\t0\t1",
        f"1\t0\t3\t5100\t0\t0\t0\t0\t{ORIGIN.lat_deg}\t{ORIGIN.lon_deg}\t0\t1",
    )
    fs = parse_fence(text, "f", origin=ORIGIN, d_range=D)
    lo, hi = fs.inclusion_box_ned  # type: ignore[misc]
    np.testing.assert_allclose(lo, [-50.0, -50.0, -30.0], atol=1e-9)
    np.testing.assert_allclose(hi, [50.0, 50.0, 0.0], atol=1e-9)
    assert any("rally" in w.message for w in fs.warnings)
    assert any("not protected" in w.message for w in fs.warnings)


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("", None, "empty"),
        ("-35.1 149.1\n-35.2\n", 2, "2 fields"),
        ("-35.1 149.1\n-35.2 abc\n", 2, "latitude/longitude"),
        ("-35.1 149.1\n-95.2 149.1\n", 2, "latitude/longitude"),
        ("-35.1 149.1\n-35.2 149.1\n", None, "at least 3"),
        (_wpl("1\t0\t3\t16\t0\t0\t0\t0\t-35.36\t149.16\t10\t1"), 2, "not a fence item"),
        (_wpl("1\t0\t3\t5004\t-5\t0\t0\t0\t-35.36\t149.16\t0\t1"), 2, "radius"),
        (
            _wpl(
                "1\t0\t3\t5002\t2\t0\t0\t0\t-35.36\t149.16\t0\t1",
                "2\t0\t3\t5002\t2\t0\t0\t0\t-35.361\t149.16\t0\t1",
            ),
            2,
            "at least 3",
        ),
        (
            _wpl(
                *[
                    f"{i}\t0\t3\t5002\t5\t0\t0\t0\t{-35.36 + a}\t{149.16 + b}\t0\t1"
                    for i, (a, b) in enumerate(
                        [(0, 0), (0, 0.001), (0.0003, 0.0005), (0.001, 0.001), (0.001, 0)], 1
                    )
                ]
            ),
            2,
            "not convex",
        ),
        (_wpl("1\t0\t3\t5001\t3\t0\t0\t0\t-35.36\t149.16\t0\t1"), 2, "at least 3"),
    ],
)
def test_fence_errors(text: str, line: int | None, words: str) -> None:
    with pytest.raises(ConfigError) as ei:
        parse_fence(text, "fence.txt", origin=ORIGIN, d_range=D)
    msg = str(ei.value)
    assert words in msg, msg
    assert msg.startswith(f"fence.txt:{line}: " if line is not None else "fence.txt: "), msg


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="QGC WPL 110\n\t -.0123456789e5001234abc", max_size=300))
def test_fuzz_only_config_errors(text: str) -> None:
    try:
        fs = parse_fence(text, "f", origin=ORIGIN, d_range=D)
    except ConfigError as e:
        assert str(e).startswith("f")
        return
    assert all(o.polytope.A.shape[1] == 3 for o in fs.obstacles)


def test_default_vertical_range_contains_a_grounded_vehicle() -> None:
    fs = load_fence(DATA / "nxxvaa_fence_test_mission.waypoints", origin=ORIGIN)
    lo, hi = fs.inclusion_box_ned  # type: ignore[misc]
    assert lo[2] < -100.0 and hi[2] > 0.0  # the ground at the origin (D = 0) is strictly inside
    assert fs.exclusions is fs.obstacles
