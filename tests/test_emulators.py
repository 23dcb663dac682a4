"""The REAL onboard devices against the harness's emulators in lockstep (virtual time):
LpmsDevice over SimByteLink, Ak60Device and VescDevice over SimCanBus + the real CanTransport,
VescDevice over a SimByteLink UART. Plus the emulators' own codecs (byte-exact where the fact
sheet gives bytes, hypothesis round trips) and fault injection. Every lockstep run is
deterministic: the same run twice gives the same traffic digest."""

from __future__ import annotations

import asyncio
import math

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.drivers.lpms.commands import (Command, decode_baud_reply, encode_frame, encode_u32,
                                           get_sensor_model, get_stream_freq, get_uart_baudrate,
                                           goto_command_mode, reply_text, reply_u32, set_stream_freq,
                                           write_registers)
from onboard.drivers.lpms.lpbus import FrameParser
from onboard.drivers.lpms.packets import DEG, GRAVITY, AngleUnit, PacketLayout, Precision, mask_from_fields
from onboard.drivers.vesc.can_frames import Status5, decode_status
from onboard.drivers.ak60.codec import SET_ZERO, MitCodec
from onboard.drivers.ak60.device import Ak60Device
from onboard.config import DEFAULT_CONFIG_DIR, load_device, with_overrides
from onboard.control.length import LengthController
from onboard.drivers.lpms.device import LpmsDevice
from onboard.drivers.lpms.handshake import LpmsDeviceError
from onboard.drivers.vesc.device import VescDevice
from sim_harness import virtual_loop as vl
from sim_harness.emulators import (AkMotorParams, LegServos, LpmsEmulator, LpmsFactory,
                                   LpmsImperfections, TailMotorsEmulator, VescEmulator,
                                   VescParams)
from sim_harness.emulators.ak60_emu import Ak60Emulator, decode_command, encode_reply
from sim_harness.emulators.lpms_emu import ImuReading
from sim_harness.emulators.vesc_emu import encode_status
from sim_harness.plant import StaticPlant
from sim_harness.sim_transports import SimByteLink, SimCanBus, sim_can_transport

pytestmark = pytest.mark.timeout(60)

DEV = DEFAULT_CONFIG_DIR / "devices"
IMU = load_device("imu", DEV / "lpms_be1.yaml")
AK = load_device("tail_motors", DEV / "ak60_6.yaml")
DIFF = load_device("differential", DEV / "differential.yaml")
VESC = load_device("vesc", DEV / "vesc.yaml")
CODEC = MitCodec.from_config(AK)


# ---- a small kinematic plant: tail and slide move only by what is applied ------------------

class KinematicTail(StaticPlant):
    """Point inertias on the tail joints and the slide (no MuJoCo): enough to see the motor PD
    and the worm drive act every step. Tail joint inertia 0.3 kg m^2 (1.25 kg at 0.49 m)."""

    def __init__(self, dt=0.001, inertia=0.3, load=0.0):
        super().__init__(dt)
        self.q = [0.0, 0.0]
        self.dq = [0.0, 0.0]
        self.tau = (0.0, 0.0)
        self.inertia = inertia
        self.length = 0.49
        self.length_range = (0.12, 0.49)
        self.load = load           # N pulling the slide outward (centrifugal)
        self.drive = (0.49, 0.0)

    def step(self):
        super().step()
        for i in range(2):
            self.dq[i] += self.tau[i] / self.inertia * self.dt
            self.q[i] += self.dq[i] * self.dt
        self.length = self.drive[0]       # a rigid worm: the slide is where the nut is

    def tail_joint_state(self):
        return self.q[0], self.q[1], self.dq[0], self.dq[1]

    def set_tail_torques(self, tp, ty):
        self.tau = (tp, ty)

    def length_state(self):
        return self.length, self.drive[1]

    def length_force(self):
        return -self.load           # the drive holds the slide against the load

    def set_length_drive(self, position, velocity):
        self.drive = (position, velocity)


def lpms_rig(cfg=IMU, factory=LpmsFactory(), imp=LpmsImperfections(), plant=None, **link_kw):
    link = SimByteLink("sim:imu", cfg.baud, record=True, **link_kw)
    emu = LpmsEmulator(factory, imp)
    link.attach(emu)
    return link, emu, plant or StaticPlant()


