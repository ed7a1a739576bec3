"""The chapter-4 moving-target experiment (§4.4, Fig 4.5): phases, brick, operator, metrics."""

import json
import math

import numpy as np
import pytest

from drake_lmpc import lie
from drake_lmpc.cli import build_parser, main
from drake_lmpc.mpc import STATUS_FIELDS, MpcConfig
from drake_lmpc.runs import RunLog
from drake_lmpc.scenarios.moving_target import (
    PHASE_NAMES,
    MovingTargetScenario,
    Phase,
    hold_window_for,
    phase_metrics,
    phases_for,
    run_moving_target,
)
from drake_lmpc.scenarios.moving_target_signals import (
    BrickTrajectory,
    OperatorGrip,
    OperatorPush,
    hold_envelope,
)

SCENARIO = MovingTargetScenario()
SHORT = 6.25  # the static phase and the start of the slow one (its task switch)


# --------------------------------------------------------------------------- phases


def test_full_experiment_has_the_three_phases_back_to_back():
    phases = phases_for(None)
    assert [p.name for p in phases] == list(PHASE_NAMES)
    assert phases[0].start_s == 0.0
    for a, b in zip(phases, phases[1:]):
        assert a.end_s == b.start_s
    assert phases[-1].end_s == pytest.approx(SCENARIO.duration_s)
    a, b = SCENARIO.hold_window
    hold = next(p for p in phases if "hold" in p.name)
    assert hold.start_s <= a < b <= hold.end_s
    assert b - a == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("duration", "expected"),
    [
        (4.0, [("static", 0.0, 4.0)]),
        (6.0, [("static", 0.0, 6.0)]),  # the slow phase would start at the duration
        (7.0, [("static", 0.0, 6.0), ("slow", 6.0, 7.0)]),
        (14.0, [("static", 0.0, 6.0), ("slow", 6.0, 14.0)]),
        (15.5, [("static", 0.0, 6.0), ("slow", 6.0, 14.0), ("operator_hold", 14.0, 15.5)]),
        (100.0, [("static", 0.0, 6.0), ("slow", 6.0, 14.0), ("operator_hold", 14.0, 24.0)]),
    ],
)
def test_duration_cuts_the_phases_in_order(duration, expected):
    got = [(p.name, p.start_s, p.end_s) for p in phases_for(duration)]
    assert got == expected


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_phases_for_rejects_a_non_positive_or_non_finite_duration(bad):
    with pytest.raises(ValueError, match="duration"):
        phases_for(bad)


def test_hold_window_is_clipped_to_the_run():
    a, b = SCENARIO.hold_window
    assert hold_window_for(phases_for(None), SCENARIO) == (a, b)
    assert hold_window_for(phases_for(a + 0.5), SCENARIO) == (a, a + 0.5)
    assert hold_window_for(phases_for(a), SCENARIO) is None
    assert hold_window_for(phases_for(SHORT), SCENARIO) is None


def test_hold_envelope_ramps_without_a_step():
    window, ramp = (10.0, 12.0), 0.3
    t = np.linspace(9.0, 13.0, 40001)
    e = np.array([hold_envelope(x, window, ramp) for x in t])
    assert e.min() == 0.0 and e.max() == pytest.approx(1.0)
    assert np.all(e[(t <= 10.0) | (t >= 12.0)] == 0.0)
    assert np.all(e[(t >= 10.3) & (t <= 11.7)] == pytest.approx(1.0))
    # continuous, with a bounded slope (π/(2·ramp) for a raised cosine)
    assert np.abs(np.diff(e)).max() < 1.01 * math.pi / (2 * ramp) * (t[1] - t[0])


def test_scenario_validation():
    with pytest.raises(ValueError, match="hold_model"):
        MovingTargetScenario(hold_model="shove")
    with pytest.raises(ValueError, match="hold window"):
        MovingTargetScenario(hold_at_s=9.0)
    with pytest.raises(ValueError, match="switch_s"):
        MovingTargetScenario(switch_s=7.0)


# --------------------------------------------------------------------------- the brick


@pytest.fixture(scope="module")
def X_home():
    from drake_lmpc.robot import HOME_Q, PandaKinematics

    return PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()


def _distance(A, B):
    return (
        float(np.linalg.norm(A[:3, 3] - B[:3, 3])),
        float(np.linalg.norm(lie.so3_log(A[:3, :3].T @ B[:3, :3]))),
    )


