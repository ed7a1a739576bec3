"""The MPC studies: time-optimality against ruckig (Fig 3.7, 6-DoF) and the position MPC
under zonotope/polyhedral constraints (Figs 5.5–5.7), computed for real.

The simulations are deterministic (DAQP, fixed grids), so the measured ratios are
asserted close to their values, with a small margin for floating-point differences.
"""

import contextlib
import io
import json
import math

import numpy as np
import pytest

from drake_lmpc import lie
from drake_lmpc.cli import main
from drake_lmpc.experiments.metrics import limit_excess, settle_time
from drake_lmpc.mpc import ConstraintSet, Polyhedron, PositionMPC, SolverSettings
from drake_lmpc.studies import position_polytopes as pp
from drake_lmpc.studies import time_optimality as to

PNG = b"\x89PNG\r\n\x1a\n"
TOL = 1e-6  # relative limit excess that still counts as "no violation"


@pytest.fixture(scope="module")
def topt(tmp_path_factory):
    # 2x ruckig's time instead of 3x: every run that settles does so by 1.2x
    out = tmp_path_factory.mktemp("time_optimality")
    return out, to.run_time_optimality(out, duration_factor=2.0)


@pytest.fixture(scope="module")
def poly(tmp_path_factory):
    # run once, through the command line (its output is checked in test_cli_…)
    out = tmp_path_factory.mktemp("position_polytopes")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(["study", "position-mpc-polytopes", "--out", str(out), "--seed", "3"])
    return out, json.loads((out / "metrics.json").read_text()), (status, printed.getvalue())


# ------------------------------------------------------------------ helpers


def test_settle_time_needs_the_error_to_stay_inside():
    t = np.arange(6) * 0.1
    assert settle_time(t, [5, 0.5, 2, 0.5, 0.2, 0.1], lin_tol=1) == pytest.approx((0.1, 0.3))
    assert settle_time(t, [5, 0.5, 2, 0.5, 0.2, 3], lin_tol=1) == (pytest.approx(0.1), None)
    assert settle_time(t, [0.0] * 6, [0, 0, 0, 1, 0, 0], ang_tol=0.5) == pytest.approx(
        (0.0, 0.4)
    )
    assert settle_time(t, [2.0] * 6, lin_tol=1) == (None, None)


def test_limit_excess_is_relative_and_signed():
    bound = np.array([0.2, 0.8])
    assert limit_excess([[0.1, -0.4]], bound) == pytest.approx(-0.5)
    assert limit_excess([[0.1, 0.0], [0.0, -1.2]], bound) == pytest.approx(0.5)


def test_ruckig_reference_is_the_trapezoid_with_jerk_ramps():
    traj = to.ruckig_reference([0.3], 0.2, 2.0, 1000.0)
    # cruise 0.3/0.2, plus v/a for the two ramps, plus a/j for the jerk phases
    assert traj.duration == pytest.approx(0.3 / 0.2 + 0.2 / 2.0 + 2.0 / 1000.0, abs=1e-9)
    p, v, a = to.sample_reference(traj, [0.0, traj.duration, traj.duration + 1.0])
    np.testing.assert_allclose(p[:, 0], [0.0, 0.3, 0.3], atol=1e-12)
    np.testing.assert_allclose(v[-1], 0.0)


def test_pose_targets_span_the_requested_range():
    assert len(to.POSE_TARGETS) >= 3
    for spec in to.POSE_TARGETS:
        X = spec.from_pose()
        assert 0.3 <= np.linalg.norm(X[:3, 3]) <= 0.5
        angle = np.linalg.norm(lie.so3_log(X[:3, :3]))
        assert 0.6 - 1e-12 <= angle <= 1.0 + 1e-12
        assert angle == pytest.approx(spec.rotation_rad)


# ------------------------------------------------------------------ time optimality


def test_time_optimality_writes_its_files(topt):
    out, metrics = topt
    for name in ("metrics.json", "fig_3_7.png", "pose_targets.png"):
        assert (out / name).stat().st_size > 0, name
    for name in ("fig_3_7.png", "pose_targets.png"):
        assert (out / name).read_bytes()[:8] == PNG
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["fig_3_7"] == json.loads(json.dumps(metrics["fig_3_7"]))
    assert on_disk["pose_targets"]["summary"] == metrics["pose_targets"]["summary"]


RUN_KEYS = {
    "config",
    "time_to_reach_s",
    "settle_time_s",
    "ratio_to_ruckig",
    "ratio_to_ruckig_duration",
    "violation",
    "solves",
    "failures",
    "fallback_solves",
    "final_error",
}


def _all_runs(metrics):
    yield from metrics["fig_3_7"]["runs"].items()
    for e in metrics["pose_targets"]["targets"]:
        for name, r in e["runs"].items():
            yield f"{e['name']}/{name}", r