# ---- LPMS ----------------------------------------------------------------------------------

def _lpms_start(cfg=IMU, factory=LpmsFactory(), imp=LpmsImperfections(), seconds=1.5,
                max_chunk=None):
    async def main():
        loop = asyncio.get_running_loop()
        link, emu, plant = lpms_rig(cfg, factory, imp, max_chunk=max_chunk)
        samples = []
        dev = LpmsDevice(cfg, loop.time, transport=link, on_sample=samples.append)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [emu], seconds))
        report = await dev.start()
        await driver
        return report, dev.health(), samples, emu, link.traffic.digest()
    return vl.run(main(), start_time=50.0)


def test_lpms_device_start_up_and_streaming_against_the_emulator_is_deterministic():
    report, health, samples, emu, digest = _lpms_start()
    assert report.model == "LPMS-BE1" and report.firmware.startswith("BE1-")
    assert report.before.mask == 0x3882 and report.before.unit == AngleUnit.DEG
    assert set(report.changed) == {"output_fields", "stream_rate_hz", "units"}
    assert report.after.mask == mask_from_fields(IMU.output_fields)
    assert report.rate_ok and report.measured_rate_hz == pytest.approx(500.0, rel=1e-6)
    assert report.timestamp_rate_hz == pytest.approx(500.0, rel=1e-6)
    assert health.healthy and health.checksum_errors == 0 and health.dropped_samples == 0
    s = samples[-1]
    assert s.acc == pytest.approx((0.0, 0.0, 9.81), abs=1e-5)   # specific force at rest, float32
    assert s.gyro == (0.0, 0.0, 0.0) and s.quat == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert emu.counters.factory_reset_refused == 0 and emu.counters.flash_writes == 0
    assert _lpms_start()[4] == digest                          # byte-identical second run


def test_lpms_device_in_fixed16_reassembles_split_chunks():
    cfg = with_overrides(IMU, {"precision": "fixed16"})
    report, health, samples, emu, _ = _lpms_start(cfg, max_chunk=5, seconds=1.2)
    assert report.after.precision == Precision.FIXED16 and health.healthy
    assert samples[-1].acc[2] == pytest.approx(9.81, abs=GRAVITY / 1000)


def test_lpms_wrong_model_is_refused():
    with pytest.raises(LpmsDeviceError, match="model 'LPMS-IG1'"):
        _lpms_start(factory=LpmsFactory(model="LPMS-IG1"), seconds=1.0)


def _lpms_talk(frames, factory=LpmsFactory(), after=lambda emu: None):
    """Send raw frames to a fresh emulator; returns the frames it answered with."""
    emu = LpmsEmulator(factory)
    out = bytearray()
    emu.send = out.extend
    emu.sense(0.0, StaticPlant())
    out.clear()
    for f in frames:
        emu.receive(f)
    after(emu)
    return FrameParser().feed(bytes(out)), emu


def test_lpms_emulator_command_rules():
    sid = 1
    frames, emu = _lpms_talk([
        get_stream_freq(sid),                      # stream mode: GETs are refused
        bytes.fromhex("3A010005000000060" "00D0A"),   # command 5: factory reset, never answered
        goto_command_mode(sid),
        encode_u32(sid, Command.SET_STREAM_FREQ, 33),   # not a BE1 rate
        set_stream_freq(sid, 250),
        get_stream_freq(sid),
        get_sensor_model(sid),
        encode_frame(2, Command.GET_SENSOR_MODEL),      # another sensor's id: ignored
        get_uart_baudrate(sid),
    ])
    cmds = [f.command for f in frames]
    assert cmds == [1, 0, 1, 0, 35, 20, 131]
    assert reply_u32(frames[4]) == 250
    assert reply_text(frames[5]) == "LPMS-BE1" and len(frames[5].data) == 24
    assert reply_u32(frames[6]) == 921600
    assert emu.counters.factory_reset_refused == 1 and emu.counters.foreign_id == 1


def test_lpms_settings_survive_power_cycle_only_when_saved():
    sid = 1
    _, emu = _lpms_talk([goto_command_mode(sid), set_stream_freq(sid, 500)])
    emu.power_cycle()
    assert emu.settings.stream_rate_hz == 100 and emu.streaming
    _, emu = _lpms_talk([goto_command_mode(sid), set_stream_freq(sid, 500),
                         write_registers(sid, save_to_flash=True)])
    emu.power_cycle()
    assert emu.settings.stream_rate_hz == 500 and emu.counters.flash_writes == 1


