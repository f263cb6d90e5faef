"""The opt-in suite against a real ArduCopter SITL (C++), issue 9 section 3.

Skipped (with the reason) unless ``ARDUPILOT_SITL`` names an ``arducopter`` binary
(``ARDUPILOT_DEFAULTS``: its defaults file, default ``Tools/autotest/default_params/copter.parm`` of the
binary's source tree). The SITL listens on every interface, so each test runs it, the service and its
own MAVLink peers inside a private network namespace (loopback only; root): skipped when one cannot
be made. ``ARDUPILOT_SPEEDUP`` (default 5) is the SITL's ``--speedup`` and the service's time_scale.
How to build the binary and run the suite: docs/ardupilot-sitl.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl.fidelity import ardupilot_from_env, private_netns


@pytest.fixture
def ardupilot() -> tuple[Path, Path]:
    """(binary, defaults) of the real SITL, or skip."""
    spec = ardupilot_from_env()
    if isinstance(spec, str):
        pytest.skip(spec)
    return spec


@pytest.fixture
def netns(ardupilot: tuple[Path, Path]) -> Iterator[tuple[Path, Path]]:
    """The test's thread (and what it starts) in a private network namespace; yields (binary, defaults)."""
    cm = private_netns()
    try:
        cm.__enter__()
    except OSError as e:
        pytest.skip(f"no private network namespace: {e}")
    try:
        yield ardupilot
    finally:
        cm.__exit__(None, None, None)
