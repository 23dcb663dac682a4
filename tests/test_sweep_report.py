"""Sweep results: the table file, the protocol's statistics, the figures, the page, and
`tailright review SWEEP_DIR`."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_tools.cli import main as tailright
from host_tools.sweep_report import (TABLE, TableError, cause, read_table, stats, table_row, wilson, worst,
                                     write_outputs, write_table)


def row(name: str = "h1_p+0_r+0_k0", ok: bool = True, tilt: float | None = 1.0, yaw_err: float = 0.5,
        misses: list[str] | None = None, error: str = "", latency: float | None = 4.0,
        ypr=(10.0, 0.0, 0.0), height: float = 1.0, log: str | None = "/tmp/x/flight.mcap") -> dict:
    return {"name": name, "ok": ok, "init_ypr_deg": list(ypr), "height_m": height, "tail_mass_scale": 1.1,
            "inertia_scale": 0.9, "seed": 7, "latency_samples": 1, "tilt_deg": tilt,
            "error_ypr_deg": None if tilt is None else [yaw_err, 0.1, 0.2], "detection_latency_ms": latency,
            "stands_after_1s": True, "plan_error_deg": 2.0, "reachable": True, "misses": misses or [],
            "error": error, "log": log}


@pytest.mark.parametrize("kw,expected", [
    (dict(), ""),
    (dict(ok=False, error="PlantError: unstable", tilt=None), "invalid"),
    (dict(ok=False, tilt=None, misses=["not released: tail_at_start_pose"]), "not released"),
    (dict(ok=False, misses=["tilt 7.00 > 5 deg", "faults: BUS_OFF: CAN bus-off"], tilt=7.0), "fault"),
    (dict(ok=False, misses=["tilt 6.00 > 5 deg", "1 false release/touch-down events"], tilt=6.0), "false event"),
    (dict(ok=False, misses=["tilt 6.00 > 5 deg", "yaw error 7.00 deg beyond 5"], tilt=6.0, yaw_err=7.0), "tilt"),
    (dict(ok=False, misses=["yaw error -7.00 deg beyond 5"], yaw_err=-7.0), "yaw"),
    (dict(ok=False, misses=["not standing 1 s later (tilt 20, trunk contact 0.5)"]), "not standing"),
])
def test_a_failure_has_the_first_cause_that_applies(kw, expected):
    assert cause(row(**kw)) == expected


def test_wilson_interval():
    lo, hi = wilson(341, 360)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (91.9, 96.6)
    assert wilson(30, 30)[1] == 1.0 and wilson(30, 30)[0] == pytest.approx(0.8865, abs=1e-4)
    assert wilson(0, 10)[0] == 0.0
    assert all(math.isnan(v) for v in wilson(0, 0))


def test_statistics_over_a_table(tmp_path: Path):
    rows = [row(f"d{i}", tilt=float(i), latency=float(i)) for i in range(1, 5)]
    rows.append(row("bad", ok=False, tilt=8.0, misses=["tilt 8.00 > 5 deg"], latency=None))
    write_table(rows, tmp_path)
    s = stats(read_table(tmp_path / TABLE))
    assert (s.drops, s.ok, s.causes) == (5, 4, {"tilt": 1})
    assert s.tilt_p50 == 3.0 and s.within_5ms == pytest.approx(4 / 5)
    assert s.lines()[0].startswith("5 drops: success 80.0 % (4) [")
    assert s.as_dict()["success_rate"] == 0.8


def test_the_table_keeps_every_draw_and_links_the_log(tmp_path: Path):
    log = tmp_path / "h1_p+0_r+0_k0" / "flight.mcap"
    line = table_row(row(log=str(log)), tmp_path)
    assert line["log"] == "h1_p+0_r+0_k0/flight.mcap"
    write_table([row(log=str(log)), row("nolog", log=None)], tmp_path)
    back = read_table(tmp_path / TABLE)
    assert back[0]["log"] == str(log.resolve()) and back[1]["log"] == ""
    assert (back[0]["yaw0_deg"], back[0]["seed"], back[0]["latency_samples"]) == (10.0, 7, 1)


def test_a_file_that_is_not_a_sweep_table_is_refused(tmp_path: Path):
    bad = tmp_path / TABLE
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(TableError, match="not a sweep table"):
        read_table(bad)
    write_table([row()], tmp_path)
    text = bad.read_text().splitlines()
    bad.write_text(text[0] + "\n" + text[1].replace(",1.0,10.0,", ",high,10.0,", 1) + "\n")
    with pytest.raises(TableError, match=r"line 2: column height_m = 'high' is not a number"):
        read_table(bad)


finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.booleans(), finite, finite | st.none(), st.text(max_size=12)), min_size=1, max_size=6))
def test_table_round_trip_property(tmp_path_factory, draws):
    d = tmp_path_factory.mktemp("t")
    rows = [row(f"d{i}", ok=ok, tilt=abs(t), latency=lat, error=err, misses=[err] if err else [])
            for i, (ok, t, lat, err) in enumerate(draws)]
    write_table(rows, d)
    back = read_table(d / TABLE)
    assert [b["name"] for b in back] == [r["name"] for r in rows]
    for b, r in zip(back, rows):
        assert b["ok"] == int(r["ok"]) and b["tilt_deg"] == r["tilt_deg"] and b["error"] == r["error"]
        assert (math.isnan(b["detection_latency_ms"]) if r["detection_latency_ms"] is None
                else b["detection_latency_ms"] == r["detection_latency_ms"])


def test_figures_page_and_review_of_sweep_dirs(tmp_path: Path, capsys):
    grid = [row(f"h{h}_p{p}_r{r}", ok=(r != 60), tilt=6.0 if r == 60 else 1.0, misses=[] if r != 60 else
                ["tilt 6.00 > 5 deg"], ypr=(0.0, p, r), height=h) for h in (1.0, 1.85) for p in (-45, 0, 45)
            for r in (-60, 0, 60)]
    a, b = tmp_path / "a", tmp_path / "b"
    for d, part in ((a, grid[:9]), (b, grid[9:])):
        d.mkdir()
        write_table(part, d)
    page = write_outputs(read_table(a / TABLE), a, "sweep a", ["tailright sweep --library x.tlib"])
    for name in ("success_map", "tilt_yaw", "detection_latency"):
        assert (a / f"{name}.png").stat().st_size > 10_000 and (a / f"{name}.svg").is_file()
    text = page.read_text()
    assert "tailright sweep --library x.tlib" in text and "Worst drops" in text and "h1.0_p-45_r60" in text
    assert worst(read_table(a / TABLE))[0]["ok"] == 0
    assert tailright(["review", str(a), str(b), "-o", str(tmp_path / "pooled")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("18 drops: success 66.7 % (12) [") and "failures by cause: tilt 6" in out
    assert (tmp_path / "pooled" / "index.html").is_file()
