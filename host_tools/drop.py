"""The simulated drop, end to end: plan, upload, arm, release, land, log, summary.

    run_drop(Scenario(robot="a1_tail", init_ypr_deg=(0, 30, 30), height=1.0), "runs/a1-exp")

What happens, in the order a drop on the real rig happens:
  1. Plan: one flight plan for the scenario, solved and given its tracking gains as a library's
     plans are (host_tools.library_build.solve_point), kept in the plan cache (host_tools.plan_cache);
     or a library given by the caller (`tailright library`).
  2. Upload (`upload="link"`): the daemon runs IN REAL TIME against the emulated devices with
     its MAVLink link on a UDP port, and host_tools.upload.upload_library puts the library on it
     exactly as `tailright upload` does (MAVLink FTP, CRC32, select-library, validation and the
     atomic swap onto paths.library). The daemon is then stopped: like the robot after a reboot,
     the next daemon loads the uploaded library from paths.library at start-up.
     `upload="copy"` writes the file to paths.library directly (fault tests of the file itself).
  3. Drop (lockstep, virtual time, deterministic): a fresh daemon starts against the emulators
     on SimByteLink / SimCanBus; the robot hangs in the rig (sim_harness.drop_rig.HoldRig) at the scenario's
     attitude and height with the tail RETRACTED, as it is at power-up (the daemon references
     the length as retracted when the VESC first answers); the harness then does what the
     operator does: prepare (the daemon moves the tail to its plan's start pose and extends it), arm at the drop
     height once the pre-arm checks pass, and opens the rig `hold_s` later. From there nothing
     is scripted: the daemon detects the fall, flies the plan, retracts, detects touch-down and
     stands; the harness only watches the plant.
  4. Log and summary: the daemon's MCAP session is written by sim_harness.drop_rig.LockstepLogger (the real
     writer core on the virtual clock, byte-identical for the same seed) to OUT/flight.mcap, the
     ground truth as MCAP metadata "sim" and OUT/sim_ground_truth.json (host_tools.review's
     contract), and a `DropSummary` (touch-down attitude error, detection latency, standing,
     torques, retraction, loops, false events).

Times: the plant starts at virtual time 0 with the loop, so plant time = daemon clock.
"""
from __future__ import annotations

import asyncio
import json
import math
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import mujoco
import numpy as np

from host_tools import flight_metrics
from host_tools.library_build import PlanJob, cached_solve
from host_tools.plan import one_plan_library, solver_options
from host_tools.plan_cache import PlanCache
from host_tools.problem import touchdown_time
from host_tools.upload import upload_in_own_process
from onboard.app.daemon import Daemon
from onboard.common import so3
from onboard.config import load_onboard, load_robot, with_overrides
from onboard.config.urdf import build_urdf
from onboard.core.phases import EventKind, Phase
from onboard.link.mavlink import MavlinkLink
from onboard.plans.tlib import load_library, write_library
from onboard.records.clock import SIM_EPOCH_UTC
from onboard.records.logger import LoggerSettings
from sim_harness import mjcf, mjsim, virtual_loop
from sim_harness.drop_rig import HoldRig, LockstepLogger, trunk_tilt
from sim_harness.emulators import AkMotorParams, EmulatorSet, LegImperfections, LpmsImperfections
from sim_harness.plant import ModelErrors, Plant
from sim_harness.virtual_loop import run_lockstep, run_realtime

LANDING_TOL_M = 0.005            # "at the landing length" (vesc.length_tolerance)
STAND_TILT_DEG = 15.0
STAND_AFTER_S = 1.0
TRUTH_PERIOD_S = 0.005           # the true attitude in sim_ground_truth.json every 5 ms
FALSE_EVENT_WINDOW_S = 0.05      # a release/touch-down event this close after the real one is it
# The flight-phase test platform lands on a soft cushion (3000 N/m): its deceleration ramps up
# at ~0.4 g per ms instead of the A1 feet's 5 g step, so the platform rig's daemon config sets
# a lower touch-down threshold (in flight the platform's IMU never read more than 0.15 g).
RIG_SETTINGS: dict[str, dict[str, Any]] = {
    "test_platform": {"detector.touchdown_accel_g": 1.1},   # the config's floor is > 1 g
}


# ================================================================== scenario ===============
@dataclass(frozen=True)
class SensorModel:
    """IMU imperfections of a drop (LPMS-BE1 class numbers; the BE1's own are not published)."""

    acc_noise: float = 0.02          # m/s^2, 1 sigma per axis
    gyro_noise: float = 0.002        # rad/s
    quat_noise: float = 0.002        # rad (~0.1 deg)
    latency_samples: int = 0         # samples of delay beyond the wire time (SimByteLink models that)
    jitter_s: float = 0.0
    # the A1 leg board's state frames (no published figures: encoder-class joint noise, a few
    # counts on the foot sensors, a sub-millisecond Ethernet hop)
    leg_q_noise: float = 2e-4        # rad
    leg_dq_noise: float = 0.02       # rad/s
    foot_force_noise: float = 2.0    # raw counts (1 count per N, leg_link.foot_force_per_newton)
    leg_latency_s: float = 2e-4

    def imperfections(self, seed: int) -> Any:
        return LpmsImperfections(acc_noise=self.acc_noise, gyro_noise=self.gyro_noise,
                                 quat_noise=self.quat_noise, latency_samples=self.latency_samples,
                                 jitter_s=self.jitter_s, seed=seed)

    def leg_imperfections(self, seed: int) -> Any:
        return LegImperfections(q_noise=self.leg_q_noise, dq_noise=self.leg_dq_noise,
                                foot_force_noise=self.foot_force_noise, latency_s=self.leg_latency_s, seed=seed)


