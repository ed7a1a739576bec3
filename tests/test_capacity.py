"""Capacity polytopes (5.12–5.17, 5.91), the reachable set (5.26, 5.89–5.90) and the
normalised joint metrics (5.85–5.88), on the real Panda model.

The oracles are independent of the modules: sampled joint motions mapped through J, linear
programs over the joint box (scipy's HiGHS) and over the returned rows, and the closed-form
support function of a symmetric box's image, Σ_i |(Jᵀu)_i| r_i.
"""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import null_space
from scipy.optimize import linprog

from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaDynamics
from drake_lmpc.workspace.base import Measurement
from drake_lmpc.workspace.capacity import (
    AccelerationCapacity,
    JerkCapacity,
    NonKernelTwistLimit,
    TwistCapacity,
)
from drake_lmpc.workspace.reachable import (
    ReachableSet,
    kernel_joint_velocity,
    nonkernel_normalized_joint_velocity,
    normalized_joint_bound_distance,
    normalized_joint_velocity,
    reachable_interval,
    shrunk_joint_bounds,
)

L = FRANKA_LIMITS
RNG = np.random.default_rng(7)
# A generic configuration (no aligned axes) and the usual home pose (joints 3 and 5 at 0:
# parallel/coplanar generators, fewer facets).
Q_GENERIC = np.array([0.3, -0.5, -0.4, -2.0, 0.5, 1.8, 0.9])
CONFIGS = [Q_GENERIC, np.array(HOME_Q)]


@pytest.fixture(scope="module")
def dyn():
    return PandaDynamics()


def measure(dyn, q, qd=None):
    q = np.asarray(q, dtype=float)
    qd = np.zeros(7) if qd is None else np.asarray(qd, dtype=float)
    X, J = dyn.ee_pose_and_jacobian(q)
    X, J = X.copy(), J.copy()
    return Measurement(0.0, q, qd, X, J @ qd, J, np.zeros((0, 3)))


def directions(k, m=6):
    u = RNG.normal(size=(k, m))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def lp_support_rows(P, u):
    """max u·y over {C y <= d}, by LP over the returned rows."""
    res = linprog(-u, A_ub=P.C, b_ub=P.d, bounds=[(None, None)] * P.dim, method="highs")
    assert res.status == 0, res.message
    return -res.fun


def lp_support_joints(A, lo, hi, u, A_eq=None, b=None):
    """max u·(A x + b) over lo <= x <= hi (and A_eq x = 0), by LP over the joints."""
    res = linprog(
        -(A.T @ u),
        A_eq=A_eq,
        b_eq=None if A_eq is None else np.zeros(A_eq.shape[0]),
        bounds=list(zip(lo, hi, strict=True)),
        method="highs",
    )
    assert res.status == 0, res.message
    return -res.fun + (0.0 if b is None else u @ b)


def box_support(J, half, u):
    """Support of {J x : |x| <= half} along u: Σ_i |(Jᵀu)_i| half_i."""
    return np.abs(u @ J) @ half


# --------------------------------------------------------------------------- twist


@pytest.mark.parametrize("q", CONFIGS, ids=["generic", "home"])
@pytest.mark.parametrize("R_qd", [1.0, 0.5])
def test_twist_set_contains_every_feasible_twist(dyn, q, R_qd):
    m = measure(dyn, q)
    P = TwistCapacity(R_qd=R_qd).constraints(m).twist
    hw = R_qd * L.qd_max
    qd = RNG.uniform(-hw, hw, size=(500, 7))
    qd[:50] = np.sign(qd[:50]) * hw  # corners: the vertices of the set
    assert (np.max(qd @ m.J.T @ P.C.T - P.d, axis=1) <= 1e-9).all()
    np.testing.assert_allclose(np.linalg.norm(P.C, axis=1), 1.0)


@pytest.mark.parametrize("q", CONFIGS, ids=["generic", "home"])
@pytest.mark.parametrize("R_qd", [1.0, 0.3])
def test_nonkernel_twist_limit_bounds_the_least_squares_joint_velocity(dyn, q, R_qd):
    """Inside the set J⁺v (the non-kernel velocity of (5.87)) is within R_q̇ q̇_M; the set
    lies inside P_{v|Q̇'}; its support along J_i⁺ reaches the bound."""
    m = measure(dyn, q)
    P = NonKernelTwistLimit(R_qd=R_qd).constraints(m).twist
    Z = TwistCapacity(R_qd=R_qd).constraints(m).twist
    J_pinv = np.linalg.pinv(m.J)
    hw = R_qd * L.qd_max
    for u in directions(30):
        res = linprog(-u, A_ub=P.C, b_ub=P.d, bounds=[(None, None)] * 6, method="highs")
        assert res.status == 0
        v = res.x  # a vertex of the set
        assert (np.abs(J_pinv @ v) <= hw * (1 + 1e-6)).all()
        assert (Z.C @ v <= Z.d + 1e-6).all()  # inside the zonotope (to the LP's accuracy)
    i = int(np.argmax(np.abs(J_pinv).sum(axis=1)))
    # the bound on joint i is reached: some twist in the set asks joint i for R q̇_M,i
    assert np.isclose(lp_support_rows(P, J_pinv[i]), hw[i], rtol=1e-6)


