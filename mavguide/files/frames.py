"""Reference points of a flight and the one translation from a file's frame into EKF-origin NED.

Inside mavguide every position is MAVLink local NED around the **EKF origin** (GPS_GLOBAL_ORIGIN,
the frame of LOCAL_POSITION_NED). Three reference points matter, and on a real vehicle they differ
(ArduCopter sets the origin at GPS lock from a noisy fix: 0.67 m east, 0.12 m south and 9 cm above
home in every measured run):

``ekf_origin``
    GPS_GLOBAL_ORIGIN: N = E = D = 0.
``vehicle_home``
    HOME_POSITION: where the vehicle armed / was switched on; relative altitudes (frame 3) are above it.
``mission_home``
    The mission file's home row (line 0 of a Mission Planner file): where the mission was planned.

A file that gives local-NED coordinates (an obstacle file) says which of these it is relative to
(``frame:``), or gives its own ``{lat, lon, alt}``; :meth:`Frames.to_origin_ned` moves such
coordinates into EKF-origin NED by the reference point's NED position (a translation: the tangent
planes of points metres apart differ by micro-radians). Lat/lon positions are global already and
go through :func:`mavguide.files.geodesy.geodetic_to_ned` directly.

Pure: no I/O. The service builds one :class:`Frames` from what the vehicle sent and the mission's
home row, and passes it to the loaders; ``mavguide check`` builds it from ``--origin`` / ``--home``
and the home row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from mavguide.files.geodesy import GeoModel, GeoPoint, geodetic_to_ned
from mavguide.files.mission import Mission, MissionItem

FloatArray = npt.NDArray[np.float64]
FrameName = Literal["mission_home", "vehicle_home", "ekf_origin"]
FrameRef = FrameName | GeoPoint
FRAME_NAMES: tuple[FrameName, ...] = ("mission_home", "vehicle_home", "ekf_origin")
DEFAULT_MAX_HOME_DISTANCE_M = 100.0

_DESCRIPTION: dict[str, str] = {
    "ekf_origin": "EKF origin (GPS_GLOBAL_ORIGIN)",
    "vehicle_home": "vehicle home (HOME_POSITION)",
    "mission_home": "mission home row",
}

__all__ = [
    "DEFAULT_MAX_HOME_DISTANCE_M",
    "FRAME_NAMES",
    "FrameError",
    "FrameName",
    "FrameOffset",
    "FrameRef",
    "Frames",
    "frame_label",
    "frame_offsets",
    "home_row_problem",
    "mission_home_point",
    "missing_reference",
    "offset_lines",
    "resolve_frames",
]


class FrameError(ValueError):
    """A frame that cannot be resolved (its reference point is not known); the message says what to do."""


def missing_reference(frame: FrameRef) -> FrameError:
    """The error for a file in ``frame`` when that frame's reference point is not known."""
    if frame == "vehicle_home":
        return FrameError(
            "frame: vehicle_home, but the vehicle's home (HOME_POSITION) is not known: wait for the "
            "vehicle to send it (mavguide check: give --home lat,lon,alt), or give the frame as "
            "{lat: .., lon: .., alt: ..}"
        )
    if frame == "mission_home":
        return FrameError(
            "frame: mission_home, but the mission has no home row (line 0 of the Mission Planner "
            "file, with its latitude, longitude and altitude) to place these coordinates around: "
            "give the mission a home row, or say frame: ekf_origin, vehicle_home or "
            "{lat: .., lon: .., alt: ..}"
        )
    if isinstance(frame, GeoPoint):
        return FrameError(
            "frame: {lat, lon, alt} needs the EKF origin (mavguide check: give --origin lat,lon,alt "
            "or a mission with a home row)"
        )
    return FrameError(f"frame {frame!r}: its reference point is not known")


def frame_label(frame: FrameRef) -> str:
    """``"mission_home"`` etc., or ``"lat -35.3632610, lon 149.1652300, alt 584.00 m AMSL"``."""
    if isinstance(frame, GeoPoint):
        return f"lat {frame.lat_deg:.7f}, lon {frame.lon_deg:.7f}, alt {frame.alt_m:.2f} m AMSL"
    return str(frame)


def _fmt_point(p: GeoPoint) -> str:
    return f"{p.lat_deg:.7f}, {p.lon_deg:.7f}, {p.alt_m:.2f} m AMSL"


