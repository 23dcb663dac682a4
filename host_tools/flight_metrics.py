"""The figures of a flight that the drop summary and `tailright review` both print: peak tail
torques (commanded and motor-reported) and the tail length (landing length reached or not), one
definition each, computed from the log, with one text for each.

Definitions (all from the log, on the daemon's clock):
  * tracked window: from the first to the last CONTROL record (the ticks the plan was tracked);
  * commanded joint torque: CONTROL tau_out (after the safety chain); reported joint torque: the
    motors' reported torques (TAIL_STATE motor_torque_nm, raw motor frame) through the
    differential (tau_joint = G^-T tau_motor); peaks: max |.| over the tracked window;
  * landing length: metadata "limits" landing_length_m (robot.tail.landing_length); reached:
    the first TAIL_STATE sample after the RETRACT event at or below it plus length_tolerance_m;
    length at an event: the last TAIL_STATE sample at or before it.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

AXES = ("pitch", "yaw")


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def index_at(t: np.ndarray, when: float) -> int | None:
    """Index of the last sample at or before `when` (None if none)."""
    if t.size == 0:
        return None
    i = int(np.searchsorted(t, when, side="right")) - 1
    return i if i >= 0 else None


def _peak(values: np.ndarray) -> float | None:
    v = np.abs(values)
    return _r(float(np.nanmax(v))) if v.size and np.isfinite(v).any() else None


def tracked_window(f: Any) -> tuple[float, float] | None:
    ctrl = f.channel("/control")
    return (float(ctrl["t"][0]), float(ctrl["t"][-1])) if ctrl["t"].size else None


def reported_joint_torques(f: Any, differential: Any) -> tuple[np.ndarray, np.ndarray]:
    """(t, (n, 2) joint torques pitch, yaw) from the motors' reported torques."""
    ts = f.channel("/tail_state")
    mt = ts.get("motor_torque_nm", np.empty((0, 2)))
    if not ts["t"].size:
        return ts["t"], np.empty((0, 2))
    joint = np.array([differential.joint_torques(a, b) for a, b in mt], dtype=float).reshape(-1, 2)
    return ts["t"], joint


def torque_peaks(f: Any, limits: Any, differential: Any) -> dict[str, Any] | None:
    """Peak commanded and reported torques per joint (and per motor) over the tracked window."""
    window = tracked_window(f)
    if window is None:
        return None
    ctrl, cmd, ts = f.channel("/control"), f.channel("/commands"), f.channel("/tail_state")

    def inside(t: np.ndarray) -> np.ndarray:
        return (t >= window[0]) & (t <= window[1])
    t_rep, rep = reported_joint_torques(f, differential)
    rep = rep[inside(t_rep)]
    out: dict[str, Any] = {"limits_source": limits.source, "window_s": [_r(window[0]), _r(window[1])]}
    for i, axis in enumerate(AXES):
        lim = limits.torque_limit[i]
        peak = _peak(ctrl["tau_out"][:, i])
        out[axis] = {"peak_nm": peak, "reported_peak_nm": _peak(rep[:, i]) if rep.size else None, "limit_nm": lim,
                     "share": _r(peak / lim, 3) if peak is not None else None}
    ff = cmd.get("motor_torque_ff_nm", np.empty((0, 2)))[inside(cmd["t"])] if cmd["t"].size else np.empty((0, 2))
    mt = ts.get("motor_torque_nm", np.empty((0, 2)))[inside(ts["t"])] if ts["t"].size else np.empty((0, 2))
    peak = _peak(ff)
    out["motor"] = {"peak_nm": peak, "reported_peak_nm": _peak(mt), "limit_nm": limits.motor_torque_limit,
                    "share": _r(peak / limits.motor_torque_limit, 3) if peak is not None else None}
    return out


def _events(f: Any) -> tuple[Any, Any, Any]:
    rel = f.release
    after = rel.t if rel else math.inf
    return rel, f.first_event("retract", after=after), f.first_event("touchdown", after=after)


