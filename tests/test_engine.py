"""The engine against a real Dask cluster on localhost (a `dask scheduler` and two `dask worker`
processes started here): a library and a sweep give the same plans and rows as on the
LocalCluster, a worker SIGKILLed mid-run loses nothing, and an interrupted build resumes."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from host_tools.engine import Engine, EngineError, EngineSpec
from host_tools.library_build import build_library
from host_tools.plan import one_plan_library
from host_tools.plan_cache import PlanCache
from onboard.config import load_robot
from onboard.plans.records import Library
from onboard.plans.tlib import load_library, write_library

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]
# A short horizon (0.6 m) and pitch steps a warm start takes in ~10-20 iterations.
GRID = dict(heights=(0.6,), pitches=(0.0, 10.0, 20.0), rolls=(0.0,), tail="2dof")
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=ROOT, env=ENV, start_new_session=True,
                            stdout=log.open("wb"), stderr=subprocess.STDOUT)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """(address, client): a scheduler and two single-threaded workers (with their nannies) on 127.0.0.1."""
    from distributed import Client

    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    procs = [_spawn(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], d / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        procs += [_spawn(["worker", "--scheduler-file", str(sched_file), "--host", "127.0.0.1", "--nthreads", "1",
                          "--no-dashboard", "--local-directory", str(d / f"w{i}")], d / f"worker{i}.log")
                  for i in range(2)]
        client = Client(scheduler_file=str(sched_file), timeout=60)
        client.wait_for_workers(2, timeout=120)
        yield json.loads(sched_file.read_text())["address"], client
        client.close()
    finally:
        _stop(procs)


def _kill_a_busy_worker(client, prefix: str, after_s: float = 0.0, holding: str = "") -> str:
    """SIGKILL the process of a worker that is running a task whose key starts with `prefix`
    (one that also holds a key starting with `holding`, if any does)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        busy = [w for w, keys in client.processing().items() if any(str(k).startswith(prefix) for k in keys)]
        if busy:
            time.sleep(after_s)
            held = client.has_what()
            busy.sort(key=lambda w: not (holding and any(str(k).startswith(holding) for k in held.get(w, ()))))
            os.kill(client.run(os.getpid, workers=[busy[0]])[busy[0]], signal.SIGKILL)
            return busy[0]
        time.sleep(0.05)
    raise AssertionError(f"no worker ran a {prefix} task")


def _library_bytes(plans, tmp: Path) -> bytes:
    """The plans as one .tlib with fixed metadata (solve times are metadata too)."""
    robot = load_robot("a1_tail")
    plans = [replace(p, figures={k: v for k, v in p.figures.items() if k != "solve_time_s"}) for p in plans]
    lib = Library(plans=tuple(plans), robot_name=robot.name, robot_hash=robot.hash(),
                  created_utc="2026-01-01T00:00:00+00:00", tool_version="test", meta={})
    path = tmp / f"cmp-{os.urandom(4).hex()}.tlib"
    write_library(path, lib, robot=robot)
    return path.read_bytes()


@pytest.fixture(scope="module")
def local_build(tmp_path_factory):
    """The reference: GRID on a LocalCluster of two workers, and its library file."""
    robot = load_robot("a1_tail")
    d = tmp_path_factory.mktemp("local")
    build = build_library(robot, GRID["heights"], GRID["pitches"], GRID["rolls"], GRID["tail"], jobs=2,
                          cache=PlanCache(d / "cache"))
    assert (build.solved, build.reused) == (3, 0) and all(r.ok for r in build.results)
    lib = d / "lib.tlib"
    write_library(lib, one_plan_library(robot, [r.plan for r in build.results], {}), robot=robot)
    return build, lib


def test_library_on_a_dask_cluster_is_the_local_one_even_when_a_worker_is_killed(dask_cluster, local_build, tmp_path):
    address, client = dask_cluster
    client.wait_for_workers(2, timeout=120)
    robot = load_robot("a1_tail")
    killed: list[str] = []

    def kill_once(result) -> None:       # after the seed: its child is running on some worker
        if not killed:
            killed.append(_kill_a_busy_worker(client, "plan-"))

    cache = PlanCache(tmp_path / "cache")
    build = build_library(robot, GRID["heights"], GRID["pitches"], GRID["rolls"], GRID["tail"], cluster=address,
                          cache=cache, on_result=kill_once)
    assert killed and (build.solved, build.reused) == (3, 0) and all(r.ok for r in build.results)
    ref = local_build[0]
    assert _library_bytes([r.plan for r in build.results], tmp_path) == _library_bytes([r.plan for r in ref.results],
                                                                                     tmp_path)
    # one more height: only its points are solved
    client.wait_for_workers(2, timeout=120)
    more = build_library(robot, (0.6, 0.7), GRID["pitches"], GRID["rolls"], GRID["tail"], cluster=address, cache=cache)
    assert (more.solved, more.reused) == (3, 3) and len(cache) == 6
    assert [r.reused for r in more.results] == [True] * 3 + [False] * 3


