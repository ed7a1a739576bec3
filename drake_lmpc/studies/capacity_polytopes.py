"""The twist capacity and the reachable set drawn at two configurations (thesis §5.2,
Figs 5.3 and 5.4), and built from the viable joint sets (§5.5, Fig 5.22).

- Fig 5.3: the translational velocity polytope P_{ṗ|q̇} = {J_l q̇ : q̇ ∈ Q̇} (5.8), times
  Δt = 0.15 s (the space the end effector would sweep at a constant twist over Δt), and
  beside it the rotational one {J_a q̇} (rad), at the home configuration and at an
  arbitrary one (:data:`CONFIGURATIONS`);
- Fig 5.4: the linearised reachable set P_{p|Q} = {J_l Δq : q + Δq ∈ Q} (5.21) with J
  scaled by 0.15, and its rotational part, at home (symmetric, neutral) and near the
  joint limits (joints 4 and 6 0.05 rad from a bound), where the hand can hardly move in
  the directions those joints would take it past their bounds.

- Fig 5.22: at the configuration near the limits, moving towards joint 4's bound at
  :data:`QD_TOWARDS` (1 rad/s), the same two sets built from the plain joint sets and
  from the viable ones of (5.95) (:mod:`drake_lmpc.workspace.viable`): the viable sets
  lie inside the plain ones and give up the motions the joint could not stop from.

Each set is the library's own (:func:`~drake_lmpc.workspace.capacity.capacity_polyhedron`,
what the MPC is given), drawn from its vertices (the zonotope's corners,
:func:`~drake_lmpc.workspace.polytopes.zonotope_vertices`) in the world frame around the
end effector; the metrics check that the two descriptions are one set (every vertex
inside the H-representation, every facet touched by a vertex, the same volume as the
hull of the facets' intersection) and give volumes, extents, the thinnest width and the
distance to the nearest facet (how far the hand can move in its most restricted
direction).
``drake-lmpc run interactive`` draws the same sets live in Meshcat as the arm moves.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection

from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaDynamics
from drake_lmpc.workspace.capacity import capacity_polyhedron
from drake_lmpc.workspace.polytopes import zonotope_vertices
from drake_lmpc.workspace.reachable import reachable_interval

__all__ = ["CONFIGURATIONS", "DT", "polytope", "run_capacity_polytopes_study"]

DT = 0.15  # s: the thesis's scale of both figures

_NEAR = np.array(HOME_Q, dtype=float)
_NEAR[3] = FRANKA_LIMITS.q_min[3] + 0.05
_NEAR[5] = FRANKA_LIMITS.q_max[5] - 0.05
CONFIGURATIONS = {
    "home": np.array(HOME_Q, dtype=float),
    "arbitrary": np.array([0.6, -0.2, 0.4, -2.0, 0.3, 2.1, 0.2]),
    "near_limits": _NEAR,
}
QD_TOWARDS = np.array([0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0])  # rad/s: joint 4 to its bound
FIGURES = {"fig_5_3": ("twist", ("home", "arbitrary")),
           "fig_5_4": ("reachable", ("home", "near_limits"))}  # fmt: skip


def polytope(J_part: np.ndarray, lo, hi) -> dict:
    """The set {J_part x : lo ≤ x ≤ hi} in 3-D: its vertices, hull and the library's
    H-representation, with the checks that they describe one set."""
    V = zonotope_vertices(J_part, lo, hi)
    P = capacity_polyhedron(J_part, lo, hi)
    hull = ConvexHull(V)
    slack = P.C @ V.T - P.d[:, None]  # ≤ 0 inside, 0 on a facet
    scale = float(np.abs(V).max())
    meet = HalfspaceIntersection(np.hstack((P.C, -P.d[:, None])), np.zeros(3))
    normals = hull.equations[:, :3]
    widths = (V @ normals.T).max(axis=0) - (V @ normals.T).min(axis=0)
    return {
        "vertices": V,
        "simplices": hull.simplices,
        "C": P.C,
        "d": P.d,
        "volume": float(hull.volume),
        "facets": int(P.C.shape[0]),
        "max_vertex_violation": float(slack.max() / scale),
        "every_facet_touched": bool((slack.max(axis=1) > -1e-9 * scale).all()),
        "hrep_volume": float(ConvexHull(meet.intersections).volume),
        "thinnest_width": float(widths.min()),
        # how far the end effector can go in its most restricted direction: the nearest
        # facet from the origin (the current pose; rows are unit normals)
        "nearest_facet": float(P.d.min()),
        "extent": [V.min(axis=0).tolist(), V.max(axis=0).tolist()],
    }


def _record(s: dict) -> dict:
    return {k: v for k, v in s.items() if k not in ("vertices", "simplices", "C", "d")}


def _sets(q: np.ndarray, dyn: PandaDynamics) -> dict:
    X, J = dyn.ee_pose_and_jacobian(q)
    lim = FRANKA_LIMITS
    lo, hi = reachable_interval(q, lim.q_min, lim.q_max)
    out = {"X": X}
    for kind, (a, b, scale) in {"twist": (-lim.qd_max, lim.qd_max, DT),
                                "reachable": (lo, hi, DT)}.items():  # fmt: skip
        for part, rows in (("translation", slice(0, 3)), ("rotation", slice(3, 6))):
            out[(kind, part)] = polytope(scale * J[rows], a, b)
    return out


def _viable_sets(q: np.ndarray, qd: np.ndarray, dyn: PandaDynamics) -> dict:
    """The translation parts of the twist capacity × Δt and of the reachable set, from the
    plain joint sets and from the viable ones (5.95), at (q, q̇)."""
    from drake_lmpc.workspace.viable import viable_range, viable_velocity_box

    X, J = dyn.ee_pose_and_jacobian(q)
    lim = FRANKA_LIMITS
    v_lo, v_hi = viable_velocity_box(q, lim)
    q_lo, q_hi = viable_range(qd, lim.q_min, lim.q_max, lim)
    Jl = DT * J[:3]
    out = {"X": X,
           ("twist", "plain"): polytope(Jl, -lim.qd_max, lim.qd_max),
           ("twist", "viable"): polytope(Jl, v_lo, v_hi),
           ("reachable", "plain"): polytope(Jl, *reachable_interval(q, lim.q_min, lim.q_max)),
           ("reachable", "viable"): polytope(Jl, *reachable_interval(q, q_lo, q_hi))}  # fmt: skip
    for kind in ("twist", "reachable"):
        plain, viable = out[(kind, "plain")], out[(kind, "viable")]
        C, d = plain["C"], plain["d"]
        viable["inside_plain"] = float((viable["vertices"] @ C.T - d).max())
    return out


def run_capacity_polytopes_study(out_dir) -> dict:
    """Write ``metrics.json``, ``fig_5_3.png``, ``fig_5_4.png`` and ``fig_5_22.png`` to
    ``out_dir``; return the metrics."""
    from drake_lmpc.studies.capacity_polytopes_figures import plot_sets, plot_viable

    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dyn = PandaDynamics()
    sets = {name: _sets(q, dyn) for name, q in CONFIGURATIONS.items()}
    metrics = {"study": "capacity-polytopes", "thesis": "section 5.2, Figs 5.3-5.4",
               "scale_s": DT, "configurations": {}}  # fmt: skip
    for name, q in CONFIGURATIONS.items():
        entry = {"q": q.tolist(), "ee_position": sets[name]["X"][:3, 3].tolist()}
        for (kind, part), s in ((k, v) for k, v in sets[name].items() if k != "X"):
            entry[f"{kind}_{part}"] = _record(s)
        metrics["configurations"][name] = entry
    viable = _viable_sets(CONFIGURATIONS["near_limits"], QD_TOWARDS, dyn)
    metrics["fig_5_22"] = {"configuration": "near_limits", "qd": QD_TOWARDS.tolist(),
                           **{f"{kind}_{how}": _record(viable[(kind, how)])
                              for kind in ("twist", "reachable")
                              for how in ("plain", "viable")}}  # fmt: skip
    every = [s for c in (*sets.values(), viable) for k, s in c.items() if k != "X"]
    f22 = metrics["fig_5_22"]
    home, near = (metrics["configurations"][n]["reachable_translation"]
                  for n in ("home", "near_limits"))  # fmt: skip
    metrics["checks"] = {
        "vertices_inside_the_hrep": max(s["max_vertex_violation"] for s in every) <= 1e-9,
        "every_facet_touched": all(s["every_facet_touched"] for s in every),
        "one_set_two_descriptions": all(abs(s["hrep_volume"] - s["volume"]) <= 1e-9 + 1e-6
                                        * s["volume"] for s in every),  # fmt: skip
        "reach_collapses_near_the_limits": near["nearest_facet"] < 0.2 * home["nearest_facet"],
        "viable_sets_inside_the_plain": max(f22["twist_viable"]["inside_plain"],
                                            f22["reachable_viable"]["inside_plain"]) <= 1e-9,
        "viable_sets_give_something_up": all(
            f22[f"{k}_viable"]["volume"] < (1 - 1e-3) * f22[f"{k}_plain"]["volume"]
            for k in ("twist", "reachable")),  # fmt: skip
    }
    for fig, (kind, names) in FIGURES.items():
        plot_sets(out / f"{fig}.png", fig, kind, {n: sets[n] for n in names})
    plot_viable(out / "fig_5_22.png", viable)
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
