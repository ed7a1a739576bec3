"""Fig 4.5 of the moving-target experiment (§4.4), drawn from a run's log."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drake_lmpc.experiments.figures import XYZ_COLORS, figure
from drake_lmpc.experiments.metrics import horizon_arrays, target_error_components

if TYPE_CHECKING:
    from drake_lmpc.scenarios.moving_target import Phase

__all__ = ["plot_fig_4_5"]


def plot_fig_4_5(path: Path, log, phases, window, c, only: Phase | None, seed: int,
                 hardware: dict | None = None) -> None:  # fmt: skip
    """Fig 4.5 of a run into ``path``: (a) target error, (b) tracking error, (c) planned and
    actual twist, (d) planned acceleration, (e) planned jerk; linear components left and
    angular right, the MPC configuration ``c``'s bounds shaded, the hold window (if any)
    marked; ``only``: one phase's span. ``hardware``: the thesis's measured tracking errors
    on the robot (``THESIS_HARDWARE``), drawn in (b) beside this run's."""
    t = log.t
    m = np.ones(t.shape, dtype=bool) if only is None else (t >= only.start_s) & (t < only.end_s)
    if only is not None and m.sum() < 2:
        m = np.ones(t.shape, dtype=bool)
    ts = t[m]
    hz = horizon_arrays(log)
    hm = (
        np.ones(hz["t"].shape, dtype=bool)
        if only is None
        else (hz["t"] >= only.start_s) & (hz["t"] < only.end_s)
    )
    lin_e, ang_e = target_error_components(log)
    tl, ta = log.tracking_error()
    el, ea = log.target_error()
    jerk_steps = np.diff(log.a_des, axis=0) / np.diff(t)[:, None]

    fig, ax = figure(5, 2, (13, 15), sharex=True)
    rows = [
        ("(a) target error", "mm", "rad"),
        ("(b) tracking error (vs MPC plan)", "mm", "rad"),
        ("(c) twist: actual (solid), planned v_mpc (dotted)", "m/s", "rad/s"),
        ("(d) planned acceleration", "m/s²", "rad/s²"),
        ("(e) planned jerk: executed steps (thin), horizons' first (bold)", "m/s³", "rad/s³"),
    ]
    for k in range(3):
        ax[0, 0].plot(ts, 1e3 * lin_e[m, k], color=XYZ_COLORS[k], lw=1.0, label="xyz"[k])
        ax[0, 1].plot(ts, ang_e[m, k], color=XYZ_COLORS[k], lw=1.0, label="xyz"[k])
    ax[0, 0].plot(ts, 1e3 * el[m], color="k", lw=0.8, label="norm")
    ax[0, 1].plot(ts, ea[m], color="k", lw=0.8, label="norm")
    ax[1, 0].semilogy(ts, np.maximum(1e3 * tl[m], 1e-6), color="k", lw=0.8)
    ax[1, 1].semilogy(ts, np.maximum(ta[m], 1e-9), color="k", lw=0.8)
    if hardware is not None:  # the thesis's robot, Fig 4.5(b): max and mean
        for a, key in ((ax[1, 0], "tracking_error_mm"), (ax[1, 1], "tracking_error_rad")):
            h = hardware[key]
            a.axhline(h["max"], color="tab:purple", ls="--", lw=1.0,
                      label="thesis on the Panda: max")  # fmt: skip
            a.axhline(h["mean"], color="tab:purple", ls=":", lw=1.0,
                      label="thesis on the Panda: mean")  # fmt: skip
            a.legend(loc="lower right", fontsize=7)
    for col, sl in ((0, slice(0, 3)), (1, slice(3, 6))):
        for k in range(3):
            j = sl.start + k
            ax[2, col].plot(ts, log.v[m, j], color=XYZ_COLORS[k], lw=1.0, label=f"v {'xyz'[k]}")
            ax[2, col].plot(ts, log.v_des[m, j], color=XYZ_COLORS[k], lw=1.0, ls=":")
            ax[3, col].plot(ts, log.a_des[m, j], color=XYZ_COLORS[k], lw=0.8)
            # executed first jerk steps (v̇_0 − v̇_prev)/Δt, which the bound (4.42) limits at
            # each re-plan, thin; each horizon's first planned jerk (v̇_1 − v̇_0)/τ_0, bold
            ax[4, col].plot(
                t[1:][m[1:]], jerk_steps[m[1:], j], color=XYZ_COLORS[k], lw=0.4, alpha=0.5
            )
            if hz["t"].size:
                ax[4, col].plot(hz["t"][hm], hz["jerks"][hm][:, 0, j], color=XYZ_COLORS[k], lw=1.0)
        for row, bound in ((2, c.v_max), (3, c.a_max), (4, c.j_max)):
            if bound is None:
                continue
            b = float(np.asarray(bound)[sl.start])
            ax[row, col].axhspan(-b, b, color="0.85", alpha=0.5, lw=0)
            for sgn in (-1, 1):
                ax[row, col].axhline(sgn * b, color="0.4", lw=0.7, ls="--")
    for r, (title, ul, ua) in enumerate(rows):
        ax[r, 0].set_ylabel(f"linear [{ul}]")
        ax[r, 1].set_ylabel(f"angular [{ua}]")
        ax[r, 0].set_title(title, fontsize=10, loc="left")
        for col in (0, 1):
            a = ax[r, col]
            a.grid(alpha=0.3)
            for ph in phases[1:]:
                a.axvline(ph.start_s, color="0.3", lw=0.8)
            if window is not None:
                a.axvspan(window[0], window[1], color="tab:orange", alpha=0.15, lw=0)
    for col in (0, 1):
        for ph in phases:
            ax[0, col].text(
                0.5 * (ph.start_s + ph.end_s),
                0.98,
                ph.name,
                transform=ax[0, col].get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8,
                color="0.3",
            )
    ax[0, 0].legend(fontsize=7, ncol=4, loc="lower right")
    ax[2, 0].legend(fontsize=7, ncol=3, loc="lower right")
    for col in (0, 1):
        ax[-1, col].set_xlabel("time [s]")
    what = "static phase (Fig 4.5)" if only is not None else f"three phases, seed {seed}"
    fig.suptitle(
        f"Moving-target experiment (§4.4), {what}: h = {c.horizon_steps}, "
        f"T = {1e3 * c.step_duration:g} ms, Table 4.2 bounds shaded"
        + ("; hold window in orange" if window is not None else "")
    )
    fig.savefig(path, dpi=90)
