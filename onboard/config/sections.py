"""The configuration sections: one frozen, validated dataclass per YAML mapping.

Robot files (robots/*.yaml) give `RobotConfig`; device files (devices/*.yaml) give `LpmsConfig`,
`AkConfig`, `DifferentialConfig`, `VescConfig`; onboard.yaml with everything it references gives
`OnboardConfig`. Each field's rules are declared with `spec(...)` and checked by `Section`
(onboard.config.schema); `_invariants` hold the rules that span fields.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.config.schema import Section, Vec2, Vec3, config_hash, contains_zero, increasing, spec, triangle

__all__ = [
    "LPMS_OUTPUT_FIELDS", "LPMS_BAUDS", "LPMS_STREAM_RATES", "VESC_CAN_BITRATES", "CAN_BITRATES", "AK_CAN_BITRATE",
    "RobotConfig", "BodyConfig", "TailConfig", "LegsConfig", "ImuMountConfig", "LandingConfig",
    "LpmsConfig", "AkConfig", "AkMotorConfig", "MitRanges", "DifferentialConfig", "VescConfig",
    "CanConfig", "LoopsConfig", "DetectorConfig", "HoldGainsConfig", "PhasesConfig", "TimeoutsConfig", "PathsConfig",
    "LinkConfig", "OnboardConfig",
]

# --------------------------------------------------------------------------------------------
# Robot (robots/*.yaml)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyConfig(Section):
    """The body without the tail: one rigid body in flight (kind a1 adds legs for landing)."""

    kind: str = spec(choices=("a1", "cuboid"))
    mass: float = spec(gt=0)
    inertia_diag: Vec3 = spec(gt=0)
    box_size: Vec3 = spec(gt=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        yield from triangle("inertia_diag", self.inertia_diag)


@dataclass(frozen=True)
class TailConfig(Section):
    """The 3-DoF tail: joint angles in degrees here, radians through the properties."""

    joint_order: tuple[str, ...] = spec(choices=("pitch", "yaw", "length"), unique=True)
    base_position: Vec3 = spec()
    mass: float = spec(gt=0)
    link_inertia_diag: Vec3 = spec(ge=0)
    length_range: Vec2 = spec(gt=0)
    retract_speed: float = spec(gt=0)
    landing_length_fraction: float = spec(gt=0, le=1)
    pitch_range_deg: Vec2 = spec(ge=-180, le=180)
    yaw_range_deg: Vec2 = spec(ge=-180, le=180)
    torque_limit: Vec2 = spec(gt=0)
    joint_velocity_limit: Vec2 = spec(gt=0)
    cone_min_cos: float = spec(ge=-1, le=1)

    @property
    def pitch_range(self) -> tuple[float, float]:
        """Pitch joint range in radians (the YAML is in degrees for people)."""
        return (math.radians(self.pitch_range_deg[0]), math.radians(self.pitch_range_deg[1]))

    @property
    def yaw_range(self) -> tuple[float, float]:
        """Yaw joint range in radians."""
        return (math.radians(self.yaw_range_deg[0]), math.radians(self.yaw_range_deg[1]))

    @property
    def landing_length(self) -> float:
        """Length to retract to before touch-down: the fraction is of the full length."""
        return self.landing_length_fraction * self.length_range[1]

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.joint_order[:2] != ("pitch", "yaw"):
            yield "joint_order", self.joint_order, "must start with pitch, yaw (the plan's q_t order)"
        yield from triangle("link_inertia_diag", self.link_inertia_diag)
        yield from increasing("length_range", self.length_range)
        for key in ("pitch_range_deg", "yaw_range_deg"):
            yield from increasing(key, getattr(self, key))
            yield from contains_zero(key, getattr(self, key))
        if self.landing_length < self.length_range[0]:
            yield ("landing_length_fraction", self.landing_length_fraction,
                   f"gives {self.landing_length:g} m, shorter than length_range min {self.length_range[0]:g} m")


@dataclass(frozen=True)
class LegsConfig(Section):
    """A1 legs (MuJoCo Menagerie convention); per-leg triples are hip, thigh, calf."""

    order: tuple[str, str, str, str] = spec(choices=("FR", "FL", "RR", "RL"), unique=True)
    hip_offset: Vec2 = spec(gt=0)
    thigh_offset_y: float = spec(gt=0)
    thigh_length: float = spec(gt=0)
    calf_length: float = spec(gt=0)
    foot_radius: float = spec(gt=0)
    foot_friction: float = spec(gt=0)
    hip_range: Vec2 = spec()
    thigh_range: Vec2 = spec()
    calf_range: Vec2 = spec()
    torque_limit: float = spec(gt=0)
    velocity_limit: float = spec(gt=0)
    link_mass: Vec3 = spec(gt=0)
    link_com: tuple[Vec3, Vec3, Vec3] = spec()
    link_inertia_diag: tuple[Vec3, Vec3, Vec3] = spec(gt=0)
    flight_posture: Vec3 = spec()
    landing_posture: Vec3 = spec()
    flight_kp: float = spec(gt=0)
    flight_kd: float = spec(ge=0)
    stance_kp: float = spec(gt=0)
    stance_kd: float = spec(ge=0)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        ranges = (self.hip_range, self.thigh_range, self.calf_range)
        for key, pair in zip(("hip_range", "thigh_range", "calf_range"), ranges):
            yield from increasing(key, pair)
        for i, diag in enumerate(self.link_inertia_diag):
            yield from triangle(f"link_inertia_diag[{i}]", diag)
        for key in ("flight_posture", "landing_posture"):
            for i, (angle, (lo, hi)) in enumerate(zip(getattr(self, key), ranges)):
                if not lo <= angle <= hi:
                    yield f"{key}[{i}]", angle, f"outside its joint range [{lo:g}, {hi:g}]"


@dataclass(frozen=True)
class ImuMountConfig(Section):
    """Where the IMU sits on the body (the estimator rotates its readings into the body frame)."""

    mount_position: Vec3 = spec()
    mount_rpy_deg: Vec3 = spec(ge=-180, le=180)


@dataclass(frozen=True)
class LandingConfig(Section):
    """Cushion the legless test platform lands on (simulation contact model)."""

    cushion_stiffness: float = spec(gt=0)
    cushion_damping: float = spec(ge=0)


@dataclass(frozen=True)
class RobotConfig(Section):
    """One robot's physical parameters; its hash ties plan files to exactly these numbers."""

    name: str = spec(nonempty=True)
    gravity: float = spec(ge=0)
    body: BodyConfig = spec()
    tail: TailConfig = spec()
    legs: LegsConfig | None = spec()  # required key: a robot without legs says `legs: null`
    imu: ImuMountConfig = spec()
    landing: LandingConfig | None = spec(default=None)

    def hash(self) -> str:
        """Identity of these parameters for plan files (see `config_hash`); computed once (the
        configuration is frozen), since arming stamps it into every log session."""
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = config_hash(self)
            object.__setattr__(self, "_hash", cached)
        return cached

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.body.kind == "a1" and self.legs is None:
            yield "legs", None, "body.kind a1 has legs (allowed: a legs mapping)"
        if self.body.kind == "cuboid" and self.legs is not None:
            yield "legs", "<mapping>", "body.kind cuboid has no legs (allowed: null)"


