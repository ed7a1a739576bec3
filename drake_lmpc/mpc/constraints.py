"""Polyhedral constraint sets that the MPCs consume (5.35–5.37, 5.73–5.82).

A :class:`Polyhedron` is ``{y : C y <= d}`` on one named MPC variable; a
:class:`ConstraintSet` maps variable names (``pose``, ``twist``, ``acceleration``,
``jerk`` for the SE(3) MPCs; ``position``, ``velocity``, ``acceleration``, ``jerk`` for
the position MPC) to one polyhedron applied at every horizon step, or to a tuple with one
polyhedron per step. Producers (the WorkspaceAnalyzer) express each set in the frame the
MPC optimises in; the MPC only stacks them.

Boxes, zonotopes (5.2) and slabs are centrally paired: row i + p of C is row i negated.
``Polyhedron.pairs`` records that layout, :meth:`Polyhedron.intersect` and
:meth:`Polyhedron.select` keep it, and the MPC sends each pair to its solver as one row
``lo <= c·y <= hi`` instead of two: half the rows for the capacity sets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import cache

import numpy as np
from numba import njit

__all__ = ["ConstraintSet", "Polyhedron", "intersection", "paired_rows", "recoverable"]


@dataclass(frozen=True, eq=False)
class Polyhedron:
    """``{y ∈ Rⁿ : C y <= d}``; rows with ``d = +inf`` are inactive.

    ``pairs = p`` says that the first 2p rows are ``[A; −A]`` (row p + i is exactly the
    negation of row i): a two-sided bound ``−d[p + i] <= A_i y <= d[i]``, which the MPC
    sends to its solver as one row instead of two. Boxes, zonotopes and :meth:`slab`
    come that way; the set is the same whatever ``pairs`` says.
    """

    C: np.ndarray
    d: np.ndarray
    pairs: int = 0

    def __post_init__(self):
        C = np.array(self.C, dtype=float, ndmin=2)
        d = np.array(self.d, dtype=float).reshape(-1)
        if C.ndim != 2 or C.shape[0] != d.shape[0]:
            raise ValueError(
                f"Polyhedron: C must be (m, n) and d (m,), got C {C.shape}, d {d.shape}"
            )
        if not np.isfinite(C).all():
            raise ValueError("Polyhedron: C has non-finite entries")
        if not (d > -np.inf).all():  # NaN compares False too
            raise ValueError("Polyhedron: d must be finite or +inf (NaN and -inf are not allowed)")
        p = self.pairs
        if (
            isinstance(p, bool)
            or not isinstance(p, int | np.integer)
            or not 0 <= p <= C.shape[0] // 2
        ):
            raise ValueError(
                f"Polyhedron.pairs must be an integer in [0, {C.shape[0] // 2}] (half the "
                f"rows), got {p!r}"
            )
        if p and not np.array_equal(C[p : 2 * p], -C[:p]):
            raise ValueError(
                f"Polyhedron.pairs = {p}: rows {p}..{2 * p - 1} of C must be exactly the "
                f"negations of rows 0..{p - 1}"
            )
        C.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "d", d)
        object.__setattr__(self, "pairs", int(p))

    @classmethod
    def _of_valid(cls, C: np.ndarray, d: np.ndarray, pairs: int = 0) -> Polyhedron:
        """Rows taken from polyhedra already validated (stacked, selected): no checks."""
        P = object.__new__(cls)
        C.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(P, "C", C)
        object.__setattr__(P, "d", d)
        object.__setattr__(P, "pairs", pairs)
        return P

    @classmethod
    def slab(cls, A, lower, upper) -> Polyhedron:
        """``{y : lower <= A y <= upper}`` as ``[A; −A] y <= [upper; −lower]`` with
        ``pairs = len(A)``; an infinite ``upper`` (``lower``) leaves that side open."""
        A = np.array(A, dtype=float, ndmin=2)
        lower = np.broadcast_to(np.asarray(lower, dtype=float), (A.shape[0],))
        upper = np.broadcast_to(np.asarray(upper, dtype=float), (A.shape[0],))
        if np.isnan(lower).any() or np.isnan(upper).any() or (lower > upper).any():
            raise ValueError(f"Polyhedron.slab: need lower <= upper, got {lower} and {upper}")
        if (lower == np.inf).any() or (upper == -np.inf).any():
            raise ValueError("Polyhedron.slab: lower must be < +inf and upper > -inf")
        return cls(np.vstack((A, -A)), np.concatenate((upper, -lower)), A.shape[0])

    @property
    def dim(self) -> int:
        return self.C.shape[1]

    @property
    def num_facets(self) -> int:
        return self.C.shape[0]

    @classmethod
    def box(cls, lower, upper) -> Polyhedron:
        """The interval set ``lower <= y <= upper`` as ``[I; −I] y <= [upper; −lower]`` (5.37)."""
        lower = np.asarray(lower, dtype=float).reshape(-1)
        upper = np.asarray(upper, dtype=float).reshape(-1)
        if lower.shape != upper.shape:
            raise ValueError(f"box bounds differ in shape: {lower.shape} vs {upper.shape}")
        if (lower > upper).any():
            raise ValueError(f"box lower bound exceeds upper bound: {lower} > {upper}")
        n = lower.size
        eye = np.eye(n)
        return cls(np.vstack((eye, -eye)), np.concatenate((upper, -lower)), n)

    @classmethod
    def symmetric_box(cls, bound) -> Polyhedron:
        bound = np.asarray(bound, dtype=float).reshape(-1)
        return cls.box(-bound, bound)

    def intersect(self, *others: Polyhedron) -> Polyhedron:
        """Row-stacked intersection (5.47–5.50, 5.73–5.76)."""
        n = self.C.shape[1]
        parts = (self, *others)
        Cs, ds, ps = [], [], []  # one loop (the analyzer intersects every tick)
        contiguous = True
        for P in parts:
            C, d = P.C, P.d
            if C.shape[1] != n:
                raise ValueError(f"cannot intersect polyhedra of dimension {n} and {P.dim}")
            contiguous = contiguous and C.flags.c_contiguous and d.flags.c_contiguous
            Cs.append(C)
            ds.append(d)
            ps.append(P.pairs)
        if contiguous:  # one compiled pass
            C, d, pairs = _stacked(tuple(Cs), tuple(ds), tuple(ps))
            return Polyhedron._of_valid(C, d, pairs)
        # np.concatenate, not np.vstack: the same rows without vstack's Python-level wrapper
        C = np.concatenate([P.C for P in parts])
        d = np.concatenate([P.d for P in parts])
        shapes = tuple((P.C.shape[0], P.pairs) for P in parts)
        pairs = sum(p for _, p in shapes)
        if not pairs:
            return Polyhedron._of_valid(C, d)
        # the pairs of every part first ([A_1; A_2; ...; −A_1; −A_2; ...]), then the rest
        order = _pair_order(shapes)
        return Polyhedron._of_valid(C[order], d[order], pairs)

    def select(self, keep: np.ndarray) -> Polyhedron:
        """The rows where ``keep`` (m,) is True; a pair stays a pair when either of its
        rows is kept (the other comes along: it is one of the set's own rows)."""
        p = self.pairs
        if not p:
            return Polyhedron._of_valid(self.C[keep], self.d[keep])
        both = keep[:p] | keep[p : 2 * p]
        rest = np.flatnonzero(keep[2 * p :]) + 2 * p
        first = np.flatnonzero(both)
        rows = np.concatenate((first, first + p, rest))
        return Polyhedron._of_valid(self.C[rows], self.d[rows], int(first.size))

    def violation(self, y) -> float:
        """``max(C y − d)``: ≤ 0 inside, the largest facet excess outside."""
        y = np.asarray(y, dtype=float)
        return float(np.max(self.C @ y - self.d)) if self.num_facets else -np.inf

    def contains(self, y, tol: float = 1e-9) -> bool:
        return self.violation(y) <= tol


@njit(cache=True)
def _stacked(Cs, ds, pairs):
    """The rows of :meth:`Polyhedron.intersect` in its order — every part's pairs, their
    negations, then the other rows — and the number of pairs."""
    n = Cs[0].shape[1]
    total = 0
    p_all = 0
    for i in range(len(Cs)):
        total += Cs[i].shape[0]
        p_all += pairs[i]
    C = np.empty((total, n))
    d = np.empty(total)
    r = 0
    for half in range(2):  # the pairs' first rows, then their negations
        for i in range(len(Cs)):
            p = pairs[i]
            for a in range(half * p, (half + 1) * p):
                C[r] = Cs[i][a]
                d[r] = ds[i][a]
                r += 1
    for i in range(len(Cs)):
        for a in range(2 * pairs[i], Cs[i].shape[0]):
            C[r] = Cs[i][a]
            d[r] = ds[i][a]
            r += 1
    return C, d, p_all


def stacked(Cs, ds, pairs) -> tuple[np.ndarray, np.ndarray, int]:
    """``(C, d, Σ pairs)`` of the parts ``C_i y <= d_i`` with ``pairs_i`` pairs each, rows
    ``[every part's first pair rows; their negations; every part's other rows]``: the
    readable twin of the compiled :func:`_stacked`."""
    parts = list(zip(Cs, ds, pairs, strict=True))
    order = ([(M[:p], e[:p]) for M, e, p in parts] + [(M[p : 2 * p], e[p : 2 * p])
             for M, e, p in parts] + [(M[2 * p :], e[2 * p :]) for M, e, p in parts])  # fmt: skip
    return (np.concatenate([M for M, _ in order]), np.concatenate([e for _, e in order]),
            int(sum(pairs)))  # fmt: skip


@cache
def _pair_order(shapes: tuple[tuple[int, int], ...]) -> np.ndarray:
    """The row order that stacks parts of ``(rows, pairs)`` as [pairs; negated pairs; rest]."""
    starts = np.cumsum([0] + [m for m, _ in shapes])
    firsts = [np.arange(s, s + p) for s, (_, p) in zip(starts, shapes, strict=False)]
    seconds = [np.arange(s + p, s + 2 * p) for s, (_, p) in zip(starts, shapes, strict=False)]
    rests = [np.arange(s + 2 * p, s + m) for s, (m, p) in zip(starts, shapes, strict=False)]
    order = np.concatenate(firsts + seconds + rests)
    order.setflags(write=False)
    return order


def paired_rows(C: np.ndarray) -> int:
    """``m/2`` when the rows of ``C`` (m × n) are ``[A; −A]`` exactly, else 0: the
    ``pairs`` of a polyhedron built from them."""
    m = C.shape[0]
    h = m // 2
    return h if m % 2 == 0 and h and np.array_equal(C[h:], -C[:h]) else 0


StepSets = Polyhedron | tuple[Polyhedron, ...]


@dataclass(frozen=True)
class ConstraintSet:
    """Named polyhedra on MPC variables; each a single set or one per horizon step."""

    pose: StepSets | None = None
    twist: StepSets | None = None
    acceleration: StepSets | None = None
    jerk: StepSets | None = None
    position: StepSets | None = None
    velocity: StepSets | None = None

    def __post_init__(self):
        # the instance dict holds the fields in order: no getattr per field (1 kHz path)
        for name, value in self.__dict__.items():
            if value is None or type(value) is Polyhedron or isinstance(value, Polyhedron):
                continue
            if isinstance(value, Sequence) and all(isinstance(p, Polyhedron) for p in value):
                object.__setattr__(self, name, tuple(value))
                continue
            raise TypeError(
                f"ConstraintSet.{name} must be a Polyhedron or a sequence of them, "
                f"got {type(value).__name__}"
            )

    @classmethod
    def _of_valid(cls, **sets) -> ConstraintSet:
        """A set of polyhedra (or per-step tuples of them) already checked (a source's
        own rows, or the parts of other sets): no per-field checks."""
        out = object.__new__(cls)
        fields_ = out.__dict__
        fields_.update(_NO_SETS)  # every field, in order, then the given ones in place
        fields_.update(sets)
        return out

    def items(self) -> list:
        """``(name, sets)`` for every variable that has a constraint, in field order."""
        return [(name, value) for name, value in self.__dict__.items() if value is not None]

    def intersect(self, other: ConstraintSet) -> ConstraintSet:
        """Variable-wise intersection of two sets (per-step tuples must match in length)."""
        merged = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a is None or b is None:
                merged[f.name] = a if b is None else b
            elif isinstance(a, Polyhedron) and isinstance(b, Polyhedron):
                merged[f.name] = a.intersect(b)
            else:
                a_steps = a if isinstance(a, tuple) else None
                b_steps = b if isinstance(b, tuple) else None
                n = len(a_steps or b_steps)
                if a_steps is not None and b_steps is not None and len(a_steps) != len(b_steps):
                    raise ValueError(
                        f"ConstraintSet.{f.name}: per-step tuples differ in length "
                        f"({len(a_steps)} vs {len(b_steps)})"
                    )
                merged[f.name] = tuple(
                    (a_steps[k] if a_steps else a).intersect(b_steps[k] if b_steps else b)
                    for k in range(n)
                )
        return ConstraintSet(**merged)


_VARIABLES = tuple(f.name for f in fields(ConstraintSet))
_NO_SETS = dict.fromkeys(_VARIABLES)


def intersection(sets) -> ConstraintSet:
    """The variable-wise intersection of several constraint sets (5.73–5.76): the rows of
    each variable stacked once (per-step tuples are intersected pairwise)."""
    sets = list(sets)
    if not sets:
        return ConstraintSet()
    by_name: dict = {}
    for c in sets:
        for name, value in c.__dict__.items():  # the fields, in order (see items())
            if value is not None:
                by_name.setdefault(name, []).append(value)
    merged = {}
    tupled = []
    for name, values in by_name.items():
        if len(values) == 1:
            merged[name] = values[0]
        elif all(isinstance(v, Polyhedron) for v in values):
            merged[name] = values[0].intersect(*values[1:])
        else:
            tupled.append(name)
    out = ConstraintSet._of_valid(**merged)  # the parts of checked sets
    for name in tupled:  # rare (a relaxed per-step set): the pairwise rule
        for c in sets:
            if getattr(c, name) is not None:
                out = out.intersect(ConstraintSet(**{name: getattr(c, name)}))
    return out


def recoverable(P: Polyhedron, y0: np.ndarray, decrease: np.ndarray):
    """``P`` relaxed so that a state outside it can be brought back at a bounded rate.

    A bound on a state (the twist) that the measured state already breaks (a push, a
    velocity bound lowered for a human) makes the plan infeasible at the first knot. Each
    broken facet ``c·y ≤ d`` is relaxed at knot k to ``c·y ≤ max(d, c·y0 − |c|·Δ_k)``, where
    ``Δ_k`` (one row per knot, per component) is how much each component can have been
    reduced by then (the acceleration bounds integrated over time): the plan must return
    as fast as the bounds allow and may not wander further out. Returns ``P`` itself when
    ``y0`` satisfies it, else one polyhedron per knot.
    """
    value = P.C @ y0
    broken = value > P.d
    if not broken.any():
        return P
    reach = np.abs(P.C) @ np.asarray(decrease, dtype=float).T  # (facets, knots)
    sets = []
    for k in range(reach.shape[1]):
        d = P.d.copy()
        d[broken] = np.maximum(P.d[broken], value[broken] - reach[broken, k])
        sets.append(Polyhedron._of_valid(P.C, d, P.pairs))  # d only grows: still valid
    return tuple(sets)
