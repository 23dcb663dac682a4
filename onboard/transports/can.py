"""One CAN bus for the whole tail: a python-can `Bus` with an asyncio reader and a send that
never raises into the control loop.

The AK60-6 motors (standard IDs) and the VESC (extended IDs) share this bus; devices register
a handler for the kind of ID they speak and never learn which backend is behind it
(socketcan on the robot, slcan / serial adapters on a bench, the virtual bus in tests).

Reading: where the bus has a file descriptor (socketcan, slcan) it is watched with
`loop.add_reader`; otherwise (virtual) a daemon thread blocks in `recv` and hands frames to the
loop with `call_soon_threadsafe`. We do not use `can.Notifier` because its reader thread dies
on the first receive error, silently stopping every device; here errors are counted, reported
and retried after a back-off.

Errors: error frames are counted by class (linux/can/error.h); bus-off is reported once per
episode; a failed send is counted and reported once per run of failures, and `send` returns
False. Sends use timeout 0 so a full transmit queue costs a dropped frame, not a stalled tick.
"""

from __future__ import annotations

import asyncio
import errno
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

if TYPE_CHECKING:
    from onboard.config import CanConfig

Handler = Callable[[can.Message], None]
EventCallback = Callable[[str, "Exception | None"], None]

# linux/can/error.h: error class bits in the arbitration id of an error frame
ERROR_CLASSES = {
    0x001: "tx-timeout",
    0x002: "lost-arbitration",
    0x004: "controller",
    0x008: "protocol",
    0x010: "transceiver",
    0x020: "no-ack",
    0x040: "bus-off",
    0x080: "bus-error",
    0x100: "restarted",
}
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL = 0x004
CAN_ERR_CRTL_RX_OVERFLOW = 0x01   # data[1]: the controller dropped frames (MCP2515: 2 buffers)
RX_RETRY_S = 0.1


class CanTransportError(ConnectionError):
    """The bus could not be opened (names interface, channel and bitrate)."""


@dataclass
class CanCounters:
    rx_frames: int = 0
    tx_frames: int = 0
    tx_failures: int = 0
    error_frames: int = 0
    error_classes: dict[str, int] = field(default_factory=dict)
    rx_overflows: int = 0
    bus_off_events: int = 0
    rx_errors: int = 0
    unhandled: int = 0          # frames no handler was registered for
    remote_frames: int = 0      # nobody on this bus uses them; not dispatched
    handler_errors: int = 0     # a device handler raised (a bug; counted, never fatal)


