"""Opening a file that must be a regular file, without ever blocking on a FIFO or a device.

Why: a plain open() of a FIFO blocks until its other end opens (forever, in a daemon's event loop
or in `tailrightd --check`), and a device may block or stream without end. Opening with
O_NONBLOCK returns at once (or fails with ENXIO for a write-only FIFO without a reader); fstat
then tells what was opened, and anything but a regular file is refused before a byte is read.
"""
from __future__ import annotations

import errno
import os
import stat

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class NotRegularFile(OSError):
    """The path is a directory, FIFO, device or socket (errno EISDIR for a directory, else EINVAL)."""


def open_regular(path: str | os.PathLike[str], flags: int = os.O_RDONLY, mode: int = 0o644) -> int:
    """os.open(path, flags) for a regular file only, never blocking; the fd returned is blocking."""
    fd = os.open(path, flags | os.O_NONBLOCK | os.O_CLOEXEC, mode)
    try:
        st_mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(st_mode):
            kind = next((name for test, name in _KINDS if test(st_mode)), "not a regular file")
            code = errno.EISDIR if stat.S_ISDIR(st_mode) else errno.EINVAL
            raise NotRegularFile(code, f"{kind}, not a regular file", os.fspath(path))
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_regular(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """The bytes of a regular file of at most max_bytes (ValueError if larger)."""
    with os.fdopen(open_regular(path), "rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{os.fspath(path)}: larger than {max_bytes} bytes")
    return data