def test_lpms_index_baud_encoding():
    frames, _ = _lpms_talk([goto_command_mode(1), get_uart_baudrate(1)],
                           LpmsFactory(baud_encoding="index", baud=460800))
    assert decode_baud_reply(reply_u32(frames[-1])) == (460800, "index")


@settings(max_examples=60, deadline=None)
@given(
    f=st.lists(st.floats(-150, 150), min_size=3, max_size=3),
    w=st.lists(st.floats(-30, 30), min_size=3, max_size=3),
    rv=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    precision=st.sampled_from([0, 1]),
    unit=st.sampled_from([0, 1]),
)
def test_lpms_packets_decode_to_the_reading(f, w, rv, precision, unit):
    from onboard.common import so3
    q = so3.quat_exp(np.array(rv))
    reading = ImuReading(0.0, tuple(f), tuple(w), (q[3], q[0], q[1], q[2]))
    mask = mask_from_fields(["acc_calibrated", "gyro_align_calibrated", "quaternion", "euler",
                               "linear_acc", "temperature"])
    emu = LpmsEmulator(LpmsFactory(mask=mask, precision=precision, unit=unit))
    sent = bytearray()
    emu.send = sent.extend

    class P(StaticPlant):
        def imu_reading(self):
            return reading

    emu.sense(0.0, P())
    frame = FrameParser().feed(bytes(sent))[0]
    s = PacketLayout(mask, precision, unit).decode(frame.data)
    fixed = precision == Precision.FIXED16
    acc_tol = GRAVITY / 1000 if fixed else 1e-4
    sat_f = np.clip(f, -16 * GRAVITY, 16 * GRAVITY)
    assert s.acc == pytest.approx(tuple(sat_f), abs=acc_tol)
    if fixed:    # int16 / divisor saturates at 327 (deg/s) or 327 rad/s: inside these ranges
        gyro_tol = (0.1 * DEG) if unit == 0 else 0.01
    else:
        gyro_tol = 1e-5
    assert s.gyro == pytest.approx(tuple(w), abs=gyro_tol)
    q_ours = so3.quat_normalize(q)
    got = np.array(s.quat)
    assert min(np.abs(got - q_ours).max(), np.abs(got + q_ours).max()) < (2e-4 if fixed else 1e-6)


def test_lpms_imperfections_reach_the_device():
    imp = LpmsImperfections(dropout_prob=0.05, corrupt_prob=0.02, gyro_bias=(0.01, -0.02, 0.0),
                            gyro_noise=0.002, seed=4)
    report, health, samples, emu, _ = _lpms_start(imp=imp, seconds=2.0)
    assert emu.counters.dropped > 0 and emu.counters.corrupted > 0
    assert health.dropped_samples >= emu.counters.dropped // 2      # counted from timestamps
    assert health.checksum_errors + health.resyncs > 0
    mean = np.mean([s.gyro for s in samples], axis=0)
    assert mean == pytest.approx((0.01, -0.02, 0.0), abs=0.002)


def test_lpms_latency_delays_samples_by_whole_periods():
    """A step in the reading appears `latency_samples` packets late."""
    class Step(StaticPlant):
        def imu_reading(self):
            g = 9.81 if self.time < 0.1 else 0.0
            return ImuReading(self.time, (0.0, 0.0, g), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    def first_zero(latency):
        async def main():
            emu = LpmsEmulator(LpmsFactory(stream_rate_hz=500, unit=1),
                               LpmsImperfections(latency_samples=latency))
            link = SimByteLink()
            link.attach(emu)
            got = []
            link.on_bytes = lambda b: got.append((asyncio.get_running_loop().time(), b))
            await link.open()
            await vl.run_lockstep(Step(), [emu], 0.2)
            parser = FrameParser()
            lay = PacketLayout(emu.settings.mask, emu.settings.precision, emu.settings.unit)
            for t, chunk in got:
                for fr in parser.feed(chunk):
                    if lay.decode(fr.data).acc[2] == 0.0:
                        return t
        return vl.run(main())

    assert first_zero(5) - first_zero(0) == pytest.approx(5 * 0.002, abs=1e-9)


# ---- AK60-6 ------------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(p=st.floats(-12.5, 12.5), v=st.floats(-45, 45), kp=st.floats(0, 500),
       kd=st.floats(0, 5), t=st.floats(-15, 15))
