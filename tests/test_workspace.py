"""Workspace sources (human modulation 3.52–3.53, virtual walls 5.64–5.66, viability
5.93–5.95 / App. E) and the WorkspaceAnalyzer's ports, latching and validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_lmpc import lie
from drake_lmpc.mpc import AccelerationMPC, ConstraintSet, MpcConfig, Polyhedron, SolverSettings
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, NQ, PandaDynamics
from drake_lmpc.workspace import (
    ANALYZER_STATUS_FIELDS,
    CartesianLimits,
    HumanVelocityModulation,
    Measurement,
    VirtualWall,
    VirtualWalls,
    WorkspaceAnalyzer,
    capacity,
    modulated_velocity_bound,
    nearest_human_distance,
    reachable,
    stopping_displacement,
    stopping_excursion,
    viable_joint_limits,
    with_factors,
)

STATUS = {name: i for i, name in enumerate(ANALYZER_STATUS_FIELDS)}


@pytest.fixture(scope="module")
def dyn():
    return PandaDynamics()


@pytest.fixture(scope="module")
def home_pose(dyn):
    X, _ = dyn.ee_pose_and_jacobian(np.asarray(HOME_Q))
    return X


def measurement(X, humans=()):
    return Measurement(
        0.0,
        np.zeros(NQ),
        np.zeros(NQ),
        X,
        np.zeros(6),
        np.zeros((6, NQ)),
        np.reshape(humans, (-1, 3)),
    )


# --------------------------------------------------------------------------- (3.52)


def test_modulation_curve_with_the_thesis_values():
    m = HumanVelocityModulation()  # (3.53)
    lin, ang = slice(0, 3), slice(3, 6)
    for d in (0.0, 0.1, 0.2):
        assert np.allclose(m.bound(d), 0.01)
    assert np.allclose(m.bound(1.0), [1, 1, 1, 1.5, 1.5, 1.5])
    assert np.allclose(m.bound(7.0), [1, 1, 1, 1.5, 1.5, 1.5])
    # the ramp (d − d_m)/(d_M − d_m)·V_M: at 0.6 m, halfway
    assert np.allclose(m.bound(0.6)[lin], 0.5) and np.allclose(m.bound(0.6)[ang], 0.75)
    # floored at V_m just above d_m (the printed formula would give 1.25e-3 here)
    assert np.allclose(m.bound(0.201), 0.01)
    # continuous and non-decreasing
    d = np.linspace(0, 1.5, 3001)
    b = modulated_velocity_bound(d[:, None], 0.2, 1.0, m.V_m, m.V_M)
    assert (np.diff(b, axis=0) >= -1e-15).all() and np.abs(np.diff(b, axis=0)).max() < 1e-2
    # one float distance gives the batch's bound; a NaN distance gives NaN
    for k in range(0, d.size, 37):
        np.testing.assert_array_equal(m.bound(float(d[k])), b[k])
    assert np.isnan(m.bound(np.nan)).all()


def test_modulation_validation():
    with pytest.raises(ValueError, match="d_m < d_M"):
        HumanVelocityModulation(d_m=1.0, d_M=0.5)
    with pytest.raises(ValueError, match="V_m"):
        HumanVelocityModulation(V_m=(0.0, 0.01))
    with pytest.raises(ValueError, match="V_m <= V_M"):
        HumanVelocityModulation(V_m=2.0)
    assert np.allclose(HumanVelocityModulation(V_M=0.5).V_M, 0.5)


def test_nearest_human_distance_is_the_smallest_euclidean_norm():
    """The compiled nearest distance = numpy's min ‖h_j − p‖; none is inf, a NaN is NaN."""
    rng = np.random.default_rng(11)
    for k in (1, 2, 5):
        p, humans = rng.normal(size=3), rng.normal(size=(k, 3))
        expected = np.linalg.norm(humans - p, axis=1).min()
        assert nearest_human_distance(p, humans) == pytest.approx(expected, rel=1e-15)
        assert nearest_human_distance(p, humans.reshape(-1)) == pytest.approx(expected)
    assert nearest_human_distance(p, np.zeros((0, 3))) == np.inf
    humans[1, 2] = np.nan
    assert np.isnan(nearest_human_distance(p, humans))


