"""Thin Drake wrappers: the TSID torque controller and an end-effector state sensor.

``TSIDController`` updates every control period: it reads the plant state and the MPC's
desired pose/twist/acceleration, solves :class:`~drake_lmpc.control.tsid.TsidSolver`'s QP
and holds the torque until the next period (a zero-order hold, as a 1 kHz robot interface
does; the plant sees each torque one period after the state it was computed from). If the
QP fails or a reference is refused it applies a braking law (every joint decelerated
towards rest within the joint, torque and torque-rate limits: ``TsidSolver.safe_torque``)
and says so on ``status``; it also says when the reference is out of reach because a
joint sits at its position limit. With ``TsidConfig.observer`` it plans with the model
plus the disturbance observer's estimate (:mod:`~drake_lmpc.control.observer`), which it
keeps in its state and outputs on ``disturbance_estimate``.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from .. import lie
from ..arrays import all_finite
from ..robot import NQ, PandaDynamics
from .observer import compensated, observer_step
from .tsid import TsidConfig, TsidSolver

__all__ = [
    "DIFFIK_STATUS_FIELDS",
    "DiffIKController",
    "EndEffectorSensor",
    "TSID_STATUS_FIELDS",
    "TSIDController",
]

#: Entries of ``TSIDController``'s ``status`` port.
TSID_STATUS_FIELDS = (
    "qp_ok",  # 1 if the last update's QP gave the torque
    "consecutive_failures",
    "total_failures",
    "solve_time",  # seconds in the QP backend(s) at the last update
    "rejected_inputs",  # updates whose inputs were not finite (or the pose not a pose)
    "rejected_state",  # of those, updates whose measured state was not finite (τ held)
    # 1-based index of a joint at its position limit while the task acceleration falls
    # short (the planned motion runs into a joint limit: an unreachable target); 0: none
    "blocking_joint",
    # ‖v̇(τ) − v̇*‖ ([m/s²; rad/s²]): how far the torque's task acceleration falls short of
    # the plan's; large while the plan asks for what the arm cannot do (a joint limit, a
    # singularity at the edge of the workspace, the torque limits)
    "task_shortfall",
)

# a joint this close (rad) to its position bound while the torque's task acceleration is
# this far (‖·‖ of [m/s²; rad/s²]) from v̇* is blocking the plan
_AT_LIMIT = 1e-2
_SHORTFALL = 0.05


class TSIDController(LeafSystem):
    """Joint torques tracking the MPC's plan (§4.2, Appendix D).

    Inputs ``state`` (q, q̇: 14), ``desired_pose`` (RigidTransform), ``desired_twist`` (6),
    ``desired_acceleration`` (6), and the optional factors ``R_q``, ``R_qd`` (1 each: the
    joint range and velocity limits are shrunk with them, see
    :meth:`TsidSolver.joint_acceleration_bounds`); outputs ``torque`` (7), ``status``
    (:data:`TSID_STATUS_FIELDS`), ``desired_spatial_acceleration`` (v̇* of D.16, 6) and
    ``disturbance_estimate`` (7, N·m: the observer's clipped estimate the QP used; zero
    without an observer).
    """

    def __init__(self, config: TsidConfig | None = None, dynamics: PandaDynamics | None = None):
        super().__init__()
        self.config = config if config is not None else TsidConfig()
        self.solver = TsidSolver(self.config)
        self.dynamics = dynamics if dynamics is not None else PandaDynamics()
        self._inputs = (
            self.DeclareVectorInputPort("state", 2 * NQ),
            self.DeclareAbstractInputPort("desired_pose", AbstractValue.Make(RigidTransform())),
            self.DeclareVectorInputPort("desired_twist", 6),
            self.DeclareVectorInputPort("desired_acceleration", 6),
        )
        # optional modulation factors (§5.4.6–5.4.7) applied to the joint limits too
        self._R_q_port = self.DeclareVectorInputPort("R_q", 1)
        self._R_qd_port = self.DeclareVectorInputPort("R_qd", 1)
        # τ, status and v̇*, each its own state group read by a state output port (no
        # Python callback per read); τ starts as gravity compensation
        self._n_status = len(TSID_STATUS_FIELDS)
        self._tau = self.DeclareDiscreteState(NQ)
        self._status = self.DeclareDiscreteState(self._n_status)
        self._vdot = self.DeclareDiscreteState(6)
        self._r = self.DeclareDiscreteState(NQ)
        obs = self.config.observer
        if obs is not None:
            # [r unclipped (7); q̇ of the last update (7); the last d + 1 torques, oldest first]
            self._obs = self.DeclareDiscreteState(NQ * (3 + obs.delay_periods))
            self._r_max = obs.max_fraction * self.config.limits.tau_max
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.config.control_period, 0.0, self._update)
        self.DeclareStateOutputPort("torque", self._tau)
        self.DeclareStateOutputPort("status", self._status)
        self.DeclareStateOutputPort("desired_spatial_acceleration", self._vdot)
        self.DeclareStateOutputPort("disturbance_estimate", self._r)

    def _initialize(self, context, discrete_state):
        x = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        tau = np.zeros(NQ)
        if np.isfinite(x).all():
            s = self.dynamics.snapshot(x[:NQ], x[NQ:])
            tau = np.clip(-s.tau_g, -self.config.limits.tau_max, self.config.limits.tau_max)
        discrete_state.set_value(self._tau, tau)
        discrete_state.set_value(self._status, np.zeros(self._n_status))
        discrete_state.set_value(self._vdot, np.zeros(6))
        discrete_state.set_value(self._r, np.zeros(NQ))
        obs = self.config.observer
        if obs is not None:
            qd = x[NQ:] if np.isfinite(x).all() else np.zeros(NQ)
            history = np.tile(tau, obs.delay_periods + 1)
            discrete_state.set_value(self._obs, np.concatenate([np.zeros(NQ), qd, history]))

    def _observe(self, context, s):
        """The observer's new unclipped estimate at the snapshot ``s`` (restarted from 0
        should it ever not be finite: the thesis's model, never a NaN torque), and the
        snapshot the QP plans with (the clipped estimate added to its model)."""
        obs = self.config.observer
        x = context.get_discrete_state(self._obs).get_value()
        r = observer_step(x[:NQ], x[NQ : 2 * NQ], s.qd, s.M, s.b, x[2 * NQ : 3 * NQ],
                          obs.gain, self.config.control_period)  # fmt: skip
        if not all_finite(r):
            r = np.zeros(NQ)
        return r, compensated(s, self._clipped(r))

    def _clipped(self, r):
        """The estimate the QP uses: ``r`` within ±max_fraction·τ_M."""
        return np.minimum(np.maximum(r, -self._r_max), self._r_max)

    def _remember(self, context, discrete_state, r, qd, tau):
        """The observer's state after an update that estimated ``r`` at ``qd`` and output
        ``tau``; the clipped estimate on its port."""
        x = context.get_discrete_state(self._obs).get_value()
        history = np.concatenate([x[3 * NQ :], tau])
        discrete_state.set_value(self._obs, np.concatenate([r, qd, history]))
        discrete_state.set_value(self._r, self._clipped(r))

    def _update(self, context, discrete_state):
        # discrete_state starts as a copy of the current values: only what changes is set
        tau_prev = context.get_discrete_state(self._tau).get_value()
        status = context.get_discrete_state(self._status).get_value().copy()
        state_port, pose_port, twist_port, acc_port = self._inputs
        x = state_port.Eval(context)
        observer = self.config.observer is not None
        if not all_finite(x):
            # nothing to compute a torque from: hold the last one (it is within limits)
            status[0], status[1] = 0.0, status[1] + 1
            status[4], status[5] = status[4] + 1, status[5] + 1
            discrete_state.set_value(self._status, status)
            if observer:  # the estimate is held; the held torque acts
                o = context.get_discrete_state(self._obs).get_value()
                self._remember(context, discrete_state, o[:NQ], o[NQ : 2 * NQ], tau_prev)
            return
        X_ref = lie.checked_pose(pose_port.Eval(context))
        v_ref = twist_port.Eval(context)
        a_ref = acc_port.Eval(context)
        R_q = self._factor(context, self._R_q_port)
        R_qd = self._factor(context, self._R_qd_port)
        s = self.dynamics.snapshot(x[:NQ], x[NQ:])
        if observer:
            d, s = self._observe(context, s)
        if X_ref is not None and all_finite(v_ref) and all_finite(a_ref):
            r = self.solver._solve(s, X_ref, v_ref, a_ref, tau_prev, R_q, R_qd)
            tau, ok, solve_time, vdot = r.tau, r.ok, r.solve_time, r.vdot_star
            status[6] = self._blocking_joint(s, r.shortfall, R_q)
            status[7] = r.shortfall
        else:
            tau = self.solver.safe_torque(s, tau_prev, R_q, R_qd)
            ok, solve_time, vdot = False, 0.0, np.zeros(6)
            status[4] += 1
            status[6] = status[7] = 0.0
        status[0] = float(ok)
        status[1] = 0.0 if ok else status[1] + 1
        status[2] += 0.0 if ok else 1.0
        status[3] = solve_time
        discrete_state.set_value(self._tau, tau)
        discrete_state.set_value(self._status, status)
        discrete_state.set_value(self._vdot, vdot)
        if observer:
            self._remember(context, discrete_state, d, s.qd, tau)

    def _blocking_joint(self, s, shortfall: float, R_q: float) -> float:
        """1 + the index of the first joint within ``_AT_LIMIT`` of its (R_q-shrunk)
        position bound while the task acceleration falls short by more than
        ``_SHORTFALL``; 0 when none is."""
        if shortfall <= _SHORTFALL:
            return 0.0
        q_lo, q_hi = self.solver._shrunk(R_q)
        near = np.flatnonzero((s.q - q_lo < _AT_LIMIT) | (q_hi - s.q < _AT_LIMIT))
        return float(near[0] + 1) if near.size else 0.0

    @staticmethod
    def _factor(context, port) -> float:
        """A modulation factor from its port, clipped to [0, 1]; 1 when unconnected or not
        finite (the WorkspaceAnalyzer flags such values on its own status port)."""
        if not port.HasValue(context):
            return 1.0
        value = float(port.Eval(context)[0])
        return min(max(value, 0.0), 1.0) if np.isfinite(value) else 1.0


class EndEffectorSensor(LeafSystem):
    """Plant state (q, q̇) → end-effector pose ``X_WE`` and body twist ``[v; ω]`` in E."""

    def __init__(self, dynamics: PandaDynamics | None = None):
        super().__init__()
        self.kin = dynamics if dynamics is not None else PandaDynamics()
        self._state_port = self.DeclareVectorInputPort("state", 2 * NQ)
        self.DeclareAbstractOutputPort(
            "ee_pose", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose
        )
        self.DeclareVectorOutputPort("ee_twist", 6, self._calc_twist)

    def _calc_pose(self, context, output):
        x = self._state_port.Eval(context)  # the port object, not a lookup per call
        X, _ = self.kin.ee_pose_and_jacobian(x[:NQ])
        output.get_mutable_value().SetFromIsometry3(X)  # in place (see TangentSpaceMPC)

    def _calc_twist(self, context, output: BasicVector):
        x = self._state_port.Eval(context)
        output.SetFromVector(self.kin.ee_kinematics(x[:NQ], x[NQ:])[2])


#: Entries of ``DiffIKController``'s ``status`` port.
DIFFIK_STATUS_FIELDS = ("qp_ok", "consecutive_failures", "total_failures", "solve_time")


class DiffIKController(LeafSystem):
    """Joint velocity commands tracking the MPC's plan (Appendix C), integrated into a
    desired joint state ``(q_des, q̇_cmd)`` for a joint-level tracking loop.

    A velocity-controlled robot (the Panda's joint-velocity interface, as in ch. 3) takes
    ``q̇_cmd`` directly; in simulation the torque-controlled plant follows ``desired_state``
    through Drake's ``InverseDynamicsController`` (see ``diagram.build_velocity_cascade``).
    Inputs ``state`` (14), ``desired_pose``, ``desired_twist`` (6); outputs
    ``desired_state`` (14) and ``status`` (:data:`DIFFIK_STATUS_FIELDS`).
    """

    def __init__(self, config=None, dynamics: PandaDynamics | None = None):
        from .diffik import DiffIkConfig, DiffIkSolver

        super().__init__()
        self.config = config if config is not None else DiffIkConfig()
        self.solver = DiffIkSolver(self.config)
        self.kin = dynamics if dynamics is not None else PandaDynamics()
        self._inputs = (
            self.DeclareVectorInputPort("state", 2 * NQ),
            self.DeclareAbstractInputPort("desired_pose", AbstractValue.Make(RigidTransform())),
            self.DeclareVectorInputPort("desired_twist", 6),
        )
        n = len(DIFFIK_STATUS_FIELDS)
        self._n = n
        self._state = self.DeclareDiscreteState(2 * NQ + n)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.config.control_period, 0.0, self._update)
        tickets = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "desired_state", 2 * NQ, self._calc_desired, prerequisites_of_calc=tickets
        )
        self.DeclareVectorOutputPort("status", n, self._calc_status, prerequisites_of_calc=tickets)

    def _initialize(self, context, discrete_state):
        x = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        out = np.zeros(2 * NQ + self._n)
        out[:NQ] = x[:NQ] if np.isfinite(x).all() else 0.0
        discrete_state.set_value(self._state, out)

    def _update(self, context, discrete_state):
        out = context.get_discrete_state(self._state).get_value().copy()
        q_des, qd_prev, status = out[:NQ], out[NQ : 2 * NQ], out[2 * NQ :]
        state_port, pose_port, twist_port = self._inputs
        x = np.asarray(state_port.Eval(context), dtype=float)
        X_ref = pose_port.Eval(context).GetAsMatrix4()
        v_ref = np.asarray(twist_port.Eval(context), dtype=float)
        if np.isfinite(x).all() and np.isfinite(X_ref).all() and np.isfinite(v_ref).all():
            q = x[:NQ]
            X, J = self.kin.ee_pose_and_jacobian(q)
            r = self.solver.solve(q, X, J, X_ref, v_ref, qd_prev)
            qd, ok, solve_time = r.qd, r.ok, r.solve_time
        else:
            lim = self.config.limits
            step = lim.qdd_max * self.config.control_period
            qd, ok, solve_time = qd_prev - np.clip(qd_prev, -step, step), False, 0.0
        out[NQ : 2 * NQ] = qd
        out[:NQ] = q_des + self.config.control_period * qd
        status[0] = float(ok)
        status[1] = 0.0 if ok else status[1] + 1
        status[2] += 0.0 if ok else 1.0
        status[3] = solve_time
        discrete_state.set_value(self._state, out)

    def _calc_desired(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[: 2 * NQ])

    def _calc_status(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[2 * NQ :])
