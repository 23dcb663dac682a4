"""The task engine of `tailright library` and `tailright sweep`: Dask distributed.

    with Engine(EngineSpec(jobs=4)) as eng:                 # a LocalCluster of 4 worker processes
    with Engine(EngineSpec(cluster="tcp://host:8786")) as eng:   # a running scheduler
        fut = eng.submit(fn, arg, key="drop-h1_p+0_r+30_k0")
        for fut, result in eng.as_completed([fut]): ...

Workers are processes with one thread each (MuJoCo, CasADi and numpy hold the GIL here); the
LocalCluster's nannies start them with OMP/MKL/OpenBLAS threads at 1 (Dask's default), as
`dask worker --nthreads 1` does. A worker that dies mid-task (killed, out of memory, its
machine gone) is noticed by the scheduler, which runs the task again on another worker (at
most `distributed.scheduler.allowed-failures` times, default 3, then the command stops with
KilledWorker); results already received are kept by the caller (the plan cache, the sweep's
output directory), so nothing finished is lost.

Every task first checks that its worker runs the same code as the client (by default
`tree_version`: a hash of this repository's Python sources and robot/device YAML; a library
build checks the plan sources, host_tools.plan_cache.code_version): a worker with another
checkout, or one started after the sources were edited, would compute other plans or drops
under the client's keys, so it refuses with a message naming the worker instead.

Data moves through the engine only; workers need no shared filesystem: arguments and results
travel with the tasks, a large read-only input (a sweep's library) is one shared task result
that the workers fetch from each other (`share`), and what a task writes comes back in its result.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import os
import signal
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, TextIO

_ROOT = Path(__file__).resolve().parents[1]
_TREE = ("onboard", "sim_harness", "host_tools")


@dataclass(frozen=True)
class EngineSpec:
    """Where tasks run: `cluster` (a scheduler address) or else a LocalCluster of `jobs` workers."""

    jobs: int | None = None
    cluster: str | None = None
    connect_timeout_s: float = 30.0

    def workers(self) -> int:
        return max(1, self.jobs or os.cpu_count() or 1)


class EngineError(RuntimeError):
    """The engine cannot run the tasks (no scheduler, a worker with other code)."""


class EngineMismatch(EngineError):
    """A worker runs other code than the client."""


@functools.cache
def tree_version() -> str:
    """SHA-256 (16 hex digits) of the package's .py sources and its firmware_cfg YAML."""
    h = hashlib.sha256()
    files = [f for top in _TREE for f in (_ROOT / top).rglob("*.py")]
    files += list((_ROOT / "firmware_cfg").rglob("*.yaml"))
    for f in sorted(files):
        if "__pycache__" not in f.parts:
            h.update(str(f.relative_to(_ROOT)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def _checked(version_of: Callable[[], str], version: str, fn: Callable[..., Any], *args: Any) -> Any:
    """Run fn on a worker after checking its code is the client's."""
    mine = version_of()
    if mine != version:
        from distributed import get_worker

        raise EngineMismatch(f"worker {get_worker().address} runs tailright sources {mine}, the client {version} "
                             f"({_ROOT}): install the same checkout on every worker")
    return fn(*args)


def _identity(x: Any) -> Any:
    return x


class Engine:
    """A Dask client on a LocalCluster or a running scheduler (module docstring)."""

    def __init__(self, spec: EngineSpec | None = None, version_of: Callable[[], str] = tree_version) -> None:
        """version_of: the code version a worker must share with the client (a module-level
        function: the worker calls its own copy); by default the whole tree's."""
        self.spec = spec or EngineSpec()
        self.client: Any = None
        self._cluster: Any = None
        self.version_of, self.version = version_of, version_of()

    def __enter__(self) -> "Engine":
        from distributed import Client, LocalCluster

        if self.spec.cluster:
            try:
                self.client = Client(self.spec.cluster, timeout=self.spec.connect_timeout_s)
            except OSError as exc:
                raise EngineError(f"--cluster {self.spec.cluster}: no scheduler answered ({exc}); start one with "
                                  f"`dask scheduler` and workers with `dask worker {self.spec.cluster}`") from None
        else:
            # loopback only; the scheduler's HTTP endpoint on a free port (8787 may be taken)
            with _sigint_ignored():
                self._cluster = LocalCluster(n_workers=self.spec.workers(), threads_per_worker=1, processes=True,
                                             host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                             silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        self.client = self._cluster = None

    def submit(self, fn: Callable[..., Any], *args: Any, key: str) -> Any:
        """A future of fn(*args) on some worker; `key` names the task (unique per run)."""
        return self.client.submit(_checked, self.version_of, self.version, fn, *args, key=key, pure=False)

    def share(self, data: Any, key: str) -> Any:
        """A future of `data` for many tasks to take as an argument. Not `scatter`: the scheduler
        keeps no recipe for scattered data, and its memory manager trims the copies of a broadcast
        to one, so killing that one worker would cancel every task that needs it. As a task whose
        spec holds the data, it is simply computed again where it is lost."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Large object", category=UserWarning)
            return self.client.submit(_identity, data, key=key, pure=False)

    def as_completed(self, futures: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """(future, result) in the order they finish; a task's exception is raised here."""
        from distributed import KilledWorker, as_completed

        try:
            for fut, result in as_completed(list(futures), with_results=True):
                if fut.status == "cancelled":   # (as_completed hands the exception over as the result)
                    raise EngineError(f"task {fut.key} was cancelled by the scheduler: {result}; what had "
                                      "finished is kept")
                yield fut, result
        except KilledWorker as exc:
            raise EngineError(f"{exc}: each worker that ran this task died (allowed-failures reached); what had "
                              "finished is kept") from None

    def worker_pids(self) -> dict[str, int]:
        """Worker address -> process id (tests kill one)."""
        return self.client.run(os.getpid)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Workers spawned meanwhile inherit an ignored SIGINT: Ctrl-C reaches the whole process
    group, and only the client should act on it (stop the cluster, keep what is stored) rather
    than every worker printing its own KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class Progress:
    """One line on stderr: bar, counts, elapsed and ETA (from the mean time per finished task)."""

    def __init__(self, total: int, stream: TextIO, width: int = 30, unit: str = "plans") -> None:
        self.total, self.stream, self.width, self.unit = total, stream, width, unit
        self.start = time.perf_counter()
        self.done = self.failed = 0

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        elapsed = time.perf_counter() - self.start
        eta = elapsed / self.done * (self.total - self.done)
        fill = int(self.width * self.done / max(self.total, 1))
        self.stream.write(f"\r[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {self.unit}, "
                          f"{self.failed} failed, {_clock(elapsed)} elapsed, ETA {_clock(eta)} ")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def add_engine_args(parser: Any, jobs_default: int | None, what: str) -> None:
    """--jobs and --cluster, the same for both commands."""
    from host_tools.cli import bounded

    parser.add_argument("--jobs", type=bounded(int, 1, 256, "jobs"), default=jobs_default,
                        help=f"{what}: worker processes of the local cluster (default: CPUs)")
    parser.add_argument("--cluster", default=None, metavar="tcp://HOST:8786",
                        help="run on this Dask scheduler's workers instead of a local cluster (README: Clusters)")
