"""The simulated Model O: plant, scene graph, motors and tendons, palm camera.

Recommended use::

    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from ijpf_drake.sim import (AcquireGrasp, AddModelOScene, ExportModelOScenePorts,
                                HandSimulationConfig)

    config = HandSimulationConfig(object_name="yellow_pear")
    builder = DiagramBuilder()
    scene = AddModelOScene(builder, config=config)
    ExportModelOScenePorts(builder, scene)        # hand.position, hand.position_measured, ...
    diagram = builder.Build()
    simulator = Simulator(diagram)
    grasp = AcquireGrasp(simulator, scene, config=config)
    # Continue from the settled grasp; goals are absolute, so command offsets:
    diagram.GetInputPort("hand.position").FixValue(
        simulator.get_mutable_context(), grasp.motor_goals + [0.02, 0.0, 0.0])

The model (numbers in :mod:`ijpf_drake.sim.model_o_parameters`, files in
``models/``): the palm is welded to the world facing down (gravity pulls the
object out of the grasp, along the fingers, as on a hand mounted above a
work surface); each finger is a proximal and a distal link on revolute joints
with limits, joint springs (``RevoluteSpring`` from the SDF) and damping, and
a compliant-hydroelastic fingertip pad; each object is rigid-hydroelastic.

Motors and tendons, and why this way. Each finger's motor is a revolute
"spool" joint in the plant with the servo's rotor inertia, driven by a
``JointActuator`` with PD gains (the plant's implicit PD: the plant's
``desired_state`` input, the servo's torque limit as the effort limit, so the
stall torque caps tendon tension times spool radius), and its tendon is a
``drake:tendon_constraint`` on ``l = r_m theta_m - r_1 q_1 - r_2 q_2 <= 0``
with finite stiffness and damping: tension = k max(0, l) (plus damping), a
unilateral, compliant SAP constraint. All of the stiff parts (servo gains,
tendon, contact) are therefore solved implicitly by SAP in the same step, so
a stiff tendon is stable at a 2 ms step; an explicit tendon-force LeafSystem
through the applied-force input would need a much smaller step for the same
stiffness. The Dynamixel's speed limit (46 rpm) is a goal profile: the
:class:`MotorServo` system moves its setpoint towards the goal at most that
fast (discrete state, updated every plant step) and feeds the plant's desired
state (setpoint and its rate).

Contact and time step (defaults of :class:`HandSimulationConfig`): SAP with
hydroelastic contact (point contact only where no hydroelastic pair exists)
at a 4 ms step. The trap is creep: SAP regularises friction, so a contact
that carries a tangential force f slips at about sigma w f dt / N (sigma =
1e-3 fixed inside SAP, w the contact's inverse effective mass, N the number
of contact points sharing f). Measured on this model (white cuboid, 2 ms,
before the grasp sequence below and the stiction springs): box pads (a few
hydroelastic points) crept 0.022 mm/s; ellipsoid pads at a 8 mm mesh hint
(about 20 points a contact) 0.012 mm/s at about 2x real time; a 1.5 mm hint
(hundreds of points) 0.0001 mm/s at 0.05x real time; a 1 ms step halved
the creep at twice the cost; "lagged" and "similar" crept 5x more than
"sap". So the pads are compliant-hydroelastic half-ellipsoids at an 8 mm
hint (rigid objects at a 4 mm hint), and the grasp sequence
(:mod:`ijpf_drake.sim.grasp`) removes what made the creep large: the
tangential forces that the pads lock in when they slide over a held object.
The stiction contact model, the default (``HandSimulationConfig.pad_stiction``:
the springs of :mod:`ijpf_drake.sim.stiction`, which hold the pads where
they stuck and take over the friction that SAP carries when they stick,
and SAP's dissipation cut from :attr:`ContactParameters.relaxation_time` to
:attr:`ContactParameters.stiction_relaxation_time` on every contact
geometry) removes the rest: the creep at constant goals, and the creep
after a motor step by which six of the objects turned on their pads for a
second or more (docs/results/grasps.md). With the springs holding
the loads the step no longer sets the creep, so it is 4 ms, twice the 2 ms
that SAP's creep asked for without them: the simulation then runs faster
than real time (``ijpf sim grasp --object all`` reports each object's
creep, steps and real-time rate).

Ports. ``motor_goal_input`` (``hand.position`` when exported): motor goal
angles in rad, ``[right, left, thumb]`` (the real hand's motor order without
the held abduction motor), each within :data:`MOTOR_GOAL_LOWER` ..
:data:`MOTOR_GOAL_UPPER` (a goal outside raises ``ValueError`` in the servo's
update). ``motor_measured_output`` (``hand.position_measured``): the spool
angles in rad. ``rgb_image_output`` (``camera.rgb_image``): the palm camera's
``ImageRgba8U`` (rendered when evaluated).

The palm camera is an ``RgbdSensor`` (VTK renderer ``ijpf_vtk``) on the
hand's ``camera_optical`` frame: the palm centre, 1 mm out of the palm face,
axes the palm's (image x along the palm's x, image down towards the two
fingers, the view along the fingers), C920 intrinsics
(:data:`CAMERA_INTRINSICS`). Every object's tag is in view in its settled
grasp (checked by ``tests/sim``).

The object starts at its grasp pose, held by a weld constraint to the palm
and weightless (:class:`ObjectSupportForce` at fraction 1), both active in
the default context; :func:`ijpf_drake.sim.grasp.AcquireGrasp` closes the
fingers, then releases both. The plant's applied-spatial-force input is
taken by the support, and the support's ``extra_spatial_forces`` input by the
:class:`ObjectPush` (a grasp-change disturbance), which passes on the stiction
springs' forces.
"""


