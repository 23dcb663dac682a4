"""An SLCAN (LAWICEL ASCII) USB-CAN adapter emulated on a pseudo-terminal's master side.

Real-time mode: the daemon opens the slave with python-can's `slcan` interface, exactly as
with a CANable / USBtin on a bench; behind the adapter are the emulated CAN nodes (AK60-6,
VESC), attached like on SimCanBus. What the adapter does (LAWICEL, as python-can uses it):

  S0..S8     set the bit rate (only while the channel is closed)     -> CR, else BEL
  O / L      open the channel (normal / listen-only)                  -> CR
  C          close the channel                                        -> CR
  (empty)    python-can sends a bare CR for "no data bit rate"        -> CR
  V / N / F  version, serial number, status flags                     -> Vhhss / Nxxxx / Fxx
  tiiildd.. / Tiiiiiiiildd.. / r / R   transmit a frame (channel open) -> z CR / Z CR, else BEL
Received frames (from the nodes) are sent to the host as t / T lines while the channel is
open; while closed the adapter drops them (counted). A bit rate other than `required_bitrate`
(the nodes' rate) makes the adapter behave like a node on a wrong-rate bus: nothing gets
through (counted as bitrate_mismatch).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from sim_harness.pty_pair import PtyPair

BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000,
            "S5": 250_000, "S6": 500_000, "S7": 750_000, "S8": 1_000_000}
OK = b"\r"
ERROR = b"\a"
READ_CHUNK = 4096
MAX_LINE = 64


@dataclass
class SlcanCounters:
    lines: int = 0
    frames_from_host: int = 0
    frames_to_host: int = 0
    dropped_closed: int = 0       # frames from the nodes while the channel was closed
    bitrate_mismatch: int = 0
    errors: int = 0               # BEL replies (bad line, wrong state)
    overflows: int = 0            # pty buffer full


class SlcanPty(PtyPair):
    """The adapter: pty slave for python-can, attached CAN nodes behind it."""

    def __init__(self, *, required_bitrate: int = 1_000_000) -> None:
        super().__init__()
        self.required_bitrate = required_bitrate
        self.is_open = False
        self.listen_only = False
        self.bitrate: int | None = None
        self.counters = SlcanCounters()
        self._nodes: list[Any] = []
        self._buf = bytearray()

    # ---- wiring -------------------------------------------------------------------------
    def attach(self, node: Any) -> None:
        self._nodes.append(node)
        node.emit = self._emitter(node)

    def _emitter(self, source: Any) -> Callable[[can.Message], None]:
        def emit(msg: can.Message) -> None:
            for node in self._nodes:
                if node is not source:
                    node.on_frame(msg)
            self._to_host(msg)
        return emit

    # ---- host -> adapter ------------------------------------------------------------------
    def _on_readable(self) -> None:
        try:
            data = os.read(self.master, READ_CHUNK)
        except (BlockingIOError, OSError):
            return
        self._buf += data
        while True:
            i = self._buf.find(b"\r")
            if i < 0:
                if len(self._buf) > MAX_LINE:      # garbage without a terminator
                    self._buf.clear()
                    self.counters.errors += 1
                return
            line = bytes(self._buf[:i]).decode("ascii", errors="replace")
            del self._buf[:i + 1]
            self.counters.lines += 1
            self._write(self._command(line))

    def _command(self, line: str) -> bytes:
        if line == "":
            return OK
        head = line[0]
        if line in BITRATES:
            if self.is_open:
                return self._error()
            self.bitrate = BITRATES[line]
            return OK
        if head in "OL" and len(line) == 1:
            self.is_open, self.listen_only = True, head == "L"
            return OK
        if head == "C" and len(line) == 1:
            self.is_open = False
            return OK
        if line == "V":
            return b"V1013\r"
        if line == "N":
            return b"NSIM1\r"
        if line == "F":
            return b"F00\r"
        if head in "tTrR":
            return self._transmit(line)
        return self._error()

    def _transmit(self, line: str) -> bytes:
        if not self.is_open or self.listen_only:
            return self._error()
        msg = parse_frame(line)
        if msg is None:
            return self._error()
        self.counters.frames_from_host += 1
        if self.bitrate not in (None, self.required_bitrate):
            self.counters.bitrate_mismatch += 1
        else:
            for node in self._nodes:
                node.on_frame(msg)
        return b"Z\r" if msg.is_extended_id else b"z\r"

    def _error(self) -> bytes:
        self.counters.errors += 1
        return ERROR

    # ---- adapter -> host ------------------------------------------------------------------
    def _to_host(self, msg: can.Message) -> None:
        if not self.is_open:
            self.counters.dropped_closed += 1
            return
        if self.bitrate not in (None, self.required_bitrate):
            self.counters.bitrate_mismatch += 1
            return
        self.counters.frames_to_host += 1
        self._write(format_frame(msg))

    def _write(self, data: bytes) -> None:
        try:
            sent = os.write(self.master, data)
        except (BlockingIOError, OSError):
            sent = 0
        if sent < len(data):
            self.counters.overflows += 1


def format_frame(msg: can.Message) -> bytes:
    """A data or remote frame as a LAWICEL line (t/T/r/R), CR-terminated."""
    dlc = len(msg.data) if not msg.is_remote_frame else msg.dlc
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{dlc:d}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{dlc:d}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + body).encode("ascii") + b"\r"


def parse_frame(line: str) -> can.Message | None:
    """A LAWICEL transmit line -> Message, or None if it is malformed."""
    try:
        kind = line[0]
        ext = kind in "TR"
        n_id = 8 if ext else 3
        arb = int(line[1:1 + n_id], 16)
        dlc = int(line[1 + n_id])
        if dlc > 8 or arb > (0x1FFFFFFF if ext else 0x7FF):
            return None
        remote = kind in "rR"
        hexdata = line[2 + n_id:]
        if remote:
            data = b""
            if hexdata:
                return None
        else:
            if len(hexdata) != 2 * dlc:
                return None
            data = bytes.fromhex(hexdata)
    except (ValueError, IndexError):
        return None
    return can.Message(arbitration_id=arb, is_extended_id=ext, is_remote_frame=remote,
                       dlc=dlc, data=data)