def test_ak_command_decode_inverts_the_driver_encoder(p, v, kp, kd, t):
    cmd = decode_command(CODEC, CODEC.encode_command(p, v, kp, kd, t))
    assert cmd.p == pytest.approx(p, abs=25 / 65535 + 1e-9)
    assert cmd.v == pytest.approx(v, abs=90 / 4095 + 1e-9)
    assert cmd.kp == pytest.approx(kp, abs=500 / 4095 + 1e-9)
    assert cmd.kd == pytest.approx(kd, abs=2 * 5 / 4095 + 1e-9)   # + the special-frame demotion
    assert cmd.t_ff == pytest.approx(t, abs=30 / 4095 + 1e-9)


def test_ak_reply_bytes_match_the_protocol_note_and_wrap():
    # ak60/PROTOCOL.md section 4: reply 01 80 00 7F F8 01 32 00 (p_u 32768, v_u 2047, t_u 2049, 0x32)
    p = 32768 * 25 / 65535 - 12.5 + 1e-9
    t = 2049 * 30 / 4095 - 15 + 1e-9
    v = 2047 * 90 / 4095 - 45 + 1e-9
    assert encode_reply(CODEC, 1, p, v, t, 0x32, 0) == bytes.fromhex("0180007FF8013200")
    # beyond +p_max the 16-bit field wraps (the firmware does not clamp position)
    wrapped = CODEC.decode_reply(encode_reply(CODEC, 1, 12.5 + 1.0, 0, 0, 65, 0))
    assert wrapped.position == pytest.approx(-12.5 + 1.0, abs=1e-3)
    assert len(encode_reply(CODEC, 1, 0, 0, 0, 65, 0, dlc=6)) == 6


def ak_rig(params=(AkMotorParams(seed=1), AkMotorParams(seed=2)), plant=None):
    bus = SimCanBus(record=True)
    tail = TailMotorsEmulator.from_config(AK, DIFF, params)
    tail.attach(bus)
    return bus, tail, plant or KinematicTail()


def test_ak_device_enable_command_reply_disable_in_lockstep():
    async def main():
        loop = asyncio.get_running_loop()
        bus, tail, plant = ak_rig()
        transport = sim_can_transport(bus, clock=loop.time)
        await transport.start()
        a = Ak60Device(transport, AK.motors[0], AK, clock=loop.time)
        b = Ak60Device(transport, AK.motors[1], AK, clock=loop.time)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [tail], 2.0))
        await asyncio.sleep(0.01)
        ma, mb = tail.motors
        # rest mode: a command is stored, answered, but gives no torque
        a.command(1.0, 0.0, 20.0, 1.0, 0.0)
        await asyncio.sleep(0.05)
        assert not ma.motor_mode and ma.torque == 0.0 and a.state is not None
        assert await a.enable() and await b.enable()
        assert ma.motor_mode and ma.command.kp == 0.0     # the device's zero command came first
        ra, rb = tail.differential.raw_angles(0.6, -0.2)  # hold pitch 0.6, yaw -0.2
        for _ in range(500):
            a.command(ra, 0.0, 40.0, 1.5, 0.0)
            b.command(rb, 0.0, 40.0, 1.5, 0.0)
            await asyncio.sleep(0.002)
        pitch, yaw, _, _ = plant.tail_joint_state()
        joints = tail.differential.joint_angles(a.state.position, b.state.position)
        counts = (ma.counters.frames_in, ma.counters.replies, a.counters.replies, a.counters.misses)
        assert await a.disable()
        assert not ma.motor_mode
        driver.cancel()
        transport.close()
        return (pitch, yaw), joints, counts, ma, bus.traffic.digest()

    (pitch, yaw), joints, counts, ma, digest = vl.run(main())
    assert pitch == pytest.approx(0.6, abs=0.01) and yaw == pytest.approx(-0.2, abs=0.01)
    assert joints == pytest.approx((pitch, yaw), abs=0.01)        # reported = true, via replies
    frames_in, replies, dev_replies, misses = counts
    assert frames_in == replies == dev_replies and misses == 0    # one reply per frame
    assert ma.temperature_c > 25.0
    assert vl.run(main())[4] == digest


