"""MAVLink FTP server (FILE_TRANSFER_PROTOCOL, msg 110) rooted in the plan-library directory.

Why a server of our own: the daemon must accept a plan library from any stock client (pymavlink's
`mavftp.MAVFTP`, MAVProxy's `ftp`, QGroundControl) without trusting any path or byte it sends.
The server knows nothing about sockets or MAVLink framing: `handle(payload, client, may_write)`
takes the 251-byte FTP payload and returns reply payloads; the link wraps them in messages
addressed to the requester (PROTOCOL.md beside this file, section 3).

Protocol behaviour (what the clients rely on, PROTOCOL.md sections 2-3):
  * every reply echoes seq + 1, the session, req_opcode and the offset; NAK sizes are exact
    (1, or 2 for FailErrno with the errno in data[1]);
  * sessions are the client's numbers, kept per (sysid, compid, session) so two clients using
    session 0 do not share a file; ResetSessions closes only the requester's sessions;
  * WriteFile is an idempotent pwrite at any offset (retransmissions and reordering are normal);
  * BurstReadFile streams up to `burst_packets` ACKs, burst_complete = 1 on the last one;
  * CalcFileCRC32 uses the MAVLink/ArduPilot CRC32 (init 0, no final xor), NOT zlib.crc32; it is
    the one operation whose cost grows with the file, so it is returned as deferred work that the
    link runs off the event loop;
  * ListDirectoryWithTime (16) and unknown opcodes are NAKed UnknownCommand.

The namespace is virtual: "/" is the library directory, a leading "/" is stripped, and a path is
refused (FailErrno EACCES) if it has a ".." part or resolves (symlinks included) outside the
root. Writes are refused with FileProtected while the robot is armed and on protected names (the
active library: it changes only through validated activation), with FailErrno EPERM when the
link's signing policy refuses the sender, and with FailErrno EFBIG beyond `max_file_bytes`.
Malformed payloads are counted and never raise.
"""
from __future__ import annotations

import errno
import os
import struct
import zlib
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Callable, Iterable

from onboard.common.regular_file import open_regular

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
PAYLOAD_BYTES = 251
MAX_DATA = PAYLOAD_BYTES - HEADER.size  # 239


class Op(IntEnum):
    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    LIST_DIRECTORY_WITH_TIME = 16
    ACK = 128
    NAK = 129


class FtpError(IntEnum):
    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


WRITE_OPS = frozenset({Op.CREATE_FILE, Op.WRITE_FILE, Op.REMOVE_FILE, Op.CREATE_DIRECTORY, Op.REMOVE_DIRECTORY,
                       Op.OPEN_FILE_WO, Op.TRUNCATE_FILE, Op.RENAME})


def mavlink_crc32(data: bytes, crc: int = 0) -> int:
    """The CRC32 of MAVLink FTP (ArduPilot crc_crc32, PX4 crc32part): reflected 0xEDB88320, init 0,
    no final xor. Pass the previous value as `crc` to continue over chunks."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass(frozen=True)
class FtpPacket:
    """One FTP payload, header fields plus `size` data bytes."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    def pack(self) -> bytes:
        """The 251-byte payload (zero-padded; MAVLink 2 trims the trailing zeros on the wire)."""
        head = HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, self.size, self.req_opcode,
                           self.burst_complete, 0, self.offset & 0xFFFFFFFF)
        return (head + self.data).ljust(PAYLOAD_BYTES, b"\0")


def parse_packet(payload: bytes) -> FtpPacket:
    """Header and data of a request; the payload is zero-extended as MAVLink 2 trims it."""
    payload = bytes(payload[:PAYLOAD_BYTES]).ljust(PAYLOAD_BYTES, b"\0")
    seq, session, opcode, size, req, burst, _pad, offset = HEADER.unpack_from(payload)
    return FtpPacket(seq, session, opcode, size, req, burst, offset, payload[HEADER.size:HEADER.size + min(size, MAX_DATA)])


@dataclass(frozen=True)
class FtpLimits:
    max_file_bytes: int = 64 * 1024 * 1024  # a library beyond this is a mistake on a Pi with 1 GB
    max_sessions: int = 8                   # open files over all clients
    burst_packets: int = 32                 # ACKs per BurstReadFile before the client asks again


@dataclass
class FtpCounters:
    requests: int = 0
    naks: int = 0
    malformed: int = 0
    refused_outside_root: int = 0
    refused_protected: int = 0
    refused_unsigned: int = 0
    refused_too_large: int = 0
    bytes_written: int = 0
    bytes_read: int = 0


