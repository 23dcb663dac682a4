"""The MuJoCo plant with the emulators on it: physics invariants (free-fall parabola, momentum),
the motor PD moving the tail through the differential, the self-locking worm holding under
centrifugal load and stalling when its force limit is low, ground-truth contact times, and
model errors applied to the simulated robot only."""

from __future__ import annotations

import dataclasses

import math

import mujoco
import numpy as np
import pytest

from onboard.common import so3
from onboard.config import DEFAULT_CONFIG_DIR, load_device, load_robot
from onboard.control.leg_postures import LegPostures
from sim_harness import mjcf, mjsim
from sim_harness import virtual_loop as vl
from sim_harness.emulators import LegServos, TailMotorsEmulator, VescEmulator, VescParams
from sim_harness.emulators.ak60_emu import MitCommand
from sim_harness.plant import ModelErrors, Plant, PlantError

pytestmark = pytest.mark.timeout(60)

ROBOT = load_robot("a1_tail")
PLATFORM = load_robot("test_platform")
DEV = DEFAULT_CONFIG_DIR / "devices"
AK = load_device("tail_motors", DEV / "ak60_6.yaml")
DIFF = load_device("differential", DEV / "differential.yaml")
VESC = load_device("vesc", DEV / "vesc.yaml")
G = 9.81


def flight_legs() -> LegServos:
    legs = LegServos.from_config(ROBOT.legs)
    legs.apply(LegPostures.from_config(ROBOT.legs).flight)
    return legs


def step(plant, devices, n):
    for _ in range(n):
        for d in devices:
            d.actuate(plant)
        plant.step()
        for d in devices:
            d.sense(plant.time, plant)


def test_a1_falls_on_a_parabola_with_idle_tail_and_flight_legs():
    """Lockstep with every emulator on the plant: motors disabled (no torque), worm released."""
    plant = Plant(ROBOT)
    plant.reset(height=2.0)
    tail = TailMotorsEmulator.from_config(AK, DIFF)
    devices = [flight_legs(), tail, VescEmulator(VESC)]
    com0 = plant.truth().com
    errors = []

    def check(k, t):
        tr = plant.truth()
        errors.append((tr.t, np.linalg.norm(tr.com - com0 - np.array([0, 0, -0.5 * G * tr.t ** 2])),
                       np.linalg.norm(tr.angular_momentum), tr.tail_q[2]))

    async def main():
        await vl.run_lockstep(plant, devices, 0.4, on_step=check)

    vl.run(main())
    assert plant.first_contact_time is None
    t, err, h, length = map(np.array, zip(*errors))
    # implicitfast is first order in the velocity update: the CoM lags the parabola by g dt t / 2
    assert np.all(err <= 0.5 * G * plant.dt * t + 1e-6)
    assert h.max() < 1e-5 and np.all(np.abs(length - 0.49) < 1e-6)
    assert tail.joint_torques == (0.0, 0.0)


def test_imu_reads_free_fall_and_the_orientation():
    plant = Plant(ROBOT)
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    plant.reset(height=2.0, quat=q)
    step(plant, [flight_legs()], 50)
    r = plant.imu_reading()
    assert np.allclose(r.specific_force, 0.0, atol=1e-6)      # free fall: an accelerometer reads 0
    assert r.t == pytest.approx(plant.time - plant.dt)        # sensors describe the step's start
    quat_ours = np.array([r.quat_wxyz[1], r.quat_wxyz[2], r.quat_wxyz[3], r.quat_wxyz[0]])
    truth = plant.truth()
    # mount rpy is 0: the sensor frame is the body frame (one step earlier)
    assert abs(np.dot(quat_ours, truth.body_quat)) == pytest.approx(1.0, abs=1e-5)


def _motors_on(tail: TailMotorsEmulator, pitch: float, yaw: float, kp=40.0, kd=1.5):
    ra, rb = tail.differential.raw_angles(pitch, yaw)
    for m, target in zip(tail.motors, (ra, rb)):
        m.motor_mode = True
        m.command = MitCommand(p=target, kp=kp, kd=kd)
        # set, not sent: no frame resets the firmware's command timeout (on by default)
        m.params = dataclasses.replace(m.params, command_timeout_s=None)


def test_motor_pd_moves_the_tail_and_the_body_reacts():
    plant = Plant(ROBOT)
    plant.reset(height=3.0)
    tail = TailMotorsEmulator.from_config(AK, DIFF)
    _motors_on(tail, 1.0, 0.4)
    devices = [flight_legs(), tail]
    h0 = plant.truth().angular_momentum
    step(plant, devices, 20)
    early = tail.joint_torques
    scale = 0.0
    for _ in range(480):
        step(plant, devices, 1)
        scale = max(scale, mjsim.momentum(plant.model, plant.data).tail_scale)
    tr = plant.truth()
    assert early[0] > 9.0                              # both motors push pitch: up to 2 x 9 N m
    assert tr.tail_q[0] == pytest.approx(1.0, abs=0.02)
    assert tr.tail_q[1] == pytest.approx(0.4, abs=0.02)
    # internal torques only: conserved up to the first-order integrator (0.5 % measured)
    assert np.linalg.norm(tr.angular_momentum - h0) < 0.01 * scale
    _, body_pitch, _ = so3.quat_to_ypr(tr.body_quat)
    assert body_pitch < -0.05  # the tail pitched up about +y, the body turned about -y
    assert tail.motors[0].temperature_c > 25.0


