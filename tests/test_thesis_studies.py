"""The studies behind Fig 3.3 (geodesic) and Figs 5.17–5.21 / Table 5.6 (smooth stopping),
computed for real and checked against the properties the thesis states."""

import json

import numpy as np
import pytest

from drake_lmpc.cli import main
from drake_lmpc.lie import se3_log
from drake_lmpc.robot import FRANKA_LIMITS
from drake_lmpc.studies import geodesic_paths as geo
from drake_lmpc.studies import smooth_stopping as stop
from drake_lmpc.workspace.viability import viable_joint_limits

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def stopping(tmp_path_factory):
    out = tmp_path_factory.mktemp("stopping")
    return out, stop.run_smooth_stopping_study(out)


@pytest.fixture(scope="module")
def geodesic(tmp_path_factory):
    out = tmp_path_factory.mktemp("geodesic")
    return out, geo.run_geodesic_study(out)


# --------------------------------------------------------------------------- smooth stopping


def test_every_stop_reaches_rest_within_its_bounds(stopping):
    out, m = stopping
    u = m["units"]["limits"]
    assert (out / "stopping.png").read_bytes()[:8] == PNG
    assert json.loads((out / "metrics.json").read_text())["cases"] == m["cases"]
    for name, c in m["cases"].items():
        assert max(abs(x) for x in c["end_state"]) < 1e-9, name
        assert c["max_abs_jerk"] <= u["j_M"] * (1 + 1e-12), name
        assert c["max_abs_acceleration"] <= u["a_M"] * (1 + 1e-12), name
        # the same time-optimal stop as ruckig's, which is computed another way
        assert c["duration"] == pytest.approx(c["ruckig"]["duration"], abs=1e-9), name
        assert c["displacement"] == pytest.approx(c["ruckig"]["displacement"], abs=1e-9), name
        assert c["integrated"]["error"] < 1e-5, name
    assert all(m["checks"].values()), m["checks"]


def test_the_reversing_stage_is_appendix_e(stopping):
    _, m = stopping
    u = m["units"]["limits"]
    a, j = u["a_M"], u["j_M"]
    for name in ("worst_case", "inevitable_violation"):
        c = m["cases"][name]
        assert c["stages"] == "R"
        # (E.6–E.7): t_R = a_k/j_M, and the speed grows by a_k²/(2 j_M) meanwhile
        assert c["phase_durations"][0] > a / j
        assert c["peak_speed"] == pytest.approx(abs(c["qd0"]) + a * a / (2 * j), rel=1e-12)
        assert c["velocity_change"] == pytest.approx(-a * a / (2 * j), rel=1e-12)
    assert m["cases"]["worst_case"]["peak_speed"] < u["v_M"]
    assert m["cases"]["inevitable_violation"]["peak_speed"] > u["v_M"]


def test_table_5_6_and_the_hold_phases(stopping, tmp_path):
    out, m = stopping
    assert {k: r["stages"] for k, r in m["table_5_6"].items()} == {
        "v0+ a0-": "D", "v0+ a0+": "R", "v0- a0-": "R", "v0- a0+": "D"}  # fmt: skip
    d = {k: c["phase_durations"][1] for k, c in m["cases"].items()}
    assert d["tap_reference"] > 0 and d["deceleration_hold"] > 0  # Figs 5.18, 5.20
    assert d["deceleration_triangular"] == 0  # Fig 5.21
    table = (out / "table.md").read_text()
    assert "| v0 + | D | R |" in table and "| v0 - | R | D |" in table


def test_the_pandas_contraction_is_the_viable_limits(stopping):
    _, m = stopping
    lim = FRANKA_LIMITS
    n = len(lim.qd_max)
    # accelerating at a_M towards +q̇_M: the viable bound is q̇_M − a_M²/(2 j_M) (5.95)
    _, _, _, qd_hi = viable_joint_limits(np.zeros(n), np.zeros(n), lim.qdd_max, lim)
    np.testing.assert_allclose(lim.qd_max - qd_hi, m["panda"]["velocity_contraction_rad_s"])
    assert all(0 < x < lim.qd_max[i] for i, x in enumerate(m["panda"]["stop_from_qd_max_rad"]))


