"""TSID and velocity IK as numpy/QP objects on the real Panda model."""

import numpy as np
import pytest

from drake_lmpc import lie
from drake_lmpc.control import (
    DiffIkConfig,
    DiffIkSolver,
    TsidConfig,
    TsidGains,
    TsidSolver,
    desired_acceleration,
)
from drake_lmpc.qp import SolverSettings
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaDynamics

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def dyn():
    return PandaDynamics()


def random_state():
    q = HOME_Q + RNG.uniform(-0.3, 0.3, 7)
    qd = RNG.uniform(-0.5, 0.5, 7)
    return q, qd


def test_body_twist_and_its_derivative_match_finite_differences(dyn):
    """v = J q̇ and v̇ = J q̈ + bias, with v̇ the derivative of the body twist X⁻¹Ẋ."""
    q, qd = random_state()
    qdd = RNG.normal(size=7)
    s = dyn.snapshot(q, qd)
    h = 1e-6
    X_plus = dyn.snapshot(q + h * qd, qd).X
    X_minus = dyn.snapshot(q - h * qd, qd).X
    v_fd = lie.se3_log(np.linalg.inv(X_minus) @ X_plus) / (2 * h)
    np.testing.assert_allclose(s.v, v_fd, atol=1e-7)

    def v_at(t):
        return dyn.snapshot(q + t * qd + 0.5 * t * t * qdd, qd + t * qdd).v

    vdot_fd = (v_at(h) - v_at(-h)) / (2 * h)
    np.testing.assert_allclose(s.J @ qdd + s.bias, vdot_fd, atol=1e-7)


def test_dynamics_match_drake_forward_dynamics(dyn):
    q, qd = random_state()
    s = dyn.snapshot(q, qd)
    tau = RNG.normal(size=7)
    qdd = np.linalg.solve(s.M, tau - s.b)
    # inverse dynamics through Drake's own function must give back tau
    plant, ctx = dyn.plant, dyn.plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    plant.SetVelocities(ctx, qd)
    from pydrake.multibody.tree import MultibodyForces

    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(ctx, forces)
    tau_id = plant.CalcInverseDynamics(ctx, qdd, forces)
    np.testing.assert_allclose(tau_id, tau, atol=1e-8)


def test_desired_acceleration_is_the_pd_law():
    X = lie.se3_exp(np.array([0.1, 0.2, 0.3, 0.1, -0.2, 0.3]))
    X_ref = X @ lie.se3_exp(np.array([0.01, 0, 0, 0, 0, 0.02]))
    v = np.array([0.1, 0, 0, 0, 0, 0.1])
    v_ref = np.zeros(6)
    a_ref = np.array([0, 0, 1.0, 0, 0, 0])
    got = desired_acceleration(X, v, X_ref, v_ref, a_ref, 150.0, 24.5)
    e = np.array([0.01, 0, 0, 0, 0, 0.02])
    expected = 150.0 * e + 24.5 * (0 - v) + lie.Ad(lie.se3_exp(e)) @ a_ref
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # a reference twist (moved from X_ref to X by Ad) and per-component gains
    rng = np.random.default_rng(2)
    v_ref, a_ref = rng.normal(size=6), rng.normal(size=6)
    kp, kd = rng.uniform(50, 200, 6), rng.uniform(5, 30, 6)
    E = lie.se3_inverse(X) @ X_ref
    Ad = lie.Ad(E)
    expected = kp * lie.se3_log(E) + kd * (Ad @ v_ref - v) + Ad @ a_ref
    got = desired_acceleration(X, v, X_ref, v_ref, a_ref, kp, kd)
    np.testing.assert_allclose(got, expected, atol=1e-12)


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
def test_tsid_tracks_an_achievable_acceleration_exactly(dyn, solver):
    """Far from every limit the QP realises v̇* (the posture term lives in the null space).

    Near the posture target and nearly at rest, so that the posture task's own null-space
    acceleration (M⁻¹(K_q(q_reg − q) − K_q̇ q̇), large on the light wrist joints) stays
    within q̈_max (Table 5.4) and the joint bounds.
    """
    q = 0.5 * (FRANKA_LIMITS.q_max + FRANKA_LIMITS.q_min) + RNG.uniform(-0.005, 0.005, 7)
    s = dyn.snapshot(q, RNG.uniform(-0.005, 0.005, 7))
    config = TsidConfig(solver=SolverSettings(solver=solver, eps_abs=1e-9, eps_rel=1e-9))
    tsid = TsidSolver(config)
    a_ref = np.array([0.2, -0.1, 0.05, 0.1, 0.2, -0.1])
    # repeated solves at the same state walk the torque-rate limit to the optimum
    tau_prev = -s.tau_g
    for _ in range(300):
        r = tsid.solve(s, s.X, s.v, a_ref, tau_prev)
        assert r.ok, r.status
        tau_prev = r.tau
    qdd = np.linalg.solve(s.M, r.tau - s.b)
    np.testing.assert_allclose(s.J @ qdd + s.bias, a_ref, atol=1e-5)


