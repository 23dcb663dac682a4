"""Figures of drop logs, like the paper's: body attitude against the plan, tail joints, length,
torques with their limits, phases shaded; several logs overlaid for comparison.

Matplotlib's object API with the Agg canvas (no pyplot): no global backend or figure state, so
the review runs headless and from any thread. Time axes are seconds from each log's release.
"""
from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from host_tools.flight_metrics import reported_joint_torques
from host_tools.review import differential, format_summary
from onboard.common import so3
from onboard.config import DEFAULT_CONFIG_DIR

PHASE_COLORS = {"armed": "#dddddd", "flight": "#cfe3ff", "retract": "#ffe2b8", "stance": "#d7f2d0",
                "fault": "#ffc9c9"}
LOG_STYLES = ("-", "--", "-.", ":")
ANGLE_COLORS = ("tab:blue", "tab:orange", "tab:green")


def _new(rows: int, title: str) -> tuple[Figure, Any]:
    fig = Figure(figsize=(8.0, 2.1 * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title)
    return fig, axes


def _shade_phases(ax: Any, flight: Any) -> None:
    """Shade each phase interval of the first log (release at t = 0)."""
    t0 = flight.t0
    events = flight.events
    end = max((a["t"][-1] for a in flight.arrays.values() if a["t"].size), default=t0)
    for k, e in enumerate(events):
        stop = events[k + 1].t if k + 1 < len(events) else end
        color = PHASE_COLORS.get(e.phase)
        if color and stop > e.t:
            ax.axvspan(e.t - t0, stop - t0, color=color, alpha=0.6, lw=0, zorder=0)


def _mark_events(ax: Any, flight: Any, style: str) -> None:
    for e in flight.events:
        if e.event in ("release", "retract", "touchdown", "fault"):
            ax.axvline(e.t - flight.t0, color="k" if e.event != "fault" else "red", ls=style, lw=0.7, alpha=0.7)


def _label(flight: Any, many: bool) -> str:
    return f"{flight.path.parent.name}/{flight.path.name}" if many else ""


def _ypr_deg(q: np.ndarray) -> np.ndarray:
    ok = np.all(np.isfinite(q), axis=-1) & (np.linalg.norm(np.nan_to_num(q), axis=-1) > 0.5)
    out = np.full(q.shape[:-1] + (3,), math.nan)
    if ok.any():
        ypr = so3.quat_to_ypr(so3.quat_normalize(q[ok]))
        out[ok] = np.degrees(np.unwrap(ypr, axis=0))
    return out


DPI = 200   # print resolution


def _finish(fig: Figure, axes: Any, path: Path, xlabel: str = "time from release (s)") -> Path:
    axes[-1].set_xlabel(xlabel)
    fig.legend(handles=[Patch(color=c, alpha=0.6, label=p) for p, c in PHASE_COLORS.items()],
               loc="outside lower center", ncols=len(PHASE_COLORS), fontsize="small", frameon=False)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="best", fontsize="small")
    fig.savefig(path, dpi=DPI)
    return path


def _decorate(axes: Any, f: Any, n: int, style: str) -> None:
    for ax in axes:
        if n == 0:
            _shade_phases(ax, f)
        _mark_events(ax, f, style)


_REF = {"ls": (0, (4, 2)), "color": "k", "lw": 0.9}


def plan_reference(f: Any) -> dict[str, Any] | None:
    """The plan's reference at each control tick: the measured state of that tick minus the law's
    tangent error dx = x (-) x_ref, whose layout is (dp, dtheta, dq_t, ddp, domega, ddq_t) with
    nq = 2 (pitch, yaw) or 3 (+ length) tail coordinates (n_tangent 16 or 18). The tail state of
    the tick has the tick's t_ns; the body rate is the IMU sample the tick used."""
    ctrl, ts, imu = f.channel("/control"), f.channel("/tail_state"), f.channel("/imu")
    if not ctrl["t"].size or not ts["t"].size:
        return None
    n = int(np.nanmax(ctrl["n_tangent"]))
    nq = (n - 12) // 2
    if nq not in (2, 3):
        return None
    e, t = ctrl["tangent_error"], ctrl["t"]
    i = np.clip(np.searchsorted(ts["t"], t, side="right") - 1, 0, ts["t"].size - 1)
    out: dict[str, Any] = {"t": t, "nq": nq}
    for k, key in enumerate(("pitch_rad", "yaw_rad", "length_m")[:nq]):
        out[key] = ts[key][i] - e[:, 6 + k]
    for k, key in enumerate(("pitch_rate_rad_s", "yaw_rate_rad_s", "length_rate_m_s")[:nq]):
        out[key] = ts[key][i] - e[:, 12 + nq + k]
    if imu["t"].size:
        j = np.clip(np.searchsorted(imu["t"], t, side="right") - 1, 0, imu["t"].size - 1)
        out["gyro_rad_s"] = imu["gyro_rad_s"][j] - e[:, 9 + nq:12 + nq]
    return out


