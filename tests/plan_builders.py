"""Build valid plans and libraries for tests (test data lives here, never in onboard).

The plans are kinematically plausible, not optimal: the body slerps from its initial attitude
to level, the tail swings within its joint ranges, torques stay inside the limits, and a 3-DoF
tail retracts at most at the retract speed. That is all a file loader may rely on.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from onboard.common import so3
from onboard.control.tracker import PlanTracker
from onboard.plans.records import TAIL_DIMS, Library, Plan, quantize_gains
from onboard.plans.validation import Limits

A1_LIMITS = Limits(
    torque_limit=(9.0, 9.0),
    length_range=(0.12, 0.49),
    retract_speed=2.0,
    pitch_range=(np.deg2rad(-90.0), np.deg2rad(180.0)),
    yaw_range=(np.deg2rad(-80.0), np.deg2rad(80.0)),
)
ROBOT_HASH = "ab" * 32


def _slerp_to_level(q0: np.ndarray, s: np.ndarray) -> np.ndarray:
    heading = so3.quat_from_heading(so3.heading(q0))
    rel = so3.quat_mul(so3.quat_conj(q0), heading)  # q0 -> level at the same heading
    return so3.quat_normalize(so3.quat_mul(q0, so3.quat_exp(so3.quat_log(rel)[None, :] * s[:, None])))


def make_plan(name: str = "p0", tail: str = "2dof", ypr: tuple[float, float, float] = (0.0, 0.4, 0.5),
              height: float = 1.85, n: int = 200, rng: np.random.Generator | None = None,
              limits: Limits = A1_LIMITS, start: tuple[float, float] = (0.0, 0.0)) -> Plan:
    rng = np.random.default_rng(0) if rng is None else rng
    dims = TAIL_DIMS[tail]
    t = np.linspace(0.0, 0.4, n + 1)
    s = t / t[-1]
    q0 = so3.quat_normalize(so3.quat_from_ypr(*ypr))
    xs = np.zeros((n + 1, dims.nx))
    xs[:, 2] = height - 0.5 * 9.81 * t**2
    xs[:, 3:7] = _slerp_to_level(q0, s)
    xs[0, 3:7] = q0
    xs[:, 7] = 1.2 * np.sin(np.pi * s)
    xs[:, 8] = 0.8 * np.sin(2 * np.pi * s)
    xs[:, 7:9] += np.outer(1.0 - s, start)   # the tail leaves its start pose
    nq = 7 + (3 if tail == "3dof" else 2)
    xs[:, nq + 2] = -9.81 * t
    xs[:, nq + 3:nq + 6] = rng.normal(0.0, 0.5, (n + 1, 3))
    lo, hi = limits.length_range
    retract_start = 0.3
    if tail == "3dof":
        dt = t[1] - t[0]
        length = np.maximum(hi - 0.9 * limits.retract_speed * np.maximum(t - retract_start, 0.0), lo)
        xs[:, 9] = length
        xs[:-1, -1] = np.diff(length) / dt
    else:
        length = np.full(n + 1, hi)
    us = np.empty((n, dims.nu))
    us[:, :2] = rng.uniform(-1.0, 1.0, (n, 2)) * np.array(limits.torque_limit)
    if tail == "3dof":
        us[:, 2] = np.diff(length) / np.diff(t)
    K = quantize_gains(rng.normal(0.0, 30.0, (n, dims.nu, dims.ndx)))   # as a file stores them
    return Plan(name=name, tail=tail, init_quat=q0, height=height, t=t, xs=xs, us=us, K=K,
                length=length, retract_start=retract_start, touchdown_time=0.61,
                figures={"cost": 12.5, "final_attitude_error_deg": 3.6, "max_violation": 1e-7,
                         "iterations": 42.0, "solve_time_s": 1.25})


def make_library(plans: list[Plan] | tuple[Plan, ...], robot_hash: str = ROBOT_HASH) -> Library:
    return Library(plans=tuple(plans), robot_name="a1_tail", robot_hash=robot_hash,
                   created_utc="2026-12-14T15:00:00+00:00", tool_version="tailright 0.1.0",
                   meta={"grid": {"roll_deg": [-30, 0, 30]}, "note": "test"})


def grid_library(n_plans: int, tail: str = "2dof", n: int = 200, seed: int = 0) -> Library:
    """n_plans plans on a pitch x roll grid (yaw 0), the shape a host grid generator writes."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_plans)))
    angles = np.linspace(-1.2, 1.2, side)
    plans = []
    for i in range(n_plans):
        pitch, roll = angles[i // side], angles[i % side]
        plans.append(make_plan(f"g{i:03d}", tail, (0.0, pitch, roll), n=n, rng=rng))
    return make_library(plans)


def with_plan(library: Library, index: int, **changes) -> Library:
    plans = list(library.plans)
    plans[index] = replace(plans[index], **changes)
    return replace(library, plans=tuple(plans))


def release_tracker(plan: Plan, q_release) -> PlanTracker:
    """The plan's tracker at the heading that maps its start attitude onto q_release (what the
    daemon's plan selection hands the flight)."""
    d = float(so3.heading(np.asarray(q_release, dtype=float)) - so3.heading(np.asarray(plan.init_quat, dtype=float)))
    return PlanTracker(plan, heading=(d + np.pi) % (2.0 * np.pi) - np.pi)


def control_record_values(tracker, t_ns: int, s: float, out, cmd, target_error: float) -> tuple:
    """The CONTROL record the daemon writes for one tracking tick (records.builders)."""
    from onboard.core.safety import SATURATION
    from onboard.records import builders
    dx, u_ref, u = tracker.internals()
    return builders.control_values(t_ns, s, tracker.q_ref, dx, u_ref, u, (cmd.tau_pitch, cmd.tau_yaw, cmd.length_rate),
                                   out.attitude_error, target_error, bool(cmd.limited & SATURATION))
