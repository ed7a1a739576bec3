"""Tests of drake_lmpc.robot: the Panda model, its limits, kinematics, and the scene files."""

import importlib.resources

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_lmpc.lie import se3_log
from drake_lmpc.robot import (
    ARM_JOINT_NAMES,
    EE_FRAME_NAME,
    FRANKA_LIMITS,
    HOME_Q,
    FrankaLimits,
    PandaKinematics,
    add_panda,
    make_panda_plant,
    model_path,
    panda_description_path,
    panda_urdf_text,
)

SCENE_FILES = {"table.sdf": "table_top", "brick.sdf": "brick", "human.sdf": "human"}


@pytest.fixture(scope="module")
def panda():
    return make_panda_plant(0.0)


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def random_configs(n, seed=0, margin=0.1):
    rng = np.random.default_rng(seed)
    lo = FRANKA_LIMITS.q_min + margin
    hi = FRANKA_LIMITS.q_max - margin
    return [rng.uniform(lo, hi) for _ in range(n)]


CONFIGS = [np.array(HOME_Q), *random_configs(4)]


# --------------------------------------------------------------------------- model


def test_description_path_holds_panda_urdf():
    root = panda_description_path()
    assert (root / "robots/panda_description/urdf/panda.urdf").is_file()


def test_preprocessed_urdf_has_no_collision_meshes_and_keeps_visuals():
    text = panda_urdf_text()
    assert ".stl" not in text
    assert text.count(".dae") == 11  # link0..7, hand, two fingers
    assert text.count("<transmission") == 7
    assert "prismatic" not in text


def test_dimensions_and_actuators(panda):
    plant, model = panda
    assert plant.num_positions() == 7
    assert plant.num_velocities() == 7
    assert plant.num_actuators() == 7
    assert plant.num_actuated_dofs() == 7
    assert model.joint_names == ARM_JOINT_NAMES
    efforts = [a.effort_limit() for a in model.actuators]
    np.testing.assert_array_equal(efforts, FRANKA_LIMITS.tau_max)
    np.testing.assert_array_equal(plant.GetEffortUpperLimits(), FRANKA_LIMITS.tau_max)
    # Actuator i drives joint i, and actuation/velocity indices line up.
    for i, (act, name) in enumerate(zip(model.actuators, ARM_JOINT_NAMES, strict=True)):
        assert act.joint().name() == name
        assert act.input_start() == i
        assert act.joint().velocity_start() == i
    assert model.ee_frame.name() == EE_FRAME_NAME
    assert model.base_frame.name() == "panda_link0"


def test_joint_limits_equal_franka_limits(panda):
    plant, _ = panda
    np.testing.assert_array_equal(plant.GetPositionLowerLimits(), FRANKA_LIMITS.q_min)
    np.testing.assert_array_equal(plant.GetPositionUpperLimits(), FRANKA_LIMITS.q_max)
    np.testing.assert_array_equal(plant.GetVelocityUpperLimits(), FRANKA_LIMITS.qd_max)
    np.testing.assert_array_equal(plant.GetVelocityLowerLimits(), -FRANKA_LIMITS.qd_max)
    np.testing.assert_array_equal(plant.GetAccelerationUpperLimits(), FRANKA_LIMITS.qdd_max)


@pytest.mark.parametrize("time_step", [0.0, 1e-3])
def test_continuous_and_discrete_plants_finalize(time_step):
    plant, _ = make_panda_plant(time_step)
    assert plant.is_finalized()
    assert plant.time_step() == time_step
    assert plant.num_positions() == 7
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, HOME_Q)
    M = plant.CalcMassMatrix(context)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_base_weld_pose_is_honoured(kin):
    X_WB = RigidTransform(RollPitchYaw(0, 0, 0.5), [0.1, -0.2, 0.75])
    plant = MultibodyPlant(0.0)
    model = add_panda(plant, X_WB=X_WB)
    plant.Finalize()
    moved = PandaKinematics(plant, model)
    expected = X_WB.multiply(kin.ee_pose(HOME_Q))
    assert moved.ee_pose(HOME_Q).IsNearlyEqualTo(expected, 1e-12)


