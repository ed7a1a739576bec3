"""The simulated station's realism terms (drake_lmpc.station.realism), each on the station
alone in Drake's Simulator, with no controller: open-loop torques, stepped one control
period at a time."""

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator

from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, NQ
from drake_lmpc.station import REALISM_PRESETS, Realism, build_sim_station, realism_preset
from drake_lmpc.station.realism import gaz_friction, link_mass_factors

DT = 1e-3


class Run:
    """A station in a Simulator, stepped one period at a time with a torque a step."""

    def __init__(self, realism=None, q0=HOME_Q, qd0=None):
        if realism is None:
            self.station = build_sim_station(DT, q0)
        else:
            self.station = build_sim_station(DT, q0, realism=realism)
        self.plant = self.station.GetSubsystemByName("plant")
        self.sim = Simulator(self.station)
        self.context = self.sim.get_mutable_context()
        self.plant_context = self.plant.GetMyContextFromRoot(self.context)
        if qd0 is not None:
            self.plant.SetVelocities(self.plant_context, np.asarray(qd0, dtype=float))
        # the plant's own holding torque at q0 (payload and scaled masses included)
        self.hold = -self.plant.CalcGravityGeneralizedForces(self.plant_context)
        self.station.GetInputPort("external_wrench").FixValue(self.context, np.zeros(6))
        self.measured, self.true, self.applied = [], [], []

    def run(self, torque, periods: int) -> "Run":
        """``torque(n)``: the station's torque input in period n."""
        port = self.station.GetInputPort("torque")
        for n in range(periods):
            port.FixValue(self.context, np.asarray(torque(n), dtype=float))
            self.measured.append(self.station.GetOutputPort("state").Eval(self.context).copy())
            self.true.append(self.plant.GetOutputPort("state").Eval(self.plant_context).copy())
            self.applied.append(self.plant.get_actuation_input_port().Eval(self.plant_context))
            self.sim.AdvanceTo((n + 1) * DT)
        self.measured, self.true = np.array(self.measured), np.array(self.true)
        self.applied = np.array(self.applied)
        return self


def _profile(hold):
    """A torque profile that moves every joint: the holding torque plus sines."""
    amp = np.array([2.0, 2.0, 1.5, 1.5, 0.5, 0.5, 0.3])

    def torque(n):
        t = n * DT
        return hold + amp * np.sin(2 * math.pi * (1.0 + 0.3 * np.arange(NQ)) * t)

    return torque


# --------------------------------------------------------------------------- ideal


def test_ideal_is_bit_identical_to_the_station_without_realism():
    base = Run()
    base.run(_profile(base.hold), 500)
    assert np.abs(base.true[-1, :NQ] - HOME_Q).max() > 1e-3  # the profile moves the arm
    for realism in (Realism(), realism_preset("ideal")):
        r = Run(realism)
        assert [s.get_name() for s in r.station.GetSystems()] == [
            s.get_name() for s in base.station.GetSystems()
        ]
        r.run(_profile(base.hold), 500)
        assert np.array_equal(r.true, base.true)
        assert np.array_equal(r.measured, base.measured)
        assert np.array_equal(r.applied, base.applied)
    lab = Run(REALISM_PRESETS["lab"]).run(_profile(base.hold), 50)
    assert not np.array_equal(lab.true, base.true[:50])


def test_lab_keeps_the_station_ports():
    def ports(d):
        ins = [(d.get_input_port(i).get_name(), d.get_input_port(i).size())
               for i in range(d.num_input_ports())]  # fmt: skip
        outs = [(d.get_output_port(i).get_name(), d.get_output_port(i).size())
                for i in range(d.num_output_ports())]  # fmt: skip
        return ins, outs

    lab = build_sim_station(realism=REALISM_PRESETS["lab"])
    ins, outs = ports(lab)
    ideal_ins, ideal_outs = ports(build_sim_station())
    # the same ports, and the plant's own state beside the measured one (for the metrics)
    assert ins == ideal_ins and dict(outs) == dict(ideal_outs) | {"true_state": 2 * NQ}
    assert len(outs) == len(ideal_outs) + 1
    names = {s.get_name() for s in lab.GetSystems()}
    assert {"ActuationLag", "JointFriction", "StateSensor"} <= names


# --------------------------------------------------------------------------- friction


def test_gaz_friction_opposes_motion_and_vanishes_at_rest():
    assert np.array_equal(gaz_friction(np.zeros(NQ)), np.zeros(NQ))
    for v in (0.05, 0.3, 2.0):
        assert (gaz_friction(np.full(NQ, v)) > 0).all()  # consumed: τ_f q̇ > 0
        assert (gaz_friction(np.full(NQ, -v)) < 0).all()


