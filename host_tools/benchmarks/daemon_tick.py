"""CPU cost of tailrightd's control tick and its start-up time, in a scripted lockstep drop.

The REAL daemon (onboard.app.daemon.Daemon, production config: 500 Hz) runs in the harness's
virtual-time loop against the harness's device emulators (LPMS-BE1 on a SimByteLink, two
AK60-6 and the VESC on a SimCanBus, the A1 leg board on a SimDatagramLink), wrapped around a
small scripted plant instead of MuJoCo:
the robot rests tilted on a rig, the tail joints integrate the motor torques on a point-mass
inertia, the slide follows the worm nut; at `drop_at` the accelerometer reads free fall, at
touch-down a 3 g spike and the feet loaded (the legs hold their posture). So the daemon goes through its whole life, through its own code paths
and detectors: start-up handshake, prepare (hold and extend), arm, free-fall release, plan
tracking (FLIGHT, RETRACT), touch-down, stance, back to IDLE. The benchmark repeats the drop
(`DropScript.drops`: back on the rig, prepared and armed again) so that its p99 over the
tracking ticks is a stable figure, not the 3rd-worst tick of one drop.

Every control tick's CPU time is taken around `Daemon.run_tick` (thread_time_ns: the CPU cost,
not the wall time, so a busy machine's scheduler pauses do not count as tick cost), minus the
time spent in the lockstep bus's send (which runs the emulators' replies synchronously; on the
robot a send is one socketcan write); the virtual clock makes the run deterministic but says
nothing about CPU time. The anchor is the 100 us budget of a tick on this machine (a Pi 3B+ is
~8-10x slower: ~1 ms of the 2 ms period).
Start-up to READY is measured on the virtual clock: the time the daemon needs with ideal,
instantly answering devices (dominated by the LPMS rate measurement window).
"""
from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import hashlib
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

from host_tools.bench import Figure
from onboard.app.daemon import Daemon
from onboard.app.rt import configure_control_thread
from onboard.common import so3
from onboard.config import load_onboard, with_overrides
from onboard.core.phases import Phase
from onboard.drivers.vesc.can_frames import CanPacket, split_can_id
from onboard.plans.records import TAIL_DIMS, Library, Plan
from onboard.plans.tlib import write_library
from onboard.records.schema import LogRing
from sim_harness import virtual_loop
from sim_harness.emulators import EmulatorSet
from sim_harness.emulators.lpms_emu import ImuReading
from sim_harness.virtual_loop import run_lockstep

TICK_BUDGET_US = 100.0
BENCH_DROPS = 4
START_BUDGET_S = 20.0       # TimeoutStartSec of systemd/tailright.service
G = 9.81


@dataclass
class DropScript:
    """When the scripted plant lets go and lands (virtual seconds from the run's start)."""

    drop_at: float = 3.0
    fall_s: float = 0.6
    spike_s: float = 0.02
    tilt_quat_wxyz: tuple[float, float, float, float] = (0.9363, 0.2896, 0.1987, 0.0)
    drops: int = 1              # the same drop again every `every_s` (back on the rig, re-armed)
    every_s: float = 3.0

    @property
    def duration_s(self) -> float:
        """Long enough for the last drop's stance to end and the daemon to be back in IDLE."""
        return self.drop_at + (self.drops - 1) * self.every_s + 3.5


