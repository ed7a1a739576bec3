"""The closed loop in Drake's Simulator: MPC → TSID (or IK) → MultibodyPlant Panda."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lmpc import lie
from drake_lmpc.diagram import (
    CascadeConfig,
    VelocityCascadeConfig,
    build_cascade,
    build_controller,
    build_sim_station,
    build_velocity_cascade,
    build_velocity_controller,
)
from drake_lmpc.mpc import GOALS, STATUS_FIELDS
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaKinematics
from drake_lmpc.runs import simulate

MPC = {n: i for i, n in enumerate(STATUS_FIELDS)}


@pytest.fixture(scope="module")
def target():
    """0.3 m and 0.5 rad away from the home pose."""
    X0 = PandaKinematics().ee_pose(HOME_Q)
    offset = RigidTransform(RollPitchYaw(0.3, -0.2, 0.3), [0.15, 0.2, -0.15])
    Xt = X0.multiply(offset)
    assert np.linalg.norm(Xt.translation() - X0.translation()) == pytest.approx(0.29, abs=0.02)
    assert np.linalg.norm(lie.se3_log(offset.GetAsMatrix4())[3:]) == pytest.approx(0.49, abs=0.02)
    return Xt


@pytest.fixture(scope="module")
def static_run(target):
    return simulate(build_cascade(), 3.0, target)


def test_reaches_a_static_target(static_run):
    lin, ang = static_run.target_error()
    reached = np.nonzero((lin < 2e-3) & (ang < 0.01))[0]
    assert reached.size and static_run.t[reached[0]] < 5.0
    assert lin[-1] < 2e-3 and ang[-1] < 0.01
    # and it tracks its own plan closely on the way
    tl, ta = static_run.tracking_error()
    assert tl.max() < 5e-3 and ta.max() < 0.02


def test_planned_motion_stays_within_its_bounds(static_run):
    config = CascadeConfig().mpc
    worst = -np.inf
    for _, hz in static_run.horizons:
        if not hz.ok:
            continue
        worst = max(
            worst,
            np.max(np.abs(hz.twists) / config.v_max) - 1,
            np.max(np.abs(hz.accelerations) / config.a_max) - 1,
            np.max(np.abs(hz.jerks[:-1]) / config.j_max) - 1,
        )
    assert worst <= 1e-6
    assert static_run.mpc_status[:, MPC["total_failures"]].max() == 0


def test_torques_and_joint_limits_hold_at_every_step(static_run):
    lim = FRANKA_LIMITS
    assert np.isfinite(static_run.tau).all()
    assert np.all(np.abs(static_run.tau) <= lim.tau_max + 1e-9)
    dtau = np.abs(np.diff(static_run.tau, axis=0))
    assert np.all(dtau <= lim.taud_max * 1e-3 * (1 + 1e-6) + 1e-9)
    assert np.all(static_run.q >= lim.q_min) and np.all(static_run.q <= lim.q_max)
    assert np.all(np.abs(static_run.qd) <= lim.qd_max)


def test_reconverges_after_an_operator_push(target):
    """A 2 s push of 8 N sideways (an operator leaning on the robot), then release.

    While the measured twist is beyond the MPC's box its solves fail and the TSID holds
    the last plan. Much harder pushes (15 N here) reconfigure the arm into joint 4's upper
    limit, which the MPC does not know about without the analyzer's reachable set, and
    the arm then stops short of the target.
    """

    def push(t):
        return np.array([0.0, 8.0, 0.0, 0, 0, 0]) if 1.5 <= t < 3.5 else np.zeros(6)

    log = simulate(build_cascade(), 6.0, target, wrench=push)
    lin, ang = log.target_error()
    during = (log.t > 2.0) & (log.t < 3.5)
    assert lin[during].max() > 3e-3  # the push moves the robot off the target
    assert lin[-1] < 2e-3 and ang[-1] < 0.01
    assert np.all(np.abs(log.tau) <= FRANKA_LIMITS.tau_max + 1e-9)


def test_velocity_cascade_reaches_the_same_target(target):
    log = simulate(build_velocity_cascade(VelocityCascadeConfig()), 4.0, target)
    lin, ang = log.target_error()
    assert lin[-1] < 2e-3 and ang[-1] < 0.01
    assert np.all(np.abs(log.tau) <= FRANKA_LIMITS.tau_max + 1e-9)


def test_nan_target_keeps_the_last_valid_target(target):
    bad = RigidTransform()
    bad.set_translation([math.nan, 0.0, 0.0])

    def target_fn(t):
        return target if t < 1.0 else bad

    log = simulate(build_cascade(), 4.0, target_fn)
    after = log.t > 1.05
    status = log.mpc_status[after]
    assert status[:, MPC["rejected_targets"]].max() > 2900
    assert status[:, MPC["rejected_measurements"]].max() == 0
    assert status[:, MPC["last_solve_ok"]].min() == 1  # re-planning goes on
    assert set(status[:, MPC["goal"]]) == {GOALS.index("last_valid_target")}
    # towards the target of before the NaN: the robot reaches it and stays
    assert np.isfinite(log.tau).all() and np.isfinite(log.X).all()
    assert np.all(np.abs(log.tau) <= FRANKA_LIMITS.tau_max + 1e-9)
    xi = lie.se3_log(lie.se3_inverse(log.X[-1]) @ target.GetAsMatrix4())
    assert np.linalg.norm(xi[:3]) < 1e-3 and np.linalg.norm(xi[3:]) < 0.01
    assert np.linalg.norm(log.v[-1]) < 1e-2


def test_diagram_exports_the_documented_ports():
    d = build_cascade()
    inputs = {d.get_input_port(i).get_name() for i in range(d.num_input_ports())}
    outputs = {d.get_output_port(i).get_name() for i in range(d.num_output_ports())}
    assert inputs == {"target_pose", "external_wrench", "human_positions", "R_q", "R_qd"}
    assert {
        "state",
        "ee_pose",
        "ee_twist",
        "horizon",
        "mpc_status",
        "torque",
        "controller_status",
        "desired_pose",
        "constraints",
    } <= outputs
    assert {s.get_name() for s in d.GetSystems()} == {"controller", "station"}
    names = {s.get_name() for s in d.GetSubsystemByName("controller").GetSystems()}
    assert {"TangentSpaceMPC", "TSIDController", "WorkspaceAnalyzer"} <= names
    assert "TangentSpaceMPC" in d.GetGraphvizString()


@pytest.mark.parametrize("build", [build_controller, build_velocity_controller])
def test_the_controller_knows_no_plant_and_meets_the_robot_at_state_and_torque(build):
    from pydrake.multibody.plant import MultibodyPlant

    controller = build()
    assert not any(isinstance(s, MultibodyPlant) for s in controller.GetSystems())
    inputs = {controller.get_input_port(i).get_name() for i in range(controller.num_input_ports())}
    assert inputs == {"state", "target_pose", "human_positions", "R_q", "R_qd"}
    assert controller.GetInputPort("state").size() == 14
    assert controller.GetOutputPort("torque").size() == 7
    station = build_sim_station()
    assert station.GetInputPort("torque").size() == 7
    assert station.GetOutputPort("state").size() == 14


def test_cascade_config_validation():
    with pytest.raises(ValueError, match="time_step"):
        CascadeConfig(time_step=0.0)
    with pytest.raises(ValueError, match="q0"):
        CascadeConfig(q0=[0.0] * 6)
    with pytest.raises(ValueError, match="joint limits"):
        CascadeConfig(q0=[5.0] * 7)