import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    ProximityProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    RoleAssign,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    ExternallyAppliedSpatialForce,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    Frame,
    ModelInstanceIndex,
    MultibodyConstraintId,
    RigidBody,
)
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiagramBuilder,
    DiscreteValues,
    InputPort,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import MatrixGain
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from ijpf_drake.sim.model_o_parameters import FINGER_NAMES, MODEL_O
from ijpf_drake.sim.objects import MODELS_DIR, ObjectSpec, get_object
from ijpf_drake.sim.stiction import PadStiction


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the palm camera (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


#: The Logitech C920 at 640 x 480 (MODEL_O.md).
CAMERA_INTRINSICS = CameraIntrinsics(
    width=MODEL_O.camera.width, height=MODEL_O.camera.height, fx=MODEL_O.camera.fx,
    fy=MODEL_O.camera.fy, cx=MODEL_O.camera.cx, cy=MODEL_O.camera.cy)

#: Accepted motor goal angles (rad), per motor [right, left, thumb].
MOTOR_GOAL_LOWER = np.full(len(FINGER_NAMES), MODEL_O.motor.goal_lower)
MOTOR_GOAL_UPPER = np.full(len(FINGER_NAMES), MODEL_O.motor.goal_upper)

#: The motor speed limit of the goal profile (rad/s; XM430-W350, 46 rpm).
MOTOR_MAX_SPEED = MODEL_O.motor.no_load_speed

_RENDERER_NAME = "ijpf_vtk"
_CONTACT_MODELS = ("hydroelastic_with_fallback", "hydroelastic", "point")
_APPROXIMATIONS = ("sap", "similar", "lagged")


@dataclasses.dataclass
class HandSimulationConfig:
    """The simulated hand and its grasp (YAML-friendly: plain fields with defaults).

    Args:
        object_name: a catalogue object (one of
            :data:`ijpf_drake.sim.objects.OBJECT_NAMES`) or the path of an
            object file holding one object (``.yaml``, relative to the
            working directory; the format is in :mod:`ijpf_drake.sim.objects`).
        time_step: the plant's discrete step (s).
        contact_model: a ``MultibodyPlantConfig.contact_model``
            ("hydroelastic_with_fallback", "hydroelastic" or "point").
        discrete_contact_approximation: "sap", "similar" or "lagged".
        camera_enabled: add the palm ``RgbdSensor`` (VTK).
        hand_height: palm face height above the world origin (m).
        palm_down: the palm faces down (gravity along the fingers); False
            faces it up.
        grasp_tensions: tendon tension (N) at which each closing motor stops,
            [right, left, thumb]; the thumb's entry is not used (its goal is
            set by centring the object, see :mod:`ijpf_drake.sim.grasp`) and
            kept so that the list has one entry per motor.
        contact_tension: tendon tension (N) that marks a finger's touch
            while the object is still welded.
        close_speed: goal ramp speed while closing (rad/s).
        close_timeout: give up closing after this long (s).
        settling_friction: pad friction while the weightless object settles
            into the closed fingers (see :mod:`ijpf_drake.sim.grasp`).
        centring_time: longest closing with the thumb centring the object (s).
        centring_tolerance: accepted offset of the object's centre from its
            start ``y`` (m).
        support_hold_time: time with the closed fingers before the
            anti-gravity support is ramped down (s).
        support_ramp_time: duration of that ramp (s).
        settle_time: time after the release for the grasp to settle (s).
        pad_stiction: the stiction contact model: add
            :class:`ijpf_drake.sim.stiction.PadStiction`, stiction springs
            between the pads and the object, enabled by
            :func:`ijpf_drake.sim.grasp.AcquireGrasp` once the grasp has
            settled, and give every contact geometry of the hand and the
            object SAP's relaxation time
            ``ContactParameters.stiction_relaxation_time`` instead of the
            models' ``relaxation_time`` (the default; ``False`` leaves SAP's
            regularised friction alone, a faster simulation whose objects
            creep on after a motor step: docs/results/grasps.md).
    """

    object_name: str = "white_cuboid"
    time_step: float = 0.004
    contact_model: str = "hydroelastic_with_fallback"
    discrete_contact_approximation: str = "sap"
    camera_enabled: bool = True
    hand_height: float = 0.3
    palm_down: bool = True
    grasp_tensions: list[float] = dataclasses.field(default_factory=lambda: [80.0, 80.0, 160.0])
    contact_tension: float = 3.0
    close_speed: float = 2.0
    close_timeout: float = 4.0
    settling_friction: float = 0.25
    centring_time: float = 2.0
    centring_tolerance: float = 0.0005
    support_hold_time: float = 0.3
    support_ramp_time: float = 0.5
    settle_time: float = 1.0
    pad_stiction: bool = True


@dataclasses.dataclass
class ModelOScene:
    """Handles to what :func:`AddModelOScene` added to a builder.

    Args:
        config: the configuration it was built from.
        object_spec: the grasped object.
        plant, scene_graph: the plant (finalized) and its scene graph.
        hand_instance, object_instance: model instances.
        servo: the :class:`MotorServo`.
        support_force: the :class:`ObjectSupportForce` (its
            ``extra_spatial_forces`` input reaches the plant's
            applied-spatial-force input, which it occupies; the
            :class:`ObjectPush` occupies it, and carries the stiction springs'
            forces with ``config.pad_stiction``; feed extra forces through
            the push's ``spatial_forces_in`` input when the stiction is off).
        camera: the palm ``RgbdSensor`` (None when disabled).
        motor_goal_input: the servo's goal input (3, rad).
        motor_measured_output: measured spool angles (3, rad).
        rgb_image_output: the camera's colour image (None when disabled).
        body_poses_output: the plant's abstract body poses output.
        state_output: the plant's full state output.
        palm_body, object_body: the two bodies of the grasp.
        camera_frame: the camera's optical frame (a frame of the hand model).
        pom_frame: the POM frame (tag centre) on the object.
        support_constraint: the temporary palm-object weld constraint.
        motor_joints: the three spool joints, [right, left, thumb].
        finger_joints: {finger: (proximal joint, distal joint)}.
        stiction: the :class:`ijpf_drake.sim.stiction.PadStiction` (None
            unless ``config.pad_stiction``; its forces pass through ``push``).
        push: the :class:`ObjectPush` (its forces reach ``support_force``'s
            ``extra_spatial_forces``).
    """

    config: HandSimulationConfig
    object_spec: ObjectSpec
    plant: MultibodyPlant
    scene_graph: SceneGraph
    hand_instance: ModelInstanceIndex
    object_instance: ModelInstanceIndex
    servo: LeafSystem
    support_force: LeafSystem
    camera: RgbdSensor | None
    motor_goal_input: InputPort
    motor_measured_output: OutputPort
    rgb_image_output: OutputPort | None
    body_poses_output: OutputPort
    state_output: OutputPort
    palm_body: RigidBody
    object_body: RigidBody
    camera_frame: Frame
    pom_frame: Frame
    support_constraint: MultibodyConstraintId
    motor_joints: tuple
    finger_joints: dict
    stiction: LeafSystem | None = None
    push: LeafSystem | None = None


class MotorServo(LeafSystem):
    """A Dynamixel in position mode: a speed-limited goal profile for the plant's PD.

    .. pydrake_system::

        name: MotorServo
        input_ports:
        - position
        output_ports:
        - desired_state

    ``position`` holds the goal angles (rad); ``desired_state`` is
    ``[setpoint, setpoint rate]`` for the plant's desired-state input, where
    the setpoint (discrete state) moves towards the goal at most
    ``max_speed`` each ``time_step``. A goal outside ``[goal_lower,
    goal_upper]`` raises ``ValueError`` when the update runs.

    Args:
        num_motors: the number of motors (from the plant's actuators).
        time_step: update period (s), the plant's step.
        max_speed: the speed limit (rad/s).
        goal_lower, goal_upper: accepted goals per motor (rad).
    """

    def __init__(self, *, num_motors: int, time_step: float, max_speed: float,
                 goal_lower, goal_upper):
        super().__init__()
        if time_step <= 0.0:
            raise ValueError(f"time_step {time_step!r} must be positive")
        if max_speed <= 0.0:
            raise ValueError(f"max_speed {max_speed!r} must be positive")
        self._num_motors = num_motors
        self._time_step = time_step
        self._max_step = max_speed * time_step
        self._lower = np.asarray(goal_lower, dtype=float).reshape(num_motors)
        self._upper = np.asarray(goal_upper, dtype=float).reshape(num_motors)
        self._goal = self.DeclareVectorInputPort("position", num_motors)
        state = self.DeclareDiscreteState(2 * num_motors)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("desired_state", state)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        goal = self._goal.Eval(context)
        if (not np.all(np.isfinite(goal)) or np.any(goal < self._lower - 1e-9)
                or np.any(goal > self._upper + 1e-9)):
            raise ValueError(
                f"motor goal {goal.tolist()!r} rad is outside the limits "
                f"[{self._lower.tolist()!r}, {self._upper.tolist()!r}]")
        n = self._num_motors
        setpoint = context.get_discrete_state_vector().value()[:n]
        step = np.clip(goal - setpoint, -self._max_step, self._max_step)
        discrete_state.set_value(np.concatenate([setpoint + step, step / self._time_step]))

    def SetSetpoint(self, context: Context, setpoint) -> None:
        """Sets the profile's setpoint (rad) with zero rate, e.g. to the measured angles."""
        value = np.asarray(setpoint, dtype=float).reshape(self._num_motors)
        context.SetDiscreteState(np.concatenate([value, np.zeros(self._num_motors)]))


class ObjectSupportForce(LeafSystem):
    """The temporary anti-gravity support of the object during grasp acquisition.

    .. pydrake_system::

        name: ObjectSupportForce
        input_ports:
        - extra_spatial_forces (optional)
        output_ports:
        - spatial_forces

    ``spatial_forces`` (for the plant's applied-spatial-force input) holds a
    force ``-fraction m g`` at the object's centre of mass plus whatever
    ``extra_spatial_forces`` carries when it is connected (so the plant's
    force input stays usable). The discrete state is ``[fraction, rate]``;
    every ``time_step`` the fraction decreases by ``rate time_step`` down to
    0 (a ramp that hands the object's weight to the fingers gently). The
    default state is ``[1, 0]``: supported.

    Args:
        plant: the finalized plant (for the gravity vector).
        body: the supported body.
        time_step: update period (s).
    """

    def __init__(self, *, plant: MultibodyPlant, body: RigidBody, time_step: float):
        super().__init__()
        self._body_index = body.index()
        self._weight = body.default_mass() * np.asarray(plant.gravity_field().gravity_vector())
        self._com = np.asarray(body.default_com())
        self._time_step = time_step
        self._extra = self.DeclareAbstractInputPort(
            "extra_spatial_forces", AbstractValue.Make([ExternallyAppliedSpatialForce()]))
        self._state = self.DeclareDiscreteState(np.array([1.0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc, {self.discrete_state_ticket(self._state),
                         self._extra.ticket()})

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        fraction, rate = context.get_discrete_state_vector().value()
        discrete_state.set_value([max(0.0, fraction - rate * self._time_step), rate])

    def _calc(self, context: Context, output) -> None:
        fraction = context.get_discrete_state_vector().value()[0]
        forces = []
        if fraction > 0.0:
            support = ExternallyAppliedSpatialForce()
            support.body_index = self._body_index
            support.p_BoBq_B = self._com
            support.F_Bq_W = SpatialForce(np.zeros(3), -fraction * self._weight)
            forces.append(support)
        if self._extra.HasValue(context):
            forces.extend(self._extra.Eval(context))
        output.set_value(forces)

    def SetSupport(self, context: Context, *, fraction: float, rate: float = 0.0) -> None:
        """Sets the supported fraction of the weight and its ramp-down rate (1/s)."""
        if not 0.0 <= fraction <= 1.0 or rate < 0.0:
            raise ValueError(f"support fraction {fraction!r} must be in [0, 1] and rate "
                             f"{rate!r} non-negative")
        context.SetDiscreteState(np.array([fraction, rate]))

    def GetSupportFraction(self, context: Context) -> float:
        """The supported fraction of the weight now."""
        return float(context.get_discrete_state_vector().value()[0])


def ConfigureParser(parser: Parser) -> None:
    """Registers the ``ijpf_drake`` package (``models/``) with ``parser``."""
    package_map = parser.package_map()
    if not package_map.Contains("ijpf_drake"):
        package_map.Add("ijpf_drake", str(MODELS_DIR))


def CheckHandSimulationConfig(config: HandSimulationConfig) -> None:
    """Raises ValueError naming the first bad option of ``config``."""
    if config.contact_model not in _CONTACT_MODELS:
        raise ValueError(
            f"contact_model {config.contact_model!r} is not one of {list(_CONTACT_MODELS)}")
    if config.discrete_contact_approximation not in _APPROXIMATIONS:
        raise ValueError(
            f"discrete_contact_approximation {config.discrete_contact_approximation!r} "
            f"is not one of {list(_APPROXIMATIONS)}")
    if not config.time_step > 0.0:
        raise ValueError(f"time_step {config.time_step!r} must be positive (a discrete plant)")
    tensions = np.asarray(config.grasp_tensions, dtype=float)
    if tensions.shape != (3,) or not (np.isfinite(tensions).all() and (tensions > 0.0).all()):
        raise ValueError(f"grasp_tensions {config.grasp_tensions!r} must be three finite "
                         "tensions > 0 (N), one per finger: right, left, thumb")


def HandPoseInWorld(config: HandSimulationConfig) -> RigidTransform:
    """The palm frame in the world: palm face at ``hand_height``, facing down or up."""
    roll = math.pi if config.palm_down else 0.0
    return RigidTransform(RollPitchYaw(roll, 0.0, 0.0), [0.0, 0.0, config.hand_height])


def ObjectGraspPoseInPalm(spec: ObjectSpec) -> RigidTransform:
    """The object's start pose in the palm frame (held there by the support):
    at its grasp offset, axes the palm's."""
    return RigidTransform(list(spec.grasp_offset_m))


def _add_camera(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph: SceneGraph,
                palm: RigidBody, camera_frame: Frame) -> RgbdSensor:
    if not scene_graph.HasRenderer(_RENDERER_NAME):
        scene_graph.AddRenderer(_RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))
    intrinsics = CAMERA_INTRINSICS
    info = CameraInfo(width=intrinsics.width, height=intrinsics.height, focal_x=intrinsics.fx,
                      focal_y=intrinsics.fy, center_x=intrinsics.cx, center_y=intrinsics.cy)
    clipping = ClippingRange(MODEL_O.camera.near, MODEL_O.camera.far)
    core = RenderCameraCore(_RENDERER_NAME, info, clipping, RigidTransform())
    camera = RgbdSensor(
        parent_id=plant.GetBodyFrameIdOrThrow(palm.index()),
        X_PB=camera_frame.GetFixedPoseInBodyFrame(),
        color_camera=ColorRenderCamera(core, False),
        depth_camera=DepthRenderCamera(core, DepthRange(MODEL_O.camera.near, MODEL_O.camera.far)))
    camera.set_name("palm_camera")
    builder.AddSystem(camera)
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object_input_port())
    return camera


def AddModelOScene(builder: DiagramBuilder, *, config: HandSimulationConfig,
                   meshcat=None) -> ModelOScene:
    """Adds the Model O, ``config.object_name``, motors, tendons and camera to ``builder``.

    Returns the :class:`ModelOScene` handles; the plant is finalized. The
    caller drives ``scene.motor_goal_input`` (export it with
    :func:`ExportModelOScenePorts`, or connect a goal source) and runs
    :func:`ijpf_drake.sim.grasp.AcquireGrasp` before anything else. Pass a
    ``pydrake.geometry.Meshcat`` as ``meshcat`` to visualise (optional).
    """
    CheckHandSimulationConfig(config)
    spec = get_object(config.object_name)
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=config.time_step,
            contact_model=config.contact_model,
            discrete_contact_approximation=config.discrete_contact_approximation),
        builder)
    parser = Parser(plant)
    ConfigureParser(parser)
    (hand_instance,) = parser.AddModels(url="package://ijpf_drake/model_o/model_o.sdf")
    (object_instance,) = parser.AddModels(url=spec.sdf_url)
    palm = plant.GetBodyByName("palm", hand_instance)
    object_body = plant.GetBodyByName(spec.body_name, object_instance)
    X_WH = HandPoseInWorld(config)
    plant.WeldFrames(plant.world_frame(), palm.body_frame(), X_WH)
    X_HO = ObjectGraspPoseInPalm(spec)
    if config.pad_stiction:
        _set_relaxation_time(plant, scene_graph, [hand_instance, object_instance],
                             MODEL_O.contact.stiction_relaxation_time)
    # The temporary support: a weld to the palm (a weld to the world body
    # crashed on the first step in pydrake 1.51), deactivated by AcquireGrasp.
    support = plant.AddWeldConstraint(body_A=palm, X_AP=X_HO, body_B=object_body,
                                      X_BQ=RigidTransform())
    plant.Finalize()
    plant.SetDefaultFloatingBaseBodyPose(object_body, X_WH @ X_HO)

    motor_joints = tuple(plant.GetJointByName(f"{name}_motor_joint", hand_instance)
                         for name in FINGER_NAMES)
    actuators = [plant.get_joint_actuator(index)
                 for index in plant.GetJointActuatorIndices(hand_instance)]
    if [actuator.joint().name() for actuator in actuators] != [
            joint.name() for joint in motor_joints]:
        raise RuntimeError(
            f"hand actuators {[a.name() for a in actuators]!r} are not the motor joints in "
            f"the order {FINGER_NAMES!r}")
    num_motors = plant.num_actuated_dofs(hand_instance)
    finger_joints = {
        name: (plant.GetJointByName(f"{name}_proximal_joint", hand_instance),
               plant.GetJointByName(f"{name}_distal_joint", hand_instance))
        for name in FINGER_NAMES}

    servo = builder.AddSystem(MotorServo(
        num_motors=num_motors, time_step=config.time_step, max_speed=MOTOR_MAX_SPEED,
        goal_lower=MOTOR_GOAL_LOWER, goal_upper=MOTOR_GOAL_UPPER))
    servo.set_name("hand_motor_servo")
    builder.Connect(servo.get_output_port(),
                    plant.get_desired_state_input_port(hand_instance))

    # Measured spool angles: select them from the hand instance's state.
    instance_positions = plant.GetPositionsFromArray(
        hand_instance, np.arange(plant.num_positions(), dtype=float)).astype(int).tolist()
    hand_state_size = plant.get_state_output_port(hand_instance).size()
    selector = np.zeros((num_motors, hand_state_size))
    for row, joint in enumerate(motor_joints):
        selector[row, instance_positions.index(joint.position_start())] = 1.0
    measured = builder.AddSystem(MatrixGain(selector))
    measured.set_name("hand_motor_measured")
    builder.Connect(plant.get_state_output_port(hand_instance), measured.get_input_port())

    support_force = builder.AddSystem(
        ObjectSupportForce(plant=plant, body=object_body, time_step=config.time_step))
    support_force.set_name("object_support_force")
    builder.Connect(support_force.get_output_port(),
                    plant.get_applied_spatial_force_input_port())
    push = builder.AddSystem(ObjectPush(body=object_body))
    push.set_name("object_push")
    builder.Connect(push.get_output_port(), support_force.GetInputPort("extra_spatial_forces"))
    stiction = None
    if config.pad_stiction:
        stiction = _add_stiction(builder, plant, object_body, spec, hand_instance,
                                 config.time_step)
        builder.Connect(stiction.get_output_port(), push.GetInputPort("spatial_forces_in"))

    camera_frame = plant.GetFrameByName("camera_optical", hand_instance)
    camera = None
    if config.camera_enabled:
        camera = _add_camera(builder, plant, scene_graph, palm, camera_frame)
    if meshcat is not None:
        from pydrake.visualization import AddDefaultVisualization

        AddDefaultVisualization(builder, meshcat=meshcat)

    return ModelOScene(
        config=config,
        object_spec=spec,
        plant=plant,
        scene_graph=scene_graph,
        hand_instance=hand_instance,
        object_instance=object_instance,
        servo=servo,
        support_force=support_force,
        camera=camera,
        motor_goal_input=servo.get_input_port(),
        motor_measured_output=measured.get_output_port(),
        rgb_image_output=None if camera is None else camera.color_image_output_port(),
        body_poses_output=plant.get_body_poses_output_port(),
        state_output=plant.get_state_output_port(),
        palm_body=palm,
        object_body=object_body,
        camera_frame=camera_frame,
        pom_frame=plant.GetFrameByName(spec.pom_frame_name, object_instance),
        support_constraint=support,
        motor_joints=motor_joints,
        finger_joints=finger_joints,
        stiction=stiction,
        push=push,
    )


