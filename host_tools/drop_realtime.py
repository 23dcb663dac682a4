"""The simulated drop in REAL TIME, with the daemon as its own OS process (hardware-in-the-loop
without the hardware).

    run_drop_realtime(Scenario(...), "runs/rt", linger_s=10.0)

The daemon runs the production configuration (firmware_cfg copied into OUT/robot/cfg) except
the device addresses and the robot's storage: the LPMS on a pseudo-terminal, the CAN bus
through python-can's `slcan` interface on another (the harness's SLCAN adapter emulator, with
both AK60-6 and the VESC behind it), the A1 leg board on a loopback UDP port (the daemon's
production UdpTransport, bound and connected as on the robot, a free port per run), the MAVLink
link on a UDP port of localhost, its own MCAP logger process. It is started as `python -m sim_harness.daemon_process -- --config ...`, which
is `python -m onboard` plus a record of every control cycle's timing for the benchmark.

The harness side is the same world as in lockstep (MuJoCo plant in the rig, the emulators)
driven by virtual_loop.run_realtime at 1 kHz on the wall clock; the operator is a ground station
on MAVLink: `tailright upload`'s upload_library (in its own process, as from another machine),
then prepare (MAV_CMD_USER_3), then ARM commands until the pre-arm checks pass, then the rig
opens. The daemon commands the legs itself (flight posture, landing PD) over the leg link.

Times: the daemon and the harness both read CLOCK_MONOTONIC, so the daemon's event times and
the harness's ground truth are on one clock.

Scheduling: the daemon runs as in production, its control thread on SCHED_FIFO (priority
DAEMON_RT_PRIORITY), and the harness's physics thread stands in for the devices' own processors
on SCHED_FIFO just below it (HARNESS_RT_PRIORITY); both fall back to the normal scheduler where
that is not permitted (the summary says which). Why: at normal priority a busy machine (a test
run, a sweep) delays the emulated motors' replies past the daemon's 10 ms reply timeout and the
drop ends in a MOTOR_TIMEOUT fault, which is the daemon doing its job on devices that are not
keeping real time.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import yaml
from pymavlink import mavutil

from host_tools.drop import (RIG_SETTINGS, DropMonitor, DropResult, DropSummary, Scenario, build_world,
                              count_false_events, drop_config, label_flown_plan, log_metrics, plan_library)
from host_tools.upload import upload_in_own_process
from onboard.app.rt import set_fifo
from onboard.config import load_onboard
from onboard.core.phases import EventKind
from sim_harness.emulators import realtime_ports
from sim_harness.virtual_loop import run_realtime

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 30.0
ARM_TIMEOUT_S = 30.0
DAEMON_RT_PRIORITY = 50      # tailrightd's default (systemd/tailright.service grants it)
HARNESS_RT_PRIORITY = 45     # the emulated devices: below the daemon, above everything else


@contextlib.contextmanager
def harness_priority(priority: int = HARNESS_RT_PRIORITY) -> Iterator[str]:
    """The calling (physics) thread on SCHED_FIFO for the block, if permitted; yields what it got."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    step = set_fifo(priority)
    try:
        yield f"harness {'SCHED_FIFO ' + str(priority) if step.ok else 'normal scheduler: ' + step.detail}"
    finally:
        if step.ok:
            os.sched_setscheduler(0, before[0], before[1])


