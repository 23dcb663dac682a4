"""CAN transport, AK60-6 device and VESC device against minimal in-test responders on REAL
python-can virtual buses (two Bus objects on one channel) and, for the VESC UART, a real pty."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import os
import struct
import time
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.drivers.vesc.can_frames import CanPacket, can_id, split_can_id
from onboard.drivers.vesc.comm import (Comm, VescValues, comm_set_current, comm_set_rpm,
                                       encode_get_values_reply)
from onboard.drivers.vesc.framing import (CanBufferAssembler, SendMode, UartPacketParser, encode_can_buffer,
                                          encode_packet)
from onboard.drivers.ak60.codec import ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, MitCodec, float_to_uint
from onboard.drivers.ak60.device import Ak60Device
from onboard.transports.can import CanTransport, CanTransportError
from onboard.config import CanConfig, load_device
from onboard.control.length import LengthController
from onboard.drivers.vesc.device import VescDevice
from onboard.drivers.vesc.setpoint import Setpoint, SetpointKind

CFG = Path(__file__).resolve().parents[1] / "firmware_cfg" / "devices"
AK = load_device("tail_motors", CFG / "ak60_6.yaml")
VESC = load_device("vesc", CFG / "vesc.yaml")
CODEC = MitCodec.from_config(AK)
_channels = itertools.count()


class Clock:
    """Virtual clock: time moves only when the test says so."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def channel() -> str:
    return f"tailright-test-{os.getpid()}-{next(_channels)}"