def test_scene_graph_registers_visuals_and_simulates():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    model = add_panda(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    assert inspector.NumGeometriesWithRole(Role.kIllustration) == 11
    # Only the finger boxes (4 per finger) are collision geometry.
    assert inspector.NumGeometriesWithRole(Role.kProximity) == 8
    # The package:// URIs of the .dae visual meshes resolved to files (Meshcat can load them).
    for gid in inspector.GetAllGeometryIds(Role.kIllustration):
        source = inspector.GetShape(gid).source()
        assert source.is_path() and source.path().is_file() and source.extension() == ".dae"
    for link in [f"panda_link{i}" for i in range(8)] + ["panda_hand"]:
        body = plant.GetBodyByName(link, model.model_instance)
        assert len(plant.GetVisualGeometriesForBody(body)) == 1
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, HOME_Q)
    plant.get_actuation_input_port().FixValue(plant_context, np.zeros(7))
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(0.01)
    q = plant.GetPositions(plant_context)
    assert np.all(np.isfinite(q))
    assert np.linalg.norm(q - HOME_Q) < 0.05  # falling under gravity, but only for 10 ms


# --------------------------------------------------------------------------- limits


def test_limits_tables_with_errata():
    L = FRANKA_LIMITS
    np.testing.assert_array_equal(L.qdd_max, [15, 7.5, 10, 12.5, 15, 20, 20])  # rad/s²
    np.testing.assert_array_equal(L.qddd_max, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    np.testing.assert_array_equal(L.taud_max, [1000] * 7)
    np.testing.assert_array_equal(L.v_max6, [1.7, 1.7, 1.7, 2.5, 2.5, 2.5])
    np.testing.assert_array_equal(L.a_max6, [13, 13, 13, 25, 25, 25])
    np.testing.assert_array_equal(L.j_max6, [6500, 6500, 6500, 12500, 12500, 12500])
    assert np.all(L.q_min < HOME_Q) and np.all(HOME_Q < L.q_max)


def test_limits_are_read_only_and_validated():
    with pytest.raises(ValueError):
        FRANKA_LIMITS.q_max[0] = 0.0
    with pytest.raises(ValueError):
        HOME_Q[0] = 1.0
    with pytest.raises(AttributeError):
        FRANKA_LIMITS.lin_vel_max = 1.0
    custom = FrankaLimits(tau_max=[1, 2, 3, 4, 5, 6, 7])
    assert not custom.tau_max.flags.writeable
    assert custom.tau_max.dtype == float
    with pytest.raises(ValueError, match="shape"):
        FrankaLimits(qd_max=[1.0, 2.0])


# --------------------------------------------------------------------------- kinematics


def test_fk_at_home(kin):
    X = kin.ee_pose(HOME_Q)
    p = X.translation()
    assert np.all(np.isfinite(X.GetAsMatrix4()))
    assert np.linalg.norm(p) < 1.0 and p[2] > 0
    # Measured: p = [0.30689, 0, 0.48688]; the TCP points straight down (R = diag(1, -1, -1)).
    np.testing.assert_allclose(p, [0.30689, 0.0, 0.48688], atol=1e-4)
    np.testing.assert_allclose(X.rotation().matrix(), np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_jacobian_row_order_is_linear_then_angular(kin):
    # Joint 1 turns about the world z axis through the base: ω = e_z, v = e_z × p.
    p = kin.ee_pose(HOME_Q).translation()
    J = kin.jacobian_world(HOME_Q)
    np.testing.assert_allclose(J[3:, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(J[:3, 0], np.cross([0, 0, 1], p), atol=1e-12)


def _fd_body(kin, q, h=1e-6):
    X0_inv = kin.ee_pose(q).inverse()
    J = np.zeros((6, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        xp = se3_log(X0_inv.multiply(kin.ee_pose(q + dq)))
        xm = se3_log(X0_inv.multiply(kin.ee_pose(q - dq)))
        J[:, i] = (xp - xm) / (2 * h)
    return J


def _rotation_log(R: RotationMatrix) -> np.ndarray:
    aa = R.ToAngleAxis()
    return aa.angle() * aa.axis()


def _fd_world(kin, q, h=1e-6):
    R0_inv = kin.ee_pose(q).rotation().inverse()
    J = np.zeros((6, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        Xp, Xm = kin.ee_pose(q + dq), kin.ee_pose(q - dq)
        J[:3, i] = (Xp.translation() - Xm.translation()) / (2 * h)
        # R(q ± h) R(q)ᵀ = exp(±h ω^) in world coordinates.
        wp = _rotation_log(Xp.rotation().multiply(R0_inv))
        wm = _rotation_log(Xm.rotation().multiply(R0_inv))
        J[3:, i] = (wp - wm) / (2 * h)
    return J


@pytest.mark.parametrize("q", CONFIGS, ids=["home", "rand0", "rand1", "rand2", "rand3"])
def test_jacobians_match_finite_differences(kin, q):
    Jb = kin.jacobian_body(q)
    Jw = kin.jacobian_world(q)
    assert Jb.shape == (6, 7) and Jw.shape == (6, 7)
    # Central differences with h = 1e-6 agree to ~2e-10 here.
    np.testing.assert_allclose(Jb, _fd_body(kin, q), atol=1e-8)
    np.testing.assert_allclose(Jw, _fd_world(kin, q), atol=1e-8)
    # Consistency: world-aligned = blockdiag(R, R) · body.
    R = kin.ee_pose(q).rotation().matrix()
    np.testing.assert_allclose(Jw[:3], R @ Jb[:3], atol=1e-12)
    np.testing.assert_allclose(Jw[3:], R @ Jb[3:], atol=1e-12)


def test_kinematics_cache_and_input_checks(kin):
    q1, q2 = CONFIGS[1], CONFIGS[2]
    X1 = kin.ee_pose(q1)
    kin.ee_pose(q2)
    assert kin.ee_pose(q1).IsExactlyEqualTo(X1)
    q = np.array(q1)
    X = kin.ee_pose(q)
    q[0] += 0.3  # mutating the caller's array must not fool the cache
    assert not kin.ee_pose(q).IsNearlyEqualTo(X, 1e-6)
    with pytest.raises(ValueError, match="shape"):
        kin.ee_pose(np.zeros(9))


# --------------------------------------------------------------------------- scene files


@pytest.mark.parametrize("name", sorted(SCENE_FILES))
def test_scene_file_parses(name):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    add_panda(plant)
    (instance,) = Parser(plant).AddModels(model_path(name))
    link = SCENE_FILES[name]
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName(link, instance), RigidTransform([0.6, 0, 0])
    )
    plant.Finalize()
    body = plant.GetBodyByName(link, instance)
    assert plant.GetVisualGeometriesForBody(body)
    assert plant.GetCollisionGeometriesForBody(body)
    assert plant.num_positions() == 7
    text = open(model_path(name)).read()
    assert "<mesh" not in text


def test_brick_is_a_free_body_unless_welded():
    plant = MultibodyPlant(0.0)
    (instance,) = Parser(plant).AddModels(model_path("brick.sdf"))
    plant.Finalize()
    assert plant.num_positions() == 7  # quaternion + position of the floating brick
    assert plant.GetBodyByName("brick", instance).default_mass() == pytest.approx(0.1)


def test_models_package_is_installed():
    assert importlib.resources.files("drake_lmpc.models").joinpath("brick.sdf").is_file()
