"""What a simulated drop needs around the daemon: the drop rig that holds the robot, an
in-process log writer on virtual time, and the ground truth the harness keeps.

* `HoldRig`: a SimDevice that holds the trunk at its initial pose with a stiff spring-damper
  wrench (plus the whole robot's weight), as the gripper of a drop rig does, until `release()`.
  Holding it by force (not by freezing the state) is what makes the emulated IMU read what a
  held robot feels: +1 g specific force, the tail's reactions while it extends; and what makes
  the release real: the wrench is gone from the next physics step, the robot falls.
* `LockstepLogger`: the daemon's LogSink for lockstep runs. On the robot the MCAP writer lives
  in a separate process (onboard.records.logger.Logger) whose chunk flushes follow the wall clock, which
  would make a lockstep log differ from run to run. Here the same writer core
  (onboard.records.logger.LoggerCore, the same ring, records and MCAP session code) runs in-process and
  is stepped by the harness after every physics step on the VIRTUAL clock: flushes happen at the
  same virtual times every run, and its log times are a fixed epoch plus virtual time
  (records.clock.simulated_log_clock), so the same seed gives a byte-identical file.
"""
from __future__ import annotations

import math
import queue
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from onboard.common import so3
from onboard.records.clock import SIM_EPOCH_UTC, simulated_log_clock
from onboard.records.logger import LoggerCore, LoggerSettings, RingSink
from onboard.records.schema import LogRing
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
    """Holds the trunk at the pose the plant was reset to until `release()`.

    Runs at every physics step also in real time, so it reads MuJoCo's arrays directly in plain
    floats (~20 us) instead of building a Plant.truth() (~500 us with its momentum)."""

    def __init__(self, plant: Any, gains: RigGains = RigGains()) -> None:
        m = plant.model
        self.plant = plant
        self.gains = gains
        self.body = int(m.jnt_bodyid[mjsim.joint_id(m, mjcf.ROOT_JOINT)])
        self._site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, mjcf.BODY_COM_SITE)
        self._qvel = int(m.jnt_dofadr[mjsim.joint_id(m, mjcf.ROOT_JOINT)])
        self.mass = float(m.body_subtreemass[self.body])
        self.gravity = tuple(float(g) for g in m.opt.gravity)
        self.hold_position = self._point(plant.data)
        self.hold_quat_wxyz = tuple(float(v) for v in plant.data.xquat[self.body])
        self.held = True
        self.released_at: float | None = None
        self._cleared = False

    def _point(self, d: Any) -> tuple[float, float, float]:
        src = d.site_xpos[self._site] if self._site >= 0 else d.xpos[self.body]
        return (float(src[0]), float(src[1]), float(src[2]))

    def hold(self) -> None:
        """Close the gripper again on the trunk where it is now (after Plant.place_trunk)."""
        d = self.plant.data
        self.hold_position = self._point(d)
        self.hold_quat_wxyz = tuple(float(v) for v in d.xquat[self.body])
        self.held, self.released_at, self._cleared = True, None, False

    def release(self, t: float) -> None:
        """Open the gripper: no wrench from the next physics step on."""
        if self.held:
            self.held = False
            self.released_at = t

    def actuate(self, plant: Any) -> None:
        d = plant.data
        if not self.held:
            if not self._cleared:
                d.xfrc_applied[self.body] = 0.0
                self._cleared = True
            return
        g = self.gains
        p = self._point(d)
        origin = d.xpos[self.body]
        qv = d.qvel[self._qvel:self._qvel + 6]
        rot = d.xmat[self.body]                      # row-major 3x3, body to world
        wb = (float(qv[3]), float(qv[4]), float(qv[5]))   # free joint: angular velocity in the body frame
        w = (rot[0] * wb[0] + rot[1] * wb[1] + rot[2] * wb[2],
             rot[3] * wb[0] + rot[4] * wb[1] + rot[5] * wb[2],
             rot[6] * wb[0] + rot[7] * wb[1] + rot[8] * wb[2])
        r = (p[0] - origin[0], p[1] - origin[1], p[2] - origin[2])
        wr = _cross(w, r)
        v = (float(qv[0]) + wr[0], float(qv[1]) + wr[1], float(qv[2]) + wr[2])
        weight = tuple(-self.mass * gi for gi in self.gravity)
        hp = self.hold_position
        force = tuple(weight[i] + g.k_pos * (hp[i] - p[i]) - g.c_pos * v[i] for i in range(3))
        err = _rotvec_between(self.hold_quat_wxyz, d.xquat[self.body])   # world frame
        com = d.subtree_com[self.body]
        carry = _cross((com[0] - p[0], com[1] - p[1], com[2] - p[2]), weight)
        # The weight is carried where it acts (the whole robot's CoM moves as the tail extends and
        # the legs swing), the springs at the held point; xfrc_applied acts at the trunk's CoM.
        ci = d.xipos[self.body]
        arm = _cross((p[0] - ci[0], p[1] - ci[1], p[2] - ci[2]), force)
        d.xfrc_applied[self.body, :3] = force
        d.xfrc_applied[self.body, 3:] = tuple(g.k_rot * err[i] - g.c_rot * w[i] + carry[i] + arm[i]
                                              for i in range(3))

    def sense(self, t: float, plant: Any) -> None:
        """A rig reports nothing to the daemon."""


def _cross(a: Any, b: Any) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rotvec_between(target_wxyz: Any, q_wxyz: Any) -> tuple[float, float, float]:
    """World-frame rotation vector from q to target (target = exp(v) q), both (w, x, y, z)."""
    tw, tx, ty, tz = target_wxyz
    w, x, y, z = (float(c) for c in q_wxyz)
    x, y, z = -x, -y, -z                          # conj(q)
    ew = tw * w - tx * x - ty * y - tz * z
    ex = tw * x + tx * w + ty * z - tz * y
    ey = tw * y - tx * z + ty * w + tz * x
    ez = tw * z + tx * y - ty * x + tz * w
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    n = math.sqrt(ex * ex + ey * ey + ez * ez)
    if n < 1e-12:
        return (0.0, 0.0, 0.0)
    k = 2.0 * math.atan2(n, ew) / n
    return (k * ex, k * ey, k * ez)


class LockstepLogger(RingSink):
    """onboard.records.logger.Logger's control-process side + its LoggerCore, stepped in-process on the
    virtual clock (module docstring). Implements the daemon's LogSink."""

    def __init__(self, log_dir: Path, clock: Any, capacity: int = 16384,
                 settings: LoggerSettings | None = None, epoch_utc: str = SIM_EPOCH_UTC) -> None:
        """epoch_utc: the UTC instant of virtual time 0 in the log times (records.clock)."""
        super().__init__(LogRing.create(capacity))
        self.clock = clock
        self.settings = settings or LoggerSettings(log_dir=Path(log_dir))
        self._meta: queue.Queue[Any] = queue.Queue()
        log_clock = simulated_log_clock(epoch_utc)
        self.core = LoggerCore(self.ring, self.settings, self._meta, clock=clock, log_clock=lambda: log_clock)
        self._last_step = -math.inf

    # -- LogSink ---------------------------------------------------------------------------
    def _send_metadata(self, session: int, metadata: dict[str, dict[str, str]]) -> None:
        self._meta.put((session, metadata))

    def alive(self, now_ns: int, max_age_s: float = 0.5) -> bool:
        """Stepped by the harness within max_age_s of virtual time (the logger's heartbeat)."""
        return now_ns * 1e-9 - self._last_step <= max_age_s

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