def test_tsid_respects_torque_rate_and_joint_limits(dyn):
    tsid = TsidSolver(TsidConfig(solver=SolverSettings(solver="daqp")))
    lim = FRANKA_LIMITS
    for _ in range(20):
        q, qd = random_state()
        s = dyn.snapshot(q, qd)
        tau_prev = -s.tau_g + RNG.uniform(-2, 2, 7)
        X_ref = s.X @ lie.se3_exp(RNG.normal(size=6) * 0.05)
        r = tsid.solve(s, X_ref, RNG.normal(size=6), RNG.normal(size=6) * 5, tau_prev)
        assert np.isfinite(r.tau).all()
        assert np.all(np.abs(r.tau) <= lim.tau_max + 1e-9)
        assert np.all(np.abs(r.tau - tau_prev) <= lim.taud_max * 1e-3 * (1 + 1e-6))


def test_tsid_joint_limit_constraint_brakes_before_the_bound(dyn):
    """Joint 4 at 2 rad/s towards its upper bound: q̈ is bounded so that the second-order
    prediction over the look-ahead stays inside (4.18)."""
    lim = FRANKA_LIMITS
    q = HOME_Q.copy()
    q[3] = lim.q_max[3] - 0.03
    qd = np.zeros(7)
    qd[3] = 2.0
    s = dyn.snapshot(q, qd)
    config = TsidConfig(solver=SolverSettings(solver="daqp"))
    tsid = TsidSolver(config)
    H, f, G, lo, hi = tsid.qp(s, np.zeros(6), -s.tau_g)
    dq = config.joint_lookahead
    bound = 2 * (lim.q_max[3] - q[3] - qd[3] * dq) / dq**2
    assert bound < (lim.qd_max[3] - qd[3]) / dq  # the position bound is the binding one
    Minv = np.linalg.inv(s.M)
    assert hi[7 + 3] - (Minv @ s.b)[3] == pytest.approx(bound)
    r = tsid.solve(s, s.X, s.v, np.zeros(6), -s.tau_g)
    if r.ok:
        assert (np.linalg.solve(s.M, r.tau - s.b))[3] <= bound + 1e-6


def test_tsid_failure_gives_a_braking_torque(dyn):
    """Inconsistent bounds (a torque-rate step that cannot stop a joint at its limit) →
    the braking law: within the torque and rate limits, reported as not ok, decelerating
    every moving joint and never speeding one up."""
    lim = FRANKA_LIMITS
    q = HOME_Q.copy()
    q[0] = lim.q_max[0] - 1e-3
    qd = np.zeros(7)
    qd[0], qd[2], qd[5] = 2.0, -1.0, 0.5
    s = dyn.snapshot(q, qd)
    tsid = TsidSolver(TsidConfig(solver=SolverSettings(solver="daqp")))
    tau_prev = -s.tau_g
    r = tsid.solve(s, s.X, s.v, np.zeros(6), tau_prev)
    assert not r.ok
    assert np.all(np.abs(r.tau - tau_prev) <= lim.taud_max * 1e-3 + 1e-12)
    assert np.all(np.abs(r.tau) <= lim.tau_max)
    # it brakes the moving joint
    assert r.tau[0] < tau_prev[0]
    # it speeds up no moving joint
    qdd = np.linalg.solve(s.M, r.tau - s.b)
    moving = qd != 0
    assert np.all(qdd[moving] * qd[moving] < 0)


def test_braking_law_decelerates_every_joint_within_its_limits(dyn):
    """Away from the joint limits, held long enough for the torque rate to allow it, the
    braking law's q̈ opposes q̇ on every moving joint at most at q̈_max, and the joints at
    rest stay at rest (gravity compensated)."""
    lim = FRANKA_LIMITS
    qd = np.zeros(7)
    qd[0], qd[2], qd[5] = 2.0, -1.0, 0.05
    s = dyn.snapshot(HOME_Q, qd)
    tsid = TsidSolver(TsidConfig(solver=SolverSettings(solver="daqp")))
    tau = -s.tau_g
    for _ in range(300):
        prev, tau = tau, tsid.safe_torque(s, tau)
        assert np.all(np.abs(tau - prev) <= lim.taud_max * 1e-3 + 1e-9)
        assert np.all(np.abs(tau) <= lim.tau_max + 1e-9)
    qdd = np.linalg.solve(s.M, tau - s.b)
    moving = qd != 0
    assert np.all(qdd[moving] * qd[moving] < 0)
    expected = np.clip(-qd / tsid.config.joint_lookahead, -lim.qdd_max, lim.qdd_max)
    np.testing.assert_allclose(qdd, expected, atol=1e-6)


