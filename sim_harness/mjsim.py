"""Stepping the MuJoCo models and converting their state to ours.

MuJoCo stores quaternions (w, x, y, z); we store (x, y, z, w). The conversion happens only in
`mj_quat_to_ours` / `ours_to_mj_quat`. A free joint's qvel is (linear velocity of the body origin
in the world frame, angular velocity in the body's LOCAL frame) — the latter is already our
body-frame omega, so only the quaternion needs converting.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np

from onboard.common import so3
from sim_harness import mjcf


def mj_quat_to_ours(q_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) -> ours (x, y, z, w)."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def ours_to_mj_quat(q_xyzw: np.ndarray) -> np.ndarray:
    """Ours (x, y, z, w) -> MuJoCo (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


# --------------------------------------------------------------------------- names and indices


def joint_id(model: mujoco.MjModel, name: str) -> int:
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if jid < 0:
        raise KeyError(f"model has no joint {name!r}")
    return jid


def body_id(model: mujoco.MjModel, name: str) -> int:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
        raise KeyError(f"model has no body {name!r}")
    return bid


def actuator_id(model: mujoco.MjModel, name: str) -> int:
    aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
    if aid < 0:
        raise KeyError(f"model has no actuator {name!r}")
    return aid


def tail_joint_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """("tail_pitch", "tail_yaw") or, with the length slide, all three."""
    has_length = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, mjcf.TAIL_JOINTS[2]) >= 0
    return mjcf.TAIL_JOINTS if has_length else mjcf.TAIL_JOINTS[:2]


def tail_qpos_indices(model: mujoco.MjModel) -> np.ndarray:
    return np.array([model.jnt_qposadr[joint_id(model, n)] for n in tail_joint_names(model)])


def tail_dof_indices(model: mujoco.MjModel) -> np.ndarray:
    return np.array([model.jnt_dofadr[joint_id(model, n)] for n in tail_joint_names(model)])


def leg_joint_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """The 12 leg hinges in model order (FR hip, thigh, calf, FL ..., as legs.order); () if none."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    return tuple(n for n in names if n and n.endswith("_joint") and n.split("_")[1] in mjcf.LEG_JOINTS)


# --------------------------------------------------------------------------- tSRBD state


def _root_adr(model: mujoco.MjModel) -> tuple[int, int]:
    jid = joint_id(model, mjcf.ROOT_JOINT)
    return int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid])


def _check_tsrbd(model: mujoco.MjModel) -> None:
    bid = model.jnt_bodyid[joint_id(model, mjcf.ROOT_JOINT)]
    if np.any(np.abs(model.body_ipos[bid]) > 0.0):
        raise ValueError("state conversion needs the root body's origin at its CoM (the 'tsrbd' model)")


def state_from_mujoco(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """x = (p, quat xyzw, q_t, dp world, omega body, dq_t) of the host model's layout."""
    _check_tsrbd(model)
    qa, va = _root_adr(model)
    qi, vi = tail_qpos_indices(model), tail_dof_indices(model)
    return np.concatenate([
        data.qpos[qa:qa + 3],
        mj_quat_to_ours(data.qpos[qa + 3:qa + 7]),
        data.qpos[qi],
        data.qvel[va:va + 3],
        data.qvel[va + 3:va + 6],
        data.qvel[vi],
    ])


def set_mujoco_state(model: mujoco.MjModel, data: mujoco.MjData, x: np.ndarray) -> None:
    """Inverse of state_from_mujoco; runs mj_forward so derived quantities match the new state."""
    _check_tsrbd(model)
    x = np.asarray(x, dtype=float)
    qa, va = _root_adr(model)
    qi, vi = tail_qpos_indices(model), tail_dof_indices(model)
    nt = len(qi)
    if x.shape != (13 + 2 * nt,):
        raise ValueError(f"state has shape {x.shape}; a {nt}-DoF tail model needs ({13 + 2 * nt},)")
    data.qpos[qa:qa + 3] = x[0:3]
    data.qpos[qa + 3:qa + 7] = ours_to_mj_quat(x[3:7] / np.linalg.norm(x[3:7]))
    data.qpos[qi] = x[7:7 + nt]
    o = 7 + nt
    data.qvel[va:va + 3] = x[o:o + 3]
    data.qvel[va + 3:va + 6] = x[o + 3:o + 6]
    data.qvel[vi] = x[o + 6:o + 6 + nt]
    mujoco.mj_forward(model, data)


