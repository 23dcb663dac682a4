"""MuJoCo models generated from the robot YAML: structure, kinematics, state conversion, physics."""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.common import so3
from onboard.config import load_robot
from sim_harness import mjcf, mjsim


@pytest.fixture(scope="module")
def a1():
    return load_robot("a1_tail")


@pytest.fixture(scope="module")
def platform():
    return load_robot("test_platform")


def _data(model):
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    return data


unit_quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.asarray(v) / np.linalg.norm(v))


# ----------------------------------------------------------------------------- quaternions


@given(unit_quats)
def test_quat_conversion_is_mujocos_rotation(q):
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, mjsim.ours_to_mj_quat(q))
    np.testing.assert_allclose(mat.reshape(3, 3), so3.quat_to_rot(q), atol=1e-12)
    np.testing.assert_array_equal(mjsim.mj_quat_to_ours(mjsim.ours_to_mj_quat(q)), q)


# ----------------------------------------------------------------------------- structure


@pytest.mark.parametrize("tail,nt", [("2dof", 2), ("3dof", 3)])
def test_tsrbd_structure(a1, tail, nt):
    model = mjcf.load_model(a1, "tsrbd", tail)
    assert model.nq == 7 + nt and model.nv == 6 + nt
    assert model.nu == (2 if tail == "2dof" else 4)  # 3-DoF: length target and length-rate target
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.timestep == (0.002 if tail == "2dof" else 0.001)
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    np.testing.assert_allclose(model.opt.gravity, [0, 0, -a1.gravity])
    assert model.body_mass.sum() == pytest.approx(a1.body.mass + a1.tail.mass, abs=1e-12)
    body = mjsim.body_id(model, "body")
    np.testing.assert_allclose(model.body_inertia[body], a1.body.inertia_diag, atol=1e-15)
    np.testing.assert_array_equal(model.body_ipos[body], 0.0)
    tail_joints = [mjsim.joint_id(model, n) for n in mjsim.tail_joint_names(model)]
    assert not model.jnt_limited[tail_joints].any()  # joint boxes belong to the optimisation
    assert np.all(model.dof_damping == 0) and np.all(model.dof_armature == 0) and np.all(model.dof_frictionloss == 0)


def test_a1_structure(a1):
    model = mjcf.load_model(a1, "a1", "3dof")
    assert model.opt.timestep == 0.001
    assert len(mjsim.leg_joint_names(model)) == 12
    assert model.nu == 12 + 4
    assert model.body_mass.sum() == pytest.approx(a1.body.mass + a1.tail.mass, abs=1e-12)
    for name in mjsim.leg_joint_names(model):
        act = mjsim.actuator_id(model, name.removesuffix("_joint"))
        np.testing.assert_allclose(model.actuator_ctrlrange[act], [-33.5, 33.5])
        assert model.actuator_trntype[act] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_biastype[act] == 0
    hip = mjsim.joint_id(model, "FL_hip_joint")
    np.testing.assert_allclose(model.jnt_range[hip], a1.legs.hip_range)
    np.testing.assert_allclose(model.jnt_axis[hip], [1, 0, 0])
    np.testing.assert_allclose(model.jnt_axis[mjsim.joint_id(model, "RR_calf_joint")], [0, 1, 0])
    yaw = mjsim.joint_id(model, "tail_yaw")
    assert model.jnt_limited[yaw]
    np.testing.assert_allclose(model.jnt_range[yaw], a1.tail.yaw_range)
    for sensor in ("imu_accel", "imu_gyro", "imu_quat", "FR_foot_touch", "RL_foot_touch"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, sensor) >= 0


def test_a1_feet_where_the_kinematics_say(a1):
    """Feet sit where the planar two-link kinematics of the flight posture put them (tucked (0, 1.1, -2.2):
    0.1814 m below the trunk origin, under the hip)."""
    model = mjcf.load_model(a1, "a1", "2dof")
    data = _data(model)
    trunk = data.xpos[mjsim.body_id(model, "trunk")]
    for leg, (sx, sy) in {"FR": (1, -1), "FL": (1, 1), "RR": (-1, -1), "RL": (-1, 1)}.items():
        foot = data.geom_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")] - trunk
        q1, q2 = a1.legs.flight_posture[1], a1.legs.flight_posture[2]
        x = -0.2 * np.sin(q1) - 0.2 * np.sin(q1 + q2)
        z = -0.2 * np.cos(q1) - 0.2 * np.cos(q1 + q2)
        np.testing.assert_allclose(foot, [sx * 0.183 + x, sy * (0.047 + 0.08505), z], atol=1e-12)
    assert z == pytest.approx(-0.4 * np.cos(1.1), abs=1e-4)