@dataclass(frozen=True)
class Scenario:
    """One drop: the robot, where it hangs, what it plans with and how the real one differs."""

    name: str = "drop"
    robot: str = "a1_tail"
    init_ypr_deg: tuple[float, float, float] = (0.0, 30.0, 30.0)
    height: float = 1.0                  # m, body CoM at release
    tail: str = "3dof"                   # the plan's tail model (the robot always has all 3 DoF)
    tail_mass_scale: float = 1.0         # simulated tail mass / planned
    inertia_scale: float = 1.0           # simulated body inertia / planned
    seed: int = 0
    sensor: SensorModel = SensorModel()
    hold_s: float = 0.4                  # in ARMED (legs to the flight posture) before the rig opens
    faults: tuple[Any, ...] = ()         # sim_harness.faults.Fault instances
    arm_timeout_s: float = 6.0           # virtual s from start-up to give up arming
    config_overrides: tuple[tuple[str, Any], ...] = ()   # onboard config keys for this drop's daemon
    log_epoch_utc: str = SIM_EPOCH_UTC   # UTC of virtual time 0 in the log's times (records.clock)

    @property
    def plant_kind(self) -> str:
        return "test_platform" if self.robot_config().body.kind == "cuboid" else "a1"

    def robot_config(self) -> Any:
        return load_robot(self.robot)

    def release_quat(self) -> np.ndarray:
        y, p, r = (math.radians(v) for v in self.init_ypr_deg)
        return so3.quat_normalize(so3.quat_from_ypr(y, p, r))


#: The paper's four simulated cases ([PAPER] in firmware_cfg/robots/SOURCES.md), each flown with a 1.4x tail.
PAPER_SCENARIOS: dict[str, Scenario] = {
    "sim-a": Scenario("sim-a", "a1_tail", (15.0, 25.0, 35.0), 1.85, tail_mass_scale=1.4),
    "sim-b": Scenario("sim-b", "a1_tail", (40.0, 40.0, 30.0), 1.85, tail_mass_scale=1.4),
    "a1-exp": Scenario("a1-exp", "a1_tail", (0.0, 30.0, 30.0), 1.0, tail_mass_scale=1.4),
    "roll-50": Scenario("roll-50", "test_platform", (0.0, 0.0, -50.0), 1.85, tail_mass_scale=1.4),
}


