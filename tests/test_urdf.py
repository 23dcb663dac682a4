"""The URDF of the logs (onboard.config.urdf) against the MJCF the simulator runs: MuJoCo's own URDF
parser loads it, and every leg frame and the tail's end mass sit where the MJCF puts them, at
random joint angles; the tail transforms of the log (records.foxglove) compose to the same point."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from onboard.common import so3
from onboard.config import load_robot
from onboard.config.urdf import BODY_FRAME, TAIL_JOINTS, TAIL_LINKS, build_urdf, tail_base_of
from onboard.records.foxglove import TransformBuilder
from sim_harness import mjcf

LEGS = ("FR", "FL", "RR", "RL")


def _urdf_model(robot) -> mujoco.MjModel:
    # MuJoCo fixes the URDF's root link (body) to the world at the origin.
    return mujoco.MjModel.from_xml_string(build_urdf(robot))


def _set(model, data, joint: str, value: float) -> None:
    data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]] = value


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_urdf_has_the_mjcf_kinematics(seed: int) -> None:
    robot = load_robot("a1_tail")
    rng = np.random.default_rng(seed)
    u = _urdf_model(robot)
    m = mjcf.load_model(robot, "a1", "3dof")
    du, dm = mujoco.MjData(u), mujoco.MjData(m)
    # The MJCF's free root placed so that its body frame (site body_com) is the world origin.
    com = mjcf.a1_mass_budget(robot).body_com
    dm.qpos[:3], dm.qpos[3:7] = -com, (1.0, 0.0, 0.0, 0.0)
    lo, hi = robot.tail.length_range
    angles = {TAIL_JOINTS[0]: rng.uniform(-1.0, 2.0), TAIL_JOINTS[1]: rng.uniform(-1.0, 1.0),
              TAIL_JOINTS[2]: rng.uniform(lo, hi)}
    for leg in LEGS:
        for part, (a, b) in zip(("hip", "thigh", "calf"), (robot.legs.hip_range, robot.legs.thigh_range,
                                                            robot.legs.calf_range)):
            angles[f"{leg}_{part}_joint"] = rng.uniform(a, b)
    for name, value in angles.items():
        _set(u, du, name, value)
        _set(m, dm, name, value)
    mujoco.mj_kinematics(u, du)
    mujoco.mj_kinematics(m, dm)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, mjcf.BODY_COM_SITE)
    assert np.allclose(dm.site_xpos[site], 0.0, atol=1e-12)
    for leg in LEGS:
        for part in ("hip", "thigh", "calf"):
            name = f"{leg}_{part}"
            bu, bm = (mujoco.mj_name2id(x, mujoco.mjtObj.mjOBJ_BODY, name) for x in (u, m))
            assert du.xpos[bu] == pytest.approx(dm.xpos[bm], abs=1e-9), name
            assert du.xipos[bu] == pytest.approx(dm.xipos[bm], abs=1e-9), name   # the link's CoM too
    end = mujoco.mj_name2id(u, mujoco.mjtObj.mjOBJ_BODY, TAIL_LINKS[2])
    tail = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.TAIL_BODY)
    assert du.xipos[end] == pytest.approx(dm.xipos[tail], abs=1e-9)     # the end mass
    assert u.body_mass[end] == robot.tail.mass

    # The log's /tf for the same tail state composes to the same point.
    tb = TransformBuilder(tail_base_of(build_urdf(robot)))
    tb.imu({"quat_xyzw": [0.0, 0.0, 0.0, 1.0]})
    msg = tb.tail_state(0, 0, {"pitch_rad": angles[TAIL_JOINTS[0]], "yaw_rad": angles[TAIL_JOINTS[1]],
                               "length_m": angles[TAIL_JOINTS[2]]})
    frames = {t["child_frame_id"]: t for t in msg["transforms"]}
    p, frame = np.zeros(3), TAIL_LINKS[2]
    while frame != BODY_FRAME:
        t = frames[frame]
        r = t["rotation"]
        p = so3.quat_to_rot(np.array([r["x"], r["y"], r["z"], r["w"]])) @ p + np.array(
            [t["translation"][k] for k in "xyz"])
        frame = t["parent_frame_id"]
    assert p == pytest.approx(dm.xipos[tail], abs=1e-9)


def test_the_platform_urdf_and_the_imu_mount() -> None:
    robot = load_robot("test_platform")
    text = build_urdf(robot)
    model = _urdf_model(robot)
    assert {model.body(i).name for i in range(model.nbody)} >= set(TAIL_LINKS)
    assert "<link name=\"imu\">" in text and tail_base_of(text) == pytest.approx(robot.tail.base_position)
    r = build_urdf(load_robot("a1_tail"))
    assert f'rpy="{" ".join(repr(math.radians(a)) for a in (0.0, 0.0, 0.0))}"' in r


def test_a_urdf_without_the_tail_joint_is_refused() -> None:
    with pytest.raises(ValueError, match="tail_pitch"):
        tail_base_of("<robot name='x'><link name='body'/></robot>")
