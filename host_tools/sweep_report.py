"""Sweep results to look at: one table file, the protocol's statistics, figures and a page.

Every drop of a sweep is one row of `sweep.csv` in the sweep's directory (its draws, outcome,
cause and the path of its log, relative to the table); figures and `index.html` are made from
that table alone, so `tailright review SWEEP_DIR [SWEEP_DIR ...]` rebuilds them for one sweep or
several pooled (the protocol's 360-drop grid sweep is four base seeds).

The statistics follow the sweep protocol: success with its 95 % Wilson interval, failures by
cause (the first that applies: invalid, not released, fault, false event, tilt, yaw, not
standing), tilt p50/p95, |yaw error| p95, detection latency p50/p95/p99 and the share within 5 ms.
"""
from __future__ import annotations

import csv
import html
import math
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

TABLE = "sweep.csv"
PAGE = "index.html"
TARGET_DEG = 5.0
TARGET_MS = 5.0
CAUSES = ("invalid", "not released", "fault", "false event", "tilt", "yaw", "not standing")
COLUMNS = ("name", "ok", "cause", "height_m", "yaw0_deg", "pitch0_deg", "roll0_deg", "tail_mass_scale",
           "inertia_scale", "seed", "latency_samples", "tilt_deg", "yaw_error_deg", "detection_latency_ms",
           "stands_after_1s", "plan_error_deg", "reachable", "misses", "error", "log")


def cause(row: dict[str, Any]) -> str:
    """The protocol's cause of a failed drop ("" for a success), from a sweep row."""
    if row["ok"]:
        return ""
    misses = " ".join(row.get("misses") or [])
    if row.get("error"):
        return "invalid"
    if "not released" in misses or row.get("tilt_deg") is None:
        return "not released"
    if "faults:" in misses:
        return "fault"
    if "false release/touch-down" in misses:
        return "false event"
    if row["tilt_deg"] > TARGET_DEG:
        return "tilt"
    ypr = row.get("error_ypr_deg")
    if ypr and abs(ypr[0]) > TARGET_DEG:
        return "yaw"
    return "not standing"


def table_row(row: dict[str, Any], table_dir: Path) -> dict[str, Any]:
    """A sweep row (host_tools.sweep._row_dict) as a table line; the log path relative to the table."""
    ypr0 = row["init_ypr_deg"]
    err = row.get("error_ypr_deg")
    log = row.get("log")
    return {"name": row["name"], "ok": int(bool(row["ok"])), "cause": cause(row), "height_m": row["height_m"],
            "yaw0_deg": ypr0[0], "pitch0_deg": ypr0[1], "roll0_deg": ypr0[2],
            "tail_mass_scale": row["tail_mass_scale"], "inertia_scale": row["inertia_scale"], "seed": row["seed"],
            "latency_samples": row["latency_samples"], "tilt_deg": row.get("tilt_deg"),
            "yaw_error_deg": None if not err else err[0], "detection_latency_ms": row.get("detection_latency_ms"),
            "stands_after_1s": row.get("stands_after_1s"), "plan_error_deg": row.get("plan_error_deg"),
            "reachable": int(bool(row.get("reachable", True))), "misses": "; ".join(row.get("misses") or []),
            "error": row.get("error", ""), "log": os.path.relpath(log, table_dir) if log else ""}


def write_table(rows: Iterable[dict[str, Any]], out_dir: Path) -> Path:
    """sweep.csv in out_dir: one line per drop (empty cell: not available)."""
    path = Path(out_dir) / TABLE
    lines = [table_row(r, Path(out_dir)) for r in rows]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        w.writeheader()
        for line in lines:
            w.writerow({k: "" if line[k] is None else line[k] for k in COLUMNS})
    return path


_NUMERIC = {"height_m", "yaw0_deg", "pitch0_deg", "roll0_deg", "tail_mass_scale", "inertia_scale", "tilt_deg",
            "yaw_error_deg", "detection_latency_ms", "plan_error_deg"}
_INT = {"ok", "seed", "latency_samples", "reachable"}


class TableError(ValueError):
    """A sweep table that cannot be read (the message names the file, line and column)."""


def read_table(path: Path) -> list[dict[str, Any]]:
    """The lines of a sweep.csv, numbers parsed (NaN where empty), `log` made absolute."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        missing = set(COLUMNS) - set(reader.fieldnames or ())
        if missing:
            raise TableError(f"{path}: not a sweep table: columns {sorted(missing)} are missing")
        return [_parse_line(line, path, i) for i, line in enumerate(reader, start=2)]


def _parse_line(line: dict[str, str], path: Path, lineno: int) -> dict[str, Any]:
    out: dict[str, Any] = dict(line)
    for key in _NUMERIC | _INT:
        text = line[key]
        try:
            out[key] = (int(text) if key in _INT else float(text)) if text != "" else math.nan
        except ValueError:
            raise TableError(f"{path}, line {lineno}: column {key} = {text!r} is not a number") from None
    out["log"] = str((path.parent / line["log"]).resolve()) if line["log"] else ""
    return out


# -- statistics ---------------------------------------------------------------------------------

def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of k successes in n (as fractions; (nan, nan) for n = 0)."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


@dataclass(frozen=True)
class SweepStats:
    drops: int
    ok: int
    interval: tuple[float, float]
    causes: dict[str, int]
    tilt_p50: float
    tilt_p95: float
    yaw_p95: float
    latency_p50: float
    latency_p95: float
    latency_p99: float
    within_5ms: float

    @property
    def rate(self) -> float:
        return self.ok / self.drops if self.drops else math.nan

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: a figure no drop measured is None."""
        def clean(v: Any) -> Any:
            if isinstance(v, float):
                return None if math.isnan(v) else round(v, 4)
            if isinstance(v, (tuple, list)):
                return [clean(x) for x in v]
            return v
        return {"success_rate": clean(self.rate), **{k: clean(v) for k, v in vars(self).items()}}

    def lines(self) -> list[str]:
        lo, hi = self.interval
        causes = ", ".join(f"{c} {n}" for c, n in self.causes.items()) or "none"
        return [f"{self.drops} drops: success {100 * self.rate:.1f} % ({self.ok}) "
                f"[{100 * lo:.1f}, {100 * hi:.1f}] (95 % Wilson)",
                f"failures by cause: {causes}",
                f"touch-down tilt p50 {self.tilt_p50:.2f}, p95 {self.tilt_p95:.2f} deg; |yaw error| p95 "
                f"{self.yaw_p95:.2f} deg",
                f"detection latency p50 {self.latency_p50:.2f}, p95 {self.latency_p95:.2f}, p99 "
                f"{self.latency_p99:.2f} ms; within {TARGET_MS:g} ms {100 * self.within_5ms:.1f} %"]