class CanTransport:
    """Wraps one python-can bus. Create, `add_handler`, `await start()`, `send`, `close`."""

    def __init__(self, bus: can.BusABC, *, clock: Callable[[], float],
                 on_event: EventCallback | None = None, thread_poll_s: float = 0.05) -> None:
        self.bus = bus
        self.clock = clock
        self.on_event = on_event
        self.thread_poll_s = thread_poll_s
        self.counters = CanCounters()
        self.bus_off = False
        self.last_error: Exception | None = None
        self.last_error_time: float | None = None
        self._std: list[Handler] = []
        self._ext: list[Handler] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fd = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tx_failing = False
        self._retry: asyncio.TimerHandle | None = None
        self._tx: dict[tuple[int, bool], can.Message] = {}

    @classmethod
    def from_config(cls, can_cfg: CanConfig, *, clock: Callable[[], float],
                    on_event: EventCallback | None = None, **bus_kwargs: Any) -> "CanTransport":
        """Open the bus described by a CanConfig (interface, channel, bitrate)."""
        try:
            bus = can.Bus(interface=can_cfg.interface, channel=can_cfg.channel,
                          bitrate=can_cfg.bitrate, **bus_kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise CanTransportError(
                f"cannot open CAN bus (can.interface={can_cfg.interface!r}, "
                f"can.channel={can_cfg.channel!r}, can.bitrate={can_cfg.bitrate}): {exc}. "
                "For socketcan the interface must be up (systemd brings it up at 1 Mbit/s).")\
                from exc
        return cls(bus, clock=clock, on_event=on_event)

    # ---- handlers -------------------------------------------------------------------------
    def add_handler(self, handler: Handler, *, extended: bool) -> None:
        """Call handler(msg) in the event loop for every data frame of that ID kind."""
        (self._ext if extended else self._std).append(handler)

    def remove_handler(self, handler: Handler, *, extended: bool) -> None:
        (self._ext if extended else self._std).remove(handler)

    # ---- life cycle -----------------------------------------------------------------------
    async def start(self) -> None:
        """Start reading in the running loop."""
        self._loop = asyncio.get_running_loop()
        self._stop.clear()
        if getattr(self.bus, "push_delivery", False):
            return  # the backend calls dispatch() on the loop itself (the lockstep harness)
        try:
            fd = self.bus.fileno()
        except NotImplementedError:
            fd = -1
        if fd >= 0:
            self._fd = fd
            self._loop.add_reader(fd, self._drain_fd)
        else:
            self._thread = threading.Thread(target=self._rx_thread, daemon=True,
                                            name=f"can-rx {self.bus.channel_info}")
            self._thread.start()

    def close(self) -> None:
        """Stop reading and shut the bus down (idempotent)."""
        self._stop.set()
        if self._retry is not None:
            self._retry.cancel()
            self._retry = None
        if self._fd >= 0 and self._loop is not None:
            self._loop.remove_reader(self._fd)
            self._fd = -1
        if self._thread is not None:
            self._thread.join(timeout=max(1.0, 4 * self.thread_poll_s))
            self._thread = None
        self.bus.shutdown()

    async def __aenter__(self) -> "CanTransport":
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    # ---- sending --------------------------------------------------------------------------
    def send(self, arbitration_id: int, data: bytes, *, extended: bool) -> bool:
        """Send one data frame now; False (counted, reported once per run) if it failed.

        One Message per identifier, refilled for every frame: the motors and the VESC send three
        frames per control tick, and building a can.Message costs more than the rest of the
        send path. A python-can bus turns the message into its wire form inside send() (socketcan,
        slcan and serial write it, the virtual bus copies it), so nothing holds it afterwards.
        """
        key = (arbitration_id, extended)
        msg = self._tx.get(key)
        if msg is None:
            # Positional: (timestamp, arbitration_id, is_extended_id, is_remote_frame,
            # is_error_frame, channel, dlc (None: len(data)), data)
            msg = self._tx[key] = can.Message(0.0, arbitration_id, extended, False, False, None, None, data)
            msg.is_rx = False
        else:
            msg.data = data
            msg.dlc = len(data)
        return self.send_message(msg)

    def send_message(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0)
        except (can.CanError, OSError, ValueError) as exc:
            self.counters.tx_failures += 1
            self._note_error(exc)
            if not self._tx_failing:
                self._tx_failing = True
                self._report(f"CAN send failed ({_describe_send_error(exc)}); frames are being "
                             "dropped", exc)
            return False
        self.counters.tx_frames += 1
        if self._tx_failing:
            self._tx_failing = False
            self._report("CAN send works again", None)
        return True

    # ---- receiving ------------------------------------------------------------------------
    def _drain_fd(self) -> None:
        """Readable fd: take every frame queued now (not just one, so a burst is one wake-up)."""
        for _ in range(256):
            try:
                msg = self.bus.recv(0)
            except (can.CanError, OSError, ValueError) as exc:
                self._rx_failed(exc)
                # a socket stuck in an error state stays readable: back off instead of spinning
                if self._loop is not None and self._fd >= 0:
                    self._loop.remove_reader(self._fd)
                    self._retry = self._loop.call_later(RX_RETRY_S, self._resume_fd)
                return
            if msg is None:
                return
            self.dispatch(msg)

    def _resume_fd(self) -> None:
        self._retry = None
        if not self._stop.is_set() and self._loop is not None and self._fd >= 0:
            self._loop.add_reader(self._fd, self._drain_fd)

    def _rx_thread(self) -> None:
        loop = self._loop
        assert loop is not None
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(self.thread_poll_s)
            except Exception as exc:  # noqa: BLE001 - any backend error: count, back off, retry
                if self._stop.is_set():
                    return
                try:
                    loop.call_soon_threadsafe(self._rx_failed, exc)
                except RuntimeError:
                    return           # loop closed
                self._stop.wait(RX_RETRY_S)
                continue
            if msg is not None:
                try:
                    loop.call_soon_threadsafe(self.dispatch, msg)
                except RuntimeError:
                    return

    def _rx_failed(self, exc: Exception) -> None:
        self.counters.rx_errors += 1
        self._note_error(exc)
        self._report(f"CAN receive failed: {exc}", exc)

    def dispatch(self, msg: can.Message) -> None:
        """Route one received frame (public so a harness can inject frames in lockstep)."""
        c = self.counters
        c.rx_frames += 1
        if msg.is_error_frame:
            self._on_error_frame(msg)
            return
        if self.bus_off:
            self.bus_off = False
            self._report("CAN bus carries frames again after bus-off", None)
        if msg.is_remote_frame:
            c.remote_frames += 1
            return
        handlers = self._ext if msg.is_extended_id else self._std
        if not handlers:
            c.unhandled += 1
            return
        for handler in handlers:
            try:
                handler(msg)
            except Exception as exc:  # noqa: BLE001 - a device bug must not stop the bus
                c.handler_errors += 1
                self._note_error(exc)
                self._report(f"CAN handler {getattr(handler, '__qualname__', handler)!s} "
                             f"raised on id 0x{msg.arbitration_id:X}: {exc!r}", exc)

    def _on_error_frame(self, msg: can.Message) -> None:
        c = self.counters
        c.error_frames += 1
        cls = msg.arbitration_id & 0x1FF
        for bit, name in ERROR_CLASSES.items():
            if cls & bit:
                c.error_classes[name] = c.error_classes.get(name, 0) + 1
        if cls & CAN_ERR_CRTL and len(msg.data) > 1 and msg.data[1] & CAN_ERR_CRTL_RX_OVERFLOW:
            c.rx_overflows += 1
        if cls & CAN_ERR_BUSOFF and not self.bus_off:
            self.bus_off = True
            c.bus_off_events += 1
            self._report("CAN bus-off: the controller stopped transmitting (check wiring, "
                         "termination and that every node runs at the same bit rate)", None)
        elif cls & CAN_ERR_RESTARTED and self.bus_off:
            self.bus_off = False
            self._report("CAN controller restarted after bus-off", None)

    # ---- reporting ------------------------------------------------------------------------
    def _note_error(self, exc: Exception) -> None:
        self.last_error = exc
        self.last_error_time = self.clock()

    def _report(self, text: str, exc: Exception | None) -> None:
        if self.on_event is not None:
            try:
                self.on_event(text, exc)
            except Exception:  # noqa: BLE001 - a broken reporter must not break the bus
                pass


def _describe_send_error(exc: Exception) -> str:
    code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
    if code == errno.ENOBUFS:
        return "transmit queue full: the bus is saturated or nobody acknowledges frames"
    if code == errno.ENETDOWN:
        return "interface down or bus-off"
    return str(exc) or type(exc).__name__