class ScriptedPlant:
    """The Plant interface the emulators use (IMU, tail joints, length slide), without physics
    of the body: what the daemon reads is scripted, what it commands moves the tail."""

    def __init__(self, script: DropScript, length_range: tuple[float, float], dt: float = 0.001,
                 tail_inertia: float = 0.3) -> None:
        self.script = script
        self.dt = dt
        self.time = 0.0
        self.length_range = length_range
        self.inertia = tail_inertia
        self.q = [0.0, 0.0]
        self.dq = [0.0, 0.0]
        self.tau = (0.0, 0.0)
        self.length = length_range[0]
        self.dlength = 0.0
        self.drive_force = 0.0       # N the drive exerts on the slide, + = extending (holding a
        #                              centrifugal load takes a negative, inward force)

    def step(self) -> None:
        for i in range(2):
            self.dq[i] += self.tau[i] / self.inertia * self.dt
            self.q[i] += self.dq[i] * self.dt
        self.time += self.dt

    def _specific_force(self) -> tuple[float, float, float]:
        s = self.script
        t = self.time - s.drop_at
        if t >= s.every_s:
            t -= min(int(t / s.every_s), s.drops - 1) * s.every_s
        if 0.0 <= t < s.fall_s:
            return (0.0, 0.0, 0.0)
        if s.fall_s <= t < s.fall_s + s.spike_s:
            return (0.0, 0.0, 3.0 * G)
        return (0.0, 0.0, G)

    def imu_reading(self) -> Any:
        w, x, y, z = self.script.tilt_quat_wxyz
        # specific force in the sensor frame: world (0, 0, f) rotated into the tilted body
        f = self._specific_force()[2]
        body = (2 * (x * z - w * y) * f, 2 * (y * z + w * x) * f, (1 - 2 * (x * x + y * y)) * f)
        return ImuReading(self.time, body, (0.0, 0.0, 0.0), self.script.tilt_quat_wxyz, (0.0, 0.0, -G))

    def tail_joint_state(self) -> tuple[float, float, float, float]:
        return self.q[0], self.q[1], self.dq[0], self.dq[1]

    def set_tail_torques(self, tau_pitch: float, tau_yaw: float) -> None:
        self.tau = (tau_pitch, tau_yaw)

    def length_state(self) -> tuple[float, float]:
        return self.length, self.dlength

    def length_force(self) -> float:
        return self.drive_force

    def set_length_drive(self, position: float, velocity: float) -> None:
        self.length, self.dlength = position, velocity

    # legs: held in the flight posture whatever the board applies; the feet carry the body
    # (30 N each at 1 g) from the first touch-down on, none while it hangs or falls
    def leg_state(self) -> tuple[np.ndarray, np.ndarray]:
        return _LEG_POSTURE, _LEG_REST

    def set_leg_torques(self, tau: Any) -> None:
        pass

    def foot_forces(self) -> np.ndarray:
        f = self._specific_force()[2]
        landed = self.time - self.script.drop_at >= self.script.fall_s
        return np.full(4, 30.0 * f / G if landed else 0.0)


_LEG_POSTURE = np.tile([0.0, 1.1, -2.2], 4)
_LEG_REST = np.zeros(12)


@dataclass
class ScenarioResult:
    tick_us: dict[str, list[float]] = field(default_factory=dict)   # phase name -> CPU us per tick
    send_us: list[float] = field(default_factory=list)              # per CAN frame, lockstep bus
    events: list[Any] = field(default_factory=list)
    ready_after_s: float = math.nan          # virtual seconds from start() to READY
    counters: dict[str, int] = field(default_factory=dict)
    final_phase: Phase = Phase.IDLE
    traffic_digest: str = ""                 # every byte and frame with its virtual time
    vesc_rpm_commands: int = 0               # SET_RPM frames the VESC received
    log_records: int = 0
    log_digest: str = ""                     # every log record the daemon wrote, in order


def scripted_drop(duration_s: float | None = None, script: DropScript = DropScript(), tail: str = "2dof",
                  library_path: Path | None = None, log_sink: Callable[[], Any] | None = None) -> ScenarioResult:
    """Run the daemon through the scripted drop(s) in lockstep; CPU time per tick by phase.
    duration_s defaults to the script's (its last drop back in IDLE); log_sink makes the sink
    (default the lockstep ring sink; anything with its drain / records / digest / close)."""
    duration_s = script.duration_s if duration_s is None else duration_s
    with tempfile.TemporaryDirectory() as tmp:
        return virtual_loop.run(_drop(Path(tmp), duration_s, script, tail, library_path, log_sink or _LockstepLogSink))


