"""MuJoCo models (MJCF) of Tailright, generated from the robot YAML so the simulator never drifts
from the numbers the planner uses.

Three kinds, all with the tail of the reference problem (host_tools.problem; one body at the
tail base; hinge "tail_pitch" about +y, then hinge "tail_yaw" about +z of the pitched frame, so
R_bt = Ry(pitch) Rz(yaw); for 3-DoF a slide "tail_length" along -x whose qpos IS the length; the
tail mass a point at the end). Actuators: torque motors "tail_pitch", "tail_yaw" (ctrl in N m,
limited to tail.torque_limit); with 3 DoF the length servo "tail_length" (ctrl: target length, m)
plus "tail_length_rate" (ctrl: target speed, m/s, feed-forward so a ramp is tracked without lag).

- "tsrbd": the planner's tailed single rigid body. A free body whose origin is its CoM, the tail,
  no joint damping, no contacts, RK4 at 2 ms: the cross-check partner of host_tools.model.
- "a1": the tailed Unitree A1 (trunk, 12 leg joints, 3-DoF tail, feet on a ground plane, IMU).
  Its trunk mass and inertia are chosen so that trunk + legs in the flight posture have the
  configured body mass and inertia about their CoM (see `a1_mass_budget`): the plan's model and
  the simulated robot then agree. Where no physical trunk can (the shipped flight posture: the
  legs alone give Ixx 0.125 > 0.12 kg m^2), the nearest physical trunk is used and
  `A1MassBudget.residual` says by how much they differ. The body frame of the YAML (origin at that CoM, trunk axes) is
  the site "body_com"; the tail base and the IMU mount are placed relative to it.
- "test_platform": the cuboid flight-phase test body with the same tail, dropped on a cushion.

Conventions: the free joint is named "root"; MuJoCo stores its quaternion (w, x, y, z) — convert
only with sim_harness.mjsim.mj_quat_to_ours / ours_to_mj_quat.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from onboard.common import so3
from onboard.config import load_robot, urdf

KINDS = ("tsrbd", "a1", "test_platform")
TAILS = ("2dof", "3dof")
INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")

ROOT_JOINT = "root"
TAIL_BODY = "tail"
TAIL_JOINTS = ("tail_pitch", "tail_yaw", "tail_length")
LENGTH_RATE_ACTUATOR = "tail_length_rate"
BODY_COM_SITE = "body_com"
IMU_SITE = "imu"
TRUNK_GEOM = "trunk_box"
FLOOR_GEOM = "floor"
CUSHION_GEOM = "cushion"
LEG_JOINTS = ("hip", "thigh", "calf")

# MuJoCo needs a positive inertia on every moving body; 1e-12 kg m^2 is 1e-11 of the body's
# inertia, far below the 1e-6 rad cross-check tolerance, so the tail stays a point mass.
POINT_INERTIA = 1e-12
# The worm-gear length drive is non-backdrivable and stiff: in the host model the length is a
# velocity-controlled coordinate. MuJoCo drives the slide with a PD servo split into two
# actuators, "tail_length" (kp on the length target) and "tail_length_rate" (kv on the speed
# target), so a moving target is tracked without the kv * speed lag of a plain position servo.
# 1e5 N/m moves a 1.25 kg end mass at 283 rad/s: resolved by a 1 ms step, holds the 60 N
# centrifugal load of a fast swing within 0.6 mm; critically damped.
LENGTH_SERVO_KP = 1.0e5
# Leg joint dynamics of the MuJoCo Menagerie A1 (google-deepmind/mujoco_menagerie, unitree_a1/a1.xml).
# The armature (reflected rotor inertia) matters at touch-down, where it about doubles the calf's
# inertia. MuJoCo adds it to the joint's mass without a reaction on the trunk, so angular momentum
# is not exactly conserved when the legs accelerate; with the legs held in the flight posture the
# error stays below 2e-7 of the tail's momentum (tests/test_mjcf.py, `tailright model check`).
LEG_DAMPING = {"hip": 1.0, "thigh": 2.0, "calf": 2.0}
LEG_FRICTIONLOSS = 0.2
LEG_ARMATURE = 0.01
OTHER_FRICTION = 0.6  # Menagerie's friction of every geom but the feet
# Collision bits: robot geoms touch the ground/cushion only, never each other.
_ROBOT_BITS = {"contype": "2", "conaffinity": "1"}
_GROUND_BITS = {"contype": "1", "conaffinity": "2"}
_NO_COLLISION = {"contype": "0", "conaffinity": "0"}
TRIANGLE_MARGIN = 1e-6  # kg m^2 kept inside the triangle inequality for the trunk inertia


class ModelError(ValueError):
    """A model cannot be built from the given robot configuration; the message says why."""


def _f(x: float) -> str:
    """Full precision: cross-checks run at 1e-9, so no value may be rounded on the way to XML."""
    return repr(float(x))


def _v(xs: Any) -> str:
    return " ".join(_f(x) for x in np.asarray(xs, dtype=float).ravel())


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k: v for k, v in attrs.items() if v is not None})


# --------------------------------------------------------------------------- mass budget


@dataclass(frozen=True)
class A1MassBudget:
    """How the A1 trunk was sized so that trunk + legs match the configured rigid body.

    All vectors and tensors are in trunk coordinates with the legs in the flight posture.
    `exact` is False when no physical trunk (positive definite, triangle inequality) reaches the
    configured inertia; the trunk is then the nearest physical one and `residual` says how far the
    composite is from the configuration.
    """

    trunk_mass: float
    trunk_com: np.ndarray  # (3,) trunk CoM in the trunk frame
    trunk_inertia: np.ndarray  # (3, 3) about the trunk CoM
    body_com: np.ndarray  # (3,) CoM of trunk + legs = origin of the YAML's body frame
    composite_inertia: np.ndarray  # (3, 3) trunk + legs about body_com, as built
    target_inertia: np.ndarray  # (3, 3) diag(body.inertia_diag)
    leg_mass: float
    exact: bool

    @property
    def residual(self) -> float:
        """Largest entry of |composite - target| (kg m^2)."""
        return float(np.max(np.abs(self.composite_inertia - self.target_inertia)))


def _physical(eig: np.ndarray, margin: float) -> bool:
    e = np.sort(eig)
    return bool(e[0] > margin and e[2] <= e[0] + e[1] - margin)


def _project_physical(eig: np.ndarray, margin: float) -> np.ndarray:
    """Nearest (Euclidean) principal moments with e_i >= margin and e_i <= e_j + e_k - margin.

    Dykstra's alternating projections onto the six half-spaces; converges for this convex set.
    """
    normals = [np.eye(3)[i] * -1.0 for i in range(3)]  # -e_i <= -margin
    bounds = [-margin] * 3
    for i in range(3):
        n = np.ones(3) * -1.0
        n[i] = 1.0  # e_i - e_j - e_k <= -margin
        normals.append(n)
        bounds.append(-margin)
    x = np.asarray(eig, dtype=float).copy()
    incr = [np.zeros(3) for _ in normals]
    for _ in range(2000):
        prev = x.copy()
        for k, (n, b) in enumerate(zip(normals, bounds)):
            y = x + incr[k]
            viol = n @ y - b
            x = y - (max(viol, 0.0) / (n @ n)) * n
            incr[k] = y - x
        if np.max(np.abs(x - prev)) < 1e-15:
            break
    return x


def _leg_composite(robot: Any, trunk_mass: float, trunk_com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CoM and inertia (without the trunk's own rotational inertia) of trunk point mass + legs in
    the flight posture, from MuJoCo's own kinematics so the budget and the simulation agree."""
    xml = _build(robot, "a1", "3dof", "RK4", 0.001, trunk_override=(trunk_mass, trunk_com, np.eye(3) * 1e-3))
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[:3] = 0.0
    data.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_kinematics(model, data)
    tail_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, TAIL_BODY)
    trunk_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    ids = [b for b in range(1, model.nbody) if b != tail_id]
    m = model.body_mass[ids]
    pos = data.xipos[ids]
    com = (m[:, None] * pos).sum(axis=0) / m.sum()
    inertia = np.zeros((3, 3))
    for b, mb, p in zip(ids, m, pos):
        r = p - com
        inertia += mb * (r @ r * np.eye(3) - np.outer(r, r))
        if b != trunk_id:
            rot = data.ximat[b].reshape(3, 3)
            inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T
    return com, inertia


