"""MAVProxy (from PyPI) as a real ground station against the SITL.

MAVProxy reads no commands with ``--non-interactive`` (its ``--cmd`` ones run before the vehicle is
detected, when mode names are still unknown), so it runs in its normal mode with its standard input
a pipe: it needs no terminal for that, and the test types commands into it as a user would, each
after the previous one has shown its effect.
"""

from __future__ import annotations

import re

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

# MAVProxy is in the `gcs` extra, not in `test` (its GUI stack, vtk and opencv, is about 850 MB)
pytest.importorskip(
    "MAVProxy", reason="MAVProxy is not installed: pip install -e '.[gcs]' installs it (the `gcs` extra)"
)

from mavproxy_gcs import MavProxy, mavproxy_script  # noqa: E402


def test_mavproxy_connects_shows_mode_lists_params_arms_and_changes_mode(sitl_factory, tmp_path):
    exe = mavproxy_script()
    if exe is None:
        pytest.skip("MAVProxy is importable but its mavproxy.py script is not on PATH nor next to python")
    # the real stream behaviour (MAVProxy asks for its streams itself); origin and position at boot
    s = sitl_factory("--speedup", "2", "--ekf-delay", "0")
    mp = MavProxy(exe, s.port, tmp_path)
    try:
        mp.until(r"online system 1")
        mp.until(r"Mode STABILIZE")
        mp.send("mode GUIDED_NOGPS")
        mp.until(r"Mode GUIDED_NOGPS")
        # MAVProxy fetches every parameter on connection (MAVFTP first: the SITL NAKs it)
        n = int(
            re.search(
                r"Received (\d+) parameters", mp.until(r"Received \d+ parameters", 40, seen_before=True)
            ).group(1)
        )
        assert n >= 6
        mp.send("param show GUID_TIMEOUT")
        assert float(mp.until(r"GUID_TIMEOUT\s+[0-9.]").split()[-1]) == pytest.approx(3.0)
        parm = dict(
            line.split()[:2] for line in (tmp_path / "mav.parm").read_text().splitlines() if line.strip()
        )
        # MOT_THST_HOVER reads 0.39, as on real SITL (which hovers at 0.369)
        assert float(parm["MOT_THST_HOVER"]) == pytest.approx(0.39, rel=0.01), parm
        mp.send("arm throttle")
        mp.until(r"\bARMED")
        mp.send("mode LOITER")
        mp.until(r"Mode LOITER")
    finally:
        mp.stop()
    out = s.output()
    assert "Arming motors" in out and "mode LOITER, armed" in out


def test_mavproxy_uploads_a_mission_planner_mission_and_a_fence(sitl_factory, mav_client, tmp_path):
    """`wp load` and `fence load` as a pilot types them; the vehicle's storage, downloaded with pymavlink,
    holds the files' rows (read with pymavlink's loader)."""
    from test_mission_protocol import (
        FENCE,
        MISSION,
        MISSION_FILE,
        assert_fence_equal,
        assert_items_equal,
        consistent_fence,
        download,
        file_rows,
        home_args,
        items_of,
    )

    exe = mavproxy_script()
    if exe is None:
        pytest.skip("MAVProxy is importable but its mavproxy.py script is not on PATH nor next to python")
    fence_path = consistent_fence(tmp_path)
    s = sitl_factory("--quick-boot", "--speedup", "2", *home_args(MISSION_FILE))
    mp = MavProxy(exe, s.port, tmp_path)
    try:
        mp.until(r"online system 1")
        mp.until(r"Mode STABILIZE")
        mp.send(f"wp load {MISSION_FILE}")
        n_rows = len(file_rows(MISSION_FILE))
        mp.until(rf"Loaded {n_rows} waypoints from")
        mp.until(r"Flight plan received", 60)
        mp.send(f"fence load {fence_path}")
        mp.until(r"Loaded 4 (geo)?fence items from", 30)
        mp.until(r"Sent all 4 fence items", 60)
        c = mav_client(s.port)
        assert_items_equal(download(c, MISSION), items_of(MISSION_FILE, MISSION), skip_seq0=True)
        assert_fence_equal(download(c, FENCE), items_of(fence_path, FENCE))
    finally:
        mp.stop()
    assert "Fence validation failed" not in s.output()