# ================================================================== results ================
@dataclass
class DropSummary:
    """What one drop did (angles in degrees, times in s from the rig's release unless named)."""

    scenario: str
    robot: str
    init_ypr_deg: tuple[float, float, float]
    height: float
    tail: str
    seed: int
    tail_mass_scale: float
    inertia_scale: float
    plan: str = ""
    released: bool = False
    arm_refused: str = ""
    release_t: float | None = None             # daemon clock, rig opened
    release_detected_t: float | None = None    # daemon clock, RELEASE event
    first_contact_t: float | None = None       # daemon clock, plant's first contact
    first_contact: str | None = None           # which foot / "body"
    touchdown_detected_t: float | None = None  # daemon clock, TOUCHDOWN event
    touchdown_cues: dict[str, float] = field(default_factory=dict)   # daemon clock, each cue first seen
    error_ypr_deg: tuple[float, float, float] | None = None   # at first contact, vs level at the release heading
    tilt_deg: float | None = None
    body_rate_dps: float | None = None         # |omega| at first contact
    stands_after_1s: bool | None = False       # None: nothing to stand on (the platform has no legs)
    stand_tilt_deg: float | None = None
    trunk_contact_t: float | None = None
    # The plant's truth (MuJoCo, the emulated motors' applied torque), in summary.json "sim_truth":
    peak_joint_torque_nm: tuple[float, float] = (0.0, 0.0)    # pitch, yaw (armed, to touch-down detection)
    stance_peak_joint_torque_nm: tuple[float, float] = (0.0, 0.0)  # the park PD after it (motors' limit)
    torque_limit_nm: tuple[float, float] = (math.nan, math.nan)
    retract_start_s: float | None = None       # from release: length leaves full
    retract_end_s: float | None = None         # from release: at the landing length
    length_at_touchdown: float | None = None   # at the first contact
    # From the log, as `tailright review` computes and prints them (host_tools.flight_metrics):
    torques: dict[str, Any] | None = None
    length: dict[str, Any] | None = None
    events: list[tuple[float, str, str]] = field(default_factory=list)   # (t, kind, detail)
    faults: list[str] = field(default_factory=list)
    false_events: int = 0
    tail_after_touchdown: str = ""             # from the log: "" not checked, "ok", or what went wrong
    leg_peak_power_w: float | None = None      # the leg guard's peak sum |tauEst dq| (None: no leg link)
    loops: dict[str, dict[str, float]] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    log: str = ""
    upload: str = ""
    scheduling: str = ""                        # real time: what the harness's thread got
    wall_s: float = 0.0
    virtual_s: float = 0.0

    # -- derived ---------------------------------------------------------------------------
    @property
    def detection_latency_ms(self) -> float | None:
        if self.first_contact_t is None or self.touchdown_detected_t is None:
            return None
        return (self.touchdown_detected_t - self.first_contact_t) * 1e3

    @property
    def cue_latency_ms(self) -> dict[str, float]:
        """Each touch-down cue (accel, force, flex, accel_alone) first seen, ms after first contact."""
        if self.first_contact_t is None:
            return {}
        return {k: round((t - self.first_contact_t) * 1e3, 2) for k, t in sorted(self.touchdown_cues.items())}

    @property
    def release_latency_ms(self) -> float | None:
        if self.release_t is None or self.release_detected_t is None:
            return None
        return (self.release_detected_t - self.release_t) * 1e3

    @property
    def touchdown_time_s(self) -> float | None:
        if self.first_contact_t is None or self.release_t is None:
            return None
        return self.first_contact_t - self.release_t

    @property
    def retraction_time_s(self) -> float | None:
        if self.retract_start_s is None or self.retract_end_s is None:
            return None
        return self.retract_end_s - self.retract_start_s

    def as_dict(self) -> dict[str, Any]:
        td = {"error_ypr_deg": _rl(self.error_ypr_deg, 3), "tilt_deg": _r(self.tilt_deg, 3),
              "time_s": _r(self.touchdown_time_s, 4), "detection_latency_ms": _r(self.detection_latency_ms, 2),
              "cue_latency_ms": self.cue_latency_ms, "first_contact": self.first_contact,
              "body_rate_dps": _r(self.body_rate_dps, 2)}
        return {
            "scenario": self.scenario, "robot": self.robot, "init_ypr_deg": list(self.init_ypr_deg),
            "height_m": self.height, "tail": self.tail, "seed": self.seed,
            "tail_mass_scale": self.tail_mass_scale, "inertia_scale": self.inertia_scale,
            "plan": self.plan, "released": self.released, "arm_refused": self.arm_refused,
            "release_latency_ms": _r(self.release_latency_ms, 2), "touchdown": td,
            "stands_after_1s": self.stands_after_1s, "stand_tilt_deg": _r(self.stand_tilt_deg, 2),
            "trunk_contact_s": _r(None if self.trunk_contact_t is None or self.release_t is None
                                  else self.trunk_contact_t - self.release_t, 4),
            "torques": self.torques, "length": self.length,
            "sim_truth": {"peak_joint_torque_nm": _rl(self.peak_joint_torque_nm, 3),
                          "stance_peak_joint_torque_nm": _rl(self.stance_peak_joint_torque_nm, 3),
                          "torque_limit_nm": _rl(self.torque_limit_nm, 3),
                          "retraction": {"start_s": _r(self.retract_start_s, 4), "end_s": _r(self.retract_end_s, 4),
                                         "time_s": _r(self.retraction_time_s, 4)},
                          "length_at_first_contact_m": _r(self.length_at_touchdown, 4)},
            "events": [{"t_s": _r(t - (self.release_t or 0.0), 4), "kind": k, "detail": d}
                       for t, k, d in self.events],
            "faults": list(self.faults), "false_events": self.false_events,
            "tail_after_touchdown": self.tail_after_touchdown, "leg_peak_power_w": _r(self.leg_peak_power_w, 1),
            "loops": self.loops, "counters": self.counters, "log": self.log, "upload": self.upload, "scheduling": self.scheduling,
            "wall_s": _r(self.wall_s, 2), "virtual_s": _r(self.virtual_s, 3),
        }

    def format(self) -> str:
        y, p, r = self.init_ypr_deg
        lines = [f"drop {self.scenario}: {self.robot}, [yaw, pitch, roll] = [{y:g}, {p:g}, {r:g}] deg, "
                 f"{self.height:g} m, {self.tail} plan, tail mass x{self.tail_mass_scale:g}, "
                 f"inertia x{self.inertia_scale:g}, seed {self.seed}"]
        if self.upload:
            lines.append(f"  library      {self.upload}")
        if self.scheduling:
            lines.append(f"  scheduling   {self.scheduling}")
        if not self.released:
            lines.append(f"  NOT RELEASED: {self.arm_refused or 'arming did not complete'}")
        lines.append(f"  plan         {self.plan or 'not available, because no release selected one'}")
        lines.append(f"  release      detected {_fmt(self.release_latency_ms, ' ms', 1)} after the rig opened")
        if self.error_ypr_deg is not None:
            e = self.error_ypr_deg
            lines.append(f"  touch-down   {_fmt(self.touchdown_time_s, ' s', 3)} after release "
                         f"({self.first_contact}), error [yaw, pitch, roll] = [{e[0]:+.2f}, {e[1]:+.2f}, "
                         f"{e[2]:+.2f}] deg, tilt {self.tilt_deg:.2f} deg, body rate {self.body_rate_dps:.1f} deg/s")
        else:
            lines.append("  touch-down   no ground contact")
        cues = ", ".join(f"{k} {v:+.1f}" for k, v in self.cue_latency_ms.items())
        lines.append(f"  detection    touch-down detected {_fmt(self.detection_latency_ms, ' ms', 1)} after "
                     f"the first contact" + (f" (cues, ms: {cues})" if cues else ""))
        if self.stands_after_1s is None:
            lines.append(f"  1 s later    no legs (platform on its cushion), tilt {_fmt(self.stand_tilt_deg, ' deg', 1)}")
        else:
            stand = "yes" if self.stands_after_1s else "NO"
            lines.append(f"  1 s later    stands: {stand} (tilt {_fmt(self.stand_tilt_deg, ' deg', 1)}, trunk contact "
                         f"{'none' if self.trunk_contact_t is None else _fmt(self.trunk_contact_t - (self.release_t or 0), ' s', 3)})")
        # the same lines as `tailright review` of the log prints (host_tools.flight_metrics)
        lines.append(f"  {flight_metrics.format_torques(self.torques)}")
        lines += [f"  {line}" for line in flight_metrics.format_length(self.length)]
        c = self.loops.get("control")
        if c:
            lines.append(f"  control loop {int(c['cycles'])} ticks, lateness p50 {c['lateness_p50_ms']:.3f} / p99 "
                         f"{c['lateness_p99_ms']:.3f} / max {c['lateness_max_ms']:.3f} ms, overruns "
                         f"{int(c['overruns'])}, IMU misses {self.counters.get('deadline_ticks', 0)}")
        lines.append("  events       " + "; ".join(f"{t - (self.release_t or 0.0):+.3f} {k} {d}".strip()
                                                  for t, k, d in self.events))
        if self.faults:
            lines.append("  faults       " + "; ".join(self.faults))
        lines.append(f"  false events {self.false_events}")
        if self.tail_after_touchdown:
            lines.append(f"  tail landed  {self.tail_after_touchdown} (range and cone, touch-down to the end, from the log)")
        lines.append(f"  log          {self.log}")
        lines.append(f"  run          {self.virtual_s:.2f} s simulated in {self.wall_s:.1f} s")
        return "\n".join(lines)


