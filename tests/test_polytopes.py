"""The zonotope H-representation against independent oracles.

The oracles know nothing of the module: the 2^n corners A x + b of the box (enumerated
here), their convex hull (scipy's Qhull), linear programs over {C y <= d} (scipy's HiGHS),
and the support function max over the corners.
"""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from drake_lmpc.robot import FRANKA_LIMITS, PandaKinematics
from drake_lmpc.workspace.polytopes import (
    zonotope_generators,
    zonotope_hrep,
    zonotope_support,
    zonotope_vertices,
)

settings.register_profile("polytopes", max_examples=50, deadline=None)
settings.load_profile("polytopes")

METHODS = ("auto", "cofactor", "svd")
QD_MAX = FRANKA_LIMITS.qd_max


# --------------------------------------------------------------------------- oracles


def corners(A, lo, hi, b=None):
    """All points A x + b with x_i ∈ {lo_i, hi_i}."""
    A = np.asarray(A, float)
    X = np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)
    P = X @ A.T
    return P if b is None else P + b


def affine_frame(P, scale=None, rtol=1e-9):
    """Mean, orthonormal basis of the affine hull of the points P (rank by SVD), its rank.

    Singular values below rtol·scale count as zero; ``scale`` defaults to the points' own
    spread (pass the size of the whole set when P may be a few coincident points)."""
    mu = P.mean(axis=0)
    _, s, Vt = np.linalg.svd(P - mu)
    if scale is None:
        scale = np.sqrt(len(P)) * (1.0 + np.abs(P).max())
    r = int(np.count_nonzero(s > rtol * scale))
    return mu, Vt[:r].T, r


def hull_planes(P):
    """Unit normals and offsets (n·y <= h) of the facets of conv(P) within its affine hull.

    Qhull triangulates, so a facet appears once per simplex of it."""
    mu, B, r = affine_frame(P)
    if r == 0:
        return np.zeros((0, P.shape[1])), np.zeros(0)
    X = (P - mu) @ B
    if r == 1:
        a = np.array([[1.0], [-1.0]])
        off = -np.array([X.max(), -X.min()])
    else:
        eq = ConvexHull(X).equations  # a·x + off <= 0, a unit
        a, off = eq[:, :-1], eq[:, -1]
    normals = a @ B.T
    return normals, -off + normals @ mu


def nearest_distances(X, Y):
    """For each row of X, the distance to the nearest row of Y."""
    sq = (X * X).sum(1)[:, None] + (Y * Y).sum(1)[None, :] - 2 * X @ Y.T
    return np.sqrt(np.maximum(sq.min(axis=1), 0.0))


def hull_vertex_points(P):
    mu, B, r = affine_frame(P)
    X = (P - mu) @ B
    if r == 0:
        return P[:1]
    if r == 1:
        return P[[np.argmin(X[:, 0]), np.argmax(X[:, 0])]]
    return P[ConvexHull(X).vertices]


