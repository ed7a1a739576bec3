"""Meshcat drawing of the cascade: target, planned horizon, humans, capacity polytopes.

Everything is drawn under :data:`ROOT` (``/drake_lmpc``) next to the robot that Drake's
``MeshcatVisualizer`` draws:

- ``/drake_lmpc/table``: the work table the robot stands on (``models/table.sdf``), its top
  the plane z = 0 of the robot's base;
- ``/drake_lmpc/target``: a triad at the target pose, with the brick of §4.4
  (``models/brick.sdf``, the thing to be grasped) centred on it;
- ``/drake_lmpc/horizon/line`` and ``/drake_lmpc/horizon/knot_<k>``: the planned horizon
  (4.50) as a polyline through the knot positions and a small triad per knot, redrawn
  whenever the MPC re-plans;
- ``/drake_lmpc/humans/h<i>/{body,d_m,d_M,proxy}``: each human's measured point as a sphere
  with translucent shells at the distances d_m and d_M of the velocity modulation
  (3.52–3.53), and a person (``models/human.sdf``) standing on the floor below it, facing
  the robot;
- ``/drake_lmpc/twist_polytope``: the linear part of the twist set the MPC is given,
  multiplied by Δt = 0.15 s and drawn at the end effector: the "equivalently occupied
  space" of Fig. 5.3 (5.8);
- ``/drake_lmpc/reachable_set``: the linear part of the reachable set P_{p|Q} (5.21) on
  the pose, scaled by 0.15 as in Fig. 5.4.

The math is in plain functions (:func:`polytope_mesh`, :func:`linear_part`,
:func:`horizon_positions`); :class:`MeshcatScene` is a thin LeafSystem. :func:`add_scene`
wires a scene into a builder (``diagram.build_cascade`` calls it when given a Meshcat);
:func:`start_recording` / :func:`write_replay` turn a run into a self-contained HTML
page. Live sliders on top of a cascade are in :mod:`drake_lmpc.interactive`.

Replays: Meshcat records transforms and properties over time, not geometry. Shapes that
change during a run (the horizon polyline, the polytopes) are therefore written, while a
recording started by :func:`start_recording` is active, as one object per drawing under
``<path>/v<n>``, each made visible only from its own time until the next one replaces it.
"""

from __future__ import annotations

import math
import time
import weakref
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Capsule, Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from .mpc.constraints import ConstraintSet, Polyhedron
from .mpc.horizon import Horizon
from .robot import model_path

__all__ = [
    "DT_VISUAL",
    "ROOT",
    "MeshcatScene",
    "add_scene",
    "draw_model",
    "horizon_positions",
    "linear_part",
    "make_meshcat",
    "polytope_mesh",
    "start_recording",
    "write_replay",
]

ROOT = "/drake_lmpc"
DT_VISUAL = 0.15  # s (Fig. 5.3) and the Jacobian factor of Fig. 5.4
_FAR = 50.0  # m: humans farther than this from the origin are hidden (the analyzer's "none")

# The default view: the Panda's base is at the world origin and it reaches ≈ 0.85 m.
CAMERA_IN_WORLD = np.array([1.35, -1.05, 0.95])
CAMERA_TARGET = np.array([0.25, 0.0, 0.35])
# The work table's top centre: the base stands 0.2 m in from its back edge, the workspace
# in front of it over the table; the floor is the table's height (0.75 m) below.
X_WORLD_TABLE = RigidTransform([0.3, 0.0, 0.0])
FLOOR_Z = -0.75

_TARGET_RGBA = (Rgba(0.9, 0.1, 0.1, 1), Rgba(0.1, 0.8, 0.1, 1), Rgba(0.1, 0.2, 0.9, 1))
_HORIZON_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)
_TWIST_RGBA = Rgba(0.2, 0.5, 1.0, 0.35)
_REACH_RGBA = Rgba(0.2, 0.8, 0.3, 0.3)
_HUMAN_RGBA = Rgba(0.85, 0.65, 0.45, 1.0)
_D_M_RGBA = Rgba(1.0, 0.2, 0.1, 0.25)
_D_MM_RGBA = Rgba(1.0, 0.8, 0.1, 0.08)

# Meshcat instances with a recording started by start_recording (weak: no keep-alive).
_RECORDING: weakref.WeakSet = weakref.WeakSet()


