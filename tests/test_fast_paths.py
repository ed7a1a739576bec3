"""The shortcuts the 1 kHz loop takes give the same answers as the plain computations."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_lmpc import lie
from drake_lmpc.control import TSIDController
from drake_lmpc.control.nullspace import nullspace_projector
from drake_lmpc.control.systems import TSID_STATUS_FIELDS
from drake_lmpc.mpc import Horizon
from drake_lmpc.qp import DaqpQp, DrakeQp, SolverSettings
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaDynamics, damped_pinv, spd_solve


def _random_pose(rng, angle=1.0):
    xi = np.concatenate((rng.normal(size=3), angle * rng.normal(size=3) / np.sqrt(3)))
    return lie.se3_exp(xi)


def test_lazily_retracted_horizon_matches_the_retracted_poses():
    rng = np.random.default_rng(3)
    n = 6
    times = np.linspace(0.0, 0.75, n)
    origin = _random_pose(rng)
    lifted = np.cumsum(0.05 * rng.normal(size=(n, 6)), axis=0)
    lifted[0] = 0.0
    twists, acc, jerks = rng.normal(size=(n, 6)), rng.normal(size=(n, 6)), np.zeros((n - 1, 6))
    lazy = Horizon(times, None, twists, acc, jerks, origin=origin, lifted=lifted)
    eager = Horizon(times, origin @ lie.se3_exp_batch(lifted), twists, acc, jerks)
    for t in np.linspace(-0.1, 0.9, 23):
        np.testing.assert_allclose(lazy.sample_pose(t), eager.sample_pose(t), atol=1e-12)
    np.testing.assert_allclose(lazy.poses, eager.poses, atol=1e-14)
    # twists and (linear) accelerations: np.interp per component, clamped to the horizon
    for t in np.linspace(-0.1, 0.9, 23):
        for got, rows in (
            (lazy.sample_twist(t), twists),
            (lazy.sample_acceleration(t, "linear"), acc),
        ):
            want = [np.interp(t, times, rows[:, j]) for j in range(6)]
            np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(lazy.sample_pose(0.0), origin, atol=0)  # ξ_0 = 0: X0 itself
    assert lazy.sample_pose(0.0) is not origin  # the caller's array is neither shared ...
    assert origin.flags.writeable  # ... nor frozen
    with pytest.raises(AttributeError, match="immutable"):
        lazy.status = "changed"
    with pytest.raises(ValueError, match="origin and lifted"):
        Horizon(times, None, twists, acc, jerks)


def test_compiled_predicates_agree_with_numpy():
    """``all_finite`` and ``equal`` answer as ``np.isfinite(a).all()`` and
    ``np.array_equal(a, b)`` on vectors, strided views and matrices (NaN equals nothing)."""
    from drake_lmpc.arrays import all_finite, equal

    rng = np.random.default_rng(9)
    a = rng.normal(size=14)
    cases = [a, a[::2], a.reshape(2, 7), a.reshape(2, 7).T, a[:0]]
    for x in cases:
        assert all_finite(x) == bool(np.isfinite(x).all())
        assert equal(x, x.copy())
        if x.size > 1:
            assert not equal(x, x[:1])
    for bad in (np.nan, np.inf, -np.inf):
        b = a.copy()
        b[5] = bad
        assert not all_finite(b) and not all_finite(b.reshape(7, 2))
        assert equal(b, b.copy()) is np.array_equal(b, b.copy())  # NaN: False; inf: True
    c = a.copy()
    c[-1] += 1e-15 * abs(c[-1]) + 1e-300
    assert not equal(a, c) and not equal(a, a.reshape(2, 7))


def test_compiled_row_predicates_agree_with_numpy():
    """``all_zero`` is ``not a.any()`` and ``exceeds(C, y, d)`` is ``(C @ y > d).any()``,
    NaN included (a NaN row exceeds nothing)."""
    from drake_lmpc.arrays import all_zero, exceeds

    rng = np.random.default_rng(10)
    for x in (np.zeros(6), np.zeros((2, 3)), np.eye(3)[1], np.array([0.0, -0.0, 1e-300])):
        assert all_zero(x) == (not x.any())
    for _ in range(200):
        C, y = rng.normal(size=(9, 6)), rng.normal(size=6)
        d = C @ y + rng.normal(scale=0.5, size=9)
        assert exceeds(C, y, d) == bool((C @ y > d).any())
        d[:] = np.nan
        assert not exceeds(C, y, d)


def test_snapshot_terms_are_drakes_quantities_reordered():
    """The compiled terms of ``PandaDynamics.snapshot`` against Drake's calls combined
    with numpy: v = J q̇, b = C q̇ − τ_g + D q̇, and the body-twist bias (Drake's J̇q̇ in
    [linear; angular] minus ω × v on its linear part); the arrays it shares are read-only."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from drake_lmpc.lie import drake_to_thesis

    dyn = PandaDynamics()
    plant, ctx = dyn.plant, dyn.plant.CreateDefaultContext()
    rng = np.random.default_rng(12)
    for _ in range(5):
        q = HOME_Q + rng.uniform(-0.5, 0.5, 7)
        qd = rng.uniform(-1.0, 1.0, 7)
        s = dyn.snapshot(q, qd)
        plant.SetPositions(ctx, q)
        plant.SetVelocities(ctx, qd)
        ee, world = dyn.model.ee_frame, plant.world_frame()
        kv = JacobianWrtVariable.kV
        J = drake_to_thesis(plant.CalcJacobianSpatialVelocity(ctx, kv, ee, np.zeros(3), world, ee))
        v = J @ qd
        bias = drake_to_thesis(
            plant.CalcBiasSpatialAcceleration(ctx, kv, ee, np.zeros(3), world, ee).get_coeffs()
        )
        bias[:3] -= np.cross(v[3:], v[:3])
        tau_g = plant.CalcGravityGeneralizedForces(ctx)
        b = plant.CalcBiasTerm(ctx) - tau_g + dyn.damping * qd
        np.testing.assert_allclose(s.v, v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.bias, bias, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.b, b, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(s.q, q)
        np.testing.assert_array_equal(s.qd, qd)
        for name in ("q", "qd", "v", "b", "bias"):
            assert not getattr(s, name).flags.writeable, name
        qd[0] += 1.0  # the caller's array stays the caller's
        assert s.qd[0] != qd[0]


def test_ee_kinematics_shares_the_snapshots_twist():
    """``PandaDynamics.ee_kinematics`` gives (X, J, J q̇) before any snapshot, the
    snapshot's own twist at its state, and a fresh product at another q̇."""
    dyn = PandaDynamics()
    rng = np.random.default_rng(13)
    q, qd = HOME_Q + rng.uniform(-0.3, 0.3, 7), rng.uniform(-1.0, 1.0, 7)
    X, J, v = dyn.ee_kinematics(q, qd)
    np.testing.assert_allclose(v, J @ qd, rtol=1e-14, atol=1e-14)
    s = dyn.snapshot(q, qd)
    assert dyn.ee_kinematics(q.copy(), qd.copy())[2] is s.v
    qd2 = qd + 0.1
    v2 = dyn.ee_kinematics(q, qd2)[2]
    np.testing.assert_allclose(v2, s.J @ qd2, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(dyn.ee_kinematics(q, qd2)[0], s.X)


def test_is_pose_matrix_rejects_what_as_pose_rejects():
    rng = np.random.default_rng(4)
    X = _random_pose(rng)
    assert lie.is_pose_matrix(X)
    assert lie.is_pose_matrix(np.asfortranarray(X))  # Drake's GetAsMatrix4 layout
    assert lie.is_pose_matrix(RigidTransform(X).GetAsMatrix4())
    assert not lie.is_pose_matrix(X[:3])  # not 4×4: False, not an error
    bad = {
        "nan": X.copy(),
        "inf": X.copy(),
        "scaled": X.copy(),
        "reflection": X.copy(),
        "last row": X.copy(),
    }
    bad["nan"][1, 3] = np.nan
    bad["inf"][0, 1] = np.inf
    bad["scaled"][:3, :3] *= 1.01
    bad["reflection"][:3, 0] *= -1.0
    bad["last row"][3, 0] = 1e-3
    for name, M in bad.items():
        assert not lie.is_pose_matrix(M), name
        with pytest.raises(ValueError):
            lie.as_pose(M)


@pytest.mark.parametrize("angle", [1e-9, 1e-4, 0.3, 2.0, np.pi - 1e-6])
def test_scalar_exp_and_log_agree_with_the_matrix_formulas(angle):
    rng = np.random.default_rng(5)
    for _ in range(20):
        rho = rng.normal(size=3)
        axis = rng.normal(size=3)
        phi = angle * axis / np.linalg.norm(axis)
        K = lie.hat(phi)
        theta = np.linalg.norm(phi)
        # Rodrigues and the left Jacobian as matrices, in long form
        a = np.sinc(theta / np.pi)
        b = (1 - np.cos(theta)) / theta**2 if theta > 1e-5 else 0.5 - theta**2 / 24
        c = (theta - np.sin(theta)) / theta**3 if theta > 1e-3 else 1 / 6 - theta**2 / 120
        R = np.eye(3) + a * K + b * K @ K
        V = np.eye(3) + b * K + c * K @ K
        X = lie.se3_exp(np.concatenate((rho, phi)))
        np.testing.assert_allclose(X[:3, :3], R, atol=1e-12)
        np.testing.assert_allclose(X[:3, 3], V @ rho, atol=1e-12)
        np.testing.assert_allclose(lie.se3_log(X), np.concatenate((rho, phi)), atol=1e-7)


def test_spd_solve_matches_the_general_solve_and_falls_back():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(7, 7))
    M = A @ A.T + 0.1 * np.eye(7)
    B = rng.normal(size=(7, 4))
    X, info = spd_solve(M, B)
    assert info == 0
    np.testing.assert_allclose(X, np.linalg.solve(M, B), rtol=1e-10)
    S = np.diag([1.0, -2.0, 3.0])  # symmetric, not positive definite
    X, info = spd_solve(S, np.ones(3))
    assert info != 0
    np.testing.assert_allclose(S @ X, np.ones(3), atol=1e-12)
    J = rng.normal(size=(6, 7))
    np.testing.assert_allclose(damped_pinv(J, 0.0), np.linalg.pinv(J), atol=1e-10)
    stack = rng.normal(size=(3, 6, 7))  # a stack gives each slice's (the batched path)
    for Js, P in zip(stack, damped_pinv(stack, 1e-3), strict=True):
        np.testing.assert_allclose(P, damped_pinv(Js, 1e-3), atol=1e-12)
    N = nullspace_projector(J)
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-6)
    np.testing.assert_allclose(N @ N, N, atol=1e-6)