async def until(pred, timeout: float = 2.0) -> None:
    """Wait (real time, sleeping) for frames to cross the virtual bus's threads."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.001)


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 20))


# ---- minimal AK60-6 responder (MIT semantics: one reply per frame, wrap at 65536 codes) ----
class AkSim:
    def __init__(self, ch: str, motor_id: int, temp_byte: int = 65, dlc: int = 8) -> None:
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.id = motor_id
        self.position = 0.0
        self.velocity = 0.0
        self.torque = 0.0
        self.temp_byte = temp_byte
        self.error = 0
        self.dlc = dlc
        self.answering = True
        self.mode = False
        self.silent = False
        self.received: list[bytes] = []
        self.notifier = can.Notifier(self.bus, [self.on_msg], timeout=0.05)

    def on_msg(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.arbitration_id != self.id or msg.is_error_frame:
            return
        data = bytes(msg.data)
        self.received.append(data)
        if data == ENTER_MOTOR_MODE:
            self.mode = True
        elif data == EXIT_MOTOR_MODE:
            self.mode = False
        if self.answering and not self.silent:
            self.reply()

    def reply(self) -> None:
        pu = math.floor((self.position + 12.5) * 65535 / 25) & 0xFFFF  # firmware: no clamp
        vu = float_to_uint(self.velocity, -45, 45, 12)
        tu = float_to_uint(self.torque, -15, 15, 12)
        raw = (pu << 24) | (vu << 12) | tu
        data = bytes([self.id]) + raw.to_bytes(5, "big") + bytes([self.temp_byte, self.error])
        self.bus.send(can.Message(arbitration_id=0, data=data[:self.dlc], is_extended_id=False))

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


async def ak_setup(ch: str, clock, motor_index: int = 0):
    transport = CanTransport(can.Bus(interface="virtual", channel=ch), clock=clock)
    await transport.start()
    dev = Ak60Device(transport, AK.motors[motor_index], AK, clock=clock)
    return transport, dev


# ---- transport ----------------------------------------------------------------------------
def test_transport_dispatch_errors_and_send_failures():
    async def main():
        ch = channel()
        events: list[str] = []
        t = CanTransport.from_config(CanConfig(interface="virtual", channel=ch, bitrate=1000000),
                                     clock=time.monotonic, on_event=lambda s, e: events.append(s))
        std, ext = [], []
        t.add_handler(std.append, extended=False)
        t.add_handler(ext.append, extended=True)
        await t.start()
        peer = can.Bus(interface="virtual", channel=ch)
        peer.send(can.Message(arbitration_id=0x001, data=b"\x01", is_extended_id=False))
        peer.send(can.Message(arbitration_id=0x090A, data=bytes(8), is_extended_id=True))
        peer.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
        peer.send(can.Message(arbitration_id=0x004, is_error_frame=True,
                              data=b"\x00\x01" + bytes(6)))
        await until(lambda: t.counters.rx_frames == 4)
        assert [m.arbitration_id for m in std] == [1] and [m.arbitration_id for m in ext] == [0x90A]
        c = t.counters
        assert c.error_frames == 2 and c.bus_off_events == 1 and c.rx_overflows == 1
        assert c.error_classes == {"bus-off": 1, "controller": 1}
        assert t.bus_off and any("bus-off" in e for e in events)
        peer.send(can.Message(arbitration_id=0x002, data=b"", is_extended_id=False))
        await until(lambda: not t.bus_off)
        # a receiver whose queue is full makes the virtual bus's send fail: counted, no raise
        stuck = can.Bus(interface="virtual", channel=ch, rx_queue_size=1)
        assert t.send(0x10, b"\x00", extended=False)
        assert not t.send(0x10, b"\x00", extended=False)
        assert not t.send(0x10, b"\x00", extended=False)
        assert c.tx_failures == 2
        assert sum("send failed" in e for e in events) == 1   # once per run of failures
        stuck.recv(0)
        assert t.send(0x10, b"\x00", extended=False)
        assert events[-1] == "CAN send works again"
        stuck.shutdown()
        peer.shutdown()
        t.close()
    run(main())


def test_transport_handler_exception_is_counted_not_fatal():
    async def main():
        ch = channel()
        t = CanTransport(can.Bus(interface="virtual", channel=ch), clock=time.monotonic)
        got = []

        def broken(msg):
            raise RuntimeError("bug")
        t.add_handler(broken, extended=False)
        t.add_handler(got.append, extended=False)
        await t.start()
        peer = can.Bus(interface="virtual", channel=ch)
        peer.send(can.Message(arbitration_id=5, data=b"", is_extended_id=False))
        peer.send(can.Message(arbitration_id=6, data=b"", is_extended_id=True))
        await until(lambda: t.counters.rx_frames == 2)
        assert t.counters.handler_errors == 1 and len(got) == 1 and t.counters.unhandled == 1
        peer.shutdown()
        t.close()
    run(main())


def test_transport_open_error_names_config():
    with pytest.raises(CanTransportError, match="can.channel='nonexistent9'"):
        CanTransport.from_config(CanConfig(interface="socketcan", channel="nonexistent9",
                                           bitrate=1000000), clock=time.monotonic)


# ---- AK60-6 -------------------------------------------------------------------------------
def test_ak_enable_command_reply_disable():
    async def main():
        ch = channel()
        sim = AkSim(ch, 1)
        sim2 = AkSim(ch, 2)
        clock = time.monotonic
        transport, dev = await ak_setup(ch, clock)
        assert await dev.enable(timeout=1.0)
        # kick avoidance: a zero-gain command replaces the stale setpoint before enabling
        await until(lambda: len(sim.received) >= 2)
        assert sim.received[0] == CODEC.encode_command(0, 0, 0, 0, 0)
        assert sim.received[1] == ENTER_MOTOR_MODE and sim.mode
        sim.position, sim.velocity, sim.torque = 1.0, -2.0, 0.5
        assert dev.command(1.0, 0.0, 20.0, 0.5, 0.3)
        assert await dev.wait_reply(1.0)
        # the responder thread records the frame and replies concurrently: wait for both
        await until(lambda: sim.received[-1] == CODEC.encode_command(1.0, 0.0, 20.0, 0.5, 0.3))
        await until(lambda: abs(dev.state.position - 1.0) < 4e-4)
        s = dev.state
        assert s.position == pytest.approx(1.0, abs=4e-4)
        assert s.velocity == pytest.approx(-2.0, abs=0.03)
        assert s.torque == pytest.approx(0.5, abs=0.01)
        assert s.temperature_c == 65 - 40 and not dev.fault
        assert 0 <= dev.age() < 1.0 and dev.answering
        # the other motor's replies are ignored by this device, counted
        dev2 = Ak60Device(transport, AK.motors[1], AK, clock=clock)
        assert await dev2.enable(timeout=1.0)
        await until(lambda: dev.counters.ignored >= 2)
        assert dev.counters.replies == 3 and dev2.counters.replies == 2
        assert await dev.disable(timeout=1.0)
        await until(lambda: sim.received[-1] == EXIT_MOTOR_MODE)
        await until(lambda: dev2.counters.ignored == 2)
        assert sim.received[-2] == CODEC.encode_command(0, 0, 0, 0, 0) and not sim.mode
        for s_ in (sim, sim2):
            s_.close()
        transport.close()
    run(main())


def test_ak_sends_the_set_point_clamped_only_to_the_wire_range():
    """Limits are core.safety's (one limiter chain); the driver adds only the codec's clamp."""
    async def main():
        ch = channel()
        sim = AkSim(ch, 1)
        transport, dev = await ak_setup(ch, time.monotonic)
        dev.command(0, 100.0, 0, 0, 14.0)
        await until(lambda: sim.received)
        assert sim.received[-1] == CODEC.encode_command(0, CODEC.v_max, 0, 0, 14.0)    # v beyond the wire's range
        with pytest.raises(ValueError, match="NaN"):
            dev.command(math.nan, 0, 0, 0, 0)
        n = len(sim.received)
        dev.command_torque(-14.0)                          # the tracking law's fast path
        await until(lambda: len(sim.received) > n)
        assert sim.received[-1] == CODEC.encode_command(0, 0, 0, 0, -14.0)
        with pytest.raises(ValueError, match="NaN"):
            dev.command_torque(math.nan)
        sim.close()
        transport.close()
    run(main())


def test_ak_reply_timeout_and_stops_answering():
    async def main():
        ch = channel()
        sim = AkSim(ch, 1)
        clock = Clock()
        transport, dev = await ak_setup(ch, clock)
        assert await dev.enable(timeout=1.0)
        await until(lambda: dev.counters.replies == 2)
        sim.answering = False
        for k in range(3):
            dev.command(0, 0, 0, 0, 0)
            assert dev.answering or k == 2
            clock.advance(AK.reply_timeout_s * 1.5)
        assert not dev.answering              # evaluates the expiry of the third command
        assert dev.counters.misses == 3 and dev.counters.consecutive_misses == 3
        assert not await dev.wait_reply(0.05)
        sim.answering = True
        dev.command(0, 0, 0, 0, 0)
        assert await dev.wait_reply(1.0)
        assert dev.answering and dev.counters.consecutive_misses == 0
        sim.close()
        transport.close()
    run(main())


def test_ak_unwraps_across_the_position_range():
    async def main():
        ch = channel()
        sim = AkSim(ch, 1, dlc=6)
        transport, dev = await ak_setup(ch, time.monotonic)
        assert await dev.enable(timeout=1.0)
        path = [x * 0.7 for x in range(0, 60)] + [41.3 - x * 0.9 for x in range(0, 93)]
        for x in path:                 # 0 -> +41.3 rad -> -42.4 rad: six wraps of 25 rad
            sim.position = x
            dev.command(x, 0, 0, 0, 0)
            assert await dev.wait_reply(1.0)
            assert dev.state.position == pytest.approx(x, abs=25 / 65535 * 1.01), x
            assert dev.state.temperature_c is None
        assert dev.counters.unwrap_turns == 6
        sim.close()
        transport.close()
    run(main())


def test_ak_fault_flags_follow_the_replies():
    async def main():
        ch = channel()
        sim = AkSim(ch, 1, temp_byte=125)          # 85 deg C with the -40 offset
        transport, dev = await ak_setup(ch, time.monotonic)
        assert await dev.enable(timeout=1.0)
        assert dev.state.temperature_c == 85 and not dev.fault
        sim.temp_byte, sim.error = 60, 1
        # a reply can still be in flight from before the change: wait for the new one
        dev.command(0, 0, 0, 0, 0)
        assert await dev.wait_reply(1.0)
        await until(lambda: dev.fault and dev.fault_name == "over-temperature")
        sim.error = 5
        dev.command(0, 0, 0, 0, 0)
        assert await dev.wait_reply(1.0)
        await until(lambda: dev.fault_name == "encoder fault")
        sim.close()
        transport.close()
    run(main())


def _bare_transport() -> CanTransport:
    """A transport on a real virtual bus, not started: frames are injected with dispatch()."""
    return CanTransport(can.Bus(interface="virtual", channel=channel()), clock=time.monotonic)


frames_st = st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)), max_size=60)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames_st)
def test_ak_any_frames_never_raise_and_are_all_accounted(frames):
    transport = _bare_transport()
    dev = Ak60Device(transport, AK.motors[0], AK, clock=time.monotonic)
    for arb, data in frames:
        transport.dispatch(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        if dev.state is not None:
            assert -45 <= dev.state.velocity <= 45 and -15 <= dev.state.torque <= 15
    c = dev.counters
    assert c.replies + c.ignored + c.malformed == len(frames)
    assert c.ignored == sum(1 for _, d in frames if len(d) in (6, 8) and d[0] != 1)
    transport.close()


# ---- VESC over CAN ------------------------------------------------------------------------
class VescSim:
    """Minimal VESC on the virtual bus: records setpoints, integrates the tachometer from the
    commanded ERPM (an ideal speed loop), sends STATUS 1/4/5 on step(), and answers
    COMM_GET_VALUES / COMM_FW_VERSION through the multi-frame buffer. The retracted end stop is
    at `stop_tacho` (retracting counts up, extend_positive false): pushed against it the speed
    loop winds up, current at `current_limit` and no motion (what homing detects)."""

    def __init__(self, ch: str, vesc_id: int = 10) -> None:
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.id = vesc_id
        self.setpoints: list[tuple[int, int]] = []
        self.erpm = 0.0
        self.current = 0.0
        self.tacho = 0
        self.stop_tacho = 0
        self.current_limit = 30.0
        self.stuck = False
        self.app_timeout_ms: int | None = 1000     # App Settings timeout (None: no GET_APPCONF answer)
        self.asm = CanBufferAssembler()
        self.notifier = can.Notifier(self.bus, [self.on_msg], timeout=0.05)

    def on_msg(self, msg: can.Message) -> None:
        cmd, node = split_can_id(msg.arbitration_id)
        if not msg.is_extended_id or node != self.id:
            return
        if cmd in (CanPacket.SET_CURRENT, CanPacket.SET_CURRENT_BRAKE, CanPacket.SET_RPM):
            value = int.from_bytes(msg.data[:4], "big", signed=True)
            self.setpoints.append((cmd, value))
            if cmd == CanPacket.SET_RPM:
                self.erpm = 0.0 if self.stuck else float(value)
            return
        packet = self.asm.feed(cmd, msg.data)
        if packet is None:
            return
        if packet.payload[0] == Comm.GET_VALUES:
            reply = encode_get_values_reply(VescValues(
                temp_fet=30.0, temp_motor=31.0, avg_motor_current=self.current,
                avg_input_current=1.0, avg_id=0.0, avg_iq=0.0, duty_now=0.1, rpm=self.erpm,
                v_in=24.0, amp_hours=0.0, amp_hours_charged=0.0, watt_hours=0.0,
                watt_hours_charged=0.0, tachometer=self.tacho, tachometer_abs=abs(self.tacho),
                fault_code=0, pid_pos_now=0.0, controller_id=self.id, temp_mos=(30.0,) * 3,
                avg_vd=0.0, avg_vq=0.0, status=0))
        elif packet.payload[0] == Comm.FW_VERSION:
            reply = bytes([0, 6, 5]) + b"60_MK6\x00" + bytes(12) + bytes(8) + b"tail\x00"
        elif packet.payload[0] == 17 and self.app_timeout_ms is not None:     # COMM_GET_APPCONF
            # signature, controller_id, timeout_msec, timeout_brake_current (float32_auto 0.0),
            # then the rest of a 6.x app configuration (several hundred bytes: the long buffer)
            reply = struct.pack(">BIBII", 17, 0x9E1C3A01, self.id, self.app_timeout_ms, 0) + bytes(400)
        else:
            return
        for arb, data in encode_can_buffer(reply, packet.sender_id, self.id,
                                              SendMode.IS_REPLY):
            self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))

    def step(self, dt: float) -> None:
        erpm, current = self.erpm, self.current
        tacho = self.tacho + round(erpm * 6 / 60 * dt)
        if tacho > self.stop_tacho:
            tacho, erpm, current = self.stop_tacho, 0.0, self.current_limit
        self.tacho = tacho
        self.send(CanPacket.STATUS, struct.pack(">ihh", round(erpm), round(current * 10), 100))
        self.send(CanPacket.STATUS_5, struct.pack(">ihh", self.tacho, 240, 0))

    def send(self, cmd: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=can_id(cmd, self.id), data=data,
                                  is_extended_id=True))

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


async def vesc_setup(ch: str, clock):
    transport = CanTransport(can.Bus(interface="virtual", channel=ch), clock=clock)
    await transport.start()
    return transport, VescDevice(VESC, clock=clock, can_transport=transport)


def test_vesc_can_setpoints_status_and_get_values():
    async def main():
        ch = channel()
        sim = VescSim(ch)
        transport, dev = await vesc_setup(ch, time.monotonic)
        dev.set_current(5.0)
        dev.set_rpm(1e6)                          # limited to erpm_limit
        dev.brake(3.0)
        await until(lambda: len(sim.setpoints) == 3)
        assert sim.setpoints == [(1, 5000), (3, 40000), (2, 3000)]
        sim.erpm, sim.current, sim.tacho = 3000.0, 5.0, -840
        sim.step(0.0)
        sim.send(CanPacket.STATUS_4, struct.pack(">hhhh", 355, 401, 25, 0))
        other = can_id(CanPacket.STATUS, 11)                # another VESC
        sim.bus.send(can.Message(arbitration_id=other, data=bytes(8), is_extended_id=True))
        await until(lambda: dev.counters.status_frames == 3 and dev.counters.ignored == 1)
        t = dev.telemetry
        assert (t.erpm, t.current, t.tachometer, t.temp_fet, t.temp_motor) == (
            3000.0, 5.0, -840, 35.5, 40.1)
        assert dev.answering
        dev.set_length_reference(0.12)
        assert dev.length == pytest.approx(0.12)
        values = await dev.request_values(timeout=1.0)
        assert values is not None and values.tachometer == -840 and values.controller_id == 10
        fw = await dev.fw_version(timeout=1.0)
        assert (fw.major, fw.minor, fw.hw_name, fw.fw_name) == (6, 5, "60_MK6", "tail")
        sim.close()
        transport.close()
    run(main())


def test_vesc_can_polls_get_values_through_the_buffer():
    async def main():
        ch = channel()
        sim = VescSim(ch)
        sim.tacho, sim.erpm = 4321, 1500.0
        transport = CanTransport(can.Bus(interface="virtual", channel=ch), clock=time.monotonic)
        await transport.start()
        dev = VescDevice(VESC, clock=time.monotonic, can_transport=transport, poll_values=True)
        dev.tick()
        await until(lambda: dev.telemetry.values is not None)
        assert dev.telemetry.tachometer == 4321 and dev.telemetry.erpm == 1500.0
        assert dev.counters.polls == 1 and dev.assembler.counters.packets == 1
        sim.close()
        transport.close()
    run(main())


def test_vesc_keepalive_cadence_on_virtual_clock():
    async def main():
        ch = channel()
        sim = VescSim(ch)
        clock = Clock()
        transport, dev = await vesc_setup(ch, clock)
        start = clock.t
        dev.set_rpm(3000)
        times: list[float] = []
        for _ in range(50):                       # 0.5 s of 10 ms ticks
            dev.tick()
            await until(lambda: len(sim.setpoints) == transport.counters.tx_frames)
            times += [clock.t - start] * (len(sim.setpoints) - len(times))
            clock.advance(0.01)
        assert all(sp == (CanPacket.SET_RPM, 3000) for sp in sim.setpoints)
        gaps = [b - a for a, b in zip(times, times[1:])]
        assert dev.counters.keepalives == 9
        assert max(gaps) <= VESC.keepalive_period_s + 1e-9 < VESC.command_timeout_s
        assert min(gaps) >= VESC.keepalive_period_s - 0.01 - 1e-9
        sim.close()
        transport.close()
    run(main())


def _controller() -> LengthController:
    return LengthController.from_config(VESC, (0.12, 0.49), status_timeout_s=0.2)


def _step(dev: VescDevice, ctl: LengthController, clock: Clock) -> None:
    """What the daemon's tick does: step the controller, send its set-point, keep alive."""
    setpoint = ctl.update(clock(), dev.telemetry)
    if setpoint is not None:
        dev.send(setpoint)
    dev.tick()


