"""§5.4.6–5.4.7: joint-range (R_q) and joint-velocity (R_q̇) modulation of the plan."""

import json

import numpy as np
import pytest

from drake_lmpc.scenarios.joint_bounds import (
    JointBoundsScenario,
    run_joint_bounds,
    shrunk_range_excursion,
)
from drake_lmpc.scenarios.joint_velocity_modulation import (
    JointVelocityModulationScenario,
    _velocities,
    run_variant,
)
from drake_lmpc.workspace.reachable import shrunk_joint_bounds


def test_shrunk_range_excursion_is_zero_inside_and_the_distance_outside():
    lo, hi = shrunk_joint_bounds(0.6)
    mid = 0.5 * (lo + hi)
    assert shrunk_range_excursion(mid[None], 0.6).max() == 0.0
    q = mid.copy()
    q[3] = lo[3] - 0.05
    assert np.isclose(shrunk_range_excursion(q, 0.6)[3], 0.05)


@pytest.fixture(scope="module")
def rqd_03_run():
    # R_q̇ = 0.3 throughout, one move there and back (Table 5.3 Cartesian limits)
    s = JointVelocityModulationScenario(factors=(0.3,), segment_s=2.4, hold_s=1.2)
    log, _, _ = run_variant(s, "translation", 2.4)
    return log


def test_joint_velocities_keep_to_the_factor(rqd_03_run):
    """The TSID receives R_q̇ too: every joint velocity stays within 0.3 q̇_M."""
    raw, _ = _velocities(rqd_03_run)
    assert raw.max() <= 0.3 + 1e-4
    assert np.abs(rqd_03_run.qd).max() > 0.05  # it did move


def test_velocity_modulation_keeps_nonkernel_velocity_under_the_factor(rqd_03_run):
    """With NonKernelTwistLimit the plan bounds J⁺v itself, so (5.88) stays near R_q̇."""
    _, nonker = _velocities(rqd_03_run)
    assert nonker.max() <= 0.35


def test_the_thesis_setup_keeps_the_trackers_full_limits(rqd_03_run):
    """modulate_tracker=False (§5.4.7): R_q̇ reaches the MPC's sets only. The task-space
    motion still keeps to it, (5.88) near R_q̇, but the null-space motion the sets cannot
    see runs joints past R_q̇ q̇_M, as the thesis's robot did."""
    s = JointVelocityModulationScenario(factors=(0.3,), segment_s=2.4, hold_s=1.2,
                                        modulate_tracker=False)  # fmt: skip
    log, _, cfg = run_variant(s, "translation", 2.4)
    assert not cfg.modulate_tracker
    raw, nonker = _velocities(log)
    raw_ours, _ = _velocities(rqd_03_run)
    assert raw.max() > 0.3 + 0.05 and raw_ours.max() <= 0.3 + 1e-4
    assert nonker.max() <= 0.35
    assert raw.max() <= 1.0  # the full limits hold


@pytest.fixture(scope="module")
def short_joint_bounds(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("joint_bounds")
    s = JointBoundsScenario(
        hold_s=1.5, stage1_targets=("A",), stage2_targets=("A",), planning_s=1.0
    )
    return tmp_path, run_joint_bounds(tmp_path, duration=1.5, scenario=s)


def test_joint_bounds_run_writes_its_files(short_joint_bounds):
    tmp_path, m = short_joint_bounds
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    for key in (
        "worst_excursion_rad_Rq06",
        "target_error_mm_end_Rq06",
        "target_error_mm_end_Rq1",
        "motionless",
    ):
        assert key in on_disk
    assert on_disk["target_error_mm_end_Rq1"] is None  # the run stopped before stage 2
    for name in ("fig_5_11_motionless.png", "fig_5_12_joint_bounds.png"):
        assert (tmp_path / name).stat().st_size > 0
    a = m["motionless"]
    # with the reachable set the plan stops at the bound; without, it runs ahead
    assert (
        a["with_reachable_set"]["plan_lead_mm_end_mean"]
        < a["without_reachable_set"]["plan_lead_mm_end_mean"]
    )


def test_joint_bounds_keep_the_shrunk_range(short_joint_bounds):
    _, m = short_joint_bounds
    assert m["worst_excursion_rad_Rq06"] <= 0.02


def test_cli_registers_the_workspace_experiments():
    import importlib

    from drake_lmpc.cli import build_parser

    for name in ("velocity-modulation", "joint-bounds", "joint-velocity-modulation"):
        args = build_parser().parse_args(["run", name, "--out", "unused", "--duration", "1"])
        assert callable(getattr(importlib.import_module(args.experiment_module), args.function))


def test_moving_target_variant_follows_the_path_within_the_factor():
    """§5.4.7's interactive variant: a target on a closed path, R_q̇ = 0.3 throughout."""
    s = JointVelocityModulationScenario(factors=(0.3,), segment_s=2.5, variants=("moving-target",))
    log, _, _ = run_variant(s, "moving-target", 2.5)
    raw, nonker = _velocities(log)
    assert raw.max() <= 0.3 + 1e-4 and nonker.max() <= 0.35
    el, _ = log.target_error()
    travelled = np.linalg.norm(log.X[-1][:3, 3] - log.X[0][:3, 3])
    assert travelled > 0.05  # it followed the target ...
    assert el[-1] < 0.1  # ... and stayed near it