@pytest.mark.parametrize("revised", [False, True])
def test_persistent_daqp_matches_a_fresh_solver_as_the_data_change(revised):
    """One DAQP workspace across changing f, bounds, H and G (and a shape change) gives
    the solutions of an independent solver on each problem, whether the caller says when
    H and G change (revisions: a standing H, the last solve's revision, is then solved in
    its Cholesky coordinates, a new one as it is) or not (compared by value)."""
    rng = np.random.default_rng(7)
    n = 8
    daqp_qp = DaqpQp(n, SolverSettings("daqp"))
    reference = DrakeQp(n, SolverSettings("clarabel"))
    A = rng.normal(size=(n, n))
    H = A @ A.T + np.eye(n)
    G = rng.normal(size=(12, n))
    h_rev = g_rev = 0
    guess, last_rev = None, None
    for k in range(12):
        f = 3.0 * rng.normal(size=n)
        hi = 0.5 + rng.random(G.shape[0])
        lo = np.where(rng.random(G.shape[0]) < 0.3, -np.inf, -hi)
        if k == 4:  # new matrix values, same shapes
            H, h_rev = H + np.diag(rng.random(n)), h_rev + 1
            G, g_rev = G + 0.1 * rng.normal(size=G.shape), g_rev + 1
        if k == 6:  # new rows only
            G, g_rev = G + 0.1 * rng.normal(size=G.shape), g_rev + 1
        if k == 8:  # more constraints
            G, g_rev = np.vstack((G, rng.normal(size=(3, n)))), g_rev + 1
            hi = np.concatenate((hi, np.ones(3)))
            lo = np.concatenate((lo, -np.ones(3)))
        revisions = {"hessian_revision": h_rev, "rows_revision": g_rev} if revised else {}
        r = daqp_qp.solve(H, f, G, lo, hi, guess, **revisions)
        assert (daqp_qp._Ri is not None) == (revised and h_rev == last_rev)
        last_rev = h_rev
        ref = reference.solve(H, f, G, lo, hi)
        assert r.success and ref.success, (k, r.status, ref.status)
        np.testing.assert_allclose(r.x, ref.x, atol=1e-5)
        guess = r.x
    # an infeasible problem fails cleanly and the next feasible one solves again
    bad = daqp_qp.solve(H, f, G, np.full(G.shape[0], 1.0), np.full(G.shape[0], 0.5), guess)
    assert not bad.success
    r = daqp_qp.solve(H, f, G, lo, hi, guess)
    assert r.success
    np.testing.assert_allclose(r.x, reference.solve(H, f, G, lo, hi).x, atol=1e-5)


@pytest.mark.parametrize("revised", [False, True])
def test_daqp_takes_leading_identity_rows_as_simple_bounds(revised):
    """Rows of G that are the identity's, first and in order (an input box), go to DAQP
    as bounds on the variables while H is new at each solve (the ch. 3 MPC's): the
    solutions are an independent solver's, and the working set keeps G's row order (the
    next warm solve starts from it)."""
    from drake_lmpc.qp import _leading_identity_rows, leading_identity_rows

    rng = np.random.default_rng(9)
    n = 8
    daqp_qp = DaqpQp(n, SolverSettings("daqp"))
    reference = DrakeQp(n, SolverSettings("clarabel"))
    G = np.vstack((np.eye(n), rng.normal(size=(6, n))))
    assert _leading_identity_rows(G) == leading_identity_rows(G) == n
    swapped = G[[1, 0, *range(2, G.shape[0])]]
    assert _leading_identity_rows(swapped) == leading_identity_rows(swapped) == 0
    assert _leading_identity_rows(G[3:]) == leading_identity_rows(G[3:]) == 0
    guess = None
    for k in range(8):
        A = rng.normal(size=(n, n))
        H = A @ A.T + np.eye(n)
        f = 40.0 * rng.normal(size=n)  # the unconstrained optimum far outside the box
        hi = 0.3 + rng.random(G.shape[0])
        lo = -hi
        revisions = {"hessian_revision": k, "rows_revision": 0} if revised else {}
        r = daqp_qp.solve(H, f, G, lo, hi, guess, **revisions)
        assert daqp_qp._simple == n and daqp_qp._Ri is None
        ref = reference.solve(H, f, G, lo, hi)
        assert r.success and ref.success, (k, r.status, ref.status)
        np.testing.assert_allclose(r.x, ref.x, atol=1e-5)
        assert np.isclose(np.abs(r.x), hi[:n], atol=1e-7).any()  # a box row binds
        guess = r.x
    assert daqp_qp._W is not None and daqp_qp._W.shape == (G.shape[0],)


