"""The daemon seen from outside: the status snapshot, systemd's STATUS= line, journal lines."""
from __future__ import annotations

import logging
from dataclasses import dataclass

from onboard.app.loop_stats import LoopSummary
from onboard.core.phases import Event, EventKind, FaultReason, Phase, State

log = logging.getLogger("tailrightd")

_WARNING_EVENTS = frozenset({EventKind.FAULT, EventKind.ARM_REFUSED})


@dataclass(frozen=True)
class DaemonStatus:
    """One snapshot for telemetry and tests; times on the injected clock."""

    t: float
    phase: Phase
    fault: FaultReason
    fault_detail: str
    plan_name: str
    library_plans: int
    failing_checks: tuple[str, ...]
    control_healthy: bool
    quat: tuple[float, float, float, float]
    omega: tuple[float, float, float]
    tail_pitch: float
    tail_yaw: float
    tail_length: float
    imu_rate_hz: float
    loops: dict[str, LoopSummary]
    counters: dict[str, int]


def status_line(state: State, failing: tuple[str, ...]) -> str:
    """systemd's STATUS=: the phase, its fault, what blocks arming (`failing`, in IDLE)."""
    text = state.phase.name
    if state.phase == Phase.FAULT:
        text += f" {state.fault.name}: {state.fault_detail}"
    elif state.phase == Phase.IDLE:
        text += "; not ready: " + ", ".join(failing) if failing else "; ready to arm"
        if state.preparing:
            text += " (preparing)"
    elif state.plan_name:
        text += f" plan {state.plan_name}"
    return text


def journal_event(ev: Event) -> None:
    """The journal's line for a phase event (formatting and the handler's write: ~15 us and
    more with a journal handler, so never inside the tick)."""
    level = logging.WARNING if ev.kind in _WARNING_EVENTS else logging.INFO
    log.log(level, "%s: %s -> %s %s", ev.kind.name, ev.phase_from.name, ev.phase_to.name, ev.detail)


def summary_text(name: str, s: LoopSummary) -> str:
    ms = 1e3
    return (f"{name} {s.cycles} cycles, period p50 {s.period_p50 * ms:.2f} p99 {s.period_p99 * ms:.2f} "
            f"max {s.period_max * ms:.2f} ms, late p50 {s.lateness_p50 * ms:.2f} p99 {s.lateness_p99 * ms:.2f} "
            f"max {s.lateness_max * ms:.2f} ms, work p99 {s.work_p99 * ms:.3f} ms, "
            f"{s.overruns} overruns, {s.skipped} skipped")
