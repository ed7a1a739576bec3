"""The geodesic and a straight line in the tangent space, seen through the two lifts
(thesis §3.3, Fig 3.3).

Between an initial pose X_i (:data:`X_INITIAL`, 1.5 rad from the base frame's
orientation) and a target X_t 0.71 m and 0.94 rad from it (the displacement of traj-1 of
the ME2 study), two paths, α ∈ [0, 1]:

- the geodesic X(α) = X_i exp(α δ), δ = log(X_i⁻¹ X_t) (3.44: red in Fig 3.3);
- the straight line in the tangent space at the identity, X(α) = exp((1 − α) ξ_i + α ξ_t)
  with ξ = log(X) (Fig 3.3's yellow path).

A lift ψ maps each path into a tangent space, where a linear MPC plans: the ch. 3 lift at
the target ψ_t(X) = log(X_t⁻¹ X) (3.45) and the ch. 4 lift at the current pose
ψ_i(X) = log(X_i⁻¹ X) (4.47). Both are left-invariant, so the geodesic is a straight
segment through both images (ψ_t(X(α)) = (α − 1) δ, ψ_i(X(α)) = α δ): a plan that is a
straight line in either lift (what a linear MPC heading for the target produces without
constraints) retracts onto the geodesic, the shortest rotation and translation. The
identity's straight line is not straight in either: its distance from the chord is the
measure here, with the rotation it travels (the geodesic's is the least; its translation
is a screw's, not the straight segment). X_i is not the Panda's home TCP pose:
its hand is a half turn from the base frame, on the log's cut locus (‖φ‖ = π), where the
identity's straight line swings the hand through several radians and its lifted image
jumps between branches of the log.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from drake_lmpc.experiments.poses import pose
from drake_lmpc.lie import se3_exp, se3_log, so3_exp

__all__ = ["X_INITIAL", "chord_deviation", "lifted", "path_length", "paths",
           "run_geodesic_study"]  # fmt: skip

# X_i: in front of the Panda's base, turned 1.5 rad about a horizontal axis; along both
# paths ‖log R‖ stays below 2 rad, away from the cut locus
X_INITIAL = pose((0.45, -0.2, 0.4), so3_exp(1.5 * np.array([0.6, -0.8, 0.0])))


def paths(X_i, X_t, alphas) -> dict:
    """``{"geodesic": poses, "identity_line": poses}``, each (n, 4, 4), at ``alphas``."""
    from drake_lmpc.studies.me2_propagation import absolute_log

    delta = se3_log(np.linalg.solve(X_i, X_t))
    xi_i, xi_t = absolute_log(X_i), absolute_log(X_t)
    return {
        "geodesic": np.array([X_i @ se3_exp(a * delta) for a in alphas]),
        "identity_line": np.array([se3_exp((1 - a) * xi_i + a * xi_t) for a in alphas]),
    }


def lifted(poses, X_l) -> np.ndarray:
    """ψ(X) = log(X_l⁻¹ X) of every pose: (n, 6), [linear; angular]."""
    inv = np.linalg.inv(X_l)
    return np.array([se3_log(inv @ X) for X in poses])


def chord_deviation(xi) -> np.ndarray:
    """The distance of each point of ``xi`` (n, 6) from the segment between its ends."""
    a, b = xi[0], xi[-1]
    d = b - a
    s = np.clip((xi - a) @ d / max(d @ d, 1e-300), 0.0, 1.0)
    return np.linalg.norm(xi - (a + s[:, None] * d), axis=1)


def path_length(poses) -> tuple[float, float]:
    """Translation (m) and rotation (rad) travelled along ``poses``."""
    steps = np.array([se3_log(np.linalg.solve(poses[k], poses[k + 1]))
                      for k in range(len(poses) - 1)])  # fmt: skip
    trans = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum()
    return float(trans), float(np.linalg.norm(steps[:, 3:], axis=1).sum())


def run_geodesic_study(out_dir, samples: int = 201) -> dict:
    """Write ``metrics.json`` and ``fig_3_3.png`` to ``out_dir``; return the metrics."""
    from drake_lmpc.studies.geodesic_paths_figures import plot_fig_3_3
    from drake_lmpc.studies.me2 import TRAJECTORIES

    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 3:
        raise ValueError(f"samples must be an integer >= 3, got {samples!r}")
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    X_i = X_INITIAL
    spec = TRAJECTORIES[0]
    X_t = spec.from_pose(X_i)
    alphas = np.linspace(0.0, 1.0, samples)
    found = paths(X_i, X_t, alphas)
    delta = se3_log(np.linalg.solve(X_i, X_t))
    lifts = {"target (ch. 3, 3.45)": X_t, "current pose (ch. 4, 4.47)": X_i}
    images, entries = {}, {}
    for name, poses in found.items():
        trans, rot = path_length(poses)
        ends = [float(np.abs(poses[0] - X_i).max()), float(np.abs(poses[-1] - X_t).max())]
        e = {"translation_m": trans, "rotation_rad": rot, "ends_error": ends}
        for lift, X_l in lifts.items():
            xi = lifted(poses, X_l)
            images[(name, lift)] = xi
            dev = chord_deviation(xi)
            e[f"max_chord_deviation, lift at the {lift}"] = float(dev.max())
        entries[name] = e
    g = entries["geodesic"]
    metrics = {
        "study": "geodesic",
        "thesis": "section 3.3, Fig 3.3",
        "trajectory": spec.name,
        "X_i": X_i.tolist(),
        "X_t": X_t.tolist(),
        "delta": delta.tolist(),
        "samples": samples,
        "paths": entries,
        "geodesic_length": {"translation_m": float(np.linalg.norm(delta[:3])),
                            "rotation_rad": float(np.linalg.norm(delta[3:]))},  # fmt: skip
        "checks": {
            "geodesic_straight_in_both_lifts": max(
                v for k, v in g.items() if k.startswith("max_chord")
            ) < 1e-9,
            "identity_line_bends_in_both_lifts": min(
                v for k, v in entries["identity_line"].items() if k.startswith("max_chord")
            ) > 1e-3,
            "geodesic_rotation_is_the_shortest": g["rotation_rad"]
            <= entries["identity_line"]["rotation_rad"],
        },
    }
    plot_fig_3_3(out / "fig_3_3.png", alphas, found, images, lifts)
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
