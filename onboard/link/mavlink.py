"""The ground link: one MAVLink 2 component on UDP, hosted by the daemon's asyncio loop.

Why like this: QGroundControl, MAVProxy and pymavlink scripts must see, command and update the
robot with nothing but stock MAVLink, and nothing they send may stall or crash the daemon. So
the link is an asyncio datagram endpoint that parses with pymavlink's own parser, answers
commands, parameters, FTP and the rest of a ground station's connect sequence through
onboard.link.commands, .params, .ftp and .services, and runs anything slow (CRC over a file,
library validation, fsync) in a worker thread.

Interface to the daemon (narrow on purpose):
  * `MavlinkLink(cfg, daemon)` then `await link.open()`: binds the socket. `daemon` implements
    `LinkDaemon` (arm / disarm / release / is_armed / library_activated / params_changed).
  * `link.tick(now, status)`: called by the daemon's control or telemetry loop AFTER its health
    checks, with the injected clock's time and a `LinkStatus`. Every HEARTBEAT comes from a tick:
    no timer or thread of the link's own can claim the daemon is alive when its loop is not.
    The streams' rates are onboard.link.services'; STATUSTEXT on every phase change
    ("phase ARMED -> FLIGHT (mode 2)": generic firmware has no mode names in the ground stations).
  * `link.statustext(text, severity)` for the daemon's own notices (faults, refusals).
  * `link.close()`.

Telemetry choices:
  * The daemon is the vehicle: link.component_id 1 (MAV_COMP_ID_AUTOPILOT1), the only component
    QGroundControl and MAVSDK take for one. Requests to component 0 (all) or ours are answered.
  * HEARTBEAT: type MAV_TYPE_GENERIC, autopilot MAV_AUTOPILOT_GENERIC (so ground stations offer
    parameters and commands), base_mode CUSTOM_MODE_ENABLED | SAFETY_ARMED while armed,
    custom_mode = the phase number (onboard.core.phases.Phase), system_status STANDBY / ACTIVE /
    CRITICAL (fault).
  * SYS_STATUS: IMU (3D gyro + accel), motor outputs, logging and MAV_SYS_STATUS_PREARM_CHECK;
    the pre-arm bit's health flag is set only when every pre-arm check passes.
  * ATTITUDE_QUATERNION: q1..q4 = w, x, y, z (MAVLink order; ours is x, y, z, w), body rates.
  * Tail state: DEBUG_VECT named "TAIL": x = pitch [rad], y = yaw [rad], z = length [m], one
    message per period rather than three NAMED_VALUE_FLOATs.

Addressing: `link.url` "udpout:HOST:PORT" sends telemetry to that ground station from an
ephemeral port (QGC listens on 14550); "udpin:HOST:PORT" (or "udp:") binds that address and
serves whoever talks to it. Either way every peer heard in the last PEER_TIMEOUT_S also receives
telemetry (at most MAX_PEERS, onboard.link.peers: unsigned or spoofed traffic cannot evict a
station that is heard, nor one that signs), and replies go to the address the request came from,
addressed to the requester's system/component.

Signing (onboard.link.signing): with link.key_file set, the key is loaded at construction
(refusing a group/world-readable file), everything sent is signed, and unsigned or badly signed
COMMAND_LONG / PARAM_SET are dropped by the parser and counted (`counters.refused_signature`);
FTP writes from them are NAKed (FailErrno EPERM, counted in `ftp.counters.refused_unsigned`).
The signing timestamp follows the wall clock and is persisted next to paths.param_file
(`signing_timestamp`) every SIGNING_SAVE_S and at close.
"""
from __future__ import annotations

import asyncio
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

os.environ["MAVLINK20"] = "1"  # pymavlink.mavutil reads it at import; the v20 dialect is used directly

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from onboard.config import OnboardConfig  # noqa: E402
from onboard.link.ftp import FtpLimits, MavFtpServer  # noqa: E402
from onboard.link.commands import CommandHandler, CommandOutcome, CommandTarget  # noqa: E402
from onboard.link.library_slots import LibraryActivator  # noqa: E402
from onboard.link.params import ParamReply, ParamServer, ParamStore  # noqa: E402
from onboard.link.peers import PeerTable  # noqa: E402
from onboard.link.services import (ATTITUDE_ID, SYS_STATUS_ID, TAIL_ID, LinkServices,  # noqa: E402
                                   StreamRates)
from onboard.link.signing import TimestampStore, install_signing, load_key, start_timestamp, timestamp_from_unix  # noqa: E402,E501

