"""Exact half-space representation of a zonotope: the capacity polytopes of §5.2 (5.1–5.26).

Every task-space feasible set of chapter 5 is the affine image of a box (5.1),

    Z = {A x + b : lo <= x <= hi},    A ∈ R^{m×n},

e.g. the twist polytope P_{v|Q̇}(q) = {J(q) q̇ : q̇ ∈ Q̇} (5.15) with m = 6, n = 7, the
translational velocity polytope (5.8) with A = J_l (m = 3), the acceleration and jerk sets
(5.16–5.17) with the bias as b, and the linearised reachable set (5.21, 5.26) with
A = J_l or dlog·J, b = p_k or ξ_k and the box Δq ∈ [q_m − q_k, q_M − q_k] (5.20). The
MPC consumes such a set as linear inequalities C y <= d (5.2); :func:`zonotope_hrep`
computes them exactly.

**Generators.** With the box centre x̄ = (lo + hi)/2 and half-widths r = (hi − lo)/2,

    Z = c + Σ_i [−1, 1] g_i,    c = A x̄ + b,    g_i = r_i A_{:,i},

a zonotope: a Minkowski sum of segments. Zero generators (zero-width intervals, zero
columns) add nothing and are dropped.

**Facets of a full-dimensional zonotope** (rank G = m). Every facet of Z is a translate of
the zonotope of the generators lying in one hyperplane through the origin, and every
hyperplane spanned by m − 1 linearly independent generators is the direction of a pair
of opposite facets. Its normal u is the generalised cross product of those generators
S = {g_1 … g_{m−1}}, the vector of signed maximal minors of the m × (m−1) matrix
M = [g_1 … g_{m−1}]:

    u_j = (−1)^j det M_{(j)}    (M_{(j)}: M without row j),

since u·g = det[g M] vanishes for every g in S. The support function of Z,

    h_Z(u) = max_{y ∈ Z} u·y = u·c + Σ_i |u·g_i|,

gives the pair of facets

    u·y <= u·c + Σ_i |u·g_i|,    −u·y <= −u·c + Σ_i |u·g_i|.

With n generators in general position this yields 2·C(n, m−1) facets: 42 for a 6 × 7
Jacobian, 2·C(7, 2) = 42 for a 3 × 7 one. Subsets of rank < m − 1 span no hyperplane and
are skipped; subsets spanning the same hyperplane (parallel generators, or more than
m − 1 generators in one hyperplane) give the same normal and are kept once. (The Panda's
J_l at the TCP has both: joint 7 turns about an axis through the TCP, a zero column, and
the axes of joints 1–3 meet at the shoulder, three coplanar columns: 26 facets, not 42.)
Each row is the supporting half-space of Z along its computed normal, so rounding in the
normal can only make a row redundant, never cut Z.

**The same normals from the null space.** When G has fewer null directions than a
subset has generators (n − r < r − 1, as for 6 × 7), the normal of the subset S is
computed from the complementary rows E of an orthonormal basis Z of ker G instead:
G^T u vanishes on S and is orthogonal to ker G, so on E it is the generalised cross
product of the rows Z_E, and u ∝ (G⁺)^T x (see :func:`_dual_normals`). For 6 × 7 this is
the closed form x_E = (z_j, −z_i), E = {i, j}, with the null vector z of G.

**Flat zonotopes** (singular configurations, rank G = r < m). Z lies in the affine
subspace c + span G. With an orthonormal basis B ∈ R^{m×r} of span G and N ∈ R^{m×(m−r)}
of its orthogonal complement (both from the SVD of G),

    Z = {y : N^T y = N^T c,  y − c ∈ B Z_r},    Z_r = Σ_i [−1, 1] B^T g_i ⊂ R^r,

so the H-representation is the equality N^T y = N^T c as the inequality pair
N^T y <= N^T c, −N^T y <= −N^T c, plus the facets of the r-dimensional zonotope Z_r,
computed in the r coordinates and mapped back as u = B u_r (normals inside the span, with
the same offsets h_Z(u)). r = 1 is a segment (u_r = 1), r = 0 a point (only equalities).

**Tolerances.** ``tol`` is relative to the size of the generators: a generator shorter
than tol·max_i‖g_i‖ is zero, a singular value of G below tol·σ_max(G) is zero (so a set
thinner than that is flat), an (r−1)-subset of unit generators whose volume is below tol
is degenerate, and two unit normals closer than tol are the same. Flattening moves Z
onto its span by at most Σ_i ‖N^T g_i‖ <= √(n(m−r))·σ_{r+1}(G) (plus the dropped short
generators), that is ≲ √(n(m−r))·tol·σ_max(G).

**Conditioning.** A set that is thin but not flat (σ_min(G)/σ_max(G) = ρ above tol, near
a singular configuration) has facets at angles ~ρ to each other, and its H-representation
is exact but ill-conditioned: a point violating the rows by ε may lie ~ε/ρ outside Z. A
QP solved to an absolute feasibility tolerance ε therefore needs ρ ≫ ε; choose tol above
the solver's ε (relative to the set's size) to flatten such sets instead. (Measured:
ρ = 3e-9, HiGHS violating by 1.6e-8 reached a support value 2.7× the true one.)

Row order of the result: C = [F; −F; N^T; −N^T] with F the k unit facet normals; so d[:k]
and d[k:2k] are the facet offsets and the last 2(m − r) rows are the equality pairs.
All rows of C have unit norm, so the slack d − C y is a Euclidean distance.
"""

