"""AK60-6 MIT-mode CAN codec (PROTOCOL.md beside this file): pure functions, no I/O.

Host -> motor: standard 11-bit ID = motor CAN ID, 8 data bytes, either a special frame
(enter / exit motor mode, set zero) or a command (p, v, kp, kd, t_ff) bit-packed big-endian.
Motor -> host: one reply per received frame, DLC 6 (MIT original) or 8 (CubeMars adds the
temperature and error bytes). Replies are matched on data[0] (the motor ID), never on the
arbitration ID, which is the master ID in the MIT firmware and "0x00 + driver ID" at CubeMars.

The float <-> uint mapping is the MIT reference firmware's (clamp, then truncate). Clamping
first matters: an out-of-range value would otherwise wrap the bit field and command the
opposite extreme. The range constants belong to the motor firmware (AkConfig.mit_ranges).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from onboard.config import AkConfig

ENTER_MOTOR_MODE = b"\xff\xff\xff\xff\xff\xff\xff\xfc"
EXIT_MOTOR_MODE = b"\xff\xff\xff\xff\xff\xff\xff\xfd"
SET_ZERO = b"\xff\xff\xff\xff\xff\xff\xff\xfe"

POSITION_BITS = 16
FIELD_BITS = 12

# CubeMars error byte (TMotorCANControl's table, PROTOCOL.md section 3).
ERROR_NONE = 0
ERROR_OVER_TEMPERATURE = 1
ERROR_NAMES: dict[int, str] = {
    0: "none",
    1: "over-temperature",
    2: "over-current",
    3: "over-voltage",
    4: "under-voltage",
    5: "encoder fault",
    6: "phase-current unbalance (possible hardware damage)",
}


def error_name(code: int) -> str:
    """Human-readable name of a reply error code; unknown codes are named, not dropped."""
    return ERROR_NAMES.get(code, f"unknown error code {code}")


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """MIT firmware float_to_uint with the clamp the firmware leaves to the caller.

    Same operation order as the firmware ((x - lo) * (2^bits - 1) / span, truncated) so that
    codes match bit for bit. NaN is refused: it has no saturated meaning.
    """
    if x != x:
        raise ValueError(f"cannot encode NaN; allowed range [{lo}, {hi}]")
    maxu = (1 << bits) - 1
    x = lo if x < lo else hi if x > hi else x
    return min(int((x - lo) * maxu / (hi - lo)), maxu)


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """MIT firmware uint_to_float: u * span / (2^bits - 1) + lo."""
    return u * (hi - lo) / ((1 << bits) - 1) + lo


class MitReply(NamedTuple):
    """One decoded reply, in raw motor coordinates (output shaft, before direction/offset)."""

    motor_id: int
    position: float          # rad, wraps at +-p_max
    velocity: float          # rad/s
    torque: float            # N m (the 12-bit "current" field, mapped with +-t_max)
    temperature_c: float | None  # None on DLC-6 replies
    error: int               # 0 on DLC-6 replies


class MitCodec:
    """Encoder/decoder for one set of firmware range constants.

    Scale factors are precomputed once; encode/decode allocate only the result bytes/tuple,
    because two replies and two commands go through here every 2 ms on a Pi 3B+.
    """

    __slots__ = (
        "p_max", "v_max", "t_max", "kp_max", "kd_max", "temperature_offset_c",
        "_p_span", "_v_span", "_t_span", "_enc", "_dec", "_torque_word",
    )

    def __init__(self, p_max: float, v_max: float, t_max: float, kp_max: float,
                 kd_max: float, temperature_offset_c: float = 0.0) -> None:
        for name, value in (("p_max", p_max), ("v_max", v_max), ("t_max", t_max),
                            ("kp_max", kp_max), ("kd_max", kd_max)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"mit_ranges.{name} = {value!r}: must be a finite number > 0")
        self.p_max = float(p_max)
        self.v_max = float(v_max)
        self.t_max = float(t_max)
        self.kp_max = float(kp_max)
        self.kd_max = float(kd_max)
        self.temperature_offset_c = float(temperature_offset_c)
        self._p_span = 2.0 * self.p_max
        self._v_span = 2.0 * self.v_max
        self._t_span = 2.0 * self.t_max
        self._enc = (self.p_max, self.v_max, self.t_max, self.kp_max, self.kd_max,
                     self._p_span, self._v_span, self._t_span)
        self._dec = (self.p_max, self.v_max, self.t_max, self._p_span, self._v_span,
                     self._t_span, self.temperature_offset_c)
        # p = v = kp = kd = 0: the fields every pure-torque command shares (mid-range p and v
        # codes, never one of the special frames' all-ones patterns)
        self._torque_word = ((int(self.p_max * 65535 / self._p_span) << 48)
                             | (int(self.v_max * 4095 / self._v_span) << 36))

    @classmethod
    def from_config(cls, ak: AkConfig) -> "MitCodec":
        """Build from an AkConfig (mit_ranges.* and temperature_offset_c)."""
        r = ak.mit_ranges
        return cls(r.p_max, r.v_max, r.t_max, r.kp_max, r.kd_max, ak.temperature_offset_c)

    # -- encoding -----------------------------------------------------------------------
    def encode_command(self, p: float, v: float, kp: float, kd: float, t_ff: float) -> bytes:
        """8-byte MIT command. Values saturate at the range limits; NaN raises ValueError."""
        if p != p or v != v or kp != kp or kd != kd or t_ff != t_ff:
            raise ValueError(
                f"NaN in MIT command (p={p}, v={v}, kp={kp}, kd={kd}, t_ff={t_ff}); "
                "every field must be a number")
        pm, vm, tm, kpm, kdm, ps, vs, ts = self._enc
        p = -pm if p < -pm else pm if p > pm else p
        v = -vm if v < -vm else vm if v > vm else v
        t_ff = -tm if t_ff < -tm else tm if t_ff > tm else t_ff
        kp = 0.0 if kp < 0.0 else kpm if kp > kpm else kp
        kd = 0.0 if kd < 0.0 else kdm if kd > kdm else kd
        # Clamped first, so each code is <= its maximum: span * N / span rounds to N at most.
        pu = int((p + pm) * 65535 / ps)
        vu = int((v + vm) * 4095 / vs)
        kpu = int(kp * 4095 / kpm)
        kdu = int(kd * 4095 / kdm)
        tu = int((t_ff + tm) * 4095 / ts)
        word = (pu << 48) | (vu << 36) | (kpu << 24) | (kdu << 12) | tu
        if word >= _SPECIAL_LOW:
            word = _demote_special(word)
        return word.to_bytes(8, "big")

    def encode_torque(self, t_ff: float) -> bytes:
        """encode_command(0, 0, 0, 0, t_ff) in a third of the time: the tracking law's command
        (pure torque mode) twice per tick."""
        if t_ff != t_ff:
            raise ValueError("NaN in MIT torque command; the torque must be a number")
        tm = self.t_max
        t_ff = -tm if t_ff < -tm else tm if t_ff > tm else t_ff
        return (self._torque_word | int((t_ff + tm) * 4095 / self._t_span)).to_bytes(8, "big")

    # -- decoding -----------------------------------------------------------------------
    def decode_reply(self, data: bytes | bytearray) -> MitReply | None:
        """Decode a reply; None if the length is not a reply's (6 or 8 bytes).

        Every code maps inside [-max, +max] by construction, so a decoded value is never
        outside the physical range whatever the bytes are.
        """
        n = len(data)
        if n != 8 and n != 6:
            return None
        pm, vm, tm, ps, vs, ts, toff = self._dec
        raw = int.from_bytes(data[1:6], "big")
        if n == 8:
            return MitReply(data[0], (raw >> 24) * ps / 65535 - pm,
                            ((raw >> 12) & 0xFFF) * vs / 4095 - vm,
                            (raw & 0xFFF) * ts / 4095 - tm, data[6] + toff, data[7])
        return MitReply(data[0], (raw >> 24) * ps / 65535 - pm,
                        ((raw >> 12) & 0xFFF) * vs / 4095 - vm,
                        (raw & 0xFFF) * ts / 4095 - tm, None, 0)



# A command with every field at its top code and t at FFC..FFE is byte-identical to a special
# frame, and the firmware checks special frames first: "full scale" would silently become
# enter / exit / SET ZERO. Such a command loses one kd code (0.0012 N m s/rad) instead.
_SPECIAL_LOW = int.from_bytes(ENTER_MOTOR_MODE, "big")
_SPECIAL_HIGH = int.from_bytes(SET_ZERO, "big")


def _demote_special(word: int) -> int:
    if word <= _SPECIAL_HIGH:
        return word - (1 << 12)
    return word


# Low-overhead module-level entry points: the unbound methods, codec first.
encode_command = MitCodec.encode_command
decode_reply = MitCodec.decode_reply
