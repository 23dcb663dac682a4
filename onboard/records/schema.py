"""Fixed-size log records and the shared-memory ring that carries them off the control path.

The control process fills preallocated numpy structured records (one dtype per channel, every
record starts with `t_ns`, the injected clock in nanoseconds) and `LogRing.put`s them: a copy
into a slot of a single-producer / single-consumer ring in shared memory. `put` never blocks and
never grows memory: when the ring is full, or the consumer holds the index lock at that instant,
the record is dropped or its publication deferred, and counted. The logger process (logger.py)
drains the ring, turns records into JSON and writes MCAP.

Why a lock at all in a lock-free design: the Pi's Cortex-A53 orders memory weakly, and Python
offers no fences; the semaphore behind multiprocessing.Lock is the barrier that makes a slot's
bytes visible before the index that publishes it. The producer only ever try-acquires it.
"""
from __future__ import annotations

import math
import multiprocessing
import struct
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from typing import Any, Iterator, Sequence

import numpy as np

from onboard.core.phases import EventKind, FaultReason, LengthMode, Phase, TailMode

DETAIL_BYTES = 120  # event detail text, UTF-8, truncated
MAX_NDX = 18
MAX_NU = 3


@dataclass(frozen=True)
class ChannelSpec:
    """One log channel: MCAP topic, record layout, names for enum codes, field descriptions."""

    id: int
    topic: str
    dtype: np.dtype
    description: str
    enums: dict[str, tuple[str, ...]] = field(default_factory=dict)
    fields: dict[str, str] = field(default_factory=dict)

    def new_record(self) -> np.ndarray:
        """A zeroed record (shape (1,)) to fill and put; allocate once, reuse every tick."""
        return np.zeros(1, dtype=self.dtype)


def _names(enum: Any) -> tuple[str, ...]:
    return tuple(m.name.lower() for m in sorted(enum, key=int))


_F8 = "<f8"
IMU = ChannelSpec(
    1, "/imu", np.dtype([("t_ns", "<i8"), ("sensor_timestamp", "<u4"), ("quat_xyzw", _F8, 4),
                         ("gyro_rad_s", _F8, 3), ("acc_m_s2", _F8, 3)]),
    "IMU sample in the body frame: attitude body to world, body rate, specific force",
)
TAIL_STATE = ChannelSpec(
    2, "/tail_state", np.dtype([("t_ns", "<i8"), ("pitch_rad", _F8), ("yaw_rad", _F8), ("length_m", _F8),
                                ("pitch_rate_rad_s", _F8), ("yaw_rate_rad_s", _F8), ("length_rate_m_s", _F8),
                                ("motor_torque_nm", _F8, 2), ("motor_temp_c", _F8, 2),
                                ("vesc_current_a", _F8)]),
    "Tail joints from the motors through the differential, length from the VESC",
)
COMMANDS = ChannelSpec(
    3, "/commands", np.dtype([("t_ns", "<i8"), ("tail_mode", "u1"), ("length_mode", "u1"),
                              ("motor_p_rad", _F8, 2), ("motor_v_rad_s", _F8, 2), ("motor_kp", _F8, 2),
                              ("motor_kd", _F8, 2), ("motor_torque_ff_nm", _F8, 2),
                              ("length_rate_cmd_m_s", _F8), ("sent", "u1"), ("send_failed", "u1")]),
    "The tick's commands: MIT set points per motor (raw motor coordinates) and the length-rate "
    "command; sent / send_failed: the frames the CAN transport took / refused this tick "
    "(bit 0 motor a, bit 1 motor b, bit 2 a new VESC set point)",
    enums={"tail_mode": _names(TailMode), "length_mode": _names(LengthMode)},
)
PHASE = ChannelSpec(
    4, "/phase", np.dtype([("t_ns", "<i8"), ("phase", "u1"), ("event", "u1"), ("phase_from", "u1"),
                           ("fault", "u1"), ("detail", f"S{DETAIL_BYTES}")]),
    "Phase-machine events; phase is the phase after the event",
    enums={"phase": _names(Phase), "phase_from": _names(Phase), "event": _names(EventKind),
           "fault": _names(FaultReason)},
)
CONTROL = ChannelSpec(
    5, "/control", np.dtype([("t_ns", "<i8"), ("plan_time_s", _F8), ("q_ref_xyzw", _F8, 4),
                             ("tangent_error", _F8, MAX_NDX), ("n_tangent", "u1"),
                             ("tau_ref", _F8, MAX_NU), ("tau_law", _F8, MAX_NU), ("tau_out", _F8, MAX_NU),
                             ("attitude_error_rad", _F8), ("target_error_rad", _F8), ("saturated", "u1")]),
    "Tracking-law internals: reference, tangent error (dp, dtheta, dq_t, ddp, domega, ddq_t; "
    "first n_tangent entries valid), feed-forward, law output, saturated output",
    fields={"tau_ref": "feed-forward (tau_pitch N m, tau_yaw N m, length rate m/s)",
            "tau_law": "tau_ref + K dx before saturation", "tau_out": "after saturation"},
)
LOOP_STATS = ChannelSpec(
    6, "/loop_stats", np.dtype([("t_ns", "<i8"), ("loop", "u1"), ("cycles", "<u8"),
                                ("period_p50_s", _F8), ("period_p99_s", _F8), ("period_max_s", _F8),
                                ("lateness_p50_s", _F8), ("lateness_p99_s", _F8), ("lateness_max_s", _F8),
                                ("work_p50_s", _F8), ("work_p99_s", _F8), ("work_max_s", _F8),
                                ("overruns", "<u8"), ("skipped", "<u8")]),
    "Timing of a fixed-rate loop over its recent window (maxima over its lifetime)",
    enums={"loop": ("control", "telemetry", "health")},  # order of LOOP_CODES
)
HEALTH = ChannelSpec(
    7, "/health", np.dtype([("t_ns", "<i8"), ("imu_rate_hz", _F8), ("imu_age_s", _F8),
                            ("motor_reply_age_s", _F8, 2), ("vesc_reply_age_s", _F8), ("bus_off", "u1"),
                            ("motor_temp_c", _F8, 2), ("imu_parse_errors", "<u8"), ("can_errors", "<u8"),
                            ("log_dropped", "<u8")]),
    "Device health as the daemon sees it; ages are time since the last good frame",
)

