"""One plan: solve a reorientation problem and make it an `onboard.plans.records.Plan`; `tailright plan`.

    tailright plan --robot a1_tail --init-ypr 15,25,35 [--height 1.85] [--tail 2dof|3dof]
                   [--reference] [--compare-retraction] [--json] [-o sim-a.tlib]

`--reference` solves the reference problem exactly (host_tools.problem.reference_problem); otherwise the
flight problem (host_tools.problem: level and still at the predicted touch-down).

Initial guess: without a warm start, the cheapest of 13 open-loop swings
(problem.screened_warm_start; the problem has several local minima). `init="zero"` is the
paper's start from zero torques.

2-DoF flight plans (`--retraction planned`, the default) are solved on the 3-DoF model with
the length rate held to the retraction schedule (full length, then retract_speed down to the
landing length from retract_start = touch-down - retraction time - 0.05 s, what the daemon
does): the plan knows what the retraction does to the body and compensates with the joints.
The record is a 2-DoF plan (length dropped from the state and the gains, kept in `length`).
`--retraction separate` is the paper's way: plan at full length (holding still over the
retraction window), retract separately.

3-DoF vs 2-DoF (`--compare-retraction`, `compare_retraction`), attitude error at touch-down on
the 3-DoF model, open loop, deg:

    case              3-DoF plan   2-DoF + separate retraction   2-DoF planned retraction
    sim-a 1.85 m         0.64            8.94 (plan alone 0.59)          0.69
    a1-exp 1.0 m         1.36           30.1  (plan alone 28.2)          1.93

The separate retraction of the offset tail turns the body (the paper's A1 drop kept ~10 deg);
at 1 m the 2-DoF plan also loses the retraction window's time for swinging.

Gains. The DDP's own gains are the LQR of the PLANNING cost, whose input weight (1e-3) is
tiny against the terminal weights: near touch-down they become dead-beat (up to 3e4 N m/rad
for the short 3-DoF tail, beyond onboard.plans.validation.GAIN_BOUND) and, with a 1.4x heavier tail in the
model, left the 3-DoF body turning at 1 rad/s at touch-down. Flight plans therefore carry the
gains of a time-varying LQR on the plan's own linearisation with TRACKING weights (`TrackingWeights`:
attitude 300, body rate 1, joints 3, joint rates 0.1, torque 0.01, length rate 1 per node,
and the planning terminal cost at the end), which hold the attitude against that model error.

Attitude first, joints 3 (not larger): a tail heavier than planned lags its reference while the
body, which feels the torque whatever the tail's mass, stays nearer its own; a large joint weight
then spends torque pulling the tail back onto its path and turns the body past level.

The reference plan written by `tailright plan --reference` carries the tracking gains too (the
DDP's own reach 1.4e4 on sim-b near the end, beyond GAIN_BOUND, and are not what a robot should
fly); its JSON reports the largest DDP gain (`ddp_gain_max_abs`). `--gains ddp` writes the
solver's gains where they fit the bound and refuses, with one line and exit 1, where they do not.
The benchmark reads the solver's gains from `solve_plan(..., reference=True)` as before.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from importlib.metadata import version
from typing import Any

import numpy as np

from host_tools import ddp
from host_tools import problem as P
from host_tools.cli import height_arg, load_robot_or_say, max_iter_arg, writable_output
from host_tools.ddp_backward import backward_pass, sweep_data
from host_tools.model import TailModel
from onboard.common import so3
from onboard.plans.records import Library, LibraryError, Plan, quantize_gains
from onboard.plans.tlib import write_library


def tool_version() -> str:
    try:
        return f"tailright {version('tailright')}"
    except Exception:  # not installed as a distribution (a source checkout)
        return "tailright 0.0.0+source"


@dataclass(frozen=True)
class TrackingWeights:
    """Per-node weights of the tracking LQR whose gains a flight plan carries (module docstring).

    The attitude weight dominates: at 1 m the plans use the torque limits almost throughout, so
    the little headroom there is must go to the body's error, not to the tail's path."""

    attitude: float = 300.0
    omega: float = 1.0
    joints: float = 3.0
    joint_rates: float = 0.1
    torque: float = 0.01
    length_rate: float = 1.0


@dataclass(frozen=True)
class PlanOutcome:
    plan: Plan
    problem: P.TailProblem
    result: ddp.Result
    solve_time_s: float
    figures: dict[str, float] = field(default_factory=dict)
    model_K: np.ndarray | None = None  # the gains on the problem's own tangent (before make_plan)

    @property
    def converged(self) -> bool:
        return self.result.converged


class Models:
    """Models per tail variant, built once (the CasADi graphs take a fraction of a second)."""

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self._models: dict[str, TailModel] = {}

    def get(self, tail: str) -> TailModel:
        if tail not in self._models:
            self._models[tail] = TailModel.from_robot(self.robot, tail)
        return self._models[tail]


def build_problem(robot: Any, model: TailModel, ypr_deg: tuple[float, float, float], height: float,
                  reference: bool = False, N: int | None = None, plan_tail: str | None = None,
                  start: tuple[float, float] = (0.0, 0.0)) -> tuple[P.TailProblem, P.FlightSchedule]:
    """The problem of one plan and its schedule (the reference problem gets a flat one)."""
    if reference:
        prob = P.reference_problem(model, ypr_deg, height, N=N or P.REFERENCE_N)
        full = float(robot.tail.length_range[1])
        sched = P.FlightSchedule(N=prob.N, dt=prob.dt, touchdown_time=max(P.touchdown_time(robot, height), prob.N * prob.dt),
                                 retract_start=prob.N * prob.dt, length=np.full(prob.N + 1, full))
        return prob, sched
    return P.flight_problem(model, robot, ypr_deg, height, N=N, plan_tail=plan_tail, start=start)


def tracking_gains(prob: P.TailProblem, xs: np.ndarray, us: np.ndarray,
                   w: TrackingWeights = TrackingWeights(), n_feedback: int | None = None) -> np.ndarray:
    """K (N, n_feedback, ndx) of the time-varying LQR around (xs, us) with tracking weights.

    Only the first n_feedback inputs (default all) take feedback; the others are played as
    planned (a 2-DoF plan's scheduled length rate)."""
    m, N = prob.model, prob.N
    ndx, nv, nt = m.ndx, m.nv, m.layout.nt
    nu = m.nu if n_feedback is None else n_feedback
    _, A, B = m.step_derivs(xs[:-1], us, prob.dt)
    B = np.ascontiguousarray(B[:, :, :nu])
    diag = np.zeros(ndx)
    diag[3:6] = w.attitude
    diag[6 : 6 + nt] = w.joints
    diag[ndx - nv + 3 : ndx - nv + 6] = w.omega
    diag[ndx - nv + 6 :] = w.joint_rates
    Lxx = np.broadcast_to(np.diag(diag), (N + 1, ndx, ndx)).copy()
    Lxx[N] += prob.terminal_derivs(xs[-1]).lfxx
    r = ([w.torque, w.torque] + [w.length_rate])[:nu]
    luu = np.broadcast_to(np.diag(r), (N, nu, nu)).copy()
    data = sweep_data(np.zeros((N + 1, ndx)), Lxx, np.zeros((N, nu)), luu, np.zeros((N, nu, ndx)), A, B,
                      np.zeros((N, ndx)))
    bw = backward_pass(data, 0.0, None, None, np.zeros((N, nu)))
    if bw is None:  # cannot happen with R > 0 and PSD Lxx; say so rather than fly nothing
        raise RuntimeError("tracking LQR: Quu not positive definite")
    return bw.K


def simulate_tracking(prob: P.TailProblem, xs: np.ndarray, us: np.ndarray, K: np.ndarray,
                      model: TailModel) -> np.ndarray:
    """Closed loop of the onboard law u = sat(u_ref + K (x (-) x_ref)) on `model` (p, dp unmeasured)."""
    ref = prob.model
    nv, ndx = ref.nv, ref.ndx
    lo_l, hi_l = ref.params.length_range
    x = prob.x0.copy()
    out = np.empty_like(xs)
    out[0] = x
    nk = K.shape[1]  # inputs with feedback; the rest are played as planned
    for k in range(prob.N):
        dx = ref.diff(xs[k], x)
        dx[0:3] = 0.0
        dx[ndx - nv : ndx - nv + 3] = 0.0
        u = us[k].copy()
        u[:nk] += K[k] @ dx
        u = np.clip(u, prob.u_lower, prob.u_upper)
        if ref.nu == 3 and ((x[9] <= lo_l and u[2] < 0) or (x[9] >= hi_l and u[2] > 0)):
            u[2] = 0.0
        x = model.step(x, u, prob.dt)
        out[k + 1] = x
    return out


def _plan_name(tail: str, ypr: tuple[float, float, float], height: float, reference: bool) -> str:
    y, p, r = (f"{v:+g}" for v in ypr)
    return f"{'ref' if reference else tail}_y{y}_p{p}_r{r}_h{height:g}"


#: Columns of the 3-DoF state / tangent that a 2-DoF plan drops (length and its rate).
_LENGTH_STATE = (9, 18)
_LENGTH_TANGENT = (8, 17)


def make_plan(name: str, prob: P.TailProblem, sched: P.FlightSchedule, height: float, xs: np.ndarray,
              us: np.ndarray, K: np.ndarray, figures: dict[str, float], tail: str | None = None) -> Plan:
    """The Plan record of a solution. tail "2dof" on a 3-DoF problem (the scheduled
    retraction): the length leaves the state (recorded in `length`), K keeps the torque rows."""
    tail = tail or prob.model.tail
    xs = xs.copy()
    xs[:, 3:7] /= np.linalg.norm(xs[:, 3:7], axis=1, keepdims=True)
    if prob.model.tail == "3dof":
        length = xs[:, 9].copy()
        # retraction starts where the plan first commands a real retraction rate (the barrier
        # keeps the length a few mm inside its maximum before that)
        fast = np.flatnonzero(us[:, 2] < -0.1 * prob.model.params.retract_speed)
        retract_start = float(prob.times[int(fast[0])]) if fast.size else float(sched.touchdown_time)
    else:
        length, retract_start = sched.length.copy(), float(sched.retract_start)
    if tail == "2dof" and prob.model.tail == "3dof":
        xs = np.delete(xs, _LENGTH_STATE, axis=1)
        us = us[:, :2]
        K = np.delete(K[:, :2, :], _LENGTH_TANGENT, axis=2)
    return Plan(name=name, tail=tail, init_quat=xs[0, 3:7].copy(), height=float(height), t=prob.times,
                xs=xs, us=np.array(us), K=quantize_gains(np.array(K)), length=length, retract_start=retract_start,
                touchdown_time=float(sched.touchdown_time), figures=dict(figures))


RETRACTIONS = ("planned", "separate")

#: Solver tolerances of flight plans: a relative Newton decrement of 1e-6 (the reference problem
#: keeps the solver's 1e-9, to compare with IPOPT), stages ended at their barrier weight, a
#: relative cost change of 1e-5 between stages. The DDP's Gauss-Newton tail converges linearly
#: on these problems (at ~0.97 per iteration on some), so the last digits cost ~30 % of the
#: iterations; on seven grid points of the 3-DoF library (637 -> 451 iterations) the touch-down
#: attitude errors agreed to 0.01 deg and the violations stayed <= 3e-6.
FLIGHT_SOLVER = ddp.SolverOptions(stop_tol=1e-6, cost_tol=1e-5, barrier_inner_rel=1.0)


def solver_options(reference: bool, max_iter: int | None = None) -> ddp.SolverOptions:
    """The solver's options for a plan: the defaults for the reference problem, FLIGHT_SOLVER else."""
    base = ddp.SolverOptions() if reference else FLIGHT_SOLVER
    return replace(base, max_iter=max_iter) if max_iter else base


def solve_plan(robot: Any, ypr_deg: tuple[float, float, float], height: float = P.REFERENCE_HEIGHT,
               tail: str = "2dof", reference: bool = False, *, models: Models | None = None,
               options: ddp.SolverOptions | None = None, warm: ddp.WarmStart | None = None,
               name: str | None = None, N: int | None = None, gains: str | None = None,
               robustness: bool = False, init: str = "screen", retraction: str = "planned",
               start: tuple[float, float] = (0.0, 0.0)) -> PlanOutcome:
    """Solve one plan.

    gains: "ddp" (the solver's) or "tracking" (default for flight plans). init (without
    `warm`): "screen" (problem.screened_warm_start, timed with the solve) or "zero" (zero
    torques, x0 repeated). retraction (2-DoF flight plans): "planned" solves on the 3-DoF model
    with the length on its schedule, "separate" on the full-length 2-DoF model, holding still
    while a retraction the plan does not know about happens (the paper's way). start: the
    tail's (pitch, yaw) at release, rad (flight plans; see solve_flight).
    """
    if init not in ("screen", "zero"):
        raise ValueError(f"init must be 'screen' or 'zero', got {init!r}")
    if retraction not in RETRACTIONS:
        raise ValueError(f"retraction must be one of {RETRACTIONS}, got {retraction!r}")
    models = models or Models(robot)
    on_3dof = tail == "3dof" or (not reference and retraction == "planned")
    model = models.get("3dof" if on_3dof else "2dof")
    if reference and any(start):
        raise ValueError("the reference problem starts the tail at zero")
    prob, sched = build_problem(robot, model, ypr_deg, height, reference, N, plan_tail=tail, start=start)
    t0 = time.perf_counter()
    if warm is None and init == "screen":
        warm = P.screened_warm_start(prob)
    res = ddp.solve(prob.to_ddp(), options or solver_options(reference), warm)
    solve_time = time.perf_counter() - t0
    gains = gains or ("ddp" if reference else "tracking")
    if gains not in ("ddp", "tracking"):
        raise ValueError(f"gains must be 'ddp' or 'tracking', got {gains!r}")
    n_feedback = 2 if tail == "2dof" else None
    K = res.K[:, :n_feedback] if gains == "ddp" else tracking_gains(prob, res.xs, res.us, n_feedback=n_feedback)
    figures = {
        "final_attitude_error_deg": prob.final_error_deg(res.xs),
        "cost": float(res.cost),
        "max_violation": float(res.max_violation),
        "iterations": float(res.iterations),
        "solve_time_s": float(solve_time),
        "converged": float(res.converged),
        "final_body_rate": float(np.linalg.norm(res.xs[-1, model.nq + 3 : model.nq + 6])),
    }
    if robustness:
        heavy = TailModel(model.params.with_(tail_mass=1.4 * model.params.tail_mass), model.tail)
        xs_h = simulate_tracking(prob, res.xs, res.us, K, heavy)
        figures["tracking_error_1p4_tail_deg"] = prob.final_error_deg(xs_h)
    name = name or _plan_name(tail, ypr_deg, height, reference)
    plan = make_plan(name, prob, sched, height, res.xs, res.us, K, figures, tail=tail)
    return PlanOutcome(plan=plan, problem=prob, result=res, solve_time_s=solve_time, figures=figures,
                       model_K=K)


# ---------------------------------------------------------------------------- start pose
#: A zero-pose plan ending farther than this from level tries the START_POSES.
START_SEARCH_DEG = 3.0
#: A start pose is flown only if its plan ends this much nearer level than the zero pose's: it
#: costs a move of the tail before arming, and the zero pose is the paper's start.
START_GAIN_DEG = 1.0
#: Tail (pitch, yaw) starts in deg tried per sign of the body's initial pitch; the second pair
#: of each is mirrored in yaw by the sign of the roll and tried only with a roll. From the zero
#: pose the pitch joint swings at most 90 deg one way (its -90 limit) and 120 the other (the
#: workspace cone), which bounds the body pitch a planar swing undoes to roughly 0.4 x that.
#: Starting at the far side of the range nearly doubles the swing, and a yawed start turns part
#: of it into roll; 10 deg of margin to the limits is kept for tracking. Measured (the plan's own
#: final tilt at 1 m, deg, zero pose -> best start): pitch -45: 22.1 -> 1.7 (110, 0); pitch +45:
#: 12.7 -> 1.7 (-80, 0); pitch -45 roll 30: 21.6 -> 2.0 (110, -30); pitch -30 roll 60: 8.1 ->
#: 1.5 (60, -60); pitch +45 roll 60: 14.6 -> 1.8 (-80, 60); pitch -45 roll 60: 25.8 -> 4.3 (60, -60).
START_POSES: dict[int, tuple[tuple[float, float], ...]] = {
    -1: ((60.0, 0.0), (110.0, 0.0), (60.0, -60.0), (110.0, -30.0)),
    0: ((-45.0, 0.0), (60.0, 0.0), (60.0, -60.0), (-80.0, 60.0)),
    1: ((-45.0, 0.0), (-80.0, 0.0), (-80.0, 60.0), (-45.0, 30.0)),
}


def start_poses(ypr_deg: tuple[float, float, float]) -> tuple[tuple[float, float], ...]:
    """The (pitch, yaw) starts, rad, a plan from this attitude tries after the zero pose.

    A nose-up body (pitch < 0) is righted by a tail swinging towards negative pitch, so its
    tail starts at positive pitch, and the other way round; a rolled body (roll > 0) starts
    the nose-up tail yawed to negative yaw. The robot is mirror-symmetric, so roll < 0 mirrors
    the yaw."""
    sign, roll = int(np.sign(ypr_deg[1])), float(np.sign(ypr_deg[2]))
    poses = START_POSES[sign] if roll else START_POSES[sign][:2]
    return tuple((math.radians(p), math.radians(roll * y)) for p, y in poses)


#: The largest constraint violation a plan a library holds may have.
VIOLATION_TOL = 1e-4


def usable(outcome: PlanOutcome) -> bool:
    """Converged within VIOLATION_TOL: a plan a library may hold."""
    return outcome.converged and outcome.result.max_violation <= VIOLATION_TOL


def better_start(robot: Any, ypr_deg: tuple[float, float, float], height: float, tail: str,
                 zero: PlanOutcome, *, models: Models | None = None, options: ddp.SolverOptions | None = None,
                 name: str | None = None) -> PlanOutcome:
    """The plan to fly given the zero-pose outcome: itself if it ends within START_SEARCH_DEG of
    level; else the start pose whose plan ends nearest level, if at least START_GAIN_DEG nearer
    (the daemon moves the tail there before arming) or if the zero-pose solve failed."""
    if usable(zero) and zero.figures["final_attitude_error_deg"] <= START_SEARCH_DEG:
        return zero

    def error(o: PlanOutcome) -> float:
        return o.figures["final_attitude_error_deg"] + (START_GAIN_DEG if o is zero else 0.0)

    best = zero if usable(zero) else None
    for start in start_poses(ypr_deg):
        out = solve_plan(robot, ypr_deg, height, tail, models=models, options=options, name=name, start=start)
        if usable(out) and (best is None or error(out) < error(best)):
            best = out
    if best is None:
        return zero
    if best is not zero and zero.result.converged:
        best.figures["zero_pose_final_error_deg"] = zero.figures["final_attitude_error_deg"]
        best.plan.figures["zero_pose_final_error_deg"] = zero.figures["final_attitude_error_deg"]
    return best


def solve_flight(robot: Any, ypr_deg: tuple[float, float, float], height: float, tail: str = "2dof",
                 *, models: Models | None = None, options: ddp.SolverOptions | None = None,
                 warm: ddp.WarmStart | None = None, name: str | None = None) -> tuple[PlanOutcome, PlanOutcome]:
    """(flown, zero-pose) outcomes of a flight plan (better_start picks the flown one). The
    zero-pose outcome is what warm-starts a neighbour's zero-pose solve."""
    models = models or Models(robot)
    zero = solve_plan(robot, ypr_deg, height, tail, models=models, options=options, warm=warm, name=name)
    return better_start(robot, ypr_deg, height, tail, zero, models=models, options=options, name=name), zero


# ---------------------------------------------------------------------------- 2-DoF vs 3-DoF
@dataclass(frozen=True)
class RetractionComparison:
    """Attitude error at the predicted touch-down, all on the 3-DoF model (open loop)."""

    error_3dof_deg: float  # the 3-DoF plan
    error_2dof_retract_deg: float  # 2-DoF plan at full length, then a separate retraction
    error_2dof_plan_deg: float  # that 2-DoF plan on its own full-length model
    error_2dof_scheduled_deg: float  # the 2-DoF plan that knows its retraction schedule
    touchdown_time: float


def retract_open_loop(model3: TailModel, plan2: Plan, dt: float) -> np.ndarray:
    """The 2-DoF plan's torques on the 3-DoF model, the length driven at the retract speed from
    retract_start to the landing length (as the daemon does): states (N+1, 19)."""
    x2 = plan2.xs[0]
    full = model3.params.length_range[1]
    x = np.concatenate([x2[:9], [full], x2[9:], [0.0]])
    v = model3.params.retract_speed
    out = [x]
    for k in range(plan2.n_steps):
        target = plan2.length[k + 1]
        rate = float(np.clip((target - x[9]) / dt, -v, v))
        x = model3.step(x, np.array([plan2.us[k, 0], plan2.us[k, 1], rate]), dt)
        out.append(x)
    return np.array(out)


def compare_retraction(robot: Any, ypr_deg: tuple[float, float, float], height: float,
                       models: Models | None = None, N: int | None = None) -> RetractionComparison:
    """3-DoF plan vs 2-DoF plan + separate open-loop retraction, at the same touch-down time
    (and the scheduled 2-DoF plan for reference)."""
    models = models or Models(robot)
    o3 = solve_plan(robot, ypr_deg, height, "3dof", models=models, N=N)
    o2 = solve_plan(robot, ypr_deg, height, "2dof", models=models, N=N, retraction="separate")
    os_ = solve_plan(robot, ypr_deg, height, "2dof", models=models, N=N, retraction="planned")
    xs = retract_open_loop(models.get("3dof"), o2.plan, o2.problem.dt)
    err = float(np.degrees(so3.geodesic_angle(o2.problem.target, xs[-1, 3:7])))
    return RetractionComparison(
        error_3dof_deg=o3.figures["final_attitude_error_deg"], error_2dof_retract_deg=err,
        error_2dof_plan_deg=o2.figures["final_attitude_error_deg"],
        error_2dof_scheduled_deg=os_.figures["final_attitude_error_deg"], touchdown_time=o3.plan.touchdown_time,
    )  # fmt: skip


# ---------------------------------------------------------------------------- CLI
def parse_ypr(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"--init-ypr {text!r}: need yaw,pitch,roll in degrees, e.g. 15,25,35")
    return vals  # type: ignore[return-value]


def one_plan_library(robot: Any, plans: list[Plan], meta: dict[str, Any] | None = None) -> Library:
    return Library(plans=tuple(plans), robot_name=robot.name, robot_hash=robot.hash(),
                   created_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                   tool_version=tool_version(), meta=meta or {})


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register `tailright plan`."""
    p = subparsers.add_parser("plan", help="solve one reorientation plan (print figures, write a .tlib)")
    p.add_argument("--robot", default="a1_tail", help="robot name or YAML path (default a1_tail)")
    p.add_argument("--init-ypr", type=parse_ypr, required=True, metavar="Y,P,R",
                   help="initial attitude [yaw, pitch, roll] in degrees (intrinsic Z-Y-X)")
    p.add_argument("--height", type=height_arg, default=P.REFERENCE_HEIGHT, help="drop height of the body CoM, m")
    p.add_argument("--tail", choices=("2dof", "3dof"), default="2dof")
    p.add_argument("--reference", action="store_true", help="the reference problem exactly (2dof only)")
    p.add_argument("--gains", choices=("ddp", "tracking"), default=None,
                   help="feedback gains written (default: tracking; ddp: the solver's own, refused beyond "
                        "the .tlib gain bound)")
    p.add_argument("--max-iter", type=max_iter_arg, default=None, help="solver iteration cap")
    p.add_argument("--retraction", choices=RETRACTIONS, default="planned",
                   help="2dof flight plans: plan with the retraction schedule on the 3-DoF model (planned, "
                        "default) or at full length holding still for a separate retraction (separate)")
    p.add_argument("--robustness", action="store_true", help="also track the plan with a 1.4x tail mass")
    p.add_argument("--compare-retraction", action="store_true",
                   help="3-DoF plan vs 2-DoF plan + open-loop retraction at touch-down (on the 3-DoF model)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--output", type=writable_output, default=None, help="write a one-plan .tlib here")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    robot = load_robot_or_say(args.robot, "plan")
    if robot is None:
        return 2
    if args.reference and args.tail != "2dof":
        print("tailright plan: --reference is the 2dof reference problem; drop --tail 3dof", file=sys.stderr)
        return 2
    models = Models(robot)
    options = solver_options(args.reference, args.max_iter)
    try:
        out = solve_plan(robot, args.init_ypr, args.height, args.tail, args.reference, models=models,
                         options=options, gains=args.gains or "tracking", robustness=args.robustness,
                         retraction=args.retraction)
    except ValueError as exc:  # e.g. a drop height below the landing clearance
        print(f"tailright plan: {exc}", file=sys.stderr)
        return 2
    report: dict[str, Any] = {k: out.figures[k] for k in out.figures}
    report.update(converged=out.converged, status=out.result.status, plan=out.plan.name, tail=args.tail,
                  retraction=None if args.reference or args.tail == "3dof" else args.retraction,
                  reference=bool(args.reference), horizon_s=float(out.plan.t[-1]),
                  touchdown_time_s=out.plan.touchdown_time, retract_start_s=out.plan.retract_start,
                  gains=args.gains or "tracking", ddp_gain_max_abs=float(np.max(np.abs(out.result.K))),
                  gain_max_abs=float(np.max(np.abs(out.plan.K))))
    if args.compare_retraction:
        cmp = compare_retraction(robot, args.init_ypr, args.height, models)
        report.update(touchdown_error_3dof_deg=cmp.error_3dof_deg,
                      touchdown_error_2dof_retract_deg=cmp.error_2dof_retract_deg,
                      touchdown_error_2dof_plan_deg=cmp.error_2dof_plan_deg,
                      touchdown_error_2dof_scheduled_deg=cmp.error_2dof_scheduled_deg)
    if args.output:
        try:
            write_library(args.output, one_plan_library(robot, [out.plan], {"command": "plan"}), robot=robot)
        except (LibraryError, OSError) as exc:
            print(f"tailright plan: not written to {args.output}: {exc}", file=sys.stderr)
            return 1
        report["output"] = str(args.output)
    if args.json:
        print(json.dumps(report))
    else:
        _print_report(report)
    return 0 if out.converged else 1


def _print_report(r: dict[str, Any]) -> None:
    print(f"plan {r['plan']} ({'reference problem' if r['reference'] else 'flight'}, {r['tail']}): {r['status']}")
    print(f"  final attitude error  {r['final_attitude_error_deg']:.3f} deg")
    print(f"  cost                  {r['cost']:.6g}")
    print(f"  max violation         {r['max_violation']:.3g}")
    print(f"  iterations            {int(r['iterations'])}")
    print(f"  wall time             {r['solve_time_s']:.3f} s")
    print(f"  horizon {r['horizon_s']:.3f} s, retract at {r['retract_start_s']:.3f} s, "
          f"touch-down {r['touchdown_time_s']:.3f} s")
    if "tracking_error_1p4_tail_deg" in r:
        print(f"  tracked with 1.4x tail mass: {r['tracking_error_1p4_tail_deg']:.3f} deg at the end")
    if "touchdown_error_3dof_deg" in r:
        print("  attitude error at touch-down (3-DoF model):")
        print(f"    3-DoF plan                             {r['touchdown_error_3dof_deg']:8.3f} deg")
        print(f"    2-DoF plan + open-loop retraction      {r['touchdown_error_2dof_retract_deg']:8.3f} deg")
        print(f"    (that 2-DoF plan on its full-length model {r['touchdown_error_2dof_plan_deg']:.3f} deg)")
        print(f"    2-DoF plan knowing its retraction      {r['touchdown_error_2dof_scheduled_deg']:8.3f} deg")
    if "output" in r:
        print(f"  wrote {r['output']}")
