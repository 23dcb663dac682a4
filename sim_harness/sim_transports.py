"""Lockstep transports: a byte link for the serial devices and a python-can backend for the bus.

Both are real implementations of the interfaces the onboard devices use
(onboard.transports.base.ByteTransport, and python-can's BusABC wrapped by the REAL
onboard.transports.can.CanTransport), with no thread and no fd: the harness is the other end.

Direction and timing (the same rules for both):
  * host -> device: `write` / `send` hands the bytes or frame to the attached emulator
    synchronously (the device sees it at the instant the daemon sends it);
  * device -> host: the emulator calls `to_host(bytes)` / `emit(msg)`; delivery to the daemon
    is scheduled on the running loop, never called synchronously, so a reply can never arrive
    before the send that caused it has returned. With `wire_time` on (the default) delivery is
    at the instant the last bit would arrive: UART 10 bits per byte at `baud`; CAN frames at
    the bus bitrate, serialised with everything else on the bus (bus occupancy). Delivery
    times only increase, so order is preserved.

`record=True` keeps a traffic log of (time, direction, bytes) for determinism checks.
"""

from __future__ import annotations

import asyncio
import hashlib
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from onboard.transports.can import CanTransport
from onboard.transports.base import BytesCallback, StateCallback, TransportError, TransportState

UART_BITS_PER_BYTE = 10  # 8N1


class BytePeer(Protocol):
    """An emulator on the far end of a byte link. If it has a `line_baud` attribute and that
    differs from the link's baud, both directions arrive garbled (a baud mismatch)."""

    send: Callable[[bytes], None] | None

    def receive(self, data: bytes) -> None: ...


class CanPeer(Protocol):
    """An emulator on the bus: sees every frame, sends through `emit`."""

    emit: Callable[[can.Message], None] | None

    def on_frame(self, msg: can.Message) -> None: ...


@dataclass
class LinkCounters:
    opens: int = 0
    errors: int = 0
    bytes_out: int = 0          # host -> device
    bytes_in: int = 0           # device -> host, delivered
    bytes_dropped_in: int = 0   # device sent while the host port was closed
    chunks_in: int = 0
    garbled: int = 0            # bytes corrupted by a baud mismatch


@dataclass
class Traffic:
    """A time-stamped record of everything that crossed a link (determinism checks)."""

    entries: list[tuple[float, str, bytes]] = field(default_factory=list)

    def add(self, t: float, direction: str, data: bytes) -> None:
        self.entries.append((t, direction, bytes(data)))

    def digest(self) -> str:
        h = hashlib.sha256()
        for t, d, b in self.entries:
            h.update(f"{t!r}|{d}|".encode())
            h.update(b)
        return h.hexdigest()


def _loop() -> asyncio.AbstractEventLoop:
    return asyncio.get_running_loop()