# --------------------------------------------------------------------------------------------
# Devices (devices/*.yaml)
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# Daemon (onboard.yaml)
# --------------------------------------------------------------------------------------------

CAN_BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
AK_CAN_BITRATE = 1_000_000  # AK60-6 MIT mode runs at 1 Mbit/s (ak60/PROTOCOL.md)


@dataclass(frozen=True)
class CanConfig(Section):
    """The one CAN bus the AK motors (standard ids) and the VESC (extended ids) share."""

    interface: str = spec(choices=("socketcan", "slcan", "virtual", "serial"))
    channel: str = spec(nonempty=True)
    bitrate: int = spec(choices=CAN_BITRATES)


@dataclass(frozen=True)
class LoopsConfig(Section):
    """Fixed-rate loop rates of tailrightd (control is paced by the IMU stream)."""

    control_hz: float = spec(gt=0)
    telemetry_hz: float = spec(gt=0)
    health_hz: float = spec(gt=0)
    deadline_slack: float = spec(gt=0, le=1)


@dataclass(frozen=True)
class DetectorConfig(Section):
    """Release (free fall: |a| well below 1 g) and touch-down (spike above 1 g) detection."""

    release_accel_g: float = spec(gt=0, lt=1)
    release_samples: int = spec(ge=1)
    touchdown_accel_g: float = spec(gt=1)
    touchdown_samples: int = spec(ge=1)
    touchdown_min_flight_s: float = spec(ge=0)


