"""`tailright review`: what happened in a drop, from its MCAP log.

Reads a log written by onboard.records.logger and summarises the flight: phase
timeline, orientation at release and touch-down, the plan flown and how far the actual start was
from it, tracking error, tail torques against their limits, tail length and retraction speed,
touch-down detection latency against the harness's ground truth, loop timing, device errors and
faults. `-o DIR` also writes the figures (host_tools.review_figures) and an HTML page.

A file that is not a complete tailright log is an error (exit status 1): not MCAP at all, an MCAP
another program wrote (its header's library is not "tailright"), or a log without its footer
(cut off by a crash or still being written). `--partial` reviews a cut-off tailright log anyway,
everything flushed before the cut, and the summary says it is incomplete. `--recover OUT.mcap`
writes what a cut log holds into a complete MCAP file (host_tools.log_recover) and reviews it.

Contracts this module reads (written by others):
  * MCAP metadata "plan" (the daemon, at release): name, tail, distance_rad, heading_rad,
    touchdown_time_s -- the selection as the daemon made it (onboard.plans.index.Selection).
    Without it the plan name comes from the release event's detail and the distance is
    estimated from the first tracked tick.
  * MCAP metadata "limits" (the daemon, at arming; onboard.records.metadata.limits_metadata).
    Without it: the repo's config, and the summary says so.
  * Ground truth of a simulated drop, GROUND_TRUTH_KEYS, as MCAP metadata named "sim" or as a
    JSON object in a file `sim_ground_truth.json` beside the log (the harness writes one of the
    two). Times are integers in ns on the daemon's clock (the harness's virtual clock). The file
    may also hold the true body attitude (TRUTH_ATTITUDE_KEY), drawn over the estimate.
Times in the summary are the records' t_ns (the daemon's clock), not the log times (UTC).
The torque and length figures are host_tools.flight_metrics' (the drop summary prints the same).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from mcap.records import Header
from mcap.stream_reader import StreamReader

from host_tools import flight_metrics
from host_tools.review_text import format_summary
from onboard.common import so3
from onboard.common.regular_file import open_regular
from onboard.config import load_onboard
from onboard.drivers.transmission import Differential
from onboard.records.logger import read_log
from onboard.records.metadata import LIMITS_METADATA, limits_metadata

GROUND_TRUTH_METADATA = "sim"
GROUND_TRUTH_FILE = "sim_ground_truth.json"
# first_contact_t_ns: first contact of any part of the robot with the ground; release_t_ns: the
# instant the rig let go. Both required for the latencies they give; others are reported as is.
GROUND_TRUTH_KEYS = ("release_t_ns", "first_contact_t_ns")
TRUTH_ATTITUDE_KEY = "attitude"   # in the file: {"t_ns": [...], "quat_xyzw": [[x, y, z, w], ...]}, the true body attitude


# -- the log as arrays --------------------------------------------------------------------------

@dataclass(frozen=True)
class PhaseEvent:
    t: float          # s, daemon clock
    event: str
    phase: str        # the phase after the event
    phase_from: str
    fault: str
    detail: str


@dataclass
class Flight:
    """One log's channels as arrays (times in s on the daemon clock); NaN where a value was null."""

    path: Path
    complete: bool
    error: str
    metadata: dict[str, dict[str, str]]
    counts: dict[str, int]
    events: list[PhaseEvent]
    arrays: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    loop_records: list[dict[str, Any]] = field(default_factory=list)  # /loop_stats, as logged
    ground_truth: dict[str, Any] = field(default_factory=dict)
    truth_attitude: tuple[np.ndarray, np.ndarray] | None = None   # (t s, (n, 4) quat xyzw) of a simulation

    def channel(self, topic: str) -> dict[str, np.ndarray]:
        """Arrays of a topic ("t" plus its fields); a topic not in the log has an empty "t" only."""
        return self.arrays.get(topic, {"t": np.empty(0)})

    def first_event(self, name: str, after: float = -math.inf) -> PhaseEvent | None:
        return next((e for e in self.events if e.event == name and e.t >= after), None)

    @property
    def release(self) -> PhaseEvent | None:
        return self.first_event("release")

    @property
    def t0(self) -> float:
        """Time origin of plots: the release, else the first record."""
        rel = self.release
        if rel is not None:
            return rel.t
        starts = [a["t"][0] for a in self.arrays.values() if a["t"].size]
        return min(starts) if starts else 0.0


