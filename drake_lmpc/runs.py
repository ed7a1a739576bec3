"""Run a cascade diagram in Drake's Simulator and record what a test or a plot needs.

``simulate(diagram, duration, target=..., wrench=..., humans=...)`` fixes or drives the
exported inputs (a constant or a function of time, evaluated every ``input_period``),
advances the simulator and records, at every plant step, the joint state, torques, the
end-effector pose and twist, the MPC's desired pose/twist/acceleration and its status,
the controller status, and every new horizon the MPC computed.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from . import lie
from .arrays import equal
from .mpc import STATUS_FIELDS
from .robot import FRANKA_LIMITS, NQ, FrankaLimits

__all__ = ["RunLog", "RunSummary", "note_simulated", "pose_distance", "prepare_run", "simulate",
           "simulated_diagrams"]  # fmt: skip

# the diagrams simulated inside a ``simulated_diagrams()`` block (None: nobody asks)
_SIMULATED: ContextVar[list | None] = ContextVar("simulated_diagrams", default=None)


@contextmanager
def simulated_diagrams() -> Iterator[list]:
    """Collect, in order and each once, the Diagrams that :func:`simulate` (or another
    loop calling :func:`note_simulated`) runs inside the block: what a run's
    ``diagram.svg`` shows, so the picture is the diagram that ran."""
    seen: list = []
    token = _SIMULATED.set(seen)
    try:
        yield seen
    finally:
        _SIMULATED.reset(token)


def note_simulated(diagram) -> None:
    """Tell an enclosing :func:`simulated_diagrams` block that ``diagram`` is simulated."""
    seen = _SIMULATED.get()
    if seen is not None and not any(d is diagram for d in seen):
        seen.append(diagram)

_HORIZON_AGE = STATUS_FIELDS.index("horizon_age")


@dataclass
class RunLog:
    """Per-step arrays (index i ↔ ``t[i]``) and the list of planned horizons. ``q``,
    ``qd``, ``X`` and ``v`` are the robot's own: the plant's true state where the station
    measures it with noise (its ``true_state``), else the state the controller sees;
    ``v_measured`` is the twist the controller saw (``v`` itself without such noise)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    X: np.ndarray  # (n, 4, 4) end-effector poses
    v: np.ndarray  # (n, 6) body twists
    X_des: np.ndarray
    v_des: np.ndarray
    a_des: np.ndarray
    X_target: np.ndarray
    mpc_status: np.ndarray
    controller_status: np.ndarray
    horizons: list = field(default_factory=list)  # (t_solve, Horizon)
    wall_time: float = 0.0
    summary: RunSummary | None = None
    realtime: dict | None = None  # the LCM bridge's report (LcmBridge.report)
    v_measured: np.ndarray | None = None  # (n, 6); None: v

    def __post_init__(self):
        if self.v_measured is None:
            self.v_measured = self.v

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def realtime_factor(self) -> float:
        return self.duration / self.wall_time if self.wall_time > 0 else float("nan")

    def tracking_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m) and angular (rad) distance of the end effector to the MPC's plan."""
        return pose_distance(self.X, self.X_des)

    def target_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m) and angular (rad) distance of the end effector to the target."""
        return pose_distance(self.X, self.X_target)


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


def pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row by row, the linear (m) and angular (rad) distance between the poses of ``A`` and
    ``B``; NaN in a row where either is not a pose (a refused target was recorded)."""
    lin = np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    ang = np.full(len(A), np.nan)
    for i, (a, b) in enumerate(zip(A, B, strict=True)):
        Pa, Pb = lie.checked_pose(a), lie.checked_pose(b)
        if Pa is None or Pb is None:
            lin[i] = np.nan
            continue
        ang[i] = np.linalg.norm(lie.so3_log(Pa[:3, :3].T @ Pb[:3, :3]))
    return lin, ang


def _as_fn(value) -> Callable[[float], object] | None:
    if value is None or callable(value):
        return value
    return lambda t: value