async def _wait_step(sim: VescSim, dev: VescDevice, ctl: LengthController, clock: Clock,
                     dt: float) -> None:
    """A status, then a tick."""
    clock.advance(dt)
    sim.step(dt)
    await until(lambda: dev.telemetry.t_tacho == clock.t)
    _step(dev, ctl, clock)
    await until(lambda: len(sim.setpoints) == dev.counters.commands + dev.counters.keepalives)


def test_vesc_length_loop_converges_and_retracts_over_the_bus():
    async def main():
        ch = channel()
        sim = VescSim(ch)
        clock = Clock()
        transport, dev = await vesc_setup(ch, clock)
        ctl = _controller()
        await _wait_step(sim, dev, ctl, clock, 0.02)
        dev.set_length_reference(0.12)
        ctl.hold(0.40)
        _step(dev, ctl, clock)
        await until(lambda: sim.setpoints)
        assert sim.setpoints[-1][1] == -VESC.erpm_limit   # extending = negative counts here
        for _ in range(60):
            await _wait_step(sim, dev, ctl, clock, 0.02)
            if ctl.at_target(dev.telemetry):
                break
        assert dev.length == pytest.approx(0.40, abs=VESC.length_tolerance)
        assert sim.setpoints[-1] == (CanPacket.SET_RPM, 0)
        ctl.retract(1.0)
        speeds = []
        for _ in range(60):
            await _wait_step(sim, dev, ctl, clock, 0.02)
            speeds.append(dev.length_speed)
            if ctl.at_target(dev.telemetry):
                break
        assert dev.length == pytest.approx(0.12, abs=VESC.length_tolerance)
        assert min(speeds) == pytest.approx(-1.0, rel=0.02)    # retracting at the asked speed
        assert not ctl.stalled
        sim.close()
        transport.close()
    run(main())