from __future__ import annotations

import itertools
import math
from functools import cache
from typing import NamedTuple

import numpy as np
from numba import njit

from ..arrays import all_finite
from ..linalg import cholesky, gram, lower_inverse

__all__ = [
    "ZonotopeFamily",
    "zonotope_generators",
    "zonotope_hrep",
    "zonotope_support",
    "zonotope_vertices",
]

_METHODS = ("auto", "cofactor", "svd")

_ALTERNATING = np.array([1.0, -1.0])
_ALTERNATING.setflags(write=False)

# zonotope_vertices enumerates 2^n corners and tests each against every facet.
_MAX_VERTEX_GENERATORS = 12


# --------------------------------------------------------------------------- input


def _as_array(value, name: str, *ndims: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array: {exc}") from None
    if a.ndim not in ndims:
        raise ValueError(f"{name} must be {' or '.join(map(str, ndims))}-D, got shape {a.shape}")
    if not all_finite(a):
        raise ValueError(f"{name} has non-finite entries")
    return a


def _bounds(value, name: str, n: int) -> np.ndarray:
    a = _as_array(value, name, 0, 1)
    if a.ndim == 0:
        # A scalar bound applies to every coordinate (lo = −1, hi = 1).
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) to match A's {n} columns, got {a.shape}")
    return a


def zonotope_generators(A, lo, hi, b=None) -> tuple[np.ndarray, np.ndarray]:
    """Centre ``c`` (m,) and generators ``G`` (m, n) with Z = c + G [−1, 1]^n.

    ``c = A (lo + hi)/2 + b`` and ``G = A diag((hi − lo)/2)``; scalar ``lo``/``hi`` apply
    to every column. Raises ``ValueError`` naming the argument for a wrong shape, a
    non-finite entry or ``lo > hi``.
    """
    A = _as_array(A, "A", 2)
    m, n = A.shape
    if m == 0 or n == 0:
        raise ValueError(f"A must have at least one row and one column, got shape {A.shape}")
    lo = _bounds(lo, "lo", n)
    hi = _bounds(hi, "hi", n)
    if (lo > hi).any():
        i = int(np.flatnonzero(lo > hi)[0])
        raise ValueError(f"lo must not exceed hi: lo[{i}] = {lo[i]} > hi[{i}] = {hi[i]}")
    c = A @ (0.5 * (lo + hi))
    if b is not None:
        b = _as_array(b, "b", 1)
        if b.shape != (m,):
            raise ValueError(f"b must have shape ({m},) to match A's {m} rows, got {b.shape}")
        c = c + b
    return c, A * (0.5 * (hi - lo))


def _check_tol(tol) -> float:
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol must be a number in [0, 1), got {tol!r}") from None
    if not (0.0 <= tol < 1.0):
        raise ValueError(f"tol must be in [0, 1), got {tol}")
    return tol


# --------------------------------------------------------------------------- facet normals