def is_vertex_lp(P, i, tol=1e-9):
    """P[i] is a vertex iff it is not a convex combination of the other (distinct) corners."""
    others = P[np.linalg.norm(P - P[i], axis=1) > tol * (1 + np.abs(P).max())]
    if len(others) == 0:
        return True
    # Feasibility of others^T λ = P[i], Σλ = 1, λ >= 0.
    A_eq = np.vstack([others.T, np.ones(len(others))])
    b_eq = np.append(P[i], 1.0)
    res = linprog(np.zeros(len(others)), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    return res.status != 0


def lp_support(C, d, u):
    res = linprog(-u, A_ub=C, b_ub=d, bounds=(None, None), method="highs")
    assert res.status == 0, res.message
    return -res.fun


def same_rows(M1, M2, atol):
    """M1 and M2 hold the same rows up to order."""
    if M1.shape != M2.shape:
        return False
    used = np.zeros(len(M2), dtype=bool)
    for row in M1:
        dist = np.abs(M2 - row).max(axis=1)
        dist[used] = np.inf
        j = int(np.argmin(dist))
        if dist[j] > atol:
            return False
        used[j] = True
    return True


def check_hrep(A, lo, hi, b=None, directions=3, seed=0):
    """Every property the H-representation must have, against the oracles. Returns (C, d, r)."""
    A = np.asarray(A, float)
    m = A.shape[0]
    P = corners(A, lo, hi, b)
    scale = 1.0 + np.abs(P).max()
    atol = 1e-8 * scale
    C, d = zonotope_hrep(A, lo, hi, b)
    assert C.dtype == float and d.dtype == float
    assert C.ndim == 2 and C.shape[1] == m and d.shape == (C.shape[0],)
    np.testing.assert_allclose(np.linalg.norm(C, axis=1), 1.0, atol=1e-12)

    # Row layout [F; −F; N; −N] with N the m − r equality normals.
    _, _, r = affine_frame(P)
    e = m - r
    f = (C.shape[0] - 2 * e) // 2
    assert C.shape[0] == 2 * f + 2 * e
    np.testing.assert_array_equal(C[f : 2 * f], -C[:f])
    np.testing.assert_array_equal(C[2 * f + e :], -C[2 * f : 2 * f + e])
    if e:
        np.testing.assert_allclose(
            C[2 * f : 2 * f + e] @ C[2 * f : 2 * f + e].T, np.eye(e), atol=1e-12
        )
        np.testing.assert_allclose(d[2 * f : 2 * f + e], -d[2 * f + e :], atol=atol)

    # (1) every corner (so every vertex) of Z is inside.
    slack = d[:, None] - C @ P.T
    assert slack.min() >= -atol
    # (2) every row is tight (its max over Z is its offset) ...
    assert np.abs(slack.min(axis=1)).max() <= atol
    # ... and a facet: the corners on it span an (r−1)-flat (the equalities: all of Z).
    for i in range(2 * f):
        on = P[slack[i] <= 1e-11 * scale]  # tighter: near-parallel generators leave corners close
        assert affine_frame(on, scale)[2] == r - 1, f"row {i} touches Z in a lower-dimensional face"
    # No row twice.
    rows = np.column_stack([C, d / scale])
    gaps = np.linalg.norm(rows[:, None] - rows[None], axis=2) + np.eye(len(rows))
    assert gaps.min() > 1e-10  # nearly parallel generators give facets ~1e-8 apart

    # The facets are exactly those of the convex hull of the corners: each of its planes is
    # one of the rows, each row one of its planes (and the rows are distinct, above).
    normals, h = hull_planes(P)
    ours = np.column_stack([C[: 2 * f], d[: 2 * f] / scale])
    hull = np.column_stack([normals, h / scale])
    hull = np.unique(np.round(hull, 9), axis=0)  # fewer repeats (rounding may keep some)
    assert (len(hull) == 0) == (len(ours) == 0)
    if len(hull):
        assert nearest_distances(hull, ours).max() < 1e-6
        assert nearest_distances(ours, hull).max() < 1e-6

    # (3) support functions: LP over {C y <= d} = max over the corners = h_Z(u).
    rng = np.random.default_rng(seed)
    for u in rng.standard_normal((directions, m)):
        h_corners = (P @ u).max()
        assert zonotope_support(A, lo, hi, u, b) == pytest.approx(h_corners, abs=atol)
        assert lp_support(C, d, u) == pytest.approx(h_corners, abs=1e-6 * scale)

    # The variants compute the same set.
    for method in METHODS[1:]:
        Cm, dm = zonotope_hrep(A, lo, hi, b, method=method)
        assert same_rows(np.column_stack([Cm, dm]), np.column_stack([C, d]), 1e-7 * scale) or (
            # The bases of the equality rows are not unique; the facets are.
            e > 0
            and same_rows(
                np.column_stack([Cm[: 2 * f], dm[: 2 * f]]),
                np.column_stack([C[: 2 * f], d[: 2 * f]]),
                1e-7 * scale,
            )
        )
    return C, d, r


# --------------------------------------------------------------------------- random cases


@st.composite
def zonotope_cases(draw):
    m = draw(st.integers(1, 6))
    n = draw(st.integers(1, 9))
    seed = draw(st.integers(0, 2**32 - 1))
    structure = draw(
        st.sampled_from(
            ["generic", "parallel", "coplanar", "low_rank", "zero_width", "zero_column"]
        )
    )
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, n)) * rng.uniform(0.1, 3.0)
    lo = -rng.uniform(0.1, 2.0, n)
    hi = rng.uniform(0.1, 2.0, n) if rng.random() < 0.5 else -lo
    if structure == "parallel" and n >= 2:
        i, j = rng.choice(n, 2, replace=False)
        A[:, j] = A[:, i] * rng.choice([-2.0, -1.0, 0.5, 1.0, 3.0])
    elif structure == "coplanar" and 3 <= m <= n:
        # m generators in one hyperplane: several subsets span the same facet direction.
        k = rng.choice(n, m, replace=False)
        A[:, k[-1]] = A[:, k[:-1]] @ rng.standard_normal(m - 1)
    elif structure == "low_rank" and m >= 2:
        rank = int(rng.integers(0, m))
        A = rng.standard_normal((m, rank)) @ rng.standard_normal((rank, n))
    elif structure == "zero_width":
        fixed = rng.random(n) < 0.4
        lo[fixed] = hi[fixed] = rng.uniform(-1.0, 1.0, fixed.sum())
    elif structure == "zero_column":
        A[:, rng.random(n) < 0.4] = 0.0
    b = rng.standard_normal(m) if rng.random() < 0.7 else None
    return A, lo, hi, b, seed


