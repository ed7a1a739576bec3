"""The compiled serial-chain dynamics and its numpy twin against Drake's MultibodyPlant."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from drake_lmpc.chain import SerialChain, _chain_terms, chain_terms
from drake_lmpc.lie import drake_to_thesis
from drake_lmpc.robot import ARM_JOINT_NAMES, FRANKA_LIMITS, make_panda_plant


@pytest.fixture(scope="module")
def panda():
    plant, model = make_panda_plant(0.0)
    return plant, model, SerialChain.from_plant(plant, ARM_JOINT_NAMES, model.ee_frame)


def drake_terms(plant, model, q, qd):
    """What the chain computes, by Drake's own algorithms."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    plant.SetVelocities(ctx, qd)
    ee, world, zero = model.ee_frame, plant.world_frame(), np.zeros(3)
    J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, ee, zero, world, ee)
    bias = plant.CalcBiasSpatialAcceleration(ctx, JacobianWrtVariable.kV, ee, zero, world, ee)
    return (
        ee.CalcPoseInWorld(ctx).GetAsMatrix4(),
        drake_to_thesis(J),
        plant.CalcMassMatrix(ctx),
        plant.CalcBiasTerm(ctx),
        plant.CalcGravityGeneralizedForces(ctx),
        bias.get_coeffs(),
    )


NAMES = ("X", "J", "M", "Cv", "tau_g", "bias")


def states(count, seed=3):
    rng = np.random.default_rng(seed)
    lim = FRANKA_LIMITS
    for _ in range(count):
        yield rng.uniform(lim.q_min, lim.q_max), rng.uniform(-lim.qd_max, lim.qd_max)


def test_compiled_and_numpy_chains_agree_with_drake(panda):
    plant, model, chain = panda
    for q, qd in states(20):
        expected = drake_terms(plant, model, q, qd)
        for got in (_chain_terms(q, qd, *chain.args()), chain_terms(chain, q, qd)):
            for name, a, b in zip(NAMES, got, expected):
                scale = max(1.0, float(np.abs(b).max()))
                assert np.abs(a - b).max() <= 1e-12 * scale, name


def test_chain_lumps_every_moving_body_once(panda):
    """The hand and the fingers are welded to link 7: their masses count there, and the
    chain holds every body of the plant but the fixed base and the world."""
    plant, model, chain = panda
    ctx = plant.CreateDefaultContext()
    moving = [plant.get_body(i) for i in plant.GetBodiesKinematicallyAffectedBy(
        [plant.GetJointByName(ARM_JOINT_NAMES[0]).index()])]  # fmt: skip
    total = sum(b.CalcSpatialInertiaInBodyFrame(ctx).get_mass() for b in moving)
    assert chain.mass.sum() == pytest.approx(total, rel=1e-14)
    link7 = plant.GetBodyByName("panda_link7").CalcSpatialInertiaInBodyFrame(ctx).get_mass()
    assert chain.mass[-1] > link7 + 0.5  # the hand (0.73 kg) and fingers are in it


def test_chain_refuses_a_joint_list_that_is_not_a_chain(panda):
    plant, model, _ = panda
    with pytest.raises(ValueError, match="does not follow"):
        SerialChain.from_plant(plant, ARM_JOINT_NAMES[::-1], model.ee_frame)
    with pytest.raises(ValueError, match="not revolute"):
        SerialChain.from_plant(plant, (*ARM_JOINT_NAMES, "panda_joint8"), model.ee_frame)
