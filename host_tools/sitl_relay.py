"""The SITL's MAVLink relay: the daemon's link on one side, the ground stations on the other.

Why a relay: the drop rig has to open when the robot is released, and in `tailright sitl` the
release comes from a ground station (MAV_CMD_USER_1) to the unchanged daemon. The relay
forwards every datagram unchanged both ways (signed frames stay signed, as through
mavlink-router on a robot) and reads on the way what the rig needs: the daemon's HEARTBEAT
(its phase, custom_mode) and the COMMAND_ACK that accepts a release.

  daemon (link.url = udpout:127.0.0.1:<inner>)  <->  inner socket | relay | outer socket  <->  ground stations

The outer socket is "the robot" for the ground stations: it sends to the configured ground
station address (127.0.0.1:14550 by default, where QGroundControl and MAVProxy listen, as PX4
and ArduPilot SITL do) and to every peer that sent to it in the last PEER_TIMEOUT_S (e.g.
`tailright upload --to 127.0.0.1:14555`, MAVSDK, a second MAVProxy).
"""
from __future__ import annotations

import asyncio
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

PEER_TIMEOUT_S = 10.0
RELEASE = mavlink.MAV_CMD_USER_1

Addr = tuple[str, int]


@dataclass
class DaemonView:
    """What the relay read from the daemon's side."""

    phase: int | None = None        # HEARTBEAT custom_mode (onboard.core.phases.Phase)
    armed: bool = False
    releases: int = 0               # accepted release commands (COMMAND_ACK ACCEPTED for MAV_CMD_USER_1)
    datagrams_in: int = 0
    datagrams_out: int = 0


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Addr], None]) -> None:
        self.on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_datagram(data, addr[:2])

    def error_received(self, exc: Exception) -> None:
        pass      # a ground station that went away (ICMP port unreachable): nothing to do


class Relay:
    def __init__(self, gcs: Addr, listen: Addr, daemon_component: int = 1) -> None:
        self.gcs, self.listen, self.component = gcs, listen, daemon_component
        self.view = DaemonView()
        self._inner: asyncio.DatagramTransport | None = None
        self._outer: asyncio.DatagramTransport | None = None
        self._daemon: Addr | None = None
        self._peers: dict[Addr, float] = {}
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self._inner, _ = await loop.create_datagram_endpoint(lambda: _Side(self._from_daemon),
                                                             local_addr=("127.0.0.1", 0))
        self._outer, _ = await loop.create_datagram_endpoint(lambda: _Side(self._from_gcs), local_addr=self.listen)

    @property
    def daemon_url(self) -> str:
        """The daemon's link.url."""
        assert self._inner is not None, "open() first"
        return "udpout:127.0.0.1:%d" % self._inner.get_extra_info("sockname")[1]

    @property
    def robot_address(self) -> Addr:
        """Where ground stations reach the robot (the outer socket)."""
        assert self._outer is not None, "open() first"
        return tuple(self._outer.get_extra_info("sockname")[:2])  # type: ignore[return-value]

    def close(self) -> None:
        for t in (self._inner, self._outer):
            if t is not None:
                t.close()
        self._inner = self._outer = None

    def _from_daemon(self, data: bytes, addr: Addr) -> None:
        self._daemon = addr
        self.view.datagrams_out += 1
        self._read(data)
        if self._outer is None:
            return
        now = time.monotonic()
        for peer in [p for p, seen in self._peers.items() if now - seen > PEER_TIMEOUT_S]:
            del self._peers[peer]
        for peer in {self.gcs, *self._peers}:
            self._outer.sendto(data, peer)

    def _from_gcs(self, data: bytes, addr: Addr) -> None:
        self.view.datagrams_in += 1
        self._peers[addr] = time.monotonic()
        if self._daemon is not None and self._inner is not None:
            self._inner.sendto(data, self._daemon)

    def _read(self, data: bytes) -> None:
        p = self._parser
        p.buf, p.buf_index, p.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        try:
            messages = p.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - the relay forwards whatever it cannot read
            return
        for m in messages:
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.get_srcComponent() == self.component:
                self.view.phase = int(m.custom_mode)
                self.view.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "COMMAND_ACK" and m.command == RELEASE and m.result == mavlink.MAV_RESULT_ACCEPTED:
                self.view.releases += 1