HEARTBEAT_PERIOD_S = 1.0
PEER_TIMEOUT_S = 10.0
MAX_PEERS = 8
SIGNING_SAVE_S = 30.0
STATUSTEXT_CHARS = 50
STATUSTEXT_MAX_CHUNKS = 5
TAIL_VECT_NAME = b"TAIL"

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_LOGGING
            | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


class LinkDaemon(CommandTarget, Protocol):
    def params_changed(self, cfg: OnboardConfig) -> None:
        """A parameter was set: `cfg` is the validated configuration to use from now on."""


@dataclass(frozen=True)
class LinkStatus:
    """What the daemon reports each tick; angles in rad, quaternion (x, y, z, w)."""

    phase: str = "IDLE"
    phase_number: int = 0
    armed: bool = False
    fault: bool = False
    fault_detail: str = ""
    prearm_failures: tuple[str, ...] = ()
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    omega: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tail: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # pitch, yaw, length
    imu_ok: bool = False
    motors_ok: bool = False
    logger_ok: bool = False


@dataclass
class LinkCounters:
    datagrams: int = 0
    messages: int = 0
    bad_frames: int = 0          # bad CRC, length, prefix, truncation
    refused_signature: int = 0   # dropped by the signing policy (unsigned, bad signature, replay)
    not_for_us: int = 0
    handler_errors: int = 0      # a bug in a handler; the request is dropped, the link lives on
    sent: int = 0
    send_errors: int = 0
    peers_evicted: int = 0       # by an authenticated newcomer (onboard.link.peers)
    peers_refused: int = 0       # a newcomer found the table full of stations it may not evict


def parse_url(url: str) -> tuple[str, str, int]:
    """("in" | "out", host, port) from "udpin:H:P", "udp:H:P" or "udpout:H:P"."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    mode = {"udpin": "in", "udp": "in", "udpout": "out"}.get(scheme)
    if mode is None or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"link.url = {url!r}: not a UDP MAVLink address "
                         "(allowed: udpin:HOST:PORT, udp:HOST:PORT, udpout:HOST:PORT)")
    return mode, host, int(port)


class _Outbox:
    """The `file` of pymavlink's MAVLink object: keeps the frame it just packed."""

    def __init__(self) -> None:
        self.frame = b""

    def write(self, frame: bytes) -> None:
        self.frame = bytes(frame)


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.link.counters.send_errors += 1


Addr = tuple[str, int]


