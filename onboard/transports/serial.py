"""Asyncio byte-stream transport over a serial port (pyserial for setup, the fd for I/O).

Device-agnostic: the LPMS and the VESC UART drivers both sit on it and only see bytes.
No thread and no busy waiting: the port's fd is registered with `loop.add_reader`, reads are
non-blocking `os.read`, and writes go straight to the fd until the kernel buffer is full, then
into a bounded queue that `loop.add_writer` drains. Works on real UARTs, USB-serial adapters
and pseudo-terminals alike.

On a read or write error the port is closed, the error is reported and counted, and (unless
disabled) the port is reopened every `reconnect_delay_s` until it comes back or `close()` is
called: a USB adapter that re-enumerates reappears under the same path.
"""

from __future__ import annotations

import asyncio
import os
from dataclasses import dataclass

import serial

from onboard.transports.base import BytesCallback, StateCallback, TransportError, TransportState

READ_CHUNK = 4096


@dataclass
class TransportCounters:
    opens: int = 0
    reconnects: int = 0  # successful reopens after an error
    errors: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    reads: int = 0
    writes_queued: int = 0  # writes that could not go to the kernel at once
    write_queue_peak: int = 0
    bytes_dropped_out: int = 0  # refused because the write queue was full
    bytes_dropped_in: int = 0  # read buffer overflow (nobody called read())