def _pct(values: Sequence[float], q: float) -> float:
    v = np.asarray([x for x in values if not math.isnan(x)], float)
    return float(np.percentile(v, q)) if v.size else math.nan


def stats(lines: Sequence[dict[str, Any]]) -> SweepStats:
    """The protocol's figures over table lines (read_table's)."""
    n, k = len(lines), sum(int(x["ok"]) for x in lines)
    counted = Counter(x["cause"] for x in lines if not x["ok"])
    lat = [x["detection_latency_ms"] for x in lines]
    measured = [x for x in lat if not math.isnan(x)]
    return SweepStats(
        n, k, wilson(k, n), {c: counted[c] for c in CAUSES if counted[c]},
        _pct([x["tilt_deg"] for x in lines], 50), _pct([x["tilt_deg"] for x in lines], 95),
        _pct([abs(x["yaw_error_deg"]) for x in lines], 95),
        _pct(lat, 50), _pct(lat, 95), _pct(lat, 99),
        sum(0.0 <= x <= TARGET_MS for x in measured) / n if n else math.nan)


# -- figures and page ---------------------------------------------------------------------------

def write_outputs(lines: Sequence[dict[str, Any]], out_dir: Path, title: str,
                  commands: Sequence[str] = ()) -> Path:
    """The figures and index.html for table lines, into out_dir; returns the page's path."""
    from host_tools.sweep_figures import write_figures   # matplotlib only when figures are made

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = write_figures(lines, out_dir)
    page = out_dir / PAGE
    page.write_text(_page(lines, out_dir, title, figures, commands), encoding="utf-8")
    return page


def worst(lines: Sequence[dict[str, Any]], n: int = 10) -> list[dict[str, Any]]:
    """Failures first, then by tilt (largest first)."""
    def key(x: dict[str, Any]) -> tuple[int, float]:
        t = x["tilt_deg"]
        return int(x["ok"]), -(math.inf if math.isnan(t) else t)
    return sorted(lines, key=key)[:n]


def _cell(v: Any, nd: int = 2) -> str:
    if isinstance(v, float):
        return "not available" if math.isnan(v) else f"{v:.{nd}f}"
    return html.escape(str(v))


def _page(lines: Sequence[dict[str, Any]], out_dir: Path, title: str, figures: Sequence[Path],
          commands: Sequence[str]) -> str:
    s = stats(lines)
    rows = []
    for x in worst(lines):
        log = x["log"]
        link = (f'<a href="{html.escape(os.path.relpath(log, out_dir))}">log</a> '
                f'<code>tailright review {html.escape(log)}</code>') if log else "no log"
        rows.append("<tr>" + "".join(f"<td>{_cell(x[k])}</td>" for k in (
            "name", "cause", "height_m", "yaw0_deg", "pitch0_deg", "roll0_deg", "tilt_deg", "yaw_error_deg",
            "detection_latency_ms")) + f"<td>{_cell(x['misses'] or x['error'] or 'ok')}</td><td>{link}</td></tr>")
    head = "".join(f"<th>{h}</th>" for h in ("drop", "cause", "height m", "yaw0", "pitch0", "roll0", "tilt deg",
                                              "yaw error deg", "detected ms", "what", "log"))
    imgs = "".join(f'<figure><img src="{html.escape(p.name)}" width="900"><figcaption>{html.escape(p.stem)}'
                   f"</figcaption></figure>" for p in figures)
    cmds = "".join(f"<pre>{html.escape(c)}</pre>" for c in commands)
    summary = "".join(f"<li>{html.escape(t)}</li>" for t in s.lines())
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:sans-serif;margin:2em}td,th{padding:2px 8px;border-bottom:1px solid #ddd}"
            "img{max-width:100%}</style></head><body>"
            f"<h1>{html.escape(title)}</h1><ul>{summary}</ul>{cmds}{imgs}"
            f"<h2>Worst drops</h2><table><tr>{head}</tr>{''.join(rows)}</table></body></html>")


def review_sweeps(dirs: Sequence[Path], out_dir: Path | None = None) -> tuple[SweepStats, Path]:
    """`tailright review SWEEP_DIR ...`: the pooled table's statistics, figures and page (in
    out_dir, default the first directory)."""
    lines: list[dict[str, Any]] = []
    for d in dirs:
        lines += read_table(Path(d) / TABLE)
    target = Path(out_dir) if out_dir is not None else Path(dirs[0])
    title = "sweep " + ", ".join(str(d) for d in dirs)
    return stats(lines), write_outputs(lines, target, title)


def is_sweep_dir(path: str | Path) -> bool:
    return (Path(path) / TABLE).is_file()
