"""Bad input to the service: implausible MAVLink messages dropped and counted, other systems ignored,
malformed bytes survived; the config loader fuzzed (hypothesis) and fed a corpus of broken files
through the CLI (exit 2, file and field or line named, never a traceback).

The mission/obstacle loaders have their own fuzz tests in tests/files/.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from mavguide.config import ConfigError
from mavguide.service.config import LinkConfig, load_service_config
from mavguide.service.link import Link, implausible_reason

ml = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[2]
NAN, INF = float("nan"), float("inf")


def wire(build: Any, src: int = 1) -> Any:
    """A message as it arrives on the wire from system ``src`` (packed, then parsed again)."""
    enc = ml.MAVLink(None, srcSystem=src, srcComponent=1)
    return ml.MAVLink(None).decode(bytearray(build(enc).pack(enc)))


def lpn(x: float = 1.0, vx: float = 0.0, z: float = -1.0) -> Any:
    return lambda e: e.local_position_ned_encode(1000, x, 2.0, z, vx, 0.0, 0.0)


def att_q(q: tuple[float, float, float, float]) -> Any:
    return lambda e: e.attitude_quaternion_encode(1000, *q, 0.0, 0.0, 0.0)


# -- messages with impossible fields ------------------------------------------------------------------
@pytest.mark.parametrize(("build", "bad"), [
    (lpn(), False), (lpn(x=99_999.0, vx=199.0), False), (lpn(x=NAN), True), (lpn(z=INF), True),
    (lpn(x=-1.0e5 - 1.0), True), (lpn(vx=200.5), True), (lpn(vx=-INF), True),
    (att_q((1.0, 0.0, 0.0, 0.0)), False), (att_q((0.5, 0.5, 0.5, 0.5)), False),
    (att_q((0.0, 0.0, 0.0, 0.0)), True), (att_q((2.0, 0.0, 0.0, 0.0)), True), (att_q((NAN, 0, 0, 0)), True),
    (lambda e: e.attitude_encode(1, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0), False),
    (lambda e: e.attitude_encode(1, NAN, 0.0, 0.0, 0.0, 0.0, 0.0), True),
    (lambda e: e.attitude_encode(1, 0.0, 0.0, 0.0, 0.0, 1e4, 0.0), True),
    (lambda e: e.gps_global_origin_encode(-353632610, 1491652300, 584000), False),
    (lambda e: e.gps_global_origin_encode(2_000_000_000, 0, 0), True),       # latitude 200 deg
    (lambda e: e.param_value_encode(b"GUID_OPTIONS", NAN, 9, 1, 0), True),
    (lambda e: e.param_value_encode(b"GUID_OPTIONS", 8.0, 9, 1, 0), False),
])
def test_implausible_messages(build: Any, bad: bool) -> None:
    assert (implausible_reason(wire(build)) is not None) == bad


def test_link_drops_counts_and_ignores_and_says_so() -> None:
    got: list[Any] = []
    lines: list[str] = []
    link = Link(LinkConfig(target_system=1), lambda m, t: got.append(m), out=lines.append)
    for build in (lpn(), lpn(x=NAN), lpn(vx=500.0), att_q((0.0, 0.0, 0.0, 0.0))):
        link._dispatch(wire(build), 0.0)
    link._dispatch(wire(lpn(x=5.0), src=2), 0.0)                     # another vehicle: ignored
    link._dispatch(ml.MAVLink_bad_data(b"\xfd\x00junk", "invalid MAVLink CRC"), 0.0)
    assert [m.get_type() for m in got] == ["LOCAL_POSITION_NED"] and got[0].x == 1.0
    assert link.implausible == {"LOCAL_POSITION_NED": 2, "ATTITUDE_QUATERNION": 1}
    assert link.ignored == 1 and link.bad_frames == 1 and link.dropped == 4
    link._report()
    assert len(lines) == 1 and lines[0].startswith("WARNING: link:")
    assert "1 malformed" in lines[0] and "3 implausible" in lines[0] and "LOCAL_POSITION_NED 2" in lines[0]
    link._report()
    assert len(lines) == 1                                           # nothing new: no new line


def test_random_bytes_through_the_parser_never_raise() -> None:
    """The Link's reader survives whatever pymavlink makes of junk: random bytes, truncated and
    corrupted frames, each one read through the same parser and dispatch the service uses."""
    import random

    rng = random.Random(6)
    enc = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    good = enc.local_position_ned_encode(5, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(enc)
    got: list[Any] = []
    link = Link(LinkConfig(), lambda m, t: got.append(m), out=lambda s: None)

    class Feed:                                    # a stand-in for pymavlink's mavfile: the data, then ""
        def __init__(self) -> None:
            self.mav = ml.MAVLink(None)
            self.mav.robust_parsing = True
            self.data = b""
            self.fd = None

        def recv_msg(self) -> Any:
            d, self.data = self.data, b""
            return self.mav.parse_char(d)

    link.conn = Feed()
    for i in range(3000):
        kind = i % 4
        if kind == 0:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
        elif kind == 1:
            data = good[: rng.randint(1, len(good) - 1)]
        elif kind == 2:
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
        else:
            head = bytes([0xFD, rng.getrandbits(8), 0, 0, 0, 1, 1])     # a MAVLink 2 header, junk after it
            data = head + bytes(rng.getrandbits(8) for _ in range(9))
        link.conn.data = data
        link._readable()
    assert link.bad_frames > 100
    link.conn = Feed()                             # and a good frame after all that still gets through
    link.conn.data = good
    link._readable()
    assert got and got[-1].time_boot_ms == 5 and got[-1].z == -3.0
    # a corrupted copy may still be a valid message by chance, but every message passed on is plausible
    assert all(implausible_reason(m) is None for m in got)


# -- the config loader: fuzzing -------------------------------------------------------------------------
EXAMPLE = yaml.safe_load((ROOT / "missions/example-config.yaml").read_text())
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True),
                    st.text(max_size=20))
documents = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.one_of(st.sampled_from(
        ["link", "mission", "file", "guidance", "vehicle", "failsafe", "mode", "connection", "base_dir"]),
        st.text(max_size=8)), inner, max_size=4)), max_leaves=12)


def _leaves(d: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(d, dict):
        return [p for k, v in d.items() for p in _leaves(v, (*prefix, k))]
    return [prefix]


LEAVES = _leaves(EXAMPLE)


def _expect_config_error_or_ok(path: Path) -> None:
    try:
        load_service_config(path)
    except ConfigError as e:
        assert str(path) in str(e)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=documents)
def test_fuzz_random_yaml_documents(tmp_path: Path, doc: Any) -> None:
    f = tmp_path / "c.yaml"
    f.write_text(yaml.safe_dump(doc), encoding="utf-8")
    _expect_config_error_or_ok(f)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300))
def test_fuzz_random_bytes(tmp_path: Path, data: bytes) -> None:
    f = tmp_path / "c.yaml"
    f.write_bytes(data)
    _expect_config_error_or_ok(f)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.sampled_from(LEAVES), value=scalars | st.lists(scalars, max_size=3))
def test_fuzz_one_setting_of_the_example(tmp_path: Path, where: tuple[Any, ...], value: Any) -> None:
    """The example config with one setting replaced by anything: a valid config or a ConfigError
    naming the file and that setting."""
    for name in ("paper.waypoints", "paper-obstacles.yaml"):
        (tmp_path / name).write_bytes((ROOT / "missions" / name).read_bytes())
    doc = json.loads(json.dumps(EXAMPLE))
    d = doc
    for k in where[:-1]:
        d = d[k]
    d[where[-1]] = value
    f = tmp_path / "c.yaml"
    f.write_text(yaml.safe_dump(doc), encoding="utf-8")
    try:
        cfg = load_service_config(f)
    except ConfigError as e:
        assert str(f) in str(e)
        assert ".".join(str(k) for k in where[:1]) in str(e)
        return
    assert cfg.link.connection.strip()


# -- the config loader: hand-made broken files, through the CLI ------------------------------------------
OK_HEAD = "mission: {file: m.waypoints}\n"
CORPUS: dict[str, tuple[bytes, str]] = {
    # name: (file content, what the message must name besides the file)
    "empty": (b"", "mission"),
    "truncated": (b"link:\n  connection: udpout:127.0.0.1:14550\nmission: {file: m.way", "line"),
    "wrong-type": ((OK_HEAD + "link: {system_id: one}\n").encode(), "link.system_id"),
    "list-top": (b"- mission\n- link\n", "mapping"),
    "nan": ((OK_HEAD + "failsafe: {stale_position_s: .nan}\n").encode(), "failsafe.stale_position_s"),
    "inf": ((OK_HEAD + "guidance: {speed_mps: .inf}\n").encode(), "guidance.speed_mps"),
    "huge": ((OK_HEAD + "link: {heartbeat_timeout_s: 1e300}\n").encode(), "link.heartbeat_timeout_s"),
    "huge-int": ((OK_HEAD + "link: {baud: 100000000000000000000000}\n").encode(), "link.baud"),
    "unknown-key": ((OK_HEAD + "failsafe: {mdoe: LAND}\n").encode(), "failsafe.mdoe"),
    "binary": (bytes(range(256)) * 2, "not a text file"),
    "nul-path": (b"mission: {file: \"m\\0.waypoints\"}\n", "mission.file"),
    "bad-date": ((OK_HEAD + "log: {directory: 2001-13-45}\n").encode(), "invalid YAML"),
    "deep": (b"a: " + b"[" * 3000 + b"]" * 3000 + b"\n", "invalid YAML"),
    "plan-json": (json.dumps({"fileType": "Plan", "version": 1, "mission": {"items": []}}).encode(),
                  "mission"),
    "key-too-open": ((OK_HEAD + "link: {signing_key_file: k.key}\n").encode(), "chmod 600"),
    "wildcard": ((OK_HEAD + "link: {connection: 'udpin:0.0.0.0:14550'}\n").encode(), "every interface"),
}


def test_broken_config_corpus_exits_2_naming_file_and_field(tmp_path: Path) -> None:
    (tmp_path / "m.waypoints").write_text("QGC WPL 110\n")
    key = tmp_path / "k.key"
    key.write_bytes(os.urandom(32))
    os.chmod(key, 0o644)
    files = []
    for name, (data, _) in CORPUS.items():
        f = tmp_path / f"{name}.{'plan' if name == 'plan-json' else 'yaml'}"
        f.write_bytes(data)
        files.append(f)
    # one interpreter for the whole corpus (each file through the same main() as `mavguide run`)
    code = ("import sys, argparse\nfrom mavguide.service import run\n"
            "for f in sys.argv[1:]:\n"
            "    for extra in (['--check-config'], []):\n"
            "        p = argparse.ArgumentParser(); run.add_arguments(p)\n"
            "        rc = run.main(p.parse_args(['--config', f, *extra]))\n"
            "        print(f'@@ {f} {extra} {rc}', file=sys.stderr, flush=True)\n")
    r = subprocess.run([sys.executable, "-c", code, *map(str, files)], capture_output=True, text=True,
                       timeout=120)
    assert "Traceback" not in r.stdout + r.stderr, r.stderr[-3000:]
    runs: dict[tuple[str, str], tuple[int, list[str]]] = {}
    pending: list[str] = []
    for line in r.stderr.splitlines():
        if line.startswith("@@ "):
            _, f, rest = line.split(" ", 2)
            extra, rc = rest.rsplit(" ", 1)
            runs[(f, extra)] = (int(rc), pending)
            pending = []
        else:
            pending.append(line)
    for f, (name, (_, needle)) in zip(files, CORPUS.items(), strict=True):
        for extra in ("['--check-config']", "[]"):
            rc, lines = runs[(str(f), extra)]
            assert rc == 2, (name, extra, lines)
            assert lines and all(s.startswith(f"error: {f}") for s in lines), (name, lines)
            assert any(needle in s for s in lines), (name, needle, lines)


def test_non_finite_values_are_found_anywhere() -> None:
    from mavguide.service.config import _non_finite

    assert _non_finite({"a": {"b": [1.0, math.nan]}, "c": math.inf, "d": 1.5}) == ["a.b.1", "c"]


async def _udpout_with_a_stranger() -> tuple[Link, list[Any], bytes]:
    import asyncio
    import socket

    veh, stranger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (veh, stranger):
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
    got: list[Any] = []
    link = Link(LinkConfig(connection=f"udpout:127.0.0.1:{veh.getsockname()[1]}"), lambda m, t: got.append(m),
                out=lambda s: None, angle_boost="off")
    link.open()
    try:
        ours = link.conn.port.getsockname()
        enc = ml.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = enc.heartbeat_encode(2, 3, 0, 0, 4).pack(enc)
        stranger.sendto(hb, ours)               # a well-formed vehicle heartbeat, from the wrong address
        await asyncio.sleep(0.1)
        veh.sendto(hb, ours)
        await asyncio.sleep(0.1)
        link.statustext("to the vehicle only")
        await asyncio.sleep(0.05)
        try:
            back = stranger.recv(4096)
        except BlockingIOError:
            back = b""
        return link, got, back
    finally:
        link.close()
        veh.close()
        stranger.close()


def test_udpout_reads_only_its_peer() -> None:
    import asyncio

    link, got, back = asyncio.run(_udpout_with_a_stranger())
    assert len(got) == 1 and got[0].get_type() == "HEARTBEAT"
    assert link.foreign_datagrams == 1 and back == b""
    assert "1 datagrams from strangers" in link.status_line()


@pytest.mark.parametrize("option,value", [("--speedup", "0"), ("--speedup", "-1"), ("--speedup", "nan"),
                                          ("--speedup", "1000"), ("--speedup", "fast"), ("--timeout", "-5"),
                                          ("--timeout", "inf")])
def test_demo_refuses_a_bad_number_before_starting_anything(tmp_path: Path, option: str, value: str) -> None:
    """A speed-up the SITL cannot run or a timeout that means nothing: exit 2 with one line naming
    the option, no SITL started (the output folder is not even created), no traceback."""
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "mavguide", "demo", "--out", str(out), option, value],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert option in r.stderr and "Traceback" not in r.stderr + r.stdout
    assert not out.exists()
    if option == "--speedup":     # the latency tool takes the same option
        r = subprocess.run([sys.executable, "-m", "mavguide", "latency", option, value],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and option in r.stderr and "Traceback" not in r.stderr, r.stderr
