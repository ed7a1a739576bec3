"""Builders that wire the cascade: the one module that knows every port.

``build_cascade`` (ch. 4–5) ::

    target_pose ─► TangentSpaceMPC ─► TSIDController ─► MultibodyPlant (Panda, 1 kHz)
                        ▲   ▲                ▲                 │
     WorkspaceAnalyzer ─┘   └── EndEffectorSensor ◄── state ◄──┘

``build_velocity_cascade`` (ch. 3) swaps the MPC for the velocity MPC at 50 Hz and the
TSID for the velocity IK at 1 kHz, whose integrated joint command is tracked by Drake's
``InverseDynamicsController`` on the same torque-controlled plant.

Both return a ``Diagram`` with exported ports: inputs ``target_pose`` (RigidTransform),
``external_wrench`` (6: force and torque [f; τ] in the world, applied at the end effector,
e.g. an operator holding the robot), ``human_positions`` (3k, world), ``R_q`` and ``R_qd``
(1 each, the joint-range and joint-velocity modulation factors; optional); outputs
``state``, ``ee_pose``, ``ee_twist``, ``horizon``, ``mpc_status``, ``desired_pose``,
``desired_twist``, ``desired_acceleration``, ``torque``, ``controller_status``,
``constraints``, ``analyzer_status``, ``external_wrench_status`` (1 while the wrench input
is refused: not finite).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ExternallyAppliedSpatialForce
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Saturation

from .checks import check_fields
from .config import require_positive
from .control import DiffIkConfig, DiffIKController, EndEffectorSensor, TsidConfig, TSIDController
from .mpc import AccelerationMPC, MpcConfig, SolverSettings, TangentSpaceMPC, VelocityMPC
from .robot import HOME_Q, NQ, PandaDynamics, add_panda, make_panda_plant
from .workspace import WorkspaceAnalyzer

__all__ = [
    "CascadeConfig",
    "ExternalWrenchApplier",
    "VelocityCascadeConfig",
    "build_cascade",
    "build_velocity_cascade",
]


def _check_period(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0 seconds, got {value!r}")


def _check_q0(value, limits) -> np.ndarray:
    q0 = np.array(value, dtype=float).reshape(-1)
    if q0.shape != (NQ,) or not np.isfinite(q0).all():
        raise ValueError(f"q0 must be a finite {NQ}-vector, got {value!r}")
    if (q0 < limits.q_min).any() or (q0 > limits.q_max).any():
        raise ValueError(f"q0 must lie within the joint limits, got {q0.tolist()}")
    return q0


def _chapter4_mpc() -> MpcConfig:
    # h = 5, T = 150 ms and Table 4.2 limits (§4.4); DAQP so that re-planning fits in 1 ms
    return MpcConfig(solver=SolverSettings(solver="daqp"))


def _chapter4_tsid() -> TsidConfig:
    # Table 4.1 gains; DAQP (≈ 30 µs) rather than OSQP through MathematicalProgram
    # (≈ 0.2 ms) so the 1 kHz loop has time for the MPC
    return TsidConfig(
        q_reg=HOME_Q,
        solver=SolverSettings(solver="daqp", eps_abs=1e-7, eps_rel=1e-7, fallback="osqp"),
    )


@dataclass(frozen=True, eq=False)
class CascadeConfig:
    """The ch. 4 cascade: plant step, MPC (+ its update period), TSID, initial joints,
    workspace sources and the number of human positions the analyzer reads.

    The TSID's posture target defaults to the home configuration: towards the mid-range
    posture (4.13) with Table 4.1's K_q the null-space reconfiguration from home runs joint
    1 into its velocity limit within 0.4 s."""

    time_step: float = 1e-3
    mpc: MpcConfig = field(default_factory=_chapter4_mpc)
    mpc_period: float = 1e-3
    tsid: TsidConfig = field(default_factory=_chapter4_tsid)
    q0: object = tuple(HOME_Q)
    workspace_sources: tuple = ()
    max_humans: int = 1

    def __post_init__(self):
        check_fields(self, "")
        _check_period("time_step", self.time_step)
        _check_period("mpc_period", self.mpc_period)
        object.__setattr__(self, "q0", _check_q0(self.q0, self.tsid.limits))


def _velocity_mpc() -> MpcConfig:
    # §3.4: a 75 ms horizon of 15 steps of 5 ms, re-planned at 50 Hz
    return MpcConfig(
        horizon_steps=15,
        step_duration=5e-3,
        first_step_fraction=1.0,
        j_max=None,
        solver=SolverSettings(solver="daqp"),
    )


@dataclass(frozen=True, eq=False)
class VelocityCascadeConfig:
    """The ch. 3 cascade: velocity MPC at ``mpc_period``, IK at ``ik.control_period``,
    joint tracking gains of the inverse-dynamics controller (kp, ki, kd per joint)."""

    time_step: float = 1e-3
    mpc: MpcConfig = field(default_factory=_velocity_mpc)
    mpc_period: float = 0.02
    ik: DiffIkConfig = field(default_factory=DiffIkConfig)
    joint_kp: float = 1600.0
    joint_kd: float = 80.0
    q0: object = tuple(HOME_Q)
    workspace_sources: tuple = ()
    max_humans: int = 1

    def __post_init__(self):
        check_fields(self, "")
        _check_period("time_step", self.time_step)
        _check_period("mpc_period", self.mpc_period)
        require_positive(self, "joint_kp", "joint_kd")
        object.__setattr__(self, "q0", _check_q0(self.q0, self.ik.limits))


class ExternalWrenchApplier(LeafSystem):
    """A 6-vector ``[f; τ]`` (world frame, at the end-effector origin) → the plant's
    ``applied_spatial_force`` input (one ``ExternallyAppliedSpatialForce``). A wrench that
    is not finite is refused: no force is applied, and ``status`` (1 entry) is 1 while it
    lasts."""

    def __init__(self, ee_frame):
        super().__init__()
        self._body = ee_frame.body().index()
        self._p_BE = ee_frame.GetFixedPoseInBodyFrame().translation()
        self.DeclareVectorInputPort("wrench", 6)
        self.DeclareAbstractOutputPort(
            "spatial_forces",
            lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc,
            # a function of the wrench alone: recomputed when it changes, not every step
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort(
            "status",
            1,
            lambda context, out: out.SetFromVector(
                [0.0 if np.isfinite(self.get_input_port(0).Eval(context)).all() else 1.0]
            ),
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )

    def _calc(self, context, output):
        w = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        if not np.isfinite(w).all():
            w = np.zeros(6)
        f = ExternallyAppliedSpatialForce()
        f.body_index = self._body
        f.p_BoBq_B = self._p_BE
        f.F_Bq_W = SpatialForce(tau=w[3:], f=w[:3])
        output.set_value([f])


def _plant_with_panda(builder, time_step, q0, meshcat):
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    model = add_panda(plant)
    plant.Finalize()
    plant.SetDefaultPositions(model.model_instance, q0)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    return plant, model


def _common(builder, plant, model, mpc_system, sources, max_humans, dyn):
    """Sensor, analyzer, wrench input and the exported ports shared by both cascades.

    ``dyn`` (one controller-side model) is shared by every block that reads the plant
    state, so one tick computes the kinematics once."""
    sensor = builder.AddNamedSystem("EndEffectorSensor", EndEffectorSensor(dyn))
    analyzer = builder.AddNamedSystem(
        "WorkspaceAnalyzer", WorkspaceAnalyzer(sources, max_humans=max_humans, dynamics=dyn)
    )
    wrench = builder.AddNamedSystem("ExternalWrench", ExternalWrenchApplier(model.ee_frame))
    state = plant.get_state_output_port(model.model_instance)
    builder.Connect(state, sensor.GetInputPort("state"))
    builder.Connect(state, analyzer.GetInputPort("state"))
    builder.Connect(sensor.GetOutputPort("ee_pose"), mpc_system.GetInputPort("ee_pose"))
    builder.Connect(sensor.GetOutputPort("ee_twist"), mpc_system.GetInputPort("ee_twist"))
    builder.Connect(analyzer.GetOutputPort("constraints"), mpc_system.GetInputPort("constraints"))
    builder.Connect(
        wrench.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port()
    )
    builder.ExportOutput(wrench.GetOutputPort("status"), "external_wrench_status")

    builder.ExportInput(mpc_system.GetInputPort("target_pose"), "target_pose")
    builder.ExportInput(wrench.get_input_port(), "external_wrench")
    if max_humans:
        builder.ExportInput(analyzer.GetInputPort("human_positions"), "human_positions")
    # the modulation factors of §5.4.6-5.4.7; unconnected, the analyzer's defaults apply
    builder.ExportInput(analyzer.GetInputPort("R_q"), "R_q")
    builder.ExportInput(analyzer.GetInputPort("R_qd"), "R_qd")
    builder.ExportOutput(analyzer.GetOutputPort("status"), "analyzer_status")
    builder.ExportOutput(state, "state")
    builder.ExportOutput(sensor.GetOutputPort("ee_pose"), "ee_pose")
    builder.ExportOutput(sensor.GetOutputPort("ee_twist"), "ee_twist")
    builder.ExportOutput(analyzer.GetOutputPort("constraints"), "constraints")
    for name, exported in [
        ("horizon", "horizon"),
        ("status", "mpc_status"),
        ("desired_pose", "desired_pose"),
        ("desired_twist", "desired_twist"),
        ("desired_acceleration", "desired_acceleration"),
    ]:
        builder.ExportOutput(mpc_system.GetOutputPort(name), exported)
    return sensor, analyzer


def _add_scene(builder, meshcat, mpc, sensor, analyzer, c):
    """The target, horizon, humans and polytopes drawn next to the robot."""
    # imported only to draw: viz depends on the mpc types alone, never on this module
    from .viz import add_scene

    add_scene(
        builder,
        meshcat,
        target_pose="target_pose",
        ee_pose=sensor.GetOutputPort("ee_pose"),
        horizon=mpc.GetOutputPort("horizon"),
        constraints=analyzer.GetOutputPort("constraints"),
        human_positions="human_positions",
        max_humans=c.max_humans,
        sources=c.workspace_sources,
    )


def build_cascade(config: CascadeConfig | None = None, meshcat=None) -> Diagram:
    """The ch. 4–5 cascade: TangentSpaceMPC → TSIDController → Panda, at 1 kHz."""
    c = config if config is not None else CascadeConfig()
    builder = DiagramBuilder()
    plant, model = _plant_with_panda(builder, c.time_step, c.q0, meshcat)
    mpc = builder.AddNamedSystem(
        "TangentSpaceMPC", TangentSpaceMPC(AccelerationMPC(c.mpc), period=c.mpc_period)
    )
    dyn = PandaDynamics()
    tsid = builder.AddNamedSystem("TSIDController", TSIDController(c.tsid, dynamics=dyn))
    sensor, analyzer = _common(builder, plant, model, mpc, c.workspace_sources, c.max_humans, dyn)
    if meshcat is not None:
        _add_scene(builder, meshcat, mpc, sensor, analyzer, c)
    state = plant.get_state_output_port(model.model_instance)
    builder.Connect(state, tsid.GetInputPort("state"))
    for name in ("desired_pose", "desired_twist", "desired_acceleration"):
        builder.Connect(mpc.GetOutputPort(name), tsid.GetInputPort(name))
    # the modulation factors reach the joint limits of the tracker as well as the planner
    builder.ConnectInput("R_q", tsid.GetInputPort("R_q"))
    builder.ConnectInput("R_qd", tsid.GetInputPort("R_qd"))
    builder.Connect(tsid.GetOutputPort("torque"), plant.get_actuation_input_port())
    builder.ExportOutput(tsid.GetOutputPort("torque"), "torque")
    builder.ExportOutput(tsid.GetOutputPort("status"), "controller_status")
    diagram = builder.Build()
    diagram.set_name("chapter4_cascade")
    return diagram


def build_velocity_cascade(config: VelocityCascadeConfig | None = None, meshcat=None) -> Diagram:
    """The ch. 3 cascade: velocity MPC (50 Hz) → DiffIKController (1 kHz) → joint tracking."""
    c = config if config is not None else VelocityCascadeConfig()
    builder = DiagramBuilder()
    plant, model = _plant_with_panda(builder, c.time_step, c.q0, meshcat)
    mpc = builder.AddNamedSystem(
        "TangentSpaceMPC",
        TangentSpaceMPC(
            VelocityMPC(c.mpc), period=c.mpc_period, execution_period=c.ik.control_period
        ),
    )
    dyn = PandaDynamics()
    ik = builder.AddNamedSystem("DiffIKController", DiffIKController(c.ik, dynamics=dyn))
    sensor, analyzer = _common(builder, plant, model, mpc, c.workspace_sources, c.max_humans, dyn)
    if meshcat is not None:
        _add_scene(builder, meshcat, mpc, sensor, analyzer, c)
    # the joint loop's model: a continuous copy of the Panda
    ctrl_plant, _ = make_panda_plant(0.0)
    kp = np.full(NQ, c.joint_kp)
    kd = np.full(NQ, c.joint_kd)
    joint_loop = builder.AddNamedSystem(
        "JointTracking",
        InverseDynamicsController(
            ctrl_plant, kp, np.zeros(NQ), kd, has_reference_acceleration=False
        ),
    )
    # the joint loop does not know the torque limits: saturate before the plant
    tau_max = c.ik.limits.tau_max
    saturation = builder.AddNamedSystem("TorqueSaturation", Saturation(-tau_max, tau_max))
    state = plant.get_state_output_port(model.model_instance)
    builder.Connect(state, ik.GetInputPort("state"))
    builder.Connect(mpc.GetOutputPort("desired_pose"), ik.GetInputPort("desired_pose"))
    builder.Connect(mpc.GetOutputPort("desired_twist"), ik.GetInputPort("desired_twist"))
    builder.Connect(state, joint_loop.get_input_port_estimated_state())
    builder.Connect(ik.GetOutputPort("desired_state"), joint_loop.get_input_port_desired_state())
    builder.Connect(joint_loop.get_output_port_control(), saturation.get_input_port())
    builder.Connect(saturation.get_output_port(), plant.get_actuation_input_port())
    builder.ExportOutput(saturation.get_output_port(), "torque")
    builder.ExportOutput(ik.GetOutputPort("status"), "controller_status")
    diagram = builder.Build()
    diagram.set_name("chapter3_cascade")
    return diagram
