"""systemd's notify protocol (sd_notify(3)) without libsystemd: one datagram per message.

`Type=notify` services tell systemd READY=1 once they are up, STATUS=... for `systemctl status`,
WATCHDOG=1 as a heartbeat (within WatchdogSec, or systemd kills and restarts the service) and
STOPPING=1 when shutting down. The socket is a datagram socket named by $NOTIFY_SOCKET: a path,
or an abstract-namespace name written with a leading '@'.

Sending never blocks and never raises: a full or vanished socket costs a counted, dropped
message, not a stalled control tick. Without $NOTIFY_SOCKET (started by hand, in tests) every
call is a no-op, so the daemon does not need to know how it was started.
"""
from __future__ import annotations

import logging
import os
import socket
from dataclasses import dataclass
from typing import Mapping

log = logging.getLogger(__name__)


@dataclass
class NotifyCounters:
    sent: int = 0
    failed: int = 0
    watchdog: int = 0


def _address(name: str) -> str | bytes:
    """$NOTIFY_SOCKET as a socket address: '@foo' is the abstract name b'\\0foo'."""
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    return name


def watchdog_interval_s(env: Mapping[str, str], pid: int | None = None) -> float | None:
    """WatchdogSec from $WATCHDOG_USEC, if the watchdog is enabled for this process."""
    usec = env.get("WATCHDOG_USEC", "")
    target = env.get("WATCHDOG_PID", "")
    if target and target != str(os.getpid() if pid is None else pid):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


class SdNotifier:
    """Notify-socket client. `SdNotifier.from_environment()` in the service, a path in tests."""

    def __init__(self, address: str | None, watchdog_s: float | None = None) -> None:
        self.address = address
        self.watchdog_s = watchdog_s
        self.counters = NotifyCounters()
        self._sock: socket.socket | None = None
        self._warned = False
        if address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @classmethod
    def from_environment(cls, env: Mapping[str, str] | None = None) -> "SdNotifier":
        env = os.environ if env is None else env
        return cls(env.get("NOTIFY_SOCKET") or None, watchdog_interval_s(env))

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> bool:
        """Send one message (lines 'KEY=value'); False if not sent (counted, logged once)."""
        if self._sock is None or self.address is None:
            return False
        try:
            self._sock.sendto(message.encode("utf-8", "replace"), _address(self.address))
        except OSError as exc:
            self.counters.failed += 1
            if not self._warned:
                self._warned = True
                log.warning("sd_notify to %s failed (%s); further failures are only counted",
                            self.address, exc)
            return False
        self.counters.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        ok = self.notify("WATCHDOG=1")
        if ok:
            self.counters.watchdog += 1
        return ok

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    # A newline would start a new KEY=value assignment of the protocol.
    return " ".join(text.split())
