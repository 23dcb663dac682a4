"""`tailright model check`: does the planner's model agree with the simulator, and with physics?

Four figures, each with its tolerance and PASS/FAIL (exit code 1 on any FAIL):
1. Host tSRBD vs MuJoCo model (a) ("tsrbd", RK4, 2 ms): one fixed smooth multi-sine torque
   sequence (|tau| <= 9 N m, 0.4 s) from each reference case; final attitude (geodesic angle)
   and tail angles, against BOTH host schemes by name ("rk4_mujoco", which reproduces MuJoCo's
   RK4 step, and the reference "rk4", quaternion as four coordinates).
2. Angular momentum about the system CoM from rest under smooth random torques, relative to the
   tail's momentum scale: host 2-DoF, host 3-DoF (retracting), MuJoCo model (b) in the air with
   the legs on the flight PD (computed here, held over each step). At 2 ms and 1 ms; the ratio
   shows the order (16 = fourth).
3. System CoM on the free-fall parabola over 0.6 s: host and MuJoCo (b).
4. Planar tail effectiveness with the tail joint at the body CoM: body pitch change equals
   -(mu l^2)/(I_b + mu l^2) times the tail swing (host, MuJoCo (a)).

Why smooth random torques: piecewise-constant steps excite the A1 legs' damped joint modes
(I_calf / b = 3.6 ms with Menagerie's damping), which a 2 ms RK4 step does not resolve: that
measures the step size against the legs, not the conservation of momentum.

This module lives in host_tools because the CLI does; the MuJoCo side (sim_harness, mujoco) is
imported only when the check runs, so `tailright` without MuJoCo still starts.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from host_tools.cli import load_robot_or_say
from host_tools.model import TailModel
from onboard.common import so3

CASES_YPR_DEG: tuple[tuple[float, float, float], ...] = ((15, 25, 35), (40, 40, 30), (0, 30, 30), (0, 0, -50))
HEIGHT = 1.85
HORIZON = 0.4
DT = 0.002
TOL_CROSS = 1e-6  # rad
TOL_MOMENTUM = 1e-6  # relative to the tail's momentum scale
TOL_COM = 1e-6  # m
TOL_PLANAR = 1e-9  # rad
MIN_ORDER_RATIO_HOST = 12.0  # fourth order gives 16
MIN_ORDER_RATIO_MUJOCO = 6.0  # MuJoCo (b): 8-14 observed; see the figure's note
SEED = 20230529


@dataclass(frozen=True)
class CheckFigure:
    """One printed figure. `passed` is value <= tolerance, or >= for a lower bound."""

    name: str
    value: float
    tolerance: float
    unit: str = ""
    lower_bound: bool = False
    note: str = ""
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        if not math.isfinite(self.value):
            return False
        return self.value >= self.tolerance if self.lower_bound else self.value <= self.tolerance

    def line(self) -> str:
        rel = ">=" if self.lower_bound else "<="
        status = "PASS" if self.passed else "FAIL"
        unit = f" {self.unit}" if self.unit else ""
        text = f"{status}  {self.name}: {self.value:.3e}{unit} (tolerance {rel} {self.tolerance:g}{unit})"
        return text + (f"\n      {self.note}" if self.note else "")

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["passed"] = self.passed
        return d


# --------------------------------------------------------------------------- inputs


def reference_torques(n: int, dt: float) -> np.ndarray:
    """The fixed cross-check sequence: a smooth multi-sine per joint, |tau| < 9 N m, (n, 2)."""
    t = np.arange(n) * dt
    pitch = 6.0 * np.sin(2 * np.pi * 2.5 * t) + 2.5 * np.sin(2 * np.pi * 6.1 * t + 0.7)
    yaw = 5.0 * np.sin(2 * np.pi * 1.7 * t + 1.1) - 3.0 * np.sin(2 * np.pi * 4.3 * t)
    return np.stack([pitch, yaw], axis=1)


def random_torque_fn(seed: int = SEED) -> Callable[[float], np.ndarray]:
    """Smooth random torques tau(t) within +-9 N m: four random sines per joint through tanh."""
    rng = np.random.default_rng(seed)
    freq, phase, amp = rng.uniform(1, 8, (2, 4)), rng.uniform(0, 2 * np.pi, (2, 4)), rng.uniform(-1, 1, (2, 4))

    def tau(t: float) -> np.ndarray:
        return 9.0 * np.tanh((amp * np.sin(2 * np.pi * freq * t + phase)).sum(axis=1) / 2.0)

    return tau


def retraction_speed(t: float, l_from: float = 0.49, l_to: float = 0.2, duration: float = 0.25) -> float:
    """Half-cosine retraction: peak 1.8 m/s, inside the drive's 2 m/s."""
    if t >= duration:
        return 0.0
    return -(l_from - l_to) * 0.5 * np.pi / duration * np.sin(np.pi * t / duration)


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    """Geodesic angle via the log (accurate to 1e-16 where arccos of a dot product stops at 1e-8)."""
    return float(np.linalg.norm(so3.quat_log(so3.quat_mul(so3.quat_conj(q1), q2))))