def test_tsid_config_validation():
    with pytest.raises(ValueError, match="gains.kp"):
        TsidGains(kp=-1.0)
    with pytest.raises(ValueError, match="w_reg"):
        TsidGains(w_reg=0.0)
    with pytest.raises(ValueError, match="joint_lookahead"):
        TsidConfig(joint_lookahead=1e-4)
    with pytest.raises(ValueError, match="q_reg"):
        TsidConfig(q_reg=[10.0] * 7)


def test_diffik_tracks_a_twist_and_respects_limits(dyn):
    ik = DiffIkSolver(DiffIkConfig(solver=SolverSettings(solver="daqp")))
    q, _ = random_state()
    X, J = dyn.ee_pose_and_jacobian(q)
    v_ref = np.array([0.05, 0.0, -0.02, 0.0, 0.1, 0.0])
    # previous command that realises v_ref, so the acceleration bound does not bind
    qd_prev = np.linalg.lstsq(J, v_ref, rcond=None)[0]
    r = ik.solve(q, X, J, X, v_ref, qd_prev)
    assert r.ok
    np.testing.assert_allclose(J @ r.qd, v_ref, atol=1e-4)
    lim = FRANKA_LIMITS
    big = ik.solve(q, X, J, X, np.full(6, 10.0), np.zeros(7))
    assert np.all(np.abs(big.qd) <= lim.qd_max + 1e-9)
    assert np.all(np.abs(big.qd) <= lim.qdd_max * 1e-3 + 1e-9)


def test_tsid_joint_bounds_follow_R_q_and_R_qd(dyn):
    from drake_lmpc.robot import shrunk_joint_bounds

    tsid = TsidSolver(TsidConfig(solver=SolverSettings(solver="daqp")))
    lim, dq = FRANKA_LIMITS, tsid.config.joint_lookahead
    q_lo, q_hi = shrunk_joint_bounds(0.6)
    q = HOME_Q.copy()
    q[0] = q_hi[0] + 0.1  # outside the shrunk range, moving further out
    q[2] = q_hi[2] - 0.001  # inside, near its shrunk bound (its (4.18) bound < q̈_max)
    qd = np.zeros(7)
    qd[0], qd[1] = 0.5, 2.0  # joint 2 above 0.5·q̇_M
    s = dyn.snapshot(q, qd)
    lo, hi = tsid.joint_acceleration_bounds(s, R_q=0.6, R_qd=0.5)
    # joint 1: no further outward motion, braked at most at q̈_max
    assert hi[0] == pytest.approx(max(-qd[0] / dq, -lim.qdd_max[0]))
    # joint 3: the second-order prediction against the shrunk bound (4.18)
    assert hi[2] == pytest.approx(2 * (q_hi[2] - q[2]) / dq**2)
    # joint 2: above R_q̇·q̇_M, it ramps down at q̈_max
    assert hi[1] == pytest.approx(-lim.qdd_max[1])
    # with both factors at 1 the bounds are the full limits of (4.18)-(4.19)
    full_lo, full_hi = tsid.joint_acceleration_bounds(s)
    assert np.all(full_hi >= hi - 1e-9) and np.all(full_lo <= lo + 1e-9)


def test_compiled_d16_matches_its_numpy_twin():
    from drake_lmpc.control.tsid import _desired_acceleration, desired_acceleration_d16

    rng = np.random.default_rng(67)
    for _ in range(30):
        X = lie.se3_exp(rng.normal(size=6))
        X_ref = X @ lie.se3_exp(0.5 * rng.normal(size=6))
        v, v_ref, a_ref = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
        kp, kd = rng.uniform(50, 200, 6), rng.uniform(5, 30, 6)
        np.testing.assert_allclose(
            _desired_acceleration(X, v, X_ref, v_ref, a_ref, kp, kd),
            desired_acceleration_d16(X, v, X_ref, v_ref, a_ref, kp, kd),
            rtol=1e-9,
            atol=1e-9,
        )
