"""MAVLink 2 signing in the service: the key file (format of the SITL's), the config, and the Link
signing what it sends and refusing what is unsigned, checked with an independent pymavlink parser."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from mavguide.config import ConfigError, load_model
from mavguide.service.config import LinkConfig, ServiceConfig, load_service_config
from mavguide.service.signing import SigningKeyError, load_signing_key

ml = mavutil.mavlink


def write(path: Path, data: bytes, mode: int = 0o600) -> Path:
    path.write_bytes(data)
    os.chmod(path, mode)
    return path


def config(tmp_path: Path, link: str) -> Path:
    (tmp_path / "m.waypoints").write_text("QGC WPL 110\n")
    f = tmp_path / "c.yaml"
    f.write_text(f"link: {link}\nmission: {{file: m.waypoints}}\nlog: {{directory: null}}\n")
    return f


# -- the key file ---------------------------------------------------------------------------------
GOOD = {"raw": bytes(range(32)), "hex": bytes(range(32)).hex().encode() + b"\n",
        "HEX": b" " + bytes(range(32)).hex().upper().encode() + b"\r\n"}
BAD = {"0644": (bytes(32), 0o644, "chmod 600"), "0640": (bytes(32), 0o640, "group or others"),
       "0606": (bytes(32), 0o606, "chmod 600"), "short": (bytes(31), 0o600, "32 raw bytes or 64 hexadecimal"),
       "nothex": (b"g" * 64, 0o600, "32 raw bytes or 64 hexadecimal"), "empty": (b"", 0o600, "found 0 bytes")}


def test_key_files_are_read_as_the_sitl_reads_them(tmp_path: Path) -> None:
    """Same format as ``mavguide-sitl --signing-key``: both readers agree on every file."""
    from sitl.link import SigningKeyError as SitlKeyError
    from sitl.link import load_signing_key as sitl_load

    for name, data in GOOD.items():
        path = write(tmp_path / name, data)
        assert load_signing_key(path) == sitl_load(path) == bytes(range(32))
    for name, (data, mode, needle) in BAD.items():
        path = write(tmp_path / name, data, mode)
        with pytest.raises(SigningKeyError, match=needle) as e:
            load_signing_key(path)
        assert str(path) in str(e.value)
        with pytest.raises(SitlKeyError):
            sitl_load(path)


# -- configuration ------------------------------------------------------------------------------------
def test_config_key_path_is_relative_to_the_config_and_checked(tmp_path: Path) -> None:
    write(tmp_path / "k.key", os.urandom(32))
    cfg = load_service_config(config(tmp_path, "{signing_key_file: k.key}"))
    assert cfg.link.signing_key_file == str(tmp_path / "k.key")
    assert cfg.link.signed_only          # a key: the vehicle's messages must be signed by default
    cfg2 = load_service_config(config(tmp_path, "{signing_key_file: k.key, require_signed: false}"))
    assert not cfg2.link.signed_only
    assert not LinkConfig().signed_only


def test_config_with_a_readable_key_is_refused_naming_the_file(tmp_path: Path) -> None:
    key = write(tmp_path / "k.key", os.urandom(32), 0o644)
    f = config(tmp_path, "{signing_key_file: k.key}")
    with pytest.raises(ConfigError) as e:
        load_service_config(f)
    msg = str(e.value)
    assert str(f) in msg and "link.signing_key_file" in msg and str(key) in msg and "chmod 600" in msg
    for args in (["--check-config"], []):
        r = subprocess.run([sys.executable, "-m", "mavguide", "run", "--config", str(f), *args],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        assert "Traceback" not in r.stdout + r.stderr
        assert str(key) in r.stderr and "chmod 600" in r.stderr


def test_missing_key_and_require_signed_without_a_key_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="signing_key_file.*cannot read"):
        load_service_config(config(tmp_path, "{signing_key_file: nowhere.key}"))
    with pytest.raises(ConfigError, match="require_signed: true needs a key"):
        load_model("c.yaml", ServiceConfig, data={"mission": {"file": "m"}, "link": {"require_signed": True}})


# -- the Link on the wire -----------------------------------------------------------------------------
def _parser(key: bytes | None) -> Any:
    p = ml.MAVLink(None)
    p.robust_parsing = True
    if key is not None:
        p.signing.secret_key = key   # no allow_unsigned_callback: only valid signatures parse
    return p


def _vehicle_encoder(key: bytes | None, sysid: int = 1) -> Any:
    enc = ml.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = 3
        enc.signing.timestamp = int((__import__("time").time() - 1420070400) * 100_000)
    return enc


async def _exchange(tmp_path: Path, require_signed: bool | None) -> tuple[Any, list[bytes], list[Any]]:
    """A Link with a key, talking to a raw UDP socket playing the vehicle: what it sent, what it passed on."""
    from mavguide.service.link import Link

    key = os.urandom(32)
    keyfile = write(tmp_path / "k.key", key.hex().encode())
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.setblocking(False)
    got: list[Any] = []
    lines: list[str] = []
    cfg = LinkConfig(connection=f"udpout:127.0.0.1:{veh.getsockname()[1]}", signing_key_file=str(keyfile),
                     require_signed=require_signed)
    link = Link(cfg, lambda m, t: got.append(m), out=lines.append, angle_boost="off")
    link.open()
    try:
        link.statustext("hello")
        await asyncio.sleep(0.1)
        sent: list[bytes] = []
        addr = None
        while True:
            try:
                data, addr = veh.recvfrom(4096)
            except BlockingIOError:
                break
            sent.append(data)
        assert addr is not None
        signed, unsigned = _vehicle_encoder(key), _vehicle_encoder(None)
        wrong = _vehicle_encoder(os.urandom(32))
        wrong.signing.timestamp = 2**47   # a forged message from the far future must not block the stream
        for enc in (unsigned, wrong, signed):
            veh.sendto(enc.heartbeat_encode(2, 3, 0, 0, 4).pack(enc), addr)
        radio = unsigned.radio_status_encode(200, 190, 100, 5, 5, 0, 0)
        veh.sendto(radio.pack(unsigned), addr)
        await asyncio.sleep(0.2)
        return link, sent, got
    finally:
        link.close()
        veh.close()


def test_link_signs_everything_it_sends_and_requires_signed_messages(tmp_path: Path) -> None:
    link, sent, got = asyncio.run(_exchange(tmp_path, None))
    key = load_signing_key(tmp_path / "k.key")
    good, other = _parser(key), _parser(os.urandom(32))
    msgs = [good.parse_buffer(d) or [] for d in sent]
    types = [m.get_type() for ms in msgs for m in ms]
    assert "HEARTBEAT" in types and "STATUSTEXT" in types and "BAD_DATA" not in types
    assert all(m.get_signed() for ms in msgs for m in ms)
    assert all(m.get_type() == "BAD_DATA" for d in sent for m in other.parse_buffer(d) or [])
    # from the vehicle: unsigned and wrongly signed heartbeats refused, the signed one and the radio accepted
    assert [m.get_type() for m in got] == ["HEARTBEAT", "RADIO_STATUS"]
    assert got[0].get_signed()
    assert link.unsigned_refused == 2 and link.received == 2
    assert "2 unsigned or badly signed" in link.status_line()


def test_link_without_require_signed_accepts_unsigned(tmp_path: Path) -> None:
    link, _, got = asyncio.run(_exchange(tmp_path, False))
    assert [m.get_type() for m in got] == ["HEARTBEAT", "HEARTBEAT", "HEARTBEAT", "RADIO_STATUS"]
    assert link.unsigned_refused == 0
