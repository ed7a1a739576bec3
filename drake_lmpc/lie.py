"""SE(3) and SO(3) toolkit in the thesis's conventions.

Tangent vectors and twists are ``[linear; angular]`` = ``[rho; phi]`` (eq. 2.68–2.69);
Drake's ``SpatialVelocity``, ``SpatialAcceleration`` and Jacobian rows are
``[angular; linear]``: :func:`drake_to_thesis` / :func:`thesis_to_drake` are the one place
where the two orders meet.

Poses are 4×4 homogeneous arrays or Drake ``RigidTransform``; every public function that
takes a pose accepts both and checks it with :func:`checked_pose`, the one pose check
(finite, last row and RᵀR within :data:`ORTHONORMAL_TOL`, det R > 0; a pose within the
tolerance is re-orthonormalised), raising ``ValueError`` that says what is wrong.

Closed forms follow Barfoot & Furgale (2014) and Solà et al. (2018). Every coefficient
with a removable singularity at θ = 0 switches to its Taylor series below ``_SMALL``;
``so3_log`` goes through a unit quaternion (Shepperd's method), which stays exact as
θ → π where the ``vee(R − Rᵀ)`` formula loses the axis.

Hot path note: these functions are called every control tick, so they are written for
small fixed sizes in scalar floats, the pose inverse, relative pose, adjoint and pose check
compiled, with no per-call validation beyond the pose check.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialAcceleration, SpatialVelocity

__all__ = [
    "Ad",
    "ad",
    "as_pose",
    "as_rotation",
    "checked_pose",
    "drake_to_thesis",
    "hat",
    "interpolate",
    "is_pose_matrix",
    "lift",
    "me2",
    "retract",
    "right_jacobian",
    "right_jacobian_inv",
    "se3_exp",
    "se3_exp_batch",
    "se3_inverse",
    "se3_log",
    "se3_log_near",
    "so3_exp",
    "so3_left_jacobian",
    "so3_log",
    "so3_right_jacobian",
    "so3_right_jacobian_inv",
    "spatial_acceleration_to_twist",
    "spatial_velocity_to_twist",
    "thesis_to_drake",
    "to_rigid_transform",
    "twist_to_spatial_acceleration",
    "twist_to_spatial_velocity",
    "vee",
]

# Below this angle the closed-form coefficients switch to their Taylor series; the
# truncation errors are O(θ^6) ≈ 1e-18 there, well under double precision. Just above it
# the closed forms lose about eps/θ² (up to 3e-9 relative) to cancellation, which is
# harmless: those coefficients multiply terms of size θ², so the matrices keep ~1e-16.
_SMALL = 1e-3
# Q's coefficients cancel to O(θ^4)–O(θ^5) in their numerators, so their closed forms lose
# about eps/θ^4 and switch to series (kept to θ^6, truncation < 1e-16) much earlier.
_SMALL_Q = 0.1
# Tolerance on ‖RᵀR − I‖∞ and on the last row's deviation from [0, 0, 0, 1] when a pose
# or rotation enters (:func:`checked_pose`): admits 6-decimal and float32 storage.
ORTHONORMAL_TOL = 1e-5
# Within this a pose is taken as it is; beyond, up to ORTHONORMAL_TOL, it is cleaned.
_EXACT_TOL = 1e-12

_I3 = np.eye(3)
_SWAP_HALVES = np.array([3, 4, 5, 0, 1, 2])  # [angular; linear] ↔ [linear; angular]
_I6 = np.eye(6)


# --------------------------------------------------------------------------- inputs


def as_rotation(R, name: str = "R") -> np.ndarray:
    """Return ``R`` (3×3 or ``RotationMatrix``) as a rotation matrix, re-orthonormalised
    like the rotation of a pose (:func:`checked_pose`); a ``ValueError`` says what is
    wrong beyond :data:`ORTHONORMAL_TOL`."""
    if isinstance(R, RotationMatrix):
        R = R.matrix()
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 rotation matrix, got shape {R.shape}")
    X = np.eye(4)
    X[:3, :3] = R
    code, M = _pose_entry(X)
    if code:
        raise ValueError(_pose_problem(code, X, name, rotation_only=True))
    return M[:3, :3].copy()


def as_pose(X, name: str = "X") -> np.ndarray:
    """Return ``X`` (4×4 or ``RigidTransform``) as a validated homogeneous matrix, cleaned
    as :func:`checked_pose` does; a ``ValueError`` names what is wrong and the tolerance."""
    M = _matrix4(X, name)
    code, out = _pose_entry(M)
    if code:
        raise ValueError(_pose_problem(code, M, name))
    return out


def checked_pose(X) -> np.ndarray | None:
    """The one pose check of every entry point (compiled: it runs on every pose that
    enters the 1 kHz loop). ``X`` (4×4 array-like or ``RigidTransform``, which release
    builds of Drake do not check) is a pose when it is finite, its last row is within
    :data:`ORTHONORMAL_TOL` of ``[0, 0, 0, 1]`` and its rotation R has
    ``‖RᵀR − I‖∞ <= ORTHONORMAL_TOL`` and det R > 0. The tolerance admits poses stored
    with 6 decimals (‖RᵀR − I‖ up to ≈ 3e-6) or in float32 (≈ 1e-7) and the round-off of
    ``expm`` or of products of poses. Such a pose comes back cleaned: beyond
    :data:`_EXACT_TOL` the rotation is replaced by the nearest rotation matrix (its polar
    factor) and the last row set to ``[0, 0, 0, 1]``; a pose exact to round-off is returned
    as it is. Anything else gives None (:func:`as_pose` says why)."""
    if isinstance(X, RigidTransform):
        M = X.GetAsMatrix4()
    else:
        M = np.asarray(X, dtype=float)
        if M.shape != (4, 4):
            return None
    code, out = _pose_entry(M)
    return None if code else out


def is_pose_matrix(X) -> bool:
    """Whether :func:`checked_pose` accepts ``X`` (without raising)."""
    return checked_pose(X) is not None


def _matrix4(X, name: str) -> np.ndarray:
    if isinstance(X, RigidTransform):
        return X.GetAsMatrix4()
    M = np.asarray(X, dtype=float)
    if M.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 homogeneous matrix, got shape {M.shape}")
    return M


# _pose_entry's codes: what is wrong with a pose
_POSE_OK, _NOT_FINITE, _LAST_ROW, _NOT_ORTHONORMAL, _REFLECTION = range(5)


@njit(cache=True)
def _orthonormality_error(R) -> float:
    """‖RᵀR − I‖∞ of the 3×3 ``R``."""
    err = 0.0
    for i in range(3):
        for j in range(i, 3):
            dot = R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j]
            err = max(err, abs(dot - (1.0 if i == j else 0.0)))
    return err


@njit(cache=True)
def _pose_entry(X):
    """``(code, pose)``: code 0 and the cleaned pose (:func:`checked_pose`), else the
    problem's code and ``X``."""
    for i in range(4):
        for j in range(4):
            if not math.isfinite(X[i, j]):
                return _NOT_FINITE, X
    row = max(abs(X[3, 0]), abs(X[3, 1]), abs(X[3, 2]), abs(X[3, 3] - 1.0))
    if row > ORTHONORMAL_TOL:
        return _LAST_ROW, X
    err = _orthonormality_error(X[:3, :3])
    if err > ORTHONORMAL_TOL:
        return _NOT_ORTHONORMAL, X
    det = (
        X[0, 0] * (X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1])
        - X[0, 1] * (X[1, 0] * X[2, 2] - X[1, 2] * X[2, 0])
        + X[0, 2] * (X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0])
    )
    if det <= 0.0:  # orthonormal, so det = ±1
        return _REFLECTION, X
    if row == 0.0 and err <= _EXACT_TOL:
        return _POSE_OK, X
    out = np.zeros((4, 4))
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = X[i, j]
        out[i, 3] = X[i, 3]
    out[3, 3] = 1.0
    # Newton–Schulz iteration towards the polar factor, R ← R(3I − RᵀR)/2: quadratic, so
    # an error of 1e-5 is 1e-10 after one step and at round-off after two
    for _ in range(4):
        if _orthonormality_error(R) <= 1e-15:
            break
        RtR = R.T @ R
        for i in range(3):
            RtR[i, i] -= 3.0
        R = -0.5 * (R @ RtR)
    out[:3, :3] = R
    return _POSE_OK, out