@dataclass(frozen=True)
class FtpResult:
    """Replies to send now, and optionally work to run off the event loop whose replies follow."""

    replies: tuple[bytes, ...] = ()
    deferred: Callable[[], tuple[bytes, ...]] | None = None


Client = tuple[int, int]  # requester's (sysid, compid)


@dataclass
class _Session:
    fd: int
    path: Path
    writable: bool


class _Refused(Exception):
    """Internal: a request refused with an FTP error code (and errno for FailErrno)."""

    def __init__(self, code: FtpError, err: int = 0) -> None:
        super().__init__(code.name)
        self.code, self.err = code, err


@dataclass
class MavFtpServer:
    """FTP over one directory. `is_armed` is asked on every write; `protected` names (relative to
    the root) may be read but never written, removed, renamed or renamed onto."""

    root: Path
    is_armed: Callable[[], bool] = lambda: False
    protected: frozenset[str] = frozenset()
    limits: FtpLimits = field(default_factory=FtpLimits)
    counters: FtpCounters = field(default_factory=FtpCounters)
    _sessions: dict[tuple[int, int, int], _Session] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.root = Path(os.path.realpath(self.root))

    # -- entry point ---------------------------------------------------------------------------

    def handle(self, payload: bytes, client: Client, may_write: bool = True) -> FtpResult:
        """Answer one request payload; never raises (a bad request gets a NAK or is counted)."""
        self.counters.requests += 1
        if len(payload) < HEADER.size:
            self.counters.malformed += 1
            return FtpResult()
        req = parse_packet(payload)
        try:
            if req.size > MAX_DATA:
                raise _Refused(FtpError.INVALID_DATA_SIZE)
            if req.opcode in WRITE_OPS:
                self._check_may_write(may_write)
            return self._dispatch(req, client)
        except _Refused as refusal:
            return FtpResult((self._nak(req, refusal.code, refusal.err),))
        except OSError as exc:
            return FtpResult((self._nak(req, *_os_error(exc)),))
        except Exception:  # a bug must not take the daemon down: answer Fail and count it
            self.counters.malformed += 1
            return FtpResult((self._nak(req, FtpError.FAIL),))

    def close(self) -> None:
        for key in list(self._sessions):
            self._close(key)

    @property
    def open_sessions(self) -> int:
        return len(self._sessions)

    # -- replies -------------------------------------------------------------------------------

    @staticmethod
    def _ack(req: FtpPacket, data: bytes = b"", offset: int | None = None, seq_step: int = 1,
             burst_complete: int = 0) -> bytes:
        return FtpPacket(req.seq + seq_step, req.session, Op.ACK, len(data), req.opcode, burst_complete,
                         req.offset if offset is None else offset, data).pack()

    def _nak(self, req: FtpPacket, code: FtpError, err: int = 0, offset: int | None = None,
             seq_step: int = 1) -> bytes:
        self.counters.naks += 1
        data = bytes((code, err & 0xFF)) if code == FtpError.FAIL_ERRNO else bytes((code,))
        return FtpPacket(req.seq + seq_step, req.session, Op.NAK, len(data), req.opcode, 0,
                         req.offset if offset is None else offset, data).pack()

    # -- policy --------------------------------------------------------------------------------

    def _check_may_write(self, may_write: bool) -> None:
        if not may_write:
            self.counters.refused_unsigned += 1
            raise _Refused(FtpError.FAIL_ERRNO, errno.EPERM)
        if self.is_armed():
            self.counters.refused_protected += 1
            raise _Refused(FtpError.FILE_PROTECTED)

    def resolve(self, raw: bytes) -> Path:
        """The real path of a request path inside the root; _Refused if it is not a clean name."""
        text = raw.split(b"\0", 1)[0]
        try:
            name = text.decode("utf-8")
        except UnicodeDecodeError:
            raise _Refused(FtpError.FAIL) from None
        parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".")]
        if any(p == ".." for p in parts):
            self.counters.refused_outside_root += 1
            raise _Refused(FtpError.FAIL_ERRNO, errno.EACCES)
        candidate = self.root.joinpath(*parts)
        real = Path(os.path.realpath(candidate))
        if real != self.root and self.root not in real.parents:
            self.counters.refused_outside_root += 1
            raise _Refused(FtpError.FAIL_ERRNO, errno.EACCES)
        return real

    def _resolve_writable(self, raw: bytes) -> Path:
        path = self.resolve(raw)
        if path == self.root or path.relative_to(self.root).as_posix() in self.protected:
            self.counters.refused_protected += 1
            raise _Refused(FtpError.FILE_PROTECTED)
        return path

    # -- dispatch ------------------------------------------------------------------------------

    def _dispatch(self, req: FtpPacket, client: Client) -> FtpResult:
        handler = _HANDLERS.get(req.opcode)
        if handler is None:
            raise _Refused(FtpError.UNKNOWN_COMMAND)
        out = handler(self, req, client)
        return out if isinstance(out, FtpResult) else FtpResult(tuple(out))

    def _key(self, req: FtpPacket, client: Client) -> tuple[int, int, int]:
        return (client[0], client[1], req.session)

    def _session(self, req: FtpPacket, client: Client) -> _Session:
        session = self._sessions.get(self._key(req, client))
        if session is None:
            raise _Refused(FtpError.INVALID_SESSION)
        return session

    def _close(self, key: tuple[int, int, int]) -> None:
        session = self._sessions.pop(key, None)
        if session is not None:
            os.close(session.fd)

    def _open(self, req: FtpPacket, client: Client, path: Path, flags: int, writable: bool) -> _Session:
        key = self._key(req, client)
        self._close(key)  # a client re-using its session number has given up on the old file
        if len(self._sessions) >= self.limits.max_sessions:
            raise _Refused(FtpError.NO_SESSIONS_AVAILABLE)
        fd = open_regular(path, flags | os.O_NOFOLLOW, 0o644)   # a FIFO neither blocks the loop nor opens
        session = _Session(fd, path, writable)
        self._sessions[key] = session
        return session

    def _none(self, req: FtpPacket, client: Client) -> list[bytes]:
        return [self._ack(req)]

    def _terminate(self, req: FtpPacket, client: Client) -> list[bytes]:
        key = self._key(req, client)
        if key not in self._sessions:
            raise _Refused(FtpError.INVALID_SESSION)
        self._close(key)
        return [self._ack(req)]

    def _reset(self, req: FtpPacket, client: Client) -> list[bytes]:
        for key in [k for k in self._sessions if k[:2] == client]:
            self._close(key)
        return [self._ack(req)]

    def _list(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self.resolve(req.data)
        if not path.is_dir():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        # Offsets index the listable entries only: clients count the entries they receive.
        entries = [text for e in sorted(os.scandir(path), key=lambda e: e.name) if (text := _dir_entry(e))]
        if req.offset >= len(entries):
            raise _Refused(FtpError.EOF)
        out = bytearray()
        for text in entries[req.offset:]:
            if len(out) + len(text) > MAX_DATA:
                break
            out += text
        return [self._ack(req, bytes(out))]

    def _open_ro(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self.resolve(req.data)
        if not path.exists():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        session = self._open(req, client, path, os.O_RDONLY, writable=False)
        size = os.fstat(session.fd).st_size
        return [self._ack(req, struct.pack("<I", min(size, 0xFFFFFFFF)))]

    def _read(self, req: FtpPacket, client: Client) -> list[bytes]:
        session = self._session(req, client)
        data = os.pread(session.fd, min(req.size or MAX_DATA, MAX_DATA), req.offset)
        if not data:
            raise _Refused(FtpError.EOF)
        self.counters.bytes_read += len(data)
        return [self._ack(req, data)]

    def _burst(self, req: FtpPacket, client: Client) -> list[bytes]:
        session = self._session(req, client)
        chunk = min(req.size or MAX_DATA, MAX_DATA)
        replies: list[bytes] = []
        offset = req.offset
        for i in range(self.limits.burst_packets):
            data = os.pread(session.fd, chunk, offset)
            if not data:
                if not replies:
                    raise _Refused(FtpError.EOF)
                replies.append(self._nak(req, FtpError.EOF, offset=offset, seq_step=i + 1))
                return replies
            self.counters.bytes_read += len(data)
            last = len(data) < chunk or i == self.limits.burst_packets - 1
            replies.append(self._ack(req, data, offset=offset, seq_step=i + 1, burst_complete=int(last)))
            offset += len(data)
            if last:
                break
        return replies

    def _create(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self._resolve_writable(req.data)
        if not path.parent.is_dir():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        self._open(req, client, path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, writable=True)
        return [self._ack(req)]

    def _open_wo(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self._resolve_writable(req.data)
        if not path.parent.is_dir():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        self._open(req, client, path, os.O_WRONLY | os.O_CREAT, writable=True)
        return [self._ack(req)]

    def _write(self, req: FtpPacket, client: Client) -> list[bytes]:
        session = self._session(req, client)
        if not session.writable:
            raise _Refused(FtpError.FAIL_ERRNO, errno.EBADF)
        self._check_size(req.offset + len(req.data))
        os.pwrite(session.fd, req.data, req.offset)
        self.counters.bytes_written += len(req.data)
        return [self._ack(req)]

    def _check_size(self, size: int) -> None:
        if size > self.limits.max_file_bytes:
            self.counters.refused_too_large += 1
            raise _Refused(FtpError.FAIL_ERRNO, errno.EFBIG)

    def _remove(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self._resolve_writable(req.data)
        if not path.is_file():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        path.unlink()
        return [self._ack(req)]

    def _mkdir(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self._resolve_writable(req.data)
        if path.exists():
            raise _Refused(FtpError.FILE_EXISTS)
        path.mkdir()
        return [self._ack(req)]

    def _rmdir(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self._resolve_writable(req.data)
        if not path.is_dir():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        path.rmdir()
        return [self._ack(req)]

    def _truncate(self, req: FtpPacket, client: Client) -> list[bytes]:
        path = self._resolve_writable(req.data)
        if not path.is_file():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        self._check_size(req.offset)
        os.truncate(path, req.offset)
        return [self._ack(req)]

    def _rename(self, req: FtpPacket, client: Client) -> list[bytes]:
        old_raw, sep, new_raw = req.data.partition(b"\0")
        if not sep or not new_raw.split(b"\0", 1)[0]:
            raise _Refused(FtpError.INVALID_DATA_SIZE)
        old, new = self._resolve_writable(old_raw), self._resolve_writable(new_raw)
        if not old.exists():
            raise _Refused(FtpError.FILE_NOT_FOUND)
        os.rename(old, new)
        return [self._ack(req)]

    def _crc(self, req: FtpPacket, client: Client) -> FtpResult:
        path = self.resolve(req.data)
        if not path.is_file():
            raise _Refused(FtpError.FILE_NOT_FOUND)

        def work() -> tuple[bytes, ...]:
            try:
                return (self._ack(req, struct.pack("<I", file_crc32(path))),)
            except OSError as exc:
                return (self._nak(req, *_os_error(exc)),)

        return FtpResult(deferred=work)


def file_crc32(path: Path, chunk: int = 1 << 20) -> int:
    """MAVLink CRC32 of a regular file, read in chunks (zlib releases the GIL on large buffers)."""
    crc = 0
    with os.fdopen(open_regular(path, os.O_RDONLY | os.O_NOFOLLOW), "rb") as f:
        while block := f.read(chunk):
            crc = mavlink_crc32(block, crc)
    return crc


def _dir_entry(entry: os.DirEntry) -> bytes | None:
    try:
        name = entry.name.encode("utf-8")
        if entry.is_dir(follow_symlinks=False):
            text = b"D" + name + b"\0"
        elif entry.is_file(follow_symlinks=False):
            text = b"F" + name + b"\t" + str(entry.stat(follow_symlinks=False).st_size).encode() + b"\0"
        else:
            return None  # symlinks and devices are not part of the namespace
    except (OSError, UnicodeEncodeError):
        return None
    return text if len(text) <= MAX_DATA else None


def _os_error(exc: OSError) -> tuple[FtpError, int]:
    if exc.errno == errno.ENOENT:
        return FtpError.FILE_NOT_FOUND, 0
    if exc.errno == errno.EEXIST:
        return FtpError.FILE_EXISTS, 0
    return FtpError.FAIL_ERRNO, exc.errno or errno.EIO


_HANDLERS: dict[int, Callable[[MavFtpServer, FtpPacket, Client], Iterable[bytes] | FtpResult]] = {
    Op.NONE: MavFtpServer._none,
    Op.TERMINATE_SESSION: MavFtpServer._terminate,
    Op.RESET_SESSIONS: MavFtpServer._reset,
    Op.LIST_DIRECTORY: MavFtpServer._list,
    Op.OPEN_FILE_RO: MavFtpServer._open_ro,
    Op.READ_FILE: MavFtpServer._read,
    Op.CREATE_FILE: MavFtpServer._create,
    Op.WRITE_FILE: MavFtpServer._write,
    Op.REMOVE_FILE: MavFtpServer._remove,
    Op.CREATE_DIRECTORY: MavFtpServer._mkdir,
    Op.REMOVE_DIRECTORY: MavFtpServer._rmdir,
    Op.OPEN_FILE_WO: MavFtpServer._open_wo,
    Op.TRUNCATE_FILE: MavFtpServer._truncate,
    Op.RENAME: MavFtpServer._rename,
    Op.CALC_FILE_CRC32: MavFtpServer._crc,
    Op.BURST_READ_FILE: MavFtpServer._burst,
}