@given(zonotope_cases())
def test_random_zonotopes_match_the_oracles(case):
    A, lo, hi, b, seed = case
    check_hrep(A, lo, hi, b, seed=seed)


# Covers every normal computation of "auto": the subsets' generators with 1 × 1 (2 × 5),
# 2 × 2 (3 × 7) and 3 × 3 minors (4 × 7); the null space with none (6 × 6: a parallelotope),
# the closed form (6 × 7), cross products (4 × 6) and 3 × 3 minors (6 × 9).
@pytest.mark.parametrize("m,n", [(6, 7), (3, 7), (6, 9), (4, 6), (2, 5), (6, 6), (4, 7)])
def test_generic_facet_count_is_twice_n_choose_m_minus_1(m, n):
    from math import comb

    A = np.random.default_rng(m * 10 + n).standard_normal((m, n))
    C, d, r = check_hrep(A, -np.ones(n), np.ones(n))
    assert r == m and C.shape[0] == 2 * comb(n, m - 1)


def test_vertices_match_the_convex_hull():
    rng = np.random.default_rng(7)
    for m, n in [(1, 3), (2, 4), (3, 5), (4, 6), (6, 7), (6, 8)]:
        A = rng.standard_normal((m, n))
        lo, hi, b = -rng.uniform(0.5, 1, n), rng.uniform(0.5, 1, n), rng.standard_normal(m)
        V = zonotope_vertices(A, lo, hi, b)
        assert same_rows(V, hull_vertex_points(corners(A, lo, hi, b)), 1e-9)


def test_vertices_of_structured_sets_match_an_lp_oracle():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((3, 5))
    A[:, 3] = -2 * A[:, 0]  # parallel generators: some corners are edge midpoints
    A[:, 4] = A[:, 1] + A[:, 2]  # three coplanar generators
    cases = [
        (A, -np.ones(5), np.ones(5)),
        (rng.standard_normal((4, 2)) @ rng.standard_normal((2, 5)), -np.ones(5), np.ones(5)),
        (np.ones((3, 1)) @ rng.standard_normal((1, 4)), -np.ones(4), np.ones(4)),  # a segment
        (A, np.zeros(5), np.zeros(5)),  # a point
    ]
    for A_, lo, hi in cases:
        P = corners(A_, lo, hi)
        truth = np.unique(np.round([P[i] for i in range(len(P)) if is_vertex_lp(P, i)], 9), axis=0)
        V = zonotope_vertices(A_, lo, hi)
        assert same_rows(np.unique(np.round(V, 9), axis=0), truth, 1e-8)
        assert len(V) == len(truth)