@cache
def _subsets(k: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """All p-subsets of range(k) as a (C(k, p), p) index array, and their complements
    (C(k, p), k − p); computed once per (k, p)."""
    rows = list(itertools.combinations(range(k), p))
    sub = np.array(rows, dtype=np.intp).reshape(len(rows), p)
    mask = np.ones((len(rows), k), dtype=bool)
    mask[np.arange(len(rows))[:, None], sub] = False
    rest = np.nonzero(mask)[1].reshape(len(rows), k - p)
    sub.setflags(write=False)
    rest.setflags(write=False)
    return sub, rest


@cache
def _minor_columns(q: int) -> tuple[np.ndarray, np.ndarray]:
    """For each j < q, the columns of a (q−1) × q matrix left after deleting column j,
    and the cofactor signs (−1)^j."""
    keep = np.array([[i for i in range(q) if i != j] for j in range(q)], dtype=np.intp)
    signs = np.where(np.arange(q) % 2 == 0, 1.0, -1.0)
    keep.setflags(write=False)
    signs.setflags(write=False)
    return keep, signs


def _cofactors(X: np.ndarray) -> np.ndarray:
    """Generalised cross products of a stack X (K, p, p+1): u_j = (−1)^j det X_{:, (j)},
    the vector orthogonal to the p rows of each X with ‖u‖ = their p-volume."""
    K, p, _ = X.shape
    if p == 0:
        return np.ones((K, 1))
    if p == 1:
        return X[:, 0, ::-1] * _ALTERNATING
    if p == 2:
        # The ordinary cross product, spelled out: np.cross costs more than this.
        a, b = X[:, 0], X[:, 1]
        return np.stack(
            (
                a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
            ),
            axis=1,
        )
    keep, signs = _minor_columns(p + 1)
    # minors[s, j] = X[s] without column j, a p × p matrix; all dets in one batched call.
    return np.linalg.det(X[:, :, keep].transpose(0, 2, 1, 3)) * signs


def _primal_normals(H: np.ndarray, tol: float, svd: bool) -> np.ndarray:
    """Unit normals of the hyperplanes spanned by (r−1)-subsets of the unit columns of H (r, k),
    leaving out the degenerate subsets (unit-generator volume <= tol); duplicates remain."""
    r, k = H.shape
    rows = H.T[_subsets(k, r - 1)[0]]  # (K, r−1, r): each subset's generators as rows
    if svd:
        # The right singular vector of the zero singular value is the normal; the product
        # of the r−1 singular values is the subset's volume.
        _, s, Vt = np.linalg.svd(rows, full_matrices=True)
        return Vt[s.prod(axis=1) > tol, -1, :]
    U = _cofactors(rows)
    volume = np.sqrt(np.einsum("ij,ij->i", U, U))
    ok = volume > tol
    return U[ok] / volume[ok, None]


def _dual_normals(
    G: np.ndarray, norms: np.ndarray, Q: np.ndarray, s: np.ndarray, Vt: np.ndarray, r: int, tol
) -> np.ndarray:
    """The same normals as :func:`_primal_normals`, from the null space of G instead.

    With the SVD G = Q_r diag(s) V_r^T (G is m × k of rank r) and Z (k × (k−r)) an
    orthonormal basis of ker G, the normal ν of the hyperplane spanned by the subset S
    satisfies G^T ν ∝ x, where x vanishes on S and lies in the row space (Z^T x = 0): on
    the complement E of S, x_E is the generalised cross product of the rows Z_E, a stack
    of (k−r+1) × (k−r) matrices, and ν ∝ (G⁺)^T x. For a 6 × 7 Jacobian that is a
    closed form in the single null vector z, x_E = (z_j, −z_i) for E = {i, j}, instead
    of 21 × 6 determinants of 5 × 5 minors.

    Jacobi's complementary-minor identity for the orthogonal [V_r Z] gives
    ‖(G⁺)^T x‖ = vol(G_S) / Π s, hence the unit-generator volume of S used to skip
    degenerate subsets.
    """
    k = G.shape[1]
    sub, rest = _subsets(k, r - 1)
    Wt = (Vt[:r].T / s[:r]) @ Q[:, :r].T  # (k, m) = G⁺, so rows of Wt[E] are columns of G⁺ᵀ
    if k - r == 1:  # one null vector z: x_E = (z_j, −z_i) on E = {i, j}, spelled out
        z = Vt[r]
        i, j = rest[:, 0], rest[:, 1]
        U = z[j, None] * Wt[i] - z[i, None] * Wt[j]
    else:
        Z = Vt[r:].T  # (k, k − r)
        x = _cofactors(Z[rest].transpose(0, 2, 1))  # (K, k − r + 1): x on the complement E
        U = np.einsum("ke,kem->km", x, Wt[rest])
    length = np.sqrt(np.einsum("ij,ij->i", U, U))
    volume = length * s[:r].prod() / norms[sub].prod(axis=1)
    ok = volume > tol
    if ok.all():
        return U / length[:, None]
    return U[ok] / length[ok, None]


def _unique_up_to_sign(U: np.ndarray, tol: float) -> np.ndarray:
    """Keep the first of every group of unit rows that agree up to sign within ``tol``."""
    K = U.shape[0]
    if K < 2:
        return U
    # |cos| screens the candidate pairs cheaply; the distance ‖u_i ∓ u_j‖ then decides,
    # because 1 − |cos| ≈ θ²/2 cannot resolve angles below ~1e-8 in double precision.
    screen = 1.0 - 1e-6
    duplicate = np.zeros(K, dtype=bool)
    block = 512  # bounds the memory of the K × K screen for large generator counts
    for start in range(0, K, block):
        cos = U[start : start + block] @ U.T
        close = np.abs(cos) > screen
        if np.count_nonzero(close) == close.shape[0]:
            continue  # only the diagonal: the common case, no parallel normals
        i, j = np.nonzero(close)
        later = j > i + start  # pairs i < j: the first of a group is kept
        i, j = i[later], j[later]
        sign = np.sign(cos[i, j])[:, None]
        dist = np.linalg.norm(U[i + start] - sign * U[j], axis=1)
        duplicate[j[dist <= tol]] = True
    return U[~duplicate]


# The common case, a full-dimensional set (a 6 × 7 Jacobian away from singularities), is
# computed in one compiled call: at 1 kHz the cost of the numpy version is its ~30 calls,
# each paying for its own dispatch and a cold cache, not their arithmetic.
_COMPILED_MAX_SUBSETS = 2048  # the duplicate screen is quadratic in the number of normals


def _compiled_applies(m: int, k: int, method: str) -> bool:
    """Whether :func:`_full_rank_normals` is tried for k generators in R^m."""
    return method == "auto" and k >= m >= 2 and math.comb(k, m - 1) <= _COMPILED_MAX_SUBSETS


_EPS = float(np.finfo(float).eps)


# The closed form is used while σ_min/σ_max > 1e-2 (proven by the Cholesky bound as
# 1/‖L⁻¹‖_F² > 1e-4 tr(G Gᵀ)): it goes through (G Gᵀ)⁻¹, whose rounding grows with the
# square of the condition number. A subset whose unit generators span less volume than
# 1e-3 is eliminated instead (its normal is the sensitive one).
_CLOSED_FORM_RATIO = 1e-4
_CLOSED_FORM_VOLUME = 1e-3


@njit(cache=True)
def _full_rank_normals(G, tol, sub):
    """``(ok, F)``: the unit facet normals of Σ_i [−1, 1] g_i, duplicates up to sign removed,
    for generators G (m × k) of rank m none of which is negligible (‖g‖ > tol·max‖g‖), or
    ``ok = False`` (F empty) otherwise or when the rank is not certainly m; ``sub`` is
    :func:`_subsets` (k, m − 1)[0].

    Rank: with L the Cholesky factor of G Gᵀ, σ_min² >= 1/‖L⁻¹‖_F² and σ_max² <= tr(G Gᵀ),
    so 1/‖L⁻¹‖_F² > tol² tr(G Gᵀ) proves σ_min > tol σ_max, the SVD's full-rank test. The
    test asks 4 tol² plus the rounding of G Gᵀ and of its factor, so for tol below ~1e-7
    it only accepts sets far from flat; the caller decides every other case by SVD. Normals:
    for each subset, the null vector x of the (m−1) × m matrix of its unit generators
    (Gaussian elimination with complete pivoting); the generalised cross product is
    det(U₁)·x, so the subset's volume is |det U₁|·‖x‖, compared with ``tol`` as in
    :func:`_primal_normals`. With k = m + 1 and σ_min/σ_max provably above 1e-2, each
    subset's normal comes in closed form from the kernel of G instead
    (:func:`_nullity_one`; the same vector, sign included), unless the subset is nearly
    flat. Duplicates: as :func:`_unique_up_to_sign`.
    """
    m, k = G.shape
    empty = np.zeros((0, m))
    norms = np.empty(k)
    trace = 0.0
    for j in range(k):
        s = 0.0
        for i in range(m):
            s += G[i, j] * G[i, j]
        trace += s
        norms[j] = math.sqrt(s)
    # a generator shorter than tol·max‖g‖ counts as zero (_reduce_generators drops it)
    if not norms.min() > tol * norms.max():
        return False, empty
    ok, L = cholesky(gram(G))  # G Gᵀ
    if not ok:
        return False, empty
    Linv = lower_inverse(L)
    fro2 = (Linv**2).sum()
    # The computed factor is exact for G Gᵀ + E with ‖E‖ <~ (k + m) ε tr(G Gᵀ) (forming the
    # product, then Cholesky): that much of the bound may be rounding, so it must exceed it.
    if not 1.0 / fro2 > (4.0 * tol * tol + 8.0 * (k + m) * _EPS) * trace:
        return False, empty
    n_sub = sub.shape[0]
    F = np.empty((n_sub, m))
    R = np.empty((m - 1, m))
    perm = np.empty(m, dtype=np.int64)
    x = np.empty(m)
    # One generator more than dimensions (the Panda's 6 × 7 J) and well conditioned: each
    # normal in closed form (:func:`_nullity_one`) unless its subset is nearly flat.
    closed = k == m + 1 and 1.0 / fro2 > _CLOSED_FORM_RATIO * trace
    if closed:
        z, Y, minors_norm = _nullity_one(G, Linv)
        left_out = np.empty(2, dtype=np.int64)
        in_subset = np.empty(k, dtype=np.bool_)
        u = np.empty(m)
        volume_min = max(_CLOSED_FORM_VOLUME, 2.0 * tol)
    count = 0
    for t in range(n_sub):
        if closed:
            in_subset[:] = False
            product = 1.0
            for a in range(m - 1):
                in_subset[sub[t, a]] = True
                product *= norms[sub[t, a]]
            n = 0
            for c in range(k):
                if not in_subset[c]:
                    left_out[n] = c
                    n += 1
            i, j = left_out[0], left_out[1]
            length = 0.0
            for r in range(m):
                u[r] = z[j] * Y[r, i] - z[i] * Y[r, j]
                length += u[r] * u[r]
            length = math.sqrt(length)
            # the unit generators' generalised cross product is ±‖D‖ u / Π‖g_s‖
            if minors_norm * length / product > volume_min:
                above = 0  # generators of the subset after i: the sign of det[g_S, g_i]
                for a in range(m - 1):
                    if sub[t, a] > i:
                        above += 1
                scale = (1.0 if (above + j) % 2 == 0 else -1.0) / length
                for r in range(m):
                    F[count, r] = u[r] * scale
                count += 1
                continue
        for a in range(m - 1):
            g = sub[t, a]
            for i in range(m):
                R[a, i] = G[i, g] / norms[g]
        for i in range(m):
            perm[i] = i
        det = 1.0
        for c in range(m - 1):
            big, pi, pj = 0.0, c, c
            for i in range(c, m - 1):
                for j in range(c, m):
                    v = abs(R[i, perm[j]])
                    if v > big:
                        big, pi, pj = v, i, j
            if big == 0.0:
                det = 0.0
                break
            if pi != c:
                for j in range(m):
                    R[c, j], R[pi, j] = R[pi, j], R[c, j]
                det = -det
            if pj != c:
                perm[c], perm[pj] = perm[pj], perm[c]
                det = -det
            pivot = R[c, perm[c]]
            det *= pivot
            for i in range(c + 1, m - 1):
                f = R[i, perm[c]] / pivot
                for j in range(c + 1, m):
                    R[i, perm[j]] -= f * R[c, perm[j]]
        if det == 0.0:
            continue
        x[perm[m - 1]] = 1.0
        for c in range(m - 2, -1, -1):
            s = 0.0
            for j in range(c + 1, m):
                s += R[c, perm[j]] * x[perm[j]]
            x[perm[c]] = -s / R[c, perm[c]]
        length = 0.0
        for i in range(m):
            length += x[i] * x[i]
        length = math.sqrt(length)
        if abs(det) * length > tol:
            scale = (1.0 if det > 0.0 else -1.0) / length
            for i in range(m):
                F[count, i] = x[i] * scale
            count += 1
    keep = np.ones(count, dtype=np.bool_)
    screen = 1.0 - 1e-6
    for i in range(count):
        for j in range(i + 1, count):
            cos = 0.0
            for c in range(m):
                cos += F[i, c] * F[j, c]
            if abs(cos) > screen:
                sign = 1.0 if cos > 0.0 else -1.0
                dist = 0.0
                for c in range(m):
                    e = F[i, c] - sign * F[j, c]
                    dist += e * e
                if math.sqrt(dist) <= tol:
                    keep[j] = False
    return True, F[:count][keep]


@njit(cache=True)
def _determinant(A):
    """det A by Gaussian elimination with partial pivoting (A is overwritten)."""
    n = A.shape[0]
    det = 1.0
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(A[i, c]) > abs(A[p, c]):
                p = i
        if A[p, c] == 0.0:
            return 0.0
        if p != c:
            for j in range(n):
                A[c, j], A[p, j] = A[p, j], A[c, j]
            det = -det
        det *= A[c, c]
        for i in range(c + 1, n):
            f = A[i, c] / A[c, c]
            for j in range(c + 1, n):
                A[i, j] -= f * A[c, j]
    return det


def nullity_one(G) -> tuple[np.ndarray, np.ndarray, float]:
    """``(z, Y, ‖D‖)`` of :func:`_nullity_one` in numpy: ``D_c`` the minors of G without
    column c, ``z_c = (−1)^c D_c / ‖D‖`` (Cramer: it spans ker G) and
    ``Y = (G Gᵀ)⁻¹ G``. The readable twin of the compiled kernel."""
    G = np.asarray(G, dtype=float)
    k = G.shape[1]
    D = np.array([np.linalg.det(np.delete(G, c, axis=1)) for c in range(k)])
    norm = float(np.linalg.norm(D))
    z = D * (-1.0) ** np.arange(k) / norm
    return z, np.linalg.solve(G @ G.T, G), norm


@njit(cache=True)
def _nullity_one(G, Linv):
    """``(z, Y, ‖D‖)`` for G (m × (m + 1)) of rank m, ``Linv`` = L⁻¹ of G Gᵀ = L Lᵀ.

    D_c = det(G without column c); z_c = (−1)^c D_c / ‖D‖ spans ker G (Cramer), and
    ‖D‖² = det(G Gᵀ) (Cauchy–Binet). With Y = (G Gᵀ)⁻¹ G, the normal of the subset that
    leaves out g_i and g_j (i < j) is u = z_j Y_i − z_i Y_j: u ⊥ g_s for every other s,
    since Gᵀu = z_j e_i − z_i e_j + (z_i z_j − z_j z_i) z = z_j e_i − z_i e_j (GᵀY = I − z zᵀ).
    Its generalised cross product det[g_S, ·] is (−1)^(n_i + j) ‖D‖ u, n_i the number
    of subset generators after g_i: both give g_i the value (−1)^(n_i) D_j."""
    m, k = G.shape
    A = np.empty((m, m))
    D = np.empty(k)
    for c in range(k):
        for r in range(m):
            col = 0
            for cc in range(k):
                if cc != c:
                    A[r, col] = G[r, cc]
                    col += 1
        D[c] = _determinant(A)
    norm = math.sqrt((D * D).sum())
    z = np.empty(k)
    for c in range(k):
        z[c] = (D[c] if c % 2 == 0 else -D[c]) / norm
    # Y = (G Gᵀ)⁻¹ G = L⁻ᵀ (L⁻¹ G), L⁻¹ lower triangular (loops: G may be any view)
    T = np.zeros((m, k))
    for r in range(m):
        for p in range(r + 1):
            for c in range(k):
                T[r, c] += Linv[r, p] * G[p, c]
    Y = np.zeros((m, k))
    for r in range(m):
        for p in range(r, m):
            for c in range(k):
                Y[r, c] += Linv[p, r] * T[p, c]
    return z, Y, norm


@njit(cache=True)
def _full_rank_family(A, tol, sub):
    """``(ok, C, [FA; |FA|])`` of :class:`ZonotopeFamily` for a full-rank A with no zero
    column, C = [F; −F], in one call (see :func:`_full_rank_normals`): two arrays, so two
    boxed returns (F is the first half of C)."""
    full, F = _full_rank_normals(A, tol, sub)
    f = F.shape[0]
    C = np.empty((2 * f, F.shape[1]))
    C[:f] = F
    C[f:] = -F
    FA = np.empty((2, f, A.shape[1]))
    FA[0] = F @ A
    FA[1] = np.abs(FA[0])
    return full, C, FA


class _Reduced(NamedTuple):
    c: np.ndarray  # (m,) centre
    G: np.ndarray  # (m, n) all generators (zero ones included)
    Gk: np.ndarray  # (m, k) the nonzero generators
    B: np.ndarray  # (m, r) orthonormal basis of span G
    N: np.ndarray  # (m, m − r) orthonormal basis of its complement
    F: np.ndarray  # (f, m) unit facet normals, one per ± pair


def _reduce(A, lo, hi, b, tol: float, method: str) -> _Reduced:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    tol = _check_tol(tol)
    c, G = zonotope_generators(A, lo, hi, b)
    return _reduce_generators(c, G, tol, method)


def _reduce_generators(
    c: np.ndarray, G: np.ndarray, tol: float, method: str, tried: bool = False
) -> _Reduced:
    """``tried``: the compiled full-rank path already declined ``G`` (it is tried again
    only on the nonzero columns, when some column was zero)."""
    m = G.shape[0]
    norms = np.sqrt(np.einsum("ij,ij->j", G, G))
    big = norms.max()
    nonzero = norms > tol * big
    if big == 0.0:
        return _Reduced(c, G, G[:, :0], np.zeros((m, 0)), np.eye(m), np.zeros((0, m)))
    Gk = G
    if not nonzero.all():
        Gk, norms = G[:, nonzero], norms[nonzero]
    k = Gk.shape[1]
    if not (tried and Gk is G) and _compiled_applies(m, k, method):
        full, F = _full_rank_normals(Gk, tol, _subsets(k, m - 1)[0])
        if full:
            return _Reduced(c, G, Gk, np.eye(m), np.zeros((m, 0)), F)
    Q, s, Vt = np.linalg.svd(Gk, full_matrices=True)
    r = int(np.count_nonzero(s > tol * s[0]))
    B = Q[:, :r]
    if r == 1:
        F = B.T  # a segment: its direction is the only normal within the span
    elif method == "auto" and k - r < r - 1:
        F = _dual_normals(Gk, norms, Q, s, Vt, r, tol)
    elif r == m:
        F = _primal_normals(Gk / norms, tol, method == "svd")
    else:
        H = B.T @ Gk  # the generators in the r coordinates of their span
        hn = np.sqrt(np.einsum("ij,ij->j", H, H))
        # A generator almost orthogonal to the span is noise once projected: drop it.
        keep = hn > tol * hn.max()
        F = _primal_normals(H[:, keep] / hn[keep], tol, method == "svd") @ B.T
    return _Reduced(c, G, Gk, B, Q[:, r:], _unique_up_to_sign(F, tol))


# --------------------------------------------------------------------------- public API


def zonotope_hrep(A, lo, hi, b=None, *, tol: float = 1e-9, method: str = "auto"):
    """``(C, d)`` with {y : C y <= d} = {A x + b : lo <= x <= hi} (5.1 → 5.2), exactly.

    ``A`` is (m, n), ``lo``/``hi`` are (n,) (or scalars) with ``lo <= hi`` (zero-width
    intervals allowed), ``b`` is (m,) or None. Returns float arrays ``C`` (k, m) with unit
    rows and ``d`` (k,), ordered [facets; −facets; equalities; −equalities] (see the module
    docstring): 42 rows for a generic 6 × 7 Jacobian; for a set of dimension r < m, the
    last 2(m − r) rows are the pairs ±N^T y <= ±N^T c that pin y to its affine span.

    ``tol`` is the relative tolerance of the rank decisions. ``method`` only changes how
    the normal of each (r−1)-subset of generators is computed, not the set:

    - ``"auto"`` (default): a set that is provably full-dimensional (a Cholesky bound,
      see :func:`_full_rank_normals`) gets the subsets' normals in one compiled call;
      otherwise the SVD decides the rank and the normals are generalised cross products
      of the subsets' generators ((r−1) × (r−1) minors), or, when the null space of the
      generators is smaller (n − r < r − 1, e.g. 6 × 7), of the complementary rows of its
      basis ((n−r) × (n−r) minors: a closed form for 6 × 7). Minors up to 2 × 2 are
      spelled out.
    - ``"cofactor"``: always the subsets' generators, batched determinants.
    - ``"svd"``: always the subsets' generators, batched SVD.
    """
    z = _reduce(A, lo, hi, b, tol, method)
    return _rows(z.F, z.N.T, z.G, z.c)


def _rows(F, N, G, c):
    width = np.abs(F @ G).sum(axis=1)  # Σ_i |u·g_i|, over every generator: Z ⊆ the result
    u_c = F @ c
    n_c = N @ c
    C = np.concatenate((F, -F, N, -N))
    d = np.concatenate((u_c + width, width - u_c, n_c, -n_c))
    return C, d


class ZonotopeFamily:
    """The zonotopes {A x + b : lo <= x <= hi} of one ``A`` for any boxes of positive widths.

    A facet normal is orthogonal to a spanning subset of generators, and scaling a
    generator (a column of A by its half-width) changes neither which subsets span nor
    their normal: the normals depend on A alone. This computes them once (with unit
    widths) and gives each box its rows with one product, so the twist, acceleration and
    jerk capacities of one Jacobian (5.15–5.17) share the expensive part. ``hrep`` equals
    :func:`zonotope_hrep` for any ``lo < hi`` up to the rank decisions of ``tol``, which
    are taken on the columns of A rather than on the scaled generators.
    """

    def __init__(self, A, *, tol: float = 1e-9, method: str = "auto"):
        A = _as_array(A, "A", 2)
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        if 0 in A.shape:
            raise ValueError(f"A must have at least one row and one column, got shape {A.shape}")
        tol = _check_tol(tol)
        self.A = A
        m, n = A.shape
        tried = _compiled_applies(m, n, method)
        if tried:
            full, C, FA = _full_rank_family(A, tol, _subsets(n, m - 1)[0])
            if full:  # the common case in one compiled call, the same rows as below
                self._F, self._N, self._C = C[: C.shape[0] // 2], C[:0], C
                self._FA, self._absFA = FA[0], FA[1]
                self._C.setflags(write=False)
                self._NA = None
                return
        # unit widths: the generators are the columns of A, centred at 0
        z = _reduce_generators(np.zeros(m), A, tol, method, tried=tried)
        self._F, self._N = z.F, z.N.T
        # every box shares the rows: only the offsets depend on it, through F A and N A.
        # Ordered [F; N; −F; −N] (not zonotope_hrep's order): the first half negated is the
        # second, the ``pairs`` layout of the MPC's Polyhedron (two-sided rows).
        full = self._N.shape[0] == 0  # the common case (a full-rank Jacobian): no N
        self._C = np.concatenate((z.F, -z.F) if full else (z.F, self._N, -z.F, -self._N))
        self._C.setflags(write=False)
        self._FA = z.F @ A
        self._absFA = np.abs(self._FA)
        self._NA = None if full else self._N @ A

    def hrep(self, lo, hi, b=None) -> tuple[np.ndarray, np.ndarray]:
        """``(C, d)`` of {A x + b : lo <= x <= hi}; every interval must have width > 0."""
        c, G = zonotope_generators(self.A, lo, hi, b)
        if not (np.asarray(hi) > np.asarray(lo)).all():
            raise ValueError(
                "ZonotopeFamily.hrep: every interval needs lo < hi (zero widths "
                "drop generators: use zonotope_hrep)"
            )
        return _rows(self._F, self._N, G, c)

    def _hrep_valid(self, lo: np.ndarray, hi: np.ndarray, b=None):
        """:meth:`hrep` for finite (n,) bounds with ``lo < hi`` and ``b`` None or (m,),
        already checked by the caller (the per-tick capacity sources). ``C`` is the
        family's (read-only) array, the same for every box, with rows [F; N; −F; −N]
        (the same set as :meth:`hrep`'s, in another order): Σ_i |u·g_i| = |F A| (hi − lo)/2
        and u·c = F A (lo + hi)/2 (+ u·b)."""
        return self._box_rows(0.5 * (hi - lo), 0.5 * (hi + lo), b)

    def _box_rows(self, half: np.ndarray, mid: np.ndarray | None, b=None):
        """:meth:`_hrep_valid` for the box of half-widths ``half`` > 0 around ``mid``
        (None: the origin, a symmetric box)."""
        if self._NA is None and b is None:  # full-dimensional, no bias: one compiled call
            return self._C, _box_offsets(
                self._FA, self._absFA, half, _NO_MID if mid is None else mid
            )
        width = self._absFA @ half
        if mid is None and b is None:
            zero = np.zeros(self._NA.shape[0])
            return self._C, np.concatenate((width, zero, width, zero))
        u_c = self._FA @ mid if mid is not None else np.zeros(width.shape[0])
        if b is not None:
            u_c = u_c + self._F @ b
        if self._NA is None:
            return self._C, np.concatenate((u_c + width, width - u_c))
        n_c = self._NA @ mid if mid is not None else np.zeros(self._NA.shape[0])
        if b is not None:
            n_c = n_c + self._N @ b
        return self._C, np.concatenate((u_c + width, n_c, width - u_c, -n_c))


_NO_MID = np.zeros(0)  # a symmetric box of _box_offsets


@njit(cache=True)
def _box_offsets(FA, absFA, half, mid):
    """``[F A mid + |F A| half; |F A| half − F A mid]`` (``mid`` empty: the origin), the
    offsets of a full-dimensional family's rows [F; −F] for the box around ``mid``."""
    f, n = FA.shape
    d = np.empty(2 * f)
    for i in range(f):
        w = 0.0
        c = 0.0
        for j in range(n):
            w += absFA[i, j] * half[j]
            if mid.shape[0]:
                c += FA[i, j] * mid[j]
        d[i] = c + w
        d[f + i] = w - c
    return d


def box_offsets(FA, half, mid=None) -> np.ndarray:
    """``[F A mid + |F A| half; |F A| half − F A mid]`` for the box ``mid ± half``
    (``mid`` None: the origin): the readable twin of the compiled :func:`_box_offsets`."""
    width = np.abs(FA) @ half
    centre = FA @ mid if mid is not None else np.zeros_like(width)
    return np.concatenate((centre + width, width - centre))


def zonotope_support(A, lo, hi, u, b=None) -> np.ndarray | float:
    """Support function h_Z(u) = max_{y ∈ Z} u·y = u·c + Σ_i |u·g_i| of Z = {A x + b}.

    ``u`` is one direction (m,) (returns a float) or a stack (k, m) (returns (k,)).
    """
    c, G = zonotope_generators(A, lo, hi, b)
    u = np.asarray(u, dtype=float)
    if u.shape[-1:] != (c.shape[0],) or u.ndim > 2:
        raise ValueError(f"u must have shape ({c.shape[0]},) or (k, {c.shape[0]}), got {u.shape}")
    if not np.isfinite(u).all():
        raise ValueError("u has non-finite entries")
    h = u @ c + np.abs(u @ G).sum(axis=-1)
    return float(h) if u.ndim == 1 else h


def zonotope_vertices(A, lo, hi, b=None, *, tol: float = 1e-9) -> np.ndarray:
    """The vertices (p, m) of Z = {A x + b : lo <= x <= hi}, for tests and plots.

    Enumerates the 2^k corners c + Σ ±g_i of the k nonzero generators (k <= 12) and keeps
    those where the active facets of :func:`zonotope_hrep` span the set's dimension r
    (the definition of a vertex of a polytope given by all its facets). A point (r = 0)
    has one vertex, a segment two. Rows are exact corners, in no particular order.
    """
    z = _reduce(A, lo, hi, b, tol, "auto")
    k = z.Gk.shape[1]
    if k == 0:
        return z.c[None, :].copy()
    if k > _MAX_VERTEX_GENERATORS:
        raise ValueError(
            f"zonotope_vertices enumerates 2^n corners: {k} nonzero generators is more "
            f"than {_MAX_VERTEX_GENERATORS}"
        )
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=k)))
    corners = z.c + signs @ z.Gk.T  # (2^k, m)
    F = z.F
    width = np.abs(F @ z.G).sum(axis=1)
    slack = np.abs(corners @ F.T - z.c @ F.T)  # |u·(v − c)| <= Σ|u·g| with equality on ±u facets
    scale = np.abs(z.Gk).sum()
    active = slack >= width - max(tol, 64 * np.finfo(float).eps) * scale
    r = z.B.shape[1]
    if r == 1:
        return corners[active[:, 0]]
    Fr = F @ z.B  # normals in the r coordinates of the span
    rank = np.linalg.matrix_rank(active[:, :, None] * Fr[None, :, :])
    return corners[rank == r]
