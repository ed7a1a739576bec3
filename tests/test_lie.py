"""Property tests of the SE(3)/SO(3) toolkit against its definitions and against Drake."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialAcceleration, SpatialVelocity

from drake_lmpc import lie

settings.register_profile("lie", max_examples=150, deadline=None)
settings.load_profile("lie")

finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
vec3 = st.lists(finite, min_size=3, max_size=3).map(np.array)


@st.composite
def rotations_vec(draw, max_angle=math.pi - 1e-6):
    """Rotation vectors of every scale: tiny (series branch), moderate, and close to π."""
    axis = draw(vec3)
    n = np.linalg.norm(axis)
    if n < 1e-3:
        axis, n = np.array([0.3, -0.5, 0.8]), np.linalg.norm([0.3, -0.5, 0.8])
    angle = draw(
        st.one_of(
            st.floats(0.0, 1e-4),
            st.floats(1e-4, max_angle),
            st.floats(max_angle - 1e-3, max_angle),
        )
    )
    return axis / n * angle


@st.composite
def twists(draw, max_angle=math.pi - 1e-6):
    return np.concatenate((draw(vec3), draw(rotations_vec(max_angle))))


def numeric_dlog(xi, h=1e-6):
    """d/dδ log(exp(ξ) exp(δ)) at δ = 0 by central differences."""
    X = lie.se3_exp(xi)
    J = np.zeros((6, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        J[:, i] = (lie.se3_log(X @ lie.se3_exp(d)) - lie.se3_log(X @ lie.se3_exp(-d))) / (2 * h)
    return J


# ------------------------------------------------------------------ hat / vee / ad / Ad


@given(twists())
def test_hat_vee_round_trip(xi):
    np.testing.assert_array_equal(lie.vee(lie.hat(xi)), xi)
    np.testing.assert_array_equal(lie.vee(lie.hat(xi[3:])), xi[3:])


@given(twists(), twists())
def test_ad_is_the_lie_bracket(a, b):
    bracket = lie.hat(a) @ lie.hat(b) - lie.hat(b) @ lie.hat(a)
    np.testing.assert_allclose(lie.ad(a) @ b, lie.vee(bracket), atol=1e-12)


@given(twists(), twists())
def test_Ad_matches_conjugation(xi, eta):
    X = lie.se3_exp(xi)
    expected = lie.vee(X @ lie.hat(eta) @ np.linalg.inv(X))
    np.testing.assert_allclose(lie.Ad(X) @ eta, expected, atol=1e-9)


@given(twists(), twists())
def test_compiled_inverse_and_relative_pose_match_numpy(a, b):
    """The compiled X⁻¹ and A⁻¹B equal numpy's inverse and product, for C- and
    Fortran-ordered input (Drake's GetAsMatrix4 is the latter)."""
    A, B = lie.se3_exp(a), lie.se3_exp(b)
    for X, Y in ((A, B), (np.asfortranarray(A), np.asfortranarray(B))):
        np.testing.assert_allclose(lie._inv(X), np.linalg.inv(X), atol=1e-12)
        np.testing.assert_allclose(lie._between(X, Y), np.linalg.inv(X) @ Y, atol=1e-12)
        np.testing.assert_array_equal(lie._between(X, Y)[3], [0.0, 0.0, 0.0, 1.0])
        np.testing.assert_allclose(lie.se3_inverse(X) @ X, np.eye(4), atol=1e-12)
        for s in (0.0, 0.3, 1.0):
            expected = X @ lie.se3_exp(s * b)
            np.testing.assert_allclose(lie._times_exp(X, b, s), expected, atol=1e-12)


@given(twists())
def test_Ad_is_the_block_matrix_of_its_definition(xi):
    """Ad_X = [R, p^R; 0, R] (3.21–3.22), assembled from numpy blocks."""
    X = lie.se3_exp(xi)
    R, p = X[:3, :3], X[:3, 3]
    expected = np.block([[R, lie.hat(p) @ R], [np.zeros((3, 3)), R]])
    np.testing.assert_allclose(lie.Ad(X), expected, atol=1e-13)
    np.testing.assert_allclose(lie._Ad(np.asfortranarray(X)), expected, atol=1e-13)


def test_Ad_moves_a_body_twist_to_world_like_drake():
    X_WB = RigidTransform(RollPitchYaw(0.3, -0.7, 1.1), [0.4, -0.2, 0.5])
    V_B = np.array([0.1, -0.3, 0.2, 0.5, 0.4, -0.6])  # body twist [v; ω] in B
    # Drake: spatial velocity of B's origin, expressed in B; shift to the world origin
    V_B_drake = lie.twist_to_spatial_velocity(V_B)
    V_W_at_B = V_B_drake.Rotate(X_WB.rotation())
    V_W_at_Wo = V_W_at_B.Shift(-X_WB.translation())
    np.testing.assert_allclose(
        lie.Ad(X_WB) @ V_B, lie.spatial_velocity_to_twist(V_W_at_Wo), atol=1e-12
    )


# ------------------------------------------------------------------ exp / log


@given(rotations_vec())
def test_so3_log_exp_round_trip(phi):
    R = lie.so3_exp(phi)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(lie.so3_log(R), phi, atol=1e-9)


@given(twists())
def test_se3_log_exp_round_trip(xi):
    X = lie.se3_exp(xi)
    np.testing.assert_allclose(lie.se3_log(X), xi, atol=1e-8)


@given(twists(max_angle=math.pi))
def test_se3_exp_log_round_trip_up_to_pi(xi):
    X = lie.se3_exp(xi)
    np.testing.assert_allclose(lie.se3_exp(lie.se3_log(X)), X, atol=1e-9)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]])