# --------------------------------------------------------------------------- the math


def polytope_mesh(C, d, clip: float = 10.0, tol: float = 1e-9):
    """Vertices (n, 3) and triangles (m, 3) of the 3-D polytope {y : C y <= d}, or None.

    Rows with ``d = +inf`` and zero rows that hold (0 <= d) are dropped; a zero row with
    d < 0 means the set is empty. The set is clipped to the cube |y_i| <= ``clip`` so an
    unbounded one is still drawable. An interior point comes from the Chebyshev centre
    (an LP) unless the origin is strictly inside; a set whose inscribed ball is thinner
    than ``tol`` times its size is flat (a plane, a segment, a point) and returns None:
    it has no volume to draw and Qhull cannot triangulate it.
    """
    C = np.asarray(C, dtype=float).reshape(-1, 3)
    d = np.asarray(d, dtype=float).reshape(-1)
    if C.shape[0] != d.shape[0]:
        raise ValueError(f"polytope_mesh: C {C.shape} and d {d.shape} differ in rows")
    if not (math.isfinite(clip) and clip > 0):
        raise ValueError(f"polytope_mesh: clip must be finite and > 0, got {clip!r}")
    keep = np.isfinite(d)
    C, d = C[keep], d[keep]
    norms = np.linalg.norm(C, axis=1)
    zero = norms <= 1e-12
    if (d[zero] < -tol).any():
        return None  # a row 0 <= d < 0: empty
    C, d = C[~zero] / norms[~zero, None], d[~zero] / norms[~zero]
    eye = np.eye(3)
    C = np.vstack((C, eye, -eye))
    d = np.concatenate((d, np.full(6, clip)))
    if d.min() > tol * max(d.max(), 1.0):
        center, radius = np.zeros(3), float(d.min())
    else:
        # Chebyshev centre: max r s.t. C y + r <= d (unit rows), 0 <= r
        res = linprog(
            np.array([0.0, 0.0, 0.0, -1.0]),
            A_ub=np.hstack((C, np.ones((C.shape[0], 1)))),
            b_ub=d,
            bounds=[(None, None)] * 3 + [(0.0, None)],
            method="highs",
        )
        if res.status != 0:
            return None  # infeasible: empty
        center, radius = res.x[:3], float(res.x[3])
    if radius <= tol * max(float(np.abs(d).max()), 1e-12):
        return None  # flat: no interior
    try:
        hs = HalfspaceIntersection(np.hstack((C, -d[:, None])), center)
        V = hs.intersections
        hull = ConvexHull(V)
    except QhullError:
        return None  # degenerate beyond what the radius test caught
    used = np.unique(hull.simplices)
    remap = np.full(V.shape[0], -1)
    remap[used] = np.arange(used.size)
    return V[used], remap[hull.simplices]


def _pick(sets):
    """One polyhedron of a ConstraintSet field: itself, or, for per-step sets, the last.

    Per-step sets come from :func:`~drake_lmpc.mpc.constraints.recoverable`, which
    relaxes broken facets less at every knot: the last is the closest to the nominal set.
    """
    if sets is None:
        return None
    return sets if isinstance(sets, Polyhedron) else sets[-1]


def linear_part(P: Polyhedron, tol: float = 1e-9):
    """``(C, d)`` on R³ of the linear part of a 6-D set on ``[linear; angular]``.

    The projection onto the linear coordinates (what (5.8) and (5.21) draw: J_l times the
    joint box, the angular part free) when the set is full-dimensional: its vertices are
    found in 6-D and the hull of their linear parts is returned. A set without interior
    in 6-D (``translation_only`` pins ω = 0) has no 6-D vertices to find that way; it is
    cut at ω = 0 instead, which for such a set is the same thing. Returns None when
    neither works (empty).
    """
    if P.dim == 3:
        return P.C, P.d
    if P.dim != 6:
        raise ValueError(f"linear_part: expected a 3-D or 6-D polyhedron, got dim {P.dim}")
    keep = np.isfinite(P.d)
    C, d = P.C[keep], P.d[keep]
    norms = np.linalg.norm(C, axis=1)
    ok = norms > 1e-12
    C, d = C[ok] / norms[ok, None], d[ok] / norms[ok]
    if C.shape[0] >= 7 and d.min() > tol * max(d.max(), 1.0):
        try:
            V = HalfspaceIntersection(np.hstack((C, -d[:, None])), np.zeros(6)).intersections
            hull = ConvexHull(V[:, :3])
            return hull.equations[:, :3], -hull.equations[:, 3]
        except QhullError:
            pass  # flat in 6-D (or its linear projection is flat): cut instead
    # rows on ω alone become 0 <= d: polytope_mesh drops them, or finds the set empty
    return C[:, :3], d