def test_ak_torque_limit_speed_line_and_heating():
    # a command set directly (no frame): the firmware timeout, on by default, would zero it
    m = Ak60Emulator(AK.motors[0], AK, AkMotorParams(heating_c_per_nm2=6.0, thermal_tau_s=1.0, command_timeout_s=None))
    m.motor_mode = True
    m.command.t_ff = 14.0
    m.observe(0.0, 0.0, 0.0)
    assert m.compute_torque(0.001) == pytest.approx(9.0)           # peak, not t_max 15
    m.observe(0.0, 0.0, 41.87 / 2)
    assert m.compute_torque(0.001) == pytest.approx(4.5)           # half speed, half torque
    m.observe(0.0, 0.0, -10.0)
    assert m.compute_torque(0.001) == pytest.approx(9.0)           # braking is not limited
    for _ in range(20000):
        m.compute_torque(0.001)
    assert m.temperature_c == pytest.approx(25 + 6 * 81, rel=1e-3)
    assert m.error == 1                                            # over-temperature


def test_ak_emulator_set_zero_is_silent_then_reads_zero():
    async def main():
        loop = asyncio.get_running_loop()
        bus, tail, plant = ak_rig()
        plant.q = [0.7, 0.1]
        transport = sim_can_transport(bus, clock=loop.time)
        await transport.start()
        a = Ak60Device(transport, AK.motors[0], AK, clock=loop.time)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [tail], 3.0))
        await asyncio.sleep(0.01)
        a.command(0, 0, 0, 0, 0)
        await a.wait_reply()
        before = a.state.position
        assert transport.send(a.can_id, SET_ZERO, extended=False)
        await asyncio.sleep(0.5)
        a.command(0, 0, 0, 0, 0)                      # inside the silence: no reply
        got = await a.wait_reply(0.2)
        await asyncio.sleep(0.5)                      # past zero_silence_s (1 s)
        a.command(0, 0, 0, 0, 0)
        assert await a.wait_reply()
        driver.cancel()
        transport.close()
        return before, got, a.state.position, tail.motors[0].counters.during_zero

    before, got_during, after, during = vl.run(main())
    assert before == pytest.approx(0.8, abs=1e-3)     # raw a = pitch + yaw
    assert not got_during and during == 1
    assert after == pytest.approx(0.0, abs=1e-3)


def test_ak_faults_stop_answering_and_loss():
    async def main():
        loop = asyncio.get_running_loop()
        params = (AkMotorParams(reply_loss=0.3, seed=5), AkMotorParams(seed=6))
        bus, tail, plant = ak_rig(params)
        transport = sim_can_transport(bus, clock=loop.time)
        await transport.start()
        a = Ak60Device(transport, AK.motors[0], AK, clock=loop.time)
        b = Ak60Device(transport, AK.motors[1], AK, clock=loop.time)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [tail], 3.0))
        for _ in range(200):
            a.command(0, 0, 0, 0, 0)
            b.command(0, 0, 0, 0, 0)
            await asyncio.sleep(0.002)
        await asyncio.sleep(0.02)
        lost = (tail.motors[0].counters.lost_replies, a.counters.misses, a.answering)
        tail.motors[1].answering = False
        for _ in range(5):
            b.command(0, 0, 0, 0, 0)
            await asyncio.sleep(0.002)
        await asyncio.sleep(0.02)
        driver.cancel()
        transport.close()
        return lost, b.answering

    (lost, misses, a_answering), b_answering = vl.run(main())
    # the driver retires the OLDEST outstanding command per reply, so with 2 ms commands and a
    # 10 ms reply timeout a lost reply is often absorbed by the next one: misses <= lost
    assert 30 < lost < 90 and 0 < misses <= lost
    assert not b_answering


# ---- VESC ------------------------------------------------------------------------------------

def test_vesc_status_bytes_match_the_protocol_note():
    arb, data = encode_status(10, 1, erpm=3000, current=5.0, duty=0.1, temp_fet=0, temp_motor=0,
                              current_in=0, pid_pos=0, tachometer=0, v_in=0)
    assert arb == 0x090A and data == bytes.fromhex("00000BB800320064")
    arb5, data5 = encode_status(10, 5, erpm=0, current=0, duty=0, temp_fet=0, temp_motor=0,
                                current_in=0, pid_pos=0, tachometer=-1234, v_in=24.0)
    assert decode_status(arb5, data5) == Status5(10, -1234, 24.0) and len(data5) == 8


