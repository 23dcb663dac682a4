"""Length homing at start-up: the daemon retracts onto the end stop and references the length
there, so a tail left extended (a restart mid-drop, a hand-pulled tail) is measured, not assumed."""
from __future__ import annotations

import pytest

from onboard.config import ConfigError, load_onboard, with_overrides
from sim_harness import virtual_loop as vl
from tests.daemon_sim_rig import SimRig


def _started(tmp, length: float, stop_works: bool = True, **cfg):
    async def main():
        rig = SimRig(tmp, **cfg)
        rig.plant.length = length             # where the worm held the tail at power-up
        if not stop_works:
            # a drive that never shows a stall at the stop (current sensing broken)
            rig.plant.length_range = (0.0, rig.plant.length_range[1])
        await rig.start()
        try:
            d = rig.daemon
            await rig.wait(lambda: d.vesc.length is not None or rig.loop.time() > 4.0, 6.0)
            return d.vesc.length, rig.plant.length, d.status().failing_checks
        finally:
            await rig.stop()
    return vl.run(main())


def test_a_retracted_tail_is_referenced_at_once(tmp_path):
    believed, true, failing = _started(tmp_path, 0.12)
    assert believed == pytest.approx(0.12, abs=1e-3) and true == pytest.approx(0.12, abs=1e-3)
    assert "tail_at_full_length" in failing          # referenced, but not extended yet


def test_an_extended_tail_is_homed_before_its_length_is_believed(tmp_path):
    believed, true, _ = _started(tmp_path, 0.40)
    # without homing the daemon would believe 0.12 m with the tail at 0.40 m
    assert true == pytest.approx(0.12, abs=2e-3)
    assert believed == pytest.approx(true, abs=2e-3)


def test_no_stall_at_the_stop_leaves_the_length_unknown_and_arming_refused(tmp_path):
    believed, _, failing = _started(tmp_path, 0.40, stop_works=False, **{"vesc.homing_timeout_s": 1.5})
    assert believed is None
    assert "tail_at_full_length" in failing


def test_homing_speed_must_exceed_the_stall_speed():
    with pytest.raises(ConfigError, match="homing_speed.*stall_min_speed"):
        with_overrides(load_onboard(), {"vesc.homing_speed": 0.05})