def test_nearest_of_several_humans_and_euclidean_distance(home_pose):
    src = HumanVelocityModulation()
    p = home_pose[:3, 3]
    humans = [p + [3.0, 0, 0], p + [0, 0.4, 0.3], p + [0, -2.0, 0]]  # 0.5 m is nearest
    m = measurement(home_pose, humans)
    assert src.distance(m) == pytest.approx(0.5)
    cs = src.constraints(m)
    assert isinstance(cs.twist, Polyhedron) and cs.pose is None
    # a distance of 0.5 m (not 0.25 m²): 0.375 of the way from d_m to d_M
    expected = 0.375 * np.array([1, 1, 1, 1.5, 1.5, 1.5])
    assert np.allclose(cs.twist.d, np.concatenate((expected, expected)))
    # no humans: the maximum
    assert np.allclose(src.bound(src.distance(measurement(home_pose))), src.V_M)


def test_human_box_is_the_bound_of_3_52_at_the_nearest_distance(home_pose):
    """The compiled box of ``HumanVelocityModulation.constraints`` is ±``bound(d)`` (the
    curve pinned by the test above) at the nearest of several humans, in every regime of
    (3.52), for arrays and lists alike; no human gives V_M; a human at an unknown position
    (NaN) gives V_m, the slowest bound."""
    from drake_lmpc.workspace.base import Measurement

    src = HumanVelocityModulation(V_m=(0.05, 0.02), V_M=(0.8, 1.2))
    rng = np.random.default_rng(3)
    p = home_pose[:3, 3]
    for d in (0.0, 0.1, 0.2, 0.35, 0.7, 0.999, 1.0, 4.0):
        direction = rng.normal(size=3)
        humans = np.array([p + d * direction / np.linalg.norm(direction), p + [5.0, 0, 0]])
        expected = src.bound(np.array([min(d, 5.0)]))
        m = measurement(home_pose, humans)
        as_lists = Measurement(m.time, m.q, m.qd, m.X.tolist(), m.v, m.J, humans.tolist())
        for meas in (m, as_lists):
            P = src.constraints(meas).twist
            np.testing.assert_allclose(P.d, np.concatenate((expected, expected)), rtol=1e-12)
            np.testing.assert_array_equal(P.C, np.vstack((np.eye(6), -np.eye(6))))
    none = measurement(home_pose, np.zeros((0, 3)))
    np.testing.assert_array_equal(src.constraints(none).twist.d[:6], src.V_M)
    unknown = measurement(home_pose, np.array([[np.nan, 0.0, 0.0], p + [5.0, 0, 0]]))
    np.testing.assert_array_equal(src.constraints(unknown).twist.d, np.tile(src.V_m, 2))


# --------------------------------------------------------------------------- walls


def test_walls_in_the_mpc_frame():
    rng = np.random.default_rng(0)
    walls = [VirtualWall(rng.normal(size=3) * 3, rng.normal()) for _ in range(4)]
    src = VirtualWalls(walls)
    for w in walls:
        assert np.linalg.norm(w.normal) == pytest.approx(1.0)
    for _ in range(50):
        X0 = lie.se3_exp(rng.normal(size=6))
        R0, p0 = X0[:3, :3], X0[:3, 3]
        P = src.constraints(measurement(X0)).pose
        assert P.C.shape == (4, 6) and np.allclose(P.C[:, 3:], 0)
        for _ in range(20):
            xi = np.concatenate((rng.normal(size=3), rng.normal(size=3)))
            p = p0 + R0 @ xi[:3]
            world = np.array([w.normal @ p - w.offset for w in walls])
            mpc = P.C @ xi - P.d
            assert np.allclose(world, mpc, atol=1e-12)
            assert ((world <= 0) == (mpc <= 1e-12)).all()