class ObjectPush(LeafSystem):
    """A short external push on the grasped object (a grasp-change disturbance).

    .. pydrake_system::

        name: ObjectPush
        input_ports:
        - spatial_forces_in (optional)
        output_ports:
        - spatial_forces

    ``spatial_forces`` is what ``spatial_forces_in`` carries (when connected)
    plus, while ``start <= t < start + duration``, a force ``force_W`` (N,
    world frame) at the object's centre of mass. The push lives in the
    system's numeric parameter ``[start, duration, fx, fy, fz]``: none by
    default (``start`` infinite); the simulation driver sets it with
    :meth:`SetPush` when the push is due (see
    :mod:`ijpf_drake.sim.disturbances`). It holds no state, so a grasp copied
    into a station (``run.CopyStationState``) is unaffected.

    Args:
        body: the pushed body.
    """

    def __init__(self, *, body: RigidBody):
        super().__init__()
        self._body_index = body.index()
        self._com = np.asarray(body.default_com())
        self._parameter = self.DeclareNumericParameter(
            BasicVector(np.array([np.inf, 0.0, 0.0, 0.0, 0.0])))
        self._in = self.DeclareAbstractInputPort(
            "spatial_forces_in", AbstractValue.Make([ExternallyAppliedSpatialForce()]))
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc, {self.time_ticket(), self.all_parameters_ticket(),
                         self._in.ticket()})

    def _calc(self, context: Context, output) -> None:
        forces = list(self._in.Eval(context)) if self._in.HasValue(context) else []
        start, duration, *force = context.get_numeric_parameter(self._parameter).value()
        if start <= context.get_time() < start + duration:
            push = ExternallyAppliedSpatialForce()
            push.body_index = self._body_index
            push.p_BoBq_B = self._com
            push.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(force))
            forces.append(push)
        output.set_value(forces)

    def SetPush(self, context: Context, *, start: float, duration: float, force_W) -> None:
        """Pushes the object with ``force_W`` (3, N, world frame) from ``start`` for
        ``duration`` seconds."""
        force_W = np.asarray(force_W, dtype=float)
        if force_W.shape != (3,) or not np.all(np.isfinite(force_W)):
            raise ValueError(f"force_W must be 3 finite newtons, got {force_W!r}")
        if not (np.isfinite(start) and np.isfinite(duration) and duration > 0.0):
            raise ValueError(f"a push needs a finite start and a positive duration (s), got "
                             f"start {start!r}, duration {duration!r}")
        context.get_mutable_numeric_parameter(self._parameter).SetFromVector(
            np.concatenate([[start, duration], force_W]))


