"""ServiceConfig: the YAML configuration of ``mavguide run`` (pydantic, errors name file and field).

Paths in the file (mission, obstacles, fence, log directory) are relative to the config file's folder.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from mavguide.config import ConfigError, GuidanceConfig, load_model

# ArduCopter custom_mode numbers (ArduCopter/mode.h)
COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9,
    "POSHOLD": 16, "BRAKE": 17, "GUIDED_NOGPS": 20,
}
GUIDED_MODES = (COPTER_MODES["GUIDED"], COPTER_MODES["GUIDED_NOGPS"])
GPS_MODES = ("LOITER", "BRAKE", "RTL", "GUIDED")


def mode_name(number: int) -> str:
    for k, v in COPTER_MODES.items():
        if v == number:
            return k
    return f"mode {number}"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LinkConfig(_Section):
    connection: str = Field("udpout:127.0.0.1:14550", description="pymavlink connection string")
    baud: int = Field(115200, gt=0, le=20_000_000, description="serial baud rate (serial devices only)")
    system_id: int = Field(1, ge=1, le=255, description="our own MAVLink system id")
    component_id: int = Field(191, ge=1, le=255, description="our component id (191 = onboard computer)")
    target_system: int = Field(1, ge=1, le=255, description="the vehicle's system id (others are ignored)")
    target_component: int = Field(1, ge=0, le=255)
    heartbeat_timeout_s: float = Field(3.0, gt=0.0, le=60.0,
                                       description="nothing at all heard from the vehicle for this many "
                                       "vehicle seconds (at least 2 wall s) = link lost")
    time_scale: float = Field(
        1.0, gt=0.0, le=100.0,
        description="vehicle seconds per wall second (a SITL's speedup); scales wall timeouts"
    )
    signing_key_file: str | None = Field(
        None, description="MAVLink 2 signing key file: 32 raw bytes or 64 hex digits, chmod 600; "
        "everything sent is signed")
    require_signed: bool | None = Field(
        None,
        description="accept only correctly signed messages from the vehicle; None: yes when a key is set")

    allow_all_interfaces: bool = Field(
        False, description="allow listening on every interface (udpin:0.0.0.0:...); off: refused")

    @field_validator("connection")
    @classmethod
    def _not_empty(cls, v: str) -> str:
        v = v.strip()
        if not v:
            raise ValueError("must not be empty")
        return v

    @model_validator(mode="after")
    def _no_wildcard(self) -> LinkConfig:
        kind, _, rest = self.connection.partition(":")
        if kind in ("udpin", "udp", "tcpin") and not self.allow_all_interfaces:
            host = rest.rpartition(":")[0].strip("[]")
            if host in ("", "0.0.0.0", "::"):
                raise ValueError(
                    f"connection {self.connection!r} listens on every interface; give an address such as "
                    f"{kind}:127.0.0.1:PORT, or set link.allow_all_interfaces: true")
        if self.require_signed and self.signing_key_file is None:
            raise ValueError("require_signed: true needs a key: set link.signing_key_file")
        return self

    @property
    def signed_only(self) -> bool:
        """Incoming messages must be signed (a key is set and require_signed is not false)."""
        return self.signing_key_file is not None and self.require_signed is not False


class MissionConfig(_Section):
    source: Literal["file", "vehicle"] = Field(
        "file", description="file: mission.file. vehicle: download the mission and the fence the vehicle "
        "holds (MAVLink mission protocol) before taking control, as a ground station uploaded them")
    file: str | None = Field(None, description="Mission Planner waypoint file (QGC WPL 110) or "
                             "QGroundControl .plan; needed with source: file")
    obstacles: str | None = Field(None, description="obstacle YAML file")
    fence: str | None = Field(None, description="Mission Planner fence file (or a .plan's geofence); "
                              "with source: vehicle the vehicle's fence is flown instead")
    box_margin_m: float = Field(5.0, gt=0.0, le=10_000.0,
                                description="position box = mission bounding box + this")
    max_speed_mps: float | None = Field(None, gt=0.0, le=100.0, description="cap on the mission's speeds")
    min_height_m: float = Field(
        0.5, ge=0.0, le=1000.0, description="the position box's bottom above the ground under the mission: "
        "only the take-off (and a LAND/RTL hand-over) fly lower")
    max_home_distance_m: float = Field(
        100.0, gt=0.0, le=1e6, description="a mission whose home row is farther than this from the "
        "vehicle's home is refused (the wrong mission for this field)")
    predict: bool = Field(
        True, description="before taking control, fly the plan on the design model (as mavguide check "
        "does) and refuse it when the predicted flight enters an obstacle or its margin")
    vehicle_poll_s: float = Field(
        3.0, ge=0.5, le=600.0, description="source: vehicle, while waiting for the pilot: download the "
        "vehicle's plan again this often (s) and plan the new one if it changed; never in flight")

    @model_validator(mode="after")
    def _one_source(self) -> MissionConfig:
        if self.source == "file" and not self.file:
            raise ValueError("file: a mission file is needed (or source: vehicle)")
        if self.source == "vehicle" and self.file:
            raise ValueError("source: vehicle downloads the mission: remove file (or use source: file)")
        if self.source == "vehicle" and self.fence:
            raise ValueError("source: vehicle flies the vehicle's own fence: remove fence (upload it to the "
                             "vehicle instead)")
        return self


class VehicleConfig(_Section):
    autopilot: Literal["auto", "ardupilot", "px4"] = Field(
        "auto", description="the autopilot's MAVLink dialect of modes, thrust and arming "
        "(mavguide.service.autopilot; docs/px4.md); auto: from its HEARTBEAT (3 ArduPilot, 12 PX4); "
        "a vehicle whose heartbeat says another autopilot is refused")
    mass_kg: float | None = Field(None, gt=0.0, le=10_000.0, description="None: guidance.mass_kg")
    hover_throttle: float | None = Field(
        None, gt=0.0, lt=1.0, description="normalized hover throttle; None: read MOT_THST_HOVER (PX4: start "
        "from MPC_THR_HOVER and measure it in the take-off's climb)"
    )
    angle_max_deg: float | None = Field(
        None, gt=0.0, lt=90.0, description="the vehicle's lean-angle limit; None: read ANGLE_MAX (cdeg) or, "
        "on ArduPilot 4.7 and later, ATC_ANGLE_MAX (deg); no tilt beyond it is ever commanded")
    angle_boost: Literal["auto", "on", "off"] = Field(
        "auto", description="the vehicle divides our thrust by cos(tilt) (ArduCopter ATC_ANGLE_BOOST): "
        "send thrust x cos(tilt) to undo it; auto: read ATC_ANGLE_BOOST (unreadable: off)")

    set_origin: tuple[float, float, float] | None = Field(
        None, description="GPS-denied flight: \"LAT,LON,ALT\" (degrees, degrees, metres AMSL). When the "
        "vehicle has no EKF origin, send SET_GPS_GLOBAL_ORIGIN with it and wait for GPS_GLOBAL_ORIGIN, so "
        "global (lat/lon) missions, obstacles and fences can be placed. Never sent to a vehicle that has "
        "an origin. None: a vehicle without an origin flies local-NED missions only")
    set_home: bool = Field(
        False, description="with set_origin: also set the vehicle's home there (SET_HOME_POSITION) when it "
        "has none, and wait for HOME_POSITION")

    @field_validator("angle_boost", mode="before")
    @classmethod
    def _yaml_on_off(cls, v: object) -> object:
        # YAML 1.1 reads a bare on / off as true / false
        return {True: "on", False: "off"}.get(v, v) if isinstance(v, bool) else v

    @field_validator("set_origin", mode="before")
    @classmethod
    def _lat_lon_alt(cls, v: object) -> object:
        """\"LAT,LON,ALT\" (or a list of three numbers) -> (lat, lon, alt), range-checked."""
        if v is None:
            return None
        parts: list[object]
        if isinstance(v, str):
            parts = [p.strip() for p in v.split(",")]
        elif isinstance(v, list | tuple):
            parts = list(v)
        else:
            raise ValueError(f"expected \"LAT,LON,ALT\", got {v!r}")
        if len(parts) != 3:
            raise ValueError(f"expected three numbers \"LAT,LON,ALT\", got {v!r}")
        try:
            lat, lon, alt = (float(p) for p in parts)     # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ValueError(f"expected three numbers \"LAT,LON,ALT\", got {v!r}") from None
        if not all(math.isfinite(x) for x in (lat, lon, alt)):
            raise ValueError(f"not finite: {v!r}")
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 <= alt <= 10_000.0):
            raise ValueError(f"latitude in [-90, 90], longitude in [-180, 180] degrees, altitude in "
                             f"[-1000, 10000] m AMSL; got {v!r}")
        return (lat, lon, alt)

    @model_validator(mode="after")
    def _home_needs_origin(self) -> VehicleConfig:
        if self.set_home and self.set_origin is None:
            raise ValueError("set_home needs set_origin (the home is set at the origin given there)")
        return self


