"""Fig 3.7 and the 6-DoF pose-target figure of the time-optimality study (§3.4.2; §4.4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import figure

__all__ = ["plot_fig_3_7", "plot_pose_targets"]


_LABELS = {
    "velocity_mpc": "velocity MPC (h=15, T=5 ms)",
    "acceleration_mpc_default": "acceleration MPC, default (h=5, T=0.15 s)",
    "acceleration_mpc_thesis": "acceleration MPC, thesis preset",
    "default": "acceleration MPC, default",
    "thesis": "acceleration MPC, thesis preset",
    "ruckig": "ruckig (time-optimal)",
}


_COMPONENTS = ("v_x", "v_y", "v_z", "ω_x", "ω_y", "ω_z")


def plot_fig_3_7(path: Path, t, ref, series: dict, distance: float, lin_tol: float) -> None:
    """Fig 3.7 into ``path``: x, v_x, v̇_x and the error of each run in ``series`` beside
    ruckig's ``ref = (p, v, a)`` sampled at ``t``; ``lin_tol`` is the settle tolerance."""
    fig, axes = figure(4, 1, (9, 11))
    p_ref, v_ref, a_ref = ref
    ax = axes[:, 0]
    ax[0].plot(t, p_ref[:, 0], "k--", lw=1.5, label=_LABELS["ruckig"])
    ax[1].plot(t, v_ref[:, 0], "k--", lw=1.5)
    ax[2].plot(t, a_ref[:, 0], "k--", lw=1.5)
    ax[3].semilogy(t, np.maximum(np.abs(p_ref[:, 0] - distance), 1e-7), "k--", lw=1.5)
    for c, (name, run) in enumerate(series.items()):
        style = {"color": f"C{c}", "lw": 1.1, "label": _LABELS[name]}
        ax[0].plot(run.t, run.poses[:, 0, 3], **style)
        ax[1].plot(run.t, run.twists[:, 0], **style)
        ax[2].plot(run.t[:-1], run.accelerations[:, 0], **{**style, "lw": 0.8})
        err = np.abs(run.poses[:, 0, 3] - distance)
        ax[3].semilogy(run.t, np.maximum(err, 1e-7), **style)
    for y, a in ((0.2, ax[1]), (2.0, ax[2])):
        for s in (-1, 1):
            a.axhline(s * y, color="0.5", lw=0.7, ls=":")
    ax[3].axhline(lin_tol, color="0.5", lw=0.7, ls=":")
    ax[2].set_ylim(-3.0, 3.0)
    ax[3].set_ylim(1e-6, 1.0)
    for a, label in zip(ax, ("x [m]", "v_x [m/s]", "v̇_x [m/s²]", "|x − x_t| [m]"), strict=True):
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("time [s]")
    ax[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"1-DoF motion of {distance:g} m along x re-planned at 50 Hz (Fig 3.7)")
    fig.savefig(path, dpi=110)


def plot_pose_targets(path: Path, entries, series, v_max, lin_tol: float, ang_tol: float) -> None:
    """The pose-target runs into ``path``: linear and angular errors and the twist over
    ``v_max``, one column a target; the tolerances are drawn as dotted lines."""
    n = len(entries)
    fig, axes = figure(3, n, (5.5 * n, 10))
    names = [e["name"] for e in entries]
    colours = {"default": "C0", "thesis": "C1", "ruckig": "k"}
    for target, kind, t, lin, ang, twist in series:
        col = names.index(target)
        style = {"color": colours[kind], "lw": 1.1, "label": _LABELS[kind]}
        if kind == "ruckig":
            style["ls"] = "--"
        axes[0, col].semilogy(t, np.maximum(lin, 1e-7), **style)
        axes[1, col].semilogy(t, np.maximum(ang, 1e-7), **style)
        if kind != "thesis":  # the twist row compares the default MPC with ruckig's ξ̇
            for i in range(6):
                axes[2, col].plot(
                    t,
                    twist[:, i] / v_max[i],
                    color=f"C{i + 2}",
                    lw=0.9,
                    ls=style.get("ls", "-"),
                    label=_COMPONENTS[i] if kind == "default" else None,
                )
    for col, e in enumerate(entries):
        d = e["runs"]["default"]
        ratio = d["ratio_to_ruckig"]
        axes[0, col].set_title(
            f"{e['name']}: {e['displacement_m']:g} m, {e['rotation_rad']:g} rad — default MPC "
            + (f"{ratio:.2f}× ruckig" if ratio is not None else "not settled"),
            fontsize=9,
        )
        axes[0, col].axhline(lin_tol, color="0.5", lw=0.7, ls=":")
        axes[1, col].axhline(ang_tol, color="0.5", lw=0.7, ls=":")
        axes[0, col].set_ylabel("linear error [m]")
        axes[1, col].set_ylabel("angular error [rad]")
        axes[2, col].set_ylabel("twist / v_max")
        axes[2, col].set_title("solid: default MPC body twist, dashed: ruckig ξ̇", fontsize=8)
        axes[2, col].set_xlabel("time [s]")
        axes[2, col].set_ylim(-1.1, 1.1)
        for row in range(3):
            axes[row, col].grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[2, 0].legend(fontsize=7, ncol=2, loc="lower left")
    fig.suptitle("6-DoF pose targets under Table 4.2, re-planned every 10 ms")
    fig.savefig(path, dpi=100)
