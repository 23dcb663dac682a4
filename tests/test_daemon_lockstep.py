"""The daemon in the harness's lockstep loop: the emulated devices, a scripted drop, virtual time.

host_tools.benchmarks.daemon_tick.scripted_drop runs the unchanged daemon (production config,
500 Hz) against the LPMS, AK60-6 and VESC emulators on SimByteLink / SimCanBus: start-up
handshake, prepare, arm, release by the free-fall detector, tracking, retraction, touch-down,
stance, back to IDLE. Lockstep has no threads and no wall clock: the same script must give the
same bytes on every wire, at the same virtual times.
"""
from __future__ import annotations

import pytest

from host_tools.benchmarks.daemon_tick import DropScript, scripted_drop
from onboard.core.phases import EventKind, Phase

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def drop():
    return scripted_drop()


def test_a_whole_drop_through_the_daemons_own_paths(drop):
    kinds = [e.kind for e in drop.events]
    assert kinds == [EventKind.ARMED, EventKind.RELEASE, EventKind.RETRACT, EventKind.TOUCHDOWN,
                     EventKind.DISARMED], drop.events
    release = drop.events[1]
    assert "free fall" in release.detail and "plan bench" in release.detail
    script = DropScript()
    # The release time is the first free-fall sample, within a sample or two of the drop.
    touchdown = drop.events[3]
    assert touchdown.t - script.drop_at == pytest.approx(script.fall_s, abs=0.01)
    assert drop.final_phase == Phase.IDLE
    c = drop.counters
    assert c["tick_errors"] == 0 and c["deadline_ticks"] == 0 and c["command_failures"] == 0
    assert c["sample_ticks"] == c["ticks"] > 2000
    assert 0.9 < drop.ready_after_s < 3.0
    assert drop.log_records > 3 * c["ticks"]
    assert set(drop.tick_us) >= {"IDLE", "ARMED", "FLIGHT", "RETRACT", "STANCE"}


def test_lockstep_is_deterministic(drop):
    again = scripted_drop()
    assert again.traffic_digest == drop.traffic_digest
    assert again.log_digest == drop.log_digest and again.log_records == drop.log_records
    assert [(e.t, e.kind, e.detail) for e in again.events] == [(e.t, e.kind, e.detail) for e in drop.events]


def test_a_3dof_plan_drives_the_length_in_flight():
    drop = scripted_drop(tail="3dof")
    kinds = [e.kind for e in drop.events]
    assert kinds == [EventKind.ARMED, EventKind.RELEASE, EventKind.RETRACT, EventKind.TOUCHDOWN,
                     EventKind.DISARMED], drop.events
    c = drop.counters
    assert c["tick_errors"] == 0 and c["command_failures"] == 0
    # FLIGHT with a 3-DoF plan sends a length-rate (RPM) command every tick
    assert drop.vesc_rpm_commands >= len(drop.tick_us["FLIGHT"])
