"""Figs 5.17–5.21 of the smooth-stopping study (§5.5, App. E)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import figure

__all__ = ["plot_stops"]

_ROWS = (("q", "Δq [v_M²/a_M]"), ("qd", "q̇ [v_M]"), ("qdd", "q̈ [a_M]"), ("qddd", "q⃛ [a_M²/v_M]"))


def plot_stops(path: Path, cases, series: dict, A: float, J: float, vmax: float) -> None:
    """A column per case (its figure number above), rows Δq, q̇, q̈, q⃛: ours solid,
    ruckig's dotted, the limits dashed, the acceleration reversing stage shaded."""
    fig, axes = figure(4, len(cases), (2.9 * len(cases), 9.0))
    for col, c in enumerate(cases):
        s = series[c.name]
        t, ours, ref = s["t"], s["ours"], s["ruckig"]
        for row, (key, label) in enumerate(_ROWS):
            ax = axes[row, col]
            ax.plot(t, ours[key], color="C0", lw=1.4, label="App. E stop")
            if key != "qddd":
                ax.plot(t, ref[:, row], color="k", lw=1.0, ls=":", label="ruckig")
            bound = {"qd": vmax, "qdd": A, "qddd": J}.get(key)
            if bound is not None:
                for sign in (-1, 1):
                    ax.axhline(sign * bound, color="0.5", lw=0.7, ls="--")
            if np.sign(c.qdd0) == np.sign(c.qd0) and c.qdd0 != 0:  # reversing stage
                ax.axvspan(0.0, abs(c.qdd0) / J, color="C1", alpha=0.15, lw=0)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
        axes[0, col].set_title(f"{c.figure}: v0 = {c.qd0:g}, a0 = {c.qdd0:g}", fontsize=9)
        axes[-1, col].set_xlabel("t [v_M/a_M]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Jerk-bounded stops (App. E); shaded: the acceleration reversing stage")
    fig.savefig(path, dpi=100)