def _r(x: float | None, nd: int) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _rl(xs: Sequence[float] | None, nd: int) -> list[float | None] | None:
    return None if xs is None else [_r(x, nd) for x in xs]


def _fmt(x: float | None, unit: str, nd: int, why: str = "the drop did not get that far") -> str:
    return f"not available, because {why}" if x is None else f"{x:.{nd}f}{unit}"


def log_metrics(summary: DropSummary, log_path: Path | None) -> None:
    """The summary's torque and length figures from the drop's log, as review computes them."""
    if log_path is None:
        return
    from host_tools import review
    flight = review.load_flight(log_path)
    limits = review.review_limits(flight.metadata)
    summary.torques = flight_metrics.torque_peaks(flight, limits, review.differential())
    summary.length = flight_metrics.length_metrics(flight, limits)


@dataclass
class DropResult:
    summary: DropSummary
    out_dir: Path
    log_path: Path | None
    traffic_digest: str = ""
    daemon_events: list[Any] = field(default_factory=list)
    log_counters: dict[str, int] = field(default_factory=dict)
    device_counters: dict[str, dict[str, Any]] = field(default_factory=dict)   # the daemon's drivers
    daemon_stats: dict[str, Any] = field(default_factory=dict)   # real time: the daemon process's record


# ================================================================== planning ===============
def plan_library(scenario: Scenario, out: Path, cache_dir: Path | None = None) -> Path:
    """A one-plan library for the scenario at `out`: its plan solved cold as a library's grid
    points are (library_build.solve_point), through the plan cache when one is given."""
    robot = scenario.robot_config()
    y, p, r = (f"{v:+g}" for v in scenario.init_ypr_deg)
    job = PlanJob(robot, scenario.tail, tuple(scenario.init_ypr_deg), scenario.height,
                  f"{scenario.tail}_y{y}_p{p}_r{r}_h{scenario.height:g}", solver_options(False))
    entry, _ = cached_solve(job, PlanCache(cache_dir) if cache_dir is not None else None)
    if entry.plan is None or not entry.plan.figures.get("converged"):
        raise RuntimeError(f"plan for {scenario.name} {scenario.init_ypr_deg} at {scenario.height} m did not "
                           f"converge: {entry.status}")
    lib = one_plan_library(robot, [entry.plan], {"command": "drop", "scenario": scenario.name})
    # dated by the plan: the same cached plan gives the same file, so the same drop log
    write_library(out, replace(lib, created_utc=entry.solved_utc or lib.created_utc), robot=robot)
    return Path(out)


# ================================================================== configuration ==========
def drop_config(scenario: Scenario, state_dir: Path, extra: dict[str, Any] | None = None) -> Any:
    """The production onboard config with the scenario's robot and the robot's storage in
    `state_dir` (library, logs, parameters) and the rig's RIG_SETTINGS; nothing else changes."""
    state_dir = Path(state_dir)
    values: dict[str, Any] = {
        "paths.library": str(state_dir / "library" / "active.tlib"),
        "paths.library_dir": str(state_dir / "library"),
        "paths.log_dir": str(state_dir / "logs"),
        "paths.param_file": str(state_dir / "params.yaml"),
    }
    cfg = load_onboard()
    robot = scenario.robot_config()
    values.update(RIG_SETTINGS.get(robot.name, {}))
    values.update(dict(scenario.config_overrides))
    values.update(extra or {})
    if robot.hash() != cfg.robot.hash():
        cfg = with_overrides(cfg, {"robot": robot})
    cfg = with_overrides(cfg, values)
    for d in (state_dir / "library", state_dir / "logs"):
        d.mkdir(parents=True, exist_ok=True)
    return cfg


# ================================================================== the rig world =========
@dataclass
class World:
    """Plant, rig and emulators of one run, wired for the daemon."""

    plant: Any
    rig: Any
    emulators: Any
    wiring: Any

    @property
    def devices(self) -> list[Any]:
        return [self.rig, *self.emulators.devices]


def build_world(cfg: Any, scenario: Scenario, clock: Callable[[], float], lockstep: bool = True) -> World:
    """The simulated robot hanging in the rig with the tail retracted (power-up state); with
    lockstep=False the emulators are left for realtime_ports (no lockstep transports)."""
    seed = scenario.seed
    emus = EmulatorSet.from_config(
        cfg, imperfections=scenario.sensor.imperfections(seed),
        ak_params=(AkMotorParams(seed=2 * seed + 1), AkMotorParams(seed=2 * seed + 2)), clock=clock,
        leg_imperfections=scenario.sensor.leg_imperfections(seed))
    wiring = emus.lockstep_transports(clock, imu_port=cfg.imu.port, imu_baud=cfg.imu.baud) if lockstep else None
    errors = ModelErrors(tail_mass_scale=scenario.tail_mass_scale, inertia_scale=scenario.inertia_scale)
    plant = Plant(cfg.robot, scenario.plant_kind, "3dof", errors=errors)
    plant.reset(height=scenario.height + landing_surface_z(plant), quat=scenario.release_quat(),
                length=cfg.robot.tail.length_range[0])
    return World(plant, HoldRig(plant), emus, wiring)