def test_a_wrong_stop_fails_the_study_check(monkeypatch, tmp_path):
    # the checks can fail: a stop computed with the wrong jerk bound disagrees with ruckig
    real = stop.stopping_profile
    monkeypatch.setattr(stop, "stopping_profile", lambda v, a, A, J: real(v, a, A, [1.5 * J[0]]))
    m = stop.run_smooth_stopping_study(tmp_path)
    assert not m["checks"]["time_optimal_as_ruckig"]
    assert not m["checks"]["jerk_within_bound"]


def test_the_cli_says_which_check_failed_and_exits_1(monkeypatch, tmp_path, capsys):
    real = stop.stopping_profile
    monkeypatch.setattr(stop, "stopping_profile", lambda v, a, A, J: real(v, a, A, [1.5 * J[0]]))
    assert main(["study", "smooth-stopping", "--out", str(tmp_path / "cli")]) == 1
    assert "check failed: time_optimal_as_ruckig" in capsys.readouterr().out


def test_cli_runs_the_smooth_stopping_study(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["study", "smooth-stopping", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Fig 5.17" in printed and "Fig 5.21" in printed and "check failed" not in printed
    assert json.loads((out / "metrics.json").read_text())["run"]["scenario"] == (
        "study smooth-stopping"
    )


# --------------------------------------------------------------------------- geodesic


def test_the_geodesic_is_straight_in_both_lifts(geodesic):
    out, m = geodesic
    assert (out / "fig_3_3.png").read_bytes()[:8] == PNG
    assert all(m["checks"].values()), m["checks"]
    X_i, X_t = np.array(m["X_i"]), np.array(m["X_t"])
    alphas = np.linspace(0.0, 1.0, 11)
    poses = geo.paths(X_i, X_t, alphas)["geodesic"]
    delta = se3_log(np.linalg.solve(X_i, X_t))
    # ψ_t(X(α)) = (α − 1) δ (3.45) and ψ_i(X(α)) = α δ (4.47), point by point
    np.testing.assert_allclose(geo.lifted(poses, X_t), np.outer(alphas - 1, delta), atol=1e-12)
    np.testing.assert_allclose(geo.lifted(poses, X_i), np.outer(alphas, delta), atol=1e-12)


def test_the_identity_line_bends_and_turns_more(geodesic):
    _, m = geodesic
    line, g = m["paths"]["identity_line"], m["paths"]["geodesic"]
    for k, v in line.items():
        if k.startswith("max_chord"):
            assert v > 1e-2, k
    assert g["rotation_rad"] == pytest.approx(m["geodesic_length"]["rotation_rad"])
    assert line["rotation_rad"] > g["rotation_rad"]
    assert max(line["ends_error"] + g["ends_error"]) < 1e-12  # both join X_i and X_t


def test_chord_deviation_measures_a_bend():
    xi = np.zeros((3, 6))
    xi[1, 0], xi[2, 0], xi[1, 4] = 1.0, 2.0, 0.25
    np.testing.assert_allclose(geo.chord_deviation(xi), [0.0, 0.25, 0.0])
    with pytest.raises(ValueError, match="samples"):
        geo.run_geodesic_study("unused", samples=2)


def test_cli_runs_the_geodesic_study(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["study", "geodesic", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "geodesic" in printed and "identity_line" in printed
    assert (out / "fig_3_3.png").is_file()


# --------------------------------------------------------------------------- Fig 4.3


@pytest.fixture(scope="module")
def bound_step(tmp_path_factory):
    from drake_lmpc.studies.bound_step import run_bound_step_study

    out = tmp_path_factory.mktemp("bound_step")
    return out, run_bound_step_study(out)


def test_the_horizon_follows_a_stepped_velocity_bound(bound_step):
    out, m = bound_step
    assert (out / "fig_4_3.png").read_bytes()[:8] == PNG
    assert all(m["checks"].values()), m["checks"]
    assert m["failures"] == 0 and m["relaxed_horizons"] > 0
    # plans made from inside the new bound keep to it; relaxed ones never plan outwards
    assert m["planned_twist_excess_inside"] <= 1e-6
    assert m["relaxed_plans_outwards_m_s"] <= 1e-9
    # the approach: full deceleration, then the first interval's time constant
    assert m["time_to_within_5_percent_of_the_new_bound_s"] == pytest.approx(
        m["model_time_s"], rel=0.25)
    c = m["covered_per_horizon_m"]
    assert c["low_bound"] < 0.5 * c["before"]


def test_the_bound_step_study_refuses_bad_arguments(tmp_path):
    from drake_lmpc.studies.bound_step import run_bound_step_study

    with pytest.raises(ValueError, match="v_low"):
        run_bound_step_study(tmp_path, v_low=0.5)
    with pytest.raises(ValueError, match="t_down"):
        run_bound_step_study(tmp_path, t_down=2.0, t_up=1.0)


# --------------------------------------------------------------------------- Figs 5.3–5.4


def test_capacity_polytopes_are_the_library_sets_drawn(tmp_path):
    from drake_lmpc.studies import capacity_polytopes as cap

    m = cap.run_capacity_polytopes_study(tmp_path)
    for name in ("fig_5_3.png", "fig_5_4.png", "fig_5_22.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG
    f22 = m["fig_5_22"]  # the viable sets (5.95) inside the plain ones, and smaller
    for kind in ("twist", "reachable"):
        assert f22[f"{kind}_viable"]["inside_plain"] <= 1e-9
        assert f22[f"{kind}_viable"]["volume"] < f22[f"{kind}_plain"]["volume"]
    assert all(m["checks"].values()), m["checks"]
    for name, c in m["configurations"].items():
        for part in ("twist_translation", "twist_rotation", "reachable_translation",
                     "reachable_rotation"):  # fmt: skip
            s = c[part]
            assert s["volume"] > 0 and s["volume"] == pytest.approx(s["hrep_volume"], rel=1e-6)
            assert s["max_vertex_violation"] <= 1e-9 and s["every_facet_touched"], (name, part)
    home, near = (m["configurations"][n]["reachable_translation"] for n in ("home", "near_limits"))
    assert near["nearest_facet"] < 0.2 * home["nearest_facet"]


def test_a_polytope_of_a_known_box_has_its_volume():
    from drake_lmpc.studies.capacity_polytopes import polytope

    # the image of [-1, 1]³ under diag(1, 2, 3): a box of volume 8 · 6, facets 1, 2, 3 away
    s = polytope(np.diag([1.0, 2.0, 3.0]), -np.ones(3), np.ones(3))
    assert s["volume"] == pytest.approx(48.0) and s["hrep_volume"] == pytest.approx(48.0)
    assert s["nearest_facet"] == pytest.approx(1.0) and s["thinnest_width"] == pytest.approx(2.0)
    assert s["facets"] == 6


# --------------------------------------------------------------------------- §5.5 validation


def test_the_viable_sets_keep_a_motion_into_a_bound_stoppable(tmp_path):
    """The same motion into joint 2's bound: with the plain sets the joint reaches states
    from which no stop within (5.3) fits before the bound, and the MPC fails; with the
    viable sets of (5.95) every state stays stoppable and the joint arrives slower."""
    from drake_lmpc.studies.viable_sets import run_viable_sets_study

    m = run_viable_sets_study(tmp_path)
    assert (tmp_path / "viable_sets.png").read_bytes()[:8] == PNG
    assert all(m["checks"].values()), m["checks"]
    plain, viable = m["runs"]["plain"], m["runs"]["viable"]
    assert plain["closest_joint"] == viable["closest_joint"] == 2
    assert plain["worst_viability_slack_rad"] < -1e-3 and plain["time_not_viable_s"] > 0.05
    assert viable["worst_viability_slack_rad"] >= -1e-6 and viable["time_not_viable_s"] == 0.0
    assert viable["speed_within_1mm_rad_s"] < 0.5 * plain["speed_within_1mm_rad_s"]
    assert plain["mpc_failures"] > 0 == viable["mpc_failures"]


def test_viability_margin_is_the_stop_against_the_distance_left():
    from drake_lmpc.robot import FRANKA_LIMITS as L
    from drake_lmpc.studies.viable_sets import viability_margin
    from drake_lmpc.workspace.viable import stop_distance

    t = np.array([0.0, 1e-3, 2e-3])
    q = np.tile(np.zeros(7), (3, 1))
    q[:, 0] = L.q_max[0] - 0.01  # joint 1 10 mrad from its upper bound
    qd = np.zeros((3, 7))
    qd[:, 0] = 0.5  # at a constant speed: q̈ = 0
    left, slack = viability_margin(t, q, qd)
    assert left[0, 0] == pytest.approx(0.01)
    need = 0.01 - slack[0, 0]
    # the stop from (0.5, 0) needs less than the worst case, accelerating at a_M
    assert 0.5**2 / (2 * L.qdd_max[0]) < need < stop_distance(0.5, L.qdd_max[0], L.qddd_max[0])
