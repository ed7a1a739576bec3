"""Bad input is refused where it enters, naming the field and what is allowed: poses (one
check for numpy and RigidTransform alike), configuration fields (types and sizes), and the
arguments of ``runs.simulate``."""

import math

import numpy as np
import pytest
import scipy.linalg
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lmpc import lie
from drake_lmpc.control import DiffIkConfig, TsidConfig, TsidGains
from drake_lmpc.diagram import CascadeConfig, VelocityCascadeConfig, build_cascade
from drake_lmpc.mpc import MpcConfig, MpcWeights, SolverSettings
from drake_lmpc.runs import simulate
from drake_lmpc.workspace import HumanVelocityModulation, ReachableSet, TwistCapacity

GOOD = RigidTransform(RollPitchYaw(3.14, 0, 0.3), [0.45, 0.2, 0.35])


# --------------------------------------------------------------------------- poses


def test_poses_from_expm_and_their_products_are_accepted():
    rng = np.random.default_rng(0)
    for _ in range(300):
        A = scipy.linalg.expm(lie.hat(rng.normal(size=6)))
        B = scipy.linalg.expm(lie.hat(rng.normal(size=6)))
        for X in (A, A @ B, A @ B @ A):
            P = lie.as_pose(X)
            np.testing.assert_allclose(P, X, atol=1e-12)
            np.testing.assert_array_equal(P[3], [0, 0, 0, 1])


@pytest.mark.parametrize("store", ["6 decimals", "float32"])
def test_a_stored_pose_is_accepted_and_made_orthonormal(store):
    M = GOOD.GetAsMatrix4()
    stored = np.round(M, 6) if store == "6 decimals" else M.astype(np.float32)
    for X in (stored, RigidTransform(np.asarray(stored, dtype=float))):
        P = lie.as_pose(X)
        R = P[:3, :3]
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-15
        np.testing.assert_allclose(P, M, atol=1e-6)
        assert lie.checked_pose(X) is not None


@pytest.mark.parametrize(
    "M, words",
    [
        (np.diag([2.0, 2.0, 2.0, 1.0]), ["not orthonormal", "1e-05"]),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), ["det +1"]),
        (np.where(np.eye(4) > 0, np.nan, 0.0), ["non-finite"]),
    ],
)
def test_a_rigid_transform_that_is_no_pose_is_refused_like_an_array(M, words):
    # release builds of Drake build such RigidTransforms without a word
    for X in (M, RigidTransform(M)):
        assert lie.checked_pose(X) is None
        with pytest.raises(ValueError) as e:
            lie.se3_log(X)
        for w in words:
            assert w in str(e.value)


def test_a_wrong_last_row_is_refused_beyond_the_tolerance():
    X = GOOD.GetAsMatrix4()
    X[3, 0] = 1e-3
    with pytest.raises(ValueError, match=r"last row must be \[0, 0, 0, 1\] \(allowed 1e-05\)"):
        lie.as_pose(X, "target")
    X[3, 0] = 1e-8  # round-off: taken, and the last row made exact
    np.testing.assert_array_equal(lie.as_pose(X)[3], [0, 0, 0, 1])


# --------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    "build, field, kind",
    [
        (lambda: SolverSettings(eps_abs="1e-5"), "solver.eps_abs", "a number"),
        (lambda: SolverSettings(polishing="yes"), "solver.polishing", "a boolean"),
        (lambda: SolverSettings(max_iter=True), "solver.max_iter", "an integer"),
        (lambda: SolverSettings(max_iter=2.0), "solver.max_iter", "an integer"),
        (lambda: SolverSettings(fallback=3), "solver.fallback", "a string or None"),
        (lambda: TsidConfig(posture_in_nullspace="no"), "posture_in_nullspace", "a boolean"),
        (lambda: TsidConfig(gains=None), "gains", "a TsidGains"),
        (lambda: TsidGains(w_reg="small"), "gains.w_reg", "a number"),
        (lambda: CascadeConfig(time_step=True), "time_step", "a number"),
        (lambda: CascadeConfig(mpc=None), "mpc", "a MpcConfig"),
        (lambda: CascadeConfig(tsid=DiffIkConfig()), "tsid", "a TsidConfig"),
        (lambda: VelocityCascadeConfig(ik=None), "ik", "a DiffIkConfig"),
        (lambda: MpcConfig(weights=None), "weights", "a MpcWeights"),
        (lambda: MpcWeights(stage_cost=1), "weights.stage_cost", "a string"),
        (
            lambda: TwistCapacity(translation_only="no"),
            "TwistCapacity.translation_only",
            "a boolean",
        ),
        (lambda: ReachableSet(R_q=None), "ReachableSet.R_q", "a number"),
        (lambda: HumanVelocityModulation(d_m="0.2"), "HumanVelocityModulation.d_m", "a number"),
    ],
)
def test_every_configuration_field_is_type_checked_by_name(build, field, kind):
    with pytest.raises(TypeError) as e:
        build()
    assert str(e.value).startswith(f"{field} must be {kind}"), str(e.value)
    assert isinstance(e.value, ValueError)  # the library's invalid-configuration error too


