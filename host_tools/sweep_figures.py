"""The sweep page's figures (matplotlib, PNG at 200 dpi beside an SVG): success over roll x pitch
per height with the failures marked, tilt and |yaw error| against the 5 deg target, detection
latency against 5 ms. Grid sweeps get one cell per grid value; random sweeps are binned."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from host_tools.sweep_report import TARGET_DEG, TARGET_MS  # noqa: E402

DPI = 200
_MAX_GRID_VALUES = 13          # more distinct values than this: a random sweep, binned


def _axis(values: Sequence[float], lo: float, hi: float, bins: int) -> tuple[np.ndarray, list[str]]:
    """Cell index per value and the cells' labels: grid values as they are, else `bins` bins."""
    v = np.asarray(values, float)
    uniq = np.unique(v)
    if uniq.size <= _MAX_GRID_VALUES:
        return np.searchsorted(uniq, v), [f"{u:+g}" for u in uniq]
    edges = np.linspace(min(lo, v.min()), max(hi, v.max()), bins + 1)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, bins - 1)
    return idx, [f"{0.5 * (a + b):+.0f}" for a, b in zip(edges[:-1], edges[1:])]


def _heights(values: Sequence[float]) -> tuple[np.ndarray, list[str]]:
    v = np.asarray(values, float)
    uniq = np.unique(v)
    if uniq.size <= 4:
        return np.searchsorted(uniq, v), [f"{u:g} m" for u in uniq]
    edges = np.linspace(v.min(), v.max() + 1e-9, 4)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, 2)
    return idx, [f"{a:.2f}-{b:.2f} m" for a, b in zip(edges[:-1], edges[1:])]


def success_map(lines: Sequence[dict[str, Any]], path: Path) -> Path:
    hi, h_labels = _heights([x["height_m"] for x in lines])
    ri, r_labels = _axis([x["roll0_deg"] for x in lines], -60.0, 60.0, 8)
    pi, p_labels = _axis([x["pitch0_deg"] for x in lines], -45.0, 45.0, 6)
    ok = np.array([int(x["ok"]) for x in lines])
    fig, axes = plt.subplots(1, len(h_labels), figsize=(5.5 * len(h_labels), 4.2), squeeze=False,
                             constrained_layout=True)
    for h, ax in enumerate(axes[0]):
        n = np.zeros((len(p_labels), len(r_labels)))
        k = np.zeros_like(n)
        for j in np.flatnonzero(hi == h):
            n[pi[j], ri[j]] += 1
            k[pi[j], ri[j]] += ok[j]
        rate = np.where(n > 0, k / np.maximum(n, 1), np.nan)
        im = ax.imshow(rate, vmin=0.0, vmax=1.0, cmap="RdYlGn", origin="lower", aspect="auto")
        for (a, b), count in np.ndenumerate(n):
            if count:
                fails = int(count - k[a, b])
                color = "black" if not fails else ("white" if rate[a, b] < 0.35 else "darkred")
                ax.text(b, a, f"{int(k[a, b])}/{int(count)}" + ("\n\u2716 failed" if fails else ""), ha="center",
                        va="center", fontsize=7, color=color)
        ax.set_xticks(range(len(r_labels)), r_labels, fontsize=7)
        ax.set_yticks(range(len(p_labels)), p_labels, fontsize=7)
        ax.set_xlabel("initial roll (deg)")
        ax.set_ylabel("initial pitch (deg)")
        ax.set_title(f"height {h_labels[h]}: landed / dropped")
    fig.colorbar(im, ax=axes[0].tolist(), label="success rate")
    return _save(fig, path)


def _histogram(ax: Any, values: Sequence[float], target: float, label: str, unit: str) -> None:
    v = np.asarray([x for x in values if not math.isnan(x)], float)
    if v.size:
        top = max(float(v.max()), 1.5 * target)
        ax.hist(v, bins=np.linspace(0.0, top, 40), color="tab:blue", alpha=0.8)
        beyond = int(np.sum(v > target))
        ax.set_title(f"{label}: {beyond} of {v.size} beyond {target:g} {unit}")
    else:
        ax.set_title(f"{label}: not available (no drop measured it)")
    ax.axvline(target, color="tab:red", ls="--", label=f"target {target:g} {unit}")
    ax.set_xlabel(f"{label} ({unit})")
    ax.set_ylabel("drops")
    ax.legend(fontsize=8)


def outcome_histograms(lines: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    _histogram(a, [x["tilt_deg"] for x in lines], TARGET_DEG, "touch-down tilt", "deg")
    _histogram(b, [abs(x["yaw_error_deg"]) for x in lines], TARGET_DEG, "|yaw error| at touch-down", "deg")
    return _save(fig, path)


def latency_histogram(lines: Sequence[dict[str, Any]], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.8))
    _histogram(ax, [x["detection_latency_ms"] for x in lines], TARGET_MS, "touch-down detection latency", "ms")
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    if not fig.get_constrained_layout():
        fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    fig.savefig(path.with_suffix(".svg"))
    plt.close(fig)
    return path


def write_figures(lines: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    if not lines:
        return []
    return [success_map(lines, out_dir / "success_map.png"),
            outcome_histograms(lines, out_dir / "tilt_yaw.png"),
            latency_histogram(lines, out_dir / "detection_latency.png")]
