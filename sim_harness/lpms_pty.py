"""Serve a byte-device emulator (the LPMS-BE1, or the VESC on UART) on a pseudo-terminal.

Real-time mode: the daemon opens `slave_path` with pyserial exactly as it opens /dev/ttyAMA0
on the robot; the emulator sits on the master side. The pty has no baud rate and no wire
time; bytes the daemon does not read pile up in the kernel's pty buffer, and when that is
full further emulator bytes are dropped and counted (a UART would overrun the same way).

The slave fd is kept open by the harness so that the daemon closing and reopening the port
(reconnection tests) does not hang up the master.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from sim_harness.emulators.lpms_emu import LpmsEmulator
from sim_harness.pty_pair import PtyPair

READ_CHUNK = 4096


@dataclass
class PtyCounters:
    bytes_in: int = 0          # from the daemon
    bytes_out: int = 0         # to the daemon
    bytes_dropped: int = 0     # pty buffer full (the daemon is not reading)
    read_errors: int = 0


class PtyByteLink(PtyPair):
    """A pty pair whose master end feeds `peer.receive` and carries `peer.send`."""

    def __init__(self, peer: Any) -> None:
        super().__init__()
        self.peer = peer
        self.counters = PtyCounters()
        peer.send = self.write

    def _on_readable(self) -> None:
        try:
            data = os.read(self.master, READ_CHUNK)
        except BlockingIOError:
            return
        except OSError:
            self.counters.read_errors += 1
            return
        if data:
            self.counters.bytes_in += len(data)
            self.peer.receive(data)

    def write(self, data: bytes) -> None:
        try:
            sent = os.write(self.master, data)
        except BlockingIOError:
            sent = 0
        except OSError:
            self.counters.bytes_dropped += len(data)
            return
        self.counters.bytes_out += sent
        self.counters.bytes_dropped += len(data) - sent

    def __enter__(self) -> "PtyByteLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LpmsPty(PtyByteLink):
    """An LPMS-BE1 emulator on a pty (drive its sampling with virtual_loop.run_realtime)."""

    def __init__(self, emulator: LpmsEmulator) -> None:
        super().__init__(emulator)
        self.emulator = emulator
