"""Position MPC under zonotope and polyhedral constraints (thesis §5.3.5, Figs 5.5–5.7).

The acceleration-based position MPC (5.38–5.41) computes one horizon of h = 100 steps of
T = 40 ms (hT = 4 s) towards a fixed target outside the position constraints, with the
input weight γ = 5T²/2, the terminal weight P_T = diag(100·I₃, 100T·I₃) of (5.57) and the
stage weights P = I of (4.30) on position and velocity. Three scenarios, as in the thesis:

1. Fig 5.5 — zonotope constraints, zero initial state;
2. Fig 5.6 — zonotope constraints, initial velocity ṗ0 = (2, 1.3, 1) m/s;
3. Fig 5.7 — a polyhedral velocity set, the same initial velocity.

"Zonotope constraints" are the interval sets of (5.35), written as (5.37): boxes on
position (the safety zone 5.42), velocity and acceleration (5.43–5.45). The thesis does
not print their values; ours (:data:`POSITION_BOUND`, :data:`VELOCITY_BOUND`,
:data:`ACCELERATION_BOUND`) are chosen from what the text says the figures show:

- ṗ0 = (2, 1.3, 1) must be admissible. The constraints apply at steps 1…h (step 0 is the
  measured state), so ṗ0 may lie outside the velocity set only by T·p̈_max; we keep it
  inside: ±2.5 m/s. With ±1 m/s and ±1 m/s² (a natural guess) scenario 2 is infeasible:
  after one step ṗ_x ≥ 2 − 0.04.
- The motion must be able to stop inside the position box from ṗ0: the x stopping
  distance ṗ0ₓ²/(2 p̈_max) = 0.8 m at ±2.5 m/s² is well inside ±3 m.
- Fig 5.5 "resembles a trapezoidal acceleration profile" and uses the capacities: from
  rest to the ±3 m face the velocity reaches its bound (3 m > ṗ_max²/p̈_max = 2.5 m) and
  the motion fills most of the 4 s horizon.

The target :data:`TARGET` lies outside the position box beyond one corner, so the closest
feasible point is that corner; the thesis expects the horizon to end there at rest. (With
a target component inside the box, the P = I velocity weight at every stage makes that
component converge like exp(−t/1 s), so after 4 s it is still ≈ 1 % short of it.)

The polyhedral velocity set of scenario 3 stands for a capacity polytope (5.54):
:func:`velocity_polytope` draws seeded random facets, moves each outwards until ṗ0 is
inside with a margin, and intersects the result with the velocity box (5.48).

Solved with DAQP (dense dual active set): 300 variables, 1 800+ rows, one QP each.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_lmpc.mpc import (
    ConstraintSet,
    MpcConfig,
    MpcWeights,
    Polyhedron,
    PositionHorizon,
    PositionMPC,
    SolverSettings,
)

__all__ = [
    "ACCELERATION_BOUND",
    "HORIZON_STEPS",
    "INITIAL_VELOCITY",
    "POSITION_BOUND",
    "STEP_DURATION",
    "TARGET",
    "VELOCITY_BOUND",
    "Scenario",
    "constraint_excess",
    "nearest_point_in_box",
    "polytope_faces",
    "position_mpc_config",
    "run_position_polytopes",
    "scenarios",
    "solve_scenario",
    "thesis_weights",
    "velocity_polytope",
]

HORIZON_STEPS = 100
STEP_DURATION = 0.04  # s; hT = 4 s
POSITION_BOUND = 3.0  # m, ±, every axis
VELOCITY_BOUND = 2.5  # m/s
ACCELERATION_BOUND = 2.5  # m/s²
TARGET = (4.5, 4.0, 3.6)  # m, beyond the (3, 3, 3) corner
INITIAL_VELOCITY = (2.0, 1.3, 1.0)  # m/s, §5.3.5 simulation 2
POLYTOPE_SEED = 3
POLYTOPE_FACETS = 10
SATURATION_TOL = 1e-6  # relative: a component within this of its bound is saturated


def thesis_weights(step_duration: float = STEP_DURATION) -> MpcWeights:
    """P = I at steps 1…h−1 (4.30), P_T = diag(100·I, 100T·I) (5.57), γ = 5T²/2."""
    T = float(step_duration)
    return MpcWeights(
        pose=1.0,
        twist=1.0,
        terminal_pose=100.0,
        terminal_twist=100.0 * T,
        input=5.0 * T * T / 2,
        stage_cost="knots",
    )


def position_mpc_config(
    horizon_steps: int = HORIZON_STEPS,
    step_duration: float = STEP_DURATION,
    solver: SolverSettings | None = None,
) -> MpcConfig:
    """The §5.3.5 configuration on the thesis's uniform grid; no configuration boxes, so
    every constraint comes from the scenario's :class:`ConstraintSet`."""
    return MpcConfig(
        horizon_steps=horizon_steps,
        step_duration=step_duration,
        first_step_fraction=1.0,
        v_max=None,
        a_max=None,
        j_max=None,
        weights=thesis_weights(step_duration),
        solver=solver if solver is not None else SolverSettings(solver="daqp"),
    )