def _orthonormality_error_np(R) -> float:
    """``max |RᵀR − I|`` of the 3×3 ``R`` in numpy: the readable twin of the compiled
    :func:`_orthonormality_error`."""
    R = np.asarray(R, dtype=float)
    return float(np.abs(R.T @ R - _I3).max())


def _pose_entry_np(X):
    """The checks of :func:`checked_pose` in numpy, the clean-up as the polar factor
    ``U Vᵀ`` of R's SVD (the limit of the Newton–Schulz steps): the readable twin of the
    compiled :func:`_pose_entry`, returning the same ``(code, pose)``."""
    X = np.asarray(X, dtype=float)
    if not np.isfinite(X).all():
        return _NOT_FINITE, X
    row = float(np.abs(X[3] - [0.0, 0.0, 0.0, 1.0]).max())
    if row > ORTHONORMAL_TOL:
        return _LAST_ROW, X
    R = X[:3, :3]
    err = _orthonormality_error_np(R)
    if err > ORTHONORMAL_TOL:
        return _NOT_ORTHONORMAL, X
    if np.linalg.det(R) <= 0.0:
        return _REFLECTION, X
    if row == 0.0 and err <= _EXACT_TOL:
        return _POSE_OK, X
    U, _, Vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = U @ Vt, X[:3, 3]
    return _POSE_OK, out


