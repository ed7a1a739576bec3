"""Each compiled kernel of the control path against its readable numpy twin beside it.

On random inputs and on the edge cases the kernel handles (θ = 0 and θ → π, non-finite
data, infinite bounds, empty parts), the twin and the kernel give the same answer within
a few ulps, or within the cancellation the kernel's closed form has where it says so.
"""

import math

import numpy as np
import pytest

from drake_lmpc import lie, qp, robot
from drake_lmpc.mpc import acceleration, condensed, constraints, horizon, velocity

RNG_SEED = 20240611


def _rotation_vectors(rng, count):
    """Rotation vectors at every scale: zero, tiny (series branches), moderate, near π."""
    angles = np.concatenate(
        ([0.0, 1e-12, 1e-8, 1e-4, 9.99e-4, 1.001e-3, 0.05, 0.1], rng.uniform(0.0, np.pi, count),
         [np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9])
    )  # fmt: skip
    axes = rng.normal(size=(angles.size, 3))
    return axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]


def _twists(rng, count=40):
    phis = _rotation_vectors(rng, count)
    return np.hstack((rng.normal(size=phis.shape), phis))


# ------------------------------------------------------------------ lie: coefficients


def test_so3_coefficients_match_their_series_and_half_angle_twins():
    """a, b, c and the J_r⁻¹ coefficient at θ from 0 to π (and to 1.2π, where
    ``se3_log_near`` evaluates the J_r⁻¹ one): to round-off on the series branch and well
    away from the switch; above it (θ ≈ 1e-3 .. 0.5) the kernels' closed forms lose
    about eps/θ² to cancellation, which their products with φ^² (of size θ²) do not see."""
    thetas = np.concatenate(
        ([0.0], np.geomspace(1e-12, 1e-3 * (1 - 1e-9), 25), np.geomspace(1e-3, 0.1, 25),
         np.linspace(0.1, np.pi, 40), np.linspace(np.pi, 1.2 * np.pi, 8)[1:])
    )  # fmt: skip
    a_np, b_np = lie._so3_coeffs_np(thetas)
    twins = {
        "a": (np.array([lie._so3_coeffs(t)[0] for t in thetas]), a_np),
        "b": (np.array([lie._so3_coeffs(t)[1] for t in thetas]), b_np),
        "c": (np.array([lie._c_theta(t) for t in thetas]), lie._c_theta_np(thetas)),
        "jr": (
            np.array([lie._so3_jr_inv_coeff(t) for t in thetas]),
            lie._so3_jr_inv_coeff_np(thetas),
        ),
    }
    clean = (thetas < 1e-3) | (thetas >= 0.5)
    for name, (kernel, twin) in twins.items():
        # a, b, c: only θ <= π is asked of them here (the J_r⁻¹ coefficient: up to 1.2π)
        upto = thetas <= (np.inf if name == "jr" else np.pi)
        kernel, twin, ok, th = kernel[upto], twin[upto], clean[upto], thetas[upto]
        np.testing.assert_allclose(kernel[ok], twin[ok], rtol=2e-14, atol=0, err_msg=name)
        np.testing.assert_allclose(kernel, twin, rtol=5e-9, atol=0, err_msg=name)
        np.testing.assert_allclose(kernel * th**2, twin * th**2, rtol=0, atol=1e-15, err_msg=name)
    # the values at θ = 0 are the limits, exactly
    assert lie._so3_coeffs(0.0) == (1.0, 0.5) == tuple(map(float, lie._so3_coeffs_np(0.0)))
    assert lie._c_theta(0.0) == 1 / 6 == pytest.approx(float(lie._c_theta_np(0.0)), rel=1e-16)
    assert lie._so3_jr_inv_coeff(0.0) == pytest.approx(
        float(lie._so3_jr_inv_coeff_np(0.0)), rel=1e-15
    )


# ------------------------------------------------------------------ lie: poses


