"""`tailright sweep`: many simulated drops over initial attitudes, with random model errors,
sensor noise and latency, flown from ONE library (built once with `tailright library`).

Each grid point (height, pitch, roll) is dropped `seeds` times; or, in a random sweep
(`random_drops`), each drop draws its own point: height, pitch and roll uniform in their ranges
(drops the library was not built for). Every drop draws its own errors from a generator seeded
by (base seed, point, k), so a sweep is reproducible (the worst drops are printed with their
draws):
  * heading: uniform in [-180, 180) deg (plans are heading-free; the daemon rotates them),
  * tail mass 0.7 .. 1.4 x the configured one, body inertia 0.8 .. 1.2 x,
  * IMU noise 0.5 .. 2 x the SensorModel defaults, latency 0 or 1 samples, jitter 0 .. 0.3 ms,
  * A1 leg board noise (joints, foot forces) 0.5 .. 2 x the defaults, reply latency 0.05 .. 1 ms.
A drop succeeds when it landed safely: released, touch-down tilt <= 5 deg and |yaw error| <=
5 deg, standing 1 s later (A1), no false release/touch-down, no fault. Touch-down detection
within 5 ms is reported separately (with a sample of latency it cannot always be met).

Reach: the plan the daemon flew says how close to level the tail can bring the body on the
nominal model (its `final_attitude_error_deg`). From the zero pose the pitch joint swings at
most 90 deg one way (to -90) and 120 deg the other (the workspace cone); plans that start
from a pose at the far side of the range (host_tools.plan.START_POSES) reach further (with
them every plan of the README's library ends within 2.9 deg of level (4.3 with 2-DoF plans);
from the zero pose alone, up to 26 deg at 1 m). A drop whose plan ends beyond the tilt target cannot be landed
level by any tracking: such drops are counted as "beyond reach" and the success rate is given
over all drops and over the reachable ones.

Drops are tasks on the engine (host_tools.engine: a LocalCluster of worker processes, or
`--cluster`; MuJoCo and the daemon are single-threaded), with a one-line progress bar. Data
moves through the engine, so workers need no shared filesystem: the library is one shared task
result the workers fetch (each keeps it as <tmp>/tailright-libraries/<sha256>.tlib), a drop runs in a
scratch directory on its worker (<tmp>/tailright-drops/<run>/<point>: the same path on every
worker, so the log, which records the robot's library path, is the same bytes whichever worker
flew it), and its files (flight.mcap, sim_ground_truth.json, summary.json; not the emulated
robot's storage) come back with the result and are written to OUT/<point>/ by the client.
"""
from __future__ import annotations

import gc
import hashlib
import logging
import math
import os
import shutil
import socket
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from host_tools.drop import Scenario, SensorModel, run_drop, target_misses, write_summary
from host_tools.engine import Engine, EngineSpec, Progress
from onboard.plans.tlib import load_library


REACH_DEG = 5.0     # the tilt target: a plan ending farther than this cannot land level


