"""Virtual-time asyncio loop and the lockstep / real-time drivers of the harness.

Lockstep (tests, deterministic): `VirtualTimeLoop` is an asyncio SelectorEventLoop whose
`time()` is a virtual clock. The clock never follows the wall: it only jumps, and only when
the loop has nothing ready to run, straight to the earliest scheduled timer ("autojump", as
trio's MockClock). The daemon's `asyncio.sleep`, `wait_for` timeouts and `call_at` deadlines
therefore fire at their exact virtual times, in a deterministic order, and a run takes as
long as its Python code, not as long as its simulated time.

`run_lockstep(plant, devices, until)` is the harness driver, a coroutine in the SAME loop as
the daemon. For every physics step k (virtual time t0 + k*step) it

  1. wakes exactly at t_k (a timer; everything due earlier has run),
  2. calls `device.actuate(plant)` for every device (motor PDs, leg servos, the worm drive:
     they write torques / drive targets from the latest commands),
  3. steps the plant once,
  4. calls `device.sense(t_k, plant)` for every device (sensors sample, emulators queue the
     bytes and frames that are due),
  5. drains: yields until the loop has no ready callback and no due timer, so every byte and
     frame emitted in 4 has been delivered, in emission order, and everything the daemon did
     in response (including its own sends, which reach the emulators synchronously, and the
     replies to those) has run before step k+1 starts.

Guarantees (what tests may rely on):
  * no threads and no real waiting: the same inputs and seeds give byte-identical traffic;
  * time is monotonic, moves only between loop iterations, and equals t0 + k*step (computed
    from k, never accumulated) whenever the driver runs;
  * timers due at the same virtual time as the driver's wake-up run in the same loop
    iteration, in heap order (deterministic, not specified);
  * a drain that does not finish within `max_drain_iterations` raises (a callback storm is a
    bug, not something to simulate);
  * `run_in_executor` / `asyncio.to_thread` jobs run inline and take no virtual time (a real
    thread would finish after an arbitrary amount of virtual time);
  * if nothing is scheduled at all and nothing is ready, the loop raises `LockstepDeadlock`
    after `deadlock_timeout_s` of real time instead of hanging (something waits on a thread
    or a real fd that lockstep does not have).

Real time (HIL): `run_realtime` runs the same per-step sequence on a normal event loop,
paced on absolute deadlines of `loop.time()` (monotonic), without the drain (device bytes
cross real pseudo-terminals there).
"""

from __future__ import annotations

import asyncio
import math
import selectors
import time
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

T = TypeVar("T")

DEFAULT_MAX_DRAIN_ITERATIONS = 100_000


class LockstepDeadlock(RuntimeError):
    """The virtual-time loop has nothing ready and nothing scheduled: it would wait forever."""


class LockstepError(RuntimeError):
    """The lockstep driver was used wrongly (wrong loop, bad step) or a drain did not finish."""


class Steppable(Protocol):
    """What the drivers need from a plant (sim_harness.plant.Plant, StaticPlant)."""

    dt: float

    def step(self) -> None: ...


class SimDevice(Protocol):
    """One emulated device: writes actuation before the step, samples after it."""

    def actuate(self, plant: Any) -> None: ...

    def sense(self, t: float, plant: Any) -> None: ...