def test_daqp_solves_a_large_new_hessian_in_its_own_cholesky_coordinates():
    """A large H new at each solve (the ch. 3 MPC's, 90 variables) is factored here and
    DAQP gets the identity: the solutions are those of DAQP given H itself in a fresh
    workspace (and Clarabel's optimal value) through new H, new rows, a shape change, a
    standing H in between, an infeasible problem and an H that is not positive definite
    (both fail cleanly, the next solve succeeds)."""
    import daqp

    rng = np.random.default_rng(10)
    n = 24
    qp = DaqpQp(n, SolverSettings("daqp"))
    clarabel = DrakeQp(n, SolverSettings("clarabel"))

    def reference(H, f, G, lo, hi):
        bounds = np.minimum(hi, 1e20), np.maximum(lo, -1e20)
        sense = np.zeros(G.shape[0], dtype=np.intc)
        x, value, flag, _ = daqp.solve(H.copy(), f, G.copy(), *bounds, sense)
        assert flag == 1
        other = clarabel.solve(H, f, G, lo, hi).x  # Clarabel stops within ~1e-5 of x here
        assert value == pytest.approx(0.5 * other @ H @ other + f @ other, rel=1e-7)
        return x

    G = np.vstack((np.eye(n), np.diff(np.eye(n), axis=0), rng.normal(size=(4, n))))
    guess = None
    for k in range(14):
        A = rng.normal(size=(n, n))
        H = A @ A.T + np.eye(n)
        rev = 3 if k in (6, 7) else 10 + k  # k = 7 repeats 6's revision: a standing H
        if k == 9:  # more rows: the workspace is set up again
            G = np.vstack((G, rng.normal(size=(3, n))))
        f = 30.0 * rng.normal(size=n)
        hi = 0.3 + rng.random(G.shape[0])
        lo = np.where(rng.random(G.shape[0]) < 0.2, -np.inf, -hi)
        r = qp.solve(H, f, G, lo, hi, guess, hessian_revision=rev, rows_revision=k // 9)
        assert qp._factored == (k != 7) and (qp._Ri is not None) == (k == 7), k
        assert r.success, (k, r.status)
        np.testing.assert_allclose(r.x, reference(H, f, G, lo, hi), atol=1e-8)
        assert np.isclose(np.abs(r.x), hi[:n], atol=1e-7).any()  # a box row binds
        guess = r.x
    m = G.shape[0]
    bad = qp.solve(H, f, G, np.ones(m), np.full(m, 0.5), guess, hessian_revision=99)
    assert not bad.success
    indefinite = H - 2.0 * np.abs(np.linalg.eigvalsh(H)).max() * np.eye(n)
    bad = qp.solve(indefinite, f, G, lo, hi, guess, hessian_revision=100)
    assert not bad.success and bad.status == "nonconvex"
    nan_H = H.copy()
    nan_H[0, 0] = np.nan
    assert not qp.solve(nan_H, f, G, lo, hi, guess, hessian_revision=101).success
    r = qp.solve(H, f, G, lo, hi, guess, hessian_revision=102)
    assert r.success
    np.testing.assert_allclose(r.x, reference(H, f, G, lo, hi), atol=1e-8)


def test_a_read_only_matrix_means_nothing_to_daqp():
    """Only the revisions say that a matrix is constant: a read-only H without one is
    compared by value and solved as it is, not in Cholesky coordinates."""
    rng = np.random.default_rng(8)
    H, f, G, lo, hi = _random_qp(rng, 6, 10)
    H.setflags(write=False)
    G.setflags(write=False)
    qp = DaqpQp(6, SolverSettings("daqp"))
    r = qp.solve(H, f, G, lo, hi)
    assert r.success and qp._Ri is None
    constant = DaqpQp(6, SolverSettings("daqp"))  # the coordinates are chosen at set-up
    r1 = constant.solve(H, f, G, lo, hi, hessian_revision=1, rows_revision=1)
    assert r1.success and constant._Ri is None  # a revision not seen before: a new H
    r2 = constant.solve(H, f, G, lo, hi, hessian_revision=1, rows_revision=1)
    assert r2.success and constant._Ri is not None  # the same again: a standing one
    np.testing.assert_allclose(r2.x, r.x, atol=1e-8)
    np.testing.assert_allclose(r1.x, r.x, atol=1e-8)


def _random_qp(rng, n, m):
    A = rng.normal(size=(n, n))
    H = A @ A.T + 0.5 * np.eye(n)
    G = rng.normal(size=(m, n))
    hi = 0.2 + rng.random(m)
    lo = np.where(rng.random(m) < 0.3, -np.inf, -hi)
    pinned = rng.random(m) < 0.1  # a few equality rows
    lo[pinned] = hi[pinned] = 0.1 * rng.normal(size=pinned.sum())
    return H, 3.0 * rng.normal(size=n), G, lo, hi


def test_a_verified_working_set_gives_the_qp_solution():
    """``_verified_optimum`` accepts DAQP's own working set and returns its solution (in
    H's Cholesky coordinates or factoring H itself), and whatever working set it accepts,
    right or wrong, what it returns is the QP's solution (the KKT conditions suffice)."""
    from drake_lmpc.qp import _NO_FACTOR, _VERIFY_TOL, _cholesky_coordinates, _verified_optimum

    rng = np.random.default_rng(31)
    rejected = 0
    for trial in range(60):
        n, m = int(rng.integers(4, 10)), int(rng.integers(8, 24))
        H, f, G, lo, hi = _random_qp(rng, n, m)
        qp = DaqpQp(n, SolverSettings("daqp"))
        r = qp.solve(H, f, G, lo, hi)
        if not r.success:
            continue
        lo_c, hi_c = np.maximum(lo, -1e20), np.minimum(hi, 1e20)
        W = qp._W
        for Ri in (_NO_FACTOR, _cholesky_coordinates(H)):
            ok, u = _verified_optimum(H, Ri, f, G, lo_c, hi_c, W, _VERIFY_TOL)
            assert ok, trial
            np.testing.assert_allclose(u, r.x, atol=1e-6)
        for _ in range(4):  # other working sets: accepted only when they give the solution
            W2 = W.copy()
            i = int(rng.integers(m))
            W2[i] = 0 if W2[i] else (1 if rng.random() < 0.5 else -1)
            ok, u = _verified_optimum(H, _NO_FACTOR, f, G, lo_c, hi_c, W2, _VERIFY_TOL)
            if ok:
                np.testing.assert_allclose(u, r.x, atol=1e-6)
            else:
                rejected += 1
    assert rejected > 50  # the check does reject
    # data that is not finite is never a verified solution
    H, f, G, lo, hi = _random_qp(rng, 5, 10)
    lo_c, hi_c = np.maximum(lo, -1e20), np.minimum(hi, 1e20)
    W = np.zeros(10, dtype=np.int8)
    for bad in ("f", "G", "hi"):
        args = {"f": f.copy(), "G": G.copy(), "hi": hi_c.copy()}
        args[bad].flat[0] = np.nan
        ok, _ = _verified_optimum(H, _NO_FACTOR, args["f"], args["G"], lo_c, args["hi"], W, 1e-9)
        assert not ok, bad


def test_daqp_skips_the_solver_while_its_working_set_stays_optimal():
    """Over slowly changing QPs the persistent DAQP backend verifies its last working set
    and calls DAQP only when it no longer holds; every solution matches a fresh solve."""
    rng = np.random.default_rng(32)
    n, m = 8, 20
    H, f, G, lo, hi = _random_qp(rng, n, m)
    qp = DaqpQp(n, SolverSettings("daqp"))
    ran = []  # the solves that called DAQP (its workspace)
    solve_model = qp._solve_model

    def counted(*args):
        ran[-1] = True
        return solve_model(*args)

    qp._solve_model = counted
    guess = None
    for k in range(40):
        f = f + 0.02 * rng.normal(size=n)
        G_k = G + 0.002 * k * np.ones_like(G)
        ran.append(False)
        # the MPC's case: a constant cost (in its Cholesky coordinates), new rows each tick
        r = qp.solve(H, f, G_k, lo, hi, guess, hessian_revision=1, rows_revision=k)
        ref = DaqpQp(n, SolverSettings("daqp")).solve(H.copy(), f, G_k.copy(), lo, hi)
        assert r.success and ref.success
        np.testing.assert_allclose(r.x, ref.x, atol=1e-6)
        guess = r.x
    assert ran[0] and sum(ran) < len(ran)  # the first solve ran DAQP, some did not


def test_daqp_reports_a_constant_cost_that_is_not_convex():
    """A constant H (given a revision) without a Cholesky factor has no Cholesky
    coordinates: DAQP sees H itself and the solve fails as non-convex instead of
    returning a point."""
    H, G = np.diag([1.0, -1.0]), np.eye(2)
    r = DaqpQp(2, SolverSettings("daqp")).solve(
        H, np.zeros(2), G, -np.ones(2), np.ones(2), hessian_revision=1, rows_revision=1
    )
    assert not r.success and r.status == "nonconvex"


def test_tsid_controller_rejects_a_non_orthonormal_desired_pose():
    """A RigidTransform built from a non-orthonormal matrix (release Drake does not check)
    gives the safe torque and a rejected input, not an exception mid-simulation."""
    dyn = PandaDynamics()
    builder = DiagramBuilder()
    tsid = builder.AddSystem(TSIDController(dynamics=dyn))
    X = dyn.snapshot(HOME_Q, np.zeros(7)).X.copy()
    X[:3, :3] *= 1.05
    state = builder.AddSystem(ConstantVectorSource(np.concatenate((HOME_Q, np.zeros(7)))))
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform(X))))
    zeros = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(state.get_output_port(), tsid.GetInputPort("state"))
    builder.Connect(pose.get_output_port(), tsid.GetInputPort("desired_pose"))
    builder.Connect(zeros.get_output_port(), tsid.GetInputPort("desired_twist"))
    builder.Connect(zeros.get_output_port(), tsid.GetInputPort("desired_acceleration"))
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.0025)  # three control updates
    sub = tsid.GetMyContextFromRoot(sim.get_context())
    status = dict(zip(TSID_STATUS_FIELDS, tsid.GetOutputPort("status").Eval(sub), strict=True))
    assert status["qp_ok"] == 0.0 and status["rejected_inputs"] == 3.0
    tau = tsid.GetOutputPort("torque").Eval(sub)
    assert np.isfinite(tau).all() and (np.abs(tau) <= FRANKA_LIMITS.tau_max).all()