def test_vesc_retraction_stall_detected_over_the_bus():
    async def main():
        ch = channel()
        sim = VescSim(ch)
        clock = Clock()
        transport, dev = await vesc_setup(ch, clock)
        ctl = _controller()
        await _wait_step(sim, dev, ctl, clock, 0.01)
        dev.set_length_reference(0.45)
        sim.stuck, sim.current = True, 0.97 * VESC.current_limit   # centrifugal load wins
        ctl.retract(2.0)
        _step(dev, ctl, clock)
        for k in range(6):
            await _wait_step(sim, dev, ctl, clock, 0.01)
            assert ctl.stalled == (k >= 3), k        # 30 ms of high current, no motion
        assert ctl.stall.events == 1
        sim.close()
        transport.close()
    run(main())


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 0xFFFF).filter(lambda i: i & 0xFF != 254),
                          st.binary(max_size=8)), max_size=60),
       st.lists(st.tuples(st.integers(5, 8), st.binary(max_size=8)), max_size=30))
def test_vesc_any_frames_never_raise_and_are_accounted(frames, host_frames):
    transport = _bare_transport()
    dev = VescDevice(VESC, clock=time.monotonic, can_transport=transport)
    for arb, data in frames:
        transport.dispatch(can.Message(arbitration_id=arb, data=data, is_extended_id=True))
    c = dev.counters
    assert c.status_frames + c.ignored + c.malformed == len(frames)
    t = dev.telemetry
    assert abs(t.current) <= 3276.8 and abs(t.temp_fet) <= 3276.8
    for cmd, data in host_frames:          # buffer frames to our host id: no crash
        transport.dispatch(can.Message(arbitration_id=can_id(cmd, 254), data=data,
                                       is_extended_id=True))
    transport.close()


