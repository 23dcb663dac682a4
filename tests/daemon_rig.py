"""A bench for the whole daemon in one test process: real transports, small device responders.

The LPMS responder (tests/test_lpms_device.py) sits on the master side of a pseudo-terminal
that the daemon opens with pyserial, as on the robot; the AK60-6 and VESC responders
(tests/test_can_devices.py) sit on a python-can virtual bus next to the daemon's CanTransport.
What the responders add here: an IMU whose attitude and specific force the test sets (level
at 1 g, free fall, touch-down spike), a VESC whose status frames flow on their own, and a
notify socket that records what the daemon tells systemd.
"""
from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from onboard.drivers.lpms.lpbus import _encode
from onboard.drivers.lpms.packets import PacketLayout, encode_packet
from onboard.transports.can import CanTransport
from onboard.config import load_onboard, with_overrides
from onboard.app.daemon import Daemon, Transports
from onboard.app.sd_notify import SdNotifier
from onboard.transports.serial import SerialTransport
from onboard.plans.records import Library, Plan
from onboard.plans.tlib import write_library
from tests.plan_builders import make_plan
from tests.test_can_devices import AkSim, VescSim, channel
from tests.test_lpms_device import Pty, Responder

RATE_HZ = 100   # 2 cores shared by many tests: the loops run at 100 Hz here, 500 Hz on the robot

# Applied in this order (each step is validated): the loops slow down before the IMU does.
TEST_OVERRIDES = {
    "loops.control_hz": RATE_HZ, "loops.telemetry_hz": 50, "loops.health_hz": 10,
    "link.telemetry_hz": 10,
    "imu.stream_rate_hz": RATE_HZ, "imu.rate_tolerance": 0.2, "imu.startup_timeout_s": 2.0,
    # Real time on a shared 2-core machine: the in-test responders are Python threads that a loaded
    # scheduler can hold for tens of ms, so the silence limits leave room for that (the faults
    # are still what they test: a device that stops answering for good).
    "timeouts.imu_silence_s": 0.4, "timeouts.motor_reply_s": 0.4, "timeouts.vesc_reply_s": 0.6,
    "phases.stance_time_s": 0.3,
}


def make_config(imu_port: str, can_channel: str, tmp: Path, **extra: Any) -> Any:
    values = {"imu.port": imu_port, "can.interface": "virtual", "can.channel": can_channel,
              "paths.library": str(tmp / "active.tlib"), "paths.library_dir": str(tmp),
              "paths.log_dir": str(tmp / "logs"), "paths.param_file": str(tmp / "params.yaml")}
    values.update(TEST_OVERRIDES)
    values.update(extra)
    return with_overrides(load_onboard(), values)


def default_plans(tail: str = "2dof") -> tuple[Plan, Plan]:
    return make_plan("tilted", tail, ypr=(0.0, 0.4, 0.5)), make_plan("level", tail, ypr=(0.0, 0.0, 0.0))


def write_test_library(cfg: Any, path: Path, tail: str = "2dof", plans: tuple[Plan, ...] | None = None) -> Library:
    plans = default_plans(tail) if plans is None else plans
    lib = Library(plans=plans, robot_name=cfg.robot.name, robot_hash=cfg.robot.hash(),
                  created_utc="2026-01-01T00:00:00Z", tool_version="test")
    write_library(path, lib, robot=cfg.robot)
    return lib


class ImuSim(Responder):
    """LPMS responder whose attitude and specific force the test sets."""

    def __init__(self, fd: int, **kw: Any) -> None:
        super().__init__(fd, **kw)
        self.acc_g = (0.0, 0.0, 1.0)            # at rest: +1 g up in the body frame
        self.quat_wxyz = (1.0, 0.0, 0.0, 0.0)   # level

    def _packet(self) -> bytes:
        s = self.state
        layout = PacketLayout(s.mask, s.precision, s.unit)
        zero = (0.0, 0.0, 0.0)
        values = {"acc_raw": self.acc_g, "acc_calibrated": self.acc_g, "gyro_raw": zero,
                  "gyro_bias_calibrated": zero, "gyro_align_calibrated": zero, "angular_velocity": zero,
                  "quaternion": self.quat_wxyz, "euler": zero, "linear_acc": zero, "temperature": (30.0,)}
        return _encode(self.sensor_id, 9, encode_packet(layout, self.timestamp, values))


class VescStepper:
    """Steps the VESC responder in real time so its status frames arrive at `hz` on their own."""

    def __init__(self, sim: VescSim, hz: float = 100.0) -> None:
        self.sim = sim
        self.period = 1.0 / hz
        self.paused = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="vesc-sim")
        self._thread.start()

    def _run(self) -> None:
        t = time.monotonic()
        while not self._stop.is_set():
            t += self.period
            self._stop.wait(max(0.0, t - time.monotonic()))
            if not self.paused:
                try:
                    self.sim.step(self.period)
                except can.CanError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