class BehaviourConfig(_Section):
    mode: Literal["GUIDED_NOGPS", "GUIDED"] = "GUIDED_NOGPS"
    arm: Literal["auto", "pilot"] = Field("auto", description="arm and switch mode ourselves, or wait")
    end: Literal["mission", "hover", "land", "rtl"] = Field(
        "mission", description="at the last waypoint: what the mission file says, or override"
    )
    set_guid_options: bool = Field(False, description="set GUID_OPTIONS bit 3 (thrust as thrust) if unset")
    resume: bool = Field(False, description="resume commanding when guided mode comes back")
    exit_when_hovering_s: float | None = Field(
        None, gt=0.0, le=1e6, description="exit 0 after hovering at the last waypoint this long (demo, tests)"
    )


class TakeoffConfig(_Section):
    """The bounded take-off from the ground (mavguide.guidance.takeoff) before the MPC flies."""

    climb_mps: float = Field(1.0, gt=0.0, le=5.0, description="climb rate asked during the take-off, m/s; "
                             "it slows down before the first waypoint's height (or NAV_TAKEOFF's)")
    handover_height_m: float | None = Field(
        None, gt=0.0, le=1000.0, description="height above the take-off ground where the MPC takes over; "
        "None: 0.1 m below the first waypoint's height")
    timeout_s: float = Field(15.0, gt=0.0, le=600.0, description="vehicle seconds from the start of the "
                             "take-off (arming delay and spool-up included) to airborne, else failsafe")