def test_so3_log_at_exactly_pi(axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    R = AngleAxis(math.pi, a).rotation()
    phi = lie.so3_log(R)
    assert math.isclose(np.linalg.norm(phi), math.pi, abs_tol=1e-12)
    np.testing.assert_allclose(lie.so3_exp(phi), R, atol=1e-12)
    # the axis is recovered up to the sign ambiguity at π
    assert abs(abs(phi @ a) - math.pi) < 1e-9


@given(twists())
def test_exp_agrees_with_drake(xi):
    X = lie.se3_exp(xi)
    angle = np.linalg.norm(xi[3:])
    if angle > 1e-12:
        R_drake = AngleAxis(angle, xi[3:] / angle).rotation()
        np.testing.assert_allclose(X[:3, :3], R_drake, atol=1e-12)
    # translation: p = J_l(φ) ρ, i.e. the integral of the screw motion
    np.testing.assert_allclose(X[:3, 3], lie.so3_left_jacobian(xi[3:]) @ xi[:3], atol=1e-12)


@given(vec3, rotations_vec())
def test_log_agrees_with_drake(p, phi):
    aa = AngleAxis(np.linalg.norm(phi), phi / np.linalg.norm(phi)) if np.linalg.norm(phi) else None
    R = RotationMatrix(aa.rotation()) if aa is not None else RotationMatrix()
    X = RigidTransform(R, p)
    xi = lie.se3_log(X)
    got = R.ToAngleAxis()
    np.testing.assert_allclose(np.linalg.norm(xi[3:]), got.angle(), atol=1e-9)
    np.testing.assert_allclose(lie.se3_exp(xi), X.GetAsMatrix4(), atol=1e-9)


def test_exp_at_zero_and_tiny_angles_is_exact():
    np.testing.assert_array_equal(lie.se3_exp(np.zeros(6)), np.eye(4))
    np.testing.assert_array_equal(lie.se3_log(np.eye(4)), np.zeros(6))
    xi = np.array([1e-9, 2e-9, -1e-9, 3e-10, -1e-10, 2e-10])
    np.testing.assert_allclose(lie.se3_log(lie.se3_exp(xi)), xi, rtol=1e-9, atol=1e-22)


# ------------------------------------------------------------------ Jacobians


@given(twists(max_angle=3.0))
def test_right_jacobian_inv_is_the_derivative_of_log(xi):
    np.testing.assert_allclose(lie.right_jacobian_inv(xi), numeric_dlog(xi), atol=2e-6)


@given(twists())
def test_right_jacobian_times_inverse_is_identity(xi):
    np.testing.assert_allclose(
        lie.right_jacobian(xi) @ lie.right_jacobian_inv(xi), np.eye(6), atol=1e-8
    )


@given(twists(max_angle=2.5))
def test_right_jacobian_is_dexp(xi):
    """exp(ξ + δ) ≈ exp(ξ) exp(J_R(ξ) δ) (2.53)."""
    X = lie.se3_exp(xi)
    h = 1e-6
    J = np.zeros((6, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        plus = lie.se3_log(np.linalg.inv(X) @ lie.se3_exp(xi + d))
        minus = lie.se3_log(np.linalg.inv(X) @ lie.se3_exp(xi - d))
        J[:, i] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(lie.right_jacobian(xi), J, atol=2e-6)


@given(rotations_vec(max_angle=3.0))
def test_so3_jacobians(phi):
    Jr = lie.so3_right_jacobian(phi)
    np.testing.assert_allclose(Jr @ lie.so3_right_jacobian_inv(phi), np.eye(3), atol=1e-9)
    R = lie.so3_exp(phi)
    h = 1e-6
    num = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        num[:, i] = (lie.so3_log(R @ lie.so3_exp(d)) - lie.so3_log(R @ lie.so3_exp(-d))) / (2 * h)
    np.testing.assert_allclose(lie.so3_right_jacobian_inv(phi), num, atol=2e-6)


def test_me2_approaches_dlog_as_xi_shrinks():
    rng = np.random.default_rng(3)
    direction = rng.normal(size=6)
    direction /= np.linalg.norm(direction)
    errors = []
    for scale in [1.0, 0.1, 0.01, 0.001]:
        xi = scale * direction
        errors.append(np.abs(lie.me2(xi) - lie.right_jacobian_inv(xi)).max())
    # the first omitted term is O(‖ξ‖^4) (B_3 = 0): each 10× shrink gains ≥ 3 decades
    for big, small in zip(errors, errors[1:]):
        assert small < big * 1e-3
    assert errors[-1] < 1e-12


@given(twists(max_angle=0.2))
def test_jacobians_near_zero_match_series(xi):
    """Both Jacobians against their series to order 9, across the series/closed-form switches.

    dlog = Σ B_n/n! ad^n (Bernoulli numbers, B_1 = +1/2); dexp = Σ (−1)^n ad^n/(n+1)!.
    """
    A = lie.ad(xi)
    powers = [np.eye(6)]
    for _ in range(9):
        powers.append(powers[-1] @ A)
    bernoulli = {0: 1, 1: 0.5, 2: 1 / 6, 4: -1 / 30, 6: 1 / 42, 8: -1 / 30}
    dlog = sum(b / math.factorial(n) * powers[n] for n, b in bernoulli.items())
    dexp = sum((-1) ** n / math.factorial(n + 1) * powers[n] for n in range(10))
    np.testing.assert_allclose(lie.right_jacobian_inv(xi), dlog, atol=1e-12)
    np.testing.assert_allclose(lie.right_jacobian(xi), dexp, atol=1e-12)


# ------------------------------------------------------------------ lift / retract / interpolate


@given(twists(max_angle=3.0), twists(max_angle=3.0))
def test_lift_retract_round_trip(a, b):
    X_ref = lie.se3_exp(a)
    X = lie.se3_exp(b)
    xi = lie.lift(X, X_ref)
    np.testing.assert_allclose(lie.retract(xi, X_ref), X, atol=1e-9)
    np.testing.assert_allclose(lie.lift(X_ref, X_ref), np.zeros(6), atol=1e-12)


@given(twists(max_angle=3.0), twists(max_angle=3.0))
def test_interpolate_endpoints_and_midpoint(a, b):
    Xa, Xb = lie.se3_exp(a), lie.se3_exp(b)
    np.testing.assert_allclose(lie.interpolate(Xa, Xb, 0.0), Xa, atol=1e-12)
    np.testing.assert_allclose(lie.interpolate(Xa, Xb, 1.0), Xb, atol=1e-8)
    mid = lie.interpolate(Xa, Xb, 0.5)
    # the midpoint of a geodesic is equidistant from both ends
    np.testing.assert_allclose(
        np.linalg.norm(lie.lift(mid, Xa)), np.linalg.norm(lie.lift(Xb, mid)), atol=1e-8
    )


def test_lift_is_invariant_to_the_world_frame():
    X_ref = RigidTransform(RollPitchYaw(0.2, 0.1, -0.4), [0.5, 0.0, 0.4])
    X = RigidTransform(RollPitchYaw(-0.3, 0.6, 0.9), [0.2, 0.3, 0.6])
    G = RigidTransform(RollPitchYaw(1.0, -2.0, 0.5), [3.0, -1.0, 2.0])
    np.testing.assert_allclose(lie.lift(G @ X, G @ X_ref), lie.lift(X, X_ref), atol=1e-12)


def test_rigid_transform_inputs_are_accepted():
    X = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(lie.se3_log(X), lie.se3_log(X.GetAsMatrix4()))
    np.testing.assert_allclose(lie.so3_log(X.rotation()), lie.so3_log(X.rotation().matrix()))
    assert lie.to_rigid_transform(X.GetAsMatrix4()).IsExactlyEqualTo(X)


# ------------------------------------------------------------------ Drake order


def test_drake_thesis_row_order():
    V = SpatialVelocity(w=[1.0, 2.0, 3.0], v=[4.0, 5.0, 6.0])
    twist = lie.spatial_velocity_to_twist(V)
    np.testing.assert_array_equal(twist, [4, 5, 6, 1, 2, 3])
    np.testing.assert_array_equal(lie.drake_to_thesis(V.get_coeffs()), twist)
    np.testing.assert_array_equal(lie.thesis_to_drake(twist), V.get_coeffs())
    back = lie.twist_to_spatial_velocity(twist)
    np.testing.assert_array_equal(back.get_coeffs(), V.get_coeffs())
    A = SpatialAcceleration(alpha=[1.0, 2.0, 3.0], a=[4.0, 5.0, 6.0])
    np.testing.assert_array_equal(lie.spatial_acceleration_to_twist(A), [4, 5, 6, 1, 2, 3])
    np.testing.assert_array_equal(
        lie.twist_to_spatial_acceleration([4, 5, 6, 1, 2, 3]).get_coeffs(), A.get_coeffs()
    )
    J = np.arange(6 * 7, dtype=float).reshape(6, 7)
    np.testing.assert_array_equal(lie.thesis_to_drake(lie.drake_to_thesis(J)), J)
    np.testing.assert_array_equal(lie.drake_to_thesis(J)[:3], J[3:])


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "X, message",
    [
        (np.full((4, 4), np.nan), "non-finite"),
        (np.eye(3), "4x4"),
        (np.diag([1.0, 1.0, 1.0, 2.0]), "last row"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "not orthonormal"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), "det"),
    ],
)
def test_bad_poses_raise_value_error(X, message):
    with pytest.raises(ValueError, match=message):
        lie.se3_log(X)


def test_bad_pose_is_named():
    with pytest.raises(ValueError, match="X_ref"):
        lie.lift(np.eye(4), np.diag([1.0, 1.0, 1.0, 5.0]))
    with pytest.raises(ValueError, match="R"):
        lie.so3_log(np.diag([1.0, 1.0, 1.1]))
    with pytest.raises(ValueError, match="6-vector"):
        lie.se3_exp(np.zeros(5))
    with pytest.raises(ValueError, match="3- or 6-vector"):
        lie.hat(np.zeros(4))


@pytest.mark.parametrize("angle", [math.pi - 1e-3, math.pi, math.pi + 1e-3, math.pi + 0.2])
def test_se3_log_near_keeps_the_hinted_branch(angle):
    axis = np.array([0.2, -0.6, 0.77])
    axis /= np.linalg.norm(axis)
    xi = np.concatenate(([0.3, -0.1, 0.2], angle * axis))
    X = lie.se3_exp(xi)
    near = lie.se3_log_near(X, phi_hint=angle * axis)
    np.testing.assert_allclose(near, xi, atol=1e-9)
    np.testing.assert_allclose(lie.se3_exp(near), X, atol=1e-9)
    # the opposite hint gives the other branch, which is the same pose
    other = lie.se3_log_near(X, phi_hint=-angle * axis)
    assert other[3:] @ axis < 0
    np.testing.assert_allclose(lie.se3_exp(other), X, atol=1e-9)


def test_se3_log_near_stays_principal_far_from_pi():
    xi = np.array([0.1, 0.2, 0.3, 0.5, -0.2, 0.1])
    X = lie.se3_exp(xi)
    np.testing.assert_allclose(lie.se3_log_near(X, phi_hint=-xi[3:]), xi, atol=1e-12)


@given(st.lists(twists(), min_size=1, max_size=8))
def test_batched_exp_matches_one_by_one(xis):
    xis = np.array(xis)
    batch = lie.se3_exp_batch(xis)
    for xi, X in zip(xis, batch, strict=True):
        np.testing.assert_allclose(X, lie.se3_exp(xi), atol=1e-12)


def test_so3_log_unchecked_is_the_checked_log_without_the_check():
    rng = np.random.default_rng(5)
    for _ in range(20):
        phi = rng.normal(size=3)
        phi *= min(1.0, 3.0 / np.linalg.norm(phi))
        R = lie.so3_exp(phi)
        np.testing.assert_array_equal(lie.so3_log(R, checked=False), lie.so3_log(R))
    with pytest.raises(ValueError):
        lie.so3_log(2.0 * np.eye(3))  # checked: not a rotation
    assert np.isfinite(lie.so3_log(2.0 * np.eye(3), checked=False)).all()  # the caller's word


def test_se3_log_translation_is_the_inverse_left_jacobian_of_the_position():
    """ρ of log(X) = J_l(φ)⁻¹ p (2.49's V inverted), against a linear solve."""
    rng = np.random.default_rng(71)
    for _ in range(30):
        xi = rng.normal(size=6)
        xi[3:] *= min(1.0, 3.0 / np.linalg.norm(xi[3:]))
        X = lie.se3_exp(xi)
        log = lie.se3_log(X)
        phi = lie.so3_log(X[:3, :3])
        np.testing.assert_allclose(log[3:], phi, atol=1e-12)
        rho = np.linalg.solve(lie.so3_left_jacobian(phi), X[:3, 3])
        np.testing.assert_allclose(log[:3], rho, rtol=1e-9, atol=1e-12)


def test_a_cleaned_rotation_is_the_polar_factor():
    """checked_pose replaces a rotation off by round-off (6 decimals, float32) with its
    polar factor U Vᵀ (the nearest rotation), against numpy's SVD."""
    rng = np.random.default_rng(73)
    for decimals in (6, 7):
        for _ in range(20):
            X = np.round(lie.se3_exp(rng.normal(size=6)), decimals)
            X[3] = [0.0, 0.0, 0.0, 1.0]
            U, _, Vt = np.linalg.svd(X[:3, :3])
            cleaned = lie.checked_pose(X)
            assert cleaned is not None
            np.testing.assert_allclose(cleaned[:3, :3], U @ Vt, atol=1e-12)
            np.testing.assert_array_equal(cleaned[:3, 3], X[:3, 3])


def test_so3_log_matches_scipy_rotation_vectors():
    """The compiled Shepperd log against scipy's rotation vector, angles up to π."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(83)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        phi = axis * rng.uniform(0.0, np.pi - 1e-6)
        R = Rotation.from_rotvec(phi).as_matrix()
        np.testing.assert_allclose(lie.so3_log(R), Rotation.from_matrix(R).as_rotvec(),
                                   atol=1e-9)  # fmt: skip