def test_vesc_send_limits_and_keeps_the_setpoint_alive():
    transport = _bare_transport()
    dev = VescDevice(VESC, clock=time.monotonic, can_transport=transport)
    dev.send(Setpoint(SetpointKind.RPM, -1e9))
    assert dev.setpoint == Setpoint(SetpointKind.RPM, -VESC.erpm_limit)
    dev.send(Setpoint(SetpointKind.BRAKE, -5.0))
    assert dev.setpoint == Setpoint(SetpointKind.BRAKE, 5.0)
    with pytest.raises(ValueError, match="NaN"):
        dev.send(Setpoint(SetpointKind.CURRENT, math.nan))
    assert dev.counters.commands == 2
    transport.close()


# ---- VESC over UART (real pty) --------------------------------------------------------------
class UartVescSim:
    """The VESC end of a pty: answers GET_VALUES and records setpoints."""

    def __init__(self, master_fd: int) -> None:
        self.fd = master_fd
        self.parser = UartPacketParser()
        self.setpoints: list[bytes] = []
        self.tacho = 1234
        os.set_blocking(master_fd, False)
        asyncio.get_running_loop().add_reader(master_fd, self.on_readable)

    def on_readable(self) -> None:
        try:
            chunk = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        for payload in self.parser.feed(chunk):
            if payload[0] == Comm.GET_VALUES:
                reply = bytearray(74)
                reply[0] = 4
                struct.pack_into(">i", reply, 23, -2000)
                struct.pack_into(">i", reply, 45, self.tacho)
                os.write(self.fd, b"\x02\x55junk" + encode_packet(bytes(reply)))
            else:
                self.setpoints.append(payload)

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.fd)


