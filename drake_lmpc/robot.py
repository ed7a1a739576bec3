"""The Franka Emika Panda model, its manufacturer limits and kinematic queries.

The Panda is loaded from the ``example-robot-data`` package (installed from PyPI through
cmeel; no network). Its ``panda.urdf`` is preprocessed in memory before Drake parses it,
because as shipped it does not suit Drake or this project:

- its ``.stl`` collision meshes are rejected by Drake's parser (convex hulls are supported
  for .obj/.vtk/.gltf only), so every *mesh* collision element is dropped. The finger
  collision *boxes* are kept: they are primitives, and they give the tool a minimal contact
  geometry in a discrete simulation. The arm links therefore have no collision geometry;
  the ``.dae`` visual meshes stay and render in Meshcat;
- the two prismatic finger joints become fixed joints (the hand is welded open at
  ``finger_position`` per finger, so the model has exactly the 7 arm degrees of freedom);
- it has no ``<transmission>`` elements, so Drake would create no actuators; one
  ``SimpleTransmission`` per arm joint is added, and Drake gives each actuator the joint's
  URDF effort limit (87 N·m on joints 1-4, 12 N·m on joints 5-7);
- the ``<safety_controller>`` elements (Drake warns about and ignores them) and the
  non-standard ``<dynamics>`` attributes (D, K, mu_*) are removed; ``damping`` is kept.

``FrankaLimits`` holds the manufacturer limits of thesis Tables 5.3 (Cartesian) and 5.4
(joint). Errata in the thesis tables, applied here: in Table 5.4 the row labelled
:math:`\\dot q_m` is the joint *acceleration* limit (rad/s²) and the row labelled
:math:`\\ddot q_M` is the *jerk* limit (rad/s³); in Table 5.3 the linear acceleration and
jerk units are m/s² and m/s³ (printed as rad/s² and rad/s³).

Twists and Jacobians returned here are in the thesis order **[linear; angular]**; Drake's
``CalcJacobianSpatialVelocity`` rows are [angular; linear] and are converted with
:func:`drake_lmpc.lie.drake_to_thesis`.
"""

from __future__ import annotations

import importlib.metadata
import importlib.resources
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    Frame,
    JacobianWrtVariable,
    JointActuator,
    ModelInstanceIndex,
)
from scipy.linalg.lapack import dposv

from drake_lmpc.arrays import equal
from drake_lmpc.chain import SerialChain, _chain_terms
from drake_lmpc.checks import check_fields
from drake_lmpc.lie import drake_to_thesis

__all__ = [
    "ARM_JOINT_NAMES",
    "EE_FRAME_NAME",
    "DynamicsSnapshot",
    "FRANKA_LIMITS",
    "HOME_Q",
    "NQ",
    "FrankaLimits",
    "PandaDynamics",
    "PandaKinematics",
    "PandaModel",
    "add_panda",
    "damped_pinv",
    "make_panda_plant",
    "model_path",
    "panda_description_path",
    "panda_urdf_text",
    "readonly_array",
    "shrunk_joint_bounds",
    "spd_solve",
]

NQ = 7
"""Number of arm joints (the fingers are welded)."""

ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, NQ + 1))
FINGER_JOINT_NAMES: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
BASE_FRAME_NAME = "panda_link0"
EE_FRAME_NAME = "panda_hand_tcp"
"""The end effector frame: the hand's tool centre point, 0.1034 m beyond the flange."""

PACKAGE_NAME = "example-robot-data"
_URDF_RELPATH = "robots/panda_description/urdf/panda.urdf"


def readonly_array(values) -> np.ndarray:
    """``values`` as a float array that cannot be written (constants and limit tables)."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


HOME_Q = readonly_array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
"""The Panda's usual neutral configuration (TCP in front of the base, pointing down)."""


# --------------------------------------------------------------------------- limits


def _ro_field(values):
    return field(default_factory=lambda: readonly_array(values))


