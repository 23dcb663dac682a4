"""Release / touch-down detectors on generated 500 Hz IMU traces."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.common import so3
from onboard.common.ballistics import fall_time
from onboard.core.detectors import (
    ReleaseDetector,
    TouchdownDetector,
    vertical_specific_force,
)

G = 9.81
RATE = 500.0
DT = 1.0 / RATE
M_BODY, M_TAIL, L_TAIL = 12.45, 1.25, 0.49
LEVEL = (0.0, 0.0, 0.0, 1.0)


def release_detector() -> ReleaseDetector:
    return ReleaseDetector(accel_g=0.3, samples=10, gravity=G)


def touchdown_detector() -> TouchdownDetector:
    return TouchdownDetector(accel_g=2.5, samples=2, min_flight_s=0.15, gravity=G)


def drop_trace(rng: np.random.Generator, hold_s: float = 0.5, fall_s: float = 0.6,
               noise_g: float = 0.03) -> tuple[np.ndarray, np.ndarray, float]:
    """Robot held at rest (specific force +1 g up), then released: times, accelerations, t_release."""
    n_hold, n_fall = int(hold_s * RATE), int(fall_s * RATE)
    t = np.arange(n_hold + n_fall) * DT
    acc = rng.normal(0.0, noise_g * G, (t.size, 3))
    acc[:n_hold, 2] += G
    return t, acc, t[n_hold]


def tail_reaction(th: np.ndarray, dth: np.ndarray, ddth: np.ndarray) -> np.ndarray:
    """Body specific force from a point-mass tail swinging in pitch by theta(t).

    The system's centre of mass falls freely, so the body accelerates opposite to the tail mass
    relative to it: a_body = -(m_tail / M) a_tail (in the body frame, rotation of the body ignored).
    """
    # r = L (-cos th, 0, sin th): r'' = L (sin th th'' + cos th th'^2, 0, cos th th'' - sin th th'^2)
    ax = L_TAIL * (np.sin(th) * ddth + np.cos(th) * dth**2)
    az = L_TAIL * (np.cos(th) * ddth - np.sin(th) * dth**2)
    return -(M_TAIL / (M_BODY + M_TAIL)) * np.stack([ax, np.zeros_like(th), az], axis=-1)


def tail_swing_specific_force(t: np.ndarray, amp: float, freq: float) -> np.ndarray:
    """theta = amp sin(2 pi f t)."""
    w = 2 * np.pi * freq
    return tail_reaction(amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t))


def tail_spin_up_specific_force(t: np.ndarray) -> np.ndarray:
    """The tail alone's worst case: the full 9 N m joint torque for the whole flight (m L^2 = 0.3)."""
    alpha = 9.0 / (M_TAIL * L_TAIL**2)
    return tail_reaction(0.5 * alpha * t**2, alpha * t, np.full_like(t, alpha))


def run_release(det: ReleaseDetector, t: np.ndarray, acc: np.ndarray):
    for ti, ai in zip(t, acc):
        ev = det.update(float(ti), ai)
        if ev is not None:
            return ev
    return None


def run_touchdown(det: TouchdownDetector, t: np.ndarray, acc: np.ndarray, quat=LEVEL) -> list[float]:
    hits = []
    for ti, ai in zip(t, acc):
        hit = det.update(float(ti), quat, ai)
        if hit is not None:
            hits.append(hit)
    return hits


def test_release_detected_after_n_samples_and_dated_at_first() -> None:
    t, acc, t_rel = drop_trace(np.random.default_rng(1))
    ev = run_release(release_detector(), t, acc)
    assert ev is not None
    assert ev.t_release == pytest.approx(t_rel)
    assert ev.t_detected == pytest.approx(t_rel + 9 * DT)


def test_no_release_at_rest_with_noise_or_short_dip() -> None:
    rng = np.random.default_rng(2)
    t = np.arange(int(3.0 * RATE)) * DT
    acc = rng.normal(0.0, 0.1 * G, (t.size, 3))
    acc[:, 2] += G
    acc[700:709] = rng.normal(0.0, 0.02 * G, (9, 3))  # a 9-sample dip (hand jerk): one short of 10
    assert run_release(release_detector(), t, acc) is None


def test_release_run_restarts_after_an_interruption() -> None:
    det = release_detector()
    ff = (0.0, 0.0, 0.0)
    for k in range(9):
        assert det.update(k * DT, ff) is None
    assert det.update(9 * DT, (0.0, 0.0, G)) is None  # one sample at rest breaks the run
    events = [det.update((10 + k) * DT, ff) for k in range(10)]
    assert events[:9] == [None] * 9
    assert events[9] is not None and events[9].t_release == pytest.approx(10 * DT)