def test_a_torque_below_the_friction_level_barely_moves_a_joint():
    # joint 7 at HOME_Q: its axis is vertical (TCP pointing down), so gravity exerts no
    # torque about it; the other joints are held by the plant's own holding torque.
    # 0.1 N·m is below joint 7's friction level, τ_f(∞) = 0.28 N·m.
    assert gaz_friction(np.full(NQ, 10.0))[6] > 0.25
    push = np.zeros(NQ)
    push[6] = 0.1
    moved = {}
    for scale in (0.0, 1.0):
        r = Run(Realism(friction_scale=scale) if scale else None)
        r.run(lambda n, r=r: r.hold + push, 500)
        moved[scale] = r.true[-1, 6] - HOME_Q[6]
    # without friction it accelerates (1.8 rad in 0.5 s); with it, it creeps at the speed
    # where τ_f(q̇) = 0.1 N·m (0.07 rad/s), and joint 7's reaction barely moves the others
    assert moved[0.0] > 1.0
    assert 0 < moved[1.0] < 0.05 * moved[0.0]
    assert np.abs(r.true[:, :6] - HOME_Q[:6]).max() < 1e-3


def test_friction_slows_a_freely_spinning_joint():
    qd0 = np.zeros(NQ)
    qd0[6] = 1.0
    speed = {}
    for realism in (None, Realism(friction_scale=1.0), Realism(viscous=(0.0,) * 6 + (0.05,))):
        r = Run(realism, qd0=qd0)
        r.run(lambda n, r=r: r.hold, 200)
        speed[realism] = r.true[:, NQ + 6]
        assert (np.diff(speed[realism]) <= 1e-12).all()  # slowing, never pushed on
        assert speed[realism][-1] > 0  # friction stops it, does not reverse it
    base = speed[None][-1]
    for realism, v in speed.items():
        if realism is not None:
            assert v[-1] < base - 0.05


# --------------------------------------------------------------------------- payload, masses


def test_the_payload_adds_its_weight_to_the_holding_torque():
    m, com = 0.8, np.array([0.0, 0.0, 0.05])
    nominal = Run()
    loaded = Run(Realism(payload_kg=m, payload_com=tuple(com)))
    plant, ctx = nominal.plant, nominal.plant_context
    ee = plant.GetFrameByName("panda_hand_tcp")
    g = plant.gravity_field().gravity_vector()
    J = plant.CalcJacobianTranslationalVelocity(
        ctx, JacobianWrtVariable.kV, ee, com, plant.world_frame(), plant.world_frame()
    )
    added = -(loaded.hold - nominal.hold)  # τ_g(with) − τ_g(without)
    np.testing.assert_allclose(added, J.T @ (m * g), atol=1e-9)
    # joint 2 by hand: a · (r × m g), r from its axis to the payload's centre of mass
    joint = plant.GetJointByName("panda_joint2")
    X_WF = joint.frame_on_parent().CalcPoseInWorld(ctx)
    axis = X_WF.rotation() @ joint.revolute_axis()
    p = ee.CalcPoseInWorld(ctx) @ com
    lever = p - X_WF.translation()
    expected = axis @ np.cross(lever, m * g)
    assert abs(expected) > 0.5  # m g times a 0.3 m horizontal lever
    assert abs(added[1] - expected) < 1e-9
    assert abs(abs(expected) - m * 9.81 * math.hypot(lever[0], lever[1])) < 1e-6
    # the payload holds still under its holding torque, and falls under the nominal one
    held = loaded.run(lambda n: loaded.hold, 200).true[-1, :NQ]
    assert np.abs(held - HOME_Q).max() < 1e-6
    fell = Run(Realism(payload_kg=m, payload_com=tuple(com)))
    fell.run(lambda n: nominal.hold, 200)
    assert np.abs(fell.true[-1, :NQ] - HOME_Q).max() > 1e-3


