"""The moving-target experiment (§4.4) over seeded draws of the simulated robot.

Each run is :func:`~drake_lmpc.scenarios.moving_target.run_moving_target` on the ``lab``
robot (:data:`~drake_lmpc.station.realism.REALISM_PRESETS`) with four factors drawn per
run from one seed:

- payload mass U(0, 1.5) kg at the lab's 5 cm past the TCP, unknown to the controller;
- identified friction scaled by U(0.7, 1.3) (±30 % of Gaz et al. 2019);
- actuation delay of 0, 1 or 2 whole periods (0–2 ms), uniformly;
- sensor noise and quantisation on or off, evenly.

The controller is the default chapter-4 cascade with the TSID's disturbance observer, as
``drake-lmpc run moving-target --realism lab`` runs it; the operator's path is the same
in every run (seed 0), so the runs differ by the robot only. The study is a sweep
(:mod:`drake_lmpc.sweep`) whose cases are the draws (:func:`case_for`), ``jobs`` runs at a
time on this machine, each into ``runs/<id>/``: ``runs.csv`` has a row a run (the draw's
keys and every metric), ``metrics.json`` the study's rows and summary (how many runs
with payload ≤ 1 kg meet the experiment's aims), ``robustness.png`` tracking and final
errors against each factor.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["FACTORS", "case_for", "draws", "realism_for", "row_of", "run_robustness"]

PAYLOAD_KG = (0.0, 1.5)
FRICTION_SCALE = (0.7, 1.3)
DELAY_PERIODS = (0, 1, 2)
PAYLOAD_AIM_KG = 1.0  # every run with at most this payload is to meet the aims
FACTORS = ("payload_kg", "friction_scale", "delay_periods", "noise")


def draws(count: int, seed: int) -> list[dict]:
    """``count`` factor draws from ``seed``: the same list for the same arguments, and the
    first ``k`` of a longer list are those of a shorter one."""
    out = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        out.append({
            "payload_kg": float(rng.uniform(*PAYLOAD_KG)),
            "friction_scale": float(rng.uniform(*FRICTION_SCALE)),
            "delay_periods": int(rng.choice(DELAY_PERIODS)),
            "noise": bool(rng.integers(2)),
            "realism_seed": int(rng.integers(2**31)),
        })  # fmt: skip
    return out


def case_for(draw: dict) -> dict:
    """The sweep case of ``draw``: the ``lab`` robot with its factors and its own seed for
    masses and noise, as configuration keys."""
    case = {"realism": "lab", "realism.payload_kg": draw["payload_kg"],
            "realism.friction_scale": draw["friction_scale"],
            "realism.delay_periods": draw["delay_periods"],
            "realism.seed": draw["realism_seed"]}  # fmt: skip
    if not draw["noise"]:
        case.update({"realism.q_noise_std": 0.0, "realism.v_noise_std": 0.0,
                     "realism.q_quantum": 0.0})  # fmt: skip
    return case


def realism_for(draw: dict):
    """The simulated robot of ``draw`` (:func:`case_for` as the run reads it)."""
    from drake_lmpc.config import scenario_from_mapping
    from drake_lmpc.scenarios.moving_target import MovingTargetScenario

    return scenario_from_mapping(MovingTargetScenario, case_for(draw)).realism


def row_of(index: int, draw: dict, record: dict) -> dict:
    """The study's row of run ``index`` from its sweep record (None where a failed run has
    no value)."""
    m = record["metrics"]
    return {
        **{k: draw[k] for k in FACTORS},
        "run": index,
        "realism_seed": draw["realism_seed"],
        "tracking_max_mm": m.get("tracking_error_mm_outside_hold.max"),
        "tracking_mean_mm": m.get("tracking_error_mm_outside_hold.mean"),
        "static_final_mm": m.get("phases.static.final_target_error_mm"),
        "static_final_rad": m.get("phases.static.final_target_error_rad"),
        "mpc_failures_outside_hold": m.get("aims.mpc_failures_outside_hold.value"),
        "max_qd_ratio_unpushed": m.get("limits.max_qd_ratio_unpushed"),
        "max_tau_ratio": m.get("limits.max_tau_ratio"),
        "aims_met": m.get("aims.all_met") is True,
        "status": record["status"],
        "error": record["error"],
    }


def _worst(rows: list, key: str):
    values = [r[key] for r in rows if r[key] is not None]
    return max(values) if values else None


def run_robustness(out, runs: int = 16, seed: int = 0, duration: float | None = None,
                   jobs: int = 1, progress=None) -> dict:  # fmt: skip
    """The study into ``out`` (``runs`` draws from ``seed``; ``duration`` shortens each run,
    whose aims are then not judged; ``progress(done, failed, remaining, eta_s)`` as runs
    finish); returns its metrics."""
    from drake_lmpc.sweep import LocalEngine, SweepPlan, sweep

    out = Path(out)
    ds = draws(runs, seed)
    plan = SweepPlan("moving-target", cases=tuple(case_for(d) for d in ds), duration=duration)
    records = sweep(plan, out, LocalEngine(jobs), progress=progress)["records"]
    rows = [row_of(i, d, r) for i, (d, r) in enumerate(zip(ds, records, strict=True))]
    light = [r for r in rows if r["payload_kg"] <= PAYLOAD_AIM_KG]
    metrics = {
        "study": "robustness",
        "scenario": "moving-target",
        "runs": runs,
        "seed": seed,
        "duration_s": duration,
        "factors": {"payload_kg": list(PAYLOAD_KG), "friction_scale": list(FRICTION_SCALE),
                    "delay_periods": list(DELAY_PERIODS), "noise": [False, True]},  # fmt: skip
        "rows": rows,
        "summary": {
            "aims_met": sum(r["aims_met"] for r in rows),
            "failed": sum(r["status"] != "ok" for r in rows),
            "payload_at_most_1kg": {"runs": len(light),
                                    "aims_met": sum(r["aims_met"] for r in light)},  # fmt: skip
            **{k: _worst(rows, k) for k in ("tracking_max_mm", "static_final_mm",
                                            "static_final_rad", "max_qd_ratio_unpushed",
                                            "max_tau_ratio")},  # fmt: skip
        },
    }
    plot_robustness(out / "robustness.png", [r for r in rows if r["status"] == "ok"])
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def plot_robustness(path: Path, rows: list[dict]) -> None:
    """Tracking error outside the hold (max) and the static phase's final error against
    each factor, a dot a run (filled: the run met its aims)."""
    from drake_lmpc.experiments.figures import figure

    fig, ax = figure(2, len(FACTORS), (4 * len(FACTORS), 7))
    ys = (("tracking_max_mm", "tracking error outside the hold, max [mm]"),
          ("static_final_mm", "static phase: final target error [mm]"))  # fmt: skip
    for r, (key, label) in enumerate(ys):
        for c, factor in enumerate(FACTORS):
            x = np.array([float(row[factor]) for row in rows])
            y = np.array([row[key] for row in rows])
            met = np.array([row["aims_met"] for row in rows])
            ax[r, c].scatter(x[met], y[met], color="C0", label="aims met")
            ax[r, c].scatter(x[~met], y[~met], facecolors="none", edgecolors="C3",
                             label="aims missed")  # fmt: skip
            ax[r, c].set_xlabel(factor)
            if c == 0:
                ax[r, c].set_ylabel(label)
    ax[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("moving-target on the lab robot, over seeded draws of the robot")
    fig.savefig(path, dpi=110)
