"""MAVLink 2 message signing for the ground link: key file, timestamps, admission policy.

Why this module: with a key configured, only holders of the key may command the robot, set
parameters or write files. pymavlink implements the signature (PROTOCOL.md section 4); this module adds
what the daemon needs around it:

  * `load_key` refuses a key file that is not exactly 32 bytes, or is readable or writable by
    group or others, or is owned by another user: a leaked key is a remote control for anyone.
  * `TimestampStore` persists the signing timestamp (10 us units since 2015-01-01) so that after a
    restart -- a Pi 3B+ has no RTC and may boot with an old clock -- our timestamps never go back
    and old recorded frames are not accepted as a "new stream".
  * `install_signing` configures a pymavlink `MAVLink` object. Its allow-unsigned callback admits
    only telemetry-safe message ids (the callback cannot tell unsigned from badly signed frames,
    so it must admit nothing that acts). FILE_TRANSFER_PROTOCOL is admitted for reads; the link
    passes `msg._signed` to the FTP server, which refuses writes from unsigned senders.
  * `strict_check_signature` replaces pymavlink's check, which records a stream's timestamp
    BEFORE comparing the signature: one forged frame with a timestamp far in the future would
    make every later genuine frame of that stream "old" (a denial of service). Ours records the
    timestamp only for frames whose signature is correct.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from onboard.common.atomic_file import write_atomic

KEY_BYTES = 32
EPOCH_2015_UNIX_S = 1_420_070_400
TICKS_PER_S = 100_000               # signing timestamps count 10 us
NEW_STREAM_WINDOW = 6_000_000       # pymavlink's 1 min grace for a stream not seen before
RESTART_MARGIN = 6_000_000          # persisted value + this at start: covers one save interval

# Messages that only ask for telemetry (or carry radio status), safe to accept unsigned.
TELEMETRY_SAFE_IDS = frozenset({
    0,    # HEARTBEAT
    4,    # PING
    20,   # PARAM_REQUEST_READ
    21,   # PARAM_REQUEST_LIST
    43,   # MISSION_REQUEST_LIST: answered with MISSION_COUNT 0
    109,  # RADIO_STATUS
    110,  # FILE_TRANSFER_PROTOCOL: reads only, writes are refused by the FTP server when unsigned
    111,  # TIMESYNC
})

_SIGN_TAIL = struct.Struct("<IH")


class KeyFileError(ValueError):
    """A signing key file that must not be used; the message names the file and the problem."""


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a 32-byte raw key, refusing files others could read or replace."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot open signing key: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"{p}: signing key is not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(f"{p}: signing key has mode {mode:04o}, readable or writable by group/others "
                               f"(allowed: 0600 or 0400; run chmod 600 {p})")
        if st.st_uid not in (0, os.geteuid()):
            raise KeyFileError(f"{p}: signing key is owned by uid {st.st_uid} (allowed: root or uid {os.geteuid()})")
        data = os.read(fd, KEY_BYTES + 1)
    finally:
        os.close(fd)
    if len(data) != KEY_BYTES:
        raise KeyFileError(f"{p}: signing key is {len(data)} bytes (allowed: exactly {KEY_BYTES} raw bytes; "
                           "make one with `tailright keygen -o FILE`)")
    return data


def timestamp_from_unix(t: float) -> int:
    """Signing timestamp (10 us since 2015-01-01 UTC) of a Unix time in seconds."""
    return max(0, int((t - EPOCH_2015_UNIX_S) * TICKS_PER_S))


@dataclass(frozen=True)
class TimestampStore:
    """One decimal number in a small file, replaced atomically."""

    path: Path

    def load(self) -> int:
        """The persisted timestamp, or 0 if the file is missing or unreadable (never raises)."""
        try:
            value = int(self.path.read_text(encoding="ascii").strip())
        except (OSError, ValueError, UnicodeDecodeError):
            return 0
        return value if 0 <= value < 1 << 48 else 0

    def save(self, timestamp: int) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, f"{int(timestamp)}\n".encode("ascii"))


def start_timestamp(now_unix: float, persisted: int) -> int:
    """Where our timestamps start: never behind the persisted value (plus one save interval)."""
    return max(timestamp_from_unix(now_unix), persisted + RESTART_MARGIN if persisted else 0)


def strict_check_signature(signing: Any, msgbuf: bytes, src_system: int, src_component: int) -> bool:
    """pymavlink's timestamp rules, but a stream's timestamp moves only on a correct signature."""
    link_id = msgbuf[-13]
    low, high = _SIGN_TAIL.unpack(bytes(msgbuf[-12:-6]))
    timestamp = low + (high << 32)
    stream = (link_id, src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # replayed or reordered
    if last is None and timestamp + NEW_STREAM_WINDOW < signing.timestamp:
        return False  # an old recording presented as a new stream
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def install_signing(mav: Any, key: bytes, timestamp: int, link_id: int = 0,
                    allow_unsigned: Callable[[int], bool] = TELEMETRY_SAFE_IDS.__contains__) -> None:
    """Sign everything `mav` sends and check everything it parses (what mavutil.setup_signing does,
    on a bare MAVLink object, with the strict check)."""
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"signing key is {len(key)} bytes (allowed: {KEY_BYTES})")
    signing = mav.signing
    signing.secret_key = bytes(key)
    signing.sign_outgoing = True
    signing.timestamp = int(timestamp)
    signing.link_id = int(link_id)
    signing.allow_unsigned_callback = lambda _mav, msg_id: bool(allow_unsigned(msg_id))
    mav.check_signature = lambda msgbuf, src_system, src_component: strict_check_signature(
        signing, msgbuf, src_system, src_component)
