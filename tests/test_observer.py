"""The TSID's disturbance observer (drake_lmpc.control.observer): its update alone, then in
the cascade on a simulated robot the controller's model does not know (Drake's Simulator),
and the whole moving-target experiment on the ``lab`` robot against the issue's aims."""

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_lmpc.control import ObserverConfig, TsidConfig
from drake_lmpc.control.observer import compensated, observer_step
from drake_lmpc.diagram import CascadeConfig, build_cascade
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, NQ, PandaDynamics, PandaKinematics
from drake_lmpc.station import Realism

DT = 1e-3


def test_the_estimate_follows_a_constant_disturbance_with_a_first_order_lag():
    """At constant velocity, with τ − b = −τ_d, r approaches τ_d as 1 − (1 − K_O Δt)^k."""
    s = PandaDynamics().snapshot(HOME_Q, np.zeros(NQ))
    tau_d = np.array([3.0, -2.0, 1.0, 0.5, -0.2, 0.1, 0.05])
    tau = s.b - tau_d  # what holds the arm still while τ_d acts
    gain, r, qd = 20.0, np.zeros(NQ), np.zeros(NQ)
    for k in range(1, 151):
        r = observer_step(r, qd, qd, s.M, s.b, tau, gain, DT)
        np.testing.assert_allclose(r, tau_d * (1 - (1 - gain * DT) ** k), rtol=1e-12)
    # a change of velocity is a change of momentum, not a disturbance
    dqd = np.full(NQ, 0.01)
    r2 = observer_step(np.zeros(NQ), qd, qd + dqd, s.M, s.b, s.b + s.M @ dqd / DT, gain, DT)
    np.testing.assert_allclose(r2, 0.0, atol=1e-12)


def test_the_compensated_model_adds_the_estimate_to_the_torque():
    s = PandaDynamics().snapshot(HOME_Q, np.zeros(NQ))
    r = np.arange(NQ, dtype=float)
    c = compensated(s, r)
    np.testing.assert_array_equal(c.b, s.b - r)
    assert c.M is s.M and c.J is s.J and not c.b.flags.writeable


@pytest.mark.parametrize(
    "field, value, match",
    [("gain", 0.0, "observer.gain"), ("gain", math.inf, "observer.gain"),
     ("max_fraction", 1.5, r"observer.max_fraction must be in \(0, 1\]"),
     ("delay_periods", 11, r"observer.delay_periods must be in \[0, 10\]")],
)  # fmt: skip
def test_bad_observer_fields_name_themselves(field, value, match):
    with pytest.raises((ValueError, TypeError), match=match):
        ObserverConfig(**{field: value})


def _hold_home(realism, observer, seconds=1.5):
    """The cascade holding the home pose on a robot with ``realism``: the end effector's
    final position error (m) and the observer's estimate."""
    cfg = CascadeConfig()
    if observer is not None:
        cfg = replace(cfg, tsid=replace(cfg.tsid, observer=observer))
    diagram = build_cascade(cfg, realism=realism)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    X_home = PandaKinematics().ee_pose(HOME_Q)
    diagram.GetInputPort("target_pose").FixValue(ctx, X_home)
    diagram.GetInputPort("external_wrench").FixValue(ctx, np.zeros(6))
    sim.AdvanceTo(seconds)
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    q = plant.GetPositions(plant.GetMyContextFromRoot(ctx))
    error = np.linalg.norm(PandaKinematics().ee_pose(q).translation() - X_home.translation())
    tsid = diagram.GetSubsystemByName("controller").GetSubsystemByName("TSIDController")
    estimate = tsid.GetOutputPort("disturbance_estimate").Eval(tsid.GetMyContextFromRoot(ctx))
    return error, np.array(estimate)


def test_the_observer_takes_out_an_unknown_payload():
    """A 0.8 kg payload the controller's model lacks: the estimate becomes the payload's
    weight in joint space (the plant's gravity forces less the model's, at the pose held:
    τ_d, what the robot adds to the commanded torque), and the end effector
    holds its pose, which it misses by millimetres without the observer."""
    payload = Realism(payload_kg=0.8, payload_com=(0.0, 0.0, 0.05))
    sag, none = _hold_home(payload, None)
    held, estimate = _hold_home(payload, ObserverConfig())
    assert not none.any()  # without an observer the port says 0
    # the payload's own holding torque at home, from a plant with it
    from pydrake.multibody.plant import MultibodyPlant

    from drake_lmpc.station.realism import add_realistic_panda

    plant = MultibodyPlant(0.0)
    add_realistic_panda(plant, payload)
    plant.Finalize()
    c = plant.CreateDefaultContext()
    plant.SetPositions(c, HOME_Q)
    tau_d = plant.CalcGravityGeneralizedForces(c) - PandaDynamics().snapshot(
        HOME_Q, np.zeros(NQ)
    ).tau_g
    assert np.abs(tau_d).max() > 1.0  # the payload is felt
    np.testing.assert_allclose(estimate, tau_d, atol=0.02 * np.abs(tau_d).max())
    assert sag > 2e-3 and held < 0.1 * sag, (sag, held)