def _length_tick(dev: VescDevice, ctl: LengthController) -> None:
    """The daemon's tick for the tail length: step the controller, send its set-point."""
    setpoint = ctl.update(dev.clock(), dev.telemetry)
    if setpoint is not None:
        dev.send(setpoint)
    dev.tick()


def _controller(cfg=VESC) -> LengthController:
    return LengthController.from_config(cfg, (0.12, 0.49), status_timeout_s=0.2)


def vesc_rig(cfg=VESC, params=VescParams(), plant=None):
    bus = SimCanBus(record=True)
    emu = VescEmulator(cfg, params)
    bus.attach(emu)
    return bus, emu, plant or KinematicTail()


def test_vesc_device_over_can_status_comm_and_length_loop():
    async def main():
        loop = asyncio.get_running_loop()
        bus, emu, plant = vesc_rig()
        transport = sim_can_transport(bus, clock=loop.time)
        await transport.start()
        dev = VescDevice(VESC, clock=loop.time, can_transport=transport)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [emu], 3.0))
        await asyncio.sleep(0.1)
        rate = dev.counters.status_frames / 0.1 / 3          # three status kinds
        fw = await dev.fw_version()
        values = await dev.request_values()
        dev.set_length_reference(0.49)
        ctl = _controller()
        ctl.retract(2.0)
        for _ in range(150):
            _length_tick(dev, ctl)
            await asyncio.sleep(0.005)
        result = (rate, fw, values, dev.length, ctl.at_target(dev.telemetry), plant.length,
                  emu.tachometer, ctl.stalled)
        driver.cancel()
        transport.close()
        return result, bus.traffic.digest()

    (rate, fw, values, length, at_target, true_len, tacho, stalled), digest = vl.run(main())
    assert rate == pytest.approx(50.0, rel=0.15)
    assert fw is not None and (fw.major, fw.minor) == (6, 2)
    assert values is not None and values.controller_id == 10 and values.tachometer == 0
    assert at_target and not stalled
    assert length == pytest.approx(0.12, abs=VESC.length_tolerance)
    assert true_len == pytest.approx(length, abs=1e-3)
    assert tacho > 0      # extend_positive false: counts grow while retracting
    assert vl.run(main())[1] == digest


class MassiveSlide(KinematicTail):
    """The slide carries the tail's 1.25 kg end mass; the speeds the drive set are recorded."""

    def __init__(self):
        super().__init__()
        self.speeds = []

    def length_mass(self):
        return 1.25

    def set_length_drive(self, position, velocity):
        super().set_length_drive(position, velocity)
        self.speeds.append(velocity)


def test_vesc_drive_accelerates_the_slide_no_faster_than_its_force_allows():
    async def main():
        loop = asyncio.get_running_loop()
        bus, emu, plant = vesc_rig(plant=MassiveSlide())
        transport = sim_can_transport(bus, clock=loop.time)
        await transport.start()
        dev = VescDevice(VESC, clock=loop.time, can_transport=transport)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [emu], 1.0))
        await asyncio.sleep(0.05)                   # status frames: the tachometer is known
        dev.set_length_reference(0.49)
        ctl = _controller()
        ctl.retract(2.0)
        for _ in range(60):
            _length_tick(dev, ctl)
            await asyncio.sleep(0.002)
        driver.cancel()
        transport.close()
        return np.array(plant.speeds), emu.params.force_limit_n

    speeds, force = vl.run(main())
    accel = np.abs(np.diff(speeds)) / 0.001
    assert accel.max() <= force / 1.25 * (1 + 1e-9)        # 80 m/s^2: a 100 N drive on 1.25 kg
    assert np.abs(speeds).max() > 1.5                      # and it still gets up to speed