def horizon_positions(horizon: Horizon) -> np.ndarray:
    """(h+1, 3) world positions of the planned knots."""
    return np.asarray(horizon.poses)[:, :3, 3]


# --------------------------------------------------------------------------- drawing


def _triad(meshcat: Meshcat, path: str, length: float, radius: float, opacity: float = 1.0):
    """Three cylinders along x (red), y (green), z (blue) under ``path``."""
    rotations = (
        RotationMatrix.MakeYRotation(math.pi / 2),
        RotationMatrix.MakeXRotation(-math.pi / 2),
        RotationMatrix(),
    )
    for axis, (name, R, rgba) in enumerate(zip("xyz", rotations, _TARGET_RGBA, strict=True)):
        p = np.zeros(3)
        p[axis] = length / 2
        c = Rgba(rgba.r(), rgba.g(), rgba.b(), opacity)
        meshcat.SetObject(f"{path}/{name}", Cylinder(radius, length), c)
        meshcat.SetTransform(f"{path}/{name}", RigidTransform(R, p))


def _sdf_visuals(name: str):
    """``(visual name, shape, X_LG, rgba)`` of each ``<visual>`` of a shipped scene file
    (:func:`~drake_lmpc.robot.model_path`): boxes, cylinders, spheres and capsules posed
    in the model's one link frame, which is what ``models/*.sdf`` hold."""
    import xml.etree.ElementTree as ET

    shapes = {
        "box": lambda g: Box(*_floats(g.findtext("size"))),
        "cylinder": lambda g: Cylinder(float(g.findtext("radius")), float(g.findtext("length"))),
        "sphere": lambda g: Sphere(float(g.findtext("radius"))),
        "capsule": lambda g: Capsule(float(g.findtext("radius")), float(g.findtext("length"))),
    }
    out = []
    for visual in ET.parse(model_path(name)).getroot().iter("visual"):
        (geometry,) = list(visual.find("geometry"))
        if geometry.tag not in shapes:
            raise ValueError(f"{name}: visual {visual.get('name')!r} is a {geometry.tag}, "
                             f"not one of {sorted(shapes)}")  # fmt: skip
        pose = _floats(visual.findtext("pose") or "0 0 0 0 0 0")
        X_LG = RigidTransform(RollPitchYaw(pose[3:]), pose[:3])
        diffuse = _floats(visual.findtext("material/diffuse") or "0.7 0.7 0.7 1")
        out.append((visual.get("name"), shapes[geometry.tag](geometry), X_LG, Rgba(*diffuse)))
    return out


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def draw_model(meshcat: Meshcat, path: str, name: str) -> None:
    """Draw the visuals of the shipped scene file ``name`` (e.g. ``"table.sdf"``) under
    ``path``, in its link frame: place it with ``meshcat.SetTransform(path, X)``."""
    for visual, shape, X_LG, rgba in _sdf_visuals(name):
        meshcat.SetObject(f"{path}/{visual}", shape, rgba)
        meshcat.SetTransform(f"{path}/{visual}", X_LG)


def _facing_robot(p: np.ndarray) -> RigidTransform:
    """The human proxy's pose under its measured point ``p``: feet on the floor, facing
    the robot's base (the proxy faces +x in its own frame)."""
    yaw = math.atan2(-p[1], -p[0]) if np.hypot(p[0], p[1]) > 1e-9 else 0.0
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [0.0, 0.0, FLOOR_Z - p[2]])


def _see_through(meshcat: Meshcat, path: str) -> None:
    """Let a translucent object not hide what lies inside or behind it (three.js writes
    the depth of transparent surfaces too: a polytope inside a shell would vanish)."""
    meshcat.SetProperty(f"{path}/<object>", "material.depthWrite", False)


