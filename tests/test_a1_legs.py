"""The A1 leg link: the device against the wire-level emulator (lockstep datagram link and a real
loopback UDP socket), its counters, start-up check, guard and trips; the emulator's motor law,
what it refuses, its reply patterns and command-loss behaviours."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from onboard.config import load_onboard, with_overrides
from onboard.control.leg_postures import LegPostures
from onboard.drivers.a1 import codec as C
from onboard.drivers.a1.device import A1Legs, LegCommand, wire_order
from onboard.drivers.a1.guard import LegGuard, joint_ranges
from onboard.transports.udp import UdpTransport
from sim_harness import virtual_loop as vl
from sim_harness.emulators.a1_legs_emu import BRAKE_KD, A1LegsEmulator, LegImperfections
from sim_harness.sim_transports import SimDatagramLink
from sim_harness.udp_peer import UdpPeer

CFG = load_onboard()
LINK, LEGS = CFG.leg_link, CFG.robot.legs
POSTURES = LegPostures.from_config(LEGS)


class LegPlant:
    """12 joints integrating the applied torque on a small inertia; feet loaded on request."""

    dt = 0.001

    def __init__(self, q0=None) -> None:
        self.q = np.array(POSTURES.flight.posture)[wire_order(LEGS.order)] if q0 is None else np.array(q0, float)
        self.dq = np.zeros(12)
        self.tau = np.zeros(12)
        self.feet = np.zeros(4)
        self.time = 0.0

    def leg_state(self):
        return self.q.copy(), self.dq.copy()

    def set_leg_torques(self, tau) -> None:
        self.tau = np.asarray(tau, dtype=float)

    def foot_forces(self):
        return self.feet.copy()

    def imu_reading(self):
        from sim_harness.emulators.lpms_emu import resting_reading
        return resting_reading(self.time)

    def step(self) -> None:
        self.dq += self.tau / 0.05 * self.dt
        self.q += self.dq * self.dt
        self.time += self.dt


def lockstep(body, link=LINK, imp=None, seconds=1.0):
    async def main():
        loop = asyncio.get_running_loop()
        emu = A1LegsEmulator(link, LEGS.torque_limit, imp, clock=loop.time)
        wire = SimDatagramLink(record=True)
        wire.attach(emu)
        dev = A1Legs(link, LEGS, loop.time, wire)
        plant = LegPlant()
        driver = loop.create_task(vl.run_lockstep(plant, [emu], seconds + 1.0))
        try:
            return await body(dev, emu, plant, wire)
        finally:
            driver.cancel()
    return vl.run(main())


async def ticks(dev, seconds, period=0.002):
    loop = asyncio.get_running_loop()
    for _ in range(int(round(seconds / period))):
        dev.tick(loop.time())
        await asyncio.sleep(period)


def test_start_up_needs_valid_state_frames_then_the_posture_is_held() -> None:
    async def body(dev, emu, plant, wire):
        assert await dev.start() and dev.healthy
        assert dev.counters.states >= LINK.startup_frames and emu.counters.refused == 0
        assert "(per_command;" in dev.reply_pattern_seen()
        dev.apply(POSTURES.flight)
        plant.q += 0.05                              # pushed off the posture
        await ticks(dev, 0.5)
        target = np.array(POSTURES.flight.posture)[wire_order(LEGS.order)]
        assert np.allclose(plant.q, target, atol=2e-3)
        assert dev.counters.stale_ticks == 0 and dev.counters.send_failures == 0
        assert np.allclose(dev.reading.state.q, plant.q, atol=5e-3)
        return dev.counters.commands
    assert lockstep(body) > 250


def test_a_silent_board_leaves_the_legs_unhealthy() -> None:
    async def body(dev, emu, plant, wire):
        emu.imp.replies_stopped = True
        assert not await dev.start()
        await ticks(dev, 0.05)
        return dev.counters
    c = lockstep(body)
    assert c.states == 0 and c.stale_ticks == 25 and c.commands > 25


def test_bad_frames_are_refused_and_counted_by_kind() -> None:
    async def body(dev, emu, plant, wire):
        await dev.start()
        good = C.StateEncoder().encode(q=plant.q)
        before = dev.reading
        wrong_flag = C.StateEncoder()
        wrong_flag.frame["level_flag"] = 0
        for data in (good[:-1], good + b"\0", bytes(771), bytearray(good[:100]) + bytes([good[100] ^ 4]) + good[101:],
                     wrong_flag.encode(q=plant.q), C.CommandEncoder().encode(10, 0, 0, 0, 0, 0)):
            wire.to_host(bytes(data))
        await asyncio.sleep(0)
        return dev.counters, before is dev.reading or dev.reading.t == before.t
    c, unchanged = lockstep(body, imp=LegImperfections())
    assert (c.wrong_size, c.crc_errors, c.wrong_level_flag) == (3, 2, 1) and unchanged


def test_corrupted_and_lost_frames_are_counted() -> None:
    async def body(dev, emu, plant, wire):
        await dev.start()
        await ticks(dev, 0.4)
        return dev.counters, emu.counters
    c, e = lockstep(body, imp=LegImperfections(corrupt_prob=0.2, loss_prob=0.1, seed=3))
    assert c.crc_errors == e.corrupted > 10 and e.lost_in + e.lost_out > 10
    assert c.states == e.replies - e.corrupted


def test_the_guard_clamps_the_command_into_the_range_with_margin() -> None:
    lo, hi = joint_ranges(LEGS)
    g = LegGuard.from_config(LINK, LEGS)
    q = g.clamp_q(np.full(12, 10.0))
    assert np.allclose(q, hi - LINK.position_margin)
    assert np.allclose(g.clamp_q(np.full(12, -10.0)), lo + LINK.position_margin)
    assert np.allclose(g.clamp_tau(np.full(12, 50.0)), LINK.torque_limit)

    async def body(dev, emu, plant, wire):
        await dev.start()
        dev.apply(LegCommand(tuple([0.0, 5.0, 0.0] * 4), 30.0, 1.0))
        await ticks(dev, 0.01)
        return emu.cmd
    cmd = lockstep(body)
    assert np.allclose(cmd.q[1::3], np.float32(LEGS.thigh_range[1] - LINK.position_margin))
    assert np.allclose(cmd.q[2::3], np.float32(LEGS.calf_range[1] - LINK.position_margin))


def test_power_protection_trips_to_the_limp_damped_command_and_never_exits() -> None:
    link = with_overrides(LINK, {"power_limit_w": 50.0})

    async def body(dev, emu, plant, wire):
        await dev.start()
        dev.apply(LegCommand(tuple([0.0, 2.5, -1.0] * 4), 60.0, 0.5))   # a hard swing
        await ticks(dev, 0.2)
        limp, fault = emu.cmd, dev.fault
        dev.reset()
        await ticks(dev, 0.004)
        return fault, limp, dev.counters.trips, emu.cmd
    fault, limp, trips, after = lockstep(body, link=link)
    assert "power protection" in fault and "leg_link.power_limit_w = 50 W" in fault and trips == 1
    assert (limp.kp == 0).all() and (limp.kd == link.limp_kd).all() and (limp.q == C.POS_STOP_F).all()
    assert (after.kp == 60).all()                    # reset (disarm): the command again


def test_position_protection_when_enabled() -> None:
    link = with_overrides(LINK, {"position_protect": True})
    g = LegGuard.from_config(link, LEGS)
    s = C.decode_state(C.StateEncoder().encode(q=[0.0, 1.0, -2.69] * 4))
    assert "FR calf at -2.690 rad" in g.check(s)


def test_commands_go_out_at_the_configured_rate() -> None:
    link = with_overrides(LINK, {"rate_hz": 250.0})

    async def body(dev, emu, plant, wire):
        dev.set_command_divider(500.0)
        await dev.start()
        before = dev.counters.commands
        await ticks(dev, 0.2)
        return dev.counters.commands - before
    assert lockstep(body, link=link) == 50


# ---------------------------------------------------------------- the emulator ------------
def frame(mode=10, q=0.0, dq=0.0, tau=0.0, kp=0.0, kd=0.0):
    return C.CommandEncoder().encode(mode, q, dq, tau, kp, kd)


def test_emulator_law_sentinels_brake_and_limit() -> None:
    emu = A1LegsEmulator(LINK, 33.5, clock=lambda: 0.0)
    plant = LegPlant(q0=np.zeros(12))
    plant.dq[:] = 1.0
    emu.actuate(plant)
    assert not plant.tau.any()                                    # passive before the first command
    emu.receive(frame(q=0.5, dq=0.0, tau=1.0, kp=10.0, kd=2.0))
    emu.actuate(plant)
    assert plant.tau == pytest.approx(np.full(12, 1.0 + 10 * 0.5 - 2.0))
    emu.receive(frame(q=C.POS_STOP_F, dq=C.VEL_STOP_F, tau=3.0, kp=10.0, kd=2.0))
    emu.actuate(plant)
    assert plant.tau == pytest.approx(np.full(12, 3.0))           # stop values: torque mode
    emu.receive(frame(q=5.0, kp=100.0))
    emu.actuate(plant)
    assert plant.tau == pytest.approx(np.full(12, 33.5))          # clamped at the motor limit
    emu.receive(frame(mode=0, q=5.0, kp=100.0, tau=5.0))
    emu.actuate(plant)
    assert plant.tau == pytest.approx(np.full(12, -BRAKE_KD))     # brake: damping only


def test_emulator_refuses_all_but_valid_lowcmd_frames() -> None:
    emu = A1LegsEmulator(LINK, 33.5, clock=lambda: 0.0)
    good = frame(kp=5.0)
    for bad in (bytes(610), good[:-1], good + b"\0", b"", bytes([0]) + good[1:]):
        emu.receive(bad)
    assert emu.counters.refused == 5 and emu.cmd is None
    emu.receive(good)
    assert emu.counters.commands == 1 and (emu.cmd.kp == 5.0).all()


@pytest.mark.parametrize("action", ["hold", "brake", "passive"])
def test_command_loss_behaviour_follows_the_config(action: str) -> None:
    link = with_overrides(LINK, {"command_loss_action": action})
    now = [0.0]
    emu = A1LegsEmulator(link, 33.5, clock=lambda: now[0])
    plant = LegPlant(q0=np.zeros(12))
    plant.dq[:] = 1.0
    emu.receive(frame(q=0.1, kp=10.0))
    now[0] = link.command_loss_s + 0.01
    emu.actuate(plant)
    want = {"hold": 1.0, "brake": -BRAKE_KD, "passive": 0.0}[action]
    assert plant.tau == pytest.approx(np.full(12, want))


def test_start_up_sees_a_streaming_board() -> None:
    link = with_overrides(LINK, {"reply_pattern": "stream", "stream_rate_hz": 1000.0})

    async def body(dev, emu, plant, wire):
        assert await dev.start()
        return dev.reply_pattern_seen()
    assert "(stream;" in lockstep(body, link=link)


def test_stream_pattern_replies_without_commands() -> None:
    link = with_overrides(LINK, {"reply_pattern": "stream", "stream_rate_hz": 1000.0})
    emu = A1LegsEmulator(link, 33.5, clock=lambda: 0.0)
    out = []
    emu.send = out.append
    plant = LegPlant()
    for k in range(20):
        plant.time = k * 1e-3
        emu.sense(plant.time, plant)
    assert len(out) == 20 and C.decode_state(out[-1]).tick == 19000


def test_foot_forces_scale_noise_and_a_frozen_motor() -> None:
    link = with_overrides(LINK, {"foot_force_per_newton": 2.0})
    emu = A1LegsEmulator(link, 33.5, LegImperfections(frozen_motor=4), clock=lambda: 0.0)
    out = []
    emu.send = out.append
    plant = LegPlant()
    plant.feet[:] = (10.0, 20.0, 30.5, 0.0)
    emu.sense(0.0, plant)
    emu.receive(frame())                       # the first reply: motor 4 freezes here
    plant.q += 0.3
    emu.sense(0.001, plant)
    emu.receive(frame())
    s = C.decode_state(out[-1])
    assert list(s.foot_force) == [20, 40, 61, 0]
    assert s.q[4] == pytest.approx(plant.q[4] - 0.3, abs=1e-6) and s.q[5] == pytest.approx(plant.q[5], abs=1e-6)


def test_real_udp_loopback_bound_and_connected_as_the_sdk() -> None:
    async def main():
        loop = asyncio.get_running_loop()
        emu = A1LegsEmulator(LINK, 33.5, clock=loop.time)
        peer = UdpPeer(emu)
        peer.start()
        link = with_overrides(LINK, {"robot_ip": "127.0.0.1", "robot_port": peer.port, "local_ip": "127.0.0.1",
                                     "local_port": 0, "startup_timeout_s": 2.0})
        transport = UdpTransport((link.local_ip, link.local_port), (link.robot_ip, link.robot_port))
        dev = A1Legs(link, LEGS, loop.time, transport)
        plant = LegPlant()
        emu.sense(0.0, plant)
        try:
            ok = await dev.start()
            stranger = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", transport.local[1]))
            await stranger.open()
            stranger.send(C.StateEncoder().encode(q=np.full(12, 9.0)))   # not from the robot's address
            await asyncio.sleep(0.05)
            stranger.close()
            return ok, dev.counters, float(dev.reading.state.q[0]), peer.peer_addr == transport.local
        finally:
            dev.close()
            peer.close()
    ok, c, q0, answered_sender = asyncio.run(main())
    assert ok and c.states >= LINK.startup_frames and c.send_failures == 0 and answered_sender
    assert q0 != 9.0                      # the connected socket dropped the stranger's datagram


def test_udp_transport_refuses_sends_when_closed_and_names_a_bad_address() -> None:
    from onboard.transports.base import TransportError

    t = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))
    assert not t.send(b"x") and t.counters.send_errors == 1

    async def main():
        bad = UdpTransport(("192.0.2.1", 8080), ("127.0.0.1", 9))   # not an address of this host
        with pytest.raises(TransportError, match="192.0.2.1:8080"):
            await bad.open()
    asyncio.run(main())
