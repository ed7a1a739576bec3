"""``WorkspaceAnalyzer``: turns the measured robot state and the world into the MPC's
constraint set, by intersecting its configured sources (5.73–5.82).

Inputs

- ``state`` (q, q̇: 14),
- ``human_positions`` (3k, world frame; optional),
- ``R_q`` and ``R_qd`` (1 each; optional): the reachable-set and twist-capacity scaling
  factors of §5.4 (5.83–5.92) in [0, 1]. Every source that is a dataclass with an ``R_q``
  or ``R_qd`` field (the ReachableSet, the capacity polytopes) is evaluated with the
  current value, so the scaling lives in the source and the analyzer only forwards it.

The constraints use the inputs' values at the time they are computed (a sensor sample is
used in the tick it arrives: a value held from the previous step would let a plan follow a
bound that has fallen since). Every update (at initialisation, then every
``latch_period`` seconds, or at each simulator step if it is None) also latches the
valid inputs into discrete state, which is what an input that is not finite, or
unconnected, is replaced by: a human position or factor that is not finite is
rejected (the last valid value is used and the rejection counted); a factor outside
[0, 1] is clipped into it and counted. The factors start as those given to the
constructor. Where the humans are is *unknown* until a valid position has arrived, and
again once the last valid one is older than ``max_human_age``: the sources then see NaN
positions and take the worst case (the human modulation's slowest bound, V_m), and the
status says so.

Outputs ``constraints`` (the ConstraintSet, computed when the MPC reads it) and
``status``, a vector named by :data:`ANALYZER_STATUS_FIELDS`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from ..arrays import all_finite
from ..mpc.constraints import ConstraintSet, intersection
from ..robot import NQ, PandaDynamics
from .base import ConstraintSource, Measurement
from .human import nearest_human_distance

__all__ = ["ANALYZER_STATUS_FIELDS", "SCALING_FACTORS", "WorkspaceAnalyzer", "with_factors"]

ANALYZER_STATUS_FIELDS = (
    "rejected_humans",  # updates whose human positions were not finite (value kept)
    "rejected_factors",  # non-finite R_q / R_qd values (value kept)
    "clipped_factors",  # R_q / R_qd values outside [0, 1] (clipped)
    "human_distance",  # m, end effector to the nearest human (inf without humans, 0 unknown)
    "R_q",  # the factors in use
    "R_qd",
    "humans_unknown",  # 1 while no valid human position is known (none yet, or too old)
)
SCALING_FACTORS = ("R_q", "R_qd")


def _check_factor(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return value


_NO_CONSTRAINTS = ConstraintSet()


def with_factors(source, factors: dict[str, float]):
    """``source`` with its ``R_q`` / ``R_qd`` dataclass fields set to ``factors`` (others as
    they are); a source without such fields is returned unchanged."""
    if not dataclasses.is_dataclass(source) or isinstance(source, type):
        return source
    names = {f.name for f in dataclasses.fields(source)}
    changes = {k: v for k, v in factors.items() if k in names and getattr(source, k) != v}
    return dataclasses.replace(source, **changes) if changes else source


class WorkspaceAnalyzer(LeafSystem):
    def __init__(
        self,
        sources: list[ConstraintSource] | tuple = (),
        max_humans: int = 1,
        dynamics: PandaDynamics | None = None,
        R_q: float = 1.0,
        R_qd: float = 1.0,
        max_human_age: float = 0.1,
        latch_period: float | None = None,
    ):
        super().__init__()
        self.sources = tuple(sources)
        for s in self.sources:
            if not callable(getattr(s, "constraints", None)):
                raise TypeError(f"{s!r} is not a constraint source (no constraints(m) method)")
        if isinstance(max_humans, bool) or not (isinstance(max_humans, int) and max_humans >= 0):
            raise ValueError(f"max_humans must be an integer >= 0, got {max_humans!r}")
        real = isinstance(max_human_age, (int, float)) and not isinstance(max_human_age, bool)
        if not (real and math.isfinite(max_human_age) and max_human_age > 0):
            raise ValueError(
                f"max_human_age must be finite and > 0 seconds, got {max_human_age!r}"
            )
        self.max_human_age = float(max_human_age)
        defaults = [_check_factor("R_q", R_q), _check_factor("R_qd", R_qd)]
        self.kin = dynamics if dynamics is not None else PandaDynamics()
        self.max_humans = max_humans
        self._state_port = self.DeclareVectorInputPort("state", 2 * NQ)
        self._humans_port = self.DeclareVectorInputPort("human_positions", 3 * max_humans)
        self._factor_ports = [self.DeclareVectorInputPort(n, 1) for n in SCALING_FACTORS]
        # the last valid human positions and when they arrived (unknown until then)
        self._humans = self.DeclareDiscreteState(np.full(3 * max_humans, np.nan))
        self._human_time = self.DeclareDiscreteState([-np.inf])
        self._factors = self.DeclareDiscreteState(defaults)
        self._counts = self.DeclareDiscreteState(3)  # the first three status fields
        self.DeclareInitializationDiscreteUpdateEvent(self._latch)
        if latch_period is None:
            self.DeclarePerStepDiscreteUpdateEvent(self._latch)
        elif isinstance(latch_period, (int, float)) and math.isfinite(latch_period) and (
            latch_period > 0
        ):
            self.DeclarePeriodicDiscreteUpdateEvent(float(latch_period), 0.0, self._latch)
        else:
            raise ValueError(
                f"latch_period must be None or finite and > 0 seconds, got {latch_period!r}"
            )
        self.DeclareAbstractOutputPort(
            "constraints", lambda: AbstractValue.Make(ConstraintSet()), self._calc_constraints
        )
        self.DeclareVectorOutputPort("status", len(ANALYZER_STATUS_FIELDS), self._calc_status)
        # sources specialised to recent factor values: replace() re-runs their validation
        self._specialised: dict[tuple[float, float], tuple] = {}

    def _latch(self, context, discrete_state):
        # discrete_state starts as a copy of the current values: only what changes is set
        counts = None  # copied from the context the first time one is counted
        if self.max_humans and self._humans_port.HasValue(context):
            h = self._humans_port.Eval(context)
            if all_finite(h):
                discrete_state.set_value(self._humans, h)
                discrete_state.set_value(self._human_time, [context.get_time()])
            else:
                counts = context.get_discrete_state(self._counts).get_value().copy()
                counts[0] += 1
        factors = None
        for i, port in enumerate(self._factor_ports):
            if not port.HasValue(context):
                continue
            if factors is None:
                factors = context.get_discrete_state(self._factors).get_value().copy()
            r = float(port.Eval(context)[0])
            if math.isfinite(r) and 0.0 <= r <= 1.0:
                factors[i] = r
                continue
            if counts is None:
                counts = context.get_discrete_state(self._counts).get_value().copy()
            if not math.isfinite(r):
                counts[1] += 1
                continue
            counts[2] += 1
            factors[i] = min(max(r, 0.0), 1.0)
        if factors is not None:
            discrete_state.set_value(self._factors, factors)
        if counts is not None:
            discrete_state.set_value(self._counts, counts)

    def factors(self, context) -> dict[str, float]:
        """``{"R_q": ..., "R_qd": ...}`` in use: each input's current value clipped to
        [0, 1], or the last valid one when it is not finite or not connected."""
        return dict(zip(SCALING_FACTORS, self._factor_values(context), strict=True))

    def _factor_values(self, context) -> tuple[float, float]:
        """:meth:`factors` as the tuple (R_q, R_qd)."""
        values = context.get_discrete_state(self._factors).get_value().tolist()
        for i, port in enumerate(self._factor_ports):
            if port.HasValue(context):
                r = float(port.Eval(context)[0])
                if math.isfinite(r):
                    values[i] = min(max(r, 0.0), 1.0)
        return tuple(values)

    def humans(self, context) -> np.ndarray:
        """(k, 3) human positions in use: the input's current value, or the last valid one
        when it is not finite or not connected, or NaN (unknown) when there is none younger
        than ``max_human_age``."""
        if self.max_humans and self._humans_port.HasValue(context):
            h = self._humans_port.Eval(context)
            if all_finite(h):
                return np.array(h, dtype=float).reshape(-1, 3)
        age = context.get_time() - context.get_discrete_state(self._human_time).get_value()[0]
        if age > self.max_human_age:
            return np.full((self.max_humans, 3), np.nan)
        return context.get_discrete_state(self._humans).get_value().reshape(-1, 3)

    def measurement(self, context) -> Measurement:
        x = np.asarray(self._state_port.Eval(context), dtype=float)
        q, qd = x[:NQ], x[NQ:]
        X, J, v = self.kin.ee_kinematics(q, qd)  # the twist the controller has, if it has it
        return Measurement(context.get_time(), q, qd, X, v, J, self.humans(context))

    def active_sources(self, context) -> tuple:
        """The sources with the current factors applied (``with_factors``)."""
        key = self._factor_values(context)
        sources = self._specialised.get(key)
        if sources is None:
            if len(self._specialised) > 16:
                self._specialised.clear()
            f = dict(zip(SCALING_FACTORS, key, strict=True))
            sources = self._specialised[key] = tuple(with_factors(s, f) for s in self.sources)
        return sources

    def _calc_constraints(self, context, output):
        if not self.sources:  # nothing to measure for
            output.set_value(_NO_CONSTRAINTS)
            return
        m = self.measurement(context)
        output.set_value(intersection(s.constraints(m) for s in self.active_sources(context)))

    def _calc_status(self, context, output: BasicVector):
        counts = context.get_discrete_state(self._counts).get_value()
        unknown = 0.0
        if self.max_humans:
            m = self.measurement(context)
            distance = nearest_human_distance(m.X[:3, 3], m.humans)
            if math.isnan(distance):  # assumed as close as can be
                distance, unknown = 0.0, 1.0
        else:
            distance = np.inf
        f = self.factors(context)
        output.SetFromVector(
            np.concatenate((counts, [distance, f["R_q"], f["R_qd"], unknown]))
        )
