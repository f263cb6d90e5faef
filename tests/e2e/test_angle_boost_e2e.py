"""End-to-end angle boost: the SITL, like ArduCopter with GUID_OPTIONS bit 3 and ATC_ANGLE_BOOST = 1,
divides the commanded thrust by cos(tilt). With ``vehicle.angle_boost: auto`` the service reads the
parameter and sends thrust x cos(tilt), so the throttle the vehicle applies (SITL ground truth) is
the thrust the guidance wanted (flight log); with ``off`` it is larger by 1/cos(tilt), as physics says.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_helpers import assert_commanded_only_when_armed_and_guided, read_truth, tilt_deg
from service_runs import fly_until

from mavguide.service.flightlog import read_flight_csv

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def fly(tmp_path: Path, sitl_factory: Any, boost: str) -> tuple[dict[str, Any], dict[str, Any], str]:
    run = tmp_path / boost
    sitl = sitl_factory("--quick-boot", "--speedup", "4", log=f"truth-{boost}.npz")
    # larger horizontal forces than the paper's 1 N, so that the legs are flown tilted (~15 deg)
    out = fly_until(run, sitl.port, "waypoint 3/4 reached", time_scale=4.0,
                    extra=f"vehicle: {{angle_boost: {boost}}}\n"
                          "guidance: {f_min_ned: [-6, -6, -20], f_max_ned: [6, 6, -2]}\n")
    log = read_flight_csv(next((run / "logs").glob("flight-*/flight.csv")))
    return read_truth(sitl), log, out


def applied_over_wanted(z: dict[str, Any], log: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each command the vehicle received while tilted more than 12 deg: the throttle it applied
    (ground truth, 20 ms after the command) over the thrust the guidance wanted (flight log), the
    true tilt then, and the tilt the command asked for."""
    sent = log["sent"] > 0.5
    t_log, wanted = log["time_boot_s"][sent], log["thrust"][sent]
    ratios, tilts, asked = [], [], []
    cmd_tilt = tilt_deg(np.asarray(z["cmd_q"]))
    for n, tc in enumerate(z["cmd_t_s"]):
        i = int(np.searchsorted(t_log, tc + 1e-9)) - 1            # the step this command answers
        k = min(int(np.searchsorted(z["t_s"], tc + 0.02)), len(z["t_s"]) - 1)
        tilt = float(tilt_deg(z["q_frd2ned"][k])[0])
        if i < 0 or tilt < 12.0 or wanted[i] < 0.1 or tc - t_log[i] > 0.05:
            continue
        ratios.append(z["throttle"][k] / wanted[i])
        tilts.append(tilt)
        asked.append(float(cmd_tilt[n]))
    return np.asarray(ratios), np.asarray(tilts), np.asarray(asked)


def test_thrust_is_compensated_for_the_angle_boost(tmp_path: Path, sitl_factory: Any) -> None:
    z_on, log_on, out_on = fly(tmp_path, sitl_factory, "auto")
    z_off, log_off, out_off = fly(tmp_path, sitl_factory, "off")
    assert "ATC_ANGLE_BOOST = 1: thrust sent x cos(tilt)" in out_on
    assert "angle boost: off" in out_off
    for z in (z_on, z_off):
        assert_commanded_only_when_armed_and_guided(z)
    r_on, tilt_on, asked_on = applied_over_wanted(z_on, log_on)
    r_off, tilt_off, _ = applied_over_wanted(z_off, log_off)
    assert len(r_on) > 20 and len(r_off) > 20     # at >= 12 deg, 1/cos >= 1.022: well apart from 1

    def c(deg: np.ndarray) -> np.ndarray:
        return np.cos(np.radians(deg))

    # the vehicle divides by the cosine of its tilt when it applies the throttle (ArduCopter's
    # set_throttle_out), the service multiplied by the cosine of the tilt it commanded: with
    # compensation the vehicle applies wanted x cos(commanded) / cos(true), without wanted / cos(true)
    model_on, model_off = c(asked_on) / c(tilt_on), 1.0 / c(tilt_off)
    assert np.median(np.abs(r_on / model_on - 1.0)) < 0.01
    assert np.median(np.abs(r_off / model_off - 1.0)) < 0.01
    # and the two models are told apart: "as wanted x 1/cos" does not fit the compensated flight
    assert np.median(np.abs(r_on - model_on)) < np.median(np.abs(r_on - 1.0 / c(tilt_on)))
    assert np.median(r_off) > 1.0 + 0.5 * (np.median(model_off) - 1.0)