def test_pruning_rows_the_boxes_imply_leaves_the_plan_unchanged(monkeypatch):
    """Capacity rows implied by the Cartesian boxes are dropped before the QP; the plan
    is the one of the full constraint set, and rows are really dropped."""
    from drake_lmpc.mpc import AccelerationMPC, MpcConfig
    from drake_lmpc.mpc import base as mpc_base
    from drake_lmpc.workspace import AccelerationCapacity, JerkCapacity, TwistCapacity
    from drake_lmpc.workspace.base import Measurement

    dyn = PandaDynamics()
    q = np.array([0.3, -0.5, -0.4, -2.0, 0.5, 1.8, 0.9])
    X, J = dyn.ee_pose_and_jacobian(q)
    m = Measurement(0.0, q, np.zeros(7), X.copy(), np.zeros(6), J.copy(), np.zeros((0, 3)))
    sets = TwistCapacity(R_qd=0.3).constraints(m)
    for s in (AccelerationCapacity(), JerkCapacity()):
        sets = sets.intersect(s.constraints(m))
    config = MpcConfig(solver=SolverSettings("daqp", fallback=None))
    Xt = X @ lie.se3_exp(np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.4]))
    v = np.array([0.05, 0.0, -0.02, 0.0, 0.1, 0.0])
    pruned = AccelerationMPC(config).solve(X, v, Xt, a_prev=np.zeros(6), constraints=sets)
    boxes = AccelerationMPC(config)._box_sets()
    dropped = 0
    for name, P in sets.items():
        kept = mpc_base._prune(P, mpc_base._box_bounds(getattr(boxes, name)))
        dropped += P.num_facets - (0 if kept is None else kept.num_facets)
    assert dropped > 0, "no row was implied by the boxes"
    monkeypatch.setattr(mpc_base, "_prune", lambda sets, bounds: sets)
    monkeypatch.setattr(mpc_base, "_binding", lambda P, bounds, W: None)
    full = AccelerationMPC(config).solve(X, v, Xt, a_prev=np.zeros(6), constraints=sets)
    assert pruned.ok and full.ok
    np.testing.assert_allclose(pruned.accelerations, full.accelerations, atol=1e-7)