class MavlinkLink:
    def __init__(self, cfg: OnboardConfig, daemon: LinkDaemon, *, wall_clock: Callable[[], float] = time.time,
                 ftp_limits: FtpLimits | None = None) -> None:
        self.cfg, self.daemon, self.wall_clock = cfg, daemon, wall_clock
        self.mode, host, port = parse_url(cfg.link.url)
        self.sysid, self.compid = cfg.link.system_id, cfg.link.component_id
        self.counters = LinkCounters()
        self._outbox = _Outbox()
        self.mav = mavlink.MAVLink(self._outbox, self.sysid, self.compid)
        self.mav.robust_parsing = True
        self._signed = bool(cfg.link.key_file)
        self._ts_store = TimestampStore(Path(cfg.paths.param_file).with_name("signing_timestamp"))
        if self._signed:
            key = load_key(cfg.link.key_file)  # KeyFileError: refuse to start
            install_signing(self.mav, key, start_timestamp(wall_clock(), self._ts_store.load()))
        self._bind: Addr = (host, port) if self.mode == "in" else ("0.0.0.0" if host != "127.0.0.1" else host, 0)
        self._fixed_peer: Addr | None = (host, port) if self.mode == "out" else None
        self._peers = PeerTable(MAX_PEERS, PEER_TIMEOUT_S)
        self._transport: asyncio.DatagramTransport | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending: set[asyncio.Future] = set()
        self._now = 0.0
        self._t0: float | None = None
        self._next = {"hb": -math.inf, SYS_STATUS_ID: -math.inf, ATTITUDE_ID: -math.inf, TAIL_ID: -math.inf,
                      "sign": -math.inf}
        self._last_phase: str | None = None
        self._status = LinkStatus()
        self._text_id = 0
        paths = cfg.paths
        library_dir, active = Path(paths.library_dir), Path(paths.library)
        protected = frozenset({active.name}) if active.parent.resolve() == library_dir.resolve() else frozenset()
        self.ftp = MavFtpServer(library_dir, daemon.is_armed, protected, ftp_limits or FtpLimits())
        limit = self.ftp.limits.max_file_bytes
        self.params = ParamServer(cfg, ParamStore(Path(paths.param_file)), daemon.is_armed, daemon.params_changed)
        self.streams = StreamRates(1.0 / cfg.loops.telemetry_hz, lambda: self.params.config.link.telemetry_hz)
        self.services = LinkServices(self.mav, self.streams, wall_clock)
        self.commands = CommandHandler(daemon, LibraryActivator(library_dir, active, cfg.robot, limit),
                                       self.services.command)

    # -- lifecycle -----------------------------------------------------------------------------

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        if self._fixed_peer is not None:  # resolve once: a name lookup per datagram would block the loop
            infos = await self._loop.getaddrinfo(*self._fixed_peer, family=socket.AF_INET, type=socket.SOCK_DGRAM)
            self._fixed_peer = infos[0][4][:2]
        self._transport, _ = await self._loop.create_datagram_endpoint(lambda: _Endpoint(self),
                                                                       local_addr=self._bind)
        for problem in self.params.load_problems:
            self.statustext(problem, mavlink.MAV_SEVERITY_WARNING)

    @property
    def local_address(self) -> Addr:
        assert self._transport is not None, "open() first"
        return self._transport.get_extra_info("sockname")[:2]

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self.ftp.close()
        if self._signed:
            self._save_timestamp()

    # -- telemetry, driven by the daemon -------------------------------------------------------

    def tick(self, now: float, status: LinkStatus) -> None:
        """Send what is due at `now` (the daemon's clock, seconds). Never raises."""
        try:
            self._tick(now, status)
        except Exception:
            self.counters.handler_errors += 1

    def _tick(self, now: float, status: LinkStatus) -> None:
        self._now, self._status = now, status
        if self._t0 is None:
            self._t0 = now
        if status.phase != self._last_phase:
            if self._last_phase is not None:
                detail = f": {status.fault_detail}" if status.fault and status.fault_detail else ""
                severity = mavlink.MAV_SEVERITY_CRITICAL if status.fault else mavlink.MAV_SEVERITY_INFO
                self.statustext(f"phase {self._last_phase} -> {status.phase} (mode {status.phase_number}){detail}",
                                severity)
            self._last_phase = status.phase
        if self._due("hb", now, HEARTBEAT_PERIOD_S):
            self._prune_peers(now)
            self._broadcast(self._heartbeat(status))
        for stream in (SYS_STATUS_ID, ATTITUDE_ID, TAIL_ID):
            if self._due(stream, now, self.streams.period(stream)):
                self._broadcast(self._stream(stream))
        if self._signed:
            sig = self.mav.signing
            sig.timestamp = max(sig.timestamp, timestamp_from_unix(self.wall_clock()))
            if self._due("sign", now, SIGNING_SAVE_S):
                self._offload(self._save_timestamp, lambda _r: None)

    def _due(self, stream: Any, now: float, period: float) -> bool:
        if now < self._next[stream] or math.isinf(period):
            return False
        # absolute schedule; after a stall, resume from now instead of bursting the backlog
        nxt = self._next[stream] + period
        self._next[stream] = nxt if nxt > now else now + period
        return True

    def _stream(self, msg_id: int) -> Any:
        """The stream message `msg_id` with the latest status (onboard.link.services.STREAM_IDS)."""
        s, now = self._status, self._now
        if msg_id == SYS_STATUS_ID:
            return self._sys_status(s)
        if msg_id == ATTITUDE_ID:
            return self._attitude(now, s)
        if msg_id == TAIL_ID:
            return self._tail(now, s)
        return self._heartbeat(s)

    def _boot_ms(self, now: float) -> int:
        return int(max(0.0, now - (self._t0 or now)) * 1000) & 0xFFFFFFFF

    def _heartbeat(self, s: LinkStatus) -> Any:
        mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0)
        state = (mavlink.MAV_STATE_CRITICAL if s.fault else
                 mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY)
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC, mode,
                                         s.phase_number, state)

    def _sys_status(self, s: LinkStatus) -> Any:
        health = mavlink.MAV_SYS_STATUS_PREARM_CHECK if not s.prearm_failures else 0
        if s.imu_ok:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        if s.motors_ok:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        if s.logger_ok:
            health |= mavlink.MAV_SYS_STATUS_LOGGING
        c = self.counters
        return self.mav.sys_status_encode(_SENSORS, _SENSORS, health, 0, 0xFFFF, -1, -1, 0,
                                          min(c.bad_frames, 0xFFFF), min(c.refused_signature, 0xFFFF),
                                          min(c.handler_errors, 0xFFFF), 0, 0)

    def _attitude(self, now: float, s: LinkStatus) -> Any:
        x, y, z, w = (float(v) for v in s.quat)
        p, q, r = (float(v) for v in s.omega)
        return self.mav.attitude_quaternion_encode(self._boot_ms(now), w, x, y, z, p, q, r)

    def _tail(self, now: float, s: LinkStatus) -> Any:
        pitch, yaw, length = (float(v) for v in s.tail)
        return self.mav.debug_vect_encode(TAIL_VECT_NAME, self._boot_ms(now) * 1000, pitch, yaw, length)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Send `text` to every peer, in MAVLink 2 chunks of 50 characters if it is longer."""
        raw = text.encode("utf-8", "replace")
        limit = STATUSTEXT_CHARS * STATUSTEXT_MAX_CHUNKS
        if len(raw) > limit:
            raw = raw[:limit - 3] + b"..."
        if len(raw) <= STATUSTEXT_CHARS:
            self._broadcast(self.mav.statustext_encode(severity, raw))
            return
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [raw[i:i + STATUSTEXT_CHARS] for i in range(0, len(raw), STATUSTEXT_CHARS)]
        if len(chunks[-1]) == STATUSTEXT_CHARS:
            chunks.append(b"")  # the reader needs a short chunk to know the text ended
        for seq, chunk in enumerate(chunks):
            self._broadcast(self.mav.statustext_encode(severity, chunk, self._text_id, seq))

    # -- sending -------------------------------------------------------------------------------

    def _send(self, msg: Any, addrs: Any) -> None:
        if self._transport is None:
            return
        self.mav.send(msg)
        frame = self._outbox.frame
        for addr in addrs:
            try:
                self._transport.sendto(frame, addr)
                self.counters.sent += 1
            except OSError:
                self.counters.send_errors += 1

    def _broadcast(self, msg: Any) -> None:
        peers = self._peers.addresses()
        if self._fixed_peer is not None and self._fixed_peer not in self._peers:
            peers.append(self._fixed_peer)
        self._send(msg, peers)

    def _prune_peers(self, now: float) -> None:
        self._peers.prune(now)

    def _remember(self, addr: Addr, msg: Any) -> None:
        peers = self._peers
        peers.heard(addr, self._now, self._signed and bool(msg.get_signed()))
        self.counters.peers_evicted, self.counters.peers_refused = peers.evicted, peers.refused

    def _offload(self, work: Callable[[], Any], done: Callable[[Any], None]) -> None:
        """Run `work` in a worker thread, then `done(result)` on the loop."""
        assert self._loop is not None
        future = self._loop.run_in_executor(None, work)
        self._pending.add(future)

        def finished(f: asyncio.Future) -> None:
            self._pending.discard(f)
            try:
                done(f.result())
            except Exception:
                self.counters.handler_errors += 1

        future.add_done_callback(finished)

    def _save_timestamp(self) -> None:
        try:
            self._ts_store.save(self.mav.signing.timestamp)
        except OSError:
            self.counters.handler_errors += 1

    # -- receiving -----------------------------------------------------------------------------

    def _on_datagram(self, data: bytes, addr: Addr) -> None:
        self.counters.datagrams += 1
        try:
            messages = self._parse(data)
        except Exception:
            self.counters.bad_frames += 1
            return
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")):
                    self.counters.refused_signature += 1
                else:
                    self.counters.bad_frames += 1
                continue
            self.counters.messages += 1
            self._remember(addr, msg)
            try:
                self._dispatch(msg, addr)
            except Exception:
                self.counters.handler_errors += 1

    def _parse(self, data: bytes) -> list[Any]:
        # A datagram holds whole frames: a truncated tail must not glue onto the next datagram.
        mav = self.mav
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        return mav.parse_buffer(data) or []

    def _for_us(self, msg: Any) -> bool:
        ok = msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid)
        if not ok:
            self.counters.not_for_us += 1
        return ok

    def _dispatch(self, msg: Any, addr: Addr) -> None:
        kind = msg.get_type()
        if kind == "FILE_TRANSFER_PROTOCOL":
            self._on_ftp(msg, addr)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, addr)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._on_param(kind, msg, addr)
        elif kind in ("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL"):
            if self._for_us(msg):
                self._reply(self.services.mission(msg), addr)
        elif kind == "PING":
            self._reply(self.services.ping(msg), addr)
        elif kind == "TIMESYNC":
            self._reply(self.services.timesync(msg), addr)

    def _reply(self, msg: Any | None, addr: Addr) -> None:
        if msg is not None:
            self._send(msg, [addr])

    def _acting_allowed(self, msg: Any) -> bool:
        """Defence in depth: the parser already drops unsigned acting messages when signing is on."""
        if self._signed and not msg.get_signed():
            self.counters.refused_signature += 1
            return False
        return True

    def _on_ftp(self, msg: Any, addr: Addr) -> None:
        if msg.target_network != 0 or not self._for_us(msg):
            return
        client = (msg.get_srcSystem(), msg.get_srcComponent())
        may_write = not self._signed or msg.get_signed()
        result = self.ftp.handle(bytes(msg.payload), client, may_write)
        self._send_ftp(result.replies, client, addr)
        if result.deferred is not None:
            self._offload(result.deferred, lambda replies: self._send_ftp(replies, client, addr))

    def _send_ftp(self, replies: Any, client: tuple[int, int], addr: Addr) -> None:
        for payload in replies:
            self._send(self.mav.file_transfer_protocol_encode(0, client[0], client[1], payload), [addr])

    def _on_command(self, msg: Any, addr: Addr) -> None:
        if not self._for_us(msg) or not self._acting_allowed(msg):
            return
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        outcome = self.commands.handle(msg.command, params)
        requester = (msg.get_srcSystem(), msg.get_srcComponent())
        self._ack(msg.command, outcome, requester, addr)    # IN_PROGRESS first when the answer takes time
        if outcome.waits is not None:
            self._await_outcome(msg.command, outcome.waits, requester, addr)
        elif outcome.deferred is not None:
            def finished(final: CommandOutcome) -> None:
                try:
                    if final.on_loop is not None:
                        final = final.on_loop() or final
                    self._ack(msg.command, final, requester, addr)
                finally:
                    self.commands.done()

            self._offload(outcome.deferred, finished)

    def _await_outcome(self, command: int, waits: Callable[[], Any], requester: tuple[int, int], addr: Addr) -> None:
        """The final answer of a command the daemon completes on its loop (arm: the next tick)."""
        assert self._loop is not None
        task = self._loop.create_task(waits())
        self._pending.add(task)

        def finished(t: asyncio.Future) -> None:
            self._pending.discard(t)
            try:
                self._ack(command, t.result(), requester, addr)
            except Exception:
                self.counters.handler_errors += 1

        task.add_done_callback(finished)

    def _ack(self, command: int, outcome: CommandOutcome, requester: tuple[int, int], addr: Addr) -> None:
        if outcome.text:
            self.statustext(outcome.text, outcome.severity)
        progress = 255 if outcome.result == mavlink.MAV_RESULT_IN_PROGRESS else 0    # 255: unknown
        self._send(self.mav.command_ack_encode(command, outcome.result, progress, 0, *requester), [addr])
        if outcome.send_message is not None:
            for msg in self.services.messages(outcome.send_message, outcome.message_param, self._stream):
                self._send(msg, [addr])

    def _on_param(self, kind: str, msg: Any, addr: Addr) -> None:
        if not self._for_us(msg):
            return
        if kind == "PARAM_REQUEST_LIST":
            self._send_params(self.params.request_list(), [addr])
        elif kind == "PARAM_REQUEST_READ":
            name = _param_name(msg.param_id)
            self._send_params(self.params.request_read(name, msg.param_index), [addr])
        elif self._acting_allowed(msg):
            reply = self.params.set(_param_name(msg.param_id), float(msg.param_value))
            self._send_params(reply, None)  # a change is announced to every ground station
            if reply.persist is not None:
                self._offload(reply.persist, lambda _r: None)

    def _send_params(self, reply: ParamReply, addrs: Any) -> None:
        if reply.text:
            self.statustext(reply.text, mavlink.MAV_SEVERITY_WARNING)
        for v in reply.values:
            msg = self.mav.param_value_encode(v.name.encode("ascii"), v.value, mavlink.MAV_PARAM_TYPE_REAL32,
                                              v.count, v.index)
            self._broadcast(msg) if addrs is None else self._send(msg, addrs)

    async def drain(self) -> None:
        """Wait for worker-thread jobs (tests and shutdown)."""
        while self._pending:
            await asyncio.gather(*list(self._pending), return_exceptions=True)
            await asyncio.sleep(0)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]
