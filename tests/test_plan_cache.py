"""The plan cache: entries round-trip bit-exact, damaged files are misses, writes are atomic, the
code version covers what a solve runs, and `tailright drop` and `tailright library` share it."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from host_tools import library_build as LB
from host_tools import plan_cache as PC
from host_tools.ddp import WarmStart
from onboard.plans.records import Plan

ROOT = Path(__file__).resolve().parents[1]


def _plan(rng: np.random.Generator, name: str = "h1_p+0_r+0") -> Plan:
    n = 5
    return Plan(name=name, tail="2dof", init_quat=np.array([1.0, 0.0, 0.0, 0.0]), height=1.0,
                t=np.linspace(0.0, 0.1, n + 1), xs=rng.normal(size=(n + 1, 16)), us=rng.normal(size=(n, 2)),
                K=rng.normal(size=(n, 2, 14)), length=np.full(n + 1, 0.49), retract_start=0.05,
                touchdown_time=0.1, figures={"cost": 1.0 / 3.0, "converged": 1.0, "final_attitude_error_deg": 0.1})


def _entry(rng: np.random.Generator, with_plan: bool = True, with_warm: bool = True) -> PC.Entry:
    warm = WarmStart(rng.normal(size=(6, 17)), rng.normal(size=(5, 3)), rng.normal(size=(5, 4)), None, 1e-6)
    return PC.Entry(_plan(rng) if with_plan else None, warm if with_warm else None, "converged", with_plan, 42,
                    1.25)


def _same(a: PC.Entry, b: PC.Entry) -> bool:
    warm_eq = (a.warm is None) == (b.warm is None) and (a.warm is None or all(
        np.array_equal(getattr(a.warm, f), getattr(b.warm, f)) for f in ("xs", "us", "multipliers"))
        and (a.warm.penalty, a.warm.barrier_weight) == (b.warm.penalty, b.warm.barrier_weight))
    return a.plan == b.plan and warm_eq and (a.status, a.ok, a.iterations, a.solve_time_s) == (
        b.status, b.ok, b.iterations, b.solve_time_s)


@pytest.mark.parametrize("with_plan,with_warm", [(True, True), (True, False), (False, False)])
def test_entries_round_trip_bit_exact(tmp_path, with_plan, with_warm):
    rng = np.random.default_rng(1)
    e = _entry(rng, with_plan, with_warm)
    cache = PC.PlanCache(tmp_path / "c")
    assert cache.get("ab" * 16) is None and len(cache) == 0
    cache.put("ab" * 16, e)
    assert _same(cache.get("ab" * 16), e) and len(cache) == 1
    assert list(cache.root.rglob(".*")) == []        # no temporary file left behind


def test_a_damaged_or_foreign_file_is_a_miss_and_is_replaced(tmp_path):
    rng = np.random.default_rng(2)
    cache, key = PC.PlanCache(tmp_path), "cd" * 16
    cache.put(key, _entry(rng))
    data = cache.path(key).read_bytes()
    for bad in (data[: len(data) // 2], data[:100] + bytes([data[100] ^ 0xFF]) + data[101:], b"", b"PK\x03\x04junk"):
        cache.path(key).write_bytes(bad)
        assert cache.get(key) is None
    np.savez(cache.path(key), meta=np.frombuffer(json.dumps({"entry": 999}).encode(), dtype=np.uint8))
    with pytest.raises(ValueError, match="version 999"):
        PC.decode(cache.path(key).read_bytes())
    assert cache.get(key) is None
    cache.put(key, _entry(rng))
    assert cache.get(key) is not None


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400), st.integers(0, 10_000), st.integers(1, 255))
def test_decode_refuses_any_damage_with_value_error(junk, pos, flip):
    good = PC.encode(_entry(np.random.default_rng(3)))
    flipped = bytearray(good)
    flipped[pos % len(good)] ^= flip
    for data in (junk, bytes(flipped), good[: pos % len(good)]):
        try:
            e = PC.decode(data)
        except ValueError:
            continue
        assert isinstance(e, PC.Entry)   # a flip in slack bytes (zip comments, padding) may leave it whole


def test_code_version_covers_every_module_a_solve_runs():
    """Solve a plan in a fresh interpreter: every module of this repository it loaded must be a
    PLAN_SOURCE (its edits change the key) or declared NOT_PLAN_SOURCES."""
    code = ("import sys, json\n"
            "from onboard.config import load_robot\n"
            "from host_tools import library_build as LB, ddp\n"
            "job = LB.PlanJob(load_robot('a1_tail'), '2dof', (0.0, 0.0, 0.0), 0.6, 'x', ddp.SolverOptions(max_iter=3))\n"
            "LB.solve_point(job)\n"
            "print(json.dumps({m: getattr(mod, '__file__', '') for m, mod in sys.modules.items()\n"
            "                  if m.split('.')[0] in ('host_tools', 'onboard', 'sim_harness')}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=ROOT)
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.splitlines()[-1])
    hashed = set(PC.plan_source_files())
    assert {m for m, f in loaded.items() if Path(f) not in hashed} - set(PC.NOT_PLAN_SOURCES) == set()
    assert not set(PC.NOT_PLAN_SOURCES) - set(loaded)      # nothing declared that a solve does not run


def test_drop_and_library_share_one_cache(tmp_path, monkeypatch):
    from host_tools.drop import Scenario, plan_library
    from onboard.plans.tlib import load_library

    cache = tmp_path / "cache"
    sc = Scenario(name="t", robot="a1_tail", init_ypr_deg=(0.0, 0.0, 0.0), height=0.6, tail="2dof")
    first = load_library(plan_library(sc, tmp_path / "a.tlib", cache)).plans[0]
    assert len(PC.PlanCache(cache)) == 1 and first.name == "2dof_y+0_p+0_r+0_h0.6"

    def no_solve(*a, **k):
        raise AssertionError("solved although the cache holds the plan")

    monkeypatch.setattr(LB, "solve_point", no_solve)
    again = load_library(plan_library(sc, tmp_path / "b.tlib", cache)).plans[0]
    assert again == first
    # the library's seed at that height is the same cold problem: the same entry, under its grid name
    from onboard.config import load_robot

    build = LB.build_library(load_robot("a1_tail"), (0.6,), (0.0,), (0.0,), "2dof", cache=PC.PlanCache(cache))
    assert (build.solved, build.reused) == (0, 1)
    assert build.results[0].plan.name == "h0.6_p+0_r+0" and np.array_equal(build.results[0].plan.K, first.K)
