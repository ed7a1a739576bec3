"""The Panda as a serial chain of revolute joints: the controller's dynamics in one
compiled call, its parameters read from the MultibodyPlant.

Joint i turns its child body about the unit axis ``a_i`` of its frame F_i on the parent;
in the world its axis is ``z_i`` through the point ``o_i``. With body i's mass ``m_i``,
centre of mass ``c_i`` and rotational inertia ``I_i`` about it (world-aligned), and the
columns ``Jv_ij = z_j × (c_i − o_j)``, ``Jω_ij = z_j`` (j <= i):

    M_jk   = Σ_{i ≥ j,k} m_i Jv_ij·Jv_ik + z_j·I_i z_k                       (4.1)
    τ_g,j  = Σ_{i ≥ j} Jv_ij·(m_i g)
    (Cq̇)_j = Σ_{i ≥ j} Jv_ij·(m_i ā_i) + z_j·(I_i ᾱ_i + ω_i × I_i ω_i)

where ``ω_i = ω_{i−1} + z_i q̇_i`` and the accelerations at q̈ = 0 (the bias) are
``ᾱ_i = ᾱ_{i−1} + (ω_{i−1} × z_i) q̇_i`` and, for a point p on body i,
``ā_p = ā_{o_i} + ᾱ_i × (p − o_i) + ω_i × (ω_i × (p − o_i))`` (o_i lies on bodies i−1
and i alike). The end effector's Jacobian and bias acceleration are those of its
point on the last body. Bodies welded to a moving body (the hand, the fingers) are
lumped into it. :class:`SerialChain` reads all of it from a finalized plant;
:func:`chain_terms` is the numpy twin of the compiled :func:`_chain_terms`, and the
tests compare both with Drake's own computations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from pydrake.multibody.tree import RevoluteJoint

__all__ = ["SerialChain", "chain_terms"]


@dataclass(frozen=True, eq=False)
class SerialChain:
    """The parameters of the module doc, for the ``n`` revolute joints of a plant.

    ``X_PF`` (n, 4, 4): joint frame on the parent body; ``axis`` (n, 3) in it; ``X_MC``
    (n, 4, 4): child body in the joint's child frame; ``mass`` (n,), ``com`` (n, 3) and
    ``inertia`` (n, 3, 3) about the centre of mass, in the child body's frame, lumped with
    what is welded to it; ``X_WB`` the base body in the world, ``X_CE`` the end effector
    frame in the last body; ``gravity`` (3,)."""

    X_PF: np.ndarray
    axis: np.ndarray
    X_MC: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    X_WB: np.ndarray
    X_CE: np.ndarray
    gravity: np.ndarray

    @classmethod
    def from_plant(cls, plant, joint_names, ee_frame) -> SerialChain:
        """The chain of ``joint_names`` (parent to child, each revolute, each the parent
        of the next one's body) in the finalized ``plant``, ending at ``ee_frame``."""
        context = plant.CreateDefaultContext()
        joints = [plant.GetJointByName(n) for n in joint_names]
        for j, nxt in zip(joints, joints[1:] + [None], strict=True):
            if not isinstance(j, RevoluteJoint):
                raise ValueError(f"SerialChain: joint {j.name()!r} is not revolute")
            if nxt is not None and nxt.parent_body().index() != j.child_body().index():
                raise ValueError(f"SerialChain: {nxt.name()!r} does not follow {j.name()!r}")
        moved = [set(plant.GetBodiesKinematicallyAffectedBy([j.index()])) for j in joints]
        X_PF, axis, X_MC, mass, com, inertia = [], [], [], [], [], []
        for i, j in enumerate(joints):
            X_PF.append(j.frame_on_parent().GetFixedPoseInBodyFrame().GetAsMatrix4())
            axis.append(np.asarray(j.revolute_axis(), dtype=float))
            X_MC.append(j.frame_on_child().GetFixedPoseInBodyFrame().inverse().GetAsMatrix4())
            # the bodies that move with this joint's body and with no later joint
            own = moved[i] - (moved[i + 1] if i + 1 < len(joints) else set())
            child = j.child_body()
            S = plant.CalcSpatialInertia(context, child.body_frame(), sorted(own))
            m, c = S.get_mass(), np.asarray(S.get_com())
            I_o = S.CalcRotationalInertia().CopyToFullMatrix3()
            mass.append(m)
            com.append(c)
            inertia.append(I_o - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c)))
        last = joints[-1].child_body().body_frame()
        base = joints[0].parent_body().body_frame()
        arrays = dict(
            X_PF=np.array(X_PF), axis=np.array(axis), X_MC=np.array(X_MC),
            mass=np.array(mass), com=np.array(com), inertia=np.array(inertia),
            X_WB=plant.CalcRelativeTransform(context, plant.world_frame(), base).GetAsMatrix4(),
            X_CE=plant.CalcRelativeTransform(context, last, ee_frame).GetAsMatrix4(),
            gravity=np.asarray(plant.gravity_field().gravity_vector(), dtype=float),
        )  # fmt: skip
        for a in arrays.values():
            a.setflags(write=False)
        return cls(**arrays)

    def args(self) -> tuple:
        """The parameters in :func:`_chain_terms`'s order."""
        return (self.X_PF, self.axis, self.X_MC, self.mass, self.com, self.inertia,
                self.X_WB, self.X_CE, self.gravity)  # fmt: skip