SESSION_NAME_BYTES = 64
SESSION = ChannelSpec(
    8, "/session", np.dtype([("t_ns", "<i8"), ("action", "u1"), ("session", "<u4"),
                             ("name", f"S{SESSION_NAME_BYTES}")]),
    "Start and end of an armed session (one log file each); carried in the ring so that the "
    "boundary is ordered exactly with the records around it",
    enums={"action": ("start", "end")},
)
SESSION_START, SESSION_END = 0, 1

JOURNAL_NAME_BYTES, JOURNAL_TEXT_BYTES = 24, 240
JOURNAL = ChannelSpec(
    9, "/log", np.dtype([("t_ns", "<i8"), ("level", "u1"), ("name", f"S{JOURNAL_NAME_BYTES}"),
                         ("message", f"S{JOURNAL_TEXT_BYTES}")]),
    "A journal line of the daemon (its Python logging record): written as foxglove.Log on /log, "
    "level as foxglove.LogLevel (1 debug .. 5 fatal)",
)

CHANNELS: tuple[ChannelSpec, ...] = (IMU, TAIL_STATE, COMMANDS, PHASE, CONTROL, LOOP_STATS, HEALTH, SESSION, JOURNAL)
#: The channels the log holds as their own JSON messages (JOURNAL lines become foxglove.Log on /log).
JSON_CHANNELS: tuple[ChannelSpec, ...] = tuple(c for c in CHANNELS if c is not JOURNAL)
CHANNEL_BY_ID = {c.id: c for c in CHANNELS}
SLOT_HEADER = 8  # u32 channel id, u32 payload size
_STRUCT_CODES = {"i8": "q", "u8": "Q", "i4": "i", "u4": "I", "u1": "B", "f8": "d"}


def record_struct(spec: ChannelSpec) -> struct.Struct:
    """A struct with the record's exact byte layout (flat values in dtype order): packing the
    values with it is about twice as fast as assigning them to the numpy record."""
    fmt = "<"
    for name in spec.dtype.names:
        dt = spec.dtype.fields[name][0]
        if dt.subdtype is not None:
            base, shape = dt.subdtype
            fmt += f"{math.prod(shape)}{_STRUCT_CODES[base.str[1:]]}"
        elif dt.kind == "S":
            fmt += f"{dt.itemsize}s"
        else:
            fmt += _STRUCT_CODES[dt.str[1:]]
    st = struct.Struct(fmt)
    if st.size != spec.dtype.itemsize:
        raise ValueError(f"log channel {spec.topic}: struct {fmt} is {st.size} bytes, "
                         f"the record {spec.dtype.itemsize}")
    return st