def euler_figure(flights: Sequence[Any], path: Path) -> Path:
    """Body [yaw, pitch, roll] (deg): the estimate, the plan's reference dashed, a simulation's
    true attitude dotted."""
    fig, axes = _new(3, "Body attitude (intrinsic Z-Y-X): estimate, plan reference (dashed), sim truth (dotted)")
    many = len(flights) > 1
    for n, f in enumerate(flights):
        imu, ctrl = f.channel("/imu"), f.channel("/control")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if imu["t"].size:
            ypr = _ypr_deg(imu["quat_xyzw"])
            for i, name in enumerate(("yaw", "pitch", "roll")):
                axes[i].plot(imu["t"] - f.t0, ypr[:, i], ls=style, color=ANGLE_COLORS[i], lw=1.2,
                             label=f"{name} estimate {_label(f, many)}".strip())
        if ctrl["t"].size:
            ref = _ypr_deg(ctrl["q_ref_xyzw"])
            for i in range(3):
                axes[i].plot(ctrl["t"] - f.t0, ref[:, i], **_REF, label="plan reference" if n == 0 else None)
        if f.truth_attitude is not None:
            t, q = f.truth_attitude
            end = max((a["t"][-1] for a in f.arrays.values() if a["t"].size), default=math.inf)
            keep = t <= end                  # the harness may run on after the log ends
            t, truth = t[keep], _ypr_deg(q[keep])
            for i in range(3):
                axes[i].plot(t - f.t0, truth[:, i], ls=":", color="crimson", lw=1.6, zorder=4,
                             label="sim truth" if n == 0 else None)
        _decorate(axes, f, n, style)
    for ax, name in zip(axes, ("yaw (deg)", "pitch (deg)", "roll (deg)")):
        ax.set_ylabel(name)
    return _finish(fig, axes, path)


def body_rate_figure(flights: Sequence[Any], path: Path) -> Path:
    fig, axes = _new(3, "Body rate (body frame): estimate vs the plan's reference (dashed)")
    many = len(flights) > 1
    for n, f in enumerate(flights):
        imu, ref = f.channel("/imu"), plan_reference(f)
        style = LOG_STYLES[n % len(LOG_STYLES)]
        for i, name in enumerate("xyz"):
            if imu["t"].size:
                axes[i].plot(imu["t"] - f.t0, np.degrees(imu["gyro_rad_s"][:, i]), ls=style, color=ANGLE_COLORS[i],
                             lw=1.0, label=f"omega_{name} {_label(f, many)}".strip())
            if ref is not None and "gyro_rad_s" in ref:
                axes[i].plot(ref["t"] - f.t0, np.degrees(ref["gyro_rad_s"][:, i]), **_REF,
                             label="plan reference" if n == 0 else None)
        _decorate(axes, f, n, style)
    for ax, name in zip(axes, "xyz"):
        ax.set_ylabel(f"omega_{name} (deg/s)")
    return _finish(fig, axes, path)


def tail_angles_figure(flights: Sequence[Any], path: Path) -> Path:
    fig, axes = _new(4, "Tail joints and rates, the plan's reference dashed")
    many = len(flights) > 1
    keys = ("pitch_rad", "yaw_rad", "pitch_rate_rad_s", "yaw_rate_rad_s")
    for n, f in enumerate(flights):
        ts, ref = f.channel("/tail_state"), plan_reference(f)
        style = LOG_STYLES[n % len(LOG_STYLES)]
        for i, key in enumerate(keys):
            if ts["t"].size:
                axes[i].plot(ts["t"] - f.t0, np.degrees(ts[key]), ls=style, color=ANGLE_COLORS[i % 2], lw=1.1,
                             label=_label(f, many) or "measured")
            if ref is not None:
                axes[i].plot(ref["t"] - f.t0, np.degrees(ref[key]), **_REF, label="plan reference" if n == 0 else None)
        _decorate(axes, f, n, style)
    for ax, name in zip(axes, ("pitch (deg)", "yaw (deg)", "pitch rate (deg/s)", "yaw rate (deg/s)")):
        ax.set_ylabel(name)
    return _finish(fig, axes, path)


