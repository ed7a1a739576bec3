"""Actuation capacities as polytopes on the MPC's twist, acceleration and jerk (5.3–5.17, 5.91).

The joint-space constraints (5.3), projected through the body Jacobian J = [J_l; J_a] (5.7),
give the feasible body twists, twist derivatives and their derivatives (5.4–5.6):

    P_{v|Q̇}   = {J q̇ : q̇ ∈ Q̇}                                             (5.15)
    P_{v̇|Q̈}   = {J q̈ + B_v̇ : q̈ ∈ Q̈},  B_v̇ = J̇ q̇_k                        (5.16)
    P_{v̈|Q⃛}   = {J q⃛ + B_v̈ : q⃛ ∈ Q⃛}                                       (5.17)

each the affine image of a box (5.1), i.e. a zonotope, turned into ``C y <= d`` (5.2) by
:func:`~drake_lmpc.workspace.polytopes.zonotope_hrep`. The biases are set to zero (5.11)
unless asked for (acceleration only: J̇q̇ comes from the model; the jerk bias needs J̈ and
the measured q̈, which nothing here measures). The velocity box may be scaled by
R_q̇ ∈ [0, 1] (5.91–5.92) to modulate the planned speed without touching the tracker.

**Translation only** (5.12–5.14): the linear part feasible while the angular part is held
at zero, {J_l q̇ : J_a q̇ = 0, q̇ ∈ Q̇}. With N an orthonormal basis of ker J_a (7 − 3 = 4
columns away from singularities) every such q̇ is N z, so the set is the image under J_l N
of the polytope {z : lo <= N z <= hi}, which is not a zonotope any more. Its vertices are
enumerated (k joints at a bound, every choice solved in one batched call), mapped to R³, and their
convex hull (Qhull) gives the rows on the linear part; the angular part is pinned by the
pairs ±ω_i <= 0. With the bias kept, it is added to the linear part only, as written in
(5.13): the angular bias J̇_a q̇ is not compensated (ω̇ = J_a q̈ + J̇_a q̇ is not exactly 0).

Every source returns a :class:`~drake_lmpc.mpc.ConstraintSet` on the variables of the
end effector's body frame, the frame of the body Jacobian and of the MPC (5.64–5.67).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from itertools import combinations, product

import numpy as np
from scipy.spatial import ConvexHull

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet, Polyhedron, paired_rows
from ..robot import FRANKA_LIMITS, FrankaLimits, PandaDynamics, damped_pinv
from .base import Measurement
from .polytopes import ZonotopeFamily, zonotope_hrep

__all__ = [
    "AccelerationCapacity",
    "JerkCapacity",
    "NonKernelTwistLimit",
    "TwistCapacity",
    "capacity_hrep",
    "capacity_polyhedron",
    "points_hrep",
    "translational_capacity_hrep",
]

# Relative rank tolerance of the polytopes: above the MPC's feasibility tolerance so that a
# set thinner than the solver can resolve is flattened rather than kept ill-conditioned
# (see the polytopes module docstring, "Conditioning").
DEFAULT_TOL = 1e-6


# --------------------------------------------------------------------------- the math


def capacity_hrep(J, lo, hi, bias=None, *, tol: float = DEFAULT_TOL):
    """``(C, d)`` of {J x + bias : lo <= x <= hi} (5.15–5.17), unit rows, exact (5.2).

    The facet normals depend on J alone (:class:`ZonotopeFamily`): the twist,
    acceleration and jerk capacities of one measured Jacobian compute them once."""
    P = capacity_polyhedron(J, lo, hi, bias, tol=tol)
    return P.C, P.d


def capacity_polyhedron(J, lo, hi, bias=None, *, tol: float = DEFAULT_TOL) -> Polyhedron:
    """:func:`capacity_hrep` as a :class:`~drake_lmpc.mpc.Polyhedron` with its pairs."""
    J = np.asarray(J, dtype=float)
    lo_b, hi_b = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    fast = (
        J.ndim == 2
        and lo_b.shape == hi_b.shape == (J.shape[1],)
        and (bias is None or np.shape(bias) == (J.shape[0],))
        and (hi_b > lo_b).all()
        # one sum is finite only if every entry is (an inf or a NaN anywhere gives inf/NaN)
        and math.isfinite(lo_b.sum() + hi_b.sum() + J.sum())
    )
    if not fast:  # zero widths, or input for zonotope_hrep to check and name
        C, d = zonotope_hrep(J, lo, hi, bias, tol=tol)  # checks its input, or raises
        return Polyhedron._of_valid(C, d, paired_rows(C))
    b = None if bias is None else np.asarray(bias, dtype=float)
    C, d = _family(J, tol)._hrep_valid(lo_b, hi_b, b)
    return Polyhedron._of_valid(C, d, C.shape[0] // 2)  # the family's rows: [A; −A]


def _family(J: np.ndarray, tol: float) -> ZonotopeFamily:
    """The :class:`ZonotopeFamily` of J (it checks J), shared by the sets of one tick."""
    key = (J.shape, J.tobytes(), tol)
    family = _FAMILIES.get(key)
    if family is None:
        if len(_FAMILIES) >= 4:  # a few recent Jacobians: one tick asks about one
            _FAMILIES.pop(next(iter(_FAMILIES)))
        family = _FAMILIES[key] = ZonotopeFamily(J, tol=tol)
    return family


def _box_capacity(J, half: np.ndarray, mid: np.ndarray | None, bias, tol: float) -> Polyhedron:
    """{J x + bias : |x − mid| <= half} (``mid`` None: the origin) for finite half-widths
    ``half`` > 0 that the caller has checked: the family's rows, the box as it is."""
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[1] != half.shape[0]:
        lo, hi = (-half, half) if mid is None else (mid - half, mid + half)
        return capacity_polyhedron(J, lo, hi, bias, tol=tol)  # names the shape
    C, d = _family(J, tol)._box_rows(half, mid, bias)
    return Polyhedron._of_valid(C, d, C.shape[0] // 2)


_FAMILIES: dict = {}


@cache
def _joint_subsets(n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """All k-subsets of range(n) (C(n, k), k) and the 2^k corners of {0, 1}^k (2^k, k)."""
    s = np.array(list(combinations(range(n), k)), dtype=np.intp).reshape(-1, k)
    bits = np.array(list(product((0.0, 1.0), repeat=k))).reshape(-1, k)
    s.setflags(write=False)
    bits.setflags(write=False)
    return s, bits


def _box_section_vertices(N: np.ndarray, lo, hi, tol: float) -> np.ndarray:
    """Vertices of the bounded polytope {z : lo <= N z <= hi} (N is n × k, rank k).

    A vertex is where k linearly independent planes are active; the two planes of one
    row (its lower and upper bound) are parallel, so a vertex is k distinct rows S each
    at one of its bounds: z = N_S⁻¹ x_S with x_S a corner of [lo_S, hi_S]. That is
    C(n, k) inverses (35 4 × 4 for the Panda) and 2^k corners each, one batched call;
    the solutions inside the box (within ``tol`` of its size) are the vertices.
    Degenerate vertices repeat; that is harmless for the hull.
    """
    n, k = N.shape
    if k == 0:
        return np.zeros((1, 0))
    S, bits = _joint_subsets(n, k)
    M = N[S]  # (K, k, k)
    # N has orthonormal columns, so its rows have norm <= 1 and |det| measures how far a
    # subset is from singular (a joint that does not move in the section, say).
    ok = np.abs(np.linalg.det(M)) > 1e-10
    S, inv = S[ok], np.linalg.inv(M[ok])
    X = lo[S][:, None, :] + (hi - lo)[S][:, None, :] * bits  # (K, 2^k, k) corners
    Z = np.einsum("sij,scj->sci", inv, X).reshape(-1, k)
    slack = tol * max(float(np.abs(hi - lo).max()), 1e-300)
    y = Z @ N.T
    return Z[((y >= lo - slack) & (y <= hi + slack)).all(axis=1)]


def _affine_basis(P: np.ndarray, size: float, tol: float):
    """Centre ``c``, orthonormal basis ``B`` (m × r) of the affine span of the points ``P``
    and ``N`` (m × (m − r)) of its complement; spreads below ``tol·size`` count as flat."""
    c = P.mean(axis=0)
    U, s, Vt = np.linalg.svd(P - c, full_matrices=True)
    r = int(np.count_nonzero(s > tol * size))
    return c, Vt[:r].T, Vt[r:].T


def _hull_normals(Q: np.ndarray) -> np.ndarray:
    """Unit outward facet normals of the full-dimensional hull of the points ``Q`` (p × r)."""
    r = Q.shape[1]
    if r == 1:
        return np.array([[1.0], [-1.0]])
    hull = ConvexHull(Q)
    F = hull.equations[:, :r]
    # Qhull triangulates facets: coplanar triangles repeat a normal.
    _, first = np.unique(np.round(F, 9), axis=0, return_index=True)
    return F[np.sort(first)]


def points_hrep(P: np.ndarray, size: float, tol: float = DEFAULT_TOL):
    """``(C, d)`` of the convex hull of the points ``P`` (p × m), unit rows.

    A hull flatter than ``tol·size`` along some directions lies in the affine span of the
    points; those directions become equality pairs ±nᵀy <= ±nᵀc (as in ``zonotope_hrep``)
    and the facets are computed in the span's coordinates. The offsets are the support
    values of the points along each normal, so the result contains every point.
    """
    m = P.shape[1]
    c, B, N = _affine_basis(P, size, tol)
    F = _hull_normals((P - c) @ B) @ B.T if B.shape[1] else np.zeros((0, m))
    C = np.concatenate((F, N.T, -N.T))
    d = np.concatenate(((P @ F.T).max(axis=0), N.T @ c, -(N.T @ c)))
    return C, d


def translational_capacity_hrep(J, lo, hi, bias=None, *, tol: float = DEFAULT_TOL):
    """``(C, d)`` on the 6-D twist (or its derivatives) of the purely translational set

        {[J_l x + b_l; 0] : J_a x = 0, lo <= x <= hi}                       (5.12–5.14)

    ``J`` is the 6 × n body Jacobian [J_l; J_a], ``bias`` a 6-vector whose linear part shifts
    the set (its angular part is ignored, as in (5.13)). Rows: the hull facets on the linear
    part, then ±ω_i <= 0. The set always contains the bias when lo <= 0 <= hi.
    """
    J = np.asarray(J, dtype=float)
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (J.shape[1],))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (J.shape[1],))
    Jl, Ja = J[:3], J[3:]
    _, s, Vt = np.linalg.svd(Ja)
    rank = int(np.count_nonzero(s > tol * max(s[0], 1e-300))) if s.size else 0
    N = Vt[rank:].T  # (n, k): orthonormal basis of ker J_a
    # {z : lo <= N z <= hi} is bounded because N has orthonormal columns.
    Z = _box_section_vertices(N, lo, hi, tol)
    P = Z @ (Jl @ N).T
    if bias is not None:
        P = P + np.asarray(bias, dtype=float)[:3]
    # The scale of "flat": the widest the linear image of the whole box could be.
    size = max(float(np.abs(Jl).sum(axis=0) @ (0.5 * (hi - lo))), 1e-300)
    Cl, dl = points_hrep(P, size, tol)
    C = np.zeros((Cl.shape[0] + 6, 6))
    C[: Cl.shape[0], :3] = Cl
    C[Cl.shape[0] :, 3:] = np.vstack((np.eye(3), -np.eye(3)))
    return C, np.concatenate((dl, np.zeros(6)))


