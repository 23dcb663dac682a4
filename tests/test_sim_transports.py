"""Virtual-time loop, lockstep drivers and the lockstep transports; one real-time test over ptys
(LpmsDevice on a pty against lpms_pty, python-can's slcan on a pty against slcan_pty)."""

from __future__ import annotations

import asyncio
import time

import can
import pytest

from onboard.drivers.ak60.device import Ak60Device
from onboard.transports.can import CanTransport
from onboard.config import DEFAULT_CONFIG_DIR, load_device, load_onboard, with_overrides
from onboard.drivers.lpms.device import LpmsDevice
from onboard.transports.base import ByteTransport, TransportError
from onboard.transports.serial import SerialTransport
from sim_harness import virtual_loop as vl
from sim_harness.emulators import EmulatorSet, realtime_ports
from sim_harness.plant import Plant, StaticPlant
from sim_harness.sim_transports import SimByteLink, SimCanBus, can_frame_bits, sim_can_transport
from sim_harness.slcan_pty import format_frame, parse_frame

pytestmark = pytest.mark.timeout(60)

DEV = DEFAULT_CONFIG_DIR / "devices"
AK = load_device("tail_motors", DEV / "ak60_6.yaml")
DIFF = load_device("differential", DEV / "differential.yaml")
IMU = load_device("imu", DEV / "lpms_be1.yaml")


# ---- VirtualTimeLoop ----------------------------------------------------------------------

def test_timers_fire_at_exact_virtual_times_without_waiting():
    async def main():
        loop = asyncio.get_running_loop()
        seen = []

        async def sleeper(name, dt):
            await asyncio.sleep(dt)
            seen.append((name, loop.time()))

        async def waiter():
            try:
                await asyncio.wait_for(asyncio.Event().wait(), 3.5)
            except asyncio.TimeoutError:
                seen.append(("timeout", loop.time()))

        await asyncio.gather(sleeper("a", 10.0), sleeper("b", 0.25), waiter())
        return seen

    wall = time.monotonic()
    seen = vl.run(main(), start_time=100.0)
    assert time.monotonic() - wall < 2.0       # 10 s of virtual time, no real waiting
    assert seen == [("b", 100.25), ("timeout", 103.5), ("a", 110.0)]


def test_deadlock_is_reported_not_hung():
    async def main():
        await asyncio.Event().wait()           # nothing can ever set it

    with pytest.raises(vl.LockstepDeadlock, match="no timer scheduled"):
        vl.run(main(), deadlock_timeout_s=0.05)


def test_executor_jobs_run_inline_in_zero_virtual_time():
    async def main():
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        value = await asyncio.to_thread(sum, [1, 2, 3])
        with pytest.raises(ZeroDivisionError):
            await loop.run_in_executor(None, lambda: 1 / 0)
        return value, loop.time() - t0

    assert vl.run(main()) == (6, 0.0)


def test_drain_runs_every_chained_callback_and_catches_livelock():
    async def main():
        loop = asyncio.get_running_loop()
        out = []

        def chain(n):
            out.append(n)
            if n < 50:
                loop.call_soon(chain, n + 1)

        loop.call_soon(chain, 0)
        loop.call_later(0.0, out.append, "due-now")
        await loop.drain()
        assert out[-1] == 50 and "due-now" in out and not loop.has_ready()

        def storm():
            loop.call_soon(storm)

        loop.call_soon(storm)
        loop.max_drain_iterations = 200
        with pytest.raises(vl.LockstepError, match="did not settle"):
            await loop.drain()

    vl.run(main())


def test_run_lockstep_step_times_and_order():
    class Probe:
        def __init__(self):
            self.events = []

        def actuate(self, plant):
            self.events.append(("actuate", asyncio.get_running_loop().time()))

        def sense(self, t, plant):
            assert t == asyncio.get_running_loop().time()
            self.events.append(("sense", t))

    async def main():
        probe = Probe()
        plant = StaticPlant(dt=0.001)
        stats = await vl.run_lockstep(plant, [probe], 0.005)
        return probe.events, stats, plant.time

    events, stats, plant_time = vl.run(main(), start_time=7.0)
    assert stats.steps == 5 and plant_time == pytest.approx(0.005)
    senses = [t for kind, t in events if kind == "sense"]
    assert senses == [7.0 + k * 0.001 for k in range(6)]   # t0 + k*dt, not accumulated
    assert [k for k, _ in events[:3]] == ["sense", "actuate", "sense"]


def test_run_lockstep_refuses_a_normal_loop_and_a_wrong_step():
    async def main():
        await vl.run_lockstep(StaticPlant(), [], 0.01)

    with pytest.raises(vl.LockstepError, match="VirtualTimeLoop"):
        asyncio.run(main())

    async def wrong_step():
        await vl.run_lockstep(StaticPlant(dt=0.001), [], 0.01, step=0.002)

    with pytest.raises(vl.LockstepError, match="timestep"):
        vl.run(wrong_step())


# ---- SimByteLink --------------------------------------------------------------------------

@pytest.mark.parametrize("transport", [SimByteLink(), SerialTransport("/dev/null", 9600)],
                         ids=["SimByteLink", "SerialTransport"])
def test_byte_links_offer_the_whole_byte_transport_interface(transport):
    members = set(ByteTransport.__annotations__) | {"open", "write", "close"}
    assert {m for m in members if not hasattr(transport, m)} == set()


class Echo:
    """A device that answers every byte string with itself reversed."""

    def __init__(self):
        self.send = None
        self.got = []

    def receive(self, data):
        self.got.append(data)
        self.send(data[::-1])