def test_vesc_uart_over_pty():
    async def main():
        from onboard.transports.serial import SerialTransport
        master, slave = os.openpty()
        sim = UartVescSim(master)
        clock = Clock()
        cfg = dataclasses.replace(VESC, transport="uart", uart_port=os.ttyname(slave))
        serial = SerialTransport(cfg.uart_port, cfg.uart_baud)
        await serial.open()
        dev = VescDevice(cfg, clock=clock, serial=serial, poll_period_s=0.02)
        dev.set_current(2.0)
        dev.set_rpm(3000)
        await until(lambda: len(sim.setpoints) == 2)
        assert sim.setpoints == [comm_set_current(2.0), comm_set_rpm(3000)]
        dev.tick()                                   # first poll
        await until(lambda: dev.telemetry.t_tacho is not None)
        assert dev.telemetry.tachometer == 1234 and dev.telemetry.erpm == -2000
        assert dev.parser.counters.bytes_discarded == 6      # the junk before the reply
        values = await dev.request_values(timeout=1.0)
        assert values.rpm == -2000
        clock.advance(VESC.keepalive_period_s)
        dev.tick()
        await until(lambda: len(sim.setpoints) == 3)
        assert sim.setpoints[-1] == comm_set_rpm(3000) and dev.counters.keepalives == 1
        sim.close()
        serial.close()
        os.close(master)
        os.close(slave)
    run(main())