# --------------------------------------------------------------------------- validation


def _check_limits(cls: str, limits) -> None:
    if not isinstance(limits, FrankaLimits):
        raise ValueError(f"{cls}.limits must be a FrankaLimits, got {type(limits).__name__}")


def _check_flag(cls: str, name: str, value) -> None:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{cls}.{name} must be True or False, got {value!r}")


def _check_unit(cls: str, name: str, value, lo: float, hi: float, closed_hi: bool) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = np.nan
    if not (lo <= x and (x <= hi if closed_hi else x < hi)):
        bracket = "]" if closed_hi else ")"
        raise ValueError(f"{cls}.{name} must be a number in [{lo}, {hi}{bracket}, got {value!r}")
    return x


def _hrep(translation_only: bool, J, hi, bias, tol, positive: bool | None = None) -> Polyhedron:
    """The capacity set of the symmetric box |x| <= hi (the sources' boxes); ``positive``:
    whether every half-width is > 0, when the caller knows it (a source's constant box)."""
    if translation_only:
        return Polyhedron(*translational_capacity_hrep(J, -hi, hi, bias, tol=tol))
    if positive if positive is not None else (hi > 0.0).all():
        b = None if bias is None else np.asarray(bias, dtype=float)
        return _box_capacity(J, hi, None, b, tol)
    return capacity_polyhedron(J, -hi, hi, bias, tol=tol)  # zero widths: a flat set


