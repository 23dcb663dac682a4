"""A1 low-level wire frames (unitree_legged_sdk v3.2/v3.3.x): the 610-byte LowCmd and the
771-byte LowState, packed and parsed exactly as the SDK library puts them on the wire
(PROTOCOL.md sections 2-3), both directions (the driver and the harness's emulator).

Encoding clamps every field to what its wire type can carry: the fixed-point tau/Kp/Kd would
otherwise wrap silently (Kp 1100 arrives negative), a float beyond float32 would become inf.
What the joints may physically be asked for (joint ranges, 33.5 N m) is the device's safety
layer, not the codec's. Non-finite numbers are refused (ValueError), never encoded.

The encoder keeps one frame buffer: the unused slots 12-19 carry the SDK's `InitCmdData`
values (servo mode, PosStopF, VelStopF, zero gains) and every tick only the 12 joints' fields
and the CRC are rewritten.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from onboard.drivers.a1.crc import CrcTable

CMD_LEN, STATE_LEN = 610, 771
LOWLEVEL = 0xFF
MODE_SERVO, MODE_BRAKE = 0x0A, 0x00
N_JOINTS, N_SLOTS = 12, 20
POS_STOP_F = float(np.float32(2.146e9))    # q = PosStopF: no position term
VEL_STOP_F = float(np.float32(16000.0))    # dq = VelStopF: no velocity term
TAU_SCALE, KP_SCALE, KD_SCALE = 256.0, 32.0, 16.0
I16_MAX, I16_MIN = 32767, -32768
TAU_WIRE_MAX = I16_MAX / TAU_SCALE          # 127.996 N m: the wire's own range
KP_WIRE_MAX = I16_MAX / KP_SCALE            # 1023.97 N m/rad
KD_WIRE_MAX = I16_MAX / KD_SCALE            # 2047.94 N m s/rad
F32_MAX = float(np.finfo(np.float32).max)
CMD_CRC_AT, STATE_CRC_AT = 606, 767

MOTOR_CMD = np.dtype([("mode", "u1"), ("q", "<f4"), ("dq", "<f4"), ("tau", "<i2"), ("kp", "<i2"),
                      ("kd", "<i2"), ("reserve", "<u4", (3,))])
_HEADER = [("level_flag", "u1"), ("comm_version", "<u2"), ("robot_id", "<u2"), ("sn", "<u4"),
           ("bandwidth", "u1")]
LOW_CMD = np.dtype(_HEADER + [("motor", MOTOR_CMD, (N_SLOTS,)), ("led", "u1", (12,)),
                              ("wireless_remote", "u1", (40,)), ("reserve", "<u4"), ("crc", "<u4")])
MOTOR_STATE = np.dtype([("mode", "u1"), ("q", "<f4"), ("dq", "<f4"), ("ddq", "<i2"), ("tau_est", "<i2"),
                        ("q_raw", "<f4"), ("dq_raw", "<f4"), ("ddq_raw", "<i2"), ("temperature", "i1"),
                        ("reserve", "<u4", (2,))])
LOW_STATE = np.dtype(_HEADER + [
    ("quaternion", "<f4", (4,)), ("gyroscope", "<f4", (3,)), ("accelerometer", "<f4", (3,)),
    ("rpy", "<f4", (3,)), ("imu_temperature", "i1"), ("motor", MOTOR_STATE, (N_SLOTS,)),
    ("foot_force", "<i2", (4,)), ("foot_force_est", "<i2", (4,)), ("tick", "<u4"),
    ("wireless_remote", "u1", (40,)), ("reserve", "<u4"), ("crc", "<u4")])
assert LOW_CMD.itemsize == CMD_LEN and LOW_STATE.itemsize == STATE_LEN
assert LOW_CMD.fields["crc"][1] == CMD_CRC_AT and LOW_STATE.fields["crc"][1] == STATE_CRC_AT

#: The SDK covers len/4 - 1 words: bytes 0..603 of a command, 0..763 of a state frame.
CMD_CRC = CrcTable(CMD_LEN // 4 - 1)
STATE_CRC = CrcTable(STATE_LEN // 4 - 1)


class FrameError(ValueError):
    """A frame that must not be acted on; `kind` is "size", "crc" or "level_flag"."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def _fixed(x: Any, scale: float, lo: float, hi: float, out: np.ndarray) -> None:
    """trunc(f32(clamp(x)) * scale) into an int16 array, as the SDK's cvttss2si does."""
    v = np.clip(x, lo, hi).astype(np.float32)
    out[...] = np.trunc(v * np.float32(scale))