# ---- plausibility of the VESC's telemetry ---------------------------------------------------
class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _status5(dev: VescDevice, transport: CanTransport, tacho: int) -> None:
    data = struct.pack(">ihh", tacho, 242, 0)
    transport.dispatch(can.Message(arbitration_id=can_id(CanPacket.STATUS_5, VESC.can_id), data=data,
                                   is_extended_id=True))


def test_vesc_wild_tachometer_is_refused_counted_and_never_commanded():
    """A well-formed STATUS 5 whose tachometer jumped -5e7 counts in one status period (26 km of
    tail at 40000 ERPM the drive would need hours): refused, counted; the length and the length
    controller's next command stay what the real counts say."""
    clock, transport = _Clock(), _bare_transport()
    dev = VescDevice(VESC, clock=clock, can_transport=transport)
    _status5(dev, transport, -840)
    dev.set_length_reference(0.30)
    clock.t += 0.02
    _status5(dev, transport, -840 - 50)           # 50 counts in 20 ms: 2500 counts/s, possible
    length = dev.length
    assert length == pytest.approx(0.30 + dev.gearing.metres(-50))
    clock.t += 0.02
    _status5(dev, transport, -50_000_000)
    assert dev.counters.implausible == 1 and dev.length == length and dev.telemetry.tachometer == -890
    ctl = LengthController.from_config(VESC, (0.12, 0.49), status_timeout_s=0.2)
    ctl.hold(length)
    sp = ctl.update(clock.t, dev.telemetry)
    assert sp is None or abs(sp.value) < 1000, sp      # holding where it is: no full-speed run
    transport.dispatch(can.Message(arbitration_id=can_id(CanPacket.STATUS, VESC.can_id),
                                   data=struct.pack(">ihh", 10**9, 0, 0), is_extended_id=True))
    assert dev.counters.implausible == 2 and dev.telemetry.erpm == 0.0
    transport.close()