def test_time_optimality_metrics_have_their_keys(topt):
    _, m = topt
    a = m["fig_3_7"]
    assert set(a["runs"]) == {
        "velocity_mpc",
        "acceleration_mpc_default",
        "acceleration_mpc_thesis",
    }
    assert a["ruckig"]["duration_s"] == pytest.approx(1.602, abs=1e-9)
    assert a["limits"] == {"v_max_m_s": 0.2, "a_max_m_s2": 2.0, "j_max_m_s3": 1000.0}
    targets = m["pose_targets"]["targets"]
    assert len(targets) == 3
    for e in targets:
        assert set(e["runs"]) == {"default", "thesis"}
        assert e["ruckig"]["settle_time_s"] <= e["ruckig"]["duration_s"]
    for name, r in _all_runs(m):
        assert RUN_KEYS <= set(r), name
        assert set(r["violation"]) >= {"executed", "planned", "max_constrained"}
        assert r["config"]["solver"] == "daqp"
    vel = a["runs"]["velocity_mpc"]["config"]
    assert (vel["horizon_steps"], vel["step_duration_s"], vel["first_step_fraction"]) == (
        15,
        0.005,
        1.0,
    )
    assert m["pose_targets"]["replan_period_s"] == 0.01


def test_no_run_violates_its_limits_or_fails(topt):
    _, m = topt
    for name, r in _all_runs(m):
        assert r["violation"]["max_constrained"] <= TOL, name
        for part, bounded in (("executed", "constrained_executed"), ("planned", "constrained")):
            for q in r["violation"][bounded]:
                assert r["violation"][part][q] <= TOL, (name, part, q)
        assert r["failures"] == 0 and r["fallback_solves"] == 0, name
    # the velocity MPC bounds no jerk (3.49): its executed jerk is reported, not bounded
    vel = m["fig_3_7"]["runs"]["velocity_mpc"]["violation"]
    assert vel["constrained"] == ["velocity", "acceleration"]
    assert vel["executed"]["jerk"] > 0.0
    # the thesis preset rates the knots only (4.42): its executed acceleration jumps at
    # re-plans past j_max over a 1 ms step; the default's first jerk row prevents that
    thesis = m["fig_3_7"]["runs"]["acceleration_mpc_thesis"]["violation"]
    default = m["fig_3_7"]["runs"]["acceleration_mpc_default"]["violation"]
    assert thesis["constrained_executed"] == ["velocity", "acceleration"]
    assert thesis["executed"]["jerk"] > 0.0 >= default["executed"]["jerk"] - TOL
    assert "jerk" in default["constrained_executed"]


def test_fig_3_7_mpcs_are_close_to_time_optimal(topt):
    _, m = topt
    runs = m["fig_3_7"]["runs"]
    # measured: 1.060 (velocity MPC, 3.2 mm overshoot) and 1.025 (acceleration MPC, 0.5 mm
    # overshoot: the integral stage cost; 1.075 and 1.2 mm with the error at the knots only)
    assert runs["velocity_mpc"]["ratio_to_ruckig"] == pytest.approx(1.062, abs=0.01)
    assert runs["acceleration_mpc_default"]["ratio_to_ruckig"] == pytest.approx(1.025, abs=0.01)
    assert runs["acceleration_mpc_default"]["overshoot_m"] < 1e-3
    # the thesis preset creeps towards the target: still ~5 cm away after 3.2 s
    thesis = runs["acceleration_mpc_thesis"]
    assert thesis["settle_time_s"] is None
    assert thesis["final_error"]["linear_m"] > 0.01
    assert max(thesis["peak_use"]["velocity"]) < 0.75


def test_default_pose_mpc_is_within_25_percent_of_ruckig_and_beats_the_thesis_preset(topt):
    _, m = topt
    summary = m["pose_targets"]["summary"]
    assert summary["default"]["all_settled"]
    # measured: 1.058, 1.099, 1.013 with the integral stage cost, whose overshoot (~0.5 mm)
    # stays inside the 1 mm tolerance (1.116, 1.165, 1.050 with the error at the knots only:
    # each run's last ~0.1 s was a 1.1–1.3 mm overshoot)
    assert summary["default"]["max_ratio"] <= 1.11
    assert summary["default"]["mean_ratio"] == pytest.approx(1.057, abs=0.01)
    for e in m["pose_targets"]["targets"]:
        d, t = e["runs"]["default"], e["runs"]["thesis"]
        assert d["reach_ratio_to_ruckig"] <= 1.10  # measured at most 1.099 (target-2)
        # strictly better: the thesis preset has not settled within 2x ruckig's time
        assert t["settle_time_s"] is None or t["settle_time_s"] > d["settle_time_s"]
        assert t["error_at_ruckig_duration"]["linear_m"] > d["error_at_ruckig_duration"]["linear_m"]


def test_cli_time_optimality(tmp_path, capsys):
    out = tmp_path / "topt"
    argv = ["study", "time-optimality", "--out", str(out), "--targets", "1"]
    assert main([*argv, "--duration-factor", "1.5"]) == 0
    printed = capsys.readouterr().out
    assert "target-1" in printed and "velocity_mpc" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert [e["name"] for e in metrics["pose_targets"]["targets"]] == ["target-1"]
    assert (out / "fig_3_7.png").read_bytes()[:8] == PNG