def test_bad_requests_name_what_is_allowed(a1, platform):
    with pytest.raises(mjcf.ModelError, match="kind 'quadcopter'.*tsrbd, a1, test_platform"):
        mjcf.build_mjcf(a1, "quadcopter")
    with pytest.raises(mjcf.ModelError, match="tail '4dof'"):
        mjcf.build_mjcf(a1, tail="4dof")
    with pytest.raises(mjcf.ModelError, match="integrator 'Verlet'"):
        mjcf.build_mjcf(a1, integrator="Verlet")
    with pytest.raises(mjcf.ModelError, match="timestep"):
        mjcf.build_mjcf(a1, timestep=0.0)
    with pytest.raises(mjcf.ModelError, match="no legs section"):
        mjcf.build_mjcf(platform, "a1")
    with pytest.raises(mjcf.ModelError, match="no landing section"):
        mjcf.build_mjcf(a1, "test_platform")
    with pytest.raises(ValueError, match="tsrbd"):
        model = mjcf.load_model(a1, "a1")
        mjsim.state_from_mujoco(model, mujoco.MjData(model))


def test_yaml_values_reach_the_xml_unrounded(a1):
    odd = dataclasses.replace(a1, tail=dataclasses.replace(a1.tail, mass=1.2345678901234567))
    model = mjcf.load_model(odd, "tsrbd")
    assert model.body_mass[mjsim.body_id(model, mjcf.TAIL_BODY)] == 1.2345678901234567


# ----------------------------------------------------------------------------- tail kinematics


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@settings(max_examples=40, deadline=None)
@given(st.floats(-1.5, 3.1), st.floats(-1.4, 1.4), st.floats(0.12, 0.49), unit_quats)
def test_tail_end_is_base_plus_ry_rz_minus_x(pitch, yaw, length, q):
    robot = load_robot("a1_tail")
    model = mjcf.load_model(robot, "tsrbd", "3dof")
    data = mujoco.MjData(model)
    x = np.zeros(19)
    x[0:3] = (0.3, -0.2, 1.0)
    x[3:7] = q
    x[7:10] = (pitch, yaw, length)
    mjsim.set_mujoco_state(model, data, x)
    rot = so3.quat_to_rot(q)
    base = np.asarray(robot.tail.base_position)
    expect = x[0:3] + rot @ (base + _ry(pitch) @ _rz(yaw) @ np.array([-length, 0.0, 0.0]))
    np.testing.assert_allclose(data.xipos[mjsim.body_id(model, mjcf.TAIL_BODY)], expect, atol=1e-12)
    np.testing.assert_allclose(mjsim.state_from_mujoco(model, data), x, atol=1e-15)


def test_tail_sign_conventions(a1):
    model = mjcf.load_model(a1, "tsrbd", "2dof")
    data = mujoco.MjData(model)
    x = np.zeros(17)
    x[6] = 1.0
    x[7] = np.pi / 2  # pitch +90 deg: the tail points up
    mjsim.set_mujoco_state(model, data, x)
    end = data.xipos[mjsim.body_id(model, mjcf.TAIL_BODY)] - np.asarray(a1.tail.base_position)
    np.testing.assert_allclose(end, [0, 0, 0.49], atol=1e-12)
    x[7], x[8] = 0.0, np.pi / 2  # yaw +90 deg: toward the body's right (-y)
    mjsim.set_mujoco_state(model, data, x)
    end = data.xipos[mjsim.body_id(model, mjcf.TAIL_BODY)] - np.asarray(a1.tail.base_position)
    np.testing.assert_allclose(end, [0, -0.49, 0], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=9, max_size=9), unit_quats)
def test_state_velocities_round_trip_and_mean_what_we_say(vel, q):
    """dp is the world velocity of the body CoM, omega the body-frame angular velocity."""
    robot = load_robot("a1_tail")
    model = mjcf.load_model(robot, "tsrbd", "3dof")
    data = mujoco.MjData(model)
    x = np.zeros(19)
    x[2], x[3:7], x[9] = 1.0, q, 0.3
    x[10:19] = vel
    mjsim.set_mujoco_state(model, data, x)
    np.testing.assert_allclose(mjsim.state_from_mujoco(model, data), x, atol=1e-15)
    v6 = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, mjsim.body_id(model, "body"), v6, 0)
    np.testing.assert_allclose(v6[3:], x[10:13], atol=1e-12)
    np.testing.assert_allclose(v6[:3], so3.quat_to_rot(q) @ x[13:16], atol=1e-12)


