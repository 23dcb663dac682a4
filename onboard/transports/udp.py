"""Datagrams to one peer: the interface the A1 leg driver talks to, and its UDP backend.

The SDK's socket (unitree_legged_sdk `UDP::init`) is bound to a local port and then connected to
the robot, non-blocking: only datagrams from the robot's address are delivered, and a send never
waits. `UdpTransport` does the same through asyncio (create_datagram_endpoint with local_addr
and remote_addr binds and connects); the harness's lockstep link implements the same protocol.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from onboard.transports.base import TransportError

log = logging.getLogger("tailrightd")

DatagramCallback = Callable[[bytes], None]


class DatagramTransport(Protocol):
    """One datagram peer. Received datagrams go to `on_datagram` in the event loop; `send`
    never blocks and returns False when the datagram could not be handed to the network."""

    on_datagram: DatagramCallback | None
    address: str

    async def open(self) -> None: ...

    def send(self, data: bytes) -> bool: ...

    def close(self) -> None: ...


@dataclass
class UdpCounters:
    sent: int = 0
    received: int = 0
    send_errors: int = 0       # closed, or the kernel refused (buffer full, no route)
    socket_errors: int = 0     # reported asynchronously (e.g. ICMP port unreachable)


class UdpTransport(asyncio.DatagramProtocol):
    """A UDP socket bound to `local` and connected to `remote` (as the SDK's)."""

    def __init__(self, local: tuple[str, int], remote: tuple[str, int]) -> None:
        self.local, self.remote = local, remote
        self.address = f"udp {local[0]}:{local[1]} -> {remote[0]}:{remote[1]}"
        self.on_datagram: DatagramCallback | None = None
        self.counters = UdpCounters()
        self.last_error: Exception | None = None
        self._transport: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: self, local_addr=self.local, remote_addr=self.remote)
        except OSError as exc:
            raise TransportError(f"{self.address}: cannot bind and connect ({exc})") from exc
        sock = self._transport.get_extra_info("sockname")
        if sock is not None:
            self.local = (str(sock[0]), int(sock[1]))

    def send(self, data: bytes) -> bool:
        tr = self._transport
        if tr is None or tr.is_closing():
            self.counters.send_errors += 1
            return False
        if tr.get_write_buffer_size():    # the kernel refused earlier ones: do not queue behind them
            self.counters.send_errors += 1
            return False
        tr.sendto(data)
        self.counters.sent += 1
        return True

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    # ---- asyncio.DatagramProtocol --------------------------------------------------------
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.counters.received += 1
        if self.on_datagram is not None:
            self.on_datagram(data)

    def error_received(self, exc: Exception) -> None:
        self.counters.socket_errors += 1
        self.last_error = exc
