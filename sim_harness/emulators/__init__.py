"""Device emulators that speak each device's real wire protocol (see the harness design).

Every emulator is a SimDevice for the lockstep / real-time drivers of
sim_harness.virtual_loop: `actuate(plant)` before the physics step, `sense(t, plant)` after it.
Byte devices expose `receive(bytes)` and a `send` callback (set by the link they are attached
to); CAN devices expose `on_frame(msg)` and an `emit` callback (set by the bus).
"""

from sim_harness.emulators.ak60_emu import Ak60Emulator, AkMotorParams, TailMotorsEmulator
from sim_harness.emulators.legs_emu import LegServos
from sim_harness.emulators.lpms_emu import (ImuReading, LpmsEmulator, LpmsFactory,
                                            LpmsImperfections, resting_reading)
from sim_harness.emulators.vesc_emu import VescEmulator, VescParams

__all__ = [
    "Ak60Emulator", "AkMotorParams", "TailMotorsEmulator", "LegServos", "ImuReading",
    "LpmsEmulator", "LpmsFactory", "LpmsImperfections", "resting_reading", "VescEmulator",
    "VescParams",
]