@dataclass(frozen=True)
class HoldGainsConfig(Section):
    """Joint PD the motors run while the tail holds a pose (IDLE hold, prepare): stiff enough that
    the full-length tail barely sags, within the MIT gain ranges through the differential."""

    kp: float = spec(gt=0)  # N m/rad
    kd: float = spec(gt=0)  # N m s/rad: a hold without damping rings


@dataclass(frozen=True)
class PhasesConfig(Section):
    """Phase machine timing: when to retract, how long to stand, damping while idle, the hold."""

    retract_tolerance_deg: float = spec(gt=0, le=180)
    retract_lead_s: float = spec(ge=0)
    stance_time_s: float = spec(ge=0)
    idle_damping: float = spec(ge=0)
    prepare_speed_dps: float = spec(gt=0, le=360)
    # The start pose follows the attitude while preparing; re-selecting it costs an index lookup.
    prepare_reselect_s: float = spec(gt=0, le=1)
    hold_gains: HoldGainsConfig = spec()


@dataclass(frozen=True)
class TimeoutsConfig(Section):
    """How long a device may stay silent before the daemon faults."""

    imu_silence_s: float = spec(gt=0)
    motor_reply_s: float = spec(gt=0)
    vesc_reply_s: float = spec(gt=0)


@dataclass(frozen=True)
class PathsConfig(Section):
    """Daemon data locations, kept as written (absolute on the robot), not resolved."""

    library: Path = spec()
    library_dir: Path = spec()
    log_dir: Path = spec()
    param_file: Path = spec()


@dataclass(frozen=True)
class LinkConfig(Section):
    """MAVLink link to the ground station (telemetry, FTP plan upload, optional signing)."""

    url: str = spec(nonempty=True)  # a pymavlink connection string, e.g. udpout:host:port
    system_id: int = spec(ge=1, le=255)
    component_id: int = spec(ge=1, le=255)
    telemetry_hz: float = spec(gt=0)
    key_file: str = spec()  # "" = unsigned link


_GYRO_FIELDS = ("gyro_raw", "gyro_bias_calibrated", "gyro_align_calibrated", "angular_velocity")