@dataclass(frozen=True)
class SweepSpec:
    robot: str = "a1_tail"
    rolls: tuple[float, ...] = (-60.0, -30.0, 0.0, 30.0, 60.0)
    pitches: tuple[float, ...] = (-45.0, 0.0, 45.0)
    heights: tuple[float, ...] = (1.0, 1.85)
    seeds: int = 1
    seed: int = 0
    tail: str = "3dof"
    tail_mass_range: tuple[float, float] = (0.7, 1.4)
    inertia_range: tuple[float, float] = (0.8, 1.2)
    noise_range: tuple[float, float] = (0.5, 2.0)
    leg_latency_range: tuple[float, float] = (5e-5, 1e-3)    # s, the leg board's replies
    random_drops: int = 0                # > 0: a random sweep of that many drops (no grid)
    height_range: tuple[float, float] = (1.0, 1.85)
    pitch_range: tuple[float, float] = (-45.0, 45.0)
    roll_range: tuple[float, float] = (-60.0, 60.0)

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"sweep seeds must be >= 1, got {self.seeds}")
        if not (self.rolls and self.pitches and self.heights):
            raise ValueError("sweep needs at least one roll, pitch and height")
        if self.random_drops < 0:
            raise ValueError(f"random sweep drops must be >= 0, got {self.random_drops}")
        for name in ("height_range", "pitch_range", "roll_range"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"sweep {name} {lo}:{hi} must have low <= high")

    @property
    def is_random(self) -> bool:
        return self.random_drops > 0

    def scenarios(self) -> list[Scenario]:
        if self.is_random:
            return [self._random_point(i) for i in range(self.random_drops)]
        out = []
        for h in self.heights:
            for p in self.pitches:
                for r in self.rolls:
                    for k in range(self.seeds):
                        out.append(self._draw(h, p, r, k))
        return out

    def _random_point(self, i: int) -> Scenario:
        """Drop i of a random sweep: its point from (base seed, i), then its errors as a grid drop's."""
        rng = np.random.default_rng([self.seed, i, 0x52414E44])      # "RAND": apart from the grid's keys
        h = round(float(rng.uniform(*self.height_range)), 3)
        p = round(float(rng.uniform(*self.pitch_range)), 2)
        r = round(float(rng.uniform(*self.roll_range)), 2)
        sc = self._draw(h, p, r, i)
        return replace(sc, name=f"rand{i:04d}_{sc.name}")

    def _draw(self, h: float, p: float, r: float, k: int) -> Scenario:
        key = [self.seed, k, int(round(h * 1000)), int(round(p * 100)) % 2**31, int(round(r * 100)) % 2**31]
        rng = np.random.default_rng(key)
        yaw = float(rng.uniform(-180.0, 180.0))
        noise = float(rng.uniform(*self.noise_range))
        base = SensorModel()
        sensor = SensorModel(acc_noise=base.acc_noise * noise, gyro_noise=base.gyro_noise * noise,
                             quat_noise=base.quat_noise * noise, latency_samples=int(rng.integers(0, 2)),
                             jitter_s=float(rng.uniform(0.0, 3e-4)))
        name = f"h{h:g}_p{p:+g}_r{r:+g}_k{k}"
        tail_mass = round(float(rng.uniform(*self.tail_mass_range)), 3)
        inertia = round(float(rng.uniform(*self.inertia_range)), 3)
        seed = int(rng.integers(0, 2**31))
        # the leg board's noise and link latency: drawn after everything above, so the IMU and
        # model draws of a grid point are those of sweeps before the leg link existed
        leg_noise = float(rng.uniform(*self.noise_range))
        sensor = replace(sensor, leg_q_noise=base.leg_q_noise * leg_noise,
                                     leg_dq_noise=base.leg_dq_noise * leg_noise,
                                     foot_force_noise=base.foot_force_noise * leg_noise,
                                     leg_latency_s=float(rng.uniform(*self.leg_latency_range)))
        return Scenario(name=name, robot=self.robot, init_ypr_deg=(round(yaw, 2), p, r), height=h, tail=self.tail,
                        tail_mass_scale=tail_mass, inertia_scale=inertia, seed=seed, sensor=sensor)


@dataclass
class SweepRow:
    scenario: Scenario
    summary: dict[str, Any]
    misses: list[str]
    error: str = ""
    plan_error_deg: float = math.nan     # the flown plan's own final tilt (nominal model)

    @property
    def ok(self) -> bool:
        return not self.error and not self.misses

    @property
    def reachable(self) -> bool:
        """The plan itself lands within the tilt target (NaN: unknown, counted reachable)."""
        return not self.plan_error_deg > REACH_DEG

    @property
    def tilt(self) -> float:
        v = self.summary.get("touchdown", {}).get("tilt_deg") if self.summary else None
        return math.inf if v is None else float(v)