def test_vesc_stall_under_load_and_timeout_release():
    async def main():
        loop = asyncio.get_running_loop()
        plant = KinematicTail(load=150.0)                    # above the 100 N drive limit
        bus, emu, _ = vesc_rig(plant=plant)
        transport = sim_can_transport(bus, clock=loop.time)
        await transport.start()
        dev = VescDevice(VESC, clock=loop.time, can_transport=transport)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [emu], 5.0))
        await asyncio.sleep(0.05)
        dev.set_length_reference(0.49)
        ctl = _controller()
        ctl.retract(2.0)
        for _ in range(40):
            _length_tick(dev, ctl)
            await asyncio.sleep(0.005)
        stalled = (ctl.stalled, plant.length, dev.telemetry.current, emu.stalled)
        plant.load = 0.0
        dev.set_rpm(20000)                    # load gone: retracts (positive ERPM, counts up)
        await asyncio.sleep(0.05)
        moving = emu.mode, abs(emu.speed)
        await asyncio.sleep(1.2)                             # no keep-alive: firmware timeout
        released = emu.mode, emu.counters.timeouts, emu.speed
        driver.cancel()
        transport.close()
        return stalled, moving, released

    (dev_stalled, length, current, emu_stalled), (mode, speed), released = vl.run(main())
    assert dev_stalled and emu_stalled and length == pytest.approx(0.49)
    assert current == pytest.approx(VESC.current_limit)
    assert mode == "rpm" and speed > 0.5
    assert released == ("release", 1, 0.0)


def test_vesc_device_over_uart_link():
    async def main():
        loop = asyncio.get_running_loop()
        cfg = with_overrides(VESC, {"transport": "uart"})
        link = SimByteLink("sim:vesc", cfg.uart_baud, max_chunk=7, record=True)
        emu = VescEmulator(cfg, VescParams(status_messages=()))
        link.attach(emu)
        plant = KinematicTail()
        dev = VescDevice(cfg, clock=loop.time, serial=link)
        await link.open()
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [emu], 3.0))
        fw = await dev.fw_version()
        for _ in range(10):
            dev.tick()
            await asyncio.sleep(0.02)
        dev.set_length_reference(0.49)
        ctl = _controller(cfg)
        ctl.hold(0.3)
        for _ in range(100):
            _length_tick(dev, ctl)
            await asyncio.sleep(0.01)
        driver.cancel()
        return fw, dev.length, plant.length, dev.parser.counters, link.traffic.digest()

    fw, length, true_len, pc, digest = vl.run(main())
    assert fw is not None and fw.hw_name == "60"
    assert length == pytest.approx(0.3, abs=VESC.length_tolerance + 0.01)
    assert true_len == pytest.approx(length, abs=2e-3)
    assert pc.crc_errors == 0 and pc.packets > 10
    assert vl.run(main())[4] == digest


@settings(max_examples=100, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=8), max_size=30), st.binary(max_size=200))
def test_emulators_survive_any_frames_and_bytes(frames, blob):
    vesc = VescEmulator(VESC)
    ak = Ak60Emulator(AK.motors[0], AK)
    lpms = LpmsEmulator()
    out = []
    vesc.emit = ak.emit = out.append
    vesc.send = lpms.send = out.append
    for i, data in enumerate(frames):
        for ext in (True, False):
            msg = can.Message(arbitration_id=(i * 0x101) & (0x1FFFFFFF if ext else 0x7FF),
                              data=data, is_extended_id=ext, check=False)
            vesc.on_frame(msg)
            ak.on_frame(msg)
    vesc.receive(blob)
    lpms.receive(blob)
    assert all(isinstance(o, (bytes, can.Message)) for o in out)


# ---- legs ------------------------------------------------------------------------------------

class LegPlant:
    def __init__(self):
        self.q = np.zeros(12)
        self.dq = np.zeros(12)
        self.tau = None

    def leg_state(self):
        return self.q, self.dq

    def set_leg_torques(self, tau):
        self.tau = np.asarray(tau)


def test_leg_servos_pd_limit_and_bad_commands():
    legs = LegServos(33.5)
    plant = LegPlant()
    legs.actuate(plant)
    assert not plant.tau.any()                      # passive before the first command
    legs.set_gains(60.0, 2.0)
    legs.set_posture([0.0, 0.5, -1.8] * 4)
    plant.dq[:] = 1.0
    legs.actuate(plant)
    assert plant.tau[1] == pytest.approx(60 * 0.5 - 2.0)
    assert plant.tau[2] == pytest.approx(-33.5)     # 60 * -1.8 - 2 = -110: limited
    for bad in ([0.0] * 11, [math.nan] * 12):
        with pytest.raises(ValueError):
            legs.set_posture(bad)
    with pytest.raises(ValueError):
        legs.set_gains(-1.0, 0.0)
    assert legs.target[1] == 0.5                    # the bad commands changed nothing