def test_generators_and_support():
    A = np.array([[1.0, 2.0], [0.0, -1.0]])
    c, G = zonotope_generators(A, [0.0, -1.0], [2.0, 3.0], [1.0, 1.0])
    np.testing.assert_allclose(c, A @ [1.0, 1.0] + 1.0)
    np.testing.assert_allclose(G, A * [1.0, 2.0])
    U = np.array([[1.0, 0.0], [0.3, -0.7]])
    h = zonotope_support(A, [0.0, -1.0], [2.0, 3.0], U, [1.0, 1.0])
    P = corners(A, [0.0, -1.0], [2.0, 3.0], [1.0, 1.0])
    np.testing.assert_allclose(h, (P @ U.T).max(axis=0))
    assert isinstance(zonotope_support(A, -1, 1, U[0]), float)


# --------------------------------------------------------------------------- the Panda


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def random_q(rng, n=1):
    return rng.uniform(FRANKA_LIMITS.q_min, FRANKA_LIMITS.q_max, size=(n, 7))


def test_panda_twist_polytope_has_42_facets(kin):
    """(5.15): {J(q) q̇ : |q̇| <= q̇_max}, a generic 6 × 7 zonotope, and (5.8) with J_l."""
    rng = np.random.default_rng(11)
    for q in random_q(rng, 4):
        J = kin.jacobian_body(q)
        C, _, r = check_hrep(J, -QD_MAX, QD_MAX)
        assert r == 6 and C.shape[0] == 42
        check_hrep(J[:3], -QD_MAX, QD_MAX)


def test_panda_reachable_set_with_a_locked_joint(kin):
    """(5.20–5.21) at a configuration on a joint limit, with one joint locked (zero width)."""
    q = np.array(FRANKA_LIMITS.q_min) * 0.5
    q[3] = FRANKA_LIMITS.q_max[3]  # at the elbow limit: Δq_M = 0 there
    lo, hi = FRANKA_LIMITS.q_min - q, FRANKA_LIMITS.q_max - q
    lo[6] = hi[6] = 0.0
    p = kin.ee_pose(q).translation()
    J = kin.jacobian_world(q)
    C, d, _ = check_hrep(J[:3], lo, hi, p)
    # The locked joint contributes nothing: the same set as without its column.
    C6, d6 = zonotope_hrep(J[:3, :6], lo[:6], hi[:6], p)
    assert same_rows(np.column_stack([C, d]), np.column_stack([C6, d6]), 1e-12)


def test_panda_aligned_axes_merge_facets(kin):
    """At q2 = 0 the axes of joints 1 and 3 coincide: two equal columns, one generator
    twice as long; the 6-D set is then a parallelotope of 6 generators (12 facets)."""
    q = np.array([0.3, 0.0, -0.4, -1.5, 0.2, 1.4, 0.1])
    J = kin.jacobian_body(q)
    assert np.allclose(J[:, 0], J[:, 2], atol=1e-12)
    C, d, r = check_hrep(J, -QD_MAX, QD_MAX)
    assert r == 6 and C.shape[0] == 12


def test_flat_set_is_pinned_to_its_span(kin):
    """Rank 5 (two equal columns and a projected-out direction): the equality pair pins the
    set to its hyperplane; points of Z satisfy C y <= d, a point off the span does not."""
    q = np.array([0.3, 0.0, -0.4, -1.5, 0.2, 1.4, 0.1])  # columns 1 and 3 equal
    J = kin.jacobian_body(q)
    u = np.random.default_rng(5).standard_normal(6)
    u /= np.linalg.norm(u)
    A = J - np.outer(u, u @ J)
    assert np.linalg.matrix_rank(A) == 5
    b = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.1])
    C, d, r = check_hrep(A, -QD_MAX, QD_MAX, b)
    assert r == 5
    eq = C[-2:]
    np.testing.assert_allclose(np.abs(eq @ u), 1.0, atol=1e-12)  # ±u: the complement of the span

    rng = np.random.default_rng(6)
    inside = (rng.uniform(-QD_MAX, QD_MAX, size=(200, 7))) @ A.T + b
    assert (C @ inside.T - d[:, None]).max() <= 1e-12
    for eps in (1e-6, 1e-3, 0.1):
        off = inside + eps * u
        np.testing.assert_allclose((C @ off.T - d[:, None]).max(axis=0), eps, rtol=1e-6)


