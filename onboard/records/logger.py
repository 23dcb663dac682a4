"""The logger process: records from the shared-memory ring to one MCAP file per armed session.

Serialising JSON, compressing chunks and writing to an SD card take unpredictable time, so none
of it happens in the control process (the same reason Klipper moves its file writing to a
re-niced child). The control process only `put`s fixed-size records (logrec.LogRing); this
process drains them, encodes each as JSON on a JSON-schema channel and writes MCAP with:
  * small chunks: the current chunk is closed at least every `flush_interval_s` (a timer calling
    the writer's public flush(), which ends the chunk and flushes the stream), so a crash or a
    power cut loses at most that much; from the release until the robot is back in IDLE or ARMED
    (the phase records say so) every `airborne_flush_interval_s` (20 ms): a SIGKILL of the
    daemon's process group then loses at most that plus one drain of the ring; `chunk_size`
    bounds a chunk's bytes too;
  * fsync on every phase change (the moments worth keeping: release, touch-down, faults);
  * configuration and library identity as MCAP metadata records;
  * log times in UTC epoch ns (records.clock: t_ns plus the session's offset, the offset and the
    clock's synchronisation state in metadata "clock"); each record keeps its t_ns;
  * Foxglove's well-known messages derived from the records (records.foxglove): /tf, /log,
    /robot_description, /limits;
  * a summary written on a clean session end; a cut-off file still reads (see `read_log`).
"""
from __future__ import annotations

import abc
import json
import math
import multiprocessing
import os
import queue
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Sequence

import numpy as np
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from onboard.core.phases import Phase
from onboard.config.urdf import tail_base_of
from onboard.records import foxglove
from onboard.records.clock import CLOCK_METADATA, LogClock, system_log_clock
from onboard.records.metadata import LIMITS_METADATA
from onboard.records.schema import (
    CHANNEL_BY_ID,
    IMU,
    JOURNAL,
    JSON_CHANNELS,
    TAIL_STATE,
    SESSION,
    SESSION_END,
    SESSION_NAME_BYTES,
    SESSION_START,
    PHASE,
    ChannelSpec,
    LogRing,
    RingHandle,
    json_schema,
    to_message,
)

_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]+")
_GROUNDED = frozenset({int(Phase.IDLE), int(Phase.ARMED)})   # else: released, flush fast


@dataclass(frozen=True)
class LoggerSettings:
    log_dir: Path
    flush_interval_s: float = 0.25     # chunk closed at least this often (<= 0.5 s required)
    airborne_flush_interval_s: float = 0.02   # ... and this often from the release on (<= 0.05 s)
    chunk_size: int = 256 * 1024       # bytes; a chunk closes earlier if it grows this big
    compression: str = "zstd"          # zstd | lz4 | none
    nice: int = 10                     # the logger yields the CPU to the control process
    idle_sleep_s: float = 0.005
    robot_description: str = ""        # URDF (onboard.config.urdf) for /robot_description and /tf
    tf_rate_hz: float = foxglove.TF_RATE_HZ

    def __post_init__(self) -> None:
        if not 0.0 < self.flush_interval_s <= 0.5:
            raise ValueError(f"logger flush_interval_s must be in (0, 0.5] s, got {self.flush_interval_s}")
        if not 0.0 < self.airborne_flush_interval_s <= 0.05:
            raise ValueError("logger airborne_flush_interval_s must be in (0, 0.05] s, got "
                             f"{self.airborne_flush_interval_s}")
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"logger compression {self.compression!r}: allowed zstd, lz4, none")
        if not 1.0 <= self.tf_rate_hz <= 1000.0:
            raise ValueError(f"logger tf_rate_hz must be in [1, 1000] Hz, got {self.tf_rate_hz}")


@dataclass
class LoggerCounters:
    records: int = 0
    written: int = 0
    outside_session: int = 0  # records that arrived while no session was open
    unknown_channel: int = 0
    bad_records: int = 0
    sessions: int = 0
    fsyncs: int = 0
    flushes: int = 0
    io_errors: int = 0


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _number(text: str) -> float | None:
    try:
        x = float(text)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def session_path(log_dir: Path, name: str) -> Path:
    """A fresh file for a session name (made filesystem-safe; never overwrites a log)."""
    stem = _SAFE_NAME.sub("_", name).strip("._") or "session"
    path = log_dir / f"{stem}.mcap"
    k = 1
    while path.exists():
        path = log_dir / f"{stem}-{k}.mcap"
        k += 1
    return path


