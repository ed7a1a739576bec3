"""``TangentSpaceMPC``: the MPC as a Drake LeafSystem with its own periodic update.

Every ``period`` seconds it lifts the measured end-effector pose and the target, solves
the condensed QP and stores the new :class:`Horizon` with the time it was computed. Its
outputs sample the stored horizon at the context time (4.58–4.59), so they depend on
state only (no direct feedthrough) and stay smooth between updates.

What the plan goes to, the *goal*, is the target input when it is a pose
(:func:`~drake_lmpc.lie.checked_pose`). A refused target (not finite, not a pose) never
moves the robot anywhere new: the goal stays the last valid target, or,
while no valid target has been seen, the end-effector pose measured when the system
started (or first measured), held at rest. Re-planning goes on from the measured state
towards that goal, so the robot brakes within the MPC's limits.

When a solve fails (infeasible, solver failure, a solution that breaks its constraints)
or the measured pose or twist is not finite, the system keeps following its last
successful horizon (thesis §4.5, §5.4.8). Before any solve succeeds, the plan is a
standstill at the measured pose. The status port counts each event by kind and says what
the goal is (:data:`GOALS`).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from .. import lie
from ..arrays import all_finite
from .acceleration import AccelerationMPC
from .constraints import ConstraintSet
from .horizon import Horizon
from .velocity import VelocityMPC

__all__ = ["GOALS", "STATUS_FIELDS", "TangentSpaceMPC"]

#: Entries of the ``status`` output port, in order.
STATUS_FIELDS = (
    "last_solve_ok",  # 1 if the last attempted update produced a new horizon
    "consecutive_failures",  # failed or rejected updates since the last success
    "solve_time",  # seconds spent in the QP solver by the last attempted solve
    "total_failures",  # failed solves since initialisation
    "rejected_inputs",  # updates with a refused input: target or measurement (below)
    "horizon_age",  # seconds since the horizon being followed was computed
    "used_fallback",  # 1 if the last new horizon came from the fallback solver
    "rejected_targets",  # updates whose target was refused (the goal was kept)
    "rejected_measurements",  # updates skipped: measured pose or twist not finite / a pose
    "goal",  # what the plan goes to: an index into GOALS
)

#: Values of the ``goal`` status field: the target input; the pose measured at start,
#: held while no valid target has been seen; the last valid target (the input is refused).
GOALS = ("target", "hold_measured_pose", "last_valid_target")
_TARGET, _HOLD, _LAST_VALID = range(3)

# discrete state layout
(
    _T_SOLVE, _OK, _CONSEC, _SOLVE_TIME, _FAILS, _REJECTS, _FALLBACK, _REJ_TARGET,
    _REJ_MEASURED, _GOAL,
) = range(10)  # fmt: skip


class _Followed:
    """The abstract state: the horizon being followed, the time it was computed (one
    state read gives both; ``status`` keeps that time too) and the goal (4×4, None until
    a pose was measured). Immutable, so Drake's state copies share it."""

    __slots__ = ("horizon", "t_solve", "goal")

    def __init__(self, horizon: Horizon, t_solve: float, goal: np.ndarray | None):
        self.horizon = horizon
        self.t_solve = float(t_solve)
        self.goal = goal

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self


def _standstill(X: np.ndarray, mpc, interpolation: str) -> Horizon:
    return Horizon.holding(mpc.config.knot_times, X, np.zeros(6), "standstill", 0.0, interpolation)


