"""Figures of drop logs, like the paper's: body attitude against the plan, tail joints, length,
torques with their limits, phases shaded; several logs overlaid for comparison.

Matplotlib's object API with the Agg canvas (no pyplot): no global backend or figure state, so
the review runs headless and from any thread. Time axes are seconds from each log's release.
"""
from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from onboard import so3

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
    end = max((a["t"][-1] for a in flight.arrays.values() if isinstance(a.get("t"), np.ndarray) and a["t"].size),
              default=t0)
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


def _finish(fig: Figure, axes: Any, path: Path, xlabel: str = "time from release (s)") -> Path:
    axes[-1].set_xlabel(xlabel)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="best", fontsize="small")
    fig.savefig(path, dpi=110)
    return path


def euler_figure(flights: Sequence[Any], path: Path) -> Path:
    """Body [yaw, pitch, roll] (deg) over time, the plan's reference dashed."""
    fig, axes = _new(3, "Body attitude (intrinsic Z-Y-X), reference dashed")
    many = len(flights) > 1
    for n, f in enumerate(flights):
        imu, ctrl = f.channel("/imu"), f.channel("/control")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if imu.get("t") is not None and imu["t"].size:
            ypr = _ypr_deg(imu["quat_xyzw"])
            for i, name in enumerate(("yaw", "pitch", "roll")):
                axes[i].plot(imu["t"] - f.t0, ypr[:, i], ls=style, color=ANGLE_COLORS[i], lw=1.2,
                             label=f"{name} {_label(f, many)}".strip())
        if ctrl.get("t") is not None and ctrl["t"].size:
            ref = _ypr_deg(ctrl["q_ref_xyzw"])
            for i, name in enumerate(("yaw", "pitch", "roll")):
                axes[i].plot(ctrl["t"] - f.t0, ref[:, i], ls=(0, (4, 2)), color="k", lw=0.9,
                             label="reference" if n == 0 else None)
        for ax in axes:
            if n == 0:
                _shade_phases(ax, f)
            _mark_events(ax, f, style)
    for ax, name in zip(axes, ("yaw (deg)", "pitch (deg)", "roll (deg)")):
        ax.set_ylabel(name)
    return _finish(fig, axes, path)