class _Versioned:
    """A shape at ``path`` that changes over a run (see the module docstring, Replays)."""

    def __init__(self, meshcat: Meshcat, path: str):
        self.meshcat, self.path, self.n = meshcat, path, 0
        self.live = False  # a live (unversioned) object exists at path

    def draw(self, t: float, setter) -> None:
        m = self.meshcat
        if m not in _RECORDING:
            if self.n:  # a recording ended: back to one object
                m.Delete(self.path)
                self.n = 0
            setter(self.path)
            self.live = True
            return
        if self.live:  # drawn live before the recording began: versions replace it
            m.Delete(self.path)
            self.live = False
        new = f"{self.path}/v{self.n}"
        setter(new)
        if t > 0:
            m.SetProperty(new, "visible", False, 0.0)
        m.SetProperty(new, "visible", True, t)
        if self.n:
            m.SetProperty(f"{self.path}/v{self.n - 1}", "visible", False, t)
        self.n += 1

    def hide(self, t: float) -> None:
        m = self.meshcat
        if m in _RECORDING and self.n:
            m.SetProperty(f"{self.path}/v{self.n - 1}", "visible", False, t)
        elif m not in _RECORDING and self.live:
            m.SetProperty(self.path, "visible", False)

    def show(self) -> None:
        if self.meshcat not in _RECORDING and self.live:
            self.meshcat.SetProperty(self.path, "visible", True)