def _library(cfg: Any, path: Path, tail: str, q_wxyz: tuple[float, ...]) -> None:
    w, x, y, z = q_wxyz
    n = 200
    dims = TAIL_DIMS[tail]
    nq = 3 if tail == "3dof" else 2
    t = np.linspace(0.0, 0.5, n + 1)
    q0 = so3.quat_normalize(np.array([x, y, z, w]))
    rel = so3.quat_log(so3.quat_conj(q0))
    xs = np.zeros((n + 1, dims.nx))
    xs[:, 2] = 1.5 - 0.5 * G * t ** 2
    xs[:, 3:7] = so3.quat_mul(q0, so3.quat_exp(rel[None, :] * (t / t[-1])[:, None]))
    xs[:, 7] = 0.8 * np.sin(np.pi * t / t[-1])
    xs[:, 7 + nq + 2] = -G * t
    lo, hi = cfg.robot.tail.length_range
    length = np.full(n + 1, hi)
    if tail == "3dof":
        xs[:, 9] = hi
    rng = np.random.default_rng(0)
    us = rng.uniform(-2.0, 2.0, (n, dims.nu))
    if tail == "3dof":
        us[:, 2] = 0.0
    K = rng.normal(0.0, 0.5, (n, dims.nu, dims.ndx))
    plan = Plan(name="bench", tail=tail, init_quat=q0, height=1.5, t=t, xs=xs, us=us, K=K,
                length=length, retract_start=0.35, touchdown_time=0.6)
    write_library(path, Library(plans=(plan,), robot_name=cfg.robot.name, robot_hash=cfg.robot.hash(),
                                created_utc="2026-01-01T00:00:00Z", tool_version="bench"), robot=cfg.robot)


async def _drop(tmp: Path, duration_s: float, script: DropScript, tail: str,
                library_path: Path | None, log_sink: Callable[[], Any]) -> ScenarioResult:
    loop = asyncio.get_running_loop()
    clock = loop.clock        # type: ignore[attr-defined]
    cfg = with_overrides(load_onboard(), {
        "paths.library": str(library_path or tmp / "active.tlib"), "paths.library_dir": str(tmp),
        "paths.log_dir": str(tmp / "logs"), "paths.param_file": str(tmp / "params.yaml")})
    if library_path is None:
        _library(cfg, Path(cfg.paths.library), tail, script.tilt_quat_wxyz)
    plant = ScriptedPlant(script, cfg.robot.tail.length_range)
    emus = EmulatorSet.from_config(cfg, clock=clock)
    wiring = emus.lockstep_transports(clock, imu_port=cfg.imu.port, imu_baud=cfg.imu.baud)
    sink = log_sink()
    daemon = Daemon(cfg, clock=clock, transports=wiring.daemon_transports(), log_sink=sink, load_in_thread=False)
    result = ScenarioResult()
    _time_ticks(daemon, result, wiring.bus, wiring.legs)
    rpm_frames = _count_rpm_frames(emus.vesc)

    t_start = clock()
    run_task = loop.create_task(daemon.run())
    script_state: dict[str, Any] = {"stage": "start", "flown": 0}

    def on_step(k: int, t: float) -> None:
        sink.drain()
        stage = script_state["stage"]
        phase = daemon.state.phase
        if stage == "start" and daemon.ready:
            result.ready_after_s = daemon.ready_at - t_start
            daemon.prepare()
            script_state["stage"] = "prepare"
        elif stage == "prepare" and not daemon.status(t).failing_checks:
            daemon.arm(height=1.5)
            script_state["stage"] = "armed"
        elif stage == "armed" and phase in (Phase.FLIGHT, Phase.RETRACT):
            script_state["stage"] = "flown"
            script_state["flown"] += 1
        elif stage == "flown" and phase == Phase.IDLE and script_state["flown"] < script.drops:
            daemon.prepare()          # landed and disarmed: on the rig again for the next drop
            script_state["stage"] = "prepare"

    try:
        await run_lockstep(plant, emus.devices, duration_s, on_step=on_step)
        daemon.stop()
        await run_task
        sink.drain()
    finally:
        sink.close()
    result.events = list(daemon.events)
    result.counters = {k: v for k, v in vars(daemon.counters).items() if isinstance(v, int)}
    result.final_phase = daemon.state.phase
    result.traffic_digest = wiring.digest()
    result.vesc_rpm_commands = rpm_frames[0]
    result.log_records = sink.records
    result.log_digest = sink.digest.hexdigest()
    return result


