"""The daemon's sections (onboard.yaml) and OnboardConfig, which holds them with the robot and devices.

onboard.yaml with everything it references gives `OnboardConfig`: bus, loop rates, detectors,
phases, timeouts, paths, link, plus the robot (robot.py) and device (devices.py) sections.
Its `_invariants` hold the rules that span files (rates against the IMU stream, the shared CAN
bitrate, torques and gains through the differential).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.config.devices import A1LinkConfig, AkConfig, DifferentialConfig, LpmsConfig, VescConfig
from onboard.config.robot import RobotConfig
from onboard.config.schema import Section, spec

__all__ = [
    "CAN_BITRATES", "AK_CAN_BITRATE",
    "CanConfig", "LoopsConfig", "DetectorConfig", "HoldGainsConfig", "PhasesConfig", "TimeoutsConfig", "PathsConfig",
    "LinkConfig", "OnboardConfig",
]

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
    """Release (free fall: |a| well below 1 g) and touch-down (a spike above 1 g; with the legs,
    fused with foot force and calf flexion) detection."""

    release_accel_g: float = spec(gt=0, lt=1)
    release_samples: int = spec(ge=1)
    touchdown_accel_g: float = spec(gt=1)
    touchdown_samples: int = spec(ge=1)
    touchdown_min_flight_s: float = spec(ge=0)
    # with a leg link, touch-down is two cues of three (accel, foot force, calf flexion) within the window
    touchdown_foot_force: float = spec(gt=0)       # raw foot-force counts (leg_link.foot_force_per_newton)
    touchdown_flex_rate: float = spec(gt=0)        # rad/s of calf flexion
    touchdown_window_s: float = spec(gt=0, le=0.05)
    touchdown_accel_alone_g: float = spec(gt=1)    # a spike this large counts alone (contact not on the feet)

    def _invariants(self) -> Iterator[tuple[str, Any, str]]:
        if self.touchdown_accel_alone_g < self.touchdown_accel_g:
            yield ("touchdown_accel_alone_g", self.touchdown_accel_alone_g,
                   f"below touchdown_accel_g = {self.touchdown_accel_g:g} (allowed: >= it)")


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
    park_gains: HoldGainsConfig = spec()         # STANCE: the tail parked where the retraction left it
    park_margin_deg: float = spec(ge=0, le=45)   # the park pose stays this far inside the range and the cone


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
    leg_link: A1LinkConfig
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
        yield from self._leg_invariants()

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
        ranges = self.tail_motors.mit_ranges
        for key in ("hold_gains", "park_gains"):
            gains = getattr(self.phases, key)
            for name, limit, unit in (("kp", ranges.kp_max, "N m/rad"), ("kd", ranges.kd_max, "N m s/rad")):
                motor = getattr(gains, name) * spread
                if motor > limit * (1 + 1e-9):
                    yield (f"phases.{key}.{name}", getattr(gains, name),
                           f"needs {motor:g} {unit} per motor through the differential, "
                           f"above tail_motors.mit_ranges.{name}_max = {limit:g}")

    def _leg_invariants(self) -> Iterator[tuple[str, Any, str]]:
        link, legs = self.leg_link, self.robot.legs
        if legs is not None and link.torque_limit > legs.torque_limit:
            yield ("leg_link.torque_limit", link.torque_limit,
                   f"above the robot's legs.torque_limit = {legs.torque_limit:g} N m")
