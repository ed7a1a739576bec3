"""Back and forth between two poses on the chapter-4 cascade (thesis §5.4.7, Fig 5.13).

The motion of the joint-velocity experiments of §5.4.7 without the modulation: the Panda
starts at home (pose ``A``, the home TCP pose) and the target alternates ``B, A, B, …``,
each held ``hold_s`` seconds, for ``moves`` requests. Two variants, as in the thesis:
``translation`` (``B`` is ``A`` moved by ``displacement``, Fig 5.13) and
``reorientation`` (``B`` is also turned by the world rotation vector ``rotation``,
Fig 5.14's motion). The cascade is :func:`drake_lmpc.diagram.build_cascade` with the
MPC's Cartesian limits from Table 5.3 and T = 100 ms (Table 5.2), as the thesis's ch. 5
experiments (``limits="table_5_3"``, default) or Table 4.2's (``"table_4_2"``); with
``capacity_sets`` the analyzer also feeds the twist and acceleration capacity polytopes
(5.15, 5.91).

Metrics per variant (:mod:`drake_lmpc.scenarios.target_sequence`): per request the reach
time (within ``reach_tol_m`` and ``reach_tol_rad``), the final errors and the peak
measured and planned twist over the MPC's bounds; their worst values; MPC failures.

Figures: ``fig_5_13_back_and_forth_translation.png`` and
``fig_5_13_back_and_forth_reorientation.png``: target errors and twists against bounds.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from drake_lmpc.config import require_positive
from drake_lmpc.experiments.protocol import cascade_diagram, plain_run, span
from drake_lmpc.experiments.robot import OnRobot, on_robot, source
from drake_lmpc.runs import prepare_run
from drake_lmpc.scenarios.target_sequence import Request, plot_requests, request_metrics, summary

__all__ = [
    "LIMITS",
    "VARIANTS",
    "BackAndForthScenario",
    "cascade_config",
    "poses",
    "run_back_and_forth",
]

VARIANTS = ("translation", "reorientation")
LIMITS = ("table_5_3", "table_4_2")


@dataclass(frozen=True)
class BackAndForthScenario(OnRobot):
    """Two poses, how long each is requested and how often (see the module doc).

    ``displacement`` (m) and ``rotation`` (rad, a world rotation vector applied to the
    home orientation, reorientation variant only) define ``B`` from the home pose ``A``.
    """

    hold_s: float = 2.0
    moves: int = 4
    displacement: tuple = (0.0, 0.3, -0.1)
    rotation: tuple = (0.0, 0.0, 0.6)
    variants: tuple = VARIANTS
    limits: str = "table_5_3"
    capacity_sets: bool = False
    reach_tol_m: float = 2e-3
    reach_tol_rad: float = 0.01

    def __post_init__(self):
        require_positive(self, "hold_s", "reach_tol_m", "reach_tol_rad")
        if isinstance(self.moves, bool) or not isinstance(self.moves, int) or self.moves < 1:
            raise ValueError(f"moves must be an integer >= 1, got {self.moves!r}")
        for name in ("displacement", "rotation"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"{name} must be a finite 3-vector, got {getattr(self, name)!r}")
        if float(np.linalg.norm(self.displacement)) > 0.5:
            raise ValueError(
                f"displacement must be at most 0.5 m long (within reach), got {self.displacement!r}"
            )
        if float(np.linalg.norm(self.rotation)) > math.pi / 2:
            raise ValueError(f"rotation must be at most pi/2 rad, got {self.rotation!r}")
        if not self.variants or any(v not in VARIANTS for v in self.variants):
            raise ValueError(f"variants must be a non-empty subset of {VARIANTS}")
        if self.limits not in LIMITS:
            raise ValueError(f"limits must be one of {LIMITS}, got {self.limits!r}")

    @property
    def duration_s(self) -> float:
        """Simulated seconds per variant."""
        return self.hold_s * self.moves

    def requests(self, variant: str, duration: float | None = None) -> list[Request]:
        end = self.duration_s if duration is None else min(duration, self.duration_s)
        A, B = poses(self, variant)
        out = []
        for k in range(self.moves):
            a = k * self.hold_s
            if a >= end:
                break
            label, X = ("B", B) if k % 2 == 0 else ("A", A)
            out.append(Request(label, a, min(a + self.hold_s, end), X))
        return out


def poses(s, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (the home TCP pose) and ``B`` (A moved by ``s.displacement``, and turned by
    ``s.rotation`` in the ``"reorientation"`` variant) as 4×4 arrays; ``s`` is any
    scenario with those two fields (this one, the joint-velocity-modulation one)."""
    from drake_lmpc import lie
    from drake_lmpc.robot import HOME_Q, PandaKinematics

    A = PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()
    B = A.copy()
    B[:3, 3] += np.asarray(s.displacement, dtype=float)
    if variant == "reorientation":
        B[:3, :3] = lie.so3_exp(np.asarray(s.rotation, dtype=float)) @ A[:3, :3]
    return A, B


