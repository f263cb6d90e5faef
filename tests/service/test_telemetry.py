"""NAMED_VALUE_FLOAT telemetry (issue 11 part 4): the values, their rate in vehicle time, the names."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mavguide.guidance.polytope import Polytope
from mavguide.guidance.types import Command, SolverStatus
from mavguide.service.telemetry import DEFAULT_NAMES, TelemetrySender, telemetry_values


def command(**kw: Any) -> Command:
    base: dict[str, Any] = dict(accel_ned=np.zeros(3), force_ned=np.zeros(3),
                                q_frd2ned=np.array([1.0, 0, 0, 0]), thrust=0.4, waypoint_index=1,
                                avoiding=True, finished=False,
                                solver_status=SolverStatus.SOFTENED, solve_time_s=0.00125,
                                constraint_violation=0.0)
    return Command(**{**base, **kw})


WPS = np.array([[0.0, 0.0, -1.0], [4.0, 0.0, -1.0], [4.0, 4.0, -1.0]])
# a box 1 m north-east of the point (3, 3, -1): its nearest corner (4, 4) is sqrt(2) m away
BOX = Polytope.box([4.0, 4.0, -3.0], [5.0, 5.0, 0.0], name="box")
FAR = Polytope.box([10.0, 10.0, -3.0], [11.0, 11.0, 0.0], name="far")


def test_the_values_of_one_tick_by_hand() -> None:
    v = telemetry_values(command(), "flying", [3.0, 3.0, -1.0], WPS, [FAR, BOX])
    assert v["waypoint"] == 2.0                                   # index 1, shown 1-based
    assert v["wp_dist"] == pytest.approx(np.hypot(1.0, 3.0))      # (3, 3) -> w2 (4, 0)
    assert v["clearance"] == pytest.approx(np.sqrt(2.0))          # the nearer box's corner
    assert v["avoiding"] == 1.0
    assert v["solve_ms"] == pytest.approx(1.25)
    assert v["status"] == 2.0                                     # softened
    assert v["phase"] == 2.0                                      # flying
    none = telemetry_values(command(avoiding=False), "takeoff", [0, 0, 0], WPS, [])
    assert none["clearance"] == -1.0 and none["avoiding"] == 0.0 and none["phase"] == 1.0
    assert set(v) == set(DEFAULT_NAMES)


def test_the_sender_keeps_its_rate_in_vehicle_time_and_uses_the_names() -> None:
    sent: list[tuple[int, str, float]] = []
    tx = TelemetrySender(lambda t, n, x: sent.append((t, n, x)), rate_hz=2.0, names={"wp_dist": "DIST"})
    ticks = [t for t in range(0, 3001, 100)                       # 10 Hz samples for 3 s
             if tx.tick(t, command(), "flying", [3.0, 3.0, -1.0], WPS, [BOX])]
    assert ticks == [0, 500, 1000, 1500, 2000, 2500, 3000]
    names = {n for _, n, _ in sent}
    assert "DIST" in names and "MG_WPDIST" not in names and "MG_CLEAR" in names
    assert len(sent) == len(ticks) * len(DEFAULT_NAMES)
    # a restarted vehicle (time_boot_ms back to 0) gets a tick at once
    assert tx.tick(40, command(), "flying", [0, 0, 0], WPS, [])


@pytest.mark.parametrize("names, word", [
    ({"speed": "X"}, "unknown value"),
    ({"wp_dist": "A_NAME_TOO_LONG"}, "1 to 10 printable ASCII"),
    ({"wp_dist": "MG_WP"}, "sent for two values"),
])
def test_bad_telemetry_names_are_config_errors(tmp_path: Any, names: dict[str, str], word: str) -> None:
    from mavguide.config import ConfigError
    from mavguide.service.config import load_service_config

    (tmp_path / "m.waypoints").write_text("QGC WPL 110\n")
    f = tmp_path / "svc.yaml"
    f.write_text(f"mission: {{file: m.waypoints}}\ntelemetry:\n  names: {names}\n")
    with pytest.raises(ConfigError) as e:
        load_service_config(f)
    assert str(f) in str(e.value) and "telemetry.names" in str(e.value) and word in str(e.value), str(e.value)