@dataclass(frozen=True)
class Frames:
    """The reference points of one flight (geodetic, alt AMSL) and the geodesy model that relates them.

    ``vehicle_home`` / ``mission_home`` are None when not known (no HOME_POSITION yet; a mission
    without a home row). Every ``*_ned`` is the point's position in EKF-origin NED (metres, D down).
    """

    ekf_origin: GeoPoint
    vehicle_home: GeoPoint | None = None
    mission_home: GeoPoint | None = None
    model: GeoModel = "wgs84"

    @classmethod
    def coincident(cls, point: GeoPoint, model: GeoModel = "wgs84") -> Frames:
        """All three reference points at ``point``: what callers that know only one point mean."""
        return cls(ekf_origin=point, vehicle_home=point, mission_home=point, model=model)

    # -- positions in EKF-origin NED -----------------------------------------------------------------
    def ned(self, point: GeoPoint) -> FloatArray:
        """A geodetic point (alt AMSL) in EKF-origin NED."""
        return geodetic_to_ned(point.lat_deg, point.lon_deg, point.alt_m, self.ekf_origin, model=self.model)

    def ekf_origin_ned(self) -> FloatArray:
        return np.zeros(3)

    def vehicle_home_ned(self) -> FloatArray | None:
        return None if self.vehicle_home is None else self.ned(self.vehicle_home)

    def mission_home_ned(self) -> FloatArray | None:
        return None if self.mission_home is None else self.ned(self.mission_home)

    # -- a file's frame ------------------------------------------------------------------------------
    def default_frame(self) -> FrameName:
        """The frame of a file that does not say: the mission's home row if known, else the EKF origin."""
        return "mission_home" if self.mission_home is not None else "ekf_origin"

    def reference(self, frame: FrameRef) -> GeoPoint:
        """The geodetic reference point of ``frame``; FrameError if it is not known."""
        if isinstance(frame, GeoPoint):
            return frame
        if frame == "ekf_origin":
            return self.ekf_origin
        if frame == "vehicle_home":
            if self.vehicle_home is None:
                raise missing_reference(frame)
            return self.vehicle_home
        if frame == "mission_home":
            if self.mission_home is None:
                raise missing_reference(frame)
            return self.mission_home
        raise FrameError(f"unknown frame {frame!r}: use one of {', '.join(FRAME_NAMES)} or {{lat, lon, alt}}")

    def reference_ned(self, frame: FrameRef) -> FloatArray:
        """``frame``'s reference point in EKF-origin NED (the translation of its coordinates)."""
        if frame == "ekf_origin":
            return np.zeros(3)
        return self.ned(self.reference(frame))

    def to_origin_ned(self, p_local: npt.ArrayLike, frame: FrameRef) -> FloatArray:
        """Local-NED coordinates relative to ``frame`` (shape (..., 3)) -> EKF-origin NED."""
        return np.asarray(p_local, dtype=float) + self.reference_ned(frame)

    def ground_d(self) -> float | None:
        """D of the ground under the mission as far as the frames know it: the vehicle's home, else the
        mission's home row, else None (unknown; see :func:`mavguide.files.plan.mission_box`)."""
        for p in (self.vehicle_home, self.mission_home):
            if p is not None:
                return float(self.ned(p)[2])
        return None


def resolve_frames(
    frames: Frames | None, origin: GeoPoint | None, model: GeoModel | None
) -> tuple[Frames | None, GeoModel]:
    """What a loader places its file with, from its ``frames`` / ``origin`` / ``model`` arguments.

    ``frames`` given: it (``origin`` and ``model`` must be None or agree with it). Otherwise the older
    call: ``origin`` stands for all three reference points (:meth:`Frames.coincident`), or None when
    no point is known at all; ``model`` defaults to "wgs84". ValueError for arguments that disagree.
    """
    if frames is None:
        m: GeoModel = model or "wgs84"
        return (Frames.coincident(origin, m) if origin is not None else None), m
    if origin is not None and origin != frames.ekf_origin:
        raise ValueError("give either frames or origin (or an origin equal to frames.ekf_origin)")
    if model is not None and model != frames.model:
        raise ValueError(f"model {model!r} differs from frames.model {frames.model!r}")
    return frames, frames.model