@dataclass
class SweepReport:
    spec: SweepSpec
    rows: list[SweepRow] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def success_rate(self) -> float:
        return sum(r.ok for r in self.rows) / len(self.rows) if self.rows else 0.0

    @property
    def reachable_rows(self) -> list[SweepRow]:
        return [r for r in self.rows if r.reachable]

    @property
    def reachable_success_rate(self) -> float:
        rows = self.reachable_rows
        return sum(r.ok for r in rows) / len(rows) if rows else 0.0

    def tail_safe_rate(self) -> float:
        """Drops whose log shows the tail within its range and out of the cone after touch-down."""
        ok = [r for r in self.rows if r.summary and str(r.summary.get("tail_after_touchdown", "")).startswith("ok")]
        return len(ok) / len(self.rows) if self.rows else 0.0

    def cue_rates(self) -> dict[str, float]:
        """Per touch-down cue: the share of drops in which it came within 5 ms of first contact."""
        out: dict[str, float] = {}
        for cue in ("accel", "force", "flex"):
            lat = [r.summary.get("touchdown", {}).get("cue_latency_ms", {}).get(cue) for r in self.rows if r.summary]
            out[cue] = sum(1 for x in lat if x is not None and x <= 5.0) / len(self.rows) if self.rows else 0.0
        return out

    def false_touchdowns(self) -> int:
        return sum(int(r.summary.get("false_events", 0)) for r in self.rows if r.summary)

    def detection_rate(self) -> float:
        lat = [r.summary.get("touchdown", {}).get("detection_latency_ms") for r in self.rows if r.summary]
        good = [x for x in lat if x is not None and 0.0 <= x <= 5.0]
        return len(good) / len(self.rows) if self.rows else 0.0

    def table(self) -> dict[str, dict[str, float]]:
        """Success rate per (height, pitch) row and roll column, and the row's share of drops whose
        tail stayed within its range and out of the cone after touch-down ("tail safe"); a random
        sweep has no grid: its figures bin the points."""
        out: dict[str, dict[str, float]] = {}
        if self.spec.is_random:
            return out
        for h in self.spec.heights:
            for p in self.spec.pitches:
                line = {}
                in_row = [x for x in self.rows if x.scenario.height == h and x.scenario.init_ypr_deg[1] == p]
                for r in self.spec.rolls:
                    rows = [x for x in in_row if x.scenario.init_ypr_deg[2] == r]
                    line[f"{r:+g}"] = sum(x.ok for x in rows) / len(rows) if rows else math.nan
                safe = [str(x.summary.get("tail_after_touchdown", "")).startswith("ok") for x in in_row if x.summary]
                line["tail safe"] = sum(safe) / len(in_row) if in_row else math.nan
                out[f"h {h:g} m, pitch {p:+g}"] = line
        return out

    def plan_reach(self) -> dict[str, float]:
        """Per (height, pitch) row of the table: the worst final tilt of the plans flown there."""
        out: dict[str, float] = {}
        if self.spec.is_random:
            return out
        for h in self.spec.heights:
            for p in self.spec.pitches:
                errs = [x.plan_error_deg for x in self.rows if x.scenario.height == h
                        and x.scenario.init_ypr_deg[1] == p and not math.isnan(x.plan_error_deg)]
                out[f"h {h:g} m, pitch {p:+g}"] = max(errs) if errs else math.nan
        return out

    def worst(self, n: int = 5) -> list[SweepRow]:
        return sorted(self.rows, key=lambda r: (r.ok, -r.tilt))[:n]

    def as_dict(self) -> dict[str, Any]:
        return {"success_rate": round(self.success_rate, 4),
                "reachable_success_rate": round(self.reachable_success_rate, 4),
                "reachable_drops": len(self.reachable_rows),
                "detection_within_5ms_rate": round(self.detection_rate(), 4),
                "cue_within_5ms_rate": {k: round(v, 4) for k, v in self.cue_rates().items()},
                "false_touchdown_events": self.false_touchdowns(),
                "tail_safe_after_touchdown_rate": round(self.tail_safe_rate(), 4),
                "drops": len(self.rows), "wall_s": round(self.wall_s, 1), "table": self.table(),
                "worst": [_row_dict(r) for r in self.worst()],
                "rows": [_row_dict(r) for r in self.rows]}


def _row_dict(r: SweepRow) -> dict[str, Any]:
    sc = r.scenario
    td = r.summary.get("touchdown", {}) if r.summary else {}
    return {"name": sc.name, "ok": r.ok, "init_ypr_deg": list(sc.init_ypr_deg), "height_m": sc.height,
            "tail_mass_scale": sc.tail_mass_scale, "inertia_scale": sc.inertia_scale, "seed": sc.seed,
            "latency_samples": sc.sensor.latency_samples, "tilt_deg": td.get("tilt_deg"),
            "error_ypr_deg": td.get("error_ypr_deg"), "detection_latency_ms": td.get("detection_latency_ms"),
            "cue_latency_ms": td.get("cue_latency_ms"),
            "tail_after_touchdown": r.summary.get("tail_after_touchdown") if r.summary else None,
            "leg_peak_power_w": r.summary.get("leg_peak_power_w") if r.summary else None,
            "stands_after_1s": r.summary.get("stands_after_1s") if r.summary else None,
            "plan_error_deg": None if math.isnan(r.plan_error_deg) else round(r.plan_error_deg, 2),
            "reachable": r.reachable, "misses": r.misses, "error": r.error, "log": r.summary.get("log") if r.summary else None}