# ----------------------------------------------------------------------------- physics


def _random_run(model, data, steps, rng, pd=None, retract_to=None):
    """Smooth random tail torques (random multi-sine within +-9 N m); optionally retract along a
    half-cosine at <= 2 m/s. Returns (max |H about the CoM|, max |tail's share of H|)."""
    freq, phase, amp = rng.uniform(1, 8, (2, 4)), rng.uniform(0, 2 * np.pi, (2, 4)), rng.uniform(-1, 1, (2, 4))
    tail_acts = [mjsim.actuator_id(model, n) for n in mjcf.TAIL_JOINTS[:2]]
    scale = h_max = 0.0
    for _ in range(steps):
        t = data.time
        data.ctrl[tail_acts] = 9.0 * np.tanh((amp * np.sin(2 * np.pi * freq * t + phase)).sum(1) / 2)
        if retract_to is not None:
            s = min(t / 0.25, 1.0)
            data.ctrl[mjsim.actuator_id(model, mjcf.TAIL_JOINTS[2])] = retract_to + (0.49 - retract_to) * 0.5 * (1 + np.cos(np.pi * s))
            rate = -(0.49 - retract_to) * 0.5 * np.pi / 0.25 * np.sin(np.pi * s) if s < 1.0 else 0.0
            data.ctrl[mjsim.actuator_id(model, mjcf.LENGTH_RATE_ACTUATOR)] = rate
        if pd is not None:
            pd.apply(data)
        mujoco.mj_step(model, data)
        mom = mjsim.momentum(model, data)
        scale = max(scale, float(np.linalg.norm(mom.tail_angmom)))
        h_max = max(h_max, float(np.linalg.norm(mom.angmom)))
    return h_max, scale


def _tsrbd_run(robot, tail, dt=None):
    model = mjcf.load_model(robot, "tsrbd", tail, timestep=dt)
    data = mujoco.MjData(model)
    x = np.zeros(17 if tail == "2dof" else 19)
    x[2], x[3:7] = 1.85, so3.quat_from_ypr(0.3, 0.4, 0.5)
    if tail == "3dof":
        x[9] = 0.49
        data.ctrl[mjsim.actuator_id(model, "tail_length")] = 0.49
    mjsim.set_mujoco_state(model, data, x)
    retract = 0.2 if tail == "3dof" else None  # retract while swinging
    steps = int(round(0.4 / model.opt.timestep))
    h_max, scale = _random_run(model, data, steps, np.random.default_rng(1), retract_to=retract)
    return model, data, h_max, scale


def test_tsrbd_2dof_conserves_angular_momentum_from_rest(a1):
    model, data, h_max, scale = _tsrbd_run(a1, "2dof", 0.002)
    assert scale > 0.5  # the tail really swung
    assert h_max < 1e-6 * scale
    mom = mjsim.momentum(model, data)
    # RK4's truncation leaves ~1e-8 m/s against tail-end speeds of metres per second.
    np.testing.assert_allclose(mom.com_vel, [0, 0, -a1.gravity * data.time], atol=1e-7)


def test_tsrbd_3dof_retracting_conserves_angular_momentum_up_to_integration_error(a1):
    """Retracting spins the tail up six-fold and the stiff length servo is a fast mode, so RK4's
    error is larger than with 2 DoF; what matters is that it is integration error (it shrinks with
    the step, here at fourth order), not a leak in the model."""
    model, _, h1, scale = _tsrbd_run(a1, "3dof")  # the 3-DoF default step, 1 ms
    assert model.opt.timestep == 0.001
    _, _, h05, _ = _tsrbd_run(a1, "3dof", 0.0005)
    assert scale > 0.5
    assert h1 < 1e-4 * scale
    assert h1 / h05 > 12.0


def test_a1_in_flight_conserves_angular_momentum_with_legs_on_pd(a1):
    model = mjcf.load_model(a1, "a1", "3dof", integrator="RK4", timestep=0.002)
    data = _data(model)
    data.qpos[2] = 5.0  # no contact within the run
    data.ctrl[mjsim.actuator_id(model, "tail_length")] = 0.49
    mujoco.mj_forward(model, data)
    h_max, scale = _random_run(model, data, 150, np.random.default_rng(2), mjsim.LegPd.flight(model, a1))
    assert data.ncon == 0 and scale > 0.3
    assert h_max < 1e-6 * scale


