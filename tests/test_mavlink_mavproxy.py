"""MAVProxy, headless, against the real link: parameters, FTP put and list, arming with a refusal.

MAVProxy reads its commands from stdin; each step waits for MAVProxy's own output line before the
next command is typed, so the test follows the conversation instead of sleeping.
"""
from __future__ import annotations

import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from tests.mavlink_harness import Daemon, library_bytes, make_cfg, run_link

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
pytestmark = pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                                reason="MAVProxy not installed (pip install MAVProxy)")


class MavProxy:
    def __init__(self, master: str, cwd: Path, modules: str = "param,ftp,cmdlong,arm,signing") -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master={master}", "--no-state", "--target-system=1",
             "--target-component=1", f"--default-modules={modules}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd)
        self.lines: queue.Queue[str] = queue.Queue()
        self.transcript: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, text: str, timeout: float = 15.0) -> str:
        return self.expect_any([text], timeout)

    def expect_any(self, texts: list[str], timeout: float = 15.0) -> str:
        """The first line MAVProxy prints that contains one of `texts`."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.transcript.append(line)
            if any(text in line for text in texts):
                return line
        raise AssertionError(f"MAVProxy never printed one of {texts!r}; transcript:\n" + "\n".join(self.transcript))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        try:
            self.send("exit")
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()


def test_mavproxy_params_and_ftp(tmp_path: Path):
    cfg = make_cfg(tmp_path)
    lib = tmp_path / "lib.tlib"
    data = library_bytes(2, 20)
    lib.write_bytes(data)

    def client(addr):
        mp = MavProxy(f"udpout:{addr[0]}:{addr[1]}", tmp_path)
        try:
            mp.expect("Received 13 parameters", 30)
            mp.send("param show DET_TD_ACC_G")
            before = mp.expect("DET_TD_ACC_G")
            mp.send("param set DET_TD_ACC_G 2.7")
            time.sleep(0.5)
            mp.send("param show DET_TD_ACC_G")
            after = mp.expect("DET_TD_ACC_G")
            mp.send(f"ftp put {lib} slot1.tlib")
            sent = mp.expect("Sent file of length")
            mp.send("ftp list")
            listed = mp.expect("slot1.tlib")
            daemon.failing = ("tail_at_start_pose",)
            mp.send("arm throttle")
            refusal = mp.expect("arm refused")
            daemon.failing = ()
            mp.send("arm throttle")
            mp.expect("ACCEPTED")
            return before, after, sent, listed, refusal
        finally:
            mp.close()

    daemon = Daemon()
    before, after, sent, listed, refusal = run_link(cfg, daemon, client, timeout=90)
    assert "tail_at_start_pose" in refusal and daemon.armed
    assert float(before.split()[-1]) == 2.5 and float(after.split()[-1]) == pytest.approx(2.7, abs=1e-6)
    assert f"length {len(data)}" in sent and listed.split() == ["slot1.tlib", str(len(data))]
    assert (Path(cfg.paths.library_dir) / "slot1.tlib").read_bytes() == data
    assert yaml.safe_load(Path(cfg.paths.param_file).read_text()) == {"detector.touchdown_accel_g": 2.7}