def test_release_ignores_nan_samples() -> None:
    det = ReleaseDetector(0.3, 2, G)
    assert det.update(0.0, (0.0, 0.0, 0.0)) is None
    assert det.update(DT, (math.nan, 0.0, 0.0)) is None
    assert det.update(2 * DT, (0.0, 0.0, 0.0)) is None  # the NaN restarted the run


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), max_size=60), st.integers(min_value=1, max_value=8))
def test_release_fires_exactly_at_first_complete_run(below: list[bool], n: int) -> None:
    det = ReleaseDetector(0.3, n, G)
    fired = [k for k, b in enumerate(below)
             if det.update(k * DT, (0.0, 0.0, 0.0) if b else (0.0, 0.0, G)) is not None]
    expected, run = [], 0
    for k, b in enumerate(below):
        run = run + 1 if b else 0
        if run == n:
            expected.append(k)
    assert fired == expected


# Torque-limited swings reach ~30 rad/s^2; these go to 4x that (theta'' = amp (2 pi f)^2).
@pytest.mark.parametrize("swing", [(1.5, 1.0), (1.0, 1.5), (2.0, 1.2), "spin-up"])
def test_tail_swings_in_flight_do_not_trigger_touchdown(swing) -> None:
    rng = np.random.default_rng(3)
    t = np.arange(int(0.6 * RATE)) * DT
    force = tail_spin_up_specific_force(t) if swing == "spin-up" else tail_swing_specific_force(t, *swing)
    acc = force + rng.normal(0.0, 0.03 * G, (t.size, 3))
    assert np.max(np.linalg.norm(force, axis=1)) > 0.25 * G  # the swing is not trivially small
    det = touchdown_detector()
    det.arm(0.0)
    # Under any attitude the swing's vertical component stays below the threshold.
    for ypr in [(0.0, 0.0, 0.0), (0.3, 0.5, -0.8), (0.0, 1.4, 0.0)]:
        assert run_touchdown(det, t, acc, tuple(so3.quat_from_ypr(*ypr))) == []


def test_snap_right_after_release_is_ignored_until_min_flight_time() -> None:
    t = np.arange(int(0.5 * RATE)) * DT
    acc = np.zeros((t.size, 3))
    acc[25:35, 2] = 4.0 * G  # a 4 g jolt 50-70 ms after release (tail kick, rope snap)
    det = touchdown_detector()
    det.arm(0.0)
    assert run_touchdown(det, t, acc) == []


def test_touchdown_spike_detected_at_its_first_sample() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(int(0.8 * RATE)) * DT
    acc = rng.normal(0.0, 0.05 * G, (t.size, 3))
    k_contact = 300
    acc[k_contact:k_contact + 10, 2] += 6.0 * G
    acc[k_contact + 10:, 2] += G  # then at rest
    det = touchdown_detector()
    det.arm(0.0)
    assert run_touchdown(det, t, acc) == [pytest.approx(t[k_contact])]


def test_single_sample_noise_spike_is_debounced() -> None:
    t = np.arange(int(0.8 * RATE)) * DT
    acc = np.zeros((t.size, 3))
    acc[200, 2] = 5.0 * G
    acc[300, 2] = 5.0 * G
    det = touchdown_detector()
    det.arm(0.0)
    assert run_touchdown(det, t, acc) == []


def test_tilted_landing_and_inverted_sign_convention_detected() -> None:
    q = so3.quat_from_ypr(0.4, 0.3, 0.7)
    contact_world = np.array([0.0, 0.0, 5.0 * G])
    body = so3.quat_to_rot(q).T @ contact_world
    for sign in (1.0, -1.0):
        det = touchdown_detector()
        det.arm(0.0)
        assert det.update(0.3, tuple(q), tuple(sign * body)) is None
        assert det.update(0.3 + DT, tuple(q), tuple(sign * body)) == pytest.approx(0.3)


def test_touchdown_not_armed_before_release() -> None:
    det = touchdown_detector()
    assert not det.armed
    assert det.update(1.0, LEVEL, (0.0, 0.0, 9 * G)) is None
    assert det.update(1.0 + DT, LEVEL, (0.0, 0.0, 9 * G)) is None
    det.arm(0.0)
    det.reset()
    assert not det.armed


def test_vertical_specific_force_matches_rotation_matrix() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = so3.quat_normalize(rng.normal(size=4))
        a = rng.normal(size=3)
        assert vertical_specific_force(q, a) == pytest.approx((so3.quat_to_rot(q) @ a)[2])


