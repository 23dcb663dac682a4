"""`python -m onboard` as its own OS process, as systemd runs it, against the harness's devices.

The harness's emulator set is served on pseudo-terminals (sim_harness.emulators.realtime_ports):
the LPMS-BE1 on one, the two AK60-6 and the VESC behind an emulated SLCAN USB-CAN adapter on
another (python-can's `slcan` interface in the daemon), driven in real time over a plant that
rests on the bench; a datagram socket plays systemd's notify socket. The test checks READY=1,
a regular WATCHDOG=1, then SIGTERM: STOPPING=1, exit code 0, both motors told EXIT_MOTOR_MODE
(the tail goes limp) and the VESC left at zero current.
"""
from __future__ import annotations

import asyncio
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from host_tools.benchmarks.daemon_tick import DropScript, ScriptedPlant
from onboard.config import load_onboard
from sim_harness.emulators import EmulatorSet, realtime_ports
from sim_harness.virtual_loop import run_realtime
from tests.daemon_rig import NotifySocket

pytestmark = pytest.mark.timeout(60)
REPO = Path(__file__).resolve().parents[1]


def write_config(tmp: Path, imu_port: str, can_port: str) -> Path:
    """A copy of firmware_cfg with the device addresses (and 100 Hz loops) of this bench."""
    cfg_dir = tmp / "cfg"
    shutil.copytree(REPO / "firmware_cfg", cfg_dir)
    onboard = cfg_dir / "onboard.yaml"
    doc = yaml.safe_load(onboard.read_text())
    doc["can"].update(interface="slcan", channel=can_port)
    doc["loops"].update(control_hz=100, telemetry_hz=50, health_hz=10)
    doc["link"]["telemetry_hz"] = 10
    doc["timeouts"].update(imu_silence_s=0.05, motor_reply_s=0.05)
    doc["paths"] = {"library": str(tmp / "active.tlib"), "library_dir": str(tmp),
                    "log_dir": str(tmp / "logs"), "param_file": str(tmp / "params.yaml")}
    onboard.write_text(yaml.safe_dump(doc))
    imu = cfg_dir / "devices" / "lpms_be1.yaml"
    doc = yaml.safe_load(imu.read_text())
    doc.update(port=imu_port, stream_rate_hz=100, rate_tolerance=0.2)
    imu.write_text(yaml.safe_dump(doc))
    return onboard


def test_sigterm_stops_cleanly_tail_limp_vesc_released(tmp_path):
    async def main() -> None:
        emus = EmulatorSet.from_config(load_onboard(), clock=time.monotonic)
        emus.legs = None
        ports = realtime_ports(emus)
        config = write_config(tmp_path, ports.lpms.slave_path, ports.can.slave_path)
        cfg = load_onboard(config)
        motors, vesc = emus.tail.motors, emus.vesc
        ports.start()
        plant = ScriptedPlant(DropScript(drop_at=math.inf), cfg.robot.tail.length_range)
        stop = asyncio.Event()
        sensors = asyncio.get_running_loop().create_task(
            run_realtime(plant, emus.devices, 50.0, stop=stop.is_set))
        notify = NotifySocket(tmp_path / "notify")
        env = dict(os.environ, NOTIFY_SOCKET=str(notify.path), PYTHONPATH=str(REPO),
                   TAILRIGHT_CONFIG_DIR=str(config.parent))
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "onboard", "--config", str(config), "--without-legs",
            "--rt-priority", "0", "--no-mlock", "--no-logger", "--log-level", "INFO",
            env=env, stderr=asyncio.subprocess.PIPE)
        try:
            end = time.monotonic() + 30
            while not notify.times("READY=1"):
                assert proc.returncode is None, (await proc.stderr.read()).decode()
                assert time.monotonic() < end, "no READY=1"
                await asyncio.sleep(0.02)
            t_ready = time.monotonic()
            while len([t for t in notify.times("WATCHDOG=1") if t > t_ready]) < 3:
                assert time.monotonic() < t_ready + 5, "no regular WATCHDOG=1"
                await asyncio.sleep(0.02)
            assert all(m.motor_mode for m in motors)
            commands_before = [m.counters.commands for m in motors]
            await asyncio.sleep(0.3)
            # The control loop commands both motors at its rate (damping in IDLE).
            assert all(m.counters.commands - c >= 15 for m, c in zip(motors, commands_before))
            vesc_commands = vesc.counters.can_commands
            proc.send_signal(signal.SIGTERM)
            code = await asyncio.wait_for(proc.wait(), 10)
            stderr = (await proc.stderr.read()).decode()
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            stop.set()
            await sensors
        assert code == 0, stderr
        assert notify.times("STOPPING=1"), notify.poll()
        assert not any(m.motor_mode for m in motors), "EXIT_MOTOR_MODE not received"
        # the last command before FD: zero gains, zero torque (to the 12-bit code)
        assert all(m.command.kp == 0.0 and m.command.kd == 0.0 and abs(m.command.t_ff) < 0.01 for m in motors)
        # zero current at the end (the emulator calls it "release": it coasts); that shutdown
        # releases a VESC that was driving is checked in test_daemon_startup
        assert vesc.counters.can_commands > vesc_commands
        assert vesc.mode == "release" and vesc.setpoint == 0.0
        assert "stopped: tail limp, VESC released" in stderr
        ports.close()
        notify.close()

    asyncio.run(asyncio.wait_for(main(), 50))


def test_bad_config_exits_78_with_the_key(tmp_path):
    bad = tmp_path / "onboard.yaml"
    text = (REPO / "firmware_cfg" / "onboard.yaml").read_text().replace("control_hz: 500", "control_hz: -1")
    bad.write_text(text.replace("robot: robots/", f"robot: {REPO}/firmware_cfg/robots/")
                   .replace("devices/", f"{REPO}/firmware_cfg/devices/"))
    out = subprocess.run([sys.executable, "-m", "onboard", "--config", str(bad)], capture_output=True,
                         text=True, timeout=30, cwd=REPO)
    assert out.returncode == 78
    assert "loops.control_hz" in out.stderr and "-1" in out.stderr
