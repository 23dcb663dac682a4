"""The daemon's devices: bring-up in order, homing of the tail length, re-enabling, shutdown.

The tail length controller (control.length) lives here beside the VESC it commands: start-up
homing steps it before the tick runs, the tick's write step (app.outputs) steps it afterwards,
so there is one law, one stall detector and one homing state whoever drives the length.

Each start-up problem is logged with what it usually means; a device that does not answer
leaves the daemon running with arming refused (its pre-arm check fails), except the IMU,
without which nothing can be checked (DaemonError).
"""
from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from onboard.app.counters import DaemonCounters
from onboard.control.length import LengthController
from onboard.drivers.ak60.device import Ak60Device
from onboard.drivers.lpms.device import LpmsDevice, LpmsDeviceError
from onboard.drivers.vesc.comm import AppTimeout
from onboard.drivers.vesc.device import VescDevice
from onboard.transports.base import ByteTransport
from onboard.transports.can import CanTransport

if TYPE_CHECKING:
    from onboard.config import OnboardConfig

log = logging.getLogger("tailrightd")

MOTOR_ENABLE_TIMEOUT_S = 0.1
VESC_FIRST_STATUS_S = 1.0
VESC_APPCONF_TIMEOUT_S = 0.2
VESC_APPCONF_ATTEMPTS = 5
REENABLE_PERIOD_S = 1.0      # a silent motor (power cycled: rest mode) is re-enabled in IDLE this often


class DaemonError(RuntimeError):
    """Start-up failed; the message names the device and what it usually means."""


@dataclass
class Transports:
    """The byte streams and the bus the devices sit on (production or harness backends)."""

    imu: ByteTransport
    can: CanTransport
    vesc_uart: Any = None      # ByteTransport when vesc.transport == uart