# --------------------------------------------------------------------------- momentum


@dataclass(frozen=True)
class Momentum:
    """Whole-robot CoM (world), CoM velocity and angular momentum about the CoM (world)."""

    com: np.ndarray
    com_vel: np.ndarray
    angmom: np.ndarray
    tail_angmom: np.ndarray  # the tail body's share, about the same CoM
    tail_scale: float  # m_t |rho| |rho'| + |own spin|: host_tools.model's tail_momentum_scale


def momentum(model: mujoco.MjModel, data: mujoco.MjData) -> Momentum:
    """From mj_subtreeVel on the robot root (the world body's child); positions and velocities of
    `data` must be current (after mj_forward or mj_step)."""
    mujoco.mj_subtreeVel(model, data)
    root = int(model.jnt_bodyid[joint_id(model, mjcf.ROOT_JOINT)])
    tail = body_id(model, mjcf.TAIL_BODY)
    com = data.subtree_com[root].copy()
    vcom = data.subtree_linvel[root].copy()
    r = data.subtree_com[tail] - com
    v = data.subtree_linvel[tail] - vcom
    spin = data.subtree_angmom[tail]
    tail_h = model.body_mass[tail] * np.cross(r, v) + spin
    scale = float(model.body_mass[tail] * np.linalg.norm(r) * np.linalg.norm(v) + np.linalg.norm(spin))
    return Momentum(com, vcom, data.subtree_angmom[root].copy(), tail_h, scale)


# --------------------------------------------------------------------------- legs and contacts


@dataclass(frozen=True)
class LegPd:
    """Joint-space PD the harness applies in place of the A1's motor drivers."""

    target: np.ndarray  # (12,) rad
    kp: float
    kd: float
    qpos_idx: np.ndarray
    dof_idx: np.ndarray
    act_idx: np.ndarray

    @classmethod
    def flight(cls, model: mujoco.MjModel, robot: Any) -> "LegPd":
        legs = robot.legs
        return cls.for_posture(model, legs.flight_posture, legs.flight_kp, legs.flight_kd)

    @classmethod
    def for_posture(cls, model: mujoco.MjModel, posture: Any, kp: float, kd: float) -> "LegPd":
        names = leg_joint_names(model)
        if not names:
            raise ValueError("model has no leg joints (PD needs the 'a1' model)")
        jids = [joint_id(model, n) for n in names]
        target = np.tile(np.asarray(posture, dtype=float), len(names) // 3)
        return cls(
            target=target,
            kp=float(kp),
            kd=float(kd),
            qpos_idx=np.array([model.jnt_qposadr[j] for j in jids]),
            dof_idx=np.array([model.jnt_dofadr[j] for j in jids]),
            act_idx=np.array([actuator_id(model, n[: -len("_joint")]) for n in names]),
        )

    def apply(self, data: mujoco.MjData) -> None:
        """Write the PD torques into data.ctrl (held over the next step, like a motor driver)."""
        tau = self.kp * (self.target - data.qpos[self.qpos_idx]) - self.kd * data.qvel[self.dof_idx]
        data.ctrl[self.act_idx] = tau


def foot_forces(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, float]:
    """Normal force (N) on each foot from its touch sensor."""
    out = {}
    for s in range(model.nsensor):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, s)
        if model.sensor_type[s] == mujoco.mjtSensor.mjSENS_TOUCH and name:
            out[name[: -len("_foot_touch")]] = float(data.sensordata[model.sensor_adr[s]])
    return out


def geom_ground_contact(model: mujoco.MjModel, data: mujoco.MjData, geom: str) -> bool:
    """True if `geom` touches the floor or the cushion (a contact with distance <= 0)."""
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom)
    ground = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (mjcf.FLOOR_GEOM, mjcf.CUSHION_GEOM)}
    for c in data.contact[: data.ncon]:
        pair = {int(c.geom1), int(c.geom2)}
        if gid in pair and pair & ground and c.dist <= 0.0:
            return True
    return False