def landing_surface_z(plant: Any) -> float:
    """Height of what the robot lands on: the floor (0) or the top of the platform's cushion.
    Drop heights are measured from it, as the planner's touch-down time assumes."""
    m, d = plant.model, plant.data
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, mjcf.CUSHION_GEOM)
    if g < 0:
        return 0.0
    return float(d.geom_xpos[g][2] + m.geom_size[g][2])


# ================================================================== upload stage ==========
def upload_over_link(cfg: Any, scenario: Scenario, library: Path, timeout: float = 60.0) -> str:
    """Put `library` on the emulated robot the way the host does (module docstring, step 2);
    returns the upload's one-line report. Raises UploadError if the robot refuses it."""
    return asyncio.run(_upload_stage(cfg, scenario, Path(library), timeout))


async def _upload_stage(cfg: Any, scenario: Scenario, library: Path, timeout: float) -> str:
    loop = asyncio.get_running_loop()
    cfg = with_overrides(cfg, {"link.url": "udpin:127.0.0.1:0"})
    world = build_world(cfg, scenario, loop.time)
    daemon = Daemon(cfg, clock=loop.time, transports=world.wiring.daemon_transports(), log_sink=None)
    link = MavlinkLink(cfg, daemon)
    await link.open()
    daemon.link = link
    port = link.local_address[1]
    done = asyncio.Event()
    outcome: dict[str, Any] = {}

    async def host() -> None:
        try:
            while not daemon.ready:
                await asyncio.sleep(0.05)
            # The host is another machine: its client runs in its own process (a thread here
            # only waits for it), so its polling cannot take the GIL from the daemon and plant.
            outcome["result"] = await loop.run_in_executor(
                None, upload_in_own_process, library, f"udpout:127.0.0.1:{port}", None, timeout)
            await asyncio.sleep(0.05)          # the activation is installed between two ticks
        except BaseException as exc:  # noqa: BLE001 - reported to the caller below
            outcome["error"] = exc
        finally:
            done.set()

    runner = loop.create_task(daemon.run())
    host_task = loop.create_task(host())
    driver = loop.create_task(run_realtime(world.plant, world.devices, timeout + 10.0, stop=done.is_set))
    try:
        await asyncio.wait({host_task, runner}, return_when=asyncio.FIRST_COMPLETED)
        if runner.done():
            runner.result()                    # the daemon died at start-up: say why
    finally:
        daemon.stop()
        await asyncio.gather(runner, return_exceptions=True)
        driver.cancel()
        await asyncio.gather(driver, host_task, return_exceptions=True)
        link.close()
    if "error" in outcome:
        raise outcome["error"]
    r = outcome["result"]
    return (f"{library.name} uploaded over MAVLink FTP to {r.remote_name}: {r.size} bytes, crc 0x{r.crc32:08x}, "
            f"{r.seconds:.1f} s; robot: {r.robot_message}")


