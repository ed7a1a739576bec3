"""Fig 3.9 of the velocity-modulation experiment (§3.4), drawn from a run's log."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from drake_lmpc.experiments.figures import XYZ_COLORS, figure
from drake_lmpc.experiments.metrics import target_error_components

if TYPE_CHECKING:
    from drake_lmpc.scenarios.velocity_modulation import VelocityModulationScenario

__all__ = ["plot_fig_3_9"]


def plot_fig_3_9(
    path: Path, log, arrays: dict, s: VelocityModulationScenario, cascade: str
) -> None:
    """Fig 3.9 of a run into ``path``: target errors, the twist against its modulated bound
    and the human's distance, with ``arrays`` from the run's metrics."""
    t = log.t
    lin, ang = target_error_components(log)
    b = arrays["bound_now"]
    fig, ax = figure(3, 2, (13, 10), sharex=True)
    for k in range(3):
        ax[0, 0].plot(t, lin[:, k], color=XYZ_COLORS[k], lw=1.0, label=f"e {'xyz'[k]}")
        ax[0, 1].plot(t, ang[:, k], color=XYZ_COLORS[k], lw=1.0, label=f"φ {'xyz'[k]}")
    for col, sl in ((0, slice(0, 3)), (1, slice(3, 6))):
        bb = b[:, sl].max(axis=1)
        ax[1, col].fill_between(t, -bb, bb, color="tab:red", alpha=0.18, lw=0, label="bound")
        for k in range(3):
            j = sl.start + k
            name = ("v", "ω")[col]
            ax[1, col].plot(t, log.v[:, j], color=XYZ_COLORS[k], lw=1.0, label=f"{name} {'xyz'[k]}")
            ax[1, col].plot(t, log.v_des[:, j], color=XYZ_COLORS[k], lw=0.8, ls=":")
        ax[2, col].plot(t, arrays["d"], color="k", lw=1.0)
        for dv, lab in ((s.d_m, "d_m"), (s.d_M, "d_M")):
            ax[2, col].axhline(dv, color="tab:red", lw=0.8, ls="--")
            ax[2, col].text(t[0], dv, f" {lab}", va="bottom", fontsize=8, color="tab:red")
    labels = [
        ("(a) target error p_t − p_k [m]", "log(R_kᵀ R_t) [rad]"),
        ("(b) body twist v [m/s] (dotted: planned)", "ω [rad/s]"),
        ("(c) human distance d_h [m]", "d_h [m]"),
    ]
    for r, (ll, la) in enumerate(labels):
        ax[r, 0].set_title(ll, fontsize=10, loc="left")
        ax[r, 1].set_title(la, fontsize=10, loc="left")
        for col in (0, 1):
            a = ax[r, col]
            a.grid(alpha=0.3)
            for k in range(1, int(t[-1] // s.target_period_s) + 1):
                a.axvline(k * s.target_period_s, color="0.6", lw=0.6)
    ax[0, 0].legend(fontsize=7, ncol=3, loc="lower right")
    ax[1, 0].legend(fontsize=7, ncol=4, loc="lower right")
    ax[1, 1].legend(fontsize=7, ncol=4, loc="lower right")
    for col in (0, 1):
        ax[-1, col].set_xlabel("time [s]")
    fig.suptitle(
        f"Velocity modulation (§3.4, Fig 3.9), {cascade} cascade: four poses every "
        f"{s.target_period_s:g} s, modulated twist bound (3.52) shaded red"
    )
    fig.savefig(path, dpi=90)