def test_cli_time_optimality_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        main(["study", "time-optimality", "--out", str(tmp_path), "--duration-factor", "1"])
    with pytest.raises(SystemExit):
        main(["study", "time-optimality", "--out", str(tmp_path), "--targets", "9"])


# ------------------------------------------------------------------ position MPC


def test_polytope_faces_of_a_cube():
    V, faces = pp.polytope_faces(Polyhedron.symmetric_box([1.0, 2.0, 3.0]))
    assert V.shape == (8, 3)
    np.testing.assert_allclose(np.sort(np.abs(V), axis=0), np.tile([1.0, 2.0, 3.0], (8, 1)))
    assert len(faces) == 6 and all(len(f) == 4 for f in faces)


def test_velocity_polytope_contains_the_initial_velocity_and_rest():
    P = pp.velocity_polytope()
    assert P.num_facets == pp.POLYTOPE_FACETS + 6
    assert P.violation(pp.INITIAL_VELOCITY) <= -0.2
    assert P.violation(np.zeros(3)) < 0
    V, faces = pp.polytope_faces(P)
    assert np.abs(V).max() <= pp.VELOCITY_BOUND + 1e-9
    assert len(faces) >= 8  # not a box: several random facets are faces
    assert pp.velocity_polytope().d.tolist() == P.d.tolist()  # seeded


def test_the_natural_unit_boxes_are_infeasible_with_the_initial_velocity():
    """Why the bounds are ±2.5 and not ±1: ṗ_x = 2 cannot drop below 2 − T·1 in one step."""
    cfg = pp.position_mpc_config(solver=SolverSettings(solver="daqp", fallback=None))
    box = Polyhedron.symmetric_box
    cs = ConstraintSet(
        position=box([1.0] * 3), velocity=box([1.0] * 3), acceleration=box([1.0] * 3)
    )
    hz = PositionMPC(cfg).solve(np.zeros(3), pp.INITIAL_VELOCITY, pp.TARGET, constraints=cs)
    assert not hz.ok


def test_position_polytopes_writes_its_files(poly):
    out, _, (status, printed) = poly
    assert status == 0
    assert "fig_5_7.png" in printed and "closest feasible point" in printed
    for fig in ("5_5", "5_6", "5_7"):
        assert (out / f"fig_{fig}.png").read_bytes()[:8] == PNG


def test_solve_scenario_reproduces_the_written_metrics(poly):
    _, m, _ = poly
    sc = pp.scenarios()[2]
    hz, metrics = pp.solve_scenario(sc)
    assert hz.ok and hz.positions.shape == (101, 3)
    written = m["scenarios"][2]
    for key in ("final_position", "max_excess", "acceleration_saturated_fraction"):
        assert metrics[key] == pytest.approx(written[key], abs=1e-9), key


def test_position_polytopes_metrics(poly):
    _, m, _ = poly
    assert (m["horizon_steps"], m["step_duration_s"]) == (100, 0.04)
    T = 0.04
    assert m["weights"] == pytest.approx(
        {
            "stage_position": 1.0,
            "stage_velocity": 1.0,
            "terminal_position": 100.0,
            "terminal_velocity": 100 * T,
            "input_gamma": 5 * T * T / 2,
        }
    )
    names = [s["figure"] for s in m["scenarios"]]
    assert names == ["5.5", "5.6", "5.7"]
    b = m["bounds"]
    for s in m["scenarios"]:
        assert s["status"] == "ok", s["name"]
        assert {
            "final_position",
            "distance_to_nearest_point_m",
            "max_excess",
            "acceleration_saturated_fraction",
        } <= set(s)
        # the target is outside the box; the horizon ends at rest at the closest point
        assert np.abs(s["target"]).max() > b["position_m"]
        assert s["distance_to_nearest_point_m"] <= 3e-3
        np.testing.assert_allclose(s["final_position"], s["nearest_feasible_point"], atol=3e-3)
        assert np.linalg.norm(s["final_velocity"]) < 1e-3
        ex = s["max_excess"]
        assert ex["position_m"] <= TOL * b["position_m"]
        assert ex["velocity_m_s"] <= TOL * b["velocity_m_s"]
        assert ex["acceleration_m_s2"] <= TOL * b["acceleration_m_s2"]
        assert s["acceleration_saturates"] and s["acceleration_saturated_fraction"] > 0.05
    rest, moving, polyh = m["scenarios"]
    assert rest["initial_velocity"] == [0.0, 0.0, 0.0]
    assert moving["initial_velocity"] == [2.0, 1.3, 1.0]
    assert polyh["velocity_set"] == "polytope" and polyh["velocity_set_facets"] == 16
    # Fig 5.7: the velocity sticks to the polytope's faces for a good part of the horizon
    assert polyh["velocity_on_boundary_fraction"] > 0.15
    assert math.isfinite(polyh["peak_speed_m_s"])


def test_cli_position_polytopes_rejects_a_file_as_output(tmp_path):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    with pytest.raises(SystemExit):
        main(["study", "position-mpc-polytopes", "--out", str(not_a_dir)])