def _field_schema(spec: ChannelSpec, name: str, dt: np.dtype) -> dict[str, Any]:
    if name in spec.enums:
        out: dict[str, Any] = {"type": "string", "enum": list(spec.enums[name])}
    elif dt.subdtype is not None:
        base, shape = dt.subdtype
        item = _field_schema(spec, "", base)
        out = {"type": "array", "items": item, "minItems": int(np.prod(shape)), "maxItems": int(np.prod(shape))}
    elif dt.kind == "S":
        out = {"type": "string"}
    elif dt.kind in "iu":
        out = {"type": "integer"}
    else:
        out = {"type": ["number", "null"]}  # null: NaN/inf, which JSON cannot hold
    if name in spec.fields:
        out["description"] = spec.fields[name]
    elif name == "t_ns":
        out["description"] = "time of the record, ns on the daemon's monotonic clock"
    return out


def json_schema(spec: ChannelSpec) -> dict[str, Any]:
    """JSON schema (draft 2020-12) of the messages `to_message` makes for this channel."""
    props = {name: _field_schema(spec, name, spec.dtype.fields[name][0]) for name in spec.dtype.names}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": spec.topic.strip("/"),
            "description": spec.description, "type": "object", "properties": props,
            "required": list(spec.dtype.names)}


def _plain(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def to_message(spec: ChannelSpec, payload: bytes) -> dict[str, Any]:
    """A record's bytes as a JSON-ready dict with readable names (enum codes become names)."""
    rec = np.frombuffer(payload, dtype=spec.dtype, count=1)[0]
    out = {}
    for name in spec.dtype.names:
        value = _plain(rec[name].tolist())
        names = spec.enums.get(name)
        if names is not None:
            value = names[value] if value < len(names) else f"unknown_{value}"
        out[name] = value
    return out


LOOP_CODES = {"control": 0, "telemetry": 1, "health": 2}


def fill_loop_stats(record: np.ndarray, t_ns: int, loop: str, summary: Any) -> None:
    """A LOOP_STATS record from a loop_stats.LoopSummary."""
    r = record[0]
    r["t_ns"] = t_ns
    r["loop"] = LOOP_CODES[loop]
    for name in LOOP_STATS.dtype.names[2:]:
        r[name] = getattr(summary, name.removesuffix("_s"))


def detail_bytes(text: str, limit: int = DETAIL_BYTES) -> bytes:
    """Text as a fixed-size field holds it: UTF-8, truncated on a character boundary."""
    raw = text.encode("utf-8")
    if len(raw) <= limit:
        return raw
    return raw[:limit].decode("utf-8", "ignore").encode("utf-8")


def set_detail(record: np.ndarray, text: str) -> None:
    """Store event text, truncated to the field on a UTF-8 character boundary."""
    record["detail"] = detail_bytes(text)


# -- the ring -------------------------------------------------------------------------------

_HEAD, _TAIL, _DROPPED, _HEARTBEAT, _WRITTEN = range(5)
_HEADER_WORDS = 8
_WORD = struct.Struct("<q")             # one header word
_SLOT_HEAD = struct.Struct("<II")       # slot header: channel id, payload size


@dataclass(frozen=True)
class RingHandle:
    """What a child process needs to attach to a ring (picklable)."""

    name: str
    capacity: int
    slot_size: int
    lock: Any


class LogRing:
    """SPSC ring of fixed-size slots in shared memory; put() never blocks.

    Create it in the control process (`LogRing.create`), hand `handle` to the logger process,
    which `attach`es. Counters: `dropped` (ring full), `deferred` (index published late).
    """

    def __init__(self, shm: shared_memory.SharedMemory, handle: RingHandle, owner: bool) -> None:
        self._shm = shm
        self.handle = handle
        self._owner = owner
        self.capacity = handle.capacity
        self.slot_size = handle.slot_size
        self._lock = handle.lock
        self._hdr = np.ndarray((_HEADER_WORDS,), dtype="<i8", buffer=shm.buf, offset=0)
        self._slots = np.ndarray((handle.capacity, handle.slot_size), dtype=np.uint8, buffer=shm.buf,
                                 offset=_HEADER_WORDS * 8)
        self._slot_words = self._slots.view("<u4")
        self._buf = shm.buf                  # the producer writes through struct / slices of it
        self._slots_offset = _HEADER_WORDS * 8
        self._head = int(self._hdr[_HEAD])   # producer's own head (may be ahead of the published one)
        self._tail_seen = int(self._hdr[_TAIL])
        # (slot header + record in one struct, payload size) per channel, for put_values
        self._slot_structs = {c.id: (struct.Struct("<II" + record_struct(c).format[1:]), c.dtype.itemsize)
                              for c in CHANNELS if SLOT_HEADER + c.dtype.itemsize <= handle.slot_size}
        # channel tuple -> (one struct over that many consecutive slots, slot headers), for put_many
        self._groups: dict[tuple[int, ...], tuple[struct.Struct, tuple[tuple[bytes], ...]]] = {}
        self.dropped = 0
        self.deferred = 0

    @classmethod
    def create(cls, capacity: int = 8192, slot_size: int | None = None, ctx: Any = None) -> "LogRing":
        need = SLOT_HEADER + max(c.dtype.itemsize for c in CHANNELS)
        slot_size = -(-need // 8) * 8 if slot_size is None else slot_size
        if slot_size < need or slot_size % 8:
            raise ValueError(f"log ring slot_size must be a multiple of 8 and >= {need} bytes, got {slot_size}")
        if capacity < 1:
            raise ValueError(f"log ring capacity must be >= 1, got {capacity}")
        ctx = multiprocessing.get_context() if ctx is None else ctx
        shm = shared_memory.SharedMemory(create=True, size=_HEADER_WORDS * 8 + capacity * slot_size)
        shm.buf[:_HEADER_WORDS * 8] = bytes(_HEADER_WORDS * 8)
        return cls(shm, RingHandle(shm.name, capacity, slot_size, ctx.Lock()), owner=True)

    @classmethod
    def attach(cls, handle: RingHandle) -> "LogRing":
        shm = shared_memory.SharedMemory(name=handle.name)
        return cls(shm, handle, owner=False)

    # -- producer side ----------------------------------------------------------------------
    def put(self, channel: int, record: np.ndarray) -> bool:
        """Copy one record into the ring; False (and counted) if the ring is full. Never blocks.

        Runs up to four times per control tick: the slot is written with struct and a slice of
        the shared buffer's memoryview (~2 us on x86), not numpy indexing (~7 us per record).
        """
        payload = record.tobytes()
        n = len(payload)
        if n + SLOT_HEADER > self.slot_size:
            raise ValueError(f"record of {n} bytes does not fit a {self.slot_size}-byte slot")
        if self._head - self._tail_seen >= self.capacity:
            self.publish()
            if self._head - self._tail_seen >= self.capacity:
                self.dropped += 1
                self._hdr[_DROPPED] = self.dropped  # a counter: readers may see it a bit late
                return False
        offset = self._slots_offset + (self._head % self.capacity) * self.slot_size
        buf = self._buf
        _SLOT_HEAD.pack_into(buf, offset, channel, n)
        buf[offset + SLOT_HEADER:offset + SLOT_HEADER + n] = payload
        self._head += 1
        self.publish()
        return True

    def put_values(self, channel: int, values: tuple[Any, ...], publish: bool = True) -> bool:
        """Like `put`, for a record given as its flat field values (dtype order, as
        `record_struct` packs them): one pack_into straight into the slot, header included,
        with no intermediate record (~2 us less per record than filling one and `put`ting it).

        publish=False writes the record without publishing it (the consumer sees it at the next
        `publish`, or a put that publishes): a tick's records, published once at its end."""
        try:
            st, n = self._slot_structs[channel]
        except KeyError:
            raise ValueError(f"log channel {channel} is not one of {sorted(self._slot_structs)} "
                             f"(or does not fit a {self.slot_size}-byte slot)") from None
        head, capacity = self._head, self.capacity
        if head - self._tail_seen >= capacity:
            self.publish()
            if head - self._tail_seen >= capacity:
                self.dropped += 1
                self._hdr[_DROPPED] = self.dropped
                return False
        st.pack_into(self._buf, self._slots_offset + (head % capacity) * self.slot_size, channel, n, *values)
        self._head = head + 1
        if publish:
            self.publish()
        return True

    def put_many(self, channels: tuple[int, ...], records: Sequence[tuple[Any, ...]],
                 publish: bool = True) -> int:
        """Several records (channels[i]'s flat values records[i]) into consecutive slots, as
        put_values would write them one by one, with one struct.pack_into (a control tick's
        records: half the cost of four put_values). Returns how many were dropped (ring full).
        Across the ring's end, or with fewer free slots than records, they go one at a time."""
        group = self._groups.get(channels)
        if group is None:
            group = self._groups[channels] = self._group(channels)
        st, headers = group
        k = len(channels)
        head, capacity = self._head, self.capacity
        first = head % capacity
        if first + k > capacity or head + k - self._tail_seen > capacity:
            failed = 0
            for channel, values in zip(channels, records):
                if not self.put_values(channel, values, False):
                    failed += 1
        else:
            # header, *values, header, *values, ...: the slot headers are packed as 8 bytes each
            args: list[Any] = []
            for header, values in zip(headers, records):
                args += header
                args += values
            st.pack_into(self._buf, self._slots_offset + first * self.slot_size, *args)
            self._head = head + k
            failed = 0
        if publish:
            self.publish()
        return failed

    def _group(self, channels: tuple[int, ...]) -> tuple[struct.Struct, tuple[tuple[bytes], ...]]:
        fmt, headers = "<", []
        for i, channel in enumerate(channels):
            if channel not in self._slot_structs:
                raise ValueError(f"log channel {channel} is not one of {sorted(self._slot_structs)} "
                                 f"(or does not fit a {self.slot_size}-byte slot)")
            spec = CHANNEL_BY_ID[channel]
            fmt += "8s" + record_struct(spec).format[1:]
            if i < len(channels) - 1:
                fmt += f"{self.slot_size - SLOT_HEADER - spec.dtype.itemsize}x"
            headers.append((_SLOT_HEAD.pack(channel, spec.dtype.itemsize),))
        return struct.Struct(fmt), tuple(headers)

    def publish(self) -> bool:
        """Make written records visible (try-lock); False if deferred to the next put."""
        if not self._lock.acquire(False):
            self.deferred += 1
            return False
        try:
            _WORD.pack_into(self._buf, _HEAD * 8, self._head)
            self._tail_seen = _WORD.unpack_from(self._buf, _TAIL * 8)[0]
        finally:
            self._lock.release()
        return True

    def flush(self, timeout: float = 0.05) -> bool:
        """Publish with a bounded wait: for the end of a session, never inside a tick."""
        if not self._lock.acquire(True, timeout):
            return False
        try:
            self._hdr[_HEAD] = self._head
            self._tail_seen = int(self._hdr[_TAIL])
        finally:
            self._lock.release()
        return True

    # -- consumer side ----------------------------------------------------------------------
    def drain(self, max_records: int | None = None) -> Iterator[tuple[int, bytes]]:
        """Take the published records (channel id, payload bytes) and free their slots."""
        with self._lock:
            head = int(self._hdr[_HEAD])
            tail = int(self._hdr[_TAIL])
        if max_records is not None:
            head = min(head, tail + max_records)
        # Slots in [tail, head) are not rewritten until TAIL moves past them: copy without the lock.
        out = []
        for k in range(tail, head):
            i = k % self.capacity
            ch, n = int(self._slot_words[i, 0]), int(self._slot_words[i, 1])
            if n + SLOT_HEADER > self.slot_size:
                n = 0  # never read past the slot, whatever the bytes say
            out.append((ch, self._slots[i, SLOT_HEADER:SLOT_HEADER + n].tobytes()))
        if head != tail:
            with self._lock:
                self._hdr[_TAIL] = head
        return iter(out)

    def beat(self, t_ns: int) -> None:
        """Consumer heartbeat (monotonic ns), so the control process can tell the logger runs."""
        self._hdr[_HEARTBEAT] = t_ns

    @property
    def heartbeat_ns(self) -> int:
        return int(self._hdr[_HEARTBEAT])

    def set_written(self, n: int) -> None:
        self._hdr[_WRITTEN] = n

    @property
    def written(self) -> int:
        """Messages the logger has written to files (set by the consumer)."""
        return int(self._hdr[_WRITTEN])

    @property
    def dropped_total(self) -> int:
        """Drops as counted by the producer, readable from either side."""
        return int(self._hdr[_DROPPED])

    def close(self) -> None:
        # Views into the buffer must go before the mapping can close.
        del self._hdr, self._slots, self._slot_words, self._buf
        self._shm.close()
        if self._owner:
            self._shm.unlink()