def _rotation(a, theta):
    """Rodrigues: the rotation by ``theta`` about the unit axis ``a``."""
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def chain_terms(chain: SerialChain, q, qd):
    """``(X_WE (4×4), J (6×n, body, [v; ω]), M, Cq̇, τ_g, bias)`` at ``(q, q̇)``, ``bias``
    the end effector's spatial acceleration bias in E in Drake's order ``[α; a]`` (what
    ``CalcBiasSpatialAcceleration`` gives): the module doc's sums in numpy, the readable
    twin of :func:`_chain_terms`."""
    n = len(q)
    R, p = chain.X_WB[:3, :3], chain.X_WB[:3, 3]
    w = alpha = acc_o = np.zeros(3)  # ω, ᾱ of the parent; ā of the previous joint's origin
    o_prev = p
    z, o, c, I, ws, alphas, a_c, a_o = [], [], [], [], [], [], [], []
    for i in range(n):
        RF = R @ chain.X_PF[i, :3, :3]
        pF = p + R @ chain.X_PF[i, :3, 3]
        zi = RF @ chain.axis[i]
        acc_o = acc_o + np.cross(alpha, pF - o_prev) + np.cross(w, np.cross(w, pF - o_prev))
        alpha = alpha + np.cross(w, zi) * qd[i]
        w = w + zi * qd[i]
        Rq = RF @ _rotation(chain.axis[i], q[i])
        R, p = Rq @ chain.X_MC[i, :3, :3], pF + Rq @ chain.X_MC[i, :3, 3]
        ci = p + R @ chain.com[i]
        z.append(zi), o.append(pF), c.append(ci), I.append(R @ chain.inertia[i] @ R.T)
        ws.append(w), alphas.append(alpha), a_o.append(acc_o)
        a_c.append(acc_o + np.cross(alpha, ci - pF) + np.cross(w, np.cross(w, ci - pF)))
        o_prev = pF
    M, Cv, tau_g = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    for i in range(n):
        Jv = np.array([np.cross(z[j], c[i] - o[j]) if j <= i else np.zeros(3) for j in range(n)])
        Jw = np.array([z[j] if j <= i else np.zeros(3) for j in range(n)])
        M += chain.mass[i] * Jv @ Jv.T + Jw @ I[i] @ Jw.T
        torque = I[i] @ alphas[i] + np.cross(ws[i], I[i] @ ws[i])
        Cv += Jv @ (chain.mass[i] * a_c[i]) + Jw @ torque
        tau_g += Jv @ (chain.mass[i] * chain.gravity)
    RE, pE = R @ chain.X_CE[:3, :3], p + R @ chain.X_CE[:3, 3]
    J = np.vstack(
        (np.array([np.cross(z[j], pE - o[j]) for j in range(n)]).T, np.array(z).T)
    )
    J = np.vstack((RE.T @ J[:3], RE.T @ J[3:]))
    d = pE - o[-1]
    a_E = a_o[-1] + np.cross(alpha, d) + np.cross(w, np.cross(w, d))
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = RE, pE
    return X, J, M, Cv, tau_g, np.concatenate((RE.T @ alpha, RE.T @ a_E))