class SimByteLink:
    """A UART between one onboard device (host side) and one emulator (device side).

    Host side: the ByteTransport protocol (`on_bytes`, `on_state`, `port`, `baud`,
    `async open()`, `write()`, `close()`, `counters`). Device side: `attach(peer)`.
    `max_chunk` splits deliveries into pieces (a USB-serial adapter or the kernel rarely hands
    over whole frames), which exercises the parsers' reassembly.
    """

    def __init__(self, port: str = "sim:uart", baud: int = 921600, *, wire_time: bool = True,
                 latency_s: float = 0.0, max_chunk: int | None = None,
                 record: bool = False) -> None:
        if max_chunk is not None and max_chunk < 1:
            raise ValueError(f"max_chunk must be >= 1 or None, got {max_chunk!r}")
        if latency_s < 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s!r}")
        self.port = port
        self.baud = baud
        self.wire_time = wire_time
        self.latency_s = latency_s
        self.max_chunk = max_chunk
        self.on_bytes: BytesCallback | None = None
        self.on_state: StateCallback | None = None
        self.state = TransportState.CLOSED
        self.counters = LinkCounters()
        self.traffic: Traffic | None = Traffic() if record else None
        self.peer: BytePeer | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wire_free = -float("inf")

    # ---- device side --------------------------------------------------------------------
    def attach(self, peer: BytePeer) -> None:
        self.peer = peer
        peer.send = self.to_host

    def to_host(self, data: bytes) -> None:
        """The device transmits `data`; the host gets it after the wire time (if its port is open)."""
        if not data:
            return
        if self.state is not TransportState.OPEN or self._loop is None:
            self.counters.bytes_dropped_in += len(data)
            return
        step = self.max_chunk or len(data)
        for i in range(0, len(data), step):
            self._schedule(bytes(data[i:i + step]))

    def _schedule(self, chunk: bytes) -> None:
        loop = self._loop
        assert loop is not None
        if not self.wire_time and self.latency_s == 0.0:
            loop.call_soon(self._deliver, chunk)
            return
        now = loop.time()
        start = max(now, self._wire_free)
        done = start + (len(chunk) * UART_BITS_PER_BYTE / self.baud if self.wire_time else 0.0)
        self._wire_free = done
        loop.call_at(done + self.latency_s, self._deliver, chunk)

    def _deliver(self, chunk: bytes) -> None:
        if self.state is not TransportState.OPEN:
            self.counters.bytes_dropped_in += len(chunk)
            return
        if self._mismatch():
            chunk = _garble(chunk)
            self.counters.garbled += len(chunk)
        self.counters.bytes_in += len(chunk)
        self.counters.chunks_in += 1
        if self.traffic is not None and self._loop is not None:
            self.traffic.add(self._loop.time(), "in", chunk)
        if self.on_bytes is not None:
            self.on_bytes(chunk)

    # ---- host side (ByteTransport) ------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.state is TransportState.OPEN

    async def open(self) -> None:
        if self.state is TransportState.OPEN:
            return
        self._loop = _loop()
        self.counters.opens += 1
        self._set_state(TransportState.OPEN, None)

    def write(self, data: bytes) -> None:
        if self.state is not TransportState.OPEN:
            raise TransportError(f"write to closed link {self.port!r}")
        if not data:
            return
        data = bytes(data)
        self.counters.bytes_out += len(data)
        if self.traffic is not None and self._loop is not None:
            self.traffic.add(self._loop.time(), "out", data)
        if self.peer is not None:
            if self._mismatch():
                data = _garble(data)
                self.counters.garbled += len(data)
            self.peer.receive(data)

    def _mismatch(self) -> bool:
        line = getattr(self.peer, "line_baud", None)
        return line is not None and line != self.baud

    def close(self) -> None:
        if self.state is not TransportState.CLOSED:
            self._set_state(TransportState.CLOSED, None)

    def set_baud(self, baud: int) -> None:
        self.baud = baud

    # ---- fault injection ----------------------------------------------------------------
    def unplug(self, reason: str = "link unplugged") -> None:
        """Like a USB adapter vanishing: the host sees RECONNECTING and receives nothing."""
        self.counters.errors += 1
        self._set_state(TransportState.RECONNECTING, TransportError(f"{self.port}: {reason}"))

    def replug(self) -> None:
        """The adapter is back: the host sees OPEN again (and must reconfigure the device)."""
        self.counters.opens += 1
        self._set_state(TransportState.OPEN, None)

    def _set_state(self, state: TransportState, error: Exception | None) -> None:
        self.state = state
        if self.on_state is not None:
            self.on_state(state, error)


def _garble(data: bytes) -> bytes:
    """What a UART at the wrong baud makes of a byte stream: deterministic nonsense, shorter
    or longer runs of framing errors; here a fixed byte permutation that never yields 0x3A
    (LPBUS start) or 0x02 / 0x03 (VESC starts), so no valid frame can appear by accident."""
    return bytes(_GARBLE[b] for b in data)


_GARBLE = bytes((b * 167 + 89) % 256 if (b * 167 + 89) % 256 not in (0x3A, 0x02, 0x03, 0x04)
                else 0xFF for b in range(256))


# ------------------------------------------------------------------------------- datagrams


