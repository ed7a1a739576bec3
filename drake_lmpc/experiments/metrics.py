"""Metrics shared by the scenarios and studies: limit excess, settle time, statistics,
the horizons' arrays and the MPC's failure count."""

from __future__ import annotations

import numpy as np

from drake_lmpc import lie

__all__ = ["VIOLATION_TOL", "horizon_arrays", "limit_excess", "mpc_failures", "settle_time",
           "joint_limit_margin", "judge", "plan_lead", "stats",
           "target_error_components"]  # fmt: skip

VIOLATION_TOL = 1e-6  # a planned value over its bound by less than this is round-off


def stats(x: np.ndarray, scale: float = 1.0) -> dict:
    """``{"max", "mean"}`` of ``scale · x`` (None for no samples)."""
    if x.size == 0:
        return {"max": None, "mean": None}
    return {"max": float(scale * x.max()), "mean": float(scale * x.mean())}


def limit_excess(values, bound) -> float:
    """``max |y_i| / y_max,i − 1`` over every row of ``values`` (last axis: the components
    of ``bound``): ≤ 0 when every value is within its bound; −1 for no rows or no bound."""
    if bound is None:
        return -1.0
    b = np.asarray(bound, dtype=float)
    v = np.asarray(values, dtype=float)
    if b.ndim == 1:
        v = v.reshape(-1, b.size)
    if v.size == 0:
        return -1.0
    return float(np.max(np.abs(v) / b) - 1.0)


def settle_time(t, lin, ang=None, lin_tol: float = 1e-3, ang_tol: float = 1e-2):
    """``(reach, settle)`` of an error signal: the first time within ``lin_tol`` (m) and
    ``ang_tol`` (rad), None if never, and the time after which it stays within them to
    the end of ``t``, None if it is outside at the end."""
    t = np.asarray(t, dtype=float)
    out = np.asarray(lin) > lin_tol
    if ang is not None:
        out = out | (np.asarray(ang) > ang_tol)
    inside = np.flatnonzero(~out)
    reach = float(t[inside[0]]) if inside.size else None
    if out[-1]:
        return reach, None
    bad = np.flatnonzero(out)
    return reach, float(t[0]) if bad.size == 0 else float(t[bad[-1] + 1])


def horizon_arrays(log) -> dict:
    """The solved horizons of a run as arrays: their times and (n, h, 6) twists,
    accelerations and jerks."""
    ok = [(t, hz) for t, hz in log.horizons if hz.ok]
    if not ok:
        empty = np.zeros((0, 1, 6))
        return {"t": np.zeros(0), "twists": empty, "acc": empty, "jerks": empty}
    return {
        "t": np.array([t for t, _ in ok]),
        "twists": np.array([hz.twists for _, hz in ok]),
        "acc": np.array([hz.accelerations for _, hz in ok]),
        "jerks": np.array([hz.jerks for _, hz in ok]),
    }


def mpc_failures(log) -> int:
    """The MPC's failed solves over a run (its status's running count)."""
    from drake_lmpc.mpc import STATUS_FIELDS

    return int(log.mpc_status[-1, STATUS_FIELDS.index("total_failures")])


def target_error_components(log) -> tuple[np.ndarray, np.ndarray]:
    """``p_t − p`` (world, m) and ``log(Rᵀ R_t)`` (body, rad) at each recorded step."""
    lin = log.X_target[:, :3, 3] - log.X[:, :3, 3]
    ang = np.array(
        [
            lie.so3_log(X[:3, :3].T @ Xt[:3, :3], checked=False)
            for X, Xt in zip(log.X, log.X_target, strict=True)
        ]  # fmt: skip
    )
    return lin, ang


def judge(values: dict, aims: dict, slack: dict | None = None) -> dict:
    """Each value against its aim (an upper bound, loosened by ``slack[name]``, e.g. the
    MPC's acceptance tolerance): ``{name: {"value", "aim", "met"}, "all_met"}``; a value
    that was not measured (None) counts as met."""
    slack = slack or {}
    out = {}
    for k, v in values.items():
        met = True if v is None else bool(v <= aims[k] + slack.get(k, 0.0))
        out[k] = {"value": v, "aim": aims[k], "met": met}
    out["all_met"] = all(e["met"] for e in out.values())
    return out


def joint_limit_margin(q) -> np.ndarray:
    """Each joint's distance to its nearer (full) limit of Table 5.4, rad; (T, 7)."""
    from drake_lmpc.robot import FRANKA_LIMITS as L

    q = np.asarray(q, dtype=float)
    return np.minimum(q - L.q_min, L.q_max - q)


def plan_lead(log) -> tuple[np.ndarray, np.ndarray]:
    """Per solved horizon: its time and the distance (m) from its first to its last knot."""
    ok = [(t, hz) for t, hz in log.horizons if hz.ok]
    if not ok:
        return np.zeros(0), np.zeros(0)
    t = np.array([a for a, _ in ok])
    d = np.array([np.linalg.norm(hz.poses[-1][:3, 3] - hz.poses[0][:3, 3]) for _, hz in ok])
    return t, d
