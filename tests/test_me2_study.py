"""The chapter-2 ME2 study (Table 2.1, Figs 2.10–2.11), computed for real."""

import json
import math

import numpy as np
import pytest

from drake_lmpc.cli import main
from drake_lmpc.lie import se3_exp, se3_log, so3_exp, so3_log
from drake_lmpc.robot import FRANKA_LIMITS, PandaKinematics
from drake_lmpc.studies import me2 as study
from drake_lmpc.studies import me2_propagation as propagation

FILES = ("metrics.json", "table.md", "time_scaling.png", "errors.png", "horizon_sweep.png")
SWEEP = (25, 100, 300)
EXPECTED = {"traj-1": (0.71, 0.94), "traj-2": (0.32, 0.90)}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("me2")
    metrics = study.run_me2_study(out, horizon_steps=300, dt=1e-3, sweep=SWEEP, timing_repeats=1)
    return out, metrics


def _stats_ok(d, keys=("avg", "max", "std")):
    assert set(keys) <= set(d)
    assert all(math.isfinite(d[k]) and d[k] >= 0.0 for k in keys)


def test_writes_all_its_files(result):
    out, _ = result
    for name in FILES:
        assert (out / name).stat().st_size > 0, name
    for name in ("time_scaling.png", "errors.png", "horizon_sweep.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (out / "table.md").read_text()
    assert "traj-1 (thesis)" in table and "6.15 mm" in table and "62.4 %" in table
    assert "traj-2 (ours)" in table and "12.74 mm" in table and "72.3 %" in table


def test_metrics_json_schema(result):
    out, metrics = result
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["trajectories"] == metrics["trajectories"]
    assert [t["name"] for t in on_disk["trajectories"]] == ["traj-1", "traj-2"]
    for t in on_disk["trajectories"]:
        assert {"name", "displacement_m", "rotation_rad"} <= set(t)
        _stats_ok(t["linear_error_mm"])
        _stats_ok(t["angular_error_deg"])
        _stats_ok(t["dlog_linear_error_mm"])
        _stats_ok(t["dlog_angular_error_deg"])
        assert set(t["time_per_step_us"]) == {"me2", "dlog", "exact"}
        assert all(v > 0 and math.isfinite(v) for v in t["time_per_step_us"].values())
        assert t["duration_s"] > 0 and t["profile"]["sdot_max"] > 0
        # Fig 2.9: s(t) rises monotonically from 0 to 1, ṡ up to its bound
        p = t["profile"]
        assert p["s_end"] == 1.0 and p["s_monotone"]
        assert 0.999 * p["sdot_max"] <= p["sdot_peak_sampled"] <= p["sdot_max"] * (1 + 1e-9)
    rows = on_disk["horizon_sweep"]
    assert len(rows) == 2 * 2 * len(SWEEP)
    for r in rows:
        assert r["method"] in ("me2", "dlog") and r["horizon_steps"] in SWEEP
        _stats_ok(r["linear_error_mm"], ("avg", "max"))
        _stats_ok(r["angular_error_deg"], ("avg", "max"))


def test_displacements_are_the_thesis_ones(result):
    _, metrics = result
    for t in metrics["trajectories"]:
        dp, dphi = EXPECTED[t["name"]]
        assert t["displacement_m"] == pytest.approx(dp, abs=1e-9)
        assert t["rotation_rad"] == pytest.approx(dphi, abs=1e-9)
        # recomputed from the poses, with δ = log(X0⁻¹ Xf) as in §2.5.4
        X0, Xf = np.array(t["X0"]), np.array(t["Xf"])
        delta = se3_log(np.linalg.solve(X0, Xf))
        assert np.linalg.norm(Xf[:3, 3] - X0[:3, 3]) == pytest.approx(dp, abs=1e-9)
        assert np.linalg.norm(delta[3:]) == pytest.approx(dphi, abs=1e-9)


def test_start_is_the_home_tcp_pose(result):
    _, metrics = result
    X0 = PandaKinematics().ee_pose(metrics["start"]["q"]).GetAsMatrix4()
    for t in metrics["trajectories"]:
        np.testing.assert_allclose(t["X0"], X0, atol=1e-12)


def test_end_poses_are_reachable_within_joint_limits(result):
    _, metrics = result
    kin = PandaKinematics()
    for t in metrics["trajectories"]:
        q = np.array(t["q_end"])
        assert np.all(q >= FRANKA_LIMITS.q_min) and np.all(q <= FRANKA_LIMITS.q_max)
        X = kin.ee_pose(q).GetAsMatrix4()
        Xf = np.array(t["Xf"])
        assert np.linalg.norm(X[:3, 3] - Xf[:3, 3]) < 1e-5
        assert np.linalg.norm(so3_log(Xf[:3, :3].T @ X[:3, :3])) < 1e-4
        # and the middle of the geodesic, so the motion is not through an unreachable pose
        X_mid = np.array(t["X0"]) @ se3_exp(0.5 * np.array(t["delta"]))
        assert study.reachable_configuration(X_mid, kinematics=kin) is not None


def test_unreachable_pose_is_reported():
    X = np.eye(4)
    X[:3, 3] = [2.0, 0.0, 0.5]  # beyond the Panda's ≈ 0.86 m reach
    assert study.reachable_configuration(X) is None


def test_errors_are_finite_and_in_the_expected_range(result):
    _, metrics = result
    for t in metrics["trajectories"]:
        lin, ang = t["linear_error_mm"], t["angular_error_deg"]
        # Bound: within one 300 ms horizon the TCP moves at most 0.2 m/s·0.3 s = 60 mm and
        # turns at most 0.8 rad/s·0.3 s ≈ 14° (Table 4.2 limits). A linearisation of that
        # motion errs by a fraction of it; Table 2.1's worst is 12.74 mm / 0.57°. 20 mm and
        # 2° leave room for other end poses yet fail for a wrong frame, twist order or sign
        # (K = I gives ≈ 75 mm, ad with the wrong sign ≈ 130 mm here).
        assert lin["max"] < 20.0 and ang["max"] < 2.0
        # ...and ME2 is not exact: K ≠ J_R⁻¹ away from ξ = 0 (here ‖φ_0‖ ≈ π).
        assert lin["avg"] > 0.1 and ang["avg"] > 0.01
        # the product of exponentials (2.82) is the ground truth to round-off
        assert t["exact_max_error"]["linear_mm"] < 1e-6
        assert t["exact_max_error"]["angular_deg"] < 1e-6


def test_closed_form_dlog_is_not_worse_than_me2(result):
    _, metrics = result
    for t in metrics["trajectories"]:
        for kind in ("linear_error_mm", "angular_error_deg"):
            for s in ("avg", "max"):
                assert t[f"dlog_{kind}"][s] <= t[kind][s]
    rows = metrics["horizon_sweep"]
    for r in rows:
        if r["method"] != "dlog":
            continue
        (m,) = [
            x
            for x in rows
            if x["method"] == "me2"
            and x["trajectory"] == r["trajectory"]
            and x["horizon_steps"] == r["horizon_steps"]
        ]
        for kind in ("linear_error_mm", "angular_error_deg"):
            assert r[kind]["avg"] <= m[kind]["avg"]


def test_errors_grow_with_the_horizon(result):
    _, metrics = result
    rows = metrics["horizon_sweep"]
    for name in EXPECTED:
        for method in ("me2", "dlog"):
            sel = sorted(
                (r for r in rows if r["trajectory"] == name and r["method"] == method),
                key=lambda r: r["horizon_steps"],
            )
            for kind in ("linear_error_mm", "angular_error_deg"):
                avg = [r[kind]["avg"] for r in sel]
                mx = [r[kind]["max"] for r in sel]
                assert all(a < b for a, b in zip(avg, avg[1:], strict=False)), (name, method, avg)
                assert all(a <= b for a, b in zip(mx, mx[1:], strict=False)), (name, method, mx)


def test_profile_respects_its_bounds_and_limits():
    X0 = study.home_pose()
    spec = study.TRAJECTORIES[0]
    traj = propagation.geodesic_trajectory(X0, spec.from_pose(X0), dt=1e-3)
    assert traj.s[0] == 0.0 and traj.s[-1] == 1.0
    sdot = np.diff(traj.s) / traj.dt
    assert np.all(sdot >= -1e-12) and sdot.max() <= traj.sdot_max * (1 + 1e-9)
    # body twists are ṡ δ: their linear and angular norms stay within Table 4.2
    lim = propagation.COLLABORATIVE_LIMITS
    assert np.linalg.norm(traj.twists[:, :3], axis=1).max() <= lim.lin_vel * (1 + 1e-6)
    assert np.linalg.norm(traj.twists[:, 3:], axis=1).max() <= lim.ang_vel * (1 + 1e-6)
    # the trapezoid reaches its cruise speed on this 0.71 m motion
    assert sdot.max() == pytest.approx(traj.sdot_max, rel=1e-3)


def test_absolute_log_fixes_the_sign_on_the_cut_locus():
    for sign in (1.0, -1.0):
        X = np.eye(4)
        X[:3, :3] = so3_exp([sign * math.pi, 0.0, 0.0])  # a half turn, as at HOME_Q
        X[:3, 3] = [0.3, 0.1, 0.5]
        xi = propagation.absolute_log(X)
        assert xi[3] == pytest.approx(math.pi) and abs(xi[4]) < 1e-12 and abs(xi[5]) < 1e-12
        np.testing.assert_allclose(se3_exp(xi), X, atol=1e-12)


def test_study_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="horizon_steps"):
        study.run_me2_study(tmp_path, horizon_steps=0)
    with pytest.raises(ValueError, match="dt"):
        study.run_me2_study(tmp_path, dt=-1e-3)


def test_cli_runs_the_study(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["study", "me2", "--out", str(out), "--horizon-ms", "300"]) == 0
    for name in FILES:
        assert (out / name).is_file()
    printed = capsys.readouterr().out
    assert str(out.resolve()) in printed and "traj-1" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["horizon_steps"] == 300


@pytest.mark.parametrize("bad", ["0", "-5", "abc", "2.5"])
def test_cli_rejects_a_bad_horizon(tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as exc:
        main(["study", "me2", "--out", str(tmp_path), "--horizon-ms", bad])
    assert exc.value.code != 0
    assert "--horizon-ms" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()


def test_cli_rejects_an_output_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert main(["study", "me2", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert f.read_text() == ""


def test_cli_requires_a_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code != 0
    with pytest.raises(SystemExit) as exc:
        main(["study", "nope", "--out", "x"])
    assert exc.value.code != 0
    assert "nope" in capsys.readouterr().err