def a1_mass_budget(robot: Any, strict: bool = False) -> A1MassBudget:
    """Trunk mass = body.mass - legs; trunk inertia = configured inertia - legs' share.

    The leg links keep their Menagerie masses; the trunk CoM keeps the Menagerie position
    (0, 0.0041, -0.0005) — moving it only adds parallel-axis inertia. With `strict` an
    unreachable configuration raises ModelError instead of using the nearest physical trunk.
    """
    legs = _require_legs(robot)
    leg_mass = 4.0 * float(sum(legs.link_mass))
    trunk_mass = float(robot.body.mass) - leg_mass
    if trunk_mass <= 0.0:
        raise ModelError(
            f"robot {robot.name!r}: body.mass {robot.body.mass} kg must exceed the legs' "
            f"4 x sum(legs.link_mass) = {leg_mass:.4f} kg"
        )
    trunk_com = np.array(urdf.A1_TRUNK_COM)
    com, legs_inertia = _leg_composite(robot, trunk_mass, trunk_com)
    target = np.diag(np.asarray(robot.body.inertia_diag, dtype=float))
    needed = target - legs_inertia
    needed = 0.5 * (needed + needed.T)
    eig, vec = np.linalg.eigh(needed)
    exact = _physical(eig, TRIANGLE_MARGIN)
    if not exact:
        if strict:
            raise ModelError(
                f"robot {robot.name!r}: body.inertia_diag {list(robot.body.inertia_diag)} is not "
                f"reachable with legs.flight_posture {list(legs.flight_posture)}: the trunk would need "
                f"principal moments {np.round(eig, 5).tolist()} kg m^2 (must be > 0 and satisfy the "
                "triangle inequality)"
            )
        eig = _project_physical(eig, 2.0 * TRIANGLE_MARGIN)
    trunk_inertia = vec @ np.diag(eig) @ vec.T
    return A1MassBudget(
        trunk_mass=trunk_mass,
        trunk_com=trunk_com,
        trunk_inertia=trunk_inertia,
        body_com=com,
        composite_inertia=legs_inertia + trunk_inertia,
        target_inertia=target,
        leg_mass=leg_mass,
        exact=exact,
    )


