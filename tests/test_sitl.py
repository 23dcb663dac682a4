"""`tailright sitl` flown from MAVProxy, as a user would: upload a library, select it, prepare,
arm, release; the rig opens, the robot lands, the daemon disarms, the log appears and passes
`tailright review`, the robot is re-hung. Both ends are keyed by `tailright keygen --passphrase`
(the daemon drops unsigned commands, so every accepted command proves MAVProxy's key is ours).

Real time on a shared machine: a late daemon may fault (a motor reply past its 10 ms limit),
which is the daemon doing its job; the operator then disarms, as in the field, and retries
before the release. What is asserted is the routine, not the flight's quality.
"""
from __future__ import annotations

import dataclasses
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from host_tools import cli
from host_tools.drop import PAPER_SCENARIOS, plan_library
from onboard.records.logger import read_log
from tests.drop_fixtures import plan_cache  # noqa: F401 - the shared fixture
from tests.test_mavlink_mavproxy import MAVPROXY, MavProxy
from tests.test_upload_cli import _free_port

pytestmark = [pytest.mark.timeout(300),
              pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed (pip install MAVProxy)")]
REPO = Path(__file__).resolve().parents[1]
PHRASE = "practise-the-drop"


class Sitl:
    def __init__(self, args: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "host_tools.cli", "sitl", *args], cwd=REPO,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
        self.lines: queue.Queue[str] = queue.Queue()
        self.transcript: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, pattern: str, timeout: float = 60.0) -> re.Match[str]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.transcript.append(line)
            m = re.search(pattern, line)
            if m:
                return m
        raise AssertionError(f"sitl never printed /{pattern}/; output:\n" + "\n".join(self.transcript))

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.wait()


def _arm_until_armed(mp: MavProxy, attempts: int = 3) -> None:
    """prepare, then arm until the pre-arm checks pass (the tail needs a moment to reach its
    start pose and full length); a fault before the release is cleared by disarming."""
    for _ in range(attempts):
        mp.send("long MAV_CMD_USER_3 1 1.0")
        mp.expect("preparing")
        end = time.monotonic() + 30
        while time.monotonic() < end:
            mp.send("arm throttle")
            # MAVProxy prints a repeated STATUSTEXT once: the ACK line is what each attempt shows
            line = mp.expect_any(["-> ARMED", "ARM_DISARM: DENIED", "-> FAULT"], 5)
            if "-> ARMED" in line:
                return
            if "-> FAULT" in line:
                break
            time.sleep(0.5)
        mp.send("disarm")
        mp.expect("-> IDLE")
    raise AssertionError("never armed:\n" + "\n".join(mp.transcript[-40:]))


@pytest.mark.parametrize(("args", "says"), [
    (["--height", "0"], "--height 0 (allowed: 0.2..10 m)"),
    (["--key", "/nonexistent.key"], "no such file"),
    (["--gcs", "udp:127.0.0.1:14550"], "the ground station's address"),
    (["--gcs", "tcp:1.2.3.4:5"], "not a UDP address"),
    (["--robot", "no_such_robot"], "no_such_robot"),
])
def test_sitl_bad_arguments_are_one_line_and_status_2(tmp_path: Path, capsys, args: list[str], says: str):
    assert cli.main(["sitl", "-o", str(tmp_path / "s"), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tailright sitl: ") and says in err and err.count("\n") == 1, err


def test_sitl_full_routine_from_mavproxy_with_passphrase_signing(tmp_path: Path, plan_cache, capsys):
    sc = dataclasses.replace(PAPER_SCENARIOS["a1-exp"], tail_mass_scale=1.0)
    library = plan_library(sc, tmp_path / "a1.tlib", plan_cache)
    key = tmp_path / "robot.key"
    assert cli.main(["keygen", "-o", str(key), "--passphrase", PHRASE]) == 0
    gcs_port = _free_port()
    sitl = Sitl(["-o", str(tmp_path / "sitl"), "--gcs", f"127.0.0.1:{gcs_port}", "--port", "0", "--key", str(key),
                 "--rehang-s", "1", "--init-ypr", "0,30,30", "--height", "1.0"], tmp_path)
    mp = None
    try:
        robot_port = int(sitl.expect(r"sends to 127\.0\.0\.1:\d+ and listens on 127\.0\.0\.1:(\d+)", 60).group(1))
        mp = MavProxy(f"udpin:127.0.0.1:{gcs_port}", tmp_path)
        mp.expect("Detected vehicle 1:1", 60)              # system 1, component 1: the vehicle itself
        mp.send(f"signing key {PHRASE}")
        mp.expect("Setup signing key")
        mp.send(f"ftp put {library} slot1.tlib")
        mp.expect("Sent file of length", 60)
        mp.send("long MAV_CMD_USER_2 1")                   # select library slot 1
        mp.expect("library slot1 active", 30)
        for _attempt in range(3):
            _arm_until_armed(mp)
            mp.send("long MAV_CMD_USER_1")                 # release: the rig opens
            if "ACCEPTED" in mp.expect_any(["USER_1: ACCEPTED", "USER_1: DENIED"], 10):
                break
            mp.send("disarm")                              # faulted while held: clear it, start over
            mp.expect("-> IDLE")
        sitl.expect("drop 1: released")
        sitl.expect("drop 1: landed", 20)
        if "-> FAULT" in mp.expect_any(["-> IDLE", "-> FAULT"], 30):
            mp.send("disarm")                              # a late daemon faulted: the operator clears it
            mp.expect("-> IDLE", 10)
        log = Path(sitl.expect(r"drop 1: log written: (\S+)", 30).group(1))
        sitl.expect("re-hung at yaw 0 pitch 30 roll 30 deg, 1 m", 20)
        # a second ground station beside MAVProxy, sending to the robot's port, signed with the same key
        assert cli.main(["upload", str(library), "--to", f"127.0.0.1:{robot_port}", "--key", str(key),
                         "--slot", "2"]) == 0
        mp.expect("library slot2 active", 10)              # MAVProxy sees the robot's notice too
    finally:
        if mp is not None:
            mp.close()
        rc = sitl.stop()
    assert rc == 0, "\n".join(sitl.transcript)
    assert "stopped after 1 drop(s)" in sitl.expect("stopped after", 5).string
    flight = read_log(log)
    assert flight.complete and [m["event"] for m in flight.messages["/phase"]][:2] == ["armed", "release"]
    assert (log.parent / "sim_ground_truth.json").is_file()
    capsys.readouterr()
    assert cli.main(["review", str(log)]) == 0
    review = capsys.readouterr().out
    assert "LOG INCOMPLETE" not in review and "release" in review and "touchdown" in review