def _all_positive(hi: np.ndarray) -> bool:
    return bool((hi > 0.0).all())


# --------------------------------------------------------------------------- sources


@dataclass(frozen=True, eq=False)
class TwistCapacity:
    """The feasible body twists P_{v|Q̇'} (5.15, 5.91) → ``ConstraintSet(twist=...)``.

    ``R_qd`` ∈ [0, 1] scales the joint velocity box (5.92); to change it at run time make a
    new source with ``dataclasses.replace(source, R_qd=...)`` (cheap: validation only).
    ``translation_only`` holds the angular twist at zero (5.12). ``tol``: relative rank
    tolerance of the H-representation (flattens sets thinner than that).
    """

    limits: FrankaLimits = FRANKA_LIMITS
    R_qd: float = 1.0
    translation_only: bool = False
    tol: float = DEFAULT_TOL
    name: str = "twist_capacity"

    def __post_init__(self):
        check_fields(self, "TwistCapacity.")
        _check_limits("TwistCapacity", self.limits)
        R = _check_unit("TwistCapacity", "R_qd", self.R_qd, 0.0, 1.0, True)
        object.__setattr__(self, "R_qd", R)
        _check_flag("TwistCapacity", "translation_only", self.translation_only)
        object.__setattr__(self, "tol", _check_unit("TwistCapacity", "tol", self.tol, 0, 1, False))
        object.__setattr__(self, "_hi", R * self.limits.qd_max)
        object.__setattr__(self, "_positive", _all_positive(self._hi))  # R_q̇ = 0: flat

    def constraints(self, m: Measurement) -> ConstraintSet:
        P = _hrep(self.translation_only, m.J, self._hi, None, self.tol, self._positive)
        return ConstraintSet._of_valid(twist=P)