# --------------------------------------------------------------------------- 1. cross-check


def _mujoco_rollout_tsrbd(robot: Any, x0: np.ndarray, us: np.ndarray, dt: float) -> np.ndarray:
    # MuJoCo only when the check runs (module docstring)
    import mujoco

    from sim_harness import mjcf, mjsim

    model = mjcf.load_model(robot, "tsrbd", "2dof", integrator="RK4", timestep=dt)
    data = mujoco.MjData(model)
    mjsim.set_mujoco_state(model, data, x0)
    xs = [mjsim.state_from_mujoco(model, data)]
    acts = [mjsim.actuator_id(model, n) for n in mjcf.TAIL_JOINTS[:2]]
    for u in us:
        data.ctrl[acts] = u
        mujoco.mj_step(model, data)
        xs.append(mjsim.state_from_mujoco(model, data))
    return np.array(xs)


def check_crosscheck(robot: Any) -> list[CheckFigure]:
    n = int(round(HORIZON / DT))
    us = reference_torques(n, DT)
    figures = []
    for scheme in ("rk4_mujoco", "rk4"):
        host = TailModel.from_robot(robot, "2dof", scheme)
        per_case = {}
        for ypr in CASES_YPR_DEG:
            x0 = host.initial_state(ypr, HEIGHT)
            xh = host.rollout(x0, us, DT)[-1]
            xm = _mujoco_rollout_tsrbd(robot, x0, us, DT)[-1]
            per_case[str(list(ypr))] = {
                "attitude_rad": _angle_between(xh[3:7], xm[3:7]),
                "tail_angles_rad": float(np.max(np.abs(xh[7:9] - xm[7:9]))),
            }
        worst = max(max(c.values()) for c in per_case.values())
        label = "host 'rk4_mujoco' (MuJoCo's RK4 scheme)" if scheme == "rk4_mujoco" else "host 'rk4' (reference)"
        figures.append(CheckFigure(
            name=f"1. {label} vs MuJoCo (a) RK4 2 ms, final attitude and tail angles, worst of 4 cases",
            value=worst, tolerance=TOL_CROSS, unit="rad",
            details={"cases": per_case, "scheme": scheme},
        ))
    return figures


# --------------------------------------------------------------------------- 2. momentum


def _host_momentum_run(robot: Any, tail: str, dt: float) -> tuple[float, float]:
    host = TailModel.from_robot(robot, tail, "rk4")
    n = int(round(HORIZON / dt))
    tau = random_torque_fn()
    us = np.array([np.r_[tau(k * dt), [retraction_speed(k * dt)] if tail == "3dof" else []] for k in range(n)])
    xs = host.rollout(host.initial_state(CASES_YPR_DEG[0], HEIGHT), us, dt)
    h = np.linalg.norm(host.angular_momentum(xs), axis=-1)
    return float(h.max()), float(np.max(host.tail_momentum_scale(xs)))


def _a1_flight_run(robot: Any, dt: float, seconds: float, observe: Callable[[Any, Any], None]) -> None:
    """Model (b) high in the air (no contact possible), legs on the flight PD, tail at full length,
    smooth random tail torques; `observe(model, data)` at the start and after every step."""
    # MuJoCo only when the check runs (module docstring)
    import mujoco

    from sim_harness import mjcf, mjsim

    model = mjcf.load_model(robot, "a1", "3dof", integrator="RK4", timestep=dt)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[2] = 5.0
    data.ctrl[mjsim.actuator_id(model, mjcf.TAIL_JOINTS[2])] = robot.tail.length_range[1]
    mujoco.mj_forward(model, data)
    pd = mjsim.LegPd.flight(model, robot)
    acts = [mjsim.actuator_id(model, n) for n in mjcf.TAIL_JOINTS[:2]]
    tau = random_torque_fn()
    mujoco.mj_forward(model, data)
    observe(model, data)
    for _ in range(int(round(seconds / dt))):
        data.ctrl[acts] = tau(data.time)
        pd.apply(data)
        mujoco.mj_step(model, data)
        if data.ncon:
            raise RuntimeError("model (b) touched the ground during the in-air check")
        observe(model, data)


