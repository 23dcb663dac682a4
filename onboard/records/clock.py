"""How a session's log times become UTC: log_time = t_ns + offset_ns.

Every record carries `t_ns`, the daemon's clock (CLOCK_MONOTONIC on the robot, virtual time in a
lockstep simulation): exact intervals, immune to clock steps. Foxglove and every MCAP tool read a
message's log_time as nanoseconds since the UNIX epoch, so the logger writes
log_time = t_ns + offset_ns and keeps t_ns in the message: nothing is lost and intervals stay exact.

* On the robot (`system_log_clock`) the offset is CLOCK_REALTIME - CLOCK_MONOTONIC, read by the
  logger process when a session opens (off the control process). A Pi 3B+ has no RTC: until
  systemd-timesyncd has synchronised the clock, "UTC" may be days off. Whether it was synchronised
  is read at the same instant, the way `timedatectl show -p NTPSynchronized` reads it (adjtimex:
  maximum error below 16 s, systemd's ntp_synced()), with timesyncd's own flag file beside it, and
  written to the log's metadata "clock".
* In simulation (`simulated_log_clock`) the offset is a fixed, configurable base: the same seed
  gives the same log, byte for byte.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import datetime as dt
import os
import time
from dataclasses import dataclass
from pathlib import Path

#: Default epoch of simulated logs: virtual time 0 is this instant (UTC).
SIM_EPOCH_UTC = "2026-01-01T00:00:00Z"
CLOCK_METADATA = "clock"
TIMESYNCD_FLAG = Path("/run/systemd/timesync/synchronized")  # touched by timesyncd on each sync
NTP_MAX_ERROR_US = 16_000_000      # systemd's ntp_synced(): maxerror below 16 s is synchronised
_STA_UNSYNC = 0x0040


@dataclass(frozen=True)
class LogClock:
    """One session's mapping to UTC and what is known about it (MCAP metadata "clock")."""

    offset_ns: int
    metadata: dict[str, str]

    def log_time(self, t_ns: int) -> int:
        """UTC ns of a record time (never negative: MCAP times are unsigned)."""
        return max(t_ns + self.offset_ns, 0)


def utc_text(epoch_ns: int) -> str:
    """An epoch time in ns as ISO 8601 UTC with microseconds."""
    t = dt.datetime.fromtimestamp(epoch_ns // 1000 / 1e6, tz=dt.timezone.utc)
    return t.strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def parse_utc(text: str) -> int:
    """ISO 8601 UTC (e.g. 2026-01-01T00:00:00Z) as epoch ns; ValueError says what is accepted."""
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"epoch {text!r}: expected an ISO 8601 UTC time such as {SIM_EPOCH_UTC}") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return int(round(t.timestamp() * 1e6)) * 1000


def simulated_log_clock(base_utc: str = SIM_EPOCH_UTC) -> LogClock:
    """Virtual time 0 at `base_utc`: deterministic log times for a simulated drop."""
    offset = parse_utc(base_utc)
    return LogClock(offset, {"time_base": "simulation", "epoch_offset_ns": str(offset),
                             "t_ns_zero_utc": utc_text(offset), "synchronized": "not applicable: simulated clock",
                             "t_ns": "virtual time of the simulation, ns"})


def _realtime_minus_monotonic() -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC in ns, from the tightest of three bracketed reads."""
    best = None
    for _ in range(3):
        m0 = time.monotonic_ns()
        r = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[0]:
            best = (m1 - m0, r - (m0 + m1) // 2)
    return best[1]


class _Timex(ctypes.Structure):
    # struct timex up to `tolerance` (Linux, glibc); the rest of the struct is room the kernel fills.
    _fields_ = [("modes", ctypes.c_uint), ("offset", ctypes.c_long), ("freq", ctypes.c_long),
                ("maxerror", ctypes.c_long), ("esterror", ctypes.c_long), ("status", ctypes.c_int),
                ("constant", ctypes.c_long), ("precision", ctypes.c_long), ("tolerance", ctypes.c_long),
                ("_rest", ctypes.c_byte * 256)]


def ntp_state() -> dict[str, str]:
    """Whether the system clock is NTP-synchronised now (adjtimex, as timedatectl reads it)."""
    out: dict[str, str] = {"timesyncd_flag": "yes" if TIMESYNCD_FLAG.exists() else "no"}
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        tx = _Timex()
        if libc.adjtimex(ctypes.byref(tx)) < 0:
            raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
    except (OSError, AttributeError) as exc:
        out.update(synchronized="unknown", sync_source=f"adjtimex unavailable ({exc})")
        return out
    synced = tx.maxerror < NTP_MAX_ERROR_US
    out.update(synchronized="yes" if synced else "no", sync_source="adjtimex maxerror < 16 s (timedatectl NTPSynchronized)",
               maxerror_us=str(tx.maxerror), esterror_us=str(tx.esterror),
               kernel_unsync_flag="yes" if tx.status & _STA_UNSYNC else "no")
    return out


def system_log_clock() -> LogClock:
    """The robot's mapping: the system clock now, with its synchronisation state."""
    offset = _realtime_minus_monotonic()
    meta = {"time_base": "system", "epoch_offset_ns": str(offset), "t_ns_zero_utc": utc_text(offset),
            "t_ns": "CLOCK_MONOTONIC of the daemon, ns", **ntp_state()}
    return LogClock(offset, meta)