async def stop_process(proc: Any, grace_s: float = 15.0) -> None:
    """SIGTERM (the daemon's clean stop) unless it has exited; SIGKILL after `grace_s`."""
    if proc.returncode is None:
        proc.send_signal(signal.SIGTERM)
    try:
        await asyncio.wait_for(proc.wait(), grace_s)
    except asyncio.TimeoutError:
        proc.kill()
        await proc.wait()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(scenario: Scenario, state: Path, imu_port: str, can_port: str, link_port: int,
                 link_url: str | None = None, legs_port: int | None = None) -> Path:
    """firmware_cfg copied to state/cfg with this run's addresses, storage and rig settings
    (the link on udpin:127.0.0.1:link_port unless `link_url` is given; the leg link to
    127.0.0.1:legs_port when given)."""
    cfg_dir = state / "cfg"
    if cfg_dir.exists():
        shutil.rmtree(cfg_dir)
    shutil.copytree(REPO / "firmware_cfg", cfg_dir)
    onboard = cfg_dir / "onboard.yaml"
    doc = yaml.safe_load(onboard.read_text())
    robot = scenario.robot_config()
    robot_file = Path(scenario.robot)
    doc["robot"] = str(robot_file.resolve()) if robot_file.suffix in (".yaml", ".yml") else f"robots/{robot.name}.yaml"
    doc["can"].update(interface="slcan", channel=can_port)
    doc["paths"] = {"library": str(state / "library" / "active.tlib"), "library_dir": str(state / "library"),
                    "log_dir": str(state / "logs"), "param_file": str(state / "params.yaml")}
    doc["link"]["url"] = link_url or f"udpin:127.0.0.1:{link_port}"
    for dotted, value in {**RIG_SETTINGS.get(robot.name, {}), **dict(scenario.config_overrides)}.items():
        section, _, key = dotted.partition(".")
        if section not in doc or not isinstance(doc[section], dict):
            raise ValueError(f"config override {dotted!r}: the real-time run sets onboard.yaml sections only")
        doc[section][key] = value
    onboard.write_text(yaml.safe_dump(doc))
    imu = cfg_dir / "devices" / "lpms_be1.yaml"
    idoc = yaml.safe_load(imu.read_text())
    idoc["port"] = imu_port
    imu.write_text(yaml.safe_dump(idoc))
    if legs_port is not None:
        legs = cfg_dir / "devices" / "a1_lowlevel.yaml"
        ldoc = yaml.safe_load(legs.read_text())
        ldoc.update(robot_ip="127.0.0.1", robot_port=legs_port, local_ip="127.0.0.1", local_port=0)
        legs.write_text(yaml.safe_dump(ldoc))
    for d in ("library", "logs"):
        (state / d).mkdir(parents=True, exist_ok=True)
    return onboard


