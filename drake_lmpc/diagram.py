"""Builders that wire the cascade: the one module that knows every port.

A cascade is a controller on a station, joined at the robot-facing ports only (measured
joint ``state`` in, joint ``torque`` out), so the controller cannot tell which station it
drives (the shape of Drake's hardware station)::

    ┌──────────────── build_controller (knows no plant) ────────────────┐
    │ target_pose ─► TangentSpaceMPC ─► TSIDController ─► torque ────────┼─► station
    │                     ▲   ▲                ▲                         │   (sim: Panda
    │  WorkspaceAnalyzer ─┘   └── EndEffectorSensor ◄── state ◄──────────┼──  MultibodyPlant,
    └────────────────────────────────────────────────────────────────────┘   1 kHz)

``build_velocity_controller`` (ch. 3) swaps the MPC for the velocity MPC at 50 Hz and the
TSID for the velocity IK at 1 kHz, whose integrated joint command is tracked by Drake's
``InverseDynamicsController`` on the controller's own copy of the Panda.
``build_sim_station`` is the simulated robot; :mod:`drake_lmpc.station` holds the LCM
station. ``build_cascade`` / ``build_velocity_cascade`` put a controller on the simulated
station.

Both return a ``Diagram`` with exported ports: inputs ``target_pose`` (RigidTransform),
``external_wrench`` (6: force and torque [f; τ] in the world, applied at the end effector,
e.g. an operator holding the robot), ``human_positions`` (3k, world), ``R_q`` and ``R_qd``
(1 each, the joint-range and joint-velocity modulation factors; optional); outputs
``state``, ``ee_pose``, ``ee_twist``, ``horizon``, ``mpc_status``, ``desired_pose``,
``desired_twist``, ``desired_acceleration``, ``torque``, ``controller_status``,
``constraints``, ``analyzer_status``, ``external_wrench_status`` (1 while the wrench input
is refused: not finite).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Saturation

from .checks import check_fields
from .config import require_positive
from .control import DiffIkConfig, DiffIKController, EndEffectorSensor, TsidConfig, TSIDController
from .mpc import AccelerationMPC, MpcConfig, TangentSpaceMPC, VelocityMPC
from .presets import chapter3_mpc, chapter4_mpc, chapter4_tsid
from .robot import HOME_Q, NQ, PandaDynamics, make_panda_plant
from .station import ExternalWrenchApplier, build_sim_station
from .workspace import WorkspaceAnalyzer

__all__ = [
    "STATION_KINDS",
    "StationOptions",
    "CascadeConfig",
    "ExternalWrenchApplier",
    "VelocityCascadeConfig",
    "build_cascade",
    "build_controller",
    "build_lcm_cascade",
    "build_run",
    "build_sim_station",
    "build_velocity_cascade",
    "build_velocity_controller",
    "connect_controller",
]


def _check_period(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0 seconds, got {value!r}")


def _check_q0(value, limits) -> np.ndarray:
    q0 = np.array(value, dtype=float).reshape(-1)
    if q0.shape != (NQ,) or not np.isfinite(q0).all():
        raise ValueError(f"q0 must be a finite {NQ}-vector, got {value!r}")
    if (q0 < limits.q_min).any() or (q0 > limits.q_max).any():
        raise ValueError(f"q0 must lie within the joint limits, got {q0.tolist()}")
    return q0


@dataclass(frozen=True, eq=False)
class CascadeConfig:
    """The ch. 4 cascade: plant step, MPC (+ its update period), TSID, initial joints,
    workspace sources and the number of human positions the analyzer reads.

    The TSID's posture target defaults to the home configuration: towards the mid-range
    posture (4.13) with Table 4.1's K_q the null-space reconfiguration from home runs joint
    1 into its velocity limit within 0.4 s.

    ``modulate_tracker``: R_q and R_q̇ shrink the TSID's joint limits as well as the MPC's
    sets, so that no joint, null-space motion included, exceeds them; False keeps the
    TSID's full limits, as the thesis's tracker did (§5.4.7)."""

    time_step: float = 1e-3
    mpc: MpcConfig = field(default_factory=chapter4_mpc)
    mpc_period: float = 1e-3
    tsid: TsidConfig = field(default_factory=chapter4_tsid)
    q0: object = tuple(HOME_Q)
    workspace_sources: tuple = ()
    max_humans: int = 1
    modulate_tracker: bool = True

    def __post_init__(self):
        check_fields(self, "")
        _check_period("time_step", self.time_step)
        _check_period("mpc_period", self.mpc_period)
        object.__setattr__(self, "q0", _check_q0(self.q0, self.tsid.limits))


@dataclass(frozen=True, eq=False)
class VelocityCascadeConfig:
    """The ch. 3 cascade: velocity MPC at ``mpc_period``, IK at ``ik.control_period``,
    joint tracking gains of the inverse-dynamics controller (kp, ki, kd per joint)."""

    time_step: float = 1e-3
    mpc: MpcConfig = field(default_factory=chapter3_mpc)
    mpc_period: float = 0.02
    ik: DiffIkConfig = field(default_factory=DiffIkConfig)
    joint_kp: float = 1600.0
    joint_kd: float = 80.0
    q0: object = tuple(HOME_Q)
    workspace_sources: tuple = ()
    max_humans: int = 1

    def __post_init__(self):
        check_fields(self, "")
        _check_period("time_step", self.time_step)
        _check_period("mpc_period", self.mpc_period)
        require_positive(self, "joint_kp", "joint_kd")
        object.__setattr__(self, "q0", _check_q0(self.q0, self.ik.limits))


# outputs of the MPC exported by both controllers, under their exported names
_MPC_OUTPUTS = (
    ("horizon", "horizon"),
    ("status", "mpc_status"),
    ("desired_pose", "desired_pose"),
    ("desired_twist", "desired_twist"),
    ("desired_acceleration", "desired_acceleration"),
)


def _planner(builder, mpc_system, sources, max_humans, dyn, control_period):
    """Sensor and analyzer around the MPC, the ``state`` input they read and the exported
    ports both controllers share.

    ``dyn`` (one controller-side model) is shared by every block that reads the measured
    state, so one tick computes the kinematics once; the analyzer latches its inputs once
    per ``control_period``."""
    sensor = builder.AddNamedSystem("EndEffectorSensor", EndEffectorSensor(dyn))
    analyzer = builder.AddNamedSystem(
        "WorkspaceAnalyzer",
        WorkspaceAnalyzer(
            sources, max_humans=max_humans, dynamics=dyn, latch_period=control_period
        ),
    )
    builder.ExportInput(sensor.GetInputPort("state"), "state")
    builder.ConnectInput("state", analyzer.GetInputPort("state"))
    builder.Connect(sensor.GetOutputPort("ee_pose"), mpc_system.GetInputPort("ee_pose"))
    builder.Connect(sensor.GetOutputPort("ee_twist"), mpc_system.GetInputPort("ee_twist"))
    builder.Connect(analyzer.GetOutputPort("constraints"), mpc_system.GetInputPort("constraints"))
    builder.ExportInput(mpc_system.GetInputPort("target_pose"), "target_pose")
    if max_humans:
        builder.ExportInput(analyzer.GetInputPort("human_positions"), "human_positions")
    # the modulation factors of §5.4.6-5.4.7; unconnected, the analyzer's defaults apply
    builder.ExportInput(analyzer.GetInputPort("R_q"), "R_q")
    builder.ExportInput(analyzer.GetInputPort("R_qd"), "R_qd")
    builder.ExportOutput(analyzer.GetOutputPort("status"), "analyzer_status")
    builder.ExportOutput(sensor.GetOutputPort("ee_pose"), "ee_pose")
    builder.ExportOutput(sensor.GetOutputPort("ee_twist"), "ee_twist")
    builder.ExportOutput(analyzer.GetOutputPort("constraints"), "constraints")
    for name, exported in _MPC_OUTPUTS:
        builder.ExportOutput(mpc_system.GetOutputPort(name), exported)


def build_controller(
    config: CascadeConfig | None = None, dynamics=None, periodic_mpc: bool = True
) -> Diagram:
    """The ch. 4–5 controller, which knows no plant: WorkspaceAnalyzer, TangentSpaceMPC
    and TSIDController on one controller-side model (the nominal Panda).

    Robot-facing ports: ``state`` (14: measured q, q̇) in, ``torque`` (7, gravity
    included) out. Task inputs ``target_pose``, ``human_positions`` (3k, if
    ``max_humans``), ``R_q``, ``R_qd``; outputs ``controller_status``, ``ee_pose``,
    ``ee_twist``, ``horizon``, ``mpc_status``, ``desired_pose``, ``desired_twist``,
    ``desired_acceleration``, ``constraints``, ``analyzer_status``. ``dynamics``: the
    controller-side model (a :class:`PandaDynamics`, shared by every block; a new one by
    default). ``periodic_mpc=False``: the loop re-plans (:meth:`TangentSpaceMPC.plan`)."""
    c = config if config is not None else CascadeConfig()
    builder = DiagramBuilder()
    mpc = builder.AddNamedSystem(
        "TangentSpaceMPC",
        TangentSpaceMPC(AccelerationMPC(c.mpc), period=c.mpc_period, periodic=periodic_mpc),
    )
    dyn = dynamics if dynamics is not None else PandaDynamics()
    tsid = builder.AddNamedSystem("TSIDController", TSIDController(c.tsid, dynamics=dyn))
    _planner(builder, mpc, c.workspace_sources, c.max_humans, dyn, c.tsid.control_period)
    builder.ConnectInput("state", tsid.GetInputPort("state"))
    for name in ("desired_pose", "desired_twist", "desired_acceleration"):
        builder.Connect(mpc.GetOutputPort(name), tsid.GetInputPort(name))
    # the modulation factors reach the joint limits of the tracker as well as the planner
    # (unconnected, the tracker's factors are 1: its full limits)
    if c.modulate_tracker:
        builder.ConnectInput("R_q", tsid.GetInputPort("R_q"))
        builder.ConnectInput("R_qd", tsid.GetInputPort("R_qd"))
    builder.ExportOutput(tsid.GetOutputPort("torque"), "torque")
    builder.ExportOutput(tsid.GetOutputPort("status"), "controller_status")
    diagram = builder.Build()
    diagram.set_name("chapter4_controller")
    return diagram


def build_velocity_controller(
    config: VelocityCascadeConfig | None = None, dynamics=None, periodic_mpc: bool = True
) -> Diagram:
    """The ch. 3 controller: velocity MPC (50 Hz) → DiffIKController (1 kHz) → joint
    tracking by Drake's ``InverseDynamicsController`` on a continuous copy of the nominal
    Panda, saturated at τ_max. The same ports and ``periodic_mpc`` as
    :func:`build_controller`."""
    c = config if config is not None else VelocityCascadeConfig()
    builder = DiagramBuilder()
    mpc = builder.AddNamedSystem(
        "TangentSpaceMPC",
        TangentSpaceMPC(
            VelocityMPC(c.mpc),
            period=c.mpc_period,
            execution_period=c.ik.control_period,
            periodic=periodic_mpc,
        ),
    )
    dyn = dynamics if dynamics is not None else PandaDynamics()
    ik = builder.AddNamedSystem("DiffIKController", DiffIKController(c.ik, dynamics=dyn))
    _planner(builder, mpc, c.workspace_sources, c.max_humans, dyn, c.ik.control_period)
    ctrl_plant, _ = make_panda_plant(0.0)
    kp = np.full(NQ, c.joint_kp)
    kd = np.full(NQ, c.joint_kd)
    joint_loop = builder.AddNamedSystem(
        "JointTracking",
        InverseDynamicsController(
            ctrl_plant, kp, np.zeros(NQ), kd, has_reference_acceleration=False
        ),
    )
    # the joint loop does not know the torque limits: saturate before the robot
    tau_max = c.ik.limits.tau_max
    saturation = builder.AddNamedSystem("TorqueSaturation", Saturation(-tau_max, tau_max))
    builder.ConnectInput("state", ik.GetInputPort("state"))
    builder.Connect(mpc.GetOutputPort("desired_pose"), ik.GetInputPort("desired_pose"))
    builder.Connect(mpc.GetOutputPort("desired_twist"), ik.GetInputPort("desired_twist"))
    builder.ConnectInput("state", joint_loop.get_input_port_estimated_state())
    builder.Connect(ik.GetOutputPort("desired_state"), joint_loop.get_input_port_desired_state())
    builder.Connect(joint_loop.get_output_port_control(), saturation.get_input_port())
    builder.ExportOutput(saturation.get_output_port(), "torque")
    builder.ExportOutput(ik.GetOutputPort("status"), "controller_status")
    diagram = builder.Build()
    diagram.set_name("chapter3_controller")
    return diagram


def connect_controller(builder, controller, station, c, meshcat=None) -> None:
    """Add ``controller`` and ``station`` to ``builder``, joined at their robot-facing
    ports (``state`` → ``state``, ``torque`` → ``torque``), and export what the cascade
    exports (the module doc); ``meshcat`` draws the target, horizon, humans and polytopes
    next to the robot."""
    builder.AddNamedSystem("controller", controller)
    builder.AddNamedSystem("station", station)
    builder.Connect(station.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("torque"), station.GetInputPort("torque"))
    for i in range(controller.num_input_ports()):
        port = controller.get_input_port(i)
        if port.get_name() != "state":
            builder.ExportInput(port, port.get_name())
    for i in range(station.num_input_ports()):
        port = station.get_input_port(i)
        if port.get_name() != "torque":
            builder.ExportInput(port, port.get_name())
    for system in (controller, station):
        for i in range(system.num_output_ports()):
            port = system.get_output_port(i)
            builder.ExportOutput(port, port.get_name())
    if station.HasOutputPort("true_state"):  # a noisy sensor: the true pose, for the metrics
        truth = builder.AddNamedSystem("TrueEndEffectorSensor", EndEffectorSensor())
        builder.Connect(station.GetOutputPort("true_state"), truth.get_input_port())
        builder.ExportOutput(truth.GetOutputPort("ee_pose"), "true_ee_pose")
        builder.ExportOutput(truth.GetOutputPort("ee_twist"), "true_ee_twist")
    if meshcat is not None:
        # imported only to draw: viz depends on the mpc types alone, never on this module
        from .viz import add_scene

        add_scene(
            builder,
            meshcat,
            target_pose="target_pose",
            ee_pose=controller.GetOutputPort("ee_pose"),
            horizon=controller.GetOutputPort("horizon"),
            constraints=controller.GetOutputPort("constraints"),
            human_positions="human_positions",
            max_humans=c.max_humans,
            sources=c.workspace_sources,
        )


def build_cascade(config: CascadeConfig | None = None, meshcat=None, realism=None) -> Diagram:
    """The ch. 4–5 cascade: :func:`build_controller` on :func:`build_sim_station`, 1 kHz;
    ``realism`` (a :class:`~drake_lmpc.station.realism.Realism`, None: ideal) is the
    station's, never the controller's."""
    c = config if config is not None else CascadeConfig()
    builder = DiagramBuilder()
    station = build_sim_station(c.time_step, c.q0, meshcat, realism=realism)
    connect_controller(builder, build_controller(c), station, c, meshcat)
    diagram = builder.Build()
    diagram.set_name("chapter4_cascade")
    return diagram


def build_lcm_cascade(config=None, lcm=None, station=None, meshcat=None) -> Diagram:
    """A controller (:func:`build_controller` for a :class:`CascadeConfig`,
    :func:`build_velocity_controller` for a :class:`VelocityCascadeConfig`) on the LCM
    station (:func:`drake_lmpc.station.lcm.build_lcm_station`) on the DrakeLcm ``lcm``,
    with ``station`` its :class:`~drake_lmpc.station.lcm.LcmStationConfig`. The same
    ports as the simulated cascade, but ``external_wrench`` (the world's, not the
    controller's) and with the station's ``torque_external``, ``station_status`` and
    ``torque_command`` (what is published, without gravity). Run it with
    :class:`~drake_lmpc.station.realtime.LcmBridge`."""
    from .station.lcm import LcmStationConfig, build_lcm_station

    c = config if config is not None else CascadeConfig()
    if lcm is None:
        raise ValueError("build_lcm_cascade needs the DrakeLcm to talk on")
    st = station if station is not None else LcmStationConfig()
    c = _on_robot(c, st)
    # one nominal model for the controller and the station's gravity removal: both ask it
    # about the same measured state, so the station's gravity is the controller's, cached
    dyn = PandaDynamics()
    velocity = isinstance(c, VelocityCascadeConfig)
    build = build_velocity_controller if velocity else build_controller
    builder = DiagramBuilder()
    station_diagram = build_lcm_station(lcm, station, dynamics=dyn)
    # the loop re-plans after each command is out: off the status-to-command path
    controller = build(c, dynamics=dyn, periodic_mpc=False)
    connect_controller(builder, controller, station_diagram, c, meshcat)
    diagram = builder.Build()
    diagram.set_name("lcm_cascade")
    return diagram


def _on_robot(c, st):
    """``c`` as the LCM station runs it: its tracker keeps the station's q̇ margin, and a
    TSID's posture acts as a joint acceleration if the station says so
    (:class:`~drake_lmpc.station.lcm.LcmStationConfig`)."""
    c = _with_qd_margin(c, st.qd_margin)
    if isinstance(c, VelocityCascadeConfig) or not st.posture_in_acceleration:
        return c
    return replace(c, tsid=replace(c.tsid, posture_in_acceleration=True))


def _with_qd_margin(c, margin: float):
    """``c`` with its tracker's q̇_M lowered by the share ``margin`` (the MPC plans the end
    effector, the tracker keeps the joints: LcmStationConfig.qd_margin)."""
    if margin == 0:
        return c
    name = "ik" if isinstance(c, VelocityCascadeConfig) else "tsid"
    tracker = getattr(c, name)
    limits = replace(tracker.limits, qd_max=tracker.limits.qd_max * (1.0 - margin))
    return replace(c, **{name: replace(tracker, limits=limits)})


STATION_KINDS = ("sim", "lcm")


@dataclass(frozen=True)
class StationOptions:
    """Which station a run's controller drives: ``"sim"`` (the in-process plant) or
    ``"lcm"`` (a driver on ``lcm_url``: the real one on a lab network, LCM's default URL,
    or with ``driver_sim`` the simulated driver in this process on ``memq://``).
    ``paced``: the LCM loop keeps to the wall clock (False: as fast as it can, with the
    in-process driver only, for tests); ``driver``: the simulated driver's options;
    ``realism``: how the simulated robot (the in-process plant, or the simulated driver's)
    departs from the nominal Panda (a :class:`~drake_lmpc.station.realism.Realism`,
    None: ideal); ``lcm``: the LCM station's channels, watchdog and q̇ margin (a
    :class:`~drake_lmpc.station.lcm.LcmStationConfig`, None: its defaults)."""

    kind: str = "sim"
    lcm_url: str | None = None
    driver_sim: bool = False
    paced: bool = True
    driver: object = None  # DriverSimConfig; None: its defaults
    realism: object = None  # Realism; None: ideal
    lcm: object = None  # LcmStationConfig; None: its defaults

    def __post_init__(self):
        check_fields(self, "station.")
        if self.kind not in STATION_KINDS:
            raise ValueError(f"station.kind must be one of {STATION_KINDS}, got {self.kind!r}")
        if self.kind == "sim" and (self.driver_sim or self.lcm_url is not None):
            raise ValueError("station.driver_sim and station.lcm_url need kind 'lcm'")
        if not self.paced and not self.driver_sim:
            raise ValueError("an unpaced LCM loop needs the in-process driver (driver_sim)")
        if self.driver is not None:
            from .station.driver_sim import DriverSimConfig

            if not isinstance(self.driver, DriverSimConfig):
                raise TypeError(
                    f"station.driver must be a DriverSimConfig or None, got "
                    f"{type(self.driver).__name__}"
                )
        if self.lcm is not None:
            from .station.lcm import LcmStationConfig

            if not isinstance(self.lcm, LcmStationConfig):
                raise TypeError(
                    f"station.lcm must be an LcmStationConfig or None, got "
                    f"{type(self.lcm).__name__}"
                )
            if self.kind != "lcm":
                raise ValueError("station.lcm configures the LCM station: it needs kind 'lcm'")
        if self.driver_sim:  # the in-process driver and the station speak the same channels
            from .station.driver_sim import DriverSimConfig
            from .station.lcm import LcmStationConfig

            d = self.driver if self.driver is not None else DriverSimConfig()
            st = self.lcm if self.lcm is not None else LcmStationConfig()
            for name in ("status_channel", "command_channel", "control_period"):
                if getattr(d, name) != getattr(st, name):
                    raise ValueError(
                        f"station.lcm.{name} ({getattr(st, name)!r}) must be the simulated "
                        f"driver's ({getattr(d, name)!r})"
                    )
        if self.realism is not None:
            from .station.realism import Realism

            if not isinstance(self.realism, Realism):
                raise TypeError(
                    f"station.realism must be a Realism or None, got "
                    f"{type(self.realism).__name__}"
                )
            if self.kind == "lcm" and not self.driver_sim:
                raise ValueError("station.realism is the simulated robot's: it needs kind "
                                 "'sim' or driver_sim")  # fmt: skip

    @property
    def nominal(self) -> bool:
        """True when the robot is the controller's own nominal model: a simulated one
        without realism (a real robot on LCM never is)."""
        simulated = self.kind == "sim" or self.driver_sim
        return simulated and (self.realism is None or self.realism.is_ideal)

    @property
    def url(self) -> str:
        """The LCM URL: ``lcm_url``, else ``memq://`` with the in-process driver, else
        LCM's default (its multicast group, for a lab network)."""
        if self.lcm_url is not None:
            return self.lcm_url
        return "memq://" if self.driver_sim else ""


def build_run(config=None, station: StationOptions | None = None, meshcat=None):
    """``(diagram, bridge)`` for a run of ``config`` on ``station``: the simulated cascade
    and None, or a controller on the LCM station and its
    :class:`~drake_lmpc.station.realtime.LcmBridge` (with the in-process driver if asked;
    ``meshcat`` then draws its robot). Pass both to :func:`drake_lmpc.runs.simulate`."""
    st = station if station is not None else StationOptions()
    c = config if config is not None else CascadeConfig()
    velocity = isinstance(c, VelocityCascadeConfig)
    if st.kind == "sim":
        build = build_velocity_cascade if velocity else build_cascade
        return build(c, meshcat=meshcat, realism=st.realism), None
    from pydrake.lcm import DrakeLcm

    from .station.driver_sim import DriverSim
    from .station.realtime import LcmBridge

    lcm = DrakeLcm(st.url)
    diagram = build_lcm_cascade(c, lcm, station=st.lcm, meshcat=meshcat)
    driver = None
    if st.driver_sim:
        realism = st.realism
        if realism is not None:  # the driver's own rules are its actuation (delay, 30 Hz,
            # limit_rate: DriverSimConfig); the station keeps the robot's other terms
            realism = replace(realism, delay_periods=0, low_pass_hz=None, rate_limit=False)
        driver = DriverSim(lcm, st.driver, q0=c.q0, meshcat=meshcat, realism=realism)
    return diagram, LcmBridge(diagram, lcm, st.lcm, driver=driver, paced=st.paced)


def build_velocity_cascade(
    config: VelocityCascadeConfig | None = None, meshcat=None, realism=None
) -> Diagram:
    """The ch. 3 cascade: :func:`build_velocity_controller` on :func:`build_sim_station`
    (``realism`` as in :func:`build_cascade`)."""
    c = config if config is not None else VelocityCascadeConfig()
    builder = DiagramBuilder()
    station = build_sim_station(c.time_step, c.q0, meshcat, realism=realism)
    connect_controller(builder, build_velocity_controller(c), station, c, meshcat)
    diagram = builder.Build()
    diagram.set_name("chapter3_cascade")
    return diagram
