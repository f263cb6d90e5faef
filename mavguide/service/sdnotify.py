"""systemd notification protocol (READY, WATCHDOG, STOPPING, STATUS) over $NOTIFY_SOCKET, no dependency."""

from __future__ import annotations

import os
import socket


class SdNotify:
    """Sends datagrams to $NOTIFY_SOCKET; silently does nothing when not started by systemd."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        e = os.environ if env is None else env
        addr = e.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        if addr:
            self._addr = ("\0" + addr[1:]) if addr.startswith("@") else addr
        usec = e.get("WATCHDOG_USEC", "")
        pid = e.get("WATCHDOG_PID", "")
        ok_pid = not pid or pid == str(os.getpid())
        self.watchdog_interval_s: float | None = (
            int(usec) / 1e6 / 2 if usec.isdigit() and int(usec) > 0 and ok_pid else None
        )
        self._sock: socket.socket | None = None

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    def notify(self, state: str) -> bool:
        if self._addr is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                # never block the event loop (and with it the control loop): a reader that does not
                # keep up fills the datagram queue (net.unix.max_dgram_qlen, often 10), and a
                # blocking send would then stall the service; a dropped notification is harmless
                self._sock.setblocking(False)
            self._sock.sendto(state.encode(), self._addr)
            return True
        except OSError:       # BlockingIOError included: dropped
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
