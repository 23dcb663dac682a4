"""Physics invariants and exact derivatives of the tSRBD model (host_tools.model)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from host_tools.model import SCHEMES, TailModel, planar_effectiveness
from host_tools.model_compile import Compiler
from host_tools.model_params import ModelParams
from onboard.common import so3
from onboard.config import load_robot

ROBOT = load_robot("a1_tail")
PARAMS = ModelParams.from_robot(ROBOT)
VM = Compiler(enabled=False)  # the tests exercise the expressions; compilation is tested apart
TAILS_SCHEMES = [(t, s) for t in ("2dof", "3dof") for s in SCHEMES]


@pytest.fixture(scope="module")
def models() -> dict[tuple[str, str], TailModel]:
    return {(t, s): TailModel(PARAMS, tail=t, scheme=s, compiler=VM) for t, s in TAILS_SCHEMES}


def random_state(m: TailModel, rng: np.random.Generator, speed: float = 1.0) -> np.ndarray:
    """A state away from the point-mass singularity (|yaw| < 60 deg), arbitrary attitude."""
    x = m.initial_state(tuple(rng.uniform(-180, 180, 3)), q_t=_qt(m, rng))
    x[m.nq :] = rng.normal(size=m.nv) * speed
    if m.layout.nt == 3:
        x[-1] = rng.uniform(-2, 2)
    return x


def _qt(m: TailModel, rng: np.random.Generator) -> np.ndarray:
    qt = [rng.uniform(-1.0, 2.0), rng.uniform(-1.0, 1.0)]
    return np.array(qt + ([rng.uniform(0.12, 0.49)] if m.layout.nt == 3 else []))


def random_input(m: TailModel, rng: np.random.Generator) -> np.ndarray:
    u = rng.uniform(-9, 9, m.nu)
    if m.nu == 3:
        u[2] = rng.uniform(-2, 2)
    return u


def tracking_input(m: TailModel, x: np.ndarray, t: float, seed: int) -> np.ndarray:
    """Random smooth PD tracking of the tail joints (keeps yaw clear of +-90 deg)."""
    g = np.random.default_rng(seed)
    amp, freq, phase = g.uniform(0.3, 1.0, 2), g.uniform(3, 12, 2), g.uniform(0, 6, 2)
    ref = np.array([0.5, 0.0]) + amp * np.sin(freq * t + phase)
    tau = np.clip(20 * (ref - x[7:9]) - 2 * x[m.nq + 6 : m.nq + 8], -9, 9)
    if m.nu == 2:
        return tau
    l_ref = 0.3 + g.uniform(0.05, 0.15) * np.sin(g.uniform(4, 10) * t)
    return np.r_[tau, np.clip(20 * (l_ref - x[9]), -2, 2)]  # within the drive's +-2 m/s


def simulate(m: TailModel, x0: np.ndarray, dt: float, duration: float, policy) -> np.ndarray:
    xs = [x0]
    for k in range(int(round(duration / dt))):
        xs.append(m.step(xs[-1], policy(xs[-1], k * dt), dt))
    return np.array(xs)


# ------------------------------------------------------------------ 1. derivatives
@pytest.mark.parametrize("tail,scheme", TAILS_SCHEMES)
def test_step_derivatives_match_central_differences(models, tail, scheme):
    m = models[(tail, scheme)]
    rng = np.random.default_rng(11)
    xs = np.array([random_state(m, rng) for _ in range(3)])
    us = np.array([random_input(m, rng) for _ in range(3)])
    dt, eps = 0.002, 1e-6
    xn, a, b = m.step_derivs(xs, us, dt)
    np.testing.assert_allclose(xn, m.step(xs, us, dt), atol=1e-14)
    for k in range(len(xs)):
        a_fd = np.empty((m.ndx, m.ndx))
        for i in range(m.ndx):
            e = np.zeros(m.ndx)
            e[i] = eps
            plus = m.diff(xn[k], m.step(m.integrate(xs[k], e), us[k], dt))
            minus = m.diff(xn[k], m.step(m.integrate(xs[k], -e), us[k], dt))
            a_fd[:, i] = (plus - minus) / (2 * eps)
        b_fd = np.empty((m.ndx, m.nu))
        for i in range(m.nu):
            e = np.zeros(m.nu)
            e[i] = eps
            b_fd[:, i] = (m.diff(xn[k], m.step(xs[k], us[k] + e, dt)) - m.diff(xn[k], m.step(xs[k], us[k] - e, dt))) / (2 * eps)
        np.testing.assert_allclose(a[k], a_fd, rtol=1e-6, atol=1e-6 * np.abs(a_fd).max())
        np.testing.assert_allclose(b[k], b_fd, rtol=1e-6, atol=1e-6 * np.abs(b_fd).max())


# ------------------------------------------------------------------ 2. angular momentum
@pytest.mark.parametrize("tail,scheme", TAILS_SCHEMES)
def test_angular_momentum_stays_zero_at_fourth_order(models, tail, scheme):
    m = models[(tail, scheme)]
    x0 = m.initial_state((15, 25, 35))
    errs = []
    for dt in (0.002, 0.001):
        xs = simulate(m, x0, dt, 0.6, lambda x, t: tracking_input(m, x, t, seed=5))
        h = np.linalg.norm(m.angular_momentum(xs), axis=-1).max()
        scale = m.tail_momentum_scale(xs).max()
        assert scale > 0.1  # the tail really swung
        assert h <= 1e-6 * scale, (dt, h, scale)
        errs.append(h)
    assert errs[0] / errs[1] > 10.0, errs  # RK4: ~16


# ------------------------------------------------------------------ 3. centre of mass
@pytest.mark.parametrize("tail,scheme", TAILS_SCHEMES)
@pytest.mark.parametrize("v0", [(0.0, 0.0, 0.0), (0.7, -1.3, 2.1)])
def test_system_com_falls_on_the_parabola(models, tail, scheme, v0):
    m = models[(tail, scheme)]
    x0 = m.initial_state((40, 40, 30))
    x0[m.nq : m.nq + 3] = v0  # body at rest relative to the tail: CoM velocity = v0
    dt = 0.002
    xs = simulate(m, x0, dt, 0.6, lambda x, t: tracking_input(m, x, t, seed=3))
    t = np.arange(len(xs))[:, None] * dt
    c0 = m.system_com(x0)
    expect = c0 + np.asarray(v0) * t + 0.5 * np.array([0, 0, -PARAMS.gravity]) * t**2
    com = m.system_com(xs)
    assert np.abs(com - expect).max() <= 1e-6
    assert np.abs(com - c0).max() > 0.3  # it did move
    assert np.abs(xs[:, 0:3] - (xs[0, 0:3] + expect - c0)).max() > 1e-3  # the body alone does not


# ------------------------------------------------------------------ 4. planar effectiveness
@pytest.mark.parametrize("scheme", SCHEMES)
def test_planar_effectiveness_is_exact_for_a_point_mass_at_the_com(scheme):
    par = PARAMS.with_(tail_base=(0.0, 0.0, 0.0))
    m = TailModel(par, tail="2dof", scheme=scheme, compiler=VM)
    x0 = m.initial_state((0, 0, 0))
    xs = simulate(m, x0, 0.002, 0.3, lambda x, t: np.array([9.0 * np.cos(12 * t), 0.0]))
    body_pitch = 2 * np.arctan2(xs[:, 4], xs[:, 6])
    swing = xs[:, 7] - xs[0, 7]
    assert np.abs(swing).max() > 0.5
    assert np.abs(xs[:, [3, 5, 8]]).max() < 1e-12  # stays planar: no roll, no yaw, no tail yaw
    k = planar_effectiveness(par)
    mu = par.body_mass * par.tail_mass / (par.body_mass + par.tail_mass)
    assert k == pytest.approx(-mu * 0.49**2 / (0.39 + mu * 0.49**2), rel=1e-15)
    np.testing.assert_allclose(body_pitch - body_pitch[0], k * swing, atol=1e-9)


def test_planar_effectiveness_of_the_robot():
    # mu = 12.45 * 1.25 / 13.7 = 1.13595 kg; mu L^2 = 0.272742; -0.272742 / (0.39 + 0.272742)
    assert planar_effectiveness(ROBOT) == pytest.approx(-0.411535, abs=1e-6)


# ------------------------------------------------------------------ 5. energy and the jump
def kinetic_energy(m: TailModel, xs: np.ndarray) -> np.ndarray:
    v = xs[:, m.nq :]
    return 0.5 * np.einsum("ni,nij,nj->n", v, m.mass_matrix(xs), v)


@pytest.mark.parametrize("tail,scheme", TAILS_SCHEMES)
def test_kinetic_energy_is_conserved_without_torque_and_gravity(tail, scheme):
    m = TailModel(PARAMS.with_(gravity=0.0), tail=tail, scheme=scheme, compiler=VM)
    x0 = random_state(m, np.random.default_rng(4), speed=2.0)
    if m.layout.nt == 3:
        x0[-1] = 0.0  # a moving length drive does work; hold it
    drifts = []
    for dt in (0.002, 0.001):
        xs = simulate(m, x0, dt, 0.4, lambda x, t: np.zeros(m.nu))
        e = kinetic_energy(m, xs)
        drifts.append(np.abs(e - e[0]).max() / e[0])
    assert drifts[0] < 2e-7, drifts
    # MuJoCo 3.x's RK4 integrated the attitude with the combined body rate, without the
    # Munthe-Kaas correction: second order in the attitude, which the world-frame dp exposes.
    expected_ratio = {"rk4": 16.0, "rk4_mujoco": 16.0, "rk4_mujoco3": 4.0}[scheme]
    assert drifts[0] / drifts[1] > 0.6 * expected_ratio, drifts


def test_length_rate_jump_conserves_momentum_exactly(models):
    m = models[("3dof", "rk4")]
    rng = np.random.default_rng(8)
    for _ in range(5):
        x = random_state(m, rng, speed=3.0)
        v_l = rng.uniform(-2, 2)
        y = m.jump(x, v_l)
        assert y[-1] == v_l
        np.testing.assert_array_equal(y[: m.nq], x[: m.nq])
        mass = PARAMS.total_mass
        np.testing.assert_allclose(mass * m.system_com_velocity(y), mass * m.system_com_velocity(x), rtol=0, atol=1e-13)
        np.testing.assert_allclose(m.angular_momentum(y), m.angular_momentum(x), rtol=0, atol=1e-13)
        # the pitch and yaw joints take no impulse: their generalised momenta are kept too
        pi_x = m.mass_matrix(x) @ x[m.nq :]
        pi_y = m.mass_matrix(y) @ y[m.nq :]
        np.testing.assert_allclose(pi_y[:8], pi_x[:8], rtol=0, atol=1e-12)
        assert np.abs(y[m.nq :] - x[m.nq :]).max() > 1e-3  # it did change the velocities


# ------------------------------------------------------------------ 6. consistency
def test_3dof_at_fixed_length_equals_2dof_with_that_length():
    rng = np.random.default_rng(6)
    for length in (0.12, 0.3, 0.49):
        m2 = TailModel(PARAMS, tail="2dof", length=length, compiler=VM)
        m3 = TailModel(PARAMS, tail="3dof", compiler=VM)
        x2 = random_state(m2, rng)
        x3 = np.r_[x2[:9], length, x2[9:], 0.0]
        u2 = random_input(m2, rng)
        u3 = np.r_[u2, 0.0]
        f2, f3 = m2.dynamics(x2, u2), m3.dynamics(x3, u3)
        np.testing.assert_allclose(np.r_[f3[:9], f3[10:18]], f2, rtol=1e-12, atol=1e-12)
        assert f3[9] == 0 and f3[18] == 0
        s2, s3 = m2.step(x2, u2, 0.002), m3.step(x3, u3, 0.002)
        np.testing.assert_allclose(np.r_[s3[:9], s3[10:18]], s2, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("tail", ["2dof", "3dof"])
def test_reduced_dynamics_equal_the_full_lagrangian(models, tail):
    """The steps use the shape dynamics about the CoM; M vdot + b = S^T tau must hold."""
    m = models[(tail, "rk4")]
    par = PARAMS.with_(link_inertia=(0.002, 0.003, 0.004))
    m_link = TailModel(par, tail=tail, compiler=VM)
    rng = np.random.default_rng(9)
    for mod in (m, m_link):
        x, u = random_state(mod, rng), random_input(mod, rng)
        if tail == "3dof":
            x[-1] = u[2]  # so drive_force (after the jump to u[2]) sees this very state
        acc = mod.dynamics(x, u)[mod.nq :]
        resid = mod.mass_matrix(x) @ acc + mod.bias(x)
        np.testing.assert_allclose(resid[:6], 0, atol=1e-10)
        np.testing.assert_allclose(resid[6:8], u[:2], atol=1e-10)
        if tail == "3dof":
            assert acc[-1] == 0
            assert resid[8] == pytest.approx(mod.drive_force(x, u), abs=1e-10)


def test_drive_force_holds_the_length():
    """Applied as an external force along l, the drive force makes the free l'' zero."""
    m = TailModel(PARAMS, tail="3dof", compiler=VM)
    rng = np.random.default_rng(12)
    x, u = random_state(m, rng, speed=4.0), random_input(m, rng)
    x1 = m.jump(x, u[2])
    force = m.drive_force(x, u)
    gen = np.r_[np.zeros(6), u[:2], force] - m.bias(x1)
    acc_free = np.linalg.solve(m.mass_matrix(x1), gen)
    assert acc_free[-1] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(acc_free, m.dynamics(x1, u)[m.nq :], atol=1e-9)
    assert abs(force) > 1.0  # spinning tail: the drive holds a real centripetal load


# ------------------------------------------------------------------ API and helpers
@given(st.lists(st.floats(-1.5, 1.5), min_size=18, max_size=18), st.integers(0, 2**31 - 1))
@settings(max_examples=40, deadline=None)
def test_integrate_diff_round_trip(models, dx, seed):
    m = models[("3dof", "rk4")]
    rng = np.random.default_rng(seed)
    x = np.r_[rng.normal(size=3), so3.quat_normalize(rng.normal(size=4)), rng.normal(size=12)]
    dx = np.asarray(dx)
    np.testing.assert_allclose(m.diff(x, m.integrate(x, dx)), dx, atol=1e-9)


def test_initial_state_and_shapes(models):
    m2, m3 = models[("2dof", "rk4")], models[("3dof", "rk4")]
    assert (m2.nx, m2.ndx, m2.nu, m3.nx, m3.ndx, m3.nu) == (17, 16, 2, 19, 18, 3)
    x = m3.initial_state((15, 25, 35), height=1.85)
    assert x[9] == 0.49 and np.all(x[10:] == 0) and np.all(x[:3] == [0, 0, 1.85])
    np.testing.assert_allclose(np.rad2deg(so3.quat_to_ypr(x[3:7])), [15, 25, 35], atol=1e-12)
    tail = m2.tail_point_world(m2.initial_state())
    np.testing.assert_allclose(tail, [-0.183 - 0.49, 0.0, 1.85 + 0.06], atol=1e-15)
    xs = np.tile(m2.initial_state(), (4, 1))
    assert m2.step(xs, np.zeros((4, 2)), 0.002).shape == (4, 17)
    assert m2.mass_matrix(xs).shape == (4, 8, 8)
    with pytest.raises(ValueError, match="nx=17"):
        m2.step(np.zeros(19), np.zeros(2), 0.002)
    with pytest.raises(ValueError, match="length_range"):
        TailModel(PARAMS, length=0.6, compiler=VM)
    with pytest.raises(ValueError, match="scheme"):
        TailModel(PARAMS, scheme="euler", compiler=VM)


def test_constraint_values_and_jacobians(models):
    m = models[("3dof", "rk4")]
    x = m.initial_state(q_t=np.array([np.deg2rad(170), np.deg2rad(10), 0.2]))
    box = m.joint_box(x)
    np.testing.assert_allclose(box[:2], [np.deg2rad(260), np.deg2rad(10)], atol=1e-12)
    np.testing.assert_allclose(box[4:], [0.08, 0.29], atol=1e-12)
    assert m.cone(x) < 0  # pointing forward through the body: infeasible
    rng = np.random.default_rng(3)
    x = random_state(m, rng)
    for fn, jac in ((m.cone, m.cone_jacobian), (m.joint_box, m.joint_box_jacobian)):
        fd = np.array([(fn(m.integrate(x, e)) - fn(m.integrate(x, -e))) / 2e-6 for e in np.eye(m.ndx) * 1e-6]).T
        np.testing.assert_allclose(jac(x), fd, atol=1e-8)
    np.testing.assert_allclose(m.input_box(np.array([9.0, -9.0, 2.0])), [18, 0, 0, 18, 4, 0])


def test_native_compilation_is_cached_and_equal(tmp_path):
    m = TailModel(PARAMS, tail="2dof", compiler=VM)
    comp = Compiler(cache_dir=tmp_path)
    if comp.compiler_path() is None:
        pytest.skip("no C compiler on this machine")
    fn = m.casadi_function("accel")
    native = comp.compile(fn)
    assert list(tmp_path.glob("accel_*.so")), comp.log
    again = Compiler(cache_dir=tmp_path)
    again.compile(fn)
    assert again.log == []  # loaded from the cache, not recompiled
    rng = np.random.default_rng(1)
    x = random_state(m, rng)
    args = (x[: m.nq], x[m.nq :], rng.normal(size=2))
    np.testing.assert_allclose(np.asarray(native(*args)), np.asarray(fn(*args)), rtol=1e-13, atol=1e-13)


def test_compiler_falls_back_to_the_vm_without_a_compiler(tmp_path):
    m = TailModel(PARAMS, tail="2dof", compiler=VM)
    comp = Compiler(cache_dir=tmp_path)
    comp.compiler_path = lambda: None  # type: ignore[method-assign]
    fn = m.casadi_function("accel")
    assert comp.compile(fn) is fn
    assert "no C compiler" in comp.log[0]


# ------------------------------------------------------------------ MuJoCo's integrator
MJCF = """<mujoco><option timestep="0.002" integrator="RK4" gravity="0 0 -{g}"><flag contact="disable"/></option>
<worldbody><body pos="0 0 1.85"><freejoint/><inertial pos="0 0 0" mass="{mb}" diaginertia="{ib}"/>
<body pos="{r}"><joint type="hinge" axis="0 1 0"/><inertial pos="0 0 0" mass="1e-9" diaginertia="1e-12 1e-12 1e-12"/>
<body><joint type="hinge" axis="0 0 1"/><inertial pos="-{ell} 0 0" mass="{mt}" diaginertia="{il}"/>
</body></body></body></worldbody><actuator><motor joint="pitch"/><motor joint="yaw"/></actuator></mujoco>"""


def test_rk4_mujoco_is_mujocos_step():
    """Per step from the same state, the named scheme reproduces mj_step's orientation to
    rounding (velocities differ by ~1e-11 only through the 1e-9 kg pitch link of the MJCF)."""
    mujoco = pytest.importorskip("mujoco")
    new = int(mujoco.__version__.split(".")[0]) >= 4
    scheme, other = ("rk4_mujoco", "rk4_mujoco3") if new else ("rk4_mujoco3", "rk4_mujoco")
    par = PARAMS.with_(link_inertia=(1e-6, 1e-6, 1e-6))  # MuJoCo needs a positive inertia
    xml = MJCF.format(g=par.gravity, mb=par.body_mass, ib=" ".join(map(str, par.body_inertia)),
                      r=" ".join(map(str, par.tail_base)), ell=par.max_length, mt=par.tail_mass,
                      il=" ".join(map(str, par.link_inertia)))
    xml = xml.replace('type="hinge" axis="0 1 0"', 'name="pitch" type="hinge" axis="0 1 0"')
    xml = xml.replace('type="hinge" axis="0 0 1"', 'name="yaw" type="hinge" axis="0 0 1"')
    mm = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(mm)
    worst = {}
    for name in (scheme, other):
        m = TailModel(par, tail="2dof", scheme=name, compiler=VM)
        x = m.initial_state((15, 25, 35))
        x[9:] = [0.3, -0.2, 0.5, 3.0, -2.0, 5.0, 4.0, -3.0]  # tumbling: the schemes differ
        err = 0.0
        for k in range(100):
            u = np.array([6 * np.sin(20 * k * 0.002), 4 * np.cos(14 * k * 0.002)])
            data.qpos[:] = np.r_[x[:3], x[6], x[3:6], x[7:9]]
            data.qvel[:] = x[9:]
            data.ctrl[:] = u
            mujoco.mj_step(mm, data)
            x = m.step(x, u, 0.002)
            q_mj = np.r_[data.qpos[4:7], data.qpos[3]]
            err = max(err, np.linalg.norm(so3.quat_log(so3.quat_mul(so3.quat_conj(x[3:7]), q_mj))))
            np.testing.assert_allclose(data.qvel, x[9:], atol=1e-9)
        worst[name] = err
    assert worst[scheme] < 1e-13, worst
    assert worst[other] > 1e4 * worst[scheme]  # the check can tell MuJoCo's versions apart


def test_params_reject_unphysical_numbers_by_name():
    with pytest.raises(ValueError, match="masses"):
        PARAMS.with_(tail_mass=0.0)
    with pytest.raises(ValueError, match="body inertia"):
        PARAMS.with_(body_inertia=(0.1, -0.2, 0.3))
    with pytest.raises(ValueError, match="length_range"):
        PARAMS.with_(length_range=(0.5, 0.2))
    assert PARAMS.total_mass == pytest.approx(13.7)
    assert PARAMS.pitch_range == pytest.approx((-np.pi / 2, np.pi))


def test_drive_force_is_the_centripetal_pull_of_a_spinning_tail():
    """Joint at the CoM, body still, tail swinging at w: the drive pulls mu l w^2 inward."""
    par = PARAMS.with_(tail_base=(0.0, 0.0, 0.0), gravity=0.0)
    m = TailModel(par, tail="3dof", compiler=VM)
    for length, rate in ((0.49, 10.0), (0.2, -7.0)):
        x = m.initial_state(q_t=np.array([0.3, 0.0, length]))
        x[m.nq + 6] = rate
        force = m.drive_force(x, np.zeros(3))
        assert force == pytest.approx(-par.reduced_mass * length * rate**2, rel=1e-12)
