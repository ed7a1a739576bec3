"""The tangent-space MPCs as numpy/QP objects: constraints, convergence, invariances."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lmpc import lie
from drake_lmpc.mpc import (
    AccelerationMPC,
    ConstraintSet,
    MpcConfig,
    MpcWeights,
    Polyhedron,
    PositionMPC,
    SolverSettings,
    VelocityMPC,
)
from drake_lmpc.mpc.condensed import prediction_matrices

X_TARGET = RigidTransform(RollPitchYaw(0.4, -0.3, 0.5), [0.2, -0.15, 0.15]).GetAsMatrix4()
BACKENDS = ["osqp", "daqp"]


def random_polytope(rng, dim, facets, scale):
    """A bounded polytope containing the origin: random unit normals, offsets in [0.3, 1]·scale."""
    C = rng.normal(size=(facets, dim))
    C /= np.linalg.norm(C, axis=1, keepdims=True)
    d = rng.uniform(0.3, 1.0, size=facets) * scale
    return Polyhedron(C, d)


def relative_excess(P: Polyhedron, y) -> float:
    return float(np.max((P.C @ y - P.d) / np.maximum(1.0, np.abs(P.d))))


def step(X, v, a, dt):
    """Exact SE(3) integration of a constant body acceleration over dt."""
    return X @ lie.se3_exp(dt * v + 0.5 * dt * dt * a), v + dt * a


def run_closed_loop(mpc, X, Xt, duration, replan=0.01, dt=1e-3, constraints=None):
    v, a = np.zeros(6), np.zeros(6)
    horizons = []
    for _ in range(int(round(duration / replan))):
        hz = mpc.solve(X, v, Xt, a_prev=a, constraints=constraints, elapsed=replan)
        assert hz.ok, hz.status
        horizons.append(hz)
        for i in range(int(round(replan / dt))):
            _, _, a = hz.sample(i * dt)
            X, v = step(X, v, a, dt)
    return X, v, horizons


# ------------------------------------------------------------------ condensed algebra


def test_prediction_matrices_reproduce_the_recursion():
    rng = np.random.default_rng(0)
    As = [rng.normal(size=(4, 4)) for _ in range(3)]
    Bs = [rng.normal(size=(4, 2)) for _ in range(3)]
    A_hat, B_hat = prediction_matrices(As, Bs)
    x0, U = rng.normal(size=4), rng.normal(size=6)
    x, xs = x0, []
    for k in range(3):
        x = As[k] @ x + Bs[k] @ U[2 * k : 2 * k + 2]
        xs.append(x)
    np.testing.assert_allclose(A_hat @ U + B_hat @ x0, np.concatenate(xs), atol=1e-12)
    # A = I (the ch. 3 MPC) takes a shortcut, which reproduces the recursion too
    Bs = [rng.normal(size=(4, 2)) for _ in range(5)]
    A_hat, B_hat = prediction_matrices([np.eye(4)] * 5, Bs)
    U = rng.normal(size=10)
    x, xs = x0, []
    for k in range(5):
        x = x + Bs[k] @ U[2 * k : 2 * k + 2]
        xs.append(x)
    np.testing.assert_allclose(A_hat @ U + B_hat @ x0, np.concatenate(xs), atol=1e-12)
    nearly = [np.eye(4)] * 4 + [np.eye(4) + 1e-3]  # one step not the identity: the recursion
    A_hat, B_hat = prediction_matrices(nearly, Bs)
    np.testing.assert_allclose(B_hat[-4:], nearly[-1], atol=1e-15)


def test_planned_poses_match_exact_integration_of_the_plan():
    """Without rotation the linear model (4.52) with dlog(0) = I is exact; with rotation the
    retracted plan departs from the exact SE(3) integration of its own twists and
    accelerations (4.45) only at second order."""
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    translation = np.eye(4)
    translation[:3, 3] = [0.2, -0.1, 0.05]
    for Xt, v0, rel_tol in [
        (translation, np.array([0.1, -0.05, 0.02, 0, 0, 0]), 1e-9),
        (X_TARGET, np.array([0.1, -0.05, 0.02, 0.3, 0.2, -0.4]), 0.1),
    ]:
        mpc.reset()
        hz = mpc.solve(np.eye(4), v0, Xt)
        X = hz.poses[0]
        for k in range(hz.steps):
            tau = hz.times[k + 1] - hz.times[k]
            X, _ = step(X, hz.twists[k], hz.accelerations[k], tau)
            travelled = np.linalg.norm(hz.poses[k + 1][:3, 3] - hz.poses[0][:3, 3])
            assert np.linalg.norm(X[:3, 3] - hz.poses[k + 1][:3, 3]) <= rel_tol * travelled


# ------------------------------------------------------------------ constraints hold


@pytest.mark.parametrize("solver", BACKENDS)
def test_boxes_and_polytopes_hold_at_every_step(solver):
    rng = np.random.default_rng(1)
    config = MpcConfig(solver=SolverSettings(solver=solver))
    twist_set = random_polytope(rng, 6, 42, 0.15)
    acc_set = random_polytope(rng, 6, 42, 1.5)
    pose_set = Polyhedron.box(-np.full(6, 0.25), np.full(6, 0.25))
    constraints = ConstraintSet(pose=pose_set, twist=twist_set, acceleration=acc_set)
    mpc = AccelerationMPC(config)
    X, _, horizons = run_closed_loop(mpc, np.eye(4), X_TARGET, 1.0, constraints=constraints)
    for hz in horizons:
        for k in range(1, hz.steps + 1):
            assert relative_excess(twist_set, hz.twists[k]) <= 1e-6
            assert np.all(np.abs(hz.twists[k]) <= config.v_max * (1 + 1e-6))
            xi = lie.lift(hz.poses[k], hz.poses[0])
            # the pose set constrains the linear prediction; the retraction differs by O(ξ²)
            assert relative_excess(pose_set, xi) <= 1e-2
        for k in range(hz.steps):
            assert relative_excess(acc_set, hz.accelerations[k]) <= 1e-6
            assert np.all(np.abs(hz.accelerations[k]) <= config.a_max * (1 + 1e-6))
        assert np.all(np.abs(hz.jerks[: hz.steps - 1]) <= config.j_max * (1 + 1e-6))


@pytest.mark.parametrize("solver", BACKENDS)
def test_per_step_polyhedra_and_jerk_polytope(solver):
    rng = np.random.default_rng(2)
    config = MpcConfig(solver=SolverSettings(solver=solver))
    h = config.horizon_steps
    per_step = tuple(random_polytope(rng, 6, 12, 0.05 + 0.03 * k) for k in range(h))
    jerk_set = random_polytope(rng, 6, 20, 5.0)
    mpc = AccelerationMPC(config)
    hz = mpc.solve(
        np.eye(4),
        np.zeros(6),
        X_TARGET,
        a_prev=np.zeros(6),
        constraints=ConstraintSet(twist=per_step, jerk=jerk_set),
        elapsed=1e-3,
    )
    assert hz.ok
    for k in range(h):
        assert relative_excess(per_step[k], hz.twists[k + 1]) <= 1e-6
    jerks = np.vstack(((hz.accelerations[0] - 0) / 1e-3, hz.jerks[: h - 1]))
    for j in jerks:
        assert relative_excess(jerk_set, j) <= 1e-6


@pytest.mark.parametrize("mpc_class", ["acceleration", "position", "velocity"])
def test_integral_stage_cost_is_the_time_integral_along_the_model(mpc_class):
    """½UᵀHU + fᵀU = J(U) − J(0) with J the stage weights integrated over the horizon along
    the model's own trajectory (held inputs), (h / t_h)·∫‖x(t) − x_t‖²_P dt, plus P_T at
    knot h and γ‖U‖²: the Gauss–Legendre nodes integrate it exactly."""
    rng = np.random.default_rng(4)
    w = MpcWeights(pose=rng.uniform(0.5, 2, 6), twist=rng.uniform(0, 1, 6), terminal_twist=0.3)
    cfg = MpcConfig(weights=w, solver=SolverSettings(solver="daqp"))
    if mpc_class == "acceleration":
        mpc = AccelerationMPC(cfg)
        A, B, nx = mpc._A, mpc._B, 12
    elif mpc_class == "position":
        mpc = PositionMPC(cfg)
        A, B, nx = mpc._A, mpc._B, 6
    else:
        mpc = VelocityMPC(cfg)
        mpc._dlog = lie.right_jacobian_inv(rng.normal(size=6) * 0.3)
        A = [np.eye(6)] * cfg.horizon_steps
        B = [mpc._dlog * t for t in cfg.step_durations]
        nx = 6
    h, nu, tau = cfg.horizon_steps, mpc.nu, cfg.step_durations
    mpc._qp.set_dynamics(A, B)
    x0, xt = rng.normal(size=nx), rng.normal(size=nx)
    H, f = mpc._cost(x0, np.tile(xt, h))
    stage, terminal, r = mpc._weight_vectors()

    def J(U):
        U = U.reshape(h, nu)
        x, total = x0.copy(), 0.0
        for k in range(h):
            s = np.linspace(0.0, tau[k], 2001)
            e = np.array([mpc._substep(k, si)[0] @ x + mpc._substep(k, si)[1] @ U[k] for si in s])
            g = ((e - xt) ** 2 * stage).sum(axis=1)
            total += h / tau.sum() * float(np.sum((g[1:] + g[:-1]) / 2 * np.diff(s)))
            x = A[k] @ x + B[k] @ U[k]
        return total + float(((x - xt) ** 2 * terminal).sum() + (r * U**2).sum())

    for _ in range(2):
        U = rng.normal(size=h * nu)
        assert 0.5 * U @ H @ U + f @ U == pytest.approx(J(U) - J(np.zeros(h * nu)), rel=1e-6)


def test_knots_stage_cost_is_the_thesis_sum():
    """``stage_cost="knots"`` keeps (4.39): the stage weights at knots 1..h−1 only."""
    mpc = AccelerationMPC(MpcConfig(weights=MpcWeights(stage_cost="knots")))
    mpc._qp.set_dynamics(mpc._A, mpc._B)
    rng = np.random.default_rng(5)
    x0, goal = rng.normal(size=12), np.tile(rng.normal(size=12), 5)
    P, R = mpc._stage_weights()
    A_hat, B_hat = mpc._qp.A_hat, mpc._qp.B_hat
    H, f = mpc._cost(x0, goal)
    np.testing.assert_allclose(H, 2 * (A_hat.T @ np.diag(P) @ A_hat + np.diag(R)))
    np.testing.assert_allclose(f, 2 * A_hat.T @ np.diag(P) @ (B_hat @ x0 - goal))
    assert MpcConfig.thesis().weights.stage_cost == "knots"


def test_backends_agree():
    """The backends reach the same optimal cost (the optimum itself is flat in the later
    inputs, whose effect on the pose error is small, so compare objectives)."""
    costs = []
    for solver in ["osqp", "daqp", "clarabel"]:
        mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver=solver, fallback=None)))
        hz = mpc.solve(np.eye(4), np.zeros(6), X_TARGET)
        assert hz.ok, (solver, hz.status)
        h = mpc.config.horizon_steps
        x0 = np.zeros(12)
        goal = np.tile(np.concatenate((mpc.lift_target(np.eye(4), X_TARGET), np.zeros(6))), h)
        H, f = mpc._cost(x0, goal)
        U = hz.accelerations[:h].reshape(-1)
        costs.append(0.5 * U @ H @ U + f @ U)
    osqp, daqp, clarabel = costs
    assert clarabel == pytest.approx(daqp, rel=1e-6, abs=1e-9)
    # OSQP solves the problem tightened by its constraint margin: close, never better
    assert osqp == pytest.approx(daqp, rel=1e-4)
    assert osqp >= daqp - 1e-9


# ------------------------------------------------------------------ behaviour


def test_replanning_from_rest_converges_to_a_static_target():
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    X, v, _ = run_closed_loop(mpc, np.eye(4), X_TARGET, 2.5)
    err = lie.lift(X_TARGET, X)
    assert np.linalg.norm(X[:3, 3] - X_TARGET[:3, 3]) < 1e-3
    assert np.linalg.norm(err[3:]) < 1e-2
    assert np.linalg.norm(v) < 1e-2


def test_thesis_weights_are_slower_but_still_head_for_the_target():
    fast = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    thesis = AccelerationMPC(MpcConfig.thesis(solver=SolverSettings(solver="daqp")))
    X_fast, _, _ = run_closed_loop(fast, np.eye(4), X_TARGET, 1.0)
    X_thesis, _, _ = run_closed_loop(thesis, np.eye(4), X_TARGET, 1.0)
    d0 = np.linalg.norm(lie.se3_log(X_TARGET))
    d_fast = np.linalg.norm(lie.lift(X_TARGET, X_fast))
    d_thesis = np.linalg.norm(lie.lift(X_TARGET, X_thesis))
    assert d_thesis < d0
    assert d_fast < d_thesis


def test_the_first_jerk_row_is_ours_and_the_thesis_preset_has_none():
    """(4.42) rates the acceleration between knots only; the default also rates the first
    planned acceleration against the executed one, over the control period."""
    assert MpcConfig().jerk_from_executed and not MpcConfig.thesis().jerk_from_executed
    # a jerk bound that binds over a 1 ms period (Table 4.2's lets 1 m/s² through)
    kw = {"solver": SolverSettings(solver="daqp"), "j_max": 50.0}
    a_prev = np.zeros(6)  # at rest, a target 0.3 m away: the plan wants to accelerate now
    dt = 1e-3
    for config, bounded in ((MpcConfig(**kw), True), (MpcConfig.thesis(**kw), False),
                            (MpcConfig.thesis(**kw).replace(jerk_from_executed=True),
                             True)):  # fmt: skip
        hz = AccelerationMPC(config).solve(np.eye(4), np.zeros(6), X_TARGET, a_prev,
                                           rate_dt=dt)  # fmt: skip
        assert hz.ok, hz.status
        step = np.abs(hz.accelerations[0] - a_prev)
        within = np.all(step <= config.j_max * dt * (1 + 1e-6) + 1e-9)
        assert within == bounded, (config.jerk_from_executed, step, config.j_max * dt)


@pytest.mark.parametrize("fraction", [1.0, 1.0 / 3.0, 4.0])
def test_the_velocity_mpcs_kronecker_cost_is_the_quadrature(fraction):
    """VelocityMPC builds the integral stage cost from its Kronecker structure; the general
    quadrature of CondensedQp.integral_cost is its twin."""
    from drake_lmpc.mpc.base import CondensedMpc

    rng = np.random.default_rng(7)
    cfg = MpcConfig(horizon_steps=15, step_duration=5e-3, first_step_fraction=fraction,
                    j_max=None, solver=SolverSettings(solver="daqp"))  # fmt: skip
    mpc = VelocityMPC(cfg)
    for _ in range(3):
        D = lie.right_jacobian_inv(0.6 * rng.normal(size=6))
        mpc._dlog = D
        mpc._qp.set_dynamics([np.eye(6)] * 15, [D * t for t in cfg.step_durations])
        x0, targets = rng.normal(size=6), rng.normal(size=90)
        H, f = (np.array(a) for a in mpc._cost(x0, targets))
        mpc._qp._H_key = None
        H_ref, f_ref = CondensedMpc._cost(mpc, x0, targets)
        np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-12 * np.abs(H_ref).max())
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-12 * np.abs(f_ref).max())
    # a solve's lifted knots, (3.50) step by step, are the condensed prediction's
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = lie.so3_exp(np.array([0.3, -0.2, 0.1])), (0.04, 0.01, 0.03)
    hz = mpc.solve(X, np.zeros(6), np.eye(4))
    assert hz.ok
    xi0 = hz._lifted[0]
    U = hz.twists[:-1].reshape(-1)
    np.testing.assert_allclose(hz._lifted[1:], mpc._qp.predict(xi0, U), atol=1e-12)


def _velocity_loop(config, mode: str, period=0.02, dt=1e-3, duration=3.0) -> np.ndarray:
    """Re-plan every ``period``; execute u_0 held (``"hold"``) or the plan sampled every
    ``dt`` (``"sample"``); the largest linear / angular target error over the last 0.5 s."""
    mpc = VelocityMPC(config)
    X, v, hz, t_plan, errors = np.eye(4), np.zeros(6), None, 0.0, []
    for i in range(round(duration / dt)):
        if i % round(period / dt) == 0:
            new = mpc.solve(X, v, X_TARGET, elapsed=period,
                            rate_dt=period if mode == "hold" else dt)  # fmt: skip
            assert new.ok, new.status
            hz, t_plan = new, i * dt
        v = hz.twists[0] if mode == "hold" else np.asarray(hz.sample(i * dt - t_plan)[1])
        X = X @ lie.se3_exp(dt * v)
        e = lie.se3_log(np.linalg.solve(X, X_TARGET))
        errors.append((np.linalg.norm(e[:3]), np.linalg.norm(e[3:])))
    return np.array(errors)[-round(0.5 / dt):].max(axis=0)


def test_the_velocity_mpc_settles_exactly_when_executed_as_planned():
    """h = 15, Δt = 5 ms, re-planned every 20 ms: sampling the plan, or holding u_0 with
    first_step_fraction = 20/5, settles on the target; holding u_0 on a plan that assumes
    it changes after 5 ms circles the target instead."""
    cfg = MpcConfig(horizon_steps=15, step_duration=5e-3, first_step_fraction=1.0, j_max=None,
                    solver=SolverSettings(solver="daqp", fallback=None))  # fmt: skip
    assert _velocity_loop(cfg, "sample").max() < 1e-9
    assert _velocity_loop(cfg.replace(first_step_fraction=4.0), "hold").max() < 1e-9
    lin, ang = _velocity_loop(cfg, "hold")
    assert lin > 1e-4 and ang > 1e-4  # the limit cycle the mismatch makes


def test_plan_is_independent_of_the_world_frame():
    G = RigidTransform(RollPitchYaw(1.0, -2.0, 0.5), [3.0, -1.0, 2.0]).GetAsMatrix4()
    X0 = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [0.4, 0.0, 0.5]).GetAsMatrix4()
    v0 = np.array([0.05, 0.0, -0.02, 0.1, 0.0, 0.2])
    a = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    b = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    ha = a.solve(X0, v0, X_TARGET)
    hb = b.solve(G @ X0, v0, G @ X_TARGET)
    np.testing.assert_allclose(ha.twists, hb.twists, atol=1e-7)
    np.testing.assert_allclose(ha.accelerations, hb.accelerations, atol=1e-7)
    for Pa, Pb in zip(ha.poses, hb.poses):
        np.testing.assert_allclose(G @ Pa, Pb, atol=1e-9)


@pytest.mark.parametrize("interpolation", ["hold", "linear"])
def test_horizon_sample_is_continuous_at_the_knots(interpolation):
    config = MpcConfig(
        acceleration_interpolation=interpolation, solver=SolverSettings(solver="daqp")
    )
    hz = AccelerationMPC(config).solve(np.eye(4), np.zeros(6), X_TARGET)
    eps = 1e-9
    for k in range(1, hz.steps):
        t = hz.times[k]
        X_minus, v_minus, _ = hz.sample(t - eps)
        X_plus, v_plus, _ = hz.sample(t + eps)
        np.testing.assert_allclose(X_minus.GetAsMatrix4(), hz.poses[k], atol=1e-7)
        np.testing.assert_allclose(X_plus.GetAsMatrix4(), hz.poses[k], atol=1e-7)
        np.testing.assert_allclose(v_minus, v_plus, atol=1e-7)
    # before the start and after the end: the first and the last knot
    X_end, v_end, _ = hz.sample(hz.duration + 1.0)
    np.testing.assert_allclose(X_end.GetAsMatrix4(), hz.poses[-1], atol=1e-12)
    np.testing.assert_allclose(v_end, hz.twists[-1], atol=1e-12)
    X_start, _, _ = hz.sample(-1.0)
    np.testing.assert_allclose(X_start.GetAsMatrix4(), hz.poses[0], atol=1e-12)


def test_linear_acceleration_interpolation_is_4_58():
    config = MpcConfig(acceleration_interpolation="linear", solver=SolverSettings(solver="daqp"))
    hz = AccelerationMPC(config).solve(np.eye(4), np.zeros(6), X_TARGET)
    t = 0.5 * (hz.times[1] + hz.times[2])
    _, _, a = hz.sample(t)
    np.testing.assert_allclose(a, 0.5 * (hz.accelerations[1] + hz.accelerations[2]), atol=1e-12)


def test_target_near_pi_does_not_flip_between_ticks():
    axis = np.array([0.0, 0.0, 1.0])
    Xt = lie.se3_exp(np.concatenate(([0.1, 0.0, 0.0], (math.pi - 1e-4) * axis)))
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    X, v, a = np.eye(4), np.zeros(6), np.zeros(6)
    signs = []
    for _ in range(60):
        hz = mpc.solve(X, v, Xt, a_prev=a, elapsed=0.01)
        assert hz.ok
        signs.append(np.sign(hz.twists[1][5]))
        for i in range(10):
            _, _, a = hz.sample(i * 1e-3)
            X, v = step(X, v, a, 1e-3)
        # a hair of rotation noise about another axis pushes the principal log across π
        X = X @ lie.se3_exp(np.array([0, 0, 0, 1e-6 * (-1) ** len(signs), 0, 0]))
    assert len(set(signs)) == 1
    # and it actually rotates towards the target
    assert np.linalg.norm(lie.lift(Xt, X)[3:]) < math.pi - 0.3


def test_contradictory_constraints_fail_cleanly():
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    # twist_x >= 0.1 and twist_x <= -0.1 at every step
    C = np.zeros((2, 6))
    C[0, 0], C[1, 0] = -1.0, 1.0
    bad = ConstraintSet(twist=Polyhedron(C, [-0.1, -0.1]))
    hz = mpc.solve(np.eye(4), np.zeros(6), X_TARGET, constraints=bad)
    assert not hz.ok
    assert hz.status != "ok"


def test_osqp_reports_infeasibility():
    mpc = AccelerationMPC(MpcConfig())
    C = np.zeros((2, 6))
    C[0, 0], C[1, 0] = -1.0, 1.0
    hz = mpc.solve(
        np.eye(4),
        np.zeros(6),
        X_TARGET,
        constraints=ConstraintSet(twist=Polyhedron(C, [-0.1, -0.1])),
    )
    assert not hz.ok


# ------------------------------------------------------------------ other formulations


def test_velocity_mpc_respects_bounds_and_converges():
    config = MpcConfig(
        horizon_steps=15,
        step_duration=5e-3,
        first_step_fraction=1.0,
        v_max=[0.2] * 3 + [0.8] * 3,
        a_max=[2.0] * 3 + [5.0] * 3,
        j_max=None,
        solver=SolverSettings(solver="daqp"),
    )
    mpc = VelocityMPC(config)
    X, v = np.eye(4), np.zeros(6)
    for _ in range(300):  # 50 Hz for 6 s
        hz = mpc.solve(X, v, X_TARGET, elapsed=0.02)
        assert hz.ok, hz.status
        assert np.all(np.abs(hz.twists) <= config.v_max * (1 + 1e-6))
        rates = np.diff(np.vstack((v, hz.twists[:-1])), axis=0) / config.step_durations[:, None]
        assert np.all(np.abs(rates[1:]) <= config.a_max * (1 + 1e-6))
        # follow the planned twists for 20 ms at 1 ms resolution, like a kinematic robot
        for i in range(20):
            v = hz.sample_twist(i * 1e-3)
            X = X @ lie.se3_exp(1e-3 * v)
    assert np.linalg.norm(X[:3, 3] - X_TARGET[:3, 3]) < 2e-3
    assert np.linalg.norm(lie.lift(X_TARGET, X)[3:]) < 1e-2


def test_position_mpc_stops_at_the_box_face_nearest_an_outside_target():
    config = MpcConfig(
        horizon_steps=100,
        step_duration=0.04,
        first_step_fraction=1.0,
        v_max=1.0,
        a_max=2.0,
        j_max=None,
        weights=MpcWeights(
            pose=1.0,
            twist=0.0,
            terminal_pose=100.0,
            terminal_twist=100 * 0.04,
            input=5 * 0.04**2 / 2,
        ),
        solver=SolverSettings(solver="daqp"),
    )
    mpc = PositionMPC(config)
    box = Polyhedron.box([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])
    hz = mpc.solve(
        np.zeros(3), np.zeros(3), [1.0, 0.3, 0.0], constraints=ConstraintSet(position=box)
    )
    assert hz.ok
    assert np.all(np.abs(hz.positions) <= 0.5 + 1e-6)
    np.testing.assert_allclose(hz.positions[-1], [0.5, 0.3, 0.0], atol=2e-3)
    np.testing.assert_allclose(hz.velocities[-1], 0.0, atol=1e-3)
    assert np.all(np.abs(hz.velocities) <= 1.0 + 1e-6)


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"horizon_steps": 0}, "horizon_steps"),
        ({"horizon_steps": 2.5}, "horizon_steps"),
        ({"step_duration": 0.0}, "step_duration"),
        ({"step_duration": -0.1}, "step_duration"),
        ({"step_duration": float("nan")}, "step_duration"),
        ({"v_max": [0.2, 0.2, -0.2, 0.8, 0.8, 0.8]}, "v_max"),
        ({"a_max": [1.0, 1.0, 1.0, np.inf, 1.0, 1.0]}, "a_max"),
        ({"j_max": [1.0, 2.0]}, "j_max"),
        ({"first_step_fraction": 0.0}, "first_step_fraction"),
        ({"first_step_fraction": 101.0}, "first_step_fraction"),
        ({"acceleration_interpolation": "cubic"}, "acceleration_interpolation"),
    ],
)
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        MpcConfig(**kwargs)


def test_solver_and_weight_validation():
    with pytest.raises(ValueError, match="solver must be one of"):
        SolverSettings(solver="gurobi")
    with pytest.raises(ValueError, match="eps_abs"):
        SolverSettings(eps_abs=-1.0)
    with pytest.raises(ValueError, match="weights.pose"):
        MpcWeights(pose=-1.0)
    with pytest.raises(ValueError, match="weights.input"):
        MpcWeights(input=0.0)
    with pytest.raises(ValueError, match="weights.stage_cost"):
        MpcWeights(stage_cost="midpoint")


def test_solve_rejects_bad_inputs():
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    with pytest.raises(ValueError, match="X_target"):
        mpc.solve(np.eye(4), np.zeros(6), np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="v must be finite"):
        mpc.solve(np.eye(4), [np.nan] * 6, X_TARGET)
    with pytest.raises(ValueError, match="this MPC has no variable 'position'"):
        mpc.solve(
            np.eye(4),
            np.zeros(6),
            X_TARGET,
            constraints=ConstraintSet(position=Polyhedron.box([-1] * 3, [1] * 3)),
        )
    with pytest.raises(ValueError, match="must be 6-D"):
        mpc.solve(
            np.eye(4),
            np.zeros(6),
            X_TARGET,
            constraints=ConstraintSet(twist=Polyhedron.box([-1] * 3, [1] * 3)),
        )


def test_polyhedron_validation():
    with pytest.raises(ValueError, match="C must be"):
        Polyhedron(np.ones((3, 2)), np.ones(2))
    with pytest.raises(ValueError, match="NaN"):
        Polyhedron(np.ones((1, 2)), [np.nan])
    with pytest.raises(ValueError, match="lower bound exceeds"):
        Polyhedron.box([1.0], [0.0])
    P = Polyhedron.box([-1, -1], [1, 1]).intersect(Polyhedron(np.array([[1.0, 1.0]]), [1.0]))
    assert P.contains([0.4, 0.4]) and not P.contains([0.6, 0.6])


@pytest.mark.parametrize("solver", BACKENDS)
def test_twist_set_the_measured_twist_breaks_becomes_a_full_deceleration_return(solver):
    """A 0.2 m/s twist set (say, lowered for a human) with the robot at 0.35 m/s: the plan
    stays feasible, decelerates at the bounds and is back inside as soon as they allow."""
    config = MpcConfig(v_max=[1.0] * 3 + [2.0] * 3, solver=SolverSettings(solver=solver))
    mpc = AccelerationMPC(config)
    bound = np.array([0.2] * 3 + [0.8] * 3)
    sets = ConstraintSet(twist=Polyhedron.symmetric_box(bound))
    v0 = np.array([0.35, 0.0, 0.0, 0.0, 0.0, 0.0])
    hz = mpc.solve(np.eye(4), v0, X_TARGET, a_prev=np.zeros(6), constraints=sets, elapsed=1e-3)
    assert hz.ok, hz.status
    assert np.all(np.abs(hz.accelerations) <= config.a_max * (1 + 1e-6))
    # over the first 50 ms the acceleration may only reach j_max·1 ms = 1 m/s², then 2 m/s²
    tau0 = hz.times[1]
    r0 = np.minimum(config.j_max * 1e-3, config.a_max)
    for k in range(1, hz.steps + 1):
        drop = r0 * tau0 + config.a_max * (hz.times[k] - tau0)
        allowed = np.maximum(bound, np.abs(v0) - drop)
        assert np.all(np.abs(hz.twists[k]) <= allowed * (1 + 1e-6))
    assert hz.twists[1][0] == pytest.approx(0.35 - 1.0 * tau0, rel=1e-6)
    # 0.15 m/s over the bound: back inside by the second knot (200 ms)
    assert np.all(np.abs(hz.twists[2:]) <= bound * (1 + 1e-6))


def test_a_twist_beyond_the_configured_box_fails_so_the_last_plan_is_kept():
    """The configuration's own box is not relaxed: a measured twist beyond the robot's
    Cartesian limits means an external force acts, and the caller keeps its plan."""
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    hz = mpc.solve(np.eye(4), [0.35, 0, 0, 0, 0, 0], X_TARGET, a_prev=np.zeros(6), elapsed=1e-3)
    assert not hz.ok


def test_velocity_mpc_twist_above_its_set_recovers():
    config = MpcConfig(
        horizon_steps=15,
        step_duration=5e-3,
        first_step_fraction=1.0,
        v_max=1.0,
        j_max=None,
        solver=SolverSettings(solver="daqp"),
    )
    sets = ConstraintSet(twist=Polyhedron.symmetric_box([0.2] * 3 + [0.8] * 3))
    hz = VelocityMPC(config).solve(np.eye(4), [0.3, 0, 0, 0, 0, 0], X_TARGET, constraints=sets)
    assert hz.ok, hz.status
    assert abs(hz.twists[0][0] - 0.3) <= config.a_max[0] * 5e-3 + 1e-9
    assert np.all(np.abs(hz.twists[-1]) <= 0.8 + 1e-9)


def test_velocity_mpc_rate_bound_is_on_the_command_not_the_measured_twist():
    """A lagging joint loop carries the measured twist 5 % past the twist box: the rate
    bound (3.49) from that twist makes the plan infeasible; from the commanded twist
    (``v_prev``, what TangentSpaceMPC passes) it plans, and its first twist stays within
    a_max·rate_dt of the command."""
    from drake_lmpc.diagram import VelocityCascadeConfig
    from drake_lmpc.mpc import VelocityMPC

    # the ch. 3 cascade's MPC (§3.4), without a fallback solver to hide a failure
    cfg = VelocityCascadeConfig().mpc.replace(solver=SolverSettings("daqp", fallback=None))
    X = np.eye(4)
    Xt = lie.se3_exp(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]))
    v = np.zeros(6)
    v[0] = 1.05 * cfg.v_max[0]
    command = np.zeros(6)
    command[0] = cfg.v_max[0]
    dt = 1e-3
    assert not VelocityMPC(cfg).solve(X, v, Xt, rate_dt=dt).ok
    hz = VelocityMPC(cfg).solve(X, v, Xt, rate_dt=dt, v_prev=command)
    assert hz.ok
    assert np.all(np.abs(hz.twists[0] - command) <= cfg.a_max * dt + 1e-9)
    assert np.all(np.abs(hz.twists[1:]) <= cfg.v_max + 1e-9)


def test_broken_twist_set_returns_more_gently_when_braking_is_limited():
    """A lowered twist bound the measured twist breaks, with an acceleration set that
    cannot brake at a_max: the full-deceleration return is infeasible, a gentler one is
    planned, and it still brakes towards the set every step."""
    cfg = MpcConfig(solver=SolverSettings(solver="daqp", fallback=None))
    a_lim = 0.3 * cfg.a_max  # braking limited to 30 % of the Cartesian bound
    e = np.zeros(6)
    e[0] = 1.0
    twist = Polyhedron(np.vstack((e, -e)), [0.05, 0.05])  # |v_x| <= 0.05
    acc = Polyhedron.symmetric_box(a_lim)
    v = np.zeros(6)
    v[0] = 0.15  # outside, moving on
    target = lie.se3_exp(np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]))
    mpc = AccelerationMPC(cfg)
    sets = ConstraintSet(twist=twist, acceleration=acc)
    hz = mpc.solve(np.eye(4), v, target, a_prev=np.zeros(6), constraints=sets)
    assert hz.ok
    vx = hz.twists[:, 0]
    assert np.all(np.diff(vx) <= 1e-9)  # braking all along the horizon ...
    assert vx[-1] < vx[0] - 0.05  # ... by a good part of the excess
    assert np.all(np.abs(hz.accelerations[:, 0]) <= a_lim[0] + 1e-7)


@pytest.mark.parametrize("elapsed", [None, 0.0, 0.0004, 0.001, 0.0137, 10.0])
def test_warm_start_is_the_previous_plan_shifted_by_the_elapsed_time(elapsed):
    """The warm start at knot k is the previous input sequence read at t_k + elapsed,
    linearly between its knots and held past its last one (np.interp per component)."""
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    c = mpc.config
    h = c.horizon_steps
    U = np.random.default_rng(3).normal(size=(h, 6))
    mpc._U_prev = U.reshape(-1).copy()
    knots = c.knot_times[:-1]
    dt = c.step_durations[0] if elapsed is None else elapsed
    expected = np.column_stack([np.interp(knots + dt, knots, U[:, j]) for j in range(6)])
    np.testing.assert_allclose(mpc._warm_start(elapsed).reshape(h, 6), expected, atol=1e-14)


def test_plan_knots_are_the_condensed_prediction():
    """The compiled knots of a plan (states, held accelerations, jerks) equal the condensed
    prediction [x0; Â U + B̂ x0], U with its last input repeated, and (u_{k+1} − u_k)/τ_k."""
    from drake_lmpc.mpc.acceleration import _knot_views, _knots

    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp")))
    qp = mpc._qp
    qp.set_dynamics(mpc._A, mpc._B)
    rng = np.random.default_rng(6)
    h = mpc.config.horizon_steps
    x0, U = rng.normal(size=12), rng.normal(size=6 * h)
    states, acc, jerks = _knot_views(
        _knots(qp.A_hat, qp.B_hat, x0, U, mpc.config.step_durations), x0.shape[0]
    )
    np.testing.assert_allclose(states, np.vstack((x0, qp.predict(x0, U))), atol=1e-13)
    held = np.vstack((U.reshape(h, 6), U[-6:]))
    np.testing.assert_array_equal(acc, held)
    tau = mpc.config.step_durations[:, None]
    np.testing.assert_allclose(jerks, (held[1:] - held[:-1]) / tau, atol=1e-12)
