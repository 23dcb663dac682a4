"""Device emulators that speak each device's real wire protocol (see the harness design).

Every emulator is a SimDevice for the lockstep / real-time drivers of
sim_harness.virtual_loop: `actuate(plant)` before the physics step, `sense(t, plant)` after it.
Byte devices expose `receive(bytes)` and a `send` callback (set by the link they are attached
to); CAN devices expose `on_frame(msg)` and an `emit` callback (set by the bus).

`EmulatorSet.from_config(cfg)` builds the whole robot's set from an OnboardConfig, and
`lockstep_transports()` wires it to SimByteLink / SimCanBus + the real CanTransport, ready to
be handed to onboard.app.daemon.Transports; `realtime_ports(set)` serves it on pseudo-terminals
for a daemon in its own process (real-time HIL).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sim_harness.emulators.ak60_emu import Ak60Emulator, AkMotorParams, TailMotorsEmulator
from sim_harness.emulators.a1_legs_emu import A1LegsEmulator, LegImperfections
from sim_harness.emulators.lpms_emu import (ImuReading, LpmsEmulator, LpmsFactory,
                                            LpmsImperfections, resting_reading)
from sim_harness.emulators.vesc_emu import VescEmulator, VescParams
from sim_harness.sim_transports import SimByteLink, SimCanBus, SimDatagramLink, sim_can_transport
from sim_harness.slcan_pty import SlcanPty

__all__ = [
    "Ak60Emulator", "AkMotorParams", "TailMotorsEmulator", "A1LegsEmulator", "LegImperfections", "ImuReading",
    "LpmsEmulator", "LpmsFactory", "LpmsImperfections", "resting_reading", "VescEmulator",
    "VescParams", "EmulatorSet", "LockstepWiring", "RealtimeWiring", "realtime_ports",
]


@dataclass
class LockstepWiring:
    """The lockstep transports of one EmulatorSet (fields match onboard.app.daemon.Transports)."""

    imu: Any                      # SimByteLink
    can: Any                      # CanTransport on a SimCanBus
    vesc_uart: Any | None         # SimByteLink when vesc.transport == uart
    bus: Any                      # the SimCanBus (traffic, fault injection)
    legs: Any | None = None       # SimDatagramLink to the A1 leg emulator

    def daemon_transports(self) -> Any:
        """The daemon's Transports on these links (onboard.app.devices.Transports)."""
        from onboard.app.devices import Transports
        return Transports(self.imu, self.can, self.vesc_uart, self.legs)

    def digest(self) -> str:
        """One hash over all recorded traffic (determinism checks)."""
        parts = [self.imu.traffic, self.bus.traffic,
                 None if self.vesc_uart is None else self.vesc_uart.traffic,
                 None if self.legs is None else self.legs.traffic]
        return hashlib.sha256("|".join(p.digest() for p in parts if p is not None)
                              .encode()).hexdigest()


@dataclass
class EmulatorSet:
    """Every emulated device of the tailed robot, in the order the drivers call them."""

    lpms: LpmsEmulator
    tail: TailMotorsEmulator
    vesc: VescEmulator | None
    legs: A1LegsEmulator | None
    vesc_uart: bool = False
    extra: list[Any] = field(default_factory=list)

    @classmethod
    def from_config(cls, cfg: Any, *, lpms_factory: LpmsFactory | None = None,
                    imperfections: LpmsImperfections | None = None,
                    ak_params: tuple[AkMotorParams, AkMotorParams] | None = None,
                    vesc_params: VescParams | None = None, with_length: bool = True,
                    clock: Callable[[], float] | None = None,
                    leg_imperfections: LegImperfections | None = None) -> "EmulatorSet":
        """From an OnboardConfig. The LPMS powers up with factory settings (so the daemon's
        start-up really configures it) unless `lpms_factory` says otherwise; its sensor id and
        line baud follow the config."""
        factory = lpms_factory or LpmsFactory(sensor_id=cfg.imu.sensor_id, baud=cfg.imu.baud)
        legs = cfg.robot.legs
        return cls(
            lpms=LpmsEmulator(factory, imperfections or LpmsImperfections()),
            tail=TailMotorsEmulator.from_config(cfg.tail_motors, cfg.differential, ak_params,
                                                clock=clock),
            vesc=VescEmulator(cfg.vesc, vesc_params or VescParams(), clock=clock) if with_length else None,
            legs=None if legs is None else A1LegsEmulator(cfg.leg_link, legs.torque_limit, leg_imperfections,
                                                          clock=clock),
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
        legs_link = None
        if self.legs is not None:
            link = self.legs.link
            legs_link = SimDatagramLink(f"sim:udp {link.robot_ip}:{link.robot_port}",
                                        latency_s=self.legs.imp.latency_s, record=record)
            legs_link.attach(self.legs)
        return LockstepWiring(imu, sim_can_transport(bus, clock=clock), vesc_link, bus, legs_link)


@dataclass
class RealtimeWiring:
    """The emulators served on pseudo-terminals for a daemon in its own process.

    `overrides` are the OnboardConfig keys to point the production config at them
    (onboard.config.with_overrides takes them as they are)."""

    lpms: Any                     # sim_harness.lpms_pty.LpmsPty
    can: Any                      # sim_harness.slcan_pty.SlcanPty
    vesc_uart: Any | None         # sim_harness.lpms_pty.PtyByteLink
    legs: Any | None = None       # sim_harness.udp_peer.UdpPeer (the A1 leg board on the loopback)

    @property
    def overrides(self) -> dict[str, Any]:
        out: dict[str, Any] = {"imu.port": self.lpms.slave_path, "can.interface": "slcan",
                               "can.channel": self.can.slave_path}
        if self.vesc_uart is not None:
            out["vesc.uart_port"] = self.vesc_uart.slave_path
        if self.legs is not None:
            out.update({"leg_link.robot_ip": self.legs.host, "leg_link.robot_port": self.legs.port,
                        "leg_link.local_ip": "127.0.0.1", "leg_link.local_port": 0})
        return out

    def _ports(self) -> tuple[Any, ...]:
        return tuple(p for p in (self.lpms, self.can, self.vesc_uart, self.legs) if p is not None)

    def start(self) -> None:
        """Serve in the running loop (drive the emulators with virtual_loop.run_realtime)."""
        for port in self._ports():
            port.start()

    def close(self) -> None:
        for port in self._ports():
            port.close()


def realtime_ports(emulators: EmulatorSet, *, can_bitrate: int = 1_000_000, legs_port: int = 0) -> RealtimeWiring:
    """Put every emulator of the set on its own pty (LPMS, SLCAN adapter, VESC UART if used) and
    the A1 legs on a loopback UDP port (`legs_port`; 0: a free one)."""
    # Not at the top: lpms_pty imports this package's lpms_emu, a cycle at import time.
    from sim_harness.lpms_pty import LpmsPty, PtyByteLink

    lpms = LpmsPty(emulators.lpms)
    adapter = SlcanPty(required_bitrate=can_bitrate)
    emulators.tail.attach(adapter)
    vesc_link = None
    if emulators.vesc is not None:
        if emulators.vesc_uart:
            vesc_link = PtyByteLink(emulators.vesc)
        else:
            adapter.attach(emulators.vesc)
    legs = None
    if emulators.legs is not None:
        from sim_harness.udp_peer import UdpPeer
        legs = UdpPeer(emulators.legs, legs_port, latency_s=emulators.legs.imp.latency_s)
    return RealtimeWiring(lpms, adapter, vesc_link, legs)