class MeshcatScene(LeafSystem):
    """Draws target, horizon, humans and polytopes (Figs. 5.3, 5.4) every ``period``.

    Input ports: ``target_pose`` and ``ee_pose`` (RigidTransform), ``horizon`` (Horizon),
    ``constraints`` (ConstraintSet; optional), ``human_positions`` (3k, world; only when
    ``max_humans`` > 0, optional). ``d_m``, ``d_M``: the shell radii (3.53).
    ``polytope_dt``: the factor of Figs. 5.3/5.4. The polytopes follow the end effector
    at every publish; their shapes (≈ 7 ms each: vertices of a 6-D polytope) are
    recomputed every ``polytope_period``. Publishing only; no state, no outputs.
    Transforms are sent with the context time so that a Meshcat recording animates them.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        max_humans: int = 1,
        period: float = 0.04,
        d_m: float = 0.2,
        d_M: float = 1.0,
        human_radius: float = 0.12,
        polytope_dt: float = DT_VISUAL,
        polytope_period: float = 0.2,
    ):
        super().__init__()
        if not isinstance(meshcat, Meshcat):
            raise TypeError(f"meshcat must be a pydrake.geometry.Meshcat, got {type(meshcat)}")
        if not (isinstance(max_humans, int) and max_humans >= 0):
            raise ValueError(f"max_humans must be an integer >= 0, got {max_humans!r}")
        for name, v in (
            ("period", period),
            ("human_radius", human_radius),
            ("polytope_dt", polytope_dt),
            ("polytope_period", polytope_period),
        ):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (0 < d_m < d_M and math.isfinite(d_M)):
            raise ValueError(f"need 0 < d_m < d_M (finite, metres), got d_m={d_m}, d_M={d_M}")
        self.meshcat = meshcat
        self.max_humans = max_humans
        self.polytope_dt = float(polytope_dt)
        self.polytope_period = float(polytope_period)
        self._shapes_time = -math.inf
        self.publish_count = 0
        self.publish_seconds = 0.0  # wall time spent drawing, for measurements
        rt = AbstractValue.Make(RigidTransform())
        self._target = self.DeclareAbstractInputPort("target_pose", rt)
        self._ee = self.DeclareAbstractInputPort("ee_pose", AbstractValue.Make(RigidTransform()))
        self._horizon = self.DeclareAbstractInputPort(
            "horizon", AbstractValue.Make(Horizon(*_empty_horizon_arrays()))
        )
        self._constraints = self.DeclareAbstractInputPort(
            "constraints", AbstractValue.Make(ConstraintSet())
        )
        self._humans = (
            self.DeclareVectorInputPort("human_positions", 3 * max_humans) if max_humans else None
        )
        self.DeclareInitializationPublishEvent(self._publish)
        self.DeclarePeriodicPublishEvent(float(period), 0.0, self._publish)

        # static geometry, drawn once
        m = meshcat
        draw_model(m, f"{ROOT}/table", "table.sdf")
        m.SetTransform(f"{ROOT}/table", X_WORLD_TABLE)
        _triad(m, f"{ROOT}/target", 0.12, 0.006)
        draw_model(m, f"{ROOT}/target/brick", "brick.sdf")
        for i in range(max_humans):
            base = f"{ROOT}/humans/h{i}"
            draw_model(m, f"{base}/proxy", "human.sdf")
            m.SetObject(f"{base}/body", Sphere(human_radius), _HUMAN_RGBA)
            m.SetObject(f"{base}/d_m", Sphere(d_m), _D_M_RGBA)
            m.SetObject(f"{base}/d_M", Sphere(d_M), _D_MM_RGBA)
            _see_through(m, f"{base}/d_m")
            _see_through(m, f"{base}/d_M")
        self._line = _Versioned(m, f"{ROOT}/horizon/line")
        self._twist = _Versioned(m, f"{ROOT}/twist_polytope")
        self._reach = _Versioned(m, f"{ROOT}/reachable_set")
        self._knots = 0
        self._last_horizon = None

    # ------------------------------------------------------------------ publish
    def _publish(self, context):
        wall = time.perf_counter()
        m, t = self.meshcat, context.get_time()
        X_WT = self._target.Eval(context)
        m.SetTransform(f"{ROOT}/target", X_WT, t)
        X_WE = self._ee.Eval(context)
        self._draw_horizon(context, t)
        if self._humans is not None and self._humans.HasValue(context):
            humans = np.asarray(self._humans.Eval(context), dtype=float).reshape(-1, 3)
            for i, p in enumerate(humans):
                path = f"{ROOT}/humans/h{i}"
                visible = bool(np.isfinite(p).all() and np.linalg.norm(p) < _FAR)
                m.SetProperty(path, "visible", visible, t)
                if visible:
                    m.SetTransform(path, RigidTransform(p), t)
                    m.SetTransform(f"{path}/proxy", _facing_robot(p), t)
        if t - self._shapes_time >= self.polytope_period - 1e-9:
            self._shapes_time = t
            sets = None
            if self._constraints.HasValue(context):
                sets = self._constraints.Eval(context)
            for name, versioned in (("twist", self._twist), ("pose", self._reach)):
                P = _pick(getattr(sets, name)) if sets is not None else None
                self._draw_polytope(versioned, P, t)
        for versioned in (self._twist, self._reach):
            if versioned.live or versioned.n:
                m.SetTransform(versioned.path, X_WE, t)  # body-frame shapes follow the EE
        self.publish_count += 1
        self.publish_seconds += time.perf_counter() - wall
        return EventStatus.Succeeded()

    def _draw_horizon(self, context, t):
        hz = self._horizon.Eval(context)
        if hz is self._last_horizon:
            return
        self._last_horizon = hz
        m = self.meshcat
        poses = np.asarray(hz.poses)
        if not np.isfinite(poses).all():
            return  # a failed plan: keep the last drawing
        for k in range(self._knots, poses.shape[0]):
            _triad(m, f"{ROOT}/horizon/knot_{k}", 0.04, 0.003, opacity=0.8)
        self._knots = max(self._knots, poses.shape[0])
        for k in range(self._knots):
            path = f"{ROOT}/horizon/knot_{k}"
            if k < poses.shape[0]:
                m.SetTransform(path, RigidTransform(poses[k]), t)
            m.SetProperty(path, "visible", k < poses.shape[0], t)
        pts = np.ascontiguousarray(poses[:, :3, 3].T)
        self._line.draw(t, lambda path: m.SetLine(path, pts, 3.0, _HORIZON_RGBA))

    def _draw_polytope(self, versioned: _Versioned, P, t):
        m = self.meshcat
        mesh = None
        if P is not None and P.dim in (3, 6):
            part = linear_part(P)
            if part is not None:
                mesh = polytope_mesh(part[0] * 1.0, part[1] * self.polytope_dt)
        if mesh is None:
            # no such source, or the set is empty/flat (no volume to draw)
            versioned.hide(t)
            return
        V, F = mesh
        # body-frame displacements; the parent path holds X_WE
        W = np.ascontiguousarray(V.T)
        rgba = _TWIST_RGBA if versioned is self._twist else _REACH_RGBA
        faces = np.ascontiguousarray(F.T.astype(np.int32))

        def set_mesh(path):
            m.SetTriangleMesh(path, W, faces, rgba)
            _see_through(m, path)

        versioned.show()
        versioned.draw(t, set_mesh)


def _empty_horizon_arrays():
    # the model value of the horizon port: one knot at the identity, standing still
    return (
        np.zeros(2),
        np.stack([np.eye(4), np.eye(4)]),
        np.zeros((2, 6)),
        np.zeros((2, 6)),
        np.zeros((1, 6)),
    )


def _shell_radii(sources) -> tuple[float, float]:
    from .workspace import HumanVelocityModulation

    for s in sources:
        if isinstance(s, HumanVelocityModulation):
            return float(s.d_m), float(s.d_M)
    return 0.2, 1.0  # (3.53)


def add_scene(
    builder: DiagramBuilder,
    meshcat: Meshcat,
    *,
    target_pose,
    ee_pose,
    horizon,
    constraints=None,
    human_positions=None,
    max_humans: int = 0,
    sources=(),
    period: float = 0.04,
    polytope_period: float = 0.2,
) -> MeshcatScene:
    """Add a :class:`MeshcatScene` to ``builder`` and connect it.

    Each port argument is an ``OutputPort`` of a system in ``builder`` or the name of an
    input already exported by ``builder`` (the scene then reads that exported input).
    ``period``: the drawing period; ``polytope_period``: how often the polytope shapes
    are recomputed (see :class:`MeshcatScene`).
    ``sources``: the analyzer's constraint sources (the first HumanVelocityModulation
    gives the shell radii d_m, d_M; else the defaults of (3.53)).
    """
    d_m, d_M = _shell_radii(sources)
    scene = builder.AddNamedSystem(
        "MeshcatScene",
        MeshcatScene(
            meshcat, max_humans, period=period, d_m=d_m, d_M=d_M, polytope_period=polytope_period
        ),
    )
    wiring = [
        ("target_pose", target_pose),
        ("ee_pose", ee_pose),
        ("horizon", horizon),
        ("constraints", constraints),
    ]
    if max_humans:
        wiring.append(("human_positions", human_positions))
    for name, source in wiring:
        if source is None:
            continue
        if isinstance(source, str):
            builder.ConnectInput(source, scene.GetInputPort(name))
        else:
            builder.Connect(source, scene.GetInputPort(name))
    return scene


# --------------------------------------------------------------------------- meshcat


def make_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server on localhost (``port`` in [1024, 65535], or the first free one
    from 7000). Needs no display: the browser is optional."""
    if port is not None and not (isinstance(port, int) and 1024 <= port <= 65535):
        raise ValueError(f"port must be an integer in [1024, 65535] or None, got {port!r}")
    return Meshcat(port) if port is not None else Meshcat()


def set_default_camera(meshcat: Meshcat) -> None:
    """Look at the Panda (base at the origin, reach ≈ 0.85 m) from the front right."""
    meshcat.SetCameraPose(CAMERA_IN_WORLD, CAMERA_TARGET)


def start_recording(meshcat: Meshcat, frames_per_second: float = 64.0) -> None:
    """Start a Meshcat recording; the scene then versions its changing shapes."""
    if not (math.isfinite(frames_per_second) and frames_per_second > 0):
        raise ValueError(f"frames_per_second must be finite and > 0, got {frames_per_second!r}")
    meshcat.StartRecording(frames_per_second, True)
    _RECORDING.add(meshcat)


def write_replay(meshcat: Meshcat, path) -> Path:
    """Stop the recording, publish it and write ``meshcat.StaticHtml()`` to ``path``.

    The page embeds the scene and the animation (three.js and meshcat included), opens
    without a server and plays the run; its camera starts at :func:`set_default_camera`.
    """
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"path must end in .html or .htm, got {str(path)!r}")
    meshcat.StopRecording()
    _RECORDING.discard(meshcat)
    meshcat.PublishRecording()
    set_default_camera(meshcat)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml(), encoding="utf-8")
    return path