class _GroundStation:
    """The operator's side over MAVLink, in a thread (pymavlink blocks): upload, prepare, arm."""

    def __init__(self, library: Path, port: int, height: float) -> None:
        self.library, self.port, self.height = library, port, height
        self.upload_text = ""
        self.armed_at: float | None = None
        self.error = ""
        self.refusals: list[str] = []
        self.thread = threading.Thread(target=self._run, name="ground-station", daemon=True)

    def _run(self) -> None:
        # This thread takes the GIL from the physics thread; preempted by a busy machine while
        # holding it, it would stall the (real-time) physics thread behind it: keep it real-time too.
        set_fifo(HARNESS_RT_PRIORITY - 1)
        try:
            r = upload_in_own_process(self.library, f"udpout:127.0.0.1:{self.port}", timeout=60.0)
            self.upload_text = (f"{self.library.name} uploaded over MAVLink FTP to {r.remote_name}: {r.size} bytes, "
                                f"{r.seconds:.1f} s; robot: {r.robot_message}")
            self._arm()
        except Exception as exc:  # noqa: BLE001 - reported in the summary
            self.error = f"{type(exc).__name__}: {exc}"

    def _arm(self) -> None:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=255, source_component=190)
        try:
            end = time.monotonic() + ARM_TIMEOUT_S
            target = None
            while time.monotonic() < end:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                if target is None:
                    hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
                    if hb is not None and hb.type != mavutil.mavlink.MAV_TYPE_GCS:
                        target = (hb.get_srcSystem(), hb.get_srcComponent())
                        self._prepare(conn, target)
                    continue
                conn.mav.command_long_send(target[0], target[1], mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                           0, 1, 0, 0, 0, 0, 0, 0)
                ack = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
                while ack is not None and (ack.get_type() == "STATUSTEXT"
                                           or ack.result == mavutil.mavlink.MAV_RESULT_IN_PROGRESS):
                    if ack.get_type() == "STATUSTEXT":
                        self.refusals.append(str(ack.text))
                    ack = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=1.0)
                if ack is not None and ack.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM \
                        and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
                    if self._armed_heartbeat(conn, target):
                        self.armed_at = time.monotonic()
                        return
                    # accepted but not armed (refused at the tick, or a fault right after arming,
                    # e.g. a reply timeout on a loaded host): disarm clears a FAULT, then try again
                    self.refusals.append("accepted, then not armed: disarmed to retry")
                    conn.mav.command_long_send(target[0], target[1], mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                               0, 0, 0, 0, 0, 0, 0, 0)
                    time.sleep(0.2)
                    self._prepare(conn, target)          # again: to the start pose, extended
                time.sleep(0.2)
            self.error = "not armed within %.0f s: %s" % (ARM_TIMEOUT_S, (self.refusals or ["no answer"])[-1])
        finally:
            conn.close()


    def _prepare(self, conn: Any, target: tuple[int, int]) -> None:
        """MAV_CMD_USER_3 param1 = 1, param2 = the drop height: the tail to its start pose,
        extended, so the pre-arm checks can pass."""
        conn.mav.command_long_send(target[0], target[1], mavutil.mavlink.MAV_CMD_USER_3, 0, 1, self.height,
                                   0, 0, 0, 0, 0)

    @staticmethod
    def _armed_heartbeat(conn: Any, target: tuple[int, int], timeout: float = 2.5) -> bool:
        """ACCEPTED means the pre-arm checks passed when the command came; the next tick decides
        (and may refuse): wait for a HEARTBEAT that says armed."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if hb is None or (hb.get_srcSystem(), hb.get_srcComponent()) != target:
                continue
            return bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        return False


class _RealtimeMonitor(DropMonitor):
    """DropMonitor with a remote operator (the daemon is another process)."""

    def __init__(self, *a: Any, station: _GroundStation, proc: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.station, self.proc = station, proc

    def on_step(self, k: int, t: float) -> None:
        super().on_step(k, t)
        if self.proc.returncode is not None and not self.finished:
            self.s.arm_refused = self.s.arm_refused or f"daemon exited with {self.proc.returncode}"
            self.finished = True

    def _operator(self, t: float) -> None:
        st = self.station
        if st.error:
            self.s.arm_refused = st.error
            self.finished = True
        elif st.armed_at is not None and self.stage != "armed":
            self.stage, self.t_armed = "armed", t
        elif self.stage == "armed" and t - self.t_armed >= self.scenario.hold_s:
            self.world.rig.release(t)
            self.s.release_t, self.s.released = t, True
            self.stage = "falling"


async def _run(scenario: Scenario, out_dir: Path, library: Path, summary: DropSummary, linger_s: float,
               until_s: float) -> tuple[DropResult, dict[str, Any]]:
    state = out_dir / "robot"
    if state.exists():
        shutil.rmtree(state)
    state.mkdir(parents=True)
    world = build_world(drop_config(scenario, state), scenario, time.monotonic, lockstep=False)
    ports = realtime_ports(world.emulators)
    port = free_udp_port()
    config = write_config(scenario, state, ports.lpms.slave_path, ports.can.slave_path, port,
                          legs_port=None if ports.legs is None else ports.legs.port)
    cfg = load_onboard(config)
    shutil.copyfile(library, state / "upload.tlib")
    ports.start()
    stats_path = state / "daemon_stats.json"
    env = dict(os.environ, PYTHONPATH=str(REPO), TAILRIGHT_CONFIG_DIR=str(config.parent))
    env.pop("NOTIFY_SOCKET", None)
    err = open(state / "daemon.stderr", "wb")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sim_harness.daemon_process", "--stats-out", str(stats_path), "--",
        "--config", str(config), *(("--without-legs",) if ports.legs is None else ()),
        "--rt-priority", str(DAEMON_RT_PRIORITY), "--no-mlock",
        "--log-level", "INFO",
        env=env, stderr=err)
    station = _GroundStation(state / "upload.tlib", port, scenario.height)
    monitor = _RealtimeMonitor(scenario, world, None, None, summary, cfg, linger_s=linger_s,
                               station=station, proc=proc)
    station.thread.start()
    try:
        with harness_priority() as got:
            summary.scheduling = got
            await run_realtime(world.plant, world.devices, until_s, on_step=monitor.on_step,
                               stop=lambda: monitor.finished)
    finally:
        await stop_process(proc)
        err.close()
        ports.close()
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {"exit_code": proc.returncode}
    summary.upload = station.upload_text or station.error
    events = [_Ev(t, kind, detail) for t, kind, detail in stats.get("events", [])]
    monitor.record_events(events)   # type: ignore[arg-type]
    summary.false_events = count_false_events(summary)
    summary.counters = stats.get("counters", {})
    summary.loops = {name: _loop_ms(s) for name, s in stats.get("summaries", {}).items()}
    summary.torque_limit_nm = tuple(float(x) for x in cfg.robot.tail.torque_limit)
    logs = sorted((state / "logs").glob("*.mcap"))
    log_path = None
    if logs:
        log_path = out_dir / "flight.mcap"
        log_path.unlink(missing_ok=True)
        shutil.move(str(logs[0]), log_path)
        summary.log = str(log_path)
    log_metrics(summary, log_path)
    if summary.release_t is not None:
        (out_dir / "sim_ground_truth.json").write_text(json.dumps(monitor.ground_truth_file()) + "\n")
    return DropResult(summary, out_dir, log_path, daemon_stats=stats), stats


class _Ev:
    """A daemon event read back from the process's stats file (onboard.core.phases.Event fields)."""

    def __init__(self, t: float, kind: str, detail: str) -> None:
        self.t, self.kind, self.detail = float(t), EventKind[kind], detail


