"""Live mode: the ch. 4–5 cascade played by hand in Meshcat.

:class:`LiveControls` turns Meshcat sliders (the target pose, R_q, R_q̇ (5.90, 5.92), a
velocity-limit scale and a human position) into the cascade's inputs;
:func:`build_interactive` wires them, the cascade and its scene
(:mod:`drake_lmpc.viz`); :func:`run_interactive` simulates it paced at real time.
This module sits on top of :mod:`drake_lmpc.diagram` (which draws through
:mod:`drake_lmpc.viz` and never imports this module).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from .mpc.constraints import ConstraintSet, Polyhedron
from .runs import note_simulated
from .viz import set_default_camera

__all__ = [
    "FACTOR_SLIDERS",
    "LiveControls",
    "ScaledTwistBox",
    "VelocityScale",
    "build_interactive",
    "run_interactive",
]


class VelocityScale:
    """A shared scale in [0, 1] that :class:`LiveControls` writes and
    :class:`ScaledTwistBox` reads.

    The analyzer's only run-time inputs are the humans and R_q, R_q̇, so this scale
    reaches its constraint set through the source object: LiveControls sets ``value`` in
    its periodic update, and the analyzer, which recomputes its constraints whenever the
    plant state changes (every step), uses it from the next step on.
    """

    def __init__(self, value: float = 1.0):
        self.value = value

    @property
    def value(self) -> float:
        return self._value

    @value.setter
    def value(self, v: float) -> None:
        v = float(v)
        if not (0.0 <= v <= 1.0):
            raise ValueError(f"velocity scale must be in [0, 1], got {v!r}")
        self._value = v


class ScaledTwistBox:
    """Constraint source: the symmetric box |v_i| <= scale · v_max,i on the body twist.

    ``v_max``: six bounds ``[linear; angular]`` (the MPC's own box, Table 4.2, by default);
    ``scale``: a :class:`VelocityScale`. At scale 0 the box is the point 0 (standstill).
    """

    name = "scaled_twist_box"

    def __init__(self, scale: VelocityScale, v_max=None):
        if not isinstance(scale, VelocityScale):
            raise TypeError(f"scale must be a VelocityScale, got {type(scale).__name__}")
        if v_max is None:
            from .mpc import MpcConfig

            v_max = MpcConfig().v_max
        v = np.broadcast_to(np.asarray(v_max, dtype=float), (6,)).copy()
        if not (np.isfinite(v).all() and (v > 0).all()):
            raise ValueError(f"v_max must be six finite positive bounds, got {v_max!r}")
        self.scale, self.v_max = scale, v

    def constraints(self, m) -> ConstraintSet:
        return ConstraintSet(twist=Polyhedron.symmetric_box(self.scale.value * self.v_max))


_POSE_SLIDERS = (
    ("target x [m]", -0.85, 0.85, 0.005),
    ("target y [m]", -0.85, 0.85, 0.005),
    ("target z [m]", 0.0, 1.2, 0.005),
    ("target roll [rad]", -math.pi, math.pi, 0.01),
    ("target pitch [rad]", -math.pi, math.pi, 0.01),
    ("target yaw [rad]", -math.pi, math.pi, 0.01),
)
_HUMAN_SLIDERS = (
    ("human x [m]", -2.5, 2.5, 0.01),
    ("human y [m]", -2.5, 2.5, 0.01),
    ("human z [m]", 0.0, 2.0, 0.01),
)
FACTOR_SLIDERS = ("R_q", "R_qd", "velocity scale")


class LiveControls(LeafSystem):
    """Meshcat sliders → the cascade's inputs, read every ``period`` into discrete state.

    Output ports: ``target_pose`` (RigidTransform from x, y, z, roll, pitch, yaw),
    ``R_q``, ``R_qd`` (1 each, §5.4.6–5.4.7), ``velocity_scale`` (1; also written to
    ``velocity_scale`` object, see :class:`VelocityScale`) and, with ``humans=True``,
    ``human_positions`` (3). Slider values are latched at each update, so outputs change
    only at update times, as for any sampled input.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        target: RigidTransform,
        period: float = 0.05,
        velocity_scale: VelocityScale | None = None,
        humans: bool = True,
        human_position=(1.6, 0.0, 0.9),
    ):
        super().__init__()
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise ValueError(f"period must be finite and > 0 seconds, got {period!r}")
        self.meshcat = meshcat
        self.velocity_scale = velocity_scale if velocity_scale is not None else VelocityScale()
        rpy = RollPitchYaw(target.rotation()).vector()
        initial = list(target.translation()) + list(rpy)
        self._names = [n for n, *_ in _POSE_SLIDERS] + list(FACTOR_SLIDERS)
        for (name, lo, hi, step), v in zip(_POSE_SLIDERS, initial, strict=True):
            meshcat.AddSlider(name, lo, hi, step, v)
        for name in ("R_q", "R_qd"):
            meshcat.AddSlider(name, 0.0, 1.0, 0.01, 1.0)
        meshcat.AddSlider("velocity scale", 0.0, 1.0, 0.01, self.velocity_scale.value)
        if humans:
            for (name, lo, hi, step), v in zip(_HUMAN_SLIDERS, human_position, strict=True):
                meshcat.AddSlider(name, lo, hi, step, v)
            self._names += [n for n, *_ in _HUMAN_SLIDERS]
        self._values = self.DeclareDiscreteState(self._read())
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        s = {self.xd_ticket()}
        self.DeclareAbstractOutputPort(
            "target_pose",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_target,
            prerequisites_of_calc=s,
        )
        for i, name in enumerate(("R_q", "R_qd", "velocity_scale")):
            self.DeclareVectorOutputPort(name, 1, self._value_calc(6 + i), prerequisites_of_calc=s)
        if humans:
            self.DeclareVectorOutputPort(
                "human_positions",
                3,
                lambda ctx, out: out.SetFromVector(self._state(ctx)[9:12]),
                prerequisites_of_calc=s,
            )

    def _read(self) -> np.ndarray:
        return np.array([self.meshcat.GetSliderValue(n) for n in self._names])

    def _state(self, context) -> np.ndarray:
        return context.get_discrete_state(self._values).get_value()

    def _update(self, context, discrete_state):
        values = self._read()
        self.velocity_scale.value = min(max(values[8], 0.0), 1.0)
        discrete_state.set_value(self._values, values)

    def _value_calc(self, i):
        return lambda ctx, out: out.SetFromVector(self._state(ctx)[i : i + 1])

    def _calc_target(self, context, output):
        v = self._state(context)
        output.set_value(RigidTransform(RollPitchYaw(v[3:6]), v[:3]))