@dataclass(frozen=True)
class OnboardConfig(Section):
    """Everything tailrightd needs, with the referenced robot and device files loaded."""

    robot: RobotConfig
    imu: LpmsConfig
    tail_motors: AkConfig
    differential: DifferentialConfig
    vesc: VescConfig
    can: CanConfig
    loops: LoopsConfig
    detector: DetectorConfig
    phases: PhasesConfig
    timeouts: TimeoutsConfig
    paths: PathsConfig
    link: LinkConfig
    source: Path

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        yield from self._rate_invariants()
        yield from self._bus_invariants()
        yield from self._imu_invariants()
        yield from self._tail_invariants()
        yield from self._hold_invariants()

    def _rate_invariants(self) -> Iterator[tuple[str, Any, str]]:
        control, stream = self.loops.control_hz, self.imu.stream_rate_hz
        if control > stream:
            yield ("loops.control_hz", control,
                   f"above the IMU stream rate imu.stream_rate_hz = {stream} that paces the control loop")
        for key, rate in (("loops.telemetry_hz", self.loops.telemetry_hz), ("loops.health_hz", self.loops.health_hz),
                          ("link.telemetry_hz", self.link.telemetry_hz)):
            if rate > control:
                yield key, rate, f"above loops.control_hz = {control:g} (allowed: <= the control rate)"
        if self.timeouts.imu_silence_s < 1.0 / stream:
            yield ("timeouts.imu_silence_s", self.timeouts.imu_silence_s,
                   f"shorter than one IMU period 1/{stream} s (every sample gap would count as silence)")
        if self.phases.prepare_reselect_s * control < 1.0:
            yield ("phases.prepare_reselect_s", self.phases.prepare_reselect_s,
                   f"shorter than one control period 1/{control:g} s (allowed: >= 1/loops.control_hz)")

    def _bus_invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.can.bitrate != AK_CAN_BITRATE:
            yield "can.bitrate", self.can.bitrate, f"the AK60-6 tail motors need {AK_CAN_BITRATE}"
        if self.vesc.transport == "can" and self.vesc.can_bitrate != self.can.bitrate:
            yield ("vesc.can_bitrate", self.vesc.can_bitrate,
                   f"differs from can.bitrate = {self.can.bitrate} of the shared bus (set it in VESC Tool)")

    def _imu_invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.imu.units != "rad":
            yield "imu.units", self.imu.units, "the daemon needs rad (allowed: rad)"
        fields_ = set(self.imu.output_fields)
        for need, options in (("an orientation", ("quaternion",)), ("an angular rate", _GYRO_FIELDS),
                              ("a gravity-including acceleration", ("acc_calibrated", "acc_raw"))):
            if not fields_ & set(options):
                yield ("imu.output_fields", self.imu.output_fields,
                       f"lacks {need} for the daemon (allowed: include one of {', '.join(options)})")
        if self.imu.mount_rpy_deg != self.robot.imu.mount_rpy_deg:
            yield ("imu.mount_rpy_deg", self.imu.mount_rpy_deg,
                   f"differs from the robot's imu.mount_rpy_deg = {list(self.robot.imu.mount_rpy_deg)}")

    def _tail_invariants(self) -> Iterator[tuple[str, Any, str]]:
        tail, ak, diff = self.robot.tail, self.tail_motors, self.differential
        motor_torque = np.abs(diff.matrix.T) @ np.array(tail.torque_limit)
        if motor_torque.max() > ak.torque_limit * (1 + 1e-9):
            yield ("robot.tail.torque_limit", tail.torque_limit,
                   f"needs {motor_torque.max():g} N m per motor through the differential, "
                   f"above tail_motors.torque_limit = {ak.torque_limit:g}")
        joint_max = np.array([max(map(abs, tail.pitch_range)), max(map(abs, tail.yaw_range))])
        offsets = np.array([abs(m.zero_offset) for m in ak.motors])
        motor_angle = np.abs(diff.inverse) @ joint_max + offsets
        if motor_angle.max() >= ak.mit_ranges.p_max:
            yield ("robot.tail.pitch_range_deg", tail.pitch_range_deg,
                   f"with yaw_range_deg needs motor angles up to {motor_angle.max():.3g} rad, beyond "
                   f"tail_motors.mit_ranges.p_max = {ak.mit_ranges.p_max:g} (the position field would wrap)")

    def _hold_invariants(self) -> Iterator[tuple[str, Any, str]]:
        # The motors see the joint gain times diag(G^T G) (onboard.control.tracker); beyond the
        # MIT range the encoder would clamp it, a silently softer hold.
        spread = float(np.diag(self.differential.matrix.T @ self.differential.matrix).max())
        ranges, gains = self.tail_motors.mit_ranges, self.phases.hold_gains
        for name, limit, unit in (("kp", ranges.kp_max, "N m/rad"), ("kd", ranges.kd_max, "N m s/rad")):
            motor = getattr(gains, name) * spread
            if motor > limit * (1 + 1e-9):
                yield (f"phases.hold_gains.{name}", getattr(gains, name),
                       f"needs {motor:g} {unit} per motor through the differential, "
                       f"above tail_motors.mit_ranges.{name}_max = {limit:g}")