class SerialTransport:
    """One serial port as an asyncio byte stream (a ByteTransport).

    Deliver received bytes either to `on_bytes(chunk)` (called in the event loop as soon as the
    fd is readable: lowest latency) or, without a callback, to `await read()`.
    `on_state(state, error)` reports open, close, errors and reconnection attempts.
    """

    def __init__(
        self,
        port: str,
        baud: int,
        *,
        on_bytes: BytesCallback | None = None,
        on_state: StateCallback | None = None,
        reconnect: bool = True,
        reconnect_delay_s: float = 0.5,
        max_write_queue: int = 64 * 1024,
        max_read_buffer: int = 1024 * 1024,
    ) -> None:
        self.port = port
        self.baud = baud
        self.on_bytes = on_bytes
        self.on_state = on_state
        self.reconnect = reconnect
        self.reconnect_delay_s = reconnect_delay_s
        self.max_write_queue = max_write_queue
        self.max_read_buffer = max_read_buffer
        self.counters = TransportCounters()
        self.state = TransportState.CLOSED
        self.last_error: Exception | None = None
        self._serial: serial.Serial | None = None
        self._fd = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._out = bytearray()
        self._in = bytearray()
        self._readable = asyncio.Event()
        self._drained = asyncio.Event()
        self._drained.set()
        self._reconnect_task: asyncio.Task[None] | None = None
        self._closing = False

    # ---- life cycle -----------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self.state is TransportState.OPEN

    async def open(self) -> None:
        """Open the port; raises TransportError naming the port and the OS reason."""
        if self._fd >= 0:
            return
        self._loop = asyncio.get_running_loop()
        self._closing = False
        self._open_now()

    def _open_now(self) -> None:
        try:
            ser = serial.Serial(self.port, self.baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(
                f"cannot open serial port {self.port!r} at {self.baud} baud: {exc}"
            ) from exc
        self._serial = ser
        self._fd = ser.fileno()
        os.set_blocking(self._fd, False)
        assert self._loop is not None
        self._loop.add_reader(self._fd, self._on_readable)
        self.counters.opens += 1
        self._set_state(TransportState.OPEN, None)
        if self._out:
            self._loop.add_writer(self._fd, self._on_writable)

    def close(self) -> None:
        """Close for good (no reconnection); pending writes are discarded."""
        self._closing = True
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
            self._reconnect_task = None
        self._release()
        self._out.clear()
        self._drained.set()
        self._readable.set()  # wake a pending read() so it can raise
        if self.state is not TransportState.CLOSED:
            self._set_state(TransportState.CLOSED, None)

    def _release(self) -> None:
        if self._fd >= 0 and self._loop is not None:
            self._loop.remove_reader(self._fd)
            self._loop.remove_writer(self._fd)
        self._fd = -1
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
            self._serial = None

    def set_baud(self, baud: int) -> None:
        """Change the host side's baud rate (after the device was told to switch)."""
        self.baud = baud
        if self._serial is not None:
            self._serial.baudrate = baud

    # ---- errors and reconnection ----------------------------------------------------------

    def _fail(self, exc: Exception) -> None:
        self.counters.errors += 1
        self.last_error = exc
        self._release()
        if self._closing:
            return
        if not self.reconnect:
            self._set_state(TransportState.CLOSED, exc)
            self._readable.set()
            return
        self._set_state(TransportState.RECONNECTING, exc)
        if self._reconnect_task is None and self._loop is not None:
            self._reconnect_task = self._loop.create_task(self._reconnect_loop())

    async def _reconnect_loop(self) -> None:
        try:
            while not self._closing:
                await asyncio.sleep(self.reconnect_delay_s)
                try:
                    self._open_now()
                except TransportError as exc:
                    self.last_error = exc
                    continue
                self.counters.reconnects += 1
                return
        finally:
            self._reconnect_task = None

    def _set_state(self, state: TransportState, error: Exception | None) -> None:
        self.state = state
        if self.on_state is not None:
            self.on_state(state, error)

    # ---- reading --------------------------------------------------------------------------

    def _on_readable(self) -> None:
        try:
            chunk = os.read(self._fd, READ_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: USB adapter gone, pty master closed
            self._fail(exc)
            return
        if not chunk:
            self._fail(TransportError(f"serial port {self.port!r} reported end of file"))
            return
        self.counters.reads += 1
        self.counters.bytes_in += len(chunk)
        if self.on_bytes is not None:
            self.on_bytes(chunk)
            return
        self._in += chunk
        overflow = len(self._in) - self.max_read_buffer
        if overflow > 0:  # keep the newest bytes; old ones are stale for a stream anyway
            del self._in[:overflow]
            self.counters.bytes_dropped_in += overflow
        self._readable.set()

    async def read(self) -> bytes:
        """Wait for and return every byte received since the last call (callback-less mode)."""
        if self.on_bytes is not None:
            raise TransportError("read() is unavailable when an on_bytes callback is set")
        while not self._in:
            if self._closing or self.state is TransportState.CLOSED:
                raise TransportError(f"serial port {self.port!r} is closed")
            self._readable.clear()
            await self._readable.wait()
        data = bytes(self._in)
        self._in.clear()
        return data

    # ---- writing --------------------------------------------------------------------------

    def write(self, data: bytes) -> None:
        """Send bytes without blocking: straight to the kernel, the rest via the write queue.

        Raises TransportError if the port is closed for good or the queue would exceed
        max_write_queue (a device that stopped reading must not grow our memory).
        While reconnecting, bytes are queued and sent after the port comes back.
        """
        if self._closing or self.state is TransportState.CLOSED:
            raise TransportError(f"write to closed serial port {self.port!r}")
        if not data:
            return
        if self._out or self._fd < 0:
            self._enqueue(data)
            return
        try:
            sent = os.write(self._fd, data)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self._fail(exc)
            raise TransportError(f"write to serial port {self.port!r} failed: {exc}") from exc
        self.counters.bytes_out += sent
        if sent < len(data):
            self._enqueue(data[sent:])

    def _enqueue(self, data: bytes) -> None:
        if len(self._out) + len(data) > self.max_write_queue:
            self.counters.bytes_dropped_out += len(data)
            raise TransportError(
                f"write queue of {self.port!r} full ({len(self._out)} of "
                f"{self.max_write_queue} bytes): the device is not draining"
            )
        first = not self._out
        self._out += data
        self.counters.writes_queued += 1
        self.counters.write_queue_peak = max(self.counters.write_queue_peak, len(self._out))
        self._drained.clear()
        if first and self._fd >= 0 and self._loop is not None:
            self._loop.add_writer(self._fd, self._on_writable)

    def _on_writable(self) -> None:
        try:
            sent = os.write(self._fd, self._out)
        except BlockingIOError:
            return
        except OSError as exc:
            self._fail(exc)
            return
        self.counters.bytes_out += sent
        del self._out[:sent]
        if not self._out:
            assert self._loop is not None
            self._loop.remove_writer(self._fd)
            self._drained.set()

    async def drain(self) -> None:
        """Wait until every queued byte has been handed to the kernel."""
        await self._drained.wait()
