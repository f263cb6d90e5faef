"""The opt-in suite against the real PX4 SITL with SIH (C++), issue 15.

Skipped (with the reason) unless ``PX4_SITL`` names a built ``px4`` binary with its ``etc`` folder
beside ``bin`` (``$PX4_SRC/build/px4_sitl_sih/bin/px4``; the build recipe is the issue's
px4-sitl-build.md, docs/px4.md). PX4 listens on fixed UDP ports, so each test runs it, the service and
its own MAVLink peers inside a private network namespace (loopback only; root): skipped when one
cannot be made. PX4 runs in real time (SIH in lockstep at 250 Hz), from a scratch folder in the
test's tmp_path (its parameters, dataman and logs go there: clean parameters every test).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl.fidelity import netns_unavailable, private_netns


@pytest.fixture
def px4_binary() -> Path:
    """The real PX4 SITL binary, or skip."""
    name = os.environ.get("PX4_SITL")
    if not name:
        pytest.skip("PX4_SITL is not set (the px4 binary of a px4_sitl_sih build; docs/px4.md)")
    binary = Path(name)
    if not binary.is_file() or not os.access(binary, os.X_OK):
        pytest.skip(f"PX4_SITL={name}: not an executable file")
    if not (binary.parent.parent / "etc").is_dir():
        pytest.skip(f"PX4_SITL={name}: no etc folder beside bin (PX4's startup scripts)")
    return binary


@pytest.fixture
def netns(px4_binary: Path) -> Iterator[Path]:
    """The test's thread (and what it starts) in a private network namespace; yields the binary."""
    why = netns_unavailable()
    if why is not None:
        pytest.skip(f"no private network namespace: {why}")
    with private_netns():
        yield px4_binary