def _pose_problem(code: int, X: np.ndarray, name: str, rotation_only: bool = False) -> str:
    tol = f"(allowed {ORTHONORMAL_TOL:g})"
    if code == _NOT_FINITE:
        what = X[:3, :3] if rotation_only else X
        return f"{name} has non-finite entries: {what.tolist()}"
    if code == _LAST_ROW:
        return f"{name} last row must be [0, 0, 0, 1] {tol}, got {X[3].tolist()}"
    if code == _NOT_ORTHONORMAL:
        err = _orthonormality_error(np.ascontiguousarray(X[:3, :3]))
        return f"{name} rotation is not orthonormal: max |R^T R - I| = {err:.3g} {tol}"
    det = np.linalg.det(X[:3, :3])
    return f"{name} rotation must have det +1 (it is a reflection), got {det:.6g}"


def _as_vec(x, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"{name} must be a {n}-vector, got shape {x.shape}")
    return x


def to_rigid_transform(X, name: str = "X") -> RigidTransform:
    """A 4×4 pose (or ``RigidTransform``), checked and cleaned by :func:`as_pose`, as a
    Drake ``RigidTransform``."""
    return RigidTransform(as_pose(X, name))


def se3_inverse(X) -> np.ndarray:
    """Inverse of a homogeneous transform, ``[Rᵀ, −Rᵀp; 0, 1]``."""
    X = as_pose(X)
    return _inv(X)


@njit(cache=True)
def _inv(X: np.ndarray) -> np.ndarray:
    """``X⁻¹ = [Rᵀ, −Rᵀp; 0, 1]`` of a valid pose."""
    out = np.zeros((4, 4))
    for i in range(3):
        for j in range(3):
            out[i, j] = X[j, i]
        out[i, 3] = -(X[0, i] * X[0, 3] + X[1, i] * X[1, 3] + X[2, i] * X[2, 3])
    out[3, 3] = 1.0
    return out


