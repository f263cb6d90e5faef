"""The parts of sitl.fidelity that need no ArduPilot build: the table, the binary checks, the
network namespace, the quaternion and the mission reader (run in CI, unlike the rest of this folder)."""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest

from sitl.fidelity import (
    Geo,
    check_ardupilot,
    default_defaults,
    euler_to_q,
    format_table,
    netns_unavailable,
    private_netns,
    read_mission,
    table,
)

REPO = Path(__file__).resolve().parents[2]


def test_table_ratio_and_tolerance() -> None:
    ours = {"liftoff_s": 2.6, "step_climb_mps": 8.0, "hover_throttle": 0.40, "mot_thst_hover": 0.426}
    real = {"liftoff_s": 2.9, "step_climb_mps": 10.2, "hover_throttle": 0.369, "mot_thst_hover": 0.39}
    rows = table(ours, real)
    lift = next(r for r in rows if r["manoeuvre"].startswith("(a)"))
    assert lift["ratio"] == pytest.approx(2.6 / 2.9) and lift["pass"] is True
    climb = next(r for r in rows if "climb after 3 s" in r["manoeuvre"])
    assert climb["pass"] is False                        # 0.78: outside 20 %
    ratio = next(r for r in rows if "needed / MOT" in r["manoeuvre"])
    assert ratio["ours"] == pytest.approx(0.40 / 0.426) and ratio["pass"] is True
    assert all(r["pass"] is None for r in table(ours, None))      # no real SITL: nothing judged
    text = format_table(table(ours, real))
    assert "FAIL" in text and "pass" in text


def test_ardupilot_binary_checks(tmp_path: Path) -> None:
    assert "not an 'arducopter'" in str(check_ardupilot(tmp_path / "ardurover", None))
    assert "no such executable" in str(check_ardupilot(tmp_path / "arducopter", None))
    src = tmp_path / "src"
    b = src / "build" / "sitl" / "bin" / "arducopter"
    b.parent.mkdir(parents=True)
    b.write_text("#!/bin/sh\n")
    b.chmod(0o755)
    assert default_defaults(b) == (src / "Tools/autotest/default_params/copter.parm").resolve()
    assert "defaults file" in str(check_ardupilot(b, None))
    d = default_defaults(b)
    d.parent.mkdir(parents=True)
    d.write_text("")
    assert check_ardupilot(b, None) == (b.resolve(), d.resolve())


def test_private_netns_has_only_loopback() -> None:
    why = netns_unavailable()
    if why is not None:
        pytest.skip(f"no private network namespace: {why}")
    outside = socket.socket()
    outside.bind(("127.0.0.1", 0))
    outside.listen()
    port = outside.getsockname()[1]
    try:
        with private_netns():
            with socket.socket() as s:            # loopback is up, and it is another loopback
                s.settimeout(2)
                assert s.connect_ex(("127.0.0.1", port)) != 0
            with socket.socket() as srv:
                srv.bind(("127.0.0.1", 0))
                srv.listen()
                with socket.create_connection(srv.getsockname(), timeout=2):
                    pass
        with socket.create_connection(("127.0.0.1", port), timeout=2):   # back outside
            pass
    finally:
        outside.close()


def test_euler_to_q_pitch_down() -> None:
    w, x, y, z = euler_to_q(0.0, math.radians(-15.0), 0.0)
    assert (w, x, z) == pytest.approx((math.cos(math.radians(7.5)), 0.0, 0.0))
    assert y == pytest.approx(-math.sin(math.radians(7.5)))


def test_read_mission_paper_square() -> None:
    m = read_mission(REPO / "missions" / "paper.waypoints")
    assert m.home == Geo(-35.363261, 149.165230, 584.0)
    wps = m.ned(584.0)
    square = np.array([[1, 1, -1], [12.5, 1, -1], [12.5, 13, -1], [1, 13, -1]], dtype=float)
    assert np.allclose(wps, square, atol=0.02)