def test_horizons_too_long_to_solve_in_time_are_refused():
    with pytest.raises(ValueError, match="horizon_steps must be at most 100"):
        MpcConfig(horizon_steps=500)
    assert MpcConfig(horizon_steps=100).horizon_steps == 100


# --------------------------------------------------------------------------- simulate


@pytest.fixture(scope="module")
def cascade():
    return build_cascade()


@pytest.mark.parametrize("duration", [-1.0, 0.0, math.nan, math.inf, True, "1"])
def test_simulate_refuses_a_bad_duration(cascade, duration):
    with pytest.raises(ValueError, match="duration must be finite and > 0 seconds"):
        simulate(cascade, duration, GOOD)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"target": np.eye(3)}, ["target", "4x4"]),
        ({"target": np.diag([2.0, 2.0, 2.0, 1.0])}, ["target", "orthonormal"]),
        ({"wrench": [0.0] * 5}, ["wrench", "6-vector"]),
        ({"wrench": [math.nan] * 6}, ["wrench", "finite"]),
        ({"humans": [0.0, 1.0]}, ["humans", "3-vector"]),
        ({"input_period": 0.0}, ["input_period"]),
        ({"record_period": -1.0}, ["record_period"]),
        ({"horizons": "some"}, ["horizons", "'all', 'none'"]),
    ],
)
def test_simulate_refuses_bad_arguments_by_name(cascade, kwargs, words):
    args = {"target": GOOD, **kwargs}
    with pytest.raises(ValueError) as e:
        simulate(cascade, 0.01, **args)
    for w in words:
        assert w in str(e.value)


def test_simulate_takes_a_4x4_target_and_keeps_horizons_at_a_stride():
    every = simulate(build_cascade(), 0.05, GOOD.GetAsMatrix4())
    third = simulate(build_cascade(), 0.05, GOOD.GetAsMatrix4(), horizons=3)
    none = simulate(build_cascade(), 0.05, GOOD, horizons="none", record_period=0.01)
    assert len(every.horizons) == 51
    assert [t for t, _ in third.horizons] == [t for t, _ in every.horizons][::3]
    assert none.horizons == [] and len(none.t) == 6
    assert none.summary.steps == every.summary.steps
    np.testing.assert_array_equal(none.q[-1], every.q[-1])


def test_the_step_extremes_kernel_matches_its_numpy_twin():
    from drake_lmpc.robot import FRANKA_LIMITS
    from drake_lmpc.runs import _step_extremes, step_extremes

    rng = np.random.default_rng(9)
    a, b = np.zeros(5), np.zeros(5)
    for k in range(200):
        x = rng.normal(size=14) * 2
        tau, prev = rng.normal(size=7) * 30, rng.normal(size=7) * 30
        if k % 17 == 0:
            x[k % 14] = np.nan
        if k % 23 == 0:
            tau[k % 7] = np.inf
        args = (tau, prev, 1e-3 * (k % 3), bool(k % 2), FRANKA_LIMITS.qd_max, FRANKA_LIMITS.tau_max)
        step_extremes(x, *args, a)
        _step_extremes(x, *args, b)
    np.testing.assert_allclose(a, b, rtol=1e-15)
    assert a[4] > 0 and a[0] > a[1] > 0 and a[3] > 0
