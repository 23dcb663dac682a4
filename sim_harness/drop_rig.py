"""What a simulated drop needs around the daemon: the drop rig that holds the robot, an
in-process log writer on virtual time, and the ground truth the harness keeps.

* `HoldRig`: a SimDevice that holds the trunk at its initial pose with a stiff spring-damper
  wrench (plus the whole robot's weight), as the gripper of a drop rig does, until `release()`.
  Holding it by force (not by freezing the state) is what makes the emulated IMU read what a
  held robot feels: +1 g specific force, the tail's reactions while it extends; and what makes
  the release real: the wrench is gone from the next physics step, the robot falls.
* `LockstepLogger`: the daemon's LogSink for lockstep runs. On the robot the MCAP writer lives
  in a separate process (onboard.logger.Logger) whose chunk flushes follow the wall clock, which
  would make a lockstep log differ from run to run. Here the same writer core
  (onboard.logger.LoggerCore, the same ring, records and MCAP session code) runs in-process and
  is stepped by the harness after every physics step on the VIRTUAL clock: flushes happen at the
  same virtual times every run, so the same seed gives a byte-identical file.
"""
from __future__ import annotations

import math
import queue
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from onboard import so3
from onboard.logger import LoggerCore, LoggerSettings
from onboard.logrec import SESSION, SESSION_END, SESSION_NAME_BYTES, SESSION_START, ChannelSpec, LogRing
from sim_harness import mjcf, mjsim


@dataclass(frozen=True)
class RigGains:
    """Spring-damper of the gripper: stiff enough that the tail's reactions move the trunk by
    well under a degree, damped near critically for a ~15 kg, ~0.4 kg m^2 body at 1 kHz."""

    k_pos: float = 2.0e4      # N/m
    c_pos: float = 1.1e3      # N s/m
    k_rot: float = 600.0      # N m/rad
    c_rot: float = 30.0       # N m s/rad


class HoldRig:
    """Holds the trunk at the pose the plant was reset to until `release()`."""

    def __init__(self, plant: Any, gains: RigGains = RigGains()) -> None:
        m = plant.model
        self.plant = plant
        self.gains = gains
        self.body = int(m.jnt_bodyid[mjsim.joint_id(m, mjcf.ROOT_JOINT)])
        self.mass = float(m.body_subtreemass[self.body])
        self.gravity = np.asarray(m.opt.gravity, dtype=float)
        truth = plant.truth()
        self.hold_position = truth.body_position.copy()
        self.hold_quat = truth.body_quat.copy()
        self.held = True
        self.released_at: float | None = None

    def release(self, t: float) -> None:
        """Open the gripper: no wrench from the next physics step on."""
        if self.held:
            self.held = False
            self.released_at = t

    def actuate(self, plant: Any) -> None:
        d = plant.data
        if not self.held:
            d.xfrc_applied[self.body] = 0.0
            return
        g = self.gains
        truth = plant.truth()
        weight = -self.mass * self.gravity
        force = weight + g.k_pos * (self.hold_position - truth.body_position) - g.c_pos * truth.body_velocity
        rot = so3.quat_to_rot(truth.body_quat)
        err = so3.quat_log(so3.quat_mul(self.hold_quat, so3.quat_conj(truth.body_quat)))  # world frame
        torque = g.k_rot * err - g.c_rot * (rot @ truth.body_omega)
        # The weight is carried where it acts (the whole robot's CoM moves as the tail extends and
        # the legs swing), the springs at the held point; xfrc_applied acts at the trunk's CoM.
        torque += np.cross(d.subtree_com[self.body] - truth.body_position, weight)
        arm = truth.body_position - d.xipos[self.body]
        d.xfrc_applied[self.body, :3] = force
        d.xfrc_applied[self.body, 3:] = torque + np.cross(arm, force)

    def sense(self, t: float, plant: Any) -> None:
        """A rig reports nothing to the daemon."""


class LockstepLogger:
    """onboard.logger.Logger's control-process side + its LoggerCore, stepped in-process on the
    virtual clock (module docstring). Implements the daemon's LogSink."""

    def __init__(self, log_dir: Path, clock: Any, capacity: int = 16384,
                 settings: LoggerSettings | None = None) -> None:
        self.clock = clock
        self.settings = settings or LoggerSettings(log_dir=Path(log_dir))
        self.ring = LogRing.create(capacity)
        self._meta: queue.Queue[Any] = queue.Queue()
        self.core = LoggerCore(self.ring, self.settings, self._meta, clock=clock)
        self._session_no = 0
        self._session_rec = SESSION.new_record()
        self._last_step = -math.inf

    # -- LogSink ---------------------------------------------------------------------------
    def put(self, spec: ChannelSpec, record: np.ndarray) -> bool:
        return self.ring.put(spec.id, record)

    def begin_session(self, t_ns: int, name: str, metadata: dict[str, dict[str, str]] | None = None) -> int:
        self._session_no += 1
        if metadata:
            self._meta.put((self._session_no, metadata))
        self._session_record(t_ns, SESSION_START, name)
        return self._session_no

    def end_session(self, t_ns: int) -> None:
        self._session_record(t_ns, SESSION_END, "")

    def alive(self, now_ns: int, max_age_s: float = 0.5) -> bool:
        """Stepped by the harness within max_age_s of virtual time (the logger's heartbeat)."""
        return now_ns * 1e-9 - self._last_step <= max_age_s

    def _session_record(self, t_ns: int, action: int, name: str) -> None:
        rec = self._session_rec
        rec["t_ns"] = t_ns
        rec["action"] = action
        rec["session"] = self._session_no
        rec["name"] = name.encode("utf-8")[:SESSION_NAME_BYTES]
        self.ring.put(SESSION.id, rec)

    # -- harness side ----------------------------------------------------------------------
    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """An MCAP metadata record for the open session (written at the next step)."""
        self._meta.put((self._session_no, {name: values}))

    def step(self) -> int:
        self._last_step = self.clock()
        n = 0
        while True:
            taken = self.core.step()
            n += taken
            if taken == 0:
                return n

    @property
    def paths(self) -> list[Path]:
        return list(self.core.paths)

    def close(self) -> None:
        self.step()
        self.core.close()
        self.ring.close()


def trunk_tilt(quat: Any) -> float:
    """Angle (rad) between the body z axis and world z."""
    r = so3.quat_to_rot(np.asarray(quat, dtype=float))
    return float(math.acos(max(-1.0, min(1.0, r[2, 2]))))


def contact_force_on_trunk(plant: Any) -> float:
    """Total normal force (N) of trunk-ground contacts now (0 when none)."""
    m, d = plant.model, plant.data
    total = 0.0
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, mjcf.TRUNK_GEOM)
    f = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if trunk in (c.geom1, c.geom2):
            mujoco.mj_contactForce(m, d, i, f)
            total += abs(float(f[0]))
    return total