def test_full_drop_release_then_touchdown() -> None:
    rng = np.random.default_rng(6)
    t, acc, t_rel = drop_trace(rng, hold_s=0.3, fall_s=0.8)
    k_td = int((t_rel + fall_time(1.0, G)) * RATE)
    acc[k_td:k_td + 6, 2] += 5.0 * G
    acc[k_td + 6:, 2] += G
    # The tail starts to swing once release is detected (10 samples after it).
    k_swing = int(t_rel * RATE) + 10
    acc[k_swing:k_td] += tail_swing_specific_force(t[k_swing:k_td] - t[k_swing], 1.5, 1.0)
    rel, td = release_detector(), touchdown_detector()
    events = []
    for ti, ai in zip(t, acc):
        ev = rel.update(float(ti), ai)
        if ev is not None and not td.armed:
            td.arm(ev.t_release)
            events.append(("release", ev.t_release))
        hit = td.update(float(ti), LEVEL, ai)
        if hit is not None:
            events.append(("touchdown", hit))
    assert events == [("release", pytest.approx(t_rel)), ("touchdown", pytest.approx(t[k_td]))]


@pytest.mark.parametrize("kwargs,match", [
    (dict(accel_g=0.0, samples=2, min_flight_s=0.1), "touchdown_accel_g"),
    (dict(accel_g=2.5, samples=0, min_flight_s=0.1), "touchdown_samples"),
    (dict(accel_g=2.5, samples=2, min_flight_s=-0.1), "touchdown_min_flight_s"),
])
def test_touchdown_config_errors_name_the_key(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        TouchdownDetector(**kwargs)


def test_release_config_errors_name_the_key() -> None:
    with pytest.raises(ValueError, match="release_accel_g"):
        ReleaseDetector(-0.1, 10)
    with pytest.raises(ValueError, match="release_samples"):
        ReleaseDetector(0.3, 0)


# ---- touch-down fused with the legs (two of three cues) ----------------------------------------

LEVEL = (0.0, 0.0, 0.0, 1.0)
G = 9.81


def fused(**kw) -> TouchdownDetector:
    d = TouchdownDetector(2.5, 1, 0.15, G, foot_force=40.0, flex_rate=1.5, window_s=0.006,
                          accel_alone_g=6.0, fused=True, **kw)
    d.arm(0.0)
    return d


def test_no_single_cue_makes_a_touchdown() -> None:
    d = fused()
    t = 0.3
    for _ in range(50):                          # a glitching foot sensor alone
        assert d.legs(t, 500.0, 0.0) is None
        t += 0.002
    t += 0.01                                    # (each alone: apart by more than the window)
    for _ in range(50):                          # a leg swinging fast alone
        assert d.legs(t, 0.0, -8.0) is None
        t += 0.002
    t += 0.01
    for _ in range(50):                          # an IMU spike below the alone threshold
        assert d.update(t, LEVEL, (0.0, 0.0, 5.0 * G)) is None
        t += 0.002
    assert set(d.first) == {"force", "flex", "accel"} and d.fired is None


def test_two_cues_within_the_window_make_it_at_the_second() -> None:
    d = fused()
    assert d.legs(0.300, 80.0, 0.0) is None      # force
    assert d.update(0.304, LEVEL, (0.0, 0.0, 3.0 * G)) == 0.304   # + accel 4 ms later
    assert d.update(0.306, LEVEL, (0.0, 0.0, 3.0 * G)) is None     # once
    d = fused()
    assert d.legs(0.300, 80.0, -3.0) == 0.300    # force and flexion in one frame
    d = fused()
    assert d.legs(0.300, 80.0, 0.0) is None
    assert d.legs(0.307, 0.0, -3.0) is None      # 7 ms apart: not one contact


def test_a_spike_above_the_alone_threshold_counts_alone_and_legs_respect_min_flight() -> None:
    d = fused()
    assert d.update(0.3, LEVEL, (0.0, 0.0, 7.0 * G)) == 0.3 and "accel_alone" in d.first
    d = fused()
    assert d.legs(0.1, 500.0, -9.0) is None and d.first == {}        # before min_flight_s
    d = TouchdownDetector(2.5, 1, 0.15, G)                            # no leg link: accel decides
    d.arm(0.0)
    assert d.legs(0.3, 500.0, -9.0) is None
    assert d.update(0.302, LEVEL, (0.0, 0.0, 3.0 * G)) == 0.302


def test_cue_times_are_recorded_for_a_window_after_the_event() -> None:
    d = fused()
    d.legs(0.300, 80.0, -3.0)
    d.update(0.303, LEVEL, (0.0, 0.0, 3.0 * G))
    d.update(0.320, LEVEL, (0.0, 0.0, 3.0 * G))   # too late: not recorded
    assert d.first == {"force": 0.300, "flex": 0.300, "accel": 0.303}


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 1e4), st.floats(-50, 50)), min_size=1, max_size=200))
def test_leg_cues_never_fire_without_a_second_one_from_the_legs_or_the_imu(frames) -> None:
    """Only the force cue, or only the flexion cue, however noisy: never an event."""
    d_force, d_flex = fused(), fused()
    for i, (force, flex) in enumerate(frames):
        t = 0.2 + 0.002 * i
        assert d_force.legs(t, force, 0.0) is None
        assert d_flex.legs(t, 0.0, flex) is None
