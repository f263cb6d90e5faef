"""Obstacle YAML: every shape, margins, lat/lon prisms, and clear refusals naming file, line and obstacle."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavguide.config import ConfigError
from mavguide.files import bundled_path
from mavguide.files.frames import Frames, mission_home_point
from mavguide.files.geodesy import GeoPoint
from mavguide.files.mission import load_mission
from mavguide.files.obstacles import load_obstacles, parse_obstacles

ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)

GOOD = """
margin_m: 0.5
obstacles:
  - name: tower
    box: {min_ned: [1, 2, -10], max_ned: [3, 4, 0]}
  - name: tri
    prism:
      polygon_ne: [[0, 0], [0, 4], [3, 0]]
      alt_band: [2, 5]
    margin_m: 0
  - name: wedge
    halfspaces:
      A: [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
      b: [1, 1, 2, 2, 3, 3]
"""


def test_every_shape_and_margin() -> None:
    obs = parse_obstacles(GOOD, "o.yaml")
    assert [o.name for o in obs] == ["tower", "tri", "wedge"]
    tower, tri, wedge = obs
    # the box grown by 0.5 m on every face
    np.testing.assert_allclose(tower.polytope.vertices.min(axis=0), [0.5, 1.5, -10.5])
    np.testing.assert_allclose(tower.polytope.vertices.max(axis=0), [3.5, 4.5, 0.5])
    assert (
        tower.margin_m == 0.5 and tower.raw().contains([2, 3, -5]) and not tower.raw().contains([3.2, 3, -5])
    )
    assert tower.polytope.contains([3.2, 3, -5])
    # the prism between 2 m and 5 m up: D in [-5, -2]; per-obstacle margin 0 overrides the file's
    assert tri.margin_m == 0.0
    assert tri.polytope.contains([0.5, 0.5, -3]) and not tri.polytope.contains([0.5, 0.5, -1])
    assert not tri.polytope.contains([2.0, 3.0, -3])  # outside the hypotenuse n/3 + e/4 = 1
    assert wedge.polytope.contains([1.4, 2.4, 3.4]) and not wedge.polytope.contains([1.6, 0, 0])
    assert tower.line == 4 and tri.line == 6


def test_prism_without_band_reaches_from_box_top_to_ground_and_latlon_needs_origin() -> None:
    text = "obstacles:\n  - name: p\n    prism: {polygon_ne: [[0, 0], [0, 1], [1, 1], [1, 0]]}\n"
    (p,) = parse_obstacles(text, box_top_d=-7.0)
    np.testing.assert_allclose(p.polytope.vertices[:, 2].min(), -7.0)
    np.testing.assert_allclose(p.polytope.vertices[:, 2].max(), 0.0)
    with pytest.raises(ConfigError, match="neither alt_band nor down_range"):
        parse_obstacles(text)
    ll = "obstacles:\n  - name: ll\n    prism:\n      polygon_latlon: [[-35.3632, 149.1652], [-35.3632, 149.1653], [-35.3633, 149.1653]]\n      down_range: [-4, 0]\n"  # noqa: E501
    with pytest.raises(ConfigError, match="needs the origin"):
        parse_obstacles(ll, "ll.yaml")
    (q,) = parse_obstacles(ll, origin=ORIGIN)
    # 1e-4 deg of longitude here is about 1e-4 * 111.3 km * cos(35.36 deg) = 9.08 m
    e_span = np.ptp(q.polytope.vertices[:, 1])
    assert e_span == pytest.approx(1e-4 * 111_320 * math.cos(math.radians(35.3632)), rel=0.01)


@pytest.mark.parametrize(
    "text, line, words",
    [
        (
            "obstacles:\n  - name: a\n    box: {min_ned: [0, 0, 0], max_ned: [1, 1]}\n",
            3,
            "obstacles.0.box.max_ned",
        ),
        ("obstacles:\n  - name: a\n    box: {min_ned: [0, 0, 0], max_ned: [1, 1, .nan]}\n", 3, "finite"),
        ("obstacles:\n  - name: a\n    box: {min_ned: [0, 0, 0], max_ned: [1, 1, x]}\n", 3, "obstacle 'a'"),
        ("obstacles:\n  - name: a\n    box: {min_ned: [2, 0, 0], max_ned: [1, 1, 1]}\n", 2, "lo < hi"),
        ("obstacles:\n  - name: a\n    sphere: {r: 1}\n", 3, "sphere"),
        ("obstacles:\n  - name: a\n", 2, "exactly one shape"),
        (
            "obstacles:\n  - name: c\n    prism:\n      polygon_ne: [[0, 0], [2, 0], [1, 0.3], [2, 2], [0, 2]]\n"  # noqa: E501
            "      down_range: [-2, 0]\n",
            2,
            "obstacle 'c': the polygon is not convex",
        ),
        (
            "obstacles:\n  - name: u\n    halfspaces: {A: [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], b: [1, 1, 1, 1]}\n",  # noqa: E501
            2,
            "obstacle 'u': the polytope is unbounded",
        ),
        (
            "obstacles:\n  - name: e\n    halfspaces:\n      A: [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]\n"  # noqa: E501
            "      b: [1, -2, 1, 1, 1, 1]\n",
            2,
            "obstacle 'e': the polytope is empty",
        ),
        (
            "obstacles:\n  - name: h\n    halfspaces: {A: [[1, 0, 0]], b: [1, 2]}\n",
            3,
            "A has 1 rows but b has 2",
        ),
        (
            "obstacles:\n  - {name: a, box: {min_ned: [0, 0, 0], max_ned: [1, 1, 1]}}\n"
            "  - {name: a, box: {min_ned: [5, 0, 0], max_ned: [6, 1, 1]}}\n",
            3,
            "already used",
        ),
        ("margin_m: -1\nobstacles: []\n", 1, "margin_m"),
        ("obstacles: [\n", 2, "invalid YAML"),
        ("obstacles:\n  - name: a\n\tbox: {}\n", 3, "invalid YAML"),
        ("- just\n- a list\n", 1, "expected a mapping"),
        ("", None, "empty file"),
        ("margin_m: 1\n", 1, "obstacles: Field required"),
    ],
)
def test_errors_name_file_line_and_obstacle(text: str, line: int | None, words: str) -> None:
    with pytest.raises(ConfigError) as ei:
        parse_obstacles(text, "obs.yaml")
    msg = str(ei.value)
    assert words in msg, msg
    prefix = f"obs.yaml:{line}: " if line is not None else "obs.yaml: "
    assert msg.startswith(prefix), msg


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_obstacles(tmp_path / "nope.yaml")
    (tmp_path / "b.yaml").write_bytes(b"\x00\x9f\x92\x96")
    with pytest.raises(ConfigError, match="binary"):
        load_obstacles(tmp_path / "b.yaml")


def test_bundled_paper_obstacles_load() -> None:
    # the file declares frame: mission_home (the home row of paper.waypoints)
    home = mission_home_point(load_mission(bundled_path("paper.waypoints")))
    assert home == ORIGIN
    obs = load_obstacles(bundled_path("paper-obstacles.yaml"), frames=Frames(ORIGIN, mission_home=home))
    assert [o.name for o in obs] == ["wall_leg1", "corner_w2", "corner_w3", "pillar"]
    np.testing.assert_allclose(obs[0].polytope.vertices.max(axis=0), [13.0, 0.0, 0.0])  # origin = home row
    # without any reference point the declared frame cannot be placed
    with pytest.raises(ConfigError, match="frame: mission_home"):
        load_obstacles(bundled_path("paper-obstacles.yaml"))


@settings(max_examples=300, deadline=None)
@given(
    st.text(
        alphabet="obstacles:namebox_{}[]-,.0123456789 \n\tprismpolygon_nealt_bandhalfspacesAb", max_size=300
    )
)
def test_fuzz_only_config_errors(text: str) -> None:
    try:
        parse_obstacles(text, "f.yaml", box_top_d=-5.0)
    except ConfigError as e:
        assert str(e).startswith("f.yaml")


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=3, max_size=7))
def test_fuzz_random_polygons_are_accepted_or_refused_cleanly(poly: list[tuple[float, float]]) -> None:
    text = f"obstacles:\n  - name: r\n    prism: {{polygon_ne: {[list(v) for v in poly]}, down_range: [-1, 0]}}\n"  # noqa: E501
    try:
        (ob,) = parse_obstacles(text, "f.yaml")
    except ConfigError as e:
        assert "obstacle 'r'" in str(e) or "obstacles.0" in str(e)
        return
    # accepted: every given vertex is on or inside the prism
    for n, e in poly:
        assert ob.polytope.penetration([n, e, -0.5]) > -1e-6