def test_static_brick_is_a_non_trivial_reachable_grasp(X_home):
    brick = BrickTrajectory(X_home, SCENARIO)
    lin, ang = _distance(X_home, brick.X_static)
    assert 0.25 <= lin <= 0.35 and 0.5 <= ang <= 0.8
    for X in (brick.X_static, brick.X_slow_start, brick.X_slow_end):
        assert X[2, 3] > 0.2  # above the table top (z = 0)
        assert np.linalg.norm(X[:3, 3] - [0.0, 0.0, 0.333]) < 0.6  # well inside the reach
    # the target is home until the switch, then the brick: the discontinuity of Fig 4.5(a)
    assert np.array_equal(brick.pose(0.0), X_home)
    assert np.array_equal(brick.pose(SCENARIO.switch_s), brick.X_static)
    assert np.array_equal(brick.pose(5.9), brick.X_static)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_moving_brick_is_smooth_slow_and_within_reach(X_home, seed):
    brick = BrickTrajectory(X_home, SCENARIO, seed=seed)
    _, slow, op = brick.phases
    v_slow, w_slow = brick.speeds(slow.start_s, slow.end_s)
    assert 0.01 < v_slow <= 0.05 and 0.01 < w_slow <= math.radians(5.0)
    v_op, w_op = brick.speeds(op.start_s, op.end_s)
    assert 0.05 < v_op <= SCENARIO.operator_speed * 1.001
    assert w_op <= SCENARIO.operator_turn_rate * 1.001
    # the target stays below the planned twist bounds of Table 4.2 (0.2 m/s, 0.8 rad/s)
    assert v_op < 0.2 and w_op < 0.8
    for t in np.arange(op.start_s, op.end_s, 0.05):
        lin, ang = _distance(brick.X_slow_end, brick.pose(t))
        assert lin <= SCENARIO.operator_reach + 1e-9
        assert ang <= SCENARIO.operator_turn + 1e-6
    # the operator picks the brick up where the slow phase left it, at rest, and puts it
    # down for the last second
    assert _distance(brick.pose(op.start_s - 1e-3), brick.pose(op.start_s)) < (1e-9, 1e-9)
    assert np.array_equal(brick.pose(op.end_s - 0.5), brick.pose(op.end_s))


def test_every_target_pose_is_reachable_within_the_joint_limits(X_home):
    from drake_lmpc.robot import HOME_Q, PandaKinematics
    from drake_lmpc.studies.me2 import reachable_configuration

    brick = BrickTrajectory(X_home, SCENARIO, seed=0)
    kin = PandaKinematics()
    for t in [1.0, *np.arange(6.0, SCENARIO.duration_s + 1e-9, 0.5)]:
        q = reachable_configuration(brick.pose(t), q_seed=HOME_Q, kinematics=kin)
        assert q is not None, f"the target at t = {t} s is out of reach"


def test_operator_path_depends_on_the_seed_only(X_home):
    a = BrickTrajectory(X_home, SCENARIO, seed=5)
    b = BrickTrajectory(X_home, SCENARIO, seed=5)
    c = BrickTrajectory(X_home, SCENARIO, seed=6)
    t = 18.3
    assert np.array_equal(a.pose(t), b.pose(t))
    assert not np.allclose(a.pose(t), c.pose(t))


# --------------------------------------------------------------------------- the operator


def test_operator_push_is_the_ramped_prescribed_force():
    push = OperatorPush(SCENARIO)
    a, b = SCENARIO.hold_window
    assert np.array_equal(push(a - 0.1), np.zeros(6))
    w = push(0.5 * (a + b))
    np.testing.assert_allclose(w, [*SCENARIO.hold_force, 0.0, 0.0, 0.0])
    assert 0 < np.linalg.norm(push(a + 0.1)) < np.linalg.norm(SCENARIO.hold_force)
    assert push.peak_force == pytest.approx(np.linalg.norm(SCENARIO.hold_force))


class _Port:
    def __init__(self, value):
        self.value = value

    def Eval(self, context):
        return self.value


class _Diagram:
    def __init__(self, pose, twist):
        self.ports = {"ee_pose": pose, "ee_twist": twist}

    def GetOutputPort(self, name):
        return self.ports[name]


def test_operator_grip_holds_the_end_effector_where_it_grabbed_it():
    from pydrake.math import RigidTransform

    pose, twist = _Port(RigidTransform([0.4, 0.0, 0.3])), _Port(np.zeros(6))
    grip = OperatorGrip(SCENARIO, _Diagram(pose, twist), context=None)
    a, b = SCENARIO.hold_window
    mid = 0.5 * (a + b)
    np.testing.assert_array_equal(grip(mid), np.zeros(6))  # grabbed here: no force yet
    pose.value = RigidTransform([0.405, 0.0, 0.3])  # pulled 5 mm along x
    w = grip(mid + 0.01)
    np.testing.assert_allclose(w[:3], [-SCENARIO.grip_stiffness * 0.005, 0.0, 0.0], atol=1e-9)
    pose.value = RigidTransform([0.5, 0.0, 0.3])  # far away: saturated at the operator's force
    assert np.linalg.norm(grip(mid + 0.02)[:3]) == pytest.approx(SCENARIO.grip_max_force)
    np.testing.assert_array_equal(grip(b + 0.1), np.zeros(6))  # released


# --------------------------------------------------------------------------- metrics