def test_on_the_nominal_robot_the_estimate_stays_near_zero_through_a_reach():
    """The model is the plant: what the observer sees is its own discretisation and the
    torque's timing (delay_periods = 0 on this station; 1 reads a 0.2 N·m ghost)."""
    from pydrake.math import RigidTransform

    cfg = CascadeConfig()
    cfg = replace(cfg, tsid=replace(cfg.tsid, observer=ObserverConfig(max_fraction=1.0)))
    diagram = build_cascade(cfg)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    X = PandaKinematics().ee_pose(HOME_Q)
    far = RigidTransform(X.rotation(), X.translation() + np.array([0.15, 0.1, -0.1]))
    diagram.GetInputPort("target_pose").FixValue(ctx, far)
    diagram.GetInputPort("external_wrench").FixValue(ctx, np.zeros(6))
    tsid = diagram.GetSubsystemByName("controller").GetSubsystemByName("TSIDController")
    port, peak = tsid.GetOutputPort("disturbance_estimate"), np.zeros(NQ)

    def monitor(root):
        peak[:] = np.maximum(peak, np.abs(port.Eval(tsid.GetMyContextFromRoot(root))))

    sim.set_monitor(monitor)
    sim.AdvanceTo(1.0)
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    moved = PandaKinematics().ee_pose(plant.GetPositions(plant.GetMyContextFromRoot(ctx)))
    assert np.linalg.norm(moved.translation() - X.translation()) > 0.1  # it reached
    assert peak.max() < 0.05, peak


def test_the_estimate_used_is_clipped_to_its_share_of_the_torque_limits():
    """A 3 kg payload at 0.3 m needs more than 10 % of τ_M on the shoulder: the estimate
    the QP uses stops there (a push beyond a few N·m is not fought by the observer)."""
    heavy = Realism(payload_kg=3.0, payload_com=(0.0, 0.0, 0.3))
    obs = ObserverConfig(max_fraction=0.1)
    _, estimate = _hold_home(heavy, obs, seconds=0.6)
    r_max = 0.1 * FRANKA_LIMITS.tau_max
    assert (np.abs(estimate) <= r_max + 1e-12).all()
    assert np.isclose(np.abs(estimate), r_max).any()


def test_without_an_observer_the_tsid_is_the_thesis_one():
    assert TsidConfig().observer is None and CascadeConfig().tsid.observer is None


# ------------------------------------------------------------------ the experiment on lab


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    """``drake-lmpc run moving-target --realism lab``: the whole 24 s experiment."""
    import json

    from drake_lmpc.cli import main

    out = tmp_path_factory.mktemp("lab")
    status = main(["run", "moving-target", "--realism", "lab", "--out", str(out)])
    return status, json.loads((out / "metrics.json").read_text())


def test_on_the_lab_robot_the_cascade_meets_the_aims(lab_run):
    """Under ``lab`` (friction, an unknown payload, mass spread, delay, low-pass, noise) the
    observer is on by default and the moving-target aims hold, which are stricter than the
    thesis's hardware figures (19.7 mm max, 4 mm mean; static end 2 mm / 0.01 rad)."""
    status, m = lab_run
    assert m["station"]["realism"]["preset"] == "lab"
    assert m["config"]["tsid"]["observer"] == {"gain": 20.0, "max_fraction": 0.1,
                                               "delay_periods": 0}  # fmt: skip
    assert status == 0 and m["aims"]["all_met"], m["aims"]
    assert m["aims"]["mpc_failures_outside_hold"]["value"] == 0
    outside = m["tracking_error_mm_outside_hold"]
    hw = m["thesis_hardware"]["tracking_error_mm"]
    assert outside["max"] <= hw["max"] and outside["mean"] <= hw["mean"]
    static = m["phases"][0]
    assert static["final_target_error_mm"] <= 2.0 and static["final_target_error_rad"] <= 0.01


def test_on_the_lab_robot_every_limit_holds(lab_run):
    _, m = lab_run
    lim = m["limits"]
    assert lim["nonfinite_steps"] == 0
    assert lim["max_tau_ratio"] <= 1.0 and lim["max_qd_ratio_unpushed"] <= 1.0
    assert lim["max_tau_rate"] <= 1000.0 * (1 + 1e-9)  # N·m/s, Table 5.4
    assert max(p["planned_limit_violation"] for p in m["phases"]) <= m["violation_tolerance"]


def test_a_non_finite_estimate_restarts_from_zero_and_never_reaches_the_torque():
    """Fault injection: the observer's state corrupted to NaN; the next update plans with
    the thesis's model (estimate 0) and its torque is finite and within the limits."""
    cfg = CascadeConfig()
    cfg = replace(cfg, tsid=replace(cfg.tsid, observer=ObserverConfig()))
    diagram = build_cascade(cfg)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.GetInputPort("target_pose").FixValue(ctx, PandaKinematics().ee_pose(HOME_Q))
    diagram.GetInputPort("external_wrench").FixValue(ctx, np.zeros(6))
    sim.AdvanceTo(0.01)
    tsid = diagram.GetSubsystemByName("controller").GetSubsystemByName("TSIDController")
    tctx = tsid.GetMyMutableContextFromRoot(ctx)
    # the groups: τ, status, v̇*, the estimate, then the observer's own state
    group = tctx.get_mutable_discrete_state(tctx.num_discrete_state_groups() - 1)
    assert group.size() == 3 * NQ  # [r, q̇, the one torque of delay 0]
    group.SetFromVector(np.full(group.size(), np.nan))
    sim.AdvanceTo(0.012)
    tau = tsid.GetOutputPort("torque").Eval(tctx)
    estimate = tsid.GetOutputPort("disturbance_estimate").Eval(tctx)
    assert np.isfinite(tau).all() and (np.abs(tau) <= FRANKA_LIMITS.tau_max).all()
    assert np.isfinite(estimate).all()
