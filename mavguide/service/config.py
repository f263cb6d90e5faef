"""ServiceConfig: the YAML configuration of ``mavguide run`` (pydantic, errors name file and field).

Paths in the file (mission, obstacles, fence, log directory) are relative to the config file's folder.
"""

from __future__ import annotations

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
    baud: int = Field(115200, gt=0, description="serial baud rate (serial devices only)")
    system_id: int = Field(1, ge=1, le=255, description="our own MAVLink system id")
    component_id: int = Field(191, ge=1, le=255, description="our component id (191 = onboard computer)")
    target_system: int = Field(1, ge=1, le=255, description="the vehicle's system id (others are ignored)")
    target_component: int = Field(1, ge=0, le=255)
    heartbeat_timeout_s: float = Field(3.0, gt=0.0, description="no vehicle heartbeat this long = link lost")
    time_scale: float = Field(
        1.0, gt=0.0, description="vehicle seconds per wall second (a SITL's speedup); scales wall timeouts"
    )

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
        return self


class MissionConfig(_Section):
    file: str = Field(..., description="Mission Planner waypoint file (QGC WPL 110)")
    obstacles: str | None = Field(None, description="obstacle YAML file")
    fence: str | None = Field(None, description="Mission Planner fence file")
    box_margin_m: float = Field(5.0, gt=0.0, description="position box = mission bounding box + this")
    max_speed_mps: float | None = Field(None, gt=0.0, description="cap on the mission's speeds")


class VehicleConfig(_Section):
    mass_kg: float | None = Field(None, gt=0.0, description="None: guidance.mass_kg")
    hover_throttle: float | None = Field(
        None, gt=0.0, lt=1.0, description="normalized hover throttle; None: read MOT_THST_HOVER"
    )


class BehaviourConfig(_Section):
    mode: Literal["GUIDED_NOGPS", "GUIDED"] = "GUIDED_NOGPS"
    arm: Literal["auto", "pilot"] = Field("auto", description="arm and switch mode ourselves, or wait")
    end: Literal["mission", "hover", "land", "rtl"] = Field(
        "mission", description="at the last waypoint: what the mission file says, or override"
    )
    set_guid_options: bool = Field(False, description="set GUID_OPTIONS bit 3 (thrust as thrust) if unset")
    resume: bool = Field(False, description="resume commanding when guided mode comes back")
    exit_when_hovering_s: float | None = Field(
        None, gt=0.0, description="exit 0 after hovering at the last waypoint this long (demo, tests)"
    )


class FailsafeConfig(_Section):
    mode: Literal["LAND", "LOITER", "BRAKE", "RTL"] = Field("LAND", description="LOITER/BRAKE/RTL need GPS")
    stale_position_s: float = Field(0.5, gt=0.0, description="vehicle seconds without a position sample")
    max_solver_failures: int = Field(10, ge=1, description="consecutive braking steps before the failsafe")


class LogConfig(_Section):
    directory: str | None = Field("logs", description="flight logs (CSV, NPZ, tlog); None: no logs")
    tlog: bool = True


class ServiceConfig(_Section):
    link: LinkConfig = LinkConfig()
    mission: MissionConfig
    guidance: GuidanceConfig = GuidanceConfig()
    vehicle: VehicleConfig = VehicleConfig()
    behaviour: BehaviourConfig = BehaviourConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    log: LogConfig = LogConfig()
    base_dir: str = Field(".", description="folder that relative paths are relative to (set by the loader)")

    def path(self, p: str) -> Path:
        q = Path(p).expanduser()
        return q if q.is_absolute() else Path(self.base_dir) / q

    @property
    def guided_mode(self) -> int:
        return COPTER_MODES[self.behaviour.mode]

    @property
    def failsafe_mode(self) -> int:
        return COPTER_MODES[self.failsafe.mode]


def load_service_config(path: str | Path) -> ServiceConfig:
    """Read and validate a service YAML file; raises ConfigError (file, field, problem)."""
    from mavguide.config import load_yaml_file

    raw = load_yaml_file(path)
    if isinstance(raw, dict) and "base_dir" in raw:
        raise ConfigError(f"{path}: base_dir: not a setting (paths are relative to the config file)")
    if isinstance(raw, dict):
        raw = {**raw, "base_dir": str(Path(path).resolve().parent)}
    cfg = load_model(path, ServiceConfig, data=raw if raw is not None else {})
    for name in ("file", "obstacles", "fence"):
        p = getattr(cfg.mission, name)
        if p is not None and not cfg.path(p).is_file():
            raise ConfigError(f"{path}: mission.{name}: file not found: {cfg.path(p)}")
    return cfg
