"""The length controller without a device: a VescTelemetry fed by hand, the set-points it returns
checked directly (the law, the modes, the stall detector and the homing state machine)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from onboard.config import load_device
from onboard.control.length import (DriveMode, Homing, LengthController, LengthLaw,
                                    StallDetector)
from onboard.drivers.transmission import LengthGearing
from onboard.drivers.vesc.setpoint import RELEASE, Setpoint, SetpointKind
from onboard.drivers.vesc.telemetry import VescTelemetry

CFG = Path(__file__).resolve().parents[1] / "firmware_cfg" / "devices"
VESC = load_device("vesc", CFG / "vesc.yaml")
RANGE = (0.12, 0.49)
RPM = SetpointKind.RPM


def _law() -> LengthLaw:
    return LengthLaw.from_config(VESC, RANGE)


def _rig(length: float | None = 0.12, t: float = 0.0):
    """A controller and a telemetry with one status (referenced at `length` unless None)."""
    tele = VescTelemetry(LengthGearing.from_config(VESC))
    tele.on_motion(t, 0.0, 0.0, 0.0)
    tele.on_tacho(t, 0, 24.0)
    if length is not None:
        tele.set_length_reference(length)
    return LengthController.from_config(VESC, RANGE, status_timeout_s=0.2), tele


def _status(tele: VescTelemetry, t: float, length: float, speed: float = 0.0,
            current: float = 0.0) -> None:
    """A status at time t with the tail at `length` moving at `speed` (tacho via the gearing)."""
    g = tele.gearing
    tele.on_motion(t, g.erpm(speed), current, 0.0)
    ref = 0.12 if tele._ref_length is None else tele._ref_length
    tele.on_tacho(t, tele._ref_tacho + round(g.counts(length - ref)), 24.0)


# ---- the law ---------------------------------------------------------------------------------
def test_p_loop_limits():
    law = _law()
    assert law.erpm_for(0.30, 0.30) == 0.0                        # inside tolerance
    assert law.erpm_for(0.49, 0.12) == -VESC.erpm_limit           # saturated
    assert law.erpm_for(5.0, 0.48) == law.erpm_for(0.49, 0.48)    # target clamped to stroke
    small = law.erpm_for(0.13, 0.12)
    assert law.gearing.speed(small) == pytest.approx(VESC.length_kp * 0.01)
    assert law.gearing.speed(law.erpm_for(0.12, 0.4, max_speed=2.0)) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="length_range"):
        LengthLaw.from_config(VESC, (0.3, 0.2))


def test_length_rate_stops_at_the_stroke_ends():
    law = _law()
    speed = law.gearing.speed
    assert speed(law.erpm_for_rate(0.5, 0.3)) == pytest.approx(0.5)
    assert law.erpm_for_rate(0.5, 0.49) == 0.0 and law.erpm_for_rate(-0.5, 0.12) == 0.0
    assert law.erpm_for_rate(-0.5, 0.49) != 0.0
    assert abs(law.erpm_for_rate(100.0, 0.3)) == VESC.erpm_limit
    # braked toward the end it moves to: at most kp times the room left
    assert speed(law.erpm_for_rate(1.0, 0.47)) == pytest.approx(VESC.length_kp * 0.02)
    assert speed(law.erpm_for_rate(-1.0, 0.14)) == pytest.approx(-VESC.length_kp * 0.02)
    assert speed(law.erpm_for_rate(-1.0, 0.47)) == pytest.approx(-1.0)


def test_stall_detector_needs_sustained_condition():
    s = StallDetector(30.0, 0.95, 0.05, 0.03)
    assert not s.update(0.00, 29.0, 0.0)
    assert not s.update(0.02, -29.0, 0.01)
    assert s.update(0.03, 29.0, 0.0)
    assert not s.update(0.04, 29.0, 0.2)                           # moving again
    assert not s.update(0.05, 10.0, 0.0) and s.events == 1


# ---- modes -----------------------------------------------------------------------------------
def test_nothing_is_sent_until_asked():
    ctl, tele = _rig()
    assert ctl.mode is DriveMode.STOP and ctl.update(0.0, tele) is None
    ctl.stop()
    assert ctl.update(0.0, tele) is RELEASE and ctl.update(0.001, tele) is None


def test_hold_runs_the_p_loop_on_each_new_tachometer_only():
    ctl, tele = _rig(0.12)
    law = _law()
    ctl.hold(0.40)
    assert ctl.update(0.0, tele) == Setpoint(RPM, law.erpm_for(0.40, 0.12))
    assert ctl.update(0.002, tele) is None                 # same reading: the last one stands
    _status(tele, 0.02, 0.30, speed=1.0)
    sp = ctl.update(0.021, tele)
    assert sp == Setpoint(RPM, law.erpm_for(0.40, tele.length)) and not ctl.at_target(tele)
    _status(tele, 0.04, 0.40)
    assert ctl.update(0.041, tele) == Setpoint(RPM, 0.0) and ctl.at_target(tele)


def test_retract_is_the_p_loop_capped_at_the_speed():
    ctl, tele = _rig(0.45)
    ctl.retract(1.0)
    sp = ctl.update(0.0, tele)
    assert sp.kind is RPM and tele.gearing.speed(sp.value) == pytest.approx(-1.0)
    assert ctl.target == 0.12 and ctl.max_speed == 1.0


def test_hold_or_retract_without_a_length_sends_nothing():
    ctl, tele = _rig(None)
    ctl.hold(0.4)
    assert ctl.update(0.0, tele) is None
    _status(tele, 0.02, 0.3)
    assert ctl.update(0.021, tele) is None


def test_follow_evaluates_every_tick_on_the_extrapolated_length():
    ctl, tele = _rig(0.12)
    law = _law()
    _status(tele, 0.0, 0.47, speed=0.5)
    ctl.follow(1.0)
    # 10 ms after the reading the tail is believed 5 mm further: braked on 0.475 m
    assert ctl.update(0.01, tele) == Setpoint(RPM, law.erpm_for_rate(1.0, tele.length + tele.speed * 0.01))
    assert ctl.update(0.012, tele) == Setpoint(RPM, law.erpm_for_rate(1.0, tele.length + tele.speed * 0.012))
    with pytest.raises(ValueError, match="NaN"):
        ctl.follow(math.nan)


def test_follow_without_a_length_holds_still():
    ctl, tele = _rig(None)
    ctl.follow(0.5)
    assert ctl.update(0.0, tele) == Setpoint(RPM, 0.0)


def test_a_stale_tachometer_releases_a_moving_mode():
    ctl, tele = _rig(0.12)
    ctl.hold(0.3)
    assert ctl.update(0.0, tele).value != 0.0
    assert ctl.update(0.5, tele) is RELEASE
    assert ctl.feedback_lost == 1 and ctl.mode is DriveMode.STOP
    assert ctl.update(0.6, tele) is None                   # stopped: nothing more to say


def test_stall_from_the_samples_and_reset_by_a_new_mode():
    ctl, tele = _rig(0.45, t=-0.01)
    ctl.retract(2.0)
    ctl.update(-0.009, tele)       # the request resets the detector after the sample it had
    for k in range(6):
        _status(tele, 0.01 * k, 0.45, current=0.97 * VESC.current_limit)
        ctl.update(0.01 * k + 0.001, tele)
        assert ctl.stalled == (k >= 3), k                  # 30 ms of high current, no motion
    ctl.update(0.056, tele)
    assert ctl.stall.events == 1                           # one sample is taken in once
    ctl.hold(0.3)
    ctl.update(0.057, tele)
    assert not ctl.stalled


# ---- homing ----------------------------------------------------------------------------------
def _homing_setpoint() -> Setpoint:
    return Setpoint(RPM, LengthGearing.from_config(VESC).erpm(-VESC.homing_speed))


def test_homing_references_the_length_on_the_stall():
    ctl, tele = _rig(None)
    ctl.home()
    assert ctl.update(0.0, tele) == _homing_setpoint() and ctl.homing is Homing.RUNNING
    ctl.hold(0.49)                                          # waits for homing to end
    t = 0.0
    while ctl.homing_running:
        t += 0.01
        tele.on_motion(t, 0.0, VESC.current_limit, 0.0)     # on the stop: current, no motion
        tele.on_tacho(t, 1234, 24.0)
        sp = ctl.update(t, tele)
        assert sp is (RELEASE if not ctl.homing_running else None)
    assert ctl.homed and tele.length == 0.12 and not ctl.stalled
    assert t == pytest.approx(VESC.stall_time_s + 0.01)
    assert ctl.update(t + 0.01, tele).value < 0             # the held request: extend now


def test_homing_times_out_without_a_stall():
    ctl, tele = _rig(None)
    ctl.home()
    ctl.update(0.0, tele)
    t = 0.0
    while ctl.homing_running:
        t = round(t + 0.005, 6)
        tele.on_motion(t, 1000.0, 1.0, 0.0)
        tele.on_tacho(t, 0, 24.0)
        sp = ctl.update(t, tele)
    assert sp is RELEASE and ctl.homing is Homing.FAILED and not tele.referenced
    assert t == pytest.approx(VESC.homing_timeout_s)


def test_a_stop_aborts_homing():
    ctl, tele = _rig(None)
    ctl.home()
    ctl.update(0.0, tele)
    ctl.stop()
    assert ctl.update(0.001, tele) is RELEASE and ctl.homing is Homing.NOT_HOMED