def _set_relaxation_time(plant: MultibodyPlant, scene_graph: SceneGraph,
                         instances: list[ModelInstanceIndex], relaxation_time: float) -> None:
    """Replaces SAP's relaxation time on every collision geometry of ``instances``."""
    inspector = scene_graph.model_inspector()
    for instance in instances:
        for body_index in plant.GetBodyIndices(instance):
            for geometry in plant.GetCollisionGeometriesForBody(plant.get_body(body_index)):
                properties = ProximityProperties(inspector.GetProximityProperties(geometry))
                properties.UpdateProperty("material", "relaxation_time", relaxation_time)
                scene_graph.AssignRole(plant.get_source_id(), geometry, properties,
                                       RoleAssign.kReplace)


def _add_stiction(builder: DiagramBuilder, plant: MultibodyPlant, object_body: RigidBody,
                  spec: ObjectSpec, hand_instance: ModelInstanceIndex,
                  time_step: float) -> PadStiction:
    contact = MODEL_O.contact
    # Drake combines two friction coefficients as 2 a b / (a + b).
    friction = spec.friction
    mu = 2.0 * contact.pad_friction * friction / (contact.pad_friction + friction)
    stiction = builder.AddSystem(PadStiction(
        plant=plant, object_body=object_body,
        pad_bodies=[plant.GetBodyByName(f"{name}_distal", hand_instance)
                    for name in FINGER_NAMES],
        friction=mu,
        torsional_stiffness=contact.stiction_torsional_stiffness,
        torsional_damping=contact.stiction_torsional_damping,
        tangential_stiffness=contact.stiction_tangential_stiffness,
        tangential_damping=contact.stiction_tangential_damping,
        time_step=time_step))
    stiction.set_name("pad_stiction")
    builder.Connect(plant.get_body_poses_output_port(), stiction.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    stiction.GetInputPort("body_spatial_velocities"))
    builder.Connect(plant.get_contact_results_output_port(),
                    stiction.GetInputPort("contact_results"))
    return stiction