class McapSession:
    """One open MCAP log file: the records' JSON channels and the Foxglove channels derived from them."""

    def __init__(self, path: Path, settings: LoggerSettings, metadata: dict[str, dict[str, str]],
                 clock: LogClock, start_ns: int) -> None:
        self.path = path
        self.clock = clock
        self._file: IO[bytes] = open(path, "xb")
        self._writer = Writer(self._file, chunk_size=settings.chunk_size,
                              compression=_COMPRESSION[settings.compression])
        self._writer.start(profile="", library="tailright")
        self._channel_ids: dict[int, int] = {}
        for spec in JSON_CHANNELS:
            self._channel_ids[spec.id] = self._channel(spec.topic, spec.topic.strip("/"), json_schema(spec))
        self._tf_id = self._channel(foxglove.TF_TOPIC, "foxglove.FrameTransforms", foxglove.FRAME_TRANSFORMS)
        self._log_id = self._channel(foxglove.LOG_TOPIC, "foxglove.Log", foxglove.LOG)
        self._channel_ids[JOURNAL.id] = self._log_id
        self._seq = 0
        base = tail_base_of(settings.robot_description) if settings.robot_description else None
        self._tf = foxglove.TransformBuilder(base, settings.tf_rate_hz)
        self.add_metadata({CLOCK_METADATA: clock.metadata, **metadata})
        at = clock.log_time(start_ns)
        if settings.robot_description:
            cid = self._channel(foxglove.ROBOT_DESCRIPTION_TOPIC, "robot_description", foxglove.ROBOT_DESCRIPTION)
            self._add(cid, at, {"data": settings.robot_description})
        limits = metadata.get(LIMITS_METADATA)
        if limits:
            cid = self._channel(foxglove.LIMITS_TOPIC, "limits", foxglove.limits_schema(sorted(limits)))
            self._add(cid, at, {k: _number(v) for k, v in sorted(limits.items())})
        self.flush(fsync=True)

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
        schema_id = self._writer.register_schema(name=schema_name, encoding="jsonschema",
                                                 data=json.dumps(schema).encode())
        return self._writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)

    def _add(self, channel_id: int, log_time: int, msg: dict[str, Any]) -> None:
        self._seq += 1
        self._writer.add_message(channel_id=channel_id, log_time=log_time, publish_time=log_time,
                                 sequence=self._seq & 0xFFFFFFFF,
                                 data=json.dumps(msg, separators=(",", ":"), allow_nan=False).encode())

    def add_metadata(self, metadata: dict[str, dict[str, str]]) -> None:
        for name, data in metadata.items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write(self, spec: ChannelSpec, payload: bytes) -> None:
        """One record as its JSON message at log time t_ns + the clock offset, and what derives from it."""
        msg = to_message(spec, payload)
        t = int(msg["t_ns"])
        at = self.clock.log_time(t)
        if spec is JOURNAL:
            self._add(self._log_id, at, foxglove.log_line(at, msg["level"], msg["message"], msg["name"]))
            return
        self._add(self._channel_ids[spec.id], at, msg)
        if spec is IMU:
            self._tf.imu(msg)
        elif spec is TAIL_STATE:
            tf = self._tf.tail_state(t, at, msg)
            if tf is not None:
                self._add(self._tf_id, at, tf)
        elif spec is PHASE:
            self._add(self._log_id, at, foxglove.event_line(at, msg))

    def flush(self, fsync: bool) -> None:
        self._writer.flush()  # ends the current chunk and flushes the stream
        if fsync:
            os.fsync(self._file.fileno())

    def close_quietly(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass

    def finish(self) -> None:
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()


class LoggerCore:
    """The logger's work, separate from its process so it can be driven step by step."""

    def __init__(self, ring: LogRing, settings: LoggerSettings, metadata_q: Any,
                 clock: Any = time.monotonic, log_clock: Callable[[], LogClock] = system_log_clock) -> None:
        self.ring = ring
        self.log_clock = log_clock
        self.settings = settings
        self.metadata_q = metadata_q
        self.clock = clock
        self.session: McapSession | None = None
        self.session_no = -1
        self.counters = LoggerCounters()
        self.paths: list[Path] = []
        self._pending_meta: dict[int, dict[str, dict[str, str]]] = {}
        self._last_flush = clock()
        self._interval = settings.flush_interval_s     # airborne_flush_interval_s after a release

    def _take_metadata(self) -> None:
        while True:
            try:
                no, meta = self.metadata_q.get_nowait()
            except queue.Empty:
                return
            self._pending_meta[int(no)] = meta

    def _open(self, no: int, name: str, start_ns: int) -> None:
        self._close()
        self._take_metadata()
        self.settings.log_dir.mkdir(parents=True, exist_ok=True)
        path = session_path(self.settings.log_dir, name)
        self.session = McapSession(path, self.settings, self._pending_meta.pop(no, {}), self.log_clock(), start_ns)
        self.session_no = no
        self.paths.append(path)
        self.counters.sessions += 1
        self._last_flush = self.clock()
        self._interval = self.settings.flush_interval_s

    def _close(self) -> None:
        if self.session is not None:
            self.session.finish()
            self.session = None
            self.session_no = -1

    def step(self, max_records: int = 4096) -> int:
        """Drain the ring once, write, flush on the timer / fsync on phase change; records taken."""
        self.ring.beat(time.monotonic_ns())
        fsync = False
        n = 0
        for ch, payload in self.ring.drain(max_records):
            n += 1
            self.counters.records += 1
            spec = CHANNEL_BY_ID.get(ch)
            if spec is None or len(payload) != spec.dtype.itemsize:
                self.counters.unknown_channel += spec is None
                self.counters.bad_records += spec is not None
                continue
            if spec is SESSION:
                fsync |= self._session_record(payload)
                continue
            if self.session is None:
                self.counters.outside_session += 1
                continue
            try:
                self.session.write(spec, payload)
            except (ValueError, TypeError, IndexError):
                self.counters.bad_records += 1  # a malformed record never stops the log
                continue
            self.counters.written += 1
            if spec is PHASE:
                fsync = True
                self._phase_changed(payload)
        if self.session is not None:
            self._take_metadata()
            meta = self._pending_meta.pop(self.session_no, None)
            if meta:
                self.session.add_metadata(meta)
            now = self.clock()
            if fsync or now - self._last_flush >= self._interval:
                self.session.flush(fsync=fsync)
                self.counters.flushes += 1
                self.counters.fsyncs += fsync
                self._last_flush = now
        self.ring.set_written(self.counters.written)
        return n

    def _phase_changed(self, payload: bytes) -> None:
        phase = int(np.frombuffer(payload, dtype=PHASE.dtype, count=1)[0]["phase"])
        s = self.settings
        self._interval = s.flush_interval_s if phase in _GROUNDED else s.airborne_flush_interval_s

    def _session_record(self, payload: bytes) -> bool:
        rec = np.frombuffer(payload, dtype=SESSION.dtype, count=1)[0]
        action, no = int(rec["action"]), int(rec["session"])
        if action == SESSION_START:
            self._open(no, rec["name"].decode("utf-8", "replace"), int(rec["t_ns"]))
            self.session.write(SESSION, payload)
            return True
        if action == SESSION_END and self.session is not None and no == self.session_no:
            self.session.write(SESSION, payload)
            self._close()
        return False

    def abandon(self) -> None:
        """Drop the open file after an I/O error without writing more to it."""
        if self.session is not None:
            try:
                self.session.close_quietly()
            finally:
                self.session = None
                self.session_no = -1

    def close(self) -> None:
        self._close()


def logger_main(handle: RingHandle, metadata_q: Any, stop: Any, settings: LoggerSettings) -> None:
    """Entry point of the logger process: drain until `stop` is set, then finish the file."""
    try:
        os.nice(settings.nice)
    except OSError:
        pass  # not fatal: the log still gets written, only with the same priority
    ring = LogRing.attach(handle)
    core = LoggerCore(ring, settings, metadata_q)
    try:
        while not stop.is_set():
            try:
                taken = core.step()
            except OSError:
                # Disk full or gone: keep draining (the ring must not fill) without a file;
                # the next session start tries a new one.
                core.counters.io_errors += 1
                core.abandon()
                taken = 0
            if taken == 0:
                time.sleep(settings.idle_sleep_s)
        while core.step():
            pass
    finally:
        core.close()
        ring.close()


class RingSink(abc.ABC):
    """What every log sink of the control process shares (the daemon's LogSink): records into a
    LogRing, session boundaries as SESSION records in the same ring (so they stay in order with
    the data), each session's metadata handed to whoever writes the files (`_send_metadata`)."""

    def __init__(self, ring: LogRing) -> None:
        self.ring = ring
        self._session_no = 0
        self._session_rec = SESSION.new_record()

    def write(self, channel: int, values: tuple[Any, ...], publish: bool = True) -> bool:
        """One record as its flat field values (records.builders); False if the ring was full.
        publish=False leaves it for the next publishing write (a tick's records go out together)."""
        return self.ring.put_values(channel, values, publish)

    def write_many(self, channels: tuple[int, ...], records: Sequence[tuple[Any, ...]]) -> int:
        """Records of several channels in consecutive slots, published; how many were dropped."""
        return self.ring.put_many(channels, records)

    def begin_session(self, t_ns: int, name: str, metadata: dict[str, dict[str, str]] | None = None) -> int:
        """Open a new log file (at arming); metadata: MCAP metadata records (name -> str map)."""
        self._session_no += 1
        if metadata:
            self._send_metadata(self._session_no, metadata)
        self._session_record(t_ns, SESSION_START, name)
        return self._session_no

    def end_session(self, t_ns: int) -> None:
        self._session_record(t_ns, SESSION_END, "")

    def add_session_metadata(self, metadata: dict[str, dict[str, str]]) -> None:
        """More metadata for the open session (e.g. the plan selected at release); never blocks."""
        self._send_metadata(self._session_no, metadata)

    def _session_record(self, t_ns: int, action: int, name: str) -> None:
        rec = self._session_rec
        rec["t_ns"] = t_ns
        rec["action"] = action
        rec["session"] = self._session_no
        rec["name"] = name.encode("utf-8")[:SESSION_NAME_BYTES]
        self.ring.put(SESSION.id, rec)

    @abc.abstractmethod
    def _send_metadata(self, session: int, metadata: dict[str, dict[str, str]]) -> None:
        """Hand one session's metadata to the writer (never blocking)."""


class Logger(RingSink):
    """Control-process side of the log: the ring, the logger process, session boundaries.

    Everything here is non-blocking except start() and stop(), which run outside the ticks.
    """

    def __init__(self, settings: LoggerSettings, capacity: int = 8192, ctx: Any = None) -> None:
        self.settings = settings
        self._ctx = multiprocessing.get_context("spawn") if ctx is None else ctx
        super().__init__(LogRing.create(capacity, ctx=self._ctx))
        self._meta_q = self._ctx.Queue(maxsize=16)
        self._stop = self._ctx.Event()
        self._proc: Any = None
        self.metadata_dropped = 0

    def start(self) -> None:
        self._proc = self._ctx.Process(target=logger_main, name="tailright-logger",
                                       args=(self.ring.handle, self._meta_q, self._stop, self.settings),
                                       daemon=True)
        self._proc.start()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def _send_metadata(self, session: int, metadata: dict[str, dict[str, str]]) -> None:
        try:
            self._meta_q.put_nowait((session, metadata))
        except queue.Full:
            self.metadata_dropped += 1

    def alive(self, now_ns: int, max_age_s: float = 0.5) -> bool:
        """The logger_running pre-arm fact: its process is up and its heartbeat is fresh."""
        return not self.failure(now_ns, max_age_s)

    def failure(self, now_ns: int, max_age_s: float = 0.5) -> str:
        """Why the logger is not running ("" if it is), for the operator."""
        if self._proc is None:
            return "logger process not started"
        if not self._proc.is_alive():
            code = self._proc.exitcode
            how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            return f"logger process {self._proc.pid} died ({how})"
        age = (now_ns - self.ring.heartbeat_ns) / 1e9
        if age > max_age_s:
            return f"logger process {self._proc.pid} stalled (heartbeat {age:.2f} s old, limit {max_age_s} s)"
        return ""

    def stop(self, timeout: float = 5.0) -> None:
        self.ring.flush()
        self._stop.set()
        if self._proc is not None:
            self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(1.0)
        self._meta_q.close()
        self.ring.close()


# -- reading ---------------------------------------------------------------------------------

@dataclass
class LogContents:
    """A log read back: messages per topic (decoded JSON), metadata, and whether it was complete."""

    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, dict[str, Any]] = field(default_factory=dict)
    complete: bool = False
    error: str = ""


def read_log(path: str | os.PathLike[str]) -> LogContents:
    """Read every complete record of a tailright MCAP log, also one cut off by a crash.

    A cut-off file has no summary (make_reader fails on it); iterating the records in file order
    returns every complete chunk before the cut. Chunk CRCs are checked, so a flipped bit ends the
    readable part instead of passing as data. `complete` says whether the footer was reached;
    `error` says why not.
    """
    out = LogContents()
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(record, Schema):
                    out.schemas[record.name] = json.loads(record.data)
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    out.messages.setdefault(record.topic, [])
                elif isinstance(record, Message):
                    out.messages[channels[record.channel_id]].append(json.loads(record.data))
                elif isinstance(record, Metadata):
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    out.complete = True
        except Exception as exc:  # noqa: BLE001
            # A cut or a flipped bit can land in any field or compressed chunk, and the mcap,
            # zstd and lz4 libraries each raise their own types: any of them ends the readable part.
            out.complete = False
            out.error = f"{path}: log is incomplete or damaged (read up to the last good record): {type(exc).__name__} {exc}"
    if not out.complete and not out.error:
        out.error = f"{path}: log is incomplete (no footer)"
    return out