def test_exp_log_adjoint_and_pose_products_match_their_numpy_twins():
    """``_se3_exp`` against ``expm``, ``_se3_log`` and ``_so3_log_v`` against scipy's
    rotation vector and a solved J_l, ``_Ad``, ``_inv``, ``_between`` and ``_times_exp``
    against their block and product forms, for C- and Fortran-ordered poses (Drake's
    ``GetAsMatrix4`` is the latter) and for 4×4 and 3×3 input of the SO(3) log."""
    rng = np.random.default_rng(RNG_SEED)
    xis = _twists(rng)
    for xi, eta in zip(xis, rng.permutation(xis), strict=True):
        X = lie._se3_exp(xi)
        # expm's scaling and squaring rounds to ~1e-14 per unit of ‖ξ‖; the closed form to eps
        np.testing.assert_allclose(X, lie._se3_exp_np(xi), rtol=0, atol=3e-14 * (1 + abs(xi).max()))
        Y = lie._se3_exp(eta)
        for A, B in ((X, Y), (np.asfortranarray(X), np.asfortranarray(Y))):
            np.testing.assert_allclose(lie._inv(A), lie._inv_np(A), rtol=0, atol=1e-14)
            np.testing.assert_allclose(lie._between(A, B), lie._between_np(A, B), atol=1e-14)
            np.testing.assert_allclose(lie._Ad(A), lie._Ad_np(A), rtol=0, atol=1e-15)
            for s in (0.0, -0.4, 1.0):
                np.testing.assert_allclose(
                    lie._times_exp(A, eta, s), lie._times_exp_np(A, eta, s), rtol=0, atol=1e-13
                )
            np.testing.assert_allclose(lie._so3_log_v(A), lie._so3_log_v_np(A), atol=1e-12)
            np.testing.assert_allclose(
                lie._so3_log_v(np.ascontiguousarray(A[:3, :3])), lie._so3_log_v_np(A), atol=1e-12
            )
            # the log loses precision as θ → π (the rotation fixes φ only to ~eps/(π − θ))
            atol = 1e-12 if np.linalg.norm(xi[3:]) < np.pi - 1e-4 else 1e-8
            np.testing.assert_allclose(lie._se3_log(A), lie._se3_log_np(A), rtol=0, atol=atol)


