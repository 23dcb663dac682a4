"""Safety reactions against the harness's device emulators in lockstep (virtual time, 500 Hz):
every failure the emulators can produce -> FAULT with its reason and the safe action."""
from __future__ import annotations

import asyncio

import can
import numpy as np
import pytest

from onboard.core.phases import FaultReason, Phase, TailMode
from tests.daemon_rig import default_plans
from tests.daemon_sim_rig import sim_run

pytestmark = pytest.mark.timeout(60)


async def _fault(rig, reason: FaultReason, seconds: float = 1.0) -> str:
    d = rig.daemon
    await rig.wait(lambda: d.state.phase == Phase.FAULT, seconds, lambda: d.state)
    assert d.state.fault == reason, d.state
    assert d.actions.tail == TailMode.DAMP
    t = rig.loop.time()
    await rig.wait(lambda: rig.loop.time() > t + 0.05, 1.0)
    for m in rig.emus.tail.motors:
        if m.answering and not m.silent:
            c = m.command
            assert c.kp == 0.0 and c.kd > 0.0 and abs(c.t_ff) < 0.01     # damping only
    assert rig.emus.vesc.mode == "release"                                 # VESC stopped
    return d.state.fault_detail


def test_startup_ready_and_watchdog_on_virtual_time(tmp_path):
    async def body(rig):
        assert rig.times("READY=1")
        t0 = rig.loop.time()
        await rig.wait(lambda: rig.loop.time() > t0 + 1.0, 2.0)
        beats = [t for t in rig.times("WATCHDOG=1") if t > t0]
        assert 8 <= len(beats) <= 12                       # every 0.1 s from the control loop
        assert rig.daemon.counters.deadline_ticks == 0
    sim_run(tmp_path, body)


def test_release_by_command_then_imu_silence_in_flight(tmp_path):
    async def body(rig):
        d = rig.daemon
        await rig.armed()
        assert d.release() == ""
        await rig.wait(lambda: d.state.phase in (Phase.FLIGHT, Phase.RETRACT), 0.1)
        assert "command" in [e for e in d.events][-1].detail
        t_silent = rig.loop.time()
        rig.emus.lpms.imp.silent = True
        detail = await _fault(rig, FaultReason.IMU_SILENCE, 0.1)
        assert "no IMU sample" in detail
        # 20 ms of silence at 500 Hz: the deadline guard ran the tick about ten times first
        assert d.counters.deadline_ticks >= 8
        await rig.wait(lambda: rig.loop.time() > t_silent + 0.5, 1.0)
        assert [t for t in rig.times("WATCHDOG=1") if t > t_silent + 0.01] == []
        assert d.state.fault_phase in (Phase.FLIGHT, Phase.RETRACT)
    sim_run(tmp_path, body)


def test_motor_stops_answering(tmp_path):
    async def body(rig):
        await rig.armed()
        rig.emus.tail.motors[0].answering = False
        assert "motor 0" in await _fault(rig, FaultReason.MOTOR_TIMEOUT, 0.1)
    sim_run(tmp_path, body)


def test_vesc_powered_off(tmp_path):
    async def body(rig):
        await rig.armed()
        rig.emus.vesc.params.silent = True
        assert "VESC silent" in await _fault(rig, FaultReason.VESC_TIMEOUT, 0.5)
    sim_run(tmp_path, body)


def test_motor_over_temperature(tmp_path):
    async def body(rig):
        await rig.armed()
        rig.emus.tail.motors[1].temperature_c = 95.0
        assert "motor 1" in await _fault(rig, FaultReason.OVER_TEMPERATURE, 0.1)
    sim_run(tmp_path, body)


