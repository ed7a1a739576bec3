"""The simulated station: a discrete ``MultibodyPlant`` Panda behind the robot-facing
ports every station has (``torque`` in, ``state`` out), with an external wrench at the end
effector and the scene drawn in Meshcat; :mod:`drake_lmpc.station.realism` makes it depart
from the nominal Panda as a real one does."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ExternallyAppliedSpatialForce
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from ..robot import FRANKA_LIMITS, HOME_Q, NQ, add_panda
from .realism import (
    ActuationLag,
    JointFriction,
    Realism,
    StateSensor,
    add_realistic_panda,
)

__all__ = ["ExternalWrenchApplier", "build_sim_station"]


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


def build_sim_station(
    time_step: float = 1e-3, q0=HOME_Q, meshcat=None, *, realism: Realism | None = None
) -> Diagram:
    """The simulated robot: a discrete ``MultibodyPlant`` Panda (and its ``SceneGraph``,
    drawn in ``meshcat`` if given) with an external wrench at the end effector.

    Inputs ``torque`` (7: the joint torques, gravity included, as the controller computes
    them) and ``external_wrench`` (6, see :class:`ExternalWrenchApplier`); outputs
    ``state`` (14: measured q, q̇) and ``external_wrench_status``. The robot-facing ports
    of every station are ``torque`` in and ``state`` out. With a noisy sensor it also
    exports ``true_state`` (the plant's own q, q̇: what a run's metrics judge).

    ``realism`` (:class:`~drake_lmpc.station.realism.Realism`; None: ``Realism()``, no
    effect) adds its terms with a system each only when they have an effect: the payload
    and scaled masses in the plant, ``JointFriction`` on the plant's applied generalized
    force, ``ActuationLag`` between ``torque`` and the plant, ``StateSensor`` between the
    plant and ``state`` (the only state-derived output: the wrench is applied at the true
    end effector, and Meshcat draws the true pose)."""
    realism = Realism() if realism is None else realism
    if not isinstance(realism, Realism):
        raise ValueError(f"realism must be a Realism or None, got {type(realism).__name__}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    model = add_panda(plant) if realism.is_ideal else add_realistic_panda(plant, realism)
    plant.Finalize()
    q0 = np.array(q0, dtype=float).reshape(-1)
    if q0.shape != (NQ,) or not np.isfinite(q0).all():
        raise ValueError(f"q0 must be a finite {NQ}-vector, got {q0!r}")
    if (q0 < FRANKA_LIMITS.q_min).any() or (q0 > FRANKA_LIMITS.q_max).any():
        raise ValueError(f"q0 must lie within the joint limits, got {q0.tolist()}")
    plant.SetDefaultPositions(model.model_instance, q0)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    wrench = builder.AddNamedSystem("ExternalWrench", ExternalWrenchApplier(model.ee_frame))
    builder.Connect(
        wrench.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port()
    )
    torque_input = plant.get_actuation_input_port()
    if realism.has_actuation_lag:
        context = plant.CreateDefaultContext()  # the plant's own holding torque at q0
        hold = -plant.CalcGravityGeneralizedForces(context)
        lag = builder.AddNamedSystem("ActuationLag", ActuationLag(realism, time_step, hold))
        builder.Connect(lag.GetOutputPort("applied_torque"), torque_input)
        torque_input = lag.get_input_port()
    state_output = plant.get_state_output_port(model.model_instance)
    if realism.has_friction:
        friction = builder.AddNamedSystem("JointFriction", JointFriction(realism))
        builder.Connect(state_output, friction.get_input_port())
        builder.Connect(
            friction.get_output_port(), plant.get_applied_generalized_force_input_port()
        )
    if realism.has_noise:
        sensor = builder.AddNamedSystem("StateSensor", StateSensor(realism, time_step))
        builder.Connect(state_output, sensor.get_input_port())
        builder.ExportOutput(state_output, "true_state")
        state_output = sensor.get_output_port()
    builder.ExportInput(torque_input, "torque")
    builder.ExportInput(wrench.get_input_port(), "external_wrench")
    builder.ExportOutput(state_output, "state")
    builder.ExportOutput(wrench.GetOutputPort("status"), "external_wrench_status")
    diagram = builder.Build()
    diagram.set_name("sim_station")
    return diagram
