"""Cost of the drivers' codecs per control tick on this machine.

One tick's codec work: one LPMS-BE1 frame parsed and its data packet decoded (the configured
fields and precision), two AK60-6 replies decoded, one VESC status frame decoded and three
commands encoded (two MIT commands, one VESC SET_RPM). Also the same traffic through the
device layer (transport dispatch -> device handler -> state record) and one UART
COMM_GET_VALUES reply parsed. Anchor: the 2 ms control period at 500 Hz.
Each figure is the median / p99 of individually timed calls (includes ~0.1 us timer overhead).
"""
from __future__ import annotations

import time
from pathlib import Path

import can

from host_tools.bench import Figure, format_row, per_call_us
from onboard.drivers.lpms.commands import Command, encode_frame
from onboard.drivers.lpms.lpbus import FrameParser
from onboard.drivers.lpms.packets import FIELD_BY_NAME, AngleUnit, PacketLayout, Precision
from onboard.drivers.lpms.packets import encode_packet as encode_imu_packet
from onboard.drivers.vesc import can_frames as vesc_can
from onboard.drivers.vesc.comm import parse_get_values
from onboard.drivers.vesc.framing import UartPacketParser, encode_packet
from onboard.drivers.ak60.codec import MitCodec
from onboard.drivers.ak60.device import Ak60Device
from onboard.transports.can import CanTransport
from onboard.config import load_device
from onboard.drivers.vesc.device import VescDevice

PERIOD_US = 2000.0
CFG = Path(__file__).resolve().parents[2] / "firmware_cfg" / "devices"




def _imu_frame(imu) -> tuple[bytes, PacketLayout]:
    """One streamed frame as the configured sensor sends it (level, at rest)."""
    layout = PacketLayout(imu.output_mask, Precision.FLOAT32 if imu.precision == "float32"
                               else Precision.FIXED16, AngleUnit.RAD)
    values = {"acc_calibrated": (0.0, 0.0, -1.0), "gyro_align_calibrated": (0.01, -0.02, 0.03),
              "quaternion": (1.0, 0.0, 0.0, 0.0)}
    data = encode_imu_packet(layout, 1234, {n: values.get(n, (0.0,) * FIELD_BY_NAME[n].count)
                                             for n in layout.fields})
    return encode_frame(imu.sensor_id, Command.GET_IMU_DATA, data), layout


def _codec_tick():
    imu_frame, layout = _imu_frame(load_device("imu", CFG / "lpms_be1.yaml"))
    parser = FrameParser()
    ak = load_device("tail_motors", CFG / "ak60_6.yaml")
    codec = MitCodec.from_config(ak)
    reply_a = bytes.fromhex("01 80 00 7F F8 01 32 00")
    reply_b = bytes.fromhex("02 7F 00 80 08 01 33 00")
    status_id, status = 0x090A, bytes.fromhex("00 00 0B B8 00 32 00 64")
    decode, encode = codec.decode_reply, codec.encode_command
    decode_status, set_rpm = vesc_can.decode_status, vesc_can.can_set_rpm

    def tick():
        for frame in parser.feed(imu_frame):
            layout.decode(frame.data)
        decode(reply_a)
        decode(reply_b)
        decode_status(status_id, status)
        encode(0.1, 0.0, 0.0, 0.05, 1.2)
        encode(-0.2, 0.0, 0.0, 0.05, -0.7)
        set_rpm(10, 12000.0)
    return tick


def _device_tick():
    ak = load_device("tail_motors", CFG / "ak60_6.yaml")
    vcfg = load_device("vesc", CFG / "vesc.yaml")
    transport = CanTransport(can.Bus(interface="virtual", channel="bench-can-codecs"),
                             clock=time.monotonic)
    a = Ak60Device(transport, ak.motors[0], ak, clock=time.monotonic)
    Ak60Device(transport, ak.motors[1], ak, clock=time.monotonic)
    VescDevice(vcfg, clock=time.monotonic, can_transport=transport)
    msgs = [can.Message(arbitration_id=0, data=bytes.fromhex("01 80 00 7F F8 01 32 00"),
                        is_extended_id=False),
            can.Message(arbitration_id=0, data=bytes.fromhex("02 7F 00 80 08 01 33 00"),
                        is_extended_id=False),
            can.Message(arbitration_id=0x090A, data=bytes.fromhex("00 00 0B B8 00 32 00 64"),
                        is_extended_id=True)]
    dispatch = transport.dispatch

    def tick():
        for m in msgs:
            dispatch(m)
        a._outstanding.clear()     # no commands are sent in this loop: keep the queue empty
    return tick, transport


def _uart_values():
    frame = encode_packet(bytes([4]) + bytes(73))
    parser = UartPacketParser()

    def parse():
        for payload in parser.feed(frame):
            parse_get_values(payload)
    return parse


def run() -> list[Figure]:
    figures = []
    med, p99 = per_call_us(_codec_tick())
    figures += [
        Figure("codecs: 1 IMU frame+2 AK+1 VESC decoded, 3 encoded", med, "us", "2 ms tick",
               PERIOD_US, "median"),
        Figure("codecs: same, p99", p99, "us", "2 ms tick", PERIOD_US, "p99"),
    ]
    tick, transport = _device_tick()
    med, p99 = per_call_us(tick)
    transport.close()
    figures += [
        Figure("can devices: dispatch 2 AK replies + 1 status", med, "us", "2 ms tick",
               PERIOD_US, "median"),
        Figure("can devices: same, p99", p99, "us", "2 ms tick", PERIOD_US, "p99"),
    ]
    med, p99 = per_call_us(_uart_values(), calls=5000)
    figures += [
        Figure("vesc uart: frame+parse GET_VALUES reply", med, "us", "2 ms tick", PERIOD_US,
               "median"),
        Figure("vesc uart: same, p99", p99, "us", "2 ms tick", PERIOD_US, "p99"),
    ]
    return figures


if __name__ == "__main__":
    for f in run():
        print(format_row(f))
