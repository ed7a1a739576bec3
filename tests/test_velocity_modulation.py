"""The chapter-3 velocity-modulation experiment (§3.4, Fig 3.9): scenario and aims."""

import json

import numpy as np
import pytest

from drake_lmpc.scenarios.velocity_modulation import (
    TargetCycle,
    VelocityModulationScenario,
    run_velocity_modulation,
)

SCENARIO = VelocityModulationScenario()
SHORT = 7.0  # the first approach: the bound drops while the robot moves, then inside d_m


def test_human_walks_in_inside_dm_and_out_twice_smoothly():
    s = SCENARIO
    t = np.arange(0.0, s.duration_s, 1e-3)
    d = np.array([s.distance(x) for x in t])
    assert d[0] == pytest.approx(s.d_far) and d[-1] == pytest.approx(s.d_far)
    assert d.min() == pytest.approx(s.d_near) and s.d_near < s.d_m
    inside = d <= s.d_m
    assert np.count_nonzero(np.diff(inside.astype(int)) == 1) == s.approaches
    speed = np.abs(np.diff(d)) / 1e-3
    assert 0.5 <= speed.max() <= 1.05  # walking speed
    assert np.abs(np.diff(speed)).max() < 1e-2  # no step in speed


def test_targets_cycle_through_four_distinct_poses():
    from drake_lmpc.robot import HOME_Q, PandaKinematics

    X_home = PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()
    cyc = TargetCycle(X_home, SCENARIO)
    P = SCENARIO.target_period_s
    poses = [cyc.pose(k * P + 0.5) for k in range(5)]
    assert np.allclose(poses[0], poses[4])
    for a, b in zip(poses, poses[1:4] + [poses[0]]):
        assert 0.18 <= np.linalg.norm(a[:3, 3] - b[:3, 3]) <= 0.36


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("vm")
    return out, run_velocity_modulation(out, duration=SHORT)


def test_short_run_writes_metrics_and_figure(short_run):
    out, m = short_run
    assert (out / "fig_3_9.png").stat().st_size > 10_000
    assert json.loads((out / "metrics.json").read_text())["experiment"] == "velocity-modulation"
    assert m["targets"][0]["reached"]
    assert m["max_speed_while_human_within_dm"]["within_dm_windows_s"]  # an approach


def test_planned_and_actual_twists_stay_under_the_modulated_bound(short_run):
    _, m = short_run
    r = m["max_twist_to_bound_ratio"]
    assert len(r["raw"]) == 6
    assert max(r["excluding_deceleration_transient"]) <= 1.0 + 1e-6
    assert sum(r["over_bound_samples_not_transient"]) == 0
    # the bound limits the motion before the human comes close: it is saturated
    assert max(r["raw"][:3]) > 0.9
    assert max(m["max_actual_twist_to_bound_ratio"]["excluding_deceleration_transient"]) < 1.1


def test_no_motion_inside_dm_and_no_limit_broken(short_run):
    _, m = short_run
    s = m["max_speed_while_human_within_dm"]
    assert s["after_braking"] <= 0.02
    assert m["planned_limit_violation"] <= 1e-6
    assert m["mpc_failures"] == 0
    failed = {k for k, e in m["aims"].items() if k != "all_met" and not e["met"]}
    assert not failed and m["aims"]["all_met"], failed


def test_a_human_at_the_end_effector_keeps_the_robot_still(tmp_path):
    s = VelocityModulationScenario(constant_distance=0.0)
    m = run_velocity_modulation(tmp_path, duration=2.0, scenario=s)
    sp = m["max_speed_while_human_within_dm"]
    assert sp["within_dm_windows_s"][0][0] == pytest.approx(0.0)
    assert sp["after_braking"] <= 0.02
    assert sp["raw"] <= 0.02  # it starts at rest: nothing to brake
    assert m["planned_limit_violation"] <= 1e-6
    assert not m["targets"][0]["reached"]


def test_rejects_an_unknown_cascade(tmp_path):
    with pytest.raises(ValueError, match="cascade"):
        run_velocity_modulation(tmp_path, duration=1.0, cascade="ch5")


def test_the_chapter3_cascade_is_fig_3_9_as_captioned(tmp_path):
    """h = 10, Δh = 30 ms, re-planned at 50 Hz; the first approach within the aims."""
    m = run_velocity_modulation(tmp_path, duration=SHORT, cascade="ch3", figures=False)
    assert m["cascade"] == "ch3"
    assert m["mpc"]["horizon_steps"] == 10 and m["mpc"]["step_duration_s"] == pytest.approx(0.03)
    assert m["mpc"]["period_s"] == pytest.approx(0.02)
    assert m["targets"][0]["reached"] and m["mpc_failures"] == 0
    assert m["max_speed_while_human_within_dm"]["after_braking"] <= 0.02
    assert max(m["max_twist_to_bound_ratio"]["excluding_deceleration_transient"]) <= 1 + 1e-6