def _check_period(name: str, value) -> float:
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not (real and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0 seconds, got {value!r}")
    return float(value)


def _vector(name: str, value, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a {n}-vector of numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be a finite {n}-vector, got {value!r}")
    return arr


def _target_value(value):
    """A target as the ``target_pose`` port takes it: a ``RigidTransform`` as it is, or a
    4×4 array made one through :func:`~drake_lmpc.lie.checked_pose`. At run time a value
    that is not a pose is sent as a non-finite one, for the controller to refuse (a
    fault-injection test may send one on purpose; ``RigidTransform`` would drop a wrong
    last row and make it a pose)."""
    if isinstance(value, RigidTransform):
        return value
    M = np.asarray(value, dtype=float)
    if M.shape != (4, 4):
        raise ValueError(f"target must be a RigidTransform or a 4x4 pose, got shape {M.shape}")
    pose = lie.checked_pose(M)
    return RigidTransform(pose) if pose is not None else _REFUSED_TARGET


_REFUSED_TARGET = RigidTransform()
_REFUSED_TARGET.set_translation([math.nan] * 3)


HORIZON_MODES = ("all", "none")


@dataclass
class RunSummary:
    """Extremes over every plant step of a run, whatever was recorded: the most a joint
    velocity and a torque reached as a share of their limits, the fastest torque change,
    the steps with a non-finite state or torque. ``*_unpushed``: only over the steps at
    least ``settle_s`` after any external wrench (a push imposes motion the controller
    cannot prevent)."""

    steps: int = 0
    nonfinite_steps: int = 0
    max_qd_ratio: float = 0.0
    max_qd_ratio_unpushed: float = 0.0
    max_tau_ratio: float = 0.0
    max_tau_rate: float = 0.0  # N·m/s: the largest torque step over one control period
    settle_s: float = 0.5
    record_s: float = 0.0  # wall seconds spent recording (the cost of the log itself)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def step_extremes(x, tau, tau_prev, dt, unpushed, qd_max, tau_max, extremes) -> None:
    """Fold one plant step into ``extremes`` = [max |q̇|/q̇_M, the same over unpushed steps,
    max |τ|/τ_M, max |Δτ|/Δt, non-finite steps] (numpy; :func:`_step_extremes` is the
    compiled twin the recorder calls every step)."""
    if not (np.isfinite(x).all() and np.isfinite(tau).all()):
        extremes[4] += 1
        return
    r = np.max(np.abs(x[NQ:]) / qd_max)
    extremes[0] = max(extremes[0], r)
    if unpushed:
        extremes[1] = max(extremes[1], r)
    extremes[2] = max(extremes[2], np.max(np.abs(tau) / tau_max))
    if dt > 0:
        extremes[3] = max(extremes[3], np.max(np.abs(tau - tau_prev)) / dt)


@njit(cache=True)
def _step_extremes(x, tau, tau_prev, dt, unpushed, qd_max, tau_max, extremes) -> None:
    """:func:`step_extremes` in one compiled call."""
    n = tau.shape[0]
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            extremes[4] += 1
            return
    for i in range(n):
        if not math.isfinite(tau[i]):
            extremes[4] += 1
            return
    r = 0.0
    tr = 0.0
    rate = 0.0
    for i in range(n):
        r = max(r, abs(x[n + i]) / qd_max[i])
        tr = max(tr, abs(tau[i]) / tau_max[i])
        if dt > 0:
            rate = max(rate, abs(tau[i] - tau_prev[i]) / dt)
    extremes[0] = max(extremes[0], r)
    if unpushed:
        extremes[1] = max(extremes[1], r)
    extremes[2] = max(extremes[2], tr)
    extremes[3] = max(extremes[3], rate)


class _Buffers:
    """Preallocated rows (growing by doubling if a run records more than planned), filled
    at allocation so that their memory is the process's from the start."""

    def __init__(self, shapes: dict[str, tuple], rows: int):
        self.n = 0
        self.data = {k: np.full((rows, *shape), np.nan) for k, shape in shapes.items()}

    def row(self) -> int:
        if self.n == len(self.data["t"]):
            self.data = {
                k: np.concatenate((a, np.empty_like(a))) for k, a in self.data.items()
            }
        self.n += 1
        return self.n - 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: a[: self.n].copy() for k, a in self.data.items()}


_TRUE = ("state", "ee_pose", "ee_twist")  # recorded from the true_* ports where they exist


def control_period(diagram, bridge=None) -> float:
    """The period at which the diagram's torque changes: the LCM bridge's, or the simulated
    station's plant step (0 when the diagram has neither)."""
    if bridge is not None:
        return float(bridge.period)
    if diagram.HasSubsystemNamed("station"):
        station = diagram.GetSubsystemByName("station")
        if station.HasSubsystemNamed("plant"):
            return float(station.GetSubsystemByName("plant").time_step())
    return 0.0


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
    horizons: str | int = "all",
    limits: FrankaLimits = FRANKA_LIMITS,
    bridge=None,
) -> RunLog:
    """Advance ``diagram`` (a cascade from :mod:`drake_lmpc.diagram`) by ``duration`` s.

    ``target`` (RigidTransform or 4×4 pose), ``wrench`` (6) and ``humans`` (3k) are
    constants, checked here (a ``ValueError`` names what is wrong), or functions of time,
    written to the exported inputs every ``input_period`` (their values go to the
    controller as they are: it refuses what is not valid). Rows are recorded every
    ``record_period``; ``horizons`` keeps every new horizon (``"all"``), none
    (``"none"``) or every k-th (an integer k): with a long ``record_period`` and
    ``"none"`` a long run keeps little beyond its :class:`RunSummary`, which covers every
    plant step against ``limits``.

    ``bridge``: an :class:`~drake_lmpc.station.realtime.LcmBridge` when ``diagram`` is a
    controller on the LCM station: it steps one control period at a time, the wrench
    goes to the bridge's driver, rows are recorded after each command is published (off
    the latency path) and the log's ``realtime`` holds the bridge's report.
    """
    duration = _check_period("duration", duration)
    input_period = _check_period("input_period", input_period)
    record_period = _check_period("record_period", record_period)
    if horizons not in HORIZON_MODES and not (
        isinstance(horizons, int) and not isinstance(horizons, bool) and horizons >= 1
    ):
        raise ValueError(f"horizons must be 'all', 'none' or an integer >= 1, got {horizons!r}")
    stride = {"all": 1, "none": 0}.get(horizons, horizons)
    ports = {"target_pose": diagram.GetInputPort("target_pose")}
    if bridge is None:
        ports["external_wrench"] = diagram.GetInputPort("external_wrench")
    else:
        input_period = bridge.period
    has_humans = diagram.HasInputPort("human_positions")
    if has_humans:
        ports["human_positions"] = diagram.GetInputPort("human_positions")
    n_humans = ports["human_positions"].size() if has_humans else 0
    if not callable(target):
        target = lie.to_rigid_transform(target, "target")
    if wrench is not None and not callable(wrench):
        wrench = _vector("wrench", wrench, 6)
    if humans is not None and not callable(humans):
        if not has_humans:
            raise ValueError("humans given, but the diagram has no human_positions input")
        humans = _vector("humans", humans, n_humans)

    # constants are written once; functions of time every input_period
    varying = bridge is not None or any(callable(v) for v in (target, wrench, humans))
    target_fn, wrench_fn, humans_fn = _as_fn(target), _as_fn(wrench), _as_fn(humans)
    if wrench_fn is None:
        wrench_fn = _as_fn(np.zeros(6))
    if has_humans and humans_fn is None:
        humans_fn = _as_fn(np.full(n_humans, 1e3))  # nobody near
    sim = simulator if simulator is not None else Simulator(diagram)
    note_simulated(diagram)
    ctx = sim.get_mutable_context()
    summary = RunSummary()
    pushed = {"t": -np.inf}

    written: dict = {}  # the values last written to each port (as arrays)

    def fix(name, value, array):
        """``value`` into the port ``name`` unless it holds it already: a value written
        again would only invalidate what depends on it (a period's work, with a bridge)."""
        last = written.get(name)
        if last is None or not equal(last, array):
            ports[name].FixValue(ctx, value)
            written[name] = array.copy()

    def write_inputs(t):
        X_t = _target_value(target_fn(t))
        fix("target_pose", X_t, X_t.GetAsMatrix34())
        w = np.asarray(wrench_fn(t), dtype=float)
        if np.any(w != 0):
            pushed["t"] = t
        if bridge is None:
            fix("external_wrench", w, w)
        else:
            bridge.apply_wrench(w)
        if has_humans:
            h = np.asarray(humans_fn(t), dtype=float)
            fix("human_positions", h, h)

    truth = diagram.HasOutputPort("true_state")  # a noisy sensor: judge the plant itself
    out = {
        n: diagram.GetOutputPort(f"true_{n}" if truth and n in _TRUE else n)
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
    if truth:
        out["measured_twist"] = diagram.GetOutputPort("ee_twist")
    n_mpc, n_ctrl = out["mpc_status"].size(), out["controller_status"].size()
    shapes = {
        "t": (), "q": (NQ,), "qd": (NQ,), "tau": (NQ,), "X": (4, 4), "v": (6,),
        "X_des": (4, 4), "v_des": (6,), "a_des": (6,), "X_target": (4, 4),
        "mpc": (n_mpc,), "ctrl": (n_ctrl,),
    }  # fmt: skip
    if truth:
        shapes["v_meas"] = (6,)
    buf = _Buffers(shapes, int(duration / record_period) + 2)
    kept: list = []
    last = {"hz": None, "rec": -np.inf, "tau": None, "t": None, "new": 0}
    qd_max, tau_max = limits.qd_max, limits.tau_max

    # [max qd ratio, max qd ratio unpushed, max tau ratio, max tau rate, non-finite steps]
    extremes = np.zeros(5)
    tick = control_period(diagram, bridge)

    def check(t, x, tau):
        summary.steps += 1
        unpushed = t - pushed["t"] >= summary.settle_s
        prev = last["tau"] if last["tau"] is not None else tau
        # the torque changes once a control period: a step seen by a call between two
        # periods (an input written mid-period) is still one period's step
        dt = max(t - last["t"], tick) if last["t"] is not None else 0.0
        _step_extremes(x, tau, prev, dt, unpushed, qd_max, tau_max, extremes)

    def record(context):
        started = time.perf_counter()
        _record(context)
        summary.record_s += time.perf_counter() - started
        return EventStatus.Succeeded()

    def _record(context):
        t = context.get_time()
        x = out["state"].Eval(context)
        tau = out["torque"].Eval(context)
        if last["t"] is None or t > last["t"]:
            check(t, x, tau)
            last["tau"], last["t"] = tau.copy(), t
        if stride:
            hz = out["horizon"].Eval(context)
            if hz is not last["hz"]:
                last["hz"] = hz
                if last["new"] % stride == 0:
                    age = out["mpc_status"].Eval(context)[_HORIZON_AGE]
                    kept.append((t - age, hz))
                last["new"] += 1
        if t - last["rec"] < record_period - 1e-9:
            return
        last["rec"] = t
        i = buf.row()
        d = buf.data
        d["t"][i] = t
        d["q"][i] = x[:NQ]
        d["qd"][i] = x[NQ:]
        d["tau"][i] = tau
        d["X"][i] = out["ee_pose"].Eval(context).GetAsMatrix4()
        d["v"][i] = out["ee_twist"].Eval(context)
        if truth:
            d["v_meas"][i] = out["measured_twist"].Eval(context)
        d["X_des"][i] = out["desired_pose"].Eval(context).GetAsMatrix4()
        d["v_des"][i] = out["desired_twist"].Eval(context)
        d["a_des"][i] = out["desired_acceleration"].Eval(context)
        d["X_target"][i] = ports["target_pose"].Eval(context).GetAsMatrix4()
        d["mpc"][i] = out["mpc_status"].Eval(context)
        d["ctrl"][i] = out["controller_status"].Eval(context)

    def after_command(context):
        """With a bridge: the row, and the inputs of the next period, written once the
        command is out (off the status-to-command path)."""
        record(context)
        if varying:
            write_inputs(context.get_time())

    t0 = ctx.get_time()
    write_inputs(t0)
    if bridge is None:
        sim.set_monitor(record)
    step = input_period if varying else min(max(duration / 100, input_period), 0.1)
    n = max(int(round(duration / step)), 1)
    try:
        if bridge is not None:
            bridge.start(sim)
        sim.Initialize()
        if bridge is not None:  # the period at t0: its events, the first command (zero)
            bridge.cycle(0.0, sim, after_publish=after_command)

        wall = time.perf_counter()
        for i in range(1, n + 1):
            # with a bridge, on the periods' own times k·T (Drake's event times), so that
            # each advance takes exactly one period's events
            t = t0 + (i * step if bridge is not None else i * duration / n)
            sim.AdvanceTo(t)
            if bridge is not None:
                bridge.cycle(t - t0, sim, after_publish=after_command)
            elif varying:
                write_inputs(t)
            if progress is not None:
                progress(t - t0)
    finally:
        sim.clear_monitor()
        if bridge is not None:
            bridge.stop()
    wall = time.perf_counter() - wall
    (summary.max_qd_ratio, summary.max_qd_ratio_unpushed, summary.max_tau_ratio,
     summary.max_tau_rate) = (float(v) for v in extremes[:4])  # fmt: skip
    summary.nonfinite_steps = int(extremes[4])
    stack = buf.arrays()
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
        horizons=kept,
        wall_time=wall,
        summary=summary,
        realtime=None if bridge is None else bridge.report(),
        v_measured=stack.get("v_meas"),  # None: the recorded twist is the measured one
    )