def test_wall_validation_and_normalisation():
    w = VirtualWall([0, 0, 2.0], 1.0)  # 2z <= 1
    assert np.allclose(w.normal, [0, 0, 1]) and w.offset == pytest.approx(0.5)
    for bad in ([0, 0, 0], [np.nan, 0, 1], [1, 0]):
        with pytest.raises(ValueError, match="VirtualWall"):
            VirtualWall(bad, 0.0)
    with pytest.raises(ValueError, match="VirtualWall"):
        VirtualWall([1, 0, 0], np.inf)
    with pytest.raises(TypeError):
        VirtualWalls([([1, 0, 0], 0.0)])
    assert VirtualWalls([]).constraints(measurement(np.eye(4))) == ConstraintSet()


def test_safety_box_and_wall_rows_and_a_pose_that_is_not_finite():
    """The safety box (5.64–5.66) and a wall bound the lifted pose as the world box/plane
    bounds the position p ≈ p0 + R0 ρ; a measured pose that is not finite is an error that
    names the source, not NaN rows."""
    from drake_lmpc.workspace import SafetyBox

    rng = np.random.default_rng(3)
    box = SafetyBox([-0.5, -0.6, 0.0], [0.7, 0.6, 0.9])
    wall = VirtualWall([1.0, 1.0, 0.0], 0.5)
    for _ in range(20):
        X0 = lie.se3_exp(0.3 * rng.normal(size=6))
        R0, p0 = X0[:3, :3], X0[:3, 3]
        P = box.constraints(measurement(X0)).pose
        W = wall.constraints(measurement(X0)).pose
        assert P.pairs == 3
        for _ in range(10):
            xi = rng.normal(size=6)
            p = p0 + R0 @ xi[:3]
            inside = bool(((box.lower <= p) & (p <= box.upper)).all())
            assert P.contains(xi) == inside
            assert W.contains(xi) == (wall.normal @ p <= wall.offset)
    X_bad = np.eye(4)
    X_bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="SafetyBox: the measured pose is not finite"):
        box.constraints(measurement(X_bad))
    with pytest.raises(ValueError, match="VirtualWall: the measured pose is not finite"):
        wall.constraints(measurement(X_bad))