def length_metrics(f: Any, limits: Any) -> dict[str, Any] | None:
    """The tail length at release, retraction start and touch-down, and the retraction to the landing length."""
    ts = f.channel("/tail_state")
    t = ts.get("t", np.empty(0))
    if not t.size:
        return None
    L = ts["length_m"]
    rel, ret, td = _events(f)

    def length_at(e: Any) -> float | None:
        i = index_at(t, e.t) if e else None
        return _r(float(L[i]), 4) if i is not None else None

    out: dict[str, Any] = {"at_release_m": length_at(rel), "at_retract_m": length_at(ret),
                           "at_touchdown_m": length_at(td), "min_m": _r(float(np.nanmin(L)), 4),
                           "landing_length_m": _r(limits.landing_length, 4), "tolerance_m": limits.length_tolerance,
                           "retract_speed_limit_m_s": limits.retract_speed, "retract_event": ret is not None,
                           "touchdown_event": td is not None}
    if ret is None:
        out["landing_length_before_touchdown"] = False
        return out
    i0 = index_at(t, ret.t) or 0
    seg = slice(i0, int(np.searchsorted(t, td.t if td else t[-1], side="right")))
    reached = np.nonzero(L[seg] <= limits.landing_length + limits.length_tolerance)[0]
    rate = -ts["length_rate_m_s"][seg]
    out["retract_speed_peak_m_s"] = _r(float(np.nanmax(rate)), 3) if np.isfinite(rate).any() else None
    if reached.size:
        j = i0 + int(reached[0])
        dt = t[j] - t[i0]
        out["landing_length_reached_s"] = _r(float(t[j]))
        out["retract_duration_s"] = _r(float(dt))
        out["retract_speed_mean_m_s"] = _r(float((L[i0] - L[j]) / dt), 3) if dt > 0 else None
        out["landing_length_before_touchdown"] = bool(td is None or t[j] <= td.t)
    else:
        out["landing_length_before_touchdown"] = False
    return out


def _nm(x: float | None) -> str:
    return "not available" if x is None else f"{x:.2f}"


def format_torques(tq: dict[str, Any] | None) -> str:
    """The peak torque line of both summaries."""
    if not tq:
        return "peak tail torques: not available, because the plan was never tracked (no control records)"
    parts = []
    for k in (*AXES, "motor"):
        d = tq.get(k) or {}
        share = f" ({100 * d['share']:.0f} %)" if d.get("share") is not None else ""
        parts.append(f"{k} commanded {_nm(d.get('peak_nm'))} / reported {_nm(d.get('reported_peak_nm'))} "
                     f"of {d['limit_nm']:.1f} N m{share}")
    return f"peak tail torques while tracked: {', '.join(parts)} [limits: {tq['limits_source']}]"


def _q(x: float | None, unit: str, why: str, nd: int = 3) -> str:
    return f"{x:.{nd}f} {unit}" if x is not None else f"not available, because {why}"


def format_length(ln: dict[str, Any] | None) -> list[str]:
    """The tail length lines of both summaries."""
    if not ln:
        return ["tail length: not available, because the log has no tail state"]
    land = f"{ln['landing_length_m']:.4f} m (+{ln['tolerance_m']:.3f} m)"
    lines = [f"tail length: {_q(ln['at_release_m'], 'm', 'the log has no release')} at release, "
             f"{_q(ln['at_retract_m'], 'm', 'the log has no retraction start')} at retraction start, "
             f"{_q(ln['at_touchdown_m'], 'm', 'the log has no touch-down')} at touch-down; landing length {land}"]
    peak = _q(ln.get("retract_speed_peak_m_s"), "m/s", "no length rate was logged")
    if not ln["retract_event"]:
        lines.append("retraction: not available, because the log has no RETRACT event")
    elif ln.get("landing_length_reached_s") is None:
        lines.append(f"retraction: peak {peak} (limit {ln['retract_speed_limit_m_s']} m/s); landing length reached: "
                     f"NO (shortest {ln['min_m']:.3f} m), so its mean speed and duration are not available")
    else:
        before = "yes" if ln["landing_length_before_touchdown"] else "NO (after touch-down)"
        mean = _q(ln.get("retract_speed_mean_m_s"), "m/s", "it was already there at the retraction start")
        lines.append(f"retraction: mean {mean}, peak {peak} (limit {ln['retract_speed_limit_m_s']} m/s), "
                     f"{ln['retract_duration_s']:.3f} s to the landing length; reached before touch-down: {before}")
    return lines