def velocity_polytope(
    seed: int = POLYTOPE_SEED,
    facets: int = POLYTOPE_FACETS,
    contains=INITIAL_VELOCITY,
    bound: float = VELOCITY_BOUND,
    margin: float = 0.25,
) -> Polyhedron:
    """A fixed random-looking convex velocity set (5.54) that contains ``contains``.

    ``facets`` seeded random unit normals with offsets drawn in [1.2, 2.2] m/s, each
    pushed out to ``n·contains + margin`` where it would cut ``contains`` off; intersected
    with the box ±``bound`` (5.48), which also keeps it bounded. The origin is inside, so
    the motion can come to rest.
    """
    rng = np.random.default_rng(seed)
    C = rng.normal(size=(facets, 3))
    C /= np.linalg.norm(C, axis=1, keepdims=True)
    d = rng.uniform(1.2, 2.2, size=facets)
    d = np.maximum(d, C @ np.asarray(contains, dtype=float) + margin)
    return Polyhedron(C, d).intersect(Polyhedron.symmetric_box([bound] * 3))


def polytope_faces(P: Polyhedron, tol: float = 1e-9) -> tuple[np.ndarray, list[np.ndarray]]:
    """Vertices of a bounded 3-D polytope and, per facet, its vertices in boundary order.

    Vertex enumeration by intersecting every triple of facet planes and keeping the
    points that satisfy all facets (m ≤ 20 here, so C(m, 3) small solves).
    """
    if P.dim != 3:
        raise ValueError(f"polytope_faces needs a 3-D polytope, got {P.dim}-D")
    C, d = P.C, P.d
    verts: list[np.ndarray] = []
    for i, j, k in itertools.combinations(range(P.num_facets), 3):
        M = C[[i, j, k]]
        if abs(np.linalg.det(M)) < 1e-10:
            continue
        v = np.linalg.solve(M, d[[i, j, k]])
        if np.all(C @ v <= d + 1e-7 * np.maximum(1.0, np.abs(d))):
            if not any(np.linalg.norm(v - u) < 1e-7 for u in verts):
                verts.append(v)
    V = np.array(verts)
    faces = []
    for i in range(P.num_facets):
        on = np.flatnonzero(np.abs(V @ C[i] - d[i]) < 1e-7 * max(1.0, abs(d[i])) + tol)
        if on.size < 3:
            continue
        # order around the facet centroid in the facet plane
        c = V[on].mean(axis=0)
        e1 = V[on[0]] - c
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(C[i], e1)
        ang = np.arctan2((V[on] - c) @ e2, (V[on] - c) @ e1)
        faces.append(on[np.argsort(ang)])
    return V, faces


def nearest_point_in_box(lower, upper, p) -> np.ndarray:
    """The point of the box [lower, upper] closest to ``p`` (component-wise clip)."""
    return np.clip(np.asarray(p, dtype=float), lower, upper)


@dataclass(frozen=True)
class Scenario:
    name: str
    figure: str
    description: str
    p0: np.ndarray
    v0: np.ndarray
    target: np.ndarray
    constraints: ConstraintSet
    velocity_set: str  # "box" or "polytope"


def scenarios(seed: int = POLYTOPE_SEED) -> tuple[Scenario, ...]:
    """The three §5.3.5 simulations with this module's bounds."""
    pos = Polyhedron.symmetric_box([POSITION_BOUND] * 3)
    vel = Polyhedron.symmetric_box([VELOCITY_BOUND] * 3)
    acc = Polyhedron.symmetric_box([ACCELERATION_BOUND] * 3)
    zero, v0 = np.zeros(3), np.array(INITIAL_VELOCITY, dtype=float)
    target = np.array(TARGET, dtype=float)
    return (
        Scenario(
            "zonotope-rest",
            "5.5",
            "zonotope constraints, zero initial conditions",
            zero,
            zero,
            target,
            ConstraintSet(position=pos, velocity=vel, acceleration=acc),
            "box",
        ),
        Scenario(
            "zonotope-moving",
            "5.6",
            "zonotope constraints, initial velocity (2, 1.3, 1) m/s",
            zero,
            v0,
            target,
            ConstraintSet(position=pos, velocity=vel, acceleration=acc),
            "box",
        ),
        Scenario(
            "polyhedral-moving",
            "5.7",
            "polyhedral velocity constraints, initial velocity (2, 1.3, 1) m/s",
            zero,
            v0,
            target,
            ConstraintSet(position=pos, velocity=velocity_polytope(seed), acceleration=acc),
            "polytope",
        ),
    )