def test_link_masses_are_scaled_by_seeded_factors():
    s = 0.05
    nominal = Run().plant
    factors = {}
    for seed in (0, 0, 1):
        plant = Run(Realism(link_mass_spread=s, seed=seed)).plant
        ratios = {}
        for name in [f"panda_link{i}" for i in range(1, 8)] + ["panda_hand"]:
            a, b = plant.GetBodyByName(name), nominal.GetBodyByName(name)
            ratio = a.default_mass() / b.default_mass()
            ratios[name] = ratio
            Ia = a.default_rotational_inertia().CopyToFullMatrix3()
            Ib = b.default_rotational_inertia().CopyToFullMatrix3()
            np.testing.assert_allclose(Ia, ratio * Ib, rtol=1e-12, atol=1e-15)
            assert 1 - s <= ratio <= 1 + s
        assert max(abs(r - 1) for r in ratios.values()) > 0.01
        factors.setdefault(seed, []).append(ratios)
    assert factors[0][0] == factors[0][1]
    assert factors[0][0] != factors[1][0]
    assert set(link_mass_factors(Realism(link_mass_spread=s))) >= set(factors[0][0])


# --------------------------------------------------------------------------- actuation


def test_a_delay_shifts_the_applied_torque_by_whole_periods():
    k = 3
    r = Run(Realism(delay_periods=k))
    torque = _profile(r.hold)
    r.run(torque, 40)
    for n in range(40):
        expected = r.hold if n < k else torque(n - k)
        assert np.array_equal(r.applied[n], expected), n
    # and the motion is the undelayed one, k periods later (the arm holds still until then)
    base = Run().run(lambda n: r.hold if n < k else torque(n - k), 40)
    np.testing.assert_allclose(r.true, base.true, atol=1e-12)
    late = Run().run(torque, 40)
    assert np.abs(r.true[k + 5 :] - late.true[5:-k]).max() < 1e-12
    assert np.abs(r.true[5:] - late.true[5:]).max() > 1e-8


def test_rate_limit_and_low_pass():
    step = np.array([5.0, 0, 0, 0, 0, 0, 0])
    r = Run(Realism(rate_limit=True))
    r.run(lambda n: r.hold + step, 10)
    per_period = FRANKA_LIMITS.taud_max[0] * DT  # 1 N·m a period
    np.testing.assert_allclose(
        r.applied[:, 0] - r.hold[0], np.minimum(per_period * np.arange(1, 11), 5.0), atol=1e-12
    )
    f = 30.0
    r = Run(Realism(low_pass_hz=f))
    r.run(lambda n: r.hold + step, 10)
    a = 2 * math.pi * f * DT
    expected = 5.0 * (1 - (1 / (a + 1)) ** np.arange(1, 11))
    np.testing.assert_allclose(r.applied[:, 0] - r.hold[0], expected, atol=1e-12)


# --------------------------------------------------------------------------- measurement


def test_noise_has_the_configured_spread_and_follows_the_seed():
    qs, vs = 1e-4, 5e-3
    r = Run(Realism(q_noise_std=qs, v_noise_std=vs, seed=3))
    r.run(lambda n: r.hold, 2000)
    e = r.measured - r.true
    assert abs(e[:, :NQ].std() / qs - 1) < 0.03
    assert abs(e[:, NQ:].std() / vs - 1) < 0.03
    assert abs(e[:, :NQ].mean()) < 4 * qs / math.sqrt(e[:, :NQ].size)
    lag1 = np.corrcoef(e[1:, NQ:].ravel(), e[:-1, NQ:].ravel())[0, 1]
    assert abs(lag1) < 0.05  # a fresh draw every period
    # only what the controller reads: the plant's state is the noiseless one's
    base = Run().run(lambda n: r.hold, 2000)
    assert np.array_equal(r.true, base.true)
    same = Run(Realism(q_noise_std=qs, v_noise_std=vs, seed=3)).run(lambda n: r.hold, 50)
    other = Run(Realism(q_noise_std=qs, v_noise_std=vs, seed=4)).run(lambda n: r.hold, 50)
    assert np.array_equal(same.measured, r.measured[:50])
    assert not np.allclose(other.measured, r.measured[:50], rtol=0, atol=1e-7)