def test_numerically_singular_jacobian_is_flat():
    """A singular value below tol·σ_max makes the set flat: thinner than that is a hyperplane."""
    rng = np.random.default_rng(8)
    U, _, Vt = np.linalg.svd(rng.standard_normal((6, 7)))
    A = U @ np.diag([3.0, 2.0, 1.0, 0.5, 0.2, 1e-13]) @ Vt[:6]
    C, d = zonotope_hrep(A, -np.ones(7), np.ones(7))
    assert np.allclose(np.abs(C[-2:] @ U[:, 5]), 1.0)
    P = corners(A, -np.ones(7), np.ones(7))
    assert (C @ P.T - d[:, None]).max() <= 1e-11
    # With tol below the thickness it is a (very thin) full-dimensional zonotope.
    C0, d0 = zonotope_hrep(A, -np.ones(7), np.ones(7), tol=1e-15)
    assert C0.shape[0] == 42 and (C0 @ P.T - d0[:, None]).max() <= 1e-11


@pytest.mark.parametrize("rank", [0, 1, 2, 3])
def test_low_dimensional_sets_in_6d(rank):
    rng = np.random.default_rng(rank)
    A = rng.standard_normal((6, rank)) @ rng.standard_normal((rank, 7))
    b = rng.standard_normal(6)
    C, d, r = check_hrep(A, -np.ones(7), np.ones(7), b)
    assert r == rank
    assert C.shape[0] - 2 * (6 - rank) == {0: 0, 1: 2, 2: 14, 3: 42}[rank]


def test_point():
    b = np.array([1.0, -2.0, 3.0])
    for A, lo, hi in [
        (np.zeros((3, 4)), -np.ones(4), np.ones(4)),
        (np.ones((3, 2)), [1, 2], [1, 2]),
    ]:
        C, d = zonotope_hrep(A, lo, hi, b)
        c = np.asarray(A) @ np.asarray(lo, float) + b
        assert C.shape == (6, 3)
        assert (C @ c - d).max() <= 1e-12
        for i in range(3):
            assert (C @ (c + 1e-6 * np.eye(3)[i]) - d).max() == pytest.approx(1e-6)
        np.testing.assert_allclose(zonotope_vertices(A, lo, hi, b), [c])


def test_one_dimensional_output():
    C, d = zonotope_hrep([[2.0, -1.0, 0.0]], [-1, 0, 5], [1, 3, 7], [0.5])
    # y = 2 x1 − x2 + 0.5 ∈ [−2 − 3 + 0.5, 2 + 0.5]
    assert same_rows(np.column_stack([C, d]), np.array([[1.0, 2.5], [-1.0, 4.5]]), 1e-12)