@njit(cache=True, inline="always")
def _cross(a, b, out):
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    out[0], out[1] = x, y


@njit(cache=True, inline="always")
def _mul(A, B, out):
    """``out = A B`` (3×3; ``out`` not ``A`` or ``B``)."""
    for r in range(3):
        for k in range(3):
            out[r, k] = A[r, 0] * B[0, k] + A[r, 1] * B[1, k] + A[r, 2] * B[2, k]


@njit(cache=True, inline="always")
def _apply(A, v, out):
    """``out = A v`` (3×3 times 3; ``out`` not ``v``)."""
    for r in range(3):
        out[r] = A[r, 0] * v[0] + A[r, 1] * v[1] + A[r, 2] * v[2]


@njit(cache=True, inline="always")
def _apply_t(A, v, out):
    """``out = Aᵀ v``."""
    for r in range(3):
        out[r] = A[0, r] * v[0] + A[1, r] * v[1] + A[2, r] * v[2]


@njit(cache=True, inline="always")
def _point_acceleration(acc, alpha, w, d, out, t1, t2):
    """``out = acc + α × d + ω × (ω × d)``: a point ``d`` from a point of acceleration
    ``acc`` on a body turning at ``ω`` and ``α``."""
    _cross(alpha, d, t1)
    _cross(w, d, t2)
    x = w[1] * t2[2] - w[2] * t2[1]
    y = w[2] * t2[0] - w[0] * t2[2]
    zz = w[0] * t2[1] - w[1] * t2[0]
    out[0] = acc[0] + t1[0] + x
    out[1] = acc[1] + t1[1] + y
    out[2] = acc[2] + t1[2] + zz