class TangentSpaceMPC(LeafSystem):
    """Re-plans the end-effector pose over a receding horizon every ``period`` seconds.

    Input ports
        ``ee_pose`` (RigidTransform, X_WE), ``ee_twist`` (6, body twist ``[v; ω]`` in E),
        ``target_pose`` (RigidTransform), ``constraints`` (ConstraintSet; optional —
        unconnected means only the configuration's boxes).
    Output ports
        ``horizon`` (Horizon), ``desired_pose`` (RigidTransform), ``desired_twist`` (6),
        ``desired_acceleration`` (6), ``status`` (see :data:`STATUS_FIELDS`).

    ``mpc`` is an :class:`AccelerationMPC` (ch. 4–5) or a :class:`VelocityMPC` (ch. 3).
    ``execution_period`` (default ``period``) is the control period of the block that
    executes the plan: a new plan's first input may differ from the one being executed by
    at most the rate bound times this period (jerk for the acceleration MPC, twist rate for
    the velocity MPC), so the executed motion never jumps past its bounds.
    The MPC object keeps the warm start between solves; it belongs to this system, so
    one instance serves one simulation at a time.

    ``periodic=False`` declares no periodic event: the loop that owns the diagram re-plans
    with :meth:`plan` at the period's times instead (the LCM loop does it after the
    period's command is out, since a plan is only followed from the next period on).
    """

    def __init__(
        self,
        mpc: AccelerationMPC | VelocityMPC,
        period: float = 1e-3,
        execution_period: float | None = None,
        periodic: bool = True,
    ):
        super().__init__()
        if not isinstance(mpc, (AccelerationMPC, VelocityMPC)):
            raise TypeError(f"mpc must be an AccelerationMPC or VelocityMPC, got {type(mpc)}")
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise ValueError(f"period must be finite and > 0 seconds, got {period!r}")
        self.mpc = mpc
        self.period = float(period)
        # the control period over which a new plan's first input replaces the old one
        ep = self.period if execution_period is None else execution_period
        if not (isinstance(ep, (int, float)) and math.isfinite(ep) and ep > 0):
            raise ValueError(f"execution_period must be finite and > 0 seconds, got {ep!r}")
        self.execution_period = float(ep)
        self._uses_acceleration = isinstance(mpc, AccelerationMPC)
        self._interp = mpc.config.acceleration_interpolation

        self._inputs = (
            self.DeclareAbstractInputPort("ee_pose", AbstractValue.Make(RigidTransform())),
            self.DeclareVectorInputPort("ee_twist", 6),
            self.DeclareAbstractInputPort("target_pose", AbstractValue.Make(RigidTransform())),
        )
        self._constraints_port = self.DeclareAbstractInputPort(
            "constraints", AbstractValue.Make(ConstraintSet())
        )

        self._horizon_index = self.DeclareAbstractState(
            AbstractValue.Make(_Followed(_standstill(np.eye(4), mpc, self._interp), 0.0, None))
        )
        self._status_index = self.DeclareDiscreteState(np.zeros(len(STATUS_FIELDS)))

        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        if periodic:
            self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        self.periodic = bool(periodic)

        state = {self.all_state_ticket(), self.time_ticket()}
        self.DeclareAbstractOutputPort(
            "horizon",
            lambda: AbstractValue.Make(_standstill(np.eye(4), mpc, self._interp)),
            self._calc_horizon,
            prerequisites_of_calc={self.all_state_ticket()},
        )
        self.DeclareAbstractOutputPort(
            "desired_pose",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc=state,
        )
        self.DeclareVectorOutputPort(
            "desired_twist", 6, self._calc_twist, prerequisites_of_calc=state
        )
        self.DeclareVectorOutputPort(
            "desired_acceleration", 6, self._calc_acceleration, prerequisites_of_calc=state
        )
        self.DeclareVectorOutputPort(
            "status", len(STATUS_FIELDS), self._calc_status, prerequisites_of_calc=state
        )

    # ------------------------------------------------------------------ helpers
    def _followed(self, context) -> tuple[Horizon, float]:
        f = context.get_abstract_state(self._horizon_index).get_value()
        return f.horizon, context.get_time() - f.t_solve

    def _read_inputs(self, context):
        """``(X, v, X_target, constraints)``: the measured pose and twist (None if either is
        refused), the target (None if refused; the port must be connected or fixed) and the
        constraint set (None if unconnected)."""
        pose_port, twist_port, target_port = self._inputs
        X = lie.checked_pose(pose_port.Eval(context))
        v = twist_port.Eval(context)
        if X is None or not all_finite(v):
            X = v = None
        Xt = lie.checked_pose(target_port.Eval(context))
        constraints = None
        if self._constraints_port.HasValue(context):
            constraints = self._constraints_port.Eval(context)
        return X, v, Xt, constraints

    # ------------------------------------------------------------------ events
    def _initialize(self, context, state):
        status = np.zeros(len(STATUS_FIELDS))
        status[_T_SOLVE] = context.get_time()
        X = self._read_inputs(context)[0]
        plan_at = X if X is not None else np.eye(4)
        state.get_mutable_abstract_state(self._horizon_index).set_value(
            _Followed(_standstill(plan_at, self.mpc, self._interp), status[_T_SOLVE], None)
        )
        self.mpc.reset()
        self._solve_into(context, state, status, hold=_HOLD)

    def plan(self, root_context) -> None:
        """Re-plan now, in ``root_context`` (this system's or a diagram's holding it): what
        the periodic event does, for a loop that schedules it (``periodic=False``)."""
        self.ExecuteForcedEvents(self.GetMyMutableContextFromRoot(root_context), publish=False)

    def _update(self, context, state):
        status = context.get_discrete_state(self._status_index).get_value().copy()
        self._solve_into(context, state, status, hold=int(status[_GOAL]))

    def _solve_into(self, context, state, status, hold):
        """One re-plan. ``hold``: the goal kind before this update (a refused target keeps
        holding the measured pose if no valid target was seen yet)."""
        t = context.get_time()
        X, v, Xt, constraints = self._read_inputs(context)
        followed = state.get_abstract_state(self._horizon_index).get_value()
        goal = followed.goal
        if Xt is not None:
            goal, kind = Xt, _TARGET
        else:
            status[_REJ_TARGET] += 1
            kind = _LAST_VALID if hold in (_TARGET, _LAST_VALID) and goal is not None else _HOLD
            if goal is None:  # nothing held yet: the pose measured now (None if refused)
                goal = X
        status[_GOAL] = kind
        if X is None or Xt is None:
            status[_REJECTS] += 1
        if X is None:  # nothing to plan from: keep following the last plan
            status[_OK] = 0.0
            status[_CONSEC] += 1
            status[_REJ_MEASURED] += 1
            self._store(state, status, followed, followed.horizon, followed.t_solve, goal)
            return
        hz_old, age = followed.horizon, t - followed.t_solve
        elapsed = age if age > 0 else None
        if self._uses_acceleration:
            a_prev = self._executed_acceleration(hz_old, age)
            # a_prev was applied one period ago, even after a streak of failed solves
            hz = self.mpc._solve(  # the inputs are checked (_read_inputs)
                X, v, goal, a_prev, constraints, elapsed, self.execution_period
            )
        else:
            # the rate bound (3.49) is on the command: from the twist being executed
            hz = self.mpc._solve(
                X, v, goal, constraints, elapsed, self.execution_period, hz_old.sample_twist(age)
            )
        status[_SOLVE_TIME] = hz.solve_time
        if hz.ok:
            status[_OK] = 1.0
            status[_CONSEC] = 0.0
            status[_T_SOLVE] = t
            status[_FALLBACK] = float(hz.solver != self.mpc.config.solver.solver)
            self._store(state, status, followed, hz, t, goal)
        else:
            status[_OK] = 0.0
            status[_CONSEC] += 1
            status[_FAILS] += 1
            self._store(state, status, followed, hz_old, followed.t_solve, goal)

    def _store(self, state, status, old, horizon, t_solve, goal):
        """The new status, and the followed horizon and goal if they differ from ``old``."""
        if horizon is not old.horizon or goal is not old.goal:
            state.get_mutable_abstract_state(self._horizon_index).set_value(
                _Followed(horizon, t_solve, goal)
            )
        state.get_mutable_discrete_state(self._status_index).set_value(status)

    # ------------------------------------------------------------------ outputs
    def _calc_horizon(self, context, output):
        output.set_value(context.get_abstract_state(self._horizon_index).get_value().horizon)

    def _calc_pose(self, context, output):
        hz, age = self._followed(context)
        # in place: a 4×4 to Isometry3 costs half of building a RigidTransform
        output.get_mutable_value().SetFromIsometry3(hz.sample_pose(age))

    def _calc_twist(self, context, output: BasicVector):
        hz, age = self._followed(context)
        output.SetFromVector(hz.sample_twist(age))

    def _calc_acceleration(self, context, output: BasicVector):
        hz, age = self._followed(context)
        output.SetFromVector(self._executed_acceleration(hz, age))

    def _executed_acceleration(self, hz: Horizon, age: float) -> np.ndarray:
        """A fresh plan's acceleration as planned; a stale one's (solves failing) linearly
        interpolated (4.58): held accelerations would jump at the stale plan's knots by up
        to j_max·T, while interpolated ones change at the planned jerk, within j_max."""
        if age <= self.period + 1e-12:
            return hz.sample_acceleration(age)
        return hz.sample_acceleration(age, "linear")

    def _calc_status(self, context, output: BasicVector):
        s = context.get_discrete_state(self._status_index).get_value()
        _, age = self._followed(context)
        output.SetFromVector(
            [s[_OK], s[_CONSEC], s[_SOLVE_TIME], s[_FAILS], s[_REJECTS], age, s[_FALLBACK],
             s[_REJ_TARGET], s[_REJ_MEASURED], s[_GOAL]]
        )  # fmt: skip
