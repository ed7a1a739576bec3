"""Fig 4.3 (a, b) of the velocity-bound-step study (§4.4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import XYZ_COLORS, figure

__all__ = ["plot_fig_4_3"]


def plot_fig_4_3(path: Path, run, horizons: list, metrics: dict, bound) -> None:
    """(a) the linear twist planned by successive horizons (thin, every fifth plan) and
    executed (thick) against the bound; (b) the distance each horizon covers."""
    fig, axes = figure(2, 1, (9, 7), sharex=True)
    ax = axes[0, 0]
    t = run.t
    b = np.array([bound(x)[0] for x in t])
    ax.fill_between(t, -b, b, color="tab:red", alpha=0.08, lw=0, label="twist bound")
    ax.plot(t, b, color="tab:red", lw=0.8)
    ax.plot(t, -b, color="tab:red", lw=0.8)
    for k, h in enumerate(horizons[::5]):
        for i in range(3):
            ax.plot(h["times"], h["twists"][:, i], color=XYZ_COLORS[i], lw=0.5, alpha=0.5,
                    label="planned horizons" if k == 0 and i == 0 else None)  # fmt: skip
    for i, name in enumerate(("v_x", "v_y", "v_z")):
        ax.plot(t, run.twists[:, i], color=XYZ_COLORS[i], lw=1.8, label=name)
    ax.set_ylabel("linear body twist [m/s]")
    ax.set_title("(a) planned and executed twist as the bound steps down and up", fontsize=10,
                 loc="left")  # fmt: skip
    ax.legend(fontsize=8, ncol=5, loc="lower right")
    ax.grid(alpha=0.3)
    ax2 = axes[1, 0]
    ht = [h["t"] for h in horizons]
    ax2.plot(ht, [h["covered"] for h in horizons], color="k", lw=1.2)
    ax2.axhline(metrics["covered_per_horizon_m"]["box_reach_at_v_low_m"], color="tab:red",
                lw=0.8, ls="--", label="the reach of the low box over a horizon")  # fmt: skip
    for x in (metrics["bound"]["t_down_s"], metrics["bound"]["t_up_s"]):
        for a in (ax, ax2):
            a.axvline(x, color="0.5", lw=0.7, ls=":")
    ax2.set_ylabel("distance one horizon covers [m]")
    ax2.set_xlabel("time [s]")
    ax2.set_title("(b) the horizon's reach", fontsize=10, loc="left")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    mpc = metrics["mpc"]
    fig.suptitle(f"Fig 4.3: the MPC (h = {mpc['horizon_steps']}, T = "
                 f"{mpc['step_duration_s']:g} s, re-planned every "
                 f"{1e3 * mpc['replan_period_s']:g} ms) under a changing velocity "
                 "bound")  # fmt: skip
    fig.savefig(path, dpi=110)
