"""The whole SITL (autopilot, link, physics) in the test's own process, stepped on simulated time.

No wall clock and no sockets in use (the link binds a port on 127.0.0.1 that no one talks to):
:class:`Sim` steps :class:`sitl.server.Sitl` one physics step at a time and gives commands to its
autopilot directly, as the link would after decoding a MAVLink message. What a test reads back is
what the vehicle reports: :meth:`Sim.reported` is the state in the autopilot's frame (what
LOCAL_POSITION_NED / ATTITUDE carry), :meth:`Sim.truth` the physics' state around home.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from sitl.autopilot import Mode, VehicleState
from sitl.server import Sitl, SitlConfig

GUIDED_NOGPS = int(Mode.GUIDED_NOGPS)


def q_euler_deg(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> list[float]:
    """ZYX Euler angles in degrees -> quaternion (w, x, y, z), written out here (not the SITL's helper)."""
    cr, sr = math.cos(math.radians(roll) / 2), math.sin(math.radians(roll) / 2)
    cp, sp = math.cos(math.radians(pitch) / 2), math.sin(math.radians(pitch) / 2)
    cy, sy = math.cos(math.radians(yaw) / 2), math.sin(math.radians(yaw) / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def yaw_deg_of(q: Any) -> float:
    w, x, y, z = (float(c) for c in q)
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class Sim:
    """One SITL stepped in-process (see the module docstring). ``cfg`` keywords go to SitlConfig."""

    def __init__(self, **cfg: Any) -> None:
        cfg.setdefault("udp", ("127.0.0.1", 0))
        self.out = io.StringIO()
        self.sitl = Sitl(SitlConfig(**cfg), out=self.out)
        self._target: tuple[list[float], float] | None = None
        self._target_every = 5  # re-send the attitude target every autopilot tick (100 Hz)
        #: simulated time of the arming (set by the tests)
        self.t_arm = math.nan

    # --- time ---------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated seconds since boot."""
        return self.sitl.t_s

    def step(self) -> None:
        s = self.sitl
        if self._target is not None and s._step_i % self._target_every == 0:
            q, thrust = self._target
            s.ap.attitude_target(7, q, [0.0, 0.0, 0.0], thrust)
        s.step()

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.sitl.dt_s)):
            self.step()

    def run_until(self, cond: Callable[[Sim], bool], max_s: float, what: str = "condition") -> float:
        """Step until ``cond(self)``; returns the simulated time; fails after ``max_s`` more seconds."""
        end = self.t + max_s
        while self.t < end:
            if cond(self):
                return self.t
            self.step()
        raise AssertionError(f"{what} not within {max_s} simulated s (t = {self.t:.2f} s)")

    # --- commands, as the link gives them -----------------------------------------------------------
    def fly(self, q: list[float] | None, thrust: float = 0.5) -> None:
        """Keep sending SET_ATTITUDE_TARGET (mask 7) with this target; None stops sending."""
        self._target = None if q is None else (list(q), float(thrust))

    def arm(self, force: float = 0.0) -> int:
        return self.sitl.ap.arm(True, force)

    def set_mode(self, mode: int) -> int:
        return self.sitl.ap.set_mode(mode)

    def param(self, name: str, value: float) -> None:
        assert self.sitl.ap.param_set(name, value)

    # --- what it reports ------------------------------------------------------------------------------
    def reported(self) -> VehicleState:
        return self.sitl.state()

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_ned, v_ned) of the physics, NED around home."""
        return self.sitl.quad.p_ned[0].copy(), self.sitl.quad.v_ned[0].copy()

    @property
    def landed_state(self) -> int:
        return int(self.sitl.ap.landed_state)

    def output(self) -> str:
        return self.out.getvalue()

    def texts(self) -> list[str]:
        """The STATUSTEXTs the autopilot and the world said so far (from the SITL's stdout lines)."""
        return [line.split("] ", 1)[1] for line in self.output().splitlines() if "] " in line]

    def close(self) -> None:
        self.sitl.close()

    def __enter__(self) -> Sim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
