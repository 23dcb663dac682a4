"""The device files' sections (devices/*.yaml): LpmsConfig, AkConfig, DifferentialConfig, VescConfig.

One frozen, validated dataclass per YAML mapping, declared with `spec(...)` and checked by
`Section` (onboard.config.schema); `_invariants` hold the rules that span fields, such as a
stream rate the baud cannot carry or a limit beyond the motor firmware's encoding range.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.config.schema import Section, Vec2, Vec3, spec

__all__ = [
    "LPMS_OUTPUT_FIELDS", "LPMS_BAUDS", "LPMS_STREAM_RATES", "VESC_CAN_BITRATES",
    "LpmsConfig", "AkConfig", "AkMotorConfig", "MitRanges", "DifferentialConfig", "VescConfig",
    "A1LinkConfig", "A1_REPLY_PATTERNS", "A1_COMMAND_LOSS",
]

#: LPMS-BE1 SET_IMU_TRANSMIT_DATA fields (onboard/drivers/lpms/PROTOCOL.md section 4): name -> (bit, number of values).
LPMS_OUTPUT_FIELDS: dict[str, tuple[int, int]] = {
    "acc_raw": (0, 3), "acc_calibrated": (1, 3), "gyro_raw": (3, 3),
    "gyro_bias_calibrated": (5, 3), "gyro_align_calibrated": (7, 3), "angular_velocity": (10, 3),
    "quaternion": (11, 4), "euler": (12, 3), "linear_acc": (13, 3), "temperature": (16, 1),
}
LPMS_BAUDS = (115200, 230400, 256000, 460800, 921600)
LPMS_STREAM_RATES = (5, 10, 50, 100, 250, 500)
_LPMS_FRAME_OVERHEAD = 11 + 4  # header, LRC, CR LF + the always-32-bit timestamp (lpms/PROTOCOL.md 5)


@dataclass(frozen=True)
class LpmsConfig(Section):
    """LPMS-BE1 settings the driver writes to the sensor and the decoder must know."""

    port: str = spec(nonempty=True)
    baud: int = spec(choices=LPMS_BAUDS)
    sensor_id: int = spec(ge=0, le=0xFFFF)
    stream_rate_hz: int = spec(choices=LPMS_STREAM_RATES)
    output_fields: tuple[str, ...] = spec(choices=tuple(LPMS_OUTPUT_FIELDS), unique=True, nonempty=True)
    precision: str = spec(choices=("float32", "fixed16"))
    units: str = spec(choices=("rad", "deg"))
    baud_encoding: str = spec(choices=("auto", "literal", "index"))
    startup_timeout_s: float = spec(gt=0)
    rate_tolerance: float = spec(gt=0, lt=1)
    mount_rpy_deg: Vec3 = spec(ge=-180, le=180)

    @property
    def output_mask(self) -> int:
        """The SET_IMU_TRANSMIT_DATA bitmask for output_fields."""
        return sum(1 << LPMS_OUTPUT_FIELDS[name][0] for name in self.output_fields)

    @property
    def frame_bytes(self) -> int:
        """Bytes of one streamed data frame on the wire."""
        per_value = 4 if self.precision == "float32" else 2
        return _LPMS_FRAME_OVERHEAD + per_value * sum(LPMS_OUTPUT_FIELDS[n][1] for n in self.output_fields)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        needed = self.frame_bytes * 10 * self.stream_rate_hz  # 8N1: 10 bits per byte
        if needed > self.baud:
            yield ("stream_rate_hz", self.stream_rate_hz,
                   f"needs {needed} bit/s for {self.frame_bytes}-byte frames, above baud {self.baud} "
                   f"(allowed: a higher baud, fewer output_fields, fixed16 or a lower rate)")


@dataclass(frozen=True)
class MitRanges(Section):
    """MIT-mode encoding ranges: must equal the motor FIRMWARE's constants (ak60/PROTOCOL.md section 4)."""

    p_max: float = spec(gt=0)
    v_max: float = spec(gt=0)
    t_max: float = spec(gt=0)
    kp_max: float = spec(gt=0)
    kd_max: float = spec(gt=0)


