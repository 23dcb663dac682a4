"""Safety reactions of tailrightd: each device failure -> FAULT with its reason and the safe action;
the systemd watchdog stops with the control loop; bad input is counted and never acted on."""
from __future__ import annotations

import asyncio
import math
import time

import can
import pytest

from onboard.drivers.vesc.can_frames import CanPacket
from onboard.drivers.ak60.codec import MitCodec
from onboard.records.logger import Logger, LoggerSettings
from onboard.core.phases import FaultReason, Phase, TailMode
from tests.daemon_rig import arm_rig, run, until, with_rig

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def logger(tmp_path_factory):
    lg = Logger(LoggerSettings(log_dir=tmp_path_factory.mktemp("logs")))
    lg.start()
    yield lg
    lg.stop()


def _decode(rig, data: bytes):
    codec = MitCodec.from_config(rig.cfg.tail_motors)
    word = int.from_bytes(data, "big")
    kp = ((word >> 24) & 0xFFF) * codec.kp_max / 4095
    kd = ((word >> 12) & 0xFFF) * codec.kd_max / 4095
    t = (word & 0xFFF) * 2 * codec.t_max / 4095 - codec.t_max
    return kp, kd, t


async def _expect_fault(rig, reason: FaultReason, timeout: float = 3.0) -> None:
    d = rig.daemon
    await until(lambda: d.state.phase == Phase.FAULT, timeout, what=lambda: d.state)
    assert d.state.fault == reason, d.state
    assert d.actions.tail == TailMode.DAMP
    # The safe action reaches the motors: damping only (kp = 0, t_ff ~ 0, kd > 0).
    n = len(rig.motors[0].received)
    await until(lambda: len(rig.motors[0].received) > n + 2 or not rig.motors[0].answering, 2.0)
    kp, kd, t = _decode(rig, rig.motors[0].received[-1])
    assert kp == 0.0 and kd > 0.0 and abs(t) < 0.01
    # ... and the VESC is told zero current.
    assert (CanPacket.SET_CURRENT, 0) in rig.vesc_sim.setpoints[-5:]


def test_imu_silence_faults_and_stops_the_watchdog(tmp_path, logger):
    async def body(rig):
        d = rig.daemon
        await arm_rig(rig)
        await until(lambda: len(rig.notify.times("WATCHDOG=1")) > 3)
        misses = d.counters.deadline_ticks
        rig.imu.silent = True
        t_silent = time.monotonic()
        await _expect_fault(rig, FaultReason.IMU_SILENCE)
        assert "no IMU sample" in d.state.fault_detail
        await asyncio.sleep(0.5)
        assert d.counters.deadline_ticks > misses + 20        # the tick ran on its deadline
        late = [t for t in rig.notify.times("WATCHDOG=1") if t > t_silent + d.cfg.timeouts.imu_silence_s + 0.1]
        assert late == []
        assert any("STATUS=FAULT IMU_SILENCE" in m for _, m in rig.notify.poll())
    run(with_rig(tmp_path, body, log_sink=logger))


def test_motor_stops_answering_faults(tmp_path, logger):
    async def body(rig):
        await arm_rig(rig)
        rig.motors[1].answering = False
        await _expect_fault(rig, FaultReason.MOTOR_TIMEOUT)
        assert "motor 1" in rig.daemon.state.fault_detail
    run(with_rig(tmp_path, body, log_sink=logger))


def test_vesc_silence_faults(tmp_path, logger):
    async def body(rig):
        await arm_rig(rig)
        rig.vesc.paused = True
        await _expect_fault(rig, FaultReason.VESC_TIMEOUT)
    run(with_rig(tmp_path, body, log_sink=logger))


def test_over_temperature_faults(tmp_path, logger):
    async def body(rig):
        await arm_rig(rig)
        rig.motors[0].temp_byte = 40 + 95       # 95 C, limit 80 C
        await _expect_fault(rig, FaultReason.OVER_TEMPERATURE)
        assert "motor 0 at 95.0 C" in rig.daemon.state.fault_detail
    run(with_rig(tmp_path, body, log_sink=logger))