def _mujoco_momentum_run(robot: Any, dt: float) -> tuple[float, float]:
    # MuJoCo only when the check runs (module docstring)
    from sim_harness import mjsim

    h_max, scale = [0.0], [0.0]

    def observe(model: Any, data: Any) -> None:
        mom = mjsim.momentum(model, data)
        h_max[0] = max(h_max[0], float(np.linalg.norm(mom.angmom)))
        scale[0] = max(scale[0], mom.tail_scale)

    _a1_flight_run(robot, dt, HORIZON, observe)
    return h_max[0], scale[0]


def _momentum_figures(label: str, run: Callable[[float], tuple[float, float]], min_ratio: float,
                      note: str) -> list[CheckFigure]:
    (h2, s2), (h1, s1) = run(0.002), run(0.001)
    rel2, rel1 = h2 / s2, h1 / s1
    ratio = rel2 / rel1 if rel1 > 0 else math.inf
    return [
        CheckFigure(name=f"2. angular momentum about the CoM, {label}, 2 ms, / tail momentum scale",
                    value=rel2, tolerance=TOL_MOMENTUM,
                    details={"h_max_2ms": h2, "scale_2ms": s2, "h_max_1ms": h1, "scale_1ms": s1, "rel_1ms": rel1}),
        CheckFigure(name=f"2. {label}: error ratio 2 ms / 1 ms (16 = fourth order)", value=ratio,
                    tolerance=min_ratio, lower_bound=True, note=note),
    ]


def check_momentum(robot: Any) -> list[CheckFigure]:
    figures = _momentum_figures("host 2-DoF rk4", lambda dt: _host_momentum_run(robot, "2dof", dt),
                                MIN_ORDER_RATIO_HOST, "")
    figures += _momentum_figures("host 3-DoF rk4 (retracting 0.49 -> 0.2 m)",
                                 lambda dt: _host_momentum_run(robot, "3dof", dt), MIN_ORDER_RATIO_HOST, "")
    figures += _momentum_figures(
        "MuJoCo (b) A1 in the air, legs on the flight PD, RK4", lambda dt: _mujoco_momentum_run(robot, dt),
        MIN_ORDER_RATIO_MUJOCO,
        "MuJoCo's own RK4 on the full multibody, momentum from mj_subtreeVel on the root; the leg PD "
        "is sampled per step and the frictionloss constraint's time constant follows the step, so "
        "the ratio need not be 16 (8 to 14 seen while tuning the model); bounded at 6 rather than 12",
    )
    return figures


# --------------------------------------------------------------------------- 3. CoM parabola


def check_com_parabola(robot: Any, seconds: float = 0.6) -> list[CheckFigure]:
    # MuJoCo only when the check runs (module docstring)
    from sim_harness import mjsim

    g = np.array([0.0, 0.0, -float(robot.gravity)])
    host = TailModel.from_robot(robot, "2dof", "rk4")
    n = int(round(seconds / DT))
    tau = random_torque_fn()
    xs = host.rollout(host.initial_state(CASES_YPR_DEG[1], HEIGHT), np.array([tau(k * DT) for k in range(n)]), DT)
    t = np.arange(n + 1) * DT
    com = host.system_com(xs)
    host_err = float(np.max(np.linalg.norm(com - (com[0] + 0.5 * g * t[:, None] ** 2), axis=1)))

    start: list[np.ndarray] = []
    err = [0.0]

    def observe(model: Any, data: Any) -> None:
        mom = mjsim.momentum(model, data)
        if not start:
            start.append(mom.com)
        err[0] = max(err[0], float(np.linalg.norm(mom.com - (start[0] + 0.5 * g * data.time**2))))

    _a1_flight_run(robot, 0.001, seconds, observe)
    return [
        CheckFigure(name=f"3. system CoM vs free-fall parabola over {seconds} s, host 2-DoF rk4 2 ms",
                    value=host_err, tolerance=TOL_COM, unit="m"),
        CheckFigure(name=f"3. system CoM vs free-fall parabola over {seconds} s, MuJoCo (b) RK4 1 ms",
                    value=err[0], tolerance=TOL_COM, unit="m"),
    ]


# --------------------------------------------------------------------------- 4. planar effectiveness


def planar_ratio(robot: Any) -> float:
    """-(mu l^2)/(I_b,yy + mu l^2), mu = m_b m_t / (m_b + m_t), l the full tail length."""
    mb, mt = float(robot.body.mass), float(robot.tail.mass)
    mu_l2 = mb * mt / (mb + mt) * float(robot.tail.length_range[1]) ** 2
    return -mu_l2 / (float(robot.body.inertia_diag[1]) + mu_l2)


def _pitch_angle(q: np.ndarray) -> float:
    """Rotation angle about +y of a quaternion that rotates about y only."""
    return 2.0 * math.atan2(float(q[1]), float(q[3]))