def test_vesc_restart_is_a_new_count_and_drops_the_length_reference():
    clock, transport = _Clock(), _bare_transport()
    dev = VescDevice(VESC, clock=clock, can_transport=transport)
    _status5(dev, transport, 90_000)
    dev.set_length_reference(0.12)
    for k in range(3):                                # the VESC rebooted: counts from 0, consistently
        clock.t += 0.02
        _status5(dev, transport, k)
    assert dev.counters.implausible == 2 and dev.telemetry.rebased == 1
    assert dev.length is None and not dev.telemetry.referenced and dev.telemetry.tachometer == 2
    transport.close()


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(0.0, 0.1), st.integers(-2**31, 2**31 - 1)), min_size=1, max_size=40))
def test_vesc_accepted_tachometers_never_move_faster_than_the_drive(receipts):
    clock, transport = _Clock(), _bare_transport()
    dev = VescDevice(VESC, clock=clock, can_transport=transport)
    t = dev.telemetry
    last = None
    for dt, tacho in receipts:
        clock.t += dt
        before = (t.tachometer, t.t_tacho, t.rebased)
        _status5(dev, transport, tacho)
        if last is not None and t.tacho_seq > last and t.rebased == before[2]:
            assert abs(t.tachometer - before[0]) <= t.max_erpm / 10 * max(clock.t - before[1], 0.05) + 12
        last = t.tacho_seq
    assert dev.counters.status_frames == len(receipts)
    transport.close()
