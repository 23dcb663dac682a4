"""Release and touch-down detection from the IMU.

The accelerometer measures specific force (acceleration minus gravity): about 0 in free fall,
about 1 g at rest, a spike at ground contact. Release is a run of samples with |a| below a
threshold; touch-down is a run of samples whose vertical specific force exceeds a (larger)
threshold, armed only after a minimum flight time so that the tail's swing right after release
cannot trigger it. Both detectors are plain state machines fed one sample at a time, with time
taken from the sample (injected clock), so the harness and the robot run the same code.

Vectors are in the body frame and `quat` is body to world, (x, y, z, w): the daemon converts the
sensor frame through the IMU mount before calling these.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:
    from onboard.config import DetectorConfig

Vec3 = Sequence[float]
Quat = Sequence[float]


def _norm3(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def vertical_specific_force(quat: Quat, acc: Vec3) -> float:
    """World-z component of a body-frame specific force (third row of R(q) times acc)."""
    x, y, z, w = quat
    return (2.0 * (x * z - y * w) * acc[0] + 2.0 * (y * z + x * w) * acc[1]
            + (1.0 - 2.0 * (x * x + y * y)) * acc[2])


@dataclass(frozen=True)
class ReleaseEvent:
    """A detected release: `t_release` is the first free-fall sample, `t_detected` the last."""

    t_release: float
    t_detected: float


class SampleRun:
    """A run of consecutive samples that meet a condition: `feed` returns the run's first sample
    time once, on the sample that makes the run `samples` long (both detectors date an event at
    the start of its run, not at the sample that completed the count)."""

    __slots__ = ("samples", "_n", "_start")

    def __init__(self, samples: int) -> None:
        self.samples = samples
        self._n = 0
        self._start = 0.0

    def reset(self) -> None:
        self._n = 0

    def feed(self, t: float, ok: bool) -> float | None:
        if not ok:
            self._n = 0
            return None
        if self._n == 0:
            self._start = t
        self._n += 1
        return self._start if self._n == self.samples else None


class ReleaseDetector:
    """Free fall = `samples` consecutive samples with |a| < accel_g * g.

    The release time is the first sample of the run (when the robot actually let go), not the
    sample that completed the count: the plan's clock must start when the fall started.
    """

    def __init__(self, accel_g: float, samples: int, gravity: float = 9.81) -> None:
        if not accel_g > 0.0:
            raise ValueError(f"detector.release_accel_g must be > 0, got {accel_g}")
        if samples < 1:
            raise ValueError(f"detector.release_samples must be >= 1, got {samples}")
        self.threshold = accel_g * gravity
        self.samples = samples
        self._run = SampleRun(samples)

    @classmethod
    def from_config(cls, detector: DetectorConfig, gravity: float) -> "ReleaseDetector":
        return cls(detector.release_accel_g, detector.release_samples, gravity)

    def reset(self) -> None:
        self._run.reset()

    def update(self, t: float, acc: Vec3) -> ReleaseEvent | None:
        """Feed one sample; returns the event once, on the sample that completes the run."""
        start = self._run.feed(t, _norm3(acc) < self.threshold)  # NaN counts as "not free fall"
        return None if start is None else ReleaseEvent(t_release=start, t_detected=t)


class TouchdownDetector:
    """Contact = `samples` consecutive samples with |vertical specific force| > accel_g * g,
    counted only from `min_flight_s` after release.

    The absolute value makes the detector indifferent to the accelerometer's sign convention
    (some IMUs report +1 g up at rest, some -1 g); in free fall the vertical component is near
    zero either way, and the tail's reaction forces on the body stay well below 1 g.
    """

    def __init__(self, accel_g: float, samples: int, min_flight_s: float, gravity: float = 9.81) -> None:
        if not accel_g > 0.0:
            raise ValueError(f"detector.touchdown_accel_g must be > 0, got {accel_g}")
        if samples < 1:
            raise ValueError(f"detector.touchdown_samples must be >= 1, got {samples}")
        if min_flight_s < 0.0:
            raise ValueError(f"detector.touchdown_min_flight_s must be >= 0 s, got {min_flight_s}")
        self.threshold = accel_g * gravity
        self.samples = samples
        self.min_flight_s = min_flight_s
        self._t_release: float | None = None
        self._run = SampleRun(samples)

    @classmethod
    def from_config(cls, detector: DetectorConfig, gravity: float) -> "TouchdownDetector":
        return cls(detector.touchdown_accel_g, detector.touchdown_samples,
                   detector.touchdown_min_flight_s, gravity)

    def arm(self, t_release: float) -> None:
        """Start watching for contact; samples before t_release + min_flight_s are ignored."""
        self._t_release = t_release
        self._run.reset()

    def reset(self) -> None:
        self._t_release = None
        self._run.reset()

    @property
    def armed(self) -> bool:
        return self._t_release is not None

    def update(self, t: float, quat: Quat, acc: Vec3) -> float | None:
        """Feed one sample; returns the contact time (first sample of the spike) once."""
        if self._t_release is None or t - self._t_release < self.min_flight_s:
            self._run.reset()
            return None
        return self._run.feed(t, abs(vertical_specific_force(quat, acc)) > self.threshold)