@dataclass
class DatagramCounters:
    sent: int = 0               # host -> device
    received: int = 0           # device -> host, delivered
    dropped_in: int = 0         # device sent while the host side was closed
    send_errors: int = 0


class DatagramPeer(Protocol):
    """An emulator behind a datagram link: gets each datagram, answers through `send`."""

    send: Callable[[bytes], None] | None

    def receive(self, data: bytes) -> None: ...


class SimDatagramLink:
    """A UDP socket pair in lockstep: host side onboard.transports.udp.DatagramTransport, device
    side `attach(peer)`. Datagrams keep their boundaries and both directions are delivered on the
    loop, never inside the send (a sendto returns before the far end has the datagram): host ->
    device with call_soon, device -> host `latency_s` later (call_soon when 0). The order of
    datagrams is kept in each direction."""

    def __init__(self, address: str = "sim:udp", *, latency_s: float = 0.0, record: bool = False) -> None:
        if not latency_s >= 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s!r}")
        self.address = address
        self.latency_s = latency_s
        self.on_datagram: Callable[[bytes], None] | None = None
        self.counters = DatagramCounters()
        self.traffic: Traffic | None = Traffic() if record else None
        self.peer: DatagramPeer | None = None
        self.is_open = False
        self._loop: asyncio.AbstractEventLoop | None = None

    def attach(self, peer: DatagramPeer) -> None:
        self.peer = peer
        peer.send = self.to_host

    async def open(self) -> None:
        self._loop = _loop()
        self.is_open = True

    def send(self, data: bytes) -> bool:
        if not self.is_open:
            self.counters.send_errors += 1
            return False
        self.counters.sent += 1
        if self.traffic is not None and self._loop is not None:
            self.traffic.add(self._loop.time(), "out", data)
        if self.peer is not None and self._loop is not None:
            self._loop.call_soon(self.peer.receive, bytes(data))
        return True

    def close(self) -> None:
        self.is_open = False

    def to_host(self, data: bytes) -> None:
        loop = self._loop
        if not self.is_open or loop is None:
            self.counters.dropped_in += 1
            return
        if self.latency_s:
            loop.call_at(loop.time() + self.latency_s, self._deliver, bytes(data))
        else:
            loop.call_soon(self._deliver, bytes(data))

    def _deliver(self, data: bytes) -> None:
        if not self.is_open:
            self.counters.dropped_in += 1
            return
        self.counters.received += 1
        if self.traffic is not None and self._loop is not None:
            self.traffic.add(self._loop.time(), "in", data)
        if self.on_datagram is not None:
            self.on_datagram(data)


# ------------------------------------------------------------------------------------- CAN


def can_frame_bits(msg: can.Message) -> int:
    """Bits on the wire of a classic CAN data frame without stuffing (SOF..EOF + 3 IFS)."""
    return (67 if msg.is_extended_id else 47) + 8 * len(msg.data)


@dataclass
class BusCounters:
    tx_frames: int = 0          # host -> bus
    rx_frames: int = 0          # bus -> host, delivered
    emitted: int = 0            # by emulators
    refused: int = 0            # sends refused (bus down / fault injection)
    busy_s: float = 0.0         # wire occupancy (utilisation = busy_s / elapsed)