def test_bus_off(tmp_path):
    async def body(rig):
        await rig.armed()
        rig.wiring.bus.inject(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
        await _fault(rig, FaultReason.BUS_OFF, 0.1)
    sim_run(tmp_path, body)


def test_retraction_stalls_under_centrifugal_load(tmp_path):
    async def body(rig):
        d = rig.daemon
        await rig.armed()
        # the slide is flung out: holding it takes more inward force than the drive has
        rig.plant.drive_force = -2 * rig.emus.vesc.params.force_limit_n
        assert d.release() == ""
        await rig.wait(lambda: d.state.phase == Phase.RETRACT, 1.0, lambda: d.state)
        await _fault(rig, FaultReason.RETRACT_STALL, 0.5)
    sim_run(tmp_path, body)


def test_a_3dof_plan_extending_at_full_length_does_not_drive_into_the_stop(tmp_path):
    """A 3-DoF plan may ask for extension while the tail is already at full length (its
    length-rate law near the bound). The daemon stops the drive at the stroke end; driven on,
    the speed loop winds up against the stop at the current limit, and the stall detector
    faults RETRACT_STALL at 0.49 m in mid-air (what the sweep found at 1.85 m, pitch +45)."""
    plans = default_plans("3dof")
    for p in plans:
        p.us[:150, 2] = 0.3          # m/s outward, while the planned length is still the maximum
        p.K[:, 2, :] = 0.0           # the length-rate law is the feed-forward alone

    async def body(rig):
        d = rig.daemon
        await rig.armed()
        homing_stalls = d.length_control.stall.events          # homing finds the retracted stop by a stall
        assert d.release() == ""
        await rig.wait(lambda: d.state.phase == Phase.FLIGHT, 0.1, lambda: d.state)
        t = rig.loop.time()
        await rig.wait(lambda: rig.loop.time() > t + 0.25, 1.0)
        assert d.state.phase == Phase.FLIGHT and d.state.fault == FaultReason.NONE, d.state
        assert d.length_control.stall.events == homing_stalls
        assert rig.emus.vesc.current == 0.0          # the drive rests on the worm, not the stop
    sim_run(tmp_path, body, tail="3dof", plans=plans)


def test_corrupt_imu_bytes_are_counted_not_acted_on(tmp_path):
    async def body(rig):
        d = rig.daemon
        rig.emus.lpms.imp.corrupt_prob = 0.2
        t0 = rig.loop.time()
        await rig.wait(lambda: rig.loop.time() > t0 + 1.0, 2.0)
        h = d.imu.health()
        assert h.checksum_errors + h.rejected_samples + h.resyncs > 50
        assert d.state.phase == Phase.IDLE and d.counters.tick_errors == 0
        assert d.counters.deadline_ticks < 0.3 * d.counters.ticks
    sim_run(tmp_path, body)


def test_silent_imu_at_start_up_fails_with_a_diagnosis(tmp_path):
    from onboard.app.daemon import DaemonError
    from tests.daemon_sim_rig import SimRig
    from sim_harness import virtual_loop as vl

    async def main():
        rig = SimRig(tmp_path)
        rig.silent_imu = True
        try:
            await rig.start()
        finally:
            await rig.stop()

    with pytest.raises(DaemonError, match="IMU start-up failed.*nothing received"):
        vl.run(main())


@pytest.mark.parametrize("ppm", [250_000, -375_000])
def test_an_imu_off_rate_is_paced_without_bursts_or_storms(tmp_path, ppm):
    """A sample clock 25 % slow (400 Hz against a 500 Hz loop: deadline ticks fill the gaps, a
    late sample right after one waits for the next cycle) or 37.5 % fast (800 Hz: samples too
    close to the last tick wait): either way one tick per period, never two in a burst."""
    async def body(rig):
        d = rig.daemon
        t0, c0 = rig.loop.time(), dict(vars(d.counters))
        await rig.wait(lambda: rig.loop.time() > t0 + 1.0, 2.0)
        ticks = d.counters.ticks - c0["ticks"]
        assert 490 <= ticks <= 510
        if ppm > 0:
            assert d.counters.deadline_ticks - c0["deadline_ticks"] > 50
        else:
            assert d.counters.early_samples - c0["early_samples"] > 200
        assert d.counters.tick_errors == 0
        s = d.stats["control"].summary()
        assert s.period_p50 == pytest.approx(0.002, abs=2e-4) and s.skipped == 0
    sim_run(tmp_path, body, imu_clock_ppm=ppm)


def test_leg_frames_carry_the_phases_postures(tmp_path):
    """What the A1 board receives: limp in IDLE, the flight posture and gains while armed and in
    flight, the landing PD from RETRACT on, kept through a fault in the air."""
    from onboard.control.leg_postures import LegPostures
    from onboard.drivers.a1.codec import POS_STOP_F
    from onboard.drivers.a1.device import wire_order

    def last(rig):
        return rig.legs.received[-1][1]

    async def body(rig):
        d = rig.daemon
        rig.legs.record = True
        await asyncio.sleep(0.01)
        postures = LegPostures.from_config(rig.cfg.robot.legs)
        perm = wire_order(rig.cfg.robot.legs.order)
        flight_q = np.array(postures.flight.posture, dtype=np.float32)[perm]
        landing_q = np.array(postures.landing.posture, dtype=np.float32)[perm]
        f = last(rig)
        assert (f.q == POS_STOP_F).all() and (f.kp == 0).all() and (f.kd == rig.cfg.leg_link.limp_kd).all()
        await rig.armed()
        await rig.wait(lambda: (last(rig).kp == postures.flight.kp).all(), 0.1)
        f = last(rig)
        assert np.array_equal(f.q, flight_q) and (f.kd == postures.flight.kd).all() and (f.tau == 0).all()
        assert d.release() == ""
        await rig.wait(lambda: d.state.phase == Phase.FLIGHT, 0.1)
        await asyncio.sleep(0.01)
        assert np.array_equal(last(rig).q, flight_q)
        await rig.wait(lambda: d.state.phase == Phase.RETRACT, 1.0)
        t_retract = d.events[-1].t
        landing = [(t, c) for t, c in rig.legs.received if t >= t_retract]
        # the frame sent in the RETRACT tick already carries the landing PD
        assert np.array_equal(landing[0][1].q, landing_q)
        assert (landing[0][1].kp == postures.landing.kp).all() and (landing[0][1].kd == postures.landing.kd).all()
        assert all(np.array_equal(c.q, flight_q) for t, c in rig.legs.received if t < t_retract and (c.kp > 0).all())
        rig.emus.lpms.imp.silent = True                     # a fault in the air keeps them compliant
        await rig.wait(lambda: d.state.phase == Phase.FAULT, 0.2)
        await asyncio.sleep(0.01)
        assert np.array_equal(last(rig).q, landing_q) and (last(rig).kp == postures.landing.kp).all()
    sim_run(tmp_path, body, legs=True)
