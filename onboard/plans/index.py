"""Choosing the plan to fly at release.

Plans end level at the robot's heading at release, so heading is not a grid axis: the daemon
flies the chosen plan rotated about world z by a heading h, starting from qz(h) (x) init_quat.
The distance of a plan is therefore the smallest attitude error any heading leaves,

    d(q, p) = min_h geodesic(q, qz(h) (x) p),

the geodesic distance between the heading orbits of q and p. It equals the distance between the
heading-free tilts (so3.remove_heading) whenever the tilts match, is never larger, and unlike
Z-Y-X yaw removal has no singularity when the body x axis is vertical (a nose-down drop).
Since qz(h) (x) p = cos(h/2) p + sin(h/2) (ez (x) p), with a = <p, q> and b = <ez (x) p, q> the
best heading is h = 2 atan2(b, a) and d = 2 acos(hypot(a, b)). PlanIndex stores p and ez (x) p
for every plan at load time, so the choice at release is one (P, 2, 4) @ (4,) product and an argmax.

Start poses: a plan starts from the tail pose in its first state, xs[0] (pitch, yaw): the zero
pose, or for attitudes the tail cannot right from zero, a pose the daemon moves the tail to
before arming (host_tools.plan.START_POSES). At arming the daemon selects by attitude alone and
holds that plan's start pose; at release it selects among the plans starting from the pose the
tail holds (`start=`), since the tail cannot change pose in the air.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from onboard.common import so3
from onboard.plans.records import Library, Plan

TIE_TOL_RAD = 1e-6  # plans this close in distance count as equally near (height, then order decides)
START_MATCH_RAD = 1e-3  # plans whose start poses differ by less start from the same pose
RELEASE_NORM_TOL = 0.01  # an estimate further from unit norm is a fault, not an attitude
_EZ = np.array([0.0, 0.0, 1.0, 0.0])  # the pure quaternion of the world z axis


class Selection(NamedTuple):
    plan: Plan
    distance_rad: float  # attitude error left at release after the best heading rotation
    heading_rad: float  # rotate the plan's reference about world z by this (left-multiply), in [-pi, pi)
    start: tuple[float, float]  # the plan's start pose (tail pitch, yaw), rad


@dataclass(frozen=True)
class PlanIndex:
    """A library's initial attitudes as arrays: [p, ez (x) p] per plan, the heights and the
    start poses."""

    library: Library
    bases: np.ndarray  # (2, P, 4): unit init_quat p, and ez (x) p
    heights: np.ndarray  # (P,) m
    starts: np.ndarray  # (P, 2) rad: tail pitch and yaw in xs[0]

    @classmethod
    def from_library(cls, library: Library) -> PlanIndex:
        quats = np.array([p.init_quat for p in library.plans], dtype=float).reshape(-1, 4)
        if quats.shape[0] == 0:
            raise ValueError("cannot select from a library with no plans")
        quats = so3.quat_normalize(quats)
        bases = np.stack([quats, so3.quat_mul(_EZ, quats)])
        heights = np.array([p.height for p in library.plans], dtype=float)
        starts = np.array([np.asarray(p.xs, dtype=float)[0, 7:9] for p in library.plans]).reshape(-1, 2)
        for a in (bases, heights, starts):
            a.setflags(write=False)
        return cls(library=library, bases=bases, heights=heights, starts=starts)

    def select(self, q_release: np.ndarray, height: float | None = None,
               start: tuple[float, float] | None = None) -> Selection:
        """The nearest plan (module docstring); with `start`, among those starting from that
        tail pose (ValueError if none does)."""
        q = _checked_quat(q_release)
        if height is not None and not math.isfinite(height):
            raise ValueError(f"release height {height!r} must be a finite number of metres")
        a_all = self.bases[0] @ q
        b_all = self.bases[1] @ q
        reach2 = a_all * a_all + b_all * b_all  # cos^2(d/2): larger is nearer
        if start is not None:
            match = np.abs(self.starts - np.asarray(start, dtype=float)).max(axis=1) <= START_MATCH_RAD
            if not match.any():
                raise ValueError(f"no plan starts from the tail pose pitch {math.degrees(start[0]):.1f} deg, "
                                 f"yaw {math.degrees(start[1]):.1f} deg")
            reach2 = np.where(match, reach2, -1.0)
        best = int(reach2.argmax())
        # Plans within TIE_TOL_RAD of the nearest: reach >= cos((d_min + tol) / 2).
        d_min = 2.0 * math.acos(min(math.sqrt(float(reach2[best])), 1.0))
        cut = math.cos(min(0.5 * (d_min + TIE_TOL_RAD), 0.5 * math.pi))
        close = reach2 >= cut * cut
        if close.sum() > 1:
            candidates = close.nonzero()[0]
            if height is None:
                best = int(candidates[0])
            else:
                best = int(candidates[np.abs(self.heights[candidates] - height).argmin()])
        a, b = float(a_all[best]), float(b_all[best])
        heading = 2.0 * math.atan2(b, a)
        return Selection(
            plan=self.library.plans[best],
            distance_rad=_residual_angle(self.bases[0, best], q, heading),
            heading_rad=_wrap(heading),
            start=(float(self.starts[best, 0]), float(self.starts[best, 1])),
        )


def select_plan(library: Library | PlanIndex, q_release: np.ndarray, height: float | None = None) -> Selection:
    """The plan nearest to the release attitude up to heading (ties: nearest height, then first).

    Pass a PlanIndex built at load time on the control path; a Library is indexed on every call.
    """
    index = library if isinstance(library, PlanIndex) else PlanIndex.from_library(library)
    return index.select(q_release, height)


def _checked_quat(q_release: np.ndarray) -> np.ndarray:
    q = np.asarray(q_release, dtype=float)
    if q.shape != (4,):
        raise ValueError(f"release attitude {q_release!r} must be 4 finite numbers (x, y, z, w)")
    norm = math.sqrt(float(q @ q))
    if not math.isfinite(norm):
        raise ValueError(f"release attitude {q_release!r} must be 4 finite numbers (x, y, z, w)")
    if abs(norm - 1.0) > RELEASE_NORM_TOL:
        raise ValueError(f"release attitude {q.tolist()} has norm {norm:.6g}; a unit quaternion "
                         f"(+-{RELEASE_NORM_TOL}) is required")
    return q / norm


def _residual_angle(p: np.ndarray, q: np.ndarray, heading: float) -> float:
    """Angle of q against qz(heading) (x) p from the vector part of the residual: exact near zero,
    where acos is not. Scalar arithmetic: this runs once per release, on the control path."""
    px, py, pz, pw = p.tolist()
    s, c = math.sin(0.5 * heading), math.cos(0.5 * heading)
    # start = qz(heading) (x) p
    sx, sy, sz, sw = c * px - s * py, c * py + s * px, c * pz + s * pw, c * pw - s * pz
    qx, qy, qz, qw = q.tolist()
    # rel = conj(start) (x) q
    rx = sw * qx - sx * qw - sy * qz + sz * qy
    ry = sw * qy + sx * qz - sy * qw - sz * qx
    rz = sw * qz - sx * qy + sy * qx - sz * qw
    rw = sw * qw + sx * qx + sy * qy + sz * qz
    return 2.0 * math.atan2(math.sqrt(rx * rx + ry * ry + rz * rz), abs(rw))


def _wrap(angle: float) -> float:
    w = (angle + math.pi) % (2.0 * math.pi) - math.pi
    # a tiny negative angle + pi mod 2 pi rounds to 2 pi itself (float %): that is -pi, not pi
    return -math.pi if w >= math.pi else w
