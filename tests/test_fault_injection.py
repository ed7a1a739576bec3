"""Faults injected into the closed loop (Drake Simulator, the ch. 4 cascade): whatever the
input, the state and torques stay finite, the joint velocities within q̇_max (outside a
push), the torques within τ_max and τ̇_max, the robot goes nowhere no valid input asked
for, the status ports say why, and it recovers once the input is valid again."""

import math
from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from drake_lmpc.control import TSID_STATUS_FIELDS
from drake_lmpc.diagram import CascadeConfig, build_cascade
from drake_lmpc.mpc import GOALS, STATUS_FIELDS, ConstraintSet, Polyhedron
from drake_lmpc.robot import FRANKA_LIMITS
from drake_lmpc.runs import simulate
from drake_lmpc.workspace import ANALYZER_STATUS_FIELDS, HumanVelocityModulation

MPC = {n: i for i, n in enumerate(STATUS_FIELDS)}
CTRL = {n: i for i, n in enumerate(TSID_STATUS_FIELDS)}
ANALYZER = {n: i for i, n in enumerate(ANALYZER_STATUS_FIELDS)}
GOOD = RigidTransform(RollPitchYaw(3.14, 0, 0.3), [0.45, 0.2, 0.35])
LIM = FRANKA_LIMITS


def nan_translation():
    X = RigidTransform()
    X.set_translation([math.nan, 0.0, 0.0])
    return X


REFUSED = {
    "nan": nan_translation,
    "scaled": lambda: RigidTransform(np.diag([2.0, 2.0, 2.0, 1.0])),
    "reflection": lambda: RigidTransform(np.diag([-1.0, 1.0, 1.0, 1.0])),
    "last row": lambda: np.array(
        [[1.0, 0, 0, 0.4], [0, 1.0, 0, 0], [0, 0, 1.0, 0.4], [0.1, 0, 0, 1.0]]
    ),
}


def assert_within_limits(log, unpushed_only=True):
    s = log.summary
    assert s.steps > 0 and s.nonfinite_steps == 0
    assert np.isfinite(log.tau).all() and np.isfinite(log.q).all()
    ratio = s.max_qd_ratio_unpushed if unpushed_only else s.max_qd_ratio
    assert ratio <= 1.0, f"joint velocity {ratio:.7f} x its limit"
    assert s.max_tau_ratio <= 1.0 + 1e-9
    assert s.max_tau_rate <= LIM.taud_max[0] * (1 + 1e-6)


def final_error(log):
    lin, ang = log.target_error()
    return lin[-1], ang[-1]


@pytest.mark.parametrize("kind", sorted(REFUSED))
def test_a_refused_first_target_holds_the_measured_pose(kind):
    bad = REFUSED[kind]()
    log = simulate(build_cascade(), 3.0, lambda t: bad if t < 0.5 else GOOD)
    before = log.t < 0.5
    # the end effector stays where it started, at rest
    drift = np.linalg.norm(log.X[before, :3, 3] - log.X[0, :3, 3], axis=1)
    assert drift.max() < 1e-4
    assert np.abs(log.qd[before]).max() < 5e-3
    status = log.mpc_status
    assert set(status[before, MPC["goal"]]) == {GOALS.index("hold_measured_pose")}
    assert status[before, MPC["rejected_targets"]][-1] >= 499
    assert status[~before, MPC["goal"]][-1] == GOALS.index("target")
    assert_within_limits(log)
    lin, ang = final_error(log)
    assert lin < 1e-3 and ang < 1e-2


def test_a_target_stored_with_six_decimals_is_taken_as_it_is_meant():
    rounded = np.round(GOOD.GetAsMatrix4(), 6)
    log = simulate(build_cascade(), 2.5, rounded)
    assert log.mpc_status[:, MPC["rejected_targets"]].max() == 0
    lin, ang = final_error(log)
    assert lin < 1e-3 and ang < 1e-2
    assert_within_limits(log)


def test_a_target_inside_the_base_brakes_within_limits_and_says_why():
    inside = RigidTransform(RollPitchYaw(3.14, 0, 0.3), [0.0, 0.0, 0.05])
    log = simulate(build_cascade(), 5.0, lambda t: inside if t < 2.0 else GOOD)
    assert_within_limits(log)
    during = log.t < 2.0
    blocking = log.controller_status[during, CTRL["blocking_joint"]]
    assert blocking.max() >= 1  # a joint limit stops the planned motion
    assert log.controller_status[log.t > 4.5, CTRL["blocking_joint"]].max() == 0
    lin, ang = final_error(log)
    assert lin < 1e-3 and ang < 1e-2


def test_an_unreachable_target_stops_short_and_says_so():
    """1.4 m away, out of the Panda's reach: the arm stretches to the edge of its workspace
    (a singularity) and the controller reports that the plan asks for what it cannot do."""
    far = RigidTransform(RollPitchYaw(3.14, 0, 0.3), [1.4, 0.0, 0.3])
    log = simulate(build_cascade(), 5.0, far)
    assert_within_limits(log)
    assert final_error(log)[0] > 0.1
    assert log.controller_status[-1, CTRL["task_shortfall"]] > 1.0
    reached = simulate(build_cascade(), 3.0, GOOD)
    assert reached.controller_status[-1, CTRL["task_shortfall"]] < 1e-3