def test_scalar_bounds_broadcast():
    A = np.random.default_rng(1).standard_normal((3, 4))
    C1, d1 = zonotope_hrep(A, -1.5, 1.5)
    C2, d2 = zonotope_hrep(A, np.full(4, -1.5), np.full(4, 1.5))
    np.testing.assert_array_equal(C1, C2)
    np.testing.assert_array_equal(d1, d2)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(A=np.ones(7)), "A must be 2-D"),
        (dict(A=np.ones((6, 7, 1))), "A must be 2-D"),
        (dict(A=np.ones((0, 7)), lo=np.zeros(7), hi=np.ones(7)), "A must have at least one row"),
        (dict(A=[["a"] * 7] * 6), "A must be a numeric array"),
        (dict(lo=np.zeros(6)), r"lo must have shape \(7,\)"),
        (dict(hi=np.ones((7, 1))), "hi must be 0 or 1-D"),
        (dict(b=np.zeros(3)), r"b must have shape \(6,\)"),
        (dict(lo=np.array([0, 0, 2.0, 0, 0, 0, 0])), r"lo must not exceed hi: lo\[2\]"),
        (dict(A=np.full((6, 7), np.nan)), "A has non-finite entries"),
        (dict(lo=np.full(7, -np.inf)), "lo has non-finite entries"),
        (dict(hi=np.inf), "hi has non-finite entries"),
        (dict(b=np.array([0, 0, 0, 0, 0, np.nan])), "b has non-finite entries"),
        (dict(tol=-1.0), "tol must be in"),
        (dict(tol=np.nan), "tol must be in"),
        (dict(method="qr"), "method must be one of"),
    ],
)
def test_errors_name_the_argument(kwargs, match):
    args = dict(A=np.ones((6, 7)), lo=-np.ones(7), hi=np.ones(7))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        zonotope_hrep(args.pop("A"), args.pop("lo"), args.pop("hi"), **args)


def test_support_and_vertex_errors():
    A = np.ones((3, 4))
    with pytest.raises(ValueError, match=r"u must have shape \(3,\)"):
        zonotope_support(A, -1, 1, np.ones(4))
    with pytest.raises(ValueError, match="u has non-finite"):
        zonotope_support(A, -1, 1, [np.nan, 0, 0])
    with pytest.raises(ValueError, match="13 nonzero generators"):
        zonotope_vertices(np.random.default_rng(0).standard_normal((3, 13)), -1, 1)


def test_zonotope_family_matches_zonotope_hrep_for_any_box():
    """One A, several boxes (the twist/acceleration/jerk capacities of one Jacobian): the
    shared normals give the same sets as computing each from scratch."""

    from drake_lmpc.workspace.polytopes import ZonotopeFamily, zonotope_support

    rng = np.random.default_rng(11)
    for m, n in [(6, 7), (3, 7), (4, 4), (2, 5)]:
        A = rng.normal(size=(m, n))
        family = ZonotopeFamily(A)
        for _ in range(3):
            hi = rng.uniform(0.1, 5.0, n)
            lo = -rng.uniform(0.1, 5.0, n)
            b = rng.normal(size=m)
            C, d = family.hrep(lo, hi, b)
            C0, d0 = zonotope_hrep(A, lo, hi, b)
            assert C.shape == C0.shape
            for u in rng.normal(size=(10, m)):
                res = linprog(-u, A_ub=C, b_ub=d, bounds=[(None, None)] * m, method="highs")
                assert res.status == 0
                assert -res.fun == pytest.approx(zonotope_support(A, lo, hi, u, b), rel=1e-7)
    with pytest.raises(ValueError, match="lo < hi"):
        ZonotopeFamily(np.eye(2)).hrep(np.zeros(2), np.array([1.0, 0.0]))


