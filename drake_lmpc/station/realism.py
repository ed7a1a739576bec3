"""How far the simulated station departs from the controller's nominal model: the terms
of :class:`Realism`, which :func:`~drake_lmpc.station.build_sim_station` builds in.

The controller keeps its own nominal model (:class:`~drake_lmpc.robot.PandaDynamics`);
every term here changes only the station, so the controller meets what a real Panda would
give it:

- joint friction, as a generalized force on the plant from its own state
  (:class:`JointFriction`): a viscous term on top of the URDF damping and the Panda's
  identified friction (:func:`gaz_friction`). Drake's ``MultibodyPlant`` ignores URDF
  ``friction``;
- a payload welded to the end-effector frame of the plant (:func:`add_realistic_panda`);
- link masses and inertias scaled by seeded factors (:func:`link_mass_factors`);
- the torque delayed, rate-limited and low-passed between the station's ``torque`` input
  and the plant (:class:`ActuationLag`);
- noise and encoder quantisation on the measured ``state`` (:class:`StateSensor`); the
  plant's own state, and what Meshcat draws, stay true.

``Realism()`` (preset ``ideal``) has no effect, and the station then holds no system of
this module: it is the station without realism, number for number.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import BasicVector, LeafSystem

from ..checks import check_fields
from ..robot import (
    BASE_FRAME_NAME,
    FRANKA_LIMITS,
    NQ,
    PandaModel,
    add_panda,
    panda_urdf_text,
    readonly_array,
)

__all__ = [
    "GAZ_PHI1",
    "GAZ_PHI2",
    "GAZ_PHI3",
    "PAYLOAD_RADIUS",
    "REALISM_PRESETS",
    "realism_record",
    "ActuationLag",
    "JointFriction",
    "Realism",
    "StateSensor",
    "add_realistic_panda",
    "gaz_friction",
    "link_mass_factors",
    "low_pass_gain",
    "realism_preset",
]


# Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, "Dynamic identification of the Franka
# Emika Panda robot with retrieval of feasible parameters using penalty-based
# optimization", IEEE RA-L 4(4), 2019: the identified friction parameters, joints 1-7.
GAZ_PHI1 = readonly_array([0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489])  # N·m
GAZ_PHI2 = readonly_array([5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336])  # s/rad
GAZ_PHI3 = readonly_array(
    [0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526]
)  # rad/s

PAYLOAD_RADIUS = 0.03
"""m: the payload is a solid sphere of this radius (so it has rotational inertia too)."""

_MASS_STREAM, _NOISE_STREAM = 1, 0  # the seed's independent random streams
_NOISE_BLOCK = 1024  # periods of noise drawn at once


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # 1 / (1 + e^(−x)), without overflow


def gaz_friction(qd) -> np.ndarray:
    """τ_f(q̇) = φ1 / (1 + e^(−φ2 (q̇ + φ3))) − φ1 / (1 + e^(−φ2 φ3)), per joint: the
    friction torque the joint consumes (Gaz et al., RA-L 2019, see :data:`GAZ_PHI1`), so
    the links receive τ − τ_f. It is 0 at rest and has the sign of q̇ beyond |φ3|; it
    saturates at about ±φ1/2 (Coulomb-like), smoothly, so an explicit step resolves it."""
    qd = np.asarray(qd, dtype=float)
    return GAZ_PHI1 * (_sigmoid(GAZ_PHI2 * (qd + GAZ_PHI3)) - _sigmoid(GAZ_PHI2 * GAZ_PHI3))


def low_pass_gain(hz: float, dt: float) -> float:
    """``a/(a + 1)``, a = 2π f Δt: the gain of libfranka's first-order low-pass on the
    commanded torque, ``y ← y + gain·(u − y)`` each period (this station and the simulated
    driver filter alike)."""
    a = 2 * math.pi * hz * dt
    return a / (a + 1)


def _vector(obj, name: str, n: int) -> tuple[float, ...]:
    v = getattr(obj, name)
    try:
        a = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (n,) or not np.isfinite(a).all():
        raise ValueError(f"realism.{name} must be a finite {n}-vector, got {v!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class Realism:
    """What the simulated station adds to the nominal Panda; the defaults add nothing.

    - ``viscous`` (7, N·m·s/rad, ≥ 0): viscous joint friction on top of the URDF damping;
    - ``friction_scale`` (≥ 0): multiplies the identified friction :func:`gaz_friction`;
    - ``payload_kg`` (0 to 3 kg, the Panda's rated payload) at ``payload_com`` (3, m, in
      the end-effector frame ``panda_hand_tcp``; within 0.5 m of its origin): a solid
      sphere welded to the plant's end effector, unknown to the controller;
    - ``link_mass_spread`` (in [0, 0.5]): each link's mass and inertia scaled by a factor
      drawn from U(1 − s, 1 + s);
    - ``q_noise_std`` (rad), ``v_noise_std`` (rad/s) (≥ 0): Gaussian noise on the measured
      q, q̇, drawn once per period; ``q_quantum`` (rad, in [0, 0.01]): the measured q is
      rounded to this encoder step (after the noise);
    - ``delay_periods`` (0 to 100): whole periods between the ``torque`` input and the
      plant; ``rate_limit``: the applied torque changes by at most τ̇_M Δt a period
      (libfranka's ``limit_rate``); ``low_pass_hz`` (None, or > 0 Hz): libfranka's
      first-order low-pass on the torque;
    - ``seed`` (≥ 0): the noise's and the mass factors' random streams.
    """

    viscous: tuple = (0.0,) * NQ
    friction_scale: float = 0.0
    payload_kg: float = 0.0
    payload_com: tuple = (0.0, 0.0, 0.0)
    link_mass_spread: float = 0.0
    q_noise_std: float = 0.0
    v_noise_std: float = 0.0
    q_quantum: float = 0.0
    delay_periods: int = 0
    low_pass_hz: float | None = None
    rate_limit: bool = False
    seed: int = 0

    def __post_init__(self):
        check_fields(self, "realism.")
        object.__setattr__(self, "viscous", _vector(self, "viscous", NQ))
        object.__setattr__(self, "payload_com", _vector(self, "payload_com", 3))
        if min(self.viscous) < 0:
            raise ValueError(f"realism.viscous must be >= 0 N·m·s/rad, got {self.viscous!r}")
        ranges = {  # name: (low, high, unit)
            "friction_scale": (0.0, math.inf, ""),
            "payload_kg": (0.0, 3.0, " kg"),
            "link_mass_spread": (0.0, 0.5, ""),
            "q_noise_std": (0.0, math.inf, " rad"),
            "v_noise_std": (0.0, math.inf, " rad/s"),
            "q_quantum": (0.0, 0.01, " rad"),
        }
        for name, (lo, hi, unit) in ranges.items():
            v = getattr(self, name)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"realism.{name} must be finite, in [{lo}, {hi}]{unit}, got {v!r}")
        if math.hypot(*self.payload_com) > 0.5:
            raise ValueError(
                f"realism.payload_com must lie within 0.5 m of the end-effector frame, "
                f"got {self.payload_com!r}"
            )
        if not 0 <= self.delay_periods <= 100:
            raise ValueError(f"realism.delay_periods must be in [0, 100], got {self.delay_periods}")
        if self.low_pass_hz is not None and not (
            math.isfinite(self.low_pass_hz) and self.low_pass_hz > 0
        ):
            raise ValueError(
                f"realism.low_pass_hz must be None or finite and > 0 Hz, got {self.low_pass_hz!r}"
            )
        if self.seed < 0:
            raise ValueError(f"realism.seed must be >= 0, got {self.seed}")

    @classmethod
    def preset(cls, name: str) -> Realism:
        """The preset ``name`` of :data:`REALISM_PRESETS` (what a configuration file's
        ``realism: NAME`` means)."""
        return realism_preset(name)

    @property
    def has_friction(self) -> bool:
        return self.friction_scale > 0 or max(self.viscous) > 0

    @property
    def has_noise(self) -> bool:
        return self.q_noise_std > 0 or self.v_noise_std > 0 or self.q_quantum > 0

    @property
    def has_actuation_lag(self) -> bool:
        return self.delay_periods > 0 or self.rate_limit or self.low_pass_hz is not None

    @property
    def is_ideal(self) -> bool:
        """True when no term has an effect (the station is the nominal one)."""
        return not (
            self.has_friction
            or self.has_noise
            or self.has_actuation_lag
            or self.payload_kg > 0
            or self.link_mass_spread > 0
        )


REALISM_PRESETS: dict[str, Realism] = {
    "ideal": Realism(),
    # friction: Gaz et al. 2019, which identify no viscous term beside their sigmoid;
    # payload, spread, noise and quantum: assumptions of a plausible lab setup, not
    # measurements (a 0.8 kg tool 5 cm past the TCP; CAD masses within 5 %; the Panda's
    # documentation states no encoder resolution: 2π/2¹⁹ is a 19-bit absolute encoder);
    # the command computed from a period's state acts from the next period (libfranka's
    # 1 kHz loop); low-pass at the Drake Franka driver's default 30 Hz and libfranka's
    # limit_rate, both on in torque mode (as DriverSimConfig's defaults).
    "lab": Realism(
        friction_scale=1.0,
        payload_kg=0.8,
        payload_com=(0.0, 0.0, 0.05),
        link_mass_spread=0.05,
        q_noise_std=1e-4,
        v_noise_std=5e-3,
        q_quantum=2 * math.pi / 2**19,
        delay_periods=1,
        low_pass_hz=30.0,
        rate_limit=True,
    ),
}


def realism_preset(name: str) -> Realism:
    """The preset ``name`` of :data:`REALISM_PRESETS`."""
    if name not in REALISM_PRESETS:
        raise ValueError(f"realism preset must be one of {sorted(REALISM_PRESETS)}, got {name!r}")
    return REALISM_PRESETS[name]


def realism_record(realism: Realism | None) -> dict:
    """Every field of ``realism`` (None: ideal), and the preset it is, if any: what a
    run's metrics record of the robot it ran on."""
    r = realism if realism is not None else Realism()
    preset = next((name for name, p in REALISM_PRESETS.items() if p == r), None)
    return {"preset": preset, **{k: (list(v) if isinstance(v, tuple) else v)
                                 for k, v in dataclasses.asdict(r).items()}}  # fmt: skip


# --------------------------------------------------------------------------- the plant


def link_mass_factors(realism: Realism) -> dict[str, float]:
    """Per link of the Panda that has mass (the base excepted: it is welded to the world),
    the factor its mass and inertia are scaled by, from U(1 − s, 1 + s), seeded."""
    root = ET.fromstring(panda_urdf_text())
    names = [
        link.get("name")
        for link in root.iter("link")
        if link.get("name") != BASE_FRAME_NAME
        and link.find("inertial") is not None
        and float(link.find("inertial/mass").get("value")) > 0
    ]
    s = realism.link_mass_spread
    draws = np.random.default_rng([realism.seed, _MASS_STREAM]).uniform(1 - s, 1 + s, len(names))
    return dict(zip(names, (float(f) for f in draws), strict=True))


def _scaled_urdf_text(factors: dict[str, float]) -> str:
    root = ET.fromstring(panda_urdf_text())
    for link in root.iter("link"):
        f = factors.get(link.get("name"))
        if f is None:
            continue
        mass = link.find("inertial/mass")
        mass.set("value", repr(float(mass.get("value")) * f))
        inertia = link.find("inertial/inertia")
        for key, value in inertia.attrib.items():
            inertia.set(key, repr(float(value) * f))
    return ET.tostring(root, encoding="unicode")


def add_realistic_panda(plant: MultibodyPlant, realism: Realism) -> PandaModel:
    """:func:`~drake_lmpc.robot.add_panda`, with the links' masses scaled
    (``link_mass_spread``) and the payload welded to the end effector; the caller
    finalizes the plant."""
    text = None
    if realism.link_mass_spread > 0:
        text = _scaled_urdf_text(link_mass_factors(realism))
    model = add_panda(plant, urdf_text=text)
    if realism.payload_kg > 0:
        body = plant.AddRigidBody(
            "payload",
            model.model_instance,
            SpatialInertia.SolidSphereWithMass(realism.payload_kg, PAYLOAD_RADIUS),
        )
        X_EP = RigidTransform(np.array(realism.payload_com))
        plant.WeldFrames(model.ee_frame, body.body_frame(), X_EP)
    return model


# --------------------------------------------------------------------------- systems


class JointFriction(LeafSystem):
    """The plant's ``state`` (14) → the generalized force (7) friction applies to the
    joints, −(b q̇ + s τ_f(q̇)) (:func:`gaz_friction`), for the plant's
    ``applied_generalized_force`` input. Evaluated at the period's state, as the rest of
    the discrete plant's explicit forces."""

    def __init__(self, realism: Realism):
        super().__init__()
        self._b = np.array(realism.viscous)
        self._s = realism.friction_scale
        self.DeclareVectorInputPort("state", 2 * NQ)
        self.DeclareVectorOutputPort(
            "generalized_force",
            NQ,
            self._calc,
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )

    def _calc(self, context, output):
        qd = np.asarray(self.get_input_port(0).Eval(context))[NQ:]
        tau = self._b * qd
        if self._s:
            tau = tau + self._s * gaz_friction(qd)
        output.SetFromVector(-tau)


class ActuationLag(LeafSystem):
    """The station's ``torque`` (7) → the torque the plant applies (7): ``delay_periods``
    whole periods late, then (``rate_limit``) moved at most τ̇_M Δt from the last applied
    and (``low_pass_hz``) filtered, y ← y + a/(a + 1)(u − y) with a = 2π f Δt, in the
    order of :class:`~drake_lmpc.station.driver_sim.DriverSim`. Its state starts at
    ``initial`` (the holding torque at q0: a robot at rest before the first command);
    without a delay the output follows the input in the same period."""

    def __init__(self, realism: Realism, time_step: float, initial):
        super().__init__()
        self._k = realism.delay_periods
        self._step = np.asarray(FRANKA_LIMITS.taud_max) * time_step if realism.rate_limit else None
        f = realism.low_pass_hz
        self._alpha = None if f is None else low_pass_gain(f, time_step)
        initial = np.asarray(initial, dtype=float).reshape(NQ)
        # [u_{n−k}, …, u_{n−1}, last rate-limited, last filtered]
        self._state = self.DeclareDiscreteState(BasicVector(np.tile(initial, self._k + 2)))
        self.DeclareVectorInputPort("torque", NQ)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        tickets = {self.xd_ticket()}
        if not self._k:  # without a delay, the input feeds through
            tickets.add(self.all_input_ports_ticket())
        self.DeclareVectorOutputPort(
            "applied_torque", NQ, self._calc, prerequisites_of_calc=tickets
        )

    def _applied(self, context) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x = context.get_discrete_state(self._state).get_value()
        k = self._k
        u = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        tau = x[:NQ] if k else u
        r_prev, y_prev = x[k * NQ : (k + 1) * NQ], x[(k + 1) * NQ :]
        r = tau if self._step is None else np.clip(tau, r_prev - self._step, r_prev + self._step)
        y = r if self._alpha is None else y_prev + self._alpha * (r - y_prev)
        return x, u, r, y

    def _calc(self, context, output):
        output.SetFromVector(self._applied(context)[3])

    def _update(self, context, discrete_state):
        x, u, r, y = self._applied(context)
        buffer = np.concatenate([x[NQ : self._k * NQ], u]) if self._k else x[:0]
        discrete_state.get_mutable_vector(self._state).SetFromVector(np.concatenate([buffer, r, y]))


class StateSensor(LeafSystem):
    """The plant's ``state`` (14) → the measured state (14): q + n_q rounded to the
    encoder step ``q_quantum``, q̇ + n_q̇, with n ~ N(0, σ²) drawn once per period (the
    period counter is the state). The noise of period n is a function of (``seed``, n)
    alone, so a simulation repeats, whichever context or order it runs in."""

    def __init__(self, realism: Realism, time_step: float):
        super().__init__()
        self._std = np.concatenate(
            [np.full(NQ, realism.q_noise_std), np.full(NQ, realism.v_noise_std)]
        )
        self._quantum = realism.q_quantum
        self._seed = realism.seed
        self._block = (-1, None)
        self._count = self.DeclareDiscreteState(1)
        self.DeclareVectorInputPort("state", 2 * NQ)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._advance)
        self.DeclareVectorOutputPort(
            "state",
            2 * NQ,
            self._calc,
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )

    def noise(self, n: int) -> np.ndarray:
        """The noise (14) of period ``n``."""
        b, i = divmod(n, _NOISE_BLOCK)
        if self._block[0] != b:
            rng = np.random.default_rng([self._seed, _NOISE_STREAM, b])
            self._block = (b, rng.standard_normal((_NOISE_BLOCK, 2 * NQ)))
        return self._block[1][i] * self._std

    def _advance(self, context, discrete_state):
        n = context.get_discrete_state(self._count).GetAtIndex(0)
        discrete_state.get_mutable_vector(self._count).SetAtIndex(0, n + 1)

    def _calc(self, context, output):
        x = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        n = int(context.get_discrete_state(self._count).GetAtIndex(0))
        y = x + self.noise(n)
        if self._quantum:
            y[:NQ] = self._quantum * np.round(y[:NQ] / self._quantum)
        output.SetFromVector(y)
