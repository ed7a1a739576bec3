"""``WorkspaceAnalyzer``: turns the measured robot state and the world into the MPC's
constraint set, by intersecting its configured sources (5.73–5.82).

Inputs ``state`` (q, q̇: 14) and ``human_positions`` (3k, world frame; optional). Output
``constraints`` (ConstraintSet) computed when the MPC reads it, and ``status``
(``[rejected_inputs]``). A human position that is not finite is rejected: the last valid
value is kept and the rejection is counted.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from ..mpc.constraints import ConstraintSet
from ..robot import NQ, PandaDynamics
from .base import ConstraintSource, Measurement

__all__ = ["WorkspaceAnalyzer"]


class WorkspaceAnalyzer(LeafSystem):
    def __init__(
        self,
        sources: list[ConstraintSource] | tuple = (),
        max_humans: int = 1,
        dynamics: PandaDynamics | None = None,
    ):
        super().__init__()
        self.sources = tuple(sources)
        for s in self.sources:
            if not callable(getattr(s, "constraints", None)):
                raise TypeError(f"{s!r} is not a constraint source (no constraints(m) method)")
        if not (isinstance(max_humans, int) and max_humans >= 0):
            raise ValueError(f"max_humans must be an integer >= 0, got {max_humans!r}")
        self.kin = dynamics if dynamics is not None else PandaDynamics()
        self.max_humans = max_humans
        self.DeclareVectorInputPort("state", 2 * NQ)
        self._humans_port = self.DeclareVectorInputPort("human_positions", 3 * max_humans)
        # last valid human positions (far away until one is seen) and the rejection count
        self._humans = self.DeclareDiscreteState(np.full(3 * max_humans, 1e3))
        self._rejects = self.DeclareDiscreteState(1)
        if max_humans:
            self.DeclarePerStepDiscreteUpdateEvent(self._latch_humans)
        self.DeclareAbstractOutputPort(
            "constraints", lambda: AbstractValue.Make(ConstraintSet()), self._calc_constraints
        )
        self.DeclareVectorOutputPort("status", 1, self._calc_status)

    def _latch_humans(self, context, discrete_state):
        if not self._humans_port.HasValue(context):
            return
        h = np.asarray(self._humans_port.Eval(context), dtype=float)
        if np.isfinite(h).all():
            discrete_state.set_value(self._humans, h)
        else:
            n = context.get_discrete_state(self._rejects).get_value()[0]
            discrete_state.set_value(self._rejects, [n + 1])

    def measurement(self, context) -> Measurement:
        x = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        q, qd = x[:NQ], x[NQ:]
        X, J = self.kin.ee_pose_and_jacobian(q)
        humans = context.get_discrete_state(self._humans).get_value().reshape(-1, 3)
        return Measurement(context.get_time(), q, qd, X, J @ qd, J, humans)

    def _calc_constraints(self, context, output):
        m = self.measurement(context)
        sets = ConstraintSet()
        for s in self.sources:
            sets = sets.intersect(s.constraints(m))
        output.set_value(sets)

    def _calc_status(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._rejects).get_value())