def test_nonkernel_twist_limit_is_what_the_metric_needs(dyn):
    """A twist in P_{v|Q̇'} whose least-squares joint velocity leaves the box: allowed by
    the zonotope, refused by NonKernelTwistLimit (why (5.88) can read above R_q̇)."""
    m = measure(dyn, Q_GENERIC)
    Z = TwistCapacity(R_qd=0.3).constraints(m).twist
    P = NonKernelTwistLimit(R_qd=0.3).constraints(m).twist
    hw = 0.3 * L.qd_max
    worst = 0.0
    for s in np.array(list(np.ndindex(*(2,) * 7))) * 2 - 1:  # the box's corners
        v = m.J @ (s * hw)
        assert (Z.C @ v <= Z.d + 1e-9).all()
        worst = max(worst, float(np.max(np.abs(np.linalg.pinv(m.J) @ v) / L.qd_max)))
    assert worst > 0.3 + 1e-3
    assert any(
        (P.C @ (m.J @ (s * hw)) > P.d + 1e-9).any()
        for s in np.array(list(np.ndindex(*(2,) * 7))) * 2 - 1
    )
    with pytest.raises(ValueError, match=r"NonKernelTwistLimit.R_qd must be a number in \[0"):
        NonKernelTwistLimit(R_qd=1.5)


@pytest.mark.parametrize("q", CONFIGS, ids=["generic", "home"])
def test_twist_support_equals_the_box_image(dyn, q):
    m = measure(dyn, q)
    P = TwistCapacity().constraints(m).twist
    for u in directions(20):
        expect = box_support(m.J, L.qd_max, u)
        assert lp_support_rows(P, u) == pytest.approx(expect, rel=1e-6, abs=1e-9)


def test_capacity_sets_come_as_exact_pairs(dyn):
    """Every capacity polyhedron says how many [A; −A] pairs it has, and the rows agree:
    the family's layout (pairs = half the rows) and the fallback's (counted) alike."""
    from drake_lmpc.mpc.constraints import paired_rows
    from drake_lmpc.workspace.capacity import capacity_polyhedron

    for q in (HOME_Q, np.array([0.3, 0.0, -0.4, -1.5, 0.2, 1.4, 0.1])):  # generic, aligned
        m = measure(dyn, q)
        for P in (
            TwistCapacity().constraints(m).twist,
            AccelerationCapacity().constraints(m).acceleration,
            ReachableSet(R_q=0.6).constraints(m).pose,
        ):
            assert P.pairs == paired_rows(P.C) == P.num_facets // 2 > 0
            np.testing.assert_array_equal(P.C[P.pairs :], -P.C[: P.pairs])
    lo = -L.qd_max.copy()
    lo[2] = L.qd_max[2]  # a zero-width interval: the general zonotope_hrep path
    P = capacity_polyhedron(m.J, lo, L.qd_max)
    assert P.pairs == paired_rows(P.C)


def test_twist_factor_halves_the_support(dyn):
    m = measure(dyn, Q_GENERIC)
    full = TwistCapacity().constraints(m).twist
    half = dataclasses.replace(TwistCapacity(), R_qd=0.5).constraints(m).twist
    for u in directions(10):
        assert lp_support_rows(half, u) == pytest.approx(0.5 * lp_support_rows(full, u), rel=1e-6)


def test_twist_factor_zero_is_the_origin(dyn):
    m = measure(dyn, Q_GENERIC)
    for translation_only in (False, True):
        P = TwistCapacity(R_qd=0.0, translation_only=translation_only).constraints(m).twist
        assert P.contains(np.zeros(6))
        for u in directions(5):
            assert abs(lp_support_rows(P, u)) <= 1e-9


