"""TangentSpaceMPC as a Drake system: ports, periodic re-planning, fallback to the last plan."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from drake_lmpc.mpc import (
    GOALS,
    STATUS_FIELDS,
    AccelerationMPC,
    ConstraintSet,
    MpcConfig,
    Polyhedron,
    SolverSettings,
    TangentSpaceMPC,
    VelocityMPC,
)

TARGET = RigidTransform(RollPitchYaw(0.2, -0.1, 0.3), [0.25, -0.1, 0.1])
STATUS = {name: i for i, name in enumerate(STATUS_FIELDS)}


def build(mpc, period=0.01):
    b = DiagramBuilder()
    sys = b.AddSystem(TangentSpaceMPC(mpc, period=period))
    pose = b.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform())))
    twist = b.AddSystem(ConstantVectorSource(np.zeros(6)))
    target = b.AddSystem(ConstantValueSource(AbstractValue.Make(TARGET)))
    b.Connect(pose.get_output_port(), sys.GetInputPort("ee_pose"))
    b.Connect(twist.get_output_port(), sys.GetInputPort("ee_twist"))
    b.Connect(target.get_output_port(), sys.GetInputPort("target_pose"))
    return b.Build(), sys, target


def daqp_mpc(**kw):
    return AccelerationMPC(MpcConfig(solver=SolverSettings(solver="daqp"), **kw))


def test_ports_and_no_direct_feedthrough():
    system = TangentSpaceMPC(daqp_mpc(), period=1e-3)
    inputs = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    outputs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    assert inputs == ["ee_pose", "ee_twist", "target_pose", "constraints"]
    assert outputs == ["horizon", "desired_pose", "desired_twist", "desired_acceleration", "status"]
    # outputs come from the stored plan, so closing the loop through a plant is algebraic-free
    for i in range(system.num_input_ports()):
        for o in range(system.num_output_ports()):
            assert not system.HasDirectFeedthrough(i, o)


def test_periodic_replanning_and_outputs():
    diagram, sys, _ = build(daqp_mpc(), period=0.01)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.105)
    ctx = sys.GetMyContextFromRoot(sim.get_context())
    status = sys.GetOutputPort("status").Eval(ctx)
    assert status[STATUS["last_solve_ok"]] == 1.0
    assert status[STATUS["consecutive_failures"]] == 0.0
    assert status[STATUS["horizon_age"]] == pytest.approx(0.005, abs=1e-9)
    hz = sys.GetOutputPort("horizon").Eval(ctx)
    X, v, a = hz.sample(0.005)
    np.testing.assert_allclose(
        sys.GetOutputPort("desired_pose").Eval(ctx).GetAsMatrix4(), X.GetAsMatrix4(), atol=1e-12
    )
    np.testing.assert_allclose(sys.GetOutputPort("desired_twist").Eval(ctx), v, atol=1e-12)
    np.testing.assert_allclose(sys.GetOutputPort("desired_acceleration").Eval(ctx), a, atol=1e-12)
    # the robot stands still at the identity, so every plan starts towards the target
    assert np.dot(hz.twists[1][:3], TARGET.translation()) > 0


def test_infeasible_constraints_keep_the_previous_horizon():
    mpc = daqp_mpc()
    b = DiagramBuilder()
    sys = b.AddSystem(TangentSpaceMPC(mpc, period=0.01))
    for name, value in [("ee_pose", RigidTransform()), ("target_pose", TARGET)]:
        src = b.AddSystem(ConstantValueSource(AbstractValue.Make(value)))
        b.Connect(src.get_output_port(), sys.GetInputPort(name))
    tw = b.AddSystem(ConstantVectorSource(np.zeros(6)))
    b.Connect(tw.get_output_port(), sys.GetInputPort("ee_twist"))
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sys.GetMyContextFromRoot(sim.get_mutable_context())
    sim.AdvanceTo(0.05)
    good = sys.GetOutputPort("horizon").Eval(ctx)
    assert good.ok
    C = np.zeros((2, 6))
    C[0, 0], C[1, 0] = -1.0, 1.0  # v_x >= 0.1 and v_x <= -0.1
    sys.GetInputPort("constraints").FixValue(ctx, ConstraintSet(twist=Polyhedron(C, [-0.1, -0.1])))
    sim.AdvanceTo(0.1)
    status = sys.GetOutputPort("status").Eval(ctx)
    assert status[STATUS["last_solve_ok"]] == 0.0
    assert status[STATUS["consecutive_failures"]] >= 4
    assert status[STATUS["total_failures"]] == status[STATUS["consecutive_failures"]]
    assert sys.GetOutputPort("horizon").Eval(ctx) is good
    assert status[STATUS["horizon_age"]] > 0.05 - 1e-9
    # desired quantities keep following the old plan, finite
    assert np.isfinite(sys.GetOutputPort("desired_twist").Eval(ctx)).all()


def test_nan_target_is_rejected_and_counted():
    b = DiagramBuilder()
    sys = b.AddSystem(TangentSpaceMPC(daqp_mpc(), period=0.01))
    pose = b.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform())))
    twist = b.AddSystem(ConstantVectorSource(np.zeros(6)))
    b.Connect(pose.get_output_port(), sys.GetInputPort("ee_pose"))
    b.Connect(twist.get_output_port(), sys.GetInputPort("ee_twist"))
    diagram = b.Build()
    root = diagram.CreateDefaultContext()
    ctx = sys.GetMyContextFromRoot(root)
    sys.GetInputPort("target_pose").FixValue(ctx, TARGET)
    sim = Simulator(diagram, root)
    sim.AdvanceTo(0.05)
    good = sys.GetOutputPort("horizon").Eval(ctx)
    assert good.ok
    bad_pose = RigidTransform()
    bad_pose.set_translation([np.nan, 0.0, 0.0])
    sys.GetInputPort("target_pose").FixValue(ctx, bad_pose)
    sim.AdvanceTo(0.1)
    status = sys.GetOutputPort("status").Eval(ctx)
    assert status[STATUS["rejected_inputs"]] >= 4
    assert status[STATUS["rejected_targets"]] >= 4
    assert status[STATUS["rejected_measurements"]] == 0
    # re-planning goes on, towards the last valid target
    assert status[STATUS["last_solve_ok"]] == 1.0
    assert GOALS[int(status[STATUS["goal"]])] == "last_valid_target"
    after = sys.GetOutputPort("horizon").Eval(ctx)
    assert after is not good and after.ok
    # the measured pose is fixed at the identity: the new plan still heads for TARGET
    goal = TARGET.GetAsMatrix4()
    start = np.linalg.norm(goal[:3, 3])
    assert np.linalg.norm(after.sample_pose(after.times[-1])[:3, 3] - goal[:3, 3]) < start
    assert np.isfinite(sys.GetOutputPort("desired_pose").Eval(ctx).GetAsMatrix4()).all()
    # a valid target again: it is the goal
    sys.GetInputPort("target_pose").FixValue(ctx, TARGET)
    sim.AdvanceTo(0.15)
    status = sys.GetOutputPort("status").Eval(ctx)
    assert status[STATUS["last_solve_ok"]] == 1.0
    assert GOALS[int(status[STATUS["goal"]])] == "target"


def test_velocity_mpc_system_runs_at_50_hz():
    config = MpcConfig(
        horizon_steps=15,
        step_duration=5e-3,
        first_step_fraction=1.0,
        j_max=None,
        solver=SolverSettings(solver="daqp"),
    )
    diagram, sys, _ = build(VelocityMPC(config), period=0.02)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.1)
    ctx = sys.GetMyContextFromRoot(sim.get_context())
    assert sys.GetOutputPort("status").Eval(ctx)[STATUS["last_solve_ok"]] == 1.0
    v = sys.GetOutputPort("desired_twist").Eval(ctx)
    assert np.all(np.abs(v) <= config.v_max + 1e-9) and np.linalg.norm(v) > 0


def test_constructor_validation():
    with pytest.raises(ValueError, match="period"):
        TangentSpaceMPC(daqp_mpc(), period=0.0)
    with pytest.raises(TypeError, match="AccelerationMPC or VelocityMPC"):
        TangentSpaceMPC(object())


def test_fallback_solver_takes_over_when_osqp_fails():
    """OSQP at one iteration cannot converge; the configured fallback (Clarabel) then
    supplies the plan and the status port says so."""
    mpc = AccelerationMPC(MpcConfig(solver=SolverSettings(solver="osqp", max_iter=1)))
    diagram, sys, _ = build(mpc, period=0.01)
    sim = Simulator(diagram)
    sim.AdvanceTo(0.03)
    ctx = sys.GetMyContextFromRoot(sim.get_context())
    status = sys.GetOutputPort("status").Eval(ctx)
    assert status[STATUS["last_solve_ok"]] == 1.0
    assert status[STATUS["used_fallback"]] == 1.0
    assert sys.GetOutputPort("horizon").Eval(ctx).solver == "clarabel"
