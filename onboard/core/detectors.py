"""Release detection from the IMU; touch-down from the IMU and the A1's legs.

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

    @property
    def complete(self) -> bool:
        """The run is (at least) `samples` long: the condition holds now."""
        return self._n >= self.samples

    @property
    def start(self) -> float:
        return self._start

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
    """Touch-down from everything the robot feels, counted only from `min_flight_s` after release.

    Three cues, each dated when it was last seen:
      * accel: `samples` consecutive IMU samples with |vertical specific force| > accel_g * g
        (the absolute value makes it indifferent to the accelerometer's sign convention);
      * force: a foot-force reading above `foot_force` (raw counts of the A1's foot sensors);
      * flex:  a calf flexing faster than `flex_rate` rad/s (the leg giving way against its PD).
    With a leg link (`fused`) contact is two cues within `window_s` of each other, so one noisy
    sensor (a foot-force glitch, a swinging leg, an IMU spike from the tail) never makes an event
    alone; only a spike above `accel_alone_g` counts by itself (a landing on the trunk or the
    tail, which the feet do not feel). Without a leg link (the test platform) the accel cue alone
    decides, as before. The first time each cue was seen is kept in `first` (the harness shows
    per-cue latencies): after the event the detector goes on recording them for `window_s`.
    """

    def __init__(self, accel_g: float, samples: int, min_flight_s: float, gravity: float = 9.81, *,
                 foot_force: float = 40.0, flex_rate: float = 1.5, window_s: float = 0.006,
                 accel_alone_g: float = 6.0, fused: bool = False) -> None:
        if not accel_g > 0.0:
            raise ValueError(f"detector.touchdown_accel_g must be > 0, got {accel_g}")
        if samples < 1:
            raise ValueError(f"detector.touchdown_samples must be >= 1, got {samples}")
        if min_flight_s < 0.0:
            raise ValueError(f"detector.touchdown_min_flight_s must be >= 0 s, got {min_flight_s}")
        self.threshold = accel_g * gravity
        self.alone = accel_alone_g * gravity
        self.samples = samples
        self.min_flight_s = min_flight_s
        self.foot_force, self.flex_rate, self.window_s = foot_force, flex_rate, window_s
        self.fused = fused
        self._t_release: float | None = None
        self._run = SampleRun(samples)
        self.first: dict[str, float] = {}
        self.fired: float | None = None
        self._t_accel = self._t_force = self._t_flex = -math.inf

    @classmethod
    def from_config(cls, detector: DetectorConfig, gravity: float, fused: bool = False) -> "TouchdownDetector":
        return cls(detector.touchdown_accel_g, detector.touchdown_samples, detector.touchdown_min_flight_s,
                   gravity, foot_force=detector.touchdown_foot_force, flex_rate=detector.touchdown_flex_rate,
                   window_s=detector.touchdown_window_s, accel_alone_g=detector.touchdown_accel_alone_g,
                   fused=fused)

    def arm(self, t_release: float) -> None:
        """Start watching for contact; samples before t_release + min_flight_s are ignored."""
        self.reset()
        self._t_release = t_release

    def reset(self) -> None:
        self._t_release = None
        self._run.reset()
        self.first = {}
        self.fired = None
        self._t_accel = self._t_force = self._t_flex = -math.inf

    @property
    def armed(self) -> bool:
        return self._t_release is not None

    def _watching(self, t: float) -> bool:
        tr = self._t_release
        if tr is None or t - tr < self.min_flight_s:
            return False
        fired = self.fired
        return fired is None or t - fired <= self.window_s

    def update(self, t: float, quat: Quat, acc: Vec3) -> float | None:
        """One IMU sample; returns the contact time once (accel only: the spike's first sample)."""
        if not self._watching(t):
            self._run.reset()
            return None
        az = abs(vertical_specific_force(quat, acc))
        run = self._run
        start = run.feed(t, az > self.threshold)
        if run.complete:
            self._t_accel = t
            self.first.setdefault("accel", run.start)
        if not self.fused:
            return self._fire(start) if start is not None else None
        if az > self.alone:
            self.first.setdefault("accel_alone", t)
            return self._fire(t)
        return self._vote(t)

    def legs(self, t: float, foot_force_max: float, calf_dq_min: float) -> float | None:
        """One leg state frame (its arrival time, the largest foot force, the fastest calf)."""
        if not self._watching(t):
            return None
        if foot_force_max > self.foot_force:
            self._t_force = t
            self.first.setdefault("force", t)
        if calf_dq_min < -self.flex_rate:
            self._t_flex = t
            self.first.setdefault("flex", t)
        return self._vote(t) if self.fused else None

    def _vote(self, t: float) -> float | None:
        w = self.window_s
        cues = (t - self._t_accel <= w) + (t - self._t_force <= w) + (t - self._t_flex <= w)
        return self._fire(t) if cues >= 2 else None

    def _fire(self, t: float) -> float | None:
        if self.fired is not None:
            return None
        self.fired = t
        return t