def constraint_excess(P: Polyhedron, Y) -> float:
    """``max_k max(C y_k − d)`` over the rows of ``Y``: ≤ 0 means every y_k is in P."""
    Y = np.atleast_2d(np.asarray(Y, dtype=float))
    return float(np.max(Y @ P.C.T - P.d))


def _active_fraction(P: Polyhedron, Y) -> float:
    """Fraction of rows of ``Y`` lying on at least one facet of ``P``."""
    slack = P.d - np.atleast_2d(Y) @ P.C.T
    return float(np.mean((slack <= SATURATION_TOL * np.maximum(1.0, np.abs(P.d))).any(axis=1)))


def solve_scenario(
    scenario: Scenario, config: MpcConfig | None = None
) -> tuple[PositionHorizon, dict]:
    """One horizon for ``scenario``; returns it and its metrics."""
    cfg = config if config is not None else position_mpc_config()
    mpc = PositionMPC(cfg)
    started = time.perf_counter()
    hz = mpc.solve(scenario.p0, scenario.v0, scenario.target, constraints=scenario.constraints)
    wall = time.perf_counter() - started
    cs = scenario.constraints
    nearest = nearest_point_in_box(-POSITION_BOUND, POSITION_BOUND, scenario.target)
    m = {
        "name": scenario.name,
        "figure": scenario.figure,
        "description": scenario.description,
        "status": hz.status,
        "solver": hz.solver,
        "qp_time_ms": 1e3 * hz.solve_time,
        "solve_call_ms": 1e3 * wall,
        "initial_position": scenario.p0.tolist(),
        "initial_velocity": scenario.v0.tolist(),
        "target": scenario.target.tolist(),
        "nearest_feasible_point": nearest.tolist(),
        "velocity_set": scenario.velocity_set,
        "velocity_set_facets": cs.velocity.num_facets,
    }
    if not hz.ok:
        return hz, m
    U = hz.accelerations[:-1]  # u_0 … u_{h−1}
    dist = np.linalg.norm(hz.positions - nearest, axis=1)
    outside = np.flatnonzero(dist > 1e-3)
    a_bound = ACCELERATION_BOUND
    m |= {
        "final_position": hz.positions[-1].tolist(),
        "final_velocity": hz.velocities[-1].tolist(),
        "distance_to_nearest_point_m": float(dist[-1]),
        "time_within_1mm_of_nearest_point_s": (
            None
            if outside.size and outside[-1] == len(dist) - 1
            else float(hz.times[outside[-1] + 1])
            if outside.size
            else 0.0
        ),
        # steps 1…h for the state (step 0 is measured), 0…h−1 for the input
        "max_excess": {
            "position_m": constraint_excess(cs.position, hz.positions[1:]),
            "velocity_m_s": constraint_excess(cs.velocity, hz.velocities[1:]),
            "acceleration_m_s2": constraint_excess(cs.acceleration, U),
        },
        "acceleration_saturated_fraction": float(
            np.mean((np.abs(U) >= a_bound * (1.0 - SATURATION_TOL)).any(axis=1))
        ),
        "velocity_on_boundary_fraction": _active_fraction(cs.velocity, hz.velocities[1:]),
        "peak_speed_m_s": float(np.linalg.norm(hz.velocities, axis=1).max()),
        "peak_velocity_m_s": np.abs(hz.velocities).max(axis=0).tolist(),
        "peak_acceleration_m_s2": np.abs(U).max(axis=0).tolist(),
    }
    m["acceleration_saturates"] = m["acceleration_saturated_fraction"] > 0.0
    return hz, m