@dataclass(frozen=True, eq=False)
class FrankaLimits:
    """Franka Emika Panda limits (thesis Tables 5.3 and 5.4, with the errata applied).

    Joint arrays have 7 entries and are read-only. Cartesian limits are symmetric
    magnitudes; ``v_max6``, ``a_max6`` and ``j_max6`` stack them as 6-vectors in the
    thesis order [linear; angular].
    """

    # Table 5.3, Cartesian (translation in m/s, m/s², m/s³; rotation in rad/s, rad/s², rad/s³).
    lin_vel_max: float = 1.7
    lin_acc_max: float = 13.0
    lin_jerk_max: float = 6500.0
    ang_vel_max: float = 2.5
    ang_acc_max: float = 25.0
    ang_jerk_max: float = 12500.0
    # Table 5.4, joint space.
    q_max: np.ndarray = _ro_field([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    q_min: np.ndarray = _ro_field([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    qd_max: np.ndarray = _ro_field([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # rad/s
    qdd_max: np.ndarray = _ro_field([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # rad/s²
    qddd_max: np.ndarray = _ro_field([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
    tau_max: np.ndarray = _ro_field([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # N·m
    taud_max: np.ndarray = _ro_field([1000.0] * 7)  # N·m/s

    def __post_init__(self) -> None:
        check_fields(self, "FrankaLimits.")
        for name in ("q_max", "q_min", "qd_max", "qdd_max", "qddd_max", "tau_max", "taud_max"):
            a = readonly_array(getattr(self, name))
            if a.shape != (NQ,):
                raise ValueError(f"FrankaLimits.{name} must have shape ({NQ},), got {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.q_min >= self.q_max):
            raise ValueError("FrankaLimits: q_min must be below q_max")

    @property
    def v_max6(self) -> np.ndarray:
        """Twist bound [v; ω] magnitudes, thesis order."""
        return np.array([self.lin_vel_max] * 3 + [self.ang_vel_max] * 3)

    @property
    def a_max6(self) -> np.ndarray:
        """Twist-derivative bound [v̇; ω̇] magnitudes, thesis order."""
        return np.array([self.lin_acc_max] * 3 + [self.ang_acc_max] * 3)

    @property
    def j_max6(self) -> np.ndarray:
        """Twist second-derivative (jerk) bound [v̈; ω̈] magnitudes, thesis order."""
        return np.array([self.lin_jerk_max] * 3 + [self.ang_jerk_max] * 3)


FRANKA_LIMITS = FrankaLimits()


# --------------------------------------------------------------------------- files


def panda_description_path() -> Path:
    """The ``share/example-robot-data`` folder of the installed example-robot-data package.

    Found through the distribution's metadata, then by scanning ``sys.path`` for a
    ``cmeel.prefix`` folder. Raises ``RuntimeError`` if the package is not installed.
    """
    candidates: list[Path] = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(dist.locate_file("cmeel.prefix/share/example-robot-data")))
    except importlib.metadata.PackageNotFoundError:
        pass
    for entry in [*sys.path, sys.prefix]:
        if entry:
            candidates.append(Path(entry) / "cmeel.prefix" / "share" / "example-robot-data")
    for c in candidates:
        if (c / _URDF_RELPATH).is_file():
            return c.resolve()
    raise RuntimeError(
        "example-robot-data not found: expected <site-packages>/cmeel.prefix/share/"
        f"example-robot-data/{_URDF_RELPATH}. Install it with `pip install example-robot-data`."
    )


def model_path(name: str) -> str:
    """Absolute path of a scene file shipped in ``drake_lmpc.models`` (e.g. ``"brick.sdf"``).

    Falls back to the ``models/`` folder of a source checkout when the ``drake_lmpc.models``
    package is not importable (e.g. an install that did not map it).
    """
    try:
        folder = importlib.resources.files("drake_lmpc.models")
    except ModuleNotFoundError:
        folder = Path(__file__).resolve().parent.parent / "models"
    p = folder.joinpath(name)
    if not p.is_file():
        raise FileNotFoundError(f"no scene file {name!r} in drake_lmpc.models ({folder})")
    return str(p)


@lru_cache(maxsize=8)
def panda_urdf_text(finger_position: float = 0.04, name: str = "panda") -> str:
    """The preprocessed Panda URDF (see the module docstring), as a string.

    ``finger_position`` is the welded opening of each finger in metres (0 = closed,
    0.04 = fully open); ``name`` becomes the robot (model instance) name.
    """
    root = ET.parse(panda_description_path() / _URDF_RELPATH).getroot()
    root.set("name", name)
    for link in root.iter("link"):
        for col in list(link.findall("collision")):
            if col.find("geometry/mesh") is not None:
                link.remove(col)
    for joint in root.iter("joint"):
        jname = joint.get("name")
        for sc in joint.findall("safety_controller"):
            joint.remove(sc)
        if jname in FINGER_JOINT_NAMES:
            axis = np.array([float(s) for s in joint.find("axis").get("xyz").split()])
            origin = joint.find("origin")
            xyz = np.array([float(s) for s in origin.get("xyz").split()]) + finger_position * axis
            origin.set("xyz", " ".join(repr(float(x)) for x in xyz))
            joint.set("type", "fixed")
            for tag in ("axis", "limit", "dynamics", "mimic"):
                for el in joint.findall(tag):
                    joint.remove(el)
        for dyn in joint.findall("dynamics"):
            for attr in list(dyn.attrib):
                if attr not in ("damping", "friction"):
                    del dyn.attrib[attr]
    for jname in ARM_JOINT_NAMES:
        tr = ET.SubElement(root, "transmission", name=f"{jname}_transmission")
        ET.SubElement(tr, "type").text = "transmission_interface/SimpleTransmission"
        j = ET.SubElement(tr, "joint", name=jname)
        ET.SubElement(j, "hardwareInterface").text = "hardware_interface/EffortJointInterface"
        a = ET.SubElement(tr, "actuator", name=f"{jname}_actuator")
        ET.SubElement(a, "mechanicalReduction").text = "1"
    return ET.tostring(root, encoding="unicode")


# --------------------------------------------------------------------------- plant


@dataclass(frozen=True)
class PandaModel:
    """Handles to a Panda added to a ``MultibodyPlant`` by :func:`add_panda`."""

    model_instance: ModelInstanceIndex
    ee_frame: Frame
    base_frame: Frame
    joint_names: tuple[str, ...]
    actuators: tuple[JointActuator, ...]


def add_panda(
    plant: MultibodyPlant,
    *,
    X_WB: RigidTransform | None = None,
    finger_position: float = 0.04,
    name: str = "panda",
    limits: FrankaLimits = FRANKA_LIMITS,
    urdf_text: str | None = None,
) -> PandaModel:
    """Parse the Panda into an unfinalized ``plant`` and weld ``panda_link0`` at ``X_WB``.

    Works for continuous (``time_step=0``) and discrete plants, with or without a
    SceneGraph (visual meshes are registered only with one). The caller finalizes the
    plant. The joints' acceleration limits are set to ``limits.qdd_max`` (Drake stores
    them; no solver enforces them). ``urdf_text``: the model to parse instead of
    :func:`panda_urdf_text` (a simulated robot that departs from it, e.g. in its masses).
    """
    parser = Parser(plant)
    parser.package_map().Add(PACKAGE_NAME, str(panda_description_path()))
    text = urdf_text if urdf_text is not None else panda_urdf_text(finger_position, name)
    (instance,) = parser.AddModelsFromString(text, "urdf")
    base = plant.GetFrameByName(BASE_FRAME_NAME, instance)
    plant.WeldFrames(plant.world_frame(), base, X_WB if X_WB is not None else RigidTransform())
    actuators = []
    for i, jname in enumerate(ARM_JOINT_NAMES):
        joint = plant.GetJointByName(jname, instance)
        joint.set_acceleration_limits([-limits.qdd_max[i]], [limits.qdd_max[i]])
        actuators.append(plant.GetJointActuatorByName(f"{jname}_actuator", instance))
    return PandaModel(
        model_instance=instance,
        ee_frame=plant.GetFrameByName(EE_FRAME_NAME, instance),
        base_frame=base,
        joint_names=ARM_JOINT_NAMES,
        actuators=tuple(actuators),
    )


def make_panda_plant(time_step: float = 0.0) -> tuple[MultibodyPlant, PandaModel]:
    """A standalone, finalized plant holding only the Panda (no SceneGraph), for controllers."""
    plant = MultibodyPlant(time_step)
    model = add_panda(plant)
    plant.Finalize()
    return plant, model


# --------------------------------------------------------------------------- kinematics


class PandaKinematics:
    """Forward kinematics and end effector Jacobians on a private continuous plant.

    Built once and reused; the context is updated only when ``q`` changes. Pass an
    existing finalized ``plant`` and its ``model`` to share them instead.
    """

    def __init__(self, plant: MultibodyPlant | None = None, model: PandaModel | None = None):
        if plant is None:
            plant, model = make_panda_plant(0.0)
        elif model is None:
            raise ValueError("PandaKinematics: pass the PandaModel with the plant")
        self.plant = plant
        self.model = model
        self._context = plant.CreateDefaultContext()
        self._world = plant.world_frame()
        self._ee = model.ee_frame
        self._q = np.full(NQ, np.nan)
        self._zero = np.zeros(3)

    def _set_q(self, q) -> None:
        q = np.asarray(q, dtype=float)
        if q.shape != (NQ,):
            raise ValueError(f"q must have shape ({NQ},), got {q.shape}")
        if not equal(q, self._q):  # compiled: cheaper than np.array_equal, same answer
            self.plant.SetPositions(self._context, self.model.model_instance, q)
            self._q[:] = q

    def ee_pose(self, q) -> RigidTransform:
        """X_WE: pose of the end effector (hand TCP) frame in the world."""
        self._set_q(q)
        return self._ee.CalcPoseInWorld(self._context)

    def jacobian_body(self, q) -> np.ndarray:
        """6×7 Jacobian of the EE body twist (X⁻¹Ẋ)^∨, expressed in E, order [v; ω]."""
        self._set_q(q)
        J = self.plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self._ee, self._zero, self._world, self._ee
        )
        return drake_to_thesis(J)

    def jacobian_world(self, q) -> np.ndarray:
        """6×7 Jacobian of [ṗ_WE; ω_WE] (EE origin velocity, expressed in world), order [v; ω]."""
        self._set_q(q)
        J = self.plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self._ee, self._zero, self._world, self._world
        )
        return drake_to_thesis(J)


# --------------------------------------------------------------------------- R_q, R_qd

KEPT_UPPER = (3,)  # joint 4's upper bound, −0.0698 rad, is not scaled by R_q (5.90)
KEPT_LOWER = (5,)  # joint 6's lower bound, −0.0175 rad, is not scaled by R_q (5.90)


def shrunk_joint_bounds(R_q: float, limits: FrankaLimits = FRANKA_LIMITS):
    """``(q'_m, q'_M)`` of (5.90): the joint bounds scaled by R_q, but for joint 4's upper
    and joint 6's lower bound (Table 5.5 for R_q = 0.6). A scaled lower bound above its
    kept upper bound (joint 4, R_q < 0.023) is clamped to it."""
    lo = R_q * limits.q_min
    hi = R_q * limits.q_max
    lo[list(KEPT_LOWER)] = limits.q_min[list(KEPT_LOWER)]
    hi[list(KEPT_UPPER)] = limits.q_max[list(KEPT_UPPER)]
    return np.minimum(lo, hi), hi


# --------------------------------------------------------------------------- dynamics


@dataclass(frozen=True, eq=False)
class DynamicsSnapshot:
    """Everything a task-space controller needs at one measured state (4.1–4.3).

    ``M`` joint-space inertia; ``b = C(q, q̇)q̇ − τ_g(q) + D q̇`` the bias forces (with the
    model's viscous joint damping D), so that
    ``M q̈ = τ − b`` (4.1 with f = 0); ``tau_g`` the generalized gravity forces (holding
    torque is ``−tau_g``); ``X`` (4×4) the EE pose; ``v`` its body twist ``[v; ω]``;
    ``J`` the body Jacobian (``v = J q̇``); ``bias`` the body-twist acceleration bias,
    ``v̇ = J q̈ + bias``. The arrays are the model's cached values, shared by every block
    that asks about the same state: treat them as read-only (``q``, ``qd``, ``v``, ``b``
    and ``bias`` are).
    """

    q: np.ndarray
    qd: np.ndarray
    M: np.ndarray
    b: np.ndarray
    tau_g: np.ndarray
    X: np.ndarray
    v: np.ndarray
    J: np.ndarray
    bias: np.ndarray


class PandaDynamics:
    """M(q), bias forces, EE pose, body twist, body Jacobian and its bias of the Panda in
    ``plant``, computed by its serial chain (:mod:`drake_lmpc.chain`: one compiled call of
    about 10 µs, where Drake's calls through pydrake take about 60; the tests compare the
    two to 1e-12).

    The body-twist derivative the MPC plans (d/dt of ``X⁻¹Ẋ``) is not Drake's spatial
    acceleration ``A_WE`` (which differentiates ``ω`` and ``ṗ`` in the world): expressed in
    E, their linear parts differ by ``ω × v``, which :meth:`snapshot` removes from Drake's
    bias ``J̇q̇``.
    """

    def __init__(self, plant: MultibodyPlant | None = None, model: PandaModel | None = None):
        if plant is None:
            plant, model = make_panda_plant(0.0)
        elif model is None:
            raise ValueError("PandaDynamics: pass the PandaModel with the plant")
        if plant.num_positions() != NQ or plant.num_velocities() != NQ:
            raise ValueError("PandaDynamics needs a plant holding only the Panda (7 dofs)")
        self.plant = plant
        self.model = model
        self.chain = SerialChain.from_plant(plant, model.joint_names, model.ee_frame)
        self._chain_args = self.chain.args()
        self._q = np.full(NQ, np.nan)
        self._terms_qd = None  # the q̇ of the chain's terms at _q
        self._qd = None
        self._snap = None
        # viscous joint damping of the model (URDF <dynamics damping>), part of the bias
        self.damping = np.array(
            [
                plant.GetJointByName(n, model.model_instance).default_damping()
                for n in model.joint_names
            ]
        )

    def _kinematics(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """The chain's terms at ``q`` (and ``qd``; at rest if None and ``q`` is new), unless
        they are those already (several blocks of one tick ask about the same state)."""
        same_q = equal(q, self._q)  # compiled: cheaper than np.array_equal, same answer
        if same_q and (qd is None or equal(qd, self._terms_qd)):
            return
        if qd is None:
            qd = np.zeros(NQ)
        self._X, self._J, self._M, self._Cv, self._tau_g, self._bias = _chain_terms(
            q, qd, *self._chain_args
        )
        self._terms_qd = qd.copy()
        self._snap = None
        if not same_q:
            self._q = q.copy()
            self._q.setflags(write=False)  # shared with the snapshots at q
            self._qd = None

    def ee_pose_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(X_WE as 4×4, body Jacobian [v; ω])`` at ``q`` (kinematics only)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (NQ,):
            raise ValueError(f"q must have shape ({NQ},), got {q.shape}")
        self._kinematics(q)
        return self._X, self._J

    def ee_kinematics(self, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(X_WE as 4×4, body Jacobian, body twist J q̇)`` at ``(q, q̇)``; the twist is the
        snapshot's when one was taken at this state, so the blocks of one tick share it."""
        X, J = self.ee_pose_and_jacobian(q)
        if self._snap is not None and equal(qd, self._qd):
            return X, J, self._snap.v
        return X, J, J @ np.asarray(qd, dtype=float)

    def gravity_forces(self, q) -> np.ndarray:
        """τ_g(q), the generalized gravity forces (the holding torque is −τ_g)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (NQ,):
            raise ValueError(f"q must have shape ({NQ},), got {q.shape}")
        self._kinematics(q)
        return self._tau_g

    def snapshot(self, q, qd) -> DynamicsSnapshot:
        """The :class:`DynamicsSnapshot` at ``(q, q̇)`` (the last one again if unchanged)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if q.shape != (NQ,) or qd.shape != (NQ,):
            raise ValueError(f"q and qd must have shape ({NQ},), got {q.shape}, {qd.shape}")
        if self._snap is not None and equal(q, self._q) and equal(qd, self._qd):
            return self._snap
        self._kinematics(q, qd)
        terms = _snapshot_terms(self._J, qd, self._bias, self._Cv, self._tau_g, self.damping)
        terms.setflags(write=False)  # v, bias and b are views of it, shared with the snapshot
        qd = terms[19:]
        self._qd = qd
        self._snap = DynamicsSnapshot(
            self._q, qd, self._M, terms[12:19], self._tau_g, self._X, terms[:6], self._J,
            terms[6:12],
        )  # fmt: skip
        return self._snap


@njit(cache=True)
def _snapshot_terms(J, qd, bias_drake, Cv, tau_g, damping):
    """``[v (6); bias (6); b (7); q̇ (7)]`` of :meth:`PandaDynamics.snapshot` in one call:
    ``v = J q̇``; Drake's ``J̇q̇`` (``[angular; linear]``, the classical acceleration bias)
    reordered to ``[linear; angular]`` with ``ω × v`` taken off its linear part (the
    body-twist derivative); ``b = C q̇ − τ_g + D q̇``; and a copy of ``q̇``."""
    out = np.empty(26)
    for i in range(6):
        acc = 0.0
        for j in range(7):
            acc += J[i, j] * qd[j]
        out[i] = acc
    u0, u1, u2, w0, w1, w2 = out[0], out[1], out[2], out[3], out[4], out[5]
    out[6] = bias_drake[3] - (w1 * u2 - w2 * u1)
    out[7] = bias_drake[4] - (w2 * u0 - w0 * u2)
    out[8] = bias_drake[5] - (w0 * u1 - w1 * u0)
    for i in range(3):
        out[9 + i] = bias_drake[i]
    for j in range(7):
        out[12 + j] = Cv[j] - tau_g[j] + damping[j] * qd[j]
        out[19 + j] = qd[j]
    return out


def snapshot_terms(J, qd, bias_drake, Cv, tau_g, damping) -> np.ndarray:
    """``[v; bias; b; q̇]`` in numpy: ``v = J q̇``, Drake's ``J̇q̇`` reordered to
    ``[linear; angular]`` less ``ω × v`` on its linear part, ``b = C q̇ − τ_g + D q̇`` and a
    copy of ``q̇``. The readable twin of the compiled :func:`_snapshot_terms`."""
    v = J @ qd
    bias = drake_to_thesis(bias_drake)
    bias[:3] -= np.cross(v[3:], v[:3])
    return np.concatenate((v, bias, Cv - tau_g + damping * qd, qd))


# --------------------------------------------------------------------------- Jacobian algebra
# shared by the tracker (control) and the workspace sets, which do not import each other


def spd_solve(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, int]:
    """``A⁻¹B`` for a symmetric positive-definite ``A`` by Cholesky (LAPACK ``posv``: a
    few µs, a third of ``np.linalg.solve`` at these sizes, which matters at 1 kHz).
    Returns ``(X, 0)``, or the general solve and LAPACK's ``info`` if ``A`` is not SPD."""
    _, X, info = dposv(A, B)
    if info != 0:
        X = np.linalg.solve(A, B)
    return X, info


def damped_pinv(J, damping: float = 1e-8) -> np.ndarray:
    """The damped right pseudo-inverse ``J⁺ = Jᵀ(JJᵀ + λI)⁻¹`` (5.87) of ``J`` (m, n), or of
    each of a stack (..., m, n). The damping λ keeps it defined (and close to the exact
    one) at singular configurations, where JJᵀ loses rank."""
    J = np.asarray(J, dtype=float)
    m = J.shape[-2]
    if J.ndim == 2:
        JJt = J @ J.T
        JJt.flat[:: m + 1] += damping
        X, _ = spd_solve(JJt, J)  # (JJᵀ + λI)⁻¹ J, JJᵀ symmetric
        return X.T
    JJt = J @ np.swapaxes(J, -1, -2) + damping * np.eye(m)
    return np.swapaxes(np.linalg.solve(JJt, J), -1, -2)