def test_pose_rows_out_of_reach_of_the_twist_box_are_dropped_per_step(monkeypatch):
    """The lifted pose cannot leave |ξ_k| <= τ0(|v0| + v_max)/2 + v_max(t_k − τ0): rows
    that hold on that box are left out step by step. The plan is the one of the full set,
    rows are really dropped, and a row within reach is kept and binds."""
    from drake_lmpc.mpc import AccelerationMPC, ConstraintSet, MpcConfig, Polyhedron
    from drake_lmpc.mpc import base as mpc_base

    config = MpcConfig(solver=SolverSettings("daqp", fallback=None))
    rng = np.random.default_rng(3)
    far = rng.normal(size=(40, 6))
    far /= np.linalg.norm(far, axis=1)[:, None]
    # a wall 5 cm ahead along x, in reach after the first knots; the other rows 5 m away
    C = np.vstack((far, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    d = np.concatenate((np.full(40, 5.0), [0.05]))
    sets = ConstraintSet(pose=Polyhedron(C, d))
    X = np.eye(4)
    Xt = lie.se3_exp(np.array([0.4, 0.1, 0.0, 0.0, 0.0, 0.3]))
    v = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    mpc = AccelerationMPC(config)
    W = mpc._enclosures(np.concatenate((np.zeros(6), v)))["pose"]
    t = config.knot_times[1:, None]
    tau0 = config.step_durations[0]
    assert np.all(W >= 0.5 * tau0 * (np.abs(v) + config.v_max) + config.v_max * (t - tau0))
    keep = mpc_base._binding(sets.pose, None, W)
    assert keep is not None and keep is not False and not keep[:, :40].any()
    assert not keep[0, 40] and keep[-1, 40]  # out of reach at the first knot only
    pruned = mpc.solve(X, v, Xt, a_prev=np.zeros(6), constraints=sets)
    monkeypatch.setattr(AccelerationMPC, "_enclosures", lambda self, *args: {})
    full = AccelerationMPC(config).solve(X, v, Xt, a_prev=np.zeros(6), constraints=sets)
    assert pruned.ok and full.ok
    np.testing.assert_allclose(pruned.accelerations, full.accelerations, atol=1e-7)
    xi = np.array([lie.lift(pruned.poses[k], X) for k in range(1, pruned.steps + 1)])
    assert xi[:, 0].max() == pytest.approx(0.05, abs=1e-3)  # the wall binds


def test_jerk_rows_out_of_reach_of_the_acceleration_box_are_dropped(monkeypatch):
    """Between knots τ_k apart the jerk (u_{k+1} − u_k)/τ_k cannot leave 2ā/τ_k, and the
    first step (u_0 − u_prev)/dt_0 cannot leave (ā + |u_prev|)/dt_0: a jerk polytope
    (the capacity of the home Jacobian, thousands of m/s³) binds at the first step only.
    Its later rows are dropped, the plan is the one of the full set, and every planned
    jerk lies in the enclosure."""
    from drake_lmpc.mpc import AccelerationMPC, ConstraintSet, MpcConfig
    from drake_lmpc.mpc import base as mpc_base
    from drake_lmpc.robot import HOME_Q, PandaDynamics
    from drake_lmpc.workspace import JerkCapacity, Measurement

    config = MpcConfig(solver=SolverSettings("daqp", fallback=None))
    X_home, J = PandaDynamics().ee_pose_and_jacobian(np.asarray(HOME_Q))
    m = Measurement(0.0, np.asarray(HOME_Q), np.zeros(7), X_home, np.zeros(6), J, np.zeros((0, 3)))
    sets = ConstraintSet(jerk=JerkCapacity().constraints(m).jerk)
    X = np.eye(4)
    Xt = lie.se3_exp(np.array([0.3, -0.1, 0.2, 0.2, 0.0, -0.3]))
    v = np.array([0.05, 0.0, -0.02, 0.0, 0.1, 0.0])
    a_prev = np.array([1.0, -0.5, 0.2, 0.0, 2.0, -1.0])
    dt0 = 1e-3
    mpc = AccelerationMPC(config)
    W = mpc._enclosures(np.concatenate((np.zeros(6), v)), a_prev, dt0)["jerk"]
    assert W.shape == (config.horizon_steps, 6)
    # (the acceleration box widened by the solver's feasibility tolerance)
    first = (config.a_max + np.abs(a_prev)) / dt0
    expected = np.vstack((first, 2.0 * config.a_max / config.step_durations[:-1, None]))
    assert np.all(W >= expected)
    np.testing.assert_allclose(W, expected, rtol=1e-5)
    keep = mpc_base._binding(sets.jerk, None, W)
    assert keep is not None and keep is not False
    assert keep[0].any() and not keep[1:].any()  # the later steps cost no rows
    pruned = mpc.solve(X, v, Xt, a_prev=a_prev, constraints=sets, rate_dt=dt0)
    monkeypatch.setattr(AccelerationMPC, "_enclosures", lambda self, *args: {})
    full = AccelerationMPC(config).solve(X, v, Xt, a_prev=a_prev, constraints=sets, rate_dt=dt0)
    assert pruned.ok and full.ok
    np.testing.assert_allclose(pruned.accelerations, full.accelerations, atol=1e-7)
    # every planned jerk (the first step from a_prev, then between knots) is in the enclosure
    jerks = np.vstack(((pruned.accelerations[0] - a_prev) / dt0, pruned.jerks[:-1]))
    assert np.all(np.abs(jerks) <= W + 1e-9)


def test_jerk_box_steps_the_acceleration_box_implies_cost_no_rows(monkeypatch):
    """The configuration's jerk box between knots is implied by its acceleration box
    (2ā/τ_k < j_max): those steps are left out of the cached box block, the first step
    of each re-plan stays, and the plans are those with every row."""
    from drake_lmpc.mpc import AccelerationMPC, MpcConfig

    config = MpcConfig(solver=SolverSettings("daqp", fallback=None))
    assert np.all(2.0 * config.a_max / config.step_durations[:-1, None] < config.j_max)
    rng = np.random.default_rng(5)
    cases = []
    for _ in range(5):
        Xt = lie.se3_exp(np.concatenate((0.3 * rng.normal(size=3), 0.5 * rng.normal(size=3))))
        v = np.concatenate((0.1 * rng.normal(size=3), 0.3 * rng.normal(size=3)))
        cases.append((Xt, v, rng.uniform(-1.0, 1.0, 6)))
    rows = []

    def plans():
        mpc = AccelerationMPC(config)
        out = [mpc.solve(np.eye(4), v, Xt, a_prev=a, rate_dt=1e-3) for Xt, v, a in cases]
        rows.append(mpc._qp._box_block[2].shape[0])
        return out

    pruned = plans()
    monkeypatch.setattr(AccelerationMPC, "_implied_box_steps", lambda self, name, first: None)
    full = plans()
    h = config.horizon_steps
    assert rows[1] - rows[0] == 6 * (h - 1)  # the jerk rows of the steps between knots
    for a, b in zip(pruned, full, strict=True):
        assert a.ok and b.ok
        np.testing.assert_allclose(a.accelerations, b.accelerations, atol=1e-7)


def test_intersection_stacks_what_pairwise_intersect_stacks():
    from drake_lmpc.mpc import ConstraintSet, Polyhedron
    from drake_lmpc.mpc.constraints import intersection

    rng = np.random.default_rng(12)

    def poly(n, m=4):
        return Polyhedron(rng.normal(size=(m, n)), rng.random(m) + 0.1)

    steps = tuple(poly(6) for _ in range(5))
    sets = [
        ConstraintSet(twist=poly(6), pose=poly(6)),
        ConstraintSet(twist=poly(6), acceleration=poly(6)),
        ConstraintSet(jerk=steps, twist=poly(6)),
        ConstraintSet(jerk=poly(6)),
    ]
    pairwise = ConstraintSet()
    for c in sets:
        pairwise = pairwise.intersect(c)
    stacked = intersection(sets)
    for name, P in pairwise.items():
        Q = getattr(stacked, name)
        for a, b in zip(P if isinstance(P, tuple) else (P,), Q if isinstance(Q, tuple) else (Q,)):
            # the same rows (the order within a variable does not matter)
            rows_a = np.column_stack((a.C, a.d))
            rows_b = np.column_stack((b.C, b.d))
            np.testing.assert_allclose(np.sort(rows_a, axis=0), np.sort(rows_b, axis=0))
    assert stacked.velocity is None and intersection([]) == ConstraintSet()


def test_constraint_sets_of_checked_parts_equal_validated_ones():
    """``ConstraintSet._of_valid`` (the sources' and intersection's constructor) builds
    the set the validating constructor does: the same fields, in field order."""
    from drake_lmpc.mpc import ConstraintSet, Polyhedron

    P = Polyhedron.box(-np.ones(6), np.ones(6))
    steps = (P, P)
    for kw in ({}, {"twist": P}, {"jerk": P, "pose": steps}):
        fast, checked = ConstraintSet._of_valid(**kw), ConstraintSet(**kw)
        assert fast == checked and hash(fast) == hash(checked)
        assert list(vars(fast)) == list(vars(checked))
        assert fast.items() == checked.items()


def test_compiled_intersect_stacks_rows_in_the_pair_order():
    """``Polyhedron.intersect`` of contiguous parts (the compiled pass) gives the rows of
    the numpy path (non-contiguous parts): pairs of every part, negations, the rest."""
    from drake_lmpc.mpc import Polyhedron

    rng = np.random.default_rng(14)

    def part(p, extra):
        A = rng.normal(size=(p, 3))
        C = np.vstack((A, -A, rng.normal(size=(extra, 3))))
        return Polyhedron(C, rng.random(2 * p + extra) + 0.1, p)

    parts = [part(2, 1), part(0, 3), part(3, 0), part(1, 2)]
    fast = parts[0].intersect(*parts[1:])
    # the same sets as strided views: the numpy path
    views = [Polyhedron._of_valid(np.asfortranarray(P.C), P.d, P.pairs) for P in parts]
    assert not views[0].C.flags.c_contiguous
    slow = views[0].intersect(*views[1:])
    assert fast.pairs == slow.pairs == 6
    np.testing.assert_array_equal(fast.C, slow.C)
    np.testing.assert_array_equal(fast.d, slow.d)
    np.testing.assert_array_equal(fast.C[6:12], -fast.C[:6])


def test_polyhedron_pairs_are_checked_and_kept_by_intersect_and_select():
    from drake_lmpc.mpc import Polyhedron
    from drake_lmpc.mpc.constraints import paired_rows

    A = np.array([[1.0, 2.0], [0.0, 1.0]])
    S = Polyhedron.slab(A, [-1.0, -np.inf], [2.0, 3.0])
    assert S.pairs == 2 and paired_rows(S.C) == 2
    np.testing.assert_array_equal(S.d, [2.0, 3.0, 1.0, np.inf])
    with pytest.raises(ValueError, match=r"Polyhedron.pairs must be an integer in \[0, 2\]"):
        Polyhedron(S.C, S.d, 3)
    with pytest.raises(ValueError, match="exactly the negations"):
        Polyhedron(np.eye(2).repeat(2, axis=0), np.ones(4), 1)
    with pytest.raises(ValueError, match="lower <= upper"):
        Polyhedron.slab(A, [1.0, 0.0], [0.0, 1.0])
    box = Polyhedron.box([-1.0, -2.0], [1.0, 0.5])
    plain = Polyhedron([[1.0, 1.0]], [1.0])
    both = box.intersect(plain, S)
    assert both.pairs == box.pairs + S.pairs
    np.testing.assert_array_equal(both.C[both.pairs : 2 * both.pairs], -both.C[: both.pairs])
    # the same rows as the plain stack, in another order
    stack = np.column_stack(
        (np.vstack((box.C, plain.C, S.C)), np.concatenate((box.d, plain.d, S.d)))
    )
    mine = np.column_stack((both.C, both.d))
    assert sorted(map(tuple, stack)) == sorted(map(tuple, mine))
    keep = np.zeros(both.num_facets, dtype=bool)
    keep[0] = True  # one row of the first pair: its partner comes along
    keep[-1] = True  # the last one-sided row
    sel = both.select(keep)
    assert sel.pairs == 1 and sel.num_facets == 3
    np.testing.assert_array_equal(sel.C[1], -sel.C[0])


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_two_sided_rows_give_the_plan_of_the_one_sided_ones(solver):
    """A capacity set sent as pairs (one row, two bounds) and the same rows one-sided
    (pairs = 0) give the same plan, and the pairs really halve the rows."""
    from drake_lmpc.mpc import AccelerationMPC, ConstraintSet, MpcConfig, Polyhedron
    from drake_lmpc.workspace import AccelerationCapacity, ReachableSet, TwistCapacity
    from drake_lmpc.workspace.base import Measurement

    dyn = PandaDynamics()
    q = np.array([0.3, -0.5, -0.4, -2.0, 0.5, 1.8, 0.9])
    X, J = dyn.ee_pose_and_jacobian(q)
    m = Measurement(0.0, q, np.zeros(7), X.copy(), np.zeros(6), J.copy(), np.zeros((0, 3)))
    sets = TwistCapacity(R_qd=0.2).constraints(m)
    for s in (AccelerationCapacity(), ReachableSet(R_q=0.6)):
        sets = sets.intersect(s.constraints(m))
    assert all(P.pairs for _, P in sets.items())
    flat = ConstraintSet(**{n: Polyhedron(P.C, P.d) for n, P in sets.items()})
    config = MpcConfig(solver=SolverSettings(solver, fallback=None))
    Xt = X @ lie.se3_exp(np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.4]))
    v = np.array([0.05, 0.0, -0.02, 0.0, 0.1, 0.0])
    mpc = AccelerationMPC(config)
    paired = mpc.solve(X, v, Xt, a_prev=np.zeros(6), constraints=sets)
    one_sided = AccelerationMPC(config).solve(X, v, Xt, a_prev=np.zeros(6), constraints=flat)
    assert paired.ok and one_sided.ok
    atol = 1e-7 if solver == "daqp" else 2e-3
    np.testing.assert_allclose(paired.accelerations, one_sided.accelerations, atol=atol)
    G, lo, hi, _ = mpc._qp.constraints([("twist", sets.twist)], np.concatenate((np.zeros(6), v)))
    assert G.shape[0] == 5 * sets.twist.pairs and np.isfinite(lo).all()