def _one(scenario: Scenario, library: str, out_dir: str) -> tuple[dict[str, Any], list[str], str]:
    """One drop in a worker: (summary dict, misses, error text)."""
    logging.getLogger("tailrightd").setLevel(logging.ERROR)   # workers share the terminal
    try:
        s = run_drop(scenario, Path(out_dir) / scenario.name, library=library, upload="copy").summary
    except Exception as exc:  # noqa: BLE001 - one broken drop is a failed row, not a failed sweep
        return {}, [], f"{type(exc).__name__}: {exc}"
    finally:
        # The daemon freezes what is alive when it installs a library (app.rt.FlightGc.settle),
        # which in a worker includes the drop's rig: cyclic garbage a long-lived process must
        # get back, or each drop keeps its world (~130 MB) until the pool ends.
        gc.unfreeze()
        gc.collect()
    misses = [m for m in target_misses(s) if "detection latency" not in m]
    return s.as_dict(), misses, ""


@dataclass(frozen=True)
class LibraryBlob:
    """The library's bytes, shared by every drop task (Engine.share)."""

    sha256: str
    data: bytes

    @classmethod
    def read(cls, path: Path) -> "LibraryBlob":
        data = Path(path).read_bytes()
        return cls(hashlib.sha256(data).hexdigest(), data)

    def materialize(self) -> Path:
        """This worker's copy of the library file: checked once per process, written (atomically)
        when absent or not these bytes."""
        path = Path(tempfile.gettempdir()) / "tailright-libraries" / f"{self.sha256}.tlib"
        if self.sha256 in _CHECKED and path.is_file():
            return path
        if not (path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == self.sha256):
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
            with os.fdopen(fd, "wb") as f:
                f.write(self.data)
            os.replace(tmp, path)
        _CHECKED.add(self.sha256)
        return path


_CHECKED: set[str] = set()   # libraries this worker process has verified on its disk


@dataclass(frozen=True)
class DropOutcome:
    summary: dict[str, Any]
    misses: list[str]
    error: str
    files: dict[str, bytes]   # path relative to the drop's directory -> content


def _drop_task(scenario: Scenario, library: LibraryBlob, scratch: str) -> DropOutcome:
    """One drop on a worker: fly it in `scratch`/<name>, hand back its files, leave nothing behind."""
    run_dir = Path(scratch) / scenario.name
    try:
        summary, misses, error = _one(scenario, str(library.materialize()), scratch)
        files = {str(f.relative_to(run_dir)): f.read_bytes() for f in sorted(run_dir.rglob("*"))
                 if f.is_file() and f.relative_to(run_dir).parts[0] != "robot"}
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
    return DropOutcome(summary, misses, error, files)


def _scratch_dir(out_dir: Path) -> str:
    """Where workers fly this sweep's drops: the same path on every worker of a machine kind."""
    token = hashlib.sha256(f"{socket.gethostname()}:{out_dir.resolve()}".encode()).hexdigest()[:12]
    return str(Path(tempfile.gettempdir()) / "tailright-drops" / token)


def _store(outcome: DropOutcome, scenario: Scenario, scratch: str, out_dir: Path) -> dict[str, Any]:
    """Write a drop's files to OUT/<name>/; its summary, with the log where it now is."""
    run_dir = out_dir / scenario.name
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    summary = dict(outcome.summary)
    log = Path(summary.get("log") or "")
    if log.is_relative_to(Path(scratch) / scenario.name):
        summary["log"] = str(run_dir / log.relative_to(Path(scratch) / scenario.name))
    for rel, data in outcome.files.items():
        (run_dir / rel).parent.mkdir(parents=True, exist_ok=True)
        (run_dir / rel).write_bytes(data)
    if summary:
        write_summary(run_dir / "summary.json", summary)
    return summary


