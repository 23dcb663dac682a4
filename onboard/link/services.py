"""What a ground station asks on connect, beyond commands, parameters and FTP: the link's answers.

QGroundControl and MAVSDK (their connect code is listed in README.md, "Connect a ground
station") request messages, intervals, missions, pings and time sync from the vehicle's
autopilot component. A robot that leaves any of these unanswered makes the ground station wait
for time-outs, retry, or (QGroundControl without PROTOCOL_VERSION) fall back to MAVLink 1. So
each gets the answer the MAVLink microservice specifies:

  * MAV_CMD_REQUEST_MESSAGE (512) param1 = AUTOPILOT_VERSION (148), PROTOCOL_VERSION (300),
    AVAILABLE_MODES (435; param2 = mode index 1..6, 0 = all), MESSAGE_INTERVAL (244;
    param2 = the message id), or one of the streams below: ACCEPTED, then the message.
    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520) and MAV_CMD_REQUEST_PROTOCOL_VERSION (519), the
    older forms MAVSDK falls back to, the same. Any other message id: UNSUPPORTED.
  * MAV_CMD_SET_MESSAGE_INTERVAL (511) param1 = a stream's message id, param2 = interval in us
    (-1 off, 0 default): ACCEPTED; intervals shorter than the telemetry loop's period run at the
    loop's rate (MESSAGE_INTERVAL reports what is used). HEARTBEAT stays at 1 Hz (it is the
    liveness signal every ground station times out on): DENIED with the reason; a message that
    is not a stream: UNSUPPORTED (MAVSDK asks for several on every connect, so without a
    STATUSTEXT). MAV_CMD_GET_MESSAGE_INTERVAL (510): ACCEPTED, then MESSAGE_INTERVAL.
  * MISSION_REQUEST_LIST of any mission type (mission, fence, rally): MISSION_COUNT 0 of that
    type; a mission upload (MISSION_COUNT) is refused with MISSION_ACK UNSUPPORTED;
    MISSION_CLEAR_ALL: MISSION_ACK ACCEPTED (there is nothing to clear).
  * PING with target 0/0 (a request): PING back with the same time and sequence, addressed to
    the requester. TIMESYNC with tc1 = 0: TIMESYNC with tc1 = the robot's wall clock in ns.

Streams: HEARTBEAT (0) and SYS_STATUS (1) at 1 Hz, ATTITUDE_QUATERNION (31) and DEBUG_VECT
"TAIL" (250) at link.telemetry_hz (the LNK_TELEM_HZ parameter) unless an interval was set.
The modes are the daemon's phases (HEARTBEAT custom_mode = onboard.core.phases.Phase).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20 import development

from onboard.core.phases import Phase
from onboard.link.commands import CommandOutcome

HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS_ID = mavlink.MAVLINK_MSG_ID_SYS_STATUS
ATTITUDE_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
TAIL_ID = mavlink.MAVLINK_MSG_ID_DEBUG_VECT
AUTOPILOT_VERSION_ID = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MESSAGE_INTERVAL_ID = mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL
PROTOCOL_VERSION_ID = 300      # not in pymavlink's dialects: packed below from common.xml's definition
AVAILABLE_MODES_ID = development.MAVLINK_MSG_ID_AVAILABLE_MODES
STREAM_IDS = (HEARTBEAT_ID, SYS_STATUS_ID, ATTITUDE_ID, TAIL_ID)
MODES: tuple[tuple[int, str], ...] = tuple((int(p), p.name) for p in Phase)

_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
_CMD_REQUEST_PROTOCOL_VERSION = 519
ACCEPTED, DENIED, UNSUPPORTED = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED,
                                 mavlink.MAV_RESULT_UNSUPPORTED)
_WARNING = mavlink.MAV_SEVERITY_WARNING


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300): version, min_version, max_version (uint16), spec and library
    version hashes (uint8[8] each); 22 bytes, CRC extra 217 (mavlink common.xml)."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200) -> None:
        super().__init__(PROTOCOL_VERSION_ID, self.msgname)
        self._fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = self.library_version_hash = bytes(8)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, self.spec_version_hash,
                                     self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


@dataclass
class StreamRates:
    """The telemetry streams' periods: their defaults unless SET_MESSAGE_INTERVAL changed them."""

    loop_period_s: float                      # the telemetry loop: nothing streams faster
    telemetry_hz: Callable[[], float]         # LNK_TELEM_HZ, read each time (a parameter)
    _set: dict[int, float] = field(default_factory=dict)   # msg id -> period s; inf = off

    def default(self, msg_id: int) -> float:
        return 1.0 if msg_id in (HEARTBEAT_ID, SYS_STATUS_ID) else 1.0 / self.telemetry_hz()

    def period(self, msg_id: int) -> float:
        """Seconds between two messages of the stream (inf: off)."""
        return self._set.get(msg_id, self.default(msg_id))

    def set_interval(self, msg_id: int, interval_us: float) -> str:
        """Apply SET_MESSAGE_INTERVAL; "" if applied, else why not."""
        if msg_id == HEARTBEAT_ID:
            return "message interval: HEARTBEAT stays at 1 Hz (the ground stations' liveness signal)"
        if msg_id not in STREAM_IDS:
            return (f"message interval: message {msg_id} is not streamed "
                    f"(streams: {', '.join(str(i) for i in STREAM_IDS[1:])})")
        if not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            return f"message interval: {interval_us:g} us (allowed: -1 off, 0 default, > 0 us)"
        if interval_us == 0:
            self._set.pop(msg_id, None)
        else:
            self._set[msg_id] = math.inf if interval_us == -1 else max(interval_us * 1e-6, self.loop_period_s)
        return ""

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's value: us, -1 off, 0 not a stream."""
        if msg_id not in STREAM_IDS:
            return 0
        period = self.period(msg_id)
        return -1 if math.isinf(period) else int(round(max(period, self.loop_period_s) * 1e6))


