"""A raw pseudo-terminal pair served from the event loop: the device side of an emulated serial
device (the LPMS on its UART, the SLCAN adapter's USB serial). The daemon opens `slave_path`
like the real port; the emulator reads and writes the master end without blocking the loop."""
from __future__ import annotations

import abc
import asyncio
import os
import tty


class PtyPair(abc.ABC):
    """Raw (no echo, no line discipline) pty pair; subclasses handle the master end's bytes."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self.master)
        os.set_blocking(self.master, False)
        self.slave_path = os.ttyname(self._slave)
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> None:
        """Serve in the running loop."""
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.master, self._on_readable)

    @abc.abstractmethod
    def _on_readable(self) -> None:
        """The master end has bytes from the daemon."""

    def close(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self.master)
            self._loop = None
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