class NotifySocket:
    """A datagram socket playing systemd's notify socket; keeps every message with its time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setblocking(False)
        self.messages: list[tuple[float, str]] = []

    def poll(self) -> list[tuple[float, str]]:
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return self.messages
            self.messages.append((time.monotonic(), data.decode()))

    def times(self, text: str) -> list[float]:
        return [t for t, m in self.poll() if text in m.split("\n")]

    def close(self) -> None:
        self.sock.close()


@dataclass
class Rig:
    """Everything one daemon test needs; `await rig.start()` returns once the daemon is READY."""

    tmp: Path
    library: bool = True
    log_sink: Any = None
    cfg_extra: dict[str, Any] = field(default_factory=dict)
    vesc_app_timeout_ms: int | None = 1000     # the VESC's App Settings timeout (None: not answered)

    def __post_init__(self) -> None:
        self.pty = Pty()
        self.ch = channel()
        self.cfg = make_config(self.pty.path, self.ch, self.tmp, **self.cfg_extra)
        if self.library:
            write_test_library(self.cfg, Path(self.cfg.paths.library))
        self.notify = NotifySocket(self.tmp / "notify")
        self.imu = ImuSim(self.pty.master)
        self.motors = [AkSim(self.ch, 1), AkSim(self.ch, 2)]
        self.vesc_sim = VescSim(self.ch, self.cfg.vesc.can_id)
        self.vesc_sim.app_timeout_ms = self.vesc_app_timeout_ms
        self.vesc = VescStepper(self.vesc_sim)
        self.daemon: Daemon | None = None
        self._run_task: asyncio.Task[None] | None = None
        self._poll_task: asyncio.Task[None] | None = None

    async def start(self) -> Daemon:
        self.imu.start()
        transports = Transports(imu=SerialTransport(self.cfg.imu.port, self.cfg.imu.baud),
                                can=CanTransport.from_config(self.cfg.can, clock=time.monotonic))
        self.daemon = Daemon(self.cfg, clock=time.monotonic, transports=transports,
                             notifier=SdNotifier(str(self.notify.path)), log_sink=self.log_sink)
        loop = asyncio.get_running_loop()
        self._poll_task = loop.create_task(self._poll_notify())
        self._run_task = loop.create_task(self.daemon.run())
        await until(lambda: self.daemon.ready or self._run_task.done(), 15.0)
        if self._run_task.done():
            self._run_task.result()   # raises the start-up error
        return self.daemon

    async def _poll_notify(self) -> None:
        # A Unix datagram queue holds ~10 messages: read them as they come, like systemd does.
        while True:
            self.notify.poll()
            await asyncio.sleep(0.005)

    async def stop(self) -> None:
        try:
            if self.daemon is not None and self._run_task is not None:
                self.daemon.stop()
                await asyncio.wait_for(self._run_task, 5.0)
        finally:
            if self._poll_task is not None:
                self._poll_task.cancel()
            self.notify.poll()

    def close(self) -> None:
        self.imu.stop()
        self.vesc.close()
        for sim in (*self.motors, self.vesc_sim):
            sim.close()
        self.notify.close()
        self.pty.close()

    async def prepared(self, timeout: float = 5.0) -> None:
        """prepare() until the pre-arm checks pass (tail held at zero and extended)."""
        d = self.daemon
        assert d is not None and d.prepare() == ""
        await until(lambda: d.status().failing_checks == (), timeout,
                    what=lambda: f"failing: {d.status().failing_checks}")


async def open_link(rig: "Rig") -> Any:
    """The daemon's real MAVLink link on rig.cfg's link.url, opened and ticking."""
    from onboard.link.mavlink import MavlinkLink
    link = MavlinkLink(rig.cfg, rig.daemon)
    await link.open()
    rig.daemon.link = link
    # (a datagram before the link's first tick is remembered at time 0 and pruned: let it tick)
    await until(lambda: link._t0 is not None)
    return link


async def until(pred, timeout: float = 5.0, what=None) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time" + (f": {what()}" if what else ""))
        await asyncio.sleep(0.01)


def run(coro, timeout: float = 50.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


async def with_rig(tmp: Path, body, **kw) -> Any:
    rig = Rig(tmp, **kw)
    try:
        await rig.start()
        return await body(rig)
    finally:
        try:
            await rig.stop()
        finally:
            rig.close()


def pitch_quat(angle: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation about y, for the LPMS responder."""
    return (math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0)


__all__ = ["Rig", "ImuSim", "NotifySocket", "make_config", "write_test_library", "until", "run", "open_link",
           "with_rig", "pitch_quat", "RATE_HZ"]


async def arm_rig(rig: Rig) -> None:
    """prepare(), then arm; returns in ARMED."""
    from onboard.core.phases import Phase
    await rig.prepared()
    assert rig.daemon.arm() == ()
    await until(lambda: rig.daemon.state.phase == Phase.ARMED, 3.0, what=lambda: rig.daemon.events)
