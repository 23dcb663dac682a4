"""The plan cache: every solved plan on disk, keyed by everything that determines it.

One mechanism for `tailright library` (every grid point, stored as its result arrives, so an
interrupted build resumes and a rebuild with a new height solves only the new points) and
`tailright drop` (the scenario's one plan). An entry is one `.npz` file (zip members with
CRC32, loaded with allow_pickle=False) named by its key:

  * the plan record (arrays bit-exact float64, scalars and figures as JSON),
  * the zero-pose solution's warm start (what the grid neighbours that start from this point
    are warm-started with; `host_tools.library_build`),
  * the outcome: status, whether the plan may go into a library, iterations, solve time and
    when it was solved (a drop's one-plan library carries that date, so the same entry makes
    the same file and the same drop log).

Failed points are entries too (no plan): a failure is as deterministic as a success, and a
rebuild should not spend a solve to learn it again. Writes are atomic (a temporary file in the
cache directory, fsync, rename), so a build killed at any instant leaves whole entries only; a
damaged or foreign file is a miss (solved again and replaced), never an error.

The key (`plan_key`) hashes: the robot's parameter hash, the tail, the attitude and height,
the solver options, the warm-start source (the key of the plan it starts from, or "cold"), the
start-pose search settings, and `code_version()`: the source of every module the solve runs
(model, problem, DDP, plan, the point solver, the .tlib checks). Change any of them and the
entry is simply not found.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.common.atomic_file import write_atomic
from onboard.plans.records import Plan

#: Bump when the entry layout changes (old entries then read as misses).
ENTRY_VERSION = 1

#: The source files (globs relative to the repository root) that determine a plan; new DDP or
#: model modules match by name. tests/test_plan_cache.py checks that a solve imports no module
#: of this repository outside them and NOT_PLAN_SOURCES.
PLAN_SOURCES: tuple[str, ...] = (
    "host_tools/ddp*.py", "host_tools/ddp_native.c", "host_tools/model*.py", "host_tools/problem.py",
    "host_tools/plan.py",
    "host_tools/library_build.py", "onboard/plans/validation.py", "onboard/plans/records.py",
    "onboard/common/so3.py", "onboard/common/ballistics.py", "onboard/config/robot.py",
)
#: Modules a solve imports that do not change what it computes (orchestration, I/O, the CLI,
#: configuration loading: the robot's numbers are in its hash).
NOT_PLAN_SOURCES: tuple[str, ...] = (
    "host_tools", "host_tools.cli", "host_tools.engine", "host_tools.plan_cache", "onboard", "onboard.common",
    "onboard.common.atomic_file", "onboard.common.regular_file", "onboard.config", "onboard.config.daemon",
    "onboard.config.devices", "onboard.config.loading", "onboard.config.schema", "onboard.plans",
    "onboard.plans.arrays", "onboard.plans.tlib",
)
_ROOT = Path(__file__).resolve().parents[1]


def plan_source_files() -> list[Path]:
    files = sorted({f for pattern in PLAN_SOURCES for f in _ROOT.glob(pattern)})
    missing = [p for p in PLAN_SOURCES if not any(f.match(p) for f in files)]
    if missing:
        raise RuntimeError(f"plan cache: no source file matches {missing} (PLAN_SOURCES)")
    return files


@functools.cache
def code_version() -> str:
    """SHA-256 (hex, 16 digits) of the PLAN_SOURCES files."""
    h = hashlib.sha256()
    for f in plan_source_files():
        h.update(str(f.relative_to(_ROOT)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def plan_key(robot: Any, tail: str, ypr_deg: tuple[float, float, float], height: float, options: Any,
             warm_from: str, start_search: Any) -> str:
    """The cache key (hex) of one plan: everything that determines it (module docstring).

    warm_from: the key of the plan whose solution warm-starts this one, or "cold"."""
    fields = {
        "entry": ENTRY_VERSION, "code": code_version(), "robot": robot.hash(), "tail": tail,
        "ypr_deg": [float(v) for v in ypr_deg], "height": float(height),
        "options": dataclasses.asdict(options), "warm_from": warm_from, "start_search": start_search,
    }
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:32]


@dataclass(frozen=True)
class Entry:
    """One cached outcome (a grid point's `PointResult` without the point)."""

    plan: Plan | None
    warm: Any | None        # ddp.WarmStart of the zero-pose solution, when it converged
    status: str
    ok: bool
    iterations: int
    solve_time_s: float
    solved_utc: str = ""    # when it was solved (ISO 8601): a library made of it alone is dated so


_PLAN_ARRAYS = ("init_quat", "t", "xs", "us", "K", "length")
_WARM_ARRAYS = ("xs", "us", "multipliers")


def encode(entry: Entry) -> bytes:
    """The entry as .npz bytes (no pickles)."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"entry": ENTRY_VERSION, "status": entry.status, "ok": entry.ok,
                            "iterations": entry.iterations, "solve_time_s": entry.solve_time_s,
                            "solved_utc": entry.solved_utc}
    if entry.plan is not None:
        p = entry.plan
        arrays.update({f"plan_{a}": np.asarray(getattr(p, a), dtype=np.float64) for a in _PLAN_ARRAYS})
        meta["plan"] = {"name": p.name, "tail": p.tail, "height": p.height, "retract_start": p.retract_start,
                        "touchdown_time": p.touchdown_time, "figures": p.figures}
    if entry.warm is not None:
        w = entry.warm
        arrays.update({f"warm_{a}": np.asarray(getattr(w, a), dtype=np.float64) for a in _WARM_ARRAYS
                       if getattr(w, a) is not None})
        meta["warm"] = {"penalty": w.penalty, "barrier_weight": w.barrier_weight}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def decode(data: bytes) -> Entry:
    """An entry from encode()'s bytes; ValueError when they are not one (damaged, other version)."""
    from host_tools.ddp import WarmStart

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        meta = json.loads(arrays.pop("meta").tobytes())
    # a damaged zip can also claim a compression method or an encryption it does not have
    # (NotImplementedError, RuntimeError) or hold a broken deflate stream (zlib.error)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, UnicodeDecodeError, NotImplementedError,
            RuntimeError, zlib.error) as exc:
        raise ValueError(f"not a plan cache entry: {exc}") from None
    if not isinstance(meta, dict) or meta.get("entry") != ENTRY_VERSION:
        raise ValueError(f"plan cache entry version {meta.get('entry') if isinstance(meta, dict) else None!r}, "
                         f"this code reads {ENTRY_VERSION}")
    try:
        plan = None
        if "plan" in meta:
            m = meta["plan"]
            plan = Plan(name=m["name"], tail=m["tail"], height=m["height"], retract_start=m["retract_start"],
                        touchdown_time=m["touchdown_time"], figures=m["figures"],
                        **{a: arrays[f"plan_{a}"] for a in _PLAN_ARRAYS})
        warm = None
        if "warm" in meta:
            warm = WarmStart(arrays["warm_xs"], arrays["warm_us"], arrays.get("warm_multipliers"),
                             meta["warm"]["penalty"], meta["warm"]["barrier_weight"])
        return Entry(plan, warm, str(meta["status"]), bool(meta["ok"]), int(meta["iterations"]),
                     float(meta["solve_time_s"]), str(meta["solved_utc"]))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"plan cache entry incomplete: {exc!r}") from None


class PlanCache:
    """A directory of entries, one file per key; safe for several writers (atomic renames)."""

    SUFFIX = ".plan.npz"

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}{self.SUFFIX}"

    def get(self, key: str) -> Entry | None:
        """The entry, or None when absent or unreadable (a damaged file is solved again)."""
        try:
            return decode(self.path(key).read_bytes())
        except (OSError, ValueError):
            return None

    def put(self, key: str, entry: Entry) -> None:
        """Store atomically: readers see the old state or the whole new entry, never a part."""
        target = self.path(key)
        target.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(target, encode(entry))

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob(f"*/*{self.SUFFIX}")) if self.root.is_dir() else 0


def default_root() -> Path:
    """Where plans are kept between runs: $XDG_CACHE_HOME/tailright/plans (~/.cache/...)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tailright" / "plans"