class FailsafeConfig(_Section):
    mode: Literal["LAND", "LOITER", "BRAKE", "RTL"] = Field("LAND", description="LOITER/BRAKE/RTL need GPS; "
                                                                     "PX4: AUTO.LAND/LOITER/RTL, no BRAKE")
    stale_position_s: float = Field(0.5, gt=0.0, le=60.0,
                                    description="vehicle seconds without a position sample")
    max_solver_failures: int = Field(10, ge=1, le=100_000,
                                     description="consecutive braking steps before the failsafe")


class LogConfig(_Section):
    directory: str | None = Field("logs", description="flight logs (CSV, NPZ, tlog); None: no logs")
    tlog: bool = True


class TelemetryConfig(_Section):
    """NAMED_VALUE_FLOAT to the ground station (mavguide.service.telemetry lists the values)."""

    enabled: bool = Field(True, description="send the guidance's values as NAMED_VALUE_FLOAT")
    rate_hz: float = Field(2.0, ge=0.2, le=10.0, description="sends per second of vehicle time")
    names: dict[str, str] = Field(
        default_factory=dict, description="rename values: key (waypoint, wp_dist, clearance, avoiding, "
        "solve_ms, status, phase) -> name on the wire, 1 to 10 printable ASCII characters")

    @field_validator("names")
    @classmethod
    def _names(cls, v: dict[str, str]) -> dict[str, str]:
        from mavguide.service.telemetry import DEFAULT_NAMES

        unknown = sorted(set(v) - set(DEFAULT_NAMES))
        if unknown:
            raise ValueError(f"unknown value(s) {', '.join(unknown)}: the values are "
                             f"{', '.join(DEFAULT_NAMES)}")
        for key, name in v.items():
            if not (1 <= len(name) <= 10 and name.isascii() and name.isprintable()):
                raise ValueError(f"{key}: {name!r} is not 1 to 10 printable ASCII characters")
        final = {**DEFAULT_NAMES, **v}
        twice = sorted({n for n in final.values() if list(final.values()).count(n) > 1})
        if twice:
            raise ValueError(f"the name(s) {', '.join(twice)} would be sent for two values")
        return v


class ServiceConfig(_Section):
    link: LinkConfig = LinkConfig()
    mission: MissionConfig
    guidance: GuidanceConfig = GuidanceConfig()
    vehicle: VehicleConfig = VehicleConfig()
    behaviour: BehaviourConfig = BehaviourConfig()
    takeoff: TakeoffConfig = TakeoffConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    log: LogConfig = LogConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    base_dir: str = Field(".", description="folder that relative paths are relative to (set by the loader)")

    def path(self, p: str) -> Path:
        q = Path(p).expanduser()
        return q if q.is_absolute() else Path(self.base_dir) / q

    @model_validator(mode="after")
    def _px4_can_fly_it(self) -> ServiceConfig:
        if self.vehicle.autopilot == "px4":
            problem = px4_config_problem(self)
            if problem is not None:
                raise ValueError(problem)
        return self

    @property
    def guided_mode(self) -> int:
        """ArduCopter's number of behaviour.mode (the service asks its autopilot adapter)."""
        return COPTER_MODES[self.behaviour.mode]

    @property
    def failsafe_mode(self) -> int:
        return COPTER_MODES[self.failsafe.mode]


