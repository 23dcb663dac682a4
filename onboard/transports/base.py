"""The byte-stream interface every serial device driver talks to, whatever is behind it.

One interface, backends behind it (as python-can does for CAN): the LPMS and VESC UART drivers
see only `ByteTransport`, so a real port (onboard.transports.serial.SerialTransport) and the
harness's in-process link are interchangeable without the drivers knowing which one they have.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from typing import Protocol


class TransportError(ConnectionError):
    """The port could not be opened, or was used while closed."""


class TransportState(str, Enum):
    CLOSED = "closed"
    OPEN = "open"
    RECONNECTING = "reconnecting"


BytesCallback = Callable[[bytes], None]
StateCallback = Callable[[TransportState, "Exception | None"], None]


class ByteTransport(Protocol):
    """A byte stream to one device.

    Received bytes go to `on_bytes(chunk)` in the event loop; `on_state(state, error)` reports
    opening, closing, errors and reconnection. `write` never blocks: it raises TransportError
    when the port cannot take the bytes.
    """

    on_bytes: BytesCallback | None
    on_state: StateCallback | None
    port: str
    baud: int

    async def open(self) -> None: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...
