"""MAVLink 2 signing for the service: the key file, and the pymavlink signing set-up of a connection.

The key file has the SITL's format (``mavguide-sitl --signing-key FILE``): exactly 32 raw bytes, or
64 hexadecimal digits (surrounding whitespace and a trailing newline allowed). Like ssh with a
private key, a file its group or others may read or write (any of the mode bits 077) is refused.
(``mavguide`` never imports ``sitl``: this is the service's own reader of the same format.)

With a key, every message the service sends is signed (link id 0, timestamp from the wall clock in
10 us units since 2015-01-01, as pymavlink does). With ``require_signed`` an incoming message must
carry a valid signature (ArduPilot signs everything it sends once it has a key), except RADIO_STATUS
and RADIO, which a telemetry radio inserts unsigned (ArduPilot's GCS_Signing accepts them the same way).
"""

from __future__ import annotations

import hashlib
import os
import stat
from typing import Any

KEY_LEN = 32
# unsigned messages accepted even when signatures are required (inserted by telemetry radios)
UNSIGNED_ACCEPTED_IDS = frozenset({109, 166})  # RADIO_STATUS, RADIO


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message names the file and the problem."""


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte MAVLink 2 signing key in ``path`` (format in the module docstring)."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except (OSError, ValueError) as e:
        raise SigningKeyError(f"signing key {name}: cannot read it ({_why(e)})") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key {name}: not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key {name}: permissions {stat.S_IMODE(st.st_mode):04o} let the group or others "
            f"read or write it; the key must be private: chmod 600 {name}")
    try:
        with open(name, "rb") as f:
            raw = f.read(1024)
    except OSError as e:
        raise SigningKeyError(f"signing key {name}: cannot read it ({_why(e)})") from None
    if len(raw) == KEY_LEN:
        return raw
    text = raw.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(
        f"signing key {name}: expected 32 raw bytes or 64 hexadecimal digits, found {len(raw)} bytes "
        "that are neither")


def _why(e: Exception) -> str:
    return (getattr(e, "strerror", None) or str(e)) if isinstance(e, OSError) else str(e)


def _accept_radio_only(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ACCEPTED_IDS


def _accept_all(mav: Any, msg_id: int) -> bool:
    return True


def setup_signing(conn: Any, key: bytes, *, require_signed: bool) -> None:
    """Sign everything ``conn`` (a pymavlink mavfile) sends; check what it receives.

    ``require_signed``: unsigned or badly signed messages are refused (pymavlink turns them into
    BAD_DATA "Invalid signature"), except radio status. Otherwise they are accepted too.
    """
    if len(key) != KEY_LEN:
        raise ValueError("a MAVLink 2 signing key has 32 bytes")
    conn.setup_signing(key, sign_outgoing=True,
                       allow_unsigned_callback=_accept_radio_only if require_signed else _accept_all,
                       link_id=0)
    conn.mav.check_signature = _hash_first(conn.mav)


def _hash_first(mav: Any) -> Any:
    """pymavlink's check_signature records a stream's timestamp before it compares the signature, so
    one forged message with a far-future timestamp would get every genuine message of that stream
    refused afterwards. Compare the signature first; only a genuine message moves the timestamp."""
    original = mav.check_signature

    def check(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        h = hashlib.sha256()
        h.update(mav.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return bool(original(msgbuf, src_system, src_component))

    return check