class Devices:
    """The IMU, the two tail motors and the length drive on their transports."""

    def __init__(self, cfg: OnboardConfig, clock: Callable[[], float], transports: Transports,
                 on_sample: Callable[[Any], None]) -> None:
        self.cfg = cfg
        self.clock = clock
        self.transports = transports
        self.imu = LpmsDevice(cfg.imu, clock, transport=transports.imu, on_sample=on_sample)
        self.motors = tuple(Ak60Device(transports.can, m, cfg.tail_motors, clock=clock)
                            for m in cfg.tail_motors.motors)
        uart = cfg.vesc.transport == "uart"
        self.vesc = VescDevice(cfg.vesc, clock=clock, can_transport=None if uart else transports.can,
                               serial=transports.vesc_uart if uart else None,
                               status_timeout_s=cfg.timeouts.vesc_reply_s)
        self.length_control = LengthController.from_config(
            cfg.vesc, cfg.robot.tail.length_range, status_timeout_s=cfg.timeouts.vesc_reply_s)
        self._last_reenable = -math.inf
        self._bus_off_events = 0
        self.vesc_timeout_problem = "VESC command timeout not read yet"   # "" once verified
        self.vesc_timeout: AppTimeout | None = None                        # as read (None: no answer yet)

    # ---------------------------------------------------------------- start-up -----------
    async def start(self) -> None:
        can_transport = self.transports.can
        if can_transport.on_event is None:
            can_transport.on_event = lambda text, exc: log.warning("CAN: %s", text)
        await can_transport.start()
        if self.cfg.vesc.transport == "uart":
            if self.transports.vesc_uart is not None:
                await self.transports.vesc_uart.open()
            await self.vesc.start()
        try:
            report = await self.imu.start()
        except (LpmsDeviceError, OSError, ValueError) as exc:
            raise DaemonError(f"IMU start-up failed: {exc}") from exc
        for warning in report.warnings:
            log.warning("IMU: %s", warning)
        log.info("IMU %s (%s) streaming at %.1f Hz", report.model, report.firmware, report.measured_rate_hz)
        for motor in self.motors:
            if await motor.enable(MOTOR_ENABLE_TIMEOUT_S):
                log.info("motor %s (CAN id %d) in motor mode", motor.name, motor.can_id)
            else:
                log.warning("motor %s (CAN id %d) did not answer ENTER_MOTOR_MODE within %.2f s: "
                            "check its power and the CAN wiring; arming stays refused until it answers",
                            motor.name, motor.can_id, MOTOR_ENABLE_TIMEOUT_S)
        await self._start_vesc()

    async def _start_vesc(self) -> None:
        self.vesc.release()   # a defined set point (zero current) that the keep-alive repeats
        loop = asyncio.get_running_loop()
        end = loop.time() + VESC_FIRST_STATUS_S
        while self.vesc.telemetry.t_tacho is None and loop.time() < end:
            self.vesc.tick(self.clock())
            await asyncio.sleep(0.01)
        if self.vesc.telemetry.t_tacho is None:
            log.warning("VESC (%s, id %d) sent no tachometer within %.1f s: enable its CAN status 1, 4 "
                        "and 5 messages (or check the UART); arming stays refused until it answers",
                        self.cfg.vesc.transport, self.cfg.vesc.can_id, VESC_FIRST_STATUS_S)
            return
        await self.check_vesc_timeout()
        if await self.home_length():
            log.info("VESC answering; tail homed on its retracted stop, length referenced at %.3f m",
                     self.vesc.length)
        else:
            log.warning("tail length not homed: no stall on the retracted stop within %.1f s at %.2f m/s "
                        "(check the drive and vesc.stall_*); arming stays refused (length unknown)",
                        self.cfg.vesc.homing_timeout_s, self.cfg.vesc.homing_speed)

    async def check_vesc_timeout(self) -> str:
        """Read the VESC's App Settings timeout (no writes) and keep why it is not safe ("" if it
        is): what stops the length drive when the Pi stops commanding it."""
        vc = self.cfg.vesc
        got = self.vesc_timeout = await self.vesc.app_timeout(VESC_APPCONF_TIMEOUT_S, VESC_APPCONF_ATTEMPTS)
        bound_ms, keepalive_ms = vc.command_timeout_s * 1000.0, vc.keepalive_period_s * 1000.0
        if got is None:
            problem = (f"VESC did not answer COMM_GET_APPCONF ({VESC_APPCONF_ATTEMPTS} requests, "
                       f"{VESC_APPCONF_TIMEOUT_S} s each): its command timeout is unknown")
        elif got.timeout_ms == 0:
            problem = "VESC App Settings timeout is 0 (off): a stopped Pi would leave the drive running"
        elif got.timeout_ms > bound_ms:
            problem = (f"VESC App Settings timeout {got.timeout_ms} ms is longer than vesc.command_timeout_s "
                       f"= {bound_ms:g} ms")
        elif got.timeout_ms <= keepalive_ms:
            problem = (f"VESC App Settings timeout {got.timeout_ms} ms is not longer than the keep-alive "
                       f"period vesc.keepalive_period_s = {keepalive_ms:g} ms")
        else:
            problem = ""
        if problem:
            log.warning("%s; arming refused (vesc_timeout_set): set App Settings > General > Timeout to "
                        "%g..%g ms in VESC Tool", problem, keepalive_ms, bound_ms)
        else:
            log.info("VESC command timeout %d ms (brake current %.1f A on expiry): verified", got.timeout_ms,
                     got.brake_current)
        self.vesc_timeout_problem = problem
        return problem

    async def home_length(self) -> bool:
        """Retract onto the end stop and reference the length there: the tachometer is relative
        and the self-locking worm keeps whatever length the tail had when power went off (a
        restart mid-drop, a hand-pulled tail), so 'retracted at power-up' cannot be assumed.
        Start-up only (the tick is not running yet): steps the length controller every 5 ms
        until homing ends, so READY means the length is known (or homing gave up)."""
        vesc, ctl = self.vesc, self.length_control
        ctl.home()
        while True:
            setpoint = ctl.update(self.clock(), vesc.telemetry)
            if setpoint is not None:
                vesc.send(setpoint)
            if not ctl.homing_running:
                return ctl.homed
            await asyncio.sleep(0.005)
            vesc.tick(self.clock())

    # ---------------------------------------------------------------- while running ------
    def bus_off(self) -> bool:
        """Bus-off now, or an episode since the last call (the transport clears its flag as soon
        as a frame gets through again, which can be before the tick looks)."""
        can_transport = self.transports.can
        events = can_transport.counters.bus_off_events
        if events != self._bus_off_events:
            self._bus_off_events = events
            return True
        return can_transport.bus_off

    def reenable_silent_motors(self, now: float, silent_after_s: float, counters: DaemonCounters) -> None:
        """Re-enable motors silent for `silent_after_s` (power cycled into rest mode), at most
        once per REENABLE_PERIOD_S; the caller does it in IDLE only."""
        if now - self._last_reenable < REENABLE_PERIOD_S:
            return
        silent = [m for m in self.motors if now - (m.state.t if m.state else -math.inf) > silent_after_s]
        if not silent:
            return
        self._last_reenable = now
        loop = asyncio.get_running_loop()
        for m in silent:
            counters.reenables += 1
            loop.create_task(m.enable(MOTOR_ENABLE_TIMEOUT_S))

    # ---------------------------------------------------------------- shutdown -----------
    async def shutdown(self) -> None:
        """Tail limp (zero command, then EXIT_MOTOR_MODE), VESC at zero current, ports closed."""
        for motor in self.motors:
            try:
                await motor.disable(MOTOR_ENABLE_TIMEOUT_S)
            except Exception as exc:  # noqa: BLE001 - every device still gets its stop
                log.warning("motor %s: disable failed: %r", motor.name, exc)
        try:
            self.vesc.release()
            self.vesc.close()
        except Exception as exc:  # noqa: BLE001
            log.warning("VESC: release failed: %r", exc)
        try:
            await self.imu.stop()
        except Exception as exc:  # noqa: BLE001
            log.warning("IMU: stop failed: %r", exc)
        if self.transports.vesc_uart is not None:
            self.transports.vesc_uart.close()
        self.transports.can.close()
