"""End-to-end MAVLink 2 signing: the real SITL with ``--signing-key`` and the real service.

With the key the service flies (mode change, arming, guidance steps); without it the SITL obeys
nothing it sends (ArduPilot's behaviour once a key is set), the service says why and commands nothing.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import DATA, MODES, commands_outside_guided, read_truth, start_service, write_config
from service_runs import fly_until

pytestmark = [pytest.mark.e2e, pytest.mark.slow]
SQUARE = DATA / "square.waypoints"


def test_signed_service_flies_with_a_signing_sitl(tmp_path: Path, sitl_factory: Any,
                                                   signing_key: Any) -> None:
    sitl = sitl_factory("--quick-boot", "--speedup", "4", signing_key=signing_key.path, log="truth.npz")
    out = fly_until(tmp_path, sitl.port, "waypoint 2/4 reached", time_scale=4.0,
                    link=f", signing_key_file: '{signing_key.path}'")
    assert "signs its messages" not in out
    assert all(n == "0" for n in re.findall(r"(\d+) unsigned or badly signed", out))   # all telemetry signed
    assert "signing: refused" not in sitl.output()         # the SITL refused nothing the service sent
    z = read_truth(sitl)
    assert z["armed"].any() and (z["mode"] == MODES["GUIDED_NOGPS"]).any()
    assert z["cmd_accepted"].sum() > 50 and z["cmd_accepted"].all()
    assert (-z["p_ned"][:, 2]).max() > 0.5                 # it took off towards w1 (1 m up)
    assert len(commands_outside_guided(z)) == 0


def test_unsigned_service_is_refused_by_a_signing_sitl(tmp_path: Path, sitl_factory: Any,
                                                        signing_key: Any) -> None:
    sitl = sitl_factory("--quick-boot", "--speedup", "4", signing_key=signing_key.path, log="truth.npz")
    cfg = write_config(tmp_path, sitl.port, SQUARE, time_scale=4.0,
                       extra="behaviour: {set_guid_options: true}")
    svc = start_service(tmp_path, cfg)
    try:
        code = svc.wait(60)
    finally:
        svc.stop()
    out = svc.text()
    assert code == 1, out[-3000:]
    assert "Traceback" not in out
    assert "the vehicle signs its messages (MAVLink 2 signing) and link.signing_key_file is not set" in out
    assert "not flying: nothing was commanded" in out
    assert "signing: refused" in sitl.output()
    z = read_truth(sitl)
    assert not z["armed"].any()
    assert not np.isin(z["mode"], (MODES["GUIDED"], MODES["GUIDED_NOGPS"])).any()
    assert len(z["cmd_t_s"]) == 0
