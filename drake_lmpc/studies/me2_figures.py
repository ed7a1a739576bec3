"""Figs 2.9–2.11 of the ME2 study (§2.5): the time scaling, errors along time and against
horizon length."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import figure

__all__ = ["plot_fig_2_9", "plot_fig_2_10", "plot_fig_2_11"]


def plot_fig_2_9(path: Path, trajectories) -> None:
    """Fig 2.9 into ``path``: the normalised time scaling s(t) of each trajectory and its
    rate ṡ (differences of the samples), trapezoidal up to the bound ``sdot_max``."""
    fig, axes = figure(2, 1, (7, 6), sharex=True)
    for c, traj in enumerate(trajectories):
        colour = f"C{c}"
        axes[0, 0].plot(traj.t, traj.s, color=colour, lw=1.4,
                        label=f"{traj.name} ({traj.binding} bound)")  # fmt: skip
        rate = np.diff(traj.s) / traj.dt
        axes[1, 0].plot(traj.t[:-1] + traj.dt / 2, rate, color=colour, lw=1.2)
        axes[1, 0].axhline(traj.sdot_max, color=colour, lw=0.7, ls="--")
    axes[0, 0].set_ylabel("s(t)")
    axes[1, 0].set_ylabel("ṡ(t) [1/s]")
    axes[1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8, loc="lower right")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
    fig.suptitle("Time-optimal time scaling, trapezoidal in ṡ (Fig 2.9); dashed: ṡ's bound")
    fig.savefig(path, dpi=120)


def plot_fig_2_10(path: Path, series, H: int) -> None:
    """Fig 2.10 into ``path``: ME2 and closed-form dlog errors along time, one column a
    trajectory, horizon resets marked; ``series`` holds ``(traj, lin, ang, lin_d, ang_d)``."""
    fig, axes = figure(2, len(series), (6 * len(series), 6))
    for col, (traj, lin, ang, lin_d, ang_d) in enumerate(series):
        t = traj.t[1:]
        resets = traj.t[:-1][::H][1:]
        for row, (y, yd, unit) in enumerate(((lin, lin_d, "mm"), (ang, ang_d, "deg"))):
            ax = axes[row, col]
            ax.plot(t, y, label="ME2 (2.81)", lw=1.2)
            ax.plot(t, yd, label="closed-form dlog", lw=1.0, ls="--")
            for tr in resets:
                ax.axvline(tr, color="0.6", lw=0.6, ls=":")
            kind = "linear" if row == 0 else "angular"
            ax.set_ylabel(f"{kind} error [{unit}]")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(
                    f"{traj.name}: |Δp| = {np.linalg.norm(traj.Xf[:3, 3] - traj.X0[:3, 3]):.2f} m, "
                    f"|Δφ| = {np.linalg.norm(traj.delta[3:]):.2f} rad"
                )
                ax.legend(loc="upper right")
            else:
                ax.set_xlabel("time [s]")
    fig.suptitle(f"Pose propagation error, {1e3 * H * series[0][0].dt:g} ms horizon (Fig 2.10)")
    fig.savefig(path, dpi=120)


def plot_fig_2_11(path: Path, rows: list) -> None:
    """Fig 2.11 into ``path``: average errors against H, from the ``horizon_sweep`` rows."""
    fig, axes = figure(1, 2, (11, 4.2))
    names = sorted({r["trajectory"] for r in rows})
    for traj, method in ((n, m) for n in names for m in ("me2", "dlog")):
        sel = sorted(
            (r for r in rows if r["trajectory"] == traj and r["method"] == method),
            key=lambda r: r["horizon_ms"],
        )
        h = [r["horizon_ms"] for r in sel]
        if not sel:
            continue
        style = {
            "color": f"C{names.index(traj)}",  # one colour per trajectory, dashes for dlog
            "ls": "-" if method == "me2" else "--",
            "marker": "o",
            "ms": 3,
            "label": f"{traj}, {'ME2' if method == 'me2' else 'closed-form dlog'}",
        }
        for ax, key in zip(axes[0], ("linear_error_mm", "angular_error_deg"), strict=True):
            ax.plot(h, [r[key]["avg"] for r in sel], **style)
    axes[0, 0].set_ylabel("average linear error [mm]")
    axes[0, 1].set_ylabel("average angular error [deg]")
    for ax in axes[0]:
        ax.set_xlabel("horizon length [ms]")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Average propagation error against horizon length (Fig 2.11)")
    fig.savefig(path, dpi=120)