# ================================================================== lockstep stage ========
class DropMonitor:
    """The operator's script before the release and the harness's eyes after it (on_step)."""

    def __init__(self, scenario: Scenario, world: World, daemon: Any, logger: Any, summary: DropSummary,
                 cfg: Any, linger_s: float = 0.05) -> None:
        self.scenario, self.world, self.daemon, self.logger, self.s, self.cfg = \
            scenario, world, daemon, logger, summary, cfg
        m = world.plant.model
        self._root_q = int(m.jnt_qposadr[mjsim.joint_id(m, mjcf.ROOT_JOINT)])
        self._root_v = int(m.jnt_dofadr[mjsim.joint_id(m, mjcf.ROOT_JOINT)])
        lo, hi = cfg.robot.tail.length_range
        self.full = hi
        self.landing = cfg.robot.tail.landing_length
        self.stage = "start"
        self.t_armed: float | None = None
        self._prev_quat = world.plant.truth().body_quat
        self._prev_omega = np.zeros(3)
        self._prev_length = lo
        self._truth_written = False
        self._end_at: float | None = None
        self._next_check = 0.0
        self._events_seen = 0
        self.finished = False
        self.linger_s = linger_s         # run on this long after the stand check
        self.t_offset = 0.0              # daemon clock - plant time (0 in lockstep)
        self.truth_attitude: list[tuple[int, list[float]]] = []   # (daemon clock ns, body quat xyzw) from release
        self._next_truth = -math.inf

    # -- per step ---------------------------------------------------------------------------
    def on_step(self, k: int, t: float) -> None:
        if k == 0:
            self.t_offset = t - self.world.plant.time
        if self.logger is not None:
            self.logger.step()
        for fault in self.scenario.faults:
            fault.on_step(self, t)
        if self.stage != "falling":
            self._operator(t)
        else:
            self._watch(t)
        self._collect_events()

    def _operator(self, t: float) -> None:
        d = self.daemon
        if t > self.scenario.arm_timeout_s and self.stage != "armed":
            self.s.arm_refused = self.s.arm_refused or f"not armed within {self.scenario.arm_timeout_s} s: " \
                + (d.last_arm_refusal or ", ".join(d.status(t).failing_checks) or d.state.phase.name)
            self.finished = True
            return
        if self.stage == "start" and d.ready:
            d.prepare(height=self.scenario.height)
            self.stage = "prepare"
        elif self.stage == "prepare" and t >= self._next_check:
            self._next_check = t + 0.01
            if not d.status(t).failing_checks:
                d.arm(height=self.scenario.height)
                self.stage = "arming"
        elif self.stage == "arming":
            if d.state.phase == Phase.ARMED:
                self.stage, self.t_armed = "armed", t
            elif d.last_arm_refusal:
                self.s.arm_refused = d.last_arm_refusal
        elif self.stage == "armed" and t - self.t_armed >= self.scenario.hold_s:
            if d.state.phase != Phase.ARMED:
                self.s.arm_refused = f"left ARMED before the release: {d.state.phase.name} {d.state.fault_detail}"
                self.finished = True
                return
            self.world.rig.release(t)
            self.s.release_t = t
            self.s.released = True
            self.stage = "falling"
            for fault in self.scenario.faults:
                fault.on_release(self, t)

    def _watch(self, t: float) -> None:
        plant, s = self.world.plant, self.s
        tau = self.world.emulators.tail.joint_torques
        parked = s.touchdown_detected_t is not None or (self.daemon is not None and self.daemon.state.phase == Phase.STANCE)
        if not parked:
            s.peak_joint_torque_nm = (max(s.peak_joint_torque_nm[0], abs(tau[0])),
                                      max(s.peak_joint_torque_nm[1], abs(tau[1])))
        else:       # parked: the motors' PD may use up to their own limit on one joint at the impact
            s.stance_peak_joint_torque_nm = (max(s.stance_peak_joint_torque_nm[0], abs(tau[0])),
                                             max(s.stance_peak_joint_torque_nm[1], abs(tau[1])))
        length = plant.length_state()[0]
        rel = t - s.release_t
        if s.retract_start_s is None and length < self.full - LANDING_TOL_M:
            s.retract_start_s = rel
        if s.retract_end_s is None and s.retract_start_s is not None and length <= self.landing + LANDING_TOL_M:
            s.retract_end_s = rel
        if s.first_contact_t is None and plant.first_contact_time is not None:
            self._touchdown(plant)
        if self.daemon is not None:
            cues = self.daemon.decider.touchdown_detector.first
            if cues and len(cues) != len(s.touchdown_cues):
                s.touchdown_cues = dict(cues)
        if s.trunk_contact_t is None and plant.trunk_contact_time is not None:
            s.trunk_contact_t = plant.trunk_contact_time + self.t_offset
        if s.first_contact_t is not None and not self._truth_written and s.touchdown_detected_t is not None:
            self._write_truth()
        if s.first_contact_t is not None and s.stand_tilt_deg is None and t >= s.first_contact_t + STAND_AFTER_S:
            q = plant.truth().body_quat
            s.stand_tilt_deg = math.degrees(trunk_tilt(q))
            s.stands_after_1s = None if self.cfg.robot.legs is None else (
                s.stand_tilt_deg <= STAND_TILT_DEG and s.trunk_contact_t is None and self._body_height() > 0.1)
            self._end_at = t + self.linger_s
        if self._end_at is None and rel > self._give_up_after():
            self._end_at = t
        if self._end_at is not None and t >= self._end_at and self._session_over():
            self.finished = True
        if self._end_at is not None and t >= self._end_at + 3.0:
            self.finished = True
        self._prev_quat = self._root_quat()
        if t >= self._next_truth:      # the true attitude, for review's figure over the estimate
            self._next_truth = t + TRUTH_PERIOD_S
            self.truth_attitude.append((int(round(t * 1e9)), [round(float(v), 7) for v in self._prev_quat]))
        self._prev_omega = plant.data.qvel[self._root_v + 3:self._root_v + 6].copy()
        self._prev_length = length

    def _give_up_after(self) -> float:
        return touchdown_time(self.cfg.robot, self.scenario.height) + 1.0 + STAND_AFTER_S

    def _session_over(self) -> bool:
        return self.daemon is None or self.daemon.state.phase in (Phase.IDLE, Phase.FAULT)

    def _root_quat(self) -> np.ndarray:
        a = self._root_q
        return mjsim.mj_quat_to_ours(self.world.plant.data.qpos[a + 3:a + 7])

    def _body_height(self) -> float:
        return float(self.world.plant.truth().body_position[2])

    def _touchdown(self, plant: Any) -> None:
        """The contact happened in the state of the previous step (plant.py timing note)."""
        s = self.s
        s.first_contact_t = plant.first_contact_time + self.t_offset
        s.first_contact = plant.first_contact
        q = self._prev_quat
        target = so3.quat_from_heading(float(so3.heading(self.scenario.release_quat())))
        err = so3.quat_mul(so3.quat_conj(target), q)
        s.error_ypr_deg = tuple(math.degrees(float(v)) for v in so3.quat_to_ypr(err))
        s.tilt_deg = math.degrees(trunk_tilt(q))
        s.body_rate_dps = math.degrees(float(np.linalg.norm(self._prev_omega)))
        s.length_at_touchdown = self._prev_length

    def ground_truth(self) -> dict[str, str]:
        s = self.s
        out = {"release_t_ns": str(int(round(s.release_t * 1e9)))} if s.release_t is not None else {}
        if s.first_contact_t is not None:
            out["first_contact_t_ns"] = str(int(round(s.first_contact_t * 1e9)))
            out["first_contact"] = str(s.first_contact)
        if s.trunk_contact_t is not None:
            out["trunk_contact_t_ns"] = str(int(round(s.trunk_contact_t * 1e9)))
        sc = self.scenario
        out.update(scenario=sc.name, robot=sc.robot, init_ypr_deg=",".join(f"{v:g}" for v in sc.init_ypr_deg),
                   height_m=f"{sc.height:g}", tail_mass_scale=f"{sc.tail_mass_scale:g}",
                   inertia_scale=f"{sc.inertia_scale:g}", seed=str(sc.seed))
        return out

    def ground_truth_file(self) -> dict[str, Any]:
        """sim_ground_truth.json: the ground truth and the true body attitude from the release on."""
        t_ns, quat = zip(*self.truth_attitude) if self.truth_attitude else ((), ())
        return {**self.ground_truth(), "attitude": {"t_ns": list(t_ns), "quat_xyzw": list(quat)}}

    def _write_truth(self) -> None:
        self._truth_written = True
        if self.logger is not None:
            self.logger.add_metadata("sim", self.ground_truth())

    def _collect_events(self) -> None:
        if self.daemon is None:
            return
        self.record_events(list(self.daemon.events))

    def record_events(self, evs: list[Any]) -> None:
        """Daemon events (onboard.core.phases.Event) not seen yet into the summary."""
        if len(evs) == self._events_seen:
            return
        for ev in evs[self._events_seen:]:
            self.s.events.append((ev.t, ev.kind.name, ev.detail))
            if ev.kind == EventKind.RELEASE and self.s.release_detected_t is None:
                self.s.release_detected_t = ev.t
            elif ev.kind == EventKind.TOUCHDOWN and self.s.touchdown_detected_t is None:
                self.s.touchdown_detected_t = ev.t
            elif ev.kind == EventKind.FAULT:
                self.s.faults.append(ev.detail)
            if ev.kind == EventKind.RELEASE and "plan " in ev.detail:
                self.s.plan = ev.detail.split("plan ", 1)[1]
        self._events_seen = len(evs)

    def done(self) -> bool:
        return self.finished