def _require_legs(robot: Any) -> Any:
    if getattr(robot, "legs", None) is None:
        raise ModelError(f"robot {robot.name!r} has no legs section: kind 'a1' needs one")
    return robot.legs


# --------------------------------------------------------------------------- XML pieces


def _root(name: str, robot: Any, integrator: str, timestep: float, contact: bool) -> ET.Element:
    root = ET.Element("mujoco", model=name)
    # inertiafromgeom false: every mass comes from the YAML, no visual geom adds any.
    _sub(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    opt = _sub(
        root,
        "option",
        timestep=_f(timestep),
        integrator=integrator,
        gravity=_v([0.0, 0.0, -float(robot.gravity)]),
        cone="elliptic",
        impratio="100",
    )
    if not contact:
        _sub(opt, "flag", contact="disable")
    return root


def _add_tail(parent: ET.Element, robot: Any, tail: str, base: np.ndarray, limited: bool) -> None:
    """One tail body: hinges compose in order (pitch, then yaw about the pitched z), then the slide."""
    t = robot.tail
    l_max = float(t.length_range[1])
    inertia = np.maximum(np.asarray(t.link_inertia_diag, dtype=float), POINT_INERTIA)
    if tail == "3dof":
        # The body origin sits at full length so qpos0 (= ref) is the full length; the hinge
        # anchors are moved back to the base; slide displacement is (qpos - ref) along -x.
        body = _sub(parent, "body", name=TAIL_BODY, pos=_v(base + np.array([-l_max, 0.0, 0.0])))
        anchor = _v([l_max, 0.0, 0.0])
    else:
        body = _sub(parent, "body", name=TAIL_BODY, pos=_v(base))
        anchor = _v([0.0, 0.0, 0.0])
    mass_pos = [0.0, 0.0, 0.0] if tail == "3dof" else [-l_max, 0.0, 0.0]
    _sub(body, "inertial", mass=_f(t.mass), pos=_v(mass_pos), diaginertia=_v(inertia))
    pitch_range = t.pitch_range if limited else None
    yaw_range = t.yaw_range if limited else None
    _sub(body, "joint", name=TAIL_JOINTS[0], type="hinge", pos=anchor, axis="0 1 0",
         range=_v(pitch_range) if pitch_range is not None else None)
    _sub(body, "joint", name=TAIL_JOINTS[1], type="hinge", pos=anchor, axis="0 0 1",
         range=_v(yaw_range) if yaw_range is not None else None)
    if tail == "3dof":
        _sub(body, "joint", name=TAIL_JOINTS[2], type="slide", pos=anchor, axis="-1 0 0",
             ref=_f(l_max), range=_v(t.length_range) if limited else None)
    _sub(body, "geom", name="tail_end", type="sphere", size="0.03", pos=_v(mass_pos),
         rgba="0.9 0.4 0.1 1", group="1", **_NO_COLLISION)


def _tail_actuators(actuator: ET.Element, robot: Any, tail: str) -> None:
    t = robot.tail
    for joint, limit in zip(TAIL_JOINTS[:2], t.torque_limit):
        _sub(actuator, "motor", name=joint, joint=joint, gear="1", ctrlrange=_v([-limit, limit]))
    if tail == "3dof":
        kv = 2.0 * math.sqrt(LENGTH_SERVO_KP * float(t.mass))
        _sub(actuator, "position", name=TAIL_JOINTS[2], joint=TAIL_JOINTS[2], kp=_f(LENGTH_SERVO_KP),
             ctrlrange=_v(t.length_range))
        _sub(actuator, "velocity", name=LENGTH_RATE_ACTUATOR, joint=TAIL_JOINTS[2], kv=_f(kv),
             ctrlrange=_v([-t.retract_speed, t.retract_speed]))


def _add_leg(trunk: ET.Element, legs: Any, leg: str) -> None:
    try:
        frames = urdf.leg_frames(legs, leg)   # the kinematic tree the URDF of the log shares
    except ValueError as exc:
        raise ModelError(str(exc)) from None
    ranges = {"hip": legs.hip_range, "thigh": legs.thigh_range, "calf": legs.calf_range}
    parent = trunk
    for i, (part, (origin, axis, com)) in enumerate(zip(LEG_JOINTS, frames)):
        body = _sub(parent, "body", name=f"{leg}_{part}", pos=_v(origin))
        _sub(body, "inertial", mass=_f(legs.link_mass[i]), pos=_v(com), diaginertia=_v(legs.link_inertia_diag[i]))
        _sub(body, "joint", name=f"{leg}_{part}_joint", type="hinge", axis=axis, range=_v(ranges[part]),
             damping=_f(LEG_DAMPING[part]), frictionloss=_f(LEG_FRICTIONLOSS), armature=_f(LEG_ARMATURE))
        parent = body
    foot = [0.0, 0.0, -legs.calf_length]
    # condim 3 (sliding friction only): Menagerie's condim 6 adds torsional 0.02 and rolling 0.01
    # friction that keep a standing robot's round feet from spinning and rolling; at touch-down
    # those torques are negligible next to the leg servos' and they add solver parameters with no
    # measured value. Elliptic cones and impratio 100 are kept from Menagerie (less foot creep).
    _sub(parent, "geom", name=f"{leg}_foot", type="sphere", size=_f(legs.foot_radius), pos=_v(foot),
         friction=_v([legs.foot_friction, 0.02, 0.01]), condim="3", priority="1", **_ROBOT_BITS)
    # Touch sensors count contacts whose point lies inside the site: a slightly larger sphere.
    _sub(parent, "site", name=f"{leg}_foot", type="sphere", size=_f(1.25 * legs.foot_radius), pos=_v(foot))


def _imu_site(trunk: ET.Element, robot: Any, origin: np.ndarray) -> None:
    """IMU pose: the YAML mount is in the body frame, whose origin is `origin` in this body."""
    roll, pitch, yaw = np.radians(np.asarray(robot.imu.mount_rpy_deg, dtype=float))
    rot = so3.quat_to_rot(so3.quat_from_ypr(yaw, pitch, roll))
    pos = origin + np.asarray(robot.imu.mount_position, dtype=float)
    _sub(trunk, "site", name=IMU_SITE, pos=_v(pos), xyaxes=_v(np.concatenate([rot[:, 0], rot[:, 1]])),
         size="0.01")


def _imu_sensors(root: ET.Element) -> ET.Element:
    sensor = _sub(root, "sensor")
    _sub(sensor, "accelerometer", name="imu_accel", site=IMU_SITE)
    _sub(sensor, "gyro", name="imu_gyro", site=IMU_SITE)
    _sub(sensor, "framequat", name="imu_quat", objtype="site", objname=IMU_SITE)
    return sensor


def _floor(world: ET.Element, friction: float) -> None:
    _sub(world, "geom", name=FLOOR_GEOM, type="plane", size="0 0 0.05", friction=_v([friction, 0.005, 0.0001]),
         **_GROUND_BITS)


# --------------------------------------------------------------------------- the three kinds


def _tsrbd(root: ET.Element, robot: Any, tail: str) -> None:
    world = _sub(root, "worldbody")
    body = _sub(world, "body", name="body", pos="0 0 1.85")
    _sub(body, "freejoint", name=ROOT_JOINT)
    _sub(body, "inertial", mass=_f(robot.body.mass), pos="0 0 0", diaginertia=_v(robot.body.inertia_diag))
    _sub(body, "geom", name="body_box", type="box", size=_v(np.asarray(robot.body.box_size) / 2), group="1",
         **_NO_COLLISION)
    _sub(body, "site", name=BODY_COM_SITE, size="0.01")
    # Joint limits belong to the optimisation problem, not to the tSRBD's dynamics.
    _add_tail(body, robot, tail, np.asarray(robot.tail.base_position, dtype=float), limited=False)
    _tail_actuators(_sub(root, "actuator"), robot, tail)


def _a1(root: ET.Element, robot: Any, tail: str, trunk_override: tuple | None) -> None:
    legs = _require_legs(robot)
    if trunk_override is None:
        budget = a1_mass_budget(robot)
        mass, com, inertia, origin = budget.trunk_mass, budget.trunk_com, budget.trunk_inertia, budget.body_com
    else:
        (mass, com, inertia), origin = trunk_override, np.zeros(3)
    world = _sub(root, "worldbody")
    _floor(world, OTHER_FRICTION)
    _sub(world, "light", pos="0 0 3", dir="0 0 -1", directional="true")
    trunk = _sub(world, "body", name="trunk", pos="0 0 1.0")
    _sub(trunk, "freejoint", name=ROOT_JOINT)
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    _sub(trunk, "inertial", mass=_f(mass), pos=_v(com), fullinertia=_v(full))
    _sub(trunk, "geom", name=TRUNK_GEOM, type="box", size=_v(np.asarray(robot.body.box_size) / 2),
         friction=_v([OTHER_FRICTION, 0.005, 0.0001]), **_ROBOT_BITS)
    _sub(trunk, "site", name=BODY_COM_SITE, pos=_v(origin), size="0.01")
    _imu_site(trunk, robot, origin)
    for leg in legs.order:
        _add_leg(trunk, legs, leg)
    _add_tail(trunk, robot, tail, origin + np.asarray(robot.tail.base_position, dtype=float), limited=True)
    actuator = _sub(root, "actuator")
    # Torque motors: the leg servo PD is the harness's job (it emulates the motor drivers).
    for leg in legs.order:
        for part in LEG_JOINTS:
            _sub(actuator, "motor", name=f"{leg}_{part}", joint=f"{leg}_{part}_joint", gear="1",
                 ctrlrange=_v([-legs.torque_limit, legs.torque_limit]))
    _tail_actuators(actuator, robot, tail)
    sensor = _imu_sensors(root)
    for leg in legs.order:
        _sub(sensor, "touch", name=f"{leg}_foot_touch", site=f"{leg}_foot")
    qpos = [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0] + list(legs.flight_posture) * len(legs.order)
    qpos += [0.0, 0.0] + ([float(robot.tail.length_range[1])] if tail == "3dof" else [])
    _sub(_sub(root, "keyframe"), "key", name="flight", qpos=_v(qpos))


def _test_platform(root: ET.Element, robot: Any, tail: str) -> None:
    landing = getattr(robot, "landing", None)
    if landing is None:
        raise ModelError(f"robot {robot.name!r} has no landing section: kind 'test_platform' needs its cushion")
    world = _sub(root, "worldbody")
    _floor(world, OTHER_FRICTION)
    _sub(world, "light", pos="0 0 3", dir="0 0 -1", directional="true")
    # The cushion: a plate on a vertical slide with the YAML's stiffness and damping in N/m and
    # N s/m (a plane's solref would be per unit of an effective mass that depends on the contacts).
    plate_half = 0.02
    plate = _sub(world, "body", name="cushion", pos=_v([0.0, 0.0, 0.5 - plate_half]))
    _sub(plate, "joint", name="cushion_z", type="slide", axis="0 0 1", range="-0.45 0.0",
         stiffness=_f(landing.cushion_stiffness), damping=_f(landing.cushion_damping))
    _sub(plate, "inertial", mass="0.1", pos="0 0 0", diaginertia="1e-3 1e-3 1e-3")
    _sub(plate, "geom", name=CUSHION_GEOM, type="box", size=_v([0.6, 0.6, plate_half]),
         friction=_v([OTHER_FRICTION, 0.005, 0.0001]), **_GROUND_BITS)
    body = _sub(world, "body", name="body", pos="0 0 1.5")
    _sub(body, "freejoint", name=ROOT_JOINT)
    _sub(body, "inertial", mass=_f(robot.body.mass), pos="0 0 0", diaginertia=_v(robot.body.inertia_diag))
    _sub(body, "geom", name=TRUNK_GEOM, type="box", size=_v(np.asarray(robot.body.box_size) / 2),
         friction=_v([OTHER_FRICTION, 0.005, 0.0001]), **_ROBOT_BITS)
    _sub(body, "site", name=BODY_COM_SITE, size="0.01")
    _imu_site(body, robot, np.zeros(3))
    _add_tail(body, robot, tail, np.asarray(robot.tail.base_position, dtype=float), limited=True)
    _tail_actuators(_sub(root, "actuator"), robot, tail)
    _imu_sensors(root)
    # qpos follows the tree: the cushion slide (defined first), the platform, the tail.
    qpos = [0.0] + [0.0, 0.0, 1.5, 1.0, 0.0, 0.0, 0.0] + [0.0, 0.0]
    qpos += [float(robot.tail.length_range[1])] if tail == "3dof" else []
    _sub(_sub(root, "keyframe"), "key", name="flight", qpos=_v(qpos))


def _build(robot: Any, kind: str, tail: str, integrator: str, timestep: float,
           trunk_override: tuple | None = None) -> str:
    contact = kind != "tsrbd"
    root = _root(f"tailright_{robot.name}_{kind}_{tail}", robot, integrator, timestep, contact)
    if kind == "tsrbd":
        _tsrbd(root, robot, tail)
    elif kind == "a1":
        _a1(root, robot, tail, trunk_override)
    else:
        _test_platform(root, robot, tail)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


_DEFAULTS = {"tsrbd": ("RK4", 0.002), "a1": ("implicitfast", 0.001), "test_platform": ("implicitfast", 0.001)}


def build_mjcf(robot: Any, kind: str = "tsrbd", tail: str = "2dof", integrator: str | None = None,
               timestep: float | None = None) -> str:
    """MJCF text of one model. Defaults: tsrbd RK4 at 2 ms (the planner's grid; 1 ms with the
    3-DoF tail, see below), a1 and test_platform implicitfast at 1 ms (the paper's 1 kHz; stable
    with contacts and damping)."""
    if kind not in KINDS:
        raise ModelError(f"model kind {kind!r}: must be one of {', '.join(KINDS)}")
    if tail not in TAILS:
        raise ModelError(f"tail {tail!r}: must be one of {', '.join(TAILS)}")
    integrator = integrator or _DEFAULTS[kind][0]
    if integrator not in INTEGRATORS:
        raise ModelError(f"integrator {integrator!r}: must be one of {', '.join(INTEGRATORS)}")
    if timestep is None:
        # The 3-DoF length servo (283 rad/s) needs 1 ms; at 2 ms RK4 a retracting swing loses
        # ~1e-3 of the tail's angular momentum, at 1 ms 3e-5.
        timestep = 0.001 if tail == "3dof" else _DEFAULTS[kind][1]
    timestep = float(timestep)
    if not (math.isfinite(timestep) and 0.0 < timestep <= 0.05):
        raise ModelError(f"timestep {timestep!r} s: must be in (0, 0.05]")
    return _build(robot, kind, tail, integrator, timestep)


def load_model(robot: Any, kind: str = "tsrbd", tail: str = "2dof", integrator: str | None = None,
               timestep: float | None = None) -> mujoco.MjModel:
    """Compiled model; `robot` is a RobotConfig or a name/path for onboard.config.load_robot."""
    if isinstance(robot, str):
        robot = load_robot(robot)
    return mujoco.MjModel.from_xml_string(build_mjcf(robot, kind, tail, integrator, timestep))
