"""MAVLink 2 signing in the SITL: the key file, signed telemetry, and commands only when signed.

Expected behaviour is ArduPilot's (``ardupilot-notes.md`` section 5): once a key is set the vehicle
obeys only correctly signed messages, and telemetry still reaches unsigned peers.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from sitl.link import SigningKeyError, load_signing_key

#: origin and position at boot (the tests switch to GUIDED at once), the old default streams, and no
#: forwarded ground-station heartbeats: the clients here use systems 252-254 and would take the
#: first heartbeat they hear, system 255's, for the vehicle's
OLD_BOOT = ("--ekf-delay", "0", "--stream-defaults", "--no-gcs-heartbeats")

ML = mavutil.mavlink
GUIDED, LAND = 4, 9


def write(path: Path, data: bytes, mode: int = 0o600) -> Path:
    path.write_bytes(data)
    os.chmod(path, mode)
    return path


# --- the key file ------------------------------------------------------------------------------------
def test_key_file_raw_or_hex(tmp_path: Path) -> None:
    key = bytes(range(32))
    assert load_signing_key(write(tmp_path / "raw", key)) == key
    assert load_signing_key(write(tmp_path / "hex", key.hex().encode() + b"\n")) == key
    assert load_signing_key(write(tmp_path / "HEX", b"  " + key.hex().upper().encode() + b"\r\n")) == key


@pytest.mark.parametrize(
    ("data", "mode", "needle"),
    [
        (bytes(32), 0o644, "chmod 600"),
        (bytes(32), 0o640, "group or others"),
        (bytes(32), 0o602, "group or others"),
        (bytes(33), 0o600, "32 raw bytes or 64 hexadecimal digits"),
        (b"z" * 64, 0o600, "32 raw bytes or 64 hexadecimal digits"),
        (b"", 0o600, "found 0 bytes"),
    ],
)
def test_key_file_refused(tmp_path: Path, data: bytes, mode: int, needle: str) -> None:
    path = write(tmp_path / "key", data, mode)
    with pytest.raises(SigningKeyError, match=needle) as e:
        load_signing_key(path)
    assert str(path) in str(e.value)


def test_missing_key_file(tmp_path: Path) -> None:
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "nothing")
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_signing_key(tmp_path)


def test_world_readable_key_exits_2(tmp_path: Path) -> None:
    path = write(tmp_path / "key", os.urandom(32).hex().encode(), 0o644)
    r = subprocess.run(
        [sys.executable, "-m", "sitl", "--udp", "127.0.0.1:0", "--signing-key", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "signing key" in r.stderr and str(path) in r.stderr and "chmod 600" in r.stderr
    assert "SITL ready" not in r.stdout  # refused before it listens


# --- over UDP --------------------------------------------------------------------------------------------
def drain(c: Any) -> None:
    """Read what a client left unread: a UDP socket buffer full of old telemetry (a few hundred
    datagrams) would make the kernel drop the answer we are about to wait for."""
    for _ in range(100000):
        if c.recv_msg() is None:
            return


def ack(c: Any, cmd: int, *p: float, timeout: float = 5.0) -> int | None:
    """Send COMMAND_LONG ``cmd``; its COMMAND_ACK result, or None when none came within ``timeout``."""
    drain(c)
    params = list(p) + [0.0] * (7 - len(p))
    c.mav.command_long_send(1, 1, cmd, 0, *params)
    m = c.recv_match(
        type="COMMAND_ACK", blocking=True, timeout=timeout, condition=f"COMMAND_ACK.command=={cmd}"
    )
    return None if m is None else int(m.result)


def heartbeat(c: Any) -> Any:
    """The vehicle's next HEARTBEAT (sent after this call)."""
    drain(c)
    m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0, condition="HEARTBEAT.get_srcSystem()==1")
    assert m is not None
    return m


def armed(hb: Any) -> bool:
    return bool(hb.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)