class _LockstepLogSink:
    """The logger's shared-memory ring (the real put, whose cost is part of every tick), drained
    by the driver between steps. The logger process itself cannot run in lockstep (a second
    process on the wall clock), so it is reported alive."""

    def __init__(self) -> None:
        self.ring = LogRing.create(8192)
        self.records = 0
        self.digest = hashlib.sha256()       # of every drained (channel, payload), in order

    def write(self, channel: int, values: tuple[Any, ...], publish: bool = True) -> bool:
        return self.ring.put_values(channel, values, publish)

    def write_many(self, channels: tuple[int, ...], records: Any) -> int:
        return self.ring.put_many(channels, records)

    def drain(self) -> None:
        for channel, payload in self.ring.drain():
            self.records += 1
            self.digest.update(channel.to_bytes(4, "little") + payload)

    def alive(self, now_ns: int, max_age_s: float = 0.5) -> bool:
        return True

    def begin_session(self, t_ns: int, name: str, metadata: Any = None) -> int:
        return 1

    def add_session_metadata(self, metadata: Any) -> None:
        pass

    def end_session(self, t_ns: int) -> None:
        pass

    def close(self) -> None:
        self.ring.close()


def _count_rpm_frames(vesc: Any) -> list[int]:
    count = [0]
    on_frame = vesc.on_frame

    def counting(msg: Any) -> None:
        if msg.is_extended_id and split_can_id(msg.arbitration_id)[0] == CanPacket.SET_RPM:
            count[0] += 1
        on_frame(msg)

    vesc.on_frame = counting
    return count


def _time_ticks(daemon: Any, result: ScenarioResult, bus: Any, legs_link: Any = None) -> None:
    """Wrap the daemon's tick with a CPU-time timer, filed under the phase it ran in.

    The lockstep bus's send hands each frame to the emulators synchronously; during a tick it
    only queues the frame, and the queue goes to the bus right after the tick, at the same
    virtual time and in the same order (the emulators answer after a latency, never inside the
    tick), so the tick's figure is the daemon's own code without a timer call inside it (a
    thread-CPU-time read is a system call, ~0.8 us here, and the emulators' Python would evict
    the daemon's code from the caches mid-tick). The bus's cost per frame is timed on its own
    (result.send_us); on the robot a send is one socketcan write instead. The leg link's
    datagrams are queued the same way (the lockstep datagram link schedules the board's receive
    on the loop; on the robot a send is one UDP sendto) and handed over after the CAN frames,
    the order the tick sent them in.
    """
    clock = time.thread_time_ns
    send = bus.send
    queued: list[Any] = []

    def queue_send(msg: Any, timeout: float | None = None) -> None:
        # what the frame is now (CanTransport refills one Message per identifier, with a new
        # bytes object each time), as a bus takes it inside send()
        queued.append((msg.arbitration_id, msg.is_extended_id, msg.data))

    datagrams: list[bytes] = []
    send_datagram = None if legs_link is None else legs_link.send

    def queue_datagram(data: bytes) -> bool:
        datagrams.append(bytes(data))        # as a socket takes it inside sendto
        return True

    tick = daemon.run_tick

    def timed(now: float, deadline: float, from_sample: bool) -> None:
        phase = daemon.state.phase.name
        bus.send = queue_send
        if legs_link is not None and legs_link.is_open:
            legs_link.send = queue_datagram
        t0 = clock()
        tick(now, deadline, from_sample)
        t1 = clock()
        bus.send = send
        if legs_link is not None:
            legs_link.send = send_datagram
        result.tick_us.setdefault(phase, []).append((t1 - t0) * 1e-3)
        for arb, extended, data in queued:
            msg = can.Message(0.0, arb, extended, False, False, None, None, data)
            s0 = clock()
            send(msg)
            result.send_us.append((clock() - s0) * 1e-3)
        queued.clear()
        for data in datagrams:
            send_datagram(data)
        datagrams.clear()

    daemon.run_tick = timed