class _VirtualSelector(selectors.BaseSelector):
    """Delegates to a real selector but never blocks: a wait becomes a jump of virtual time."""

    def __init__(self, deadlock_timeout_s: float) -> None:
        self._real = selectors.DefaultSelector()
        self._loop: VirtualTimeLoop | None = None
        self.deadlock_timeout_s = deadlock_timeout_s

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._real.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.modify(fileobj, events, data)

    def get_map(self) -> Any:
        return self._real.get_map()

    def close(self) -> None:
        self._real.close()

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        events = self._real.select(0)
        if events or timeout == 0:
            return events
        loop = self._loop
        assert loop is not None
        if timeout is None:
            # Nothing scheduled: only a thread (call_soon_threadsafe) or a real fd can wake us.
            events = self._real.select(self.deadlock_timeout_s)
            if not events:
                raise LockstepDeadlock(
                    f"virtual-time loop idle at t={loop.time():.6f} s with no timer scheduled "
                    f"and nothing delivered within {self.deadlock_timeout_s:g} s of real time: "
                    "a task waits for something only a thread or a real device could send")
            return events
        loop._jump_to_next_timer()
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """asyncio loop on virtual time (see the module docstring for the exact rules)."""

    def __init__(self, start_time: float = 0.0, *, deadlock_timeout_s: float = 5.0,
                 max_drain_iterations: int = DEFAULT_MAX_DRAIN_ITERATIONS) -> None:
        if not math.isfinite(start_time):
            raise ValueError(f"start_time must be finite, got {start_time!r}")
        selector = _VirtualSelector(deadlock_timeout_s)
        super().__init__(selector)
        selector._loop = self
        self._now = float(start_time)
        self.max_drain_iterations = max_drain_iterations
        self.jumps = 0

    def time(self) -> float:
        return self._now

    @property
    def clock(self) -> Callable[[], float]:
        """The injected clock for devices and the daemon (the loop's virtual time)."""
        return self.time

    def _jump_to_next_timer(self) -> None:
        if self._scheduled:  # the base loop removed cancelled heads before selecting
            when = self._scheduled[0]._when
            if when > self._now:
                self._now = when
                self.jumps += 1

    def advance_to(self, t: float) -> None:
        """Move the clock forward (never back); for tests that drive time by hand."""
        if t < self._now:
            raise LockstepError(f"virtual time cannot go back from {self._now!r} to {t!r}")
        self._now = float(t)

    def has_ready(self) -> bool:
        """True if a callback is ready or a timer is due now (the drain condition)."""
        if self._ready:
            return True
        sched = self._scheduled
        end = self._now + self._clock_resolution
        if not sched or sched[0]._when >= end:  # heap head: nothing later can be due
            return False
        return any(h._when < end and not h._cancelled for h in sched)

    async def drain(self) -> int:
        """Yield until nothing is ready and no timer is due; returns the loop iterations used."""
        for i in range(self.max_drain_iterations):
            await asyncio.sleep(0)
            if not self.has_ready():
                return i + 1
        raise LockstepError(
            f"drain did not settle within {self.max_drain_iterations} loop iterations at "
            f"t={self._now:.6f} s: some callback keeps rescheduling itself without waiting")

    def run_in_executor(self, executor: Any, func: Callable[..., T], *args: Any) -> asyncio.Future[T]:
        """Run the job inline: a thread would finish after an unknown amount of virtual time.
        The job takes no virtual time; its result (or exception) is in the returned future."""
        fut: asyncio.Future[T] = self.create_future()
        try:
            fut.set_result(func(*args))
        except BaseException as exc:  # noqa: BLE001 - delivered to the awaiting caller
            fut.set_exception(exc)
        return fut

    async def sleep_until(self, when: float) -> None:
        """Wake at exactly `when` (a call_at timer, not a delta that float maths could round)."""
        fut: asyncio.Future[None] = self.create_future()
        handle = self.call_at(when, _set_if_pending, fut)
        try:
            await fut
        finally:
            handle.cancel()


def _set_if_pending(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


def run(main: Coroutine[Any, Any, T], *, start_time: float = 0.0,
        deadlock_timeout_s: float = 5.0) -> T:
    """asyncio.run for lockstep: a fresh VirtualTimeLoop, run `main`, cancel leftovers, close."""
    loop = VirtualTimeLoop(start_time, deadlock_timeout_s=deadlock_timeout_s)
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            _cancel_all(loop)
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for t in tasks:
        t.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))


# ------------------------------------------------------------------------------- drivers


@dataclass
class DriverStats:
    """What a driver did: steps, drain effort (lockstep) or lateness (real time)."""

    steps: int = 0
    t_start: float = 0.0
    t_end: float = 0.0
    drain_iterations: int = 0
    max_drain_iterations: int = 0
    late_steps: int = 0          # real time: steps started more than one step late
    max_lateness_s: float = 0.0  # real time


