"""Compare two tailright MCAP logs message by message: `python -m host_tools.log_diff A.mcap B.mcap`.

A refactor that must not change what the robot does shows it here: per channel the message count
and, for every field that differs, the largest difference (numbers) or the first unequal pair
(anything else); metadata (creation time, paths) is not compared. Exit status 0 when every
message of every channel is equal, 1 when not, 2 when a file cannot be read.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from onboard.records.logger import read_log


@dataclass
class ChannelDiff:
    topic: str
    count_a: int
    count_b: int
    fields: dict[str, Any] = field(default_factory=dict)   # field -> largest |a - b| or (a, b)

    @property
    def equal(self) -> bool:
        return self.count_a == self.count_b and not self.fields


def _flat(msg: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in msg.items():
        if isinstance(value, dict):
            yield from _flat(value, f"{prefix}{key}.")
        elif isinstance(value, list):
            for i, item in enumerate(value):
                yield f"{prefix}{key}[{i}]", item
        else:
            yield prefix + key, value


def _field_diff(a: Any, b: Any) -> Any:
    """|a - b| for numbers (NaN = NaN, inf = inf), else the pair; None when equal."""
    if a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)):
        return None
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        d = abs(a - b)
        return math.inf if math.isnan(d) else d
    return (a, b)


def compare_channel(topic: str, a: list[dict[str, Any]], b: list[dict[str, Any]]) -> ChannelDiff:
    out = ChannelDiff(topic, len(a), len(b))
    for x, y in zip(a, b):
        fx, fy = dict(_flat(x)), dict(_flat(y))
        for key in fx.keys() | fy.keys():
            d = _field_diff(fx.get(key), fy.get(key))
            if d is None:
                continue
            old = out.fields.get(key)
            if isinstance(d, tuple):
                out.fields.setdefault(key, d)
            elif not isinstance(old, (int, float)) or d > old:
                out.fields[key] = d
    return out


def compare(path_a: Path, path_b: Path) -> list[ChannelDiff]:
    a, b = read_log(path_a), read_log(path_b)
    return [compare_channel(t, a.messages.get(t, []), b.messages.get(t, []))
            for t in sorted(set(a.messages) | set(b.messages))]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m host_tools.log_diff", description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    args = p.parse_args(argv)
    try:
        diffs = compare(args.a, args.b)
    except (OSError, ValueError) as exc:
        print(f"log_diff: {exc}", file=sys.stderr)
        return 2
    for d in diffs:
        state = "equal" if d.equal else f"DIFFERENT {json.dumps(d.fields, default=str)[:400]}"
        print(f"{d.topic}: {d.count_a} vs {d.count_b} messages, {state}")
    same = all(d.equal for d in diffs)
    print("all messages equal" if same else "logs differ")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