@njit(cache=True)
def _chain_terms(q, qd, X_PF, axis, X_MC, mass, com, inertia, X_WB, X_CE, gravity):
    """:func:`chain_terms` in loops (compiled): ``(X, J, M, Cq̇, τ_g, bias)``."""
    n = q.shape[0]
    z = np.empty((n, 3))
    o = np.empty((n, 3))
    c = np.empty((n, 3))
    Iw = np.empty((n, 3, 3))
    ws = np.empty((n, 3))
    al = np.empty((n, 3))
    ac = np.empty((n, 3))
    R = np.empty((3, 3))
    RF = np.empty((3, 3))
    Rq = np.empty((3, 3))
    Rot = np.empty((3, 3))
    T = np.empty((3, 3))
    p = np.empty(3)
    pF = np.empty(3)
    for r in range(3):
        p[r] = X_WB[r, 3]
        for k in range(3):
            R[r, k] = X_WB[r, k]
    w = np.zeros(3)
    alpha = np.zeros(3)
    acc = np.zeros(3)
    o_prev = p.copy()
    t1 = np.empty(3)
    t2 = np.empty(3)
    t3 = np.empty(3)
    d = np.empty(3)
    for i in range(n):
        _mul(R, X_PF[i, :3, :3], RF)
        _apply(R, X_PF[i, :3, 3], t1)
        for k in range(3):
            pF[k] = p[k] + t1[k]
            d[k] = pF[k] - o_prev[k]
        zi = z[i]
        _apply(RF, axis[i], zi)
        # the joint's origin, a point of the parent body
        _point_acceleration(acc, alpha, w, d, t3, t1, t2)
        acc[:] = t3
        _cross(w, zi, t1)
        for k in range(3):
            alpha[k] += t1[k] * qd[i]
            w[k] += zi[k] * qd[i]
        # Rodrigues about the joint's axis, then the child body
        a = axis[i]
        s, v = np.sin(q[i]), 1.0 - np.cos(q[i])
        for r in range(3):
            for k in range(3):
                Rot[r, k] = v * a[r] * a[k] + (np.cos(q[i]) if r == k else 0.0)
        Rot[0, 1] -= s * a[2]
        Rot[1, 0] += s * a[2]
        Rot[0, 2] += s * a[1]
        Rot[2, 0] -= s * a[1]
        Rot[1, 2] -= s * a[0]
        Rot[2, 1] += s * a[0]
        _mul(RF, Rot, Rq)
        _mul(Rq, X_MC[i, :3, :3], R)
        _apply(Rq, X_MC[i, :3, 3], t1)
        for k in range(3):
            p[k] = pF[k] + t1[k]
        _apply(R, com[i], t1)
        for k in range(3):
            c[i, k] = p[k] + t1[k]
            o[i, k] = pF[k]
            ws[i, k] = w[k]
            al[i, k] = alpha[k]
            d[k] = c[i, k] - pF[k]
            o_prev[k] = pF[k]
        _mul(R, inertia[i], T)
        for r in range(3):  # R I Rᵀ
            for k in range(3):
                Iw[i, r, k] = T[r, 0] * R[k, 0] + T[r, 1] * R[k, 1] + T[r, 2] * R[k, 2]
        _point_acceleration(acc, alpha, w, d, ac[i], t1, t2)
    M = np.zeros((n, n))
    Cv = np.zeros(n)
    tau_g = np.zeros(n)
    Jv = np.empty((n, 3))
    Iz = np.empty((n, 3))
    torque = np.empty(3)
    for i in range(n):
        for j in range(i + 1):
            for k in range(3):
                d[k] = c[i, k] - o[j, k]
            _cross(z[j], d, Jv[j])
            _apply(Iw[i], z[j], Iz[j])
        _apply(Iw[i], ws[i], t2)
        _cross(ws[i], t2, t1)
        _apply(Iw[i], al[i], torque)
        for k in range(3):
            torque[k] += t1[k]
        m_i = mass[i]
        for j in range(i + 1):
            f = 0.0
            g = 0.0
            for k in range(3):
                f += Jv[j, k] * m_i * ac[i, k] + z[j, k] * torque[k]
                g += Jv[j, k] * m_i * gravity[k]
            Cv[j] += f
            tau_g[j] += g
            for m in range(j + 1):
                lin = Jv[j, 0] * Jv[m, 0] + Jv[j, 1] * Jv[m, 1] + Jv[j, 2] * Jv[m, 2]
                ang = z[j, 0] * Iz[m, 0] + z[j, 1] * Iz[m, 1] + z[j, 2] * Iz[m, 2]
                M[j, m] += m_i * lin + ang
    for j in range(n):
        for m in range(j):
            M[m, j] = M[j, m]
    RE = np.empty((3, 3))
    _mul(R, X_CE[:3, :3], RE)
    _apply(R, X_CE[:3, 3], t1)
    pE = np.empty(3)
    for k in range(3):
        pE[k] = p[k] + t1[k]
    J = np.empty((6, n))
    for j in range(n):
        for k in range(3):
            d[k] = pE[k] - o[j, k]
        _cross(z[j], d, t1)
        _apply_t(RE, t1, t2)
        _apply_t(RE, z[j], t3)
        for k in range(3):
            J[k, j] = t2[k]
            J[3 + k, j] = t3[k]
    for k in range(3):
        d[k] = pE[k] - o[n - 1, k]
    # the last joint's origin: its acceleration is acc, a point of the last body
    _point_acceleration(acc, alpha, w, d, t3, t1, t2)
    bias = np.empty(6)
    _apply_t(RE, alpha, t1)
    _apply_t(RE, t3, t2)
    for k in range(3):
        bias[k] = t1[k]
        bias[3 + k] = t2[k]
    X = np.eye(4)
    for r in range(3):
        X[r, 3] = pE[r]
        for k in range(3):
            X[r, k] = RE[r, k]
    return X, J, M, Cv, tau_g, bias
