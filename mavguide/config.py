"""Typed configuration (pydantic) and YAML loading with clear, traceback-free errors.

``GuidanceConfig`` is the contract of the guidance core: its defaults are the paper's Table 2, with
the paper's Z-up numbers converted once to MAVLink local NED (N = X_G, E = Y_G, D = -Z_G).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

Vec3 = tuple[float, float, float]

GRAVITY_MPS2 = 9.81


class ConfigError(Exception):
    """A configuration or input file that cannot be used; the message names file, field and problem."""


class _Strict(BaseModel):
    # NaN and +-inf are refused on every float: YAML's .inf passes gt=0 (rho, mass_kg, ...)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class GuidanceConfig(_Strict):
    """Parameters of the MPC guidance (paper Table 2, in local NED, SI units).

    With the defaults the controller is exactly the paper's (19)-(35); every improvement is opt-in.
    """

    horizon_n: int = Field(20, ge=1, le=200, description="prediction horizon N (steps)")
    sample_time_s: float = Field(0.1, gt=0.0, le=1.0, description="sample time T")
    rho: float = Field(5.0, gt=0.0, description="weight of ||dU||^2 in the cost (35)")
    speed_mps: float = Field(3.0, gt=0.0, description="reference speed v-bar")
    radius_m: float = Field(0.5, gt=0.0, description="waypoint detection radius lambda (24)")
    perception_m: float = Field(1.5, ge=0.0, description="obstacle perception radius beta (14); 0 = off")
    r_min_ned: Vec3 = Field((-5.0, -5.0, -4.0), description="position box (3), lower corner, NED m")
    r_max_ned: Vec3 = Field((30.0, 30.0, 5.0), description="position box (3), upper corner, NED m")
    f_min_ned: Vec3 = Field((-1.0, -1.0, -20.0), description="thrust box (5), lower corner, NED N")
    f_max_ned: Vec3 = Field((1.0, 1.0, -2.0), description="thrust box (5), upper corner, NED N")
    mass_kg: float = Field(1.0, gt=0.0)
    gravity_mps2: float = Field(GRAVITY_MPS2, gt=0.0)
    thrust_min_n: float | None = Field(
        None, ge=0.0, description="F-bar min of the outgoing command; None: |f_max_ned[2]| (paper: 2 N)"
    )
    thrust_max_n: float | None = Field(
        None, gt=0.0, description="F-bar max of the outgoing command; None: |f_min_ned[2]| (paper: 20 N)"
    )
    tilt_max_deg: float | None = Field(
        None, gt=0.0, lt=90.0, description="tilt limit of the outgoing command; None: from the thrust box"
    )
    yaw_deg: float = Field(0.0, description="heading held by the attitude command (0 = North)")
    hover_throttle: float = Field(0.4, gt=0.0, lt=1.0, description="normalized hover throttle")
    slack_penalty: float = Field(
        1.0e4, gt=0.0,
        description="exact-penalty weight of the slacks softening the position and obstacle rows "
        "(per metre of violation); large enough that a feasible QP keeps the paper's hard solution",
    )
    qp_max_iter: int = Field(100, ge=1, le=10000, description="PIQP iteration limit; beyond it: braking")
    qp_solver: Literal["auto", "piqp"] = Field(
        "auto",
        description="solver of the coupled N-E QP (a slanted face binds): 'auto': DAQP when it is "
        "installed (the 'fast' extra), PIQP when it is not or when DAQP fails on a step; 'piqp': PIQP "
        "always. Every other QP is PIQP's (or a certified shortcut); the answers are the same",
    )
    reference_mode: Literal["paper", "hold_at_waypoint"] = Field(
        "paper",
        description="'paper': (20) literally, 'hold_at_waypoint': the decelerated reference stops at w_j",
    )
    # -- beyond the paper (all opt-in; ``profile: recommended`` turns them on, see _PROFILES) ----------
    profile: Literal["paper", "recommended"] = Field(
        "paper",
        description="'paper': the paper's method with its limits; 'recommended': the settings of "
        "RECOMMENDED_PROFILE for every field the configuration does not set itself",
    )
    limits: Literal["config", "vehicle"] = Field(
        "config",
        description="'config': the thrust box f_min_ned/f_max_ned as given; 'vehicle': its lateral "
        "bounds from the tilt limit (tilt_max_deg, else ArduCopter's ANGLE_MAX default 30 deg) and "
        "its upward bound from what the hover throttle says the vehicle can give "
        "(mavguide.guidance.limits.vehicle_limits)",
    )
    response_lag_s: float = Field(
        0.15, ge=0.0, le=2.0,
        description="the vehicle's attitude/thrust response lag to a command (s): used by braking "
        "perception, the waypoint approach and check's flight prediction (0.15 s: with it the design "
        "model predicts the paper mission's closest approach that the real ArduCopter SITL flew, "
        "1.04 m; docs/guidance.md; the recommended profile counts on 0.25 s)",
    )
    delay_compensation: bool = Field(
        False,
        description="predict the state forward to when the command will act (the link's latency both "
        "ways plus input_delay_s; mavguide.guidance.delay) and fly the MPC from there; off: the paper "
        "takes the sample as the state at which the command acts",
    )
    input_delay_s: float = Field(
        0.0, ge=0.0, le=0.5,
        description="delay_compensation: the vehicle's own delay from receiving a command to acting on "
        "it (s), added to the link's (the service measures that with TIMESYNC)",
    )
    brake_fraction: float = Field(
        0.5, gt=0.0, le=1.0,
        description="the share of the lateral thrust box the braking rules count on (the rest is "
        "left to the MPC, weaker rotors and wind)",
    )
    perception_mode: Literal["fixed", "braking"] = Field(
        "fixed",
        description="'fixed': perceive within perception_m (14); 'braking': also within the distance "
        "the vehicle needs to stop from its speed (v^2/2a + v lag) plus perception_margin_m",
    )
    perception_margin_m: float = Field(
        0.5, ge=0.0, description="added to the stopping distance by perception_mode 'braking' (m)")
    approach: Literal["paper", "decelerate"] = Field(
        "paper",
        description="'paper': the reference speed is v-bar up to each waypoint; 'decelerate': slow "
        "into each waypoint so the overshoot stays within overshoot_max_m, and stop at the last",
    )
    overshoot_max_m: float | None = Field(
        None, gt=0.0,
        description="overshoot bound of approach 'decelerate' (m); None: the waypoint's radius lambda",
    )
    detours: bool = Field(
        False,
        description="insert detour waypoints around obstacles a leg crosses, passes within "
        "detour_clearance_m of, or has no qualifying face (16)-(17) for (mavguide.planning.detour)",
    )
    detour_clearance_m: float = Field(
        0.5, ge=0.0, description="the clearance a leg keeps from every obstacle (beyond its margin)")
    detour_over_top: bool = Field(
        False, description="detours may climb over an obstacle when that path is shorter")
    position_jump_m: float | None = Field(
        0.5, gt=0.0,
        description="a sample whose displacement misses T times its mean velocity by more than this (m) "
        "is a position jump (EKF reset, GPS glitch): dx's position part is T times the mean velocity "
        "for that step; None: off",
    )

    @model_validator(mode="before")
    @classmethod
    def _apply_profile(cls, data: object) -> object:
        if isinstance(data, dict) and data.get("profile") == "recommended":
            return {**RECOMMENDED_PROFILE, **data}
        return data

    @model_validator(mode="after")
    def _check_boxes(self) -> GuidanceConfig:
        for name_lo, name_hi in (("r_min_ned", "r_max_ned"), ("f_min_ned", "f_max_ned")):
            lo, hi = getattr(self, name_lo), getattr(self, name_hi)
            if any(a >= b for a, b in zip(lo, hi, strict=True)):
                raise ValueError(f"{name_lo} must be below {name_hi} on every axis")
        from mavguide.guidance.attitude import command_limits  # the core's rule (imports this module)

        command_limits(self)    # ValueError: thrust limits no command can satisfy
        return self

    @classmethod
    def from_user_limits(
        cls, *, tilt_max_deg: float, accel_max_horizontal_mps2: float, thrust_max_n: float,
        thrust_min_n: float, mass_kg: float = 1.0, **kwargs: object
    ) -> GuidanceConfig:
        """Build the thrust box (5) from limits in user units instead of the paper's newtons.

        The horizontal force bound is m * a_max per axis; the vertical bounds are the thrust limits
        (NED: upward thrust is negative D). The tilt limit is carried as given.
        """
        fxy = mass_kg * accel_max_horizontal_mps2
        return cls(
            f_min_ned=(-fxy, -fxy, -thrust_max_n),
            f_max_ned=(fxy, fxy, -thrust_min_n),
            thrust_min_n=thrust_min_n,
            thrust_max_n=thrust_max_n,
            tilt_max_deg=tilt_max_deg,
            mass_kg=mass_kg,
            **kwargs,
        )


# What ``profile: recommended`` sets (each one only where the configuration does not set it). Why each:
# docs/guidance.md, "The recommended profile".
RECOMMENDED_PROFILE: dict[str, object] = {
    "limits": "vehicle",
    "response_lag_s": 0.25,
    "perception_mode": "braking",
    "approach": "decelerate",
    "reference_mode": "hold_at_waypoint",
    "detours": True,
    "delay_compensation": True,
}

M = TypeVar("M", bound=BaseModel)


def format_validation_error(path: str | Path, err: ValidationError) -> str:
    """One line per problem: ``FILE: field.path: message``."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"{path}: {loc}: {e['msg']}")
    return "\n".join(lines)


def load_yaml_file(path: str | Path) -> object:
    """Read a YAML file; any failure becomes a ConfigError naming the file (and line when known)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a file") from None
    except PermissionError:
        raise ConfigError(f"{p}: permission denied") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (not UTF-8)") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read: {e.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"{p}:{where}: invalid YAML: {problem}") from None
    except (ValueError, TypeError, AttributeError, RecursionError) as e:
        # PyYAML's constructors raise these for values it parses but cannot build
        # (an impossible date such as 2001-13-45, nesting too deep for the recursion limit, ...)
        first = str(e).splitlines()[0] if str(e) else ""
        raise ConfigError(f"{p}: invalid YAML value: {type(e).__name__}: {first}") from None


def load_model(path: str | Path, model: type[M], data: object | None = None) -> M:
    """Validate YAML (read from ``path`` unless ``data`` is given) into ``model``, or raise ConfigError."""
    raw = load_yaml_file(path) if data is None else data
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        kind = type(raw).__name__
        raise ConfigError(f"{path}: expected a mapping of settings at the top level, got {kind}")
    try:
        return model.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(format_validation_error(path, e)) from None
