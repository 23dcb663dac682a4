"""`tailright sitl`: the robot hanging in its drop rig, in real time, for a ground station to fly.

    tailright sitl [--robot a1_tail] [--init-ypr 0,30,30] [--height 1.0] [--gcs 127.0.0.1:14550]
                   [--port 14555] [--key FILE] [--library FILE] [--rehang-s 5] [-o runs/sitl]

The unchanged daemon (`python -m onboard`, production configuration but for the device
addresses and the storage, as `tailright drop --realtime` runs it) on the emulated devices (LPMS
on a pty, SLCAN adapter with both AK60-6 and the VESC on another, the A1 leg board on a loopback
UDP port, commanded by the daemon's own leg link) and the MuJoCo plant, in real
time, until Ctrl-C. Its MAVLink goes through a relay (host_tools.sitl_relay) that sends to the
ground station address (127.0.0.1:14550 by default, where QGroundControl and MAVProxy listen)
and listens on 127.0.0.1:--port (14555) for anyone who talks to the robot first
(`tailright upload --to 127.0.0.1`, `mavproxy.py --master=udpout:127.0.0.1:14555`).

From the ground station: upload a library (MAVLink FTP, then MAV_CMD_USER_2 to select it),
prepare (MAV_CMD_USER_3 1 [height]), arm, release (MAV_CMD_USER_1): the rig opens when the
daemon accepts the release, the robot falls, lands and stands; the daemon disarms itself
stance_time_s after touch-down and its log closes. Re-hang: --rehang-s seconds (5) after the
daemon is back in IDLE following a landing (after a FAULT: once the operator disarms, which
also closes the log), the rig takes the robot back at the starting attitude and height (the tail and legs
as they are); the log of the drop is then moved to OUT/drop-N/flight.mcap with the simulator's
ground truth beside it (sim_ground_truth.json, for `tailright review`). Then prepare and arm again.

Exit status: 0 after Ctrl-C (or SIGTERM), 1 if the daemon exited on its own, 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

from host_tools.plan import parse_ypr
from host_tools.link_address import AddressError, parse_address
from onboard.config import ConfigError

DAEMON_COMPONENT = 1
START_TIMEOUT_S = 60.0
_IDLE, _FAULT = 0, 5              # onboard.core.phases.Phase numbers (HEARTBEAT custom_mode)
_AIRBORNE = (2, 3)                 # FLIGHT, RETRACT


def say(text: str) -> None:
    print(f"sitl: {text}", flush=True)


class SitlRig:
    """The harness's side of each physics step: the rig, re-hangs (the daemon commands the legs)."""

    def __init__(self, world: Any, relay: Any, scenario: Any, out: Path, rehang_s: float) -> None:
        self.world, self.relay, self.scenario, self.out, self.rehang_s = world, relay, scenario, out, rehang_s
        self.stage = "hanging"
        self.drops = 0
        self.t_offset: float | None = None
        self._released_t = self._landed_t = self._idle_since = None
        self._releases_seen = 0
        self._fault_said = False
        self._logs_seen: set[Path] = set()

    def on_step(self, k: int, t: float) -> None:
        plant, view = self.world.plant, self.relay.view
        if self.t_offset is None:
            self.t_offset = t - plant.time
        if self.stage == "hanging":
            if view.releases > self._releases_seen or view.phase in _AIRBORNE:
                self._releases_seen = view.releases
                self.world.rig.release(t)
                self._released_t, self.stage = t, "falling"
                self.drops += 1
                say(f"drop {self.drops}: released, the rig is open")
        elif self.stage == "falling":
            if plant.first_contact_time is not None:
                self._landed_t = plant.first_contact_time + self.t_offset
                self.stage = "landed"
                say(f"drop {self.drops}: landed ({plant.first_contact} first, "
                    f"{self._landed_t - self._released_t:.3f} s after the release)")
        elif self.stage == "landed":
            self._after_landing(t)

    def _after_landing(self, t: float) -> None:
        phase = self.relay.view.phase
        if phase != _IDLE:
            if phase == _FAULT and not self._fault_said:
                self._fault_said = True
                say(f"drop {self.drops}: the daemon is in FAULT: disarm to clear it (the log closes then)")
            self._idle_since = None
            return
        if self._idle_since is None:
            self._idle_since = t
            say(f"drop {self.drops}: the daemon is IDLE (disarmed, log closed); re-hang in {self.rehang_s:g} s")
        elif t - self._idle_since >= self.rehang_s:
            self._keep_log()
            self.rehang()

    def rehang(self) -> None:
        sc = self.scenario
        from host_tools.drop import landing_surface_z
        plant = self.world.plant
        plant.place_trunk(sc.height + landing_surface_z(plant), sc.release_quat())
        self.world.rig.hold()
        self.stage, self._idle_since, self._releases_seen = "hanging", None, self.relay.view.releases
        self._fault_said = False
        y, p, r = sc.init_ypr_deg
        say(f"re-hung at yaw {y:g} pitch {p:g} roll {r:g} deg, {sc.height:g} m: prepare and arm again")

    def _keep_log(self) -> None:
        """The drop's log (the newest session file) to OUT/drop-N/flight.mcap, ground truth beside it."""
        logs = sorted(set((self.out / "robot" / "logs").glob("*.mcap")) - self._logs_seen,
                      key=lambda p: p.stat().st_mtime)
        if not logs:
            say(f"drop {self.drops}: no log was written (was the robot armed when it was released?)")
            return
        self._logs_seen.update(logs)
        dest = self.out / f"drop-{self.drops}"
        dest.mkdir(parents=True, exist_ok=True)
        shutil.move(str(logs[-1]), dest / "flight.mcap")
        (dest / "sim_ground_truth.json").write_text(json.dumps(self._truth(), indent=1) + "\n")
        say(f"drop {self.drops}: log written: {dest / 'flight.mcap'}")

    def _truth(self) -> dict[str, str]:
        sc, plant = self.scenario, self.world.plant
        out = {"release_t_ns": str(int(round(self._released_t * 1e9)))}
        if self._landed_t is not None:
            out.update(first_contact_t_ns=str(int(round(self._landed_t * 1e9))), first_contact=str(plant.first_contact))
        if plant.trunk_contact_time is not None:
            out["trunk_contact_t_ns"] = str(int(round((plant.trunk_contact_time + self.t_offset) * 1e9)))
        out.update(scenario=f"sitl drop {self.drops}", robot=sc.robot,
                   init_ypr_deg=",".join(f"{v:g}" for v in sc.init_ypr_deg), height_m=f"{sc.height:g}",
                   tail_mass_scale=f"{sc.tail_mass_scale:g}", inertia_scale=f"{sc.inertia_scale:g}", seed=str(sc.seed))
        return out


