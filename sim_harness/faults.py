"""Faults injected into a simulated drop (Scenario.faults), each at the device or wire where it
happens on the robot, so the daemon meets it through its own drivers:

  ImuDropout        the LPMS stops streaming for a while (a loose connector, a brown-out)
  CanFrameLoss      every frame on the bus, both directions, is lost with a probability
  MotorSilent       one AK60-6 stops answering (its driver hangs; it still hears the bus)
  RetractStall      the worm drive's force limit drops below the tail's centrifugal load
  SerialCorruption  bytes of LPMS packets are flipped on the UART
  BusOff            the Pi's CAN controller goes bus-off and restarts after restart_s
(A bad library file is not a device fault: see tests/test_faults.py, which writes one.)

A fault has three hooks the drop calls: `install(world, cfg)` before the daemon starts,
`on_release(monitor, t)` when the rig opens, `on_step(monitor, t)` after every physics step.
Times are seconds after the release unless named. Random choices use the fault's own seed.
"""
from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass, field
from typing import Any, Callable


class Fault:
    """No-op hooks; subclasses override what they need."""

    def install(self, world: Any, cfg: Any) -> None:
        pass

    def on_release(self, monitor: Any, t: float) -> None:
        pass

    def on_step(self, monitor: Any, t: float) -> None:
        pass


@dataclass
class ImuDropout(Fault):
    after_s: float = 0.15
    duration_s: float = 0.1
    _start: float | None = field(default=None, init=False)

    def on_release(self, monitor: Any, t: float) -> None:
        self._start = t + self.after_s

    def on_step(self, monitor: Any, t: float) -> None:
        if self._start is None:
            return
        lpms = monitor.world.emulators.lpms
        silent = self._start <= t < self._start + self.duration_s
        if lpms.imp.silent != silent:
            lpms.imp = dataclasses.replace(lpms.imp, silent=silent)


@dataclass
class CanFrameLoss(Fault):
    """Frames lost on the wire: to the host (receive path) and to the devices (send path).

    Each receiver draws for each arbitration id from a stream of its own, seeded by (seed,
    receiver, id): whether the n-th frame with an id reaches a receiver does not depend on how
    many frames other ids carried, so a change in one device's traffic (the VESC's set-point
    cadence, say) leaves the losses of the others where they were.
    """

    probability: float = 0.05
    seed: int = 0
    lost_to_host: int = 0
    lost_to_devices: int = 0
    frames: int = 0

    def install(self, world: Any, cfg: Any) -> None:
        wiring = world.wiring
        deliver = wiring.can.dispatch
        host = self._streams("host")

        def to_host(frame: Any) -> None:
            self.frames += 1
            if host(frame).random() < self.probability:
                self.lost_to_host += 1
                return
            deliver(frame)

        wiring.bus.connect(to_host)
        emus = world.emulators
        nodes = [(f"motor{i}", m) for i, m in enumerate(emus.tail.motors)]
        if emus.vesc is not None:
            nodes.append(("vesc", emus.vesc))
        for name, node in nodes:
            node.on_frame = self._lossy(node.on_frame, self._streams(name))

    def _streams(self, receiver: str) -> Callable[[Any], random.Random]:
        """The receiver's stream for a frame's (extended, arbitration id), made on first use."""
        streams: dict[tuple[bool, int], random.Random] = {}

        def stream(frame: Any) -> random.Random:
            key = (bool(frame.is_extended_id), int(frame.arbitration_id))
            rng = streams.get(key)
            if rng is None:
                rng = streams[key] = random.Random(f"{self.seed}/{receiver}/{int(key[0])}/{key[1]:x}")
            return rng
        return stream

    def _lossy(self, on_frame: Any, stream: Callable[[Any], random.Random]) -> Any:
        def receive(msg: Any) -> None:
            self.frames += 1
            if stream(msg).random() < self.probability:
                self.lost_to_devices += 1
                return
            on_frame(msg)
        return receive


@dataclass
class MotorSilent(Fault):
    motor: int = 0
    after_s: float = 0.1
    _at: float | None = field(default=None, init=False)

    def on_release(self, monitor: Any, t: float) -> None:
        self._at = t + self.after_s

    def on_step(self, monitor: Any, t: float) -> None:
        if self._at is not None and t >= self._at:
            monitor.world.emulators.tail.motors[self.motor].answering = False


@dataclass
class RetractStall(Fault):
    """From the release on, the drive can push only `force_limit_n`: the first retraction
    against the swinging tail's outward load stalls (the paper saw this happen)."""

    force_limit_n: float = 3.0

    def on_release(self, monitor: Any, t: float) -> None:
        vesc = monitor.world.emulators.vesc
        vesc.params = dataclasses.replace(vesc.params, force_limit_n=self.force_limit_n)


@dataclass
class SerialCorruption(Fault):
    """A fraction of LPMS packets get one byte flipped on the UART, from start-up on."""

    packet_probability: float = 0.05

    def install(self, world: Any, cfg: Any) -> None:
        lpms = world.emulators.lpms
        lpms.imp = dataclasses.replace(lpms.imp, corrupt_prob=self.packet_probability)


CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x040, 0x100    # linux/can/error.h error classes


@dataclass
class BusOff(Fault):
    """The host's CAN controller goes bus-off `after_s` after the release: the kernel reports an
    error frame (class bus-off), sends fail and nothing is received; `restart_s` later the
    controller restarts (systemd/80-tailright-can0.network: RestartSec=100ms; None: never),
    reported by an error frame (class restarted), and traffic resumes. The devices hear nothing
    meanwhile, so their own timeouts act. What the motors were commanded from the bus-off on is
    kept in `commands` (t, per motor: kp, kd, t_ff) for the test to read."""

    after_s: float = 0.15
    restart_s: float | None = 0.1
    record_s: float = 0.3
    commands: list[tuple[float, tuple[tuple[float, float, float], ...]]] = field(default_factory=list)
    _start: float | None = field(default=None, init=False)
    _off: bool = field(default=False, init=False)
    restarted_at: float | None = field(default=None, init=False)

    def install(self, world: Any, cfg: Any) -> None:
        bus = world.wiring.bus
        deliver = world.wiring.can.dispatch

        def to_host(frame: Any) -> None:
            if self._off and not frame.is_error_frame:
                return           # a bus-off controller receives nothing
            deliver(frame)

        bus.connect(to_host)

    def on_release(self, monitor: Any, t: float) -> None:
        self._start = t + self.after_s

    def on_step(self, monitor: Any, t: float) -> None:
        if self._start is None or t < self._start:
            return
        bus = monitor.world.wiring.bus
        if not self._off and self.restarted_at is None:
            self._off = bus.refuse_sends = True
            bus.inject(_error_frame(CAN_ERR_BUSOFF))
        elif self._off and self.restart_s is not None and t >= self._start + self.restart_s:
            self._off = bus.refuse_sends = False
            self.restarted_at = t
            bus.inject(_error_frame(CAN_ERR_RESTARTED))
        if t <= self._start + self.record_s:
            motors = monitor.world.emulators.tail.motors
            self.commands.append((t, tuple((m.command.kp, m.command.kd, m.command.t_ff) for m in motors)))


def _error_frame(error_class: int) -> Any:
    import can
    return can.Message(arbitration_id=error_class, is_error_frame=True, data=bytes(8))


__all__ = ["Fault", "ImuDropout", "CanFrameLoss", "MotorSilent", "RetractStall", "SerialCorruption", "BusOff"]