class LinkServices:
    """Decides the link's own commands and packs the connect-sequence answers."""

    def __init__(self, mav: Any, streams: StreamRates, wall_clock: Callable[[], float]) -> None:
        self.mav, self.streams, self.wall_clock = mav, streams, wall_clock

    # -- commands (CommandHandler's fallback) -----------------------------------------------
    def command(self, command: int, p: tuple[float, ...]) -> CommandOutcome | None:
        """The outcome of one of the link's commands, None if `command` is not one of them."""
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request(p[0], p[1])
        if command == _CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return CommandOutcome(ACCEPTED, send_message=AUTOPILOT_VERSION_ID)
        if command == _CMD_REQUEST_PROTOCOL_VERSION:
            return CommandOutcome(ACCEPTED, send_message=PROTOCOL_VERSION_ID)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if _msg_id(p[0]) not in STREAM_IDS:
                return CommandOutcome(UNSUPPORTED)  # MAVSDK asks for its streams on connect: no notice each time
            reason = self.streams.set_interval(_msg_id(p[0]), p[1])
            return CommandOutcome(DENIED, reason, _WARNING) if reason else CommandOutcome(ACCEPTED)
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            return self._interval_request(p[0])
        return None

    @staticmethod
    def _interval_request(msg_id: float) -> CommandOutcome:
        if not 0 <= _msg_id(msg_id) <= 0xFFFF:      # MESSAGE_INTERVAL carries a uint16 id
            return CommandOutcome(DENIED, f"message interval: message id {msg_id:g} (allowed: 0..65535)", _WARNING)
        return CommandOutcome(ACCEPTED, send_message=MESSAGE_INTERVAL_ID, message_param=msg_id)

    def _request(self, msg_id: float, param2: float) -> CommandOutcome:
        mid = _msg_id(msg_id)
        if mid == AVAILABLE_MODES_ID:
            index = _msg_id(param2)
            if not 0 <= index <= len(MODES):
                return CommandOutcome(DENIED, f"available modes: index {param2:g} (allowed: 0 all, "
                                              f"1..{len(MODES)})", _WARNING)
            return CommandOutcome(ACCEPTED, send_message=mid, message_param=index)
        if mid == MESSAGE_INTERVAL_ID:
            return self._interval_request(param2)
        if mid in (AUTOPILOT_VERSION_ID, PROTOCOL_VERSION_ID) or mid in STREAM_IDS:
            return CommandOutcome(ACCEPTED, send_message=mid, message_param=param2)
        return CommandOutcome(UNSUPPORTED)

    # -- messages ----------------------------------------------------------------------------
    def messages(self, msg_id: int, param: float, stream: Callable[[int], Any]) -> list[Any]:
        """The messages that answer a request for `msg_id` (`stream(id)` builds a stream's)."""
        if msg_id == AUTOPILOT_VERSION_ID:
            return [self.autopilot_version()]
        if msg_id == PROTOCOL_VERSION_ID:
            return [ProtocolVersionMessage()]
        if msg_id == AVAILABLE_MODES_ID:
            index = int(param)
            return [self.available_mode(i) for i in (range(1, len(MODES) + 1) if index == 0 else (index,))]
        if msg_id == MESSAGE_INTERVAL_ID:
            mid = _msg_id(param)
            return [self.mav.message_interval_encode(mid, self.streams.interval_us(mid))]
        return [stream(msg_id)]

    def autopilot_version(self) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        return self.mav.autopilot_version_encode(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    def available_mode(self, index: int) -> Any:
        """AVAILABLE_MODES for mode `index` (1-based): a phase, not selectable by the operator."""
        number, name = MODES[index - 1]
        return development.MAVLink_available_modes_message(
            len(MODES), index, 0, number, development.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE,
            name.encode("ascii"))

    def mission(self, msg: Any) -> Any | None:
        """The answer to a mission-protocol message, None if it needs none."""
        kind, requester = msg.get_type(), (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(getattr(msg, "mission_type", 0))
        if kind == "MISSION_REQUEST_LIST":
            return self.mav.mission_count_encode(*requester, 0, mission_type)
        if kind == "MISSION_COUNT":
            return self.mav.mission_ack_encode(*requester, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        if kind == "MISSION_CLEAR_ALL":
            return self.mav.mission_ack_encode(*requester, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        return None

    def ping(self, msg: Any) -> Any | None:
        if msg.target_system != 0 or msg.target_component != 0:
            return None       # an answer to someone's ping: the link sends none of its own
        return self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())

    def timesync(self, msg: Any) -> Any | None:
        if msg.tc1 != 0:
            return None       # an answer: the link does not sync its clock to a ground station
        now_ns = int(self.wall_clock() * 1e9)
        return self.mav.timesync_encode(now_ns, msg.ts1)


def _msg_id(value: float) -> int:
    """A message id or index carried in a float param; -1 when it is not a whole number >= 0."""
    return int(value) if math.isfinite(value) and value == int(value) and value >= 0 else -1