def _inv_np(X) -> np.ndarray:
    """``[Rᵀ, −Rᵀp; 0, 1]`` in numpy blocks: the readable twin of the compiled :func:`_inv`."""
    R, p = X[:3, :3], X[:3, 3]
    return np.block([[R.T, -(R.T @ p)[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])


def _between_np(A, B) -> np.ndarray:
    """``A⁻¹B`` as a product: the readable twin of the compiled :func:`_between`."""
    return _inv_np(A) @ B


@njit(cache=True)
def _between(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A⁻¹B = [R_AᵀR_B, R_Aᵀ(p_B − p_A); 0, 1]`` of valid poses (B seen from A)."""
    out = np.zeros((4, 4))
    for i in range(3):
        for j in range(4):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
        out[i, 3] -= A[0, i] * A[0, 3] + A[1, i] * A[1, 3] + A[2, i] * A[2, 3]
    out[3, 3] = 1.0
    return out


# --------------------------------------------------------------------------- hat / vee


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def hat(x) -> np.ndarray:
    """``x^``: a 3-vector to its skew matrix in so(3); a 6-vector ``[ρ; φ]`` to 4×4 se(3)."""
    x = np.asarray(x, dtype=float)
    if x.shape == (3,):
        return _skew(x)
    if x.shape == (6,):
        out = np.zeros((4, 4))
        out[:3, :3] = _skew(x[3:])
        out[:3, 3] = x[:3]
        return out
    raise ValueError(f"hat takes a 3- or 6-vector, got shape {x.shape}")


def vee(M) -> np.ndarray:
    """Inverse of :func:`hat`: 3×3 skew → 3-vector, 4×4 se(3) → ``[ρ; φ]``."""
    M = np.asarray(M, dtype=float)
    if M.shape == (3, 3):
        return np.array([M[2, 1], M[0, 2], M[1, 0]])
    if M.shape == (4, 4):
        return np.array([M[0, 3], M[1, 3], M[2, 3], M[2, 1], M[0, 2], M[1, 0]])
    raise ValueError(f"vee takes a 3x3 or 4x4 matrix, got shape {M.shape}")


# --------------------------------------------------------------------------- SO(3)


@njit(cache=True)
def _so3_coeffs(theta: float) -> tuple[float, float]:
    """``a = sin θ / θ`` and ``b = (1 − cos θ) / θ²``."""
    if theta < _SMALL:
        t2 = theta * theta
        return 1.0 - t2 / 6.0 + t2 * t2 / 120.0, 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    return math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)


@njit(cache=True)
def _c_theta(theta: float) -> float:
    """``c = (θ − sin θ) / θ³``."""
    if theta < _SMALL:
        t2 = theta * theta
        return 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    return (theta - math.sin(theta)) / theta**3


def _so3_coeffs_np(theta):
    """``a = sin θ/θ = sinc(θ/π)`` and ``b = (1 − cos θ)/θ² = ½ sinc²(θ/2π)`` (half-angle
    form: 1 − cos θ = 2 sin²(θ/2)), free of cancellation at every θ, for an array of θ:
    the readable twin of the compiled :func:`_so3_coeffs`."""
    theta = np.asarray(theta, dtype=float)
    return np.sinc(theta / math.pi), 0.5 * np.sinc(theta / (2.0 * math.pi)) ** 2


def _c_theta_np(theta):
    """``c = (θ − sin θ)/θ³ = Σ_k (−1)^k θ^{2k}/(2k + 3)!``, the power series summed to
    double precision for θ in [0, 2π], for an array of θ: the readable twin of the
    compiled :func:`_c_theta`."""
    theta = np.asarray(theta, dtype=float)
    k = np.arange(30)
    inv_fact = 1.0 / np.cumprod(np.arange(1.0, 64.0))[2 * k + 2]  # 1/(2k + 3)!
    return ((-1.0) ** k * inv_fact * theta[..., None] ** (2 * k)).sum(axis=-1)


def _so3_exp(phi: np.ndarray) -> np.ndarray:
    theta = math.sqrt(phi @ phi)
    a, b = _so3_coeffs(theta)
    K = _skew(phi)
    return _I3 + a * K + b * (K @ K)


def so3_exp(phi) -> np.ndarray:
    """Rodrigues' formula, ``exp(φ^)`` (2.49 for SO(3))."""
    return _so3_exp(_as_vec(phi, 3, "phi"))


def _so3_log(R: np.ndarray) -> np.ndarray:
    return _so3_log_v(R)


@njit(cache=True)
def _so3_log_v(R) -> np.ndarray:
    """``log(R)^∨`` of the top-left 3×3 block of ``R`` (compiled: it runs several times per
    control tick, on rotations and on 4×4 poses)."""
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    # Shepperd's method: the largest of the four quaternion candidates is well conditioned.
    tr = r00 + r11 + r22
    if tr >= max(r00, r11, r22):
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w = 0.25 * s
        v0, v1, v2 = (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        w = (r21 - r12) / s
        v0, v1, v2 = 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 - r00 + r11 - r22, 0.0))
        w = (r02 - r20) / s
        v0, v1, v2 = (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 - r00 - r11 + r22, 0.0))
        w = (r10 - r01) / s
        v0, v1, v2 = (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:  # the same rotation; pick the branch with θ ∈ [0, π]
        w, v0, v1, v2 = -w, -v0, -v1, -v2
    n = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if n < 1e-8:
        # θ ≈ 2n/w: 2·atan2(n, w)/n = (2/w)(1 − n²/(3w²) + ...)
        k = (2.0 / w) * (1.0 - n * n / (3.0 * w * w))
    else:
        k = 2.0 * math.atan2(n, w) / n
    out = np.empty(3)
    out[0], out[1], out[2] = k * v0, k * v1, k * v2
    return out


def _so3_log_v_np(R) -> np.ndarray:
    """``log(R)^∨`` of the top-left 3×3 block of ``R`` as scipy's rotation vector (‖φ‖ in
    [0, π]): the readable twin of the compiled :func:`_so3_log_v`."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=float)[:3, :3]).as_rotvec()


def so3_log(R, checked: bool = True) -> np.ndarray:
    """``log(R)^∨`` with ‖φ‖ ∈ [0, π]; exact as θ → 0 and as θ → π. ``checked=False``
    skips :func:`as_rotation`'s check and clean-up, for products of rotations that were
    checked where they entered (a run's recorded poses)."""
    return _so3_log(as_rotation(R) if checked else np.asarray(R, dtype=float))


def so3_left_jacobian(phi) -> np.ndarray:
    """SO(3) left Jacobian ``J_l(φ) = I + b φ^ + c φ^²`` (the V of ``se3_exp``)."""
    phi = _as_vec(phi, 3, "phi")
    theta = math.sqrt(phi @ phi)
    _, b = _so3_coeffs(theta)
    K = _skew(phi)
    return _I3 + b * K + _c_theta(theta) * (K @ K)


def so3_right_jacobian(phi) -> np.ndarray:
    """SO(3) right Jacobian ``J_r(φ) = J_l(−φ)``."""
    return so3_left_jacobian(-_as_vec(phi, 3, "phi"))


@njit(cache=True)
def _so3_jr_inv_coeff(theta: float) -> float:
    """``1/θ² − (1 + cos θ)/(2θ sin θ)``, written with cot(θ/2) so it is finite at θ = π."""
    if theta < _SMALL:
        t2 = theta * theta
        return 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    half = 0.5 * theta
    return 1.0 / (theta * theta) - math.cos(half) / (2.0 * theta * math.sin(half))


def _so3_jr_inv_coeff_np(theta):
    """``1/θ² − (1 + cos θ)/(2θ sin θ) = (1 − (θ/2) cot(θ/2))/θ²`` as its power series
    ``Σ_{n≥1} 2ζ(2n) θ^{2n−2}/(2π)^{2n}`` (the cotangent's series, |B_2n|/(2n)! =
    2ζ(2n)/(2π)^{2n}), summed to double precision for θ up to 1.2π, for an array of θ:
    the readable twin of the compiled :func:`_so3_jr_inv_coeff`."""
    from scipy.special import zeta

    theta = np.asarray(theta, dtype=float)
    n = np.arange(1, 80)
    x = (theta / (2.0 * math.pi))[..., None]
    return (2.0 * zeta(2 * n) * x ** (2 * n - 2)).sum(axis=-1) / (4.0 * math.pi**2)


def _so3_jr_inv(phi: np.ndarray) -> np.ndarray:
    theta = math.sqrt(phi @ phi)
    K = _skew(phi)
    return _I3 + 0.5 * K + _so3_jr_inv_coeff(theta) * (K @ K)


def so3_right_jacobian_inv(phi) -> np.ndarray:
    """SO(3) ``J_r⁻¹(φ) = I + ½φ^ + (1/θ² − (1+cos θ)/(2θ sin θ)) φ^²``."""
    return _so3_jr_inv(_as_vec(phi, 3, "phi"))


# --------------------------------------------------------------------------- SE(3)


def se3_exp(xi) -> np.ndarray:
    """``exp(ξ^)`` for ``ξ = [ρ; φ]``: ``[exp(φ^), J_l(φ) ρ; 0, 1]``."""
    xi = _as_vec(xi, 6, "xi")
    return _se3_exp(xi)


@njit(cache=True)
def _se3_exp(xi: np.ndarray) -> np.ndarray:
    # R = I + a K + b K², V = I + b K + c K² with K = φ^ and K² = φφᵀ − θ²I, in floats
    r0, r1, r2, w0, w1, w2 = xi[0], xi[1], xi[2], xi[3], xi[4], xi[5]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    theta = math.sqrt(t2)
    a, b = _so3_coeffs(theta)
    c = _c_theta(theta)
    x01, x02, x12 = w0 * w1, w0 * w2, w1 * w2
    d0, d1, d2 = w0 * w0 - t2, w1 * w1 - t2, w2 * w2 - t2
    v00, v11, v22 = 1.0 + c * d0, 1.0 + c * d1, 1.0 + c * d2
    v01, v10 = c * x01 - b * w2, c * x01 + b * w2
    v02, v20 = c * x02 + b * w1, c * x02 - b * w1
    v12, v21 = c * x12 - b * w0, c * x12 + b * w0
    out = np.zeros((4, 4))
    out[0, 0], out[0, 1], out[0, 2] = 1.0 + b * d0, b * x01 - a * w2, b * x02 + a * w1
    out[1, 0], out[1, 1], out[1, 2] = b * x01 + a * w2, 1.0 + b * d1, b * x12 - a * w0
    out[2, 0], out[2, 1], out[2, 2] = b * x02 - a * w1, b * x12 + a * w0, 1.0 + b * d2
    out[0, 3] = v00 * r0 + v01 * r1 + v02 * r2
    out[1, 3] = v10 * r0 + v11 * r1 + v12 * r2
    out[2, 3] = v20 * r0 + v21 * r1 + v22 * r2
    out[3, 3] = 1.0
    return out


def _se3_exp_np(xi) -> np.ndarray:
    """``exp(ξ^)``, the matrix exponential of the 4×4 twist (scipy's ``expm``): the readable
    twin of the compiled :func:`_se3_exp`."""
    from scipy.linalg import expm

    return expm(hat(xi))


@njit(cache=True)
def _times_exp(X: np.ndarray, xi: np.ndarray, s: float) -> np.ndarray:
    """``X exp(s ξ^)`` (a pose moved along a scaled tangent vector) in one call."""
    E = _se3_exp(s * xi)
    out = np.zeros((4, 4))
    for i in range(3):
        for j in range(4):
            out[i, j] = X[i, 0] * E[0, j] + X[i, 1] * E[1, j] + X[i, 2] * E[2, j]
        out[i, 3] += X[i, 3]
    out[3, 3] = 1.0
    return out


def _times_exp_np(X, xi, s: float) -> np.ndarray:
    """``X exp(s ξ^)`` as a product: the readable twin of the compiled :func:`_times_exp`."""
    return np.asarray(X, dtype=float) @ _se3_exp_np(s * np.asarray(xi, dtype=float))


def se3_exp_batch(xis) -> np.ndarray:
    """``exp`` of every row of an (n, 6) array at once, as (n, 4, 4) (a retracted horizon)."""
    xis = np.asarray(xis, dtype=float)
    phi, rho = xis[:, 3:], xis[:, :3]
    theta = np.sqrt(np.einsum("ij,ij->i", phi, phi))
    small = theta < _SMALL
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(t)) / (t * t))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (t - np.sin(t)) / t**3)
    K = np.zeros((xis.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    K2 = K @ K
    out = np.zeros((xis.shape[0], 4, 4))
    out[:, :3, :3] = _I3 + a[:, None, None] * K + b[:, None, None] * K2
    V = _I3 + b[:, None, None] * K + c[:, None, None] * K2
    out[:, :3, 3] = np.einsum("nij,nj->ni", V, rho)
    out[:, 3, 3] = 1.0
    return out


def se3_log(X) -> np.ndarray:
    """``log(X)^∨ = [J_l(φ)⁻¹ p; φ]`` with ‖φ‖ ∈ [0, π]."""
    return _se3_log(as_pose(X))


@njit(cache=True)
def _se3_log(X: np.ndarray) -> np.ndarray:
    w = _so3_log_v(X)
    w0, w1, w2 = w[0], w[1], w[2]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    k = _so3_jr_inv_coeff(math.sqrt(t2))
    # J_l⁻¹(φ) = I − ½φ^ + k·φ^²  (the left/right inverses differ only in the sign of ½φ^)
    p0, p1, p2 = X[0, 3], X[1, 3], X[2, 3]
    x01, x02, x12 = k * w0 * w1, k * w0 * w2, k * w1 * w2
    out = np.empty(6)
    out[0] = (1.0 + k * (w0 * w0 - t2)) * p0 + (x01 + 0.5 * w2) * p1 + (x02 - 0.5 * w1) * p2
    out[1] = (x01 - 0.5 * w2) * p0 + (1.0 + k * (w1 * w1 - t2)) * p1 + (x12 + 0.5 * w0) * p2
    out[2] = (x02 + 0.5 * w1) * p0 + (x12 - 0.5 * w0) * p1 + (1.0 + k * (w2 * w2 - t2)) * p2
    out[3], out[4], out[5] = w0, w1, w2
    return out


def _se3_log_np(X) -> np.ndarray:
    """``[J_l(φ)⁻¹ p; φ]`` with ``φ = log(R)^∨`` and ``J_l = I + b φ^ + c φ^²`` solved, not
    inverted in closed form: the readable twin of the compiled :func:`_se3_log`."""
    phi = _so3_log_v_np(X)
    theta = np.linalg.norm(phi)
    _, b = _so3_coeffs_np(theta)
    K = _skew(phi)
    V = _I3 + b * K + _c_theta_np(theta) * (K @ K)
    return np.concatenate((np.linalg.solve(V, np.asarray(X, dtype=float)[:3, 3]), phi))


def se3_log_near(X, phi_hint=None, max_angle: float = math.pi + 0.3) -> np.ndarray:
    """``log(X)`` on the branch whose angular part is nearest ``phi_hint``.

    A rotation by θ about â equals one by θ − 2π about â. Near θ = π the principal log
    flips between the two as the pose moves by a hair; a receding-horizon planner that
    lifts the same target every tick passes its previous lifted angle as the hint and so
    keeps one direction of rotation. The other branch is only taken while its angle stays
    below ``max_angle``.
    """
    X = as_pose(X)
    if phi_hint is not None:
        phi_hint = _as_vec(phi_hint, 3, "phi_hint")
    return _se3_log_near(X, phi_hint, max_angle)


def _se3_log_near(X: np.ndarray, hint, max_angle: float = math.pi + 0.3) -> np.ndarray:
    xi = _se3_log(X)
    if hint is None:
        return xi
    phi = xi[3:]
    a, b, c = phi.tolist()  # floats: cheaper than a dot product, once a tick
    theta = math.sqrt(a * a + b * b + c * c)
    if theta < 1e-9 or 2.0 * math.pi - theta > max_angle:
        return xi
    phi_alt = phi * (1.0 - 2.0 * math.pi / theta)
    if np.sum((phi_alt - hint) ** 2) >= np.sum((phi - hint) ** 2):
        return xi
    K = _skew(phi_alt)
    V_inv = _I3 - 0.5 * K + _so3_jr_inv_coeff(2.0 * math.pi - theta) * (K @ K)
    return np.concatenate((V_inv @ X[:3, 3], phi_alt))


def ad(xi) -> np.ndarray:
    """The 6×6 adjoint of se(3), ``ad_ξ = [φ^, ρ^; 0, φ^]`` (2.69), so ``ad_ξ η = [ξ, η]``."""
    xi = _as_vec(xi, 6, "xi")
    return _ad(xi)


def _ad(xi: np.ndarray) -> np.ndarray:
    out = np.zeros((6, 6))
    P = _skew(xi[3:])
    out[:3, :3] = P
    out[3:, 3:] = P
    out[:3, 3:] = _skew(xi[:3])
    return out


def Ad(X) -> np.ndarray:  # noqa: N802 - the thesis's name
    """Adjoint action of SE(3) on twists ``[v; ω]``: ``Ad_X = [R, p^R; 0, R]`` (3.21–3.22).

    ``Ad(X) @ ξ == vee(X hat(ξ) X⁻¹)``, so ``ᵂv = Ad(X_WB) ᴮv``. The matrix printed in
    (3.21) has the lower-left block form, which is the same map written for ``[ω; v]``.
    """
    return _Ad(as_pose(X))


@njit(cache=True)
def _Ad(X: np.ndarray) -> np.ndarray:  # noqa: N802
    out = np.zeros((6, 6))
    p0, p1, p2 = X[0, 3], X[1, 3], X[2, 3]
    for j in range(3):
        r0, r1, r2 = X[0, j], X[1, j], X[2, j]
        out[0, j] = out[3, j + 3] = r0
        out[1, j] = out[4, j + 3] = r1
        out[2, j] = out[5, j + 3] = r2
        # the column j of p^ R: p × r_j
        out[0, j + 3] = p1 * r2 - p2 * r1
        out[1, j + 3] = p2 * r0 - p0 * r2
        out[2, j + 3] = p0 * r1 - p1 * r0
    return out


def _Ad_np(X) -> np.ndarray:  # noqa: N802
    """``Ad_X = [R, p^R; 0, R]`` (3.21–3.22) in numpy blocks: the readable twin of the
    compiled :func:`_Ad`."""
    R, p = X[:3, :3], X[:3, 3]
    return np.block([[R, _skew(p) @ R], [np.zeros((3, 3)), R]])


@njit(cache=True)
def _q_coeffs(theta: float):
    """The coefficients of :func:`_Q_left` at θ, by their series below ``_SMALL_Q``."""
    if theta < _SMALL_Q:
        t2 = theta * theta
        t4 = t2 * t2
        c1 = 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t4 * t2 / 362880.0
        c2 = 1.0 / 24.0 - t2 / 720.0 + t4 / 40320.0 - t4 * t2 / 3628800.0
        c3 = 1.0 / 120.0 - t2 / 2520.0 + t4 / 120960.0 - t4 * t2 / 9979200.0
    else:
        s, co = math.sin(theta), math.cos(theta)
        t2 = theta * theta
        c1 = (theta - s) / (t2 * theta)
        c2 = (t2 + 2.0 * co - 2.0) / (2.0 * t2 * t2)
        c3 = (2.0 * theta - 3.0 * s + theta * co) / (2.0 * t2 * t2 * theta)
    return c1, c2, c3


def _Q_left(rho: np.ndarray, phi: np.ndarray) -> np.ndarray:  # noqa: N802
    """The off-diagonal block of the SE(3) left Jacobian (Barfoot & Furgale 2014, eq. 102)."""
    theta = math.sqrt(phi @ phi)
    P = _skew(phi)
    Rh = _skew(rho)
    c1, c2, c3 = _q_coeffs(theta)
    PR = P @ Rh
    RP = Rh @ P
    PRP = PR @ P
    return (
        0.5 * Rh
        + c1 * (PR + RP + PRP)
        + c2 * (P @ PR + RP @ P - 3.0 * PRP)
        + c3 * (PRP @ P + P @ PRP)
    )


def right_jacobian(xi) -> np.ndarray:
    """SE(3) right Jacobian (dexp): ``exp(ξ + δ) ≈ exp(ξ) exp(J_R(ξ) δ)`` (2.53).

    ``J_R(ξ) = J_L(−ξ) = [J_r(φ), Q(−ρ, −φ); 0, J_r(φ)]`` in closed form.
    """
    xi = _as_vec(xi, 6, "xi")
    J = np.zeros((6, 6))
    Jr = so3_left_jacobian(-xi[3:])
    J[:3, :3] = Jr
    J[3:, 3:] = Jr
    J[:3, 3:] = _Q_left(-xi[:3], -xi[3:])
    return J


def right_jacobian_inv(xi) -> np.ndarray:
    """SE(3) inverse right Jacobian (dlog): ``log(exp(ξ) exp(δ)) ≈ ξ + J_R⁻¹(ξ) δ`` (2.55).

    Closed form ``[J_r⁻¹, −J_r⁻¹ Q J_r⁻¹; 0, J_r⁻¹]`` with ``Q = Q(−ρ, −φ)``; it is what
    the truncated series :func:`me2` approximates.
    """
    xi = _as_vec(xi, 6, "xi")
    return _right_jacobian_inv(xi)


@njit(cache=True)
def _mm3(A, B):
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return out


@njit(cache=True)
def _skew3(w0, w1, w2):
    out = np.zeros((3, 3))
    out[0, 1], out[0, 2], out[1, 2] = -w2, w1, -w0
    out[1, 0], out[2, 0], out[2, 1] = w2, -w1, w0
    return out


@njit(cache=True)
def _right_jacobian_inv(xi):
    """:func:`right_jacobian_inv` compiled: ``J = J_r⁻¹(φ) = I + ½K + c(θ)K²`` (K = φ^)
    on the diagonal, ``−J Q(−ρ, −φ) J`` above it, Q as :func:`_Q_left` forms it (the
    numpy twin, :func:`_right_jacobian_inv_np`, in matrix products)."""
    K = _skew3(xi[3], xi[4], xi[5])
    KK = _mm3(K, K)
    theta = math.sqrt(xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5])
    c = _so3_jr_inv_coeff(theta)
    J = 0.5 * K + c * KK
    for i in range(3):
        J[i, i] += 1.0
    P = -K  # Q(−ρ, −φ): P = (−φ)^, Rh = (−ρ)^
    Rh = _skew3(-xi[0], -xi[1], -xi[2])
    c1, c2, c3 = _q_coeffs(theta)
    PR, RP = _mm3(P, Rh), _mm3(Rh, P)
    PRP = _mm3(PR, P)
    Q = (0.5 * Rh + c1 * (PR + RP + PRP) + c2 * (_mm3(P, PR) + _mm3(RP, P) - 3.0 * PRP)
         + c3 * (_mm3(PRP, P) + _mm3(P, PRP)))  # fmt: skip
    JQJ = _mm3(_mm3(J, Q), J)
    out = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            out[i, j] = out[i + 3, j + 3] = J[i, j]
            out[i, j + 3] = -JQJ[i, j]
    return out


def _right_jacobian_inv_np(xi: np.ndarray) -> np.ndarray:
    """The readable twin of the compiled :func:`_right_jacobian_inv`."""
    Jinv = _so3_jr_inv(xi[3:])
    Q = _Q_left(-xi[:3], -xi[3:])
    out = np.zeros((6, 6))
    out[:3, :3] = Jinv
    out[3:, 3:] = Jinv
    out[:3, 3:] = -Jinv @ Q @ Jinv
    return out


def me2(xi) -> np.ndarray:
    """ME2: dexp⁻¹ as the Magnus/Bernoulli series truncated at n = 2 (2.70–2.73).

    ``K = I + ad_ξ/2 + ad_ξ²/12`` agrees with :func:`right_jacobian_inv` to O(‖ξ‖³)
    (the odd terms beyond n = 1 vanish, so ME3 ≡ ME2).
    """
    xi = _as_vec(xi, 6, "xi")
    A = _ad(xi)
    return _I6 + 0.5 * A + (A @ A) / 12.0


# --------------------------------------------------------------------------- lift / retract


def lift(X, X_ref) -> np.ndarray:
    """``ψ(X) = log(X_ref⁻¹ X)``: the pose as a tangent vector at ``X_ref`` (3.45, 4.47)."""
    return _se3_log(_between(as_pose(X_ref, "X_ref"), as_pose(X, "X")))


def retract(xi, X_ref) -> np.ndarray:
    """``ψ⁻¹(ξ) = X_ref exp(ξ)``: back from the tangent space at ``X_ref`` to SE(3)."""
    return as_pose(X_ref, "X_ref") @ _se3_exp(_as_vec(xi, 6, "xi"))


def interpolate(X_a, X_b, alpha: float) -> np.ndarray:
    """``X_a exp(α log(X_a⁻¹ X_b))`` (4.59): the geodesic from X_a (α = 0) to X_b (α = 1)."""
    Xa = as_pose(X_a, "X_a")
    delta = _se3_log(_between(Xa, as_pose(X_b, "X_b")))
    return Xa @ _se3_exp(float(alpha) * delta)


# --------------------------------------------------------------------------- Drake order


def drake_to_thesis(M) -> np.ndarray:
    """Rows ``[angular; linear]`` (Drake) → ``[linear; angular]`` (thesis); 6-vector or 6×n."""
    M = np.asarray(M, dtype=float)
    if M.shape[0] != 6:
        raise ValueError(f"expected 6 rows ([angular; linear]), got shape {M.shape}")
    return M.take(_SWAP_HALVES, axis=0)  # one gather (a copy), not slices and a concatenate


def thesis_to_drake(M) -> np.ndarray:
    """Rows ``[linear; angular]`` (thesis) → ``[angular; linear]`` (Drake); 6-vector or 6×n."""
    M = np.asarray(M, dtype=float)
    if M.shape[0] != 6:
        raise ValueError(f"expected 6 rows ([linear; angular]), got shape {M.shape}")
    return M.take(_SWAP_HALVES, axis=0)


def spatial_velocity_to_twist(V: SpatialVelocity) -> np.ndarray:
    """Drake ``SpatialVelocity`` [ω; v] → thesis twist ``[v; ω]``."""
    return np.concatenate((V.translational(), V.rotational()))


def twist_to_spatial_velocity(twist) -> SpatialVelocity:
    """Thesis twist ``[v; ω]`` → Drake ``SpatialVelocity(w=ω, v=v)``."""
    twist = _as_vec(twist, 6, "twist")
    return SpatialVelocity(w=twist[3:], v=twist[:3])


def spatial_acceleration_to_twist(A: SpatialAcceleration) -> np.ndarray:
    """Drake ``SpatialAcceleration`` [α; a] → thesis order ``[a; α]``."""
    return np.concatenate((A.translational(), A.rotational()))


def twist_to_spatial_acceleration(acc) -> SpatialAcceleration:
    """Thesis order ``[a; α]`` → Drake ``SpatialAcceleration(alpha=α, a=a)``."""
    acc = _as_vec(acc, 6, "acc")
    return SpatialAcceleration(alpha=acc[3:], a=acc[:3])