def param(c: Any, name: str) -> float:
    drain(c)
    c.mav.param_request_read_send(1, 1, name.encode(), -1)
    m = c.recv_match(
        type="PARAM_VALUE", blocking=True, timeout=5.0, condition=f"PARAM_VALUE.param_id=='{name}'"
    )
    assert m is not None
    return float(m.param_value)


@pytest.mark.e2e
def test_only_signed_commands_are_obeyed(sitl_factory: Any, mav_client: Any, signing_key: Any) -> None:
    s = sitl_factory(*OLD_BOOT, "--speedup", "2", signing_key=signing_key.path)
    assert "signing on" in s.output()
    # telemetry flows to an unsigned peer (connect_mav needs the vehicle's HEARTBEAT), and it is signed
    bad = mav_client(s.port, source_system=254)
    m = bad.recv_match(type="ATTITUDE", blocking=True, timeout=5.0)
    assert m is not None and m._header.incompat_flags & ML.MAVLINK_IFLAG_SIGNED
    # signed with another key (it accepts whatever arrives, so that it can read the vehicle at all)
    wrong = mav_client(s.port, source_system=253)
    wrong.setup_signing(os.urandom(32), sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: True)
    good = mav_client(s.port, source_system=252, signing_key=signing_key.key)

    # unsigned or wrongly signed: no answer, nothing changes
    for c in (bad, wrong):
        assert (
            ack(c, ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, timeout=1.5) is None
        )
        assert ack(c, ML.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=1.0) is None
        c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 7.0, ML.MAV_PARAM_TYPE_REAL32)
    hb = heartbeat(bad)
    assert hb.custom_mode == 0 and not armed(hb)

    # signed with the key: accepted; the signed client verifies the vehicle's signatures too
    assert ack(good, ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED) == 0
    assert ack(good, ML.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    hb = heartbeat(good)
    assert hb.get_signed() and hb.custom_mode == GUIDED and armed(hb)
    assert param(good, "GUID_TIMEOUT") == 3.0  # the default: the unsigned PARAM_SETs were ignored

    # an unsigned peer cannot take the vehicle away either (force-disarm, LAND, SET_MODE)
    assert ack(bad, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, timeout=1.5) is None
    assert ack(bad, ML.MAV_CMD_NAV_LAND, timeout=1.0) is None
    bad.mav.set_mode_send(1, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)
    time.sleep(0.5)
    hb = heartbeat(good)
    assert hb.custom_mode == GUIDED and armed(hb)
    out = s.output()
    assert "signing: refused" in out and "COMMAND_LONG" in out


@pytest.mark.e2e
def test_a_forged_future_timestamp_does_not_block_the_signed_client(
    sitl_factory: Any, mav_client: Any, signing_key: Any
) -> None:
    s = sitl_factory(*OLD_BOOT, "--speedup", "2", signing_key=signing_key.path)
    good = mav_client(s.port, source_system=252, signing_key=signing_key.key)
    sg = good.mav.signing
    # the same stream (link id, system, component) as the good client, a wrong key and a timestamp
    # a year ahead: if the vehicle recorded it, every genuine packet after it would look replayed
    forger = mav_client(s.port, source_system=252)
    forger.setup_signing(
        os.urandom(32),
        sign_outgoing=True,
        link_id=sg.link_id,
        initial_timestamp=sg.timestamp + 365 * 86400 * 100_000,
    )
    assert (
        ack(forger, ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, timeout=1.0) is None
    )
    assert ack(good, ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED) == 0
    assert heartbeat(good).custom_mode == GUIDED


@pytest.mark.e2e
def test_unsigned_sitl_obeys_unsigned_clients(sitl_factory: Any, mav_client: Any) -> None:
    # the control case: without --signing-key the same unsigned commands work and nothing is signed
    s = sitl_factory(*OLD_BOOT, "--speedup", "2")
    c = mav_client(s.port)
    assert ack(c, ML.MAV_CMD_DO_SET_MODE, ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED) == 0
    hb = heartbeat(c)
    assert hb.custom_mode == GUIDED
    assert not hb._header.incompat_flags & ML.MAVLINK_IFLAG_SIGNED