class SimCanBus(can.BusABC):
    """python-can backend for lockstep: the emulators are the other nodes on the bus.

    `push_delivery = True` and no fileno: received frames are pushed into the connected
    CanTransport with `dispatch` on the loop (the path a real receive takes), so no reader
    thread is needed. Until CanTransport honours `push_delivery` (see the harness report) it
    starts its thread anyway; `_recv_internal` then just waits (real time) and returns nothing,
    which keeps the lockstep deterministic but idles one thread.
    """

    push_delivery = True

    def __init__(self, channel: str = "sim-can", *, bitrate: int = 1_000_000,
                 wire_time: bool = True, record: bool = False, **kwargs: Any) -> None:
        self._nodes: list[CanPeer] = []
        self._deliver: Callable[[can.Message], None] | None = None
        self._closed = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._bus_free = -float("inf")
        self.bitrate = bitrate
        self.wire_time = wire_time
        self.refuse_sends = False
        self.counters = BusCounters()
        self.traffic: Traffic | None = Traffic() if record else None
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"lockstep CAN bus {channel!r} at {bitrate} bit/s"

    # ---- wiring -------------------------------------------------------------------------
    def attach(self, node: CanPeer) -> None:
        self._nodes.append(node)
        node.emit = lambda msg, _src=node: self._emit_from(_src, msg)

    def connect(self, target: CanTransport | Callable[[can.Message], None]) -> None:
        """Where frames for the host go: a CanTransport (its dispatch) or any callable."""
        self._deliver = target.dispatch if isinstance(target, CanTransport) else target

    # ---- host side ----------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._closed.is_set():
            raise can.CanOperationError(f"{self.channel_info}: bus is shut down")
        if self.refuse_sends:
            self.counters.refused += 1
            raise can.CanOperationError(f"{self.channel_info}: transmit refused (fault injected)")
        loop = self._running_loop()
        t = loop.time() if loop is not None else 0.0
        frame = _copy(msg, t)
        self.counters.tx_frames += 1
        self._occupy(frame, t)
        if self.traffic is not None:
            self.traffic.add(t, "out", _frame_bytes(frame))
        for node in list(self._nodes):
            node.on_frame(frame)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # Only reached from a reader thread (push delivery makes it unnecessary).
        self._closed.wait(timeout if timeout is not None else 0.05)
        return None, False

    def fileno(self) -> int:
        raise NotImplementedError("SimCanBus pushes frames (push_delivery); it has no fd")

    def shutdown(self) -> None:
        self._closed.set()
        super().shutdown()

    # ---- device side --------------------------------------------------------------------
    def _emit_from(self, source: CanPeer, msg: can.Message) -> None:
        loop = self._running_loop()
        if loop is None or self._closed.is_set():
            return
        now = loop.time()
        self.counters.emitted += 1
        frame = _copy(msg, now)
        done = self._occupy(frame, now)
        for node in list(self._nodes):  # every node sees every frame, as on a real bus
            if node is not source:
                node.on_frame(frame)
        if self.wire_time:
            loop.call_at(done, self._to_host, frame)
        else:
            loop.call_soon(self._to_host, frame)

    def inject(self, msg: can.Message) -> None:
        """Put an arbitrary frame (e.g. an error frame) on the bus for the host."""
        loop = self._running_loop()
        if loop is not None:
            loop.call_soon(self._to_host, _copy(msg, loop.time()))

    def _to_host(self, frame: can.Message) -> None:
        if self._closed.is_set():
            return
        loop = self._running_loop()
        frame.timestamp = loop.time() if loop is not None else frame.timestamp
        self.counters.rx_frames += 1
        if self.traffic is not None:
            self.traffic.add(frame.timestamp, "in", _frame_bytes(frame))
        if self._deliver is not None:
            self._deliver(frame)

    def _occupy(self, frame: can.Message, now: float) -> float:
        bits = can_frame_bits(frame) / self.bitrate
        start = max(now, self._bus_free)
        self._bus_free = start + bits
        self.counters.busy_s += bits
        return self._bus_free

    def _running_loop(self) -> asyncio.AbstractEventLoop | None:
        try:
            self._loop = asyncio.get_running_loop()
        except RuntimeError:
            pass
        return self._loop


def _copy(msg: can.Message, t: float) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data),
                       check=False)


def _frame_bytes(msg: can.Message) -> bytes:
    flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_error_frame else 0)
    return msg.arbitration_id.to_bytes(4, "big") + bytes((flags, len(msg.data))) + bytes(msg.data)


def sim_can_transport(bus: SimCanBus, *, clock: Callable[[], float],
                      on_event: Callable[[str, Exception | None], None] | None = None) -> CanTransport:
    """The REAL CanTransport on a SimCanBus, with emulator frames pushed into its dispatch."""
    transport = CanTransport(bus, clock=clock, on_event=on_event)
    bus.connect(transport)
    return transport