def test_compiled_normals_match_numpy_and_decline_what_they_cannot_prove(kin):
    """The compiled full-rank path (``_full_rank_normals``) gives the numpy cofactor normals
    for generic and Panda Jacobians, parallel generators included; it declines a set whose
    full rank it cannot prove (flat, or σ_min/σ_max at the tolerance), which the SVD
    then decides."""
    from drake_lmpc.workspace.polytopes import (
        _full_rank_normals,
        _primal_normals,
        _subsets,
        _unique_up_to_sign,
    )

    def normals_by_numpy(G, tol):
        norms = np.linalg.norm(G, axis=0)
        return _unique_up_to_sign(_primal_normals(G / norms, tol, False), tol)

    def same_up_to_sign(F1, F2):
        return F1.shape == F2.shape and same_rows(np.vstack((F1, -F1)), np.vstack((F2, -F2)), 1e-12)

    rng = np.random.default_rng(21)
    cases = [rng.normal(size=(m, n)) for m, n in [(6, 7), (6, 9), (3, 7), (2, 5), (4, 4)]]
    for q in random_q(rng, 3):
        cases.append(kin.jacobian_body(q))  # 42 facets
        cases.append(kin.jacobian_body(q)[:3, :6])  # J_l without its zero column
    parallel = cases[0].copy()
    parallel[:, 3] = -2.0 * parallel[:, 1]
    cases.append(parallel)
    for G in cases:
        for tol in (1e-9, 1e-6):
            m, k = G.shape
            full, F = _full_rank_normals(G, tol, _subsets(k, m - 1)[0])
            assert full, G.shape
            assert np.allclose(np.linalg.norm(F, axis=1), 1.0, atol=1e-14)
            assert same_up_to_sign(F, normals_by_numpy(G, tol))
    assert _full_rank_normals(parallel, 1e-6, _subsets(7, 5)[0])[1].shape[0] < 21
    for length in (0.0, 1e-7):  # zero or negligible generators are the caller's to drop
        short = cases[0].copy()
        short[:, 2] *= length / np.linalg.norm(short[:, 2]) * np.abs(short).max()
        assert not _full_rank_normals(short, 1e-6, _subsets(7, 5)[0])[0]
        # the family (which tries the kernel on A itself) gives zonotope_hrep's set
        from drake_lmpc.workspace.polytopes import ZonotopeFamily

        C, d = ZonotopeFamily(short, tol=1e-6).hrep(-np.ones(7), np.ones(7))
        C0, d0 = zonotope_hrep(short, -1.0, 1.0, tol=1e-6)
        assert same_rows(np.column_stack([C, d]), np.column_stack([C0, d0]), 1e-9)

    U, _, Vt = np.linalg.svd(rng.normal(size=(6, 7)), full_matrices=False)
    for ratio, tol, proven in [(0.0, 1e-6, False), (1e-6, 1e-6, False), (3e-6, 1e-6, True)]:
        G = U @ np.diag([1.0, 0.8, 0.5, 0.3, 0.2, ratio]) @ Vt
        assert _full_rank_normals(G, tol, _subsets(7, 5)[0])[0] is proven, ratio
    # σ_min/σ_max = 1e-8 is full rank for tol = 1e-9, below what G Gᵀ resolves: declined,
    # and the SVD path still finds the 42 facets.
    G = U @ np.diag([1.0, 0.8, 0.5, 0.3, 0.2, 1e-8]) @ Vt
    assert not _full_rank_normals(G, 1e-9, _subsets(7, 5)[0])[0]
    assert zonotope_hrep(G, -1.0, 1.0, tol=1e-9)[0].shape[0] == 42


def test_closed_form_normals_equal_the_eliminated_ones(kin, monkeypatch):
    """For one generator more than dimensions (6 × 7), the closed-form normals
    z_j Y_i − z_i Y_j of well-conditioned sets equal, sign included, those of the
    per-subset elimination, which the same kernel (run as Python with the closed form
    switched off) computes; so do the nearly flat subsets the closed form hands on."""
    from drake_lmpc.workspace import polytopes
    from drake_lmpc.workspace.polytopes import _full_rank_normals, _subsets

    sub = _subsets(7, 5)[0]
    rng = np.random.default_rng(8)
    cases = [rng.normal(size=(6, 7)) for _ in range(20)]
    cases += [kin.jacobian_body(q) for q in random_q(rng, 20)]
    near_parallel = cases[0].copy()
    near_parallel[:, 4] = cases[0][:, 2] + 1e-5 * rng.normal(size=6)  # thin subsets
    cases.append(near_parallel)
    closed = []
    for G in cases:
        full, F = _full_rank_normals(G, 1e-6, sub)
        assert full
        closed.append(F)
    monkeypatch.setattr(polytopes, "_CLOSED_FORM_RATIO", np.inf)  # elimination only
    for G, F in zip(cases, closed, strict=True):
        full, F_elim = _full_rank_normals.py_func(G, 1e-6, sub)
        assert full and F.shape == F_elim.shape
        np.testing.assert_allclose(F, F_elim, atol=1e-12)