def count_false_events(s: DropSummary) -> int:
    """RELEASE / TOUCHDOWN events that were not the real release / first contact."""
    false = 0
    for t, kind, _ in s.events:
        if kind == "RELEASE":
            real = s.release_t is not None and 0.0 <= t - s.release_t <= FALSE_EVENT_WINDOW_S \
                and t == s.release_detected_t
            false += not real
        elif kind == "TOUCHDOWN":
            real = s.first_contact_t is not None and -0.002 <= t - s.first_contact_t <= FALSE_EVENT_WINDOW_S \
                and t == s.touchdown_detected_t
            false += not real
    return false


async def _lockstep_stage(cfg: Any, scenario: Scenario, out_dir: Path, summary: DropSummary) -> DropResult:
    loop = asyncio.get_running_loop()
    clock = loop.time
    world = build_world(cfg, scenario, clock)
    for fault in scenario.faults:
        fault.install(world, cfg)
    logger = LockstepLogger(Path(cfg.paths.log_dir), clock, epoch_utc=scenario.log_epoch_utc,
                            settings=LoggerSettings(Path(cfg.paths.log_dir), robot_description=build_urdf(cfg.robot)))
    daemon = Daemon(cfg, clock=clock, transports=world.wiring.daemon_transports(), log_sink=logger,
                    session_prefix="flight", load_in_thread=False)
    monitor = DropMonitor(scenario, world, daemon, logger, summary, cfg)
    runner = loop.create_task(daemon.run())
    limit = scenario.arm_timeout_s + monitor._give_up_after() + 5.0
    try:
        stats = await run_lockstep(world.plant, world.devices, limit, on_step=monitor.on_step,
                                   stop=lambda: monitor.finished or runner.done())
        if runner.done():
            runner.result()
        daemon.stop()
        await runner
    finally:
        logger.close()
    monitor._collect_events()
    summary.virtual_s = stats.t_end
    summary.false_events = count_false_events(summary)
    summary.loops = {name: _loop_dict(st.summary()) for name, st in daemon.stats.items()}
    summary.counters = {k: v for k, v in vars(daemon.counters).items() if isinstance(v, int)}
    if daemon.legs is not None:
        summary.leg_peak_power_w = daemon.legs.guard.peak_power_w
    summary.torque_limit_nm = tuple(float(x) for x in cfg.robot.tail.torque_limit)
    log_path = _place_log(logger.paths, out_dir)
    summary.log = str(log_path) if log_path else ""
    log_metrics(summary, log_path)
    if log_path is not None and summary.touchdown_detected_t is not None:
        summary.tail_after_touchdown = tail_after_touchdown(log_path, cfg.robot)
    if summary.release_t is not None:
        (out_dir / "sim_ground_truth.json").write_text(json.dumps(monitor.ground_truth_file()) + "\n")
    return DropResult(summary, out_dir, log_path, world.wiring.digest(), list(daemon.events),
                      dict(vars(logger.core.counters)), _device_counters(daemon))


def _device_counters(daemon: Any) -> dict[str, dict[str, Any]]:
    out = {f"motor {m.name}": dict(vars(m.counters)) for m in daemon.motors}
    out["imu parser"] = dict(vars(daemon.imu.parser.counters))
    out["can"] = dict(vars(daemon.transports.can.counters))
    if daemon.legs is not None:
        out["legs"] = dict(vars(daemon.legs.counters)) | {"peak_power_w": round(daemon.legs.guard.peak_power_w, 1)}
    return out


def _loop_dict(s: Any) -> dict[str, float]:
    out = {"cycles": float(s.cycles), "overruns": float(s.overruns), "skipped": float(s.skipped)}
    for key in ("lateness_p50", "lateness_p99", "lateness_max", "work_p50", "work_p99", "work_max",
                "period_p50", "period_p99", "period_max"):
        out[f"{key}_ms"] = round(float(getattr(s, key)) * 1e3, 4)
    return out


