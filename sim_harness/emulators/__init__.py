"""Device emulators that speak each device's real wire protocol (see the harness design).

Every emulator is a SimDevice for the lockstep / real-time drivers of
sim_harness.virtual_loop: `actuate(plant)` before the physics step, `sense(t, plant)` after it.
Byte devices expose `receive(bytes)` and a `send` callback (set by the link they are attached
to); CAN devices expose `on_frame(msg)` and an `emit` callback (set by the bus).

`EmulatorSet.from_config(cfg)` builds the whole robot's set from an OnboardConfig, and
`lockstep_transports()` wires it to SimByteLink / SimCanBus + the real CanTransport, ready to
be handed to onboard.daemon.Transports.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sim_harness.emulators.ak60_emu import Ak60Emulator, AkMotorParams, TailMotorsEmulator
from sim_harness.emulators.legs_emu import LegServos
from sim_harness.emulators.lpms_emu import (ImuReading, LpmsEmulator, LpmsFactory,
                                            LpmsImperfections, resting_reading)
from sim_harness.emulators.vesc_emu import VescEmulator, VescParams

__all__ = [
    "Ak60Emulator", "AkMotorParams", "TailMotorsEmulator", "LegServos", "ImuReading",
    "LpmsEmulator", "LpmsFactory", "LpmsImperfections", "resting_reading", "VescEmulator",
    "VescParams", "EmulatorSet", "LockstepWiring",
]


@dataclass
class LockstepWiring:
    """The lockstep transports of one EmulatorSet (fields match onboard.daemon.Transports)."""

    imu: Any                      # SimByteLink
    can: Any                      # CanTransport on a SimCanBus
    vesc_uart: Any | None         # SimByteLink when vesc.transport == uart
    bus: Any                      # the SimCanBus (traffic, fault injection)

    def digest(self) -> str:
        """One hash over all recorded traffic (determinism checks)."""
        import hashlib

        parts = [self.imu.traffic, self.bus.traffic,
                 None if self.vesc_uart is None else self.vesc_uart.traffic]
        return hashlib.sha256("|".join(p.digest() for p in parts if p is not None)
                              .encode()).hexdigest()


@dataclass
class EmulatorSet:
    """Every emulated device of the tailed robot, in the order the drivers call them."""

    lpms: LpmsEmulator
    tail: TailMotorsEmulator
    vesc: VescEmulator | None
    legs: LegServos | None
    vesc_uart: bool = False
    extra: list[Any] = field(default_factory=list)

    @classmethod
    def from_config(cls, cfg: Any, *, lpms_factory: LpmsFactory | None = None,
                    imperfections: LpmsImperfections = LpmsImperfections(),
                    ak_params: tuple[AkMotorParams, AkMotorParams] | None = None,
                    vesc_params: VescParams = VescParams(), with_length: bool = True,
                    clock: Callable[[], float] | None = None) -> "EmulatorSet":
        """From an OnboardConfig. The LPMS powers up with factory settings (so the daemon's
        start-up really configures it) unless `lpms_factory` says otherwise; its sensor id and
        line baud follow the config."""
        factory = lpms_factory or LpmsFactory(sensor_id=cfg.imu.sensor_id, baud=cfg.imu.baud)
        legs = cfg.robot.legs
        return cls(
            lpms=LpmsEmulator(factory, imperfections),
            tail=TailMotorsEmulator.from_config(cfg.tail_motors, cfg.differential, ak_params,
                                                clock=clock),
            vesc=VescEmulator(cfg.vesc, vesc_params, clock=clock) if with_length else None,
            legs=LegServos.from_config(legs) if legs is not None else None,
            vesc_uart=cfg.vesc.transport == "uart",
        )

    @property
    def devices(self) -> list[Any]:
        """SimDevices for run_lockstep / run_realtime: legs, tail motors, worm drive, IMU."""
        out: list[Any] = [d for d in (self.legs, self.tail, self.vesc) if d is not None]
        return out + [self.lpms] + self.extra

    def lockstep_transports(self, clock: Callable[[], float], *, imu_port: str = "sim:imu",
                            imu_baud: int = 921600, record: bool = True,
                            max_chunk: int | None = None) -> LockstepWiring:
        """Attach every emulator to fresh lockstep transports (the CanTransport is not started:
        the daemon starts it)."""
        from sim_harness.sim_transports import SimByteLink, SimCanBus, sim_can_transport

        imu = SimByteLink(imu_port, imu_baud, record=record, max_chunk=max_chunk)
        imu.attach(self.lpms)
        bus = SimCanBus(record=record)
        self.tail.attach(bus)
        vesc_link = None
        if self.vesc is not None:
            if self.vesc_uart:
                vesc_link = SimByteLink("sim:vesc", self.vesc.cfg.uart_baud, record=record)
                vesc_link.attach(self.vesc)
            else:
                bus.attach(self.vesc)
        return LockstepWiring(imu, sim_can_transport(bus, clock=clock), vesc_link, bus)