@pytest.mark.parametrize("bad", [-0.1, 1.01, np.nan, np.inf])
def test_twist_factor_out_of_range_is_rejected(bad):
    with pytest.raises(ValueError, match=r"R_qd.*\[0\.0, 1\.0\]"):
        TwistCapacity(R_qd=bad)


@pytest.mark.parametrize("bad", ["fast", None, True])
def test_twist_factor_of_the_wrong_type_is_rejected(bad):
    with pytest.raises(ValueError, match=r"TwistCapacity.R_qd must be a number"):
        TwistCapacity(R_qd=bad)


def test_other_fields_are_validated():
    with pytest.raises(ValueError, match="limits"):
        TwistCapacity(limits=None)
    with pytest.raises(ValueError, match="translation_only"):
        TwistCapacity(translation_only="yes")
    with pytest.raises(ValueError, match="tol"):
        JerkCapacity(tol=1.0)
    with pytest.raises(ValueError, match="keep_bias"):
        AccelerationCapacity(keep_bias=1)
    with pytest.raises(ValueError, match="dynamics"):
        AccelerationCapacity(dynamics="panda")
    with pytest.raises(ValueError, match="R_q"):
        ReachableSet(R_q=1.5)
    with pytest.raises(ValueError, match="R_q"):
        ReachableSet(R_q=-0.01)


# --------------------------------------------------------------------------- translation only


def translational_samples(J, half, n):
    """q̇ in the box with J_a q̇ = 0: null-space combinations, rejected outside the box."""
    N = null_space(J[3:])
    scale = np.linalg.norm(half)
    out = []
    while len(out) < n:
        z = RNG.uniform(-scale, scale, size=(4000, N.shape[1]))
        qd = z @ N.T
        out.extend(qd[(np.abs(qd) <= half).all(axis=1)])
    return np.array(out[:n])


@pytest.mark.parametrize("q", CONFIGS, ids=["generic", "home"])
def test_translation_only_twist_contains_samples_and_matches_lp(dyn, q):
    m = measure(dyn, q)
    P = TwistCapacity(translation_only=True).constraints(m).twist
    qd = translational_samples(m.J, L.qd_max, 300)
    v = qd @ m.J.T
    np.testing.assert_allclose(v[:, 3:], 0.0, atol=1e-12)
    assert (np.max(v @ P.C.T - P.d, axis=1) <= 1e-9).all()
    # Any angular velocity is excluded; the rows pin it to zero.
    assert not P.contains(np.array([0, 0, 0, 0, 0, 1e-6]))
    for u in directions(15):
        lp = lp_support_joints(m.J, -L.qd_max, L.qd_max, u, A_eq=m.J[3:])
        assert lp_support_rows(P, u) == pytest.approx(lp, rel=1e-6, abs=1e-9)


def test_translation_only_acceleration_and_jerk_match_lp(dyn):
    m = measure(dyn, Q_GENERIC, qd=0.3 * L.qd_max)
    for src, half in (
        (AccelerationCapacity(translation_only=True), L.qdd_max),
        (JerkCapacity(translation_only=True), L.qddd_max),
    ):
        (name, P), *_ = src.constraints(m).items()
        assert name in ("acceleration", "jerk")
        for u in directions(8):
            lp = lp_support_joints(m.J, -half, half, u, A_eq=m.J[3:])
            assert lp_support_rows(P, u) == pytest.approx(lp, rel=1e-6)


def test_translation_only_is_inside_the_full_set(dyn):
    m = measure(dyn, Q_GENERIC)
    full = TwistCapacity().constraints(m).twist
    lin = TwistCapacity(translation_only=True).constraints(m).twist
    for u in directions(20):
        assert lp_support_rows(lin, u) <= lp_support_rows(full, u) + 1e-9


# --------------------------------------------------------------------------- acceleration, jerk


def test_acceleration_and_jerk_supports(dyn):
    m = measure(dyn, Q_GENERIC, qd=0.5 * L.qd_max)
    A = AccelerationCapacity().constraints(m).acceleration
    Jk = JerkCapacity().constraints(m).jerk
    for u in directions(10):
        assert lp_support_rows(A, u) == pytest.approx(box_support(m.J, L.qdd_max, u), rel=1e-6)
        assert lp_support_rows(Jk, u) == pytest.approx(box_support(m.J, L.qddd_max, u), rel=1e-6)


