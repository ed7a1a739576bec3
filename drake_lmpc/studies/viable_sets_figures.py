"""The figure of the viable-sets study (§5.5): the approach to the bound, both ways."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import figure

__all__ = ["plot_viable_runs"]

_COLOURS = {"plain": "tab:red", "viable": "tab:blue"}


def plot_viable_runs(path: Path, series: dict, runs: dict) -> None:
    """(a) the distance to the bound, (b) the joint speed, (c) the viability slack (the
    distance left less the distance a stop within (5.3) needs, until the joint reaches
    the bound) of the joint that comes closest, for each run."""
    fig, axes = figure(3, 1, (8, 8.5), sharex=True)
    for variant, (t, left, qd, slack) in series.items():
        r = runs[variant]
        style = {"color": _COLOURS[variant], "lw": 1.3,
                 "label": f"{variant} sets: {r['mpc_failures']} MPC failures"}  # fmt: skip
        axes[0, 0].plot(t, 1e3 * left, **style)
        axes[1, 0].plot(t, abs(qd), **style)
        near = np.flatnonzero(left < 1e-3)  # at rest on the bound the slack says nothing
        k = int(near[0]) + 1 if near.size else len(t)
        axes[2, 0].plot(t[:k], 1e3 * slack[:k], **style)
    j = runs["plain"]["closest_joint"]
    axes[0, 0].set_ylabel(f"joint {j}: distance to bound [mrad]")
    axes[0, 0].set_yscale("symlog", linthresh=1.0)
    axes[1, 0].set_ylabel("|q̇| [rad/s]")
    axes[2, 0].set_ylabel("viability slack [mrad]")
    axes[2, 0].set_yscale("symlog", linthresh=0.1)
    axes[2, 0].axhline(0.0, color="k", lw=0.8)
    axes[2, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
    fig.suptitle("Plain and viable (5.95) joint sets on the same motion into a joint bound")
    fig.savefig(path, dpi=110)