def length_figure(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], path: Path) -> Path:
    """Length and length rate: measured, the 3-DoF plan's reference, the commanded rate, the landing length."""
    fig, axes = _new(2, "Tail length and rate: measured, plan reference (dashed, 3-DoF plans), commanded rate")
    many = len(flights) > 1
    for n, (f, s) in enumerate(zip(flights, summaries)):
        ts, cmd, ref = f.channel("/tail_state"), f.channel("/commands"), plan_reference(f)
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if ts["t"].size:
            axes[0].plot(ts["t"] - f.t0, ts["length_m"], ls=style, color="tab:purple", lw=1.4,
                         label=_label(f, many) or "measured")
            axes[1].plot(ts["t"] - f.t0, ts["length_rate_m_s"], ls=style, color="tab:purple", lw=1.1,
                         label=_label(f, many) or "measured")
        if cmd["t"].size:
            axes[1].plot(cmd["t"] - f.t0, cmd["length_rate_cmd_m_s"], ls=style, color="tab:green", lw=0.8,
                         label="commanded" if n == 0 else None)
        if ref is not None and ref["nq"] == 3:
            axes[0].plot(ref["t"] - f.t0, ref["length_m"], **_REF, label="plan reference" if n == 0 else None)
            axes[1].plot(ref["t"] - f.t0, ref["length_rate_m_s"], **_REF, label="plan reference" if n == 0 else None)
        elif n == 0 and ref is not None:
            axes[0].text(0.01, 0.55, "2-DoF plan: the length is not planned (it retracts at RETRACT)",
                         transform=axes[0].transAxes, fontsize="small",
                         bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
        if n == 0:
            landing = (s.get("length") or {}).get("landing_length_m")
            if landing is not None:
                axes[0].axhline(landing, color="k", ls=":", lw=0.9, label="landing length")
        _decorate(axes, f, n, style)
    axes[0].set_ylabel("length (m)")
    axes[1].set_ylabel("length rate (m/s)")
    return _finish(fig, axes, path)


def torque_figure(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, axes = _new(2, "Tail joint torques: commanded (after saturation), feed-forward (thin), motor-reported (dotted)")
    many = len(flights) > 1
    diff = differential()
    for n, (f, s) in enumerate(zip(flights, summaries)):
        ctrl = f.channel("/control")
        t_rep, rep = reported_joint_torques(f, diff)
        style = LOG_STYLES[n % len(LOG_STYLES)]
        for i, name in enumerate(("pitch", "yaw")):
            if ctrl["t"].size:
                x = ctrl["t"] - f.t0
                axes[i].plot(x, ctrl["tau_out"][:, i], ls=style, color=ANGLE_COLORS[i], lw=1.2,
                             label=f"commanded {_label(f, many)}".strip())
                axes[i].plot(x, ctrl["tau_ref"][:, i], ls=style, color="0.4", lw=0.6,
                             label="feed-forward" if n == 0 else None)
            if rep.size:
                axes[i].plot(t_rep - f.t0, rep[:, i], ls=":", color="tab:purple", lw=1.3,
                             label="reported by the motors" if n == 0 else None)
        if n == 0:
            tq = s.get("torques") or {}
            for i, name in enumerate(("pitch", "yaw")):
                lim = (tq.get(name) or {}).get("limit_nm")
                if lim is not None:
                    for sign in (1, -1):
                        axes[i].axhline(sign * lim, color="red", ls="--", lw=0.9, label="limit" if sign == 1 else None)
        _decorate(axes, f, n, style)
    axes[0].set_ylabel("tau pitch (N m)")
    axes[1].set_ylabel("tau yaw (N m)")
    return _finish(fig, axes, path)


def error_figure(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, axes = _new(1, "Attitude error to the reference (tracking) and to the final target")
    many = len(flights) > 1
    for n, (f, s) in enumerate(zip(flights, summaries)):
        ctrl = f.channel("/control")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if ctrl["t"].size:
            x = ctrl["t"] - f.t0
            tag = _label(f, many)
            axes[0].plot(x, np.degrees(ctrl["attitude_error_rad"]), ls=style, color="tab:red", lw=1.2,
                         label=f"tracking {tag}".strip())
            axes[0].plot(x, np.degrees(ctrl["target_error_rad"]), ls=style, color="tab:gray", lw=1.0,
                         label=f"to target {tag}".strip())
        if n == 0:
            tol = (s.get("tracking") or {}).get("retract_tolerance_deg")
            if tol is not None:
                axes[0].axhline(tol, color="k", ls=":", lw=0.9, label="retract tolerance")
        _decorate(axes, f, n, style)
    axes[0].set_ylabel("error (deg)")
    axes[0].set_yscale("symlog", linthresh=1.0)
    axes[0].set_ylim(bottom=0.0)
    return _finish(fig, axes, path)


FIGURES = ("euler.png", "body_rate.png", "tail_angles.png", "tail_length.png", "tail_torques.png",
           "attitude_error.png")


def write_figures(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        euler_figure(flights, out_dir / FIGURES[0]),
        body_rate_figure(flights, out_dir / FIGURES[1]),
        tail_angles_figure(flights, out_dir / FIGURES[2]),
        length_figure(flights, summaries, out_dir / FIGURES[3]),
        torque_figure(flights, summaries, out_dir / FIGURES[4]),
        error_figure(flights, summaries, out_dir / FIGURES[5]),
    ]


def write_html(figures: Sequence[Path], summaries: Sequence[dict[str, Any]], text: Sequence[str], path: Path) -> Path:
    """One self-contained page: each log's summary text, then the figures embedded as PNG data."""
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>tailright review</title>",
             "<style>body{font-family:sans-serif;max-width:1000px;margin:auto} pre{background:#f4f4f4;"
             "padding:8px;white-space:pre-wrap} .bad{color:#b00;font-weight:bold} img{max-width:100%}</style>",
             "</head><body><h1>tailright review</h1>"]
    for s, t in zip(summaries, text):
        parts.append(f"<h2>{html.escape(s['file'])}</h2>")
        if not s["complete"]:
            parts.append(f"<p class='bad'>Log incomplete: {html.escape(str(s['incomplete_reason']))}</p>")
        parts.append(f"<pre>{html.escape(t)}</pre>")
    for fig in figures:
        data = base64.b64encode(fig.read_bytes()).decode("ascii")
        parts.append(f"<h3>{html.escape(fig.stem.replace('_', ' '))}</h3>"
                     f"<img alt='{html.escape(fig.name)}' src='data:image/png;base64,{data}'>")
    parts.append("</body></html>")
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


def write_report(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """All figures and report.html in out_dir; returns the paths written (the page last)."""
    figures = write_figures(flights, summaries, out_dir)
    page = write_html(figures, summaries, [format_summary(s) for s in summaries], out_dir / "report.html")
    return [*figures, page]


# -- Foxglove layout -------------------------------------------------------------------------
# firmware_cfg/foxglove/tailright_layout.json is generated by foxglove_layout(); a test keeps the
# file and the generator in step. It holds no robot numbers: the limit lines come from the log
# itself (the session's metadata "limits", which the logger also publishes as the one /limits
# message at the session's start, since a Foxglove panel cannot read MCAP metadata). Euler angles
# need a conversion Foxglove's message paths cannot do on a [x, y, z, w] array, so the layout
# carries small user scripts (TypeScript) whose outputs the plots use. Each script keeps its types
# on the marked lines only, so the test can run the same code in node against review's conversions.

_TS_HELPERS = """const DEG = 180 / Math.PI;
function num(v: number | null): number {
  return typeof v === "number" ? v : NaN; // JSON null: a NaN the daemon logged
}
function ypr(q: number[]) {
  const [x, y, z, w] = q.map(num);
  const yaw = Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
  const pitch = Math.asin(Math.max(-1, Math.min(1, 2 * (w * y - z * x))));
  const roll = Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y));
  const tilt = Math.acos(Math.max(-1, Math.min(1, 1 - 2 * (x * x + y * y))));
  return { yaw_deg: yaw * DEG, pitch_deg: pitch * DEG, roll_deg: roll * DEG, tilt_deg: tilt * DEG };
}
let limits: any = {}; // the session's /limits message (metadata "limits"), once it has been seen
"""
# The only TypeScript in the scripts, and its JavaScript: user_script_as_js() applies these.
_TS_TO_JS = (("function num(v: number | null): number {", "function num(v) {"),
             ("function ypr(q: number[]) {", "function ypr(q) {"),
             ("let limits: any = {}; // the session's /limits message (metadata \"limits\"), once it has been seen",
              "let limits = {};"),
             ("  const m = event.message as any;", "  const m = event.message;"))
LIMITS_TOPIC = "/limits"


def _script(name: str, topic: str, out: str, out_type: str, body: str) -> dict[str, str]:
    source = (f'import {{ Input }} from "./types";\n'
              f'export const inputs = ["{topic}", "{LIMITS_TOPIC}"];\n'
              f'export const output = "/studio_script/{out}";\n'
              f"type Out = {out_type};\n"
              f"{_TS_HELPERS}"
              f'export default function script(event: Input<"{topic}"> | Input<"{LIMITS_TOPIC}">): Out | undefined {{\n'
              f"  const m = event.message as any;\n"
              f'  if (event.topic === "{LIMITS_TOPIC}") {{\n'
              f"    limits = m;\n"
              f"    return undefined;\n"
              f"  }}\n"
              f"{body}"
              f"}}\n")
    return {"name": name, "sourceCode": source}


def user_script_as_js(source: str) -> str:
    """A layout user script as plain JavaScript (for node), defining inputs, output and script."""
    lines = []
    for line in source.splitlines():
        if line.startswith(("import ", "type Out = ")):
            continue
        if line.startswith("export default function script("):
            line = "function script(event) {"
        line = line.replace("export const ", "const ")
        for ts, js in _TS_TO_JS:
            line = js if line == ts else line
        lines.append(line)
    return "\n".join(lines) + "\n"


def _user_scripts() -> dict[str, dict[str, str]]:
    num = "number"
    return {
        "tailright-body-euler": _script(
            "body attitude (deg)", "/imu", "body_euler",
            f"{{ yaw_deg: {num}; pitch_deg: {num}; roll_deg: {num}; tilt_deg: {num} }}",
            "  return ypr(m.quat_xyzw);\n"),
        "tailright-reference": _script(
            "plan reference, errors (deg) and torque limits", "/control", "reference",
            f"{{ yaw_deg: {num}; pitch_deg: {num}; roll_deg: {num}; tilt_deg: {num}; attitude_error_deg: {num}; "
            f"target_error_deg: {num}; tau_pitch_nm: {num}; tau_yaw_nm: {num}; tau_pitch_limit_nm: {num}; "
            f"tau_yaw_limit_nm: {num}; retract_tolerance_deg: {num} }}",
            "  return { ...ypr(m.q_ref_xyzw), attitude_error_deg: num(m.attitude_error_rad) * DEG,\n"
            "           target_error_deg: num(m.target_error_rad) * DEG, tau_pitch_nm: num(m.tau_out[0]),\n"
            "           tau_yaw_nm: num(m.tau_out[1]), tau_pitch_limit_nm: num(limits.torque_limit_pitch_nm),\n"
            "           tau_yaw_limit_nm: num(limits.torque_limit_yaw_nm),\n"
            "           retract_tolerance_deg: num(limits.retract_tolerance_deg) };\n"),
        "tailright-tail": _script(
            "tail joints (deg) and length", "/tail_state", "tail",
            f"{{ pitch_deg: {num}; yaw_deg: {num}; length_m: {num}; landing_length_m: {num} }}",
            "  return { pitch_deg: num(m.pitch_rad) * DEG, yaw_deg: num(m.yaw_rad) * DEG, length_m: num(m.length_m),\n"
            "           landing_length_m: num(limits.landing_length_m) };\n"),
    }


def _path(value: str, label: str, color: str | None = None) -> dict[str, Any]:
    p: dict[str, Any] = {"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label}
    if color:
        p["color"] = color
    return p


def _plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
    return {"title": title, "paths": paths, "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
            "legendDisplay": "floating", "showPlotValuesInLegend": False, "isSynced": True, "xAxisVal": "timestamp",
            "sidebarDimension": 240}


def foxglove_layout() -> dict[str, Any]:
    """The Foxglove layout (JSON-ready) for tailright logs; every limit comes from the log."""
    body, ref, tl = "/studio_script/body_euler", "/studio_script/reference", "/studio_script/tail"
    colors = dict(zip(("yaw", "pitch", "roll"), ("#1f77b4", "#ff7f0e", "#2ca02c")))
    config = {
        "Plot!attitude": _plot("Body [yaw, pitch, roll] (deg) vs the plan's reference (ref)", [
            *[_path(f"{body}.{a}_deg", a, colors[a]) for a in ("yaw", "pitch", "roll")],
            *[_path(f"{ref}.{a}_deg", f"{a} ref") for a in ("yaw", "pitch", "roll")]]),
        "Plot!tail": _plot("Tail pitch and yaw (deg)", [_path(f"{tl}.pitch_deg", "pitch"), _path(f"{tl}.yaw_deg", "yaw")]),
        "Plot!length": _plot("Tail length (m)", [_path(f"{tl}.length_m", "length"),
                                                 _path(f"{tl}.landing_length_m", "landing length")]),
        "Plot!torques": _plot("Tail torques (N m) with limits", [
            _path(f"{ref}.tau_pitch_nm", "tau pitch"), _path(f"{ref}.tau_yaw_nm", "tau yaw"),
            _path(f"{ref}.tau_pitch_limit_nm", "pitch limit"), _path(f"{ref}.tau_yaw_limit_nm", "yaw limit"),
            _path("/tail_state.motor_torque_nm[0]", "motor A measured"),
            _path("/tail_state.motor_torque_nm[1]", "motor B measured")]),
        "Plot!errors": _plot("Attitude error (deg): tracking and to target", [
            _path(f"{ref}.attitude_error_deg", "tracking"), _path(f"{ref}.target_error_deg", "to target"),
            _path(f"{ref}.retract_tolerance_deg", "retract tolerance")]),
        "3D!robot": {"followTf": "body", "followMode": "follow-position",
                     "cameraState": {"distance": 1.6, "perspective": True, "phi": 65, "thetaOffset": 135,
                                     "target": [0, 0, 0], "targetOffset": [0, 0, 0],
                                     "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.01, "far": 100},
                     "scene": {}, "transforms": {}, "layers": {},
                     "topics": {"/robot_description": {"visible": True}, "/tf": {"visible": True}}},
        "Log!log": {"topicToRender": "/log", "minLogLevel": 1, "searchTerms": [], "nameFilter": {}},
        "StateTransitions!phase": {"title": "Phase", "isSynced": True, "paths": [
            {"value": "/phase.phase", "timestampMethod": "receiveTime", "label": "phase"},
            {"value": "/commands.tail_mode", "timestampMethod": "receiveTime", "label": "tail mode"},
            {"value": "/commands.length_mode", "timestampMethod": "receiveTime", "label": "length mode"}]},
        "RawMessages!health": {"topicPath": "/health", "diffEnabled": False, "autoExpandMode": "auto"},
    }
    layout = {
        "direction": "column", "splitPercentage": 75,
        "first": {
            "direction": "column", "splitPercentage": 50,
            "first": {"direction": "row", "splitPercentage": 60, "first": "Plot!attitude", "second": "Plot!tail"},
            "second": {"direction": "row", "splitPercentage": 40, "first": "Plot!torques",
                       "second": {"direction": "row", "splitPercentage": 50, "first": "Plot!length",
                                  "second": "Plot!errors"}},
        },
        "second": {"direction": "row", "splitPercentage": 30, "first": "3D!robot",
                   "second": {"direction": "row", "splitPercentage": 40, "first": "StateTransitions!phase",
                              "second": {"direction": "row", "splitPercentage": 50, "first": "Log!log",
                                         "second": "RawMessages!health"}}},
    }
    return {"configById": config, "globalVariables": {}, "userNodes": _user_scripts(),
            "linkedGlobalVariables": [], "playbackConfig": {"speed": 1.0}, "layout": layout}


def write_foxglove_layout(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(foxglove_layout(), indent=2) + "\n", encoding="utf-8")
    return path


if __name__ == "__main__":  # regenerate the committed layout: python -m host_tools.review_figures

    print(write_foxglove_layout(Path(DEFAULT_CONFIG_DIR) / "foxglove" / "tailright_layout.json"))