def test_dlog_matches_its_numpy_twin():
    """The compiled SE(3) inverse right Jacobian against its matrix-product twin, on both
    sides of the series switch of Q and of the J_r⁻¹ coefficient, up to θ → π."""
    rng = np.random.default_rng(RNG_SEED)
    for xi in _twists(rng):
        want = lie._right_jacobian_inv_np(xi)
        got = lie._right_jacobian_inv(xi)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * max(1.0, np.abs(want).max()))


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, -2, 3]])
def test_so3_log_at_exactly_pi_matches_up_to_the_sign_of_the_axis(axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    R = 2.0 * np.outer(a, a) - np.eye(3)  # the half turn about a
    phi, phi_np = lie._so3_log_v(R), lie._so3_log_v_np(R)
    assert min(np.abs(phi - phi_np).max(), np.abs(phi + phi_np).max()) < 1e-12
    assert math.isclose(np.linalg.norm(phi), np.pi, abs_tol=1e-12)


def test_pose_entry_and_orthonormality_error_match_their_numpy_twins():
    """Every code of ``_pose_entry`` (exact, cleaned, not finite, last row, not orthonormal,
    reflection) and the cleaned rotation against the SVD's polar factor."""
    rng = np.random.default_rng(RNG_SEED + 1)
    for xi in _twists(rng, 20):
        X = lie._se3_exp(xi)
        cases = [X, np.asfortranarray(X)]
        noisy = X.copy()
        noisy[:3, :3] += rng.uniform(-2e-6, 2e-6, (3, 3))  # within the tolerance: cleaned
        cases.append(noisy)
        row = X.copy()
        row[3, :3] = rng.uniform(-5e-6, 5e-6, 3)  # a last row within the tolerance
        cases.append(row)
        for bad in ("nan", "inf", "row", "scaled", "reflection"):
            M = X.copy()
            if bad == "nan":
                M[rng.integers(4), rng.integers(4)] = np.nan
            elif bad == "inf":
                M[2, 3] = -np.inf
            elif bad == "row":
                M[3, 1] = 1e-3
            elif bad == "scaled":
                M[:3, :3] *= 1.001
            else:
                M[:3, 0] *= -1.0
            cases.append(M)
        for M in cases:
            code, out = lie._pose_entry(M)
            code_np, out_np = lie._pose_entry_np(M)
            assert code == code_np
            np.testing.assert_allclose(out, out_np, rtol=0, atol=1e-14)
            if np.isfinite(M).all():
                R = np.ascontiguousarray(M[:3, :3])
                assert lie._orthonormality_error(R) == pytest.approx(
                    lie._orthonormality_error_np(R), rel=1e-9, abs=1e-15
                )
        assert lie._pose_entry(noisy)[0] == lie._POSE_OK
        assert lie._orthonormality_error_np(lie._pose_entry(noisy)[1][:3, :3]) < 1e-14


# ------------------------------------------------------------------ robot


def test_snapshot_terms_match_their_numpy_twin():
    rng = np.random.default_rng(RNG_SEED + 2)
    for _ in range(50):
        J, qd = rng.normal(size=(6, 7)), rng.normal(size=7)
        bias, Cv, tau_g, D = (rng.normal(size=k) for k in (6, 7, 7, 7))
        out = robot._snapshot_terms(J, qd, bias, Cv, tau_g, np.abs(D))
        twin = robot.snapshot_terms(J, qd, bias, Cv, tau_g, np.abs(D))
        np.testing.assert_allclose(out, twin, rtol=1e-13, atol=1e-14)
        np.testing.assert_array_equal(out[19:], qd)


# ------------------------------------------------------------------ qp


def _qp_with_known_solution(rng, n, m):
    """A QP whose solution u and working set W (and multipliers of W's signs) are chosen
    first: f and the active rows' bounds are then set so the KKT conditions hold."""
    A = rng.normal(size=(n, n))
    H = A @ A.T + 0.5 * np.eye(n)
    G = rng.normal(size=(m, n))
    u = rng.normal(size=n)
    k = int(rng.integers(0, min(n, m) + 1))
    active = rng.choice(m, k, replace=False)
    W = np.zeros(m, dtype=np.int8)
    W[active] = rng.choice(np.array([-1, 1], dtype=np.int8), k)
    lam = W[active] * rng.uniform(0.1, 2.0, k)
    Gu = G @ u
    lo, hi = Gu - rng.uniform(0.1, 1.0, m), Gu + rng.uniform(0.1, 1.0, m)
    lo[rng.random(m) < 0.3] = -1e20  # rows with one side open (clamped, as DAQP gets them)
    hi[rng.random(m) < 0.2] = 1e20
    up, down = active[W[active] > 0], active[W[active] < 0]
    hi[up], lo[down] = Gu[up], Gu[down]
    pinned = active[rng.random(k) < 0.2]  # equality rows take a multiplier of either sign
    lo[pinned] = hi[pinned] = Gu[pinned]
    return H, -H @ u - G[active].T @ lam, G, lo, hi, W, u


def test_verified_optimum_matches_the_kkt_system():
    """The compiled check (given H's factor or factoring H itself) and the KKT twin accept
    the same working sets, the true one among them with the chosen solution, and reject
    the same wrong ones and the same non-finite data."""
    rng = np.random.default_rng(RNG_SEED + 3)
    tol = qp._VERIFY_TOL
    accepted = rejected = 0
    for _ in range(80):
        n, m = int(rng.integers(2, 9)), int(rng.integers(1, 20))
        H, f, G, lo, hi, W_true, u_true = _qp_with_known_solution(rng, n, m)
        factors = (qp._NO_FACTOR, qp._cholesky_coordinates(H))
        sets = [W_true]
        for _ in range(4):
            W = W_true.copy()
            i = int(rng.integers(m))
            W[i] = 0 if W[i] else rng.choice(np.array([-1, 1], dtype=np.int8))
            if np.count_nonzero(W) <= n:
                sets.append(W)
        pinned = np.flatnonzero((W_true != 0) & (lo == hi))
        if pinned.size:  # an equality row is held at either side: the same solution
            W = W_true.copy()
            W[pinned] *= -1
            sets.append(W)
        for j, W in enumerate(sets):
            ok_np, u_np = qp.verified_optimum(H, f, G, lo, hi, W, tol)
            if j == 0 or (j == len(sets) - 1 and pinned.size):
                assert ok_np
                np.testing.assert_allclose(u_np, u_true, rtol=0, atol=1e-8)
            for Ri in factors:
                ok, u = qp._verified_optimum(H, Ri, f, G, lo, hi, W, tol)
                assert ok is ok_np
                if ok:
                    np.testing.assert_allclose(u, u_np, rtol=0, atol=1e-9)
            accepted += ok_np
            rejected += not ok_np
        for bad in ("f", "G", "hi"):
            args = {"f": f.copy(), "G": G.copy(), "hi": hi.copy()}
            args[bad].flat[0] = np.nan
            a = (H, args["f"], args["G"], lo, args["hi"], W_true, tol)
            assert not qp.verified_optimum(*a)[0]
            assert not qp._verified_optimum(H, qp._NO_FACTOR, *a[1:])[0]
    assert accepted > 100 and rejected > 100  # both answers are exercised
    not_pd = -np.eye(3)
    args = (np.zeros(3), np.eye(3), -np.ones(3), np.ones(3), np.zeros(3, dtype=np.int8), tol)
    assert not qp.verified_optimum(not_pd, *args)[0]
    assert not qp._verified_optimum(not_pd, qp._NO_FACTOR, *args)[0]


def test_working_set_clamped_rows_ordered_and_within_match_their_twins():
    rng = np.random.default_rng(RNG_SEED + 4)
    lam = np.array([1.0, -2.0, 0.0, -0.0, np.nan, 1e-300, -1e-300, np.inf, -np.inf])
    np.testing.assert_array_equal(qp._working_set(lam), qp.working_set(lam))
    assert qp.working_set(lam).dtype == qp._working_set(lam).dtype == np.int8
    for _ in range(100):
        m, n = int(rng.integers(0, 12)), int(rng.integers(1, 6))
        lo = rng.normal(size=m) * 10.0 ** rng.integers(-3, 25, m)
        hi = lo + rng.uniform(-0.1, 1.0, m)  # some crossed pairs
        lo[rng.random(m) < 0.2], hi[rng.random(m) < 0.2] = -np.inf, np.inf
        np.testing.assert_array_equal(qp._clamped_rows(lo, hi), qp.clamped_rows(lo, hi))
        assert qp._ordered(lo, hi) is qp.ordered(lo, hi)
        G, x = rng.normal(size=(m, n)), rng.normal(size=n)
        Gx = G @ x
        lo2 = np.where(rng.random(m) < 0.3, -np.inf, Gx - rng.uniform(-1e-5, 1.0, m))
        hi2 = np.where(rng.random(m) < 0.3, np.inf, Gx + rng.uniform(-1e-5, 1.0, m))
        for tol in (0.0, 1e-6, 1e-4):
            assert qp._within(G, x, lo2, hi2, tol) is qp.within(G, x, lo2, hi2, tol)
        if m:
            G[0, 0] = np.nan  # a row that cannot be evaluated is not within
            assert qp._within(G, x, lo2, hi2, 1e-6) is qp.within(G, x, lo2, hi2, 1e-6) is False
        x[0] = np.nan
        assert qp._within(G, x, lo2, hi2, 1e-6) is qp.within(G, x, lo2, hi2, 1e-6) is None
    nan_lo = np.array([0.0, np.nan])
    rows = qp._clamped_rows(nan_lo, np.array([1e30, 2.0]))
    np.testing.assert_array_equal(rows, qp.clamped_rows(nan_lo, np.array([1e30, 2.0])))
    assert not qp._ordered(nan_lo, np.ones(2)) and not qp.ordered(nan_lo, np.ones(2))


# ------------------------------------------------------------------ mpc


def test_mpc_kernels_match_their_numpy_twins():
    """``_lerp_rows``, ``_pose_enclosure``, ``_jerk_enclosure``, ``_lifted_problem``,
    ``_stacked`` (parts with and without pairs, empty parts) and ``_kron_cost`` against
    their twins."""
    rng = np.random.default_rng(RNG_SEED + 5)
    for _ in range(30):
        h = int(rng.integers(1, 12))
        A = rng.normal(size=(h + 1, 6))
        for k in range(h):
            for alpha in (0.0, rng.random(), 1.0):
                np.testing.assert_array_equal(
                    horizon._lerp_rows(A, k, alpha), horizon.lerp_rows(A, k, alpha)
                )
        reach, x0 = rng.uniform(0.0, 1.0, (h, 6)), rng.normal(size=12)
        np.testing.assert_allclose(
            acceleration._pose_enclosure(reach, 0.025, x0),
            acceleration.pose_enclosure(reach, 0.025, x0), rtol=1e-15,
        )  # fmt: skip
        stacked, abar, u_prev = rng.uniform(0, 1, (h, 6)), rng.uniform(0, 2, 6), rng.normal(size=6)
        np.testing.assert_allclose(
            acceleration._jerk_enclosure(stacked, abar, u_prev, 0.004),
            acceleration.jerk_enclosure(stacked, abar, u_prev, 0.004), rtol=1e-15,
        )  # fmt: skip
        v, xi_t = rng.normal(size=6), rng.normal(size=6)
        for a, b in zip(acceleration._lifted_problem(v, xi_t, h),
                        acceleration.lifted_problem(v, xi_t, h), strict=True):  # fmt: skip
            np.testing.assert_array_equal(a, b)
        parts = []
        for _ in range(int(rng.integers(1, 5))):
            p, rest, dim = int(rng.integers(0, 4)), int(rng.integers(0, 4)), 6
            half = rng.normal(size=(p, dim))
            C = np.vstack((half, -half, rng.normal(size=(rest, dim))))
            parts.append((C, rng.normal(size=C.shape[0]), p))
        Cs, ds, ps = (tuple(x) for x in zip(*parts, strict=True))
        got, want = constraints._stacked(Cs, ds, ps), constraints.stacked(Cs, ds, ps)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        assert got[2] == want[2]
        # the ch. 3 MPC's Kronecker cost: a grid, dlog at a random lift, the weights
        Lam = rng.normal(size=(h, h))
        tau, lam, R_diag = rng.uniform(1e-3, 1e-2, h), rng.normal(size=h), rng.uniform(0, 1, 6 * h)
        D = lie.right_jacobian_inv(0.6 * rng.normal(size=6))
        stage, terminal = rng.uniform(0, 10, 6), rng.uniform(0, 10, 6)
        args = (Lam, tau, lam, R_diag, D, stage, terminal)
        for a, b in zip(velocity._kron_cost(*args), velocity.kron_cost(*args), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max())
        # and its knots from a plan
        args = (rng.normal(size=6), rng.normal(size=(h, 6)), tau, D)
        for a, b in zip(velocity._knots(*args), velocity.knots(*args), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max())


@pytest.mark.parametrize("box", [0, 1, 2])
def test_binding_rows_match_their_numpy_twin(box):
    rng = np.random.default_rng(RNG_SEED + 6 + box)
    for trial in range(20):
        p, extra, dim, width = int(rng.integers(0, 4)), int(rng.integers(0, 5)), 6, 18
        A = rng.normal(size=(p, dim))
        C = np.vstack((A, -A, rng.normal(size=(extra, dim))))
        if C.shape[0] == 0:
            continue
        d = rng.uniform(-0.5, 3.0, C.shape[0])
        d[rng.random(C.shape[0]) < 0.15] = np.inf  # open sides
        n_steps = int(rng.integers(1, 5))
        M, c = rng.normal(size=(n_steps, dim, width)), rng.normal(size=(n_steps, dim))
        u = rng.uniform(0.1, 1.0, dim)
        lo = -u if box == 1 else -rng.uniform(0.1, 1.0, dim)
        if box == 2:
            u[0], lo[-1] = np.inf, -np.inf
        W = rng.uniform(0.0, 1.0, (n_steps, dim)) if trial % 2 else np.zeros((0, dim))
        got = condensed._binding_rows(C, d, p, M, c, u, lo, box, W)
        want = condensed.binding_rows(C, d, p, M, c, u, lo, box, W)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("check", [qp._within, qp.within])
def test_a_one_sided_row_is_checked_on_its_finite_side(check):
    """An infinite bound neither bounds nor scales the slack: x = −5 is not within
    [0, ∞) (the slack had been tol·∞ on both sides), and tol = 0 is exact, not NaN."""
    G = np.eye(1)
    for tol in (1e-6, 0.0):
        assert check(G, np.array([-5.0]), np.array([0.0]), np.array([np.inf]), tol) is False
        assert check(G, np.array([5.0]), np.array([-np.inf]), np.array([0.0]), tol) is False
        assert check(G, np.array([3.0]), np.array([0.0]), np.array([np.inf]), tol) is True
        assert check(G, np.array([-3.0]), np.array([-np.inf]), np.array([np.inf]), tol)
    # the slack scales with the row's finite bound
    assert check(G, np.array([100.0 + 5e-5]), np.array([-np.inf]), np.array([100.0]), 1e-6)
    assert not check(G, np.array([100.0 + 2e-4]), np.array([-np.inf]), np.array([100.0]), 1e-6)


def test_box_offsets_match_their_numpy_twin():
    from drake_lmpc.workspace import polytopes

    rng = np.random.default_rng(RNG_SEED)
    for f, n in ((12, 6), (1, 7), (0, 3)):
        FA = rng.normal(size=(f, n))
        half, mid = rng.uniform(0.0, 2.0, n), rng.normal(size=n)
        np.testing.assert_allclose(
            polytopes._box_offsets(FA, np.abs(FA), half, mid),
            polytopes.box_offsets(FA, half, mid), rtol=1e-14, atol=1e-14,
        )  # fmt: skip
        np.testing.assert_allclose(
            polytopes._box_offsets(FA, np.abs(FA), half, polytopes._NO_MID),
            polytopes.box_offsets(FA, half), rtol=1e-14, atol=1e-14,
        )  # fmt: skip
