"""tailrightd as its own OS process for real-time harness runs: `python -m onboard`'s own main(),
plus one harness hook that the production entry point does not have.

    python -m sim_harness.daemon_process --stats-out FILE -- --config onboard.yaml [tailrightd args]

  * Every control-loop cycle's (deadline, start, end) on the daemon's clock is kept and written
    to FILE as JSON when the daemon exits, with the three loops' final summaries: the loops'
    own LoopStats keep only a window, a benchmark of "a drop and 10 s after" needs them all.
Nothing else differs: transports, logger process, MAVLink link, signals and exit codes are
onboard.__main__'s.
"""
from __future__ import annotations

import argparse
import array
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from onboard import __main__ as entry
from onboard.app import daemon as daemon_module


class _Recorder:
    """Wraps one LoopStats.record: keeps every cycle, then calls the original."""

    def __init__(self, stats: Any) -> None:
        self.stats = stats
        self.period = float(stats.period)
        self.deadline = array.array("d")
        self.start = array.array("d")
        self.end = array.array("d")
        self._record = stats.record
        stats.record = self.record

    def record(self, deadline: float, started: float, finished: float) -> Any:
        self.deadline.append(deadline)
        self.start.append(started)
        self.end.append(finished)
        return self._record(deadline, started, finished)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_harness.daemon_process")
    ap.add_argument("--stats-out", type=Path, required=True)
    ap.add_argument("daemon_args", nargs=argparse.REMAINDER, help="-- then tailrightd's arguments")
    args = ap.parse_args(argv)
    rest = list(args.daemon_args)
    if rest[:1] == ["--"]:
        rest = rest[1:]


    held: dict[str, Any] = {}
    original_init = daemon_module.Daemon.__init__

    def init(self: Any, *a: Any, **kw: Any) -> None:
        original_init(self, *a, **kw)
        held["daemon"] = self
        held["control"] = _Recorder(self.stats["control"])

    daemon_module.Daemon.__init__ = init  # type: ignore[method-assign]
    rc = entry.main(rest)
    _write_stats(args.stats_out, held, rc)
    return rc


def _write_stats(path: Path, held: dict[str, Any], rc: int) -> None:
    d, rec = held.get("daemon"), held.get("control")
    out: dict[str, Any] = {"exit_code": rc}
    if d is not None and rec is not None:
        out["control"] = {"period_s": rec.period, "deadline": list(rec.deadline), "start": list(rec.start),
                          "end": list(rec.end)}
        out["summaries"] = {name: dataclasses.asdict(s.summary()) for name, s in d.stats.items()}
        out["counters"] = {k: v for k, v in vars(d.counters).items() if isinstance(v, int)}
        out["events"] = [[e.t, e.kind.name, e.detail] for e in d.events]
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out))
    tmp.replace(path)


if __name__ == "__main__":
    sys.exit(main())