# ---- LPMS link faults ------------------------------------------------------------------------

def test_lpms_baud_mismatch_is_diagnosed():
    with pytest.raises(LpmsDeviceError, match="baud mismatch"):
        _lpms_start(factory=LpmsFactory(baud=115200), seconds=4.0)


def test_lpms_device_reconfigures_after_unplug_and_power_loss():
    async def main():
        loop = asyncio.get_running_loop()
        link, emu, plant = lpms_rig()
        dev = LpmsDevice(IMU, loop.time, transport=link)
        driver = asyncio.ensure_future(vl.run_lockstep(plant, [emu], 6.0))
        await dev.start()
        await asyncio.sleep(0.2)
        link.unplug("USB adapter gone")
        emu.power_cycle()                       # the sensor lost power with the adapter
        unplugged = dev.state.value, emu.settings.stream_rate_hz
        await asyncio.sleep(0.3)
        link.replug()
        await asyncio.sleep(2.5)
        driver.cancel()
        return unplugged, dev.health(), emu.settings.stream_rate_hz

    (state, rate_after_loss), health, rate = vl.run(main())
    assert state == "starting" and rate_after_loss == 100     # factory rate after power loss
    assert health.healthy and health.reconnects == 1 and rate == 500


# ---- the whole set, wired for the daemon ----------------------------------------------------

def test_daemon_starts_against_the_emulator_set_in_lockstep_deterministically():
    """The seam check: the unchanged onboard Daemon on EmulatorSet.lockstep_transports()."""
    from onboard.config import load_onboard
    from onboard.app.daemon import Daemon, Transports
    from sim_harness.emulators import EmulatorSet
    from sim_harness.plant import Plant

    cfg = load_onboard()

    async def main():
        loop = asyncio.get_running_loop()
        emus = EmulatorSet.from_config(cfg)
        wiring = emus.lockstep_transports(loop.time)
        plant = Plant(cfg.robot)
        plant.reset(height=20.0, length=cfg.robot.tail.length_range[0])
        daemon = Daemon(cfg, clock=loop.time, legs=emus.legs,
                        transports=Transports(wiring.imu, wiring.can, wiring.vesc_uart))
        driver = asyncio.ensure_future(vl.run_lockstep(plant, emus.devices, 3.0))
        await daemon.start()
        ready_at = loop.time()
        runner = asyncio.ensure_future(daemon.run())
        await asyncio.sleep(0.3)
        status = daemon.status()
        daemon.stop()
        await runner
        driver.cancel()
        return (ready_at, status, [m.motor_mode for m in emus.tail.motors],
                emus.lpms.settings.stream_rate_hz, wiring.digest())

    ready_at, status, modes, rate, digest = vl.run(main())
    assert ready_at < 1.5 and status.imu_rate_hz == pytest.approx(500.0)
    assert status.counters["ticks"] >= 140 and status.counters["tick_errors"] == 0
    assert status.tail_length == pytest.approx(0.12)
    assert modes == [False, False] and rate == 500            # stop() left the motors limp
    assert vl.run(main())[4] == digest


def test_ak_command_timeout_is_on_by_default_and_zeroes_the_command():
    """Like the MIT firmware's counter: no frame for command_timeout_s -> no torque, until the next."""
    assert AkMotorParams().command_timeout_s == pytest.approx(0.025)
    m = Ak60Emulator(AK.motors[0], AK, AkMotorParams())
    m.motor_mode = True
    codec = MitCodec.from_config(AK)
    frame = can.Message(arbitration_id=m.can_id, data=codec.encode_torque(3.0), is_extended_id=False)
    m.observe(0.0, 0.0, 0.0)
    m.on_frame(frame)
    assert m.compute_torque(0.001) == pytest.approx(3.0, abs=0.01)
    m.observe(0.02, 0.0, 0.0)
    assert m.compute_torque(0.001) == pytest.approx(3.0, abs=0.01)     # within the timeout
    m.observe(0.03, 0.0, 0.0)
    assert m.compute_torque(0.001) == 0.0 and m.counters.timeouts == 1
    m.on_frame(frame)
    assert m.compute_torque(0.001) == pytest.approx(3.0, abs=0.01)     # the next frame restores it