def _daemon_cmd(config: Path, with_legs: bool) -> list[str]:
    from host_tools.drop_realtime import DAEMON_RT_PRIORITY
    return [sys.executable, "-m", "onboard", "--config", str(config), *(() if with_legs else ("--without-legs",)),
            "--rt-priority", str(DAEMON_RT_PRIORITY), "--no-mlock", "--log-level", "INFO"]


async def run_sitl(args: argparse.Namespace, scenario: Any) -> int:
    # MuJoCo only when the command runs
    from host_tools.drop import build_world, drop_config
    from host_tools.drop_realtime import REPO, harness_priority, stop_process, write_config
    from host_tools.sitl_relay import Relay
    from sim_harness.emulators import realtime_ports
    from sim_harness.virtual_loop import run_realtime

    out = Path(args.output)
    state = out / "robot"
    if state.exists():
        shutil.rmtree(state)
    state.mkdir(parents=True)
    gcs = parse_address(args.gcs)
    relay = Relay((gcs.host, gcs.port), ("127.0.0.1", args.port), DAEMON_COMPONENT)
    try:
        await relay.open()
    except OSError as exc:
        raise OSError(f"cannot listen on the robot's port 127.0.0.1:{args.port}: {exc.strerror} "
                      "(another sitl running? --port 0 takes a free one)") from None
    world = build_world(drop_config(scenario, state), scenario, time.monotonic, lockstep=False)
    ports = realtime_ports(world.emulators)
    config = write_config(scenario, state, ports.lpms.slave_path, ports.can.slave_path, 0, link_url=relay.daemon_url,
                          legs_port=None if ports.legs is None else ports.legs.port)
    if args.library is not None:
        shutil.copyfile(args.library, state / "library" / "active.tlib")
    ports.start()
    env = dict(os.environ, PYTHONPATH=str(REPO), TAILRIGHT_CONFIG_DIR=str(config.parent))
    env.pop("NOTIFY_SOCKET", None)
    log = open(state / "daemon.log", "wb")
    proc = await asyncio.create_subprocess_exec(*_daemon_cmd(config, ports.legs is not None), env=env, stderr=log)
    rig = SitlRig(world, relay, scenario, out, args.rehang_s)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    _announce(scenario, relay, gcs.url, state)

    def on_step(k: int, t: float) -> None:
        rig.on_step(k, t)
        if proc.returncode is not None:
            stop.set()

    try:
        with harness_priority():
            await run_realtime(world.plant, world.devices, 1e9, on_step=on_step, stop=stop.is_set)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        rc = proc.returncode
        if rc is None:
            await stop_process(proc)
        log.close()
        ports.close()
        relay.close()
    if rc is not None:
        say(f"the daemon exited with status {rc}; its log: {state / 'daemon.log'}")
        return 1
    say(f"stopped after {rig.drops} drop(s)")
    return 0