def test_compiled_rows_match_the_rows_mapped_one_by_one():
    """``CondensedQp.rows`` with a keep mask (one compiled call) gives, row for row, the
    two-sided rows of the polyhedron mapped step by step: pairs first, open sides and
    unkept rows left out, unit norms, bounds moved by the free response."""
    from drake_lmpc.mpc import AccelerationMPC, MpcConfig, Polyhedron
    from drake_lmpc.mpc.condensed import _two_sided

    rng = np.random.default_rng(7)
    A = rng.normal(size=(4, 6))
    C = np.vstack((A, -A, rng.normal(size=(3, 6))))
    d = rng.uniform(0.1, 1.0, 11)
    d[5] = np.inf  # the pair of row 1 is open below
    d[9] = np.inf  # a one-sided row without a bound
    P = Polyhedron(C, d, pairs=4)
    mpc = AccelerationMPC(MpcConfig())
    qp = mpc._qp
    qp.set_dynamics(mpc._A, mpc._B)  # the MPC's double integrators over its intervals
    x0 = rng.normal(size=qp.nx)
    M = qp._maps("twist", False, 0.0)
    c = qp._offsets("twist", x0, None, 0.0)
    n_steps = M.shape[0]
    keep = rng.random((n_steps, 11)) < 0.6
    G, lo, hi, scale = qp.rows("twist", P, x0, keep=keep)
    rows, lows, highs = [], [], []
    Ats, low, up, live = _two_sided(P)
    pair_keep = np.concatenate((keep[:, :4] | keep[:, 4:8], keep[:, 8:]), axis=1)
    for k in range(n_steps):
        for r in np.flatnonzero(pair_keep[k] & live):
            g = Ats[r] @ M[k]
            rows.append(g / np.linalg.norm(g))
            lows.append((low[r] - Ats[r] @ c[k]) / np.linalg.norm(g))
            highs.append((up[r] - Ats[r] @ c[k]) / np.linalg.norm(g))
    np.testing.assert_allclose(G, np.array(rows), atol=1e-14)
    np.testing.assert_allclose(lo, lows, atol=1e-13)
    np.testing.assert_allclose(hi, highs, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0, atol=1e-14)
    assert np.isneginf(lo).sum() == np.isneginf(lows).sum() > 0
    # one mask for every step is the same as that mask repeated
    G1, lo1, hi1, _ = qp.rows("twist", P, x0, keep=keep[0])
    Gr, lor, hir, _ = qp.rows("twist", P, x0, keep=np.tile(keep[0], (n_steps, 1)))
    np.testing.assert_array_equal(G1, Gr)
    np.testing.assert_array_equal(lo1, lor)
    np.testing.assert_array_equal(hi1, hir)


@pytest.mark.parametrize("posture_in_nullspace", [True, False])
@pytest.mark.parametrize("posture_in_acceleration", [True, False])
def test_compiled_tsid_qp_matches_its_numpy_twin(posture_in_nullspace, posture_in_acceleration):
    """``TsidSolver.qp`` (one compiled call) against ``tsid_qp`` (the module docstring's
    QP in numpy products), at random states, with and without the shrunk joint ranges."""
    from drake_lmpc.control import TsidConfig, TsidSolver
    from drake_lmpc.control.tsid import tsid_qp
    from drake_lmpc.robot import shrunk_joint_bounds

    dyn = PandaDynamics()
    config = TsidConfig(posture_in_nullspace=posture_in_nullspace,
                        posture_in_acceleration=posture_in_acceleration)
    tsid = TsidSolver(config)
    lim = FRANKA_LIMITS
    rng = np.random.default_rng(17)
    for R_q, R_qd in [(1.0, 1.0), (0.6, 0.5), (0.3, 1.0)]:
        q_lo, q_hi = shrunk_joint_bounds(R_q)
        mid, half = 0.5 * (q_lo + q_hi), 0.5 * (q_hi - q_lo)
        q = rng.uniform(mid - 0.9 * half, mid + 0.9 * half)  # inside the shrunk range
        qd = rng.uniform(-0.8, 0.8, 7) * lim.qd_max
        s = dyn.snapshot(q, qd)
        vdot_star = rng.normal(size=6)
        tau_prev = rng.uniform(-0.5, 0.5, 7) * lim.tau_max
        got = tsid.qp(s, vdot_star, tau_prev, R_q, R_qd)
        want = tsid_qp(s, vdot_star, tau_prev, config, R_q, R_qd)
        for name, a, b in zip("H f G lo hi".split(), got, want, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=name)
        # and the twin is the docstring's QP: the torque box and q̈(τ) = M⁻¹(τ − b)
        H, f, G, lo, hi = want
        np.testing.assert_allclose(G, np.vstack((np.eye(7), np.linalg.inv(s.M))), rtol=1e-12)
        step = lim.taud_max * config.control_period
        np.testing.assert_array_equal(lo[:7], np.maximum(-lim.tau_max, tau_prev - step))
        np.testing.assert_array_equal(hi[:7], np.minimum(lim.tau_max, tau_prev + step))
        np.testing.assert_allclose(H, H.T, atol=1e-12)
        assert np.linalg.eigvalsh(H).min() > 0


def test_compiled_joint_acceleration_bounds_match_their_numpy_twin():
    """``_acceleration_bounds`` (compiled, in the QP) against ``acceleration_bounds``
    (numpy), at states inside and outside the (shrunk) position and velocity limits."""
    from drake_lmpc.control.tsid import _acceleration_bounds, acceleration_bounds, rate_jerk
    from drake_lmpc.robot import shrunk_joint_bounds

    dyn = PandaDynamics()
    lim, dq = FRANKA_LIMITS, 0.02
    rng = np.random.default_rng(23)
    for k in range(60):
        R_q, R_qd = [(1.0, 1.0), (0.6, 0.5), (0.2, 1.0), (1.0, 0.1)][k % 4]
        q = rng.uniform(lim.q_min - 0.05, lim.q_max + 0.05)
        qd = rng.uniform(-1.3, 1.3, 7) * lim.qd_max
        M = dyn.snapshot(np.clip(q, lim.q_min, lim.q_max), qd).M
        jerk = rate_jerk(M, lim.taud_max)
        q_lo, q_hi = shrunk_joint_bounds(R_q)
        shrink = R_q < 1 or R_qd < 1
        lo, hi = _acceleration_bounds(
            q, qd, lim.q_min, lim.q_max, lim.qd_max, lim.qdd_max, dq, jerk, shrink, q_lo,
            q_hi, R_qd,
        )  # fmt: skip
        lo_ref, hi_ref = acceleration_bounds(q, qd, lim, dq, jerk, shrink, q_lo, q_hi, R_qd)
        np.testing.assert_allclose(lo, lo_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hi, hi_ref, rtol=1e-12, atol=1e-12)
        assert np.all(lo <= hi)


