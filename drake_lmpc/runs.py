"""Run a cascade diagram in Drake's Simulator and record what a test or a plot needs.

``simulate(diagram, duration, target=..., wrench=..., humans=...)`` fixes or drives the
exported inputs (a constant or a function of time, evaluated every ``input_period``),
advances the simulator and records, at every plant step, the joint state, torques, the
end-effector pose and twist, the MPC's desired pose/twist/acceleration and its status,
the controller status, and every new horizon the MPC computed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from . import lie
from .robot import NQ

__all__ = ["RunLog", "prepare_run", "simulate"]


@dataclass
class RunLog:
    """Per-step arrays (index i ↔ ``t[i]``) and the list of planned horizons."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    X: np.ndarray  # (n, 4, 4) measured end-effector poses
    v: np.ndarray  # (n, 6) measured body twists
    X_des: np.ndarray
    v_des: np.ndarray
    a_des: np.ndarray
    X_target: np.ndarray
    mpc_status: np.ndarray
    controller_status: np.ndarray
    horizons: list = field(default_factory=list)  # (t_solve, Horizon)
    wall_time: float = 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def realtime_factor(self) -> float:
        return self.duration / self.wall_time if self.wall_time > 0 else float("nan")

    def tracking_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m) and angular (rad) distance of the end effector to the MPC's plan."""
        return _pose_distance(self.X, self.X_des)

    def target_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m) and angular (rad) distance of the end effector to the target."""
        return _pose_distance(self.X, self.X_target)


def prepare_run(out_dir, duration: float | None, full_s: float) -> tuple[Path, float]:
    """A scenario run's output folder (created) and simulated span: ``duration`` seconds
    (finite and > 0, else a ValueError naming it) capped at the scenario's ``full_s``, or
    all of it when ``duration`` is None."""
    if duration is not None and not (
        isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0
    ):
        raise ValueError(f"duration must be finite and > 0 seconds, got {duration!r}")
    total = full_s if duration is None else min(float(duration), full_s)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out, total


def _pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lin = np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    ang = np.array(
        [np.linalg.norm(lie.so3_log(a[:3, :3].T @ b[:3, :3])) for a, b in zip(A, B, strict=True)]
    )
    return lin, ang


def _as_fn(value) -> Callable[[float], object] | None:
    if value is None or callable(value):
        return value
    return lambda t: value


def simulate(
    diagram,
    duration: float,
    target,
    wrench=None,
    humans=None,
    input_period: float = 1e-3,
    record_period: float = 1e-3,
    simulator: Simulator | None = None,
    progress: Callable[[float], None] | None = None,
) -> RunLog:
    """Advance ``diagram`` (a cascade from :mod:`drake_lmpc.diagram`) by ``duration`` s.

    ``target`` (RigidTransform), ``wrench`` (6) and ``humans`` (3k) are constants or
    functions of time; they are written to the exported inputs every ``input_period``.
    """
    # constants are written once; functions of time every input_period
    varying = any(callable(v) for v in (target, wrench, humans))
    target_fn, wrench_fn, humans_fn = _as_fn(target), _as_fn(wrench), _as_fn(humans)
    if wrench_fn is None:
        wrench_fn = _as_fn(np.zeros(6))
    sim = simulator if simulator is not None else Simulator(diagram)
    ctx = sim.get_mutable_context()
    ports = {n: diagram.GetInputPort(n) for n in ("target_pose", "external_wrench")}
    has_humans = diagram.HasInputPort("human_positions")
    if has_humans:
        ports["human_positions"] = diagram.GetInputPort("human_positions")
        if humans_fn is None:
            humans_fn = _as_fn(np.full(ports["human_positions"].size(), 1e3))

    def write_inputs(t):
        ports["target_pose"].FixValue(ctx, target_fn(t))
        ports["external_wrench"].FixValue(ctx, np.asarray(wrench_fn(t), dtype=float))
        if has_humans:
            ports["human_positions"].FixValue(ctx, np.asarray(humans_fn(t), dtype=float))

    out = {
        n: diagram.GetOutputPort(n)
        for n in (
            "state",
            "torque",
            "ee_pose",
            "ee_twist",
            "desired_pose",
            "desired_twist",
            "desired_acceleration",
            "mpc_status",
            "horizon",
            "controller_status",
        )
    }
    rows: dict[str, list] = {
        k: []
        for k in (
            "t",
            "q",
            "qd",
            "tau",
            "X",
            "v",
            "X_des",
            "v_des",
            "a_des",
            "X_target",
            "mpc",
            "ctrl",
        )
    }
    horizons: list = []
    last = {"hz": None, "rec": -np.inf}

    def record(context):
        t = context.get_time()
        if t - last["rec"] < record_period - 1e-9:
            return EventStatus.Succeeded()
        last["rec"] = t
        x = out["state"].Eval(context)
        rows["t"].append(t)
        rows["q"].append(x[:NQ].copy())
        rows["qd"].append(x[NQ:].copy())
        rows["tau"].append(out["torque"].Eval(context).copy())
        rows["X"].append(out["ee_pose"].Eval(context).GetAsMatrix4())
        rows["v"].append(out["ee_twist"].Eval(context).copy())
        rows["X_des"].append(out["desired_pose"].Eval(context).GetAsMatrix4())
        rows["v_des"].append(out["desired_twist"].Eval(context).copy())
        rows["a_des"].append(out["desired_acceleration"].Eval(context).copy())
        rows["X_target"].append(ports["target_pose"].Eval(context).GetAsMatrix4())
        status = out["mpc_status"].Eval(context).copy()
        rows["mpc"].append(status)
        rows["ctrl"].append(out["controller_status"].Eval(context).copy())
        hz = out["horizon"].Eval(context)
        if hz is not last["hz"]:
            horizons.append((t - status[5], hz))
            last["hz"] = hz
        return EventStatus.Succeeded()

    t0 = ctx.get_time()
    write_inputs(t0)
    sim.set_monitor(record)
    sim.Initialize()
    wall = time.perf_counter()
    step = input_period if varying else min(max(duration / 100, input_period), 0.1)
    n = max(int(round(duration / step)), 1)
    for i in range(1, n + 1):
        t = t0 + i * duration / n
        sim.AdvanceTo(t)
        if varying:
            write_inputs(t)
        if progress is not None:
            progress(t - t0)
    wall = time.perf_counter() - wall
    sim.clear_monitor()
    stack = {k: np.array(v) for k, v in rows.items()}
    return RunLog(
        t=stack["t"],
        q=stack["q"],
        qd=stack["qd"],
        tau=stack["tau"],
        X=stack["X"],
        v=stack["v"],
        X_des=stack["X_des"],
        v_des=stack["v_des"],
        a_des=stack["a_des"],
        X_target=stack["X_target"],
        mpc_status=stack["mpc"],
        controller_status=stack["ctrl"],
        horizons=horizons,
        wall_time=wall,
    )
