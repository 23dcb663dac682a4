"""A URDF of the robot generated from its YAML, so Foxglove's 3-D panel (and any URDF tool) shows
the robot and its tail moving in a log: the logger publishes it on /robot_description and the
tail's joint frames on /tf (records.foxglove).

Links and joints, with the names the log's transforms use:
  body      the YAML's body frame (origin at the CoM of trunk + legs in the flight posture, trunk
            axes): the frame of the IMU attitude. Root link.
  trunk     fixed, the trunk box; an A1's legs (hip, thigh, calf links; revolute joints as in the
            MuJoCo model) hang from it.
  tail_pitch_link  revolute `tail_pitch` about +y at tail.base_position,
  tail_yaw_link    revolute `tail_yaw` about +z of the pitched frame (R_bt = Ry(pitch) Rz(yaw)),
  tail_end         prismatic `tail_length` along -x whose value IS the length; the end mass.
  imu       fixed at imu.mount_position / mount_rpy_deg.
This is the kinematic tree of sim_harness.mjcf (tests/test_urdf.py loads both in MuJoCo and
compares every frame). Masses: the legs' and the tail's as configured; the trunk carries the rest
of body.mass at the Menagerie trunk CoM, with body.inertia_diag as a stand-in inertia (the MJCF
sizes the trunk so that trunk + legs match the configured inertia, which needs a simulator).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

BODY_FRAME = "body"
TRUNK_LINK = "trunk"
TAIL_LINKS = ("tail_pitch_link", "tail_yaw_link", "tail_end")
TAIL_JOINTS = ("tail_pitch", "tail_yaw", "tail_length")
IMU_LINK = "imu"
LEG_PARTS = ("hip", "thigh", "calf")
#: The trunk's own CoM in the trunk frame (MuJoCo Menagerie unitree_a1, kept by sim_harness.mjcf).
A1_TRUNK_COM = (0.0, 0.0041, -0.0005)
TAIL_ROD_RADIUS = 0.008
TAIL_END_RADIUS = 0.03
_COLORS = {"trunk": "0.25 0.25 0.28 1", "leg": "0.55 0.55 0.6 1", "tail": "0.9 0.4 0.1 1", "imu": "0.1 0.6 0.9 1"}


def _f(x: float) -> str:
    return repr(float(x))


def _v(xs: Any) -> str:
    return " ".join(_f(x) for x in np.asarray(xs, dtype=float).ravel())


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrs)


def leg_signs(leg: str) -> tuple[float, float]:
    """(front/hind, left/right) signs of a leg name such as 'FR' or 'RL'."""
    if len(leg) != 2 or leg[0] not in "FR" or leg[1] not in "RL":
        raise ValueError(f"legs.order entry {leg!r}: must be one of FR, FL, RR, RL")
    return (1.0 if leg[0] == "F" else -1.0), (1.0 if leg[1] == "L" else -1.0)


def leg_frames(legs: Any, leg: str) -> list[tuple[np.ndarray, str, np.ndarray]]:
    """Per link (hip, thigh, calf): joint origin in the parent link, joint axis, the link's CoM
    (the YAML gives the left leg's: y mirrored on the right, x of the hip on the hind legs)."""
    fx, sy = leg_signs(leg)
    hx, hy = legs.hip_offset
    origins = ([fx * hx, sy * hy, 0.0], [0.0, sy * legs.thigh_offset_y, 0.0], [0.0, 0.0, -legs.thigh_length])
    mirror = ([fx, sy, 1.0], [1.0, sy, 1.0], [1.0, sy, 1.0])
    axes = ("1 0 0", "0 1 0", "0 1 0")
    return [(np.asarray(o, dtype=float), a, np.asarray(legs.link_com[i], dtype=float) * m)
            for i, (o, a, m) in enumerate(zip(origins, axes, mirror))]


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "1 0 0":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def a1_body_origin(robot: Any) -> np.ndarray:
    """CoM of trunk + legs in the flight posture, in the trunk frame: the body frame's origin."""
    legs = robot.legs
    leg_mass = 4.0 * float(sum(legs.link_mass))
    total = float(robot.body.mass)
    moment = (total - leg_mass) * np.asarray(A1_TRUNK_COM)
    for leg in legs.order:
        pos, rot = np.zeros(3), np.eye(3)
        for (origin, axis, com), q, m in zip(leg_frames(legs, leg), legs.flight_posture, legs.link_mass):
            pos = pos + rot @ origin
            rot = rot @ _rot(axis, q)
            moment = moment + m * (pos + rot @ com)
    return moment / total


def _inertial(link: ET.Element, mass: float, com: Any, diag: Any) -> None:
    inertial = _sub(link, "inertial")
    _sub(inertial, "origin", xyz=_v(com), rpy="0 0 0")
    _sub(inertial, "mass", value=_f(mass))
    ixx, iyy, izz = (max(float(d), 1e-9) for d in diag)
    _sub(inertial, "inertia", ixx=_f(ixx), ixy="0", ixz="0", iyy=_f(iyy), iyz="0", izz=_f(izz))


def _visual(link: ET.Element, xyz: Any, geometry: str, color: str, rpy: str = "0 0 0", **size: str) -> None:
    vis = _sub(link, "visual")
    _sub(vis, "origin", xyz=_v(xyz), rpy=rpy)
    _sub(_sub(vis, "geometry"), geometry, **size)
    _sub(_sub(vis, "material", name=color), "color", rgba=_COLORS[color])


def _joint(root: ET.Element, name: str, kind: str, parent: str, child: str, xyz: Any,
           axis: str | None = None, limits: tuple[float, float, float, float] | None = None, rpy: str = "0 0 0") -> None:
    j = _sub(root, "joint", name=name, type=kind)
    _sub(j, "origin", xyz=_v(xyz), rpy=rpy)
    _sub(j, "parent", link=parent)
    _sub(j, "child", link=child)
    if axis is not None:
        _sub(j, "axis", xyz=axis)
    if limits is not None:
        lo, hi, effort, velocity = limits
        _sub(j, "limit", lower=_f(lo), upper=_f(hi), effort=_f(effort), velocity=_f(velocity))


def _legs(root: ET.Element, robot: Any) -> None:
    legs = robot.legs
    ranges = (legs.hip_range, legs.thigh_range, legs.calf_range)
    for leg in legs.order:
        parent = TRUNK_LINK
        for i, (origin, axis, com) in enumerate(leg_frames(legs, leg)):
            name = f"{leg}_{LEG_PARTS[i]}"
            link = _sub(root, "link", name=name)
            _inertial(link, legs.link_mass[i], com, legs.link_inertia_diag[i])
            if i > 0:   # thigh and calf: a rod down to the next joint / the foot
                length = legs.thigh_length if i == 1 else legs.calf_length
                _visual(link, [0.0, 0.0, -length / 2], "cylinder", "leg", radius="0.015", length=_f(length))
            if i == 2:
                _visual(link, [0.0, 0.0, -legs.calf_length], "sphere", "leg", radius=_f(legs.foot_radius))
            _joint(root, f"{name}_joint", "revolute", parent, name, origin, axis,
                   (ranges[i][0], ranges[i][1], legs.torque_limit, legs.velocity_limit))
            parent = name


def _tail(root: ET.Element, robot: Any) -> None:
    t = robot.tail
    lo, hi = (float(x) for x in t.length_range)
    pitch, yaw, end = (_sub(root, "link", name=n) for n in TAIL_LINKS)
    for link in (pitch, yaw):
        _inertial(link, 1e-6, [0, 0, 0], [1e-9] * 3)
    # The outer tube reaches the shortest length; the inner rod slides in it toward the base.
    _visual(yaw, [-lo / 2, 0.0, 0.0], "cylinder", "tail", rpy=f"0 {_f(math.pi / 2)} 0",
            radius=_f(1.4 * TAIL_ROD_RADIUS), length=_f(lo))
    _inertial(end, t.mass, [0, 0, 0], t.link_inertia_diag)
    _visual(end, [(hi - lo) / 2, 0.0, 0.0], "cylinder", "tail", rpy=f"0 {_f(math.pi / 2)} 0",
            radius=_f(TAIL_ROD_RADIUS), length=_f(hi - lo))
    _visual(end, [0.0, 0.0, 0.0], "sphere", "tail", radius=_f(TAIL_END_RADIUS))
    torque = [float(x) for x in t.torque_limit]
    speed = [float(x) for x in t.joint_velocity_limit]
    _joint(root, TAIL_JOINTS[0], "revolute", BODY_FRAME, TAIL_LINKS[0], t.base_position, "0 1 0",
           (*t.pitch_range, torque[0], speed[0]))
    _joint(root, TAIL_JOINTS[1], "revolute", TAIL_LINKS[0], TAIL_LINKS[1], [0, 0, 0], "0 0 1",
           (*t.yaw_range, torque[1], speed[1]))
    _joint(root, TAIL_JOINTS[2], "prismatic", TAIL_LINKS[1], TAIL_LINKS[2], [0, 0, 0], "-1 0 0",
           (lo, hi, 1000.0, float(t.retract_speed)))


def build_urdf(robot: Any) -> str:
    """URDF text of a RobotConfig (onboard.config.robot): A1 with legs, or the cuboid platform."""
    root = ET.Element("robot", name=f"tailright_{robot.name}")
    body = _sub(root, "link", name=BODY_FRAME)
    box = _v(robot.body.box_size)
    if robot.body.kind == "a1" and robot.legs is not None:
        origin = a1_body_origin(robot)
        trunk = _sub(root, "link", name=TRUNK_LINK)
        leg_mass = 4.0 * float(sum(robot.legs.link_mass))
        _inertial(trunk, float(robot.body.mass) - leg_mass, A1_TRUNK_COM, robot.body.inertia_diag)
        _visual(trunk, [0, 0, 0], "box", "trunk", size=box)
        _joint(root, "trunk_fixed", "fixed", BODY_FRAME, TRUNK_LINK, -origin)
        _legs(root, robot)
    else:
        _inertial(body, robot.body.mass, [0, 0, 0], robot.body.inertia_diag)
        _visual(body, [0, 0, 0], "box", "trunk", size=box)
    _tail(root, robot)
    imu = _sub(root, "link", name=IMU_LINK)
    _visual(imu, [0, 0, 0], "box", "imu", size="0.03 0.03 0.01")
    roll, pitch, yaw = (math.radians(float(a)) for a in robot.imu.mount_rpy_deg)
    _joint(root, "imu_fixed", "fixed", BODY_FRAME, IMU_LINK, robot.imu.mount_position, rpy=_v([roll, pitch, yaw]))
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def tail_base_of(urdf: str) -> tuple[float, float, float]:
    """The tail_pitch joint's origin (the tail base in the body frame) read back from a URDF."""
    root = ET.fromstring(urdf)
    for j in root.iter("joint"):
        if j.get("name") == TAIL_JOINTS[0]:
            origin = j.find("origin")
            xyz = (origin.get("xyz") if origin is not None else None) or "0 0 0"
            x, y, z = (float(v) for v in xyz.split())
            return (x, y, z)
    raise ValueError(f"URDF has no joint {TAIL_JOINTS[0]!r}")