def build_interactive(meshcat: Meshcat, config=None, realism=None) -> Diagram:
    """The ch. 4–5 cascade with its scene, driven by :class:`LiveControls` sliders, on the
    simulated robot ``realism`` (a :class:`~drake_lmpc.station.realism.Realism`; None:
    the nominal one).

    ``config``: a :class:`~drake_lmpc.diagram.CascadeConfig` (default: a 10 ms MPC period
    so that the loop keeps up with real time, and the sources TwistCapacity, ReachableSet
    and HumanVelocityModulation). A :class:`ScaledTwistBox` driven by the velocity-scale
    slider is appended to its sources; ``max_humans`` must be 1 (one human slider set).
    """
    import dataclasses

    from .diagram import CascadeConfig, build_cascade
    from .robot import PandaKinematics
    from .workspace import HumanVelocityModulation, ReachableSet, TwistCapacity

    if config is None:
        config = CascadeConfig(
            mpc_period=0.01,
            workspace_sources=(TwistCapacity(), ReachableSet(), HumanVelocityModulation()),
        )
    if not isinstance(config, CascadeConfig):
        raise TypeError(f"config must be a CascadeConfig or None, got {type(config).__name__}")
    if config.max_humans != 1:
        raise ValueError(
            f"config.max_humans must be 1 for the live controls, got {config.max_humans}"
        )
    scale = VelocityScale()
    config = dataclasses.replace(
        config, workspace_sources=(*config.workspace_sources, ScaledTwistBox(scale))
    )
    builder = DiagramBuilder()
    cascade = builder.AddNamedSystem(
        "cascade", build_cascade(config, meshcat=meshcat, realism=realism)
    )
    X0 = PandaKinematics().ee_pose(config.q0)
    controls = builder.AddNamedSystem(
        "LiveControls", LiveControls(meshcat, X0, velocity_scale=scale)
    )
    for name in ("target_pose", "R_q", "R_qd", "human_positions"):
        builder.Connect(controls.GetOutputPort(name), cascade.GetInputPort(name))
    wrench = builder.AddNamedSystem("NoWrench", ConstantVectorSource(np.zeros(6)))
    builder.Connect(wrench.get_output_port(), cascade.GetInputPort("external_wrench"))
    for name in ("state", "ee_pose", "ee_twist", "constraints", "mpc_status", "analyzer_status"):
        builder.ExportOutput(cascade.GetOutputPort(name), name)
    for name in ("target_pose", "R_q", "R_qd"):
        builder.ExportOutput(controls.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name("interactive_cascade")
    return diagram


def run_interactive(
    meshcat: Meshcat,
    duration: float,
    realtime: float = 1.0,
    config=None,
    history: list | None = None,
    realism=None,
) -> Simulator:
    """Simulate :func:`build_interactive` for ``duration`` s at ``realtime`` × real time
    (0 runs as fast as possible), on the robot ``realism`` (:func:`build_interactive`).
    Returns the simulator (its context holds the end).

    ``history``: a list that receives, every 10 ms of simulated time, a row
    ``[t, end-effector xyz (3), target xyz (3), linear speed, R_q, R_q̇]`` (what the
    person at the sliders asked and what the robot did)."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0 seconds, got {duration!r}")
    if not (isinstance(realtime, (int, float)) and math.isfinite(realtime) and realtime >= 0):
        raise ValueError(f"realtime must be finite and >= 0, got {realtime!r}")
    if history is not None and not isinstance(history, list):
        raise TypeError(f"history must be a list or None, got {type(history).__name__}")
    diagram = build_interactive(meshcat, config, realism)
    simulator = Simulator(diagram)
    note_simulated(diagram)
    simulator.set_target_realtime_rate(float(realtime))
    if history is not None:
        ports = [diagram.GetOutputPort(n) for n in ("ee_pose", "target_pose", "ee_twist")]
        factors = [diagram.GetOutputPort(n) for n in ("R_q", "R_qd")]
        last = [-np.inf]

        def monitor(context):
            t = context.get_time()
            if t - last[0] >= 0.01 - 1e-9:
                last[0] = t
                X, Xt, v = (p.Eval(context) for p in ports)
                history.append(
                    [t, *X.translation(), *Xt.translation(), float(np.linalg.norm(v[:3]))]
                    + [float(f.Eval(context)[0]) for f in factors]
                )
            return EventStatus.Succeeded()

        simulator.set_monitor(monitor)
    set_default_camera(meshcat)
    simulator.Initialize()
    simulator.AdvanceTo(float(duration))
    return simulator