def _tail_reference(f: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """Tail (pitch, yaw) reference at the control ticks: measured joints minus the law's joint error.

    The control record carries the tangent error dq_t = q_t - q_t,ref (entries 6, 7) computed from
    the tail state of the same tick, so this recovers the reference the tracker used.
    """
    ctrl, ts = f.channel("/control"), f.channel("/tail_state")
    if ctrl.get("t") is None or not ctrl["t"].size or ts.get("t") is None or not ts["t"].size:
        return None
    idx = np.clip(np.searchsorted(ts["t"], ctrl["t"], side="right") - 1, 0, ts["t"].size - 1)
    q = np.stack([ts["pitch_rad"][idx], ts["yaw_rad"][idx]], axis=1)
    return ctrl["t"], q - ctrl["tangent_error"][:, 6:8]


def tail_angles_figure(flights: Sequence[Any], path: Path) -> Path:
    fig, axes = _new(2, "Tail joints, reference dashed")
    many = len(flights) > 1
    for n, f in enumerate(flights):
        ts = f.channel("/tail_state")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if ts.get("t") is not None and ts["t"].size:
            for i, key in enumerate(("pitch_rad", "yaw_rad")):
                axes[i].plot(ts["t"] - f.t0, np.degrees(ts[key]), ls=style, color=ANGLE_COLORS[i], lw=1.2,
                             label=_label(f, many) or key.split("_")[0])
        ref = _tail_reference(f)
        if ref is not None:
            for i in range(2):
                axes[i].plot(ref[0] - f.t0, np.degrees(ref[1][:, i]), ls=(0, (4, 2)), color="k", lw=0.9,
                             label="reference" if n == 0 else None)
        for ax in axes:
            if n == 0:
                _shade_phases(ax, f)
            _mark_events(ax, f, style)
    axes[0].set_ylabel("tail pitch (deg)")
    axes[1].set_ylabel("tail yaw (deg)")
    return _finish(fig, axes, path)


def length_figure(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, axes = _new(1, "Tail length")
    many = len(flights) > 1
    for n, (f, s) in enumerate(zip(flights, summaries)):
        ts = f.channel("/tail_state")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if ts.get("t") is not None and ts["t"].size:
            axes[0].plot(ts["t"] - f.t0, ts["length_m"], ls=style, color="tab:purple", lw=1.4,
                         label=_label(f, many) or "length")
        if n == 0:
            _shade_phases(axes[0], f)
            landing = (s.get("length") or {}).get("landing_length_m")
            if landing is not None:
                axes[0].axhline(landing, color="k", ls=":", lw=0.9, label="landing length")
        _mark_events(axes[0], f, style)
    axes[0].set_ylabel("length (m)")
    return _finish(fig, axes, path)


def torque_figure(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, axes = _new(2, "Tail joint torques (output after saturation; feed-forward thin) with limits")
    many = len(flights) > 1
    for n, (f, s) in enumerate(zip(flights, summaries)):
        ctrl = f.channel("/control")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if ctrl.get("t") is not None and ctrl["t"].size:
            for i, name in enumerate(("pitch", "yaw")):
                x = ctrl["t"] - f.t0
                axes[i].plot(x, ctrl["tau_out"][:, i], ls=style, color=ANGLE_COLORS[i], lw=1.2,
                             label=_label(f, many) or f"tau_{name}")
                axes[i].plot(x, ctrl["tau_ref"][:, i], ls=style, color="0.4", lw=0.6,
                             label="feed-forward" if n == 0 else None)
        if n == 0:
            tq = s.get("torques") or {}
            for i, name in enumerate(("pitch", "yaw")):
                lim = (tq.get(name) or {}).get("limit_nm")
                if lim is not None:
                    for sign in (1, -1):
                        axes[i].axhline(sign * lim, color="red", ls="--", lw=0.9,
                                        label="limit" if sign == 1 else None)
        for ax in axes:
            if n == 0:
                _shade_phases(ax, f)
            _mark_events(ax, f, style)
    axes[0].set_ylabel("tau pitch (N m)")
    axes[1].set_ylabel("tau yaw (N m)")
    return _finish(fig, axes, path)


def error_figure(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, axes = _new(1, "Attitude error to the reference (tracking) and to the final target")
    many = len(flights) > 1
    for n, (f, s) in enumerate(zip(flights, summaries)):
        ctrl = f.channel("/control")
        style = LOG_STYLES[n % len(LOG_STYLES)]
        if ctrl.get("t") is not None and ctrl["t"].size:
            x = ctrl["t"] - f.t0
            tag = _label(f, many)
            axes[0].plot(x, np.degrees(ctrl["attitude_error_rad"]), ls=style, color="tab:red", lw=1.2,
                         label=f"tracking {tag}".strip())
            axes[0].plot(x, np.degrees(ctrl["target_error_rad"]), ls=style, color="tab:gray", lw=1.0,
                         label=f"to target {tag}".strip())
        if n == 0:
            _shade_phases(axes[0], f)
            tol = (s.get("tracking") or {}).get("retract_tolerance_deg")
            if tol is not None:
                axes[0].axhline(tol, color="k", ls=":", lw=0.9, label="retract tolerance")
        _mark_events(axes[0], f, style)
    axes[0].set_ylabel("error (deg)")
    axes[0].set_yscale("symlog", linthresh=1.0)
    return _finish(fig, axes, path)


FIGURES = ("euler.png", "tail_angles.png", "tail_length.png", "tail_torques.png", "attitude_error.png")


def write_figures(flights: Sequence[Any], summaries: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        euler_figure(flights, out_dir / FIGURES[0]),
        tail_angles_figure(flights, out_dir / FIGURES[1]),
        length_figure(flights, summaries, out_dir / FIGURES[2]),
        torque_figure(flights, summaries, out_dir / FIGURES[3]),
        error_figure(flights, summaries, out_dir / FIGURES[4]),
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
    from host_tools.review import format_summary

    figures = write_figures(flights, summaries, out_dir)
    page = write_html(figures, summaries, [format_summary(s) for s in summaries], out_dir / "report.html")
    return [*figures, page]