def _finite(name: str, x: Any) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"A1 {name} must be finite, got {arr.tolist()!r}")
    return arr


def init_cmd_data(frame: np.ndarray) -> None:
    """The SDK's UDP::InitCmdData on a zeroed frame: levelFlag LOWLEVEL; every slot servo mode
    with the stop values."""
    frame["level_flag"] = LOWLEVEL
    m = frame["motor"]
    m["mode"] = MODE_SERVO
    m["q"] = POS_STOP_F
    m["dq"] = VEL_STOP_F


# Rows of the encoder's work array: q, dq, tau, Kp, Kd; their wire bounds and scales.
_MODES = (MODE_SERVO, MODE_BRAKE)
_CMD_LO = np.array([-F32_MAX, -F32_MAX, -TAU_WIRE_MAX, 0.0, 0.0])[:, None] * np.ones(N_JOINTS)
_CMD_HI = np.array([F32_MAX, F32_MAX, TAU_WIRE_MAX, KP_WIRE_MAX, KD_WIRE_MAX])[:, None] * np.ones(N_JOINTS)
_CMD_SCALE = (np.array([TAU_SCALE, KP_SCALE, KD_SCALE])[:, None] * np.ones(N_JOINTS)).astype(np.float32)


class CommandEncoder:
    """LowCmd frames for the 12 joints (slots 0-11, SDK motor order); slots 12-19 as InitCmdData.

    `encode` costs one CRC plus a dozen small numpy calls (no per-field Python loop): the
    command can change every tick."""

    def __init__(self) -> None:
        self._bytes = np.zeros(CMD_LEN, dtype=np.uint8)     # the frame; the record is a view on it
        self.frame = self._bytes.view(LOW_CMD)[0]
        init_cmd_data(self.frame)
        m = self.frame["motor"][:N_JOINTS]
        self._mode, self._q, self._dq = m["mode"], m["q"], m["dq"]
        self._fixed = (m["tau"], m["kp"], m["kd"])
        self._covered = self._bytes[:CMD_CRC.n_bytes]
        self._work = np.zeros((5, N_JOINTS))
        self._f32 = np.zeros((5, N_JOINTS), dtype=np.float32)

    def encode(self, mode: Any, q: Any, dq: Any, tau: Any, kp: Any, kd: Any) -> bytes:
        """One 610-byte frame; each argument is one value for all 12 joints or 12 values.
        Every field is clamped to its wire range; a non-finite value or an unknown mode
        raises ValueError and nothing is encoded."""
        w = self._work
        w[0], w[1], w[2], w[3], w[4] = q, dq, tau, kp, kd
        total = float(w.sum())
        if total - total != 0.0:       # a NaN or an inf (or values near 1e308: refused as well)
            raise ValueError(f"A1 command fields must be finite, got q {w[0].tolist()}, dq {w[1].tolist()}, "
                             f"tau {w[2].tolist()}, kp {w[3].tolist()}, kd {w[4].tolist()}")
        if not (isinstance(mode, int) and mode in _MODES):
            modes = np.asarray(mode)
            if modes.shape not in ((), (N_JOINTS,)) or not np.isin(modes, (MODE_SERVO, MODE_BRAKE)).all():
                raise ValueError(f"A1 command mode must be 0x0A (servo) or 0x00 (brake), got {modes.tolist()!r}")
        np.minimum(w, _CMD_HI, out=w)
        np.maximum(w, _CMD_LO, out=w)
        f = self._f32
        np.copyto(f, w, casting="same_kind")
        fx = f[2:]
        np.multiply(fx, _CMD_SCALE, out=fx)
        np.trunc(fx, out=fx)               # toward zero, as cvttss2si / fcvtzs
        self._mode[...] = mode
        self._q[...] = f[0]
        self._dq[...] = f[1]
        tau_w, kp_w, kd_w = self._fixed
        tau_w[...], kp_w[...], kd_w[...] = fx[0], fx[1], fx[2]
        self._bytes[CMD_CRC_AT:] = np.frombuffer(CMD_CRC.of_array(self._covered).to_bytes(4, "little"), np.uint8)
        return self._bytes.tobytes()