def test_sweep_on_a_dask_cluster_gives_the_local_rows_and_logs_even_when_a_worker_is_killed(dask_cluster, local_build,
                                                                                            tmp_path):
    from host_tools.sweep import SweepSpec, run_sweep

    address, client = dask_cluster
    spec = SweepSpec(rolls=(0.0,), pitches=(0.0, 10.0), heights=(0.6,), seeds=1, seed=4, tail="2dof")
    out = tmp_path / "sweep"
    local = run_sweep(spec, local_build[1], out, jobs=2, progress=None).as_dict()
    logs = {r["name"]: Path(r["log"]).read_bytes() for r in local["rows"]}
    assert sorted(p.name for p in (out / spec.scenarios()[0].name).iterdir()) == [
        "flight.mcap", "sim_ground_truth.json", "summary.json"]
    shutil.rmtree(out)
    client.wait_for_workers(2, timeout=120)
    # kill one that holds the shared library: it must be fetched or made again, not lost
    killer = threading.Thread(target=lambda: _kill_a_busy_worker(client, "drop-", 0.5, "library-"), daemon=True)
    killer.start()
    remote = run_sweep(spec, local_build[1], out, cluster=address, progress=None).as_dict()
    killer.join(timeout=60)
    assert remote["rows"] == local["rows"] and all(r["error"] == "" for r in remote["rows"])
    assert {r["name"]: Path(r["log"]).read_bytes() for r in remote["rows"]} == logs
    assert json.loads((out / spec.scenarios()[0].name / "summary.json").read_text())["log"] == remote["rows"][0]["log"]


def _cli(cache: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "host_tools.cli", "library", "--roll", "0", "--pitch", "0,10,20", "--height", "0.6",
            "--tail", "2dof", "--plan-cache", str(cache), "-o", str(out), *extra]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_an_interrupted_build_resumes_where_it_stopped(sig, tmp_path, dask_cluster, local_build):
    cache, out = tmp_path / "cache", tmp_path / "lib.tlib"
    proc = subprocess.Popen(_cli(cache, out, "--jobs", "1"), cwd=ROOT, env=ENV, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while len(PlanCache(cache)) == 0 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)       # the local cluster's workers, if any are left
        except ProcessLookupError:
            pass
    stored = len(PlanCache(cache))
    assert not out.exists() and 1 <= stored < 3
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "interrupted" in err and "resume" in err, err
    else:
        assert proc.returncode == -signal.SIGKILL
    again = subprocess.run(_cli(cache, out, "--cluster", dask_cluster[0]), cwd=ROOT, env=ENV, capture_output=True,
                           text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    assert "3/3 plans converged" in again.stdout and f"{3 - stored} solved, {stored} reused" in again.stdout
    assert len(PlanCache(cache)) == 3 and out.is_file()
    # one worker, interrupted, resumed on the cluster: the plans of two local workers in one go
    resumed = load_library(out, load_robot("a1_tail")).plans
    assert _library_bytes(resumed, tmp_path) == _library_bytes([r.plan for r in local_build[0].results], tmp_path)


def test_a_worker_with_other_code_refuses_and_no_scheduler_is_a_clear_error(dask_cluster):
    address, _ = dask_cluster
    with Engine(EngineSpec(cluster=address), version_of=_other_version) as eng:
        with pytest.raises(EngineError, match="runs tailright sources .* install the same checkout"):
            list(eng.as_completed([eng.submit(sum, [1, 2], key=f"check-{os.urandom(4).hex()}")]))
    with pytest.raises(EngineError, match="no scheduler answered"):
        with Engine(EngineSpec(cluster="tcp://127.0.0.1:1", connect_timeout_s=2)):
            pass


def _other_version() -> str:
    """The client's version differs from what the worker computes (as after an edit)."""
    return os.urandom(8).hex()
