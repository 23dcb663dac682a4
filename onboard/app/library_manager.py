"""The plan library on the robot: load, check, index and install it between two ticks.

Indexing (nearest-plan search structure, one tracker per plan, warm-up) runs off the tick, in a
worker thread by default; installing is one assignment in the event loop, so a tick sees either
the old library or the new one, never a mix. A refused file changes nothing and is counted.
"""
from __future__ import annotations

import asyncio
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from onboard.app.counters import DaemonCounters
from onboard.app.rt import FlightGc
from onboard.app.tick import Decider
from onboard.control.tracker import PlanTracker
from onboard.core.phases import ARMED_PHASES
from onboard.core.safety import TailSafety
from onboard.plans.index import PlanIndex
from onboard.plans.records import Library, LibraryError
from onboard.plans.tlib import load_library

if TYPE_CHECKING:
    from onboard.config import RobotConfig

log = logging.getLogger("tailrightd")

Prepared = tuple[Library, PlanIndex, dict[int, PlanTracker]]
_WARM_UP_CALLS = 16


def warm_up(tracker: PlanTracker) -> None:
    """Run the law a few times at load: CPython 3.11 specialises a function's bytecode only
    after its first calls, which would otherwise be the first ticks after release. The internals
    it leaves are never read before a flight's first update."""
    q, z = tuple(tracker.q_ref), (0.0,) * tracker.nq
    for k in range(_WARM_UP_CALLS):
        tracker.update(k * tracker.t_end / _WARM_UP_CALLS, q, (0.0, 0.0, 0.0), z, z)
        tracker.target_error(q)


class LibraryManager:
    """The installed library (`library`, `path`) and the daemon's ways to change it."""

    def __init__(self, robot: RobotConfig, safety: TailSafety, decider: Decider, gc: FlightGc, counters: DaemonCounters,
                 load_in_thread: bool, loop: Callable[[], asyncio.AbstractEventLoop | None]) -> None:
        self.robot = robot
        self.safety = safety
        self.decider = decider
        self.gc = gc
        self.counters = counters
        self.load_in_thread = load_in_thread
        self._loop = loop
        self.library: Library | None = None
        self.path: Path | None = None

    def _armed(self) -> str:
        phase = self.decider.state.phase
        return phase.name if phase in ARMED_PHASES else ""

    def load(self, path: str | Path) -> Library:
        """Load and index a plan library now (blocking: start-up, tests). Raises LibraryError."""
        if self._armed():
            raise LibraryError(f"{path}: the library cannot change while {self._armed()}")
        prepared = self.index(Path(path), load_library(Path(path), robot=self.robot))
        self.install(Path(path), *prepared)
        return prepared[0]

    def load_configured(self, path: Path) -> None:
        if not path.is_file():
            log.warning("no plan library at paths.library = %s: arming stays refused until one is "
                        "uploaded", path)
            return
        try:
            self.load(path)
        except (LibraryError, ValueError, OSError) as exc:
            self.counters.library_errors += 1
            log.error("plan library refused: %s", exc)

    async def select(self, path: str | Path) -> str:
        """Switch to another library file (from the link); "" on success, else the reason."""
        if self._armed():
            self.counters.bad_commands += 1
            return f"library cannot change while {self._armed()} (disarm first)"
        try:
            prepared = await self._off_tick(lambda: self.index(Path(path), load_library(Path(path), robot=self.robot)))
        except (LibraryError, ValueError, OSError) as exc:
            self.counters.library_errors += 1
            log.warning("library %s refused: %s", path, exc)
            return str(exc)
        if self._armed():
            self.counters.bad_commands += 1
            return f"library cannot change while {self._armed()} (armed during loading)"
        self.install(Path(path), *prepared)
        return ""

    def check(self, library: Library) -> Prepared:
        """The daemon's own checks of a library that came over the link, before it becomes the
        active file (worker thread): what `index` refuses, nothing else does."""
        try:
            return self.index(None, library)
        except (LibraryError, ValueError):
            self.counters.library_errors += 1
            raise

    def install_checked(self, path: Path, prepared: Prepared | None, library: Library) -> str:
        """Install a library the link checked with `check` and wrote to `path` (on the loop);
        "" if installed, else why not."""
        if self._armed():
            self.counters.bad_commands += 1
            return f"armed ({self._armed()}) while it was checked"
        try:
            self.install(path, *(prepared if prepared is not None else self.index(path, library)))
        except (LibraryError, ValueError) as exc:
            self.counters.library_errors += 1
            return str(exc)
        return ""

    async def _off_tick(self, work: Callable[[], Prepared]) -> Prepared:
        if self.load_in_thread:
            return await asyncio.get_running_loop().run_in_executor(None, work)
        return work()

    def index(self, path: Path | None, library: Library) -> Prepared:
        """The library's plan index and trackers; a start pose the tail may not hold is refused
        (LibraryError naming `path`, if given, the plan and why)."""
        where = f"{path}: " if path is not None else ""
        index = PlanIndex.from_library(library)
        # Trackers are built at heading 0 once here: the release applies the heading to the
        # estimate instead (identical error), so release costs no precomputation.
        trackers = {}
        for plan, (pitch, yaw) in zip(library.plans, index.starts):
            problem = self.safety.pose_problem(float(pitch), float(yaw))
            if problem:      # prepare would hold the tail there
                raise LibraryError(f"{where}plan {plan.name!r}: start pose {problem}")
            try:
                trackers[id(plan)] = PlanTracker(plan, heading=0.0)
            except ValueError as exc:
                raise LibraryError(f"{where}plan {plan.name!r}: {exc}") from exc
        # The bytecode is shared by every tracker: one per layout (2-DoF / 3-DoF) warms all.
        for tracker in {tr.nq: tr for tr in trackers.values()}.values():
            warm_up(tracker)
        return library, index, trackers

    def install(self, path: Path, library: Library, index: PlanIndex, trackers: dict[int, PlanTracker]) -> None:
        self.library, self.path = library, path
        self.decider.index, self.decider.trackers = index, trackers
        self.gc.settle()
        log.info("library %s: %d plans for robot %s", path, len(library.plans), library.robot_name)
