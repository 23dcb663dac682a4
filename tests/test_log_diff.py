"""host_tools.log_diff: equal logs compare equal, a changed drop is named by channel and field."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from host_tools import log_diff
from tests.test_review import DropSpec, generate_drop


def test_the_same_drop_is_equal_and_another_differs(tmp_path: Path, capsys) -> None:
    a = generate_drop(tmp_path / "a", DropSpec(duration=1.5))
    b = generate_drop(tmp_path / "b", DropSpec(duration=1.5))
    c = generate_drop(tmp_path / "c", replace(DropSpec(duration=1.5), seed=1))
    assert log_diff.main([str(a), str(b)]) == 0
    assert "all messages equal" in capsys.readouterr().out
    assert log_diff.main([str(a), str(c)]) == 1
    out = capsys.readouterr().out
    assert "logs differ" in out and "/imu" in out and "DIFFERENT" in out
    diffs = {d.topic: d for d in log_diff.compare(a, c)}
    assert not diffs["/imu"].equal and diffs["/session"].equal


def test_an_unreadable_file_is_one_line_and_status_2(tmp_path: Path, capsys) -> None:
    assert log_diff.main([str(tmp_path / "missing.mcap"), str(tmp_path / "other.mcap")]) == 2
    assert capsys.readouterr().err.startswith("log_diff: ")