def test_binding_rows_are_the_rows_of_the_binding_mask():
    """``CondensedQp.binding_rows`` (mask and rows in one compiled call) gives the rows of
    ``rows(keep=_binding(...))``: with a box, with an enclosure per step, with both, and
    none when nothing can bind."""
    from drake_lmpc.mpc import AccelerationMPC, MpcConfig, Polyhedron
    from drake_lmpc.mpc import base as mpc_base

    rng = np.random.default_rng(8)
    A = rng.normal(size=(5, 6))
    P = Polyhedron(np.vstack((A, -A)), rng.uniform(0.05, 2.0, 10), pairs=5)
    mpc = AccelerationMPC(MpcConfig())
    qp = mpc._qp
    qp.set_dynamics(mpc._A, mpc._B)
    x0 = rng.normal(size=qp.nx)
    u = rng.uniform(0.1, 1.0, 6)
    box = (u, -u, True)
    W = rng.uniform(0.0, 0.5, (qp.h, 6))
    for bounds, enclosure in [(box, None), (None, W), (box, W), ((10 * u, -10 * u, True), None)]:
        keep = mpc_base._binding(P, bounds, enclosure)
        got = qp.binding_rows("twist", P, x0, None, None, bounds, enclosure)
        if keep is False:
            assert got[0].shape[0] == 0
            continue
        want = qp.rows("twist", P, x0, keep=keep if keep is not None else np.ones(10, bool))
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    assert qp.binding_rows("twist", P, x0, None, None, (u * 1e-3, -u * 1e-3, True), None)[
        0
    ].shape == (0, qp.h * qp.nu)
    with pytest.raises(ValueError, match="enclosure must be"):
        qp.binding_rows("twist", P, x0, None, None, None, W[:2])


def test_integral_cost_reuses_its_matrices_only_for_the_same_weights():
    """``CondensedQp.integral_cost``: f = F_x x0 − F_t x_t (the compiled term against the
    numpy products); H is kept for the very same weight arrays and for equal copies of
    them, and rebuilt for other values or new dynamics."""
    from drake_lmpc.mpc import AccelerationMPC, MpcConfig

    mpc = AccelerationMPC(MpcConfig())
    qp = mpc._qp
    qp.set_dynamics(mpc._A, mpc._B)
    stage, terminal, R = mpc._weight_vectors()
    rng = np.random.default_rng(14)
    x0, Xt = rng.normal(size=qp.nx), rng.normal(size=(qp.h, qp.nx))
    H, f = qp.integral_cost(x0, Xt, stage, terminal, R, mpc._substep)
    F_x, F_t = qp._integral
    np.testing.assert_allclose(f, F_x @ x0 - F_t @ Xt.reshape(-1), rtol=1e-12, atol=1e-12)
    assert qp.integral_cost(x0, Xt, stage, terminal, R, mpc._substep)[0] is H
    assert qp.integral_cost(x0, Xt, stage.copy(), terminal, R, mpc._substep)[0] is H
    H2, _ = qp.integral_cost(x0, Xt, 2.0 * stage, terminal, R, mpc._substep)
    assert H2 is not H and not np.allclose(H2, H)
    H3, _ = qp.integral_cost(x0, Xt, stage, terminal, R, mpc._substep)
    np.testing.assert_array_equal(H3, H)
    A2 = (
        [2.0 * np.asarray(a) for a in mpc._A] if isinstance(mpc._A, (list, tuple)) else 2.0 * mpc._A
    )
    qp.set_dynamics(A2, mpc._B)  # new dynamics: a new H for the same arrays
    assert qp.integral_cost(x0, Xt, stage, terminal, R, mpc._substep)[0] is not H3


@pytest.mark.parametrize("solver, shifts", [("daqp", 0), ("osqp", 1)])
def test_shifted_warm_start_only_for_backends_that_use_its_values(solver, shifts, monkeypatch):
    """DAQP warm-starts from its working set: the second solve does not shift the previous
    plan for it (one product less a tick), while OSQP gets the shifted plan."""
    from drake_lmpc.mpc import AccelerationMPC, MpcConfig, SolverSettings
    from drake_lmpc.mpc import base as mpc_base

    X_t = lie.se3_exp(np.array([0.1, -0.05, 0.08, 0.2, -0.1, 0.15]))
    calls = []
    original = mpc_base.CondensedMpc._warm_start

    def counted(self, elapsed):
        if self._U_prev is not None:  # a shift to compute
            calls.append(elapsed)
        return original(self, elapsed)

    monkeypatch.setattr(mpc_base.CondensedMpc, "_warm_start", counted)
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver=solver, fallback=None)))
    first = mpc.solve(np.eye(4), np.zeros(6), X_t)
    second = mpc.solve(np.eye(4), first.sample_twist(1e-3), X_t, elapsed=1e-3)
    assert first.ok and second.ok and len(calls) == shifts