StepHook = Callable[[int, float], Awaitable[None] | None]


def _check_step(plant: Steppable, step: float | None) -> float:
    dt = float(plant.dt if step is None else step)
    if not (math.isfinite(dt) and dt > 0):
        raise LockstepError(f"step must be a finite number > 0 s, got {step!r}")
    if abs(dt - plant.dt) > 1e-12 * max(1.0, plant.dt):
        raise LockstepError(f"step {dt!r} s differs from the plant's timestep {plant.dt!r} s: "
                            "the plant advances by its own timestep per step")
    return dt


async def _call_hook(hook: StepHook | None, k: int, t: float) -> None:
    if hook is not None:
        result = hook(k, t)
        if result is not None:
            await result


async def run_lockstep(plant: Steppable, devices: Sequence[SimDevice], until: float, *,
                       step: float | None = None, on_step: StepHook | None = None,
                       stop: Callable[[], bool] | None = None) -> DriverStats:
    """Step `plant` and `devices` in lockstep for `until` seconds of virtual time.

    Must run in a VirtualTimeLoop. t0 is the loop time at the call; step k happens at exactly
    t0 + k*step. The first pass (k = 0) only senses and drains (the initial state). `on_step`
    (k, t) runs after each drain (assertions, logging, scripted events; may be async); `stop()`
    ends the run early when it returns True.
    """
    loop = asyncio.get_running_loop()
    if not isinstance(loop, VirtualTimeLoop):
        raise LockstepError("run_lockstep needs a VirtualTimeLoop (sim_harness.virtual_loop.run); "
                            "use run_realtime on a normal loop")
    dt = _check_step(plant, step)
    n = int(math.floor(until / dt + 1e-9))
    t0 = loop.time()
    stats = DriverStats(t_start=t0, t_end=t0)
    for k in range(n + 1):
        t = t0 + k * dt
        await loop.sleep_until(t)
        if k > 0:
            for d in devices:
                d.actuate(plant)
            plant.step()
            stats.steps += 1
        for d in devices:
            d.sense(t, plant)
        used = await loop.drain()
        stats.drain_iterations += used
        stats.max_drain_iterations = max(stats.max_drain_iterations, used)
        stats.t_end = t
        await _call_hook(on_step, k, t)
        if stop is not None and stop():
            break
    return stats


async def run_realtime(plant: Steppable, devices: Sequence[SimDevice], until: float, *,
                       step: float | None = None, on_step: StepHook | None = None,
                       stop: Callable[[], bool] | None = None,
                       clock: Callable[[], float] | None = None) -> DriverStats:
    """The same per-step sequence paced on absolute deadlines of the loop's monotonic clock.

    A step that starts late is counted (late_steps, max_lateness_s) and not skipped: the plant
    keeps its own time, the wall clock only paces it. No drain: bytes travel over real ptys.
    """
    loop = asyncio.get_running_loop()
    now = clock or loop.time
    dt = _check_step(plant, step)
    n = int(math.floor(until / dt + 1e-9))
    t0 = now()
    stats = DriverStats(t_start=t0, t_end=t0)
    for k in range(n + 1):
        deadline = t0 + k * dt
        delay = deadline - now()
        if delay > 0:
            await asyncio.sleep(delay)
        else:
            await asyncio.sleep(0)
        late = now() - deadline
        stats.max_lateness_s = max(stats.max_lateness_s, late)
        if late > dt:
            stats.late_steps += 1
        if k > 0:
            for d in devices:
                d.actuate(plant)
            plant.step()
            stats.steps += 1
        for d in devices:
            d.sense(deadline, plant)
        stats.t_end = deadline
        await _call_hook(on_step, k, deadline)
        if stop is not None and stop():
            break
    return stats


def wall_clock() -> float:
    """Monotonic seconds, for real-time emulators that run outside an event loop's clock."""
    return time.monotonic()