def _numeric(values: list[Any]) -> np.ndarray:
    def clean(v: Any) -> Any:
        if isinstance(v, list):
            return [clean(x) for x in v]
        return math.nan if v is None or isinstance(v, (str, bool)) else v
    rows = [clean(v) for v in values]
    try:
        return np.asarray(rows, dtype=float)
    except (ValueError, TypeError):
        # Ragged or mixed: a malformed message. Pad every row to the widest with NaN, so one bad
        # message costs its own values only.
        width = max((len(r) for r in rows if isinstance(r, list)), default=1)
        out = np.full((len(rows), width), math.nan)
        for i, r in enumerate(rows):
            r = r if isinstance(r, list) else [r]
            try:
                vals = np.asarray(r[:width], dtype=float)
            except (ValueError, TypeError):
                continue
            if vals.ndim == 1:
                out[i, :vals.size] = vals
        return out


_ARRAY_FIELDS = {
    "/imu": ("quat_xyzw", "gyro_rad_s", "acc_m_s2"),
    "/tail_state": ("pitch_rad", "yaw_rad", "length_m", "pitch_rate_rad_s", "yaw_rate_rad_s", "length_rate_m_s",
                    "motor_torque_nm"),
    "/commands": ("motor_torque_ff_nm", "length_rate_cmd_m_s"),
    "/control": ("plan_time_s", "q_ref_xyzw", "tangent_error", "n_tangent", "tau_ref", "tau_out",
                 "attitude_error_rad", "target_error_rad", "saturated"),
    "/health": ("imu_rate_hz", "imu_age_s", "motor_reply_age_s", "vesc_reply_age_s", "bus_off",
                "motor_temp_c", "imu_parse_errors", "can_errors", "log_dropped"),
}


def _arrays(msgs: list[dict[str, Any]], names: Sequence[str]) -> dict[str, np.ndarray]:
    msgs = [m for m in msgs if isinstance(m.get("t_ns"), int)]
    out = {"t": np.asarray([m["t_ns"] for m in msgs], dtype=float) * 1e-9}
    for name in names:
        out[name] = _numeric([m.get(name) for m in msgs])
    return out


def _events(msgs: list[dict[str, Any]]) -> list[PhaseEvent]:
    out = []
    for m in msgs:
        if not isinstance(m.get("t_ns"), int):
            continue
        out.append(PhaseEvent(m["t_ns"] * 1e-9, str(m.get("event", "")), str(m.get("phase", "")),
                              str(m.get("phase_from", "")), str(m.get("fault", "")), str(m.get("detail", ""))))
    return out


def load_ground_truth(path: Path, metadata: dict[str, dict[str, str]]) -> dict[str, Any]:
    """The harness's ground truth: metadata "sim", else sim_ground_truth.json beside the log."""
    raw: dict[str, Any] = dict(metadata.get(GROUND_TRUTH_METADATA, {}))
    source = f"metadata {GROUND_TRUTH_METADATA!r}"
    side = path.parent / GROUND_TRUTH_FILE
    if not raw and side.is_file():
        try:
            raw = json.loads(side.read_text())
            source = str(side)
        except (OSError, ValueError) as exc:
            return {"source": str(side), "error": f"{side}: not a JSON object ({exc})"}
        if not isinstance(raw, dict):
            return {"source": str(side), "error": f"{side}: not a JSON object"}
    if not raw:
        return {}
    out: dict[str, Any] = {"source": source}
    for key, value in raw.items():
        if key == TRUTH_ATTITUDE_KEY:
            continue
        if key.endswith("_t_ns"):
            try:
                out[key] = int(value)
            except (TypeError, ValueError):
                out.setdefault("error", f"{source}: {key}={value!r} is not an integer ns time")
        else:
            out[key] = value
    return out


def load_flight(path: str | Path) -> Flight:
    """Read one log (complete or cut off) into arrays."""
    path = Path(path)
    log = read_log(path)
    arrays = {topic: _arrays(log.messages.get(topic, []), names) for topic, names in _ARRAY_FIELDS.items()}
    loops = [m for m in log.messages.get("/loop_stats", []) if isinstance(m.get("t_ns"), int)]
    flight = Flight(path=path, complete=log.complete, error=log.error, metadata=log.metadata,
                    counts={t: len(v) for t, v in log.messages.items()},
                    events=_events(log.messages.get("/phase", [])), arrays=arrays, loop_records=loops)
    flight.ground_truth = load_ground_truth(path, log.metadata)
    flight.truth_attitude = load_truth_attitude(path)
    return flight