def test_keep_bias_shifts_the_acceleration_set_by_jdot_qdot(dyn):
    qd = np.array([0.8, -0.6, 0.5, 0.9, -1.0, 0.7, 1.2])
    m = measure(dyn, Q_GENERIC, qd)
    src = AccelerationCapacity(keep_bias=True, dynamics=dyn)
    B = dyn.snapshot(Q_GENERIC, qd).bias.copy()
    assert np.linalg.norm(B) > 0.1
    np.testing.assert_allclose(src.bias(m), B)
    assert AccelerationCapacity().bias(m) is None
    with_bias = src.constraints(m).acceleration
    assert with_bias.contains(B)
    for u in directions(10):
        expect = box_support(m.J, L.qdd_max, u) + u @ B
        assert lp_support_rows(with_bias, u) == pytest.approx(expect, rel=1e-6, abs=1e-9)
    # A private model is built when none is given, and gives the same bias.
    np.testing.assert_allclose(AccelerationCapacity(keep_bias=True).bias(m), B, atol=1e-12)


def test_keep_bias_translation_only_shifts_the_linear_part(dyn):
    qd = np.array([0.8, -0.6, 0.5, 0.9, -1.0, 0.7, 1.2])
    m = measure(dyn, Q_GENERIC, qd)
    B = dyn.snapshot(Q_GENERIC, qd).bias.copy()
    P = AccelerationCapacity(keep_bias=True, translation_only=True, dynamics=dyn)
    P = P.constraints(m).acceleration
    u = np.zeros(6)
    for i in range(3):
        u[:] = 0
        u[i] = 1
        lp = lp_support_joints(m.J, -L.qdd_max, L.qdd_max, u, A_eq=m.J[3:])
        assert lp_support_rows(P, u) == pytest.approx(lp + B[i], rel=1e-6)
    assert P.contains(np.concatenate((B[:3], np.zeros(3))))


# --------------------------------------------------------------------------- reachable set


def test_shrunk_bounds_reproduce_table_5_5():
    lo, hi = shrunk_joint_bounds(0.6)
    table_hi = [1.7384, 1.0577, 1.7384, -0.0698, 1.7384, 2.2515, 1.7384]
    table_lo = [-1.7384, -1.0577, -1.7384, -1.8431, -1.7384, -0.0175, -1.7384]
    np.testing.assert_allclose(hi, table_hi, atol=5e-5)
    np.testing.assert_allclose(lo, table_lo, atol=5e-5)
    # (5.90): joint 4's upper and joint 6's lower bound are the manufacturer's.
    assert hi[3] == L.q_max[3] and lo[5] == L.q_min[5]
    lo1, hi1 = shrunk_joint_bounds(1.0)
    np.testing.assert_array_equal(lo1, L.q_min)
    np.testing.assert_array_equal(hi1, L.q_max)
    # R_q -> 0: joint 4's scaled lower bound would pass its kept upper bound: clamped.
    lo0, hi0 = shrunk_joint_bounds(0.0)
    assert lo0[3] == hi0[3] == L.q_max[3]
    assert (lo0 <= hi0).all()


@pytest.mark.parametrize("R_q", [1.0, 0.6, 0.3, 0.0])
def test_reachable_set_contains_the_current_pose(dyn, R_q):
    src = ReachableSet(R_q=R_q)
    # Generic, home, and configurations outside the shrunk range (joints 1, 4 and 6).
    far = np.array([2.5, 1.5, -2.6, -2.9, 2.7, 3.6, -2.8])
    for q in [*CONFIGS, far, np.array([0.0, 0.0, 0.0, -0.07, 0.0, -0.0175, 0.0])]:
        P = src.constraints(measure(dyn, q)).pose
        assert P.contains(np.zeros(6), tol=1e-12), (R_q, q)


def test_reachable_interval_outside_the_range_only_allows_coming_back():
    lo, hi = shrunk_joint_bounds(0.6)
    q = np.array([2.0, -1.2, 0.0, -1.0, 0.0, 1.0, 0.0])  # joint 1 above, joint 2 below
    dlo, dhi = reachable_interval(q, lo, hi)
    assert dhi[0] == 0.0 and dlo[0] == pytest.approx(lo[0] - 2.0)
    assert dlo[1] == 0.0 and dhi[1] == pytest.approx(hi[1] + 1.2)
    inside = slice(2, 7)
    np.testing.assert_allclose(dlo[inside], (lo - q)[inside])
    np.testing.assert_allclose(dhi[inside], (hi - q)[inside])


def test_reachable_set_is_the_joint_displacement_image(dyn):
    m = measure(dyn, Q_GENERIC)
    P = ReachableSet().constraints(m).pose
    lo, hi = L.q_min - Q_GENERIC, L.q_max - Q_GENERIC
    for u in directions(10):
        assert lp_support_rows(P, u) == pytest.approx(lp_support_joints(m.J, lo, hi, u), rel=1e-6)


