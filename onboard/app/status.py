"""The daemon seen from outside: the status snapshot, systemd's STATUS= line, journal lines."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from typing import Any

from onboard.app.journal import PHASE_EVENT_EXTRA
from onboard.app.loop_stats import LoopSummary
from onboard.core.phases import ARMED_PHASES, Event, EventKind, FaultReason, Phase, State
from onboard.link.mavlink import LinkStatus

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
    log.log(level, "%s: %s -> %s %s", ev.kind.name, ev.phase_from.name, ev.phase_to.name, ev.detail,
            extra=PHASE_EVENT_EXTRA)


def summary_text(name: str, s: LoopSummary) -> str:
    ms = 1e3
    return (f"{name} {s.cycles} cycles, period p50 {s.period_p50 * ms:.2f} p99 {s.period_p99 * ms:.2f} "
            f"max {s.period_max * ms:.2f} ms, late p50 {s.lateness_p50 * ms:.2f} p99 {s.lateness_p99 * ms:.2f} "
            f"max {s.lateness_max * ms:.2f} ms, work p99 {s.work_p99 * ms:.3f} ms, "
            f"{s.overruns} overruns, {s.skipped} skipped")


def link_status(d: Any, now: float) -> LinkStatus:
    """The MAVLink link's view of this tick (onboard.link.mavlink.LinkStatus)."""
    est = d.estimator.estimate
    st = d.state
    failing = d.prearm_failing(now) if st.phase == Phase.IDLE else ()
    ages = [-math.inf if m.state is None else m.state.t for m in d.motors]
    return LinkStatus(
        phase=st.phase.name, phase_number=int(st.phase), armed=st.phase in ARMED_PHASES,
        fault=st.phase == Phase.FAULT, fault_detail=f"{st.fault.name}: {st.fault_detail}"
        if st.phase == Phase.FAULT else "", prearm_failures=failing, quat=est.quat, omega=est.omega,
        tail=(est.pitch, est.yaw, est.length), imu_ok=d.control_healthy,
        motors_ok=all(now - a <= d.phase_cfg.motor_reply_s for a in ages),
        logger_ok=d.logger_ok)


def daemon_status(d: Any, now: float) -> DaemonStatus:
    """The whole snapshot (app.daemon.Daemon.status)."""
    est = d.estimator.estimate
    st = d.state
    failing = d.prearm_failing(now) if st.phase == Phase.IDLE else ()
    counters = {k: v for k, v in vars(d.counters).items() if isinstance(v, int)}
    return DaemonStatus(
        t=now, phase=st.phase, fault=st.fault, fault_detail=st.fault_detail, plan_name=st.plan_name,
        library_plans=len(d.library.plans) if d.library else 0, failing_checks=failing,
        control_healthy=d.control_healthy, quat=est.quat, omega=est.omega,
        tail_pitch=est.pitch, tail_yaw=est.yaw, tail_length=est.length, imu_rate_hz=d.imu_rate,
        loops=dict(d.summaries), counters=counters)