def load_truth_attitude(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The simulation's true body attitude from sim_ground_truth.json beside the log, if any."""
    side = path.parent / GROUND_TRUTH_FILE
    try:
        att = json.loads(side.read_text()).get(TRUTH_ATTITUDE_KEY) if side.is_file() else None
        t = np.asarray(att["t_ns"], dtype=float) * 1e-9
        q = np.asarray(att["quat_xyzw"], dtype=float).reshape(-1, 4)
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    return (t, q) if t.size and t.size == q.shape[0] else None


# -- limits -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReviewLimits:
    torque_limit: tuple[float, float]
    motor_torque_limit: float
    retract_speed: float
    landing_length: float
    length_tolerance: float
    retract_tolerance_deg: float
    source: str


def review_limits(metadata: dict[str, dict[str, str]]) -> ReviewLimits:
    """The limits the flight ran under: metadata "limits" if logged, else the repo's config."""
    cfg = load_onboard()
    base = {k: float(v) for k, v in limits_metadata(cfg).items()}
    logged = metadata.get(LIMITS_METADATA, {})
    used = {}
    for key in base:
        try:
            used[key] = float(logged[key])
        except (KeyError, TypeError, ValueError):
            used[key] = base[key]
    source = "repo config (firmware_cfg): the log has no metadata 'limits'"
    if logged:
        source = "log metadata 'limits'" + ("" if set(logged) >= set(base) else " + repo config")
    return ReviewLimits((used["torque_limit_pitch_nm"], used["torque_limit_yaw_nm"]), used["motor_torque_limit_nm"],
                        used["retract_speed_m_s"], used["landing_length_m"], used["length_tolerance_m"],
                        used["retract_tolerance_deg"], source)


def differential() -> Differential:
    """The tail's differential (motor <-> joint torques) of the repo's config."""
    cfg = load_onboard()
    return Differential.from_config(cfg.differential, cfg.tail_motors)


# -- summary ------------------------------------------------------------------------------------

def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def attitude(q: np.ndarray) -> dict[str, Any]:
    """[yaw, pitch, roll] (deg, intrinsic Z-Y-X) and tilt (deg, body z from world z) of a quat xyzw."""
    q = np.asarray(q, dtype=float)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 0.5:
        return {"ypr_deg": None, "tilt_deg": None}
    q = q / np.linalg.norm(q)
    ypr = np.degrees(so3.quat_to_ypr(q))
    tilt = math.degrees(math.acos(float(np.clip(1.0 - 2.0 * (q[0] ** 2 + q[1] ** 2), -1.0, 1.0))))
    return {"ypr_deg": [round(float(a), 2) for a in ypr], "tilt_deg": round(tilt, 2)}


def _attitude_at(f: Flight, when: float | None) -> dict[str, Any] | None:
    if when is None:
        return None
    imu = f.channel("/imu")
    i = flight_metrics.index_at(imu.get("t", np.empty(0)), when)
    if i is None:
        return None
    return {"t_s": _r(float(imu["t"][i])), **attitude(imu["quat_xyzw"][i])}


def _timeline(f: Flight) -> dict[str, Any]:
    rel = f.release
    t_rel = rel.t if rel else None
    names = {"armed": "armed", "release": "release", "retract": "retract", "touchdown": "touchdown",
             "disarmed": "disarmed"}
    out: dict[str, Any] = {}
    for key, ev in names.items():
        e = f.first_event(ev, after=t_rel if (t_rel is not None and key != "armed") else -math.inf)
        out[f"{key}_s"] = _r(e.t) if e else None
        if t_rel is not None and e is not None and key in ("retract", "touchdown"):
            out[f"{key}_after_release_s"] = _r(e.t - t_rel)
    if rel is not None:
        ctrl = f.channel("/control")
        if ctrl["t"].size:
            # The tracker's clock: t - plan_time is the release time the detector dated.
            out["release_estimated_s"] = _r(float(ctrl["t"][0] - ctrl["plan_time_s"][0]), 4)
        out["release_detail"] = rel.detail
    td = f.first_event("touchdown", after=t_rel if t_rel is not None else -math.inf)
    out["touchdown_detail"] = td.detail if td else None
    out["events"] = [{"t_s": _r(e.t), "event": e.event, "phase": e.phase, "detail": e.detail} for e in f.events]
    return out


def _plan(f: Flight) -> dict[str, Any] | None:
    rel = f.release
    meta = f.metadata.get("plan")
    if meta:
        def num(key: str) -> float | None:
            try:
                return float(meta[key])
            except (KeyError, TypeError, ValueError):
                return None
        d, h = num("distance_rad"), num("heading_rad")
        return {"name": meta.get("name"), "tail": meta.get("tail"), "source": "log metadata 'plan'",
                "distance_deg": _r(math.degrees(d), 2) if d is not None else None,
                "heading_deg": _r(math.degrees(h), 2) if h is not None else None,
                "touchdown_time_s": num("touchdown_time_s")}
    if rel is None:
        return None
    m = re.search(r"plan (\S+)", rel.detail)
    out: dict[str, Any] = {"name": m.group(1) if m else None, "tail": None, "distance_deg": None,
                           "heading_deg": None, "source": "release event detail"}
    ctrl = f.channel("/control")
    if ctrl["t"].size:
        out["distance_deg"] = _r(math.degrees(ctrl["attitude_error_rad"][0]), 2)
        out["source"] += "; distance estimated: attitude error at the first tracked tick " \
                         f"({1e3 * ctrl['plan_time_s'][0]:.0f} ms after release)"
    return out


def _tracking(f: Flight, limits: ReviewLimits) -> dict[str, Any] | None:
    ctrl = f.channel("/control")
    if not ctrl["t"].size:
        return None
    err = np.degrees(ctrl["attitude_error_rad"])
    ok = np.isfinite(err)
    if not ok.any():
        return {"samples": int(err.size), "rms_deg": None, "max_deg": None}
    e = err[ok]
    target = np.degrees(ctrl["target_error_rad"])
    return {"samples": int(e.size), "rms_deg": _r(float(np.sqrt(np.mean(e * e))), 3),
            "max_deg": _r(float(e.max()), 3), "final_deg": _r(float(e[-1]), 3),
            "final_target_error_deg": _r(float(target[np.isfinite(target)][-1]) if np.isfinite(target).any() else None, 3),
            "retract_tolerance_deg": limits.retract_tolerance_deg,
            "saturated_share": _r(float(np.nanmean(ctrl["saturated"])), 4)}


def _latency(f: Flight) -> dict[str, Any]:
    gt = f.ground_truth
    if not gt:
        return {"available": False, "reason": f"no ground truth (metadata {GROUND_TRUTH_METADATA!r} or "
                                              f"{GROUND_TRUTH_FILE} beside the log)"}
    out: dict[str, Any] = {"available": True, "source": gt.get("source")}
    if "error" in gt:
        out["error"] = gt["error"]
    rel = f.release
    if "first_contact_t_ns" in gt:
        contact = gt["first_contact_t_ns"] * 1e-9
        out["first_contact_s"] = _r(contact, 4)
        td = f.first_event("touchdown", after=rel.t if rel else -math.inf)
        out["touchdown_detected_s"] = _r(td.t, 4) if td else None
        out["touchdown_latency_ms"] = _r(1e3 * (td.t - contact), 2) if td else None
    if "release_t_ns" in gt:
        true_rel = gt["release_t_ns"] * 1e-9
        out["true_release_s"] = _r(true_rel, 4)
        out["release_detection_latency_ms"] = _r(1e3 * (rel.t - true_rel), 2) if rel else None
        ctrl = f.channel("/control")
        if ctrl["t"].size:
            est = float(ctrl["t"][0] - ctrl["plan_time_s"][0])
            out["release_estimate_error_ms"] = _r(1e3 * (est - true_rel), 2)
    out["other"] = {k: v for k, v in gt.items() if k not in (*GROUND_TRUTH_KEYS, "source", "error")}
    return out


def _loops(f: Flight) -> dict[str, Any]:
    records = f.loop_records
    out: dict[str, Any] = {}
    for name in dict.fromkeys(r.get("loop") for r in records):
        rs = [r for r in records if r.get("loop") == name]

        def vals(key: str) -> np.ndarray:
            return _numeric([r.get(key) for r in rs])
        last = rs[-1]
        # Each record holds its recent window's percentiles and lifetime maxima: report the median
        # window's p50, the worst window's p99 and the lifetime max.
        out[str(name)] = {"reports": len(rs), "cycles": last.get("cycles"),
                          "lateness_p50_ms": _r(1e3 * float(np.nanmedian(vals("lateness_p50_s"))), 3),
                          "lateness_p99_ms": _r(1e3 * float(np.nanmax(vals("lateness_p99_s"))), 3),
                          "lateness_max_ms": _r(1e3 * float(np.nanmax(vals("lateness_max_s"))), 3),
                          "work_p99_ms": _r(1e3 * float(np.nanmax(vals("work_p99_s"))), 3),
                          "overruns": last.get("overruns"), "skipped": last.get("skipped")}
    return out


def _devices(f: Flight) -> dict[str, Any]:
    h = f.channel("/health")
    out: dict[str, Any] = {"health_reports": int(h["t"].size)}
    if out["health_reports"]:
        def last(key: str) -> int | None:
            v = h[key]
            return int(v[-1]) if np.isfinite(v[-1]) else None

        def peak(key: str, scale: float = 1.0) -> float | None:
            v = h[key]
            return _r(scale * float(np.nanmax(v)), 2) if np.isfinite(v).any() else None
        out.update(imu_parse_errors=last("imu_parse_errors"), can_errors=last("can_errors"),
                   log_dropped=last("log_dropped"), bus_off=bool(np.nansum(h["bus_off"]) > 0),
                   imu_rate_min_hz=_r(float(np.nanmin(h["imu_rate_hz"])), 1),
                   imu_age_max_ms=peak("imu_age_s", 1e3), motor_reply_age_max_ms=peak("motor_reply_age_s", 1e3),
                   vesc_reply_age_max_ms=peak("vesc_reply_age_s", 1e3), motor_temp_max_c=peak("motor_temp_c"))
    imu_t = f.channel("/imu").get("t", np.empty(0))
    if imu_t.size > 1:
        out["imu_gap_max_ms"] = _r(1e3 * float(np.diff(imu_t).max()), 2)
    out["arm_refused"] = [{"t_s": _r(e.t), "failing": e.detail} for e in f.events if e.event == "arm_refused"]
    return out


def summarise(f: Flight, limits: ReviewLimits | None = None) -> dict[str, Any]:
    """One log's review as a JSON-ready dict (keys: see SUMMARY_KEYS)."""
    limits = review_limits(f.metadata) if limits is None else limits
    rel = f.release
    td = f.first_event("touchdown", after=rel.t if rel else -math.inf) if rel else None
    times = [a["t"] for a in f.arrays.values() if a["t"].size]
    return {
        "file": str(f.path),
        "complete": f.complete,
        "incomplete_reason": None if f.complete else f.error,
        "duration_s": _r(max(t[-1] for t in times) - min(t[0] for t in times)) if times else 0.0,
        "message_counts": f.counts,
        "timeline": _timeline(f),
        "orientation": {"release": _attitude_at(f, rel.t if rel else None),
                        "touchdown": _attitude_at(f, td.t if td else None)},
        "plan": _plan(f),
        "tracking": _tracking(f, limits),
        "torques": flight_metrics.torque_peaks(f, limits, differential()),
        "length": flight_metrics.length_metrics(f, limits),
        "touchdown_latency": _latency(f),
        "loops": _loops(f),
        "devices": _devices(f),
        "faults": [{"t_s": _r(e.t), "reason": e.fault, "phase_from": e.phase_from, "detail": e.detail}
                   for e in f.events if e.event == "fault"],
    }


SUMMARY_KEYS = ("file", "complete", "incomplete_reason", "duration_s", "message_counts", "timeline",
                "orientation", "plan", "tracking", "torques", "length", "touchdown_latency", "loops",
                "devices", "faults")


# -- command ------------------------------------------------------------------------------------

LOG_WRITER = "tailright"     # the MCAP header's library field in every log onboard.records writes


def log_writer(path: str | Path) -> str | None:
    """The MCAP header's library field, or None if the file does not start with an MCAP header."""
    with open_log(path) as f:       # OSError: the caller says the file cannot be read
        try:
            record = next(iter(StreamReader(f, skip_magic=False, validate_crcs=True).records), None)
        except Exception:  # noqa: BLE001 - not MCAP: the mcap library raises its own types
            return None
    return record.library if isinstance(record, Header) else None


def open_log(path: str | Path) -> Any:
    return os.fdopen(open_regular(path), "rb")


def log_problem(path: str | Path) -> str:
    """Why `path` is not a log to review ("" if it is)."""
    writer = log_writer(path)
    if writer is None:
        return f"{path}: not an MCAP log (no MCAP header; allowed: a log written by tailrightd)"
    if writer != LOG_WRITER:
        return f"{path}: an MCAP file written by {writer or 'an unnamed writer'!r}, not a tailright log"
    return ""


def review(paths: Sequence[str | Path], out_dir: str | Path | None = None, partial: bool = False) -> dict[str, Any]:
    """Review logs; with out_dir, write the figures and the HTML page there. One JSON-ready dict.
    A file that is not a complete tailright log is an error (partial=True: a cut-off one is reviewed)."""
    flights, logs, errors = [], [], []
    for p in paths:
        try:
            problem = log_problem(p)
            f = load_flight(p) if not problem else None
        except OSError as exc:
            errors.append(f"{p}: cannot read the log ({exc.strerror or exc})")
            continue
        if f is None or (not f.complete and not partial):
            errors.append(problem or f"{f.error} (--partial reviews what was flushed before the cut)")
            continue
        flights.append(f)
        logs.append(summarise(f))
    result: dict[str, Any] = {"logs": logs, "errors": errors, "figures": []}
    if out_dir is not None and flights:
        # matplotlib only when figures are asked for: `tailright` imports this module at start-up
        from host_tools.review_figures import write_report

        result["figures"] = [str(p) for p in write_report(flights, logs, Path(out_dir))]
    return result


def _review_sweeps(args: argparse.Namespace) -> int:
    from host_tools.sweep_report import TableError, review_sweeps

    try:
        st, page = review_sweeps([Path(p) for p in args.logs], args.output)
    except (OSError, TableError) as exc:
        print(f"tailright review: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"sweep": st.as_dict(), "page": str(page)}, allow_nan=False))
    else:
        print("\n".join(st.lines()))
        print(f"wrote {page}")
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.output is not None and Path(args.output).exists() and not Path(args.output).is_dir():
        print(f"tailright review: -o {args.output}: exists and is not a directory (allowed: a directory, "
              "created if missing)", file=sys.stderr)
        return 2
    logs = list(args.logs)
    if args.recover is not None:
        from host_tools.log_recover import RecoverError, recover
        if len(logs) != 1:
            print("tailright review: --recover takes one log (allowed: one LOG.mcap)", file=sys.stderr)
            return 2
        try:
            done = recover(logs[0], args.recover)
        except RecoverError as exc:
            print(f"tailright review: {exc}", file=sys.stderr)
            return 1
        print(f"recovered {done.messages} messages of {done.source} into {done.output}"
              + ("" if done.complete_source else f" (the source ended: {done.reason})"), file=sys.stderr)
        logs = [str(done.output)]
    from host_tools.sweep_report import is_sweep_dir

    if all(is_sweep_dir(p) for p in logs):
        return _review_sweeps(args)
    result = review(logs, args.output, args.partial)
    if args.json:
        print(json.dumps(result, indent=None, allow_nan=False))
    else:
        for s in result["logs"]:
            print(format_summary(s))
            print()
        for path in result["figures"]:
            print(f"wrote {path}")
    for e in result["errors"]:
        print(f"error: {e}", file=sys.stderr)
    return 1 if result["errors"] else 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `tailright review LOG.mcap [LOG.mcap ...] [-o DIR] [--json]`."""
    p = subparsers.add_parser("review", help="summarise drop logs (MCAP), figures and an HTML report with -o",
                              description=__doc__.splitlines()[0])
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="logs to review (several: overlaid in the figures); "
                   "or sweep directories (their sweep.csv pooled: statistics, figures and index.html)")
    p.add_argument("-o", "--output", metavar="DIR", help="write the figures (PNG) and report.html here")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--partial", action="store_true",
                   help="also review a log cut off by a crash (what was flushed before the cut)")
    p.add_argument("--recover", metavar="OUT.mcap", default=None,
                   help="copy what a crash-cut log holds into a new, complete MCAP file (readable by any "
                        "MCAP reader) and review that")
    p.set_defaults(func=_run)
    return p
