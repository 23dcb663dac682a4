"""An emulated device behind a real UDP socket on the loopback (real-time runs: the daemon in
its own process talks to it through its production UdpTransport).

The socket is bound at construction to `port` (0: a free one, so each harness worker has its
own; `port` then says which) and served by the running loop from `start()`. Replies go to the
source address of the last datagram the device accepted, as the A1's board answers the SDK's
connected socket. `latency_s` delays every reply (the link latency drawn in sweeps).
"""
from __future__ import annotations

import asyncio
import socket
from typing import Any


class UdpPeer:
    """Serves `device` (a datagram peer: `receive(bytes)`, `counters.commands`, `send` set here)."""

    def __init__(self, device: Any, port: int = 0, host: str = "127.0.0.1", latency_s: float = 0.0) -> None:
        self.device = device
        self.latency_s = latency_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()
        self.peer_addr: tuple[str, int] | None = None
        self.datagrams_in = 0
        self.send_errors = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        device.send = self._send

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.sock.fileno(), self._readable)

    def _readable(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.send_errors += 1          # e.g. ICMP port unreachable from an earlier reply
                return
            self.datagrams_in += 1
            previous, before = self.peer_addr, self.device.counters.commands
            self.peer_addr = addr              # a reply during receive goes to this sender
            self.device.receive(data)
            if self.device.counters.commands == before and previous is not None:
                self.peer_addr = previous      # not a valid command: keep answering the last sender

    def _send(self, data: bytes) -> None:
        addr = self.peer_addr
        if addr is None:
            return
        if self.latency_s and self._loop is not None:
            self._loop.call_later(self.latency_s, self._sendto, data, addr)
        else:
            self._sendto(data, addr)

    def _sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.send_errors += 1

    def close(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self.sock.fileno())
            self._loop = None
        self.sock.close()
