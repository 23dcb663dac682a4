"""A plan whose tail starts away from zero: prepare moves the tail there at the configured speed,
arming waits for it, ARMED holds it, and the release flies a plan that starts from that pose
even when the attitude has meanwhile come nearer another plan. Lockstep, virtual time."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from onboard.common import so3
from onboard.control.setpoints import hold_setpoints
from onboard.core.phases import Phase
from onboard.plans.records import Library, LibraryError
from onboard.plans.tlib import write_library
from sim_harness import virtual_loop as vl
from tests.daemon_sim_rig import SimRig
from tests.plan_builders import make_plan

UP = math.radians(110.0)


def _library(rig: SimRig) -> None:
    w, x, y, z = rig.plant.script.tilt_quat_wxyz
    tilt_ypr = tuple(float(v) for v in so3.quat_to_ypr(np.array([x, y, z, w])))
    plans = (make_plan("tilted_from_up", ypr=tilt_ypr, start=(UP, 0.0)),
             make_plan("level_from_zero", ypr=(0.0, 0.0, 0.0)))
    cfg = rig.cfg
    write_library(Path(cfg.paths.library), Library(plans=plans, robot_name=cfg.robot.name,
                                                   robot_hash=cfg.robot.hash(),
                                                   created_utc="2026-01-01T00:00:00Z", tool_version="test"),
                  robot=cfg.robot)


def test_prepare_moves_to_the_start_pose_and_release_flies_a_plan_from_it(tmp_path: Path) -> None:
    async def main() -> None:
        rig = SimRig(tmp_path)
        _library(rig)
        d = await rig.start()
        try:
            speed = math.radians(rig.cfg.phases.prepare_speed_dps)
            assert d.arm() and "tail_at_start_pose" in d.status().failing_checks
            d.disarm()
            assert d.prepare() == ""
            t0, samples = rig.loop.time(), []
            while d.status().failing_checks:
                samples.append((rig.loop.time(), d.estimator.estimate.pitch, d.decider.hold.pose[0]))
                assert rig.loop.time() - t0 < 4.0, d.status().failing_checks
                await vl.asyncio.sleep(0.01)
            t, pitch, held = np.array(samples).T
            # the held pose moves at the slew rate; the tail follows it through the motors' PD
            # (underdamped with the hold gains: up to ~20 % faster while catching up)
            assert np.max(np.diff(held) / np.diff(t)) <= speed * (1.0 + 1e-9)
            assert t[-1] - t0 >= (UP - math.radians(3.0)) / speed - 0.05
            assert np.nanmax(np.diff(pitch) / np.diff(t)) <= 1.3 * speed
            assert d.arm() == ()
            await rig.wait(lambda: d.state.phase == Phase.ARMED, 1.0)
            await vl.asyncio.sleep(0.5)
            assert abs(d.estimator.estimate.pitch - UP) < math.radians(3.0)      # held there
            assert d.decider.hold.setpoints == hold_setpoints(d.differential, d.cfg.phases.hold_gains.kp, d.cfg.phases.hold_gains.kd, UP, 0.0)
            # the rig is levelled: by attitude alone the level plan is nearer now, but the tail
            # holds the tilted plan's start pose, so that plan is flown
            rig.plant.script = replace(rig.plant.script, tilt_quat_wxyz=(1.0, 0.0, 0.0, 0.0))
            await vl.asyncio.sleep(0.1)
            assert d.release() == ""
            await rig.wait(lambda: d.state.phase == Phase.FLIGHT, 0.1)
            assert d.state.plan_name == "tilted_from_up"
        finally:
            await rig.stop()
    vl.run(main())


def test_a_library_whose_plan_starts_inside_the_forward_cone_is_refused_by_name(tmp_path: Path) -> None:
    async def main() -> None:
        rig = SimRig(tmp_path)
        d = await rig.start()
        try:
            cfg = rig.cfg
            bad = tmp_path / "cone.tlib"
            plans = (make_plan("into_the_body", ypr=(0.0, 0.3, 0.0), start=(math.radians(150.0), 0.0)),)
            write_library(bad, Library(plans=plans, robot_name=cfg.robot.name, robot_hash=cfg.robot.hash(),
                                       created_utc="2026-01-01T00:00:00Z", tool_version="test"), robot=cfg.robot)
            with pytest.raises(LibraryError, match=r"plan 'into_the_body': start pose pitch 150.0, yaw 0.0 deg "
                                                   r"is inside the forward cone.*allowed >= tail.cone_min_cos"):
                d.load_library(bad)
            assert d.library is not None and d.library_path != bad        # the old library stays
        finally:
            await rig.stop()
    vl.run(main())
