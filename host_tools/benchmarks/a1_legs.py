"""Cost of the A1 leg link per control tick on this machine (anchor: the issue's 20 us budget).

One tick of the leg link: the newest LowState datagram handled as it arrives (size, CRC,
levelFlag, the fields copied out, the guard's power check) and one LowCmd sent. Two figures:
the command unchanged (the steady case: the device re-sends the bytes it encoded last) and the
command re-encoded every tick (clamping, fixed point, CRC), the worst case. Also one CRC of a
LowState with the per-position table against the fact sheet's pure-Python byte-table loop.
Median / p99 of individually timed calls (host_tools.bench.per_call_us).
"""
from __future__ import annotations

import struct

import numpy as np

from host_tools.bench import Figure, format_row, per_call_us
from onboard.config import load_onboard
from onboard.drivers.a1.codec import STATE_CRC, StateEncoder
from onboard.drivers.a1.crc import POLY
from onboard.drivers.a1.device import A1Legs, LegCommand

BUDGET_US = 20.0


class _Sink:
    """A transport that takes the datagram and does nothing (the socket's cost is not the link's)."""

    address = "bench"
    on_datagram = None

    def send(self, data: bytes) -> bool:
        return True


def _python_crc():
    table = []
    for i in range(256):
        c = i << 24
        for _ in range(8):
            c = ((c << 1) ^ POLY if c & 0x80000000 else c << 1) & 0xFFFFFFFF
        table.append(c)

    def crc(frame: bytes) -> int:
        c = 0xFFFFFFFF
        for i in range(0, 764, 4):
            for b in (frame[i + 3], frame[i + 2], frame[i + 1], frame[i]):
                c = ((c << 8) & 0xFFFFFFFF) ^ table[(c >> 24) ^ b]
        return c
    return crc


def run() -> list[Figure]:
    cfg = load_onboard()
    legs = A1Legs(cfg.leg_link, cfg.robot.legs, lambda: 0.0, _Sink())
    posture = np.tile([0.0, 1.1, -2.2], 4)
    state = StateEncoder().encode(q=posture, dq=np.linspace(-1, 1, 12), tau_est=np.linspace(-5, 5, 12),
                                  foot_force=(10, 12, 9, 11), accelerometer=(0.1, 0.0, 9.8), tick=123456)
    legs.apply(LegCommand(tuple(posture), 60.0, 2.0))

    def steady() -> None:
        legs._on_datagram(state)
        legs.tick(0.0)

    def changing() -> None:
        legs._frame = None            # what a new command or a trip does: the next tick encodes
        legs._on_datagram(state)
        legs.tick(0.0)

    python_crc = _python_crc()
    assert python_crc(state) == STATE_CRC(state) == struct.unpack_from("<I", state, 767)[0]
    s50, s99 = per_call_us(steady)
    c50, c99 = per_call_us(changing)
    t50, _ = per_call_us(lambda: STATE_CRC(state))
    p50, _ = per_call_us(lambda: python_crc(state), calls=2000)
    return [
        Figure("A1 leg link per tick, p50 (command unchanged)", s50, "us", "budget", BUDGET_US, f"p99 {s99:.1f} us"),
        Figure("A1 leg link per tick, p50 (command re-encoded)", c50, "us", "budget", BUDGET_US, f"p99 {c99:.1f} us"),
        Figure("A1 LowState CRC, table + numpy, p50", t50, "us", "python byte-table loop", p50),
    ]


if __name__ == "__main__":
    for f in run():
        print(format_row(f))
