"""Smooth (jerk-bounded) stopping of one joint (thesis §5.5, App. E, Figs 5.17–5.21,
Table 5.6).

The stop of :mod:`drake_lmpc.workspace.viability` (time-optimal under |q̈| ≤ a_M,
|q⃛| ≤ j_M, (5.3)) drawn from the thesis's initial states, in units of the joint's own
limits (v_M = a_M = 1 and j_M = 2, time in units of v_M/a_M, so that every stage has a
visible length):

- Fig 5.17, the thesis's worst case: q̇0 = −0.7 v_M, q̈0 = −a_M. Reversing the
  acceleration at j_M takes t_R = a_M/j_M, during which the speed still grows by
  a_M²/(2 j_M) (E.6–E.7), here to 0.95 v_M; from −0.9 v_M (its note 8: not the worst case
  as the velocity is not maxed out) the stop passes v_M: a state inside every instant
  limit whose stop violates one, which the viable set (5.95) excludes;
- Fig 5.18, the reference TAP profile: a stop from (v_M, 0), trapezoidal in q̈;
- Fig 5.19: q̇0, q̈0 of one sign: the reversing stage (E.2–E.8), then the deceleration;
- Fig 5.20: opposed signs: the deceleration stage only, with a constant-q̈ hold (E.9–E.13);
- Fig 5.21: opposed signs and a low speed: a triangular q̈, no hold.

Table 5.6 is read back from the profiles (which stages each sign pattern needs). Every
stop is checked against two others computed another way: ruckig's time-optimal
velocity-interface trajectory to (q̇, q̈) = (0, 0) under the same a_M, j_M, and the
numerical integration of the stop's jerk on a fine grid. The Panda's own limits
(Table 5.3) give the contraction (5.95) of each joint.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import ruckig

from drake_lmpc.robot import FRANKA_LIMITS
from drake_lmpc.workspace.viability import _advance, stopping_displacement, stopping_profile

__all__ = ["CASES", "StopCase", "integrated_stop", "ruckig_stop", "run_smooth_stopping_study",
           "sample_stop", "stages"]  # fmt: skip


@dataclass(frozen=True)
class StopCase:
    """An initial state (q̇0, q̈0) in units of v_M, a_M, and the thesis figure it draws."""

    name: str
    figure: str
    qd0: float
    qdd0: float


UNITS = {"v_M": 1.0, "a_M": 1.0, "j_M": 2.0}  # a_M/j_M = v_M/(2 a_M): every stage shows
CASES = (
    StopCase("worst_case", "Fig 5.17", -0.7, -1.0),
    StopCase("inevitable_violation", "Fig 5.17, note 8", -0.9, -1.0),
    StopCase("tap_reference", "Fig 5.18", 1.0, 0.0),
    StopCase("reversing", "Fig 5.19", 0.4, 0.8),
    StopCase("deceleration_hold", "Fig 5.20", 0.8, -0.5),
    StopCase("deceleration_triangular", "Fig 5.21", 0.2, -0.3),
)
HOLD = {"tap_reference": True, "deceleration_hold": True, "deceleration_triangular": False}
TABLE_5_6 = {("+", "-"): "D", ("+", "+"): "R", ("-", "-"): "R", ("-", "+"): "D"}  # (v0, a0)


def sample_stop(qd0: float, qdd0: float, A: float, J: float, t) -> dict:
    """The stop's position (from 0), velocity, acceleration and jerk at times ``t``
    (held at rest after it ends), integrated exactly phase by phase."""
    durations, jerks = stopping_profile([qd0], [qdd0], [A], [J])
    ends = np.cumsum(durations[0])
    t = np.asarray(t, dtype=float)
    q, v, a = np.zeros_like(t), np.full_like(t, qd0), np.full_like(t, qdd0)
    j = np.zeros_like(t)
    start = 0.0
    for k in range(3):
        dt = np.clip(t - start, 0.0, durations[0, k])
        jk = jerks[0, k]
        q, v, a = _advance(q, v, a, jk, dt)
        j = np.where((t >= start) & (t < ends[k]), jk, j)
        start = ends[k]
    return {"q": q, "qd": v, "qdd": a, "qddd": j, "duration": float(ends[-1])}


def stages(qd0: float, qdd0: float, A: float, J: float) -> str:
    """``"R"`` when the stop begins with an acceleration reversing stage (the first phase
    takes q̈ through zero while the joint keeps speeding up), else ``"D"`` (Table 5.6)."""
    durations, jerks = stopping_profile([qd0], [qdd0], [A], [J])
    brake = -np.sign(jerks[0, 2])  # the sign of the braking acceleration
    return "R" if qdd0 != 0 and np.sign(qdd0) == -brake and durations[0, 0] > 0 else "D"


def ruckig_stop(qd0: float, qdd0: float, A: float, J: float):
    """ruckig's time-optimal trajectory from (0, q̇0, q̈0) to q̇ = q̈ = 0 (its velocity
    interface) under |q̈| ≤ A, |q⃛| ≤ J."""
    otg, inp, traj = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position, inp.current_velocity = [0.0], [float(qd0)]
    inp.current_acceleration = [float(qdd0)]
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [math.inf], [float(A)], [float(J)]
    result = otg.calculate(inp, traj)
    if result != ruckig.Result.Working:
        raise RuntimeError(f"ruckig could not compute the stop from ({qd0}, {qdd0}): {result}")
    return traj


def integrated_stop(qd0: float, qdd0: float, A: float, J: float, steps: int = 100_000):
    """The stop's jerk, sampled at the middle of ``steps`` equal steps over its duration,
    integrated step by step (constant jerk in a step): ``(Δq, q̇, q̈)`` at the end. A phase
    switch inside a step is smeared over it, so the result converges at first order."""
    T = sample_stop(qd0, qdd0, A, J, [0.0])["duration"]
    h = T / steps
    jerk = sample_stop(qd0, qdd0, A, J, (np.arange(steps) + 0.5) * h)["qddd"]
    a = qdd0 + h * np.concatenate(([0.0], np.cumsum(jerk)))
    v = qd0 + np.concatenate(([0.0], np.cumsum(h * a[:-1] + h * h * jerk / 2)))
    q = np.sum(h * v[:-1] + h * h * a[:-1] / 2 + h**3 * jerk / 6)
    return float(q), float(v[-1]), float(a[-1])


def _case_metrics(c: StopCase, A: float, J: float, vmax: float) -> tuple[dict, dict]:
    t = np.linspace(0.0, 1.0, 2001)
    dur = sample_stop(c.qd0, c.qdd0, A, J, [0.0])["duration"]
    t = t * dur * 1.1
    s = sample_stop(c.qd0, c.qdd0, A, J, t)
    dq, dqd = stopping_displacement([c.qd0], [c.qdd0], [A], [J])
    traj = ruckig_stop(c.qd0, c.qdd0, A, J)
    r = np.array([traj.at_time(min(tk, traj.duration)) for tk in t])[:, :, 0]
    coarse = integrated_stop(c.qd0, c.qdd0, A, J, 10_000)
    q_i, v_i, a_i = integrated_stop(c.qd0, c.qdd0, A, J, 100_000)
    durations, jerks = stopping_profile([c.qd0], [c.qdd0], [A], [J])
    end = sample_stop(c.qd0, c.qdd0, A, J, [dur])
    # the speed peaks where q̈ = 0: at the start, or where the first phase's jerk brings
    # q̈0 to zero (the end of the reversing stage, E.6)
    t_zero = abs(c.qdd0) / J if np.sign(jerks[0, 0]) == -np.sign(c.qdd0) else 0.0
    at = sample_stop(c.qd0, c.qdd0, A, J, [0.0, min(t_zero, durations[0, 0])])
    peak = float(max(np.abs(s["qd"]).max(), np.abs(at["qd"]).max()))
    m = {
        "figure": c.figure,
        "qd0": c.qd0,
        "qdd0": c.qdd0,
        "stages": stages(c.qd0, c.qdd0, A, J),
        "phase_durations": durations[0].tolist(),
        "duration": dur,
        "displacement": float(dq[0]),  # (5.93)
        "velocity_change": float(dqd[0]),  # (5.94)
        "peak_speed": peak,
        "velocity_limit_exceeded": peak > vmax,
        "end_state": [float(end["qd"][0]), float(end["qdd"][0])],
        "max_abs_jerk": float(np.abs(s["qddd"]).max()),
        "max_abs_acceleration": float(np.abs(s["qdd"]).max()),
        "ruckig": {
            "duration": float(traj.duration),
            "displacement": float(traj.at_time(traj.duration)[0][0]),
            "max_deviation": {k: float(np.abs(s[k] - r[:, i]).max())
                              for i, k in enumerate(("q", "qd", "qdd"))},  # fmt: skip
        },
        "integrated": {"steps": 100_000, "displacement": q_i, "end_state": [v_i, a_i],
                       "error": abs(q_i - float(dq[0])),
                       "error_at_10000_steps": abs(coarse[0] - float(dq[0]))},  # fmt: skip
    }
    return m, {"t": t, "ours": s, "ruckig": r}


def run_smooth_stopping_study(out_dir) -> dict:
    """Write ``metrics.json``, ``table.md`` (Table 5.6 and the Panda's contraction) and
    ``stopping.png`` (Figs 5.17–5.21) to ``out_dir``; return the metrics."""
    from drake_lmpc.studies.smooth_stopping_figures import plot_stops

    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    A, J, vmax = UNITS["a_M"], UNITS["j_M"], UNITS["v_M"]
    cases, series = {}, {}
    for c in CASES:
        cases[c.name], series[c.name] = _case_metrics(c, A, J, vmax)
    table = {}
    for (sv, sa), expected in TABLE_5_6.items():
        v0, a0 = (0.5 if sv == "+" else -0.5), (0.5 if sa == "+" else -0.5)
        table[f"v0{sv} a0{sa}"] = {"stages": stages(v0, a0, A, J), "thesis": expected}
    lim = FRANKA_LIMITS
    qd_loss = lim.qdd_max**2 / (2 * lim.qddd_max)  # (E.7) at q̈0 = a_M
    dq_full, _ = stopping_displacement(lim.qd_max, np.zeros_like(lim.qd_max), lim.qdd_max,
                                       lim.qddd_max)  # fmt: skip
    panda = {
        "velocity_contraction_rad_s": qd_loss.tolist(),
        "velocity_contraction_fraction": (qd_loss / lim.qd_max).tolist(),
        "stop_from_qd_max_rad": dq_full.tolist(),
        "stop_from_qd_max_fraction_of_range": (dq_full / (lim.q_max - lim.q_min)).tolist(),
    }
    tol = 1e-9
    # (5.95) at q̈0 = -a_M braking the other way: |q̇0| <= v_M - a_M²/(2 j_M) is viable
    viable_qd_max = vmax - A * A / (2 * J)
    checks = {
        "every_stop_ends_at_rest": all(max(map(abs, m["end_state"])) < tol for m in cases.values()),
        "jerk_within_bound": all(m["max_abs_jerk"] <= J * (1 + tol) for m in cases.values()),
        "acceleration_within_bound": all(m["max_abs_acceleration"] <= A * (1 + tol)
                                         for m in cases.values()),  # fmt: skip
        "time_optimal_as_ruckig": all(abs(m["duration"] - m["ruckig"]["duration"]) < 1e-9
                                      for m in cases.values()),  # fmt: skip
        "same_path_as_ruckig": all(max(m["ruckig"]["max_deviation"].values()) < 1e-9
                                   for m in cases.values()),  # fmt: skip
        # first order: ten times the steps, a tenth of the error (or round-off already)
        "integration_converges": all(
            m["integrated"]["error"] <= max(m["integrated"]["error_at_10000_steps"] / 5, 1e-9)
            and m["integrated"]["error"] < 1e-5
            for m in cases.values()
        ),
        "table_5_6_reproduced": all(r["stages"] == r["thesis"] for r in table.values()),
        # Fig 5.17 stays inside v_M, but only just; from a faster start (the thesis's note 8)
        # the stop has to pass v_M: a valid state that is not viable (5.95)
        "worst_case_nears_velocity_limit": not cases["worst_case"]["velocity_limit_exceeded"]
        and cases["worst_case"]["peak_speed"] > 0.9 * vmax,
        "faster_start_violates_velocity_limit": cases["inevitable_violation"][
            "velocity_limit_exceeded"
        ],
        "viable_bound_separates_them": viable_qd_max > abs(CASES[0].qd0)
        and viable_qd_max < abs(CASES[1].qd0),
        "hold_phase_as_in_the_figures": all((cases[k]["phase_durations"][1] > 0) == hold
                                            for k, hold in HOLD.items()),  # fmt: skip
    }
    metrics = {
        "study": "smooth-stopping",
        "thesis": "section 5.5, App. E, Figs 5.17-5.21, Table 5.6",
        "units": {"limits": UNITS, "time": "v_M / a_M"},
        "cases": cases,
        "table_5_6": table,
        "viable_qd_max_at_a_M": viable_qd_max,
        "panda": panda,
        "checks": checks,
    }
    plot_stops(out / "stopping.png", CASES, series, A, J, vmax)
    (out / "table.md").write_text(_table_markdown(metrics))
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def _table_markdown(m: dict) -> str:
    lines = ["# Smooth stopping (section 5.5, App. E)", "",
             "Table 5.6: stages of the stop by the signs of v0 and a0 (D: deceleration only; "
             "R: acceleration reversing, then deceleration).", "",
             "| | a0 − | a0 + |", "|---|---|---|"]  # fmt: skip
    t = m["table_5_6"]
    for sv in ("+", "-"):
        lines.append(f"| v0 {sv} | {t[f'v0{sv} a0-']['stages']} | {t[f'v0{sv} a0+']['stages']} |")
    u = m["units"]["limits"]
    lines += ["", f"Stops in units of the limits (v_M = {u['v_M']:g}, a_M = {u['a_M']:g}, "
              f"j_M = {u['j_M']:g}; time in v_M/a_M):", "",
              "| case | figure | v0 | a0 | stages | duration | Δq_stop (5.93) | peak speed | "
              "ruckig duration |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, c in m["cases"].items():
        lines.append(f"| {name} | {c['figure']} | {c['qd0']:g} | {c['qdd0']:g} | {c['stages']} "
                     f"| {c['duration']:.4f} | {c['displacement']:.4f} | {c['peak_speed']:.3f} "
                     f"| {c['ruckig']['duration']:.4f} |")  # fmt: skip
    p = m["panda"]
    lines += ["", "The Panda's limits (Table 5.3): the velocity bound lost to an "
              "acceleration of a_M towards it (E.7), and the stop from (q̇_M, 0):", "",
              "| joint | Δq̇ [rad/s] | of q̇_M | stop from q̇_M [rad] | of the joint's range |",
              "|---|---|---|---|---|"]  # fmt: skip
    for i in range(len(p["velocity_contraction_rad_s"])):
        lines.append(f"| {i + 1} | {p['velocity_contraction_rad_s'][i]:.4f} | "
                     f"{p['velocity_contraction_fraction'][i]:.2%} | "
                     f"{p['stop_from_qd_max_rad'][i]:.4f} | "
                     f"{p['stop_from_qd_max_fraction_of_range'][i]:.2%} |")  # fmt: skip
    return "\n".join(lines) + "\n"