def test_a1_mass_budget(a1):
    budget = mjcf.a1_mass_budget(a1)
    assert budget.trunk_mass == pytest.approx(a1.body.mass - 4 * sum(a1.legs.link_mass))
    eig = np.linalg.eigvalsh(budget.trunk_inertia)
    assert eig.min() > 0 and eig.max() <= eig.sum() - eig.max()
    # The shipped (tucked) flight posture reaches the paper's inertia exactly with a physical trunk.
    assert budget.exact
    np.testing.assert_allclose(budget.composite_inertia, np.diag(a1.body.inertia_diag), atol=1e-12)
    _check_budget_against_model(a1, budget)


def test_a1_mass_budget_refuses_an_unreachable_posture(a1):
    """Legs straight out at Menagerie's home posture already exceed Ixx 0.12: no trunk can close it."""
    home = dataclasses.replace(a1, legs=dataclasses.replace(a1.legs, flight_posture=(0.0, 0.9, -1.8)))
    budget = mjcf.a1_mass_budget(home)
    assert not budget.exact and 0 < budget.residual < 0.02
    with pytest.raises(mjcf.ModelError, match="not reachable with legs.flight_posture"):
        mjcf.a1_mass_budget(home, strict=True)
    _check_budget_against_model(home, budget)


def _check_budget_against_model(robot, budget):
    """Recompute trunk + legs about their CoM in the built model, independently of the budget code."""
    model = mjcf.load_model(robot, "a1", "2dof")
    data = _data(model)
    data.qpos[:7] = (0, 0, 0, 1, 0, 0, 0)
    mujoco.mj_forward(model, data)
    ids = [b for b in range(1, model.nbody) if b != mjsim.body_id(model, mjcf.TAIL_BODY)]
    m = model.body_mass[ids]
    com = (m[:, None] * data.xipos[ids]).sum(0) / m.sum()
    inertia = np.zeros((3, 3))
    for b in ids:
        r = data.xipos[b] - com
        rot = data.ximat[b].reshape(3, 3)
        inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T + model.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    assert m.sum() == pytest.approx(robot.body.mass, abs=1e-12)
    np.testing.assert_allclose(inertia, budget.composite_inertia, atol=1e-9)
    site = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, mjcf.BODY_COM_SITE)]
    np.testing.assert_allclose(site, com, atol=1e-12)
    base = data.xpos[mjsim.body_id(model, mjcf.TAIL_BODY)]
    np.testing.assert_allclose(base - com, robot.tail.base_position, atol=1e-12)


def test_imu_site_and_sensors(a1):
    rotated = dataclasses.replace(a1, imu=dataclasses.replace(a1.imu, mount_rpy_deg=(0.0, 0.0, 90.0)))
    model = mjcf.load_model(rotated, "a1", "2dof")
    data = _data(model)
    q_trunk = so3.quat_from_ypr(0.2, -0.3, 0.1)
    data.qpos[3:7] = mjsim.ours_to_mj_quat(q_trunk)
    data.qvel[3:6] = (0.5, -1.0, 2.0)  # trunk angular velocity, trunk frame
    mujoco.mj_forward(model, data)
    sensor = {n: model.sensor(n) for n in ("imu_quat", "imu_gyro", "imu_accel")}
    read = {n: data.sensordata[s.adr[0]:s.adr[0] + s.dim[0]] for n, s in sensor.items()}
    q_mount = so3.quat_from_ypr(np.pi / 2, 0.0, 0.0)
    q_imu = so3.quat_mul(q_trunk, q_mount)
    assert so3.geodesic_angle(mjsim.mj_quat_to_ours(read["imu_quat"]), q_imu) < 1e-9
    np.testing.assert_allclose(read["imu_gyro"], so3.quat_to_rot(q_mount).T @ [0.5, -1.0, 2.0], atol=1e-9)
    site = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, mjcf.IMU_SITE)]
    com = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, mjcf.BODY_COM_SITE)]
    np.testing.assert_allclose(so3.quat_to_rot(q_trunk).T @ (site - com), a1.imu.mount_position, atol=1e-12)