def test_box_rows_are_the_rows_of_each_box_stacked():
    """``CondensedQp.box_rows`` (one cached matrix, bounds moved by K·(x0, u_prev)) gives
    the rows of ``rows()`` for each box in turn: state, input and rate boxes, with and
    without the first rate step, an open bound left out; nothing for no boxes."""
    from drake_lmpc.mpc import AccelerationMPC, ConstraintSet, MpcConfig, Polyhedron

    mpc = AccelerationMPC(MpcConfig())
    qp = mpc._qp
    qp.set_dynamics(mpc._A, mpc._B)
    rng = np.random.default_rng(12)
    upper = rng.uniform(0.5, 2.0, 6)
    upper[2] = np.inf  # open on one side: that pair keeps its other bound
    boxes = ConstraintSet(
        pose=Polyhedron.box(-rng.uniform(0.5, 2.0, 6), upper),
        twist=Polyhedron.symmetric_box(rng.uniform(0.5, 2.0, 6)),
        acceleration=Polyhedron.symmetric_box(rng.uniform(1.0, 5.0, 6)),
        jerk=Polyhedron.symmetric_box(rng.uniform(10.0, 50.0, 6)),
    )
    for u_prev, dt in [(None, None), (rng.normal(size=6), 1e-3), (rng.normal(size=6), None)]:
        for _ in range(3):
            x0 = rng.normal(size=qp.nx)
            got = qp.box_rows(boxes, x0, u_prev, dt)
            want = qp.stack([qp.rows(n, P, x0, u_prev, dt) for n, P in boxes.items()])
            for a, b in zip(got, want, strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
            # the open pair keeps its lower bound and an infinite upper one, at each step
            assert np.isinf(got[1]).sum() == 0 and np.isposinf(got[2]).sum() == qp.h
    G, lo, hi, scale = qp.box_rows(ConstraintSet(), np.zeros(qp.nx))
    assert G.shape == (0, qp.h * qp.nu) and lo.shape == hi.shape == scale.shape == (0,)


def test_compiled_3_52_bound_matches_its_numpy_twin():
    from drake_lmpc.workspace.human import modulated_velocity_bound, velocity_bound_3_52

    rng = np.random.default_rng(41)
    d = np.concatenate((rng.uniform(-0.5, 2.5, 400), [0.2, 1.0, np.nan, np.inf]))
    V_m = rng.uniform(0.0, 0.05, (d.size, 6))
    V_M = rng.uniform(0.1, 1.5, (d.size, 6))
    got = modulated_velocity_bound(d[:, None], 0.2, 1.0, V_m, V_M)
    want = velocity_bound_3_52(d[:, None], 0.2, 1.0, V_m, V_M)
    np.testing.assert_array_equal(got, want)  # the same arithmetic, NaN where d is NaN
    assert np.isnan(got[-2]).all() and (got[-1] == V_M[-1]).all()


@pytest.mark.parametrize("box", [0, 1, 2])
@pytest.mark.parametrize("steps", [0, 4])
def test_compiled_binding_mask_matches_its_numpy_twin(box, steps):
    from drake_lmpc.mpc.condensed import _binding_mask, binding_mask

    rng = np.random.default_rng(43 + 3 * box + steps)
    for _ in range(20):
        m, n = int(rng.integers(3, 30)), int(rng.integers(2, 8))
        C = rng.normal(size=(m, n)) * (rng.random((m, n)) < 0.7)  # some zero coefficients
        d = rng.uniform(-0.5, 3.0, m)
        d[rng.random(m) < 0.1] = np.inf  # rows without a finite bound
        u = rng.uniform(0.1, 1.0, n)
        lo = -u if box == 1 else -rng.uniform(0.1, 1.0, n)
        if box == 2:
            u[0], lo[-1] = np.inf, -np.inf  # an open side, met by zero coefficients too
        W = rng.uniform(0.0, 1.0, (steps, n))
        keep, count = _binding_mask(C, d, u, lo, box, W)
        keep_np, count_np = binding_mask(C, d, u, lo, box, W)
        np.testing.assert_array_equal(keep, keep_np)
        assert count == count_np


def test_compiled_linear_algebra_matches_numpy():
    from drake_lmpc.linalg import cholesky, gram, lower_inverse, spd_inverse
    from drake_lmpc.workspace.polytopes import _determinant

    rng = np.random.default_rng(47)
    for n in (1, 3, 7, 12):
        A = rng.normal(size=(n, n + 2))
        S = A @ A.T + 0.1 * np.eye(n)
        np.testing.assert_allclose(gram(A), A @ A.T, rtol=1e-12, atol=1e-12)
        ok, L = cholesky(S)
        assert ok
        np.testing.assert_allclose(L, np.linalg.cholesky(S), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(lower_inverse(L), np.linalg.inv(L), rtol=1e-9, atol=1e-10)
        ok, Si = spd_inverse(S)
        assert ok
        np.testing.assert_allclose(Si, np.linalg.inv(S), rtol=1e-8, atol=1e-10)
        M = rng.normal(size=(n, n))
        assert _determinant(M.copy()) == pytest.approx(np.linalg.det(M), rel=1e-9, abs=1e-12)
    not_pd = np.diag([1.0, -1.0, 2.0])
    assert not cholesky(not_pd)[0] and not spd_inverse(not_pd)[0]


def test_compiled_mpc_row_kernels_match_their_numpy_twins():
    """``_tightened``, ``_violation``, ``_moved_bounds`` and ``_linear_term`` against
    ``tightened``, ``constraint_violation``, ``moved_bounds`` and ``linear_term``."""
    from drake_lmpc.mpc.base import _tightened, _violation, constraint_violation, tightened
    from drake_lmpc.mpc.condensed import _linear_term, _moved_bounds, linear_term, moved_bounds

    rng = np.random.default_rng(53)
    for _ in range(30):
        m, n = int(rng.integers(1, 40)), int(rng.integers(2, 10))
        hi = rng.uniform(-0.2, 1.0, m)
        lo = hi - rng.uniform(0.0, 1.0, m)  # some pairs closer than the margin
        lo[rng.random(m) < 0.2] = -np.inf
        hi[rng.random(m) < 0.2] = np.inf
        margin = 0.05
        for a, b in zip(_tightened(lo, hi, margin), tightened(lo, hi, margin), strict=True):
            np.testing.assert_array_equal(a, b)
        G, U = rng.normal(size=(m, n)), rng.normal(size=n)
        scale = rng.uniform(0.5, 3.0, m)
        scale[rng.random(m) < 0.1] = 0.0
        assert _violation(G, U, lo, hi, scale) == pytest.approx(
            constraint_violation(G, U, lo, hi, scale), rel=1e-12, abs=1e-12
        )
        x0, u = rng.normal(size=n), rng.normal(size=3)
        K = rng.normal(size=(m, n + 3))
        np.testing.assert_allclose(
            _moved_bounds(K, x0, u, lo, hi), moved_bounds(K, x0, u, lo, hi), rtol=1e-12
        )
        F_x, F_t, t = rng.normal(size=(m, n)), rng.normal(size=(m, 2 * n)), rng.normal(size=2 * n)
        np.testing.assert_allclose(
            _linear_term(F_x, F_t, x0, t), linear_term(F_x, F_t, x0, t), rtol=1e-10, atol=1e-12
        )
    assert constraint_violation(np.zeros((0, 2)), np.zeros(2), [], [], []) == -np.inf


def test_compiled_mapped_rows_match_their_numpy_twin():
    from drake_lmpc.mpc.condensed import _mapped_rows, mapped_rows

    rng = np.random.default_rng(61)
    for trial in range(20):
        p, extra, dim, width = int(rng.integers(0, 5)), int(rng.integers(0, 5)), 6, 30
        A = rng.normal(size=(p, dim))
        C = np.vstack((A, -A, rng.normal(size=(extra, dim))))
        if C.shape[0] == 0:
            continue
        d = rng.uniform(0.1, 1.0, C.shape[0])
        d[rng.random(C.shape[0]) < 0.2] = np.inf  # open sides, rows without a bound
        n_steps = int(rng.integers(1, 6))
        M, c = rng.normal(size=(n_steps, dim, width)), rng.normal(size=(n_steps, dim))
        if trial % 3 == 0:
            M[0, :, :] = 0.0  # rows mapped to zero keep a unit scale
        keep = rng.random((1 if trial % 2 else n_steps, C.shape[0])) < 0.7
        got, want = _mapped_rows(C, d, p, M, c, keep), mapped_rows(C, d, p, M, c, keep)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_compiled_formula_kernels_match_numpy():
    """The one-formula kernels against the formula in numpy: the SO(3) coefficients
    (series below their switch, closed forms above), the MPC's pose and jerk enclosures
    and the analyzer's (3.52) box at the nearest human."""
    from drake_lmpc.lie import _c_theta, _so3_coeffs, _so3_jr_inv_coeff
    from drake_lmpc.mpc.acceleration import _jerk_enclosure, _pose_enclosure
    from drake_lmpc.workspace.human import _modulated_box, velocity_bound_3_52

    thetas = np.concatenate((np.geomspace(1e-7, 1e-2, 30), np.linspace(0.02, np.pi - 1e-3, 60)))
    for theta in thetas:
        series = theta < 1e-3  # cancellation in the closed forms: compare with the series
        a, b = _so3_coeffs(theta)
        assert a == pytest.approx(np.sin(theta) / theta, rel=1e-12)
        b_ref = 0.5 - theta**2 / 24 if series else (1 - np.cos(theta)) / theta**2
        assert b == pytest.approx(b_ref, rel=1e-8)
        c_ref = 1 / 6 - theta**2 / 120 if series else (theta - np.sin(theta)) / theta**3
        assert _c_theta(theta) == pytest.approx(c_ref, rel=1e-8)
        j_ref = (1 / 12 + theta**2 / 720 if series
                 else 1 / theta**2 - (1 + np.cos(theta)) / (2 * theta * np.sin(theta)))  # fmt: skip
        assert _so3_jr_inv_coeff(theta) == pytest.approx(j_ref, rel=1e-7)
    rng = np.random.default_rng(89)
    reach, x0 = rng.uniform(0, 1, (5, 6)), rng.normal(size=12)
    np.testing.assert_allclose(_pose_enclosure(reach, 0.025, x0), reach + 0.025 * np.abs(x0[6:]))
    stacked, abar, u_prev = rng.uniform(0, 1, (5, 6)), rng.uniform(0, 2, 6), rng.normal(size=6)
    W = _jerk_enclosure(stacked, abar, u_prev, 0.05)
    np.testing.assert_allclose(W[0], (abar + np.abs(u_prev)) / 0.05)
    np.testing.assert_array_equal(W[1:], stacked[1:])
    V_m, V_M = rng.uniform(0, 0.05, 6), rng.uniform(0.1, 1, 6)
    for humans in (rng.normal(size=(3, 3)), np.full((1, 3), np.inf), np.zeros((0, 3))):
        X = np.eye(4)
        X[:3, 3] = rng.normal(size=3)
        d, box = _modulated_box(X, humans, 0.2, 1.0, V_m, V_M)
        d_ref = np.min(np.linalg.norm(humans - X[:3, 3], axis=1)) if len(humans) else np.inf
        assert d == d_ref
        b = velocity_bound_3_52(d, 0.2, 1.0, V_m, V_M)
        np.testing.assert_array_equal(box, np.concatenate((b, b)))


def test_compiled_knots_match_their_numpy_twin():
    from drake_lmpc.mpc.acceleration import _knots, knots

    rng = np.random.default_rng(101)
    for h, nx, nu in ((5, 12, 6), (1, 12, 6), (8, 4, 2)):
        A_hat, B_hat = rng.normal(size=(h * nx, h * nu)), rng.normal(size=(h * nx, nx))
        x0, U, tau = rng.normal(size=nx), rng.normal(size=h * nu), rng.uniform(0.01, 0.2, h)
        np.testing.assert_allclose(
            _knots(A_hat, B_hat, x0, U, tau), knots(A_hat, B_hat, x0, U, tau), rtol=1e-12,
            atol=1e-12,
        )  # fmt: skip