@dataclass(frozen=True)
class AkMotorConfig(Section):
    """One AK60-6 on the bus: id, sign and zero of its output shaft."""

    name: str = spec(nonempty=True)
    can_id: int = spec(ge=1, le=0x7FF)  # 11-bit standard id; 0 is the master id replies come from
    direction: int = spec(choices=(1, -1))
    zero_offset: float = spec()


@dataclass(frozen=True)
class AkConfig(Section):
    """The two tail motors behind the differential, and the limits the daemon enforces."""

    bus: str = spec(nonempty=True)
    mit_ranges: MitRanges = spec()
    motors: tuple[AkMotorConfig, AkMotorConfig] = spec()  # the differential's motor a, motor b
    torque_limit: float = spec(gt=0)
    velocity_limit: float = spec(gt=0)
    temperature_offset_c: float = spec()
    temperature_limit_c: float = spec(gt=0)
    reply_timeout_s: float = spec(gt=0)
    zero_settle_s: float = spec(ge=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        for key in ("can_id", "name"):
            seen = [getattr(m, key) for m in self.motors]
            if len(set(seen)) != len(seen):
                yield f"motors[1].{key}", seen[1], f"used twice (allowed: a different {key} per motor)"
        r = self.mit_ranges
        if self.torque_limit > r.t_max:
            yield "torque_limit", self.torque_limit, f"above the firmware range mit_ranges.t_max = {r.t_max:g}"
        if self.velocity_limit > r.v_max:
            yield "velocity_limit", self.velocity_limit, f"above the firmware range mit_ranges.v_max = {r.v_max:g}"
        for i, m in enumerate(self.motors):
            if abs(m.zero_offset) >= r.p_max:
                yield f"motors[{i}].zero_offset", m.zero_offset, f"outside mit_ranges.p_max = ±{r.p_max:g}"


@dataclass(frozen=True)
class DifferentialConfig(Section):
    """Bevel differential: how the two motor angles combine into tail pitch and yaw."""

    motor_to_joint: tuple[Vec2, Vec2] = spec()

    @property
    def matrix(self) -> np.ndarray:
        """motor_to_joint as a 2x2 array: (pitch, yaw) = matrix @ (a, b); motor torques = matrix.T @ joint torques."""
        return np.array(self.motor_to_joint, dtype=float)

    @property
    def inverse(self) -> np.ndarray:
        """joint_to_motor, the 2x2 inverse: motor angles (a, b) = inverse @ (pitch, yaw)."""
        return np.linalg.inv(self.matrix)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        m = self.matrix
        det = float(np.linalg.det(m))
        if abs(det) <= 1e-9 * max(float(np.abs(m).max()) ** 2, 1e-300):
            yield "motor_to_joint", self.motor_to_joint, f"singular (det = {det:g}; allowed: an invertible matrix)"


VESC_CAN_BITRATES = (10_000, 20_000, 50_000, 75_000, 100_000, 125_000, 250_000, 500_000, 1_000_000)


@dataclass(frozen=True)
class VescConfig(Section):
    """VESC telescoping drive: transport, ids, the length scale and the stall detector."""

    transport: str = spec(choices=("can", "uart"))
    can_id: int = spec(ge=0, le=254)  # 255 is the broadcast id
    host_can_id: int = spec(ge=0, le=254)
    can_bitrate: int = spec(choices=VESC_CAN_BITRATES)
    uart_port: str = spec(nonempty=True)
    uart_baud: int = spec(gt=0)
    motor_poles: int = spec(ge=2)
    worm_ratio: float = spec(gt=0)
    length_per_output_turn: float = spec(gt=0)
    length_source: str = spec(choices=("tachometer", "encoder"))
    extend_positive: bool = spec()
    current_limit: float = spec(gt=0)
    erpm_limit: float = spec(gt=0)
    command_timeout_s: float = spec(gt=0)
    keepalive_period_s: float = spec(gt=0)
    length_kp: float = spec(gt=0)
    length_tolerance: float = spec(gt=0)
    stall_current_fraction: float = spec(gt=0, le=1)
    stall_time_s: float = spec(gt=0)
    stall_min_speed: float = spec(ge=0)
    homing_speed: float = spec(gt=0)
    homing_timeout_s: float = spec(gt=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.homing_speed <= self.stall_min_speed:
            yield ("homing_speed", self.homing_speed,
                   f"not above stall_min_speed = {self.stall_min_speed:g} m/s (homing would count as a stall while moving)")
        if self.host_can_id == self.can_id:
            yield "host_can_id", self.host_can_id, "equals can_id (allowed: any other id 0..254)"
        if self.motor_poles % 2:
            yield "motor_poles", self.motor_poles, "odd (allowed: an even number of magnet poles)"
        if self.keepalive_period_s >= self.command_timeout_s:
            yield ("keepalive_period_s", self.keepalive_period_s,
                   f"not below command_timeout_s = {self.command_timeout_s:g} (the VESC would time out between keep-alives)")


A1_REPLY_PATTERNS = ("per_command", "stream")
A1_COMMAND_LOSS = ("hold", "brake", "passive")


@dataclass(frozen=True)
class A1LinkConfig(Section):
    """The A1 low-level leg link (UDP to the leg controller board; onboard/drivers/a1/PROTOCOL.md)
    and the Pi's own protection before every command. The robot's joint ranges, postures and
    gains stay in the robot file. `reply_pattern`, `command_loss_*` and `foot_force_per_newton`
    describe what the ROBOT does where the SDK does not say (the harness's emulator follows them;
    README "A1 legs" lists what to check on a real robot)."""

    robot_ip: str = spec(nonempty=True)
    robot_port: int = spec(ge=1, le=65535)
    local_ip: str = spec(nonempty=True)
    local_port: int = spec(ge=0, le=65535)      # 0: any free port (harness); the SDK binds 8080
    rate_hz: float = spec(gt=0)                 # commands per second: every n-th control tick, n = control / rate (>= 1)
    reply_timeout_s: float = spec(gt=0)         # no valid state frame this long: LEG_TIMEOUT
    startup_timeout_s: float = spec(gt=0)
    startup_frames: int = spec(ge=1)            # valid state frames before the legs count as healthy
    position_margin: float = spec(ge=0, lt=0.5)  # rad inside the joint ranges (SDK PositionProtect 0.087)
    position_protect: bool = spec()             # measured q beyond range - margin trips the legs
    torque_limit: float = spec(gt=0, le=127.99)  # N m feed-forward bound (A1 joints 33.5)
    power_limit_w: float = spec(gt=0)           # sum |tauEst dq| of the 12 joints (SDK PowerProtect)
    power_count: int = spec(ge=1, le=10)        # consecutive-ish frames above it before the trip (SDK 5)
    limp_kd: float = spec(ge=0)                 # N m s/rad: PASSIVE and after a trip (no stiffness)
    reply_pattern: str = spec(choices=A1_REPLY_PATTERNS)   # robot: one state per command, or a stream
    stream_rate_hz: float = spec(gt=0)          # robot: state frames per second when streaming
    command_loss_s: float = spec(gt=0)          # robot: no command this long -> command_loss_action
    command_loss_action: str = spec(choices=A1_COMMAND_LOSS)
    foot_force_per_newton: float = spec(gt=0)   # robot: raw footForce counts per N (undocumented)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.reply_timeout_s <= 1.0 / self.rate_hz:
            yield ("reply_timeout_s", self.reply_timeout_s,
                   f"not longer than one command period 1/{self.rate_hz:g} s (every reply gap would time out)")