def test_a1_lands_on_its_feet_and_detects_trunk_contact(a1):
    model = mjcf.load_model(a1, "a1", "2dof")
    data = _data(model)
    data.qpos[2] = 0.35
    pd = mjsim.LegPd.flight(model, a1)
    touched = set()
    for _ in range(300):
        pd.apply(data)
        mujoco.mj_step(model, data)
        touched |= {k for k, f in mjsim.foot_forces(model, data).items() if f > 0}
        assert not mjsim.trunk_ground_contact(model, data)
    assert touched == {"FR", "FL", "RR", "RL"}
    # Upside down the trunk box hits the ground.
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[2] = 0.2
    data.qpos[3:7] = mjsim.ours_to_mj_quat(so3.quat_from_ypr(0.0, 0.0, np.pi))
    hit = False
    for _ in range(300):
        mujoco.mj_step(model, data)
        hit |= mjsim.trunk_ground_contact(model, data)
    assert hit


def test_platform_cushion_has_the_yaml_stiffness(platform):
    model = mjcf.load_model(platform, "test_platform", "2dof")
    data = _data(model)
    data.qpos[mjsim.joint_id(model, "cushion_z")] = 0.0
    data.qpos[mjsim._root_adr(model)[0] + 2] = 0.5 + platform.body.box_size[2] / 2 + 0.01
    for _ in range(2500):
        mujoco.mj_step(model, data)
    supported = model.body_mass[1:].sum()  # platform + tail + plate all rest on the spring
    sag = -data.qpos[model.jnt_qposadr[mjsim.joint_id(model, "cushion_z")]]
    assert sag == pytest.approx(supported * platform.gravity / platform.landing.cushion_stiffness, rel=1e-3)
    assert mjsim.trunk_ground_contact(model, data)  # the platform rests on the cushion


def test_accelerometer_reads_zero_in_free_fall(a1):
    model = mjcf.load_model(a1, "a1", "2dof")
    data = _data(model)
    s = model.sensor("imu_accel")
    np.testing.assert_allclose(data.sensordata[s.adr[0]:s.adr[0] + 3], 0.0, atol=1e-9)


def test_freefall_summary(a1):
    summary = mjsim.freefall_summary(a1, seconds=0.45, height=1.0)
    # Foot bottom starts 1.0 - (foot depth of the flight posture) - foot radius above the ground.
    _, thigh, calf = a1.legs.flight_posture
    depth = 0.2 * np.cos(thigh) + 0.2 * np.cos(thigh + calf)
    expect = np.sqrt(2 * (1.0 - depth - a1.legs.foot_radius) / a1.gravity)
    assert summary.first_contact_time == pytest.approx(expect, abs=3e-3)
    assert summary.first_contact_foot in {"FR", "FL", "RR", "RL"}
    assert summary.momentum_drift < 1e-9 and not summary.trunk_contact
    # implicitfast is first order: the CoM lags the parabola by about g h t / 2.
    assert summary.com_parabola_error < a1.gravity * 0.001 * 0.4
    assert max(abs(a) for a in summary.trunk_ypr_deg_at_contact) < 0.1
    text = summary.format()
    assert "first foot contact" in text and "steps/s" in text


@settings(max_examples=15, deadline=None)
@given(
    mass=st.floats(5.0, 20.0), mass_t=st.floats(0.3, 3.0),
    inertia=st.tuples(st.floats(0.05, 0.5), st.floats(0.05, 0.5), st.floats(0.05, 0.5)).filter(
        lambda i: max(i) <= sum(i) - max(i)),
    base=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
    l_max=st.floats(0.5, 0.8),  # landing_length_fraction 0.25 must stay above the 0.12 m minimum
)
def test_tsrbd_model_follows_any_valid_yaml(mass, mass_t, inertia, base, l_max):
    robot = load_robot("a1_tail")
    robot = dataclasses.replace(
        robot, body=dataclasses.replace(robot.body, mass=mass, inertia_diag=inertia),
        tail=dataclasses.replace(robot.tail, mass=mass_t, base_position=base, length_range=(0.12, l_max)))
    for tail in ("2dof", "3dof"):
        model = mjcf.load_model(robot, "tsrbd", tail)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # qpos0: identity, tail at zero and (3-DoF) full length
        assert model.body_mass.sum() == pytest.approx(mass + mass_t, rel=1e-14)
        np.testing.assert_allclose(model.body_inertia[mjsim.body_id(model, "body")], inertia, rtol=1e-14)
        end = data.xipos[mjsim.body_id(model, mjcf.TAIL_BODY)] - data.xpos[mjsim.body_id(model, "body")]
        np.testing.assert_allclose(end, np.asarray(base) + [-l_max, 0, 0], atol=1e-12)