def test_shrinking_the_joint_range_shrinks_the_set(dyn):
    for q in CONFIGS:
        m = measure(dyn, q)
        full = ReachableSet(R_q=1.0).constraints(m).pose
        small = dataclasses.replace(ReachableSet(), R_q=0.6).constraints(m).pose
        for u in directions(20):
            h_full, h_small = lp_support_rows(full, u), lp_support_rows(small, u)
            assert h_small < h_full - 1e-6


# --------------------------------------------------------------------------- metrics


def test_normalized_joint_bound_distance_by_hand():
    q = np.array([2.8973, -0.88140, 0.0, -3.0718, 1.0, 3.7525, -2.8973 / 2])
    expect = [1.0, 0.5, 0.0, 1.0, 1.0 / 2.8973, 1.0, 0.5]
    np.testing.assert_allclose(normalized_joint_bound_distance(q), expect, rtol=1e-12)
    # joints 4 and 6 normalise by their larger-magnitude bound
    q4 = np.zeros(7)
    q4[3], q4[5] = -1.5359, 1.87625
    out = normalized_joint_bound_distance(q4)
    assert out[3] == pytest.approx(0.5) and out[5] == pytest.approx(0.5)
    assert normalized_joint_bound_distance(np.stack((q, q4))).shape == (2, 7)


def test_normalized_joint_velocity_by_hand():
    qd = np.array([2.175, -1.0875, 0.0, 0.0, 2.61, -1.305, 0.261])
    np.testing.assert_allclose(
        normalized_joint_velocity(qd), [1.0, 0.5, 0, 0, 1.0, 0.5, 0.1], rtol=1e-12
    )


def test_nonkernel_velocity_of_null_space_motion_is_zero(dyn):
    m = measure(dyn, Q_GENERIC)
    n = null_space(m.J)[:, 0]
    qd = 1.5 * n
    np.testing.assert_allclose(kernel_joint_velocity(qd, m.J), qd, atol=1e-7)
    np.testing.assert_allclose(nonkernel_normalized_joint_velocity(qd, m.J), 0.0, atol=1e-7)
    # a motion orthogonal to the kernel is all non-kernel
    r = RNG.normal(size=7)
    r -= n * (n @ r)
    np.testing.assert_allclose(
        nonkernel_normalized_joint_velocity(r, m.J), np.abs(r) / L.qd_max, atol=1e-7
    )
    # stacks: (T, 7) with (T, 6, 7)
    out = nonkernel_normalized_joint_velocity(np.stack((qd, r)), np.stack((m.J, m.J)))
    np.testing.assert_allclose(out[0], 0.0, atol=1e-7)
    np.testing.assert_allclose(out[1], np.abs(r) / L.qd_max, atol=1e-7)


def test_capacity_hrep_names_a_non_finite_bound_and_matches_the_full_computation():
    """The shared-normals fast path and zonotope_hrep give the same rows; bad bounds are
    refused by name (the fast path hands them to zonotope_hrep's checks)."""
    from drake_lmpc.workspace.capacity import capacity_hrep
    from drake_lmpc.workspace.polytopes import zonotope_hrep

    rng = np.random.default_rng(8)
    J = rng.normal(size=(6, 7))
    flat = J.copy()
    flat[5] = flat[:5].T @ rng.normal(size=5)  # rank 5: the set is flat, with equality pairs
    lo, hi = -np.arange(1.0, 8.0), np.arange(2.0, 9.0)
    for A, rows in ((J, 42), (flat, None)):
        C, d = capacity_hrep(A, lo, hi, np.ones(6))
        C0, d0 = zonotope_hrep(A, lo, hi, np.ones(6), tol=1e-6)
        assert C.shape == C0.shape and (rows is None or C.shape[0] == rows)
        key = np.lexsort(np.column_stack((C, d)).T)
        key0 = np.lexsort(np.column_stack((C0, d0)).T)
        np.testing.assert_allclose(
            np.column_stack((C, d))[key], np.column_stack((C0, d0))[key0], atol=1e-9
        )
        h = C.shape[0] // 2  # the fast path's rows are [A; −A]: two-sided in the MPC
        np.testing.assert_array_equal(C[h:], -C[:h])
    with pytest.raises(ValueError, match="hi has non-finite"):
        capacity_hrep(J, lo, np.full(7, np.inf))
    with pytest.raises(ValueError, match="lo has non-finite"):
        capacity_hrep(J, np.full(7, np.nan), hi)