def test_retraction_stall_faults(tmp_path, logger):
    async def body(rig):
        await arm_rig(rig)
        rig.vesc_sim.current = rig.cfg.vesc.current_limit     # full current, no motion
        rig.vesc_sim.erpm = 0.0
        await _expect_fault(rig, FaultReason.RETRACT_STALL)
    run(with_rig(tmp_path, body, log_sink=logger))


def test_bus_off_faults(tmp_path, logger):
    async def body(rig):
        await arm_rig(rig)
        peer = can.Bus(interface="virtual", channel=rig.ch)
        peer.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
        try:
            await until(lambda: rig.daemon.state.phase == Phase.FAULT, 2.0)
        finally:
            peer.shutdown()
        assert rig.daemon.state.fault == FaultReason.BUS_OFF
    run(with_rig(tmp_path, body, log_sink=logger))


def test_watchdog_stops_while_the_loop_is_blocked(tmp_path):
    async def body(rig):
        d = rig.daemon
        await until(lambda: len(rig.notify.times("WATCHDOG=1")) > 3)
        skipped = d.stats["control"].skipped
        ticks = d.counters.ticks
        t0 = time.monotonic()
        asyncio.get_running_loop().call_soon(time.sleep, 0.4)   # a tick that blocks
        await asyncio.sleep(0.6)
        beats = rig.notify.times("WATCHDOG=1")
        gaps = [b - a for a, b in zip(beats, beats[1:]) if b > t0]
        assert max(gaps) >= 0.35
        assert any(t > t0 + 0.45 for t in beats)                 # and it comes back
        assert d.stats["control"].skipped >= skipped + 25        # 0.4 s at 100 Hz, never burst
        # 0.6 s at 100 Hz is 60 cycles; 40 of them fell into the block and must not be made up.
        assert d.counters.ticks - ticks <= 35
        assert d.state.phase == Phase.IDLE
    run(with_rig(tmp_path, body))


def test_bad_input_is_counted_and_never_acted_on(tmp_path):
    async def body(rig):
        d = rig.daemon
        await until(lambda: d.counters.sample_ticks > 10)
        rig.imu.garbage_prob = 0.3
        peer = can.Bus(interface="virtual", channel=rig.ch)
        try:
            for i in range(50):
                peer.send(can.Message(arbitration_id=0x000, data=bytes([1, 2, 3]), is_extended_id=False))
                peer.send(can.Message(arbitration_id=0x000, data=bytes([2]) + bytes(7) , is_extended_id=False))
                peer.send(can.Message(arbitration_id=(27 << 8) | 10, data=b"\xff" * 3, is_extended_id=True))
                await asyncio.sleep(0.002)
        finally:
            peer.shutdown()
        await asyncio.sleep(0.3)
        rig.imu.garbage_prob = 0.0
        imu = d.imu.health()
        assert imu.checksum_errors + imu.resyncs + imu.garbage_bytes > 0
        assert d.motors[0].counters.malformed >= 50
        assert d.vesc.counters.malformed + d.vesc.counters.ignored >= 50
        # link input
        assert d.arm(height=math.nan) == ("drop_height",)
        assert d.arm(height="2") == ("drop_height",)
        bad = tmp_path / "bad.tlib"
        bad.write_bytes(b"TLIB" + bytes(40))
        lib = d.library
        reason = await d.select_library(bad)
        assert reason and d.library is lib
        assert d.counters.bad_commands >= 2 and d.counters.library_errors == 1
        assert d.counters.tick_errors == 0 and d.state.phase == Phase.IDLE
        await until(lambda: len(rig.notify.times("WATCHDOG=1")) > 2)
    run(with_rig(tmp_path, body))
