"""The acceleration-based position MPC (ch. 5, 5.38–5.41).

State ``x = [p; ṗ]``, input ``u = p̈``, target ``x_t = [p_t; 0]`` (5.40), with

    A = [I, T·I; 0, I],   B = [T²/2·I; T·I]                                  (5.41)

Polyhedra on ``position``, ``velocity``, ``acceleration`` and ``jerk`` (5.53–5.56) come
from a :class:`ConstraintSet`; the configuration's first three components of ``v_max``,
``a_max``, ``j_max`` give boxes (set them to ``None`` to rely on polyhedra alone).
"""

from __future__ import annotations

import numpy as np

from .base import CondensedMpc, finite_vector
from .condensed import Channel, double_integrator
from .config import MpcConfig
from .constraints import ConstraintSet, Polyhedron
from .horizon import PositionHorizon

__all__ = ["PositionMPC"]


class PositionMPC(CondensedMpc):
    """``PositionMPC(config).solve(p, pd, p_target) -> PositionHorizon``.

    ``config.weights``: the linear (first three) components of ``pose``/``twist`` weight
    position/velocity over the horizon (``stage_cost``), of ``terminal_pose``/
    ``terminal_twist`` at step h, and of ``input`` the acceleration.
    """

    nx, nu = 6, 3
    channels = {
        "position": Channel("state", slice(0, 3)),
        "velocity": Channel("state", slice(3, 6)),
        "acceleration": Channel("input"),
        "jerk": Channel("rate"),
    }

    def __init__(self, config: MpcConfig):
        super().__init__(config)
        tau = self.config.step_durations
        self._A, self._B = zip(*(double_integrator(t, 3) for t in tau), strict=True)
        c = self.config

        def box(b):
            return None if b is None else Polyhedron.symmetric_box(b[:3])

        self._boxes = ConstraintSet(
            velocity=box(c.v_max), acceleration=box(c.a_max), jerk=box(c.j_max)
        )

    def _box_sets(self) -> ConstraintSet:
        return self._boxes

    def _weight_vectors(self):
        w = self.config.weights
        stage = np.concatenate((w.pose[:3], w.twist[:3]))
        terminal = np.concatenate((w.terminal_pose[:3], w.terminal_twist[:3]))
        return stage, terminal, w.input[:3]

    def _substep(self, k: int, s: float):
        return double_integrator(s, 3)

    def solve(
        self,
        p,
        pd,
        p_target,
        a_prev=None,
        constraints: ConstraintSet | None = None,
        elapsed: float | None = None,
    ) -> PositionHorizon:
        p = finite_vector("p", p, 3)
        pd = finite_vector("pd", pd, 3)
        p_target = finite_vector("p_target", p_target, 3)
        if a_prev is not None:
            a_prev = finite_vector("a_prev", a_prev, 3)
        h = self.config.horizon_steps
        x0 = np.concatenate((p, pd))
        goal = np.tile(np.concatenate((p_target, np.zeros(3))), h)
        out = self._solve_qp(self._A, self._B, x0, goal, constraints, a_prev, elapsed)
        times = self.config.knot_times
        if out.U is None:
            n = h + 1
            return PositionHorizon(
                times,
                np.repeat(p[None], n, 0),
                np.repeat(pd[None], n, 0),
                np.zeros((n, 3)),
                np.zeros((h, 3)),
                out.status,
                out.solve_time,
            )
        U = out.U.reshape(h, 3)
        states = np.vstack((x0, self._qp.predict(x0, out.U)))
        acc = np.vstack((U, U[-1]))
        return PositionHorizon(
            times,
            states[:, :3],
            states[:, 3:],
            acc,
            np.diff(acc, axis=0) / self.config.step_durations[:, None],
            "ok",
            out.solve_time,
            out.solver,
        )