def _place_log(paths: list[Path], out_dir: Path) -> Path | None:
    """The first session's file becomes OUT/flight.mcap (later ones keep their names beside it)."""
    if not paths:
        return None
    target = out_dir / "flight.mcap"
    target.unlink(missing_ok=True)
    shutil.move(str(paths[0]), target)
    for extra in paths[1:]:
        shutil.move(str(extra), out_dir / extra.name)
    return target


# ================================================================== entry points ==========
def run_drop(scenario: Scenario, out_dir: str | Path, *, library: str | Path | None = None,
             plan_cache: str | Path | None = None, upload: str = "link") -> DropResult:
    """One drop in lockstep (module docstring); everything it writes goes to `out_dir`."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    state = out_dir / "robot"
    if state.exists():
        shutil.rmtree(state)
    cfg = drop_config(scenario, state)
    robot = cfg.robot
    summary = DropSummary(scenario.name, robot.name, tuple(scenario.init_ypr_deg), scenario.height, scenario.tail,
                          scenario.seed, scenario.tail_mass_scale, scenario.inertia_scale)
    lib_path = Path(library) if library is not None else plan_library(
        scenario, out_dir / "plan.tlib", Path(plan_cache) if plan_cache is not None else None)
    if upload == "link":
        summary.upload = upload_over_link(cfg, scenario, lib_path)
    elif upload == "copy":
        shutil.copyfile(lib_path, cfg.paths.library)
        summary.upload = f"{lib_path.name} copied to paths.library (no link)"
    elif upload != "none":
        raise ValueError(f"upload must be 'link', 'copy' or 'none', got {upload!r}")
    result = virtual_loop.run(_lockstep_stage(cfg, scenario, out_dir, summary))
    label_flown_plan(summary, lib_path)
    summary.wall_s = time.perf_counter() - t0
    write_summary(out_dir / "summary.json", summary.as_dict())
    return result


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """OUT/summary.json: the DropSummary's dict as indented JSON."""
    Path(path).write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")


def label_flown_plan(summary: DropSummary, library: Path) -> None:
    """The summary's `tail` is the flown plan's (a library may hold either kind), not the
    scenario's planning default."""
    if summary.plan:
        for plan in load_library(library).plans:
            if plan.name == summary.plan:
                summary.tail = plan.tail
                return


def tail_after_touchdown(log: Path, robot: Any) -> str:
    """From the log's /tail_state: did the tail stay within its joint ranges and out of the cone
    from the TOUCHDOWN event to the end of the session? "ok" or the worst violation."""
    from host_tools.review import load_flight   # not at the top: review imports matplotlib lazily
    f = load_flight(log)
    td = f.first_event("touchdown")
    st = f.channel("/tail_state")
    if td is None or st["t"].size == 0:
        return "no touch-down or no tail state in the log"
    keep = st["t"] >= td.t
    p, y = st["pitch_rad"][keep], st["yaw_rad"][keep]
    if p.size == 0:
        return "no tail state after touch-down"
    tail = robot.tail
    (p0, p1), (y0, y1) = tail.pitch_range, tail.yaw_range
    problems = []
    if p.min() < p0 or p.max() > p1:
        problems.append(f"pitch {math.degrees(p.min()):.1f}..{math.degrees(p.max()):.1f} deg outside "
                        f"{list(tail.pitch_range_deg)}")
    if y.min() < y0 or y.max() > y1:
        problems.append(f"yaw {math.degrees(y.min()):.1f}..{math.degrees(y.max()):.1f} deg outside "
                        f"{list(tail.yaw_range_deg)}")
    c = np.cos(p) * np.cos(y)
    if c.min() < tail.cone_min_cos:
        problems.append(f"cos(pitch) cos(yaw) down to {c.min():.3f} < cone_min_cos {tail.cone_min_cos}")
    if problems:
        return "; ".join(problems)
    return (f"ok (pitch {math.degrees(p.min()):+.0f}..{math.degrees(p.max()):+.0f}, "
            f"yaw {math.degrees(y.min()):+.0f}..{math.degrees(y.max()):+.0f} deg)")


def target_misses(s: DropSummary) -> list[str]:
    """Which of the issue's targets a drop missed (empty: all met)."""
    misses = []
    if not s.released:
        return [f"not released: {s.arm_refused}"]
    if s.tilt_deg is None or s.error_ypr_deg is None:
        return ["no touch-down"]
    if s.tilt_deg > 5.0:
        misses.append(f"tilt {s.tilt_deg:.2f} > 5 deg")
    if abs(s.error_ypr_deg[0]) > 5.0:
        misses.append(f"yaw error {s.error_ypr_deg[0]:.2f} deg beyond 5")
    lat = s.detection_latency_ms
    if lat is None or not 0.0 <= lat <= 5.0:
        misses.append(f"touch-down detection latency {lat} ms not within 5 ms")
    if s.stands_after_1s is False:
        misses.append(f"not standing 1 s later (tilt {s.stand_tilt_deg}, trunk contact {s.trunk_contact_t})")
    if s.false_events:
        misses.append(f"{s.false_events} false release/touch-down events")
    if s.faults:
        misses.append("faults: " + "; ".join(s.faults))
    return misses


def meets_targets(s: DropSummary) -> bool:
    return not target_misses(s)


__all__ = ["Scenario", "SensorModel", "PAPER_SCENARIOS", "DropSummary", "DropResult", "run_drop", "label_flown_plan",
           "plan_library", "upload_over_link", "drop_config", "build_world", "target_misses",
           "meets_targets", "count_false_events", "tail_after_touchdown"]
