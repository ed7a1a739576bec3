"""Metrics and figures of a run that requests one target pose after another.

Shared by :mod:`~drake_lmpc.scenarios.back_and_forth` and
:mod:`~drake_lmpc.scenarios.velocity_cascade`. A *request* is a time window
``[start_s, end_s)`` during which the target input holds one pose; per request:

- ``reach_time_s``: from the request until the end effector first comes within
  ``reach_tol_m`` and ``reach_tol_rad`` of the target (position error (5.83), orientation
  error (5.84)); ``None`` if it does not within the window;
- ``final_error_mm`` / ``final_error_rad``: the errors at the end of the window;
- ``peak_twist_ratio`` / ``peak_planned_twist_ratio``: per body-twist component
  ``[v; ω]``, the largest ``|v_i| / v_max,i`` of the measured and of the MPC's planned
  twist (≤ 1 means within the MPC's box, Table 4.2 or 5.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Request", "plot_requests", "request_metrics"]


@dataclass(frozen=True)
class Request:
    """One target pose requested over ``[start_s, end_s)``."""

    label: str
    start_s: float
    end_s: float
    pose: object = None  # 4×4; None: the logged target input

    def errors(self, log, m) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and orientation (rad) errors of ``log``'s samples ``m`` to this
        request's pose. The logged target input lags a request by one input period, so
        the request's own pose is used when it is known."""
        from drake_lmpc.runs import pose_distance

        if self.pose is None:
            el, ea = log.target_error()
            return el[m], ea[m]
        X = np.asarray(self.pose, dtype=float)
        return pose_distance(log.X[m], np.broadcast_to(X, (int(m.sum()), 4, 4)))


def request_metrics(log, requests, v_max, reach_tol_m: float, reach_tol_rad: float) -> list:
    """One dict per request that the run reached (see the module doc)."""
    v_max = np.asarray(v_max, dtype=float)
    out = []
    for r in requests:
        m = (log.t >= r.start_s) & (log.t < r.end_s)
        if not m.any():
            break
        t = log.t[m]
        el, ea = r.errors(log, m)
        ok = (el <= reach_tol_m) & (ea <= reach_tol_rad)
        reached = bool(ok.any())
        out.append(
            {
                "target": r.label,
                "requested_at_s": float(r.start_s),
                "window_end_s": float(t[-1]),
                "reached": reached,
                "reach_time_s": float(t[np.argmax(ok)] - r.start_s) if reached else None,
                "final_error_mm": float(1e3 * el[-1]),
                "final_error_rad": float(ea[-1]),
                "peak_twist_ratio": [float(x) for x in (np.abs(log.v[m]) / v_max).max(axis=0)],
                "peak_planned_twist_ratio": [
                    float(x) for x in (np.abs(log.v_des[m]) / v_max).max(axis=0)
                ],
            }
        )
    return out


def summary(reqs: list) -> dict:
    """Worst values over the requests."""
    times = [r["reach_time_s"] for r in reqs if r["reach_time_s"] is not None]
    return {
        "requests": len(reqs),
        "reached": int(sum(r["reached"] for r in reqs)),
        "max_reach_time_s": max(times) if times else None,
        "max_final_error_mm": max((r["final_error_mm"] for r in reqs), default=None),
        "max_final_error_rad": max((r["final_error_rad"] for r in reqs), default=None),
        "peak_twist_ratio": max((max(r["peak_twist_ratio"]) for r in reqs), default=None),
        "peak_planned_twist_ratio": max(
            (max(r["peak_planned_twist_ratio"]) for r in reqs), default=None
        ),
    }




def plot_requests(path: Path, log, requests, v_max, title: str) -> None:
    """Target error (a: position, b: orientation) and body twist (c: linear, d: angular,
    the MPC's box shaded, planned twist dotted), request times dashed."""
    from drake_lmpc.experiments.figures import XYZ_COLORS, figure
    from drake_lmpc.experiments.metrics import target_error_components

    t = log.t
    lin, ang = target_error_components(log)
    el, ea = log.target_error()
    v_max = np.asarray(v_max, dtype=float)
    fig, ax = figure(4, 1, (10, 11), sharex=True)
    for k in range(3):
        ax[0, 0].plot(t, 1e3 * lin[:, k], color=XYZ_COLORS[k], lw=1.0, label="xyz"[k])
        ax[1, 0].plot(t, ang[:, k], color=XYZ_COLORS[k], lw=1.0, label="xyz"[k])
        for row, off in ((2, 0), (3, 3)):
            ax[row, 0].plot(t, log.v[:, off + k], color=XYZ_COLORS[k], lw=1.0, label="xyz"[k])
            ax[row, 0].plot(t, log.v_des[:, off + k], color=XYZ_COLORS[k], lw=0.8, ls=":")
    ax[0, 0].plot(t, 1e3 * el, color="k", lw=0.8, label="norm")
    ax[1, 0].plot(t, ea, color="k", lw=0.8, label="norm")
    for row, off in ((2, 0), (3, 3)):
        b = float(v_max[off])
        ax[row, 0].axhspan(-b, b, color="0.85", alpha=0.5, lw=0)
        for sgn in (-1, 1):
            ax[row, 0].axhline(sgn * b, color="0.4", lw=0.7, ls="--")
    titles = [
        ("(a) target position error p_t − p (5.83)", "mm"),
        ("(b) target orientation error log(Rᵀ R_t) (5.84)", "rad"),
        ("(c) linear body twist, MPC box shaded (dotted: planned)", "m/s"),
        ("(d) angular body twist, MPC box shaded (dotted: planned)", "rad/s"),
    ]
    for a, (name, unit) in zip(ax[:, 0], titles, strict=True):
        a.set_title(name, fontsize=10, loc="left")
        a.set_ylabel(unit)
        a.grid(alpha=0.3)
        for r in requests[1:]:
            if r.start_s < t[-1]:
                a.axvline(r.start_s, color="k", ls="--", lw=0.7)
        a.legend(fontsize=7, ncol=4, loc="upper right")
    ax[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