def run_position_polytopes(
    out_dir, *, seed: int = POLYTOPE_SEED, solver: SolverSettings | None = None
) -> dict:
    """Solve the three scenarios; write ``metrics.json`` and ``fig_5_5.png`` …
    ``fig_5_7.png``; return the metrics."""
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = position_mpc_config(solver=solver)
    entries = []
    for sc in scenarios(seed):
        hz, m = solve_scenario(sc, cfg)
        entries.append(m)
        if hz.ok:
            _plot_scenario(out / f"fig_{sc.figure.replace('.', '_')}.png", sc, hz, m)
    w = cfg.weights
    metrics = {
        "study": "position-mpc-polytopes",
        "thesis": "Figs 5.5-5.7 (section 5.3.5)",
        "horizon_steps": cfg.horizon_steps,
        "step_duration_s": cfg.step_duration,
        "horizon_duration_s": cfg.horizon_duration,
        "weights": {
            "stage_position": float(w.pose[0]),
            "stage_velocity": float(w.twist[0]),
            "terminal_position": float(w.terminal_pose[0]),
            "terminal_velocity": float(w.terminal_twist[0]),
            "input_gamma": float(w.input[0]),
        },
        "bounds": {
            "position_m": POSITION_BOUND,
            "velocity_m_s": VELOCITY_BOUND,
            "acceleration_m_s2": ACCELERATION_BOUND,
        },
        "polytope_seed": seed,
        "solver": cfg.solver.solver,
        "scenarios": entries,
    }
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


# --------------------------------------------------------------------------- figures


def _box_edges(b: float):
    corners = np.array(list(itertools.product((-b, b), repeat=3)))
    for i, j in itertools.combinations(range(8), 2):
        if np.count_nonzero(corners[i] != corners[j]) == 1:
            yield corners[[i, j]]


def _plot_scenario(path: Path, sc: Scenario, hz: PositionHorizon, m: dict) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from drake_lmpc.experiments.figures import canvas

    fig = canvas((13, 10))
    ax_p = fig.add_subplot(2, 2, 1, projection="3d")
    ax_v = fig.add_subplot(2, 2, 2, projection="3d")
    ax_vt = fig.add_subplot(2, 2, 3)
    ax_at = fig.add_subplot(2, 2, 4)

    for e in _box_edges(POSITION_BOUND):
        ax_p.plot(*e.T, color="0.5", lw=0.8)
    ax_p.plot(*hz.positions.T, color="C0", lw=2, label="planned position")
    ax_p.scatter(*hz.positions[0], color="C2", s=30, label="start")
    ax_p.scatter(*sc.target, color="C3", marker="x", s=50, label="target (outside)")
    ax_p.scatter(*m["nearest_feasible_point"], color="k", s=20, label="closest feasible point")
    ax_p.set_title("position path and position box", fontsize=10)
    ax_p.legend(fontsize=7, loc="upper left")

    P = sc.constraints.velocity
    V, faces = polytope_faces(P)
    ax_v.add_collection3d(
        Poly3DCollection(
            [V[f] for f in faces], facecolor="C1", edgecolor="C1", alpha=0.12, linewidths=0.6
        )
    )
    ax_v.plot(*hz.velocities.T, color="C0", lw=2, label="planned velocity")
    ax_v.scatter(*hz.velocities[0], color="C2", s=30, label="initial velocity")
    lim = 1.1 * np.abs(V).max()
    ax_v.set(xlim=(-lim, lim), ylim=(-lim, lim), zlim=(-lim, lim))
    kind = "polytope" if sc.velocity_set == "polytope" else "box"
    ax_v.set_title(f"velocity path and velocity {kind}", fontsize=10)
    ax_v.legend(fontsize=7, loc="upper left")
    for ax, unit in ((ax_p, "m"), (ax_v, "m/s")):
        ax.set_xlabel(f"x [{unit}]")
        ax.set_ylabel(f"y [{unit}]")
        ax.set_zlabel(f"z [{unit}]")

    t = hz.times
    for i, c in enumerate("xyz"):
        ax_vt.plot(t, hz.velocities[:, i], color=f"C{i}", label=f"ṗ_{c}")
        ax_at.step(t[:-1], hz.accelerations[:-1, i], where="post", color=f"C{i}", label=f"p̈_{c}")
    for ax, b in ((ax_vt, VELOCITY_BOUND), (ax_at, ACCELERATION_BOUND)):
        for s in (-1, 1):
            ax.axhline(s * b, color="0.5", lw=0.7, ls=":")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_xlabel("time [s]")
    ax_vt.set_ylabel("velocity [m/s]")
    ax_at.set_ylabel("acceleration [m/s²]")
    ax_at.set_title(
        f"acceleration saturated at {100 * m['acceleration_saturated_fraction']:.0f} % of steps",
        fontsize=10,
    )
    ax_vt.set_title(
        f"velocity on the set's boundary at {100 * m['velocity_on_boundary_fraction']:.0f} % "
        "of steps",
        fontsize=10,
    )
    fig.suptitle(
        f"Fig {sc.figure}: {sc.description} (h = {hz.times.size - 1}, "
        f"T = {1e3 * (hz.times[1] - hz.times[0]):g} ms); final distance to the closest "
        f"feasible point {1e3 * m['distance_to_nearest_point_m']:.2g} mm"
    )
    fig.savefig(path, dpi=100)
