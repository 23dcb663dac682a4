"""The SDK's client-side `Safety` (unitree_legged_sdk safety.h), on the Pi before every command.

What it keeps from the SDK (PROTOCOL.md section 5): commanded angles clamped inside the joint
ranges (`PositionLimit`, here with PositionProtect's margin), the feed-forward torque bounded
(the SDK never clamps it; the wire would carry 128 N m), a power counter over the measured
sum |tauEst dq| (`PowerProtect`: up per frame above the bound, down per frame below, trip when
it passes `power_count`) and optionally the measured-angle check (`PositionProtect`). What it
changes: a trip never exits the process. It latches a named reason; the device then commands
the limp, damped posture (no stiffness, joint damping) until `reset`, and the daemon faults.
Arrays are in the SDK's motor order (3 leg + joint, legs FR, FL, RR, RL).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from onboard.drivers.a1.codec import LegStateFrame

if TYPE_CHECKING:
    from onboard.config import A1LinkConfig, LegsConfig

SDK_LEGS = ("FR", "FL", "RR", "RL")        # wire order (quadruped.h)
JOINTS = ("hip", "thigh", "calf")
_RIGHT = ("FR", "RR")


def joint_ranges(legs: LegsConfig) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per wire slot: right hips mirrored as the SDK's PositionLimit does."""
    lo, hi = np.empty(12), np.empty(12)
    for i, leg in enumerate(SDK_LEGS):
        h0, h1 = legs.hip_range
        lo[3 * i], hi[3 * i] = (-h1, -h0) if leg in _RIGHT else (h0, h1)
        lo[3 * i + 1], hi[3 * i + 1] = legs.thigh_range
        lo[3 * i + 2], hi[3 * i + 2] = legs.calf_range
    return lo, hi


def slot_name(i: int) -> str:
    return f"{SDK_LEGS[i // 3]} {JOINTS[i % 3]}"


class LegGuard:
    """Clamps for the command, the power counter and the latched trip of one leg link."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, margin: float, torque_limit: float,
                 power_limit_w: float, power_count: int, position_protect: bool) -> None:
        self.lo, self.hi = lo + margin, hi - margin
        if (self.lo >= self.hi).any():
            raise ValueError(f"leg_link.position_margin {margin} rad leaves no joint range")
        self.torque_limit = torque_limit
        self.power_limit_w = power_limit_w
        self.power_count = power_count
        self.position_protect = position_protect
        self.wcount = 0
        self.peak_power_w = 0.0
        self.trip = ""

    @classmethod
    def from_config(cls, link: A1LinkConfig, legs: LegsConfig) -> "LegGuard":
        lo, hi = joint_ranges(legs)
        return cls(lo, hi, link.position_margin, link.torque_limit, link.power_limit_w, link.power_count,
                   link.position_protect)

    def clamp_q(self, q: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(q, self.lo), self.hi)

    def clamp_tau(self, tau: np.ndarray) -> np.ndarray:
        return np.clip(tau, -self.torque_limit, self.torque_limit)

    def check(self, s: LegStateFrame) -> str:
        """One measured frame: the power counter and (if on) the angle check; the trip, or ""."""
        power = float(np.dot(np.abs(s.tau_est), np.abs(s.dq)))
        if power > self.peak_power_w:
            self.peak_power_w = power
        if power > self.power_limit_w:
            self.wcount = min(10, self.wcount + 1)
        elif self.wcount:
            self.wcount -= 1
        if self.trip:
            return self.trip
        if self.wcount > self.power_count:
            self.trip = (f"leg power protection: {power:.0f} W (sum |tauEst dq| of 12 joints) above "
                         f"leg_link.power_limit_w = {self.power_limit_w:g} W for {self.wcount} frames")
        elif self.position_protect:
            bad = np.flatnonzero((s.q < self.lo) | (s.q > self.hi))
            if bad.size:
                i = int(bad[0])
                self.trip = (f"leg position protection: {slot_name(i)} at {s.q[i]:.3f} rad, outside "
                             f"[{self.lo[i]:.3f}, {self.hi[i]:.3f}] (joint range less leg_link.position_margin)")
        return self.trip

    def reset(self) -> None:
        self.wcount = 0
        self.trip = ""