def test_byte_link_wire_time_order_chunks_and_closed_port():
    async def main():
        loop = asyncio.get_running_loop()
        link = SimByteLink("sim:x", 115200, max_chunk=3, record=True)
        peer = Echo()
        link.attach(peer)
        peer.send(b"lost")                      # port not open yet: dropped, like a UART
        got = []
        link.on_bytes = lambda b: got.append((loop.time(), b))
        await link.open()
        link.write(b"abcdefg")
        assert peer.got == [b"abcdefg"] and got == []   # device side synchronous, host side not
        await asyncio.sleep(0.01)
        assert b"".join(b for _, b in got) == b"gfedcba"
        assert [len(b) for _, b in got] == [3, 3, 1]
        assert got[-1][0] == pytest.approx(7 * 10 / 115200)   # 10 bits per byte at 115200
        assert link.counters.bytes_dropped_in == 4
        link.close()
        with pytest.raises(TransportError):
            link.write(b"x")
        return link.traffic.digest()

    assert vl.run(main()) == vl.run(main())


# ---- SimCanBus + the real CanTransport ------------------------------------------------------

class CanEcho:
    def __init__(self):
        self.emit = None
        self.frames = []

    def on_frame(self, msg):
        self.frames.append(msg)
        self.emit(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                              is_extended_id=msg.is_extended_id))


def test_sim_can_bus_pushes_replies_through_dispatch_after_the_wire_time():
    async def main():
        loop = asyncio.get_running_loop()
        bus = SimCanBus(record=True)
        node = CanEcho()
        bus.attach(node)
        transport = sim_can_transport(bus, clock=loop.time)
        got = []
        transport.add_handler(lambda m: got.append((loop.time(), m)), extended=False)
        await transport.start()
        assert transport.send(0x10, b"\x01\x02", extended=False)
        assert len(node.frames) == 1 and got == []      # synchronous out, scheduled in
        await loop.drain()
        await asyncio.sleep(0.001)
        assert len(got) == 1 and got[0][1].arbitration_id == 0x11
        bits = can_frame_bits(node.frames[0]) + can_frame_bits(got[0][1])
        assert got[0][0] == pytest.approx(bits / 1e6)     # both frames serialised on the bus
        bus.refuse_sends = True
        assert not transport.send(0x10, b"", extended=False)
        assert transport.counters.tx_failures == 1
        transport.close()
        return bus.traffic.digest()

    assert vl.run(main()) == vl.run(main())


def test_slcan_line_codec_round_trip():
    for msg in (can.Message(arbitration_id=0x1, data=b"\xff" * 8, is_extended_id=False),
                can.Message(arbitration_id=0x90A, data=b"\x00\x01", is_extended_id=True),
                can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=2,
                            is_extended_id=False)):
        line = format_frame(msg).decode()[:-1]
        back = parse_frame(line)
        assert back is not None and back.arbitration_id == msg.arbitration_id
        assert back.is_extended_id == msg.is_extended_id and bytes(back.data) == bytes(msg.data)
    assert format_frame(can.Message(arbitration_id=0x30A, data=b"\x00\x00\x0b\xb8")) == \
        b"T0000030A400000BB8\r"
    for bad in ("t12", "t1239", "t123200", "T1FFFFFFFF0", "tXYZ0", "t1231GG"):
        assert parse_frame(bad) is None


# ---- real time over pseudo-terminals ---------------------------------------------------------

def test_realtime_lpms_and_slcan_over_ptys():
    """The production transports (pyserial, python-can slcan) on pty slaves, the whole emulator
    set (A1 plant in free fall) on the masters, paced in real time by run_realtime."""
    from onboard.drivers.vesc.device import VescDevice

    cfg = load_onboard()

    async def main():
        loop = asyncio.get_running_loop()
        emus = EmulatorSet.from_config(cfg)
        ports = realtime_ports(emus)
        ports.start()
        plant = Plant(cfg.robot)
        plant.reset(height=100.0)
        driver = asyncio.ensure_future(vl.run_realtime(plant, emus.devices, 30.0))
        over = ports.overrides
        rt_cfg = with_overrides(cfg, over)          # the production config, ptys for devices
        imu_cfg = with_overrides(rt_cfg.imu, {"stream_rate_hz": 100, "rate_tolerance": 0.2})
        samples: list = []
        dev = LpmsDevice(imu_cfg, loop.time, on_sample=samples.append)
        transport = CanTransport.from_config(rt_cfg.can, clock=loop.time, sleep_after_open=0)
        try:
            report = await dev.start()
            await transport.start()
            motor = Ak60Device(transport, cfg.tail_motors.motors[0], cfg.tail_motors,
                               clock=loop.time)
            vesc = VescDevice(cfg.vesc, clock=loop.time, can_transport=transport)
            assert await motor.enable(timeout=1.0)
            assert motor.command(0.0, 0.0, 5.0, 0.5, 0.0)
            assert await motor.wait_reply(1.0)
            fw = await vesc.fw_version(timeout=1.0)
            sample = samples[-1]
            return report, dev.health(), motor.state, fw, sample, ports, emus
        finally:
            driver.cancel()
            transport.close()
            await dev.stop()
            ports.close()

    report, health, state, fw, sample, ports, emus = asyncio.run(asyncio.wait_for(main(), 40))
    assert ports.overrides["can.interface"] == "slcan"
    assert report.model == "LPMS-BE1" and report.after.stream_rate_hz == 100
    assert report.rate_ok and health.checksum_errors == 0
    assert max(abs(a) for a in sample.acc) < 0.05        # free fall: the accelerometer reads ~0
    assert ports.can.bitrate == 1_000_000 and ports.can.counters.frames_from_host >= 4
    assert emus.tail.motors[0].motor_mode and emus.tail.motors[0].counters.replies >= 3
    assert state is not None and state.error == 0 and state.temperature_c == pytest.approx(25.0)
    assert fw is not None and fw.major == 6