def run_sweep(spec: SweepSpec, library: Path, out_dir: Path, *, jobs: int | None = None,
              cluster: str | None = None, progress: TextIO | None = sys.stderr) -> SweepReport:
    """Run every drop of the spec on the engine (a LocalCluster of `jobs` workers, or `cluster`)
    from `library`; the report keeps grid order, the drops' files go to OUT/<name>/."""
    scenarios = spec.scenarios()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = SweepReport(spec)
    bar = Progress(len(scenarios), progress, unit="drops") if progress is not None else None
    t0 = time.perf_counter()
    rows: dict[int, SweepRow] = {}
    scratch = _scratch_dir(out_dir)
    with Engine(EngineSpec(jobs=min(EngineSpec(jobs=jobs).workers(), len(scenarios)), cluster=cluster)) as eng:
        run_id = os.urandom(4).hex()
        lib = eng.share(LibraryBlob.read(library), key=f"library-{run_id}")
        futures = [eng.submit(_drop_task, sc, lib, scratch, key=f"drop-{sc.name}-{run_id}") for sc in scenarios]
        where = {fut.key: i for i, fut in enumerate(futures)}
        for fut, outcome in eng.as_completed(futures):
            i = where[fut.key]
            summary = _store(outcome, scenarios[i], scratch, out_dir)
            rows[i] = SweepRow(scenarios[i], summary, outcome.misses, outcome.error)
            if bar:
                bar.update(rows[i].ok)
    if bar:
        bar.close()
    reach = _plan_errors(library)
    for row in rows.values():
        row.plan_error_deg = reach.get(row.summary.get("plan", ""), math.nan) if row.summary else math.nan
    report.rows = [rows[i] for i in range(len(scenarios))]
    report.wall_s = time.perf_counter() - t0
    return report


def _plan_errors(library: Path) -> dict[str, float]:
    """Plan name -> its own final attitude error (deg) on the nominal model."""
    return {p.name: float(p.figures.get("final_attitude_error_deg", math.nan))
            for p in load_library(library).plans}


def format_report(rep: SweepReport) -> str:
    n_reach = len(rep.reachable_rows)
    lines = [f"sweep: {len(rep.rows)} drops in {rep.wall_s:.0f} s; success {100 * rep.success_rate:.1f} % "
             f"(landed level, standing, no false events or faults); touch-down detected within 5 ms in "
             f"{100 * rep.detection_rate():.1f} %",
             f"  within the tail's reach (the flown plan itself ends <= {REACH_DEG:g} deg from level): "
             f"{n_reach} drops, success {100 * rep.reachable_success_rate:.1f} %; beyond reach: "
             f"{len(rep.rows) - n_reach} drops"]
    rolls = [f"{r:+g}" for r in rep.spec.rolls]
    cues = ", ".join(f"{k} {100 * v:.1f} %" for k, v in rep.cue_rates().items())
    lines.append(f"  touch-down cues within 5 ms: {cues}; false touch-down/release events "
                 f"{rep.false_touchdowns()}; tail within range and out of the cone after touch-down (log) "
                 f"{100 * rep.tail_safe_rate():.1f} %")
    cols = [*rolls, "tail safe"]
    lines.append(f"  success rate by roll (deg) {'':>6}" + "".join(f"{r:>8}" for r in rolls) + "  tail safe")
    reach = rep.plan_reach()
    for label, line in rep.table().items():
        lines.append(f"  {label:<33}" + "".join(f"{100 * line[r]:7.0f}%" if not math.isnan(line[r]) else f"{'-':>8}"
                                                 for r in cols) + f"   plans end <= {reach[label]:.1f} deg")
    lines.append("  worst drops:")
    for r in rep.worst():
        sc = r.scenario
        d = _row_dict(r)
        why = r.error or "; ".join(r.misses) or "ok"
        lines.append(f"    {sc.name}: ypr {list(sc.init_ypr_deg)}, tail x{sc.tail_mass_scale}, inertia x{sc.inertia_scale}, "
                     f"seed {sc.seed}, latency {sc.sensor.latency_samples}: tilt {d['tilt_deg']} deg, "
                     f"detected {d['detection_latency_ms']} ms -> {why}")
    return "\n".join(lines)


__all__ = ["SweepSpec", "SweepReport", "SweepRow", "run_sweep", "format_report"]