def _spinning(length, force_limit, rpm=None, steps=300):
    """Body spinning at 10 rad/s about z with the tail straight back: centrifugal load on the
    slide of m w^2 r (about 60 N at 0.3 m)."""
    plant = Plant(ROBOT)
    plant.reset(height=5.0, omega=(0.0, 0.0, 10.0), length=length)
    tail = TailMotorsEmulator.from_config(AK, DIFF)
    _motors_on(tail, 0.0, 0.0, kp=80.0, kd=2.0)
    vesc = VescEmulator(VESC, VescParams(force_limit_n=force_limit, status_messages=()))
    devices = [flight_legs(), tail, vesc]
    step(plant, devices, 50)                     # the load settles on the held slide first
    plant.settled_length = plant.length_state()[0]
    if rpm is not None:
        vesc._set("rpm", rpm)
    forces = []
    for _ in range(steps):
        step(plant, devices, 1)
        vesc._last_command = vesc.now()      # keep-alive: the firmware timeout is not under test
        forces.append(plant.length_force())
    return plant, vesc, np.array(forces)


def test_worm_holds_the_length_under_centrifugal_load():
    plant, vesc, forces = _spinning(0.3, 100.0)
    length, _ = plant.length_state()
    assert -forces[-100:].mean() > 30.0                 # the slide is pulled outward
    assert length == pytest.approx(0.3, abs=1.5e-3)    # only the coupling's deflection
    assert vesc.tachometer == 0 and vesc.mode == "release"


def test_retraction_stalls_when_the_load_exceeds_the_force_limit():
    retract = VESC.erpm_limit / 2                       # positive ERPM retracts (extend_positive false)
    plant, vesc, _ = _spinning(0.3, 20.0, rpm=retract)
    assert vesc.stalled and vesc.counters.stall_steps > 250
    assert plant.length_state()[0] == pytest.approx(plant.settled_length, abs=1e-4)
    assert abs(vesc.current) == pytest.approx(VESC.current_limit)
    strong, strong_vesc, _ = _spinning(0.3, 400.0, rpm=retract, steps=100)
    assert not strong_vesc.stalled
    assert strong.length_state()[0] < 0.3 - 0.05        # ~1 m/s for 0.1 s, slowed by the load
    assert strong_vesc.tachometer > 0


def _lowest_foot(plant) -> float:
    m, d = plant.model, plant.data
    z = []
    for leg in ROBOT.legs.order:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
        z.append(d.geom_xpos[gid][2] - m.geom_size[gid][0])
    return min(z)


def test_first_foot_contact_time_is_ground_truth():
    plant = Plant(ROBOT)
    plant.reset(height=0.8)
    drop = _lowest_foot(plant)
    expected = math.sqrt(2 * drop / G)
    step(plant, [flight_legs()], int(expected / plant.dt) + 20)
    assert plant.first_contact in ROBOT.legs.order
    assert plant.first_contact_time == pytest.approx(expected, abs=2 * plant.dt)
    assert plant.trunk_contact_time is None


def test_platform_lands_on_the_cushion():
    plant = Plant(PLATFORM, "test_platform")
    plant.reset(height=1.0)
    bottom = 1.0 - PLATFORM.body.box_size[2] / 2
    expected = math.sqrt(2 * (bottom - 0.5) / G)      # the cushion's top is at 0.5 m
    step(plant, [], int(expected / plant.dt) + 20)
    assert plant.first_contact == "body"
    assert plant.first_contact_time == pytest.approx(expected, abs=2 * plant.dt)
    with pytest.raises(PlantError, match="no legs"):
        plant.leg_state()


def test_model_errors_change_only_the_simulated_robot():
    plant = Plant(PLATFORM, "test_platform", errors=ModelErrors(tail_mass_scale=1.2,
                                                               inertia_scale=1.1))
    tail_body = mjsim.body_id(plant.model, mjcf.TAIL_BODY)
    body = mjsim.body_id(plant.model, "body")
    assert plant.model.body_mass[tail_body] == pytest.approx(1.25 * 1.2)
    assert np.sort(plant.model.body_inertia[body]) == pytest.approx(
        np.sort(np.array(PLATFORM.body.inertia_diag) * 1.1))
    assert PLATFORM.tail.mass == 1.25 and plant.robot is PLATFORM
    with pytest.raises(PlantError, match="tail_mass_scale"):
        ModelErrors(tail_mass_scale=0.0).apply(PLATFORM)


def test_bad_initial_state_is_refused():
    plant = Plant(ROBOT)
    with pytest.raises(PlantError, match="length"):
        plant.reset(length=0.6)
    with pytest.raises(PlantError, match="quat"):
        plant.reset(quat=(0, 0, 0, 0))
    with pytest.raises(PlantError, match="finite"):
        plant.set_tail_torques(math.nan, 0.0)


def test_trunk_ground_contact_is_detected_and_agrees_with_mjsim():
    plant = Plant(ROBOT)
    plant.reset(height=0.6, quat=(math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))   # on its side
    agree = 0
    for _ in range(400):
        plant.step()
        agree += plant.trunk_touches_ground() == mjsim.trunk_ground_contact(plant.model, plant.data)
    assert agree == 400
    assert plant.trunk_contact_time is not None
    assert plant.first_contact_time is not None and plant.first_contact_time <= plant.trunk_contact_time


def test_an_unstable_simulation_is_an_error_not_a_reset(tmp_path, monkeypatch):
    """MuJoCo resets the state on a bad acceleration; the plant refuses to run on from there."""
    monkeypatch.chdir(tmp_path)      # MuJoCo writes its warning to MUJOCO_LOG.TXT in the cwd
    plant = Plant(ROBOT)
    plant.reset(height=2.0)
    plant.step()
    plant.set_tail_torques(1e30, 0.0)
    with pytest.raises(PlantError, match=r"unstable at t = 0\.00\d+ s .*this run is invalid"):
        plant.step()
