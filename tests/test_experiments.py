"""The experiment layer's shared helpers (drake_lmpc.experiments)."""

import numpy as np
import pytest

from drake_lmpc import lie
from drake_lmpc.experiments.figures import figure
from drake_lmpc.experiments.metrics import judge, stats
from drake_lmpc.experiments.poses import RelativePose, pose, smootherstep


def test_judge_meets_an_aim_up_to_its_slack_and_counts_an_unmeasured_value_as_met():
    aims = {"a": 1.0, "b": 0.0, "c": 2.0}
    out = judge({"a": 1.0, "b": 1e-7, "c": None}, aims, {"b": 1e-6})
    assert out["a"] == {"value": 1.0, "aim": 1.0, "met": True}
    assert out["b"]["met"] and out["c"]["met"] and out["all_met"]
    out = judge({"a": 1.0 + 1e-9, "b": 2e-6, "c": 1.0}, aims, {"b": 1e-6})
    assert not out["a"]["met"] and not out["b"]["met"] and out["c"]["met"]
    assert out["all_met"] is False


def test_stats_scale_and_an_empty_sample():
    assert stats(np.array([1.0, 3.0]), 1e3) == {"max": 3000.0, "mean": 2000.0}
    assert stats(np.zeros(0)) == {"max": None, "mean": None}


def test_relative_pose_moves_and_turns_by_its_amounts_from_any_start():
    spec = RelativePose("t", 0.4, 0.8, (1.0, -1.0, 0.5), (0.3, 1.0, -0.2))
    X0 = pose([0.3, 0.1, 0.5], lie.so3_exp([0.2, -0.1, 0.4]))
    for start in (None, X0):
        X = spec.from_pose(start)
        S = np.eye(4) if start is None else start
        assert np.linalg.norm(X[:3, 3] - S[:3, 3]) == pytest.approx(0.4)
        angle = np.linalg.norm(lie.so3_log(S[:3, :3].T @ X[:3, :3]))
        assert angle == pytest.approx(0.8)
    assert smootherstep(-1.0) == 0.0 and smootherstep(0.5) == 0.5 and smootherstep(2.0) == 1.0


def test_the_figure_helper_gives_two_dimensional_axes_on_its_own_canvas(tmp_path):
    fig, ax = figure(1, 1, (3, 2))
    assert ax.shape == (1, 1)
    ax[0, 0].plot([0, 1], [0, 1])
    fig.savefig(tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