@dataclass(frozen=True, eq=False)
class NonKernelTwistLimit:
    """Twists whose non-kernel joint velocity is in the modulated box → ``ConstraintSet(twist)``.

    P_{v|Q̇'} (5.91) holds the twists that *some* q̇ ∈ Q̇' produces. The joint velocity
    that (5.87)–(5.88) measure is another one: the part of q̇ outside the Jacobian's
    kernel, J⁺J q̇ = J⁺v, the least-squares joint velocity of the twist. Being the least
    2-norm solution, it can leave the box joint by joint while a kernel motion keeps the
    actual q̇ inside, so a plan within P_{v|Q̇'} can read above R_q̇ in (5.88). This set,

        {v : R_q̇ q̇_m <= J⁺ v <= R_q̇ q̇_M},   J⁺ = Jᵀ(JJᵀ + λI)⁻¹              (5.87)

    is the part of P_{v|Q̇'} (J J⁺ = I away from singularities) whose non-kernel joint
    velocity is within R_q̇ of the limits: 2n half-spaces, fewer than the zonotope's 42.
    Near a singularity J⁺ grows and the set shrinks towards the directions the arm can
    still follow: it errs on the slow side. ``damping`` is λ (m², rad²).
    """

    limits: FrankaLimits = FRANKA_LIMITS
    R_qd: float = 1.0
    damping: float = 1e-8
    name: str = "nonkernel_twist_limit"

    def __post_init__(self):
        check_fields(self, "NonKernelTwistLimit.")
        cls = "NonKernelTwistLimit"
        _check_limits(cls, self.limits)
        R = _check_unit(cls, "R_qd", self.R_qd, 0.0, 1.0, True)
        object.__setattr__(self, "R_qd", R)
        lam = _check_unit(cls, "damping", self.damping, 0.0, 1.0, False)
        object.__setattr__(self, "damping", lam)
        hi = R * self.limits.qd_max
        object.__setattr__(self, "_d", np.concatenate((hi, hi)))

    def constraints(self, m: Measurement) -> ConstraintSet:
        J_pinv = damped_pinv(m.J, self.damping)
        return ConstraintSet(twist=Polyhedron(np.vstack((J_pinv, -J_pinv)), self._d, len(J_pinv)))


