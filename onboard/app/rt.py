"""Real-time set-up of the control thread: SCHED_FIFO, locked memory, CPU affinity, GIL hand-over.

Each step is tried and reported, never required: on a developer machine or in CI the daemon
runs without the privileges (and says so in its log), on the robot systemd grants them
(LimitRTPRIO, LimitMEMLOCK in the unit). Only the calling thread is raised: a FIFO policy on
every thread (systemd's CPUSchedulingPolicy=) lets the logger or a CAN reader starve the control
loop at equal priority. SCHED_RESET_ON_FORK makes threads and processes started later (the
logger process, executor threads) begin as normal SCHED_OTHER tasks instead of inheriting FIFO.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import logging
import os
import sys
from dataclasses import dataclass
from typing import Iterable

log = logging.getLogger(__name__)

MCL_CURRENT = 1
MCL_FUTURE = 2
# A CPU-bound helper thread keeps the GIL for up to the switch interval (5 ms by default),
# longer than a 2 ms control period; 0.5 ms bounds that hand-over latency.
GIL_SWITCH_INTERVAL_S = 0.0005


@dataclass(frozen=True)
class RtStep:
    """What one step did: ok, or the reason it was skipped (logged by the caller)."""

    name: str
    ok: bool
    detail: str


def set_fifo(priority: int) -> RtStep:
    """Put the calling thread on SCHED_FIFO at `priority` (1..99), reset on fork."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return RtStep("sched_fifo", False, "this platform has no sched_setscheduler")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        return RtStep("sched_fifo", False, f"priority {priority} outside {lo}..{hi}")
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        # pid 0 is the calling thread on Linux (scheduling is per thread).
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except PermissionError:
        return RtStep("sched_fifo", False, f"not permitted (needs LimitRTPRIO >= {priority} or "
                                           "CAP_SYS_NICE); running with the normal scheduler")
    except OSError as exc:
        return RtStep("sched_fifo", False, f"sched_setscheduler failed: {exc}")
    return RtStep("sched_fifo", True, f"control thread on SCHED_FIFO priority {priority}")


def lock_memory() -> RtStep:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault from swap or a dropped page in a tick."""
    name = ctypes.util.find_library("c")
    if name is None or not sys.platform.startswith("linux"):
        return RtStep("mlockall", False, "no C library with mlockall on this platform")
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        why = "not permitted (needs LimitMEMLOCK=infinity or CAP_IPC_LOCK)" \
            if err in (errno.EPERM, errno.ENOMEM) else os.strerror(err)
        return RtStep("mlockall", False, f"{why}; memory stays pageable")
    return RtStep("mlockall", True, "all current and future memory locked")


def set_affinity(cpus: Iterable[int]) -> RtStep:
    """Pin the calling thread to `cpus` (empty: leave as is)."""
    wanted = sorted(set(cpus))
    if not wanted:
        return RtStep("affinity", False, "no CPU requested; left to the scheduler")
    if not hasattr(os, "sched_setaffinity"):
        return RtStep("affinity", False, "this platform has no sched_setaffinity")
    try:
        allowed = os.sched_getaffinity(0)
        if not set(wanted) <= allowed:
            return RtStep("affinity", False, f"CPUs {wanted} not all in the allowed set {sorted(allowed)}")
        os.sched_setaffinity(0, wanted)
    except OSError as exc:
        return RtStep("affinity", False, f"sched_setaffinity failed: {exc}")
    return RtStep("affinity", True, f"control thread on CPUs {wanted}")


def set_gil_switch_interval(seconds: float = GIL_SWITCH_INTERVAL_S) -> RtStep:
    sys.setswitchinterval(seconds)
    return RtStep("gil", True, f"GIL switch interval {seconds * 1e3:g} ms")


def configure_control_thread(priority: int | None, cpus: Iterable[int] = (),
                             lock: bool = True) -> list[RtStep]:
    """Apply every step (priority None: no FIFO); log each result and return them."""
    steps = [set_gil_switch_interval(), set_affinity(cpus)]
    if lock:
        steps.append(lock_memory())
    if priority is not None:
        steps.append(set_fifo(priority))
    for step in steps:
        (log.info if step.ok else log.warning)("rt %s: %s", step.name, step.detail)
    return steps


class FlightGc:
    """Python's cyclic garbage collector off from release until the robot is back on the ground.

    A full collection walks every tracked object and can pause the process for milliseconds, longer
    than a control period; a drop lasts a few seconds, so nothing is lost by collecting just
    before the release (on arming) and not at all until the landing is over (disarm or fault).
    Reference counting still frees everything that is not in a cycle.
    """

    def __init__(self) -> None:
        self.paused = False

    def settle(self) -> None:
        """After a big allocation that lives on (a library and its trackers): collect once and
        freeze what survives, so later collections (the one at arming, the automatic ones while
        idle) skip it. With trackers as tuples of floats the arming collection took 11-17 ms per
        50 plans, which silenced the motors past their reply timeout right after arming; frozen,
        it walks only what came since. Frozen objects are still freed by reference counting
        (trackers hold no cycles)."""
        gc.collect()
        gc.freeze()

    def armed(self) -> None:
        gc.collect()

    def airborne(self) -> None:
        if gc.isenabled():
            gc.disable()
            self.paused = True

    def grounded(self) -> None:
        if self.paused:
            gc.enable()
            self.paused = False