def _loop_ms(s: dict[str, Any]) -> dict[str, float]:
    out = {k: float(v) for k, v in s.items() if k in ("cycles", "overruns", "skipped")}
    for key, v in s.items():
        if key not in out:
            out[f"{key}_ms"] = round(float(v) * 1e3, 4)
    return out


def control_timing(stats: dict[str, Any], t_from: float = -np.inf, t_to: float = np.inf) -> dict[str, float]:
    """Lateness percentiles (s) and overruns of the daemon's control cycles in [t_from, t_to]."""
    c = stats["control"]
    deadline, start, end = (np.asarray(c[k]) for k in ("deadline", "start", "end"))
    keep = (start >= t_from) & (start <= t_to)
    late = (start - deadline)[keep]
    over = (end > deadline + c["period_s"])[keep]
    if late.size == 0:
        return {"cycles": 0}
    return {"cycles": int(late.size), "lateness_p50": float(np.percentile(late, 50)),
            "lateness_p99": float(np.percentile(late, 99)), "lateness_max": float(late.max()),
            "overruns": int(over.sum()), "period": float(c["period_s"]),
            "work_p99": float(np.percentile((end - start)[keep], 99))}


def run_drop_realtime(scenario: Scenario, out_dir: str | Path, *, library: str | Path | None = None,
                      plan_cache: str | Path | None = None, linger_s: float = 10.0,
                      until_s: float = 120.0) -> DropResult:
    """One real-time drop (module docstring); `linger_s` of real time after the stand check."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = scenario.robot_config()
    summary = DropSummary(scenario.name, robot.name, tuple(scenario.init_ypr_deg), scenario.height, scenario.tail,
                          scenario.seed, scenario.tail_mass_scale, scenario.inertia_scale)
    lib = Path(library) if library is not None else plan_library(
        scenario, out_dir / "plan.tlib", Path(plan_cache) if plan_cache is not None else None)
    result, stats = asyncio.run(_run(scenario, out_dir, lib, summary, linger_s, until_s))
    label_flown_plan(summary, lib)
    t_from = (summary.release_t - 1.0) if summary.release_t is not None else -np.inf
    if "control" in stats:
        timing = control_timing(stats, t_from)
        summary.loops["control (drop + after)"] = {k: (round(v * 1e3, 4) if k.startswith(("lateness", "work", "period"))
                                                       else v) for k, v in timing.items()}
    result.daemon_stats = stats
    summary.wall_s = time.perf_counter() - t0
    summary.virtual_s = summary.wall_s
    (out_dir / "summary.json").write_text(json.dumps(summary.as_dict(), indent=1, allow_nan=False) + "\n")
    return result


__all__ = ["run_drop_realtime", "control_timing", "write_config"]