@dataclass(frozen=True, eq=False)
class AccelerationCapacity:
    """The feasible twist derivatives P_{v̇|Q̈} (5.16) → ``ConstraintSet(acceleration=...)``.

    The bias B_v̇ = J̇q̇ is zero (5.11) unless ``keep_bias``; then it is the body-twist
    bias of ``dynamics.snapshot(q, q̇)`` (a private :class:`~drake_lmpc.robot.PandaDynamics`
    is built when none is given; pass the analyzer's to share its context). A kept bias
    moves the set off the origin, which can make the MPC infeasible (§5.2.3).
    """

    limits: FrankaLimits = FRANKA_LIMITS
    keep_bias: bool = False
    translation_only: bool = False
    dynamics: PandaDynamics | None = None
    tol: float = DEFAULT_TOL
    name: str = "acceleration_capacity"

    def __post_init__(self):
        check_fields(self, "AccelerationCapacity.")
        cls = "AccelerationCapacity"
        _check_limits(cls, self.limits)
        _check_flag(cls, "keep_bias", self.keep_bias)
        _check_flag(cls, "translation_only", self.translation_only)
        if self.dynamics is not None and not isinstance(self.dynamics, PandaDynamics):
            raise ValueError(
                f"{cls}.dynamics must be a PandaDynamics or None, got {type(self.dynamics)}"
            )
        object.__setattr__(self, "tol", _check_unit(cls, "tol", self.tol, 0, 1, False))
        if self.keep_bias and self.dynamics is None:
            object.__setattr__(self, "dynamics", PandaDynamics())
        object.__setattr__(self, "_positive", _all_positive(self.limits.qdd_max))

    def bias(self, m: Measurement) -> np.ndarray | None:
        """B_v̇ = J̇q̇ (body frame, [linear; angular]) or None when it is neglected (5.11)."""
        if not self.keep_bias:
            return None
        return self.dynamics.snapshot(m.q, m.qd).bias

    def constraints(self, m: Measurement) -> ConstraintSet:
        hi = self.limits.qdd_max
        P = _hrep(self.translation_only, m.J, hi, self.bias(m), self.tol, self._positive)
        return ConstraintSet._of_valid(acceleration=P)


@dataclass(frozen=True, eq=False)
class JerkCapacity:
    """The feasible twist second derivatives P_{v̈|Q⃛} (5.17) with B_v̈ = 0 (5.11)
    → ``ConstraintSet(jerk=...)``. The MPC's jerk is the finite difference of its planned
    accelerations (4.42), the variable this set bounds."""

    limits: FrankaLimits = FRANKA_LIMITS
    translation_only: bool = False
    tol: float = DEFAULT_TOL
    name: str = "jerk_capacity"

    def __post_init__(self):
        check_fields(self, "JerkCapacity.")
        _check_limits("JerkCapacity", self.limits)
        _check_flag("JerkCapacity", "translation_only", self.translation_only)
        object.__setattr__(self, "tol", _check_unit("JerkCapacity", "tol", self.tol, 0, 1, False))
        object.__setattr__(self, "_positive", _all_positive(self.limits.qddd_max))

    def constraints(self, m: Measurement) -> ConstraintSet:
        hi = self.limits.qddd_max
        P = _hrep(self.translation_only, m.J, hi, None, self.tol, self._positive)
        return ConstraintSet._of_valid(jerk=P)