def test_family_rows_of_a_symmetric_box_equal_those_of_its_bounds(kin):
    """``ZonotopeFamily._box_rows(half, None, b)`` (the capacity sources' symmetric boxes)
    gives the rows of ``_hrep_valid(−half, half, b)``, full-rank and flat alike."""
    from drake_lmpc.workspace.polytopes import ZonotopeFamily

    rng = np.random.default_rng(4)
    J = kin.jacobian_body(np.array([0.3, -0.5, -0.4, -2.0, 0.5, 1.8, 0.9]))
    u = rng.normal(size=6)
    flat = J - np.outer(u, u @ J) / (u @ u)  # rank 5: equality rows too
    for A in (J, flat):
        family = ZonotopeFamily(A, tol=1e-6)
        half = rng.uniform(0.1, 2.0, 7)
        for b in (None, rng.normal(size=6)):
            C, d = family._box_rows(half, None, b)
            C0, d0 = family._hrep_valid(-half, half, b)
            assert C is C0
            np.testing.assert_allclose(d, d0, rtol=0, atol=1e-15)
            # and the set of hrep (the generators' own path), about the origin and a middle
            for mid in (np.zeros(7), rng.normal(size=7)):
                C1, d1 = family._box_rows(half, mid, b)
                C2, d2 = family.hrep(mid - half, mid + half, b)
                rows = np.column_stack([C1, d1])
                assert same_rows(rows, np.column_stack([C2, d2]), 1e-12)


def _canonical_rows(F):
    """Rows up to order and sign (the first nonzero entry made positive), sorted."""
    s = np.sign(F[np.arange(len(F)), np.argmax(np.abs(F) > 1e-12, axis=1)])
    G = F * s[:, None]
    return G[np.lexsort(np.round(G, 9).T[::-1])]


def test_the_compiled_family_matches_its_numpy_path():
    """ZonotopeFamily's compiled full-rank path (``_full_rank_family``) and its numpy path
    (``method="cofactor"``) give the same facet rows and the same box offsets."""
    from drake_lmpc.workspace.polytopes import ZonotopeFamily

    rng = np.random.default_rng(79)
    for m, n in ((6, 7), (3, 7), (6, 6)):
        for _ in range(5):
            A = rng.normal(size=(m, n))
            fast, plain = ZonotopeFamily(A), ZonotopeFamily(A, method="cofactor")
            assert fast._N.shape[0] == plain._N.shape[0] == 0  # full rank: no equality rows
            np.testing.assert_allclose(
                _canonical_rows(fast._F), _canonical_rows(plain._F), atol=1e-9
            )
            lo, hi = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
            x = rng.uniform(lo, hi, (200, n))  # points of the zonotope hold every row
            rows = []
            for fam in (fast, plain):
                C, d = fam.hrep(lo, hi)
                assert (C @ (A @ x.T) <= d[:, None] + 1e-9).all()
                rows.append(_canonical_rows(np.column_stack((C, d))))
            np.testing.assert_allclose(rows[0], rows[1], atol=1e-7)


def test_compiled_nullity_one_matches_its_numpy_twin():
    from drake_lmpc.linalg import cholesky, gram, lower_inverse
    from drake_lmpc.workspace.polytopes import _nullity_one, nullity_one

    rng = np.random.default_rng(97)
    for m in (2, 3, 5, 6):
        for _ in range(10):
            G = rng.normal(size=(m, m + 1))
            ok, L = cholesky(gram(G))
            assert ok
            z, Y, norm = _nullity_one(G, lower_inverse(L))
            z_np, Y_np, norm_np = nullity_one(G)
            np.testing.assert_allclose(z, z_np, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(Y, Y_np, rtol=1e-9, atol=1e-12)
            assert norm == pytest.approx(norm_np, rel=1e-10)
            np.testing.assert_allclose(G @ z, 0.0, atol=1e-10)  # z spans ker G
            assert norm**2 == pytest.approx(np.linalg.det(G @ G.T), rel=1e-9)  # Cauchy–Binet
