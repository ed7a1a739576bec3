"""Figs 5.11–5.12 of the joint-bounds experiment (§5.4.6), drawn from the runs' logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import figure, label_target_errors
from drake_lmpc.experiments.metrics import joint_limit_margin, plan_lead, target_error_components
from drake_lmpc.workspace.reachable import shrunk_joint_bounds

__all__ = ["plot_fig_5_11", "plot_fig_5_12"]


def plot_fig_5_11(path: Path, runs, L) -> None:
    """Fig 5.11 (part (a), motionless planning near the bounds) into ``path``."""
    fig, ax = figure(3, 1, (9, 9), sharex=True)
    colors = {"without_reachable_set": "tab:red", "with_reachable_set": "tab:blue"}
    for key, (log, m) in runs.items():
        c = colors[key]
        label = key.replace("_", " ")
        j = m["closest_joint"] - 1
        ax[0, 0].plot(log.t, log.q[:, 3], color=c, label=f"{label}: q4")
        margin = joint_limit_margin(log.q)[:, j]
        ax[1, 0].plot(log.t, margin, color=c, label=f"{label}: joint {j + 1}")
        t_h, lead = plan_lead(log)
        ax[2, 0].plot(t_h, 1e3 * lead, color=c, label=label)
    ax[0, 0].axhline(L.q_min[3], color="k", ls="--", lw=0.8, label="q4 lower bound")
    ax[0, 0].set_ylabel("q4 [rad]")
    ax[1, 0].set_ylabel("margin to bound [rad]")
    ax[1, 0].set_yscale("log")
    ax[2, 0].set_ylabel("plan length [mm]")
    ax[2, 0].set_xlabel("time [s]")
    ax[0, 0].set_title("(a) elbow (joint 4) near its lower bound", fontsize=10, loc="left")
    ax[1, 0].set_title("(b) closest joint's distance to its bound", fontsize=10, loc="left")
    ax[2, 0].set_title(
        "(c) planned horizon: first to last knot (Fig 5.11's horizon)", fontsize=10, loc="left"
    )
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("Motionless planning near the joint bounds (§5.4.6, Fig 5.11)")
    fig.savefig(path, dpi=90)


def plot_fig_5_12(path: Path, log, s, R_q, el, ea, L) -> None:
    """Fig 5.12 (part (b), back and forth with R_q = 0.6 then 1) into ``path``."""
    from drake_lmpc.workspace.reachable import normalized_joint_bound_distance

    t = log.t
    qn = normalized_joint_bound_distance(log.q)
    rq = np.array([R_q(x) for x in t])
    fig, ax = figure(4, 1, (10, 11), sharex=True)
    for j in range(7):
        ax[0, 0].plot(t, qn[:, j], lw=1.0, label=f"q̂{j + 1}")
    ax[0, 0].plot(t, rq, color="k", lw=1.5, label="R_q")
    ax[0, 0].fill_between(t, 0, rq, color="0.85", alpha=0.5, lw=0)
    ax[0, 0].set_ylabel("normalised (5.85)")
    ax[0, 0].set_title("(a) normalised joint bound distance, R_q shaded", fontsize=10, loc="left")
    for j in range(7):
        ax[1, 0].plot(t, log.q[:, j], lw=1.0, label=f"q{j + 1}")
    for j in (3, 5):
        lo, hi = (np.array([shrunk_joint_bounds(r)[k][j] for r in rq]) for k in (0, 1))
        ax[1, 0].plot(t, lo if j == 3 else hi, ls="--", lw=0.8, color=f"C{j}")
    ax[1, 0].set_ylabel("q [rad]")
    ax[1, 0].set_title(
        "(b) joint configuration; dashed: shrunk bounds of joints 4 and 6 (5.90)",
        fontsize=10,
        loc="left",
    )
    lin, ang = target_error_components(log)
    for k, c in enumerate(("tab:red", "tab:green", "tab:blue")):
        ax[2, 0].plot(t, 1e3 * lin[:, k], color=c, lw=1.0, label="xyz"[k])
        ax[3, 0].plot(t, ang[:, k], color=c, lw=1.0, label="xyz"[k])
    ax[2, 0].plot(t, 1e3 * el, color="k", lw=0.8, label="norm")
    ax[3, 0].plot(t, ea, color="k", lw=0.8, label="norm")
    label_target_errors(ax[2, 0], ax[3, 0])
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
        if s.switch_s < t[-1]:
            a.axvline(s.switch_s, color="k", ls="--", lw=1.0)
        a.legend(fontsize=7, ncol=4, loc="upper right")
    fig.suptitle(
        f"Back and forth, R_q = {s.R_q_low:g} then 1 (§5.4.6, Fig 5.12); "
        f"targets every {s.hold_s:g} s: {'→'.join((*s.stage1_targets, *s.stage2_targets))}"
    )
    fig.savefig(path, dpi=90)