def trunk_ground_contact(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    """The trunk (or the platform's body) hit the ground: the landing failed."""
    return geom_ground_contact(model, data, mjcf.TRUNK_GEOM)


# --------------------------------------------------------------------------- free-fall demo


@dataclass(frozen=True)
class FreefallSummary:
    """A short free fall of the tailed A1 with the legs held in the flight posture."""

    drop_height: float  # m, initial trunk height
    seconds: float
    first_contact_time: float | None  # s, first foot with force > 0 (None: none within `seconds`)
    first_contact_foot: str | None
    com_parabola_error: float  # m, max |CoM - free-fall parabola| before the first contact
    momentum_drift: float  # kg m^2/s, max |angular momentum about the CoM| before the first contact
    trunk_ypr_deg_at_contact: tuple[float, float, float] | None
    trunk_contact: bool
    steps_per_second: float  # wall-clock simulation speed (informational)
    integrator: str
    timestep: float

    def format(self) -> str:
        contact = (
            f"first foot contact {self.first_contact_foot} at {self.first_contact_time:.3f} s"
            if self.first_contact_time is not None
            else f"no foot contact within {self.seconds:.2f} s"
        )
        ypr = "n/a" if self.trunk_ypr_deg_at_contact is None else "[%.2f, %.2f, %.2f] deg" % self.trunk_ypr_deg_at_contact
        return "\n".join([
            f"MuJoCo free fall of the tailed A1 from {self.drop_height:.2f} m "
            f"({self.integrator}, {self.timestep * 1e3:.1f} ms steps, legs held in the flight posture)",
            f"  {contact}",
            f"  CoM vs free-fall parabola before contact: {self.com_parabola_error:.2e} m"
            + (" (first-order integrator: about g h t / 2)" if self.integrator != "RK4" else ""),
            f"  angular momentum drift before contact:    {self.momentum_drift:.2e} kg m^2/s",
            f"  trunk [yaw, pitch, roll] at contact:      {ypr}",
            f"  trunk touched the ground:                 {'yes' if self.trunk_contact else 'no'}",
            f"  simulation speed:                         {self.steps_per_second:,.0f} steps/s",
        ])

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def freefall_summary(robot: Any, seconds: float = 0.5, height: float = 1.0, verbose: bool = False) -> FreefallSummary:
    """Drop model (b) from rest at `height` (trunk origin), legs on the flight PD, tail idle."""
    model = mjcf.load_model(robot, "a1", "3dof")
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    qa, _ = _root_adr(model)
    data.qpos[qa + 2] = height
    length_act = actuator_id(model, mjcf.TAIL_JOINTS[2])
    data.ctrl[length_act] = robot.tail.length_range[1]
    pd = LegPd.flight(model, robot)
    mujoco.mj_forward(model, data)
    m0 = momentum(model, data)
    g = np.array([0.0, 0.0, -float(robot.gravity)])
    steps = int(round(seconds / model.opt.timestep))
    com_err = drift = 0.0
    contact_t = foot = ypr = None
    trunk_hit = False
    start = time.perf_counter()
    for _ in range(steps):
        pd.apply(data)
        mujoco.mj_step(model, data)
        forces = foot_forces(model, data)
        trunk_hit |= trunk_ground_contact(model, data)
        touching = [k for k, f in forces.items() if f > 0.0]
        if touching and contact_t is None:
            contact_t, foot = float(data.time), touching[0]
            q = mj_quat_to_ours(data.qpos[qa + 3:qa + 7])
            ypr = tuple(float(a) for a in np.degrees(so3.quat_to_ypr(q)))
        if contact_t is None:
            mom = momentum(model, data)
            parabola = m0.com + 0.5 * g * data.time**2
            com_err = max(com_err, float(np.linalg.norm(mom.com - parabola)))
            drift = max(drift, float(np.linalg.norm(mom.angmom)))
    elapsed = time.perf_counter() - start
    summary = FreefallSummary(
        drop_height=height, seconds=seconds, first_contact_time=contact_t, first_contact_foot=foot,
        com_parabola_error=com_err, momentum_drift=drift, trunk_ypr_deg_at_contact=ypr,
        trunk_contact=trunk_hit, steps_per_second=steps / max(elapsed, 1e-9),
        integrator=mjcf.INTEGRATORS[int(model.opt.integrator)],
        timestep=float(model.opt.timestep),
    )
    if verbose:
        print(summary.format())
    return summary
