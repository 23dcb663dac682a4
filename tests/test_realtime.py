"""A short real-time drop: tailrightd as its own OS process at 500 Hz (production config with the
device addresses on ptys: LPMS, SLCAN adapter with both AK60-6 and the VESC; its own MCAP
logger process; the MAVLink link on localhost) against the harness in real time. The harness
uploads the library over MAVLink FTP, prepares, arms over MAVLink and opens the rig.

Timing is what `make bench` measures (host_tools.benchmarks.realtime); this test checks that
the whole real-time path works and is recorded, not how fast it is: on a loaded 2-core machine
the daemon may run late, and that is reported, not asserted.
"""
from __future__ import annotations

import json

import pytest

from onboard.records.logger import read_log
from host_tools.drop import PAPER_SCENARIOS
from host_tools.drop_realtime import control_timing, run_drop_realtime
from tests.drop_fixtures import plan_cache  # noqa: F401 - the shared fixture

pytestmark = pytest.mark.timeout(120)


def test_short_realtime_drop_with_the_daemon_in_its_own_process(tmp_path, plan_cache):
    out = tmp_path / "rt"
    result = run_drop_realtime(PAPER_SCENARIOS["a1-exp"], out, plan_cache=plan_cache, linger_s=0.5, until_s=50.0)
    s = result.summary
    stats = result.daemon_stats
    stderr = (out / "robot" / "daemon.stderr").read_text()
    # the process: started, served, stopped by SIGTERM cleanly, never crashed
    assert stats["exit_code"] == 0 and "Traceback" not in stderr, stderr[-3000:]
    assert "SIGTERM: stopping" in stderr and "stopped: tail limp" in stderr
    assert stats["counters"]["tick_errors"] == 0
    # the ground station's path: the upload was validated and activated by the daemon process
    assert "MAVLink FTP" in s.upload and "active" in s.upload, s.upload
    # the daemon's own record of every control cycle, on the same monotonic clock as the harness
    t = control_timing(stats)
    assert t["cycles"] > 1000 and t["period"] == pytest.approx(0.002)
    kinds = [k for _, k, _ in s.events]
    assert "ARMED" in kinds or "ARM_REFUSED" in kinds, s.format()   # prepare + arm reached the daemon
    if not s.released:
        # On a loaded 2-core machine the daemon can run too late to pass its own pre-arm checks
        # (IMU rate, motor replies): refused by name, which is the specified reaction.
        assert s.arm_refused and "Error" not in s.arm_refused, s.format()   # not the harness's own
        return
    assert kinds[kinds.index("ARMED") + 1] in ("RELEASE", "FAULT"), s.format()
    assert "TOUCHDOWN" in kinds or s.faults, s.format()          # a late daemon faults with a reason
    assert s.first_contact_t is not None and s.first_contact_t > s.release_t
    log = read_log(result.log_path)
    assert log.complete and "armed" in [m["event"] for m in log.messages["/phase"]]
    # a landed drop logs its whole session (~1000 samples); a late daemon's fault ends it early
    assert len(log.messages["/imu"]) > (300 if "TOUCHDOWN" in kinds and not s.faults else 0)
    truth = json.loads((out / "sim_ground_truth.json").read_text())
    assert int(truth["release_t_ns"]) == round(s.release_t * 1e9)