def test_quantisation_puts_q_on_the_encoder_grid():
    quantum = 2 * math.pi / 2**19
    r = Run(Realism(q_quantum=quantum))
    r.run(_profile(r.hold), 100)
    steps = r.measured[:, :NQ] / quantum
    assert np.abs(steps - np.round(steps)).max() < 1e-6
    assert np.abs(r.measured[:, :NQ] - r.true[:, :NQ]).max() <= quantum / 2 * (1 + 1e-9)
    assert np.abs(r.measured[:, :NQ] - r.true[:, :NQ]).max() > quantum / 10
    assert np.array_equal(r.measured[:, NQ:], r.true[:, NQ:])  # q̇ is not quantised


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "field, value",
    [
        ("viscous", (-1.0,) + (0.0,) * 6),
        ("viscous", (0.0,) * 6),
        ("viscous", (math.nan,) * 7),
        ("friction_scale", -1.0),
        ("friction_scale", math.inf),
        ("payload_kg", 5.0),
        ("payload_kg", -0.1),
        ("payload_com", (0.0, 0.0, 1.0)),
        ("payload_com", (0.0, 0.0)),
        ("link_mass_spread", 0.6),
        ("q_noise_std", -1e-4),
        ("v_noise_std", math.nan),
        ("q_quantum", 0.1),
        ("delay_periods", -1),
        ("delay_periods", 1.5),
        ("low_pass_hz", 0.0),
        ("rate_limit", "yes"),
        ("seed", -1),
    ],
)
def test_bad_fields_name_themselves(field, value):
    with pytest.raises(ValueError, match=f"realism\\.{field}"):
        Realism(**{field: value})


def test_presets():
    assert realism_preset("ideal") == Realism() and Realism().is_ideal
    lab = realism_preset("lab")
    assert not lab.is_ideal and lab.friction_scale == 1.0 and lab.delay_periods == 1
    with pytest.raises(ValueError, match="ideal.*lab"):
        realism_preset("real")
    with pytest.raises(ValueError, match="realism"):
        build_sim_station(realism="lab")


# ------------------------------------------------------------------ reaching a run


def test_a_run_names_the_robot_it_ran_on(tmp_path):
    """``drake-lmpc run moving-target --realism lab``: the cascade on the lab station, and
    metrics.json records every realism value and the preset (the controller is the same)."""
    import json

    from drake_lmpc.cli import main

    out = tmp_path / "lab"
    status = main(["run", "moving-target", "--realism", "lab", "--duration", "0.3",
                   "--out", str(out)])  # fmt: skip
    assert status in (0, 1)  # a 0.3 s run may miss the scenario's aims; it ran
    rec = json.loads((out / "metrics.json").read_text())["station"]["realism"]
    assert rec["preset"] == "lab" and rec["payload_kg"] == 0.8 and rec["seed"] == 0
    assert rec["delay_periods"] == 1 and rec["friction_scale"] == 1.0


def test_realism_reaches_the_cascade_and_the_simulated_driver_only():
    from pydrake.lcm import DrakeLcm

    from drake_lmpc.cli import REALISM_CHOICES
    from drake_lmpc.diagram import StationOptions, build_cascade, build_run
    from drake_lmpc.station.driver_sim import DriverSim
    from drake_lmpc.station.realism import realism_record

    assert REALISM_CHOICES == tuple(sorted(REALISM_PRESETS))
    lab = realism_preset("lab")
    station = build_cascade(realism=lab).GetSubsystemByName("station")
    for name in ("JointFriction", "ActuationLag", "StateSensor"):
        assert station.HasSubsystemNamed(name)
    assert not build_cascade().GetSubsystemByName("station").HasSubsystemNamed("StateSensor")
    diagram, bridge = build_run(None, StationOptions(realism=lab))
    assert bridge is None
    assert diagram.GetSubsystemByName("station").HasSubsystemNamed("JointFriction")
    driver = DriverSim(DrakeLcm("memq://"), realism=Realism(friction_scale=1.0))
    assert driver.station.HasSubsystemNamed("JointFriction")
    # the simulated driver's own rules are its actuation: its station has no second lag
    _, bridge = build_run(None, StationOptions(kind="lcm", driver_sim=True, realism=lab))
    assert bridge.driver.station.HasSubsystemNamed("StateSensor")
    assert not bridge.driver.station.HasSubsystemNamed("ActuationLag")
    with pytest.raises(ValueError, match="driver_sim"):
        StationOptions(kind="lcm", realism=lab)  # the real robot is what it is
    with pytest.raises(TypeError, match="station.realism"):
        StationOptions(realism="lab")
    assert realism_record(None)["preset"] == "ideal"
    assert realism_record(Realism(seed=3))["preset"] is None


def test_the_cli_refuses_realism_for_a_robot_it_does_not_simulate(capsys):
    from drake_lmpc.cli import main

    with pytest.raises(SystemExit):
        main(["run", "moving-target", "--station", "lcm", "--realism", "lab", "--out", "x"])
    assert "--realism is the simulated robot's" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "moving-target", "--realism", "space", "--out", "x"])
    assert "invalid choice: 'space'" in capsys.readouterr().err