def cascade_config(s: BackAndForthScenario):
    """The :class:`~drake_lmpc.diagram.CascadeConfig` of this scenario."""
    from drake_lmpc.diagram import CascadeConfig
    from drake_lmpc.presets import chapter4_mpc, chapter5_mpc
    from drake_lmpc.workspace import AccelerationCapacity, TwistCapacity

    mpc = chapter5_mpc() if s.limits == "table_5_3" else chapter4_mpc()
    sources = (TwistCapacity(), AccelerationCapacity()) if s.capacity_sets else ()
    return CascadeConfig(mpc=mpc, workspace_sources=sources)


def _run_variant(s, variant, duration, progress, meshcat):
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import build_cascade
    from drake_lmpc.runs import simulate

    A, B = (RigidTransform(X) for X in poses(s, variant))
    cfg, realism = on_robot(cascade_config(s), s)
    diagram = build_cascade(cfg, meshcat=meshcat, realism=realism)

    def target(t):
        return B if int(t / s.hold_s) % 2 == 0 else A

    log = simulate(diagram, duration, target, simulator=Simulator(diagram), progress=progress)
    return log, cfg


def run_back_and_forth(
    out_dir,
    *,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    scenario: BackAndForthScenario | None = None,
    meshcat=None,
    figures: bool = True,
) -> dict:
    """Run each variant for ``duration`` s (default: ``hold_s · moves``), write
    ``metrics.json`` and one figure per variant to ``out_dir``; return the metrics.
    ``progress`` gets the simulated time summed over the variants; ``meshcat`` (if any)
    shows the first variant."""
    from drake_lmpc.mpc import STATUS_FIELDS

    started = time.perf_counter()
    s = scenario if scenario is not None else BackAndForthScenario()
    out, total = prepare_run(out_dir, duration, s.duration_s)
    metrics = {
        "experiment": "back-and-forth",
        "thesis": "section 5.4.7, Fig 5.13 (translation) and Fig 5.14 (re-orientation) motions",
        "duration_s": float(total),
        "variants": {},
        "scenario": asdict(s),
    }
    for k, variant in enumerate(s.variants):
        requests = s.requests(variant, total)
        prog = None if progress is None else (lambda t, k=k: progress(k * total + t))
        log, cfg = _run_variant(s, variant, total, prog, meshcat if k == 0 else None)
        reqs = request_metrics(log, requests, cfg.mpc.v_max, s.reach_tol_m, s.reach_tol_rad)
        fails = log.mpc_status[:, STATUS_FIELDS.index("total_failures")]
        metrics["variants"][variant] = {
            "requests": reqs,
            "summary": summary(reqs),
            "mpc_failures": int(fails[-1]) if fails.size else 0,
            "realtime_factor": float(log.realtime_factor),
        }
        if figures:
            plot_requests(
                out / f"fig_5_13_back_and_forth_{variant}.png",
                log,
                requests,
                cfg.mpc.v_max,
                f"Back and forth ({variant}), §5.4.7 (Fig 5.13): every {s.hold_s:g} s, "
                f"limits {s.limits.replace('_', ' ')}",
            )
    c = cfg.mpc
    metrics["config"] = {
        "mpc": {
            "horizon_steps": c.horizon_steps,
            "step_duration_s": c.step_duration,
            "v_max": [float(v) for v in np.asarray(c.v_max)],
            "a_max": [float(v) for v in np.asarray(c.a_max)],
            "j_max": None if c.j_max is None else [float(v) for v in np.asarray(c.j_max)],
            "limits_source": source("Table 5.3" if s.limits == "table_5_3" else "Table 4.2",
                                    s.mpc, "v_max", "a_max", "j_max"),  # fmt: skip
        },
        "workspace_sources": [type(x).__name__ for x in cfg.workspace_sources],
    }
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


# --------------------------------------------------------------------------- the protocol

run_experiment = plain_run(run_back_and_forth)
experiment_diagram = cascade_diagram(cascade_config)


def simulated_seconds(s, duration) -> float:
    return span(s.duration_s, duration) * len(s.variants)