def _announce(scenario: Any, relay: Any, gcs_url: str, state: Path) -> None:
    y, p, r = scenario.init_ypr_deg
    host, port = relay.robot_address
    say(f"{scenario.robot} hanging in the drop rig at yaw {y:g} pitch {p:g} roll {r:g} deg, {scenario.height:g} m")
    say(f"MAVLink: the robot (system 1, component {DAEMON_COMPONENT}) sends to {gcs_url.split(':', 1)[1]} and "
        f"listens on {host}:{port} (tailright upload --to {host}:{port})")
    say(f"robot storage and daemon log in {state}; Ctrl-C stops")


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("sitl", help="the robot in its drop rig in real time, for a ground station",
                              description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="a1_tail", help="robot name or YAML (default a1_tail)")
    p.add_argument("--init-ypr", type=parse_ypr, default=(0.0, 30.0, 30.0), metavar="Y,P,R",
                   help="attitude the rig holds, degrees (default 0,30,30)")
    p.add_argument("--height", type=float, default=1.0, help="drop height in m (default 1.0)")
    p.add_argument("--gcs", default="127.0.0.1:14550", metavar="HOST:PORT",
                   help="where the ground station listens (default 127.0.0.1:14550)")
    p.add_argument("--port", type=int, default=14555, help="the robot's port on 127.0.0.1 (default 14555; 0: any)")
    p.add_argument("--key", type=Path, default=None, help="signing key for the robot's link (tailright keygen)")
    p.add_argument("--library", type=Path, default=None, help="install this library at start (else upload one)")
    p.add_argument("--rehang-s", type=float, default=5.0, help="seconds after landing and disarm to re-hang (5)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise and motor seed")
    p.add_argument("-o", "--output", default="runs/sitl", help="output directory (default runs/sitl)")
    p.set_defaults(func=_run)


def _scenario(args: argparse.Namespace) -> Any:
    from host_tools.drop import Scenario
    overrides: tuple[tuple[str, Any], ...] = ()
    if args.key is not None:
        overrides = (("link.key_file", str(args.key.resolve())),)
    sc = Scenario(name="sitl", robot=args.robot, init_ypr_deg=tuple(args.init_ypr), height=args.height,
                  seed=args.seed, config_overrides=overrides)
    sc.robot_config()
    return sc


def _argument_problem(args: argparse.Namespace) -> str:
    if not 0.2 <= args.height <= 10.0:
        return f"--height {args.height:g} (allowed: 0.2..10 m)"
    if not 0 <= args.port <= 65535:
        return f"--port {args.port} (allowed: 0..65535)"
    if not args.rehang_s >= 0:
        return f"--rehang-s {args.rehang_s:g} (allowed: >= 0 s)"
    for name in ("key", "library"):
        path = getattr(args, name)
        if path is not None and not path.is_file():
            return f"--{name} {path}: no such file"
    if args.key is not None:
        from onboard.link.signing import KeyFileError, load_key
        try:
            load_key(args.key)
        except KeyFileError as exc:
            return str(exc)
    if args.gcs.split(":", 1)[0] in ("udp", "udpin"):
        return f"--gcs {args.gcs}: the ground station's address, HOST:PORT or udpout:HOST:PORT (the robot sends there)"
    try:
        parse_address(args.gcs)
    except AddressError as exc:
        return f"--gcs {exc}"
    return ""


def _run(args: argparse.Namespace) -> int:
    problem = _argument_problem(args)
    try:
        scenario = None if problem else _scenario(args)
    except (ConfigError, ValueError) as exc:
        problem = str(exc)
    if problem:
        print(f"tailright sitl: {problem}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(run_sitl(args, scenario))
    except OSError as exc:          # the robot's port in use, a pty that cannot be opened
        print(f"tailright sitl: {exc}", file=sys.stderr)
        return 1
