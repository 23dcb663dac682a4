"""Cost of one control tick's pure core on this machine: tracking law and limiter chain, phase step.

Each figure is the median / 99th percentile of individually timed calls; the anchor is the
500 Hz control period (2 ms) the whole tick must fit in, with the drivers and CAN I/O.
A Pi 3B+ runs this kind of Python about 8-10x slower than a current x86 core.
"""
from __future__ import annotations

import math

import numpy as np

from host_tools.bench import Figure, format_row, per_call_us
from onboard.common import so3
from onboard.control.tracker import PlanTracker
from onboard.core.safety import TailSafety
from onboard.core.phases import Health, Inputs, PhaseConfig, Phase, State, step
from onboard.drivers.transmission import Differential
from onboard.plans.records import TAIL_DIMS, Plan

PERIOD_US = 2000.0


def _plan(tail: str, n: int = 200) -> Plan:
    rng = np.random.default_rng(0)
    dims = TAIL_DIMS[tail]
    nq = 3 if tail == "3dof" else 2
    t = np.linspace(0.0, 0.4, n + 1)
    xs = np.zeros((n + 1, dims.nx))
    xs[:, 3:7] = so3.quat_normalize(so3.quat_from_ypr(0.1 * t, 0.4 - t, 0.5 - t))
    xs[:, 7:7 + nq] = rng.normal(0.0, 0.3, (n + 1, nq))
    xs[:, 7 + nq:] = rng.normal(0.0, 0.5, (n + 1, 6 + nq))
    if tail == "3dof":
        xs[:, 9] = 0.4
    return Plan(name=tail, tail=tail, init_quat=xs[0, 3:7], height=1.85, t=t, xs=xs,
                us=rng.normal(0.0, 1.0, (n, dims.nu)), K=rng.normal(0.0, 1.0, (n, dims.nu, dims.ndx)),
                length=np.full(n + 1, 0.4), retract_start=0.3, touchdown_time=0.61)




def tracker_tick_us(tail: str) -> tuple[float, float]:
    plan = _plan(tail)
    tr = PlanTracker(plan, heading=0.3)
    safety = TailSafety((9.0, 9.0), (-math.pi, math.pi), (-math.pi, math.pi), -0.5, 9.0,
                        Differential([[0.5, 0.5], [0.5, -0.5]]))
    nq = tr.nq
    x = tr.reference_state(0.1)
    # plain floats, as the daemon's estimator hands them over (numpy scalars cost ~2x here)
    q = tuple(so3.quat_mul(x[3:7], so3.quat_exp(np.array([0.01, -0.02, 0.03]))).tolist())
    om, qt, dqt = tuple(x[10 + nq:13 + nq].tolist()), tuple(x[7:7 + nq].tolist()), tuple(x[13 + nq:].tolist())
    s = [0.0]

    def tick() -> None:
        s[0] = (s[0] + 0.002) % 0.4
        out = tr.update(s[0], q, om, qt, dqt)
        safety.tracking(qt[0], qt[1], 0.4, out.tau_pitch, out.tau_yaw, out.length_rate)
    return per_call_us(tick)


def phase_step_us() -> tuple[float, float]:
    cfg = PhaseConfig()
    state = State(phase=Phase.FLIGHT, since=0.0, t_release=0.0, touchdown_time=0.61, plan_name="p", plan_tail="2dof")
    h = Health(imu_last_t=0.1, imu_rate_hz=500.0, motor_last_reply_t=(0.1, 0.1), motor_temp_c=(30.0, 30.0),
               vesc_last_reply_t=0.1, library_valid=True, logger_running=True, tail_pitch=0.0, tail_yaw=0.0,
               tail_length=0.49)
    inputs = Inputs(t=0.1, health=h, attitude_error=math.radians(20.0))
    return per_call_us(lambda: step(state, inputs, cfg))


def run() -> list[Figure]:
    figures = []
    for tail in ("2dof", "3dof"):
        med, p99 = tracker_tick_us(tail)
        figures.append(Figure(f"tracker update + limiter chain {tail} median", med, "us", "500 Hz period", PERIOD_US))
        figures.append(Figure(f"tracker update + limiter chain {tail} p99", p99, "us", "500 Hz period", PERIOD_US))
    med, p99 = phase_step_us()
    figures.append(Figure("phases.step (flight, healthy) median", med, "us", "500 Hz period", PERIOD_US))
    figures.append(Figure("phases.step (flight, healthy) p99", p99, "us", "500 Hz period", PERIOD_US))
    return figures


if __name__ == "__main__":
    for f in run():
        print(format_row(f))