def _tracking(res: ScenarioResult) -> np.ndarray:
    return np.asarray(res.tick_us.get("FLIGHT", []) + res.tick_us.get("RETRACT", []))


def _interpreter() -> str:
    """Which Python ran the ticks (the figure depends on the build: Debian's, as on the Pi?)."""
    return f"{platform.python_implementation()} {platform.python_version()} at {sys._base_executable}"


RT_PRIORITY = 50             # tailrightd's default --rt-priority


@contextlib.contextmanager
def as_the_daemon_runs() -> Any:
    """The calling thread set up as tailrightd sets up its control thread (onboard.app.rt:
    SCHED_FIFO at the default priority, pinned to one CPU, memory locked), restored after.
    Steps that are not permitted here are skipped and named, as the daemon does; the text
    says which applied."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    affinity = os.sched_getaffinity(0)
    steps = configure_control_thread(RT_PRIORITY, [max(affinity)])
    try:
        yield ", ".join(s.detail for s in steps if s.ok) or "normal scheduling (no real-time step permitted)"
    finally:
        os.sched_setaffinity(0, affinity)
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)
        name = ctypes.util.find_library("c")
        if name is not None:
            ctypes.CDLL(name).munlockall()


def run() -> list[Any]:
    # Four drops: ~1160 tracking ticks, so p99 is a stable figure (the 12th worst, not the 3rd).
    # The 2-DoF plan is the reference figure; a 3-DoF plan also drives the length (a VESC RPM
    # command every tick) and has the larger law.
    with as_the_daemon_runs() as rt:
        res = scripted_drop(script=DropScript(drops=BENCH_DROPS))
        res3 = scripted_drop(script=DropScript(drops=BENCH_DROPS), tail="3dof")
    figures = []
    all_ticks = np.concatenate([np.asarray(v) for v in res.tick_us.values()])
    for name, values in (("all phases", all_ticks),
                         ("FLIGHT+RETRACT (tracking)", _tracking(res)),
                         ("FLIGHT+RETRACT (tracking, 3-DoF plan)", _tracking(res3)),
                         ("IDLE (damping)", np.asarray(res.tick_us.get("IDLE", [])))):
        if values.size == 0:
            continue
        note = f"{values.size} ticks, daemon code only (CAN sends excluded); {_interpreter()}; {rt}"
        figures.append(Figure(f"daemon tick median, {name}", float(np.median(values)), "us",
                              "tick budget", TICK_BUDGET_US, note))
        figures.append(Figure(f"daemon tick p99, {name}", float(np.percentile(values, 99)), "us",
                              "tick budget", TICK_BUDGET_US, note))
    frames_per_tick = len(res.send_us) / max(1, all_ticks.size)
    figures.append(Figure("lockstep bus send per CAN frame (excluded above)", float(np.median(res.send_us)),
                          "us", "tick budget", TICK_BUDGET_US,
                          f"{frames_per_tick:.1f} frames/tick; incl. the emulators' replies"))
    figures.append(Figure("daemon start-up to READY (virtual, ideal devices)", res.ready_after_s, "s",
                          "TimeoutStartSec", START_BUDGET_S,
                          "LPMS handshake + 1 s rate window; +2 s with an slcan adapter"))
    return figures


if __name__ == "__main__":
    for f in run():
        print(f)