class LegCmdFrame(NamedTuple):
    """A decoded LowCmd (the emulator's view): the 12 joints' fields, tau/Kp/Kd in SI units."""

    mode: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray


class LegStateFrame(NamedTuple):
    """A decoded LowState: the 12 joints, the IMU fields, the raw foot-force readings, `tick` (us)."""

    mode: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau_est: np.ndarray          # N m (wire / 256)
    temperature: np.ndarray
    quaternion: np.ndarray       # w, x, y, z
    gyroscope: np.ndarray
    accelerometer: np.ndarray
    rpy: np.ndarray
    foot_force: np.ndarray       # raw int16, FR FL RR RL (no documented unit: PROTOCOL.md section 4)
    tick: int


def _check(data: bytes | bytearray | memoryview, length: int) -> None:
    if len(data) != length:
        raise FrameError("size", f"A1 frame of {len(data)} bytes (allowed: exactly {length})")


def _check_crc_flag(data: bytes | bytearray | memoryview, got: int, crc_at: int) -> None:
    want = int.from_bytes(data[crc_at:crc_at + 4], "little")
    if got != want:
        raise FrameError("crc", f"A1 frame CRC 0x{want:08x}, computed 0x{got:08x}")
    if data[0] != LOWLEVEL:
        raise FrameError("level_flag", f"A1 frame levelFlag 0x{data[0]:02x} (allowed: 0xff LOWLEVEL)")


class _Decoder:
    """A frame buffer with its field views made once: a datagram is copied in, checked (size,
    CRC, levelFlag, in that order), and the fields are copied out of the views."""

    def __init__(self, dtype: np.dtype, table: CrcTable, crc_at: int) -> None:
        self.length, self.table, self.crc_at = dtype.itemsize, table, crc_at
        self.buf = np.zeros(dtype.itemsize, dtype=np.uint8)
        self._mv = memoryview(self.buf)
        self._covered = self.buf[:table.n_bytes]
        self.rec = self.buf.view(dtype)[0]

    def load(self, data: bytes | bytearray | memoryview) -> None:
        _check(data, self.length)
        self._mv[:] = data
        _check_crc_flag(data, self.table.of_array(self._covered), self.crc_at)


class CommandDecoder(_Decoder):
    """LowCmd frames (the robot's side: the harness's emulator)."""

    def __init__(self) -> None:
        super().__init__(LOW_CMD, CMD_CRC, CMD_CRC_AT)
        self._m = self.rec["motor"][:N_JOINTS]

    def decode(self, data: bytes | bytearray | memoryview) -> LegCmdFrame:
        self.load(data)
        m = self._m
        return LegCmdFrame(m["mode"].copy(), m["q"].astype(np.float64), m["dq"].astype(np.float64),
                           m["tau"] / TAU_SCALE, m["kp"] / KP_SCALE, m["kd"] / KD_SCALE)


