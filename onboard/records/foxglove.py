"""Foxglove's well-known message schemas (JSON encoding) and the messages the logger derives in them.

Foxglove recognises a schema by its name and fields (the `foxglove.*` JSON schemas of
github.com/foxglove/foxglove-sdk, schemas/jsonschema; tests/js checks ours against the npm
package @foxglove/schemas). The logger process, not the control tick, derives from the records:
  /tf                 foxglove.FrameTransforms: world -> body (the IMU attitude) and the tail's
                      links body -> tail_pitch_link -> tail_yaw_link -> tail_end (tail state), the
                      frames of the URDF (onboard.config.urdf), at most `tf_rate_hz`;
  /log                foxglove.Log: every phase event, and the daemon's journal lines;
  /robot_description  the URDF, once per session (what the 3-D panel loads the model from);
  /limits             the session's limits metadata as one message, for the layout's plots.
"""
from __future__ import annotations

import math
from typing import Any

from onboard.config.urdf import BODY_FRAME, TAIL_LINKS

WORLD_FRAME = "world"
TF_TOPIC, LOG_TOPIC, ROBOT_DESCRIPTION_TOPIC, LIMITS_TOPIC = "/tf", "/log", "/robot_description", "/limits"
TF_RATE_HZ = 100.0
# foxglove.LogLevel
UNKNOWN, DEBUG, INFO, WARNING, ERROR, FATAL = range(6)
_LEVEL_NAMES = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")

_TIME = {"type": "object", "title": "time", "description": "seconds and nanoseconds since the UNIX epoch",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _object(title: str, description: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": props,
            "required": list(props)}


def _numbers(names: str) -> dict[str, Any]:
    return {n: {"type": "number", "description": f"{n} component"} for n in names}


_VECTOR3 = _object("foxglove.Vector3", "position of the child frame's origin in the parent frame", _numbers("xyz"))
_QUATERNION = _object("foxglove.Quaternion", "orientation of the child frame in the parent frame", _numbers("xyzw"))
FRAME_TRANSFORM = {"$schema": "https://json-schema.org/draft/2020-12/schema", **_object(
    "foxglove.FrameTransform", "pose of a child frame in its parent frame", {
        "timestamp": {**_TIME, "description": "time of the transform"},
        "parent_frame_id": {"type": "string", "description": "parent frame"},
        "child_frame_id": {"type": "string", "description": "child frame"},
        "translation": _VECTOR3, "rotation": _QUATERNION})}
FRAME_TRANSFORMS = {"$schema": FRAME_TRANSFORM["$schema"], **_object(
    "foxglove.FrameTransforms", "transforms of one instant", {
        "transforms": {"type": "array", "items": {k: v for k, v in FRAME_TRANSFORM.items() if k != "$schema"}}})}
LOG = {"$schema": FRAME_TRANSFORM["$schema"], **_object("foxglove.Log", "a log line", {
    "timestamp": {**_TIME, "description": "time of the line"},
    "level": {"title": "foxglove.LogLevel", "description": "severity",
              "oneOf": [{"title": n, "const": i} for i, n in enumerate(_LEVEL_NAMES)]},
    "message": {"type": "string", "description": "the text"},
    "name": {"type": "string", "description": "process or logger name"},
    "file": {"type": "string", "description": "source file"},
    "line": {"type": "integer", "minimum": 0, "description": "line in the source file"}})}
ROBOT_DESCRIPTION = {"$schema": FRAME_TRANSFORM["$schema"], **_object(
    "robot_description", "URDF of the robot (onboard.config.urdf), as ROS's std_msgs/String carries it",
    {"data": {"type": "string", "description": "URDF XML"}})}


def limits_schema(names: list[str]) -> dict[str, Any]:
    """The /limits message: the session's metadata "limits", numbers."""
    return {"$schema": FRAME_TRANSFORM["$schema"], **_object(
        "limits", "the limits the session ran under (metadata 'limits'), for plots",
        {n: {"type": ["number", "null"]} for n in names})}


def stamp(epoch_ns: int) -> dict[str, int]:
    """A foxglove time (sec, nsec) of epoch nanoseconds."""
    sec, nsec = divmod(max(int(epoch_ns), 0), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def log_line(epoch_ns: int, level: int, message: str, name: str, file: str = "", line: int = 0) -> dict[str, Any]:
    return {"timestamp": stamp(epoch_ns), "level": int(level), "message": message, "name": name,
            "file": file, "line": max(int(line), 0)}


_EVENT_LEVELS = {"fault": ERROR, "arm_refused": WARNING}


def event_line(epoch_ns: int, msg: dict[str, Any]) -> dict[str, Any]:
    """A /phase message as its foxglove.Log line (the same words as the journal's)."""
    event = str(msg.get("event", ""))
    text = f"{event.upper()}: {str(msg.get('phase_from', '')).upper()} -> {str(msg.get('phase', '')).upper()}"
    if event == "fault":
        text += f" ({msg.get('fault')})"
    detail = msg.get("detail") or ""
    return log_line(epoch_ns, _EVENT_LEVELS.get(event, INFO), f"{text} {detail}".strip(), "tailrightd.phase")


def _transform(ts: dict[str, int], parent: str, child: str, t: tuple[float, float, float],
               q: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"timestamp": ts, "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": t[0], "y": t[1], "z": t[2]}, "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}


def _finite(*xs: Any) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


class TransformBuilder:
    """/tf messages from the IMU and tail-state records, at most `rate_hz` (by record time).

    tail_base: the tail_pitch joint's origin in the body frame (from the URDF), or None: then
    only world -> body is published (no robot description to attach the tail to)."""

    def __init__(self, tail_base: tuple[float, float, float] | None, rate_hz: float = TF_RATE_HZ) -> None:
        self.tail_base = tail_base
        self.period_ns = int(1e9 / rate_hz)
        self._quat: tuple[float, float, float, float] | None = None
        self._next_ns = -(2 ** 63)

    def imu(self, msg: dict[str, Any]) -> None:
        q = msg.get("quat_xyzw")
        if isinstance(q, list) and len(q) == 4 and _finite(*q) and sum(v * v for v in q) > 0.25:
            self._quat = (q[0], q[1], q[2], q[3])

    def tail_state(self, t_ns: int, epoch_ns: int, msg: dict[str, Any]) -> dict[str, Any] | None:
        """The /tf message for this tail-state record, or None (too soon, or nothing known)."""
        if t_ns < self._next_ns:
            return None
        ts = stamp(epoch_ns)
        out = []
        if self._quat is not None:
            out.append(_transform(ts, WORLD_FRAME, BODY_FRAME, (0.0, 0.0, 0.0), self._quat))
        pitch, yaw, length = msg.get("pitch_rad"), msg.get("yaw_rad"), msg.get("length_m")
        if self.tail_base is not None and _finite(pitch, yaw):
            out.append(_transform(ts, BODY_FRAME, TAIL_LINKS[0], self.tail_base,
                                  (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))))
            out.append(_transform(ts, TAIL_LINKS[0], TAIL_LINKS[1], (0.0, 0.0, 0.0),
                                  (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))))
            if _finite(length):
                out.append(_transform(ts, TAIL_LINKS[1], TAIL_LINKS[2], (-length, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        if not out:
            return None
        self._next_ns = t_ns + self.period_ns
        return {"transforms": out}