def test_a_nan_human_from_the_start_means_the_slowest_bound():
    sources = (HumanVelocityModulation(),)
    diagram = build_cascade(CascadeConfig(workspace_sources=sources))
    sim = Simulator(diagram)
    far = np.array([5.0, 5.0, 5.0])

    def humans(t):
        return np.full(3, np.nan) if t < 1.5 else far

    log = simulate(diagram, 4.0, GOOD, humans=humans, simulator=sim)
    unknown = log.t < 1.5
    V_m = sources[0].V_m
    assert np.all(np.abs(log.v_des[unknown]) <= V_m + 1e-9)
    assert np.abs(log.v_des[~unknown]).max() > 10 * V_m.max()  # it speeds up once known
    status = diagram.GetOutputPort("analyzer_status").Eval(sim.get_context())
    assert status[ANALYZER["humans_unknown"]] == 0 and status[ANALYZER["rejected_humans"]] > 1000
    assert_within_limits(log)


def test_a_lost_human_becomes_unknown_after_max_human_age():
    sources = (HumanVelocityModulation(),)
    diagram = build_cascade(CascadeConfig(workspace_sources=sources))
    far = np.array([5.0, 5.0, 5.0])
    log = simulate(diagram, 2.0, GOOD, humans=lambda t: far if t < 0.3 else np.full(3, np.nan))
    assert np.abs(log.v_des[log.t < 0.3]).max() > 0.5
    # known until max_human_age (0.1 s) after the last valid position, then braked
    # (within the MPC's acceleration and jerk bounds) down to V_m
    assert np.abs(log.v_des[(log.t > 0.3) & (log.t < 0.4)]).max() > 0.5
    blind = log.t > 0.9
    assert np.all(np.abs(log.v_des[blind]) <= sources[0].V_m + 1e-9)


@dataclass(frozen=True)
class Contradiction:
    """v_x >= 0.1 and v_x <= -0.1 at every step between ``start`` and ``end``: no plan
    exists (a set per step, which the MPC takes as it is, unlike one set that the measured
    twist breaks, which it relaxes into a bounded return)."""

    start: float
    end: float
    name: str = "contradiction"

    def constraints(self, m):
        if not self.start <= m.time < self.end:
            return ConstraintSet()
        C = np.zeros((2, 6))
        C[0, 0], C[1, 0] = -1.0, 1.0
        return ConstraintSet(twist=(Polyhedron(C, [-0.1, -0.1]),) * 5)


def test_a_contradictory_constraint_set_keeps_the_last_plan_within_limits():
    diagram = build_cascade(CascadeConfig(workspace_sources=(Contradiction(0.3, 1.3),)))
    log = simulate(diagram, 4.0, GOOD)
    during = (log.t > 0.31) & (log.t < 1.3)
    assert log.mpc_status[during, MPC["last_solve_ok"]].max() == 0
    assert log.mpc_status[log.t > 1.35, MPC["last_solve_ok"]].min() == 1
    assert_within_limits(log)
    lin, ang = final_error(log)
    assert lin < 1e-3 and ang < 1e-2


def test_a_nan_wrench_is_refused_and_reported():
    diagram = build_cascade()
    sim = Simulator(diagram)
    seen = []

    def wrench(t):
        if 0.5 <= t < 1.0:
            seen.append(diagram.GetOutputPort("external_wrench_status").Eval(sim.get_context())[0])
            return np.full(6, np.nan)
        return np.zeros(6)

    log = simulate(diagram, 2.5, GOOD, wrench=wrench, simulator=sim)
    assert max(seen) == 1.0
    assert diagram.GetOutputPort("external_wrench_status").Eval(sim.get_context())[0] == 0.0
    assert_within_limits(log, unpushed_only=False)
    lin, ang = final_error(log)
    assert lin < 1e-3 and ang < 1e-2


def test_a_100_newton_push_is_survived_and_the_target_regained():
    def push(t):
        return np.array([0.0, 100.0, 0.0, 0, 0, 0]) if 1.0 <= t < 1.2 else np.zeros(6)

    log = simulate(build_cascade(), 5.0, GOOD, wrench=push)
    assert log.summary.max_qd_ratio > log.summary.max_qd_ratio_unpushed
    assert_within_limits(log)  # outside the push and its settling time
    lin, ang = final_error(log)
    assert lin < 1e-3 and ang < 1e-2


def test_a_short_soak_in_bounded_memory_keeps_every_limit(tmp_path):
    """``benchmarks/soak.py`` (its 10-minute run is in the README) for 12 s: a seeded target
    jumping every 2 s, recorded at 10 Hz with no horizons kept."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "soak.py"
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, str(script), "--minutes", str(12 / 60), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    s = r["summary"]
    assert s["steps"] >= 12000 and s["nonfinite_steps"] == 0
    assert s["max_qd_ratio"] <= 1.0
    assert s["max_tau_ratio"] <= 1 + 1e-9
    assert s["max_tau_rate"] <= LIM.taud_max[0] * (1 + 1e-6)
    assert r["targets"] == 6 and r["targets_reached_within_1mm"] >= 3
    assert r["rows_kept"] <= 122 and r["horizons_kept"] == 0
    assert "RSS" in proc.stdout