def ExportModelOScenePorts(builder: DiagramBuilder, scene: ModelOScene) -> None:
    """Exports the station ports: ``hand.position``, ``hand.position_measured``,
    ``camera.rgb_image`` (when the camera is enabled) and ``plant.body_poses``."""
    builder.ExportInput(scene.motor_goal_input, "hand.position")
    builder.ExportOutput(scene.motor_measured_output, "hand.position_measured")
    if scene.rgb_image_output is not None:
        builder.ExportOutput(scene.rgb_image_output, "camera.rgb_image")
    builder.ExportOutput(scene.body_poses_output, "plant.body_poses")


def CalcTendonTensions(scene: ModelOScene, plant_context: Context) -> np.ndarray:
    """The three tendons' elastic tensions (N), ``k max(0, r_m theta_m - r_1 q_1 - r_2 q_2)``."""
    tendon = MODEL_O.tendon
    tensions = []
    for name, motor in zip(FINGER_NAMES, scene.motor_joints):
        proximal, distal = scene.finger_joints[name]
        slack = (tendon.motor_spool_radius * motor.get_angle(plant_context)
                 - tendon.proximal_pulley_radius * proximal.get_angle(plant_context)
                 - tendon.distal_pulley_radius * distal.get_angle(plant_context))
        tensions.append(tendon.stiffness * max(0.0, slack))
    return np.array(tensions)