def _synthetic_log(window):
    """A 2 s log at rest at the target, with a 10 mm plan deviation inside ``window``."""
    n = 2001
    t = np.linspace(0.0, 2.0, n)
    X = np.repeat(np.eye(4)[None], n, 0)
    X_des = X.copy()
    inside = (t >= window[0]) & (t <= window[1])
    X_des[inside, 0, 3] = 0.01
    X_des[~inside, 0, 3] = 0.0005
    status = np.zeros((n, len(STATUS_FIELDS)))
    status[t > 1.5, STATUS_FIELDS.index("total_failures")] = 3
    tau = np.zeros((n, 7))
    tau[100, 0] = 43.5
    return RunLog(
        t=t,
        q=np.zeros((n, 7)),
        qd=np.zeros((n, 7)),
        tau=tau,
        X=X,
        v=np.zeros((n, 6)),
        X_des=X_des,
        v_des=np.zeros((n, 6)),
        a_des=np.zeros((n, 6)),
        X_target=X.copy(),
        mpc_status=status,
        controller_status=np.zeros((n, 5)),
        horizons=[],
    )


def test_phase_metrics_report_the_tracking_error_outside_the_hold_window():
    window = (1.2, 1.4)
    log = _synthetic_log(window)
    phases = (Phase("static", 0.0, 1.0), Phase("operator_hold", 1.0, 2.0))
    first, hold = phase_metrics(log, phases, MpcConfig(), window)
    assert first["tracking_error_mm"]["max"] == pytest.approx(0.5)
    assert first["max_torque_ratio"] == pytest.approx(0.5)
    assert first["mpc_failures"] == 0 and hold["mpc_failures"] == 3
    assert "tracking_error_mm_outside_hold" not in first
    assert hold["tracking_error_mm"]["max"] == pytest.approx(10.0)
    assert hold["tracking_error_mm_outside_hold"]["max"] == pytest.approx(0.5)
    assert hold["tracking_error_mm_during_hold"]["max"] == pytest.approx(10.0)
    assert hold["final_target_error_mm"] == 0.0
    assert first["settled_at_s"] == 0.0  # at the target throughout
    assert hold["planned_limit_violation"] == -1.0  # no horizon: nothing planned


# --------------------------------------------------------------------------- the run


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("moving_target")
    metrics = run_moving_target(out, duration=SHORT, seed=0)
    return out, metrics


def test_short_run_writes_metrics_and_figures(short_run):
    out, metrics = short_run
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["duration_s"] == pytest.approx(SHORT)
    assert on_disk["realtime_factor"] > 0
    assert [p["name"] for p in on_disk["phases"]] == ["static", "slow"]
    for p in on_disk["phases"]:
        for key in ("tracking_error_mm", "tracking_error_rad"):
            assert set(p[key]) == {"max", "mean"}
        for key in (
            "start_s",
            "end_s",
            "final_target_error_mm",
            "final_target_error_rad",
            "planned_limit_violation",
            "max_torque_ratio",
            "mpc_failures",
        ):
            assert isinstance(p[key], (int, float)), key
    assert on_disk["phases"][1]["end_s"] == pytest.approx(SHORT)
    # the default cascade: h = 5, T = 150 ms, Table 4.2 limits, Table 4.1 gains
    cfg = on_disk["config"]
    assert cfg["mpc"]["horizon_steps"] == 5 and cfg["mpc"]["step_duration_s"] == 0.15
    assert cfg["mpc"]["v_max"] == [0.2, 0.2, 0.2, 0.8, 0.8, 0.8]
    assert cfg["tsid"]["kp"][0] == 150.0 and cfg["tsid"]["kd"][0] == 24.5
    for name in ("fig_4_5.png", "fig_4_5_static.png"):
        png = (out / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_short_run_meets_the_static_aims(short_run):
    _, metrics = short_run
    static = metrics["phases"][0]
    assert static["final_target_error_mm"] <= 2.0
    assert static["final_target_error_rad"] <= 0.01
    for p in metrics["phases"]:
        assert p["planned_limit_violation"] <= metrics["violation_tolerance"]
        assert p["max_torque_ratio"] <= 1.0
        assert p["mpc_failures"] == 0
    # the torque moves by at most τ̇_M Δt a period (4.20), as the station's summary reads it
    assert metrics["limits"]["max_tau_rate"] <= 1000.0 * (1 + 1e-9)
    # the target switched at the start of each phase: the robot had far to go
    assert static["target_error_mm"]["max"] > 250
    assert metrics["phases"][1]["target_error_mm"]["max"] > 200


# --------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize("bad", ["0", "-3", "nan", "abc"])
def test_cli_rejects_a_non_positive_duration(bad, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(
            ["run", "moving-target", "--duration", bad, "--out", str(tmp_path)]
        )
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--duration" in err
    assert ("> 0" in err) or ("positive number" in err)


def test_cli_runs_a_short_experiment(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "moving-target", "--duration", "0.2", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert str(out) in captured.out
    assert "static (0-0.2 s)" in captured.out
    assert "0.20/0.20 s simulated" in captured.err  # the progress bar
    assert json.loads((out / "metrics.json").read_text())["duration_s"] == pytest.approx(0.2)