def check_planar(robot: Any) -> list[CheckFigure]:
    at_com = dataclasses.replace(robot, tail=dataclasses.replace(robot.tail, base_position=(0.0, 0.0, 0.0)))
    ratio = planar_ratio(at_com)
    n = int(round(HORIZON / DT))
    t = np.arange(n) * DT
    us = np.stack([4.0 * np.sin(2 * np.pi * t / HORIZON), np.zeros(n)], axis=1)  # swing out and stop
    host = TailModel.from_robot(at_com, "2dof", "rk4")
    x0 = host.initial_state((0.0, 0.0, 0.0), HEIGHT)
    figures = []
    for label, xs in (("host 2-DoF rk4", host.rollout(x0, us, DT)),
                      ("MuJoCo (a) RK4", _mujoco_rollout_tsrbd(at_com, x0, us, DT))):
        body = np.array([_pitch_angle(q) for q in xs[:, 3:7]])
        swing = xs[:, 7] - xs[0, 7]
        err = float(np.max(np.abs((body - body[0]) - ratio * swing)))
        figures.append(CheckFigure(
            name=f"4. planar effectiveness, tail joint at the body CoM, {label}: |d pitch_body - r d pitch_tail|",
            value=err, tolerance=TOL_PLANAR, unit="rad",
            note=f"r = {ratio:.6f}; tail swing up to {np.degrees(np.max(np.abs(swing))):.1f} deg",
            details={"ratio": ratio, "max_swing_rad": float(np.max(np.abs(swing)))},
        ))
    return figures


# --------------------------------------------------------------------------- report


@dataclass(frozen=True)
class CheckReport:
    robot: str
    mujoco_version: str
    figures: list[CheckFigure]
    mass_budget: dict[str, Any]

    @property
    def passed(self) -> bool:
        return all(f.passed for f in self.figures)

    def text(self) -> str:
        b = self.mass_budget
        lines = [f"tailright model check: robot {self.robot}, MuJoCo {self.mujoco_version}"]
        lines += [f.line() for f in self.figures]
        if b:
            lines.append(
                "INFO  A1 model (b) mass budget: trunk {trunk_mass:.4f} kg; trunk + legs in the flight posture "
                "have inertia diag {diag} kg m^2 about their CoM vs configured {target}{exact}".format(
                    trunk_mass=b["trunk_mass"], diag=np.round(np.diag(b["composite_inertia"]), 4).tolist(),
                    target=np.round(np.diag(b["target_inertia"]), 4).tolist(),
                    exact=" (exact)" if b["exact"] else
                    f" (not reachable with a physical trunk; nearest, residual {b['residual']:.4f})")
            )
        lines.append("ALL PASS" if self.passed else f"{sum(not f.passed for f in self.figures)} FAIL")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "mujoco_version": self.mujoco_version, "passed": self.passed,
                "figures": [f.as_dict() for f in self.figures], "mass_budget": self.mass_budget}


def _mass_budget(robot: Any) -> dict[str, Any]:
    if getattr(robot, "legs", None) is None:
        return {}
    # MuJoCo only when the check runs (module docstring)
    from sim_harness import mjcf

    b = mjcf.a1_mass_budget(robot)
    return {"trunk_mass": b.trunk_mass, "trunk_inertia": b.trunk_inertia.tolist(),
            "composite_inertia": b.composite_inertia.tolist(), "target_inertia": b.target_inertia.tolist(),
            "body_com_in_trunk": b.body_com.tolist(), "exact": b.exact, "residual": b.residual}


def run_checks(robot: Any) -> CheckReport:
    """All figures; figures 2 and 3 simulate model (b), so the robot needs a legs section."""
    # MuJoCo only when the check runs (module docstring)
    import mujoco

    if getattr(robot, "legs", None) is None:
        raise ValueError(f"robot {robot.name!r} has no legs: the model check needs the A1 (model (b))")
    figures = check_crosscheck(robot) + check_momentum(robot) + check_com_parabola(robot) + check_planar(robot)
    return CheckReport(robot.name, mujoco.__version__, figures, _mass_budget(robot))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _run(args: argparse.Namespace) -> int:
    robot = load_robot_or_say(args.robot, "model check")
    if robot is None:
        return 2
    report = run_checks(robot)
    if args.json:
        print(json.dumps(report.as_dict(), default=_json_default, allow_nan=True))
    else:
        print(report.text())
    return 0 if report.passed else 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `tailright model check [--json] [--robot NAME]`."""
    model = subparsers.add_parser("model", help="check the planner's model against MuJoCo and physics")
    sub = model.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    check = sub.add_parser("check", help="print the model agreement figures with tolerances (exit 1 on FAIL)")
    check.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    check.add_argument("--robot", default="a1_tail", help="robot name or YAML path (default a1_tail)")
    check.set_defaults(func=_run)
    return model