def mission_home_point(
    mission: Mission | MissionItem | None, *, relative_to: GeoPoint | None = None
) -> GeoPoint | None:
    """The mission's home row as a GeoPoint, or None (no home row, or its latitude/longitude are 0, 0).

    A home row in frame 0 / 5 carries its altitude AMSL. One in frame 3 / 6 (relative to home, as in
    the 4belito file) has no altitude of its own: it is taken as ``relative_to``'s altitude plus the
    row's (normally 0); without ``relative_to`` the home row is not usable (None). Other frames: None.
    """
    row = mission.home if isinstance(mission, Mission) else mission
    if row is None or (row.x == 0.0 and row.y == 0.0):
        return None
    if row.frame in (0, 5):
        return GeoPoint(row.x, row.y, row.z)
    if row.frame in (3, 6) and relative_to is not None:
        return GeoPoint(row.x, row.y, relative_to.alt_m + row.z)
    return None


@dataclass(frozen=True)
class FrameOffset:
    """Where ``point`` lies seen from ``seen_from``, in NED metres (axes of ``seen_from``'s tangent plane)."""

    point: str
    seen_from: str
    n_m: float
    e_m: float
    d_m: float

    @property
    def horizontal_m(self) -> float:
        return math.hypot(self.n_m, self.e_m)

    def as_dict(self) -> dict[str, float | str]:
        return {
            "point": self.point,
            "from": self.seen_from,
            "n_m": self.n_m,
            "e_m": self.e_m,
            "d_m": self.d_m,
            "horizontal_m": self.horizontal_m,
        }


def _offset(frames: Frames, point: str, p: GeoPoint, seen_from: str, ref: GeoPoint) -> FrameOffset:
    v = geodetic_to_ned(p.lat_deg, p.lon_deg, p.alt_m, ref, model=frames.model)
    return FrameOffset(point, seen_from, float(v[0]), float(v[1]), float(v[2]))


def frame_offsets(frames: Frames) -> list[FrameOffset]:
    """The offsets between the known reference points: vehicle home and home row from the EKF origin,
    and the home row from the vehicle home."""
    out: list[FrameOffset] = []
    o, vh, mh = frames.ekf_origin, frames.vehicle_home, frames.mission_home
    if vh is not None:
        out.append(_offset(frames, "vehicle_home", vh, "ekf_origin", o))
    if mh is not None:
        out.append(_offset(frames, "mission_home", mh, "ekf_origin", o))
        if vh is not None:
            out.append(_offset(frames, "mission_home", mh, "vehicle_home", vh))
    return out


def offset_lines(frames: Frames) -> list[str]:
    """Human lines: each reference point and its offsets (N, E, D metres and the horizontal distance)."""
    lines = [f"{_DESCRIPTION['ekf_origin']}: {_fmt_point(frames.ekf_origin)}"]
    offsets = frame_offsets(frames)
    for name, p in (("vehicle_home", frames.vehicle_home), ("mission_home", frames.mission_home)):
        if p is None:
            lines.append(f"{_DESCRIPTION[name]}: not known")
            continue
        parts = [
            f"N {f.n_m:+.2f} E {f.e_m:+.2f} D {f.d_m:+.2f} m from the "
            f"{_DESCRIPTION[f.seen_from].split(' (')[0]} ({f.horizontal_m:.2f} m horizontally)"
            for f in offsets
            if f.point == name
        ]
        lines.append(f"{_DESCRIPTION[name]}: {_fmt_point(p)}; " + "; ".join(parts))
    return lines


def home_row_problem(frames: Frames, max_distance_m: float = DEFAULT_MAX_HOME_DISTANCE_M) -> str | None:
    """Why the mission must not be flown here, or None: its home row lies more than ``max_distance_m``
    (horizontally) from the vehicle's home, so it was planned for another field. None also when either
    point is unknown (nothing to compare)."""
    if not (math.isfinite(max_distance_m) and max_distance_m > 0):
        raise ValueError(f"the home distance limit must be a positive number of metres, got {max_distance_m}")
    mh, vh = frames.mission_home, frames.vehicle_home
    if mh is None or vh is None:
        return None
    f = _offset(frames, "mission_home", mh, "vehicle_home", vh)
    if f.horizontal_m <= max_distance_m:
        return None
    return (
        f"the mission's home row ({_fmt_point(mh)}) is {f.horizontal_m:.1f} m from the vehicle's home "
        f"({_fmt_point(vh)}), more than {max_distance_m:g} m: this mission was planned for another "
        "field; load the mission made for this one (or move its home row here and check every waypoint)"
    )
