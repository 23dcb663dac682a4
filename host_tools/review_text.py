"""`tailright review`'s text: one log's summary (host_tools.review.summarise) for a terminal, with
no placeholder: a figure the log cannot give says "not available, because ..."."""
from __future__ import annotations

from typing import Any

from host_tools import flight_metrics

_NA = "not available, because "


def _fmt(x: Any, unit: str = "", nd: int = 3, why: str = "the log does not hold it") -> str:
    if x is None:
        return _NA + why
    if isinstance(x, float):
        return f"{x:.{nd}f}{unit}"
    return f"{x}{unit}"


def _fmt_att(a: dict[str, Any] | None, event: str) -> str:
    if not a:
        return f"{_NA}the log has no {event} (or no IMU sample before it)"
    if a.get("ypr_deg") is None:
        return f"{_NA}the IMU attitude logged at {event} is not a unit quaternion"
    y, p, r = a["ypr_deg"]
    return f"[yaw, pitch, roll] = [{y:.1f}, {p:.1f}, {r:.1f}] deg, tilt {a['tilt_deg']:.1f} deg (t={a['t_s']:.3f} s)"


def _plan_line(p: dict[str, Any]) -> str:
    no_meta = "the log has no metadata 'plan' (the daemon writes it at release)"
    tail = p.get("tail") or f"tail model {_NA}{no_meta}"
    return (f"plan {p['name'] or _NA + 'the release event names no plan'} ({tail}): start "
            f"{_fmt(p['distance_deg'], ' deg', 2, 'no control record was logged')} from the actual release attitude, "
            f"heading {_fmt(p['heading_deg'], ' deg', 1, no_meta)} [{p['source']}]")


def _timeline_lines(tl: dict[str, Any]) -> list[str]:
    lines = ["timeline (daemon clock, s):"]
    for key in ("armed", "release", "retract", "touchdown", "disarmed"):
        after = tl.get(f"{key}_after_release_s")
        extra = f"  (+{after:.3f} s after release)" if after is not None else ""
        lines.append(f"  {key:<10} {_fmt(tl.get(key + '_s'), why=f'the log has no {key} event')}{extra}")
    if tl.get("release_estimated_s") is not None:
        lines.append(f"  release dated by the detector at {tl['release_estimated_s']:.4f} s ({tl.get('release_detail')})")
    return lines


def _tracking_line(tr: dict[str, Any]) -> str:
    why = "no finite tracking error was logged"
    sat = tr.get("saturated_share")
    return (f"tracking: attitude error RMS {_fmt(tr['rms_deg'], ' deg', why=why)}, max {_fmt(tr['max_deg'], ' deg', why=why)}, "
            f"final {_fmt(tr.get('final_deg'), ' deg', why=why)}; to target at the end "
            f"{_fmt(tr.get('final_target_error_deg'), ' deg', why=why)} (retract at <= {tr.get('retract_tolerance_deg')} deg); "
            f"saturated {_fmt(100 * sat if sat is not None else None, ' %', 1, why)} of ticks")


def _latency_lines(lat: dict[str, Any]) -> list[str]:
    if not lat["available"]:
        return [f"touch-down detection latency: {_NA}{lat['reason']}"]
    no_td, no_rel = "no touch-down was detected", "no release was detected"
    lines = [f"touch-down detection: contact {_fmt(lat.get('first_contact_s'), ' s', 4, 'the ground truth has no contact')}, "
             f"detected {_fmt(lat.get('touchdown_detected_s'), ' s', 4, no_td)}, latency "
             f"{_fmt(lat.get('touchdown_latency_ms'), ' ms', 1, no_td)}; release detection latency "
             f"{_fmt(lat.get('release_detection_latency_ms'), ' ms', 1, no_rel)}, release dated "
             f"{_fmt(lat.get('release_estimate_error_ms'), ' ms', 1, 'no control record was logged')} off [{lat['source']}]"]
    if lat.get("error"):
        lines.append(f"  ground truth problem: {lat['error']}")
    return lines


def _device_line(d: dict[str, Any]) -> str:
    if not d["health_reports"]:
        return f"devices: {_NA}the log has no health reports"
    return (f"devices: IMU parse errors {d['imu_parse_errors']}, CAN errors {d['can_errors']}, bus-off "
            f"{'YES' if d['bus_off'] else 'no'}, log records dropped {d['log_dropped']}; IMU rate min "
            f"{_fmt(d['imu_rate_min_hz'], ' Hz', 1)}, gap max {_fmt(d.get('imu_gap_max_ms'), ' ms', 1, 'fewer than two IMU samples')}, "
            f"reply age max motor {_fmt(d['motor_reply_age_max_ms'], ' ms', 1)} / VESC "
            f"{_fmt(d['vesc_reply_age_max_ms'], ' ms', 1)}, motor temperature max {_fmt(d['motor_temp_max_c'], ' C', 1)}")


def format_summary(s: dict[str, Any]) -> str:
    """The review as text for a terminal (no placeholders: what is missing says why)."""
    lines = [f"== {s['file']}"]
    if not s["complete"]:
        lines.append(f"!! LOG INCOMPLETE: {s['incomplete_reason']} -- reviewing what was flushed")
    counts = ", ".join(f"{k.strip('/')} {v}" for k, v in s["message_counts"].items())
    lines.append(f"duration {s['duration_s']:.3f} s; messages: {counts}")
    lines += _timeline_lines(s["timeline"])
    o = s["orientation"]
    lines.append(f"orientation at release:    {_fmt_att(o['release'], 'release')}")
    lines.append(f"orientation at touch-down: {_fmt_att(o['touchdown'], 'touch-down')}")
    if s["plan"]:
        lines.append(_plan_line(s["plan"]))
    else:
        lines.append(f"plan: {_NA}the log has no release")
    if s["tracking"]:
        lines.append(_tracking_line(s["tracking"]))
    else:
        lines.append(f"tracking: {_NA}the plan was never tracked (no control records)")
    lines.append(flight_metrics.format_torques(s["torques"]))
    lines += flight_metrics.format_length(s["length"])
    lines += _latency_lines(s["touchdown_latency"])
    for name, lp in s["loops"].items():
        lines.append(f"loop {name}: lateness p50 {_fmt(lp['lateness_p50_ms'], ' ms')}, p99 {_fmt(lp['lateness_p99_ms'], ' ms')}, "
                     f"max {_fmt(lp['lateness_max_ms'], ' ms')}; overruns {lp['overruns']}, skipped {lp['skipped']} "
                     f"of {lp['cycles']} cycles")
    if not s["loops"]:
        lines.append(f"loops: {_NA}the log has no loop statistics")
    lines.append(_device_line(s["devices"]))
    for r in s["devices"]["arm_refused"]:
        lines.append(f"arm refused at {r['t_s']:.3f} s: {r['failing']}")
    for fl in s["faults"]:
        lines.append(f"FAULT at {fl['t_s']:.3f} s in {fl['phase_from']}: {fl['reason']} -- {fl['detail']}")
    if not s["faults"]:
        lines.append("faults: none")
    return "\n".join(lines)
