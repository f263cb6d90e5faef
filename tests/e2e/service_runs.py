"""A service run used by the security/boost e2e tests: config on the square mission, fly until a line
appears, then SIGTERM (the service hands over to LAND and exits 0)."""

from __future__ import annotations

import signal
from pathlib import Path

from e2e_helpers import DATA, start_service

SQUARE = DATA / "square.waypoints"


def fly_until(run: Path, port: int, until: str, *, time_scale: float, link: str = "", extra: str = "",
              timeout_s: float = 90.0) -> str:
    """Fly the square with ``mavguide run`` against the SITL on ``port`` until ``until`` is printed;
    returns the service's output. ``link`` adds settings to the link section, ``extra`` YAML lines."""
    run.mkdir(parents=True, exist_ok=True)
    cfg = run / "config.yaml"
    cfg.write_text(f"link: {{connection: 'udpout:127.0.0.1:{port}', time_scale: {time_scale:g}{link}}}\n"
                   f"mission: {{file: '{SQUARE}'}}\nbehaviour: {{set_guid_options: true}}\n"
                   f"log: {{directory: logs}}\n{extra}")
    svc = start_service(run, cfg)
    try:
        svc.wait_for(until, timeout_s)
        svc.signal(signal.SIGTERM)
        code = svc.wait(20)
    finally:
        svc.stop()
    assert code == 0, svc.text()[-3000:]
    return svc.text()