def test_reachable_set_paths_agree(dyn):
    """The reachable set's box of positive widths (the family's rows directly) and a box
    with a zero width (R_q = 0 and a joint at 0: the general zonotope) give the sets of
    ``capacity_polyhedron`` on the same interval."""
    from drake_lmpc.workspace import ReachableSet
    from drake_lmpc.workspace.capacity import capacity_polyhedron
    from drake_lmpc.workspace.reachable import _reachable_box, reachable_interval

    q_zero = np.asarray(HOME_Q) * 0.5
    q_zero[0] = 0.0
    q_out = np.asarray(HOME_Q) * 0.5
    q_out[0] = 2.5  # beyond the shrunk upper bound 0.6 · 2.8973: the widened interval
    cases = [(0.6, np.asarray(HOME_Q) * 0.5, True), (0.6, q_out, True), (0.0, q_zero, False)]
    for R_q, q, positive in cases:
        src = ReachableSet(R_q=R_q)
        lo, hi = reachable_interval(q, src.q_lo, src.q_hi)
        assert bool((hi > lo).all()) is positive
        ok, half, mid = _reachable_box(q, src.q_lo, src.q_hi)
        assert ok is positive
        np.testing.assert_allclose(half, 0.5 * (hi - lo), rtol=1e-15)
        np.testing.assert_allclose(mid, 0.5 * (hi + lo), rtol=1e-15, atol=1e-16)
        X, J = dyn.ee_pose_and_jacobian(q)
        m = Measurement(0.0, q, np.zeros(NQ), X.copy(), np.zeros(6), J.copy(), np.zeros((0, 3)))
        P = src.constraints(m).pose
        Q = capacity_polyhedron(J, lo, hi, tol=src.tol)
        assert P.pairs == Q.pairs and P.num_facets == Q.num_facets > 0
        np.testing.assert_allclose(P.C, Q.C, atol=1e-15)
        np.testing.assert_allclose(P.d, Q.d, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- viability


def simulate_stop(v0, a0, A, J, dt=1e-5):
    """Brute force: a bang-bang jerk feedback, integrated exactly over steps of ``dt``.

    Brake towards the sign of the velocity left after ramping the acceleration to zero now
    (w = v + a|a|/2J): push the acceleration against the motion (to at most −A) while w
    is on the braking side, then ramp it back to zero. Steps are cut where the
    acceleration reaches −A or 0; only the switch into the ramp is up to ``dt`` late."""
    v0, a0, A, J = np.broadcast_arrays(*(np.array(x, dtype=float) for x in (v0, a0, A, J)))
    s = np.sign(v0 + a0 * np.abs(a0) / (2 * J))
    s[s == 0] = 1.0
    q, v, a = np.zeros_like(v0), v0.copy(), a0.copy()
    lo, hi = np.zeros_like(v0), np.zeros_like(v0)
    ramp = np.zeros(v0.shape, bool)
    done = np.zeros(v0.shape, bool)
    while not done.all():
        w = v + a * np.abs(a) / (2 * J)
        ramp |= s * w <= 0
        sa = s * a
        push = ~ramp & (sa > -A + 1e-12)
        back = ~ramp & (sa < -A - 1e-12)  # a measured |a| beyond A, braking
        j = np.where(ramp | back, s * J, np.where(push, -s * J, 0.0))
        # cut the step where a reaches −A (pushing or coming back) or 0 (ramp)
        t = np.full_like(v0, dt)
        t = np.where(push, np.minimum(t, (sa + A) / J), t)
        t = np.where(back, np.minimum(t, (-A - sa) / J), t)
        t = np.where(ramp, np.minimum(t, np.maximum(-sa / J, 0.0)), t)
        t = np.where(done, 0.0, np.maximum(t, 0.0))
        q, v, a = q + v * t + a * t * t / 2 + j * t**3 / 6, v + a * t + j * t * t / 2, a + j * t
        lo, hi = np.minimum(lo, q), np.maximum(hi, q)
        done |= ramp & (s * a >= -1e-12)
    return q, v, lo, hi


def test_stopping_displacement_matches_a_simulated_jerk_limited_stop():
    rng = np.random.default_rng(3)
    A = np.asarray(FRANKA_LIMITS.qdd_max)
    J = np.asarray(FRANKA_LIMITS.qddd_max) / 20  # long enough phases to resolve at dt
    qd_max = np.asarray(FRANKA_LIMITS.qd_max)
    cases = []
    for _ in range(4):
        v = rng.uniform(0.2, 1.0, NQ) * qd_max * rng.choice([-1, 1], NQ)
        a = rng.uniform(0.1, 1.0, NQ) * A
        cases.append((v, a * np.sign(v)))  # same sign: reversing + deceleration (R)
        cases.append((v, -a * np.sign(v)))  # opposite: deceleration only (D)
    # triangular profiles (small v), a zero acceleration, and an acceleration beyond A
    cases.append((0.05 * qd_max, 0.2 * A))
    cases.append((-0.3 * qd_max, np.zeros(NQ)))
    cases.append((0.8 * qd_max, -1.3 * A))
    v0 = np.stack([c[0] for c in cases])
    a0 = np.stack([c[1] for c in cases])
    dq, dqd = stopping_displacement(
        v0.ravel(), a0.ravel(), np.tile(A, len(cases)), np.tile(J, len(cases))
    )
    q_sim, v_sim, lo_sim, hi_sim = simulate_stop(v0, a0, A, J)
    assert np.abs(v_sim).max() < 1e-2
    assert np.allclose(dq, q_sim.ravel(), rtol=1e-3, atol=1e-6)
    assert np.allclose(dqd, (a0 * np.abs(a0) / (2 * J)).ravel())
    lo, hi = stopping_excursion(
        v0.ravel(), a0.ravel(), np.tile(A, len(cases)), np.tile(J, len(cases))
    )
    assert np.allclose(lo, lo_sim.ravel(), rtol=1e-3, atol=1e-6)
    assert np.allclose(hi, hi_sim.ravel(), rtol=1e-3, atol=1e-6)
    # the two Table 5.6 cases are both present and give different stops
    same = (np.sign(v0) == np.sign(a0)).ravel()
    assert same.any() and (~same).any()


def test_reversing_stage_matches_appendix_e_and_velocity_reversal():
    A, J = 10.0, 5000.0
    v, a = 0.5, 6.0  # same sign: t_R = a/J, Δq_R = v a/J + a³/(3J²) (E.6–E.8, magnitudes)
    t_R = a / J
    dq_R = v * t_R + a**3 / (3 * J**2)
    v_R = v + a**2 / (2 * J)
    # the rest is a deceleration from (v_R, 0): trapezoidal since v_R > A²/J (E.22)
    t2 = (v_R - A**2 / J) / A
    # a symmetric TAP lasting 2A/J + t2: its mean velocity is v_R/2
    dq_D = v_R / 2 * (2 * A / J + t2)
    assert dq_D == pytest.approx(v_R**2 / (2 * A) + v_R * A / (2 * J))
    dq, _ = stopping_displacement([v], [a], [A], [J])
    assert dq[0] == pytest.approx(dq_R + dq_D, rel=1e-12)
    # q̈0 opposing a small q̇0: the velocity reverses, the position turns before the end
    lo, hi = stopping_excursion([0.001], [-10.0], [A], [J])
    q, _, lo_sim, hi_sim = simulate_stop([0.001], [-10.0], [A], [J], dt=1e-6)
    assert hi[0] > 0 > lo[0]
    assert np.allclose([lo[0], hi[0]], [lo_sim[0], hi_sim[0]], rtol=1e-3, atol=1e-10)


def test_viable_joint_limits_contract_per_5_95():
    lim = FRANKA_LIMITS
    q = np.asarray(HOME_Q)
    qd = 0.5 * np.asarray(lim.qd_max) * np.array([1, -1, 1, -1, 1, -1, 0])
    qdd = 0.5 * np.asarray(lim.qdd_max) * np.array([1, 1, -1, -1, 0, 0, 1])
    q_lo, q_hi, qd_lo, qd_hi = viable_joint_limits(q, qd, qdd, lim)
    dq, dqd = stopping_displacement(qd, qdd, lim.qdd_max, lim.qddd_max)
    # only ever tighter, by the stop in the direction it travels
    assert (q_lo >= lim.q_min).all() and (q_hi <= lim.q_max).all()
    assert (qd_lo >= -lim.qd_max).all() and (qd_hi <= lim.qd_max).all()
    moving_up = dq > 0
    assert np.allclose(q_hi[moving_up], lim.q_max[moving_up] - dq[moving_up])
    assert np.allclose(q_lo[moving_up], lim.q_min[moving_up])
    assert np.allclose(q_lo[~moving_up], lim.q_min[~moving_up] - dq[~moving_up])
    # the velocity bound shrinks only where the acceleration still drives the velocity
    assert np.allclose(qd_hi, lim.qd_max - np.maximum(dqd, 0))
    assert np.allclose(qd_lo, -lim.qd_max - np.minimum(dqd, 0))
    # at rest nothing is contracted
    rest = viable_joint_limits(q, np.zeros(NQ), np.zeros(NQ), lim)
    for got, want in zip(rest, (lim.q_min, lim.q_max, -lim.qd_max, lim.qd_max), strict=True):
        assert np.allclose(got, want)
    with pytest.raises(ValueError):
        viable_joint_limits(q[:3], qd, qdd, lim)


# --------------------------------------------------------------------------- analyzer


@dataclasses.dataclass(frozen=True, eq=False)
class ScaledBox:
    """A test source with both factor fields: twist bound R_qd, pose bound R_q."""

    R_q: float = 1.0
    R_qd: float = 1.0
    name: str = "scaled_box"

    def constraints(self, m):
        return ConstraintSet(
            pose=Polyhedron.symmetric_box(np.full(6, self.R_q)),
            twist=Polyhedron.symmetric_box(np.full(6, self.R_qd)),
        )


def analyzer_diagram(dyn, sources, max_humans=1, **kw):
    builder = DiagramBuilder()
    analyzer = builder.AddNamedSystem(
        "WorkspaceAnalyzer", WorkspaceAnalyzer(sources, max_humans=max_humans, dynamics=dyn, **kw)
    )
    for name in ("state", "human_positions", "R_q", "R_qd"):
        builder.ExportInput(analyzer.GetInputPort(name), name)
    for name in ("constraints", "status"):
        builder.ExportOutput(analyzer.GetOutputPort(name), name)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.GetInputPort("state").FixValue(ctx, np.concatenate((HOME_Q, np.zeros(NQ))))
    return diagram, sim, ctx


def status(diagram, ctx):
    v = diagram.GetOutputPort("status").Eval(ctx)
    return {name: v[i] for name, i in STATUS.items()}


def test_analyzer_ports_and_unconnected_defaults(dyn, home_pose):
    diagram, sim, ctx = analyzer_diagram(dyn, [HumanVelocityModulation(), ScaledBox()], R_q=0.5)
    sim.Initialize()
    sim.AdvanceTo(0.01)  # no human, no factors given: nothing raises, defaults hold
    s = status(diagram, ctx)
    assert s["R_q"] == 0.5 and s["R_qd"] == 1.0
    assert s["rejected_humans"] == s["rejected_factors"] == s["clipped_factors"] == 0
    # where the human is is unknown until one is seen: as near as can be, the slowest bound
    assert s["humans_unknown"] == 1.0 and s["human_distance"] == 0.0
    cs = diagram.GetOutputPort("constraints").Eval(ctx)
    assert isinstance(cs.twist, Polyhedron)  # one set, not per-step: the MPC may relax it
    assert cs.pose.d.max() == pytest.approx(0.5)
    # the twist set stacks the modulation (V_m: nobody seen yet) and the box (R_qd = 1)
    assert cs.twist.num_facets == 24
    assert cs.twist.d.min() == pytest.approx(HumanVelocityModulation().V_m.min())
    assert diagram.GetOutputPort("status").size() == len(ANALYZER_STATUS_FIELDS)


def test_analyzer_rejects_a_nan_human_and_keeps_the_last(dyn, home_pose):
    diagram, sim, ctx = analyzer_diagram(dyn, [HumanVelocityModulation()], max_humans=2)
    p = home_pose[:3, 3]
    humans = np.concatenate((p + [0.6, 0, 0], p + [0, 0, 3.0]))
    port = diagram.GetInputPort("human_positions")
    port.FixValue(ctx, humans)
    sim.Initialize()
    assert status(diagram, ctx)["human_distance"] == pytest.approx(0.6)
    bad = humans.copy()
    bad[4] = np.nan
    port.FixValue(ctx, bad)
    sim.AdvanceTo(0.01)
    s = status(diagram, ctx)
    assert s["rejected_humans"] >= 1
    assert s["human_distance"] == pytest.approx(0.6)  # the previous value
    cs = diagram.GetOutputPort("constraints").Eval(ctx)
    assert np.allclose(cs.twist.d[:3], 0.5)  # 0.6 m: halfway up the ramp
    # a valid value is taken again
    port.FixValue(ctx, np.concatenate((p + [0.1, 0, 0], p + [0, 0, 3.0])))
    sim.AdvanceTo(0.02)
    n = status(diagram, ctx)["rejected_humans"]
    assert status(diagram, ctx)["human_distance"] == pytest.approx(0.1)
    assert np.allclose(diagram.GetOutputPort("constraints").Eval(ctx).twist.d, 0.01)
    sim.AdvanceTo(0.03)
    assert status(diagram, ctx)["rejected_humans"] == n


def test_analyzer_clips_and_rejects_factors(dyn):
    diagram, sim, ctx = analyzer_diagram(dyn, [ScaledBox()])
    diagram.GetInputPort("R_q").FixValue(ctx, [0.4])
    diagram.GetInputPort("R_qd").FixValue(ctx, [1.5])
    sim.Initialize()
    sim.AdvanceTo(0.01)
    s = status(diagram, ctx)
    assert s["R_qd"] == 1.0 and s["R_q"] == 0.4 and s["clipped_factors"] >= 1
    cs = diagram.GetOutputPort("constraints").Eval(ctx)
    assert np.allclose(cs.twist.d, 1.0) and np.allclose(cs.pose.d, 0.4)
    diagram.GetInputPort("R_qd").FixValue(ctx, [0.3])
    diagram.GetInputPort("R_q").FixValue(ctx, [np.nan])
    sim.AdvanceTo(0.02)
    s = status(diagram, ctx)
    assert s["R_qd"] == pytest.approx(0.3) and s["R_q"] == 0.4 and s["rejected_factors"] >= 1
    cs = diagram.GetOutputPort("constraints").Eval(ctx)
    assert np.allclose(cs.twist.d, 0.3) and np.allclose(cs.pose.d, 0.4)
    diagram.GetInputPort("R_q").FixValue(ctx, [-2.0])
    sim.AdvanceTo(0.03)
    assert status(diagram, ctx)["R_q"] == 0.0


@pytest.mark.parametrize("name", ["R_q", "R_qd"])
@pytest.mark.parametrize("value", [-0.1, 1.2, np.nan, "x"])
def test_analyzer_rejects_configured_factors_outside_the_unit_interval(dyn, name, value):
    with pytest.raises(ValueError, match=rf"{name} must be .*\[0, 1\]"):
        WorkspaceAnalyzer([], dynamics=dyn, **{name: value})


def test_factors_reach_the_capacity_and_reachable_sources():
    f = {"R_q": 0.6, "R_qd": 0.3}
    tc = with_factors(capacity.TwistCapacity(), f)
    rs = with_factors(reachable.ReachableSet(), f)
    assert tc.R_qd == 0.3 and rs.R_q == 0.6
    lim = CartesianLimits()
    assert with_factors(lim, f) is lim  # no factor fields: unchanged


# --------------------------------------------------------------------------- MPC level


def test_a_human_at_the_end_effector_makes_the_mpc_decelerate(dyn, home_pose):
    src = HumanVelocityModulation()
    cs = src.constraints(measurement(home_pose, [home_pose[:3, 3]]))
    assert np.allclose(cs.twist.d, 0.01)
    config = MpcConfig(solver=SolverSettings(solver="daqp"))
    mpc = AccelerationMPC(config)
    v0 = np.array([0.2, 0, 0, 0, 0, 0])
    X_target = home_pose @ lie.se3_exp(np.array([0.3, 0, 0, 0, 0, 0]))
    h = mpc.solve(home_pose, v0, X_target, constraints=cs)
    assert h.status == "ok"
    a_max = np.asarray(config.a_max)
    tol = 1e-5
    assert (np.abs(h.accelerations) <= a_max + tol).all()
    # it decelerates as fast as the acceleration bound allows and no slower
    t = h.times
    allowed = np.maximum(0.01, 0.2 - a_max[0] * t)
    assert (h.twists[1:, 0] <= allowed[1:] + tol).all()
    assert h.twists[-1, 0] <= 0.01 + tol
    assert np.all(np.diff(h.twists[:, 0]) <= tol)


def test_compiled_5_66_rows_match_their_numpy_twins():
    from drake_lmpc.workspace.safety_box import _box_rows, box_rows_5_66
    from drake_lmpc.workspace.walls import _wall_row, wall_row_5_66

    rng = np.random.default_rng(59)
    for _ in range(20):
        X = lie.se3_exp(rng.normal(size=6))
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        c = float(rng.normal())
        C, d, finite = _wall_row(X, n, c)
        C_np, d_np = wall_row_5_66(X, n, c)
        assert finite
        np.testing.assert_allclose(C, C_np, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(d, d_np, rtol=1e-12, atol=1e-15)
        lower = rng.uniform(-1.0, 0.0, 3)
        upper = lower + rng.uniform(0.1, 1.0, 3)
        C, d, finite = _box_rows(X, lower, upper)
        C_np, d_np = box_rows_5_66(X, lower, upper)
        assert finite
        np.testing.assert_array_equal(C, C_np)
        np.testing.assert_allclose(d, d_np, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- viable sets


def test_viable_velocity_box_is_the_fastest_stoppable_speed():
    from drake_lmpc.workspace.viable import stop_distance, viable_velocity_box

    lim = FRANKA_LIMITS
    A, J = np.asarray(lim.qdd_max), np.asarray(lim.qddd_max)
    q = np.array(HOME_Q, dtype=float)
    q[3] = lim.q_min[3] + 0.05  # joint 4 near its lower bound
    # joint 6 nearer its upper bound than even a stop from rest at a_M takes
    q[5] = lim.q_max[5] - 0.5 * stop_distance(0.0, A[5], J[5])
    lo, hi = viable_velocity_box(q, lim)
    assert np.all(lo <= 0) and np.all(hi >= 0)
    cap = lim.qd_max - A * A / (2 * J)  # (5.94) at q̈ = a_M
    np.testing.assert_allclose(hi[[0, 1, 2, 4, 6]], cap[[0, 1, 2, 4, 6]])
    # towards a near bound: the stop from (|v|, a_M) reaches the bound exactly (5.93)
    assert stop_distance(-lo[3], A[3], J[3]) == pytest.approx(q[3] - lim.q_min[3], rel=1e-9)
    assert -lo[3] < 0.6 * cap[3] and hi[3] == pytest.approx(cap[3])
    assert hi[5] == 0.0  # even a stop from rest at a_M would pass the bound
    # the inverse on both branches: a stop trapezoidal in q̈, and a triangular one (slow)
    from drake_lmpc.workspace.viable import _speed_for_distance

    for d in (1e-4, 3e-4, 1e-3, 0.05, 0.5):
        v = _speed_for_distance(d, A[0], J[0])
        assert v > 0 and stop_distance(v, A[0], J[0]) == pytest.approx(d, rel=1e-12)
    assert _speed_for_distance(1e-4, A[0], J[0]) < A[0] ** 2 / (2 * J[0])  # the triangular one
    # the closed form is the library's stop (stopping_displacement), computed another way
    v = np.linspace(0.0, 2.0, 9)
    for j in range(NQ):
        dq, _ = stopping_displacement(v, np.full_like(v, A[j]), np.full_like(v, A[j]),
                                      np.full_like(v, J[j]))  # fmt: skip
        np.testing.assert_allclose(stop_distance(v, A[j], J[j]), dq, rtol=1e-12, atol=1e-15)


def test_viable_sources_lie_inside_the_plain_ones():
    from drake_lmpc.robot import PandaDynamics
    from drake_lmpc.workspace import (
        Measurement,
        ReachableSet,
        TwistCapacity,
        ViableReachableSet,
        ViableTwistCapacity,
    )

    q = np.array(HOME_Q, dtype=float)
    q[3] = FRANKA_LIMITS.q_min[3] + 0.08
    qd = np.zeros(NQ)
    qd[3] = -1.0
    X, J = PandaDynamics().ee_pose_and_jacobian(q)
    m = Measurement(0.0, q, qd, X, np.zeros(6), J, np.zeros((0, 3)))
    rng = np.random.default_rng(2)
    for viable, plain, field in ((ViableTwistCapacity(), TwistCapacity(), "twist"),
                                 (ViableReachableSet(), ReachableSet(), "pose")):  # fmt: skip
        Pv, Pp = getattr(viable.constraints(m), field), getattr(plain.constraints(m), field)
        # points of the viable set (inside its rows) are inside the plain one's
        pts = rng.normal(size=(4000, 6)) * 0.5
        inside = pts[(pts @ Pv.C.T <= Pv.d).all(axis=1)]
        assert len(inside) > 10, field
        assert (inside @ Pp.C.T <= Pp.d + 1e-9).all(), field
        # and the plain set holds points the viable one gives up
        only_plain = pts[(pts @ Pp.C.T <= Pp.d).all(axis=1) & ~(pts @ Pv.C.T <= Pv.d).all(axis=1)]
        assert len(only_plain) > 0, field
    with pytest.raises(ValueError, match="R_qd"):
        ViableTwistCapacity(R_qd=1.5)