def test_a_configuration_file_sets_the_robot_by_preset_and_field(tmp_path):
    """``realism: lab`` and ``realism.payload_kg: 1.2`` (the module doc of drake_lmpc.config):
    the preset, then the field on top of it; a mapping with ``preset`` says the same."""
    from drake_lmpc.runner import scenario_defaults

    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("realism: lab\nrealism.payload_kg: 1.2\nrealism.payload_com: [0, 0, 0.1]\n")
    b.write_text("realism:\n  preset: lab\n  payload_kg: 1.2\n  payload_com: [0, 0, 0.1]\n")
    want = replace(REALISM_PRESETS["lab"], payload_kg=1.2, payload_com=(0.0, 0.0, 0.1))
    for path in (a, b):
        assert scenario_defaults("moving-target", path).realism == want
        assert scenario_defaults("joint-bounds", path).realism == want  # every scenario's
    c = tmp_path / "c.yaml"
    c.write_text("realism.delay_periods: 2\n")  # on top of the default: ideal
    assert scenario_defaults("moving-target", c).realism == Realism(delay_periods=2)
    assert scenario_defaults("moving-target").realism == Realism()


def test_the_cli_preset_replaces_the_files_robot(tmp_path):
    """``--realism ideal`` over a file's ``realism: lab``: the run's station is ideal, and the
    observer, on by default only off the nominal robot, stays off."""
    import json

    from drake_lmpc.cli import main

    cfg = tmp_path / "lab.yaml"
    cfg.write_text("realism: lab\n")
    out = tmp_path / "run"
    main(["run", "moving-target", "--config", str(cfg), "--realism", "ideal", "--duration",
          "0.05", "--out", str(out)])  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["station"]["realism"]["preset"] == "ideal"
    assert m["config"]["tsid"]["observer"] is None
    ran_on = {k: v for k, v in m["station"]["realism"].items() if k != "preset"}
    assert m["scenario"]["realism"] == ran_on  # the scenario's record is the robot it ran on


SIMULATED = ("moving-target", "velocity-modulation", "joint-bounds", "joint-velocity-modulation",
             "back-and-forth", "velocity-cascade", "interactive")  # fmt: skip


@pytest.mark.parametrize("name", SIMULATED)
def test_every_simulated_scenario_runs_on_the_robot_it_is_given(name):
    """``--realism lab`` (the ``realism`` option) reaches the station of every scenario that
    simulates the Panda, and the chapter-4 cascades plan with the observer there; without
    it the station is the nominal one and the TSID the thesis's."""
    from drake_lmpc.runner import SCENARIOS, build_diagram

    assert "realism" in SCENARIOS[name].options
    for options, lab in (({"realism": "lab"}, True), ({}, False)):
        diagram = build_diagram(name, options=options)
        if name == "interactive":  # the cascade under the sliders
            diagram = diagram.GetSubsystemByName("cascade")
        station = diagram.GetSubsystemByName("station")
        assert station.HasSubsystemNamed("JointFriction") is lab
        assert station.HasSubsystemNamed("StateSensor") is lab
        if name != "velocity-cascade":  # the ch. 3 cascade has no TSID
            tsid = diagram.GetSubsystemByName("controller").GetSubsystemByName("TSIDController")
            assert (tsid.config.observer is not None) is lab


def test_a_noisy_sensor_leaves_the_metrics_to_the_plant_itself():
    """With noise, the controller sees the measured state while a run's log (and so every
    metric and limit check) holds the plant's true state and pose; the nominal station
    has no such port, so the thesis's runs are as before."""
    from drake_lmpc.diagram import build_cascade
    from drake_lmpc.robot import PandaKinematics
    from drake_lmpc.runs import simulate

    assert not build_cascade().HasOutputPort("true_state")
    diagram = build_cascade(realism=REALISM_PRESETS["lab"])
    for name in ("true_state", "true_ee_pose", "true_ee_twist"):
        assert diagram.HasOutputPort(name)
    sim = Simulator(diagram)
    log = simulate(diagram, 0.2, PandaKinematics().ee_pose(HOME_Q), simulator=sim)
    ctx = sim.get_context()
    plant = diagram.GetSubsystemByName("station").GetSubsystemByName("plant")
    true_q = plant.GetPositions(plant.GetMyContextFromRoot(ctx))
    measured = diagram.GetOutputPort("state").Eval(ctx)[:NQ]
    np.testing.assert_array_equal(log.q[-1], true_q)
    assert np.abs(measured - true_q).max() > 1e-5  # the controller's view is noisy
    X_true = PandaKinematics().ee_pose(true_q).GetAsMatrix4()
    np.testing.assert_allclose(log.X[-1], X_true, atol=1e-12)
