"""The MuJoCo plant of the harness: the tailed A1 (model b) or the test platform (model c).

One `Plant` steps one model at its timestep (1 kHz) and is the only place emulators touch
physics. Per step (`step()`), in this order:
  * the tail hinge torques set by the motor emulators (already through the differential),
    applied as generalised forces (not through the MJCF's joint motors, whose ctrlrange of
    +-9 N m per JOINT would clip what two 9 N m motors can put on one joint together);
  * the length drive: the slide is tied to the worm nut's position and speed (set by the
    VESC emulator; held where it is when nobody drives it, the worm is self-locking) by the
    MJCF's stiff split servo ("tail_length" kp on the nut position, "tail_length_rate" kv on
    the nut speed, so a moving nut is followed without lag); their summed actuator force is
    the force the worm transmits (`length_force`);
  * the leg torques set by the leg servo emulator (MJCF motors, +-33.5 N m);
  * mj_step; ground truth: first contact and trunk-ground contact.

Timing convention: MuJoCo computes sensors and contacts in the forward pass at the START of
mj_step. After `step()` the IMU reading and the contacts therefore describe the state one
step ago (their `t` says so); joint states (tail, length, legs) are the current state.

Model errors (`ModelErrors`) change only the simulated robot (its robot config is rebuilt
with the scaled values), never the config the daemon was given: the plan's model is then
wrong by exactly that much.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from onboard.common import so3
from onboard.config import with_overrides
from sim_harness import mjcf, mjsim
from sim_harness.emulators.lpms_emu import ImuReading, resting_reading


class PlantError(ValueError):
    """The plant cannot do what was asked (missing joints, bad initial state)."""


@dataclass(frozen=True)
class ModelErrors:
    """How the simulated robot differs from the configured one (1.0 = no error)."""

    tail_mass_scale: float = 1.0
    inertia_scale: float = 1.0   # body.inertia_diag (the A1 trunk is re-sized to match it)

    def apply(self, robot: Any) -> Any:
        for name, v in (("tail_mass_scale", self.tail_mass_scale),
                        ("inertia_scale", self.inertia_scale)):
            if not (math.isfinite(v) and v > 0):
                raise PlantError(f"ModelErrors.{name} = {v!r}: must be a finite number > 0")
        over: dict[str, Any] = {}
        if self.tail_mass_scale != 1.0:
            over["tail.mass"] = robot.tail.mass * self.tail_mass_scale
        if self.inertia_scale != 1.0:
            over["body.inertia_diag"] = tuple(x * self.inertia_scale for x in robot.body.inertia_diag)
        return with_overrides(robot, over) if over else robot


@dataclass(frozen=True)
class Truth:
    """Ground truth of the simulated robot (world frame unless said otherwise)."""

    t: float
    body_position: np.ndarray     # (3,) origin of the YAML body frame (configured body CoM)
    body_quat: np.ndarray         # (4,) x, y, z, w: body to world
    body_omega: np.ndarray        # (3,) body frame
    body_velocity: np.ndarray     # (3,) of body_position
    tail_q: np.ndarray            # (2,) or (3,): pitch, yaw[, length]
    tail_dq: np.ndarray
    com: np.ndarray               # (3,) whole robot
    angular_momentum: np.ndarray  # (3,) about the whole-robot CoM


class Plant:
    """Model (b) "a1" or (c) "test_platform" of `robot`, stepped at the model's timestep."""

    def __init__(self, robot: Any, kind: str = "a1", tail: str = "3dof", *,
                 errors: ModelErrors = ModelErrors(), timestep: float | None = None) -> None:
        if kind not in ("a1", "test_platform"):
            raise PlantError(f"plant kind {kind!r}: must be 'a1' or 'test_platform' "
                             "(the tsrbd model is the planner's cross-check, not a plant)")
        self.robot = robot
        self.errors = errors
        self.sim_robot = errors.apply(robot)
        self.kind = kind
        self.tail = tail
        self.model = mjcf.load_model(self.sim_robot, kind, tail, timestep=timestep)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.length_range = tuple(float(x) for x in robot.tail.length_range)
        self._index()
        self.reset()

    # ---- set-up -------------------------------------------------------------------------
    def _index(self) -> None:
        m, names = self.model, mjsim.tail_joint_names(self.model)
        self._root_q, self._root_v = (int(m.jnt_qposadr[mjsim.joint_id(m, mjcf.ROOT_JOINT)]),
                                      int(m.jnt_dofadr[mjsim.joint_id(m, mjcf.ROOT_JOINT)]))
        self._tail_q = np.array([m.jnt_qposadr[mjsim.joint_id(m, n)] for n in names])
        self._tail_v = np.array([m.jnt_dofadr[mjsim.joint_id(m, n)] for n in names])
        self.has_length = len(names) == 3
        if self.has_length:
            self._len_act = (mjsim.actuator_id(m, mjcf.TAIL_JOINTS[2]),
                             mjsim.actuator_id(m, mjcf.LENGTH_RATE_ACTUATOR))
            self._slide_mass = float(m.body_subtreemass[m.jnt_bodyid[mjsim.joint_id(m, names[2])]])
        legs = mjsim.leg_joint_names(m)
        self.has_legs = bool(legs)
        jids = [mjsim.joint_id(m, n) for n in legs]
        self._leg_q = np.array([m.jnt_qposadr[j] for j in jids], dtype=int)
        self._leg_v = np.array([m.jnt_dofadr[j] for j in jids], dtype=int)
        self._leg_act = np.array([mjsim.actuator_id(m, n[: -len("_joint")]) for n in legs],
                                 dtype=int)
        self._imu = {k: int(m.sensor(f"imu_{k}").adr[0]) for k in ("accel", "gyro", "quat")}
        self._touch = {}
        for s in range(m.nsensor):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, s)
            if m.sensor_type[s] == mujoco.mjtSensor.mjSENS_TOUCH and name:
                self._touch[name[: -len("_foot_touch")]] = int(m.sensor_adr[s])
        self._com_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, mjcf.BODY_COM_SITE)
        self._trunk_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, mjcf.TRUNK_GEOM)
        self._ground = np.array([g for g in (
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
            for n in (mjcf.FLOOR_GEOM, mjcf.CUSHION_GEOM)) if g >= 0])
        self._trunk_body = int(m.jnt_bodyid[mjsim.joint_id(m, mjcf.ROOT_JOINT)])

    def reset(self, *, height: float = 1.0, quat: Any = (0.0, 0.0, 0.0, 1.0),
              omega: Any = (0.0, 0.0, 0.0), velocity: Any = (0.0, 0.0, 0.0),
              tail: Any = (0.0, 0.0), tail_rates: Any = (0.0, 0.0),
              length: float | None = None) -> None:
        """Initial state: the body frame's origin at (0, 0, height) with orientation `quat`
        (x, y, z, w), body-frame `omega`, world `velocity` of that origin; tail (pitch, yaw),
        length (default: full). Legs in the keyframe's flight posture, at rest."""
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, 0)
        self._set_root(height, quat, omega, velocity)
        d.qpos[self._tail_q[:2]] = np.asarray(tail, dtype=float)
        d.qvel[self._tail_v[:2]] = np.asarray(tail_rates, dtype=float)
        if self.has_length:
            lo, hi = self.length_range
            length = hi if length is None else float(length)
            if not lo <= length <= hi:
                raise PlantError(f"initial length {length} m outside tail.length_range {[lo, hi]}")
            d.qpos[self._tail_q[2]] = length
            self._drive = (length, 0.0)
        self._tail_tau = (0.0, 0.0)
        self._leg_tau = np.zeros(len(self._leg_act))
        self._length_force = 0.0
        self.steps = 0
        self.first_contact_time: float | None = None
        self.first_contact: str | None = None
        self.trunk_contact_time: float | None = None
        mujoco.mj_forward(m, d)

    def _set_root(self, height: float, quat: Any, omega: Any, velocity: Any) -> None:
        m, d = self.model, self.data
        q = np.asarray(quat, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise PlantError(f"initial quat must be 4 finite numbers (x, y, z, w), got {quat!r}")
        q = q / np.linalg.norm(q)
        rot = so3.quat_to_rot(q)
        w_body = np.asarray(omega, dtype=float)
        r_local = m.site_pos[self._com_site] if self._com_site >= 0 else np.zeros(3)
        qa, va = self._root_q, self._root_v
        d.qpos[qa:qa + 3] = np.array([0.0, 0.0, height]) - rot @ r_local
        d.qpos[qa + 3:qa + 7] = mjsim.ours_to_mj_quat(q)
        d.qvel[va:va + 3] = np.asarray(velocity, dtype=float) - np.cross(rot @ w_body, rot @ r_local)
        d.qvel[va + 3:va + 6] = w_body

    def place_trunk(self, height: float, quat: Any) -> None:
        """Put the trunk back at rest as reset() places it (the rig re-hangs the robot); tail and
        legs keep their joint positions, every joint comes to rest, contact records clear."""
        self._set_root(height, quat, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self.data.qvel[:] = 0.0
        self.first_contact_time = self.first_contact = self.trunk_contact_time = None
        mujoco.mj_forward(self.model, self.data)

    # ---- stepping -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def step(self) -> None:
        d = self.data
        d.qfrc_applied[self._tail_v[0]] = self._tail_tau[0]
        d.qfrc_applied[self._tail_v[1]] = self._tail_tau[1]
        if self.has_length:
            d.ctrl[self._len_act[0]], d.ctrl[self._len_act[1]] = self._drive
        if self.has_legs:
            d.ctrl[self._leg_act] = self._leg_tau
        mujoco.mj_step(self.model, d)
        self._check_stable()
        if self.has_length:  # the forward pass of this step computed the servo's force
            self._length_force = float(d.actuator_force[self._len_act[0]]
                                       + d.actuator_force[self._len_act[1]])
        self.steps += 1
        self._contacts()

    def _check_stable(self) -> None:
        """MuJoCo answers a non-finite or huge acceleration by resetting the whole state to the
        model's default (a warning on its log file, nothing more): whatever ran on would measure
        a robot teleported back to the origin. A run it happens in is not a result."""
        w = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        if w.number > 0:
            raise PlantError(f"MuJoCo found the simulation unstable at t = {self.time:.4f} s (bad "
                             f"acceleration at DOF {w.lastinfo}) and reset its state: this run is invalid")

    def _contacts(self) -> None:
        t_state = self.time - self.dt   # contacts come from the forward pass at the step's start
        if self.first_contact_time is None:
            hit = self._first_contact()
            if hit is not None:
                self.first_contact_time, self.first_contact = t_state, hit
        if self.trunk_contact_time is None and self.trunk_touches_ground():
            self.trunk_contact_time = t_state

    def _first_contact(self) -> str | None:
        sd = self.data.sensordata
        for foot, adr in self._touch.items():
            if sd[adr] > 0.0:
                return foot
        if not self._touch and self.trunk_touches_ground():
            return "body"
        return None

    def trunk_touches_ground(self) -> bool:
        """mjsim.trunk_ground_contact on the contact arrays (it runs every step)."""
        d = self.data
        n = d.ncon
        if n == 0:
            return False
        pairs = d.contact.geom[:n]
        touching = d.contact.dist[:n] <= 0.0
        a, b = pairs[:, 0], pairs[:, 1]
        hit = ((a == self._trunk_geom) & np.isin(b, self._ground)) | \
              ((b == self._trunk_geom) & np.isin(a, self._ground))
        return bool(np.any(hit & touching))

    # ---- sensors (for the LPMS emulator) -------------------------------------------------
    def imu_reading(self) -> ImuReading:
        sd, i = self.data.sensordata, self._imu
        t = self.time - self.dt if self.steps else self.time
        return ImuReading(
            t,
            (float(sd[i["accel"]]), float(sd[i["accel"] + 1]), float(sd[i["accel"] + 2])),
            (float(sd[i["gyro"]]), float(sd[i["gyro"] + 1]), float(sd[i["gyro"] + 2])),
            (float(sd[i["quat"]]), float(sd[i["quat"] + 1]), float(sd[i["quat"] + 2]),
             float(sd[i["quat"] + 3])),
            tuple(float(g) for g in self.model.opt.gravity),
        )

    # ---- tail (for the AK60 emulators) ---------------------------------------------------
    def tail_joint_state(self) -> tuple[float, float, float, float]:
        d = self.data
        return (float(d.qpos[self._tail_q[0]]), float(d.qpos[self._tail_q[1]]),
                float(d.qvel[self._tail_v[0]]), float(d.qvel[self._tail_v[1]]))

    def set_tail_torques(self, tau_pitch: float, tau_yaw: float) -> None:
        if not (math.isfinite(tau_pitch) and math.isfinite(tau_yaw)):
            raise PlantError(f"tail torques must be finite, got ({tau_pitch}, {tau_yaw})")
        self._tail_tau = (float(tau_pitch), float(tau_yaw))

    # ---- length (for the VESC emulator) --------------------------------------------------
    def _need_length(self) -> None:
        if not self.has_length:
            raise PlantError(f"the {self.tail} tail model has no length slide")

    def length_state(self) -> tuple[float, float]:
        self._need_length()
        d = self.data
        return float(d.qpos[self._tail_q[2]]), float(d.qvel[self._tail_v[2]])

    def length_force(self) -> float:
        """Force (N) the drive put on the slide in the last step, + = extending."""
        return self._length_force

    def length_mass(self) -> float:
        """Mass (kg) the slide moves: what the drive's force has to accelerate."""
        self._need_length()
        return self._slide_mass

    def set_length_drive(self, position: float, velocity: float) -> None:
        """Where the worm nut is and how fast it moves (the slide is tied to it)."""
        self._need_length()
        lo, hi = self.length_range
        self._drive = (min(max(float(position), lo), hi), float(velocity))

    # ---- legs (for the leg servos) -------------------------------------------------------
    def leg_state(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.has_legs:
            raise PlantError(f"the {self.kind} model has no legs")
        d = self.data
        return d.qpos[self._leg_q].copy(), d.qvel[self._leg_v].copy()

    def set_leg_torques(self, tau: Any) -> None:
        if not self.has_legs:
            raise PlantError(f"the {self.kind} model has no legs")
        arr = np.asarray(tau, dtype=float)
        if arr.shape != self._leg_tau.shape or not np.all(np.isfinite(arr)):
            raise PlantError(f"leg torques must be {self._leg_tau.shape[0]} finite values")
        self._leg_tau = arr.copy()

    # ---- ground truth -------------------------------------------------------------------
    def truth(self) -> Truth:
        m, d = self.model, self.data
        qa, va = self._root_q, self._root_v
        q = mjsim.mj_quat_to_ours(d.qpos[qa + 3:qa + 7])
        w = d.qvel[va + 3:va + 6].copy()
        pos = d.site_xpos[self._com_site].copy()
        rot = so3.quat_to_rot(q)
        r = pos - d.xpos[self._trunk_body]
        vel = d.qvel[va:va + 3] + np.cross(rot @ w, r)
        mom = mjsim.momentum(m, d)
        return Truth(self.time, pos, q, w, vel, d.qpos[self._tail_q].copy(),
                     d.qvel[self._tail_v].copy(), mom.com, mom.angmom)


class StaticPlant:
    """A plant that never moves: a sensor lying level on a bench (emulator tests, HIL set-up
    without physics). It has the IMU part of the Plant interface only."""

    def __init__(self, dt: float = 0.001, g: float = 9.81) -> None:
        self.dt = dt
        self.g = g
        self.time = 0.0

    def step(self) -> None:
        self.time += self.dt

    def imu_reading(self) -> ImuReading:
        return resting_reading(self.time, self.g)
