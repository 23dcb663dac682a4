"""Real-time control-loop timing of tailrightd as its own process, through a whole simulated drop.

host_tools.drop_realtime runs the daemon (`python -m onboard` through the harness launcher that
records every control cycle) at 500 Hz against the harness's emulated devices on ptys (LPMS on
a pty, both AK60-6 and the VESC behind an SLCAN adapter), with the MCAP logger process and the
MAVLink link; the harness uploads the library, prepares, arms over MAVLink, opens the rig, and
lets the robot land and stand, then keeps the daemon running 10 s more. Figures are over every
control cycle from 1 s before the release to the end: lateness (start - deadline) p50, p99,
max, and overruns (cycles that ended after the next deadline), against the 2 ms period.

Measured on this machine with the harness (MuJoCo at 1 kHz, emulators, ptys) competing for the
same cores: the host is not a Pi 3B+, and no real-time scheduling is used (--rt-priority 0).
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from host_tools.bench import Figure
from host_tools.drop import PAPER_SCENARIOS
from host_tools.drop_realtime import control_timing, run_drop_realtime

SCENARIO = "a1-exp"
LINGER_S = 10.0


def measure(out_dir: Path | None = None, scenario: str = SCENARIO, linger_s: float = LINGER_S) -> dict[str, Any]:
    """One real-time drop; the control timing over the drop and the time after it (seconds)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out_dir) if out_dir is not None else Path(tmp) / "rt"
        cache = Path(tempfile.gettempdir()) / "tailright-plans"
        result = run_drop_realtime(PAPER_SCENARIOS[scenario], out, plan_cache=cache, linger_s=linger_s)
        s = result.summary
        stats = result.daemon_stats
        t_from = (s.release_t - 1.0) if s.release_t is not None else float("-inf")
        timing = control_timing(stats, t_from) if "control" in stats else {"cycles": 0}
        timing.update(released=s.released, touchdown_detected=s.touchdown_detected_t is not None,
                      detection_latency_ms=s.detection_latency_ms, note=s.arm_refused)
        return timing


def run() -> list[Any]:
    t = measure()
    period_ms = 2.0
    what = "drop + 10 s" if t.get("released") else f"NOT released ({t.get('note')})"
    note = f"{t.get('cycles', 0)} cycles, {what}"
    if t.get("cycles", 0) == 0:
        return [Figure("realtime daemon: control cycles", 0.0, "", "cycles expected", 1.0, note)]
    ms = 1e3
    figs = [Figure(f"realtime daemon lateness {k}", t[f"lateness_{k}"] * ms, "ms", "control period", period_ms, note)
            for k in ("p50", "p99", "max")]
    figs.append(Figure("realtime daemon overruns", float(t["overruns"]), "cycles", "cycles run", float(t["cycles"]), note))
    figs.append(Figure("realtime daemon tick work p99", t["work_p99"] * ms, "ms", "control period", period_ms, note))
    if t.get("detection_latency_ms") is not None:
        figs.append(Figure("realtime touch-down detection latency", float(t["detection_latency_ms"]), "ms",
                           "target", 5.0, "vs the plant's first contact"))
    return figs


if __name__ == "__main__":
    for f in run():
        print(f)
