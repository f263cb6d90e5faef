import numpy as np
import pytest

from mavguide.config import ConfigError, GuidanceConfig, load_model
from mavguide.frames import altitude_to_down, down_to_altitude, ned_to_paper_zup, paper_zup_to_ned


def test_paper_waypoint_maps_to_ned():
    # w1 = (1, 1, 1) Z-up in the paper is 1 m above ground: D = -1 in NED.
    np.testing.assert_allclose(paper_zup_to_ned([1, 1, 1]), [1, 1, -1])
    pts = np.array([[1, 1, 1], [12.5, 13, 1]])
    np.testing.assert_allclose(ned_to_paper_zup(paper_zup_to_ned(pts)), pts)


def test_altitude_down_round_trip():
    assert altitude_to_down(594.0, 584.0) == pytest.approx(-10.0)
    assert down_to_altitude(-10.0, 584.0) == pytest.approx(594.0)


def test_defaults_are_the_papers_table_2_in_ned():
    c = GuidanceConfig()
    assert (c.horizon_n, c.sample_time_s, c.rho, c.speed_mps, c.radius_m, c.perception_m) == (
        20, 0.1, 5.0, 3.0, 0.5, 1.5)
    # Table 2 Z-up: r in [-5,-5,-5]..[30,30,4], F in [-1,-1,2]..[1,1,20]; D = -Z swaps and negates z.
    assert c.r_min_ned == (-5, -5, -4) and c.r_max_ned == (30, 30, 5)
    assert c.f_min_ned == (-1, -1, -20) and c.f_max_ned == (1, 1, -2)


def test_bad_yaml_names_file_and_field(tmp_path):
    f = tmp_path / "g.yaml"
    f.write_text("horizon_n: -3\nspeed_mps: fast\n")
    with pytest.raises(ConfigError) as e:
        load_model(f, GuidanceConfig)
    msg = str(e.value)
    assert str(f) in msg and "horizon_n" in msg and "speed_mps" in msg
    f.write_text("horizon_n: [1\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_model(f, GuidanceConfig)
    with pytest.raises(ConfigError, match="not found"):
        load_model(tmp_path / "missing.yaml", GuidanceConfig)
    f.write_text("nonsense_field: 1\n")
    with pytest.raises(ConfigError, match="nonsense_field"):
        load_model(f, GuidanceConfig)


def test_yaml_values_pyyaml_cannot_build_are_config_errors(tmp_path):
    f = tmp_path / "g.yaml"
    f.write_text("horizon_n: 2001-13-45\n")  # parsed as a timestamp, then the constructor raises ValueError
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_model(f, GuidanceConfig)
    f.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")  # deeper than the recursion limit
    with pytest.raises(ConfigError, match=str(f)):
        load_model(f, GuidanceConfig)


@pytest.mark.parametrize("field", ["rho", "mass_kg", "speed_mps", "slack_penalty", "yaw_deg",
                                   "radius_m", "gravity_mps2", "perception_m", "position_jump_m"])
@pytest.mark.parametrize("value", [".inf", "-.inf", ".nan"])
def test_non_finite_numbers_are_refused_naming_the_field(tmp_path, field, value):
    # YAML spells infinity .inf; rho: .inf used to pass the gt=0 check and fly a vehicle that only
    # ever brakes, mass_kg: .inf one commanding zero thrust
    f = tmp_path / "g.yaml"
    f.write_text(f"{field}: {value}\n")
    with pytest.raises(ConfigError) as e:
        load_model(f, GuidanceConfig)
    assert str(f) in str(e.value) and field in str(e.value)
    f.write_text(f"r_max_ned: [30, {value}, 5]\n")
    with pytest.raises(ConfigError, match="r_max_ned"):
        load_model(f, GuidanceConfig)


@pytest.mark.parametrize("text, word", [
    ("thrust_min_n: 25\n", "thrust_min_n"),                      # above the paper's 20 N maximum
    ("thrust_min_n: 5\nthrust_max_n: 4\n", "thrust_min_n"),
    ("f_min_ned: [-1, -1, 1]\nf_max_ned: [1, 1, 2]\n", "f_min_ned"),  # no upward thrust at all
])
def test_thrust_limits_no_guidance_can_fly_are_config_errors(tmp_path, text, word):
    # these used to validate and raise a bare ValueError later, when the service built its Guidance
    f = tmp_path / "g.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_model(f, GuidanceConfig)
    assert str(f) in str(e.value) and word in str(e.value)