class StateDecoder(_Decoder):
    """LowState frames (the driver's side); `decode` runs as each datagram arrives."""

    def __init__(self) -> None:
        super().__init__(LOW_STATE, STATE_CRC, STATE_CRC_AT)
        m = self.rec["motor"][:N_JOINTS]
        self._mode, self._temp = m["mode"], m["temperature"]
        # q and dq of motor i are float32 words 8 i and 8 i + 1 from byte 64 (4-aligned): one gather
        self._f32 = self.buf[64:704].view("<f4")
        self._qdq = np.concatenate([np.arange(N_JOINTS) * 8, np.arange(N_JOINTS) * 8 + 1])
        self._tau = m["tau_est"]
        self._imu = self.buf[10:62].view("<f4")          # quaternion, gyroscope, accelerometer, rpy
        self._ff = self.rec["foot_force"]

    def decode(self, data: bytes | bytearray | memoryview) -> LegStateFrame:
        self.load(data)
        qdq = self._f32.take(self._qdq).astype(np.float64)
        imu = self._imu.astype(np.float64)
        return LegStateFrame(self._mode.copy(), qdq[:N_JOINTS], qdq[N_JOINTS:], self._tau * (1.0 / TAU_SCALE),
                             self._temp.copy(), imu[0:4], imu[4:7], imu[7:10], imu[10:13],
                             self._ff.astype(np.float64), int.from_bytes(data[719:723], "little"))


def decode_cmd(data: bytes | bytearray | memoryview) -> LegCmdFrame:
    """One LowCmd (FrameError if it must not be acted on)."""
    return CommandDecoder().decode(data)


def decode_state(data: bytes | bytearray | memoryview) -> LegStateFrame:
    """One LowState (FrameError if it must not be acted on)."""
    return StateDecoder().decode(data)


class StateEncoder:
    """LowState frames (the robot's side: the harness's emulator). q_raw/dq_raw repeat q/dq."""

    def __init__(self) -> None:
        self._bytes = np.zeros(STATE_LEN, dtype=np.uint8)
        self.frame = self._bytes.view(LOW_STATE)[0]
        self.frame["level_flag"] = LOWLEVEL

    def encode(self, *, mode: Any = MODE_SERVO, q: Any = 0.0, dq: Any = 0.0, tau_est: Any = 0.0,
               temperature: Any = 0, quaternion: Any = (1.0, 0.0, 0.0, 0.0), gyroscope: Any = (0.0, 0.0, 0.0),
               accelerometer: Any = (0.0, 0.0, 0.0), rpy: Any = (0.0, 0.0, 0.0), imu_temperature: int = 0,
               foot_force: Any = (0, 0, 0, 0), foot_force_est: Any = (0, 0, 0, 0), tick: int = 0) -> bytes:
        f = self.frame
        m = f["motor"][:N_JOINTS]
        m["mode"] = mode
        m["q"] = m["q_raw"] = np.clip(_finite("q", q), -F32_MAX, F32_MAX)
        m["dq"] = m["dq_raw"] = np.clip(_finite("dq", dq), -F32_MAX, F32_MAX)
        _fixed(_finite("tau_est", tau_est), TAU_SCALE, -TAU_WIRE_MAX, TAU_WIRE_MAX, m["tau_est"])
        m["temperature"] = np.clip(np.asarray(temperature), -128, 127)
        for name, value in (("quaternion", quaternion), ("gyroscope", gyroscope),
                            ("accelerometer", accelerometer), ("rpy", rpy)):
            f[name] = np.clip(_finite(name, value), -F32_MAX, F32_MAX)
        f["imu_temperature"] = int(np.clip(imu_temperature, -128, 127))
        f["foot_force"] = np.clip(np.round(_finite("foot_force", foot_force)), I16_MIN, I16_MAX)
        f["foot_force_est"] = np.clip(np.round(_finite("foot_force_est", foot_force_est)), I16_MIN, I16_MAX)
        f["tick"] = int(tick) & 0xFFFFFFFF
        f["crc"] = STATE_CRC.of_array(self._bytes[:STATE_CRC.n_bytes])
        return self._bytes.tobytes()