#: the failsafe.mode settings PX4 has: AUTO.LAND, AUTO.LOITER, AUTO.RTL (BRAKE has none)
PX4_FAILSAFE_MODES = ("LAND", "LOITER", "RTL")


def px4_config_problem(cfg: ServiceConfig) -> str | None:
    """What of the configuration PX4 cannot fly (a sentence saying what to change), or None."""
    if cfg.failsafe.mode not in PX4_FAILSAFE_MODES:
        return (f"failsafe.mode {cfg.failsafe.mode} has no PX4 equivalent (PX4 has AUTO.LAND, AUTO.LOITER "
                f"and AUTO.RTL): set failsafe.mode to LAND, LOITER or RTL")
    if cfg.vehicle.angle_boost == "on":
        return "vehicle.angle_boost: on is ArduCopter's ATC_ANGLE_BOOST; PX4 does not boost: remove it"
    if cfg.behaviour.set_guid_options:
        return "behaviour.set_guid_options is ArduCopter's GUID_OPTIONS; PX4 has none: remove it"
    return None


def load_service_config(
    path: str | Path, overrides: Mapping[str, Mapping[str, object]] | None = None
) -> ServiceConfig:
    """Read and validate a service YAML file; raises ConfigError (file, field, problem).

    Also refused here, so that ``--check-config`` sees it: numbers that are NaN or infinite, files
    that are not there, and a signing key file that is unusable or readable by others.

    ``overrides`` (section -> settings, e.g. ``{"mission": {"file": "/abs/m.waypoints"}}``: the command
    line's) replace the file's settings of the same name, or fill a section the file does not have;
    relative paths in them would be relative to the config file's folder, so give them absolute.
    """
    from mavguide.config import load_yaml_file
    from mavguide.service.signing import SigningKeyError, load_signing_key

    try:
        raw = load_yaml_file(path)
    except ConfigError:
        raise
    except (ValueError, TypeError, AttributeError, RecursionError) as e:
        # PyYAML lets some constructor errors through (a date such as 2001-13-01, !!float 'x', deep nesting)
        raise ConfigError(f"{path}: invalid YAML: {type(e).__name__}: {str(e)[:200]}") from None
    bad = _non_finite(raw)
    if bad:
        raise ConfigError("\n".join(f"{path}: {loc}: not a finite number" for loc in bad))
    if isinstance(raw, dict) and "base_dir" in raw:
        raise ConfigError(f"{path}: base_dir: not a setting (paths are relative to the config file)")
    if raw is None and overrides:
        raw = {}
    if isinstance(raw, dict):
        raw = {**raw, "base_dir": str(Path(path).resolve().parent)}
        for section, settings in (overrides or {}).items():
            old = raw.get(section)
            if old is None or isinstance(old, dict):  # anything else: the file's error is reported
                raw[section] = {**(old or {}), **settings}
    cfg = load_model(path, ServiceConfig, data=raw if raw is not None else {})
    for name in ("file", "obstacles", "fence"):
        p = getattr(cfg.mission, name)
        if p is not None and not _is_file(cfg, p):
            raise ConfigError(f"{path}: mission.{name}: file not found: {_resolved(cfg, p) or p}")
    if cfg.link.signing_key_file is not None:
        key_path = _resolved(cfg, cfg.link.signing_key_file)
        if key_path is None:
            where = cfg.link.signing_key_file
            raise ConfigError(f"{path}: link.signing_key_file: not a usable path: {where!r}")
        try:
            load_signing_key(key_path)
        except SigningKeyError as e:
            raise ConfigError(f"{path}: link.signing_key_file: {e}") from None
        cfg = cfg.model_copy(update={"link": cfg.link.model_copy(update={"signing_key_file": str(key_path)})})
    return cfg


def _resolved(cfg: ServiceConfig, p: str) -> Path | None:
    try:
        return cfg.path(p)
    except (RuntimeError, ValueError, OSError):  # "~nobody/x": no such home
        return None


def _is_file(cfg: ServiceConfig, p: str) -> bool:
    q = _resolved(cfg, p)
    try:
        return q is not None and q.is_file()
    except (OSError, ValueError):  # embedded NUL, name too long
        return False


def _non_finite(raw: object, loc: str = "") -> list[str]:
    """Dotted locations of NaN / inf floats anywhere in a parsed YAML document."""
    if isinstance(raw, float):
        return [] if math.isfinite(raw) else [loc or "(top level)"]
    if isinstance(raw, dict):
        return [x for k, v in raw.items() for x in _non_finite(v, f"{loc}.{k}" if loc else str(k))]
    if isinstance(raw, list):
        return [x for i, v in enumerate(raw) for x in _non_finite(v, f"{loc}.{i}" if loc else str(i))]
    return []
